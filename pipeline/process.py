"""`rigtwin process`: a session's raw shots to a calibrated, rectified BTF with a heightfield (thesis 3.2).

It reads the session (session.json, its plan copy, journal.jsonl: pipeline.session) and the
rig's description and physical description it names; never a twin scene, its truth or the
simulator's constants. Stages, in order (docs/pipeline.md; each a plain function in its own module):
  0. noise        the photon-transfer stage's flat and dark pairs (pipeline.hdr.estimate_noise),
                  else the camera datasheet of the physical description
  1. intrinsics   the intrinsics stages' target views -> K, dist (pipeline.intrinsics)
  2. radiometry   the ColorChecker and Spectralon stacks -> colour model, Spectralon scale
                  (pipeline.raw, pipeline.hdr, pipeline.radiometry; patches by detection)
  3. modeling     the modeling stages' views -> frame, pose per view (pipeline.frame)
  4. heightfield  modeling views -> height on the texel grid    (pipeline.heightfield)
  5. textures     per configuration: HDR merge of the primary stack, colour, reflectance,
                  frame and pose from the modeling shot, heightfield-aware rectification,
                  one EXR each                                  (pipeline.rectify, pipeline.btf_io)
Stages 3 and 5 are per-image work that runs as a dask.distributed graph (a local cluster sized
to the machine by default, ``scheduler='tcp://HOST:8786'`` for an existing one, ``workers=0``
serially in this process). Each task reads its own files and writes its own texture; only
small records come back, so memory stays bounded by one stack per worker. Tasks are
deterministic: a serial run writes the same bytes.
"""
from __future__ import annotations

import math
import os
import time
from pathlib import Path

import numpy as np

from twin.errors import RigTwinError

VERSION = "0.1.0"
# one thread per worker process: the graph's parallelism is across tasks (numpy's BLAS and OpenCV
# would otherwise start a thread per core in every worker)
SINGLE_THREADED = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
TARGET_MAX_TILT_DEG = 60.0  # the planned handheld views tilt up to 50 deg (twin.calibration_plan), plus the hand


class ProcessError(RigTwinError):
    pass


# ---------------------------------------------------------------------------------------------
# inputs


def _ctx(rig_path, physical_path):
    """Rig, physical description and grid, loaded once per process (dask workers load their own)."""
    key = (str(rig_path), str(physical_path))
    if key not in _CTX:
        from pipeline.grid import holder_grid
        from twin.physical import load_physical
        from twin.rig import load_rig

        rig, phys = load_rig(rig_path), load_physical(physical_path)
        _CTX[key] = (rig, phys, holder_grid(rig, phys))
    return _CTX[key]


_CTX: dict = {}


# ---------------------------------------------------------------------------------------------
# options


DEFAULTS = {
    "demosaic": "bilinear",          # pipeline.raw.DEMOSAIC_METHODS
    "hdr": "granados_2010",          # pipeline.hdr.HDR_METHODS (noise-optimal)
    "colour": "affine_thesis",       # pipeline.radiometry.COLOUR_METHODS (thesis eq. 3.1)
    "colour_locations": "detect",    # 'detect' (MCC, projected patches as fallback), 'geometry' or a corners file
    "distortion": "k1k2k3",          # free terms of the intrinsic calibration: no tangential terms,
                                     #   which trade off against the principal point (20 views at 1/4:
                                     #   0.50 / 0.58 px against 1.22 / 1.37 px with p1, p2 free, the same
                                     #   reprojection RMS; docs/experiments/intrinsics_views.md)
    "ellipse_bias": False,           # correct the ellipse-centre bias of the frame targets
    "heightfield": True,             # False: planar rectification only (height 0)
    "height_z_range_mm": [-0.5, 1.5],  # heights searched at the first level
    "height_levels": 3,
    "height_smoothness": 0.05,
    "height_max_views": None,        # modeling views used (None: all)
    "height_refine": "photometric",  # None: off; 'photometric': the textures' shading refines the stereo heights and the
                                     #   textures are rectified again (pipeline.photometric.refine_btf_height)
    "height_refine_lambda": 0.05,    # weight of the stereo heights against the normals' slopes (per texel)
    "noise": "session",              # 'session': photon-transfer pairs when shot, else the datasheet; 'datasheet'
}


