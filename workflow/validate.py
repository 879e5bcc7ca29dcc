"""`rigtwin validate`: one command from the user's protocol to its error report.

What is cheap runs on the WHOLE protocol, at every preset; what is expensive (rendering) on a
stratified subset of its configurations (workflow.subset), whose figures are extrapolated to
the whole protocol with 90 % intervals. Stages, each in its own subfolder of DIR, each skipped
when its inputs did not change (workflow.stages):
  plan/      every configuration of the user's pattern: reach, order, collisions, clearance,
             limits, duration, data volume, the calibration stages (twin.planner)
  exposure/  the bracket on every configuration (a coarse LED render of the scene,
             twin.simulator.exposure.check_scene) and on the Spectralon's stage
  subset/    the K configurations rendered (preset field render_configurations), stratified by
             view-elevation band and the light's relation to the view, the extremes always in
  run/       the whole session on the emulated Dynamixel bus, time-scaled: every stop of every
             calibration stage and configuration moved to, waited for and journaled; the twin
             camera shoots the calibration stages and the subset, the other stops are dry
  process/   the session's subset to a rectified BTF, as for a real rig (pipeline.process)
  fit/       the neural model against PCA on the BTF
  evaluate/  every error against the truth
  render_check/ the closed loop and the previews
then DIR/summary.json (the verdict and its checks, workflow.verdict; every figure under its
stage's name; the whole protocol's estimates under ``estimates``; time per stage) and
DIR/report.html. ``--thresholds FILE`` (YAML figure -> bound; a figure is a dotted path into
summary.json, or a bare EVAL_JSON / plan.json / metrics.json key) makes the exit code 1 when a
figure exceeds its bound (or falls below a bound written ``{min: x}``).
"""
from __future__ import annotations

import concurrent.futures
import dataclasses
import json
import math
import multiprocessing
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import yaml

from firmware_bridge.emulator import Emulator
from firmware_bridge.executor import execute
from pipeline.btf import dataset as btf_dataset
from pipeline.btf.fit import fit_btf
from pipeline.btf.render_model import load_render_model
from pipeline.btf_io import MANIFEST, read_manifest
from pipeline.capture_design import pilot_normal_weights, pilot_notes, plan_design_report
from pipeline.evaluate import EVAL_KEYS, evaluate, write_eval
from pipeline.grid import TexelGrid
from pipeline.process import process
from pipeline.render_check import check_capture
from twin import fileio
from twin.errors import RigTwinError
from twin.planner.plan import make_plan
from twin.planner.plan_report import PLAN_KEYS, write_plan
from twin.planner.reliability import relief_shapes_from_scene
from twin.planner.rig import load_rig
from twin.planner.sampling import make_pattern
from twin.session import session_sha256
from twin.simulator import imperfections
from twin.simulator.camera_settings import TwinCameraSettings, scale_text
from twin.simulator.exposure import check_scene, check_spectralon
from twin.simulator.preview import write_preview
from twin.simulator.scene import load_scene
from workflow.report import write_report
from workflow.stages import STAGE_FILE, STARTED_FILE, run_stage, sha256_files, sha256_tree
from workflow.subset import ELEVATION_BANDS_DEG, band_label, choose_subset, elevation_deg, estimate
from workflow.verdict import FRAME_REACH_SOURCE, FULL_SCALE_FRAME_REACH_DEG, verdict


@dataclass(frozen=True)
class Preset:
    """How faithfully the twin renders the user's protocol; every field is an input of the stage
    that uses it. A preset never changes the protocol: its pattern, calibration stages, bracket
    and budget are the user's."""
    name: str
    render_configurations: int | None
    """K: configurations rendered, processed and evaluated (workflow.subset; None: all)"""
    scale: float
    """image scale of every rendered shot (1 = 8688 x 5792): one for the session, since the
    pipeline calibrates the camera it rectifies with (one sensor size, as a real camera has)"""
    spp: int
    """samples per pixel of every rendered shot"""
    truth_supersample: int
    """rays per texel side of the true reflectance (twin.simulator.capture)"""
    time_scale: float
    """virtual seconds per real second of the emulated run"""
    exposure_scale: float
    """render scale of the exposure check on every configuration"""
    exposure_spp: int
    """samples per pixel of the exposure check"""
    workers: int | None
    """processes of the processing (None: the machine's cores)"""
    fit_latent: int
    """latent size of the neural model"""
    fit_crop: int
    """texels across the fitted crop of sample 0"""
    fit_steps: int | None
    """training length (None: fit_btf's default)"""
    seed: int = 0
    """seed of the renders and the noise"""
    subset_seed: int | None = None
    """seed of the subset's draw and its intervals' bootstrap (None: seed)"""
    variant: str | None = None
    """Mitsuba variant of every render (None: twin.simulator.render.choose_variant's default)"""
    stage_spp: tuple = ()
    """((unit kind, spp), ...): samples per pixel of some calibration stages instead of ``spp``
    (twin.simulator.camera_settings.TwinCameraSettings.stage_spp), each with its measured reason
    in STAGE_SPP_REASONS; the scale stays the session's one"""
    frame_reach_deg: float | None = None
    """lowest view elevation at which process finds the frame in a modeling shot rendered at this
    preset's scale and spp (benchmarks/frame_reach.py, docs/experiments/validate_verdict.md); a
    rendered configuration viewed lower that loses its pose is the preset's limit, not the
    software's (workflow.verdict.frame_reach_checks). None: not measured"""


