"""A wheel-odometry reading is quantised by the encoders' ticks whenever the wheels move: leaving
a stop on a curve, the robot creeps and turns by less than a tick of wheel difference per
keyframe, so the odometry reads "no turn" while the gyro sees the turn. Only a keyframe without
any wheel motion is exact (`graph.odom_yaw_floor_with_imu`); a moving one is held no tighter
than a tick (`graph.odom_yaw_moving_floor_with_imu`). Fabricated: coarse encoders (x1 decoding,
390 counts per revolution), a known gyro bias, a stand, then four slow starts into a curve
(a creep of ~1 cm/s for 1.5 s each, stand again)."""

from __future__ import annotations

import numpy as np
import pytest

from fgloc import api
from fgloc.estimators import method_module
from fgloc.estimators.graph import mapless as M
from fgloc.estimators.graph.wheel_stand import WheelStand
from fgloc.types import ImuRecord, OdomRecord, SensorLog

BIAS = 0.004  # rad/s, constant
RADIUS, TRACK, COUNTS = 0.1, 0.3, 390  # wheel radius m, track m, counts per wheel revolution
CURVATURE = 0.6  # rad/m of the creep (a turn taken at walking pace slows to a crawl)


def _drive(seed: int = 3):
    rng = np.random.default_rng(seed)
    dt = 0.01
    v_parts = [np.zeros(int(8.0 / dt))]  # the first stand: the bias is known at its end
    for _ in range(4):
        creep = np.r_[np.linspace(0.0, 0.01, int(0.5 / dt)), np.full(int(2.0 / dt), 0.01)]  # ~1 mm per keyframe
        v_parts += [creep, np.zeros(int(2.0 / dt))]
    v = np.concatenate(v_parts)
    w = CURVATURE * v
    n = len(v)
    t = np.arange(n) * dt
    yaw = np.cumsum(w) * dt
    x = np.cumsum(v * np.cos(yaw)) * dt
    y = np.cumsum(v * np.sin(yaw)) * dt
    # encoders: cumulative wheel angle, floored to counts; odometry integrated from the counts
    s_left = np.cumsum(v - w * TRACK / 2) * dt
    s_right = np.cumsum(v + w * TRACK / 2) * dt
    per = 2 * np.pi * RADIUS / COUNTS
    cl, cr = np.floor(s_left / per + 1e-9), np.floor(s_right / per + 1e-9)
    t0 = 1_000_000_000
    zero = np.zeros((6, 6))
    odom, ox, oy, oth = [], 0.0, 0.0, 0.0
    step = 2  # 50 Hz odometry
    for i in range(0, n, step):
        if i:
            dl, dr = (cl[i] - cl[i - step]) * per, (cr[i] - cr[i - step]) * per
            ds, dth = 0.5 * (dl + dr), (dr - dl) / TRACK
            ox += ds * np.cos(oth + 0.5 * dth)
            oy += ds * np.sin(oth + 0.5 * dth)
            oth += dth
        q = np.array([0.0, 0.0, np.sin(oth / 2), np.cos(oth / 2)])
        odom.append(OdomRecord(t0 + int(round(t[i] * 1e9)), np.array([ox, oy, 0.0]), q, np.zeros(3), np.zeros(3), zero, zero))
    gz = w + BIAS + rng.normal(0.0, 0.003, n)
    gcov, acov = np.eye(3) * 0.003**2, np.eye(3) * 0.02**2
    imu = [ImuRecord(t0 + int(round(t[i] * 1e9)), np.array([0.0, 0.0, gz[i]]),
                     np.array([0.0, 0.0, 9.80665]) + rng.normal(0.0, 0.02, 3),
                     angular_velocity_covariance=gcov, linear_acceleration_covariance=acov) for i in range(n)]
    truth_yaw = (t0 + np.round(t * 1e9).astype(np.int64), yaw)
    return SensorLog("fabricated", odom=odom, imu=imu, extrinsics={"imu_link": np.eye(4)}), truth_yaw


