"""`rigtwin fit`: a neural BTF (thesis ch. 4), a unified-encoder BTF (ch. 5) or PCA on a BTF_DIR,
a capture's truth, the twin's truth, or a file of the field (UBO2014 .btf, UBO2003 / ATRIUM .zip, UTIA
folder: pipeline.btf.interchange); metrics.json with the baselines on the same split."""
from __future__ import annotations

import sys
import time
from pathlib import Path

from pipeline.btf import dataset as D
from pipeline.torch_state import DEFAULT_THREADS
from rigtwin.args import fraction, nonnegative_int, positive_float, positive_int
from twin.errors import RigTwinError
from twin.planner.rig import DEFAULT_RIG, load_rig
from twin.planner.sampling import make_pattern
from twin.simulator.preview import write_preview
from twin.simulator.render.variant import VARIANT_HELP, choose_variant, default_variant, require_jit


def add_parser(sub, name):
    p = sub.add_parser(name, help="fit a neural / unified / PCA BTF model and evaluate it",
                       description="Fit a BTF model on SOURCE and write MODEL_DIR (latent maps as half EXR, "
                                   "decoder.npz, model.json, metrics.json). SOURCE: a BTF_DIR (the pipeline's "
                                   "output), a capture folder with truth/ (its ground truth), a UBO2014 .btf, a UBO2003 / "
                                   "ATRIUM .zip, a UTIA folder, or, with --truth "
                                   "SCENE, the twin's truth for a sampling pattern.")
    p.add_argument("source", nargs="?", help="BTF_DIR, CAPTURE_DIR, .btf, .zip or UTIA folder (omit with --truth)")
    p.add_argument("--truth", metavar="SCENE", help="evaluate the twin's truth of this scene YAML instead")
    p.add_argument("--sample", type=nonnegative_int, default=0, help="sample index (truth sources, default 0)")
    p.add_argument("--pattern", default="thesis", help="truth: sampling pattern of twin.planner.sampling (default thesis)")
    p.add_argument("--crop", type=positive_int, default=64, help="truth: centred crop side in texels (default 64)")
    p.add_argument("--window", help="BTF_DIR / capture / file: texel window r0:r1,c0:c1 (default all)")
    p.add_argument("--model", choices=("pca", "neural", "unified"), default="neural")
    p.add_argument("--latent", type=int, default=8, help="latent coefficients per texel (default 8)")
    p.add_argument("--out", required=True, help="MODEL_DIR")
    p.add_argument("--seed", type=nonnegative_int, default=0)
    p.add_argument("--heldout", type=fraction, default=0.2, help="held-out fraction of configurations (default 0.2)")
    p.add_argument("--train-crop", type=nonnegative_int, default=32, help="train on the centred square of this side (0: all texels)")
    p.add_argument("--steps", type=positive_int, help="optimiser steps (neural default: 190 passes over the training texels, at most 6000)")
    p.add_argument("--batch", type=positive_int, help="texels per step")
    p.add_argument("--lr", type=positive_float, help="learning rate")
    p.add_argument("--optimizer", choices=("adam", "sgd"), help="neural: adam (default) or sgd (thesis)")
    p.add_argument("--loss", choices=("preprocessed", "weighted", "reflectance"),
                   help="neural: preprocessed (thesis L2 on log-whitened values), weighted (that L2 with "
                        "first-order reflectance weights; the default) or reflectance (L2 on the values)")
    p.add_argument("--pretrained", help="unified: a trained unified model (folder with unified.pt); "
                                        "without it the unified model is trained on SOURCE")
    p.add_argument("--refine-steps", type=int, default=0,
                   help="unified: refine the encoder's latents on the fitted configurations through the frozen "
                        "decoder for this many steps (0: the encoder's latents, as the thesis)")
    p.add_argument("--density-reference", metavar="PATTERN",
                   help="unified: weight the encoder's input configurations by their density against this "
                        "sampling pattern of twin.planner.sampling (the one the model was trained on, e.g. thesis), for a "
                        "capture on another or an uneven pattern (not in the thesis; README)")
    p.add_argument("--threads", type=nonnegative_int, default=DEFAULT_THREADS,
                   help="neural and unified: torch threads (default, or 0: torch's, all cores; the same seed and "
                        "count give the same metrics, another count another trajectory)")
    p.add_argument("--preview", action="store_true",
                   help="also render the model on a draped cloth (twin.simulator.preview): MODEL_DIR/preview.png")
    p.add_argument("--variant", help=VARIANT_HELP + "; of --preview (a JIT one) and of --truth's evaluation")
    p.add_argument("--no-progress", action="store_true")


def window_arg(text):
    try:
        r, c = text.split(",")
        r0, r1 = (int(x) for x in r.split(":"))
        c0, c1 = (int(x) for x in c.split(":"))
    except ValueError:
        raise RigTwinError(f"--window {text!r}: expected r0:r1,c0:c1") from None
    if r1 <= r0 or c1 <= c0 or min(r0, c0) < 0:
        raise RigTwinError(f"--window {text!r}: empty or negative range")
    return slice(r0, r1), slice(c0, c1)


