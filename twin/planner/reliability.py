"""Which view elevations a capture will register to half a texel, predicted before rendering.

A texel's rectified position is wrong by about its height error times 1 / tan(view elevation)
(the texture is sampled at the wrong 3D point, seen along the view ray). The pipeline's height
error grows with the sample's relief (the stereo recovers part of a deep relief and gives a
shallow one the plane, which the photometric refinement recovers in part on a matte sample and not
on a glossy one), so the lowest elevation at which a sample still registers to
``REGISTRATION_BOUND_TEXEL`` follows from its expected relief alone:

    height_err  = f * relief_rms, f = HEIGHT_ERROR_FRACTION when relief_rms > RELIEF_KEPT_TEXEL
                  (the stereo keeps it), else SHALLOW_ERROR_FRACTION (the stereo's plane, refined
                  by the textures' shading) -- for a design the process stage can refine
                  (``Design``). Where it cannot, the sample takes another path (``height_path``)
                  with its own f (PATH_CONSTANT); a shallow sample without the photometric
                  refinement keeps the stereo's plane, height_err = relief_rms exactly. A shallow
                  sample is refined only as far as its normals pass the gloss gate (the process
                  stage's normal weight w, 0 for a gloss the Lambertian fit cannot explain):
                  height_err = relief_rms (1 - w (1 - f)). Its gloss is not known before the
                  capture, so the plan gives both ends: w = 1 (matte, the prediction) and w = 0
                  (gated: the plane), unless a pilot of the passing configurations measured w
                  (``reliability_report(normal_weights=)``, `rigtwin plan --pilot`)
    registration(v) = sqrt(POSE_FLOOR_TEXEL^2 + (g F(v) height_err / tan e)^2) at a view v of
             elevation e: g = REGISTRATION_GAIN (REGISTRATION_GAIN_REFINED where both refinements
             worked on the relief, ``registration_gain``); F(v) the share of the height error in
             the texels v sees (evaluate registers only those). The error is taken where the relief
             is: proportional to each texel's height about the sample's mean, so F(v) =
             sqrt(mean over the texels v sees of (h - mean h)^2 / the same over all), computed on
             the sample's height map (``ReliefShape``: the twin scene's) with the pipeline's own
             visibility march (twin.visibility). A view that hides the grooves of a
             deep relief registers better than its elevation alone says, one along a corduroy's
             ridges hides nothing; without a map F = 1 (every view sees the whole sample: the
             higher, safer elevation)
    reliable_min_elevation = on a plan's views, ``reliable_min_elevation`` (the rule
             pipeline.evaluate measures with, kept here) of the predicted registrations (walking down from the highest view, the crossing before the
             first view over REGISTRATION_BOUND_TEXEL: what evaluate measures on the capture);
             for any azimuth, the same on the curve of F averaged over azimuths

The constants are measured against ``rigtwin evaluate``'s height RMS and
``reliable_min_elevation_deg`` on fourteen sessions of the default scene of different designs
(docs/experiments/geometry_holdout.md, benchmarks/geometry_holdout.py); that file reports each
session's figures as predicted by constants fitted without it (leave-one-session-out), with the
samples whose predictions miss by more than 5 deg.
The relief is a number the user gives per holder slot (RMS height about the sample's mean, mm; no
map, F = 1), or the twin's truth when planning with a scene (its height maps). Units: degrees and millimetres at the edges only.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from twin.errors import RigTwinError
from twin.planner.physical import extract_slices, slot_placement
from twin.visibility import MapGrid, visible_from

REGISTRATION_BOUND_TEXEL = 0.5   # the bound: half a texel
# Each height path's fraction of the relief, and the registration's gains and floor, fitted on the
# sixteen held-out geometry sessions of the default scene (docs/experiments/geometry_holdout.md:
# fibonacci, grid and thesis-subset designs of 20 to 44 configurations, at 1/4 and 1/8, processed
# blind with the defaults; benchmarks/geometry_holdout.py, "constants fitted on all 16 sessions";
# the range of the 16 leave-one-out folds in brackets). Every figure the file reports for a session
# is predicted by a fold fitted without it. Earlier, on two 1/4 sessions
# (docs/experiments/grazing_geometry.md): 0.36, 0.55 with a floor of 0.12, one gain 0.9, 0.05.
#   - 'refined' (kept by the stereo, both refinements: 1/4): the corduroy, 0.75 texel of relief,
#     0.266-0.289 texel of error on six sessions;
#   - 'shallow refined' (the stereo's plane, refined by the shading: 1/4, 5 or more configurations
#     passing) and 'shallow, low resolution': f from the samples the gate let through (normal weight
#     w >= 0.5: f = 1 - (1 - height_err / relief) / w); the glossy shantung is gated out (w <= 0.43)
#     on 12 of the 13 designs that could refine it and keeps its plane, 0.13 texel;
#   - 'photometric, low resolution' and 'shallow, low resolution' (1/8: the stereo's images have
#     0.65 px per texel, the multi-view refinement is skipped and the textures blur a texel): the
#     corduroy 0.350-0.460 texel on eight sessions (0.47-0.62 of its relief: no design covariate
#     tried, passing count or the lights' spread, predicts it better than the mean; with the
#     sample's map the plan forecasts it instead, LOWRES_FORECAST_GAIN below);
#   - 'stereo' (kept, neither refinement: fibonacci 6x6 and grid 3x3 at 1/8): 0.673, 0.671 texel;
#   - 'plane' (shallow, no photometric refinement): the relief itself, not fitted.
RELIEF_KEPT_TEXEL = 0.5          # the stereo keeps a relief above this (0.75 kept, 0.24 dropped: between)
HEIGHT_ERROR_FRACTION = 0.37     # of a kept relief, both refinements (fit 0.372 [0.369, 0.375])
SHALLOW_ERROR_FRACTION = 0.50    # of a relief the stereo drops, refined, normals let in (fit 0.505 [0.491, 0.514])
POSE_FLOOR_TEXEL = 0.021         # (fit 0.021 [0.016, 0.024])
STEREO_ERROR_FRACTION = 0.90     # kept, neither refinement (fit 0.900 [0.899, 0.901])
LOWRES_ERROR_FRACTION = 0.53     # kept, photometric under a pixel per texel, no map (fit 0.534 [0.522, 0.544])
LOWRES_SHALLOW_ERROR_FRACTION = 0.72  # shallow, photometric under a pixel per texel (fit 0.719 [0.692, 0.728])
# ... where the plan has the sample's height map (`rigtwin plan --scene`): the kept relief's error on the
# 'photometric, low resolution' path is this gain times pipeline.height_forecast.forecast_height_error,
# the process stage's own photometric steps on Lambertian textures of the map rectified at the plane
# (each view's parallax, the lights' shadows, the blur) from the design's passing configurations: the
# design, not the relief alone, sets it (the corduroy 0.350 / 0.348 texel on thesis24r_e8_s8's design
# rendered with two seeds, 0.460 on thesis30r_e8_s4's). The renders carry more (sheen, noise, the
# real resampling) than the forecast: the gain, fitted on the eight 1/8 sessions that refine it (fit 1.126
# [1.114, 1.140]; held out, their height predicted to 5.4 % RMS, -8 % to +11 %; the fraction's 10.2 %,
# -15 % to +16 %).
LOWRES_FORECAST_GAIN = 1.13
# kept, the multi-view refinement alone (no design of the set): its 1.31 px per texel measurement on
# the corduroy before the photometric refinement existed (pipeline.mvs_refine: 0.469 of 0.747 texel)
MULTIVIEW_ERROR_FRACTION = 0.63
HEIGHT_BOUND_TEXEL = 0.3         # issue 38's bound on a sample's height RMS: the plan warns above it
# The registration counts the texels a view sees (pipeline.evaluate); where a relief hides some,
# they are its deepest, which carry more than their share of the height error, and the view registers
# better (``ReliefShape.factors``). The gains are fitted on views below 60 deg, through the origin of
# registration on F(v) height_err / tan e (benchmarks/reliability_fit.py fit_registration). Fed each
# session's measured height error, the held-out gap of the reliable elevation over the 56 samples has
# an RMS of 0.88 deg, max 2.6 (1.33 and 5.8 with the model before, a step to a lower gain below the
# elevation where relief / tan e = 1 texel: it gave views along the corduroy's ridges, which hide
# nothing, the hidden views' gain); per view, the refined corduroy's registration follows it to 5.1 %
# RMS (log ratio; with F = 1 15.8 %, the step 7.2 %), the other samples' to 9.4 % (10.8 %, 9.6 %).
REGISTRATION_GAIN = 1.03         # (fit 1.030 [1.023, 1.033])
# ... where both refinements worked on a kept relief (the corduroy at 1/4): they recover what the views
# see, and the error left is where none does. 'multi-view' alone (no session) is taken as such.
REGISTRATION_GAIN_REFINED = 0.95  # (fit 0.952 [0.940, 0.965])
FULLY_REFINED_PATHS = ("refined", "multi-view")

# How far the reliable elevation predicted for a sample on each path lay from the measured one on the
# held-out sessions (benchmarks/geometry_holdout.py, "Held-out gap per height path", given the gloss
# gate's outcome): the 90th percentile, deg. Where no held-out sample took a path, None.
# 'photometric, low resolution' is the fraction's (a plan without the sample's map; third round, 14 sessions).
PREDICTION_SPREAD_DEG = {"refined": 2.4, "multi-view": None, "photometric, low resolution": 4.7, "stereo": 1.1,
                         "shallow refined": 2.0, "shallow, low resolution": 2.5, "plane": 0.6}
# ... on FORECAST_PATHS where the height forecast replaced the fraction (8 samples, max 3.6 deg)
PREDICTION_SPREAD_FORECAST_DEG = 2.8
# each path's constant (None: the plane, whose error is the relief itself)
PATH_CONSTANT = {"refined": "HEIGHT_ERROR_FRACTION", "multi-view": "MULTIVIEW_ERROR_FRACTION",
                 "photometric, low resolution": "LOWRES_ERROR_FRACTION", "stereo": "STEREO_ERROR_FRACTION",
                 "shallow refined": "SHALLOW_ERROR_FRACTION",
                 "shallow, low resolution": "LOWRES_SHALLOW_ERROR_FRACTION", "plane": None}
CONSTANT_NAMES = ("RELIEF_KEPT_TEXEL", "HEIGHT_ERROR_FRACTION", "MULTIVIEW_ERROR_FRACTION", "LOWRES_ERROR_FRACTION",
                  "STEREO_ERROR_FRACTION", "SHALLOW_ERROR_FRACTION", "LOWRES_SHALLOW_ERROR_FRACTION",
                  "REGISTRATION_GAIN", "REGISTRATION_GAIN_REFINED", "POSE_FLOOR_TEXEL", "LOWRES_FORECAST_GAIN")
FORECAST_PATHS = ("photometric, low resolution",)  # where a forecast (a height map) replaces the fraction


def constants() -> dict:
    """The model's constants by name (benchmarks/geometry_holdout.py fits its own and passes them
    to the ``*_with`` functions)."""
    g = globals()
    return {n: g[n] for n in CONSTANT_NAMES}


@dataclass(frozen=True)
class Design:
    """Which height refinements the process stage can run on a capture's design, known before
    the capture (pipeline.capture_design counts with the pipeline's own rules: the planner imports
    no pipeline). ``why_not``: one phrase per refinement the design cannot have."""
    photometric: bool = True   # enough configurations pass its rules and their lights span 3 dimensions
    multiview: bool = True     # the stereo's images have a pixel per texel or more (the multi-view refinement
    #                            runs, and the textures resolve the shading at a texel)
    why_not: tuple = ()
    photometric_shallow: bool = True  # and enough pass for a sample the stereo gives the plane (its gloss check)


FULL_DESIGN = Design()  # both refinements: what the constants above were fitted on


def height_path(relief_rms_texel: float, design: Design = FULL_DESIGN, relief_kept=RELIEF_KEPT_TEXEL) -> str:
    """What the process stage does to a sample of this relief (a key of PATH_CONSTANT): kept by
    the stereo (relief over ``relief_kept``) and 'refined' by both refinements, by the
    'multi-view' one alone, by the 'photometric, low resolution' one alone (under a pixel per
    texel), or by neither ('stereo'); the stereo's plane 'shallow refined' by the textures'
    shading, the same under a pixel per texel ('shallow, low resolution'), or left the 'plane'."""
    if relief_rms_texel > relief_kept:
        if design.photometric:
            return "refined" if design.multiview else "photometric, low resolution"
        return "multi-view" if design.multiview else "stereo"
    if design.photometric and design.photometric_shallow:
        return "shallow refined" if design.multiview else "shallow, low resolution"
    return "plane"


SHALLOW_PATHS = ("shallow refined", "shallow, low resolution")  # refined as far as the gloss gate lets them


def height_error_with(relief_rms_texel: float, design: Design, k: dict, normal_weight: float = 1.0,
                      forecast_texel: float | None = None) -> float | None:
    """The height error (texel RMS) with the constants ``k`` (names of CONSTANT_NAMES); None where
    the path's constant is None (a fit that saw no sample take it). ``normal_weight``: how far
    the gloss gate lets a shallow sample's normals in (1: matte, 0: gated, the plane; a relief
    the stereo kept is fused at full weight whatever its residual). ``forecast_texel``: the
    sample's pipeline.height_forecast figure on the design; on FORECAST_PATHS it replaces the
    path's fraction (LOWRES_FORECAST_GAIN times it)."""
    if not (math.isfinite(relief_rms_texel) and relief_rms_texel >= 0):
        raise RigTwinError(f"relief must be a finite number >= 0 texel, got {relief_rms_texel}")
    if not 0.0 <= normal_weight <= 1.0:
        raise RigTwinError(f"normal weight must be in [0, 1], got {normal_weight}")
    path = height_path(relief_rms_texel, design, k["RELIEF_KEPT_TEXEL"])
    if forecast_texel is not None and path in FORECAST_PATHS:
        if not (math.isfinite(forecast_texel) and forecast_texel >= 0):
            raise RigTwinError(f"height forecast must be a finite number >= 0 texel, got {forecast_texel}")
        g = k.get("LOWRES_FORECAST_GAIN")
        return None if g is None else g * float(forecast_texel)
    name = PATH_CONSTANT[path]
    if name is None:
        return float(relief_rms_texel)  # the stereo's plane: its error is the relief itself
    if k[name] is None:
        return None
    f = k[name]
    if path in SHALLOW_PATHS:
        f = 1.0 - normal_weight * (1.0 - f)
    return f * relief_rms_texel


