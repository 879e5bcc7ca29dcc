"""Camera optics of the twin: pinhole + Brown-Conrady distortion, instrument poses from the
joints, region of interest, vignetting and the f/22 diffraction blur.

Conventions (OpenCV, so that the pipeline's calibration code sees its own model):

* Camera frame: x right, y down, z forward (optical axis). ``R`` below is world-from-camera
  (its columns are the camera axes in the world frame), ``C`` the centre of projection.
* Pixel coordinates: the centre of pixel (row v, column u) is at (u, v), integers; the image
  spans [-0.5, W - 0.5] x [-0.5, H - 0.5]. Mitsuba's film puts pixel centres at i + 0.5: the
  renderer's sensor (twin.simulator.render) converts, so the one-point render test lands on
  ``cv2.projectPoints``.
* Distortion ``dist = (k1, k2, p1, p2, k3)`` maps undistorted normalised coordinates (x, y) =
  (X/Z, Y/Z) to distorted ones exactly as ``cv2.projectPoints``; ``undistort_normalized``
  inverts it by Newton's method to 1e-15.
* Scale: at ``scale`` s the image has round(8688 s) x round(5792 s) pixels of pitch 4.14 um / s;
  fx = fy = f / pitch * s (100 mm lens: 24155 px at s = 1, 37 um on the sample at 902 mm).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy import special

from twin.planner.kinematics import direction_from_arm_joints  # noqa: F401  (re-exported)
from twin.planner.kinematics import instrument_pose as kinematic_pose
from twin.planner.kinematics import rvec_tvec  # noqa: F401  (re-exported: OpenCV extrinsics of a pose)
from twin.lens import distort_normalized, undistort_normalized  # noqa: F401  (re-exported)


@dataclass(frozen=True)
class CameraModel:
    """Intrinsics at one rendered scale. Units: pixels of that scale."""
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple  # (k1, k2, p1, p2, k3), dimensionless, OpenCV order
    scale: float
    vignetting_corner: float  # fractional fall-off at the farthest corner (0: off)
    airy_radius_px: tuple | None  # first-zero radius of the Airy disc per channel (None: off)

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def image_size(self) -> tuple:
        return (self.width, self.height)

    def truth(self) -> dict:
        """The ``truth/camera.json`` record: K (3x3, this scale), dist [k1, k2, p1, p2, k3],
        image_size [W, H], plus the scale."""
        return {"K": self.K.tolist(), "dist": list(self.dist), "image_size": [self.width, self.height],
                "scale": self.scale}


def brown_from_ptlens(abc, width_px: int, height_px: int, f_px: float, n: int = 4000):
    """Radial Brown-Conrady (k1, k2, k3) closest to lensfun's ptlens curve
    Rd = Ru (a Ru^3 + b Ru^2 + c Ru + 1 - a - b - c), least squares over the frame (uniform in
    image area) with a free focal scale s: Rd / Ru ~ s (1 + k1 r^2 + k2 r^4 + k3 r^6).

    Assumptions: lensfun radii are normalised to half the shorter image side; the scale s
    (0.99 for the EF 100 mm) is dropped, i.e. absorbed in the nominal focal length. The ptlens
    curve has a term linear in R that even powers cannot follow: the twin's truth is the Brown
    model, and the fit residual (returned, full-resolution pixels) only says how close it is
    to the lensfun curve. Returns ((k1, k2, k3), max residual px, s)."""
    a, b, c = abc
    half_short = min(width_px, height_px) / 2
    R = np.sqrt(np.linspace(0, 1, n)) * math.hypot(width_px, height_px) / 2 / half_short
    ratio = a * R ** 3 + b * R ** 2 + c * R + 1 - a - b - c
    r = R * half_short / f_px  # normalised camera coordinate
    A = np.column_stack([np.ones_like(r), r ** 2, r ** 4, r ** 6])
    sol, *_ = np.linalg.lstsq(A, ratio, rcond=None)
    resid_px = np.max(np.abs(A @ sol - ratio) / sol[0] * R * half_short)
    return tuple(float(x) for x in sol[1:] / sol[0]), float(resid_px), float(sol[0])


def camera_model(rig, scene, scale: float) -> CameraModel:
    """The true camera at ``scale`` (1 = 8688 x 5792): focal length from the lens and pitch,
    principal point offset and distortion from the scene's optics section."""
    cam, o = rig.camera, scene.optics
    w, h = max(1, round(cam.width_px * scale)), max(1, round(cam.height_px * scale))
    f = cam.focal_length / cam.pixel_pitch * scale
    if o.distortion is None:
        (k1, k2, k3), _, _ = brown_from_ptlens(cam.distortion_ptlens, cam.width_px, cam.height_px,
                                            cam.focal_length / cam.pixel_pitch)
        dist = (k1, k2, o.tangential[0], o.tangential[1], k3)
    else:
        dist = tuple(o.distortion)
    cx = (w - 1) / 2 + o.principal_point_offset_px[0] * scale
    cy = (h - 1) / 2 + o.principal_point_offset_px[1] * scale
    airy = None
    if o.diffraction:
        airy = tuple(1.21967 * lam * cam.f_number / cam.pixel_pitch * scale for lam in o.wavelengths)
    return CameraModel(w, h, f, f, cx, cy, tuple(float(d) for d in dist), float(scale),
                       cam.vignetting_corner if o.vignetting else 0.0, airy)


