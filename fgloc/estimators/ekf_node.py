"""robot_localization's ros_filter.cpp around the EKF core (`fgloc.estimators.ekf_filter`):
measurements from every configured input, transformed through the sensor extrinsics (lever arms
included), `two_d_mode`, `*_differential`, `*_relative`, `imuN_remove_gravitational_acceleration`,
IMU orientation ignored when orientation_covariance[0] == -1, and the filter cycle at
`frequency`: at each cycle time every queued measurement up to that time is processed in stamp
order (predict to its stamp, correct), and with no measurement for `sensor_timeout` the filter
predicts alone.

Inputs, as robot_localization takes them: any number of `odomN` (pose and twist of
nav_msgs/Odometry), `poseN` (the pose part only), `twistN` (the twist part only, in the
message's frame) and `imuN`, each with its own config vector, flags and rejection thresholds.
The first odometry and the first IMU input arrive as the log's own records (topic ""); the
others as records tagged with their topic (`fgloc.types.OdomRecord.topic`), PoseWithCovariance
and TwistWithCovariance messages read as OdomRecords of which only the pose or the twist counts.
"""

from __future__ import annotations

import heapq

import numpy as np

from fgloc.estimators.ekf_filter import (
    ACCEL, NS, POSE, ROLL, PITCH, STATE_SIZE, TWIST, TWO_D, TWO_D_VARIANCE, VROLL, VX, VYAW, VZ, X, Y, YAW, Z,
    Ekf, Measurement, _wrap, rotation_rpy, rpy_of,
)
from fgloc.estimators.rl_params import RlParams, SensorParams
from fgloc.types import ImuRecord, OdomRecord, matrix_from_planar, rotation_from_quat

__all__ = ["RlEkf"]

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


