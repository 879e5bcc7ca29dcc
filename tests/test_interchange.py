"""BTF interchange (pipeline.btf.interchange, rigtwin export, docs/interchange.md): the field's
formats written by the project and read back by btf-extractor, files written by the test itself
from the formats' specifications read by the project, bad input, and fit on each format."""
import struct
import sys
import types
import typing
import zipfile

import numpy as np
import pytest

from pipeline import btf_io
from pipeline.btf import dataset as D
from pipeline.btf.pca import truncated_svd
from pipeline.btf import interchange as X
from pipeline.btf import interchange_write as W
from rigtwin.cli import main
from twin.errors import RigTwinError
from twin.planner.sampling import fibonacci_hemisphere

SHAPE = (6, 5)  # rows x cols: not square, so a transposed or flipped layout shows


def abrdf(light, view, albedo):
    """(P, rows, cols, 3) smooth analytic reflectance: Lambert plus a Blinn-Phong lobe."""
    h = light + view
    h /= np.linalg.norm(h, axis=1, keepdims=True)
    lam = albedo[None] / np.pi * light[:, 2, None, None, None]
    lobe = 0.2 * np.clip(h[:, 2], 0, 1) ** 20 * light[:, 2]
    return (lam + lobe[:, None, None, None]).astype(np.float32)


@pytest.fixture
def albedo(rng):
    return rng.uniform(0.1, 0.7, SHAPE + (3,)).astype(np.float32)


@pytest.fixture
def btf_dir(tmp_path, albedo, rng):
    """A BTF_DIR of 6 x 5 texels at 7 views x 9 lights (an irregular sampling, not a format's grid)."""
    out = tmp_path / "btf"
    views, lights = fibonacci_hemisphere(7), fibonacci_hemisphere(9, 0.5)
    L, V = np.tile(lights, (7, 1)), np.repeat(views, 9, 0)
    vals = abrdf(L, V, albedo)
    recs = []
    for i in range(len(L)):
        name = btf_io.texture_name(i, L[i], V[i])
        btf_io.write_exr(out / "textures" / f"{name}.exr", vals[i])
        recs.append({"id": i, "name": name, "light_dir": L[i].tolist(), "view_dir": V[i].tolist()})
    btf_io.write_exr(out / "height.exr", rng.normal(0, 2, SHAPE).astype(np.float32))
    btf_io.write_manifest(out, {"grid": {"x0_m": 0.01, "y0_m": -0.02, "spacing_m": 1e-4, "shape": list(SHAPE)},
                                "configurations": recs})
    return out


def grid_btf(grid, albedo):
    gl, gv = X.grid_configurations(grid)
    return D.BTFData(abrdf(gl, gv, albedo).reshape(len(gl), -1, 3), gl, gv, SHAPE, name="synthetic")


SMALL = X.grid_81()[[0, 1, 3, 8, 14, 30, 50]]  # 7 of the 81 directions: 49 configurations, quick


def ubo2014_cy():
    try:
        import ubo2014_cy as m  # btf-extractor's compiled UBO2014 reader (Makefile install)
    except ImportError:
        pytest.skip("btf-extractor is not installed: its build failed here (the Makefile says why)")
    return m


def ubo2003_cls():
    """btf-extractor's Ubo2003. Its module imports nptyping 1.x for type hints only, and nptyping
    1.x does not import under numpy 2 (np.compat is gone): a stand-in for those hints."""
    pytest.importorskip("ubo2014_cy", reason="btf-extractor is not installed: its build failed here")
    if "nptyping" not in sys.modules:
        stub = types.ModuleType("nptyping")

        class NDArray:
            def __class_getitem__(cls, item):
                return typing.Any

        stub.NDArray = NDArray
        sys.modules["nptyping"] = stub
    from btf_extractor.ubo2003 import Ubo2003

    return Ubo2003


