"""The occupancy grid, with nav_msgs/OccupancyGrid semantics.

Cell values are -1 unknown, 0 free ... 100 occupied. `data[row, col]` with row 0 the lowest y,
as in the ROS message (the PGM image is stored the other way up). `origin` is the pose
(x, y, yaw) of the lower-left corner of cell (0, 0) in the map frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["FREE", "OCCUPIED", "UNKNOWN", "OccupancyGrid"]

UNKNOWN = -1
FREE = 0
OCCUPIED = 100


@dataclass(slots=True)
class OccupancyGrid:
    data: np.ndarray  # H x W int8, row 0 = lowest y
    resolution: float  # metres per cell
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)  # x, y, yaw of cell (0, 0)'s corner
    occupied_thresh: float = 0.65  # share of 100 at or above which a cell counts as occupied
    free_thresh: float = 0.196  # share of 100 at or below which a cell counts as free

    def __post_init__(self) -> None:
        self.data = np.asarray(self.data, dtype=np.int8)
        if self.data.ndim != 2:
            raise ValueError(f"grid data must be 2-D, got shape {self.data.shape}")
        if not (np.isfinite(self.resolution) and self.resolution > 0):
            raise ValueError(f"resolution must be positive, got {self.resolution}")
        self.origin = tuple(float(v) for v in self.origin)  # type: ignore[assignment]

    @property
    def height(self) -> int:
        return int(self.data.shape[0])

    @property
    def width(self) -> int:
        return int(self.data.shape[1])

    @property
    def occupied(self) -> np.ndarray:
        """Mask of occupied cells, H x W."""
        return self.data >= round(self.occupied_thresh * 100)

    @property
    def free(self) -> np.ndarray:
        """Mask of known free cells, H x W."""
        return (self.data >= 0) & (self.data <= round(self.free_thresh * 100))

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(xmin, xmax, ymin, ymax) of the grid in its own axes (origin yaw not applied)."""
        x0, y0, _ = self.origin
        return (x0, x0 + self.width * self.resolution, y0, y0 + self.height * self.resolution)

    def _grid_from_world(self, xy: np.ndarray) -> np.ndarray:
        """World points (n x 2) into the grid's unrotated metric frame (n x 2)."""
        x0, y0, yaw = self.origin
        d = np.asarray(xy, dtype=float) - [x0, y0]
        if yaw == 0.0:
            return d
        c, s = np.cos(yaw), np.sin(yaw)
        return d @ np.array([[c, -s], [s, c]])  # R^T applied to row vectors

    def world_to_cell(self, xy: np.ndarray) -> np.ndarray:
        """World points (n x 2) to integer cells (n x 2: row, col); may lie outside the grid."""
        g = self._grid_from_world(np.atleast_2d(xy))
        return np.floor(g[:, ::-1] / self.resolution).astype(np.int64)

    def cell_to_world(self, rc: np.ndarray) -> np.ndarray:
        """Centres of cells (n x 2: row, col) in the world (n x 2)."""
        rc = np.atleast_2d(np.asarray(rc, dtype=float))
        g = (rc[:, ::-1] + 0.5) * self.resolution
        x0, y0, yaw = self.origin
        c, s = np.cos(yaw), np.sin(yaw)
        return g @ np.array([[c, s], [-s, c]]) + [x0, y0]

    def inside(self, rc: np.ndarray) -> np.ndarray:
        rc = np.atleast_2d(rc)
        return (rc[:, 0] >= 0) & (rc[:, 0] < self.height) & (rc[:, 1] >= 0) & (rc[:, 1] < self.width)

    def value_at(self, xy: np.ndarray) -> np.ndarray:
        """Cell values at world points (n), UNKNOWN outside the grid."""
        rc = self.world_to_cell(xy)
        out = np.full(len(rc), UNKNOWN, dtype=np.int8)
        ok = self.inside(rc)
        out[ok] = self.data[rc[ok, 0], rc[ok, 1]]
        return out

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, OccupancyGrid):
            return NotImplemented
        return (
            np.array_equal(self.data, other.data)
            and self.resolution == other.resolution
            and self.origin == other.origin
        )
