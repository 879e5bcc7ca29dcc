"""BTF_DIR input/output and the evaluation's geometric figures on synthetic cameras."""
import math

import numpy as np
import pytest

from pipeline.btf_io import (direction_from_theta_phi_deg, parse_texture_name, read_exr, read_manifest,
                             texture_name, write_exr, write_manifest)
from pipeline.evaluate import camera_from_world, registration_error, rotation_error_deg
from pipeline.grid import TexelGrid, holder_grid
from twin.errors import RigTwinError


def test_texture_name_round_trip():
    rng = np.random.default_rng(3)
    for _ in range(50):
        l, v = rng.normal(size=3), rng.normal(size=3)
        l[2], v[2] = abs(l[2]), abs(v[2])
        l, v = l / np.linalg.norm(l), v / np.linalg.norm(v)
        name = texture_name(12, l, v)
        p = parse_texture_name(name)
        assert p["id"] == 12
        # names carry 0.1 deg: the directions come back within 0.05 deg per angle, i.e. within
        # 0.1 deg of arc (0.0018 rad)
        back = direction_from_theta_phi_deg(p["theta_l_deg"], p["phi_l_deg"])
        assert np.degrees(np.arccos(np.clip(back @ l, -1, 1))) < 0.1
    with pytest.raises(RigTwinError, match="not a BTF texture name"):
        parse_texture_name("c12_foo")


def test_exr_round_trip_and_errors(tmp_path):
    rng = np.random.default_rng(0)
    a = rng.random((6, 9, 3)).astype(np.float32)
    write_exr(tmp_path / "a.exr", a)
    assert np.array_equal(read_exr(tmp_path / "a.exr"), a)  # float32 is stored exactly
    h = rng.random((6, 9)).astype(np.float32)
    write_exr(tmp_path / "h.exr", h, half=True)
    back = read_exr(tmp_path / "h.exr")
    assert back.dtype == np.float16 and np.allclose(back, h, rtol=1e-3)  # half: 11-bit mantissa
    (tmp_path / "bad.exr").write_bytes(b"not an exr")
    with pytest.raises(RigTwinError, match="bad.exr"):
        read_exr(tmp_path / "bad.exr")
    with pytest.raises(RigTwinError, match="no BTF manifest"):
        read_manifest(tmp_path)
    write_manifest(tmp_path, {"grid": {}, "configurations": []})
    assert read_manifest(tmp_path)["configurations"] == []
    assert not list(tmp_path.glob(".*tmp*"))  # atomic writes leave no temporary files


def test_holder_grid_windows_tile_the_aperture(rig):
    from dataclasses import replace

    from twin.planner.physical import load_physical

    g = holder_grid(rig, replace(load_physical(), extract=None))
    assert g.shape == (512, 512) and g.spacing == pytest.approx(0.05 / 256)
    cover = np.zeros(g.shape, int)
    for i in range(4):
        cover[g.sample_window(i)] += 1
    assert (cover == 1).all()
    assert TexelGrid.from_dict(g.to_dict()) == g


def test_holder_grid_windows_are_the_extracts(rig):
    """With the default 40 mm extract each window is the truth's centred square (204 texels:
    40 mm at 0.195 mm rounded to n's parity), and a decimated grid's window covers it plus a
    ring of coarse texels (what upsample_height reads)."""
    from twin.simulator.render import true_heightfield
    from twin.simulator.scene import extract_window, load_scene

    from twin.planner.physical import load_physical

    sc, phys = load_scene(), load_physical()
    g = holder_grid(rig, phys)  # the pipeline's grid (physical description) matches the twin's truth
    for i, s in enumerate(sc.samples):
        rs, cs = g.sample_window(i)
        assert (rs.stop - rs.start, cs.stop - cs.start) == true_heightfield(sc, rig, i).shape == (204, 204)
        assert extract_window(rig, sc, s) == (slice(26, 230), slice(26, 230))
    for dec in (2, 4):
        gd = holder_grid(rig, phys, decimate=dec)
        for i in range(4):
            (r0, r1, c0, c1), (R0, R1, C0, C1) = gd.windows[i], g.windows[i]
            assert r0 * dec <= R0 - dec and r1 * dec >= R1 + dec and c0 * dec <= C0 - dec and c1 * dec >= C1 + dec


