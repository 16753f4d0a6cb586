"""ICP back ends against the map's occupied cell centres (as z = 0 points): Open3D
(point-to-point or point-to-plane) and KISS-ICP (point-to-point, robust kernel, voxel hash map).
The pose they return is scored on the distance field (covariance, fitness, degeneracy), so every
back end reports the same kind of result."""

from __future__ import annotations

import logging

import numpy as np

from fgloc.maps.field import DistanceField
from fgloc.match.base import MatchResult, ScanMatcher
from fgloc.match.field import field_statistics
from fgloc.types import matrix_from_planar, planar_from_matrix

__all__ = ["KissIcpMatcher", "Open3dIcpMatcher", "occupied_points"]

log = logging.getLogger(__name__)


def occupied_points(grid) -> np.ndarray:
    """Occupied cell centres of `grid` in the map frame, as z = 0 points (m x 3)."""
    rc = np.argwhere(grid.occupied)
    xy = grid.cell_to_world(rc)
    return np.column_stack([xy, np.zeros(len(xy))])


def _to3d(points: np.ndarray) -> np.ndarray:
    return np.column_stack([points, np.zeros(len(points))])


class _Scored(ScanMatcher):
    def __init__(self, grid, *, huber_m: float, max_distance_m: float, covariance_scale: float, min_eigenvalue: float):
        field_max = max(1.0, 2 * max_distance_m)  # padded as FieldMatcher's: a cropped map's border walls score
        self.field = DistanceField(grid, max_distance_m=field_max, margin_m=field_max)
        self._stats = dict(huber_m=huber_m, max_distance_m=max_distance_m, covariance_scale=covariance_scale, min_eigenvalue=min_eigenvalue)

    def _score(self, points: np.ndarray, T: np.ndarray, iterations: int) -> MatchResult:
        return field_statistics(self.field, points, planar_from_matrix(T), iterations=iterations, **self._stats)


class Open3dIcpMatcher(_Scored):
    """Open3D ICP (`method` "point-to-point"; "point-to-plane" on z = 0 points leaves z, roll and
    pitch unconstrained in Open3D's 6-DoF solve and diverges, so it is not offered as a back end)."""

    def __init__(
        self, grid, *, method: str = "point-to-point", max_correspondence_m: float = 0.25, iterations: int = 20,
        huber_m: float = 0.03, max_distance_m: float = 0.25, covariance_scale: float = 1.0, min_eigenvalue: float = 0.02,
    ) -> None:
        import open3d as o3d

        super().__init__(grid, huber_m=huber_m, max_distance_m=max_distance_m, covariance_scale=covariance_scale, min_eigenvalue=min_eigenvalue)
        self._o3d = o3d
        self.name = "icp" if method == "point-to-point" else "icp-plane"
        self.target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(occupied_points(grid)))
        if method == "point-to-plane":
            self.target.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * grid.resolution, max_nn=12))
            n = np.asarray(self.target.normals)
            n[:, 2] = 0.0  # normals in the plane
            n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-9)
            self.target.normals = o3d.utility.Vector3dVector(n)
            self.estimation = o3d.pipelines.registration.TransformationEstimationPointToPlane(
                o3d.pipelines.registration.HuberLoss(huber_m))
        elif method == "point-to-point":
            self.estimation = o3d.pipelines.registration.TransformationEstimationPointToPoint()
        else:
            raise ValueError(f"unknown ICP method {method!r}")
        self.max_correspondence_m = max_correspondence_m
        self.criteria = o3d.pipelines.registration.ICPConvergenceCriteria(1e-6, 1e-6, iterations)

    def match(self, points_base: np.ndarray, guess: np.ndarray) -> MatchResult:
        o3d = self._o3d
        source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(_to3d(points_base)))
        res = o3d.pipelines.registration.registration_icp(
            source, self.target, self.max_correspondence_m, matrix_from_planar(*guess), self.estimation, self.criteria)
        return self._score(points_base, np.asarray(res.transformation), self.criteria.max_iteration)


class KissIcpMatcher(_Scored):
    """KISS-ICP's registration (voxel hash map of the occupied cell centres, robust kernel)."""

    name = "kiss"

    def __init__(
        self, grid, *, voxel_size_m: float | None = None, max_correspondence_m: float = 0.25, kernel_m: float = 0.05,
        iterations: int = 20, huber_m: float = 0.03, max_distance_m: float = 0.25, covariance_scale: float = 1.0,
        min_eigenvalue: float = 0.02,
    ) -> None:
        from kiss_icp.mapping import VoxelHashMap
        from kiss_icp.registration import Registration

        super().__init__(grid, huber_m=huber_m, max_distance_m=max_distance_m, covariance_scale=covariance_scale, min_eigenvalue=min_eigenvalue)
        voxel = voxel_size_m if voxel_size_m is not None else grid.resolution
        self.map = VoxelHashMap(voxel_size=voxel, max_distance=1e6, max_points_per_voxel=20)
        self.map.add_points(occupied_points(grid))
        self.registration = Registration(max_num_iterations=iterations, convergence_criterion=1e-5, max_num_threads=1)
        self.max_correspondence_m = max_correspondence_m
        self.kernel_m = kernel_m
        self.iterations = iterations

    def match(self, points_base: np.ndarray, guess: np.ndarray) -> MatchResult:
        T = self.registration.align_points_to_map(
            _to3d(points_base), self.map, matrix_from_planar(*guess), self.max_correspondence_m, self.kernel_m)
        return self._score(points_base, np.asarray(T), self.iterations)