PRESETS = {
    # 24 of the protocol's configurations at 1/16 scale, 4 spp: under 30 minutes on 2 cores for
    # the thesis's 1489 (README)
    "ci": Preset("ci", render_configurations=24, scale=1 / 16, spp=4, truth_supersample=2, time_scale=300.0,
                 exposure_scale=1 / 32, exposure_spp=4, workers=None, fit_latent=8, fit_crop=24, fit_steps=None,
                 # frame found at every thesis view from 13.7 deg up; lost at 12.3, 9.4, 7.9, 6.5, 5.0 (found at
                 # 10.8 with the minimum 6 targets): benchmarks/frame_reach.py
                 frame_reach_deg=13.7, stage_spp=(("intrinsics", 16),)),
    # twice ci's resolution and configurations, 8 spp, a finer truth: what the calibration figures
    # (principal point, pose) and the reflectance gain from resolution
    "mid": Preset("mid", render_configurations=48, scale=1 / 8, spp=8, truth_supersample=4, time_scale=300.0,
                  exposure_scale=1 / 32, exposure_spp=4, workers=None, fit_latent=8, fit_crop=48, fit_steps=None,
                  # found from 7.9 deg up (lost at 6.5, found at 5.0 with 8 of 12 targets): frame_reach.py
                  frame_reach_deg=7.9, stage_spp=(("intrinsics", 16),)),
    # every configuration at full scale: a workstation or a cluster (--scheduler); the emulated
    # run at 50 x (the bus emulation is tested there)
    "full": Preset("full", render_configurations=None, scale=1.0, spp=64, truth_supersample=4, time_scale=50.0,
                   exposure_scale=1 / 16, exposure_spp=8, workers=None, fit_latent=8, fit_crop=128, fit_steps=None,
                   frame_reach_deg=5.0),  # found at every thesis view, 5.0 deg included (frame_reach.py at 4 spp)
}

MAX_RUN_RESUMES = 3
"""resumes of the emulated run after a bus timeout of the loaded host (stage_run)"""
BUS_LOSSES = ("no status packet", "no answer to ping")
"""the emulated bus's messages of a packet lost to the host's load"""

CALIBRATION_UNITS = (
    ("intrinsics", "target views", "intrinsics: principal point, focal, distortion"),
    ("colorchecker", "ColorChecker", "colour correction"),
    ("spectralon", "Spectralon", "the reflectance scale and the LED's profile"),
    ("photon_transfer", "photon transfer", "the noise model (flats and darks)"),
    ("modeling", "modeling stops", "the stereo heights and the frame's pose"),
    ("drift_reference", "drift references", "the LED's drift over the session"),
)
"""(unit kind, stage name, what its figures are) of the calibration stages, in the report's order"""

STAGE_SPP_REASONS: dict = {
    ("ci", "intrinsics"): "at 1/16 the target views' render noise moves the principal point: over 6 render "
                          "seeds 0.5-11.9 px (median 6.7, 5 of 6 above the 5 px capture bound) at 4 spp, 0.7-6.2 px "
                          "(median 2.6, 1 of 6) at 16 spp, reprojection 0.071 -> 0.037 px; about +0.7 s per view, "
                          "14 s for the 20 views (benchmarks/stage_fidelity.py)",
    ("ci", "modeling"): "the preset's spp: at 4 spp process finds the frame in every modeling stop; 16 spp "
                        "improves their pose (0.061-0.087 -> 0.040-0.048 deg over 6 seeds) for about +30 s, but what "
                        "that does to the heights they feed was not measured (docs/experiments/stage_fidelity.md)",
    ("mid", "intrinsics"): "at 1/8 the principal point is 2.7-4.5 px at 4 spp and 0.8-1.4 px at 16 spp over 2 render "
                           "seeds, reprojection 0.052 -> 0.027 px; about +30 s for the 20 views "
                           "(benchmarks/stage_fidelity.py)",
}
"""{(preset name, unit kind): why that stage renders at its spp}: the measured evidence
(benchmarks/stage_fidelity.py, docs/experiments/stage_fidelity.md); a stage without an entry
renders at the preset's spp"""


