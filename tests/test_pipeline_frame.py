"""Frame targets and pose (pipeline/frame.py) on drawn views: detection against the exact
projected-ellipse centroids, pose against the truth, the ellipse-centre bias correction, green
blobs inside the sample region, grazing views, and a frame that is not there."""
import math

import numpy as np
import pytest

from pipeline.frame import (FrameError, FrameTargets, detect_frame_targets, estimate_pose, outline_centroids,
                            pose_errors, project_points)

W, H, F = 1086, 724, 3019.32  # the twin's camera at scale 1/8
K = np.array([[F, 0, 544.25], [0, F, 360.4], [0, 0, 1.0]])
DIST = np.array([0.3, -2.0, 2e-4, -1.5e-4, 0.0])
SS = 4
GREEN, ALU = np.array([0.2, 0.8, 0.25]), np.array([0.05, 0.09, 0.05])  # camera RGB: G ~ 1.9 mean(R, B) on grey


def _camera_distance():
    from twin.planner.rig import load_rig

    return load_rig().arms["camera"].distance  # the rig description's (902 mm)


CAM_D = _camera_distance()


@pytest.fixture(scope="module")
def targets():
    from twin.simulator.scene import load_scene

    return FrameTargets.from_scene(load_scene())


def _pose(az_deg, el_deg, dist_m=CAM_D, roll=0.0):
    """rvec, tvec of a camera at azimuth/elevation looking at the holder centre (twin axes)."""
    import cv2

    az, el = math.radians(az_deg), math.radians(el_deg)
    d = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    C = dist_m * d
    z = -d
    x = np.array([-math.sin(az), math.cos(az), 0.0])
    y = np.cross(z, x)
    R = np.column_stack([x, y, z])
    rv, _ = cv2.Rodrigues(R.T)
    return rv.ravel(), -R.T @ C, C, R


def _draw(targets, rvec, tvec, extra_blobs=(), noise=0.0, rng=None):
    """Linear camera-RGB view: a dark aluminium square frame (160 mm) with the green targets,
    each pixel the mean of SS x SS sub-pixels; extra_blobs: world (x, y, semi-axis) green discs."""
    import cv2

    Ks = K.copy()
    Ks[:2] *= SS
    Ks[:2, 2] += (SS - 1) / 2
    img = np.zeros((H * SS, W * SS, 3), np.float32)

    def fill(P, col):
        uv = project_points(P, Ks, DIST, rvec, tvec)
        cv2.fillPoly(img, [np.round(uv * 256).astype(np.int32)], tuple(float(c) for c in col), cv2.LINE_8, 8)

    s = np.linspace(-0.08, 0.08, 80)
    e = np.full_like(s, 0.08)
    sq = np.concatenate([np.column_stack([s, -e]), np.column_stack([e, s]), np.column_stack([s[::-1], e]),
                         np.column_stack([-e, s[::-1]])])
    fill(np.column_stack([sq, np.full(len(sq), 0.0005)]), ALU)
    for o in targets.outlines(128):
        fill(o, GREEN)
    th = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    for x, y, r in extra_blobs:
        fill(np.column_stack([x + r * np.cos(th), y + r * np.sin(th), np.zeros(64)]), GREEN)
    out = img.reshape(H, SS, W, SS, 3).mean((1, 3))
    if noise:
        out = out + rng.normal(0, noise, out.shape).astype(np.float32)
    return out


def _true_centroids(targets, rvec, tvec):
    return outline_centroids(project_points(targets.outlines(512), K, DIST, rvec, tvec))


@pytest.mark.parametrize("az, el", [(0, 85), (30, 45), (200, 20)])
def test_detection_and_pose(targets, az, el, rng):
    rv, tv, C, R = _pose(az, el)
    img = _draw(targets, rv, tv, noise=0.002, rng=rng)
    # the prior: a nominal pose 0.3 deg off in azimuth (a few px), as from the commanded joints
    nominal = _pose(az + 0.3, el - 0.2)[:2]
    det = detect_frame_targets(img, K, DIST, targets=targets, distance_m=CAM_D, nominal=nominal)
    assert det.ok and det.n_found == 12, det.status
    # centroid of the area-integrated ellipse: exact up to the drawing's quantisation and the
    # noise (0.002 against a 0.6 contrast): a few hundredths of a pixel
    err = np.hypot(*(det.centres - _true_centroids(targets, rv, tv)).T)
    assert err.max() < 0.06
    rvec, tvec, rms, n = estimate_pose(det.centres, targets.world, K, DIST, correct_ellipse_bias=True, targets=targets)
    ang, dC = pose_errors(rvec, tvec, C, R)
    assert n == 12 and rms < 0.06
    # 0.03 px on targets 130 mm apart at 0.9 m: centre ~ 0.1-0.5 mm; near-frontal views couple
    # the camera's tilt with its lateral position (rotation ~ dC / 0.9 m), so the rotation bound
    # is the issue's 0.05 deg rather than the oblique views' ~0.01 deg
    assert math.degrees(ang) < 0.05 and dC < 0.8e-3


