"""Which view elevations a capture will register to half a texel, predicted before rendering.

A texel's rectified position is wrong by about its height error times 1 / tan(view elevation)
(the texture is sampled at the wrong 3D point, seen along the view ray). The pipeline's height
error grows with the sample's relief (the stereo recovers part of a deep relief and gives a
shallow one the plane, which the photometric refinement recovers in part on a matte sample and not
on a glossy one), so the lowest elevation at which a sample still registers to
``REGISTRATION_BOUND_TEXEL`` follows from its expected relief alone:

    height_err  = max(HEIGHT_ERROR_FLOOR_TEXEL, f * relief_rms), f = HEIGHT_ERROR_FRACTION when
                  relief_rms > RELIEF_KEPT_TEXEL (the stereo keeps it), else SHALLOW_ERROR_FRACTION
                  (the stereo's plane, refined by the textures' shading where the sample is matte)
                  -- for a design the process stage can refine (``Design``). Where it cannot:
                  f = STEREO_ERROR_FRACTION for a kept relief with neither the photometric nor
                  the multi-view refinement, and height_err = relief_rms for a shallow sample
                  without the photometric one (the stereo's plane, exactly)
    registration(e) = sqrt(POSE_FLOOR_TEXEL^2 + (REGISTRATION_GAIN * height_err / tan e)^2)
    reliable_min_elevation = the e where registration(e) = REGISTRATION_BOUND_TEXEL

The constants are measured (docs/experiments/grazing_geometry.md, the command there) against
``reliable_min_elevation_deg`` of ``rigtwin evaluate``: fitted on two sessions of the default
scene at 1/4, so the 5-degree agreement there is a fit, not a validation.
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
# measured on the default scene (docs/experiments/grazing_geometry.md): height error RMS against
# relief RMS over the four samples, and the registration against height_err / tan(elevation), on
# two 1/4-scale, 16-spp sessions (13 configurations 81-5 deg, seed 0; 11 others, seed 1) processed
# with the defaults: the stereo, its multi-view refinement at 1.31 px per texel (what the real
# camera's images give it after binning) and the photometric refinement from the configurations'
# shading, its slopes deblurred by the textures' modelled blur. The corduroy, 0.75 texel, is kept
# by the stereo and refined to 0.37 / 0.35 of it as error. The stereo gives the shallower samples
# (0.09-0.24 texel) the plane; the photometric refinement recovers part of the matte ones' relief
# (cotton 0.61 / 0.54, leather 0.50 / 0.51 of it as error: SHALLOW_ERROR_FRACTION 0.55) and leaves
# a glossy one the plane (shantung, 0.131 texel: its Lambertian fit fails pipeline.photometric's
# residual gate). The plan does not know which sample is glossy, and no fraction of the relief
# fits both the shantung and the leather within 5 deg (0.81 or more for the one, 0.72 or less for
# the other): the floor of 0.12 texel is the error a shallow glossy sample keeps, so the
# prediction is conservative for a matte one (cotton: predicted 12.2, measured 8.6 and 9.1). The
# registration fit through the origin on views below 60 deg gives a gain of 0.905 (68 points;
# 0.9 kept). Predicted against measured, the largest gap is 3.6 deg (shantung 12.2 against 15.8,
# cotton 12.2 against 8.6); the corduroy's 25.9 lies between its sessions' 28.7 and 22.5. Fitted
# on both sessions: no held-out session checks it.
RELIEF_KEPT_TEXEL = 0.5          # the stereo keeps a relief above this (0.75 kept, 0.24 dropped: between)
HEIGHT_ERROR_FRACTION = 0.36     # of a kept relief
SHALLOW_ERROR_FRACTION = 0.55    # of a relief the stereo drops (the photometric refinement's share on a matte one)
HEIGHT_ERROR_FLOOR_TEXEL = 0.12  # a shallow glossy sample keeps the plane (shantung: 0.131)
REGISTRATION_GAIN = 0.9
POSE_FLOOR_TEXEL = 0.05          # registration at 81 deg of view (pose and intrinsics): 0.04-0.09 texel
# a kept relief that neither refinement reaches keeps the stereo's error: measured on the held-out
# geometry sessions at 1/8 (docs/experiments/geometry_holdout.md; fibonacci 6 x 6: the corduroy's
# 0.673 of 0.747 texel, 0.90; the fit over its sessions is in that file)
STEREO_ERROR_FRACTION = 0.90
HEIGHT_BOUND_TEXEL = 0.3         # issue 38's bound on a sample's height RMS: the plan warns above it


@dataclass(frozen=True)
class Design:
    """Which height refinements the process stage can run on a capture's design, known before
    the capture (pipeline.capture_design counts with the pipeline's own rules: the planner imports
    no pipeline). ``why_not``: one phrase per refinement the design cannot have."""
    photometric: bool = True   # enough configurations pass its rules and their lights span 3 dimensions
    multiview: bool = True     # the stereo's images have the pixels per texel the multi-view refinement needs
    why_not: tuple = ()


FULL_DESIGN = Design()  # both refinements: what the constants above were fitted on


def height_path(relief_rms_texel: float, design: Design = FULL_DESIGN) -> str:
    """What the process stage does to a sample of this relief: 'refined' (kept by the stereo and
    refined), 'stereo' (kept, refined by neither), 'shallow refined' (the stereo's plane refined
    by the textures' shading), 'plane' (the stereo's plane, no photometric refinement)."""
    if relief_rms_texel > RELIEF_KEPT_TEXEL:
        return "refined" if design.photometric or design.multiview else "stereo"
    return "shallow refined" if design.photometric else "plane"


def predicted_height_error_texel(relief_rms_texel: float, design: Design = FULL_DESIGN) -> float:
    if not (math.isfinite(relief_rms_texel) and relief_rms_texel >= 0):
        raise RigTwinError(f"relief must be a finite number >= 0 texel, got {relief_rms_texel}")
    path = height_path(relief_rms_texel, design)
    if path == "plane":
        return float(relief_rms_texel)
    frac = {"refined": HEIGHT_ERROR_FRACTION, "stereo": STEREO_ERROR_FRACTION}.get(path, SHALLOW_ERROR_FRACTION)
    return max(HEIGHT_ERROR_FLOOR_TEXEL, frac * relief_rms_texel)


def predicted_registration_texel(elevation_deg, height_err_texel) -> np.ndarray:
    e = np.radians(np.clip(np.asarray(elevation_deg, float), 1e-3, 90.0))
    with np.errstate(divide="ignore"):
        return np.hypot(POSE_FLOOR_TEXEL, REGISTRATION_GAIN * height_err_texel / np.tan(e))


def predicted_reliable_min_elevation_deg(relief_rms_texel: float, bound=REGISTRATION_BOUND_TEXEL,
                                         design: Design = FULL_DESIGN) -> float:
    """The elevation (deg) where ``predicted_registration_texel`` reaches ``bound``; 90 when even
    the zenith does not meet it."""
    h = predicted_height_error_texel(relief_rms_texel, design)
    room = bound ** 2 - POSE_FLOOR_TEXEL ** 2
    if room <= 0:
        return 90.0
    return math.degrees(math.atan2(REGISTRATION_GAIN * h, math.sqrt(room)))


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
        e_min = predicted_reliable_min_elevation_deg(r_tex, design=design)
        h = predicted_height_error_texel(r_tex, design)
        below = int(np.sum(el < e_min))
        name = (names or {}).get(slot, f"slot {slot}")
        rec = {"slot": slot, "name": name, "relief_rms_mm": reliefs[slot] * 1e3, "relief_rms_texel": r_tex,
               "predicted_height_error_texel": h, "height_path": height_path(r_tex, design),
               "predicted_reliable_min_elevation_deg": e_min, "configurations_below": below,
               "fraction_below": below / len(el) if len(el) else 0.0, "warning": None, "height_warning": None}
        if below:
            rec["warning"] = (f"{name}: {below} of {len(el)} configurations ({rec['fraction_below']:.0%}) view below "
                              f"{e_min:.0f} deg, where registration is predicted over {REGISTRATION_BOUND_TEXEL} texel "
                              f"(relief {rec['relief_rms_mm']:.3f} mm RMS)")
        if h > HEIGHT_BOUND_TEXEL:
            why = "; ".join(design.why_not) or "the refined error of this relief"
            rec["height_warning"] = (f"{name}: height error predicted {h:.2f} texel RMS, over {HEIGHT_BOUND_TEXEL} "
                                     f"(relief {r_tex:.2f} texel, {rec['height_path']}): {why}")
        out.append(rec)
    return out


# pipeline.photometric.PS_DEFAULTS["min_observations"] (the planner imports no pipeline; a test checks
# they agree): with fewer configurations passing its rules the process stage skips the refinement.
# At exactly 4 the geometry sessions (docs/experiments/geometry_holdout.md) refined on thesis20_q4_s5
# (1/4) and not on fib6x6_e8_s1 (1/8: no texel confident), so no higher number is supported yet
PHOTOMETRIC_CONFIGURATIONS_NEEDED = 4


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
