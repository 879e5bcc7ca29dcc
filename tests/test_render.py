"""Rendering: camera model against OpenCV, a one-point render against projectPoints, analytic
Lambertian radiance under the LED and the ceiling light, region renders equal to full frames,
determinism, the spectral ColorChecker, the BSDF behind the ground truth, the variant guard.

Tolerances, per quantity:
* pixel positions: 0.05 px (issue 4); the centroid of a ~6 px emitter image carries Monte Carlo
  noise of about 0.01 px at 64 spp.
* LED radiance: 1 % (issue 4). The LED is a delta light, so the direct term has no sampling noise;
  what is left is pixel-footprint averaging and the bilinear spot texture (measured: mean 1e-5,
  max 1.5e-3), so the mean over the window is held to 0.1 %.
* ceiling radiance: area-light sampling noise; the window mean must lie within 4 standard errors
  and within 1 %.
"""
import math
import warnings

import numpy as np
import pytest

from twin.simulator import render as R
from twin.simulator.optics import (airy_kernel, brown_from_ptlens, camera_model, camera_pose, distort_normalized,
                         pixel_rays, project, undistort_normalized, vignetting_map)
from twin.simulator.scene import colorchecker_layout, load_scene, scene_from_dict

Q = np.radians([10.0, 70.0, 190.0, 50.0])  # an oblique view, light on the far side


@pytest.fixture(scope="module")
def scene():
    return load_scene()


