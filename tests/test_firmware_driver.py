"""DynamixelBus (dynamixel-sdk) against the emulator: set-up checks, limits, tracking, and every
injected fault ending in retries or a safe stop whose message names the servo and the fault."""
import dataclasses
import math
import time

import numpy as np
import pytest

from firmware_bridge import control_table as ct
from firmware_bridge.driver import DriverError, DynamixelBus, LimitError, PortError, ServoFault
from firmware_bridge.emulator import Emulator

TIME_SCALE = 10.0  # virtual (servo) seconds per real second


@pytest.fixture
def emu(rig):
    with Emulator(rig, time_scale=TIME_SCALE) as e:
        yield e


def connect(rig, emu, **kw):
    kw.setdefault("watchdog_s", 2.0)  # 200 ms real at 10x: never trips in these tests
    return DynamixelBus(rig, emu.port_path, **kw).connect()


def torques(emu):
    return [emu.item(i, "torque_enable") for i in sorted(emu.servos)]


def wait_virtual(emu, seconds):
    t = emu.virtual_time() + seconds
    while emu.virtual_time() < t:
        time.sleep(0.002)


def expect_fault(bus, emu, fault, joint, dxl_id, *words, call=None):
    with pytest.raises(ServoFault) as ei:
        for _ in range(200):
            (call or bus.read_state)()
            time.sleep(0.002)
    e = ei.value
    msg = str(e)
    assert (e.fault, e.joint, e.id) == (fault, joint, dxl_id), msg
    assert f"servo {joint} (ID {dxl_id})" in msg and "safe stop" in msg, msg
    for w in words:
        assert w in msg, msg
    assert not bus.enabled
    return msg


# -- units and set-up -----------------------------------------------------------------------
def test_joint_tick_conversion(rig):
    servos = list(rig.bus.servos)
    servos[0] = dataclasses.replace(servos[0], zero_offset_ticks=123, gear_ratio=50.0)
    bus = DynamixelBus(dataclasses.replace(rig, bus=dataclasses.replace(rig.bus, servos=tuple(servos))), "/dev/null")
    q = np.radians([10.0, 90.0, 180.0, 90.0])
    ticks = bus.ticks_from_joint(q)
    assert ticks.tolist() == [123 + round(50 * 4096 / 36), 10240, 20480, -10240]  # light_incl: direction -1
    assert np.allclose(bus.joint_from_ticks(ticks), q, atol=math.pi / 4096 / 10)
    assert bus._joint_vel(100, servos[3]) == pytest.approx(-100 * 0.229 * 2 * math.pi / 60 / 10)


def test_missing_port_is_a_clear_error(rig):
    with pytest.raises(PortError, match="/dev/no-such-adapter"):
        DynamixelBus(rig, "/dev/no-such-adapter").connect()


def test_missing_servo_named(rig):
    with Emulator(rig.bus.servos[:3], baud_rate=rig.bus.baud_rate) as emu:
        with pytest.raises(ServoFault, match=r"light_incl \(ID 4\): no answer to ping") as ei:
            connect(rig, emu)
        assert ei.value.fault == "missing" and "4000000" in str(ei.value)


def test_wrong_model_named(rig):
    specs = [(s.id, "XH540-W270" if s.id == 3 else s.model) for s in rig.bus.servos]
    with Emulator(specs, baud_rate=rig.bus.baud_rate) as emu:
        with pytest.raises(ServoFault, match=r"light_rail \(ID 3\): model number 1100 \(XH540-W270\).*XM540-W150"):
            connect(rig, emu)


def test_wrong_baud_rate_is_silence(rig):
    with Emulator(rig, baud_rate=1_000_000) as emu:
        with pytest.raises(ServoFault, match=r"camera_rail \(ID 1\): no answer to ping .* 4000000 bit/s"):
            connect(rig, emu)


def test_profile_margin_sets_a_backstop_profile(rig):
    with Emulator(rig) as emu:
        connect(rig, emu, profile_margin=1.2)
        for s, j in zip(rig.bus.servos, rig.joints):
            pv = emu.item(s.id, "profile_velocity")
            assert pv * ct.VEL_UNIT_TICKS_S >= j.vel * ct.ticks_per_rad(s.gear_ratio)
            assert emu.item(s.id, "velocity_limit") >= pv and emu.item(s.id, "profile_acceleration") > 0


def test_connect_configures_eeprom_with_torque_off(rig):
    # factory servos (position mode, low velocity limit), one with torque on
    with Emulator(rig.bus.servos, baud_rate=rig.bus.baud_rate) as emu:
        with emu.lock:
            emu.servo(2).write(ct.addr("torque_enable"), b"\x01", emu.virtual_time())
        bus = connect(rig, emu, watchdog_s=0.5)
        for s, j in zip(rig.bus.servos, rig.joints):
            assert emu.item(s.id, "operating_mode") == ct.OP_EXT_POSITION
            assert emu.item(s.id, "drive_mode") == 0
            assert emu.item(s.id, "bus_watchdog") == 25
            # default: the servos' own profile off, so they track the streamed setpoints
            assert emu.item(s.id, "profile_velocity") == 0 and emu.item(s.id, "profile_acceleration") == 0
            vl = emu.item(s.id, "velocity_limit")
            assert vl * ct.VEL_UNIT_TICKS_S >= j.vel * ct.ticks_per_rad(s.gear_ratio)  # never slower than the rig
        assert emu.item(2, "torque_enable") == 0  # switched off to unlock the EEPROM
        bus.close()


