"""The textures' blur from the rig's description and its inverse (pipeline.blur), and the
photometric refinement's slopes deblurred by it (pipeline.photometric.refine_btf_height)."""
import math

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from pipeline.blur import BILINEAR_VAR_PX2, deblur_gaussian, demosaic_var_px, image_blur_var_px, texel_blur_cov
from pipeline.grid import TexelGrid
from twin.errors import RigTwinError


@pytest.mark.parametrize("f, tol", [(0.05, 1e-3), (0.15, 5e-3)])
def test_the_demosaicing_blur_is_the_measured_one(f, tol):
    """A cosine across the CFA's columns, demosaiced (bilinear) to grey: its amplitude against a
    Gaussian of demosaic_var_px's second moment, exp(-2 pi^2 var f^2). Measured 0.97961 / model
    0.97965 at 0.05 cycles per px, 0.8282 / 0.8311 at 0.15 (the bilinear kernel is not a Gaussian:
    the two part at the fourth order in f, hence the wider bound)."""
    from pipeline.raw import demosaic

    var = demosaic_var_px("RGGB", "bilinear")
    assert var == pytest.approx(5 / 12, abs=1e-6)
    n = 240
    x = np.arange(n)
    g = demosaic(np.tile(np.cos(2 * np.pi * f * x), (n, 1)).astype(np.float32) + 2.0, "RGGB", "bilinear").mean(-1)
    xx = x[n // 4:3 * n // 4]
    A = np.column_stack([np.cos(2 * np.pi * f * xx), np.sin(2 * np.pi * f * xx), np.ones_like(xx, float)])
    c = np.linalg.lstsq(A, g[n // 4:3 * n // 4, n // 4:3 * n // 4].mean(0), rcond=None)[0]
    assert math.hypot(c[0], c[1]) == pytest.approx(math.exp(-2 * np.pi ** 2 * var * f * f), abs=tol)


def test_image_blur_adds_diffraction_pixel_and_demosaicing():
    from twin.planner.rig import load_rig

    cam = load_rig().camera  # 4.14 um pixels, 8688 wide, f/22
    full = image_blur_var_px(cam, cam.width_px, "bilinear")
    quarter = image_blur_var_px(cam, cam.width_px // 4, "bilinear")
    diff_full = (0.42 * 550e-9 * cam.f_number / cam.pixel_pitch) ** 2  # (1.23 px)^2 at full scale
    assert full == pytest.approx(diff_full + 1 / 12 + 5 / 12, rel=1e-6)
    assert quarter == pytest.approx(diff_full / 16 + 1 / 12 + 5 / 12, rel=1e-6)  # 2172 px: exactly a quarter
    with pytest.raises(RigTwinError, match="image_width"):
        image_blur_var_px(cam, 0, "bilinear")


def _camera_over(grid, row, col, dist_m, elev_deg, f_px):
    """A pinhole camera (K, rvec, tvec) looking at texel (row, col) from ``elev_deg`` above the
    plane in the x-z plane, ``dist_m`` away."""
    import cv2

    c = np.array([grid.x0 + col * grid.spacing, grid.y0 + row * grid.spacing, 0.0])
    e = math.radians(elev_deg)
    centre = c + dist_m * np.array([math.cos(e), 0.0, math.sin(e)])
    z = (c - centre) / dist_m  # optical axis
    xcam = np.array([0.0, 1.0, 0.0])  # image columns along the plane's y (across the tilt)
    ycam = np.cross(z, xcam)
    R = np.stack([xcam, ycam, z])  # camera-from-world rows
    rvec, _ = cv2.Rodrigues(R)
    K = np.array([[f_px, 0, 500.0], [0, f_px, 400.0], [0, 0, 1]])
    return K, rvec.ravel(), -R @ centre


def test_texel_blur_cov_frontal_and_tilted():
    """Frontal: s px per texel gives (var + 1/6) / s^2 on both axes. At 30 deg of elevation the
    texel shrinks by sin 30 along the tilt (the grid's x here): that axis's variance 4 x."""
    grid = TexelGrid(0.0, 0.0, 1e-4, 64, 64, ((0, 64, 0, 64),))
    var, s = 0.6, 1.3
    f_px = s * 0.9 / grid.spacing  # s px per texel at 0.9 m
    for elev, gx in ((90.0, 1.0), (30.0, 4.0)):
        K, rvec, tvec = _camera_over(grid, 32, 32, 0.9, elev, f_px)
        C = texel_blur_cov(var, K, np.zeros(5), rvec, tvec, grid, 32, 32)
        # perspective across one forward-differenced texel at 0.9 m: measured 1.9e-4 at 30 deg
        assert C[0, 0] == pytest.approx((var + BILINEAR_VAR_PX2) / s ** 2 * gx, rel=5e-4)
        assert C[1, 1] == pytest.approx((var + BILINEAR_VAR_PX2) / s ** 2, rel=5e-4)
        assert abs(C[0, 1]) < 1e-6 * C[1, 1]  # the tilt is along x: no cross term (measured 0)
    K, rvec, tvec = _camera_over(grid, 32, 32, 0.9, 90.0, f_px)
    with pytest.raises(RigTwinError, match="does not project"):
        texel_blur_cov(var, K, np.zeros(5), rvec, -tvec, grid, 32, 32)  # the plane behind the camera


def test_deblur_restores_a_blurred_relief_and_bounds_the_gain():
    r, c = np.mgrid[0:96, 0:80].astype(float)
    h = np.sin(2 * np.pi * c / 9.0) + 0.5 * np.cos(2 * np.pi * r / 6.0) + 0.3
    sx, sy = 1.0, 0.7
    b = gaussian_filter(h, (sy, sx), mode="reflect")
    d = deblur_gaussian(b, np.diag([sx ** 2, sy ** 2]), max_gain=20.0)
    inner = (slice(8, -8), slice(8, -8))  # the reflect padding differs from the periodic relief at the edges
    before = np.sqrt(np.mean((b - h)[inner] ** 2))
    after = np.sqrt(np.mean((d - h)[inner] ** 2))
    assert before > 0.1 and after < 0.15 * before  # measured: 0.174 -> 0.0067
    # the mean is kept: a constant exactly, a relief's window to the padding's edge effects
    assert deblur_gaussian(np.full((20, 30), 0.7), np.eye(2), max_gain=4.0) == pytest.approx(np.full((20, 30), 0.7), abs=1e-9)
    assert d.mean() == pytest.approx(b.mean(), abs=0.01)
    # the gain of a cosine (fitted on the inner part) peaks at max_gain (1 + eps): H = sqrt(eps),
    # f = 0.1616 cycles per texel for a variance of 4 and max_gain 4; beyond it the gain falls
    cc = np.arange(128.0)
    inner_c = slice(24, -24)
    gains = []
    for f in (0.05, 0.1, 0.1616, 0.2, 0.3):
        row = np.cos(2 * np.pi * f * cc)
        out = deblur_gaussian(np.tile(row, (32, 1)), np.eye(2) * 4.0, max_gain=4.0)[16]
        A = np.column_stack([np.cos(2 * np.pi * f * cc), np.sin(2 * np.pi * f * cc)])[inner_c]
        gains.append(float(np.hypot(*np.linalg.lstsq(A, out[inner_c], rcond=None)[0])))
    # measured 4.0619 against 4.0625: the fit over a finite inner part, 2e-3 for its leakage
    assert gains[2] == pytest.approx(4.0 * (1 + 1 / 64), rel=2e-3)
    assert max(gains) <= 4.0 * (1 + 1 / 64) * 1.002 and gains[-1] < 1.0
    with pytest.raises(RigTwinError, match="max_gain"):
        deblur_gaussian(b, np.eye(2), max_gain=0.5)
    with pytest.raises(RigTwinError, match="finite"):
        deblur_gaussian(np.full((4, 4), np.nan), np.eye(2), max_gain=2.0)


def test_refinement_with_the_textures_blur_recovers_more_relief(tmp_path):
    """Lambertian textures of a relief of 3-texel grooves, blurred by a Gaussian of 1 texel (what a
    frontal camera of var_px + 1/6 = s^2 px^2 at s px per texel gives): the refinement from the
    flattened stereo heights with the blur divided out lands closer to the truth than without."""
    from pipeline.btf_io import write_exr
    from pipeline.photometric import refine_btf_height
    def unit(el, az):
        e, a = math.radians(el), math.radians(az)
        return np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])

    lights = [unit(e, a) for e, a in [(70, 0), (55, 70), (60, 150), (45, 220), (50, 300), (35, 30)]]
    views = [unit(50, a + 30) for a in (0, 70, 150, 220, 300, 30)]  # off the mirror cone
    ny, nx = 64, 64
    r, cc = np.mgrid[0:ny, 0:nx].astype(float)
    h = 1.2 * np.sin(2 * np.pi * cc / 7.0) + 0.6 * np.sin(2 * np.pi * r / 5.0)
    hc, hr = np.gradient(h, axis=1), np.gradient(h, axis=0)
    n = np.stack([-hc, -hr, np.ones_like(h)], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    T = np.stack([gaussian_filter(np.clip(n @ l, 0, None) * 0.5 / np.pi, 1.0, mode="reflect") for l in lights])
    grid = TexelGrid(0.0, 0.0, 1e-4, nx, ny, ((0, ny, 0, nx),))
    s = 1.3
    K, rvec, tvec = _camera_over(grid, ny / 2, nx / 2, 0.9, 90.0, s * 0.9 / grid.spacing)
    (tmp_path / "textures").mkdir()
    recs = []
    for k, (l, v) in enumerate(zip(lights, views)):  # the pose gives the blur only
        write_exr(tmp_path / "textures" / f"c{k}.exr", np.repeat(T[k][..., None], 3, -1).astype(np.float32))
        recs.append({"id": k, "name": f"c{k}", "light_dir": l.tolist(), "view_dir": v.tolist(),
                     "pose": {"rvec": rvec.tolist(), "tvec": tvec.tolist()}})
    h0 = (0.4 * h).astype(np.float32)
    blur = {"var_px": s ** 2 - BILINEAR_VAR_PX2, "K": K, "dist": np.zeros(5)}
    plain, _ = refine_btf_height(tmp_path, {"configurations": recs}, h0, grid)
    sharp, info = refine_btf_height(tmp_path, {"configurations": recs}, h0, grid, blur=blur)
    cov = np.asarray(info["windows"][0]["deblur_cov_texel2"])
    assert cov == pytest.approx(np.eye(2), abs=1e-6)  # frontal, the centre texel: exact (rounded to 1e-6)
    inner = (slice(6, -6), slice(6, -6))
    e_plain = np.sqrt(np.mean((plain - h)[inner] ** 2))
    e_sharp = np.sqrt(np.mean((sharp - h)[inner] ** 2))
    assert e_sharp < 0.7 * e_plain  # measured 0.524 -> 0.300 (no noise: the deblur's gain is the point)
