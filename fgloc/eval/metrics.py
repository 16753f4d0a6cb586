"""Trajectory metrics: per-estimate position and heading error, ATE, RPE, success rates and
Grubbs screening (DESIGN.md, "The measures").

- Position error d = |t_est - t_gt| and heading error = wrap(yaw_est - yaw_gt), against the
  ground truth interpolated at the estimate's stamp (`associate.interpolate_at`), in the map frame.
- ATE is evo's APE of the translation part without alignment (|translation of gt^-1 est|, which
  equals d); with `align_start` both trajectories are first expressed from their own first
  scored pose (evo: `align_origin`, same errors).
- RPE is evo's RPE of the translation part (and rotation angle) over consecutive pairs, the
  pairs picked on the estimate by a delta in frames or in metres of path (evo's
  `filter_pairs_by_index` / `filter_pairs_by_path`, all_pairs=False).
- Success rate: share of scored estimates with d <= bound_m, |heading error| <= bound_deg, both.
- Grubbs: the iterative two-sided test on d and on |heading error|; reported beside the raw
  numbers, never instead of them.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any, Iterable

import numpy as np
from scipy.spatial.transform import Rotation

from fgloc.errors import DataError
from fgloc.eval.associate import interpolate_at
from fgloc.eval.grubbs import grubbs_outliers
from fgloc.types import NS_PER_S, Trajectory, wrap_angle

__all__ = [
    "BOUNDS",
    "ErrorStats",
    "GrubbsScreening",
    "RpeResult",
    "SuccessRates",
    "TrajectoryEvaluation",
    "error_stats",
    "evaluate_trajectory",
    "rpe",
    "rpe_pairs",
    "success_rates",
]

log = logging.getLogger(__name__)

# name -> (position bound m, heading bound deg)
BOUNDS: dict[str, tuple[float, float]] = {"paper": (0.10, 5.0), "strict": (0.05, 2.0)}


@dataclass(frozen=True, slots=True)
class ErrorStats:
    """Summary of a set of non-negative errors (NaN when there are none)."""

    count: int
    rmse: float
    mean: float
    median: float
    std: float  # population std, as evo
    min: float
    max: float

    def to_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in ("count", "rmse", "mean", "median", "std", "min", "max")}


def error_stats(errors: np.ndarray) -> ErrorStats:
    e = np.asarray(errors, dtype=float)
    if not len(e):
        nan = float("nan")
        return ErrorStats(0, nan, nan, nan, nan, nan, nan)
    return ErrorStats(
        int(len(e)),
        float(np.sqrt(np.mean(e * e))),
        float(np.mean(e)),
        float(np.median(e)),
        float(np.std(e)),
        float(np.min(e)),
        float(np.max(e)),
    )


@dataclass(frozen=True, slots=True)
class SuccessRates:
    """Shares (0..1) of estimates within the bounds."""

    bound_m: float
    bound_deg: float
    position: float
    heading: float
    both: float

    def to_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in ("bound_m", "bound_deg", "position", "heading", "both")}


def success_rates(
    position_error_m: np.ndarray, heading_error_deg: np.ndarray, bound_m: float, bound_deg: float
) -> SuccessRates:
    """Share within `bound_m` (position), `bound_deg` (|heading|), and both; NaN when empty."""
    d = np.asarray(position_error_m, dtype=float)
    h = np.abs(np.asarray(heading_error_deg, dtype=float))
    if not len(d):
        nan = float("nan")
        return SuccessRates(bound_m, bound_deg, nan, nan, nan)
    ok_d, ok_h = d <= bound_m, h <= bound_deg
    return SuccessRates(
        bound_m, bound_deg, float(ok_d.mean()), float(ok_h.mean()), float((ok_d & ok_h).mean())
    )


@dataclass(frozen=True, slots=True)
class GrubbsScreening:
    """Means and success rates after removing Grubbs outliers: position metrics without the
    position outliers, heading metrics without the heading outliers, `both` without either."""

    alpha: float
    position_flagged: int
    heading_flagged: int
    either_flagged: int
    mean_position_error_m: float
    mean_heading_error_deg: float
    success: dict[str, SuccessRates]

    def to_dict(self) -> dict[str, Any]:
        return {
            "alpha": self.alpha,
            "position_flagged": self.position_flagged,
            "heading_flagged": self.heading_flagged,
            "either_flagged": self.either_flagged,
            "mean_position_error_m": self.mean_position_error_m,
            "mean_heading_error_deg": self.mean_heading_error_deg,
            "success": {k: v.to_dict() for k, v in self.success.items()},
        }


def grubbs_screening(
    position_error_m: np.ndarray, heading_error_abs_deg: np.ndarray, alpha: float = 0.05
) -> tuple[GrubbsScreening, np.ndarray, np.ndarray]:
    """The screening summary and the outlier masks (position, heading)."""
    d = np.asarray(position_error_m, dtype=float)
    h = np.abs(np.asarray(heading_error_abs_deg, dtype=float))
    out_d, out_h = grubbs_outliers(d, alpha), grubbs_outliers(h, alpha)
    keep_d, keep_h, keep_both = ~out_d, ~out_h, ~(out_d | out_h)
    success = {}
    for name, (bound_m, bound_deg) in BOUNDS.items():
        pos = float((d[keep_d] <= bound_m).mean()) if keep_d.any() else float("nan")
        head = float((h[keep_h] <= bound_deg).mean()) if keep_h.any() else float("nan")
        both = (
            float(((d[keep_both] <= bound_m) & (h[keep_both] <= bound_deg)).mean())
            if keep_both.any()
            else float("nan")
        )
        success[name] = SuccessRates(bound_m, bound_deg, pos, head, both)
    screening = GrubbsScreening(
        alpha,
        int(out_d.sum()),
        int(out_h.sum()),
        int((out_d | out_h).sum()),
        float(d[keep_d].mean()) if keep_d.any() else float("nan"),
        float(h[keep_h].mean()) if keep_h.any() else float("nan"),
        success,
    )
    return screening, out_d, out_h


@dataclass(frozen=True, slots=True)
class RpeResult:
    """Relative pose error over pairs `delta` apart (in `delta_unit`: 'frames' or 'm')."""

    delta: float
    delta_unit: str
    translation_m: ErrorStats
    rotation_deg: ErrorStats

    @property
    def label(self) -> str:
        return f"{self.delta:g} {'frame' if self.delta_unit == 'frames' and self.delta == 1 else self.delta_unit}"

    def to_dict(self) -> dict[str, Any]:
        return {
            "delta": self.delta,
            "delta_unit": self.delta_unit,
            "pairs": self.translation_m.count,
            "translation_m": self.translation_m.to_dict(),
            "rotation_deg": self.rotation_deg.to_dict(),
        }


def rpe_pairs(poses: np.ndarray, delta: float, delta_unit: str = "frames") -> list[tuple[int, int]]:
    """Consecutive index pairs as evo picks them (all_pairs=False) on poses (n x 4 x 4)."""
    n = len(poses)
    if delta_unit == "frames":
        step = int(delta)
        if step < 1 or step != delta:
            raise ValueError(f"RPE delta in frames must be a positive integer, got {delta}")
        ids = list(range(0, n, step))
    elif delta_unit == "m":
        if not delta > 0:
            raise ValueError(f"RPE delta in metres must be positive, got {delta}")
        ids = [0] if n else []
        path = 0.0
        for i in range(1, n):
            path += float(np.linalg.norm(poses[i, :3, 3] - poses[i - 1, :3, 3]))
            if path >= delta:
                ids.append(i)
                path = 0.0
    else:
        raise ValueError(f"RPE delta unit must be 'frames' or 'm', got {delta_unit!r}")
    return list(zip(ids, ids[1:]))


def rpe(groundtruth_poses: np.ndarray, estimate_poses: np.ndarray, delta: float = 1, delta_unit: str = "frames") -> RpeResult:
    """evo's RPE: E = (gt_i^-1 gt_j)^-1 (est_i^-1 est_j) over the pairs; |t(E)|, angle(R(E))."""
    pairs = rpe_pairs(estimate_poses, delta, delta_unit)
    if not pairs:
        return RpeResult(float(delta), delta_unit, error_stats(np.zeros(0)), error_stats(np.zeros(0)))
    i, j = np.array(pairs).T
    rel_gt = np.linalg.inv(groundtruth_poses[i]) @ groundtruth_poses[j]  # k x 4 x 4
    rel_est = np.linalg.inv(estimate_poses[i]) @ estimate_poses[j]
    E = np.linalg.inv(rel_gt) @ rel_est
    trans = np.linalg.norm(E[:, :3, 3], axis=1)
    rot = np.degrees(Rotation.from_matrix(E[:, :3, :3]).magnitude())
    return RpeResult(float(delta), delta_unit, error_stats(trans), error_stats(rot))


