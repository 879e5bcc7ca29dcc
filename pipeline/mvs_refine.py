"""Multi-view refinement of the stereo heights by a matching score through the heightfield itself
([PKF07]: J.-P. Pons, R. Keriven, O. Faugeras, "Multi-View Stereo Reconstruction and Scene Flow
Estimation with a Global Image-Based Matching Score", IJCV 72(2), 2007), on torch.

Roy's cost (pipeline.heightfield) compares 3x3 patches at one height per hypothesis, which
flattens a relief narrower than the patch; here each texel is reprojected into every view at its
own height and the gradient of the score moves the heights. Units: heights in texel spacings.
"""
from __future__ import annotations

import math
import time

import numpy as np

from twin.errors import RigTwinError

from .grid import TexelGrid
from .heightfield import grey_image


# the refinement needs the grooves resolved: measured on the default scene's corduroy
# (docs/experiments/grazing_geometry.md), 1.31 px per texel (1/4 scale and, after binning, full
# scale) 0.537 -> 0.469 texel RMS for 1.3x the stereo's CPU, 0.65 px (1/8) 0.674 -> 0.671
MVS_MIN_PX_PER_TEXEL = 1.0


def stereo_px_per_texel(px_per_texel: float) -> float:
    """The stereo's pixels per texel of its grid, from the camera's ``px_per_texel`` (texel spacing
    x focal length in px / camera distance) as pipeline.process binds it: images binned by the
    largest power of 2 that leaves at least a pixel per texel, or, under a pixel per texel, the
    texel grid decimated by the largest power of 2 that leaves at most a pixel per stereo texel
    (process.modeling_images and stereo_heights: 1.31 at 1/4 and, binned by 4, at full scale; 0.65
    at 1/8 and, decimated by 2, at 1/16)."""
    p = float(px_per_texel)
    if not (math.isfinite(p) and p > 0):
        raise RigTwinError(f"px per texel must be a positive number, got {px_per_texel}")
    if p >= 1:
        return p / 2 ** math.floor(math.log2(p))
    return p * 2 ** math.floor(math.log2(1 / p))


def _torch_project(P, R, t, K, dist):
    """Pixel coordinates (..., 2) of world points P (..., 3) (torch, float64), OpenCV's model
    with (k1, k2, p1, p2[, k3]) as ``cv2.projectPoints``."""
    import torch

    d = [float(v) for v in np.ravel(dist)]
    if len(d) > 5 and any(v != 0 for v in d[5:]):
        raise RigTwinError(f"heightfield: photoconsistency supports (k1, k2, p1, p2[, k3]), got {len(d)} distortion "
                           f"coefficients")
    k1, k2, p1, p2, k3 = (d + [0.0] * 5)[:5]
    Pc = P @ torch.as_tensor(R).T + torch.as_tensor(np.ravel(t))
    x, y = Pc[..., 0] / Pc[..., 2], Pc[..., 1] / Pc[..., 2]
    r2 = x * x + y * y
    rad = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return torch.stack([K[0][0] * xd + K[0][2], K[1][1] * yd + K[1][2]], -1)


