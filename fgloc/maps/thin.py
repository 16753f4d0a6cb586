"""Sparse-scan regimes from dense logs, and scoring a sparse trajectory at any stamp.

`thin_scans` keeps one scan per `period_s` (or per `distance_m` driven by the odometry), the
regime of robots whose laser runs at 1-2 Hz or whose logs keep a scan only after some motion;
the odometry stays at its own rate. `anchor_relations` moves a reference's relations onto the
scans a thinned run kept (through chains of the reference's own relations), so that the run is
scored at its own poses; the raw odometry at the same stamps (`odometry_trajectory`) is the
baseline the mapper must not be worse than.
"""

from __future__ import annotations

import numpy as np

from fgloc.types import SensorLog, Trajectory, interpolate_poses

__all__ = ["anchor_relations", "odometry_trajectory", "thin_scans"]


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


def anchor_relations(relations, stamps_ns: np.ndarray, *, within_s: float = 0.05, max_hop_s: float = 3.0):
    """Reference relations between the poses a thinned run has: each relation's end is moved to
    a stamp of `stamps_ns` (the kept scans) reached through a chain of the reference's own
    relations (each at most `max_hop_s` long; a chain gets the composed relative pose), the
    nearest such stamp in time; relations whose ends find none, or the same one, are dropped.
    A reference stamp counts as kept when a stamp of `stamps_ns` lies within `within_s`. At full
    rate every end is kept and the relations come back unchanged. Returns a Relations."""
    from collections import deque

    from fgloc.io.relations import Relations

    st = np.sort(np.asarray(stamps_ns, np.int64))
    nodes = np.unique(np.concatenate([relations.t1_ns, relations.t2_ns]))
    j = np.clip(np.searchsorted(st, nodes), 1, max(len(st) - 1, 1))
    gap = np.minimum(np.abs(st[np.minimum(j, len(st) - 1)] - nodes), np.abs(st[j - 1] - nodes))
    kept = gap <= int(round(within_s * 1e9))
    index = {int(t): k for k, t in enumerate(nodes)}
    adj: list[list[tuple[int, np.ndarray]]] = [[] for _ in nodes]
    hop = int(round(max_hop_s * 1e9))
    for a, b, T in zip(relations.t1_ns, relations.t2_ns, relations.poses):
        if abs(int(b) - int(a)) <= hop:
            ia, ib = index[int(a)], index[int(b)]
            adj[ia].append((ib, T))  # pose(a)^-1 pose(b)
            adj[ib].append((ia, np.linalg.inv(T)))
    anchor: dict[int, tuple[int, np.ndarray]] = {}  # node -> (kept node, pose(kept)^-1 pose(node))

    def find(n: int):
        if n in anchor:
            return anchor[n]
        if kept[n]:
            anchor[n] = (n, np.eye(4))
            return anchor[n]
        seen = {n: np.eye(4)}  # node -> pose(n)^-1 pose(node)
        queue, best = deque([n]), None
        while queue:
            u = queue.popleft()
            for v, T in adj[u]:
                if v in seen:
                    continue
                seen[v] = seen[u] @ T
                if abs(int(nodes[v]) - int(nodes[n])) > hop:
                    continue
                if kept[v]:
                    if best is None or abs(int(nodes[v]) - int(nodes[n])) < abs(int(nodes[best]) - int(nodes[n])):
                        best = v
                    continue
                queue.append(v)
        anchor[n] = (best, None if best is None else np.linalg.inv(seen[best]))
        return anchor[n]

    t1, t2, poses = [], [], []
    for a, b, T in zip(relations.t1_ns, relations.t2_ns, relations.poses):
        ka, Ta = find(index[int(a)])
        kb, Tb = find(index[int(b)])
        if ka is None or kb is None or ka == kb:
            continue
        t1.append(nodes[ka])
        t2.append(nodes[kb])
        poses.append(Ta @ T @ np.linalg.inv(Tb))
    return Relations(np.array(t1, np.int64), np.array(t2, np.int64), np.array(poses).reshape(-1, 4, 4), relations.source)
