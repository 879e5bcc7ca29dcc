"""What the process stage will be able to do with a capture's design, known before the capture.

The plan (``rigtwin plan``, ``rigtwin validate``) predicts each sample's height error and reliable
view elevation (twin.planner.reliability); how good they are depends on which height refinements
the process stage can run on the design, decided here by the pipeline's own rules on the planned
directions and the rig's camera:

- the photometric refinement (pipeline.photometric.refine_btf_height): at least
  PS_DEFAULTS["min_observations"] configurations pass ``select_observations`` and their lights
  span three dimensions (``light_spread`` >= PS_DEFAULTS["min_light_spread"]); for a sample the
  stereo gives the plane, PS_DEFAULTS["min_observations_shallow"] of them;
- the multi-view refinement (pipeline.mvs_refine): the stereo's images have
  MVS_MIN_PX_PER_TEXEL or more pixels per texel (``stereo_px_per_texel`` of the camera's nominal
  pixels per texel: texel spacing x focal length / pixel pitch x image scale / camera distance).

``scale`` is the image scale of a twin session (``rigtwin simulate --scale``): 1 is the rig's camera.
"""
from __future__ import annotations

import numpy as np

from pipeline.blur import image_blur_var_px
from pipeline.btf_io import MANIFEST, read_manifest
from pipeline.height_forecast import forecast_height_error, image_blur_texel2
from pipeline.mvs_refine import MVS_MIN_PX_PER_TEXEL, stereo_px_per_texel
from pipeline.photometric import PS_DEFAULTS, light_spread, select_observations
from pipeline.process_options import ProcessOptions
from twin.errors import RigTwinError
from twin.planner.physical import load_physical, physical_beside_or_default
from twin.planner.reliability import FORECAST_PATHS, Design, height_path, photometric_check, reliability_report

PS_RULES = (f"view >= {PS_DEFAULTS['min_view_elevation_deg']:g} deg, light >= {PS_DEFAULTS['min_light_elevation_deg']:g} "
            f"deg, half vector outside {PS_DEFAULTS['specular_cone_deg']:g} deg of the zenith")


def nominal_px_per_texel(rig, texel_spacing_m: float, scale: float = 1.0) -> float:
    """Pixels per texel of the rig's camera at its arm's distance, from the lens and the pitch (the
    calibrated focal length differs by the focus; pipeline.process uses the calibrated one)."""
    if not (scale > 0 and texel_spacing_m > 0):
        raise RigTwinError(f"scale and texel spacing must be > 0, got {scale}, {texel_spacing_m}")
    cam = rig.camera
    return texel_spacing_m * cam.focal_length / cam.pixel_pitch * scale / rig.arms["camera"].distance


def capture_design(light_dirs, view_dirs, rig, texel_spacing_m: float, scale: float = 1.0) -> tuple:
    """(twin.planner.reliability.Design, record): the record holds the photometric check
    (reliability.photometric_check: its count, spread, warning) and the stereo's pixels per texel."""
    sel = select_observations(light_dirs, view_dirs, PS_DEFAULTS)
    spread = light_spread([light_dirs[k] for k in sel])
    photo = photometric_check(sel.size, len(light_dirs), PS_DEFAULTS["min_observations"], PS_RULES,
                              light_spread=spread, min_light_spread=PS_DEFAULTS["min_light_spread"])
    photo["passing_indices"] = [int(k) for k in sel]  # into light_dirs / view_dirs
    px = nominal_px_per_texel(rig, texel_spacing_m, scale)
    spx = stereo_px_per_texel(px)
    mvs_ok = spx >= MVS_MIN_PX_PER_TEXEL
    why = [photo["why_not"]] if photo["why_not"] else []
    shallow_ok = photo["ok"] and sel.size >= PS_DEFAULTS["min_observations_shallow"]
    if photo["ok"] and not shallow_ok:
        why.append(f"{sel.size} configurations pass the photometric rules, under the "
                   f"{PS_DEFAULTS['min_observations_shallow']} a sample the stereo gives the plane needs (a fit with one "
                   f"spare observation cannot show its gloss): such a sample keeps the plane")
    if not mvs_ok:
        why.append(f"{spx:.2f} px per texel in the stereo's images at image scale {scale:g}, under the "
                   f"{MVS_MIN_PX_PER_TEXEL:g} the multi-view refinement needs")
    rec = {"scale": scale, "photometric": photo, "px_per_texel": px, "stereo_px_per_texel": spx,
           "mvs_min_px_per_texel": MVS_MIN_PX_PER_TEXEL, "multiview": mvs_ok, "photometric_shallow": shallow_ok}
    return Design(photometric=photo["ok"], multiview=mvs_ok, why_not=tuple(why), photometric_shallow=shallow_ok), rec


def pilot_normal_weights(btf_dir, rig) -> tuple:
    """({slot: the normal weight the gloss gate gave the sample}, [the configuration ids its
    refinement used]) from a processed BTF of the same samples (BTF_DIR/manifest.json,
    heightfield.refine: a pilot of the design's configurations passing the photometric rules,
    ``rigtwin plan --pilot``); its windows are the physical description's slots in order
    (pipeline.grid.holder_grid). Errors name the file and what is missing: no finished manifest,
    no refinement, a refinement that did not run."""
    path = f"{btf_dir}/{MANIFEST}"
    ref = (read_manifest(btf_dir).get("heightfield") or {}).get("refine")
    if not ref:
        raise RigTwinError(f"{path}: no heightfield.refine record (processed without the photometric refinement?)")
    if ref.get("reason"):
        raise RigTwinError(f"{path}: the pilot's photometric refinement did not run: {ref['reason']}")
    slots = list(load_physical(physical_beside_or_default(rig), check_names=False).slots)
    wins = ref.get("windows") or []
    if len(wins) != len(slots):
        raise RigTwinError(f"{path}: {len(wins)} refined windows for the {len(slots)} holder slots {slots}: "
                           "a pilot of another holder")
    out = {}
    for slot, w in zip(slots, wins):
        x = w.get("normal_weight")
        if x is None or not 0.0 <= float(x) <= 1.0:
            raise RigTwinError(f"{path}: window of slot {slot} has no normal_weight in [0, 1] (got {x!r})")
        out[int(slot)] = float(x)
    return out, [int(i) for i in ref.get("configurations") or []]