def run(args) -> int:
    if args.variant and args.preview:
        require_jit(choose_variant(args.variant), "fit --preview")  # before the fit: one line if unavailable
    with default_variant(args.variant):  # --truth's BSDF evaluations (pipeline.btf.truth) take no variant
        return _run(args)


def _run(args) -> int:
    from pipeline.btf import interchange as X  # lazy: cv2, for a file of the field only
    from pipeline.btf.fit import fit_btf, truth_source  # lazy: tests monkeypatch both; scipy.spatial, +0.15 s on every rigtwin start

    t0 = time.perf_counter()
    if args.latent < 1:
        raise RigTwinError(f"--latent must be >= 1, got {args.latent}")
    if args.refine_steps < 0:
        raise RigTwinError(f"--refine-steps must be >= 0, got {args.refine_steps}")
    if args.refine_steps and args.model != "unified":
        raise RigTwinError("--refine-steps applies to --model unified only")
    reference = None
    if args.density_reference:
        if args.model != "unified":
            raise RigTwinError("--density-reference applies to --model unified only")
        try:
            pattern = make_pattern(args.density_reference)
        except RigTwinError as e:
            raise RigTwinError(f"--density-reference: {e}") from None
        reference = D.pattern_configurations(pattern, load_rig(DEFAULT_RIG))
    if args.truth:
        if args.window:
            raise RigTwinError("--window applies to a BTF_DIR or capture source; the truth's texels are chosen by --crop")
        data = truth_source(args.truth, args.sample, args.pattern, args.crop)
    elif args.source:
        src = Path(args.source)
        win = window_arg(args.window) if args.window else None
        if (src / "manifest.json").exists():
            data = D.load_btf_dir(src, window=win)
        elif (src / "truth" / "configurations.json").exists():
            data = D.load_truth_capture(src, args.sample, window=win)
        elif X.is_interchange(src):  # the field's formats (docs/interchange.md)
            data = X.load_btf(src, window=win)
        else:
            raise RigTwinError(f"{src}: neither a BTF_DIR (manifest.json), a capture folder (truth/configurations.json), "
                               "a UBO2014 .btf, a UBO2003 / ATRIUM .zip nor a UTIA folder")
    else:
        raise RigTwinError("give a BTF_DIR / CAPTURE_DIR or --truth SCENE")
    cfg = {k: v for k, v in {"steps": args.steps, "batch": args.batch, "lr": args.lr}.items() if v is not None}
    if args.optimizer:
        if args.model != "neural":
            raise RigTwinError("--optimizer applies to --model neural only")
        cfg["optimizer"] = args.optimizer
    if args.loss:
        if args.model != "neural":
            raise RigTwinError("--loss applies to --model neural only")
        cfg["loss"] = args.loss
    m = fit_btf(data, args.model, args.latent, seed=args.seed, heldout=args.heldout,
                train_crop=args.train_crop or None, config=cfg, pretrained=args.pretrained, out_dir=args.out, progress=not args.no_progress and sys.stderr.isatty(),
                refine_steps=args.refine_steps, density_reference=reference, threads=args.threads or None,
                consume=True)  # data is the training set after this (one copy of the values less)
    d = m["data"]
    print(f"{args.model}({m['latent']}) on {d['name']} ({d['n_configurations']} configurations, {d['shape'][0]}x{d['shape'][1]} "
          f"texels): rms {m['rms']:.4f}, held-out angles {m.get('rms_heldout_angles', float('nan')):.4f}, "
          f"1:{m['compression_ratio']:.1f}, {m['n_coefficients']} coefficients, trained in {m['train_time_s']:.1f} s")
    for k, b in m["baselines"].items():
        print(f"  {k}: " + ", ".join(f"{kk} {b[kk]:.4f}" for kk in ("rms", "rms_heldout_angles") if kk in b))
    if "samples_per_s" in m:
        print(f"  fit throughput: {m['samples_per_s'] / 1e3:.0f}k texel-configurations/s on {m['threads']} thread(s)")
    if f"pca{m['latent']}" in m["baselines"] and args.model != "pca":  # the thesis's Table 4.2 row
        p = m["baselines"][f"pca{m['latent']}"]
        print(f"  Table 4.2: {args.model}({m['latent']}) rms {m['rms']:.4f} against PCA({m['latent']}) {p['rms']:.4f} "
              f"(ratio {m['rms'] / p['rms']:.3f}); held-out angles "
              f"{m.get('rms_heldout_angles', float('nan')):.4f} against {p.get('rms_heldout_angles', float('nan')):.4f}")
    for line in m.get("verdict", {}).get("lines", ()):
        print(f"  {line}")
    if args.preview:
        from pipeline.btf.render_model import load_render_model  # lazy: tests monkeypatch it; scipy.spatial, +0.1 s on every rigtwin start

        pv = write_preview(Path(args.out) / "preview.png", load_render_model(args.out), seed=args.seed,
                           variant=args.variant)
        print(f"  preview: {Path(args.out).resolve() / pv['file']} (mean radiance {pv['mean_radiance']:.3g})")
    print(f"done in {time.perf_counter() - t0:.1f} s: {Path(args.out).resolve() / 'metrics.json'}")
    return 0
