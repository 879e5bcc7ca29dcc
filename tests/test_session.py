"""The session (twin.session): calibration stages in the plan, `rigtwin run` shooting them with
operator prompts, the executor naming every file and writing its sidecar, kill -9 and resume
during a calibration stage, a camera that writes nothing, two runs on one bus, a port that
fails mid-run; and the real path end to end (slow): the emulated Dynamixel bus and a stand-in
for gphoto2 shoot a session that `rigtwin process` and `rigtwin evaluate` take as it is.

Executors whose timing matters run in a subprocess (see test_executor.py's docstring)."""
import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from firmware_bridge.emulator import Emulator
from firmware_bridge.executor import ExecutorError, execute
from rigtwin.cli import main
from twin.journal import read_journal

REPO = Path(__file__).resolve().parent.parent
RIGTWIN = [sys.executable, "-m", "rigtwin"]
FAKE_GPHOTO2 = Path(__file__).resolve().parent / "tools" / "fake_gphoto2.py"


def plan_with_calibration(folder, *extra, n_views=3, n_lights=3):
    assert main(["plan", "--pattern", "fibonacci", "--n-views", str(n_views), "--n-lights", str(n_lights),
                 "--modeling-views", "4", "--target-views", "4", "--out", str(folder), "--no-progress", *extra]) == 0
    return folder


@pytest.fixture(scope="module")
def cplan(tmp_path_factory):
    return plan_with_calibration(tmp_path_factory.mktemp("cplan"))


def journal_ids(session):
    return [r["id"] for r in read_journal(session / "journal.jsonl")[0]]


def expected_ids(plan):
    p = json.loads((plan / "plan.json").read_text())
    return [s["id"] for s in p["calibration_stages"]] + [c["id"] for c in p["configurations"]]


def test_plan_lists_calibration_stages_with_times(cplan, capsys):
    """Feature: typed calibration stages in plan.json, each with joints, prompt, shots and times,
    in the timeline; `rigtwin plan` prints them."""
    p = json.loads((cplan / "plan.json").read_text())
    kinds = [s["kind"] for s in p["calibration_stages"]]
    assert kinds == ["intrinsics"] * 4 + ["colorchecker", "spectralon", "photon_transfer"] + ["modeling"] * 4
    for a, b in zip(p["calibration_stages"], p["calibration_stages"][1:]):
        assert b["start_s"] >= a["end_s"]  # one after the other in session time
    tilts = {s["target_view"]["tilt_deg"] for s in p["calibration_stages"] if s["kind"] == "intrinsics"}
    assert len(tilts) >= 3 and max(tilts) >= 40  # spread in tilt: the principal point needs it
    ptc = next(s for s in p["calibration_stages"] if s["kind"] == "photon_transfer")
    assert [sh["light"] for sh in ptc["shots"]].count("off") == 2  # one dark pair
    details = json.loads((cplan / "plan_details.json").read_text())
    last = p["calibration_stages"][-1]
    assert details["timeline"]["calibration_s"] >= last["end_s"]
    main(["plan", "--pattern", "fibonacci", "--n-views", "3", "--n-lights", "3", "--modeling-views", "4",
          "--target-views", "4", "--out", str(cplan.parent / "again"), "--no-progress"])
    out = capsys.readouterr().out
    assert "calibration: intrinsics 4 stops" in out and "colorchecker 1 stop" in out


def test_dry_run_shoots_stages_then_configurations_with_prompts_journaled(cplan, tmp_path):
    """Feature: the whole session in order; the operator's prompts and answers in the journal;
    a scripted operator answers each prompt in turn."""
    script = tmp_path / "answers.txt"
    script.write_text("board held\n" * 4 + "chart placed\nspectralon placed\nsamples loaded\n")
    session = tmp_path / "s"
    res = execute(cplan, session, backend="sim", camera="none", time_scale=1e4, operator="script",
                  operator_script=script, progress=False)
    assert (res["status"], res["calibration_completed"]) == ("completed", 11)
    recs = read_journal(session / "journal.jsonl")[0]
    assert [r["id"] for r in recs] == expected_ids(cplan)
    prompted = [r for r in recs if "operator" in r]
    assert [r["operator"]["answer"] for r in prompted] == ["board held"] * 4 + ["chart placed", "spectralon placed",
                                                                                "samples loaded"]
    assert "ColorChecker" in prompted[4]["operator"]["prompt"]
    assert (session / "plan.json").read_bytes() == (cplan / "plan.json").read_bytes()


