"""Angular interpolation of a sampled BTF (thesis 3.3.1, 4.3): weights over the sampled
configurations for new (light, view) pairs, in both directions.

Two levels, as a BTF renderer does: the sampled views are interpolated (weights over the
distinct view directions), and for each view with a non-zero weight its own light directions
are interpolated; a configuration's weight is the product. A BTF with up to 3 views x 3 lights
per query (barycentric) thus blends up to 9 textures. Interpolation in 2D happens on the
stereographic plane (docs/conventions.md), where a Delaunay triangulation is the spherical one
(the projection maps circles to circles).

``direction_weights(samples, queries, method=)`` is the front function for one hemisphere;
``pair_weights`` combines both; methods (registry ``METHODS``):

* ``nearest``: the closest sample (angle on the sphere).
* ``lumigraph``: Unstructured Lumigraph blending [Buehler et al. 2001], k = 4 nearest by angle,
  weight (1 - d / d_(k+1)) / d, normalised.
* ``barycentric``: barycentric coordinates in the Delaunay triangle; outside the convex hull,
  linear between the two ends of the nearest hull edge (thesis 4.3).
* ``natural``: natural-neighbour (Sibson 1981) weights: the areas the query's Voronoi cell
  takes from each sample's cell, on the stereographic plane, cells clipped to the square
  [-BOX, BOX]^2 (so weights near and outside the hull depend on that box).

Every method returns weight 1 on a sample when the query is that sample (tested).
"""
from __future__ import annotations

import math

import numpy as np
from scipy import sparse
from scipy.spatial import Delaunay, cKDTree

from twin.errors import RigTwinError

from .dataset import stereo_from_direction

BOX = 1.5  # half side of the square bounding the Voronoi cells (the hemisphere is the unit disk)
SAME_VIEW_RAD = math.radians(0.5)  # views closer than this count as one (estimated poses jitter)


def _unit(d):
    d = np.asarray(d, float).reshape(-1, 3)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _angles(samples, queries):
    """(q, m) angles; atan2(|a x b|, a . b) is exact near 0, where arccos(dot) is off by 1e-8."""
    dot = queries @ samples.T
    cr = np.linalg.norm(np.cross(queries[:, None, :], samples[None, :, :]), axis=-1)
    return np.arctan2(cr, dot)


def nearest(samples, queries):
    a = _angles(samples, queries)
    return np.argmin(a, axis=1)[:, None], np.ones((len(queries), 1))


def unstructured_lumigraph(samples, queries, k: int = 4):
    m = len(samples)
    a = _angles(samples, queries)
    kk = min(k, m)
    order = np.argsort(a, axis=1)
    idx = order[:, :kk]
    d = np.take_along_axis(a, idx, 1)
    thresh = np.take_along_axis(a, order[:, kk:kk + 1], 1) if m > kk else d[:, -1:] * 1.5 + 1e-6
    w = np.clip(1.0 - d / np.maximum(thresh, 1e-12), 0, None) / np.maximum(d, 1e-12)
    exact = d[:, 0] < 1e-9
    w[exact] = 0.0
    w[exact, 0] = 1.0
    s = w.sum(1, keepdims=True)
    bad = s[:, 0] <= 0  # all k at the threshold distance: equal weights
    w[bad] = 1.0
    return idx, w / w.sum(1, keepdims=True)


def _segment_weights(p, a, b):
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300), 0, 1)
    return t, np.linalg.norm(a + t[:, None] * ab - p, axis=1)


