"""The rig's physical description: holder, frame targets, calibration objects, LED spectrum, the
camera's datasheet noise and spectral sensitivities, and the output texel spacing
(``rig_models/<rig>/physical.yaml``).

This is what a rig owner knows and writes down, apart from the twin's truth: ``rigtwin process``
reads it (with the session and rig.yaml) and nothing of the twin's scene; the twin's scene files
refer to it (``physical:``) and take these values from it. ``load_physical(path)`` validates the
YAML into frozen dataclasses in SI units; every error names the file and the dotted field.
"""
from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from twin.errors import RigTwinError
from twin.yamlread import YamlReader, read_yaml

MM = 1e-3
DEFAULT_PHYSICAL = Path(__file__).resolve().parents[2] / "rig_models" / "ucl_gonio" / "physical.yaml"
# the scene fields the physical description holds (a scene file that repeats one is refused)
PHYSICAL_SCENE_FIELDS = {
    "extract_mm": None,
    "frame": ("lip_mm", "targets"),
    "colorchecker": ("reference", "patch_mm", "pitch_mm"),
    "spectralon": ("albedo", "size_mm"),
    "target": ("pattern", "spacing_mm", "diameter_mm", "margin_mm", "distance_mm"),
    "led": ("spectrum",),
}


class PhysicalError(RigTwinError):
    """A physical description that is missing a field or holds a bad value."""


class _Reader(YamlReader):
    error = PhysicalError


@dataclass(frozen=True)
class FrameTargets:
    lip: float  # m, frame top face above the sample plane
    distance: float  # m, holder centre to each side's row of ellipses
    offsets: tuple  # m, ellipse centres along each side
    semi_axes: tuple  # m, (along, across the side)
    rgb: tuple  # paint reflectance, linear Rec.709

    def points(self) -> np.ndarray:
        """(12, 3) world centres of the ellipses on the frame's top face, side by side
        counter-clockwise from +x (3 per side, along the side's counter-clockwise direction)."""
        out = []
        for k in range(4):
            a = k * math.pi / 2
            nrm, tng = np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])
            for o in self.offsets:
                xy = nrm * self.distance + tng * o
                out.append([xy[0], xy[1], self.lip])
        return np.array(out)


@dataclass(frozen=True)
class ColorChecker:
    reference: str  # key of colour.SDS_COLOURCHECKERS
    patch: float  # m
    pitch: float  # m


@dataclass(frozen=True)
class Spectralon:
    albedo: float
    size: float  # m, side of the square plate centred in the holder


@dataclass(frozen=True)
class CirclesTarget:
    pattern: tuple  # (points per row, rows)
    spacing: float  # m
    diameter: float  # m
    margin: float  # m
    distance: tuple  # m, (near, far) board-centre depth from the camera


@dataclass(frozen=True)
class CameraDatasheet:
    saturation_e: float  # e- at the white level, base ISO, native pixel
    read_noise_e: float  # e- rms at base ISO, native pixel
    read_noise_floor_e: float  # e- rms pre-amplifier part
    base_iso: float


# Canon publishes no spectral sensitivities of the 5DS R; this Bayer DSLR's measured curves
# (colour-science, National Physical Laboratory measurements) stand in for them by default
DEFAULT_CAMERA_SENSITIVITIES = "Nikon 5100 (NPL)"


@dataclass(frozen=True)
class CameraSensitivities:
    """The camera's relative spectral sensitivities (R, G, B), which the twin's spectral colour
    renders (twin.simulator.sensor.spectral_bands scales them): a colour-science dataset
    (``dataset``, a key of colour.MSDS_CAMERA_SENSITIVITIES) or a rig owner's measured CSV
    (``csv``: its resolved path; columns wavelength_nm, r, g, b)."""

    source: str  # 'dataset: NAME' or the CSV's path
    dataset: str | None
    csv: str | None
    wavelengths: tuple = ()  # nm, ascending (the CSV's; filled on demand for a dataset by curves())
    rgb: tuple = ()  # (n, 3) relative responses

    def curves(self) -> tuple:
        """(wavelengths nm (n,), responses (n, 3)) as arrays."""
        if self.csv is not None:
            return np.asarray(self.wavelengths, float), np.asarray(self.rgb, float)
        import colour  # heavy: only a reader that renders spectra needs it

        m = colour.MSDS_CAMERA_SENSITIVITIES[self.dataset]
        return np.asarray(m.wavelengths, float), np.asarray(m.values, float)


