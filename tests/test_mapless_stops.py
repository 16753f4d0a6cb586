"""The mapless graph takes every standstill as a gyro bias observation, not only the first: on a
fabricated drive whose gyro z bias moves between two stops (while the robot drives straight at
one speed, where the motion cannot tell the bias from the odometry's yaw per metre), the graph's
bias at the end of each stop is that stop's bias."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fgloc import api
from fgloc.estimators.graph import mapless as M
from fgloc.types import ImuRecord, OdomRecord, SensorLog

B1, B2 = 0.005, 0.0065  # rad/s: the bias at the first stop, and at the second after a walk between
# (start still, drive, stop 1, drive, stop 2, drive), seconds
PHASES = [("still", 2.0), ("drive", 10.0), ("still", 6.0), ("drive", 20.0), ("still", 8.0), ("drive", 4.0)]


def _drive(seed: int = 5):
    rng = np.random.default_rng(seed)
    dt = 0.01
    v_parts, b_parts = [], []
    for i, (kind, dur) in enumerate(PHASES):
        n = int(round(dur / dt))
        v_parts.append(np.zeros(n) if kind == "still" else np.full(n, 0.4))
        # the bias walks from B1 to B2 during the drive between the stops, and is still elsewhere
        b_parts.append(np.linspace(B1, B2, n) if i == 3 else np.full(n, B1 if i < 3 else B2))
    v = np.convolve(np.concatenate(v_parts), np.ones(50) / 50, mode="same")  # 0.5 s ramps
    v[v < 1e-9] = 0.0
    bias = np.concatenate(b_parts)
    n = len(v)
    t = np.arange(n) * dt
    x = np.cumsum(v) * dt
    t0 = 1_000_000_000
    zero = np.zeros((6, 6))
    quat = np.array([0.0, 0.0, 0.0, 1.0])
    odom = [OdomRecord(t0 + int(round(t[i] * 1e9)), np.array([x[i], 0.0, 0.0]), quat, np.zeros(3), np.zeros(3), zero, zero)
            for i in range(0, n, 5)]
    gz = bias + rng.normal(0.0, 0.003, n)
    acc = np.gradient(v, dt)
    # the messages state the gyro's noise (as a driver with a datasheet value does): the stops are
    # weighed by it
    gcov, acov = np.eye(3) * 0.003**2, np.eye(3) * 0.02**2
    imu = [ImuRecord(t0 + int(round(t[i] * 1e9)), np.array([0.0, 0.0, gz[i]]),
                     np.array([acc[i], 0.0, 9.80665]) + rng.normal(0.0, 0.02, 3),
                     angular_velocity_covariance=gcov, linear_acceleration_covariance=acov) for i in range(n)]
    return SensorLog("fabricated", odom=odom, imu=imu, extrinsics={"imu_link": np.eye(4)}), t0


@pytest.fixture(scope="module")
def bias_trace():
    """(seconds from the start, the graph's gyro z bias) per keyframe."""
    trace: list[tuple[int, float]] = []
    orig = M.MaplessGraph._process_pose3

    def traced(self, k, stamp, odom_T, graph, values):
        out = orig(self, k, stamp, odom_T, graph, values)
        trace.append((stamp, float(self._Rz @ self._bias.gyroscope())))
        return out

    sl, t0 = _drive()
    M.MaplessGraph._process_pose3 = traced
    try:
        api.localize(sl, "fg")
    finally:
        M.MaplessGraph._process_pose3 = orig
    tr = np.array(trace)
    return (tr[:, 0] - t0) * 1e-9, tr[:, 1]


def _at(trace, t_s: float) -> float:
    t, b = trace
    return float(b[np.searchsorted(t, t_s)])


def test_every_stop_pins_the_gyro_bias(bias_trace):
    ends = np.cumsum([d for _, d in PHASES])
    end_stop1, end_stop2 = ends[2] - 0.5, ends[4] - 0.5  # just before the wheels turn again
    b1, b2 = _at(bias_trace, end_stop1), _at(bias_trace, end_stop2)
    # the gyro's noise over a stop (0.003 rad/s per sample, 100 Hz, 6-8 s) leaves ~1e-4 rad/s
    assert b1 == pytest.approx(B1, abs=3e-4)
    assert b2 == pytest.approx(B2, abs=3e-4)  # followed the walk: the second stop counts too
    # measured: 5.07e-3 at the end of stop 1, 5.34e-3 at the end of the drive between (the
    # motion does not show the walk), 6.66e-3 at the end of stop 2
    assert abs(b2 - B1) > 1e-3, (b1, b2)
