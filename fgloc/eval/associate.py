"""Time association: ground truth interpolated at an estimate's stamps, nearest-stamp lookup.

Interpolation is linear in position and slerp in rotation between the two ground-truth poses
that bracket a stamp. Unlike evo's default (nearest stamps within `max_diff`, no
interpolation) every estimate inside the ground truth's span is scored at its own stamp;
estimates outside the span, or in a ground-truth gap longer than `max_gap_ns`, are not scored.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from fgloc.types import Trajectory

__all__ = ["Association", "interpolate_at", "nearest_indices"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class Association:
    """Ground truth resampled at the scored estimates."""

    index: np.ndarray  # m, indices into the estimate of the scored poses
    groundtruth_poses: np.ndarray  # m x 4 x 4, ground truth at those stamps
    outside_span: int  # estimates before the first or after the last ground-truth stamp
    in_gap: int  # estimates inside a ground-truth gap longer than the limit


def interpolate_at(groundtruth: Trajectory, stamps_ns: np.ndarray, max_gap_ns: int | None) -> Association:
    """Ground truth at `stamps_ns` (n, int64); stamps outside its span or in a gap are dropped."""
    gt_t = groundtruth.stamps_ns
    stamps_ns = np.asarray(stamps_ns, dtype=np.int64)
    inside = (stamps_ns >= gt_t[0]) & (stamps_ns <= gt_t[-1]) if len(gt_t) else np.zeros(len(stamps_ns), bool)
    hi = np.clip(np.searchsorted(gt_t, stamps_ns, side="left"), 0, max(len(gt_t) - 1, 0))  # first gt >= t
    exact = inside & (gt_t[hi] == stamps_ns)
    hi = np.clip(hi, 1, None) if len(gt_t) > 1 else hi
    lo = np.maximum(hi - 1, 0)
    gap = gt_t[hi] - gt_t[lo]
    in_gap = inside & ~exact & (max_gap_ns is not None) & (gap > (max_gap_ns if max_gap_ns is not None else 0))
    scored = inside & ~in_gap
    index = np.flatnonzero(scored)
    lo, hi, t = lo[index], hi[index], stamps_ns[index]
    dt = (gt_t[hi] - gt_t[lo]).astype(float)
    w = np.where(dt > 0, (t - gt_t[lo]).astype(float) / np.where(dt > 0, dt, 1.0), 0.0)  # m
    P = groundtruth.poses
    poses = np.tile(np.eye(4), (len(index), 1, 1))
    poses[:, :3, 3] = P[lo, :3, 3] + w[:, None] * (P[hi, :3, 3] - P[lo, :3, 3])
    if len(index):
        r_lo = Rotation.from_matrix(P[lo, :3, :3])
        delta = (r_lo.inv() * Rotation.from_matrix(P[hi, :3, :3])).as_rotvec()  # m x 3
        poses[:, :3, :3] = (r_lo * Rotation.from_rotvec(delta * w[:, None])).as_matrix()
    return Association(index, poses, int((~inside).sum()), int(in_gap.sum()))


def nearest_indices(stamps_ns: np.ndarray, queries_ns: np.ndarray, max_diff_ns: int | None) -> tuple[np.ndarray, np.ndarray]:
    """Index of the nearest stamp (sorted `stamps_ns`) to each query, and a mask of the
    queries whose nearest stamp lies within `max_diff_ns` (None: no limit)."""
    stamps_ns = np.asarray(stamps_ns, dtype=np.int64)
    queries_ns = np.asarray(queries_ns, dtype=np.int64)
    hi = np.clip(np.searchsorted(stamps_ns, queries_ns), 0, len(stamps_ns) - 1)
    lo = np.clip(hi - 1, 0, None)
    d_hi = np.abs(stamps_ns[hi] - queries_ns)
    d_lo = np.abs(stamps_ns[lo] - queries_ns)
    index = np.where(d_lo <= d_hi, lo, hi)
    diff = np.minimum(d_lo, d_hi)
    ok = np.ones(len(queries_ns), bool) if max_diff_ns is None else diff <= max_diff_ns
    return index, ok
