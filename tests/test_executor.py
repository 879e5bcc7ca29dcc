"""`rigtwin run` (firmware_bridge.executor): emulated and simulated runs of small plans in scaled
virtual time, kill -9 and Ctrl-C then --resume, camera backends, clear errors.

The emulator always runs in this (the test) process and the executor, where timing or signals
matter, in a subprocess, as on the rig: in one process the emulator's thread and the executor
would share the GIL, and a thread waiting for the GIL waits up to 5 ms, half a virtual second
at X = 100."""
import itertools
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from firmware_bridge import control_table as ct
from firmware_bridge.driver import DynamixelBus
from firmware_bridge.emulator import Emulator
from firmware_bridge.executor import CollisionError, ExecutorError, SimBackend, execute
from firmware_bridge.journal import Journal, JournalError, read_journal
from rigtwin.cli import main
from twin.planner.collision import RigCollider
from twin.planner.rig import load_rig
from twin.simulator.scene import load_scene
from twin.planner.timeline import configuration_shooting_s

REPO = Path(__file__).resolve().parent.parent
RIGTWIN = [sys.executable, "-m", "rigtwin"]


def make_plan(folder, n_views, n_lights, extra=("--no-calibration",)):
    """A motion-only plan by default (the calibration stages are tested in test_session.py)."""
    assert main(["plan", "--pattern", "fibonacci", "--n-views", str(n_views), "--n-lights", str(n_lights),
                 "--out", str(folder), "--no-progress", *extra]) == 0
    return folder


@pytest.fixture(scope="module")
def plan50(tmp_path_factory):
    p = make_plan(tmp_path_factory.mktemp("plan50"), 11, 6)
    assert json.loads((p / "plan.json").read_text())["n_configurations"] == 50
    return p


@pytest.fixture(scope="module")
def plan6(tmp_path_factory):
    p = make_plan(tmp_path_factory.mktemp("plan6"), 3, 3)
    assert json.loads((p / "plan.json").read_text())["n_configurations"] == 6
    return p


def plan_targets(plan_dir) -> dict:
    return {c["id"]: np.array(c["joints"]) for c in json.loads((plan_dir / "plan.json").read_text())["configurations"]}


def plan_ids(plan_dir) -> list:
    return [c["id"] for c in json.loads((plan_dir / "plan.json").read_text())["configurations"]]


def journal_of(session) -> list:
    return read_journal(session / "journal.jsonl")[0]


def run_json(session) -> dict:
    return json.loads((session / "run.json").read_text())


def tick_errors(rig, reached, target) -> np.ndarray:
    """|reached - target| in encoder ticks, with the driver's joint <-> tick conversion."""
    k = np.array([ct.ticks_per_rad(s.gear_ratio) for s in rig.bus.servos])
    return np.abs(np.asarray(reached) - np.asarray(target)) * k


