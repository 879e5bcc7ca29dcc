"""BTF interchange with the field's databases (docs/interchange.md): readers and writers of the
Bonn UBO2014 ``.btf`` (DFMF), UBO2003 / ATRIUM zip archives and UTIA folders, into and from the
``BTFData`` that ``fit``, ``study`` and ``render-check`` use (pipeline.btf.dataset).

Common conventions (every reader and writer):

* Values: reflectance f cos(theta_light) in linear Rec.709 RGB (docs/pipeline.md), float32.
  A file's own values are taken as that unit (the databases store calibrated linear RGB
  relative to a white standard; whether their cosine is included is not stated in the
  material available here: assumption).
* Directions: theta from the zenith, phi counter-clockwise from +x (docs/conventions.md),
  x along the texel grid's columns, y along its rows; texel row r of a file (image row r,
  UBO2014 matrix row r, counted as stored) is the BTFData's row r, as in a BTF_DIR texture.
  (btf-extractor's ``Ubo2014`` returns the rows of a ``.btf`` reversed and BGR: its image row
  0 is the file's last row.)
* Configurations: ``p = view_index * n_lights + light_index`` for the gridded formats.

Readers stream: ``open_btf(path)`` reads only the header / names; ``.read(window=, configs=)``
decodes a texel window (row slice, column slice) for a subset of configurations, so a
400 x 400 x 22801 UBO2014 material (5.8 GB as float32 RGB) is read in pieces.

UBO2014 ``.btf`` layout (DFMF, as btf-extractor's loader reads it; little-endian):
``'!' 'DFMF' '08FC'``, the common header (u32 size, u32 version, 3 x char[80] setup / sensor /
light source, f32 pixels per mm, 3 x f32 RGB; version > 1: u32 cosine flag; > 2: u32 length +
XML; > 3: u32 channel count, per channel u32 length + name; ``size`` counts these bytes), u32
view count, per view (f32 theta, f32 phi) radians + u32 light count + that many (theta, phi);
u32 width, u32 height; u32 components, u32 colour model (11: the DFMF YUV transform), 3 x f32
colour mean, 9 x f32 colour transform; per channel: u8 scalar size (2: half), u32 components
k, u32 rows (lights x lights), u32 columns (width x height), k singular values, U (rows x k,
row-major), S V^T stored as (columns x k, row-major); nothing after. Channel c at
configuration p, column j = file row * width + column: ``sum_k U[p, k] SxV[j, k]``; colour
model 11: Y = exp(c0) - 1e-5, U = c1 Y + 1e-5, V = c2 Y + 1e-5, RGB = M (Y, U, V) (M: BT.601
YUV, ``YUV_TO_RGB``). btf-extractor clamps RGB to [0, 1]; this reader does not.
"""
from __future__ import annotations

import json
import re
import struct
import tempfile
import zipfile
from pathlib import Path

import cv2
import numpy as np
from scipy import sparse

from pipeline import btf_io
from twin import fileio
from twin.errors import RigTwinError

from . import dataset as D
from . import interpolate as I

FORMATS = ("ubo2014", "ubo2003", "atrium", "utia")
RESAMPLE_METHOD = "barycentric"  # pipeline.btf.interpolate.pair_weights, two levels (views, then lights)
DFMF_EPS = 1e-5  # the DFMF transform's offset (btf-extractor's drr_eps)
DFMF_COMPONENTS = 101  # UBO2014's own (thesis 4.4: "pre-compressed using PCA with 101 coefficients")
DFMF_MIN_Y = 1e-3  # U / Y and V / Y divide by max(Y, this): a black texel's chroma ratio is 0, not 1e5
YUV_TO_RGB = np.array([[1.0, 0.0, 1.13983], [1.0, -0.39465, -0.5806], [1.0, 2.03211, 0.0]])
RGB_TO_YUV = np.linalg.inv(YUV_TO_RGB)
IMAGE_EXT = (".jpg", ".jpeg", ".png", ".exr", ".hdr")
SIDECAR = "btf-rig-twin.json"  # the writer's metadata inside an archive / folder (readers of the field ignore it)
_ANGLES = re.compile(r"tl\s*(\d+(?:\.\d+)?)[\s_-]*pl\s*(\d+(?:\.\d+)?)[\s_-]*tv\s*(\d+(?:\.\d+)?)[\s_-]*pv\s*"
                     r"(\d+(?:\.\d+)?)", re.IGNORECASE)


