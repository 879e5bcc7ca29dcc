"""Rectification onto the shared texel grid (thesis Fig. 3.11 and 3.2 step 7).

Each texel's 3D point (``grid.points(height)``: the sample plane z = 0, or the heightfield
z = height x spacing) is projected into the image with the calibrated camera (distortion
included, ``cv2.projectPoints``) and the image sampled there with ``cv2.remap``. With
``height=None`` this is the planar homography rectification of the thesis, done exactly with the
lens distortion instead of undistort-then-warp (one resampling instead of two). Texels whose
point falls outside the image or behind the camera are NaN. Occlusion by the heightfield itself
is not tested (a texel hidden by a ridge at a grazing view gets the ridge's colour).

Memory: the maps are built in blocks of rows (``block_texels`` texels at a time, default 2^18:
about 10 MB of float64 temporaries), so an 800 x 800 region or the whole 1024 x 1024 holder grid
never needs more than the output plus one block.
"""
from __future__ import annotations

import numpy as np

from pipeline.frame import project_points
from twin.errors import RigTwinError

INTERPOLATIONS = {"nearest": 0, "linear": 1, "cubic": 2, "lanczos": 4}  # cv2.INTER_* values

__all__ = ["rectify", "project_points", "texel_jacobian", "texel_footprint", "INTERPOLATIONS"]


def _blocks(ny: int, nx: int, block_texels: int):
    rows = max(1, int(block_texels) // max(1, nx))
    for r0 in range(0, ny, rows):
        yield r0, min(ny, r0 + rows)


def rectify(image, K, dist, rvec, tvec, grid, height=None, interpolation: str = "linear", *,
            block_texels: int = 1 << 18) -> np.ndarray:
    """(ny, nx, C) float32 texture of ``image`` (H, W[, C]) on the texel grid ``grid``
    (pipeline.grid.TexelGrid) for the camera (K, dist) at pose (rvec, tvec) (camera-from-world).
    height: (ny, nx) heightfield in texel-spacing units, or None for the plane z = 0.
    interpolation: one of INTERPOLATIONS. NaN where the texel's point projects outside
    [-0.5, W - 0.5] x [-0.5, H - 0.5] or lies behind the camera."""
    import cv2

    if interpolation not in INTERPOLATIONS:
        raise RigTwinError(f"interpolation: expected one of {sorted(INTERPOLATIONS)}, got {interpolation!r}")
    img = np.asarray(image)
    squeeze = img.ndim == 2
    if squeeze:
        img = img[..., None]
    if img.ndim != 3:
        raise RigTwinError(f"rectify: expected an (H, W) or (H, W, C) image, got shape {np.shape(image)}")
    img = img.astype(np.float32, copy=False)
    H, W, C = img.shape
    ny, nx = grid.shape
    if height is not None and np.shape(height) != (ny, nx):
        raise RigTwinError(f"rectify: height has shape {np.shape(height)}, the grid is {ny}x{nx}")
    out = np.full((ny, nx, C), np.nan, np.float32)
    x_all = grid.x0 + np.arange(nx) * grid.spacing
    for r0, r1 in _blocks(ny, nx, block_texels):
        y = grid.y0 + np.arange(r0, r1) * grid.spacing
        X, Y = np.meshgrid(x_all, y)
        Z = np.zeros_like(X) if height is None else np.asarray(height[r0:r1], float) * grid.spacing
        uv = project_points(np.stack([X, Y, Z], -1), K, dist, rvec, tvec)
        mu = uv[..., 0].astype(np.float32)
        mv = uv[..., 1].astype(np.float32)
        valid = np.isfinite(mu) & (mu >= -0.5) & (mu <= W - 0.5) & (mv >= -0.5) & (mv <= H - 0.5)
        mu[~valid], mv[~valid] = -10.0, -10.0
        for c0 in range(0, C, 4):  # cv2.remap takes at most 4 channels
            c1 = min(C, c0 + 4)
            src = np.ascontiguousarray(img[..., c0:c1])
            res = cv2.remap(src, mu, mv, INTERPOLATIONS[interpolation], borderMode=cv2.BORDER_REPLICATE)
            res = res.reshape(r1 - r0, nx, c1 - c0)
            res[~valid] = np.nan
            out[r0:r1, :, c0:c1] = res
    return out[..., 0] if squeeze else out


def texel_jacobian(K, dist, rvec, tvec, grid, height=None) -> np.ndarray:
    """(ny, nx, 2, 2) d(u, v) / d(column, row): pixels moved per texel step along the grid's
    columns (+x) and rows (+y), on the plane or the heightfield (central differences of the
    projected texel points, one-sided at the borders). NaN where a texel is behind the camera."""
    uv = project_points(grid.points(height), K, dist, rvec, tvec)
    du_dc = np.gradient(uv, axis=1)
    du_dr = np.gradient(uv, axis=0)
    return np.stack([du_dc, du_dr], -1)


def texel_footprint(K, dist, rvec, tvec, grid, height=None) -> np.ndarray:
    """(ny, nx) pixels per texel: sqrt(|det J|) of ``texel_jacobian`` (the linear size of a texel
    in the image). A pixel error e converts to about e / footprint texels; at grazing views the
    Jacobian is anisotropic, use it directly for direction-dependent conversions."""
    J = texel_jacobian(K, dist, rvec, tvec, grid, height)
    return np.sqrt(np.abs(J[..., 0, 0] * J[..., 1, 1] - J[..., 0, 1] * J[..., 1, 0]))
