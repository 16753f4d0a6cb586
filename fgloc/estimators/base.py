"""The estimator protocol, the odometry buffer every method shares, and the runner that feeds a
SensorLog through an estimator and times it.

Streaming API (what a live robot calls): `feed(record)` returns the estimates that record
completed (zero or more), `finish()` flushes at the end. Every method emits one estimate per
scan stamp (per odometry stamp when there are no scans), propagated with odometry between
filter updates, as AMCL's map -> odom transform would be; so all methods are scored at the same
stamps.
"""

from __future__ import annotations

import bisect
import logging
import math
import resource
import time
from abc import ABC, abstractmethod
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Iterable

import numpy as np
from scipy.spatial.transform import Rotation

from fgloc.types import Record, Trajectory, rotation_from_quat

__all__ = ["STATUS_LEVELS", "Estimate", "Estimator", "HealthMonitor", "OdometryBuffer", "RunResult", "Timing", "run_estimator"]

log = logging.getLogger(__name__)

MAX_EXTRAPOLATION_NS = 500_000_000  # beyond the last odometry, hold the pose after 0.5 s


@dataclass(frozen=True, slots=True)
class Estimate:
    stamp_ns: int
    pose: np.ndarray  # 4 x 4 in the output frame (map, or odom for mapless methods)
    covariance: np.ndarray | None = None  # 6 x 6, x y z roll pitch yaw
    status: str = "ok"  # health: "ok", "degraded" or "lost" (the method's own say; see HealthMonitor)
    reason: str = ""  # why, when not ok (free text, one line)


def _slerp(q0: np.ndarray, q1: np.ndarray, w: float) -> np.ndarray:
    """Unit quaternion between q0 (w = 0) and q1 (w = 1), x y z w order."""
    dot = float(q0 @ q1)
    if dot < 0.0:
        q1, dot = -q1, -dot
    if dot > 0.9999995:
        q = q0 + w * (q1 - q0)
    else:
        theta = math.acos(dot)
        q = (math.sin((1 - w) * theta) * q0 + math.sin(w * theta) * q1) / math.sin(theta)
    return q / math.sqrt(float(q @ q))


class OdometryBuffer:
    """Odometry poses (odom -> base) by stamp, interpolated at any stamp they cover.

    Pose differences are used, never the twist, so odometry with only the pose filled (the
    Freiburg logs) works as well as full odometry. `interpolation` is "linear" (translation
    linear, rotation slerp, as tf does) or "nearest" (the odometry pose closest in time)."""

    def __init__(self, keep_ns: int = 60 * 1_000_000_000, interpolation: str = "linear") -> None:
        if interpolation not in ("linear", "nearest"):
            raise ValueError(f"interpolation must be 'linear' or 'nearest', got {interpolation!r}")
        self._stamps: list[int] = []
        self._xyz: list[np.ndarray] = []
        self._quat: list[np.ndarray] = []
        self._keep_ns = keep_ns
        self.interpolation = interpolation

    def __len__(self) -> int:
        return len(self._stamps)

    def add(self, stamp_ns: int, position: np.ndarray, quat_xyzw: np.ndarray) -> None:
        q = np.asarray(quat_xyzw, dtype=float)
        self._stamps.append(int(stamp_ns))
        self._xyz.append(np.asarray(position, dtype=float))
        self._quat.append(q / np.linalg.norm(q))
        if self._stamps[-1] - self._stamps[0] > 2 * self._keep_ns:  # bounded memory on long runs
            cut = bisect.bisect_left(self._stamps, self._stamps[-1] - self._keep_ns)
            del self._stamps[:cut], self._xyz[:cut], self._quat[:cut]

    @property
    def last_stamp_ns(self) -> int | None:
        return self._stamps[-1] if self._stamps else None

    def covers(self, stamp_ns: int) -> bool:
        return bool(self._stamps) and self._stamps[-1] >= stamp_ns

    def _matrix(self, xyz: np.ndarray, q: np.ndarray) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = rotation_from_quat(q)
        T[:3, 3] = xyz
        return T

    def pose_at(self, stamp_ns: int) -> np.ndarray:
        """Odometry pose (4 x 4) at `stamp_ns`: interpolated inside the buffer; before its start
        the first pose; after its end extrapolated at the last velocity for at most 0.5 s."""
        s = self._stamps
        if not s:
            raise ValueError("no odometry yet")
        if stamp_ns <= s[0]:
            return self._matrix(self._xyz[0], self._quat[0])
        if stamp_ns <= s[-1]:
            i = bisect.bisect_left(s, stamp_ns)
            w = (stamp_ns - s[i - 1]) / (s[i] - s[i - 1])
            if self.interpolation == "nearest":
                j = i if w >= 0.5 else i - 1
                return self._matrix(self._xyz[j], self._quat[j])
            xyz = (1 - w) * self._xyz[i - 1] + w * self._xyz[i]
            return self._matrix(xyz, _slerp(self._quat[i - 1], self._quat[i], w))
        last = self._matrix(self._xyz[-1], self._quat[-1])
        if len(s) == 1 or self.interpolation == "nearest":
            return last
        # constant velocity over the last step, for at most MAX_EXTRAPOLATION_NS
        step = np.linalg.inv(self._matrix(self._xyz[-2], self._quat[-2])) @ last
        frac = min(stamp_ns - s[-1], MAX_EXTRAPOLATION_NS) / max(s[-1] - s[-2], 1)
        extra = np.eye(4)
        extra[:3, :3] = Rotation.from_rotvec(frac * Rotation.from_matrix(step[:3, :3]).as_rotvec()).as_matrix()
        extra[:3, 3] = frac * step[:3, 3]
        return last @ extra


