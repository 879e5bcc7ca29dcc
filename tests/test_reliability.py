"""twin.planner.reliability: the plan's prediction of the lowest view elevation each sample registers
to half a texel, and the plan's warning (feature and exception tests)."""
import json
import math

import numpy as np
import pytest

from rigtwin.cli import main
from twin.errors import RigTwinError
from twin.simulator.scene import DEFAULT_SCENE
from twin.planner.reliability import (POSE_FLOOR_TEXEL, REGISTRATION_BOUND_TEXEL, parse_relief_mm,
                              predicted_registration_texel, predicted_reliable_min_elevation_deg, reliability_report)


def test_prediction_is_where_the_model_meets_the_bound():
    for relief in (0.0, 0.1, 0.75, 3.0):
        e = predicted_reliable_min_elevation_deg(relief)
        from twin.planner.reliability import HEIGHT_ERROR_FRACTION, RELIEF_KEPT_TEXEL, SHALLOW_ERROR_FRACTION

        frac = HEIGHT_ERROR_FRACTION if relief > RELIEF_KEPT_TEXEL else SHALLOW_ERROR_FRACTION
        h = frac * relief
        from twin.planner.reliability import predicted_height_error_texel

        assert predicted_height_error_texel(relief) == pytest.approx(h)
        if relief == 0.0:  # a flat sample: only the pose floor, under the bound at every elevation
            assert e == 0.0 and float(predicted_registration_texel(1.0, h, relief)) < REGISTRATION_BOUND_TEXEL
            continue
        # the model's registration at that elevation is the bound itself (the definition)
        from twin.planner.reliability import height_path

        assert float(predicted_registration_texel(e, h, relief, height_path(relief))) == pytest.approx(
            REGISTRATION_BOUND_TEXEL, rel=1e-9)
    # deeper relief: registered only at higher elevations; the zenith keeps the pose floor
    es = [predicted_reliable_min_elevation_deg(r) for r in (0.2, 0.75, 2.0, 20.0)]
    assert es == sorted(es) and es[-1] < 90
    assert float(predicted_registration_texel(90.0, 5.0)) == pytest.approx(POSE_FLOOR_TEXEL, abs=1e-9)


def test_hidden_views_lower_the_gain_and_the_crossing_is_the_first_failing_elevation():
    """Below the elevation where a relief hides part of its sample (parallax relief / tan e over
    HIDE_PARALLAX_TEXEL) the gain is REGISTRATION_GAIN_HIDDEN; walking down from the zenith the
    predicted reliable elevation is where the registration first reaches the bound, also where
    the gain's step jumps the curve over it."""
    from twin.planner import reliability as rel

    k = dict(rel.constants(), REGISTRATION_GAIN=1.0, REGISTRATION_GAIN_HIDDEN=0.8, HIDE_PARALLAX_TEXEL=1.0,
             POSE_FLOOR_TEXEL=0.03)
    relief = 0.75
    e_hide = rel.hide_elevation_deg(relief, k)
    assert e_hide == pytest.approx(math.degrees(math.atan(0.75)))
    h = 0.3
    x = h / np.tan(np.radians([60.0, e_hide + 0.1, e_hide - 0.1, 10.0]))
    x_hide = h / math.tan(math.radians(e_hide))
    part = rel.registration_height_part([60.0, e_hide + 0.1, e_hide - 0.1, 10.0], h, relief, k)
    # seen: gain 1.0; just below the hiding elevation the envelope holds the value there (0.8 x is less);
    # far below, the hidden gain's 0.8 x
    assert part == pytest.approx([x[0], x[1], x_hide, 0.8 * x[3]])
    assert 0.8 * x[2] < x_hide and 0.8 * x[3] > x_hide
    assert rel.hide_elevation_deg(0.0, k) == 0.0  # a flat sample hides nothing
    grid = np.arange(0.5, 90.0, 0.01)
    # a fit may also give the hidden views the higher gain: then a height error whose seen-gain crossing
    # lies below the hiding elevation and hidden-gain crossing above it fails first at the step (h 0.34)
    for kk in (k, dict(k, REGISTRATION_GAIN_HIDDEN=1.2)):
        for h in (0.05, 0.2, 0.3, 0.33, 0.34, 0.36, 0.4, 0.6, 1.5):
            e = rel.reliable_elevation_with(h, kk, relief_rms_texel=relief)
            reg = rel.registration_with(grid, h, kk, relief)
            fails = grid[reg >= REGISTRATION_BOUND_TEXEL]
            first = fails.max() if fails.size else 0.0  # the highest elevation that fails
            assert e == pytest.approx(first, abs=0.02), (kk["REGISTRATION_GAIN_HIDDEN"], h)
    assert rel.reliable_elevation_with(0.34, dict(k, REGISTRATION_GAIN_HIDDEN=1.2),
                                       relief_rms_texel=relief) == pytest.approx(e_hide)
    # a relief both refinements worked on takes the refined hidden gain, any other path the plain one
    k2 = dict(k, REGISTRATION_GAIN_HIDDEN_REFINED=0.6)
    assert rel.hidden_gain(k2, "refined") == 0.6 and rel.hidden_gain(k2, "multi-view") == 0.6
    assert rel.hidden_gain(k2, "stereo") == 0.8 and rel.hidden_gain(k2) == 0.8
    assert (rel.reliable_elevation_with(0.3, k2, relief_rms_texel=relief, path="refined")
            < rel.reliable_elevation_with(0.3, k2, relief_rms_texel=relief, path="stereo"))