@dataclass(slots=True)
class TrajectoryEvaluation:
    """Errors of one estimate against ground truth: per-estimate arrays over the scored
    estimates, and the summaries."""

    stamps_ns: np.ndarray  # m, int64, the scored estimates
    position_error_m: np.ndarray  # m
    heading_error_deg: np.ndarray  # m, signed: wrap(yaw_est - yaw_gt)
    distance_m: np.ndarray  # m, ground-truth path travelled since the first scored estimate
    estimate_count: int
    outside_span: int
    in_gap: int
    align_start: bool
    max_gap_s: float | None
    ate: ErrorStats  # of position_error_m
    heading: ErrorStats  # of |heading_error_deg|
    rpe: list[RpeResult]
    success: dict[str, SuccessRates]
    grubbs: GrubbsScreening
    position_outlier: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0, bool))  # m
    heading_outlier: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0, bool))  # m

    @property
    def scored(self) -> int:
        return int(len(self.stamps_ns))

    @property
    def not_scored(self) -> int:
        return self.outside_span + self.in_gap

    @property
    def heading_error_abs_deg(self) -> np.ndarray:
        return np.abs(self.heading_error_deg)

    @property
    def time_s(self) -> np.ndarray:
        """Seconds since the first scored estimate (for plots)."""
        return (self.stamps_ns - self.stamps_ns[0]) / NS_PER_S if self.scored else np.zeros(0)

    def to_dict(self, *, per_estimate: bool = False) -> dict[str, Any]:
        out: dict[str, Any] = {
            "estimates": self.estimate_count,
            "scored": self.scored,
            "not_scored": {"total": self.not_scored, "outside_span": self.outside_span, "in_gap": self.in_gap},
            "align_start": self.align_start,
            "max_gap_s": self.max_gap_s,
            "mean_position_error_m": self.ate.mean,
            "mean_heading_error_deg": self.heading.mean,
            "ate_m": self.ate.to_dict(),
            "heading_error_deg": self.heading.to_dict(),
            "rpe": [r.to_dict() for r in self.rpe],
            "success": {k: v.to_dict() for k, v in self.success.items()},
            "grubbs": self.grubbs.to_dict(),
        }
        if per_estimate:
            from fgloc.io.tum import format_stamp

            out["per_estimate"] = {
                "stamp": [format_stamp(t) for t in self.stamps_ns],
                "position_error_m": self.position_error_m.tolist(),
                "heading_error_deg": self.heading_error_deg.tolist(),
                "distance_m": self.distance_m.tolist(),
                "position_outlier": self.position_outlier.tolist(),
                "heading_outlier": self.heading_outlier.tolist(),
            }
        return out


