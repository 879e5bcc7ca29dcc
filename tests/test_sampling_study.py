"""The sampling study's known-answer controls (issue 25): a Lambertian sample is reproduced at
every density, nested patterns on a smooth glossy sample lose error with density, and the grid's
rise with density comes from its sampled mirror configurations. Small crops: the control samples
are uniform, so 2 x 2 texels carry the whole answer."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pipeline.btf import dataset as D
from pipeline.btf import sampling_study as SS
from twin.errors import RigTwinError
from twin.planner.rig import DEFAULT_RIG, load_rig
from twin.simulator.scene import DEFAULT_SCENE


@pytest.fixture(scope="module")
def rig():
    return load_rig(DEFAULT_RIG)


@pytest.fixture(scope="module")
def controls():
    return SS.control_scene(DEFAULT_SCENE)


def _study(tmp_path, scene, sample, patterns, views, models=("interp", "pca"), **kw):
    return SS.sampling_study(scene, patterns, views, tmp_path, samples=[sample], crop=2, models=models,
                             n_reference=300, log=None, **kw)


def test_lambertian_is_reproduced_by_every_pattern_and_model(tmp_path, controls):
    """f cos(theta_l) / cos(theta_l) is a constant per texel: every model must give it back, in
    and outside the hull (float32 truth and whitening: 1e-6 relative; 1e-3 is the issue's bar and
    leaves room for the short neural fit, whose whitened targets are all 0)."""
    res = _study(tmp_path, controls, 0, ("fibonacci", "grid", "nested", "grid_rotated"), (6, 14),
                 models=("interp", "pca", "neural"), steps=40, warm_steps=20)
    assert len(res["rows"]) == 8
    for row in res["rows"]:
        assert row["material"] == "lambertian"
        assert row["hull"]["n_outside"] > 0  # the sparse patterns leave grazing pairs outside
        for name, e in row["models"].items():
            assert e["rel"] < 1e-3, (row["pattern"], row["views_requested"], name, e["rel"])
            assert e["rel_outside"] < 1e-3


def test_keeping_the_cosine_leaves_lambertian_error(tmp_path, controls):
    """The study before the fix: interpolating f cos(theta_l) itself misses the cosine's
    curvature (measured 0.25 relative at Fibonacci 10, docs/experiments/sampling_study.md)."""
    res = _study(tmp_path, controls, 0, ("fibonacci",), (10,), models=("interp",), divide_cosine=False)
    assert res["rows"][0]["models"]["interp"]["rel"] > 0.05


def test_nested_patterns_contain_each_other(rig):
    small, large = (D.pattern_configurations(SS.pattern_for("nested", n, rig), rig) for n in (10, 20))
    key = lambda L, V: {tuple(np.round(np.concatenate([l, v]), 9)) for l, v in zip(L, V)}  # noqa: E731
    assert key(*small) < key(*large)
    assert SS.pattern_for("nested", 10, rig).views[:, 2].min() >= math.sin(rig.geometry.min_elevation) - 1e-12


def test_glossy_error_falls_with_density_on_nested_patterns(tmp_path, controls):
    """The smooth glossy control (GGX alpha 0.5, flat): each denser nested pattern holds the
    sparser one, so no model may get worse (measured interp 0.40, 0.17, 0.10; PCA(8) 0.18, 0.11,
    0.09 on 4 texels, 1000 pairs)."""
    res = _study(tmp_path, controls, 1, ("nested",), (10, 20, 37))
    for name in ("interp", "pca8"):
        rel = [r["models"][name]["rel"] for r in res["rows"]]
        assert all(b < a for a, b in zip(rel, rel[1:])), (name, rel)
    out = [r["hull"]["n_outside"] for r in res["rows"]]
    assert all(b <= a for a, b in zip(out, out[1:])), out  # nested hulls grow


def test_neural_error_falls_with_density_on_nested_patterns(tmp_path, controls):
    """The same control for the neural model with the study's defaults (1500 steps; warm starts
    of at least 300 steps and 100 passes over the configurations, from the previous fit's
    latents) on 2 x 2 texels. It rose at 60 views (0.0616 to 0.0696 at 1000 pairs) while each
    step's loss took 256 of the 3569 configurations and a warm fit's encoder handed the decoder
    random latents.

    Between 37 and 60 views the difference is within this toy's sensitivity to its last bits, so
    the 60-view fit is held against the 20-view one: measured at 10, 20, 37, 60 views, on an Intel
    machine 0.1036, 0.0769, 0.0543, 0.0299 (aebb8b7) and 0.0359 with the encoder capped at 2280
    configurations (the loss's target gathered in another memory layout: 0.0386; with a whitening
    changed by 1e-7 as well: 0.0637); on an AMD EPYC, with the cap,
    0.1165, 0.0684, 0.0421, 0.0487. The steps 10 -> 20 -> 37 fall by 30 % or more on both. About
    40-65 s."""
    res = _study(tmp_path, controls, 1, ("nested",), (10, 20, 37, 60), models=("neural",), threads=1)
    rel = [r["models"]["neural8"]["rel"] for r in res["rows"]]
    assert rel[0] > rel[1] > rel[2], rel
    assert rel[3] < rel[1], rel


def test_neural_warm_starts_stay_within_a_pattern(tmp_path, controls):
    """Each pattern's sparsest neural fit is cold; its denser ones start from that pattern's
    previous fit (decoder and encoder convolutions), never from another pattern's, whose
    configurations the encoder sees in another order."""
    res = _study(tmp_path, controls, 1, ("fibonacci", "nested"), (10, 20), models=("neural",), steps=40, warm_steps=20,
                 warm_passes=60)
    rows = sorted(res["rows"], key=lambda r: r["n_configurations"])
    seen = set()
    for r in rows:
        e = r["models"]["neural8"]
        assert e["warm_start"] == (r["pattern"] in seen), (r["pattern"], r["views_requested"])
        # a warm fit: warm_steps, or more for warm_passes over the configurations (4 texels: 2048 a step)
        assert e["steps"] == (max(20, math.ceil(60 * r["n_configurations"] / min(r["n_configurations"], 2048)))
                              if e["warm_start"] else 40)
        seen.add(r["pattern"])


def _mirror_configurations(L, V):
    h = L + V
    h /= np.linalg.norm(h, axis=1, keepdims=True)
    return int(np.sum(h[:, 2] > math.cos(math.radians(0.5))))


def test_grid_samples_every_mirror_configuration_and_rotated_grid_none(rig):
    """The grid's light grid is its view grid, point-symmetric: each view's mirror light is
    sampled (the highlights its interpolation spreads, docs/experiments/sampling_study.md)."""
    for n in (10, 20, 37):
        L, V = D.pattern_configurations(SS.pattern_for("grid", n, rig), rig)
        views = np.unique(V, axis=0)
        assert _mirror_configurations(L, V) == len(views) - int(np.any(views[:, 2] > 1 - 1e-9))  # the zenith's is occluded
        L, V = D.pattern_configurations(SS.pattern_for("grid_rotated", n, rig), rig)
        assert _mirror_configurations(L, V) == 0


def test_hull_inside(rig):
    L, V = D.pattern_configurations(SS.pattern_for("fibonacci", 20, rig), rig)
    low = math.radians(6)  # below the pattern's lowest point (8.6 deg)... for both directions
    ql = np.array([[0.3, 0.1, math.sqrt(1 - 0.1)], [math.cos(low), 0, math.sin(low)]])
    qv = np.array([[0.0, 0.0, 1.0], [0, math.cos(low), math.sin(low)]])
    assert np.degrees(np.arcsin(V[:, 2].min())) > 6
    assert SS.hull_inside(L, V, ql, qv).tolist() == [True, False]


def test_error_summary_bands_and_worst_share():
    truth = np.ones((10, 1, 3))
    est = truth.copy()
    est[0] += 1.0  # one pair holds all the error
    low = np.array([6.0] + [45.0] * 9)
    e = SS.error_summary(est, truth, low, np.array([False] + [True] * 9))
    assert e["rel"] == pytest.approx(math.sqrt(1 / 10))
    assert e["worst_share"] == pytest.approx(1.0)
    assert e["rel_inside"] == 0.0 and e["rel_outside"] == pytest.approx(1.0)
    assert [b["n"] for b in e["bands"]] == [1, 0, 9, 0]
    assert e["bands"][0]["rel"] == pytest.approx(1.0) and e["bands"][1]["rel"] is None


def _row(mat, pattern, n, hours, rel):
    return {"material": mat, "pattern": pattern, "views_requested": n, "n_views": n, "n_configurations": n * n,
            "hours": hours, "models": {"interp": {"rel": rel}, "pca8": {"rel": rel * 1.1}}}


def test_recommend_cheapest_meeting_target_within_budget():
    rows = [_row("a", "fibonacci", 10, 1.0, 0.30), _row("a", "fibonacci", 20, 3.0, 0.12),
            _row("a", "grid", 20, 2.5, 0.15), _row("a", "grid", 37, 8.0, 0.05),
            _row("b", "fibonacci", 10, 1.0, 0.40), _row("b", "fibonacci", 37, 12.0, 0.10)]
    rec = SS.recommend(rows, target=0.16, budget_hours=6)
    assert rec["a"]["met"] and (rec["a"]["pattern"], rec["a"]["views_requested"], rec["a"]["model"]) == ("grid", 20, "interp")
    assert rec["a"]["hours"] == 2.5
    assert not rec["b"]["met"] and rec["b"]["closest"]["views_requested"] == 10  # 37 views is over the budget
    assert "no studied pattern meets" in SS.recommendation_lines(rec)[1]
    assert SS.recommend(rows, target=0.01, budget_hours=0.5)["a"]["closest"] is None


def test_same_seed_same_json_and_recommendation_written(tmp_path, controls):
    a = _study(tmp_path / "a", controls, 1, ("fibonacci",), (6,), target=0.5, budget_hours=3)
    b = _study(tmp_path / "b", controls, 1, ("fibonacci",), (6,), target=0.5, budget_hours=3)
    ja, jb = (json.loads((tmp_path / k / "sampling.json").read_text()) for k in ("a", "b"))
    for j in (ja, jb):
        for r in j["rows"]:
            r.pop("time_s"), r.pop("cpu_time_s")
    assert ja == jb and a["recommendation"]["glossy"]["met"]
    assert (tmp_path / "a" / "sampling.png").stat().st_size > 0


def test_bad_arguments_name_the_field(tmp_path, capsys):
    with pytest.raises(RigTwinError, match="sample 7"):
        SS.sampling_study(DEFAULT_SCENE, ("fibonacci",), (6,), tmp_path, samples=[7], log=None)
    with pytest.raises(RigTwinError, match="unknown study model"):
        SS.sampling_study(DEFAULT_SCENE, ("fibonacci",), (6,), tmp_path, models=("spline",), log=None)
    from rigtwin.cli import main

    for argv, msg in ((["--target", "-1"], "--target"), (["--warm-steps", "-2"], "--warm-steps"),
                      (["--patterns", "spiral"], "nested")):
        assert main(["study", "sampling", "--out", str(tmp_path), *argv]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and msg in err[0], err


def test_lambertian_truth_at_grazing_is_albedo_over_pi(rig, controls):
    """The twin's BSDF with F0 = 0 has no Fresnel lobe (Schlick's grazing term gave the
    lambertian kind 11 % extra at 8.6 deg); float32 evaluation: 1e-5 relative."""
    from pipeline.btf.truth import truth_abrdf

    el = np.radians([6.0, 8.6, 30.0, 80.0])
    L = np.column_stack([np.cos(el), np.zeros(4), np.sin(el)])
    V = np.column_stack([-np.cos(el[::-1]), np.zeros(4), np.sin(el[::-1])])
    f = truth_abrdf(controls, rig, 0, L, V, window=(slice(30, 32), slice(30, 32)))
    assert np.allclose(f / np.sin(el)[:, None, None, None], 0.5 / np.pi, rtol=1e-5)
