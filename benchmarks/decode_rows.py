"""Decoder throughput against the rows per pass (pipeline.btf.neural.DECODE_ROWS): the same
decoder and latents decoded at several pass sizes side by side in one run, rows per second and
the ratio to the default; and the largest difference between the pass sizes' outputs.

    .venv/bin/python benchmarks/decode_rows.py [--texels 4096] [--pairs 512] [--threads 2]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.btf import neural as N  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--texels", type=int, default=4096)
    ap.add_argument("--pairs", type=int, default=512)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    torch = N.torch_module()
    torch.manual_seed(0)
    torch.set_num_threads(a.threads)
    dec = N.make_decoder(8)
    rng = np.random.default_rng(0)
    lat = rng.normal(size=(a.texels, 8)).astype(np.float32)
    light = rng.normal(size=(a.pairs, 3))
    light[:, 2] = np.abs(light[:, 2])
    light /= np.linalg.norm(light, axis=1, keepdims=True)
    view = light[::-1].copy()
    sizes = sorted({1 << 9, 1 << 10, 1 << 11, 1 << 12, 1 << 13, 1 << 14, 1 << 16, N.DECODE_ROWS})
    best, outs = {}, {}
    for _ in range(a.repeats):  # interleaved: the machine's load falls on every size alike
        for b in sizes:
            t = time.perf_counter()
            outs[b] = N.decode_torch(dec, lat, light, view, batch=b)
            best[b] = min(best.get(b, np.inf), time.perf_counter() - t)
    rows = a.texels * a.pairs
    ref = best[N.DECODE_ROWS]
    for b in sizes:
        print(f"rows per pass {b:6d}: {rows / best[b] / 1e6:.2f} M rows/s, {ref / best[b]:.2f} x the default"
              f"{' (default)' if b == N.DECODE_ROWS else ''}; max |diff| to the default "
              f"{float(np.abs(outs[b] - outs[N.DECODE_ROWS]).max()):.2g}")


if __name__ == "__main__":
    main()
