"""The X540 emulator against the unmodified dynamixel-sdk (port handler on the pseudo-terminal).

Behaviour checked against the e-manual: ping (model numbers), read/write, error numbers,
EEPROM lock, position limits, sync read/write, bulk read (the e-manual's example), reboot,
status return level, the profile (trapezoid timing in virtual time), bus watchdog, faults.
"""
import gc
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from dynamixel_sdk import (COMM_RX_CORRUPT, COMM_RX_TIMEOUT, COMM_SUCCESS, GroupBulkRead, GroupSyncRead,
                           GroupSyncWrite, PacketHandler, PortHandler)

from firmware_bridge import control_table as ct
from firmware_bridge import emulator
from firmware_bridge import protocol as p
from firmware_bridge.emulator import REBOOT_S, Emulator, EmulatorError, FaultSpec, profile_step

REPO = Path(__file__).resolve().parent.parent
RIG_YAML = str(REPO / "rig_models/ucl_gonio/rig.yaml")
BUS = [(1, "XM540-W150"), (2, "XM540-W270"), (3, "XH540-W150"), (4, "XH540-W270")]
A = {it.name: it.addr for it in ct.ITEMS}


def open_sdk(emu, baud=57600):
    port = PortHandler(emu.port_path)
    assert port.openPort() and port.setBaudRate(baud)
    return port, PacketHandler(2.0)


@pytest.fixture
def bus(patient_sdk):
    """Four servos, factory settings (position mode, 57600 bit/s), 10x virtual time; the SDK's
    packet timeout widened (conftest's patient_sdk): these tests check what the servos answer."""
    with Emulator(BUS, time_scale=10.0) as emu:
        port, ph = open_sdk(emu)
        yield emu, port, ph
        port.closePort()


def wait_virtual(emu, seconds):
    t = emu.virtual_time() + seconds
    while emu.virtual_time() < t:
        time.sleep(0.002)


# -- instructions -------------------------------------------------------------------------------
def test_ping_reports_model_numbers(bus):
    emu, port, ph = bus
    for dxl_id, model in BUS:
        number, res, err = ph.ping(port, dxl_id)
        assert (res, err, number) == (COMM_SUCCESS, 0, ct.MODEL_NUMBERS[model])
    assert ph.ping(port, 9)[1] == COMM_RX_TIMEOUT
    found, res = ph.broadcastPing(port)
    assert res == COMM_SUCCESS
    assert found == {i: [ct.MODEL_NUMBERS[m], ct.FIRMWARE_VERSION] for i, m in BUS}


def test_read_write_and_error_numbers(bus):
    emu, port, ph = bus
    assert ph.write1ByteTxRx(port, 1, A["led"], 1) == (COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 1, A["led"]) == (1, COMM_SUCCESS, 0)
    assert ph.read4ByteTxRx(port, 2, A["velocity_limit"])[0] == 128  # XM540-W270 factory value
    assert ph.read2ByteTxRx(port, 3, A["model_number"])[0] == 1110
    assert ph.write4ByteTxRx(port, 1, A["present_position"], 5)[1] == p.ERR_ACCESS  # read-only
    assert ph.write2ByteTxRx(port, 1, A["goal_position"], 5)[1] == p.ERR_DATA_LENGTH  # half an item
    assert ph.write1ByteTxRx(port, 1, A["operating_mode"], 2)[1] == p.ERR_DATA_RANGE  # no mode 2
    assert ph.write1ByteTxRx(port, 1, A["status_return_level"], 3)[1] == p.ERR_DATA_RANGE
    assert ph.readTxRx(port, 1, 146, 8)[2] == p.ERR_ACCESS  # past the end of the table
    data, res, err = ph.readTxRx(port, 1, 64, 8)  # a block over a gap (66, 67) reads zeros there
    assert res == COMM_SUCCESS and err == 0 and data[2:4] == [0, 0] and data[4] == 2
    # signed items: negative homing offset round-trips
    assert ph.write4ByteTxRx(port, 4, A["homing_offset"], (-1000) & 0xFFFFFFFF) == (COMM_SUCCESS, 0)
    assert ct.decode(ct.encode(ph.read4ByteTxRx(port, 4, A["homing_offset"])[0], 4), signed=True) == -1000


