"""One library function per command: the CLI and the tests both call these."""

from __future__ import annotations

import json
import logging
import math
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from fgloc.config import FglocConfig, InputConfig
from fgloc.errors import ConfigError, DataError
from fgloc.estimators import MethodOptions, RunResult, available_methods, method_module, run_estimator
from fgloc.io import read_log
from fgloc.io.atomic import atomic_batch, atomic_path
from fgloc.io.frames import StaticTransform
from fgloc.io.outputs import claim_folder, publish_folder
from fgloc.io.tum import format_stamp, write_tum
from fgloc.types import OdomRecord, Record, ScanRecord, SensorLog, Trajectory

__all__ = ["CompareResult", "LocalizeResult", "compare", "load_method_config", "map_bag", "parse_method_label", "load_sensor_log",
           "localize", "prepare_log", "write_localization", "write_timing"]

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
    base_frame: str | None = None,
    require: Sequence[str] = ("odom",),
) -> SensorLog:
    """Read a recording; topics (and the base frame) given here win over those of the config."""
    input_cfg = input_cfg or InputConfig()
    return read_log(
        bag,
        scan_topic=scan_topic or input_cfg.scan_topic,
        odom_topic=odom_topic or input_cfg.odom_topic,
        imu_topic=imu_topic or input_cfg.imu_topic,
        static_tfs=static_tfs_from(input_cfg, static_tf_words),
        base_frame=base_frame or input_cfg.base_frame,
        require=require,
        inputs=input_cfg.inputs,
    )


def load_method_config(method: str, path: str | Path | None):
    """The method's own config (fgloc YAML, or robot_localization / AMCL parameters)."""
    from fgloc.method_config import load_method_config

    return load_method_config(method, path)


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
    if config is None:
        from fgloc.method_config import default_method_config

        config = default_method_config(method)
    options = options or MethodOptions()
    check_options(options)
    sensor_log = prepare_log(sensor_log, module, config, options)
    estimator = module.build(sensor_log, config, options)
    stamps = [r.stamp_ns for kind in (sensor_log.odom, sensor_log.imu, sensor_log.scans) for r in kind[:1] + kind[-1:]]
    duration = (max(stamps) - min(stamps)) / 1e9 if stamps else 0.0
    cycle = ScanRecord if sensor_log.scans else OdomRecord
    records = sensor_log.records(inputs=getattr(estimator, "reads_inputs", False))
    run = run_estimator(estimator, records, data_duration_s=duration, on_record=on_record, cycle_kind=cycle)
    run.config.update({"source": sensor_log.source, "topics": sensor_log.topics})
    return LocalizeResult(run, sensor_log)


MAX_POSITION_M = 1e7  # beyond 10 000 km is no robot's position


def check_options(options: MethodOptions) -> None:
    """The numbers a caller gives the estimators, checked before any work: a finite initial pose
    within MAX_POSITION_M; a map with free cells to localize in."""
    pose = options.initial_pose
    if pose is not None:
        try:
            values = [float(v) for v in pose]
        except (TypeError, ValueError) as err:
            raise ConfigError(f"--initial-pose must be three numbers X Y YAW, got {pose!r}") from err
        if len(values) != 3 or not all(math.isfinite(v) for v in values):
            raise ConfigError(f"--initial-pose must be three finite numbers X Y YAW, got {' '.join(f'{v:g}' for v in values)}")
        if max(abs(values[0]), abs(values[1])) > MAX_POSITION_M:
            raise ConfigError(f"--initial-pose X Y must be within {MAX_POSITION_M:g} m, got {values[0]:g} {values[1]:g}")
    grid = options.grid
    if grid is not None and not np.any(grid.free):
        raise DataError("the map has no free cells (every cell occupied or unknown): nothing to localize in", options.map_path)


def prepare_log(sensor_log: SensorLog, module, config: Any, options: MethodOptions) -> SensorLog:
    """The one preprocessing every method gets before it is built: `fgloc calibrate`'s result
    applied, then the scans deskewed with the (calibrated) odometry where they have a
    time_increment, unless options.deskew or the config's input.deskew is off."""
    if options.calibration is not None:
        sensor_log = options.calibration.apply(sensor_log)
    input_cfg = module.config_input(config)
    if options.deskew and getattr(input_cfg, "deskew", True):
        from fgloc.deskew import deskew_log

        sensor_log, _ = deskew_log(sensor_log, rotation=getattr(input_cfg, "deskew_rotation", "imu"))
    return sensor_log


