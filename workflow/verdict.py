"""The verdict of `rigtwin validate`: is the user's protocol ready for a 48-hour run?

Every check gives pass, limited, warn or fail, and says what it is about (``kind``): the
PROTOCOL (a fault of the plan the operator is about to run: fix it), the PRESET (the twin's
rendering at this preset cannot show the figure good enough: not a fault of the protocol, shown
as "limited by preset" and no warning) or the SOFTWARE (a figure worse than the preset is known
to reach: a regression). The verdict is the worst of pass, warn and fail; limited counts as pass.
Checks:
- protocol (plan, on every configuration): duration against the budget, swept collisions,
  clearance against the safety margin, velocity / acceleration / jerk ratios: fail when broken;
  each sample's predicted reliable elevation against the views the pattern spends below it: warn;
- the emulated run (every stop): every unit reached, and the session's time against the plan's
  timeline (run.json timeline_rel_err, the twin camera's compute excluded): pass within
  TIMELINE_PASS, warn within TIMELINE_WARN, fail beyond;
- exposure coverage (twin.simulator.exposure, every configuration): warn when some
  configuration's bracket clips or leaves pixels in the noise floor (with the bracket that would
  fix it); fail when the Spectralon, which anchors every reflectance, clips in the shortest shot;
- calibration and reconstruction figures: the whole protocol's estimate and 90 % interval
  (workflow.subset) against a real capture's bound (CAPTURE_BOUNDS, an assumption stated per
  figure) and against what the preset reaches on the default scene and the thesis protocol
  (PRESET_FLOORS, measured; PRESET_BOUNDS about 1.5 x: above it and above the capture bound,
  a regression, fail). Within the capture bound: pass. Above it where the preset's own floor is above it too: limited by
  preset. Above it where the preset's floor is not: warn, a problem of the protocol (or of the
  scene). An interval across the bound, the floor under it: warn, not shown either way (render
  more configurations).
``--thresholds FILE`` bounds replace a figure's preset bound (or add a check of any figure).
"""
from __future__ import annotations

import math
from pathlib import Path

from twin.planner.reliability import HEIGHT_BOUND_TEXEL
from twin.simulator.scene import DEFAULT_SCENE

ORDER = {"pass": 0, "limited": 0, "warn": 1, "fail": 2}
STATUSES = ("pass", "limited", "warn", "fail")
TIMELINE_PASS = 0.02  # |measured / predicted - 1| of the session (issue 19: the plan's timeline holds to 2 %)
TIMELINE_WARN = 0.10  # up to this a loaded host (its stalls magnified by the time scale) explains it
LIMIT_RATIO_MAX = 1.0 + 1e-5  # ratios are resolved to 1e-5 (twin.planner.plan_report)

# (figure, label, unit, capture bound, why the capture bound): the capture bounds are assumptions
# of what a real capture needs, with the reason
CAPTURE_BOUNDS = [
    ("focal_rel_err", "focal length relative error", "", 2e-3,
     "0.2 %: 1 px of scale error across a 4 cm extract at 800 texels"),
    ("principal_point_err_px", "principal point error", "px (full resolution)", 5.0,
     "5 px at full resolution moves a ray by about 0.01 deg"),
    ("reproj_rms_px", "reprojection RMS", "px", 0.5, "half a pixel (OpenCV's usual bar for a good calibration)"),
    ("pose_rot_err_deg", "pose rotation error (max)", "deg", 0.1,
     "0.1 deg: 0.07 mm at the holder's corner, under 1.5 texels"),
    ("pose_trans_err_mm", "pose translation error (max)", "mm", 0.1, "0.1 mm: 2 texels of 50 um"),
    ("frame_detect_failures", "frame detection failures", "configurations", 0,
     "a configuration without a pose is lost from the BTF"),
    ("colour_deltaE2000_mean", "colour dE2000 (mean)", "", 2.0, "dE 2: barely noticeable side by side"),
    ("reflectance_rel_rms", "reflectance relative RMS", "", 0.05, "5 %: the thesis's PCA/neural model errors are of this order"),
    ("registration_rms_texel", "registration RMS with the heightfield", "texel", 0.5,
     "half a texel: texels of different images stay the same point"),
    ("height_rms_texel", "height RMS", "texel", 1.0, "one texel spacing"),
]

