"""Emulator of Dynamixel X540 servos on one Protocol 2.0 bus, served on a pseudo-terminal.

The unmodified dynamixel-sdk opens `Emulator.port_path` (the slave side of `os.openpty`) like a
USB adapter; a background thread reads the master side, answers as the firmware would and moves
the emulated motors. Behaviour follows the ROBOTIS e-manual (Protocol 2.0 page and the X540
control-table pages, see control_table.py); where the manual is silent the choice is named an
*assumption* (constants here and in emulated_servo.py).

Time: every servo runs on virtual time, `virtual_time() = time_scale * real seconds since
start()`. Motion, Realtime Tick, the bus watchdog and fault schedules (`after_s`) use virtual
seconds; reply delays (Return Delay Time, `late` faults) are real seconds, because the host's
timeouts are.

GIL: the servos answer from a thread of the host's process, so a pause of the whole process
is a late reply. A full garbage collection is such a pause (346 ms for the test suite's 549k
objects, 9x the SDK's 38 ms packet timeout; CI saw a sync read time out). While an emulator
runs, the heap that existed at its start() is frozen (gc.freeze: collections skip it); it is
unfrozen when the last running emulator stops (which also releases anything the host itself
froze meanwhile). The SDK busy-waits for replies, so the GIL's switch interval is cut to
SWITCH_INTERVAL_S meanwhile (restored after the last one).

Faults: firmware_bridge.faults (FaultSpec, the kinds and their keys). The servo itself (control
table, motion, the firmware's checks): firmware_bridge.emulated_servo; this module is the bus:
the pseudo-terminal, the packets, status replies and their comm faults, broadcast instructions.
"""
from __future__ import annotations

import gc
import heapq
import os
import select
import sys
import termios
import threading
import time
import tty

from firmware_bridge import control_table as ct
from firmware_bridge import protocol as p
from firmware_bridge.emulated_servo import (  # noqa: F401 - re-exported: the emulator's public names
    AMBIENT_TEMPERATURE, FAULT_TEMPERATURE, FAULT_VOLTAGE, FOLLOWING_ERROR_TICKS, NOMINAL_VOLTAGE, EmulatedServo,
    prm_model, profile_step)
from firmware_bridge.faults import COMM_FAULTS, FAULT_KINDS, HW_FAULT_BITS, EmulatorError, FaultSpec  # noqa: F401

# Assumption (not in the e-manual), kept as a named, documented constant.
REBOOT_S = 0.5  # virtual seconds a servo stays mute after a Reboot or Factory Reset instruction

# The GIL's switch interval while an emulator runs (s; Python's default 5 ms). The SDK waits for a
# status packet by polling readPort in a loop that never sleeps, so the emulator's thread gets the
# GIL only when the interpreter forces a switch, once per interval, and one reply takes several
# (select, read, answer, write): 5 ms each gave first pings of 18-36 ms in a fresh process, over the
# SDK's 34 ms window in 8 of 20 runs of a CRC test (2026-12-25); at 0.5 ms they took <= 0.8 ms.
SWITCH_INTERVAL_S = 5e-4
_RUNNING = [0, None]  # emulators started and not stopped in this process; the host's switch interval
_RUNNING_LOCK = threading.Lock()


def _count_running(delta: int):
    """While > 0 emulators run: the heap frozen (gc.freeze) and the GIL's switch interval
    SWITCH_INTERVAL_S; both restored when the last one stops."""
    with _RUNNING_LOCK:
        _RUNNING[0] += delta
        if delta > 0:
            gc.freeze()  # no collect first: garbage of the moment waits for the unfreeze
            if _RUNNING[0] == 1:
                _RUNNING[1] = sys.getswitchinterval()
                sys.setswitchinterval(min(SWITCH_INTERVAL_S, _RUNNING[1]))
        elif _RUNNING[0] == 0:
            gc.unfreeze()
            if _RUNNING[1] is not None:
                sys.setswitchinterval(_RUNNING[1])
                _RUNNING[1] = None