def stage_fidelity(p: Preset) -> list:
    """What each stage sees of the user's protocol and at what fidelity, with the reason (the
    report's table): [{stage, covers, scale, spp, fidelity, reason}]."""
    sp = dict(p.stage_spp)
    rows = [{"stage": "plan", "covers": "every configuration", "scale": None, "spp": None,
             "fidelity": "exact: the planner's own checks (no rendering)", "reason": "nothing to render"},
            {"stage": "exposure", "covers": "every configuration", "scale": p.exposure_scale, "spp": p.exposure_spp,
             "fidelity": "a coarse LED render: the bracket's clipping and noise floor per sample",
             "reason": "a coarse render under-counts small sharp highlights (twin.simulator.exposure); "
                       "every configuration at the preset's render scale would cost the subset's time per "
                       "configuration"},
            {"stage": "run", "covers": "every stop", "scale": None, "spp": None,
             "fidelity": "exact motion on the emulated servos, time-scaled; dry stops outside the subset",
             "reason": "the servos' timing, faults and resume need no image"}]
    for kind, name, what in CALIBRATION_UNITS:
        n = sp.get(kind, p.spp)
        rows.append({"stage": name, "covers": "every stop", "scale": p.scale, "spp": n,
                     "fidelity": f"rendered, as in a real capture: {what}",
                     "reason": STAGE_SPP_REASONS.get((p.name, kind), "the preset's spp (no figure of this stage "
                                                     "was measured to need more)")})
    rows.append({"stage": "configurations", "covers": "the subset", "scale": p.scale, "spp": p.spp,
                 "fidelity": "rendered; the whole protocol's figures estimated from them (workflow.subset)",
                 "reason": "the preset's scale and spp: its cost sets the preset's time"})
    for r in rows:  # the one-line text the report shows
        at = "" if r["scale"] is None else f"scale {scale_text(r['scale'])}, {r['spp']} spp: "
        r["text"] = f"{at}{r['fidelity']}"
    return rows



def load_thresholds(path) -> dict:
    try:
        data = yaml.safe_load(Path(path).read_text())
    except OSError as e:
        raise RigTwinError(f"--thresholds {path}: cannot read ({e.strerror})") from None
    except yaml.YAMLError as e:  # one line: where and what (PyYAML's message spans several)
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        what = " ".join(str(getattr(e, "problem", None) or e).split())
        raise RigTwinError(f"--thresholds {path}: not valid YAML{where}: {what}") from None
    if not isinstance(data, dict) or not data:
        raise RigTwinError(f"--thresholds {path}: expected a mapping figure -> bound")
    out = {}
    for k, v in data.items():
        if isinstance(v, dict):
            if set(v) - {"min", "max"} or not v:
                raise RigTwinError(f"--thresholds {path}: {k}: expected a number or {{min: x}} / {{max: x}}")
            bounds = v
        else:
            bounds = {"max": v}
        for b, x in bounds.items():
            if not isinstance(x, (int, float)) or isinstance(x, bool) or not math.isfinite(x):
                raise RigTwinError(f"--thresholds {path}: {k}: bound {b} must be a finite number, got {x!r}")
        out[str(k)] = {b: float(x) for b, x in bounds.items()}
    unknown = [k for k in out if not known_figure(k)]
    if unknown:  # before hours of work, not after them
        raise RigTwinError(f"--thresholds {path}: unknown figures {', '.join(unknown)} (a bare figure of "
                           f"summary.json, e.g. reproj_rms_px, or a dotted path such as "
                           f"estimates.reflectance_rel_rms.high)")
    return out


STAGE_NAMES = ("plan", "exposure", "subset", "run", "process", "fit", "evaluate", "render_check")
SUMMARY_KEYS = ("verdict", "checks", "check_counts", "preset", "protocol", "stage_fidelity", "exposure", "estimates",
                "stages", "thresholds", "total_seconds", "wall_seconds", "sample_names", "frame_reach",
                "imperfections", "error_budget")
FIGURE_NAMES = frozenset(EVAL_KEYS) | frozenset(PLAN_KEYS) | {
    # EVAL_JSON beyond EVAL_KEYS
    "colour_methods", "reflectance_rel_rms_texel", "reflectance_block_texels", "registration_by_elevation",
    "reflectance_by_elevation", "samples", "reliable_min_elevation_deg", "frame_detect_failure_list",
    "height_rms_texel_demeaned",
    # run.json
    "completed", "total", "calibration_completed", "calibration_total", "measured_duration_s",
    "predicted_duration_s", "timeline_rel_err", "max_tracking_error_rad", "status", "time_scale",
    # metrics.json
    "rms", "rms_heldout_angles", "compression_ratio", "n_coefficients", "train_time_s", "baselines", "latent",
    # plan figures
    "predicted_reliable_min_elevation_deg", "reliability"}
"""the bare figure names a --thresholds file may bound (its dotted paths start at a stage or a
summary key)"""


def known_figure(name: str) -> bool:
    first = name.split(".")[0]
    return first in FIGURE_NAMES or first in STAGE_NAMES or first in SUMMARY_KEYS


def _walk(node, parts):
    """The value at a dotted path's parts (list indices as integers); KeyError when absent."""
    try:
        for p in parts:
            node = node[int(p)] if isinstance(node, list) else node[p]
        return node
    except (KeyError, IndexError, ValueError, TypeError):
        raise KeyError(".".join(parts)) from None


