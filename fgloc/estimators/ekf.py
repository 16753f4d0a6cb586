"""EKF after robot_localization's `ekf_node` (the mapless baseline the paper ran): the
streaming estimator and the method plug-in.

Three layers: the 15-state filter core (`fgloc.estimators.ekf_filter`: motion model, predict,
correct), ros_filter.cpp's measurement handling and filter cycle over every configured input
(`fgloc.estimators.ekf_node.RlEkf`), and here the estimator the runner feeds plus `build`,
`config_input`, `dump_default_config`. The parameters are robot_localization's
(`fgloc.estimators.rl_params.RlParams`, parsed by the caller from the user's file).

Outputs (the fgloc contract): one estimate per scan stamp (per odometry stamp when the log has
no scans): the filter state, predicted from its last measurement to that stamp, in the world
frame (`odom`; with an initial pose the map, as robot_localization's set_pose). The covariance
is the 6 x 6 pose block (x y z roll pitch yaw; rows z, roll, pitch zero in two_d_mode).

Odometry whose twist is zero in the whole log while its pose moves (the Freiburg logs): the
twist entries of the first odometry input's config are fused as a differential pose instead
(robot_localization's `odom0_differential`, which turns pose changes into a velocity
measurement). Zero covariances are floored at 1e-9 in the update, as robot_localization does.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from fgloc.errors import ConfigError, DataError
from fgloc.estimators.base import Estimate, Estimator
from fgloc.estimators.ekf_filter import (
    POSE, STATE_NAMES, TWIST, Ekf, Measurement, euler_rate_matrix, motion_jacobian, motion_model, rotation_rpy, rpy_of,
)
from fgloc.estimators.ekf_node import RlEkf
from fgloc.estimators.rl_params import RlParams, planar_defaults
from fgloc.types import ImuRecord, OdomRecord, Record, ScanRecord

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
    "default_config",
    "dump_default_config",
    "euler_rate_matrix",
    "motion_jacobian",
    "motion_model",
    "parse_config",
    "rotation_rpy",
    "rpy_of",
]

log = logging.getLogger(__name__)

DESCRIPTION = "EKF of odometry + IMU after robot_localization's ekf_node (mapless)"
REQUIRES = ("odom",)
MAP = "none"


class EkfEstimator(Estimator):
    """Streaming EKF: feed odometry / IMU / scans in time order."""

    name = "ekf"

    def __init__(self, node: RlEkf, *, output_at_scans: bool) -> None:
        self.node = node
        self.output_at_scans = output_at_scans
        self._pending: list[int] = []

    # besides the log's own streams, the EKF reads the records of its other inputs (tagged with
    # their topic): the runner feeds SensorLog.records(inputs=True)
    reads_inputs = True

    def uses(self, record: Record) -> bool:
        if isinstance(record, ScanRecord):
            return self.output_at_scans
        if isinstance(record, ImuRecord):
            return bool(self.node._imu_inputs.get(record.topic))
        return bool(self.node._odom_inputs.get(record.topic))

    def feed(self, record: Record) -> list[Estimate]:
        node = self.node
        node.start(record.stamp_ns)
        node.run_until(record.stamp_ns)
        if isinstance(record, OdomRecord):
            node.add_odometry(record)
            if not self.output_at_scans and not record.topic:  # one estimate per stamp of the log's own odometry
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
            "inputs": {s.name: {"kind": s.kind, "topic": s.topic, "fused": self.node.fused.get(s.name, 0),
                                "rejected": self.node.rejected.get(s.name, 0)} for s in self.node.params.sensors},
        })
        return p


# ---------------------------------------------------------------------------- plug-in interface


def default_config() -> RlParams:
    """Without a parameter file: the planar defaults (`rl_params.planar_defaults`)."""
    return planar_defaults()


def parse_config(doc, source) -> RlParams:
    """A loaded robot_localization parameter file (ROS 2 or ROS 1 layout)."""
    from fgloc.estimators.rl_params import parse_rl_params

    return parse_rl_params(doc, source)


def dump_default_config() -> str:
    """The planar defaults as a robot_localization parameter file (ROS 2 layout), which
    `fgloc.method_config.load_method_config("ekf", path)` reads back to the same parameters."""
    import yaml

    cfg = planar_defaults()
    params: dict = {"frequency": cfg.frequency, "two_d_mode": cfg.two_d_mode, "map_frame": cfg.map_frame,
                    "odom_frame": cfg.odom_frame, "base_link_frame": cfg.base_link_frame, "world_frame": cfg.world}
    if cfg.sensor_timeout is not None:
        params["sensor_timeout"] = cfg.sensor_timeout
    for sensor in cfg.sensors:
        name = sensor.name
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

    odom_topic = (cfg.odom.topic or None) if cfg.odom else None
    imu_topic = (cfg.imu.topic or None) if cfg.imu else None
    primary = {"odom": odom_topic, "imu": imu_topic}
    inputs = {s.topic: s.kind for s in cfg.extra_inputs
              if s.topic and s.topic != primary["imu" if s.kind == "imu" else "odom"]}
    return InputConfig(odom_topic=odom_topic, imu_topic=imu_topic, static_tfs=list(cfg.static_tfs), inputs=inputs)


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
    imu_streams = [sensor_log.imu] + [r for r in sensor_log.inputs.values() if r and isinstance(r[0], ImuRecord)]
    for frame in {r.frame_id for stream in imu_streams for r in stream[:1]}:
        if frame not in ("", sensor_log.base_frame) and frame not in sensor_log.extrinsics:
            raise DataError(f"no transform from {sensor_log.base_frame} to {frame} (the IMU frame); supply it with "
                            f"--static-tf {sensor_log.base_frame} {frame} X Y Z ROLL PITCH YAW", sensor_log.source)
    primary = {kind: topic for kind, topic in sensor_log.topics.items() if kind in ("odom", "imu")}
    for s in cfg.extra_inputs:
        if s.topic != primary.get("imu" if s.kind == "imu" else "odom") and not sensor_log.inputs.get(s.topic):
            log.warning("%s: %s: no messages on %s; that input is unused", sensor_log.source, s.name, s.topic)
    node = RlEkf(params, sensor_log.extrinsics, base_frame=sensor_log.base_frame,
                 odom_twist_as_differential=fallback, initial_pose=options.initial_pose, primary_topics=primary)
    if not sensor_log.imu:
        node.imu = None
        node._imu_inputs[""] = []
    return EkfEstimator(node, output_at_scans=bool(sensor_log.scans))
