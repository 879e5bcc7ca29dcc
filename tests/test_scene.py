"""Scene descriptions: the default scene, seeded generators, maps from files, validation errors
that name the file and the field, frame targets, target poses, ColorChecker data."""
import math

import numpy as np
import pytest
import yaml

from scenes.procedural import GENERATORS
from twin.simulator.scene import (DEFAULT_SCENE, MAP_NAMES, SceneError, colorchecker_layout, frame_targets, load_scene,
                        scene_from_dict, slot_placement, target_poses)


@pytest.fixture(scope="module")
def default():
    return load_scene()


def small(**over):
    """A minimal valid scene mapping (tiny maps) with overrides."""
    d = {"seed": 3, "samples": [{"kind": "cotton", "slot": 0, "resolution": 16}]}
    d.update(over)
    return d


def test_default_scene_has_four_different_samples(default, rig):
    assert DEFAULT_SCENE.name == "default.yaml"
    assert len(default.samples) == 4
    assert len({s.kind for s in default.samples}) == 4
    assert sorted(s.slot for s in default.samples) == [0, 1, 2, 3]
    for s in default.samples:
        n = s.resolution
        assert n == 256
        assert set(s.maps) == set(MAP_NAMES)
        assert s.maps["albedo"].shape == (n, n, 3) and s.maps["albedo"].dtype == np.float32
        for k in MAP_NAMES[1:]:
            assert s.maps[k].shape == (n, n) and np.all(np.isfinite(s.maps[k]))
        assert 0 <= s.maps["albedo"].min() and s.maps["albedo"].max() <= 1
        assert np.abs(s.maps["height"]).max() < 1e-3  # heights in metres, sub-millimetre
    # slots tile the aperture as quadrants
    a = rig.geometry.holder.aperture
    assert np.allclose(slot_placement(rig, 0)[0], [-a / 4, -a / 4]) and slot_placement(rig, 3)[1] == a / 2
    # the shantung weave has two tangent directions, corduroy one, cotton is near-Lambertian
    sh, co, cot = (next(s for s in default.samples if s.kind == k) for k in ("shantung", "corduroy", "cotton"))
    assert np.allclose(np.unique(sh.maps["tangent"]), [0.0, math.pi / 2])
    assert sh.maps["anisotropy"].min() > 0.5 and cot.maps["specular"].max() <= 0.02
    assert np.ptp(co.maps["height"]) > 5 * np.ptp(cot.maps["height"])


@pytest.mark.parametrize("kind", sorted(GENERATORS))
def test_generators_are_seeded(kind):
    a = GENERATORS[kind](32, 0.05, np.random.default_rng(5))
    b = GENERATORS[kind](32, 0.05, np.random.default_rng(5))
    c = GENERATORS[kind](32, 0.05, np.random.default_rng(6))
    assert all(np.array_equal(a[k], b[k]) for k in MAP_NAMES)
    if kind not in ("lambertian", "glossy"):  # uniform controls: no random field
        assert any(not np.array_equal(a[k], c[k]) for k in MAP_NAMES)


def test_scene_seed_and_slot_streams():
    s1 = scene_from_dict(small(samples=[{"kind": "leather", "slot": 0, "resolution": 16},
                                        {"kind": "leather", "slot": 1, "resolution": 16}]))
    s2 = scene_from_dict(small(samples=[{"kind": "leather", "slot": 0, "resolution": 16}]))
    # slot 0 does not change when another sample is added; slots draw different maps
    assert np.array_equal(s1.samples[0].maps["height"], s2.samples[0].maps["height"])
    assert not np.array_equal(s1.samples[0].maps["height"], s1.samples[1].maps["height"])
    assert s1.sha256 != s2.sha256


def test_maps_from_files(tmp_path):
    import cv2
    import OpenEXR

    n = 8
    alb = np.zeros((n, n, 3), np.uint8)
    alb[..., 0] = 255  # sRGB red: linear 1.0
    alb[..., 1] = 128  # sRGB 128: linear 0.2158
    cv2.imwrite(str(tmp_path / "albedo.png"), alb[..., ::-1])  # OpenCV writes BGR
    h = np.linspace(0, 1, n * n, dtype=np.float32).reshape(n, n)
    with OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                      {"Y": h}) as f:
        f.write(str(tmp_path / "height.exr"))
    d = small(samples=[{"kind": "file", "slot": 2, "height_scale_mm": 0.5,
                        "maps": {"albedo": "albedo.png", "height": "height.exr", "roughness": 0.3}}])
    (tmp_path / "scan.yaml").write_text(yaml.safe_dump(d))
    s = load_scene(tmp_path / "scan.yaml").samples[0]
    assert s.resolution == n and s.slot == 2
    assert np.allclose(s.maps["albedo"][0, 0], [1.0, 0.21586, 0.0], atol=1e-4)
    assert np.allclose(s.maps["height"], h * 0.5e-3)
    assert np.all(s.maps["roughness"] == np.float32(0.3)) and np.all(s.maps["specular"] == np.float32(0.04))


