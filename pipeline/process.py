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
Stages 3 and 5 are per-image work that runs as a dask.distributed graph (pipeline.taskgraph: a
local cluster sized to the machine by default, ``scheduler='tcp://HOST:8786'`` for an existing one,
``workers=0`` serially in this process). Each task reads its own files and writes its own texture;
only small records come back, so memory stays bounded by one stack per worker. Tasks are
deterministic: a serial run writes the same bytes. Options: pipeline.process_options.ProcessOptions.
"""
from __future__ import annotations

import errno
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np

from pipeline.blur import rectification_blur
from pipeline.btf_io import read_exr, remove_manifest, texture_name, write_exr, write_manifest
from pipeline.drift import drift_gains
from pipeline.evaluate import camera_from_world
from pipeline.frame import FrameError, FrameTargets, detect_frame_targets, estimate_pose, nominal_pose, project_points
from pipeline.grid import holder_grid
from pipeline.hdr import NoiseModel, estimate_noise, hdr_to_rgb, merge_stack, noise_from_datasheet, snr_gain_db
from pipeline.heightfield import range_edge_check, reconstruct_height
from pipeline.illumination import check_factor, fit_led_profile, reflectance_factor
from pipeline.intrinsics import calibrate_intrinsics
from pipeline.mvs_refine import MVS_MIN_PX_PER_TEXEL, refine_photoconsistency
from pipeline.photometric import refine_btf_height
from pipeline.process_options import ProcessOptions
from pipeline.radiometry import Radiometry, calibrate_capture, delta_e_2000, fit_colour
from pipeline.raw import demosaic, open_raw, read_raw
from pipeline.rectify import rectify
from pipeline.session import read_session_input
from pipeline.taskgraph import TaskExecutor, limit_threads
from twin.errors import RigTwinError
from twin.planner.kinematics import direction_from_arm_joints
from twin.planner.physical import load_physical
from twin.planner.rig import load_rig

VERSION = "0.1.0"
TARGET_MAX_TILT_DEG = 60.0  # the planned handheld views tilt up to 50 deg (twin.planner.calibration_plan), plus the hand


class ProcessError(RigTwinError):
    pass


# the errors of a write that a user fixes (disk full, quota, read-only or forbidden folder): one line
WRITE_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES)


# ---------------------------------------------------------------------------------------------
# inputs


def _ctx(rig_path, physical_path):
    """Rig, physical description and grid, loaded once per process (dask workers load their own)."""
    key = (str(rig_path), str(physical_path))
    if key not in _CTX:
        rig, phys = load_rig(rig_path), load_physical(physical_path)
        _CTX[key] = (rig, phys, holder_grid(rig, phys))
    return _CTX[key]


_CTX: dict = {}


# ---------------------------------------------------------------------------------------------
# options


DEFAULTS = ProcessOptions().to_dict()  # the option names and defaults (``rigtwin process --option``)


class Camera(NamedTuple):
    """The calibrated camera at the images' scale."""
    K: np.ndarray
    dist: np.ndarray


def _led_profile(paths, joints, rig, phys, cam: Camera, noise, opts: ProcessOptions):
    """The LED's beam profile from the Spectralon stack (pipeline.illumination), its pose from
    the commanded joints' nominal model; the inner 70 % of the Spectralon's square."""
    import cv2

    rgb = hdr_to_rgb(merge_stack(paths, noise, method=opts.hdr), opts.demosaic)
    rvec, tvec = nominal_pose(rig, joints)
    h = 0.35 * phys.spectralon.size
    sq = np.array([[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]])
    uv = project_points(sq, cam.K, cam.dist, rvec, tvec)
    mask = np.zeros(rgb.shape[:2], np.uint8)
    cv2.fillConvexPoly(mask, np.round(uv).astype(np.int32), 1)
    return fit_led_profile(rgb, cam.K, cam.dist, rvec, tvec, joints, rig, mask.astype(bool))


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
        r = read_raw(path)
        return demosaic(r.cfa, r.pattern, method)
    return load


# ---------------------------------------------------------------------------------------------
# per-image tasks (dask or serial); plain-dict arguments (options: ProcessOptions or its dict) and results