def _led_profile(paths, joints, rig, phys, K, dist, noise, opts):
    """The LED's beam profile from the Spectralon stack (pipeline.illumination), its pose from
    the commanded joints' nominal model; the inner 70 % of the Spectralon's square."""
    import cv2

    from pipeline.frame import nominal_pose, project_points
    from pipeline.hdr import hdr_to_rgb, merge_stack
    from pipeline.illumination import fit_led_profile

    rgb = hdr_to_rgb(merge_stack(paths, noise, method=opts["hdr"]), opts["demosaic"])
    rvec, tvec = nominal_pose(rig, joints)
    h = 0.35 * phys.spectralon.size
    sq = np.array([[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]])
    uv = project_points(sq, K, dist, rvec, tvec)
    mask = np.zeros(rgb.shape[:2], np.uint8)
    cv2.fillConvexPoly(mask, np.round(uv).astype(np.int32), 1)
    return fit_led_profile(rgb, K, dist, rvec, tvec, joints, rig, mask.astype(bool))


def upsample_height(h, factor: int, shape) -> np.ndarray:
    """Bilinear upsampling of a height map on a grid ``factor`` times coarser (same origin
    corner) to ``shape``, converting coarse-texel units to fine ones."""
    from scipy.ndimage import map_coordinates

    r = (np.arange(shape[0]) + 0.5) / factor - 0.5
    c = (np.arange(shape[1]) + 0.5) / factor - 0.5
    rr, cc = np.meshgrid(r, c, indexing="ij")
    return (map_coordinates(np.asarray(h, float), [rr, cc], order=1, mode="nearest") * factor).astype(np.float32)


def _gray_loader(path, method):
    def load():
        from pipeline.raw import demosaic, read_raw

        r = read_raw(path)
        return demosaic(r.cfa, r.pattern, method)
    return load


# ---------------------------------------------------------------------------------------------
# per-image tasks (dask or serial); plain-dict arguments and results


def _frame_pose(rgb, joints, K, dist, rig, phys, ellipse_bias):
    """Frame detection with the commanded joints' nominal pose as the prior, then PnP."""
    from pipeline.frame import FrameError, FrameTargets, detect_frame_targets, estimate_pose, nominal_pose

    targets = FrameTargets.from_physical(phys)
    det = detect_frame_targets(rgb, K, dist, targets=targets, nominal=nominal_pose(rig, joints),
                               distance_m=rig.arms["camera"].distance)
    rec = {"ok": bool(det.ok), "n_found": int(det.n_found), "reason": det.reason,
           "status": list(det.status)}
    if not det.ok:
        return rec, None
    try:
        rvec, tvec, rms, n = estimate_pose(det.centres, targets.world, K, dist, correct_ellipse_bias=ellipse_bias,
                                           targets=targets)
    except FrameError as e:
        rec.update(ok=False, reason=str(e))
        return rec, None
    return rec, {"rvec": np.ravel(rvec).tolist(), "tvec": np.ravel(tvec).tolist(), "rms_px": float(rms), "n_used": int(n)}


def modeling_view_task(t: dict) -> dict:
    """Frame and pose of one modeling-light view (for the heightfield)."""
    from pipeline.raw import demosaic, read_raw

    _limit_threads()
    rig, phys, grid = _ctx(t["rig"], t["physical"])
    r = read_raw(t["path"])
    joints = t["joints"]
    rgb = demosaic(r.cfa, r.pattern, t["options"]["demosaic"])
    frame, pose = _frame_pose(rgb, joints, np.asarray(t["K"]), np.asarray(t["dist"]), rig, phys,
                              t["options"]["ellipse_bias"])
    return {"path": t["path"], "joints": joints, "frame": frame, "pose": pose}