def test_joint_too_fast_for_the_motor(rig):
    joints = list(rig.joints)
    joints[1] = dataclasses.replace(joints[1], vel=math.radians(40.0))  # 400 deg/s of the motor: 67 rev/min
    fast = dataclasses.replace(rig, joints=tuple(joints))
    with Emulator(rig) as emu:
        with pytest.raises(DriverError, match=r"camera_incl \(ID 2\): joint speed 40 deg/s .* XM540-W150"):
            DynamixelBus(fast, emu.port_path).connect()


# -- goals and tracking ---------------------------------------------------------------------
def test_goals_checked_against_rig_limits(rig, emu):
    bus = connect(rig, emu)
    bus.enable()
    before = [emu.item(i, "goal_position") for i in range(1, 5)]
    q = rig.home.copy()
    q[1] = math.radians(200.0)
    with pytest.raises(LimitError, match=r"camera_incl \(ID 2\) 200.000 deg lies outside the joint limits \[4, 176\]"):
        bus.write_goals(q)
    q = rig.home.copy()
    q[2] = rig.upper[2] + 1e-6
    with pytest.raises(LimitError, match="light_rail"):
        bus.write_goals(q)
    with pytest.raises(LimitError, match="not finite"):
        bus.write_goals([0.0, math.nan, 0.0, 1.0])
    with pytest.raises(LimitError, match="shape"):
        bus.write_goals([0.0, 1.0])
    assert [emu.item(i, "goal_position") for i in range(1, 5)] == before  # nothing was sent
    bus.close()


