"""The constants of twin.planner.reliability measured from evaluations, and its prediction checked.

For each EVAL_JSON (``rigtwin evaluate --json``) of a session of SCENE: per sample the relief
(RMS of the truth's heights over the extract), the measured height error, and per configuration
the registration against height_error / tan(view elevation). Prints the fitted
HEIGHT_ERROR_FRACTION (height error over relief, samples whose relief exceeds the floor) and
the registration's constants (fit_registration: REGISTRATION_GAIN and REGISTRATION_GAIN_HIDDEN,
least squares through the origin of registration on height_err / tan e over the views below 60
deg that see the whole sample and those its relief hides part of, split at HIDE_PARALLAX_TEXEL,
the grid's best; POSE_FLOOR_TEXEL from the views at or above 75 deg), then, with the constants twin.planner.reliability holds now, each sample's predicted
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
from twin.planner.reliability import constants, predicted_reliable_min_elevation_deg, relief_from_scene
from twin.planner.rig import DEFAULT_RIG, load_rig
from twin.simulator.scene import DEFAULT_SCENE, load_scene

MAX_FIT_ELEVATION_DEG = 60.0   # registration points of views below this enter the gains' fit
POSE_BAND_DEG = 75.0           # views at or above this give the pose floor
HIDE_PARALLAX_GRID = tuple(round(0.5 + 0.1 * i, 1) for i in range(16))  # 0.5 to 2.0 texel


def scene_relief_texel(scene_path=DEFAULT_SCENE) -> dict:
    """{sample name: RMS relief of the truth over the extract, in texel spacings}."""
    rig = load_rig(DEFAULT_RIG)
    spacing = load_physical(DEFAULT_PHYSICAL).texel_spacing
    return {name: r / spacing for _slot, (name, r) in sorted(relief_from_scene(load_scene(str(scene_path)), rig).items())}


def sample_records(ev: dict, relief: dict) -> list:
    """Per sample of an evaluate JSON: name, relief (texel), height error (texel), the
    configurations' (view elevation, registration) and the measured reliable elevation
    (interpolated, with its status and the views' range)."""
    out = []
    for s, h_err in zip(ev["samples"], ev["height_rms_texel_per_sample"]):
        cs = s["by_configuration"]
        e = [c["view_elevation_deg"] for c in cs]
        r = [c["registration_rms_texel"] for c in cs]
        meas, st = reliable_min_elevation(e, r, interpolate=True)
        out.append({"name": s["name"], "relief": float(relief[s["name"]]), "height_err": float(h_err),
                    "configs": [(float(a), None if b is None else float(b)) for a, b in zip(e, r)],
                    "reliable_measured": meas, "reliable_status": st,
                    "view_min": float(min(e)) if e else None, "view_max": float(max(e)) if e else None})
    return out


def registration_points(samples: list, max_elevation_deg=MAX_FIT_ELEVATION_DEG):
    """(x, y) arrays: height_err / tan(e) and the registration, views below ``max_elevation_deg``."""
    rx, ry = [], []
    for s in samples:
        for e, r in s["configs"]:
            if r is not None and e < max_elevation_deg:
                rx.append(s["height_err"] / math.tan(math.radians(e)))
                ry.append(r)
    return np.asarray(rx, float), np.asarray(ry, float)


def fit_registration_gain(rx, ry) -> float:
    """Least squares through the origin of ry on rx."""
    rx, ry = np.asarray(rx, float), np.asarray(ry, float)
    return float(rx @ ry / (rx @ rx))


def fit_registration(samples: list, k: dict, grid=HIDE_PARALLAX_GRID, paths: dict | None = None) -> dict:
    """REGISTRATION_GAIN, REGISTRATION_GAIN_HIDDEN, REGISTRATION_GAIN_HIDDEN_REFINED,
    HIDE_PARALLAX_TEXEL and POSE_FLOOR_TEXEL (the docstring of benchmarks/geometry_holdout.py);
    {} (``k``'s stay) where the samples have no registration points. ``paths``: {id(sample):
    twin.planner.reliability.height_path} (None: every sample 'refined')."""
    def path_of(s):
        return "refined" if paths is None else paths.get(id(s))

    pts = [(s, e, r) for s in samples for e, r in s["configs"] if r is not None and e < MAX_FIT_ELEVATION_DEG]
    if not any(s["height_err"] > 0 for s, _e, _r in pts):
        return {}
    top_pts = [(s, e, r) for s in samples for e, r in s["configs"] if r is not None and e >= POSE_BAND_DEG]
    names = {"seen": "REGISTRATION_GAIN", "hidden": "REGISTRATION_GAIN_HIDDEN",
             "hidden refined": "REGISTRATION_GAIN_HIDDEN_REFINED"}
    best = None
    for par in grid:
        kk = dict(k, HIDE_PARALLAX_TEXEL=par)
        split = {key: ([], []) for key in names}  # (height_err / tan e, registration)
        for s, e, r in pts:
            key = "seen" if e >= rel.hide_elevation_deg(s["relief"], kk) else (
                "hidden refined" if path_of(s) in rel.FULLY_REFINED_PATHS else "hidden")
            split[key][0].append(s["height_err"] / math.tan(math.radians(e)))
            split[key][1].append(r)
        g = {key: fit_registration_gain(*xy) if xy[0] and any(xy[0]) else None for key, xy in split.items()}
        # a set without points borrows: hidden <-> hidden refined, then the seen gain
        g["hidden"] = g["hidden"] if g["hidden"] is not None else g["hidden refined"]
        g["hidden refined"] = g["hidden refined"] if g["hidden refined"] is not None else g["hidden"]
        for key in ("hidden", "hidden refined"):
            if g[key] is None:
                g[key] = g["seen"]
        if g["seen"] is None:
            g["seen"] = g["hidden"]
        kk.update({names[key]: float(v) for key, v in g.items()})
        top = [r * r - float(rel.registration_height_part(e, s["height_err"], s["relief"], kk, path_of(s))) ** 2
               for s, e, r in top_pts]
        if top:
            kk["POSE_FLOOR_TEXEL"] = float(np.sqrt(max(0.0, np.mean(top))))
        sse = sum((float(rel.registration_with(e, s["height_err"], kk, s["relief"], path_of(s))) - r) ** 2
                  for s, e, r in pts)
        if best is None or sse < best[0]:
            best = (sse, {n: kk[n] for n in (*names.values(), "HIDE_PARALLAX_TEXEL", "POSE_FLOOR_TEXEL")})
    return best[1]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("evals", nargs="+")
    ap.add_argument("--scene", default=str(DEFAULT_SCENE))
    a = ap.parse_args(argv)
    relief = scene_relief_texel(a.scene)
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
