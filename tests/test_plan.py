"""The planner end to end: plan.json contract, trajectory, swept checks, thesis figures."""
import json
import math

import numpy as np
import pytest

from rigtwin.cli import main
from twin.planner.kinematics import carriage_gap_ok, directions_from_joints
from twin.planner.plan_report import PLAN_KEYS


@pytest.fixture(scope="module")
def small_plan(tmp_path_factory):
    out = tmp_path_factory.mktemp("plan")
    assert main(["plan", "--pattern", "fibonacci", "--n-views", "8", "--n-lights", "10",
                 "--out", str(out), "--no-progress"]) == 0
    return out, json.loads((out / "plan.json").read_text())


def test_plan_json_contract(small_plan, rig):
    out, plan = small_plan
    assert tuple(plan) == PLAN_KEYS
    assert plan["n_configurations"] == len(plan["configurations"]) > 0
    assert plan["rig_sha256"] == rig.sha256
    assert set(plan["joint_limits"]) == {"camera_rail", "camera_incl", "light_rail", "light_incl"}
    ids = [c["id"] for c in plan["configurations"]]
    assert sorted(ids) == list(range(len(ids)))  # every kept configuration visited once
    for r in plan["removed_configurations"]:
        assert set(r) == {"view_dir", "light_dir", "reason"}
    for name in ("report.html", "directions.png", "path.png", "clearance.png", "timeline.png", "plan_details.json"):
        assert (out / name).stat().st_size > 0


def test_plan_joints_reach_directions(small_plan, rig):
    _, plan = small_plan
    q = np.array([c["joints"] for c in plan["configurations"]])
    vd, ld = directions_from_joints(q)
    # joints are solved in double precision from the directions
    assert np.allclose(vd, [c["view_dir"] for c in plan["configurations"]], atol=1e-9)
    assert np.allclose(ld, [c["light_dir"] for c in plan["configurations"]], atol=1e-9)
    assert np.all(q >= rig.lower - 1e-12) and np.all(q <= rig.upper + 1e-12)
    assert carriage_gap_ok(q, rig.min_carriage_gap).all()
    arcs = np.degrees(np.arccos(np.clip(np.sum(vd * ld, axis=1), -1, 1)))
    assert arcs.min() >= 5.0 and np.degrees(np.arcsin(vd[:, 2])).min() >= 5.0 - 1e-9


def test_plan_motion_checks(small_plan):
    _, plan = small_plan
    assert plan["collisions"] == 0
    assert plan["min_clearance_m"] >= 0.010  # the rig's safety margin
    for k in ("max_velocity_ratio", "max_acceleration_ratio", "max_jerk_ratio"):
        assert 0 < plan[k] <= 1.0  # rounded to 1e-5, the resolution of 1 kHz differences
    assert plan["motion_time_s"] <= plan["naive_motion_time_s"]
    assert plan["total_duration_s"] > plan["motion_time_s"]


def test_trajectory_file(small_plan, rig):
    out, plan = small_plan
    with np.load(out / "trajectory.npz") as f:
        t, q, mi = f["t"], f["q"], f["move_index"]
    assert q.shape == (len(t), 4) and mi.shape == t.shape
    assert np.all(np.diff(t) >= 0)
    inside = np.diff(mi) == 0
    assert np.allclose(np.diff(t)[inside], 1e-3, rtol=0.5)  # 1 kHz (each move rounded to whole ms)
    assert np.allclose(q[0], rig.home)
    assert np.allclose(q[-1], plan["configurations"][-1]["joints"], atol=1e-9)
    assert main(["check-trajectory", str(out)]) == 0  # the independent swept check agrees


def test_same_seed_same_files(small_plan, tmp_path):
    out, plan = small_plan
    assert main(["plan", "--pattern", "fibonacci", "--n-views", "8", "--n-lights", "10",
                 "--out", str(tmp_path), "--no-progress"]) == 0
    assert (tmp_path / "plan.json").read_bytes() == (out / "plan.json").read_bytes()


