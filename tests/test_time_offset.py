"""The scans' time offset estimated online (graph/time_offset.py): a scalar Kalman filter on
pairs of map matches against the odometry's and the gyro's motion, applied to the odometry and
gyro reads (and, with output_clock "odometry", to the output stamps)."""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest

from fgloc.estimators.graph.time_offset import LagFilter
from fgloc.types import Trajectory

LAG_S = 0.1  # extra scan stamp offset (the fault suite's "scan stamps +0.1 s")
DURATION_S = 40.0  # of the simulated loop run


def test_lag_filter_converges_and_gates():
    rng = np.random.default_rng(1)
    f = LagFilter(0.0, 0.1, walk=1e-4, bound=0.4, gate_chi2=16.3)
    true = 0.037
    for i in range(200):
        H = rng.normal(0.0, 0.3, 3)  # a velocity change between the pair's ends (m/s, m/s, rad/s)
        r = H * (true - f.mean) + rng.normal(0.0, 0.003, 3)
        f.update(0.5 * i, r, H, np.eye(3) * 0.003**2)
    assert abs(f.mean - true) < 3 * f.sigma + 1e-3
    assert f.sigma < 0.005
    before = f.mean
    assert not f.update(101.0, np.array([0.5, 0.5, 0.5]), np.array([0.3, 0.3, 0.3]), np.eye(3) * 0.003**2)  # a wrong match
    assert f.mean == before and f.rejected == 1
    f2 = LagFilter(0.0, 0.1, walk=1e-4, bound=0.05, gate_chi2=1e9)
    f2.update(0.0, np.array([1.0]), np.array([1.0]), np.array([[1e-6]]))
    assert f2.mean == pytest.approx(0.05)  # bounded


@functools.lru_cache(maxsize=None)
def _simulated(sensors: str, extra_lag: float):
    """The office loop seed 11 with `sensors`, scans `extra_lag` s late, cut to its first
    DURATION_S; simulated once per (sensors, extra_lag): each test localizes it twice, with
    the estimate off and on, and localizing does not change the records."""
    from fgloc.sim import get_world, simulate_records
    from fgloc.sim.faults import time_offset

    sim = simulate_records(world=get_world("office"), route="loop", seed=11, sensors=sensors)
    if extra_lag:
        sim = time_offset(sim, "scan", extra_lag)
    end = sim.groundtruth.stamps_ns[0] + int(DURATION_S * 1e9)  # the first DURATION_S: the estimate must converge within it
    gt = sim.groundtruth
    keep = gt.stamps_ns <= end
    return dataclasses.replace(sim, odom=[m for m in sim.odom if m.stamp_ns <= end], imu=[m for m in sim.imu if m.stamp_ns <= end],
                               scans=[m for m in sim.scans if m.stamp_ns <= end], groundtruth=Trajectory(gt.stamps_ns[keep], gt.poses[keep]))


def _run(sensors: str, extra_lag: float, **offset):
    from fgloc import api
    from fgloc.estimators import MethodOptions
    from fgloc.method_config import load_method_config
    from fgloc.sim import get_world, world_map
    from fgloc.sim.faults import sensor_log

    w = get_world("office")
    sim = _simulated(sensors, extra_lag)
    cfg = load_method_config("fg", None)
    for k, v in offset.items():
        setattr(cfg.graph.time_offset, k, v)
    start = tuple(float(v) for v in sim.truth["start_pose_map"])
    res = api.localize(sensor_log(sim, "office/loop/11"), "fg", config=cfg,
                       options=MethodOptions(initial_pose=start, grid=world_map(w), mode="online"))
    from fgloc.types import interpolate_poses

    tr, gt = res.trajectory, sim.groundtruth
    keep = (tr.stamps_ns >= gt.stamps_ns[0]) & (tr.stamps_ns <= gt.stamps_ns[-1])
    e = tr.poses[keep, :2, 3] - interpolate_poses(gt.stamps_ns, gt.poses, tr.stamps_ns[keep])[:, :2, 3]
    return float(np.sqrt(np.mean(np.sum(e**2, axis=1)))), res.run.config["time_offset"], sim.truth["stamps"]


def test_known_scan_lag_is_estimated_and_applied():
    """Harsh sensors (scans 10 ms late, odometry 4 ms, IMU on time) plus 0.1 s on the scans."""
    ate_off, none, stamps = _run("harsh", LAG_S, enabled=False)
    ate_on, est, _ = _run("harsh", LAG_S, enabled=True, output_clock="odometry")
    true_odom = stamps["lidar"]["lag_s"] - stamps["odometry"]["lag_s"] + LAG_S
    true_imu = stamps["lidar"]["lag_s"] + LAG_S
    assert none is None
    assert abs(est["odometry"]["lag_s"] - true_odom) < 0.01, est
    assert abs(est["imu"]["lag_s"] - true_imu) < 0.01, est
    assert est["odometry"]["updates"] > 30 and est["imu"]["updates"] > 30
    assert ate_off > 0.025  # 0.1 s at ~0.4 m/s, along the track
    assert ate_on < 0.4 * ate_off


def test_zero_lag_stays_near_zero():
    """The default car's stamps are on time: the estimate stays near 0 and fg's ATE is unchanged."""
    ate_off, _, _ = _run("default", 0.0, enabled=False)
    ate_on, est, _ = _run("default", 0.0, enabled=True)
    assert abs(est["odometry"]["lag_s"]) < 0.005, est
    assert abs(est["imu"]["lag_s"]) < 0.005, est
    assert abs(ate_on - ate_off) < 0.001
