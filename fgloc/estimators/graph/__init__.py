"""Factor-graph localization (`--method fg`): with `--map`, odometry + scan-to-map factors;
without, odometry + IMU preintegration. `--mode online` (default, fixed-lag smoother) or
`--mode batch` (the whole run, Levenberg-Marquardt)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from fgloc.errors import DataError, FglocError

__all__ = ["DESCRIPTION", "MAP", "REQUIRES", "FgSettings", "build", "config_input", "dump_default_config", "load_config"]

DESCRIPTION = "factor graph (GTSAM): odometry + IMU preintegration, scan-to-map factors with --map; batch or online"
REQUIRES = ("odom",)
MAP = "optional"


@dataclass(slots=True)
class FgSettings:
    base: object  # FglocConfig (input, odom, ...)
    graph: object  # GraphConfig

    @property
    def input(self):
        return self.base.input


def load_config(path: Path | None) -> FgSettings:
    from fgloc.estimators.graph.config import load_fg_config

    base, graph = load_fg_config(path)
    return FgSettings(base, graph)


def dump_default_config() -> str:
    """fg's --config defaults as YAML: fgloc's own sections plus `graph`."""
    import yaml

    from fgloc.estimators.graph.config import FgConfig
    from fgloc.config import FglocConfig

    doc = {**FglocConfig().model_dump(mode="json"), **FgConfig().model_dump(mode="json")}
    return "# fgloc fg defaults (fgloc dump-config --method fg); --config FILE reads any subset\n" + yaml.safe_dump(doc, sort_keys=False)


def config_input(cfg: FgSettings):
    return cfg.base.input


def build(sensor_log, cfg: FgSettings, options):
    if not sensor_log.odom:
        raise DataError("the factor graph needs odometry and the log has none", sensor_log.source)
    graph_cfg = cfg.graph
    mode = options.mode or graph_cfg.mode
    if mode not in ("online", "batch"):
        raise FglocError(f"unknown mode {mode!r}: online or batch")
    if options.grid is not None:
        from fgloc.estimators.graph.mapbased import MapGraph

        initial = options.initial_pose if options.initial_pose is not None else cfg.base.odom.initial_pose
        if initial is None and not options.global_start:
            raise FglocError("fg with --map needs --initial-pose X Y YAW (or --global)")
        if not sensor_log.scans:
            raise DataError("fg with --map needs laser scans and the log has none", sensor_log.source)
        try:
            imu_T, rate = _imu_of(sensor_log, graph_cfg)
        except DataError as err:  # the map-based graph runs without the IMU (it did before it had one)
            sensor_log.warn(f"{err}; fg with --map goes on without the IMU")
            imu_T, rate = None, 100.0
        imu = None
        if imu_T is not None:
            from fgloc.estimators.graph.imu_link import ImuLink

            imu = ImuLink(graph_cfg, imu_T, rate_hz=rate, first_imu=sensor_log.imu[0], calibration=options.calibration, warn=sensor_log.warn)
        return MapGraph(options.grid, sensor_log.extrinsics, graph_cfg, initial_pose=None if options.global_start else initial,
                        mode=mode, global_start=options.global_start, imu=imu, calibration=options.calibration)
    from fgloc.estimators.graph.mapless import MaplessGraph

    initial = options.initial_pose if options.initial_pose is not None else cfg.base.odom.initial_pose
    imu_T, rate = _imu_of(sensor_log, graph_cfg)
    return MaplessGraph(graph_cfg, imu_T=imu_T, initial_pose=initial, mode=mode, output_at_scans=bool(sensor_log.scans),
                        imu_rate_hz=rate, first_imu=sensor_log.imu[0] if imu_T is not None else None,
                        calibration=options.calibration, warn=sensor_log.warn)


def _imu_of(sensor_log, graph_cfg) -> tuple:
    """(base_link <- IMU extrinsic, IMU rate in Hz) of the log's IMU; (None, 100) without one or
    with graph.use_imu off."""
    if not (graph_cfg.use_imu and sensor_log.imu):
        return None, 100.0
    import numpy as np

    frame = sensor_log.imu[0].frame_id
    try:
        imu_T = sensor_log.extrinsic(frame)
    except KeyError as err:
        raise DataError(f"no extrinsic for IMU frame {frame!r}: give --static-tf base_link {frame} X Y Z ROLL PITCH YAW", sensor_log.source) from err
    stamps = np.array([r.stamp_ns for r in sensor_log.imu[:1000]], dtype=np.int64)
    steps = np.diff(stamps)
    steps = steps[steps > 0]
    return imu_T, (1e9 / float(np.median(steps)) if len(steps) else 100.0)