def test_eeprom_locked_while_torque_on(bus):
    emu, port, ph = bus
    assert ph.write1ByteTxRx(port, 2, A["torque_enable"], 1) == (COMM_SUCCESS, 0)
    for name, value, size in (("operating_mode", 4, 1), ("drive_mode", 1, 1), ("velocity_limit", 100, 4),
                              ("id", 9, 1), ("homing_offset", 10, 4)):
        res, err = ph.writeTxRx(port, 2, A[name], size, list(ct.encode(value, size)))
        assert (res, err) == (COMM_SUCCESS, p.ERR_ACCESS), name
    assert emu.item(2, "operating_mode") == ct.OP_POSITION
    assert ph.write1ByteTxRx(port, 2, A["led"], 1) == (COMM_SUCCESS, 0)  # RAM is writable
    assert ph.write1ByteTxRx(port, 2, A["torque_enable"], 0) == (COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 2, A["operating_mode"], 4) == (COMM_SUCCESS, 0)
    assert emu.item(2, "operating_mode") == ct.OP_EXT_POSITION


def test_goal_position_limits_only_in_position_mode(bus):
    emu, port, ph = bus
    ph.write4ByteTxRx(port, 1, A["max_position_limit"], 3000)
    ph.write4ByteTxRx(port, 1, A["min_position_limit"], 1000)
    ph.write1ByteTxRx(port, 1, A["torque_enable"], 1)
    assert ph.write4ByteTxRx(port, 1, A["goal_position"], 3500)[1] == p.ERR_DATA_LIMIT
    assert ph.write4ByteTxRx(port, 1, A["goal_position"], 2000) == (COMM_SUCCESS, 0)
    ph.write1ByteTxRx(port, 1, A["torque_enable"], 0)
    ph.write1ByteTxRx(port, 1, A["operating_mode"], ct.OP_EXT_POSITION)
    ph.write1ByteTxRx(port, 1, A["torque_enable"], 1)
    assert ph.write4ByteTxRx(port, 1, A["goal_position"], 50_000) == (COMM_SUCCESS, 0)  # limits not applied
    assert ph.write4ByteTxRx(port, 1, A["goal_position"], 2_000_000)[1] == p.ERR_DATA_RANGE  # +-256 rev


def test_sync_write_sync_read_bulk_read(bus):
    emu, port, ph = bus
    gsw = GroupSyncWrite(port, ph, A["profile_velocity"], 4)
    for i, _ in BUS:
        assert gsw.addParam(i, list(ct.encode(10 * i, 4)))
    assert gsw.txPacket() == COMM_SUCCESS
    gsr = GroupSyncRead(port, ph, A["profile_velocity"], 4)
    for i, _ in BUS:
        gsr.addParam(i)
    assert gsr.txRxPacket() == COMM_SUCCESS
    assert [gsr.getData(i, A["profile_velocity"], 4) for i, _ in BUS] == [10, 20, 30, 40]
    # the e-manual's Bulk Read example: voltage of ID 1, temperature of ID 2
    gbr = GroupBulkRead(port, ph)
    gbr.addParam(1, A["present_input_voltage"], 2)
    gbr.addParam(2, A["present_temperature"], 1)
    gbr.addParam(3, A["model_number"], 2)
    assert gbr.txRxPacket() == COMM_SUCCESS
    assert gbr.getData(1, A["present_input_voltage"], 2) == 120
    assert gbr.getData(2, A["present_temperature"], 1) == 30
    assert gbr.getData(3, A["model_number"], 2) == 1110


def test_sync_read_replies_in_requested_order(bus):
    emu, port, ph = bus
    port.clearPort()
    port.writePort(p.sync_read(A["id"], 1, [3, 1, 4]))
    raw = b""
    deadline = time.monotonic() + 1.0
    while len(raw) < 3 * 12 and time.monotonic() < deadline:
        raw += port.readPort(64)
    parser = p.PacketParser()
    assert [(s.id, s.data) for s in parser.feed(raw)] == [(3, b"\x03"), (1, b"\x01"), (4, b"\x04")]


