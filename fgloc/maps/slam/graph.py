"""The keyframe pose graph: GTSAM ISAM2 over Pose2 keys X(i), with between-factors from the
scan-matching front end, the wheel odometry and verified loop closures (robust kernels)."""

from __future__ import annotations

import logging

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X

__all__ = ["KeyframeGraph", "robust_noise"]

log = logging.getLogger(__name__)


def robust_noise(sigmas: np.ndarray, kernel: str = "none", k: float = 1.0):
    """Diagonal noise (x, y, yaw sigmas), optionally wrapped in a Huber or Cauchy kernel."""
    base = gtsam.noiseModel.Diagonal.Sigmas(np.asarray(sigmas, dtype=float))
    if kernel == "none":
        return base
    est = {"huber": gtsam.noiseModel.mEstimator.Huber, "cauchy": gtsam.noiseModel.mEstimator.Cauchy}[kernel].Create(k)
    return gtsam.noiseModel.Robust.Create(est, base)


def _pose2(p: np.ndarray) -> gtsam.Pose2:
    return gtsam.Pose2(float(p[0]), float(p[1]), float(p[2]))


class KeyframeGraph:
    """Incremental pose graph; `estimates` (n x 3) mirrors the ISAM2 solution."""

    def __init__(self, relinearize_threshold: float = 0.01) -> None:
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(relinearize_threshold)
        params.relinearizeSkip = 1
        self.isam = gtsam.ISAM2(params)
        self._factors = gtsam.NonlinearFactorGraph()
        self._values = gtsam.Values()
        self.estimates = np.zeros((0, 3))
        self.loop_closures: list[tuple[int, int]] = []
        self.loop_stats: list[tuple[int, int, float]] = []  # verified candidates: (i, j, translation constraint)

    def __len__(self) -> int:
        return len(self.estimates)

    def add_keyframe(self, initial: np.ndarray) -> int:
        i = len(self.estimates)
        if i == 0:
            self._factors.add(gtsam.PriorFactorPose2(X(0), _pose2(initial), gtsam.noiseModel.Diagonal.Sigmas(np.array([1e-3, 1e-3, 1e-4]))))
        self._values.insert(X(i), _pose2(initial))
        self.estimates = np.vstack([self.estimates, np.asarray(initial, float)[None]])
        return i

    def add_between(self, i: int, j: int, measured: np.ndarray, noise) -> None:
        self._factors.add(gtsam.BetweenFactorPose2(X(i), X(j), _pose2(measured), noise))

    def add_loop(self, i: int, j: int, measured: np.ndarray, noise) -> None:
        self.add_between(i, j, measured, noise)
        self.loop_closures.append((i, j))

    def update(self, *, full: bool = False, extra_iterations: int = 0) -> None:
        """Submit the pending factors and values (then clear them); refresh all estimates
        when `full` (after a loop closure), else only the newest."""
        self.isam.update(self._factors, self._values)
        for _ in range(extra_iterations):
            self.isam.update()
        self._factors = gtsam.NonlinearFactorGraph()
        self._values = gtsam.Values()
        if full:
            result = self.isam.calculateEstimate()
            for i in range(len(self.estimates)):
                p = result.atPose2(X(i))
                self.estimates[i] = (p.x(), p.y(), p.theta())
        else:
            i = len(self.estimates) - 1
            p = self.isam.calculateEstimatePose2(X(i)) if hasattr(self.isam, "calculateEstimatePose2") else self.isam.calculateEstimate().atPose2(X(i))
            self.estimates[i] = (p.x(), p.y(), p.theta())
