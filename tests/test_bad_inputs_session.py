"""Bad inputs of issue 37 around sessions, plans and descriptions: each ends in one line with its
exit code (README "Exit codes"), and nothing wrong is trusted.

The sessions here are shot by `rigtwin run`'s executor on the simulated bus with a camera command
that writes a few bytes per shot naming its unit and shot (``c0004-3``): every shot of one kind
has the same size in every configuration, so a swap is found by content only. `process` checks a
session before it reads any shot, so these sessions need no real raw file."""
import json
import shutil

import numpy as np
import pytest

from firmware_bridge.executor import execute
from pipeline.session import read_session_input
from rigtwin.cli import main
from twin.planner.rig import DEFAULT_RIG

PHOTOMETRIC = "pass the photometric refinement's rules"
"""the plan's warning for a tiny plan's few photometric configurations (issue 38), beside the
warnings these tests are about"""


def run(capsys, argv):
    code = main(argv)
    cap = capsys.readouterr()
    return code, cap.err.strip().splitlines(), cap.out


def one_line(capsys, argv, *needles, code=2):
    got, err, _ = run(capsys, argv)
    assert got == code, (got, err)
    assert len(err) == 1, err
    assert "Traceback" not in err[0]
    for n in needles:
        assert n in err[0], (n, err[0])
    return err[0]


@pytest.fixture(scope="module")
def plan_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("plan") / "plan"
    assert main(["plan", "--pattern", "fibonacci", "--n-views", "3", "--n-lights", "2", "--modeling-views", "2",
                 "--target-views", "3", "--out", str(d), "--no-progress"]) == 0
    return d


@pytest.fixture(scope="module")
def shot_session(plan_dir, tmp_path_factory):
    s = tmp_path_factory.mktemp("sess") / "s"
    cmd = "sh -c 'printf {unit}-{shot} > {out}/DSC_1.CR2'"
    res = execute(plan_dir, s, backend="sim", camera="command", command=cmd, time_scale=1e4, operator="yes",
                  progress=False)
    assert res["status"] == "completed"
    return s


@pytest.fixture
def session(shot_session, tmp_path):
    s = tmp_path / "s"
    shutil.copytree(shot_session, s)
    return s


def records(s):
    return [json.loads(ln) for ln in (s / "journal.jsonl").read_text().splitlines()]


def write_records(s, recs):
    (s / "journal.jsonl").write_text("".join(json.dumps(r, separators=(",", ":")) + "\n" for r in recs))


def config_ids(s):
    return [r["id"] for r in records(s) if isinstance(r["id"], int)]


def process(s, tmp_path, *extra):
    return ["process", str(s), "--out", str(tmp_path / "btf"), "--workers", "0", "--no-progress", *extra]


def test_the_shot_session_passes_the_checks(session):
    """The sessions below are good but for what each test breaks."""
    sess = read_session_input(session, log=print)
    assert [u.id for u in sess.configurations] == config_ids(session) and len(sess.configurations) == 6
    assert sess.skipped == []


# (1) two shots of the same size swapped between configurations

def test_shots_swapped_between_configurations_are_refused(session, tmp_path, capsys):
    a, b = config_ids(session)[:2]
    fa, fb = session / "raw" / f"c{a:04d}_primary_2.cr2", session / "raw" / f"c{b:04d}_primary_2.cr2"
    da, db = fa.read_bytes(), fb.read_bytes()
    assert len(da) == len(db) and da != db  # same size: the byte count cannot tell
    fa.write_bytes(db)
    fb.write_bytes(da)
    one_line(capsys, process(session, tmp_path), f"configuration {a}", fa.name, "sha256",
             f"raw/c{b:04d}_primary_2.cr2", "swapped")
    assert not (tmp_path / "btf").exists()


def test_a_shot_changed_in_place_is_refused(session, tmp_path, capsys):
    c = config_ids(session)[3]
    f = session / "raw" / f"c{c:04d}_modeling.cr2"
    f.write_bytes(b"x" * f.stat().st_size)
    one_line(capsys, process(session, tmp_path), f"configuration {c}", f.name, "changed after it was shot")


# (2) journal paths outside the session

def test_a_journal_path_to_another_sessions_shot_is_refused(session, tmp_path, capsys):
    other = tmp_path / "other"
    shutil.copytree(session, other)  # the same bytes and sha256: only the path can tell
    recs = records(session)
    c = next(r for r in recs if isinstance(r["id"], int))
    c["shots"][1]["file"] = str(other / c["shots"][1]["file"])
    write_records(session, recs)
    one_line(capsys, process(session, tmp_path), f"configuration {c['id']}", str(other), "outside the session")