def reliable_min_elevation(elevations_deg, registration, bound=REGISTRATION_BOUND_TEXEL, interpolate=False):
    """(lowest elevation, status): walking down from the highest view elevation, the lowest one
    before the first whose registration RMS reaches ``bound`` (None values, a sample not seen,
    are skipped). status 'measured' when a lower view failed, 'lower_bound' when every view
    passed (the data says nothing below the lowest view), 'none' when the highest view fails.
    ``interpolate``: when measured, the elevation where the registration, linear in cot(elevation)
    between the last passing and the first failing view, reaches ``bound`` (the crossing between
    two views instead of the passing view's elevation: a 13-view session spaces them 6 deg). The
    registration error of a height error grows as cot(e) (``registration_with``), so this is
    the crossing of that curve through the two views; linear in elevation, a 3x3 grid's views at
    34 and 90 deg put the corduroy's crossing at 62 deg where the curve through them gives 53
    (docs/experiments/geometry_holdout.md); 6 deg apart the two differ by about a degree."""
    pts = sorted(((e, r) for e, r in zip(elevations_deg, registration) if r is not None), key=lambda t: -t[0])
    if not pts:
        return None, "none"
    last = None
    for e, r in pts:
        if not r < bound:
            if last is None:
                return None, "none"
            if not interpolate:
                return last[0], "measured"
            (e1, r1), (e0, r0) = last, (e, r)
            c0, c1 = (1.0 / math.tan(math.radians(max(x, 1e-6))) for x in (e0, e1))
            c = c0 + (c1 - c0) * (r0 - bound) / (r0 - r1)
            return float(math.degrees(math.atan2(1.0, c))), "measured"
        last = (e, r)
    return last[0], "lower_bound"


