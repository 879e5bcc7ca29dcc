"""Synthetic captures: the rig's raw photos of a scene along a plan, the ground truth beside them.

A session's units are the plan's calibration stages (twin.planner.calibration_plan) and its
configurations (thesis 3.1.2). Per unit the radiance is rendered once per light of its shots
and the sensor model makes every shot of that light from it with its own noise. ``render_unit``
writes a unit's DNGs under temporary names into a staging folder (no sidecar); the caller
places them in the session (twin.session.place_shot writes the sidecar, renames, and returns
the journal's shot entry). ``rigtwin simulate`` renders every unit (dask tasks: plain dicts,
random streams from (seed, unit) alone, so the files do not depend on the order or place
tasks run) and writes the session with its journal; ``rigtwin run --camera twin`` calls
``render_unit`` from the executor, unit by unit: the same bytes.

Truth (SESSION_DIR/truth/, never read by the pipeline):
  camera.json (K, dist, image_size at the scale), height_s{i}.npy (texel-spacing units, i the
  sample's index in the physical description's holder slots), configurations/c{id:04d}.json
  (poses, frame targets, directions), reflectance/c{id:04d}.npz (s{i}: (n, n, 3)),
  target_views/t{k:02d}.json (camera-from-board pose), twin.json (scene hash, seed, scale, spp),
  exposure/c{id:04d}.json (per sample: clipped and noisy shares of the bracket, twin.simulator.exposure)
"""
from __future__ import annotations

import datetime
import functools
import json
import shutil
import time
from pathlib import Path

import numpy as np

from twin import fileio
from twin.cluster import connect
from twin.errors import RigTwinError
from twin.journal import JOURNAL, Journal, new_session_record, unit_record
from twin.planner.physical import load_physical
from twin.planner.rig import DEFAULT_RIG, load_rig
from twin.simulator import imperfections as imp
from twin.simulator.camera_settings import DEFAULTS, TwinCameraSettings, spp_of_kind
from twin.simulator.exposure import coverage_of_radiance, sample_masks
from twin.simulator.scene import load_scene
from twin.simulator.sensor import COLOUR_CHAINS, SensorModel
from twin.session import (PLAN_COPY, SESSION, SessionError, check_plan_joints, configuration_shots, place_shot,
                          shot_sidecar, shot_stem, stage_shots)
from twin.simulator.render import (camera_truth, choose_variant, frame_target_truth, poses_truth, render_radiance,
                                   true_heightfield, true_reflectance)
from twin.simulator.scene import target_pose

_KIND_CODE = {"modeling": 1, "primary": 2, "dark": 3, "intrinsics": 4, "colorchecker": 5, "spectralon": 6,
              "calib_modeling": 7, "photon_transfer": 8, "drift_reference": 9}
_LIGHTING = {"ceiling": "ceiling", "led": "led", "off": "dark"}
_SUBJECT = {"intrinsics": "target", "colorchecker": "colorchecker", "spectralon": "spectralon",
            "photon_transfer": "spectralon", "modeling": "samples", "drift_reference": "spectralon"}
_CACHE = {}


def _rng(seed, kind, key) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), _KIND_CODE[kind], int(key)]))


def _render_seed(seed, kind, key) -> int:
    return int(np.random.SeedSequence([int(seed), _KIND_CODE[kind], int(key), 99]).generate_state(1)[0] & 0x7FFFFFFF)


def cached_context(rig_path, scene_path, scale, iso):
    """Rig, scene and sensor, loaded once per process (dask workers load their own)."""
    key = (str(rig_path), str(scene_path), scale, iso)
    if key not in _CACHE:
        rig, scene = load_rig(rig_path), load_scene(scene_path)
        # the sensor takes what the scene's colour chain renders (Rec.709 radiance or camera RGB)
        _CACHE[key] = (rig, scene, SensorModel.from_rig(rig, iso=iso, scale=scale, primaries=COLOUR_CHAINS[scene.colour]))
    return _CACHE[key]


