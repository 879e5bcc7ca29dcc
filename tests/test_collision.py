"""Swept collision check, clearances, lever arms and occlusion rays (twin.planner.collision)."""
from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pytest

from twin.planner.collision import (OCCLUSION_CAMERA_SHADOWS_HOLDER, OCCLUSION_LIGHT_BLOCKS_VIEW, RigCollider,
                            resample_for_sweep)
from twin.errors import RigTwinError

D = math.radians
# mj_geomDistance runs GJK/EPA for boxes and cylinders, converged to ccd_tolerance (1e-6, MuJoCo's
# default) on the distance; analytic pairs are exact. Distance comparisons use this bound.
GJK_TOL = 1e-6


@pytest.fixture(scope="module")
def collider(rig):
    return RigCollider(rig)


def carriage_gap(rig, clearance):
    """Rail angle between carriage centres at which the two carriage boxes (same circle, same
    height) are `clearance` apart: their nearest points are the inner vertical edges, at radius
    rho and angle beta from each box centre."""
    g = rig.geometry
    r_in, half = g.rail_radius - g.carriage.width / 2, g.carriage.length / 2
    beta, rho = math.atan2(half, r_in), math.hypot(r_in, half)
    return 2 * beta + 2 * math.asin(clearance / (2 * rho))


def pair_dist(collider, q, a, b):
    hits = [d for d, g1, g2 in collider.distances(q) if {g1, g2} == {a, b}]
    return hits[0] if hits else collider.probe


# -- states ------------------------------------------------------------------------------------
def test_carriages_at_same_rail_angle_collide(collider):
    # arms on opposite sides (light over the zenith) so that only the carriages meet
    q = np.array([0.5, D(40), 0.5, D(140)])
    assert collider.collides(q)
    d, g1, g2 = collider.distances(q)[0]
    assert {g1, g2} == {"camera_carriage", "light_carriage"} and d < 0


def test_carriage_distance_matches_geometry(rig, collider):
    """mj_geomDistance gives the true box-box distance (MuJoCo's mjc_BoxBox contacts do not)."""
    for clearance in (0.002, 0.01, 0.05, 0.12):
        q = np.array([0.0, D(30), carriage_gap(rig, clearance), D(150)])
        assert pair_dist(collider, q, "camera_carriage", "light_carriage") == pytest.approx(clearance, abs=GJK_TOL)


@pytest.mark.parametrize("incl", [(D(5), D(5)), (D(30), D(150)), (D(175), D(60)), (D(90), D(20))])
def test_carriages_apart_keep_the_envelope(rig, collider, incl):
    # 1e-6 rad (1 um at the rail) beyond the exact envelope gap, GJK tolerance on top
    gap = carriage_gap(rig, rig.geometry.safety_margin + 2 * GJK_TOL) + 1e-6
    for phi in (-1.0, 0.0, 2.5):
        for delta in (gap, gap + 0.05, math.pi, 2 * math.pi - gap):
            q = np.array([phi, incl[0], phi + delta, incl[1]])
            assert pair_dist(collider, q, "camera_carriage", "light_carriage") >= rig.geometry.safety_margin


def test_rig_min_carriage_gap_keeps_the_envelope(rig, collider):
    q = np.array([0.0, D(30), rig.min_carriage_gap, D(150)])
    assert pair_dist(collider, q, "camera_carriage", "light_carriage") >= rig.geometry.safety_margin


def test_rig_min_carriage_gap_has_no_contact(rig, collider):
    q = np.array([0.0, D(30), rig.min_carriage_gap, D(150)])
    assert pair_dist(collider, q, "camera_carriage", "light_carriage") > 0


def test_camera_and_light_in_the_same_direction_collide(collider):
    # direction (az 30, el 40): camera on branch 0, light on branch 1 (carriages opposite)
    q = np.array([D(30), D(40), D(210), D(140)])
    assert collider.collides(q)
    d, g1, g2 = collider.distances(q)[0]
    assert {g1, g2} == {"camera_lens", "light_body"} and d < 0


