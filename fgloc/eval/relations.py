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
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from fgloc.errors import DataError
from fgloc.eval.associate import nearest_indices
from fgloc.eval.metrics import ErrorStats, error_stats
from fgloc.io.relations import Relations
from fgloc.types import NS_PER_S, Trajectory

__all__ = ["RelationsEvaluation", "evaluate_relations"]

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
