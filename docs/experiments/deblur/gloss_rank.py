"""Does the shantung's shading carry its relief once a gloss term is allowed? Per texel of the
shantung's window, the 5 photometric configurations' textures fitted by I_k = a (n . l_k) + s g_k^m:
albedo a and gloss weight s per texel, a gloss profile g^m per configuration shared by the texels
of one thread colour m (warp red / weft gold, told apart by the texture's green-over-red ratio),
fitted by alternating least squares, once with flat normals and once with the truth's (blurred by
SIGMA texels). Twin study (reads the truth). Run from the repository root:
PYTHONPATH=. .venv/bin/python docs/experiments/deblur/gloss_rank.py BTF_DIR [WINDOW] [SIGMA]"""
import json
import sys
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter

from pipeline.btf_io import read_exr, texture_path
from pipeline.evaluate import true_height_map
from pipeline.grid import TexelGrid
from pipeline.photometric import PS_DEFAULTS, select_observations

btf = Path(sys.argv[1])
win = int(sys.argv[2]) if len(sys.argv) > 2 else 0
sigma = float(sys.argv[3]) if len(sys.argv) > 3 else 0.75
man = json.loads((btf / "manifest.json").read_text())
grid = TexelGrid.from_dict(man["grid"])
ht, _ = true_height_map(Path(man["session"]["dir"]) / "truth", grid)
recs = [r for r in man["configurations"] if r.get("name")]
L = np.array([r["light_dir"] for r in recs], float)
V = np.array([r["view_dir"] for r in recs], float)
sel = select_observations(L, V, PS_DEFAULTS)
w = grid.sample_window(win)
T = np.stack([read_exr(texture_path(btf, recs[k]))[w] for k in sel])  # N ny nx 3
I = T.mean(-1).reshape(len(sel), -1)
rgb = T.mean(0).reshape(-1, 3)
mat = (rgb[:, 1] / np.maximum(rgb[:, 0], 1e-9) > 0.3).astype(int)  # 0 warp (red), 1 weft (gold)
print(f"window {win}: {len(sel)} configurations, material fractions {np.bincount(mat, minlength=2) / mat.size}")
h = gaussian_filter(ht[w], sigma) if sigma > 0 else ht[w]
hy, hx = np.gradient(h)
n = np.stack([-hx, -hy, np.ones_like(h)], -1).reshape(-1, 3)
n /= np.linalg.norm(n, axis=1, keepdims=True)
for name, normals in (("flat", np.tile([0.0, 0.0, 1.0], (I.shape[1], 1))), ("true", n)):
    C = np.clip(normals @ L[sel].T, 0, None).T  # N P shading
    for gloss in (False, True):
        g = np.ones((len(sel), 2)) * 0.1
        for _ in range(30 if gloss else 1):
            G = g[:, mat] if gloss else np.zeros_like(C)
            A = np.stack([C, G], -1) if gloss else C[..., None]  # N P m
            M = np.einsum("npi,npj->pij", A, A) + 1e-12 * np.eye(A.shape[-1])
            b = np.einsum("npi,np->pi", A, I)
            x = np.linalg.solve(M, b[..., None])[..., 0]
            if not gloss:
                break
            a, s = x[:, 0], x[:, 1]
            R = I - a * C  # what the gloss term must carry
            for m in (0, 1):
                sel_m = mat == m
                g[:, m] = (R[:, sel_m] * s[sel_m]).sum(1) / max((s[sel_m] ** 2).sum(), 1e-12)
        pred = np.einsum("npi,pi->np", A, x)
        rel = np.sqrt(((I - pred) ** 2).mean(0)) / I.mean(0)
        print(f"  {name:4s} normals, {'Lambertian + shared gloss' if gloss else 'Lambertian'}: median residual {np.median(rel):.4f}")
