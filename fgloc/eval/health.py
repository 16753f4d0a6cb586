"""Health status per method, summarised for the report: poses and time in each state, the
reasons of the poses not ok, the stretches not ok (`health_summary`).

A status row is (stamp_ns, status, reason) per pose, as RunResult.status and EST.status.csv
hold it. States: ok / degraded / lost, and `unknown` for a pose whose method gave no
covariance and no status of its own (the runner's health monitor then has nothing to judge,
which is not the same as healthy: `unknown_without_covariance`)."""

from __future__ import annotations

import re
from typing import Any, Mapping, Sequence

import numpy as np

from fgloc.types import Trajectory

__all__ = [
    "MAX_POSE_INTERVAL_S",
    "STATES",
    "Status",
    "aligned_status",
    "health_summary",
    "method_health",
    "reason_kind",
    "status_levels",
    "unknown_without_covariance",
]

MAX_POSE_INTERVAL_S = 1.0  # a longer interval between two poses counts as "no pose", not as the earlier pose's state
STATES = ("ok", "degraded", "lost", "unknown")
NOT_OK = ("degraded", "lost")
UNKNOWN_REASON = "no covariance: the method does not say how sure it is"

Status = Sequence[tuple[int, str, str]]  # (stamp_ns, status, reason) per pose


def unknown_without_covariance(status: Status) -> list[tuple[int, str, str]]:
    """The status of a method without a covariance: its `ok` poses become `unknown` (the
    runner's monitor judges the covariance; without one an ok says nothing). Degraded and lost
    (input gaps, the method's own verdict) stay."""
    return [(t, "unknown", UNKNOWN_REASON) if s == "ok" else (t, s, r) for t, s, r in status]


def reason_kind(reason: str) -> str:
    """A reason without its numbers and details, to group poses: 'position std 0.13 m > 0.1 m' ->
    'position std', 'no scan for 5.1 s' -> 'no scan for', 'scan match rejected (match 0.24 m off)'
    -> 'scan match rejected'; '' -> 'unspecified'."""
    head = re.split(r"[-+]?\d|\(", reason, maxsplit=1)[0]
    head = head.strip().rstrip(":=<>(,").strip()
    return head or (reason.strip() or "unspecified")


def health_summary(stamps_ns: np.ndarray, status: Status, origin_ns: int) -> dict[str, Any]:
    """Per-method summary of the health status: poses, share and time in each state, the
    reasons of the poses not ok (grouped by `reason_kind`), state changes and the stretches
    not ok. Each pose holds its state until the next pose; an interval longer than
    MAX_POSE_INTERVAL_S counts as `no_pose_s` instead. Times in seconds from `origin_ns`.
    The `unknown` state is listed only when some pose has it."""
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    levels = [s for _, s, _ in status]
    reasons = [r for _, _, r in status]
    n = len(levels)
    interval = np.diff(stamps).astype(float) / 1e9 if n > 1 else np.zeros(0)
    interval = np.append(interval, 0.0)[:n]  # the last pose holds nothing
    held = np.where(interval <= MAX_POSE_INTERVAL_S, interval, 0.0)
    states = {}
    for state in STATES:
        mine = np.array([lv == state for lv in levels], bool)
        if state == "unknown" and not mine.any():
            continue
        states[state] = {"poses": int(mine.sum()), "share": float(mine.mean()) if n else None,
                         "time_s": float(held[mine].sum())}
    by_reason: dict[tuple[str, str], dict[str, Any]] = {}
    for lv, why, dt in zip(levels, reasons, held):
        if lv not in NOT_OK:
            continue
        entry = by_reason.setdefault((lv, reason_kind(why)), {"status": lv, "reason": reason_kind(why), "poses": 0, "time_s": 0.0})
        entry["poses"] += 1
        entry["time_s"] += float(dt)
    stretches = []
    i = 0
    while i < n:
        if levels[i] not in NOT_OK:
            i += 1
            continue
        j = i
        while j + 1 < n and levels[j + 1] == levels[i]:
            j += 1
        end_ns = stamps[j + 1] if j + 1 < n else stamps[j]
        kinds: dict[str, int] = {}
        for why in reasons[i:j + 1]:
            kinds[reason_kind(why)] = kinds.get(reason_kind(why), 0) + 1
        stretches.append({"status": levels[i], "start_s": float((stamps[i] - origin_ns) / 1e9),
                          "end_s": float((end_ns - origin_ns) / 1e9), "duration_s": float((end_ns - stamps[i]) / 1e9),
                          "poses": j - i + 1, "reason": max(kinds, key=kinds.get)})
        i = j + 1
    return {
        "poses": n,
        "states": states,
        "no_pose_s": float(interval[interval > MAX_POSE_INTERVAL_S].sum()),
        "changes": int(sum(a != b for a, b in zip(levels, levels[1:]))),
        "reasons": sorted(by_reason.values(), key=lambda e: (-e["poses"], e["status"], e["reason"])),
        "stretches": stretches,
    }


def status_levels(trajectory: Trajectory, status: Status) -> np.ndarray:
    """The status of each pose of `trajectory` (by stamp; 'ok' where the status has none)."""
    by_stamp = {int(t): s for t, s, _ in status}
    return np.array([by_stamp.get(int(t), "ok") for t in trajectory.stamps_ns], dtype=object)


def aligned_status(trajectory: Trajectory, status: Status) -> list[tuple[int, str, str]]:
    """The status rows of the trajectory's poses, in its order ('ok' for a pose without one)."""
    by_stamp = {int(t): (s, r) for t, s, r in status}
    return [(int(t), *by_stamp.get(int(t), ("ok", ""))) for t in trajectory.stamps_ns]


def method_health(estimates: Mapping[str, Trajectory], statuses: Mapping[str, Status], origin_ns: int) -> dict[str, dict]:
    """`health_summary` of every method that has a status, in the order of `estimates`."""
    return {name: health_summary(estimates[name].stamps_ns, aligned_status(estimates[name], statuses[name]), origin_ns)
            for name in estimates if name in statuses}
