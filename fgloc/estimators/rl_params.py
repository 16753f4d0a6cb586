"""robot_localization parameter files, as users write them, for `--method ekf --config FILE`.

Two layouts are read:

- ROS 2: `NODE_NAME: {ros__parameters: {...}}` (also `/**:`). A file may hold several nodes
  (robot_localization's own test files hold the filter node and a test node); the one whose
  parameters are filter parameters is used, and more than one such node is an error.
- ROS 1: the flat `rosparam` layout (`frequency: 30`, `odom0: /odom`, ...), optionally under
  one node namespace (`ekf_se: {frequency: ...}`).

Parameter names and meanings follow robot_localization's `ekf_node` (params/ekf.yaml). As in
robot_localization, any number of inputs of each type: `odomN` (nav_msgs/Odometry), `imuN`
(sensor_msgs/Imu), `poseN` (geometry_msgs/PoseWithCovarianceStamped), `twistN`
(geometry_msgs/TwistWithCovarianceStamped), each with its own config vector, differential /
relative flags and rejection thresholds. Keys robot_localization does not know, and values of
the wrong type, are errors: one ConfigError naming the file and listing every bad key at once.
Keys it knows that have no meaning for an offline run (tf publishing, diagnostics, queue sizes,
control input, lagged smoothing, ...) are accepted and ignored; they are listed in
`IGNORED_KEYS` / `IGNORED_SENSOR_SUFFIXES`. Topics are resolved as a node in the root namespace
resolves them (`example/odom` is `/example/odom`).

Reading the file is the caller's (`fgloc.method_config.load_rl_params`); this module parses the
loaded document into `RlParams`.

fgloc extension: `static_tfs: [[PARENT, CHILD, X, Y, Z, ROLL, PITCH, YAW], ...]` (the
`--static-tf` words) for bags without /tf_static.

With no file, `planar_defaults()` suits a planar wheeled robot: two_d_mode, odometry vx, vy
and yaw rate, IMU yaw rate and x / y acceleration with gravity removed.
"""

from __future__ import annotations

import logging
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fgloc.errors import ConfigError

__all__ = [
    "IGNORED_KEYS",
    "IGNORED_SENSOR_SUFFIXES",
    "RlParams",
    "SensorParams",
    "STATE_NAMES",
    "parse_rl_params",
    "planar_defaults",
]

log = logging.getLogger(__name__)

STATE_SIZE = 15
STATE_NAMES = ("x", "y", "z", "roll", "pitch", "yaw", "vx", "vy", "vz", "vroll", "vpitch", "vyaw", "ax", "ay", "az")

# robot_localization's defaults (filter_base.cpp reset(); ros_filter.cpp loadParams())
RL_PROCESS_NOISE_DIAGONAL = (0.05, 0.05, 0.06, 0.03, 0.03, 0.06, 0.025, 0.025, 0.04, 0.01, 0.01, 0.02, 0.01, 0.01, 0.015)
RL_INITIAL_COVARIANCE = 1e-9
GRAVITY_MPS2 = 9.80665

# known to robot_localization, no meaning offline: accepted, ignored
IGNORED_KEYS = frozenset({
    "use_sim_time", "clear_params", "filter_type", "print_diagnostics", "debug", "debug_out_file",
    "publish_tf", "publish_acceleration", "permit_corrected_publication", "transform_time_offset",
    "transform_timeout", "tf_prefix", "base_link_frame_output", "silent_tf_failure", "smooth_lagged_data",
    "history_length", "reset_on_time_jump", "disabled_at_startup", "invert_tf", "use_control",
    "stamped_control", "control_timeout", "control_config", "acceleration_limits", "deceleration_limits",
    "acceleration_gains", "deceleration_gains", "initial_state", "qos_overrides",
})
IGNORED_SENSOR_SUFFIXES = frozenset({"queue_size", "nodelay", "pose_use_child_frame"})

_FLOAT_KEYS = {"frequency", "sensor_timeout", "gravitational_acceleration"}
_BOOL_KEYS = {"two_d_mode", "predict_to_current_time", "dynamic_process_noise_covariance"}
_STR_KEYS = {"map_frame", "odom_frame", "base_link_frame", "world_frame"}
_MATRIX_KEYS = {"process_noise_covariance", "initial_estimate_covariance"}
_SENSOR_KEY = re.compile(r"^(odom|imu|pose|twist)(\d+)(?:_(.+))?$")
_SENSOR_SUFFIXES = {
    "odom": {"config", "differential", "relative", "pose_rejection_threshold", "twist_rejection_threshold"},
    "imu": {"config", "differential", "relative", "pose_rejection_threshold", "twist_rejection_threshold",
            "linear_acceleration_rejection_threshold", "remove_gravitational_acceleration"},
    "pose": {"config", "differential", "relative", "rejection_threshold"},
    "twist": {"config", "rejection_threshold"},
}
SENSOR_KINDS = ("odom", "imu", "pose", "twist")
# keys that make a ROS 2 node a filter node (a test node's parameters have none of them)
_FILTER_MARKERS = _FLOAT_KEYS | _BOOL_KEYS | _STR_KEYS | _MATRIX_KEYS | {"odom0", "imu0", "pose0", "twist0"}