def barycentric_delaunay(samples, queries):
    P = stereo_from_direction(samples)
    Q = stereo_from_direction(queries)
    m = len(P)
    if m < 3:
        if m == 1:
            return np.zeros((len(Q), 1), int), np.ones((len(Q), 1))
        t, _ = _segment_weights(Q, np.repeat(P[:1], len(Q), 0), np.repeat(P[1:2], len(Q), 0))
        return np.tile([0, 1], (len(Q), 1)), np.column_stack([1 - t, t])
    try:
        tri = Delaunay(P)
    except Exception:  # collinear samples (QhullError): nearest two
        return unstructured_lumigraph(samples, queries, k=2)
    s = tri.find_simplex(Q)
    idx = np.zeros((len(Q), 3), int)
    w = np.zeros((len(Q), 3))
    inside = s >= 0
    if inside.any():
        T = tri.transform[s[inside]]
        b = np.einsum("ijk,ik->ij", T[:, :2], Q[inside] - T[:, 2])
        idx[inside] = tri.simplices[s[inside]]
        w[inside] = np.column_stack([b, 1 - b.sum(1)])
    out = ~inside
    if out.any():
        hull = tri.convex_hull  # (e, 2) edges
        Qo = Q[out]
        best_d = np.full(len(Qo), np.inf)
        for e in hull:
            t, d = _segment_weights(Qo, np.repeat(P[e[0]][None], len(Qo), 0), np.repeat(P[e[1]][None], len(Qo), 0))
            better = d < best_d
            best_d[better] = d[better]
            sub = np.flatnonzero(out)[better]
            idx[sub] = [e[0], e[1], e[1]]
            w[sub] = np.column_stack([1 - t[better], t[better], np.zeros(better.sum())])
    w = np.clip(w, 0, None)
    return idx, w / w.sum(1, keepdims=True)


def _clip(poly, n, c):
    """Convex polygon (k, 2) clipped to the half-plane n . y <= c (Sutherland-Hodgman)."""
    if len(poly) == 0:
        return poly
    s = poly @ n - c
    ins = s <= 0
    if ins.all():
        return poly
    if not ins.any():
        return poly[:0]
    out = []
    k = len(poly)
    for i in range(k):
        j = (i + 1) % k
        if ins[i]:
            out.append(poly[i])
        if ins[i] != ins[j]:
            t = s[i] / (s[i] - s[j])
            out.append(poly[i] + t * (poly[j] - poly[i]))
    return np.array(out)


def _area(poly):
    if len(poly) < 3:
        return 0.0
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def _cell(x, others, box):
    """Voronoi cell of x against the points ``others`` inside the square box. The points are taken
    nearest first and the clipping stops at the first one farther than twice the cell's reach
    from x: its bisector leaves every point of the cell on x's side (|y - p| >= |p - x| - |y - x|
    > |y - x|), as it does for every farther point."""
    poly = np.array([[-box, -box], [box, -box], [box, box], [-box, box]], float)
    d = np.linalg.norm(others - x, axis=1)
    for k in np.argsort(d, kind="stable"):
        if d[k] > 2 * np.sqrt(np.max(np.sum((poly - x) ** 2, axis=1))):
            break
        nrm = others[k] - x
        poly = _clip(poly, nrm, nrm @ (others[k] + x) / 2)
        if len(poly) == 0:
            break
    return poly


def natural_neighbour_sibson(samples, queries, box: float = BOX):
    P = stereo_from_direction(samples)
    Q = stereo_from_direction(queries)
    m = len(P)
    if m < 3:
        return unstructured_lumigraph(samples, queries, k=max(1, m))
    try:
        tri = Delaunay(P)
        ip, nb = tri.vertex_neighbor_vertices
        neigh = [nb[ip[i]:ip[i + 1]] for i in range(m)]
    except Exception:
        neigh = [np.delete(np.arange(m), i) for i in range(m)]
    tree = cKDTree(P)
    rows_i, rows_w = [], []
    for x in Q:
        d0, j0 = tree.query(x)
        if d0 < 1e-12:
            rows_i.append(np.array([j0]))
            rows_w.append(np.array([1.0]))
            continue
        cx = _cell(x, P, box)
        a_tot = _area(cx)
        if a_tot <= 0:
            rows_i.append(np.array([j0]))
            rows_w.append(np.array([1.0]))
            continue
        # candidates: samples whose bisector with x touches the cell (closer than the cell's far corner)
        reach = 2 * np.max(np.linalg.norm(cx - x, axis=1)) + d0  # |p_i - x| <= 2 |y - x| + d0
        cand = tree.query_ball_point(x, reach + 1e-12)
        ii, ww = [], []
        for i in cand:
            part = cx
            for j in neigh[i]:
                nrm = P[j] - P[i]
                part = _clip(part, nrm, nrm @ (P[j] + P[i]) / 2)
                if len(part) == 0:
                    break
            a = _area(part)
            if a > 1e-15:
                ii.append(i)
                ww.append(a)
        if not ii:
            ii, ww = [j0], [1.0]
        ww = np.array(ww)
        rows_i.append(np.array(ii))
        rows_w.append(ww / ww.sum())
    k = max(len(r) for r in rows_i)
    idx = np.zeros((len(Q), k), int)
    w = np.zeros((len(Q), k))
    for r, (i, ws) in enumerate(zip(rows_i, rows_w)):
        idx[r, :len(i)] = i
        w[r, :len(i)] = ws
    return idx, w