def angle_key(light, view, ndigits=1):
    tl, pl = X.theta_phi(light)
    tv, pv = X.theta_phi(view)
    return tuple(round(float(a), ndigits) for a in (tl, pl, tv, pv))


def extractor_keys(angles_set, light, view):
    """btf-extractor's (tl, pl, tv, pv) key of each configuration: the nearest of its keys (it
    rounds float32 angles to 0.1 degree), asserted within 0.1 degree of the direction."""
    from scipy.spatial import cKDTree

    ks = list(angles_set)
    a = np.array(ks, float)
    pts = np.concatenate([btf_io.direction_from_theta_phi_deg(a[:, 0], a[:, 1]),
                          btf_io.direction_from_theta_phi_deg(a[:, 2], a[:, 3])], 1)
    dist, idx = cKDTree(pts).query(np.concatenate([light, view], 1))
    assert dist.max() < np.radians(0.1), np.degrees(dist.max())
    return [ks[i] for i in idx]


# ---------------------------------------------------------------------------------------------
# UBO2014


def test_ubo2014_read_back_by_btf_extractor(tmp_path, btf_dir):
    """The project's .btf (151 x 151, resampled from an irregular BTF_DIR): btf-extractor finds
    every direction pair and decodes the same values as this reader (its image is the file's rows
    reversed, BGR, clamped to [0, 1])."""
    ext = ubo2014_cy()
    out = tmp_path / "m.btf"
    rep = W.write_ubo2014(D.load_btf_dir(btf_dir), out, spacing_m=1e-4)
    assert rep["configurations"] == 151 * 151 and not rep["identity"]
    ours = X.open_btf(out).read()
    e = ext.Ubo2014(str(out))
    assert e.img_shape == (SHAPE[1], SHAPE[0], 3)  # (width, height, 3)
    keys = extractor_keys(e.angles_set, ours.light, ours.view)
    assert len(e.angles_set) == 151 * 151 and len(set(keys)) == 151 * 151  # every pair, each once
    worst = 0.0
    for p in range(0, ours.n_angles, 37):
        theirs = e.angles_to_image(*keys[p])[::-1, :, ::-1]
        mine = np.clip(ours.values[p].reshape(SHAPE + (3,)), 0, 1)
        # both sum the same float16 products in float32: float16's 2^-11 relative step bounds the gap
        worst = max(worst, float(np.max(np.abs(theirs - mine) / np.maximum(np.abs(mine), 1e-3))))
    assert worst < 2 ** -11, worst


def spec_btf(path, lights_tp, views_tp, width, height, U, SxV, colour_model=11, version=4):
    """A UBO2014 .btf written here from the layout (module docstring of interchange, as
    btf-extractor's loader reads it), independent of the project's writer."""
    def c80(s):
        return s.encode() + b"\0" * (80 - len(s))

    xml = b"<test/>"
    body = c80("test setup") + c80("test sensor") + c80("test lamp") + struct.pack("<4f", 10.0, 1, 1, 1)
    if version > 1:
        body += struct.pack("<I", 0)
    if version > 2:
        body += struct.pack("<I", len(xml)) + xml
    if version > 3:
        body += struct.pack("<I", 3) + b"".join(struct.pack("<I", 1) + c for c in (b"Y", b"U", b"V"))
    b = b"!DFMF08FC" + struct.pack("<II", 8 + len(body), version) + body
    b += struct.pack("<I", len(views_tp))
    for v in views_tp:
        b += struct.pack("<2f", *v) + struct.pack("<I", len(lights_tp)) + np.asarray(lights_tp, "<f4").tobytes()
    b += struct.pack("<II", width, height) + struct.pack("<II", U[0].shape[1], colour_model)
    b += np.zeros(3, "<f4").tobytes() + np.eye(3, dtype="<f4").tobytes()
    for u, s in zip(U, SxV):
        k = u.shape[1]
        b += struct.pack("<BIII", 2, k, u.shape[0], s.shape[0]) + np.ones(k, "<f2").tobytes()
        b += np.asarray(u, "<f2").tobytes() + np.asarray(s, "<f2").tobytes()
    path.write_bytes(b)
    return b


