"""Reading each method's parameter file (`--config FILE`): the file layer between the command
line and the estimators, which take the parsed config and read no files themselves.

A method module offers `default_config()` and `parse_config(doc, source)` (a loaded YAML
document -> its typed config: robot_localization's RlParams, nav2's AmclParams, fgloc's
FglocConfig); `load_method_config` reads the file (size, alias and nesting limits of
`fgloc.io.safeyaml`) and hands the document over. A module that still reads its own file
(`load_config(path)`: fg's graph config) is called as before."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from fgloc.errors import ConfigError
from fgloc.estimators import method_module
from fgloc.io.safeyaml import load_yaml

__all__ = ["default_method_config", "load_amcl_params", "load_method_config", "load_rl_params"]

MAX_CONFIG_BYTES = 1_000_000
FILE_KINDS = {"ekf": "robot_localization parameter file", "mcl": "AMCL parameter file", "odom": "config"}


def default_method_config(method: str) -> Any:
    """The method's config without a file."""
    module = method_module(method)
    if hasattr(module, "default_config"):
        return module.default_config()
    return module.load_config(None)


def load_method_config(method: str, path: str | Path | None) -> Any:
    """The method's own config from `path` (None: its defaults); ConfigError naming the file."""
    if path is None:
        return default_method_config(method)
    module = method_module(method)
    path = Path(path)
    if not hasattr(module, "parse_config"):
        return module.load_config(path)
    doc = load_yaml(path, ConfigError, FILE_KINDS.get(method, "config"), max_bytes=MAX_CONFIG_BYTES)
    return module.parse_config(doc, path)


def load_rl_params(path: str | Path):
    """A robot_localization parameter file (ROS 2 or ROS 1 layout) -> RlParams."""
    return load_method_config("ekf", path)


def load_amcl_params(path: str | Path | None):
    """A nav2 / ROS 1 AMCL parameter file -> AmclParams; None gives nav2's defaults."""
    return load_method_config("mcl", path)
