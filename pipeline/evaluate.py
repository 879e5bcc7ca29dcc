"""`rigtwin evaluate`: every error of a processed BTF against the twin's ground truth.

Only this module reads ``CAPTURE_DIR/truth/``. The figures (EVAL_JSON keys, other tools read
them; ``EVAL_KEYS``):

- ``focal_rel_err``: |f_est - f_true| / f_true, the larger of x and y.
- ``principal_point_err_px``: |c_est - c_true| in full-resolution pixels (error at the rendered
  scale divided by the scale).
- ``reproj_rms_px``: the intrinsic calibration's RMS reprojection error (pixels at the rendered
  scale; OpenCV's figure).
- ``pose_rot_err_deg``, ``pose_trans_err_mm``: the largest over configurations of the angle of
  R_est R_true^T and of |C_est - C_true| (camera centres).
- ``frame_detect_failures``: configurations whose frame (pose) was not found.
- ``colour_deltaE2000_mean`` / ``_max``: CIEDE2000 of the ColorChecker patches after the colour
  model against their true colours (the affine model of the thesis; the other methods under
  ``colour_methods``).
- ``reflectance_rel_rms``: RMS(est - true) / RMS(true) of the rectified reflectance against the
  true reflectance (f cos theta_l, ``twin.simulator.render.true_reflectance``) over the samples' texels at
  every processed configuration, box-filtered over ``REFLECTANCE_BLOCK`` texels (the lens and
  the rendered pixel resolve about that; ``reflectance_rel_rms_texel`` is the unfiltered
  figure), on the texels that the true camera sees and the true light reaches over the true
  heightfield (pipeline.visibility): the truth is local reflection, without masking or shadows.
  The renders keep interreflection, which the truth lacks.
- ``registration_rms_texel``: where the rectified texture puts each true surface point: for
  every texel t that the true camera sees, its true 3D point (x, y, h_true) is seen at pixel
  p_true; the texture samples p_est(t) (estimated camera, estimated heightfield); the
  displacement J^-1 (p_true - p_est), J the pixels-per-texel Jacobian of the plane, in texels;
  RMS over the samples' visible texels and all configurations, grazing ones included.
  ``registration_rms_texel_planar``: the same with the planar rectification (h = 0).
  ``registration_by_elevation``: both per view-elevation band (``ELEVATION_BANDS_DEG``), with
  the band's ``reflectance_rel_rms`` (also alone in ``reflectance_by_elevation``).
- ``samples``: per sample (name from the scene, slot order) registration and reflectance per
  configuration and per band, and ``reliable_min_elevation_deg``: walking down from the highest
  view, where the sample's registration RMS first reaches half a texel, interpolated linearly
  in elevation between the last view under it and the first one over it
  (``reliable_min_view_elevation_deg``: that last view's own elevation; ``reliable_status``
  'lower_bound' when every view passed, then both are the lowest view, 'none' when the highest
  failed). ``reliable_min_elevation_deg`` at the top level: name -> that value.
- ``height_rms_texel``: RMS of the estimated minus true height over the samples' texels, in
  texel spacings (absolute heights above the sample plane; ``height_rms_texel_demeaned`` with
  each sample's mean offset removed).
- ``hdr_snr_gain_db``: from the processing manifest (merged against the best single exposure).
- ``timings_s``: per stage, from the manifest, plus ``evaluate``.
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from pipeline.btf_io import read_exr, read_height, read_manifest, texture_path
from pipeline.eval_report import write_report
from pipeline.grid import TexelGrid
from pipeline.visibility import visible_from
from twin import fileio
from twin.errors import RigTwinError
from twin.planner.kinematics import camera_centre
# the crossing rule lives with the plan's model, which predicts the same figure before the capture
from twin.planner.reliability import REGISTRATION_BOUND_TEXEL as RELIABLE_REGISTRATION_TEXEL
from twin.planner.reliability import reliable_min_elevation
from twin.session import session_sha256

EVAL_KEYS = ("focal_rel_err", "principal_point_err_px", "reproj_rms_px", "pose_rot_err_deg", "pose_trans_err_mm",
             "frame_detect_failures", "colour_deltaE2000_mean", "colour_deltaE2000_max", "reflectance_rel_rms",
             "registration_rms_texel", "registration_rms_texel_planar", "height_rms_texel", "hdr_snr_gain_db",
             "timings_s")
REFLECTANCE_BLOCK = 4          # texels (0.78 mm at the default 0.195 mm spacing)
ELEVATION_BANDS_DEG = (0, 15, 30, 45, 60, 75, 90.01)


def _load_json(path):
    return fileio.read_json(path)


def rotation_error_deg(R_a, R_b) -> float:
    c = (np.trace(np.asarray(R_a) @ np.asarray(R_b).T) - 1) / 2
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def camera_from_world(rvec, tvec):
    """(R_cw, C) of an OpenCV pose."""
    import cv2

    R, _ = cv2.Rodrigues(np.asarray(rvec, float).reshape(3, 1))
    return R, camera_centre(R, tvec)


def _project(points, K, dist, R_cw, t):
    import cv2

    rvec, _ = cv2.Rodrigues(np.asarray(R_cw, float))
    px, _ = cv2.projectPoints(points.reshape(-1, 1, 3).astype(np.float64), rvec, np.asarray(t, float).reshape(3, 1),
                              np.asarray(K, float), np.asarray(dist, float))
    return px.reshape(points.shape[:-1] + (2,))


def registration_error(grid, h_est, h_true, cam_est, cam_true, mask) -> np.ndarray:
    """Texel displacement |J^-1 (p_true - p_est)| at every texel of ``mask`` for one view;
    ``cam_*`` = (K, dist, R_cw, t); heights in texel units (None: plane). J is the
    pixels-per-texel Jacobian of the plane's mapping (the texture's parameterisation), by
    central differences; at a 5 deg view it stretches one pixel to about 11 texels along the
    view's azimuth, which is what a user of the texture sees."""
    e = registration_map(grid, h_est, h_true, cam_est, cam_true)
    return e[mask & np.isfinite(e)]


