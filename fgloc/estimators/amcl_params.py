"""AMCL parameters as nav2_amcl names them, read from the parameter files ROS users write.

`parse_amcl_params(doc, path)` accepts (the file is read by `fgloc.method_config.load_amcl_params`)

- the ROS 2 layout, `amcl: ros__parameters: {...}` (any node name, or `/**`), as in
  nav2_bringup's `nav2_params.yaml` (a file with several nodes: the `amcl` node is taken);
- a flat mapping of the parameters (`alpha1: 0.2 ...`), optionally under one node name;
- the ROS 1 amcl names (`odom_alpha1`, `laser_z_hit`, `kld_err`, `odom_model_type`, ...),
  translated to their nav2 equivalents.

Defaults are nav2_amcl's (`amcl_node.cpp`, `nav2_params.yaml`). Parameters that only concern ROS
plumbing (frame ids, tf broadcasting, QoS, saved poses, map topic, ...) are accepted and have no
effect; `scan_topic` selects the bag topic. Unknown keys and wrong types raise ConfigError
naming the file and the key, never silently "fixed".

fgloc's own keys (not in nav2): `odom_source` (`odom`: the wheel odometry is the motion input as
in AMCL; `ekf`: the paper's variant, an EKF of odometry + IMU), `resample_method`
(`low_variance`, or `multinomial` as nav2's pf.c samples), `odom_topic`, `imu_topic`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from fgloc.errors import ConfigError, config_error

__all__ = ["AmclInitialPose", "AmclParams", "ROS1_ALIASES", "params_from_mapping", "parse_amcl_params"]

MOTION_MODELS = {
    "nav2_amcl::DifferentialMotionModel": "differential",
    "nav2_amcl::OmniMotionModel": "omnidirectional",
    "differential": "differential",
    "omnidirectional": "omnidirectional",
    # ROS 1 odom_model_type values; the "-corrected" variants use the same sampling here
    "diff": "differential",
    "diff-corrected": "differential",
    "omni": "omnidirectional",
    "omni-corrected": "omnidirectional",
}

# ROS 1 amcl name -> nav2 name
ROS1_ALIASES = {
    "odom_alpha1": "alpha1",
    "odom_alpha2": "alpha2",
    "odom_alpha3": "alpha3",
    "odom_alpha4": "alpha4",
    "odom_alpha5": "alpha5",
    "odom_model_type": "robot_model_type",
    "laser_z_hit": "z_hit",
    "laser_z_short": "z_short",
    "laser_z_max": "z_max",
    "laser_z_rand": "z_rand",
    "laser_sigma_hit": "sigma_hit",
    "laser_lambda_short": "lambda_short",
    "laser_max_beams": "max_beams",
    "kld_err": "pf_err",
    "kld_z": "pf_z",
    "initial_pose_x": "initial_pose.x",
    "initial_pose_y": "initial_pose.y",
    "initial_pose_a": "initial_pose.yaw",
}

# accepted for compatibility, no effect in fgloc (ROS plumbing, or options fgloc does not model)
PLUMBING = (
    "base_frame_id", "global_frame_id", "odom_frame_id", "tf_broadcast", "transform_tolerance",
    "save_pose_rate", "initialize_at_saved_pose", "saved_pose_filepath", "map_topic",
    "first_map_only", "always_reset_initial_pose", "allow_parameter_qos_overrides",
    "introspection_mode", "freespace_downsampling", "use_sim_time", "use_map_topic",
    "gui_publish_rate", "selective_resampling", "restore_defaults", "bond_heartbeat_period",
    "receive_map_topic",
)


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class AmclInitialPose(_Strict):
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    yaw: float = 0.0


class AmclParams(_Strict):
    """nav2_amcl parameters (defaults as nav2's), plus fgloc's few own keys."""

    # motion model (odometry noise, Probabilistic Robotics' alpha1..alpha4; alpha5 omni strafe)
    alpha1: float = Field(0.2, ge=0)  # rotation noise from rotation
    alpha2: float = Field(0.2, ge=0)  # rotation noise from translation
    alpha3: float = Field(0.2, ge=0)  # translation noise from translation
    alpha4: float = Field(0.2, ge=0)  # translation noise from rotation
    alpha5: float = Field(0.2, ge=0)  # strafe noise from translation (omni only)
    robot_model_type: str = "nav2_amcl::DifferentialMotionModel"
    # laser model
    laser_model_type: Literal["likelihood_field", "beam", "likelihood_field_prob"] = "likelihood_field"
    laser_likelihood_max_dist: float = Field(2.0, gt=0)  # cap of the distance field (m)
    laser_max_range: float = 100.0  # <= 0: the scan's range_max
    laser_min_range: float = -1.0  # <= 0: the scan's range_min
    max_beams: int = Field(60, ge=0)
    z_hit: float = Field(0.5, ge=0)
    z_short: float = Field(0.05, ge=0)
    z_max: float = Field(0.05, ge=0)
    z_rand: float = Field(0.5, ge=0)
    sigma_hit: float = Field(0.2, gt=0)
    lambda_short: float = Field(0.1, gt=0)
    do_beamskip: bool = False  # accepted; beam skipping is not implemented (a warning)
    beam_skip_distance: float = 0.5
    beam_skip_error_threshold: float = 0.9
    beam_skip_threshold: float = 0.3
    # particle filter
    min_particles: int = Field(500, ge=1)
    max_particles: int = Field(2000, ge=1)
    pf_err: float = Field(0.05, gt=0)  # KLD bound on the error
    pf_z: float = Field(0.99, gt=0)  # KLD normal quantile, used as the value itself (as nav2 does)
    recovery_alpha_slow: float = Field(0.0, ge=0, le=1)
    recovery_alpha_fast: float = Field(0.0, ge=0, le=1)
    resample_interval: int = Field(1, ge=1)
    update_min_d: float = Field(0.25, ge=0)  # metres of odometry motion between filter updates
    update_min_a: float = Field(0.2, ge=0)  # radians of odometry rotation between filter updates
    random_seed: int = -1  # < 0: seed 0 (fgloc runs are reproducible)
    # initial pose (used with set_initial_pose when the command line gives none)
    set_initial_pose: bool = False
    initial_pose: AmclInitialPose = Field(default_factory=AmclInitialPose)
    # initial spread (ROS 1 amcl's names; nav2 fixes them at these values)
    initial_cov_xx: float = Field(0.5**2, gt=0)
    initial_cov_yy: float = Field(0.5**2, gt=0)
    initial_cov_aa: float = Field((math.pi / 12.0) ** 2, gt=0)
    # input
    scan_topic: str | None = None  # nav2 default "scan"; None: fgloc's default (/scan)
    # fgloc's own
    odom_source: Literal["odom", "ekf"] = "odom"  # motion input: wheel odometry, or EKF(odom + IMU)
    resample_method: Literal["low_variance", "multinomial"] = "low_variance"
    odom_topic: str | None = None
    imu_topic: str | None = None

    @field_validator("robot_model_type")
    @classmethod
    def _known_motion_model(cls, value: str) -> str:
        if value not in MOTION_MODELS:
            raise ValueError(f"unknown robot_model_type {value!r}; one of {', '.join(MOTION_MODELS)}")
        return value

    @property
    def motion_model(self) -> str:
        """'differential' or 'omnidirectional'."""
        return MOTION_MODELS[self.robot_model_type]

    @property
    def initial_cov(self) -> tuple[float, float, float]:
        """Variances of the initial Gaussian (nav2: 0.5 m, 0.5 m, pi/12 rad standard deviations)."""
        return (self.initial_cov_xx, self.initial_cov_yy, self.initial_cov_aa)


def _node_parameters(doc: dict[str, Any], path: Path) -> dict[str, Any]:
    """The parameter mapping of the amcl node in a ROS 2 / ROS 1 parameter file, or `doc` itself."""
    nodes = {k: v for k, v in doc.items() if isinstance(v, dict) and "ros__parameters" in v}
    if nodes:
        for name in ("amcl", "/amcl", "/**"):
            if name in nodes:
                return nodes[name]["ros__parameters"] or {}
        amcl_like = [k for k in nodes if str(k).rstrip("/").split("/")[-1] == "amcl"]
        if amcl_like:
            return nodes[amcl_like[0]]["ros__parameters"] or {}
        if len(nodes) == 1:
            return next(iter(nodes.values()))["ros__parameters"] or {}
        raise ConfigError(f"no amcl node among {', '.join(map(str, nodes))}", path)
    known = set(AmclParams.model_fields) | set(ROS1_ALIASES) | set(PLUMBING)
    if len(doc) == 1:
        (name, inner), = doc.items()
        if name not in known and isinstance(inner, dict):  # flat parameters under a node name
            return inner
    return doc


def _flatten(params: dict[str, Any]) -> dict[str, Any]:
    """Dotted keys ("initial_pose.x") into nested ones, ROS 1 names into nav2 names."""
    out: dict[str, Any] = {}
    for key, value in params.items():
        key = ROS1_ALIASES.get(str(key), str(key))
        if "." in key:
            head, tail = key.split(".", 1)
            out.setdefault(head, {})
            if isinstance(out[head], dict):
                out[head][tail] = value
            continue
        if key in out and isinstance(out[key], dict) and isinstance(value, dict):
            out[key].update(value)
        else:
            out[key] = value
    return out


def params_from_mapping(params: dict[str, Any], path: str | Path = "<config>") -> AmclParams:
    """Validate a parameter mapping (nav2 or ROS 1 names) into AmclParams."""
    path = Path(path)
    doc = _flatten(params)
    for key in PLUMBING:
        doc.pop(key, None)
    try:
        cfg = AmclParams.model_validate(doc)
    except ValidationError as err:
        raise config_error(err, path) from err
    if cfg.min_particles > cfg.max_particles:
        raise ConfigError(
            f"min_particles: {cfg.min_particles} is more than max_particles {cfg.max_particles}", path
        )
    return cfg


def parse_amcl_params(doc: Any, path: str | Path = "<config>") -> AmclParams:
    """A loaded nav2 / ROS 1 AMCL parameter file (either layout) -> AmclParams."""
    path = Path(path)
    if doc is None:
        doc = {}
    if not isinstance(doc, dict):
        raise ConfigError("config must be a mapping of AMCL parameters", path)
    params = _node_parameters(doc, path)
    if not isinstance(params, dict):
        raise ConfigError("ros__parameters must be a mapping", path)
    return params_from_mapping(params, path)
