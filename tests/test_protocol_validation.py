"""Issue 34: validate judges the user's own protocol. The stratified subset and its estimates
(workflow.subset), and the verdict's kinds: a protocol problem warns or fails naming it, a
figure the preset cannot show is "limited by preset" and no warning (workflow.verdict)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from twin.planner.calibration_plan import REFERENCE_Q_DEG
from twin.planner.rig import load_rig
from twin.planner.sampling import make_pattern
from twin.simulator.exposure import check_spectralon
from twin.simulator.scene import DEFAULT_SCENE, load_scene
from workflow.subset import RELATIONS, choose_subset, describe, estimate, relation
from workflow.verdict import CAPTURE_BOUNDS, PRESET_FLOORS, figure_checks, verdict


def pattern_configurations(name="thesis", **kw) -> list:
    """Every (view, light) pair of a pattern above 5 deg as plan.json-like records (no planning:
    the subset needs only the directions)."""
    p = make_pattern(name, **kw)
    out = []
    for v, lights in zip(p.views, p.lights):
        for lgt in np.atleast_2d(lights):
            if v[2] > math.sin(math.radians(5)) and lgt[2] > math.sin(math.radians(5)):
                out.append({"id": len(out), "view_dir": list(map(float, v)), "light_dir": list(map(float, lgt))})
    return out


@pytest.fixture(scope="module")
def thesis_configs():
    return pattern_configurations()


def test_the_subset_is_stratified_seeded_and_holds_the_extremes(thesis_configs):
    a = choose_subset(thesis_configs, 24, seed=3)
    assert a == choose_subset(thesis_configs, 24, seed=3)  # the same seed, the same subset
    assert a["ids"] != choose_subset(thesis_configs, 24, seed=4)["ids"]
    assert a["k"] == 24 and len(set(a["ids"])) == 24 and a["n"] == len(thesis_configs)
    assert set(a["extremes"].values()) <= set(a["ids"])
    desc = {d["id"]: d for d in describe(thesis_configs)}
    assert a["extremes"]["lowest_view"] == min(desc, key=lambda i: desc[i]["view_elevation_deg"])
    assert sum(s["N"] for s in a["strata"]) == len(thesis_configs)  # every configuration in one stratum
    members = [i for s in a["strata"] for i in s["ids"]]
    assert sorted(members) == a["ids"]
    for s in a["strata"]:
        assert s["certainty"] or len(s["ids"]) >= 2  # a sampled stratum has a variance
        assert sum(s["band_N"].values()) == s["N"]
    # the relations are strata of their own where the budget allows: the mirror configurations
    # (5 % of the thesis's) are sampled, not left to chance
    assert any("mirror" in s["name"] and not s["certainty"] for s in a["strata"])
    with pytest.raises(Exception, match="at least"):
        choose_subset(thesis_configs, 3, seed=0)


def test_relations():
    up = [0.0, 0.0, 1.0]
    v = [math.cos(math.radians(45)), 0.0, math.sin(math.radians(45))]
    assert relation(v, [-v[0], 0.0, v[2]]) == "mirror"
    assert relation(v, [v[0], 0.05, v[2]]) == "backscatter"
    low = [0.0, math.cos(math.radians(10)), math.sin(math.radians(10))]
    assert relation(v, low) == "grazing_light"
    assert relation(v, up) == "other"
    assert set(RELATIONS) == {"mirror", "backscatter", "grazing_light", "other"}


def _population(configs, rng):
    """Per configuration a sum of squares and its weight, growing at grazing views (as the
    registration does), with scatter."""
    d = describe(configs)
    y = {c["id"]: (1.0 + 3.0 / max(c["view_elevation_deg"], 5.0)) ** 2 * rng.lognormal(0, 0.5) for c in d}
    x = {c["id"]: float(rng.uniform(0.5, 1.0)) for c in d}
    return {i: (y[i] * x[i], x[i]) for i in y}


def test_a_complete_subset_gives_the_pooled_figure_exactly(thesis_configs):
    vals = _population(thesis_configs, np.random.default_rng(0))
    whole = choose_subset(thesis_configs, None, seed=0)
    e = estimate(whole, vals, "ratio", math.sqrt, seed=0)
    pooled = math.sqrt(sum(v[0] for v in vals.values()) / sum(v[1] for v in vals.values()))
    assert e["value"] == pytest.approx(pooled, rel=1e-12)
    assert e["low"] == e["high"] == pytest.approx(pooled, rel=1e-12)  # nothing was sampled: no interval


def test_the_intervals_cover_the_whole_protocol(thesis_configs):
    """90 % intervals from 24 of the thesis pattern's 1510 pairs cover the pooled figure of all of
    them in at least 14 of 20 subset draws (expected 18; fewer than 14 has probability 1 % for a
    true 90 % interval), and the count estimate's too (measured: 20 and 20 of 20 with the linearised interval and Neyman's allocation; 16 and 19 with
    the bootstrap and proportional allocation)."""
    vals = _population(thesis_configs, np.random.default_rng(1))
    pooled = math.sqrt(sum(v[0] for v in vals.values()) / sum(v[1] for v in vals.values()))
    fails = {c["id"]: float(c["view_elevation_deg"] < 10) for c in describe(thesis_configs)}
    total = sum(fails.values())
    hit = hit_n = 0
    for seed in range(20):
        sub = choose_subset(thesis_configs, 24, seed=seed)
        e = estimate(sub, {i: vals[i] for i in sub["ids"]}, "ratio", math.sqrt, seed=seed)
        hit += e["low"] <= pooled <= e["high"]
        c = estimate(sub, {i: fails[i] for i in sub["ids"]}, "total", seed=seed)
        hit_n += c["low"] <= total <= c["high"]
        assert e["n_rendered"] == 24
    assert hit >= 14 and hit_n >= 14, (hit, hit_n)


def test_band_estimates_use_the_band_counts(thesis_configs):
    vals = _population(thesis_configs, np.random.default_rng(2))
    sub = choose_subset(thesis_configs, 48, seed=0)
    for b in range(6):
        n_b = sum(s["band_N"].get(str(b), 0) for s in sub["strata"])
        e = estimate(sub, {i: vals[i] for i in sub["ids"]}, "ratio", math.sqrt, seed=0, band=b)
        if n_b:
            assert e is not None and e["n_population"] == pytest.approx(n_b * (1 - e["missing_share"]) + n_b * e[
                "missing_share"])


def _summary(**over):
    """A validate summary with every figure within a capture's bounds, then ``over``."""
    ev = {name: cap * 0.5 for name, _, _, cap, _ in CAPTURE_BOUNDS}
    plan = {"total_duration_s": 3600.0, "collisions": 0, "min_clearance_m": 0.02, "max_velocity_ratio": 0.9,
            "max_acceleration_ratio": 0.9, "max_jerk_ratio": 0.9, "reliability": []}
    run = {"completed": 10, "total": 10, "calibration_completed": 5, "calibration_total": 5, "timeline_rel_err": 0.001,
           "measured_duration_s": 1.0, "predicted_duration_s": 1.0}
    exposure = {"failing_configurations": [], "status": "ok", "max_clipped": 1e-3, "noise_snr": 10, "max_noisy": 1e-2,
                "n_checked": 10, "spectralon": {"status": "ok", "clipped": 0.0, "noisy": 0.0, "exposures_s": [0.1, 1.0]}}
    s = {"preset": {"name": "ci"}, "stages": {"plan": {"figures": plan}, "run": {"figures": run},
                                              "evaluate": {"figures": ev}}, "exposure": exposure, "estimates": None}
    for k, v in over.items():
        node = s
        *path, last = k.split(".")
        for p in path:
            node = node[p]
        node[last] = v
    return s


