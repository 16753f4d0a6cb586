"""Lidar odometry for the map-based graph: the scan registered against a local submap of the
last few scans, as a between factor, for the scans that do not match the map.

    lo = LidarOdometry(cfg.lidar_odom, cfg.match, resolution_m=grid.resolution)
    step = lo.register(pts, prev, delta_odom, q_odom)   # LidarStep or None
    graph.add(step.factor(X(k - 1), X(k), robust_k))
    lo.insert(pts, est_k)                               # after the smoother update

The submap holds the scan points of the last `keyframes` keyframes (a new one every
`keyframe_m` / `keyframe_deg` of motion) in the map frame, at the poses the graph estimated for
them, rasterised at the map's resolution (built when a registration needs it, once per
keyframe; the surface between neighbouring returns filled in, `_densify`). The scan is registered on it by the same distance-field matcher and settings as the
scan-to-map match (fgloc/match/field.py: sandwich covariance, beam correlation, degeneracy), from
the previous pose moved by the odometry. A degenerate registration (two parallel walls) keeps
the odometry's motion along its weak direction, with sigma match.partial_weak_sigma there (as
the partial scan-to-map factor). It is rejected when fewer than match.min_fitness of its points
fit the submap, or when it disagrees with the odometry beyond match.gate_chi2 (the gate of the
scan-to-map match): a registration that slid into a wrong minimum, or a robot moved without
its wheels, is not believed.

The registration's covariance (the matcher's sandwich on this scan's residuals) leaves out what
one scan cannot show: errors of the submap's own poses, and a surface that the rasterised
submap and the scan see differently. What an accepted step really scatters by is observed,
though, against the other sensor of the same motion: the increment's disagreement with the
wheel odometry, e^T (Q_odom + C_reg)^-1 e, has mean 3 (three degrees of freedom) when both
covariances are honest. The factor's covariance is C_reg times the mean of that chi2 / 3 over
the last `SCATTER_WINDOW` accepted steps (at least 1, at most `MAX_INFLATION`): a registration
scattering more than it claims is weighted by what it scatters, and the pose it carries grows
its uncertainty by that much, so a map match after a carried stretch falls inside the gate
instead of needing a jump. All of the excess is charged to the registration (conservative). The
gate itself keeps the matcher's covariance: the inflation never lets a teleport through.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass

import gtsam
import numpy as np

from fgloc.estimators.graph.factors import cov3_world
from fgloc.maps.grid import OCCUPIED, UNKNOWN, OccupancyGrid
from fgloc.match.field import FieldMatcher
from fgloc.types import wrap_angle

__all__ = ["LidarOdometry", "LidarStep", "MAX_INFLATION", "SCATTER_WINDOW"]

log = logging.getLogger(__name__)

SCATTER_WINDOW = 10  # accepted steps whose disagreement with the wheel odometry sets the covariance's inflation
MAX_INFLATION = 25.0  # at most this factor on the registration covariance (5 x its sigma)


@dataclass(frozen=True)
class LidarStep:
    """One accepted registration: the relative pose from the previous scan's pose and its
    covariance (GTSAM's Pose2 tangent at the new pose)."""

    delta: np.ndarray  # dx, dy, dyaw in the previous pose's frame
    covariance: np.ndarray  # 3 x 3
    fitness: float
    chi2: float  # against the odometry's increment
    degenerate: bool
    inflation: float = 1.0  # the factor on the matcher's covariance in `covariance` (module docstring)

    def factor(self, k0: int, k1: int, robust_k: float) -> gtsam.BetweenFactorPose2:
        base = gtsam.noiseModel.Gaussian.Covariance(0.5 * (self.covariance + self.covariance.T))
        model = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(robust_k), base)
        return gtsam.BetweenFactorPose2(k0, k1, gtsam.Pose2(*map(float, self.delta)), model)


def _rot(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s], [s, c]])


def _densify(pts: np.ndarray, step_m: float) -> np.ndarray:
    """The scan points (in beam order) with the surface between neighbouring returns filled in
    every `step_m`: two neighbours are one surface when they lie closer than 3 x their range x the
    angle between them (a surface turned less than ~70 deg from the beams; farther apart they are
    a depth edge, and the gap stays open). A thinned scan's returns are centimetres to decimetres
    apart on a far wall: rasterised as dots, the submap's field would have a minimum at every dot."""
    r = np.hypot(pts[:, 0], pts[:, 1])
    a = np.arctan2(pts[:, 1], pts[:, 0])
    gap = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    join = gap < 3.0 * np.maximum(r[:-1], r[1:]) * np.abs(wrap_angle(np.diff(a)))
    out = [pts]
    for i in np.flatnonzero(join & (gap > step_m)):
        t = np.arange(1, int(gap[i] / step_m) + 1)[:, None] * (step_m / gap[i])
        out.append(pts[i] + t * (pts[i + 1] - pts[i]))
    return np.concatenate(out)


