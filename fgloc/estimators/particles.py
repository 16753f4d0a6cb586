"""Particle-filter pieces after nav2_amcl, vectorised over particles (and beams) with numpy.

Particles are an n x 3 array of (x, y, yaw) in the map frame with an n-vector of weights.
Every function here is pure (random numbers come from the `rng` argument), so each can be
tested against its formula.
"""

from __future__ import annotations

import logging
import math

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from fgloc.maps.field import DistanceField
from fgloc.maps.grid import OccupancyGrid

__all__ = [
    "KD_CELL",
    "ClusterStats",
    "beam_model_weights",
    "blocking_field",
    "cluster_stats",
    "expected_ranges",
    "histogram_bins",
    "kld_limit",
    "kld_sample_count",
    "likelihood_field_weights",
    "low_variance_indices",
    "multinomial_indices",
    "sample_differential",
    "sample_omni",
    "scan_beams",
    "uniform_free_poses",
]

log = logging.getLogger(__name__)

KD_CELL = (0.5, 0.5, math.radians(10.0))  # pf_kdtree's histogram cell: 0.5 m x 0.5 m x 10 deg
YAW_BINS = 36  # 2 pi / 10 deg


def _angle_diff(a: np.ndarray | float, b: np.ndarray | float) -> np.ndarray | float:
    """a - b wrapped into [-pi, pi)."""
    return (np.asarray(a) - b + np.pi) % (2 * np.pi) - np.pi


# ---------------------------------------------------------------------------------- motion models


def sample_differential(
    particles: np.ndarray, delta: np.ndarray, old_yaw: float, alphas: tuple[float, ...], rng: np.random.Generator
) -> np.ndarray:
    """Probabilistic Robotics' sample_motion_model_odometry as nav2's DifferentialMotionModel
    applies it: the odometry step `delta` (dx, dy in the odom frame, dyaw) from an odometry
    pose with yaw `old_yaw` is split into rot1, trans, rot2; each particle (n x 3) gets them
    with Gaussian noise of variance alpha1 rot^2 + alpha2 trans^2 (rotations) and
    alpha3 trans^2 + alpha4 (rot1^2 + rot2^2) (translation); backward motion is noised like
    forward motion. Returns the moved particles (n x 3)."""
    a1, a2, a3, a4 = alphas[:4]
    dx, dy, dyaw = float(delta[0]), float(delta[1]), float(delta[2])
    trans = math.hypot(dx, dy)
    rot1 = 0.0 if trans < 0.01 else float(_angle_diff(math.atan2(dy, dx), old_yaw))
    rot2 = float(_angle_diff(dyaw, rot1))
    rot1_n = min(abs(float(_angle_diff(rot1, 0.0))), abs(float(_angle_diff(rot1, math.pi))))
    rot2_n = min(abs(float(_angle_diff(rot2, 0.0))), abs(float(_angle_diff(rot2, math.pi))))
    n = len(particles)
    sd_rot1 = math.sqrt(a1 * rot1_n**2 + a2 * trans**2)
    sd_trans = math.sqrt(a3 * trans**2 + a4 * rot1_n**2 + a4 * rot2_n**2)
    sd_rot2 = math.sqrt(a1 * rot2_n**2 + a2 * trans**2)
    noise = rng.standard_normal((n, 3))
    rot1_hat = _angle_diff(rot1, sd_rot1 * noise[:, 0])
    trans_hat = trans - sd_trans * noise[:, 1]
    rot2_hat = _angle_diff(rot2, sd_rot2 * noise[:, 2])
    out = particles.copy()
    heading = particles[:, 2] + rot1_hat
    out[:, 0] += trans_hat * np.cos(heading)
    out[:, 1] += trans_hat * np.sin(heading)
    out[:, 2] = _angle_diff(particles[:, 2] + rot1_hat + rot2_hat, 0.0)
    return out


