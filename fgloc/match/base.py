"""The result every registration back end returns, and the scan -> base_link points helper."""

from __future__ import annotations

import logging
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from fgloc.types import ScanRecord

__all__ = ["MatchResult", "ScanMatcher", "scan_points_in_base"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class MatchResult:
    pose: np.ndarray  # 3: x, y, yaw of base_link in the map
    covariance: np.ndarray  # 3 x 3 of x, y, yaw
    fitness: float  # share of scan points within the inlier distance of the map
    inliers: int
    rmse_m: float  # RMS distance of the inliers to the map
    degenerate: bool  # the Hessian is weak in some direction (long corridor)
    eigenvalues: np.ndarray  # 3, of the per-point information (Hessian / inliers), ascending
    iterations: int

    @property
    def usable(self) -> bool:
        return not self.degenerate


class ScanMatcher(ABC):
    """One registration back end: `match(points_base (n x 2), guess (3)) -> MatchResult`."""

    name = "matcher"

    @abstractmethod
    def match(self, points_base: np.ndarray, guess: np.ndarray) -> MatchResult: ...


def scan_points_in_base(scan: ScanRecord, extrinsic: np.ndarray, *, max_points: int | None = None) -> np.ndarray:
    """Valid returns of `scan` in base_link (m x 2), through the laser's 4 x 4 pose in base_link
    (a lidar mounted backwards has yaw = pi there); optionally thinned evenly to `max_points`."""
    pts = scan.points()  # m x 2 in the laser frame
    if max_points is not None and len(pts) > max_points:
        pts = pts[np.linspace(0, len(pts) - 1, max_points).astype(np.int64)]
    R = extrinsic[:2, :2]
    return pts @ R.T + extrinsic[:2, 3]
