"""Mapless fg with its default config on real recordings: robot_localization's test bags (odometry
+ IMU, final position within RL's tolerance of RL's expected one, path length within 3 % of the
odometry's) and the Freiburg logs without IMU (runs through, equals dead reckoning: a prefix of
each here (150 s); the full logs are in benchmarks/mapless.py)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from conftest import data_file
from fgloc import api
from fgloc.types import Trajectory

IMU_TF_BAG1 = ["base_link", "imu_link", "0", "-0.3", "0.52", "1.570796327", "0", "-1.570796327"]  # RL's ROS 1 test launch


def _odom_length(sensor_log) -> float:
    p = np.array([r.position for r in sensor_log.odom])
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


@pytest.mark.parametrize(
    "bag, odom_topic, tfs, final, tol",
    [
        # measured 0.0252 m (path 84.19 m, odometry 84.18 m); the IMU's absolute yaw carries the
        # heading (the Jackal's odometry reports 7x the gyro's rotation: warned, its yaw unused)
        ("test2.bag", "/jackal_velocity_controller/odom", [], (1.0206, 3.4292, 0.7419), 0.1383),
        # measured 0.327 m (path 359.14 m, odometry 358.80 m), 3D (the IMU's roll / pitch)
        ("test1.bag", "/husky_velocity_controller/odom", [IMU_TF_BAG1], (-40.0454, -76.9988, -2.6974), 1.0452),
    ],
)
def test_rl_bag_ends_within_rl_tolerance(bag, odom_topic, tfs, final, tol):
    sl = api.load_sensor_log(data_file("robot-localization-testbags", bag), odom_topic=odom_topic, imu_topic="/imu/data",
                             static_tf_words=tfs)
    r = api.localize(sl, "fg")
    traj = r.trajectory
    assert len(traj) == len(sl.odom)
    err = float(np.linalg.norm(traj.positions[-1] - np.array(final)))
    assert err < tol, (traj.positions[-1], err)
    assert abs(traj.path_length_m / _odom_length(sl) - 1.0) < 0.03
    assert not r.run.config["two_d"]  # the IMU's own roll / pitch make it 3D
    assert r.run.config["imu_check"]["gyro_ok"] and r.run.config["imu_check"]["accel_ok"]


@pytest.mark.parametrize("log, bag", [("aces", "aces.sort.bag"), ("intel", "intel.sort.bag"), ("fr079", "fr079.sort.bag"),
                                      ("mit-csail", "mit-csail.sort.bag")])
def test_freiburg_prefix_runs_and_equals_dead_reckoning(log, bag):
    sl = api.load_sensor_log(data_file(f"freiburg-{log}", bag))
    t_end = sl.odom[0].stamp_ns + 150 * 1_000_000_000  # the first 150 s
    sl = dataclasses.replace(sl, odom=[r for r in sl.odom if r.stamp_ns <= t_end], scans=[s for s in sl.scans if s.stamp_ns <= t_end])
    fg = api.localize(sl, "fg").trajectory
    dr = api.localize(sl, "odom").trajectory
    assert len(fg) == len(dr) == len(sl.scans)
    assert np.all(np.isfinite(fg.poses))
    # the graph without IMU is the odometry chain: the same poses (fg starts at the origin,
    # dead reckoning in the odometry's frame)
    d = np.linalg.norm(fg.relative_to_first().positions - dr.relative_to_first().positions, axis=1)
    assert d.max() < 0.01, d.max()
    assert isinstance(fg, Trajectory)
