"""`fgloc`: thin commands that parse options, call one library function and print.

Errors follow DESIGN.md: one line on stderr naming the file and the problem; exit 1 for bad
input, 2 for usage errors, 3 for internal errors (traceback only with --debug).
"""

from __future__ import annotations

import contextlib
import json
import logging
import signal
import sys
from enum import Enum
from pathlib import Path
from typing import List, Optional

import typer

try:  # typer >= 0.29 carries its own copy of click; its exceptions are the ones raised
    from typer._click import exceptions as click
except ImportError:  # older typer uses the click package
    from click import exceptions as click  # type: ignore[no-redef]

from fgloc.errors import FglocError

__all__ = ["app", "main"]

log = logging.getLogger("fgloc")

app = typer.Typer(
    add_completion=True,  # --install-completion / --show-completion [bash|zsh|fish|powershell]
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
    no_args_is_help=True,
    help="Factor-graph localization of wheeled indoor robots, measured against EKF and MCL baselines.",
)


def _version_callback(value: bool) -> None:
    if value:
        from fgloc import __version__

        print(f"fgloc {__version__}")
        raise typer.Exit(0)


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_version_callback, is_eager=True, help="Print the version and exit."),
    debug: bool = typer.Option(False, "--debug", help="Log at DEBUG level; on an internal error, print the traceback."),
) -> None:
    """Factor-graph localization of wheeled indoor robots, measured against EKF and MCL baselines."""
    # --debug is taken out of the arguments by main() before parsing (it may stand anywhere);
    # it is declared here so that --help lists it


class Storage(str, Enum):
    sqlite3 = "sqlite3"
    mcap = "mcap"


class Sensors(str, Enum):
    ideal = "ideal"
    default = "default"
    harsh = "harsh"


class Mode(str, Enum):
    batch = "batch"
    online = "online"


def _available_methods() -> list[str]:
    from fgloc.estimators import available_methods

    return available_methods()


def _complete_method(incomplete: str) -> list[str]:
    return [m for m in _available_methods() if m.startswith(incomplete)]


def _method_callback(value: str) -> str:
    methods = _available_methods()
    if value not in methods:
        raise typer.BadParameter(f"{value!r} is not available; choose from {', '.join(methods)}")
    return value


def _print_warnings(sensor_log) -> None:
    for message, count in sensor_log.warnings.items():
        print(f"fgloc: warning: {sensor_log.source}: {count} {message}", file=sys.stderr)


PROGRESS_INTERVAL_S = 5.0  # plain progress lines when stderr is not a terminal


@contextlib.contextmanager
def _progress(label: str, total: int, *, stream=None, interval_s: float = PROGRESS_INTERVAL_S, clock=None):
    """Progress of a long run: a rich bar on an interactive stderr; when stderr is piped or a
    file, one plain line every `interval_s` of wall time (`fgloc: fg: 41 % (12000 of 29000
    records), 10 s`), so logs of long runs show they are alive. Runs shorter than one interval
    print nothing."""
    import time

    stream = stream if stream is not None else sys.stderr
    clock = clock or time.monotonic
    if not stream.isatty():
        start = last = clock()
        count = 0

        def line(_record) -> None:
            nonlocal count, last
            count += 1
            if count % 100 == 0:
                now = clock()
                if now - last >= interval_s:
                    last = now
                    print(f"fgloc: {label}: {100 * count / max(total, 1):.0f} % ({count} of {total} records), "
                          f"{now - start:.0f} s", file=stream, flush=True)

        yield line
        return
    if total < 10_000:
        yield None
        return
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TimeRemainingColumn

    with Progress("[progress.description]{task.description}", BarColumn(), "{task.percentage:>3.0f}%",
                  TimeRemainingColumn(), transient=True, console=Console(file=stream)) as bar:
        task = bar.add_task(label, total=total)
        count = 0

        def tick(_record) -> None:
            nonlocal count
            count += 1
            if count % 2000 == 0:
                bar.update(task, completed=count)

        yield tick


def _config(path: Optional[Path]):
    from fgloc.config import FglocConfig, load_config

    return load_config(path) if path is not None else FglocConfig()


