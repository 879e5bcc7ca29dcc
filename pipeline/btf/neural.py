"""Per-material neural BTF (thesis chapter 4, [RJGW19]): an encoder of 1D convolutions over the
sorted ABRDF gives a latent vector per texel; a decoder MLP takes latent + stereographic light
and view directions and returns one RGB value (in the preprocessed, log-whitened domain).

Thesis settings and what this implementation does on a CPU:

* encoder: one down-sampling block (two Conv1d + batch norm + ReLU, max-pool by 3) for about
  1,500 angles, then a fully-connected layer to the latent (k = 8). Same here.
* decoder: 4 hidden layers of 106 ReLU units, RGB out (35,725 parameters; PCA(8)'s V on 1508
  configurations has 36,192). Same here.
* loss: L2 on the preprocessed values (``loss="preprocessed"``). The errors are reported in
  reflectance units, where a few highlight samples dominate the RMS and the log domain
  discounts them; ``loss="weighted"`` keeps the log-domain L2 but weights each sample by its
  first-order reflectance sensitivity ((x + eps) s)^2 (normalised to mean 1, plus ``blend`` of
  the plain L2) after a ``warmup`` on the plain L2; ``loss="reflectance"`` is L2 on the
  postprocessed values themselves (measured: unstable, worse than both at equal steps).
* optimiser: SGD, batch 5 texels, lr 0.05, 400 epochs (5 h on a GTX 980 Ti). Here by default
  Adam (lr 2e-3, cosine decay), batches of ``batch`` texels, the loss on a random subset of
  ``loss_angles`` configurations per step, so that a fit takes minutes on a CPU;
  ``optimizer="sgd"`` gives the thesis's rule.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass

import numpy as np

from .pca import fit_pca, project_pca
from twin.errors import RigTwinError

from .dataset import abrdf_order, stereo_pairs

DECODER_WIDTH = 106  # thesis 4.2.2: chosen so the decoder matches PCA(8)'s V on 1508 configurations
DECODER_HIDDEN = 4


def torch_module():
    """torch, imported on first use (`rigtwin` loads it only for the neural models)."""
    import torch

    return torch


def half_vector_module(offset: int):
    """A layer appending the stereographic half vector (2 values) of the stereographic (light,
    view) at columns offset..offset+3 of its input (..., n) -> (..., n + 2)."""
    torch = torch_module()

    def unit(s):
        r2 = (s * s).sum(-1, keepdim=True)
        return torch.cat([2 * s, 1 - r2], -1) / (1 + r2)

    class HalfVector(torch.nn.Module):
        extra_inputs = ("half_stereo_x", "half_stereo_y")
        """the names of the inputs it appends (export.export_model's input layout)"""

        def forward(self, x):
            h = unit(x[..., offset:offset + 2]) + unit(x[..., offset + 2:offset + 4])
            h = h / torch.linalg.vector_norm(h, dim=-1, keepdim=True).clamp_min(1e-6)
            return torch.cat([x, h[..., :2] / (1 + h[..., 2:])], -1)

    return HalfVector()


def make_decoder(latent: int, width: int = DECODER_WIDTH, hidden: int = DECODER_HIDDEN, half_vector: bool = False):
    """The thesis decoder: latent + stereographic (light, view) -> RGB; ``half_vector``: a first
    layer appending the stereographic half vector (2 more inputs to the first Linear)."""
    nn = torch_module().nn
    layers, d = ([half_vector_module(latent)], latent + 6) if half_vector else ([], latent + 4)
    for _ in range(hidden):
        layers += [nn.Linear(d, width), nn.ReLU()]
        d = width
    layers.append(nn.Linear(d, 3))
    return nn.Sequential(*layers)


def n_parameters(module) -> int:
    return int(sum(p.numel() for p in module.parameters()))


def decoder_parameters(latent: int, width: int = DECODER_WIDTH, hidden: int = DECODER_HIDDEN,
                       half_vector: bool = False) -> int:
    return (latent + (6 if half_vector else 4)) * width + width + (hidden - 1) * (width * width + width) + 3 * width + 3


DECODE_ROWS = 1 << 12
"""rows (texel, pair) per decoder pass: small enough for a pass's 106-wide float32 activations to
stay in cache (benchmarks/decode_rows.py, 4096 texels x 512 pairs, 2 threads of an AMD EPYC:
1.08 M rows/s at 4096 rows, 0.96 M at 8192, 0.83 M at 16384, 0.60 M at 65536, the earlier default;
the outputs bitwise equal at every size)"""


POOL = 3  # the encoder's max-pool width over the configurations: it needs at least this many


def make_conv_encoder(n_angles: int, latent: int, channels: int = 16, kernel: int = 7, norm: str = "none"):
    if n_angles < POOL:
        raise RigTwinError(f"the neural model's encoder pools its configurations by {POOL}: it needs at least "
                           f"{POOL} to train on, got {n_angles}")
    nn = torch_module().nn
    pad = kernel // 2
    nl = (lambda: nn.BatchNorm1d(channels)) if norm == "batch" else (lambda: nn.Identity())
    return nn.Sequential(
        nn.Conv1d(3, channels, kernel, padding=pad), nl(), nn.ReLU(),
        nn.Conv1d(channels, channels, kernel, padding=pad), nl(), nn.ReLU(),
        nn.MaxPool1d(POOL), nn.Flatten(), nn.Linear(channels * (n_angles // POOL), latent))


@dataclass
class NeuralConfig:
    latent: int = 8
    """latent coefficients per texel (thesis: 8)"""
    steps: int = 0
    """optimiser steps; 0 (default): from ``epochs``, at most ``max_steps``"""
    epochs: float = 190.0
    """passes over the training texels as the encoder's input (each texel drawn ``epochs`` times on
    average): steps = ceil(epochs x training texels / batch), at most ``max_steps``. The defaults
    give 6000 steps on ``rigtwin fit``'s 32x32 training texels (issue 24: 3000 ended 1.05x
    PCA(8) on shantung, 6000 0.62x; docs/experiments/neural_fit.md) and fewer on fewer texels"""
    max_steps: int = 6000
    """the cap of the steps derived from ``epochs``"""
    extend: int = 1
    """when the best monitor RMS is above ``pca_target`` x PCA(k)'s on the same texels after the
    steps: at most this many more cycles of half the steps from the best state, the rate from
    0.1 to 0.01 of ``lr`` (a restart at half the rate undid 3000 steps on cotton: monitor 0.00134
    to 0.0064)"""
    pca_target: float = 0.9
    """the monitor's bar against PCA(k) for ``extend`` (issue 24: at most 0.9x PCA(8))"""
    batch: int = 32
    """texels per step (thesis: 5)"""
    loss_angles: int = 256
    """configurations per texel in each step's loss (0: all). With fewer training texels than
    ``batch`` the step's samples stay batch x loss_angles: loss_angles x batch / texels per texel
    (issue 25: on a 2 x 2 crop, 256 of a nested pattern's 3569 configurations a step left its
    cold 60-view fit at 0.0696 against 0.0537 at 37 views; with the batch's samples 0.0421 and 0.0399)"""
    lr: float = 2e-3
    """learning rate (thesis SGD: 0.05)"""
    optimizer: str = "adam"
    """adam (cosine-decayed lr) or sgd (thesis)"""
    width: int = DECODER_WIDTH
    """decoder hidden width"""
    hidden: int = DECODER_HIDDEN
    """decoder hidden layers"""
    channels: int = 16
    """encoder convolution channels"""
    norm: str = "none"
    """encoder normalisation: none, or batch (thesis; with small batches its training-mode
    output differs from its inference output: measured 0.55 vs 0.75 RMS on shantung)"""
    loss: str = "weighted"
    """preprocessed: L2 on the log-whitened values (thesis); weighted: that L2 weighted by each
    sample's first-order reflectance sensitivity (default; shantung 64x64, 6000 steps: RMS
    0.0248 trained on all texels; preprocessed: 0.0342 trained on the central 32x32, and at
    1500 steps on all texels 0.0595 against 0.0705); reflectance: L2 on the postprocessed values
    exp(y s + m) - eps. The last two after ``warmup`` of the steps on the preprocessed L2 and
    need the whitening in ``fit``"""
    blend: float = 0.3
    """weighted loss: weight of the plain preprocessed L2 next to the mean-1 reflectance weights"""
    warmup: float = 0.25
    """fraction of the steps trained on the preprocessed L2 before a reflectance loss"""
    ramp: float = 0.15
    """fraction of the steps after ``warmup`` over which the weighted loss is blended in
    linearly from the preprocessed L2 (0: switched at once). Issue 24, seed 0, 6000 steps, one
    thread: leather switched at once RMS 0.78x PCA(8), held-out 1.16x; ramp 0.15: 0.26x, 0.53x
    (docs/experiments/neural_fit.md)"""
    half_vector: bool = False
    """the decoder also takes the stereographic half vector of (light, view) (not in the thesis;
    a specular lobe is narrow in it; 212 more decoder parameters). Off by default: with the ramp,
    leather 0.23x / held-out 0.34x, but cotton 0.91x (2 threads) and without the ramp 1.08x,
    against 0.77x without it"""
    clip: float = 0.0
    """gradient-norm clipping (0: none)"""
    monitor_texels: int = 128
    """texels of the fit's monitor (``_Monitor``: RMS on the fitted configurations, PCA(k)'s
    figure beside it); the state with the best monitor RMS is the result (0: no monitor, the
    last state)"""
    monitor_every: int = 250
    """steps between monitor evaluations"""
    encoder_configurations: int = 2280
    """the encoder's input: at most this many of the training configurations, evenly spaced in
    the sorted order (``encoder_order``; 0: all). Every protocol of the twin stays under it
    (thesis 1489, nested 3569); a UBO2014 file's 18241 training configurations would make every
    step's convolutions 12x those of the thesis's 1508 (0.69 s a step measured against 0.02 at
    4096). Thesis 5.3: the encoding is stable from 10 % of UBO2014's angles (2280 of 22801)"""
    monitor_configurations: int = 4096
    """the monitor's configurations: at most this many of the fitted ones (seeded; 0: all)"""

    def loss_configurations(self, n_configurations: int, n_texels: int) -> int:
        """Configurations per texel in each step's loss (``loss_angles``, scaled up when the
        training texels are fewer than ``batch``; at most all)."""
        if not self.loss_angles:
            return n_configurations
        return min(n_configurations, self.loss_angles * self.batch // max(1, min(self.batch, n_texels)))


def encoder_order(light, view, limit: int = 0) -> np.ndarray:
    """The encoder's input configurations: ``abrdf_order``'s permutation, thinned to ``limit``
    evenly spaced entries of it when longer (0: all)."""
    order = abrdf_order(light, view)
    if limit and len(order) > limit:
        order = order[np.round(np.linspace(0, len(order) - 1, limit)).astype(int)]
    return order


class NeuralBTF:
    """Encoder + decoder trained on one material; ``latents`` (T, k) after ``encode``."""

    def __init__(self, n_angles: int, config: NeuralConfig):
        self.config = config
        lim = config.encoder_configurations
        self.encoder = make_conv_encoder(min(n_angles, lim) if lim else n_angles, config.latent, config.channels,
                                         norm=config.norm)
        self.decoder = make_decoder(config.latent, config.width, config.hidden, config.half_vector)
        self.n_angles = n_angles
        self.order = None  # permutation of the training configurations for the encoder

    def _enc_input(self, y, texels):
        torch = torch_module()
        x = y[np.ix_(self.order, np.asarray(texels))]  # (P, B, 3); y[order] would copy all texels
        return torch.from_numpy(np.ascontiguousarray(np.transpose(x, (1, 2, 0))))  # (B, 3, P)

    def fit(self, y, light, view, texels, seed: int = 0, progress: bool = False, log=None, whitening=None) -> dict:
        """Train on preprocessed values y (P, T, 3) at configurations (light, view), texels
        ``texels`` (indices into T); ``whitening`` (dataset.Whitening of y's T texels) for the
        reflectance loss. Returns {'loss': final smoothed loss, 'train_time_s', 'cpu_time_s'}."""
        torch = torch_module()
        c = self.config
        P = y.shape[0]
        if P != self.n_angles:
            raise RigTwinError(f"neural model built for {self.n_angles} configurations, got {P}")
        if c.loss not in ("preprocessed", "reflectance", "weighted"):
            raise RigTwinError(f"unknown neural loss {c.loss!r} (expected preprocessed, reflectance or weighted)")
        if c.loss != "preprocessed" and whitening is None:
            raise RigTwinError("neural loss 'reflectance' needs the whitening statistics")
        texels = np.asarray(texels)
        steps = c.steps or min(c.max_steps, max(1, math.ceil(c.epochs * len(texels) / min(c.batch, len(texels)))))
        n_warm = steps if c.loss == "preprocessed" else int(round(c.warmup * steps))
        if whitening is not None:
            w_mean = torch.from_numpy(np.asarray(whitening.mean, np.float32))
            w_std = torch.from_numpy(np.asarray(whitening.std, np.float32))
        self.order = encoder_order(light, view, c.encoder_configurations)
        dirs = torch.from_numpy(stereo_pairs(light, view))
        rng = np.random.default_rng([seed, 3])
        params = list(self.encoder.parameters()) + list(self.decoder.parameters())
        ext_steps = max(1, steps // 2)  # the length of an extension cycle
        if c.optimizer == "adam":
            opt = torch.optim.Adam(params, lr=c.lr)
            sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: _cosine(s, steps, ext_steps))
        elif c.optimizer == "sgd":
            opt = torch.optim.SGD(params, lr=c.lr)
            sched = None
        else:
            raise RigTwinError(f"unknown optimizer {c.optimizer!r} (expected adam or sgd)")
        # the training set as torch tensors once (float32): the loop indexes them, no numpy gathers
        # per step. Yt (P, T, 3) y itself (no copy) for targets, Xe (T, 3, P_enc) the encoder's sorted input
        Yt = torch.from_numpy(np.asarray(y, np.float32))
        Xe = torch.from_numpy(np.ascontiguousarray(np.transpose(y[self.order], (1, 2, 0))))
        k = c.latent
        first = 1 if c.half_vector else 0  # the half-vector layer: its columns computed once here
        lin0, rest = self.decoder[first], self.decoder[first + 1:]
        dirs_in = half_vector_module(0)(dirs) if c.half_vector else dirs
        n_ramp = int(round(c.ramp * steps))
        n_ang = c.loss_configurations(P, len(texels))
        monitor = _Monitor(self, y, Xe, dirs, texels, whitening, seed, c) if c.monitor_texels else None
        best = None
        self.encoder.train()
        t0, c0 = time.perf_counter(), time.process_time()
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=steps, desc="neural fit", unit="step", leave=False)
        smooth, history = None, []
        step, end, extended = 0, steps, 0
        while True:
            while step < end:
                b = torch.from_numpy(texels[rng.choice(len(texels), size=min(c.batch, len(texels)), replace=False)])
                z = self.encoder(Xe[b])  # (B, k)
                ang = torch.arange(P) if n_ang >= P else torch.from_numpy(np.sort(rng.choice(P, n_ang, replace=False)))
                # (B, S, 3), contiguous as the loss has always had it (its reductions' order: the same bits)
                target = Yt[ang[:, None], b[None, :]].permute(1, 0, 2).contiguous()
                # first layer split into its latent and direction columns: (B, 1, w) + (1, S, w), the
                # same function as decoder(cat(z, dirs)) without building the (B, S, k + 4) input
                h = (z @ lin0.weight[:, :k].T)[:, None, :] + (dirs_in[ang] @ lin0.weight[:, k:].T + lin0.bias)[None]
                pred = rest(h)
                if step < n_warm or c.loss == "preprocessed":
                    loss = torch.mean((pred - target) ** 2)
                elif c.loss == "weighted":  # reflectance error to first order: dx = (x + eps) s dy
                    sd = w_std[b][:, None, None]
                    w = (torch.exp(target * sd + w_mean[b][:, None, None]) * sd) ** 2
                    w = w / torch.mean(w)
                    if step < n_warm + n_ramp:  # blended in: (1 - a) plain + a weighted
                        a = (step - n_warm + 1) / (n_ramp + 1)
                        w = (1 - a) + a * w
                    loss = torch.mean((c.blend + w) * (pred - target) ** 2) / (1 + c.blend)
                else:  # L2 in reflectance units; exp(.) - eps and the target's exp(.) - eps: eps cancels
                    m, sd = w_mean[b][:, None, None], w_std[b][:, None, None]
                    loss = torch.mean((torch.exp(pred * sd + m) - torch.exp(target * sd + m)) ** 2)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                if c.clip:
                    torch.nn.utils.clip_grad_norm_(params, c.clip)
                opt.step()
                if sched is not None:
                    sched.step()
                lv = loss.item()
                smooth = lv if smooth is None or step == n_warm else 0.98 * smooth + 0.02 * lv
                if bar is not None:
                    bar.update(1)
                    if step % 20 == 0:
                        bar.set_postfix(loss=f"{smooth:.4g}")
                if log is not None and step % 500 == 0:
                    log(step, smooth)
                if monitor is not None and ((step + 1) % c.monitor_every == 0 or step + 1 == end):
                    r = monitor.rms()
                    history.append([step + 1, r])
                    if best is None or r < best[1]:
                        best = (step + 1, r, {"encoder": _copy_state(self.encoder), "decoder": _copy_state(self.decoder)})
                step += 1
            # above pca_target x PCA(k) on the monitor: another cycle of half the steps at a low rate
            # from the best state, at most ``extend`` times; the verdict says if it stays worse
            if monitor is None or best[1] <= c.pca_target * monitor.pca_rms or extended >= c.extend:
                break
            extended += 1
            self.encoder.load_state_dict(best[2]["encoder"])
            self.decoder.load_state_dict(best[2]["decoder"])
            end += ext_steps
            if bar is not None:
                bar.total = end
        if bar is not None:
            bar.close()
        self.encoder.eval()
        info = {"loss": smooth, "train_time_s": time.perf_counter() - t0, "cpu_time_s": time.process_time() - c0,
                "steps": end, "extended_cycles": extended, "loss_configurations": n_ang,
                "samples_per_s": end * min(c.batch, len(texels)) * n_ang / max(time.perf_counter() - t0, 1e-9),
                "threads": torch.get_num_threads()}
        if monitor is not None:
            # keep the best state seen on the monitor: a late divergence cannot be the result
            self.encoder.load_state_dict(best[2]["encoder"])
            self.decoder.load_state_dict(best[2]["decoder"])
            info.update({"monitor": {"texels": int(len(monitor.texels)), "unit": monitor.unit,
                                     "best_step": best[0], "best_rms": best[1], "pca_rms": monitor.pca_rms,
                                     "history": history}})
        return info

    def solve_latent_layer(self, y, light, view, latents, ridge: float = 1e-6):
        """Set the encoder's last (fully connected) layer so that the texels of y (P, T, 3) at
        configurations (light, view) encode to ``latents`` (T, k): the least-squares solution of
        the smallest norm (ridge ``ridge`` x the features' mean energy) on the features of the
        layers before it. A warm start from a fit on other configurations: its decoder, and the
        latents it gave these texels, carry over; a fresh last layer would hand the decoder
        random latents (issue 25)."""
        torch = torch_module()
        self.order = encoder_order(light, view, self.config.encoder_configurations)
        with torch.no_grad():
            feats = self.encoder[:-1](self._enc_input(y, np.arange(y.shape[1]))).double()  # (T, D)
            z = torch.from_numpy(np.asarray(latents, np.float64))
            fm, zm = feats.mean(0), z.mean(0)
            fc, zc = feats - fm, z - zm
            gram = fc @ fc.T
            lam = ridge * max(float(torch.trace(gram)) / len(gram), 1e-30)
            coef = torch.linalg.solve(gram + lam * torch.eye(len(gram), dtype=gram.dtype), zc)  # (T, k)
            w = coef.T @ fc  # (k, D): the minimum-norm map of the centred features to the centred latents
            last = self.encoder[-1]
            last.weight.copy_(w.to(last.weight.dtype))
            last.bias.copy_((zm - w @ fm).to(last.bias.dtype))

    def encode(self, y, batch: int = 256) -> np.ndarray:
        """(T, k) latent map of all texels of y (P, T, 3) (the training configurations)."""
        torch = torch_module()
        out = []
        with torch.no_grad():
            for t0 in range(0, y.shape[1], batch):
                out.append(self.encoder(self._enc_input(y, np.arange(t0, min(y.shape[1], t0 + batch)))).numpy())
        return np.concatenate(out).astype(np.float32)

    def decode(self, latents, light, view, batch: int = DECODE_ROWS) -> np.ndarray:
        """(Q, T, 3) preprocessed values for latents (T, k) at the Q pairs (light, view)."""
        return decode_torch(self.decoder, latents, light, view, batch)

    def state(self) -> dict:
        return {"config": asdict(self.config), "n_angles": self.n_angles}


def _cosine(s: int, steps: int, ext_steps: int) -> float:
    """Learning-rate factor at step s: cosine from 1 to 0.03 over ``steps``, then (an extension)
    cosine cycles of ``ext_steps`` from 0.1 to 0.01."""
    if s < steps:
        return 0.5 * (1 + math.cos(math.pi * s / steps)) * 0.97 + 0.03
    u = ((s - steps) % ext_steps) / ext_steps
    return 0.01 + 0.09 * 0.5 * (1 + math.cos(math.pi * u))


def _copy_state(module) -> dict:
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


class _Monitor:
    """The fit's own yardstick: RMS over all the fitted configurations of a fixed seeded set of
    texels (from all of y's texels, trained or not: the encoder's inference is part of the
    figure), in reflectance units when the whitening is given (the unit ``rigtwin fit``
    reports), and the same figure for PCA(k) of the training texels (the linear model the fit
    must beat). Only the fitted configurations: the held-out ones stay unseen."""

    def __init__(self, net, y, Xe, dirs, texels, whitening, seed, c):
        P, T = y.shape[:2]
        self.net, self.whitening = net, whitening
        self.texels = np.sort(np.random.default_rng([seed, 4]).choice(T, min(c.monitor_texels, T), replace=False))
        lim = c.monitor_configurations
        self.configs = (np.sort(np.random.default_rng([seed, 5]).choice(P, lim, replace=False)) if lim and P > lim
                        else np.arange(P))
        self.dirs = dirs[torch_index(self.configs)] if len(self.configs) < P else dirs
        self.x = Xe[torch_index(self.texels)]
        self.unit = "reflectance" if whitening is not None else "preprocessed"
        self.y = self._out(y[np.ix_(self.configs, self.texels)])
        pca = fit_pca(y[:, texels], min(c.latent, len(texels), 3 * P))
        pca.coeffs = project_pca(pca, y[:, self.texels])
        self.pca_rms = self._rms(pca.reconstruct(configs=self.configs))

    def _out(self, yy):
        if self.whitening is None:
            return np.asarray(yy, np.float64)
        w, t = self.whitening, self.texels
        return np.exp(np.asarray(yy, np.float64) * w.std[t][None, :, None] + w.mean[t][None, :, None]) - w.eps

    def _rms(self, yy) -> float:
        return float(np.sqrt(np.mean((self._out(yy) - self.y) ** 2)))

    def rms(self) -> float:
        torch = torch_module()
        enc = self.net.encoder
        was = enc.training
        enc.eval()
        with torch.no_grad():
            z = enc(self.x).numpy()
        enc.train(was)
        return self._rms(decode_torch(self.net.decoder, z, None, None, dirs=self.dirs))


def torch_index(idx):
    return torch_module().from_numpy(np.asarray(idx, np.int64))


def decode_torch(decoder, latents, light, view, batch: int = DECODE_ROWS, dirs=None) -> np.ndarray:
    """All texels x all pairs: (Q, T, 3); ``dirs`` (Q, 4) stereographic pairs instead of light, view.
    Passes of at most ``batch`` rows: whole pairs of all texels when T <= batch, else texel blocks
    of one pair (each row's value does not depend on the pass it is in)."""
    torch = torch_module()
    lat = torch.from_numpy(np.asarray(latents, np.float32))
    d = dirs if dirs is not None else torch.from_numpy(
        stereo_pairs(np.asarray(light).reshape(-1, 3), np.asarray(view).reshape(-1, 3)))
    T, Q = lat.shape[0], d.shape[0]
    out = np.empty((Q, T, 3), np.float32)
    with torch.no_grad():
        if T <= batch:
            per = max(1, batch // T)
            for q0 in range(0, Q, per):
                dd = d[q0:q0 + per]
                inp = torch.cat([lat[None].expand(len(dd), -1, -1), dd[:, None, :].expand(-1, T, -1)], -1)
                out[q0:q0 + len(dd)] = decoder(inp).numpy()
        else:
            blocks = [(t0, lat[t0:t0 + batch]) for t0 in range(0, T, batch)]
            for q in range(Q):
                for t0, lb in blocks:
                    inp = torch.cat([lb, d[q].expand(len(lb), -1)], -1)
                    out[q, t0:t0 + len(lb)] = decoder(inp).numpy()
    return out


def neural_sizes(latent: int, n_angles: int, n_texels: int, width: int = DECODER_WIDTH,
                 hidden: int = DECODER_HIDDEN, half_vector: bool = False) -> dict:
    """Table 4.1 accounting for the neural model: decoder parameters + latent maps."""
    dec, maps, inp = decoder_parameters(latent, width, hidden, half_vector), latent * n_texels, 3 * n_angles * n_texels
    return {"decoder": dec, "maps": maps, "whitening": 2 * n_texels, "total": dec + maps, "input": inp,
            "compression_ratio": inp / (dec + maps)}
