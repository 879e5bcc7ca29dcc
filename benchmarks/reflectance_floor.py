"""What limits the reflectance error when the geometry is exact (issue 20): two checks on a
twin capture and a BTF rectified with the true heights (``geometry_trade.py --true-heights``
makes one).

  shadowed-truth CAPTURE OUT   OUT: CAPTURE's files linked, its truth/reflectance recomputed
                               with cast shadows (twin.simulator.render.true_reflectance,
                               shadowed=True); then ``rigtwin evaluate OUT BTF`` against it.
  blur CAPTURE BTF             rel RMS over 4-texel blocks per configuration and sample against
                               the truth blurred by Gaussians of 0 to 1.5 texel (the camera's
                               pixel and blur average more than the truth's texel).

Run: .venv/bin/python benchmarks/reflectance_floor.py shadowed-truth /work/figs/q4/session /tmp/q4shadow
     .venv/bin/python benchmarks/reflectance_floor.py blur /work/figs/q4/session BTF --configs 82 19 284 655 517
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def shadowed_truth(capture, out):
    from twin.planner.rig import load_rig
    from twin.simulator.capture import truth_index
    from twin.simulator.render import true_reflectance
    from twin.simulator.scene import load_scene

    src, dst = Path(capture), Path(out)
    (dst / "truth" / "reflectance").mkdir(parents=True, exist_ok=False)
    for p in src.iterdir():
        if p.name != "truth":
            os.symlink(p.resolve(), dst / p.name)
    for p in (src / "truth").iterdir():
        if p.name != "reflectance":
            os.symlink(p.resolve(), dst / "truth" / p.name)
    tw = json.loads((src / "truth" / "twin.json").read_text())
    scene = load_scene(tw["scene"])
    rig = load_rig(json.loads((src / "session.json").read_text())["rig_path"])
    index = truth_index(scene)  # as the capture writes it
    t0 = time.perf_counter()
    for f in sorted((src / "truth" / "configurations").glob("c*.json")):
        q = np.array(json.loads(f.read_text())["joints"])
        with np.load(src / "truth" / "reflectance" / f"{f.stem}.npz") as old:
            refl = {f"s{i}": true_reflectance(scene, rig, q, sample=k, supersample=tw.get("truth_supersample", 1),
                                              shadowed=True) for k, i in index.items() if f"s{i}" in old.files}
            ratio = {k: float(refl[k].mean() / old[k].mean()) for k in refl}
        np.savez(dst / "truth" / "reflectance" / f"{f.stem}.npz", **refl)
        print(f"{f.stem}: shadowed / unshadowed mean " + " ".join(f"{k} {v:.3f}" for k, v in ratio.items())
              + f"  ({time.perf_counter() - t0:.0f} s)", flush=True)


def blur(capture, btf, configs, sigmas=(0.0, 0.5, 0.75, 1.0, 1.5), crop=8):
    from scipy.ndimage import gaussian_filter

    from pipeline.btf_io import read_exr, read_manifest, texture_path
    from pipeline.evaluate import block_mean
    from pipeline.grid import TexelGrid

    man = read_manifest(btf)
    grid = TexelGrid.from_dict(man["grid"])
    print(f"rel RMS (4-texel blocks, {crop} texels cropped at the edges) per sample against the truth blurred by "
          f"sigma = {', '.join(map(str, sigmas))} texel")
    for cid in configs:
        rec = next(r for r in man["configurations"] if r["id"] == cid)
        tex = read_exr(texture_path(btf, rec)).astype(float)
        cells = []
        with np.load(Path(capture) / "truth" / "reflectance" / f"c{cid:04d}.npz") as z:
            for key in sorted(z.files):
                t = z[key].astype(float)
                e = tex[grid.sample_window(int(key[1:]))][crop:-crop, crop:-crop]
                row = []
                for sg in sigmas:
                    tb = t if sg == 0 else np.stack([gaussian_filter(t[..., c], sg) for c in range(3)], -1)
                    E, T = block_mean(e, 4), block_mean(tb[crop:-crop, crop:-crop], 4)
                    row.append(float(np.sqrt(((E - T) ** 2).sum() / (T ** 2).sum())))
                cells.append(f"{key} " + " ".join(f"{v:.3f}" for v in row))
        print(f"{cid:5d}  " + "  |  ".join(cells))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    s1 = sub.add_parser("shadowed-truth")
    s1.add_argument("capture")
    s1.add_argument("out")
    s2 = sub.add_parser("blur")
    s2.add_argument("capture")
    s2.add_argument("btf")
    s2.add_argument("--configs", type=int, nargs="+", required=True)
    a = ap.parse_args(argv)
    if a.cmd == "shadowed-truth":
        shadowed_truth(a.capture, a.out)
    else:
        blur(a.capture, a.btf, a.configs)


if __name__ == "__main__":
    main()