def _check_localize_paths(bag, out, timing, map_yaml, config, calib) -> None:
    """localize's inputs and outputs (fgloc.io.outputs): no output over an input or another."""
    from fgloc.api import status_path
    from fgloc.io.outputs import check_outputs, is_stdout, map_image_of
    from fgloc.io.tum import cov_path_for

    sidecars = not is_stdout(out) and not Path(out).is_dir()
    check_outputs(
        {"input bag": bag, "map YAML": map_yaml, "map image": map_image_of(map_yaml), "config": config, "calibration": calib},
        {"--out": out, "--out's covariance": cov_path_for(out) if sidecars else None,
         "--out's status": status_path(out) if sidecars else None, "--timing": timing},
    )


def _existing(path: Path, what: str) -> Path:
    if not path.exists():
        raise FglocError(f"{what} not found", path)
    return path


@app.command()
def simulate(
    out_dir: Path = typer.Argument(..., help="Folder to create: bag/, map.yaml + map.pgm, groundtruth.tum, truth.json."),
    world: str = typer.Option("office", help="Bundled world (see maps/)."),
    route: str = typer.Option("loop", help="straight, curve, loop, calib-1m, calib-360 or static."),
    seed: int = typer.Option(0, help="Random seed; 1000-1099 are reserved for benchmarks."),
    storage: Storage = typer.Option(Storage.sqlite3, help="ROS2 bag storage plugin."),
    config: Optional[Path] = typer.Option(None, help="fgloc config YAML; its `sim` section sets the robot."),
    overwrite: bool = typer.Option(False, help="Replace an existing OUT_DIR."),
    sensors: Sensors = typer.Option(
        Sensors.default, help="Sensor profile: ideal (noise-free), default (the paper's car), harsh (sweeping lidar, "
        "late stamps, coarse encoders, slip bursts, radius error, extra clutter); the config's `sim` fields win."),
) -> None:
    """Simulate the paper's car in a bundled world and write a ROS2 bag with ground truth.

    Example: fgloc simulate out/office-loop --world office --route loop --seed 0 [--sensors harsh]
    """
    from fgloc.sim import simulate as run_simulation

    from fgloc.io.outputs import check_outputs

    check_outputs({"config": config}, {}, {"OUT_DIR": out_dir})
    cfg = _config(config)
    result = run_simulation(out_dir, world=world, route=route, seed=seed, storage=storage.value, config=cfg.sim,
                            overwrite=overwrite, sensors=sensors.value)
    gt = result.groundtruth
    print(
        f"wrote {out_dir}: {world}/{route} seed {seed}, sensors {result.truth['sensors']}, {gt.duration_s:.1f} s, {gt.path_length_m:.1f} m; "
        f"{len(result.odom)} odometry, {len(result.imu)} IMU, {len(result.scans)} scan messages"
    )