def lookup(summary: dict, name: str):
    """A figure of summary.json by dotted path ('evaluate.reproj_rms_px') or bare key, searched
    in the stages' figures in order (evaluate, fit, plan, process, run)."""
    parts = name.split(".")
    if parts[0] in STAGE_NAMES and len(parts) > 1:  # 'evaluate.reproj_rms_px': that stage's figure
        try:
            return _walk(summary.get("stages", {}).get(parts[0], {}).get("figures", {}), parts[1:])
        except KeyError:
            pass
    for node in [summary] + [summary.get("stages", {}).get(stage, {}).get("figures", {})
                             for stage in ("evaluate", "fit", "plan", "process", "run")]:
        try:
            return _walk(node, parts)
        except KeyError:
            continue
    raise KeyError(name)


def check_thresholds(summary: dict, thresholds: dict) -> list:
    """Failing figures: [(name, value, bound text)]; a missing or non-numeric figure fails."""
    fails = []
    for name, bounds in thresholds.items():
        try:
            v = lookup(summary, name)
        except KeyError:
            fails.append((name, None, "figure not in summary.json"))
            continue
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
            fails.append((name, v, "not a finite number"))
            continue
        if "max" in bounds and v > bounds["max"]:
            fails.append((name, v, f"max {bounds['max']:g}"))
        if "min" in bounds and v < bounds["min"]:
            fails.append((name, v, f"min {bounds['min']:g}"))
    return fails


@dataclass(frozen=True)
class Settings:
    """One validation: the user's protocol (rig, pattern and its counts, budget), the scene, the
    preset and where it goes."""
    rig: str
    scene: str
    pattern: str
    preset: Preset
    out: Path
    directions: str | None = None
    """pattern 'file': its directions file"""
    n_views: int | None = None
    """thesis/fibonacci: view count (None: the pattern's default)"""
    n_lights: int | None = None
    """thesis/fibonacci: light count"""
    grid_n: int | None = None
    """grid: points across"""
    budget_hours: float | None = None
    """the capture's budget (None: the rig protocol's)"""
    scheduler: str | None = None
    thresholds: str | None = None
    error_budget: str | None = None
    """a `rigtwin study budget` output folder (its budget.json) shown in the report"""
    pilot: str | None = None
    """a processed pilot of the protocol's configurations passing the photometric rules (`rigtwin
    plan --pilot`): its gloss gate's outcome gives each shallow sample one reliable elevation"""
    progress: bool = True
    log: object = field(default=print)

    def pattern_options(self) -> dict:
        counts = {"thesis": dict(n_views=self.n_views, n_lights=self.n_lights),
                  "fibonacci": dict(n_views=self.n_views, n_lights=self.n_lights),
                  "grid": dict(grid_n=self.grid_n)}.get(self.pattern, {})
        return dict({k: v for k, v in counts.items() if v is not None}, directions=self.directions)

    def protocol_rig(self):
        """The rig with the user's budget."""
        rig = load_rig(self.rig)
        if self.budget_hours is not None:
            rig = dataclasses.replace(rig, protocol=dataclasses.replace(rig.protocol, budget_hours=self.budget_hours))
        return rig


def _file_sha(path) -> str:
    return sha256_files([path])


def stage_plan(s: Settings):
    rig = s.protocol_rig()
    opts = s.pattern_options()
    weights, pilot_ids = pilot_normal_weights(s.pilot, rig) if s.pilot else (None, None)  # refused before any work
    inputs = {"rig_sha256": rig.sha256, "budget_hours": rig.protocol.budget_hours, "pattern": s.pattern,
              "options": opts, "scene_sha256": load_scene(s.scene).sha256,
              "directions_sha256": _file_sha(s.directions) if s.directions else None,
              # a changed reliability model or pipeline rule (pipeline.capture_design) redoes the plan
              "software": [_software_sha("twin/planner"), _pipeline_sha()],
              "pilot_manifest_sha256": _file_sha(Path(s.pilot) / MANIFEST) if s.pilot else None}

    def work(d):
        res = make_plan(rig, make_pattern(s.pattern, **opts), progress=s.progress)
        rel = relief_shapes_from_scene(load_scene(s.scene), rig)
        # what the process stage can do with the protocol on the rig's camera (scale 1), not the preset's
        reliability, photometric, design_rec = plan_design_report(
            [res.configurations[i] for i in res.order], rig, {k: v[1].rms_m for k, v in rel.items()},
            {k: v[0] for k, v in rel.items()}, shapes={k: v[1] for k, v in rel.items()}, normal_weights=weights)
        for w in [w for r in reliability for w in (r["warning"], r["height_warning"])] + [photometric["warning"]]:
            if w:
                s.log(f"warning: {w}")
        for warn, line in pilot_notes(reliability, photometric, s.pilot, pilot_ids):
            s.log(("warning: " if warn else "") + line)
        plan, _ = write_plan(d, res, reliability=reliability, photometric=photometric, design=design_rec)
        return {"n_configurations": plan["n_configurations"]}

    return run_stage("plan", s.out, inputs, work, lambda d: sha256_files([d / "plan.json", d / "trajectory.npz"]), s.log)


def _plan_json(plan) -> dict:
    return json.loads((plan.dir / "plan.json").read_text())