def test_zenith_and_tsp_fallback(tmp_path):
    # a user file with the zenith (rail joint free there) for views and lights, ordered by the
    # nearest-neighbour + 2-opt fallback
    f = tmp_path / "d.csv"
    rows = ["az_deg,el_deg"] + [f"{az},{el}" for el in (90, 45, 15) for az in range(0, 360, 90 if el < 90 else 360)]
    f.write_text("\n".join(rows) + "\n")
    assert main(["plan", "--pattern", "file", "--directions", str(f), "--out", str(tmp_path / "o"), "--tsp", "2opt",
                 "--no-progress", "--budget-hours", "0.5"]) == 0
    plan = json.loads((tmp_path / "o" / "plan.json").read_text())
    details = json.loads((tmp_path / "o" / "plan_details.json").read_text())
    assert plan["n_views"] == 9 and plan["collisions"] == 0
    zen = [c for c in plan["configurations"] if c["view_dir"][2] > 1 - 1e-12]
    assert zen and all(abs(c["joints"][1] - math.pi / 2) < 1e-12 for c in zen)
    assert plan["motion_time_s"] < 0.6 * plan["naive_motion_time_s"]
    assert details["budget_warning"] and "over the 0.5 h budget" in details["budget_warning"]


def test_thesis_plan_acceptance(tmp_path):
    """Issue 2's figures for the thesis pattern (about 40 s on 2 cores)."""
    assert main(["plan", "--pattern", "thesis", "--out", str(tmp_path), "--no-progress"]) == 0
    plan = json.loads((tmp_path / "plan.json").read_text())
    details = json.loads((tmp_path / "plan_details.json").read_text())
    assert plan["n_views"] == 37
    assert abs(plan["n_configurations"] - 1508) <= 0.02 * 1508
    assert plan["collisions"] == 0
    assert max(plan["max_velocity_ratio"], plan["max_acceleration_ratio"], plan["max_jerk_ratio"]) <= 1.0
    assert plan["motion_time_s"] <= 0.35 * plan["naive_motion_time_s"]
    assert plan["motion_time_s"] <= 0.75 * details["azimuth_sorted_motion_time_s"]
    assert plan["data_volume_bytes"] > 0.5e12  # thesis: over 1 TB with dark stacks; 8 shots here
    assert main(["check-trajectory", str(tmp_path)]) == 0


def test_clustered_order_for_large_patterns(monkeypatch, rig):
    """Above CLUSTER_ABOVE configurations the order is found view by view: still every
    configuration once, each view's lights together, no collision."""
    import twin.planner.plan as tp
    from twin.planner.sampling import make_pattern

    monkeypatch.setattr(tp, "CLUSTER_ABOVE", 10)
    res = tp.make_plan(rig, make_pattern("fibonacci", n_views=8, n_lights=8), progress=False)
    assert sorted(res.order) == list(range(len(res.configurations))) and len(res.order) > 10
    views = [tuple(np.round(res.configurations[i].view_dir, 9)) for i in res.order]
    changes = sum(a != b for a, b in zip(views[:-1], views[1:]))
    assert changes == len(set(views)) - 1  # one block per view
    assert res.collisions == 0 and res.motion_time_s <= res.naive_motion_time_s


def test_zenith_camera_with_lights_all_around(monkeypatch, rig, tmp_path):
    """Regression (UBO2014): a camera at the zenith with lights on rings around it, ordered view
    by view. The light must not swing over the zenith through the camera; the repair has to rule
    out all 72 rail candidates of the zenith stop at once."""
    import twin.planner.plan as tp
    from twin.planner.sampling import make_pattern

    rows = (["az_deg,el_deg,kind", "0,90,view"] + [f"{60 * k},79,view" for k in range(6)]
            + [f"{360 * k / n},{90 - th},light" for th, n in ((0, 1), (11, 6), (23.5, 12), (30, 12)) for k in range(n)])
    f = tmp_path / "d.csv"
    f.write_text("\n".join(rows) + "\n")
    monkeypatch.setattr(tp, "CLUSTER_ABOVE", 10)
    res = tp.make_plan(rig, make_pattern("file", directions=f), progress=False)
    assert len(res.order) == 210 and res.collisions == 0 and res.min_clearance_m >= rig.geometry.safety_margin