def _check(v, name):
    return next(c for c in v["checks"] if c["name"] == name)


def test_a_protocol_without_problems_passes():
    rig = load_rig()
    assert verdict(_summary(), rig)["verdict"] == "pass"


def test_a_budget_below_the_duration_fails_naming_it():
    rig = load_rig()
    v = verdict(_summary(**{"stages.plan.figures.total_duration_s": rig.protocol.budget_hours * 3600 + 60}), rig)
    assert v["verdict"] == "fail" and _check(v, "total_duration_s")["status"] == "fail"


def test_configurations_predicted_over_half_a_texel_warn_naming_the_sample():
    rel = [{"name": "corduroy", "predicted_reliable_min_elevation_deg": 26.0, "configurations_below": 15,
            "fraction_below": 0.27, "relief_rms_mm": 0.146},
           {"name": "cotton", "predicted_reliable_min_elevation_deg": 12.0, "configurations_below": 0,
            "fraction_below": 0.0, "relief_rms_mm": 0.018}]
    v = verdict(_summary(**{"stages.plan.figures.reliability": rel}), load_rig())
    assert v["verdict"] == "warn"
    c = _check(v, "reliable_elevation.corduroy")
    assert c["status"] == "warn" and c["kind"] == "protocol" and "corduroy" in c["label"] and "26 deg" in c["bound"]
    assert _check(v, "reliable_elevation.cotton")["status"] == "pass"
    # a shallow sample none of whose configurations is predicted over half a texel at its matte end but
    # some at its gated end (the plane's heights if its gloss gates the shading out) warns too, naming that end
    rel[1].update(predicted_reliable_min_elevation_deg_gated=20.0, configurations_below_gated=4)
    c = _check(verdict(_summary(**{"stages.plan.figures.reliability": rel}), load_rig()), "reliable_elevation.cotton")
    assert c["status"] == "warn" and "; 20 if gated" in c["bound"] and c["value"] == 4
    assert "4 configurations are predicted to register over half a texel if its gloss gates" in c["note"]
    rel[1].update(configurations_below_gated=0)
    assert _check(verdict(_summary(**{"stages.plan.figures.reliability": rel}), load_rig()),
                  "reliable_elevation.cotton")["status"] == "pass"


