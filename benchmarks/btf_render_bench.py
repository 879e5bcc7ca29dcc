"""The ``btf`` material's cost, side by side in one run:

1. queries per second of the three models inside a Dr.Jit kernel (twin.simulator.btf_bsdf.btf_value on
   random texels and (light, view) pairs, one launch, warm kernel) against the numpy decoder of
   benchmarks/decode_bench.py (pipeline.btf.export.decode) on the same queries;
2. time per closed-loop photo (render_radiance of the default scene, LED, the sample's region)
   with sample 0 as its SVBRDF (btf_svbrdf) and as a sampled / PCA / neural btf material of the
   twin's truth, at the given scales and spp (second call of each: the kernel compiled);
3. time per material preview (twin.simulator.preview.render_preview: the draped cloth, 160 x 160
   px, sky and sun, path depth 3) of each model at the given spp (second call of each). The
   cloth has no analytic SVBRDF to set beside them: the twin's SVBRDF is a sample in its holder.

    python benchmarks/btf_render_bench.py [--queries 200000] [--scales 1/16,1/8] [--spp 4,16,64]

Synthetic models of the thesis's sizes (decoder 4 x 106, latent 8; PCA(8); 37 views x 40 lights
of the thesis pattern): the cost does not depend on the values. One thread where the library
allows it (OMP_NUM_THREADS=1; Dr.Jit's LLVM backend uses its own pool: DRJIT_NUM_THREADS=1).
"""
from __future__ import annotations

import argparse
import os
import time

import numpy as np


def _frac(t):
    a, _, b = t.partition("/")
    return float(a) / float(b) if b else float(a)


def _second_call(fn) -> float:
    """Seconds of fn(1), after fn(0) has compiled its kernels."""
    fn(0)
    t0 = time.perf_counter()
    fn(1)
    return time.perf_counter() - t0


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--queries", type=int, default=200_000)
    p.add_argument("--scales", default="1/16,1/8")
    p.add_argument("--spp", default="4,16,64")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import drjit as dr

    from pipeline.btf.dataset import pattern_configurations
    from pipeline.btf.export import decode
    from pipeline.btf.neural import make_decoder
    from pipeline.btf.export import decoder_arrays
    from pipeline.btf.render_model import AngularTables, RenderModel
    from pipeline.render_check import material_placement
    from twin.simulator import btf_bsdf as B
    from twin.simulator import render as R
    from twin.planner.rig import load_rig
    from twin.planner.sampling import make_pattern
    from twin.simulator.scene import load_scene

    rng = np.random.default_rng(a.seed)
    rig, scene = load_rig(), load_scene()
    mi = R.use_variant(R.choose_variant())
    dr.set_thread_count(1)
    L, V = pattern_configurations(make_pattern("thesis"), rig)
    n = 64
    tables = AngularTables.build(L, V)
    mean, std = np.full((n, n), -1.5, np.float32), np.full((n, n), 0.5, np.float32)
    lat = rng.normal(0, 0.5, (n, n, 8)).astype(np.float32)
    import torch

    torch.manual_seed(a.seed)
    w = decoder_arrays(make_decoder(8))
    models = {
        "sampled": RenderModel("sampled", (n, n), None, tables, values=rng.uniform(0, 0.5, (len(L), n, n, 3)).astype(np.float32)),
        "pca": RenderModel("pca", (n, n), None, tables, basis=rng.normal(0, 0.1, (8, len(L), 3)).astype(np.float32),
                           maps=lat, mean=mean, std=std, eps=0.01),
        "neural": RenderModel("neural", (n, n), None, None, maps=lat, mean=mean, std=std, eps=0.01, weights=w),
    }
    Q = a.queries

    def hemi(k):
        d = rng.normal(size=(k, 3))
        d[:, 2] = np.abs(d[:, 2]) + 0.05
        return (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)

    ql, qv = hemi(Q), hemi(Q)
    tx, ty = rng.uniform(0, n, Q).astype(np.float32), rng.uniform(0, n, Q).astype(np.float32)
    print(f"queries per second, {Q} random queries, 1 thread ({mi.variant()})")
    print("| model | Dr.Jit kernel (q/s) | numpy (q/s) |")
    print("| --- | --- | --- |")
    keys = {}
    for name, m in models.items():
        keys[name] = B.register_model(m)
        dev = B.device_model(mi, keys[name])
        vl = mi.Vector3f(*(mi.Float(ql[:, k]) for k in range(3)))
        vv = mi.Vector3f(*(mi.Float(qv[:, k]) for k in range(3)))
        best = 1e9
        for _ in range(3):
            t0 = time.perf_counter()
            out = B.btf_value(mi, dev, mi.Float(tx), mi.Float(ty), vl, vv, False, mi.Bool(True))
            dr.eval(out)
            dr.sync_thread()
            best = min(best, time.perf_counter() - t0)
        npq = "-"
        if name == "neural":
            r, c = ty.astype(int), tx.astype(int)
            t0 = time.perf_counter()
            decode(lat[r, c], ql, qv, w, mean[r, c], std[r, c], 0.01)
            npq = f"{Q / (time.perf_counter() - t0):.3g}"
        print(f"| {name} | {Q / best:.3g} | {npq} |")
    print()
    print("time per closed-loop photo (s), default scene, sample 0, view 60 deg, LED, region render")
    from pipeline.render_check import unshot_joints

    q = unshot_joints(rig, [60.0])[0][1]
    s = scene.samples[0]
    from pipeline.grid import holder_grid

    from twin.planner.physical import load_physical

    g = holder_grid(rig, load_physical(scene.physical)).to_dict()
    sw = holder_grid(rig, load_physical(scene.physical)).windows[0]
    print("| scale | spp | btf_svbrdf | " + " | ".join(models) + " |")
    print("| --- | --- | --- | " + " | ".join("---" for _ in models) + " |")
    for sc in a.scales.split(","):
        for spp in (int(x) for x in a.spp.split(",")):
            row = []
            for name in ["svbrdf", *models]:
                mat = None
                if name != "svbrdf":
                    uvs, uvo = material_placement(rig, scene, s, g, (sw[0] + 70, sw[2] + 70))
                    mat = {s.name: B.btf_dict(keys[name], uvs, uvo)}
                t = _second_call(lambda rep: R.render_radiance(scene, rig, q, scale=_frac(sc), spp=spp, seed=rep,
                                                               materials=mat))
                row.append(f"{t:.2f}")
            print(f"| {sc} | {spp} | " + " | ".join(row) + " |")
    print()
    print("time per material preview (s), 160 x 160 px, the cloth tiled 4 x 4")
    from twin.simulator.preview import render_preview

    print("| spp | " + " | ".join(models) + " |")
    print("| --- | " + " | ".join("---" for _ in models) + " |")
    for spp in (int(x) for x in a.spp.split(",")):
        row = []
        for m in models.values():
            row.append(f"{_second_call(lambda rep: render_preview(m, spp=spp, seed=rep)):.2f}")
        print(f"| {spp} | " + " | ".join(row) + " |")


if __name__ == "__main__":
    main()