def test_reboot_resets_ram_and_multi_turn(bus):
    emu, port, ph = bus
    ph.write1ByteTxRx(port, 1, A["operating_mode"], ct.OP_EXT_POSITION)
    with emu.lock:
        emu.servo(1).x = emu.servo(1).xt = 3 * 4096 + 100.0  # three turns and a bit
    ph.write1ByteTxRx(port, 1, A["led"], 1)
    ph.write1ByteTxRx(port, 1, A["torque_enable"], 1)
    assert ph.read4ByteTxRx(port, 1, A["present_position"])[0] == 3 * 4096 + 100
    t_reboot = emu.virtual_time()
    assert ph.reboot(port, 1) == (COMM_SUCCESS, 0)
    res = ph.ping(port, 1)[1]
    if emu.virtual_time() < t_reboot + REBOOT_S:  # certainly processed while booting
        assert res == COMM_RX_TIMEOUT
    wait_virtual(emu, REBOOT_S)
    assert ph.ping(port, 1)[1] == COMM_SUCCESS
    assert ph.read1ByteTxRx(port, 1, A["led"])[0] == 0
    assert ph.read1ByteTxRx(port, 1, A["torque_enable"])[0] == 0
    assert ph.read1ByteTxRx(port, 1, A["operating_mode"])[0] == ct.OP_EXT_POSITION  # EEPROM kept
    assert ph.read4ByteTxRx(port, 1, A["present_position"])[0] == 100  # within one revolution


def test_status_return_level(bus):
    emu, port, ph = bus
    assert ph.write1ByteTxRx(port, 3, A["status_return_level"], 1) == (COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 3, A["led"], 1)[0] == COMM_RX_TIMEOUT  # executed, not answered
    assert ph.read1ByteTxRx(port, 3, A["led"]) == (1, COMM_SUCCESS, 0)
    ph.write1ByteTxOnly(port, 3, A["status_return_level"], 0)
    assert ph.read1ByteTxRx(port, 3, A["led"])[1] == COMM_RX_TIMEOUT
    # ping is always answered: within 3 tries, as the driver retries, since a reply now and then
    # misses the SDK's 34 ms window on a loaded host (CI, 2026-12-25); a mute servo fails all three
    assert COMM_SUCCESS in [ph.ping(port, 3)[1] for _ in range(3)]


def test_heap_frozen_and_gil_switched_often_while_an_emulator_runs():
    """The servos answer from a thread of this process: a full collection would stall them past
    the SDK's timeout, so the heap is frozen from the first start() to the last stop(); the SDK
    busy-waits for their replies, so the GIL's switch interval is cut meanwhile, then restored."""
    assert gc.get_freeze_count() == 0, "frozen before: an earlier test left an emulator running"
    host = sys.getswitchinterval()
    fast = min(emulator.SWITCH_INTERVAL_S, host)
    with Emulator(BUS[:1]):
        n = gc.get_freeze_count()
        assert n > 0 and sys.getswitchinterval() == pytest.approx(fast)
        with Emulator(BUS[1:2]):
            assert gc.get_freeze_count() >= n
        assert gc.get_freeze_count() >= n  # the first one still runs
        assert sys.getswitchinterval() == pytest.approx(fast)
    assert gc.get_freeze_count() == 0 and sys.getswitchinterval() == host
    emu = Emulator(BUS[:1])
    emu.stop()  # never started: nothing to unfreeze, the count stays at zero
    emu.start()
    emu.stop()
    emu.stop()  # twice: counted once
    assert gc.get_freeze_count() == 0
    with Emulator(BUS[:1]):
        assert gc.get_freeze_count() > 0
    assert gc.get_freeze_count() == 0  # a double count would leave it frozen here


def test_baud_rate_mismatch_is_silence():
    with Emulator(BUS[:1]) as emu:
        port, ph = open_sdk(emu, baud=1_000_000)
        assert ph.ping(port, 1)[1] == COMM_RX_TIMEOUT
        port.setBaudRate(57600)
        assert ph.ping(port, 1)[1] == COMM_SUCCESS
        port.closePort()


