"""pipeline.height_forecast: the photometric refinement's height error forecast before the capture,
and its use by the plan's reliability model (issue 38)."""
import math
from types import SimpleNamespace

import numpy as np
import pytest

from pipeline import capture_design as cd
from pipeline.height_forecast import forecast_height_error, seen_through, view_blur_cov
from twin.errors import RigTwinError
from twin.planner import reliability as rel
from twin.planner.rig import DEFAULT_RIG, load_rig


def _dir(elev_deg, azim_deg):
    e, a = math.radians(elev_deg), math.radians(azim_deg)
    return [math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)]


def _ridges(n=64, period=12.0, amp=1.0):
    """Ridges along y (heights vary with x, texel units), RMS amp / sqrt(2)."""
    x = np.arange(n, dtype=float)
    return np.tile(amp * np.sin(2 * np.pi * x / period), (n, 1))


# lights spread over azimuth at 35-60 deg (all pass the photometric rules with views >= 40 deg)
LIGHTS = [_dir(e, a) for e, a in ((40, 0), (55, 72), (35, 144), (60, 216), (45, 288), (50, 36))]


def test_view_blur_cov_stretches_along_the_view_by_one_over_sin_elevation():
    assert np.allclose(view_blur_cov([0, 0, 1], 0.5), 0.5 * np.eye(2))
    c = view_blur_cov(_dir(30, 0), 0.5)  # along x: 1 / sin^2(30) = 4
    assert c[0, 0] == pytest.approx(2.0) and c[1, 1] == pytest.approx(0.5) and abs(c[0, 1]) < 1e-12
    c = view_blur_cov(_dir(30, 90), 0.5)
    assert c[1, 1] == pytest.approx(2.0) and c[0, 0] == pytest.approx(0.5)
    with pytest.raises(RigTwinError, match="does not look down"):
        view_blur_cov([1, 0, 0], 0.5)


def test_seen_through_a_ramp_shows_the_point_its_ray_meets():
    # h = a x; the ray through (x, plane) towards a view along +x at elevation e meets the ramp at
    # x + u with plane + u tan e = a (x + u): u = (a x - plane) / (tan e - a)
    n, a, e = 40, 0.2, 40.0
    h = np.tile(a * np.arange(n, dtype=float), (n, 1))
    plane = float(h.mean())
    xs = np.tile(np.arange(n, dtype=float), (n, 1))
    seen = seen_through(xs, h, plane, _dir(e, 0), step=0.01)
    t = math.tan(math.radians(e))
    want = xs + (a * xs - plane) / (t - a)
    inner = (want > 1) & (want < n - 2)
    assert np.abs(seen - want)[inner].max() < 0.05  # the march's step (0.01) times its slope gain
    # flat: each texel shows itself; from the zenith too
    assert np.allclose(seen_through(xs, np.zeros((n, n)), 0.0, _dir(30, 10)), xs)
    assert np.allclose(seen_through(xs, h, plane, [0, 0, 1]), xs)


def test_the_forecast_of_a_flat_sample_is_zero_and_needs_enough_passing_configurations():
    views = [_dir(e, a) for e, a in ((70, 0), (60, 90), (50, 180), (45, 270), (65, 45), (55, 135))]
    assert forecast_height_error(np.zeros((32, 32)), LIGHTS, views, 0.3) == pytest.approx(0.0, abs=1e-6)
    # three configurations pass: under the 4 the refinement needs
    assert forecast_height_error(_ridges(32), LIGHTS[:3], views[:3], 0.3) is None
    with pytest.raises(RigTwinError, match="finite 2-D height map"):
        forecast_height_error(np.full((8, 8), np.nan), LIGHTS, views, 0.3)


def test_views_across_the_ridges_recover_less_of_them_than_views_along_them():
    """The design dependence the forecast exists for: rectified at the plane, a view across the
    ridges shifts their shading by their parallax, one along them does not; lower views shift more."""
    h = _ridges()
    along = [_dir(45, 90 + (k % 2) * 180) for k in range(6)]   # views along y: no shift across the ridges
    across = [_dir(45, (k % 2) * 180) for k in range(6)]       # views along x
    steep = [_dir(75, (k % 2) * 180) for k in range(6)]
    f_along, f_across, f_steep = (forecast_height_error(h, LIGHTS, v, 0.3) for v in (along, across, steep))
    rms = float(h.std())
    assert f_along < f_across and f_steep < f_across
    # the 45 deg views shift the shading across the ridges by at most their amplitude (1 texel) of a
    # 12-texel period, 30 deg of phase: an error of |1 - exp(i pi / 6)| = 0.52 of the relief at the
    # peaks and less elsewhere (measured 0.38 of it, along 0.25, steep 0.28; 2026-12-25)
    assert 0 < f_along < rms and f_across < 0.52 * rms
    # the same inputs give the same figure
    assert forecast_height_error(h, LIGHTS, across, 0.3) == f_across
    # more blur, less of the relief's slopes survive (the deblur's gain is bounded)
    assert forecast_height_error(h, LIGHTS, along, 3.0) > f_along


