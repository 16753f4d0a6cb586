"""The EKF core after robot_localization's FilterBase / Ekf (no ROS semantics).

The state has 15 entries (`STATE_NAMES`): position x y z and orientation roll pitch yaw in the
world frame, linear and angular velocity and linear acceleration in the body frame. The motion
model is robot_localization's omnidirectional one: the body velocity and half the acceleration
times dt, rotated into the world, move the position; the body rates, through the Euler-rate
matrix, move the angles; velocities integrate accelerations (`motion_model`,
`motion_jacobian`). Prediction adds `dt * process_noise_covariance`; correction is a Kalman
update on the variables a measurement's 15-boolean mask selects, with the Mahalanobis gate,
robot_localization's 1e-9 floor on measurement variances, and the Joseph form.

The measurements come from `fgloc.estimators.ekf_node` (ros_filter.cpp's part); the streaming
estimator and the method plug-in are `fgloc.estimators.ekf`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fgloc.estimators.rl_params import RL_INITIAL_COVARIANCE, RL_PROCESS_NOISE_DIAGONAL, STATE_NAMES, STATE_SIZE

__all__ = [
    "STATE_NAMES",
    "Ekf",
    "Measurement",
    "euler_rate_matrix",
    "motion_jacobian",
    "motion_model",
    "rotation_rpy",
    "rpy_of",
]

X, Y, Z, ROLL, PITCH, YAW, VX, VY, VZ, VROLL, VPITCH, VYAW, AX, AY, AZ = range(STATE_SIZE)
POSE = slice(0, 6)
TWIST = slice(6, 12)
ACCEL = slice(12, 15)
ANGLES = (ROLL, PITCH, YAW)
TWO_D = np.array([Z, ROLL, PITCH, VZ, VROLL, VPITCH, AZ])
MIN_VARIANCE = 1e-9  # robot_localization's floor on measurement variances
TWO_D_VARIANCE = 1e-6
NS = 1_000_000_000

_ANGLE_MASK = np.zeros(STATE_SIZE, bool)
_ANGLE_MASK[list(ANGLES)] = True
_EYE = np.eye(STATE_SIZE)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


# ---------------------------------------------------------------------------- kinematics


def rotation_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) (fixed-axis roll, pitch, yaw; tf2 setRPY), 3 x 3."""
    sr, cr, sp, cp, sy, cy = math.sin(roll), math.cos(roll), math.sin(pitch), math.cos(pitch), math.sin(yaw), math.cos(yaw)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def _rotation_partials(roll: float, pitch: float, yaw: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """dR/droll, dR/dpitch, dR/dyaw of `rotation_rpy`."""
    sr, cr, sp, cp, sy, cy = math.sin(roll), math.cos(roll), math.sin(pitch), math.cos(pitch), math.sin(yaw), math.cos(yaw)
    d_roll = np.array([
        [0.0, cy * sp * cr + sy * sr, -cy * sp * sr + sy * cr],
        [0.0, sy * sp * cr - cy * sr, -sy * sp * sr - cy * cr],
        [0.0, cp * cr, -cp * sr],
    ])
    d_pitch = np.array([
        [-cy * sp, cy * cp * sr, cy * cp * cr],
        [-sy * sp, sy * cp * sr, sy * cp * cr],
        [-cp, -sp * sr, -sp * cr],
    ])
    d_yaw = np.array([
        [-sy * cp, -sy * sp * sr - cy * cr, -sy * sp * cr + cy * sr],
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [0.0, 0.0, 0.0],
    ])
    return d_roll, d_pitch, d_yaw


def euler_rate_matrix(roll: float, pitch: float) -> np.ndarray:
    """E with (roll, pitch, yaw)' = E @ body angular velocity, 3 x 3."""
    sr, cr = math.sin(roll), math.cos(roll)
    cp = math.cos(pitch)
    tp = math.tan(pitch)
    return np.array([[1.0, sr * tp, cr * tp], [0.0, cr, -sr], [0.0, sr / cp, cr / cp]])


def rpy_of(R: np.ndarray) -> tuple[float, float, float]:
    """Fixed-axis roll, pitch, yaw of a rotation matrix (inverse of `rotation_rpy`)."""
    pitch = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    if abs(R[2, 0]) < 1.0 - 1e-12:
        roll = math.atan2(R[2, 1], R[2, 2])
        yaw = math.atan2(R[1, 0], R[0, 0])
    else:  # gimbal lock: put everything in yaw
        roll = 0.0
        yaw = math.atan2(-R[0, 1], R[1, 1])
    return roll, pitch, yaw


def motion_model(state: np.ndarray, dt: float) -> np.ndarray:
    """robot_localization's omnidirectional model: the state (15) after dt seconds (angles wrapped)."""
    r, p, yw = state[ROLL], state[PITCH], state[YAW]
    out = state.copy()
    R = rotation_rpy(r, p, yw)
    out[0:3] += R @ (state[VX:VZ + 1] * dt + 0.5 * state[AX:AZ + 1] * dt * dt)
    out[3:6] += euler_rate_matrix(r, p) @ state[VROLL:VYAW + 1] * dt
    out[VX:VZ + 1] += state[AX:AZ + 1] * dt
    for i in ANGLES:
        out[i] = _wrap(out[i])
    return out


def motion_jacobian(state: np.ndarray, dt: float) -> np.ndarray:
    """d motion_model / d state at `state` (15 x 15), wrapping aside."""
    r, p, yw = state[ROLL], state[PITCH], state[YAW]
    wr, wp, wy = state[VROLL], state[VPITCH], state[VYAW]
    R = rotation_rpy(r, p, yw)
    E = euler_rate_matrix(r, p)
    u = state[VX:VZ + 1] * dt + 0.5 * state[AX:AZ + 1] * dt * dt
    d_roll, d_pitch, d_yaw = _rotation_partials(r, p, yw)
    J = np.eye(STATE_SIZE)
    J[0:3, 3] = d_roll @ u
    J[0:3, 4] = d_pitch @ u
    J[0:3, 5] = d_yaw @ u
    J[0:3, VX:VZ + 1] = R * dt
    J[0:3, AX:AZ + 1] = R * (0.5 * dt * dt)
    sr, cr, cp = math.sin(r), math.cos(r), math.cos(p)
    tp, sec2 = math.tan(p), 1.0 / (cp * cp)
    # angles: d(E w)/d roll, d(E w)/d pitch
    J[3, 3] += (cr * tp * wp - sr * tp * wy) * dt
    J[4, 3] += (-sr * wp - cr * wy) * dt
    J[5, 3] += (cr * wp - sr * wy) / cp * dt
    J[3, 4] += (sr * wp + cr * wy) * sec2 * dt
    J[5, 4] += (sr * wp + cr * wy) * tp / cp * dt
    J[3:6, VROLL:VYAW + 1] = E * dt
    J[VX:VZ + 1, AX:AZ + 1] = np.eye(3) * dt
    return J


# ---------------------------------------------------------------------------- filter core


@dataclass(slots=True)
class Measurement:
    """One measurement in state space: values (15; unused entries ignored), covariance
    (15 x 15), which entries it measures (15 bools), its Mahalanobis gate (sigmas) and stamp."""

    stamp_ns: int
    values: np.ndarray
    covariance: np.ndarray
    mask: np.ndarray
    threshold: float = math.inf
    source: str = ""

    def __lt__(self, other: "Measurement") -> bool:  # heap order: stamp, then arrival
        return self.stamp_ns < other.stamp_ns


class Ekf:
    """The 15-state EKF core: `predict(dt)`, `correct(...)`, `state`, `covariance`.

    `process_measurement` is robot_localization's FilterBase::processMeasurement: the first
    measurement initialises the entries it measures; later ones predict to their stamp (when
    forward in time) and correct."""

    def __init__(
        self,
        process_noise: np.ndarray | None = None,
        initial_covariance: np.ndarray | None = None,
        *,
        dynamic_process_noise: bool = False,
    ) -> None:
        self.process_noise = np.diag(RL_PROCESS_NOISE_DIAGONAL) if process_noise is None else np.array(process_noise, float)
        self.state = np.zeros(STATE_SIZE)
        self.covariance = (RL_INITIAL_COVARIANCE * np.eye(STATE_SIZE)) if initial_covariance is None else np.array(initial_covariance, float)
        self.dynamic_process_noise = dynamic_process_noise
        self.initialized = False
        self.last_stamp_ns: int | None = None
        self.rejected = 0  # measurements the Mahalanobis gate refused
        self.updates = 0

    def copy(self) -> "Ekf":
        other = Ekf(self.process_noise, self.covariance, dynamic_process_noise=self.dynamic_process_noise)
        other.state = self.state.copy()
        other.initialized, other.last_stamp_ns = self.initialized, self.last_stamp_ns
        return other

    def _noise(self) -> np.ndarray:
        if not self.dynamic_process_noise:
            return self.process_noise
        Q = self.process_noise.copy()
        speed = float(np.linalg.norm(self.state[TWIST]))  # robot_localization: scale the pose block by |twist|^2
        Q[POSE, POSE] *= speed * speed
        return Q

    def predict(self, dt: float) -> None:
        """Project state and covariance dt seconds ahead: P = J P J' + dt Q."""
        J = motion_jacobian(self.state, dt)
        Q = self._noise()
        self.state = motion_model(self.state, dt)
        self.covariance = J @ self.covariance @ J.T + dt * Q

    def correct(self, values: np.ndarray, covariance: np.ndarray, mask: np.ndarray, threshold: float = math.inf) -> bool:
        """Kalman update with the entries `mask` selects (NaN / inf values are left out).
        Returns False when the Mahalanobis gate rejects the measurement."""
        idx = np.flatnonzero(mask & np.isfinite(values))
        if not len(idx):
            return True
        z = values[idx]
        Rm = covariance[np.ix_(idx, idx)].copy()
        d = np.abs(np.diag(Rm))
        np.fill_diagonal(Rm, np.maximum(d, MIN_VARIANCE))
        P = self.covariance
        PHt = P[:, idx]  # 15 x m
        S_inv = np.linalg.inv(PHt[idx, :] + Rm)
        innovation = z - self.state[idx]
        ang = _ANGLE_MASK[idx]
        if ang.any():
            innovation[ang] = (innovation[ang] + math.pi) % (2.0 * math.pi) - math.pi
        if math.isfinite(threshold) and float(innovation @ S_inv @ innovation) >= threshold * threshold:
            self.rejected += 1
            return False
        K = PHt @ S_inv  # 15 x m
        self.state = self.state + K @ innovation
        G = _EYE.copy()
        G[:, idx] -= K
        self.covariance = G @ P @ G.T + K @ Rm @ K.T
        self.state[3:6] = (self.state[3:6] + math.pi) % (2.0 * math.pi) - math.pi
        self.updates += 1
        return True

    def initialize(self, state: np.ndarray, covariance: np.ndarray, stamp_ns: int, mask: np.ndarray | None = None) -> None:
        """Set the entries `mask` selects (all when None) and their covariance; the filter is
        then initialised at `stamp_ns`."""
        m = np.ones(STATE_SIZE, bool) if mask is None else mask
        self.state[m] = state[m]
        self.covariance[np.ix_(m, m)] = covariance[np.ix_(m, m)]
        self.initialized = True
        self.last_stamp_ns = stamp_ns

    def process_measurement(self, meas: Measurement) -> bool:
        """Initialise, or predict to the measurement's stamp and correct; False when the gate
        rejected it."""
        if not self.initialized:
            self.initialize(meas.values, meas.covariance, meas.stamp_ns, meas.mask)
            return True
        assert self.last_stamp_ns is not None
        delta = meas.stamp_ns - self.last_stamp_ns
        if delta > 0:
            self.predict(delta / NS)
        accepted = self.correct(meas.values, meas.covariance, meas.mask, meas.threshold)
        if delta >= 0:
            self.last_stamp_ns = meas.stamp_ns
        return accepted
