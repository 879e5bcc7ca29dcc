"""The plan's check of the design against the height refinements (issue 38: "where a design cannot
reach that, the plan says so for that design before the capture"): pipeline.capture_design counts
the configurations passing pipeline.photometric's rules, their lights' spread and the stereo's
pixels per texel; twin.planner.reliability turns them into the height path and a warning."""
import json
import math

import numpy as np
import pytest

from pipeline.btf_io import write_exr
from pipeline.capture_design import capture_design, nominal_px_per_texel
from pipeline.grid import TexelGrid
from pipeline.mvs_refine import MVS_MIN_PX_PER_TEXEL, stereo_px_per_texel
from pipeline.photometric import PS_DEFAULTS, light_spread, refine_btf_height, select_observations
from rigtwin.cli import main
from twin.html_report import escape
from twin.planner import reliability as rel
from twin.planner.physical import DEFAULT_PHYSICAL, load_physical
from twin.planner.rig import DEFAULT_RIG, load_rig

NEED = PS_DEFAULTS["min_observations"]


def _dir(el_deg, az_deg):
    e, a = math.radians(el_deg), math.radians(az_deg)
    return np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])


# 4 configurations that pass the rules under 2 lights
PLANAR_LIGHTS = [_dir(40, 0), _dir(55, 120), _dir(40, 0), _dir(55, 120)]
PLANAR_VIEWS = [_dir(60, a) for a in (0, 120, 30, 150)]  # beside their lights: outside the mirror cone


def test_check_warns_below_the_count_or_the_spread():
    low = rel.photometric_check(NEED - 1, 20, NEED, "view >= 40 deg")
    assert low["warning"].startswith(f"{NEED - 1} of 20 configurations pass") and "(view >= 40 deg)" in low["warning"]
    assert not low["ok"] and low["configurations_passing"] == NEED - 1 and low["needed"] == NEED
    assert rel.photometric_check(NEED, 20, NEED)["warning"] is None
    flat = rel.photometric_check(NEED, 20, NEED, light_spread=0.0, min_light_spread=0.25)
    assert not flat["ok"] and "only a plane" in flat["warning"]
    assert rel.photometric_check(NEED, 20, NEED, light_spread=0.3, min_light_spread=0.25)["ok"]


def test_light_spread():
    assert light_spread([_dir(30, 0), _dir(40, 90)]) == 0.0  # two lights: a plane at most
    two = [_dir(25, 53), _dir(36, -85), _dir(36, -85), _dir(25, 53)]  # fibonacci 6x6's 4 passing, 2 lights
    assert light_spread(two) < 1e-9
    # three orthogonal unit vectors: every singular value 1; scaling the vectors changes nothing
    assert light_spread(np.eye(3) * [1, 2, 3]) == pytest.approx(1.0)


def test_stereo_px_per_texel_follows_process_binning():
    rig, spacing = load_rig(DEFAULT_RIG), load_physical(DEFAULT_PHYSICAL).texel_spacing
    px = {s: nominal_px_per_texel(rig, spacing, s) for s in (1, 1 / 2, 1 / 4, 1 / 8, 1 / 16)}
    # full scale 5.23 px per texel, binned by 4 in pipeline.process.modeling_images -> 1.31, as at 1/4
    # (the manifests of the 1/4 sessions: "1.31 px per texel"); 1/8 and 1/16 (grid decimated by 2) 0.65
    assert px[1] == pytest.approx(5.23, abs=0.01)
    for s in (1, 1 / 2, 1 / 4):
        assert stereo_px_per_texel(px[s]) == pytest.approx(1.3076, abs=1e-3)
    for s in (1 / 8, 1 / 16):
        assert stereo_px_per_texel(px[s]) == pytest.approx(0.6538, abs=1e-3)
        assert stereo_px_per_texel(px[s]) < MVS_MIN_PX_PER_TEXEL
    with pytest.raises(Exception, match="positive"):
        stereo_px_per_texel(0.0)


