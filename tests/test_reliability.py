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
        from twin.planner.reliability import (HEIGHT_ERROR_FLOOR_TEXEL, HEIGHT_ERROR_FRACTION, RELIEF_KEPT_TEXEL,
                                              SHALLOW_ERROR_FRACTION)

        frac = HEIGHT_ERROR_FRACTION if relief > RELIEF_KEPT_TEXEL else SHALLOW_ERROR_FRACTION
        h = max(HEIGHT_ERROR_FLOOR_TEXEL, frac * relief)
        from twin.planner.reliability import predicted_height_error_texel

        assert predicted_height_error_texel(relief) == pytest.approx(h)
        # the model's registration at that elevation is the bound itself (the definition)
        assert float(predicted_registration_texel(e, h)) == pytest.approx(REGISTRATION_BOUND_TEXEL, rel=1e-9)
    # deeper relief: registered only at higher elevations; the zenith keeps the pose floor
    es = [predicted_reliable_min_elevation_deg(r) for r in (0.2, 0.75, 2.0, 20.0)]
    assert es == sorted(es) and es[-1] < 90
    assert float(predicted_registration_texel(90.0, 5.0)) == pytest.approx(POSE_FLOOR_TEXEL, abs=1e-9)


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
