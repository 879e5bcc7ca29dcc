"""rigtwin validate: thresholds, resumable stages, and (slow) the whole chain as a user's CI calls it.

A user's CI job runs, after `make test` set up the environment:

    .venv/bin/rigtwin validate --preset ci --out out/ci --thresholds ci_thresholds.yaml

and fails when the exit code is non-zero; the thresholds file maps figures of summary.json
(bare EVAL_JSON / plan.json / metrics.json keys, or dotted paths) to bounds.
"""
import json
import subprocess
import sys

import pytest

from workflow.stages import run_stage, sha256_tree
from workflow.validate import check_thresholds, load_thresholds, lookup
from twin.errors import RigTwinError

SUMMARY = {"stages": {"evaluate": {"figures": {"reproj_rms_px": 0.02, "pose_rot_err_deg": 0.03,
                                               "timings_s": {"textures": 12.0}}},
                      "plan": {"figures": {"collisions": 0, "min_clearance_m": 0.0101}},
                      "fit": {"figures": {"rms": 0.03, "baselines": {"pca8": {"rms": 0.04}}}}}}


def test_lookup_bare_and_dotted():
    assert lookup(SUMMARY, "reproj_rms_px") == 0.02
    assert lookup(SUMMARY, "collisions") == 0
    assert lookup(SUMMARY, "baselines.pca8.rms") == 0.04
    assert lookup(SUMMARY, "stages.evaluate.figures.timings_s.textures") == 12.0
    with pytest.raises(KeyError):
        lookup(SUMMARY, "no_such_figure")


def test_thresholds_name_each_failing_figure(tmp_path):
    f = tmp_path / "t.yaml"
    f.write_text("reproj_rms_px: 0.2\npose_rot_err_deg: 0.001\nmin_clearance_m: {min: 0.012}\ncollisions: 0\n"
                 "height_rms_texel: 1\n")
    fails = check_thresholds(SUMMARY, load_thresholds(f))
    assert [(n, b) for n, _, b in fails] == [("pose_rot_err_deg", "max 0.001"), ("min_clearance_m", "min 0.012"),
                                             ("height_rms_texel", "figure not in summary.json")]
    assert fails[0][1] == 0.03


@pytest.mark.parametrize("text, msg", [("- 1\n", "mapping"), ("a: [1]\n", "bound max must be a finite number"),
                                       ("a: {between: 1}\n", "expected a number"), ("a: .nan\n", "finite"),
                                       ("a: [\n", "not valid YAML")])
def test_bad_thresholds_files(tmp_path, text, msg):
    f = tmp_path / "t.yaml"
    f.write_text(text)
    with pytest.raises(RigTwinError, match=msg) as e:
        load_thresholds(f)
    assert "\n" not in str(e.value)  # one line (a YAML error was 7)


