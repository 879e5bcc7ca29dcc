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
from pipeline.heightfield import (HEIGHT_METHODS, _normalised_patches, _project_remap, cost_volume,
                                  min_cut_labels, reconstruct_height)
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
