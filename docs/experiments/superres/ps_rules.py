import sys, json, numpy as np
sys.path.insert(0, "/work/main")
from pathlib import Path
from pipeline.btf_io import read_exr
from pipeline.evaluate import true_height_map
from pipeline.grid import TexelGrid
from pipeline.photometric import refine_btf_height
btf = Path(sys.argv[1]); man = json.loads((btf / "manifest.json").read_text())
grid = TexelGrid.from_dict(man["grid"])
ht, _ = true_height_map(Path(man["session"]["dir"]) / "truth", grid)
h0 = read_exr(btf / "height_stereo.exr")
for kw in [{}, {"min_light_elevation_deg": 15.0}, {"min_view_elevation_deg": 30.0}, {"min_light_elevation_deg": 15.0, "min_view_elevation_deg": 30.0}, {"specular_cone_deg": 10.0}]:
    h1, info = refine_btf_height(btf, man, h0, grid, **kw)
    out = []
    for k, (r0, r1, c0, c1) in enumerate(grid.windows):
        w = (slice(r0, r1), slice(c0, c1)); a = h1[w] - h1[w].mean(); t = ht[w] - np.nanmean(ht[w]); ok = np.isfinite(t)
        out.append(f"{np.sqrt(np.mean((a[ok]-t[ok])**2)):.3f}")
    print(kw, len(info["configurations"]), " ".join(out), flush=True)