@pytest.fixture(scope="module")
def variant():
    """The automatic choice (CUDA, else LLVM with a safe libLLVM, else scalar): what the machine has."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return R.choose_variant()


@pytest.fixture(scope="module")
def jit_variant(variant):
    if variant.startswith("scalar"):
        pytest.skip("needs a JIT variant (no CUDA, no libLLVM >= 16): scalar seeds per film block")
    return variant


def plane_points(cam, C, Rm, z=0.0):
    """World points on the plane z seen by each pixel centre (H*W, 3)."""
    vv, uu = np.mgrid[0:cam.height, 0:cam.width]
    d = pixel_rays(cam, C, Rm, np.column_stack([uu.ravel(), vv.ravel()]).astype(float))
    return C + ((z - C[2]) / d[:, 2])[:, None] * d


# ---------------------------------------------------------------------------------------------
# optics


def test_camera_model_matches_opencv(scene, rig, rng):
    import cv2

    cam = camera_model(rig, scene, 0.125)
    assert (cam.width, cam.height) == (1086, 724)
    assert cam.fx == pytest.approx(0.1 / 4.14e-6 * 0.125)
    assert cam.cx == pytest.approx((1086 - 1) / 2 + 14 * 0.125)
    t = cam.truth()
    assert np.array(t["K"]).shape == (3, 3) and len(t["dist"]) == 5 and t["image_size"] == [1086, 724]
    xy = rng.uniform(-0.2, 0.2, (500, 2))
    ref, _ = cv2.projectPoints(np.column_stack([xy, np.ones(500)]), np.zeros(3), np.zeros(3), np.eye(3),
                               np.array(cam.dist))
    assert np.abs(distort_normalized(xy, cam.dist) - ref.reshape(-1, 2)).max() < 1e-13
    assert np.abs(undistort_normalized(ref.reshape(-1, 2), cam.dist) - xy).max() < 1e-13
    C, Rm = camera_pose(rig, scene, Q)
    X = C + pixel_rays(cam, C, Rm, rng.uniform(0, [1086, 724], (50, 2))) * 0.9
    uv = project(cam, C, Rm, X)
    assert np.abs(project(cam, C, Rm, C + pixel_rays(cam, C, Rm, uv))[:, :] - uv).max() < 1e-6


def test_ptlens_fit_and_lens_maps(scene, rig):
    (k1, k2, k3), resid, s = brown_from_ptlens(rig.camera.distortion_ptlens, 8688, 5792, 0.1 / 4.14e-6)
    assert resid < 5.0 and 0.98 < s < 1.0  # full-resolution px; the curve has a term linear in R
    cam = camera_model(rig, scene, 1 / 16)
    v = vignetting_map(cam)
    assert v.max() == pytest.approx(1.0, abs=1e-4) and v.min() == pytest.approx(0.94, abs=2e-3)
    # Airy first zero 1.22 lambda N: 8 px across at full resolution for green, scales with scale
    r_full = 1.22 * 540e-9 * 22 / 4.14e-6
    assert 2 * r_full == pytest.approx(7.0, abs=0.1)
    assert camera_model(rig, scene, 0.5).airy_radius_px[1] == pytest.approx(r_full / 2, rel=1e-3)
    k = airy_kernel(r_full)
    assert k.sum() == pytest.approx(1.0) and k[k.shape[0] // 2, k.shape[1] // 2] == k.max()


# ---------------------------------------------------------------------------------------------
# one point, analytic radiance


@pytest.mark.parametrize("where", [(0.8, 0.2), (0.5, 0.5), (0.1, 0.9)])
def test_one_point_lands_on_projectpoints(scene, rig, variant, where):
    """A small emitting sphere at a known 3D point: the centroid of its image equals OpenCV's
    projectPoints of the point (distortion, principal point offset, pixel-centre convention)."""
    cam = camera_model(rig, scene, 1 / 32)
    C, Rm = camera_pose(rig, scene, Q)
    X = C + 0.85 * pixel_rays(cam, C, Rm, np.array([[where[0] * cam.width, where[1] * cam.height]]))[0]
    d = {"type": "scene", "integrator": {"type": "path", "max_depth": 2},
         "ball": {"type": "sphere", "center": X.tolist(), "radius": 3.0 / cam.fx * 0.85,
                  "emitter": {"type": "area", "radiance": {"type": "rgb", "value": 1.0}}}}
    w = R.render_dict(d, cam, C, Rm, spp=64, seed=3, variant=variant)[..., 1]
    vv, uu = np.mgrid[0:cam.height, 0:cam.width]
    centroid = np.array([(w * uu).sum(), (w * vv).sum()]) / w.sum()
    assert np.abs(centroid - project(cam, C, Rm, X[None])[0]).max() < 0.05


def test_lambertian_under_led_matches_analytic(scene, rig, variant):
    """Spectralon (rho = 0.99) under the LED: L = rho / pi * E * LED colour * vignetting, with E the
    spot's intensity x profile x cos / r^2 at the point each pixel sees. Direct light (max_depth
    2) over the aperture to 5 mm from the frame: every pixel within 1 %; full transport (one
    bounce: light from the frame's walls, the model leaves it out) 15 mm clear of the frame: the
    mean within 0.1 % (single pixels near the walls carry interreflection noise at 4 spp)."""
    import dataclasses

    scale = 1 / 32
    cam = camera_model(rig, scene, scale)
    C, Rm = camera_pose(rig, scene, Q)
    P = plane_points(cam, C, Rm)
    expect = (0.99 / np.pi * R.led_irradiance(scene, rig, Q, P) * vignetting_map(cam).ravel())[:, None] \
        * R.illuminant_rgb(scene.led.spectrum)
    for depth, half, check_max in ((2, 0.045, True), (scene.max_depth, 0.035, False)):
        img = R.render_radiance(dataclasses.replace(scene, max_depth=depth), rig, Q, subject="spectralon",
                                scale=scale, spp=4, seed=1, variant=variant)
        win = (np.abs(P[:, 0]) < half) & (np.abs(P[:, 1]) < half)
        rel = img.reshape(-1, 3)[win] / expect[win] - 1
        assert win.sum() > 3000 and np.abs(rel.mean(0)).max() < 1e-3
        if check_max:
            assert np.abs(rel).max() < 0.01


def test_lambertian_under_ceiling_matches_analytic(scene, rig, variant):
    """Spectralon under the ceiling rectangle: E from the closed form of a parallel rectangle."""
    scale, spp = 1 / 32, 32
    img = R.render_radiance(scene, rig, Q, lighting="ceiling", subject="spectralon", scale=scale, spp=spp,
                            seed=2, variant=variant, lens=False)
    cam = camera_model(rig, scene, scale)
    C, Rm = camera_pose(rig, scene, Q)
    P = plane_points(cam, C, Rm)
    win = (np.abs(P[:, 0]) < 0.035) & (np.abs(P[:, 1]) < 0.035)
    c = scene.ceiling
    L = R.ceiling_radiance(scene)

    def corner(a, b):  # projected solid angle of a rectangle with one corner overhead (odd in a, b)
        A, B = a / c.height, b / c.height
        return 0.5 * (A / np.hypot(1, A) * np.arctan(B / np.hypot(1, A)) + B / np.hypot(1, B) * np.arctan(A / np.hypot(1, B)))

    hx, hy = c.size[0] / 2, c.size[1] / 2
    x, y = P[win, 0], P[win, 1]
    E = L * (corner(hx - x, hy - y) - corner(-hx - x, hy - y) - corner(hx - x, -hy - y) + corner(-hx - x, -hy - y))
    assert E.mean() == pytest.approx(c.irradiance, rel=1e-3)  # the radiance was set for this
    ratio = img.reshape(-1, 3)[win, 1] / (0.99 / np.pi * E * R.illuminant_rgb(c.spectrum)[1])
    se = ratio.std() / math.sqrt(len(ratio))
    assert abs(ratio.mean() - 1) < max(4 * se, 1e-4) and abs(ratio.mean() - 1) < 0.01


# ---------------------------------------------------------------------------------------------
# region, determinism, dark frames


def test_region_render_equals_full_frame(scene, rig, jit_variant):
    kw = dict(scale=1 / 32, spp=4, seed=11, variant=jit_variant)
    reg = R.render_radiance(scene, rig, Q, region=True, **kw)
    full = R.render_radiance(scene, rig, Q, region=False, **kw)
    cam = camera_model(rig, scene, 1 / 32)
    from twin.simulator.optics import region_mask

    C, Rm = camera_pose(rig, scene, Q)
    mask = region_mask(cam, C, Rm, R.subject_polygons(scene, rig, "samples"), scene.region_margin_px)
    assert 0.1 < mask.mean() < 0.5
    assert np.array_equal(reg[mask], full[mask])  # bit for bit (the pixel sampler, module doc)
    assert not reg[~mask].any() and full[~mask].any()


def test_region_equals_full_frame_at_eighth_scale(scene, rig, jit_variant):
    """At 1/8 the full frame (786k pixels) needs launches of 2^18 pixels; before launches were
    capped there, a 2^19-pixel launch summed samples in another order and a quarter of the
    region's pixels differed by float rounding (module _JIT_CHUNKS)."""
    from twin.simulator.optics import region_mask

    kw = dict(scale=1 / 8, spp=4, seed=2, variant=jit_variant, lens=False)  # >= 3 samples to sum
    reg = R.render_radiance(scene, rig, Q, region=True, **kw)
    full = R.render_radiance(scene, rig, Q, region=False, **kw)
    cam = camera_model(rig, scene, 1 / 8)
    C, Rm = camera_pose(rig, scene, Q)
    mask = region_mask(cam, C, Rm, R.subject_polygons(scene, rig, "samples"), scene.region_margin_px)
    assert mask.sum() > 50000 and np.array_equal(reg[mask], full[mask])


def test_same_seed_same_image(scene, rig, variant):
    kw = dict(scale=1 / 64, spp=2, variant=variant)
    a = R.render_radiance(scene, rig, Q, seed=5, **kw)
    b = R.render_radiance(scene, rig, Q, seed=5, **kw)
    c = R.render_radiance(scene, rig, Q, seed=6, **kw)
    assert a.dtype == np.float32 and a.shape == (90, 136, 3) and np.all(np.isfinite(a))
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert abs(a.mean() / c.mean() - 1) < 0.05


def test_dark_frames(scene, rig, variant):
    import dataclasses

    dark = R.render_radiance(scene, rig, Q, lighting="dark", scale=1 / 64, spp=1, variant=variant)
    assert not dark.any()
    stray = dataclasses.replace(scene, stray_radiance=0.01)
    img = R.render_radiance(stray, rig, Q, lighting="dark", scale=1 / 64, spp=4, subject="spectralon",
                            variant=variant, lens=False)
    cam = camera_model(rig, scene, 1 / 64)
    C, Rm = camera_pose(rig, scene, Q)
    P = plane_points(cam, C, Rm)
    win = (np.abs(P[:, 0]) < 0.03) & (np.abs(P[:, 1]) < 0.03)
    # uniform radiance L_s over the upper hemisphere: a Lambertian reflects rho L_s (Y channel)
    y = img.reshape(-1, 3)[win] @ np.array([0.2126729, 0.7151522, 0.0721750])
    assert y.mean() == pytest.approx(0.99 * 0.01, rel=0.02)


def test_scalar_variant_runs(scene, rig):
    """The fallback without LLVM: the same scene renders with scalar_rgb (statistically alike)."""
    kw = dict(scale=1 / 128, spp=2, seed=1)
    s = R.render_radiance(scene, rig, Q, variant="scalar_rgb", **kw)
    assert s.shape == (45, 68, 3) and np.all(np.isfinite(s)) and s.any()
    a = R.render_radiance(scene, rig, Q, **kw)
    assert abs(s.mean() / a.mean() - 1) < 0.1


def test_variant_guard():
    assert R.llvm_major("/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1") == 19
    assert R.llvm_major("/usr/lib/x86_64-linux-gnu/libLLVM-15.so.1") == 15
    with pytest.raises(R.RenderError, match="not available"):
        R.choose_variant("vulkan_rgb")
    with pytest.raises(R.RenderError, match="lighting"):
        R.render_radiance(load_scene(), None, Q, lighting="sun")


# ---------------------------------------------------------------------------------------------
# colour


def test_spectral_colorchecker_matches_colour(scene, rig):
    """The spectral variant renders each patch as colour-science computes it from the patch
    spectrum under the LED spectrum (Delta E 2000, white = a perfect diffuser under the LED)."""
    import colour

    v = "llvm_ad_spectral" if R.llvm_safe() else "scalar_spectral"
    scale = 1 / 32
    q = np.radians([0, 90, 180, 60])
    img = R.render_radiance(scene, rig, q, subject="colorchecker", scale=scale, spp=128, seed=1, variant=v,
                            lens=False)
    cam = camera_model(rig, scene, scale)
    C, Rm = camera_pose(rig, scene, q)
    xy = colorchecker_layout(scene)
    px = project(cam, C, Rm, np.column_stack([xy, np.full(24, 2e-5)]))
    E = R.led_irradiance(scene, rig, q, np.column_stack([xy, np.zeros(24)]))
    srgb_to_xyz = np.linalg.inv(R.XYZ_TO_SRGB)
    wl, refl = R.colorchecker_spectra(scene.colorchecker.reference)
    lw, s = R.illuminant(scene.led.spectrum)
    sl = np.interp(wl, lw, s)
    white = R.spectrum_xyz(wl, sl)
    wp = colour.XYZ_to_xy(white)
    de = []
    for i, (u, v_) in enumerate(np.round(px).astype(int)):
        rgb = img[v_ - 2:v_ + 3, u - 2:u + 3].reshape(-1, 3).mean(0)
        got = srgb_to_xyz @ rgb / (E[i] / np.pi)
        want = R.spectrum_xyz(wl, refl[i] * sl)
        de.append(colour.delta_E(colour.XYZ_to_Lab(got, wp), colour.XYZ_to_Lab(want, wp), method="CIE 2000"))
    assert np.median(de) < 1.0 and max(de) < 2.5, np.round(de, 2)


# ---------------------------------------------------------------------------------------------
# ground truth


def lambertian_scene(albedo=0.5):
    return scene_from_dict({"seed": 1, "samples": [{"kind": "lambertian", "slot": s, "resolution": 16,
                                                    "params": {"albedo": albedo}} for s in range(4)]})


def test_true_reflectance_of_a_lambertian(rig, variant):
    sc = lambertian_scene(0.5)
    if variant.endswith("spectral"):
        pytest.skip("RGB variants only")
    f = R.true_reflectance(sc, rig, Q, sample=1, variant=variant)
    from twin.simulator.optics import instrument_pose
    from twin.simulator.scene import extract_window, texel_centres

    P = texel_centres(rig, sc.samples[1])[extract_window(rig, sc, sc.samples[1])].reshape(-1, 3)  # the extract
    L, _ = instrument_pose(rig, sc, Q, "light")
    cos_l = (L - P)[:, 2] / np.linalg.norm(L - P, axis=1)
    assert np.allclose(f.reshape(-1, 3), (0.5 / np.pi * cos_l)[:, None], rtol=1e-4)  # float32 BSDF


def test_supersampled_truth_is_the_rendered_mean(scene, rig, jit_variant):
    """The shantung's glossy threads: the render (direct light only, true pose and heights,
    lens off) averaged over the sample against the truth's mean. The centre-only truth misses
    the mean over each texel's interpolated normals and maps by several per cent in the
    specular-dominated blue channel; 4 x 4 rays per texel agree within 1 % (16 spp x the
    pixels of the sample: Monte Carlo noise of the mean well under 0.1 %; the rest is the
    pixel footprint at the sample's edges)."""
    from dataclasses import replace

    from pipeline.grid import holder_grid
    from pipeline.rectify import rectify
    from twin.simulator.optics import instrument_pose, rvec_tvec

    sc = replace(scene, max_depth=2)
    q = np.radians([0.0, 80.9, 90.0, 80.9])
    img = R.render_radiance(sc, rig, q, scale=1 / 8, spp=16, seed=3, variant=jit_variant, lens=False)
    cam = camera_model(rig, sc, 1 / 8)
    C, Rw = camera_pose(rig, sc, q)
    from twin.planner.physical import load_physical

    g = holder_grid(rig, load_physical(sc.physical))
    h = np.zeros(g.shape)
    h[g.sample_window(0)] = R.true_heightfield(sc, rig, 0)  # the extracted square
    tex = rectify(img, cam.K, np.array(cam.dist), *rvec_tvec(C, Rw), g, height=h)[g.sample_window(0)]
    P = g.points(h)[g.sample_window(0)].reshape(-1, 3)
    L, _ = instrument_pose(rig, sc, q, "light")
    n = (L - P) / np.linalg.norm(L - P, axis=1, keepdims=True)
    E = R.led_irradiance(sc, rig, q, P, n).reshape(tex.shape[:2])
    est = np.nanmean((tex / (E[..., None] * R.illuminant_rgb(sc.led.spectrum))).reshape(-1, 3), 0)
    centre = R.true_reflectance(sc, rig, q, 0, variant=jit_variant).reshape(-1, 3).mean(0)
    mean4 = R.true_reflectance(sc, rig, q, 0, variant=jit_variant, supersample=4).reshape(-1, 3).mean(0)
    assert np.all(np.abs(est / mean4 - 1) < 0.01), (est / mean4, est / centre)
    assert abs(est[2] / centre[2] - 1) > 0.03  # the centre-only truth is visibly off


def test_svbrdf_sampling_agrees_with_eval(scene, rig, variant):
    """The BSDF's importance sampling and its eval/pdf describe the same function: the
    reflected energy estimated both ways agrees, and pdf integrates to 1 (Monte Carlo, 2^16)."""
    if not variant.startswith(("llvm", "cuda")):
        pytest.skip("vectorised check needs a JIT variant")
    import drjit as dr

    mi = R.use_variant(variant)
    b = R.build_scene(mi, scene, rig, "samples", "led", 0)
    bsdf = b.bsdfs["shantung"]
    n = 1 << 16
    rng = np.random.default_rng(1)
    si = dr.zeros(mi.SurfaceInteraction3f, n)
    si.uv = mi.Point2f(*rng.uniform(0, 1, (2, n)))
    si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
    for theta in (0.3, 1.1):
        wi = [math.sin(theta), 0.0, math.cos(theta)]
        si.wi = mi.Vector3f(*wi)
        ctx = mi.BSDFContext()
        bs, w = bsdf.sample(ctx, si, mi.Float(rng.uniform(0, 1, n)), mi.Point2f(*rng.uniform(0, 1, (2, n))))
        e_is = np.array(w).mean(1)
        wo = mi.warp.square_to_uniform_hemisphere(mi.Point2f(*rng.uniform(0, 1, (2, n))))
        val, pdf = bsdf.eval_pdf(ctx, si, wo)
        e_uni = np.array(val).mean(1) * 2 * np.pi
        assert np.allclose(e_is, e_uni, rtol=0.03), (e_is, e_uni)
        assert np.array(pdf).mean() * 2 * np.pi == pytest.approx(1.0, abs=0.03)
        assert np.all(e_is < 1.0)  # no energy gain


def test_frame_target_truth(scene, rig):
    t = R.frame_target_truth(scene, rig, np.radians([0, 90, 180, 45]), 1 / 16)
    px, und, ell = (np.array(t[k]) for k in ("pixels", "undistorted_pixels", "ellipse_centres_undistorted"))
    assert px.shape == (12, 2) and all(t["visible"])
    assert np.abs(ell - und).max() < 0.05  # perspective shift of an ellipse centre: small here
    assert np.abs(px - und).max() > 0.1  # distortion moves them


def test_rendered_frame_targets_sit_at_their_truth(scene, rig, variant):
    """Green-excess centroids of the rendered ellipses, undistorted with the true model, land on
    frame_target_truth's ellipse centres (0.15 px: thresholded centroids of ~13 x 8 px blobs)."""
    import cv2

    q, scale = np.radians([20, 55, 200, 60]), 1 / 16
    img = R.render_radiance(scene, rig, q, scale=scale, spp=32, seed=1, variant=variant, lens=False)
    t = R.frame_target_truth(scene, rig, q, scale)
    cam = camera_model(rig, scene, scale)
    g = img[..., 1] - 0.5 * (img[..., 0] + img[..., 2])  # about 0 on the grey aluminium
    for p, e in zip(np.round(t["pixels"]).astype(int), np.array(t["ellipse_centres_undistorted"])):
        w = g[p[1] - 12:p[1] + 13, p[0] - 12:p[0] + 13].clip(0)
        w = w * (w > 0.2 * w.max())
        vv, uu = np.mgrid[p[1] - 12:p[1] + 13, p[0] - 12:p[0] + 13]
        c = np.array([(w * uu).sum(), (w * vv).sum()]) / w.sum()
        cu = cv2.undistortPoints(c.reshape(1, 1, 2), cam.K, np.array(cam.dist), P=cam.K).ravel()
        assert np.abs(cu - e).max() < 0.15


def test_led_flat_field_over_the_holder(scene, rig):
    """On a plane facing the LED at 757 mm, the irradiance over the holder (frame outer square)
    stays within +-2.5 % of its mean (thesis Fig. 3.3, rig.light.flat_field_tolerance)."""
    from twin.simulator.optics import instrument_pose

    q = np.radians([0, 60, 180, 40])
    L, Rl = instrument_pose(rig, scene, q, "light")
    h = rig.geometry.holder.frame_outer / 2
    x, y = (a.ravel() for a in np.meshgrid(np.linspace(-h, h, 41), np.linspace(-h, h, 41)))
    P = L + rig.arms["light"].distance * Rl[:, 2] + np.outer(x, Rl[:, 0]) + np.outer(y, Rl[:, 1])
    E = R.led_irradiance(scene, rig, q, P, normals=np.broadcast_to(-Rl[:, 2], P.shape))
    tol = rig.light.flat_field_tolerance
    assert (E.max() - E.min()) / (E.max() + E.min()) == pytest.approx(tol, abs=0.002)
    assert E.max() == pytest.approx(scene.led.irradiance, rel=1e-6)


def test_samples_and_targets_region(scene, rig):
    import dataclasses

    from twin.simulator.optics import region_mask

    q = np.radians([0, 90, 180, 45])
    cam = camera_model(rig, scene, 1 / 32)
    C, Rm = camera_pose(rig, scene, q)
    tight = dataclasses.replace(scene, region_shape="samples_and_targets")
    holder = dataclasses.replace(scene, region_shape="holder")
    m_holder = region_mask(cam, C, Rm, R.subject_polygons(holder, rig, "samples"))
    m_tight = region_mask(cam, C, Rm, R.subject_polygons(tight, rig, "samples"))
    assert np.all(m_holder[m_tight]) and m_tight.sum() < 0.6 * m_holder.sum()
    t = np.round(R.frame_target_truth(scene, rig, q, 1 / 32)["pixels"]).astype(int)
    assert all(m_tight[v, u] for u, v in t)


@pytest.mark.parametrize("el_deg", [90.0, 45.0, 5.0])
def test_region_holds_every_extracted_texel(scene, rig, el_deg):
    """The samples' region is the box of each extract from its lowest to its highest point:
    the 2 x 2 pixels a bilinear read of every extracted texel centre at its true height takes
    lie inside it (a corduroy ridge's top moves up to its height across the view in the image,
    0.6 mm = 2.6 px at scale 1/4: more than the 2 px margin), and the slots' borders outside
    the extracts are not rendered."""
    from twin.simulator.optics import project, region_mask
    from twin.simulator.scene import extract_window, texel_centres

    q = np.radians([30.0, el_deg, 210.0, 45.0])
    cam = camera_model(rig, scene, 1 / 4)
    C, Rm = camera_pose(rig, scene, q)
    mask = region_mask(cam, C, Rm, R.subject_polygons(scene, rig, "samples"), scene.region_margin_px)
    for s in scene.samples:
        P = texel_centres(rig, s)[extract_window(rig, scene, s)].reshape(-1, 3)
        uv0 = np.floor(project(cam, C, Rm, P)).astype(int)
        for du, dv in ((0, 0), (1, 0), (0, 1), (1, 1)):
            u, v = uv0[:, 0] + du, uv0[:, 1] + dv
            assert ((u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)).all()
            assert mask[v, u].all(), (s.name, du, dv)
    # the slot's border (outside the extract, on the sample plane) is not rendered at the zenith
    if el_deg == 90.0:
        s = scene.samples[2]
        P = texel_centres(rig, s)[3:6, 3:6].reshape(-1, 3)
        uv = np.round(project(cam, C, Rm, P)).astype(int)
        assert not mask[uv[:, 1], uv[:, 0]].any()


def test_shadowed_truth_darkens_a_relief_under_a_grazing_light(scene, rig, variant):
    """``shadowed``: the corduroy under a light 12 deg above the holder (a configuration of the
    README's 1/4 benchmark) loses 13 % of its mean to cast shadows (measured 0.867; leather 0.945,
    the flat cotton 0.999), never gains; a flat sample has nothing to cast a shadow. The bounds
    0.80-0.92 sit between the leather's shallower relief and no shadow at all: the shadow rays are
    deterministic, so the figure moves only when the scene or the ray offsets change."""
    if variant.endswith("spectral"):
        pytest.skip("RGB variants only")
    q = np.array([0.5252248744356955, 2.383551888163557, 3.7130254158178895, 2.927459970515725])
    open_ = R.true_reflectance(scene, rig, q, sample=1, variant=variant)
    shut = R.true_reflectance(scene, rig, q, sample=1, variant=variant, shadowed=True)
    assert np.all(shut <= open_ + 1e-7) and 0.80 < shut.mean() / open_.mean() < 0.92
    flat = lambertian_scene(0.5)
    assert np.array_equal(R.true_reflectance(flat, rig, q, sample=1, variant=variant),
                          R.true_reflectance(flat, rig, q, sample=1, variant=variant, shadowed=True))