def parse_configs(spec, n_total):
    """Subset of plan positions: None (all), 'N' (the first N), 'a:b' (a slice) or 'i,j,k' (plan ids)."""
    if spec is None:
        return list(range(n_total)), None
    spec = str(spec).strip()
    try:
        if ":" in spec:
            a, b = (int(x) if x else None for x in spec.split(":", 1))
            positions = list(range(n_total))[slice(a, b)]
            if any(x is not None and x > n_total for x in (a, b)):
                raise RigTwinError(f"--configs {spec}: the plan has only {n_total} configurations")
            if not positions:
                raise RigTwinError(f"--configs {spec}: selects no configuration (the plan has {n_total})")
            return positions, None
        if "," in spec:
            return None, [int(x) for x in spec.split(",") if x.strip()]
        n = int(spec)
    except ValueError:
        raise RigTwinError(f"--configs: expected N, a:b or a list of ids, got {spec!r}") from None
    if n < 1:
        raise RigTwinError(f"--configs: expected a positive count, got {n}")
    if n > n_total:
        raise RigTwinError(f"--configs {n}: the plan has only {n_total} configurations")
    return list(range(n)), None


def unit_key(unit) -> tuple:
    """(kind code name, integer key) of a unit: a configuration id or a calibration stage."""
    if isinstance(unit, int):
        return "primary", unit
    kind = unit["kind"]
    k = int(unit["id"].rsplit("_", 1)[1]) if unit["id"][-1].isdigit() else 0
    return ("calib_modeling" if kind == "modeling" else kind), {"intrinsics": 100000, "colorchecker": 200005,
                                                              "spectralon": 200006, "photon_transfer": 200008,
                                                              "modeling": 300000, "drift_reference": 400000}[kind] + k


def render_unit(task) -> dict:
    """Render one unit's shots (task: task_base fields + unit, q, shots, staging) into the staging
    folder as DNGs without sidecars; returns {key, files (in shot order), render_s, sensor_s}."""
    # lazy: twin.simulator.dng loads rawpy; truth_records' readers (evaluate, render_check) import capture without it
    from twin.simulator.dng import write_dng

    rig, scene, sensor = cached_context(task["rig"], task["scene"], task["scale"], task["iso"])
    unit, shots = task["unit"], task["shots"]
    code, key = unit_key(unit)
    q = np.asarray(task["q"], float)
    stage_kind = None if isinstance(unit, int) else unit["kind"]
    subject = "samples" if stage_kind is None else _SUBJECT[stage_kind]
    spp = unit_spp(task)
    state = _imperfect_state(task, rig, scene, code, key, q)
    if state is not None:  # the real rig's errors (twin.simulator.imperfections); the truth keeps the ideal scene
        q = state["q_render"]
        if subject == "samples":
            scene = imp.crept_scene(scene, state["sink"])
    stray = None
    if state is not None and scene.imperfections.stray is not None:
        # the room's stray light rendered alone (lighting 'dark': its emitter only) and added to
        # every shot: in one render with the light, Mitsuba's emitter sampling would spend half
        # the samples on it (4 spp: the circles board's grid no longer found)
        stray = render_radiance(scene, rig, q, lighting="dark", scale=task["scale"], spp=spp,
                                seed=_render_seed(task["seed"], "dark", key + 7919), variant=task["variant"],
                                subject=subject, target_view=unit.get("target_view", 0) if stage_kind else 0)
        scene = _without_stray(scene)
    staging = Path(task["staging"])
    staging.mkdir(parents=True, exist_ok=True)
    timings = {"render_s": 0.0, "sensor_s": 0.0}
    exposure = None
    files = [None] * len(shots)
    lights = list(dict.fromkeys(s["light"] for s in shots))  # in shooting order
    for light in lights:
        idx = [k for k, s in enumerate(shots) if s["light"] == light]
        # the random streams of the configurations' states keep their kinds (modeling, primary, dark)
        kind = {"ceiling": "modeling", "led": "primary", "off": "dark"}[light] if stage_kind is None else code
        t0 = time.perf_counter()
        radiance = render_radiance(scene, rig, q, lighting=_LIGHTING[light], scale=task["scale"], spp=spp,
                                   seed=_render_seed(task["seed"], kind, key + (0 if stage_kind is None else
                                                                                   lights.index(light))),
                                   variant=task["variant"], subject=subject,
                                   target_view=unit.get("target_view", 0) if stage_kind else 0)
        if state is not None and light == "led":  # LED warm-up and drift, veiling glare
            radiance = (radiance * state["led_gain"] + state["veil_rgb"]).astype(np.float32)
        if stray is not None:
            radiance = radiance + stray
        t1 = time.perf_counter()
        rng = _rng(task["seed"], kind, key + (0 if stage_kind is None else 1000 * lights.index(light)))
        if stage_kind is None and light == "led":  # the exposure check, from the radiance before noise
            exposure = coverage_of_radiance(radiance, sample_masks(scene, rig, q, task["scale"]), sensor,
                                            [shots[k]["exposure_s"] for k in idx], [s.name for s in scene.samples],
                                            task["iso"])
        cfas = sensor.shoot_stack(radiance, [shots[k]["exposure_s"] for k in idx], task["iso"], rng)
        for k, cfa in zip(idx, cfas):
            files[k] = str(write_dng(staging / f"{code}_{key}_{k}.dng", cfa, sensor, exposure_s=shots[k]["exposure_s"],
                                     iso=task["iso"], sidecar=False))
        timings["render_s"] += t1 - t0
        timings["sensor_s"] += time.perf_counter() - t1
    out = {"key": [code, key], "files": files, "exposure": exposure, **timings}
    if state is not None:
        out["imperfections"] = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in state.items()}
    return out