def configuration_task(t: dict) -> dict:
    """One configuration: HDR merge of the primary stack, radiometry, frame and pose from the
    modeling shot, rectification onto the texel grid (with the heightfield), one EXR."""
    from pipeline.btf_io import texture_name, write_exr
    from pipeline.hdr import hdr_to_rgb, merge_stack, snr_gain_db
    from pipeline.radiometry import Radiometry
    from pipeline.raw import demosaic, read_raw
    from pipeline.rectify import rectify
    from twin.kinematics import direction_from_arm_joints

    _limit_threads()
    timings = {}
    t0 = time.perf_counter()
    rig, phys, grid = _ctx(t["rig"], t["physical"])
    opts = t["options"]
    K, dist = np.asarray(t["K"]), np.asarray(t["dist"])
    cid = t["id"]
    mod = read_raw(t["modeling"])
    joints = t["joints"]
    frame, pose = _frame_pose(demosaic(mod.cfa, mod.pattern, opts["demosaic"]), joints, K, dist, rig, phys,
                              opts["ellipse_bias"])
    timings["frame_pose"] = time.perf_counter() - t0
    rec = {"id": cid, "joints": list(map(float, joints)), "frame": frame, "pose": pose, "name": None}
    if pose is None:
        rec["timings_s"] = timings
        return rec
    t1 = time.perf_counter()
    noise = _noise_fn(t["noise"])
    hdr = merge_stack(t["primary"], noise, method=opts["hdr"])
    rgb = hdr_to_rgb(hdr, opts["demosaic"])
    refl = Radiometry.from_dict(t["radiometry"]).apply(rgb)
    timings["hdr_radiometry"] = time.perf_counter() - t1
    t2 = time.perf_counter()
    height = None
    if t.get("height") is not None:
        from pipeline.btf_io import read_exr

        height = read_exr(t["height"]).astype(np.float64)
    tex = rectify(refl, K, dist, np.asarray(pose["rvec"]), np.asarray(pose["tvec"]), grid, height=height)
    if t.get("led") is not None:  # radiance over each texel's own irradiance (pipeline.illumination)
        from pipeline.illumination import check_factor, reflectance_factor

        f = reflectance_factor(grid.points(height), joints, rig, t["led"]["coeffs"], t["led"]["reference_distance_m"])
        check_factor(f)
        tex *= f[..., None].astype(np.float32)
    from pipeline.evaluate import camera_from_world

    _, C = camera_from_world(pose["rvec"], pose["tvec"])
    view = C / np.linalg.norm(C)
    light = direction_from_arm_joints(joints[2], joints[3])
    name = texture_name(cid, light, view)
    write_exr(Path(t["out"]) / "textures" / f"{name}.exr", tex)
    timings["rectify_write"] = time.perf_counter() - t2
    # SNR of the merge on the pixels that see the samples (the texel grid's footprint)
    region = None
    try:
        from pipeline.rectify import project_points

        corners = grid.points()[[0, 0, -1, -1], [0, -1, -1, 0]]
        uv = project_points(corners, K, dist, np.asarray(pose["rvec"]), np.asarray(pose["tvec"]))
        import cv2

        region = np.zeros(hdr.value.shape, np.uint8)
        cv2.fillConvexPoly(region, np.round(uv).astype(np.int32), 1)
        region = region.astype(bool)
    except Exception:  # noqa: BLE001  (a pose outside the image: whole-frame SNR)
        region = None
    rec.update(name=name, light_dir=light.tolist(), view_dir=view.tolist(),
               hdr={"snr_gain_db": float(snr_gain_db(None, hdr, noise, region=region)),
                    "n_saturated": int(hdr.n_saturated)},
               timings_s=dict(timings, total=time.perf_counter() - t0))
    return rec


def _noise_fn(spec):
    """iso -> NoiseModel from a task's noise record: {'models': {iso: NoiseModel dict}} (the
    photon-transfer estimate, one ISO) or {'datasheet': True, 'rig', 'physical', 'width_px'}."""
    from pipeline.hdr import NoiseModel, noise_from_datasheet

    if spec.get("datasheet"):
        rig, phys, _ = _ctx(spec["rig"], spec["physical"])
        return lambda iso: noise_from_datasheet(rig, phys, iso, spec["width_px"])
    models = {float(k): NoiseModel(**v) for k, v in spec["models"].items()}

    def noise(iso):
        if float(iso) not in models:
            raise ProcessError(f"no noise model at ISO {iso:g}: the photon-transfer pairs were shot at "
                               f"ISO {', '.join(f'{k:g}' for k in models)}")
        return models[float(iso)]
    return noise


def _warm_worker(rig_path, physical_path):
    """Per worker, once: the modules and the session's rig, physical description and grid (``_ctx``)."""
    import importlib

    for m in ("btf_io", "frame", "hdr", "radiometry", "rectify", "raw"):
        importlib.import_module(f"pipeline.{m}")
    _limit_threads()
    _ctx(rig_path, physical_path)


def _limit_threads():
    """One thread per task: the graph's parallelism is across tasks."""
    try:
        import cv2

        cv2.setNumThreads(1)
    except Exception:  # noqa: BLE001
        pass