# -- motion ---------------------------------------------------------------------------------
def trapezoid_time(d, v, a):
    return d / v + v / a if d >= v * v / a else 2 * math.sqrt(d / a)


def test_trapezoid_profile_in_virtual_time(bus):
    emu, port, ph = bus
    pv, pa, goal = 100, 20, 3 * 4096
    ph.write4ByteTxRx(port, 2, A["profile_velocity"], pv)
    ph.write4ByteTxRx(port, 2, A["profile_acceleration"], pa)
    ph.write1ByteTxRx(port, 2, A["operating_mode"], ct.OP_EXT_POSITION)
    ph.write1ByteTxRx(port, 2, A["torque_enable"], 1)
    t_pre = emu.virtual_time()
    assert ph.write4ByteTxRx(port, 2, A["goal_position"], goal) == (COMM_SUCCESS, 0)
    t0, vmax, samples = emu.virtual_time(), 0, []
    gsr = GroupSyncRead(port, ph, A["moving"], 14)  # moving .. present position
    gsr.addParam(2)
    lost = 0
    while True:
        # about 2500 polls in one motion on an idle host: one lost to a host stall is retried, as
        # the driver does; the emulator's replies are checked exactly in the tests above
        for _ in range(5):
            if (res := gsr.txRxPacket()) == COMM_SUCCESS:
                break
            lost += 1
        assert res == COMM_SUCCESS
        t = emu.virtual_time()
        moving = gsr.getData(2, A["moving"], 1)
        status = gsr.getData(2, A["moving_status"], 1)
        vel = ct.decode(ct.encode(gsr.getData(2, A["present_velocity"], 4), 4), signed=True)
        pos = ct.decode(ct.encode(gsr.getData(2, A["present_position"], 4), 4), signed=True)
        vmax = max(vmax, vel)
        samples.append((t, pos))
        if not moving:
            break
        assert status & ct.MS_PROFILE_ONGOING and status & 0x30 == ct.MS_PROFILE_TRAP
    expected = trapezoid_time(goal, pv * ct.VEL_UNIT_TICKS_S, pa * ct.ACC_UNIT_TICKS_S2)
    poll = max(b[0] - a[0] for a, b in zip(samples, samples[1:]))
    assert pos == goal  # exactly on the goal, not one tick off
    assert status & ct.MS_IN_POSITION
    # the goal was taken between t_pre and t0; the end is seen within two polls (virtual s)
    assert expected <= t - t_pre <= expected + (t0 - t_pre) + 2 * poll
    assert vmax <= pv  # never faster than Profile Velocity
    assert all(b[1] >= a[1] for a, b in zip(samples, samples[1:]))  # monotone, no overshoot
    # a stall now and then, not a failing bus: CI's loaded host polled 127 times and lost 6
    # (2026-12-25); a bus losing one packet in five would lose a quarter of the polls
    assert lost <= max(2, len(samples) // 10), (lost, len(samples))


def test_profile_zero_means_velocity_limit_step(bus):
    emu, port, ph = bus
    ph.write1ByteTxRx(port, 1, A["operating_mode"], ct.OP_EXT_POSITION)
    ph.write1ByteTxRx(port, 1, A["torque_enable"], 1)
    ph.write4ByteTxRx(port, 1, A["goal_position"], 4096)
    wait_virtual(emu, 0.2)
    vel = ph.read4ByteTxRx(port, 1, A["present_velocity"])[0]
    assert vel == 230  # XM540-W150 Velocity Limit, infinite acceleration
    assert ph.read1ByteTxRx(port, 1, A["moving_status"])[0] & 0x30 == ct.MS_PROFILE_NONE


def test_profile_step_invariants(rng):
    """Seeded random cases: limits held, goal reached exactly, result independent of the step."""
    for _ in range(80):
        x0, goal = rng.uniform(-5000, 5000, 2)
        v0 = rng.uniform(-3000, 3000)
        vmax, amax = rng.uniform(100, 4000), rng.uniform(200, 20000)
        x, v, xs, vs, t = x0, v0, [x0], [v0], 0.0
        while (x != goal or v != 0.0) and t < 100:
            x, v = profile_step(x, v, goal, vmax, amax, 1e-3)
            xs.append(x), vs.append(v)
            t += 1e-3
        assert x == goal and v == 0.0
        vs = np.array(vs)
        assert np.all(np.abs(vs[1:]) <= max(vmax, abs(v0)) * (1 + 1e-9))
        assert np.all(np.abs(np.diff(vs)) <= amax * 1e-3 * (1 + 1e-6) + 1e-9)
        xb, vb = profile_step(x0, v0, goal, vmax, amax, 0.37)
        xc, vc = x0, v0
        for _ in range(37):
            xc, vc = profile_step(xc, vc, goal, vmax, amax, 0.01)
        assert xb == pytest.approx(xc, abs=1e-6) and vb == pytest.approx(vc, abs=1e-6)


def test_velocity_override_keeps_velocity_continuous():
    x, v = profile_step(0.0, 0.0, 10_000.0, 1000.0, 2000.0, 1.0)  # cruising at 1000 ticks/s
    assert v == pytest.approx(1000.0)
    x2, v2 = profile_step(x, v, 0.0, 1000.0, 2000.0, 0.01)  # new goal behind: decelerate, no jump
    assert v2 == pytest.approx(1000.0 - 20.0) and x2 > x


# -- bus watchdog ---------------------------------------------------------------------------
def test_bus_watchdog_stops_and_locks_goals(bus):
    emu, port, ph = bus
    ph.write1ByteTxRx(port, 1, A["operating_mode"], ct.OP_EXT_POSITION)
    ph.write4ByteTxRx(port, 1, A["profile_velocity"], 50)
    ph.write1ByteTxRx(port, 1, A["torque_enable"], 1)
    t0 = emu.virtual_time()
    ph.write4ByteTxRx(port, 1, A["goal_position"], 100_000)
    ph.write1ByteTxRx(port, 1, A["bus_watchdog"], 5)  # 100 ms
    t1 = emu.virtual_time()
    wait_virtual(emu, 0.5)  # the host says nothing for 500 ms
    assert ph.read1ByteTxRx(port, 1, A["bus_watchdog"])[0] == 0xFF  # -1: watchdog error
    stop = ph.read4ByteTxRx(port, 1, A["present_position"])[0]
    assert 0 < stop <= 50 * ct.VEL_UNIT_TICKS_S * (t1 - t0 + 0.1) + 1  # moved until 100 ms after the last packet
    assert ph.read1ByteTxRx(port, 1, A["moving"])[0] == 0
    assert ph.read4ByteTxRx(port, 1, A["goal_position"])[0] == stop
    assert ph.write4ByteTxRx(port, 1, A["goal_position"], 200)[1] == p.ERR_DATA_RANGE  # e-manual
    assert ph.write1ByteTxRx(port, 1, A["bus_watchdog"], 5)[1] == p.ERR_DATA_RANGE
    assert ph.write1ByteTxRx(port, 1, A["bus_watchdog"], 0) == (COMM_SUCCESS, 0)  # clears
    assert ph.write4ByteTxRx(port, 1, A["goal_position"], 200) == (COMM_SUCCESS, 0)


def test_bus_watchdog_idle_with_torque_off(bus):
    emu, port, ph = bus
    ph.write1ByteTxRx(port, 2, A["bus_watchdog"], 1)
    wait_virtual(emu, 0.3)
    assert ph.read1ByteTxRx(port, 2, A["bus_watchdog"])[0] == 1


# -- faults ---------------------------------------------------------------------------------
def test_fault_spec_parsing():
    f = FaultSpec.parse("late:id=1,delay_ms=50")
    assert (f.kind, f.id, f.delay_ms) == ("late", 1, 50.0) and str(f) == "late:id=1,delay_ms=50"
    assert FaultSpec.parse("powerloss:after_s=2") == FaultSpec("powerloss", after_s=2.0)
    assert FaultSpec.parse("crc:id=3,every=5").every == 5
    for bad, msg in (("melt:id=1", "unknown kind"), ("late:id=1", "delay_ms"), ("crc:id=x", "must be a number"),
                     ("stuck:delay_ms=3", "not one of"), ("crc:every=0", "every"), ("noreply:p=2", "p must")):
        with pytest.raises(EmulatorError, match=msg):
            FaultSpec.parse(bad)
    with pytest.raises(EmulatorError, match="no servo with id 9"):
        Emulator(BUS, faults=["noreply:id=9"])
    with pytest.raises(EmulatorError, match="rng"):
        Emulator(BUS, faults=["crc:p=0.5"])


def test_comm_faults():
    with Emulator(BUS, faults=["noreply:id=2", "crc:id=3,every=2", "late:id=4,delay_ms=60"]) as emu:
        port, ph = open_sdk(emu)
        assert ph.ping(port, 1)[1] == COMM_SUCCESS
        assert ph.ping(port, 2)[1] == COMM_RX_TIMEOUT
        assert ph.write1ByteTxRx(port, 2, A["led"], 1)[0] == COMM_RX_TIMEOUT
        assert emu.item(2, "led") == 1  # executed, only the status packet is lost
        assert [ph.ping(port, 3)[1] for _ in range(4)] == [COMM_SUCCESS, COMM_RX_CORRUPT] * 2
        assert ph.ping(port, 4)[1] == COMM_RX_TIMEOUT  # beyond the SDK's 34 ms
        raw, deadline = b"", time.monotonic() + 2.0
        while not raw and time.monotonic() < deadline:  # ... the status packet comes later
            raw = port.readPort(64)
            time.sleep(0.005)
        while len(raw) < 14:
            raw += port.readPort(64)
        assert p.decode(raw[:14]).id == 4
        port.closePort()


def test_probabilistic_fault_is_reproducible_with_a_seed():
    def run(seed):
        with Emulator(BUS[:1], faults=["crc:p=0.5"], rng=np.random.default_rng(seed)) as emu:
            port, ph = open_sdk(emu)
            out = [ph.ping(port, 1)[1] for _ in range(12)]
            port.closePort()
            return out
    a = run(3)
    assert a == run(3) and COMM_RX_CORRUPT in a and COMM_SUCCESS in a


@pytest.mark.parametrize("kind,bit,torque_after", [("overload", 0x20, 0), ("overheat", 0x04, 0),
                                                   ("voltage", 0x01, 1)])
def test_hardware_faults_set_the_alert_bit(kind, bit, torque_after):
    with Emulator(BUS, time_scale=10.0) as emu:
        port, ph = open_sdk(emu)
        ph.write1ByteTxRx(port, 2, A["torque_enable"], 1)
        assert ph.ping(port, 2)[2] == 0
        t_fault = emu.virtual_time() + 2.0  # after_s counts from start(); 0.2 real s at 10x
        emu.inject(f"{kind}:id=2,after_s={t_fault:.3f}")
        assert ph.ping(port, 2)[2] == 0  # before the fault ...
        assert emu.virtual_time() < t_fault  # ... as the clock proves (a host stalled for 0.2 s fails here)
        wait_virtual(emu, t_fault + 0.1 - emu.virtual_time())
        assert ph.ping(port, 2)[2] & p.ALERT_BIT
        assert ph.read1ByteTxRx(port, 1, A["led"])[2] == 0  # the other servos are fine
        value, res, err = ph.read1ByteTxRx(port, 2, A["hardware_error_status"])
        assert (value, err) == (bit, p.ALERT_BIT)
        assert ph.read1ByteTxRx(port, 2, A["torque_enable"])[0] == torque_after  # Shutdown(63) = 0x34
        if kind == "overheat":
            assert ph.read1ByteTxRx(port, 2, A["present_temperature"])[0] > 80
        ph.write1ByteTxRx(port, 2, A["torque_enable"], 1)
        assert ph.read1ByteTxRx(port, 2, A["torque_enable"])[0] == torque_after  # only a reboot re-enables
        ph.reboot(port, 2)
        wait_virtual(emu, REBOOT_S)
        assert ph.read1ByteTxRx(port, 2, A["hardware_error_status"]) == (0, COMM_SUCCESS, 0)  # reboot clears
        port.closePort()


def test_powerloss_resets_ram_and_loses_turns():
    with Emulator(BUS, time_scale=10.0, operating_mode=ct.OP_EXT_POSITION, initial_ticks={1: 2 * 4096 + 7}) as emu:
        port, ph = open_sdk(emu)
        ph.write1ByteTxRx(port, 1, A["torque_enable"], 1)
        ph.write4ByteTxRx(port, 1, A["profile_velocity"], 77)
        assert ph.read4ByteTxRx(port, 1, A["present_position"])[0] == 2 * 4096 + 7
        cut = round(emu.virtual_time(), 3)
        emu.inject(f"powerloss:after_s={cut:.3f},off_s=10")  # 1 real s off at 10x
        res = ph.ping(port, 1)[1]
        assert emu.virtual_time() < cut + 10  # the ping went out while the power was off ...
        assert res == COMM_RX_TIMEOUT  # ... and got no answer
        wait_virtual(emu, cut + 10 - emu.virtual_time())  # back on at after_s + off_s, however late noticed
        assert ph.read1ByteTxRx(port, 1, A["torque_enable"]) == (0, COMM_SUCCESS, 0)
        assert ph.read4ByteTxRx(port, 1, A["profile_velocity"])[0] == 0
        assert ph.read4ByteTxRx(port, 1, A["present_position"])[0] == 7
        assert ph.read1ByteTxRx(port, 1, A["operating_mode"])[0] == ct.OP_EXT_POSITION
        port.closePort()


def test_powerloss_noticed_late_still_ends_at_after_s_plus_off_s():
    # the bus thread notices a fault at its next tick; on a loaded host that can be a second
    # (virtual) late, and the servo must not stay dark for that second more (CI, 2026-12-18)
    emu = Emulator(BUS, time_scale=10.0)
    emu.inject("powerloss:id=1,after_s=1,off_s=3")
    with emu.lock:
        emu._tick(0.5)
        assert emu.servo(1).mute_until == -math.inf  # not yet
        emu._tick(2.5)  # 1.5 s late
        s = emu.servo(1)
        assert (s.mute_until, s.boot_t) == (4.0, 4.0)
        assert emu.servo(2).mute_until == -math.inf  # id=1 only
        emu._tick(4.0)
        assert not s.torque and s.t == 4.0


def test_stuck_joint_builds_a_following_error():
    with Emulator(BUS, time_scale=10.0, operating_mode=ct.OP_EXT_POSITION, faults=["stuck:id=3,after_s=0"]) as emu:
        port, ph = open_sdk(emu)
        ph.write4ByteTxRx(port, 3, A["profile_velocity"], 100)
        ph.write1ByteTxRx(port, 3, A["torque_enable"], 1)
        ph.write4ByteTxRx(port, 3, A["goal_position"], 2000)
        wait_virtual(emu, 0.5)
        assert ph.read4ByteTxRx(port, 3, A["present_position"])[0] == 0
        assert ph.read4ByteTxRx(port, 3, A["position_trajectory"])[0] > 500
        assert ph.read1ByteTxRx(port, 3, A["moving_status"])[0] & ct.MS_FOLLOWING_ERROR
        port.closePort()


# -- CLI ------------------------------------------------------------------------------------
def test_rigtwin_emulate_serves_a_link(tmp_path):
    link = tmp_path / "dxl"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen([sys.executable, "-m", "rigtwin", "emulate", "--rig", RIG_YAML,
                             "--link", str(link), "--fault", "noreply:id=4"],
                            cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert str(link) in line and "/dev/pts/" in line and "noreply:id=4" in line
        port = PortHandler(str(link))
        assert port.openPort() and port.setBaudRate(4_000_000)
        ph = PacketHandler(2.0)
        assert ph.ping(port, 1)[:2] == (1130, COMM_SUCCESS)
        assert ph.ping(port, 4)[1] == COMM_RX_TIMEOUT
        port.closePort()
    finally:
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    assert not link.exists() and not link.is_symlink()


def test_rigtwin_emulate_bad_fault_is_one_line_error(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "rigtwin", "emulate", "--rig", RIG_YAML,
                           "--link", str(tmp_path / "dxl"), "--fault", "melt:id=1"],
                          env=dict(os.environ, PYTHONPATH=str(REPO)), capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "unknown kind 'melt'" in proc.stderr
