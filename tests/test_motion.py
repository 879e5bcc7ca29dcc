"""Moves: the closed-form duration against Ruckig, limits held, final state reached."""
import numpy as np
import pytest

from twin.planner.motion import MoveGenerator, limit_ratios_fd, min_time_1d, phase_sync_duration, sample_moves


def test_min_time_hand_checked():
    # v=1, a=1, j=1: full profile distance v(v/a + a/j) = 2; d=10 cruises: 10 + 1 + 1 = 12 s
    assert min_time_1d(10.0, 1.0, 1.0, 1.0) == pytest.approx(12.0, abs=1e-12)
    # jerk-only profile (a never reached): T = 4 (d / 2j)^(1/3)
    assert min_time_1d(0.002, 1.0, 1.0, 1.0) == pytest.approx(4 * 0.001 ** (1 / 3), abs=1e-12)
    assert min_time_1d(0.0, 1.0, 1.0, 1.0) == 0.0


def test_closed_form_matches_ruckig(rig, rng):
    gen = MoveGenerator.for_rig(rig)
    for _ in range(200):
        scale = rng.choice([1e-3, 0.05, 0.5, 3.0])
        q0 = rng.uniform(-1, 1, 4)
        q1 = q0 + rng.normal(size=4) * scale
        mv = gen.move(q0, q1)
        # both are the same time-optimal profile; 1e-9 s is far below the 1 ms sampling
        assert abs(mv.duration - phase_sync_duration(q1 - q0, rig.vel, rig.acc, rig.jerk)) < 1e-9


def test_moves_hold_limits_and_reach_target(rig, rng):
    gen = MoveGenerator.for_rig(rig)
    moves = []
    q = rig.home.copy()
    for _ in range(30):
        nxt = q + rng.normal(size=4) * rng.choice([0.01, 0.3, 2.0])
        moves.append(gen.move(q, nxt))
        q = nxt
    for mv in moves:
        qq, qd, qdd, j = mv.sample(np.array([0.0, mv.duration]))
        assert np.allclose(qq[0], mv.q0, atol=1e-12) and np.allclose(qq[1], mv.q1, atol=1e-9)
        assert np.allclose(qd, 0, atol=1e-9) and np.allclose(qdd, 0, atol=1e-9)
        # phase synchronisation: a straight segment in joint space
        mid, *_ = mv.sample(np.linspace(0, mv.duration, 11))
        frac = (mid - mv.q0) / np.where(mv.q1 != mv.q0, mv.q1 - mv.q0, 1)
        moving = np.abs(mv.q1 - mv.q0) > 1e-9
        assert np.allclose(frac[:, moving], frac[:, [np.argmax(moving)]], atol=1e-9)
    t, qs, mi = sample_moves(moves, 1000.0)
    assert not np.isnan(qs).any()
    r = limit_ratios_fd(t, qs, mi, rig.vel, rig.acc, rig.jerk)
    # 1 kHz third differences of float64 positions resolve jerk to ~1e-6 of the limit
    assert np.all(r <= 1 + 1e-5)
    assert r[0] > 0.5  # the long moves really reach the velocity limit


def test_fd_check_catches_a_violation(rig):
    t = np.arange(0, 1, 1e-3)
    q = np.zeros((t.size, 4))
    q[:, 0] = 2 * rig.vel[0] * t  # twice the velocity limit
    r = limit_ratios_fd(t, q, np.zeros(t.size, int), rig.vel, rig.acc, rig.jerk)
    assert r[0] == pytest.approx(2.0)
