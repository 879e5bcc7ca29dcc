"""twin.simulator.exposure: the bracket's coverage of each configuration's dynamic range (issue 19).

Feature tests on the mirror scene (scenes/mirror.yaml: the default scene with a near-mirror
plate in slot 3) at 1/32 scale, and exact checks of the figures on hand-made pixel rates."""
import math
from pathlib import Path

import numpy as np
import pytest

from twin.errors import RigTwinError
from twin.simulator.exposure import (MAX_CLIPPED, NOISE_SNR, Limits, check_scene, coverage_of_rates, electrons_for_snr,
                           hours_added, parse_bracket, suggest_bracket)
from twin.planner.kinematics import config_solutions, direction_from_angles
from twin.planner.rig import load_rig
from twin.simulator.scene import load_scene
from twin.simulator.sensor import SensorModel

MIRROR = Path(__file__).resolve().parent.parent / "scenes" / "mirror.yaml"


def test_electrons_for_snr_solves_the_noise_equation():
    for snr, r in ((10.0, 5.0), (3.0, 0.0), (40.0, 20.0)):
        e = electrons_for_snr(snr, r)
        assert e / math.sqrt(e + r * r) == pytest.approx(snr, rel=1e-12)


def test_coverage_counts_clipped_noisy_and_shadowed_pixels_exactly():
    """Hand-made native rates against a 2-shot bracket: every share is a count over 10 pixels."""
    lim = Limits(full_e=1000.0, floor_e=100.0)
    # 0.1 s and 1 s; rates: 2 clip even at 0.1 s, 1 reaches only 50 e- at 1 s (noisy), 1 is
    # dark even at 30 s (shadowed: 30 x 3 = 90 < 100), 6 are fine
    rates = np.array([2e4, 1.5e4, 50.0, 3.0] + [500.0] * 6)
    c = coverage_of_rates(rates, [0.1, 1.0], lim)
    assert (c["pixels"], c["clipped"], c["noisy"], c["shadowed"]) == (10, 0.2, 0.1, 0.1)


def test_suggested_bracket_keeps_the_ratio_and_spans_what_is_needed():
    per = {1: {"a": {"pixels": 9, "clipped": 0.2, "noisy": 0.0, "t_short_s": 1e-3, "t_long_s": 1.0}},
           2: {"a": {"pixels": 9, "clipped": 0.0, "noisy": 0.5, "t_short_s": 1.0, "t_long_s": 20.0}}}
    b = suggest_bracket(per, [0.004, 0.016, 0.0625, 0.25, 1.0, 4.0, 15.0])
    assert (b["shortest_s"], b["longest_s"]) == (1e-3, 20.0)
    steps = np.diff(np.log(b["exposures_s"]))
    assert np.all(steps <= math.log(b["ratio"]) + 1e-3) and np.all(steps > 0)


def test_a_longer_bracket_costs_hours_a_shorter_one_saves_them():
    rig = load_rig()
    stack = list(rig.protocol.exposure_stack_s)
    assert hours_added(rig, 100, stack) == 0.0
    # one more 30 s shot at 100 configurations: 100 x (30 s + the shot's gap) at least
    assert hours_added(rig, 100, stack + [30.0]) >= 100 * 30.0 / 3600
    assert hours_added(rig, 100, stack[:-1]) < 0


def _config(rig, el_v, az_v, el_l, az_l, cid):
    v = direction_from_angles(math.radians(az_v), math.radians(el_v))
    lgt = direction_from_angles(math.radians(az_l), math.radians(el_l))
    q, _ = config_solutions(rig, v, lgt)
    return {"id": cid, "joints": q[0].tolist()}


def test_mirror_sample_warns_and_the_suggested_bracket_clears_it():
    """Feature: a mirror configuration (light opposite the view at the same elevation) clips
    the mirror plate in the protocol's shortest exposure (the LED's own reflection, 0.8-4 % of
    its pixels at 1/32 scale); an off-specular one does not. The suggested bracket, checked
    again, covers both."""
    rig, scene = load_rig(), load_scene(MIRROR)
    cfgs = [_config(rig, 45, 30, 45, 210, 0), _config(rig, 45, 30, 45, 120, 1)]
    res = check_scene(scene, rig, cfgs, scale=1 / 32, spp=4)
    assert res["status"] == "warn"
    assert res["clipping_configurations"] == [0] and res["failing_samples"] == {0: ["mirror"]}
    assert res["per_configuration"][0]["mirror"]["clipped"] > MAX_CLIPPED
    assert res["per_configuration"][1]["mirror"]["clipped"] == 0.0
    b = res["suggested_bracket"]
    assert b["shortest_s"] < rig.protocol.exposure_stack_s[0] and b["hours_added"] > 0
    again = check_scene(scene, rig, cfgs, exposures_s=b["exposures_s"], scale=1 / 32, spp=4)
    assert again["status"] == "ok" and again["max_clipped_share"] <= MAX_CLIPPED and again["suggested_bracket"] is None


def test_native_figures_do_not_depend_on_the_render_scale():
    """The limits are per native pixel: the same at any scale of the sensor model."""
    rig = load_rig()
    a, b = Limits.of(SensorModel.from_rig(rig, scale=1 / 32)), Limits.of(SensorModel.from_rig(rig, scale=1.0))
    assert a.full_e == pytest.approx(b.full_e, rel=1e-12) and a.floor_e == pytest.approx(b.floor_e, rel=1e-12)
    assert b.floor_e > NOISE_SNR ** 2  # the read noise lifts the floor above the shot-noise-only 100 e-


@pytest.mark.parametrize("text", ["", "0.1,x", "0.1,-1", ",".join(["1"] * 11)])
def test_bad_exposures_option(text):
    with pytest.raises(RigTwinError, match="--exposures"):
        parse_bracket(text)


def test_plan_with_a_scene_checks_the_bracket_and_takes_another(tmp_path, capsys):
    """Smoke: `rigtwin plan --scene` writes OUT/exposure.json for every configuration;
    `--exposures` replaces the protocol's bracket (its timeline and the check use it)."""
    import json

    from rigtwin.cli import main

    base = ["plan", "--pattern", "fibonacci", "--n-views", "3", "--n-lights", "3", "--no-calibration",
            "--no-progress", "--scene", str(MIRROR)]
    assert main(base + ["--out", str(tmp_path / "a")]) == 0
    a = json.loads((tmp_path / "a" / "exposure.json").read_text())
    n = json.loads((tmp_path / "a" / "plan.json").read_text())["n_configurations"]
    assert a["n_checked"] == n and set(a["per_configuration"]) == {
        str(c["id"]) for c in json.loads((tmp_path / "a" / "plan.json").read_text())["configurations"]}
    io = capsys.readouterr()
    assert "exposure: " in io.out + io.err
    stack = "0.002,0.008,0.03,0.12,0.5,2,8,16"
    assert main(base + ["--out", str(tmp_path / "b"), "--exposures", stack]) == 0
    b = json.loads((tmp_path / "b" / "exposure.json").read_text())
    assert b["exposures_s"] == [float(x) for x in stack.split(",")]
    ta = json.loads((tmp_path / "a" / "plan_details.json").read_text())["timeline"]["shooting_s"]
    tb = json.loads((tmp_path / "b" / "plan_details.json").read_text())["timeline"]["shooting_s"]
    assert tb > ta  # one more shot and a longer stack