@pytest.fixture
def spec_file(tmp_path, rng):
    """3 lights x 3 views, 4 x 3 texels (width 4, height 3), rank 2 per channel, colour model 11."""
    lights = np.radians([[0, 0], [30, 45], [60, 200]])
    views = np.radians([[10, 90], [45, 0], [70, 300]])
    w, h = 4, 3
    U = [rng.uniform(-1, 1, (9, 2)).astype(np.float16) for _ in range(3)]
    SxV = [rng.uniform(-0.5, 0.5, (w * h, 2)).astype(np.float16) for _ in range(3)]
    SxV[0] = (SxV[0] - 2.0).astype(np.float16)  # log Y around -2
    path = tmp_path / "spec.btf"
    spec_btf(path, lights, views, w, h, U, SxV)
    # the decoding the specification gives, in float64, row r of the file = row r here
    c = np.stack([U[i].astype(np.float64) @ SxV[i].astype(np.float64).T for i in range(3)], -1)  # (9, 12, 3)
    y = np.exp(c[..., 0]) - 1e-5
    yuv = np.stack([y, c[..., 1] * y + 1e-5, c[..., 2] * y + 1e-5], -1)
    M = np.array([[1.0, 0.0, 1.13983], [1.0, -0.39465, -0.5806], [1.0, 2.03211, 0.0]])
    return path, lights, views, (h, w), yuv @ M.T


def test_ubo2014_file_from_the_specification(spec_file):
    """A file the test wrote from the layout: directions, texel order and values as specified
    (float32 products of float16 factors: 1e-6 relative)."""
    path, lights, views, shape, truth = spec_file
    b = X.open_btf(path)
    assert b.shape == shape and b.n_configurations == 9 and b.meta["pixels_per_mm"] == 10.0
    d = b.read()
    want_l = X._sphere(lights)
    assert np.allclose(d.light[:3], want_l, atol=1e-6) and np.allclose(d.view[::3], X._sphere(views), atol=1e-6)
    assert np.allclose(d.light[5], want_l[2]) and np.allclose(d.view[5], X._sphere(views)[1])  # p = view * 3 + light
    assert np.allclose(d.values, truth, rtol=1e-5, atol=1e-7)
    # streaming: a texel window and a configuration subset decode the same numbers
    part = b.read(window=(slice(1, 3), slice(1, 4)), configs=[7, 2])
    full = d.values.reshape(9, *shape, 3)
    assert part.shape == (2, 3) and np.array_equal(part.values, full[[7, 2], 1:3, 1:4].reshape(2, -1, 3))
    assert np.allclose(part.light, d.light[[7, 2]])


def test_ubo2014_specification_agrees_with_btf_extractor(spec_file):
    """The test's reading of the layout is btf-extractor's: its image is the file's rows reversed, BGR."""
    ext = ubo2014_cy()
    path, lights, views, shape, truth = spec_file
    e = ext.Ubo2014(str(path))
    d = X.open_btf(path).read()
    keys = extractor_keys(e.angles_set, d.light, d.view)
    for p in range(9):
        img = e.angles_to_image(*keys[p])[::-1, :, ::-1]
        assert np.allclose(img, np.clip(truth[p].reshape(*shape, 3), 0, 1), rtol=1e-5, atol=1e-6)


