"""Leave-one-session-out check of the plan's reliability model on the geometry sessions (issue 38).

Reads OUT/sessions.json and each session's eval.json and btf/manifest.json
(benchmarks/geometry_sessions.py). For each session held out, the constants of
twin.planner.reliability are fitted on the other sessions as benchmarks/reliability_fit.py fits
them:

- per height path (twin.planner.reliability.height_path: which refinements the session's design
  allows, pipeline.capture_design, and whether the stereo keeps the relief) its fraction, the
  mean height error / relief of the samples that took it: HEIGHT_ERROR_FRACTION (kept, both
  refinements), LOWRES_ERROR_FRACTION (kept, photometric under a pixel per texel; with the
  scene's height map, as `rigtwin plan --scene` has it, LOWRES_FORECAST_GAIN instead: the mean
  height error / pipeline.height_forecast's figure for the session's design),
  STEREO_ERROR_FRACTION (kept, neither); a shallow sample without
  the photometric refinement keeps the plane (error = relief, nothing fitted);
- SHALLOW_ERROR_FRACTION and LOWRES_SHALLOW_ERROR_FRACTION (a shallow sample refined as far as
  the gloss gate lets its normals in, h = relief (1 - w (1 - f)), w the normal weight the process
  stage recorded): the mean of 1 - (1 - h / relief) / w over the samples with w >= 0.5;
- REGISTRATION_GAIN and REGISTRATION_GAIN_REFINED (where both refinements worked on the relief,
  twin.planner.reliability.FULLY_REFINED_PATHS): the views below 60 deg, each set's gain by least
  squares through the origin of registration on F height_err / tan(e), F the view's share of the
  error in the texels it sees (twin.planner.reliability.ReliefShape on the scene's height map and
  the plan's view direction: what `rigtwin plan --scene` computes), POSE_FLOOR_TEXEL from the views
  at or above 75 deg with the fitted height part taken out in quadrature (RMS)
  (reliability_fit.fit_registration).

The held-out session is then predicted with those constants: per sample the height error and
reliable_min_elevation_deg (twin.planner.reliability.reliable_on_views with the fold's constants:
the crossing evaluate's rule finds on the predicted registrations of the session's views),
per view-elevation band the registration (RMS over the samples' configurations in the band,
measured and predicted). A second prediction feeds the held-out session's measured height error
to the registration model alone (which part of a miss is the height model's). The photometric
gate's constants (PS_DEFAULTS max_residual_rel, residual_band_factor) cannot be refitted
without reprocessing: per session and sample the residual and normal_weight the process stage
recorded (manifest heightfield.refine) are listed, and whether they fall in the band.

Writes OUT/holdout.json; prints the tables (markdown).

Run: .venv/bin/python benchmarks/geometry_holdout.py [--out out/geometry_holdout] [--sessions A,B,...]
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from geometry_sessions import plan_key  # noqa: E402
from reliability_fit import (POSE_BAND_DEG, fit_registration, sample_records, scene_relief_texel,  # noqa: E402
                             scene_shapes)

from pipeline.capture_design import capture_design, height_forecasts  # noqa: E402
from pipeline.evaluate import ELEVATION_BANDS_DEG  # noqa: E402
from pipeline.photometric import PS_DEFAULTS  # noqa: E402
from twin.planner import reliability as rel  # noqa: E402
from twin.planner.physical import DEFAULT_PHYSICAL, load_physical  # noqa: E402
from twin.planner.rig import DEFAULT_RIG, load_rig  # noqa: E402

HEIGHT_BOUND_TEXEL = 0.3      # issue 38's bound on every default sample's height RMS
ELEVATION_TOLERANCE_DEG = 5.0  # issue 38's bound on predicted against measured reliable elevation

CURRENT = rel.constants()
FITTED = tuple(n for n in rel.CONSTANT_NAMES if n not in ("RELIEF_KEPT_TEXEL", "MULTIVIEW_ERROR_FRACTION"))
FULL = rel.FULL_DESIGN
# twin.planner.reliability's constants are fitted on these very sessions, so a fold does not start
# from them: it starts from the constants fitted before issue 38 on two other 1/4 sessions (q4, q4b:
# docs/experiments/grazing_geometry.md) for what its sessions have no data on, and from none for the
# paths that model did not have (a fold whose sessions saw no sample take one predicts nothing for it)
PRE_ISSUE_38 = {"HEIGHT_ERROR_FRACTION": 0.36, "SHALLOW_ERROR_FRACTION": 0.55,
                "REGISTRATION_GAIN": 0.9, "REGISTRATION_GAIN_REFINED": 0.9,
                "POSE_FLOOR_TEXEL": 0.05}  # (one gain for every view)
FOLD_BASE = dict(CURRENT, **{n: PRE_ISSUE_38.get(n) for n in FITTED})

MIN_WEIGHT_FOR_FIT = 0.5  # a shallow sample's fraction is fitted from the ones its gloss gate let in this far


def weight_of(sample: dict) -> float:
    """The normal weight the process stage gave a sample (1 where it recorded none)."""
    w = sample.get("normal_weight")
    return 1.0 if w is None else float(w)


# -- the model with explicit constants: twin.planner.reliability's *_with functions

def predict_reliable(s: dict, k: dict, design=FULL, normal_weight=1.0, height_err=None) -> float | None:
    """The reliable elevation of sample record ``s`` (reliability_fit.sample_records: its relief and
    its views' elevations and F) with the constants ``k``, as `rigtwin plan` predicts it on the
    session's views (twin.planner.reliability.reliable_on_views; ``normal_weight``: as far as the
    gloss gate lets a shallow sample's normals in, 1, matte, is the plan's prediction;
    ``height_err``: the measured one instead of the prediction); None where the fold has no
    constant for the sample's path."""
    h = rel.height_error_with(s["relief"], design, k, normal_weight, s.get("forecast")) if height_err is None \
        else height_err
    path = rel.height_path(s["relief"], design, k["RELIEF_KEPT_TEXEL"])
    if h is None:
        return None
    el = [e for e, _r, _f in s["configs"]]
    f = [x for _e, _r, x in s["configs"]]
    return rel.reliable_on_views(el, h, k, path, f, s.get("curve"))[0]


