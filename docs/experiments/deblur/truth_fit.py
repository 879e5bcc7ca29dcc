"""The twin's own truth reflectance (local reflection, no noise, no blur) of the photometric
configurations of q4, fitted per texel by a Lambertian model with flat and with the true normals.
Twin study. Run from the repository root: PYTHONPATH=. .venv/bin/python docs/experiments/deblur/truth_fit.py
(paths: /work/figs/q4)"""
import json

import numpy as np
from pathlib import Path
from pipeline.evaluate import true_height_map
from pipeline.grid import TexelGrid
from pipeline.photometric import PS_DEFAULTS, select_observations
btf = Path("/work/figs/q4/btf_db"); man = json.loads((btf / "manifest.json").read_text())
grid = TexelGrid.from_dict(man["grid"]); ht, _ = true_height_map(Path(man["session"]["dir"]) / "truth", grid)
recs = [r for r in man["configurations"] if r.get("name")]
L = np.array([r["light_dir"] for r in recs]); V = np.array([r["view_dir"] for r in recs])
sel = select_observations(L, V, PS_DEFAULTS)
for win in (0, 1, 3):
    w = grid.sample_window(win)
    T = np.stack([np.load(f"/work/figs/q4/session/truth/reflectance/c{recs[k]['id']:04d}.npz")[f"s{win}"] for k in sel])
    I = T.mean(-1).reshape(len(sel), -1)
    rgb = T.mean(0).reshape(-1, 3); mat = (rgb[:, 1] / np.maximum(rgb[:, 0], 1e-9) > 0.3).astype(int)
    h = ht[w]; hy, hx = np.gradient(h)
    n = np.stack([-hx, -hy, np.ones_like(h)], -1).reshape(-1, 3); n /= np.linalg.norm(n, axis=1, keepdims=True)
    if True:
        for name, N in (("flat", np.tile([0, 0, 1.0], (I.shape[1], 1))), ("true", n)):
            C = np.clip(N @ L[sel].T, 0, None).T
            a = (C * I).sum(0) / (C * C).sum(0)
            rel = np.sqrt(((I - a * C) ** 2).mean(0)) / I.mean(0)
            print(win, name, "Lambertian resid on the TRUTH reflectance", round(float(np.median(rel)), 4))
