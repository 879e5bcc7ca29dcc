"""`rigtwin plan`: rig + sampling pattern -> plan.json, trajectory.npz, report.html."""
from __future__ import annotations

import dataclasses
import math
import sys
import time
from pathlib import Path

from rigtwin.args import cap_workers, image_scale, nonnegative_int
from twin import fileio
from twin.errors import RigTwinError
from twin.journal import JOURNAL, SESSION
from twin.planner.calibration_plan import with_calibration_counts as calibration_overrides
from twin.planner.physical import load_physical, physical_beside_or_default
from twin.planner.plan_report import calibration_groups, write_plan
from twin.planner.reliability import parse_relief_mm, relief_shapes_from_scene
from twin.planner.rig import DEFAULT_RIG, load_rig
from twin.planner.sampling import PATTERNS, make_pattern
from twin.simulator.exposure import check_scene, parse_bracket
from twin.simulator.scene import load_scene


def add_parser(sub, name):
    p = sub.add_parser(name, help="plan a capture: reachability, order, swept collisions, duration",
                       description="Plan a capture: which configurations are reachable, in which order to "
                                   "visit them, whether the motion is collision-free and jerk-limited, how "
                                   "long it takes and how much data it writes.")
    p.add_argument("--rig", default=str(DEFAULT_RIG), help="rig description YAML (default: %(default)s)")
    p.add_argument("--pattern", default="thesis", help=f"sampling pattern: {', '.join(PATTERNS)}")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--n-views", type=int, help="Fibonacci points for the views (before the 5 deg cut)")
    p.add_argument("--n-lights", type=int, help="Fibonacci points for the lights")
    p.add_argument("--grid-n", type=int, help="grid pattern: points across the disk")
    p.add_argument("--grid-lift", choices=("equal_area", "orthographic"), help="grid pattern: disk to hemisphere lift")
    p.add_argument("--directions", help="pattern 'file': CSV or JSON of directions")
    p.add_argument("--light-azimuth-offset-deg", type=float,
                   help="thesis/fibonacci: rotation of the light points against the view points")
    p.add_argument("--modeling-views", type=int, help="calibration: modeling-light views (default: the rig's protocol)")
    p.add_argument("--target-views", type=int, help="calibration: handheld circles-board views (default: the rig's)")
    p.add_argument("--no-photon-transfer", action="store_true", help="calibration: no flat and dark pairs")
    p.add_argument("--no-calibration", action="store_true", help="no calibration stages (a motion-only plan)")
    p.add_argument("--budget-hours", type=float, help="warn when the plan takes longer (default: the rig's protocol)")
    p.add_argument("--exposures", metavar="S,S,...",
                   help="the primary-light bracket in seconds, replacing the rig protocol's exposure_stack_s")
    p.add_argument("--exposure-scale", type=image_scale, default=1 / 32,
                   help="render scale of the exposure check (default 1/32: 0.2 s per configuration on 2 cores)")
    p.add_argument("--tsp", choices=("elkai", "2opt"), default="elkai", help="ordering solver (default: %(default)s)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--workers", type=nonnegative_int, default=None,
                   help="processes beside this one for the swept collision checks (default: the cores less one; 0: none)")
    p.add_argument("--no-cache", action="store_true",
                   help="sweep every move again rather than reuse earlier runs' (twin.planner.arrival_cache, $RIGTWIN_CACHE)")
    p.add_argument("--relief-mm", help="expected RMS relief per holder slot, SLOT=MM,... (e.g. 1=0.15): the report "
                                       "predicts the lowest view elevation each sample registers to half a texel")
    p.add_argument("--capture-scale", type=image_scale, default=1.0,
                   help="twin sessions: the image scale 'rigtwin simulate --scale' will render at (default 1: the rig's "
                        "camera); the stereo's pixels per texel, so which height refinements the process stage can run "
                        "and the predicted height errors, depend on it")
    p.add_argument("--pilot", metavar="BTF_DIR",
                   help="a processed pilot of this design's configurations passing the photometric rules (the plan "
                        "lists them): its gloss gate's outcome per sample (manifest heightfield.refine) replaces the "
                        "two ends of a shallow sample's reliable elevation by one")
    p.add_argument("--scene", help="twin scene YAML: check the exposure bracket on it (twin.simulator.exposure, OUT/exposure.json) "
                                   "and take the samples' relief from its truth (--relief-mm overrides a slot)")


