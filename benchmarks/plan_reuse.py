"""How much a re-plan reuses from the disk cache (twin.planner.arrival_cache) after an edit of the
pattern: a ``file`` pattern of Fibonacci views and lights is planned, then the same less its last
view, then the first again, each as a new process would (``forget_arrivals``) with one cache
folder. Prints the configurations, the arrivals and detour legs swept, and the time of each.
Run: .venv/bin/python benchmarks/plan_reuse.py [--n 40]
"""
import argparse
import json
import os
import tempfile
import time

from twin.planner.arrivals import forget_arrivals
from twin.planner.plan import make_plan
from twin.planner.rig import load_rig
from twin.planner.sampling import fibonacci_hemisphere, make_pattern

MIN_Z = 0.1  # directions below about 6 deg of elevation left out (the rig's 5 deg limit and margin)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=40, help="Fibonacci points for the views and for the lights")
    args = ap.parse_args()
    rig = load_rig()
    views, lights = fibonacci_hemisphere(args.n), fibonacci_hemisphere(args.n, azimuth_offset=0.3)
    views, lights = views[views[:, 2] > MIN_Z], lights[lights[:, 2] > MIN_Z]
    with tempfile.TemporaryDirectory(prefix="plan_reuse_") as tmp:
        os.environ["RIGTWIN_CACHE"] = os.path.join(tmp, "cache")
        for tag, v in (("first", views), ("one view removed", views[:-1]), ("first again", views)):
            path = os.path.join(tmp, "directions.json")
            with open(path, "w") as f:
                json.dump({"views": v.tolist(), "lights": lights.tolist()}, f)
            forget_arrivals(rig)
            t0 = time.perf_counter()
            res = make_plan(rig, make_pattern("file", directions=path), progress=False)
            print(f"{tag}: {len(res.order)} configurations, {res.arrivals_swept} arrivals and detour legs swept, "
                  f"{time.perf_counter() - t0:.2f} s (moves_and_sweep {res.timings_s['moves_and_sweep']:.2f} s), "
                  f"motion {res.motion_time_s:.1f} s")


if __name__ == "__main__":
    main()
