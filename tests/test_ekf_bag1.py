"""EKF on robot_localization's test1.bag in 3D mode (Husky, tilted IMU, no /tf in the bag)."""

from __future__ import annotations

import numpy as np
import yaml

from conftest import data_file
from fgloc import api
from fgloc.estimators import ekf
from fgloc.method_config import load_rl_params
from fgloc.types import rpy_from_matrix

# RL's expected final position for its bag1 EKF test, and the tolerance (SOURCE.md)
BAG1_FINAL = np.array([-40.0454, -76.9988, -2.6974])
BAG1_TOLERANCE_M = 1.0452
# the IMU mount of RL's ROS 1 test launch (static_transform_publisher x y z yaw pitch roll =
# 0 -0.3 0.52 -pi/2 0 pi/2: "rotated +90 deg about X, then -90 deg about Z"), in
# --static-tf order (x y z roll pitch yaw)
IMU_TF = ["base_link", "imu_link", "0", "-0.3", "0.52", "1.570796327", "0", "-1.570796327"]

ODOM = [False] * 6 + [True, True, True] + [False] * 6
IMU = [False, False, False, True, True, True, False, False, False, True, True, False, True, True, True]
Q = [0.05, 0.05, 0.06, 0.03, 0.03, 0.06, 0.025, 0.025, 0.04, 0.01, 0.01, 0.02, 0.01, 0.01, 0.015]


def test_bag1_3d_ends_within_rl_tolerance(tmp_path):
    params = {
        "frequency": 30.0, "sensor_timeout": 0.1, "two_d_mode": False, "map_frame": "map",
        "odom_frame": "odom", "base_link_frame": "base_link", "world_frame": "odom",
        "transform_time_offset": 0.0, "transform_timeout": 0.0,
        "odom0": "/husky_velocity_controller/odom", "imu0": "/imu/data",
        "odom0_config": ODOM, "imu0_config": IMU, "odom0_differential": False, "imu0_differential": False,
        "odom0_relative": False, "imu0_relative": False, "imu0_remove_gravitational_acceleration": True,
        "print_diagnostics": True, "odom0_queue_size": 10, "imu0_queue_size": 10, "debug": False,
        "process_noise_covariance": Q, "initial_estimate_covariance": [1e-9] * 15,
        "static_tfs": [IMU_TF],  # fgloc's extension: the transform the test launch publishes
    }
    path = tmp_path / "bag1.yaml"
    path.write_text(yaml.safe_dump({"test_ekf_localization_node_bag1_ekf": {"ros__parameters": params}}))
    cfg = load_rl_params(path)
    bag = data_file("robot-localization-testbags", "test1.bag")
    sensor_log = api.load_sensor_log(bag, input_cfg=ekf.config_input(cfg), require=ekf.REQUIRES)
    assert "imu_link" in sensor_log.extrinsics
    traj = api.localize(sensor_log, "ekf", config=cfg).trajectory
    error = float(np.linalg.norm(traj.positions[-1] - BAG1_FINAL))
    assert error < BAG1_TOLERANCE_M, (traj.positions[-1], error)
    # 3D mode: the trajectory carries z, roll and pitch
    rpy = rpy_from_matrix(traj.poses)
    assert np.ptp(traj.positions[:, 2]) > 1.0
    assert np.abs(rpy[:, 0]).max() > 0.01 and np.abs(rpy[:, 1]).max() > 0.01
