"""Grey against SUV (Mallick, Zickler, Kriegman, Belhumeur 2005) photometric stereo per window of a
BTF; the truth scores only. Run: PYTHONPATH=. .venv/bin/python docs/experiments/deblur/suv.py BTF_DIR"""
import sys, json, numpy as np
from pathlib import Path
from pipeline.btf_io import read_exr, texture_path
from pipeline.evaluate import true_height_map
from pipeline.grid import TexelGrid
from pipeline.photometric import woodham_1980_robust, select_observations, slopes_from_normals, fuse_nehab_2005, PS_DEFAULTS

btf = Path(sys.argv[1]); man = json.loads((btf / "manifest.json").read_text())
extra = json.loads(sys.argv[2]) if len(sys.argv) > 2 else {}
grid = TexelGrid.from_dict(man["grid"])
ht, _ = true_height_map(Path(man["session"]["dir"]) / "truth", grid)
h0 = read_exr(btf / "height_stereo.exr") if (btf / "height_stereo.exr").exists() else read_exr(btf / "height.exr")
recs = [r for r in man["configurations"] if r.get("name")]
L = [np.asarray(r["light_dir"], float) for r in recs]; V = [np.asarray(r["view_dir"], float) for r in recs]
opts = dict(PS_DEFAULTS, **extra)
sel = select_observations(L, V, opts)
print("configs", [int(recs[k]["id"]) for k in sel])
tex = np.stack([read_exr(texture_path(btf, recs[k])) for k in sel])  # N ny nx 3
s = np.ones(3) / np.sqrt(3)
# orthonormal basis of the plane orthogonal to s
u = np.array([1, -1, 0]) / np.sqrt(2); v = np.cross(s, u)
J = np.sqrt((tex @ u) ** 2 + (tex @ v) ** 2)
G = tex.mean(-1)
Ls, Vs = [L[k] for k in sel], [V[k] for k in sel]
for k, (r0, r1, c0, c1) in enumerate(grid.windows):
    w = (slice(r0, r1), slice(c0, c1))
    t = ht[w] - np.nanmean(ht[w])
    ty, tx = np.gradient(ht[w])
    for name, st in (("grey", G), ("suv", J)):
        ps = woodham_1980_robust(st[:, w[0], w[1]], Ls, Vs, **extra)
        p, q = slopes_from_normals(ps["normal"])
        ok = ps["ok"]
        gain = np.polyfit(tx[ok], p[ok], 1)[0]
        hf = fuse_nehab_2005(h0[w].astype(float), p, q, ok, lam=0.05)
        a = hf - hf.mean(); m = np.isfinite(t)
        rms = np.sqrt(np.mean((a[m] - t[m]) ** 2))
        g2 = np.polyfit(t[m], a[m], 1)[0]; cc = np.corrcoef(t[m], a[m])[0, 1]
        a0 = h0[w] - h0[w].mean(); rms0 = np.sqrt(np.mean((a0[m] - t[m]) ** 2))
        print(f"win{k} {name}: resid {np.nanmedian(ps['residual_rel']):.3f} ok {ok.mean():.2f} slope gain x {gain:.2f} "
              f"height rms {rms:.3f} (stereo {rms0:.3f}, plane {np.sqrt(np.mean(t[m]**2)):.3f}) gain {g2:.2f} corr {cc:.2f}", flush=True)
