"""Latent mipmapping (thesis 5.4.2): box-filter the latent maps (with the whitening maps) and
decode, against decoding at full resolution and box-filtering the decoded textures."""
from __future__ import annotations

import numpy as np


def box_down(img) -> np.ndarray:
    """(h, w, ...) -> (h // 2, w // 2, ...) 2 x 2 box filter (odd edges dropped)."""
    h, w = img.shape[0] // 2 * 2, img.shape[1] // 2 * 2
    a = img[:h, :w]
    return 0.25 * (a[0::2, 0::2] + a[1::2, 0::2] + a[0::2, 1::2] + a[1::2, 1::2])


def latent_mipmap_study(reconstruct, latents, mean, std, shape, light, view, *, levels: int = 3, truth=None) -> list:
    """``reconstruct(latents (T, k), mean (T,), std (T,), light, view) -> (Q, T, 3)`` reflectance.
    For each mip level 1..levels: RMS difference between decoding the filtered maps and
    filtering the decoded textures, its ratio to the RMS of the filtered textures, and (with
    ``truth`` (Q, T, 3)) both against the filtered truth."""
    h, w = shape
    lat = latents.reshape(h, w, -1)
    mu, sd = mean.reshape(h, w), std.reshape(h, w)
    full = reconstruct(latents, mean, std, light, view).reshape(len(light), h, w, 3)
    tex = np.moveaxis(full, 0, 2)  # (h, w, Q, 3)
    tru = None if truth is None else np.moveaxis(np.asarray(truth).reshape(len(light), h, w, 3), 0, 2)
    rows = []
    for lv in range(1, levels + 1):
        if min(lat.shape[:2]) < 2:
            break
        lat, mu, sd, tex = box_down(lat), box_down(mu), box_down(sd), box_down(tex)
        if tru is not None:
            tru = box_down(tru)
        hh, ww = lat.shape[:2]
        dec = reconstruct(lat.reshape(hh * ww, -1), mu.ravel(), sd.ravel(), light, view)  # (Q, T', 3)
        ref = np.moveaxis(tex, 2, 0).reshape(len(light), hh * ww, 3)
        r = {"level": lv, "shape": [hh, ww], "rms_latent_vs_texture": float(np.sqrt(np.mean((dec - ref) ** 2))),
             "rms_texture": float(np.sqrt(np.mean(ref ** 2)))}
        r["relative"] = r["rms_latent_vs_texture"] / max(r["rms_texture"], 1e-12)
        if tru is not None:
            t = np.moveaxis(tru, 2, 0).reshape(len(light), hh * ww, 3)
            r["rms_latent_filtered_vs_truth"] = float(np.sqrt(np.mean((dec - t) ** 2)))
            r["rms_texture_filtered_vs_truth"] = float(np.sqrt(np.mean((ref - t) ** 2)))
        rows.append(r)
    return rows