def test_camera_low_elevation_clears_the_platform(rig, collider):
    q = np.array([0.0, rig.geometry.min_elevation, math.pi, D(60)])
    assert not collider.collides(q)
    static = ("platform", "holder_frame")
    assert all(d >= rig.geometry.safety_margin for d, g1, g2 in collider.distances(q)
               if g1.startswith(static) or g2.startswith(static))


def test_distances_sorted_within_probe(collider, rng, rig):
    for q in rng.uniform(rig.lower, rig.upper, size=(50, 4)):
        ds = [d for d, _, _ in collider.distances(q)]
        assert ds == sorted(ds) and all(d < collider.probe for d in ds)


def test_distances_cover_every_pair_within_probe(collider, rng, rig):
    """The bounding-sphere candidate filter never drops a pair that mj_geomDistance finds close."""
    m, d = collider.model, collider.data
    for q in rng.uniform(rig.lower, rig.upper, size=(100, 4)):
        got = {frozenset((a, b)): x for x, a, b in collider.distances(q)}
        for a, b in zip(collider._ia, collider._ib):
            true = mujoco.mj_geomDistance(m, d, int(a), int(b), collider.probe, None)
            key = frozenset((collider.geom_names[a], collider.geom_names[b]))
            if true < collider.probe:
                assert got[key] == true
            else:
                assert key not in got


def test_bad_q_raises(collider):
    with pytest.raises(RigTwinError, match="NaN"):
        collider.distances([0, np.nan, 0, 0])
    with pytest.raises(RigTwinError, match="shape"):
        collider.sweep(np.zeros((3, 3)), np.zeros(3))
    with pytest.raises(RigTwinError, match="t_samples"):
        collider.sweep(np.zeros((3, 4)), np.zeros(2))


# -- lever arms ------------------------------------------------------------------------------
def _surface_points(m, g):
    """Points on geom g's surface in its local frame: box corners, cylinder rims, capsule caps."""
    s = m.geom_size[g]
    t = int(m.geom_type[g])
    if t == mujoco.mjtGeom.mjGEOM_BOX.value:
        return np.array([[x, y, z] for x in (-s[0], s[0]) for y in (-s[1], s[1]) for z in (-s[2], s[2])])
    a = np.linspace(0, 2 * math.pi, 16, endpoint=False)
    if t == mujoco.mjtGeom.mjGEOM_CYLINDER.value:
        return np.array([[s[0] * math.cos(x), s[0] * math.sin(x), z] for x in a for z in (-s[1], s[1])])
    assert t == mujoco.mjtGeom.mjGEOM_CAPSULE.value
    axes = np.vstack([np.eye(3), -np.eye(3)])
    return np.array([[0, 0, z] + s[0] * e for z in (-s[1], s[1]) for e in axes])


def test_lever_arm_bound_holds(rig, collider, rng):
    m = collider.model
    d = mujoco.MjData(m)
    lev = collider.lever_arms()
    assert lev.shape == (4,) and np.all(lev > 0)
    glev = collider.geom_levers()
    coll = sorted(set(collider._ia) | set(collider._ib))
    pts = {g: _surface_points(m, g) for g in coll}

    def world(q):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        return {g: d.geom_xpos[g] + pts[g] @ d.geom_xmat[g].reshape(3, 3).T for g in coll}

    for scale in (1e-3, 0.1, 1.0):
        for _ in range(100):
            q0 = rng.uniform(rig.lower, rig.upper)
            q1 = np.clip(q0 + scale * rng.normal(size=4), rig.lower, rig.upper)
            w0, w1 = world(q0), world(q1)
            moved = {g: np.linalg.norm(w1[g] - w0[g], axis=1).max() for g in coll}
            # the bound is sum |dq_i| lever_i; 1e-12 m of float rounding on top
            assert max(moved.values()) <= np.abs(q1 - q0) @ lev + 1e-12
            # and per geom with its own lever arms (the swept check's per-pair bound)
            assert all(moved[g] <= np.abs(q1 - q0) @ glev[g] + 1e-12 for g in coll)