def registration_gain(k: dict, path: str | None = None) -> float:
    """REGISTRATION_GAIN_REFINED for a relief both refinements worked on (``FULLY_REFINED_PATHS``),
    REGISTRATION_GAIN otherwise."""
    return k["REGISTRATION_GAIN_REFINED"] if path in FULLY_REFINED_PATHS else k["REGISTRATION_GAIN"]


def registration_with(elevation_deg, height_err_texel, k: dict, path: str | None = None, factor=1.0) -> np.ndarray:
    """The registration RMS (texel) at each elevation of a sample with this height error
    (``path``: its height path, ``height_path``; it decides the gain; ``factor``: each view's share
    F of the height error in the texels it sees, ``ReliefShape.factors``, 1 without a map)."""
    e = np.radians(np.clip(np.asarray(elevation_deg, float), 1e-3, 90.0))
    with np.errstate(divide="ignore"):
        x = registration_gain(k, path) * np.asarray(factor, float) * height_err_texel / np.tan(e)
    return np.hypot(k["POSE_FLOOR_TEXEL"], x)


CURVE_STEP_DEG = 0.05  # the elevation step the crossing of a factor curve is found on


def reliable_elevation_with(height_err_texel: float, k: dict, bound=REGISTRATION_BOUND_TEXEL,
                            path: str | None = None, curve=None) -> float:
    """The elevation (deg) where ``registration_with`` reaches ``bound`` walking down from the
    zenith; 90 when even the zenith does not meet it. ``curve``: (elevations deg ascending, F at
    each), F interpolated between them (``ReliefShape.curve``); None: F = 1, a closed form."""
    room = bound ** 2 - k["POSE_FLOOR_TEXEL"] ** 2
    if room <= 0:
        return 90.0
    room = math.sqrt(room)
    g = registration_gain(k, path)
    if not g * height_err_texel > 0:
        return 0.0
    if curve is None:
        return math.degrees(math.atan2(g * height_err_texel, room))
    e = np.arange(90.0, 0.0, -CURVE_STEP_DEG)
    f = np.interp(e, *curve)
    over = g * f * height_err_texel / np.tan(np.radians(e)) >= room
    if not over.any():
        return 0.0
    i = int(np.argmax(over))
    return float(e[i - 1]) if i > 0 else 90.0


