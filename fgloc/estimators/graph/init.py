"""Particle-filter initialiser of the map-based graph (`--global`, and re-armed when scan
matches keep failing): the MCL pieces (fgloc.estimators.particles) over the map's free space.

    init = GlobalInitializer(grid, laser_in_base, InitConfig(), rng)
    init.update(scan, odom_xyyaw)      # motion from odometry, likelihood field, KLD resampling
    init.estimate(odom_xyyaw)          # (x, y, yaw), 3 x 3 covariance: the heaviest cluster
    init.confident                     # unimodal (cluster weight) and tight (std x, y, yaw)
    init.clusters(5, 0.02)             # the heaviest clusters' means: hypotheses for the graph
    init.inject(pose, 50)              # particles around a pose a scan match found (sensor resetting)

Until confident, the estimate's covariance is the whole particle set's (large while the set is
spread or multimodal). The graph confirms the hand-over with a scan-to-map match (MapGraph).
"""

from __future__ import annotations

import logging
import math

import numpy as np

from fgloc.estimators.graph.config import InitConfig
from fgloc.estimators.particles import (
    cluster_stats,
    kld_sample_count,
    likelihood_field_weights,
    low_variance_indices,
    sample_differential,
    scan_beams,
    uniform_free_poses,
)
from fgloc.maps.field import DistanceField
from fgloc.types import ScanRecord, wrap_angle

__all__ = ["GlobalInitializer", "GlobalSearch", "correlative_search"]

log = logging.getLogger(__name__)