def test_ubo2014_writer_error_and_grid(tmp_path, albedo):
    """On a BTF already on the written grid nothing is resampled, and the reported error is the
    decoded file's against the source. 30 texels x 49 configurations have rank <= 30, all kept,
    so only float16 is lost (2^-11 relative per factor: below 2e-3 of the values' rms); two
    components lose more."""
    data = grid_btf(SMALL, albedo)
    rep = W.write_ubo2014(data, tmp_path / "g.btf", grid=SMALL)
    assert rep["identity"] and "none" in rep["resampling"] and "source" not in rep["error"]
    back = X.load_btf(tmp_path / "g.btf")
    e = np.sqrt(np.mean((back.values.astype(np.float64) - data.values) ** 2))
    assert rep["error"]["grid"]["rms"] == pytest.approx(e, rel=1e-6)
    assert rep["error"]["grid"]["rms_relative"] < 2e-3
    few = W.write_ubo2014(data, tmp_path / "k2.btf", grid=SMALL, components=2)
    assert few["components"] == [2, 2, 2] and few["error"]["grid"]["rms"] > 3 * rep["error"]["grid"]["rms"]


# ---------------------------------------------------------------------------------------------
# UBO2003 / ATRIUM and UTIA


@pytest.mark.parametrize("fmt", ["ubo2003", "atrium"])
def test_image_archive_read_back_by_btf_extractor(tmp_path, btf_dir, fmt):
    """81 x 81 JPEGs named by angles: btf-extractor finds all 6561 and its 8-bit pixels are the
    ones this reader decodes (sRGB, times the recorded scale): equal to float32 rounding."""
    Ubo2003 = ubo2003_cls()
    out = tmp_path / "m.zip"
    rep = W.write_btf(D.load_btf_dir(btf_dir), fmt, out)
    assert rep["configurations"] == 6561 and "barycentric" in rep["resampling"]
    e = Ubo2003(str(out))
    ours = X.open_btf(out)
    assert ours.format == fmt
    d = ours.read()
    keys = [angle_key(d.light[p], d.view[p], 0) for p in range(d.n_angles)]
    assert {tuple(int(a) for a in k) for k in keys} == set(e.angles_set) and len(e.angles_set) == 6561
    for p in range(0, 6561, 97):
        raw = e.angles_to_image(*(int(a) for a in keys[p]))[..., ::-1] / 255.0
        assert np.allclose(X.srgb_to_linear(raw) * rep["scale"], d.values[p].reshape(SHAPE + (3,)), rtol=1e-6, atol=1e-7)
    # 8-bit sRGB steps (0.4 % at mid grey, more in the darks), JPEG at quality 100 / 4:4:4 and the
    # 0.1 % brightest values clipped at the scale (the lobe's peaks): measured 1.1 % of the rms
    assert rep["error"]["grid"]["rms_relative"] < 0.02


def test_image_archive_from_the_specification(tmp_path, rng):
    """A zip the test wrote with Pillow: images 'tlTTT plPPP tvTTT pvPPP.jpg' in a folder, 2 lights
    x 2 views, 8-bit sRGB; PNG losslessly, so values are the sRGB decode of the pixels exactly."""
    from PIL import Image

    angles = [(tl, pl, tv, pv) for tv, pv in ((0, 0), (45, 120)) for tl, pl in ((15, 60), (60, 300))]
    pix = {}
    with zipfile.ZipFile(tmp_path / "a.zip", "w") as z:
        for a in angles:
            img = rng.integers(0, 256, (3, 4, 3), dtype=np.uint8)
            buf = __import__("io").BytesIO()
            Image.fromarray(img).save(buf, format="PNG")
            z.writestr("MATERIAL/tl{:03d} pl{:03d} tv{:03d} pv{:03d}.png".format(*a), buf.getvalue())
            pix[a] = img
    d = X.load_btf(tmp_path / "a.zip")
    assert d.n_angles == 4 and d.shape == (3, 4)
    for p in range(4):
        a = tuple(int(round(v)) for v in angle_key(d.light[p], d.view[p], 0))
        lin = ((pix[a] / 255.0 + 0.055) / 1.055) ** 2.4
        lin = np.where(pix[a] / 255.0 <= 0.04045, pix[a] / 255.0 / 12.92, lin)
        assert np.allclose(d.values[p].reshape(3, 4, 3), lin, rtol=1e-5, atol=1e-7)
    assert np.allclose(d.view[2], btf_io.direction_from_theta_phi_deg(45, 120))