class LidarOdometry:
    """Scan-to-submap registration (module docstring)."""

    def __init__(self, cfg, match, *, resolution_m: float) -> None:
        self.cfg, self.m, self.resolution = cfg, match, float(resolution_m)
        self._frames: deque[list] = deque(maxlen=max(1, int(cfg.keyframes)))  # [points (base), pose, points in the map filled in, or None]
        self._last_key: np.ndarray | None = None  # pose of the last keyframe
        self._matcher: FieldMatcher | None = None
        self._scatter: deque[float] = deque(maxlen=SCATTER_WINDOW)  # increment chi2 of the last accepted steps (kept across resets: the sensor's)
        self.stats = {"lidar_odom": 0, "lidar_odom_degenerate": 0, "lidar_odom_rejected": 0, "lidar_odom_inflation": 1.0}

    def reset(self) -> None:
        self._frames.clear()
        self._last_key, self._matcher = None, None

    @property
    def ready(self) -> bool:
        return bool(self._frames)

    def insert(self, pts: np.ndarray, pose) -> None:
        """Add the scan points (base_link, n x 2) at `pose` (gtsam.Pose2, map) as a keyframe
        when the robot moved far enough since the last one."""
        p = np.array([pose.x(), pose.y(), pose.theta()])
        if self._last_key is not None:
            moved = math.hypot(*(p[:2] - self._last_key[:2]))
            turned = abs(wrap_angle(p[2] - self._last_key[2]))
            if moved < self.cfg.keyframe_m and turned < math.radians(self.cfg.keyframe_deg):
                return
        if len(pts) < 3:
            return
        self._frames.append([pts, p, None])  # filled in when a registration first needs it (most scans match the map)
        self._last_key, self._matcher = p, None

    def _build(self) -> FieldMatcher:
        """The matcher on the submap's points rasterised at the map's resolution."""
        for f in self._frames:
            if f[2] is None:
                f[2] = _densify(f[0], self.resolution / 2) @ _rot(f[1][2]).T + f[1][:2]
        pts = np.concatenate([f[2] for f in self._frames])
        res, m = self.resolution, self.m
        lo = pts.min(axis=0) - res
        shape = np.ceil((pts.max(axis=0) + res - lo) / res).astype(int)[::-1]  # rows (y), cols (x)
        data = np.full(shape, UNKNOWN, np.int8)
        rc = np.floor((pts - lo) / res).astype(int)[:, ::-1]
        data[rc[:, 0], rc[:, 1]] = OCCUPIED
        grid = OccupancyGrid(data, res, (float(lo[0]), float(lo[1]), 0.0))
        return FieldMatcher(grid, iterations=max(m.iterations, self.cfg.iterations), huber_m=m.huber_m, max_distance_m=m.max_distance_m,
                            covariance_scale=m.covariance_scale * self.cfg.covariance_scale, min_eigenvalue=m.min_eigenvalue,
                            beam_correlation=m.beam_correlation, sandwich=m.sandwich, floor_sigma=(m.floor_sigma_m, m.floor_sigma_rad))

    def register(self, pts: np.ndarray, prev, delta_odom: np.ndarray, q_odom: np.ndarray,
                 prev_cov: np.ndarray | None = None) -> LidarStep | None:
        """The scan (base_link, n x 2) registered on the submap from the previous scan's pose
        `prev` (gtsam.Pose2) moved by the odometry increment `delta_odom` (dx, dy, dyaw) whose
        covariance (tangent at the new pose) is `q_odom`; None when rejected or no submap is held.
        `prev_cov` (3 x 3, tangent at `prev`): the previous pose's marginal covariance. The submap
        lies at poses the graph estimated before, so the registration is gated against the
        prediction's whole uncertainty (previous pose + increment, as the map match is), not the
        increment's alone: at a standstill the increment's covariance is at its floor, and the
        registration's scatter against poses estimated scans ago would fail a gate that tight."""
        if not self._frames or len(pts) < 3:
            return None
        if self._matcher is None:
            self._matcher = self._build()
        m = self.m
        guess_p = prev.compose(gtsam.Pose2(*map(float, delta_odom)))
        guess = np.array([guess_p.x(), guess_p.y(), guess_p.theta()])
        res = self._matcher.match(pts, guess)
        if res.fitness < m.min_fitness:
            log.debug("lidar odometry: fitness %.2f", res.fitness)
            self.stats["lidar_odom_rejected"] += 1
            return None
        e = np.array([res.pose[0] - guess[0], res.pose[1] - guess[1], wrap_angle(res.pose[2] - guess[2])])
        cov = res.covariance
        if res.degenerate:  # the odometry's motion along the weak direction
            v = np.asarray(res.weak_direction, float) if res.weak_direction is not None else np.linalg.eigh(cov)[1][:, -1]
            P = np.eye(3) - np.outer(v, v)
            e = P @ e
            cov = P @ cov @ P + m.partial_weak_sigma**2 * np.outer(v, v)
        pred = cov3_world(guess_p, q_odom if prev_cov is None else q_odom + prev_cov)
        S = pred + cov
        chi2 = float(e @ np.linalg.pinv(S, hermitian=True) @ e)
        if m.gate_chi2 > 0 and chi2 > m.gate_chi2:
            log.debug("lidar odometry: %.3f m / %.2f deg off the odometry (chi2 %.1f)", math.hypot(e[0], e[1]), math.degrees(e[2]), chi2)
            self.stats["lidar_odom_rejected"] += 1
            return None
        inflation = self.inflation(float(e @ np.linalg.pinv(cov3_world(guess_p, q_odom) + cov, hermitian=True) @ e))
        cov = inflation * cov
        pose = gtsam.Pose2(*map(float, guess + e))
        delta = prev.between(pose)
        c, s = math.cos(pose.theta()), math.sin(pose.theta())
        R = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # map -> the new pose's body frame
        self.stats["lidar_odom"] += 1
        self.stats["lidar_odom_degenerate"] += int(res.degenerate)
        return LidarStep(np.array([delta.x(), delta.y(), delta.theta()]), R @ cov @ R.T, float(res.fitness), chi2, bool(res.degenerate), inflation)

    def inflation(self, chi2_increment: float) -> float:
        """The factor on an accepted registration's covariance, with this step's disagreement
        with the wheel odometry `chi2_increment` added to the window (module docstring)."""
        self._scatter.append(min(float(chi2_increment), 1e4))
        f = float(np.clip(np.mean(self._scatter) / 3.0, 1.0, MAX_INFLATION))
        self.stats["lidar_odom_inflation"] = round(max(self.stats["lidar_odom_inflation"], f), 2)
        return f