def test_a_shallow_sample_is_refined_as_far_as_its_gloss_gate_lets_it():
    """h = relief (1 - w (1 - f)) on the shallow photometric paths: the matte end (w 1) is the
    plan's prediction, the gated end (w 0) the plane; a relief the stereo kept is fused at full
    weight whatever w; the report gives the gated end's elevation for shallow samples only."""
    from twin.planner import reliability as rel

    k = rel.constants()
    low = rel.Design(multiview=False)
    for design, path, f in ((rel.FULL_DESIGN, "shallow refined", k["SHALLOW_ERROR_FRACTION"]),
                            (low, "shallow, low resolution", k["LOWRES_SHALLOW_ERROR_FRACTION"])):
        assert rel.height_path(0.2, design) == path
        assert rel.height_error_with(0.2, design, k) == pytest.approx(f * 0.2)
        assert rel.height_error_with(0.2, design, k, 0.0) == pytest.approx(0.2)
        assert rel.height_error_with(0.2, design, k, 0.5) == pytest.approx(0.2 * (1 - 0.5 * (1 - f)))
    assert rel.height_error_with(0.75, rel.FULL_DESIGN, k, 0.0) == rel.height_error_with(0.75, rel.FULL_DESIGN, k)
    with pytest.raises(RigTwinError, match="normal weight"):
        rel.height_error_with(0.2, rel.FULL_DESIGN, k, 1.5)
    views = [[math.cos(math.radians(e)), 0.0, math.sin(math.radians(e))] for e in (80, 40, 15)]
    shallow, deep = reliability_report(views, {0: 0.2 * 1.953125e-4, 1: 0.75 * 1.953125e-4}, 1.953125e-4)
    assert shallow["predicted_reliable_min_elevation_deg_gated"] == pytest.approx(
        rel.reliable_elevation_with(0.2, k, relief_rms_texel=0.2))
    assert shallow["predicted_reliable_min_elevation_deg_gated"] > shallow["predicted_reliable_min_elevation_deg"]
    assert deep["predicted_reliable_min_elevation_deg_gated"] is None and deep["configurations_below_gated"] is None
    # the warning counts the views below either end (the 15 deg view is below the gated end only: 10 and 22 deg)
    assert shallow["configurations_below"] == 0 and shallow["configurations_below_gated"] == 1
    assert "1 below" in shallow["warning"] and "if its gloss gates the shading out" in shallow["warning"]
    assert shallow["prediction_spread_deg"] == rel.PREDICTION_SPREAD_DEG["shallow refined"]


def test_relief_spec_errors_name_the_item():
    assert parse_relief_mm("1=0.15, 3=0") == {1: pytest.approx(1.5e-4), 3: 0.0}
    for bad, msg in (("1:0.1", "expected SLOT=MM"), ("x=1", "expected SLOT=MM"), ("1=-2", ">= 0"),
                     ("1=0.1,1=0.2", "twice"), ("", "no SLOT=MM"), ("2=nan", ">= 0")):
        with pytest.raises(RigTwinError, match=msg):
            parse_relief_mm(bad)


def test_report_counts_views_below_and_warns():
    views = [[math.cos(math.radians(e)), 0.0, math.sin(math.radians(e))] for e in (80, 60, 40, 20, 5)]
    rep = reliability_report(views, {0: 0.0, 1: 1.46e-4}, 1.953125e-4, {1: "corduroy"})
    flat, deep = rep
    e_deep = deep["predicted_reliable_min_elevation_deg"]
    assert deep["configurations_below"] == sum(e < e_deep for e in (80, 60, 40, 20, 5))
    assert deep["warning"].startswith("corduroy:") and f"below {e_deep:.0f} deg" in deep["warning"]
    assert flat["name"] == "slot 0"
    with pytest.raises(RigTwinError, match="texel spacing"):
        reliability_report(views, {0: 0.0}, 0.0)


def test_plan_with_a_scene_predicts_and_warns(tmp_path, capsys):
    out = tmp_path / "p"
    assert main(["plan", "--pattern", "fibonacci", "--n-views", "8", "--n-lights", "10", "--out", str(out),
                 "--no-progress", "--no-calibration", "--scene", str(DEFAULT_SCENE), "--relief-mm", "2=0.5"]) == 0
    err = capsys.readouterr().err
    rel = json.loads((out / "plan_details.json").read_text())["reliability"]
    by = {r["name"]: r for r in rel}
    assert set(by) == {"shantung", "corduroy", "cotton", "leather"}
    # the user's number overrides the scene's slot 2 (cotton): 0.5 mm RMS is deeper than the corduroy
    slot2 = next(r for r in rel if r["slot"] == 2)
    assert slot2["relief_rms_mm"] == pytest.approx(0.5)
    assert slot2["predicted_reliable_min_elevation_deg"] > by["corduroy"]["predicted_reliable_min_elevation_deg"]
    assert "warning: " in err and "registration is predicted over 0.5 texel" in err
    assert "Registration reliability (predicted)" in (out / "report.html").read_text()
    assert np.isfinite([r["predicted_reliable_min_elevation_deg"] for r in rel]).all()