def read_sensitivities_csv(path, field: str) -> tuple:
    """(wavelengths, (n, 3) responses) of a sensitivities CSV: comma-separated columns
    wavelength_nm, r, g, b, an optional header line, '#' comments. PhysicalError naming
    ``field`` and the file on any fault."""
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as e:
        raise PhysicalError(f"{field}: {path}: cannot read ({getattr(e, 'strerror', None) or e})") from None
    rows, first = [], True
    for k, line in enumerate(lines, 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        try:
            vals = [float(c) for c in line.split(",")]
        except ValueError:
            if first:  # the header line
                first = False
                continue
            raise PhysicalError(f"{field}: {path}: line {k}: expected numbers, got {line!r}") from None
        first = False
        if len(vals) != 4:
            raise PhysicalError(f"{field}: {path}: line {k}: expected 4 columns (wavelength_nm, r, g, b), "
                                f"got {len(vals)}")
        rows.append(vals)
    a = np.array(rows, float).reshape(-1, 4)
    if len(a) < 5:
        raise PhysicalError(f"{field}: {path}: expected at least 5 rows of wavelength_nm, r, g, b, got {len(a)}")
    wl, rgb = a[:, 0], a[:, 1:]
    if not np.isfinite(a).all():
        raise PhysicalError(f"{field}: {path}: non-finite values")
    if np.any(np.diff(wl) <= 0) or wl[0] < 300 or wl[-1] > 1100:
        raise PhysicalError(f"{field}: {path}: wavelengths must ascend strictly within [300, 1100] nm")
    if np.any(rgb < 0) or np.any(rgb.max(0) <= 0):
        raise PhysicalError(f"{field}: {path}: responses must be >= 0 with every channel somewhere > 0")
    return wl, rgb


@dataclass(frozen=True)
class Physical:
    source: str
    sha256: str
    name: str
    slots: tuple  # loaded slot numbers, ascending
    slot_names: tuple  # one per slot
    extract: float | None  # m, side of the extracted square (None: the whole slot)
    frame: FrameTargets
    colorchecker: ColorChecker
    spectralon: Spectralon
    target: CirclesTarget
    led_spectrum: str
    camera: CameraDatasheet
    texel_spacing: float  # m
    camera_sensitivities: CameraSensitivities | None = None  # the twin's spectral colour (None: not given)

    def to_dict(self) -> dict:
        return {"source": self.source, "sha256": self.sha256, "name": self.name}


def _parse(data, source: str, check_names: bool = True, base: Path | None = None) -> dict:
    if check_names:
        import colour

        references, illuminants = tuple(colour.SDS_COLOURCHECKERS), colour.SDS_ILLUMINANTS
    top = _Reader(data, "", source)
    top.check_keys({"name", "holder", "frame", "colorchecker", "spectralon", "target", "led", "camera_datasheet",
                    "camera_sensitivities", "processing"})
    h = top.sub("holder")
    h.check_keys({"slots", "extract_mm"})
    sl = h.get("slots", None)
    if not isinstance(sl, list) or not 1 <= len(sl) <= 4:
        h.fail("slots", f"expected a list of 1 to 4 slots, got {sl!r}")
    slots, names = [], []
    for i, s in enumerate(sl):
        r = _Reader(s, f"holder.slots[{i}]", source)
        r.check_keys({"slot", "name"})
        slots.append(r.int("slot", lo=0, hi=3))
        names.append(r.str("name", default=f"slot {slots[-1]}"))
    if len(set(slots)) != len(slots) or slots != sorted(slots):
        h.fail("slots", f"slot numbers must be distinct and ascending, got {slots}")
    extract = None if h.get("extract_mm", None) is None else h.num("extract_mm", MM, positive=True)
    f = top.sub("frame")
    f.check_keys({"lip_mm", "targets"})
    ft = f.sub("targets")
    ft.check_keys({"distance_mm", "offsets_mm", "semi_axes_mm", "rgb"})
    frame = FrameTargets(f.num("lip_mm", MM, nonneg=True), ft.num("distance_mm", MM, positive=True),
                         ft.nums("offsets_mm", 3, MM), ft.nums("semi_axes_mm", 2, MM, lo=0.01),
                         ft.nums("rgb", 3, lo=0, hi=1))
    cc = top.sub("colorchecker")
    cc.check_keys({"reference", "patch_mm", "pitch_mm"})
    ccs = ColorChecker(cc.str("reference", choices=references if check_names else None),
                       cc.num("patch_mm", MM, positive=True), cc.num("pitch_mm", MM, positive=True))
    if ccs.pitch <= ccs.patch:
        cc.fail("pitch_mm", "must exceed patch_mm")
    sp = top.sub("spectralon")
    sp.check_keys({"albedo", "size_mm"})
    spec = Spectralon(sp.num("albedo", lo=0, hi=1), sp.num("size_mm", MM, positive=True))
    t = top.sub("target")
    t.check_keys({"pattern", "spacing_mm", "diameter_mm", "margin_mm", "distance_mm"})
    pattern = t.get("pattern", None)
    if (not isinstance(pattern, list) or len(pattern) != 2
            or not all(isinstance(x, int) and not isinstance(x, bool) and x >= 2 for x in pattern)):
        t.fail("pattern", f"expected [points per row, rows], two integers >= 2, got {pattern!r}")
    spacing, diameter = t.num("spacing_mm", MM, positive=True), t.num("diameter_mm", MM, positive=True)
    if diameter >= spacing * math.sqrt(2):
        t.fail("diameter_mm", "circles overlap: must be below spacing_mm * sqrt(2)")
    d_range = t.nums("distance_mm", 2, MM, lo=100.0)
    if d_range[0] > d_range[1]:
        t.fail("distance_mm", "expected [near, far]")
    target = CirclesTarget(tuple(pattern), spacing, diameter, t.num("margin_mm", MM, positive=True), d_range)
    le = top.sub("led")
    le.check_keys({"spectrum"})
    spectrum = le.str("spectrum")
    if check_names and spectrum not in illuminants:
        le.fail("spectrum", f"unknown illuminant {spectrum!r} (colour.SDS_ILLUMINANTS, e.g. LED-B4, D65)")
    cd = top.sub("camera_datasheet")
    cd.check_keys({"saturation_e", "read_noise_e", "read_noise_floor_e", "base_iso"})
    cam = CameraDatasheet(cd.num("saturation_e", positive=True), cd.num("read_noise_e", positive=True),
                          cd.num("read_noise_floor_e", nonneg=True), cd.num("base_iso", positive=True))
    if cam.read_noise_floor_e > cam.read_noise_e:
        cd.fail("read_noise_floor_e", "must not exceed read_noise_e")
    cs = top.sub("camera_sensitivities", {"dataset": DEFAULT_CAMERA_SENSITIVITIES})
    cs.check_keys({"dataset", "csv"})
    if ("dataset" in cs.data) == ("csv" in cs.data):
        cs.fail("", "give exactly one of dataset (a colour.MSDS_CAMERA_SENSITIVITIES name) or csv (a file)")
    if "csv" in cs.data:
        rel = cs.str("csv")
        path = (Path(base) if base is not None else Path(".")) / rel
        wl, rgb = read_sensitivities_csv(path, f"{source}: camera_sensitivities.csv")
        sens = CameraSensitivities(str(path.resolve()), None, str(path.resolve()), tuple(wl.tolist()),
                                   tuple(map(tuple, rgb.tolist())))
    else:
        name = cs.str("dataset")
        if check_names:
            import colour

            if name not in colour.MSDS_CAMERA_SENSITIVITIES:
                cs.fail("dataset", f"unknown camera {name!r} (colour.MSDS_CAMERA_SENSITIVITIES: "
                                   f"{', '.join(colour.MSDS_CAMERA_SENSITIVITIES)})")
        sens = CameraSensitivities(f"dataset: {name}", name, None)
    pr = top.sub("processing")
    pr.check_keys({"texel_spacing_mm"})
    return dict(camera_sensitivities=sens, name=top.str("name", default=Path(source).stem), slots=tuple(slots), slot_names=tuple(names),
                extract=extract, frame=frame, colorchecker=ccs, spectralon=spec, target=target, led_spectrum=spectrum,
                camera=cam, texel_spacing=pr.num("texel_spacing_mm", MM, positive=True))


def read_physical_yaml(path) -> tuple:
    """(bytes, parsed YAML) of a physical description; PhysicalError naming the file."""
    return read_yaml(path, "the physical description", PhysicalError)


def load_physical(path=DEFAULT_PHYSICAL, check_names: bool = True) -> Physical:
    """Load and validate a physical description (module docstring); ``check_names=False`` leaves
    the ColorChecker reference and the LED spectrum names unchecked against colour's datasets
    (for readers that use neither: the planner)."""
    text, data = read_physical_yaml(path)
    return Physical(source=str(Path(path).resolve()), sha256=hashlib.sha256(text).hexdigest(),
                    **_parse(data, Path(path).name, check_names, Path(path).resolve().parent))


def extract_offset(n: int, side: float, extract: float | None) -> int:
    """Texels cut from each edge of an n-texel slot of ``side`` metres to leave the centred
    extract of side ``extract`` (rounded to whole texels of n's parity); 0 without an extract."""
    if extract is None:
        return 0
    if extract > side * (1 + 1e-9):
        raise PhysicalError(f"extract_mm: {extract / MM:g} mm is larger than the {side / MM:g} mm sample slot")
    return min(int(round((n - extract / (side / n)) / 2)), (n - 1) // 2)


def slot_centre(rig, slot: int) -> np.ndarray:
    """(x, y) m of a sample slot's centre: the quadrants of the holder aperture (0 (-x,-y), 1 (+x,-y),
    2 (-x,+y), 3 (+x,+y)); the same rule as twin.simulator.scene.slot_placement and
    pipeline.grid.holder_grid."""
    a = rig.geometry.holder.aperture
    return np.array([(-1 if slot % 2 == 0 else 1) * a / 4, (-1 if slot < 2 else 1) * a / 4])


def light_ray_spread(rig, physical) -> dict:
    """The LED's ray spread over the loaded samples, from the layout alone (the light arm's
    distance d, the holder's slots and extract): the largest angle, with the LED overhead at d
    (where it is largest), between the ray to an extracted square's corner and the ray to
    ``extract_deg`` the square's own centre (the thesis's definition, 3.1.1: "the maximum angular
    deviation between the rays hitting the corners of the extracted squares and the center",
    2.14 deg: atan(20 sqrt 2 mm / 757 mm)) or ``holder_deg`` the holder's centre (the
    configuration's binned light direction in the manifest: 4.8 deg at the far corner of a
    quadrant's 40 mm square). Degrees; the whole slot when the description has no extract."""
    d = rig.arms["light"].distance
    side = physical.extract if physical.extract is not None else rig.geometry.holder.aperture / 2
    L = np.array([0.0, 0.0, d])
    offs = np.array([[sx, sy] for sx in (-0.5, 0.5) for sy in (-0.5, 0.5)]) * side

    def angle(p, q):
        u, v = L - np.append(p, 0.0), L - np.append(q, 0.0)
        return math.degrees(math.acos(min(1.0, float(u @ v / np.linalg.norm(u) / np.linalg.norm(v)))))

    ext = hol = 0.0
    for slot in physical.slots:
        c = slot_centre(rig, slot)
        for o in offs:
            ext = max(ext, angle(c + o, c))
            hol = max(hol, angle(c + o, np.zeros(2)))
    return {"extract_deg": ext, "holder_deg": hol, "light_distance_m": d, "extract_m": side}


def slot_placement(rig, slot: int):
    """(centre (x, y), side) in metres of a sample slot: quadrants of the holder aperture."""
    a = rig.geometry.holder.aperture
    return np.array([(-1 if slot % 2 == 0 else 1) * a / 4, (-1 if slot < 2 else 1) * a / 4]), a / 2


def extract_slices(rig, slot: int, n: int, extract: float | None) -> tuple:
    """(row slice, column slice) on slot ``slot``'s n x n texel grid of the square the pipeline
    extracts from it: centred, of side ``extract`` (m) rounded to whole texels of n's parity
    (``extract_offset``); the whole grid when ``extract`` is None."""
    o = extract_offset(n, slot_placement(rig, slot)[1], extract)
    return slice(o, n - o), slice(o, n - o)


def physical_beside_or_default(rig) -> Path:
    """The physical description beside a rig description, else the default one (the planner's
    predictions need its texel spacing and target distance, not a rig-specific file)."""
    p = Path(rig.source).resolve().parent / "physical.yaml"
    return p if p.is_file() else DEFAULT_PHYSICAL


def physical_for_rig(rig) -> Path:
    """The physical description beside a rig description (rig_models/<rig>/physical.yaml)."""
    p = Path(rig.source).resolve().parent / "physical.yaml"
    if not p.is_file():
        raise PhysicalError(f"{p}: no physical description beside {rig.source} (pass --physical FILE)")
    return p
