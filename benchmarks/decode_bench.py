"""Queries per second: neural BTF decoder (numpy, the renderer's decode; and torch) against PCA
decode + barycentric angular interpolation (view triangle x light triangle, up to 9 textures),
on the same random queries (texel, light, view), side by side in one run.

    python benchmarks/decode_bench.py [--queries 100000] [--views 37] [--lights 40] [--threads 1]

Synthetic weights (random decoder, random PCA basis) of the thesis's sizes: the cost does not
depend on the values. PCA's interpolation weights are computed per query (the Delaunay
triangle search included), as a renderer must.
"""
from __future__ import annotations

import argparse
import os
import time

import numpy as np


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--queries", type=int, default=100_000)
    p.add_argument("--views", type=int, default=40)
    p.add_argument("--lights", type=int, default=40)
    p.add_argument("--latent", type=int, default=8)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", str(a.threads))
    import torch

    from pipeline.btf import interpolate as I
    from pipeline.btf.dataset import pattern_configurations
    from pipeline.btf.export import decode, decoder_arrays
    from pipeline.btf.neural import make_decoder
    from twin.planner.rig import load_rig
    from twin.planner.sampling import make_pattern

    torch.set_num_threads(a.threads)
    rng = np.random.default_rng(a.seed)
    rig = load_rig()
    L, V = pattern_configurations(make_pattern("thesis", n_views=a.views, n_lights=a.lights), rig)
    P, T, k, Q = len(L), 256 * 256, a.latent, a.queries
    texel = rng.integers(0, T, Q)
    ql = rng.normal(size=(Q, 3))
    ql[:, 2] = np.abs(ql[:, 2]) + 0.1
    ql /= np.linalg.norm(ql, axis=1, keepdims=True)
    qv = rng.normal(size=(Q, 3))
    qv[:, 2] = np.abs(qv[:, 2]) + 0.1
    qv /= np.linalg.norm(qv, axis=1, keepdims=True)

    torch.manual_seed(a.seed)
    dec = make_decoder(k)
    W = decoder_arrays(dec)
    lat = rng.normal(size=(T, k)).astype(np.float32)
    mean, std = np.full(T, -2.0, np.float32), np.ones(T, np.float32)
    coeffs = rng.normal(size=(T, k)).astype(np.float32)
    basis = rng.normal(size=(k, P, 3)).astype(np.float32)

    def neural_numpy():
        return decode(lat[texel], ql, qv, W, mean[texel], std[texel], 0.01)

    def neural_torch():
        from pipeline.btf.dataset import stereo_pairs

        with torch.no_grad():
            x = torch.cat([torch.from_numpy(lat[texel]), torch.from_numpy(stereo_pairs(ql, qv))], -1)
            y = dec(x).numpy()
        return np.exp(y * std[texel, None] + mean[texel, None]) - 0.01

    def pca_bary():
        Wq = I.pair_weights(L, V, ql, qv, "barycentric")  # (Q, P) sparse, <= 9 per row
        Wc = Wq.tocoo()
        c = np.einsum("nk,knc->nc", coeffs[texel[Wc.row]], basis[:, Wc.col, :])
        y = np.zeros((Q, 3))
        np.add.at(y, Wc.row, Wc.data[:, None] * c)
        return np.exp(y * std[texel, None] + mean[texel, None]) - 0.01

    res = {}
    for name, fn in (("neural decoder (numpy)", neural_numpy), ("neural decoder (torch)", neural_torch),
                     ("PCA decode + barycentric", pca_bary)):
        fn()  # warm-up (imports, Delaunay)
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        dt, dc = time.perf_counter() - t0, time.process_time() - c0
        res[name] = (Q / dt, Q / max(dc, 1e-9))
        print(f"{name:28s} {Q / dt:12.0f} queries/s  ({dt:.3f} s wall, {dc:.3f} s CPU for {Q} queries)")
    n, b = res["neural decoder (numpy)"], res["PCA decode + barycentric"]
    print(f"{P} configurations ({a.views} views), latent {k}, {a.threads} thread(s): neural/PCA+barycentric = "
          f"{n[0] / b[0]:.2f}x by wall time, {n[1] / b[1]:.2f}x by CPU time")
    return res


if __name__ == "__main__":
    main()
