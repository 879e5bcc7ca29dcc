"""Raw shots as DNG files (plus a JSON sidecar) that rawpy/LibRaw reads back bit-exactly.

One IFD holding the uncompressed CFA image (PhotometricInterpretation 32803, 16 bits per sample
carrying the 14-bit values), the DNG tags a raw reader needs (DNGVersion 1.4, CFA pattern, black
and white level, ColorMatrix1 = the sensor's XYZ-to-camera matrix for CalibrationIlluminant1 D65,
AsShotNeutral), and an Exif IFD with ExposureTime, FNumber and ISO, where raw converters look
for them (`exiftool -validate` reports no warning). The file is laid out here (``_tiff_bytes``:
classic little-endian TIFF) because tifffile writes no Exif IFD. Make/Model name the real camera, so LibRaw treats
the file as a 5DS R (its colour table for that model is the same dcraw matrix). The sidecar
``<name>.json`` holds the exposure settings and whatever the caller passes (configuration id,
light, true pose). Both writes are atomic; no time stamp is written, so the same shot gives the
same bytes.
"""
from __future__ import annotations

import json
import struct
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np
import rawpy
import tifffile

from twin.errors import RigTwinError
from twin.fileio import atomic_path, write_json
from twin.simulator.sensor import COLOR_MATRIX_DENOMINATOR, SensorModel

# TIFF type codes for tifffile's extratags
_BYTE, _ASCII, _SHORT, _LONG, _RATIONAL, _SRATIONAL = 1, 2, 3, 4, 5, 10
_CFA_CODE = {"R": 0, "G": 1, "B": 2}
_D65 = 21  # EXIF LightSource code used by CalibrationIlluminant1
SOFTWARE = "btf-rig-twin"


def sidecar_path(path) -> Path:
    """The JSON sidecar beside a DNG: same name, suffix .json."""
    return Path(path).with_suffix(".json")


_TYPE_SIZE = {_BYTE: 1, _ASCII: 1, _SHORT: 2, _LONG: 4, _RATIONAL: 8, _SRATIONAL: 8}
_EXIF_IFD = 34665
_EXIF_TAGS = (33434, 33437, 34855)  # ExposureTime, FNumber, ISOSpeedRatings


def _tag_bytes(dtype: int, value) -> tuple:
    """(count, little-endian bytes) of one tag's value."""
    if dtype == _ASCII:
        b = value.encode("ascii") + b"\0"
        return len(b), b
    if dtype == _BYTE:
        b = bytes(value)
        return len(b), b
    v = [value] if isinstance(value, int) else list(value)
    fmt = {_SHORT: "H", _LONG: "I", _RATIONAL: "I", _SRATIONAL: "i"}[dtype]
    n = len(v) // 2 if dtype in (_RATIONAL, _SRATIONAL) else len(v)
    return n, struct.pack(f"<{len(v)}{fmt}", *v)


def _tiff_bytes(cfa: np.ndarray, tags: list) -> bytes:
    """A classic little-endian TIFF of one uncompressed 16-bit strip: IFD0 with ``tags``
    ((code, type, count, value, _) as for tifffile's extratags) and the image tags, the Exif
    tags moved to an Exif IFD that IFD0 points to."""
    h, w = cfa.shape
    strip = np.ascontiguousarray(cfa, "<u2").tobytes()
    exif = [t for t in tags if t[0] in _EXIF_TAGS]
    ifd0 = [t for t in tags if t[0] not in _EXIF_TAGS] + [
        (256, _LONG, 1, w, True), (257, _LONG, 1, h, True), (258, _SHORT, 1, 16, True), (259, _SHORT, 1, 1, True),
        (262, _SHORT, 1, 32803, True), (273, _LONG, 1, 0, True), (277, _SHORT, 1, 1, True), (278, _LONG, 1, h, True),
        (279, _LONG, 1, len(strip), True), (284, _SHORT, 1, 1, True), (305, _ASCII, 0, SOFTWARE, True),
        (_EXIF_IFD, _LONG, 1, 0, True)]
    ifds = [sorted(ifd0, key=lambda t: t[0]), sorted(exif, key=lambda t: t[0])]
    offsets = [8, 8 + 2 + 12 * len(ifds[0]) + 4]
    data_start = offsets[1] + 2 + 12 * len(ifds[1]) + 4
    # out-of-line values after both IFDs, then the strip (word-aligned)
    blobs, cursor = {}, data_start
    for k, ifd in enumerate(ifds):
        for code, dtype, _, value, _ in ifd:
            n, b = _tag_bytes(dtype, value)
            if len(b) > 4:
                blobs[(k, code)] = (cursor, b)
                cursor += len(b) + (len(b) & 1)
    strip_at = cursor
    out = bytearray(b"II*\0" + struct.pack("<I", offsets[0]))
    for k, ifd in enumerate(ifds):
        out += struct.pack("<H", len(ifd))
        for code, dtype, _, value, _ in ifd:
            if code == 273:
                value = strip_at
            elif code == _EXIF_IFD:
                value = offsets[1]
            n, b = _tag_bytes(dtype, value)
            field = struct.pack("<I", blobs[(k, code)][0]) if len(b) > 4 else b.ljust(4, b"\0")
            out += struct.pack("<HHI", code, dtype, n) + field
        out += struct.pack("<I", 0)  # no next IFD (the Exif IFD is a sub-IFD)
    for pos, b in sorted(blobs.values()):
        assert len(out) == pos
        out += b + (b"\0" if len(b) & 1 else b"")
    assert len(out) == strip_at
    return bytes(out + strip)