@dataclass(slots=True)
class SensorParams:
    """One `odomN` / `imuN` / `poseN` / `twistN` input: its topic and what robot_localization
    does with it."""

    kind: str  # "odom", "imu", "pose" or "twist"
    topic: str
    config: np.ndarray  # 15 bools: which state variables this sensor measures
    differential: bool = False
    relative: bool = False
    pose_rejection_threshold: float = math.inf  # Mahalanobis distance (sigmas); inf: never reject
    twist_rejection_threshold: float = math.inf
    linear_acceleration_rejection_threshold: float = math.inf
    remove_gravitational_acceleration: bool = False  # IMU only
    index: int = 0  # the N of odomN

    @property
    def name(self) -> str:
        return f"{self.kind}{self.index}"

    def to_dict(self) -> dict:
        return {
            "topic": self.topic,
            "config": [bool(b) for b in self.config],
            "differential": self.differential,
            "relative": self.relative,
            "pose_rejection_threshold": self.pose_rejection_threshold,
            "twist_rejection_threshold": self.twist_rejection_threshold,
            "linear_acceleration_rejection_threshold": self.linear_acceleration_rejection_threshold,
            "remove_gravitational_acceleration": self.remove_gravitational_acceleration,
        }


@dataclass(slots=True)
class RlParams:
    """The robot_localization parameters fgloc's EKF uses (names as in ekf_node)."""

    frequency: float = 30.0  # Hz of the filter cycle
    sensor_timeout: float | None = None  # s without measurements before predicting alone; None: 1 / frequency
    two_d_mode: bool = False
    map_frame: str = "map"
    odom_frame: str = "odom"
    base_link_frame: str = "base_link"
    world_frame: str | None = None  # None: odom_frame
    predict_to_current_time: bool = False
    dynamic_process_noise_covariance: bool = False
    gravitational_acceleration: float = GRAVITY_MPS2
    process_noise_covariance: np.ndarray = field(default_factory=lambda: np.diag(RL_PROCESS_NOISE_DIAGONAL))
    initial_estimate_covariance: np.ndarray = field(default_factory=lambda: RL_INITIAL_COVARIANCE * np.eye(STATE_SIZE))
    sensors: list[SensorParams] = field(default_factory=list)  # every input, by kind then index
    static_tfs: list[list[str | float]] = field(default_factory=list)
    source: str | None = None  # the file read; None: built-in defaults
    layout: str = "defaults"  # "ros2", "ros1" or "defaults"
    ignored: list[str] = field(default_factory=list)  # known keys with no meaning offline

    @property
    def sensor_timeout_s(self) -> float:
        return self.sensor_timeout if self.sensor_timeout is not None else 1.0 / self.frequency

    @property
    def world(self) -> str:
        return self.world_frame or self.odom_frame

    def of_kind(self, kind: str) -> list[SensorParams]:
        return [s for s in self.sensors if s.kind == kind]

    @property
    def odom(self) -> SensorParams | None:
        """The first odometry input (lowest N): its topic is the bag's odometry stream."""
        return next(iter(self.of_kind("odom")), None)

    @property
    def imu(self) -> SensorParams | None:
        """The first IMU input (lowest N): its topic is the bag's IMU stream."""
        return next(iter(self.of_kind("imu")), None)

    @property
    def extra_inputs(self) -> list[SensorParams]:
        """Every input besides the first odometry and the first IMU (read as tagged records)."""
        return [s for s in self.sensors if s is not self.odom and s is not self.imu]

    def to_dict(self) -> dict:
        return {
            "source": self.source,
            "layout": self.layout,
            "frequency": self.frequency,
            "sensor_timeout": self.sensor_timeout_s,
            "two_d_mode": self.two_d_mode,
            "world_frame": self.world,
            "predict_to_current_time": self.predict_to_current_time,
            "dynamic_process_noise_covariance": self.dynamic_process_noise_covariance,
            "gravitational_acceleration": self.gravitational_acceleration,
            "process_noise_covariance_diagonal": [float(v) for v in np.diag(self.process_noise_covariance)],
            "initial_estimate_covariance_diagonal": [float(v) for v in np.diag(self.initial_estimate_covariance)],
            **{s.name: s.to_dict() for s in self.sensors},
            "static_tfs": self.static_tfs,
            "ignored": self.ignored,
        }