# -- fitting

def fit_constants(sessions: list, base: dict = FOLD_BASE) -> dict:
    """The fitted constants from sessions (each {"samples": sample_records(...)}, and its
    "design_model", default both refinements): per path (twin.planner.reliability.height_path)
    the mean height error / relief of the samples that took it, the shallow refined ones' fraction
    and floor by least squares; base gives the constants not fitted (RELIEF_KEPT_TEXEL,
    MULTIVIEW_ERROR_FRACTION) and any path no sample took."""
    k = dict(base)
    samples = [s for sess in sessions for s in sess["samples"]]
    paths = {id(s): rel.height_path(s["relief"], sess.get("design_model", FULL), k["RELIEF_KEPT_TEXEL"])
             for sess in sessions for s in sess["samples"]}
    for path, const in rel.PATH_CONSTANT.items():
        took = [s for s in samples if paths[id(s)] == path]
        if const is None or not took or const == "MULTIVIEW_ERROR_FRACTION":
            continue
        if path in rel.SHALLOW_PATHS:
            # the matte end: f from the samples the gloss gate let in, h = r (1 - w (1 - f))
            w = [(s, weight_of(s)) for s in took]
            fs = [1.0 - (1.0 - s["height_err"] / s["relief"]) / x for s, x in w if x >= MIN_WEIGHT_FOR_FIT]
            if fs:
                k[const] = float(np.mean(fs))
        else:
            k[const] = float(np.mean([s["height_err"] / s["relief"] for s in took]))
        if path in rel.FORECAST_PATHS and any(s.get("forecast") for s in took):
            k["LOWRES_FORECAST_GAIN"] = float(np.mean([s["height_err"] / s["forecast"] for s in took
                                                       if s.get("forecast")]))
    k.update(fit_registration(samples, k, paths=paths))
    return k


# -- comparing

def reliable_gap(pred, s) -> float | None:
    """|predicted - measured| reliable elevation (deg); for a bound (every view passed: measured
    at or below the lowest view; the highest failed: at or above the highest) the distance to the
    side of the bound the prediction is on, 0 inside. None without a prediction."""
    if pred is None:
        return None
    st, meas = s["reliable_status"], s["reliable_measured"]
    if st == "measured":
        return abs(pred - meas)
    if st == "lower_bound":
        return max(0.0, pred - s["view_min"])
    if st == "none":
        return max(0.0, s["view_max"] - pred)
    return None


