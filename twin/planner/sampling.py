"""Angular sampling patterns: which view and light directions a capture visits.

A pattern yields view directions and, per view, light directions (unit vectors pointing away
from the surface, docs/conventions.md). ``make_pattern(name, ...)`` is the one front function;
each generator is registered in ``PATTERNS``.
"""
from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from twin.errors import RigTwinError
from twin.planner.kinematics import check_directions, direction_from_angles

GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))  # rad, 137.5 deg

# Ring layouts of the public databases (polar angle theta from the zenith, count per ring).
UBO2014_RINGS = ((0, 1), (11, 6), (23.5, 12), (30, 12), (37.5, 12), (45, 18), (52.5, 18), (60, 24), (67.5, 24), (75, 24))
UTIA_RINGS = ((0, 1), (15, 6), (30, 12), (45, 18), (60, 20), (75, 24))


@dataclass
class Pattern:
    """Directions of a capture, before any reachability or occlusion filtering."""

    name: str
    views: np.ndarray  # (n_views, 3)
    lights: list  # per view: (n_lights_i, 3)
    assumptions: list = field(default_factory=list)  # one line each, for the report

    @property
    def n_views(self) -> int:
        return len(self.views)

    @property
    def n_lights(self) -> int:
        """Number of distinct light directions over all views."""
        allx = np.concatenate(self.lights) if self.lights else np.zeros((0, 3))
        return len(np.unique(np.round(allx, 9), axis=0))


def fibonacci_hemisphere(n: int, azimuth_offset: float = 0.0) -> np.ndarray:
    """n spherical-Fibonacci points on the upper hemisphere [MBR+13]: z_i = 1 - (i + 1/2) / n
    (equal area), azimuth i * golden angle + offset. Returns (n, 3)."""
    if n < 1:
        raise RigTwinError(f"fibonacci pattern: number of points must be >= 1, got {n}")
    i = np.arange(n)
    z = 1.0 - (i + 0.5) / n
    return direction_from_angles(i * GOLDEN_ANGLE + azimuth_offset, np.arcsin(z))


def disk_grid_hemisphere(n_across: int, lift: str = "equal_area") -> np.ndarray:
    """A square grid of n_across x n_across points over [-1, 1]^2, the ones inside the unit disk
    lifted to the hemisphere (thesis Fig. 3.5a). ``equal_area``: disk radius r -> z = 1 - r^2
    (Lambert), ``orthographic``: z = sqrt(1 - r^2)."""
    if n_across < 1:
        raise RigTwinError(f"grid pattern: points across must be >= 1, got {n_across}")
    c = (np.arange(n_across) + 0.5) / n_across * 2.0 - 1.0
    x, y = (a.ravel() for a in np.meshgrid(c, c))
    r2 = x * x + y * y
    keep = r2 < 1.0
    x, y, r2 = x[keep], y[keep], r2[keep]
    if lift == "equal_area":
        z = 1.0 - r2
        s = np.sqrt(np.maximum(1.0 - z * z, 0.0)) / np.sqrt(np.maximum(r2, 1e-300))
        d = np.column_stack([x * s, y * s, z])
    elif lift == "orthographic":
        d = np.column_stack([x, y, np.sqrt(1.0 - r2)])
    else:
        raise RigTwinError(f"grid pattern: unknown lift {lift!r} (expected equal_area or orthographic)")
    d[r2 == 0] = (0.0, 0.0, 1.0)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def ring_directions(rings) -> np.ndarray:
    """Rings of (theta_deg from the zenith, count), evenly spaced in azimuth from +x."""
    out = []
    for theta_deg, count in rings:
        az = np.arange(count) * (2 * math.pi / count)
        out.append(direction_from_angles(az, np.full(count, math.radians(90.0 - theta_deg))))
    return np.concatenate(out)


def backscatter_ring(view: np.ndarray, arc: float, n: int = 4) -> np.ndarray:
    """n light directions at angle ``arc`` around the back-scattering direction of ``view``,
    starting towards the zenith (for the zenith view: towards +x)."""
    v = view / np.linalg.norm(view)
    up = np.array([0.0, 0.0, 1.0]) - v[2] * v
    if np.linalg.norm(up) < 1e-9:
        up = np.array([1.0, 0.0, 0.0])
    e1 = up / np.linalg.norm(up)
    e2 = np.cross(v, e1)
    ang = np.arange(n) * (2 * math.pi / n)
    return (math.cos(arc) * v[None, :] + math.sin(arc) * (np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2))


