"""benchmarks/geometry_holdout.py's leave-one-session-out code on synthetic evaluate-like records
(no rendering): a fold's constants do not see its held-out session, a known relation is
recovered, and each height path fits its own constant."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import geometry_holdout as gh  # noqa: E402
from reliability_fit import sample_records  # noqa: E402

from twin.planner import reliability as rel  # noqa: E402

RELIEF = {"shantung": 0.13, "corduroy": 0.75, "cotton": 0.09, "leather": 0.235}
ELEV = [81.0, 66.0, 52.0, 40.0, 30.0, 20.0, 12.0, 6.0]
# each view's share of the error it sees (twin.planner.reliability.ReliefShape.factors): the corduroy
# hides its grooves from 30 deg down, the others only at the lowest view
FACTORS = {name: np.array([1.0] * 4 + ([0.85, 0.8, 0.75, 0.7] if name == "corduroy" else [1.0, 1.0, 1.0, 0.9]))
           for name in RELIEF}
VIEW_DIRS = {i: [np.cos(np.radians(e)), 0.0, np.sin(np.radians(e))] for i, e in enumerate(ELEV)}


class _Shape:  # a ReliefShape's factors without a height map
    def __init__(self, f):
        self.f = f

    def factors(self, view_dirs):
        assert len(view_dirs) == len(self.f)
        return self.f


def synthetic_eval(k: dict, height_scale=1.0, noise=0.0, seed=0, design=rel.FULL_DESIGN) -> dict:
    """An evaluate JSON's samples and height_rms_texel_per_sample made from the model itself:
    height error = height_scale x the model's, registration per view = the model's (+ noise)."""
    rng = np.random.default_rng(seed)
    samples, heights = [], []
    for name, r in RELIEF.items():
        h = height_scale * rel.height_error_with(r, design, k)
        path = rel.height_path(r, design, k["RELIEF_KEPT_TEXEL"])
        reg = rel.registration_with(ELEV, h, k, path, FACTORS[name]) * (1 + noise * rng.standard_normal(len(ELEV)))
        samples.append({"name": name, "by_configuration": [{"view_elevation_deg": e, "registration_rms_texel": float(x)}
                                                          for e, x in zip(ELEV, reg)]})
        heights.append(h)
    return {"samples": samples, "height_rms_texel_per_sample": heights,
            "per_configuration": [{"id": i} for i in range(len(ELEV))]}


def session(name, ev):
    return {"name": name, "samples": sample_records(ev, RELIEF, {n: _Shape(f) for n, f in FACTORS.items()}, VIEW_DIRS)}


def test_known_relation_recovered():
    truth = dict(gh.CURRENT, HEIGHT_ERROR_FRACTION=0.42, SHALLOW_ERROR_FRACTION=0.8,
                 REGISTRATION_GAIN=1.1, REGISTRATION_GAIN_REFINED=0.7, POSE_FLOOR_TEXEL=0.06)
    sessions = [session(f"s{i}", synthetic_eval(truth, seed=i)) for i in range(4)]
    k = gh.fit_constants(sessions)
    assert k["HEIGHT_ERROR_FRACTION"] == pytest.approx(0.42, abs=1e-9)
    assert k["SHALLOW_ERROR_FRACTION"] == pytest.approx(0.8, abs=1e-9)
    # through the origin on hypot(pose, g F x): a little above g where x is small against the pose floor;
    # the refined corduroy's gain apart from the other samples', each with its views' F
    assert k["REGISTRATION_GAIN"] == pytest.approx(1.1, rel=0.03)
    assert k["REGISTRATION_GAIN_REFINED"] == pytest.approx(0.7, rel=0.03)
    assert k["POSE_FLOOR_TEXEL"] == pytest.approx(0.06, rel=0.05)
    # without the factors the corduroy's low views look like a lower gain: F is what separates them
    flat = [{"name": s["name"], "samples": [dict(x, configs=[(e, r, 1.0) for e, r, _f in x["configs"]])
                                            for x in s["samples"]]} for s in sessions]
    assert gh.fit_constants(flat)["REGISTRATION_GAIN_REFINED"] < 0.7 * 0.97
    # the held-out prediction of a session made by the same model is its measured reliable elevation
    for fo in gh.loo(sessions):
        for r in fo["samples"]:
            assert r["gap_deg"] is not None and r["gap_deg"] < 2.0


def test_fold_excludes_held_out_session():
    k0 = dict(gh.CURRENT)
    base = [session(f"s{i}", synthetic_eval(k0, height_scale=1 + 0.1 * i, noise=0.05, seed=i)) for i in range(5)]
    folds = gh.loo(base)
    # change only session s2's numbers (heights tripled, registration noisier): its fold does not move,
    # every other fold does
    changed = list(base)
    changed[2] = session("s2", synthetic_eval(k0, height_scale=3.0, noise=0.3, seed=99))
    folds2 = gh.loo(changed)
    for f1, f2 in zip(folds, folds2):
        assert f1["held_out"] == f2["held_out"]
        assert "s2" not in f1["fitted_on"] or f1["held_out"] != "s2"
        if f1["held_out"] == "s2":
            assert f1["fitted_on"] == ["s0", "s1", "s3", "s4"]
            assert f1["constants"] == f2["constants"]
            # the held-out figures are the changed session's own
            assert [r["height_err"] for r in f2["samples"]] != [r["height_err"] for r in f1["samples"]]
        else:
            assert f1["constants"]["HEIGHT_ERROR_FRACTION"] != f2["constants"]["HEIGHT_ERROR_FRACTION"]
            assert f1["constants"]["REGISTRATION_GAIN"] != f2["constants"]["REGISTRATION_GAIN"]


def test_gap_of_bounds_and_spread():
    s = {"reliable_status": "lower_bound", "reliable_measured": 6.0, "view_min": 6.0, "view_max": 81.0}
    assert gh.reliable_gap(4.0, s) == 0.0 and gh.reliable_gap(13.0, s) == pytest.approx(7.0)
    s = {"reliable_status": "none", "reliable_measured": None, "view_min": 6.0, "view_max": 81.0}
    assert gh.reliable_gap(85.0, s) == 0.0 and gh.reliable_gap(70.0, s) == pytest.approx(11.0)
    assert gh.spread([3.0, None, 1.0, 2.0]) == {"median": 2.0, "min": 1.0, "max": 3.0, "n": 3}


def test_photometric_record_reads_windows_in_band():
    man = {"heightfield": {"refine": {"options": {"max_residual_rel": 0.06, "residual_band_factor": 1.28},
                                      "configurations": [1, 2, 3, 4, 5],
                                      "windows": [{"residual_rel_median": 0.04, "normal_weight": 1.0},
                                                  {"residual_rel_median": 0.061, "normal_weight": 0.47},
                                                  {"residual_rel_median": 0.09, "normal_weight": 0.0, "reason": "x"}]}}}
    p = gh.photometric_record(man, ["a", "b", "c"])
    assert p["n_configurations_used"] == 5
    assert [x["in_band"] for x in p["samples"]] == [False, True, False]
    assert [x["normal_weight"] for x in p["samples"]] == [1.0, 0.47, 0.0]


def test_group_folds_fit_within_the_group():
    k0 = dict(gh.CURRENT)
    sessions = []
    for i, sc in enumerate(["1/4", "1/4", "1/8", "1/8", "1/8"]):
        s = session(f"s{i}", synthetic_eval(k0, height_scale=1.0 if sc == "1/4" else 2.0, seed=i))
        s["design"] = {"scale": sc}
        sessions.append(s)
    folds = gh.loo(sessions, group=gh.scale_of)
    by = {fo["held_out"]: fo for fo in folds}
    assert by["s0"]["fitted_on"] == ["s1"] and by["s2"]["fitted_on"] == ["s3", "s4"]
    # each group's relation is recovered from its own sessions only
    assert by["s0"]["constants"]["HEIGHT_ERROR_FRACTION"] == pytest.approx(k0["HEIGHT_ERROR_FRACTION"], abs=1e-9)
    assert by["s2"]["constants"]["HEIGHT_ERROR_FRACTION"] == pytest.approx(2 * k0["HEIGHT_ERROR_FRACTION"], abs=1e-9)


def test_paths_fit_their_own_constants():
    """A session whose design refines nothing ('stereo' and 'plane' heights) fits
    STEREO_ERROR_FRACTION only; a fold without such a session predicts nothing for one (its
    constant is not borrowed from the module, which was set on these very sessions)."""
    truth = dict(gh.CURRENT, HEIGHT_ERROR_FRACTION=0.42, STEREO_ERROR_FRACTION=0.85)
    none = rel.Design(photometric=False, multiview=False)
    sessions = [session(f"s{i}", synthetic_eval(truth, seed=i)) for i in range(3)]
    for i in (3, 4):
        s = session(f"s{i}", synthetic_eval(truth, seed=i, design=none))
        s["design_model"] = none
        sessions.append(s)
    k = gh.fit_constants(sessions)
    assert k["HEIGHT_ERROR_FRACTION"] == pytest.approx(0.42, abs=1e-9)
    assert k["STEREO_ERROR_FRACTION"] == pytest.approx(0.85, abs=1e-9)
    # the 'plane' samples (error = relief) do not enter the shallow fit: it is the refined sessions' own
    assert gh.fit_constants(sessions[:3])["SHALLOW_ERROR_FRACTION"] == k["SHALLOW_ERROR_FRACTION"]
    by = {fo["held_out"]: fo for fo in gh.loo(sessions)}
    rows = {r["name"]: r for r in by["s3"]["samples"]}
    assert rows["corduroy"]["path"] == "stereo" and rows["leather"]["path"] == "plane"
    # within the 2 deg that the fitted gain and pose floor leave (test_known_relation_recovered)
    assert rows["corduroy"]["gap_deg"] < 2.0 and rows["leather"]["gap_deg"] < 2.0
    alone = gh.loo(sessions[:3] + sessions[3:4])
    held = {r["name"]: r for r in alone[-1]["samples"]}
    assert alone[-1]["constants"]["STEREO_ERROR_FRACTION"] is None
    assert held["corduroy"]["reliable_predicted"] is None and held["corduroy"]["gap_deg"] is None
    assert held["leather"]["height_err_predicted"] == pytest.approx(RELIEF["leather"])  # the plane needs no fit