# ---------------------------------------------------------------------------------------------
# the formats' direction grids


def grid_81():
    """(theta, phi) degrees of the 81 directions of UBO2003, ATRIUM and UTIA (Dome I's earlier
    sampling): rings at theta 0, 15, 30, 45, 60, 75 with 1, 6, 12, 18, 20, 24 directions, phi
    evenly spaced from 0."""
    return _rings([(0, 1), (15, 6), (30, 12), (45, 18), (60, 20), (75, 24)])


def grid_151():
    """(theta, phi) degrees of this project's 151-direction hemisphere for UBO2014 files it
    writes: rings every 10 degrees to 80 with 1, 6, 10, 14, 18, 22, 25, 27, 28 directions
    (counts near sin(theta) x 29: roughly uniform). Bonn's own 151 directions are not available
    here; every reader reads the directions a file lists, so this choice only fixes where a
    written file samples."""
    return _rings([(0, 1), (10, 6), (20, 10), (30, 14), (40, 18), (50, 22), (60, 25), (70, 27), (80, 28)])


def _rings(rings):
    out = [(float(t), 360.0 * k / n) for t, n in rings for k in range(n)]
    return np.array(out)


def grid_configurations(theta_phi_deg):
    """(light, view) (L*L, 3) for a grid used for both: p = view_index * L + light_index."""
    d = _dirs(theta_phi_deg)
    n = len(d)
    return np.tile(d, (n, 1)), np.repeat(d, n, axis=0)


def _dirs(tp_deg):
    t, p = np.radians(np.asarray(tp_deg, float)[:, 0]), np.radians(np.asarray(tp_deg, float)[:, 1])
    return np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], -1)


def theta_phi(d):
    d = np.asarray(d, float)
    t = np.degrees(np.arccos(np.clip(d[..., 2], -1, 1)))
    p = np.degrees(np.arctan2(d[..., 1], d[..., 0])) % 360.0
    return t, np.where(np.round(p, 6) >= 360.0, 0.0, p)


def resample(data: D.BTFData, light, view, method: str = RESAMPLE_METHOD):
    """The sparse (Q, P) weights taking ``data``'s configurations to (light, view), by
    pipeline.btf.interpolate.pair_weights (``method``), and whether they are the identity
    (every query is one of the data's configurations)."""
    W = I.pair_weights(data.light, data.view, light, view, method)
    top = np.asarray(W.max(axis=1).todense()).ravel()
    if len(top) and top.min() >= 1 - 1e-9:  # every query is a sample: an exact selection
        sel = np.asarray(W.argmax(axis=1)).ravel()
        W = sparse.csr_matrix((np.ones(len(sel)), (np.arange(len(sel)), sel)), shape=W.shape)
        return W, bool(len(sel) == W.shape[1] and np.array_equal(sel, np.arange(len(sel))))
    return W, False


# ---------------------------------------------------------------------------------------------
# colour


def srgb_to_linear(v):
    v = np.asarray(v, np.float32)
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4).astype(np.float32)


def linear_to_srgb(v):
    v = np.clip(np.asarray(v, np.float32), 0, None)
    return np.where(v <= 0.0031308, v * 12.92, 1.055 * np.power(v, 1 / 2.4) - 0.055).astype(np.float32)


