"""Issue 24's criteria for the per-material neural fit at its defaults, over samples and seeds:
`rigtwin fit --truth scenes/default.yaml --sample S --model neural --latent 8 --seed SEED` (the
thesis pattern, 64x64 texels, the central 32x32 trained on, torch on all cores) for each sample
and seed, through the same ``fit_btf`` call as the command, with all its baselines (so a run's
wall time is the command's less reading the truth, about 5 s).

    .venv/bin/python benchmarks/neural_seeds.py [--samples 0,1,2,3] [--seeds 0,1,2,3,4] [--threads 0]
        [--jsonl OUT.jsonl]

Prints, per run, RMS and held-out RMS as ratios to PCA(8)'s, the monitor's best step, whether the
fit was extended, and the training wall time; then per sample the worst and the spread (max - min)
of the ratios over the seeds. Each run's figures go to ``--jsonl`` as one line when given (append).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scene", default=str(ROOT / "scenes" / "default.yaml"))
    p.add_argument("--samples", default="0,1,2,3")
    p.add_argument("--seeds", default="0,1,2,3,4")
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: all cores, the command's default)")
    p.add_argument("--jsonl", help="append each run's figures here")
    a = p.parse_args(argv)
    from pipeline.btf.fit import fit_btf, truth_source

    rows = []
    for s in (int(x) for x in a.samples.split(",")):
        data = truth_source(a.scene, s, "thesis", 64)
        for seed in (int(x) for x in a.seeds.split(",")):
            t0 = time.perf_counter()
            m = fit_btf(data, "neural", 8, seed=seed, threads=a.threads or None)
            b = m["baselines"]["pca8"]
            r = {"sample": s, "name": data.name, "seed": seed, "rms": m["rms"], "pca8": b["rms"],
                 "ratio": m["rms"] / b["rms"], "heldout": m["rms_heldout_angles"], "pca8_heldout": b["rms_heldout_angles"],
                 "heldout_ratio": m["rms_heldout_angles"] / b["rms_heldout_angles"],
                 "barycentric_heldout": m["baselines"]["interp_barycentric"]["rms_heldout_angles"],
                 "best_step": m["monitor"]["best_step"], "steps": m["steps"], "extended": m["extended_cycles"],
                 "train_s": m["train_time_s"], "wall_s": time.perf_counter() - t0, "threads": m["threads"]}
            rows.append(r)
            print(f"{data.name:9s} seed {seed}: rms {r['rms']:.5f} ({r['ratio']:.3f}x PCA(8)), held-out "
                  f"{r['heldout']:.5f} ({r['heldout_ratio']:.3f}x), best step {r['best_step']}/{r['steps']}, "
                  f"extended {r['extended']}, trained in {r['train_s']:.0f} s on {r['threads']} thread(s)", flush=True)
            if a.jsonl:
                with open(a.jsonl, "a") as f:
                    f.write(json.dumps(r) + "\n")
    print("\n| sample | seeds | RMS / PCA(8): worst, spread | held-out / PCA(8): worst, spread | train s: max |")
    print("| --- | --- | --- | --- | --- |")
    for name in dict.fromkeys(r["name"] for r in rows):
        rr = [r for r in rows if r["name"] == name]
        q, h = [r["ratio"] for r in rr], [r["heldout_ratio"] for r in rr]
        print(f"| {name} | {len(rr)} | {max(q):.3f}, {max(q) - min(q):.3f} | {max(h):.3f}, {max(h) - min(h):.3f} | "
              f"{max(r['train_s'] for r in rr):.0f} |")


if __name__ == "__main__":
    main()