class GlobalInitializer:
    """A KLD-adaptive particle filter started uniform over the free cells of `grid`."""

    def __init__(self, grid, cfg: InitConfig, rng: np.random.Generator, field: DistanceField | None = None) -> None:
        self.grid = grid
        self.cfg = cfg
        self.rng = rng
        self.field = field if field is not None else DistanceField(grid, max_distance_m=2.0)
        self._free_cells = np.argwhere(grid.free)
        self.alphas = (cfg.alpha1, cfg.alpha2, cfg.alpha3, cfg.alpha4)
        self.reset()

    def reset(self) -> None:
        """Spread the particles uniformly again (kidnapping: the re-arm)."""
        n = self.cfg.max_particles
        self.particles = uniform_free_poses(self.grid, n, self.rng, self._free_cells)  # n x 3
        self.weights = np.full(n, 1.0 / n)
        self.stats = cluster_stats(self.particles, self.weights)
        self._pf_odom: np.ndarray | None = None  # odometry (x, y, yaw) at the last filter update
        self.updates = 0
        self.driven_m = 0.0

    def update(self, scan: ScanRecord, odom: np.ndarray, laser_in_base: np.ndarray) -> bool:
        """Motion (odometry since the last update) + sensor update + resampling, once the robot
        moved update_min_d / update_min_a (and at the first scan). True if the filter updated."""
        c = self.cfg
        if self._pf_odom is not None:
            delta = np.array([odom[0] - self._pf_odom[0], odom[1] - self._pf_odom[1], wrap_angle(odom[2] - self._pf_odom[2])])
            if math.hypot(delta[0], delta[1]) < c.update_min_d and abs(delta[2]) < c.update_min_a:
                return False
            self.particles = sample_differential(self.particles, delta, float(self._pf_odom[2]), self.alphas, self.rng)
            self.driven_m += math.hypot(delta[0], delta[1])
        self._pf_odom = np.asarray(odom, dtype=float).copy()
        ranges, directions, origin, range_max = scan_beams(scan.ranges, scan.angles, scan.range_min, scan.range_max, c.max_beams, laser_in_base)
        factor = likelihood_field_weights(self.particles, self.field, ranges, directions, origin, range_max,
                                          z_hit=c.z_hit, z_rand=c.z_rand, sigma_hit=c.sigma_hit)
        w = self.weights * factor
        total = float(w.sum())
        self.weights = w / total if total > 0 else np.full(len(w), 1.0 / len(w))
        self._resample()
        self.updates += 1
        return True

    def _resample(self) -> None:
        c = self.cfg
        idx = low_variance_indices(self.weights, c.max_particles, self.rng)
        candidates = self.particles[idx[self.rng.permutation(len(idx))]]
        count = kld_sample_count(candidates, pf_err=c.pf_err, pf_z=c.pf_z, min_particles=c.min_particles, max_particles=c.max_particles)
        self.particles = candidates[:count]
        self.weights = np.full(count, 1.0 / count)
        self.stats = cluster_stats(self.particles, self.weights)

    def inject(self, pose: np.ndarray, count: int, sd_m: float = 0.05, sd_rad: float = 0.03) -> None:
        """Replace `count` random particles with samples around `pose` (x, y, yaw): a pose the
        whole-map scan search found (sensor resetting: the filter's own samples can miss it,
        apartment kidnap, varied seed 6: 900 of 15,000 particles within 1 m of the truth, none
        close enough to outweigh a wrong room, the filter converged there)."""
        count = min(int(count), len(self.particles))
        if count <= 0:
            return
        idx = self.rng.choice(len(self.particles), count, replace=False)
        new = np.empty((count, 3))
        new[:, :2] = pose[:2] + self.rng.normal(0.0, sd_m, (count, 2))
        new[:, 2] = wrap_angle(pose[2] + self.rng.normal(0.0, sd_rad, count))
        self.particles = self.particles.copy()
        self.particles[idx] = new
        self.weights = np.full(len(self.particles), 1.0 / len(self.particles))
        self.stats = cluster_stats(self.particles, self.weights)

    def _best(self) -> tuple[np.ndarray, np.ndarray, float]:
        """Mean, covariance (x, y, yaw) and weight of the heaviest cluster."""
        st = self.stats
        b = st.best
        m = st.labels == b
        p, w = self.particles[m], self.weights[m]
        w = w / w.sum()
        mean = st.cluster_means[b]
        e = p - mean
        e[:, 2] = wrap_angle(e[:, 2])
        cov = (e * w[:, None]).T @ e
        return mean, cov, float(st.cluster_weights[b] / st.cluster_weights.sum())

    def clusters(self, count: int, min_weight: float) -> list[tuple[np.ndarray, float, float]]:
        """(mean, share of the weight, position std in m: the larger axis) of the `count`
        heaviest clusters holding at least min_weight of it, heaviest first (the hypotheses a
        scan match can tell apart)."""
        st = self.stats
        share = st.cluster_weights / st.cluster_weights.sum()
        out = []
        for i in np.argsort(share)[::-1][:count]:
            if share[i] < min_weight:
                break
            m = st.labels == i
            xy = self.particles[m, :2]
            cov = np.cov(xy.T, aweights=self.weights[m]) if m.sum() > 1 else np.zeros((2, 2))
            out.append((st.cluster_means[i].copy(), float(share[i]), float(np.sqrt(max(np.linalg.eigvalsh(cov)[-1], 0.0)))))
        return out

    @property
    def confident(self) -> bool:
        """Unimodal (heaviest cluster above converge_weight) and tight (std below the bounds)."""
        if self.updates < self.cfg.min_updates:
            return False
        _, cov, weight = self._best()
        c = self.cfg
        return (weight >= c.converge_weight and math.sqrt(max(cov[0, 0], cov[1, 1])) <= c.converge_std_m
                and math.sqrt(cov[2, 2]) <= math.radians(c.converge_std_deg))

    def estimate(self, odom: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x, y, yaw) of the heaviest cluster moved by the odometry since the last update, and
        its covariance: the cluster's own once unimodal, else the whole set's."""
        mean, cov, weight = self._best()
        if weight < self.cfg.converge_weight:
            cov = self.stats.set_cov.copy()
        if self._pf_odom is not None:
            d = odom[:2] - self._pf_odom[:2]
            a = mean[2] - self._pf_odom[2]
            ca, sa = math.cos(a), math.sin(a)
            mean = np.array([mean[0] + ca * d[0] - sa * d[1], mean[1] + sa * d[0] + ca * d[1],
                             wrap_angle(mean[2] + odom[2] - self._pf_odom[2])])
        return mean, cov


def correlative_search(
    field: DistanceField,
    points_base: np.ndarray,
    centre: np.ndarray,
    *,
    radius_m: float,
    step_m: float,
    radius_rad: float,
    step_rad: float,
    sigma_m: float = 0.05,
    top: int = 3,
    max_points: int = 100,
) -> list[np.ndarray]:
    """The `top` best poses (x, y, yaw) of an exhaustive search over a window around `centre`
    (+-radius_m in x and y, +-radius_rad in yaw): each candidate scored by the sum of
    exp(-d^2 / 2 sigma^2) over the scan points (d: distance to the nearest wall), one numpy
    evaluation per yaw. The seeds of a local match when the particle filter's mean sits
    outside the matcher's basin."""
    pts = np.asarray(points_base, dtype=float)
    if len(pts) > max_points:
        pts = pts[np.linspace(0, len(pts) - 1, max_points).astype(int)]
    offs = np.arange(-radius_m, radius_m + 1e-9, step_m)
    dx, dy = (g.ravel() for g in np.meshgrid(offs, offs, indexing="ij"))
    yaws = centre[2] + np.arange(-radius_rad, radius_rad + 1e-9, step_rad)
    scores = np.empty((len(yaws), len(dx)))
    for i, yaw in enumerate(yaws):
        c, s = math.cos(yaw), math.sin(yaw)
        wx = c * pts[:, 0] - s * pts[:, 1] + centre[0]
        wy = s * pts[:, 0] + c * pts[:, 1] + centre[1]
        xy = np.stack([(wx[None, :] + dx[:, None]).ravel(), (wy[None, :] + dy[:, None]).ravel()], axis=1)
        d = field.distance(xy).reshape(len(dx), len(pts))
        scores[i] = np.exp(-0.5 * (d / sigma_m) ** 2).sum(axis=1)
    order = np.argsort(scores, axis=None)[::-1]
    out: list[np.ndarray] = []
    for flat in order:
        i, j = divmod(int(flat), len(dx))
        pose = np.array([centre[0] + dx[j], centre[1] + dy[j], wrap_angle(yaws[i])])
        if all(math.hypot(*(pose[:2] - q[:2])) > 2 * step_m or abs(wrap_angle(pose[2] - q[2])) > 2 * step_rad for q in out):
            out.append(pose)
        if len(out) >= top:
            break
    return out