def dfmf_forward(rgb):
    """(..., 3) linear RGB -> the DFMF channels (log(Y + eps), (U - eps) / Y, (V - eps) / Y)
    that colour model 11 decodes (``dfmf_inverse``); RGB clipped at 0 first."""
    yuv = np.clip(np.asarray(rgb, np.float64), 0, None) @ RGB_TO_YUV.T
    y = np.clip(yuv[..., 0], 0, None)
    ys = np.maximum(y, DFMF_MIN_Y)
    return np.stack([np.log(y + DFMF_EPS), (yuv[..., 1] - DFMF_EPS) / ys, (yuv[..., 2] - DFMF_EPS) / ys], -1)


def dfmf_inverse(c):
    c = np.asarray(c)
    y = np.exp(c[..., 0]) - DFMF_EPS
    yuv = np.stack([y, c[..., 1] * y + DFMF_EPS, c[..., 2] * y + DFMF_EPS], -1)
    return (yuv @ YUV_TO_RGB.T.astype(yuv.dtype)).astype(np.float32)


# ---------------------------------------------------------------------------------------------
# readers


class BTFFile:
    """A BTF in one of the field's formats, opened for reading by pieces. ``light``, ``view``:
    (P, 3) unit vectors; ``shape``: (rows, cols); ``read(window, configs) -> BTFData``."""
    format = ""
    path: Path
    light: np.ndarray
    view: np.ndarray
    shape: tuple
    meta: dict

    @property
    def n_configurations(self) -> int:
        return len(self.light)

    def _window(self, window):
        h, w = self.shape
        if window is None:
            return slice(0, h), slice(0, w)
        r, c = window
        r = slice(r.start or 0, h if r.stop is None else r.stop)
        c = slice(c.start or 0, w if c.stop is None else c.stop)
        D.check_window((r, c), self.shape, self.path)
        if r.stop <= r.start or c.stop <= c.start:
            raise RigTwinError(f"{self.path}: empty texel window {r.start}:{r.stop},{c.start}:{c.stop}")
        return r, c

    def _configs(self, configs):
        idx = np.arange(self.n_configurations) if configs is None else np.asarray(configs, int).ravel()
        if len(idx) and (idx.min() < 0 or idx.max() >= self.n_configurations):
            raise RigTwinError(f"{self.path}: configuration index out of range 0..{self.n_configurations - 1}")
        return idx

    def read(self, window=None, configs=None) -> D.BTFData:
        raise NotImplementedError

    def _data(self, values, idx, win):
        return D.BTFData(np.ascontiguousarray(values, np.float32), self.light[idx], self.view[idx],
                         (win[0].stop - win[0].start, win[1].stop - win[1].start), name=self.path.stem,
                         source={"kind": self.format, "path": str(self.path), "window_origin": [win[0].start, win[1].start],
                                 "configurations": int(len(idx)), **self.meta})


