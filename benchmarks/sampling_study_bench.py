"""The sampling study's six-row run with its neural rows (issue 25), side by side in one run:
the warm starts before 2026-12-20 (300 steps, the encoder's last layer fresh, one torch thread)
against the defaults (the last layer solved to the previous fit's latents, at least 100 passes
over the pattern's configurations, all cores). Prints per row the neural(8) relative error, its steps and the
row's time, and each variant's wall time and the ratio.

    python benchmarks/sampling_study_bench.py [--sample 0] [--crop 32] [--out /tmp/sampling_bench]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

VARIANTS = (("before (warm 300 steps, fresh last layer, 1 thread)", {"warm_passes": 0, "warm_latents": False,
                                                                    "threads": 1}),
            ("defaults (all cores)", {}))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sample", type=int, default=0)
    p.add_argument("--crop", type=int, default=32)
    p.add_argument("--out", default="/tmp/sampling_bench")
    a = p.parse_args(argv)
    from pipeline.btf import sampling_study as SS
    from twin.simulator.scene import DEFAULT_SCENE

    walls = []
    for name, kw in VARIANTS:
        t0 = time.perf_counter()
        res = SS.sampling_study(DEFAULT_SCENE, ("fibonacci", "grid"), (10, 20, 37), a.out, samples=[a.sample],
                                crop=a.crop, log=None, **kw)
        walls.append(time.perf_counter() - t0)
        print(f"{name}: wall {walls[-1]:.1f} s", flush=True)
        for r in res["rows"]:
            e = r["models"]["neural8"]
            print(f"  {r['pattern']} {r['views_requested']}: {r['n_configurations']} configurations, neural8 "
                  f"{e['rel']:.4f}, {e['steps']} steps, row {r['time_s']:.1f} s", flush=True)
    print(f"ratio defaults / before: {walls[1] / walls[0]:.3f}")


if __name__ == "__main__":
    main()
