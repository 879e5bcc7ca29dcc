"""The shantung refined without the residual gate (deblurred slopes), under a few rules and fusion
weights: RMS, correlation and gain against the truth. Run: PYTHONPATH=. .venv/bin/python docs/experiments/deblur/shantung.py BTF_DIR"""
import sys, json, numpy as np
from pathlib import Path
from pipeline.btf_io import read_stereo_height
from pipeline.evaluate import true_height_map
from pipeline.grid import TexelGrid
from pipeline.photometric import refine_btf_height
from pipeline.blur import btf_blur
from twin.planner.rig import load_rig
btf = Path(sys.argv[1]); man = json.loads((btf / "manifest.json").read_text())
grid = TexelGrid.from_dict(man["grid"])
ht, _ = true_height_map(Path(man["session"]["dir"]) / "truth", grid)
h0 = read_stereo_height(btf)
blur = btf_blur(man, load_rig(man["session"]["rig"]["path"]).camera)  # as the process stage builds it
for kw in [dict(), dict(specular_cone_deg=10.0), dict(specular_cone_deg=30.0), dict(trim_sigma=1.5), dict(lam_=0.2), dict(lam_=0.5)]:
    lam = kw.pop("lam_", 0.05)
    h1, info = refine_btf_height(btf, man, h0, grid, blur=blur, max_residual_rel=1.0, lam=lam, **kw)
    w = grid.sample_window(0); t = ht[w]; a = h1[w]
    d = a - t; m = np.isfinite(d)
    cc = np.corrcoef(a[m], t[m])[0, 1]; g = np.polyfit(t[m], a[m], 1)[0]
    print(kw, lam, len(info["configurations"]), f"rms {np.sqrt(np.mean(d[m]**2)):.3f} corr {cc:.2f} gain {g:.2f} std {a[m].std():.3f} truth std {t[m].std():.3f}", flush=True)
