import sys, json, numpy as np
sys.path.insert(0, "/work/main")
from pathlib import Path
from pipeline.btf_io import read_exr, texture_path
from pipeline.grid import TexelGrid
from pipeline.photometric import woodham_1980_robust, select_observations, PS_DEFAULTS
btf = Path("/work/figs/q4/btf"); man = json.loads((btf / "manifest.json").read_text())
grid = TexelGrid.from_dict(man["grid"])
recs = [r for r in man["configurations"] if r.get("name")]
L = [np.asarray(r["light_dir"], float) for r in recs]; V = [np.asarray(r["view_dir"], float) for r in recs]
sel = select_observations(L, V, PS_DEFAULTS)
texs = [read_exr(texture_path(btf, recs[k])) for k in sel]
names = ["shantung", "corduroy", "cotton", "leather"]
for i in range(4):
    w = grid.sample_window(i)
    st = np.stack([(t.mean(-1) if t.ndim == 3 else t)[w] for t in texs])
    ps = woodham_1980_robust(st, [L[k] for k in sel], [V[k] for k in sel])
    n = ps["normal"].reshape(-1, 3); b = n * ps["rho_pi"].reshape(-1, 1)
    Ls = np.array([L[k] / np.linalg.norm(L[k]) for k in sel])
    I = st.reshape(len(sel), -1)
    pred = Ls @ np.nan_to_num(b).T
    ok = ps["ok"].ravel()
    rel = np.sqrt(np.mean((I - pred)[:, ok] ** 2, 0)) / np.mean(I[:, ok], 0)
    # albedo consistency: |b| per view-direction?  normals' spread (tilt std)
    tilt = np.degrees(np.arccos(np.clip(n[ok, 2], -1, 1)))
    print(names[i], "rel residual median %.3f p90 %.3f" % (np.median(rel), np.percentile(rel, 90)), "tilt median %.1f p90 %.1f" % (np.median(tilt), np.percentile(tilt, 90)))
    print("   kept-residual median %.4f p90 %.4f" % (np.nanmedian(ps["residual_rel"]), np.nanpercentile(ps["residual_rel"], 90)))
