"""The planner's speed paths give the same plan: swept checks spread over worker processes
(twin.planner.sweep_pool) and arrivals reused from the disk cache of an earlier run (twin.planner.arrival_cache)."""
import json
import time

import numpy as np
import pytest

from twin.planner.collision import RigCollider
from twin.planner.sweep_pool import split_parts

POOL_START_TIMEOUT_S = 120  # a worker starts in about a second; a loaded CI machine is slower


def _random_segments(rig, rng, n):
    q0 = rng.uniform(rig.lower, rig.upper, (n, 4))
    q1 = q0 + rng.uniform(-0.6, 0.6, (n, 4))
    return q0, np.clip(q1, rig.lower, rig.upper)


def _ready_pool(collider, workers):
    collider.start_pool(workers)
    t0 = time.monotonic()
    while not all(w.poll_ready() for w in collider.pool.workers):
        assert time.monotonic() - t0 < POOL_START_TIMEOUT_S, "sweep workers did not start"
        time.sleep(0.05)


def test_split_parts_balances_weight():
    assert split_parts(np.ones(10), 2) == [0, 5, 10]
    assert split_parts(np.ones(10), 3) == [0, 4, 7, 10]
    # one heavy item: it gets a part of its own, the light ones share the other
    assert split_parts([1, 1, 1, 100, 1], 2) == [0, 4, 5]
    assert split_parts([5], 3) == [0, 1]  # fewer items than parts: fewer parts


@pytest.mark.parametrize("kwargs", [dict(stop_at_first=True), dict(clearance=True)])
def test_pool_sweeps_equal_local_sweeps(rig, rng, kwargs):
    """Spread over a worker and put back in order, the SegmentSweeps equal one process's, exactly."""
    col = RigCollider(rig)
    q0, q1 = _random_segments(rig, rng, 60)
    local = col.sweep_local(q0, q1, **kwargs)
    assert 0 < sum(not s.ok for s in local) < len(local)  # the batch has clear and colliding moves
    _ready_pool(col, 1)
    try:
        pooled = col.sweep_segments(q0, q1, **kwargs)
        assert col.pool.batches == 1
    finally:
        col.close_pool()
    assert pooled == local


def test_pool_worker_death_sweeps_its_part_here(rig, rng):
    col = RigCollider(rig)
    q0, q1 = _random_segments(rig, rng, 30)
    local = col.sweep_local(q0, q1, stop_at_first=True)
    _ready_pool(col, 1)
    try:
        col.pool.workers[0].proc.kill()
        col.pool.workers[0].proc.wait()
        assert col.sweep_segments(q0, q1, stop_at_first=True) == local
        assert col.pool.workers == []  # the dead worker was dropped ...
        assert col.sweep_segments(q0, q1, stop_at_first=True) == local  # ... and the pool sweeps here
    finally:
        col.close_pool()


def test_pool_failures_are_raised_and_end_the_pool(rig, rng):
    """A worker's exception reaches the caller; an exception here (the caller's part) closes the
    pool, so that no worker's answer is left unread for the next batch."""
    from twin.planner.sweep_pool import MIN_SEGMENTS

    col = RigCollider(rig)
    q0, q1 = _random_segments(rig, rng, 2 * MIN_SEGMENTS)
    _ready_pool(col, 1)
    try:
        w = np.ones(len(q0))
        bad = q1.copy()
        bad[-1, 0] = np.nan  # in the worker's part only
        with pytest.raises(RuntimeError, match="sweep worker failed"):
            col.pool.sweep(col, q0, bad, w, dict(stop_at_first=True))
        with pytest.raises(TypeError):  # this process's part fails
            col.pool.sweep(col, q0, q1, w, dict(no_such_option=True))
        assert col.pool.workers == []
        assert col.sweep_segments(q0, q1) == col.sweep_local(q0, q1)
    finally:
        col.close_pool()


def test_plan_with_workers_equals_plan_without(rig, monkeypatch):
    import twin.planner.plan as tp
    from twin.planner.sampling import make_pattern

    monkeypatch.setattr(tp, "POOL_MIN_CONFIGS", 0)
    pat = make_pattern("fibonacci", n_views=6, n_lights=6)
    a = tp.make_plan(rig, pat, progress=False, workers=0, collider=RigCollider(rig))
    col = RigCollider(rig)
    b = tp.make_plan(rig, pat, progress=False, workers=1, collider=col)
    assert col.pool is None  # a pool the plan started is closed with it
    assert b.order == a.order and np.array_equal(b.joints, a.joints)
    assert (b.motion_time_s, b.min_clearance_m, b.collisions) == (a.motion_time_s, a.min_clearance_m, a.collisions)


def test_disk_cache_reused_by_the_next_run(rig, tmp_path, monkeypatch):
    """A new process (here: this one with its memory cache dropped) reuses the arrivals an earlier
    run saved, sweeps none of them again and gives the same plan; a damaged file is ignored and
    replaced; RIGTWIN_CACHE=off writes nothing."""
    import twin.planner.arrival_cache as ac
    import twin.planner.arrivals as ta
    import twin.planner.plan as tp
    from twin.planner.sampling import make_pattern

    monkeypatch.setenv("RIGTWIN_CACHE", str(tmp_path / "cache"))
    pat = make_pattern("fibonacci", n_views=6, n_lights=6)
    ta.forget_arrivals(rig)
    a = tp.make_plan(rig, pat, progress=False)
    path = ac.cache_file(rig)
    saved = json.loads(path.read_text())["arrivals"]
    assert a.arrivals_swept > 0 and len(saved) == a.arrivals_swept

    ta.forget_arrivals(rig)
    b = tp.make_plan(rig, pat, progress=False)
    assert b.arrivals_swept == 0
    assert b.order == a.order and np.array_equal(b.joints, a.joints) and b.motion_time_s == a.motion_time_s
    assert (b.min_clearance_m, b.collisions, b.repaired_moves) == (a.min_clearance_m, a.collisions, a.repaired_moves)

    path.write_text('{"format": 1, "key": "')  # a save cut short by hand
    ta.forget_arrivals(rig)
    c = tp.make_plan(rig, pat, progress=False)
    assert c.arrivals_swept == a.arrivals_swept and c.motion_time_s == a.motion_time_s
    assert len(json.loads(path.read_text())["arrivals"]) == len(saved)

    monkeypatch.setenv("RIGTWIN_CACHE", "off")
    assert ac.cache_file(rig) is None
    ta.forget_arrivals(rig)
    assert tp.make_plan(rig, pat, progress=False).arrivals_swept == a.arrivals_swept


def test_disk_cache_key_follows_the_rig(rig):
    import dataclasses

    import twin.planner.arrival_cache as ac

    other = dataclasses.replace(rig, sha256="0" * 64)
    assert ac.cache_key(other) != ac.cache_key(rig)