def predicted_height_error_texel(relief_rms_texel: float, design: Design = FULL_DESIGN) -> float:
    return height_error_with(relief_rms_texel, design, constants())


def predicted_registration_texel(elevation_deg, height_err_texel, path: str | None = None, factor=1.0) -> np.ndarray:
    return registration_with(elevation_deg, height_err_texel, constants(), path, factor)


def predicted_reliable_min_elevation_deg(relief_rms_texel: float, bound=REGISTRATION_BOUND_TEXEL,
                                         design: Design = FULL_DESIGN) -> float:
    """The elevation (deg) where ``predicted_registration_texel`` reaches ``bound``; 90 when even
    the zenith does not meet it."""
    return reliable_elevation_with(predicted_height_error_texel(relief_rms_texel, design), constants(), bound,
                                   height_path(relief_rms_texel, design))


def parse_relief_mm(spec: str) -> dict:
    """'SLOT=MM,SLOT=MM' (RMS relief in mm per holder slot) -> {slot: metres}."""
    out = {}
    for item in str(spec).split(","):
        item = item.strip()
        if not item:
            continue
        k, sep, v = item.partition("=")
        try:
            slot, mm = int(k), float(v)
        except ValueError:
            raise RigTwinError(f"--relief-mm {item!r}: expected SLOT=MM, e.g. 1=0.15") from None
        if not sep or not (math.isfinite(mm) and mm >= 0):
            raise RigTwinError(f"--relief-mm {item!r}: expected SLOT=MM with MM a number >= 0")
        if slot in out:
            raise RigTwinError(f"--relief-mm: slot {slot} given twice")
        out[slot] = mm * 1e-3
    if not out:
        raise RigTwinError(f"--relief-mm {spec!r}: no SLOT=MM item")
    return out


