"""Per-update latency over a run: each update's in-estimator time (ms) at its data stamp, with
the median and the 99th percentile (`latency_series`), for the report's latency plot."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["LatencySeries", "latency_series"]


@dataclass(slots=True)
class LatencySeries:
    t_s: np.ndarray  # n, data time of each update in seconds from the report's origin
    update_ms: np.ndarray  # n, in-estimator time of each update
    median_ms: float | None
    p99_ms: float | None
    max_ms: float | None

    def to_dict(self) -> dict:
        return {"updates": int(len(self.update_ms)), "median_ms": self.median_ms, "p99_ms": self.p99_ms,
                "max_ms": self.max_ms}


def latency_series(stamps_ns, update_ms, origin_ns: int = 0) -> LatencySeries:
    """The run's updates (`Timing.update_stamps_ns`, `Timing.update_ms`) as a series; the
    median and p99 are those TIMING.json reports (numpy's default percentile)."""
    ms = np.asarray(update_ms, float)
    stamps = np.asarray(stamps_ns, np.int64)
    if len(stamps) != len(ms):
        raise ValueError(f"{len(stamps)} update stamps for {len(ms)} update times")
    t = (stamps - origin_ns) / 1e9
    if not len(ms):
        return LatencySeries(t, ms, None, None, None)
    return LatencySeries(t, ms, float(np.median(ms)), float(np.percentile(ms, 99)), float(ms.max()))