def test_command_camera_renames_files_and_writes_sidecars(cplan, tmp_path):
    """Feature: whatever name and raw format the camera command gives its file, the executor
    stores it under the session's name with its own sidecar (ids, kind, light, exposure, joints)."""
    src = tmp_path / "src"
    src.mkdir()
    session = tmp_path / "s"
    cmd = (f"sh -c 'printf {{unit}}-{{shot}}-{{shutter}}-{{iso}} > {{out}}/DSC_9.CR2; echo jpeg > {{out}}/DSC_9.JPG'")
    res = execute(cplan, session, backend="sim", camera="command", command=cmd, time_scale=1e4, operator="yes",
                  iso=200, progress=False)
    assert res["status"] == "completed"
    assert (session / "calib" / "intrinsics" / "t02.cr2").read_text() == "intrinsics_02-0-1/4-200"
    c0 = json.loads((cplan / "plan.json").read_text())["configurations"][0]["id"]
    f = session / "raw" / f"c{c0:04d}_primary_6.cr2"
    assert f.read_text() == f"c{c0:04d}-7-15-200"  # the 7th stack shot: 15 s
    side = json.loads(f.with_suffix(".json").read_text())
    assert (side["configuration_id"], side["kind"], side["light"], side["exposure_s"], side["iso"]) == \
        (c0, "primary", "led", 15.0, 200.0)
    assert len(side["joints"]) == 4 and len(side["joints_reached"]) == 4 and side["t_end_s"] > side["t_start_s"]
    flat = json.loads((session / "calib" / "photon_transfer" / "dark_01.json").read_text())
    assert (flat["stage"], flat["light"]) == ("photon_transfer", "off")