def test_utia_folder_round_trip_and_independent(tmp_path, albedo):
    """The writer's UTIA folder reads back exactly (float32 EXR); a folder the test wrote with
    names of its own style reads with its directions."""
    grid = X.grid_81()[:5]
    data = grid_btf(grid, albedo)
    rep = W.write_utia(data, tmp_path / "utia", grid=grid)
    back = X.load_btf(tmp_path / "utia")
    assert rep["identity"] and np.array_equal(back.values, data.values) and np.allclose(back.light, data.light)
    own = tmp_path / "own"
    img = albedo.astype(np.float32)
    for tv, pv in ((0, 0), (30, 90)):
        for tl, pl in ((15, 0), (75, 345)):
            btf_io.write_exr(own / f"wool_tl{tl:03d}_pl{pl:03d}_tv{tv:03d}_pv{pv:03d}.exr", img * (1 + tl / 100))
    d = X.load_btf(own)
    assert d.n_angles == 4 and np.allclose(d.light[1], btf_io.direction_from_theta_phi_deg(75, 345))
    assert np.allclose(d.values[1], (img * 1.75).reshape(-1, 3))


# ---------------------------------------------------------------------------------------------
# bad input: one line naming the file and the entry


def run(capsys, argv):
    code = main(argv)
    return code, capsys.readouterr().err.strip().splitlines()


def test_truncated_btf(tmp_path, capsys, albedo):
    W.write_ubo2014(grid_btf(SMALL, albedo), tmp_path / "g.btf", grid=SMALL)
    b = (tmp_path / "g.btf").read_bytes()
    for cut, entry in ((len(b) - 7, "channel 2 S V^T"), (470, "directions"), (20, "header")):
        (tmp_path / "t.btf").write_bytes(b[:cut])
        code, err = run(capsys, ["fit", str(tmp_path / "t.btf"), "--model", "pca", "--out", str(tmp_path / "m")])
        assert code == 2 and len(err) == 1 and "Traceback" not in err[0], err
        assert str(tmp_path / "t.btf") in err[0] and f"truncated in {entry}" in err[0], err


def test_archive_missing_image_and_bad_name(tmp_path, capsys):
    from PIL import Image

    buf = __import__("io").BytesIO()
    Image.fromarray(np.zeros((2, 2, 3), np.uint8)).save(buf, format="PNG")
    names = ["tl000 pl000 tv000 pv000.png", "tl030 pl090 tv000 pv000.png", "tl000 pl000 tv045 pv180.png"]
    with zipfile.ZipFile(tmp_path / "miss.zip", "w") as z:
        for n in names:
            z.writestr(n, buf.getvalue())
    code, err = run(capsys, ["export", str(tmp_path / "miss.zip"), "--format", "utia", "--out", str(tmp_path / "u")])
    assert code == 2 and len(err) == 1 and str(tmp_path / "miss.zip") in err[0]
    assert "'tl030 pl090 tv045 pv180.png' missing" in err[0], err
    with zipfile.ZipFile(tmp_path / "name.zip", "w") as z:
        z.writestr("tl000 pl000 tv000 pv000.png", buf.getvalue())
        z.writestr("light0_view3.png", buf.getvalue())
    code, err = run(capsys, ["fit", str(tmp_path / "name.zip"), "--out", str(tmp_path / "m")])
    assert code == 2 and len(err) == 1 and "entry 'light0_view3.png': name does not parse as angles" in err[0], err
    with zipfile.ZipFile(tmp_path / "corrupt.zip", "w") as z:
        z.writestr("tl000 pl000 tv000 pv000.jpg", b"not a jpeg")
    with pytest.raises(RigTwinError, match=r"corrupt.zip: entry 'tl000 pl000 tv000 pv000.jpg': not a readable image"):
        X.open_btf(tmp_path / "corrupt.zip")


