"""Heights from the BTF's own shading: photometric-stereo normals fused with the stereo heights.

The multi-view stereo (pipeline.heightfield) sees the samples under the diffuse modeling light
only. Every configuration of the capture adds a rectified texture under one known LED direction:
for a near-diffuse texel its reflectance (f cos theta_l, the textures' unit) is
``I_k = b . l_k`` with ``b = (albedo / pi) n``, the classic photometric stereo ([Woo80]:
R. J. Woodham, "Photometric method for determining surface orientation from multiple images",
Optical Engineering 19(1), 1980): three or more lights give ``b`` by least squares.

Robust to gloss and shadows (``woodham_1980_robust``, each rule a parameter):

* observations whose half vector lies within ``specular_cone_deg`` of the sample's macro normal
  (z) are left out: the mirror direction of a glossy sample, where the highlight dominates;
* lights below ``min_light_elevation_deg`` are left out (attached and cast shadows, which clip
  the linear model);
* views below ``min_view_elevation_deg`` are left out: their textures are registered through the
  stereo heights, whose error is magnified by 1 / tan(elevation), so their texels are not the
  texel the normal belongs to;
* after a first fit, observations whose residual exceeds ``trim_sigma`` robust standard
  deviations (MAD over the texel's observations, floored at ``trim_floor`` of the texel's mean)
  are dropped and the fit is repeated (highlights off the mirror cone, shadows, interreflection
  peaks);
* the more a window's fit still leaves of its kept observations (its residual r: median over its
  texels of the RMS residual over the texel's mean), the less its normals weigh: no trimming makes
  a glossy sample's sheen Lambertian, and its normals would add a wrong relief. The window's
  heights are ``h_stereo + w(r) (h_fused - h_stereo)`` with ``w`` (``normal_weight``) 1 up to
  ``max_residual_rel / residual_band_factor``, 0 from ``max_residual_rel * residual_band_factor``
  and a smoothstep in log r between (1/2 at ``max_residual_rel``), so that a window's heights
  change continuously and monotonically with its residual, not by a jump at one value (issue 38;
  the figures of the band at PS_DEFAULTS). ``residual_band_factor = 1`` is the former hard gate.

The textures are blurred (lens, pixel, demosaicing, the rectification's resampling), so the normals
are those of a smoothed surface: slopes across the default corduroy's wales came out at 0.68 of
the truth's. When the process stage gives the camera (``refine_btf_height(blur=...)``), the slopes
are deconvolved by the used textures' mean blur, modelled from the rig's description
(pipeline.blur: a Wiener filter whose gain stays under ``deblur_max_gain``).

The normals are integrated and fused with the stereo heights by least squares
(``fuse_nehab_2005``; [Neh05]: D. Nehab, S. Rusinkiewicz, J. Davis, R. Ramamoorthi, "Efficiently
combining positions and normals for precise 3D geometry", SIGGRAPH 2005: positions give the low
frequencies, normals the detail): minimise over the window's heights h

    sum_edges w_g (dh - g)^2 + lambda sum_texels (h - h_stereo)^2

with g the normals' slope on each 4-neighbour edge (texel units) and w_g = 1 where both texels
have a confident normal (0 elsewhere: only the stereo term and a weak smoothness hold them).
A sparse symmetric system per window (scipy.sparse, SuperLU).

Units: heights and slopes in texel spacings; light and view directions unit vectors in the world
frame (z up, pointing away from the sample). Reads only the BTF's textures and its manifest
(directions from the joints and the estimated poses): never the twin's truth.
"""
from __future__ import annotations

import math

import numpy as np

from pipeline.blur import deblur_gaussian, texel_blur_cov
from pipeline.btf_io import read_exr, texture_path
from pipeline.illumination import texel_light_directions
from twin.errors import RigTwinError
from twin.planner.sampling import farthest_point_order