_NO_STRAY: dict = {}


def _without_stray(scene):
    """The scene with its stray light off, one object per scene (the Mitsuba build cache keys on it)."""
    from dataclasses import replace

    k = (id(scene), scene.sha256)
    if k not in _NO_STRAY:
        _NO_STRAY.clear()  # one at a time: a crept scene is new at every unit
        _NO_STRAY[k] = (scene, replace(scene, stray_radiance=0.0, sha256=scene.sha256 + ":nostray"))
    return _NO_STRAY[k][1]


def _imperfect_state(task, rig, scene, code, key, q):
    """The unit's imperfections (twin.simulator.imperfections.unit_state at the task's session
    time ``t_s``; the servos' report ``q_reached`` when a run gives it), None for the ideal twin."""
    if not imp.of(scene).any():
        return None
    return imp.unit_state(scene, rig, q, float(task.get("t_s") or 0.0), imp.unit_rng(task["seed"], _KIND_CODE[code], key),
                          q_reached=task.get("q_reached"))


def task_base(rig_path, scene_path, *, scale, spp, seed, variant, iso, stage_spp=()):
    """The fields every render task shares (plain values: tasks travel to dask workers);
    ``stage_spp``: TwinCameraSettings.stage_spp (the spp of some kinds of unit)."""
    return {"rig": str(rig_path), "scene": str(scene_path), "scale": scale, "spp": spp, "seed": seed,
            "variant": variant, "iso": iso, "stage_spp": dict(stage_spp)}


def unit_spp(task) -> int:
    """Samples per pixel of the task's unit: its kind's in the task's stage_spp, else spp."""
    u = task["unit"]
    return spp_of_kind(task.get("stage_spp"), task["spp"], None if isinstance(u, int) else u["kind"])


# ---------------------------------------------------------------------------------------------
# truth


