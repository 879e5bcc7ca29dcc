"""pipeline/btf: directions, preprocessing, splits, PCA, angular interpolation (no torch, no Mitsuba)."""
import numpy as np
import pytest

from pipeline.btf import dataset as D
from pipeline.btf import interpolate as I
from pipeline.btf import pca as PC
from twin.planner.sampling import fibonacci_hemisphere


def _hemi(rng, n, min_z=0.1):
    d = rng.normal(size=(n, 3))
    d[:, 2] = np.abs(d[:, 2])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d[d[:, 2] > min_z]


def test_stereographic_round_trip_and_landmarks(rng):
    d = _hemi(rng, 200, 0.0)
    # float64 round trip: error of a few ulp
    assert np.allclose(D.direction_from_stereo(D.stereo_from_direction(d)), d, atol=1e-12)
    assert np.allclose(D.stereo_from_direction([0, 0, 1.0]), [0, 0])  # zenith -> centre
    assert np.allclose(D.stereo_from_direction([0, 1.0, 0]), [0, 1])  # horizon -> unit circle, +y up


def test_whitening_inverse_and_stats(rng):
    x = rng.uniform(0, 2, (50, 7, 3)).astype(np.float32)
    wh = D.fit_whitening(x)
    y = D.preprocess(x, wh)
    # per texel: zero mean, unit std over angles and channels (float32 sums of 150 values)
    assert np.allclose(y.mean(axis=(0, 2)), 0, atol=1e-5) and np.allclose(y.std(axis=(0, 2)), 1, atol=1e-4)
    assert np.allclose(D.postprocess(y, wh), x, atol=1e-5)


