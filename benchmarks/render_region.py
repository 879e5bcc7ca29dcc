"""Region-render benchmark: seconds of region against full-frame renders of the default scene
(twin.simulator.render.render_radiance, same seed), for the top view and views from the thesis's
Fibonacci set (docs/rendering.md, "Measured cost").
Run: .venv/bin/python benchmarks/render_region.py [--views 8] [--repeats 3] [--shape holder]
"""
import argparse
import math
import time
from dataclasses import replace

import numpy as np

from twin.planner.kinematics import angles_from_direction
from twin.simulator.render import choose_variant, render_radiance
from twin.planner.rig import load_rig
from twin.planner.sampling import fibonacci_hemisphere
from twin.simulator.scene import Scene, load_scene


def benchmark_region(scene: Scene, rig, qs, scale: float = 0.125, spp: int = 16, repeats: int = 2,
                     variant: str | None = None) -> list:
    """Seconds of region and full-frame renders for each joint vector in qs (best of ``repeats``
    after one warm-up that compiles the kernels): wall clock and this process's CPU time (all
    threads; steadier on a shared machine), with the region's pixel fraction."""
    rows = []
    for q in qs:
        row = {"q_deg": np.round(np.degrees(q), 1).tolist()}
        for region in (True, False):
            kw = dict(scale=scale, spp=spp, variant=variant, region=region)
            img = render_radiance(scene, rig, q, seed=0, **kw)
            wall = cpu = math.inf
            for k in range(repeats):
                t0, c0 = time.perf_counter(), time.process_time()
                render_radiance(scene, rig, q, seed=k + 1, **kw)
                wall, cpu = min(wall, time.perf_counter() - t0), min(cpu, time.process_time() - c0)
            tag = "region" if region else "full"
            row[f"{tag}_s"], row[f"{tag}_cpu_s"] = wall, cpu
            if region:
                row["pixels"] = float((img.sum(-1) > 0).mean())
        row["speedup"], row["cpu_speedup"] = row["full_s"] / row["region_s"], row["full_cpu_s"] / row["region_cpu_s"]
        rows.append(row)
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(prog="benchmarks/render_region.py", description="Region-render benchmark.")
    p.add_argument("--scene", default=None)
    p.add_argument("--scale", type=float, default=0.125)
    p.add_argument("--spp", type=int, default=16)
    p.add_argument("--views", type=int, default=8, help="camera views from the thesis's Fibonacci set")
    p.add_argument("--variant", default=None)
    p.add_argument("--shape", default=None, choices=("holder", "samples_and_targets"), help="override region.shape")
    p.add_argument("--repeats", type=int, default=2)
    a = p.parse_args(argv)
    scene, rig = load_scene(a.scene) if a.scene else load_scene(), load_rig()
    if a.shape:
        scene = replace(scene, region_shape=a.shape)
    d = fibonacci_hemisphere(40)
    d = d[d[:, 2] > math.sin(rig.geometry.min_elevation)]
    az, el = angles_from_direction(d[np.linspace(0, len(d) - 1, a.views).round().astype(int)])
    qs = [np.array([0.0, math.pi / 2, math.pi, math.radians(45)])]
    qs += [np.array([z, e, z + math.pi, math.radians(45)]) for z, e in zip(az, el)]
    rows = benchmark_region(scene, rig, qs, a.scale, a.spp, a.repeats, variant=a.variant)
    print(f"variant {choose_variant(a.variant)}, scale {a.scale}, {a.spp} spp, region {scene.region_shape}")
    print(f"{'camera az,el (deg)':>20} {'region px':>9} {'wall s':>13} {'x':>5} {'cpu s':>13} {'x':>5}")
    for r in rows:
        print(f"{r['q_deg'][0]:>9.1f},{r['q_deg'][1]:>5.1f}      {r['pixels']:>9.3f} "
              f"{r['region_s']:>6.3f}/{r['full_s']:<6.3f} {r['speedup']:>5.2f} "
              f"{r['region_cpu_s']:>6.3f}/{r['full_cpu_s']:<6.3f} {r['cpu_speedup']:>5.2f}")
    for k in ("speedup", "cpu_speedup"):
        sp = [r[k] for r in rows]
        print(f"{k}: median {np.median(sp):.2f} (min {min(sp):.2f}, max {max(sp):.2f})")


if __name__ == "__main__":
    main()