def test_the_model_uses_the_forecast_on_the_low_resolution_path_only():
    k = rel.constants()
    lowres = rel.Design(multiview=False, why_not=("0.65 px per texel",))
    assert rel.height_error_with(0.75, lowres, k, 1.0, 0.3) == pytest.approx(rel.LOWRES_FORECAST_GAIN * 0.3)
    assert rel.height_error_with(0.75, lowres, k) == pytest.approx(rel.LOWRES_ERROR_FRACTION * 0.75)
    # both refinements: the fraction, the forecast has no say
    assert rel.height_error_with(0.75, rel.FULL_DESIGN, k, 1.0, 0.3) == pytest.approx(rel.HEIGHT_ERROR_FRACTION * 0.75)
    with pytest.raises(RigTwinError, match="height forecast"):
        rel.height_error_with(0.75, lowres, k, 1.0, float("nan"))
    views = [_dir(e, 30 * i) for i, e in enumerate((80, 60, 45, 30, 20, 12))]
    r = rel.reliability_report(views, {1: 0.75e-4}, 1e-4, {1: "corduroy"}, lowres, forecasts={1: 0.3})[0]
    assert r["height_forecast_texel"] == 0.3 and r["predicted_height_error_texel"] == pytest.approx(
        rel.LOWRES_FORECAST_GAIN * 0.3)
    assert r["prediction_spread_deg"] == rel.PREDICTION_SPREAD_FORECAST_DEG
    assert "forecast on its height map" in r["height_warning"]  # 1.12 x 0.3 texel: over the 0.3 bound
    from twin.planner.plan_report import reliability_html

    assert "forecast on its height map" in reliability_html([r]) and "forecast" not in reliability_html(
        [rel.reliability_report(views, {1: 0.75e-4}, 1e-4, {1: "corduroy"}, lowres)[0]])
    r0 = rel.reliability_report(views, {1: 0.75e-4}, 1e-4, {1: "corduroy"}, lowres)[0]
    assert "forecast" not in r0["height_warning"]
    assert r0["height_forecast_texel"] is None and r0["prediction_spread_deg"] == rel.PREDICTION_SPREAD_DEG[
        "photometric, low resolution"]
    # a higher forecast predicts a higher reliable elevation
    r2 = rel.reliability_report(views, {1: 0.75e-4}, 1e-4, {1: "corduroy"}, lowres, forecasts={1: 0.45})[0]
    assert r2["predicted_reliable_min_elevation_deg"] > r["predicted_reliable_min_elevation_deg"]


def test_the_plan_forecasts_only_samples_on_the_low_resolution_path():
    rig = load_rig(DEFAULT_RIG)
    spacing = 2e-4
    h = _ridges(48) * spacing  # metres, 0.71 texel RMS: the stereo keeps it
    shapes = {0: rel.ReliefShape(h, spacing), 1: rel.ReliefShape(h * 0.2, spacing)}
    reliefs = {s: shapes[s].rms_m for s in shapes}
    views = [_dir(e, a) for e, a in ((70, 0), (60, 90), (50, 180), (45, 270), (65, 45), (55, 135))]
    cfgs = [SimpleNamespace(light_dir=light, view_dir=v) for light, v in zip(LIGHTS, views)]
    lowres = rel.Design(multiview=False)
    fc = cd.height_forecasts(cfgs, rig, reliefs, spacing, lowres, shapes, scale=0.125)
    assert set(fc) == {0} and 0 < fc[0] < shapes[0].rms_m / spacing  # slot 1 is shallow: no forecast
    assert cd.height_forecasts(cfgs, rig, reliefs, spacing, rel.FULL_DESIGN, shapes) == {}
    assert cd.height_forecasts(cfgs, rig, reliefs, spacing, lowres, None) == {}
    # a map at half the texel spacing is resampled onto the texels first
    fine = rel.ReliefShape(np.repeat(np.repeat(h, 2, 0), 2, 1), spacing / 2)
    assert cd.resample_to_texels(fine.height_m, fine.pixel_m, spacing).shape == (48, 48)


def test_blur_gaussian_spreads_a_point_by_its_covariance():
    from pipeline.blur import blur_gaussian

    a = np.zeros((64, 64))
    a[32, 32] = 1.0
    cov = np.array([[4.0, 1.0], [1.0, 2.0]])  # axes columns (x), rows (y)
    b = blur_gaussian(a, cov)
    yy, xx = np.mgrid[0:64, 0:64]
    assert b.sum() == pytest.approx(1.0, abs=1e-6)  # the transfer at f = 0 is 1; its tails beyond the padding
    m = np.array([(b * (xx - 32) ** 2).sum(), (b * (xx - 32) * (yy - 32)).sum(), (b * (yy - 32) ** 2).sum()])
    assert m == pytest.approx([4.0, 1.0, 2.0], abs=0.02)  # the sampled Gaussian's moments