def relief_shapes_from_scene(scene, rig) -> dict:
    """{slot: (name, ReliefShape of the extracted square)} from a twin scene's truth (a
    twin.simulator.scene.Scene, read through its samples' height maps: the planner imports no
    simulator); ``ReliefShape.rms_m`` is the RMS relief the plan predicts the height error from."""
    out = {}
    for s in scene.samples:
        side = slot_placement(rig, int(s.slot))[1]
        sl = extract_slices(rig, s.slot, s.resolution, scene.extract)
        out[int(s.slot)] = (s.name, ReliefShape(np.asarray(s.maps["height"], float)[sl], side / s.resolution))
    return out


CURVE_ELEVATIONS_DEG = (2.0, 4.0, 6.0, 8.0, 11.0, 14.0, 18.0, 22.0, 27.0, 33.0, 40.0, 50.0, 65.0, 90.0)
CURVE_AZIMUTHS = 8  # azimuths the any-azimuth curve averages F over


class ReliefShape:
    """A sample's height map (m, a square of ``pixel_m`` texels) and what the registration model
    needs of it: F(v) per view direction (``factors``) and F averaged over azimuth per elevation
    (``curve``). Views are unit vectors in the holder's frame (z up), as a plan's view_dir."""

    def __init__(self, height_m, pixel_m: float):
        h = np.asarray(height_m, float)
        if h.ndim != 2 or min(h.shape) < 2 or not np.isfinite(h).all():
            raise RigTwinError(f"relief map: expected a finite 2-D height map, got shape {h.shape}")
        if not pixel_m > 0:
            raise RigTwinError(f"relief map: pixel size must be > 0 m, got {pixel_m}")
        self.height_m, self.pixel_m = h, float(pixel_m)
        self.rms_m = float(np.std(h))
        self._tex = h / self.pixel_m  # the march's heights: the holder plane, z = 0, around the map (as evaluate)
        self._grid = MapGrid(self.pixel_m, h.shape[1], h.shape[0])
        self._dev2 = ((h - h.mean()) / self.pixel_m) ** 2
        self._cache = {}
        self._curve = None

    def factor(self, view_dir) -> float:
        """F: sqrt(mean over the texels the view sees of (h - mean)^2 / mean over all); 1 for a flat map."""
        v = np.asarray(view_dir, float)
        v = v / np.linalg.norm(v)
        key = tuple(np.round(v, 6))
        if key not in self._cache:
            if not self._dev2.any() or v[2] >= 1.0 - 1e-12:
                self._cache[key] = 1.0
            else:
                ny, nx = self._tex.shape
                centre = np.array([nx / 2 * self.pixel_m, ny / 2 * self.pixel_m, 0.0])
                far = centre + v * 1e3 * max(nx, ny) * self.pixel_m  # a direction: the camera far away
                seen = visible_from(self._tex, self._grid, far)
                self._cache[key] = float(math.sqrt(self._dev2[seen].mean() / self._dev2.mean())) if seen.any() else 0.0
        return self._cache[key]

    def factors(self, view_dirs) -> np.ndarray:
        return np.array([self.factor(v) for v in view_dirs], float)

    def curve(self) -> tuple:
        """(elevations deg, F averaged over CURVE_AZIMUTHS azimuths at each)."""
        if self._curve is None:
            f = []
            for e in CURVE_ELEVATIONS_DEG:
                c, s = math.cos(math.radians(e)), math.sin(math.radians(e))
                f.append(float(np.mean([self.factor((c * math.cos(a), c * math.sin(a), s))
                                        for a in np.arange(CURVE_AZIMUTHS) * 2 * math.pi / CURVE_AZIMUTHS])))
            self._curve = (np.array(CURVE_ELEVATIONS_DEG), np.array(f))
        return self._curve