def test_without_prior_up_to_the_frame_symmetry(targets):
    rv, tv, C, R = _pose(30, 45)
    det = detect_frame_targets(_draw(targets, rv, tv), K, DIST, targets=targets, distance_m=CAM_D)
    assert det.ok and det.symmetric_ambiguity and det.n_found == 12
    truth = _true_centroids(targets, rv, tv)
    # the labels are one of the 4 rotations by 3 targets (90 degrees) of the true ones
    best = min(np.hypot(*(np.roll(det.centres, 3 * k, 0) - truth).T).max() for k in range(4))
    assert best < 0.06


def test_ellipse_bias_correction_removes_the_perspective_offset(targets):
    # full-resolution camera at 0.5 m and 40 deg elevation: the projected-ellipse centroids are
    # up to ~1 px from the projected centres; with exact centroids as measurements the
    # corrected pose is exact, the uncorrected one is not
    Kf = np.array([[24155.0, 0, 4343.5], [0, 24155.0, 2895.5], [0, 0, 1]])
    rv, tv, C, R = _pose(10, 40, dist_m=0.5)
    meas = outline_centroids(project_points(targets.outlines(512), Kf, np.zeros(5), rv, tv))
    bias = np.hypot(*(meas - project_points(targets.world, Kf, np.zeros(5), rv, tv)).T)
    assert bias.max() > 0.3
    raw = pose_errors(*estimate_pose(meas, targets.world, Kf, np.zeros(5))[:2], C, R)
    cor = pose_errors(*estimate_pose(meas, targets.world, Kf, np.zeros(5), correct_ellipse_bias=True,
                                     targets=targets)[:2], C, R)
    # the correction's limit is the 512-gon outline (centroid error << 1e-3 px)
    assert cor[1] < 0.05 * raw[1] and cor[1] < 2e-6


def test_green_blobs_in_the_sample_region_are_not_targets(targets):
    # a textile with green blobs (the thesis's warning): some target-sized, some larger, all
    # inside the aperture (|x|, |y| < 50 mm)
    rv, tv, C, R = _pose(60, 55)
    blobs = [(0.0, 0.0, 0.003), (0.03, -0.02, 0.0035), (-0.04, 0.035, 0.003), (0.02, 0.04, 0.008)]
    img = _draw(targets, rv, tv, extra_blobs=blobs)
    truth = _true_centroids(targets, rv, tv)
    det = detect_frame_targets(img, K, DIST, targets=targets, distance_m=CAM_D, nominal=_pose(60.3, 55)[:2])
    assert det.ok and det.n_found == 12
    assert np.hypot(*(det.centres - truth).T).max() < 0.06
    assert len(det.rejected) >= len(blobs)  # every blob is listed with its reason
    # without the prior the geometric search must not pick them either
    det2 = detect_frame_targets(img, K, DIST, targets=targets, distance_m=CAM_D)
    assert det2.ok
    assert min(np.hypot(*(np.roll(det2.centres, 3 * k, 0) - truth).T).max() for k in range(4)) < 0.06


@pytest.mark.parametrize("el", [5, 8])
def test_grazing_views(targets, el):
    # at 5-8 deg the minor axes of the ellipses are 0.7-1.2 px at this scale: detection still
    # assigns the targets (near and far rows merge with nothing), with a looser centre error
    rv, tv, C, R = _pose(20, el)
    img = _draw(targets, rv, tv)
    det = detect_frame_targets(img, K, DIST, targets=targets, distance_m=CAM_D, nominal=_pose(20.3, el + 0.1)[:2])
    assert det.ok, det.reason
    assert det.n_found >= 9
    ok = np.isfinite(det.centres[:, 0])
    assert np.hypot(*(det.centres[ok] - _true_centroids(targets, rv, tv)[ok]).T).max() < 0.3
    rvec, tvec, rms, n = estimate_pose(det.centres, targets.world, K, DIST)
    assert math.degrees(pose_errors(rvec, tvec, C, R)[0]) < 0.2


def test_missing_frame_is_reported(targets):
    dark = np.full((H, W, 3), 0.01, np.float32) * [1.0, 1.9, 1.0]
    det = detect_frame_targets(dark.astype(np.float32), K, DIST, targets=targets, distance_m=CAM_D,
                               nominal=_pose(0, 60)[:2])
    assert not det.ok and "frame not found" in det.reason and np.all(np.isnan(det.centres))
    with pytest.raises(FrameError, match="at least 4"):
        estimate_pose(det.centres, targets.world, K, DIST)
