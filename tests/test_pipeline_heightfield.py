"""Heightfield by Roy's max-flow stereo (pipeline/heightfield.py), on cheap synthetic views: a
random texture on a known heightfield seen by 5 pinhole cameras, rendered by intersecting each
pixel's ray with the heightfield (fixed-point iteration) and sampling the texture there. No
Mitsuba, no capture directory."""
import math

import cv2
import numpy as np
import pytest
from scipy.ndimage import gaussian_filter, map_coordinates

from pipeline.grid import TexelGrid
from pipeline.heightfield import (HEIGHT_METHODS, _normalised_patches, _project_remap,
                                  _split_half_selection, _view_pairs, cost_volume, min_cut_labels,
                                  pair_cost_volume, reconstruct_height)
from pipeline.mvs_refine import refine_photoconsistency
from twin.errors import RigTwinError

SPACING = 1e-4        # texel spacing of the test grid (0.1 mm)
N = 96                # texels per side
F_PX = 2000.0         # focal length (px); at 0.2 m a pixel covers 0.1 mm on the sample, one texel
DIST = 0.2            # camera distance from the origin (m)
VIEWS = [(90, 0), (55, 0), (55, 90), (55, 180), (55, 270)]  # (elevation, azimuth) in degrees


def _look_at(C):
    """OpenCV (rvec, tvec) of a camera at C looking at the origin."""
    z = -C / np.linalg.norm(C)
    up = np.array([0.0, 1.0, 0.0]) if abs(z[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z], 1)  # world-from-camera
    rvec, _ = cv2.Rodrigues(R.T)
    return rvec.ravel(), -R.T @ C


def _views(rng, hfun, noise=0.004, textured=True, size=220):
    """Images and cameras of a texture (side 2 cm, 0.5 +- 0.15, correlation ~0.1 mm) lying on
    z = hfun(x, y), plus Gaussian noise of ``noise``."""
    L, n = 0.02, 400
    tex = gaussian_filter(rng.standard_normal((n, n)), 2.0)
    tex = 0.5 + 0.15 * tex / tex.std() if textured else np.full((n, n), 0.5)
    K = np.array([[F_PX, 0, size / 2], [0, F_PX, size / 2], [0, 0, 1.0]])
    u, v = np.meshgrid(np.arange(size), np.arange(size))
    images, cameras = [], []
    for el, az in VIEWS:
        el, az = math.radians(el), math.radians(az)
        C = DIST * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        rvec, tvec = _look_at(C)
        Rcw, _ = cv2.Rodrigues(rvec)
        d = np.stack([(u - K[0, 2]) / F_PX, (v - K[1, 2]) / F_PX, np.ones(u.shape)], -1) @ Rcw  # world rays
        z = np.zeros(u.shape)
        for _ in range(30):  # contraction: |grad h| * tan(35 deg) < 1 for the bumps used here
            t = (z - C[2]) / d[..., 2]
            x, y = C[0] + t * d[..., 0], C[1] + t * d[..., 1]
            z = hfun(x, y)
        img = map_coordinates(tex, [(y + L / 2) / L * n - 0.5, (x + L / 2) / L * n - 0.5], order=3, mode="reflect")
        images.append((img + rng.normal(0, noise, img.shape)).astype(np.float32))
        cameras.append((K, np.zeros(5), rvec, tvec))
    return images, cameras


def _grid():
    return TexelGrid(-N * SPACING / 2 + SPACING / 2, -N * SPACING / 2 + SPACING / 2, SPACING, N, N)


def _bump(x, y):
    return 0.3e-3 * np.exp(-(x ** 2 + y ** 2) / (2 * (2.5e-3) ** 2))  # 3 texels high, sigma 25 texels