def _frame_pose(rgb, joints, K, dist, rig, phys, ellipse_bias):
    """Frame detection with the commanded joints' nominal pose as the prior, then PnP."""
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
    limit_threads()
    rig, phys, grid = _ctx(t["rig"], t["physical"])
    r = read_raw(t["path"])
    joints, opts = t["joints"], ProcessOptions.from_dict(t["options"])
    rgb = demosaic(r.cfa, r.pattern, opts.demosaic)
    frame, pose = _frame_pose(rgb, joints, np.asarray(t["K"]), np.asarray(t["dist"]), rig, phys, opts.ellipse_bias)
    return {"path": t["path"], "joints": joints, "frame": frame, "pose": pose}


def configuration_task(t: dict) -> dict:
    """One configuration: HDR merge of the primary stack, radiometry, frame and pose from the
    modeling shot, rectification onto the texel grid (with the heightfield), one EXR."""
    limit_threads()
    timings = {}
    t0 = time.perf_counter()
    rig, phys, grid = _ctx(t["rig"], t["physical"])
    opts = ProcessOptions.from_dict(t["options"])
    K, dist = np.asarray(t["K"]), np.asarray(t["dist"])
    cid = t["id"]
    mod = read_raw(t["modeling"])
    joints = t["joints"]
    frame, pose = _frame_pose(demosaic(mod.cfa, mod.pattern, opts.demosaic), joints, K, dist, rig, phys,
                              opts.ellipse_bias)
    timings["frame_pose"] = time.perf_counter() - t0
    rec = {"id": cid, "joints": list(map(float, joints)), "frame": frame, "pose": pose, "name": None}
    if pose is None:
        rec["timings_s"] = timings
        return rec
    t1 = time.perf_counter()
    noise = _noise_fn(t["noise"])
    hdr = merge_stack(t["primary"], noise, method=opts.hdr)
    rgb = hdr_to_rgb(hdr, opts.demosaic)
    if t.get("drift_gain") is not None:  # the LED's drift at this configuration's time (pipeline.drift)
        rgb = rgb / np.asarray(t["drift_gain"], np.float32)
        rec["drift_gain"] = list(t["drift_gain"])
    refl = Radiometry.from_dict(t["radiometry"]).apply(rgb)
    timings["hdr_radiometry"] = time.perf_counter() - t1
    t2 = time.perf_counter()
    height = None
    if t.get("height") is not None:
        height = read_exr(t["height"]).astype(np.float64)
    tex = rectify(refl, K, dist, np.asarray(pose["rvec"]), np.asarray(pose["tvec"]), grid, height=height)
    if t.get("led") is not None:  # radiance over each texel's own irradiance (pipeline.illumination)
        f = reflectance_factor(grid.points(height), joints, rig, t["led"]["coeffs"], t["led"]["reference_distance_m"])
        check_factor(f)
        tex *= f[..., None].astype(np.float32)
    _, C = camera_from_world(pose["rvec"], pose["tvec"])
    view = C / np.linalg.norm(C)
    light = direction_from_arm_joints(joints[2], joints[3])
    name = texture_name(cid, light, view)
    write_exr(Path(t["out"]) / "textures" / f"{name}.exr", tex)
    timings["rectify_write"] = time.perf_counter() - t2
    # SNR of the merge on the pixels that see the samples (the texel grid's footprint)
    region = None
    try:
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
    limit_threads()
    _ctx(rig_path, physical_path)


# ---------------------------------------------------------------------------------------------
# the whole pipeline


def _noise_record(sess, width_px, opts, log):
    """The noise model of the session: its photon-transfer stage's pairs (estimate_noise), else
    the camera datasheet; returns (task record, manifest record)."""
    datasheet = {"datasheet": True, "rig": str(sess.rig.source), "physical": sess.physical.source, "width_px": width_px}
    ptc = sess.stage_units("photon_transfer")
    if not ptc or ProcessOptions.from_dict(opts).noise == "datasheet":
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


@dataclass
class _Run:
    """One process() call: its session, BTF_DIR, options and texel grid, the record every task
    starts from (rig, physical, noise, K, dist, options), and what its stages report."""
    sess: object  # pipeline.session.SessionInput
    out: Path
    opts: ProcessOptions
    grid: object  # pipeline.grid.TexelGrid
    base: dict
    log: object
    t_start: float
    timings: dict = field(default_factory=dict)
    stages: dict = field(default_factory=dict)


@dataclass
class _Calibration:
    """The calibration stages' results (1 and 2): the camera and the manifest's records."""
    camera: Camera
    intrinsics: dict
    radiometry: object  # pipeline.radiometry.Radiometry
    colour: dict
    info: dict  # calibrate_capture's record
    led: dict  # pipeline.illumination.fit_led_profile


