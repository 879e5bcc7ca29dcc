"""What lets `rigtwin fit` take a file of the field (22801 configurations; issue 36) in bounded
memory and time, checked on tiny data: the blockwise passes give the whole-array numbers, the
in-place split gives the copies' sets, the truncated SVD gives LAPACK's PCA, and the encoder
thins a long ABRDF to its limit (seconds)."""
import numpy as np
import pytest

import torch  # noqa: F401  (a required dependency: a broken install fails, never skips)

from pipeline.btf import dataset as D
from pipeline.btf import fit as F
from pipeline.btf import neural as N
from pipeline.btf import pca as PC
from pipeline.torch_state import set_determinism
from twin.errors import RigTwinError
from twin.planner.sampling import fibonacci_hemisphere


def _btf(rng, n_views=7, n_lights=9, shape=(5, 6)):
    views, lights = fibonacci_hemisphere(n_views), fibonacci_hemisphere(n_lights, 0.3)
    L = np.repeat(lights[None], n_views, 0).reshape(-1, 3)
    V = np.repeat(views, n_lights, 0)
    T = shape[0] * shape[1]
    alb = rng.uniform(0.05, 0.8, (T, 3))
    h = (L + V) / np.linalg.norm(L + V, axis=1, keepdims=True)
    vals = alb[None] / np.pi * L[:, 2:3, None] + 0.3 * np.exp(-(1 - h[:, 2]) * 15)[:, None, None] * rng.uniform(0, 1, (T, 1))[None]
    vals = vals + rng.normal(0, 2e-3, vals.shape)  # some below 0, as a processed capture's noise gives
    return D.BTFData(vals.astype(np.float32), L, V, shape, name="t")


def test_blockwise_passes_equal_the_whole_arrays(rng, monkeypatch):
    """With blocks of one configuration (BLOCK cut to 64 values, WHOLE_MAX to 0), the whitening, the
    preprocessing, the RMS and the interpolation give the whole-array computation's numbers:
    preprocess / postprocess bit-equal (the same float32 operations per element), the whitening
    to float32 rounding (float64 sums against numpy's float32 ones), the RMS to 1e-12."""
    from pipeline.btf import interpolate as I

    data = _btf(rng)
    lg = np.log(np.maximum(data.values, 0) + D.LOG_EPS)
    monkeypatch.setattr(D, "BLOCK", 64)
    monkeypatch.setattr(D, "WHOLE_MAX", 0)  # the whitening's blockwise path too
    assert len(D.config_blocks(data.n_angles, data.n_texels)) == data.n_angles  # 90 values a configuration: one each
    wh = D.fit_whitening(data.values)
    assert np.allclose(wh.mean, lg.mean(axis=(0, 2)), rtol=0, atol=2e-6)
    assert np.allclose(wh.std, lg.std(axis=(0, 2)), rtol=0, atol=2e-6)
    y = D.preprocess(data.values, wh)
    assert np.array_equal(y, np.stack([wh.forward(v) for v in data.values]))
    assert np.array_equal(D.postprocess(y, wh), np.stack([wh.inverse(v) for v in y]))
    other = data.values + rng.normal(0, 0.01, data.values.shape).astype(np.float32)
    whole = np.sqrt(np.mean((data.values.astype(np.float64) - other) ** 2))
    assert abs(F.rms(data.values, other) - whole) < 1e-12
    assert abs(F._rms_blocks(lambda b: other[b], data.values) - whole) < 1e-12
    W = I.pair_weights(data.light[::2], data.view[::2], data.light[1::2], data.view[1::2], "barycentric")
    direct = (W @ data.values[::2].reshape(len(data.values[::2]), -1).astype(np.float64)).reshape(-1, *data.values.shape[1:])
    assert np.allclose(I.interpolate(data.values[::2], W), direct, rtol=1e-6, atol=1e-7)


def test_the_in_place_split_gives_the_copies_sets(rng):
    """consume=True moves the training rows up in place: the same training and held-out arrays
    as the copies, the source becomes the training set (no second copy of the values), and a
    read-only source is copied instead of written."""
    data = _btf(rng)
    tr, te = D.split_angles(data.n_angles, 0.2, 5)
    a_tr, a_te = F.split_configurations(data, tr, te)
    keep = data.values.copy()
    b_tr, b_te = F.split_configurations(data, tr, te, consume=True)
    assert b_tr is data and np.shares_memory(b_tr.values, keep) is False
    for a, b in ((a_tr, b_tr), (a_te, b_te)):
        assert np.array_equal(a.values, b.values) and np.array_equal(a.light, b.light) and np.array_equal(a.view, b.view)
    ro = _btf(rng)
    ro.values.setflags(write=False)
    c_tr, _ = F.split_configurations(ro, tr, te, consume=True)
    assert c_tr is not ro and ro.values.shape[0] == len(tr) + len(te)


