"""`rigtwin validate`: plan, run the session (emulated servos, twin camera), process, fit and
evaluate in one command, resumable; DIR/summary.json and DIR/report.html (workflow.validate)."""
from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

from rigtwin.args import nonnegative_int, positive_float, positive_int
from twin.errors import RigTwinError
from twin.planner.rig import DEFAULT_RIG
from twin.simulator.render import choose_variant, require_jit
from twin.simulator.scene import DEFAULT_SCENE
from workflow.verdict import verdict_line


def add_parser(sub, name):
    p = sub.add_parser(name, help="one command from protocol to error report (plan ... evaluate)",
                       description="Plan, run the whole session on the emulated servos with the twin camera, process, "
                                   "fit and evaluate; each stage in its own subfolder of DIR, skipped when its "
                                   "inputs did not change. Exit 1 when a --thresholds bound is exceeded.")
    p.add_argument("--rig", default=str(DEFAULT_RIG), help="rig YAML (default: %(default)s)")
    p.add_argument("--scene", default=str(DEFAULT_SCENE), help="scene YAML (default: %(default)s)")
    p.add_argument("--pattern", default="thesis", help="sampling pattern (default: thesis)")
    p.add_argument("--directions", help="pattern 'file': CSV or JSON of directions")
    p.add_argument("--n-views", type=positive_int, help="thesis/fibonacci pattern: view count (the pattern's default)")
    p.add_argument("--n-lights", type=positive_int, help="thesis/fibonacci pattern: light count")
    p.add_argument("--grid-n", type=positive_int, help="grid pattern: points across")
    p.add_argument("--budget-hours", type=positive_float, help="the capture's budget (default: the rig protocol's)")
    p.add_argument("--preset", choices=("ci", "mid", "full"), default="ci",
                   help="how faithfully the twin renders YOUR protocol (every configuration is planned, run and "
                        "exposure-checked at every preset): ci renders 24 of its configurations at 1/16 scale, 4 spp; "
                        "mid 48 at 1/8, 8 spp; full all at full scale (README, 'What each preset validates')")
    p.add_argument("--render", metavar="K",
                   help="configurations rendered (default: the preset's; more narrows the intervals; 'all': every one)")
    p.add_argument("--subset-seed", type=nonnegative_int, help="seed of the rendered subset's draw (default: --seed)")
    p.add_argument("--variant", help="Mitsuba variant of every render (e.g. llvm_ad_rgb, cuda_ad_rgb; default: the "
                                     "renderer's choice)")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--thresholds", metavar="FILE", help="YAML figure -> bound; exit 1 when one is exceeded")
    p.add_argument("--scheduler", help="dask.distributed scheduler for rendering and processing, tcp://HOST:8786")
    p.add_argument("--error-budget", metavar="DIR", help="a `rigtwin study budget` output folder of the same scene: "
                   "its rows in the report (which imperfection to fix first)")
    p.add_argument("--pilot", metavar="BTF_DIR", help="a processed pilot of the protocol's configurations passing the "
                   "photometric rules (as rigtwin plan --pilot): a shallow sample's reliable elevation by its gloss gate's "
                   "outcome, not both ends")
    p.add_argument("--seed", type=nonnegative_int, help="seed of every random stream (default 0)")
    p.add_argument("--no-progress", action="store_true")


def run(args) -> int:
    # lazy: the workflow loads the renderer and torch, which `rigtwin --help` and `rigtwin plan` must not
    from workflow.validate import PRESETS, Settings, load_error_budget, load_thresholds, validate

    if args.thresholds:
        load_thresholds(args.thresholds)  # fail before hours of work
    if args.error_budget:
        load_error_budget(args.error_budget, args.scene)  # the same: before the work
    for opt in ("rig", "scene"):
        if not Path(getattr(args, opt)).is_file():
            raise RigTwinError(f"--{opt} {getattr(args, opt)}: no such file")
    preset = PRESETS[args.preset]
    if args.seed is not None:
        preset = replace(preset, seed=args.seed)
    if args.render is not None:
        if args.render == "all":
            preset = replace(preset, render_configurations=None)
        else:
            try:
                k = positive_int(args.render)
            except Exception:  # argparse's type error: say it as this option's
                raise RigTwinError(f"--render {args.render!r}: expected a positive count or 'all'") from None
            preset = replace(preset, render_configurations=k)
    if args.subset_seed is not None:
        preset = replace(preset, subset_seed=args.subset_seed)
    if args.variant is not None:
        preset = replace(preset, variant=require_jit(choose_variant(args.variant), "validate"))
    log = (lambda m: print(f"validate: {m}", file=sys.stderr, flush=True))
    s = Settings(rig=str(Path(args.rig).resolve()), scene=str(Path(args.scene).resolve()), pattern=args.pattern,
                 preset=preset, out=Path(args.out), directions=args.directions, n_views=args.n_views,
                 n_lights=args.n_lights, grid_n=args.grid_n, budget_hours=args.budget_hours, scheduler=args.scheduler,
                 thresholds=args.thresholds, error_budget=args.error_budget, pilot=args.pilot,
                 progress=not args.no_progress and sys.stderr.isatty(), log=log)
    summary, failures = validate(s)
    ev = summary["stages"]["evaluate"]["figures"]
    plan = summary["stages"]["plan"]["figures"]
    est = summary.get("estimates") or {}

    def whole(name):
        e = est.get(name)
        return f"{e['value']:.3f} [{e['low']:.3f}, {e['high']:.3f}]" if e else f"{ev.get(name)}"

    print(summary["protocol"]["title"])
    print(f"{plan.get('n_configurations')} configurations, {plan.get('total_duration_s', 0) / 3600:.2f} h, "
          f"collisions {plan.get('collisions')}; whole protocol (90 % interval): reflectance rel RMS "
          f"{whole('reflectance_rel_rms')}, registration {whole('registration_rms_texel')} texel; pose (max over "
          f"the rendered) {ev.get('pose_rot_err_deg'):.4f} deg; {summary['total_seconds']:.0f} s")
    print(verdict_line({"verdict": summary["verdict"], "counts": summary["check_counts"], "checks": summary["checks"]}))
    print(f"report: {(Path(args.out) / 'report.html').resolve()}")
    if failures:
        for name, v, bound in failures:
            print(f"threshold exceeded: {name} = {v} ({bound})", file=sys.stderr)
        return 1
    return 0