def process(session_dir, out_dir, *, rig=None, physical=None, workers=None, scheduler=None, options=None,
            configs=None, skip_incomplete=False, progress=True, log=None) -> dict:
    """Process SESSION_DIR into BTF_DIR (module docstring); returns the manifest.

    rig, physical: descriptions overriding the session's own (same sha256 required). workers:
    dask workers of a local cluster (None: one per core; 0: serially in this process).
    scheduler: address of an existing dask.distributed scheduler. options: a ProcessOptions or a
    mapping of overrides of its defaults (DEFAULTS). configs: configuration ids to process
    (default all the journal holds). skip_incomplete: leave out, with a warning, configurations
    a stopped run left half-shot. BTF_DIR's manifest.json is removed first and written last: a
    failed or interrupted run leaves no manifest, and nothing downstream accepts the folder."""
    import sys

    log = log or (lambda m: print(m, file=sys.stderr))
    t_start = time.perf_counter()
    opts = ProcessOptions.from_dict(options)
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 0):
        raise ProcessError(f"workers: expected an integer >= 0 or None (one per core), got {workers!r}")
    out = Path(out_dir)
    try:
        remove_manifest(out)  # first: a process that fails, the session's checks included, leaves none
        sess = read_session_input(session_dir, rig=rig, physical=physical, skip_incomplete=skip_incomplete,
                                  configs=None if configs is None else set(configs), log=log)
        return _process(sess, out, workers, scheduler, progress, opts, log, t_start)
    except OSError as e:  # a full disk (or one that cannot be written) where any stage writes: one line
        if e.errno not in WRITE_ERRNOS:
            raise
        fix = "free some space" if e.errno in (errno.ENOSPC, errno.EDQUOT) else "check its permissions"
        raise ProcessError(f"{e.filename or out}: {e.strerror or e}; {out} is left without a manifest, which nothing "
                           f"downstream accepts: {fix} and run process again") from None


def _process(sess, out: Path, workers, scheduler, progress, opts: ProcessOptions, log, t_start) -> dict:
    """process() once its session is read: BTF_DIR's stages and manifest."""
    rig_o, phys = sess.rig, sess.physical
    rig_path, phys_path = str(rig_o.source), phys.source
    _, _, grid = _ctx(rig_path, phys_path)
    first = open_raw(sess.stage_units("intrinsics")[0].files()[0])
    height_px, width_px = first.raw.shape
    run = _Run(sess, out, opts, grid, {"rig": rig_path, "physical": phys_path}, log, t_start)

    # 0. noise model
    t0 = time.perf_counter()
    noise_task, noise_info = _noise_record(sess, width_px, opts, log)
    run.base["noise"] = noise_task
    run.timings["noise"] = time.perf_counter() - t0

    cal = _calibrate(run, _noise_fn(noise_task), width_px / rig_o.camera.width_px)  # 1, 2; image scale from the files
    run.base.update(K=cal.camera.K.tolist(), dist=cal.camera.dist.tolist(), options=opts)
    with TaskExecutor(workers, scheduler, progress, warm=(_warm_worker, rig_path, str(phys_path))) as ex:
        manifest = _per_image_stages(ex, run, cal)
    manifest["noise"] = noise_info
    manifest["session"] = {"dir": str(sess.dir), "sha256": sess.sha256, "skipped": sess.skipped,
                           "rig": {"path": rig_path, "sha256": rig_o.sha256},
                           "physical": {"path": phys_path, "sha256": phys.sha256},
                           "image_size": [width_px, height_px]}
    write_manifest(out, manifest)
    return manifest