PS_DEFAULTS = {
    "specular_cone_deg": 20.0,       # half vector within this of z: mirror direction, left out
    "min_light_elevation_deg": 20.0,  # lower lights: shadows
    "min_view_elevation_deg": 40.0,   # lower views: misregistered through the stereo heights
    "trim_sigma": 2.5,               # residual trimming, robust standard deviations
    "trim_floor": 0.02,              # of the texel's mean observation: noise-free texels keep their data
    "min_observations": 4,           # fewer: no normal (3 unknowns, one spare to reject)
    "min_nz": 0.35,                  # normals steeper than ~70 deg: not trusted
    # the normals' weight in a window falls with what its Lambertian fit leaves of its kept
    # observations (median over the texels of RMS residual / mean; module docstring): 1 up to
    # max_residual_rel / residual_band_factor, 0 from max_residual_rel * residual_band_factor, a
    # smoothstep in log residual between, 1/2 at max_residual_rel. Measured on the default scene
    # (docs/experiments/grazing_geometry.md), 5 configurations each (q4 and q4b at 1/4, h2 at 1/2):
    # cotton 0.004-0.005, leather 0.028-0.034, corduroy 0.045-0.047 (refined: 0.47 -> 0.26-0.31
    # texel RMS), shantung 0.077-0.103, whose refined heights were worse than the plane (q4: 0.175
    # against 0.130 texel RMS); 60 configurations: corduroy 0.048, refined. The band spans the
    # corduroy's highest of the 5-configuration sessions (0.047, full weight) to the shantung's
    # lowest (0.077, none), its centre their geometric mean (the former hard gate). Assumed: the
    # gloss that made the shantung's normals wrong at 0.103 does so at 0.077 (q4b: not measured
    # refined), and a window in between is as likely either way (hence half weight at the centre).
    # Not fitted on held-out sessions (issue 38, item 2): fibonacci 8 x 8's corduroy left 0.061,
    # weight 0.45 (it was "stereo kept"); the 60-configuration corduroy (0.048) weighs 0.993
    "max_residual_rel": 0.060,
    "residual_band_factor": 1.28,    # sqrt(0.077 / 0.047); 1: the former hard gate at max_residual_rel
    # the slopes are deblurred by the textures' blur (pipeline.blur: lens, pixel, demosaicing,
    # rectification, through each texture's texel Jacobian) when the process stage gives it, the
    # gain of no frequency over this (the noise bound; docs/experiments/grazing_geometry.md)
    "deblur_max_gain": 4.0,
    # the light directions of the configurations passing the rules must span three dimensions: the
    # smallest singular value of their unit vectors (light_spread) at least this. 1 / it is the
    # normals' noise gain per unit of observation noise; 0.25 caps it at the 4 that deblur_max_gain
    # allows the slopes (an assumption: the same bound on noise gain, not a measured one). Seen on
    # the held-out geometry sessions (docs/experiments/geometry_holdout.md): fibonacci 6 x 6 passes 4
    # configurations under only 2 lights (0.000: no texel was confident), fibonacci 8 x 8's 8 give
    # 0.996, a random 20 of the thesis plan 0.513, a random 30 0.681
    "min_light_spread": 0.25,
    # a window whose relief the stereo did not keep (its plane) is refined only where its texels'
    # fits keep this many observations (median): with 4, a Lambertian fit of 3 unknowns has one
    # spare, its residual keeps a quarter of a gloss's misfit energy (half its RMS: the misfit
    # in 1 of 4 dimensions) and the gate cannot fire. Seen on the held-out geometry sessions
    # (docs/experiments/geometry_holdout.md): a random 20 of the thesis plan passes 4, the glossy
    # shantung's residual 0.042 gave it full weight and 0.233 texel RMS against its plane's 0.131;
    # with 5 (q4, q4b) its residual was 0.077-0.103, with 8 and 12 0.107 and 0.080: gated out. A
    # kept relief is refined with 4 (its stereo heights hold the normals' gloss to the grooves)
    "min_observations_shallow": 5,
}


def _elev(d) -> float:
    return math.degrees(math.asin(max(-1.0, min(1.0, float(d[2])))))


