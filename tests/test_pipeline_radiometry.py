"""Pipeline stage 3: colour fit (affine of thesis eq. 3.1, root-polynomial), near-singular fits,
patch locations (corners, scene geometry), patch means, Spectralon normalisation, CIEDE2000."""
import math

import numpy as np
import pytest

from pipeline import radiometry as R
from twin.errors import RigTwinError


@pytest.fixture(scope="module")
def scene():
    from twin.simulator.scene import load_scene

    return load_scene()


@pytest.fixture(scope="module")
def ref(scene):
    return R.reference_patch_rgb(scene.colorchecker.reference, scene.led.spectrum)


def test_reference_matches_the_twins_patch_colours(scene, ref):
    from twin.simulator.render import colorchecker_rgb

    # same formula (RGB(R S) / RGB(S)); the sRGB matrices differ in their 4th-6th digits
    assert np.allclose(ref, colorchecker_rgb(scene.colorchecker.reference, scene.led.spectrum), atol=2e-4)
    assert ref[18].min() > 0.85 and ref[23].max() < 0.04  # white and black patches, relative to the light's white


def _camera_of(ref, rng):
    """Synthetic camera responses: an invertible affine map of the reference colours (DN/s)."""
    M = np.array([[0.4, 0.35, 0.1], [0.2, 1.0, 0.15], [0.05, 0.3, 0.7]]) * 3000
    off = np.array([5.0, -3.0, 2.0])
    return ref @ M.T + off, M, off


def test_affine_recovers_an_affine_camera(ref, rng):
    cam, M, off = _camera_of(ref, rng)
    fit = R.fit_colour(cam, ref, "affine_thesis")
    assert np.allclose(fit.apply(cam), ref, atol=1e-10)  # exact model: residual at rounding level
    assert fit.rms_residual < 1e-10 and fit.n_patches == 24 and 1 < fit.condition < 100
    Mt = np.asarray(fit.matrix)
    assert Mt.shape == (3, 4)  # the thesis's 12 numbers
    back = R.ColourModel.from_dict(fit.to_dict())
    assert np.allclose(back.apply(cam[:3]), ref[:3], atol=1e-10)


def test_root_polynomial_and_noise(ref, rng):
    cam, _, _ = _camera_of(ref, rng)
    cam = cam - [5.0, -3.0, 2.0]  # root-polynomial terms have no offset: a linear camera
    noisy = cam * (1 + 0.002 * rng.standard_normal(cam.shape))
    for method in ("root_polynomial", "affine"):
        fit = R.fit_colour(noisy, ref, method)
        de = R.delta_e_2000(fit.apply(cam), ref)
        # 0.2 % noise on the patch means: about 0.1 dE2000 on average, never 1
        assert de.mean() < 0.3 and de.max() < 1.0, method
    assert R.fit_colour(noisy, ref, "root_polynomial").method == "finlayson_2015"


def test_near_singular_fits_are_reported(ref, rng):
    cam, _, _ = _camera_of(ref, rng)
    with pytest.raises(R.ColourFitError, match="condition number"):
        R.fit_colour(cam[18:24], ref[18:24])  # grey patches only: camera RGB all proportional
    clipped = np.full_like(cam, 13463.0) + 1e-3 * rng.standard_normal(cam.shape)  # a clipped card
    with pytest.raises(R.ColourFitError, match="condition number"):
        R.fit_colour(clipped, ref)
    missing = cam.copy()
    missing[:20] = np.nan
    with pytest.raises(R.ColourFitError, match="usable patches"):
        R.fit_colour(missing, ref)
    missing = cam.copy()
    missing[[2, 7]] = np.nan  # two clipped patches are left out, the fit goes on
    assert R.fit_colour(missing, ref).n_patches == 22
    with pytest.raises(RigTwinError, match="method"):
        R.fit_colour(cam, ref, "magic")


def _camera_1_8(scene, rig, q):
    """The twin's true camera at 1/8 for joints q: (rvec, tvec, K, dist)."""
    from twin.simulator.optics import camera_model, camera_pose, rvec_tvec

    cam = camera_model(rig, scene, 0.125)
    return (*rvec_tvec(*camera_pose(rig, scene, q)), cam.K, np.asarray(cam.dist))


