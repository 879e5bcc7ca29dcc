"""Which texels of a heightfield see a point (the camera, the light): a march along each texel's
ray over the height map. Used by the evaluation to leave out texels that the camera cannot see
or the light does not reach (the local-reflection truth has neither masking nor shadows), and by
the plan's reliability model (twin.planner.reliability.ReliefShape) on a sample's height map.
``grid``: anything with x0, y0, spacing (m), nx, ny and xy() (pipeline.grid.TexelGrid, MapGrid)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class MapGrid:
    """A height map's texel grid (``spacing`` per texel, x and y from 0), for a map without a
    pipeline.grid.TexelGrid: the plan's sample maps, the height forecast's."""
    spacing: float
    nx: int
    ny: int
    x0: float = 0.0
    y0: float = 0.0

    def xy(self):
        return np.meshgrid(np.arange(self.nx) * self.spacing, np.arange(self.ny) * self.spacing)


def visible_from(height, grid, point, max_steps: int = 400, eps_texel: float = 0.05) -> np.ndarray:
    """(ny, nx) bool: the straight segment from each texel's surface point (x, y, h) towards
    ``point`` (world, m) clears the heightfield (texel-spacing units, NaN = 0) by ``eps_texel``.
    Heights outside the grid count as 0 (the holder plane)."""
    from scipy.ndimage import map_coordinates

    h = np.nan_to_num(np.asarray(height, float))
    ny, nx = h.shape
    d = grid.spacing
    xs, ys = grid.xy()
    P = np.stack([xs / d, ys / d, h], -1)  # texel units
    Q = np.asarray(point, float) / d
    v = Q - P
    horiz = np.hypot(v[..., 0], v[..., 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        ux, uy = v[..., 0] / horiz, v[..., 1] / horiz
        rise = v[..., 2] / horiz  # height gained per texel of horizontal travel
    top = h.max()
    vis = np.ones(h.shape, bool)
    # steps of half a texel until the ray is above the highest texel or leaves the grid
    need = np.where(rise > 0, np.clip((top - h) / np.maximum(rise, 1e-12), 0, None), np.inf)
    n = int(min(max_steps, np.ceil(2 * np.nanmax(np.minimum(need, np.hypot(nx, ny)))) + 1))
    r0 = (ys - grid.y0) / d
    c0 = (xs - grid.x0) / d
    active = vis & (rise > -1e9)
    for k in range(1, n + 1):
        s = 0.5 * k
        live = active & (s <= need) & (s <= horiz)
        if not live.any():
            break
        cc, rr = c0[live] + s * ux[live], r0[live] + s * uy[live]
        hz = map_coordinates(h, [rr, cc], order=1, mode="constant", cval=0.0)
        blocked = hz > h[live] + s * rise[live] + eps_texel
        idx = np.flatnonzero(live)[blocked]
        vis.flat[idx] = False
        active.flat[idx] = False
    return vis