BAD = [
    ({"seed": -1}, "seed"),
    ({"samples": [{"kind": "velvet", "slot": 0}]}, "samples[0].kind"),
    ({"samples": [{"kind": "cotton", "slot": 4}]}, "samples[0].slot"),
    ({"samples": [{"kind": "cotton", "slot": 0, "resolution": 16, "colour": 1}]}, "samples[0].colour"),
    ({"samples": [{"kind": "corduroy", "slot": 0, "resolution": 16, "params": {"wale_mm": -2}}]},
     "samples[0].params.wale_mm"),
    ({"samples": [{"kind": "corduroy", "slot": 0, "resolution": 16, "params": {"wale": 2}}]},
     "samples[0].params.wale"),
    ({"samples": [{"kind": "shantung", "slot": 0, "resolution": 16, "params": {"warp_rgb": [2, 0, 0]}}]},
     "samples[0].params"),
    ({"samples": [{"kind": "cotton", "slot": 1, "resolution": 16}] * 2}, "samples"),
    ({"samples": [{"kind": "file", "slot": 0, "maps": {"albedo": "missing.png"}}]}, "samples[0].maps.albedo"),
    ({"optics": {"distortion": [0.1, 0.0]}}, "optics.distortion"),
    ({"led": {"spectrum": "sodium"}}, "led.spectrum"),
    ({"frame": {"targets": {"semi_axes_mm": [4.0, 2.0]}}}, "frame.targets"),  # physical.yaml's, refused
    ({"region": {"half_size_mm": 20}}, "region.half_size_mm"),
    ({"target": {"pattern": [4]}}, "target.pattern"),
    ({"render": {"max_depth": 0}}, "render.max_depth"),
    ({"extract_mm": -5}, "extract_mm"),
    ({"extract_mm": "centre"}, "extract_mm"),
    ({"lights": {}}, "lights"),
]


@pytest.mark.parametrize("over, field", BAD, ids=[f for _, f in BAD])
def test_bad_scene_names_file_and_field(tmp_path, over, field):
    p = tmp_path / "bad_scene.yaml"
    p.write_text(yaml.safe_dump(small(**over)))
    with pytest.raises(SceneError) as e:
        load_scene(p)
    msg = str(e.value)
    assert msg.startswith("bad_scene.yaml: ") and f" {field}:" in msg, msg


def physical_with(tmp_path, extract_mm=40, **top):
    """A copy of the default physical description with the holder's extract (and top-level
    fields) replaced; returns its path."""
    from twin.planner.physical import DEFAULT_PHYSICAL

    d = yaml.safe_load(DEFAULT_PHYSICAL.read_text())
    d["holder"]["extract_mm"] = extract_mm
    d.update(top)
    p = tmp_path / f"physical_{len(list(tmp_path.glob('physical_*')))}.yaml"
    p.write_text(yaml.safe_dump(d))
    return p


def test_extract_window(tmp_path, rig):
    """The extract (the physical description's) is centred, whole-texel and of the grid's
    parity; one wider than the 50 mm slot is refused naming the field; null keeps the whole grid."""
    from twin.simulator.scene import extract_window

    def scene(mm, n):
        p = tmp_path / "e.yaml"
        phys = physical_with(tmp_path, mm)
        p.write_text(yaml.safe_dump(small(physical=phys.name, samples=[{"kind": "cotton", "slot": 0, "resolution": n}])))
        return load_scene(p)

    for mm, n, want in ((40, 256, 204), (40, 16, 12), (49.9, 256, 256), (10, 255, 51)):
        sc = scene(mm, n)
        rs, cs = extract_window(rig, sc, sc.samples[0])
        assert rs == cs and rs.stop - rs.start == want and rs.start == n - rs.stop
    sc = scene(60, 16)
    with pytest.raises(SceneError, match="extract_mm: 60 mm is larger than the 50 mm sample slot"):
        extract_window(rig, sc, sc.samples[0])
    sc = scene(None, 16)
    assert sc.extract is None and extract_window(rig, sc, sc.samples[0]) == (slice(0, 16), slice(0, 16))


