"""The interchange writers (docs/interchange.md): UBO2014 (DFMF), UBO2003 / ATRIUM archives, UTIA
folders, ``write_btf`` for any of them; the readers and the formats' grids are pipeline.btf.interchange."""
from __future__ import annotations

import json
import math
import os
import re
import shutil
import struct
import tempfile
import zipfile
from pathlib import Path

import cv2
import numpy as np
import OpenEXR

from twin import fileio
from twin.errors import RigTwinError
from . import dataset as D
from . import interpolate as I
from .pca import truncated_svd
from .interchange import DFMF_COMPONENTS, FORMATS, ImageArchive, ImageFolder, RESAMPLE_METHOD, SIDECAR, Ubo2014File, dfmf_forward, dfmf_inverse, grid_151, grid_81, grid_configurations, linear_to_srgb, resample, theta_phi, ubo_name


def _header(version_xml: str, ppmm: float, channels=("Y", "U", "V")) -> bytes:
    def c80(s):
        b = s.encode("latin-1", "replace")[:79]
        return b + b"\0" * (80 - len(b))

    xml = version_xml.encode("utf-8")
    body = (c80("btf-rig-twin (pipeline.btf.interchange)") + c80("btf-rig-twin BTF_DIR") + c80("")
            + struct.pack("<f3f", ppmm, 1.0, 1.0, 1.0) + struct.pack("<I", 0) + struct.pack("<I", len(xml)) + xml
            + struct.pack("<I", len(channels)) + b"".join(struct.pack("<I", len(c)) + c.encode() for c in channels))
    return struct.pack("<II", 8 + len(body), 4) + body


def write_ubo2014(data: D.BTFData, out, *, grid=None, components: int = DFMF_COMPONENTS,
                  method: str = RESAMPLE_METHOD, spacing_m: float | None = None, seed: int = 0) -> dict:
    """Write ``data`` as a UBO2014 DFMF ``.btf`` (half floats, colour model 11) on ``grid``
    ((theta, phi) degrees used for lights and views; default ``grid_151``), and return the
    report: the resampling (pair_weights ``method`` on the DFMF channels: log Y and the chroma
    ratios, so what is interpolated is what is compressed), the components per channel, and the
    compression's error against ``data`` (``error``): at the grid's configurations against the
    resampled source (the DFMF's own loss: rank and float16) and, where the grid is not the
    source's configurations, at the source's configurations after interpolating the written
    file back (what a user of the file gets)."""
    grid = grid_151() if grid is None else np.asarray(grid, float)
    gl, gv = grid_configurations(grid)
    W, ident = resample(data, gl, gv, method)
    C = np.empty(data.values.shape, np.float32)  # (P, T, 3) DFMF channels, by blocks (float64 inside)
    for p0 in range(0, len(C), 1024):
        C[p0:p0 + 1024] = dfmf_forward(data.values[p0:p0 + 1024])
    h, w = data.shape
    # file rows are the BTFData rows (module docstring): column j = row * width + col, the BTFData's texel order
    chans = []
    for c in range(3):
        B = C[..., c]
        Ub, s, V = truncated_svd(B, components, seed)
        U = W @ Ub if not ident else Ub
        if not ident:  # re-orthonormalise the resampled left factor, then a k x k SVD: still an SVD
            Q, R = np.linalg.qr(U)
            u2, s2, v2t = np.linalg.svd(R * s[None, :], full_matrices=False)
            U, s, V = Q @ u2, s2, V @ v2t.T
        # the singular values are not used by the decoding; float16 holds them up to 65504 (clipped there)
        chans.append((U.astype(np.float16), np.minimum(s, 65504).astype(np.float16), (V * s[None, :]).astype(np.float16)))
    L = len(grid)
    rad = np.radians(grid).astype("<f4")
    ppmm = 1e-3 / spacing_m if spacing_m else 0.0
    xml = (f'<btf-rig-twin source="{_xml_escape(str(data.source.get("path", data.name)))}" '
           f'resampling="pipeline.btf.interpolate.pair_weights/{method}" identity="{int(ident)}" '
           f'rows="stored as the BTF_DIR rows (row 0 first)"/>')
    parts = [b"!DFMF08FC", _header(xml, ppmm), struct.pack("<I", L)]
    lights_b = struct.pack("<I", L) + rad.tobytes()
    for v in range(L):
        parts += [rad[v].tobytes(), lights_b]
    parts.append(struct.pack("<II", w, h))
    parts.append(struct.pack("<II", max(len(ch[1]) for ch in chans), 11) + np.zeros(3, "<f4").tobytes()
                 + np.eye(3, dtype="<f4").tobytes())
    for U, s, SV in chans:
        parts.append(struct.pack("<BIII", 2, len(s), U.shape[0], SV.shape[0]))
        parts += [s.astype("<f2").tobytes(), np.ascontiguousarray(U, "<f2").tobytes(), np.ascontiguousarray(SV, "<f2").tobytes()]
    fileio.write_bytes(out, b"".join(parts))
    # the error, read back through this module's reader (what any user of the file decodes)
    back = Ubo2014File(out).read()
    ref = dfmf_inverse(I.interpolate(C, W)) if not ident else data.values
    err = {"grid": _err(back.values, ref)}
    if not ident:
        W2 = I.pair_weights(gl, gv, data.light, data.view, method)
        err["source"] = _err(I.interpolate(back.values, W2), data.values)
    return {"format": "ubo2014", "file": str(out), "directions": L, "configurations": L * L, "shape": [h, w],
            "components": [int(len(ch[1])) for ch in chans], "resampling": _resampling_text(method, ident, "DFMF channels"),
            "identity": ident, "bytes": Path(out).stat().st_size, "error": err}