class _Executor:
    """Runs task lists serially (workers=0), on a local dask cluster started once (workers=None:
    one worker per core) or on an existing scheduler; results in task order."""

    def __init__(self, workers, scheduler, progress, context=None):
        self.workers, self.scheduler, self.progress, self.context = workers, scheduler, progress, context
        self.cluster = self.client = None

    @property
    def serial(self) -> bool:
        return self.scheduler is None and self.workers == 0

    def __enter__(self):
        if not self.serial:
            self._client()  # start the workers and load what every task needs before any stage is timed
            if self.context is not None:
                self.client.run(_warm_worker, *map(str, self.context))
        return self

    def __exit__(self, *exc):
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()

    def _client(self):
        if self.client is None:
            from dask.distributed import Client, LocalCluster

            if self.scheduler is None:
                import logging

                self.cluster = LocalCluster(n_workers=self.workers or os.cpu_count() or 1, threads_per_worker=1,
                                            processes=True, dashboard_address=None, scheduler_kwargs={"dashboard": False},
                                            silence_logs=logging.ERROR, env=dict(SINGLE_THREADED))
            self.client = Client(self.scheduler or self.cluster)
        return self.client

    def map(self, fn, tasks, desc):
        from tqdm import tqdm

        bar = tqdm(total=len(tasks), desc=desc, unit="task", disable=not self.progress, leave=False)
        results = [None] * len(tasks)
        if self.serial:
            for k, t in enumerate(tasks):
                results[k] = fn(t)
                bar.update()
        else:
            from dask.distributed import as_completed

            futures = self._client().map(fn, tasks, pure=False)
            index = {f.key: k for k, f in enumerate(futures)}
            for fut in as_completed(futures):
                results[index[fut.key]] = fut.result()
                bar.update()
        bar.close()
        return results

    def describe(self) -> str:
        return "serial" if self.serial else (self.scheduler or f"local x{self.workers or os.cpu_count()}")


# ---------------------------------------------------------------------------------------------
# the whole pipeline


def _noise_record(sess, width_px, opts, log):
    """The noise model of the session: its photon-transfer stage's pairs (estimate_noise), else
    the camera datasheet; returns (task record, manifest record)."""
    from pipeline.hdr import estimate_noise
    from pipeline.raw import read_raw

    datasheet = {"datasheet": True, "rig": str(sess.rig.source), "physical": sess.physical.source, "width_px": width_px}
    ptc = sess.stage_units("photon_transfer")
    if not ptc or opts["noise"] == "datasheet":
        return datasheet, {"method": "camera datasheet (physical description)", "width_px": width_px}
    u = ptc[-1]
    flats, darks = u.files("flat"), u.files("dark")
    pairs = [(flats[i], flats[i + 1]) for i in range(0, len(flats) - 1, 2)] + \
            [(darks[i], darks[i + 1]) for i in range(0, len(darks) - 1, 2)]
    raws = [(read_raw(a), read_raw(b)) for a, b in pairs]
    isos = {r.iso for pr in raws for r in pr}
    try:
        model = estimate_noise(raws)
    except RigTwinError as e:
        log(f"warning: photon-transfer stage {u.id}: {e}; using the camera datasheet")
        return datasheet, {"method": "camera datasheet (photon transfer failed)", "error": str(e)}
    if len(isos) != 1:
        raise ProcessError(f"photon-transfer stage {u.id}: pairs at several ISO settings {sorted(isos)}")
    iso = isos.pop()
    return ({"models": {str(iso): model.to_dict()}},
            {"method": "photon transfer (pipeline.hdr.estimate_noise)", "iso": iso, "pairs": len(pairs),
             **model.to_dict()})