@pytest.mark.parametrize("path", ["../../etc/passwd", "raw/../../other/raw/c0000_modeling.cr2"])
def test_a_journal_path_climbing_out_is_refused(session, tmp_path, capsys, path):
    recs = records(session)
    recs[0]["shots"][0]["file"] = path
    write_records(session, recs)
    one_line(capsys, process(session, tmp_path), f"calibration stage {recs[0]['id']}", path, "outside the session")


def test_a_link_leading_out_of_the_session_is_refused(session, tmp_path, capsys):
    c = config_ids(session)[0]
    f = session / "raw" / f"c{c:04d}_primary_0.cr2"
    outside = tmp_path / "elsewhere.cr2"
    outside.write_bytes(f.read_bytes())
    f.unlink()
    f.symlink_to(outside)
    one_line(capsys, process(session, tmp_path), f"configuration {c}", "outside the session")


# (5) the journal deleted

def test_a_deleted_journal_is_said_missing(session, tmp_path, capsys):
    (session / "journal.jsonl").unlink()
    err = one_line(capsys, process(session, tmp_path), "journal.jsonl: missing")
    assert "not in the journal" not in err


# (6) a session stopped between configurations (policy: as a half-shot one, refused unless
# --skip-incomplete, which processes the completed ones with a warning naming the others)

def stop_after(s, n_configs, status="interrupted"):
    """The session as a run stopped after its first n configurations leaves it: the journal
    without the rest, the run's entry closed with ``status`` (None: never closed, killed)."""
    recs = records(s)
    keep, seen = [], 0
    for r in recs:
        if isinstance(r["id"], int):
            seen += 1
            if seen > n_configs:
                continue
        keep.append(r)
    write_records(s, keep)
    dropped = [r["id"] for r in recs if isinstance(r["id"], int)][n_configs:]
    for c in dropped:
        for f in (s / "raw").glob(f"c{c:04d}_*"):
            f.unlink()
    meta = json.loads((s / "session.json").read_text())
    if status is None:
        for k in ("status", "ended_utc", "faults"):
            meta["runs"][-1].pop(k, None)
    else:
        meta["runs"][-1]["status"] = status
    (s / "session.json").write_text(json.dumps(meta))
    return dropped


@pytest.mark.parametrize("status,how", [("interrupted", "its last run: interrupted"),
                                        (None, "never closed its entry")])
def test_a_run_stopped_between_configurations_is_refused(session, tmp_path, capsys, status, how):
    missing = stop_after(session, 4, status)
    err = one_line(capsys, process(session, tmp_path), "2 of the 6 configurations", "not in the journal",
                   how, "--resume", "--skip-incomplete")
    assert f"({missing[0]}, {missing[1]})" in err
    # --skip-incomplete: the 4 shot, the other two named in a warning and in the manifest's skipped
    warnings = []
    sess = read_session_input(session, skip_incomplete=True, log=warnings.append)
    assert [u.id for u in sess.configurations] == config_ids(session) and len(sess.configurations) == 4
    assert len(warnings) == 1 and warnings[0].startswith("warning: ") and f"{missing[0]}, {missing[1]}" in warnings[0]
    assert sess.skipped == [warnings[0][len("warning: "):].split("; processing")[0]]
    # --configs of completed ones only: nothing missing
    assert [u.id for u in read_session_input(session, configs=set(config_ids(session)[:2])).configurations] == \
        config_ids(session)[:2]


def test_a_simulate_selection_is_not_a_stopped_run(session, capsys):
    """`rigtwin simulate --configs` shoots a selection: a run entry that records it is checked
    against it; one that records none is taken as what its journal holds."""
    ids = config_ids(session)
    stop_after(session, 4, "completed")
    meta = json.loads((session / "session.json").read_text())
    meta["runs"] = [{"backend": "twin (rigtwin simulate)", "camera": "twin"}]
    (session / "session.json").write_text(json.dumps(meta))
    assert len(read_session_input(session).configurations) == 4
    meta["runs"][0]["configurations"] = ids[:5]
    (session / "session.json").write_text(json.dumps(meta))
    with pytest.raises(Exception, match=rf"1 of the 5 configurations .*\({ids[4]}\)"):
        read_session_input(session)


# (4) plan --out a session folder

def test_plan_refuses_to_write_into_a_session(session, capsys):
    copy = (session / "plan.json").read_bytes()
    one_line(capsys, ["plan", "--pattern", "fibonacci", "--n-views", "2", "--n-lights", "2", "--no-calibration",
                      "--out", str(session), "--no-progress"], f"--out {session}: a session folder")
    assert (session / "plan.json").read_bytes() == copy
    assert read_session_input(session).configurations  # still the session it was