# ---------------------------------------------------------------------------------------------
# poses


def instrument_pose(rig, scene, q, arm: str):
    """True pose of an instrument for the commanded joint vector q (rad): the rig's kinematics
    (twin.planner.kinematics.instrument_pose) with the scene's mechanical error (joint offsets added to
    q, the rail centre offset from the holder centre)."""
    return kinematic_pose(rig, q, arm, scene.mechanics.joint_offsets, scene.mechanics.rail_offset)


def camera_pose(rig, scene, q):
    return instrument_pose(rig, scene, q, "camera")


def project(cam: CameraModel, C, R, X) -> np.ndarray:
    """Pixel coordinates (n, 2) of world points X (n, 3) with ``cv2.projectPoints``."""
    import cv2

    rvec, tvec = rvec_tvec(C, R)
    p, _ = cv2.projectPoints(np.asarray(X, float).reshape(-1, 1, 3), rvec, tvec, cam.K, np.array(cam.dist))
    return p.reshape(-1, 2)


def pixel_rays(cam: CameraModel, C, R, uv) -> np.ndarray:
    """World directions (n, 3) of the rays through pixel coordinates uv (n, 2) (exact inverse
    of ``project``)."""
    uv = np.asarray(uv, float).reshape(-1, 2)
    xd = np.column_stack([(uv[:, 0] - cam.cx) / cam.fx, (uv[:, 1] - cam.cy) / cam.fy])
    xu = undistort_normalized(xd, cam.dist)
    d = np.column_stack([xu, np.ones(len(xu))]) @ R.T
    return d / np.linalg.norm(d, axis=1, keepdims=True)


# ---------------------------------------------------------------------------------------------
# region of interest


def square_polygon(half: float, z: float = 0.0, n: int = 65) -> np.ndarray:
    """World polygon (4n, 3) of the square |x|, |y| <= half at height z, edges sampled densely
    so that distortion bends them in the image as it bends the image of the square."""
    s = np.linspace(-half, half, n)
    e = np.full_like(s, half)
    xy = np.concatenate([np.column_stack([s, -e]), np.column_stack([e, s]), np.column_stack([s[::-1], e]),
                         np.column_stack([-e, s[::-1]])])
    return np.column_stack([xy, np.full(len(xy), z)])


def box_polygons(half: float, z0: float, z1: float, centre=(0.0, 0.0), n: int = 65) -> list:
    """World polygons of the box |x - cx|, |y - cy| <= half, z0 <= z <= z1: its bottom, its top
    and its four sides (edges sampled densely, as square_polygon); the union of their images is
    the box's image, for a region that must hold every point of a relief."""
    c = np.array([centre[0], centre[1], 0.0])
    polys = [square_polygon(half, z0, n) + c]
    if z1 > z0:
        polys.append(square_polygon(half, z1, n) + c)
        s = np.linspace(-half, half, n)
        zs = np.linspace(z0, z1, max(2, n // 8))
        for ax, sign in ((0, 1), (0, -1), (1, 1), (1, -1)):
            edge = np.zeros((n, 3))
            edge[:, ax], edge[:, 1 - ax] = sign * half, s
            lo, hi = edge + [0, 0, z0], (edge + [0, 0, z1])[::-1]
            up = np.zeros((len(zs), 3))
            up[:, ax], up[:, 1 - ax], up[:, 2] = sign * half, half, zs
            down = up[::-1].copy()
            down[:, 1 - ax] = -half
            polys.append(np.concatenate([lo, up, hi, down]) + c)
    return polys


def region_mask(cam: CameraModel, C, R, polygons, margin_px: float = 0.0) -> np.ndarray:
    """(H, W) bool: pixels whose centre lies (to cv2.fillPoly's 1/256 px) inside the image of any
    of the world polygons (each (n, 3)), grown by ``margin_px``. A polygon reaching behind the
    camera selects the whole image."""
    import cv2

    inside = np.zeros((cam.height, cam.width), np.uint8)
    for poly in polygons:
        poly = np.asarray(poly, float)
        if np.any((poly - C) @ R[:, 2] <= 1e-6):
            return np.ones((cam.height, cam.width), bool)
        uv = project(cam, C, R, poly)
        cv2.fillPoly(inside, [np.round(uv * 256).astype(np.int32)], 1, lineType=cv2.LINE_8, shift=8)
    inside = inside.astype(bool)
    if margin_px > 0:
        d = cv2.distanceTransform((~inside).astype(np.uint8), cv2.DIST_L2, 5)
        inside = d <= margin_px
    return inside


def dilate(mask: np.ndarray, radius_px: int) -> np.ndarray:
    import cv2

    if radius_px <= 0:
        return mask
    k = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * radius_px + 1, 2 * radius_px + 1))
    return cv2.dilate(mask.astype(np.uint8), k).astype(bool)


