"""Emulator of Dynamixel X540 servos on one Protocol 2.0 bus, served on a pseudo-terminal.

The unmodified dynamixel-sdk opens `Emulator.port_path` (the slave side of `os.openpty`) like a
USB adapter; a background thread reads the master side, answers as the firmware would and moves
the emulated motors. Behaviour follows the ROBOTIS e-manual (Protocol 2.0 page and the X540
control-table pages, see control_table.py); where the manual is silent the choice is named an
*assumption* below.

Time: every servo runs on virtual time, `virtual_time() = time_scale * real seconds since
start()`. Motion, Realtime Tick, the bus watchdog and fault schedules (`after_s`) use virtual
seconds; reply delays (Return Delay Time, `late` faults) are real seconds, because the host's
timeouts are.

GIL: the servos answer from a thread of the host's process, so a pause of the whole process
is a late reply. A full garbage collection is such a pause (346 ms for the test suite's 549k
objects, 9x the SDK's 38 ms packet timeout; CI saw a sync read time out). While an emulator
runs, the heap that existed at its start() is frozen (gc.freeze: collections skip it); it is
unfrozen when the last running emulator stops (which also releases anything the host itself
froze meanwhile).

Faults (`FaultSpec.parse("late:id=1,delay_ms=50")`), `id` omitted = every servo:
  noreply   status packets are lost (the servo still executes)   [every=N | p=P, after_s]
  late      status packets delayed by delay_ms (real ms)          [delay_ms, every | p, after_s]
  crc       status packets sent with a corrupted CRC              [every | p, after_s]
  overload, overheat, shock, voltage, encoder
            Hardware Error Status bit set at after_s; alert bit in every status packet; torque
            off if the bit is in Shutdown(63) (default: overload, shock, overheat)  [after_s]
  powerloss power cut at after_s: RAM back to factory values, torque off, multi-turn position
            lost (Present Position reset within one revolution), mute for off_s  [after_s, off_s]
  stuck     from after_s the output shaft no longer moves; the profile (Position
            Trajectory) goes on, so a following error builds up  [after_s]
Probabilistic faults (p=...) draw from the `rng` given to the Emulator (a seeded
numpy Generator); none is created implicitly.
"""
from __future__ import annotations

import gc
import heapq
import math
import os
import select
import termios
import threading
import time
import tty
from dataclasses import dataclass, fields

from firmware_bridge import control_table as ct
from firmware_bridge import protocol as p
from twin.errors import RigTwinError

# Assumptions (not in the e-manual), kept as named, documented constants.
FOLLOWING_ERROR_TICKS = 128  # |Position Trajectory - Present Position| that sets Moving Status bit 3
REBOOT_S = 0.5  # virtual seconds a servo stays mute after a Reboot or Factory Reset instruction
NOMINAL_VOLTAGE = 120  # Present Input Voltage, 0.1 V (12 V supply)
AMBIENT_TEMPERATURE = 30  # degC
FAULT_TEMPERATURE = 85  # degC reported after an `overheat` fault (above Temperature Limit 80)
FAULT_VOLTAGE = 170  # 0.1 V reported after a `voltage` fault (above Max Voltage Limit 16.0 V)

HW_FAULT_BITS = {"voltage": 0, "overheat": 2, "encoder": 3, "shock": 4, "overload": 5}
COMM_FAULTS = ("noreply", "late", "crc")
FAULT_KINDS = COMM_FAULTS + tuple(HW_FAULT_BITS) + ("powerloss", "stuck")
_FAULT_KEYS = {"noreply": {"id", "after_s", "every", "p"}, "late": {"id", "after_s", "every", "p", "delay_ms"},
               "crc": {"id", "after_s", "every", "p"}, "powerloss": {"id", "after_s", "off_s"},
               "stuck": {"id", "after_s"}, **{k: {"id", "after_s"} for k in HW_FAULT_BITS}}

_RUNNING = [0]  # emulators started and not stopped in this process (the heap is frozen while > 0)
_RUNNING_LOCK = threading.Lock()