def test_window_past_the_file(tmp_path, spec_file):
    path = spec_file[0]
    with pytest.raises(RigTwinError, match="past the 3x4 texels"):
        X.open_btf(path).read(window=(slice(0, 4), slice(0, 2)))


# ---------------------------------------------------------------------------------------------
# the command line: export and fit on each format


@pytest.mark.parametrize("fmt,out", [("ubo2014", "m.btf"), ("ubo2003", "m.zip"), ("utia", "utia")])
def test_export_cli(tmp_path, capsys, btf_dir, fmt, out):
    """rigtwin export writes the format's full grid, states the resampling and the error."""
    code = main(["export", str(btf_dir), "--format", fmt, "--out", str(tmp_path / out), "--report", str(tmp_path / "r.json")])
    text = capsys.readouterr().out
    assert code == 0 and "pair_weights method 'barycentric'" in text and "error at the format's configurations" in text
    if fmt == "ubo2014":
        assert "DFMF:" in text and "error at the source's configurations" in text
    rep = __import__("json").loads((tmp_path / "r.json").read_text())
    assert X.open_btf(tmp_path / out).n_configurations == rep["configurations"] == (22801 if fmt == "ubo2014" else 6561)


@pytest.mark.parametrize("fmt,out", [("ubo2014", "m.btf"), ("ubo2003", "m.zip"), ("utia", "utia")])
def test_fit_on_each_format(tmp_path, capsys, albedo, fmt, out):
    """rigtwin fit reads each format and prints the Table 4.2 comparison (neural(8) against
    PCA(8)); files on 7 of the grid's directions (49 configurations) keep it quick."""
    W.write_btf(grid_btf(SMALL, albedo), fmt, tmp_path / out, grid=SMALL)
    code = main(["fit", str(tmp_path / out), "--model", "neural", "--latent", "8", "--steps", "40", "--train-crop", "0",
                 "--threads", "1", "--no-progress", "--out", str(tmp_path / "model")])
    text = capsys.readouterr().out
    assert code == 0 and "Table 4.2: neural(8) rms" in text and "against PCA(8)" in text, text
    assert "(49 configurations, 6x5 texels)" in text


def test_mesh_round_trip(tmp_path, capsys, btf_dir):
    """PLY and GLB of height.exr: trimesh loads both, the heights come back within float32's
    precision of the metre coordinates (1e-7 relative of 2 cm: 2e-9 m = 2e-5 texel), and
    Mitsuba loads the PLY with its uv."""
    import trimesh

    from pipeline.btf.mesh import heights_from_mesh
    from pipeline.grid import TexelGrid

    code = main(["export", str(btf_dir), "--format", "mesh", "--out", str(tmp_path / "relief.ply")])
    assert code == 0 and "uv_scale \"5 6\"" in capsys.readouterr().out
    grid = TexelGrid.from_dict(btf_io.read_manifest(btf_dir)["grid"])
    h = btf_io.read_height(btf_dir)
    for ext in ("ply", "glb"):
        m = trimesh.load(tmp_path / f"relief.{ext}", force="mesh", process=False)
        assert len(m.vertices) == 30 and len(m.faces) == 2 * 5 * 4
        assert np.allclose(heights_from_mesh(m, grid), h, atol=2e-5, rtol=0)
        assert m.visual.uv.shape == (30, 2) and np.allclose(m.visual.uv.max(0), [0.9, 11 / 12])
        assert np.all(m.face_normals[:, 2] > 0) or np.mean(m.face_normals[:, 2] > 0) > 0.5
    import mitsuba as mi

    if mi.variant() is None:
        mi.set_variant("scalar_rgb")
    s = mi.load_dict({"type": "ply", "filename": str(tmp_path / "relief.ply")})
    assert s.vertex_count() == 30 and s.face_count() == 40 and s.has_vertex_texcoords()