def sample_omni(
    particles: np.ndarray, delta: np.ndarray, old_yaw: float, alphas: tuple[float, ...], rng: np.random.Generator
) -> np.ndarray:
    """nav2's OmniMotionModel: translation along the step's bearing (relative to the odometry
    heading, re-applied at each particle's heading) with noise sqrt(alpha3 t^2 + alpha4 r^2),
    a strafe of noise sqrt(alpha4 r^2 + alpha5 t^2), and rotation noise
    sqrt(alpha1 r^2 + alpha2 t^2). Returns the moved particles (n x 3)."""
    a1, a2, a3, a4, a5 = alphas[:5]
    dx, dy, dyaw = float(delta[0]), float(delta[1]), float(delta[2])
    trans = math.hypot(dx, dy)
    sd_trans = math.sqrt(a3 * trans**2 + a4 * dyaw**2)
    sd_rot = math.sqrt(a1 * dyaw**2 + a2 * trans**2)
    sd_strafe = math.sqrt(a4 * dyaw**2 + a5 * trans**2)
    n = len(particles)
    noise = rng.standard_normal((n, 3))
    bearing = float(_angle_diff(math.atan2(dy, dx), old_yaw)) + particles[:, 2]
    c, s = np.cos(bearing), np.sin(bearing)
    trans_hat = trans + sd_trans * noise[:, 0]
    rot_hat = dyaw + sd_rot * noise[:, 1]
    strafe_hat = sd_strafe * noise[:, 2]
    out = particles.copy()
    out[:, 0] += trans_hat * c + strafe_hat * s
    out[:, 1] += trans_hat * s - strafe_hat * c
    out[:, 2] = _angle_diff(particles[:, 2] + rot_hat, 0.0)
    return out


# ---------------------------------------------------------------------------------- sensor models


def scan_beams(
    ranges: np.ndarray,
    angles: np.ndarray,
    range_min: float,
    range_max: float,
    max_beams: int,
    laser_in_base: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """The beams AMCL uses from one scan, in the base frame.

    Every `step`-th beam (step = (n - 1) // (max_beams - 1), at least 1), as nav2 subsamples;
    ranges at or below `range_min` read as `range_max` (AMCL has no minimum range).
    Returns `(ranges m, unit directions m x 2 in base, laser origin 2 in base, range_max)`.
    `laser_in_base` is the 4 x 4 pose of the laser frame in base_link: a yaw = pi or
    upside-down mount just works, the directions go through its full rotation."""
    n = len(ranges)
    step = max(1, (n - 1) // (max_beams - 1)) if max_beams > 1 else 1
    idx = np.arange(0, n, step)
    r = np.asarray(ranges, dtype=float)[idx]
    a = np.asarray(angles, dtype=float)[idx]
    with np.errstate(invalid="ignore"):
        r = np.where(r <= range_min, range_max, r)
    R = laser_in_base[:3, :3]
    d3 = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], axis=1) @ R.T  # m x 3
    d = d3[:, :2]
    norm = np.linalg.norm(d, axis=1)
    d = d / np.where(norm > 0, norm, 1.0)[:, None]
    return r, d, laser_in_base[:2, 3].copy(), float(range_max)


