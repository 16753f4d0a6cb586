"""Map-based factor graph: Pose2 keyframes at scan stamps, odometry between-factors, and
scan-to-map pose factors (registration outside the graph, entered as a robust Pose2 prior with
the registration covariance). Online: a fixed-lag smoother, only new factors / values per update,
each pose emitted with its marginal covariance as its scan is processed. Batch: the whole run,
Levenberg-Marquardt, covariances from gtsam.Marginals."""

from __future__ import annotations

import logging
from collections import deque

import gtsam
import numpy as np

from fgloc.estimators.base import Estimate, Estimator, OdometryBuffer
from fgloc.estimators.graph.config import GraphConfig
from fgloc.estimators.graph.factors import (
    cov6_from_pose2, odom_between_pose2, pose2_from_matrix, scan_to_map_factor,
)
from fgloc.estimators.graph.keys import X
from fgloc.match import make_matcher, scan_points_in_base
from fgloc.types import OdomRecord, Record, ScanRecord, matrix_from_planar

__all__ = ["MapGraph"]

log = logging.getLogger(__name__)


def make_smoother(kind: str, lag_s: float):
    if kind == "incremental":
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(0.01)
        params.relinearizeSkip = 1
        return gtsam.IncrementalFixedLagSmoother(lag_s, params)
    if kind == "batch":
        return gtsam.BatchFixedLagSmoother(lag_s)
    raise ValueError(f"unknown smoother {kind!r}")


class MapGraph(Estimator):
    name = "fg"

    def __init__(self, grid, extrinsics: dict, cfg: GraphConfig, *, initial_pose, mode: str) -> None:
        self.cfg = cfg
        self.mode = mode
        m = cfg.match
        self.matcher = make_matcher(m.backend, grid, max_distance_m=m.max_distance_m, huber_m=m.huber_m,
                                    covariance_scale=m.covariance_scale, min_eigenvalue=m.min_eigenvalue)
        self.extrinsics = extrinsics
        self.initial_pose = np.asarray(initial_pose, dtype=float)
        self._odom = OdometryBuffer()
        self._pending: deque[ScanRecord] = deque()
        self._k = -1
        self._last_odom: np.ndarray | None = None  # odom pose at the last keyframe, 4 x 4
        self._last_est: gtsam.Pose2 | None = None
        self._stamps: list[int] = []
        self.stats = {"matches": 0, "dropped_fitness": 0, "dropped_degenerate": 0}
        if mode == "online":
            self.smoother = make_smoother(cfg.smoother, cfg.lag_s)
        else:
            self.graph = gtsam.NonlinearFactorGraph()
            self.values = gtsam.Values()

    def uses(self, record: Record) -> bool:
        return isinstance(record, (OdomRecord, ScanRecord))

    def feed(self, record: Record) -> list[Estimate]:
        if isinstance(record, ScanRecord):
            self._pending.append(record)
        elif isinstance(record, OdomRecord):
            self._odom.add(record.stamp_ns, record.position, record.orientation)
        out: list[Estimate] = []
        while self._pending and self._odom.covers(self._pending[0].stamp_ns):
            est = self._process(self._pending.popleft())
            if est is not None:
                out.append(est)
        return out

    def finish(self) -> list[Estimate]:
        out = []
        if len(self._odom):
            while self._pending:
                est = self._process(self._pending.popleft())
                if est is not None:
                    out.append(est)
        if self.mode == "batch":
            out.extend(self._solve_batch())
        return out

    def _process(self, scan: ScanRecord) -> Estimate | None:
        odom_T = self._odom.pose_at(scan.stamp_ns)
        k = self._k + 1
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        if k == 0:
            guess = gtsam.Pose2(*map(float, self.initial_pose))
            sig = np.asarray(self.cfg.initial_sigma, dtype=float)
            graph.add(gtsam.PriorFactorPose2(X(0), guess, gtsam.noiseModel.Diagonal.Sigmas(sig)))
        else:
            delta = pose2_from_matrix(np.linalg.inv(self._last_odom) @ odom_T)
            guess = self._last_est.compose(delta)
            graph.add(odom_between_pose2(X(k - 1), X(k), delta, self.cfg.odom))
        matched = self._scan_factor(scan, k, guess, graph)
        values.insert(X(k), matched if matched is not None else guess)
        self._k, self._last_odom = k, odom_T
        self._stamps.append(scan.stamp_ns)
        if self.mode == "batch":
            self.graph.push_back(graph)
            self.values.insert(values)
            self._last_est = matched if matched is not None else guess
            return None
        stamps = gtsam.FixedLagSmootherKeyTimestampMap()
        stamps.insert((X(k), scan.stamp_ns * 1e-9))
        self.smoother.update(graph, values, stamps)
        est = self.smoother.calculateEstimatePose2(X(k))
        cov = self.smoother.marginalCovariance(X(k))
        self._last_est = est
        return Estimate(scan.stamp_ns, matrix_from_planar(est.x(), est.y(), est.theta()), cov6_from_pose2(est, cov))

    def _scan_factor(self, scan: ScanRecord, k: int, guess: gtsam.Pose2, graph) -> gtsam.Pose2 | None:
        ext = self.extrinsics.get(scan.frame_id, np.eye(4)) if scan.frame_id else np.eye(4)
        pts = scan_points_in_base(scan, ext, max_points=self.cfg.match.max_points)
        if len(pts) < 20:
            return None
        res = self.matcher.match(pts, np.array([guess.x(), guess.y(), guess.theta()]))
        if res.fitness < self.cfg.match.min_fitness:
            self.stats["dropped_fitness"] += 1
            return None
        if res.degenerate:
            self.stats["dropped_degenerate"] += 1
            return None
        self.stats["matches"] += 1
        graph.add(scan_to_map_factor(X(k), res.pose, res.covariance, self.cfg.match.robust_k))
        return gtsam.Pose2(*map(float, res.pose))

    def _solve_batch(self) -> list[Estimate]:
        if self._k < 0:
            return []
        params = gtsam.LevenbergMarquardtParams()
        result = gtsam.LevenbergMarquardtOptimizer(self.graph, self.values, params).optimize()
        marginals = gtsam.Marginals(self.graph, result)
        out = []
        for k, stamp in enumerate(self._stamps):
            p = result.atPose2(X(k))
            out.append(Estimate(stamp, matrix_from_planar(p.x(), p.y(), p.theta()), cov6_from_pose2(p, marginals.marginalCovariance(X(k)))))
        return out

    def config_in_effect(self) -> dict:
        return {"method": "fg", "mode": self.mode, "map": True, "graph": self.cfg.model_dump(mode="json"), "stats": dict(self.stats)}
