"""One library function per command: the CLI and the tests both call these."""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from fgloc.config import FglocConfig, InputConfig
from fgloc.errors import ConfigError
from fgloc.estimators import MethodOptions, RunResult, available_methods, method_module, run_estimator
from fgloc.io import read_log
from fgloc.io.atomic import atomic_path
from fgloc.io.frames import StaticTransform
from fgloc.io.tum import format_stamp, write_tum
from fgloc.types import OdomRecord, Record, ScanRecord, SensorLog, Trajectory

__all__ = ["CompareResult", "LocalizeResult", "compare", "load_method_config", "parse_method_label", "load_sensor_log", "localize", "write_localization", "write_timing"]

log = logging.getLogger(__name__)


@dataclass(slots=True)
class LocalizeResult:
    run: RunResult
    sensor_log: SensorLog

    @property
    def trajectory(self) -> Trajectory:
        return self.run.trajectory


def static_tfs_from(input_cfg: InputConfig, extra_words: Sequence[Sequence[str]] = ()) -> list[StaticTransform]:
    """Static transforms from the config, then from the command line (which win)."""
    words = [[str(w) for w in entry] for entry in input_cfg.static_tfs] + [list(w) for w in extra_words]
    try:
        return [StaticTransform.from_words(w) for w in words]
    except ValueError as err:
        raise ConfigError(str(err)) from err


def load_sensor_log(
    bag: str | Path,
    *,
    input_cfg: InputConfig | None = None,
    static_tf_words: Sequence[Sequence[str]] = (),
    scan_topic: str | None = None,
    odom_topic: str | None = None,
    imu_topic: str | None = None,
    require: Sequence[str] = ("odom",),
) -> SensorLog:
    """Read a recording; topics given here win over those of the config."""
    input_cfg = input_cfg or InputConfig()
    return read_log(
        bag,
        scan_topic=scan_topic or input_cfg.scan_topic,
        odom_topic=odom_topic or input_cfg.odom_topic,
        imu_topic=imu_topic or input_cfg.imu_topic,
        static_tfs=static_tfs_from(input_cfg, static_tf_words),
        require=require,
    )


def load_method_config(method: str, path: str | Path | None):
    """The method's own config (fgloc YAML, or robot_localization / AMCL parameters)."""
    return method_module(method).load_config(None if path is None else Path(path))


def localize(
    sensor_log: SensorLog,
    method: str,
    *,
    config: Any = None,
    options: MethodOptions | None = None,
    on_record: Callable[[Record], None] | None = None,
) -> LocalizeResult:
    """Run `method` over the log and return its trajectory and timing (`on_record` sees every
    record before the estimator does: progress display, live output)."""
    module = method_module(method)
    config = module.load_config(None) if config is None else config
    options = options or MethodOptions()
    if options.calibration is not None:  # one place applies `fgloc calibrate`'s result, for every method
        sensor_log = options.calibration.apply(sensor_log)
    estimator = module.build(sensor_log, config, options)
    stamps = [r.stamp_ns for kind in (sensor_log.odom, sensor_log.imu, sensor_log.scans) for r in kind[:1] + kind[-1:]]
    duration = (max(stamps) - min(stamps)) / 1e9 if stamps else 0.0
    cycle = ScanRecord if sensor_log.scans else OdomRecord
    run = run_estimator(estimator, sensor_log.records(), data_duration_s=duration, on_record=on_record, cycle_kind=cycle)
    run.config.update({"source": sensor_log.source, "topics": sensor_log.topics})
    return LocalizeResult(run, sensor_log)


def timing_document(run: RunResult) -> dict:
    """TIMING.json: the runner's per-update timing, plus the method's own timings (keys of its
    config-in-effect ending in `_ms`, e.g. MCL's per-filter-update figures)."""
    doc = run.timing.to_dict()
    own = {k: v for k, v in run.config.items() if k.endswith("_ms")}
    if own:
        doc["method"] = own
    return doc


def write_timing(run: RunResult, path: str | Path) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(timing_document(run), indent=2) + "\n")
    return Path(path)


def status_path(tum: str | Path) -> Path:
    """EST.tum -> EST.status.csv (beside it)."""
    tum = Path(tum)
    return tum.with_name((tum.stem if tum.suffix == ".tum" else tum.name) + ".status.csv")


def write_status(run: RunResult, path: str | Path) -> Path:
    """The per-pose health status: `stamp,status,reason` (stamp in seconds, as the TUM)."""
    lines = ["stamp,status,reason"]
    for stamp_ns, status, reason in run.status:
        clean = reason.replace('"', "'").replace("\n", " ")
        lines.append(f'{format_stamp(stamp_ns)},{status},"{clean}"')
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n")
    return Path(path)


def write_localization(result: LocalizeResult, out: str | Path, timing: str | Path | None = None) -> None:
    """EST.tum (+ EST.cov.csv when the method has a covariance, EST.status.csv with the health
    status per pose) and TIMING.json."""
    write_tum(result.trajectory, out)
    if result.run.status:
        write_status(result.run, status_path(out))
    if timing is not None:
        write_timing(result.run, timing)


MODES = ("batch", "online")


def parse_method_label(label: str) -> tuple[str, str | None]:
    """'fg-batch' -> ('fg', 'batch'); 'mcl' -> ('mcl', None). ValueError for unknown names."""
    name, _, mode = label.partition("-")
    if mode and mode not in MODES:
        raise ValueError(f"unknown mode {mode!r} in {label!r}; modes: {', '.join(MODES)}")
    if name not in available_methods():
        raise ValueError(f"unknown method {name!r}; available: {', '.join(available_methods())}")
    return name, mode or None


