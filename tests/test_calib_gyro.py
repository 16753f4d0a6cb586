"""Gyro scale factor / axis misalignment (fgloc.calib.gyro, the paper's section 2) on a simulated
multi-orientation recording with a known gyro error, and its application by Calibration.apply."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fgloc.calib import Calibration, ImuCalibration, calibrate
from fgloc.calib.gyro import fit_gyro_matrix
from fgloc.errors import DataError
from fgloc.types import ImuRecord, SensorLog

G = 9.80665
# the gyro's true error: omega_meas = M @ omega_true + bias, scale +3 % / -2 % / +4 % and
# axes off by ~0.5-1 deg; the calibration must find C = M^-1
M_TRUE = np.array([[1.03, 0.010, -0.008], [0.015, 0.98, 0.012], [-0.006, 0.018, 1.04]])
BIAS = np.array([0.004, -0.003, 0.005])


def tumble(seed: int = 0, n_orient: int = 14, rate_hz: float = 200.0, gyro_noise: float = 0.002, accel_noise: float = 0.02):
    """Static 2 s, turn 1.5 s about a random axis at a smooth rate, repeated; IMU in its frame."""
    rng = np.random.default_rng(seed)
    dt = 1.0 / rate_hz
    R = np.eye(3)  # world <- imu
    recs, t = [], 0.0

    def emit(omega_true: np.ndarray) -> None:
        nonlocal t
        w = M_TRUE @ omega_true + BIAS + rng.normal(0, gyro_noise, 3)
        a = R.T @ np.array([0.0, 0.0, G]) + rng.normal(0, accel_noise, 3)
        recs.append(ImuRecord(int(round(t * 1e9)), w, a, frame_id="imu_link"))
        t += dt

    for _ in range(n_orient):
        for _ in range(int(2.0 * rate_hz)):
            emit(np.zeros(3))
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        angle = rng.uniform(1.0, 2.0)
        n = int(1.5 * rate_hz)
        for i in range(n):
            rate = angle * (np.pi / 2) * np.sin(np.pi * (i + 0.5) / n) / 1.5  # integrates to `angle`
            omega = axis * rate
            emit(omega)
            R = R @ Rotation.from_rotvec(omega * dt).as_matrix()
    for _ in range(int(2.0 * rate_hz)):
        emit(np.zeros(3))
    return recs


def test_fit_recovers_known_scale_and_misalignment():
    recs = tumble()
    fit = fit_gyro_matrix(recs)
    C_true = np.linalg.inv(M_TRUE)
    err = np.abs(fit.matrix - C_true).max()
    assert err < 0.004, (fit.matrix, C_true)
    np.testing.assert_allclose(fit.scale, np.linalg.norm(C_true, axis=0), atol=0.004)
    assert fit.turns == 14  # 15 static stretches
    assert fit.residual_deg < 0.3 * fit.residual_before_deg and fit.residual_deg < 0.5


def test_calibrate_writes_the_matrix_and_apply_corrects_the_gyro(tmp_path):
    recs = tumble(seed=1)
    log = SensorLog("tumble", imu=recs)
    run = calibrate(log, ["gyro-scale"])
    cal = run.calibration
    assert cal.imu.gyro_matrix is not None and any("gyro-scale" in line for line in run.lines)
    # the static stretches' mean rate is the bias: measured - bias, then the matrix, is the truth
    corrected = cal.apply(log)
    w_meas = np.array([r.angular_velocity for r in recs[::50]])
    w_true = np.linalg.solve(M_TRUE, (w_meas - BIAS).T).T
    w_corr = np.array([r.angular_velocity for r in corrected.imu[::50]])
    assert np.abs(w_corr - w_true).max() < 0.03  # rad/s, at rates up to ~2 rad/s (noise 0.002)
    assert np.abs(w_meas - w_true).max() > 0.05  # the uncorrected gyro is visibly off
    # the file round-trips
    from fgloc.calib import read_calibration, write_calibration

    path = write_calibration(cal, tmp_path / "cal.yaml")
    assert np.allclose(read_calibration(path).imu.gyro_matrix, cal.imu.gyro_matrix)


def test_identity_without_matrix_and_too_few_orientations_is_an_error():
    recs = tumble(n_orient=3)
    with pytest.raises(DataError, match="static orientations"):
        fit_gyro_matrix(recs)
    cal = Calibration(imu=ImuCalibration(gyro_bias_rad_s=tuple(BIAS)))
    out = cal.apply(SensorLog("x", imu=recs[:5]))
    np.testing.assert_allclose(out.imu[0].angular_velocity, recs[0].angular_velocity - BIAS)
