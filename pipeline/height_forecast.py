"""The photometric refinement's height error on a sample, forecast before the capture (issue 38).

Where the multi-view refinement cannot run (the stereo's images under a pixel per texel:
pipeline.capture_design), a relief the stereo kept gets its heights from the normals of the
configurations passing the photometric rules alone. How much of the relief they recover depends on
the design, not only on the relief: on six held-out designs at 1/8 the default corduroy kept
0.47-0.62 of its 0.75 texel RMS as error, the same design rendered with another seed the same
(0.350 against 0.348 texel). The design enters through what each passing configuration's texture
shows of the relief:

- the texture is rectified at the stereo's heights (nearly the sample's plane for such a relief),
  so a texel shows the surface point the view's ray through the plane hits first: the shading
  shifted by the relief's parallax, h / tan(elevation), along the view's azimuth, and the deepest
  points hidden (``seen_through``);
- its shading is Lambertian with the light's cast shadows (twin.visibility's march towards the
  light), blurred by the camera and the rectification: the image's blur (pipeline.blur
  ``image_blur_var_px`` plus the bilinear tent) mapped into texels by the view's foreshortening
  (``view_blur_cov``: an orthographic camera, the plan has no calibrated pose).

``forecast_height_error`` runs the process stage's own steps on those textures (the robust
photometric stereo, the slopes deblurred by the mean blur, the fusion with the plane at the
process stage's lambda) and returns the RMS of the fused heights against the map. It leaves out
what the renders add beyond this (the material's sheen, interreflections, noise, the real
rectification's resampling): twin.planner.reliability scales it by LOWRES_FORECAST_GAIN, fitted on
the held-out sessions (benchmarks/geometry_holdout.py).
"""
from __future__ import annotations

import math

import numpy as np

from pipeline.blur import BILINEAR_VAR_PX2, blur_gaussian, deblur_gaussian
from pipeline.photometric import (PS_DEFAULTS, fuse_nehab_2005, refinement_observations, slopes_from_normals,
                                  woodham_1980_robust)
from twin.errors import RigTwinError
from twin.visibility import MapGrid, visible_from

PARALLAX_STEP_TEXEL = 0.25  # the ray march's step along a view's azimuth (texel)


def _unit(v) -> np.ndarray:
    v = np.asarray(v, float)
    n = np.linalg.norm(v)
    if not (np.isfinite(n) and n > 0):
        raise RigTwinError(f"height forecast: direction {v.tolist()} is not a direction")
    return v / n


def view_blur_cov(view_dir, blur_var_texel2: float) -> np.ndarray:
    """(2, 2) blur covariance (texel^2, axes columns = x, rows = y) of a texture rectified from a
    view along ``view_dir`` (holder frame, z up) whose image blur is ``blur_var_texel2`` texel^2 at
    normal incidence: orthographic foreshortening stretches it along the view's azimuth by
    1 / sin(elevation) (the covariance I + w w^T / v_z^2, w the view's horizontal part)."""
    v = _unit(view_dir)
    if v[2] <= 1e-6:
        raise RigTwinError(f"height forecast: view {v.tolist()} does not look down on the sample")
    w = v[:2]
    return blur_var_texel2 * (np.eye(2) + np.outer(w, w) / v[2] ** 2)


def seen_through(values, height, plane: float, view_dir, step=PARALLAX_STEP_TEXEL) -> np.ndarray:
    """What a texture rectified at height ``plane`` shows at each texel of ``values`` (a map on the
    surface, e.g. its shading): the value at the surface point that the camera's ray through
    (x, y, plane) along ``view_dir`` meets first (heights and steps in texel units)."""
    from scipy.ndimage import map_coordinates

    h = np.asarray(height, float)
    v = _unit(view_dir)
    horiz = math.hypot(v[0], v[1])
    if horiz < 1e-9:
        return np.asarray(values, float)
    dx, dy, rise = v[0] / horiz, v[1] / horiz, v[2] / horiz
    if rise <= 0:
        raise RigTwinError(f"height forecast: view {v.tolist()} does not look down on the sample")
    yy, xx = np.mgrid[0:h.shape[0], 0:h.shape[1]].astype(float)
    span = (h.max() - h.min()) / rise + 1.0
    hit = np.full(h.shape, -span)
    open_ = np.ones(h.shape, bool)
    # from above the highest point down the ray (towards the far side): the first point under the surface
    for u in np.arange(span, -span - 1e-9, -step):
        under = plane + u * rise <= map_coordinates(h, [yy + u * dy, xx + u * dx], order=1, mode="nearest")
        new = open_ & under
        hit[new] = u
        open_ &= ~under
        if not open_.any():
            break
    return map_coordinates(np.asarray(values, float), [yy + hit * dy, xx + hit * dx], order=1, mode="nearest")


