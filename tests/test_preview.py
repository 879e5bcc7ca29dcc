"""The material preview (twin/simulator/preview.py): the cloth mesh, and renders of a Lambertian
sampled BTF on it.

Tolerances: the cloth's normals are trimesh's smooth vertex normals of a heightfield whose
slopes stay below 45 deg, so every normal points up (z > 0.5) and agrees with its faces'
winding. Renders of albedo a and 2a: the direct light (sun and sky) is linear in a; the second
bounce between folds goes as a^2 and is small on these gentle folds, so the ratio over the
cloth's pixels lies in [1.95, 2.25] (measured 2.005 at 32 px, 4 spp); same seed, same image.
"""

from pathlib import Path

import numpy as np
import pytest

from pipeline.btf.render_model import model_from_arrays
from twin.planner.sampling import fibonacci_hemisphere
from twin.simulator import preview as PV


@pytest.fixture(scope="module")
def mi(jit_mi):
    return jit_mi


def test_cloth_mesh_uv_and_normals():
    mesh, uv = PV.cloth_mesh(n=24)
    assert uv.min() == 0.0 and uv.max() == 1.0 and len(uv) == len(mesh.vertices) == 25 * 25
    n = np.asarray(mesh.vertex_normals)
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-6) and n[:, 2].min() > 0.5
    assert np.all(np.asarray(mesh.face_normals)[:, 2] > 0)  # counter-clockwise seen from above
    # u runs along x and v along y: the BTF's texel axes follow the mesh's
    assert np.corrcoef(uv[:, 0], mesh.vertices[:, 0])[0, 1] > 0.999 and np.corrcoef(uv[:, 1], mesh.vertices[:, 1])[0, 1] > 0.999


def _lambertian(albedo):
    views = fibonacci_hemisphere(12, 0.1)
    lights = fibonacci_hemisphere(40, 0.05)
    L = np.repeat(lights[None], len(views), 0).reshape(-1, 3)
    V = np.repeat(views, len(lights), 0)
    vals = np.broadcast_to((albedo / np.pi * L[:, 2])[:, None, None, None], (len(L), 4, 4, 3)).copy()
    return model_from_arrays(vals, L, V)


def test_preview_of_a_lambertian_btf_is_linear_in_albedo_and_seeded(mi, tmp_path):
    dark = PV.render_preview(_lambertian(0.0), size=32, spp=4)
    a = PV.render_preview(_lambertian(0.3), size=32, spp=4)
    a2 = PV.render_preview(_lambertian(0.3), size=32, spp=4)
    b = PV.render_preview(_lambertian(0.6), size=32, spp=4)
    assert a.shape == (32, 32, 3) and np.all(np.isfinite(b))
    np.testing.assert_array_equal(a, a2)
    cloth = dark.sum(-1) == 0  # a black cloth: only the sky is seen around it
    assert 0.2 < cloth.mean() < 0.95 and np.all(a[cloth] > 0)
    ratio = b[cloth].sum() / a[cloth].sum()
    assert 1.95 < ratio < 2.25
    # pixels that see only the sky (the constant environment) do not depend on the albedo
    sky = np.all(np.abs(dark - PV.SKY_RADIANCE) < 1e-6, -1)
    assert sky.mean() > 0.05
    np.testing.assert_allclose(a[sky], dark[sky], rtol=1e-6)
    info = PV.write_preview(tmp_path / "p.png", _lambertian(0.3), size=32, spp=4)
    assert (tmp_path / "p.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and info["mean_radiance"] > 0


def test_fit_preview_writes_the_model_on_the_cloth(mi, tmp_path, capsys):
    """`rigtwin fit --preview`: MODEL_DIR/preview.png beside metrics.json, named in the output."""
    from rigtwin.cli import main as cli

    out = tmp_path / "m"
    scene = str(Path(__file__).resolve().parents[1] / "scenes" / "default.yaml")
    assert cli(["fit", "--truth", scene, "--sample", "2", "--crop", "8", "--model", "pca",
                "--latent", "4", "--out", str(out), "--preview", "--no-progress"]) == 0
    assert (out / "preview.png").read_bytes()[:4] == b"\x89PNG" and (out / "metrics.json").exists()
    assert f"preview: {(out / 'preview.png').resolve()}" in capsys.readouterr().out