def _flags(*names: str) -> np.ndarray:
    v = np.zeros(STATE_SIZE, dtype=bool)
    for n in names:
        v[STATE_NAMES.index(n)] = True
    return v


def planar_defaults() -> RlParams:
    """fgloc's EKF without a config file: a planar wheeled robot, odometry twist + IMU."""
    return RlParams(
        frequency=50.0,
        two_d_mode=True,
        sensors=[SensorParams("odom", "", _flags("vx", "vy", "vyaw")),
                 SensorParams("imu", "", _flags("vyaw", "ax", "ay"), remove_gravitational_acceleration=True)],
        layout="defaults",
    )


# ---------------------------------------------------------------------------- parsing


def _filter_params(doc: Any, path: Path | str) -> tuple[dict, str]:
    """The flat parameter mapping of the filter node, and the layout it was found in."""
    if doc is None:
        return {}, "ros1"
    if not isinstance(doc, dict):
        raise ConfigError("config must be a mapping of robot_localization parameters", path)
    nodes = {k: v for k, v in doc.items() if isinstance(v, dict) and "ros__parameters" in v}
    if nodes:
        if len(nodes) != len(doc):
            stray = next(k for k in doc if k not in nodes)
            raise ConfigError(f"{stray}: unknown key (a ROS 2 file holds only NODE: ros__parameters: ...)", path)
        for name, node in nodes.items():
            extra = [k for k in node if k != "ros__parameters"]
            if extra:
                raise ConfigError(f"{name}.{extra[0]}: unknown key (expected only ros__parameters)", path)
            if not isinstance(node["ros__parameters"], dict):
                raise ConfigError(f"{name}.ros__parameters: must be a mapping", path)
        filters = {n: v["ros__parameters"] for n, v in nodes.items() if _FILTER_MARKERS & set(v["ros__parameters"])}
        if len(filters) > 1:
            raise ConfigError(f"several filter nodes ({', '.join(map(str, filters))}); give a file with one", path)
        if not filters:
            raise ConfigError(f"no node holds robot_localization filter parameters ({', '.join(map(str, nodes))})", path)
        (name, params), = filters.items()
        skipped = [str(n) for n in nodes if n != name]
        if skipped:
            log.info("%s: using node %s; ignoring %s", path, name, ", ".join(skipped))
        return params, "ros2"
    if len(doc) == 1:  # ROS 1 parameters under one node namespace
        (name, inner), = doc.items()
        if isinstance(inner, dict) and not _looks_known(str(name)):
            return inner, "ros1"
    return doc, "ros1"


def _looks_known(key: str) -> bool:
    return key in _FILTER_MARKERS or key in IGNORED_KEYS or key == "static_tfs" or bool(_SENSOR_KEY.match(key))


_FLOAT_TEXT = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")


def _number(value: Any, key: str, path) -> float:
    # PyYAML (YAML 1.1) reads `1e-9` (no dot) as a string; ROS's parsers read it as a number
    if isinstance(value, str) and _FLOAT_TEXT.match(value.strip()):
        value = float(value)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{key}: expected a number, got {value!r}", path)
    if not math.isfinite(value):
        raise ConfigError(f"{key}: must be finite", path)
    return float(value)


def _bool(value: Any, key: str, path) -> bool:
    if not isinstance(value, bool):
        raise ConfigError(f"{key}: expected true or false, got {value!r}", path)
    return value


def _string(value: Any, key: str, path) -> str:
    if not isinstance(value, str):
        raise ConfigError(f"{key}: expected a string, got {value!r}", path)
    return value


def _matrix(value: Any, key: str, path) -> np.ndarray:
    if not isinstance(value, list) or len(value) not in (STATE_SIZE, STATE_SIZE * STATE_SIZE):
        n = len(value) if isinstance(value, list) else type(value).__name__
        raise ConfigError(f"{key}: expected a list of {STATE_SIZE} (diagonal) or {STATE_SIZE * STATE_SIZE} numbers, got {n}", path)
    nums = np.array([_number(v, key, path) for v in value])
    M = np.diag(nums) if len(nums) == STATE_SIZE else nums.reshape(STATE_SIZE, STATE_SIZE)
    if np.any(np.diag(M) < 0):
        raise ConfigError(f"{key}: diagonal entries must be >= 0", path)
    return M


def _config_vector(value: Any, key: str, path) -> np.ndarray:
    if not isinstance(value, list) or len(value) != STATE_SIZE or not all(isinstance(v, bool) for v in value):
        raise ConfigError(f"{key}: expected a list of {STATE_SIZE} true/false values ({' '.join(STATE_NAMES)})", path)
    return np.array(value, dtype=bool)