def registration_map(grid, h_est, h_true, cam_est, cam_true) -> np.ndarray:
    """(ny, nx) texel displacement of ``registration_error`` at every texel of the grid (NaN
    where the Jacobian is singular)."""
    p_true = _project(grid.points(h_true), *cam_true)
    p_est = _project(grid.points(h_est), *cam_est)
    p_plane = p_true if h_true is None else _project(grid.points(None), *cam_true)
    du_c, du_r = np.gradient(p_plane[..., 0], axis=1), np.gradient(p_plane[..., 0], axis=0)
    dv_c, dv_r = np.gradient(p_plane[..., 1], axis=1), np.gradient(p_plane[..., 1], axis=0)
    d = p_true - p_est
    det = du_c * dv_r - du_r * dv_c
    with np.errstate(divide="ignore", invalid="ignore"):
        tc = (dv_r * d[..., 0] - du_r * d[..., 1]) / det
        tr = (-dv_c * d[..., 0] + du_c * d[..., 1]) / det
    return np.hypot(tc, tr)


def block_mean(a, k):
    """Mean over k x k blocks of the first two axes (the trailing partial blocks dropped; k <= 1: ``a``)."""
    if k <= 1:
        return a
    ny, nx = (a.shape[0] // k) * k, (a.shape[1] // k) * k
    a = a[:ny, :nx]
    return a.reshape(ny // k, k, nx // k, k, *a.shape[2:]).mean(axis=(1, 3))


def true_height_map(truth, grid) -> tuple:
    """(true heights on the grid, texel units, NaN outside the samples' windows; the windows'
    mask) from a twin session's truth/height_s{i}.npy."""
    h_true = np.full(grid.shape, np.nan)
    samples = np.zeros(grid.shape, bool)
    for i, _w in enumerate(grid.windows):
        p = Path(truth) / f"height_s{i}.npy"
        if not p.exists():
            continue
        rs, cs = grid.sample_window(i)
        h = np.load(p)
        if h.shape != h_true[rs, cs].shape:
            raise RigTwinError(f"{p}: shape {h.shape} does not match the grid window {h_true[rs, cs].shape} "
                               f"(processed on a coarser grid? evaluate needs the full texel grid)")
        h_true[rs, cs] = h
        samples[rs, cs] = True
    return h_true, samples


def evaluate(capture_dir, btf_dir, report=None, progress=True) -> dict:
    """The EVAL_JSON dict (module docstring) of BTF_DIR against CAPTURE_DIR's truth."""
    from tqdm import tqdm

    t0 = time.perf_counter()
    cap, btf = Path(capture_dir), Path(btf_dir)
    truth = cap / "truth"
    if not truth.is_dir():
        raise RigTwinError(f"{capture_dir}: no truth/ folder (evaluate needs a twin capture)")
    man = read_manifest(btf)
    # lazy: the simulator's capture loads scipy and the renderer package; pipeline.process imports evaluate
    from twin.simulator.capture import truth_records

    want = man.get("session", {}).get("sha256")
    have = session_sha256(cap)
    if want != have:
        raise RigTwinError(f"{btf / 'manifest.json'}: made from another session (sha256 {str(want)[:12]}), not from "
                           f"{cap} ({have[:12]}): process this session into a new BTF_DIR")
    cam_t = _load_json(truth / "camera.json")
    records = {r["id"]: r for r in truth_records(truth)}
    grid = TexelGrid.from_dict(man["grid"])
    calib = man.get("calibration", {})
    intr = calib.get("intrinsics")
    if intr is None:
        raise RigTwinError(f"{btf / 'manifest.json'}: no calibration.intrinsics")
    K_e, dist_e = np.asarray(intr["K"], float), np.asarray(intr["dist"], float)
    K_t, dist_t, scale = np.asarray(cam_t["K"], float), np.asarray(cam_t["dist"], float), float(cam_t["scale"])
    out = {
        "focal_rel_err": float(max(abs(K_e[0, 0] / K_t[0, 0] - 1), abs(K_e[1, 1] / K_t[1, 1] - 1))),
        "principal_point_err_px": float(np.hypot(K_e[0, 2] - K_t[0, 2], K_e[1, 2] - K_t[1, 2]) / scale),
        "reproj_rms_px": float(intr["rms_px"]),
    }

    h_true, samples = true_height_map(truth, grid)
    h_est = read_height(btf)
    if h_est is not None:
        d = (h_est - h_true)[samples]
        out["height_rms_texel"] = float(np.sqrt(np.nanmean(d ** 2)))
        per = []
        for i in range(len(grid.windows)):
            rs, cs = grid.sample_window(i)
            dd = (h_est - h_true)[rs, cs]
            per.append(float(np.sqrt(np.nanmean((dd - np.nanmean(dd)) ** 2))))
        out["height_rms_texel_demeaned"] = float(np.sqrt(np.mean(np.square(per))))
        out["height_rms_texel_per_sample"] = [float(np.sqrt(np.nanmean(((h_est - h_true)[grid.sample_window(i)]) ** 2)))
                                              for i in range(len(grid.windows))]
    else:
        out["height_rms_texel"] = None
    h_fill = np.where(samples, h_true, 0.0)

    rot, trans, failures = [], [], []
    reg, reg_planar = [], []
    sq_err = sq_true = sq_err_t = sq_true_t = 0.0
    per_config = []
    cfgs = man["configurations"]
    for rec in tqdm(cfgs, desc="evaluate", unit="config", disable=not progress, leave=False):
        cid = rec["id"]
        tr = records.get(cid)
        if tr is None:
            raise RigTwinError(f"{btf / 'manifest.json'}: configuration {cid} is not in {truth / 'configurations'}")
        if rec.get("pose") is None:
            failures.append({"id": cid, "reason": rec.get("frame", {}).get("reason", "no pose")})
            continue
        R_wc_t, C_t = np.asarray(tr["poses"]["camera"]["R"]), np.asarray(tr["poses"]["camera"]["C"])
        R_cw_t = R_wc_t.T
        t_t = -R_cw_t @ C_t
        R_cw_e, C_e = camera_from_world(rec["pose"]["rvec"], rec["pose"]["tvec"])
        rot.append(rotation_error_deg(R_cw_e, R_cw_t))
        trans.append(float(np.linalg.norm(C_e - C_t) * 1e3))
        cam_e = (K_e, dist_e, R_cw_e, np.asarray(rec["pose"]["tvec"], float))
        cam_tr = (K_t, dist_t, R_cw_t, t_t)
        seen = visible_from(h_fill, grid, C_t) & samples
        lit = visible_from(h_fill, grid, np.asarray(tr["poses"]["light"]["C"])) & seen
        m_h = registration_map(grid, h_est if h_est is not None else None, h_fill, cam_e, cam_tr)
        m_p = registration_map(grid, None, h_fill, cam_e, cam_tr)
        e_h, e_p = m_h[seen & np.isfinite(m_h)], m_p[seen & np.isfinite(m_p)]
        reg.append(e_h)
        reg_planar.append(e_p)
        reg_s = []
        for i in range(len(grid.windows)):
            w = grid.sample_window(i)
            ok_s = seen[w] & np.isfinite(m_h[w])
            reg_s.append(float(np.sqrt(np.mean(m_h[w][ok_s] ** 2))) if ok_s.any() else None)
        el = math.degrees(math.asin(max(-1.0, min(1.0, tr["view_dir"][2]))))
        row = {"id": cid, "view_elevation_deg": el, "light_elevation_deg":
               math.degrees(math.asin(max(-1.0, min(1.0, tr["light_dir"][2])))),
               "pose_rot_err_deg": rot[-1], "pose_trans_err_mm": trans[-1],
               "registration_rms_texel": float(np.sqrt(np.mean(e_h ** 2))),
               "registration_rms_texel_planar": float(np.sqrt(np.mean(e_p ** 2))),
               "registration_rms_texel_per_sample": reg_s,
               "visible_fraction": float(seen.sum() / samples.sum()), "lit_fraction": float(lit.sum() / samples.sum())}
        p = truth / "reflectance" / f"c{cid:04d}.npz"
        if rec.get("name") and p.exists():
            tex = read_exr(texture_path(btf, rec)).astype(np.float64)
            with np.load(p) as z:
                e2 = t2 = e2t = t2t = 0.0
                s_est, s_true = np.zeros(3), np.zeros(3)  # the texture's overall scale per channel
                refl_s = [None] * len(grid.windows)
                for i in range(len(grid.windows)):
                    if f"s{i}" not in z:
                        continue
                    true = z[f"s{i}"].astype(np.float64)
                    est = tex[grid.sample_window(i)]
                    ok = np.isfinite(est).all(-1) & lit[grid.sample_window(i)]
                    dt = np.where(ok[..., None], est - true, 0.0)
                    e2t += float((dt ** 2).sum())
                    s_est += np.where(ok[..., None], est, 0.0).sum((0, 1))
                    s_true += np.where(ok[..., None], true, 0.0).sum((0, 1))
                    t2t += float((np.where(ok[..., None], true, 0.0) ** 2).sum())
                    # box filter: a block counts when all its texels are finite
                    okb = block_mean(ok.astype(float), REFLECTANCE_BLOCK) > 0.999
                    eb = block_mean(np.where(ok[..., None], est, 0.0), REFLECTANCE_BLOCK)
                    tb = block_mean(true, REFLECTANCE_BLOCK)
                    e2_i, t2_i = float(((eb - tb)[okb] ** 2).sum()), float((tb[okb] ** 2).sum())
                    e2, t2 = e2 + e2_i, t2 + t2_i
                    refl_s[i] = [e2_i, t2_i]
            sq_err, sq_true, sq_err_t, sq_true_t = sq_err + e2, sq_true + t2, sq_err_t + e2t, sq_true_t + t2t
            row["reflectance_rel_rms"] = math.sqrt(e2 / t2) if t2 > 0 else None
            row["reflectance_rel_rms_texel"] = math.sqrt(e2t / t2t) if t2t > 0 else None
            row["reflectance_sq_per_sample"] = refl_s  # [sum sq error, sum sq true] (4-texel blocks)
            row["reflectance_sq"] = [e2, t2]
            # sum(est) / sum(true) per channel over the lit texels: the scale a drifting light shifts
            row["reflectance_gain_rgb"] = [float(a / b) if b > 0 else None for a, b in zip(s_est, s_true)]
        per_config.append(row)

    out["pose_rot_err_deg"] = float(max(rot)) if rot else None
    out["pose_trans_err_mm"] = float(max(trans)) if trans else None
    out["frame_detect_failures"] = len(failures)
    out["frame_detect_failure_list"] = failures
    col = calib.get("colour", {})
    out["colour_deltaE2000_mean"] = col.get("deltaE2000_mean")
    out["colour_deltaE2000_max"] = col.get("deltaE2000_max")
    out["colour_methods"] = col.get("methods", {})
    out["reflectance_rel_rms"] = math.sqrt(sq_err / sq_true) if sq_true > 0 else None
    out["reflectance_rel_rms_texel"] = math.sqrt(sq_err_t / sq_true_t) if sq_true_t > 0 else None
    out["reflectance_block_texels"] = REFLECTANCE_BLOCK
    allr = np.concatenate(reg) if reg else np.array([])
    allp = np.concatenate(reg_planar) if reg_planar else np.array([])
    out["registration_rms_texel"] = float(np.sqrt(np.mean(allr ** 2))) if allr.size else None
    out["registration_rms_texel_planar"] = float(np.sqrt(np.mean(allp ** 2))) if allp.size else None
    out["registration_by_elevation"] = elevation_bands(per_config, reg, reg_planar)
    out["reflectance_by_elevation"] = [{k: b[k] for k in ("elevation_deg", "n", "reflectance_rel_rms")}
                                       for b in out["registration_by_elevation"]]
    names = _sample_names(truth, len(grid.windows))
    out["samples"] = per_sample_figures(per_config, names)
    out["reliable_min_elevation_deg"] = {s["name"]: s["reliable_min_elevation_deg"] for s in out["samples"]}
    out["hdr_snr_gain_db"] = man.get("hdr", {}).get("snr_gain_db")
    timings = dict(man.get("timings_s", {}))
    timings["evaluate"] = time.perf_counter() - t0
    out["timings_s"] = timings
    out["per_configuration"] = per_config
    if report is not None:
        write_report(report, out, capture_dir=cap, btf_dir=btf, grid=grid, keys=EVAL_KEYS)
        out["timings_s"]["evaluate"] = time.perf_counter() - t0
    return out


def _rms_sq(pairs):
    """sqrt(sum e^2 / sum t^2) of [e2, t2] pairs (None entries skipped); None when nothing counted."""
    e2 = sum(p[0] for p in pairs if p is not None)
    t2 = sum(p[1] for p in pairs if p is not None)
    return math.sqrt(e2 / t2) if t2 > 0 else None


def elevation_bands(per_config, reg, reg_planar, bands_deg=ELEVATION_BANDS_DEG) -> list:
    """Per view-elevation band [lo, hi) of ``bands_deg``: registration RMS (heightfield and
    planar, pooled over the band's texels) and reflectance relative RMS (4-texel blocks, pooled
    sums of squares); bands without a configuration are left out."""
    els = [r["view_elevation_deg"] for r in per_config]
    out = []
    for lo, hi in zip(bands_deg[:-1], bands_deg[1:]):
        sel = [k for k, e in enumerate(els) if lo <= e < hi]
        if not sel:
            continue
        rh = np.concatenate([reg[k] for k in sel])
        rp = np.concatenate([reg_planar[k] for k in sel])
        out.append({"elevation_deg": [lo, min(hi, 90.0)], "n": len(sel),
                    "registration_rms_texel": float(np.sqrt(np.mean(rh ** 2))) if rh.size else None,
                    "registration_rms_texel_planar": float(np.sqrt(np.mean(rp ** 2))) if rp.size else None,
                    "reflectance_rel_rms": _rms_sq([per_config[k].get("reflectance_sq") for k in sel])})
    return out


def _sample_names(truth: Path, n: int) -> list:
    """The samples' names from the scene the truth names (in slot order, as the grid's windows),
    else s0, s1, ..."""
    import yaml

    names = [f"s{i}" for i in range(n)]
    try:
        tw = _load_json(truth / "twin.json")
        sc = yaml.safe_load(Path(tw["scene"]).read_text())
        got = [x["name"] for x in sorted(sc.get("samples", []), key=lambda x: int(x["slot"]))]
    except (OSError, KeyError, TypeError, ValueError, yaml.YAMLError, RigTwinError):
        return names
    return got if len(got) == n else names


def per_sample_figures(per_config, names) -> list:
    """Per sample: registration and reflectance per configuration's view elevation, per band, and
    ``reliable_min_elevation_deg`` (``reliable_min_elevation``)."""
    out = []
    els = [r["view_elevation_deg"] for r in per_config]
    for i, name in enumerate(names):
        regs = [(r.get("registration_rms_texel_per_sample") or [None] * len(names))[i] for r in per_config]
        refl = [(r.get("reflectance_sq_per_sample") or [None] * len(names))[i] for r in per_config]
        lo, status = reliable_min_elevation(els, regs, interpolate=True)
        lo_view, _ = reliable_min_elevation(els, regs)
        bands = []
        for b0, b1 in zip(ELEVATION_BANDS_DEG[:-1], ELEVATION_BANDS_DEG[1:]):
            sel = [k for k, e in enumerate(els) if b0 <= e < b1]
            rs = [regs[k] for k in sel if regs[k] is not None]
            if sel:
                bands.append({"elevation_deg": [b0, min(b1, 90.0)], "n": len(sel),
                              "registration_rms_texel": float(np.sqrt(np.mean(np.square(rs)))) if rs else None,
                              "reflectance_rel_rms": _rms_sq([refl[k] for k in sel])})
        out.append({"index": i, "name": name, "reliable_min_elevation_deg": lo, "reliable_status": status,
                    "reliable_min_view_elevation_deg": lo_view,
                    "reflectance_rel_rms": _rms_sq(refl), "by_elevation": bands,
                    "by_configuration": [{"view_elevation_deg": e, "registration_rms_texel": r,
                                          "reflectance_rel_rms": _rms_sq([q])} for e, r, q in zip(els, regs, refl)]})
    return out


def write_eval(path, ev: dict):
    fileio.write_json(path, ev)
