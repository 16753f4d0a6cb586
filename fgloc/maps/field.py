"""Distance field of an occupancy grid: the distance from any point to the nearest occupied
cell, with its gradient. The likelihood field of AMCL and the scan-to-map matchers both read it.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from fgloc.maps.grid import UNKNOWN, OccupancyGrid

__all__ = ["DistanceField", "pad_grid"]


def pad_grid(grid: OccupancyGrid, margin_m: float) -> OccupancyGrid:
    """`grid` with a border of `margin_m` (rounded up to whole cells) of unknown cells on every
    side, its origin moved out accordingly (along the grid's own axes), so every original cell
    keeps its place in the world."""
    pad = int(np.ceil(margin_m / grid.resolution - 1e-9)) if margin_m > 0 else 0
    if pad == 0:
        return grid
    x0, y0, yaw = grid.origin
    c, s = np.cos(yaw), np.sin(yaw)
    shift = -pad * grid.resolution
    origin = (x0 + c * shift - s * shift, y0 + s * shift + c * shift, yaw)
    data = np.pad(grid.data, pad, mode="constant", constant_values=UNKNOWN)
    return OccupancyGrid(data, grid.resolution, origin, grid.occupied_thresh, grid.free_thresh)


class DistanceField:
    """Euclidean distance (m) from each cell centre to the nearest occupied cell centre, capped at
    `max_distance_m`; bilinear interpolation between cell centres. Points outside the grid read
    `max_distance_m` with a zero gradient.

    `margin_m` > 0 builds the field over the grid padded with that much unknown space on every
    side (`pad_grid`; `self.grid` is then the padded grid): a map is often cropped so that its
    outer walls lie on the image border, and a scan point just beyond the border is a hit on
    that wall, not a point off the map. With the margin such points read their true distance to
    the nearest drawn wall (a fit when they are on it); farther out, the cap as before."""

    def __init__(self, grid: OccupancyGrid, max_distance_m: float = 2.0, *, margin_m: float = 0.0) -> None:
        if max_distance_m <= 0:
            raise ValueError("max_distance_m must be positive")
        if not (np.isfinite(margin_m) and margin_m >= 0):
            raise ValueError("margin_m must be finite and non-negative")
        grid = pad_grid(grid, margin_m)
        self.grid = grid
        self.max_distance_m = float(max_distance_m)
        occupied = grid.occupied
        if occupied.any():
            dist = ndimage.distance_transform_edt(~occupied) * grid.resolution
        else:
            dist = np.full(occupied.shape, np.inf)
        self.distance_grid = np.minimum(dist, self.max_distance_m).astype(np.float64)  # H x W
        # d/d(row), d/d(col) in metres per metre
        g_row, g_col = np.gradient(self.distance_grid, grid.resolution)
        self._g_row, self._g_col = g_row, g_col
        x0, y0, yaw = grid.origin
        self._origin = np.array([x0, y0])
        self._c, self._s = np.cos(yaw), np.sin(yaw)

    def _grid_coords(self, xy: np.ndarray) -> np.ndarray:
        """World points (n x 2) to continuous (row, col) with cell centres at integers."""
        d = np.asarray(xy, dtype=float) - self._origin
        gx = self._c * d[:, 0] + self._s * d[:, 1]
        gy = -self._s * d[:, 0] + self._c * d[:, 1]
        res = self.grid.resolution
        return np.stack([gy / res - 0.5, gx / res - 0.5], axis=1)

    def _bilinear(self, rc: np.ndarray, *fields: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        h, w = self.distance_grid.shape
        r0 = np.floor(rc[:, 0]).astype(np.int64)
        c0 = np.floor(rc[:, 1]).astype(np.int64)
        inside = (r0 >= 0) & (c0 >= 0) & (r0 < h - 1) & (c0 < w - 1)
        r0c, c0c = np.clip(r0, 0, h - 2), np.clip(c0, 0, w - 2)
        fr = np.clip(rc[:, 0] - r0c, 0.0, 1.0)
        fc = np.clip(rc[:, 1] - c0c, 0.0, 1.0)
        out = []
        for f in fields:
            v = (
                f[r0c, c0c] * (1 - fr) * (1 - fc)
                + f[r0c + 1, c0c] * fr * (1 - fc)
                + f[r0c, c0c + 1] * (1 - fr) * fc
                + f[r0c + 1, c0c + 1] * fr * fc
            )
            out.append(v)
        return inside, np.stack(out)

    def distance(self, xy: np.ndarray) -> np.ndarray:
        """Distance (m) at world points (n x 2) -> n."""
        inside, (d,) = self._bilinear(self._grid_coords(np.atleast_2d(xy)), self.distance_grid)
        return np.where(inside, d, self.max_distance_m)

    def see_through(self, origin: np.ndarray, xy: np.ndarray, *, short_m: float = 0.25, open_m: float = 0.3, max_m: float = 12.0) -> np.ndarray:
        """For each beam from `origin` (2, world) to its return at `xy` (n x 2, world): did it pass
        through a wall? That is, crossed an occupied cell and then came out into space at least
        `open_m` from every wall, before its last `short_m` (a mapped wall drawn thick, as a
        mapper smears it, is not crossed; nothing beyond `max_m` from the origin is looked at).
        A return the map puts behind a wall contradicts the pose; one short of a wall (an
        unmapped object) does not. One sample per cell along the beam's major axis, nearest cell."""
        xy = np.atleast_2d(np.asarray(xy, dtype=float))
        out = np.zeros(len(xy), dtype=bool)
        if not len(xy):
            return out
        res = self.grid.resolution
        o = self._grid_coords(np.asarray(origin, dtype=float)[None, :2])[0]  # continuous (row, col)
        d = self._grid_coords(xy) - o
        length = np.hypot(d[:, 0], d[:, 1]) * res
        frac = np.clip(np.minimum(length - short_m, max_m) / np.maximum(length, 1e-9), 0.0, 1.0)  # of each beam looked at
        major = np.max(np.abs(d), axis=1)  # cells along each beam's major axis
        cells = major * frac  # samples per beam, one per cell of its major axis
        n = int(np.ceil(cells.max()))
        if n <= 1:
            return out
        k = np.arange(1, n + 1, dtype=float)
        t = k[None, :] / np.maximum(major, 1e-9)[:, None]  # n_beams x n, along each beam
        valid = k[None, :] <= cells[:, None]
        r = np.rint(o[0] + t * d[:, :1]).astype(np.int64)
        c = np.rint(o[1] + t * d[:, 1:]).astype(np.int64)
        h, w = self.distance_grid.shape
        valid &= (r >= 0) & (c >= 0) & (r < h) & (c < w)
        dist = np.where(valid, self.distance_grid[np.clip(r, 0, h - 1), np.clip(c, 0, w - 1)], -1.0)
        crossed = np.cumsum(dist == 0.0, axis=1) > 0  # an occupied cell so far
        return (crossed & (dist >= open_m) & valid).any(axis=1)

    def distance_and_gradient(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance (n) and its gradient in world x, y (n x 2) at world points (n x 2)."""
        inside, (d, g_row, g_col) = self._bilinear(
            self._grid_coords(np.atleast_2d(xy)), self.distance_grid, self._g_row, self._g_col
        )
        # grid axes: col along the grid's x, row along its y; rotate back by the origin yaw
        gx = self._c * g_col - self._s * g_row
        gy = self._s * g_col + self._c * g_row
        grad = np.where(inside[:, None], np.stack([gx, gy], axis=1), 0.0)
        return np.where(inside, d, self.max_distance_m), grad