class TruthWriter:
    """SESSION_DIR/truth/ of a twin session (module docstring): written as units are shot."""

    def __init__(self, rig, scene, scale, out, supersample=DEFAULTS.truth_supersample, meta=None):
        self.rig, self.scene, self.scale, self.supersample = rig, scene, scale, supersample
        self.dir = Path(out) / "truth"
        self.index = truth_index(scene)
        fileio.write_json(self.dir / "camera.json", camera_truth(scene, rig, scale))
        for k, i in self.index.items():
            with fileio.atomic_path(self.dir / f"height_s{i}.npy") as tmp:
                np.save(tmp, true_heightfield(scene, rig, k).astype(np.float32))
        fileio.write_json(self.dir / "twin.json", dict(meta or {}, scene=str(scene.source), scene_sha256=scene.sha256,
                                                       scale=scale, truth_supersample=supersample))

    def unit(self, unit, q, config=None, exposure=None, q_true=None):
        """Truth of one shot unit: a configuration's poses and reflectance (and its exposure
        coverage, twin.simulator.exposure, when given), a target view's pose. q_true: where the
        imperfect rig really stood (twin.simulator.imperfections: stop error and sag): the poses
        and frame targets are there; the reflectance is at the directions the BTF claims."""
        q = np.asarray(q, float)
        if isinstance(unit, int):
            qt = q if q_true is None else np.asarray(q_true, float)
            rec = {"id": unit, "joints": q.tolist(), "view_dir": config["view_dir"], "light_dir": config["light_dir"],
                   "poses": poses_truth(self.scene, self.rig, qt),
                   "frame_targets": frame_target_truth(self.scene, self.rig, qt, self.scale)}
            if q_true is not None:
                rec["joints_true"] = qt.tolist()
            # the view where the camera really was (process measures it: the frame's pose), the
            # light where it was commanded (process takes the joints: the LED is never measured)
            q_refl = q if q_true is None else np.concatenate([qt[:2], q[2:]])
            refl = {f"s{i}": true_reflectance(self.scene, self.rig, q_refl, sample=k, supersample=self.supersample)
                    .astype(np.float32) for k, i in self.index.items()}
            with fileio.atomic_path(self.dir / "reflectance" / f"c{unit:04d}.npz") as tmp:
                with open(tmp, "wb") as f:
                    np.savez_compressed(f, **refl)
            fileio.write_json(self.dir / "configurations" / f"c{unit:04d}.json", rec)
            if exposure is not None:
                fileio.write_json(self.dir / "exposure" / f"c{unit:04d}.json", exposure)
        elif unit["kind"] == "intrinsics":
            k = int(unit["id"].rsplit("_", 1)[1])
            fileio.write_json(self.dir / "target_views" / f"t{k:02d}.json",
                              {"camera_from_board": target_pose(self.scene, self.rig, unit["target_view"]).tolist()})


def truth_index(scene) -> dict:
    """{scene sample index k: truth index i}: i is the sample's window in the pipeline's grid (its
    slot's place among the physical holder's slots; the scene's slots without one), the ``s{i}``
    of truth/height_s{i}.npy and of the reflectance files."""
    phys = load_physical(scene.physical) if scene.physical else None
    slots = list(phys.slots) if phys else [s.slot for s in scene.samples]
    return {k: slots.index(s.slot) for k, s in enumerate(scene.samples)}


def truth_records(truth_dir) -> list:
    """The configurations' truth records of a twin session (truth/configurations/*.json), by id."""
    d = Path(truth_dir) / "configurations"
    if not d.is_dir():
        raise RigTwinError(f"{truth_dir}: no configurations/ (is it a twin session's truth folder?)")
    return [json.loads(p.read_text()) for p in sorted(d.glob("c*.json"))]


# ---------------------------------------------------------------------------------------------
# rigtwin simulate


def session_units(plan, chosen, calibration=True) -> list:
    """(unit, q, shots, config) in shooting order: the calibration stages, then the configurations."""
    out, refs = [], []
    if calibration:
        for st in plan.get("calibration_stages", []):
            if st.get("after_configuration") is not None:  # a reference stop between configurations
                refs.append(st)
                continue
            out.append((st, st["joints"], stage_shots(st), None))
    if not refs:
        return out + [(c["id"], c["joints"], None, c) for c in chosen]
    # each stop after the last chosen configuration at or before its place in the plan
    pos = {c["id"]: k for k, c in enumerate(plan["configurations"])}
    chosen_pos = [pos[c["id"]] for c in chosen]
    slot = {}
    for st in refs:
        p = pos.get(st["after_configuration"], -1)
        slot.setdefault(max([k for k, cp in enumerate(chosen_pos) if cp <= p], default=-1), []).append(st)
    out += [(st, st["joints"], stage_shots(st), None) for st in slot.get(-1, [])]
    for k, c in enumerate(chosen):
        out.append((c["id"], c["joints"], None, c))
        out += [(st, st["joints"], stage_shots(st), None) for st in slot.get(k, [])]
    return out


SIMULATE_BACKEND = "twin (rigtwin simulate)"  # session.json's runs[*].backend of a simulate
# what an unfinished simulate's session holds (twin.session's layout), removed when it is replaced
REPLACED_LAYOUT = ("session.json", "journal.jsonl", "plan.json", "run.json", "raw", "calib", "truth", ".staging")


class SimulateInterrupted(KeyboardInterrupt):
    """Ctrl-C during simulate: the session is marked unfinished; a rerun replaces it."""