def test_cost_matrix_is_the_cheapest_branch_pair(rig, rng):
    """The vectorised closed-form matrix against a plain loop over branch-representative pairs:
    rail angles modulo 2 pi, a free (zenith, NaN) rail moves by 0, absent branch pairs skipped."""
    from twin.planner.motion import phase_sync_duration
    from twin.planner.ordering import cost_matrix, wrap_pi

    n = 9
    reps = np.empty((n, 4, 4))
    reps[..., [0, 2]] = rng.uniform(0, 2 * math.pi, (n, 4, 2))
    reps[..., [1, 3]] = rng.uniform(0.1, 3.0, (n, 4, 2))
    reps[1, 2:] = np.nan  # two branch pairs absent
    reps[2, :, 0] = np.nan  # camera at the zenith
    reps[3, :, 2] = np.nan  # light at the zenith
    reps[4] = reps[5]  # two configurations alike: cost 0 between them
    want = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            best = math.inf
            for a in reps[i]:
                for b in reps[j]:
                    if np.isnan(a[1]) or np.isnan(b[1]):
                        continue
                    dq = b - a
                    dq[[0, 2]] = np.nan_to_num(wrap_pi(dq[[0, 2]]))
                    best = min(best, float(phase_sync_duration(dq, rig.vel, rig.acc, rig.jerk)))
            want[i, j] = 0.0 if i == j else best
    # float rounding of the reciprocal-limit form: 1e-12 s against durations of seconds
    np.testing.assert_allclose(cost_matrix(reps, rig.vel, rig.acc, rig.jerk), want, rtol=0, atol=1e-12)


def test_replan_reuses_swept_arrivals(rig):
    """A second plan of the same rig in one process sweeps nothing again (arrivals cached by
    their endpoints under the rig's hash) and gives the same plan."""
    import twin.planner.arrivals as ta
    import twin.planner.plan as tp
    from twin.planner.collision import RigCollider
    from twin.planner.sampling import make_pattern

    pat = make_pattern("fibonacci", n_views=6, n_lights=6)
    ta.forget_arrivals(rig)
    a = tp.make_plan(rig, pat, progress=False, disk_cache=False)
    b = tp.make_plan(rig, pat, progress=False, disk_cache=False)
    assert a.arrivals_swept > 0 and b.arrivals_swept == 0
    assert b.motion_time_s == a.motion_time_s and np.array_equal(a.joints, b.joints)
    assert a.collisions == b.collisions == 0 and b.min_clearance_m == a.min_clearance_m
    # a caller's own collider may differ from the rig's: no cache then
    c = tp.make_plan(rig, pat, progress=False, collider=RigCollider(rig))
    assert c.arrivals_swept > 0 and c.motion_time_s == a.motion_time_s


def test_detour_searches_side_by_side_equal_one_by_one(rig, rng):
    """The Realiser's batched detour searches give each blocked move the arrival plan_arrival
    (the executor's re-planning) finds for it alone."""
    import twin.planner.arrivals as ta
    from twin.planner.collision import RigCollider
    from twin.planner.motion import MoveGenerator

    col, gen = RigCollider(rig), MoveGenerator.for_rig(rig)
    blocked = []
    # the light (over the zenith) swung across the camera's direction: a detour exists
    for cam_el, e0, e1 in ((40, 25, 60), (30, 15, 50), (50, 35, 70)):
        a = np.radians([0, cam_el, 180 - 30, 180 - e0])
        b = np.radians([0, cam_el, 180 + 30, 180 - e1])
        blocked.append((a, b, col.sweep_segments(a[None], b[None], stop_at_first=True)[0]))
    while len(blocked) < 8:  # random collision-free stops whose straight move collides
        a, b = rng.uniform(rig.lower, rig.upper, (2, 4))
        if col.collides(a) or col.collides(b):
            continue
        sw = col.sweep_segments(a[None], b[None], stop_at_first=True)[0]
        if not sw.ok:
            blocked.append((a, b, sw))
    assert not any(sw.ok for _, _, sw in blocked)
    batch = ta.detour_arrivals(gen, col, blocked)
    for (a, b, _), arr in zip(blocked, batch):
        one = ta.plan_arrival(gen, col, a, b)
        assert (one.clear, one.detour) == (arr.clear, arr.detour)
        assert all(np.array_equal(p, r) for p, r in zip(one.points, arr.points)) and len(one.points) == len(arr.points)
    assert all(arr.detour and arr.clear for arr in batch[:3])  # the crafted ones found a way round
