"""The mapless graph's IMU checks (fgloc.estimators.graph.imu_check): a wrongly-signed or
mis-scaled IMU is detected, warned about and dropped, and the track stays with the odometry;
noise densities from the message, --calib, or the config, floored by the data's scatter."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from fgloc.api import localize
from fgloc.calib import Calibration, ImuCalibration
from fgloc.estimators.graph.config import ImuNoise
from fgloc.estimators.graph.imu_check import densities_from, diff_scatter_sd, orientation_sigmas
from fgloc.eval import evaluate_trajectory
from fgloc.sim import simulate_records
from fgloc.types import ImuRecord, SensorLog


@pytest.fixture(scope="module")
def curve():
    return simulate_records(world="office", route="curve", seed=0)


def _run(sim, transform=None):
    imu = sim.imu if transform is None else [transform(r) for r in sim.imu]
    log = SensorLog("sim", odom=sim.odom, imu=imu, scans=sim.scans, extrinsics=sim.extrinsics)
    r = localize(log, "fg")
    ev = evaluate_trajectory(sim.groundtruth, r.trajectory, align_start=True)
    return r.run.config["imu_check"], log.warnings, ev


def test_clean_imu_passes_and_beats_dead_reckoning(curve):
    check, warnings, ev = _run(curve)
    assert check["accel_ok"] and check["gyro_ok"] and check["odom_yaw_ok"], check
    assert check["imu_from_keyframe"] == 0 and not any("IMU check" in w for w in warnings)
    dr = evaluate_trajectory(curve.groundtruth, localize(SensorLog("sim", odom=curve.odom, scans=curve.scans), "odom").trajectory,
                             align_start=True)
    assert ev.ate.rmse < 0.5 * dr.ate.rmse, (ev.ate.rmse, dr.ate.rmse)


@pytest.mark.parametrize(
    "name, transform, sensor, needle",
    [
        ("accelerometer in g", lambda r: dataclasses.replace(r, linear_acceleration=r.linear_acceleration / 9.80665), "accel_ok", "not gravity"),
        ("accelerometer sign", lambda r: dataclasses.replace(r, linear_acceleration=-r.linear_acceleration), "accel_ok", "sign"),
        ("gyro sign", lambda r: dataclasses.replace(r, angular_velocity=-r.angular_velocity), "gyro_ok", "gyro turned"),
        ("gyro in deg/s", lambda r: dataclasses.replace(r, angular_velocity=np.degrees(r.angular_velocity)), "gyro_ok", "gyro turned"),
    ],
)
def test_faulty_imu_is_detected_and_dropped(curve, name, transform, sensor, needle):
    check, warnings, ev = _run(curve, transform)
    assert not check[sensor], (name, check)
    lines = [w for w in warnings if "IMU check" in w]
    assert len(lines) == 1 and needle in lines[0], (name, warnings)
    # the track did not diverge: dead reckoning's error at most (the odometry carries it)
    dr = evaluate_trajectory(curve.groundtruth, localize(SensorLog("sim", odom=curve.odom, scans=curve.scans), "odom").trajectory,
                             align_start=True)
    assert ev.position_error_m.max() < 1.5 * dr.position_error_m.max() + 0.05, (name, ev.position_error_m.max(), dr.position_error_m.max())


def test_densities_message_calib_config_and_scatter():
    rec = ImuRecord(0, np.zeros(3), np.zeros(3), angular_velocity_covariance=np.eye(3) * 1e-4,
                    linear_acceleration_covariance=np.zeros((3, 3)))
    d = densities_from(ImuNoise(), rec, 100.0)
    assert d.source["gyro"] == "message" and d.gyro[0] == pytest.approx(0.01 / 10.0)
    assert d.source["accel"] == "config" and d.accel[0] == ImuNoise().accel_noise_mps2_sqrt_hz  # zeros: unknown
    cal = Calibration(imu=ImuCalibration(gyro_arw_rad_sqrt_s=(2e-4, 2e-4, 3e-4), gyro_bias_instability_rad_s=(1e-4, 1e-4, 1e-4),
                                         static_duration_s=90.0))
    d2 = densities_from(ImuNoise(), rec, 100.0, cal)
    assert d2.source["gyro"] == "calib" and d2.gyro[2] == pytest.approx(3e-4)
    assert d2.gyro_walk == pytest.approx(1e-4 * np.sqrt(2.0 / 10.0))
    # the data scatter 0.2 per sample at 100 Hz -> 0.02 / sqrt(Hz) beats a claimed 0.001
    rng = np.random.default_rng(0)
    sd = diff_scatter_sd(rng.normal(0.0, 0.2, (2000, 3)) + np.linspace(0, 5, 2000)[:, None])
    np.testing.assert_allclose(sd, 0.2, rtol=0.08)
    f = d.floored(sd, sd, 100.0)
    assert f.source["gyro"] == "scatter" and f.gyro[0] == pytest.approx(sd[0] / 10.0)


def test_orientation_sigmas_fill_unknown_axes():
    rec = ImuRecord(0, np.zeros(3), np.zeros(3), orientation=np.array([0, 0, 0, 1.0]),
                    orientation_covariance=np.diag([0.0, 0.0, 2.5e-5]))
    s = orientation_sigmas(rec, ImuNoise())
    np.testing.assert_allclose(s, [ImuNoise().orientation_sigma_rad[0], ImuNoise().orientation_sigma_rad[1], 0.005])
