"""`rigtwin fit` on a UBO2014 .btf of 64 x 64 texels and all 151 x 151 = 22801 directions
(issue 36; README "Interchange"): wall time and peak memory of the fit, and its Table 4.2 line
(neural(8) against PCA(8)).

No Bonn material can be downloaded here, so the file is written by the project's UBO2014 writer
(pipeline.btf.interchange_write.write_ubo2014, 101 DFMF components, float16) from a synthetic
spatially varying material on the 151-direction grid: per texel an albedo, a tilted normal
(a bump pattern) and a glossy lobe of varying width and strength, evaluated at every
configuration (f cos(theta_l), shadowed below the tilted horizon). The fit is the command line
itself, in a child process: its peak resident memory (ru_maxrss) includes reading the file.

    .venv/bin/python benchmarks/interchange_ubo2014_fit.py [--texels 64] [--out out/bench_ubo2014]
"""
from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.btf import dataset as D  # noqa: E402
from pipeline.btf import interchange as X  # noqa: E402
from pipeline.btf import interchange_write as W  # noqa: E402


def material(n: int, light, view, seed: int = 0) -> np.ndarray:
    """(P, n*n, 3) float32 reflectance of the synthetic material (module docstring)."""
    rng = np.random.default_rng([seed, 36])
    yy, xx = np.mgrid[0:n, 0:n] / n
    albedo = np.stack([0.35 + 0.25 * np.sin(2 * np.pi * (3 * xx + c)) * np.cos(2 * np.pi * 2 * yy) for c in (0, 0.2, 0.4)], -1)
    albedo = np.clip(albedo + rng.normal(0, 0.03, albedo.shape), 0.03, 0.9).reshape(-1, 3)
    gx, gy = 0.35 * np.cos(2 * np.pi * 4 * xx), 0.35 * np.sin(2 * np.pi * 3 * yy)
    nrm = np.stack([-gx, -gy, np.ones_like(gx)], -1).reshape(-1, 3)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    expo = (10 + 60 * (0.5 + 0.5 * np.sin(2 * np.pi * (xx + yy)))).reshape(-1)
    ks = (0.1 + 0.3 * (0.5 + 0.5 * np.cos(2 * np.pi * 5 * xx))).reshape(-1)
    out = np.empty((len(light), n * n, 3), np.float32)
    for p0 in range(0, len(light), 512):
        lg, vw = light[p0:p0 + 512], view[p0:p0 + 512]
        h = lg + vw
        h /= np.linalg.norm(h, axis=1, keepdims=True)
        cl = np.clip(lg @ nrm.T, 0, None)  # (p, T)
        cv = np.clip(vw @ nrm.T, 0, None)
        nh = np.clip(h @ nrm.T, 0, None)
        spec = ks[None] * nh ** expo[None] * (cv > 0)
        f = albedo[None] / np.pi * cl[..., None] + (spec * cl)[..., None]
        out[p0:p0 + 512] = f * (lg[:, 2:3, None] > 0)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--texels", type=int, default=64)
    ap.add_argument("--out", default="out/bench_ubo2014")
    ap.add_argument("--steps", type=int, help="neural steps (default: rigtwin fit's own)")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    f = out / f"synthetic_W{args.texels}xH{args.texels}_L151xV151.btf"
    t0 = time.perf_counter()
    if not f.exists():
        light, view = X.grid_configurations(X.grid_151())
        data = D.BTFData(material(args.texels, light, view), light, view, (args.texels, args.texels), name="synthetic")
        rep = W.write_ubo2014(data, f)
        del data
        print(f"wrote {f} ({rep['bytes'] / 1e6:.1f} MB, {rep['components']} components) in {time.perf_counter() - t0:.0f} s; "
              f"DFMF error rms {rep['error']['grid']['rms']:.4g} ({100 * rep['error']['grid']['rms_relative']:.2f} %)")
        (out / "write_report.json").write_text(json.dumps(rep, indent=1))
    cmd = [sys.executable, "-m", "rigtwin", "fit", str(f), "--model", "neural", "--latent", "8", "--no-progress",
           "--out", str(out / "model")]
    if args.steps:
        cmd += ["--steps", str(args.steps)]
    t1 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t1
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    peak_gb, cpu = ru.ru_maxrss * 1024 / 2 ** 30, ru.ru_utime + ru.ru_stime
    print(r.stdout + r.stderr)
    if r.returncode:
        sys.exit(r.returncode)
    m = json.loads((out / "model" / "metrics.json").read_text())
    res = {"file": str(f), "texels": args.texels, "configurations": m["data"]["n_configurations"],
           "fit_wall_s": wall, "fit_cpu_s": cpu, "load_average_1min": __import__("os").getloadavg()[0],
           "fit_peak_rss_gib": peak_gb, "neural8_rms": m["rms"],
           "pca8_rms": m["baselines"]["pca8"]["rms"], "neural8_heldout": m.get("rms_heldout_angles"),
           "pca8_heldout": m["baselines"]["pca8"].get("rms_heldout_angles"), "command": " ".join(cmd)}
    (out / "bench.json").write_text(json.dumps(res, indent=1))
    print(f"rigtwin fit: {wall:.0f} s wall ({cpu:.0f} s CPU, load average {res['load_average_1min']:.1f}), peak memory {peak_gb:.2f} GiB; neural(8) rms {res['neural8_rms']:.4f} vs "
          f"PCA(8) {res['pca8_rms']:.4f}; held-out {res['neural8_heldout']:.4f} vs {res['pca8_heldout']:.4f}")


if __name__ == "__main__":
    main()