def _count_running(delta: int):
    with _RUNNING_LOCK:
        _RUNNING[0] += delta
        if delta > 0:
            gc.freeze()  # no collect first: garbage of the moment waits for the unfreeze
        elif _RUNNING[0] == 0:
            gc.unfreeze()


_TERMIOS_BAUD = {getattr(termios, f"B{b}"): b for b in ct.BAUD_RATES.values() if hasattr(termios, f"B{b}")}


class EmulatorError(RigTwinError):
    """Bad emulator set-up: unknown model, bad fault specification, duplicate id."""


@dataclass(frozen=True)
class FaultSpec:
    """One injected fault; see the module docstring for the kinds and their keys.
    Times in virtual seconds (after_s, off_s), delay_ms in real milliseconds."""
    kind: str
    id: int | None = None
    after_s: float = 0.0
    every: int = 1
    p: float | None = None
    delay_ms: float = 0.0
    off_s: float = 0.0

    @classmethod
    def parse(cls, text: str) -> "FaultSpec":
        """'kind[:key=value,...]', e.g. 'crc:id=3,every=5' or 'powerloss:after_s=2'."""
        kind, _, rest = text.strip().partition(":")
        if kind not in FAULT_KINDS:
            raise EmulatorError(f"fault {text!r}: unknown kind {kind!r} (expected one of {', '.join(FAULT_KINDS)})")
        kw = {}
        for part in filter(None, (s.strip() for s in rest.split(","))):
            key, eq, val = part.partition("=")
            if not eq or key not in _FAULT_KEYS[kind]:
                raise EmulatorError(f"fault {text!r}: {part!r} is not one of "
                                    f"{', '.join(sorted(k + '=' for k in _FAULT_KEYS[kind]))}")
            try:
                kw[key] = int(val) if key in ("id", "every") else float(val)
            except ValueError:
                raise EmulatorError(f"fault {text!r}: {key} must be a number, got {val!r}") from None
        if kind == "late" and "delay_ms" not in kw:
            raise EmulatorError(f"fault {text!r}: late needs delay_ms=...")
        return cls(kind, **kw).check(text)

    def check(self, text: str | None = None) -> "FaultSpec":
        name = text or self.kind
        if self.kind not in FAULT_KINDS:
            raise EmulatorError(f"fault {name!r}: unknown kind")
        if self.every < 1:
            raise EmulatorError(f"fault {name!r}: every must be >= 1")
        if self.p is not None and not 0.0 <= self.p <= 1.0:
            raise EmulatorError(f"fault {name!r}: p must lie in [0, 1]")
        if min(self.after_s, self.delay_ms, self.off_s) < 0:
            raise EmulatorError(f"fault {name!r}: times must be >= 0")
        return self

    def __str__(self):
        keys = [f"{f.name}={getattr(self, f.name):g}" for f in fields(self)[1:]
                if getattr(self, f.name) not in (None, f.default) and f.name in _FAULT_KEYS[self.kind]]
        return self.kind + (":" + ",".join(keys) if keys else "")


def profile_step(x: float, v: float, goal: float, vmax: float, amax: float, dt: float):
    """Advance a trapezoidal (or, amax = inf, rectangular) velocity profile for dt seconds.

    State x (ticks), v (ticks/s); rest-to-rest towards `goal` with |v| <= vmax, |a| <= amax,
    starting from any velocity (the firmware's "velocity override"). Piecewise exact, so the
    result does not depend on how dt is split. Returns (x, v); lands exactly on goal."""
    if vmax <= 0:
        return x, 0.0
    for _ in range(12):
        if dt <= 0:
            break
        d = goal - x
        if d == 0 and v == 0:
            break
        if math.isinf(amax):
            if abs(d) <= vmax * dt:
                return goal, 0.0
            s = math.copysign(1.0, d)
            return x + s * vmax * dt, s * vmax
        s = math.copysign(1.0, d) if d != 0 else -math.copysign(1.0, v)
        D, u = abs(d), v * s  # distance and speed towards the goal
        brake = u * u / (2 * amax) if u > 0 else 0.0
        tol = 1e-9 * max(1.0, D)
        if u < 0 or brake > D + tol:
            # moving away or too fast to stop: decelerate to rest (then turn round)
            t = min(dt, abs(u) / amax)
            a = amax if u < 0 else -amax
            x, v, dt = x + s * (u * t + a * t * t / 2), s * (u + a * t), dt - t
            if t == abs(u) / amax:
                v = 0.0
            continue
        if u > 0 and brake >= D - tol:
            # on the braking curve: decelerate to land exactly on the goal
            t_stop = 2 * D / u
            if t_stop <= dt:
                return goal, 0.0
            a = u * u / (2 * D)
            return x + s * (u * dt - a * dt * dt / 2), s * (u - a * dt)
        if u > vmax * (1 + 1e-12):
            t = min(dt, (u - vmax) / amax)  # slower profile velocity: come down to it
            x, v, dt = x + s * (u * t - amax * t * t / 2), s * (u - amax * t), dt - t
            continue
        peak = min(vmax, math.sqrt(amax * D + u * u / 2))
        if u < peak * (1 - 1e-12):
            t = min(dt, (peak - u) / amax)  # accelerate
            x, v, dt = x + s * (u * t + amax * t * t / 2), s * (u + amax * t), dt - t
            if t == (peak - u) / amax:
                v = s * peak
            continue
        t = min(dt, max(0.0, D - u * u / (2 * amax)) / u)  # cruise to the braking point
        x, dt = x + s * u * t, dt - t
    return x, v


