"""Mapless factor graph (the paper's section-3 job): keyframes at scan stamps (at each odometry
stamp when the log has no scans) in the odom frame (the map frame with an initial pose).

Without an IMU it is a Pose2 chain of wheel-odometry between-factors (dead reckoning, exact and
well conditioned on logs of any length). With one, Pose3 keyframes carry:
- odometry between-factors: increments from the twist (integrated, as an EKF consumes it) or
  from pose differences; translation sigmas from the twist covariance when the message fills it,
  the translation turned to the midpoint heading of the gyro (an odometry that mis-reports
  rotation still gives the right direction of travel);
- CombinedImuFactor preintegration with velocity and bias states (gravity along z, the IMU
  extrinsic applied), noise from `imu_check.densities_from` and never below the data's scatter;
  the IMU joins once its first check window passed (a wrong unit or sign never enters);
- the IMU's own orientation as factors (roll / pitch / yaw on or off, `ImuNoise.orientation`);
- a planar prior (z, roll, pitch near 0) unless 3D (`two_d_mode`).
`imu_check.ImuMonitor` checks each window; a sensor that fails is dropped with a warning, the
smoother restarts from the pose before the fault carried on by odometry (online), the batch
solve leaves out that sensor's factors from the fault on.

With an IMU the odometry also calibrates itself (outer loop, `odom_calibration`): per keyframe a
recursive least-squares fit of the raw gyro yaw increment = angular_scale * odometry yaw +
yaw_per_m * odometry distance + gyro_bias_z * dt, and each odometry increment enters the graph
corrected by the current fit (no extra graph states, ~30 us per keyframe). On a straight run
the odometry yaw is itself proportional to the distance, so the two are not separable there
(only their sum, which is what the correction uses). The linear scale is not observable from
odometry + IMU alone (the accelerometer bias hides it) and stays 1."""

from __future__ import annotations

import logging
import math
from collections import deque
from typing import Callable

import gtsam
import numpy as np

from fgloc.estimators.base import Estimate, Estimator, OdometryBuffer
from fgloc.estimators.graph.backends import make_smoother
from fgloc.estimators.graph.config import GraphConfig
from fgloc.estimators.graph.factors import (cov6_from_pose2, cov6_from_pose3, imu_params, odom_between_pose2, odom_sigmas,
                                           orientation_factor, planar_prior, pose2_from_matrix)
from fgloc.estimators.graph.imu_check import ImuMonitor, densities_from, orientation_sigmas
from fgloc.estimators.graph.keys import B, V, X
from fgloc.estimators.graph.odom_yaw import LongYaw
from fgloc.estimators.graph.wheel_stand import WheelStand
from fgloc.errors import ConfigError
from fgloc.types import ImuRecord, OdomRecord, Record, ScanRecord, matrix_from_planar, rotation_from_quat

__all__ = ["MaplessGraph"]

log = logging.getLogger(__name__)


