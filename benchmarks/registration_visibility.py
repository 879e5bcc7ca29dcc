"""How well each view's share of the height error it sees predicts its registration (issue 38,
third round; twin.planner.reliability.ReliefShape).

For the geometry sessions (benchmarks/geometry_sessions.py; loaded as benchmarks/geometry_holdout.py
loads them), per sample and configuration below 60 deg: the measured registration against the
model's hypot(pose, g F height_err / tan e) with the session's measured height error and the
constants twin.planner.reliability holds now, F from the scene's height map along the plan's
view. Prints the RMS of the log ratio (predicted / measured) for the samples both refinements
worked on (REGISTRATION_GAIN_REFINED) and the others, with F and with F = 1. ``--detail NAME``
also lists one session's views of one sample (``--slot``, default 1, the corduroy) with F from the
map beside F from that session's own error map (its processed heights against the truth's,
pipeline.evaluate's visibility from the truth camera): what the map's F stands in for.

Run: .venv/bin/python benchmarks/registration_visibility.py [--out out/geometry_holdout] [--detail NAME [--slot K]]
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from geometry_holdout import load  # noqa: E402

from twin.planner import reliability as rel  # noqa: E402

MAX_ELEVATION_DEG = 60.0


def log_ratios(sessions, k, use_factor=True) -> dict:
    out = {"refined": [], "other": []}
    for sess in sessions:
        design = sess["design_model"]
        for s in sess["samples"]:
            path = rel.height_path(s["relief"], design, k["RELIEF_KEPT_TEXEL"])
            fam = "refined" if path in rel.FULLY_REFINED_PATHS else "other"
            for e, r, f in s["configs"]:
                if r is None or e >= MAX_ELEVATION_DEG or not r > 0:
                    continue
                pred = float(rel.registration_with(e, s["height_err"], k, path, f if use_factor else 1.0))
                out[fam].append(math.log(pred / r))
    return out


def detail(out: Path, name: str, slot: int, sessions) -> list:
    from pipeline.btf_io import read_height, read_manifest
    from pipeline.evaluate import true_height_map
    from pipeline.grid import TexelGrid
    from pipeline.visibility import visible_from
    from twin.simulator.capture import truth_records

    import json
    sess = next(s for s in sessions if s["name"] == name)
    smp = sess["samples"][slot]
    cap, btf = out / name / "session", out / name / "btf"
    man = read_manifest(btf)
    grid = TexelGrid.from_dict(man["grid"])
    h_true, samples = true_height_map(cap / "truth", grid)
    d2 = ((read_height(btf) - h_true)[grid.sample_window(slot)]) ** 2
    h_fill = np.where(samples, h_true, 0.0)
    recs = {r["id"]: r for r in truth_records(cap / "truth")}
    ev = json.loads((out / name / "eval.json").read_text())
    rows = []
    for pc, (e, r, f) in zip(ev["per_configuration"], smp["configs"]):
        tr = recs[pc["id"]]
        seen = visible_from(h_fill, grid, np.asarray(tr["poses"]["camera"]["C"]))[grid.sample_window(slot)]
        v = tr["view_dir"]
        rows.append({"id": pc["id"], "elevation": e, "azimuth": math.degrees(math.atan2(v[1], v[0])),
                     "visible": float(seen.mean()), "F_map": f, "F_session": math.sqrt(d2[seen].mean() / d2.mean()),
                     "registration": r, "over_h_cot": r / (smp["height_err"] / math.tan(math.radians(e)))})
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(ROOT / "out" / "geometry_holdout"))
    ap.add_argument("--detail")
    ap.add_argument("--slot", type=int, default=1)
    a = ap.parse_args(argv)
    out = Path(a.out)
    sessions = load(out)
    k = rel.constants()
    for use in (True, False):
        lr = log_ratios(sessions, k, use)
        print(f"F {'from the map' if use else '= 1'}: " + "; ".join(
            f"{fam} {len(v)} views, log ratio RMS {np.sqrt(np.mean(np.square(v))):.3f}, mean {np.mean(v):+.3f}"
            for fam, v in lr.items() if v))
    if a.detail:
        print(f"\n{a.detail}, slot {a.slot}:\n")
        print("| configuration | elevation | azimuth | visible | F (map) | F (session's error) | registration | "
              "/ (height err / tan e) |")
        print("| --- |" + " --- |" * 7)
        for r in sorted(detail(out, a.detail, a.slot, sessions), key=lambda r: -r["elevation"]):
            print(f"| {r['id']} | {r['elevation']:.1f} | {r['azimuth']:.0f} | {r['visible']:.3f} | {r['F_map']:.3f} | "
                  f"{r['F_session']:.3f} | {r['registration']:.3f} | {r['over_h_cot']:.3f} |")


if __name__ == "__main__":
    main()