def reliable_on_views(elevation_deg, height_err_texel: float, k: dict, path: str | None = None, factors=None,
                      curve=None, bound=REGISTRATION_BOUND_TEXEL) -> tuple:
    """(reliable elevation deg, status, predicted registration per view, the any-azimuth elevation
    or None where not needed): the crossing pipeline.evaluate would measure on these views
    (``reliable_min_elevation``, interpolated) of the registrations ``registration_with`` predicts
    (``factors``: F per view, 1 without). Where every view passes ('lower_bound') the any-azimuth
    curve's crossing (``reliable_elevation_with`` on ``curve``: the tuple, or a function giving
    it, as ``ReliefShape.curve``; None: F = 1) if lower than the lowest view, else that view; where
    the highest view fails ('none') the curve's crossing if higher than it, else that view; without
    views ('any azimuth') the curve's crossing."""
    el = np.asarray(elevation_deg, float)
    f = np.ones(len(el)) if factors is None else np.asarray(factors, float)
    reg = registration_with(el, height_err_texel, k, path, f) if len(el) else np.zeros(0)

    def any_azimuth():
        return reliable_elevation_with(height_err_texel, k, bound, path, curve() if callable(curve) else curve)

    if not len(el):
        e_any = any_azimuth()
        return e_any, "any azimuth", reg, e_any
    e, status = reliable_min_elevation(el, reg, bound, interpolate=True)
    e_any = None
    if status == "lower_bound":
        e_any = any_azimuth()
        e = min(e_any, float(el.min()))
    elif status == "none":
        e_any = any_azimuth()
        e = max(e_any, float(el.max()))
    return float(e), status, reg, e_any


