"""The map-based graph's per-scan diagnostics (`MapGraph.diagnostics()`), collected as the run
goes. One entry per scan, numpy arrays of equal length:

- `stamp_ns` (int64): the scan stamp;
- `x`, `y`, `yaw` (float, m, m, rad, map frame): the registered pose (the guess when no match
  ran; the pose put out while the map is searched);
- `accepted` (bool): the match entered the graph as a scan-to-map factor;
- `reason` (str): "ok" (accepted), "partial" (a degenerate match entered along the directions
  it constrains), "fitness" (inlier share below match.min_fitness, or a sudden drop),
  "degenerate", "gate" (the match disagrees with the prediction), "points" (too few valid
  returns), "search" (no pose followed: the map is searched);
- `fitness` (float): inlier share of the match (NaN when none ran);
- `gate_chi2` (float): Mahalanobis^2 of the match against the prediction (NaN: not gated);
- `mode` (str): the supervisor's mode at the scan (graph/supervisor.py Mode);
- `converged_stamp_ns` (int64): the stamps at which the graph was started at a candidate;
- `lag_odom_s`, `lag_imu_s` (float, s; with graph.time_offset on): the estimated lag of the
  scans behind the odometry (--calib's included) and the gyro (NaN: no IMU) after each scan
  (graph/time_offset.py).
"""

from __future__ import annotations

import numpy as np

__all__ = ["ScanLog"]

_FIELDS = (("stamp_ns", np.int64), ("x", float), ("y", float), ("yaw", float), ("accepted", bool), ("reason", str),
           ("fitness", float), ("gate_chi2", float), ("mode", str))


class ScanLog:
    """Per-scan match outcomes and applied lags (module docstring)."""

    def __init__(self) -> None:
        self._rows: dict[str, list] = {k: [] for k, _ in _FIELDS}
        self._lags: dict[str, list] = {"lag_odom_s": [], "lag_imu_s": []}
        self.converged_stamps_ns: list[int] = []  # stamps at which the graph was started at a candidate

    def record(self, stamp: int, pose, accepted: bool, reason: str, fitness: float, chi2: float, mode: str) -> None:
        for key, v in zip(self._rows, (stamp, float(pose[0]), float(pose[1]), float(pose[2]), accepted, reason, float(fitness),
                                       float(chi2), mode)):
            self._rows[key].append(v)

    def record_lag(self, odom_s: float, imu_s: float) -> None:
        self._lags["lag_odom_s"].append(float(odom_s))
        self._lags["lag_imu_s"].append(float(imu_s))

    def arrays(self, *, lags: bool) -> dict:
        out = {k: np.asarray(self._rows[k], dtype=t) for k, t in _FIELDS}
        out["converged_stamp_ns"] = np.asarray(self.converged_stamps_ns, dtype=np.int64)
        if lags:
            out.update({k: np.asarray(v, dtype=float) for k, v in self._lags.items()})
        return out
