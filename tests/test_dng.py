"""DNG output: rawpy round trip (bit-exact values, CFA pattern, levels, colour matrix), sidecar,
byte-identical files from the same seed, atomic writes, bad input."""
import json
import math

import numpy as np
import pytest
import rawpy

from twin.simulator import dng
from twin.simulator.dng import read_dng, sidecar_path, write_dng
from twin.errors import RigTwinError
from twin.simulator.sensor import REFERENCE_LED_IRRADIANCE, SensorModel

SHAPE = (64, 96)
SPECTRALON = 0.99 / math.pi * math.cos(math.radians(3.0)) * REFERENCE_LED_IRRADIANCE


@pytest.fixture(scope="module")
def model(rig):
    return SensorModel.from_rig(rig)


def test_round_trip_bit_exact(model, rng, tmp_path):
    cfa = rng.integers(0, model.white_level + 1, SHAPE, dtype=np.uint16)
    cfa[0, :4] = [0, 1, model.white_level - 1, model.white_level]  # the extremes
    p = write_dng(tmp_path / "shot.dng", cfa, model, exposure_s=0.0625, iso=200)
    shot = read_dng(p)
    assert shot.raw.dtype == np.uint16
    np.testing.assert_array_equal(shot.raw, cfa)
    assert (shot.black_level, shot.white_level, shot.cfa) == (2047, 15510, "RGGB")
    assert (shot.exposure_s, shot.iso, shot.f_number) == (0.0625, 200.0, 22.0)
    with rawpy.imread(str(p)) as r:  # rawpy's own view, not through read_dng
        np.testing.assert_array_equal(r.raw_image_visible, cfa)
        desc = r.color_desc.decode()
        assert [[desc[i] for i in row] for row in r.raw_pattern] == [["R", "G"], ["G", "B"]]
        assert list(r.black_level_per_channel) == [2047] * 4 and r.white_level == 15510
        assert r.sizes.raw_width == SHAPE[1] and r.sizes.raw_height == SHAPE[0]
    # ColorMatrix1 exactly as written; LibRaw's own table for this camera holds the same numbers
    np.testing.assert_array_equal(shot.xyz_to_camera, np.array(model.xyz_to_camera) / 10000)
    np.testing.assert_allclose(shot.rawpy_xyz_to_camera, shot.xyz_to_camera, atol=1e-6)
    np.testing.assert_allclose(shot.as_shot_neutral, model.as_shot_neutral, atol=1e-6)


def test_noisy_shot_round_trip_and_other_cfa(rig, rng, tmp_path):
    """A real bracket shot (with clipped pixels), odd size, BGGR phase."""
    m = SensorModel.from_rig(rig, cfa="BGGR")
    rad = rng.uniform(0, 2 * SPECTRALON, (63, 95, 3))
    cfa = m.shoot(rad, 4.0, 100, rng)
    assert cfa.max() == m.white_level
    shot = read_dng(write_dng(tmp_path / "bggr.dng", cfa, m, exposure_s=4.0))
    np.testing.assert_array_equal(shot.raw, cfa)
    assert shot.cfa == "BGGR" and shot.iso == 100.0


def test_sidecar(model, rng, tmp_path):
    meta = {"configuration_id": 17, "light": "led", "exposure_index": 3,
            "camera_pose": {"R": np.eye(3).tolist(), "t_m": [0.0, 0.1, 0.9]}, "iso": 100.0}
    cfa = model.shoot(np.full(SHAPE + (3,), SPECTRALON), 0.25, 100, rng)
    p = write_dng(tmp_path / "c0017_led_e3.dng", cfa, model, exposure_s=0.25, iso=100, meta=meta)
    side = json.loads(sidecar_path(p).read_text())
    assert side == read_dng(p).meta
    assert {k: side[k] for k in meta} == meta
    assert (side["exposure_s"], side["iso"], side["dng"], side["image_size"]) == (0.25, 100.0, p.name, [96, 64])
    with pytest.raises(RigTwinError, match="contradicts"):
        write_dng(tmp_path / "x.dng", cfa, model, exposure_s=0.25, iso=100, meta={"exposure_s": 1.0})
    with pytest.raises(RigTwinError, match="JSON"):
        write_dng(tmp_path / "y.dng", cfa, model, exposure_s=0.25, meta={"pose": np.eye(3)})
    assert sorted(f.name for f in tmp_path.iterdir()) == ["c0017_led_e3.dng", "c0017_led_e3.json"]


