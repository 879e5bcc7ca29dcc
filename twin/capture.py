"""Synthetic captures: the rig's raw photos of a scene along a plan, the ground truth beside them.

Per configuration (thesis 3.1.2) the radiance is rendered once per lighting state and the sensor
model makes every shot of that state from it with its own noise: one modeling-light shot, the
primary-light exposure stack, optionally a dark stack. Calibration sets: the circles target in
its handheld views (ceiling light), the ColorChecker and the Spectralon under the primary light,
and the modeling-light views of the hemisphere for the heightfield.

Work is split into independent tasks (one per configuration or calibration view), plain dicts
that a ``dask.distributed`` scheduler can ship; each task derives its random streams from
(seed, task key) alone, so the files do not depend on the order or the place tasks run.

Layout of CAPTURE_DIR:
  raw/c{id:04d}_{modeling|primary|dark}[_{k}].dng (+ .json sidecars)
  calib/{intrinsics,colorchecker,spectralon,modeling}/*.dng (+ .json)
  truth/camera.json (K, dist, image_size), truth/configurations.json (poses, frame targets),
  truth/height_s{i}.npy (texel-spacing units), truth/reflectance/c{id:04d}.npz (s{i}: (n, n, 3)),
  truth/target_poses.json, truth/calibration.json
  capture.json (scene hash, seed, variant, scale, spp, timings)
"""
from __future__ import annotations

import hashlib
import json
import math
import time
from pathlib import Path

import numpy as np

from twin import fileio
from twin.errors import RigTwinError

_KIND_CODE = {"modeling": 1, "primary": 2, "dark": 3, "intrinsics": 4, "colorchecker": 5, "spectralon": 6,
              "calib_modeling": 7}
# primary light at 87 deg elevation for the reference shots (thesis 3.2: cos 3 deg), camera at
# 60 deg on the other side: joint vector (camera_rail, camera_incl, light_rail, light_incl), deg
REFERENCE_Q_DEG = (0.0, 60.0, 180.0, 87.0)
_CACHE = {}
# rays per texel side for the true reflectance (twin.render.true_reflectance): the texel's mean,
# not its centre; 4 x 4 brings a glossy sample's truth within 0.3 % of the renders' mean
TRUTH_SUPERSAMPLE = 4


def _rng(seed, kind, key) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), _KIND_CODE[kind], int(key)]))


def _render_seed(seed, kind, key) -> int:
    return int(np.random.SeedSequence([int(seed), _KIND_CODE[kind], int(key), 99]).generate_state(1)[0] & 0x7FFFFFFF)


def _context(rig_path, scene_path, scale, iso):
    """Rig, scene and sensor, loaded once per process (dask workers load their own)."""
    key = (str(rig_path), str(scene_path), scale, iso)
    if key not in _CACHE:
        from twin.rig import load_rig
        from twin.scene import load_scene
        from twin.sensor import SensorModel

        rig = load_rig(rig_path)
        _CACHE[key] = (rig, load_scene(scene_path), SensorModel.from_rig(rig, iso=iso, scale=scale))
    return _CACHE[key]


def parse_configs(spec, n_total):
    """Subset of plan positions: None (all), 'N' (the first N), 'a:b' (a slice) or 'i,j,k' (plan ids)."""
    if spec is None:
        return list(range(n_total)), None
    spec = str(spec).strip()
    try:
        if ":" in spec:
            a, b = (int(x) if x else None for x in spec.split(":", 1))
            return list(range(n_total))[slice(a, b)], None
        if "," in spec:
            return None, [int(x) for x in spec.split(",") if x.strip()]
        n = int(spec)
    except ValueError:
        raise RigTwinError(f"--configs: expected N, a:b or a list of ids, got {spec!r}") from None
    if n < 1:
        raise RigTwinError(f"--configs: expected a positive count, got {n}")
    return list(range(min(n, n_total))), None


def run_task(task) -> dict:
    """Render one task's lighting states and write its shots; returns what it wrote and timings."""
    from twin.dng import write_dng
    from twin.render import poses_truth, render_radiance

    rig, scene, sensor = _context(task["rig"], task["scene"], task["scale"], task["iso"])
    out = Path(task["out"])
    q = None if task.get("q") is None else np.asarray(task["q"], float)
    timings = {"render_s": 0.0, "sensor_s": 0.0}
    files = []
    for state in task["states"]:  # {kind, lighting, subject, exposures, target_view, name}
        t0 = time.perf_counter()
        radiance = render_radiance(scene, rig, q, lighting=state["lighting"], scale=task["scale"], spp=task["spp"],
                                   seed=_render_seed(task["seed"], state["kind"], task["key"]),
                                   variant=task["variant"], subject=state.get("subject", "samples"),
                                   target_view=state.get("target_view", 0))
        t1 = time.perf_counter()
        rng = _rng(task["seed"], state["kind"], task["key"])
        shots = sensor.shoot_stack(radiance, state["exposures"], task["iso"], rng)
        meta = {"configuration_id": task.get("id"), "light": state["lighting"], "subject": state.get("subject", "samples"),
                "kind": state["kind"], "joints": None if q is None else q.tolist()}
        if q is not None:
            meta["true_pose"] = poses_truth(scene, rig, q)
        for k, (cfa, t_exp) in enumerate(zip(shots, state["exposures"])):
            name = state["name"] if len(shots) == 1 else f"{state['name']}_{k}"
            path = out / f"{name}.dng"
            write_dng(path, cfa, sensor, exposure_s=float(t_exp), iso=task["iso"], meta=dict(meta, shot=k))
            files.append(str(path.relative_to(task["root"])))
        timings["render_s"] += t1 - t0
        timings["sensor_s"] += time.perf_counter() - t1
    return {"key": task["key"], "files": files, **timings}