def _camera(el_deg, f=3000.0):
    """A camera 0.9 m from the holder centre at elevation el, looking at it (OpenCV axes)."""
    el = np.radians(el_deg)
    C = 0.9 * np.array([np.cos(el), 0.0, np.sin(el)])
    z = -C / np.linalg.norm(C)
    x = np.cross([0, 0, 1.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R_cw = np.stack([x, y, z])
    K = np.array([[f, 0, 500.0], [0, f, 400.0], [0, 0, 1]])
    return K, np.zeros(5), R_cw, -R_cw @ C


def test_registration_error_zero_and_known_shift():
    g = TexelGrid(-0.01, -0.01, 0.0002, 100, 100)
    mask = np.ones(g.shape, bool)
    cam = _camera(60)
    e = registration_error(g, None, None, cam, cam, mask)
    assert e.max() < 1e-9
    # the estimated camera shifted by one texel spacing along x (camera and scene move together):
    # every texel's sample lands one texel away
    K, d, R, t = cam
    shifted = (K, d, R, t + R @ np.array([-g.spacing, 0, 0]))
    e = registration_error(g, None, None, shifted, cam, mask)
    assert np.allclose(e, 1.0, atol=0.02)  # 2 %: the Jacobian is taken by central differences
    # a heightfield ignored (planar) at a 30 deg view: a point h texels up is displaced by about
    # h / tan(30 deg) texels along the view's azimuth
    h = np.full(g.shape, 2.0)
    cam30 = _camera(30)
    e = registration_error(g, None, h, cam30, cam30, mask)
    assert np.median(e) == pytest.approx(2.0 / np.tan(np.radians(30)), rel=0.03)  # perspective: 3 %


def test_pose_conversions():
    import cv2

    K, d, R, t = _camera(45)
    rvec, _ = cv2.Rodrigues(R)
    R2, C = camera_from_world(rvec.ravel(), t)
    assert np.allclose(R2, R) and np.allclose(C, 0.9 * np.array([np.cos(np.pi / 4), 0, np.sin(np.pi / 4)]))
    Rz = cv2.Rodrigues(np.array([0, 0, np.radians(0.3)]))[0]
    assert rotation_error_deg(Rz @ R, R) == pytest.approx(0.3, abs=1e-9)


def test_upsample_height_keeps_a_plane_and_converts_units():
    from pipeline.process import upsample_height

    # a tilted plane on a 2x coarser grid (coarse texel units): on the fine grid the same plane,
    # heights doubled (fine texels are half as wide); bilinear interpolation is exact on a plane
    rc, cc = np.mgrid[0:8, 0:8]
    coarse = 0.3 * rc + 0.1 * cc
    fine = upsample_height(coarse, 2, (16, 16))
    rf, cf = np.mgrid[0:16, 0:16]
    expect = 2 * (0.3 * ((rf + 0.5) / 2 - 0.5) + 0.1 * ((cf + 0.5) / 2 - 0.5))
    inner = (slice(1, -1), slice(1, -1))  # the outer ring clamps to the edge texels
    assert np.allclose(fine[inner], expect[inner], atol=1e-6)


def test_reliable_min_elevation_walks_down_to_the_first_failure():
    from pipeline.evaluate import reliable_min_elevation

    # hand-checked: 81 and 60 pass, 40 fails, so 27 passing again does not count (not "stays under")
    assert reliable_min_elevation([81, 60, 40, 27], [0.05, 0.3, 0.6, 0.4]) == (60, "measured")
    # order of the configurations does not matter; a sample not seen (None) is skipped
    assert reliable_min_elevation([27, 81, 5, 60], [0.45, 0.05, 3.1, None]) == (27, "measured")
    assert reliable_min_elevation([81, 5], [0.1, 0.2]) == (5, "lower_bound")
    assert reliable_min_elevation([81, 5], [0.5, 0.2]) == (None, "none")  # the bound itself fails
    assert reliable_min_elevation([], []) == (None, "none")
    # interpolated linear in cot(e): 60 -> 0.3 and 40 -> 0.6 cross 0.5 a third of the way from
    # cot 40 to cot 60 (1.1918 - 0.6144 / 3 = 0.9870: 45.38 deg; linear in elevation: 46.67)
    cot = lambda d: 1 / math.tan(math.radians(d))
    e, st = reliable_min_elevation([81, 60, 40, 27], [0.05, 0.3, 0.6, 0.4], interpolate=True)
    assert st == "measured" and e == pytest.approx(math.degrees(math.atan(1 / (cot(40) + (cot(60) - cot(40)) / 3))))
    assert e == pytest.approx(45.38, abs=0.01)
    # a registration exactly a pose floor + g h cot(e) is crossed where that curve crosses: from the zenith
    # (cot 0) and 34 deg, 0.05 and 0.9 -> 0.5 at cot = cot(34) (0.5 - 0.05) / 0.85 (51.9 deg)
    e, _ = reliable_min_elevation([90, 34], [0.05, 0.9], interpolate=True)
    assert e == pytest.approx(math.degrees(math.atan(1 / (cot(34) * 0.45 / 0.85))), abs=1e-9)
    assert reliable_min_elevation([81, 5], [0.1, 0.2], interpolate=True) == (5, "lower_bound")


def test_elevation_bands_pool_squares_not_means():
    from pipeline.evaluate import elevation_bands, per_sample_figures

    rows = [{"view_elevation_deg": 80.0, "reflectance_sq": [1.0, 100.0],
             "registration_rms_texel_per_sample": [0.1, 0.2], "reflectance_sq_per_sample": [[1.0, 50.0], [0.0, 50.0]]},
            {"view_elevation_deg": 78.0, "reflectance_sq": [9.0, 100.0],
             "registration_rms_texel_per_sample": [0.3, 0.9], "reflectance_sq_per_sample": [[9.0, 50.0], [0.0, 50.0]]},
            {"view_elevation_deg": 10.0, "reflectance_sq": None,
             "registration_rms_texel_per_sample": [2.0, None], "reflectance_sq_per_sample": None}]
    reg = [np.array([1.0, 1.0]), np.array([3.0]), np.array([2.0])]
    bands = elevation_bands(rows, reg, reg)
    assert [b["elevation_deg"] for b in bands] == [[0, 15], [75, 90.0]]
    top = bands[1]
    assert top["n"] == 2
    assert top["registration_rms_texel"] == pytest.approx(np.sqrt((1 + 1 + 9) / 3))  # pooled over texels
    assert top["reflectance_rel_rms"] == pytest.approx(np.sqrt(10 / 200))
    assert bands[0]["reflectance_rel_rms"] is None  # no reflectance truth there: no figure, not 0
    s = per_sample_figures(rows, ["a", "b"])
    assert [x["reliable_min_view_elevation_deg"] for x in s] == [78.0, 80.0]
    # a: 78 -> 0.3, 10 -> 2.0; b: 80 -> 0.2, 78 -> 0.9 (crossings linear in cot(e): reliable_min_elevation)
    def cross(e0, e1, f):
        c0, c1 = (1 / math.tan(math.radians(x)) for x in (e0, e1))
        return math.degrees(math.atan(1 / (c0 + (c1 - c0) * f)))
    assert s[0]["reliable_min_elevation_deg"] == pytest.approx(cross(10, 78, 1.5 / 1.7))
    assert s[1]["reliable_min_elevation_deg"] == pytest.approx(cross(78, 80, 0.4 / 0.7))
    assert [x["reliable_status"] for x in s] == ["measured", "measured"]
    assert s[0]["reflectance_rel_rms"] == pytest.approx(np.sqrt(10 / 100))