def unfinished_simulate(out) -> bool:
    """Whether SESSION_DIR holds a session of `rigtwin simulate` that did not finish (a run entry
    with a status other than completed: interrupted, failed, crashed, or running when killed).
    simulate does not resume: it renders every unit before writing the journal; a rerun into the
    same folder replaces such a session (a session of `rigtwin run`, or a finished one, never)."""
    try:
        runs = json.loads((Path(out) / "session.json").read_text()).get("runs") or []
    except (OSError, ValueError, AttributeError):
        return False
    return (bool(runs) and all(isinstance(r, dict) and r.get("backend") == SIMULATE_BACKEND for r in runs)
            and runs[-1].get("status", "completed") != "completed")


def _close_simulate_run(out, status: str, why: str):
    """Mark the running simulate entry of SESSION_DIR/session.json (if written) with its status;
    best effort: on a full disk this write may fail too (the entry then stays `running`, which
    a rerun also replaces)."""
    path = Path(out) / "session.json"
    try:
        session = json.loads(path.read_text())
        entry = session["runs"][-1]
        if entry.get("backend") != SIMULATE_BACKEND or entry.get("status") != "running":
            return
        entry.update(status=status, ended_utc=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                     faults=[why])
        fileio.write_json(path, session)
    except (OSError, ValueError, KeyError, IndexError, TypeError, AttributeError):
        pass


def _closes_session(fn):
    """simulate's ending: Ctrl-C -> SimulateInterrupted, a write that fails (a full disk) ->
    one line naming the file (RigTwinError), a bug re-raised; each marks the session unfinished
    (unfinished_simulate), so that rerunning the same command replaces it."""
    @functools.wraps(fn)
    def wrapper(scene_path, plan_dir, out_dir, *a, **kw):
        rerun = f"rerun rigtwin simulate with the same --out {out_dir} (it replaces the unfinished session)"
        try:
            return fn(scene_path, plan_dir, out_dir, *a, **kw)
        except KeyboardInterrupt:
            _close_simulate_run(out_dir, "interrupted", "interrupted")
            raise SimulateInterrupted(f"the session in {out_dir} is unfinished; {rerun}") from None
        except OSError as e:
            what = f"{e.filename}: " if e.filename else f"writing the session in {out_dir}: "
            why = f"{what}{e.strerror or e}"
            _close_simulate_run(out_dir, "failed", why)
            raise RigTwinError(f"{why}; free the space (or fix the folder) and {rerun}") from None
        except RigTwinError:
            raise
        except BaseException as e:
            _close_simulate_run(out_dir, "crashed", f"{type(e).__name__}: {e}")
            raise
    return wrapper