def test_bump_recovered(rng):
    grid = _grid()
    images, cameras = _views(rng, _bump)
    r = reconstruct_height(images, cameras, grid, z_range_m=(-0.5e-3, 0.8e-3), n_levels=3, smoothness=0.05)
    x, y = grid.xy()
    err = r.height - _bump(x, y) / SPACING
    inner = err[6:-6, 6:-6]  # the outer ring's 3x3 patches are clamped at the grid edge
    # pixel = texel and 5 views 35 degrees off the zenith (parallax 0.7 px per texel of height):
    # a 0.1-texel (0.07 px) RMS needs sub-step refinement of the 0.17-texel final depth step
    # (quantisation alone gives 0.05); 0.15 texel is 5 % of the bump
    assert np.sqrt(np.mean(inner ** 2)) < 0.15
    assert np.max(np.abs(inner)) < 0.6  # no outlier of more than 3 final depth steps
    peak = r.height[N // 2 - 2:N // 2 + 2, N // 2 - 2:N // 2 + 2].mean()
    assert abs(peak - 3.0) < 0.3  # the top of the bump, not a smoothed-away one
    assert r.height.shape == (N, N) and r.height.dtype == np.float32
    assert [lv["decimation"] for lv in r.levels] == [4, 2, 1]
    assert r.views_used == list(range(len(VIEWS)))


def test_same_input_same_output(rng):
    grid = _grid()
    images, cameras = _views(rng, _bump)
    a = reconstruct_height(images, cameras, grid, z_range_m=(-0.5e-3, 0.8e-3), n_levels=2)
    b = reconstruct_height(images, cameras, grid, z_range_m=(-0.5e-3, 0.8e-3), n_levels=2)
    assert np.array_equal(a.height, b.height)


def test_textureless_gives_flat_plane(rng):
    """Constant images carry no depth information: the smoothness and the tie-break towards
    the sample plane must give exactly the plane, not noise or the top of the search range."""
    grid = _grid()
    images, cameras = _views(rng, lambda x, y: 0 * x, noise=0.0, textured=False)
    r = reconstruct_height(images, cameras, grid, z_range_m=(-0.5e-3, 0.8e-3), n_levels=3, smoothness=0.05)
    # z = 0 is not one of the first level's depths (-0.5 ... 0.8 mm in 17 steps): the nearest is
    # 0.0125 mm = 0.125 texel; later levels centre their (odd) bands on it and keep it
    assert np.ptp(r.height) == 0.0
    assert abs(float(r.height[0, 0])) < 0.13


def test_textureless_with_noise_stays_flat(rng):
    """Sensor-like noise (0.4 % of the level, under the 2 % contrast floor) on a blank sample:
    the answer stays near the plane instead of following the noise."""
    grid = _grid()
    images, cameras = _views(rng, lambda x, y: 0 * x, noise=0.002, textured=False)
    r = reconstruct_height(images, cameras, grid, z_range_m=(-0.5e-3, 0.8e-3), n_levels=3, smoothness=0.05)
    # a noise-driven answer would spread over the +-5 texel range; one final depth step
    # (0.17 texel) of spread allows the sub-step refinement's jitter
    assert np.std(r.height) < 0.2
    assert abs(float(np.mean(r.height))) < 1.0


def test_min_cut_exact_on_small_volumes(rng):
    cost = rng.uniform(0, 1, (6, 5, 7))
    # no smoothness: every column takes its own cheapest depth
    lab, flow = min_cut_labels(cost, 0.0)
    assert np.array_equal(lab, cost.argmin(0))
    assert flow == pytest.approx(cost.min(0).sum(), rel=1e-9)
    # overwhelming smoothness: one depth for all, the cheapest in total
    lab, flow = min_cut_labels(cost, 1e3)
    assert np.all(lab == cost.sum((1, 2)).argmin())
    assert flow == pytest.approx(cost.sum((1, 2)).min(), rel=1e-9)
    # a single column with a strong neighbour pull: energy = cost + w |l_p - l_q| exactly
    c = np.array([[[0.0, 1.0]], [[1.0, 1.0]], [[1.0, 0.0]]])  # (3 depths, 1, 2): minima at 0 and 2
    lab, flow = min_cut_labels(c, 0.4)  # splitting costs 2 * 0.4 < 1: keep both minima
    assert lab.tolist() == [[0, 2]] and flow == pytest.approx(0.8)
    lab, flow = min_cut_labels(c, 0.6)  # 2 * 0.6 > 1: both at one minimum (ties broken either way)
    assert lab[0, 0] == lab[0, 1] and flow == pytest.approx(1.0)


def test_cost_is_mean_pairwise_ncc(rng):
    """The view-by-view accumulation equals the mean over all pairs of the explicit 3x3 NCC."""
    grid = _grid()
    images, cameras = _views(rng, _bump)
    images, cameras = images[:4], cameras[:4]
    base = np.zeros(grid.shape)
    cost, n_seen = cost_volume(images, cameras, grid, base, np.array([0.1e-3]), contrast_floor=0.0, prefilter=False)
    vecs = [_normalised_patches(_project_remap(im, *cam, grid.points(np.full(grid.shape, 1.0))), 1, 0.0)[0]
            for im, cam in zip(images, cameras)]
    pairs = [(vecs[i] * vecs[j]).sum(0) for i in range(4) for j in range(i + 1, 4)]
    expect = 1 - np.mean(pairs, axis=0)
    assert np.all(n_seen == 4)
    assert np.allclose(cost[0], expect, atol=1e-5)  # float32 sums of 9-vectors: ~1e-7 relative


def test_errors():
    grid = _grid()
    cam = (np.eye(3), np.zeros(5), np.zeros(3), np.array([0, 0, -1.0]))  # centre at z = 1 m
    img = np.zeros((10, 10), np.float32)
    with pytest.raises(RigTwinError, match="unknown method"):
        reconstruct_height([img, img], [cam, cam], grid, method="nope")
    with pytest.raises(RigTwinError, match="2 images but 1 cameras"):
        reconstruct_height([img, img], [cam], grid)
    with pytest.raises(RigTwinError, match="at least 2"):
        reconstruct_height([img, img], [cam, cam], grid, min_elevation_rad=2.0)
    with pytest.raises(RigTwinError, match="sample windows"):
        reconstruct_height([img, img], [cam, cam], grid, window=3)
    with pytest.raises(RigTwinError, match="smoothness has 2 values for 3 levels"):
        reconstruct_height([img, img], [cam, cam], grid, smoothness=[1.0, 2.0])
    assert "roy_1999" in HEIGHT_METHODS


# ---------------------------------------------------------------------------------------------
# view pairs, robust aggregation, split-half model selection


def test_view_pairs_are_symmetric_neighbours(rng):
    _images, cameras = _views(rng, _bump, size=8)
    pairs, partners = _view_pairs(cameras, 2, math.radians(40.0))
    # the 4 side views (55 deg, 90 deg apart in azimuth) are 35 deg from the top view and 49 deg
    # (arccos(cos^2 55)) from their azimuthal neighbours: only the pairs with the top view qualify
    assert pairs == [(0, 1), (0, 2), (0, 3), (0, 4)]
    assert [p.tolist() for p in partners] == [[1, 2, 3, 4], [0], [0], [0], [0]]
    pairs, _ = _view_pairs(cameras, 2, math.radians(60.0))
    assert (1, 2) in pairs and (1, 3) not in pairs  # opposite side views are 70 deg apart


def test_pair_cost_equals_patch_vector_cost(rng):
    """Box-filter moments give the same regularised NCC as the explicit 3x3 patch vectors."""
    grid = _grid()
    images, cameras = _views(rng, _bump)
    base = np.zeros(grid.shape)
    offs = np.array([0.0, 0.1e-3])
    ref, n_ref = cost_volume(images, cameras, grid, base, offs, prefilter=False)
    n = len(images)
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    partners = [np.array([j for j in range(n) if j != i]) for i in range(n)]
    cost, n_seen = pair_cost_volume(images, cameras, grid, base, offs, pairs=pairs, partners=partners,
                                    aggregation="mean", prefilter=False)
    # the mean over views of each view's mean over partners equals the mean over pairs when all
    # views see the texel (all do here); float32 moments of offset-removed values: ~1e-5
    assert np.array_equal(n_seen, n_ref)
    assert np.allclose(cost, ref, atol=2e-4)


def test_best_half_under_a_view_dependent_highlight(rng):
    """A glossy-like highlight: in 2 of the 5 views a bright textured blob that is fixed in the
    image (it moves over the surface with the view, as a reflection does). Keeping each view's
    best half of its partners (Kang & Szeliski) still finds the plane under the highlight, and
    its cost there stays that of the consistent pairs."""
    flat = lambda x, y: 0 * x  # noqa: E731
    grid = _grid()
    images, cameras = _views(rng, flat)
    u, v = np.meshgrid(np.arange(220), np.arange(220))
    blob = np.exp(-((u - 110) ** 2 + (v - 110) ** 2) / (2 * 25.0 ** 2))
    glint = gaussian_filter(rng.standard_normal((220, 220)), 1.0)
    for k in (1, 3):  # opposite side views: their highlight patterns disagree with every other view
        images[k] = (images[k] + blob * (0.6 + 0.5 * glint / glint.std())).astype(np.float32)
    kw = dict(z_range_m=(-0.5e-3, 0.5e-3), n_levels=2, smoothness=0.05, selection=None, keep_cost=True)
    mean = reconstruct_height(images, cameras, grid, aggregation="mean", **kw)
    best = reconstruct_height(images, cameras, grid, aggregation="best", **kw)
    c = slice(N // 2 - 16, N // 2 + 16)  # the highlight's footprint (sigma 25 px = 25 texels)
    rms = float(np.sqrt(np.mean(best.height[c, c] ** 2)))
    # truth is the plane; 0.25 texel = 1.5 final depth steps (the bump test reaches 0.15 without
    # a highlight)
    assert rms < 0.25
    # under the highlight 6 of the 10 pairs involve a highlighted view and correlate ~0: the mean
    # over pairs' best cost rises towards 1 - 0.4 * NCC_clean, the best half keeps ~1 - NCC_clean
    cm = mean.cost.min(axis=0)[c, c].mean()
    cb = best.cost.min(axis=0)[c, c].mean()
    assert cb < cm - 0.2


def test_split_half_criterion_on_known_signal_and_noise(rng):
    s = gaussian_filter(rng.standard_normal((64, 64)), 2.0)
    s *= 0.5 / s.std()                            # relief of std 0.5 texel
    n_a, n_b = (rng.normal(0, 0.3, s.shape) for _ in range(2))  # halves' noise, std 0.3
    sel = _split_half_selection(s + (n_a + n_b) / 2, s + n_a, s + n_b)
    # var(s) = 0.25 against a full-estimate noise variance 0.3^2 / 2 = 0.045: kept, and the
    # estimates are within sampling error (4096 texels, ~3 % relative, smoothing makes it ~10 %)
    assert sel["relief_kept"]
    assert sel["signal_var_texel2"] == pytest.approx(0.25, rel=0.15)
    assert sel["noise_var_texel2"] == pytest.approx(0.045, rel=0.15)
    sel = _split_half_selection((n_a + n_b) / 2, n_a, n_b)  # noise only: cov ~ 0 +- 0.0015
    assert not sel["relief_kept"]
    sel = _split_half_selection(0.2 * s + (n_a + n_b) / 2, 0.2 * s + n_a, 0.2 * s + n_b)
    assert not sel["relief_kept"]  # var(s) = 0.01 under the noise 0.045: the plane is better


def test_selection_keeps_a_real_bump(rng):
    grid = _grid()
    images, cameras = _views(rng, _bump)
    r = reconstruct_height(images, cameras, grid, z_range_m=(-0.5e-3, 0.8e-3), n_levels=3, smoothness=0.05)
    assert r.selection is not None and r.selection["relief_kept"]
    assert np.ptp(r.height) > 2.5  # the 3-texel bump, not the fallback plane


def test_selection_falls_back_to_the_plane(rng):
    """A flat textured sample under heavy noise: the stereo surface is noise that the high and the
    low views do not share, so the result is the sample plane (planar rectification)."""
    grid = _grid()
    images, cameras = _views(rng, lambda x, y: 0 * x, noise=0.08)
    kw = dict(z_range_m=(-0.5e-3, 0.8e-3), n_levels=2, smoothness=0.05)
    off = reconstruct_height(images, cameras, grid, selection=None, **kw)
    assert np.std(off.height) > 0.05  # without selection the noise shows (a few depth steps)
    r = reconstruct_height(images, cameras, grid, **kw)
    assert r.selection["criterion"] == "elevation_split" and not r.selection["relief_kept"]
    assert np.all(r.height == 0.0)
    with pytest.raises(RigTwinError, match="selection must be"):
        reconstruct_height(images, cameras, grid, selection="nope", **kw)


def _wales(x, y):
    return 1.0e-4 * np.sin(2 * np.pi * x / 8e-4)  # ridges along y: period 8 texels, amplitude 1 texel


def _wales_stereo(rng):
    """The wales seen by the five views, their truth (texel units) and Roy's heights of them."""
    grid = _grid()
    images, cameras = _views(rng, _wales)
    x, y = grid.xy()
    r = reconstruct_height(images, cameras, grid, z_range_m=(-0.3e-3, 0.3e-3), n_levels=3, smoothness=0.05,
                           selection=None)
    return grid, images, cameras, _wales(x, y) / SPACING, r


def test_photoconsistency_refinement_recovers_what_the_patches_flatten(rng):
    """Roy's 3x3 patches flatten a relief a few texels wide (the corduroy's wales); the
    refinement reprojects every texel at its own height. Measured on this case: Roy 0.289 texel RMS,
    refined 0.238 (ratio 0.82; generators seeded 0 and 1: 0.84, 0.85), the relief's gain 0.65 ->
    0.80; the bound 0.9 leaves the seeds' spread its margin."""
    grid, images, cameras, truth, r = _wales_stereo(rng)
    h, info = refine_photoconsistency(images, cameras, grid, r.window, r.height, threads=1)
    inner = (slice(6, -6), slice(6, -6))  # the outer ring's patches are clamped at the grid edge
    e0 = np.sqrt(np.mean((r.height - truth)[inner] ** 2))
    e1 = np.sqrt(np.mean((h - truth)[inner] ** 2))
    assert e1 < 0.9 * e0, (e0, e1)
    assert info["method"] == "pons_2007" and info["views"] == 5 and info["score_after"] < info["score_before"]
    assert h.shape == r.height.shape and np.isfinite(h).all()
    # the same inputs give the same heights, on any number of threads (process's byte-identical runs)
    assert np.array_equal(h, refine_photoconsistency(images, cameras, grid, r.window, r.height, threads=2)[0])


def test_photoconsistency_projection_is_opencvs(rng):
    """The refinement's torch projection against cv2.projectPoints, with every coefficient of
    (k1, k2, p1, p2, k3) set (float64 both: agreement to 1e-9 px); 8 coefficients raise."""
    import torch

    from pipeline.mvs_refine import _torch_project

    K = np.array([[6000.0, 0, 1090], [0, 6010.0, 720], [0, 0, 1]])
    dist = np.array([1.1, -36.4, 2e-4, -1.5e-4, 409.0])
    rvec, tvec = _look_at(np.array([0.3, -0.2, 0.8]))
    P = rng.uniform(-0.03, 0.03, (50, 3))
    want, _ = cv2.projectPoints(P.reshape(-1, 1, 3), rvec, tvec, K, dist)
    R, _ = cv2.Rodrigues(rvec)
    got = _torch_project(torch.as_tensor(P), R, tvec, K, dist).numpy()
    np.testing.assert_allclose(got, want.reshape(-1, 2), atol=1e-9)
    with pytest.raises(RigTwinError, match="distortion"):
        _torch_project(torch.as_tensor(P), R, tvec, K, np.r_[dist, 0.1, 0, 0])


def test_photoconsistency_checks_its_window():
    grid = _grid()
    with pytest.raises(RigTwinError, match="does not match the window"):
        refine_photoconsistency([], [], grid, (slice(0, 10), slice(0, 10)), np.zeros((5, 5)))


def test_photoconsistency_ignores_views_cut_by_their_image_edge(rng):
    """Two of the five views cut so that part of the window projects outside their images: those
    texels must not vote with the image's clamped edge. Measured: refined 0.272 texel RMS against
    the stereo's 0.289 (all views whole: 0.238); letting the clamped values vote gave 0.486, worse
    than the stereo it starts from."""
    grid, images, cameras, truth, r = _wales_stereo(rng)
    cut = list(images)
    cut[1], cut[2] = images[1][:, :100].copy(), images[2][:120].copy()  # 220 x 220 px each
    h, _ = refine_photoconsistency(cut, cameras, grid, r.window, r.height, threads=1)
    inner = (slice(6, -6), slice(6, -6))
    e0 = np.sqrt(np.mean((r.height - truth)[inner] ** 2))
    e1 = np.sqrt(np.mean((h - truth)[inner] ** 2))
    assert e1 < e0, (e0, e1)
