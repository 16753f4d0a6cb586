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
    weak_direction: np.ndarray | None = None  # 3, unit eigenvector of the smallest eigenvalue (x, y, yaw)

    @property
    def usable(self) -> bool:
        return not self.degenerate


class ScanMatcher(ABC):
    """One registration back end: `match(points_base (n x 2), guess (3)) -> MatchResult`."""

    name = "matcher"

    @abstractmethod
    def match(self, points_base: np.ndarray, guess: np.ndarray) -> MatchResult: ...


_DIRECTIONS: dict[tuple, np.ndarray] = {}  # scan geometry + extrinsic -> beam unit vectors in base_link


def _directions(scan: ScanRecord, extrinsic: np.ndarray) -> np.ndarray:
    """Unit vectors of every beam rotated into base_link (n x 2), cached per scan geometry
    (a deskewed scan's own bearings are not cached)."""
    if scan.beam_angles is not None:
        a = scan.beam_angles
        return np.stack([np.cos(a), np.sin(a)], axis=1) @ extrinsic[:2, :2].T
    key = (len(scan.ranges), float(scan.angle_min), float(scan.angle_increment), extrinsic[:2, :2].tobytes())
    u = _DIRECTIONS.get(key)
    if u is None:
        a = scan.angle_min + scan.angle_increment * np.arange(len(scan.ranges))
        u = np.stack([np.cos(a), np.sin(a)], axis=1) @ extrinsic[:2, :2].T
        if len(_DIRECTIONS) > 64:
            _DIRECTIONS.clear()
        _DIRECTIONS[key] = u
    return u


def scan_points_in_base(scan: ScanRecord, extrinsic: np.ndarray, *, max_points: int | None = None) -> np.ndarray:
    """Valid returns of `scan` in base_link (m x 2), through the laser's 4 x 4 pose in base_link
    (a lidar mounted backwards has yaw = pi there); optionally thinned evenly to `max_points`."""
    idx = np.flatnonzero(scan.valid)
    if max_points is not None and len(idx) > max_points:
        idx = idx[np.linspace(0, len(idx) - 1, max_points).astype(np.int64)]
    r = scan.ranges[idx].astype(float)
    if scan.beam_angles is not None:  # a deskewed scan's own bearings: only the kept beams' directions
        a = scan.beam_angles[idx]
        return r[:, None] * (np.stack([np.cos(a), np.sin(a)], axis=1) @ extrinsic[:2, :2].T) + extrinsic[:2, 3]
    return r[:, None] * _directions(scan, extrinsic)[idx] + extrinsic[:2, 3]
