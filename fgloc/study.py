"""Monte Carlo studies: seeded simulated runs scored per method, success counts with Wilson
score intervals, Grubbs screening across runs (as the paper did), and the executor that runs
the scenarios serially, on local processes or on a Dask cluster.

Why Dask (dask.distributed) and not Ray: a study is a flat map of independent, picklable
tasks (one simulated run, every method on it) whose results come back to one process;
`Client.map` / `gather` is exactly that, `LocalCluster` gives the same API on one machine for
tests, the scheduler is a single `dask scheduler` process a user starts on any cluster (or
through dask-jobqueue on SLURM/PBS), and it is a pure-Python wheel without a daemon. Ray would
do, but brings a much heavier runtime (raylet, object store, its own wheels per platform) for
nothing a map needs.

Scripts (scripts/study.py, scripts/sweep.py) build `RunSpec`s and call `run_specs`.
"""

from __future__ import annotations

import logging
import math
import os
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np
from scipy import stats

__all__ = [
    "RESERVED_SEEDS",
    "MethodOutcome",
    "RunSpec",
    "Variant",
    "check_seeds",
    "method_config",
    "run_spec",
    "run_specs",
    "study_seeds",
    "summarize",
    "validate_variants",
    "wilson_interval",
]

log = logging.getLogger(__name__)

RESERVED_SEEDS = range(1000, 1100)  # benchmark seeds (DESIGN.md); studies avoid them unless asked
MAPLESS = ("odom", "ekf")  # scored from their own first pose (align_start)