def timing_document(run: RunResult) -> dict:
    """TIMING.json: the runner's per-update timing, plus the method's own timings (keys of its
    config-in-effect ending in `_ms`, e.g. MCL's per-filter-update figures)."""
    doc = run.timing.to_dict()
    own = {k: v for k, v in run.config.items() if k.endswith("_ms")}
    if own:
        doc["method"] = own
    return doc


def write_timing(run: RunResult, path: str | Path, *, tum_id: str | None = None) -> Path:
    """TIMING.json; `tum_id` names the trajectory written with it (fgloc.io.outputs.tum_id)."""
    doc = timing_document(run) if tum_id is None else {"tum_id": tum_id, **timing_document(run)}
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(doc, indent=2) + "\n")
    return Path(path)


def status_path(tum: str | Path) -> Path:
    """EST.tum -> EST.status.csv (beside it)."""
    tum = Path(tum)
    return tum.with_name((tum.stem if tum.suffix == ".tum" else tum.name) + ".status.csv")


def write_status(run: RunResult, path: str | Path, *, tum_id: str | None = None) -> Path:
    """The per-pose health status: `stamp,status,reason` (stamp in seconds, as the TUM); with
    `tum_id` (fgloc.io.outputs.tum_id) a first line `# fgloc tum <id>` names the trajectory it
    was written with, which fgloc.io.status checks on reading."""
    lines = ([f"# fgloc tum {tum_id}"] if tum_id is not None else []) + ["stamp,status,reason"]
    for stamp_ns, status, reason in run.status:
        clean = reason.replace('"', "'").replace("\n", " ")
        lines.append(f'{format_stamp(stamp_ns)},{status},"{clean}"')
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n")
    return Path(path)


def write_localization(result: LocalizeResult, out: str | Path, timing: str | Path | None = None) -> None:
    """EST.tum (+ EST.cov.csv when the method has a covariance, EST.status.csv with the health
    status per pose) and TIMING.json, all or none of them (an interrupt or error before the end
    leaves every earlier file as it was). `out` "-": the TUM to standard output, no sidecars."""
    from fgloc.io.atomic import is_special
    from fgloc.io.outputs import is_stdout, tum_id
    from fgloc.io.tum import tum_text

    sidecars = not is_stdout(out) and not is_special(out)  # none beside a pipe or device
    run_id = tum_id(tum_text(result.trajectory))
    with atomic_batch():
        write_tum(result.trajectory, out, write_cov=sidecars)
        if result.run.status and sidecars:
            write_status(result.run, status_path(out), tum_id=run_id)
        if timing is not None:
            write_timing(result.run, timing, tum_id=run_id)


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
    base_frame: str | None = None,
    progress: Callable[[str, int], Any] | None = None,
) -> CompareResult:
    """Run each method on the same log in this process, score them the same way and write
    OUT_DIR/index.html, summary.md, results.json (and each method's TUM + timing).

    A method label is a method name, optionally with a mode: `fg-batch`, `fg-online`.
    `method_configs` maps a method name to its parsed config (default: the method's defaults).
    `allow_map_outside` lets the map YAML name an image outside its folder (fgloc.io.mapfile).
    `progress(label, records)`: a context manager per method yielding an `on_record` callback
    (or None), as the CLI's progress display."""
    from fgloc.io.mapfile import read_map
    from fgloc.io.relations import read_relations
    from fgloc.io.tum import read_tum

    labels = {label: parse_method_label(label) for label in methods}
    modules = {label: method_module(name) for label, (name, _) in labels.items()}
    out_dir = Path(out_dir)
    claim_folder(out_dir, "compare")  # empty, missing, or an earlier report: replaced whole
    grid = read_map(map_yaml, allow_outside=allow_map_outside) if map_yaml is not None else None
    gt = read_tum(groundtruth) if groundtruth is not None else None
    rel = read_relations(relations) if relations is not None else None
    require = sorted({k for module in modules.values() for k in module.REQUIRES})
    sensor_log = load_sensor_log(
        bag, input_cfg=input_cfg, static_tf_words=static_tf_words,
        scan_topic=scan_topic, odom_topic=odom_topic, imu_topic=imu_topic, base_frame=base_frame, require=require,
    )
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", suffix=".tmp", dir=out_dir.parent))
    try:
        _compare_into(tmp, bag, labels, modules, grid, gt, rel, sensor_log, map_yaml, groundtruth, relations,
                      initial_pose, global_start, input_cfg, method_configs, progress)
        publish_folder(tmp, out_dir, "compare")
    except BaseException:  # an error or an interrupt: nothing of this run is left
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return CompareResult(out_dir / "index.html", sensor_log)