def _xml_escape(s):
    return s.replace("&", "&amp;").replace('"', "&quot;").replace("<", "&lt;")


def _err(a, b) -> dict:
    """rms, rms relative to b's rms, max |a - b|; by blocks of 1024 configurations (memory)."""
    se = sb = mx = 0.0
    for p0 in range(0, len(a), 1024):
        d = np.asarray(a[p0:p0 + 1024], np.float64) - b[p0:p0 + 1024]
        se += float(np.sum(d * d))
        sb += float(np.sum(np.asarray(b[p0:p0 + 1024], np.float64) ** 2))
        mx = max(mx, float(np.abs(d).max()))
    n = max(int(np.prod(np.shape(a))), 1)
    r = math.sqrt(se / n)
    return {"rms": r, "rms_relative": r / max(math.sqrt(sb / n), 1e-30), "max_abs": mx}


def _resampling_text(method, ident, domain):
    if ident:
        return "none: the source's configurations are the format's grid"
    return f"pipeline.btf.interpolate.pair_weights method {method!r} (views, then each view's lights) on the {domain}"


def _image_resample(data, grid, method):
    gl, gv = grid_configurations(grid)
    W, ident = resample(data, gl, gv, method)
    return (data.values if ident else I.interpolate(data.values, W)), gl, gv, ident


