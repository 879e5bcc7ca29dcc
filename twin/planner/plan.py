"""The capture planner: rig + sampling pattern -> ordered, collision-checked, timed plan.

Stages (each reported in ``PlanResult.timings_s``):
1. configurations: every (view, light) pair of the pattern; dropped below the minimum elevation,
   inside the camera-light occlusion cone, unreachable, physically occluded (MuJoCo rays) or
   colliding at rest, with the reason;
2. order: travelling-salesman path on move durations + Viterbi joint solutions (twin.planner.ordering);
3. moves: Ruckig rest-to-rest phase-synchronised moves; swept MuJoCo collision check of each,
   per pair of geoms and batched over an order (RigCollider.sweep_segments; moves that collide
   get a detour or are forbidden and the joint choice redone); arrivals cached per rig hash;
4. trajectory at 1 kHz and the independent finite-difference limit check;
5. timeline (twin.planner.timeline).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from tqdm import tqdm

from twin.errors import RigTwinError
from twin.planner import arrival_cache as disk
from twin.planner.arrivals import Arrival, arrival_cache, detour_arrivals, move_sweep, per_arrival_min
from twin.planner.calibration_plan import plan_calibration
from twin.planner.collision import RigCollider, SegmentSweep
from twin.planner.kinematics import config_solutions, directions_from_joints, is_zenith
from twin.planner.motion import MoveGenerator, limit_ratios_fd, phase_sync_duration, sample_moves
from twin.planner.ordering import branch_representatives, choose_solutions, cost_matrix, solve_path
from twin.planner.physical import load_physical, physical_beside_or_default
from twin.planner.sampling import Pattern
from twin.planner.timeline import Timeline, build_timeline

MAX_REPAIR_ROUNDS = 20  # re-runs of the joint choice after forbidding colliding moves
TSP_ROUNDS = 2  # TSP solves with detour durations fed back into the cost matrix
# Branch pairs per configuration in the TSP's cost: 1, each configuration's first joint solution
# (camera on its own side where the carriages allow). The cheapest of all 4 branch pairs per
# edge lets the tour enter a stop on one branch and leave it on another, which the Viterbi pass
# then pays for with flips of both arms (61 of the first tour's 71 detours on the thesis plan).
# Thesis plan, motion after rounds 1-4: 1 slot 2751.4, 2381.5, 2403.3, 2292.3 s; 4 slots
# 2774.1, 2599.1, 2537.4, 2430.7 s (the plan before issue 22: 2492.6 s)
ORDER_BRANCH_SLOTS = 1
# LKH trials per solve: on the thesis plan's first matrix (4-slot cost) 1 trial finds a path
# 0.04 % longer than 20 trials (2176.6 s vs 2175.8 s) in about half the time; with that cost and
# 4 feedback rounds the plan's motion came out 2430.7 s with 1 trial, 2489.8 s with 3, 2492.6 s
# with 20
TSP_TRIALS = 1
CLUSTER_ABOVE = 3000  # configurations above which the order is found view by view (clustered_order)


@dataclass
class Configuration:
    id: int  # index in generation order
    view_dir: np.ndarray
    light_dir: np.ndarray
    candidates: np.ndarray  # (k, 4) joint vectors that are reachable, unoccluded, collision-free at rest
    branches: np.ndarray  # (k, 2)


@dataclass
class PlanResult:
    rig: object
    pattern: Pattern
    configurations: list  # Configuration, generation order
    removed: list  # dicts {view_dir, light_dir, reason}
    order: list  # indices into configurations, visiting order
    joints: np.ndarray  # (n, 4) chosen joint vector per visited configuration
    moves: list  # Move segments in order (an arrival at a configuration is one or more segments)
    motion_time_s: float
    naive_motion_time_s: float
    azimuth_sorted_motion_time_s: float
    collisions: int
    first_collision: dict | None
    min_clearance_m: float
    min_clearance_t: float
    min_clearance_q: np.ndarray
    sweep_samples: int
    limit_ratios: np.ndarray  # velocity, acceleration, jerk
    trajectory: tuple  # (t, q, move_index) at 1 kHz
    timeline: Timeline
    calibration_motion_s: float
    repaired_moves: int  # arrivals that needed a detour around a collision
    move_min_clearance: np.ndarray  # (n,) min clearance during each arrival, m
    timings_s: dict = field(default_factory=dict)
    sweep_workers: int = 0  # worker processes that shared the swept checks (twin.planner.sweep_pool)
    calibration_stages: list = field(default_factory=list)  # twin.planner.calibration_plan.plan_calibration
    tsp_method: str = "elkai"
    arrivals_swept: int = 0  # arrivals swept by this plan (the others came from the per-rig cache)


def _arc(a, b) -> float:
    return math.acos(max(-1.0, min(1.0, float(np.dot(a, b)))))


def enumerate_configurations(rig, pattern, collider, progress=None):
    """Candidate joint solutions of every pattern configuration, and the removed ones with why.

    Occlusion and collision at rest depend on the branch pair only (a 2 pi rail wrap moves
    nothing), so they are evaluated once per branch pair."""
    g = rig.geometry
    s_min = math.sin(g.min_elevation)
    kept, removed = [], []

    def drop(v, lgt, reason):
        removed.append({"view_dir": v.tolist(), "light_dir": lgt.tolist(), "reason": reason})

    for vi, v in enumerate(pattern.views):
        for lgt in pattern.lights[vi]:
            if v[2] < s_min - 1e-12:
                drop(v, lgt, "view_below_min_elevation")
                continue
            if lgt[2] < s_min - 1e-12:
                drop(v, lgt, "light_below_min_elevation")
                continue
            if _arc(v, lgt) < g.min_camera_light_arc - 1e-12:
                drop(v, lgt, "camera_light_arc_below_min")
                continue
            q, br = config_solutions(rig, v, lgt)
            if len(q) == 0:
                drop(v, lgt, "unreachable")
                continue
            ok = np.zeros(len(q), bool)
            reasons = []
            for key in {tuple(b) for b in br.tolist()}:
                sel = np.all(br == key, axis=1)
                q0 = q[np.argmax(sel)]
                why = collider.visibility(q0)
                if why is None and collider.collides(q0):
                    why = "collision_at_rest"
                if why is None:
                    ok |= sel
                else:
                    reasons.append(why)
            if not ok.any():
                drop(v, lgt, sorted(reasons)[0])
                continue
            kept.append(Configuration(len(kept), v, lgt, q[ok], br[ok]))
        if progress is not None:
            progress.update(1)
    return kept, removed


def _home_candidates(rig):
    return rig.home[None, :]


def ordering_cost(rig, configs, start=None, branch_slots=ORDER_BRANCH_SLOTS):
    """(N+1, N+1) move-duration matrix over a start (node 0: the home pose, or a Configuration)
    and the configurations (node i+1), over the first ``branch_slots`` branch pairs of each
    configuration (twin.planner.ordering.branch_representatives: the first joint solution's first)."""
    if start is None:
        vd, ld = directions_from_joints(rig.home)
        first, z0 = (_home_candidates(rig), np.zeros((1, 2), int)), (is_zenith(vd), is_zenith(ld))
    else:
        first, z0 = (start.candidates, start.branches), (is_zenith(start.view_dir), is_zenith(start.light_dir))
    cands = [first] + [(c.candidates, c.branches) for c in configs]
    zen = [z0] + [(is_zenith(c.view_dir), is_zenith(c.light_dir)) for c in configs]
    reps = branch_representatives(cands, zen)
    cost = cost_matrix(reps[:, :branch_slots], rig.vel, rig.acc, rig.jerk)
    # detours predicted over every branch pair (on the thesis plan: 2381.5 s after round 2,
    # against 2494.0 s with the first branch pair only)
    predict_light_detours(rig, configs, reps[1:], cost[1:, 1:])
    return cost


def clustered_order(rig, configs, tsp_method="elkai"):
    """Order for large patterns (the full cost matrix grows as N^2: UBO2014's 22,801
    configurations would need 4 GB): views by TSP over one configuration of each view, then each
    view's lights by TSP from where the previous view ended."""
    groups = {}
    for i, c in enumerate(configs):
        groups.setdefault(tuple(np.round(c.view_dir, 9)), []).append(i)
    keys = list(groups)
    heads = [configs[groups[k][0]] for k in keys]
    order, prev = [], None
    for gi in order_configurations(rig, heads, tsp_method if len(heads) > 8 else "2opt"):
        idx = groups[keys[gi]]
        sub = [configs[i] for i in idx]
        local = order_configurations(rig, sub, tsp_method if len(sub) > 8 else "2opt",
                                     ordering_cost(rig, sub, start=prev))
        order += [idx[j] for j in local]
        prev = configs[order[-1]]
    return order


def light_pass_arc(rig) -> float:
    """Camera-light arc (rad) below which the lens and the light body come closer than the safety
    margin, from the rig's geometry: their radii plus the margin over the radius where the lens
    starts (the nearest point of the camera to the sample)."""
    cam, light = rig.arms["camera"], rig.arms["light"]
    r = cam.distance - cam.body.lens_length
    return (cam.body.lens_diameter / 2 + light.body.diameter / 2 + rig.geometry.safety_margin) / r


def predict_light_detours(rig, configs, reps, cost, n_probe=9):
    """Moves between two lights of one view whose straight path passes the light through the
    camera's exclusion cone cannot be straight: the swept check would reject them. Give the TSP
    their cheaper L-shaped detour (rail first or inclination first) instead, so the first tour
    already avoids them. Modifies ``cost`` (configurations only, no home row) in place."""
    cos_min = math.cos(light_pass_arc(rig))
    s = np.linspace(0.0, 1.0, n_probe)
    groups = {}
    for i, c in enumerate(configs):
        groups.setdefault(tuple(np.round(c.view_dir, 9)), []).append(i)
    vel, acc, jerk = rig.vel[2:], rig.acc[2:], rig.jerk[2:]
    for key, idx in groups.items():
        if len(idx) < 2:
            continue
        vx, vy, vz = key
        rho, phi_v = math.hypot(vx, vy), math.atan2(vy, vx)
        r = reps[idx]  # (g, 4 slots, 4)
        a = np.broadcast_to(r[:, :, None, None, :], r.shape[:2] + r.shape[:2] + (4,))
        b = np.broadcast_to(r[None, None, :, :, :], a.shape)
        # slot combinations that leave the camera where it is (a 180 deg branch flip moves it
        # and is far dearer: ignored here), both light slots present
        same_cam = np.all(np.isclose(a[..., :2], b[..., :2]) | (np.isnan(a[..., :2]) & np.isnan(b[..., :2])), axis=-1)
        sel = same_cam & ~np.isnan(a[..., 3]) & ~np.isnan(b[..., 3])
        a, b = a[sel], b[sel]  # (e, 4)
        phi0 = np.where(np.isnan(a[:, 2]), 0.0, a[:, 2])
        dphi = (b[:, 2] - a[:, 2] + math.pi) % (2 * math.pi) - math.pi
        dphi = np.where(np.isnan(dphi), 0.0, dphi)
        al0, al1 = a[:, 3], b[:, 3]

        def near(p0, p1, a0, a1):  # straight light path in (phi, alpha): inside the cone somewhere?
            # light direction . view = cos(alpha) rho cos(phi - phi_v) + sin(alpha) v_z; a leg
            # passed the same array for both ends (p1 is p0, a1 is a0) keeps that joint fixed
            # and is evaluated once instead of at every probe
            cph = np.cos(p0[:, None] + (p1 - p0)[:, None] * s - phi_v) if p1 is not p0 else \
                np.cos(p0 - phi_v)[:, None]
            al = a0[:, None] + (a1 - a0)[:, None] * s if a1 is not a0 else a0[:, None]
            return (np.cos(al) * rho * cph + np.sin(al) * vz).max(axis=-1) > cos_min

        phi1 = phi0 + dphi
        t_straight = phase_sync_duration(np.stack([dphi, al1 - al0], -1), vel, acc, jerk)
        blocked = np.flatnonzero(near(phi0, phi1, al0, al1))  # the L-shaped legs only for these
        p0, p1, a0, a1 = phi0[blocked], phi1[blocked], al0[blocked], al1[blocked]
        rail_first_ok = ~near(p0, p1, a0, a0) & ~near(p1, p1, a0, a1)
        incl_first_ok = ~near(p0, p0, a0, a1) & ~near(p0, p1, a1, a1)
        t_rail = phase_sync_duration(dphi[blocked, None], vel[:1], acc[:1], jerk[:1])
        t_incl = phase_sync_duration((a1 - a0)[:, None], vel[1:], acc[1:], jerk[1:])
        t_straight[blocked] = np.where(rail_first_ok | incl_first_ok, t_rail + t_incl, np.inf)
        pred = np.full(sel.shape, np.inf)
        pred[sel] = t_straight
        pred = pred.min(axis=(1, 3))
        old = cost[np.ix_(idx, idx)]
        new = np.where(np.isfinite(pred), np.maximum(old, pred), old)
        np.fill_diagonal(new, 0.0)
        cost[np.ix_(idx, idx)] = new


def order_configurations(rig, configs, tsp_method="elkai", cost=None):
    """Visiting order (indices into configs) from the home pose, by TSP on move durations."""
    cost = ordering_cost(rig, configs) if cost is None else cost
    path = solve_path(cost, start=0, method=tsp_method, max_trials=TSP_TRIALS)
    return [p - 1 for p in path[1:]]


class Realiser:
    """Turns a visiting order into joint solutions and collision-checked arrivals, caching every
    arrival it has swept, keyed by its endpoints (the TSP rounds share many moves; ``cache``
    may outlive one plan: make_plan keeps one per rig hash, so re-planning after a small edit
    sweeps only the moves that changed)."""

    def __init__(self, rig, configs, collider, cache=None):
        self.rig, self.configs, self.collider = rig, configs, collider
        self.gen = MoveGenerator.for_rig(rig)
        self.cache = {} if cache is None else cache
        self.swept = 0  # arrivals swept by this realiser (cache misses)
        self.used = {}  # keys of the arrivals asked for, in order (dict as an ordered set)

    def arrivals(self, path):
        """Arrivals between consecutive rows of path (n, 4): the straight moves not in the cache
        are swept in one batch (RigCollider.sweep_segments), detours only where one collides."""
        keys = [(a.tobytes(), b.tobytes()) for a, b in zip(path[:-1], path[1:])]
        self.used.update(dict.fromkeys(keys))
        todo = {}
        for key, a, b in zip(keys, path[:-1], path[1:]):
            if key not in self.cache:
                todo.setdefault(key, (a, b))
        if todo:
            a, b = (np.array(x) for x in zip(*todo.values()))
            sws = self.collider.sweep_segments(a, b, stop_at_first=True)
            blocked = []
            for key, sw, qa, qb in zip(todo, sws, a, b):
                if sw.ok:
                    self.cache[key] = Arrival.straight(self.gen, qa, qb, sw)
                else:
                    blocked.append((key, (qa, qb, sw)))
            if blocked:
                arrs = detour_arrivals(self.gen, self.collider, [x for _, x in blocked])
                self.cache.update((key, arr) for (key, _), arr in zip(blocked, arrs))
            self.swept += len(todo)
        return [self.cache[k] for k in keys]

    def realise(self, order, bar=None):
        """(joints (n, 4), arrivals): Viterbi joint choice, then every arrival swept; arrivals with
        no collision-free detour are forbidden and the choice redone."""
        forbidden = set()
        for round_ in range(MAX_REPAIR_ROUNDS + 1):
            joints, _, chosen = joint_choice(self.rig, self.configs, order, frozenset(forbidden))
            path = np.vstack([self.rig.home, joints])
            if bar is not None:
                bar.reset(total=len(path) - 1)
            arrivals = self.arrivals(path)
            if bar is not None:
                bar.update(len(arrivals))
            bad = [i for i, arr in enumerate(arrivals) if not arr.clear]
            if not bad or round_ == MAX_REPAIR_ROUNDS:
                return joints, arrivals
            stops = [None] + [self.configs[k] for k in order]
            for i in bad:  # arrival i goes from stop i to stop i+1 of the chain (stop 0 = home)
                # forbid every geometrically equal pair too (rail wraps; the rail of an arm at
                # the zenith), else a zenith stop's 72 rail candidates take 72 rounds
                ka = self._same_pose(stops[i], chosen[i])
                kb = self._same_pose(stops[i + 1], chosen[i + 1])
                forbidden.update((i + 1, x, y) for x in ka for y in kb)

    def _same_pose(self, config, k):
        """Candidate indices of a stop whose pose equals candidate k's up to rail wraps, and up to
        any rail angle for an arm at the zenith."""
        if config is None:
            return [k]
        q = config.candidates
        zen = (is_zenith(config.view_dir), is_zenith(config.light_dir))
        key = np.round(q, 9)
        key[:, 0] = 0.0 if zen[0] else np.round(np.mod(q[:, 0], 2 * math.pi), 9) % np.round(2 * math.pi, 9)
        key[:, 2] = 0.0 if zen[1] else np.round(np.mod(q[:, 2], 2 * math.pi), 9) % np.round(2 * math.pi, 9)
        return [int(x) for x in np.flatnonzero(np.all(key == key[k], axis=1))]


def joint_choice(rig, configs, order, forbidden=frozenset()):
    """Viterbi joint solutions along ``order``; returns (joints (n, 4), move durations (n,))."""
    cand = [_home_candidates(rig)] + [configs[i].candidates for i in order]
    chosen, durs = choose_solutions(cand, list(range(len(cand))), rig.vel, rig.acc, rig.jerk, forbidden)
    joints = np.array([cand[p][k] for p, k in enumerate(chosen)][1:])
    return joints, np.array(durs), chosen


def azimuth_sorted_order(configs):
    """The simple order an operator would write: views by azimuth, then lights by azimuth."""
    def key(i):
        c = configs[i]
        return (round(math.atan2(c.view_dir[1], c.view_dir[0]), 9), round(c.view_dir[2], 9),
                math.atan2(c.light_dir[1], c.light_dir[0]), c.light_dir[2])
    return sorted(range(len(configs)), key=key)


# patterns of this many (view, light) pairs or more are swept with worker processes (make_plan):
# a worker's start (about a second of another core) pays off above a few hundred moves
POOL_MIN_CONFIGS = 300

def make_plan(rig, pattern, tsp_method="elkai", progress=True, collider=None, workers=None,
              disk_cache=True) -> PlanResult:
    """Plan ``pattern`` on ``rig`` (module docstring). ``workers``: processes beside this one that
    share the swept checks of patterns of POOL_MIN_CONFIGS direction pairs or more
    (twin.planner.sweep_pool; None: the idle cores, 0: none). Without a ``collider`` the plan reuses the
    arrivals swept by earlier plans of the rig: this process's, and with ``disk_cache`` those of
    earlier runs (twin.planner.arrival_cache). The plan is the same either way."""
    own_collider = collider is None
    collider = collider or RigCollider(rig)
    pairs = sum(len(x) for x in pattern.lights)
    start = collider.pool is None and workers != 0 and pairs >= POOL_MIN_CONFIGS
    if start:  # the workers start while the configurations, the cost matrix and the TSP are computed
        collider.start_pool(workers)
    try:
        return _make_plan(rig, pattern, tsp_method, progress, collider, own_collider, disk_cache)
    finally:
        if start:
            collider.close_pool()


def _make_plan(rig, pattern, tsp_method, progress, collider, own_collider, disk_cache) -> PlanResult:
    timings = {}
    t0 = time.perf_counter()
    bar = tqdm(total=len(pattern.views), desc="configurations", unit="view", disable=not progress, leave=False)
    configs, removed = enumerate_configurations(rig, pattern, collider, bar)
    bar.close()
    timings["configurations"] = time.perf_counter() - t0
    if not configs:
        reasons = sorted({r["reason"] for r in removed})
        raise RigTwinError(f"pattern {pattern.name!r}: no configuration is reachable ({', '.join(reasons)})")

    t0 = time.perf_counter()
    cost = ordering_cost(rig, configs) if len(configs) <= CLUSTER_ABOVE else None
    timings["cost_matrix"] = time.perf_counter() - t0

    # TSP on straight-move durations; arrivals that needed a detour around a collision get their
    # real duration in the cost matrix and the TSP is solved again (lazily, a few rounds). Large
    # patterns are ordered view by view instead, in one round.
    t0 = time.perf_counter()
    real = Realiser(rig, configs, collider)
    load = (lambda r: disk.load(r, real.gen)) if disk_cache else None  # the arrivals of earlier runs, on disk
    cache = arrival_cache(rig, load) if own_collider else None
    if cache is not None:
        real.cache = cache
    best_run = None
    bar = tqdm(total=len(configs), desc="moves + swept check", unit="move", disable=not progress, leave=False)
    t_tsp = 0.0
    for _ in range(TSP_ROUNDS if cost is not None else 1):
        t1 = time.perf_counter()
        order = (order_configurations(rig, configs, tsp_method, cost) if cost is not None
                 else clustered_order(rig, configs, tsp_method))
        t_tsp += time.perf_counter() - t1
        joints, arrivals = real.realise(order, bar)
        total = sum(arr.duration for arr in arrivals)
        if best_run is None or total < best_run[0]:
            best_run = (total, order, joints, arrivals)
        if cost is None:
            break
        nodes = [0] + [i + 1 for i in order]
        updated = 0
        for u, v, arr in zip(nodes[:-1], nodes[1:], arrivals):
            if arr.duration > cost[u, v] + 1e-6:
                cost[u, v] = cost[v, u] = arr.duration
                updated += 1
        if not updated:
            break
    bar.close()
    _, order, joints, arrivals = best_run
    # the feedback loop alternates the two: its TSP solves and its moves + swept checks
    timings["order_tsp"] = t_tsp
    timings["moves_and_sweep"] = time.perf_counter() - t0 - t_tsp

    # the clearance of the moves that will be run, measured up to the probe; their proof (and any
    # collision left after the repair rounds) is the arrivals' own sweeps
    t0 = time.perf_counter()
    moves = [mv for arr in arrivals for mv in arr.segments]
    proofs = [sw for arr in arrivals for sw in arr.sweeps]
    segs = collider.sweep_segments(np.array([mv.q0 for mv in moves]), np.array([mv.q1 for mv in moves]),
                                   clearance=True, prove=False)
    proofs, distrusted = distrust_proofs(collider, moves, proofs, segs, rig.geometry.safety_margin)
    if distrusted:  # their arrivals leave the caches: the next plan sweeps them again
        owner = [arr for arr in arrivals for _ in arr.segments]
        for i in distrusted:
            (cache or {}).pop((owner[i].points[0].tobytes(), owner[i].points[-1].tobytes()), None)
    if cache is not None and disk_cache and (real.swept or distrusted):
        disk.save(rig, cache, first=real.used)
    arrival_s = np.array([arr.duration for arr in arrivals])
    detoured = sum(arr.detour for arr in arrivals)
    n_coll = sum(s.n_collisions for s in proofs)
    clock = np.concatenate([[0.0], np.cumsum([mv.duration for mv in moves])[:-1]])
    first = None
    hit = [i for i, s in enumerate(proofs) if s.n_collisions]
    if hit:
        sw = move_sweep(moves[hit[0]], proofs[hit[0]])
        first = dict(sw.first, t=clock[hit[0]] + sw.first["t"])
    best = (rig.geometry.clearance_probe, 0.0, rig.home)  # nothing came within the probe
    near = [i for i, s in enumerate(segs) if s.min_clearance_s is not None]
    if near:
        i = min(near, key=lambda k: segs[k].min_clearance_m)  # the first of equal minima
        sw = move_sweep(moves[i], segs[i])
        best = (sw.min_clearance_m, clock[i] + sw.min_clearance_t, sw.min_clearance_q)
    timings["clearance_sweep"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    # the baselines: the same Viterbi joint choice and closed-form durations along their orders
    naive = joint_choice(rig, configs, list(range(len(configs))))[1]
    az_sorted = joint_choice(rig, configs, azimuth_sorted_order(configs))[1]
    cal_stages = plan_calibration(rig, collider, target_distance_m=_target_distance(rig))
    cal = [s["move_s"] for s in cal_stages]
    timings["baselines_and_calibration"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    timeline = build_timeline(rig, arrival_s, cal, calibration_stages=cal_stages)
    # arrival i starts when configuration i-1's last shutter closes; its segments follow each
    # other at rest; the rig then rests until configuration i's last shutter closes
    arrival_start = np.concatenate([[0.0], timeline.config_end_s[:-1]])
    dwell = []
    for arr, t_start, t_end in zip(arrivals, arrival_start, timeline.config_end_s):
        dwell += [0.0] * (len(arr.segments) - 1) + [t_end - t_start - arr.duration]
    traj = sample_moves(moves, 1000.0, dwell)
    ratios = limit_ratios_fd(*traj, rig.vel, rig.acc, rig.jerk)
    timings["trajectory_and_limits"] = time.perf_counter() - t0

    return PlanResult(
        rig=rig, pattern=pattern, configurations=configs, removed=removed, order=order, joints=joints,
        moves=moves, motion_time_s=float(arrival_s.sum()),
        naive_motion_time_s=float(np.sum(naive)), azimuth_sorted_motion_time_s=float(np.sum(az_sorted)),
        collisions=int(n_coll), first_collision=first, min_clearance_m=float(best[0]),
        min_clearance_t=float(best[1]), min_clearance_q=np.asarray(best[2]),
        sweep_samples=int(sum(s.n_samples for s in segs)), limit_ratios=ratios, trajectory=traj,
        timeline=timeline, calibration_motion_s=float(np.sum(cal)), repaired_moves=detoured,
        move_min_clearance=per_arrival_min(arrivals, segs),
        timings_s=timings, sweep_workers=len(collider.pool.workers) if collider.pool and collider.pool.batches else 0,
        tsp_method=tsp_method, arrivals_swept=real.swept, calibration_stages=cal_stages,
    )


def distrust_proofs(collider, moves, proofs, segs, margin) -> tuple:
    """(proofs, indices): a move whose measured clearance (``segs``) breaks the safety margin
    collides whatever its proof says (a proof from a damaged cache, a bug): proved again, and
    counted as a collision even if the new proof finds none."""
    bad = [i for i, (p, s) in enumerate(zip(proofs, segs))
           if p.ok and s.min_clearance_s is not None and s.min_clearance_m < margin]
    if not bad:
        return proofs, []
    proofs = list(proofs)
    fresh = collider.sweep_segments(np.array([moves[i].q0 for i in bad]), np.array([moves[i].q1 for i in bad]),
                                    stop_at_first=True)
    for i, f in zip(bad, fresh):
        s = segs[i]
        proofs[i] = f if not f.ok else SegmentSweep(1, (s.min_clearance_s, ("?", "?"), s.min_clearance_m),
                                                    s.min_clearance_m, s.min_clearance_s, s.n_samples, s.n_exact)
    return proofs, bad


def _target_distance(rig):
    """Where the operator holds the circles board (the physical description beside the rig),
    else the default description's range."""
    # the colour names are checked where they are used: colour's import alone takes 1-3 s
    return load_physical(physical_beside_or_default(rig), check_names=False).target.distance