_TERMIOS_BAUD = {getattr(termios, f"B{b}"): b for b in ct.BAUD_RATES.values() if hasattr(termios, f"B{b}")}


def _servo_list(servos):
    """(rig or None, bus baud rate or None, [(id, model, ticks or None)]) from a Rig, a BusSpec,
    ServoSpecs or (id, model) pairs."""
    rig = servos if hasattr(servos, "bus") and hasattr(servos, "joints") else None
    bus = rig.bus if rig else (servos if hasattr(servos, "servos") else None)
    out = []
    for s in (bus.servos if bus else servos):
        if hasattr(s, "model"):
            ticks = None
            if rig:
                q = rig.joints[[j.name for j in rig.joints].index(s.joint)].home
                ticks = ct.ticks_from_joint(q, s.gear_ratio, s.zero_offset_ticks, s.direction)
            out.append((s.id, s.model, ticks))
        else:
            out.append((int(s[0]), str(s[1]), None))
    return rig, (bus.baud_rate if bus else None), out


class Emulator:
    """Several emulated X540 servos on one bus behind a pseudo-terminal.

    servos: a Rig (its bus servos, baud rate, and the home pose as the present position: a rig
      that was set up in extended position mode and homed, power kept since), a BusSpec (its
      baud rate), ServoSpecs or (id, model) pairs (factory settings: position mode, 57600 bit/s).
    time_scale: virtual seconds per real second. faults: FaultSpec or strings. rng: a seeded
      numpy Generator, needed only by faults with p=. baud_rate, operating_mode,
      initial_ticks ({id: ticks}) override the defaults. check_baud: servos ignore the bus
      when the host's termios speed differs from their Baud Rate(8), as real ones see garbage.
      stop_error: (half_width_ticks, numpy Generator): every servo stops within +-half_width
      ticks of each goal it reaches (uniform, drawn once per goal), its Present Position
      reporting the stop (issue 35: twin.simulator.imperfections.stop_half_width_ticks gives the
      XM540-W150's backlash and resolution); None: on the goal.
    """

    def __init__(self, servos, *, time_scale: float = 1.0, faults=(), rng=None, baud_rate: int | None = None,
                 operating_mode: int | None = None, initial_ticks: dict | None = None, check_baud: bool = True,
                 stop_error=None):
        if not time_scale > 0:
            raise EmulatorError(f"time_scale must be > 0, got {time_scale}")
        rig, bus_baud, specs = _servo_list(servos)
        if not specs:
            raise EmulatorError("no servos to emulate")
        baud = baud_rate or bus_baud or 57600
        mode = operating_mode if operating_mode is not None else (ct.OP_EXT_POSITION if rig else ct.OP_POSITION)
        self.servos = {}
        for dxl_id, model, ticks in specs:
            if dxl_id in self.servos:
                raise EmulatorError(f"servo id {dxl_id} appears twice")
            ticks = round((initial_ticks or {}).get(dxl_id, ticks or 0.0))  # the encoder counts whole ticks
            self.servos[dxl_id] = EmulatedServo(dxl_id, model, baud_rate=baud, operating_mode=mode, ticks=ticks)
            if stop_error is not None:
                w, gen = stop_error
                self.servos[dxl_id].stop_error = lambda w=float(w), gen=gen: gen.uniform(-w, w)
        self.time_scale = float(time_scale)
        self.rng = rng
        self.check_baud = check_baud
        self.faults = []
        self._fired = set()
        self._counts = {}
        self.stats = {"packets": 0, "bad_packets": 0, "replies": 0, "lost_replies": 0}
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread = None
        self._t0 = None
        self._master = self._slave = None
        self.port_path = None
        self._parser = p.PacketParser()
        self._outq, self._seq = [], 0  # heap of (due time.monotonic(), sequence, status bytes)
        for f in faults:
            self.inject(f)

    # -- life cycle --------------------------------------------------------------------------
    def start(self) -> "Emulator":
        if self._thread:
            return self
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no line discipline before the host opens it
        os.set_blocking(self._master, False)
        self.port_path = os.ttyname(self._slave)
        self._t0 = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="dxl-emulator", daemon=True)
        _count_running(+1)
        self._thread.start()
        return self

    def stop(self):
        self._stop.set()
        if self._thread:
            self._thread.join(timeout=5)
            _count_running(-1)
        for fd in (self._master, self._slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._master = self._slave = self._thread = None

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    def virtual_time(self) -> float:
        """Seconds of servo time since start() (0 before)."""
        return 0.0 if self._t0 is None else (time.monotonic() - self._t0) * self.time_scale

    # -- inspection and control from the test or CLI side (thread-safe) ----------------------
    def inject(self, fault):
        """Add a fault (FaultSpec or its string form); its after_s counts from start()."""
        f = FaultSpec.parse(fault) if isinstance(fault, str) else fault.check()
        if f.id is not None and f.id not in self.servos:
            raise EmulatorError(f"fault {str(f)!r}: no servo with id {f.id} (ids: {sorted(self.servos)})")
        if f.p is not None and self.rng is None:
            raise EmulatorError(f"fault {str(f)!r} has p=: pass rng=np.random.default_rng(seed) to the Emulator")
        with self._lock:
            self.faults.append(f)

    def item(self, dxl_id: int, name: str) -> int:
        """Current value of a control-table item, e.g. item(2, 'present_position')."""
        with self._lock:
            s = self.servos[dxl_id]
            s.refresh(self.virtual_time())
            return s.get(name)

    def servo(self, dxl_id: int) -> EmulatedServo:
        """Direct access to one servo (hold `lock` while changing it)."""
        return self.servos[dxl_id]

    @property
    def lock(self):
        return self._lock

    # -- the bus -----------------------------------------------------------------------------
    def _run(self):
        while not self._stop.is_set():
            wait = 0.002 if not self._outq else min(0.002, max(0.0, self._outq[0][0] - time.monotonic()))
            try:
                ready, _, _ = select.select([self._master], [], [], wait)
                data = os.read(self._master, 4096) if ready else b""
            except BlockingIOError:
                data = b""
            except (OSError, ValueError, TypeError):
                break  # closed
            with self._lock:
                now = self.virtual_time()
                self._tick(now)
                if data:
                    host_baud = self._host_baud()
                    for pkt in self._parser.feed(data):
                        self._queue(self._handle(pkt, now, host_baud))
            self._send_due()

    def _host_baud(self):
        if not self.check_baud:
            return None
        try:
            return _TERMIOS_BAUD.get(termios.tcgetattr(self._slave)[5])
        except termios.error:
            return None

    def _queue(self, replies):
        """replies of one instruction: [(delay_s, bytes)], sent in order, each after the
        previous one plus its own delay (a late servo delays those after it in a sync read,
        but not the answers to later instructions)."""
        due = time.monotonic()
        for delay, raw in replies:
            due += delay
            self._seq += 1
            heapq.heappush(self._outq, (due, self._seq, raw))

    def _send_due(self):
        """Write every queued reply due within 1 ms (finer delays are below the host's
        resolution: the SDK polls, the pty has no baud-rate timing)."""
        horizon, out = time.monotonic() + 1e-3, b""
        while self._outq and self._outq[0][0] <= horizon:
            out += heapq.heappop(self._outq)[2]
        self._write(out)

    def _write(self, raw: bytes):
        while raw:
            try:
                n = os.write(self._master, raw)
            except (BlockingIOError, OSError, TypeError):
                self.stats["lost_replies"] += 1
                return
            raw = raw[n:]

    def _tick(self, now: float):
        for f in self.faults:
            if f.kind in COMM_FAULTS or now < f.after_s or id(f) in self._fired:
                continue
            self._fired.add(id(f))
            for s in self._targets(f):
                if f.kind == "powerloss":
                    # the cut happens at after_s, not at this (possibly late) tick: a busy host
                    # must not keep the servo dark past after_s + off_s
                    s.power_cycle(f.after_s, f.off_s)
                    continue
                s.advance(now)
                if f.kind in HW_FAULT_BITS:
                    s.hardware_fault(HW_FAULT_BITS[f.kind])
                elif f.kind == "stuck":
                    s.stuck = True
        for s in self.servos.values():
            s.check_watchdog(now)
            s.advance(now)

    def _targets(self, f: FaultSpec):
        return [self.servos[f.id]] if f.id is not None else list(self.servos.values())

    def _listening(self, s: EmulatedServo, now: float, host_baud) -> bool:
        return now >= s.mute_until and (host_baud is None or host_baud == s.baud_rate)

    def _reply(self, s: EmulatedServo, error: int, data: bytes, now: float):
        """The status packet of servo s, after the comm faults; [] when lost."""
        if s.hw_error:
            error |= p.ALERT_BIT
        raw = p.status(s.id, error, data)
        delay = s.get("return_delay_time") * ct.RETURN_DELAY_UNIT_S
        for f in self.faults:
            if f.kind not in COMM_FAULTS or now < f.after_s or (f.id is not None and f.id != s.id):
                continue
            key = (id(f), s.id)
            self._counts[key] = n = self._counts.get(key, 0) + 1
            hit = self.rng.random() < f.p if f.p is not None else n % f.every == 0
            if not hit:
                continue
            if f.kind == "noreply":
                self.stats["lost_replies"] += 1
                return []
            if f.kind == "late":
                delay += f.delay_ms / 1000.0
            if f.kind == "crc":
                raw = raw[:-2] + bytes([raw[-2] ^ 0xFF, raw[-1] ^ 0x5A])
        self.stats["replies"] += 1
        return [(delay, raw)]

    def _handle(self, pkt, now: float, host_baud) -> list:
        """One received packet -> list of (delay, status bytes)."""
        live = {i: s for i, s in self.servos.items() if self._listening(s, now, host_baud)}
        if isinstance(pkt, p.BadPacket):
            self.stats["bad_packets"] += 1
            s = live.get(pkt.id)
            if s and s.get("status_return_level") == 2:
                return self._reply(s, p.ERR_CRC, b"", now)
            return []
        self.stats["packets"] += 1
        inst, prm = pkt.instruction, pkt.params
        if pkt.id == p.BROADCAST_ID:
            return self._broadcast(inst, prm, live, now)
        s = live.get(pkt.id)
        if s is None:
            return []
        s.last_comm = now
        srl = s.get("status_return_level")
        if inst == p.PING:
            return self._reply(s, 0, prm_model(s), now)
        if inst == p.READ:
            if len(prm) != 4:
                return self._reply(s, p.ERR_DATA_LENGTH, b"", now) if srl >= 1 else []
            err, data = s.read(prm[0] | prm[1] << 8, prm[2] | prm[3] << 8, now)
            return self._reply(s, err, data, now) if srl >= 1 else []
        if inst in (p.WRITE, p.REG_WRITE) and len(prm) < 3:
            err = p.ERR_DATA_LENGTH
        elif inst == p.WRITE:
            err = self._write_item(s, prm[0] | prm[1] << 8, prm[2:], now)
        elif inst == p.REG_WRITE:
            s.registered, err = (prm[0] | prm[1] << 8, bytes(prm[2:])), 0
        elif inst == p.ACTION:
            err = self._action(s, now)
        elif inst == p.REBOOT:
            out = self._reply(s, 0, b"", now) if srl == 2 else []
            s.power_cycle(now, REBOOT_S)
            return out
        elif inst == p.FACTORY_RESET:
            err = s.factory_reset(prm[0], now) if len(prm) == 1 else p.ERR_DATA_LENGTH
            out = self._reply(s, err, b"", now) if srl == 2 else []
            if not err:
                self._rekey(pkt.id, s)
                s.power_cycle(now, REBOOT_S)
            return out
        elif inst == p.CLEAR:
            err = s.clear_multi_turn(now) if bytes(prm) == b"\x01\x44\x58\x4c\x22" else p.ERR_DATA_RANGE
        else:
            err = p.ERR_INSTRUCTION
        return self._reply(s, err, b"", now) if srl == 2 else []

    def _write_item(self, s: EmulatedServo, addr: int, data: bytes, now: float) -> int:
        old_id = s.id
        err = s.write(addr, bytes(data), now)
        if not err and s.id != old_id:
            self._rekey(old_id, s)
        return err

    def _rekey(self, old_id: int, s: EmulatedServo):
        if s.id != old_id:
            self.servos.pop(old_id, None)
            self.servos[s.id] = s

    def _action(self, s: EmulatedServo, now: float) -> int:
        if s.registered is None:
            return p.ERR_INSTRUCTION  # e-manual: Action without Reg Write
        (addr, data), s.registered = s.registered, None
        return self._write_item(s, addr, data, now)

    def _broadcast(self, inst: int, prm: bytes, live: dict, now: float) -> list:
        out = []
        if inst == p.PING:
            for i in sorted(live):
                live[i].last_comm = now
                out += self._reply(live[i], 0, prm_model(live[i]), now)
        elif inst in (p.SYNC_READ, p.SYNC_WRITE) and len(prm) >= 4:
            addr, n = prm[0] | prm[1] << 8, prm[2] | prm[3] << 8
            if inst == p.SYNC_READ:
                for i in prm[4:]:
                    s = live.get(i)
                    if s:
                        s.last_comm = now
                        err, data = s.read(addr, n, now)
                        out += self._reply(s, err, data, now) if s.get("status_return_level") >= 1 else []
            else:
                for k in range(4, len(prm) - n, n + 1):
                    s = live.get(prm[k])
                    if s:
                        s.last_comm = now
                        self._write_item(s, addr, prm[k + 1:k + 1 + n], now)
        elif inst == p.BULK_READ:
            for k in range(0, len(prm) - 4, 5):
                s = live.get(prm[k])
                if s:
                    s.last_comm = now
                    err, data = s.read(prm[k + 1] | prm[k + 2] << 8, prm[k + 3] | prm[k + 4] << 8, now)
                    out += self._reply(s, err, data, now) if s.get("status_return_level") >= 1 else []
        elif inst == p.BULK_WRITE:
            k = 0
            while k + 5 <= len(prm):
                n = prm[k + 3] | prm[k + 4] << 8
                s = live.get(prm[k])
                if s:
                    s.last_comm = now
                    self._write_item(s, prm[k + 1] | prm[k + 2] << 8, prm[k + 5:k + 5 + n], now)
                k += 5 + n
        else:  # broadcast write, reboot, clear, action, reg write: executed, never answered
            for s in list(live.values()):
                s.last_comm = now
                if inst == p.WRITE and len(prm) >= 3:
                    self._write_item(s, prm[0] | prm[1] << 8, prm[2:], now)
                elif inst == p.REG_WRITE and len(prm) >= 3:
                    s.registered = (prm[0] | prm[1] << 8, bytes(prm[2:]))
                elif inst == p.ACTION:
                    self._action(s, now)
                elif inst == p.REBOOT:
                    s.power_cycle(now, REBOOT_S)
                elif inst == p.CLEAR and bytes(prm) == b"\x01\x44\x58\x4c\x22":
                    s.clear_multi_turn(now)
                # Factory Reset by broadcast is ignored here (e-manual: not activated for 0xFF)
        return out