# ---------------------------------------------------------------------------------------------
# lens effects on the image


@lru_cache(maxsize=8)
def vignetting_map(cam: CameraModel) -> np.ndarray:
    """(H, W) relative illumination 1 - v (r / r_c)^2, r from the principal point, r_c its
    distance to the farthest image corner (v = 6 % at f/22, lensfun)."""
    vv, uu = np.mgrid[0:cam.height, 0:cam.width].astype(float)
    rc2 = max((x - cam.cx) ** 2 + (y - cam.cy) ** 2 for x in (-0.5, cam.width - 0.5) for y in (-0.5, cam.height - 0.5))
    v = (1.0 - cam.vignetting_corner * ((uu - cam.cx) ** 2 + (vv - cam.cy) ** 2) / rc2).astype(np.float32)
    v.flags.writeable = False  # cached: shared between calls
    return v


def airy_kernel(r0_px: float, rings: float = 4.0, supersample: int = 9) -> np.ndarray:
    """Airy PSF integrated over pixels: I(r) = (2 J1(x) / x)^2, x = 3.8317 r / r0, with r0 the
    first-zero radius (1.22 lambda N on the sensor, in pixels). Truncated at ``rings`` r0
    (about 95 % of the energy inside 4 r0) and normalised to sum 1."""
    R = max(1, int(math.ceil(rings * r0_px)))
    o = (np.arange(supersample) + 0.5) / supersample - 0.5
    g = np.arange(-R, R + 1)
    xs = (g[:, None] + o[None, :]).ravel()
    X, Y = np.meshgrid(xs, xs)
    r = np.hypot(X, Y)
    x = 3.831706 * r / r0_px
    with np.errstate(invalid="ignore", divide="ignore"):
        I = np.where(x < 1e-8, 1.0, (2 * special.j1(x) / x) ** 2)
    I[r > rings * r0_px] = 0.0
    k = I.reshape(2 * R + 1, supersample, 2 * R + 1, supersample).sum((1, 3))
    return (k / k.sum()).astype(np.float32)


def blur_radius_px(cam: CameraModel) -> int:
    """Half size of the largest diffraction kernel (0 without diffraction)."""
    if cam.airy_radius_px is None:
        return 0
    return max(1, int(math.ceil(4.0 * max(cam.airy_radius_px))))


@lru_cache(maxsize=8)
def _airy_terms(r0_px: float, tol: float = 1e-4) -> tuple:
    """The Airy kernel as a sum of separable terms (SVD), enough terms for a max error below
    ``tol`` of the peak: separable direct filtering costs O(rank x width) per pixel and, unlike
    OpenCV's DFT path for large kernels, gives each pixel the same value whatever else is in the
    image (region renders stay bit-identical to full frames)."""
    k = airy_kernel(r0_px).astype(np.float64)
    U, S, Vt = np.linalg.svd(k)
    for rank in range(1, len(S) + 1):
        if np.abs((U[:, :rank] * S[:rank]) @ Vt[:rank] - k).max() <= tol * k.max():
            break
    return tuple(((U[:, i] * S[i]).astype(np.float32), Vt[i].astype(np.float32)) for i in range(rank))


def apply_lens(img: np.ndarray, cam: CameraModel) -> np.ndarray:
    """Vignetting, then the per-channel Airy blur (zero outside the image). float32 in and out."""
    import cv2

    out = img * vignetting_map(cam)[..., None] if cam.vignetting_corner else img.copy()
    if cam.airy_radius_px is not None:
        for c, r0 in enumerate(cam.airy_radius_px):
            src = np.ascontiguousarray(out[..., c])
            acc = np.zeros_like(src)
            for ky, kx in _airy_terms(r0):
                acc += cv2.sepFilter2D(src, -1, kx, ky, borderType=cv2.BORDER_CONSTANT)
            out[..., c] = acc
    return out.astype(np.float32)