def test_fit_btf_consumed_equals_copied(rng):
    """rigtwin fit's consume=True changes nothing in the metrics (PCA model and its baselines)."""
    a = F.fit_btf(_btf(np.random.default_rng(3)), "pca", 4, seed=2, baselines=("pca8", "linear_pca8", "barycentric"))
    b = F.fit_btf(_btf(np.random.default_rng(3)), "pca", 4, seed=2, baselines=("pca8", "linear_pca8", "barycentric"),
                  consume=True)
    assert a["rms"] == b["rms"] and a["rms_heldout_angles"] == b["rms_heldout_angles"]
    assert sorted(a["baselines"]) == sorted(b["baselines"]) == ["interp_barycentric", "linear_pca8", "pca8"]
    for k, v in a["baselines"].items():
        for e in ("rms", "rms_heldout_angles"):
            assert v.get(e) == b["baselines"][k].get(e), (k, e)


def test_pca_of_one_svd_cut_equals_each_fit(rng, monkeypatch):
    """_pca_models fits the largest k once and cuts it: the same basis and coefficients as a
    fit at each k (LAPACK path), and the Gram path above EXACT_MAX gives LAPACK's PCA to
    float32 rounding (signs of the singular vectors aside)."""
    data = _btf(rng)
    y = D.preprocess(data.values, D.fit_whitening(data.values))
    crop = np.arange(20)
    models = F._pca_models(y, crop, [2, 5])
    one = PC.fit_pca(y[:, crop], 2)
    assert np.allclose(models[2][0].basis, one.basis, atol=1e-6)
    assert np.allclose(models[2][0].coeffs, PC.project_pca(one, y), atol=1e-5)
    exact = PC.fit_pca(y[:, crop], 5)
    monkeypatch.setattr(PC, "EXACT_MAX", 10)
    gram = PC.fit_pca(y[:, crop], 5)
    assert np.allclose(gram.singular_values, exact.singular_values[:5], rtol=1e-4)
    rec_e, rec_g = exact.reconstruct(), gram.reconstruct()
    assert np.abs(rec_e - rec_g).max() < 1e-4 * np.abs(rec_e).max()
    assert np.array_equal(exact.reconstruct(configs=slice(3, 9)), rec_e[3:9])


def test_encoder_thins_a_long_abrdf_to_its_limit(rng):
    """Above encoder_configurations the encoder sees that many configurations, evenly spaced in
    the sorted order, first and last included; below it, all (the twin's protocols unchanged).
    A fit and encode run on the thinned input, seeded."""
    data = _btf(rng)
    full = D.abrdf_order(data.light, data.view)
    assert np.array_equal(N.encoder_order(data.light, data.view, 0), full)
    assert np.array_equal(N.encoder_order(data.light, data.view, 1000), full)
    thin = N.encoder_order(data.light, data.view, 20)
    rank = np.empty(len(full), int)
    rank[full] = np.arange(len(full))
    assert len(thin) == 20 and thin[0] == full[0] and thin[-1] == full[-1] and np.all(np.diff(rank[thin]) > 0)
    wh = D.fit_whitening(data.values)
    y = D.preprocess(data.values, wh)
    runs = []
    for _ in range(2):
        set_determinism(1)
        net = N.NeuralBTF(data.n_angles, N.NeuralConfig(steps=20, batch=8, loss_angles=16, width=16,
                                                       encoder_configurations=20, monitor_configurations=30))
        assert net.encoder[-1].in_features == 16 * (20 // N.POOL)
        info = net.fit(y, data.light, data.view, np.arange(data.n_texels), seed=1, whitening=wh)
        runs.append((info["loss"], net.encode(y)))
        assert info["monitor"]["best_rms"] > 0
    assert runs[0][0] == runs[1][0] and np.array_equal(runs[0][1], runs[1][1])
    with pytest.raises(RigTwinError, match="pools its configurations"):
        N.NeuralBTF(data.n_angles, N.NeuralConfig(encoder_configurations=2))  # fewer than the pooling needs