def start_run(plan, session, *args):
    return subprocess.Popen([*RIGTWIN, "run", str(plan), "--out", str(session), "--no-progress", *args],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_for_records(proc, session, n, timeout_s=60.0):
    """Wait until the journal of a running subprocess holds n records."""
    deadline = time.monotonic() + timeout_s
    while len(journal_of(session)) < n:
        if proc.poll() is not None:
            pytest.fail(f"run ended early ({proc.returncode}): {proc.stderr.read()}")
        if time.monotonic() > deadline:
            proc.kill()
            pytest.fail(f"no {n} journal records after {timeout_s} s")
        time.sleep(0.01)


def assert_each_once(session, plan):
    recs = journal_of(session)
    assert [r["id"] for r in recs] == plan_ids(plan)  # every configuration exactly once, in order
    for a, b in itertools.pairwise(recs):
        assert b["t_start"] >= a["t_end"] - 1e-9  # session time runs on across the resume


# -- the emulated 50-configuration run ---------------------------------------------------------
def test_emulated_run_of_50_configurations(plan50, rig, tmp_path):
    """Smoke + feature: 50 configurations on the emulated bus at 50x, every stop within one
    encoder tick, measured duration no shorter than the plan's BTF capture time and at most
    10 % longer.

    Why the measured time is close: the executor waits exactly the planned settle, download and shooting times
    on deadlines and streams every move for exactly its planned duration, so the measured time
    exceeds the plan only by the arrival wait after each move: the servos' lag behind the
    streamed setpoints (their own trapezoidal profile, 1.2 x the joint limits, about 0.2 s)
    plus one Sync Read for the moving flag, and host hiccups, which the time scale magnifies
    (a 1 ms stall is 50 ms of virtual time), as it does the servos' real-time Return Delay Time
    (4 x 0.5 ms per Sync Read, 0.1 s virtual). Measured on 2 cores: 0.3 s per configuration,
    15-17 s over the plan's 2119 s, +0.7-0.8 %; +1.3 % with a busy loop hogging one core.
    A configuration takes 42 s, 40 s of it shooting, so 2 % is 0.85 s of slack per configuration.
    But the figure is wall-clock time: with two other CPU-bound jobs on the 2 cores it came to
    +4.98 % (2026-12-18), so the bound is 10 %, which still fails an executor that repeats the
    shooting wait (+95 %); a shortened wait fails the lower bound, which no load can hide.
    """
    session = tmp_path / "s"
    x = 50.0
    with Emulator(rig, time_scale=x) as emu:
        proc = start_run(plan50, session, "--backend", "dynamixel", "--port", emu.port_path, "--camera", "none",
                         "--time-scale", str(x))
        _, err = proc.communicate(timeout=240)
    assert proc.returncode == 0, err
    res = run_json(session)
    assert (res["completed"], res["total"], res["faults"]) == (50, 50, [])
    targets = plan_targets(plan50)
    bus = DynamixelBus(rig, "unused")
    for r in journal_of(session):
        assert np.all(tick_errors(rig, r["joints_reached"], targets[r["id"]]) <= 1.0), r["id"]
        assert np.array_equal(bus.ticks_from_joint(r["joints_reached"]), bus.ticks_from_joint(targets[r["id"]]))
    assert res["max_tracking_error_rad"] <= 1 / ct.ticks_per_rad(10.0)
    m, p = res["measured_duration_s"], res["predicted_duration_s"]
    assert p == pytest.approx(json.loads((plan50 / "plan_details.json").read_text())["timeline"]["btf_s"], rel=1e-12)
    assert p * (1 - 1e-3) <= m <= p * 1.10, f"measured {m:.1f} s, predicted {p:.1f} s ({100 * (m / p - 1):+.2f} %)"


# -- kill -9, Ctrl-C, resume -------------------------------------------------------------------
def test_kill_9_then_resume_records_every_configuration_once(plan6, rig, tmp_path, rng):
    """Feature: kill -9 at a seeded random point of an emulated run, then --resume: the journal
    holds every configuration exactly once; the resume moves from where the servos stopped."""
    session, x = tmp_path / "s", 100.0
    with Emulator(rig, time_scale=x) as emu:
        proc = start_run(plan6, session, "--backend", "dynamixel", "--port", emu.port_path, "--camera", "none",
                         "--time-scale", str(x))
        wait_for_records(proc, session, int(rng.integers(1, 5)))
        time.sleep(rng.uniform(0.0, 0.4))  # a configuration takes about 0.44 s here
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=30)
        killed_at = len(journal_of(session))
        assert 1 <= killed_at < 6 and not (session / "run.json").exists()
        res = execute(plan6, session, backend="dynamixel", port=emu.port_path, camera="none", resume=True,
                      time_scale=x, progress=False)
    assert (res["status"], res["completed"], res["total"]) == ("completed", 6, 6)
    assert any("killed or crashed" in f for f in res["faults"])
    assert_each_once(session, plan6)
    targets = plan_targets(plan6)
    for r in journal_of(session):
        assert np.all(tick_errors(rig, r["joints_reached"], targets[r["id"]]) <= 1.0)


def test_ctrl_c_stops_safely_and_resume_completes(plan6, rig, tmp_path):
    """Feature: SIGINT to the run stops the motion (driver safe stop: torque off on every
    servo), exits 130 with one line, leaves a resumable journal; the resume completes."""
    session, x = tmp_path / "s", 100.0
    with Emulator(rig, time_scale=x) as emu:
        proc = start_run(plan6, session, "--backend", "dynamixel", "--port", emu.port_path, "--camera", "none",
                         "--time-scale", str(x))
        wait_for_records(proc, session, 2)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
        assert proc.returncode == 130, err
        lines = err.strip().splitlines()
        assert len(lines) == 1 and "interrupted" in lines[0] and "--resume" in lines[0], err
        assert "torque off" in lines[0]
        assert [emu.item(i, "torque_enable") for i in sorted(emu.servos)] == [0, 0, 0, 0]
        res = run_json(session)
        assert res["status"] == "interrupted" and 2 <= res["completed"] < 6
        out = execute(plan6, session, backend="dynamixel", port=emu.port_path, camera="none", resume=True,
                      time_scale=x, progress=False)
    assert out["completed"] == 6 and out["status"] == "completed"
    assert_each_once(session, plan6)