PILOT_IDS_LISTED = 40  # more passing configurations than this: the ids are in plan_details.json only


def pilot_notes(reliability, photometric: dict, pilot=None, pilot_ids=None) -> list:
    """What `rigtwin plan` and `rigtwin validate` say of the gloss gate's pilot: [(is a warning,
    line)]. With a pilot (``pilot`` its folder, ``pilot_ids`` the configurations its refinement
    used, ``pilot_normal_weights``), a warning when they are not the design's passing ones; without
    one, where a shallow sample has two ends, how to make one."""
    ids = photometric["passing_ids"]
    if pilot_ids is not None:
        if sorted(pilot_ids) == sorted(ids):
            return []
        return [(True, f"pilot {pilot}: its refinement used configurations {','.join(map(str, pilot_ids))}, not this "
                       f"design's {len(ids)} passing ones: its gloss gate judged another design")]
    if not any(r.get("predicted_reliable_min_elevation_deg_gated") is not None for r in reliability or []):
        return []
    listed = ",".join(map(str, ids)) if len(ids) <= PILOT_IDS_LISTED else "in plan_details.json photometric.passing_ids"
    return [(False, f"the gloss gate decides between a shallow sample's two ends: a pilot of the {len(ids)} "
                    f"configurations passing the photometric rules (ids {listed}; a twin session: rigtwin simulate "
                    "--configs those ids), processed, gives it one (--pilot BTF_DIR)")]


def plan_design_report(configurations, rig, reliefs: dict | None = None, names: dict | None = None,
                       scale: float = 1.0, shapes: dict | None = None, normal_weights: dict | None = None) -> tuple:
    """What `rigtwin plan` and `rigtwin validate` report of a plan's design: (the per-slot
    reliability prediction on it, twin.planner.reliability.reliability_report, None without
    ``reliefs`` {slot: m}; the photometric check's record; the rest of ``capture_design``'s record)
    of ``configurations`` (the plan's, each with light_dir and view_dir) at image ``scale``;
    ``shapes`` {slot: twin.planner.reliability.ReliefShape}: the samples' height maps, where known;
    ``normal_weights`` {slot: w}: the gloss gate's outcome where a pilot measured it
    (``pilot_normal_weights``). The photometric record's ``passing_ids``: the configurations that
    pass its rules (a pilot's)."""
    spacing = load_physical(physical_beside_or_default(rig), check_names=False).texel_spacing
    design, rec = capture_design([c.light_dir for c in configurations], [c.view_dir for c in configurations], rig,
                                 spacing, scale)
    photometric = rec.pop("photometric")
    photometric["passing_ids"] = sorted(int(configurations[k].id) for k in photometric.pop("passing_indices"))
    forecasts = height_forecasts(configurations, rig, reliefs, spacing, design, shapes, scale)
    reliability = None if reliefs is None else reliability_report([c.view_dir for c in configurations], reliefs,
                                                                   spacing, names, design, shapes, normal_weights,
                                                                   forecasts)
    return reliability, photometric, rec


def height_forecasts(configurations, rig, reliefs: dict | None, spacing: float, design, shapes: dict | None,
                     scale: float = 1.0, *, demosaic: str = ProcessOptions.demosaic,
                     lam: float = ProcessOptions.height_refine_lambda) -> dict:
    """{slot: pipeline.height_forecast.forecast_height_error} for each slot of ``reliefs`` whose
    path on ``design`` is one of twin.planner.reliability.FORECAST_PATHS and whose height map
    ``shapes`` has: the design's configurations through the process stage's photometric steps at
    the rig camera's blur at image ``scale`` (the process defaults' demosaicing and lambda)."""
    out = {}
    todo = [slot for slot in (shapes or {}) if reliefs is not None and slot in reliefs
            and height_path(reliefs[slot] / spacing, design) in FORECAST_PATHS]
    if not todo:
        return out
    blur = image_blur_texel2(image_blur_var_px(rig.camera, max(1, int(round(rig.camera.width_px * scale))), demosaic),
                             nominal_px_per_texel(rig, spacing, scale))
    lights, views = [c.light_dir for c in configurations], [c.view_dir for c in configurations]
    for slot in todo:
        shape = shapes[slot]
        f = forecast_height_error(resample_to_texels(shape.height_m, shape.pixel_m, spacing), lights, views, blur, lam)
        if f is not None:
            out[slot] = f
    return out


def resample_to_texels(height_m, pixel_m: float, spacing: float):
    """A height map (m, ``pixel_m`` per pixel) in texel units on the texel grid of ``spacing``."""
    from scipy.ndimage import zoom

    h = np.asarray(height_m, float) / spacing
    r = pixel_m / spacing
    return h if abs(r - 1.0) < 1e-9 else zoom(h, r, order=1)