def test_tracking_reaches_goal_within_one_tick(rig, patient_sdk, emu):
    bus = connect(rig, emu, profile_margin=1.2)  # a jump to a far goal: the backstop profile moves it
    st = bus.read_state()
    assert np.allclose(st.q, rig.home, atol=2 * math.pi / 4096 / 10)
    bus.enable()
    goal = np.clip(rig.home + np.array([0.2, -0.3, 0.25, 0.3]), rig.lower, rig.upper)
    bus.write_goals(goal)
    t0, peak, polls = emu.virtual_time(), np.zeros(4), 0
    while True:
        st = bus.read_state()
        polls += 1
        peak = np.maximum(peak, np.abs(st.dq))
        if not st.moving.any():
            break
        assert emu.virtual_time() - t0 < 10, "never arrived"
    tick = np.array([2 * math.pi / 4096 / s.gear_ratio for s in rig.bus.servos])
    assert np.all(np.abs(st.q - goal) <= tick)  # within one encoder tick
    assert st.ticks.tolist() == bus.ticks_from_joint(goal).tolist()
    assert np.all(st.moving_status & ct.MS_IN_POSITION)
    assert np.all(peak <= rig.vel * bus.profile_margin * 1.01)  # the servo profile caps the speed
    # the profile it moved on: Profile Velocity is the rig's joint speed times the margin, rounded up
    # to one unit, or the factory Velocity Limit where that is lower (the W270s here). The polled
    # speeds cannot show it: at 10x virtual time the moves last 40-60 ms real, 15-47 polls on an
    # idle host and 3 on CI's loaded one (2026-12-25), none of them in the cruise
    unit = np.array([ct.VEL_UNIT_TICKS_S / ct.ticks_per_rad(s.gear_ratio) for s in rig.bus.servos])
    rated = np.array([ct.VELOCITY_LIMIT_DEFAULT[s.model] for s in rig.bus.servos]) * unit
    prof = np.array([emu.item(s.id, "profile_velocity") for s in rig.bus.servos]) * unit
    want = np.minimum(rig.vel * bus.profile_margin, rated)
    assert np.all((prof >= want - 1e-12) & (prof < want + unit)), (prof, want)
    assert np.all(prof > 0.5 * rig.vel)
    # the emulator injects no faults, but its servos answer from a thread of this process, and a
    # reply now and then missed the SDK's own 34 ms window: one retry of a polling Sync Read in 2 of
    # 18 runs of this test alone on an idle 2-core machine (15-47 polls a run; 2026-12-18), 4 of 12
    # polls on CI (2026-12-25); the window is now 202 ms (patient_sdk). The driver retries a miss
    # (at most 2 per transaction); a lossy bus would retry every poll, so the bound is a quarter of
    # the polls (and 2 where a loaded host leaves few polls)
    assert bus.stats["retries"] <= max(2, polls // 4), (bus.stats, polls)
    bus.close()


def test_streamed_setpoints(rig, emu):
    """Setpoints streamed every cycle (as the executor will): the servos follow closely."""
    bus = connect(rig, emu)
    bus.enable()
    q0 = bus.read_state().q
    step = np.array([1, -1, 1, 1]) * rig.vel * 0.5 * rig.bus.cycle_s  # half speed, per servo cycle
    for k in range(1, 40):
        bus.write_goals(q0 + k * step)
        st = bus.read_state()
        wait_virtual(emu, rig.bus.cycle_s)
    final = q0 + 39 * step
    # profile off (default): the servo is at most about one cycle's step behind the setpoint
    assert np.all(np.abs(st.q - final) < 2 * np.abs(step))
    bus.close()


# -- faults: retries or safe stop -----------------------------------------------------------
def test_crc_errors_now_and_then_are_retried(rig, emu):
    bus = connect(rig, emu)
    emu.inject("crc:id=3,every=3")
    for _ in range(12):
        bus.read_state()
    assert bus.stats["retries"] >= 3


def test_crc_errors_always_stop(rig, emu):
    bus = connect(rig, emu, retries=2)
    bus.enable()
    emu.inject("crc:id=3")
    expect_fault(bus, emu, "corrupt", "light_rail", 3, "CRC", "after 3 attempts")
    assert torques(emu) == [0, 0, 0, 0]


def test_no_reply_stops(rig, emu):
    bus = connect(rig, emu)
    bus.enable()
    emu.inject("noreply:id=2")
    expect_fault(bus, emu, "timeout", "camera_incl", 2, "no status packet (timeout)")
    assert torques(emu) == [0, 0, 0, 0]  # broadcast torque off reaches the silent servo too


def test_no_reply_at_connect_is_missing(rig):
    with Emulator(rig, faults=["noreply:id=1"]) as emu:
        with pytest.raises(ServoFault, match=r"camera_rail \(ID 1\): no answer to ping"):
            connect(rig, emu)


def test_late_reply_within_timeout_is_fine(rig, emu):
    bus = connect(rig, emu)
    emu.inject("late:id=1,delay_ms=5")
    for _ in range(3):
        assert bus.read_state().q.shape == (4,)  # 5 ms late: inside the SDK's 34 ms timeout


def test_late_reply_beyond_timeout_stops(rig, emu):
    bus = connect(rig, emu, retries=1)
    bus.enable()
    emu.inject("late:id=4,delay_ms=200")
    expect_fault(bus, emu, "timeout", "light_incl", 4, "timeout", "after 2 attempts")


@pytest.mark.parametrize("kind,joint,dxl_id,words", [
    ("overload", "camera_incl", 2, ("overload error (bit 5)", "reboot")),
    ("overheat", "light_incl", 4, ("overheating error (bit 2)",)),
])
def test_hardware_error_stops_with_decoded_bits(rig, emu, kind, joint, dxl_id, words):
    bus = connect(rig, emu)
    bus.enable()
    bus.write_goals(bus.read_state().q)
    emu.inject(f"{kind}:id={dxl_id}")
    expect_fault(bus, emu, "hardware_error", joint, dxl_id, "hardware error", *words)
    assert torques(emu) == [0, 0, 0, 0]
    # a reboot clears it; the servo answers again without the alert bit
    bus.reboot(joint)
    assert emu.item(dxl_id, "hardware_error_status") == 0
    assert bus.read_state().hardware_error.tolist() == [0, 0, 0, 0]


def test_alert_bit_on_a_write_stops(rig, emu):
    bus = connect(rig, emu)
    emu.inject("overload:id=1")
    expect_fault(bus, emu, "hardware_error", "camera_rail", 1, "overload", call=bus.enable)


def test_power_loss_detected_as_torque_lost(rig):
    with Emulator(rig, time_scale=TIME_SCALE) as emu:
        bus = connect(rig, emu)
        bus.enable()
        emu.inject(f"powerloss:after_s={emu.virtual_time():.3f}")
        msg = expect_fault(bus, emu, "torque_lost", "camera_rail", 1, "power loss", "re-home")
        assert "multi-turn" in msg


def test_stuck_joint_is_a_following_error(rig, emu):
    bus = connect(rig, emu)
    bus.enable()
    emu.inject("stuck:id=2")
    goal = bus.read_state().q + np.array([0.0, 0.2, 0.0, 0.0])

    def move():
        bus.write_goals(goal)
        bus.read_state()
    expect_fault(bus, emu, "following_error", "camera_incl", 2, "following error", "stuck", call=move)
    assert torques(emu) == [0, 0, 0, 0]


def test_bus_watchdog_stops_a_silent_host(rig, emu):
    bus = connect(rig, emu, watchdog_s=0.1)  # 5 units, 100 ms of servo time
    bus.enable()
    wait_virtual(emu, 0.5)  # the host stalls
    assert [emu.item(i, "bus_watchdog") for i in range(1, 5)] == [-1] * 4
    expect_fault(bus, emu, "watchdog", "camera_rail", 1, "bus watchdog expired", "0.1 s")
    bus.close()  # the port is held exclusively until closed
    # connecting again clears the watchdog error
    bus = connect(rig, emu, watchdog_s=None)
    assert [emu.item(i, "bus_watchdog") for i in range(1, 5)] == [0] * 4
    bus.close()
