"""rigtwin simulate end to end on a tiny session: layout, DNGs and sidecars, truth, determinism."""
import json

import numpy as np
import pytest

from rigtwin.cli import main
from twin.journal import read_journal


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("capture")
    # 3 handheld target views and 1 modeling view instead of 20 and 70: same code, smaller test
    assert main(["plan", "--pattern", "fibonacci", "--n-views", "6", "--n-lights", "6", "--out", str(root / "plan"),
                 "--target-views", "3", "--modeling-views", "1", "--no-progress"]) == 0
    args = ["simulate", "--plan", str(root / "plan"), "--scale", "1/64", "--spp", "2", "--configs", "1", "--seed", "7",
            "--no-progress"]
    assert main(args + ["--out", str(root / "a")]) == 0
    return root, args


def test_session_layout(tiny, rig):
    root, _ = tiny
    s = root / "a"
    recs = read_journal(s / "journal.jsonl")[0]
    n_stack = len(rig.protocol.exposure_stack_s)
    # 3 target views, 2 reference stacks, 10 photon-transfer shots, 1 modeling view, 1 configuration
    assert [len(r["shots"]) for r in recs] == [1, 1, 1, n_stack, n_stack, 10, 1, 1 + n_stack]
    assert (s / "plan.json").read_bytes() == (root / "plan" / "plan.json").read_bytes()
    for sub in ("intrinsics", "colorchecker", "spectralon", "photon_transfer", "modeling"):
        assert list((s / "calib" / sub).glob("*.dng")) and list((s / "calib" / sub).glob("*.json"))
    assert not (s / ".staging").exists()  # the renders' temporary names are gone
    twin = json.loads((s / "truth" / "twin.json").read_text())
    assert twin["scale"] == pytest.approx(1 / 64) and twin["spp"] == 2 and twin["seed"] == 7
    truth = json.loads((s / "truth" / "camera.json").read_text())
    assert np.shape(truth["K"]) == (3, 3) and len(truth["dist"]) == 5
    cfg = [json.loads(p.read_text()) for p in (s / "truth" / "configurations").glob("*.json")]
    assert len(cfg) == 1 and "frame_targets" in cfg[0] and cfg[0]["id"] == recs[-1]["id"]
    with np.load(s / "truth" / "reflectance" / f"c{cfg[0]['id']:04d}.npz") as f:
        assert len(f.files) == 4 and np.all(np.isfinite(f["s0"]))
    assert len(list((s / "truth" / "target_views").glob("t*.json"))) == 3


def test_shots_read_back(tiny, rig):
    from twin.simulator.dng import read_dng

    root, _ = tiny
    stack = sorted((root / "a" / "raw").glob("*_primary_*.dng"))
    assert len(stack) == len(rig.protocol.exposure_stack_s)
    shots = [read_dng(p) for p in stack]
    assert shots[0].raw.shape == (round(5792 / 64), round(8688 / 64))
    assert shots[0].white_level == rig.camera.white_level
    means = [float(s.raw.mean()) for s in shots]
    assert means == sorted(means)  # longer exposures are brighter (or clip)
    side = json.loads(stack[0].with_suffix(".json").read_text())
    rec = read_journal(root / "a" / "journal.jsonl")[0][-1]
    assert side["configuration_id"] == rec["id"] and side["light"] == "led" and "true_pose" not in side
    assert rec["shots"][1]["sha256"] == side["sha256"]


def test_same_seed_same_files(tiny):
    root, args = tiny
    assert main(args + ["--out", str(root / "b")]) == 0
    a = (root / "a" / "journal.jsonl").read_text()
    b = (root / "b" / "journal.jsonl").read_text()
    assert a == b  # every shot's sha256 is in the journal


def test_bad_scale_and_existing_session(capsys, tiny):
    root, args = tiny
    assert main([*args[:-1], "--scale", "2", "--out", str(root / "c")]) == 2
    assert "--scale: must lie within (0, 1]" in capsys.readouterr().err
    assert main(args + ["--out", str(root / "a")]) == 2
    assert "already holds a session" in capsys.readouterr().err