class Ubo2014File(BTFFile):
    """A UBO2014 ``.btf`` (DFMF; layout in the module docstring). The matrices stay on disk
    (numpy memmap); ``read`` decodes U[configs] @ SxV[texels]^T per channel."""
    format = "ubo2014"

    def __init__(self, path):
        self.path = Path(path)
        try:
            self._size = self.path.stat().st_size
            with open(self.path, "rb") as f:
                self._parse(f)
        except OSError as e:
            raise RigTwinError(f"{self.path}: {e.strerror}") from None

    def _need(self, f, n, entry):
        b = f.read(n)
        if len(b) != n:
            raise RigTwinError(f"{self.path}: truncated in {entry} (needs {n} bytes at offset {f.tell() - len(b)}, "
                               f"the file has {self._size})")
        return b

    def _u32(self, f, entry):
        return struct.unpack("<I", self._need(f, 4, entry))[0]

    def _parse(self, f):
        if self._need(f, 1, "signature") != b"!" or self._need(f, 8, "signature") != b"DFMF08FC":
            raise RigTwinError(f"{self.path}: not a UBO2014 DFMF .btf (signature is not '!DFMF08FC')")
        start = f.tell()
        hdr = self._need(f, 264, "header")
        size, version = struct.unpack("<II", hdr[:8])
        setup, sensor, lamp = (hdr[8 + 80 * i:88 + 80 * i].split(b"\0")[0].decode("latin-1") for i in range(3))
        ppmm = struct.unpack("<f", hdr[248:252])[0]
        xml = ""
        if version > 1:
            self._u32(f, "header (cosine flag)")
        if version > 2:
            n = self._u32(f, "header (XML length)")
            xml = self._need(f, n, "header (XML)").decode("utf-8", "replace")
        nch = 3
        if version > 3:
            nch = self._u32(f, "header (channel count)")
            for i in range(nch):
                self._need(f, self._u32(f, f"header (channel {i} name)"), f"header (channel {i} name)")
        if f.tell() - start != size:
            raise RigTwinError(f"{self.path}: header size field {size} does not match its {f.tell() - start} bytes")
        if nch != 3:
            raise RigTwinError(f"{self.path}: {nch} channels; only RGB (3) BTFs are read")
        nv = self._u32(f, "directions (view count)")
        views, lights = [], None
        for v in range(nv):
            views.append(struct.unpack("<2f", self._need(f, 8, f"directions (view {v})")))
            nl = self._u32(f, f"directions (view {v} light count)")
            ls = np.frombuffer(self._need(f, 8 * nl, f"directions (view {v} lights)"), "<f4").reshape(nl, 2)
            if lights is None:
                lights = ls
            elif len(ls) != len(lights):
                raise RigTwinError(f"{self.path}: view {v} lists {len(ls)} lights, view 0 {len(lights)}")
        if not nv or lights is None or not len(lights):
            raise RigTwinError(f"{self.path}: no directions")
        self.width, self.height = self._u32(f, "texel size"), self._u32(f, "texel size")
        self._need(f, 4, "matrix header (components)")
        model = self._u32(f, "matrix header (colour model)")
        self._need(f, 48, "matrix header (colour mean and transform)")
        if model not in (0, 11):
            raise RigTwinError(f"{self.path}: colour model {model}; only 0 (RGB) and 11 (DFMF YUV) are read")
        self.colour_model = model
        L = len(lights)
        if nv != L:
            raise RigTwinError(f"{self.path}: {nv} views and {L} lights; DFMF files hold lights x lights rows")
        rows, cols = L * L, self.width * self.height
        self._planes = []
        for c in range(3):
            ent = f"channel {c}"
            ds = self._need(f, 1, f"{ent} header")[0]
            k, nr, nc = struct.unpack("<III", self._need(f, 12, f"{ent} header"))
            if ds not in (2, 4, 8):
                raise RigTwinError(f"{self.path}: {ent}: scalar size {ds} (expected 2, 4 or 8)")
            if (nr, nc) != (rows, cols):
                raise RigTwinError(f"{self.path}: {ent}: matrix {nr} x {nc}, expected {rows} x {cols}")
            dt = {2: "<f2", 4: "<f4", 8: "<f8"}[ds]
            f.seek(k * ds, 1)
            u_off = f.tell()
            sxv_off = u_off + rows * k * ds
            end = sxv_off + cols * k * ds
            if end > self._size:
                part = "U" if sxv_off > self._size else "S V^T"
                raise RigTwinError(f"{self.path}: truncated in {ent} {part} (needs {end} bytes, the file has {self._size})")
            self._planes.append((dt, k, u_off, sxv_off))
            f.seek(end)
        if f.tell() != self._size:
            raise RigTwinError(f"{self.path}: {self._size - f.tell()} bytes after the last channel")
        vd, ld = _sphere(np.array(views)), _sphere(lights)
        self.light, self.view = np.tile(ld, (L, 1)), np.repeat(vd, L, axis=0)
        self.shape = (self.height, self.width)
        self.meta = {"measurement_setup": setup, "image_sensor": sensor, "light_source": lamp,
                     "pixels_per_mm": float(ppmm), "n_lights": L, "n_views": nv, "colour_model": model}
        if xml:
            self.meta["xml"] = xml[:2000]

    def _matrices(self, c):
        dt, k, u_off, sxv_off = self._planes[c]
        n = self.n_configurations
        U = np.memmap(self.path, dtype=dt, mode="r", offset=u_off, shape=(n, k))
        S = np.memmap(self.path, dtype=dt, mode="r", offset=sxv_off, shape=(self.width * self.height, k))
        return U, S

    def read(self, window=None, configs=None) -> D.BTFData:
        win = self._window(window)
        idx = self._configs(configs)
        rr = np.arange(win[0].start, win[0].stop)
        cc = np.arange(win[1].start, win[1].stop)
        cols = (rr[:, None] * self.width + cc[None, :]).ravel()
        out = np.empty((len(idx), len(cols), 3), np.float32)
        for c in range(3):
            U, S = self._matrices(c)
            u = np.asarray(U[idx], np.float32)
            s = np.asarray(S[cols], np.float32)
            out[..., c] = u @ s.T
        if self.colour_model == 11:
            for p0 in range(0, len(idx), 1024):  # in place, by configuration blocks (memory)
                out[p0:p0 + 1024] = dfmf_inverse(out[p0:p0 + 1024])
        return self._data(out, idx, win)