def stage_exposure(s: Settings, plan):
    """The bracket on every configuration of the protocol and on the Spectralon's stage, from
    coarse LED renders of the scene before any noise (twin.simulator.exposure)."""
    p = s.preset
    inputs = {"plan": plan.outputs_sha256, "scene_sha256": load_scene(s.scene).sha256, "scale": p.exposure_scale,
              "spp": p.exposure_spp, "variant": p.variant, "software": _software_sha("twin/simulator")}

    def work(d):
        pj = _plan_json(plan)
        rig, scene = s.protocol_rig(), load_scene(s.scene)
        cov = check_scene(scene, rig, pj["configurations"], scale=p.exposure_scale, spp=p.exposure_spp,
                          variant=p.variant, progress=s.progress)
        sp = [st for st in pj.get("calibration_stages", []) if st["kind"] == "spectralon"]
        cov["spectralon"] = check_spectralon(scene, rig, sp[0], scale=p.exposure_scale, spp=p.exposure_spp,
                                             variant=p.variant) if sp else None
        fileio.write_json(d / "exposure.json", cov)
        return {"n_checked": cov["n_checked"]}

    return run_stage("exposure", s.out, inputs, work, lambda d: sha256_files([d / "exposure.json"]), s.log)


def stage_subset(s: Settings, plan):
    """The configurations rendered: workflow.subset.choose_subset of the plan's, K of the preset."""
    p = s.preset
    seed = p.seed if p.subset_seed is None else p.subset_seed
    inputs = {"plan": plan.outputs_sha256, "k": p.render_configurations, "seed": seed,
              "reach_deg": p.frame_reach_deg, "software": _software_sha("workflow")}

    def work(d):
        sub = choose_subset(_plan_json(plan)["configurations"], p.render_configurations, seed, p.frame_reach_deg)
        fileio.write_json(d / "subset.json", sub)
        return {"k": sub["k"], "n": sub["n"]}

    return run_stage("subset", s.out, inputs, work, lambda d: sha256_files([d / "subset.json"]), s.log)


def stage_run(s: Settings, plan, subset):
    """The whole session (every calibration stage and configuration) on the emulated Dynamixel
    bus, time-scaled; the twin camera shoots the calibration stages and the subset's
    configurations and writes the truth beside the session; the other stops are dry."""
    p = s.preset
    rig = load_rig(s.rig)
    shoot = _read(subset.dir / "subset.json")["ids"]
    inputs = {"plan": plan.outputs_sha256, "subset": subset.outputs_sha256, "scene_sha256": load_scene(s.scene).sha256,
              "scale": p.scale, "spp": p.spp, "stage_spp": [list(x) for x in p.stage_spp], "variant": p.variant,
              "seed": p.seed, "time_scale": p.time_scale, "backend": "dynamixel (emulated)", "camera": "twin",
              "truth_supersample": p.truth_supersample, "software": _software_sha("firmware_bridge")}

    def work(d):
        camera = TwinCameraSettings(scale=p.scale, spp=p.spp, truth_supersample=p.truth_supersample, seed=p.seed,
                                    variant=p.variant, stage_spp=p.stage_spp)
        resumes = []
        while True:
            resume = (d / "session.json").exists()
            try:
                with Emulator(rig, time_scale=p.time_scale) as emu:
                    out = execute(plan.dir, d, backend="dynamixel", port=emu.port_path, camera="twin", resume=resume,
                                  time_scale=p.time_scale, rig=s.rig, operator="yes", twin=camera, scene=s.scene,
                                  shoot_configs=shoot, progress=s.progress)
                break
            except RigTwinError as e:
                # a status packet lost to the host's load (the emulator answers from a thread of
                # this busy machine): the run resumes as the real rig's operator would, at most
                # MAX_RUN_RESUMES times; the resumes are reported (any other fault stops validate)
                if not any(m in str(e) for m in BUS_LOSSES) or len(resumes) >= MAX_RUN_RESUMES:
                    raise
                resumes.append(str(e))
                s.log(f"run: {e}; resuming ({len(resumes)} of {MAX_RUN_RESUMES})")
                time.sleep(1.0)
        info = {k: out[k] for k in ("completed", "total", "calibration_completed", "measured_duration_s",
                                    "predicted_duration_s", "timeline_rel_err", "max_tracking_error_rad") if k in out}
        return dict(info, shot_configurations=len(shoot), resumes=resumes)

    return run_stage("run", s.out, inputs, work, session_sha256, s.log)


def stage_process(s: Settings, run, subset):
    """The session's shot configurations (the subset; the dry stops have no files) processed as
    a real session."""
    p = s.preset
    ids = _read(subset.dir / "subset.json")["ids"]
    inputs = {"run": run.outputs_sha256, "configs": ids, "workers": p.workers, "software": _pipeline_sha()}

    def work(d):
        m = process(run.dir, d, workers=p.workers, scheduler=s.scheduler, configs=ids, progress=s.progress)
        return {"n_textures": sum(1 for r in m["configurations"] if r.get("name"))}

    return run_stage("process", s.out, inputs, work, lambda d: sha256_tree(d, exclude=(STAGE_FILE, STARTED_FILE, "manifest.json")),
                     s.log)


