"""Per sample window: the Lambertian fit of the photometric configurations' textures with the true normals
(the truth's heights, optionally blurred by a Gaussian of sigma texels) against flat normals: what part of
the shading a relief explains. Twin study (reads the truth). Run: PYTHONPATH=. .venv/bin/python
docs/experiments/deblur/truen.py BTF_DIR (e.g. the --true-heights copy of benchmarks/geometry_trade.py)"""
import sys, json, numpy as np
from pathlib import Path
from pipeline.btf_io import read_exr, texture_path
from pipeline.evaluate import true_height_map
from pipeline.grid import TexelGrid
from pipeline.photometric import select_observations, PS_DEFAULTS
from scipy.ndimage import gaussian_filter
btf = Path(sys.argv[1]); man = json.loads((btf / "manifest.json").read_text())
grid = TexelGrid.from_dict(man["grid"])
ht, _ = true_height_map(Path(man["session"]["dir"]) / "truth", grid)
recs = [r for r in man["configurations"] if r.get("name")]
L = [np.asarray(r["light_dir"], float) for r in recs]; V = [np.asarray(r["view_dir"], float) for r in recs]
sel = select_observations(L, V, PS_DEFAULTS)
G = np.stack([read_exr(texture_path(btf, recs[k])).mean(-1) for k in sel])
for i in range(4):
    w = grid.sample_window(i)
    for sig in (0, 0.75, 1.0):
        h = gaussian_filter(ht[w], sig) if sig else ht[w]
        hy, hx = np.gradient(h)
        n = np.stack([-hx, -hy, np.ones_like(h)], -1); n /= np.linalg.norm(n, axis=-1, keepdims=True)
        S = np.stack([np.clip(n @ L[k], 0, None) for k in sel])  # shading per obs
        I = G[:, w[0], w[1]]
        a = (S * I).sum(0) / (S * S).sum(0)  # albedo LS
        r = I - a * S
        rel = np.sqrt((r ** 2).mean(0)) / I.mean(0)
        # flat normal residual
        S0 = np.stack([np.full(h.shape, L[k][2]) for k in sel]); a0 = (S0 * I).sum(0) / (S0 * S0).sum(0)
        rel0 = np.sqrt(((I - a0 * S0) ** 2).mean(0)) / I.mean(0)
        per = [f"{np.sqrt(np.mean(r[j]**2))/I.mean():.3f}" for j in range(len(sel))]
        print(i, "blur", sig, f"true-normal resid {np.median(rel):.3f}  flat-normal resid {np.median(rel0):.3f}", "per config", per)