def farthest_point_order(points, n: int, start: int = 0) -> list:
    """Indices of n of ``points`` (m, d), ``start`` first, each next one the farthest (Euclidean;
    for unit vectors the same order as by angle) from those chosen: an even cover."""
    x = np.asarray(points, float)
    chosen = [int(start)]
    d2 = np.sum((x - x[start]) ** 2, 1)
    while len(chosen) < n:
        j = int(np.argmax(d2))
        chosen.append(j)
        d2 = np.minimum(d2, np.sum((x - x[j]) ** 2, 1))
    return chosen


def _fibonacci(n_views=40, n_lights=None, light_azimuth_offset_deg=0.0, **_):
    views = fibonacci_hemisphere(n_views)
    lights = fibonacci_hemisphere(n_lights or n_views, math.radians(light_azimuth_offset_deg))
    return Pattern("fibonacci", views, [lights] * len(views),
                   [f"{n_views} Fibonacci view points and {n_lights or n_views} light points on the hemisphere"])


def _thesis(n_views=40, n_lights=None, light_azimuth_offset_deg=90.0, backscatter_arc_deg=6.0, **_):
    """Thesis 3.1.2: 40 Fibonacci points (37 above 5 deg); lights: the same kind of pattern plus
    4 directions around each view's back-scattering direction."""
    views = fibonacci_hemisphere(n_views)
    base = fibonacci_hemisphere(n_lights or n_views, math.radians(light_azimuth_offset_deg))
    arc = math.radians(backscatter_arc_deg)
    lights = [np.concatenate([base, backscatter_ring(v, arc)]) for v in views]
    return Pattern("thesis", views, lights, [
        f"views: {n_views} Fibonacci points on the hemisphere (thesis: 40, 37 left above 5 deg)",
        f"lights: {n_lights or n_views} Fibonacci points rotated {light_azimuth_offset_deg:g} deg in azimuth "
        "against the views (assumption: the thesis does not say how its light points differ; "
        "unrotated points coincide with every view and lose one light per view)",
        f"plus 4 lights {backscatter_arc_deg:g} deg around each view's back-scattering direction "
        "(assumption: 1 deg beyond the 5 deg occlusion cone; thesis: 'as close as allowed')",
    ])


def _grid(n_views=None, grid_n=8, grid_lift="equal_area", light_grid_n=None, light_azimuth_offset_deg=0.0, **_):
    """Disk grids for views and lights; ``light_azimuth_offset_deg`` rotates the light grid about
    the zenith. Unrotated, the light grid is the view grid, which is point-symmetric: every
    view's mirror direction is a sampled light (docs/experiments/sampling_study.md)."""
    views = disk_grid_hemisphere(grid_n, grid_lift)
    lights = disk_grid_hemisphere(light_grid_n or grid_n, grid_lift)
    a = math.radians(light_azimuth_offset_deg)
    if a:
        lights = np.column_stack([math.cos(a) * lights[:, 0] - math.sin(a) * lights[:, 1],
                                  math.sin(a) * lights[:, 0] + math.cos(a) * lights[:, 1], lights[:, 2]])
    return Pattern("grid", views, [lights] * len(views),
                   [f"{grid_n}x{grid_n} disk grid ({grid_lift} lift) for views, "
                    f"{light_grid_n or grid_n}x{light_grid_n or grid_n} for lights"
                    + (f" rotated {light_azimuth_offset_deg:g} deg in azimuth" if a else "")])


def _ubo2014(**_):
    d = ring_directions(UBO2014_RINGS)
    return Pattern("ubo2014", d, [d] * len(d), ["UBO2014 rings: 151 directions for view and light"])


def _utia(**_):
    d = ring_directions(UTIA_RINGS)
    return Pattern("utia", d, [d] * len(d), ["UTIA rings: 81 directions for view and light"])


