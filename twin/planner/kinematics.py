"""Arm kinematics: joint values from a direction and back, both branches.

Conventions (docs/conventions.md): world frame at the holder centre, z up; a direction is a unit
vector pointing from the sample towards the instrument. Each arm has two joints:

* ``rail`` (phi): azimuth of its carriage on the circular rail, unwrapped (the cable wrap
  limits it, so phi and phi + 2 pi are different joint values);
* ``incl`` (alpha): arm angle from the holder plane, measured on the carriage's side. Past
  pi/2 the arm swings over the zenith to the opposite side.

Forward: d = cos(alpha) (cos phi, sin phi, 0) + sin(alpha) (0, 0, 1).
Inverse: branch 0 is (phi = az, alpha = el), branch 1 is (phi = az + pi, alpha = pi - el).
At the zenith the azimuth is singular and phi is free.

Joint vectors q are ordered (camera_rail, camera_incl, light_rail, light_incl).
"""
from __future__ import annotations

import math

import numpy as np

from twin.errors import RigTwinError

TWO_PI = 2.0 * math.pi
# |cos(el)| below this counts as the zenith (azimuth undefined); 1e-9 rad of elevation.
ZENITH_EPS = 1e-9


def check_directions(d, name="direction") -> np.ndarray:
    """Validate an (..., 3) array of directions: finite, non-zero; returns them normalised."""
    d = np.asarray(d, dtype=float)
    if d.shape[-1:] != (3,):
        raise RigTwinError(f"{name}: expected shape (..., 3), got {d.shape}")
    if not np.all(np.isfinite(d)):
        raise RigTwinError(f"{name}: contains NaN or infinite values")
    n = np.linalg.norm(d, axis=-1, keepdims=True)
    if np.any(n < 1e-12):
        raise RigTwinError(f"{name}: contains a zero vector")
    return d / n


def direction_from_angles(az, el) -> np.ndarray:
    """Unit direction(s) from azimuth (from +x, counter-clockwise) and elevation, radians."""
    az, el = np.asarray(az, float), np.asarray(el, float)
    ce = np.cos(el)
    return np.stack([ce * np.cos(az), ce * np.sin(az), np.sin(el)], axis=-1)


def angles_from_direction(d):
    """(azimuth in (-pi, pi], elevation in [-pi/2, pi/2]) of direction(s); azimuth 0 at the zenith."""
    d = np.asarray(d, float)
    el = np.arcsin(np.clip(d[..., 2], -1.0, 1.0))
    az = np.where(np.hypot(d[..., 0], d[..., 1]) < ZENITH_EPS, 0.0, np.arctan2(d[..., 1], d[..., 0]))
    return az, el


def direction_from_arm_joints(phi, alpha) -> np.ndarray:
    """Forward kinematics of one arm: instrument direction from (rail, inclination), the rail
    angle being the direction's azimuth and the inclination its elevation."""
    return direction_from_angles(phi, alpha)


def directions_from_joints(q):
    """(view_dir, light_dir) from joint vector(s) q (..., 4)."""
    q = np.asarray(q, float)
    return direction_from_arm_joints(q[..., 0], q[..., 1]), direction_from_arm_joints(q[..., 2], q[..., 3])


def is_zenith(d) -> bool:
    d = np.asarray(d, float)
    return bool(math.hypot(d[0], d[1]) < ZENITH_EPS)