def process(session_dir, out_dir, *, rig=None, physical=None, workers=None, scheduler=None, options=None,
            configs=None, skip_incomplete=False, progress=True, log=None) -> dict:
    """Process SESSION_DIR into BTF_DIR (module docstring); returns the manifest.

    rig, physical: descriptions overriding the session's own (same sha256 required). workers:
    dask workers of a local cluster (None: one per core; 0: serially in this process).
    scheduler: address of an existing dask.distributed scheduler. options: overrides of
    DEFAULTS. configs: configuration ids to process (default all the journal holds).
    skip_incomplete: leave out, with a warning, configurations a stopped run left half-shot.
    BTF_DIR's manifest.json is removed first and written last: a failed or interrupted run
    leaves no manifest, and nothing downstream accepts the folder."""
    import sys

    from pipeline.btf_io import remove_manifest, write_manifest
    from pipeline.intrinsics import calibrate_intrinsics
    from pipeline.radiometry import calibrate_capture, delta_e_2000, fit_colour
    from pipeline.raw import open_raw
    from pipeline.session import read_session_input

    log = log or (lambda m: print(m, file=sys.stderr))
    t_start = time.perf_counter()
    opts = dict(DEFAULTS, **(options or {}))
    unknown = set(opts) - set(DEFAULTS)
    if unknown:
        raise ProcessError(f"unknown processing options: {', '.join(sorted(unknown))}")
    sess = read_session_input(session_dir, rig=rig, physical=physical, skip_incomplete=skip_incomplete,
                              configs=None if configs is None else set(configs), log=log)
    out = Path(out_dir)
    remove_manifest(out)
    rig_o, phys = sess.rig, sess.physical
    rig_path, phys_path = str(rig_o.source), phys.source
    _, _, grid = _ctx(rig_path, phys_path)
    first = open_raw(sess.stage_units("intrinsics")[0].files()[0])
    height_px, width_px = first.raw.shape
    scale = width_px / rig_o.camera.width_px  # image size from the files
    timings, stages = {}, {}

    # 0. noise model
    t0 = time.perf_counter()
    noise_task, noise_info = _noise_record(sess, width_px, opts, log)
    noise = _noise_fn(noise_task)
    timings["noise"] = time.perf_counter() - t0

    # 1. intrinsics
    t0 = time.perf_counter()
    tpaths = [Path(u.files()[0]) for u in sess.stage_units("intrinsics")]
    if len(tpaths) < 3:
        raise ProcessError(f"{sess.dir}: {len(tpaths)} target views in the journal, need at least 3")
    tg = phys.target
    intr = calibrate_intrinsics([_gray_loader(p, opts["demosaic"]) for p in tpaths], pattern=tuple(tg.pattern),
                                spacing_m=tg.spacing, scale=scale, diameter_m=tg.diameter, distance_m=tuple(tg.distance),
                                distortion=opts["distortion"], names=[p.name for p in tpaths],
                                max_tilt_rad=math.radians(TARGET_MAX_TILT_DEG))
    K, dist = np.asarray(intr["K"]), np.asarray(intr["dist"])
    intrinsics = {"K": K.tolist(), "dist": dist.tolist(), "rms_px": float(intr["rms"]),
                  "per_view_rms_px": [float(x) for x in intr["per_view_rms"]],
                  "views_used": [tpaths[i].name if isinstance(i, int) else str(i) for i in intr["views_used"]],
                  "views_failed": [[str(a) for a in v] for v in intr["views_failed"]],
                  "image_size": list(intr["image_size"]), "distortion": opts["distortion"]}
    timings["intrinsics"] = time.perf_counter() - t0
    stages["intrinsics"] = "pipeline.intrinsics.calibrate_intrinsics"

    # 2. radiometry
    t0 = time.perf_counter()
    cc, sp = sess.stage_units("colorchecker")[-1], sess.stage_units("spectralon")[-1]
    rad, info = calibrate_capture(cc.files(), sp.files(), noise, physical=phys, rig=rig_o, K=K, dist=dist,
                                  cc_joints=cc.joints, sp_joints=sp.joints, method=opts["colour"],
                                  locations=opts["colour_locations"], demosaic_method=opts["demosaic"],
                                  hdr_method=opts["hdr"], log=log)
    ref = np.asarray(info["reference_rgb"])
    methods = {}
    for m in ("affine_thesis", "finlayson_2015"):
        try:
            model = rad.colour if m == opts["colour"] else fit_colour(np.asarray(info["patch_means_dn_s"]), ref, m)
            from dataclasses import replace

            r2 = rad if m == opts["colour"] else replace(rad, colour=model)
            fitted = r2.apply(np.asarray(info["patch_means_dn_s"])) * math.pi / r2.cos_incidence
            de = delta_e_2000(fitted, ref)
            methods[m] = {"deltaE2000_mean": float(np.mean(de)), "deltaE2000_max": float(np.max(de)),
                          "fitted_rgb": np.asarray(fitted).tolist()}
        except RigTwinError as e:
            methods[m] = {"error": str(e)}
    chosen = methods[opts["colour"]]
    colour = {"method": opts["colour"], "deltaE2000_mean": chosen.get("deltaE2000_mean"),
              "deltaE2000_max": chosen.get("deltaE2000_max"), "reference_rgb": ref.tolist(), "methods": methods,
              "against": "the physical description's ColorChecker data under its LED spectrum (relative to white)"}
    led = _led_profile(sp.files(), sp.joints, rig_o, phys, K, dist, noise, opts)
    timings["radiometry"] = time.perf_counter() - t0
    stages["radiometry"] = "pipeline.radiometry.calibrate_capture, pipeline.illumination.fit_led_profile"

    ctx = {"rig": rig_path, "physical": phys_path, "noise": noise_task}
    with _Executor(workers, scheduler, progress, context=(rig_path, phys_path)) as ex:
        manifest = _per_image_stages(ex, sess, out, ctx, opts, grid, K, dist, rad, led, intrinsics, colour, info,
                                     timings, stages, t_start, log=log)
    manifest["noise"] = noise_info
    manifest["session"] = {"dir": str(sess.dir), "sha256": sess.sha256, "skipped": sess.skipped,
                           "rig": {"path": rig_path, "sha256": rig_o.sha256},
                           "physical": {"path": phys_path, "sha256": phys.sha256},
                           "image_size": [width_px, height_px]}
    write_manifest(out, manifest)
    return manifest


