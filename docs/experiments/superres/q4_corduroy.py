"""Corduroy window of q4: Roy, Pons and SR heights against the truth (height RMS, relief gain)."""
import sys, json, time, pickle, numpy as np
sys.path.insert(0, "/work/main"); sys.path.insert(0, "/work/main/benchmarks")
from pathlib import Path
from geometry_trade import modeling_views
from pipeline.process import Camera, modeling_images
from pipeline.grid import TexelGrid
from pipeline.heightfield import reconstruct_height
from pipeline.mvs_refine import refine_photoconsistency, refine_superresolution
from pipeline.evaluate import true_height_map
nviews = int(sys.argv[1]); iters = int(sys.argv[2]); ups = 2; kw = json.loads(sys.argv[3]) if len(sys.argv) > 3 else {}; minel = float(sys.argv[4]) if len(sys.argv) > 4 else 0
btf = Path("/work/figs/q4/btf"); man = json.loads((btf / "manifest.json").read_text())
cache = Path("/work/figs/sr/imgs.pkl")
if cache.exists():
    images, cams, psf = pickle.loads(cache.read_bytes())
else:
    vrecs, n_all, sess = modeling_views(man["session"]["dir"], man, False)
    cal = man["calibration"]["intrinsics"]
    cam = Camera(np.asarray(cal["K"], float), np.asarray(cal["dist"], float))
    images, cams, _fb, psf = modeling_images(vrecs, cam, TexelGrid.from_dict(man["grid"]), sess.rig, man["options"]["demosaic"])
    cache.write_bytes(pickle.dumps((images, cams, psf)))
grid = TexelGrid.from_dict(man["grid"])
ht, _ = true_height_map(Path(man["session"]["dir"]) / "truth", grid)
o = man["options"]
w = 1
t = time.perf_counter()
res = reconstruct_height(images, cams, grid, z_range_m=tuple(z * 1e-3 for z in o["height_z_range_mm"]), n_levels=o["height_levels"],
                         smoothness=o["height_smoothness"], window=w, max_views=nviews)
print("psf", psf, "roy", round(time.perf_counter() - t, 1), "s", flush=True)
truth = ht[res.window]
def m(h):
    a = h - h.mean(); tt = truth - np.nanmean(truth); ok = np.isfinite(tt)
    return f"rms {np.sqrt(np.mean((a[ok]-tt[ok])**2)):.3f} gain {(a[ok]*tt[ok]).sum()/(tt[ok]**2).sum():.2f}"
print("window", res.height.shape, "views", len(res.views_used), "roy", m(res.height), flush=True)
used = res.views_used
def elev(c):
    import cv2
    R, _ = cv2.Rodrigues(np.asarray(c[2], float)); C = -R.T @ np.asarray(c[3], float); return np.degrees(np.arcsin(C[2] / np.linalg.norm(C)))
used = [i for i in used if elev(cams[i]) >= minel]
print("views for refinement", len(used), sorted(round(elev(cams[i])) for i in used), flush=True)
args = ([images[i] for i in used], [cams[i] for i in used], grid, res.window, res.height)
if not kw.pop('skip_pons', False):
    t = time.perf_counter(); hp, ip = refine_photoconsistency(*args, iterations=100)
    print("pons", m(hp), round(time.perf_counter() - t, 1), "s", flush=True)
t = time.perf_counter(); hs, info = refine_superresolution(*args, psf_px=psf, iterations=iters, **kw)
print("sr", iters, kw, m(hs), round(time.perf_counter() - t, 1), "s", {k: v for k, v in info.items() if k not in ("method",)}, flush=True)
np.save(f"/work/figs/sr/h_sr_{nviews}_{iters}_{ups}.npy", hs)