def arm_solutions(d, lower_phi, upper_phi, lower_alpha, upper_alpha, zenith_phis=None):
    """All joint solutions (phi, alpha, branch) of one arm for direction d within the limits.

    Every 2 pi wrap of phi inside the rail limits is a separate solution. At the zenith, phi is
    free: the candidates are ``zenith_phis`` (default: every 15 degrees over one turn), wrapped.
    Returns an array of shape (k, 3); k may be 0 (unreachable).
    """
    d = check_directions(d)
    az, el = (float(x) for x in angles_from_direction(d))
    out = []
    if is_zenith(d):
        bases = [(p, math.pi / 2, 0) for p in (zenith_phis if zenith_phis is not None
                                               else np.arange(24) * (TWO_PI / 24))]
    else:
        bases = [(az, el, 0), (az + math.pi, math.pi - el, 1)]
    for phi0, alpha, branch in bases:
        if not (lower_alpha - 1e-12 <= alpha <= upper_alpha + 1e-12):
            continue
        k_lo = math.ceil((lower_phi - phi0) / TWO_PI - 1e-12)
        k_hi = math.floor((upper_phi - phi0) / TWO_PI + 1e-12)
        for k in range(k_lo, k_hi + 1):
            out.append((phi0 + k * TWO_PI, alpha, branch))
    return np.array(out, dtype=float).reshape(-1, 3)


def carriage_gap_ok(q, min_gap: float) -> np.ndarray:
    """Non-crossing carriages: the light carriage stays counter-clockwise ahead of the camera
    carriage by an unwrapped angle in [min_gap, 2 pi - min_gap]."""
    q = np.asarray(q, float)
    delta = q[..., 2] - q[..., 0]
    return (delta >= min_gap - 1e-12) & (delta <= TWO_PI - min_gap + 1e-12)


def config_solutions(rig, view_dir, light_dir):
    """All joint vectors (k, 4) reaching (view_dir, light_dir) within the joint limits with the
    carriages apart, and the branch pair (k, 2) of each (0: direct, 1: over the zenith)."""
    lo, hi = rig.lower, rig.upper
    cam = arm_solutions(view_dir, lo[0], hi[0], lo[1], hi[1])
    lig = arm_solutions(light_dir, lo[2], hi[2], lo[3], hi[3])
    if len(cam) == 0 or len(lig) == 0:
        return np.zeros((0, 4)), np.zeros((0, 2), dtype=int)
    ci, li = np.meshgrid(np.arange(len(cam)), np.arange(len(lig)), indexing="ij")
    ci, li = ci.ravel(), li.ravel()
    q = np.column_stack([cam[ci, 0], cam[ci, 1], lig[li, 0], lig[li, 1]])
    branches = np.column_stack([cam[ci, 2], lig[li, 2]]).astype(int)
    ok = carriage_gap_ok(q, rig.min_carriage_gap)
    return q[ok], branches[ok]


def instrument_pose(rig, q, arm: str, joint_offsets=(0.0, 0.0, 0.0, 0.0), rail_offset=(0.0, 0.0)):
    """Pose of an instrument for joints q (rad) from the rig's kinematics: (C, R) with C its
    position (m) and R world-from-instrument (3x3, OpenCV axes: z along the optical / beam axis
    towards the rail centre, x along the rail's counter-clockwise tangent). Nominal by default;
    ``joint_offsets`` (added to q) and ``rail_offset`` (x, y of the rail centre, about which both
    instruments move on spheres of radius ``rig.arms[arm].distance``) model a mechanical error."""
    q = np.asarray(q, float) + np.asarray(joint_offsets, float)
    i = 0 if arm == "camera" else 2
    phi, alpha = q[i], q[i + 1]
    d = direction_from_arm_joints(phi, alpha)
    C = np.array([*rail_offset, 0.0]) + rig.arms[arm].distance * d
    z = -d
    x = np.array([-math.sin(phi), math.cos(phi), 0.0])
    y = np.cross(z, x)
    return C, np.column_stack([x, y, z])


def rvec_tvec(C, R):
    """OpenCV extrinsics (rvec, tvec) of a camera at C with world-from-camera R."""
    import cv2

    Rcw = R.T
    rvec, _ = cv2.Rodrigues(Rcw)
    return rvec.ravel(), -Rcw @ C


def camera_centre(R, t) -> np.ndarray:
    """World position (3,) of a camera with OpenCV extrinsics x_cam = R x_world + t (R
    camera-from-world, t the translation): C = -R^T t. The inverse of ``rvec_tvec``'s tvec."""
    return -np.asarray(R, float).T @ np.asarray(t, float).reshape(3)