def _hits(particles: np.ndarray, origin: np.ndarray, directions: np.ndarray, ranges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Beam endpoints in the map of every particle: (x, y), each n x m."""
    c = np.cos(particles[:, 2])[:, None]  # n x 1
    s = np.sin(particles[:, 2])[:, None]
    bx = origin[0] + ranges * directions[:, 0]  # m: endpoints in base
    by = origin[1] + ranges * directions[:, 1]
    hx = particles[:, 0:1] + c * bx - s * by  # n x m
    hy = particles[:, 1:2] + s * bx + c * by
    return hx, hy


def _cells(grid: OccupancyGrid, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Integer (row, col) of the cells holding world points (any shape) and an inside mask."""
    x0, y0, yaw = grid.origin
    dx, dy = x - x0, y - y0
    if yaw != 0.0:
        c, s = math.cos(yaw), math.sin(yaw)
        dx, dy = c * dx + s * dy, -s * dx + c * dy
    col = np.floor(dx / grid.resolution).astype(np.int64)
    row = np.floor(dy / grid.resolution).astype(np.int64)
    inside = (row >= 0) & (row < grid.height) & (col >= 0) & (col < grid.width)
    return row, col, inside


def likelihood_field_weights(
    particles: np.ndarray,
    field: DistanceField,
    ranges: np.ndarray,
    directions: np.ndarray,
    origin: np.ndarray,
    range_max: float,
    *,
    z_hit: float,
    z_rand: float,
    sigma_hit: float,
) -> np.ndarray:
    """AMCL's likelihood-field model: for each used beam (range below range_max, not NaN), the
    endpoint's distance z to the nearest occupied cell (the cell holding the endpoint; off the
    map: the field's cap), pz = z_hit exp(-z^2 / (2 sigma_hit^2)) + z_rand / range_max, and the
    particle's factor p = 1 + sum(pz^3) (nav2's ad-hoc combination). Returns p (n)."""
    with np.errstate(invalid="ignore"):
        use = np.isfinite(ranges) & (ranges < range_max)
    r, d = ranges[use], directions[use]
    if not len(r):
        return np.ones(len(particles))
    hx, hy = _hits(particles, origin, d, r)
    row, col, inside = _cells(field.grid, hx, hy)
    z = np.full(hx.shape, field.max_distance_m)
    z[inside] = field.distance_grid[row[inside], col[inside]]
    pz = z_hit * np.exp(-(z * z) / (2.0 * sigma_hit * sigma_hit)) + z_rand / range_max
    return 1.0 + np.sum(pz * pz * pz, axis=1)


def blocking_field(grid: OccupancyGrid, max_distance_m: float = 2.0) -> DistanceField:
    """Distance field of the cells a ray stops at (every cell not known free: occupied and
    unknown), the safe step of `expected_ranges`."""
    blocked = OccupancyGrid(np.where(grid.free, 0, 100), grid.resolution, grid.origin)
    return DistanceField(blocked, max_distance_m=max_distance_m)


def expected_ranges(
    grid: OccupancyGrid,
    field: DistanceField,
    x: np.ndarray,
    y: np.ndarray,
    dir_x: np.ndarray,
    dir_y: np.ndarray,
    range_max: float,
    *,
    max_iterations: int = 400,
) -> np.ndarray:
    """Range from (x, y) along unit (dir_x, dir_y) to the first cell that is not free (occupied,
    unknown, or off the map), as AMCL's map_calc_range; range_max when none is met. All
    arguments broadcast together. Rays advance by `field`, the `blocking_field` of the grid
    (safe steps of distance - 1.5 cells), and by half cells near obstacles: sphere tracing,
    vectorised."""
    x, y, dir_x, dir_y = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (x, y, dir_x, dir_y)))
    shape = x.shape
    x, y, dir_x, dir_y = (v.reshape(-1) for v in (x, y, dir_x, dir_y))
    t = np.zeros(len(x))
    done = np.zeros(len(x), bool)
    free = grid.free
    res = grid.resolution
    active = np.arange(len(x))
    for _ in range(max_iterations):
        if not len(active):
            break
        px = x[active] + t[active] * dir_x[active]
        py = y[active] + t[active] * dir_y[active]
        row, col, inside = _cells(grid, px, py)
        blocked = ~inside
        ok = np.where(inside)[0]
        blocked[ok] = ~free[row[ok], col[ok]]
        done[active[blocked]] = True
        dist = np.zeros(len(active))
        dist[ok] = field.distance_grid[row[ok], col[ok]]
        step = np.maximum(dist - 1.5 * res, 0.5 * res)
        t[active] += np.where(blocked, 0.0, step)
        over = t[active] >= range_max
        t[active[over & ~blocked]] = range_max
        done[active[over]] = True
        active = active[~done[active]]
    return np.minimum(t, range_max).reshape(shape)


def beam_model_weights(
    particles: np.ndarray,
    grid: OccupancyGrid,
    field: DistanceField,
    ranges: np.ndarray,
    directions: np.ndarray,
    origin: np.ndarray,
    range_max: float,
    *,
    z_hit: float,
    z_short: float,
    z_max: float,
    z_rand: float,
    sigma_hit: float,
    lambda_short: float,
) -> np.ndarray:
    """AMCL's beam model: the expected range by ray casting from the laser's pose in the map
    (`field` is the grid's `blocking_field`),
    pz = z_hit N(z - z*) + z_short lambda exp(-lambda z) [z < z*] + z_max [z = range_max]
    + z_rand / range_max [z < range_max], combined as p = 1 + sum(pz^3). No-returns (inf, NaN,
    beyond range_max) read as max-range readings, as ROS defines them. Returns p (n)."""
    r = np.where(np.isfinite(ranges) & (ranges <= range_max), ranges, range_max)
    c, s = np.cos(particles[:, 2])[:, None], np.sin(particles[:, 2])[:, None]
    ox = particles[:, 0:1] + c * origin[0] - s * origin[1]  # n x 1: laser in the map
    oy = particles[:, 1:2] + s * origin[0] + c * origin[1]
    dxm = c * directions[:, 0] - s * directions[:, 1]  # n x m
    dym = s * directions[:, 0] + c * directions[:, 1]
    expected = expected_ranges(grid, field, ox, oy, dxm, dym, range_max)
    z = r[None, :] - expected
    pz = z_hit * np.exp(-(z * z) / (2.0 * sigma_hit * sigma_hit))
    pz = pz + np.where(z < 0, z_short * lambda_short * np.exp(-lambda_short * r[None, :]), 0.0)
    pz = pz + np.where(r[None, :] >= range_max, z_max, 0.0)
    pz = pz + np.where(r[None, :] < range_max, z_rand / range_max, 0.0)
    return 1.0 + np.sum(pz * pz * pz, axis=1)


