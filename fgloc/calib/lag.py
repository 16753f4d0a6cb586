"""A fixed lag between the lidar's and the odometry's stamps, from the recording itself.

Scan-to-scan registration measures the robot's motion between two scans in the lidar's clock;
the odometry measures it in its own. With the odometry read `lag` earlier than each scan's stamp
(the scan stamped s taken with the odometry stamped s - lag) the two agree best. While the
robot moves at a constant velocity any lag gives the same increments, so the signal comes from
changes of speed and turn rate: scan pairs a few scans apart (a wider velocity change between
them) carry more of it than neighbours. The lag is the minimum of a robust (truncated quadratic)
cost of the pairs' disagreement over a grid of lags, refined by a parabola through the best
three; its sharpness (the curvature there) gives an uncertainty.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from fgloc.errors import DataError
from fgloc.types import SensorLog, planar_from_matrix

__all__ = ["LagEstimate", "estimate_scan_odom_lag"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class LagEstimate:
    lag_s: float  # the scan stamped s agrees best with the odometry stamped s - lag_s
    sigma_s: float  # 1-sigma from the cost's curvature (inf when the cost is flat)
    pairs: int  # registered scan pairs used
    rms_at_lag_m: float  # RMS disagreement of the pairs (inliers) at lag_s
    rms_at_zero_m: float  # the same at lag 0
    lags_s: np.ndarray  # the grid searched
    cost: np.ndarray  # the cost at each grid lag


def _odometry_track(sensor_log: SensorLog) -> tuple[np.ndarray, np.ndarray]:
    """Odometry stamps (s, relative to the first scan) and planar poses with unwrapped yaw."""
    t0 = sensor_log.scans[0].stamp_ns
    t = np.array([(o.stamp_ns - t0) / 1e9 for o in sensor_log.odom])
    P = np.array([planar_from_matrix(o.matrix) for o in sensor_log.odom])  # n x 3
    P[:, 2] = np.unwrap(P[:, 2])
    return t, P


def _interp(t: np.ndarray, P: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Planar poses at times q (any shape) -> q.shape + (3,), linear (yaw unwrapped)."""
    return np.stack([np.interp(q, t, P[:, k]) for k in range(3)], axis=-1)


def _relative(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a^-1 (+) b for arrays of planar poses (... x 3)."""
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, b[..., 2] - a[..., 2]], axis=-1)


def estimate_scan_odom_lag(
    sensor_log: SensorLog,
    *,
    max_lag_s: float = 0.4,
    step_s: float = 0.005,
    gaps: tuple[int, ...] = (1, 2, 4, 8),
    max_pairs_per_gap: int = 150,
    voxel_m: float = 0.05,
    min_inliers: float = 0.6,
    lever_m: float = 1.0,
    truncate_m: float = 0.05,
) -> LagEstimate:
    """The lag between scan and odometry stamps (LagEstimate.lag_s; see the module doc).

    Pairs of scans `gaps` apart (at most `max_pairs_per_gap` each, spread over the log) are
    registered by point-to-line ICP from the odometry's guess; pairs fitting on fewer than
    `min_inliers` of their points, or with the robot standing still, are dropped. A pair's
    disagreement is its translation difference and its rotation difference times `lever_m`,
    truncated at `truncate_m` (registration failures weigh no more than that)."""
    from fgloc.maps.slam.matcher import Submap, icp_point_to_line, voxel_downsample
    from fgloc.match import scan_points_in_base

    if len(sensor_log.scans) < 3 or len(sensor_log.odom) < 2:
        raise DataError("a lag estimate needs scans and odometry", sensor_log.source)
    t_odom, P_odom = _odometry_track(sensor_log)
    t0 = sensor_log.scans[0].stamp_ns
    t_scan = np.array([(s.stamp_ns - t0) / 1e9 for s in sensor_log.scans])
    usable = (t_scan - max_lag_s >= t_odom[0]) & (t_scan + max_lag_s <= t_odom[-1])
    idx = np.flatnonzero(usable)
    if len(idx) < 3:
        raise DataError("the odometry does not cover the scans (a lag estimate needs both over the same time)", sensor_log.source)
    points: dict[int, np.ndarray] = {}

    def pts(i: int) -> np.ndarray:
        if i not in points:
            scan = sensor_log.scans[i]
            points[i] = voxel_downsample(scan_points_in_base(scan, sensor_log.extrinsic(scan.frame_id)), voxel_m)
        return points[i]

    pairs_i, pairs_j, measured = [], [], []
    for gap in gaps:
        first = idx[: max(len(idx) - gap, 0)]
        first = first[np.isin(first + gap, idx)]
        if len(first) > max_pairs_per_gap:
            first = first[np.linspace(0, len(first) - 1, max_pairs_per_gap).astype(np.int64)]
        for i in first:
            j = i + gap
            guess = _relative(*_interp(t_odom, P_odom, np.array([t_scan[i], t_scan[j]])))
            if np.hypot(guess[0], guess[1]) < 0.01 and abs(guess[2]) < np.radians(0.5):
                continue  # standing still: no information on the lag
            submap = Submap(pts(i))
            res = icp_point_to_line(submap, pts(j), guess)
            if res.inlier_ratio < min_inliers:
                continue
            pairs_i.append(i)
            pairs_j.append(j)
            measured.append(res.pose)
    if len(measured) < 5:
        raise DataError(f"only {len(measured)} scan pairs registered while moving: too few for a lag estimate", sensor_log.source)
    mi, mj = np.array(pairs_i), np.array(pairs_j)
    meas = np.array(measured)  # m x 3
    lags = np.arange(-max_lag_s, max_lag_s + step_s / 2, step_s)  # k
    a = _interp(t_odom, P_odom, t_scan[mi][None, :] - lags[:, None])  # k x m x 3
    b = _interp(t_odom, P_odom, t_scan[mj][None, :] - lags[:, None])
    odo = _relative(a, b)  # k x m x 3
    e = _relative(np.broadcast_to(meas, odo.shape), odo)  # k x m x 3, in the first scan's frame
    r2 = e[..., 0] ** 2 + e[..., 1] ** 2 + (lever_m * e[..., 2]) ** 2  # k x m
    cost = np.minimum(r2, truncate_m**2).sum(axis=1)  # k
    best = int(np.argmin(cost))
    lag, sigma = float(lags[best]), np.inf
    if 0 < best < len(lags) - 1:
        c_m, c_0, c_p = cost[best - 1], cost[best], cost[best + 1]
        curv = (c_p - 2 * c_0 + c_m) / step_s**2
        if curv > 0:
            lag = float(lags[best] + 0.5 * step_s * (c_m - c_p) / (c_p - 2 * c_0 + c_m))
            inl = r2[best] < truncate_m**2
            s2 = float(np.mean(r2[best][inl])) / 3 if inl.any() else truncate_m**2  # per-component variance
            sigma = float(np.sqrt(2 * s2 / curv))  # cost ~ sum r^2: curvature of a chi^2 is 2 / sigma_lag^2 (times s2)
    inl0 = r2[np.argmin(np.abs(lags))] < truncate_m**2
    rms0 = float(np.sqrt(np.mean(r2[np.argmin(np.abs(lags))][inl0]))) if inl0.any() else np.inf
    inl = r2[best] < truncate_m**2
    rms = float(np.sqrt(np.mean(r2[best][inl]))) if inl.any() else np.inf
    log.info("lag %.4f s +- %.4f from %d pairs", lag, sigma, len(meas))
    return LagEstimate(lag, sigma, len(meas), rms, rms0, lags, cost)
