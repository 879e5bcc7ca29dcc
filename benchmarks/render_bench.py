"""Rendering benchmark: time against error, and region against full-frame rendering.

For two configurations of the default scene (a 60 deg and a 10 deg view), each scale and spp is
rendered once and compared with a high-spp reference at the same scale, measured in one run:
- time: wall seconds of the render (kernels compiled by a warm-up render first);
- reflectance noise: RMS of (render - reference) / reference over the pixels that see the
  samples (reference above 5 % of its 99th percentile);
- target centre noise: RMS distance (px, at the rendered scale) between the intensity-weighted
  centres of the green frame targets in the render and in the reference, in a window around
  each visible target's true position.
Then the region speed-up: full frame against region rendering, same seed, for three views.
Run: .venv/bin/python benchmarks/render_bench.py [--scales 1/32,1/16] [--spps 1,4,16,64] [--ref-spp 256]
"""
import argparse
import time
from fractions import Fraction

import numpy as np

from render_region import benchmark_region  # benchmarks/render_region.py (this script's folder)
from twin.simulator.render import choose_variant, frame_target_truth, render_radiance
from twin.planner.rig import load_rig
from twin.simulator.scene import load_scene


def q_for(rig, az_deg, el_deg):
    """Camera at (az, el) on its own side, light 40 deg further round at 45 deg elevation."""
    az, el = np.radians(az_deg), np.radians(el_deg)
    return np.array([az, el, az + np.radians(140.0), np.pi - np.radians(45.0)])


def target_centres(img, truth, half):
    g = np.clip(img[..., 1] - 0.5 * (img[..., 0] + img[..., 2]), 0, None)
    out = []
    for (u, v), vis in zip(truth["pixels"], truth["visible"]):
        if not vis:
            out.append((np.nan, np.nan))
            continue
        u0, v0 = int(round(u)), int(round(v))
        win = g[max(v0 - half, 0):v0 + half + 1, max(u0 - half, 0):u0 + half + 1]
        if win.sum() <= 0:
            out.append((np.nan, np.nan))
            continue
        yy, xx = np.mgrid[max(v0 - half, 0):max(v0 - half, 0) + win.shape[0], max(u0 - half, 0):max(u0 - half, 0) + win.shape[1]]
        out.append(((win * xx).sum() / win.sum(), (win * yy).sum() / win.sum()))
    return np.array(out)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scales", default="1/32,1/16")
    ap.add_argument("--spps", default="1,4,16,64")
    ap.add_argument("--ref-spp", type=int, default=256)
    ap.add_argument("--variant")
    a = ap.parse_args()
    scales = [float(Fraction(s)) for s in a.scales.split(",")]  # "1/16" -> 0.0625
    spps = [int(s) for s in a.spps.split(",")]
    rig, scene = load_rig(), load_scene()
    variant = choose_variant(a.variant)
    print(f"variant {variant}; reference {a.ref_spp} spp")
    print(f"{'view':>8} {'scale':>7} {'spp':>5} {'time s':>8} {'refl. noise':>12} {'centre noise px':>16}")
    for az, el in ((30.0, 60.0), (120.0, 10.0)):
        q = q_for(rig, az, el)
        for scale in scales:
            render_radiance(scene, rig, q, scale=scale, spp=1, variant=variant)  # compile
            ref = render_radiance(scene, rig, q, scale=scale, spp=a.ref_spp, seed=12345, variant=variant)
            truth = frame_target_truth(scene, rig, q, scale)
            half = max(int(round(6e-3 / (rig.camera.footprint / scale))), 3)  # ~6 mm window
            c_ref = target_centres(ref, truth, half)
            lum = ref.mean(-1)
            mask = lum > 0.05 * np.percentile(lum[lum > 0], 99)
            for spp in spps:
                t0 = time.perf_counter()
                img = render_radiance(scene, rig, q, scale=scale, spp=spp, seed=1, variant=variant)
                dt = time.perf_counter() - t0
                rel = (img.mean(-1)[mask] - lum[mask]) / lum[mask]
                d = np.linalg.norm(target_centres(img, truth, half) - c_ref, axis=1)
                print(f"{el:>6.0f}deg {scale:>7.4f} {spp:>5d} {dt:>8.2f} {np.sqrt(np.mean(rel ** 2)):>12.4f} "
                      f"{np.sqrt(np.nanmean(d ** 2)):>16.3f}")
    print("\nregion against full frame (scale 1/8, 16 spp):")
    qs = [q_for(rig, 0, 88), q_for(rig, 30, 45), q_for(rig, 60, 10)]
    for row in benchmark_region(scene, rig, qs, scale=0.125, spp=16, repeats=1, variant=variant):
        print(f"  view {row['q_deg'][:2]} deg: region {row['region_s']:.2f} s, full {row['full_s']:.2f} s, "
              f"speed-up {row['speedup']:.2f} (CPU {row['cpu_speedup']:.2f}), region pixels {100 * row['pixels']:.1f} %")


if __name__ == "__main__":
    main()
