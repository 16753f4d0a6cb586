"""When a wheel-odometry yaw reading is exact, and how far off it is otherwise (mapless with IMU).

Encoders count the wheel angle in ticks. The graph holds a keyframe's odometry yaw to
`odom_yaw_floor_with_imu` only where the robot stands (then the gyro reads its bias alone, the
one direct bias observation); a reading while the wheels move is quantised whatever it reads:
a zero reading is also what a robot turning by less than a tick per keyframe gives (creeping
off a stop, braking into one, a slow curve: both wheels ticked, or neither yet). Held exact,
those sub-tick turns are read as gyro bias.

- The quantum: the smallest non-zero yaw step between consecutive odometry messages (one wheel
  one tick, over the track), measured from the data (`odom_yaw_quantum_rad` when configured).
  The yaw of an increment is off by the difference of two cumulative quantisation errors per
  wheel, uniform over a tick: sigma = quantum / sqrt(3); that is the floor of a moving keyframe.
  Odometry integrated from fine encoders or velocities has a tiny quantum: the floor is then the
  configured one, as before.
- Standing: a keyframe without any wheel motion counts as standing once the wheels have read
  nothing for `standstill_settle_s` (a creep of less than a tick per keyframe shows a tick within
  that time). Zero readings within it take the moving floor. The first zero keyframes of a
  creep-off are still taken as standing, but before the first tick the robot moved less than
  one tick in all, so their error does not add up.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["WheelStand"]

MOTION_EPS = 1e-6  # m or rad: a reading below this is no wheel motion (drivers write 1e-15 for zero)
QUANTUM_MIN = 1e-7  # rad: yaw steps below this are float noise, not a tick


def _yaw_of(q: np.ndarray) -> float:
    x, y, z, w = (float(v) for v in q)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class WheelStand:
    def __init__(self, floor: float, settle_s: float, quantum: float | None = None) -> None:
        self.floor = floor
        self.settle_ns = int(settle_s * 1e9)
        self.fixed_quantum = quantum
        self.quantum = quantum if quantum is not None else math.inf  # rad, the smallest yaw step seen
        self._prev_yaw: float | None = None
        self._last_motion: int | None = None  # end stamp of the last keyframe with wheel motion
        self.standing_keyframes = 0
        self.moving_zero_keyframes = 0  # zero readings not taken as standing (within settle_s of motion)

    def add_odom(self, orientation: np.ndarray) -> None:
        """One odometry message's orientation: the yaw step from the previous one updates the quantum."""
        yaw = _yaw_of(orientation)
        if self._prev_yaw is not None and self.fixed_quantum is None:
            step = abs(math.remainder(yaw - self._prev_yaw, 2.0 * math.pi))
            if step > QUANTUM_MIN:
                self.quantum = min(self.quantum, step)
        self._prev_yaw = yaw

    @property
    def moving_floor(self) -> float:
        """rad: the yaw sigma floor of a keyframe in which the wheels moved."""
        q = self.quantum if math.isfinite(self.quantum) else 0.0
        return max(self.floor, q / math.sqrt(3.0))

    def yaw_floor(self, t0: int, t1: int, distance: float, raw_yaw: float) -> float:
        """The floor of the yaw sigma of the keyframe over [t0, t1] with this raw reading."""
        if distance > MOTION_EPS or abs(raw_yaw) > MOTION_EPS:
            self._last_motion = t1
            return self.moving_floor
        if self._last_motion is None or t0 - self._last_motion >= self.settle_ns:
            self.standing_keyframes += 1
            return self.floor
        self.moving_zero_keyframes += 1
        return self.moving_floor

    def summary(self) -> dict:
        return {"yaw_quantum_rad": self.quantum if math.isfinite(self.quantum) else None, "moving_floor_rad": self.moving_floor,
                "standing_keyframes": self.standing_keyframes, "zero_keyframes_in_motion": self.moving_zero_keyframes}