def parse_rl_params(doc: Any, path: str | Path = "<config>") -> RlParams:
    """RlParams from a loaded YAML document (either layout). Every bad key is listed in one
    ConfigError naming `path`."""
    params, layout = _filter_params(doc, path)
    out = RlParams(source=str(path), layout=layout)
    errors: list[str] = []
    sensors: dict[tuple[str, int], dict[str, Any]] = {}
    for key, value in params.items():
        key = str(key)
        try:
            if key in _FLOAT_KEYS:
                setattr(out, key, _number(value, key, path))
            elif key in _BOOL_KEYS:
                setattr(out, key, _bool(value, key, path))
            elif key in _STR_KEYS:
                setattr(out, key, _string(value, key, path).lstrip("/"))
            elif key in _MATRIX_KEYS:
                setattr(out, key, _matrix(value, key, path))
            elif key in IGNORED_KEYS:
                out.ignored.append(key)
            elif key == "static_tfs":
                if not isinstance(value, list) or not all(isinstance(e, list) and len(e) == 8 for e in value):
                    raise ConfigError("static_tfs: expected a list of [PARENT, CHILD, X, Y, Z, ROLL, PITCH, YAW]", path)
                out.static_tfs = [[str(w) if i < 2 else _number(w, "static_tfs", path) for i, w in enumerate(e)] for e in value]
            else:
                m = _SENSOR_KEY.match(key)
                if m is None or (m.group(3) is not None and m.group(3) not in _SENSOR_SUFFIXES[m.group(1)] | IGNORED_SENSOR_SUFFIXES):
                    raise ConfigError(f"{key}: unknown key (not a robot_localization ekf_node parameter)", path)
                kind, index, suffix = m.group(1), int(m.group(2)), m.group(3) or "topic"
                if suffix in IGNORED_SENSOR_SUFFIXES:
                    out.ignored.append(key)
                    continue
                sensors.setdefault((kind, index), {})[suffix] = (key, value)
        except ConfigError as err:
            errors.append(_bare(err, path))
    for key, bad in (("frequency", out.frequency <= 0), ("sensor_timeout", out.sensor_timeout is not None and out.sensor_timeout <= 0),
                     ("gravitational_acceleration", out.gravitational_acceleration <= 0)):
        if bad:
            errors.append(f"{key}: must be > 0")
    for (kind, index), entries in sorted(sensors.items(), key=lambda e: (SENSOR_KINDS.index(e[0][0]), e[0][1])):
        if "topic" not in entries:
            first_key = next(iter(entries.values()))[0]
            errors.append(f"{first_key}: {kind}{index} settings without the {kind}{index} topic")
            continue
        try:
            out.sensors.append(_sensor(kind, index, entries, path, errors))
        except ConfigError as err:
            errors.append(_bare(err, path))
    if not out.of_kind("odom"):
        errors.append("odom0: missing (the EKF needs wheel odometry)")
    if errors:
        raise ConfigError("; ".join(errors), path)
    return out


def _bare(err: ConfigError, path) -> str:
    """The message of `err` without the file name the error prefixes (listed once at the end)."""
    text = str(err)
    prefix = f"{path}: "
    return text[len(prefix):] if text.startswith(prefix) else text


def _resolve_topic(topic: str) -> str:
    """A topic as a node in the root namespace resolves it: relative names get a leading '/'."""
    topic = topic.strip()
    return topic if not topic or topic.startswith("/") else "/" + topic


def _sensor(kind: str, index: int, entries: dict[str, tuple[str, Any]], path, errors: list[str]) -> SensorParams:
    key, topic = entries["topic"]
    s = SensorParams(kind, _resolve_topic(_string(topic, key, path)), np.zeros(STATE_SIZE, dtype=bool), index=index)
    for suffix, (key, value) in entries.items():
        if suffix == "topic":
            continue
        try:
            if suffix == "config":
                s.config = _config_vector(value, key, path)
            elif suffix in ("differential", "relative", "remove_gravitational_acceleration"):
                setattr(s, suffix, _bool(value, key, path))
            elif suffix == "rejection_threshold":  # poseN / twistN: one threshold, for what the message holds
                v = _positive(value, key, path)
                if kind == "twist":
                    s.twist_rejection_threshold = v
                else:
                    s.pose_rejection_threshold = v
            else:
                setattr(s, suffix, _positive(value, key, path))
        except ConfigError as err:
            errors.append(_bare(err, path))
    if kind == "twist" and s.config[:6].any():
        log.info("%s: %s_config selects pose variables; a twist message has none (ignored, as robot_localization does)", path, s.name)
    if s.differential and s.relative:
        log.warning("%s: %s_differential and %s_relative are both true; using differential (as robot_localization does)", path, s.name, s.name)
        s.relative = False
    return s


def _positive(value: Any, key: str, path) -> float:
    v = _number(value, key, path)
    if v <= 0:
        raise ConfigError(f"{key}: must be > 0", path)
    return v
