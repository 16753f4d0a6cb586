"""The two back ends of the map-based graph's tracker. Both run the fixed-lag smoother as the
front end (the next scan's guess starts from its estimate, never from one raw match); they
differ in what they put out:

- OnlineBackend: each pose as its scan is processed (the smoother's estimate and marginal);
- BatchBackend: nothing until the end, then one Levenberg-Marquardt solve of every factor
  (covariances from gtsam.Marginals), merged with the poses put out while no graph ran.
"""

from __future__ import annotations

import logging

import gtsam

from fgloc.estimators.base import Estimate
from fgloc.estimators.graph.factors import cov6_from_pose2
from fgloc.estimators.graph.keys import X
from fgloc.types import matrix_from_planar

__all__ = ["BatchBackend", "OnlineBackend", "make_backend", "make_smoother"]

log = logging.getLogger(__name__)


def make_smoother(kind: str, lag_s: float, factorization: str = "CHOLESKY"):
    """The online fixed-lag smoother. factorization "QR" (incremental only) for graphs whose
    Cholesky factorization fails: it does not square the system's condition number (mapless,
    intel's 45 min odometry chain: "Indeterminate linear system" every ~1500 keyframes with
    Cholesky, never with QR)."""
    if kind == "incremental":
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(0.01)
        params.relinearizeSkip = 1
        params.setFactorization(factorization)
        return gtsam.IncrementalFixedLagSmoother(lag_s, params)
    if kind == "batch":
        return gtsam.BatchFixedLagSmoother(lag_s)
    raise ValueError(f"unknown smoother {kind!r}")


class OnlineBackend:
    name = "online"

    def add(self, graph, values, key: int) -> None:
        """New factors and values of graph key `key` (the smoother has them already)."""

    def put(self, est: Estimate, key: int | None) -> list[Estimate]:
        """The pose of this scan (`key` None: no graph key, e.g. while lost) -> what to emit now."""
        return [est]

    def finish(self) -> list[Estimate]:
        return []


class BatchBackend:
    name = "batch"

    def __init__(self) -> None:
        self.graph = gtsam.NonlinearFactorGraph()
        self.values = gtsam.Values()
        self._keyed: list[tuple[int, Estimate]] = []
        self._held: list[Estimate] = []

    def add(self, graph, values, key: int) -> None:
        self.graph.push_back(graph)
        self.values.insert(values)

    def put(self, est: Estimate, key: int | None) -> list[Estimate]:
        if key is None:
            self._held.append(est)
        else:
            self._keyed.append((key, est))
        return []

    def finish(self) -> list[Estimate]:
        out = list(self._held)
        if self._keyed:
            result = gtsam.LevenbergMarquardtOptimizer(self.graph, self.values, gtsam.LevenbergMarquardtParams()).optimize()
            marginals = gtsam.Marginals(self.graph, result)
            for k, est in self._keyed:
                p = result.atPose2(X(k))
                out.append(Estimate(est.stamp_ns, matrix_from_planar(p.x(), p.y(), p.theta()),
                                    cov6_from_pose2(p, marginals.marginalCovariance(X(k))), status=est.status, reason=est.reason))
        out.sort(key=lambda e: e.stamp_ns)
        return out


def make_backend(mode: str):
    if mode == "online":
        return OnlineBackend()
    if mode == "batch":
        return BatchBackend()
    raise ValueError(f"unknown mode {mode!r}: online or batch")