def _refine_height(ex, recs, tasks, out, grid, height_path, height_info, opts, timings, stages):
    """Stage 4b: the stereo heights refined by the textures' shading (pipeline.photometric), kept
    as height_stereo.exr; when any window changed, the textures are rectified again."""
    from pipeline.btf_io import read_exr, write_exr
    from pipeline.photometric import refine_btf_height

    if opts["height_refine"] != "photometric":
        raise ProcessError(f"option height_refine: unknown method {opts['height_refine']!r}; known: 'photometric'")
    t0 = time.perf_counter()
    h0 = read_exr(height_path)
    h1, info = refine_btf_height(out, {"configurations": recs}, h0, grid, lam=float(opts["height_refine_lambda"]))
    changed = any("reason" not in w for w in info["windows"])
    if changed:
        write_exr(out / "height_stereo.exr", h0)
        write_exr(height_path, h1)
    timings["height_refine"] = time.perf_counter() - t0
    height_info["refine"] = info
    stages["height_refine"] = "pipeline.photometric.refine_btf_height (woodham_1980_robust, fuse_nehab_2005)"
    if not changed:
        return recs
    t0 = time.perf_counter()
    recs = ex.map(configuration_task, tasks, "configurations (refined heights)")
    timings["textures_refined"] = time.perf_counter() - t0
    return recs


