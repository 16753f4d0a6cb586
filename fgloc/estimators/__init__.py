"""Estimators behind one streaming interface; `make_estimator` is the one place a method plugs in."""

from __future__ import annotations

from fgloc.config import FglocConfig
from fgloc.errors import DataError
from fgloc.estimators.base import Estimate, Estimator, OdometryBuffer, RunResult, Timing, run_estimator
from fgloc.types import SensorLog

__all__ = [
    "METHODS",
    "Estimate",
    "Estimator",
    "OdometryBuffer",
    "RunResult",
    "Timing",
    "make_estimator",
    "run_estimator",
]

# method name -> what it needs from the log; later issues add ekf, mcl and fg here
METHODS: dict[str, dict] = {
    "odom": {"requires": ("odom",), "uses_map": False, "description": "dead reckoning from wheel odometry"},
}


def make_estimator(
    method: str,
    sensor_log: SensorLog,
    *,
    initial_pose: tuple[float, float, float] | None = None,
    config: FglocConfig | None = None,
) -> Estimator:
    """Build the estimator `method` for `sensor_log`."""
    if method == "odom":
        from fgloc.estimators.odom import DeadReckoning

        if not sensor_log.odom:
            raise DataError("dead reckoning needs odometry and the log has none", sensor_log.source)
        cfg = (config or FglocConfig()).odom
        return DeadReckoning(
            output_at_scans=bool(sensor_log.scans),
            initial_pose=initial_pose if initial_pose is not None else cfg.initial_pose,
            interpolation=cfg.interpolation,
        )
    raise ValueError(f"unknown method {method!r}; available: {', '.join(METHODS)}")