@_closes_session
def simulate(scene_path, plan_dir, out_dir, *, rig_path=None, camera: TwinCameraSettings = DEFAULTS, configs=None,
             iso=100.0, calibration=True, scheduler=None, progress=True) -> dict:
    """Render the plan's calibration stages and configurations into SESSION_DIR (twin.session
    layout, journal included) with the truth beside it, the twin camera's ``camera`` settings
    (scale, spp, truth supersampling, seed, variant); returns the twin's record (twin.json).
    SESSION_DIR must not hold a session, except an unfinished one of simulate, which is
    replaced (unfinished_simulate); the session's run entry says `running` until the journal is
    complete, then `completed` (else interrupted, failed or crashed: _closes_session)."""
    from tqdm import tqdm

    t_start = time.perf_counter()
    camera = TwinCameraSettings.from_dict(camera)
    scale, spp, seed, truth_supersample = camera.scale, camera.spp, camera.seed, camera.truth_supersample
    plan_dir, out = Path(plan_dir), Path(out_dir)
    try:
        plan_bytes = (plan_dir / "plan.json").read_bytes()
        plan = json.loads(plan_bytes)
        cfgs = plan["configurations"]
    except (OSError, json.JSONDecodeError, KeyError) as e:
        raise RigTwinError(f"{plan_dir / 'plan.json'}: not a readable plan ({e})") from None
    check_plan_joints(plan, plan_dir / "plan.json")
    replace = unfinished_simulate(out)
    if ((out / SESSION).exists() or (out / JOURNAL).exists()) and not replace:
        raise SessionError(f"{out} already holds a session: choose a new --out")
    if rig_path is None:
        try:
            rig_path = json.loads((plan_dir / "plan_details.json").read_text())["rig_path"]
        except (OSError, json.JSONDecodeError, KeyError):
            rig_path = DEFAULT_RIG
    rig, scene, sensor = cached_context(rig_path, scene_path, scale, iso)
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
    variant = choose_variant(camera.variant)
    base = task_base(rig_path, scene_path, scale=scale, spp=spp, seed=seed, variant=variant, iso=iso,
                     stage_spp=camera.stage_spp)
    staging = out / ".staging"
    units = session_units(plan, chosen, calibration)
    cshots = configuration_shots(rig)
    tasks = [dict(base, unit=u, q=q, shots=sh or cshots, staging=str(staging)) for u, q, sh, _ in units]
    times = None
    if imp.of(scene).any():  # the imperfections' clock: the plan's timeline (the ideal twin keeps its own)
        times = imp.plan_unit_times(plan)
        for t in tasks:
            t["t_s"] = times[t["unit"] if isinstance(t["unit"], int) else t["unit"]["id"]]
    if scheduler:  # before anything is written: an address where nothing answers leaves no session behind
        client = connect(scheduler)
    if replace:  # an unfinished simulate's session (unfinished_simulate): its files go, nothing else
        for name in REPLACED_LAYOUT:
            if (out / name).is_dir():
                shutil.rmtree(out / name)
            elif (out / name).exists():
                (out / name).unlink()
    out.mkdir(parents=True, exist_ok=True)
    fileio.write_bytes(out / PLAN_COPY, plan_bytes)
    session = new_session_record(plan_dir, plan_bytes, rig, scene.physical)
    entry = {"backend": SIMULATE_BACKEND, "camera": "twin", "scene": str(scene_path), "seed": seed, "scale": scale,
             "spp": spp, "stage_spp": dict(camera.stage_spp), "configurations": [c["id"] for c in chosen],
             "calibration": bool(calibration),
             "started_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
             "status": "running"}
    session["runs"].append(entry)
    fileio.write_json(out / SESSION, session)

    def bar(it, desc, total=None):
        return tqdm(it, desc=desc, unit="unit", total=total, disable=not progress, leave=False)

    t0 = time.perf_counter()
    if scheduler:
        with client:
            futures = client.map(render_unit, tasks, pure=False)
            results = [f.result() for f in bar(futures, "render (dask)")]
    else:
        results = [render_unit(t) for t in bar(tasks, "render")]
    t_render = time.perf_counter() - t0

    t0 = time.perf_counter()
    truth = TruthWriter(rig, scene, scale, out, truth_supersample,
                        meta={"seed": seed, "spp": spp, "stage_spp": dict(camera.stage_spp), "variant": variant, "iso": iso})
    clock = 0.0
    with Journal(out / JOURNAL) as journal:
        for (unit, q, sh, cfg), res in bar(zip(units, results), "truth and journal", len(units)):
            sh = sh or cshots
            entries = []
            st = res.get("imperfections")
            q_reached = q if st is None else st["q_reached"]  # what the servos report
            if times is not None:  # the plan's time of the unit (the imperfections' clock)
                clock = max(clock, times[unit if isinstance(unit, int) else unit["id"]])
            t_unit = clock
            for k, (f, s) in enumerate(zip(res["files"], sh)):
                side = shot_sidecar(unit, s, iso, q, q_reached, clock, clock + s["exposure_s"], "twin")
                entries.append(place_shot(out, f, shot_stem(unit, k, sh), side))
                clock += s["exposure_s"]
            truth.unit(unit, q, cfg, exposure=res.get("exposure"), q_true=None if st is None else st["q_render"])
            journal.append(unit_record(unit, q_reached, clock if times is None else t_unit, clock, entries))
    shutil.rmtree(staging, ignore_errors=True)
    entry.update(status="completed", ended_utc=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"))
    fileio.write_json(out / SESSION, session)
    t_truth = time.perf_counter() - t0
    return {"n_units": len(units), "n_configurations": len(chosen), "n_shots": sum(len(r["files"]) for r in results),
            "image_size": [sensor.width_px, sensor.height_px], "variant": variant, "scale": scale, "spp": spp,
            "timings": {"render_s": sum(r["render_s"] for r in results), "render_and_sensor_s": t_render,
                        "sensor_and_write_s": sum(r["sensor_s"] for r in results), "truth_and_journal_s": t_truth,
                        "total_s": time.perf_counter() - t_start}}
