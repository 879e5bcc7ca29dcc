"""Stage 1 of the pipeline: raw input and demosaicing (docs/pipeline.md, thesis 3.2).

``read_raw(path)`` reads one raw shot through rawpy (LibRaw), the same code for the camera's
Canon CR2/CR3 files and the twin's DNG files: the visible CFA minus the per-channel black levels
LibRaw reports, the white level, the CFA pattern (from rawpy's ``raw_pattern`` and
``color_desc``), the exposure settings and the clipped pixels. Exposure time and ISO come from the
JSON sidecar beside the file when there is one (the twin writes it; the rig's capture software
writes the same fields), else from the metadata LibRaw decodes (``rawpy.RawPy.other``), else from
the file's EXIF tags (tifffile, TIFF-based raws: DNG, CR2); a file with neither is an error that
names it. The sidecar's ``true_pose`` (the twin's ground truth) is dropped on reading: no pipeline
stage may see it.

``demosaic(cfa, pattern, method=)`` turns a CFA image into (H, W, 3) camera RGB; methods are in
``DEMOSAIC_METHODS``. The CFA may hold NaN for missing samples (e.g. pixels clipped in every shot
of an HDR stack): the bilinear method treats them as missing and interpolates from the valid
neighbours of the same channel (normalised convolution).

Units: DN (raw counts) minus black level; after an HDR merge, DN/s. Nothing here converts colour.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from twin.errors import RigTwinError

CHANNELS = "RGB"
HIDDEN_SIDECAR_KEYS = ("true_pose",)  # ground truth of the twin: never shown to the pipeline


@dataclass
class RawImage:
    """One raw shot, black level subtracted."""

    cfa: np.ndarray
    """(H, W) float32: raw DN minus the black level of each pixel's CFA channel."""
    white: float
    """Usable range: white level minus the largest per-channel black level, DN."""
    pattern: str
    """2x2 CFA layout from pixel (0, 0), row-major, e.g. 'RGGB'."""
    exposure_s: float
    """Exposure time, seconds."""
    iso: float
    """ISO setting."""
    saturated: np.ndarray
    """(H, W) bool: raw value at or above the white level (clipped)."""
    white_level: int = 0
    """Raw white level (DN, black included)."""
    black_levels: tuple = ()
    """Black level (DN) of each position of the 2x2 pattern, row-major."""
    sidecar: dict = field(default_factory=dict)
    """The JSON sidecar's fields (``true_pose`` removed); empty when there is none."""
    path: str = ""
    """The file it came from."""

    @property
    def shape(self) -> tuple:
        return self.cfa.shape


def sidecar_path(path) -> Path:
    """The JSON sidecar of a raw file: same name, suffix .json."""
    return Path(path).with_suffix(".json")