def reliability_report(view_dirs, reliefs: dict, texel_spacing_m: float, names: dict | None = None,
                       design: Design = FULL_DESIGN, shapes: dict | None = None,
                       normal_weights: dict | None = None, forecasts: dict | None = None) -> list:
    """Per slot of ``reliefs`` ({slot: metres}): the predicted height error (and the process
    stage's path to it on ``design``), each configuration's registration (view directions, world
    frame; ``shapes`` {slot: ReliefShape}: the sample's height map, for the share of the error each
    view sees; a slot without one, F = 1) and the reliable minimum elevation evaluate would measure
    on them (``reliable_on_views``), how many configurations are predicted over half a texel, with
    a one-line warning when any is, and another when the height error is predicted over
    HEIGHT_BOUND_TEXEL. A shallow sample has two ends (its gloss gate lets its normals in, or not)
    unless ``normal_weights`` {slot: w} gives the gate's outcome (a pilot's): then one.
    ``forecasts`` {slot: texel}: pipeline.height_forecast's figure where the sample's path is one of
    FORECAST_PATHS and its map is known (``height_error_with``)."""
    if not texel_spacing_m > 0:
        raise RigTwinError(f"texel spacing must be > 0 m, got {texel_spacing_m}")
    el = np.degrees(np.arcsin(np.clip([np.asarray(v, float)[2] for v in view_dirs], -1, 1)))
    k = constants()
    out = []
    for slot in sorted(reliefs):
        r_tex = reliefs[slot] / texel_spacing_m
        path = height_path(r_tex, design)
        w = (normal_weights or {}).get(slot) if path in SHALLOW_PATHS else None
        fc = (forecasts or {}).get(slot) if path in FORECAST_PATHS else None
        h = height_error_with(r_tex, design, k, 1.0 if w is None else w, fc)  # no pilot: the matte end
        shape = (shapes or {}).get(slot)
        f = shape.factors(view_dirs) if shape is not None else None
        curve = shape.curve if shape is not None else None  # computed only where no view crosses
        e_min, status, reg, _ = reliable_on_views(el, h, k, path, f, curve)
        failing = reg >= REGISTRATION_BOUND_TEXEL
        below = int(failing.sum())
        name = (names or {}).get(slot, f"slot {slot}")
        rec = {"slot": slot, "name": name, "relief_rms_mm": reliefs[slot] * 1e3, "relief_rms_texel": r_tex,
               "predicted_height_error_texel": h, "height_path": path,
               "predicted_reliable_min_elevation_deg": e_min, "predicted_reliable_status": status,
               "relief_map": shape is not None,
               "configurations_below": below,
               "fraction_below": below / len(el) if len(el) else 0.0, "warning": None, "height_warning": None,
               # the other end for a shallow sample: its gloss gates the shading out, its heights stay the plane
               "predicted_reliable_min_elevation_deg_gated": None, "configurations_below_gated": None,
               "prediction_spread_deg": PREDICTION_SPREAD_DEG.get(path) if fc is None else PREDICTION_SPREAD_FORECAST_DEG,
               "normal_weight": w,
               "height_forecast_texel": fc}
        below_gated = below
        if path in SHALLOW_PATHS and w is None:
            e_g, _st, reg_g, _ = reliable_on_views(el, r_tex, k, "plane", f, curve)
            below_gated = int((reg_g >= REGISTRATION_BOUND_TEXEL).sum())
            rec.update(predicted_reliable_min_elevation_deg_gated=e_g, configurations_below_gated=below_gated)
        e_gated = rec["predicted_reliable_min_elevation_deg_gated"]
        if below or below_gated:
            gated_part = (f"{below_gated} if its gloss gates the shading out (reliable down to {e_gated:.0f} deg)"
                          if e_gated is not None else None)
            if below:
                hi = float(el[failing].max())
                head = (f"{below} of {len(el)} configurations ({rec['fraction_below']:.0%}) are predicted to register "
                        f"over {REGISTRATION_BOUND_TEXEL} texel (views from {hi:.0f} deg down; reliable down to "
                        f"{e_min:.0f} deg)" + (f"; {gated_part}" if gated_part else ""))
            else:
                head = (f"none of {len(el)} configurations is predicted to register over {REGISTRATION_BOUND_TEXEL} "
                        f"texel, {gated_part}")
            rec["warning"] = f"{name}: {head} (relief {rec['relief_rms_mm']:.3f} mm RMS)"
        if h > HEIGHT_BOUND_TEXEL:
            why = "; ".join(design.why_not) or "the refined error of this relief"
            rec["height_warning"] = (f"{name}: height error predicted {h:.2f} texel RMS, over {HEIGHT_BOUND_TEXEL} "
                                     f"(relief {r_tex:.2f} texel, {rec['height_path']}"
                                     + (", forecast on its height map" if fc is not None else "") + f"): {why}")
        out.append(rec)
    return out


