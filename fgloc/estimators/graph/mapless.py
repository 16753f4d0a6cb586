"""Mapless factor graph (the paper's section-3 job): Pose3 keyframes at scan stamps (at each
odometry stamp when the log has no scans), wheel-odometry between-factors, a planar prior, and,
when the log has an IMU, CombinedImuFactor preintegration with velocity and bias states (gravity
along z, the IMU extrinsic applied). Poses in the odom frame, or the map frame with an initial pose.

With an IMU, the odometry calibrates itself (outer loop, `odom_calibration`): per keyframe a
recursive least-squares fit of the raw gyro yaw increment = angular_scale * odometry yaw +
yaw_per_m * odometry distance + gyro_bias_z * dt, and each odometry increment enters the graph
corrected by the current fit (no extra graph states, ~30 us per keyframe). On the office loop it
converges to angular scale 0.870 (truth 0.8704: the skid-steer track factor 1.15) and -0.030 rad/m
(the wheel-radius asymmetry, predicted (eR - eL) / (2 b) = -0.0307 rad/m). On a straight run the
odometry yaw is itself proportional to the distance, so the two are not separable there (only
their sum, which is what the correction uses). The linear scale (truth 1.001) is not observable
from odometry + IMU alone (the accelerometer bias hides it) and stays 1."""

from __future__ import annotations

import logging
from collections import deque

import gtsam
import numpy as np

from fgloc.estimators.base import Estimate, Estimator, OdometryBuffer
from fgloc.estimators.graph.config import GraphConfig
from fgloc.estimators.graph.factors import (
    cov6_from_pose3, imu_params, odom_between_pose3, planar_prior, pose3_from_matrix,
)
from fgloc.estimators.graph.keys import B, V, X
from fgloc.estimators.graph.mapbased import make_smoother
from fgloc.types import ImuRecord, OdomRecord, Record, ScanRecord, matrix_from_planar

__all__ = ["MaplessGraph"]

log = logging.getLogger(__name__)