def test_a_figure_the_preset_cannot_show_is_limited_not_a_warning():
    """ci's own reflectance floor (0.247) is above a capture's 5 %: an estimate above 5 % is the
    preset's limit; the verdict stays pass. The same figure where the floor is under the bound
    (dE 0.277 against 2) is the protocol's problem: warn."""
    est = {"reflectance_rel_rms": {"value": 0.25, "low": 0.22, "high": 0.28, "n_rendered": 24}}
    v = verdict(_summary(estimates=est, **{"stages.evaluate.figures.reflectance_rel_rms": 0.25}), load_rig())
    c = _check(v, "reflectance_rel_rms")
    assert PRESET_FLOORS["ci"]["reflectance_rel_rms"] > 0.05
    assert c["status"] == "limited" and c["kind"] == "preset" and c["interval"] == [0.22, 0.28]
    assert v["verdict"] == "pass" and v["counts"]["limited"] == 1
    checks = figure_checks({"colour_deltaE2000_mean": 2.3}, "ci", {}, reference_scene=False)
    c = next(x for x in checks if x["name"] == "colour_deltaE2000_mean")
    assert c["status"] == "warn" and c["kind"] == "protocol"
    # on the scene the floors were measured on, above the preset's bound: the software's fault
    checks = figure_checks({"colour_deltaE2000_mean": 2.3}, "ci", {}, reference_scene=True)
    c = next(x for x in checks if x["name"] == "colour_deltaE2000_mean")
    assert c["status"] == "fail" and c["kind"] == "software"


def test_an_interval_across_the_bound_warns_as_not_shown():
    checks = figure_checks({}, "mid", {}, {"frame_detect_failures": {"value": 0.4, "low": 0.0, "high": 3.0,
                                                                    "n_rendered": 48}})
    c = next(x for x in checks if x["name"] == "frame_detect_failures")
    assert c["status"] == "warn" and "spans" in c["note"]
    # none seen among the rendered: passes, although 0 of 48 cannot exclude a few in the protocol
    checks = figure_checks({}, "mid", {}, {"frame_detect_failures": {"value": 0.0, "low": 0.0, "high": 40.0,
                                                                    "n_rendered": 48}})
    c = next(x for x in checks if x["name"] == "frame_detect_failures")
    assert c["status"] == "pass" and "0 of 48" in c["note"] and c["interval"] == [0.0, 40.0]


