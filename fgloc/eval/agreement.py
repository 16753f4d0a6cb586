"""Agreement between methods without ground truth: the pairwise position and heading difference
of two methods' trajectories at their common stamps (the second one interpolated at the first
one's stamps, as the evaluation does against ground truth; every method emits at the scan
stamps, so the stamps usually coincide)."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from fgloc.eval.associate import interpolate_at
from fgloc.types import NS_PER_S, Trajectory, wrap_angle

__all__ = ["Agreement", "pairwise_agreement", "trajectory_agreement"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class Agreement:
    """How far two trajectories are apart at their common stamps (NaN when none)."""

    common: int  # stamps of the first trajectory inside the second one's span
    position_rms_m: float
    position_max_m: float
    heading_rms_deg: float
    heading_max_deg: float

    def to_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in ("common", "position_rms_m", "position_max_m", "heading_rms_deg", "heading_max_deg")}


def trajectory_agreement(a: Trajectory, b: Trajectory, max_gap_s: float | None = 1.0) -> Agreement:
    """Position |t_a - t_b| and heading wrap(yaw_a - yaw_b) at a's stamps, b interpolated there."""
    nan = float("nan")
    if not len(a) or not len(b):
        return Agreement(0, nan, nan, nan, nan)
    assoc = interpolate_at(b, a.stamps_ns, None if max_gap_s is None else int(round(max_gap_s * NS_PER_S)))
    if not len(assoc.index):
        return Agreement(0, nan, nan, nan, nan)
    pa, pb = a.poses[assoc.index], assoc.groundtruth_poses  # m x 4 x 4
    d = np.linalg.norm(pa[:, :2, 3] - pb[:, :2, 3], axis=1)
    yaw_a = np.arctan2(pa[:, 1, 0], pa[:, 0, 0])
    yaw_b = np.arctan2(pb[:, 1, 0], pb[:, 0, 0])
    h = np.abs(np.degrees(wrap_angle(yaw_a - yaw_b)))
    return Agreement(int(len(d)), float(np.sqrt(np.mean(d * d))), float(d.max()), float(np.sqrt(np.mean(h * h))), float(h.max()))


def pairwise_agreement(trajectories: Mapping[str, Trajectory]) -> dict[str, dict[str, Agreement]]:
    """agreement[a][b] for every ordered pair a != b."""
    names = list(trajectories)
    return {a: {b: trajectory_agreement(trajectories[a], trajectories[b]) for b in names if b != a} for a in names}
