"""Throughput of the per-material neural fit (``NeuralBTF.fit``): texel-configurations per
second (steps x batch texels x loss configurations / training seconds), this tree's fit against
the fit of an earlier git revision (default: the one before issue 24), side by side in one run,
on the same data, config and seed, alternating old/new ``--repeats`` times.

    python benchmarks/btf_neural_fit.py [--rev 259985c] [--sample 0] [--steps 300] [--threads 1]
        [--old-threads N] [--repeats 2]

``--old-threads``: the earlier fit's torch threads (default ``--threads``): e.g. 1 against 2, the
command's default before and after issue 24.

Data: the twin's truth of the default scene, thesis pattern, the centred 64x64 texels, the
central 32x32 trained on (``rigtwin fit``'s defaults). The monitor (best-state selection) is
switched off for the timing so both run the same loop; its cost is printed apart.
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def load_revision(rev: str):
    """pipeline/btf/neural.py as of git revision ``rev``, imported as a module of pipeline.btf."""
    src = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:pipeline/btf/neural.py"], check=True,
                         capture_output=True, text=True).stdout
    name = "pipeline.btf._neural_rev"
    spec = importlib.util.spec_from_loader(name, loader=None)
    mod = importlib.util.module_from_spec(spec)
    mod.__package__ = "pipeline.btf"
    sys.modules[name] = mod
    exec(compile(src, f"{rev}:pipeline/btf/neural.py", "exec"), mod.__dict__)
    return mod


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rev", default="259985c", help="git revision of the fit to compare against")
    p.add_argument("--scene", default=str(ROOT / "scenes" / "default.yaml"))
    p.add_argument("--sample", type=int, default=0)
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--old-threads", type=int, help="the earlier revision's threads (default --threads)")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    old_threads = a.old_threads or a.threads
    os.environ.setdefault("OMP_NUM_THREADS", str(max(a.threads, old_threads)))
    sys.path.insert(0, str(ROOT))
    import torch

    from pipeline.btf import dataset as D
    from pipeline.btf import neural as new
    from pipeline.btf.fit import truth_source

    old = load_revision(a.rev)
    torch.set_num_threads(a.threads)
    data = truth_source(a.scene, a.sample, "thesis", 64)
    tr, _ = D.split_angles(data.n_angles, 0.2, a.seed)
    train = data.angles(tr)
    wh = D.fit_whitening(train.values)
    y = D.preprocess(train.values, wh)
    crop = D.crop_texels(data.shape, 32)[0]

    def run(mod, threads, **extra):
        torch.set_num_threads(threads)
        torch.manual_seed(a.seed)
        if "monitor_texels" in mod.NeuralConfig.__dataclass_fields__:  # the loop alone, as at 259985c
            extra.setdefault("monitor_texels", 0)
        net = mod.NeuralBTF(train.n_angles, mod.NeuralConfig(steps=a.steps, **extra))
        t0 = time.perf_counter()
        info = net.fit(y, train.light, train.view, crop, seed=a.seed, whitening=wh)
        dt = time.perf_counter() - t0
        c = net.config
        return c.steps * c.batch * c.loss_angles / dt, info["loss"]

    rates = {"old": [], "new": []}
    for _ in range(a.repeats):
        rates["old"].append(run(old, old_threads)[0])
        rates["new"].append(run(new, a.threads)[0])
    t0 = time.perf_counter()
    net = new.NeuralBTF(train.n_angles, new.NeuralConfig(steps=1, monitor_texels=128, monitor_every=1))
    net.fit(y, train.light, train.view, crop, seed=a.seed, whitening=wh)
    mon_s = time.perf_counter() - t0
    o, n = max(rates["old"]), max(rates["new"])
    print(f"{data.name}: {train.n_angles} configurations, {len(crop)} training texels, {a.steps} steps, "
          f"{old_threads} thread(s) at {a.rev}, {a.threads} here, best of {a.repeats}")
    print(f"  fit at {a.rev}: {o / 1e3:.0f}k texel-configurations/s (all: {', '.join(f'{r / 1e3:.0f}k' for r in rates['old'])})")
    print(f"  this tree:    {n / 1e3:.0f}k texel-configurations/s (all: {', '.join(f'{r / 1e3:.0f}k' for r in rates['new'])})")
    print(f"  new/old = {n / o:.2f}x; one monitor evaluation (128 texels, PCA reference built once) + 1 step: {mon_s:.2f} s")


if __name__ == "__main__":
    main()