def band_registration(samples, k: dict | None = None, use_measured_height=False, design=FULL) -> list:
    """Per band of ELEVATION_BANDS_DEG: RMS over the samples' configurations in it of the measured
    registration, and (k given) of the predicted one."""
    out = []
    for lo, hi in zip(ELEVATION_BANDS_DEG[:-1], ELEVATION_BANDS_DEG[1:]):
        meas, pred = [], []
        for s in samples:
            h = s["height_err"] if use_measured_height else \
                (rel.height_error_with(s["relief"], design, k, 1.0, s.get("forecast")) if k else None)
            for e, r, f in s["configs"]:
                if r is not None and lo <= e < hi:
                    meas.append(r)
                    if k is not None:
                        path = rel.height_path(s["relief"], design, k["RELIEF_KEPT_TEXEL"])
                        pred.append(None if h is None else float(rel.registration_with(e, h, k, path, f)))
        rec = {"band_deg": [lo, min(hi, 90)], "n": len(meas),
               "measured": float(np.sqrt(np.mean(np.square(meas)))) if meas else None}
        if k is not None:  # none where a sample of the band has no prediction (a path the fold never saw)
            rec["predicted"] = float(np.sqrt(np.mean(np.square(pred)))) if pred and None not in pred else None
        out.append(rec)
    return out


def scale_of(session: dict):
    return (session.get("design") or {}).get("scale")


def loo(sessions: list, base: dict = FOLD_BASE, group=None, now: dict = CURRENT) -> list:
    """One fold per session: constants fitted on the others (``group``: a function of a session;
    then on the others of the same group only, e.g. ``scale_of``), the held-out session's figures."""
    folds = []
    for i, held in enumerate(sessions):
        train = [s for j, s in enumerate(sessions) if j != i and (group is None or group(s) == group(held))]
        if not train:
            continue
        k = fit_constants(train, base)
        design = held.get("design_model", FULL)
        rows = []
        for s in held["samples"]:
            pred = predict_reliable(s, k, design)
            path = rel.height_path(s["relief"], design, k["RELIEF_KEPT_TEXEL"])
            shallow = path in rel.SHALLOW_PATHS
            pred_gated = predict_reliable(s, k, design, 0.0) if shallow else None
            pred_proc = predict_reliable(s, k, design, weight_of(s)) if shallow else pred
            pw = s.get("pilot_weight")
            pred_pilot = (predict_reliable(s, k, design, pw) if pw is not None else None) if shallow else pred
            pred_h = predict_reliable(s, k, design, height_err=s["height_err"])
            pred_now = predict_reliable(s, now, design)
            rows.append({"name": s["name"], "relief": s["relief"], "height_err": s["height_err"],
                         "path": path,
                         "height_err_predicted": rel.height_error_with(s["relief"], design, k, 1.0,
                                                                       s.get("forecast")),
                         "height_forecast": s.get("forecast"),
                         "height_ok": s["height_err"] < HEIGHT_BOUND_TEXEL,
                         "reliable_measured": s["reliable_measured"], "reliable_status": s["reliable_status"],
                         "view_min": s["view_min"], "view_max": s["view_max"],
                         "reliable_predicted": pred, "gap_deg": reliable_gap(pred, s),
                         "normal_weight": s.get("normal_weight"),
                         "reliable_predicted_gated": pred_gated,
                         "reliable_predicted_as_processed": pred_proc,
                         "gap_as_processed_deg": reliable_gap(pred_proc, s),
                         "pilot_weight": pw, "reliable_predicted_pilot": pred_pilot,
                         "gap_pilot_deg": reliable_gap(pred_pilot, s),
                         "reliable_predicted_measured_height": pred_h, "gap_measured_height_deg": reliable_gap(pred_h, s),
                         "reliable_predicted_current": pred_now, "gap_current_deg": reliable_gap(pred_now, s)})
        folds.append({"held_out": held["name"], "fitted_on": [s["name"] for s in train], "constants": k,
                      "samples": rows, "bands": band_registration(held["samples"], k, design=design)})
    return folds