def wilson_interval(successes: int, trials: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval (Wilson 1927) of a binomial proportion: (low, high) in 0..1.

    p = k/n, z the two-sided normal quantile; centre (p + z^2/2n) / (1 + z^2/n),
    half-width z sqrt(p(1-p)/n + z^2/4n^2) / (1 + z^2/n). (nan, nan) for n = 0."""
    if trials < 0 or successes < 0 or successes > trials:
        raise ValueError(f"need 0 <= successes <= trials, got {successes}/{trials}")
    if trials == 0:
        return (float("nan"), float("nan"))
    z = float(stats.norm.ppf(0.5 + confidence / 2.0))
    n, p = float(trials), successes / trials
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2.0 * n)) / denom
    half = z * math.sqrt(p * (1.0 - p) / n + z * z / (4.0 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


# ------------------------------------------------------------------------------ seeds
def check_seeds(seeds: Iterable[int], *, benchmark: bool = False) -> list[int]:
    """The seeds, refusing the reserved 1000-1099 unless `benchmark` (ValueError)."""
    seeds = [int(s) for s in seeds]
    reserved = [s for s in seeds if s in RESERVED_SEEDS]
    if reserved and not benchmark:
        raise ValueError(f"seeds {reserved[0]}..{reserved[-1]} are reserved for benchmarks (1000-1099); pass --benchmark")
    return seeds


def study_seeds(n: int, *, start: int | None = None, benchmark: bool = False) -> list[int]:
    """n seeds: from 1000 with `benchmark` (at most 100), else from `start` (default 0)."""
    if benchmark:
        if n > len(RESERVED_SEEDS):
            raise ValueError(f"at most {len(RESERVED_SEEDS)} benchmark seeds")
        return list(range(RESERVED_SEEDS.start, RESERVED_SEEDS.start + n))
    return check_seeds(range(start or 0, (start or 0) + n))


# ------------------------------------------------------------------------------ one run
@dataclass(frozen=True, slots=True)
class Variant:
    """One method as run in a study: a label (`ekf`, `fg-online`, `mcl[max_particles=500]`)
    and config overrides as dotted keys (`graph.match.max_points`, `max_particles`)."""

    label: str
    overrides: tuple[tuple[str, Any], ...] = ()

    @property
    def method(self) -> str:
        return self.label.split("[")[0]


@dataclass(frozen=True, slots=True)
class RunSpec:
    """One simulated run and the variants scored on it (one task of a study)."""

    world: str
    route: str
    seed: int
    variants: tuple[Variant, ...]


@dataclass(slots=True)
class MethodOutcome:
    """One variant on one run: final errors, per-estimate shares, timing, and the error series."""

    label: str
    world: str
    route: str
    seed: int
    final_position_error_m: float
    final_heading_error_deg: float  # absolute
    mean_position_error_m: float
    mean_heading_error_deg: float
    share: dict[str, dict[str, float]]  # bound -> position / heading / both, share of estimates
    median_update_ms: float
    p99_update_ms: float
    wall_s: float
    time_s: list[float] = field(default_factory=list)  # per scored estimate
    position_error_m: list[float] = field(default_factory=list)
    error: str | None = None

    def to_dict(self, *, series: bool = False) -> dict:
        doc = asdict(self)
        if not series:
            doc.pop("time_s"), doc.pop("position_error_m")
        return doc

    def comparable(self) -> dict:
        """Everything but the timing (which differs between any two runs)."""
        doc = self.to_dict(series=True)
        for key in ("median_update_ms", "p99_update_ms", "wall_s"):
            doc.pop(key)
        return doc


def _nested(overrides: Sequence[tuple[str, Any]]) -> dict:
    doc: dict = {}
    for key, value in overrides:
        *path, last = key.split(".")
        node = doc
        for part in path:
            node = node.setdefault(part, {})
        node[last] = value
    return doc


def method_config(method: str, overrides: Sequence[tuple[str, Any]] = ()) -> Any:
    """The method's config with `overrides` (dotted keys in its --config format), or None for
    its defaults. Goes through the method's own loader, so bad keys fail as with --config."""
    if not overrides:
        return None
    import yaml

    from fgloc import api

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "overrides.yaml"
        path.write_text(yaml.safe_dump(_nested(overrides)))
        return api.load_method_config(method, path)


def run_spec(spec: RunSpec) -> list[MethodOutcome]:
    """Simulate the run (in memory) and score every variant on it. A failing variant gives an
    outcome with `error` set and NaN numbers instead of failing the whole study."""
    from fgloc import api
    from fgloc.estimators import MethodOptions, method_module
    from fgloc.eval import evaluate_trajectory
    from fgloc.sim import get_world, simulate_records, world_map
    from fgloc.types import SensorLog

    sim = simulate_records(world=spec.world, route=spec.route, seed=spec.seed)
    sensor_log = SensorLog(source=f"sim:{spec.world}/{spec.route}/{spec.seed}", odom=sim.odom, imu=sim.imu,
                           scans=sim.scans, extrinsics=sim.extrinsics)
    grid = None
    start = tuple(float(v) for v in sim.truth["start_pose_map"])
    outcomes = []
    for variant in spec.variants:
        name, mode = api.parse_method_label(variant.method)
        try:
            uses_map = method_module(name).MAP != "none"
            if uses_map and grid is None:
                grid = world_map(get_world(spec.world))
            options = MethodOptions(initial_pose=start if uses_map else None, grid=grid if uses_map else None, mode=mode)
            result = api.localize(sensor_log, name, config=method_config(name, variant.overrides), options=options)
            ev = evaluate_trajectory(sim.groundtruth, result.trajectory, align_start=not uses_map)
            t = result.run.timing.to_dict()
            outcomes.append(MethodOutcome(
                variant.label, spec.world, spec.route, spec.seed,
                final_position_error_m=float(ev.position_error_m[-1]),
                final_heading_error_deg=float(abs(ev.heading_error_deg[-1])),
                mean_position_error_m=float(ev.ate.mean), mean_heading_error_deg=float(ev.heading.mean),
                share={b: {"position": s.position, "heading": s.heading, "both": s.both} for b, s in ev.success.items()},
                median_update_ms=t["median_update_ms"], p99_update_ms=t["p99_update_ms"], wall_s=t["wall_s"],
                time_s=[round(float(x), 4) for x in ev.time_s], position_error_m=[float(x) for x in ev.position_error_m],
            ))
        except Exception as err:  # noqa: BLE001 - reported per run, the study goes on
            log.warning("%s on %s/%s seed %d failed: %s", variant.label, spec.world, spec.route, spec.seed, err)
            nan = float("nan")
            outcomes.append(MethodOutcome(variant.label, spec.world, spec.route, spec.seed, nan, nan, nan, nan, {},
                                          nan, nan, nan, error=f"{type(err).__name__}: {err}"))
    return outcomes


# ------------------------------------------------------------------------------ execution
def run_specs(
    specs: Sequence[RunSpec],
    *,
    workers: int | None = None,
    cluster: str | Any = None,
    on_done: Callable[[int, int, RunSpec], None] | None = None,
    task: Callable[[RunSpec], list[MethodOutcome]] = run_spec,
) -> list[MethodOutcome]:
    """Run every spec and return the outcomes in spec order.

    `cluster`: a Dask scheduler address (`tcp://host:8786`) or a `distributed.Client`; else
    local processes (`workers`, default all cores; 1 = serial in this process)."""
    results: list[list[MethodOutcome] | None] = [None] * len(specs)
    done = 0

    def finished(i: int, value: list[MethodOutcome]) -> None:
        nonlocal done
        results[i] = value
        done += 1
        if on_done is not None:
            on_done(done, len(specs), specs[i])

    if cluster is not None:
        try:
            from dask.distributed import Client, as_completed as dask_completed
        except ImportError as err:  # the `cluster` extra
            raise RuntimeError('--cluster needs dask.distributed: pip install "fgloc[cluster]"') from err
        client = cluster if isinstance(cluster, Client) else Client(cluster)
        try:
            futures = client.map(task, list(specs), pure=False)
            index = {f.key: i for i, f in enumerate(futures)}
            for future in dask_completed(futures):
                finished(index[future.key], future.result())
        finally:
            if client is not cluster:
                client.close()
    elif (workers or os.cpu_count() or 1) == 1 or len(specs) <= 1:
        for i, spec in enumerate(specs):
            finished(i, task(spec))
    else:
        with ProcessPoolExecutor(max_workers=min(workers or os.cpu_count() or 1, len(specs))) as pool:
            futures = {pool.submit(task, spec): i for i, spec in enumerate(specs)}
            for future in as_completed(futures):
                finished(futures[future], future.result())
    return [o for group in results for o in group or []]


def progress_printer(stream=sys.stderr) -> Callable[[int, int, RunSpec], None]:
    start = time.perf_counter()

    def show(done: int, total: int, spec: RunSpec) -> None:
        print(f"[{done}/{total}] {spec.world}/{spec.route} seed {spec.seed} ({time.perf_counter() - start:.1f} s)",
              file=stream, flush=True)

    return show


# ------------------------------------------------------------------------------ summary
@dataclass(slots=True)
class GroupSummary:
    """One (route, variant) over its runs: counts after Grubbs screening, with intervals."""

    route: str
    label: str
    runs: int
    failed: int
    grubbs_removed: int  # runs flagged on final position or heading error
    kept: int
    success: dict[str, dict[str, tuple[int, float, float]]]  # bound -> kind -> (k, lo, hi) over kept runs
    raw_success: dict[str, dict[str, int]]  # bound -> kind -> k over all scored runs (before Grubbs)
    mean_final_position_error_m: float  # kept runs
    mean_final_heading_error_deg: float
    mean_share_both: dict[str, float]  # bound -> mean per-estimate share of both within bounds
    median_update_ms: float

    def to_dict(self) -> dict:
        return asdict(self)


def summarize(outcomes: Sequence[MethodOutcome], *, alpha: float = 0.05) -> list[GroupSummary]:
    """Per (route, variant): a run succeeds when its final estimate is within the bound (the
    paper's trials: the car drives to a point and the estimate is compared with it). Runs whose
    final position or heading error the iterative Grubbs test flags are removed first and
    counted (`grubbs_removed`); the raw counts are kept beside."""
    from fgloc.eval import BOUNDS
    from fgloc.eval.grubbs import grubbs_outliers

    groups: dict[tuple[str, str], list[MethodOutcome]] = {}
    for o in outcomes:
        groups.setdefault((o.route, o.label), []).append(o)
    out = []
    for (route, label), runs in groups.items():
        ok = [o for o in runs if o.error is None]
        d = np.array([o.final_position_error_m for o in ok])
        h = np.array([o.final_heading_error_deg for o in ok])
        flagged = grubbs_outliers(d, alpha) | grubbs_outliers(h, alpha) if len(ok) else np.zeros(0, bool)
        kd, kh = d[~flagged], h[~flagged]
        success, raw = {}, {}
        for bound, (bm, bdeg) in BOUNDS.items():
            counts = {"position": int((kd <= bm).sum()), "heading": int((kh <= bdeg).sum()),
                      "both": int(((kd <= bm) & (kh <= bdeg)).sum())}
            success[bound] = {k: (c, *wilson_interval(c, len(kd))) for k, c in counts.items()}
            raw[bound] = {"position": int((d <= bm).sum()), "heading": int((h <= bdeg).sum()),
                          "both": int(((d <= bm) & (h <= bdeg)).sum())}
        nan = float("nan")
        out.append(GroupSummary(
            route, label, len(runs), len(runs) - len(ok), int(flagged.sum()), int(len(kd)), success, raw,
            float(kd.mean()) if len(kd) else nan, float(kh.mean()) if len(kh) else nan,
            {b: float(np.mean([o.share[b]["both"] for o in ok])) if ok else nan for b in BOUNDS},
            float(np.median([o.median_update_ms for o in ok])) if ok else nan,
        ))
    return out


def _cell(k: int, n: int, lo: float, hi: float) -> str:
    return f"{k}/{n} = {100 * k / n:.0f} % [{100 * lo:.0f}, {100 * hi:.0f}]" if n else "-"


def markdown_table(summaries: Sequence[GroupSummary]) -> str:
    """The study table: success of the final pose at both bounds with Wilson 95 % intervals."""
    head = ("| route | method | runs | Grubbs removed | paper position (0.10 m) | paper heading (5 deg) "
            "| strict position (0.05 m) | strict heading (2 deg) | mean final error m / deg | median update ms |")
    lines = [head, "|" + "|".join([" --- "] * 10) + "|"]
    for s in summaries:
        cells = [s.route, s.label, f"{s.runs}" + (f" ({s.failed} failed)" if s.failed else ""), str(s.grubbs_removed)]
        for bound, kind in (("paper", "position"), ("paper", "heading"), ("strict", "position"), ("strict", "heading")):
            cells.append(_cell(*s.success[bound][kind][:1], s.kept, *s.success[bound][kind][1:]))
        cells.append(f"{s.mean_final_position_error_m:.3f} / {s.mean_final_heading_error_deg:.2f}")
        cells.append(f"{s.median_update_ms:.2f}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot_study(outcomes: Sequence[MethodOutcome], path: str | Path) -> Path:
    """The paper's figures 15-22 with every method in them: per route, position error against
    time (median over runs, 25-75 % band) and each run's final error."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    routes = list(dict.fromkeys(o.route for o in outcomes))
    labels = list(dict.fromkeys(o.label for o in outcomes))
    fig, axes = plt.subplots(len(routes), 2, figsize=(12, 3.8 * len(routes)), squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for r, route in enumerate(routes):
        ax_t, ax_f = axes[r]
        for c, label in enumerate(labels):
            runs = [o for o in outcomes if o.route == route and o.label == label and o.error is None]
            if not runs:
                continue
            color = colors[c % len(colors)]
            grid_t = np.linspace(0.0, min(o.time_s[-1] for o in runs), 200)
            errs = np.array([np.interp(grid_t, o.time_s, o.position_error_m) for o in runs])  # runs x 200
            ax_t.plot(grid_t, np.median(errs, axis=0), color=color, label=label)
            ax_t.fill_between(grid_t, np.percentile(errs, 25, axis=0), np.percentile(errs, 75, axis=0), color=color, alpha=0.2)
            seeds = [o.seed for o in runs]
            ax_f.plot(range(len(runs)), [o.final_position_error_m for o in runs], "o-", ms=4, color=color, label=label)
            ax_f.set_xticks(range(len(runs)), [str(s) for s in seeds], fontsize=7)
        for ax in (ax_t, ax_f):
            ax.axhline(0.10, color="grey", ls="--", lw=0.8)
            ax.axhline(0.05, color="grey", ls=":", lw=0.8)
            ax.set_yscale("log")
            ax.set_ylim(bottom=1e-4)  # mapless runs start at exactly zero error (aligned start)
            ax.grid(alpha=0.3)
        ax_t.set(title=f"{route}: position error against time (median, 25-75 %)", xlabel="time s", ylabel="position error m")
        ax_f.set(title=f"{route}: final position error per run", xlabel="seed", ylabel="final position error m")
        ax_t.legend(fontsize=8)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def parse_overrides(words: Iterable[str]) -> tuple[tuple[str, Any], ...]:
    """`key=value` words into override pairs, values read as YAML scalars (`500`, `0.1`, `icp`)."""
    from fgloc.io.safeyaml import parse_yaml_text

    pairs = []
    for word in words:
        key, sep, value = word.partition("=")
        if not sep or not key:
            raise ValueError(f"override {word!r} is not KEY=VALUE")
        pairs.append((key.strip(), parse_yaml_text(value)))
    return tuple(pairs)


def validate_variants(variants: Iterable[Variant]) -> None:
    """Load every variant's config once here, so a bad key fails before any run (ConfigError,
    ValueError for an unknown method label)."""
    from fgloc import api

    for variant in variants:
        name, _ = api.parse_method_label(variant.method)
        method_config(name, variant.overrides)


def variants_from(labels: Iterable[str], overrides: Mapping[str, Sequence[tuple[str, Any]]] | None = None) -> tuple[Variant, ...]:
    return tuple(Variant(label, tuple((overrides or {}).get(label, ()))) for label in labels)