@app.command()
def localize(
    bag: Path = typer.Argument(..., help="ROS1 .bag, ROS2 bag folder, or CARMEN .clf/.log(.gz)."),
    method: str = typer.Option(..., "--method", callback=_method_callback, metavar="|".join(_available_methods()),
                               autocompletion=_complete_method,
                               help="Estimator: odom (dead reckoning), ekf, mcl or fg (those installed)."),
    out: Path = typer.Option(..., "--out", help="Output TUM trajectory (EST.tum; covariance to EST.cov.csv)."),
    map_yaml: Optional[Path] = typer.Option(None, "--map", help="map_server YAML (map-based methods)."),
    allow_map_outside: bool = typer.Option(
        False, "--allow-map-outside", help="Load a map image that lies outside the map YAML's folder (absolute path, '..', symlink)."
    ),
    mode: Optional[Mode] = typer.Option(None, help="batch or online (fg only; default online)."),
    initial_pose: Optional[tuple[float, float, float]] = typer.Option(None, "--initial-pose", help="X Y YAW of the start in the map."),
    global_: bool = typer.Option(False, "--global", help="Start pose unknown (map-based methods)."),
    config: Optional[Path] = typer.Option(None, help="Config YAML."),
    calib: Optional[Path] = typer.Option(None, help="Calibration YAML from `fgloc calibrate`."),
    static_tf: Optional[List[str]] = typer.Option(
        None, "--static-tf", help="PARENT CHILD X Y Z ROLL PITCH YAW (8 words, repeatable)."
    ),
    scan_topic: Optional[str] = typer.Option(None, help="LaserScan topic (default /scan)."),
    odom_topic: Optional[str] = typer.Option(None, help="Odometry topic (default /odom)."),
    imu_topic: Optional[str] = typer.Option(None, help="Imu topic (default /imu)."),
    base_frame: Optional[str] = typer.Option(
        None, "--base-frame", help="Robot base frame (default: the odometry's child; odometry from /tf odom -> base_link, else base_footprint)."
    ),
    realtime: bool = typer.Option(False, help="Replay at the recorded rate (online mode)."),
    rate: Optional[float] = typer.Option(None, help="With --realtime: replay R times faster than recorded."),
    timing: Optional[Path] = typer.Option(None, "--timing", help="Write TIMING.json."),
    no_deskew: bool = typer.Option(False, "--no-deskew", help="Use swept scans (time_increment > 0) as if instantaneous."),
) -> None:
    """Localize a recording with one method and write its trajectory as TUM.

    Example: fgloc localize intel.sort.bag --method odom --out odom.tum --timing timing.json
    """
    from fgloc import api
    from fgloc.estimators import MethodOptions, method_module

    static_words = [words.split() for words in static_tf or ()]  # see _join_static_tf
    module = method_module(method)
    if global_ and module.MAP == "none":
        raise click.UsageError(f"--global needs a map-based method; --method {method} does not use a map")
    if global_ and initial_pose is not None:
        raise click.UsageError("--global and --initial-pose exclude each other")
    if module.MAP == "required" and map_yaml is None:
        raise click.UsageError(f"--method {method} needs --map MAP.yaml")
    if global_ and map_yaml is None:
        raise click.UsageError("--global needs --map MAP.yaml")
    if rate is not None and not realtime:
        raise click.UsageError("--rate needs --realtime (it scales the recorded rate)")
    if rate is not None and not rate > 0:
        raise click.UsageError(f"--rate must be positive, got {rate}")
    _check_localize_paths(bag, out, timing, map_yaml, config, calib)
    grid = None
    if map_yaml is not None:
        if module.MAP == "none":
            log.warning("--map is not used by --method %s", method)
        else:
            from fgloc.io.mapfile import read_map

            grid = read_map(map_yaml, allow_outside=allow_map_outside)
    calibration = None
    if calib is not None:
        try:
            from fgloc.calib import read_calibration
        except ImportError as err:
            raise click.UsageError("--calib is not supported yet (no fgloc.calib)") from err
        calibration = read_calibration(calib)
    from fgloc.method_config import load_method_config

    cfg = load_method_config(method, config)
    sensor_log = api.load_sensor_log(
        bag,
        input_cfg=module.config_input(cfg),
        static_tf_words=static_words,
        scan_topic=scan_topic,
        odom_topic=odom_topic,
        imu_topic=imu_topic,
        base_frame=base_frame,
        require=module.REQUIRES,
    )
    options = MethodOptions(
        initial_pose=initial_pose, global_start=global_, grid=grid, map_path=map_yaml,
        mode=None if mode is None else mode.value, calibration=calibration, deskew=not no_deskew,
    )
    if realtime:  # replay on the recorded schedule, live pose + latency, deadline misses
        from fgloc.io.atomic import atomic_path
        from fgloc.online import LivePrinter, localize_realtime

        live = LivePrinter(method)
        try:
            result, replay_report = localize_realtime(sensor_log, method, config=cfg, options=options, rate=rate or 1.0, on_estimate=live)
        finally:
            live.close()
        api.write_localization(result, out)
        r = replay_report.to_dict()
        if timing is not None:
            with atomic_path(timing) as tmp:
                tmp.write_text(json.dumps({**api.timing_document(result.run), "replay": r}, indent=2) + "\n")
        print(f"{method}: replay at {rate or 1.0:g}x: {r['deadline_misses']} of {r['deadlines']} deadlines missed, "
              f"latency median {r['latency_median_ms']:.2f} ms, p99 {r['latency_p99_ms']:.2f} ms, max {r['latency_max_ms']:.2f} ms")
    else:
        with _progress(f"{method}", len(sensor_log.odom) + len(sensor_log.imu) + len(sensor_log.scans)) as tick:
            result = api.localize(sensor_log, method, config=cfg, options=options, on_record=tick)
        api.write_localization(result, out, timing)
    _print_warnings(sensor_log)
    t = result.run.timing.to_dict()
    print(f"{method}: {len(result.trajectory)} poses -> {out} (median update {t['median_update_ms']:.3f} ms, wall {t['wall_s']:.2f} s)",
          file=sys.stderr if str(out) == "-" else sys.stdout)  # `--out -`: stdout holds the TUM