def run(args) -> int:
    t0 = time.perf_counter()
    if Path(args.out).exists() and not Path(args.out).is_dir():
        raise RigTwinError(f"--out {args.out}: exists and is not a folder")
    held = [n for n in (SESSION, JOURNAL) if (Path(args.out) / n).exists()]
    if held:  # its plan.json is the session's own copy (checked by sha256): never written over
        raise RigTwinError(f"--out {args.out}: a session folder ({held[0]}); plan into a folder of its own")
    rig = load_rig(args.rig)
    if args.budget_hours is not None:
        if not (math.isfinite(args.budget_hours) and args.budget_hours > 0):
            raise RigTwinError(f"--budget-hours must be a positive number, got {args.budget_hours}")
        rig = dataclasses.replace(rig, protocol=dataclasses.replace(rig.protocol, budget_hours=args.budget_hours))
    if args.exposures:
        rig = dataclasses.replace(rig, protocol=dataclasses.replace(rig.protocol,
                                                                    exposure_stack_s=tuple(parse_bracket(args.exposures))))
    if args.scene and not Path(args.scene).is_file():
        raise RigTwinError(f"--scene {args.scene}: no such file")
    rig = calibration_overrides(rig, args.modeling_views, args.target_views, args.no_photon_transfer,
                                args.no_calibration)
    reliefs = _reliefs(args, rig)  # checked before the planning, not after it
    from pipeline.capture_design import pilot_normal_weights, pilot_notes, plan_design_report  # lazy: the pipeline's rules

    if args.pilot and not reliefs:
        raise RigTwinError("--pilot needs --scene or --relief-mm: the samples whose reliable elevation it decides")
    weights, pilot_ids = pilot_normal_weights(args.pilot, rig) if args.pilot else (None, None)
    if args.workers is not None:
        args.workers, capped = cap_workers(args.workers, beside_this_one=True)
        if capped:
            print(f"warning: --workers {capped}", file=sys.stderr)
    for opt in ("n_views", "n_lights", "grid_n"):
        v = getattr(args, opt)
        if v is not None and v < 1:
            raise RigTwinError(f"--{opt.replace('_', '-')} must be >= 1, got {v}")
    pattern = make_pattern(args.pattern, n_views=args.n_views, n_lights=args.n_lights, grid_n=args.grid_n,
                           grid_lift=args.grid_lift, directions=args.directions,
                           light_azimuth_offset_deg=args.light_azimuth_offset_deg)
    from twin.planner.plan import make_plan  # lazy: mujoco and ruckig, for the planning only

    res = make_plan(rig, pattern, tsp_method=args.tsp, progress=not args.no_progress and sys.stderr.isatty(),
                    workers=args.workers, disk_cache=not args.no_cache)
    relief_m, names, shapes = reliefs or (None, None, None)
    reliability, photometric, design_rec = plan_design_report([res.configurations[i] for i in res.order], rig,
                                                              relief_m, names, scale=args.capture_scale, shapes=shapes,
                                                              normal_weights=weights)
    plan, details = write_plan(args.out, res, reliability=reliability, photometric=photometric, design=design_rec)
    out = Path(args.out).resolve()
    tl = res.timeline
    print(f"{plan['n_configurations']} configurations ({plan['n_views']} views), "
          f"{len(plan['removed_configurations'])} removed; collisions {plan['collisions']}, "
          f"min clearance {plan['min_clearance_m'] * 1000:.1f} mm")
    if res.collisions:
        f = res.first_collision or {}
        print(f"warning: the plan's moves break the safety margin {res.collisions} time(s), first at "
              f"{f.get('t', 0):.1f} s ({f.get('geom1', '?')} / {f.get('geom2', '?')}): do not run it", file=sys.stderr)
    print(f"motion {plan['motion_time_s'] / 60:.1f} min ({plan['motion_time_s'] / plan['naive_motion_time_s']:.3f} x "
          f"generation order, {res.motion_time_s / res.azimuth_sorted_motion_time_s:.3f} x azimuth-sorted); "
          f"total {tl.total_s / 3600:.2f} h, {tl.data_volume_bytes / 1e12:.2f} TB")
    cal = res.calibration_stages
    if cal:
        print("calibration: " + "; ".join(f"{k} {n} stop{'s' * (n > 1)}, {shots} shots, {t / 60:.1f} min"
                                          for k, n, shots, t in calibration_groups(cal))
              + f" (total {tl.calibration_s / 60:.1f} min)")
    for r in reliability or []:
        gated, spread = r.get("predicted_reliable_min_elevation_deg_gated"), r.get("prediction_spread_deg")
        print(f"reliable down to {r['predicted_reliable_min_elevation_deg']:.0f}"
              + (f" +- {spread:.0f}" if spread is not None else "") + " deg (predicted"
              + (f"; {gated:.0f} deg if its gloss gates the shading out" if gated is not None else "")
              + (f"; the pilot's gloss gate gave its normals weight {r['normal_weight']:.2f}"
                 if r.get("normal_weight") is not None else "")
              + f"): {r['name']}, relief {r['relief_rms_mm']:.3f} mm RMS", file=sys.stderr)
        for w in (r["warning"], r["height_warning"]):
            if w:
                print(f"warning: {w}", file=sys.stderr)
    for warn, line in pilot_notes(reliability, photometric, args.pilot, pilot_ids):
        print(("warning: " if warn else "") + line, file=sys.stderr)
    if photometric["warning"]:
        print(f"warning: {photometric['warning']}", file=sys.stderr)
    if args.scene:
        exposure_check(args, rig, plan, out)
    if details["budget_warning"]:
        print(f"warning: {details['budget_warning']}", file=sys.stderr)
    print(f"planned in {time.perf_counter() - t0:.1f} s; report: {out / 'report.html'}")
    return 0