def shaded_textures(height, light_dirs, view_dirs, blur_var_texel2: float) -> np.ndarray:
    """(N, ny, nx) the textures the forecast gives the process stage: per configuration the
    Lambertian shading of ``height`` (texel units) under its light with the light's cast shadows,
    seen through the plane at the map's mean height along its view, blurred by ``view_blur_cov``."""
    h = np.asarray(height, float)
    gy, gx = np.gradient(h)
    n = np.stack([-gx, -gy, np.ones_like(h)], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    grid = MapGrid(1.0, h.shape[1], h.shape[0])  # texel units
    centre = np.array([h.shape[1] / 2, h.shape[0] / 2, 0.0])
    far = 1e3 * max(h.shape)
    out = np.empty((len(light_dirs),) + h.shape, np.float32)
    for k, (ld, vd) in enumerate(zip(light_dirs, view_dirs)):
        lv = _unit(ld)
        shade = np.clip(n @ lv, 0.0, None) * visible_from(h, grid, centre + far * lv)
        out[k] = blur_gaussian(seen_through(shade, h, float(h.mean()), vd), view_blur_cov(vd, blur_var_texel2))
    return out


def image_blur_texel2(image_blur_var_px: float, px_per_texel: float) -> float:
    """The rectified texture's blur at normal incidence (texel^2) from the image's (px^2, pipeline.blur
    ``image_blur_var_px``) and the bilinear tent of the rectification, ``px_per_texel`` the camera's."""
    if not (px_per_texel > 0 and image_blur_var_px >= 0):
        raise RigTwinError(f"height forecast: px per texel must be > 0 and the blur >= 0, got {px_per_texel}, "
                           f"{image_blur_var_px}")
    return (image_blur_var_px + BILINEAR_VAR_PX2) / px_per_texel ** 2


def forecast_height_error(height, light_dirs, view_dirs, blur_var_texel2: float, lam: float = 0.05,
                          options: dict | None = None) -> float | None:
    """RMS (texel) of the heights the photometric refinement would make of ``height`` (a sample's
    map, texel units) from the configurations (``light_dirs``, ``view_dirs``, holder frame) that
    pass its rules (at most the refinement's MAX_OBSERVATIONS, picked as it picks them), fused
    with the plane at ``lam`` (the process stage's height_refine_lambda) against the map; None
    when fewer than PS_DEFAULTS["min_observations"] pass."""
    opts = dict(PS_DEFAULTS, **(options or {}))
    h = np.asarray(height, float)
    if h.ndim != 2 or min(h.shape) < 4 or not np.isfinite(h).all():
        raise RigTwinError(f"height forecast: expected a finite 2-D height map of at least 4 x 4, got {h.shape}")
    L = [np.asarray(x, float) for x in light_dirs]
    V = [np.asarray(x, float) for x in view_dirs]
    sel = refinement_observations(L, V, opts)
    if sel.size < opts["min_observations"]:
        return None
    Ls, Vs = [L[k] for k in sel], [V[k] for k in sel]
    tex = shaded_textures(h, Ls, Vs, blur_var_texel2)
    ps = woodham_1980_robust(tex, Ls, Vs, **(options or {}))
    p, q = slopes_from_normals(ps["normal"])
    ok = ps["ok"] & np.isfinite(p) & np.isfinite(q)
    if not ok.any():
        return None
    cov = np.mean([view_blur_cov(v, blur_var_texel2) for v in Vs], axis=0)
    p = deblur_gaussian(np.where(ok, p, 0.0), cov, opts["deblur_max_gain"])
    q = deblur_gaussian(np.where(ok, q, 0.0), cov, opts["deblur_max_gain"])
    fused = fuse_nehab_2005(np.full(h.shape, h.mean()), p, q, ok, lam=lam)
    return float(np.sqrt(np.mean((fused - h) ** 2)))
