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
            assert e == 0.0 and float(predicted_registration_texel(1.0, h)) < REGISTRATION_BOUND_TEXEL
            continue
        # the model's registration at that elevation is the bound itself (the definition)
        from twin.planner.reliability import height_path

        assert float(predicted_registration_texel(e, h, height_path(relief))) == pytest.approx(
            REGISTRATION_BOUND_TEXEL, rel=1e-9)
    # deeper relief: registered only at higher elevations; the zenith keeps the pose floor
    es = [predicted_reliable_min_elevation_deg(r) for r in (0.2, 0.75, 2.0, 20.0)]
    assert es == sorted(es) and es[-1] < 90
    assert float(predicted_registration_texel(90.0, 5.0)) == pytest.approx(POSE_FLOOR_TEXEL, abs=1e-9)


def _ridges(n=96, period=12, depth_texel=3.0, pixel=1e-4):
    """A corduroy-like relief: flat ridges along y parted by grooves 3 texels wide (heights vary with
    x only; the holder plane z = 0 around the map, the ridges' tops)."""
    x = np.arange(n)
    return np.tile(np.where(x % period < 3, -depth_texel * pixel, 0.0), (n, 1)), pixel


def _view(e, az=0.0):
    c = math.cos(math.radians(e))
    return [c * math.cos(math.radians(az)), c * math.sin(math.radians(az)), math.sin(math.radians(e))]


def test_a_view_registers_the_error_it_sees_and_ridges_hide_it_across_not_along():
    """ReliefShape.factors: F = 1 where a view sees every texel (the zenith, any view of a flat map,
    a view along the ridges), under 1 across them low down, falling as the view descends (the
    grooves' bottoms hidden first: they carry the most of (h - mean)^2); the any-azimuth curve lies
    between; F enters the registration as a factor of the height part."""
    from twin.planner import reliability as rel

    h, px = _ridges()
    shape = rel.ReliefShape(h, px)
    assert shape.rms_m == pytest.approx(np.std(h))
    assert shape.factor(_view(90)) == 1.0
    across = shape.factors([_view(e, 0) for e in (80, 40, 20, 10, 5)])
    along = shape.factors([_view(e, 90) for e in (80, 40, 20, 10, 5)])
    # along the ridges only the grooves' ends hide their bottoms (the holder plane around the map, as
    # evaluate's march has it): a share q = 3 / tan(10 deg) / 96 of each groove at 10 deg; a quarter
    # of the texels are grooves, 2.25 texels under the mean, the rest ridges 0.75 over it
    q, g2, r2 = 3 / math.tan(math.radians(10)) / 96, 2.25 ** 2, 0.75 ** 2
    mean_all = 0.25 * g2 + 0.75 * r2
    mean_seen = (mean_all - 0.25 * q * g2) / (1 - 0.25 * q)
    assert along[3] == pytest.approx(math.sqrt(mean_seen / mean_all), abs=0.01)
    assert np.all(along[1:] > across[1:])
    assert across[0] == pytest.approx(1.0, abs=1e-9)
    assert np.all(np.diff(across) <= 1e-9) and across[-1] < 0.8
    es, f = shape.curve()
    assert list(es) == sorted(es) and np.all((f > 0) & (f <= 1 + 1e-9))
    i10 = list(es).index(11.0)
    assert shape.factor(_view(11, 0)) < f[i10] < 1.0
    assert rel.ReliefShape(np.zeros((8, 8)), px).factor(_view(5, 30)) == 1.0  # flat
    with pytest.raises(RigTwinError, match="2-D height map"):
        rel.ReliefShape(np.zeros(5), px)
    with pytest.raises(RigTwinError, match="pixel size"):
        rel.ReliefShape(np.zeros((4, 4)), 0.0)
    k = dict(rel.constants(), POSE_FLOOR_TEXEL=0.0)
    assert float(rel.registration_with(20.0, 0.3, k, "stereo", 0.5)) == pytest.approx(
        0.5 * float(rel.registration_with(20.0, 0.3, k, "stereo")))