def _run(quantum: float | None):
    trace: list[float] = []
    orig = M.MaplessGraph._process_pose3

    def traced(self, k, stamp, odom_T, graph, values):
        out = orig(self, k, stamp, odom_T, graph, values)
        trace.append(float(self._Rz @ self._bias.gyroscope()))
        return out

    cfg = method_module("fg").load_config(None)
    if quantum is not None:  # a configured yaw quantum instead of the measured one
        object.__setattr__(cfg.graph, "odom_yaw_quantum_rad", quantum)
        object.__setattr__(cfg.graph, "standstill_settle_s", 0.0)
    sl, (ts, yaw) = _drive()
    M.MaplessGraph._process_pose3 = traced
    try:
        res = api.localize(sl, "fg", config=cfg)
    finally:
        M.MaplessGraph._process_pose3 = orig
    tr = res.trajectory
    est = np.unwrap(np.arctan2(tr.poses[:, 1, 0], tr.poses[:, 0, 0]))
    herr = float(abs(est[-1] - np.interp(tr.stamps_ns[-1], ts, yaw)))
    return np.array(trace), herr, float(yaw[-1])


@pytest.fixture(scope="module")
def runs():
    return {"default": _run(None), "exact": _run(5e-5)}


def test_creeping_off_a_stop_keeps_the_gyro_bias(runs):
    bias, herr, turned = runs["default"]
    assert turned > 0.045  # the creeps turned the robot 0.054 rad in all
    n = len(bias)
    after = bias[n // 3:]  # from the first creep on
    # measured: max |bias error| 5.1e-4 rad/s, final heading error 0.0052 rad
    assert np.max(np.abs(after - BIAS)) < 8e-4
    assert herr < 0.01


def test_a_zero_reading_held_exact_while_moving_drags_the_bias(runs):
    """The mechanism: with every zero reading held as exact as a standstill (no quantum, no settle
    time), the sub-tick turns are read as bias (measured: max |bias error| 1.31e-3 rad/s against
    5.1e-4, final heading error 0.0155 rad against 0.0052)."""
    bias_d, herr_d, _ = runs["default"]
    bias_x, herr_x, _ = runs["exact"]
    n = len(bias_x)
    err_x = np.max(np.abs(bias_x[n // 3:] - BIAS))
    err_d = np.max(np.abs(bias_d[n // 3:] - BIAS))
    assert err_x > 2 * err_d, (err_x, err_d)
    assert herr_x > 2 * herr_d, (herr_x, herr_d)


def test_the_quantum_is_the_smallest_yaw_step_and_standing_needs_settling():
    ws = WheelStand(5e-5, 0.5)
    for yaw in (0.0, 0.0, 0.0031, 0.0031, 0.0093, 0.0062, 0.0062 + 1e-12):  # ticks of 3.1 mrad, float noise
        ws.add_odom(np.array([0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)]))
    assert ws.quantum == pytest.approx(0.0031, rel=1e-6)
    assert ws.moving_floor == pytest.approx(0.0031 / np.sqrt(3.0), rel=1e-6)
    s = 100_000_000  # 0.1 s keyframes
    assert ws.yaw_floor(0, s, 0.0, 0.0) == 5e-5  # never moved yet: the start-up stand
    assert ws.yaw_floor(s, 2 * s, 0.001, 0.0) == ws.moving_floor  # a tick of distance, no yaw tick
    assert ws.yaw_floor(2 * s, 3 * s, 0.0, 0.0) == ws.moving_floor  # nothing read, 0.1 s after motion
    assert ws.yaw_floor(6 * s, 7 * s, 0.0, 0.0) == ws.moving_floor  # 0.4 s after motion
    assert ws.yaw_floor(7 * s, 8 * s, 0.0, 0.0) == 5e-5  # 0.5 s without a tick: standing
    fine = WheelStand(5e-5, 0.5)
    for yaw in (0.0, 1e-6, 3e-6):  # fine encoders: the floor stays the configured one
        fine.add_odom(np.array([0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)]))
    assert fine.moving_floor == 5e-5