@pytest.mark.parametrize("section, value, field", [
    ("frame", {"lip_mm": 0.5, "targets": {"distance_mm": 65, "offsets_mm": [-30, 0, 30], "semi_axes_mm": [4.0, "wide"],
                                          "rgb": [0.05, 0.55, 0.08]}}, "frame.targets.semi_axes_mm[1]"),
    ("led", {"spectrum": "sodium"}, "led.spectrum"),
    ("spectralon", {"albedo": 1.5, "size_mm": 100}, "spectralon.albedo"),
    ("processing", {"texel_spacing_mm": 0}, "processing.texel_spacing_mm"),
])
def test_bad_physical_description_names_file_and_field(tmp_path, section, value, field):
    from twin.planner.physical import PhysicalError, load_physical

    p = physical_with(tmp_path, **{section: value})
    with pytest.raises(PhysicalError) as e:
        load_physical(p)
    assert str(e.value).startswith(f"{p.name}: {field}:"), str(e.value)


def test_unreadable_and_invalid_yaml(tmp_path):
    with pytest.raises(SceneError, match="cannot read"):
        load_scene(tmp_path / "nope.yaml")
    (tmp_path / "broken.yaml").write_text("seed: [1, 2\n")
    with pytest.raises(SceneError, match="broken.yaml: not valid YAML"):
        load_scene(tmp_path / "broken.yaml")


def test_frame_targets(default, rig):
    X = frame_targets(default)
    h = rig.geometry.holder
    assert X.shape == (12, 3) and np.allclose(X[:, 2], default.frame.lip)
    r = np.max(np.abs(X[:, :2]), axis=1)  # distance of the target row from the centre
    assert np.all((r > h.aperture / 2) & (r < h.frame_outer / 2))
    for side in range(4):  # 3 per side, counter-clockwise from +x
        a = side * math.pi / 2
        nrm = np.array([math.cos(a), math.sin(a)])
        assert np.allclose(X[3 * side:3 * side + 3, :2] @ nrm, default.frame.target_distance)
    assert default.region_half > default.frame.target_distance + default.frame.target_semi_axes[1]


def test_target_poses_seeded_and_in_view(default, rig):
    import cv2

    P = target_poses(default, rig)
    assert P.shape == (20, 4, 4) and np.array_equal(P, target_poses(default, rig))
    cam = rig.camera
    K = np.array([[cam.focal_length / cam.pixel_pitch, 0, cam.width_px / 2],
                  [0, cam.focal_length / cam.pixel_pitch, cam.height_px / 2], [0, 0, 1]])
    hx, hy = default.target.board_half_size()
    corners = np.array([[sx * hx, sy * hy, 0] for sx in (-1, 1) for sy in (-1, 1)])
    tilts = []
    for T in P:
        assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
        uv, _ = cv2.projectPoints(corners, cv2.Rodrigues(T[:3, :3])[0], T[:3, 3], K, None)
        uv = uv.reshape(-1, 2)
        assert np.all((uv >= 0) & (uv < [cam.width_px, cam.height_px]))
        tilts.append(math.degrees(math.acos(T[2, 2])))
    assert max(tilts) <= 30.0 + 1e-9 and max(tilts) > 15  # varied tilts, within the limit
    pts = default.target.object_points()
    assert pts.shape == (44, 3) and np.allclose(pts.mean(0)[:2], 0, atol=default.target.spacing)


def test_colorchecker_spectra_match_colour_reference(default):
    """The patch spectra (BabelColor average) reproduce colour-science's 'ColorChecker24 - After
    November 2014' Lab under D50 to about 1 Delta E 2000 (a different measurement batch: ~1 is
    expected, so the bound is 2.5 at most and 1.2 for the median)."""
    import colour

    from twin.simulator.render import colorchecker_spectra, spectrum_xyz

    wl, refl = colorchecker_spectra(default.colorchecker.reference)
    assert refl.shape[0] == 24 and colorchecker_layout(default).shape == (24, 2)
    ref = colour.CCS_COLOURCHECKERS["ColorChecker24 - After November 2014"]
    d50 = colour.SDS_ILLUMINANTS["D50"]
    ill = np.interp(wl, d50.wavelengths, d50.values)
    white = spectrum_xyz(wl, ill)
    de = [colour.delta_E(colour.XYZ_to_Lab(spectrum_xyz(wl, r * ill) / white[1], colour.XYZ_to_xy(white)),
                         colour.XYZ_to_Lab(colour.xyY_to_XYZ(xyY), ref.illuminant), method="CIE 2000")
          for r, xyY in zip(refl, ref.data.values())]
    assert np.median(de) < 1.2 and max(de) < 2.5