def spread(values) -> dict:
    v = [x for x in values if x is not None]
    if not v:
        return {"median": None, "min": None, "max": None, "n": 0}
    return {"median": float(np.median(v)), "min": float(np.min(v)), "max": float(np.max(v)), "n": len(v)}


# -- the photometric gate, as the process stage recorded it

def photometric_record(manifest: dict, names: list) -> dict:
    hf = manifest.get("heightfield") or {}
    ref = hf.get("refine") or {}
    opts = ref.get("options") or {}
    m = float(opts.get("max_residual_rel", PS_DEFAULTS["max_residual_rel"]))
    f = float(opts.get("residual_band_factor", PS_DEFAULTS["residual_band_factor"]))
    out = {"n_configurations_used": len(ref.get("configurations", [])), "reason": ref.get("reason"),
           "band": [m / f, m * f], "samples": []}
    per_sample = hf.get("per_sample") or []
    for i, name in enumerate(names):
        w = (ref.get("windows") or [])[i] if i < len(ref.get("windows") or []) else {}
        ps = per_sample[i] if i < len(per_sample) and isinstance(per_sample[i], dict) else {}
        mvs = ps.get("mvs_refine") if isinstance(ps.get("mvs_refine"), dict) else {}
        r = w.get("residual_rel_median")
        out["samples"].append({"name": name, "residual_rel": r, "normal_weight": w.get("normal_weight"),
                               "confident_fraction": w.get("confident_fraction"), "reason": w.get("reason"),
                               "in_band": None if r is None else bool(m / f < r < m * f),
                               "stereo_relief_kept": (ps.get("selection") or {}).get("relief_kept"),
                               "mvs_refine": mvs.get("skipped") or ("applied" if mvs else None)})
    return out


def session_configurations(out: Path, rec: dict) -> tuple:
    """(the plan's configurations a session captured, as plan.json dicts; its image scale)."""
    plan = json.loads((out / "_plans" / plan_key(rec["plan_args"]) / "plan.json").read_text())
    byid = {c["id"]: c for c in plan["configurations"]}
    a, _, b = str(rec["scale"]).partition("/")
    return [byid[i] for i in rec["configuration_ids"]], (float(a) / float(b) if b else float(a))


def session_forecasts(cfgs: list, scale: float, rig, spacing: float, design, shapes: dict) -> dict:
    """{sample name: pipeline.height_forecast figure} where the design's path for it is a forecast
    path, as `rigtwin plan --scene` computes it (pipeline.capture_design.height_forecasts)."""
    names = list(shapes)
    fc = height_forecasts([SimpleNamespace(light_dir=c["light_dir"], view_dir=c["view_dir"]) for c in cfgs], rig,
                          {i: shapes[n].rms_m for i, n in enumerate(names)}, spacing, design,
                          {i: shapes[n] for i, n in enumerate(names)}, scale)
    return {names[i]: v for i, v in fc.items()}


def session_design(out: Path, rec: dict, rig, spacing: float) -> tuple:
    """(Design, record, {configuration id: view_dir}) of a session from its plan's directions of
    the configurations it captured and its scale (pipeline.capture_design: what `rigtwin plan
    --capture-scale` would say)."""
    return design_of(*session_configurations(out, rec), rig, spacing)


def design_of(cfgs: list, scale: float, rig, spacing: float) -> tuple:
    """``session_design`` of a session's configurations (plan.json dicts) and image scale."""
    design, design_rec = capture_design([c["light_dir"] for c in cfgs], [c["view_dir"] for c in cfgs], rig, spacing,
                                        scale)
    return design, design_rec, {c["id"]: c["view_dir"] for c in cfgs}