def write_image_archive(data: D.BTFData, out, *, fmt: str = "ubo2003", grid=None, method: str = RESAMPLE_METHOD,
                        scale: float | None = None, quality: int = 100) -> dict:
    """A UBO2003 / ATRIUM zip: the 81 x 81 grid (``grid_81``; linear-RGB interpolation by
    pair_weights ``method``), 8-bit sRGB JPEG images ``tl{tl:03} pl{pl:03} tv{tv:03}
    pv{pv:03}.jpg`` (integer degrees: the grid's are whole), value ``scale`` mapped to 255
    (default the 99.9th percentile, recorded in ``btf-rig-twin.json`` for this reader; the
    field's readers see the 8-bit values). Error: the archive read back against the resampled
    source (JPEG and 8-bit loss, and what the scale clips)."""
    grid = grid_81() if grid is None else np.asarray(grid, float)
    vals, gl, gv, ident = _image_resample(data, grid, method)
    if scale is None:
        scale = float(max(np.percentile(vals, 99.9), 1e-6))
    h, w = data.shape
    tl, pl = theta_phi(gl)
    tv, pv = theta_phi(gv)
    with fileio.atomic_path(out) as tmp:
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_STORED) as z:
            for p in range(len(vals)):
                img = np.round(np.clip(linear_to_srgb(vals[p].reshape(h, w, 3) / scale), 0, 1) * 255).astype(np.uint8)
                ok, buf = cv2.imencode(".jpg", img[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, quality,
                                                                 cv2.IMWRITE_JPEG_SAMPLING_FACTOR,
                                                                 cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444])
                z.writestr(ubo_name((tl[p], pl[p], tv[p], pv[p])), buf.tobytes())
            z.writestr(SIDECAR, json.dumps({"format": fmt, "scale": scale, "encoding": "sRGB 8-bit, scale -> 255",
                                            "source": str(data.source.get("path", data.name))}))
    back = ImageArchive(out).read()
    return {"format": fmt, "file": str(out), "directions": len(grid), "configurations": len(vals), "shape": [h, w],
            "scale": scale, "resampling": _resampling_text(method, ident, "linear RGB values"), "identity": ident,
            "bytes": Path(out).stat().st_size, "error": {"grid": _err(back.values, vals)}}


def utia_name(name, tl, pl, tv, pv) -> str:
    return f"{name}_tl{tl:03.0f}_pl{pl:03.0f}_tv{tv:03.0f}_pv{pv:03.0f}.exr"


def write_utia(data: D.BTFData, out_dir, *, grid=None, method: str = RESAMPLE_METHOD, name: str | None = None) -> dict:
    """A UTIA folder: the 81 x 81 grid (linear-RGB interpolation by pair_weights ``method``),
    one float32 OpenEXR per configuration ``{name}_tl030_pl060_tv045_pv020.exr`` (linear RGB,
    the BTF's units). Written into a temporary sibling folder renamed onto ``out_dir`` at the
    end (one atomic step for the 6561 files, not one fsync each); an existing non-empty
    ``out_dir`` is refused."""
    grid = grid_81() if grid is None else np.asarray(grid, float)
    vals, gl, gv, ident = _image_resample(data, grid, method)
    out = Path(out_dir)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise RigTwinError(f"{out}: exists and is not an empty folder (remove it first)")
    out.parent.mkdir(parents=True, exist_ok=True)
    h, w = data.shape
    tl, pl = theta_phi(gl)
    tv, pv = theta_phi(gv)
    stem = re.sub(r"[^A-Za-z0-9]+", "", name or data.name) or "btf"
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
        for p in range(len(vals)):
            img = np.ascontiguousarray(vals[p].reshape(h, w, 3), np.float32)
            with OpenEXR.File(header, {"RGB": img}) as f:
                f.write(str(tmp / utia_name(stem, tl[p], pl[p], tv[p], pv[p])))
        (tmp / SIDECAR).write_text(json.dumps({"format": "utia", "scale": 1.0,
                                               "source": str(data.source.get("path", data.name))}))
        os.chmod(tmp, 0o755)
        if out.exists():
            out.rmdir()
        os.replace(tmp, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    back = ImageFolder(out).read()
    return {"format": "utia", "file": str(out), "directions": len(grid), "configurations": len(vals), "shape": [h, w],
            "resampling": _resampling_text(method, ident, "linear RGB values"), "identity": ident,
            "error": {"grid": _err(back.values, vals)}}


def write_btf(data: D.BTFData, fmt: str, out, **kw) -> dict:
    """Front function of the writers: ``fmt`` in FORMATS."""
    if fmt == "ubo2014":
        return write_ubo2014(data, out, **kw)
    if fmt in ("ubo2003", "atrium"):
        return write_image_archive(data, out, fmt=fmt, **kw)
    if fmt == "utia":
        return write_utia(data, out, **kw)
    raise RigTwinError(f"unknown BTF format {fmt!r} (expected one of: {', '.join(FORMATS)})")
