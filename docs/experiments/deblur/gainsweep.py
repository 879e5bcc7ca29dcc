"""Corduroy and the other samples: texel RMS after the photometric refinement from height_stereo.exr on
the BTF's final textures, the slopes deblurred with deblur_max_gain in GAINS (0: not deblurred).
Run from the repository root: PYTHONPATH=. .venv/bin/python docs/experiments/deblur/gainsweep.py BTF_DIR 0,2,4,8"""
import sys, json, numpy as np
from pathlib import Path
from pipeline.btf_io import read_stereo_height
from pipeline.evaluate import true_height_map
from pipeline.grid import TexelGrid
from pipeline.photometric import refine_btf_height
from pipeline.blur import btf_blur
from twin.planner.rig import load_rig
btf = Path(sys.argv[1]); man = json.loads((btf / "manifest.json").read_text())
gains = [float(g) for g in sys.argv[2].split(",")]
grid = TexelGrid.from_dict(man["grid"])
ht, _ = true_height_map(Path(man["session"]["dir"]) / "truth", grid)
h0 = read_stereo_height(btf)
blur = btf_blur(man, load_rig(man["session"]["rig"]["path"]).camera)  # as the process stage builds it
for g in gains:
    h1, info = refine_btf_height(btf, man, h0, grid, blur=blur if g > 0 else None, deblur_max_gain=max(g, 1))
    out = []
    for i in range(len(grid.windows)):
        w = grid.sample_window(i); d = h1[w] - ht[w]
        out.append(f"{np.sqrt(np.nanmean(d**2)):.3f}")
    print("gain", g, " ".join(out), flush=True)