def test_splits_seeded_disjoint_complete():
    a = D.split_angles(100, 0.2, seed=3)
    b = D.split_angles(100, 0.2, seed=3)
    c = D.split_angles(100, 0.2, seed=4)
    assert all(np.array_equal(u, v) for u, v in zip(a, b))
    assert not np.array_equal(a[1], c[1])
    assert len(a[1]) == 20 and len(np.intersect1d(*a)) == 0 and len(np.union1d(*a)) == 100
    tr, rest = D.crop_texels((8, 10), 4)
    assert len(tr) == 16 and len(rest) == 64 and np.all(np.isin(tr // 10, [2, 3, 4, 5]))


def test_thesis_pattern_configurations(rig):
    from twin.planner.sampling import make_pattern

    L, V = D.pattern_configurations(make_pattern("thesis"), rig)
    s = np.sin(rig.geometry.min_elevation)
    arc = np.arccos(np.clip(np.sum(L * V, 1), -1, 1))
    assert np.all(L[:, 2] >= s - 1e-12) and np.all(V[:, 2] >= s - 1e-12)
    assert np.all(arc >= rig.geometry.min_camera_light_arc - 1e-12)
    # thesis 3.1.2: 1508 configurations (37 views x 44 lights minus occluded); ours within 1 %
    assert abs(len(L) - 1508) < 15


def test_pca_exact_on_low_rank(rng):
    P, T, r = 30, 40, 5
    y = np.einsum("tk,kpc->ptc", rng.normal(size=(T, r)), rng.normal(size=(r, P, 3))).astype(np.float32)
    m = PC.fit_pca(y, r)
    # rank-r data is reproduced by rank r to float32 rounding (values of order 1)
    assert np.abs(m.reconstruct() - y).max() < 1e-4
    assert m.singular_values[r] < 1e-4 * m.singular_values[0]
    assert np.abs(PC.project_pca(m, y) - m.coeffs).max() < 1e-4
    assert np.abs(PC.fit_pca(y, r - 1).reconstruct() - y).max() > 1e-2  # one rank fewer is not exact


def test_table_4_1_sizes():
    from pipeline.btf.neural import decoder_parameters

    s = PC.pca_sizes(8, 1508, 256 * 256)
    assert s["decoder"] == 8 * 1508 * 3 == 36192  # Table 4.1: 36 k
    assert s["input"] == 296_484_864  # Table 4.1: 296,485 k
    assert s["maps"] == 524_288  # Table 4.1 lists 542 k (digits swapped?); 8 x 256^2
    # thesis: 106 units make the decoder the size of PCA(8)'s V: within 2 %
    assert abs(decoder_parameters(8) - 36192) / 36192 < 0.02


@pytest.mark.parametrize("method", list(I.METHODS))
def test_interpolation_reproduces_samples(method):
    s = fibonacci_hemisphere(40)
    idx, w = I.direction_weights(s, s, method)
    vals = np.arange(40.0)
    assert np.allclose((w * vals[idx]).sum(1), vals, atol=1e-9)


@pytest.mark.parametrize("method", list(I.METHODS))
def test_interpolation_weights_convex(method, rng):
    s = fibonacci_hemisphere(40)
    q = _hemi(rng, 100, 0.0)
    idx, w = I.direction_weights(s, q, method)
    assert np.all(w >= -1e-12) and np.allclose(w.sum(1), 1, atol=1e-9)
    assert np.all((idx >= 0) & (idx < 40))


@pytest.mark.parametrize("method", ["barycentric", "natural"])
def test_linear_precision_inside_hull(method, rng):
    # barycentric and Sibson weights reproduce functions linear in the plane (here: the
    # stereographic coordinates) exactly inside the convex hull of the samples
    s = fibonacci_hemisphere(60)
    q = _hemi(rng, 300, 0.75)  # well inside the hull (zenith region)
    idx, w = I.direction_weights(s, q, method)
    f = lambda d: D.stereo_from_direction(d) @ [0.7, -0.3] + 0.2  # noqa: E731
    assert np.allclose((w * f(s)[idx]).sum(1), f(q), atol=1e-9)


@pytest.mark.parametrize("method", list(I.METHODS))
def test_pair_weights_reproduce_sampled_configurations(method):
    from twin.planner.sampling import fibonacci_hemisphere as fib

    views = fib(8)
    lights = fib(12, 0.5)
    L = np.repeat(lights[None], len(views), 0).reshape(-1, 3)
    V = np.repeat(views, len(lights), 0)
    W = I.pair_weights(L, V, L, V, method)
    assert np.allclose(W.toarray(), np.eye(len(L)), atol=1e-9)
    q = I.pair_weights(L, V, fib(30, 0.2)[:10], fib(30, 1.1)[:10], method)
    assert np.allclose(np.asarray(q.sum(1)).ravel(), 1, atol=1e-9) and q.min() >= -1e-12


def test_pca_interpolated_equals_interpolated_reconstruction(rng):
    views = fibonacci_hemisphere(6)
    lights = fibonacci_hemisphere(10, 0.3)
    L = np.repeat(lights[None], 6, 0).reshape(-1, 3)
    V = np.repeat(views, 10, 0)
    y = rng.normal(size=(60, 9, 3)).astype(np.float32)
    m = PC.fit_pca(y, 4)
    W = I.pair_weights(L, V, lights[:5] * [1, -1, 1], views[1:6], "barycentric")
    # linearity: interpolating V = interpolating the decoded textures (float32 data)
    assert np.allclose(m.at(W), I.interpolate(m.reconstruct(), W), atol=1e-5)


def test_load_btf_dir(tmp_path, rng):
    from pipeline import btf_io

    views = fibonacci_hemisphere(3)
    lights = fibonacci_hemisphere(4, 0.5)
    recs, imgs = [], []
    for i, (v, lgt) in enumerate((v, lgt) for v in views for lgt in lights):
        img = rng.uniform(0, 1, (5, 6, 3)).astype(np.float32)
        if i == 3:
            img[0, 0] = np.nan  # outside the image: dropped from a window that contains it
        name = btf_io.texture_name(i, lgt, v)
        btf_io.write_exr(tmp_path / "textures" / f"{name}.exr", img)
        recs.append({"id": i, "name": name, "light_dir": lgt.tolist(), "view_dir": v.tolist()})
        imgs.append(img)
    btf_io.write_manifest(tmp_path, {"grid": {"shape": [5, 6]}, "configurations": recs})
    d = D.load_btf_dir(tmp_path)
    assert d.n_angles == 11 and d.shape == (5, 6) and 3 not in d.source["ids"]
    assert np.array_equal(d.values[0], imgs[0].reshape(-1, 3))  # float32 EXR: lossless
    assert np.allclose(d.light[1], lights[1]) and np.allclose(d.view[5], views[1])
    w = D.load_btf_dir(tmp_path, window=(slice(1, 4), slice(2, 6)))
    assert w.n_angles == 12 and w.shape == (3, 4)
    assert np.array_equal(w.values[3], imgs[3][1:4, 2:6].reshape(-1, 3))


@pytest.mark.parametrize("model", ["pca", "neural"])
def test_fitted_model_records_where_its_maps_lie(tmp_path, rng, model):
    """A model fitted on a window of a BTF_DIR keeps the BTF_DIR's grid and the window's origin,
    so render-check places its maps without being told; a window of the model moves the origin."""
    from pipeline import btf_io
    from pipeline.btf.fit import fit_btf
    from pipeline.btf.render_model import load_render_model

    views, lights = fibonacci_hemisphere(4), fibonacci_hemisphere(6, 0.4)
    recs = []
    for i, (v, lgt) in enumerate((v, lgt) for v in views for lgt in lights):
        name = btf_io.texture_name(i, lgt, v)
        btf_io.write_exr(tmp_path / "btf" / "textures" / f"{name}.exr", rng.uniform(0.1, 1, (6, 7, 3)).astype(np.float32))
        recs.append({"id": i, "name": name, "light_dir": lgt.tolist(), "view_dir": v.tolist()})
    grid = {"x0_m": -0.01, "y0_m": -0.01, "spacing_m": 0.001, "shape": [6, 7]}
    btf_io.write_manifest(tmp_path / "btf", {"grid": grid, "configurations": recs})
    d = D.load_btf_dir(tmp_path / "btf", window=(slice(1, 5), slice(2, 6)))
    assert d.source["window_origin"] == [1, 2] and d.source["grid"] == grid
    cfg = {"steps": 2, "batch": 4, "loss_angles": 8, "width": 8, "monitor_texels": 0} if model == "neural" else None
    fit_btf(d, model, 2, config=cfg, train_crop=None, baselines=(), out_dir=tmp_path / "m")
    m = load_render_model(tmp_path / "m")
    assert m.grid == grid and m.origin == (1, 2) and m.shape == (4, 4)
    assert load_render_model(tmp_path / "m", window=(slice(1, 3), slice(0, 2))).origin == (2, 2)
