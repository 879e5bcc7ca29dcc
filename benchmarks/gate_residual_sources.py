"""Where the gloss gate's residual comes from on twin sessions (issue 38): per sample, the Lambertian
fit's median residual (pipeline.photometric.woodham_1980_robust, binned light directions) on the
truth's local-reflection textures of the configurations the process stage used, against the same
fit on the processed textures (what the gate judged; the manifest's figure beside it, fitted with
each texel's own light directions), and the processed textures' RMS difference from the truth
relative to its mean, per texel and after a 3 x 3 box (white noise falls by 3, structure does not).

Reads sessions of benchmarks/geometry_sessions.py (OUT/NAME/{session,btf}); prints a markdown table.

Run: .venv/bin/python benchmarks/gate_residual_sources.py [--out out/geometry_holdout] NAME [NAME ...]
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from scipy.ndimage import uniform_filter

from pipeline.btf_io import read_exr, read_manifest, texture_path
from pipeline.photometric import woodham_1980_robust


def session_rows(out: Path, name: str) -> list:
    btf = out / name / "btf"
    man = read_manifest(btf)
    ref = (man.get("heightfield") or {}).get("refine") or {}
    ids = ref.get("configurations") or []
    if not ids or not ref.get("windows"):
        return []
    recs = {r["id"]: r for r in man["configurations"] if r.get("name")}
    L = [recs[i]["light_dir"] for i in ids]
    V = [recs[i]["view_dir"] for i in ids]
    rows = []
    for slot, win in enumerate(ref["windows"]):
        r0, r1, c0, c1 = win["window"]
        truth, proc, d1, d3 = [], [], [], []
        for i in ids:
            with np.load(out / name / "session" / "truth" / "reflectance" / f"c{i:04d}.npz") as z:
                t = z[f"s{slot}"].astype(float).mean(-1)
            p = read_exr(texture_path(btf, recs[i])).astype(float)[r0:r1, c0:c1].mean(-1)
            truth.append(t)
            proc.append(p)
            ok = np.isfinite(p) & np.isfinite(t)
            d1.append(np.sqrt(np.mean((p - t)[ok] ** 2)) / np.mean(t[ok]))
            pb, tb = uniform_filter(np.nan_to_num(p), 3), uniform_filter(np.nan_to_num(t), 3)
            d3.append(np.sqrt(np.mean((pb - tb)[ok] ** 2)) / np.mean(t[ok]))
        rt = woodham_1980_robust(np.array(truth), L, V)["residual_rel"]
        rp = woodham_1980_robust(np.array(proc), L, V)["residual_rel"]
        rows.append({"session": name, "slot": slot, "n": len(ids), "truth": float(np.nanmedian(rt)),
                     "processed": float(np.nanmedian(rp)), "manifest": win.get("residual_rel_median"),
                     "weight": win.get("normal_weight"), "diff": float(np.median(d1)), "diff_box3": float(np.median(d3))})
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("sessions", nargs="+")
    ap.add_argument("--out", default="out/geometry_holdout")
    a = ap.parse_args(argv)
    print("| session | slot | configurations | residual, truth textures | residual, processed | manifest "
          "| normal weight | processed - truth, per texel | after a 3x3 box |")
    print("| --- |" + " --- |" * 8)
    for name in a.sessions:
        for r in session_rows(Path(a.out), name):
            m = "-" if r["manifest"] is None else f"{r['manifest']:.3f}"
            w = "-" if r["weight"] is None else f"{r['weight']:.2f}"
            print(f"| {r['session']} | {r['slot']} | {r['n']} | {r['truth']:.3f} | {r['processed']:.3f} | {m} | {w} "
                  f"| {r['diff']:.1%} | {r['diff_box3']:.1%} |")


if __name__ == "__main__":
    main()
