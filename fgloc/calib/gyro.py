"""Gyro scale factor and axis misalignment (the paper's section 2: "an optimisation for scale
factor and axis misalignment" after the accelerometer): the multi-position method without
external equipment (as in Tedaldi, Pretto & Menegatti, ICRA 2014).

The IMU is held still in several orientations, turned between them. In each static stretch the
(calibrated) accelerometer gives the gravity direction in the IMU frame; the gyro, corrected by
the model, integrated over the turn between two stretches must carry the first direction onto
the second. Model: omega_true = C @ (omega_meas - bias), C a 3 x 3 matrix (scale factors and
axis misalignment; C = I is a perfect gyro); fitted by least squares over every turn.

Rotations about the gravity direction leave it unchanged, so each turn must tilt the IMU (a
ground robot turning on the floor observes no scale this way; its yaw scale comes from a 360 deg
turn of known angle). `fit_gyro_matrix` says how well each axis was excited."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from fgloc.errors import DataError
from fgloc.types import ImuRecord

__all__ = ["GyroFit", "fit_gyro_matrix", "static_stretches"]

log = logging.getLogger(__name__)


@dataclass(slots=True)
class GyroFit:
    matrix: np.ndarray  # 3 x 3: omega_true = matrix @ (omega_meas - bias)
    scale: np.ndarray  # 3, column norms of the matrix (1 = no scale error)
    misalignment_deg: np.ndarray  # 3, angle of each corrected axis from the IMU's nominal axis
    residual_deg: float  # rms gravity-direction misfit after the fit
    residual_before_deg: float  # ... with the matrix = identity
    turns: int
    excitation_rad: np.ndarray  # 3, total rotation about each IMU axis over the turns


def static_stretches(records: list[ImuRecord], *, window_s: float = 0.5, gyro_still_rad_s: float = 0.02,
                     min_duration_s: float = 1.0) -> list[tuple[int, int]]:
    """Index ranges [start, stop) where the IMU is still: windows whose gyro norm stays below
    gyro_still_rad_s (a turning IMU far exceeds it; the bias is far below it on any MEMS)."""
    t = np.array([r.stamp_ns for r in records], dtype=np.int64) * 1e-9
    w = np.linalg.norm(np.array([r.angular_velocity for r in records]), axis=1)
    still = w < gyro_still_rad_s
    out, start = [], None
    for i, s in enumerate(np.append(still, False)):
        if s and start is None:
            start = i
        elif not s and start is not None:
            if t[i - 1] - t[start] >= max(min_duration_s, window_s):
                out.append((start, i))
            start = None
    return out


def _rotation(C: np.ndarray, omega: np.ndarray, dt: np.ndarray) -> np.ndarray:
    """Orientation change (3 x 3, start <- end) over a stretch of corrected rates (n x 3)."""
    from scipy.spatial.transform import Rotation

    rv = (omega @ C.T) * dt[:, None]  # n x 3 rotation increments
    R = np.eye(3)
    for r in Rotation.from_rotvec(rv).as_matrix():
        R = R @ r
    return R


def fit_gyro_matrix(records: list[ImuRecord], gyro_bias: np.ndarray | None = None, *, min_turns: int = 6,
                    stretches: list[tuple[int, int]] | None = None) -> GyroFit:
    """Fit C from a multi-orientation recording (static stretches separated by turns)."""
    if len(records) < 10:
        raise DataError("too few IMU samples for the gyro scale / misalignment fit", "imu")
    st = static_stretches(records) if stretches is None else stretches
    if len(st) < min_turns + 1:
        raise DataError(f"the gyro scale / misalignment fit needs {min_turns + 1} static orientations with turns between; found {len(st)}", "imu")
    t = np.array([r.stamp_ns for r in records], dtype=np.int64) * 1e-9
    w = np.array([r.angular_velocity for r in records], dtype=float)  # n x 3
    a = np.array([r.linear_acceleration for r in records], dtype=float)
    bias = np.zeros(3) if gyro_bias is None else np.asarray(gyro_bias, dtype=float)
    if gyro_bias is None:  # the static stretches' mean rate
        bias = np.concatenate([w[i0:i1] for i0, i1 in st]).mean(axis=0)
    ups = [a[i0:i1].mean(axis=0) for i0, i1 in st]
    ups = [u / np.linalg.norm(u) for u in ups]
    turns = []
    for (i0, i1), (j0, _), u0, u1 in zip(st[:-1], st[1:], ups[:-1], ups[1:]):
        sl = slice(i1 - 1, j0 + 1)  # the turn, from the last still sample to the first still one again
        dt = np.diff(t[sl])
        turns.append((w[sl][:-1] - bias, dt, u0, u1))
    excitation = sum(np.abs(om * dt[:, None]).sum(axis=0) for om, dt, _, _ in turns)

    def residual(p: np.ndarray) -> np.ndarray:
        C = p.reshape(3, 3)
        res = []
        for om, dt, u0, u1 in turns:
            R = _rotation(C, om, dt)  # frame at the start <- frame at the end
            res.append(R.T @ u0 - u1)  # gravity of the first stretch seen from the end frame
        return np.concatenate(res)

    before = residual(np.eye(3).ravel())
    sol = least_squares(residual, np.eye(3).ravel(), x_scale=0.1)
    C = sol.x.reshape(3, 3)
    scale = np.linalg.norm(C, axis=0)
    mis = np.degrees(np.arccos(np.clip(np.abs(np.diag(C)) / scale, -1.0, 1.0)))

    def rms_deg(r: np.ndarray) -> float:
        return float(np.degrees(np.sqrt(np.mean(np.sum(r.reshape(-1, 3) ** 2, axis=1)))))

    return GyroFit(C, scale, mis, rms_deg(sol.fun), rms_deg(before), len(turns), excitation)