def test_torn_last_line_is_ignored_on_resume(plan6, tmp_path):
    """Exception: a journal cut in the middle of its 4th line (kill -9 during the write) resumes
    with the 4th configuration, and a corrupt line before the last one is refused."""
    session = tmp_path / "s"
    execute(plan6, session, backend="sim", camera="none", time_scale=2000.0, progress=False)
    path = session / "journal.jsonl"
    lines = path.read_bytes().split(b"\n")
    path.write_bytes(b"\n".join(lines[:3]) + b"\n" + lines[3][: len(lines[3]) // 2])
    (session / "run.json").unlink()
    recs, good = read_journal(path)
    assert len(recs) == 3 and good == len(b"\n".join(lines[:3])) + 1
    res = execute(plan6, session, backend="sim", camera="none", resume=True, time_scale=2000.0, progress=False)
    assert res["completed"] == 6
    assert_each_once(session, plan6)
    data = path.read_bytes().split(b"\n")
    path.write_bytes(b"\n".join([data[0], b"{garbage", *data[1:]]))
    with pytest.raises(JournalError, match="line 2 is corrupt"):
        Journal(path)


def test_resume_refuses_another_plan_and_fresh_run_refuses_a_session(plan6, tmp_path, capsys):
    """Exception: --resume against a plan whose plan.json differs (sha256 in session.json) and a
    run without --resume into a session folder are refused with one line, exit 2."""
    session = tmp_path / "s"
    assert main(["run", str(plan6), "--backend", "sim", "--camera", "none", "--out", str(session),
                 "--time-scale", "2000", "--no-progress"]) == 0
    other = tmp_path / "other"
    shutil.copytree(plan6, other)
    (other / "plan.json").write_text((plan6 / "plan.json").read_text() + "\n")
    capsys.readouterr()
    assert main(["run", str(other), "--backend", "sim", "--camera", "none", "--out", str(session), "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "another plan" in err[0] and "refusing to resume" in err[0]
    assert main(["run", str(plan6), "--backend", "sim", "--camera", "none", "--out", str(session)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "already holds a session" in err[0]


# -- backends agree ----------------------------------------------------------------------------
def test_sim_and_emulated_backends_reach_the_same_targets(plan6, rig, tmp_path):
    """Feature: the sim backend stops exactly on the plan's joints, the emulated servos within
    one encoder tick of them, so the two agree within one tick at every stop."""
    sim = execute(plan6, tmp_path / "sim", backend="sim", camera="none", time_scale=1000.0, progress=False)
    with Emulator(rig, time_scale=100.0) as emu:
        emu_res = execute(plan6, tmp_path / "emu", backend="dynamixel", port=emu.port_path, camera="none",
                          time_scale=100.0, progress=False)
    assert sim["completed"] == emu_res["completed"] == 6 and sim["max_tracking_error_rad"] == 0.0
    a = {r["id"]: r["joints_reached"] for r in journal_of(tmp_path / "sim")}
    b = {r["id"]: r["joints_reached"] for r in journal_of(tmp_path / "emu")}
    assert a.keys() == b.keys()
    for i, q in a.items():
        assert np.all(tick_errors(rig, q, b[i]) <= 1.0), i


def test_sim_collision_stops_with_the_geoms_named(rig):
    """Exception: a setpoint that puts the two carriages on top of each other."""
    sim = SimBackend(rig, RigCollider(rig))
    sim.send(rig.home)
    q = rig.home.copy()
    q[2] = q[0] + math.radians(5)  # light carriage 5 deg from the camera carriage
    with pytest.raises(CollisionError, match=r"sim: collision, .* mm apart \(safety margin 10 mm\)"):
        sim.send(q)


# -- cameras -----------------------------------------------------------------------------------
def test_command_camera_writes_one_file_per_shot(plan6, rig, tmp_path, capsys):
    """Feature: the command template runs once per shot with its placeholders filled; the
    progress display shows k of N and measured vs predicted time."""
    session = tmp_path / "s"
    res = execute(plan6, session, backend="sim", camera="command", time_scale=1000.0, progress=True,
                  command="sh -c 'echo {exposure_s} > {out}/{config_id}_{shot}.dng'")
    assert res["completed"] == 6
    p = rig.protocol
    for i in plan_ids(plan6):
        names = [f"raw/c{i:04d}_modeling.dng"] + [f"raw/c{i:04d}_primary_{k}.dng" for k in range(len(p.exposure_stack_s))]
        for name, e in zip(names, [p.modeling_exposure_s, *p.exposure_stack_s]):
            assert float((session / name).read_text()) == e  # the command's file, under the session's name
    assert all(len(r["shots"]) == 8 and r["shots"][1]["file"].endswith("_primary_0.dng") for r in journal_of(session))
    err = capsys.readouterr().err
    assert "6/6" in err and "predicted" in err and "ETA" in err


def test_command_camera_failure_stops_the_run_safely(plan6, rig, tmp_path, capsys):
    """Exception: a camera command that exits 1 stops the run at the first configuration with
    one line naming it, the command and its stderr; the servos are safe-stopped."""
    session = tmp_path / "s"
    first = plan_ids(plan6)[0]
    with Emulator(rig, time_scale=100.0) as emu:
        code = main(["run", str(plan6), "--backend", "dynamixel", "--port", emu.port_path, "--camera", "command",
                     "--command", "sh -c 'echo no camera found >&2; exit 1'", "--out", str(session),
                     "--time-scale", "100", "--no-progress"])
        torque = [emu.item(i, "torque_enable") for i in sorted(emu.servos)]
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 3 and len(err) == 1, err  # a hardware fault (twin.errors)
    for word in (f"configuration {first} (1 of 6)", "shot 0", "exit code 1", "no camera found", "sh -c",
                 "torque off", "--resume"):
        assert word in err[0], err[0]
    assert torque == [0, 0, 0, 0]
    assert journal_of(session) == [] and run_json(session)["status"] == "fault"


def test_twin_camera_shoots_dngs(plan6, tmp_path):
    """Simulated servos with the twin camera: each configuration's shots rendered and written
    as DNGs that read back, the journal listing them."""
    from twin.simulator.dng import read_dng

    session = tmp_path / "s"
    assert main(["run", str(plan6), "--backend", "sim", "--camera", "twin", "--out", str(session),
                 "--time-scale", "100", "--scale", "0.015625", "--spp", "1", "--no-progress"]) == 0
    recs = journal_of(session)
    assert len(recs) == 6
    n_shots = 1 + len(load_rig().protocol.exposure_stack_s)
    assert all(len(r["shots"]) == n_shots for r in recs)
    first = recs[0]["shots"][1]["file"]
    shot = read_dng(session / first)  # its sidecar is the executor's
    assert shot.meta["configuration_id"] == recs[0]["id"] and shot.meta["light"] == "led"
    assert (session / "truth" / "reflectance" / f"c{recs[0]['id']:04d}.npz").exists()
    # the rendering is taken out of the clock: the session's time is the rig's (one
    # configuration's render, 0.2-1 s real, is 20-100 s virtual against a 44 s configuration).
    # The sim backend arrives exactly; host stalls magnified 100 x (a collision check per
    # setpoint) stretched the moves to +3.0 % before their magnification was taken out too
    # (Executor._exclude_stall), +0.065 % after, on 2 loaded cores: bound 2 % (issue 19)
    res = run_json(session)
    assert res["excluded_compute_s"] > 0
    assert res["timeline_rel_err"] == pytest.approx(res["measured_duration_s"] / res["predicted_duration_s"] - 1)
    assert 0 <= res["timeline_rel_err"] <= 0.02, res
    b = res["measured_breakdown_s"]
    assert b["shooting"] == pytest.approx(6 * configuration_shooting_s(load_rig()), rel=1e-9)
    # the parts end at the last download's deadline; the report reads the clock a moment later
    assert 0 <= res["measured_duration_s"] - sum(b.values()) <= 0.005 * res["measured_duration_s"]
    cov = json.loads((session / "truth" / "exposure" / f"c{recs[0]['id']:04d}.json").read_text())
    assert set(cov) == {s.name for s in load_scene().samples} and all(c["pixels"] > 0 for c in cov.values())


# -- bad input ---------------------------------------------------------------------------------
def test_missing_port_is_one_line_exit_2(plan6, tmp_path, capsys):
    session = tmp_path / "s"
    code = main(["run", str(plan6), "--backend", "dynamixel", "--port", "/dev/ttyNOSUCH0", "--camera", "none",
                 "--out", str(session)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "/dev/ttyNOSUCH0" in err[0], err
    assert not session.exists()  # nothing started


def test_time_scale_refused_on_a_real_port(plan6, tmp_path):
    """Exception: a scaled clock would drive real servos X times too fast; /dev/null stands in
    for a device that is not a pseudo-terminal."""
    with pytest.raises(ExecutorError, match="only for an emulated bus"):
        execute(plan6, tmp_path / "s", backend="dynamixel", port=os.devnull, camera="none", time_scale=10.0,
                progress=False)