class Estimator(ABC):
    """One localization method behind the streaming API."""

    name: str = "estimator"

    @abstractmethod
    def feed(self, record: Record) -> list[Estimate]:
        """Take one record (in time order); return the estimates it completed."""

    def finish(self) -> list[Estimate]:
        """End of stream: return what is still pending."""
        return []

    def uses(self, record: Record) -> bool:
        """Whether `record` is an input of this method (unused kinds are not timed)."""
        return True

    def config_in_effect(self) -> dict:
        """The parameters this run used, for reports."""
        return {}

    def diagnostics(self) -> dict:
        """What the report can show beyond the trajectory, JSON-ready or numpy arrays: e.g. MCL
        particle snapshots, the factor graph's accepted / rejected scan matches. Keys are the
        method's own; the report draws the ones it knows."""
        return {}


@dataclass(slots=True)
class Timing:
    update_ms: list[float] = field(default_factory=list)
    update_stamps_ns: list[int] = field(default_factory=list)  # data stamp of each update (its cycle's record)
    wall_s: float = 0.0
    data_s: float = 0.0
    peak_rss_mb: float = 0.0

    def to_dict(self) -> dict:
        ms = np.asarray(self.update_ms) if self.update_ms else np.zeros(1)
        return {
            "updates": len(self.update_ms),
            "median_update_ms": float(np.median(ms)),
            "p99_update_ms": float(np.percentile(ms, 99)),
            "max_update_ms": float(ms.max()),
            "wall_s": self.wall_s,
            "data_duration_s": self.data_s,
            "realtime_factor": self.data_s / self.wall_s if self.wall_s > 0 else None,
            "peak_rss_mb": self.peak_rss_mb,
        }


@dataclass(slots=True)
class RunResult:
    trajectory: Trajectory
    timing: Timing
    config: dict
    diagnostics: dict = field(default_factory=dict)
    # per trajectory pose, same order: (stamp_ns, status, reason) after the runner's HealthMonitor
    status: list[tuple[int, str, str]] = field(default_factory=list)


STATUS_LEVELS = ("ok", "degraded", "lost")