def test_height_path_and_error_per_design():
    none = rel.Design(photometric=False, multiview=False, why_not=("x",))
    ps_only = rel.Design(photometric=True, multiview=False)
    mv_only = rel.Design(photometric=False, multiview=True)
    deep, shallow = 0.747, 0.235  # the default scene's corduroy and leather (texel)
    assert [rel.height_path(deep, d) for d in (rel.FULL_DESIGN, ps_only, mv_only, none)] == [
        "refined", "photometric, low resolution", "multi-view", "stereo"]
    assert [rel.height_path(shallow, d) for d in (rel.FULL_DESIGN, ps_only, mv_only, none)] == [
        "shallow refined", "shallow, low resolution", "plane", "plane"]
    assert set(rel.PATH_CONSTANT) == {rel.height_path(r, d) for r in (deep, shallow)
                                      for d in (rel.FULL_DESIGN, ps_only, mv_only, none)}
    # no refinement: a shallow sample keeps the stereo's plane, its error is its relief exactly
    assert rel.predicted_height_error_texel(shallow, none) == shallow
    for d, name in ((none, "STEREO_ERROR_FRACTION"), (ps_only, "LOWRES_ERROR_FRACTION"),
                    (mv_only, "MULTIVIEW_ERROR_FRACTION"), (rel.FULL_DESIGN, "HEIGHT_ERROR_FRACTION")):
        assert rel.predicted_height_error_texel(deep, d) == pytest.approx(getattr(rel, name) * deep)
    assert (rel.predicted_reliable_min_elevation_deg(deep, design=none)
            > rel.predicted_reliable_min_elevation_deg(deep))
    rep = rel.reliability_report([_dir(30, 0)], {1: deep * 1e-4}, 1e-4, {1: "corduroy"}, none)[0]
    assert rep["height_path"] == "stereo" and rep["height_warning"].startswith("corduroy: height error predicted")
    assert rel.reliability_report([_dir(30, 0)], {1: deep * 1e-4}, 1e-4, {1: "corduroy"})[0]["height_warning"] is None


def test_capture_design_of_directions():
    rig, spacing = load_rig(DEFAULT_RIG), load_physical(DEFAULT_PHYSICAL).texel_spacing
    L = [_dir(e, a) for e, a in [(70, 0), (55, 70), (60, 150), (45, 220), (50, 300)]]
    V = [_dir(50, a + 30) for a in (0, 70, 150, 220, 300)]
    d, rec = capture_design(L, V, rig, spacing, 1 / 4)
    assert d.photometric and d.multiview and d.why_not == () and rec["photometric"]["configurations_passing"] == 5
    d, rec = capture_design(L, V, rig, spacing, 1 / 8)
    assert d.photometric and not d.multiview and "0.65 px per texel" in d.why_not[0]
    d, rec = capture_design(PLANAR_LIGHTS, PLANAR_VIEWS, rig, spacing, 1)
    assert not d.photometric and d.multiview and "only a plane" in d.why_not[0]


def test_refinement_skips_lights_in_a_plane(tmp_path):
    """The pipeline's side of the spread rule: 4 configurations passing under 2 lights keep the
    stereo's heights, with the reason (the plan's check predicts exactly this)."""
    lights, views = PLANAR_LIGHTS, PLANAR_VIEWS
    assert select_observations(lights, views, PS_DEFAULTS).size == 4
    (tmp_path / "textures").mkdir()
    recs = []
    for k, (l, v) in enumerate(zip(lights, views)):
        write_exr(tmp_path / "textures" / f"c{k}.exr", np.full((8, 8, 3), 0.1 + 0.01 * k, np.float32))
        recs.append({"id": k, "name": f"c{k}", "light_dir": l.tolist(), "view_dir": v.tolist()})
    h0 = np.zeros((8, 8), np.float32)
    out, info = refine_btf_height(tmp_path, {"configurations": recs}, h0, TexelGrid(0.0, 0.0, 1e-4, 8, 8, ()))
    assert np.array_equal(out, h0) and info["light_spread"] < 1e-9
    assert "span fewer than three dimensions" in info["reason"] and info["windows"] == []


def _plan(tmp_path, name, n_views, n_lights, capsys, *extra):
    out = tmp_path / name
    assert main(["plan", "--pattern", "fibonacci", "--n-views", str(n_views), "--n-lights", str(n_lights),
                 "--out", str(out), "--no-progress", "--no-calibration", "--workers", "0", *extra]) == 0
    err = capsys.readouterr().err
    plan = json.loads((out / "plan.json").read_text())
    details = json.loads((out / "plan_details.json").read_text())
    rec = details["photometric"]
    cfgs = plan["configurations"]
    # the count is select_observations' on the plan's own directions (as benchmarks/geometry_sessions.py counts)
    n = select_observations([c["light_dir"] for c in cfgs], [c["view_dir"] for c in cfgs], PS_DEFAULTS).size
    assert rec["configurations_passing"] == n and rec["configurations"] == len(cfgs)
    return rec, err, (out / "report.html").read_text(), details


