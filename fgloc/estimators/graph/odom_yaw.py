"""The odometry's rotation over a long baseline (mapless with IMU, experimental: graph.odom_yaw_span_s).

Encoders count the wheel angle: the tick quantisation of the odometry's yaw does not add up over
keyframes (the yaw between two keyframes 1 s apart is off by about two ticks, not by ten
keyframes' worth), so per-keyframe factors with white noise throw most of its information away,
and the gyro bias (seen only through the odometry's rotation while driving) is poorly held. One
yaw factor between keyframes `span` apart carries it; its sigma is the robust scatter of the same
span's misfit to the gyro (the data's own, whatever mixes quantisation, slip and calibration
error), less the gyro's share."""

from __future__ import annotations

import math
from collections import deque

import numpy as np

__all__ = ["LongYaw"]


class LongYaw:
    def __init__(self, span_s: float, window: int = 200, min_samples: int = 30) -> None:
        self.span_ns = int(span_s * 1e9)
        self._keys: deque[tuple[int, int, float, float]] = deque()  # (key, stamp, odometry yaw sum, gyro yaw sum)
        self._odo = 0.0
        self._gyro = 0.0
        self._r: deque[float] = deque(maxlen=window)
        self.min_samples = min_samples
        self.factors = 0

    def add(self, k: int, stamp: int, odom_yaw: float, gyro_yaw: float, gyro_var_span: float) -> tuple[int, float, float] | None:
        """This keyframe's odometry and (bias-corrected) gyro yaw increments; returns (earlier key,
        odometry yaw from it, sigma) for a factor once a keyframe `span` back exists and the
        scatter is known, else None."""
        self._odo += odom_yaw
        self._gyro += gyro_yaw
        self._keys.append((k, stamp, self._odo, self._gyro))
        while len(self._keys) > 1 and stamp - self._keys[1][1] >= self.span_ns:
            self._keys.popleft()
        j, s0, o0, g0 = self._keys[0]
        if j == k or stamp - s0 < self.span_ns:
            return None
        dyaw = self._odo - o0
        self._r.append(dyaw - (self._gyro - g0))
        if len(self._r) < self.min_samples:
            return None
        r = np.asarray(self._r)
        sd = float(1.4826 * np.median(np.abs(r - np.median(r))))
        sigma = math.sqrt(max(sd * sd - gyro_var_span, (0.1 * sd) ** 2))
        resid = self._r[-1]
        if abs(resid) > 3.0 * max(sd, 1e-9):  # a slip inside the span: the gyro carries it
            return None
        self.factors += 1
        return j, dyaw, sigma

    def reset(self) -> None:
        self._keys.clear()
