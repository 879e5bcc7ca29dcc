"""Capture-planner benchmark: each stage's wall time, this code against a previous revision.

Plans the pattern (default: the thesis protocol) on the default rig with this checkout's planner
and with the planner of git revision ``--baseline`` (its ``twin/`` and ``rig_models/`` extracted
to a temporary folder and run in a subprocess), one after the other in the same run, and prints
the stages side by side with their ratio, the totals, and the plans' figures (configurations,
motion time, collisions, min clearance). Single-threaded
BLAS. Timings on a shared machine are noisy: compare the ratios of one run.
Columns: the baseline; this planner with no worker process ("serial") and with the default
workers ("this", twin.planner.sweep_pool: the cores less one); with ``--replan`` the next run reading
the disk cache the cold run wrote ("replan, disk", as a new ``rigtwin plan`` process would) and
a third plan in the same process ("replan, memory").
Run: .venv/bin/python benchmarks/plan_bench.py [--pattern thesis] [--tsp elkai|2opt]
     [--baseline 259985c | --baseline none] [--replan]
"""
import argparse
import json
import os
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parent.parent
BASELINE_REV = "259985c"  # the planner before issue 22 (40 s for the thesis plan on a quiet 2-core machine)


def _figures(res, total_s) -> dict:
    return {"stages": dict(res.timings_s), "total_s": total_s,
            "n_configurations": len(res.order), "motion_time_s": res.motion_time_s,
            "naive_motion_time_s": res.naive_motion_time_s,
            "azimuth_sorted_motion_time_s": res.azimuth_sorted_motion_time_s,
            "collisions": res.collisions, "min_clearance_m": res.min_clearance_m,
            "repaired_moves": res.repaired_moves, "limit_ratios": [float(x) for x in res.limit_ratios],
            "config_ids": sorted(c.id for c in res.configurations),
            "arrivals_swept": getattr(res, "arrivals_swept", None), "sweep_workers": getattr(res, "sweep_workers", 0)}


def run_plan(pattern, tsp, replan=False):
    """One plan in this process with the planner's defaults: {"first": figures} (JSON-able); the
    baseline revision's planner is run through this function too (revisions before twin/ was
    split into rooms have the planner at twin.plan, twin.rig, twin.sampling)."""
    import importlib

    import twin

    # by the folder, not by an import: an editable install's finder resolves twin.planner in this
    # checkout even when twin itself comes from the baseline's folder
    room = "twin.planner" if (Path(twin.__file__).parent / "planner").is_dir() else "twin"
    make_plan = importlib.import_module(f"{room}.plan").make_plan
    load_rig = importlib.import_module(f"{room}.rig").load_rig
    make_pattern = importlib.import_module(f"{room}.sampling").make_pattern

    t0 = time.perf_counter()
    res = make_plan(load_rig(), make_pattern(pattern), tsp_method=tsp, progress=False)
    return {"first": _figures(res, time.perf_counter() - t0)}


def run_variants(pattern, tsp, replan=False):
    """This checkout's planner: cold with no worker process ("serial"), cold with the default
    workers ("this"), and with --replan the next run reading the disk cache the cold run wrote
    ("replan, disk": a new process's view) and a plan in the same process ("replan, memory")."""
    from twin.planner.arrivals import forget_arrivals
    from twin.planner.plan import make_plan
    from twin.planner.rig import load_rig
    from twin.planner.sampling import make_pattern

    rig, pat = load_rig(), make_pattern(pattern)
    out = {}
    with tempfile.TemporaryDirectory(prefix="plan_bench_cache_") as tmp:
        for key, workers, cache in (("serial", 0, "a"), ("this", None, "b"), ("replan, disk", None, "b"),
                                    ("replan, memory", None, "b")):
            if key.startswith("replan") and not replan:
                continue
            os.environ["RIGTWIN_CACHE"] = str(Path(tmp) / cache)
            if key != "replan, memory":
                forget_arrivals(rig)
            t0 = time.perf_counter()
            res = make_plan(rig, pat, tsp_method=tsp, progress=False, workers=workers)
            out[key] = _figures(res, time.perf_counter() - t0)
    return out