def select_observations(light_dirs, view_dirs, opts) -> np.ndarray:
    """Indices of the configurations usable for photometric stereo (module docstring rules)."""
    keep = []
    for k, (l, v) in enumerate(zip(light_dirs, view_dirs)):
        l, v = np.asarray(l, float), np.asarray(v, float)
        h = l + v
        h /= np.linalg.norm(h)
        if _elev(l) < opts["min_light_elevation_deg"] or _elev(v) < opts["min_view_elevation_deg"]:
            continue
        if math.degrees(math.acos(min(1.0, h[2]))) < opts["specular_cone_deg"]:
            continue
        keep.append(k)
    return np.asarray(keep, int)


def light_spread(light_dirs) -> float:
    """The smallest singular value of the unit light directions (N, 3): 0 when they span fewer
    than three dimensions (fewer than 3 lights, or all in one plane through the origin)."""
    L = np.asarray(light_dirs, float).reshape(-1, 3)
    if len(L) < 3:
        return 0.0
    L = L / np.linalg.norm(L, axis=1, keepdims=True)
    return float(np.linalg.svd(L, compute_uv=False)[-1])


def _solve(I, W, L):
    """Per texel weighted least squares b: I (N, P), W (N, P) 0/1, L (N, 3) (or (N, P, 3), each
    texel's own directions) -> (P, 3), ok (P,)."""
    if L.ndim == 3:
        A = np.einsum("np,npi,npj->pij", W, L, L)
        c = np.einsum("np,np,npi->pi", W, I, L)
    else:
        A = np.einsum("np,ni,nj->pij", W, L, L)
        c = np.einsum("np,np,ni->pi", W, I, L)
    det = np.linalg.det(A)
    ok = (W.sum(0) >= 3) & (np.abs(det) > 1e-6)
    b = np.zeros((I.shape[1], 3))
    if ok.any():
        b[ok] = np.linalg.solve(A[ok], c[ok][..., None])[..., 0]
    return b, ok


def _shade(L, b):
    """The model's observations L . b: (N, P) for L (N, 3) or (N, P, 3) and b (P, 3)."""
    return np.einsum("npi,pi->np", L, b) if L.ndim == 3 else L @ b.T


# texels per block when each texel has its own light directions (N x block x 3 floats at a time)
_TEXEL_BLOCK = 8192