@app.command()
def evaluate(
    paths: List[Path] = typer.Argument(..., help="GT.tum EST.tum, or EST.tum with --relations."),
    relations: Optional[Path] = typer.Option(None, "--relations", help="Freiburg .relations file to score against."),
    align_start: bool = typer.Option(False, "--align-start", help="Express both trajectories from their first pose (mapless runs)."),
    json_out: Optional[Path] = typer.Option(None, "--json", help="Write the results as JSON."),
) -> None:
    """Score an estimate against ground truth (TUM) or Freiburg relations.

    Examples: fgloc evaluate groundtruth.tum odom.tum --align-start --json eval.json
              fgloc evaluate --relations intel.relations odom.tum
    """
    from fgloc.eval import evaluate_relations, evaluate_trajectory
    from fgloc.eval.table import format_table
    from fgloc.io.atomic import atomic_path
    from fgloc.io.relations import read_relations
    from fgloc.io.outputs import check_outputs, is_stdout
    from fgloc.io.tum import read_tum

    check_outputs({"trajectory": paths, "relations file": relations}, {"--json": json_out})
    if relations is not None:
        if len(paths) != 1:
            raise click.UsageError("with --relations give exactly one trajectory: EST.tum")
        if align_start:
            raise click.UsageError("--align-start has no meaning with --relations (relations are relative)")
        evaluation = evaluate_relations(read_relations(relations), read_tum(paths[0]))
    else:
        if len(paths) != 2:
            raise click.UsageError("give two trajectories: GT.tum EST.tum (or --relations FILE EST.tum)")
        evaluation = evaluate_trajectory(read_tum(paths[0]), read_tum(paths[1]), align_start=align_start)
    if json_out is not None and is_stdout(json_out):  # `--json -`: the JSON alone on stdout
        print(json.dumps(evaluation.to_dict(), indent=2))
        return
    print(format_table(evaluation))
    if json_out is not None:
        with atomic_path(json_out) as tmp:
            tmp.write_text(json.dumps(evaluation.to_dict(), indent=2) + "\n")