def test_the_crossing_on_a_plans_views_is_evaluates_and_gains_follow_the_path():
    """reliable_on_views: the predicted registrations through pipeline.evaluate's own crossing
    rule; a view along the ridges fails where one across them at the same elevation passes, so the
    plan's reliable elevation depends on its views' azimuths; without views, the any-azimuth
    curve's crossing (the first failing elevation walking down)."""
    from pipeline.evaluate import reliable_min_elevation
    from twin.planner import reliability as rel

    k = dict(rel.constants(), REGISTRATION_GAIN=1.0, REGISTRATION_GAIN_REFINED=0.8, POSE_FLOOR_TEXEL=0.03)
    assert rel.registration_gain(k, "refined") == 0.8 and rel.registration_gain(k, "multi-view") == 0.8
    assert rel.registration_gain(k, "stereo") == 1.0 and rel.registration_gain(k) == 1.0
    assert rel.reliable_min_elevation is reliable_min_elevation  # one rule, evaluate's
    h_m, px = _ridges()
    shape = rel.ReliefShape(h_m, px)
    h = 0.25
    for az in (0.0, 90.0):
        views = [_view(e, az) for e in (70, 45, 30, 25, 20, 15, 10)]
        el = [math.degrees(math.asin(v[2])) for v in views]
        e, st, reg, e_any = rel.reliable_on_views(el, h, k, "stereo", shape.factors(views), shape.curve())
        assert st == "measured"
        assert e == pytest.approx(reliable_min_elevation(el, reg, interpolate=True)[0]), az
        if az == 0.0:
            e_across = e
    assert e > e_across  # along the ridges the view sees the grooves' error
    grid = np.arange(0.5, 90.0, 0.01)
    es, f = shape.curve()
    reg = rel.registration_with(grid, h, k, "stereo", np.interp(grid, es, f))
    first = grid[reg >= REGISTRATION_BOUND_TEXEL].max()
    assert rel.reliable_elevation_with(h, k, path="stereo", curve=(es, f)) == pytest.approx(first, abs=0.06)
    assert rel.reliable_on_views([], h, k, "stereo", None, (es, f))[:2] == (
        rel.reliable_elevation_with(h, k, path="stereo", curve=(es, f)), "any azimuth")
    # every view passes: at or below the lowest view
    e, st, _, e_any = rel.reliable_on_views([80.0, 60.0], h, k, "stereo")
    assert st == "lower_bound" and e == pytest.approx(min(e_any, 60.0))
    # the curve as the shape's method (computed only when needed) or as its tuple: the same
    assert (rel.reliable_on_views([80.0, 60.0], h, k, "stereo", None, shape.curve)[0]
            == rel.reliable_on_views([80.0, 60.0], h, k, "stereo", None, (es, f))[0])
    assert rel.reliable_on_views([80.0, 10.0], h, k, "stereo", None, shape.curve)[3] is None  # crossed: not needed
    # without a map F = 1, the higher (safer) elevation
    assert rel.reliable_elevation_with(h, k, path="stereo") >= rel.reliable_elevation_with(h, k, path="stereo",
                                                                                          curve=(es, f))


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
        rel.reliable_on_views([80, 40, 15], 0.2, k, "plane")[0])
    assert shallow["predicted_reliable_min_elevation_deg_gated"] > shallow["predicted_reliable_min_elevation_deg"]
    assert deep["predicted_reliable_min_elevation_deg_gated"] is None and deep["configurations_below_gated"] is None
    # the warning counts the views predicted over half a texel at either end (the 15 deg view at the gated end only)
    assert shallow["configurations_below"] == 0 and shallow["configurations_below_gated"] == 1
    assert shallow["warning"].startswith("slot 0: none of 3 configurations is predicted to register over 0.5 texel, "
                                         "1 if its gloss gates the shading out (reliable down to")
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
    # no map: every view sees the whole sample, registration falls monotonically with elevation
    assert deep["relief_map"] is False and deep["predicted_reliable_status"] == "measured"
    assert deep["configurations_below"] == sum(e < e_deep for e in (80, 60, 40, 20, 5)) > 0
    assert deep["warning"].startswith("corduroy:") and f"reliable down to {e_deep:.0f} deg" in deep["warning"]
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
    assert "warning: " in err and "predicted to register over 0.5 texel" in err
    # the scene's maps give its slots' view factors; the user's number has none
    assert by["corduroy"]["relief_map"] is True and slot2["relief_map"] is False
    assert "Registration reliability (predicted)" in (out / "report.html").read_text()
    assert np.isfinite([r["predicted_reliable_min_elevation_deg"] for r in rel]).all()


def _pilot(tmp_path, weights, reason=None, ids=()):
    """A pilot BTF's manifest: only what `rigtwin plan --pilot` reads (heightfield.refine)."""
    from pipeline.btf_io import FORMAT

    d = tmp_path / "pilot"
    d.mkdir(exist_ok=True)
    ref = {"windows": [{"normal_weight": w} for w in weights], "configurations": list(ids)}
    if reason:
        ref["reason"] = reason
    (d / "manifest.json").write_text(json.dumps({"format": FORMAT, "grid": {}, "configurations": [],
                                                 "heightfield": {"refine": ref}}))
    return d


