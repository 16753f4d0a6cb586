"""fgloc's own settings: one pydantic section per component, defaults with their meaning.

`fgloc dump-config` prints the defaults; `--config FILE` reads a YAML with any subset of the
sections. Unknown keys and wrong types are errors (ConfigError, naming the file and the key),
never silently "fixed".
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from fgloc.errors import ConfigError, config_error
from fgloc.io.safeyaml import load_yaml
from fgloc.maps.config import MappingConfig
from fgloc.sim.config import SimConfig

__all__ = ["FglocConfig", "InputConfig", "MappingConfig", "OdomConfig", "load_config", "load_config_with", "parse_config"]

MAX_CONFIG_BYTES = 1_000_000


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)  # NaN / inf are wrong types here


class InputConfig(_Section):
    scan_topic: str | None = None  # sensor_msgs/LaserScan topic; None: /scan, else the only one
    odom_topic: str | None = None  # nav_msgs/Odometry topic; None: /odom, else the only one
    imu_topic: str | None = None  # sensor_msgs/Imu topic; None: /imu, else the only one
    base_frame: str | None = None  # the robot's base frame; None: the odometry's child frame (from /tf: base_link, else base_footprint)
    static_tfs: list[list[str | float]] = Field(default_factory=list)  # [PARENT, CHILD, X, Y, Z, ROLL, PITCH, YAW] each
    # further topics a method reads (robot_localization's odom1, imu1, pose0, twist0, ...): topic -> kind
    # (odom, imu, pose, twist); a topic missing from the bag is a warning, its input unused
    inputs: dict[str, Literal["odom", "imu", "pose", "twist"]] = Field(default_factory=dict)
    deskew: bool = True  # scans with a time_increment: each beam moved to the scan stamp's pose by the odometry (fgloc.deskew)
    deskew_rotation: Literal["imu", "odometry"] = "imu"  # rotation during a sweep from the gyro (when there is an IMU) or the odometry


class OdomConfig(_Section):
    initial_pose: tuple[float, float, float] | None = None  # x, y, yaw of the start in the map; None: the odom frame
    interpolation: Literal["linear", "nearest"] = "linear"  # odometry at a scan stamp: interpolated, or the nearest pose


class FglocConfig(_Section):
    input: InputConfig = Field(default_factory=InputConfig)
    odom: OdomConfig = Field(default_factory=OdomConfig)
    sim: SimConfig = Field(default_factory=SimConfig)
    map: MappingConfig = Field(default_factory=MappingConfig)  # `fgloc map`: the SLAM mapper


def load_config(path: str | Path) -> FglocConfig:
    """Read a YAML config (a subset of FglocConfig's sections)."""
    path = Path(path)
    return parse_config(load_yaml(path, ConfigError, "config", max_bytes=MAX_CONFIG_BYTES), path)


def parse_config(doc, path: str | Path = "<config>") -> FglocConfig:
    """A loaded YAML config document (a subset of FglocConfig's sections) -> FglocConfig."""
    path = Path(path)
    if doc is None:
        doc = {}
    if not isinstance(doc, dict):
        raise ConfigError("config must be a mapping of sections", path)
    try:
        return FglocConfig.model_validate(doc)
    except ValidationError as err:
        raise config_error(err, path) from err


def load_config_with(path: str | Path | None, name: str, model: type[BaseModel]) -> tuple[FglocConfig, BaseModel]:
    """(FglocConfig of fgloc's sections, `model` of section `name`) from one YAML file (a
    method's own section beside fgloc's, e.g. fg's `graph`); the defaults without a file."""
    if path is None:
        return FglocConfig(), model()
    path = Path(path)
    doc = load_yaml(path, ConfigError, "config", max_bytes=MAX_CONFIG_BYTES)
    doc = doc or {}
    if not isinstance(doc, dict):
        raise ConfigError("config must be a mapping of sections", path)
    own = doc.pop(name, {}) or {}
    try:
        return FglocConfig.model_validate(doc), model.model_validate(own)
    except ValidationError as err:
        raise config_error(err, path) from err


def dump_config(section: str | None = None) -> str:
    """The defaults as YAML, whole or one section."""
    doc = FglocConfig().model_dump(mode="json")
    if section is not None:
        doc = {section: doc[section]}
    return yaml.safe_dump(doc, sort_keys=False)