def photometric_check(n_passing: int, n_configurations: int, needed: int, rules: str = "",
                      light_spread: float | None = None, min_light_spread: float = 0.0) -> dict:
    """The design against the photometric refinement before the capture: ``n_passing`` of the
    plan's ``n_configurations`` pass pipeline.photometric's rules (counted by the caller with
    pipeline.photometric.select_observations on the plan's directions: the planner imports no
    pipeline), their lights' ``light_spread`` (pipeline.photometric.light_spread); a one-line
    warning when fewer than ``needed`` pass or their lights span 3 dimensions less than
    ``min_light_spread``. ``ok``: the refinement can run."""
    n, total, need = int(n_passing), int(n_configurations), int(needed)
    rec = {"configurations_passing": n, "configurations": total, "needed": need, "rules": rules,
           "light_spread": light_spread, "min_light_spread": min_light_spread, "ok": True, "why_not": None,
           "warning": None}
    if n < need:
        rec["why_not"] = (f"{n} of {total} configurations pass the photometric refinement's rules"
                          + (f" ({rules})" if rules else "") + f", under the {need} it needs")
    elif light_spread is not None and light_spread < min_light_spread:
        rec["why_not"] = (f"the lights of the {n} configurations passing the photometric refinement's rules span "
                          f"{'only a plane' if light_spread < 1e-6 else 'three dimensions poorly'} (smallest "
                          f"singular value {light_spread:.3f}, under the {min_light_spread:g} it needs)")
    if rec["why_not"]:
        rec["ok"] = False
        rec["warning"] = (rec["why_not"] + ": the samples' heights stay the stereo's (a shallow sample its "
                          "plane), so their height error and reliable elevation are worse than with it")
    return rec