def _truth(rig, scene, scale, configs, out, progress, supersample=TRUTH_SUPERSAMPLE):
    from twin.render import camera_truth, frame_target_truth, poses_truth, true_heightfield, true_reflectance

    truth = out / "truth"
    fileio.write_json(truth / "camera.json", camera_truth(scene, rig, scale))
    for i in range(len(scene.samples)):
        with fileio.atomic_path(truth / f"height_s{i}.npy") as tmp:
            np.save(tmp, true_heightfield(scene, rig, i).astype(np.float32))
    records = []
    for c in progress(configs, "truth"):
        q = np.asarray(c["joints"], float)
        records.append({"id": c["id"], "joints": q.tolist(), "view_dir": c["view_dir"], "light_dir": c["light_dir"],
                        "poses": poses_truth(scene, rig, q), "frame_targets": frame_target_truth(scene, rig, q, scale)})
        refl = {f"s{i}": true_reflectance(scene, rig, q, sample=i, supersample=supersample).astype(np.float32)
                for i in range(len(scene.samples))}
        with fileio.atomic_path(truth / "reflectance" / f"c{c['id']:04d}.npz") as tmp:
            with open(tmp, "wb") as f:
                np.savez_compressed(f, **refl)
    fileio.write_json(truth / "configurations.json", records)


def modeling_view_joints(rig, n):
    """Joint vectors of the heightfield's modeling-light views: the n highest of 2n Fibonacci
    points (the camera on its own side), the light parked at home."""
    from twin.kinematics import arm_solutions
    from twin.sampling import fibonacci_hemisphere

    out = []
    for d in fibonacci_hemisphere(2 * n)[:n]:
        sol = arm_solutions(d, rig.lower[0], rig.upper[0], rig.lower[1], rig.upper[1])
        sol = sol[sol[:, 2] == 0] if np.any(sol[:, 2] == 0) else sol
        q = np.concatenate([sol[np.argmin(np.abs(sol[:, 0] - rig.home[0])), :2], rig.home[2:]])
        out.append(q)
    return out


def configuration_states(rig, config_id):
    """Lighting states of one configuration (thesis 3.1.2): modeling shot, primary stack, dark stack."""
    p = rig.protocol
    states = [{"kind": "modeling", "lighting": "ceiling", "exposures": [p.modeling_exposure_s],
               "name": f"c{config_id:04d}_modeling"},
              {"kind": "primary", "lighting": "led", "exposures": list(p.exposure_stack_s),
               "name": f"c{config_id:04d}_primary"}]
    if p.dark_stack:
        states.append({"kind": "dark", "lighting": "dark", "exposures": list(p.exposure_stack_s),
                       "name": f"c{config_id:04d}_dark"})
    return states


def task_base(rig_path, scene_path, out, *, scale, spp, seed, variant, iso):
    """The fields every render task shares (plain values: tasks travel to dask workers)."""
    return {"rig": str(rig_path), "scene": str(scene_path), "scale": scale, "spp": spp, "seed": seed,
            "variant": variant, "iso": iso, "root": str(out)}


