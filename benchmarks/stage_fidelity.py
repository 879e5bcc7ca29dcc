"""What each calibration stage's figure gains from samples per pixel (issue 34, item 3): the
evidence behind the presets' ``stage_spp`` (workflow.validate.PRESETS, STAGE_FIDELITY).

A session has one image scale (the pipeline calibrates the one sensor size it rectifies), so a
stage's fidelity is its samples per pixel. Per scale and spp, with the project's own functions:

* intrinsics: the plan's target views rendered as the twin camera does
  (``twin.simulator.capture.render_unit`` on ``task_base``), then process's calibration
  (``pipeline.intrinsics.calibrate_intrinsics`` with process's arguments): principal-point error
  (full-resolution px) and focal error against ``twin.simulator.render.camera_truth``, the
  reprojection RMS, views used;
* modeling: the plan's modeling stops (the stereo's views of the frame and samples), process's
  frame detection and pose (``pipeline.process._frame_pose`` with the true camera at the scale):
  frames found, rotation (deg) and camera-centre (mm) error against ``poses_truth``;
* seconds of render per view, so the cost of a stage's spp is on the same line;
* ``--heights``: what the modeling stops' spp does to the figures they feed (heights,
  registration, pose of the configurations): a session of the small plan's first
  ``--height-configs`` configurations simulated with ``rigtwin simulate --stage-spp
  modeling=N`` (the rest at the scale's first --spp), processed and evaluated with the user's
  commands, per seed.

Seeds vary the render and sensor noise (task seed). The plan is a small fibonacci one: the
calibration stages do not depend on the pattern.

Run: MUJOCO_GL=osmesa .venv/bin/python benchmarks/stage_fidelity.py [--scales 1/16,1/8]
     [--spp 1,4,16] [--seeds 0,1,2] [--modeling-every 4] [--json out/stage_fidelity.json]
"""
from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from fractions import Fraction
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from frame_reach import detect, pose_error  # noqa: E402
from pipeline.intrinsics import calibrate_intrinsics  # noqa: E402
from pipeline.process import TARGET_MAX_TILT_DEG, _gray_loader  # noqa: E402
from pipeline.process_options import ProcessOptions  # noqa: E402
from twin.planner.physical import load_physical  # noqa: E402
from twin.planner.rig import DEFAULT_RIG, load_rig  # noqa: E402
from twin.session import stage_shots  # noqa: E402
from twin.simulator.camera_settings import scale_text  # noqa: E402
from twin.simulator.capture import render_unit, task_base  # noqa: E402
from twin.simulator.render import camera_truth, choose_variant, poses_truth  # noqa: E402
from twin.simulator.scene import DEFAULT_SCENE, load_scene  # noqa: E402


def make_plan(out: Path) -> dict:
    subprocess.run([sys.executable, "-m", "rigtwin", "plan", "--pattern", "fibonacci", "--n-views", "4",
                    "--n-lights", "4", "--out", str(out), "--no-progress"], cwd=ROOT, check=True,
                   stdout=subprocess.DEVNULL)
    return json.loads((out / "plan.json").read_text())


def render_stage(st, base, staging) -> tuple:
    t0 = time.perf_counter()
    res = render_unit(dict(base, unit=st, q=st["joints"], shots=stage_shots(st), staging=str(staging)))
    return res["files"], time.perf_counter() - t0


def intrinsics_row(stages, base, staging, scene, rig, phys, opts) -> dict:
    files, secs = [], 0.0
    for st in stages:
        f, s = render_stage(st, base, staging)
        files.append(Path(f[0]))
        secs += s
    tg, scale = phys.target, base["scale"]
    row = {"stage": "intrinsics", "views": len(stages), "render_s_per_view": secs / len(stages)}
    try:
        intr = calibrate_intrinsics([_gray_loader(p, opts.demosaic) for p in files], pattern=tuple(tg.pattern),
                                    spacing_m=tg.spacing, scale=scale, diameter_m=tg.diameter,
                                    distance_m=tuple(tg.distance), distortion=opts.distortion,
                                    names=[p.name for p in files], max_tilt_rad=math.radians(TARGET_MAX_TILT_DEG))
    except Exception as e:  # a failed calibration is a result of this fidelity, not a crash of the benchmark
        return dict(row, ok=False, error=" ".join(str(e).split())[:200])
    K, Kt = np.asarray(intr["K"]), np.asarray(camera_truth(scene, rig, scale)["K"])
    return dict(row, ok=True, pp_err_px=math.hypot(K[0, 2] - Kt[0, 2], K[1, 2] - Kt[1, 2]) / scale,
                focal_rel=float(abs(K[0, 0] / Kt[0, 0] - 1)), rms_px=float(intr["rms"]),
                views_used=len(intr["views_used"]))


def modeling_row(stages, base, staging, scene, rig, phys, opts) -> dict:
    ct = camera_truth(scene, rig, base["scale"])
    found, rot, centre, secs = 0, [], [], 0.0
    for st in stages:
        f, s = render_stage(st, base, staging)
        secs += s
        rec, pose = detect(f[0], st["joints"], ct["K"], ct["dist"], rig, phys, opts)
        if pose is not None:
            found += 1
            r, c = pose_error(pose, poses_truth(scene, rig, np.asarray(st["joints"], float)))
            rot.append(r)
            centre.append(c)
    return {"stage": "modeling", "views": len(stages), "found": found, "render_s_per_view": secs / len(stages),
            "rot_err_deg_rms": float(np.sqrt(np.mean(np.square(rot)))) if rot else None,
            "centre_err_mm_rms": float(np.sqrt(np.mean(np.square(centre)))) if centre else None}