class HealthMonitor:
    """A status for any method, from its covariance: the worse of what the method itself says
    (`Estimate.status`) and what its xy covariance says.

    Position std = sqrt of the largest eigenvalue of the 2 x 2 xy covariance block:
    > `degraded_std_m` (0.10 m, the paper-style success bound) -> degraded,
    > `lost_std_m` (1.0 m, about a room's half width) -> lost. Non-finite covariance -> lost.
    Without a covariance only the method's own status counts.

    Input gaps: the runner reports every record the method uses (`note_record`); a gap longer
    than `max_gap_s` for that kind (scan 1.0 s, IMU 0.5 s, odometry 0.5 s), and longer than
    `gap_factor` (4) x the 90th percentile of that stream's last 200 intervals (a recording
    that is bursty by nature, like intel's CARMEN log with routine 0.5-1 s pauses, is not
    flagged all along), makes the estimates from the end of the gap for `gap_hold_s` (1.0 s)
    at least degraded ("no scan for 5.1 s").
    Methods emit no estimate while scans are missing, so this is how a lidar blackout shows.

    State changes are logged at INFO ("status ok -> degraded at t=12.30 s (...)"), t relative
    to the first record."""

    MAX_GAP_S = {"ScanRecord": 1.0, "ImuRecord": 0.5, "OdomRecord": 0.5}
    LABEL = {"ScanRecord": "scan", "ImuRecord": "IMU", "OdomRecord": "odometry"}

    def __init__(self, degraded_std_m: float = 0.10, lost_std_m: float = 1.0, name: str = "",
                 max_gap_s: dict[str, float] | None = None, gap_hold_s: float = 1.0, gap_factor: float = 4.0) -> None:
        self.degraded_std_m = degraded_std_m
        self.lost_std_m = lost_std_m
        self.name = name
        self.max_gap_s = {**self.MAX_GAP_S, **(max_gap_s or {})}
        self.gap_hold_ns = int(gap_hold_s * 1e9)
        self.state = "ok"
        self._t0: int | None = None
        self._last: dict[str, int] = {}
        # input gaps: (end of the gap, end of its hold, reason), in stamp order; estimates are
        # judged by their own stamp, so a batch method's estimates (all at the end) too
        self._gaps: list[tuple[int, int, str]] = []
        self.gap_factor = gap_factor
        self._intervals: dict[str, deque] = {}
        self._usual_ns: dict[str, float] = {}  # gap_factor x p90 of the recent intervals, per kind
        self._noted: dict[str, int] = {}  # intervals noted per kind

    def note_record(self, record: Record) -> None:
        kind = type(record).__name__
        stamp = int(record.stamp_ns)
        if self._t0 is None:
            self._t0 = stamp
        prev = self._last.get(kind)
        if prev is not None and stamp > prev:
            recent = self._intervals.setdefault(kind, deque(maxlen=200))
            recent.append(stamp - prev)
            self._noted[kind] = self._noted.get(kind, 0) + 1
            if self._noted[kind] % 20 == 0 or kind not in self._usual_ns:  # every 20th interval (the window's len stops at 200)
                self._usual_ns[kind] = self.gap_factor * float(np.percentile(recent, 90))
        if (prev is not None and kind in self.max_gap_s and stamp - prev > self.max_gap_s[kind] * 1e9
                and stamp - prev > self._usual_ns.get(kind, 0.0)):
            self._gaps.append((stamp, stamp + self.gap_hold_ns, f"no {self.LABEL.get(kind, kind)} for {(stamp - prev) / 1e9:.1f} s"))
        if prev is None or stamp > prev:
            self._last[kind] = stamp

    def classify(self, estimate: Estimate) -> tuple[str, str]:
        status = estimate.status if estimate.status in STATUS_LEVELS else "degraded"
        reason = estimate.reason if status != "ok" else ""
        if estimate.status not in STATUS_LEVELS:
            reason = f"unknown status {estimate.status!r}" + (f": {estimate.reason}" if estimate.reason else "")
        cov = estimate.covariance
        if cov is not None:
            block = np.asarray(cov, dtype=float)[:2, :2]
            if not np.all(np.isfinite(block)):
                level, why = "lost", "covariance not finite"
            else:
                std = math.sqrt(max(float(np.linalg.eigvalsh(0.5 * (block + block.T))[-1]), 0.0))
                level, why = "ok", ""
                if std > self.lost_std_m:
                    level, why = "lost", f"position std {std:.2f} m > {self.lost_std_m:g} m"
                elif std > self.degraded_std_m:
                    level, why = "degraded", f"position std {std:.2f} m > {self.degraded_std_m:g} m"
            if STATUS_LEVELS.index(level) > STATUS_LEVELS.index(status):
                status, reason = level, why
        if status == "ok" and self._gaps:
            i = bisect.bisect_right(self._gaps, (estimate.stamp_ns, 2**63, "")) - 1
            if i >= 0 and estimate.stamp_ns < self._gaps[i][1]:
                status, reason = "degraded", self._gaps[i][2]
        return status, reason

    def update(self, estimate: Estimate) -> tuple[int, str, str]:
        if self._t0 is None:
            self._t0 = estimate.stamp_ns
        status, reason = self.classify(estimate)
        if status != self.state:
            t = (estimate.stamp_ns - self._t0) / 1e9
            log.info("%sstatus %s -> %s at t=%.2f s%s", f"{self.name}: " if self.name else "", self.state, status, t,
                     f" ({reason})" if reason else "")
            self.state = status
        return estimate.stamp_ns, status, reason