def load(out: Path, names=None) -> list:
    index = json.loads((out / "sessions.json").read_text())
    shapes = scene_shapes(ROOT / index.get("scene", "scenes/default.yaml"))
    relief = scene_relief_texel(shapes=shapes)
    order = index.get("order") or list(index["sessions"])
    rig, spacing = load_rig(DEFAULT_RIG), load_physical(DEFAULT_PHYSICAL).texel_spacing
    sessions = []
    for name in order:
        if names and name not in names:
            continue
        rec = index["sessions"][name]
        ev_path = out / rec["eval_json"]
        if not ev_path.exists():
            continue
        ev = json.loads(ev_path.read_text())
        cfgs, scale = session_configurations(out, rec)  # the plan read once per session
        design, design_rec, view_dirs = design_of(cfgs, scale, rig, spacing)
        samples = sample_records(ev, relief, shapes, view_dirs)
        forecasts = session_forecasts(cfgs, scale, rig, spacing, design, shapes)
        for smp in samples:
            smp["curve"] = [list(map(float, x)) for x in shapes[smp["name"]].curve()]
            smp["forecast"] = forecasts.get(smp["name"])
        man_path = out / rec["manifest"]
        photo = photometric_record(json.loads(man_path.read_text()), [s["name"] for s in samples]) \
            if man_path.exists() else None
        for smp, ph in zip(samples, (photo or {}).get("samples", [])):
            smp["normal_weight"] = ph["normal_weight"] if ph["name"] == smp["name"] else None
        pilot_path = out / name / "pilot" / "manifest.json"  # benchmarks/gloss_pilot.py
        pilot = photometric_record(json.loads(pilot_path.read_text()), [s["name"] for s in samples]) \
            if pilot_path.exists() else None
        for smp, ph in zip(samples, (pilot or {}).get("samples", [])):
            smp["pilot_weight"] = ph["normal_weight"] if ph["name"] == smp["name"] else None
        sessions.append({"name": name, "design": rec, "design_model": design, "capture_design": design_rec,
                         "samples": samples, "photometric": photo,
                         "registration_rms_texel": ev.get("registration_rms_texel"),
                         "height_rms_texel": ev.get("height_rms_texel"),
                         "reflectance_rel_rms": ev.get("reflectance_rel_rms")})
    return sessions


def _f(x, fmt=".2f"):
    return "-" if x is None else format(x, fmt)


def _meas(r):
    if r["reliable_status"] == "measured":
        return _f(r["reliable_measured"], ".1f")
    if r["reliable_status"] == "lower_bound":
        return f"<= {r['view_min']:.1f}"
    return f">= {r['view_max']:.1f}" if r["view_max"] is not None else "-"


