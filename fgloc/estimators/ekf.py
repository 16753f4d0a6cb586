"""EKF after robot_localization's `ekf_node` (the mapless baseline the paper ran).

The state has 15 entries (`STATE_NAMES`): position x y z and orientation roll pitch yaw in the
world frame, linear and angular velocity and linear acceleration in the body frame. The motion
model is robot_localization's omnidirectional one: the body velocity and half the acceleration
times dt, rotated into the world, move the position; the body rates, through the Euler-rate
matrix, move the angles; velocities integrate accelerations (`motion_model`,
`motion_jacobian`). Prediction adds `dt * process_noise_covariance`; correction is a Kalman
update on the variables a measurement's 15-boolean `*_config` vector selects, with the
Mahalanobis gate (`*_rejection_threshold`), robot_localization's 1e-9 floor on measurement
variances, and the Joseph form.

`Ekf` is the reusable filter core (predict / correct / state / covariance), free of ROS
semantics. `RlEkf` adds what ros_filter.cpp does around it: measurements from odometry and IMU
records transformed through the sensor extrinsics (lever arms included), `two_d_mode`,
`*_differential`, `*_relative`, `imu0_remove_gravitational_acceleration`, IMU orientation
ignored when orientation_covariance[0] == -1, and the filter cycle at `frequency`: at each cycle
time every queued measurement up to that time is processed in stamp order (predict to its
stamp, correct), and with no measurement for `sensor_timeout` the filter predicts alone.

Outputs (the fgloc contract): one estimate per scan stamp (per odometry stamp when the log has
no scans): the filter state, predicted from its last measurement to that stamp, in the world
frame (`odom`; with an initial pose the map, as robot_localization's set_pose). The covariance
is the 6 x 6 pose block (x y z roll pitch yaw; rows z, roll, pitch zero in two_d_mode).

Odometry whose twist is zero in the whole log while its pose moves (the Freiburg logs): the
twist entries of odom0_config are fused as a differential pose instead (robot_localization's
`odom0_differential`, which turns pose changes into a velocity measurement). Zero covariances
are floored at 1e-9 in the update, as robot_localization does.
"""

from __future__ import annotations

import heapq
import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fgloc.errors import ConfigError, DataError
from fgloc.estimators.base import Estimate, Estimator
from fgloc.estimators.rl_params import STATE_NAMES, STATE_SIZE, RlParams, SensorParams, load_rl_params, planar_defaults
from fgloc.types import ImuRecord, OdomRecord, Record, ScanRecord, rotation_from_quat

__all__ = [
    "DESCRIPTION",
    "MAP",
    "REQUIRES",
    "STATE_NAMES",
    "Ekf",
    "EkfEstimator",
    "Measurement",
    "RlEkf",
    "build",
    "config_input",
    "euler_rate_matrix",
    "load_config",
    "motion_jacobian",
    "motion_model",
    "rotation_rpy",
    "rpy_of",
]

log = logging.getLogger(__name__)

DESCRIPTION = "EKF of odometry + IMU after robot_localization's ekf_node (mapless)"
REQUIRES = ("odom",)
MAP = "none"

X, Y, Z, ROLL, PITCH, YAW, VX, VY, VZ, VROLL, VPITCH, VYAW, AX, AY, AZ = range(STATE_SIZE)
POSE = slice(0, 6)
TWIST = slice(6, 12)
ACCEL = slice(12, 15)
ANGLES = (ROLL, PITCH, YAW)
TWO_D = np.array([Z, ROLL, PITCH, VZ, VROLL, VPITCH, AZ])
MIN_VARIANCE = 1e-9  # robot_localization's floor on measurement variances
TWO_D_VARIANCE = 1e-6
NS = 1_000_000_000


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
        from fgloc.estimators.rl_params import RL_INITIAL_COVARIANCE, RL_PROCESS_NOISE_DIAGONAL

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

    def process_measurement(self, meas: Measurement) -> None:
        if not self.initialized:
            self.initialize(meas.values, meas.covariance, meas.stamp_ns, meas.mask)
            return
        assert self.last_stamp_ns is not None
        delta = meas.stamp_ns - self.last_stamp_ns
        if delta > 0:
            self.predict(delta / NS)
        self.correct(meas.values, meas.covariance, meas.mask, meas.threshold)
        if delta >= 0:
            self.last_stamp_ns = meas.stamp_ns


