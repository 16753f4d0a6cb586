"""Odometry correction factors from commanded runs (the paper's section 2.2).

- Linear factor: the robot is commanded (and truly drives) D metres straight, D = 1 m by
  default; linear_factor = D / odometry distance, where the odometry distance is the net
  displacement between the first and the last odometry pose of the run.
- Angular factor: the robot is commanded (and truly turns) A degrees in place, 360 by
  default; angular_factor = A / odometry angle, where the odometry angle is the sum of the
  wrapped yaw increments (so a full turn does not wrap to 0). The sign follows the odometry:
  a turn to the right is a negative angle on both sides.
- Straight yaw drift (beyond the paper's two factors): the odometry heading change per metre
  of odometry travel over the same straight run, on which the true heading does not change.
  It measures the left/right wheel-radius asymmetry that the two factors cannot remove.

Semantics of the factors are in `fgloc.calib.model`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from fgloc.errors import DataError
from fgloc.types import SensorLog, wrap_angle

__all__ = [
    "AngularRun",
    "LinearRun",
    "angular_factor_from_run",
    "linear_factor_from_run",
    "odometry_motion",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class OdometryMotion:
    net_distance_m: float  # |last - first| position (planar)
    path_length_m: float  # sum of the increments' lengths
    turned_rad: float  # sum of the wrapped yaw increments (signed)
    abs_turned_rad: float  # sum of their magnitudes


@dataclass(frozen=True, slots=True)
class LinearRun:
    commanded_distance_m: float
    odometry_distance_m: float
    odometry_heading_change_rad: float
    linear_factor: float
    straight_yaw_drift_rad_per_m: float


@dataclass(frozen=True, slots=True)
class AngularRun:
    commanded_angle_deg: float
    odometry_angle_deg: float
    angular_factor: float


def odometry_motion(sensor_log: SensorLog) -> OdometryMotion:
    if len(sensor_log.odom) < 2:
        raise DataError("the log has fewer than 2 odometry messages", sensor_log.source)
    p = np.array([r.planar for r in sensor_log.odom])  # n x 3
    steps = np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1)
    dyaw = wrap_angle(np.diff(p[:, 2]))
    return OdometryMotion(
        net_distance_m=float(np.linalg.norm(p[-1, :2] - p[0, :2])),
        path_length_m=float(steps.sum()),
        turned_rad=float(dyaw.sum()),
        abs_turned_rad=float(np.abs(dyaw).sum()),
    )


def linear_factor_from_run(sensor_log: SensorLog, distance_m: float = 1.0) -> LinearRun:
    """linear_factor = commanded distance / odometry net distance of a straight run."""
    if not distance_m > 0:
        raise ValueError("the commanded distance must be positive")
    motion = odometry_motion(sensor_log)
    if motion.net_distance_m < 0.1 * distance_m:
        raise DataError(
            f"odometry moved {motion.net_distance_m:.3f} m net, not a {distance_m:g} m straight run", sensor_log.source
        )
    if abs(motion.turned_rad) > np.radians(20):
        raise DataError(
            f"odometry turned {np.degrees(motion.turned_rad):.1f} deg: not a straight run", sensor_log.source
        )
    factor = distance_m / motion.net_distance_m
    drift = motion.turned_rad / motion.net_distance_m
    return LinearRun(distance_m, motion.net_distance_m, motion.turned_rad, factor, drift)


def angular_factor_from_run(sensor_log: SensorLog, angle_deg: float = 360.0) -> AngularRun:
    """angular_factor = commanded angle / odometry angle of a turn in place."""
    if not angle_deg > 0:
        raise ValueError("the commanded angle must be positive")
    motion = odometry_motion(sensor_log)
    odom_deg = float(np.degrees(motion.turned_rad))
    if abs(odom_deg) < 0.25 * angle_deg:
        raise DataError(f"odometry turned {odom_deg:.1f} deg, not a {angle_deg:g} deg turn", sensor_log.source)
    if motion.net_distance_m > 0.2:
        log.warning("%s: the turn moved %.3f m: not in place", sensor_log.source, motion.net_distance_m)
    return AngularRun(angle_deg, odom_deg, angle_deg / abs(odom_deg))


def looks_like_straight(sensor_log: SensorLog, distance_m: float) -> bool:
    """Odometry within a factor 2 of the commanded distance, turning less than 20 deg."""
    m = odometry_motion(sensor_log)
    return 0.5 * distance_m <= m.net_distance_m <= 2.0 * distance_m and abs(m.turned_rad) < np.radians(20)


def looks_like_turn(sensor_log: SensorLog, angle_deg: float) -> bool:
    """Odometry within a factor 1.5 of the commanded angle, moving less than 0.2 m."""
    m = odometry_motion(sensor_log)
    deg = abs(np.degrees(m.turned_rad))
    return angle_deg / 1.5 <= deg <= 1.5 * angle_deg and m.net_distance_m < 0.2
