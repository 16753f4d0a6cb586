"""Estimators behind one streaming interface.

A method plugs in at one place: a module listed in `REGISTRY` that defines

    DESCRIPTION: str
    REQUIRES: tuple[str, ...]          # kinds of records it cannot do without: "odom", "imu", "scan"
    MAP: str                           # "none", "optional" or "required"
    def default_config() -> object                        # its config without a file
    def parse_config(doc, source) -> object               # a loaded --config document -> its typed config
                                                          # (ConfigError); fgloc.method_config reads the file
    def config_input(cfg) -> InputConfig                  # topics / static transforms its config names
    def build(sensor_log, cfg, options: MethodOptions) -> Estimator

Only the modules that exist are offered (`available_methods`), so `--method` lists what works.
"""

from __future__ import annotations

import importlib
import importlib.util
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

from fgloc.estimators.base import Estimate, Estimator, OdometryBuffer, RunResult, Timing, run_estimator

__all__ = [
    "REGISTRY",
    "Estimate",
    "Estimator",
    "MethodOptions",
    "OdometryBuffer",
    "RunResult",
    "Timing",
    "available_methods",
    "method_module",
    "run_estimator",
]

# method name -> module; a method whose module is not there yet is not offered
REGISTRY: dict[str, str] = {
    "odom": "fgloc.estimators.odom",
    "ekf": "fgloc.estimators.ekf",
    "mcl": "fgloc.estimators.mcl",
    "fg": "fgloc.estimators.graph",
}


@dataclass(slots=True)
class MethodOptions:
    """What the command line says beyond the method's own config."""

    initial_pose: tuple[float, float, float] | None = None  # x, y, yaw in the map
    global_start: bool = False  # start pose unknown (map-based methods)
    grid: Any = None  # OccupancyGrid from --map
    map_path: Path | None = None
    mode: str | None = None  # "batch" or "online" (fg); None: the method's default
    calibration: Any = None  # fgloc.calib result from --calib, applied by every method
    deskew: bool = True  # deskew scans that have a time_increment (also needs the config's input.deskew)


def available_methods() -> list[str]:
    """Methods whose module exists, in registry order."""
    return [name for name, module in REGISTRY.items() if importlib.util.find_spec(module) is not None]


def method_module(name: str) -> ModuleType:
    if name not in REGISTRY or importlib.util.find_spec(REGISTRY[name]) is None:
        raise ValueError(f"unknown method {name!r}; available: {', '.join(available_methods())}")
    return importlib.import_module(REGISTRY[name])