def _calibrate(run: _Run, noise, scale: float) -> _Calibration:
    """Stages 1 (intrinsics) and 2 (radiometry, LED profile)."""
    from dataclasses import replace

    sess, opts, log = run.sess, run.opts, run.log
    rig_o, phys = sess.rig, sess.physical
    # 1. intrinsics
    t0 = time.perf_counter()
    tpaths = [Path(u.files()[0]) for u in sess.stage_units("intrinsics")]
    if len(tpaths) < 3:
        raise ProcessError(f"{sess.dir}: {len(tpaths)} target views in the journal, need at least 3")
    tg = phys.target
    intr = calibrate_intrinsics([_gray_loader(p, opts.demosaic) for p in tpaths], pattern=tuple(tg.pattern),
                                spacing_m=tg.spacing, scale=scale, diameter_m=tg.diameter, distance_m=tuple(tg.distance),
                                distortion=opts.distortion, names=[p.name for p in tpaths],
                                max_tilt_rad=math.radians(TARGET_MAX_TILT_DEG))
    cam = Camera(np.asarray(intr["K"]), np.asarray(intr["dist"]))
    intrinsics = {"K": cam.K.tolist(), "dist": cam.dist.tolist(), "rms_px": float(intr["rms"]),
                  "per_view_rms_px": [float(x) for x in intr["per_view_rms"]],
                  "views_used": [tpaths[i].name if isinstance(i, int) else str(i) for i in intr["views_used"]],
                  "views_failed": [[str(a) for a in v] for v in intr["views_failed"]],
                  "image_size": list(intr["image_size"]), "distortion": opts.distortion}
    run.timings["intrinsics"] = time.perf_counter() - t0
    run.stages["intrinsics"] = "pipeline.intrinsics.calibrate_intrinsics"

    # 2. radiometry
    t0 = time.perf_counter()
    cc, sp = sess.stage_units("colorchecker")[-1], sess.stage_units("spectralon")[-1]
    rad, info = calibrate_capture(cc.files(), sp.files(), noise, physical=phys, rig=rig_o, K=cam.K, dist=cam.dist,
                                  cc_joints=cc.joints, sp_joints=sp.joints, method=opts.colour,
                                  locations=opts.colour_locations, demosaic_method=opts.demosaic,
                                  hdr_method=opts.hdr, log=log)
    ref = np.asarray(info["reference_rgb"])
    methods = {}
    for m in ("affine_thesis", "finlayson_2015"):
        try:
            model = rad.colour if m == opts.colour else fit_colour(np.asarray(info["patch_means_dn_s"]), ref, m)
            r2 = rad if m == opts.colour else replace(rad, colour=model)
            fitted = r2.apply(np.asarray(info["patch_means_dn_s"])) * math.pi / r2.cos_incidence
            de = delta_e_2000(fitted, ref)
            methods[m] = {"deltaE2000_mean": float(np.mean(de)), "deltaE2000_max": float(np.max(de)),
                          "fitted_rgb": np.asarray(fitted).tolist()}
        except RigTwinError as e:
            methods[m] = {"error": str(e)}
    chosen = methods[opts.colour]
    colour = {"method": opts.colour, "deltaE2000_mean": chosen.get("deltaE2000_mean"),
              "deltaE2000_max": chosen.get("deltaE2000_max"), "reference_rgb": ref.tolist(), "methods": methods,
              "against": "the physical description's ColorChecker data under its LED spectrum (relative to white)"}
    led = _led_profile(sp.files(), sp.joints, rig_o, phys, cam, noise, opts)
    run.timings["radiometry"] = time.perf_counter() - t0
    run.stages["radiometry"] = "pipeline.radiometry.calibrate_capture, pipeline.illumination.fit_led_profile"
    return _Calibration(cam, intrinsics, rad, colour, info, led)


def _refine_height(ex, run: _Run, cal: _Calibration, recs, tasks, height_path, height_info):
    """Stage 4b: the stereo heights refined by the textures' shading (pipeline.photometric; the
    slopes deblurred by the rig camera's blur, pipeline.blur), kept as height_stereo.exr; when any
    window changed, the textures are rectified again."""
    t0 = time.perf_counter()
    h0 = read_exr(height_path)
    blur = rectification_blur(run.sess.rig.camera, int(cal.intrinsics["image_size"][0]), run.opts.demosaic,
                              cal.camera.K, cal.camera.dist)
    kept = [(p["selection"] or {}).get("relief_kept") for p in height_info["per_sample"]]  # one per window
    h1, info = refine_btf_height(run.out, {"configurations": recs}, h0, run.grid,
                                 lam=float(run.opts.height_refine_lambda), blur=blur, rig=run.sess.rig,
                                 relief_kept=kept)
    info["blur_var_px"] = blur["var_px"]
    changed = any("reason" not in w for w in info["windows"])
    if changed:
        write_exr(run.out / "height_stereo.exr", h0)
        write_exr(height_path, h1)
    run.timings["height_refine"] = time.perf_counter() - t0
    height_info["refine"] = info
    run.stages["height_refine"] = "pipeline.photometric.refine_btf_height (woodham_1980_robust, deblur_gaussian, fuse_nehab_2005)"
    if not changed:
        return recs
    t0 = time.perf_counter()
    recs = ex.map(configuration_task, tasks, "configurations (refined heights)")
    run.timings["textures_refined"] = time.perf_counter() - t0
    return recs


