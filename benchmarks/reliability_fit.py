"""The constants of twin.planner.reliability measured from evaluations, and its prediction checked.

For each EVAL_JSON (``rigtwin evaluate --json``) of a session of SCENE: per sample the relief
(RMS of the truth's heights over the extract), the measured height error, and per configuration
the registration against height_error / tan(view elevation). Prints the fitted
HEIGHT_ERROR_FRACTION (height error over relief, samples whose relief exceeds the floor) and
the registration's constants (fit_registration: REGISTRATION_GAIN and REGISTRATION_GAIN_REFINED,
least squares through the origin of registration on F height_err / tan e over the views below 60
deg, F each view's share of the error in the texels it sees from the scene's height map,
twin.planner.reliability.ReliefShape; POSE_FLOOR_TEXEL from the views at or above 75 deg), then,
with the constants twin.planner.reliability holds now, each sample's predicted
reliable_min_elevation_deg against the measured one. The functions (scene_relief_texel,
sample_records, registration_points, fit_registration_gain, fit_registration) are what benchmarks/geometry_holdout.py
fits its leave-one-session-out folds with.

Run: .venv/bin/python benchmarks/reliability_fit.py EVAL_JSON [EVAL_JSON ...] [--scene S]
"""
from __future__ import annotations

import argparse
import json
import math

import numpy as np

from pipeline.evaluate import reliable_min_elevation
from twin.planner.physical import DEFAULT_PHYSICAL, load_physical
from twin.planner import reliability as rel
from twin.planner.reliability import constants, predicted_reliable_min_elevation_deg, relief_shapes_from_scene
from twin.planner.rig import DEFAULT_RIG, load_rig
from twin.simulator.scene import DEFAULT_SCENE, load_scene

MAX_FIT_ELEVATION_DEG = 60.0   # registration points of views below this enter the gains' fit
POSE_BAND_DEG = 75.0           # views at or above this give the pose floor


def scene_shapes(scene_path=DEFAULT_SCENE) -> dict:
    """{sample name: twin.planner.reliability.ReliefShape of the truth's extract}."""
    rig = load_rig(DEFAULT_RIG)
    return {name: shape for _slot, (name, shape) in sorted(relief_shapes_from_scene(load_scene(str(scene_path)),
                                                                                   rig).items())}


def scene_relief_texel(scene_path=DEFAULT_SCENE, shapes: dict | None = None) -> dict:
    """{sample name: RMS relief of the truth over the extract, in texel spacings}."""
    spacing = load_physical(DEFAULT_PHYSICAL).texel_spacing
    return {name: s.rms_m / spacing for name, s in (shapes or scene_shapes(scene_path)).items()}


def sample_records(ev: dict, relief: dict, shapes: dict | None = None, view_dirs: dict | None = None) -> list:
    """Per sample of an evaluate JSON: name, relief (texel), height error (texel), the
    configurations' (view elevation, registration, F: the share of the error the view sees, from
    ``shapes`` {name: ReliefShape} and ``view_dirs`` {configuration id: plan view_dir}, 1 without)
    and the measured reliable elevation (interpolated, with its status and the views' range)."""
    out = []
    ids = [c["id"] for c in ev.get("per_configuration", [])]
    for s, h_err in zip(ev["samples"], ev["height_rms_texel_per_sample"]):
        cs = s["by_configuration"]
        e = [c["view_elevation_deg"] for c in cs]
        r = [c["registration_rms_texel"] for c in cs]
        f = [1.0] * len(cs)
        if shapes and view_dirs:
            if len(ids) != len(cs):
                raise ValueError(f"{s['name']}: {len(cs)} configurations by sample, {len(ids)} in per_configuration")
            f = list(shapes[s["name"]].factors([view_dirs[i] for i in ids]))
        meas, st = reliable_min_elevation(e, r, interpolate=True)
        out.append({"name": s["name"], "relief": float(relief[s["name"]]), "height_err": float(h_err),
                    "configs": [(float(a), None if b is None else float(b), float(c)) for a, b, c in zip(e, r, f)],
                    "reliable_measured": meas, "reliable_status": st,
                    "view_min": float(min(e)) if e else None, "view_max": float(max(e)) if e else None})
    return out


