"""Pons's score of the modeling views for the stereo and the photometrically refined heights, per sample, against their true RMS."""
import sys, json, pickle, numpy as np
sys.path.insert(0, "/work/main")
from pathlib import Path
from pipeline.btf_io import read_exr
from pipeline.evaluate import true_height_map
from pipeline.grid import TexelGrid
from pipeline.mvs_refine import refine_photoconsistency
btf = Path("/work/figs/q4/btf"); man = json.loads((btf / "manifest.json").read_text())
images, cams, psf = pickle.loads(Path("/work/figs/sr/imgs.pkl").read_bytes())
grid = TexelGrid.from_dict(man["grid"])
ht, _ = true_height_map(Path(man["session"]["dir"]) / "truth", grid)
hs = {n: read_exr(btf / n) for n in ("height_stereo.exr", "height.exr")}
names = ["shantung", "corduroy", "cotton", "leather"]
for k, (r0, r1, c0, c1) in enumerate(grid.windows):
    w = (slice(r0, r1), slice(c0, c1)); t = ht[w]
    out = []
    for n, h in list(hs.items()) + [("truth", np.nan_to_num(ht))]:
        _, info = refine_photoconsistency(images, cams, grid, w, h[w], iterations=1)
        a = h[w] - h[w].mean(); tt = t - np.nanmean(t); ok = np.isfinite(tt)
        out.append(f"{n}: rms {np.sqrt(np.mean((a[ok]-tt[ok])**2)):.3f} score {info['score_before']:.5f}")
    print(names[k], " | ".join(out), flush=True)
