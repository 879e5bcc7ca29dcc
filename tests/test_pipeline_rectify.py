"""Rectification (pipeline/rectify.py): the sampling positions are exactly the projected texel
points (plane and heightfield), NaN outside the image, blocks give the same result, a textured
plane comes back as its texture, and the texel footprint matches the camera geometry."""
import math

import numpy as np
import pytest

from pipeline.frame import project_points
from pipeline.grid import TexelGrid
from pipeline.rectify import rectify, texel_footprint, texel_jacobian

W, H, F = 543, 362, 1509.66  # the twin's camera at scale 1/16
K = np.array([[F, 0, 272.1], [0, F, 180.2], [0, 0, 1.0]])
DIST = np.array([0.3, -2.0, 2e-4, -1.5e-4, 0.0])
GRID = TexelGrid(-0.05 + 0.0005, -0.05 + 0.0005, 0.001, 100, 100)  # the aperture at 1 mm texels


def _pose(az_deg, el_deg, dist_m=0.902):
    import cv2

    az, el = math.radians(az_deg), math.radians(el_deg)
    d = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    z = -d
    x = np.array([-math.sin(az), math.cos(az), 0.0])
    R = np.column_stack([x, np.cross(z, x), z])
    rv, _ = cv2.Rodrigues(R.T)
    return rv.ravel(), -R.T @ (dist_m * d)


def _coordinate_image():
    """Channels u, v (pixel coordinates) and 1: bilinear interpolation reproduces u and v exactly."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float32)
    return np.stack([u, v, np.ones_like(u)], -1)


@pytest.mark.parametrize("height", [None, "bumps"])
def test_samples_at_the_projected_texel_points(height):
    rv, tv = _pose(40, 50)
    h = None if height is None else 3.0 * np.sin(np.arange(100)[None, :] / 7.0) * np.cos(np.arange(100)[:, None] / 5.0)
    out = rectify(_coordinate_image(), K, DIST, rv, tv, GRID, height=h)
    uv = project_points(GRID.points(h), K, DIST, rv, tv)
    ok = np.isfinite(out[..., 0])
    assert ok.mean() > 0.99  # the whole aperture is in view at 50 deg elevation
    # float32 maps and image: 1e-3 px at coordinates up to ~540
    np.testing.assert_allclose(out[ok][:, :2], uv[ok], atol=2e-3)
    if h is not None:  # a heightfield moves the sampling points (here by up to ~2 px)
        flat = project_points(GRID.points(None), K, DIST, rv, tv)
        assert np.nanmax(np.hypot(*(uv - flat).reshape(-1, 2).T)) > 1.0


def test_outside_the_image_is_nan_and_blocks_agree():
    rv, tv = _pose(0, 60, dist_m=0.3)  # close up: the grid overflows the image
    img = _coordinate_image()
    a = rectify(img, K, DIST, rv, tv, GRID)
    b = rectify(img, K, DIST, rv, tv, GRID, block_texels=37)  # many small blocks, ragged rows
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    np.testing.assert_array_equal(a[np.isfinite(a)], b[np.isfinite(b)])
    uv = project_points(GRID.points(), K, DIST, rv, tv)
    inside = (uv[..., 0] >= -0.5) & (uv[..., 0] <= W - 0.5) & (uv[..., 1] >= -0.5) & (uv[..., 1] <= H - 0.5)
    assert 0.1 < inside.mean() < 0.9
    np.testing.assert_array_equal(np.isfinite(a[..., 0]), inside)
    assert rectify(img[..., 0], K, DIST, rv, tv, GRID).shape == (100, 100)  # 2-D in, 2-D out


def test_textured_plane_comes_back():
    # an image of a plane textured with a smooth pattern t(x, y), drawn by casting every pixel's
    # ray onto z = 0 (twin.simulator.optics.pixel_rays, the exact inverse of the projection)
    from twin.simulator.optics import CameraModel, pixel_rays

    import cv2

    rv, tv = _pose(120, 35)
    R = cv2.Rodrigues(rv)[0].T
    C = -R @ tv
    cam = CameraModel(W, H, F, F, K[0, 2], K[1, 2], tuple(DIST), 1 / 16, 0.0, None)
    v, u = np.mgrid[0:H, 0:W]
    d = pixel_rays(cam, C, R, np.column_stack([u.ravel(), v.ravel()]).astype(float))
    s = -C[2] / d[:, 2]
    P = C + s[:, None] * d
    tex = lambda x, y: 0.5 + 0.4 * np.sin(x / 0.006) * np.cos(y / 0.009)  # 38 and 57 mm periods
    img = np.where(s[:, None] > 0, tex(P[:, 0], P[:, 1])[:, None], np.nan).reshape(H, W, 1).astype(np.float32)
    out = rectify(img, K, DIST, rv, tv, GRID)[..., 0]
    x, y = GRID.xy()
    ok = np.isfinite(out)
    # bilinear interpolation of a pattern sampled at ~2.4 px per texel along the foreshortened
    # direction: error ~ (pixel / period)^2 / 8 x amplitude, below 0.01
    assert np.abs(out[ok] - tex(x, y)[ok]).max() < 0.01


def test_footprint():
    # frontal view: one 1 mm texel spans f x 1 mm / 0.902 m = 1.674 px (distortion adds < 1 %)
    rv, tv = _pose(0, 90 - 1e-9)
    fp = texel_footprint(K, DIST, rv, tv, GRID)
    assert fp[50, 50] == pytest.approx(F * 0.001 / 0.902, rel=0.01)
    # grazing view (10 deg): the texel is foreshortened along the view azimuth (x here) by
    # sin 10 deg, not across it
    rv, tv = _pose(0, 10)
    J = texel_jacobian(K, DIST, rv, tv, GRID)[50, 50]
    along, across = np.hypot(*J[:, 0]), np.hypot(*J[:, 1])
    assert along / across == pytest.approx(math.sin(math.radians(10)), rel=0.05)
