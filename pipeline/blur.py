"""The blur the pipeline's rectified textures carry, from the rig's description, and its inverse.

A texture texel is the HDR image sampled (bilinearly, pipeline.rectify) at the texel's projection.
The image itself is the scene through the lens (diffraction at the rig's f-number), integrated
over a pixel and demosaiced. Each step is modelled as a Gaussian of the same second moment, and
the variances add:

* diffraction: the Airy core as a Gaussian of sigma = 0.42 lambda N (lambda = 550 nm, the middle
  of the visible), in pixels of the images' scale (a render at 1/4 has pixels 4 x the sensor's);
* the pixel's area: 1/12 px^2 per axis;
* the demosaicing: the second moment of the grey image's response to each of the CFA's four
  sites, summed over them (``demosaic_var_px``: pipeline.raw's own methods run on impulses);
* the bilinear resampling of the rectification: a tent of variance t (1 - t) at a sub-pixel phase
  t, 1/6 px^2 on average over the phases (``BILINEAR_VAR_PX2``).

In texel units the image's isotropic blur becomes anisotropic: with J the 2 x 2 Jacobian of the
texel's projection (pixels per texel step; pipeline.rectify.texel_jacobian), the texture's blur
covariance is J^-1 Sigma_px J^-T (``texel_blur_cov``): a grazing view blurs along its tilt.

``deblur_gaussian`` divides a map's spectrum by a Gaussian's transfer function with a Wiener
regulariser chosen so that no frequency gains more than ``max_gain`` (the noise bound).

Units: pixels of the images the process stage reads; texel spacings. Reads the rig's camera
description only (pixel pitch, sensor width, f-number, CFA): never the twin's optics.
"""
from __future__ import annotations

import numpy as np

from pipeline.frame import project_points
from pipeline.raw import demosaic
from twin.errors import RigTwinError

GREEN_M = 550e-9  # wavelength of the Airy core's Gaussian equivalent (m)
BILINEAR_VAR_PX2 = 1.0 / 6.0  # the rectification's bilinear tent, averaged over sub-pixel phases