def modeling_images(views, cam: Camera, grid, rig, demosaic_method: str) -> tuple:
    """The stereo's inputs from the modeling views whose frame was found (``modeling_view_task``
    records): (grey images binned to about a texel per pixel, cameras (K, dist, rvec, tvec) at
    that binning, the binning factor). Memory: 70 full-resolution views would be 14 GB."""
    K, dist = np.asarray(cam.K, float), np.asarray(cam.dist, float)
    fbin = 2 ** int(max(0, math.floor(math.log2(grid.spacing * K[0, 0] / rig.arms["camera"].distance))))
    Kb = K.copy()
    Kb[:2, :2] /= fbin
    Kb[:2, 2] = (K[:2, 2] + 0.5) / fbin - 0.5
    images, cams = [], []
    for v in views:
        r = read_raw(v["path"])
        img = demosaic(r.cfa, r.pattern, demosaic_method).mean(-1)
        if fbin > 1:
            H, W = (img.shape[0] // fbin) * fbin, (img.shape[1] // fbin) * fbin
            img = img[:H, :W].reshape(H // fbin, fbin, W // fbin, fbin).mean(axis=(1, 3))
        images.append(img.astype(np.float32))
        cams.append((Kb, dist, np.asarray(v["pose"]["rvec"]), np.asarray(v["pose"]["tvec"])))
    return images, cams, fbin


def stereo_heights(images, cams, cam: Camera, grid, rig, phys, opts: ProcessOptions, log=lambda m: None) -> tuple:
    """Stage 4's heights on the full texel grid from ``modeling_images``' output, one graph per
    sample window: (height (ny, nx) in texel spacings, per-sample records, the stereo grid's
    decimation, the method's name)."""
    z0, z1 = (z * 1e-3 for z in opts.height_z_range_mm)
    hopts = {} if opts.height_max_views is None else {"max_views": opts.height_max_views}
    # the stereo grid: texels no finer than the images' pixels (at 1/16 a pixel covers 3 texels)
    px_per_texel = grid.spacing * np.asarray(cam.K)[0, 0] / rig.arms["camera"].distance
    dec = 2 ** int(max(0, math.floor(math.log2(1 / px_per_texel)))) if px_per_texel < 1 else 1
    sgrid = holder_grid(rig, phys, decimate=dec) if dec > 1 else grid
    stereo_px = sgrid.spacing * np.asarray(cams[0][0])[0, 0] / rig.arms["camera"].distance  # of the binned images
    hs = np.zeros(sgrid.shape, np.float32)
    per_sample, method, refined = [], None, False
    windows = range(len(sgrid.windows)) if sgrid.windows else [None]
    for w in windows:  # one graph per sample: a 256^2 x 17 graph takes ~0.25 GB, the whole grid 4x that
        res = reconstruct_height(images, cams, sgrid, z_range_m=(z0, z1), n_levels=opts.height_levels,
                                 smoothness=opts.height_smoothness, window=w, **hopts)
        method = res.method
        mvs = None
        if opts.height_mvs_refine and not (res.selection is None or res.selection["relief_kept"]):
            mvs = {"method": opts.height_mvs_refine, "skipped": "the stereo gave this sample the plane"}
        elif opts.height_mvs_refine and stereo_px < MVS_MIN_PX_PER_TEXEL:
            mvs = {"method": opts.height_mvs_refine, "skipped": f"{stereo_px:.2f} px per texel in the stereo's images, "
                                                                 f"under {MVS_MIN_PX_PER_TEXEL}"}
        elif opts.height_mvs_refine:
            used = res.views_used
            hw, mvs = refine_photoconsistency([images[i] for i in used], [cams[i] for i in used], sgrid, res.window,
                                              res.height, iterations=opts.height_mvs_iterations)
            res.height[...] = hw
            refined = True
        hs[res.window] = res.height
        edge, warn = range_edge_check(res.height, sgrid.spacing, (z0, z1), f"sample window {w}")
        if warn:
            log(f"warning: {warn}")
        per_sample.append({"window": w, "views_used": len(res.views_used), "timings_s": res.timings_s,
                           "selection": res.selection, "mvs_refine": mvs, "at_range_edge_fraction": edge,
                           "warning": warn})
    h = hs if dec == 1 else upsample_height(hs, dec, grid.shape)
    return h, per_sample, dec, f"{method} + {opts.height_mvs_refine}" if refined else method


def _heightfield(ex, run: _Run, cam: Camera, mviews) -> tuple:
    """Stages 3 (frame and pose of the modeling views) and 4 (the heightfield): (height.exr, record)."""
    sess, opts, grid = run.sess, run.opts, run.grid
    t0 = time.perf_counter()
    views = ex.map(modeling_view_task, [dict(run.base, path=u.files()[0], joints=u.joints) for u in mviews],
                   "modeling views")
    run.timings["modeling_poses"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    ok = [v for v in views if v["pose"] is not None]
    if len(ok) < 2:
        raise ProcessError(f"{sess.dir / 'calib' / 'modeling'}: frame found in {len(ok)} of {len(views)} modeling views; "
                           f"the heightfield needs 2 or more")
    images, cams, fbin = modeling_images(ok, cam, grid, sess.rig, opts.demosaic)
    h, per_sample, dec, method = stereo_heights(images, cams, cam, grid, sess.rig, sess.physical, opts, run.log)
    del images
    height_path = run.out / "height.exr"
    write_exr(height_path, h)
    height_info = {"method": method, "per_sample": per_sample, "modeling_views": len(views), "binning": fbin,
                   "grid_decimation": dec,
                   "frame_failures": [{"path": Path(v["path"]).name, "reason": v["frame"]["reason"]}
                                      for v in views if v["pose"] is None]}
    run.timings["heightfield"] = time.perf_counter() - t0
    run.stages["heightfield"] = f"pipeline.heightfield.reconstruct_height ({method})"
    return height_path, height_info


def _per_image_stages(ex, run: _Run, cal: _Calibration) -> dict:
    """Stages 3 to 5 on the executor; the manifest (less its noise and session records)."""
    opts, grid, timings = run.opts, run.grid, run.timings
    height_path = height_info = None
    mviews = run.sess.stage_units("modeling")
    if opts.heightfield and mviews:
        height_path, height_info = _heightfield(ex, run, cal.camera, mviews)

    # 5. textures, one task per configuration
    t0 = time.perf_counter()
    tasks = [dict(run.base, id=u.id, joints=u.joints, primary=u.files("primary"), modeling=u.files("modeling")[0],
                  radiometry=cal.radiometry.to_dict(), led=cal.led,
                  height=None if height_path is None else str(height_path), out=str(run.out))
             for u in run.sess.configurations]
    drift = drift_gains(run.sess, _noise_fn(run.base["noise"]), opts)  # None without drift-reference stops
    if drift is not None:
        for t in tasks:
            t["drift_gain"] = drift["gains"][str(t["id"])]
        run.stages["drift"] = drift["method"]
    recs = ex.map(configuration_task, tasks, "configurations")
    timings["textures"] = time.perf_counter() - t0
    run.stages["textures"] = "pipeline.process.configuration_task (hdr, radiometry, frame, rectify)"
    if opts.height_refine is not None and height_path is not None:
        recs = _refine_height(ex, run, cal, recs, tasks, height_path, height_info)
    gains = [r["hdr"]["snr_gain_db"] for r in recs if r.get("hdr")]
    timings["total"] = time.perf_counter() - run.t_start
    info = cal.info
    return {
        "software": {"name": "btf-rig-twin", "version": VERSION},
        "options": opts.to_dict(),
        "units": {"textures": "reflectance: radiance / irradiance on a surface facing the light (f cos theta_l), "
                              "linear Rec.709, D65-relative", "height": "texel spacings above the sample plane",
                  "angles_in_names": "degrees, theta from the zenith, phi counter-clockwise from +x"},
        "grid": grid.to_dict(),
        "calibration": {"intrinsics": cal.intrinsics, "radiometry": cal.radiometry.to_dict(), "colour": cal.colour,
                        "led_profile": cal.led,
                        "radiometry_info": {k: v for k, v in info.items() if k != "patch_means_dn_s"}},
        "heightfield": height_info,
        "hdr": {"method": opts.hdr, "snr_gain_db": float(np.median(gains)) if gains else None},
        "frame_detect_failures": [{"id": r["id"], "reason": r["frame"]["reason"]} for r in recs if r["pose"] is None],
        "configurations": recs,
        "stages": run.stages,
        "timings_s": timings,
        "workers": ex.describe(),
    }
