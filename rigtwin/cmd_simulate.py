"""`rigtwin simulate`: the rig's raw photos of a scene along a plan, with the ground truth."""
from __future__ import annotations

import sys
import time
from pathlib import Path

from rigtwin.args import image_scale, nonnegative_int, positive_float, positive_int
from twin.errors import EXIT_INTERRUPTED
from twin.simulator.camera_settings import DEFAULTS, UNIT_KINDS, TwinCameraSettings, scale_text
from twin.simulator.capture import SimulateInterrupted, simulate
from twin.simulator.render.variant import VARIANT_HELP
from twin.simulator.scene import DEFAULT_SCENE


def add_parser(sub, name):
    p = sub.add_parser(name, help="render synthetic raw captures of a scene along a plan",
                       description="Render the plan's calibration stages and configurations into SESSION_DIR, "
                                   "the session layout `rigtwin run` writes (DNG + sidecar per shot, journal), "
                                   "with the ground truth in SESSION_DIR/truth.")
    p.add_argument("--scene", default=str(DEFAULT_SCENE), help="scene YAML (default: %(default)s)")
    p.add_argument("--plan", required=True, help="plan folder (rigtwin plan --out)")
    p.add_argument("--out", required=True, metavar="SESSION_DIR",
                   help="session folder (must not hold a session, except an unfinished simulate's: it is replaced)")
    p.add_argument("--rig", help="rig YAML (default: the plan's)")
    p.add_argument("--scale", type=image_scale, default=DEFAULTS.scale,
                   help=f"image scale, 1 = 8688x5792 (default {scale_text(DEFAULTS.scale)})")
    p.add_argument("--spp", type=positive_int, default=DEFAULTS.spp, help="samples per pixel (default %(default)s)")
    p.add_argument("--stage-spp", default="", metavar="KIND=N,...",
                   help="samples per pixel of some kinds of unit instead of --spp, e.g. intrinsics=16,modeling=8 "
                        f"(kinds: {', '.join(UNIT_KINDS)})")
    p.add_argument("--configs", help="subset: N (first N in visiting order), a:b, or plan ids i,j,k")
    p.add_argument("--seed", type=nonnegative_int, default=DEFAULTS.seed,
                   help="seed of every random stream (default %(default)s)")
    p.add_argument("--variant", help=VARIANT_HELP)
    p.add_argument("--iso", type=positive_float, default=100.0, help="ISO of every shot (default 100)")
    p.add_argument("--no-calibration", action="store_true", help="skip the plan's calibration stages")
    p.add_argument("--scheduler", help="dask.distributed scheduler address, e.g. tcp://HOST:8786 (default: local)")
    p.add_argument("--no-progress", action="store_true")


def run(args) -> int:
    camera = TwinCameraSettings(scale=args.scale, spp=args.spp, seed=args.seed, variant=args.variant,
                                stage_spp=args.stage_spp)
    t0 = time.perf_counter()
    try:
        cap = simulate(args.scene, args.plan, args.out, rig_path=args.rig, camera=camera,
                       configs=args.configs, iso=args.iso,
                       calibration=not args.no_calibration, scheduler=args.scheduler,
                       progress=not args.no_progress and sys.stderr.isatty())
    except SimulateInterrupted as e:  # one line; simulate does not resume, a rerun replaces the session
        print(f"rigtwin simulate: interrupted: {e}", file=sys.stderr)
        return EXIT_INTERRUPTED
    w, h = cap["image_size"]
    print(f"{cap['n_configurations']} configurations and {cap['n_units'] - cap['n_configurations']} calibration "
          f"stops, {cap['n_shots']} shots at {w}x{h} ({cap['variant']}, "
          f"{cap['spp']} spp) in {time.perf_counter() - t0:.1f} s; capture: {Path(args.out).resolve()}")
    return 0