def stage_fit(s: Settings, proc):
    p = s.preset
    grid = TexelGrid.from_dict(read_manifest(proc.dir)["grid"])
    rs, cs = grid.sample_window(0) if grid.windows else (slice(0, grid.ny), slice(0, grid.nx))
    c = p.fit_crop  # the centred crop of sample 0 (the shantung of the default scene)
    r0, c0 = (rs.start + rs.stop - c) // 2, (cs.start + cs.stop - c) // 2
    window = f"{r0}:{r0 + c},{c0}:{c0 + c}"
    inputs = {"process": proc.outputs_sha256, "latent": p.fit_latent, "window": window, "steps": p.fit_steps,
              "seed": p.seed, "software": _pipeline_sha()}

    def work(d):
        data = btf_dataset.load_btf_dir(proc.dir, window=(slice(r0, r0 + c), slice(c0, c0 + c)))
        fit_btf(data, "neural", p.fit_latent, seed=p.seed, heldout=0.2, train_crop=None,
                config={"steps": p.fit_steps} if p.fit_steps else {}, out_dir=d, progress=s.progress, threads=None)
        return {"window": window}

    return run_stage("fit", s.out, inputs, work, lambda d: sha256_files([d / "metrics.json"]), s.log)


PREVIEWS = ("sampled", "neural")
"""the models previewed on the cloth (twin.simulator.preview) by the render_check stage"""


def stage_render_check(s: Settings, run, proc, fit):
    """The closed loop (issue 21): the twin photographs the fitted neural model (the `btf`
    material) and the true sample at views the protocol did not shoot and at shot ones, at the
    preset's scale and spp; the truth photographed twice gives the Monte Carlo noise floor. Then
    the material preview of the sampled BTF (the fit's window of the BTF_DIR) and of the neural
    model: preview_sampled.png, preview_neural.png."""
    p = s.preset
    (r0, r1), (c0, c1) = (tuple(int(v) for v in part.split(":")) for part in fit.info["window"].split(","))
    inputs = {"run": run.outputs_sha256, "process": proc.outputs_sha256, "fit": fit.outputs_sha256, "scale": p.scale,
              "spp": p.spp, "seed": p.seed, "variant": p.variant, "software": _pipeline_sha()}

    def work(d):
        # the fitted model records its window's origin on the BTF grid: the closed loop places it by that
        check_capture(run.dir, fit.dir, d, scale=p.scale, spp=p.spp, seed=p.seed, images=True,
                      progress=s.progress, variant=p.variant, scheduler=s.scheduler)
        models = {"sampled": lambda: load_render_model(proc.dir, window=(slice(r0, r1), slice(c0, c1))),
                  "neural": lambda: load_render_model(fit.dir)}
        return {"previews": {k: write_preview(d / f"preview_{k}.png", models[k](), seed=p.seed, variant=p.variant)
                             for k in PREVIEWS}}

    return run_stage("render_check", s.out, inputs, work, lambda d: sha256_files(
        [d / "render_check.json"] + [d / f"preview_{k}.png" for k in PREVIEWS]), s.log)


def stage_evaluate(s: Settings, run, proc):
    inputs = {"run": run.outputs_sha256, "process": proc.outputs_sha256, "software": _pipeline_sha()}

    def work(d):
        ev = evaluate(run.dir, proc.dir, report=d / "report.html", progress=s.progress)
        write_eval(d / "eval.json", ev)
        return {}

    return run_stage("evaluate", s.out, inputs, work, lambda d: sha256_files([d / "eval.json"]), s.log)


def _software_sha(package: str) -> str:
    """Content hash of a package's code: a changed pipeline (or executor) redoes its stages."""
    root = Path(__file__).resolve().parent.parent / package
    return sha256_files(sorted(root.rglob("*.py")))


def _pipeline_sha() -> str:
    return _software_sha("pipeline")


def _read(path):
    try:
        return json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError):
        return None


ESTIMATED = ("reflectance_rel_rms", "registration_rms_texel", "registration_rms_texel_planar",
             "frame_detect_failures")
"""the figures of the whole protocol estimated from the rendered subset (workflow.subset)"""


def per_configuration_values(ev: dict, beyond_reach=()) -> dict:
    """{figure: {configuration id: value}} for workflow.subset.estimate from EVAL_JSON's
    per-configuration records: ratio pairs (sum of squares, its weight), or a count.
    ``beyond_reach``: configurations viewed below the preset's frame reach; their frame-detection
    failures are the preset's (counted by workflow.verdict.frame_reach_checks), not estimated."""
    rows = ev.get("per_configuration") or []
    out = {"reflectance_rel_rms": {r["id"]: tuple(r["reflectance_sq"]) for r in rows if r.get("reflectance_sq")},
           "registration_rms_texel": {r["id"]: (r["registration_rms_texel"] ** 2 * r["visible_fraction"],
                                                r["visible_fraction"]) for r in rows
                                      if r.get("registration_rms_texel") is not None and r.get("visible_fraction")},
           "registration_rms_texel_planar": {r["id"]: (r["registration_rms_texel_planar"] ** 2 * r["visible_fraction"],
                                                       r["visible_fraction"]) for r in rows
                                             if r.get("registration_rms_texel_planar") is not None
                                             and r.get("visible_fraction")},
           "frame_detect_failures": {r["id"]: 0.0 for r in rows}}
    # a failure's configuration has no per-configuration record (ids are integers: no dict(**ids))
    beyond = set(beyond_reach)
    out["frame_detect_failures"].update({f["id"]: 0.0 if f["id"] in beyond else 1.0
                                         for f in ev.get("frame_detect_failure_list") or []})
    return out