def run_estimator(
    estimator: Estimator,
    records: Iterable[Record],
    *,
    data_duration_s: float = 0.0,
    on_record: Callable[[Record], None] | None = None,
    cycle_kind: type | None = None,
    health: HealthMonitor | None = None,
) -> RunResult:
    """Feed `records` (time order) through `estimator`, timing it in-process.

    An update is one cycle of the output-defining record kind (`cycle_kind`: ScanRecord when the
    log has scans, OdomRecord otherwise): the time spent on that record plus on every record
    fed since the previous one, so methods that work per odometry or IMU message and methods
    that work per scan are timed alike. Without `cycle_kind` every fed record is an update.

    Every estimate also gets a health status (`RunResult.status`) from `health` (default: a
    HealthMonitor with its default thresholds)."""
    timing = Timing(data_s=data_duration_s)
    estimates: list[Estimate] = []
    status: list[tuple[int, str, str]] = []
    monitor = health if health is not None else HealthMonitor(name=getattr(estimator, "name", ""))
    clock = time.perf_counter
    pending = 0.0
    start = clock()
    for record in records:
        if on_record is not None:
            on_record(record)
        if not estimator.uses(record):
            continue
        monitor.note_record(record)
        t0 = clock()
        out = estimator.feed(record)
        pending += clock() - t0
        estimates.extend(out)
        status.extend(monitor.update(e) for e in out)
        if cycle_kind is None or (isinstance(record, cycle_kind) and not getattr(record, "topic", "")):  # a further input is no cycle
            timing.update_ms.append(pending * 1e3)
            timing.update_stamps_ns.append(record.stamp_ns)
            pending = 0.0
    tail = estimator.finish()
    estimates.extend(tail)
    status.extend(monitor.update(e) for e in tail)
    timing.wall_s = clock() - start
    timing.peak_rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return RunResult(_trajectory(estimates), timing, estimator.config_in_effect(), estimator.diagnostics(), status)


def _trajectory(estimates: list[Estimate]) -> Trajectory:
    if not estimates:
        return Trajectory(np.zeros(0, np.int64), np.zeros((0, 4, 4)))
    stamps = np.array([e.stamp_ns for e in estimates], dtype=np.int64)
    poses = np.stack([e.pose for e in estimates])
    covs = None
    if all(e.covariance is not None for e in estimates):
        covs = np.stack([e.covariance for e in estimates])
    return Trajectory(stamps, poses, covs)