class GlobalSearch:
    """A coarse exhaustive scan-to-map search over the whole map's free space: candidate
    positions on a lattice of free cells (spacing `step_m`, widened until at most
    `max_positions` remain), every `yaw_step_rad`, each scored by the sum over the scan points
    of exp(-d^2 / 2 sigma^2) read at the nearest cell (d: distance to the nearest wall; sigma =
    0.6 x the spacing, so a lattice point next to the pose still scores high). The seeds of
    the re-armed filter's sensor resetting (MapGraph._global_hypotheses)."""

    def __init__(self, field: DistanceField, *, step_m: float, yaw_step_rad: float, max_positions: int) -> None:
        grid = field.grid
        res = grid.resolution
        free = np.argwhere(grid.free)
        area = len(free) * res * res
        step = max(step_m, math.sqrt(area / max(max_positions, 1)) if len(free) else step_m)
        stride = max(1, int(round(step / res)))
        while True:
            keep = (free[:, 0] % stride == 0) & (free[:, 1] % stride == 0)
            if keep.sum() <= max(max_positions, 1):
                break
            stride += 1
        self.cells = free[keep]  # row, col of the candidate positions
        self.step_m = stride * res
        sigma = 0.6 * self.step_m
        self.score = np.exp(-0.5 * (field.distance_grid / sigma) ** 2)  # H x W
        self.grid = grid
        self.centres = grid.cell_to_world(self.cells)  # world x, y of the candidate positions
        self.yaws = np.arange(-math.pi, math.pi, yaw_step_rad)

    def search(self, points_base: np.ndarray, top: int, *, max_points: int = 60, separation_m: float = 1.0) -> list[np.ndarray]:
        """The `top` best poses (x, y, yaw, world frame), at least separation_m (or 30 deg) apart."""
        pts = np.asarray(points_base, dtype=float)
        if len(pts) > max_points:
            pts = pts[np.linspace(0, len(pts) - 1, max_points).astype(int)]
        if not len(self.cells) or not len(pts):
            return []
        g = self.grid
        res = g.resolution
        h, w = self.score.shape
        rows, cols = self.cells[:, 0][:, None], self.cells[:, 1][:, None]
        best = np.empty((len(self.yaws), len(self.cells)))
        for i, yaw in enumerate(self.yaws):  # yaw in the grid's frame
            c, s = math.cos(yaw), math.sin(yaw)
            dc = np.rint((c * pts[:, 0] - s * pts[:, 1]) / res).astype(np.int64)  # cells from the cell centre
            dr = np.rint((s * pts[:, 0] + c * pts[:, 1]) / res).astype(np.int64)
            r = np.clip(rows + dr[None, :], 0, h - 1)
            q = np.clip(cols + dc[None, :], 0, w - 1)
            best[i] = self.score[r, q].sum(axis=1)
        order = np.argsort(best, axis=None)[::-1]
        centres = self.centres
        out: list[np.ndarray] = []
        for flat in order[: 50 * top]:
            i, j = divmod(int(flat), len(self.cells))
            pose = np.array([centres[j, 0], centres[j, 1], wrap_angle(self.yaws[i] + g.origin[2])])
            if all(math.hypot(*(pose[:2] - q[:2])) > separation_m or abs(wrap_angle(pose[2] - q[2])) > math.radians(30.0) for q in out):
                out.append(pose)
            if len(out) >= top:
                break
        return out
