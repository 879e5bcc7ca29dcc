"""Rig description: load and validate ``rig.yaml`` into SI-unit dataclasses.

Every error names the file and the dotted field (``rig.yaml: joints.camera_rail.vel_deg_s: missing``).
Units in YAML field names (``_mm``, ``_deg``, ``_deg_s``...) are converted here, once; the rest of
the code works in metres, radians and seconds.
"""
from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from twin.errors import RigTwinError
from twin.yamlread import YamlReader, read_yaml

JOINT_NAMES = ("camera_rail", "camera_incl", "light_rail", "light_incl")
ARM_NAMES = ("camera", "light")
DEFAULT_RIG = Path(__file__).resolve().parents[2] / "rig_models" / "ucl_gonio" / "rig.yaml"


class RigError(RigTwinError):
    """A rig description is missing a field or holds a bad value."""


class _Reader(YamlReader):
    error = RigError


MM, DEG = 1e-3, math.pi / 180.0


@dataclass(frozen=True)
class JointSpec:
    name: str
    lower: float  # rad
    upper: float  # rad
    vel: float  # rad/s
    acc: float  # rad/s^2
    jerk: float  # rad/s^3
    home: float  # rad


@dataclass(frozen=True)
class Boom:
    radius_offset: float  # m, boom arc radius minus instrument distance
    span: float  # rad, arc trailing the instrument towards the rail
    thickness: float  # m


@dataclass(frozen=True)
class CameraBody:
    lens_length: float
    lens_diameter: float
    body_size: tuple  # depth (radial), width, height, m


@dataclass(frozen=True)
class LightBody:
    length: float
    diameter: float


@dataclass(frozen=True)
class Arm:
    name: str
    distance: float  # m, instrument reference point to sample centre
    boom: Boom
    body: object  # CameraBody | LightBody


@dataclass(frozen=True)
class Holder:
    aperture: float
    frame_outer: float
    frame_thickness: float
    n_samples: int
    region: float
    region_texels: int


@dataclass(frozen=True)
class Carriage:
    length: float
    width: float
    height: float


@dataclass(frozen=True)
class Geometry:
    min_elevation: float
    min_camera_light_arc: float
    rail_radius: float
    rail_height: float
    platform_radius: float
    platform_thickness: float
    holder: Holder
    carriage: Carriage
    safety_margin: float
    clearance_probe: float


@dataclass(frozen=True)
class CameraSpec:
    model: str
    width_px: int
    height_px: int
    sensor: tuple  # m
    pixel_pitch: float  # m
    bit_depth: int
    cfa: str
    white_level: int
    black_level: int
    focal_length: float  # m
    f_number: float
    footprint: float  # m per pixel, frontal
    raw_file_bytes: int
    download_s: float
    shot_overhead_s: float
    vignetting_corner: float
    distortion_ptlens: tuple


@dataclass(frozen=True)
class LightSpec:
    model: str
    flat_field_tolerance: float
    max_ray_spread: float  # rad


@dataclass(frozen=True)
class Calibration:
    modeling_views: int
    colorchecker_stack: bool
    spectralon_stack: bool
    target_views: int
    target_view_s: float
    photon_transfer: bool = False  # flat and dark pairs for the noise model (pipeline.hdr.estimate_noise)


@dataclass(frozen=True)
class Protocol:
    modeling_exposure_s: float
    exposure_stack_s: tuple
    dark_stack: bool
    calibration: Calibration
    budget_hours: float


@dataclass(frozen=True)
class ServoSpec:
    joint: str
    id: int
    model: str
    gear_ratio: float  # motor angle / joint angle
    zero_offset_ticks: int
    direction: int  # +1 or -1


@dataclass(frozen=True)
class BusSpec:
    port: str
    baud_rate: int
    protocol: float
    cycle_s: float
    servos: tuple  # ServoSpec in JOINT_NAMES order