def test_thresholds_naming_unknown_figures_fail_before_any_work(tmp_path, capsys):
    """Issue 37: a bound on a figure validate never writes is refused when the file is read, not
    after the whole run; known names and dotted paths pass."""
    from rigtwin.cli import main

    f = tmp_path / "t.yaml"
    f.write_text("reproj_rms_px: 0.2\nregistraton_rms_texel: 0.5\n")
    with pytest.raises(RigTwinError, match="unknown figures registraton_rms_texel"):
        load_thresholds(f)
    assert main(["validate", "--out", str(tmp_path / "v"), "--thresholds", str(f)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "registraton_rms_texel" in err[0] and not (tmp_path / "v").exists()
    f.write_text("estimates.reflectance_rel_rms.high: 0.3\nevaluate.reproj_rms_px: 0.2\nbaselines.pca8.rms: 1\n")
    assert set(load_thresholds(f)) == {"estimates.reflectance_rel_rms.high", "evaluate.reproj_rms_px",
                                       "baselines.pca8.rms"}
    assert lookup(SUMMARY, "evaluate.reproj_rms_px") == 0.02  # a stage's name first: that stage's figure


def test_stage_skipped_when_inputs_unchanged_and_redone_when_changed(tmp_path):
    calls = []

    def work(d):
        calls.append(d)
        (d / "out.txt").write_text(f"run {len(calls)}")
        return {"n": len(calls)}

    a = run_stage("s", tmp_path, {"x": 1}, work, sha256_tree, log=lambda m: None)
    b = run_stage("s", tmp_path, {"x": 1}, work, sha256_tree, log=lambda m: None)
    assert len(calls) == 1 and b.skipped and b.outputs_sha256 == a.outputs_sha256 and b.info == {"n": 1}
    c = run_stage("s", tmp_path, {"x": 2}, work, sha256_tree, log=lambda m: None)
    assert len(calls) == 2 and not c.skipped and c.outputs_sha256 != a.outputs_sha256
    # an interrupted stage (no stage.json) runs again
    (tmp_path / "s" / "stage.json").unlink()
    run_stage("s", tmp_path, {"x": 2}, work, sha256_tree, log=lambda m: None)
    assert len(calls) == 3

    def broken(d):
        raise RigTwinError("boom")

    with pytest.raises(RigTwinError):
        run_stage("t", tmp_path, {}, broken, sha256_tree, log=lambda m: None)
    assert not (tmp_path / "t" / "stage.json").exists()


def test_an_unfinished_stage_resumes_only_with_the_inputs_it_started_with(tmp_path):
    """A stage interrupted with one subset and restarted with another must not mix the two: its
    folder is emptied; with the same inputs its files are kept for the stage to resume."""
    seen = []

    def interrupted(d):
        (d / "part.txt").write_text("half")
        raise KeyboardInterrupt

    def work(d):
        seen.append(sorted(p.name for p in d.iterdir()))
        return {}

    with pytest.raises(KeyboardInterrupt):
        run_stage("s", tmp_path, {"subset": [1, 2]}, interrupted, sha256_tree, log=lambda m: None)
    run_stage("s", tmp_path, {"subset": [1, 2]}, work, sha256_tree, log=lambda m: None)
    assert "part.txt" in seen[-1]  # same inputs: resumed with what it had
    (tmp_path / "s" / "stage.json").unlink()
    (tmp_path / "s" / "part.txt").write_text("half")
    run_stage("s", tmp_path, {"subset": [3, 4]}, work, sha256_tree, log=lambda m: None)
    assert "part.txt" not in seen[-1]  # other inputs: nothing kept


def test_validate_refuses_a_bad_thresholds_file_before_working(tmp_path, capsys):
    from rigtwin.cli import main

    f = tmp_path / "t.yaml"
    f.write_text("reproj_rms_px: lots\n")
    assert main(["validate", "--out", str(tmp_path / "v"), "--thresholds", str(f)]) == 2
    assert "reproj_rms_px" in capsys.readouterr().err
    assert not (tmp_path / "v").exists()


@pytest.mark.slow
def test_users_ci_run_fails_on_an_impossible_bound(tmp_path):
    """The ci preset end to end (about 8 minutes on 2 cores), then again: every stage is up to
    date, and a bound no pipeline can meet makes the exit code 1 naming the figure."""
    out = tmp_path / "ci"
    ok = tmp_path / "ok.yaml"
    ok.write_text("collisions: 0\nframe_detect_failures: 5\ncolour_deltaE2000_mean: 1.5\n")  # ci loses 3 (verdict.py)
    cmd = [sys.executable, "-m", "rigtwin", "validate", "--preset", "ci", "--out", str(out), "--no-progress"]
    r = subprocess.run(cmd + ["--thresholds", str(ok)], capture_output=True, text=True, timeout=1500)
    assert r.returncode == 0, r.stderr[-2000:]
    s = json.loads((out / "summary.json").read_text())
    assert set(s["stages"]) == {"plan", "exposure", "subset", "run", "process", "fit", "evaluate", "render_check"}
    assert (out / "report.html").stat().st_size > 10000
    # issue 21: the closed loop's figures, each configuration with its noise floor, in the summary
    rc = s["stages"]["render_check"]["figures"]
    scored = [r for r in rc["configurations"] if r["rel_rms"] is not None]  # None: too few pixels
    assert len(scored) >= 3 and all(0 <= r["rel_rms"] < 2 and 0 < r["noise_rel_rms"] < 2 for r in scored)
    assert "Closed loop" in (out / "report.html").read_text()
    # issue 19: the verdict and its checks; the session's time within 2 % of the plan's timeline
    # (the twin camera's compute excluded; measured +x % in docs/experiments/validate_verdict.md);
    # the exposure coverage of every configuration
    assert s["verdict"] in ("pass", "warn", "fail") and {c["name"] for c in s["checks"]} >= {
        "collisions", "timeline_rel_err", "exposure", "reflectance_rel_rms"}
    assert abs(s["stages"]["run"]["figures"]["timeline_rel_err"]) <= 0.02
    assert s["exposure"]["n_checked"] == s["stages"]["plan"]["figures"]["n_configurations"]
    assert "verdict: " in r.stdout
    bad = tmp_path / "bad.yaml"
    bad.write_text("reproj_rms_px: 1.0e-9\n")
    r = subprocess.run(cmd + ["--thresholds", str(bad)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 1
    assert "threshold exceeded: reproj_rms_px" in r.stderr
    for stage in ("plan", "run", "process", "fit", "evaluate", "render_check"):
        assert f"{stage}: up to date" in r.stderr, stage


# -- the verdict (issue 19) --------------------------------------------------------------------
def _summary(**ev):
    from workflow.verdict import PRESET_BOUNDS

    figs = {k: 0.5 * v for k, v in PRESET_BOUNDS["ci"].items()}  # within the preset's reach
    figs.update(ev)
    from twin.simulator.scene import DEFAULT_SCENE

    return {"preset": {"name": "ci"}, "scene": str(DEFAULT_SCENE),
            "stages": {"plan": {"figures": {"total_duration_s": 3000.0, "collisions": 0, "min_clearance_m": 0.0138,
                                            "max_velocity_ratio": 1.0, "max_acceleration_ratio": 0.9,
                                            "max_jerk_ratio": 1.0}},
                       "run": {"figures": {"completed": 55, "total": 55, "calibration_completed": 48,
                                           "calibration_total": 48, "timeline_rel_err": 0.004,
                                           "measured_duration_s": 3012.0, "predicted_duration_s": 3000.0}},
                       "evaluate": {"figures": figs}},
            "exposure": {"status": "ok", "failing_configurations": [], "n_checked": 55, "max_clipped": 1e-3,
                         "max_noisy": 1e-2, "noise_snr": 10.0, "suggested_bracket": None}}


def test_verdict_separates_regressions_inherent_limits_and_broken_protocols():
    """Feature: on the default scene a figure above what the preset reaches fails; within it but
    above what a capture needs, where the preset's own floor is above that too, is limited by
    the preset; a collision or a timeline 12 % off fails; the verdict is the worst check."""
    from workflow.verdict import CAPTURE_BOUNDS, PRESET_BOUNDS, verdict
    from twin.planner.rig import load_rig

    rig = load_rig()
    good = {name: 0.5 * min(cap, PRESET_BOUNDS["ci"][name]) for name, _, _, cap, _ in CAPTURE_BOUNDS}
    v = verdict(_summary(**good), rig)
    assert v["verdict"] == "pass" and v["counts"]["fail"] == v["counts"]["warn"] == 0
    by = {c["name"]: c for c in verdict(_summary(), rig)["checks"]}
    # 2.9 mm: the 1/16 scale's limit (ci's floor 3.78 mm), above a capture's 0.1 mm: limited by the
    # preset, not a warning
    assert by["pose_trans_err_mm"]["status"] == "limited" and by["pose_trans_err_mm"]["kind"] == "preset"
    s = _summary(**dict(good, pose_rot_err_deg=1.5 * PRESET_BOUNDS["ci"]["pose_rot_err_deg"]))
    v = verdict(s, rig)
    assert v["verdict"] == "fail" and [c["name"] for c in v["checks"] if c["status"] == "fail"] == ["pose_rot_err_deg"]
    s = _summary(**good)
    s["stages"]["plan"]["figures"]["collisions"] = 2
    s["stages"]["run"]["figures"]["timeline_rel_err"] = 0.12
    s["exposure"].update(status="warn", failing_configurations=[3], clipping_configurations=[3],
                         suggested_bracket={"shortest_s": 0.001, "longest_s": 15.0, "n_shots": 8,
                                            "exposures_s": [], "hours_added": 0.1, "notes": []})
    by = {c["name"]: c["status"] for c in verdict(s, rig)["checks"]}
    assert (by["collisions"], by["timeline_rel_err"], by["exposure"]) == ("fail", "fail", "warn")


def test_verdict_takes_threshold_bounds_for_figures_and_extra_checks():
    from workflow.verdict import verdict
    from twin.planner.rig import load_rig

    s = _summary()
    th = {"reproj_rms_px": {"max": 0.01}, "collisions": {"max": 0}}
    fails = check_thresholds(s, th)
    by = {c["name"]: c for c in verdict(s, load_rig(), th, fails)["checks"]}
    assert by["reproj_rms_px"]["status"] == "fail" and "preset <= 0.01" in by["reproj_rms_px"]["bound"]


def test_report_opens_with_the_verdict_table_every_figure_with_its_bound():
    """The page's first heading after the title is the verdict; each check is one row with its
    status colour on the value and its bound beside it (the browser view:
    benchmarks/report_screenshot.sh)."""
    import html
    import re

    from workflow.report import COLOURS, verdict_html
    from workflow.verdict import verdict
    from twin.planner.rig import load_rig

    s = _summary()
    v = verdict(s, load_rig())
    s.update(verdict=v["verdict"], checks=v["checks"], check_counts=v["counts"])
    page = verdict_html(s)
    assert page.startswith(f"<h2 style='color:{COLOURS[v['verdict']]}'>Verdict: {v['verdict'].upper()}</h2>")
    rows = re.findall(r"<tr><td style='color:(#\w+);font-weight:bold'>(\w+)</td>(.*?)</tr>", page)
    assert len(rows) == len(v["checks"])
    for (colour, status, rest), c in zip(rows, v["checks"]):
        assert colour == COLOURS[c["status"]] and status == c["status"].upper()
        assert f"color:{colour};text-align:right" in rest and html.escape(c["bound"]) in rest


def test_an_error_budget_is_checked_and_shown_in_the_report(tmp_path):
    """--error-budget DIR: a budget.json of validate's scene is read into the summary and drawn as
    the report's error-budget table; a missing file or another scene's budget is a one-line
    error naming it, before any work."""
    import json

    from twin.errors import RigTwinError
    from twin.simulator.scene import DEFAULT_SCENE, load_scene
    from workflow.report import imperfections_html
    from workflow.validate import load_error_budget
    from twin.simulator import imperfections

    b = {"scene": str(DEFAULT_SCENE), "scale": "1/16", "spp": 4,
         "ideal": {"figures": {"reflectance_rel_rms": 0.1, "pose_rot_err_deg": 0.2}},
         "rows": [{"row": "led", "source": "assumption: warm-up 3 %", "change": {"reflectance_rel_rms": 0.05,
                                                                                  "pose_rot_err_deg": 0.0}}],
         "drift_countermeasure": {"reflectance_rel_rms": {"ideal": 0.1, "drift": 0.15, "drift_with_reference": 0.105}}}
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "budget.json").write_text(json.dumps(b))
    eb = load_error_budget(tmp_path / "b", DEFAULT_SCENE)
    assert eb["rows"][0]["row"] == "led" and eb["figures"][0][0] == "reflectance_rel_rms"
    html = imperfections_html({"imperfections": imperfections.describe(load_scene(DEFAULT_SCENE)), "error_budget": eb})
    assert "Error budget" in html and "led" in html and "assumption: warm-up 3 %" in html and "0.105" in html
    with pytest.raises(RigTwinError, match="no readable budget.json"):
        load_error_budget(tmp_path / "missing", DEFAULT_SCENE)
    b["scene"] = str(tmp_path / "other.yaml")
    (tmp_path / "b" / "budget.json").write_text(json.dumps(b))
    with pytest.raises(RigTwinError, match="made for the scene"):
        load_error_budget(tmp_path / "b", DEFAULT_SCENE)


def test_validates_plan_stage_takes_a_pilot_and_redoes_the_plan_when_it_changes(tmp_path):
    """--pilot: the plan stage gives each shallow sample the end its pilot's gloss gate chose (no gated
    end left), keys on the pilot's manifest (another pilot redoes the plan), and a bad pilot is refused
    before any work."""
    from pipeline.btf_io import FORMAT
    from twin.simulator.scene import DEFAULT_SCENE
    from workflow.validate import PRESETS, Settings, stage_plan

    def pilot(weights):
        d = tmp_path / "pilot"
        d.mkdir(exist_ok=True)
        (d / "manifest.json").write_text(json.dumps({"format": FORMAT, "grid": {}, "configurations": [],
                                                     "heightfield": {"refine": {"windows": [{"normal_weight": w}
                                                                                            for w in weights]}}}))
        return str(d)

    logs = []
    base = dict(rig="rig_models/ucl_gonio/rig.yaml", scene=str(DEFAULT_SCENE), pattern="fibonacci",
                preset=PRESETS["ci"], out=tmp_path / "v", n_views=8, n_lights=8, progress=False, log=logs.append)
    a = stage_plan(Settings(**base))
    rel_a = {r["name"]: r for r in json.loads((a.dir / "plan_details.json").read_text())["reliability"]}
    assert rel_a["shantung"]["predicted_reliable_min_elevation_deg_gated"] is not None
    assert any("a pilot of the" in m and "--pilot BTF_DIR" in m for m in logs)
    b = stage_plan(Settings(**base, pilot=pilot([0.0, 1.0, 1.0, 1.0])))
    assert not b.skipped  # the pilot is an input
    rel_b = {r["name"]: r for r in json.loads((b.dir / "plan_details.json").read_text())["reliability"]}
    assert all(r["predicted_reliable_min_elevation_deg_gated"] is None for r in rel_b.values())
    assert rel_b["shantung"]["normal_weight"] == 0.0 and rel_b["shantung"]["predicted_reliable_min_elevation_deg"] == \
        pytest.approx(rel_a["shantung"]["predicted_reliable_min_elevation_deg_gated"])
    assert any("judged another design" in m for m in logs)  # the fake pilot names no configuration
    assert stage_plan(Settings(**base, pilot=str(tmp_path / "pilot"))).skipped
    c = stage_plan(Settings(**base, pilot=pilot([1.0, 1.0, 1.0, 1.0])))
    assert not c.skipped
    with pytest.raises(RigTwinError, match="no BTF manifest"):
        stage_plan(Settings(**base, pilot=str(tmp_path / "nowhere")))