def test_locations_corners_equal_geometry(scene, rig):
    from twin.planner.physical import load_physical

    q = np.radians([0.0, 60.0, 180.0, 87.0])
    phys = load_physical(scene.physical)
    geo = R.locations_from_geometry(phys, *_camera_1_8(scene, rig, q))
    cor = R.corners_from_geometry(phys, *_camera_1_8(scene, rig, q))
    via = R.locations_from_corners(cor, scene.colorchecker.patch / scene.colorchecker.pitch)
    # the homography ignores lens distortion: measured 0.14 px at 1/8 over the card
    assert np.abs(via - geo).max() < 0.5
    # patches ordered row-major; the camera at 60 deg elevation foreshortens the card's rows by
    # cos 30 deg (perspective across the card: a few %)
    c = geo.mean(1)
    assert np.linalg.norm(c[1] - c[0]) == pytest.approx(np.linalg.norm(c[6] - c[0]) * math.cos(math.radians(30)), rel=0.03)


def test_corners_file_and_patch_means(tmp_path, scene, rig):
    from twin.planner.physical import load_physical

    q = np.radians([0.0, 60.0, 180.0, 87.0])
    phys = load_physical(scene.physical)
    cor = R.corners_from_geometry(phys, *_camera_1_8(scene, rig, q))
    R.write_corners_file(tmp_path / "corners.json", cor)
    loc = R.read_corners_file(tmp_path / "corners.json")
    img = np.zeros((724, 1086, 3), np.float32)
    colours = np.arange(72, dtype=float).reshape(24, 3) + 1
    for poly, col in zip(R.locations_from_geometry(phys, *_camera_1_8(scene, rig, q), inner=0.9), colours):
        img[R.region_mask(img.shape[:2], poly)] = col
    assert np.allclose(R.patch_means(img, loc), colours)  # inner squares lie inside the painted patches
    img[R.region_mask(img.shape[:2], loc[5])][:1] = np.nan
    m = R.patch_means(np.where(R.region_mask(img.shape[:2], loc[5])[..., None], np.nan, img), loc)
    assert np.isnan(m[5]).all() and np.isfinite(np.delete(m, 5, 0)).all()  # a clipped patch is NaN, not biased
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(RigTwinError, match="bad.json"):
        R.read_corners_file(tmp_path / "bad.json")


def test_spectralon_normalisation_reads_albedo_over_pi_cos(ref, rng):
    q = np.radians([0.0, 60.0, 180.0, 87.0])
    assert R.cos_incidence_from_joints(q) == pytest.approx(math.cos(math.radians(3)), abs=1e-12)
    cam, _, _ = _camera_of(ref, rng)
    fit = R.fit_colour(cam, ref)
    white_cam = np.array([0.99, 0.99, 0.99]) @ _camera_of(ref, rng)[1].T * 0.37 + np.array([5.0, -3.0, 2.0]) * 0.37
    img = np.broadcast_to(white_cam, (40, 60, 3)).astype(np.float64)
    region = R.central_region(img.shape, 5)
    rad = R.spectralon_normalisation(img, region, 0.99, joints=q, colour=fit)
    assert np.allclose(rad.apply(img[region]), 0.99 / math.pi * math.cos(math.radians(3)), rtol=1e-9)
    back = R.Radiometry.from_dict(rad.to_dict())
    assert np.allclose(back.apply(white_cam), rad.apply(white_cam))
    with pytest.raises(RigTwinError, match="usable pixels"):
        R.spectralon_normalisation(np.full(img.shape, np.nan), region, cos_incidence=1.0)
    with pytest.raises(RigTwinError, match="cos_incidence or"):
        R.spectralon_normalisation(img, region)


def test_delta_e_2000_known_values():
    assert R.delta_e_2000([0.5, 0.5, 0.5], [0.5, 0.5, 0.5]) == pytest.approx(0.0)
    # Lab L* of Y = 0.18 is 49.5, dL*/dY = 116 / 3 Y^(-2/3) = 120: a 1 % change in Y moves L* by
    # 0.216, and at L* = 50 CIEDE2000's lightness weight is 1
    assert R.delta_e_2000([0.18] * 3, [0.1818] * 3) == pytest.approx(0.216, abs=0.005)