def _sphere(tp_rad):
    tp = np.asarray(tp_rad, np.float64).reshape(-1, 2)
    t, p = tp[:, 0], tp[:, 1]
    return np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], -1)


def parse_angles(name: str, where) -> tuple:
    """(theta_l, phi_l, theta_v, phi_v) degrees from an image name such as
    ``tl030 pl060 tv045 pv020.jpg`` (UBO2003 / ATRIUM) or ``x_tl030_pl060_tv045_pv020.exr``."""
    m = _ANGLES.search(Path(name).name)
    if not m:
        raise RigTwinError(f"{where}: entry {name!r}: name does not parse as angles "
                           "(expected tlTTT plPPP tvTTT pvPPP, degrees)")
    a = tuple(float(x) for x in m.groups())
    if not (0 <= a[0] <= 90 and 0 <= a[2] <= 90 and 0 <= a[1] <= 360 and 0 <= a[3] <= 360):
        raise RigTwinError(f"{where}: entry {name!r}: angles {a} outside theta [0, 90], phi [0, 360]")
    return a


class _ImageSet(BTFFile):
    """Images named by their angles (zip archive or folder); every view must have every light."""

    def _index(self, names):
        entries, keys = {}, set()
        for n in names:
            a = parse_angles(n, self.path)
            key = tuple(round(x, 2) for x in a)
            if key in keys:
                raise RigTwinError(f"{self.path}: entry {n!r}: a second image for angles {a}")
            keys.add(key)
            entries[key] = n
        if not entries:
            raise RigTwinError(f"{self.path}: no images ({', '.join(IMAGE_EXT)}) named by angles")
        lights = sorted({k[:2] for k in entries})
        views = sorted({k[2:] for k in entries})
        order = []
        for v in views:
            for lgt in lights:
                k = lgt + v
                if k not in entries:
                    raise RigTwinError(f"{self.path}: entry {ubo_name(k, Path(names[0]).suffix)!r} missing: no image for light {lgt} view "
                                       f"{v} ({len(entries)} of {len(views)} views x {len(lights)} lights present)")
                order.append(entries[k])
        self.names = order
        L = np.array([k[:2] for k in map(_key_of(entries), order)], float)
        V = np.array([k[2:] for k in map(_key_of(entries), order)], float)
        self.light, self.view = _dirs(L), _dirs(V)
        self.meta = {"n_lights": len(lights), "n_views": len(views)}
        self.scale = float(self.sidecar.get("scale", 1.0))
        first = self._image(order[0])
        self.shape = first.shape[:2]

    def _decode(self, name, data: bytes):
        ext = Path(name).suffix.lower()
        try:
            if ext == ".exr":
                return self._exr(name, data)
            a = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED | cv2.IMREAD_ANYDEPTH)
            if a is None:
                raise ValueError("undecodable")
            if a.ndim == 2:
                a = np.repeat(a[..., None], 3, -1)
            a = a[..., 2::-1]  # BGR(A) -> RGB
            if a.dtype == np.uint8:
                return srgb_to_linear(a / 255.0)
            if a.dtype == np.uint16:
                return (a / 65535.0).astype(np.float32)
            return a.astype(np.float32)
        except RigTwinError:
            raise
        except Exception as e:  # the decoders raise plain exceptions for corrupt data
            raise RigTwinError(f"{self.path}: entry {name!r}: not a readable image ({e})") from None

    def _exr(self, name, data):
        """OpenEXR reads files only: a zip entry goes through a temporary file."""
        with tempfile.TemporaryDirectory() as d:
            t = Path(d) / "entry.exr"
            t.write_bytes(data)
            a = btf_io.read_exr(t)
        return np.asarray(a, np.float32)

    def _image(self, name):
        a = self._decode(name, self._bytes(name))
        if a.ndim != 3 or a.shape[2] != 3:
            raise RigTwinError(f"{self.path}: entry {name!r}: expected an RGB image, got shape {a.shape}")
        if hasattr(self, "shape") and a.shape[:2] != tuple(self.shape):
            raise RigTwinError(f"{self.path}: entry {name!r}: {a.shape[1]}x{a.shape[0]} pixels, the first image "
                               f"{self.shape[1]}x{self.shape[0]}")
        return a

    def read(self, window=None, configs=None) -> D.BTFData:
        win = self._window(window)
        idx = self._configs(configs)
        out = np.empty((len(idx), (win[0].stop - win[0].start) * (win[1].stop - win[1].start), 3), np.float32)
        for i, p in enumerate(idx):
            out[i] = self._image(self.names[p])[win].reshape(-1, 3) * self.scale
        return self._data(out, idx, win)