# ---------------------------------------------------------------------------- robot_localization's node


def _pose_matrix(position: np.ndarray, quat: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    q = np.asarray(quat, float)
    if np.any(q != 0.0):
        T[:3, :3] = rotation_from_quat(q)
    T[:3, 3] = position
    return T


def _rot6(R: np.ndarray) -> np.ndarray:
    out = np.zeros((6, 6))
    out[:3, :3] = R
    out[3:, 3:] = R
    return out


def _rotate_mask(R: np.ndarray, flags: np.ndarray) -> np.ndarray:
    """robot_localization's update-mask rotation: rows of R diag(flags) with any weight."""
    return (np.abs(R) @ flags.astype(float)) >= 1e-6


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """3-vector cross product (np.cross costs ~20 us per call)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


_ANGLE_MASK = np.zeros(STATE_SIZE, bool)
_ANGLE_MASK[list(ANGLES)] = True
_EYE = np.eye(STATE_SIZE)


class RlEkf:
    """ros_filter.cpp around `Ekf`: turns odometry / IMU records into measurements, queues them
    and runs the filter cycle at the configured frequency.

    `extrinsics` maps a sensor frame to its 4 x 4 pose in the base frame."""

    def __init__(
        self,
        params: RlParams,
        extrinsics: dict[str, np.ndarray] | None = None,
        *,
        base_frame: str = "base_link",
        odom_twist_as_differential: bool = False,
        initial_pose: tuple[float, float, float] | None = None,
    ) -> None:
        self.params = params
        self.extrinsics = dict(extrinsics or {})
        self.base_frame = base_frame
        self.filter = Ekf(params.process_noise_covariance, params.initial_estimate_covariance,
                          dynamic_process_noise=params.dynamic_process_noise_covariance)
        self.period_ns = max(1, int(round(NS / params.frequency)))
        self.timeout_ns = int(round(params.sensor_timeout_s * NS))
        self.g = params.gravitational_acceleration
        self.two_d = params.two_d_mode
        self._queue: list[tuple[int, int, Measurement]] = []
        self._seq = 0
        self._next_cycle_ns: int | None = None
        self._last_diff_ns: int | None = None
        self._last_rates = np.zeros(3)
        self.angular_acceleration = np.zeros(3)
        self._previous: dict[str, tuple[np.ndarray, np.ndarray, int]] = {}  # differential: pose, cov, stamp
        self._initial: dict[str, np.ndarray] = {}  # relative: first pose
        self._last_stamp: dict[str, int] = {}
        self.cycles = 0
        self.dropped_old = 0
        self.initial_pose = initial_pose
        self._odom_anchor: np.ndarray | None = None  # map <- odom for absolute odometry poses when started at an initial pose
        odom = params.odom
        if odom is not None and odom_twist_as_differential:
            odom = SensorParams(**{f: getattr(odom, f) for f in SensorParams.__slots__})
            cfg = odom.config.copy()
            cfg[POSE] |= cfg[TWIST]
            cfg[TWIST] = False
            odom.config, odom.differential, odom.relative = cfg, True, False
        self.odom = odom
        self.imu = params.imu

    # -- measurement preparation (ros_filter.cpp prepare*) --------------------------------

    def _enqueue(self, values, cov, mask, threshold, stamp_ns, source) -> None:
        if self.two_d:
            values[TWO_D] = 0.0
            cov[TWO_D, TWO_D] = TWO_D_VARIANCE
            mask[TWO_D] = True
        m = Measurement(stamp_ns, values, cov, mask, threshold, source)
        self._seq += 1
        heapq.heappush(self._queue, (stamp_ns, self._seq, m))

    def _accept(self, topic: str, stamp_ns: int) -> bool:
        last = self._last_stamp.get(topic)
        if last is not None and stamp_ns < last:
            self.dropped_old += 1
            return False
        self._last_stamp[topic] = stamp_ns
        return True

    def _twist_measurement(self, topic, linear, angular, cov6, flags, R, origin, threshold, stamp_ns) -> None:
        """prepareTwist: a twist in a sensor frame (rotation R, origin in base) -> base frame."""
        mask = np.zeros(STATE_SIZE, bool)
        mask[VX:VZ + 1] = _rotate_mask(R, flags[VX:VZ + 1])
        mask[VROLL:VYAW + 1] = _rotate_mask(R, flags[VROLL:VYAW + 1])
        rates = self.filter.state[VROLL:VYAW + 1]
        values = np.zeros(STATE_SIZE)
        values[VX:VZ + 1] = R @ linear + _cross(origin, rates)
        values[VROLL:VYAW + 1] = R @ angular
        cov = np.zeros((STATE_SIZE, STATE_SIZE))
        R6 = _rot6(R)
        cov[TWIST, TWIST] = R6 @ cov6 @ R6.T
        self._enqueue(values, cov, mask, threshold, stamp_ns, topic)

    def _pose_measurement(self, topic, sensor: SensorParams, flags, pose: np.ndarray, cov6: np.ndarray,
                          stamp_ns: int, imu_mount: np.ndarray | None) -> None:
        """preparePose: an odometry pose (in the world frame) or an IMU orientation (imu_mount:
        the pose of the IMU frame in base)."""
        flags = flags.copy()
        if imu_mount is not None:
            roll_off, pitch_off, yaw_off = rpy_of(imu_mount[:3, :3])
            Ryaw = rotation_rpy(0.0, 0.0, yaw_off)
            flags[0:3] = _rotate_mask(Ryaw, flags[0:3])
            flags[3:6] = _rotate_mask(Ryaw, flags[3:6])
            R6 = _rot6(Ryaw)
            cov_rot = R6 @ cov6 @ R6.T
            r, p, y = rpy_of(pose[:3, :3])
            rpy = Ryaw @ np.array([_wrap(r - roll_off), _wrap(p - pitch_off), _wrap(y - yaw_off)])
            pose = np.eye(4)
            pose[:3, :3] = rotation_rpy(*rpy)
        else:
            cov_rot = cov6
        if sensor.differential:
            prev = self._previous.get(topic)
            self._previous[topic] = (pose, cov6 if imu_mount is None else cov6, stamp_ns)
            if prev is None:
                return
            prev_pose, prev_cov, prev_stamp = prev
            dt = (stamp_ns - prev_stamp) / NS
            if dt <= 0:
                return
            delta = np.linalg.inv(prev_pose) @ pose
            r, p, y = rpy_of(delta[:3, :3])
            twist_flags = np.zeros(STATE_SIZE, bool)
            twist_flags[TWIST] = flags[POSE]
            R6 = _rot6(rotation_rpy(0.0, 0.0, rpy_of(imu_mount[:3, :3])[2]) if imu_mount is not None else np.eye(3))
            cov_twist = (cov_rot + R6 @ prev_cov @ R6.T) * dt  # as robot_localization scales it
            self._twist_measurement(topic + "_twist", delta[:3, 3] / dt, np.array([r, p, y]) / dt, cov_twist,
                                    twist_flags, np.eye(3), np.zeros(3), sensor.twist_rejection_threshold, stamp_ns)
            return
        if sensor.relative:
            first = self._initial.setdefault(topic, pose)
            pose = np.linalg.inv(first) @ pose
        elif imu_mount is None and self._odom_anchor is not None:
            pose = self._odom_anchor @ pose
        values = np.zeros(STATE_SIZE)
        values[0:3] = pose[:3, 3]
        values[3:6] = rpy_of(pose[:3, :3])
        cov = np.zeros((STATE_SIZE, STATE_SIZE))
        cov[POSE, POSE] = cov_rot
        mask = np.zeros(STATE_SIZE, bool)
        mask[POSE] = flags[POSE]
        self._enqueue(values, cov, mask, sensor.pose_rejection_threshold, stamp_ns, topic)

    def add_odometry(self, rec: OdomRecord) -> None:
        s = self.odom
        if s is None:
            return
        flags = s.config
        if flags[POSE].any() and self._accept("odom0_pose", rec.stamp_ns):
            if self._odom_anchor is None and self.initial_pose is not None and not s.relative:
                from fgloc.types import matrix_from_planar

                self._odom_anchor = matrix_from_planar(*self.initial_pose) @ np.linalg.inv(_pose_matrix(rec.position, rec.orientation))
            self._pose_measurement("odom0_pose", s, flags, _pose_matrix(rec.position, rec.orientation),
                                   rec.pose_covariance, rec.stamp_ns, None)
        if flags[TWIST].any() and self._accept("odom0_twist", rec.stamp_ns):
            T = self.extrinsics.get(rec.child_frame_id, np.eye(4)) if rec.child_frame_id not in ("", self.base_frame) else np.eye(4)
            tw_flags = np.zeros(STATE_SIZE, bool)
            tw_flags[TWIST] = flags[TWIST]
            self._twist_measurement("odom0_twist", rec.linear_velocity, rec.angular_velocity, rec.twist_covariance,
                                    tw_flags, T[:3, :3], T[:3, 3], s.twist_rejection_threshold, rec.stamp_ns)

    def add_imu(self, rec: ImuRecord) -> None:
        s = self.imu
        if s is None:
            return
        flags = s.config
        frame = rec.frame_id
        T = np.eye(4) if frame in ("", self.base_frame) else self.extrinsics[frame]
        R, origin = T[:3, :3], T[:3, 3]
        if flags[3:6].any() and rec.orientation is not None and self._accept("imu0_pose", rec.stamp_ns):
            cov6 = np.zeros((6, 6))
            cov6[3:, 3:] = rec.orientation_covariance
            self._pose_measurement("imu0_pose", s, flags, _pose_matrix(np.zeros(3), rec.orientation), cov6, rec.stamp_ns, T)
        if flags[VROLL:VYAW + 1].any() and rec.angular_velocity_covariance[0, 0] != -1.0 and self._accept("imu0_twist", rec.stamp_ns):
            cov6 = np.zeros((6, 6))
            cov6[3:, 3:] = rec.angular_velocity_covariance
            tw_flags = np.zeros(STATE_SIZE, bool)
            tw_flags[VROLL:VYAW + 1] = flags[VROLL:VYAW + 1]
            self._twist_measurement("imu0_twist", np.zeros(3), rec.angular_velocity, cov6, tw_flags, R, origin,
                                    s.twist_rejection_threshold, rec.stamp_ns)
        if flags[ACCEL].any() and rec.linear_acceleration_covariance[0, 0] != -1.0 and self._accept("imu0_acceleration", rec.stamp_ns):
            self._accel_measurement(rec, s, R, origin)

    def _accel_measurement(self, rec: ImuRecord, s: SensorParams, R: np.ndarray, origin: np.ndarray) -> None:
        """prepareAcceleration: IMU acceleration to the base frame (lever arm terms, gravity)."""
        state = self.filter.state
        rates = state[VROLL:VYAW + 1]
        # gravity is removed in the IMU frame, then the result is moved to the base frame (the
        # order of robot_localization's ROS 1 node, whose run gave the test bags' expected
        # positions; the ROS 2 port subtracts after rotating, which differs for a tilted mount)
        a = np.asarray(rec.linear_acceleration, float)
        if s.remove_gravitational_acceleration:
            g = np.array([0.0, 0.0, self.g])
            if rec.orientation is None:
                world_R = rotation_rpy(state[ROLL], state[PITCH], state[YAW]) @ R
                a = a - world_R.T @ g
            else:
                Q = rotation_from_quat(rec.orientation)
                a = a - (Q.T @ g if not s.relative else R.T @ Q.T @ g)
        acc = R @ a + _cross(origin, self.angular_acceleration) - _cross(_cross(origin, rates), rates)
        values = np.zeros(STATE_SIZE)
        values[ACCEL] = acc
        mask = np.zeros(STATE_SIZE, bool)
        mask[ACCEL] = _rotate_mask(R, s.config[ACCEL])
        cov = np.zeros((STATE_SIZE, STATE_SIZE))
        cov[ACCEL, ACCEL] = R @ rec.linear_acceleration_covariance @ R.T
        self._enqueue(values, cov, mask, s.linear_acceleration_rejection_threshold, rec.stamp_ns, "imu0_acceleration")

    # -- the filter cycle (periodicUpdate / integrateMeasurements) -----------------------

    def start(self, stamp_ns: int) -> None:
        """First cycle at the first record's stamp (a live node starts its timer then)."""
        if self._next_cycle_ns is None:
            self._next_cycle_ns = stamp_ns
            if self.initial_pose is not None:
                state = np.zeros(STATE_SIZE)
                state[X], state[Y], state[YAW] = self.initial_pose
                self.filter.initialize(state, self.filter.covariance, stamp_ns, np.isin(np.arange(STATE_SIZE), [X, Y, Z, ROLL, PITCH, YAW]))

    def run_until(self, stamp_ns: int) -> int:
        """Run every filter cycle scheduled before `stamp_ns`; returns how many ran."""
        n = 0
        assert self._next_cycle_ns is not None
        while self._next_cycle_ns < stamp_ns:
            self.cycle(self._next_cycle_ns)
            self._next_cycle_ns += self.period_ns
            n += 1
        return n

    def cycle(self, now_ns: int) -> None:
        f = self.filter
        q = self._queue
        predict_now = self.params.predict_to_current_time
        if q:
            while q and q[0][0] <= now_ns:
                f.process_measurement(heapq.heappop(q)[2])
        elif f.initialized and now_ns - f.last_stamp_ns >= self.timeout_ns:
            predict_now = True
        if f.initialized and predict_now and now_ns > f.last_stamp_ns:
            f.predict((now_ns - f.last_stamp_ns) / NS)
            f.last_stamp_ns = now_ns
        if f.initialized:  # differentiateMeasurements: angular acceleration for lever arms
            rates = f.state[VROLL:VYAW + 1].copy()
            if self._last_diff_ns is not None and now_ns > self._last_diff_ns:
                self.angular_acceleration = (rates - self._last_rates) / ((now_ns - self._last_diff_ns) / NS)
            self._last_rates, self._last_diff_ns = rates, now_ns
        self.cycles += 1

    def flush(self) -> None:
        """Process everything still queued (end of the log)."""
        if self._queue:
            self.cycle(max(m[0] for m in self._queue))

    def pose_at(self, stamp_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """The filter state predicted to `stamp_ns` (never backwards): 4 x 4 pose, 6 x 6 covariance."""
        f = self.filter
        state, P = f.state, f.covariance
        if f.initialized and f.last_stamp_ns is not None and stamp_ns > f.last_stamp_ns:
            g = f.copy()
            g.covariance = f.covariance
            g.predict((stamp_ns - f.last_stamp_ns) / NS)
            state, P = g.state, g.covariance
        T = np.eye(4)
        T[:3, :3] = rotation_rpy(state[ROLL], state[PITCH], state[YAW])
        T[:3, 3] = state[0:3]
        cov = P[POSE, POSE].copy()
        if self.two_d:
            cov[2:5, :] = 0.0
            cov[:, 2:5] = 0.0
        return T, cov


# ---------------------------------------------------------------------------- the estimator


class EkfEstimator(Estimator):
    """Streaming EKF: feed odometry / IMU / scans in time order."""

    name = "ekf"

    def __init__(self, node: RlEkf, *, output_at_scans: bool) -> None:
        self.node = node
        self.output_at_scans = output_at_scans
        self._pending: list[int] = []

    def uses(self, record: Record) -> bool:
        if isinstance(record, ScanRecord):
            return self.output_at_scans
        if isinstance(record, ImuRecord):
            return self.node.imu is not None
        return True

    def feed(self, record: Record) -> list[Estimate]:
        node = self.node
        node.start(record.stamp_ns)
        node.run_until(record.stamp_ns)
        if isinstance(record, OdomRecord):
            node.add_odometry(record)
            if not self.output_at_scans:
                return self._emit([record.stamp_ns])
        elif isinstance(record, ImuRecord):
            node.add_imu(record)
        elif isinstance(record, ScanRecord):
            return self._emit([record.stamp_ns])
        if self._pending and node.filter.initialized:
            pending, self._pending = self._pending, []
            return [self._estimate(t) for t in pending]
        return []

    def _emit(self, stamps: list[int]) -> list[Estimate]:
        """Estimates at `stamps`, after those still pending from before the filter started
        (so the output stays in time order)."""
        if not self.node.filter.initialized:
            self._pending.extend(stamps)  # before the first measurement is processed
            return []
        stamps, self._pending = self._pending + stamps, []
        return [self._estimate(t) for t in stamps]

    def _estimate(self, stamp_ns: int) -> Estimate:
        T, cov = self.node.pose_at(stamp_ns)
        return Estimate(stamp_ns, T, cov)

    def finish(self) -> list[Estimate]:
        self.node.flush()
        out = [self._estimate(t) for t in self._pending] if self.node.filter.initialized else []
        self._pending.clear()
        return out

    @property
    def final_state(self) -> np.ndarray:
        return self.node.filter.state.copy()

    def config_in_effect(self) -> dict:
        p = self.node.params.to_dict()
        p.update({
            "method": "ekf",
            "output_at_scans": self.output_at_scans,
            "odom_twist_as_differential": bool(self.node.odom is not None and self.node.odom.differential and not (self.node.params.odom and self.node.params.odom.differential)),
            "initial_pose": self.node.initial_pose,
            "cycles": self.node.cycles,
            "updates": self.node.filter.updates,
            "rejected": self.node.filter.rejected,
        })
        return p


# ---------------------------------------------------------------------------- plug-in interface


def load_config(path: Path | None) -> RlParams:
    """A robot_localization parameter file (ROS 2 or ROS 1 layout); None: planar defaults."""
    return planar_defaults() if path is None else load_rl_params(path)


def dump_default_config() -> str:
    """The planar defaults as a robot_localization parameter file (ROS 2 layout), which
    `load_config` reads back to the same parameters."""
    import yaml

    cfg = planar_defaults()
    params: dict = {"frequency": cfg.frequency, "two_d_mode": cfg.two_d_mode, "map_frame": cfg.map_frame,
                    "odom_frame": cfg.odom_frame, "base_link_frame": cfg.base_link_frame, "world_frame": cfg.world}
    if cfg.sensor_timeout is not None:
        params["sensor_timeout"] = cfg.sensor_timeout
    for name, sensor in (("odom0", cfg.odom), ("imu0", cfg.imu)):
        if sensor is None:
            continue
        params[name] = sensor.topic
        params[f"{name}_config"] = [bool(b) for b in sensor.config]
        params[f"{name}_differential"] = sensor.differential
        params[f"{name}_relative"] = sensor.relative
        for key in ("pose", "twist") + (("linear_acceleration",) if sensor.kind == "imu" else ()):
            value = getattr(sensor, f"{key}_rejection_threshold")
            if math.isfinite(value):
                params[f"{name}_{key}_rejection_threshold"] = value
        if sensor.kind == "imu":
            params[f"{name}_remove_gravitational_acceleration"] = sensor.remove_gravitational_acceleration
    params["process_noise_covariance"] = [float(v) for v in cfg.process_noise_covariance.reshape(-1)]
    params["initial_estimate_covariance"] = [float(v) for v in cfg.initial_estimate_covariance.reshape(-1)]
    header = "# fgloc EKF defaults as a robot_localization parameter file (fgloc dump-config --method ekf)\n"
    return header + yaml.safe_dump({"ekf_filter_node": {"ros__parameters": params}}, sort_keys=False, width=200)


def config_input(cfg: RlParams):
    from fgloc.config import InputConfig

    return InputConfig(
        odom_topic=(cfg.odom.topic or None) if cfg.odom else None,
        imu_topic=(cfg.imu.topic or None) if cfg.imu else None,
        static_tfs=list(cfg.static_tfs),
    )


def _odometry_twist_missing(odom: list[OdomRecord]) -> bool:
    if any(r.has_twist for r in odom):
        return False
    moved = np.linalg.norm(odom[-1].position - odom[0].position) > 1e-6 or any(
        np.any(r.orientation != odom[0].orientation) for r in odom[:: max(1, len(odom) // 100)])
    return bool(moved)


def build(sensor_log, cfg: RlParams, options) -> EkfEstimator:
    if not sensor_log.odom:
        raise DataError("the EKF needs odometry and the log has none", sensor_log.source)
    if cfg.odom is None:
        raise ConfigError("odom0: missing (the EKF needs wheel odometry)", cfg.source)
    fallback = bool(cfg.odom.config[TWIST].any() and not cfg.odom.config[POSE].any() and _odometry_twist_missing(sensor_log.odom))
    if fallback:
        log.info("%s: odometry twist is zero throughout; fusing the pose differentially", sensor_log.source)
    params = cfg
    if cfg.imu is not None and not sensor_log.imu:
        log.info("%s: no IMU records; the EKF runs on odometry alone", sensor_log.source)
    for frame in {r.frame_id for r in sensor_log.imu[:1]}:
        if frame not in ("", sensor_log.base_frame) and frame not in sensor_log.extrinsics:
            raise DataError(f"no transform from {sensor_log.base_frame} to {frame} (the IMU frame); supply it with "
                            f"--static-tf {sensor_log.base_frame} {frame} X Y Z ROLL PITCH YAW", sensor_log.source)
    node = RlEkf(params, sensor_log.extrinsics, base_frame=sensor_log.base_frame,
                 odom_twist_as_differential=fallback, initial_pose=options.initial_pose)
    if not sensor_log.imu:
        node.imu = None
    return EkfEstimator(node, output_at_scans=bool(sensor_log.scans))
