"""BTF_DIR: the pipeline's output (docs/pipeline.md). Float32 OpenEXR textures on the shared
texel grid, one per configuration, the light and view directions in the file name as in the
thesis (3.2.3); ``height.exr`` in texel-spacing units; ``manifest.json``.

Every file is written under a temporary name and renamed, so an interrupted run leaves whole
files only."""
from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from twin import fileio
from twin.errors import RigTwinError

MANIFEST = "manifest.json"
FORMAT = "btf-rig-twin/btf-dir/1"
_NAME = re.compile(r"^c(\d{4,})_tl(\d+\.\d)_pl(\d+\.\d)_tv(\d+\.\d)_pv(\d+\.\d)$")


def theta_phi_deg(d) -> tuple:
    """(theta from the zenith, phi counter-clockwise from +x in [0, 360)) of a unit direction, degrees."""
    d = np.asarray(d, float)
    theta = math.degrees(math.acos(max(-1.0, min(1.0, d[2] / np.linalg.norm(d)))))
    phi = math.degrees(math.atan2(d[1], d[0])) % 360.0
    if round(phi, 1) >= 360.0:
        phi = 0.0
    return theta, phi


def texture_name(config_id: int, light_dir, view_dir) -> str:
    """``c{id:04d}_tl{theta_l:05.1f}_pl{phi_l:05.1f}_tv{theta_v:05.1f}_pv{phi_v:05.1f}`` (degrees)."""
    tl, pl = theta_phi_deg(light_dir)
    tv, pv = theta_phi_deg(view_dir)
    return f"c{int(config_id):04d}_tl{tl:05.1f}_pl{pl:05.1f}_tv{tv:05.1f}_pv{pv:05.1f}"


def parse_texture_name(name: str) -> dict:
    """Inverse of ``texture_name`` (to 0.1 degree): id, theta/phi of light and view (degrees)."""
    m = _NAME.match(Path(name).stem if name.endswith(".exr") else name)
    if not m:
        raise RigTwinError(f"{name}: not a BTF texture name (expected c0000_tlTT.T_plPPP.P_tvTT.T_pvPPP.P)")
    i, tl, pl, tv, pv = m.groups()
    return {"id": int(i), "theta_l_deg": float(tl), "phi_l_deg": float(pl), "theta_v_deg": float(tv),
            "phi_v_deg": float(pv)}


def direction_from_theta_phi_deg(theta, phi) -> np.ndarray:
    t, p = np.radians(theta), np.radians(phi)
    return np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], -1)


def write_exr(path, image, half: bool = False):
    """Write (H, W), (H, W, 1) or (H, W, 3) as a ZIP-compressed OpenEXR (float32 or half)."""
    import OpenEXR

    a = np.asarray(image)
    a = a.astype(np.float16 if half else np.float32)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[..., 0]
    if a.ndim == 2:
        channels = {"Y": np.ascontiguousarray(a)}
    elif a.ndim == 3 and a.shape[2] == 3:
        channels = {"RGB": np.ascontiguousarray(a)}
    else:
        raise RigTwinError(f"{path}: cannot write an image of shape {a.shape} as EXR")
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with fileio.atomic_path(path) as tmp:
        with OpenEXR.File(header, channels) as f:
            f.write(str(tmp))


def read_exr(path) -> np.ndarray:
    """(H, W, 3) for RGB files, (H, W) for single-channel ones, in the file's precision."""
    import OpenEXR

    try:
        with OpenEXR.File(str(path)) as f:
            ch = f.channels()
            if "RGB" in ch:
                return np.array(ch["RGB"].pixels)
            if len(ch) == 1:
                return np.array(next(iter(ch.values())).pixels)
            if all(k in ch for k in "RGB"):
                return np.stack([np.array(ch[k].pixels) for k in "RGB"], -1)
            raise RigTwinError(f"{path}: EXR channels {sorted(ch)}: expected RGB or a single channel")
    except RigTwinError:
        raise
    except Exception as e:  # OpenEXR raises plain exceptions for missing or corrupt files
        raise RigTwinError(f"{path}: not a readable EXR ({e})") from None


def remove_manifest(btf_dir):
    """Before (re)processing into BTF_DIR: without a manifest nothing downstream accepts the
    folder, so a run that fails or is interrupted leaves no half-new BTF that looks whole."""
    p = Path(btf_dir) / MANIFEST
    if p.exists():
        p.unlink()


def write_manifest(btf_dir, manifest: dict):
    fileio.write_json(Path(btf_dir) / MANIFEST, dict(manifest, format=FORMAT))


def read_manifest(btf_dir) -> dict:
    path = Path(btf_dir) / MANIFEST
    m = fileio.read_json(path, "no BTF manifest")
    if m.get("format") != FORMAT:
        raise RigTwinError(f"{path}: format {m.get('format')!r}, expected {FORMAT!r}")
    for key in ("grid", "configurations"):
        if key not in m:
            raise RigTwinError(f"{path}: missing field {key!r}")
    return m


def texture_path(btf_dir, record: dict) -> Path:
    return Path(btf_dir) / "textures" / f"{record['name']}.exr"


def iter_textures(btf_dir, manifest: dict | None = None, window=None):
    """Yields (configuration record, (ny, nx, 3) float32 texture or its ``window`` (row slice,
    column slice)) for every configuration with a texture, one file at a time."""
    m = read_manifest(btf_dir) if manifest is None else manifest
    for rec in m["configurations"]:
        if rec.get("name") is None:
            continue
        img = read_exr(texture_path(btf_dir, rec))
        yield rec, (img if window is None else img[window])


def read_height(btf_dir) -> np.ndarray | None:
    p = Path(btf_dir) / "height.exr"
    return read_exr(p) if p.exists() else None


def read_stereo_height(btf_dir) -> np.ndarray | None:
    """The stereo's heights of a BTF: ``height_stereo.exr`` where the process stage refined them
    (``height.exr`` then holds the refined ones), else ``height.exr``; None when neither exists."""
    p = Path(btf_dir) / "height_stereo.exr"
    return read_exr(p) if p.exists() else read_height(btf_dir)