def protocol_estimates(subset: dict, ev: dict, seed: int, beyond_reach=()) -> dict:
    """The whole protocol's figures: each ESTIMATED figure (value, 90 % interval) overall and per
    view-elevation band, from the subset's evaluation (frame-detection failures: those above the
    preset's frame reach, per_configuration_values)."""
    vals = per_configuration_values(ev, beyond_reach)
    sqrt = math.sqrt
    out, bands = {}, []
    for name in ESTIMATED:
        kind = "total" if name == "frame_detect_failures" else "ratio"
        out[name] = estimate(subset, vals[name], kind, None if kind == "total" else sqrt, seed=seed)
    for b in range(len(ELEVATION_BANDS_DEG) - 1):
        row = {"band": band_label(b), "elevation_deg": [ELEVATION_BANDS_DEG[b], min(ELEVATION_BANDS_DEG[b + 1], 90.0)],
               "n_configurations": sum(st.get("band_N", {}).get(str(b), 0) for st in subset["strata"])}
        if not row["n_configurations"]:
            continue
        for name in ("reflectance_rel_rms", "registration_rms_texel"):
            row[name] = estimate(subset, vals[name], "ratio", sqrt, seed=seed, band=b)
        bands.append(row)
    out["by_elevation"] = bands
    return out


def load_error_budget(folder, scene) -> dict:
    """The rows of a `rigtwin study budget` folder for the report; its scene must be validate's."""
    path = Path(folder) / "budget.json"
    try:
        b = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise RigTwinError(f"--error-budget {folder}: no readable budget.json ({e})") from None
    if not isinstance(b, dict) or not {"scene", "ideal", "rows"} <= set(b):
        raise RigTwinError(f"--error-budget {path}: not a budget.json of rigtwin study budget")
    if Path(b["scene"]).resolve() != Path(scene).resolve():
        raise RigTwinError(f"--error-budget {path}: made for the scene {b['scene']}, not {scene}")
    return {"path": str(path), "scale": b.get("scale"), "spp": b.get("spp"), "figures": [(k, k.replace("_", " ")) for k in b["ideal"]["figures"]],
            "ideal": b["ideal"]["figures"], "drift_countermeasure": b.get("drift_countermeasure"),
            "rows": [{"row": r["row"], "source": r["source"], "change": r["change"]} for r in b["rows"]]}


def frame_reach(plan: dict, preset_reach_deg, ev: dict, rendered_ids) -> dict:
    """The protocol's configurations viewed below the preset's frame reach and below a full-scale
    capture's (workflow.verdict.FULL_SCALE_FRAME_REACH_DEG), and what the rendered ones among them
    gave: the frame found or lost."""
    elev = {int(c["id"]): elevation_deg(c["view_dir"]) for c in plan.get("configurations") or []}
    lost = {int(f["id"]) for f in ev.get("frame_detect_failure_list") or []}
    full = FULL_SCALE_FRAME_REACH_DEG

    def below(r):
        return sorted(i for i, e in elev.items() if r is not None and e < r - 1e-9)

    bp = below(preset_reach_deg)
    shot = [i for i in bp if i in set(rendered_ids)]
    inside = [r for r in ev.get("per_configuration") or [] if int(r["id"]) not in set(bp)]
    pose = {"n": len(inside), **{k: max((r[k] for r in inside if r.get(k) is not None), default=None)
                                 for k in ("pose_rot_err_deg", "pose_trans_err_mm")}}
    return {"preset_reach_deg": preset_reach_deg, "full_scale_reach_deg": full, "below_preset_ids": bp,
            "below_full_scale_ids": below(full), "rendered_below_preset": shot,
            "rendered_below_preset_lost": [i for i in shot if i in lost],
            "lowest_view_deg": min(elev.values()) if elev else None, "source": FRAME_REACH_SOURCE,
            "pose_within_reach": pose if preset_reach_deg is not None else None}