def _yaw(R: np.ndarray) -> float:
    return math.atan2(R[1, 0], R[0, 0])


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class MaplessGraph(Estimator):
    name = "fg"

    def __init__(self, cfg: GraphConfig, *, imu_T: np.ndarray | None, initial_pose, mode: str, output_at_scans: bool,
                 imu_rate_hz: float = 100.0, first_imu: ImuRecord | None = None, calibration=None,
                 warn: Callable[[str], None] | None = None) -> None:
        self.cfg = cfg
        self.mode = mode
        self.use_imu = imu_T is not None
        self.output_at_scans = output_at_scans
        self.start = matrix_from_planar(*initial_pose) if initial_pose is not None else np.eye(4)
        self._warn = warn or (lambda msg: log.warning("%s", msg))
        self._warned: set[str] = set()
        self._odom = OdometryBuffer()
        self._twist: deque[OdomRecord] = deque()
        self._pending: deque[int] = deque()
        self._imu: deque[ImuRecord] = deque()
        self._imu_t: int | None = None  # stamp up to which IMU is integrated
        self._last_imu: ImuRecord | None = None
        self._prev_imu: ImuRecord | None = None  # the last sample at or before the integrated stamp
        self._k = -1
        self._last_odom: np.ndarray | None = None
        self._last_stamp: int | None = None
        self._pose = None  # last estimate (Pose2 / Pose3)
        self._vel = np.zeros(3)
        self._bias = gtsam.imuBias.ConstantBias()
        self._stamps: list[int] = []
        self._n_restarts = 0
        self._last_cov: np.ndarray | None = None
        self._between: list[tuple[int, int, object]] = []  # batch: (stamp, keyframe, pose relative to it) between keyframes
        self.planar2 = not self.use_imu  # no IMU: the Pose2 chain
        if self.use_imu:
            self.imu_T = np.asarray(imu_T, dtype=float)
            self._Rz = self.imu_T[2, :3]  # base z in IMU coordinates (yaw rate = Rz . omega)
            noise = cfg.imu
            self.densities = densities_from(noise, first_imu or ImuRecord(0, np.zeros(3), np.zeros(3)), imu_rate_hz, calibration)
            self.imu_rate_hz = imu_rate_hz
            self.params = imu_params(noise, self.imu_T, self.densities)
            self.pim = gtsam.PreintegratedCombinedMeasurements(self.params, gtsam.imuBias.ConstantBias())
            self.monitor = ImuMonitor(cfg.imu_check, noise.gravity_mps2, self.imu_T[:3, :3], self._warn_once)
            has_ori = first_imu is not None and first_imu.orientation is not None
            self.ori_axes = tuple(bool(a and has_ori) for a in noise.orientation)
            self.ori_relative = noise.orientation_relative or initial_pose is not None
            self._ori_offset: np.ndarray | None = None  # world <- IMU reference
            two_d = cfg.two_d_mode
            self.two_d = (not (self.ori_axes[0] and self.ori_axes[1])) if two_d == "auto" else bool(two_d)
        else:
            self.ori_axes, self.two_d = (False, False, False), True
        self._imu_k0: int | None = None  # first keyframe with IMU states
        self._imu_buf: list[tuple[int, object, np.ndarray]] = []  # (keyframe, IMU factor, velocity) before the IMU joins
        self._imu_on = self.use_imu  # preintegration still trusted
        self._fault_k: int | None = None  # batch: IMU factors from this keyframe on are left out
        self._window_k: list[tuple[int, int]] = []  # (window start stamp, keyframe) for re-anchoring
        self._history: deque[tuple[int, np.ndarray, np.ndarray]] = deque(maxlen=2000)  # (stamp, pose 4x4, odom 4x4)
        # odometry self-calibration: theta = (angular scale, yaw per m, gyro z bias), RLS
        self._calib = self.use_imu and cfg.odom_calibration
        self._theta = np.array([1.0, 0.0, 0.0])
        self._P = np.diag(np.square(cfg.calib_prior_sigma))
        self._gyro_yaw = 0.0  # raw gyro yaw (base_link z) integrated since the last keyframe
        self._n_calib = 0
        if mode == "online" and cfg.odom_yaw_span_s >= cfg.lag_s:  # its earlier key would be marginalised already
            raise ConfigError(f"graph.odom_yaw_span_s ({cfg.odom_yaw_span_s:g} s) must be shorter than graph.lag_s ({cfg.lag_s:g} s)")
        self.long_yaw = LongYaw(cfg.odom_yaw_span_s) if self.use_imu and cfg.odom_yaw_span_s > 0 else None
        self.stand = WheelStand(cfg.odom_yaw_floor_with_imu, cfg.standstill_settle_s, cfg.odom_yaw_quantum_rad)  # exact yaw only at rest
        self._new_smoother()
        self._batch: list[tuple[int, str, gtsam.NonlinearFactor]] = []  # (keyframe, kind, factor)
        self._batch_values: list[tuple[int, str, int, object]] = []  # (keyframe, kind, key, value)

    # ------------------------------------------------------------------ streaming
    def uses(self, record: Record) -> bool:
        return isinstance(record, OdomRecord) or (self.output_at_scans and isinstance(record, ScanRecord)) or (
            self.use_imu and isinstance(record, ImuRecord))

    def _ready(self, stamp: int) -> bool:
        return self._odom.covers(stamp) and (not self.use_imu or (self._last_imu is not None and self._last_imu.stamp_ns >= stamp))

    def feed(self, record: Record) -> list[Estimate]:
        if isinstance(record, OdomRecord):
            self._odom.add(record.stamp_ns, record.position, record.orientation)
            self.stand.add_odom(record.orientation)
            self._twist.append(record)
            if not self.output_at_scans:
                self._pending.append(record.stamp_ns)
        elif isinstance(record, ScanRecord):
            self._pending.append(record.stamp_ns)
        elif isinstance(record, ImuRecord):
            self._imu.append(record)
            self._last_imu = record
        out = []
        while self._pending and self._ready(self._pending[0]):
            est = self._process(self._pending.popleft())
            if est is not None:
                out.append(est)
        return out

    def finish(self) -> list[Estimate]:
        out = []
        if len(self._odom):  # the rest, past the last odometry (or IMU) message: extrapolated, as odometry would be
            while self._pending:
                est = self._process(self._pending.popleft())
                if est is not None:
                    out.append(est)
        if self.mode == "batch":
            out.extend(self._solve_batch())
        return out

    def _warn_once(self, message: str) -> None:
        if message not in self._warned:
            self._warned.add(message)
            self._warn(message)

    # ------------------------------------------------------------------ sensors
    def _integrate_imu(self, stamp: int) -> None:
        """Preintegrate every IMU sample up to `stamp` (each held over the interval before it)."""
        while self._imu and self._imu[0].stamp_ns <= stamp:
            m = self._imu.popleft()
            if self._imu_t is not None and m.stamp_ns > self._imu_t:
                self._integrate_one(m, (m.stamp_ns - self._imu_t) * 1e-9)
            self._imu_t = m.stamp_ns if self._imu_t is None else max(self._imu_t, m.stamp_ns)
            self._prev_imu = m
            self.monitor.add_imu(m, None if m.orientation is None else _yaw(self._imu_orientation(m.orientation)))
        if self._imu_t is not None and stamp > self._imu_t:
            m = self._imu[0] if self._imu else self._last_imu  # the next sample, or the last one held
            self._integrate_one(m, (stamp - self._imu_t) * 1e-9)
            self._imu_t = stamp

    def _integrate_one(self, m: ImuRecord, dt: float) -> None:
        self.pim.integrateMeasurement(m.linear_acceleration, m.angular_velocity, dt)
        self._gyro_yaw += float(self._Rz @ m.angular_velocity) * dt

    def _imu_orientation(self, quat: np.ndarray) -> np.ndarray:
        """base_link in the IMU's reference frame (world_R_imu * imu_R_base)."""
        return rotation_from_quat(np.asarray(quat, dtype=float)) @ self.imu_T[:3, :3].T

    def _orientation_at(self, stamp: int) -> tuple[np.ndarray, ImuRecord] | tuple[None, None]:
        """The IMU's orientation of base_link at `stamp` in the output frame (nearest sample), and that sample."""
        if not any(self.ori_axes):
            return None, None
        cands = [m for m in (self._prev_imu, self._imu[0] if self._imu else None) if m is not None and m.orientation is not None]
        if not cands:
            return None, None
        m = min(cands, key=lambda r: abs(r.stamp_ns - stamp))
        R = self._imu_orientation(m.orientation)
        if self._ori_offset is None:
            # absolute: the IMU's reference is the output frame; relative: its first reading
            # counts as the start pose's heading
            self._ori_offset = _rz(_yaw(self.start[:3, :3]) - _yaw(R)) if (self.ori_relative or not self.ori_axes[2]) else np.eye(3)
        return self._ori_offset @ R, m

    def _odom_increment(self, stamp: int, odom_T: np.ndarray) -> tuple[np.ndarray, float, np.ndarray | None]:
        """(translation 3 in the previous keyframe's frame, along its heading (the caller turns it
        to the midpoint heading of the true rotation), yaw increment, per-axis
        translation variance from the twist covariance or None) between the last keyframe and `stamp`."""
        d = np.linalg.inv(self._last_odom) @ odom_T
        yaw = _yaw(d[:3, :3])
        src = self.cfg.odom_source
        recs = [r for r in self._twist]
        twist = src == "twist" or (src == "auto" and recs and np.diag(recs[-1].twist_covariance)[0] > 0.0)
        if not twist:
            return _rz(-0.5 * yaw) @ d[:3, 3], yaw, None  # the chord, taken back from the odometry's midpoint heading
        t0, t1 = self._last_stamp, stamp
        trans, wz, var = np.zeros(3), 0.0, np.zeros(3)
        for i, r in enumerate(recs):  # the twist linear between messages (trapezoid), held after the last
            nxt = recs[i + 1] if i + 1 < len(recs) else None
            a = max(r.stamp_ns, t0)
            b = min(nxt.stamp_ns if nxt is not None else t1, t1)
            if b <= a:
                continue
            dt = (b - a) * 1e-9
            v0, w0 = np.asarray(r.linear_velocity, dtype=float), float(r.angular_velocity[2])
            if nxt is not None and nxt.stamp_ns > r.stamp_ns:
                span = float(nxt.stamp_ns - r.stamp_ns)
                fa, fb = (a - r.stamp_ns) / span, (b - r.stamp_ns) / span
                v1, w1 = np.asarray(nxt.linear_velocity, dtype=float), float(nxt.angular_velocity[2])
                trans += (v0 + 0.5 * (fa + fb) * (v1 - v0)) * dt
                wz += (w0 + 0.5 * (fa + fb) * (w1 - w0)) * dt
            else:
                trans += v0 * dt
                wz += w0 * dt
            var += np.diag(r.twist_covariance)[:3] * dt * dt
        while len(self._twist) > 1 and self._twist[1].stamp_ns <= t1:
            self._twist.popleft()
        ok = self.cfg.odom_covariance and np.all(np.isfinite(var)) and np.all(var > 0.0)
        # the twist sums in the body frame at the keyframe's heading; the caller turns it to the midpoint heading
        return trans, wz, var if ok else None

    # ------------------------------------------------------------------ graph
    def _new_smoother(self) -> None:
        if self.mode == "online":
            # the odometry chain (no IMU) in QR: with Cholesky, GTSAM reports an indeterminate
            # system on long chains (backends.make_smoother)
            self.smoother = make_smoother(self.cfg.smoother, self.cfg.lag_s, "QR" if self.planar2 else "CHOLESKY")
        if getattr(self, "long_yaw", None) is not None:
            self.long_yaw.reset()  # its earlier keys are not in the new smoother

    def _process(self, stamp: int) -> Estimate | None:
        odom_T = self._odom.pose_at(stamp)
        if (not self.output_at_scans and self._last_stamp is not None
                and stamp - self._last_stamp < 1e9 / self.cfg.keyframe_rate_hz):
            return self._propagate(stamp, odom_T)
        k = self._k + 1
        graph: list = []
        values: list = []
        if self.planar2:
            est = self._process_pose2(k, stamp, odom_T, graph, values)
        else:
            est = self._process_pose3(k, stamp, odom_T, graph, values)
        self._k, self._last_odom, self._last_stamp = k, odom_T, stamp
        self._stamps.append(stamp)
        return est

    def _propagate(self, stamp: int, odom_T: np.ndarray) -> Estimate | None:
        """An odometry stamp between keyframes: the last keyframe carried on by the odometry's
        translation and the gyro's rotation (the odometry's without an IMU), as a filter
        propagates between updates; in batch mode composed onto the solved keyframe later."""
        d = np.linalg.inv(self._last_odom) @ odom_T
        if self.planar2:
            rel = pose2_from_matrix(d)
        else:
            oyaw = _yaw(d[:3, :3])
            self._integrate_imu(stamp)  # continues into the next keyframe's preintegration
            dt = (stamp - self._last_stamp) * 1e-9
            yaw = self._gyro_yaw - float(self._Rz @ self._bias.gyroscope()) * dt if self._imu_on and self.monitor.gyro_ok else oyaw
            rel = gtsam.Pose3(gtsam.Rot3.Yaw(yaw), _rz(0.5 * (yaw - oyaw)) @ d[:3, 3])
        if self.mode == "batch":
            self._between.append((stamp, self._k, rel))
            return None
        T = self._pose.compose(rel)
        M = matrix_from_planar(T.x(), T.y(), T.theta()) if self.planar2 else T.matrix()
        return Estimate(stamp, M, self._last_cov)

    def _commit(self, k: int, stamp: int, factors: list, values: list) -> None:
        """factors: (kind, factor); values: (kind, key, value)."""
        if self.mode == "batch":
            self._batch.extend((k, kind, f) for kind, f in factors)
            self._batch_values.extend((k, kind, key, v) for kind, key, v in values)
            return
        graph, vals = gtsam.NonlinearFactorGraph(), gtsam.Values()
        for _, f in factors:
            graph.add(f)
        stamps = gtsam.FixedLagSmootherKeyTimestampMap()
        for _, key, v in values:
            vals.insert(key, v)
            stamps.insert((key, stamp * 1e-9))
        try:
            self.smoother.update(graph, vals, stamps)
        except RuntimeError as err:  # GTSAM: indeterminate / ill-conditioned system
            self._restart(k, stamp, values, f"the smoother failed ({str(err).strip().splitlines()[0]})")

    def _restart(self, k: int, stamp: int, values: list, why: str) -> None:
        """A fresh smoother from this keyframe's predicted values (priors), after a failure."""
        self._n_restarts += 1
        self._warn_once(f"mapless graph: {why}: restarted from the odometry-propagated pose")
        self._new_smoother()
        graph, vals = gtsam.NonlinearFactorGraph(), gtsam.Values()
        stamps = gtsam.FixedLagSmootherKeyTimestampMap()
        for kind, key, v in values:
            vals.insert(key, v)
            stamps.insert((key, stamp * 1e-9))
            if kind == "x2":
                graph.add(gtsam.PriorFactorPose2(key, v, gtsam.noiseModel.Diagonal.Sigmas(np.array([0.05, 0.05, 0.02]))))
            elif kind == "x3":
                graph.add(gtsam.PriorFactorPose3(key, v, gtsam.noiseModel.Diagonal.Sigmas(np.array([0.02, 0.02, 0.02, 0.05, 0.05, 0.05]))))
            elif kind == "v":
                graph.add(gtsam.PriorFactorVector(key, v, gtsam.noiseModel.Isotropic.Sigma(3, 0.2)))
            elif kind == "b":
                graph.add(gtsam.PriorFactorConstantBias(key, v, gtsam.noiseModel.Isotropic.Sigma(6, 0.05)))
        self.smoother.update(graph, vals, stamps)

    def _process_pose2(self, k: int, stamp: int, odom_T: np.ndarray, graph: list, values: list) -> Estimate | None:
        cfg = self.cfg
        if k == 0:
            pose = pose2_from_matrix(self.start)
            graph.append(("x", gtsam.PriorFactorPose2(X(0), pose, gtsam.noiseModel.Diagonal.Sigmas(np.full(3, 1e-4)))))
        else:
            delta = pose2_from_matrix(np.linalg.inv(self._last_odom) @ odom_T)
            pose = self._pose.compose(delta)
            graph.append(("odom", odom_between_pose2(X(k - 1), X(k), delta, cfg.odom)))
        values.append(("x2", X(k), pose))
        self._commit(k, stamp, graph, values)
        if self.mode == "batch":
            self._pose = pose
            return None
        est = self.smoother.calculateEstimatePose2(X(k))
        cov = self.smoother.marginalCovariance(X(k))
        self._pose = est
        self._last_cov = cov6_from_pose2(est, cov)
        return Estimate(stamp, matrix_from_planar(est.x(), est.y(), est.theta()), self._last_cov)

    def _process_pose3(self, k: int, stamp: int, odom_T: np.ndarray, graph: list, values: list) -> Estimate | None:
        cfg = self.cfg
        zs, ts = cfg.planar_sigma
        self._integrate_imu(stamp)
        R_ori, ori_rec = self._orientation_at(stamp)
        gyro_bias_z = float(self._Rz @ self._bias.gyroscope())
        if k == 0:
            R0 = self.start[:3, :3] if R_ori is None else R_ori
            pose = gtsam.Pose3(gtsam.Rot3(R0), self.start[:3, 3])
            rot_sig = [0.5 if a else 1e-4 for a in self.ori_axes]
            graph.append(("x", gtsam.PriorFactorPose3(X(0), pose, gtsam.noiseModel.Diagonal.Sigmas(np.r_[rot_sig, np.full(3, 1e-4)]))))
            self.pim.resetIntegrationAndSetBias(self._bias)
            self._gyro_yaw = 0.0
            vel = np.zeros(3)
        else:
            dt = (stamp - self._last_stamp) * 1e-9
            trans, oyaw, var = self._odom_increment(stamp, odom_T)
            gyro_yaw = self._gyro_yaw - gyro_bias_z * dt  # bias-corrected gyro yaw of this step
            dist = float(np.hypot(trans[0], trans[1]))
            self.monitor.add_odom(oyaw, dist)
            raw_yaw = oyaw  # the wheels' own turn reading: its error scales with it, not with the corrected value
            if self._calib:
                oyaw = self._calibrate(oyaw, dist, dt)
            else:
                self._gyro_yaw = 0.0
            true_yaw = gyro_yaw if self._imu_on and self.monitor.gyro_ok else oyaw
            trans = _rz(0.5 * true_yaw) @ trans  # the chord at the midpoint heading
            delta = gtsam.Pose3(gtsam.Rot3.Yaw(oyaw), trans)
            pose = self._pose.compose(gtsam.Pose3(gtsam.Rot3.Yaw(true_yaw), trans))
            graph.append(("odom", self._odom_factor(k, delta, var, gyro=self._imu_on and self.monitor.gyro_ok, raw_yaw=raw_yaw,
                                                    span=(self._last_stamp, stamp))))
            if self.long_yaw is not None and self._imu_on and self.monitor.gyro_ok and self.monitor.odom_yaw_ok:
                span_var = float(np.max(self.densities.gyro)) ** 2 * self.cfg.odom_yaw_span_s
                long = self.long_yaw.add(k, stamp, oyaw, gyro_yaw, span_var)
                if long is not None:
                    j, dyaw, sig = long
                    free = 1e3  # only the yaw is constrained
                    graph.append(("odom", gtsam.BetweenFactorPose3(X(j), X(k), gtsam.Pose3(gtsam.Rot3.Yaw(dyaw), np.zeros(3)),
                                                                    gtsam.noiseModel.Diagonal.Sigmas(np.array([free, free, sig, free, free, free])))))
            vel = pose.rotation().matrix() @ (trans / max(dt, 1e-6))  # the odometry's velocity (world)
            if self._imu_on and self._imu_k0 is not None:
                graph.append(("imu", gtsam.CombinedImuFactor(X(k - 1), V(k - 1), X(k), V(k), B(k - 1), B(k), self.pim)))
                nav = self.pim.predict(gtsam.NavState(self._pose, self._vel), self._bias)
                vel = nav.velocity()
                pose = gtsam.Pose3(nav.pose().rotation(), pose.translation())
                values += [("v", V(k), vel), ("b", B(k), self._bias)]
            elif self._imu_on:
                self._buffer_imu(k, vel)
        if k == 0 and self._imu_on:
            self._buffer_imu(k, vel)
        if self.two_d:
            graph.append(("planar", planar_prior(X(k), pose, zs, ts)))
        if R_ori is not None:
            f = orientation_factor(X(k), R_ori, orientation_sigmas(ori_rec, cfg.imu), self.ori_axes, cfg.imu.orientation_huber)
            if f is not None:
                graph.append(("ori", f))
        values.insert(0, ("x3", X(k), pose))
        self._check_window(k, stamp, graph, values, pose, odom_T)
        self._commit(k, stamp, graph, values)
        self.pim.resetIntegrationAndSetBias(self._bias)
        if self.mode == "batch":
            self._pose, self._vel = pose, np.asarray(vel)
            self._history.append((stamp, pose.matrix(), odom_T))
            return None
        est = self.smoother.calculateEstimatePose3(X(k))
        cov = self.smoother.marginalCovariance(X(k))
        if self._imu_on and self._imu_k0 is not None and any(kind == "v" for kind, _, _ in values):
            self._bias = self.smoother.calculateEstimateConstantBias(B(k))
            self._vel = np.asarray(self.smoother.calculateEstimateVector(V(k)))
            self.pim.resetIntegrationAndSetBias(self._bias)
        else:
            self._vel = np.asarray(vel)
        self._pose = est
        self._history.append((stamp, est.matrix(), odom_T))
        self._last_cov = cov6_from_pose3(est, cov)
        return Estimate(stamp, est.matrix(), self._last_cov)

    def _odom_factor(self, k: int, delta: gtsam.Pose3, var: np.ndarray | None, *, gyro: bool,
                     raw_yaw: float | None = None, span: tuple[int, int] | None = None) -> gtsam.BetweenFactorPose3:
        """Wheel-odometry between-factor (tangent roll pitch yaw, x y z). Translation sigmas from
        the twist covariance when filled, else the alpha model; yaw loose while turning when the
        gyro leads (per rad of the wheels' raw turn reading: a self-calibrated yaw that the
        yaw-per-metre correction cancels to ~0 is no more certain than the ticks it came from),
        and free once the odometry's rotation was found contradicted. Its floor: exact only standing,
        a tick while the wheels move (graph/wheel_stand.py; `span` the keyframe's stamps)."""
        cfg = self.cfg
        t = delta.translation()
        yaw = delta.rotation().yaw()
        sig = odom_sigmas(np.array([t[0], t[1], yaw]), cfg.odom)
        tilt = 0.05
        if var is not None:
            sx, sy, sz = np.sqrt(var) + 1e-4
        else:
            sx = sy = sig[0]
            sz = tilt if self.two_d else sig[0]
        if gyro:
            turn = abs(yaw) if raw_yaw is None else max(abs(yaw), abs(raw_yaw))
            d = math.hypot(t[0], t[1])
            floor = cfg.odom_yaw_floor_with_imu if span is None else self.stand.yaw_floor(*span, d, turn)
            s_yaw = cfg.odom_yaw_sigma_with_imu * turn + cfg.odom_yaw_per_m_with_imu * d + floor
        else:
            s_yaw = sig[2]
        if not self.monitor.odom_yaw_ok or (gyro and self.long_yaw is not None):
            s_yaw = 1.0  # contradicted, or carried by the long-baseline yaw factor (graph/odom_yaw.py)
        sigmas = np.array([tilt, tilt, s_yaw, sx, sy, sz])
        return gtsam.BetweenFactorPose3(X(k - 1), X(k), delta, gtsam.noiseModel.Diagonal.Sigmas(sigmas))

    def _check_window(self, k: int, stamp: int, graph: list, values: list, pose: gtsam.Pose3, odom_T: np.ndarray) -> None:
        """Close a monitor window; start the IMU states after the first good one; drop the IMU
        on a fault (re-anchoring the online smoother on the pose before the fault)."""
        mon = self.monitor
        if mon._start is not None and (not self._window_k or self._window_k[-1][0] != mon._start):
            self._window_k.append((mon._start, k))
            self._window_k = self._window_k[-(self.cfg.imu_check.fault_windows + 2):]
        res = mon.advance(stamp)
        if res is None:
            return
        if self._imu_on and not (mon.accel_ok and mon.gyro_ok):
            self._imu_on = False
            n = self.cfg.imu_check.fault_windows
            k_fault = self._window_k[-(n + 1)][1] if len(self._window_k) > n else (self._imu_k0 or 0)
            self._fault_k = k_fault
            if self.mode == "online" and self._imu_k0 is not None:
                self._reanchor(k, stamp, graph, values, odom_T, k_fault)
            return
        if self._imu_on and self._imu_k0 is None:
            if not res.accel_fault and not res.gyro_fault and self._imu_buf:
                self._join_imu(graph, values)
            else:
                self._imu_buf = []
        if self.cfg.imu.scatter_floor:
            floored = self.densities.floored(mon.gyro_sd_max, mon.accel_sd_max, self.imu_rate_hz)
            if np.any(floored.gyro > 1.2 * self.densities.gyro) or np.any(floored.accel > 1.2 * self.densities.accel):
                self.densities = floored
                self.params = imu_params(self.cfg.imu, self.imu_T, floored)
                self.pim = gtsam.PreintegratedCombinedMeasurements(self.params, self._bias)

    def _buffer_imu(self, k: int, vel: np.ndarray) -> None:
        """Before the IMU joins: this keyframe's IMU factor and states, kept until the window
        they belong to has passed its check (then they enter the graph at once)."""
        f = None
        if self._imu_buf and self._imu_buf[-1][0] == k - 1:
            f = gtsam.CombinedImuFactor(X(k - 1), V(k - 1), X(k), V(k), B(k - 1), B(k), self.pim)
        self._imu_buf.append((k, f, np.asarray(vel, dtype=float)))

    def _join_imu(self, graph: list, values: list) -> None:
        """The IMU enters the graph from the first buffered keyframe of the checked window:
        velocity (known when standing still) and bias priors there, the buffered factors."""
        k0, _, v0 = self._imu_buf[0]
        self._imu_k0 = k0
        v_sigma = 0.01 if float(np.linalg.norm(v0)) < 1e-3 else 0.2
        graph.append(("imu0", gtsam.PriorFactorVector(V(k0), v0, gtsam.noiseModel.Isotropic.Sigma(3, v_sigma))))
        sig = np.r_[np.full(3, self.cfg.imu.accel_bias_prior), np.full(3, self.cfg.imu.gyro_bias_prior)]
        graph.append(("imu0", gtsam.PriorFactorConstantBias(B(k0), self._bias, gtsam.noiseModel.Diagonal.Sigmas(sig))))
        for kb, f, vb in self._imu_buf:
            if f is not None:
                graph.append(("imu", f))
            values += [("v", V(kb), vb), ("b", B(kb), self._bias)]
        self._imu_buf = []

    def _reanchor(self, k: int, stamp: int, graph: list, values: list, odom_T: np.ndarray, k_fault: int) -> None:
        """The pose at the fault's start carried on by the odometry becomes this keyframe's
        prior in a fresh smoother (what the faulty sensor did in between is forgotten)."""
        s_fault = self._stamps[k_fault] if k_fault < len(self._stamps) else stamp
        anchor = next(((p, o) for s, p, o in self._history if s >= s_fault), None)
        if anchor is not None:
            T = anchor[0] @ np.linalg.inv(anchor[1]) @ odom_T
            values[0] = ("x3", X(k), gtsam.Pose3(T))
        self._new_smoother()
        graph[:] = [(kind, f) for kind, f in graph if kind in ("planar", "ori")]
        values[:] = [v for v in values if v[0] == "x3"]
        sig = np.array([0.02, 0.02, 0.02, 0.05, 0.05, 0.05])
        graph.append(("x", gtsam.PriorFactorPose3(X(k), values[0][2], gtsam.noiseModel.Diagonal.Sigmas(sig))))

    def _calibrate(self, yaw: float, dist: float, dt: float) -> float:
        """One RLS update of (angular scale, yaw per m, gyro bias) from this keyframe's raw gyro
        yaw vs the odometry increment; the increment's yaw corrected by the fit, s * yaw + k * d."""
        phi = np.array([yaw, dist, dt])
        y, self._gyro_yaw = self._gyro_yaw, 0.0
        if not (self._imu_on and self.monitor.gyro_ok):
            return yaw
        r2 = self.cfg.calib_meas_sigma**2
        Pphi = self._P @ phi
        gain = Pphi / (r2 + phi @ Pphi)
        self._theta = self._theta + gain * (y - phi @ self._theta)
        self._P = self._P - np.outer(gain, Pphi)
        self._n_calib += 1
        s, kpm, _ = self._theta
        return float(s * yaw + kpm * dist)

    def calibration(self) -> dict:
        """The odometry self-calibration in effect (mapless with IMU): angular scale (true angle
        / odometry angle), yaw per metre driven (wheel-radius asymmetry), gyro z bias, with sigmas."""
        sd = np.sqrt(np.diag(self._P))
        return {"enabled": bool(self._calib), "updates": self._n_calib, "angular_scale": float(self._theta[0]),
                "yaw_per_m": float(self._theta[1]), "gyro_bias_z": float(self._theta[2]), "linear_scale": 1.0,
                "sigma": [float(v) for v in sd]}

    def _solve_batch(self) -> list[Estimate]:
        if self._k < 0:
            return []
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        cut = self._fault_k
        imu_keys_ok = (lambda k: cut is None or k < cut)
        for k, kind, f in self._batch:
            if kind in ("imu", "imu0") and not imu_keys_ok(k):
                continue
            graph.add(f)
        for k, kind, key, v in self._batch_values:
            if kind in ("v", "b") and not imu_keys_ok(k):
                continue
            values.insert(key, v)
        try:
            result = gtsam.LevenbergMarquardtOptimizer(graph, values, gtsam.LevenbergMarquardtParams()).optimize()
            marginals = gtsam.Marginals(graph, result)
        except RuntimeError as err:
            self._warn_once(f"mapless graph: the batch solve failed ({str(err).strip().splitlines()[0]}): odometry-propagated poses put out")
            result, marginals = values, None
        out, covs, poses = [], {}, {}
        for k, stamp in enumerate(self._stamps):
            if self.planar2:
                p = result.atPose2(X(k))
                cov = cov6_from_pose2(p, marginals.marginalCovariance(X(k))) if marginals else None
                M = matrix_from_planar(p.x(), p.y(), p.theta())
            else:
                p = result.atPose3(X(k))
                cov = cov6_from_pose3(p, marginals.marginalCovariance(X(k))) if marginals else None
                M = p.matrix()
            poses[k], covs[k] = p, cov
            out.append(Estimate(stamp, M, cov))
        for stamp, k, rel in self._between:
            T = poses[k].compose(rel)
            M = matrix_from_planar(T.x(), T.y(), T.theta()) if self.planar2 else T.matrix()
            out.append(Estimate(stamp, M, covs[k]))
        out.sort(key=lambda e: e.stamp_ns)
        return out

    def config_in_effect(self) -> dict:
        doc = {"method": "fg", "mode": self.mode, "map": False, "imu": self.use_imu, "graph": self.cfg.model_dump(mode="json"),
               "odom_calibration": self.calibration(), "two_d": self.two_d, "restarts": self._n_restarts}
        if self.use_imu:
            mon = self.monitor
            doc["imu_check"] = {"accel_ok": mon.accel_ok, "gyro_ok": mon.gyro_ok, "odom_yaw_ok": mon.odom_yaw_ok,
                                "windows": mon.windows, "reasons": dict(mon.reasons), "imu_from_keyframe": self._imu_k0,
                                "orientation_axes": list(self.ori_axes)}
            doc["imu_noise"] = self.densities.to_dict()
            doc["wheel_stand"] = self.stand.summary()
        return doc