def woodham_1980_robust(textures, light_dirs, view_dirs, texel_light_dirs=None, **options):
    """Normals (ny, nx, 3), albedo-scaled length |b| = albedo / pi (ny, nx), the number of
    observations kept (ny, nx) and a confidence mask, from rectified textures (N, ny, nx[, 3])
    under ``light_dirs`` (N, 3) seen from ``view_dirs`` (N, 3). ``texel_light_dirs`` (N, ny, nx,
    3): each texel's own direction to the light (``refine_btf_height`` with a rig:
    pipeline.illumination.texel_light_directions); the fit then uses them, the observation rules
    still the binned ``light_dirs``."""
    opts = dict(PS_DEFAULTS, **options)
    unknown = set(opts) - set(PS_DEFAULTS)
    if unknown:
        raise RigTwinError(f"photometric stereo: unknown options {sorted(unknown)}")
    T = np.asarray(textures, np.float64)
    if T.ndim == 4:
        T = T.mean(axis=-1)
    if T.ndim != 3 or len(T) != len(light_dirs) or len(T) != len(view_dirs):
        raise RigTwinError(f"photometric stereo: textures must be (N, ny, nx[, 3]) with N light and view directions, "
                           f"got {np.shape(textures)}, {len(light_dirs)} lights, {len(view_dirs)} views")
    sel = select_observations(light_dirs, view_dirs, opts)
    ny, nx = T.shape[1:]
    if sel.size < opts["min_observations"]:
        return {"normal": np.full((ny, nx, 3), np.nan), "rho_pi": np.full((ny, nx), np.nan),
                "n_used": np.zeros((ny, nx), int), "ok": np.zeros((ny, nx), bool), "configurations": sel.tolist(),
                "reason": f"{sel.size} configurations pass the photometric-stereo rules (view >= "
                          f"{opts['min_view_elevation_deg']:g} deg, light >= {opts['min_light_elevation_deg']:g} deg, "
                          f"outside the {opts['specular_cone_deg']:g} deg mirror cone), need "
                          f"{opts['min_observations']}"}
    if texel_light_dirs is None:
        L = np.asarray(light_dirs, float)[sel]
        L = L / np.linalg.norm(L, axis=1, keepdims=True)
    else:
        Lt = np.asarray(texel_light_dirs)
        if Lt.shape != (len(T), ny, nx, 3):
            raise RigTwinError(f"photometric stereo: texel_light_dirs must be {(len(T), ny, nx, 3)}, got {Lt.shape}")
        L = Lt[sel].reshape(len(sel), ny * nx, 3)
    I = T[sel].reshape(len(sel), -1)
    W = np.isfinite(I).astype(np.float64)
    I = np.where(W > 0, I, 0.0)
    b, ok, r = np.zeros((ny * nx, 3)), np.zeros(ny * nx, bool), np.zeros_like(I)
    blocks = [slice(None)] if L.ndim == 2 else [slice(i, i + _TEXEL_BLOCK) for i in range(0, ny * nx, _TEXEL_BLOCK)]
    for blk in blocks:  # every step is per texel: blocks only bound the memory of per-texel directions
        Lb = L if L.ndim == 2 else L[:, blk].astype(np.float64)
        if Lb.ndim == 3:
            Lb = Lb / np.linalg.norm(Lb, axis=2, keepdims=True)
        Ib, Wb = I[:, blk], W[:, blk]
        bb, okb = _solve(Ib, Wb, Lb)
        for _ in range(2):  # trim and refit
            rb = Ib - _shade(Lb, bb)
            med = _masked_median_abs(rb, Wb)
            mean = (Ib * Wb).sum(0) / np.maximum(Wb.sum(0), 1)
            scale = np.maximum(1.4826 * med, opts["trim_floor"] * np.abs(mean))
            Wb = Wb * (np.abs(rb) <= opts["trim_sigma"] * scale + 1e-12)
            bb, okb = _solve(Ib, Wb, Lb)
        b[blk], ok[blk], W[:, blk] = bb, okb, Wb
        r[:, blk] = (Ib - _shade(Lb, bb)) * Wb  # what the Lambertian fit leaves of the observations it kept
    n_used = W.sum(0).astype(int)
    mean = (I * W).sum(0) / np.maximum(W.sum(0), 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        resid = np.sqrt((r * r).sum(0) / np.maximum(W.sum(0), 1)) / np.abs(mean)
    rho = np.linalg.norm(b, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        n = b / rho[:, None]
    ok = ok & (n_used >= opts["min_observations"] - 1) & (rho > 0) & (n[:, 2] >= opts["min_nz"])
    n[~ok] = np.nan
    resid[~ok] = np.nan
    return {"normal": n.reshape(ny, nx, 3), "rho_pi": rho.reshape(ny, nx), "n_used": n_used.reshape(ny, nx),
            "ok": ok.reshape(ny, nx), "residual_rel": resid.reshape(ny, nx), "configurations": sel.tolist(),
            "reason": None}


def normal_weight(residual_rel, max_residual_rel=PS_DEFAULTS["max_residual_rel"],
                  residual_band_factor=PS_DEFAULTS["residual_band_factor"]) -> float:
    """The normals' weight (0 to 1) in a window whose Lambertian fit leaves ``residual_rel`` of its
    kept observations (module docstring): 1 up to m / f, 0 from m * f (m = ``max_residual_rel``,
    f = ``residual_band_factor``), ``1 - smoothstep(t)`` with t = log(r f / m) / log(f^2) between.
    Continuous, non-increasing, its slope at most 1.5 / (r log(f^2)) per unit residual. f = 1:
    the hard gate (1 up to m, 0 above)."""
    r, m, f = float(residual_rel), float(max_residual_rel), float(residual_band_factor)
    if not (m > 0 and f >= 1):
        raise RigTwinError(f"photometric stereo: max_residual_rel must be > 0 and residual_band_factor >= 1, "
                           f"got {m}, {f}")
    if not r > 0 or r <= m / f:
        return 1.0
    if r >= m * f:
        return 0.0
    t = math.log(r * f / m) / math.log(f * f)
    return float(1.0 - t * t * (3.0 - 2.0 * t))


def _masked_median_abs(r, W):
    """Per column median of |r| over the rows where W > 0 (NaN-free: empty columns give 0)."""
    a = np.where(W > 0, np.abs(r), np.nan)
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            m = np.nanmedian(a, axis=0)
    return np.nan_to_num(m, nan=0.0)


def slopes_from_normals(normal):
    """(dh/dcol, dh/drow) in texel units of a heightfield with these normals (grid x along
    columns, y along rows, z up): -n_x / n_z, -n_y / n_z."""
    n = np.asarray(normal, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        return -n[..., 0] / n[..., 2], -n[..., 1] / n[..., 2]


def fuse_nehab_2005(h_stereo, p, q, ok, lam=0.05, smooth=1e-3):
    """Heights (texel units) of one window minimising the module docstring's energy: edge slopes
    from p = dh/dcol, q = dh/drow (averaged over the edge's two texels), weight 1 on edges whose
    two texels are ``ok``, ``smooth`` on the others; ``lam`` ties each texel to ``h_stereo``."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import spsolve

    h_stereo = np.asarray(h_stereo, float)
    ny, nx = h_stereo.shape
    if lam <= 0:
        raise RigTwinError(f"fuse_nehab_2005: lam must be > 0 (the stereo fixes the absolute height), got {lam}")
    idx = np.arange(ny * nx).reshape(ny, nx)
    rows, cols, vals, rhs, wts = [], [], [], [], []
    for a, b, g, okk in ((idx[:, :-1], idx[:, 1:], 0.5 * (p[:, :-1] + p[:, 1:]), ok[:, :-1] & ok[:, 1:]),
                         (idx[:-1, :], idx[1:, :], 0.5 * (q[:-1, :] + q[1:, :]), ok[:-1, :] & ok[1:, :])):
        w = np.where(okk & np.isfinite(g), 1.0, smooth).ravel()
        gg = np.where(okk & np.isfinite(g), g, 0.0).ravel()
        rows.append(a.ravel())
        cols.append(b.ravel())
        wts.append(w)
        rhs.append(gg)
    a = np.concatenate(rows)
    b = np.concatenate(cols)
    w = np.concatenate(wts)
    g = np.concatenate(rhs)
    n = ny * nx
    # normal equations of sum w (h_b - h_a - g)^2 + lam sum (h - hs)^2
    diag = np.bincount(a, w, n) + np.bincount(b, w, n) + lam
    M = sp.coo_matrix((np.concatenate([-w, -w]), (np.concatenate([a, b]), np.concatenate([b, a]))), shape=(n, n)).tocsc()
    M = M + sp.diags(diag, format="csc")
    r = lam * h_stereo.ravel() - np.bincount(a, w * g, n) + np.bincount(b, w * g, n)
    return spsolve(M, r).reshape(ny, nx)


MAX_OBSERVATIONS = 200  # refine_btf_height's default: the configurations its fit takes at most


def refinement_observations(light_dirs, view_dirs, opts, max_observations=MAX_OBSERVATIONS) -> np.ndarray:
    """The indices the photometric refinement fits: those passing ``select_observations``, at most
    ``max_observations`` of them spread over the light directions by farthest-point sampling."""
    sel = select_observations(light_dirs, view_dirs, opts)
    if sel.size > max_observations:
        L = np.array([light_dirs[k] for k in sel], float)
        sel = np.sort(sel[np.asarray(farthest_point_order(L, max_observations, 0))])
    return sel


def refine_btf_height(btf_dir, manifest, height, grid, *, lam=0.05, max_observations=MAX_OBSERVATIONS, blur=None,
                      rig=None, relief_kept=None, **options):
    """Heights of every sample window of ``grid`` refined by the BTF's own textures: robust
    photometric stereo (``woodham_1980_robust``) on the configurations that pass its rules (at
    most ``max_observations``, spread over the light directions by farthest-point sampling: grey
    float32 textures, 1 MB each at 512^2 texels), fused with ``height`` (``fuse_nehab_2005``).
    ``blur``: None, or {"var_px": the images' blur (pipeline.blur.image_blur_var_px), "K", "dist":
    the calibrated camera}: the normals' slopes are then deblurred by the mean of the used textures'
    blur at the window's centre (``pipeline.blur.texel_blur_cov`` from each record's pose) before
    the fusion, no frequency gaining over ``deblur_max_gain``. ``rig``: the rig description; each
    texel is then fitted with its own light directions from the records' commanded joints
    (pipeline.illumination.texel_light_directions at the texel's stereo height), not the binned
    ones (which differ by up to the rays' spread over the holder, 4.8 deg at 757 mm).
    ``relief_kept``: None, or per window whether the stereo kept its relief (the stereo's own
    selection, pipeline.heightfield); a window whose relief was kept is fused at full weight
    whatever its residual: the residual's weight guards a sample whose relief the normals alone
    would make (the glossy shantung, which the stereo gives the plane, made worse by them), and a
    kept relief's grooves raise the residual by their shadows while the normals still carry them.
    On the held-out geometry sessions (docs/experiments/geometry_holdout.md) the corduroy at full
    weight against its residual's weight: fibonacci 8x8 at 1/4 0.267 against 0.337 texel RMS
    (weight 0.58), a random 30 of the thesis plan at 1/8 0.453 against 0.529 (0.62), from the
    same stereo heights.
    Returns (refined height (ny, nx) float32, record for the manifest: per window the
    configurations used, the confident fraction, the residual, the normals' weight
    ``normal_weight`` (1: the fused heights, 0: the stereo's, between: that blend of the two), the
    blur divided out and the reason when a window kept its stereo heights)."""
    opts = dict(PS_DEFAULTS, **options)
    n_windows = len(grid.windows) or 1
    kept = list(relief_kept) if relief_kept is not None else [None] * n_windows
    if len(kept) != n_windows:
        raise RigTwinError(f"photometric refinement: relief_kept has {len(kept)} entries for {n_windows} windows")
    recs = [r for r in manifest["configurations"] if r.get("name")]
    L = [np.asarray(r["light_dir"], float) for r in recs]
    V = [np.asarray(r["view_dir"], float) for r in recs]
    sel = refinement_observations(L, V, opts, max_observations) if recs else np.zeros(0, int)
    out = np.array(height, np.float32, copy=True)
    r_mid, r_f = opts["max_residual_rel"], opts["residual_band_factor"]
    info = {"method": "woodham_1980_robust + fuse_nehab_2005", "lambda": lam, "options": opts,
            "normal_weight_rule": (f"1 up to a residual of {r_mid / r_f:.2%}, 0 from {r_mid * r_f:.2%}, smoothstep "
                                   f"in log residual between (pipeline.photometric.normal_weight); 1 where the stereo "
                                   f"kept the relief"),
            "configurations": [int(recs[k]["id"]) for k in sel], "windows": []}
    if sel.size < opts["min_observations"]:
        info["reason"] = (f"{sel.size} of {len(recs)} configurations pass the photometric-stereo rules (view >= "
                          f"{opts['min_view_elevation_deg']:g} deg, light >= {opts['min_light_elevation_deg']:g} deg, "
                          f"half vector outside {opts['specular_cone_deg']:g} deg of the zenith), need "
                          f"{opts['min_observations']}: the stereo heights are kept")
        return out, info
    spread = light_spread([L[k] for k in sel])
    info["light_spread"] = spread
    if spread < opts["min_light_spread"]:
        info["reason"] = (f"the lights of the {sel.size} configurations passing the photometric-stereo rules span "
                          f"{'fewer than three dimensions' if spread < 1e-6 else 'three dimensions poorly'} "
                          f"(smallest singular value {spread:.3f}, need {opts['min_light_spread']:g}): the stereo "
                          f"heights are kept")
        return out, info
    windows = [grid.sample_window(i) for i in range(len(grid.windows))] or [(slice(0, grid.ny), slice(0, grid.nx))]
    stacks = [np.empty((sel.size,) + (w[0].stop - w[0].start, w[1].stop - w[1].start), np.float32) for w in windows]
    for j, k in enumerate(sel):
        tex = read_exr(texture_path(btf_dir, recs[k]))
        g = tex.mean(axis=-1) if tex.ndim == 3 else tex
        for st, w in zip(stacks, windows):
            st[j] = g[w]
    Ls, Vs = [L[k] for k in sel], [V[k] for k in sel]
    if rig is not None and not all("joints" in recs[k] for k in sel):
        rig = None  # a manifest without the commanded joints: the binned directions
    pts = grid.points(height) if rig is not None else None
    for st, w, kept_w in zip(stacks, windows, kept):
        tl = None
        if rig is not None:
            tl = np.stack([texel_light_directions(pts[w], recs[k]["joints"], rig) for k in sel]).astype(np.float32)
        ps = woodham_1980_robust(st, Ls, Vs, texel_light_dirs=tl, **options)
        rec = {"window": [w[0].start, w[0].stop, w[1].start, w[1].stop], "confident_fraction": float(ps["ok"].mean())}
        resid = float(np.nanmedian(ps["residual_rel"])) if ps["ok"].any() else None
        if resid is not None:
            rec["residual_rel_median"] = resid
        if ps["reason"] or ps["ok"].mean() < 0.5:
            rec["normal_weight"] = 0.0
            rec["reason"] = ps["reason"] or f"normals confident on {ps['ok'].mean():.0%} of the texels: stereo kept"
            info["windows"].append(rec)
            continue
        n_kept = float(np.median(ps["n_used"][ps["ok"]]))
        rec["observations_median"] = n_kept
        if not kept_w and n_kept < opts["min_observations_shallow"]:
            rec["normal_weight"] = 0.0
            rec["reason"] = (f"the stereo gave this sample the plane, and its fits keep {n_kept:g} observations (median), "
                             f"under the {opts['min_observations_shallow']} whose residual could show a gloss: plane kept")
            info["windows"].append(rec)
            continue
        wgt = 1.0 if kept_w else normal_weight(resid, r_mid, r_f)
        rec["normal_weight"] = wgt
        if kept_w:
            rec["weight_rule"] = "the stereo kept this sample's relief: full weight"
        if wgt == 0.0:
            rec["reason"] = (f"the Lambertian fit leaves {resid:.1%} of the observations (median over the texels), "
                             f"normal weight 0 from {r_mid * r_f:.1%}: the normals carry the sample's gloss, stereo kept")
        else:
            p, q = slopes_from_normals(ps["normal"])
            if blur is not None:
                p, q, rec["deblur_cov_texel2"] = deblur_slopes(p, q, ps["ok"], [recs[k] for k in sel], blur, grid, w,
                                                                opts["deblur_max_gain"])
            hs = out[w].astype(float)
            fused = fuse_nehab_2005(hs, p, q, ps["ok"], lam=lam)
            out[w] = (fused if wgt == 1.0 else hs + wgt * (fused - hs)).astype(np.float32)
        info["windows"].append(rec)
    return out, info


def deblur_slopes(p, q, ok, recs, blur, grid, w, max_gain):
    """The slopes (p, q) of window ``w`` (row and column slices of ``grid``) with the mean blur of
    the textures of ``recs`` (manifest records with their poses) at the window's centre divided out
    (pipeline.blur; ``blur`` as refine_btf_height takes it); texels without a confident normal
    (``ok`` False) enter as slope 0 and stay unweighted in the fusion. Returns (p, q, the
    covariance as a nested list)."""
    row, col = (w[0].start + w[0].stop - 1) / 2, (w[1].start + w[1].stop - 1) / 2
    cov = np.mean([texel_blur_cov(blur["var_px"], blur["K"], blur["dist"], r["pose"]["rvec"], r["pose"]["tvec"],
                                  grid, row, col) for r in recs], axis=0)
    good = ok & np.isfinite(p) & np.isfinite(q)
    p = deblur_gaussian(np.where(good, p, 0.0), cov, max_gain)
    q = deblur_gaussian(np.where(good, q, 0.0), cov, max_gain)
    return p, q, np.round(cov, 6).tolist()