class RlEkf:
    """ros_filter.cpp around `Ekf`: turns odometry / pose / twist / IMU records into
    measurements of every input configured on their topic, queues them and runs the filter
    cycle at the configured frequency.

    `extrinsics` maps a sensor frame to its 4 x 4 pose in the base frame; `primary_topics`
    (kind -> topic) names the topics the log's own odometry and IMU streams came from."""

    def __init__(
        self,
        params: RlParams,
        extrinsics: dict[str, np.ndarray] | None = None,
        *,
        base_frame: str = "base_link",
        odom_twist_as_differential: bool = False,
        initial_pose: tuple[float, float, float] | None = None,
        primary_topics: dict[str, str] | None = None,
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
        self._odom_anchor: dict[str, np.ndarray] = {}  # per input: map <- odom for absolute odometry poses when started at an initial pose
        odom = params.odom
        if odom is not None and odom_twist_as_differential:
            odom = SensorParams(**{f: getattr(odom, f) for f in SensorParams.__slots__})
            cfg = odom.config.copy()
            cfg[POSE] |= cfg[TWIST]
            cfg[TWIST] = False
            odom.config, odom.differential, odom.relative = cfg, True, False
        self.odom = odom
        self.imu = params.imu
        # topic -> the inputs reading it; "" is the log's own odometry / IMU stream, which also
        # feeds the other inputs configured on that stream's topic
        primary_topics = dict(primary_topics or {})
        self._odom_inputs: dict[str, list[SensorParams]] = {"": [odom] if odom is not None else []}
        self._imu_inputs: dict[str, list[SensorParams]] = {"": [self.imu] if self.imu is not None else []}
        for s in params.extra_inputs:
            table = self._imu_inputs if s.kind == "imu" else self._odom_inputs
            primary = primary_topics.get("imu" if s.kind == "imu" else "odom")
            table.setdefault("" if s.topic == primary else s.topic, []).append(s)
        self.fused: dict[str, int] = {}  # input name -> measurements fused
        self.rejected: dict[str, int] = {}  # input name -> measurements the gate refused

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
        elif imu_mount is None and sensor.name in self._odom_anchor:
            pose = self._odom_anchor[sensor.name] @ pose
        values = np.zeros(STATE_SIZE)
        values[0:3] = pose[:3, 3]
        values[3:6] = rpy_of(pose[:3, :3])
        cov = np.zeros((STATE_SIZE, STATE_SIZE))
        cov[POSE, POSE] = cov_rot
        mask = np.zeros(STATE_SIZE, bool)
        mask[POSE] = flags[POSE]
        self._enqueue(values, cov, mask, sensor.pose_rejection_threshold, stamp_ns, topic)

    def add_odometry(self, rec: OdomRecord) -> None:
        """An Odometry (or PoseWithCovariance / TwistWithCovariance) record, for every input on
        its topic."""
        for s in self._odom_inputs.get(rec.topic, ()):
            self._odometry_input(s, rec)

    def _odometry_input(self, s: SensorParams, rec: OdomRecord) -> None:
        flags = s.config
        name = s.name
        if s.kind != "twist" and flags[POSE].any() and self._accept(f"{name}_pose", rec.stamp_ns):
            if s.kind == "odom" and name not in self._odom_anchor and self.initial_pose is not None and not s.relative:
                self._odom_anchor[name] = matrix_from_planar(*self.initial_pose) @ np.linalg.inv(_pose_matrix(rec.position, rec.orientation))
            self._pose_measurement(f"{name}_pose", s, flags, _pose_matrix(rec.position, rec.orientation),
                                   rec.pose_covariance, rec.stamp_ns, None)
        if s.kind != "pose" and flags[TWIST].any() and self._accept(f"{name}_twist", rec.stamp_ns):
            T = self.extrinsics.get(rec.child_frame_id, np.eye(4)) if rec.child_frame_id not in ("", self.base_frame) else np.eye(4)
            tw_flags = np.zeros(STATE_SIZE, bool)
            tw_flags[TWIST] = flags[TWIST]
            self._twist_measurement(f"{name}_twist", rec.linear_velocity, rec.angular_velocity, rec.twist_covariance,
                                    tw_flags, T[:3, :3], T[:3, 3], s.twist_rejection_threshold, rec.stamp_ns)

    def add_imu(self, rec: ImuRecord) -> None:
        """An IMU record, for every IMU input on its topic."""
        for s in self._imu_inputs.get(rec.topic, ()):
            self._imu_input(s, rec)

    def _imu_input(self, s: SensorParams, rec: ImuRecord) -> None:
        flags = s.config
        name = s.name
        frame = rec.frame_id
        T = np.eye(4) if frame in ("", self.base_frame) else self.extrinsics[frame]
        R, origin = T[:3, :3], T[:3, 3]
        if flags[3:6].any() and rec.orientation is not None and self._accept(f"{name}_pose", rec.stamp_ns):
            cov6 = np.zeros((6, 6))
            cov6[3:, 3:] = rec.orientation_covariance
            self._pose_measurement(f"{name}_pose", s, flags, _pose_matrix(np.zeros(3), rec.orientation), cov6, rec.stamp_ns, T)
        if flags[VROLL:VYAW + 1].any() and rec.angular_velocity_covariance[0, 0] != -1.0 and self._accept(f"{name}_twist", rec.stamp_ns):
            cov6 = np.zeros((6, 6))
            cov6[3:, 3:] = rec.angular_velocity_covariance
            tw_flags = np.zeros(STATE_SIZE, bool)
            tw_flags[VROLL:VYAW + 1] = flags[VROLL:VYAW + 1]
            self._twist_measurement(f"{name}_twist", np.zeros(3), rec.angular_velocity, cov6, tw_flags, R, origin,
                                    s.twist_rejection_threshold, rec.stamp_ns)
        if flags[ACCEL].any() and rec.linear_acceleration_covariance[0, 0] != -1.0 and self._accept(f"{name}_acceleration", rec.stamp_ns):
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
        self._enqueue(values, cov, mask, s.linear_acceleration_rejection_threshold, rec.stamp_ns, f"{s.name}_acceleration")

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
                m = heapq.heappop(q)[2]
                counts = self.fused if f.process_measurement(m) else self.rejected
                source = m.source.split("_", 1)[0]  # the input's name (odom1_twist -> odom1)
                counts[source] = counts.get(source, 0) + 1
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