@app.command()
def compare(
    bag: Path = typer.Argument(..., help="ROS1 .bag, ROS2 bag folder, or CARMEN log."),
    out: Path = typer.Option(..., "--out", help="Report folder: index.html, summary.md, results.json, one TUM per method."),
    methods: str = typer.Option("odom", metavar="M,M,...", help="Comma-separated: odom, ekf, mcl, fg (or fg-batch, fg-online)."),
    map_yaml: Optional[Path] = typer.Option(None, "--map", help="map_server YAML (drawn under the trajectories)."),
    allow_map_outside: bool = typer.Option(
        False, "--allow-map-outside", help="Load a map image that lies outside the map YAML's folder (absolute path, '..', symlink)."
    ),
    groundtruth: Optional[Path] = typer.Option(None, help="Ground truth TUM."),
    relations: Optional[Path] = typer.Option(None, help="Freiburg .relations file."),
    initial_pose: Optional[tuple[float, float, float]] = typer.Option(None, "--initial-pose", help="X Y YAW of the start in the map."),
    global_: bool = typer.Option(False, "--global", help="Start pose unknown (map-based methods)."),
    config: Optional[Path] = typer.Option(None, help="fgloc config YAML (its input section: topics, static transforms)."),
    config_odom: Optional[Path] = typer.Option(None, "--config-odom", help="odom's config (fgloc YAML), as localize --config."),
    config_ekf: Optional[Path] = typer.Option(None, "--config-ekf", help="ekf's config (robot_localization YAML)."),
    config_mcl: Optional[Path] = typer.Option(None, "--config-mcl", help="mcl's config (nav2 AMCL YAML)."),
    config_fg: Optional[Path] = typer.Option(None, "--config-fg", help="fg's config (fgloc YAML with a graph section)."),
    static_tf: Optional[List[str]] = typer.Option(None, "--static-tf", help="PARENT CHILD X Y Z ROLL PITCH YAW (repeatable)."),
    scan_topic: Optional[str] = typer.Option(None, help="LaserScan topic (default /scan)."),
    odom_topic: Optional[str] = typer.Option(None, help="Odometry topic (default /odom)."),
    imu_topic: Optional[str] = typer.Option(None, help="Imu topic (default /imu)."),
    base_frame: Optional[str] = typer.Option(None, "--base-frame", help="Robot base frame (see `fgloc localize --help`)."),
) -> None:
    """Run several methods on the same recording and write an HTML comparison report.

    Example: fgloc compare out/bag --map out/map.yaml --groundtruth out/groundtruth.tum --out report

    Each method's own parameter file (the format `localize --config` takes for it):
    fgloc compare out/bag --methods ekf,mcl --map out/map.yaml --config-ekf ekf.yaml --config-mcl amcl.yaml --out report
    """
    from fgloc import api
    from fgloc.estimators import method_module

    chosen = [m.strip() for m in methods.split(",") if m.strip()]
    if not chosen:
        raise click.UsageError("--methods: none given")
    try:
        labels = {label: api.parse_method_label(label) for label in chosen}
    except ValueError as err:
        raise click.UsageError(f"--methods: {err}") from err
    if groundtruth is not None and relations is not None:
        raise click.UsageError("give --groundtruth or --relations, not both")
    if global_ and initial_pose is not None:
        raise click.UsageError("--global and --initial-pose exclude each other")
    for path, what in ((map_yaml, "map YAML"), (groundtruth, "ground truth"), (relations, "relations file")):
        if path is not None:
            _existing(path, what)
    method_configs = {}
    for name, path in (("odom", config_odom), ("ekf", config_ekf), ("mcl", config_mcl), ("fg", config_fg)):
        if path is None:
            continue
        if name not in {n for n, _ in labels.values()}:
            raise click.UsageError(f"--config-{name} given but --methods has no {name}")
        method_configs[name] = api.load_method_config(name, _existing(path, f"{name} config"))
    from fgloc.io.outputs import check_outputs, map_image_of

    check_outputs({"input bag": bag, "map YAML": map_yaml, "map image": map_image_of(map_yaml), "ground truth": groundtruth,
                   "relations file": relations, "config": config, "--config-odom": config_odom, "--config-ekf": config_ekf,
                   "--config-mcl": config_mcl, "--config-fg": config_fg}, {}, {"--out": out})
    needs_map = [label for label, (name, _) in labels.items() if method_module(name).MAP == "required"]
    if needs_map and map_yaml is None:
        raise click.UsageError(f"--methods {', '.join(needs_map)} need --map MAP.yaml")
    result = api.compare(
        bag, out, methods=chosen, map_yaml=map_yaml, groundtruth=groundtruth, relations=relations,
        initial_pose=initial_pose, global_start=global_, input_cfg=_config(config).input, method_configs=method_configs,
        static_tf_words=[words.split() for words in static_tf or ()],
        scan_topic=scan_topic, odom_topic=odom_topic, imu_topic=imu_topic, allow_map_outside=allow_map_outside,
        base_frame=base_frame,
        progress=_progress,
    )
    _print_warnings(result.sensor_log)
    index = result.index
    print(f"report written to {index}")


@app.command("dump-config")
def dump_config_cmd(
    method: Optional[str] = typer.Option(None, "--method", help="A method (its --config defaults) or a section of fgloc's config."),
) -> None:
    """Print the default configuration as YAML (a starting point for --config).

    Without --method: fgloc's own config (sections input, odom, sim). With a method whose
    --config is another format (ekf: robot_localization, mcl: nav2 AMCL), its defaults in it.
    """
    from fgloc.config import FglocConfig, dump_config
    from fgloc.estimators import available_methods, method_module

    sections = list(FglocConfig.model_fields)
    if method in available_methods() and hasattr(method_module(method), "dump_default_config"):
        print(method_module(method).dump_default_config(), end="")
        return
    if method is not None and method not in sections:
        raise click.UsageError(
            f"no config for {method!r}; methods: {', '.join(available_methods())}; sections: {', '.join(sections)}"
        )
    print(dump_config(method), end="")