@dataclass(frozen=True)
class Rig:
    name: str
    source: Path
    sha256: str
    geometry: Geometry
    arms: dict  # name -> Arm
    joints: tuple  # JointSpec in JOINT_NAMES order
    camera: CameraSpec
    light: LightSpec
    settle_s: float
    light_switch_s: float
    protocol: Protocol
    bus: BusSpec
    raw: dict = field(repr=False, compare=False)

    def per_joint(self, attr: str) -> np.ndarray:
        """(4,) array of one field of the joints, in JOINT_NAMES order."""
        return np.array([getattr(j, attr) for j in self.joints])

    lower = property(lambda self: self.per_joint("lower"), doc="(4,) lower joint limits (rad)")
    upper = property(lambda self: self.per_joint("upper"), doc="(4,) upper joint limits (rad)")
    vel = property(lambda self: self.per_joint("vel"), doc="(4,) velocity limits (rad/s)")
    acc = property(lambda self: self.per_joint("acc"), doc="(4,) acceleration limits (rad/s^2)")
    jerk = property(lambda self: self.per_joint("jerk"), doc="(4,) jerk limits (rad/s^3)")
    home = property(lambda self: self.per_joint("home"), doc="(4,) home pose (rad)")

    @property
    def min_carriage_gap(self) -> float:
        """Smallest rail angle between the two carriage centres (rad) that keeps the carriage boxes
        a safety margin apart: their facing inner corners sit at radius rho = hypot(R - W/2, L/2),
        atan(L/2 / (R - W/2)) from each centre, and must be a chord of the margin apart.
        0.1 mm is added to the margin for the distance solver's tolerance."""
        g = self.geometry
        c = g.carriage
        inner = g.rail_radius - c.width / 2
        rho = math.hypot(inner, c.length / 2)
        return 2 * math.atan2(c.length / 2, inner) + 2 * math.asin((g.safety_margin + 1e-4) / (2 * rho))