def test_max_step_dt(rig, collider):
    lev = collider.lever_arms()
    assert collider.max_step_dt(rig.vel) == pytest.approx(rig.geometry.safety_margin / (rig.vel @ lev))
    assert collider.max_step_dt(-rig.vel) == collider.max_step_dt(rig.vel)
    assert collider.max_step_dt(np.zeros(4)) == math.inf


# -- sweep -----------------------------------------------------------------------------------
def _approach(rig, n=2001, start=math.pi, end=0.0):
    """Light carriage driven from `start` to `end` rail angle while the camera carriage waits at 0
    (camera at el 30 deg, light arm near the zenith: only the carriages can meet)."""
    s = np.linspace(0, 1, n)
    q = np.column_stack([np.zeros(n), np.full(n, D(30)), start + (end - start) * s, np.full(n, D(100))])
    return q, 2.0 * s


def test_sweep_finds_first_collision(rig, collider):
    q, t = _approach(rig)
    res = collider.sweep(q, t)
    assert res.n_collisions == 1 and not res.ok and res.n_samples == len(t)
    assert {res.first["geom1"], res.first["geom2"]} == {"camera_carriage", "light_carriage"}
    # first sample whose rail gap is inside the exact envelope gap
    gap = carriage_gap(rig, rig.geometry.safety_margin)
    i = int(np.flatnonzero(q[:, 2] - q[:, 0] < gap)[0])
    assert res.first["t"] == pytest.approx(t[i]) and res.first["dist"] < rig.geometry.safety_margin
    # overlapping carriages: EPA's penetration depth is the smallest separating translation,
    # at most the box height (vertical escape)
    assert res.min_clearance_m == pytest.approx(-rig.geometry.carriage.height, abs=GJK_TOL)
    np.testing.assert_array_equal(res.min_clearance_q, q[np.searchsorted(t, res.min_clearance_t)])


def test_sweep_counts_runs_and_stops_at_first(rig, collider):
    q1, t1 = _approach(rig, 1001, math.pi, 0.0)
    q2, t2 = _approach(rig, 1001, 0.0, math.pi)
    q = np.vstack([q1, q2, q1])
    t = np.concatenate([t1, 2.0 + 1e-3 + t2, 4.0 + 2e-3 + t1])
    assert collider.sweep(q, t).n_collisions == 2
    res = collider.sweep(q, t, stop_at_first=True)
    assert res.n_collisions == 1 and res.n_samples < len(t)


def test_sweep_clear_path(rig, collider):
    n = 3000
    s = np.linspace(0, 1, n)
    q = np.column_stack([0.3 * s, D(20) + D(50) * s, math.pi - 0.8 * s, D(80) - D(40) * s])
    res = collider.sweep(q, 10 * s)
    assert res.ok and res.first is None
    assert res.min_clearance_m == min(collider.min_distance(x) for x in q)


def test_sweep_min_clearance_is_the_minimum(rig, collider, rng):
    q = rng.uniform(rig.lower, rig.upper, size=(300, 4))
    res = collider.sweep(q, np.arange(300) * 1e-3)
    per = np.array([collider.min_distance(x) for x in q])
    assert res.min_clearance_m == per.min()
    assert res.min_clearance_t == pytest.approx(per.argmin() * 1e-3)
    hit = per < rig.geometry.safety_margin
    assert res.n_collisions == int(hit[0]) + int(np.count_nonzero(hit[1:] & ~hit[:-1]))


def test_sweep_nothing_within_probe(rig, collider):
    q = np.tile([0.0, D(45), math.pi, D(45)], (5, 1))
    res = collider.sweep(q, np.arange(5.0))
    assert res.ok and res.min_clearance_m == rig.geometry.clearance_probe and res.min_clearance_t is None


