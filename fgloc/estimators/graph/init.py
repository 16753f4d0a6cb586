"""The particle filter of the map-based graph's recovery (`--global`, and re-spread when the
pose is lost): the MCL pieces (fgloc.estimators.particles) over the map's free space, with
nav2 AMCL's default motion and sensor model. It only proposes poses (its clusters) to the
hypothesis set (graph/hypotheses.py); it never hands a pose to the graph itself.

    pf = GlobalInitializer(grid, rng, max_particles=15000, field=shared_field(grid))
    pf.update(scan, odom_xyyaw, laser_in_base)  # motion from odometry, likelihood field, KLD resampling
    pf.estimate(odom_xyyaw)                     # (x, y, yaw), 3 x 3 covariance: the heaviest cluster
    pf.clusters(5, 0.02)                        # the heaviest clusters' means: proposals
    pf.inject(pose, 50)                         # particles around a pose a scan search found
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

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
from fgloc.match.search import GlobalSearch, correlative_search, shared_field
from fgloc.types import ScanRecord, wrap_angle

__all__ = ["GlobalInitializer", "GlobalSearch", "correlative_search"]  # the searches re-exported from fgloc.match.search

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class FilterModel:
    """nav2 AMCL's defaults (motion noise alphas, likelihood field, KLD bounds, update thresholds)."""

    min_particles: int = 300  # KLD lower bound
    pf_err: float = 0.01  # KLD error bound
    pf_z: float = 0.99  # KLD quantile
    max_beams: int = 60  # beams per likelihood-field update
    z_hit: float = 0.95
    z_rand: float = 0.05
    sigma_hit: float = 0.1  # m
    alphas: tuple[float, float, float, float] = (0.1, 0.1, 0.1, 0.1)  # motion noise per unit motion
    update_min_d: float = 0.05  # m driven between filter updates
    update_min_a: float = 0.05  # rad turned between filter updates


class GlobalInitializer:
    """A KLD-adaptive particle filter started uniform over the free cells of `grid`."""

    def __init__(self, grid, rng: np.random.Generator, *, max_particles: int = 15000, field: DistanceField | None = None,
                 model: FilterModel = FilterModel()) -> None:
        self.grid = grid
        self.cfg = model
        self.max_particles = int(max_particles)
        self.rng = rng
        self.field = field if field is not None else shared_field(grid)
        self._free_cells = np.argwhere(grid.free)
        self.alphas = model.alphas
        self.reset()

    def reset(self) -> None:
        """Spread the particles uniformly again (kidnapping: the re-arm)."""
        n = self.max_particles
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
        idx = low_variance_indices(self.weights, self.max_particles, self.rng)
        candidates = self.particles[idx[self.rng.permutation(len(idx))]]
        count = kld_sample_count(candidates, pf_err=c.pf_err, pf_z=c.pf_z, min_particles=min(c.min_particles, self.max_particles), max_particles=self.max_particles)
        self.particles = candidates[:count]
        self.weights = np.full(count, 1.0 / count)
        self.stats = cluster_stats(self.particles, self.weights)

    def inject(self, pose: np.ndarray, count: int, sd_m: float = 0.05, sd_rad: float = 0.03) -> None:
        """Replace `count` random particles with samples around `pose` (x, y, yaw): a pose a
        scan search found (sensor resetting: the filter's own samples can miss the truth)."""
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

    def estimate(self, odom: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x, y, yaw) of the heaviest cluster moved by the odometry since the last update, and
        its covariance: the cluster's own once it holds 90 % of the weight, else the whole set's."""
        mean, cov, weight = self._best()
        if weight < 0.9:  # not unimodal: the whole set's spread
            cov = self.stats.set_cov.copy()
        if self._pf_odom is not None:
            d = odom[:2] - self._pf_odom[:2]
            a = mean[2] - self._pf_odom[2]
            ca, sa = math.cos(a), math.sin(a)
            mean = np.array([mean[0] + ca * d[0] - sa * d[1], mean[1] + sa * d[0] + ca * d[1],
                             wrap_angle(mean[2] + odom[2] - self._pf_odom[2])])
        return mean, cov