def read_directions(path) -> dict:
    """Directions from a user file: CSV with a header naming either x,y,z or az_deg,el_deg, and an
    optional column ``kind`` (view / light); or JSON {"views": [...], "lights": [...]} whose rows are
    [x, y, z] or {"az_deg":..,"el_deg":..}. Without kinds, the same directions serve both.
    Every row must be finite and not below the horizon; errors name the file and row."""
    path = Path(path)
    if not path.is_file():
        raise RigTwinError(f"{path}: directions file not found")
    rows = []  # (kind, vec, where)
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise RigTwinError(f"{path}: not valid JSON ({e})") from None
        groups = data if isinstance(data, dict) else {"both": data}
        for kind, items in groups.items():
            if kind not in ("views", "lights", "both") or not isinstance(items, list):
                raise RigTwinError(f"{path}: expected keys 'views' and 'lights' holding lists, got {kind!r}")
            for i, it in enumerate(items):
                rows.append((kind.rstrip("s"), _row_vector(it, f"{path}: {kind}[{i}]"), f"{kind}[{i}]"))
    else:
        with path.open(newline="") as f:
            reader = csv.DictReader(f)
            cols = set(reader.fieldnames or [])
            for n, rec in enumerate(reader, start=2):
                where = f"line {n}"
                if {"x", "y", "z"} <= cols:
                    it = [rec["x"], rec["y"], rec["z"]]
                elif {"az_deg", "el_deg"} <= cols:
                    it = {"az_deg": rec["az_deg"], "el_deg": rec["el_deg"]}
                else:
                    raise RigTwinError(f"{path}: header must name x,y,z or az_deg,el_deg (got {sorted(cols)})")
                rows.append(((rec.get("kind") or "both").strip().lower(), _row_vector(it, f"{path}: {where}"), where))
    out = {"view": [], "light": []}
    for kind, vec, where in rows:
        if kind not in ("view", "light", "both"):
            raise RigTwinError(f"{path}: {where}: kind must be view or light, got {kind!r}")
        if vec[2] < 0:
            raise RigTwinError(f"{path}: {where}: direction {vec.round(4).tolist()} is below the horizon")
        for k in (("view", "light") if kind == "both" else (kind,)):
            out[k].append(vec)
    if not out["view"] or not out["light"]:
        raise RigTwinError(f"{path}: needs at least one view and one light direction")
    return {k: np.array(v) for k, v in out.items()}


def _row_vector(it, where) -> np.ndarray:
    try:
        if isinstance(it, dict):
            az, el = float(it["az_deg"]), float(it["el_deg"])
            if not (math.isfinite(az) and math.isfinite(el)):
                raise RigTwinError(f"{where}: NaN or infinite angle")
            if not 0 <= el <= 90:  # refused, not wrapped: 400 is a typo, not 40
                raise RigTwinError(f"{where}: el_deg {el:g} outside [0, 90]")
            if not -360 <= az <= 360:
                raise RigTwinError(f"{where}: az_deg {az:g} outside [-360, 360]")
            return direction_from_angles(math.radians(az), math.radians(el))
        vec = np.array([float(x) for x in it])
    except (KeyError, TypeError, ValueError):
        raise RigTwinError(f"{where}: expected [x, y, z] or az_deg/el_deg numbers, got {it!r}") from None
    if vec.shape != (3,):
        raise RigTwinError(f"{where}: expected 3 components, got {len(vec)}")
    if not np.all(np.isfinite(vec)):
        raise RigTwinError(f"{where}: NaN or infinite component in {it!r}")
    if np.linalg.norm(vec) < 1e-12:
        raise RigTwinError(f"{where}: zero vector")
    return check_directions(vec)


def _file(directions=None, **_):
    if directions is None:
        raise RigTwinError("pattern 'file' needs --directions FILE")
    d = read_directions(directions)
    return Pattern("file", d["view"], [d["light"]] * len(d["view"]), [f"directions from {directions}"])


PATTERNS = {"thesis": _thesis, "fibonacci": _fibonacci, "grid": _grid, "ubo2014": _ubo2014, "utia": _utia, "file": _file}


def make_pattern(name: str, **options) -> Pattern:
    """Build the named pattern; options: n_views, n_lights, grid_n, directions, ... (None = default)."""
    if name not in PATTERNS:
        raise RigTwinError(f"unknown pattern {name!r} (expected one of: {', '.join(PATTERNS)})")
    return PATTERNS[name](**{k: v for k, v in options.items() if v is not None})
