"""Heightfield of the samples by multi-view stereo on the modeling-light views (thesis 3.2.3).

The thesis follows Roy's maximum-flow formulation of N-camera stereo ([Roy99]: S. Roy,
"Stereo Without Epipolar Lines: A Maximum-Flow Formulation", IJCV 34(2), 1999; the journal
version of Roy & Cox, ICCV 1998): a regular voxel grid over the texel grid, each voxel
reprojected into every view, the normalised cross-correlation (NCC) of 3x3 neighbourhoods across
the views as the voxel's cost; along z the top voxels hang from the source, the bottom ones from
the sink, each voxel is linked to its upper neighbour by its cost; in the plane each voxel is
linked to its 4 neighbours by a smoothness constant. The minimum cut (Boykov-Kolmogorov, through
PyMaxflow) is a surface with one height per texel. Coarse to fine: a decimated grid with a wide
z range first, then finer grids over a narrower band around the previous answer.

Choices of this implementation (each a parameter):

* The rectified image of a view at depth hypothesis k is the view resampled at the grid's 3D
  points ``(x, y, base(x, y) + offset_k)`` (``cv2.projectPoints`` + ``cv2.remap``, bilinear),
  after an area prefilter when the level's texels are larger than the image's pixels.
  (``pipeline/rectify.py`` will hold the shared rectification; a private copy lives here until
  then: ``_project_remap``.)
* Cost = 1 - mean over all view pairs of the 3x3 NCC. The mean over pairs is accumulated view
  by view in O(views) memory: with each view's patch normalised to a unit 9-vector a_i,
  sum_{i<j} <a_i, a_j> = (|sum_i a_i|^2 - sum_i |a_i|^2) / 2. Only one depth's rectified patch
  sums are held at a time; the cost volume (depths x texels of the level) is what the graph
  needs anyway.
* A patch whose contrast is below ``contrast_floor`` (std / mean) is shrunk towards zero
  (regularised normalisation), so textureless or noise-only patches vote "no information"
  instead of noise.
* Each column gets exactly one cut: the edge from a voxel to its upper neighbour is infinite in
  the upward direction (Ishikawa's construction of the same graph), so the surface cannot fold.
* A tie-break of ``prior_weight`` per unit of the level's band pulls undetermined texels
  (textureless, no valid view) towards the base surface: the sample plane at the first level,
  the previous level's answer later.
* The lateral edge weight is ``smoothness`` times the depth step in texels: the energy is
  sum(cost) + smoothness * sum over 4-neighbours |h_p - h_q| (h in texel units), so the same
  number means the same trade-off at every level.

Units: SI inside; ``height`` of the result in texel-spacing units (docs/pipeline.md).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from twin.errors import RigTwinError

from .grid import TexelGrid

_INF = 1e12  # capacity of the no-fold edges and of the sink links (costs per column are < 2 * depths)


@dataclass
class HeightResult:
    """Output of ``reconstruct_height``."""
    height: np.ndarray          # (ny, nx) of the window, texel-spacing units above the sample plane
    window: tuple               # (row slice, column slice) of the grid that ``height`` covers
    levels: list                # per coarse-to-fine level: grid, depths, band, costs, timings (dict)
    views_used: list            # indices into the input views
    timings_s: dict             # cost, graph, total (seconds)
    method: str = "roy_1999"
    cost: np.ndarray | None = field(default=None, repr=False)  # final level's cost volume (depths, ny, nx)


# ---------------------------------------------------------------------------------------------
# helpers


def _grey(img) -> np.ndarray:
    a = np.asarray(img, np.float32)
    if a.ndim == 3:
        a = a.mean(axis=2, dtype=np.float32)
    if a.ndim != 2:
        raise RigTwinError(f"heightfield: images must be (H, W) or (H, W, 3), got shape {np.shape(img)}")
    return a


def _camera_centre(rvec, tvec) -> np.ndarray:
    import cv2

    R, _ = cv2.Rodrigues(np.asarray(rvec, float).reshape(3))
    return -R.T @ np.asarray(tvec, float).reshape(3)


def _project_remap(image, K, dist, rvec, tvec, points) -> np.ndarray:
    """Bilinear samples of ``image`` at the projections of world ``points`` (..., 3); NaN where
    the projection falls outside the image (private stand-in for pipeline/rectify.py)."""
    import cv2

    shape = points.shape[:-1]
    uv, _ = cv2.projectPoints(points.reshape(-1, 1, 3).astype(np.float64), np.asarray(rvec, float),
                              np.asarray(tvec, float), np.asarray(K, float), np.asarray(dist, float))
    uv = uv.reshape(shape + (2,)).astype(np.float32)
    h, w = image.shape
    out = cv2.remap(image, uv[..., 0], uv[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                    borderValue=np.nan)
    inside = (uv[..., 0] >= 0) & (uv[..., 0] <= w - 1) & (uv[..., 1] >= 0) & (uv[..., 1] <= h - 1)
    out[~inside] = np.nan
    return out


def _prefilter(image, K, factor: int):
    """Area-downsampled image and its K for a level whose texels cover ``factor`` pixels or more
    (pixel centres at integers: u' = (u + 0.5) / f - 0.5)."""
    import cv2

    if factor <= 1:
        return image, np.asarray(K, float)
    h, w = image.shape
    small = cv2.resize(image, (w // factor, h // factor), interpolation=cv2.INTER_AREA)
    Kf = np.array(K, float).copy()
    Kf[0, 0] /= factor
    Kf[1, 1] /= factor
    Kf[0, 2] = (Kf[0, 2] + 0.5) / factor - 0.5
    Kf[1, 2] = (Kf[1, 2] + 0.5) / factor - 0.5
    return small, Kf


def _shift(a, dy, dx):
    """a shifted so that out[r, c] = a[r + dy, c + dx], edges replicated."""
    ny, nx = a.shape
    r = np.clip(np.arange(ny) + dy, 0, ny - 1)
    c = np.clip(np.arange(nx) + dx, 0, nx - 1)
    return a[r][:, c]


def _normalised_patches(rect, radius, contrast_floor):
    """(P, ny, nx) patch vectors of one rectified view, each normalised to unit length (shrunk
    where the contrast is below the floor), zero where any sample is missing; and the validity."""
    offs = [(dy, dx) for dy in range(-radius, radius + 1) for dx in range(-radius, radius + 1)]
    P = len(offs)
    stack = np.stack([_shift(rect, dy, dx) for dy, dx in offs])
    valid = np.all(np.isfinite(stack), axis=0)
    stack = np.where(valid, stack, 0.0)
    mu = stack.mean(axis=0)
    dev = stack - mu
    var = (dev * dev).mean(axis=0)
    floor2 = (contrast_floor * np.abs(mu)) ** 2 + 1e-30
    vec = dev / np.sqrt(P * (var + floor2))
    vec[:, ~valid] = 0.0
    return vec.astype(np.float32), valid


def _level_grid(grid: TexelGrid, window, D: int) -> TexelGrid:
    """The window's texels grouped in D x D blocks (block centres; a partial last block kept)."""
    rs, cs = window
    ny = -(-(rs.stop - rs.start) // D)
    nx = -(-(cs.stop - cs.start) // D)
    d = grid.spacing
    return TexelGrid(grid.x0 + (cs.start + (D - 1) / 2) * d, grid.y0 + (rs.start + (D - 1) / 2) * d, D * d, nx, ny)


def _resample(h, D_from: int, D_to: int, shape_to):
    """Bilinear resampling of a level's (ny, nx) map (block size D_from texels) onto a finer
    level's grid (block size D_to), both anchored at the window's first texel."""
    from scipy.ndimage import map_coordinates

    ny, nx = shape_to
    # texel coordinate of a block centre: (j + 0.5) * D - 0.5
    r = ((np.arange(ny) + 0.5) * D_to - 0.5 + 0.5) / D_from - 0.5
    c = ((np.arange(nx) + 0.5) * D_to - 0.5 + 0.5) / D_from - 0.5
    rr, cc = np.meshgrid(r, c, indexing="ij")
    return map_coordinates(h, [rr, cc], order=1, mode="nearest")


def _select_views(cameras, min_elevation, max_views, max_elevation=math.pi / 2):
    """Views whose centre lies between ``min_elevation`` and ``max_elevation`` above the holder
    plane (seen from the origin); at most ``max_views`` of them by farthest-point sampling of the
    view directions, starting from the highest view."""
    dirs, idx = [], []
    for i, (_K, _d, rvec, tvec) in enumerate(cameras):
        C = _camera_centre(rvec, tvec)
        v = C / np.linalg.norm(C)
        if min_elevation <= math.asin(max(-1.0, min(1.0, v[2]))) <= max_elevation:
            dirs.append(v)
            idx.append(i)
    if max_views is None or len(idx) <= max_views:
        return idx
    dirs = np.array(dirs)
    chosen = [int(np.argmax(dirs[:, 2]))]
    dmin = np.full(len(idx), np.inf)
    while len(chosen) < max_views:
        dmin = np.minimum(dmin, np.arccos(np.clip(dirs @ dirs[chosen[-1]], -1, 1)))
        dmin[chosen] = -1
        chosen.append(int(np.argmax(dmin)))
    return [idx[i] for i in sorted(chosen)]


def cost_volume(images, cameras, level_grid: TexelGrid, base_m, offsets_m, *, patch_radius=1,
                contrast_floor=0.02, prefilter=True):
    """(depths, ny, nx) cost 1 - mean pairwise NCC of the views at the level grid's points
    ``(x, y, base + offset_k)``, and (ny, nx) the number of views that see each texel (at the
    middle depth). ``images`` are grey (H, W) float arrays, ``cameras`` (K, dist, rvec, tvec)."""
    xy = level_grid.points()[..., :2]
    ny, nx = level_grid.shape
    prepared = []
    for img, (K, dist, rvec, tvec) in zip(images, cameras):
        f = 1
        if prefilter:
            depth = np.linalg.norm(_camera_centre(rvec, tvec))
            f = int(level_grid.spacing * K[0][0] / depth)  # texel footprint in pixels, rounded down
        im, Kf = _prefilter(img, K, f)
        prepared.append((im, Kf, np.asarray(dist, float), rvec, tvec))
    cost = np.ones((len(offsets_m), ny, nx), np.float32)
    n_seen = np.zeros((ny, nx), np.int32)
    for k, off in enumerate(offsets_m):
        pts = np.concatenate([xy, (base_m + off)[..., None]], -1)
        S = None
        sq = np.zeros((ny, nx), np.float32)
        n = np.zeros((ny, nx), np.int32)
        for im, Kf, dist, rvec, tvec in prepared:
            rect = _project_remap(im, Kf, dist, rvec, tvec, pts)
            vec, valid = _normalised_patches(rect, patch_radius, contrast_floor)
            S = vec if S is None else S + vec
            sq += (vec * vec).sum(axis=0)
            n += valid
        pairs = n * (n - 1) / 2.0
        with np.errstate(invalid="ignore", divide="ignore"):
            ncc = np.where(pairs > 0, (((S * S).sum(axis=0) - sq) / 2.0) / np.maximum(pairs, 1), 0.0)
        cost[k] = 1.0 - ncc
        if k == len(offsets_m) // 2:
            n_seen = n
    return cost, n_seen


def min_cut_labels(cost, lateral_weight):
    """Roy's graph on a (depths, ny, nx) cost volume: label k of each column = index of the
    depth where the source-to-sink cut crosses the column (the cut edge is the one entering
    voxel k from above, capacity cost[k]); ``lateral_weight`` on the 4-neighbour edges of
    equal depth index. Returns (labels (ny, nx), flow)."""
    import maxflow

    nz, ny, nx = cost.shape
    g = maxflow.GraphFloat()
    ids = g.add_grid_nodes((nz, ny, nx))
    # source -> top voxel carries the top voxel's cost; the bottom voxel hangs from the sink
    src = np.zeros((nz, ny, nx))
    snk = np.zeros((nz, ny, nx))
    src[0] = cost[0]
    snk[-1] = _INF
    g.add_grid_tedges(ids, src, snk)
    # voxel k-1 -> voxel k (downward) carries cost[k]; upward infinite: one cut per column
    if nz > 1:
        g.add_edges(ids[:-1].ravel(), ids[1:].ravel(), cost[1:].astype(np.float64).ravel(),
                    np.full((nz - 1) * ny * nx, _INF))
    if lateral_weight > 0:
        st = np.zeros((3, 3, 3))
        st[1, 1, 2] = st[1, 2, 1] = 1.0
        g.add_grid_edges(ids, weights=float(lateral_weight), structure=st, symmetric=True)
    flow = g.maxflow()
    sink_side = g.get_grid_segments(ids)
    labels = (~sink_side).sum(axis=0)
    return labels.astype(np.int64), float(flow)


def _subdepth(cost, labels):
    """Parabolic refinement of the labels on the data cost (fraction of a step in [-0.5, 0.5])."""
    nz = cost.shape[0]
    k = np.clip(labels, 1, nz - 2)
    c0 = np.take_along_axis(cost, (k - 1)[None], 0)[0]
    c1 = np.take_along_axis(cost, k[None], 0)[0]
    c2 = np.take_along_axis(cost, (k + 1)[None], 0)[0]
    curv = c0 - 2 * c1 + c2
    with np.errstate(invalid="ignore", divide="ignore"):
        d = np.where(curv > 1e-6, 0.5 * (c0 - c2) / curv, 0.0)
    d = np.clip(d, -0.5, 0.5)
    d[(labels <= 0) | (labels >= nz - 1)] = 0.0
    return labels + d  # labels at the ends of the band are kept as they are


# ---------------------------------------------------------------------------------------------
# methods


def roy_1999(images, cameras, grid: TexelGrid, *, z_range_m, n_levels, smoothness, coarse_to_fine, window,
             n_depths=17, band_shrink=0.5, patch_radius=1, contrast_floor=0.02, prior_weight=1e-3,
             min_elevation_rad=0.0, max_elevation_rad=math.pi / 2, max_views=None, subdepth=True, keep_cost=False):
    """Roy's max-flow stereo ([Roy99], thesis 3.2.3) on the texel grid, coarse to fine."""
    t_start = time.perf_counter()
    L = n_levels if coarse_to_fine else 1
    lam = list(smoothness) if np.ndim(smoothness) else [float(smoothness)] * L
    if len(lam) != L:
        raise RigTwinError(f"heightfield: smoothness has {len(lam)} values for {L} levels")
    zmin, zmax = (float(v) for v in z_range_m)
    if not zmax > zmin:
        raise RigTwinError(f"heightfield: z_range_m must be increasing, got {z_range_m}")
    n_depths = int(n_depths) | 1  # odd: the previous level's answer is one of the candidates
    if n_depths < 3:
        raise RigTwinError(f"heightfield: n_depths must be >= 3, got {n_depths}")
    views = _select_views(cameras, min_elevation_rad, max_views, max_elevation_rad)
    if len(views) < 2:
        raise RigTwinError(f"heightfield: {len(views)} view(s) between min_elevation_rad={min_elevation_rad:.3f} and "
                           f"max_elevation_rad={max_elevation_rad:.3f}; stereo needs at least 2")
    imgs = [_grey(images[i]) for i in views]
    cams = [tuple(np.asarray(a, float) for a in cameras[i]) for i in views]
    half = (zmax - zmin) / 2
    centre = (zmax + zmin) / 2
    levels, t_cost, t_graph = [], 0.0, 0.0
    h_m, D_prev, cost = None, None, None
    for lev in range(L):
        D = 2 ** (L - 1 - lev)
        lg = _level_grid(grid, window, D)
        if h_m is None:
            base = np.full(lg.shape, centre)
            prior_centre = np.zeros(lg.shape) - centre  # tie-break towards the sample plane z = 0
        else:
            base = _resample(h_m, D_prev, D, lg.shape)
            prior_centre = np.zeros(lg.shape)
        band = half * band_shrink ** lev
        offsets = np.linspace(-band, band, n_depths)
        step = offsets[1] - offsets[0]
        t0 = time.perf_counter()
        cost, n_seen = cost_volume(imgs, cams, lg, base, offsets, patch_radius=patch_radius,
                                   contrast_floor=contrast_floor)
        t1 = time.perf_counter()
        data = cost + prior_weight * np.abs(offsets[:, None, None] - prior_centre[None]) / max(band, 1e-12)
        labels, flow = min_cut_labels(data, lam[lev] * step / grid.spacing)
        t2 = time.perf_counter()
        lab = _subdepth(cost, labels) if (subdepth and lev == L - 1) else labels.astype(float)
        h_m = base + np.interp(lab, np.arange(n_depths), offsets)
        t_cost += t1 - t0
        t_graph += t2 - t1
        chosen = np.take_along_axis(cost, labels[None], 0)[0]
        levels.append({
            "decimation": D, "shape": list(lg.shape), "n_depths": int(n_depths),
            "band_m": [float(-band), float(band)], "step_texel": float(step / grid.spacing),
            "smoothness": float(lam[lev]), "flow": flow,
            "cost_min_mean": float(cost.min(axis=0).mean()), "cost_chosen_mean": float(chosen.mean()),
            "cost_spread_mean": float((cost.max(axis=0) - cost.min(axis=0)).mean()),
            "labels_at_band_edge": float(np.mean((labels == 0) | (labels == n_depths - 1))),
            "views_seen_min": int(n_seen.min()), "frac_under_2_views": float(np.mean(n_seen < 2)),
            "cost_s": t1 - t0, "graph_s": t2 - t1})
        D_prev = D
    # the finest level has D = 1: one value per texel of the window
    height = (h_m / grid.spacing).astype(np.float32)
    return HeightResult(height=height, window=window, levels=levels, views_used=views,
                        timings_s={"cost": t_cost, "graph": t_graph, "total": time.perf_counter() - t_start},
                        cost=cost if keep_cost else None)


HEIGHT_METHODS = {"roy_1999": roy_1999}


def _window(grid: TexelGrid, window):
    if window is None:
        return slice(0, grid.ny), slice(0, grid.nx)
    if isinstance(window, (int, np.integer)):
        if not 0 <= window < len(grid.windows):
            raise RigTwinError(f"heightfield: window={window} but the grid has {len(grid.windows)} sample windows")
        return grid.sample_window(int(window))
    try:
        rs, cs = window
        rs, cs = slice(*rs.indices(grid.ny)[:2]), slice(*cs.indices(grid.nx)[:2])
    except (TypeError, ValueError, AttributeError):
        raise RigTwinError(f"heightfield: window must be None, a sample index or (row slice, column slice), "
                           f"got {window!r}") from None
    if rs.stop <= rs.start or cs.stop <= cs.start:
        raise RigTwinError(f"heightfield: empty window {window!r}")
    return rs, cs


def reconstruct_height(images, cameras, grid: TexelGrid, z_range_m=(-1e-3, 1e-3), n_levels=3, method="roy_1999",
                       smoothness=0.05, coarse_to_fine=True, window=None, **options) -> HeightResult:
    """Heightfield (texel-spacing units) of the texel grid, or of one window of it, from views
    under the diffuse modeling light.

    images: per view a float (H, W) or (H, W, 3) linear camera image (demosaiced).
    cameras: per view (K, dist, rvec, tvec), OpenCV camera-from-world, K in pixels of that image.
    grid: the texel grid (pipeline/grid.py). z_range_m: heights searched at the first level (m).
    n_levels: coarse-to-fine levels (level l decimates the grid by 2**(n_levels-1-l), its z band
    is ``band_shrink**l`` of the range, centred on the previous answer). smoothness: a number or
    one per level, cost units per texel of height difference between 4-neighbours.
    window: None (whole grid), a sample index, or (row slice, column slice).
    options (method roy_1999): n_depths (17, made odd), band_shrink (0.5), patch_radius (1: 3x3),
    contrast_floor (0.02), prior_weight (1e-3), min_elevation_rad (0), max_elevation_rad (pi/2),
    max_views (None: all),
    subdepth (True), keep_cost (False)."""
    if method not in HEIGHT_METHODS:
        raise RigTwinError(f"heightfield: unknown method {method!r}; known: {sorted(HEIGHT_METHODS)}")
    if len(images) != len(cameras):
        raise RigTwinError(f"heightfield: {len(images)} images but {len(cameras)} cameras")
    if int(n_levels) < 1:
        raise RigTwinError(f"heightfield: n_levels must be >= 1, got {n_levels}")
    return HEIGHT_METHODS[method](images, cameras, grid, z_range_m=z_range_m, n_levels=int(n_levels),
                                  smoothness=smoothness, coarse_to_fine=coarse_to_fine,
                                  window=_window(grid, window), **options)