def heights_rows(plan_dir: Path, tmp: Path, scale: str, base_spp: int, spps, seeds, n_configs: int) -> list:
    """rigtwin simulate / process / evaluate per (modeling spp, seed): the evaluate figures."""
    rows = []
    for spp in spps:
        for seed in seeds:
            d = tmp / f"h_{spp}_{seed}"
            t0 = time.perf_counter()
            for cmd in (["simulate", "--plan", plan_dir, "--out", d / "s", "--scale", scale, "--spp", base_spp,
                         "--stage-spp", f"modeling={spp}", "--seed", seed, "--configs", n_configs],
                        ["process", d / "s", "--out", d / "b"],
                        ["evaluate", d / "s", d / "b", "--json", d / "e.json"]):
                subprocess.run([sys.executable, "-m", "rigtwin", *map(str, cmd), "--no-progress"], cwd=ROOT, check=True,
                               stdout=subprocess.DEVNULL)
            ev = json.loads((d / "e.json").read_text())
            r = {"stage": "modeling_figures", "scale": scale, "spp": spp, "base_spp": base_spp, "seed": seed,
                 "seconds": time.perf_counter() - t0,
                 **{k: ev.get(k) for k in ("height_rms_texel", "registration_rms_texel", "pose_rot_err_deg",
                                           "pose_trans_err_mm", "reflectance_rel_rms")}}
            rows.append(r)
            print(json.dumps(r), flush=True)
    return rows


def summary(rows) -> list:
    """Per stage, scale and spp: the mean (and spread over seeds) of each figure."""
    keys = {"intrinsics": ("pp_err_px", "focal_rel", "rms_px", "views_used", "render_s_per_view"),
            "modeling": ("found", "rot_err_deg_rms", "centre_err_mm_rms", "render_s_per_view"),
            "modeling_figures": ("height_rms_texel", "registration_rms_texel", "pose_rot_err_deg", "pose_trans_err_mm",
                                 "reflectance_rel_rms", "seconds")}
    out = []
    for (stage, sc, spp) in sorted({(r["stage"], r["scale"], r["spp"]) for r in rows}):
        rs = [r for r in rows if (r["stage"], r["scale"], r["spp"]) == (stage, sc, spp)]
        s = {"stage": stage, "scale": sc, "spp": spp, "seeds": len(rs),
             "failed": sum(1 for r in rs if r.get("ok") is False)}
        for k in keys[stage]:
            v = [r[k] for r in rs if r.get(k) is not None]
            if v:
                s[k] = {"mean": float(np.mean(v)), "min": float(np.min(v)), "max": float(np.max(v))}
        out.append(s)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scales", default="1/16,1/8")
    ap.add_argument("--spp", default="1,4,16")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--stages", default="intrinsics,modeling", help="comma-separated; '' for none")
    ap.add_argument("--modeling-every", type=int, default=4, help="every Nth modeling stop (default 4)")
    ap.add_argument("--heights", action="store_true", help="also the figures the modeling stops feed (slower)")
    ap.add_argument("--height-configs", type=int, default=8)
    ap.add_argument("--json", default="out/stage_fidelity.json")
    a = ap.parse_args(argv)
    rig, phys, scene = load_rig(DEFAULT_RIG), load_physical(), load_scene(str(DEFAULT_SCENE))
    opts = ProcessOptions()
    variant = choose_variant(None)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        plan = make_plan(Path(tmp) / "plan")
        stages = {k: [st for st in plan["calibration_stages"] if st["kind"] == k] for k in a.stages.split(",") if k}
        if "modeling" in stages:
            stages["modeling"] = stages["modeling"][::a.modeling_every]
        fn = {"intrinsics": intrinsics_row, "modeling": modeling_row}
        stages = {k: v for k, v in stages.items() if k in fn}
        for sc in a.scales.split(","):
            scale = float(Fraction(sc))
            for spp in (int(x) for x in a.spp.split(",")):
                for seed in (int(x) for x in a.seeds.split(",")):
                    base = task_base(DEFAULT_RIG, DEFAULT_SCENE, scale=scale, spp=spp, seed=seed, variant=variant,
                                     iso=100.0)
                    for kind, sts in stages.items():
                        r = fn[kind](sts, base, Path(tmp) / "staging", scene, rig, phys, opts)
                        r.update(scale=scale_text(scale), spp=spp, seed=seed)
                        rows.append(r)
                        print(json.dumps(r), flush=True)
        if a.heights:
            spps = [int(x) for x in a.spp.split(",")]
            for sc in a.scales.split(","):
                rows += heights_rows(Path(tmp) / "plan", Path(tmp), sc, spps[0], spps,
                                     [int(x) for x in a.seeds.split(",")], a.height_configs)
    res = {"command": " ".join(sys.argv), "variant": variant, "rows": rows, "summary": summary(rows)}
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(res, indent=1))
    for s in res["summary"]:
        figs = ", ".join(f"{k} {v['mean']:.4g} [{v['min']:.4g}, {v['max']:.4g}]" for k, v in s.items() if isinstance(v, dict))
        print(f"{s['stage']:10s} {s['scale']:5s} {s['spp']:3d} spp ({s['seeds']} seeds, {s['failed']} failed): {figs}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