METHODS = {
    "nearest": nearest,
    "lumigraph": unstructured_lumigraph,
    "barycentric": barycentric_delaunay,
    "natural": natural_neighbour_sibson,
}


def direction_weights(samples, queries, method: str = "barycentric", **options):
    """(idx (q, K), weights (q, K)) over the rows of ``samples`` (m, 3) for unit ``queries``
    (q, 3) on the hemisphere; rows of weights sum to 1."""
    if method not in METHODS:
        raise RigTwinError(f"unknown interpolation method {method!r} (expected one of: {', '.join(METHODS)})")
    s, q = _unit(samples), _unit(queries)
    if len(s) == 0:
        raise RigTwinError("angular interpolation: no sample directions")
    return METHODS[method](s, q, **options)


def group_views(view, tol: float = SAME_VIEW_RAD):
    """(representative view directions (g, 3), group index per configuration (P,)): views
    within ``tol`` of a group's first member are one view."""
    view = _unit(view)
    reps, gid = [], np.empty(len(view), int)
    for i, v in enumerate(view):
        if reps:
            a = np.arccos(np.clip(np.array(reps) @ v, -1, 1))
            j = int(np.argmin(a))
            if a[j] < tol:
                gid[i] = j
                continue
        reps.append(v)
        gid[i] = len(reps) - 1
    return np.array(reps), gid


def pair_weights(sample_light, sample_view, query_light, query_view, method: str = "barycentric",
                 view_method: str | None = None, **options) -> sparse.csr_matrix:
    """Sparse (Q, P) weights of the P sampled configurations for Q query pairs: view
    interpolation over the distinct sampled views, then light interpolation within each
    weighted view's own lights (see the module docstring)."""
    sl, ql, qv = _unit(sample_light), _unit(query_light), _unit(query_view)
    reps, gid = group_views(sample_view)
    vi, vw = direction_weights(reps, qv, view_method or method, **options)
    rows, cols, vals = [], [], []
    members = [np.flatnonzero(gid == g) for g in range(len(reps))]
    for g in np.unique(vi[vw > 0]):
        qs, slot = np.nonzero((vi == g) & (vw > 0))
        a = vw[qs, slot]
        li, lw = direction_weights(sl[members[g]], ql[qs], method, **options)
        r = np.repeat(qs, li.shape[1])
        c = members[g][li].ravel()
        v = (a[:, None] * lw).ravel()
        keep = v > 0
        rows.append(r[keep])
        cols.append(c[keep])
        vals.append(v[keep])
    W = sparse.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                          shape=(len(ql), len(sl))).tocsr()
    W.sum_duplicates()
    return W


def interpolate(values, W) -> np.ndarray:
    """values (P, ...) at the sampled configurations -> (Q, ...) at the queries of W."""
    v = np.asarray(values)
    flat = v.reshape(len(v), -1)
    out = np.empty((W.shape[0], flat.shape[1]), np.float32)
    step = max(1, (1 << 22) // max(1, len(v)))  # columns per block: float64 inside, 32 MB a block
    for c0 in range(0, flat.shape[1], step):
        out[:, c0:c0 + step] = W @ flat[:, c0:c0 + step].astype(np.float64)
    return out.reshape((W.shape[0],) + v.shape[1:])