def _per_image_stages(ex, sess, out, ctx, opts, grid, K, dist, rad, led, intrinsics, colour, info, timings, stages,
                      t_start, log=None):
    import sys

    log = log or (lambda m: print(m, file=sys.stderr))
    from pipeline.btf_io import write_exr

    rig, phys = sess.rig, sess.physical
    # 3. modeling views: frame and pose
    t0 = time.perf_counter()
    base = dict(ctx, K=K.tolist(), dist=dist.tolist(), options=opts)
    height_path = None
    height_info = None
    mviews = sess.stage_units("modeling")
    if opts["heightfield"] and mviews:
        views = ex.map(modeling_view_task, [dict(base, path=u.files()[0], joints=u.joints) for u in mviews],
                       "modeling views")
        timings["modeling_poses"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        from pipeline.grid import holder_grid
        from pipeline.heightfield import range_edge_check, reconstruct_height
        from pipeline.raw import demosaic, read_raw

        ok = [v for v in views if v["pose"] is not None]
        if len(ok) < 2:
            raise ProcessError(f"{sess.dir / 'calib' / 'modeling'}: frame found in {len(ok)} of {len(views)} modeling views; "
                               f"the heightfield needs 2 or more")
        # images binned to about a texel per pixel (memory: 70 full-resolution views would be 14 GB)
        cam_distance = rig.arms["camera"].distance
        fbin = 2 ** int(max(0, math.floor(math.log2(grid.spacing * K[0, 0] / cam_distance))))
        Kb = K.copy()
        Kb[:2, :2] /= fbin
        Kb[:2, 2] = (K[:2, 2] + 0.5) / fbin - 0.5
        images, cams = [], []
        for v in ok:
            r = read_raw(v["path"])
            img = demosaic(r.cfa, r.pattern, opts["demosaic"]).mean(-1)
            if fbin > 1:
                H, W = (img.shape[0] // fbin) * fbin, (img.shape[1] // fbin) * fbin
                img = img[:H, :W].reshape(H // fbin, fbin, W // fbin, fbin).mean(axis=(1, 3))
            images.append(img.astype(np.float32))
            cams.append((Kb, dist, np.asarray(v["pose"]["rvec"]), np.asarray(v["pose"]["tvec"])))
        z0, z1 = (z * 1e-3 for z in opts["height_z_range_mm"])
        hopts = {} if opts["height_max_views"] is None else {"max_views": opts["height_max_views"]}
        # the stereo grid: texels no finer than the images' pixels (at 1/16 a pixel covers 3 texels)
        px_per_texel = grid.spacing * K[0, 0] / cam_distance
        dec = 2 ** int(max(0, math.floor(math.log2(1 / px_per_texel)))) if px_per_texel < 1 else 1
        sgrid = holder_grid(rig, phys, decimate=dec) if dec > 1 else grid
        hs = np.zeros(sgrid.shape, np.float32)
        per_sample = []
        windows = range(len(sgrid.windows)) if sgrid.windows else [None]
        for w in windows:  # one graph per sample: a 256^2 x 17 graph takes ~0.25 GB, the whole grid 4x that
            res = reconstruct_height(images, cams, sgrid, z_range_m=(z0, z1), n_levels=opts["height_levels"],
                                     smoothness=opts["height_smoothness"], window=w, **hopts)
            hs[res.window] = res.height
            edge, warn = range_edge_check(res.height, sgrid.spacing, (z0, z1), f"sample window {w}")
            if warn:
                log(f"warning: {warn}")
            per_sample.append({"window": w, "views_used": len(res.views_used), "timings_s": res.timings_s,
                               "selection": res.selection, "at_range_edge_fraction": edge, "warning": warn})
        del images
        h = hs if dec == 1 else upsample_height(hs, dec, grid.shape)
        height_path = out / "height.exr"
        write_exr(height_path, h)
        height_info = {"method": res.method, "per_sample": per_sample, "modeling_views": len(views), "binning": fbin,
                       "grid_decimation": dec,
                       "frame_failures": [{"path": Path(v["path"]).name, "reason": v["frame"]["reason"]}
                                          for v in views if v["pose"] is None]}
        timings["heightfield"] = time.perf_counter() - t0
        stages["heightfield"] = f"pipeline.heightfield.reconstruct_height ({res.method})"

    # 4. textures, one task per configuration
    t0 = time.perf_counter()
    tasks = [dict(base, id=u.id, joints=u.joints, primary=u.files("primary"), modeling=u.files("modeling")[0],
                  radiometry=rad.to_dict(), led=led, height=None if height_path is None else str(height_path),
                  out=str(out))
             for u in sess.configurations]
    recs = ex.map(configuration_task, tasks, "configurations")
    timings["textures"] = time.perf_counter() - t0
    stages["textures"] = "pipeline.process.configuration_task (hdr, radiometry, frame, rectify)"
    if opts["height_refine"] is not None and height_path is not None:
        recs = _refine_height(ex, recs, tasks, out, grid, height_path, height_info, opts, timings, stages)
    gains = [r["hdr"]["snr_gain_db"] for r in recs if r.get("hdr")]
    timings["total"] = time.perf_counter() - t_start
    manifest = {
        "software": {"name": "btf-rig-twin", "version": VERSION},
        "options": opts,
        "units": {"textures": "reflectance: radiance / irradiance on a surface facing the light (f cos theta_l), "
                              "linear Rec.709, D65-relative", "height": "texel spacings above the sample plane",
                  "angles_in_names": "degrees, theta from the zenith, phi counter-clockwise from +x"},
        "grid": grid.to_dict(),
        "calibration": {"intrinsics": intrinsics, "radiometry": rad.to_dict(), "colour": colour, "led_profile": led,
                        "radiometry_info": {k: v for k, v in info.items() if k != "patch_means_dn_s"}},
        "heightfield": height_info,
        "hdr": {"method": opts["hdr"], "snr_gain_db": float(np.median(gains)) if gains else None},
        "frame_detect_failures": [{"id": r["id"], "reason": r["frame"]["reason"]} for r in recs if r["pose"] is None],
        "configurations": recs,
        "stages": stages,
        "timings_s": timings,
        "workers": ex.describe(),
    }
    return manifest