def simulate(scene_path, plan_dir, out_dir, *, rig_path=None, scale=0.125, spp=16, configs=None, seed=0,
             variant=None, iso=100.0, calibration=True, modeling_views=None, scheduler=None, progress=True,
             render_configurations=True, truth_supersample=TRUTH_SUPERSAMPLE) -> dict:
    """Render the plan's configurations (and the calibration sets) into CAPTURE_DIR; returns capture.json.
    ``render_configurations=False`` writes the calibration sets and the configurations' truth
    only (their photos then come from `rigtwin run --camera twin`, which writes the same bytes)."""
    from tqdm import tqdm

    from twin.render import choose_variant
    from twin.scene import target_poses

    t_start = time.perf_counter()
    plan_dir, out = Path(plan_dir), Path(out_dir)
    try:
        plan = json.loads((plan_dir / "plan.json").read_text())
        cfgs = plan["configurations"]
    except (OSError, json.JSONDecodeError, KeyError) as e:
        raise RigTwinError(f"{plan_dir / 'plan.json'}: not a readable plan ({e})") from None
    if rig_path is None:
        try:
            rig_path = json.loads((plan_dir / "plan_details.json").read_text())["rig_path"]
        except (OSError, json.JSONDecodeError, KeyError):
            from twin.rig import DEFAULT_RIG

            rig_path = DEFAULT_RIG
    rig, scene, sensor = _context(rig_path, scene_path, scale, iso)
    if rig.sha256 != plan.get("rig_sha256"):
        raise RigTwinError(f"{plan_dir / 'plan.json'}: planned for another rig (sha256 {plan.get('rig_sha256', '?')[:12]}, "
                           f"{rig_path} is {rig.sha256[:12]})")
    positions, ids = parse_configs(configs, len(cfgs))
    if ids is not None:
        by_id = {c["id"]: c for c in cfgs}
        missing = [i for i in ids if i not in by_id]
        if missing:
            raise RigTwinError(f"--configs: ids {missing} are not in the plan")
        chosen = [by_id[i] for i in ids]
    else:
        chosen = [cfgs[p] for p in positions]
    variant = choose_variant(variant)
    p = rig.protocol
    base = task_base(rig_path, scene_path, out, scale=scale, spp=spp, seed=seed, variant=variant, iso=iso)
    tasks = []
    for c in chosen if render_configurations else []:
        states = configuration_states(rig, c["id"])
        tasks.append(dict(base, key=c["id"], id=c["id"], q=c["joints"], out=str(out / "raw"), states=states))
    if calibration:
        ref_q = np.radians(REFERENCE_Q_DEG).tolist()
        calib = out / "calib"
        for v in range(scene.target.views):
            tasks.append(dict(base, key=100000 + v, id=None, q=None, out=str(calib / "intrinsics"), states=[
                {"kind": "intrinsics", "lighting": "ceiling", "subject": "target", "target_view": v,
                 "exposures": [p.modeling_exposure_s], "name": f"t{v:02d}"}]))
        for subject in ("colorchecker", "spectralon"):
            tasks.append(dict(base, key=200000 + _KIND_CODE[subject], id=None, q=ref_q, out=str(calib / subject), states=[
                {"kind": subject, "lighting": "led", "subject": subject, "exposures": list(p.exposure_stack_s),
                 "name": subject}]))
        n_mod = p.calibration.modeling_views if modeling_views is None else modeling_views
        for k, q in enumerate(modeling_view_joints(rig, n_mod) if n_mod else []):
            tasks.append(dict(base, key=300000 + k, id=None, q=q.tolist(), out=str(calib / "modeling"), states=[
                {"kind": "calib_modeling", "lighting": "ceiling", "exposures": [p.modeling_exposure_s],
                 "name": f"m{k:02d}"}]))

    def bar(it, desc):
        return tqdm(it, desc=desc, unit="task", disable=not progress, leave=False)

    t0 = time.perf_counter()
    results = []
    if scheduler:
        from dask.distributed import Client, as_completed

        with Client(scheduler) as client:
            futures = client.map(run_task, tasks, pure=False)
            for fut in bar(as_completed(futures), "render (dask)"):
                results.append(fut.result())
    else:
        results = [run_task(t) for t in bar(tasks, "render")]
    t_render = time.perf_counter() - t0

    t0 = time.perf_counter()
    _truth(rig, scene, scale, chosen, out, bar, truth_supersample)
    if calibration:
        fileio.write_json(out / "truth" / "target_poses.json", np.asarray(target_poses(scene, rig)).tolist())
        fileio.write_json(out / "truth" / "calibration.json", {
            "reference_joints": np.radians(REFERENCE_Q_DEG).tolist(),
            "modeling_joints": [t["q"] for t in tasks if t["states"][0]["kind"] == "calib_modeling"]})
    t_truth = time.perf_counter() - t0

    scene_hash = scene.sha256
    results.sort(key=lambda r: r["key"])
    files = sorted(f for r in results for f in r["files"])
    digest = hashlib.sha256()
    for f in files:
        digest.update((out / f).read_bytes())
    capture = {
        "scene": str(scene_path), "scene_sha256": scene_hash, "plan": str(plan_dir.resolve()),
        "rig": str(rig_path), "rig_sha256": rig.sha256, "seed": seed, "variant": variant, "scale": scale,
        "spp": spp, "iso": iso, "truth_supersample": truth_supersample, "image_size": [sensor.width_px, sensor.height_px],
        "n_configurations": len(chosen), "configuration_ids": [c["id"] for c in chosen],
        "configurations_rendered": bool(render_configurations),
        "n_shots": len(files), "shots_sha256": digest.hexdigest(),
        "timings": {"render_and_sensor_s": t_render, "render_s": sum(r["render_s"] for r in results),
                    "sensor_and_write_s": sum(r["sensor_s"] for r in results), "truth_s": t_truth,
                    "total_s": time.perf_counter() - t_start,
                    "per_task_s": {str(r["key"]): r["render_s"] + r["sensor_s"] for r in results}},
        "scheduler": scheduler or "local",
    }
    fileio.write_json(out / "capture.json", capture)
    return capture


def check_spp_scale(scale, spp):
    if not (isinstance(spp, int) and spp >= 1):
        raise RigTwinError(f"--spp must be a positive integer, got {spp}")
    if not (math.isfinite(scale) and 0 < scale <= 1):
        raise RigTwinError(f"--scale must lie within (0, 1], got {scale}")
