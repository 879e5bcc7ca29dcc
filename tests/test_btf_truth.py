"""pipeline/btf.truth against twin.simulator.render.true_reflectance, and rigtwin fit on the twin's truth."""
import json

import numpy as np
import pytest

import mitsuba  # noqa: F401,E402  (a required dependency: a broken install fails, never skips)


@pytest.fixture(scope="module")
def scene():
    from twin.simulator.scene import load_scene

    return load_scene("scenes/default.yaml")


def test_truth_abrdf_matches_true_reflectance(scene, rig):
    from pipeline.btf.truth import truth_abrdf
    from twin.simulator import render
    from twin.simulator.optics import instrument_pose
    from twin.simulator.scene import extract_window, slot_placement

    q = np.radians([20.0, 50.0, 200.0, 35.0])
    full = render.true_reflectance(scene, rig, q, sample=0)
    c, side = slot_placement(rig, 0)
    n = scene.samples[0].resolution
    r, col = 100, 140
    p = np.array([c[0] + (col + 0.5) * side / n - side / 2, c[1] + (r + 0.5) * side / n - side / 2, 0.0])
    Cc, _ = instrument_pose(rig, scene, q, "camera")
    Cl, _ = instrument_pose(rig, scene, q, "light")
    # directions from the texel's point (height < 0.2 mm: below 1e-3 deg at 757 mm) to the instruments
    v = (Cc - p) / np.linalg.norm(Cc - p)
    lgt = (Cl - p) / np.linalg.norm(Cl - p)
    got = truth_abrdf(scene, rig, 0, lgt[None], v[None], window=(slice(r, r + 1), slice(col, col + 1)))[0, 0, 0]
    # same BSDF evaluation in float32; only the height-induced direction change differs
    rs, cs = extract_window(rig, scene, scene.samples[0])  # true_reflectance covers the extract
    assert np.allclose(got, full[r - rs.start, col - cs.start], rtol=1e-3, atol=1e-6)


def test_cli_fit_pca_on_truth(tmp_path, capsys):
    from rigtwin.cli import main

    code = main(["fit", "--truth", "scenes/default.yaml", "--pattern", "fibonacci", "--crop", "8", "--train-crop", "0",
                 "--model", "pca", "--latent", "4", "--out", str(tmp_path / "m"), "--no-progress"])
    assert code == 0
    m = json.loads((tmp_path / "m" / "metrics.json").read_text())
    # fibonacci default: 40 views x 40 lights, minus those below 5 deg and occluded pairs
    assert m["data"]["n_configurations"] > 1000 and m["data"]["shape"] == [8, 8]
    assert 0 < m["rms"] < m["baselines"]["interp_nearest"]["rms_heldout_angles"] * 5
    assert m["baselines"]["pca16"]["rms"] <= m["baselines"]["pca8"]["rms"] + 1e-9  # more components never worse


def test_truth_supersampled_is_the_texel_mean_of_the_bilinear_maps(rig):
    """``supersample`` k gives a texel the mean of k x k points over its square. On a flat
    Lambertian sample the ABRDF is linear in the albedo, which Mitsuba interpolates bilinearly
    between texel centres; the mean of that interpolant over a texel's square is the centre
    values filtered by [1, 6, 1] / 8 along each axis, and the midpoint rule on 2 x 2 sub-squares
    (each inside one bilinear patch) integrates it exactly. Tolerance: Mitsuba's float32 hit
    points and uv (1e-7 of the 64-texel range, 6e-6 texel, times the random albedo's steps of up
    to 0.9 a texel) leave up to 2.6e-4 relative (measured): 1e-3."""
    import dataclasses

    from pipeline.btf.sampling_study import control_scene
    from pipeline.btf.truth import truth_abrdf

    sc = control_scene("scenes/default.yaml")
    s = sc.samples[0]
    alb = np.random.default_rng(5).uniform(0.05, 0.95, s.maps["albedo"].shape).astype(np.float32)
    sc = dataclasses.replace(sc, samples=(dataclasses.replace(s, maps={**s.maps, "albedo": alb}),) + sc.samples[1:])
    L = np.array([[0.3, -0.2, 0.93], [-0.5, 0.1, 0.86]])
    L /= np.linalg.norm(L, axis=1)[:, None]
    V = np.array([[0.0, 0.6, 0.8], [0.2, 0.2, 0.96]])
    V /= np.linalg.norm(V, axis=1)[:, None]
    win = (slice(20, 28), slice(30, 38))
    big = (slice(19, 29), slice(29, 39))
    got = truth_abrdf(sc, rig, 0, L, V, window=win, supersample=2)
    centre = truth_abrdf(sc, rig, 0, L, V, window=big)
    w = np.array([1.0, 6.0, 1.0]) / 8
    want = sum(w[i] * w[j] * centre[:, i:i + 8, j:j + 8] for i in range(3) for j in range(3))
    assert np.allclose(got, want, rtol=1e-3, atol=1e-6)
    assert not np.allclose(got, centre[:, 1:9, 1:9], rtol=2e-2)  # the random albedo makes them differ
    assert np.array_equal(truth_abrdf(sc, rig, 0, L, V, window=win, supersample=1), centre[:, 1:9, 1:9])