class MaplessGraph(Estimator):
    name = "fg"

    def __init__(self, cfg: GraphConfig, *, imu_T: np.ndarray | None, initial_pose, mode: str, output_at_scans: bool) -> None:
        self.cfg = cfg
        self.mode = mode
        self.use_imu = imu_T is not None
        self.output_at_scans = output_at_scans
        self.start = matrix_from_planar(*initial_pose) if initial_pose is not None else np.eye(4)
        self._odom = OdometryBuffer()
        self._pending: deque[int] = deque()
        self._imu: deque[ImuRecord] = deque()
        self._imu_t: int | None = None  # stamp up to which IMU is integrated
        self._last_imu: ImuRecord | None = None
        if self.use_imu:
            self.params = imu_params(cfg.imu, imu_T)
            self.pim = gtsam.PreintegratedCombinedMeasurements(self.params, gtsam.imuBias.ConstantBias())
        self._k = -1
        self._last_odom: np.ndarray | None = None
        self._state: gtsam.NavState | None = None
        self._bias = gtsam.imuBias.ConstantBias()
        self._stamps: list[int] = []
        # odometry self-calibration: theta = (angular scale, yaw per m, gyro z bias), RLS
        self._calib = self.use_imu and cfg.odom_calibration
        self._theta = np.array([1.0, 0.0, 0.0])
        self._P = np.diag(np.square(cfg.calib_prior_sigma))
        self._gyro_yaw = 0.0  # raw gyro yaw (base_link z) integrated since the last keyframe
        self._Rz = np.asarray(imu_T, dtype=float)[2, :3] if self.use_imu else np.array([0.0, 0.0, 1.0])
        self._n_calib = 0
        if mode == "online":
            self.smoother = make_smoother(cfg.smoother, cfg.lag_s)
        else:
            self.graph = gtsam.NonlinearFactorGraph()
            self.values = gtsam.Values()

    def uses(self, record: Record) -> bool:
        return isinstance(record, OdomRecord) or (self.output_at_scans and isinstance(record, ScanRecord)) or (
            self.use_imu and isinstance(record, ImuRecord))

    def _ready(self, stamp: int) -> bool:
        return self._odom.covers(stamp) and (not self.use_imu or (self._last_imu is not None and self._last_imu.stamp_ns >= stamp))

    def feed(self, record: Record) -> list[Estimate]:
        if isinstance(record, OdomRecord):
            self._odom.add(record.stamp_ns, record.position, record.orientation)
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
        if len(self._odom):
            while self._pending and self._odom.covers(self._pending[0]):
                est = self._process(self._pending.popleft())
                if est is not None:
                    out.append(est)
        if self.mode == "batch":
            out.extend(self._solve_batch())
        return out

    def _integrate_imu(self, stamp: int) -> None:
        """Preintegrate every IMU sample up to `stamp` (each held over the interval before it)."""
        while self._imu and self._imu[0].stamp_ns <= stamp:
            m = self._imu.popleft()
            if self._imu_t is not None and m.stamp_ns > self._imu_t:
                dt = (m.stamp_ns - self._imu_t) * 1e-9
                self.pim.integrateMeasurement(m.linear_acceleration, m.angular_velocity, dt)
                self._gyro_yaw += float(self._Rz @ m.angular_velocity) * dt
            self._imu_t = m.stamp_ns if self._imu_t is None else max(self._imu_t, m.stamp_ns)
        if self._imu_t is not None and stamp > self._imu_t:
            m = self._imu[0] if self._imu else self._last_imu  # the next sample, or the last one held
            dt = (stamp - self._imu_t) * 1e-9
            self.pim.integrateMeasurement(m.linear_acceleration, m.angular_velocity, dt)
            self._gyro_yaw += float(self._Rz @ m.angular_velocity) * dt
            self._imu_t = stamp

    def _process(self, stamp: int) -> Estimate | None:
        odom_T = self._odom.pose_at(stamp)
        k = self._k + 1
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        cfg = self.cfg
        zs, ts = cfg.planar_sigma
        if k == 0:
            pose = pose3_from_matrix(self.start)
            graph.add(gtsam.PriorFactorPose3(X(0), pose, gtsam.noiseModel.Diagonal.Sigmas(np.full(6, 1e-4))))
            if self.use_imu:
                graph.add(gtsam.PriorFactorVector(V(0), np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, 0.01)))
                sig = np.r_[np.full(3, cfg.imu.accel_bias_prior), np.full(3, cfg.imu.gyro_bias_prior)]
                graph.add(gtsam.PriorFactorConstantBias(B(0), gtsam.imuBias.ConstantBias(), gtsam.noiseModel.Diagonal.Sigmas(sig)))
                values.insert(V(0), np.zeros(3))
                values.insert(B(0), self._bias)
                self._integrate_imu(stamp)
                self.pim.resetIntegrationAndSetBias(self._bias)
                self._gyro_yaw = 0.0
            self._state = gtsam.NavState(pose, np.zeros(3))
        else:
            delta = pose3_from_matrix(np.linalg.inv(self._last_odom) @ odom_T)
            if self._calib:
                self._integrate_imu(stamp)
                delta = self._calibrate(delta, (stamp - self._stamps[-1]) * 1e-9)
            pose = self._state.pose().compose(delta)
            if self.use_imu:
                graph.add(odom_between_pose3(X(k - 1), X(k), delta, cfg.odom, yaw_per_rad=cfg.odom_yaw_sigma_with_imu,
                                             yaw_per_m=cfg.odom_yaw_per_m_with_imu, yaw_floor=cfg.odom_yaw_floor_with_imu, tilt_sigma=0.05))
            else:
                graph.add(odom_between_pose3(X(k - 1), X(k), delta, cfg.odom, tilt_sigma=0.05))
            vel = self._state.velocity()
            if self.use_imu:
                self._integrate_imu(stamp)
                graph.add(gtsam.CombinedImuFactor(X(k - 1), V(k - 1), X(k), V(k), B(k - 1), B(k), self.pim))
                vel = self.pim.predict(self._state, self._bias).velocity()
                values.insert(V(k), vel)
                values.insert(B(k), self._bias)
            graph.add(planar_prior(X(k), pose, zs, ts))
        values.insert(X(k), pose)
        self._k, self._last_odom = k, odom_T
        self._stamps.append(stamp)
        if self.mode == "batch":
            self.graph.push_back(graph)
            self.values.insert(values)
            self._state = gtsam.NavState(pose, np.asarray(vel if k else np.zeros(3)))
            if self.use_imu:
                self.pim.resetIntegrationAndSetBias(self._bias)
            return None
        stamps = gtsam.FixedLagSmootherKeyTimestampMap()
        t = stamp * 1e-9
        for key in ([X(k), V(k), B(k)] if self.use_imu else [X(k)]):
            stamps.insert((key, t))
        self.smoother.update(graph, values, stamps)
        est = self.smoother.calculateEstimatePose3(X(k))
        cov = self.smoother.marginalCovariance(X(k))
        if self.use_imu:
            self._bias = self.smoother.calculateEstimateConstantBias(B(k))
            vel = self.smoother.calculateEstimateVector(V(k))
            self.pim.resetIntegrationAndSetBias(self._bias)
        else:
            vel = np.zeros(3)
        self._state = gtsam.NavState(est, np.asarray(vel))
        return Estimate(stamp, est.matrix(), cov6_from_pose3(est, cov))

    def _calibrate(self, delta: gtsam.Pose3, dt: float) -> gtsam.Pose3:
        """One RLS update of (angular scale, yaw per m, gyro bias) from this keyframe's raw gyro
        yaw vs the odometry increment, then the increment corrected by the fit: yaw
        s * yaw + k * d, the translation turned by half the yaw correction (midpoint model)."""
        t = delta.translation()
        yaw = delta.rotation().yaw()
        dist = float(np.hypot(t[0], t[1]))
        phi = np.array([yaw, dist, dt])
        y, self._gyro_yaw = self._gyro_yaw, 0.0
        r2 = self.cfg.calib_meas_sigma**2
        Pphi = self._P @ phi
        gain = Pphi / (r2 + phi @ Pphi)
        self._theta = self._theta + gain * (y - phi @ self._theta)
        self._P = self._P - np.outer(gain, Pphi)
        self._n_calib += 1
        s, kpm, _ = self._theta
        new_yaw = s * yaw + kpm * dist
        corr = new_yaw - yaw
        rot_half = gtsam.Rot3.Yaw(0.5 * corr)
        return gtsam.Pose3(delta.rotation().compose(gtsam.Rot3.Yaw(corr)), rot_half.rotate(t))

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
        result = gtsam.LevenbergMarquardtOptimizer(self.graph, self.values, gtsam.LevenbergMarquardtParams()).optimize()
        marginals = gtsam.Marginals(self.graph, result)
        out = []
        for k, stamp in enumerate(self._stamps):
            p = result.atPose3(X(k))
            out.append(Estimate(stamp, p.matrix(), cov6_from_pose3(p, marginals.marginalCovariance(X(k)))))
        return out

    def config_in_effect(self) -> dict:
        return {"method": "fg", "mode": self.mode, "map": False, "imu": self.use_imu, "graph": self.cfg.model_dump(mode="json"),
                "odom_calibration": self.calibration()}