# ------------------------------------------------------------------------------ KLD and resampling


def kld_limit(k: np.ndarray | int, *, pf_err: float, pf_z: float, min_particles: int, max_particles: int) -> np.ndarray:
    """Fox's KLD sample bound for k occupied histogram bins, as nav2's pf_resample_limit:
    n = ceil((k - 1) / (2 err) (1 - 2 / (9 (k - 1)) + sqrt(2 / (9 (k - 1))) z)^3), clipped to
    [min, max]; k <= 1 gives max_particles."""
    k = np.asarray(k, dtype=float)
    km1 = np.maximum(k - 1.0, 1.0)
    b = 2.0 / (9.0 * km1)
    x = 1.0 - b + np.sqrt(b) * pf_z
    n = np.ceil(km1 / (2.0 * pf_err) * x * x * x)
    n = np.clip(n, min_particles, max_particles)
    return np.where(k <= 1, max_particles, n).astype(np.int64)


def histogram_bins(particles: np.ndarray) -> np.ndarray:
    """pf_kdtree's bin keys (n x 3 int: floor(x / 0.5), floor(y / 0.5), yaw bin of 10 deg)."""
    kx = np.floor(particles[:, 0] / KD_CELL[0]).astype(np.int64)
    ky = np.floor(particles[:, 1] / KD_CELL[1]).astype(np.int64)
    yaw = (particles[:, 2] + np.pi) % (2 * np.pi)  # [0, 2 pi)
    ka = np.minimum(np.floor(yaw / KD_CELL[2]).astype(np.int64), YAW_BINS - 1)
    return np.stack([kx, ky, ka], axis=1)


def kld_sample_count(particles: np.ndarray, *, pf_err: float, pf_z: float, min_particles: int, max_particles: int) -> int:
    """How many of the candidate samples (in draw order) nav2's loop keeps: it adds samples one
    by one and stops once the count exceeds the KLD bound for the bins occupied so far."""
    keys = histogram_bins(particles)
    lo, span = keys.min(axis=0), np.ptp(keys, axis=0) + 1
    flat = ((keys[:, 0] - lo[0]) * span[1] + (keys[:, 1] - lo[1])) * span[2] + (keys[:, 2] - lo[2])  # one int per bin: a 1-D unique, the same first samples
    _, first = np.unique(flat, return_index=True)
    new_bin = np.zeros(len(particles), bool)
    new_bin[first] = True
    k = np.cumsum(new_bin)  # bins occupied after each sample
    count = np.arange(1, len(particles) + 1)
    stop = np.nonzero(count > kld_limit(k, pf_err=pf_err, pf_z=pf_z, min_particles=min_particles, max_particles=max_particles))[0]
    return int(stop[0] + 1) if len(stop) else len(particles)