def report(sessions: list, folds: list, folds_scale: list | None = None) -> str:
    L = []
    L.append("### Sessions\n")
    L.append("| session | design | scale | spp | seed | configurations | view elevations (deg) | pass the photometric "
             "rules (plan / processed) | their lights' spread | stereo px per texel | refinements the plan predicts | "
             "wall s | reflectance | registration | height RMS |")
    L.append("| --- |" + " --- |" * 14)
    for s in sessions:
        d = s["design"]
        p = s["photometric"] or {}
        cd, dm = s["capture_design"], s["design_model"]
        refs = ", ".join(n for n, ok in (("photometric", dm.photometric), ("multi-view", dm.multiview)) if ok) or "none"
        L.append(f"| {s['name']} | {d['why']} | {d['scale']} | {d['spp']} | {d['seed']} | {d['n_configurations']} | "
                 f"{d['view_elevations_deg'][0]:.0f}-{d['view_elevations_deg'][-1]:.0f} ({len(d['view_elevations_deg'])} views) | "
                 f"{d.get('photometric_configurations_planned', '-')} / {p.get('n_configurations_used', '-')} | "
                 f"{_f(cd['photometric']['light_spread'], '.3f')} | {cd['stereo_px_per_texel']:.2f} | {refs} | "
                 f"{sum(v for k, v in d.get('seconds', {}).items() if k != 'plan'):.0f} | "
                 f"{_f(s['reflectance_rel_rms'], '.3f')} | {_f(s['registration_rms_texel'])} | {_f(s['height_rms_texel'])} |")
    L.append("\nCommands (`rigtwin` is `.venv/bin/python -m rigtwin`; OUT = out/geometry_holdout):\n")
    for s in sessions:
        c = {k: v.replace(str(ROOT / "out" / "geometry_holdout"), "OUT") for k, v in s["design"].get("commands", {}).items()}
        L.append(f"- {s['name']}: `{c.get('plan', '')}`; `{c.get('simulate', '')}`")
    L.append("\nprocess and evaluate: `rigtwin process OUT/NAME/session --out OUT/NAME/btf`, "
             "`rigtwin evaluate OUT/NAME/session OUT/NAME/btf --json OUT/NAME/eval.json`.")
    L.append("\n### Constants per fold (fitted on every session but the held-out one)\n")
    L.append("| held out | " + " | ".join(FITTED) + " |")
    L.append("| --- |" + " --- |" * len(FITTED))
    L.append("| (twin.planner.reliability now) | " + " | ".join(f"{CURRENT[c]:.3f}" for c in FITTED) + " |")
    for fo in folds:
        L.append(f"| {fo['held_out']} | " + " | ".join(_f(fo['constants'][c], '.3f') for c in FITTED) + " |")
    for fo in folds_scale or []:
        L.append(f"| {fo['held_out']} (same-scale fold: {', '.join(fo['fitted_on'])}) | "
                 + " | ".join(_f(fo['constants'][c], '.3f') for c in FITTED) + " |")
    L.append("\n### Held out: per session and sample\n")
    sc = {(fo["held_out"], r["name"]): r for fo in folds_scale or [] for r in fo["samples"]}
    L.append("| held out | sample | relief | heights | height RMS (measured / predicted) | < 0.3 | reliable elev. measured | "
             "predicted (fold) | gap | normal weight (processed) | predicted if gated | gap as processed | "
             "predicted from measured height | gap | predicted (same-scale fold) | gap | "
             "predicted (constants now) | gap |")
    L.append("| --- |" + " --- |" * 17)
    for fo in folds:
        for r in fo["samples"]:
            q = sc.get((fo["held_out"], r["name"]))
            L.append(f"| {fo['held_out']} | {r['name']} | {r['relief']:.3f} | {r['path']} | {r['height_err']:.3f} / "
                     f"{_f(r['height_err_predicted'], '.3f')} | {'yes' if r['height_ok'] else 'NO'} | {_meas(r)} | "
                     f"{_f(r['reliable_predicted'], '.1f')} | {_f(r['gap_deg'], '.1f')} | "
                     f"{_f(r['normal_weight'])} | {_f(r['reliable_predicted_gated'], '.1f')} | "
                     f"{_f(r['gap_as_processed_deg'], '.1f')} | "
                     f"{r['reliable_predicted_measured_height']:.1f} | {_f(r['gap_measured_height_deg'], '.1f')} | "
                     + (f"{_f(q['reliable_predicted'], '.1f')} | {_f(q['gap_deg'], '.1f')} | " if q else "- | - | ")
                     + f"{_f(r['reliable_predicted_current'], '.1f')} | {_f(r['gap_current_deg'], '.1f')} |")
    L.append("\n### Held out: registration per view-elevation band (texel, measured / predicted by the fold)\n")
    bands = [f"{b['band_deg'][0]:g}-{b['band_deg'][1]:g}" for b in folds[0]["bands"]] if folds else []
    L.append("| held out | " + " | ".join(bands) + " |")
    L.append("| --- |" + " --- |" * len(bands))
    for fo in folds:
        L.append(f"| {fo['held_out']} | " + " | ".join(
            "-" if b["measured"] is None else f"{b['measured']:.2f} / {_f(b['predicted'])} ({b['n']})"
            for b in fo["bands"]) + " |")
    L.append("\n### Spread over the held-out sessions (median [min, max])\n")
    names = [r["name"] for r in folds[0]["samples"]] if folds else []
    L.append("| sample | height RMS | reliable elev. measured | gap, fold | gap, measured height | gap, same-scale fold "
             "| gap, constants now |")
    L.append("| --- | --- | --- | --- | --- | --- | --- |")
    for n in names:
        rows = [r for fo in folds for r in fo["samples"] if r["name"] == n]
        rows_sc = [r for fo in folds_scale or [] for r in fo["samples"] if r["name"] == n]
        cells = []
        for key, rr in (("height_err", rows), ("reliable_measured", rows), ("gap_deg", rows),
                        ("gap_measured_height_deg", rows), ("gap_deg", rows_sc), ("gap_current_deg", rows)):
            sp = spread([r[key] for r in rr if key != "reliable_measured" or r["reliable_status"] == "measured"])
            cells.append("-" if sp["median"] is None else f"{sp['median']:.2f} [{sp['min']:.2f}, {sp['max']:.2f}]"
                         + ("" if sp["n"] == len(rr) else f" ({sp['n']} of {len(rr)})"))
        L.append(f"| {n} | " + " | ".join(cells) + " |")
    L.append("\n### Held-out gap per height path (deg; the fold's prediction against the measured reliable elevation)\n")
    L.append("| path | samples | gap median | 90th percentile | max | over 5 deg | as processed: median | 90th "
             "percentile | max | over 5 deg |")
    L.append("| --- |" + " --- |" * 9)
    proc = path_gaps(folds, "gap_as_processed_deg")
    for path, g in path_gaps(folds).items():
        q = proc.get(path)
        L.append(f"| {path} | {g['n']} | {g['median']:.1f} | {g['p90']:.1f} | {g['max']:.1f} | {g['over']} | "
                 + (f"{q['median']:.1f} | {q['p90']:.1f} | {q['max']:.1f} | {q['over']} |" if q else "- | - | - | - |"))
    L.append("\n### Photometric refinement as processed (manifest heightfield.refine)\n")
    L.append("| session | configurations used | " + " | ".join(f"{n}: residual / weight" for n in names) +
             " | multi-view refinement on | note |")
    L.append("| --- | --- |" + " --- |" * len(names) + " --- | --- |")
    for s in sessions:
        p = s["photometric"]
        if p is None:
            continue
        cells = []
        for x in p["samples"]:
            cells.append(("-" if x["residual_rel"] is None else f"{x['residual_rel']:.3f}") + " / " +
                         ("-" if x["normal_weight"] is None else f"{x['normal_weight']:.2f}") +
                         (" (in band)" if x["in_band"] else ""))
        mvs = ", ".join(x["name"] for x in p["samples"] if x["mvs_refine"] == "applied") or "none"
        notes = sorted({x["reason"] for x in p["samples"] if x["reason"]} | ({p["reason"]} if p["reason"] else set()))
        L.append(f"| {s['name']} | {p['n_configurations_used']} | " + " | ".join(cells) + f" | {mvs} | "
                 + "; ".join(notes) + " |")
    return "\n".join(L)