def test_plan_warns_for_designs_that_cannot_refine(tmp_path, capsys):
    # fibonacci 4x4: 12 configurations, 1 of them passes the rules
    rec, err, html, _ = _plan(tmp_path, "few", 4, 4, capsys)
    assert rec["configurations_passing"] < NEED and not rec["ok"]
    assert rec["warning"] and f"warning: {rec['warning']}" in err
    assert escape(rec["warning"]) in html
    # fibonacci 6x6: 20 configurations, 4 pass, lit from 2 directions (geometry_sessions.py's fib6x6,
    # whose process stage found no texel confident); at 1/8 the corduroy's height is the stereo's
    rec, err, html, details = _plan(tmp_path, "flat", 6, 6, capsys, "--capture-scale", "1/8", "--relief-mm", "1=0.146")
    assert rec["configurations_passing"] >= NEED and rec["light_spread"] < 1e-6 and not rec["ok"]
    assert "only a plane" in rec["warning"] and rec["warning"] in err
    r = details["reliability"][0]
    assert r["height_path"] == "stereo" and r["height_warning"] and f"warning: {r['height_warning']}" in err
    assert "0.65 px per texel" in r["height_warning"] and details["capture_design"]["scale"] == 0.125
    assert escape(r["height_warning"]) in html


def test_plan_of_a_design_that_refines_warns_not(tmp_path, capsys):
    # fibonacci 8x8 (42 configurations, 8 pass, spread 1.0) at full scale: both refinements
    rec, err, html, details = _plan(tmp_path, "ok", 8, 8, capsys, "--relief-mm", "1=0.146")
    assert rec["ok"] and rec["warning"] is None and "photometric refinement" not in err
    assert details["capture_design"]["multiview"] and details["reliability"][0]["height_path"] == "refined"
    assert details["reliability"][0]["height_warning"] is None


# 4 configurations passing the rules, lights spanning 3 dimensions (spread well over 0.25)
FOUR_LIGHTS = [_dir(e, a) for e, a in [(70, 0), (55, 70), (60, 150), (45, 220)]]
FOUR_VIEWS = [_dir(50, a + 30) for a in (0, 70, 150, 220)]


def test_four_configurations_refine_a_kept_relief_only():
    """With 4 passing configurations a Lambertian fit keeps one spare observation: a sample the
    stereo gave the plane keeps it (its gloss cannot show in the residual); a kept relief is
    refined. The plan predicts the same paths (PS_DEFAULTS min_observations_shallow)."""
    assert PS_DEFAULTS["min_observations_shallow"] == 5
    rig, spacing = load_rig(DEFAULT_RIG), load_physical(DEFAULT_PHYSICAL).texel_spacing
    d, rec = capture_design(FOUR_LIGHTS, FOUR_VIEWS, rig, spacing, 1 / 4)
    assert d.photometric and d.multiview and not d.photometric_shallow and not rec["photometric_shallow"]
    assert "keeps the plane" in d.why_not[0]
    assert rel.height_path(0.747, d) == "refined" and rel.height_path(0.235, d) == "plane"
    five, _ = capture_design(FOUR_LIGHTS + [_dir(50, 300)], FOUR_VIEWS + [_dir(50, 330)], rig, spacing, 1 / 4)
    assert five.photometric_shallow and rel.height_path(0.235, five) == "shallow refined"


def test_refinement_with_four_keeps_the_plane_of_a_shallow_sample(tmp_path):
    ny = nx = 24
    r, c = np.mgrid[0:ny, 0:nx].astype(float)
    h = 0.8 * np.sin(2 * np.pi * c / 8.0)
    n = np.stack([-np.gradient(h, axis=1), -np.gradient(h, axis=0), np.ones_like(h)], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    (tmp_path / "textures").mkdir()
    recs = []
    for k, (l, v) in enumerate(zip(FOUR_LIGHTS, FOUR_VIEWS)):
        tex = np.clip(n @ l, 0, None) * 0.5 / np.pi
        write_exr(tmp_path / "textures" / f"c{k}.exr", np.repeat(np.tile(tex, (1, 2))[..., None], 3, -1).astype(np.float32))
        recs.append({"id": k, "name": f"c{k}", "light_dir": l.tolist(), "view_dir": v.tolist()})
    grid = TexelGrid(0.0, 0.0, 1e-4, 2 * nx, ny, ((0, ny, 0, nx), (0, ny, nx, 2 * nx)))
    h0 = np.zeros((ny, 2 * nx), np.float32)
    out, info = refine_btf_height(tmp_path, {"configurations": recs}, h0, grid, relief_kept=[False, True])
    shallow, kept = info["windows"]
    assert shallow["normal_weight"] == 0.0 and "plane kept" in shallow["reason"] and shallow["observations_median"] == 4
    assert np.array_equal(out[:, :nx], h0[:, :nx])
    assert kept["normal_weight"] == 1.0 and "reason" not in kept
    assert np.std(out[:, nx:]) > 0.5 * np.std(h)  # the kept window took the normals' relief