def evaluate_trajectory(
    groundtruth: Trajectory,
    estimate: Trajectory,
    *,
    align_start: bool = False,
    max_gap_s: float | None = 1.0,
    rpe_deltas: Iterable[tuple[float, str]] = ((1, "frames"), (1.0, "m")),
    grubbs_alpha: float = 0.05,
) -> TrajectoryEvaluation:
    """Score `estimate` against `groundtruth` interpolated at the estimate's stamps.

    Estimates outside the ground truth's span, or in a ground-truth gap longer than `max_gap_s`
    (None: no limit), are not scored and are counted. With `align_start` both trajectories are
    expressed from their own first scored pose (the ground truth interpolated at that stamp).
    Raises DataError when no estimate can be scored."""
    if len(groundtruth) < 1 or len(estimate) < 1:
        raise DataError(f"cannot evaluate: ground truth has {len(groundtruth)} poses, estimate {len(estimate)}")
    max_gap_ns = None if max_gap_s is None else int(round(max_gap_s * NS_PER_S))
    assoc = interpolate_at(groundtruth, estimate.stamps_ns, max_gap_ns)
    if not len(assoc.index):
        raise DataError(
            f"no estimate overlaps the ground truth in time ({assoc.outside_span} outside its span, "
            f"{assoc.in_gap} in gaps longer than {max_gap_s} s)"
        )
    gt = assoc.groundtruth_poses  # m x 4 x 4
    est = estimate.poses[assoc.index]  # m x 4 x 4
    if align_start:
        gt = np.linalg.inv(gt[0]) @ gt
        est = np.linalg.inv(est[0]) @ est
    d = np.linalg.norm(est[:, :3, 3] - gt[:, :3, 3], axis=1)
    yaw_est = np.arctan2(est[:, 1, 0], est[:, 0, 0])
    yaw_gt = np.arctan2(gt[:, 1, 0], gt[:, 0, 0])
    heading = np.degrees(wrap_angle(yaw_est - yaw_gt))
    step = np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1)
    distance = np.concatenate([[0.0], np.cumsum(step)])
    screening, out_d, out_h = grubbs_screening(d, np.abs(heading), grubbs_alpha)
    return TrajectoryEvaluation(
        stamps_ns=estimate.stamps_ns[assoc.index],
        position_error_m=d,
        heading_error_deg=heading,
        distance_m=distance,
        estimate_count=len(estimate),
        outside_span=assoc.outside_span,
        in_gap=assoc.in_gap,
        align_start=align_start,
        max_gap_s=max_gap_s,
        ate=error_stats(d),
        heading=error_stats(np.abs(heading)),
        rpe=[rpe(gt, est, delta, unit) for delta, unit in rpe_deltas],
        success={name: success_rates(d, heading, m, deg) for name, (m, deg) in BOUNDS.items()},
        grubbs=screening,
        position_outlier=out_d,
        heading_outlier=out_h,
    )