def run_baseline(rev, pattern, tsp):
    """The same measurement with revision ``rev``'s planner, in a subprocess."""
    with tempfile.TemporaryDirectory(prefix="plan_bench_") as tmp:
        arch = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "twin", "rig_models", "scenes"],
                              capture_output=True, check=True).stdout
        tar = Path(tmp) / "src.tar"
        tar.write_bytes(arch)
        with tarfile.open(tar) as tf:
            tf.extractall(tmp, filter="data")
        env = dict(os.environ, PYTHONPATH=tmp)
        code = (f"import json, sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); import plan_bench; "
                f"print(json.dumps(plan_bench.run_plan({pattern!r}, {tsp!r})))")
        r = subprocess.run([sys.executable, "-c", code], env=env, cwd=tmp, capture_output=True, text=True)
        if r.returncode:
            raise SystemExit(f"baseline {rev}: {r.stderr.strip().splitlines()[-1]}")
        return json.loads(r.stdout.strip().splitlines()[-1])["first"]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pattern", default="thesis")
    ap.add_argument("--tsp", default="elkai", choices=("elkai", "2opt"))
    ap.add_argument("--baseline", default=BASELINE_REV, help="git revision to compare with, or 'none'")
    ap.add_argument("--replan", action="store_true", help="also time the next run from the disk cache and a plan in the same process")
    args = ap.parse_args()

    base = None if args.baseline == "none" else run_baseline(args.baseline, args.pattern, args.tsp)
    now = run_variants(args.pattern, args.tsp, args.replan)
    cur = now["this"]
    print(f"pattern {args.pattern}, TSP {args.tsp}: {cur['n_configurations']} configurations; "
          f"sweep workers {cur['sweep_workers']} beside this process")
    cols = list(now.items())
    if base is not None:
        cols = [(f"rev {args.baseline}", base)] + cols
    ratios = [("this/serial", now["serial"])] + ([("this/rev", base)] if base is not None else [])
    print(f"  {'stage (s)':28s}" + "".join(f"{name:>16s}" for name, _ in cols)
          + "".join(f"{name:>13s}" for name, _ in ratios))
    stages = list(dict.fromkeys([s for _, c in cols for s in c["stages"]]))

    def val(c, st):
        return c["total_s"] if st.startswith("total") else c["stages"].get(st)

    for st in stages + ["total (no file output)"]:
        row = "".join(f"{v:16.2f}" if v is not None else f"{'-':>16s}" for v in (val(c, st) for _, c in cols))
        for _, ref in ratios:
            b, c = val(ref, st), val(cur, st)
            row += f"{c / b:13.3f}" if b and c is not None else f"{'-':>13s}"
        print(f"  {st:28s}{row}")
    for name, c in cols:
        m, n, a = c["motion_time_s"], c["naive_motion_time_s"], c["azimuth_sorted_motion_time_s"]
        print(f"{name}: motion {m:.1f} s ({m / 60:.2f} min), generation order {n / 60:.1f} min, "
              f"azimuth-sorted {a / 60:.1f} min; collisions {c['collisions']}, min clearance "
              f"{c['min_clearance_m'] * 1000:.2f} mm, detoured arrivals {c['repaired_moves']}, "
              f"limit ratios {', '.join(f'{x:.6f}' for x in c['limit_ratios'])}"
              + (f"; arrivals swept {c['arrivals_swept']}" if c.get("arrivals_swept") is not None else ""))
    same_plans = all(c["motion_time_s"] == cur["motion_time_s"] and c["config_ids"] == cur["config_ids"]
                     and c["min_clearance_m"] == cur["min_clearance_m"] for c in now.values())
    print(f"this planner's variants give the same plan: {same_plans}")
    if base is not None:
        same = base["config_ids"] == cur["config_ids"]
        print(f"same configurations as rev {args.baseline}: {same}; motion this/rev = "
              f"{cur['motion_time_s'] / base['motion_time_s']:.4f}")


if __name__ == "__main__":
    main()