# (3) a negative clearance, from a damaged arrival cache

TINY = ["plan", "--pattern", "fibonacci", "--n-views", "3", "--n-lights", "2", "--no-calibration", "--no-progress"]


def colliding_pose(a, b, rng):
    """A joint vector near the middle of a -> b where two of the rig's bodies interpenetrate."""
    from twin.planner.collision import RigCollider
    from twin.planner.rig import load_rig

    col = RigCollider(load_rig())
    for _ in range(5000):
        q = (a + b) / 2 + rng.normal(0.0, 0.5, 4)
        if col.min_distance(q) < 0:
            return q
    raise AssertionError("no colliding pose found")


def damage(entry, q):
    """The entry made a 'clear' detour through the colliding pose q."""
    clear = [0, None, 0.015, None, 100, 0]
    entry.update(points=[entry["from"], q.tolist(), entry["to"]], sweeps=[clear, clear], detour=True)


@pytest.fixture
def fresh_cache(tmp_path, monkeypatch):
    """A cache folder of this test's own, and no arrival this process remembers."""
    from twin.planner import arrivals

    monkeypatch.setenv("RIGTWIN_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(arrivals, "_ARRIVAL_CACHES", {})
    monkeypatch.setattr(arrivals, "_DISK_LOADED", set())
    return tmp_path / "cache"


def plan_line(capsys, out, *extra):
    from twin.planner import arrivals

    arrivals._ARRIVAL_CACHES.clear()  # as a new process: the arrivals come from the disk
    arrivals._DISK_LOADED.clear()
    code, err, stdout = run(capsys, [*TINY, "--out", str(out), *extra])
    plan = json.loads((out / "plan.json").read_text())
    return code, err, plan


def test_damaged_cache_entries_are_swept_again(fresh_cache, tmp_path, capsys, rng):
    """Every entry of the cache file edited into a 'clear' detour through a colliding pose (its
    checksum left as it was): each fails its check on reading and is swept again; the plan is the
    cold one (collisions 0, the same clearance, the same joints)."""
    code, _, cold = plan_line(capsys, tmp_path / "p1")
    assert code == 0 and cold["collisions"] == 0 and cold["min_clearance_m"] > 0.015
    (f,) = (fresh_cache / "arrivals").glob("*.json")
    data = json.loads(f.read_text())
    for e in data["arrivals"]:
        damage(e, colliding_pose(np.array(e["from"]), np.array(e["to"]), rng))
    f.write_text(json.dumps(data))
    code, err, again = plan_line(capsys, tmp_path / "p2")
    assert code == 0 and not [ln for ln in err if "warning" in ln and PHOTOMETRIC not in ln]
    assert (again["collisions"], again["min_clearance_m"]) == (cold["collisions"], cold["min_clearance_m"])
    assert [c["joints"] for c in again["configurations"]] == [c["joints"] for c in cold["configurations"]]


def test_a_negative_clearance_is_a_collision_whatever_its_source(fresh_cache, tmp_path, capsys, rng, monkeypatch):
    """A cache whose entries pass their checks but lie (written through the cache's own save, so
    the checksums are right): the clearance measured on the plan's moves breaks the margin, and
    that is a collision with a warning, not 'collisions 0'; the lying entries leave the cache, so
    the next plan is clean. One TSP round: the plan then takes the first order's arrivals, the
    cached ones (a second round could choose other moves and sweep them)."""
    from twin.planner import arrival_cache as disk
    from twin.planner import plan as planner

    monkeypatch.setattr(planner, "TSP_ROUNDS", 1)
    from twin.planner.arrivals import Arrival
    from twin.planner.collision import SegmentSweep
    from twin.planner.motion import MoveGenerator
    from twin.planner.rig import load_rig
    from rigtwin.cmd_plan import calibration_overrides

    code, _, cold = plan_line(capsys, tmp_path / "p1")
    rig = calibration_overrides(load_rig(DEFAULT_RIG), none=True)
    gen = MoveGenerator.for_rig(rig)
    cache = disk.load(rig, gen)
    assert len(cache) >= 6
    clear = SegmentSweep(0, None, rig.geometry.safety_margin, None, 100, 0)
    for k, arr in list(cache.items()):
        q = colliding_pose(arr.points[0], arr.points[-1], rng)
        cache[k] = Arrival(gen, [arr.points[0], q, arr.points[-1]], [clear, clear], True, True)
    disk.save(rig, cache)
    assert len(disk.load(rig, gen)) == len(cache)  # they pass the checks on reading
    code, err, lied = plan_line(capsys, tmp_path / "p2")
    assert lied["min_clearance_m"] < 0  # the moves through the colliding poses, measured
    assert lied["collisions"] >= 1
    err = [ln for ln in err if PHOTOMETRIC not in ln]
    assert code == 0 and len(err) == 1 and err[0].startswith("warning: the plan's moves break the safety margin")
    code, err, clean = plan_line(capsys, tmp_path / "p3")
    assert (clean["collisions"], clean["min_clearance_m"]) == (0, cold["min_clearance_m"])
    assert not [ln for ln in err if PHOTOMETRIC not in ln]


# (7) a number YAML reads as text

@pytest.mark.parametrize("old,new,field,hint", [
    ("jerk_deg_s3: 230.0", "jerk_deg_s3: 2.3e2", "joints.camera_rail.jerk_deg_s3", "write 2.3e+2"),
    ("safety_margin_mm: 10", "safety_margin_mm: 1e1", "geometry.safety_margin_mm", "write 1.0e+1"),
])
def test_a_yaml_number_read_as_text_is_named_with_a_hint(capsys, tmp_path, old, new, field, hint):
    text = DEFAULT_RIG.read_text()
    assert old in text
    rig = tmp_path / "rig.yaml"
    rig.write_text(text.replace(old, new, 1))
    one_line(capsys, ["plan", "--rig", str(rig), "--out", str(tmp_path / "p"), "--no-progress"],
             str(rig), field, "as text", hint)


def test_a_scene_number_read_as_text_is_named_with_a_hint(tmp_path):
    from twin.simulator.scene import DEFAULT_SCENE, load_scene
    from twin.errors import RigTwinError

    text = DEFAULT_SCENE.read_text()
    old = "  irradiance_w_m2: 2.0"
    assert old in text
    scene = tmp_path / "scene.yaml"
    scene.write_text(text.replace(old, "  irradiance_w_m2: 2e0", 1))
    with pytest.raises(RigTwinError, match=r"irradiance_w_m2: expected a finite number, got '2e0' \(YAML reads 2e0 "
                                           r"as text, not a number: write 2\.0e\+0\)"):
        load_scene(scene)


# (8) --workers far above the cores

def test_plan_workers_above_the_cores_are_capped(capsys, tmp_path, monkeypatch):
    from rigtwin import args as rargs

    monkeypatch.setattr(rargs, "usable_cores", lambda: 4)
    code, err, _ = run(capsys, [*TINY, "--workers", "500", "--out", str(tmp_path / "p")])
    err = [ln for ln in err if PHOTOMETRIC not in ln]
    assert code == 0 and err == ["warning: --workers 500: more processes than the 4 cores here run; using 3"]
    assert rargs.cap_workers(3, beside_this_one=True) == (3, None) and rargs.cap_workers(4)[0] == 4


def test_process_workers_above_the_cores_are_capped(session, capsys, tmp_path, monkeypatch):
    from pipeline import process as proc
    from rigtwin import args as rargs

    monkeypatch.setattr(rargs, "usable_cores", lambda: 4)
    seen = {}

    def stop(sess, out, workers, *rest):  # the session was read and checked: stop before any shot is opened
        seen["workers"] = workers
        raise proc.ProcessError("stopped here by the test")

    monkeypatch.setattr(proc, "_process", stop)
    code, err, _ = run(capsys, ["process", str(session), "--out", str(tmp_path / "b"), "--workers", "64",
                                "--no-progress"])
    assert code == 2 and seen == {"workers": 4}
    assert err[0] == "warning: --workers 64: more processes than the 4 cores here run; using 4"


# (9) --relief-mm for a slot the holder does not have

def test_relief_for_a_slot_that_does_not_exist_is_refused(capsys, tmp_path):
    from twin.planner.physical import DEFAULT_PHYSICAL, load_physical

    slots = load_physical(DEFAULT_PHYSICAL).slots
    assert 7 not in slots
    one_line(capsys, [*TINY, "--relief-mm", "1=0.2,7=0.1", "--out", str(tmp_path / "p")],
             "--relief-mm 1=0.2,7=0.1: slot 7 is not a holder slot", f"(its slots: {', '.join(map(str, slots))})")
    assert not (tmp_path / "p").exists()  # refused before planning


def test_a_journal_entry_without_its_sha256_is_refused(session, tmp_path, capsys):
    recs = records(session)
    c = next(r for r in recs if isinstance(r["id"], int))
    del c["shots"][0]["sha256"]
    write_records(session, recs)
    one_line(capsys, process(session, tmp_path), f"configuration {c['id']}", "no sha256")