def low_variance_indices(weights: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """Low-variance (systematic) resampling, Probabilistic Robotics p. 110: one random offset,
    `count` evenly spaced pointers into the cumulative weights. Each index i is drawn
    floor or ceil of count * w_i times."""
    w = np.asarray(weights, dtype=float)
    c = np.cumsum(w / w.sum())
    c[-1] = 1.0
    u = (rng.random() + np.arange(count)) / count
    return np.minimum(np.searchsorted(c, u, side="right"), len(w) - 1)


def multinomial_indices(weights: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """Independent draws from the weights (nav2's pf.c sampler)."""
    w = np.asarray(weights, dtype=float)
    c = np.cumsum(w / w.sum())
    c[-1] = 1.0
    return np.minimum(np.searchsorted(c, rng.random(count), side="right"), len(w) - 1)


def uniform_free_poses(grid: OccupancyGrid, count: int, rng: np.random.Generator, free_cells: np.ndarray | None = None) -> np.ndarray:
    """`count` poses uniform over the known-free cells (uniform inside each cell) with uniform
    yaw: AMCL's global initialisation and its recovery particles. Returns count x 3."""
    if free_cells is None:
        free_cells = np.argwhere(grid.free)
    if not len(free_cells):
        raise ValueError("the map has no free cells")
    pick = free_cells[rng.integers(0, len(free_cells), count)]
    rc = pick + rng.random((count, 2))  # row, col (continuous)
    gx, gy = rc[:, 1] * grid.resolution, rc[:, 0] * grid.resolution
    x0, y0, yaw0 = grid.origin
    c, s = math.cos(yaw0), math.sin(yaw0)
    out = np.empty((count, 3))
    out[:, 0] = x0 + c * gx - s * gy
    out[:, 1] = y0 + s * gx + c * gy
    out[:, 2] = rng.uniform(-np.pi, np.pi, count)
    return out


# ------------------------------------------------------------------------------- cluster statistics


class ClusterStats:
    """pf_cluster_stats: clusters of particles whose histogram bins touch (26-neighbourhood,
    yaw wrapping around), each with weight and mean; plus the whole set's mean and covariance
    (x, y linear; yaw circular, -2 ln |mean of unit heading vectors|)."""

    __slots__ = ("cluster_means", "cluster_weights", "labels", "set_cov", "set_mean")

    def __init__(self, labels: np.ndarray, cluster_weights: np.ndarray, cluster_means: np.ndarray, set_mean: np.ndarray, set_cov: np.ndarray) -> None:
        self.labels = labels  # n: cluster of each particle
        self.cluster_weights = cluster_weights  # c
        self.cluster_means = cluster_means  # c x 3
        self.set_mean = set_mean  # 3
        self.set_cov = set_cov  # 3 x 3 (x, y, yaw)

    @property
    def best(self) -> int:
        return int(np.argmax(self.cluster_weights))

    @property
    def best_mean(self) -> np.ndarray:
        """Mean pose of the heaviest cluster (what AMCL publishes)."""
        return self.cluster_means[self.best]


def _bin_clusters(keys: np.ndarray) -> np.ndarray:
    """Connected-component label of each particle's bin (n), 26-connected, yaw wrapping."""
    lo = keys[:, :2].min(axis=0)
    shape = (*(keys[:, :2].max(axis=0) - lo + 1), YAW_BINS)
    vol = np.zeros(shape, bool)
    kx, ky, ka = keys[:, 0] - lo[0], keys[:, 1] - lo[1], keys[:, 2]
    vol[kx, ky, ka] = True
    labels, count = ndimage.label(vol, structure=np.ones((3, 3, 3), bool))
    if count > 1:  # join components touching across the yaw wrap (bin 35 next to bin 0)
        a = np.pad(labels[:, :, 0], 1)
        b = np.pad(labels[:, :, YAW_BINS - 1], 1)
        pairs = []
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                shifted = np.roll(np.roll(b, di, axis=0), dj, axis=1)
                m = (a > 0) & (shifted > 0)
                pairs.append(np.stack([a[m], shifted[m]], axis=1))
        pairs = np.concatenate(pairs)
        if len(pairs):
            graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(count + 1, count + 1))
            _, merged = connected_components(graph, directed=False)
            labels = merged[labels]
            labels[~vol] = -1
            _, labels_flat = np.unique(labels[vol], return_inverse=True)
            out = np.full(vol.shape, -1, np.int64)
            out[vol] = labels_flat
            return out[kx, ky, ka]
    return labels[kx, ky, ka] - 1


def cluster_stats(particles: np.ndarray, weights: np.ndarray) -> ClusterStats:
    """Clusters and the set's mean and covariance, as nav2's pf_cluster_stats computes them."""
    w = np.asarray(weights, dtype=float)
    labels = _bin_clusters(histogram_bins(particles))
    n_clusters = int(labels.max()) + 1
    cw = np.bincount(labels, weights=w, minlength=n_clusters)
    cos, sin = np.cos(particles[:, 2]), np.sin(particles[:, 2])
    safe = np.where(cw > 0, cw, 1.0)
    means = np.stack(
        [
            np.bincount(labels, w * particles[:, 0], n_clusters) / safe,
            np.bincount(labels, w * particles[:, 1], n_clusters) / safe,
            np.arctan2(np.bincount(labels, w * sin, n_clusters), np.bincount(labels, w * cos, n_clusters)),
        ],
        axis=1,
    )
    total = w.sum()
    mx, my = (w @ particles[:, 0]) / total, (w @ particles[:, 1]) / total
    mc, ms = (w @ cos) / total, (w @ sin) / total
    cov = np.zeros((3, 3))
    xy = particles[:, :2]
    cov[:2, :2] = (xy * w[:, None]).T @ xy / total - np.outer([mx, my], [mx, my])
    cov[2, 2] = -2.0 * math.log(max(math.hypot(mc, ms), 1e-300))
    return ClusterStats(labels, cw, means, np.array([mx, my, math.atan2(ms, mc)]), cov)