# what each preset reaches on the default scene and the thesis protocol (its floor: the figure its
# scale and spp give where the protocol has no problem), measured with `rigtwin validate --preset
# NAME` (docs/experiments/validate_verdict.md); a figure whose capture bound is below the preset's
# floor cannot be shown good enough at that preset ("limited by preset"). None: not measured.
PRESET_FLOORS = {
    # ci: measured on another protocol than the user's (fibonacci 8 x 8, 42 configurations, all
    # rendered: `rigtwin validate --preset ci --pattern fibonacci --n-views 8 --n-lights 8 --render
    # all`, 2026-12-24, validate_verdict.md): reflectance, registration and pose over its 24
    # configurations viewed above every default sample's reliable elevation (26 deg) and the frame
    # reach, where the protocol has no problem; height, calibration and colour its session's
    # (the calibration stages are the rig's, the same renders in every protocol at one seed)
    # (the calibration figures: the thesis ci run of 2026-12-25 with the target views at 16 spp,
    # stage_spp; at 4 spp they were 3.71e-4, 0.431 px, 0.0715 px: a good draw of a 0.5-11.9 px spread
    # over render seeds, docs/experiments/stage_fidelity.md)
    "ci": {"focal_rel_err": 7.09e-4, "principal_point_err_px": 2.93, "reproj_rms_px": 0.0362,
           "pose_rot_err_deg": 0.243, "pose_trans_err_mm": 3.78, "frame_detect_failures": 0,
           "colour_deltaE2000_mean": 0.280, "reflectance_rel_rms": 0.163, "registration_rms_texel": 0.423,
           "height_rms_texel": 0.399},
    # mid: measured on the 55-configuration miniature of the thesis pattern (8 views x 4 lights,
    # 2026-12-19), before validate rendered the user's own protocol
    "mid": {"focal_rel_err": 1.37e-4, "principal_point_err_px": 2.46, "reproj_rms_px": 0.037, "pose_rot_err_deg": 0.032,
            "pose_trans_err_mm": 0.52, "frame_detect_failures": 0, "colour_deltaE2000_mean": 0.278,
            "reflectance_rel_rms": 0.175, "registration_rms_texel": 0.546, "height_rms_texel": 0.263},
    "full": {},
}

FULL_SCALE_FRAME_REACH_DEG = 5.0
"""lowest view elevation at which process finds the frame in a full-scale (8688 x 5792) modeling
shot: below it a real capture loses the configuration's pose too (a protocol problem). Measured on
the thesis plan's views at 5.0 to 24.4 deg (benchmarks/frame_reach.py, 4 spp: all 12 targets at
every view); nothing lower was measured, so lower views count as out of reach"""
FRAME_REACH_SOURCE = "benchmarks/frame_reach.py (docs/experiments/validate_verdict.md, 'Frame detection reach')"

PROTOCOL_DEPENDENT = frozenset({"reflectance_rel_rms", "registration_rms_texel", "height_rms_texel"})
"""figures that grow with a protocol's low views (registration, and the photometric heights and
reflectance from them): the floors were measured where the protocol has no problem, so on a protocol
that views below a sample's reliable elevation a figure above the preset's bound is that problem
(the reliability checks name it), not a regression"""
POSE_FIGURES = ("pose_rot_err_deg", "pose_trans_err_mm")
"""the worst pose of the rendered configurations: taken over those within the preset's frame reach
(below it the few found are the preset's, validate.frame_reach)"""

COUNT_FIGURES = frozenset({"frame_detect_failures"})
"""figures that count rare events (workflow.subset's 'total' estimate): none seen passes, whatever
the interval's top end (0 of K rendered cannot exclude a few in the protocol at any K < N)"""