def test_resample_keeps_bound_and_move_ends(rig, collider, rng):
    q, _ = _approach(rig, 5001)
    moves = np.repeat([0, 1, 2], [1000, 3000, 1001])
    idx, n_coarse = resample_for_sweep(collider, q, moves)
    assert n_coarse == 0 and idx[0] == 0 and idx[-1] == len(q) - 1
    assert {999, 1000, 3999, 4000} <= set(idx.tolist())
    lev = collider.lever_arms()
    step = np.abs(np.diff(q, axis=0)) @ lev
    cum = np.concatenate([[0], np.cumsum(step)])
    assert np.all(np.diff(cum[idx]) <= rig.geometry.safety_margin + 1e-15)
    assert len(idx) < len(q) / 3  # actually thins a 1 kHz path
    # a raw jump larger than the bound is kept and reported
    qj = q.copy()
    qj[2500:, 2] += 0.1
    idx, n_coarse = resample_for_sweep(collider, qj)
    assert n_coarse == 1 and {2499, 2500} <= set(idx.tolist())


# -- visibility ------------------------------------------------------------------------------
# Light over the zenith (rail pi, incl 160 deg: direction az 0, el 20 deg): its boom arcs from
# el 20 to 45 deg at radius 817 mm through the camera's line of sight (camera at az 0, el 30 deg).
Q_BOOM_IN_VIEW = np.array([0.0, D(30), math.pi, D(160)])


def test_light_boom_blocks_view(collider):
    assert collider.visibility(Q_BOOM_IN_VIEW) == OCCLUSION_LIGHT_BLOCKS_VIEW
    # with this rig's 123 mm lens the boom crossing the view also hits the lens
    assert collider.collides(Q_BOOM_IN_VIEW)


def test_light_boom_blocks_view_without_collision(rig):
    """A rig with a 40 mm lens: the same boom passes 23 mm in front of it, occluding the view."""
    cam = rig.arms["camera"]
    short = dataclasses.replace(rig, arms={**rig.arms, "camera": dataclasses.replace(
        cam, body=dataclasses.replace(cam.body, lens_length=0.04))})
    c = RigCollider(short)
    assert not c.collides(Q_BOOM_IN_VIEW)
    assert c.visibility(Q_BOOM_IN_VIEW) == OCCLUSION_LIGHT_BLOCKS_VIEW


def test_camera_boom_shadows_holder(rig):
    """A rig with the light at 1020 mm: the camera boom (radius 972 mm) passes under the light at
    the zenith and shadows the holder without touching it."""
    far = dataclasses.replace(rig, arms={**rig.arms, "light": dataclasses.replace(rig.arms["light"], distance=1.02)})
    c = RigCollider(far)
    q = np.array([0.0, D(100), math.pi / 2, math.pi / 2])
    assert not c.collides(q)
    assert c.visibility(q) == OCCLUSION_CAMERA_SHADOWS_HOLDER


def test_clear_view(collider):
    q = np.array([0.0, D(45), math.pi / 2, D(45)])
    assert collider.visibility(q) is None
    assert collider.visibility_many(np.vstack([q, Q_BOOM_IN_VIEW])) == [None, OCCLUSION_LIGHT_BLOCKS_VIEW]


def test_same_input_same_result(rig, rng):
    q = rng.uniform(rig.lower, rig.upper, size=(200, 4))
    t = np.arange(200) * 1e-3
    a, b = RigCollider(rig).sweep(q, t), RigCollider(rig).sweep(q, t)
    assert (a.n_collisions, a.first, a.min_clearance_m, a.min_clearance_t) == \
        (b.n_collisions, b.first, b.min_clearance_m, b.min_clearance_t)


# -- straight segments (the planner's swept check) ---------------------------------------------
def _random_segments(rig, rng, n):
    """Straight segments between random joint vectors, short and long, some through collisions."""
    q0 = rng.uniform(rig.lower, rig.upper, (n, 4))
    step = rng.normal(size=(n, 4)) * rng.choice([0.05, 0.3, 1.0], size=(n, 1))
    return q0, np.clip(q0 + step, rig.lower, rig.upper)


