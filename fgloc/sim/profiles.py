"""Sensor profiles of the simulated car, chosen per run (`fgloc simulate --sensors NAME`).

- `default`: the paper's car as DESIGN.md's table gives it (what every run used so far; its
  runs are byte-identical to those before the profiles existed).
- `ideal`: noise-free sensors and a perfectly known car: no slip, exact wheel radii and track,
  no IMU noise or bias, exact ranges without dropouts (for tests of the estimators' geometry).
- `harsh`: what real sensors of this class do beyond the default: a spinning lidar that sweeps
  while the robot moves (each beam cast from the pose at its own time, stamp = first beam,
  time_increment = 0.1 s / beams as real drivers report), scan and odometry stamps late by a
  fixed lag plus jitter, coarse encoders (x1 decoding of a 13 PPR motor encoder behind a
  30:1 gear: 390 counts per wheel revolution), wheel slip bursts, a per-run wheel radius
  error of up to +-1 % per wheel on top of the default's, unmapped objects added at
  random along the walls and in rooms, and the standstills and stops of real robots: 4-28 s
  at rest before and after the route (log-uniform per seed; the real recordings that start at
  rest stand 4.4-27.6 s), a stop every ~33 m along the way (log-normal, median 1.5 s; real: one
  per 25-32 m, median 1.2 s).

A profile is a set of SimConfig fields; fields set explicitly in a config (a `sim` section of
`--config FILE`) win over the profile's.
"""

from __future__ import annotations

import copy
import logging

from fgloc.errors import ConfigError
from fgloc.sim.config import SimConfig

__all__ = ["SENSOR_PROFILES", "profile_config", "sensor_profile"]

log = logging.getLogger(__name__)

SENSOR_PROFILES: dict[str, dict] = {
    "ideal": {
        "wheels": {"left_error": 0.0, "right_error": 0.0},
        "track": {"effective_factor": 1.0},
        "slip": {"sigma": 0.0},
        "gyro": {"noise_dps": 0.0, "bias_init_dps": [0.0, 0.0, 0.0], "bias_walk_dps_sqrt_s": 0.0},
        "accel": {"noise_mps2": 0.0, "bias_max_mps2": 0.0, "bias_walk_mps2_sqrt_s": 0.0},
        "lidar": {"noise_const_m": 0.0, "noise_rel": 0.0, "dropout": 0.0},
    },
    "default": {},
    "harsh": {
        "encoders": {"counts_per_rev": 390},
        "wheels": {"error_spread": 0.01},
        "slip": {"burst_rate_hz": 0.05, "burst_duration_s": 0.3, "burst_extra": 0.1},
        "odometry": {"stamp_lag_s": 0.004, "stamp_jitter_s": 0.003},
        "lidar": {"sweep": True, "stamp_lag_s": 0.01, "stamp_jitter_s": 0.002},
        "clutter": {"extra": 8},
        # stands and stops as the real recordings do (benchmarks/standstill_real.md)
        "controller": {"standstill_s": 4.0, "standstill_max_s": 28.0, "stops_per_m": 0.03,
                       "stop_median_s": 1.5, "stop_sigma_ln": 1.0},
    },
}


def _merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for key, value in over.items():
        out[key] = _merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def _explicit(model) -> dict:
    """The fields set explicitly in a (nested) pydantic model, as a nested dict."""
    out = {}
    for name in model.model_fields_set:
        value = getattr(model, name)
        out[name] = _explicit(value) if hasattr(value, "model_fields_set") else value
    return out


def sensor_profile(name: str, overrides: SimConfig | dict | None = None) -> SimConfig:
    """The SimConfig of profile `name`, with the fields `overrides` sets explicitly on top."""
    if name not in SENSOR_PROFILES:
        raise ConfigError(f"unknown sensor profile {name!r}; profiles: {', '.join(SENSOR_PROFILES)}")
    doc = SENSOR_PROFILES[name]
    if overrides is not None:
        doc = _merge(doc, overrides if isinstance(overrides, dict) else _explicit(overrides))
    return SimConfig.model_validate(doc)


def profile_config(sensors: str | None, config: SimConfig | None) -> tuple[SimConfig, str]:
    """(config in effect, profile name for truth.json). Without a profile the config is used as
    given: "default" when it equals the default car, else "custom"."""
    if sensors is None:
        cfg = config if config is not None else SimConfig()
        return cfg, "default" if cfg == SimConfig() else "custom"
    if sensors == "default" and config is not None:
        return config, "default" if config == SimConfig() else "default+custom"
    cfg = sensor_profile(sensors, config)
    return cfg, sensors if config is None or not _explicit(config) else f"{sensors}+custom"