def _compare_into(out_dir, bag, labels, modules, grid, gt, rel, sensor_log, map_yaml, groundtruth, relations,
                  initial_pose, global_start, input_cfg, method_configs, progress) -> None:
    """compare's work, written into `out_dir` (a fresh temporary folder)."""
    import contextlib

    from fgloc.eval import evaluate_relations, evaluate_trajectory
    from fgloc.eval.health import unknown_without_covariance
    from fgloc.eval.latency import latency_series
    from fgloc.eval.report import write_report
    from fgloc.eval.results import report_origin_ns
    from fgloc.io.tum import read_tum

    estimates, drawn, evaluations, rel_evals, timings, configs, diagnostics = {}, {}, {}, {}, {}, {}, {}
    statuses, updates = {}, {}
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
        # a method without a covariance gets no verdict from the health monitor: its ok is unknown
        own = result.run.status
        statuses[method] = own if result.run.trajectory.covariance is not None else unknown_without_covariance(own)
        updates[method] = (result.run.timing.update_stamps_ns, result.run.timing.update_ms)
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
    origin_ns = report_origin_ns(gt, drawn)
    latencies = {m: latency_series(stamps, ms, origin_ns) for m, (stamps, ms) in updates.items()}
    write_report(
        out_dir, groundtruth=gt, estimates=drawn, evaluations=evaluations or None, grid=grid,
        title=f"fgloc comparison: {_recording_name(bag)}", config=config_doc, timings=timings, relations=rel_evals or None,
        diagnostics=diagnostics, statuses=statuses, latencies=latencies,
    )


def map_bag(
    bag: str | Path,
    out_yaml: str | Path,
    *,
    trajectory_path: str | Path | None = None,
    config: Any = None,  # fgloc.maps.config.MappingConfig; None: its defaults
    sensor_log: SensorLog | None = None,
    show_progress: bool | None = None,
    static_tf_words: Sequence[Sequence[str]] = (),
    scan_topic: str | None = None,
    odom_topic: str | None = None,
    base_frame: str | None = None,
    input_cfg: InputConfig | None = None,
):
    """`fgloc map`: read `bag`, build the map (`fgloc.maps.build.build_map`), write it as
    map_server YAML + PGM (and the trajectory as TUM). Topics, the base frame and static
    transforms are read as by `fgloc localize` (arguments win over `input_cfg`)."""
    import sys

    from fgloc.io.mapfile import write_map
    from fgloc.maps.build import build_map

    if sensor_log is None:
        sensor_log = load_sensor_log(
            bag, input_cfg=input_cfg, static_tf_words=static_tf_words, scan_topic=scan_topic, odom_topic=odom_topic,
            base_frame=base_frame, require=("odom", "scan"),
        )
    if show_progress is None:
        show_progress = sys.stderr.isatty()
    if show_progress:
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

        with Progress(
            TextColumn("mapping"), BarColumn(), MofNCompleteColumn(), TextColumn("scans, {task.fields[loops]} loop closures"),
            TimeRemainingColumn(), console=Console(stderr=True), transient=True,
        ) as progress:
            task = progress.add_task("map", total=len(sensor_log.scans), loops=0)

            def tick(done: int, total: int, loops: int) -> None:
                if done % 20 == 0 or done == total:
                    progress.update(task, completed=done, loops=loops)

            result = build_map(sensor_log, config, on_progress=tick)
    else:
        result = build_map(sensor_log, config)
    write_map(result.grid, out_yaml)
    write_mapping_summary(result.summary, Path(out_yaml).with_suffix(".mapping.json"))
    if trajectory_path is not None:
        write_tum(result.trajectory, trajectory_path)
    return result


def write_mapping_summary(summary: dict, path: str | Path) -> None:
    """The mapper's summary (`MappingResult.summary`) as JSON beside the map."""
    Path(path).write_text(json.dumps(summary, indent=1) + "\n")
