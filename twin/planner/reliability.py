"""Which view elevations a capture will register to half a texel, predicted before rendering.

A texel's rectified position is wrong by about its height error times 1 / tan(view elevation)
(the texture is sampled at the wrong 3D point, seen along the view ray). The pipeline's height
error grows with the sample's relief (the stereo recovers part of a deep relief; a glossy sample
falls back to the plane and keeps all of it as error), so the lowest elevation at which a sample
still registers to ``REGISTRATION_BOUND_TEXEL`` follows from its expected relief alone:

    height_err  = max(HEIGHT_ERROR_FLOOR_TEXEL, f * relief_rms), f = HEIGHT_ERROR_FRACTION when
                  relief_rms > RELIEF_KEPT_TEXEL (the stereo keeps it), else 1 (the plane)
    registration(e) = sqrt(POSE_FLOOR_TEXEL^2 + (REGISTRATION_GAIN * height_err / tan e)^2)
    reliable_min_elevation = the e where registration(e) = REGISTRATION_BOUND_TEXEL

The constants are measured (docs/experiments/grazing_geometry.md, the command there): fitted on
one session, checked against ``reliable_min_elevation_deg`` of ``rigtwin evaluate`` on another.
The relief is a number the user gives per holder slot (RMS height about the sample's mean, mm),
or the twin's truth when planning with a scene. Units: degrees and millimetres at the edges only.
"""
from __future__ import annotations

import math

import numpy as np

from twin.errors import RigTwinError

REGISTRATION_BOUND_TEXEL = 0.5   # the bound: half a texel
# measured on the default scene (docs/experiments/grazing_geometry.md): height error RMS against
# relief RMS over the four samples, and the registration against height_err / tan(elevation)
# (1/8 scale, 9 views, and 1/4 scale, 13 views, 81-5 deg: the glossy and the flat samples, relief
# 0.09-0.24 texel RMS, get the plane, so their error is their relief, 1.00; the corduroy, 0.75
# texel, keeps its relief with 0.63 of it as error at 1/4 (stereo and the multi-view refinement at
# 1.31 px per texel, what the real camera's images give the stereo after binning); a twin render at
# 1/8 (0.65 px per texel, no refinement) keeps 0.90 and registers worse than this predicts; the
# registration fit through the origin on views below 60 deg gives a gain of 0.94 and 0.92,
# rounded up to 1: the views just past the bound sit 3-6 % over the through-the-origin line)
RELIEF_KEPT_TEXEL = 0.5          # the stereo keeps a relief above this (0.75 kept, 0.24 dropped: between)
HEIGHT_ERROR_FRACTION = 0.63     # of a kept relief
HEIGHT_ERROR_FLOOR_TEXEL = 0.05
REGISTRATION_GAIN = 1.0
POSE_FLOOR_TEXEL = 0.05          # registration at 81 deg of view (pose and intrinsics): 0.04-0.09 texel


def predicted_height_error_texel(relief_rms_texel: float) -> float:
    if not (math.isfinite(relief_rms_texel) and relief_rms_texel >= 0):
        raise RigTwinError(f"relief must be a finite number >= 0 texel, got {relief_rms_texel}")
    frac = HEIGHT_ERROR_FRACTION if relief_rms_texel > RELIEF_KEPT_TEXEL else 1.0  # dropped: the plane, all of it
    return max(HEIGHT_ERROR_FLOOR_TEXEL, frac * relief_rms_texel)


def predicted_registration_texel(elevation_deg, height_err_texel) -> np.ndarray:
    e = np.radians(np.clip(np.asarray(elevation_deg, float), 1e-3, 90.0))
    with np.errstate(divide="ignore"):
        return np.hypot(POSE_FLOOR_TEXEL, REGISTRATION_GAIN * height_err_texel / np.tan(e))


def predicted_reliable_min_elevation_deg(relief_rms_texel: float, bound=REGISTRATION_BOUND_TEXEL) -> float:
    """The elevation (deg) where ``predicted_registration_texel`` reaches ``bound``; 90 when even
    the zenith does not meet it."""
    h = predicted_height_error_texel(relief_rms_texel)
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
    """{slot: (name, RMS relief in metres over the extracted square)} from a twin scene's truth."""
    from twin.simulator.scene import extract_window

    return {int(s.slot): (s.name, float(np.std(s.maps["height"][extract_window(rig, scene, s)])))
            for s in scene.samples}


def reliability_report(view_dirs, reliefs: dict, texel_spacing_m: float, names: dict | None = None) -> list:
    """Per slot of ``reliefs`` ({slot: metres}): the predicted height error and reliable minimum
    elevation, and how many of the configurations (view directions, world frame) view below it,
    with a one-line warning when any does."""
    if not texel_spacing_m > 0:
        raise RigTwinError(f"texel spacing must be > 0 m, got {texel_spacing_m}")
    el = np.degrees(np.arcsin(np.clip([np.asarray(v, float)[2] for v in view_dirs], -1, 1)))
    out = []
    for slot in sorted(reliefs):
        r_tex = reliefs[slot] / texel_spacing_m
        e_min = predicted_reliable_min_elevation_deg(r_tex)
        below = int(np.sum(el < e_min))
        name = (names or {}).get(slot, f"slot {slot}")
        rec = {"slot": slot, "name": name, "relief_rms_mm": reliefs[slot] * 1e3, "relief_rms_texel": r_tex,
               "predicted_height_error_texel": predicted_height_error_texel(r_tex),
               "predicted_reliable_min_elevation_deg": e_min, "configurations_below": below,
               "fraction_below": below / len(el) if len(el) else 0.0, "warning": None}
        if below:
            rec["warning"] = (f"{name}: {below} of {len(el)} configurations ({rec['fraction_below']:.0%}) view below "
                              f"{e_min:.0f} deg, where registration is predicted over {REGISTRATION_BOUND_TEXEL} texel "
                              f"(relief {rec['relief_rms_mm']:.3f} mm RMS)")
        out.append(rec)
    return out
