"""Jerk-limited rest-to-rest moves of the four joints with Ruckig.

Moves are chained rest to rest (Ruckig is never given intermediate waypoints: the community
build would send them to a remote service). All joints are phase-synchronised: they start and
stop together and follow one normalised profile, so every move is a straight segment in joint
space (the per-joint limits are scaled by each joint's travel: Ruckig alone falls back to
curved time-synchronised profiles). That keeps the carriage-gap constraint, which is linear in q, true along the whole move
whenever it holds at both ends.

``phase_sync_duration`` is the closed-form duration of such a move (the 1-D time-optimal
jerk-limited profile under the tightest of the per-joint limits scaled by the joint's travel);
tests check it against Ruckig to 1e-9 s. The ordering code uses it on ~10^6 pairs, where calling
Ruckig from Python would take minutes.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from ruckig import InputParameter, Result, Ruckig, Synchronization, Trajectory

from twin.errors import RigTwinError


def min_time_1d(d, v, a, j):
    """Time-optimal rest-to-rest duration (s) over distance |d| with limits v, a, j (arrays broadcast)."""
    d, v, a, j = np.broadcast_arrays(*(np.abs(np.asarray(x, float)) for x in (d, v, a, j)))
    a = np.minimum(a, np.sqrt(v * j))  # acceleration that is reachable before v is hit
    cruise = d >= v * (v / a + a / j)
    t_cruise = d / v + v / a + a / j
    vp = (-a / j + np.sqrt((a / j) ** 2 + 4.0 * d / a)) * a / 2.0  # peak speed without cruise
    t_acc = 2.0 * (vp / a + a / j)
    t_jerk = 4.0 * np.cbrt(d / (2.0 * j))  # acceleration limit never reached
    return np.where(cruise, t_cruise, np.where(vp >= a * a / j, t_acc, t_jerk))


def phase_sync_duration(dq, vel, acc, jerk):
    """Duration (s) of the phase-synchronised rest-to-rest move over joint displacements dq (..., n)."""
    ad = np.abs(np.asarray(dq, float))
    with np.errstate(divide="ignore"):
        v = np.min(np.where(ad > 0, vel / ad, np.inf), axis=-1)
        a = np.min(np.where(ad > 0, acc / ad, np.inf), axis=-1)
        j = np.min(np.where(ad > 0, jerk / ad, np.inf), axis=-1)
    moving = np.isfinite(v)
    one = np.ones_like(v)
    t = min_time_1d(one, np.where(moving, v, 1.0), np.where(moving, a, 1.0), np.where(moving, j, 1.0))
    return np.where(moving, t, 0.0)


@dataclass
class Move:
    """One rest-to-rest move; profile arrays are per joint and phase (7 phases)."""

    q0: np.ndarray
    q1: np.ndarray
    duration: float
    t_start: np.ndarray  # (n, 7) phase start times
    j: np.ndarray  # (n, 7) jerk in each phase
    a0: np.ndarray  # (n, 7) acceleration at the phase start
    v0: np.ndarray  # (n, 7)
    p0: np.ndarray  # (n, 7)

    def sample(self, t):
        """Position, velocity, acceleration and jerk at times t (s from the move's start): (m, n) each."""
        t = np.clip(np.asarray(t, float), 0.0, self.duration)
        n = self.q0.size
        k = np.empty((n, t.size), dtype=int)
        for i in range(n):
            k[i] = np.clip(np.searchsorted(self.t_start[i], t, side="right") - 1, 0, 6)
        rows = np.arange(n)[:, None]
        dt = t[None, :] - self.t_start[rows, k]
        j, a, v, p = self.j[rows, k], self.a0[rows, k], self.v0[rows, k], self.p0[rows, k]
        q = p + v * dt + a * dt**2 / 2 + j * dt**3 / 6
        qd = v + a * dt + j * dt**2 / 2
        qdd = a + j * dt
        return q.T, qd.T, qdd.T, j.T


class MoveGenerator:
    """Ruckig for one set of joint limits (SI units: Ruckig's tolerances are absolute)."""

    def __init__(self, vel, acc, jerk):
        self.vel, self.acc, self.jerk = (np.asarray(x, float) for x in (vel, acc, jerk))
        self.n = self.vel.size
        self._otg = Ruckig(self.n)

    @classmethod
    def for_rig(cls, rig):
        return cls(rig.vel, rig.acc, rig.jerk)

    def move(self, q0, q1) -> Move:
        q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
        inp = InputParameter(self.n)
        inp.current_position = q0.tolist()
        inp.target_position = q1.tolist()
        inp.current_velocity = inp.current_acceleration = [0.0] * self.n
        inp.target_velocity = inp.target_acceleration = [0.0] * self.n
        # Ruckig's phase synchronisation falls back to (curved) time synchronisation when the
        # per-joint limits bind in different phases. Limits scaled by each joint's travel give
        # every joint the same normalised profile, so the move is a straight joint-space segment.
        d = np.abs(q1 - q0)
        vel, acc, jerk = self.vel.copy(), self.acc.copy(), self.jerk.copy()
        moving = d > 0
        if moving.any():
            vel[moving] = d[moving] * np.min(self.vel[moving] / d[moving])
            acc[moving] = d[moving] * np.min(self.acc[moving] / d[moving])
            jerk[moving] = d[moving] * np.min(self.jerk[moving] / d[moving])
        # rounding may lift a scaled limit above the true one by an ulp
        vel, acc, jerk = np.minimum(vel, self.vel), np.minimum(acc, self.acc), np.minimum(jerk, self.jerk)
        inp.max_velocity, inp.max_acceleration, inp.max_jerk = vel.tolist(), acc.tolist(), jerk.tolist()
        inp.synchronization = Synchronization.Phase
        traj = Trajectory(self.n)
        res = self._otg.calculate(inp, traj)
        if res not in (Result.Working, Result.Finished):
            raise RigTwinError(f"ruckig could not plan the move {q0.tolist()} -> {q1.tolist()}: {res}")
        t_start, jj, aa, vv, pp = [], [], [], [], []
        for prof in traj.profiles[0]:
            durations = np.asarray(prof.t, float)
            t_start.append(np.concatenate([[0.0], np.cumsum(durations)[:-1]]))
            jj.append(np.asarray(prof.j, float))
            aa.append(np.asarray(prof.a, float)[:7])
            vv.append(np.asarray(prof.v, float)[:7])
            pp.append(np.asarray(prof.p, float)[:7])
        return Move(q0, q1, float(traj.duration), *(np.array(x) for x in (t_start, jj, aa, vv, pp)))


def sample_moves(moves, rate_hz: float = 1000.0, dwell_s=None):
    """Concatenate moves into one trajectory sampled at ``rate_hz``: (t, q, move_index).

    ``dwell_s[i]`` is the time spent at rest after move i (shots, settle); only the motion is
    sampled, the clock advances over the dwell, so ``t`` has jumps where the rig is at rest.
    Each move contributes its samples from 0 to its duration inclusive.
    """
    ts, qs, idx = [], [], []
    clock = 0.0
    for i, mv in enumerate(moves):
        n = max(int(np.ceil(mv.duration * rate_hz)), 1)
        tt = np.linspace(0.0, mv.duration, n + 1)
        q, *_ = mv.sample(tt)
        ts.append(clock + tt)
        qs.append(q)
        idx.append(np.full(tt.size, i, dtype=np.int32))
        clock += mv.duration + (0.0 if dwell_s is None else float(dwell_s[i]))
    if not ts:
        return np.zeros(0), np.zeros((0, 4)), np.zeros(0, dtype=np.int32)
    return np.concatenate(ts), np.concatenate(qs), np.concatenate(idx)


def limit_ratios_fd(t, q, move_index, vel, acc, jerk):
    """Independent check: max |velocity|, |acceleration|, |jerk| over limit, from finite
    differences of a sampled trajectory (each move differentiated on its own samples)."""
    worst = np.zeros(3)
    cuts = np.flatnonzero(np.diff(move_index)) + 1  # samples of one move are contiguous
    for lo, hi in zip(np.concatenate([[0], cuts]), np.concatenate([cuts, [len(t)]])):
        tt, qq = t[lo:hi], q[lo:hi]
        if tt.size < 5:
            continue
        h = np.diff(tt)
        if np.ptp(h) > 1e-6 * h.max():  # clock offsets up to 1e5 s round h at ~1e-8
            raise RigTwinError(f"move {move_index[lo]}: samples are not uniformly spaced")
        h = h.mean()
        d1 = np.diff(qq, axis=0) / h
        d2 = np.diff(d1, axis=0) / h
        d3 = np.diff(d2, axis=0) / h
        worst = np.maximum(worst, [np.max(np.abs(d1) / vel), np.max(np.abs(d2) / acc), np.max(np.abs(d3) / jerk)])
    return worst