def refine_photoconsistency(images, cameras, grid: TexelGrid, window, height, *, iterations=100, step_texel=0.05,
                            norm_radius=1, contrast_floor=0.02, threads=None) -> tuple:
    """The stereo heights of one window moved down the gradient of a multi-view matching score,
    each view reprojected through the heightfield itself ([PKF07]). Roy's cost compares 3x3 patches at one
    height per hypothesis, which flattens a relief narrower than the patch (corduroy's 2-texel
    grooves); here every texel is reprojected at its own height and the patch only normalises:
    score = variance across the views of each texel's value normalised by its 3x3
    (``norm_radius``) mean and regularised std, the mean over texels; Adam steps of
    ``step_texel``. The heightfield is the only unknown, so the modeling light's shading must not
    depend on the view: a glossy sample's score prefers a wrong relief (measured on leather: the
    plane 0.235 texel RMS, refined 0.90), so callers refine only reliefs the stereo kept.
    Returns (heights (ny, nx) texel units, info)."""
    import cv2
    import torch
    import torch.nn.functional as F

    rs, cs = window
    h0 = np.asarray(height, np.float64)
    if h0.shape != (rs.stop - rs.start, cs.stop - cs.start):
        raise RigTwinError(f"heightfield: height {h0.shape} does not match the window {(rs.stop - rs.start, cs.stop - cs.start)}")
    t_start = time.perf_counter()
    old_threads = torch.get_num_threads()
    if threads:
        torch.set_num_threads(int(threads))
    try:
        xy = grid.points()[rs, cs][..., :2]
        d = grid.spacing
        lo, hi = float(h0.min() - 4) * d, float(h0.max() + 4) * d
        corners = np.array([[x, y, z] for x in (xy[..., 0].min(), xy[..., 0].max())
                            for y in (xy[..., 1].min(), xy[..., 1].max()) for z in (lo, hi)])
        views = []
        for img, (K, dist, rvec, tvec) in zip(images, cameras):
            img = grey_image(img)
            uv, _ = cv2.projectPoints(corners, np.asarray(rvec, float), np.asarray(tvec, float), np.asarray(K, float),
                                      np.asarray(dist, float))
            uv = uv.reshape(-1, 2)
            u0, v0 = (max(0, int(np.floor(c)) - 4) for c in uv.min(0))
            u1, v1 = (int(np.ceil(c)) + 5 for c in uv.max(0))
            crop = img[v0:v1, u0:u1]
            if crop.shape[0] < 2 or crop.shape[1] < 2:
                continue  # the window projects outside this view
            R, _ = cv2.Rodrigues(np.asarray(rvec, float))
            Kc = np.asarray(K, float).copy()
            Kc[0, 2] -= u0
            Kc[1, 2] -= v0
            views.append((torch.as_tensor(np.ascontiguousarray(crop), dtype=torch.float32)[None, None], R,
                          np.asarray(tvec, float), Kc, dist))
        if len(views) < 2:
            return h0.astype(np.float32), {"method": "pons_2007", "skipped": f"{len(views)} view(s) see the window"}
        X = torch.as_tensor(xy[..., 0])
        Y = torch.as_tensor(xy[..., 1])
        k = 2 * int(norm_radius) + 1

        def normalised(img, R, t, K, dist, h):
            """The view's normalised values at the texels, and where they come from inside its image."""
            uv = _torch_project(torch.stack([X, Y, h * d], -1), R, t, K, dist)
            H, W = img.shape[-2:]
            g = torch.stack([uv[..., 0] / (W - 1) * 2 - 1, uv[..., 1] / (H - 1) * 2 - 1], -1)[None].float()
            r = F.grid_sample(img, g, mode="bilinear", padding_mode="border", align_corners=True).double()
            mu = F.avg_pool2d(r, k, 1, norm_radius, count_include_pad=False)
            var = (F.avg_pool2d(r * r, k, 1, norm_radius, count_include_pad=False) - mu * mu).clamp_min(0)
            inside = ((uv[..., 0] >= 0) & (uv[..., 0] <= W - 1) & (uv[..., 1] >= 0) & (uv[..., 1] <= H - 1)).double()
            return ((r - mu) / torch.sqrt(var + (contrast_floor * mu) ** 2 + 1e-12))[0, 0], inside.detach()

        def score(h):
            """Variance across the views that see each texel inside their image (a view cut by its
            image's edge does not vote there with clamped values), mean over the texels."""
            n, w = (torch.stack(a) for a in zip(*(normalised(*v, h) for v in views)))
            m = (w * n).sum(0) / w.sum(0).clamp_min(1.0)
            return (w * (n - m) ** 2).sum() / w.sum().clamp_min(1.0)

        h = torch.tensor(h0, requires_grad=True)
        opt = torch.optim.Adam([h], lr=float(step_texel))
        with torch.no_grad():
            s0 = float(score(h))
        for _ in range(int(iterations)):
            opt.zero_grad()
            loss = score(h)
            loss.backward()
            opt.step()
        with torch.no_grad():
            s1 = float(score(h))
        out = h.detach().numpy().astype(np.float32)
    finally:
        torch.set_num_threads(old_threads)
    return out, {"method": "pons_2007", "views": len(views), "iterations": int(iterations), "score_before": s0,
                 "score_after": s1, "rms_change_texel": float(np.sqrt(np.mean((out - h0) ** 2))),
                 "seconds": time.perf_counter() - t_start}