def read_sidecar(path) -> dict:
    """The sidecar of raw file ``path`` without the twin's ground truth (``true_pose``); {} when
    there is no sidecar."""
    side = sidecar_path(path)
    if not side.exists():
        return {}
    try:
        meta = json.loads(side.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise RigTwinError(f"{side}: unreadable sidecar ({e})") from None
    if not isinstance(meta, dict):
        raise RigTwinError(f"{side}: sidecar must hold a JSON object")
    for k in HIDDEN_SIDECAR_KEYS:
        meta.pop(k, None)
    return meta


def _exif_settings(path: Path):
    """(exposure_s, iso) from the EXIF/TIFF-EP tags of a TIFF-based raw (DNG, CR2); Nones if absent."""
    try:
        import tifffile

        with tifffile.TiffFile(path) as t:
            tags = {}
            for page in t.pages[:1]:
                tags.update({tag.name: tag.value for tag in page.tags})
                exif = tags.get("ExifTag")
                if isinstance(exif, dict):
                    tags.update(exif)
    except Exception:  # noqa: BLE001 (CR3 and other non-TIFF containers: no EXIF this way)
        return None, None
    exp = tags.get("ExposureTime")
    if isinstance(exp, tuple) and len(exp) == 2 and exp[1]:
        exp = exp[0] / exp[1]
    iso = tags.get("ISOSpeedRatings", tags.get("PhotographicSensitivity"))
    if isinstance(iso, (tuple, list)):
        iso = iso[0] if iso else None
    ok = lambda v: isinstance(v, (int, float)) and math.isfinite(v) and v > 0  # noqa: E731
    return (float(exp) if ok(exp) else None), (float(iso) if ok(iso) else None)


def shot_settings(path, sidecar: dict | None = None, rawpy_obj=None):
    """(exposure_s, iso) of a raw file: sidecar first, then LibRaw's metadata, then EXIF tags.
    Raises RigTwinError naming the file when either stays unknown."""
    path = Path(path)
    meta = read_sidecar(path) if sidecar is None else sidecar
    exp, iso = meta.get("exposure_s"), meta.get("iso")
    if (exp is None or iso is None) and rawpy_obj is not None:
        o = rawpy_obj.other
        exp = exp if exp is not None else (o.shutter_speed if o.shutter_speed > 0 else None)
        iso = iso if iso is not None else (o.iso_speed if o.iso_speed > 0 else None)
    if exp is None or iso is None:
        e2, i2 = _exif_settings(path)
        exp = exp if exp is not None else e2
        iso = iso if iso is not None else i2
    for name, v in (("exposure_s", exp), ("iso", iso)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise RigTwinError(f"{path}: {name} unknown (no sidecar field, no usable raw metadata or EXIF tag); "
                               f"got {v!r}")
    return float(exp), float(iso)


@dataclass
class RawData:
    """A raw file as LibRaw decodes it, before black subtraction (what read_raw and the
    streaming HDR merge share)."""

    raw: np.ndarray  # (H, W) uint16 visible CFA, DN
    black_levels: tuple  # DN per 2x2 pattern position, row-major
    white_level: int  # DN
    pattern: str
    exposure_s: float
    iso: float
    sidecar: dict
    path: str

    @property
    def white(self) -> float:
        return float(self.white_level - max(self.black_levels))

    def minus_black(self, rows=slice(None), out=None) -> np.ndarray:
        """float32 raw minus black level of ``rows`` (a slice starting at an even row)."""
        block = self.raw[rows]
        if out is None:
            out = np.empty(block.shape, np.float32)
        else:
            out = out[:block.shape[0]]
        np.copyto(out, block, casting="unsafe")
        b = self.black_levels
        if len(set(b)) == 1:
            out -= np.float32(b[0])
        else:
            r0 = (rows.start or 0) % 2
            for i, v in enumerate(b):
                out[(i // 2 + r0) % 2::2, i % 2::2] -= np.float32(v)
        return out


def open_raw(path) -> RawData:
    """Decode one raw file with rawpy: the visible CFA (uint16), per-position black levels,
    white level, pattern, exposure settings and sidecar (true pose removed)."""
    import rawpy

    path = Path(path)
    if not path.is_file():
        raise RigTwinError(f"{path}: no such raw file")
    meta = read_sidecar(path)
    try:
        with rawpy.imread(str(path)) as r:
            raw = r.raw_image_visible.copy()
            desc = r.color_desc.decode()
            pat_idx = np.asarray(r.raw_pattern)
            blacks = np.asarray(r.black_level_per_channel, float)
            white_level = int(r.white_level)
            exposure_s, iso = shot_settings(path, meta, r)
    except rawpy.LibRawError as e:
        raise RigTwinError(f"{path}: rawpy cannot read it ({type(e).__name__}: {e})") from None
    if pat_idx.shape != (2, 2):
        raise RigTwinError(f"{path}: CFA pattern {pat_idx.shape} is not 2x2 (non-Bayer sensors are not supported)")
    pattern = "".join(desc[i] for i in pat_idx.ravel())
    if pattern not in ("RGGB", "BGGR", "GRBG", "GBRG"):
        raise RigTwinError(f"{path}: CFA pattern {pattern!r} is not an RGB Bayer pattern")
    return RawData(raw=raw, black_levels=tuple(float(blacks[i]) for i in pat_idx.ravel()), white_level=white_level,
                   pattern=pattern, exposure_s=exposure_s, iso=iso, sidecar=meta, path=str(path))


def read_raw(path) -> RawImage:
    """Read one raw file (DNG, CR2, CR3, anything LibRaw decodes) as a ``RawImage``."""
    d = open_raw(path)
    return RawImage(cfa=d.minus_black(), white=d.white, pattern=d.pattern, exposure_s=d.exposure_s, iso=d.iso,
                    saturated=d.raw >= d.white_level, white_level=d.white_level, black_levels=d.black_levels,
                    sidecar=d.sidecar, path=d.path)


def stack_paths(directory, name: str, suffix: str = ".dng") -> list:
    """The shots ``{name}_{k}{suffix}`` of one exposure stack in ``directory`` (k = 0, 1, ...),
    in shot order; RigTwinError when there are none."""
    directory = Path(directory)
    found = []
    for p in directory.glob(f"{name}_*{suffix}"):
        tail = p.stem[len(name) + 1:]
        if tail.isdigit():
            found.append((int(tail), p))
    if not found:
        raise RigTwinError(f"{directory}: no shots {name}_<k>{suffix}")
    return [p for _, p in sorted(found)]


def read_stack(paths) -> list:
    """All shots of one stack (a configuration and lighting state) as RawImages, in the order
    given. For bounded memory pass the paths to ``pipeline.hdr.merge_stack`` instead, which reads
    them one at a time."""
    shots = [read_raw(p) for p in paths]
    if not shots:
        raise RigTwinError("read_stack: no shots")
    first = shots[0]
    for s in shots[1:]:
        if s.shape != first.shape or s.pattern != first.pattern:
            raise RigTwinError(f"{s.path}: shape {s.shape} / pattern {s.pattern} differ from {first.path} "
                               f"({first.shape} / {first.pattern}): not one stack")
    return shots


# ---------------------------------------------------------------------------------------------
# demosaicing


def channel_index(pattern: str, shape) -> np.ndarray:
    """(H, W) int8 channel (0 R, 1 G, 2 B) of every CFA pixel."""
    check_pattern(pattern)
    idx = np.empty(shape, np.int8)
    for i, c in enumerate(pattern):
        idx[i // 2::2, i % 2::2] = CHANNELS.index(c)
    return idx


def check_pattern(pattern: str) -> str:
    if pattern not in ("RGGB", "BGGR", "GRBG", "GBRG"):
        raise RigTwinError(f"demosaic: pattern: expected a 2x2 RGB Bayer layout such as 'RGGB', got {pattern!r}")
    return pattern


def _check_cfa(cfa) -> np.ndarray:
    cfa = np.asarray(cfa)
    if cfa.ndim != 2 or cfa.shape[0] < 2 or cfa.shape[1] < 2:
        raise RigTwinError(f"demosaic: cfa: expected an (H, W) image with H, W >= 2, got shape {cfa.shape}")
    return cfa.astype(np.float32, copy=False)


_K_RB = np.array([[1, 2, 1], [2, 4, 2], [1, 2, 1]], np.float32) / 4
_K_G = np.array([[0, 1, 0], [1, 4, 1], [0, 1, 0]], np.float32) / 4
_K_WIDE = np.outer([1, 2, 3, 2, 1], [1, 2, 3, 2, 1]).astype(np.float32) / 9  # fallback around holes


def demosaic_bilinear(cfa, pattern: str) -> np.ndarray:
    """Bilinear interpolation of each channel from its own CFA sites, as a normalised
    convolution (sum of weighted valid neighbours / sum of their weights): a pixel keeps its own
    sample, NaN samples count as missing (a hole with no valid same-channel sample in its 3x3
    neighbourhood is filled from the 5x5 one), and a pixel with none there either gets NaN. Full resolution, (H, W, 3) float32."""
    import cv2

    cfa = _check_cfa(cfa)
    idx = channel_index(pattern, cfa.shape)
    finite = np.isfinite(cfa)
    out = np.empty(cfa.shape + (3,), np.float32)
    for c in range(3):
        m = ((idx == c) & finite).astype(np.float32)
        v = np.where(m > 0, cfa, 0).astype(np.float32)
        k = _K_G if c == 1 else _K_RB
        num = cv2.filter2D(v, -1, k, borderType=cv2.BORDER_CONSTANT)
        den = cv2.filter2D(m, -1, k, borderType=cv2.BORDER_CONSTANT)
        hole = den <= 1e-6
        if hole.any():  # a missing sample with no valid neighbour of its channel in 3x3: widen to 5x5
            num = np.where(hole, cv2.filter2D(v, -1, _K_WIDE, borderType=cv2.BORDER_CONSTANT), num)
            den = np.where(hole, cv2.filter2D(m, -1, _K_WIDE, borderType=cv2.BORDER_CONSTANT), den)
        with np.errstate(invalid="ignore", divide="ignore"):
            out[..., c] = np.where(den > 1e-6, num / den, np.nan)
    return out


def demosaic_superpixel(cfa, pattern: str) -> np.ndarray:
    """Each 2x2 CFA cell becomes one RGB pixel (the two greens averaged, NaN-aware): half size,
    (H // 2, W // 2, 3) float32, no interpolation across cells. Pixel (i, j) of the result is
    centred at CFA coordinates (2 j + 0.5, 2 i + 0.5)."""
    cfa = _check_cfa(cfa)
    check_pattern(pattern)
    h, w = cfa.shape[0] // 2 * 2, cfa.shape[1] // 2 * 2
    sub = {}
    for i, c in enumerate(pattern):
        sub.setdefault(c, []).append(cfa[i // 2:h:2, i % 2:w:2])
    g = np.stack(sub["G"])
    n = np.isfinite(g).sum(0)
    g_mean = np.where(n > 0, np.where(np.isfinite(g), g, 0).sum(0) / np.maximum(n, 1), np.nan)
    return np.stack([sub["R"][0], g_mean, sub["B"][0]], -1).astype(np.float32)


_OPENCV_BAYER = {"RGGB": "BG", "BGGR": "RG", "GRBG": "GB", "GBRG": "GR"}  # OpenCV names the 2nd row's 2nd/3rd pixels


def demosaic_opencv_ea(cfa, pattern: str) -> np.ndarray:
    """OpenCV's edge-aware demosaicing (``cv2.COLOR_Bayer**2RGB_EA``). OpenCV needs 16-bit
    integers: the image is scaled so its largest finite value maps to 65535 and quantised (HDR
    values keep about 16 bits of range; NaN and negative values become 0), then scaled back."""
    import cv2

    cfa = _check_cfa(cfa)
    check_pattern(pattern)
    fin = np.where(np.isfinite(cfa), np.maximum(cfa, 0), 0)
    top = float(fin.max()) if fin.size else 0.0
    scale = 65535.0 / top if top > 0 else 1.0
    q = np.rint(fin * scale).astype(np.uint16)
    code = getattr(cv2, f"COLOR_Bayer{_OPENCV_BAYER[pattern]}2RGB_EA")
    return (cv2.cvtColor(q, code).astype(np.float32) / np.float32(scale)).astype(np.float32)


DEMOSAIC_METHODS = {
    "bilinear": demosaic_bilinear,
    "superpixel": demosaic_superpixel,
    "opencv_ea": demosaic_opencv_ea,
}


def demosaic(cfa, pattern: str, method: str = "bilinear") -> np.ndarray:
    """CFA image (H, W) -> camera RGB (float32); ``method`` one of DEMOSAIC_METHODS:
    'bilinear' (full size, NaN-aware), 'superpixel' (half size), 'opencv_ea' (full size,
    OpenCV edge-aware, 16-bit quantised)."""
    if method not in DEMOSAIC_METHODS:
        raise RigTwinError(f"demosaic: method: expected one of {', '.join(DEMOSAIC_METHODS)}, got {method!r}")
    return DEMOSAIC_METHODS[method](cfa, pattern)