def test_library_api(tmp_path, btf_dir, albedo):
    import rigtwin

    out = tmp_path / "g.btf"
    rep = rigtwin.export(btf_dir, "ubo2014", out, grid=SMALL)
    assert rep["configurations"] == 49
    d = rigtwin.load_btf(out, window=(slice(0, 2), slice(1, 3)), configs=[0, 5])
    assert d.values.shape == (2, 4, 3) and rigtwin.open_btf(out).shape == SHAPE
    m = rigtwin.fit(out, model="pca", latent=4)
    assert m["model"] == "pca" and np.isfinite(m["rms"])


def readme_example() -> str:
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    blocks = [b.split("```", 1)[0] for b in text.split("```python\n")[1:]]
    mine = [b for b in blocks if "rigtwin.mitsuba.set_variant()" in b]
    assert len(mine) == 1, "the README's interchange example is missing"
    return mine[0]


def test_readme_example_renders_a_fitted_model(tmp_path, monkeypatch, rng):
    """The README's Python example, run as written in a folder holding a UBO2014 material.btf:
    the fitted neural model renders through {"type": "btf", "filename": "model"}."""
    import warnings

    from twin.simulator import render as R
    from twin.simulator import btf_bsdf

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        if R.choose_variant().startswith("scalar"):
            pytest.skip("the btf kernel needs a JIT variant (no CUDA, no libLLVM >= 16 here)")
    code = readme_example()
    assert len(code.strip().splitlines()) <= 11
    albedo = rng.uniform(0.1, 0.7, (16, 16, 3)).astype(np.float32)
    gl, gv = X.grid_configurations(SMALL)
    W.write_ubo2014(D.BTFData(abrdf(gl, gv, albedo).reshape(len(gl), -1, 3), gl, gv, (16, 16)), tmp_path / "material.btf",
                    grid=SMALL)
    monkeypatch.chdir(tmp_path)
    ns = {}
    exec(compile(code, "README.md", "exec"), ns)
    img = np.array(ns["image"])
    assert img.shape == (48, 48, 3) and np.all(np.isfinite(img))
    assert (tmp_path / "model" / "model.json").exists()
    keys = [k for (p, _), k in btf_bsdf._FILE_KEYS.items() if p == str((tmp_path / "model").resolve())]
    assert keys and btf_bsdf._MODELS[keys[-1]].kind == "neural"
    # the cloth covers the frame's centre and is lit: a Lambert-like 0.1-0.7 albedo under 3 W/m^2
    centre = img[16:32, 16:32].mean()
    assert 0.01 < centre < 3.0, centre


def test_randomized_svd_is_near_optimal(rng):
    """Above gram_max the writer's SVD (pca.truncated_svd) is a randomized range finder: on a
    rank-12 matrix plus noise its rank-8 error is within 2 % of the exact SVD's (Halko et al. 2011
    bound with two power iterations: a few per cent at most for this spectrum). The exact one is
    LAPACK's; the Gram path (min side <= gram_max) equals it."""
    B = (rng.normal(size=(300, 12)) * np.logspace(0, -1.5, 12)) @ rng.normal(size=(12, 200))
    B = (B + 1e-3 * rng.normal(size=B.shape)).astype(np.float32)
    u, s, vt = np.linalg.svd(B.astype(np.float64), full_matrices=False)
    gram, rand = truncated_svd(B, 8), truncated_svd(B, 8, gram_max=10)
    err = [np.linalg.norm(B - (u * s) @ v.T) for u, s, v in (gram, rand)]
    exact = float(np.sqrt(np.sum(s[8:] ** 2)))
    assert np.allclose(gram[1], s[:8], rtol=1e-6) and abs(err[0] - exact) <= 1e-6 * np.linalg.norm(B)
    assert rand[0].shape == (300, 8) and np.allclose(rand[0].T @ rand[0], np.eye(8), atol=1e-6)
    assert not np.array_equal(rand[1], gram[1])  # the randomized path ran, not the Gram one
    assert err[1] <= 1.02 * exact, (err, exact)