STATIC_TF_WORDS = 8


def _join_static_tf(args: list[str]) -> list[str]:
    """--static-tf takes exactly eight words and repeats; typer cannot declare that, so each
    occurrence's eight words are joined into one value here (and split again in the command)."""
    out, i = [], 0
    while i < len(args):
        if args[i] != "--static-tf":
            out.append(args[i])
            i += 1
            continue
        words = args[i + 1 : i + 1 + STATIC_TF_WORDS]
        if len(words) < STATIC_TF_WORDS or any(w.startswith("--") for w in words):
            raise click.UsageError("--static-tf takes exactly 8 words: PARENT CHILD X Y Z ROLL PITCH YAW")
        out += ["--static-tf", " ".join(words)]
        i += 1 + STATIC_TF_WORDS
    return out


def build_command():
    _load_command_modules()
    return typer.main.get_command(app)


class Interrupted(BaseException):
    """SIGINT / SIGTERM: a BaseException, so that no `except Exception` (nor click's
    KeyboardInterrupt handling, which returns 130 as if it were a result) swallows it."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


@contextlib.contextmanager
def _interrupts_raise():
    """SIGINT and SIGTERM raise Interrupted while a command runs (main thread only). A signal
    the caller set to be ignored (a background job's SIGINT, nohup) stays ignored."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def raise_interrupted(signum, _frame):
        raise Interrupted(signum)

    old = {sig: signal.signal(sig, raise_interrupted) for sig in (signal.SIGINT, signal.SIGTERM)
           if signal.getsignal(sig) is not signal.SIG_IGN}
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


class _OneLine(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        return f"fgloc: {record.levelname.lower()}: {record.getMessage()}"


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit code (0 ok, 1 bad input, 2 usage, 3 internal error)."""
    args = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in args
    args = [a for a in args if a != "--debug"]
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_OneLine())
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(logging.DEBUG if debug else logging.WARNING)
    command = build_command()
    try:
        with _interrupts_raise():
            args = _join_static_tf(args)
            command.main(args=args, prog_name="fgloc", standalone_mode=False)
    except Interrupted as err:  # outputs are atomic: nothing of the run is left behind
        print(f"fgloc: interrupted ({signal.Signals(err.signum).name})", file=sys.stderr)
        return 128 + err.signum
    except typer.Exit as err:
        return int(err.exit_code)
    except getattr(click, "NoArgsIsHelpError", ()) as err:  # bare `fgloc`: show the help
        print(err.ctx.get_help() if err.ctx is not None else err.format_message())
        return 0
    except typer.Abort:
        print("fgloc: aborted", file=sys.stderr)
        return 1
    except click.UsageError as err:
        print(f"fgloc: usage error: {err.format_message()}", file=sys.stderr)
        return 2
    except click.ClickException as err:
        print(f"fgloc: error: {err.format_message()}", file=sys.stderr)
        return 1
    except FglocError as err:
        if debug:
            import traceback

            traceback.print_exc()
        print(f"fgloc: error: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("fgloc: interrupted", file=sys.stderr)
        return 130
    except Exception as err:  # a bug: one line, traceback only with --debug
        if debug:
            import traceback

            traceback.print_exc()
        where = f"{type(err).__name__}: {str(err).splitlines()[0][:200] if str(err) else ''}"
        print(f"fgloc: internal error (a bug; rerun with --debug for the traceback): {where}", file=sys.stderr)
        return 3
    return 0


# Commands that live in their own modules register themselves on `app` when imported.
COMMAND_MODULES = ("fgloc.cli.calibrate", "fgloc.cli.mapping", "fgloc.cli.ros2")


def _load_command_modules() -> None:
    import importlib
    import importlib.util

    for name in COMMAND_MODULES:
        if importlib.util.find_spec(name) is not None:
            importlib.import_module(name)


def _console_entry() -> None:
    sys.exit(main())


if __name__ == "__main__":
    # `python -m fgloc.cli.main`: run the imported module's app, on which the command modules
    # register, not this __main__ copy of it
    from fgloc.cli.main import _console_entry as entry

    entry()
