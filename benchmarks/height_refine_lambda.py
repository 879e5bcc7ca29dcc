"""The fusion weight of pipeline.photometric, swept on one BTF: per sample, the normals' slope
gain against the truth's and the fused heights' RMS error for each lambda (heights only, no
rectification: the cheap half of benchmarks/height_refine.py). The slopes are deblurred as the
process stage deblurs them (pipeline.blur) unless --no-deblur.

Run: OMP_NUM_THREADS=1 .venv/bin/python benchmarks/height_refine_lambda.py --session S --btf B [--lam 0.05 0.01 0.002] [--no-deblur]
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def main(argv=None):
    from pipeline.btf_io import read_exr, read_manifest, read_stereo_height, texture_path
    from pipeline.grid import TexelGrid
    from pipeline.blur import btf_blur
    from pipeline.photometric import (PS_DEFAULTS, deblur_slopes, fuse_nehab_2005, select_observations,
                                      slopes_from_normals, woodham_1980_robust)
    from pipeline.session import read_session_input

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--session", required=True, help="the session whose truth/ the BTF is measured against")
    ap.add_argument("--btf", required=True)
    ap.add_argument("--lam", type=float, nargs="+", default=[0.05, 0.01, 0.002])
    ap.add_argument("--no-deblur", action="store_true", help="the slopes as the textures give them")
    a = ap.parse_args(argv)
    m = read_manifest(a.btf)
    g = TexelGrid.from_dict(m["grid"])
    blur = btf_blur(m, read_session_input(a.session, log=lambda msg: None).rig.camera)
    h0 = read_stereo_height(a.btf)
    recs = [r for r in m["configurations"] if r.get("name")]
    L = [np.array(r["light_dir"]) for r in recs]
    V = [np.array(r["view_dir"]) for r in recs]
    sel = select_observations(L, V, PS_DEFAULTS)
    tex = [read_exr(texture_path(a.btf, recs[k])).mean(-1) for k in sel]
    print(f"{len(sel)} of {len(recs)} configurations pass the rules")
    for i in range(len(g.windows)):
        w = g.sample_window(i)
        t = np.load(Path(a.session) / "truth" / f"height_s{i}.npy")
        ps = woodham_1980_robust(np.stack([x[w] for x in tex]), [L[k] for k in sel], [V[k] for k in sel])
        p, q = slopes_from_normals(ps["normal"])
        ok = ps["ok"]
        if not a.no_deblur:  # as the process stage does
            p, q, _cov = deblur_slopes(p, q, ok, [recs[k] for k in sel], blur, g, w, PS_DEFAULTS["deblur_max_gain"])
        tp, tq = np.gradient(t, axis=1), np.gradient(t, axis=0)
        print(f"sample {i}: confident {ok.mean():.2f}, slope gain d/dcol {np.polyfit(tp[ok], p[ok], 1)[0]:.2f} "
              f"d/drow {np.polyfit(tq[ok], q[ok], 1)[0]:.2f}, stereo RMS {np.sqrt(np.mean((h0[w] - t) ** 2)):.3f}")
        for lam in a.lam:
            h = fuse_nehab_2005(h0[w].astype(float), p, q, ok, lam=lam)
            print(f"   lambda {lam:g}: RMS {np.sqrt(np.mean((h - t) ** 2)):.3f}, amplitude {h.std() / t.std():.2f}")


if __name__ == "__main__":
    main()