def path_gaps(folds: list, key="gap_deg") -> dict:
    """Per height path (the order of twin.planner.reliability.PATH_CONSTANT): how far the folds'
    predicted reliable elevations lie from the measured ones over the held-out samples that took it
    (n, median, 90th percentile, max, how many over ELEVATION_TOLERANCE_DEG); ``key``: the plan's
    prediction ('gap_deg') or the one given the gloss gate's outcome ('gap_as_processed_deg')."""
    out = {}
    for path in rel.PATH_CONSTANT:
        g = [r[key] for fo in folds for r in fo["samples"] if r["path"] == path and r[key] is not None]
        if g:
            out[path] = {"n": len(g), "median": float(np.median(g)), "p90": float(np.percentile(g, 90)),
                         "max": float(np.max(g)), "over": int(sum(x > ELEVATION_TOLERANCE_DEG for x in g))}
    return out


def checks(folds: list) -> dict:
    height_fail = [(fo["held_out"], r["name"], r["height_err"]) for fo in folds for r in fo["samples"]
                   if not r["height_ok"]]
    gap_fail, proc_fail = ([(fo["held_out"], r["name"], r[key]) for fo in folds for r in fo["samples"]
                            if r[key] is None or r[key] > ELEVATION_TOLERANCE_DEG]
                           for key in ("gap_deg", "gap_as_processed_deg"))
    n = sum(len(fo["samples"]) for fo in folds)
    # with the pilot's gate (benchmarks/gloss_pilot.py), over the sessions that have a pilot
    piloted = [fo for fo in folds if any(r.get("pilot_weight") is not None for r in fo["samples"])]
    pilot_fail = [(fo["held_out"], r["name"], r["gap_pilot_deg"]) for fo in piloted for r in fo["samples"]
                  if r["gap_pilot_deg"] is None or r["gap_pilot_deg"] > ELEVATION_TOLERANCE_DEG]
    return {"n_session_samples": n, "height_failures": height_fail, "elevation_failures": gap_fail,
            "elevation_failures_as_processed": proc_fail, "n_piloted_samples": sum(len(fo["samples"]) for fo in piloted),
            "elevation_failures_pilot": pilot_fail}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="out/geometry_holdout")
    ap.add_argument("--sessions", default="", help="comma-separated session names (default: every evaluated one)")
    ap.add_argument("--fresh", default="", help="comma-separated session names no model choice was made on: "
                    "their held-out figures are also printed apart")
    a = ap.parse_args(argv)
    out = Path(a.out)
    if not out.is_absolute():
        out = ROOT / out
    sessions = load(out, [x for x in a.sessions.split(",") if x] or None)
    if len(sessions) < 2:
        raise SystemExit(f"need at least 2 evaluated sessions, found {len(sessions)}")
    folds = loo(sessions)
    folds_scale = loo(sessions, group=scale_of)
    allk = fit_constants(sessions)
    ch = checks(folds)
    ch_scale = checks(folds_scale)
    print(report(sessions, folds, folds_scale))
    print(f"\nconstants fitted on all {len(sessions)} sessions: " +
          ", ".join(f"{c} {_f(allk[c], '.3f')}" for c in FITTED))
    print(f"height RMS >= {HEIGHT_BOUND_TEXEL}: {len(ch['height_failures'])} of {ch['n_session_samples']} "
          f"held-out samples: " + ", ".join(f"{a}/{b} {c:.3f}" for a, b, c in ch["height_failures"]))
    for label, c_ in (("all other sessions", ch), ("the other sessions of its scale", ch_scale)):
        for what, key in (("", "elevation_failures"), (" (given the gloss gate's outcome)",
                                                       "elevation_failures_as_processed")):
            print(f"reliable elevation off by > {ELEVATION_TOLERANCE_DEG:g} deg{what}, fitted on {label}: "
                  f"{len(c_[key])} of {c_['n_session_samples']}: "
                  + ", ".join(f"{a}/{b} {_f(c, '.1f')}" for a, b, c in c_[key]))
    if ch["n_piloted_samples"]:
        print(f"reliable elevation off by > {ELEVATION_TOLERANCE_DEG:g} deg with the pilot's gloss gate "
              f"(benchmarks/gloss_pilot.py), fitted on all other sessions: {len(ch['elevation_failures_pilot'])} of "
              f"{ch['n_piloted_samples']} samples of the sessions with a pilot: "
              + ", ".join(f"{a}/{b} {_f(c, '.1f')}" for a, b, c in ch["elevation_failures_pilot"]))
    fresh = [x for x in a.fresh.split(",") if x]
    if fresh:
        unknown = set(fresh) - {s["name"] for s in sessions}
        if unknown:
            raise SystemExit(f"--fresh: no evaluated session {sorted(unknown)}")
        ff = [fo for fo in folds if fo["held_out"] in fresh]
        c_ = checks(ff)
        gaps = [r["gap_as_processed_deg"] for fo in ff for r in fo["samples"] if r["gap_as_processed_deg"] is not None]
        print(f"sessions no model choice saw ({', '.join(fresh)}): height RMS >= {HEIGHT_BOUND_TEXEL} "
              f"{len(c_['height_failures'])} of {c_['n_session_samples']}; reliable elevation off by > "
              f"{ELEVATION_TOLERANCE_DEG:g} deg {len(c_['elevation_failures'])} (given the gloss gate's outcome "
              f"{len(c_['elevation_failures_as_processed'])}); gap given the outcome: RMS "
              f"{float(np.sqrt(np.mean(np.square(gaps)))):.2f}, max {max(gaps):.1f} deg")
    for sc_ in sorted({scale_of(s) for s in sessions}):
        k_ = fit_constants([s for s in sessions if scale_of(s) == sc_])
        print(f"constants fitted on the {sc_} sessions: " + ", ".join(f"{c} {_f(k_[c], '.3f')}" for c in FITTED))
    (out / "holdout.json").write_text(json.dumps({"sessions": [{k: v for k, v in s.items()} for s in sessions],
                                                  "folds": folds, "folds_same_scale": folds_scale,
                                                  "constants_all": allk, "constants_now": CURRENT,
                                                  "checks": ch, "checks_same_scale": ch_scale,
                                                  "gap_per_path": path_gaps(folds)}, indent=1, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
