"""The plan's check of the design against the photometric refinement (issue 38: "the plan says so
for that design before the capture"): the count of configurations passing
pipeline.photometric's rules, and the warning when it is under
twin.planner.reliability.PHOTOMETRIC_CONFIGURATIONS_NEEDED."""
import json

from pipeline.photometric import PS_DEFAULTS, select_observations
from rigtwin.cli import main
from twin.html_report import escape
from twin.planner.reliability import PHOTOMETRIC_CONFIGURATIONS_NEEDED, photometric_check


def test_check_warns_below_the_need_only():
    need = PHOTOMETRIC_CONFIGURATIONS_NEEDED
    # the pipeline's own minimum (the planner does not import it)
    assert need == PS_DEFAULTS["min_observations"]
    low = photometric_check(need - 1, 20, need, "view >= 40 deg")
    assert low["warning"].startswith(f"{need - 1} of 20 configurations pass") and "(view >= 40 deg)" in low["warning"]
    assert low["configurations_passing"] == need - 1 and low["needed"] == need
    assert photometric_check(need, 20, need)["warning"] is None


def _plan(tmp_path, name, n_views, n_lights, capsys):
    out = tmp_path / name
    assert main(["plan", "--pattern", "fibonacci", "--n-views", str(n_views), "--n-lights", str(n_lights),
                 "--out", str(out), "--no-progress", "--no-calibration", "--workers", "0"]) == 0
    err = capsys.readouterr().err
    plan = json.loads((out / "plan.json").read_text())
    rec = json.loads((out / "plan_details.json").read_text())["photometric"]
    cfgs = plan["configurations"]
    # the count is select_observations' on the plan's own directions (as benchmarks/geometry_sessions.py counts)
    n = select_observations([c["light_dir"] for c in cfgs], [c["view_dir"] for c in cfgs], PS_DEFAULTS).size
    assert rec["configurations_passing"] == n and rec["configurations"] == len(cfgs)
    return rec, err, (out / "report.html").read_text()


def test_plan_warns_for_a_design_with_too_few(tmp_path, capsys):
    # fibonacci 4x4: 12 configurations, 1 of them passes the rules
    rec, err, html = _plan(tmp_path, "few", 4, 4, capsys)
    assert rec["configurations_passing"] < PHOTOMETRIC_CONFIGURATIONS_NEEDED
    assert rec["warning"] and f"warning: {rec['warning']}" in err
    assert escape(rec["warning"]) in html
    # fibonacci 6x6: 20 configurations, 4 pass (benchmarks/geometry_sessions.py's fib6x6): no warning
    rec, err, html = _plan(tmp_path, "enough", 6, 6, capsys)
    assert rec["configurations_passing"] >= PHOTOMETRIC_CONFIGURATIONS_NEEDED
    assert rec["warning"] is None and "photometric refinement" not in err
