"""Visiting order of the configurations and the joint solution used at each.

1. A travelling-salesman path over the configurations, starting at the rig's home pose, on
   the phase-synchronised move duration (twin.planner.motion) between them. Each configuration has up to
   four branch pairs (camera and light each direct or over the zenith); the path cost between two
   configurations is the cheapest move over their branch pairs, with rail angles compared modulo
   2 pi (the cable wrap is resolved in step 2). Solver: ``elkai`` (LKH-3); nearest neighbour +
   2-opt when elkai is missing or the caller asks for it.
2. Along that order, dynamic programming (Viterbi) picks one joint solution per configuration
   (branch and rail wrap, within joint limits and with the carriages apart) minimising the summed
   move durations exactly. Moves found to collide can be forbidden and the pass re-run.
"""
from __future__ import annotations

import math

import numpy as np

from twin.planner.motion import min_time_1d, phase_sync_duration

TWO_PI = 2.0 * math.pi


def wrap_pi(x):
    return (np.asarray(x) + math.pi) % TWO_PI - math.pi


def branch_representatives(candidates, zenith_flags):
    """Per configuration, up to 4 representative joint vectors (one per branch pair), rail angles
    reduced modulo 2 pi; NaN rail angle where that arm is at the zenith (rail free).
    Returns (N, 4, 4) with NaN rows for absent branch pairs."""
    reps = np.full((len(candidates), 4, 4), np.nan)
    for i, (q, br) in enumerate(candidates):
        seen = {}
        for qq, b in zip(q, br):
            key = (int(b[0]), int(b[1]))
            if key not in seen and len(seen) < 4:
                seen[key] = qq
        for s, qq in enumerate(seen.values()):
            r = qq.copy()
            r[0] = np.nan if zenith_flags[i][0] else r[0] % TWO_PI
            r[2] = np.nan if zenith_flags[i][1] else r[2] % TWO_PI
            reps[i, s] = r
    return reps


def cost_matrix(reps, vel, acc, jerk, chunk=48):
    """(N, N) cheapest move duration (s) between configurations over their branch pairs.
    Closed form over all pairs of branch representatives at once (numpy, joints on the leading
    axis so that every operation runs over one contiguous block of pairs); moves are reversible,
    so only the upper triangle of row blocks is computed and mirrored. A rail angle that is free
    (NaN: that arm at the zenith) moves by 0."""
    n, ns = reps.shape[:2]  # configurations, branch slots
    out = np.empty((n, n))
    valid = ~np.isnan(reps[:, :, 1]).ravel()  # (N * ns,) branch representatives present
    q = reps.reshape(n * ns, 4).T  # (4 joints, N * ns)
    inv = [1.0 / np.asarray(x, float) for x in (vel, acc, jerk)]
    for i0 in range(0, n, chunk):
        c = min(chunk, n - i0)
        a, b = q[:, i0 * ns:(i0 + c) * ns, None], q[:, None, i0 * ns:]
        u = [None, None, None]  # max over joints of |dq| / limit: 1 / the phase-synchronised limit
        for k in range(4):
            ad = np.abs(b[k] - a[k])
            if k in (0, 2):  # rail angles are compared modulo 2 pi
                np.minimum(ad, TWO_PI - ad, out=ad)
                ad[np.isnan(ad)] = 0.0
            for m in range(3):
                u[m] = ad * inv[m][k] if u[m] is None else np.maximum(u[m], ad * inv[m][k], out=u[m])
        moving = u[0] > 0
        with np.errstate(divide="ignore", invalid="ignore"):
            t = min_time_1d(1.0, 1.0 / u[0], 1.0 / u[1], 1.0 / u[2])
        t = np.where(moving, t, 0.0)
        ok = valid[i0 * ns:(i0 + c) * ns, None] & valid[None, i0 * ns:]
        block = np.where(ok & ~np.isnan(t), t, np.inf).reshape(c, ns, n - i0, ns).min(axis=(1, 3))
        out[i0:i0 + c, i0:] = block
        out[i0:, i0:i0 + c] = block.T
    np.fill_diagonal(out, 0.0)
    return out


def _path_cost(order, cost):
    return float(sum(cost[a, b] for a, b in zip(order[:-1], order[1:])))


