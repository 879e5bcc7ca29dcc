"""One front function for ``rigtwin fit``: split, preprocess, fit a model, evaluate it and the
baselines on the same split, export. Errors are RMS in reflectance units (f cos(theta_l)) over
all texels and channels unless the key says ``_preprocessed`` (log-whitened domain)."""
from __future__ import annotations

import json
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from .truth import crop_window
from twin import fileio
from pipeline.torch_state import DEFAULT_THREADS, deterministic
from twin.errors import RigTwinError

from . import dataset as D
from . import interpolate as I
from . import neural as N
from . import pca as PC
from . import unified as U
from .export import export_model
from twin.planner.rig import DEFAULT_RIG, load_rig
from twin.planner.sampling import make_pattern
from twin.simulator.scene import load_scene

MODELS = ("pca", "neural", "unified")
INTERPOLATIONS = ("nearest", "lumigraph", "barycentric", "natural")


def rms(a, b) -> float:
    """RMS of a - b; by blocks of a's first axis in float64 where the shapes agree (a 64 x 64 x
    22801 BTF's float64 difference alone would be 2.2 GB)."""
    a = np.asarray(a)
    if np.shape(b) != a.shape or a.ndim == 0 or not a.size:
        return float(np.sqrt(np.mean((a.astype(np.float64) - b) ** 2)))
    step = max(1, D.BLOCK // max(1, a[0].size))
    tot = sum(float(np.sum((a[i:i + step].astype(np.float64) - b[i:i + step]) ** 2)) for i in range(0, len(a), step))
    return float(np.sqrt(tot / a.size))


class _Errors:
    """Sums of squared errors of several figures over blocks of configurations: ``add(name,
    prediction, truth)`` per block, ``rms(name)`` at the end (what ``rms`` gives on the whole)."""

    def __init__(self):
        self.sums, self.counts = {}, {}

    def add(self, name, pred, truth):
        d = np.subtract(pred, truth, dtype=np.float64).ravel()  # one float64 temporary; its square summed by BLAS
        self.sums[name] = self.sums.get(name, 0.0) + float(d @ d)
        self.counts[name] = self.counts.get(name, 0) + int(np.size(pred))

    def rms(self, name) -> float:
        return float(np.sqrt(self.sums[name] / self.counts[name]))


def _blocks(values):
    """Blocks of configurations (dataset.config_blocks) of a (P, T, 3) array."""
    return D.config_blocks(values.shape[0], values.shape[1])


def split_configurations(data: D.BTFData, train_idx, test_idx, consume: bool = False):
    """(train, test) BTFData of sorted configuration indices. ``consume``: data's own values
    become the training set's (moved up in place, its held-out rows copied out first: one copy
    of the held-out configurations instead of one of everything; data is then the training
    set), where its values are writable; otherwise both are copies."""
    v = data.values
    if not (consume and isinstance(v, np.ndarray) and v.flags.writeable and v.flags.c_contiguous):
        return data.angles(train_idx), data.angles(test_idx)
    test = data.angles(test_idx)
    for i, src in enumerate(np.asarray(train_idx)):  # ascending: a row is read before it is overwritten
        if src != i:
            v[i] = v[src]
    data.values, data.light, data.view = v[:len(train_idx)], data.light[train_idx], data.view[train_idx]
    return data, test


def error_by_view(rec, truth, view, edges_deg=(0, 15, 30, 45, 60, 75, 90), top: float = 0.1) -> dict:
    """Where a reconstruction's error lies in angle: rec and truth (P, T, 3) at P configurations
    with view directions ``view`` (P, 3). RMS per view-elevation-from-zenith band [lo, hi)
    degrees (the last band includes hi; empty bands left out) and ``top_share``: the share of
    the squared error in the worst ``top`` fraction of the configurations."""
    e2 = np.mean((np.asarray(rec, np.float64) - truth) ** 2, axis=(1, 2))
    theta = np.degrees(np.arccos(np.clip(np.asarray(view)[:, 2], -1.0, 1.0)))
    bands = []
    for i, (lo, hi) in enumerate(zip(edges_deg[:-1], edges_deg[1:])):
        sel = (theta >= lo) & ((theta < hi) | ((theta == hi) & (i == len(edges_deg) - 2)))
        if sel.any():
            bands.append({"theta_deg": [lo, hi], "n": int(sel.sum()), "rms": float(np.sqrt(e2[sel].mean()))})
    k = max(1, int(round(top * len(e2))))
    return {"bands": bands, "top": top, "top_share": float(np.sort(e2)[::-1][:k].sum() / max(e2.sum(), 1e-300))}


def _pca_models(y, crop, ks):
    """PCA(k) for every k of ``ks`` from one SVD of the training texels (pca.fit_pca at the largest
    k, cut: the same numbers as a fit at each k), coefficients of all texels projected once."""
    t0, c0 = time.perf_counter(), time.process_time()
    top = PC.fit_pca(y[:, crop], max(ks))
    coeffs = PC.project_pca(top, y)
    dt, dc = time.perf_counter() - t0, time.process_time() - c0
    return {k: (PC.PCAModel(top.basis[:k], coeffs[:, :k], top.singular_values), dt, dc) for k in ks}


def _pca_entry(fitted, y_train, wh, train, test, W):
    m, dt, dc = fitted
    sizes = PC.pca_sizes(m.k, train.n_angles, train.n_texels)
    err = _Errors()
    for b in _blocks(y_train):
        rec = m.reconstruct(configs=b)
        err.add("rms", D.postprocess(rec, wh), train.values[b])
        err.add("rms_preprocessed", rec, y_train[b])
    e = {"rms": err.rms("rms"), "rms_preprocessed": err.rms("rms_preprocessed"),
         "n_coefficients": sizes["total"], "compression_ratio": sizes["compression_ratio"], "sizes": sizes,
         "train_time_s": dt, "cpu_time_s": dc}
    if W is not None:
        e["rms_heldout_angles"] = _rms_at(lambda w: D.postprocess(m.at(w), wh), W, test.values)
    return m, e


def _rms_blocks(predict, truth) -> float:
    """RMS of ``predict(block)`` against truth[block] over blocks of configurations."""
    err = _Errors()
    for b in _blocks(truth):
        err.add("e", predict(b), truth[b])
    return err.rms("e")


def _rms_at(predict, W, truth) -> float:
    """RMS of ``predict(W[rows])`` against truth[rows] over blocks of W's rows (queries)."""
    return _rms_blocks(lambda b: predict(W[b]), truth)


def _linear_pca_entry(train, test, W, k, crop):
    """PCA of the reflectance itself (no log, no whitening): the best rank-k linear model in the
    units the RMS is reported in, a stricter baseline than the thesis's log-whitened PCA when
    a model is trained on a reflectance-weighted loss."""
    m = PC.fit_pca(train.values[:, crop], k)
    m.coeffs = PC.project_pca(m, train.values)
    err = _Errors()
    for b in _blocks(train.values):
        err.add("rms", m.reconstruct(configs=b), train.values[b])
    e = {"rms": err.rms("rms"), "n_coefficients": PC.pca_sizes(k, train.n_angles, train.n_texels)["total"],
         "note": "PCA of the reflectance (no log transform, no whitening)"}
    if W is not None:
        e["rms_heldout_angles"] = _rms_at(m.at, W, test.values)
    return e


def fit_btf(data: D.BTFData, model: str = "neural", latent: int = 8, *, seed: int = 0, heldout: float = 0.2,
            train_crop: int | None = 32, config: dict | None = None, pretrained=None, out_dir=None,
            progress: bool = False, baselines=("pca8", "pca16", "pca32", "linear_pca8") + INTERPOLATIONS,
            refine_steps: int = 0, density_reference=None, threads: int | None = DEFAULT_THREADS,
            consume: bool = False) -> dict:
    """Fit ``model`` on ``data`` and return the metrics (written to out_dir/metrics.json with the
    exported model when out_dir is given). Held-out: a seeded ``heldout`` fraction of the
    configurations, never seen by the fit. Training texels: the centred ``train_crop`` square
    (None: all); the latent maps are then inferred for every texel (thesis 4.2.3). Unified:
    ``refine_steps`` > 0 refines the encoder's latents on the fitted configurations
    (``UnifiedBTF.encode``; ``rms_unrefined`` is the encoder's own figure);
    ``density_reference`` (light, view) weights the encoder's input by its density against
    those configurations (``unified.density_weights``). ``threads``: torch threads of the neural
    or unified fit (pipeline.torch_state.DEFAULT_THREADS, None: as the caller's torch has it,
    torch's default all cores; the same seed and thread count give the same metrics); torch's
    global state is as it was on return (pipeline.torch_state.deterministic). ``consume``: the
    caller gives data up (``split_configurations``: data becomes the training set, one copy of
    the values less; ``rigtwin fit`` on a file of 22801 configurations). The errors are summed by
    blocks of configurations: no full-size reconstruction is held."""
    if model not in MODELS:
        raise RigTwinError(f"unknown model {model!r} (expected one of: {', '.join(MODELS)})")
    if latent < 1:
        raise RigTwinError(f"--latent must be >= 1, got {latent}")
    tr_idx, te_idx = D.split_angles(data.n_angles, heldout, seed)
    if model == "neural" and len(tr_idx) < N.POOL:  # the encoder's pooling (was: max_pool1d's traceback)
        need = next(n for n in range(N.POOL, 10 * N.POOL + 10) if len(D.split_angles(n, heldout, seed)[0]) >= N.POOL)
        raise RigTwinError(f"{data.name}: a neural fit needs at least {need} configurations ({N.POOL} to train on "
                           f"after holding out {heldout:.0%}), got {data.n_angles} ({len(tr_idx)} to train on); "
                           "capture more, or fit --model pca")
    metrics = {"model": model, "latent": latent, "seed": seed, "data": {
        "name": data.name, "source": data.source, "n_configurations": data.n_angles, "shape": list(data.shape),
        "n_train_configurations": int(len(tr_idx)), "n_heldout_configurations": int(len(te_idx))}}
    shape, n_texels, source = data.shape, data.n_texels, data.source
    train, test = split_configurations(data, tr_idx, te_idx, consume)
    del data  # consumed: it is the training set now
    wh = D.fit_whitening(train.values)
    y = D.preprocess(train.values, wh)
    crop = D.crop_texels(shape, train_crop)[0] if train_crop else np.arange(n_texels)
    W = I.pair_weights(train.light, train.view, test.light, test.view, "barycentric") if len(te_idx) else None
    metrics["data"].update({"n_train_texels": int(len(crop)), "log_eps": wh.eps})
    k_max = min(len(crop), 3 * train.n_angles)
    ks = sorted({int(b[3:]) for b in baselines if b.startswith("pca") and int(b[3:]) <= k_max}
                | ({latent} if model == "pca" else set()))
    pcas = _pca_models(y, crop, ks) if ks else {}
    base = {}
    for b in baselines:
        if b.startswith("linear_pca"):
            k = int(b[10:])
            if k <= min(len(crop), 3 * train.n_angles):
                base[b] = _linear_pca_entry(train, test, W, k, crop)
        elif b.startswith("pca"):
            k = int(b[3:])
            if k in pcas:
                base[b] = _pca_entry(pcas[k], y, wh, train, test, W)[1]
        elif len(te_idx):
            Wb = W if b == "barycentric" else I.pair_weights(train.light, train.view, test.light, test.view, b)
            base[f"interp_{b}"] = {"rms_heldout_angles": _rms_at(lambda w: I.interpolate(train.values, w), Wb, test.values),
                                   "note": "the sampled BTF interpolated, no compression"}
    metrics["baselines"] = base

    torch_model = None
    if model == "pca":
        m, e = _pca_entry(pcas[latent], y, wh, train, test, W)
        metrics.update(e)
        art = {"kind": "pca", "pca": m}
    elif model == "neural":
        with deterministic(seed, threads):  # torch as it was after the block
            cfg = N.NeuralConfig(latent=latent, **(config or {}))
            net = N.NeuralBTF(train.n_angles, cfg)
            info = net.fit(y, train.light, train.view, crop, seed=seed, progress=progress, whitening=wh)
            z = net.encode(y)
            texel_rest = np.setdiff1d(np.arange(n_texels), crop)
            err = _Errors()
            for b in _blocks(y):
                yr = net.decode(z, train.light[b], train.view[b])
                rec = D.postprocess(yr, wh)
                err.add("rms", rec, train.values[b])
                err.add("rms_preprocessed", yr, y[b])
                if len(texel_rest):
                    err.add("rest", rec[:, texel_rest], train.values[b][:, texel_rest])
            sizes = N.neural_sizes(latent, train.n_angles, train.n_texels, cfg.width, cfg.hidden, cfg.half_vector)
            metrics.update({"rms": err.rms("rms"), "rms_preprocessed": err.rms("rms_preprocessed"),
                            "n_coefficients": sizes["total"], "compression_ratio": sizes["compression_ratio"],
                            "sizes": sizes, "train_time_s": info["train_time_s"], "cpu_time_s": info["cpu_time_s"],
                            "final_loss": info["loss"], "config": asdict(cfg), "samples_per_s": info["samples_per_s"],
                            "threads": info["threads"], "steps": info["steps"], "extended_cycles": info["extended_cycles"]})
            if "monitor" in info:
                metrics["monitor"] = info["monitor"]
            if len(te_idx):
                metrics["rms_heldout_angles"] = _rms_blocks(lambda b: D.postprocess(
                    net.decode(z, test.light[b], test.view[b]), wh), test.values)
            if len(texel_rest):
                metrics["rms_untrained_texels"] = err.rms("rest")
            torch_model, lat, mu, sd = net.decoder, z, wh.mean, wh.std
            art = {"kind": "neural"}
    else:
        with deterministic(seed, threads):  # torch as it was after the block
            if pretrained is not None:
                net = load_unified(pretrained)
                info = {"train_time_s": 0.0, "cpu_time_s": 0.0, "loss": None, "pretrained": str(pretrained)}
            else:
                net = U.UnifiedBTF(U.UnifiedConfig(latent=latent, **(config or {})))
                info = net.fit([train.window(*_crop_window(shape, train_crop)) if train_crop else train],
                               seed=seed, progress=progress)
            t0 = time.perf_counter()
            z, mu, sd = net.encode(train.values, train.light, train.view, reference=density_reference)
            enc_t = time.perf_counter() - t0
            if density_reference is not None:
                metrics["density_reference_configurations"] = int(len(density_reference[0]))
            if refine_steps:
                metrics["rms_unrefined"] = _rms_blocks(lambda b: net.reconstruct(z, mu, sd, train.light[b], train.view[b]),
                                                       train.values)
                t0 = time.perf_counter()
                z, mu, sd = net.encode(train.values, train.light, train.view, refine_steps=refine_steps, seed=seed,
                                       reference=density_reference)
                metrics.update({"refine_steps": refine_steps, "refine_time_s": time.perf_counter() - t0})
            k = net.config.latent
            sizes = N.neural_sizes(k, train.n_angles, train.n_texels, net.config.width, net.config.hidden,
                                   net.config.half_vector != "none")
            metrics.update({"latent": k, "n_coefficients": sizes["total"],
                            "rms": _rms_blocks(lambda b: net.reconstruct(z, mu, sd, train.light[b], train.view[b]),
                                               train.values),
                            "compression_ratio": sizes["compression_ratio"], "sizes": sizes,
                            "train_time_s": info["train_time_s"], "cpu_time_s": info["cpu_time_s"],
                            "encode_time_s": enc_t, "final_loss": info["loss"], "config": asdict(net.config)})
            if "pretrained" in info:
                metrics["pretrained"] = info["pretrained"]
            if len(te_idx):
                metrics["rms_heldout_angles"] = _rms_blocks(lambda b: net.reconstruct(z, mu, sd, test.light[b], test.view[b]),
                                                            test.values)
            torch_model, lat = net.decoder, z
            art = {"kind": "unified", "net": net}
    if model != "pca" and f"pca{latent}" in base:
        metrics["verdict"] = verdict(metrics, f"pca{latent}")
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        # where the maps lie on the capture's texel grid (a BTF_DIR source): what render-check places them by
        placement = {k: source[k] for k in ("grid", "window_origin") if source.get(k) is not None}
        if art["kind"] == "pca":
            m = art["pca"]
            with fileio.atomic_path(out / "pca.npz") as tmp:
                with open(tmp, "wb") as f:
                    np.savez(f, basis=m.basis, coeffs=m.coeffs.reshape(*shape, -1), mean=wh.mean.reshape(shape),
                             std=wh.std.reshape(shape), eps=np.float32(wh.eps), light=train.light, view=train.view,
                             placement=np.array(json.dumps(placement)))
        else:
            export_model(out, torch_model, lat, mu, sd, shape,
                         {"kind": art["kind"], "eps": wh.eps, **placement, "metrics": {k: metrics.get(k) for k in (
                             "rms", "rms_heldout_angles", "compression_ratio", "n_coefficients")}})
            if art["kind"] == "unified":
                save_unified(art["net"], out / "unified.pt")
        fileio.write_json(out / "metrics.json", metrics)
    return metrics


def verdict(metrics: dict, ref: str) -> dict:
    """The model against PCA at its own latent size and the interpolation baselines, said
    plainly: ratios (model / baseline, < 1 is better) and one line per comparison it loses."""
    p = metrics["baselines"][ref]
    out = {"reference": ref, "rms_ratio": metrics["rms"] / p["rms"], "lines": []}
    if metrics["rms"] > p["rms"]:
        out["lines"].append(f"WORSE than {ref} on the fitted configurations: {metrics['rms']:.4g} against {p['rms']:.4g}")
    if "rms_heldout_angles" in metrics and "rms_heldout_angles" in p:
        out["heldout_ratio"] = metrics["rms_heldout_angles"] / p["rms_heldout_angles"]
        best = min(((k, b["rms_heldout_angles"]) for k, b in metrics["baselines"].items()
                    if (k == ref or k.startswith("interp_")) and "rms_heldout_angles" in b), key=lambda kv: kv[1])
        out["best_heldout_baseline"] = {"name": best[0], "rms": best[1]}
        if metrics["rms_heldout_angles"] > best[1]:
            out["lines"].append(f"WORSE than {best[0]} on the held-out angles: {metrics['rms_heldout_angles']:.4g} "
                                f"against {best[1]:.4g}")
    return out


def _crop_window(shape, size):
    h, w = shape
    size = min(size, h, w)
    r0, c0 = (h - size) // 2, (w - size) // 2
    return slice(r0, r0 + size), slice(c0, c0 + size)


def save_unified(net, path):
    torch = N.torch_module()
    with fileio.atomic_path(path) as tmp:
        torch.save({"config": asdict(net.config), "encoder": net.encoder.state_dict(),
                    "decoder": net.decoder.state_dict()}, str(tmp))


def load_unified(path):
    torch = N.torch_module()
    p = Path(path)
    if p.is_dir():
        p = p / "unified.pt"
    try:
        st = torch.load(str(p), weights_only=True)
    except (OSError, RuntimeError) as e:
        raise RigTwinError(f"{p}: not a unified model ({e})") from None
    net = U.UnifiedBTF(U.UnifiedConfig(**st["config"]))
    net.encoder.load_state_dict(st["encoder"])
    net.decoder.load_state_dict(st["decoder"])
    return net


def truth_source(scene_path, sample: int = 0, pattern: str = "thesis", crop: int = 64, rig_path=None,
                 pattern_options: dict | None = None) -> D.BTFData:
    """BTFData from the twin's truth: scene YAML, sample index, a twin sampling pattern's
    configurations (pattern_configurations), the centred crop x crop texels."""
    scene = load_scene(scene_path)
    rig = load_rig(rig_path or DEFAULT_RIG)
    if not 0 <= sample < len(scene.samples):
        raise RigTwinError(f"{scene_path}: no sample {sample} (the scene has {len(scene.samples)})")
    light, view = D.pattern_configurations(make_pattern(pattern, **(pattern_options or {})), rig)
    win = crop_window(scene.samples[sample].resolution, crop)
    return D.load_truth(scene, rig, sample, light, view, window=win)


def replace_config(cfg, **kw):
    return replace(cfg, **{k: v for k, v in kw.items() if v is not None})
