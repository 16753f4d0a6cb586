"""One library function per command: the CLI and the tests both call these."""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from fgloc.config import FglocConfig
from fgloc.estimators import METHODS, RunResult, make_estimator, run_estimator
from fgloc.io import read_log
from fgloc.io.atomic import atomic_path
from fgloc.io.frames import StaticTransform
from fgloc.io.tum import write_tum
from fgloc.types import SensorLog, Trajectory

__all__ = ["LocalizeResult", "load_sensor_log", "localize", "write_timing"]

log = logging.getLogger(__name__)


@dataclass(slots=True)
class LocalizeResult:
    run: RunResult
    sensor_log: SensorLog

    @property
    def trajectory(self) -> Trajectory:
        return self.run.trajectory


def static_tfs_from(config: FglocConfig, extra_words: Sequence[Sequence[str]] = ()) -> list[StaticTransform]:
    """Static transforms from the config, then from the command line (which win)."""
    words = [[str(w) for w in entry] for entry in config.input.static_tfs] + [list(w) for w in extra_words]
    return [StaticTransform.from_words(w) for w in words]


def load_sensor_log(
    bag: str | Path,
    *,
    config: FglocConfig | None = None,
    static_tf_words: Sequence[Sequence[str]] = (),
    scan_topic: str | None = None,
    odom_topic: str | None = None,
    imu_topic: str | None = None,
    require: Sequence[str] = ("odom",),
) -> SensorLog:
    config = config or FglocConfig()
    return read_log(
        bag,
        scan_topic=scan_topic or config.input.scan_topic,
        odom_topic=odom_topic or config.input.odom_topic,
        imu_topic=imu_topic or config.input.imu_topic,
        static_tfs=static_tfs_from(config, static_tf_words),
        require=require,
    )


def localize(
    sensor_log: SensorLog,
    method: str,
    *,
    initial_pose: tuple[float, float, float] | None = None,
    config: FglocConfig | None = None,
) -> LocalizeResult:
    """Run `method` over the log and return its trajectory and timing."""
    estimator = make_estimator(method, sensor_log, initial_pose=initial_pose, config=config)
    stamps = [r.stamp_ns for kind in (sensor_log.odom, sensor_log.imu, sensor_log.scans) for r in kind[:1] + kind[-1:]]
    duration = (max(stamps) - min(stamps)) / 1e9 if stamps else 0.0
    run = run_estimator(estimator, sensor_log.records(), data_duration_s=duration)
    run.config.update({"source": sensor_log.source, "topics": sensor_log.topics})
    return LocalizeResult(run, sensor_log)


def write_timing(run: RunResult, path: str | Path) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(run.timing.to_dict(), indent=2) + "\n")
    return Path(path)


def method_requires(method: str) -> tuple[str, ...]:
    return tuple(METHODS[method]["requires"])


def write_localization(result: LocalizeResult, out: str | Path, timing: str | Path | None = None) -> None:
    """EST.tum (+ EST.cov.csv when the method has a covariance) and TIMING.json."""
    write_tum(result.trajectory, out)
    if timing is not None:
        write_timing(result.run, timing)