def _reliefs(args, rig):
    """(reliefs {slot: m}, names, shapes {slot: ReliefShape}) from --scene (its height maps) and/or
    --relief-mm (a number: no map, so every view is taken to see the whole sample), each slot one
    of the holder's (None without either)."""
    if not (args.relief_mm or args.scene):
        return None
    reliefs, names, shapes = {}, {}, {}
    if args.scene:
        for slot, (name, shape) in relief_shapes_from_scene(load_scene(args.scene), rig).items():
            reliefs[slot], names[slot], shapes[slot] = shape.rms_m, name, shape
    phys = load_physical(physical_beside_or_default(rig))
    if args.relief_mm:
        given = parse_relief_mm(args.relief_mm)
        bad = sorted(set(given) - set(phys.slots))
        if bad:
            raise RigTwinError(f"--relief-mm {args.relief_mm}: slot {bad[0]} is not a holder slot of {phys.source} "
                               f"(its slots: {', '.join(map(str, phys.slots))})")
        reliefs.update(given)
        for slot in given:
            shapes.pop(slot, None)
    return reliefs, names, shapes


def exposure_check(args, rig, plan, out):
    """The bracket against the scene (twin.simulator.exposure.check_scene): OUT/exposure.json, a line."""
    if not (math.isfinite(args.exposure_scale) and 0 < args.exposure_scale <= 1):
        raise RigTwinError(f"--exposure-scale must lie within (0, 1], got {args.exposure_scale}")
    res = check_scene(load_scene(args.scene), rig, plan["configurations"], scale=args.exposure_scale,
                      progress=not args.no_progress and sys.stderr.isatty())
    fileio.write_json(out / "exposure.json", dict(res, scene=str(Path(args.scene).resolve())))
    line = (f"exposure: {len(res['failing_configurations'])} of {res['n_checked']} configurations outside the bracket "
            f"{rig.protocol.exposure_stack_s[0]:g}..{rig.protocol.exposure_stack_s[-1]:g} s "
            f"(clipping: {', '.join(map(str, res['clipping_configurations'])) or 'none'})")
    b = res["suggested_bracket"]
    if b:
        print(f"warning: {line}; suggested --exposures {','.join(f'{x:g}' for x in b['exposures_s'])} "
              f"({b['hours_added']:+.2f} h)", file=sys.stderr)
    else:
        print(line)