def _ramp(x: float, v: float, vgoal: float, amax: float, dt: float):
    """Velocity-control mode: velocity ramps to vgoal at amax (inf: step). Returns (x, v)."""
    t = abs(vgoal - v) / amax if not math.isinf(amax) else 0.0
    if t >= dt:
        a = math.copysign(amax, vgoal - v)
        return x + v * dt + a * dt * dt / 2, v + a * dt
    return x + (v + vgoal) / 2 * t + vgoal * (dt - t), vgoal


class EmulatedServo:
    """One X540 servo: control-table memory plus motor state (positions in the Present Position
    frame, ticks; velocities ticks/s). Not thread-safe: the Emulator holds its lock."""

    def __init__(self, dxl_id: int, model: str, *, baud_rate: int = 57600, operating_mode: int = ct.OP_POSITION,
                 ticks: float = 0.0, now: float = 0.0):
        if model not in ct.MODEL_NUMBERS:
            raise EmulatorError(f"servo id {dxl_id}: unknown model {model!r} (emulated: {', '.join(ct.MODEL_NUMBERS)})")
        if baud_rate not in ct.BAUD_VALUES:
            raise EmulatorError(f"servo id {dxl_id}: baud rate {baud_rate} is not an X-series Baud Rate(8) value")
        self.model = model
        self.mem = bytearray(ct.TABLE_END)
        for it in ct.ITEMS:
            self._set(it, it.default)
        self.set("model_number", ct.MODEL_NUMBERS[model])
        self.set("velocity_limit", ct.VELOCITY_LIMIT_DEFAULT[model])
        self.set("id", dxl_id)
        self.set("baud_rate", ct.BAUD_VALUES[baud_rate])
        self.set("operating_mode", operating_mode)
        self.x = self.xt = float(ticks)  # present / trajectory position
        self.v = self.vt = 0.0
        self.goal = round(self.x)
        self.vmax, self.amax, self.profile_type = 0.0, math.inf, ct.MS_PROFILE_NONE
        self.t = now
        self.boot_t = now
        self.last_comm = now
        self.mute_until = -math.inf
        self.hw_error = 0
        self.stuck = False
        self.temperature, self.voltage = AMBIENT_TEMPERATURE, NOMINAL_VOLTAGE
        self.registered = None  # (addr, data) of a Reg Write
        self._power_on(now, wrap=operating_mode == ct.OP_POSITION)

    # -- memory ------------------------------------------------------------------------------
    def _set(self, it: ct.Item, value: int):
        self.mem[it.addr:it.addr + it.size] = ct.encode(value, it.size)

    def set(self, name: str, value: int):
        self._set(ct.BY_NAME[name], value)

    def get(self, name: str) -> int:
        it = ct.BY_NAME[name]
        return ct.decode(self.mem[it.addr:it.addr + it.size], it.signed)

    @property
    def id(self) -> int:
        return self.get("id")

    @property
    def baud_rate(self) -> int:
        return ct.BAUD_RATES[self.get("baud_rate")]

    @property
    def torque(self) -> bool:
        return bool(self.get("torque_enable"))

    @property
    def watchdog_error(self) -> bool:
        return self.get("bus_watchdog") == -1

    # -- motion ------------------------------------------------------------------------------
    def _wrap(self):
        """Present Position reset within one revolution (Homing Offset still added)."""
        ho = self.get("homing_offset")
        self.x = self.xt = (self.x - ho) % ct.TICKS_PER_REV + ho
        self.vt = self.v = 0.0
        self.goal = round(self.x)
        self.set("goal_position", self.goal)

    def _start_profile(self):
        """Profile for a new Goal Position (e-manual, Profile Velocity(112))."""
        pv, pa = self.get("profile_velocity"), self.get("profile_acceleration")
        vlim = self.get("velocity_limit") * ct.VEL_UNIT_TICKS_S
        dist = abs(self.goal - self.xt)
        if self.get("drive_mode") & ct.DRIVE_TIME_BASED:  # pv: total time, pa: acceleration time (ms)
            t3, t1 = pv / 1000.0, min(pa, pv // 2) / 1000.0
            if t3 == 0:
                self.vmax, self.amax, self.profile_type = vlim, math.inf, ct.MS_PROFILE_NONE
            elif t1 == 0:
                self.vmax, self.amax, self.profile_type = dist / t3, math.inf, ct.MS_PROFILE_RECT
            else:
                self.vmax = dist / (t3 - t1)
                self.amax = self.vmax / t1
                self.profile_type = ct.MS_PROFILE_TRI if 2 * t1 >= t3 else ct.MS_PROFILE_TRAP
            self.vmax = min(self.vmax, vlim)
            return
        # velocity-based: 0 = infinite; the step (no profile) moves at Velocity Limit (assumption:
        # the real motor's top speed); Velocity Limit also caps Profile Velocity (e-manual).
        self.vmax = min(pv * ct.VEL_UNIT_TICKS_S, vlim) if pv else vlim
        self.amax = pa * ct.ACC_UNIT_TICKS_S2 if pa else math.inf
        if not pv:
            self.profile_type = ct.MS_PROFILE_NONE
        elif not pa:
            self.profile_type = ct.MS_PROFILE_RECT
        else:
            self.profile_type = ct.MS_PROFILE_TRAP if dist >= self.vmax ** 2 / self.amax else ct.MS_PROFILE_TRI

    def advance(self, now: float):
        """Move the motor to virtual time `now` (s)."""
        dt, self.t = now - self.t, max(self.t, now)
        if dt <= 0:
            return
        mode = self.get("operating_mode")
        if self.torque and mode in (ct.OP_POSITION, ct.OP_EXT_POSITION, ct.OP_CURRENT_POSITION):
            self.xt, self.vt = profile_step(self.xt, self.vt, self.goal, self.vmax, self.amax, dt)
        elif self.torque and mode == ct.OP_VELOCITY:
            pa = self.get("profile_acceleration")
            vgoal = 0.0 if self.watchdog_error else self.get("goal_velocity") * ct.VEL_UNIT_TICKS_S
            self.xt, self.vt = _ramp(self.xt, self.vt, vgoal, pa * ct.ACC_UNIT_TICKS_S2 if pa else math.inf, dt)
        else:  # torque off (or current/PWM mode, not emulated): the shaft stays where it is
            self.xt, self.vt = self.x, 0.0
        if self.stuck:
            self.v = 0.0
        else:
            self.x, self.v = self.xt, self.vt

    def check_watchdog(self, now: float):
        """Bus Watchdog(98): with torque on, no instruction for longer than its time -> stop
        (Profile applied as 0, i.e. immediately), Bus Watchdog := -1, goal values read-only."""
        wd = self.get("bus_watchdog")
        if self.torque and wd > 0 and now - self.last_comm > wd * ct.WATCHDOG_UNIT_S:
            self.advance(self.last_comm + wd * ct.WATCHDOG_UNIT_S)
            self.set("bus_watchdog", -1)
            self.goal = round(self.x)
            self.set("goal_position", self.goal)
            self.xt, self.vt, self.v = self.x, 0.0, 0.0
            self.set("goal_velocity", 0)

    def refresh(self, now: float):
        """Write the measured values into the table (before a read)."""
        self.advance(now)
        ongoing = self.torque and (self.xt != self.goal or self.vt != 0.0) and \
            self.get("operating_mode") in (ct.OP_POSITION, ct.OP_EXT_POSITION, ct.OP_CURRENT_POSITION)
        vel = round(self.v / ct.VEL_UNIT_TICKS_S)
        status = self.profile_type | (ct.MS_PROFILE_ONGOING if ongoing else 0)
        if self.torque and not ongoing and abs(self.goal - self.x) < 1:
            status |= ct.MS_IN_POSITION
        if abs(self.xt - self.x) > FOLLOWING_ERROR_TICKS:
            status |= ct.MS_FOLLOWING_ERROR
        self.set("present_position", round(self.x))
        self.set("present_velocity", vel)
        self.set("position_trajectory", round(self.xt))
        self.set("velocity_trajectory", round(self.vt / ct.VEL_UNIT_TICKS_S))
        self.set("moving", int(ongoing or abs(vel) > self.get("moving_threshold")))
        self.set("moving_status", status)
        self.set("present_pwm", 0)
        self.set("present_current", 0)
        self.set("realtime_tick", int((now - self.boot_t) * 1000) % 32768)
        self.set("present_input_voltage", self.voltage)
        self.set("present_temperature", self.temperature)
        self.set("hardware_error_status", self.hw_error)
        self.set("registered_instruction", int(self.registered is not None))

    # -- power, faults -----------------------------------------------------------------------
    def _power_on(self, now: float, wrap: bool = True):
        """RAM back to factory values, torque off, multi-turn position lost (e-manual note on
        Present Position: reset within one revolution at power-on and reboot)."""
        for it in ct.ITEMS:
            if not it.eeprom and it.access == "RW":
                self._set(it, it.default)
        self.hw_error, self.registered = 0, None
        self.temperature, self.voltage = AMBIENT_TEMPERATURE, NOMINAL_VOLTAGE
        self.boot_t = self.last_comm = self.t = now
        if wrap:
            self._wrap()
        else:
            self.goal = round(self.x)
            self.set("goal_position", self.goal)
            self.xt, self.vt, self.v = self.x, 0.0, 0.0

    def power_cycle(self, cut: float, off_s: float):
        """Power off at virtual time `cut`, back on at cut + off_s. When the servo was already
        moved past `cut` (the fault was noticed late), that motion stands: the power-on state
        replaces it all but the shaft angle."""
        self.advance(cut)
        self._power_on(max(cut + off_s, self.t))
        self.mute_until = cut + off_s

    def hardware_fault(self, bit: int):
        self.hw_error |= 1 << bit
        if bit == HW_FAULT_BITS["overheat"]:
            self.temperature = FAULT_TEMPERATURE
        if bit == HW_FAULT_BITS["voltage"]:
            self.voltage = FAULT_VOLTAGE
        if self.get("shutdown") >> bit & 1:
            self.set("torque_enable", 0)  # shutdown: torque off, output 0 %
            self.xt, self.vt, self.v = self.x, 0.0, 0.0

    # -- instructions ------------------------------------------------------------------------
    def read(self, addr: int, length: int, now: float):
        """Read instruction -> (error, data)."""
        if length < 1 or addr + length > ct.TABLE_END:
            return p.ERR_ACCESS, b""
        self.refresh(now)
        return 0, bytes(self.mem[addr:addr + length])

    def write(self, addr: int, data: bytes, now: float) -> int:
        """Write instruction -> error number (0: written). All-or-nothing, checks as the firmware:
        partial item: Data Length; read-only or undefined: Access; EEPROM while torque on:
        Access; goal values after a watchdog error: Data Range (e-manual, Bus Watchdog);
        fixed range: Data Range; Min/Max Position Limit, Velocity/PWM/Current Limit: Data Limit."""
        end = addr + len(data)
        items = [it for it in ct.ITEMS if it.addr < end and it.addr + it.size > addr]
        if not data or end > ct.TABLE_END or not items:
            return p.ERR_ACCESS
        if any(it.addr < addr or it.addr + it.size > end for it in items):
            return p.ERR_DATA_LENGTH
        if any(it.access != "RW" for it in items) or (self.torque and any(it.eeprom for it in items)):
            return p.ERR_ACCESS
        vals = {it.name: ct.decode(data[it.addr - addr:it.addr - addr + it.size], it.signed) for it in items}
        mode = self.get("operating_mode")
        for name, v in vals.items():
            it = ct.BY_NAME[name]
            if self.watchdog_error and name in ct.GOAL_ITEMS:
                return p.ERR_DATA_RANGE
            if it.lo is not None and not it.lo <= v <= it.hi:
                return p.ERR_DATA_RANGE
            if name == "operating_mode" and v not in ct.OPERATING_MODES:
                return p.ERR_DATA_RANGE
            if name == "bus_watchdog" and self.watchdog_error and v != 0:
                return p.ERR_DATA_RANGE
            if name == "goal_position":
                if mode == ct.OP_POSITION and not self.get("min_position_limit") <= v <= self.get("max_position_limit"):
                    return p.ERR_DATA_LIMIT
                if abs(v) > ct.EXT_POSITION_RANGE:
                    return p.ERR_DATA_RANGE
            limit = {"goal_velocity": "velocity_limit", "goal_pwm": "pwm_limit", "goal_current": "current_limit"}
            if name in limit and abs(v) > self.get(limit[name]):
                return p.ERR_DATA_LIMIT
        self.advance(now)
        for name, v in vals.items():
            self._apply(name, v, now)
        return 0

    def _apply(self, name: str, v: int, now: float):
        if name == "torque_enable":
            if v and not self.torque:
                if self.hw_error & self.get("shutdown"):
                    return  # assumption: refused silently; the alert bit tells why (reboot needed)
                self.set(name, 1)
                if self.get("operating_mode") == ct.OP_POSITION:
                    self._wrap()  # e-manual: reset within one revolution on torque on in position mode
                self.goal = round(self.x)  # hold where it is
                self.set("goal_position", self.goal)
                self.xt, self.vt = self.x, 0.0
                self.last_comm = now
            elif not v:
                self.set(name, 0)
                self.xt, self.vt, self.v = self.x, 0.0, 0.0
            return
        if name == "homing_offset":
            delta = v - self.get(name)
            self.x, self.xt, self.goal = self.x + delta, self.xt + delta, self.goal + delta
        self.set(name, v)
        if name == "operating_mode" and v == ct.OP_POSITION:
            self._wrap()
        elif name == "goal_position":
            self.goal = v
            self._start_profile()
        elif name == "bus_watchdog":
            self.last_comm = now

    def clear_multi_turn(self, now: float) -> int:
        self.refresh(now)
        if self.get("moving"):
            return p.ERR_RESULT_FAIL  # e-manual: Clear only when stopped
        self._wrap()
        return 0

    def factory_reset(self, option: int, now: float) -> int:
        """Factory Reset: 0xFF all, 0x01 all but ID, 0x02 all but ID and baud rate."""
        if option not in (0xFF, 0x01, 0x02):
            return p.ERR_DATA_RANGE
        keep = {"id": self.get("id"), "baud_rate": self.get("baud_rate")}
        for it in ct.ITEMS:
            if it.access == "RW":
                self._set(it, it.default)
        self.set("velocity_limit", ct.VELOCITY_LIMIT_DEFAULT[self.model])
        if option in (0x01, 0x02):
            self.set("id", keep["id"])
        if option == 0x02:
            self.set("baud_rate", keep["baud_rate"])
        return 0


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
    """

    def __init__(self, servos, *, time_scale: float = 1.0, faults=(), rng=None, baud_rate: int | None = None,
                 operating_mode: int | None = None, initial_ticks: dict | None = None, check_baud: bool = True):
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


def prm_model(s: EmulatedServo) -> bytes:
    """Ping status parameters: Model Number (2 bytes), Firmware Version."""
    return ct.encode(s.get("model_number"), 2) + bytes([s.get("firmware_version")])