def demosaic_var_px(pattern: str, demosaic_method: str) -> float:
    """Per-axis variance (CFA px^2) that ``demosaic_method`` adds: the grey image's response to an
    impulse at each of the CFA's four sites, second moments summed over the sites over their
    summed weight (bilinear: 5/12; the four sites are a permutation for every Bayer layout)."""
    n = 16
    m2 = total = 0.0
    for i in range(2):
        for j in range(2):
            cfa = np.zeros((n, n), np.float32)
            cfa[n // 2 + i, n // 2 + j] = 1.0
            g = np.nan_to_num(demosaic(cfa, pattern, demosaic_method).mean(-1))
            out_px = n / g.shape[1]  # CFA pixels per output pixel
            yy, xx = np.mgrid[0:g.shape[0], 0:g.shape[1]]
            cx, cy = (xx + 0.5) * out_px - 0.5, (yy + 0.5) * out_px - 0.5
            m2 += float((g * ((cx - (n // 2 + j)) ** 2 + (cy - (n // 2 + i)) ** 2)).sum()) / 2
            total += float(g.sum())
    return m2 / total


def image_blur_var_px(camera, image_width: int, demosaic_method: str) -> float:
    """Per-axis variance (px^2 of the CFA images, ``image_width`` px wide) of the blur in the
    demosaiced images taken with ``camera`` (twin.planner.rig.CameraSpec: pixel pitch, width,
    f-number, CFA): the diffraction, the pixel's area and the demosaicing."""
    if image_width <= 0:
        raise RigTwinError(f"image_blur_var_px: image_width must be > 0, got {image_width}")
    pitch = camera.pixel_pitch * camera.width_px / float(image_width)
    optics = (0.42 * GREEN_M * camera.f_number / pitch) ** 2 + 1.0 / 12.0
    return optics + demosaic_var_px(camera.cfa, demosaic_method)


def rectification_blur(camera, image_width: int, demosaic_method: str, K, dist) -> dict:
    """What pipeline.photometric.refine_btf_height(blur=) takes: the images' blur (px^2,
    ``image_blur_var_px``) and the calibrated camera (K, dist) that maps it into texels."""
    return {"var_px": image_blur_var_px(camera, image_width, demosaic_method), "K": np.asarray(K, float),
            "dist": np.asarray(dist, float)}


def btf_blur(manifest: dict, camera) -> dict:
    """``rectification_blur`` of a BTF_DIR's manifest: its calibrated camera, the image width of its
    intrinsics and its demosaicing option; ``camera`` the rig's (twin.planner.rig.CameraSpec)."""
    intr = manifest["calibration"]["intrinsics"]
    return rectification_blur(camera, int(intr["image_size"][0]), manifest["options"]["demosaic"], intr["K"], intr["dist"])


def texel_blur_cov(var_px: float, K, dist, rvec, tvec, grid, row: float, col: float) -> np.ndarray:
    """(2, 2) blur covariance (texel^2, axes: columns, rows) of a texture rectified from an image of
    isotropic blur ``var_px`` (px^2, plus the rectification's bilinear tent) at texel (row, col) of
    ``grid`` on the sample plane, seen by the camera (K, dist) at pose (rvec, tvec)."""
    x = grid.x0 + col * grid.spacing
    y = grid.y0 + row * grid.spacing
    pts = np.array([[x, y, 0.0], [x + grid.spacing, y, 0.0], [x, y + grid.spacing, 0.0]])
    uv = project_points(pts, K, dist, rvec, tvec)
    J = np.column_stack([uv[1] - uv[0], uv[2] - uv[0]])  # px per texel step along columns, rows
    if not np.all(np.isfinite(J)) or abs(np.linalg.det(J)) < 1e-9:
        raise RigTwinError(f"texel_blur_cov: texel ({row:g}, {col:g}) does not project into the camera")
    Ji = np.linalg.inv(J)
    return (var_px + BILINEAR_VAR_PX2) * Ji @ Ji.T


def deblur_gaussian(a, cov, max_gain: float) -> np.ndarray:
    """``a`` (ny, nx; finite) with the Gaussian blur of covariance ``cov`` (2 x 2, texel^2, axes
    columns, rows) divided out: spectrum x H / (H^2 + eps), H = exp(-2 pi^2 f^T cov f), the
    Wiener regulariser eps = 1 / (4 max_gain^2) and (1 + eps) keeping the mean: the gain peaks at
    about ``max_gain``. Reflect-padded by half the map on each side (no wrap-around from the
    opposite edge)."""
    a = np.asarray(a, float)
    if a.ndim != 2 or not np.all(np.isfinite(a)):
        raise RigTwinError(f"deblur_gaussian: expected a finite 2-D map, got shape {a.shape}")
    if max_gain < 1:
        raise RigTwinError(f"deblur_gaussian: max_gain must be >= 1, got {max_gain}")
    eps = 1.0 / (4.0 * max_gain ** 2)
    return _gaussian_filter(a, cov, lambda H: H * (1 + eps) / (H ** 2 + eps), "deblur_gaussian")


def blur_gaussian(a, cov) -> np.ndarray:
    """``a`` (ny, nx; finite) blurred by the Gaussian of covariance ``cov`` (2 x 2, texel^2, axes
    columns, rows), reflect-padded as ``deblur_gaussian`` (pipeline.height_forecast's textures)."""
    a = np.asarray(a, float)
    if a.ndim != 2 or not np.all(np.isfinite(a)):
        raise RigTwinError(f"blur_gaussian: expected a finite 2-D map, got shape {a.shape}")
    return _gaussian_filter(a, cov, lambda H: H, "blur_gaussian")


def _gaussian_filter(a, cov, gain, what: str) -> np.ndarray:
    """``a`` filtered by ``gain``(H) in frequency, H = exp(-2 pi^2 f^T cov f), reflect-padded by half
    the map on each side."""
    C = np.asarray(cov, float)
    ny, nx = a.shape
    if min(ny, nx) < 2:
        raise RigTwinError(f"{what}: the map must be at least 2 x 2, got {a.shape}")
    py, px = ny // 2, nx // 2
    P = np.pad(a, ((py, py), (px, px)), mode="reflect")
    fy = np.fft.fftfreq(P.shape[0])[:, None]
    fx = np.fft.rfftfreq(P.shape[1])[None, :]
    H = np.exp(-2 * np.pi ** 2 * (C[0, 0] * fx ** 2 + 2 * C[0, 1] * fx * fy + C[1, 1] * fy ** 2))
    out = np.fft.irfft2(np.fft.rfft2(P) * gain(H), s=P.shape)
    return out[py:py + ny, px:px + nx]