def test_camera_command_that_writes_nothing_fails_the_shot(cplan, tmp_path, capsys):
    """Exception: a command that exits 0 but leaves no raw file fails the shot, by name."""
    code = main(["run", str(cplan), "--backend", "sim", "--camera", "command", "--command", "true", "--yes",
                 "--out", str(tmp_path / "s"), "--time-scale", "10000", "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 3 and len(err) == 1, err  # a failed shot: a hardware fault
    assert "intrinsics_00" in err[0] and "shot 0" in err[0] and "wrote no raw file" in err[0]


def test_kill_9_during_calibration_then_resume_shoots_each_stage_once(cplan, rig, tmp_path):
    """Feature: kill -9 while the calibration stages are being shot, then --resume: the journal
    holds every stage and configuration exactly once, in the plan's order."""
    session, x = tmp_path / "s", 100.0
    with Emulator(rig, time_scale=x) as emu:
        proc = subprocess.Popen([*RIGTWIN, "run", str(cplan), "--out", str(session), "--no-progress", "--backend",
                                 "dynamixel", "--port", emu.port_path, "--camera", "none", "--yes",
                                 "--time-scale", str(x)], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
        deadline = time.monotonic() + 60
        while len(journal_ids(session) if (session / "journal.jsonl").exists() else []) < 5:
            assert proc.poll() is None, proc.stderr.read()
            assert time.monotonic() < deadline, "no 5 journal records in 60 s"
            time.sleep(0.01)
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=30)
        killed = journal_ids(session)
        assert 5 <= len(killed) < 11 and all(isinstance(i, str) for i in killed)  # inside the calibration
        res = execute(cplan, session, backend="dynamixel", port=emu.port_path, camera="none", resume=True,
                      time_scale=x, operator="yes", progress=False)
    assert res["status"] == "completed" and any("killed or crashed" in f for f in res["faults"])
    assert journal_ids(session) == expected_ids(cplan)


def test_second_run_on_the_same_bus_is_refused(rig):
    """Exception: a second process (or bus) on a port already open for a run is refused by name."""
    from firmware_bridge.driver import DynamixelBus, PortError

    with Emulator(rig, time_scale=100.0) as emu:
        a = DynamixelBus(rig, emu.port_path).connect()
        try:
            with pytest.raises(PortError, match="in use by another process"):
                DynamixelBus(rig, emu.port_path).connect()
        finally:
            a.close()


def test_port_failing_mid_run_stops_safely_with_one_line(cplan, rig, tmp_path, monkeypatch):
    """Exception: the serial port fails during the run (what a pulled USB cable raises): the
    executor's safe-stop path, a one-line ExecutorError, a resumable journal."""
    import serial
    from dynamixel_sdk import PortHandler

    real = PortHandler.writePort
    calls = {"n": 0}

    def flaky(self, packet):
        calls["n"] += 1
        if calls["n"] > 60:  # within the first moves: the set-up takes about 30 packets
            raise serial.SerialException("device reports readiness to read but returned no data")
        return real(self, packet)

    monkeypatch.setattr(PortHandler, "writePort", flaky)
    with Emulator(rig, time_scale=100.0) as emu:
        with pytest.raises(ExecutorError) as e:
            execute(cplan, tmp_path / "s", backend="dynamixel", port=emu.port_path, camera="none", operator="yes",
                    time_scale=100.0, progress=False)
    msg = str(e.value)
    assert "\n" not in msg and "SerialException" not in msg and "--resume" in msg, msg
    assert "servo bus port" in msg and "failed during" in msg and "returned no data" in msg, msg
    assert json.loads((tmp_path / "s" / "run.json").read_text())["status"] == "fault"


@pytest.mark.slow
def test_real_path_gphoto2_stand_in_on_the_emulated_bus(tmp_path):
    """Feature (the real rig's path): the emulated Dynamixel bus and a stand-in for gphoto2 (the
    twin's photo of each shot, under a name of its own, no sidecar, a big-endian TIFF/EP raw
    named .CR2) shoot a session with its calibration stages; `rigtwin process` takes it with
    no scene anywhere and `rigtwin evaluate` scores it against the twin's truth."""
    from twin.planner.rig import load_rig

    plan = plan_with_calibration(tmp_path / "plan", n_views=3, n_lights=2)
    src = tmp_path / "twin"  # the twin's photos the stand-in camera hands out
    assert main(["simulate", "--plan", str(plan), "--scale", "1/16", "--spp", "4", "--seed", "3",
                 "--out", str(src), "--no-progress"]) == 0
    session = tmp_path / "session"
    cmd = f"{sys.executable} {FAKE_GPHOTO2} {src} {{unit}} {{shot}} {{out}}"
    rig = load_rig()
    with Emulator(rig, time_scale=50.0) as emu:  # the executor in a subprocess, as on the rig
        r = subprocess.run([*RIGTWIN, "run", str(plan), "--backend", "dynamixel", "--port", emu.port_path, "--camera",
                            "command", "--command", cmd, "--yes", "--time-scale", "50", "--out", str(session),
                            "--no-progress"], cwd=REPO, capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, r.stderr
    assert not list(session.rglob("*.dng")) and list((session / "raw").glob("*.cr2"))
    shutil.copytree(src / "truth", session / "truth")  # the truth beside it, for evaluate only
    assert main(["process", str(session), "--out", str(tmp_path / "btf"), "--rig", str(rig.source), "--workers", "0",
                 "--no-progress"]) == 0
    assert main(["evaluate", str(session), str(tmp_path / "btf"), "--json", str(tmp_path / "e.json"),
                 "--no-progress"]) == 0
    ev = json.loads((tmp_path / "e.json").read_text())
    assert ev["frame_detect_failures"] == 0 and ev["colour_deltaE2000_mean"] < 1.5  # as the twin's own DNGs
