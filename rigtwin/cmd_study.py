"""`rigtwin study`: experiments on the twin's truth. ``sampling``: held-out error and capture
hours per sampling pattern and view count; ``angular``: held-out-angle interpolation and the
angular plots of thesis Fig. 4.11; ``unified``: the unified model on held-out materials against
the fraction of input angles (Fig. 5.7) and latent mipmapping."""
from __future__ import annotations

import sys
from pathlib import Path

from twin.errors import RigTwinError


def add_parser(sub, name):
    from twin.scene import DEFAULT_SCENE

    p = sub.add_parser(name, help="sampling-pattern, angular-interpolation and unified-model studies on the twin's truth",
                       description="Studies evaluated from the twin's truth (no rendering): sampling, angular, unified.")
    p.add_argument("what", choices=("sampling", "angular", "unified"))
    p.add_argument("--scene", default=str(DEFAULT_SCENE), help="scene YAML (default: %(default)s)")
    p.add_argument("--sample", type=int, default=0, help="sample index (default 0)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--patterns", default="fibonacci,grid", help="sampling: comma-separated twin patterns")
    p.add_argument("--views", default="10,20,37,60", help="sampling: comma-separated view counts")
    p.add_argument("--models", default="interp,pca,neural", help="sampling: interp, pca, neural")
    p.add_argument("--hours", choices=("estimate", "plan"), default="estimate",
                   help="sampling: capture hours from a cheap estimate (default) or twin.plan.make_plan (slow)")
    p.add_argument("--crop", type=int, help="texel crop side (sampling/angular 32, unified 24)")
    p.add_argument("--steps", type=int, help="neural / unified optimiser steps")
    p.add_argument("--reference", type=int, default=1000, help="sampling: reference (light, view) pairs")
    p.add_argument("--variants", type=int, default=3, help="unified: training variants per material kind")
    p.add_argument("--neural-steps", type=int, default=3000, help="unified: steps of each per-material neural(8) reference")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-progress", action="store_true")


def _ints(text, opt):
    try:
        v = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise RigTwinError(f"--{opt} {text!r}: expected comma-separated integers") from None
    if not v or min(v) < 1:
        raise RigTwinError(f"--{opt} {text!r}: expected positive integers")
    return v


def run(args) -> int:
    from twin.sampling import PATTERNS

    from pipeline.btf import study as S

    prog = not args.no_progress and sys.stderr.isatty()
    if not Path(args.scene).exists():
        raise RigTwinError(f"{args.scene}: no such scene file")
    if args.what == "sampling":
        pats = [p.strip() for p in args.patterns.split(",") if p.strip()]
        for p in pats:
            if p not in PATTERNS:
                raise RigTwinError(f"unknown pattern {p!r} (expected one of: {', '.join(PATTERNS)})")
        res = S.sampling_study(args.scene, pats, _ints(args.views, "views"), args.out, sample=args.sample,
                               crop=args.crop or 32, models=[m.strip() for m in args.models.split(",") if m.strip()],
                               steps=args.steps or 1500, hours=args.hours, n_reference=args.reference, seed=args.seed,
                               progress=prog)
        print(f"{len(res['rows'])} rows: {Path(args.out).resolve() / 'sampling.json'}, sampling.png")
    elif args.what == "angular":
        res = S.angular_study(args.scene, args.out, sample=args.sample, crop=args.crop or 32, steps=args.steps or 3000,
                              seed=args.seed, progress=prog)
        print(f"{Path(args.out).resolve() / 'angular.json'}, angular.png")
    else:
        res = S.unified_study(args.scene, args.out, crop=args.crop or 24, n_per_kind=args.variants,
                              steps=args.steps or 3000, neural_steps=args.neural_steps, seed=args.seed, progress=prog)
        print(f"{Path(args.out).resolve() / 'unified.json'}, unified_fractions.png")
    return 0
