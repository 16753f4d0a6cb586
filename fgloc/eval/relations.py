"""The Freiburg relations metric (Kuemmerle et al. 2009, "On measuring the accuracy of SLAM
algorithms").

For each reference relation (t1, t2, rel_gt) the estimate is looked up at t1 and t2 (nearest
pose within `max_diff_s`), rel_est = pose(t1)^-1 pose(t2), and the error E = rel_gt^-1 rel_est:
translational error |t(E)| (which equals |t(rel_est) - t(rel_gt)|), rotational error the angle
of R(E) (for planar poses |wrap(yaw_est - yaw_gt)|). This is the definition that reproduces the
raw-odometry numbers of the benchmark logs' SOURCE.md files (intel 7.38 m / 39.3 deg, ...).
"""

from __future__ import annotations

import logging
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from fgloc.errors import DataError
from fgloc.eval.associate import nearest_indices
from fgloc.eval.metrics import ErrorStats, error_stats
from fgloc.io.relations import Relations
from fgloc.types import NS_PER_S, Trajectory

__all__ = ["RelationsEvaluation", "anchor_relations", "evaluate_relations"]

log = logging.getLogger(__name__)


@dataclass(slots=True)
class RelationsEvaluation:
    """Relation errors over the matched relations."""

    total: int
    max_diff_s: float | None
    translation_error_m: np.ndarray = field(repr=False)  # k, matched relations
    rotation_error_rad: np.ndarray = field(repr=False)  # k
    matched_index: np.ndarray = field(repr=False)  # k, indices into the relations

    @property
    def matched(self) -> int:
        return int(len(self.matched_index))

    @property
    def translation(self) -> ErrorStats:
        return error_stats(self.translation_error_m)

    @property
    def rotation_deg(self) -> ErrorStats:
        return error_stats(np.degrees(self.rotation_error_rad))

    @property
    def rotation_rad(self) -> ErrorStats:
        return error_stats(self.rotation_error_rad)

    def to_dict(self) -> dict[str, Any]:
        t, r, rr = self.translation, self.rotation_deg, self.rotation_rad
        return {
            "relations": self.total,
            "matched": self.matched,
            "max_diff_s": self.max_diff_s,
            "translation_m": {"mean": t.mean, "std": t.std, "mean_squared": _mean_sq(self.translation_error_m), "max": t.max},
            "rotation_deg": {"mean": r.mean, "std": r.std, "max": r.max},
            "rotation_rad": {"mean": rr.mean, "std": rr.std, "mean_squared": _mean_sq(self.rotation_error_rad)},
        }


def _mean_sq(e: np.ndarray) -> float:
    return float(np.mean(e * e)) if len(e) else float("nan")


def evaluate_relations(
    relations: Relations, estimate: Trajectory, *, max_diff_s: float | None = 0.05
) -> RelationsEvaluation:
    """Score `estimate` against reference relations; a relation counts when both its stamps
    find an estimate within `max_diff_s` (None: nearest pose, no limit). Raises DataError when
    none matches."""
    if not len(estimate):
        raise DataError("cannot evaluate relations: the estimate has no poses")
    max_diff_ns = None if max_diff_s is None else int(round(max_diff_s * NS_PER_S))
    i, ok1 = nearest_indices(estimate.stamps_ns, relations.t1_ns, max_diff_ns)
    j, ok2 = nearest_indices(estimate.stamps_ns, relations.t2_ns, max_diff_ns)
    matched = np.flatnonzero(ok1 & ok2)
    if not len(matched):
        raise DataError(
            f"none of the {len(relations)} relations of {relations.source or 'the reference'} "
            f"matches an estimate stamp within {max_diff_s} s"
        )
    P = estimate.poses
    rel_est = np.linalg.inv(P[i[matched]]) @ P[j[matched]]  # k x 4 x 4
    E = np.linalg.inv(relations.poses[matched]) @ rel_est
    trans = np.linalg.norm(E[:, :3, 3], axis=1)
    rot = Rotation.from_matrix(E[:, :3, :3]).magnitude()
    log.debug("relations: %d of %d matched", len(matched), len(relations))
    return RelationsEvaluation(len(relations), max_diff_s, trans, rot, matched)


def anchor_relations(relations: Relations, stamps_ns: np.ndarray, *, within_s: float = 0.05, max_hop_s: float = 3.0):
    """Reference relations between the poses a thinned run has: each relation's end is moved to
    a stamp of `stamps_ns` (the kept scans) reached through a chain of the reference's own
    relations (each at most `max_hop_s` long; a chain gets the composed relative pose), the
    nearest such stamp in time; relations whose ends find none, or the same one, are dropped.
    A reference stamp counts as kept when a stamp of `stamps_ns` lies within `within_s`. At full
    rate every end is kept and the relations come back unchanged. Returns a Relations."""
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