def _dense_min(collider, a, b, per_margin=4):
    """Smallest cross-pair distance at samples spaced a quarter margin of the rig's motion."""
    travel = np.abs(b - a) @ collider.lever_arms()
    n = max(int(math.ceil(per_margin * travel / collider.safety)) + 1, 2)
    return min(collider.min_distance(a + s * (b - a)) for s in np.linspace(0, 1, n))


def test_sweep_segments_agrees_with_dense_sampling(rig, collider, rng):
    """Clear means every sample of a 4x denser sampling keeps the margin; a dense sample inside
    the margin means not clear (the bound may only err towards 'collides')."""
    q0, q1 = _random_segments(rig, rng, 40)
    res = collider.sweep_segments(q0, q1)
    n_clear = 0
    for a, b, r in zip(q0, q1, res):
        d = _dense_min(collider, a, b)
        if r.ok:
            n_clear += 1
            assert d >= rig.geometry.safety_margin - GJK_TOL
        if d < rig.geometry.safety_margin - GJK_TOL:
            assert not r.ok and r.first is not None and r.first[2] < rig.geometry.safety_margin + GJK_TOL
    assert 5 < n_clear < 40  # both kinds occur in this seeded set


def test_sweep_segments_batch_equals_single(rig, collider, rng):
    """A segment's result does not depend on the batch it is swept in (the executor re-plans
    arrivals one by one and must agree with the planner's batches)."""
    q0, q1 = _random_segments(rig, rng, 12)
    for clearance in (False, True):
        batch = collider.sweep_segments(q0, q1, clearance=clearance)
        for a, b, r in zip(q0, q1, batch):
            assert collider.sweep_segments(a[None], b[None], clearance=clearance)[0] == r


def test_sweep_segments_stop_at_first_same_verdict(rig, collider, rng):
    q0, q1 = _random_segments(rig, rng, 20)
    full, fast = collider.sweep_segments(q0, q1), collider.sweep_segments(q0, q1, stop_at_first=True)
    assert [r.ok for r in full] == [r.ok for r in fast]
    assert all(r.n_collisions <= 1 for r in fast)


def test_sweep_segments_clearance_is_the_grid_minimum(rig, collider, rng):
    """clearance=True: the smallest distance over the grid (one margin of motion apart), the same
    value a full evaluation of every grid sample gives (best-first search skips only samples whose
    bounds cannot beat it), never above it when refinement samples were added."""
    q0, q1 = _random_segments(rig, rng, 15)
    for a, b, r in zip(q0, q1, collider.sweep_segments(q0, q1, clearance=True)):
        travel = np.abs(b - a) @ collider.lever_arms()
        n = max(int(math.ceil(travel / collider.safety)) + 1, 2)
        grid = min(collider.min_distance(a + s * (b - a)) for s in np.linspace(0, 1, n))
        assert r.min_clearance_m <= grid + 1e-12
        if grid >= 1.5 * collider.safety:  # no interval can be in doubt: nothing refined
            assert r.min_clearance_m == grid
        assert (r.min_clearance_s is None) == (r.min_clearance_m >= collider.probe)


def test_pair_lever_bound_holds(rig, collider, rng):
    """Pair k's distance changes by at most pair_levers[k] @ |dq| (the swept check's Lipschitz
    constant), checked on the exact distances of random small moves."""
    lev = collider.pair_levers()
    names = {(collider.geom_names[a], collider.geom_names[b]): k for k, (a, b) in enumerate(zip(collider._ia, collider._ib))}
    for _ in range(60):
        q0 = rng.uniform(rig.lower, rig.upper)
        q1 = np.clip(q0 + 0.05 * rng.normal(size=4), rig.lower, rig.upper)
        d0 = {(g1, g2): d for d, g1, g2 in collider.distances(q0)}
        d1 = {(g1, g2): d for d, g1, g2 in collider.distances(q1)}
        for pair in set(d0) & set(d1):
            assert abs(d1[pair] - d0[pair]) <= lev[names[pair]] @ np.abs(q1 - q0) + GJK_TOL
