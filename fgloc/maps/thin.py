"""Sparse-scan regimes from dense logs, and scoring a sparse trajectory at any stamp.

`thin_scans` keeps one scan per `period_s` (or per `distance_m` driven by the odometry), the
regime of robots whose laser runs at 1-2 Hz or whose logs keep a scan only after some motion;
the odometry stays at its own rate. The raw odometry at the kept stamps (`odometry_trajectory`)
is the baseline the mapper must not be worse than; `fgloc.eval.relations.anchor_relations`
moves a reference's relations onto the kept scans, so that a thinned run is scored at its own poses.
"""

from __future__ import annotations

import numpy as np

from fgloc.types import SensorLog, Trajectory, interpolate_poses

__all__ = ["odometry_trajectory", "thin_scans"]


def thin_scans(sensor_log: SensorLog, *, period_s: float | None = None, distance_m: float | None = None,
               prefer_ns: np.ndarray | None = None, prefer_within_s: float = 0.05) -> SensorLog:
    """A copy of `sensor_log` with the first scan and then each next scan at least `period_s`
    after the last one kept, or (with `distance_m`) after at least that much odometry path.
    With `prefer_ns` (stamps, e.g. a reference's), a scan within `prefer_within_s` of one of
    them is preferred: among the scans due (from the first one past the spacing up to twice the
    spacing) the first preferred one is kept, else the first one due; so the spacing stays
    between one and two times the given one and a thinned run can be scored at the reference's
    own stamps. The input is not modified."""
    if (period_s is None) == (distance_m is None):
        raise ValueError("give exactly one of period_s and distance_m")
    scans = [s for s in sensor_log.scans]
    if not scans:
        return _replace_scans(sensor_log, [])
    stamps = np.array([s.stamp_ns for s in scans], dtype=np.int64)
    if period_s is not None:
        axis, step = stamps.astype(float) / 1e9, float(period_s)
    else:
        axis, step = _odometry_path(sensor_log, stamps), float(distance_m)
    preferred = np.zeros(len(scans), bool)
    if prefer_ns is not None and len(prefer_ns):
        ref = np.sort(np.asarray(prefer_ns, np.int64))
        j = np.clip(np.searchsorted(ref, stamps), 1, len(ref) - 1) if len(ref) > 1 else np.zeros(len(stamps), int)
        near = np.minimum(np.abs(ref[j] - stamps), np.abs(ref[np.maximum(j - 1, 0)] - stamps))
        preferred = near <= int(round(prefer_within_s * 1e9))
    keep: list[int] = [0]
    i = 1
    while i < len(scans):
        if axis[i] - axis[keep[-1]] < step:
            i += 1
            continue
        pick = i
        j = i
        while j < len(scans) and axis[j] - axis[keep[-1]] < 2 * step:
            if preferred[j]:
                pick = j
                break
            j += 1
        keep.append(pick)
        i = pick + 1
    return _replace_scans(sensor_log, [scans[i] for i in keep])


def _replace_scans(sensor_log: SensorLog, scans: list) -> SensorLog:
    return SensorLog(
        source=sensor_log.source, odom=list(sensor_log.odom), imu=list(sensor_log.imu), scans=scans,
        extrinsics=dict(sensor_log.extrinsics), base_frame=sensor_log.base_frame, topics=dict(sensor_log.topics),
        warnings=dict(sensor_log.warnings), inputs=dict(sensor_log.inputs),
    )


def _odometry_path(sensor_log: SensorLog, stamps: np.ndarray) -> np.ndarray:
    """Odometry path length (m) driven up to each of `stamps`."""
    o_stamps = np.array([o.stamp_ns for o in sensor_log.odom], dtype=np.int64)
    xy = np.array([o.matrix[:2, 3] for o in sensor_log.odom])
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    return np.interp(stamps.astype(float), o_stamps.astype(float), cum)


def odometry_trajectory(sensor_log: SensorLog, stamps_ns: np.ndarray) -> Trajectory:
    """The raw odometry interpolated at `stamps_ns`."""
    o_stamps = np.array([o.stamp_ns for o in sensor_log.odom], dtype=np.int64)
    return Trajectory(np.asarray(stamps_ns, np.int64), interpolate_poses(o_stamps, np.stack([o.matrix for o in sensor_log.odom]), stamps_ns))
