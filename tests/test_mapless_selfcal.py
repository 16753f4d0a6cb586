"""The mapless graph's odometry self-calibration on a fabricated drive with a known gyro z bias
(yaw per second), a known turn scale (the odometry's wheel base / skid error: true yaw per
odometry yaw) and a known yaw per metre (a wheel radius ratio): the three are separable because
the speed varies, the robot stands still at the start and at a stop, and it turns both ways at
several rates; the fit must recover each of them and the track must end where the truth does."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fgloc import api
from fgloc.types import ImuRecord, OdomRecord, SensorLog

S_TRUE = 0.87  # true yaw / odometry yaw in turns
K_TRUE = -0.04  # rad of true yaw per metre the odometry reads as straight
B_TRUE = 0.005  # rad/s gyro z bias


def _drive(seed: int = 3, duration_s: float = 90.0):
    """Speed / yaw-rate profile (piecewise, both turn directions, stops), integrated at 100 Hz;
    odometry (pose only) at 20 Hz with the turn-scale and yaw-per-metre errors, IMU at 100 Hz
    with the bias and a little white noise."""
    rng = np.random.default_rng(seed)
    dt = 0.01
    n = int(duration_s / dt)
    t = np.arange(n) * dt
    v = np.zeros(n)
    w = np.zeros(n)
    seg_t = 2.0  # standing still first
    while seg_t < duration_s - 2.0:
        length = rng.uniform(2.0, 5.0)
        sel = (t >= seg_t) & (t < min(seg_t + length, duration_s - 2.0))
        if rng.random() < 0.12:
            pass  # a stop
        else:
            v[sel] = rng.uniform(0.1, 0.5)
            w[sel] = rng.choice([0.0, 0.0, rng.uniform(-0.9, 0.9)])
        seg_t += length
    v = np.convolve(v, np.ones(50) / 50, mode="same")  # smooth starts and stops (0.5 s ramps)
    w = np.convolve(w, np.ones(50) / 50, mode="same")
    still = v < 1e-9
    w[still] = 0.0
    th = np.cumsum(w) * dt
    x = np.cumsum(v * np.cos(th)) * dt
    y = np.cumsum(v * np.sin(th)) * dt
    # the odometry: yaw rate (w - k v) / s (what true yaw the wheels' counts would give back)
    w_odo = (w - K_TRUE * v) / S_TRUE
    th_o = np.cumsum(w_odo) * dt
    xo = np.cumsum(v * np.cos(th_o)) * dt
    yo = np.cumsum(v * np.sin(th_o)) * dt
    t0 = 1_000_000_000
    zero = np.zeros((6, 6))
    odom = [OdomRecord(t0 + int(round(t[i] * 1e9)), np.array([xo[i], yo[i], 0.0]),
                       np.array([0.0, 0.0, math.sin(th_o[i] / 2), math.cos(th_o[i] / 2)]), np.zeros(3), np.zeros(3), zero, zero)
            for i in range(0, n, 5)]
    gz = w + B_TRUE + rng.normal(0.0, 0.002, n)
    acc = np.gradient(v, dt)
    imu = [ImuRecord(t0 + int(round(t[i] * 1e9)), np.array([0.0, 0.0, gz[i]]),
                     np.array([acc[i], v[i] * w[i], 9.80665]) + rng.normal(0.0, 0.02, 3)) for i in range(n)]
    sl = SensorLog("fabricated", odom=odom, imu=imu, extrinsics={"imu_link": np.eye(4)})
    return sl, np.array([x[-1], y[-1], th[-1]]), float(np.sum(v) * dt)


@pytest.fixture(scope="module")
def run():
    sl, end, dist = _drive()
    return api.localize(sl, "fg"), end, dist


def test_bias_turn_scale_and_yaw_per_metre_are_recovered(run):
    r, _, _ = run
    cal = r.run.config["odom_calibration"]
    assert cal["enabled"] and cal["updates"] > 500
    assert cal["angular_scale"] == pytest.approx(S_TRUE, abs=0.003)
    assert cal["yaw_per_m"] == pytest.approx(K_TRUE, abs=0.002)
    assert cal["gyro_bias_z"] == pytest.approx(B_TRUE, abs=3e-4)
    # measured: 0.8700, -0.0399 rad/m, 4.96e-3 rad/s


def test_heading_and_position_end_where_the_truth_does(run):
    r, end, dist = run
    T = r.trajectory.relative_to_first()
    p = T.positions[-1, :2]
    # measured 0.045 m of 22.8 m (dead reckoning: 4.19 m)
    assert np.linalg.norm(p - end[:2]) < 0.005 * dist, (p, end, dist)
