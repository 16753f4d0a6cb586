"""Online mode as a user sees it: replay a recording through the streaming API at its recorded
rate (or R times faster), show the live pose and latency, and count dropped deadlines.

Each record is fed when its wall-clock arrival time comes (`(stamp - first stamp) / rate`
after the start); if the estimator is behind, records are fed at once, as a live robot's
queued messages would be. For each cycle record (a scan; odometry when the log has no scans)
latency = the time its update finished - its arrival time (queueing included), and the
deadline is the next cycle record's arrival: an update that finishes after it is a miss.

`fgloc localize --realtime [--rate R]` calls `localize_realtime`.
"""

from __future__ import annotations

import logging
import math
import sys
import time
from dataclasses import dataclass, field
from typing import Callable, Iterable, Sequence, TextIO

import numpy as np

from fgloc.estimators import Estimate, Estimator, RunResult, Timing
from fgloc.types import OdomRecord, Record, ScanRecord, SensorLog, Trajectory, planar_from_matrix

__all__ = ["LivePrinter", "ReplayReport", "localize_realtime", "replay"]

log = logging.getLogger(__name__)


@dataclass(slots=True)
class ReplayReport:
    rate: float  # x real time (inf: as fast as possible)
    records: int = 0
    cycles: int = 0  # cycle records (deadlines)
    deadline_misses: int = 0
    estimates: list[Estimate] = field(default_factory=list)
    status: list[tuple[int, str, str]] = field(default_factory=list)  # per estimate, HealthMonitor's (logged on change)
    latency_ms: list[float] = field(default_factory=list)  # per cycle record, arrival -> update done
    update_ms: list[float] = field(default_factory=list)  # per cycle, time inside feed() since the previous one
    max_behind_ms: float = 0.0  # the most the feed ran behind the recorded schedule
    wall_s: float = 0.0
    data_s: float = 0.0

    def to_dict(self) -> dict:
        lat = np.asarray(self.latency_ms) if self.latency_ms else np.full(1, np.nan)
        return {
            "rate": None if math.isinf(self.rate) else self.rate,
            "records": self.records,
            "deadlines": self.cycles,
            "deadline_misses": self.deadline_misses,
            "deadline_miss_share": self.deadline_misses / self.cycles if self.cycles else 0.0,
            "latency_median_ms": float(np.median(lat)),
            "latency_p99_ms": float(np.percentile(lat, 99)),
            "latency_max_ms": float(lat.max()),
            "max_behind_ms": self.max_behind_ms,
            "wall_s": self.wall_s,
            "data_duration_s": self.data_s,
        }


def replay(
    estimator: Estimator,
    records: Iterable[Record],
    *,
    rate: float = 1.0,
    on_estimate: Callable[[Estimate, float], None] | None = None,
    cycle_kind: type | None = None,
    clock: Callable[[], float] = time.perf_counter,
    sleep: Callable[[float], None] = time.sleep,
) -> ReplayReport:
    """Feed `records` (time order) to `estimator` on the recorded schedule sped up `rate` times.

    `on_estimate(estimate, latency_ms)` sees every estimate as it is produced. `cycle_kind`:
    the record kind that sets deadlines (default ScanRecord when there are scans, else
    OdomRecord)."""
    if not rate > 0:
        raise ValueError(f"rate must be positive, got {rate}")
    records = [r for r in records if estimator.uses(r)]
    report = ReplayReport(rate=rate, records=len(records))
    if not records:
        report.estimates.extend(estimator.finish())
        return report
    if cycle_kind is None:
        cycle_kind = ScanRecord if any(isinstance(r, ScanRecord) for r in records) else OdomRecord
    first = records[0].stamp_ns
    report.data_s = (records[-1].stamp_ns - first) / 1e9
    arrival = [(r.stamp_ns - first) / 1e9 / rate for r in records]  # s after start
    # the deadline of each cycle record: the next cycle record's arrival
    cycle_idx = [i for i, r in enumerate(records) if isinstance(r, cycle_kind)]
    deadline = {i: arrival[j] for i, j in zip(cycle_idx, cycle_idx[1:])}
    from fgloc.estimators.base import HealthMonitor

    monitor = HealthMonitor(name=getattr(estimator, "name", ""))
    start = clock()
    pending = 0.0
    for i, record in enumerate(records):
        monitor.note_record(record)
        now = clock() - start
        if now < arrival[i]:
            sleep(arrival[i] - now)
        else:
            report.max_behind_ms = max(report.max_behind_ms, (now - arrival[i]) * 1e3)
        t0 = clock()
        out = estimator.feed(record)
        done = clock()
        pending += done - t0
        latency = (done - start - arrival[i]) * 1e3
        if isinstance(record, cycle_kind):
            report.cycles += 1
            report.latency_ms.append(latency)
            report.update_ms.append(pending * 1e3)
            pending = 0.0
            if i in deadline and done - start > deadline[i]:
                report.deadline_misses += 1
        for estimate in out:
            report.estimates.append(estimate)
            report.status.append(monitor.update(estimate))
            if on_estimate is not None:
                on_estimate(estimate, latency)
    for estimate in estimator.finish():
        report.estimates.append(estimate)
        report.status.append(monitor.update(estimate))
        if on_estimate is not None:
            on_estimate(estimate, float("nan"))
    report.wall_s = clock() - start
    return report


