"""The processing pipeline end to end on a tiny twin capture: rigtwin process, rigtwin evaluate.

The capture: the default scene at scale 1/16 (543 x 362 px, 0.6 mm of sample per pixel), 4 spp,
3 configurations, 10 target views, 8 modeling views. At that scale the figures are far from the
issue's 1/4-scale targets; the bounds below are what 1/16 allows, with the reason beside each.
"""
import json
import shutil

import numpy as np
import pytest

from rigtwin.cli import main
from twin.scene import DEFAULT_SCENE

IDS = "0,12,24"


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    root = tmp_path_factory.mktemp("pipeline")
    scene = root / "scene.yaml"
    scene.write_text(DEFAULT_SCENE.read_text().replace("  views: 20\n", "  views: 10\n", 1))
    assert main(["plan", "--pattern", "fibonacci", "--n-views", "8", "--n-lights", "6", "--out", str(root / "plan"),
                 "--no-progress"]) == 0
    assert main(["simulate", "--scene", str(scene), "--plan", str(root / "plan"), "--scale", "1/16", "--spp", "4",
                 "--configs", IDS, "--modeling-views", "8", "--seed", "5", "--no-progress",
                 "--out", str(root / "cap")]) == 0
    return root


@pytest.fixture(scope="module")
def processed(capture):
    btf = capture / "btf"
    assert main(["process", str(capture / "cap"), "--out", str(btf), "--workers", "0", "--no-progress"]) == 0
    assert main(["evaluate", str(capture / "cap"), str(btf), "--json", str(capture / "eval.json"),
                 "--report", str(capture / "eval.html"), "--no-progress"]) == 0
    return btf, json.loads((capture / "eval.json").read_text())


def test_btf_dir_layout(processed):
    from pipeline.btf_io import parse_texture_name, read_exr, read_manifest

    btf, _ = processed
    m = read_manifest(btf)
    names = sorted(p.stem for p in (btf / "textures").glob("*.exr"))
    assert len(names) == 3 and sorted(r["name"] for r in m["configurations"]) == names
    for r in m["configurations"]:
        p = parse_texture_name(r["name"])
        # the name's directions are the manifest's, to the 0.1 deg of the name
        theta_v = np.degrees(np.arccos(r["view_dir"][2]))
        assert abs(p["theta_v_deg"] - theta_v) <= 0.05 + 1e-9
        tex = read_exr(btf / "textures" / f"{r['name']}.exr")
        assert tex.dtype == np.float32 and tex.shape == (512, 512, 3)
    h = read_exr(btf / "height.exr")
    assert h.shape == (512, 512) and np.isfinite(h).all()
    assert set(m["timings_s"]) >= {"intrinsics", "radiometry", "heightfield", "textures"}


def test_figures_at_one_sixteenth(processed):
    from pipeline.evaluate import EVAL_KEYS

    _, ev = processed
    assert set(EVAL_KEYS) <= set(ev)
    assert ev["frame_detect_failures"] == 0
    # calibration: 10 target views at 1/16; the circles are 15 px across. A 0.5 % focal error
    # is 5x the 1/4-scale target; the reprojection RMS is in pixels of this scale
    assert ev["focal_rel_err"] < 5e-3
    assert ev["reproj_rms_px"] < 0.2
    # pose from 12 targets some 8 px long: 0.2 deg, 4x the 1/4-scale target
    assert ev["pose_rot_err_deg"] < 0.2
    # colour: the ColorChecker patches are 8 px across at 1/16, still averaged over ~20 px
    assert ev["colour_deltaE2000_mean"] < 1.5
    # registration of the visible texels by the estimated pose and intrinsics (planar): a pixel
    # is 3 texels here; under 1.5 texels RMS. The heightfield from 8 views at 1/16 resolves
    # little (README: its figures at 1/4); only that it is reported and finite is checked
    assert ev["registration_rms_texel_planar"] < 1.5
    assert np.isfinite(ev["registration_rms_texel"]) and np.isfinite(ev["height_rms_texel"])
    assert ev["hdr_snr_gain_db"] > 0.5  # the 7-shot bracket: about 1 dB where shot noise rules
    assert 0 < ev["reflectance_rel_rms"] < 0.5  # resolution-limited at 1/16: see the 1/4 figures in README


def test_dask_run_writes_the_same_textures(capture, processed):
    btf, _ = processed
    other = capture / "btf_dask"
    assert main(["process", str(capture / "cap"), "--out", str(other), "--workers", "2", "--configs", "0,12",
                 "--option", "heightfield=false", "--no-progress"]) == 0
    serial = capture / "btf_serial"
    assert main(["process", str(capture / "cap"), "--out", str(serial), "--workers", "0", "--configs", "0,12",
                 "--option", "heightfield=false", "--no-progress"]) == 0
    a = sorted((other / "textures").glob("*.exr"))
    assert len(a) == 2
    for p in a:
        assert p.read_bytes() == (serial / "textures" / p.name).read_bytes()
    # an existing cluster, as `--scheduler tcp://HOST:8786` names one
    import logging

    from dask.distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, dashboard_address=None, scheduler_kwargs={"dashboard": False},
                      silence_logs=logging.ERROR) as cluster:
        ext = capture / "btf_sched"
        assert main(["process", str(capture / "cap"), "--out", str(ext), "--scheduler", cluster.scheduler_address,
                     "--configs", "0,12", "--option", "heightfield=false", "--no-progress"]) == 0
    assert json.loads((ext / "manifest.json").read_text())["workers"].startswith("tcp://")
    for p in a:
        assert p.read_bytes() == (ext / "textures" / p.name).read_bytes()


def test_bad_inputs_name_the_file(capture, tmp_path, capsys):
    assert main(["process", str(tmp_path), "--out", str(tmp_path / "b"), "--no-progress"]) == 2
    assert "capture.json" in capsys.readouterr().err
    assert main(["process", str(capture / "cap"), "--out", str(tmp_path / "b"), "--option", "colour=magic",
                 "--configs", "0", "--no-progress"]) == 2
    assert "magic" in capsys.readouterr().err
    assert main(["process", str(capture / "cap"), "--out", str(tmp_path / "b"), "--option", "nope=1"]) == 2
    assert "nope" in capsys.readouterr().err
    bad = tmp_path / "cap"
    shutil.copytree(capture / "cap", bad)
    for p in (bad / "calib" / "intrinsics").glob("t0[1-9].*"):
        p.unlink()
    assert main(["process", str(bad), "--out", str(tmp_path / "b"), "--no-progress"]) == 2
    assert "target views" in capsys.readouterr().err
