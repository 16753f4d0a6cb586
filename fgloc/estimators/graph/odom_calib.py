"""The mapless graph's odometry against its gyro (with an IMU): the odometry's self-calibration
and how far its yaw is trusted.

- `OdomCalibration`: per keyframe a recursive least-squares (Kalman) fit of the raw gyro yaw
  increment = angular_scale * odometry yaw + yaw_per_m * odometry distance + gyro_bias_z * dt
  (the skid-steer track error, the wheel-radius asymmetry, the gyro bias). The bias is a random
  walk (process noise from the IMU's bias walk), a keyframe standing still is weighed with the
  gyro's white noise only (the wheels report exactly nothing: the bias alone turns the gyro), a
  moving one with `calib_meas_sigma`, and a keyframe whose misfit is beyond `robust_k` sigmas
  (a wheel slipped or spun) is down-weighted to that many sigmas (Huber) instead of pulling the
  fit. On a straight run at constant speed the yaw per metre and the bias are not separable
  (only their sum, which is what the correction uses); standing still and speed changes tell
  them apart.
- `YawScatter`: the odometry's yaw is trusted no better than the scatter of its misfit to the
  gyro (robust, over the last moving keyframes, less the gyro's own noise), as the IMU noise is
  never below its samples' scatter; and a keyframe the gyro contradicts beyond `robust_k` sigmas
  (slip) gets its sigma widened to that misfit (the gyro does not slip)."""

from __future__ import annotations

import math
from collections import deque

import numpy as np

__all__ = ["OdomCalibration", "YawScatter", "is_still"]


def is_still(yaw: float, dist: float) -> bool:
    """The odometry reports no motion over the keyframe (encoders without a tick)."""
    return dist < 1e-4 and abs(yaw) < 1e-4


class OdomCalibration:
    """theta = (angular scale, yaw per m, gyro z bias) with covariance P (see the module doc)."""

    def __init__(self, prior_sigma, meas_sigma: float, gyro_density: float, gyro_walk: float, robust_k: float) -> None:
        self.theta = np.array([1.0, 0.0, 0.0])
        self.P = np.diag(np.square(np.asarray(prior_sigma, dtype=float)))
        self.meas_var = float(meas_sigma) ** 2
        self.gyro_var_rate = float(gyro_density) ** 2  # rad^2 per s of integrated white noise
        self.walk_var_rate = float(gyro_walk) ** 2  # (rad/s)^2 per s of bias random walk
        self.k = float(robust_k)
        self.updates = 0
        self.downweighted = 0

    def update(self, yaw: float, dist: float, dt: float, gyro_yaw: float) -> None:
        """One update from a keyframe: odometry yaw and distance, its duration, the raw gyro yaw."""
        dt = max(dt, 0.0)
        self.P[2, 2] += self.walk_var_rate * dt
        phi = np.array([yaw, dist, dt])
        r2 = self.gyro_var_rate * dt + (0.0 if is_still(yaw, dist) else self.meas_var)
        Pphi = self.P @ phi
        hph = float(phi @ Pphi)
        e = gyro_yaw - float(phi @ self.theta)
        if self.k > 0.0 and e * e > self.k**2 * (hph + r2):  # slip: the misfit counts as k sigmas
            r2 = max(r2, e * e / self.k**2 - hph)
            self.downweighted += 1
        gain = Pphi / (r2 + hph)
        self.theta = self.theta + gain * e
        self.P = self.P - np.outer(gain, Pphi)
        self.P = 0.5 * (self.P + self.P.T)
        self.updates += 1

    def corrected(self, yaw: float, dist: float) -> float:
        """The odometry's yaw increment as the gyro would see it: s * yaw + k * dist."""
        s, kpm, _ = self.theta
        return float(s * yaw + kpm * dist)

    def to_dict(self, enabled: bool) -> dict:
        sd = np.sqrt(np.maximum(np.diag(self.P), 0.0))
        return {"enabled": bool(enabled), "updates": self.updates, "downweighted": self.downweighted,
                "angular_scale": float(self.theta[0]), "yaw_per_m": float(self.theta[1]), "gyro_bias_z": float(self.theta[2]),
                "linear_scale": 1.0, "sigma": [float(v) for v in sd]}


class YawScatter:
    """Robust scatter of (odometry yaw - gyro yaw) per moving keyframe over the last `window`."""

    def __init__(self, window: int = 200, min_samples: int = 20) -> None:
        self._r: deque[float] = deque(maxlen=window)
        self.min_samples = min_samples
        self._sd = 0.0
        self._since = 0
        self.slips = 0

    def sd(self) -> float:
        """Robust sd (MAD) of the misfits held (0 until min_samples), refreshed every 10 added."""
        if len(self._r) < self.min_samples:
            return 0.0
        if self._since >= 10 or self._sd == 0.0:
            r = np.asarray(self._r)
            self._sd = float(1.4826 * np.median(np.abs(r - np.median(r))))
            self._since = 0
        return self._sd

    def sigma(self, residual: float, s_yaw: float, gyro_var: float, k: float, moving: bool) -> float:
        """The yaw sigma of this keyframe's odometry factor: at least the odometry's own share of
        the scatter, widened to |residual| / k when the gyro contradicts it beyond k sigmas of
        that (once the scatter is known). Moving keyframes join the scatter (its MAD ignores
        the few slips)."""
        sd = self.sd()
        if moving:
            self._r.append(float(residual))
            self._since += 1
        s = max(s_yaw, math.sqrt(max(sd * sd - gyro_var, 0.0)))
        if k > 0.0 and moving and sd > 0.0 and residual * residual > k * k * (s * s + gyro_var):
            self.slips += 1
            return max(s, math.sqrt(max(residual * residual / (k * k) - gyro_var, 0.0)))
        return s