BOUND_HEADROOM = 1.5
"""a preset's regression bound over its floor (seeded, so the same code gives the same figures:
the headroom is for a changed pattern, not noise)"""
BOUND_OVERRIDES = {
    # one frame-detection failure allowed where none or few were measured (ci's principal point
    # now takes the headroom: at 16 spp its seeds spread 0.7-6.2 px, stage_fidelity.md)
    "ci": {"frame_detect_failures": 5},
    "mid": {"frame_detect_failures": 1},
}
PRESET_BOUNDS = {name: dict({k: BOUND_HEADROOM * v for k, v in floors.items()}, **BOUND_OVERRIDES.get(name, {}))
                 for name, floors in PRESET_FLOORS.items()}
"""what each preset is known to reach, with headroom: the bound above which a figure on the default
scene is a regression (``full``: not measured, the capture bounds only)"""


def _num(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def check(name, label, value, status, bound, unit="", note="", kind="protocol", interval=None) -> dict:
    return {"name": name, "label": label, "value": value, "status": status, "bound": bound, "unit": unit,
            "note": note, "kind": kind, "interval": interval}


def protocol_checks(plan: dict, budget_s, safety_margin_m) -> list:
    out = []
    dur = plan.get("total_duration_s")
    if _num(dur) and _num(budget_s):
        out.append(check("total_duration_s", "capture duration", dur / 3600, "pass" if dur <= budget_s else "fail",
                         f"<= {budget_s / 3600:g} h budget", "h"))
    c = plan.get("collisions")
    out.append(check("collisions", "swept collisions", c, "pass" if c == 0 else "fail", "0"))
    m = plan.get("min_clearance_m")
    if _num(m):
        out.append(check("min_clearance_m", "minimum clearance", m * 1e3,
                         "pass" if m >= safety_margin_m else "fail", f">= {safety_margin_m * 1e3:g} mm safety margin", "mm"))
    ratios = [plan.get(k) for k in ("max_velocity_ratio", "max_acceleration_ratio", "max_jerk_ratio")]
    if all(_num(r) for r in ratios):
        out.append(check("max_limit_ratio", "velocity / acceleration / jerk ratio (max)", max(ratios),
                         "pass" if max(ratios) <= LIMIT_RATIO_MAX else "fail", "<= 1 of the limits",
                         note=" / ".join(f"{r:.3g}" for r in ratios)))
    return out


def run_checks(run: dict) -> list:
    out = []
    done = (run.get("completed"), run.get("total"))
    cal = (run.get("calibration_completed"), run.get("calibration_total"))
    ok = done[0] == done[1] and (cal[1] is None or cal[0] == cal[1])
    out.append(check("completed", "emulated run", f"{done[0]} of {done[1]} configurations, {cal[0]} of {cal[1]} "
                     "calibration stages", "pass" if ok else "fail", "all"))
    e = run.get("timeline_rel_err")
    if _num(e):
        st = "pass" if abs(e) <= TIMELINE_PASS else "warn" if abs(e) <= TIMELINE_WARN else "fail"
        out.append(check("timeline_rel_err", "session time against the plan's timeline", 100 * e, st,
                         f"within +-{100 * TIMELINE_PASS:g} % (warn to {100 * TIMELINE_WARN:g} %)", "%",
                         f"measured {run.get('measured_duration_s', 0):.0f} s, predicted "
                         f"{run.get('predicted_duration_s', 0):.0f} s (virtual, operator time left out; the twin "
                         "camera's compute excluded)"))
    else:
        out.append(check("timeline_rel_err", "session time against the plan's timeline", None, "warn",
                         f"within +-{100 * TIMELINE_PASS:g} %", note="not measured (a resumed or unfinished run)"))
    return out


def reliability_checks(plan: dict) -> list:
    """Each sample's predicted registration on the protocol's configurations (twin.planner.reliability,
    from its relief and, with a scene, its height map): those predicted over half a texel."""
    out = []
    for r in plan.get("reliability") or []:
        below = r.get("configurations_below") or 0
        # a shallow sample's other end: its gloss gates the shading out and its heights stay the plane
        e_gated, below_gated = r.get("predicted_reliable_min_elevation_deg_gated"), r.get("configurations_below_gated")
        gated = e_gated is not None and bool(below_gated)
        if below:
            note = (f"{r['fraction_below']:.0%} of the configurations are predicted to register over half a texel "
                    f"(relief {r['relief_rms_mm']:.3f} mm RMS; reliable down to "
                    f"{r['predicted_reliable_min_elevation_deg']:.0f} deg): drop or accept them")
        elif gated:
            note = (f"{below_gated} configurations are predicted to register over half a texel if its gloss gates the "
                    f"shading out (its heights then stay the plane; reliable down to {e_gated:.0f} deg): "
                    f"drop or accept them")
        else:
            note = "every configuration predicted under half a texel"
        out.append(check(f"reliable_elevation.{r['name']}", f"{r['name']}: configurations predicted over half a texel",
                         max(below, below_gated or 0), "warn" if below or gated else "pass",
                         f"none (reliable down to {r['predicted_reliable_min_elevation_deg']:.0f} deg"
                         + (f"; {e_gated:.0f} if gated)" if e_gated is not None else ")"), "configurations", note))
        if "height_warning" in r:  # plans from before the design-aware model have no height check
            h = r["predicted_height_error_texel"]
            out.append(check(f"height_design.{r['name']}", f"{r['name']}: height error the design allows", h,
                             "warn" if r["height_warning"] else "pass", f"<= {HEIGHT_BOUND_TEXEL:g} texel RMS (predicted)", "texel",
                             r["height_warning"] or f"{r.get('height_path', 'refined')} heights"))
    return out


def frame_reach_checks(reach, preset: str) -> list:
    """The configurations viewed below the frame detection's reach (validate.frame_reach): below a
    full-scale capture's, a protocol problem (warn: a real capture loses their poses too); below only
    the preset's, the preset's limit (limited: their rendered configurations' lost frames are not
    counted against the software, workflow.validate.per_configuration_values)."""
    if not reach:
        return []
    out = []
    full, pr = reach.get("full_scale_reach_deg"), reach.get("preset_reach_deg")
    if full is not None:
        n = len(reach["below_full_scale_ids"])
        out.append(check("frame_reach_capture", "views below a full-scale capture's frame detection reach", n,
                         "warn" if n else "pass", f"none below {full:g} deg", "configurations",
                         (f"configurations {_ids(reach['below_full_scale_ids'])} view below {full:g} deg, where the "
                          f"frame targets are not found even at full scale ({reach['source']}): a real capture loses "
                          "their poses; drop them or raise them") if n else
                         f"the lowest view, {reach['lowest_view_deg']:.1f} deg, is within reach ({reach['source']})"))
    if pr is not None:
        n, shot, lost = (len(reach["below_preset_ids"]), reach["rendered_below_preset"],
                         reach["rendered_below_preset_lost"])
        out.append(check("frame_reach_preset", f"views below preset {preset}'s frame detection reach", n,
                         "limited" if n else "pass", f"none below {pr:g} deg", "configurations",
                         (f"{n} configurations view below {pr:g} deg, where preset {preset}'s scale does not resolve "
                          f"the frame targets ({reach['source']}); of the {len(shot)} rendered, {len(lost)} lost "
                          "the frame (not counted as failures of the software)"
                          + (f"; a full-scale capture finds it down to {full:g} deg" if full is not None else ""))
                         if n else "every view within the preset's reach", kind="preset" if n else "protocol"))
    return out


def spectralon_check(exposure) -> list:
    sp = (exposure or {}).get("spectralon")
    if not sp:
        return []
    ok = sp["status"] == "ok"
    return [check("spectralon_exposure", "Spectralon stage exposure (clipped share of its pixels, shortest shot)",
                  sp["clipped"], "pass" if ok else "fail", "clipped <= 0.001, noise floor <= 0.01",
                  note=("the reflectance anchor holds" if ok else
                        f"the bracket {sp['exposures_s'][0]:.3g} .. {sp['exposures_s'][-1]:.3g} s "
                        f"{'clips' if sp['clipped'] and sp['clipped'] > 0.001 else 'leaves in the noise floor'} "
                        f"the Spectralon (clipped {sp['clipped']:.3g}, noise floor {sp['noisy']:.3g}): every "
                        "reflectance is anchored on it; shorten the bracket"))]


def _ids(ids, n: int = 8) -> str:
    """A list of configuration ids, the first n and how many more."""
    ids = list(ids)
    if not ids:
        return "none"
    return ", ".join(map(str, ids[:n])) + (f" and {len(ids) - n} more ({len(ids)} configurations)" if len(ids) > n else "")


def exposure_check(exposure) -> list:
    if not exposure:
        return [check("exposure", "exposure coverage", None, "warn", "checked", note="no exposure check in this run")]
    n_fail = len(exposure["failing_configurations"])
    note = ""
    b = exposure.get("suggested_bracket")
    if b:
        clip = exposure.get("clipping_configurations") or []
        noisy = [c for c in exposure["failing_configurations"] if c not in clip]
        note = (f"clipping in the shortest exposure: {_ids(clip)}; noise floor: {_ids(noisy)}. "
                f"Suggested bracket {b['shortest_s']:.3g} .. {b['longest_s']:.3g} s in {b['n_shots']} shots "
                f"({b['hours_added']:+.2f} h)")
    return [check("exposure", "exposure coverage (configurations failing)", n_fail,
                  "pass" if exposure["status"] == "ok" else "warn",
                  f"clipped <= {exposure['max_clipped']:g}, below SNR {exposure['noise_snr']:g} <= "
                  f"{exposure['max_noisy']:g} of each sample's pixels", f"of {exposure['n_checked']}", note)]


def figure_checks(figures: dict, preset: str, overrides: dict, estimates: dict | None = None,
                  reference_scene: bool = True, protocol_problem: bool = False, notes: dict | None = None) -> list:
    """CAPTURE_BOUNDS figures: the whole protocol's estimate and interval where the figure is
    estimated from the subset (``estimates``), else the measured figure. ``reference_scene``: the
    scene the preset's floors were measured on (the default): only there is a figure above the
    preset's bound a regression of the software; on another scene it is the scene's or the
    protocol's (a --thresholds bound is a regression bound on any scene). ``protocol_problem``:
    the protocol views below a sample's reliable elevation (PROTOCOL_DEPENDENT). ``notes``: a
    figure's provenance, put before its note."""
    out = []
    bounds = PRESET_BOUNDS.get(preset, {})
    floors = PRESET_FLOORS.get(preset, {})
    for name, label, unit, cap, why in CAPTURE_BOUNDS:
        est = (estimates or {}).get(name)
        v = est["value"] if est else figures.get(name)
        lo, hi = (est["low"], est["high"]) if est else (v, v)
        interval = [lo, hi] if est else None
        pb = overrides.get(name, {}).get("max", bounds.get(name))
        floor = floors.get(name)
        if not _num(v):
            out.append(check(name, label, v, "warn", f"capture <= {cap:g}", unit, "not measured"))
            continue
        where = (f"the whole protocol's estimate, 90 % interval {lo:.3g} .. {hi:.3g} from "
                 f"{est['n_rendered']} rendered configurations; " if est else "") + (notes or {}).get(name, "")
        regression_here = reference_scene and not (protocol_problem and name in PROTOCOL_DEPENDENT)
        if hi <= cap:
            st, kind, note = "pass", "protocol", where + why
        elif name in COUNT_FIGURES and v == 0:  # none seen: the interval's top is what 0 of n cannot exclude
            st, kind, note = "pass", "protocol", (f"{where}none of the rendered configurations within the preset's "
                                                  f"reach showed one; the interval's top end is the sampling's "
                                                  f"(0 of {est['n_rendered'] if est else 'the'} rendered), not a "
                                                  "failure seen: a preset with more configurations lowers it")
        elif pb is not None and v > pb and (regression_here or name in overrides):
            st, kind, note = "fail", "software", (f"{where}above a capture's bound and above what preset {preset} "
                                                  f"reaches ({pb:g}): a regression")
        elif floor is not None and floor > cap:
            st, kind, note = "limited", "preset", (f"{where}limited by preset {preset}: its own floor {floor:g} on the "
                                                   f"default protocol is above a capture's {cap:g} ({why})")
        elif lo > cap:
            st, kind, note = "warn", "protocol", (f"{where}above what a capture needs ({why}) where preset {preset} "
                                                  f"reaches {floor:g}: a problem of the protocol or scene"
                                                  if floor is not None else f"{where}above what a capture needs ({why})")
        else:
            st, kind, note = "warn", "protocol", (f"{where}the interval spans a capture's bound {cap:g}: not shown either "
                                                  "way (a preset with more configurations narrows it)")
        bound = (f"preset <= {pb:g}; " if pb is not None else "") + f"capture <= {cap:g}"
        out.append(check(name, label, v, st, bound, unit, note, kind, interval))
    return out


def threshold_checks(failures, thresholds, known) -> list:
    """--thresholds bounds of figures not among the figure checks (known names)."""
    bad = {f[0]: f for f in failures}
    out = []
    for name, b in (thresholds or {}).items():
        if name in known:
            continue
        f = bad.get(name)
        txt = " and ".join(f"{k} {v:g}" for k, v in b.items())
        out.append(check(name, name, f[1] if f else None, "fail" if f else "pass", txt, "",
                         f[2] if f else "--thresholds"))
    return out


def is_reference_scene(scene) -> bool:
    """Whether a summary's scene is the one PRESET_FLOORS were measured on."""
    try:
        return scene is not None and Path(scene).resolve() == Path(DEFAULT_SCENE).resolve()
    except OSError:
        return False


def verdict(summary: dict, rig, thresholds=None, failures=()) -> dict:
    """{'verdict': pass|warn|fail, 'checks': [...]} of a validate summary."""
    st = summary["stages"]
    plan, run, ev = st["plan"]["figures"], st["run"]["figures"], st["evaluate"]["figures"]
    checks = protocol_checks(plan, rig.protocol.budget_hours * 3600.0, rig.geometry.safety_margin)
    checks += reliability_checks(plan)
    checks += run_checks(run)
    checks += frame_reach_checks(summary.get("frame_reach"), summary["preset"]["name"])
    checks += exposure_check(summary.get("exposure"))
    checks += spectralon_check(summary.get("exposure"))
    thresholds = thresholds or {}
    ev, notes = dict(ev), {}
    within = (summary.get("frame_reach") or {}).get("pose_within_reach") or {}
    for name in POSE_FIGURES:
        if _num(within.get(name)):
            notes[name] = (f"the worst of the {within['n']} rendered configurations within the preset's frame reach "
                           f"(of all: {ev.get(name):.3g}); " if _num(ev.get(name)) else "")
            ev[name] = within[name]
    problem = any(c["status"] != "pass" for c in checks if c["name"].startswith("reliable_elevation."))
    figs = figure_checks(ev, summary["preset"]["name"], thresholds, summary.get("estimates"),
                         reference_scene=is_reference_scene(summary.get("scene")), protocol_problem=problem,
                         notes=notes)
    # a --thresholds min bound on a figure check, or a max one that the figure breaks
    bad = {f[0] for f in failures}
    for c in figs:
        if c["name"] in bad:
            c["status"], c["note"] = "fail", "--thresholds bound exceeded"
    checks += figs
    checks += threshold_checks(failures, thresholds, {c["name"] for c in figs})
    worst = max((c["status"] for c in checks if c["status"] != "limited"), key=ORDER.get, default="pass")
    return {"verdict": worst, "counts": {k: sum(c["status"] == k for c in checks) for k in STATUSES}, "checks": checks}


def verdict_line(v: dict) -> str:
    n = v["counts"]
    bad = [c["label"] for c in v["checks"] if c["status"] == "fail"]
    warn = [c["label"] for c in v["checks"] if c["status"] == "warn"]
    lim = [c["label"] for c in v["checks"] if c["status"] == "limited"]
    line = (f"verdict: {v['verdict'].upper()} ({n['pass']} pass, {n.get('limited', 0)} limited by preset, "
            f"{n['warn']} warn, {n['fail']} fail)")
    if bad:
        line += "; fail: " + ", ".join(bad)
    if warn:
        line += "; warn: " + ", ".join(warn)
    if lim:
        line += "; limited by preset: " + ", ".join(lim)
    return line
