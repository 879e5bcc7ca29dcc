import sys, time, numpy as np
sys.path.insert(0, "/work/main"); sys.path.insert(0, "/work/main/tests")
from scipy.ndimage import gaussian_filter
import test_pipeline_heightfield as T
from pipeline.heightfield import reconstruct_height
from pipeline.mvs_refine import refine_photoconsistency, refine_superresolution
blur = float(sys.argv[1]) if len(sys.argv) > 1 else 0.7
iters = int(sys.argv[2]) if len(sys.argv) > 2 else 60
rng = np.random.default_rng(20261213)
grid = T._grid()
images, cameras = T._views(rng, T._wales)
if blur > 0:
    images = [gaussian_filter(i, blur).astype(np.float32) for i in images]
x, y = grid.xy(); truth = T._wales(x, y) / T.SPACING
r = reconstruct_height(images, cameras, grid, z_range_m=(-0.3e-3, 0.3e-3), n_levels=3, smoothness=0.05, selection=None)
inner = (slice(8, -8), slice(8, -8))
rms = lambda h: float(np.sqrt(np.mean((h - truth)[inner] ** 2)))
def gainf(h):
    a = (h - h[inner].mean())[inner].ravel(); b = (truth - truth[inner].mean())[inner].ravel(); return float(a @ b / (b @ b))
print("blur", blur, "roy", rms(r.height), "gain", gainf(r.height), flush=True)
t = time.perf_counter(); h, info = refine_photoconsistency(images, cameras, grid, r.window, r.height, threads=1)
print("pons", rms(h), "gain", gainf(h), f"{time.perf_counter()-t:.1f}s", flush=True)
for psf in [float(p) for p in sys.argv[3].split(",")]:
    t = time.perf_counter()
    h, info = refine_superresolution(images, cameras, grid, r.window, r.height, psf_px=psf, iterations=iters, threads=1)
    print("sr psf", psf, rms(h), "gain", gainf(h), f"{time.perf_counter()-t:.1f}s", {k: v for k, v in info.items() if k != 'method'}, flush=True)
