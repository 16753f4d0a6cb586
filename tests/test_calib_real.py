"""The IMU static procedure on the real IMUs of robot_localization's test bags
(../shared/data/robot-localization-testbags; SOURCE.md there)."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import data_file, run_cli
from fgloc.calib import calibrate, read_calibration
from fgloc.errors import DataError
from fgloc.io import read_log
from fgloc.io.frames import StaticTransform

IMU_AT_BASE = StaticTransform.from_words(["base_link", "imu_link", "0", "0", "0", "0", "0", "0"])


def _imu_log(name: str):
    return read_log(
        data_file("robot-localization-testbags", name), imu_topic="/imu/data", static_tfs=[IMU_AT_BASE], require=("imu",)
    )


def test_test1_husky_has_one_short_static_stretch():
    sl = _imu_log("test1.bag")
    with pytest.raises(DataError, match="the longest is 2.0 s at 244.0 s"):
        calibrate(sl, ["imu-static"])  # 10 s wanted by default
    run = calibrate(sl, ["imu-static"], min_static_s=1.0)
    w = run.imu.window
    assert 243.0 <= w.start_s <= 245.0 and 1.5 <= w.duration_s <= 3.0
    # a bias-compensated IMU (orientation filled by its own filter): |bias| well under 0.1 deg/s
    assert np.linalg.norm(run.imu.gyro_bias_rad_s) < np.radians(0.1)
    # gravity is along +y of imu_link: the zero static transform is not the real mounting, so
    # only the bias along gravity is observable, and |a| is local gravity within 0.05 m/s^2
    assert run.imu.accel_observable == "along_gravity"
    assert abs(run.imu.up_in_imu[1]) > 0.99
    assert abs(np.linalg.norm(run.imu.accel_mean_mps2) - 9.80665) < 0.05


def test_test2_jackal_never_stands_still():
    sl = _imu_log("test2.bag")
    with pytest.raises(DataError, match="never reports standing still"):
        calibrate(sl, ["imu-static"], min_static_s=1.0)


def test_cli_calibrate_real_bag(tmp_path):
    out = tmp_path / "husky.yaml"
    result = run_cli(
        "calibrate", data_file("robot-localization-testbags", "test1.bag"), "--out", out, "--imu-static",
        "--min-static", "1", "--imu-topic", "/imu/data", "--static-tf", "base_link", "imu_link", "0", "0", "0", "0", "0", "0",
    )
    assert result.code == 0, result.stderr
    cal = read_calibration(out)
    assert cal.odometry is None and cal.imu.frame_id == "imu_link"
    assert cal.imu.static_start_s == pytest.approx(244.0, abs=1.0)