@dataclass(slots=True)
class CompareResult:
    index: Path  # the report's index.html
    sensor_log: SensorLog


def _recording_name(bag: str | Path) -> str:
    """A readable name: a ROS2 bag folder called `bag` is named after its parent."""
    path = Path(bag)
    return f"{path.parent.name}/{path.name}" if path.name in ("bag", "") and path.parent.name else path.name


def _align_to(groundtruth: Trajectory, estimate: Trajectory) -> Trajectory:
    """The estimate moved so that its first pose sits on the ground truth at that stamp
    (for drawing mapless runs over the map; the numbers come from align_start evaluation)."""
    from fgloc.types import interpolate_poses

    if not len(estimate):
        return estimate
    first = int(np.clip(estimate.stamps_ns[0], groundtruth.stamps_ns[0], groundtruth.stamps_ns[-1]))
    gt0 = interpolate_poses(groundtruth.stamps_ns, groundtruth.poses, [first])[0]
    return Trajectory(estimate.stamps_ns, gt0 @ np.linalg.inv(estimate.poses[0]) @ estimate.poses, estimate.covariance)


def compare(
    bag: str | Path,
    out_dir: str | Path,
    *,
    methods: Sequence[str] = ("odom",),
    map_yaml: str | Path | None = None,
    groundtruth: str | Path | None = None,
    relations: str | Path | None = None,
    initial_pose: tuple[float, float, float] | None = None,
    global_start: bool = False,
    input_cfg: InputConfig | None = None,
    method_configs: Mapping[str, Any] | None = None,
    static_tf_words: Sequence[Sequence[str]] = (),
    scan_topic: str | None = None,
    odom_topic: str | None = None,
    imu_topic: str | None = None,
    allow_map_outside: bool = False,
    progress: Callable[[str, int], Any] | None = None,
) -> CompareResult:
    """Run each method on the same log in this process, score them the same way and write
    OUT_DIR/index.html, summary.md, results.json (and each method's TUM + timing).

    A method label is a method name, optionally with a mode: `fg-batch`, `fg-online`.
    `method_configs` maps a method name to its parsed config (default: the method's defaults).
    `allow_map_outside` lets the map YAML name an image outside its folder (fgloc.io.mapfile).
    `progress(label, records)`: a context manager per method yielding an `on_record` callback
    (or None), as the CLI's progress display."""
    import contextlib

    from fgloc.eval import evaluate_relations, evaluate_trajectory
    from fgloc.eval.report import write_report
    from fgloc.io.mapfile import read_map
    from fgloc.io.relations import read_relations
    from fgloc.io.tum import read_tum

    labels = {label: parse_method_label(label) for label in methods}
    modules = {label: method_module(name) for label, (name, _) in labels.items()}
    grid = read_map(map_yaml, allow_outside=allow_map_outside) if map_yaml is not None else None
    gt = read_tum(groundtruth) if groundtruth is not None else None
    rel = read_relations(relations) if relations is not None else None
    require = sorted({k for module in modules.values() for k in module.REQUIRES})
    sensor_log = load_sensor_log(
        bag, input_cfg=input_cfg, static_tf_words=static_tf_words,
        scan_topic=scan_topic, odom_topic=odom_topic, imu_topic=imu_topic, require=require,
    )
    out_dir = Path(out_dir)
    estimates, drawn, evaluations, rel_evals, timings, configs, diagnostics = {}, {}, {}, {}, {}, {}, {}
    for method, (name, mode) in labels.items():
        uses_map = modules[method].MAP != "none" and grid is not None
        options = MethodOptions(
            initial_pose=initial_pose, global_start=global_start and uses_map, grid=grid if uses_map else None,
            map_path=Path(map_yaml) if uses_map else None, mode=mode,
        )
        total = len(sensor_log.odom) + len(sensor_log.imu) + len(sensor_log.scans)
        with (progress(method, total) if progress is not None else contextlib.nullcontext()) as tick:
            result = localize(sensor_log, name, config=(method_configs or {}).get(name), options=options, on_record=tick)
        timings[method] = timing_document(result.run)
        configs[method] = result.run.config
        diagnostics[method] = result.run.diagnostics  # particle snapshots, scan matches: drawn in the report
        write_localization(result, out_dir / f"{method}.tum", out_dir / f"{method}.timing.json")
        # score what was written, so the report equals `fgloc evaluate` on the same files
        traj = estimates[method] = read_tum(out_dir / f"{method}.tum")
        mapless = not uses_map and initial_pose is None
        drawn[method] = _align_to(gt, traj) if gt is not None and mapless else traj
        if gt is not None:
            evaluations[method] = evaluate_trajectory(gt, traj, align_start=mapless)
        if rel is not None:
            rel_evals[method] = evaluate_relations(rel, traj)
    config_doc = {
        "bag": str(bag), "map": None if map_yaml is None else str(map_yaml),
        "groundtruth": None if groundtruth is None else str(groundtruth),
        "relations": None if relations is None else str(relations),
        "initial_pose": initial_pose, "methods": configs,
        "input": (input_cfg or InputConfig()).model_dump(mode="json"),
        "input_warnings": sensor_log.warnings,
    }
    index = write_report(
        out_dir, groundtruth=gt, estimates=drawn, evaluations=evaluations or None, grid=grid,
        title=f"fgloc comparison: {_recording_name(bag)}", config=config_doc, timings=timings, relations=rel_evals or None,
        diagnostics=diagnostics,
    )
    return CompareResult(index, sensor_log)
