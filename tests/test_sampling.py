"""Sampling patterns: counts from the thesis and the public databases, user files."""
import json
import math

import numpy as np
import pytest

from twin.errors import RigTwinError
from twin.planner.sampling import disk_grid_hemisphere, fibonacci_hemisphere, make_pattern, read_directions


def test_fibonacci_thesis_count():
    d = fibonacci_hemisphere(40)
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0)
    assert np.sum(d[:, 2] >= math.sin(math.radians(5))) == 37  # thesis 3.1.2


def test_fibonacci_equal_area():
    # z is uniform: equal-area bands hold equal counts (+-1 for band edges)
    z = fibonacci_hemisphere(1000)[:, 2]
    counts, _ = np.histogram(z, bins=10, range=(0, 1))
    assert np.all(np.abs(counts - 100) <= 1)


@pytest.mark.parametrize("name,n,rings", [("ubo2014", 151, 10), ("utia", 81, 6)])
def test_database_rings(name, n, rings):
    p = make_pattern(name)
    assert p.n_views == n and p.n_lights == n
    theta = np.round(np.degrees(np.arccos(p.views[:, 2])), 6)
    assert len(np.unique(theta)) == rings
    assert theta.max() == 75.0


def test_thesis_lights_around_backscatter():
    p = make_pattern("thesis")
    for v, lights in zip(p.views, p.lights):
        extra = lights[-4:]
        arcs = np.degrees(np.arccos(np.clip(extra @ v, -1, 1)))
        assert np.allclose(arcs, 6.0)  # 1 deg beyond the 5 deg occlusion cone
        assert len(lights) == 44


def test_grid_lift_on_hemisphere():
    for lift in ("equal_area", "orthographic"):
        d = disk_grid_hemisphere(9, lift)
        assert np.allclose(np.linalg.norm(d, axis=1), 1.0) and np.all(d[:, 2] > 0)
        assert any(np.allclose(x, [0, 0, 1]) for x in d)  # odd grid has the centre


def test_unknown_pattern():
    with pytest.raises(RigTwinError, match="unknown pattern 'spiral'"):
        make_pattern("spiral")


def test_csv_file(tmp_path):
    f = tmp_path / "d.csv"
    f.write_text("az_deg,el_deg,kind\n0,30,view\n90,45,light\n180,60,light\n")
    d = read_directions(f)
    assert d["view"].shape == (1, 3) and d["light"].shape == (2, 3)
    assert np.allclose(d["light"][0], [0, math.cos(math.radians(45)), math.sin(math.radians(45))], atol=1e-12)


@pytest.mark.parametrize("text,match", [
    ("x,y,z\n0,0,1\n1,0,-0.1\n", "line 3: direction .* below the horizon"),
    ("x,y,z\n0,nan,1\n", "line 2: NaN"),
    ("a,b\n1,2\n", "header must name"),
])
def test_csv_errors(tmp_path, text, match):
    f = tmp_path / "d.csv"
    f.write_text(text)
    with pytest.raises(RigTwinError, match=match):
        read_directions(f)


def test_json_file(tmp_path):
    f = tmp_path / "d.json"
    f.write_text(json.dumps({"views": [[0, 0, 1], {"az_deg": 10, "el_deg": 20}], "lights": [[1, 0, 1]]}))
    d = read_directions(f)
    assert d["view"].shape == (2, 3)
    assert np.allclose(d["light"][0], [2 ** -0.5, 0, 2 ** -0.5])
    f.write_text(json.dumps({"views": [[0, 0, -1]], "lights": [[1, 0, 1]]}))
    with pytest.raises(RigTwinError, match=r"views\[0\].*below the horizon"):
        read_directions(f)