def test_same_seed_byte_identical_files(model, tmp_path):
    rad = np.random.default_rng(2).uniform(0, SPECTRALON, SHAPE + (3,))

    def run(seed, name):
        cfa = model.shoot(rad, 1.0, 100, np.random.default_rng(seed))
        p = write_dng(tmp_path / f"{name}.dng", cfa, model, exposure_s=1.0, meta={"configuration_id": 1})
        return p.read_bytes(), sidecar_path(p).read_text().replace(p.name, "")

    a, b, c = run(11, "a"), run(11, "b"), run(12, "c")
    assert a == b
    assert a[0] != c[0]


def test_atomic_write_leaves_no_partial_file(model, rng, tmp_path, monkeypatch):
    cfa = rng.integers(0, model.white_level, SHAPE, dtype=np.uint16)

    real = dng.Path.write_bytes

    def broken(self, data):
        real(self, data[:100])  # half a file, then the disk is full
        raise OSError("disk full")

    monkeypatch.setattr(dng.Path, "write_bytes", broken)
    with pytest.raises(OSError, match="disk full"):
        write_dng(tmp_path / "s.dng", cfa, model, exposure_s=1.0)
    assert list(tmp_path.iterdir()) == []


def test_bad_input(model, rng, tmp_path):
    good = rng.integers(0, model.white_level, SHAPE, dtype=np.uint16)
    cases = [
        (lambda: write_dng(tmp_path / "a.dng", good.astype(float), model, exposure_s=1.0), "uint16"),
        (lambda: write_dng(tmp_path / "a.dng", good[None], model, exposure_s=1.0), "uint16"),
        (lambda: write_dng(tmp_path / "a.dng", good + np.uint16(model.white_level), model, exposure_s=1.0),
         "exceed the white level"),
        (lambda: write_dng(tmp_path / "a.dng", good, model, exposure_s=-1.0), "exposure_s"),
        (lambda: write_dng(tmp_path / "a.dng", good, model, exposure_s=1.0, iso=25), "iso"),
        (lambda: write_dng(tmp_path / "a.dng", good, model, exposure_s=1.0, as_shot_neutral=[1, 0, 1]),
         "as_shot_neutral"),
        (lambda: read_dng(tmp_path / "missing.dng"), "no such file"),
    ]
    for call, msg in cases:
        with pytest.raises(RigTwinError, match=msg):
            call()
    (tmp_path / "text.dng").write_text("not a raw file")
    with pytest.raises(RigTwinError, match="cannot read"):
        read_dng(tmp_path / "text.dng")
    assert sorted(f.name for f in tmp_path.iterdir()) == ["text.dng"]


def test_exposure_tags_in_the_exif_ifd(tmp_path, model, rng):
    """Conformance: ExposureTime, FNumber and ISO in the Exif IFD, not IFD0, where raw
    converters look for them; `exiftool -validate` (Debian's libimage-exiftool-perl, installed
    by `make sysdeps` as root) reports no warning where it is installed."""
    import shutil
    import subprocess

    import tifffile

    cfa = rng.integers(model.black_level, model.white_level, (64, 96)).astype(np.uint16)
    p = write_dng(tmp_path / "shot.dng", cfa, model, exposure_s=1 / 250, iso=400)
    with tifffile.TiffFile(p) as t:
        tags = t.pages[0].tags
        assert all(k not in tags for k in ("ExposureTime", "FNumber", "ISOSpeedRatings"))
        exif = tags["ExifTag"].value
        assert exif["ExposureTime"] == (1, 250) and exif["FNumber"] == (22, 1) and exif["ISOSpeedRatings"] == 400
    if shutil.which("exiftool"):
        out = subprocess.run(["exiftool", "-validate", "-warning", "-a", str(p)], capture_output=True, text=True).stdout
        assert "Validate" in out and "OK" in out and "Warning" not in out, out