def _key_of(entries):
    inv = {v: k for k, v in entries.items()}
    return lambda n: inv[n]


def ubo_name(key, ext=".jpg"):
    return "tl{:03.0f} pl{:03.0f} tv{:03.0f} pv{:03.0f}".format(*key) + ext


class ImageArchive(_ImageSet):
    """A UBO2003 / ATRIUM zip: images ``tl{tl:03} pl{pl:03} tv{tv:03} pv{pv:03}.jpg`` (any
    folder inside; 8-bit images are sRGB-encoded, 1.0 = 255, linearised here; .exr / .hdr
    linear). A ``btf-rig-twin.json`` entry (this project's writer) gives the value scale."""
    format = "ubo2003"

    def __init__(self, path):
        self.path = Path(path)
        try:
            self._zip = zipfile.ZipFile(self.path)
        except (OSError, zipfile.BadZipFile) as e:
            raise RigTwinError(f"{self.path}: not a readable zip archive ({e})") from None
        names = [n for n in self._zip.namelist() if n.lower().endswith(IMAGE_EXT) and not n.endswith("/")]
        side = [n for n in self._zip.namelist() if Path(n).name == SIDECAR]
        self.sidecar = json.loads(self._zip.read(side[0])) if side else {}
        if self.sidecar.get("format") == "atrium":
            self.format = "atrium"
        self._index(names)

    def _bytes(self, name):
        try:
            return self._zip.read(name)
        except (zipfile.BadZipFile, OSError, KeyError) as e:
            raise RigTwinError(f"{self.path}: entry {name!r}: cannot be read ({e})") from None