def solve_path_elkai(cost, start=0, max_trials=20, seed=1):
    """Open path through all nodes from ``start`` with a free end, by LKH-3 (elkai): a dummy node
    joined to ``start`` at cost 0 and to every other node at one equal cost.

    elkai's public ``solve_tsp`` runs LKH with MAX_TRIALS = dimension, 80 s on the thesis plan
    for the same tour that 20 trials find in 1 s, so the LKH parameters are passed through
    elkai's ``solve_problem`` (same package) with an explicit seed: the same input gives the same tour.
    """
    from elkai import _elkai

    n = len(cost)
    scale = 1000.0  # LKH wants integers: durations in milliseconds
    big = int(np.ceil(cost.max() * scale)) + 1
    m = np.zeros((n + 1, n + 1), dtype=np.int64)
    m[:n, :n] = np.round(cost * scale).astype(np.int64)
    m[n, :n] = m[:n, n] = big
    m[n, start] = m[start, n] = 0
    problem = (f"TYPE : TSP\nDIMENSION : {n + 1}\nEDGE_WEIGHT_TYPE : EXPLICIT\n"
               "EDGE_WEIGHT_FORMAT : FULL_MATRIX\nEDGE_WEIGHT_SECTION\n"
               + "\n".join(" ".join(map(str, row)) for row in m.tolist()) + "\n")
    # SUBGRADIENT = NO: alpha-nearness candidates without the ascent, 4x faster here for a tour
    # within 0.03 % of the full setting's on the thesis plan
    params = f"RUNS = 1\nMAX_TRIALS = {max_trials}\nSEED = {seed}\nSUBGRADIENT = NO\nPROBLEM_FILE = :stdin:\n"
    tour = [x - 1 for x in _elkai.solve_problem(params, problem)]  # LKH is one-indexed
    k = tour.index(n)
    tour = tour[k + 1:] + tour[:k]
    if tour[0] != start:
        tour = tour[::-1]
    if tour[0] != start or sorted(tour) != list(range(n)):
        raise RuntimeError("elkai returned a tour that is not a path from the start")
    return tour


def solve_path_2opt(cost, start=0, max_rounds=50):
    """Nearest neighbour from ``start`` then 2-opt (vectorised over the second edge)."""
    n = len(cost)
    unvisited = np.ones(n, bool)
    order = [start]
    unvisited[start] = False
    for _ in range(n - 1):
        row = np.where(unvisited, cost[order[-1]], np.inf)
        nxt = int(np.argmin(row))
        order.append(nxt)
        unvisited[nxt] = False
    order = np.array(order)
    for _ in range(max_rounds):
        improved = False
        for i in range(1, n - 1):
            a, b = order[i - 1], order[i]
            c, d = order[i:-1], order[i + 1:]
            gain = cost[a, b] + cost[c, d] - cost[a, c] - cost[b, d]
            # reversing to the very end of an open path removes the last edge only
            tail_gain = cost[a, b] - cost[a, order[-1]]
            k = int(np.argmax(gain)) if gain.size else -1
            if gain.size and gain[k] > 1e-9 and gain[k] >= tail_gain:
                j = i + k
                order[i:j + 1] = order[i:j + 1][::-1]
                improved = True
            elif tail_gain > 1e-9:
                order[i:] = order[i:][::-1]
                improved = True
        if not improved:
            break
    return [int(x) for x in order]


def solve_path(cost, start=0, method="elkai", max_trials=20):
    if method == "elkai":
        try:
            return solve_path_elkai(cost, start, max_trials=max_trials)
        except ImportError:
            method = "2opt"
    if method == "2opt":
        return solve_path_2opt(cost, start)
    raise ValueError(f"unknown TSP method {method!r}")


def _transition_costs(cands, vel, acc, jerk):
    """Move durations between consecutive stops' candidates: list of (k_prev, k_next) arrays,
    computed in one vectorised call over candidate arrays padded with NaN."""
    kmax = max(len(c) for c in cands)
    n = len(cands)
    if (n - 1) * kmax * kmax > 4_000_000:  # e.g. zenith stops with many free rail angles
        return [phase_sync_duration(b[None, :, :] - a[:, None, :], vel, acc, jerk) for a, b in zip(cands[:-1], cands[1:])]
    q = np.full((n, kmax, cands[0].shape[1]), np.nan)
    for i, c in enumerate(cands):
        q[i, :len(c)] = c
    dq = q[1:, None, :, :] - q[:-1, :, None, :]
    t = phase_sync_duration(np.nan_to_num(dq), vel, acc, jerk)
    t = np.where(np.isnan(dq).any(-1), np.inf, t)
    return [t[i, :len(a), :len(b)] for i, (a, b) in enumerate(zip(cands[:-1], cands[1:]))]


def choose_solutions(candidates, order, vel, acc, jerk, forbidden=frozenset()):
    """Viterbi over the visiting ``order`` (indices into ``candidates``, the first one being the
    start with a single candidate): one joint vector per stop minimising the summed phase-synced
    move durations. ``forbidden``: set of (stop_position, k_prev, k_next) transitions to avoid.
    Returns (list of chosen candidate indices, list of move durations)."""
    cands = [np.asarray(candidates[i], float) for i in order]
    trans = _transition_costs(cands, vel, acc, jerk)
    for (p, ka, kb) in forbidden:
        trans[p - 1] = trans[p - 1].copy()
        trans[p - 1][ka, kb] = np.inf
    cost = np.zeros(len(cands[0]))
    back = []
    for t in trans:
        total = cost[:, None] + t
        arg = np.argmin(total, axis=0)
        back.append(arg)
        cost = total[arg, np.arange(total.shape[1])]
    k = int(np.argmin(cost))
    if not np.isfinite(cost[k]):
        raise RuntimeError("no collision-free choice of joint solutions along this order")
    chosen = [k]
    for arg in reversed(back):
        chosen.append(int(arg[chosen[-1]]))
    chosen.reverse()
    durs = [float(t[a, b]) for t, a, b in zip(trans, chosen[:-1], chosen[1:])]
    return chosen, durs
