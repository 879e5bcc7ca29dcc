"""`rigtwin run`: shoot a plan's session (calibration stages, then configurations) on the
simulated, emulated or real rig, resumably.

    rigtwin run PLAN_DIR --backend sim|dynamixel [--port PORT] --camera none|twin|command
                [--command TEMPLATE] [--light none|command --light-command TEMPLATE]
                [--yes | --operator-script FILE] --out SESSION_DIR [--resume] [--time-scale X]

Writes the session layout of twin.session: session.json, a copy of plan.json, journal.jsonl
(one fsync'ed line per completed stage or configuration), each shot under the session's name
with the executor's sidecar, and, at the end or on a stop, run.json. The operator is prompted
at each stage that needs a person (place the ColorChecker, hold target view k). Ctrl-C (or q
at a prompt) stops the motion safely; `--resume` continues at the first unfinished stage.
"""
from __future__ import annotations

import math
import sys

from rigtwin.args import image_scale, nonnegative_int, positive_float, positive_int
from twin.errors import RigTwinError
from twin.simulator.camera_settings import DEFAULTS, UNIT_KINDS, TwinCameraSettings, scale_text
from twin.simulator.render.variant import VARIANT_HELP


def add_parser(sub, name):
    p = sub.add_parser(name, help="run a plan on the simulated, emulated or real rig (resumable)",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("plan_dir", metavar="PLAN_DIR", help="plan folder (rigtwin plan --out)")
    p.add_argument("--backend", required=True, metavar="sim|dynamixel", help="motion backend")
    p.add_argument("--port", help="dynamixel: serial device, e.g. /dev/ttyUSB0 (default: the rig's bus.port)")
    p.add_argument("--camera", required=True, metavar="none|twin|command",
                   help="camera backend: none (dry run, waits the planned shooting time), twin, command")
    p.add_argument("--command", dest="camera_command", metavar="TEMPLATE",  # args.command: the subcommand
                   help="camera command per shot, placeholders {config_id} {unit} {shot} {kind} {exposure_s} "
                        "{shutter} {iso} {out}; it must leave one raw file in {out}, e.g. 'gphoto2 --set-config "
                        "shutterspeed={shutter} --capture-image-and-download --filename {out}/{unit}_{shot}.%%C'")
    p.add_argument("--light", default="none", metavar="none|twin|command",
                   help="light backend: none (the twin, or switched by hand), command (default: none)")
    p.add_argument("--light-command", metavar="TEMPLATE", help="light command per change, placeholder {light}: "
                                                                 "ceiling, led or off, e.g. 'rig-lights {light}'")
    p.add_argument("--iso", type=float, default=100.0, help="ISO of every shot (default 100)")
    p.add_argument("--yes", action="store_true", help="answer every operator prompt (unattended runs)")
    p.add_argument("--operator-script", metavar="FILE", help="operator answers, one line per prompt ('stop' stops)")
    p.add_argument("--no-calibration", action="store_true", help="shoot the configurations only")
    p.add_argument("--command-timeout-s", type=positive_float, default=120.0,
                   help="longest a camera command may take, real s (default: %(default)s)")
    p.add_argument("--out", required=True, metavar="SESSION_DIR", help="session folder")
    p.add_argument("--resume", action="store_true", help="continue the session in SESSION_DIR")
    p.add_argument("--time-scale", type=positive_float, default=1.0,
                   help="virtual seconds per real second (emulated bus or sim only; default 1)")
    p.add_argument("--rig", help="rig description YAML (default: the plan's, from plan_details.json)")
    p.add_argument("--scene", help="camera twin: scene YAML (default: scenes/default.yaml)")
    p.add_argument("--scale", type=image_scale, default=DEFAULTS.scale,
                   help=f"camera twin: image scale, 0.125 or 1/8 (default {scale_text(DEFAULTS.scale)})")
    p.add_argument("--spp", type=positive_int, default=DEFAULTS.spp,
                   help="camera twin: samples per pixel (default %(default)s)")
    p.add_argument("--stage-spp", default="", metavar="KIND=N,...",
                   help="camera twin: samples per pixel of some kinds of unit instead of --spp, e.g. intrinsics=16 "
                        f"(kinds: {', '.join(UNIT_KINDS)})")
    p.add_argument("--seed", type=nonnegative_int, default=DEFAULTS.seed,
                   help="camera twin: seed of the render and sensor noise (default %(default)s)")
    p.add_argument("--variant", help="camera twin: " + VARIANT_HELP)
    p.add_argument("--no-progress", action="store_true", help="no progress display")


def run(args) -> int:
    from firmware_bridge.executor import RunInterrupted, execute  # lazy: mujoco and ruckig, for a run only

    if not (math.isfinite(args.iso) and args.iso > 0):
        raise RigTwinError(f"--iso must be a positive number, got {args.iso}")
    if args.yes and args.operator_script:
        raise RigTwinError("--yes and --operator-script: choose one")
    operator = "yes" if args.yes else "script" if args.operator_script else "prompt"
    try:
        out = execute(args.plan_dir, args.out, backend=args.backend, camera=args.camera, port=args.port,
                      command=args.camera_command, command_timeout_s=args.command_timeout_s, resume=args.resume,
                      time_scale=args.time_scale, rig=args.rig,
                      twin=TwinCameraSettings(scale=args.scale, spp=args.spp, seed=args.seed, variant=args.variant,
                                              stage_spp=args.stage_spp),
                      scene=args.scene,
                      progress=not args.no_progress and sys.stderr.isatty(), light=args.light,
                      light_command=args.light_command, operator=operator, operator_script=args.operator_script,
                      iso=args.iso, calibration=not args.no_calibration)
    except RunInterrupted as e:
        print(f"rigtwin run: interrupted: {e}", file=sys.stderr)
        return 130
    m, p = out["measured_duration_s"], out["predicted_duration_s"]
    err = out["max_tracking_error_rad"]
    print(f"{out['calibration_completed']} of {out['calibration_total']} calibration stages, "
          f"{out['completed']} of {out['total']} configurations; measured {m:.1f} s vs predicted {p:.1f} s "
          f"({100 * (m / p - 1) if p else 0:+.2f} %); max tracking error "
          + (f"{err * 1e3:.3f} mrad" if err is not None else "-") + f"; {args.out}/run.json")
    return 0
