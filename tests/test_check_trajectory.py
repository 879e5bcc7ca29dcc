"""`rigtwin check-trajectory`: exit codes and messages on small trajectories written to tmp_path."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from rigtwin.cli import main

D = math.radians


def _write(folder, t, q, move_index, **extra):
    folder.mkdir(parents=True, exist_ok=True)
    np.savez(folder / "trajectory.npz", t=t, q=q, move_index=move_index, **extra)
    return folder


def _trajectory(light_rail_end, n=1500):
    """1 kHz, two moves: the camera rises from 20 to 40 deg, then the light carriage drives from
    pi to `light_rail_end` (light arm near the zenith, so only the carriages can meet). As in
    twin.planner.motion.sample_moves, the second move starts at the time (and state) the first one ends."""
    t = np.concatenate([np.arange(n), np.arange(n) + n - 1]) * 1e-3
    s = np.linspace(0, 1, n)
    cam_incl = np.concatenate([D(20) + D(20) * s, np.full(n, D(40))])
    light_rail = np.concatenate([np.full(n, math.pi), math.pi + (light_rail_end - math.pi) * s])
    q = np.column_stack([np.zeros(2 * n), cam_incl, light_rail, np.full(2 * n, D(100))])
    return t, q, np.repeat([0, 1], n)


def test_good_trajectory_passes(tmp_path, capsys):
    d = _write(tmp_path / "good", *_trajectory(2.0))
    assert main(["check-trajectory", str(d)]) == 0
    out = capsys.readouterr().out
    assert "min clearance" in out and "checked" in out


def test_carriages_driven_together_fail(tmp_path, capsys):
    d = _write(tmp_path / "bad", *_trajectory(0.0))  # both carriages at rail angle 0
    assert main(["check-trajectory", str(d)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "collision at t=" in err[0] and "camera_carriage" in err[0] and "light_carriage" in err[0]
    # first raw sample whose rail gap is inside the envelope gap of the two boxes (their inner
    # edges at radius rho, angle beta from each centre); the refinement reports it to the ms
    from twin.planner.rig import load_rig

    g = load_rig().geometry
    r_in, half = g.rail_radius - g.carriage.width / 2, g.carriage.length / 2
    gap = 2 * math.atan2(half, r_in) + 2 * math.asin(g.safety_margin / (2 * math.hypot(r_in, half)))
    t, q, _ = _trajectory(0.0)
    t_expected = t[np.flatnonzero(q[:, 2] - q[:, 0] < gap)[0]]
    assert float(err[0].split("t=")[1].split(" ")[0]) == pytest.approx(t_expected, abs=1e-9)


def test_plan_rig_path_is_used(tmp_path, capsys):
    d = _write(tmp_path / "plan", *_trajectory(2.0))
    (d / "plan.json").write_text(json.dumps({"rig_path": str(tmp_path / "nowhere" / "rig.yaml")}))
    assert main(["check-trajectory", str(d)]) == 2
    assert "nowhere" in capsys.readouterr().err


def test_rig_option_overrides_plan(tmp_path):
    from twin.planner.rig import DEFAULT_RIG

    d = _write(tmp_path / "plan", *_trajectory(2.0))
    (d / "plan.json").write_text(json.dumps({"rig_path": "missing.yaml"}))
    assert main(["check-trajectory", str(d), "--rig", str(DEFAULT_RIG)]) == 0


@pytest.mark.parametrize("case, match", [
    ("missing_file", "no such file"),
    ("missing_key", "missing array"),
    ("wrong_shape", "expected shape"),
    ("nan", "NaN"),
    ("not_npz", "not a readable"),
    ("time_backwards", "must not decrease"),
])
def test_malformed_input_exits_2(tmp_path, capsys, case, match):
    t, q, mi = _trajectory(2.0, n=10)
    d = tmp_path / case
    d.mkdir()
    if case == "missing_key":
        np.savez(d / "trajectory.npz", t=t, q=q)
    elif case == "wrong_shape":
        _write(d, t, q[:, :3], mi)
    elif case == "nan":
        q[3, 1] = np.nan
        _write(d, t, q, mi)
    elif case == "not_npz":
        (d / "trajectory.npz").write_text("not a zip")
    elif case == "time_backwards":
        _write(d, t[::-1].copy(), q, mi)
    assert main(["check-trajectory", str(d)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rigtwin check-trajectory: error:") and match in err