class ImageFolder(_ImageSet):
    """A UTIA folder (MAM2014): one image per configuration named by its angles (e.g.
    ``tl030_pl060_tv045_pv020.exr``); EXR / HDR linear, 8-bit PNG / JPEG sRGB, 16-bit PNG
    linear over 65535."""
    format = "utia"

    def __init__(self, path):
        self.path = Path(path)
        names = sorted(p.name for p in self.path.iterdir() if p.suffix.lower() in IMAGE_EXT)
        sc = self.path / SIDECAR
        self.sidecar = fileio.read_json(sc, "cannot read") if sc.exists() else {}
        self._index(names)

    def _bytes(self, name):
        try:
            return (self.path / name).read_bytes()
        except OSError as e:
            raise RigTwinError(f"{self.path}: entry {name!r}: {e.strerror}") from None

    def _exr(self, name, data):
        return np.asarray(btf_io.read_exr(self.path / name), np.float32)


class BTFDirFile(BTFFile):
    """A BTF_DIR (the pipeline's output) behind the same interface (reads textures whole)."""
    format = "btf_dir"

    def __init__(self, path):
        self.path = Path(path)
        self._man = btf_io.read_manifest(self.path)
        self._recs = [r for r in self._man["configurations"] if r.get("name") is not None]
        Ls, Vs = zip(*(D.record_dirs(r) for r in self._recs)) if self._recs else ((), ())
        self.light = np.array([v / np.linalg.norm(v) for v in Ls]).reshape(-1, 3)
        self.view = np.array([v / np.linalg.norm(v) for v in Vs]).reshape(-1, 3)
        self.shape = tuple(self._man["grid"]["shape"])
        self.meta = {"grid": self._man["grid"]}

    def read(self, window=None, configs=None) -> D.BTFData:
        win = self._window(window)
        idx = self._configs(configs)
        out = np.empty((len(idx), (win[0].stop - win[0].start) * (win[1].stop - win[1].start), 3), np.float32)
        for i, p in enumerate(idx):
            out[i] = np.nan_to_num(btf_io.read_exr(btf_io.texture_path(self.path, self._recs[p]))[win]).reshape(-1, 3)
        return self._data(out, idx, win)


def open_btf(path) -> BTFFile:
    """The reader for ``path``: a ``.btf`` (UBO2014), a ``.zip`` (UBO2003 / ATRIUM), a BTF_DIR
    (manifest.json) or a folder of images named by angles (UTIA)."""
    p = Path(path)
    if p.is_dir():
        return BTFDirFile(p) if (p / "manifest.json").exists() else ImageFolder(p)
    if not p.exists():
        raise RigTwinError(f"{p}: no such file or folder")
    suf = p.suffix.lower()
    if suf == ".btf":
        return Ubo2014File(p)
    if suf == ".zip":
        return ImageArchive(p)
    raise RigTwinError(f"{p}: unknown BTF format (expected .btf (UBO2014), .zip (UBO2003 / ATRIUM), a UTIA folder "
                       "or a BTF_DIR)")


def load_btf(path, window=None, configs=None) -> D.BTFData:
    """``open_btf(path).read(window, configs)``; a BTF_DIR through dataset.load_btf_dir (its
    rules: configurations with NaN texels in the window dropped)."""
    p = Path(path)
    if p.is_dir() and (p / "manifest.json").exists():
        if configs is not None:
            return D.load_btf_dir(p, window=window).angles(configs)
        return D.load_btf_dir(p, window=window)
    return open_btf(p).read(window, configs)


def is_interchange(path) -> bool:
    """Whether ``path`` looks like one of the field's formats (for ``rigtwin fit``)."""
    p = Path(path)
    if p.is_file():
        return p.suffix.lower() in (".btf", ".zip")
    return p.is_dir() and not (p / "manifest.json").exists() and any(
        q.suffix.lower() in IMAGE_EXT and _ANGLES.search(q.name) for q in p.iterdir())


# ---------------------------------------------------------------------------------------------
# writers