def test_a_pilot_decides_the_gloss_gate_and_a_bad_pilot_is_named(tmp_path, capsys):
    """Without a pilot a shallow sample has two ends and the plan names the configurations a pilot
    shoots; with one (its manifest's normal weight per slot) the shallow samples get the end its gate
    chose and no other; a relief the stereo keeps is not affected; bad pilots are refused by name."""
    from pipeline.capture_design import pilot_normal_weights
    from twin.planner import reliability as rel
    from twin.planner.rig import load_rig

    args = ["plan", "--pattern", "fibonacci", "--n-views", "8", "--n-lights", "10", "--no-progress",
            "--no-calibration", "--scene", str(DEFAULT_SCENE), "--capture-scale", "1/4"]
    assert main(args + ["--out", str(tmp_path / "a")]) == 0
    err = capsys.readouterr().err
    det = json.loads((tmp_path / "a" / "plan_details.json").read_text())
    ids = det["photometric"]["passing_ids"]
    assert len(ids) == det["photometric"]["configurations_passing"] > 0
    assert f"ids {','.join(map(str, ids))}" in err and "--pilot BTF_DIR" in err
    two = {r["name"]: r for r in det["reliability"]}
    assert two["shantung"]["predicted_reliable_min_elevation_deg_gated"] is not None

    pilot = _pilot(tmp_path, [0.0, 1.0, 1.0, 0.5], ids=ids)  # slots 0-3: the shantung gated, the leather half in
    assert pilot_normal_weights(pilot, load_rig()) == ({0: 0.0, 1: 1.0, 2: 1.0, 3: 0.5}, ids)
    assert main(args + ["--out", str(tmp_path / "b"), "--pilot", str(pilot)]) == 0
    err = capsys.readouterr().err
    assert "judged another design" not in err
    one = {r["name"]: r for r in json.loads((tmp_path / "b" / "plan_details.json").read_text())["reliability"]}
    assert all(r["predicted_reliable_min_elevation_deg_gated"] is None for r in one.values())
    assert "--pilot BTF_DIR" not in err and "the pilot's gloss gate gave its normals weight 0.00" in err
    # gated: the matte plan's other end; let in: its matte end; the corduroy (kept by the stereo) unchanged
    assert one["shantung"]["predicted_reliable_min_elevation_deg"] == pytest.approx(
        two["shantung"]["predicted_reliable_min_elevation_deg_gated"])
    assert one["cotton"]["predicted_reliable_min_elevation_deg"] == pytest.approx(
        two["cotton"]["predicted_reliable_min_elevation_deg"])
    assert one["corduroy"] == dict(two["corduroy"], normal_weight=None)
    k = rel.constants()
    assert one["leather"]["predicted_height_error_texel"] == pytest.approx(rel.height_error_with(
        one["leather"]["relief_rms_texel"], rel.Design(), k, 0.5))
    assert (two["leather"]["predicted_reliable_min_elevation_deg"] < one["leather"]["predicted_reliable_min_elevation_deg"]
            < two["leather"]["predicted_reliable_min_elevation_deg_gated"])

    # a pilot whose refinement used other configurations: a warning naming them
    assert main(args + ["--out", str(tmp_path / "d"), "--pilot", str(_pilot(tmp_path, [0.0, 1.0, 1.0, 0.5],
                                                                             ids=ids[:-1]))]) == 0
    assert "its gloss gate judged another design" in capsys.readouterr().err
    for bad, msg in (([1.0, 1.0], "2 refined windows for the 4 holder slots"),
                     ([1.0, 1.0, 1.0, 1.5], "slot 3 has no normal_weight in \\[0, 1\\]")):
        with pytest.raises(RigTwinError, match=msg):
            pilot_normal_weights(_pilot(tmp_path, bad), load_rig())
    with pytest.raises(RigTwinError, match="did not run: 3 of 8 configurations pass"):
        pilot_normal_weights(_pilot(tmp_path, [], reason="3 of 8 configurations pass"), load_rig())
    (pilot / "manifest.json").unlink()  # an unfinished process: no manifest, nothing accepted
    with pytest.raises(RigTwinError, match="no BTF manifest"):
        pilot_normal_weights(pilot, load_rig())
    capsys.readouterr()
    assert main(["plan", "--pattern", "fibonacci", "--n-views", "8", "--n-lights", "10", "--no-progress",
                 "--no-calibration", "--out", str(tmp_path / "c"), "--pilot", str(pilot)]) != 0
    assert "--pilot needs --scene or --relief-mm" in capsys.readouterr().err
