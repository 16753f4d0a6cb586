"""The wheel odometry's scale, estimated online from the scan-to-map matches (map-based fg).

Wheel odometry integrates encoder counts with the nominal wheel radius and track: a radius
off by e makes every reported distance 1 / (1 + e) of the true one, and a skid-steer base
reports its turns by its effective-track factor too large. Both are scales: slowly varying
(tyre wear, load, floor) and the same over every step. Left in, the odometry factors of the
smoother pull every pose back along the track by the scale error of the steps behind it, and a
stretch the scans cannot fix along the track (a corridor) is dead-reckoned with that error.

Two scalar Kalman filters (distance scale, turn scale), each a random walk per metre driven /
per radian turned around a prior of 1:
- a measurement is a baseline between two accepted, non-degenerate matches: the matched
  displacement projected on the direction of the odometry's displacement (rotated into the
  map by the first match's heading) against the odometry's distance, or the matched heading
  change against the odometry's turn; its variance is the two matches' covariances along that
  direction plus the odometry's own random-walk variance over the baseline;
- baselines do not overlap (the match errors of consecutive baselines are then independent),
  and a baseline with a turn does not measure the distance (the chord of a turning path depends
  on the turn scale too), nor a short turn the turn scale;
- an innovation beyond `gate` sigmas (a slip burst, a match in a wrong minimum) is not taken;
- the estimate is clamped to 1 +- max_dev (a scale beyond it is a wrong configuration, not wear).

    scale = OdomScale(cfg.odom_scale, cfg.odom)
    delta = scale.apply(delta)                       # an odometry increment, corrected
    scale.observe(match_pose, match_cov, odom_T)     # an accepted match of a confirmed pose
    scale.reset_baseline()                           # a new segment (a relocalisation)
"""

from __future__ import annotations

import math

import gtsam
import numpy as np

from fgloc.estimators.graph.config import OdomNoise, OdomScaleConfig
from fgloc.types import wrap_angle

__all__ = ["OdomScale", "ScalarScale"]


class ScalarScale:
    """A scale s with variance P: a random walk of `walk_var` per unit of travel, measured as
    z = s * o + noise."""

    def __init__(self, prior_sigma: float, walk_var: float, max_dev: float, gate: float) -> None:
        self.value, self.var = 1.0, prior_sigma**2
        self.walk_var, self.max_dev, self.gate = walk_var, max_dev, gate
        self.updates = self.rejected = 0

    def travel(self, amount: float) -> None:
        self.var += self.walk_var * abs(amount)

    def update(self, z: float, o: float, r: float) -> bool:
        """Take the measurement z = s * o (variance r); False when beyond the gate."""
        y = z - self.value * o
        s = o * o * self.var + r
        if y * y > self.gate**2 * s:
            self.rejected += 1
            return False
        k = self.var * o / s
        self.value = float(np.clip(self.value + k * y, 1.0 - self.max_dev, 1.0 + self.max_dev))
        self.var = (1.0 - k * o) * self.var
        self.updates += 1
        return True

    @property
    def sigma(self) -> float:
        return math.sqrt(self.var)


class OdomScale:
    """Distance and turn scales of the wheel odometry (module docstring)."""

    def __init__(self, cfg: OdomScaleConfig, noise: OdomNoise) -> None:
        self.cfg, self.noise = cfg, noise
        self.distance = ScalarScale(cfg.prior_sigma, cfg.walk_var_per_m, cfg.max_dev, cfg.gate)
        self.turn = ScalarScale(cfg.turn_prior_sigma, cfg.turn_walk_var_per_rad, cfg.turn_max_dev, cfg.gate)
        self._anchor: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # (match pose, its covariance, odometry)

    def apply(self, delta: gtsam.Pose2) -> gtsam.Pose2:
        """The odometry increment with its distance and turn scaled by the current estimates."""
        if not self.cfg.enabled:
            return delta
        self.distance.travel(math.hypot(delta.x(), delta.y()))
        self.turn.travel(delta.theta())
        sd, st = self.distance.value, self.turn.value
        return gtsam.Pose2(sd * delta.x(), sd * delta.y(), st * delta.theta())

    def reset_baseline(self) -> None:
        self._anchor = None

    def observe(self, pose: np.ndarray, cov: np.ndarray, odom_T: np.ndarray) -> None:
        """An accepted, non-degenerate match (`pose` x, y, yaw and its covariance in the map frame)
        at the scan whose raw odometry is `odom_T` (4 x 4): closes a baseline when the odometry
        has covered baseline_m or baseline_rad since the last one."""
        if not self.cfg.enabled:
            return
        pose, cov = np.asarray(pose, float), np.asarray(cov, float)
        if self._anchor is None:
            self._anchor = (pose, cov, odom_T)
            return
        p0, c0, o0 = self._anchor
        rel = np.linalg.inv(o0) @ odom_T
        odx, ody = float(rel[0, 3]), float(rel[1, 3])
        odyaw = math.atan2(rel[1, 0], rel[0, 0])
        dist = math.hypot(odx, ody)
        if dist < self.cfg.baseline_m and abs(odyaw) < self.cfg.baseline_rad:
            return
        self._anchor = (pose, cov, odom_T)
        cs = self.cfg
        if abs(odyaw) <= cs.straight_max_rad and dist >= cs.baseline_m:
            # the odometry's displacement direction in the map, from the first match's heading
            ang = p0[2] + math.atan2(ody, odx)
            u = np.array([math.cos(ang), math.sin(ang)])
            z = float(u @ (pose[:2] - p0[:2]))
            r = float(u @ (c0[:2, :2] + cov[:2, :2]) @ u) + self.noise.along_var_per_m * dist + 2 * self.noise.min_sigma_m**2
            self.distance.update(z, dist, r)
        if abs(odyaw) >= cs.baseline_rad:
            z = odyaw + wrap_angle(pose[2] - p0[2] - odyaw)  # the matched turn, unwrapped near the odometry's
            r = float(c0[2, 2] + cov[2, 2]) + self.noise.yaw_var_per_rad * abs(odyaw) + self.noise.yaw_var_per_m * dist
            self.turn.update(z, odyaw, r)

    def summary(self) -> dict:
        return {"distance_scale": self.distance.value, "distance_scale_sigma": self.distance.sigma,
                "distance_updates": self.distance.updates, "distance_rejected": self.distance.rejected,
                "turn_scale": self.turn.value, "turn_scale_sigma": self.turn.sigma,
                "turn_updates": self.turn.updates, "turn_rejected": self.turn.rejected}