def _rational(x: float, max_den: int = 1_000_000) -> tuple:
    f = Fraction(x).limit_denominator(max_den)
    return f.numerator, f.denominator


def write_dng(path, cfa, model: SensorModel, *, exposure_s: float, iso: float | None = None,
              meta: dict | None = None, as_shot_neutral=None, sidecar: bool = True) -> Path:
    """Write one shot ``cfa`` ((H, W) uint16 from ``model.shoot``) as ``path`` (.dng) and its
    sidecar; returns the DNG path. ``meta``: JSON-serialisable fields copied into the sidecar
    (configuration id, light, true pose...); they may not contradict the shot's own fields.
    ``as_shot_neutral``: camera response to the scene white, default the model's D65 neutral."""
    path = Path(path)
    cfa = np.asarray(cfa)
    if cfa.ndim != 2 or cfa.dtype != np.uint16 or cfa.size == 0:
        raise RigTwinError(f"{path}: expected a (H, W) uint16 CFA image, got {cfa.dtype} {cfa.shape}")
    if int(cfa.max()) > model.white_level:
        raise RigTwinError(f"{path}: CFA values up to {int(cfa.max())} exceed the white level {model.white_level}")
    iso = model.check_iso(iso)
    exposure_s = model.check_exposure(exposure_s)
    neutral = model.as_shot_neutral if as_shot_neutral is None else np.asarray(as_shot_neutral, float)
    if neutral.shape != (3,) or not (np.isfinite(neutral).all() and (neutral > 0).all()):
        raise RigTwinError(f"{path}: as_shot_neutral: expected 3 positive numbers, got {neutral!r}")
    matrix = np.rint(np.asarray(model.xyz_to_camera, float)).astype(int).ravel()
    make = model.model.split()[0]
    tags = [
        (254, _LONG, 1, 0, True),  # NewSubfileType: full-resolution image
        (271, _ASCII, 0, make, True),
        (272, _ASCII, 0, model.model, True),
        (274, _SHORT, 1, 1, True),  # Orientation: top-left
        (33421, _SHORT, 2, (2, 2), True),  # CFARepeatPatternDim
        (33422, _BYTE, 4, bytes(_CFA_CODE[c] for c in model.cfa), True),  # CFAPattern
        (33434, _RATIONAL, 1, _rational(exposure_s), True),  # ExposureTime
        (33437, _RATIONAL, 1, _rational(model.f_number), True),  # FNumber
        (34855, _SHORT, 1, round(iso), True),  # ISOSpeedRatings
        (50706, _BYTE, 4, bytes((1, 4, 0, 0)), True),  # DNGVersion
        (50707, _BYTE, 4, bytes((1, 1, 0, 0)), True),  # DNGBackwardVersion
        (50708, _ASCII, 0, model.model, True),  # UniqueCameraModel
        (50710, _BYTE, 3, bytes((0, 1, 2)), True),  # CFAPlaneColor
        (50711, _SHORT, 1, 1, True),  # CFALayout: rectangular
        (50713, _SHORT, 2, (1, 1), True),  # BlackLevelRepeatDim
        (50714, _LONG, 1, model.black_level, True),  # BlackLevel
        (50717, _LONG, 1, model.white_level, True),  # WhiteLevel
        (50721, _SRATIONAL, 9, tuple(v for m in matrix for v in (int(m), COLOR_MATRIX_DENOMINATOR)), True),  # ColorMatrix1
        (50728, _RATIONAL, 3, tuple(v for n in neutral for v in _rational(float(n))), True),  # AsShotNeutral
        (50778, _SHORT, 1, _D65, True),  # CalibrationIlluminant1
    ]
    side = {"dng": path.name, "camera": model.model, "exposure_s": exposure_s, "iso": iso,
            "f_number": model.f_number, "scale": model.scale, "cfa": model.cfa,
            "black_level": model.black_level, "white_level": model.white_level,
            "image_size": [int(cfa.shape[1]), int(cfa.shape[0])]}
    for k, v in (meta or {}).items():
        if k in side and side[k] != v:
            raise RigTwinError(f"{path}: meta.{k} = {v!r} contradicts the shot's {side[k]!r}")
        side[k] = v
    try:
        json.dumps(side, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise RigTwinError(f"{path}: meta: not JSON-serialisable ({e})") from None
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(_tiff_bytes(cfa, tags))
    if sidecar:  # a session's sidecars are the executor's (twin.session.place_shot)
        write_json(sidecar_path(path), side)
    return path


@dataclass(frozen=True)
class DngShot:
    raw: np.ndarray  # (H, W) uint16, rawpy raw_image_visible
    black_level: int  # DN
    white_level: int  # DN
    cfa: str  # e.g. "RGGB", from rawpy raw_pattern / color_desc
    xyz_to_camera: np.ndarray  # (3, 3) ColorMatrix1 (XYZ D65 -> camera)
    rawpy_xyz_to_camera: np.ndarray  # (3, 3) rawpy rgb_xyz_matrix (LibRaw's table for known models)
    as_shot_neutral: np.ndarray  # (3,)
    exposure_s: float
    iso: float
    f_number: float
    meta: dict | None  # the JSON sidecar, None when absent


def read_dng(path) -> DngShot:
    """Read a DNG with rawpy (raw values, levels, CFA pattern) and its tags with tifffile (the
    colour matrix exactly as written, exposure settings), plus the sidecar if present."""
    path = Path(path)
    if not path.is_file():
        raise RigTwinError(f"{path}: no such file")
    try:
        with rawpy.imread(str(path)) as r:
            raw = r.raw_image_visible.copy()
            blacks = set(r.black_level_per_channel)
            white = int(r.white_level)
            desc = r.color_desc.decode()
            pattern = "".join(desc[i] for i in np.asarray(r.raw_pattern).ravel())
            rawpy_matrix = np.array(r.rgb_xyz_matrix[:3], float)
        with tifffile.TiffFile(path) as t:
            tags = t.pages[0].tags
            cm = np.array(tags["ColorMatrix1"].value, float).reshape(9, 2)
            sn = np.array(tags["AsShotNeutral"].value, float).reshape(3, 2)
            ex = dict(tags["ExifTag"].value) if "ExifTag" in tags else {k: tags[k].value for k in
                                                                         ("ExposureTime", "FNumber", "ISOSpeedRatings")}
            exp, fn = ex["ExposureTime"], ex["FNumber"]
            iso = float(ex["ISOSpeedRatings"])
    except (rawpy.LibRawError, tifffile.TiffFileError, KeyError) as e:
        raise RigTwinError(f"{path}: cannot read as a twin DNG ({type(e).__name__}: {e})") from None
    if len(blacks) != 1:
        raise RigTwinError(f"{path}: per-channel black levels {sorted(blacks)} are not supported")
    side = sidecar_path(path)
    meta = json.loads(side.read_text()) if side.exists() else None
    return DngShot(raw=raw, black_level=int(blacks.pop()), white_level=white, cfa=pattern,
                   xyz_to_camera=(cm[:, 0] / cm[:, 1]).reshape(3, 3), rawpy_xyz_to_camera=rawpy_matrix,
                   as_shot_neutral=sn[:, 0] / sn[:, 1], exposure_s=exp[0] / exp[1], iso=iso,
                   f_number=fn[0] / fn[1], meta=meta)
