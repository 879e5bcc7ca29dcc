"""BTF datasets as ABRDFs per texel: loading (a BTF_DIR or the twin's truth), the thesis's
preprocessing (log transform, per-texel whitening, 4.2), stereographic directions and seeded
splits over angles and texels.

Layout: ``values[p, t, c]`` is the reflectance (f cos(theta_l), docs/pipeline.md units) of
configuration p (light ``light[p]``, view ``view[p]``, unit vectors away from the surface) at
texel t (row-major over ``shape`` = (rows, cols)) in channel c (linear Rec.709 RGB).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from pipeline import btf_io
from pipeline.btf.truth import truth_abrdf
from twin.errors import RigTwinError
from twin.planner.kinematics import directions_from_joints

# log(x + LOG_EPS): reflectance is 0 at black texels and grazing angles; 1e-2 is 1 % of a
# white diffuse surface's f cos at normal incidence (1/pi), below every material's mean here.
# Assumption: the thesis does not give its offset.
LOG_EPS = 1e-2


@dataclass
class BTFData:
    values: np.ndarray  # (P, T, 3) float32 reflectance
    light: np.ndarray  # (P, 3) unit light directions
    view: np.ndarray  # (P, 3) unit view directions
    shape: tuple  # (rows, cols), rows * cols = T
    name: str = "btf"
    source: dict = field(default_factory=dict)  # where it came from (path or scene, sample, window)

    def __post_init__(self):
        P, T, C = self.values.shape
        if C != 3 or self.light.shape != (P, 3) or self.view.shape != (P, 3) or self.shape[0] * self.shape[1] != T:
            raise RigTwinError(f"{self.name}: inconsistent BTF arrays: values {self.values.shape}, light "
                               f"{self.light.shape}, view {self.view.shape}, texel shape {self.shape}")

    @property
    def n_angles(self) -> int:
        return self.values.shape[0]

    @property
    def n_texels(self) -> int:
        return self.values.shape[1]

    def angles(self, idx) -> "BTFData":
        idx = np.asarray(idx)
        return replace(self, values=self.values[idx], light=self.light[idx], view=self.view[idx])

    def window(self, rows: slice, cols: slice) -> "BTFData":
        h, w = self.shape
        v = self.values.reshape(self.n_angles, h, w, 3)[:, rows, cols]
        return replace(self, values=np.ascontiguousarray(v.reshape(self.n_angles, -1, 3)), shape=v.shape[1:3])


# ---------------------------------------------------------------------------------------------
# directions


def stereo_from_direction(d) -> np.ndarray:
    """Stereographic projection from the south pole (docs/conventions.md): (x, y) / (1 + z)."""
    d = np.asarray(d, float)
    return d[..., :2] / (1.0 + d[..., 2:3])


def direction_from_stereo(s) -> np.ndarray:
    """Inverse of ``stereo_from_direction``: points of the plane to unit directions."""
    s = np.asarray(s, float)
    r2 = np.sum(s * s, axis=-1, keepdims=True)
    return np.concatenate([2 * s, 1 - r2], -1) / (1 + r2)


def stereo_pairs(light, view) -> np.ndarray:
    """(P, 4) network inputs: stereographic light (x, y) then view (x, y)."""
    return np.concatenate([stereo_from_direction(light), stereo_from_direction(view)], -1).astype(np.float32)


def abrdf_order(light, view) -> np.ndarray:
    """Permutation sorting configurations by ascending spherical coordinates (theta, phi) of
    the view, then of the light (thesis 4.2.2: the encoder's coherent reordering)."""
    def tp(d):
        return np.round(np.degrees(np.arccos(np.clip(d[:, 2], -1, 1))), 3), np.round(
            np.degrees(np.arctan2(d[:, 1], d[:, 0])) % 360, 3)

    tl, pl = tp(np.asarray(light))
    tv, pv = tp(np.asarray(view))
    return np.lexsort((pl, tl, pv, tv))


def pattern_configurations(pattern, rig):
    """(light, view) arrays of a twin sampling pattern's configurations, filtered as the rig's
    geometry requires (both directions >= min elevation, camera-light arc >= the occlusion arc).
    Reachability and collisions are not checked (the plan does that; for the thesis pattern the
    plan keeps 1489 of these 1510)."""
    g = rig.geometry
    s_min = math.sin(g.min_elevation)
    Ls, Vs = [], []
    for v, lights in zip(pattern.views, pattern.lights):
        if v[2] < s_min - 1e-12:
            continue
        for lgt in lights:
            if lgt[2] < s_min - 1e-12:
                continue
            if math.acos(max(-1.0, min(1.0, float(v @ lgt)))) < g.min_camera_light_arc - 1e-12:
                continue
            Ls.append(lgt)
            Vs.append(v)
    if not Ls:
        raise RigTwinError(f"pattern {pattern.name!r}: no configuration left after the elevation and arc limits")
    return np.array(Ls, float), np.array(Vs, float)


# ---------------------------------------------------------------------------------------------
# preprocessing (thesis 4.2, 5.2.2)


@dataclass
class Whitening:
    """Per-texel statistics of the log ABRDF: y = (log(x + eps) - mean) / std. One mean and one
    std per texel over all its angles and channels (so the latent code carries the hue, and the
    unified model's RGB permutation is meaningful); 2 stored coefficients per texel."""
    mean: np.ndarray  # (T,)
    std: np.ndarray  # (T,)
    eps: float = LOG_EPS

    def forward(self, x, texels=None) -> np.ndarray:
        m, s = (self.mean, self.std) if texels is None else (self.mean[texels], self.std[texels])
        return ((np.log(np.maximum(x, 0) + self.eps) - m[:, None]) / s[:, None]).astype(np.float32)

    def inverse(self, y, texels=None) -> np.ndarray:
        m, s = (self.mean, self.std) if texels is None else (self.mean[texels], self.std[texels])
        return (np.exp(y * s[:, None] + m[:, None]) - self.eps).astype(np.float32)


BLOCK = 1 << 22  # values per block of the blockwise passes below (16 MB of float32): a 64 x 64 x 22801 BTF is 1.1 GB
WHOLE_MAX = 1 << 26  # fit_whitening's whole-array pass up to this many values (two 256 MB float32 temporaries)


def config_blocks(n_configurations: int, n_texels: int):
    """Slices of configurations of about BLOCK values (x 3 channels) each."""
    step = max(1, BLOCK // max(1, 3 * n_texels))
    return [slice(p0, min(n_configurations, p0 + step)) for p0 in range(0, n_configurations, step)]


def fit_whitening(values, eps: float = LOG_EPS) -> Whitening:
    """Statistics from ``values`` (P, T, 3): the angles given are the angles the model sees.
    Above WHOLE_MAX values two passes by blocks of configurations (float64 sums, no full-size
    temporary); up to it numpy's whole-array float32 reduction, as every fit before (a neural
    fit's outcome moves with the last bit of its inputs: the nested 60-view study fit went from
    0.030 to 0.064 when the float64 sums changed the whitening by 1e-7)."""
    P, T = values.shape[:2]
    if values.size <= WHOLE_MAX:
        lg = np.log(np.maximum(values, 0) + eps)
        return Whitening(lg.mean(axis=(0, 2)).astype(np.float32),
                         np.maximum(lg.std(axis=(0, 2)), 1e-3).astype(np.float32), eps)
    blocks = config_blocks(P, T)
    n = 3 * P
    mean = sum(np.log(np.maximum(values[b], 0) + eps).sum(axis=(0, 2), dtype=np.float64) for b in blocks) / n
    var = sum((((np.log(np.maximum(values[b], 0) + eps) - mean[:, None]) ** 2).sum(axis=(0, 2)) for b in blocks)) / n
    std = np.maximum(np.sqrt(var), 1e-3)  # a constant ABRDF: any scale reproduces it
    return Whitening(mean.astype(np.float32), std.astype(np.float32), eps)


def preprocess(values, whitening: Whitening) -> np.ndarray:
    """(P, T, 3) reflectance -> (P, T, 3) log-whitened values (float32, written by blocks)."""
    out = np.empty(values.shape, np.float32)
    m, s = whitening.mean[None, :, None], whitening.std[None, :, None]
    for b in config_blocks(*values.shape[:2]):
        out[b] = (np.log(np.maximum(values[b], 0) + whitening.eps) - m) / s
    return out


def postprocess(y, whitening: Whitening) -> np.ndarray:
    out = np.empty(y.shape, np.float32)
    m, s = whitening.mean[None, :, None], whitening.std[None, :, None]
    for b in config_blocks(*y.shape[:2]):
        out[b] = np.exp(y[b] * s + m) - whitening.eps
    return out


# ---------------------------------------------------------------------------------------------
# splits


def split_angles(n: int, heldout: float = 0.2, seed: int = 0):
    """Seeded (train, held-out) configuration indices, sorted; thesis 4.3 holds out 20 %."""
    if not 0 <= heldout < 1:
        raise RigTwinError(f"held-out fraction must be in [0, 1), got {heldout}")
    perm = np.random.default_rng([seed, 1]).permutation(n)
    k = int(round(heldout * n))
    return np.sort(perm[k:]), np.sort(perm[:k])


def split_texels(shape, train: float = 0.5, seed: int = 0):
    """Seeded (train, held-out) texel indices over a (rows, cols) grid."""
    T = int(shape[0] * shape[1])
    perm = np.random.default_rng([seed, 2]).permutation(T)
    k = max(1, int(round(train * T)))
    return np.sort(perm[:k]), np.sort(perm[k:])


def crop_texels(shape, size: int):
    """Texel indices of the centred size x size crop of a (rows, cols) grid (train on a crop,
    thesis 4.2.3), and the rest."""
    h, w = shape
    size = min(size, h, w)
    r0, c0 = (h - size) // 2, (w - size) // 2
    mask = np.zeros((h, w), bool)
    mask[r0:r0 + size, c0:c0 + size] = True
    return np.flatnonzero(mask.ravel()), np.flatnonzero(~mask.ravel())


# ---------------------------------------------------------------------------------------------
# sources


def record_dirs(rec: dict):
    """(light, view) unit vectors of a manifest record: its light_dir/view_dir or light/view, else its texture name."""
    for lk, vk in (("light_dir", "view_dir"), ("light", "view")):
        lv, vv = rec.get(lk), rec.get(vk)
        if isinstance(lv, (list, tuple)) and isinstance(vv, (list, tuple)) and len(lv) == 3 and len(vv) == 3:
            return np.asarray(lv, float), np.asarray(vv, float)
    p = btf_io.parse_texture_name(rec["name"])
    return (btf_io.direction_from_theta_phi_deg(p["theta_l_deg"], p["phi_l_deg"]),
            btf_io.direction_from_theta_phi_deg(p["theta_v_deg"], p["phi_v_deg"]))


def check_window(window, shape, source) -> None:
    """RigTwinError naming ``--window`` and the texture size when the window (row slice, column
    slice) reaches past a (rows, cols) texture of ``source`` (refused, not clamped)."""
    if window is None:
        return
    (r, c), (h, w) = window, shape[:2]
    if (r.stop is not None and r.stop > h) or (c.stop is not None and c.stop > w):
        raise RigTwinError(f"--window {r.start}:{r.stop},{c.start}:{c.stop}: past the {h}x{w} texels "
                           f"(rows x columns) of {source}")


def load_btf_dir(path, window=None) -> BTFData:
    """Read a BTF_DIR (docs/pipeline.md) through ``pipeline.btf_io``; ``window`` = (row slice,
    column slice) of the texel grid (default all). Directions from the manifest's vectors, else
    from the file names (0.1 degree). Configurations whose texture has NaN texels in the window
    (outside the image) are dropped."""
    path = Path(path)
    man = btf_io.read_manifest(path)
    vals, Ls, Vs, ids = [], [], [], []
    for rec, img in btf_io.iter_textures(path, man):
        check_window(window, img.shape, btf_io.texture_path(path, rec))
        img = np.asarray(img if window is None else img[window], np.float32)
        if img.ndim != 3 or img.shape[2] != 3:
            raise RigTwinError(f"{btf_io.texture_path(path, rec)}: expected an RGB texture, got shape {img.shape}")
        if not np.all(np.isfinite(img)):
            continue
        lgt, v = record_dirs(rec)
        vals.append(img.reshape(-1, 3))
        Ls.append(lgt / np.linalg.norm(lgt))
        Vs.append(v / np.linalg.norm(v))
        ids.append(int(rec.get("id", len(ids))))
        shape = img.shape[:2]
    if not vals:
        raise RigTwinError(f"{path}: no configuration with a complete texture in the window")
    origin = [0, 0] if window is None else [window[0].start or 0, window[1].start or 0]
    return BTFData(np.stack(vals), np.array(Ls), np.array(Vs), tuple(shape), name=path.name,
                   source={"kind": "btf_dir", "path": str(path), "ids": ids, "grid": man.get("grid"),
                           "window_origin": origin})


def load_truth(scene, rig, sample: int, light, view, window=None, name: str | None = None) -> BTFData:
    """The twin's true reflectance (pipeline.btf.truth.truth_abrdf) as a BTFData."""
    v = truth_abrdf(scene, rig, sample, light, view, window=window)
    P, h, w, _ = v.shape
    s = scene.samples[sample]
    win = None if window is None else [[window[0].start, window[0].stop], [window[1].start, window[1].stop]]
    return BTFData(v.reshape(P, h * w, 3), np.asarray(light, float), np.asarray(view, float), (h, w),
                   name=name or s.name, source={"kind": "truth", "scene": scene.source, "sample": sample,
                                                "material": s.name, "window": win})


def load_truth_capture(capture_dir, sample: int = 0, window=None) -> BTFData:
    """A capture's ground truth (``truth/configurations.json`` + ``reflectance/cNNNN.npz``, the
    commanded joints' directions)."""
    import json

    truth = Path(capture_dir) / "truth"
    try:
        recs = json.loads((truth / "configurations.json").read_text())
    except OSError as e:
        raise RigTwinError(f"{truth / 'configurations.json'}: {e.strerror}") from None
    vals, Ls, Vs = [], [], []
    for rec in recs:
        cid = int(rec["id"])
        f = truth / "reflectance" / f"c{cid:04d}.npz"
        with np.load(f) as z:
            key = f"s{sample}"
            if key not in z:
                raise RigTwinError(f"{f}: no array {key!r}")
            a = z[key]
        if window is not None:
            check_window(window, a.shape, f)
            a = a[window]
        if "view_dir" in rec and "light_dir" in rec:
            v, lgt = np.asarray(rec["view_dir"], float), np.asarray(rec["light_dir"], float)
        else:
            v, lgt = directions_from_joints(np.asarray(rec["joints"], float))
        vals.append(a.reshape(-1, 3).astype(np.float32))
        Ls.append(lgt)
        Vs.append(v)
        shape = a.shape[:2]
    if not vals:
        raise RigTwinError(f"{truth}: no configurations")
    return BTFData(np.stack(vals), np.array(Ls), np.array(Vs), tuple(shape), name=f"{Path(capture_dir).name}_s{sample}",
                   source={"kind": "capture_truth", "path": str(capture_dir), "sample": sample})