class LivePrinter:
    """The live pose and latency: a rich line redrawn in place on a terminal, else one line per
    second of wall time. Call as `on_estimate`; `close()` at the end."""

    def __init__(self, method: str, stream: TextIO | None = None, *, interval_s: float = 1.0) -> None:
        self.method = method
        self.stream = stream or sys.stdout
        self.interval_s = interval_s
        self.count = 0
        self.misses = 0
        self._last = -math.inf
        self._live = None
        if self.stream.isatty():
            from rich.console import Console
            from rich.live import Live

            self._live = Live("", console=Console(file=self.stream), refresh_per_second=10, transient=False)
            self._live.start()

    def line(self, estimate: Estimate, latency_ms: float) -> str:
        x, y, yaw = planar_from_matrix(estimate.pose)
        lat = "   -   " if math.isnan(latency_ms) else f"{latency_ms:7.2f}"
        return (f"{self.method}: t {estimate.stamp_ns / 1e9:.3f}  x {x:8.3f}  y {y:8.3f}  yaw {math.degrees(yaw):7.2f} deg"
                f"  latency {lat} ms  poses {self.count}")

    def __call__(self, estimate: Estimate, latency_ms: float) -> None:
        self.count += 1
        if self._live is not None:
            self._live.update(self.line(estimate, latency_ms))
            return
        now = time.monotonic()
        if now - self._last >= self.interval_s:
            self._last = now
            print(self.line(estimate, latency_ms), file=self.stream, flush=True)

    def close(self) -> None:
        if self._live is not None:
            self._live.stop()


def _trajectory(estimates: Sequence[Estimate]) -> Trajectory:
    if not estimates:
        return Trajectory(np.zeros(0, np.int64), np.zeros((0, 4, 4)))
    covs = np.stack([e.covariance for e in estimates]) if all(e.covariance is not None for e in estimates) else None
    return Trajectory(np.array([e.stamp_ns for e in estimates], np.int64), np.stack([e.pose for e in estimates]), covs)


def localize_realtime(
    sensor_log: SensorLog,
    method: str,
    *,
    config=None,
    options=None,
    rate: float = 1.0,
    on_estimate: Callable[[Estimate, float], None] | None = None,
):
    """`api.localize` on the recorded schedule: returns (LocalizeResult, ReplayReport). The
    result's timing holds the per-cycle update times, as `localize` measures them."""
    from fgloc.api import LocalizeResult, check_options
    from fgloc.estimators import MethodOptions, method_module

    module = method_module(method)
    if config is None:
        from fgloc.method_config import default_method_config

        config = default_method_config(method)
    options = options or MethodOptions()
    check_options(options)
    from fgloc.api import prepare_log

    sensor_log = prepare_log(sensor_log, module, config, options)
    estimator = module.build(sensor_log, config, options)
    cycle = ScanRecord if sensor_log.scans else OdomRecord
    records = sensor_log.records(inputs=getattr(estimator, "reads_inputs", False))
    report = replay(estimator, records, rate=rate, on_estimate=on_estimate, cycle_kind=cycle)
    import resource

    timing = Timing(update_ms=list(report.update_ms), wall_s=report.wall_s, data_s=report.data_s,
                    peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0)
    run = RunResult(_trajectory(report.estimates), timing, estimator.config_in_effect(), estimator.diagnostics(),
                    list(report.status))
    run.config.update({"source": sensor_log.source, "topics": sensor_log.topics})
    return LocalizeResult(run, sensor_log), report