def test_a_bracket_that_clips_the_spectralon_fails():
    """The Spectralon's stage rendered (1/64 scale, 1 spp: a flat white target, no detail to
    resolve) under a bracket whose shortest shot is 30 s clips; the protocol's own bracket does
    not. The verdict fails naming it."""
    rig, scene = load_rig(), load_scene(DEFAULT_SCENE)
    q = [math.radians(x) for x in REFERENCE_Q_DEG]
    stage = {"id": "spectralon", "kind": "spectralon", "joints": q,
             "shots": [{"light": "led", "exposure_s": t} for t in rig.protocol.exposure_stack_s]}
    ok = check_spectralon(scene, rig, stage, scale=1 / 64, spp=1)
    assert ok["status"] == "ok" and ok["pixels"] > 20 and ok["clipped"] == 0.0
    long = dict(stage, shots=[{"light": "led", "exposure_s": t} for t in (30.0, 60.0)])
    bad = check_spectralon(scene, rig, long, scale=1 / 64, spp=1)
    assert bad["status"] == "fail" and bad["clipped"] > 0.5
    v = verdict(_summary(**{"exposure.spectralon": bad}), rig)
    c = _check(v, "spectralon_exposure")
    assert v["verdict"] == "fail" and c["status"] == "fail" and "Spectralon" in c["note"]


@pytest.mark.slow
def test_the_intervals_hold_against_a_complete_render(tmp_path):
    """Issue 34's honesty criterion: the fibonacci 8 x 8 protocol (42 configurations) rendered
    whole at ci; subsets of ci's 24, 5 seeds of the draw, processed and evaluated from the same
    session: each whole-protocol figure's 90 % interval holds the complete render's figure in at
    least 4 of the 5 (docs/experiments/protocol_validation.md: 5 of 5 for both figures from the
    complete run's values; at 8 of 25 or 12 of 42, two draws a stratum, registration and
    reflectance reach only 2-3 of 5, so the test is at the preset's own K)."""
    from dataclasses import replace

    from twin.planner.rig import DEFAULT_RIG
    from workflow.interval_check import check_intervals
    from workflow.validate import PRESETS, Settings, validate

    ci = PRESETS["ci"]
    s = Settings(rig=str(DEFAULT_RIG), scene=str(DEFAULT_SCENE), pattern="fibonacci", n_views=8, n_lights=8,
                 preset=replace(ci, render_configurations=None), out=tmp_path / "all", progress=False,
                 log=lambda m: None)
    validate(s)
    res = check_intervals(tmp_path / "all", ci.render_configurations, range(5), tmp_path / "work", log=lambda m: None,
                          reach_deg=ci.frame_reach_deg)
    for name in ("reflectance_rel_rms", "registration_rms_texel", "registration_rms_texel_planar"):
        c, n = res["covered"][f"{name} (all)"]
        assert n == 5 and c >= 4, (name, res["covered"])


def test_frame_detection_failures_count_by_integer_configuration_id():
    """A configuration whose frame was not found has no per-configuration record: it counts 1 in
    the whole protocol's estimate of failures, the others 0 (ids are the plan's integers; the
    thesis protocol at ci loses the frame on its lowest rendered views)."""
    from workflow.validate import per_configuration_values

    ev = {"per_configuration": [{"id": 3, "reflectance_sq": [0.5, 2.0], "registration_rms_texel": 0.5,
                                 "registration_rms_texel_planar": 0.4, "visible_fraction": 0.8}],
          "frame_detect_failure_list": [{"id": 7, "reason": "frame not found"}]}
    vals = per_configuration_values(ev)
    assert vals["frame_detect_failures"] == {3: 0.0, 7: 1.0}
    assert vals["reflectance_rel_rms"] == {3: (0.5, 2.0)}
    assert vals["registration_rms_texel"][3] == pytest.approx((0.25 * 0.8, 0.8))


