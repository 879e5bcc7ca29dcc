"""The geometry's extremes (issue 20): 5 deg views and lights, the zenith, a nearly black sample,
a 1 mm relief. Each is handled or reported with a named message, never a silent NaN or a
texture shifted by whole texels. (The saturated mirror highlight is the HDR merge's extreme:
tests/test_pipeline_raw_hdr.py::test_merge_saturated_and_black_pixels.)"""
import math

import numpy as np
import pytest

from pipeline.evaluate import registration_error, reliable_min_elevation
from pipeline.grid import TexelGrid
from pipeline.heightfield import range_edge_check
from pipeline.photometric import fuse_nehab_2005, slopes_from_normals, woodham_1980_robust
from twin.planner.reliability import predicted_registration_texel, predicted_reliable_min_elevation_deg

SPACING = 1.953125e-4  # the default texel spacing (m)


def _dir(el_deg, az_deg):
    e, a = math.radians(el_deg), math.radians(az_deg)
    return np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])


def _camera(el_deg, az_deg=0.0, f=3000.0):
    C = 0.9 * _dir(el_deg, az_deg)
    z = -C / np.linalg.norm(C)
    up = np.array([0, 0, 1.0]) if abs(z[2]) < 0.999 else np.array([0, 1.0, 0])  # zenith: any up
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    R_cw = np.stack([x, np.cross(z, x), z])
    return np.array([[f, 0, 500.0], [0, f, 400.0], [0, 0, 1]]), np.zeros(5), R_cw, -R_cw @ C


def _sinusoid(ny=40, nx=40, amp=1.0):
    r, c = np.mgrid[0:ny, 0:nx].astype(float)
    return amp * np.sin(2 * np.pi * c / 14.0) * np.sin(2 * np.pi * r / 18.0)


@pytest.mark.parametrize("el", [90.0, 5.0])
def test_registration_is_finite_at_the_zenith_and_at_5_deg(el):
    g = TexelGrid(-0.004, -0.004, SPACING, 40, 40)
    cam = _camera(el)
    h = _sinusoid()
    e = registration_error(g, h, h, cam, cam, np.ones(g.shape, bool))
    assert e.size == g.shape[0] * g.shape[1] and np.isfinite(e).all() and e.max() < 1e-6
    # a height error of 0.1 texel at 5 deg: about 0.1 / tan(5 deg) = 1.1 texel, not NaN or 0
    e = registration_error(g, h + 0.1, h, cam, cam, np.ones(g.shape, bool))
    # 5 %: perspective; at the zenith a texel 4 mm off the axis still moves 0.1 * 4 / 900 texel
    assert np.median(e) == pytest.approx(0.1 / math.tan(math.radians(el)), rel=0.05, abs=1e-3)


def test_reliability_model_at_the_ends_of_the_hemisphere():
    assert np.isfinite(predicted_registration_texel([5.0, 90.0, 0.0], 0.5)).all()
    # a flat sample: no height error, only the pose floor (under half a texel): reliable at every elevation
    assert predicted_reliable_min_elevation_deg(0.0) == 0.0
    assert 0 < predicted_reliable_min_elevation_deg(0.05) < 15
    assert reliable_min_elevation([90.0, 5.0], [0.05, 0.4]) == (5.0, "lower_bound")


def test_photometric_stereo_leaves_out_5_deg_and_zenith_mirror_configurations():
    lights = [_dir(90, 0), _dir(5, 40), _dir(60, 10), _dir(55, 100), _dir(50, 200), _dir(45, 290), _dir(65, 250)]
    views = [_dir(90, 0), _dir(60, 200), _dir(5, 30), _dir(50, 120), _dir(55, 210), _dir(50, 300), _dir(60, 260)]
    h = _sinusoid()
    n = np.stack([-np.gradient(h, axis=1), -np.gradient(h, axis=0), np.ones_like(h)], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    T = np.stack([np.clip(n @ l, 0, None) * 0.5 / np.pi for l in lights])
    res = woodham_1980_robust(T, lights, views)
    # 0: light and view at the zenith (the mirror direction); 1: a 5 deg light; 2: a 5 deg view
    assert not {0, 1, 2} & set(res["configurations"]) and set(res["configurations"]) == {3, 4, 5, 6}
    assert np.isfinite(res["normal"][res["ok"]]).all() and not np.isnan(res["rho_pi"]).any()


def test_a_nearly_black_sample_gets_its_normals_not_nan(rng):
    lights = [_dir(e, a) for e, a in [(70, 0), (55, 70), (60, 150), (45, 220), (50, 300), (35, 30), (40, 120)]]
    views = [_dir(50, a + 30) for a in (0, 70, 150, 220, 300, 30, 120)]
    h = _sinusoid()
    n = np.stack([-np.gradient(h, axis=1), -np.gradient(h, axis=0), np.ones_like(h)], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    T = np.stack([np.clip(n @ l, 0, None) * 0.02 / np.pi for l in lights])
    T = T + rng.normal(0, 1e-5, T.shape)  # noise 0.2 % of the black sample's level
    res = woodham_1980_robust(T, lights, views)
    ok = res["ok"]
    assert ok.mean() > 0.9
    ang = np.degrees(np.arccos(np.clip((res["normal"][ok] * n[ok]).sum(-1), -1, 1)))
    assert np.percentile(ang, 95) < 3.0  # 0.2 % noise on 7 lights: a degree or two
    assert np.median(res["rho_pi"][ok]) == pytest.approx(0.02 / np.pi, rel=0.02)
    assert not np.isnan(res["rho_pi"]).any()


def test_a_1mm_relief_is_reported_when_it_leaves_the_searched_range():
    amp = 1.0e-3 / SPACING  # 1 mm in texels (5.1)
    frac, warn = range_edge_check(np.clip(_sinusoid(amp=amp), -0.5e-3 / SPACING, 1.5e-3 / SPACING), SPACING,
                                  (-0.5e-3, 1.5e-3), "sample 1")
    assert frac > 0.1 and "sample 1" in warn and "height_z_range_mm" in warn
    frac, warn = range_edge_check(_sinusoid(amp=0.3e-3 / SPACING), SPACING, (-0.5e-3, 1.5e-3))
    assert frac == 0.0 and warn is None
    _f, warn = range_edge_check(np.full((4, 4), np.nan), SPACING, (-0.5e-3, 1.5e-3), "s0")
    assert "no finite height" in warn


def test_fusion_keeps_a_1mm_relief_from_its_normals():
    h = _sinusoid(amp=1.0e-3 / SPACING)  # 5 texels of amplitude, slopes up to 60 deg
    n = np.stack([-np.gradient(h, axis=1), -np.gradient(h, axis=0), np.ones_like(h)], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    p, q = slopes_from_normals(n)
    fused = fuse_nehab_2005(np.zeros_like(h), p, q, np.ones(h.shape, bool), lam=0.01)
    # central-difference slopes of a 14-texel period: the reconstruction is within 10 % of the relief
    assert np.sqrt(np.mean((fused - h) ** 2)) < 0.1 * np.sqrt(np.mean(h ** 2))
    assert np.isfinite(fused).all()