def _parse(data, source: str) -> dict:
    top = _Reader(data, "", source)
    r = {}
    r["name"] = top.str("name")

    g = top.sub("geometry")
    h, c = g.sub("holder"), g.sub("carriage")
    geometry = Geometry(
        min_elevation=g.num("min_elevation_deg", DEG, nonneg=True),
        min_camera_light_arc=g.num("min_camera_light_arc_deg", DEG, nonneg=True),
        rail_radius=g.num("rail_radius_mm", MM, positive=True),
        rail_height=g.num("rail_height_mm", MM),
        platform_radius=g.num("platform_radius_mm", MM, positive=True),
        platform_thickness=g.num("platform_thickness_mm", MM, positive=True),
        holder=Holder(
            aperture=h.num("aperture_mm", MM, positive=True),
            frame_outer=h.num("frame_outer_mm", MM, positive=True),
            frame_thickness=h.num("frame_thickness_mm", MM, positive=True),
            n_samples=h.int("n_samples", minimum=1),
            region=h.num("region_mm", MM, positive=True),
            region_texels=h.int("region_texels", minimum=1),
        ),
        carriage=Carriage(
            c.num("length_mm", MM, positive=True), c.num("width_mm", MM, positive=True),
            c.num("height_mm", MM, positive=True),
        ),
        safety_margin=g.num("safety_margin_mm", MM, positive=True),
        clearance_probe=g.num("clearance_probe_mm", MM, positive=True),
    )
    if geometry.holder.frame_outer <= geometry.holder.aperture:
        h.fail("frame_outer_mm", "must exceed aperture_mm")
    if geometry.clearance_probe <= geometry.safety_margin:
        g.fail("clearance_probe_mm", "must exceed safety_margin_mm")
    cam_d = g.num("camera_distance_mm", MM, positive=True)
    light_d = g.num("light_distance_mm", MM, positive=True)

    a = top.sub("arms")
    arms = {}
    for name in ARM_NAMES:
        ar = a.sub(name)
        b, bd = ar.sub("boom"), ar.sub("body")
        if name == "camera":
            body = CameraBody(bd.num("lens_length_mm", MM, positive=True),
                              bd.num("lens_diameter_mm", MM, positive=True),
                              bd.nums("body_size_mm", 3, MM, positive=True))
        else:
            body = LightBody(bd.num("length_mm", MM, positive=True),
                             bd.num("diameter_mm", MM, positive=True))
        arms[name] = Arm(name, ar.num("distance_mm", MM, positive=True),
                         Boom(b.num("radius_offset_mm", MM, positive=True),
                              b.num("span_deg", DEG, positive=True),
                              b.num("thickness_mm", MM, positive=True)), body)
    if abs(arms["camera"].distance - cam_d) > 1e-9:
        a.fail("camera.distance_mm", "disagrees with geometry.camera_distance_mm")
    if abs(arms["light"].distance - light_d) > 1e-9:
        a.fail("light.distance_mm", "disagrees with geometry.light_distance_mm")
    if geometry.rail_radius <= max(cam_d, light_d) + 0.1:
        g.fail("rail_radius_mm", "must exceed both instrument distances by 100 mm")

    j = top.sub("joints")
    extra = set(j.data) - set(JOINT_NAMES)
    if extra:
        j.fail(sorted(extra)[0], f"unknown joint (expected {', '.join(JOINT_NAMES)})")
    joints = []
    for name in JOINT_NAMES:
        jr = j.sub(name)
        spec = JointSpec(name, jr.num("min_deg", DEG), jr.num("max_deg", DEG),
                         jr.num("vel_deg_s", DEG, positive=True), jr.num("acc_deg_s2", DEG, positive=True),
                         jr.num("jerk_deg_s3", DEG, positive=True), jr.num("home_deg", DEG))
        if spec.lower >= spec.upper:
            jr.fail("max_deg", "must exceed min_deg")
        if not spec.lower <= spec.home <= spec.upper:
            jr.fail("home_deg", "must lie within [min_deg, max_deg]")
        if name.endswith("_incl") and (spec.lower < 0 or spec.upper > math.pi):
            jr.fail("min_deg", "inclination limits must lie within [0, 180] deg")
        joints.append(spec)

    cr = top.sub("camera")
    camera = CameraSpec(
        model=cr.str("model"), width_px=cr.int("width_px", minimum=1), height_px=cr.int("height_px", minimum=1),
        sensor=cr.nums("sensor_mm", 2, MM, positive=True), pixel_pitch=cr.num("pixel_pitch_um", 1e-6, positive=True),
        bit_depth=cr.int("bit_depth", minimum=8), cfa=cr.str("cfa"), white_level=cr.int("white_level", minimum=1),
        black_level=cr.int("black_level", minimum=0), focal_length=cr.num("focal_length_mm", MM, positive=True),
        f_number=cr.num("f_number", positive=True), footprint=cr.num("footprint_um", 1e-6, positive=True),
        raw_file_bytes=int(round(cr.num("raw_file_mb", 1e6, positive=True))),
        download_s=cr.num("download_s", nonneg=True), shot_overhead_s=cr.num("shot_overhead_s", nonneg=True),
        vignetting_corner=cr.num("vignetting_corner", nonneg=True),
        distortion_ptlens=cr.nums("distortion_ptlens", 3),
    )
    if camera.cfa not in ("RGGB", "BGGR", "GRBG", "GBRG"):
        cr.fail("cfa", f"unknown CFA pattern {camera.cfa!r}")
    if camera.black_level >= camera.white_level:
        cr.fail("black_level", "must be below white_level")

    lr = top.sub("light")
    light = LightSpec(lr.str("model"), lr.num("flat_field_tolerance", nonneg=True),
                      lr.num("max_ray_spread_deg", DEG, nonneg=True))

    t = top.sub("timing")
    p = top.sub("protocol")
    cal = p.sub("calibration")
    protocol = Protocol(
        modeling_exposure_s=p.num("modeling_exposure_s", positive=True),
        exposure_stack_s=p.nums("exposure_stack_s", None, positive=True),
        dark_stack=p.bool("dark_stack"),
        calibration=Calibration(cal.int("modeling_views", minimum=0), cal.bool("colorchecker_stack"),
                                cal.bool("spectralon_stack"), cal.int("target_views", minimum=0),
                                cal.num("target_view_s", nonneg=True), cal.bool("photon_transfer", default=False)),
        budget_hours=p.num("budget_hours", positive=True),
    )
    if len(protocol.exposure_stack_s) > 10:
        p.fail("exposure_stack_s", "at most 10 shots per stack (thesis 3.1.2)")

    br = top.sub("bus")
    sr = br.sub("servos")
    servos = []
    for name in JOINT_NAMES:
        s = sr.sub(name)
        d = s.int("direction")
        if d not in (1, -1):
            s.fail("direction", f"must be 1 or -1, got {d}")
        servos.append(ServoSpec(name, s.int("id", minimum=0), s.str("model"),
                                s.num("gear_ratio", positive=True), s.int("zero_offset_ticks"), d))
    ids = [s.id for s in servos]
    if len(set(ids)) != len(ids):
        sr.fail("", f"servo ids must be distinct, got {ids}")
    if max(ids) > 252:
        sr.fail("", "servo ids must be <= 252 (Protocol 2.0)")
    bus = BusSpec(br.str("port"), br.int("baud_rate", minimum=1), br.num("protocol", positive=True),
                  br.num("cycle_s", positive=True), tuple(servos))

    r.update(geometry=geometry, arms=arms, joints=tuple(joints), camera=camera, light=light,
             settle_s=t.num("settle_s", nonneg=True), light_switch_s=t.num("light_switch_s", nonneg=True),
             protocol=protocol, bus=bus)
    return r


def load_rig(path: str | Path = DEFAULT_RIG) -> Rig:
    """Load and validate a rig YAML file; raises RigError naming the file and field."""
    path = Path(path)
    text, data = read_yaml(path, "rig description", RigError)
    fields = _parse(data, str(path))
    return Rig(source=path, sha256=hashlib.sha256(text).hexdigest(), raw=data, **fields)