def build_summary(s: Settings, results: dict) -> dict:
    plan = _read(results["plan"].dir / "plan.json") or {}
    ev = _read(results["evaluate"].dir / "eval.json") or {}
    metrics = _read(results["fit"].dir / "metrics.json") or {}
    run = _read(results["run"].dir / "run.json") or {}
    manifest = _read(results["process"].dir / "manifest.json") or {}
    twin = _read(results["run"].dir / "truth" / "twin.json") or {}
    rc = _read(results["render_check"].dir / "render_check.json") or {}  # small: per configuration a few figures
    reliability = (_read(results["plan"].dir / "plan_details.json") or {}).get("reliability") or []
    stages = {
        "plan": {"figures": dict({k: plan[k] for k in PLAN_KEYS if k in plan and k != "configurations"},
                                 predicted_reliable_min_elevation_deg={
                                     r["name"]: r["predicted_reliable_min_elevation_deg"] for r in reliability},
                                 reliability=reliability)},
        "exposure": {"figures": {k: v for k, v in (_read(results["exposure"].dir / "exposure.json") or {}).items()
                                 if k != "per_configuration"}},
        "subset": {"figures": dict(results["subset"].info)},
        "run": {"figures": dict({k: v for k, v in run.items() if isinstance(v, (int, float, str)) or v is None},
                                **{k: twin.get(k) for k in ("scale", "spp", "variant")})},
        "process": {"figures": {"timings_s": manifest.get("timings_s"), "hdr_snr_gain_db":
                                manifest.get("hdr", {}).get("snr_gain_db"),
                                "n_textures": sum(1 for r in manifest.get("configurations", []) if r.get("name"))}},
        "fit": {"figures": metrics},
        "render_check": {"figures": dict(rc, previews=results["render_check"].info.get("previews"))},
        "evaluate": {"figures": {k: v for k, v in ev.items() if k != "per_configuration"}},
    }
    for name, r in results.items():
        stages[name].update(seconds=r.seconds, skipped=r.skipped, dir=str(r.dir), outputs_sha256=r.outputs_sha256)
    scene = load_scene(s.scene)
    sub = _read(results["subset"].dir / "subset.json") or {}
    exposure = _read(results["exposure"].dir / "exposure.json")
    n = plan.get("n_configurations")
    protocol = {"pattern": s.pattern, "options": s.pattern_options(), "n_configurations": n,
                "n_calibration_stages": len(plan.get("calibration_stages", [])),
                "planned": n, "run": run.get("completed"), "exposure_checked": (exposure or {}).get("n_checked"),
                "rendered": sub.get("k"), "rendered_ids": sub.get("ids"), "strata": sub.get("strata"),
                "extremes": sub.get("extremes"),
                "title": f"{s.pattern} pattern: {n} configurations, all planned, run and exposure-checked; "
                         f"{sub.get('k')} rendered ({'all' if sub.get('complete') else 'a stratified subset'}) at "
                         f"preset {s.preset.name}"}
    reach = frame_reach(plan, s.preset.frame_reach_deg, ev, sub.get("ids") or [])
    extra = {"imperfections": imperfections.describe(scene),
             "error_budget": load_error_budget(s.error_budget, s.scene) if s.error_budget else None}
    return {"preset": asdict(s.preset), "rig": s.rig, "scene": s.scene, "pattern": s.pattern, "protocol": protocol,
            "frame_reach": reach,
            "stage_fidelity": stage_fidelity(s.preset),
            "sample_names": [smp.name for smp in scene.samples],
            "exposure": exposure, "estimates": protocol_estimates(
                sub, ev, s.preset.seed if s.preset.subset_seed is None else s.preset.subset_seed,
                reach["below_preset_ids"]) if sub else None,
            "stages": stages, "total_seconds": sum(r.seconds for r in results.values()), **extra}


def _child_log(message):
    """The log of a stage run in another process (the exposure check): stderr, as the CLI's."""
    print(f"validate: {message}", file=sys.stderr, flush=True)


def validate(s: Settings) -> tuple:
    """Run every stage (resumably); write summary.json and report.html; returns (summary, failures)."""
    t0 = time.perf_counter()
    s.out.mkdir(parents=True, exist_ok=True)
    thresholds = load_thresholds(s.thresholds) if s.thresholds else None
    results = {}
    results["plan"] = stage_plan(s)
    results["subset"] = stage_subset(s, results["plan"])
    # the exposure check renders every configuration while the emulated run mostly waits on its
    # clock: in a process of its own beside it (spawned: the renderer's threads do not survive a fork)
    with concurrent.futures.ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        exposure = pool.submit(stage_exposure, dataclasses.replace(s, log=_child_log, progress=False),
                               results["plan"])
        results["run"] = stage_run(s, results["plan"], results["subset"])
        results["exposure"] = exposure.result()
    results["process"] = stage_process(s, results["run"], results["subset"])
    results["fit"] = stage_fit(s, results["process"])
    results["evaluate"] = stage_evaluate(s, results["run"], results["process"])
    results["render_check"] = stage_render_check(s, results["run"], results["process"], results["fit"])
    summary = build_summary(s, results)
    summary["wall_seconds"] = time.perf_counter() - t0
    failures = check_thresholds(summary, thresholds) if thresholds else []
    summary["thresholds"] = {"file": s.thresholds, "failures": [{"figure": n, "value": v, "bound": b}
                                                                for n, v, b in failures]} if thresholds else None
    v = verdict(summary, s.protocol_rig(), thresholds, failures)
    summary = {"verdict": v["verdict"], "checks": v["checks"], "check_counts": v["counts"], **summary}
    fileio.write_json(s.out / "summary.json", summary)
    write_report(s.out / "report.html", summary, results)
    return summary, failures