def registration_points(samples: list, max_elevation_deg=MAX_FIT_ELEVATION_DEG):
    """(x, y) arrays: F height_err / tan(e) and the registration, views below ``max_elevation_deg``."""
    rx, ry = [], []
    for s in samples:
        for e, r, f in s["configs"]:
            if r is not None and e < max_elevation_deg:
                rx.append(f * s["height_err"] / math.tan(math.radians(e)))
                ry.append(r)
    return np.asarray(rx, float), np.asarray(ry, float)


def fit_registration_gain(rx, ry) -> float:
    """Least squares through the origin of ry on rx."""
    rx, ry = np.asarray(rx, float), np.asarray(ry, float)
    return float(rx @ ry / (rx @ rx))


def fit_registration(samples: list, k: dict, paths: dict | None = None) -> dict:
    """REGISTRATION_GAIN, REGISTRATION_GAIN_REFINED (the views below MAX_FIT_ELEVATION_DEG of the
    samples on twin.planner.reliability.FULLY_REFINED_PATHS and of the others: least squares through
    the origin of registration on F height_err / tan e) and POSE_FLOOR_TEXEL (views at or above
    POSE_BAND_DEG, the fitted height part taken out in quadrature, RMS); {} (``k``'s stay) where the
    samples have no registration points. A set without points borrows the other's gain.
    ``paths``: {id(sample): twin.planner.reliability.height_path} (None: every sample 'refined')."""
    def path_of(s):
        return "refined" if paths is None else paths.get(id(s))

    pts = [(s, e, r, f) for s in samples for e, r, f in s["configs"] if r is not None and e < MAX_FIT_ELEVATION_DEG]
    if not any(s["height_err"] > 0 for s, _e, _r, _f in pts):
        return {}
    names = {"refined": "REGISTRATION_GAIN_REFINED", "other": "REGISTRATION_GAIN"}
    split = {key: ([], []) for key in names}
    for s, e, r, f in pts:
        key = "refined" if path_of(s) in rel.FULLY_REFINED_PATHS else "other"
        split[key][0].append(f * s["height_err"] / math.tan(math.radians(e)))
        split[key][1].append(r)
    g = {key: fit_registration_gain(*xy) if xy[0] and any(xy[0]) else None for key, xy in split.items()}
    g["refined"] = g["refined"] if g["refined"] is not None else g["other"]
    g["other"] = g["other"] if g["other"] is not None else g["refined"]
    kk = dict(k, **{names[key]: float(v) for key, v in g.items()})
    top = [r * r - (float(rel.registration_with(e, s["height_err"], dict(kk, POSE_FLOOR_TEXEL=0.0), path_of(s), f)))
           ** 2 for s in samples for e, r, f in s["configs"] if r is not None and e >= POSE_BAND_DEG]
    if top:
        kk["POSE_FLOOR_TEXEL"] = float(np.sqrt(max(0.0, np.mean(top))))
    return {n: kk[n] for n in (*names.values(), "POSE_FLOOR_TEXEL")}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("evals", nargs="+")
    ap.add_argument("--scene", default=str(DEFAULT_SCENE))
    a = ap.parse_args(argv)
    relief = scene_relief_texel(a.scene)  # (no plan here: F = 1 for every view)
    hx, hy, rx, ry, all_samples = [], [], [], [], []
    for path in a.evals:
        ev = json.loads(open(path).read())
        print(f"== {path}")
        samples = sample_records(ev, relief)
        all_samples.extend(samples)
        for s in samples:
            hx.append(s["relief"])
            hy.append(s["height_err"])
            pred = predicted_reliable_min_elevation_deg(s["relief"])
            meas = s["reliable_measured"]
            print(f"  {s['name']:9s} relief {s['relief']:.3f} texel, height err {s['height_err']:.3f}; "
                  f"reliable_min_elevation_deg measured {'-' if meas is None else f'{meas:.1f}'} "
                  f"({s['reliable_status']}), predicted {pred:.1f}")
        x, y = registration_points(samples)
        rx.extend(x)
        ry.extend(y)
    hx, hy = np.asarray(hx), np.asarray(hy)
    print(f"height error / relief per sample: {', '.join(f'{v:.2f}' for v in hy / hx)}")
    print(f"one gain for every view (through the origin, {len(rx)} points): {fit_registration_gain(rx, ry):.3f}")
    k = fit_registration(all_samples, constants(), paths={id(s): rel.height_path(s["relief"]) for s in all_samples})
    print("the registration's constants: " + ", ".join(f"{n} {v:.3f}" for n, v in k.items()))


if __name__ == "__main__":
    main()
