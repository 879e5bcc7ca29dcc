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
                  (gated: the plane)
    registration(e) = sqrt(POSE_FLOOR_TEXEL^2 + (g(e) x)^2)
    g(e) x = REGISTRATION_GAIN x (x = height_err / tan e) down to the elevation where the
             sample's relief starts hiding part of it (parallax relief_rms / tan e =
             HIDE_PARALLAX_TEXEL), REGISTRATION_GAIN_HIDDEN x below it (_REFINED where both
             refinements worked on the relief: ``hidden_gain``), never less than at that
             elevation: the texels a view does not see are not registered by it, and they are the
             deepest ones, where the height error concentrates (on the refined corduroy, half of
             it in the lowest fifth)
    reliable_min_elevation = the e where registration(e) = REGISTRATION_BOUND_TEXEL

The constants are measured against ``rigtwin evaluate``'s height RMS and
``reliable_min_elevation_deg`` on fourteen sessions of the default scene of different designs
(docs/experiments/geometry_holdout.md, benchmarks/geometry_holdout.py); that file reports each
session's figures as predicted by constants fitted without it (leave-one-session-out), with the
samples whose predictions miss by more than 5 deg.
The relief is a number the user gives per holder slot (RMS height about the sample's mean, mm),
or the twin's truth when planning with a scene. Units: degrees and millimetres at the edges only.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from twin.errors import RigTwinError
from twin.planner.physical import extract_slices

REGISTRATION_BOUND_TEXEL = 0.5   # the bound: half a texel
# Each height path's fraction of the relief, and the registration's gains and floor, fitted on the
# fourteen held-out geometry sessions of the default scene (docs/experiments/geometry_holdout.md:
# fibonacci, grid and thesis-subset designs of 20 to 44 configurations, at 1/4 and 1/8, processed
# blind with the defaults; benchmarks/geometry_holdout.py, "constants fitted on all 14 sessions";
# the range of the 14 leave-one-out folds in brackets). Every figure the file reports for a session
# is predicted by a fold fitted without it. Earlier, on two 1/4 sessions
# (docs/experiments/grazing_geometry.md): 0.36, 0.55 with a floor of 0.12, one gain 0.9, 0.05.
#   - 'refined' (kept by the stereo, both refinements: 1/4): the corduroy, 0.75 texel of relief,
#     0.266-0.289 texel of error on six sessions;
#   - 'shallow refined' (the stereo's plane, refined by the shading: 1/4, 5 or more configurations
#     passing) and 'shallow, low resolution': f from the samples the gate let through (normal weight
#     w >= 0.5: f = 1 - (1 - height_err / relief) / w); the glossy shantung is gated out (w <= 0.32)
#     on 10 of the 11 designs that could refine it and keeps its plane, 0.13 texel;
#   - 'photometric, low resolution' and 'shallow, low resolution' (1/8: the stereo's images have
#     0.65 px per texel, the multi-view refinement is skipped and the textures blur a texel): the
#     corduroy 0.350-0.460 texel on six sessions (0.47-0.62 of its relief: no design covariate
#     tried, passing count or the lights' spread, predicts it better than the mean);
#   - 'stereo' (kept, neither refinement: fibonacci 6x6 and grid 3x3 at 1/8): 0.673, 0.671 texel;
#   - 'plane' (shallow, no photometric refinement): the relief itself, not fitted.
RELIEF_KEPT_TEXEL = 0.5          # the stereo keeps a relief above this (0.75 kept, 0.24 dropped: between)
HEIGHT_ERROR_FRACTION = 0.37     # of a kept relief, both refinements (fit 0.372 [0.369, 0.375])
SHALLOW_ERROR_FRACTION = 0.50    # of a relief the stereo drops, refined, normals let in (fit 0.505 [0.491, 0.514])
REGISTRATION_GAIN = 1.02         # views that see the whole sample (fit 1.018 [1.014, 1.020])
POSE_FLOOR_TEXEL = 0.024         # (fit 0.024 [0.018, 0.027])
STEREO_ERROR_FRACTION = 0.90     # kept, neither refinement (fit 0.900 [0.899, 0.901])
LOWRES_ERROR_FRACTION = 0.53     # kept, photometric under a pixel per texel (fit 0.530 [0.513, 0.543])
LOWRES_SHALLOW_ERROR_FRACTION = 0.72  # shallow, photometric under a pixel per texel (fit 0.724 [0.687, 0.737])
# kept, the multi-view refinement alone (no design of the set): its 1.31 px per texel measurement on
# the corduroy before the photometric refinement existed (pipeline.mvs_refine: 0.469 of 0.747 texel)
MULTIVIEW_ERROR_FRACTION = 0.63
HEIGHT_BOUND_TEXEL = 0.3         # issue 38's bound on a sample's height RMS: the plan warns above it
# The registration counts the texels a view sees (pipeline.evaluate): where a relief hides some, they
# are its deepest, which carry more than their share of the height error (the refined corduroy: its
# lowest 20 % of texels 47-54 % of the squared error), so the gain there is lower. A view hides part
# of a sample when its parallax, relief_rms / tan(e), exceeds HIDE_PARALLAX_TEXEL (the truth's
# visible fraction, averaged over azimuth: the corduroy 0.97 at 36 deg, parallax 1.0; the leather
# 0.97 at 18 deg, 0.7). They are fitted together, on views below 60 deg (the parallax by a grid
# search); before, one gain for every view (0.90) ran low on the views that see everything. Fed each
# session's measured height error, the held-out gap's RMS over the 56 samples 1.81 -> 1.33 deg (on the
# five sessions no model choice saw, 1.86 -> 1.04). The hiding is gradual, the step is not: at 1/8 the
# corduroy crosses half a texel at 33-41 deg, just above the step (36.7 deg), where the seen gain
# predicts it 2 deg too high on average; and it depends on the view's azimuth to the corduroy's ridges
# (views across them: gain 0.75 refined, 0.88 otherwise; along them 0.81, 0.97), which no relief RMS carries.
REGISTRATION_GAIN_HIDDEN = 0.89   # views below the hiding elevation (fit 0.891 [0.887, 0.903])
# ... and where both refinements worked on a kept relief (the corduroy at 1/4: 0.75-0.82 on six
# sessions, against 0.89-0.93 on the eight without the multi-view refinement or any): they recover what
# the views see, and the error left is where none does. 'multi-view' alone (no session) is taken as such.
REGISTRATION_GAIN_HIDDEN_REFINED = 0.78  # (fit 0.783 [0.771, 0.790])
FULLY_REFINED_PATHS = ("refined", "multi-view")
HIDE_PARALLAX_TEXEL = 1.0        # (fit 1.0, every fold)

# How far the reliable elevation predicted for a sample on each path lay from the measured one on the
# held-out sessions (benchmarks/geometry_holdout.py, "Held-out gap per height path", given the gloss
# gate's outcome): the 90th percentile, deg. Where no held-out sample took a path, None.
PREDICTION_SPREAD_DEG = {"refined": 4.7, "multi-view": None, "photometric, low resolution": 6.2, "stereo": 0.5,
                         "shallow refined": 1.9, "shallow, low resolution": 2.7, "plane": 0.6}
# each path's constant (None: the plane, whose error is the relief itself)
PATH_CONSTANT = {"refined": "HEIGHT_ERROR_FRACTION", "multi-view": "MULTIVIEW_ERROR_FRACTION",
                 "photometric, low resolution": "LOWRES_ERROR_FRACTION", "stereo": "STEREO_ERROR_FRACTION",
                 "shallow refined": "SHALLOW_ERROR_FRACTION",
                 "shallow, low resolution": "LOWRES_SHALLOW_ERROR_FRACTION", "plane": None}
CONSTANT_NAMES = ("RELIEF_KEPT_TEXEL", "HEIGHT_ERROR_FRACTION", "MULTIVIEW_ERROR_FRACTION", "LOWRES_ERROR_FRACTION",
                  "STEREO_ERROR_FRACTION", "SHALLOW_ERROR_FRACTION", "LOWRES_SHALLOW_ERROR_FRACTION",
                  "REGISTRATION_GAIN", "REGISTRATION_GAIN_HIDDEN",
                  "REGISTRATION_GAIN_HIDDEN_REFINED", "HIDE_PARALLAX_TEXEL",
                  "POSE_FLOOR_TEXEL")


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


def height_error_with(relief_rms_texel: float, design: Design, k: dict, normal_weight: float = 1.0) -> float | None:
    """The height error (texel RMS) with the constants ``k`` (names of CONSTANT_NAMES); None where
    the path's constant is None (a fit that saw no sample take it). ``normal_weight``: how far
    the gloss gate lets a shallow sample's normals in (1: matte, 0: gated, the plane; a relief
    the stereo kept is fused at full weight whatever its residual)."""
    if not (math.isfinite(relief_rms_texel) and relief_rms_texel >= 0):
        raise RigTwinError(f"relief must be a finite number >= 0 texel, got {relief_rms_texel}")
    if not 0.0 <= normal_weight <= 1.0:
        raise RigTwinError(f"normal weight must be in [0, 1], got {normal_weight}")
    path = height_path(relief_rms_texel, design, k["RELIEF_KEPT_TEXEL"])
    name = PATH_CONSTANT[path]
    if name is None:
        return float(relief_rms_texel)  # the stereo's plane: its error is the relief itself
    if k[name] is None:
        return None
    f = k[name]
    if path in SHALLOW_PATHS:
        f = 1.0 - normal_weight * (1.0 - f)
    return f * relief_rms_texel


def hide_elevation_deg(relief_rms_texel: float, k: dict) -> float:
    """The view elevation (deg) below which a relief hides part of its sample: where its parallax
    relief / tan(e) reaches HIDE_PARALLAX_TEXEL (0 for a flat sample)."""
    return math.degrees(math.atan2(max(0.0, float(relief_rms_texel)), k["HIDE_PARALLAX_TEXEL"]))


def hidden_gain(k: dict, path: str | None = None) -> float:
    """The gain below the hiding elevation: REGISTRATION_GAIN_HIDDEN_REFINED for a relief both
    refinements worked on (``FULLY_REFINED_PATHS``: what the views see is recovered, the error stays
    where they do not), REGISTRATION_GAIN_HIDDEN otherwise."""
    return k["REGISTRATION_GAIN_HIDDEN_REFINED"] if path in FULLY_REFINED_PATHS else k["REGISTRATION_GAIN_HIDDEN"]


def registration_height_part(elevation_deg, height_err_texel, relief_rms_texel: float, k: dict,
                             path: str | None = None) -> np.ndarray:
    """The height error's part of the registration (texel) at each elevation, x = height_err /
    tan(e): REGISTRATION_GAIN x down to ``hide_elevation_deg``, REGISTRATION_GAIN_HIDDEN x below
    it, never less than at the hiding elevation (the step's envelope: a view lower than another
    does not register better, and the hiding grows gradually, not at one elevation)."""
    e = np.radians(np.clip(np.asarray(elevation_deg, float), 1e-3, 90.0))
    with np.errstate(divide="ignore"):
        x = height_err_texel / np.tan(e)
    x_hide = _x_hide(height_err_texel, relief_rms_texel, k)
    seen = k["REGISTRATION_GAIN"] * np.minimum(x, x_hide)
    return np.where(x > x_hide, np.maximum(hidden_gain(k, path) * x, seen), seen)


def _x_hide(height_err_texel: float, relief_rms_texel: float, k: dict) -> float:
    """height_err / tan(hide elevation) (inf for a flat sample: it hides nothing)."""
    if not relief_rms_texel > 0:
        return math.inf
    return height_err_texel * k["HIDE_PARALLAX_TEXEL"] / relief_rms_texel


def registration_with(elevation_deg, height_err_texel, k: dict, relief_rms_texel: float = 0.0,
                      path: str | None = None) -> np.ndarray:
    """The registration RMS (texel) at each elevation of a sample with this height error and relief
    (``path``: its height path, ``height_path``; it decides the hidden gain)."""
    return np.hypot(k["POSE_FLOOR_TEXEL"], registration_height_part(elevation_deg, height_err_texel,
                                                                    relief_rms_texel, k, path))


def reliable_elevation_with(height_err_texel: float, k: dict, bound=REGISTRATION_BOUND_TEXEL,
                            relief_rms_texel: float = 0.0, path: str | None = None) -> float:
    """The elevation (deg) where ``registration_with`` reaches ``bound`` (it grows monotonically
    as the view descends); 90 when even the zenith does not meet it."""
    room = bound ** 2 - k["POSE_FLOOR_TEXEL"] ** 2
    if room <= 0:
        return 90.0
    room = math.sqrt(room)
    x_hide = _x_hide(height_err_texel, relief_rms_texel, k)
    g, g_hid = k["REGISTRATION_GAIN"], hidden_gain(k, path)
    if g * x_hide >= room:                 # it crosses where the view sees the whole sample
        x = room / g
    elif g_hid * x_hide >= room:           # a higher hidden gain: it jumps over the bound at the step
        x = x_hide
    elif g_hid > 0:
        x = room / g_hid
    else:
        return 0.0
    return math.degrees(math.atan2(height_err_texel, x))


def predicted_height_error_texel(relief_rms_texel: float, design: Design = FULL_DESIGN) -> float:
    return height_error_with(relief_rms_texel, design, constants())


def predicted_registration_texel(elevation_deg, height_err_texel, relief_rms_texel: float = 0.0,
                                 path: str | None = None) -> np.ndarray:
    return registration_with(elevation_deg, height_err_texel, constants(), relief_rms_texel, path)


def predicted_reliable_min_elevation_deg(relief_rms_texel: float, bound=REGISTRATION_BOUND_TEXEL,
                                         design: Design = FULL_DESIGN) -> float:
    """The elevation (deg) where ``predicted_registration_texel`` reaches ``bound``; 90 when even
    the zenith does not meet it."""
    return reliable_elevation_with(predicted_height_error_texel(relief_rms_texel, design), constants(), bound,
                                   relief_rms_texel, height_path(relief_rms_texel, design))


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


def relief_from_scene(scene, rig) -> dict:
    """{slot: (name, RMS relief in metres over the extracted square)} from a twin scene's truth
    (a twin.simulator.scene.Scene, read through its samples' maps: the planner imports no simulator)."""
    return {int(s.slot): (s.name, float(np.std(s.maps["height"][extract_slices(rig, s.slot, s.resolution,
                                                                                  scene.extract)])))
            for s in scene.samples}


def reliability_report(view_dirs, reliefs: dict, texel_spacing_m: float, names: dict | None = None,
                       design: Design = FULL_DESIGN) -> list:
    """Per slot of ``reliefs`` ({slot: metres}): the predicted height error (and the process
    stage's path to it on ``design``) and reliable minimum elevation, and how many of the
    configurations (view directions, world frame) view below it, with a one-line warning when any
    does, and another when the height error is predicted over HEIGHT_BOUND_TEXEL."""
    if not texel_spacing_m > 0:
        raise RigTwinError(f"texel spacing must be > 0 m, got {texel_spacing_m}")
    el = np.degrees(np.arcsin(np.clip([np.asarray(v, float)[2] for v in view_dirs], -1, 1)))
    out = []
    for slot in sorted(reliefs):
        r_tex = reliefs[slot] / texel_spacing_m
        h = predicted_height_error_texel(r_tex, design)
        path = height_path(r_tex, design)
        e_min = reliable_elevation_with(h, constants(), relief_rms_texel=r_tex, path=path)
        below = int(np.sum(el < e_min))
        name = (names or {}).get(slot, f"slot {slot}")
        rec = {"slot": slot, "name": name, "relief_rms_mm": reliefs[slot] * 1e3, "relief_rms_texel": r_tex,
               "predicted_height_error_texel": h, "height_path": path,
               "predicted_reliable_min_elevation_deg": e_min, "configurations_below": below,
               "fraction_below": below / len(el) if len(el) else 0.0, "warning": None, "height_warning": None,
               # the other end for a shallow sample: its gloss gates the shading out, its heights stay the plane
               "predicted_reliable_min_elevation_deg_gated": None,
               "prediction_spread_deg": PREDICTION_SPREAD_DEG.get(path)}
        if path in SHALLOW_PATHS:
            rec["predicted_reliable_min_elevation_deg_gated"] = reliable_elevation_with(
                r_tex, constants(), relief_rms_texel=r_tex, path="plane")
        e_gated = rec["predicted_reliable_min_elevation_deg_gated"]
        below_gated = int(np.sum(el < e_gated)) if e_gated is not None else below
        rec["configurations_below_gated"] = below_gated if e_gated is not None else None
        if below or below_gated:
            rec["warning"] = (f"{name}: {below} of {len(el)} configurations ({rec['fraction_below']:.0%}) view below "
                              f"{e_min:.0f} deg, where registration is predicted over {REGISTRATION_BOUND_TEXEL} texel "
                              + (f"({below_gated} below {e_gated:.0f} deg if its gloss gates the shading out) "
                                 if e_gated is not None else "")
                              + f"(relief {rec['relief_rms_mm']:.3f} mm RMS)")
        if h > HEIGHT_BOUND_TEXEL:
            why = "; ".join(design.why_not) or "the refined error of this relief"
            rec["height_warning"] = (f"{name}: height error predicted {h:.2f} texel RMS, over {HEIGHT_BOUND_TEXEL} "
                                     f"(relief {r_tex:.2f} texel, {rec['height_path']}): {why}")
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