def test_frames_lost_below_the_preset_reach_are_the_presets_limit_not_failures():
    """Configurations viewed below the preset's frame reach: their lost frames count 0 in the
    software's failure estimate and show as one 'limited' check; a loss above the reach still
    counts 1; views below a full-scale capture's reach are a protocol warning."""
    from workflow.validate import frame_reach, per_configuration_values
    from workflow.verdict import frame_reach_checks

    def cfg(i, el):
        e = math.radians(el)
        return {"id": i, "view_dir": [math.cos(e), 0.0, math.sin(e)]}

    plan = {"configurations": [cfg(1, 5.0), cfg(2, 9.4), cfg(3, 12.3), cfg(4, 19.7), cfg(5, 40.0)]}
    ev = {"per_configuration": [{"id": 5}], "frame_detect_failure_list": [{"id": 1}, {"id": 2}, {"id": 4}]}
    r = frame_reach(plan, 15.0, ev, rendered_ids=[1, 2, 4, 5])
    assert r["below_preset_ids"] == [1, 2, 3]
    assert r["rendered_below_preset"] == [1, 2] and r["rendered_below_preset_lost"] == [1, 2]
    assert r["lowest_view_deg"] == pytest.approx(5.0)
    vals = per_configuration_values(ev, r["below_preset_ids"])["frame_detect_failures"]
    assert vals == {5: 0.0, 1: 0.0, 2: 0.0, 4: 1.0}  # 4 is above the reach: the software's

    r["full_scale_reach_deg"], r["below_full_scale_ids"] = 6.0, [1]
    by = {c["name"]: c for c in frame_reach_checks(r, "ci")}
    assert by["frame_reach_preset"]["status"] == "limited" and by["frame_reach_preset"]["kind"] == "preset"
    assert by["frame_reach_preset"]["value"] == 3
    assert by["frame_reach_capture"]["status"] == "warn" and by["frame_reach_capture"]["value"] == 1
    # a protocol viewed within both reaches: both pass
    r2 = frame_reach({"configurations": [cfg(5, 40.0)]}, 15.0, {}, [5])
    r2["full_scale_reach_deg"] = 6.0
    assert [c["status"] for c in frame_reach_checks(r2, "ci")] == ["pass", "pass"]


def test_a_figure_grown_by_the_protocols_low_views_is_the_protocols_not_a_regression():
    """On the reference scene, registration above ci's bound (1.5 x its 0.423 floor) fails as a
    regression where the protocol has no problem, and warns as the protocol's where it views below
    a sample's reliable elevation (the floors were measured above it). The worst pose is taken
    within the preset's frame reach when validate gives it."""
    rig = load_rig()
    reg = 1.5 * PRESET_FLOORS["ci"]["registration_rms_texel"] + 0.1
    s = _summary(**{"stages.evaluate.figures.registration_rms_texel": reg})
    s["scene"] = str(DEFAULT_SCENE)
    c = _check(verdict(s, rig), "registration_rms_texel")
    assert c["status"] == "fail" and c["kind"] == "software"
    s["stages"]["plan"]["figures"]["reliability"] = [
        {"name": "corduroy", "configurations_below": 12, "predicted_reliable_min_elevation_deg": 26.0,
         "fraction_below": 0.3, "relief_rms_mm": 0.146}]
    v = verdict(s, rig)
    c = _check(v, "registration_rms_texel")
    assert c["status"] == "warn" and c["kind"] == "protocol"
    assert _check(v, "reliable_elevation.corduroy")["status"] == "warn"
    # pose: 5.7 mm over all (a view found below the reach), 0.05 mm within it
    s = _summary(**{"stages.evaluate.figures.pose_trans_err_mm": 5.7})
    s["scene"] = str(DEFAULT_SCENE)
    assert _check(verdict(s, rig), "pose_trans_err_mm")["status"] == "fail"
    s["frame_reach"] = {"pose_within_reach": {"n": 20, "pose_rot_err_deg": 0.02, "pose_trans_err_mm": 0.05}}
    c = _check(verdict(s, rig), "pose_trans_err_mm")
    assert c["status"] == "pass" and c["value"] == 0.05 and "of all: 5.7" in c["note"]
