import sys, time, numpy as np
sys.path.insert(0, "/work/main"); sys.path.insert(0, "/work/main/tests")
from scipy.ndimage import gaussian_filter
import test_pipeline_heightfield as T
from pipeline.heightfield import reconstruct_height
from pipeline.mvs_refine import refine_photoconsistency, refine_superresolution
for seed in [20261213, 0, 1]:
    rng = np.random.default_rng(seed)
    grid = T._grid()
    images, cameras = T._views(rng, T._wales)
    images = [gaussian_filter(i, 0.7).astype(np.float32) for i in images]
    x, y = grid.xy(); truth = T._wales(x, y) / T.SPACING
    r = reconstruct_height(images, cameras, grid, z_range_m=(-0.3e-3, 0.3e-3), n_levels=3, smoothness=0.05, selection=None)
    inner = (slice(6, -6), slice(6, -6))
    rms = lambda h: float(np.sqrt(np.mean((h - truth)[inner] ** 2)))
    hp, _ = refine_photoconsistency(images, cameras, grid, r.window, r.height, threads=1)
    out = [seed, rms(r.height), rms(hp)]
    for p0, it in [(0.7, 30), (1.0, 30)]:
        t = time.perf_counter()
        h, info = refine_superresolution(images, cameras, grid, r.window, r.height, psf_px=p0, iterations=it, threads=1)
        out += [p0, it, rms(h), round(info["psf_px"], 3), round(time.perf_counter() - t, 1)]
    print(out, flush=True)
