"""The tracker of the map-based graph: predict, match, gate, factor, smoother. It follows one
pose and says what it saw (a MatchOutcome); it decides nothing about recovery.

    tracker = Tracker(matcher, field, match_cfg, odom_noise, smoother="incremental", lag_s=2.0, backend=OnlineBackend())
    tracker.start(pose, cov)                        # a new segment (a prior, no odometry into it)
    outcome = tracker.step(points_base, odom_T, stamp_ns, confirmed=True)
    outcome.pose, outcome.covariance, outcome.accepted, outcome.reason

Registration happens outside the graph: an accepted match enters as a robust Pose2 prior with
the match covariance, a degenerate one (a corridor) as a partial factor, and the odometry as a
between factor. Both back ends (graph/backends.py) run the same fixed-lag smoother as the front
end; the batch one also keeps every factor for one Levenberg-Marquardt solve at the end.
"""

from __future__ import annotations

import logging
import statistics
from collections import deque
from dataclasses import dataclass

import gtsam
import numpy as np

from fgloc.estimators.graph.backends import make_smoother
from fgloc.estimators.graph.config import MatchConfig, OdomNoise
from fgloc.estimators.graph.hypotheses import carried
from fgloc.estimators.graph.factors import cov3_world, odom_between_pose2, odom_sigmas, pose2_from_matrix, pose_prior_pose2, scan_to_map_factor
from fgloc.estimators.graph.keys import X
from fgloc.estimators.graph.partial_map import mapped
from fgloc.estimators.graph.range_limit import beyond_range_limit
from fgloc.match.search import correlative_search
from fgloc.types import wrap_angle

__all__ = ["MatchOutcome", "Tracker"]

log = logging.getLogger(__name__)

MIN_POINTS = 20  # valid returns a scan match needs


@dataclass(frozen=True)
class MatchOutcome:
    """What one scan showed the tracker."""

    key: int  # the graph key of this scan
    pose: np.ndarray  # x, y, yaw: the smoother's estimate
    covariance: np.ndarray  # 3 x 3 (body frame): its marginal covariance
    accepted: bool  # the match entered the graph (fully or partially)
    reason: str  # ok | partial | fitness | gate | degenerate | points
    why: str  # in words, when not accepted
    match_pose: np.ndarray  # the match's pose (the prediction when none ran)
    fitness: float  # inlier share of the match (NaN: none ran)
    chi2: float  # Mahalanobis^2 of the match against the prediction (NaN: not gated)
    beyond_gate: bool  # the match lay beyond the gate (accepted or not)
    failures: int  # consecutive failed matches (fast turns not counted)
    degenerate_run: int  # consecutive degenerate matches
    local_search: bool  # a local search found the match
    offmap_m: float | None = None  # not matching the map, carried by lidar odometry: odometry distance since the last map match
    match_covariance: np.ndarray | None = None  # 3 x 3 (map frame) of the match that entered the graph (None: none)
    carried: bool = False  # the map match failed (the scan contradicts the map) and lidar odometry carried the pose


class Tracker:
    """Tracks one pose with scan-to-map and odometry factors (module docstring)."""

    def __init__(self, matcher, field, match: MatchConfig, odom: OdomNoise, *, smoother: str, lag_s: float, backend,
                 imu=None, lidar_odom=None, odom_scale=None, keyframe_every: int = 1) -> None:
        self.matcher, self.field, self.m, self.odom_noise = matcher, field, match, odom
        self.keyframe_every = max(1, int(keyframe_every))  # the smoother updates on every k-th scan (_smooth)
        self._pending = None  # (graph, values, stamps, [scans]) not yet given to the smoother
        self.scale = odom_scale  # graph/odom_scale.py OdomScale: the odometry's distance / turn scales (None: raw odometry)
        self.imu = imu  # graph/imu_link.py ImuLink: the gyro's factors (None: no IMU)
        self.lidar = lidar_odom  # graph/lidar_odom.py LidarOdometry, or None
        # (laser origin in base_link, range_max, match.range_max_margin) of the scan being matched,
        # set by the caller per scan (graph/range_limit.py); None: every return is matched
        self.range_limit: tuple[np.ndarray, float, float] | None = None
        self._since_map: float | None = None  # odometry distance since the last accepted map match, while lidar odometry bridges
        self.smoother_kind, self.lag_s = smoother, lag_s
        self.backend = backend
        self.k = -1
        self.running = False
        self._prior: tuple[np.ndarray, np.ndarray] | None = None
        self._last_odom: np.ndarray | None = None
        self._last_est: gtsam.Pose2 | None = None
        self._last_cov: np.ndarray | None = None
        self._last_stamp: int | None = None
        self.failures = 0
        self.degenerate_run = 0
        self.rejected_run = 0  # consecutive rejected map matches, carried by lidar odometry or not (the local search's trigger)
        self._recent_fitness: deque[float] = deque(maxlen=50)  # accepted matches of confirmed poses
        self._fit_ref: deque[float] = deque(maxlen=match.drop_window)  # accepted matches of this segment
        self.stats = {"matches": 0, "dropped_fitness": 0, "dropped_gate": 0, "dropped_degenerate": 0, "dropped_points": 0,
                      "partial": 0, "local_recoveries": 0, "smoother_updates": 0}

    def start(self, pose: np.ndarray, cov: np.ndarray, odom_T: np.ndarray | None = None, *, keep_submap: bool = False) -> None:
        """Begin a new segment at `pose` (x, y, yaw) with prior `cov` at the next step (`pose`
        carried on by the odometry since `odom_T`, the odometry at `pose`, when given).
        `keep_submap`: the lidar odometry's submap goes on (the pose is the one it carried)."""
        self._prior = (np.asarray(pose, float), np.asarray(cov, float), odom_T)
        self.running = True
        self.failures = self.rejected_run = 0
        self._fit_ref.clear()
        self._since_map = None
        if self.lidar is not None and not keep_submap:
            self.lidar.reset()
        if self.scale is not None:
            self.scale.reset_baseline()

    def gap(self) -> None:
        """The scans stopped for a while: the lidar odometry's submap is dropped (the robot may
        have been carried meanwhile, and a chain of scans that restarts at a wrong pose would
        vouch for it); it restarts from the next scan whose map match is fully accepted."""
        if self.lidar is not None:
            self.lidar.reset()

    def stop(self) -> None:
        self.running = False
        self._prior = None

    @property
    def pose(self) -> np.ndarray | None:
        e = self._last_est
        return None if e is None else np.array([e.x(), e.y(), e.theta()])

    def usual_fitness(self) -> float | None:
        """local_fitness_ratio x the median fitness of the recent confirmed matches (None before
        there are 10): what "fits as well as usual" means."""
        if len(self._recent_fitness) < 10:
            return None
        return self.m.local_fitness_ratio * statistics.median(self._recent_fitness)  # a median of <= 50 floats: sorted() beats numpy's per-call cost

    def step(self, pts: np.ndarray, odom_T: np.ndarray, stamp_ns: int, *, confirmed: bool) -> MatchOutcome:
        """Predict from the odometry, match the scan points (base_link, n x 2), gate, add the
        factors, update the smoother. `confirmed`: the pose is trusted (its matches set what
        "as well as usual" means)."""
        k = self.k + 1
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        if self._prior is not None:
            pose0, cov0, odom0 = self._prior
            self._prior = None
            if odom0 is not None:
                pose0 = carried(pose0, odom0, odom_T)
            guess = gtsam.Pose2(*map(float, pose0))
            graph.add(pose_prior_pose2(X(k), pose0, cov0))
            self.smoother = make_smoother(self.smoother_kind, self.lag_s)
            self._pending = None
            pred_cov, delta, starts, self._last_stamp = cov0, gtsam.Pose2(), True, None
        else:
            starts = False
            delta = pose2_from_matrix(np.linalg.inv(self._last_odom) @ odom_T)
            if self.scale is not None:
                delta = self.scale.apply(delta)
            guess = self._last_est.compose(delta)
            q = np.diag(odom_sigmas(np.array([delta.x(), delta.y(), delta.theta()]), self.odom_noise) ** 2)
        gyro = None if self.imu is None else self.imu.gyro_between(self._last_stamp, stamp_ns)
        slip = 1.0
        if gyro is not None and not starts:  # the gyro turns the prediction; wheels that disagree with it count less
            guess, q[2, 2], slip = self.imu.predict(gyro, self._last_est, delta, q[2, 2])
        if not starts:
            pred_cov = cov3_world(self._last_est, self._last_cov + q)
        dt = None if self._last_stamp is None else (stamp_ns - self._last_stamp) * 1e-9
        fast = dt is not None and abs(delta.theta()) > self.m.fast_rotation_rad_s * max(dt, 1e-3)
        self._last_stamp = stamp_ns
        g = np.array([guess.x(), guess.y(), guess.theta()])
        mpts = pts if self.range_limit is None else pts[~beyond_range_limit(self.field, pts, g, *self.range_limit)]
        res, reason, why, chi2, pose, cov, local = self._match(mpts[self._mapped(mpts, g)] if self.lidar is not None else mpts, g, pred_cov)
        odom_scale = 1.0
        accepted = reason in ("ok", "partial")
        bridge = None if accepted or starts else self._bridge(pts, delta, q)
        off = bridge is not None and self._unmapped(pts, g)
        # a scan the local submap explains, consistently with the odometry, is evidence that the pose
        # holds although the map disagrees (a part of the map that is wrong or out of date): not a
        # failure. A loss needs the map and the lidar odometry to fail together (a kidnapping: the
        # scan no longer fits the scans before it where the odometry says the robot is)
        carried_by_lidar = bridge is not None and not off
        if accepted:
            self.rejected_run = 0
        elif reason != "degenerate" and not fast:  # counted as failures are, carried or not
            self.rejected_run += 1
        if accepted:
            self.failures = 0
            if reason == "ok":
                self._fit_ref.append(res.fitness)
                if confirmed:
                    self._recent_fitness.append(res.fitness)
                    if self.scale is not None and not local:
                        self.scale.observe(res.pose, res.covariance, odom_T, stamp_ns)
                usual = self.usual_fitness()
                if self.m.odom_outlier and self.m.gate_chi2 > 0 and chi2 > self.m.gate_chi2 and usual is not None and res.fitness >= usual:
                    # a match that fits as well as usual disagrees with the odometry beyond the gate: the step is the outlier
                    odom_scale = float(np.sqrt(min(chi2, 1e4)))
            graph.add(scan_to_map_factor(X(k), pose, cov, self.m.robust_k))
        elif bridge is not None:  # lidar odometry carried the scan: not a failure
            self.failures = 0
        elif reason != "degenerate" and not fast:
            self.failures += 1
        self.stats["matches" if reason == "ok" else ("partial" if reason == "partial" else f"dropped_{reason}")] += 1
        self.stats["local_recoveries"] += int(local)
        if not starts:
            graph.add(odom_between_pose2(X(k - 1), X(k), delta, self.odom_noise, max(odom_scale, slip)))
        if bridge is not None:
            graph.add(bridge.factor(X(k - 1), X(k), self.m.robust_k))
        offmap = self._offmap(accepted, off, starts, delta)
        values.insert(X(k), gtsam.Pose2(*map(float, pose)) if accepted else guess)
        bkey = None if self.imu is None else self.imu.add_factors(graph, values, k, starts, self._last_est, values.atPose2(X(k)), gyro, stamp_ns)
        self.k, self._last_odom = k, odom_T
        self.backend.add(graph, values, k)
        smoothed = self._smooth(graph, values, k, stamp_ns, bkey, starts or not accepted, g, pred_cov, pose, cov)
        est = self._last_est
        if self.imu is not None:
            if bkey is not None and smoothed:
                self.imu.update_bias(self.smoother, bkey)
            self.imu.observe(stamp_ns, float(res.pose[2]) if reason == "ok" else None, 0.0 if starts else delta.theta(),
                             0.0 if starts else float(np.hypot(delta.x(), delta.y())))
        if self.lidar is not None and (reason == "ok" or (self.lidar.ready and (accepted or bridge is not None))):
            self.lidar.insert(pts, est)  # only scans whose pose the map or the unbroken lidar chain vouches for
        beyond = bool(np.isfinite(chi2) and self.m.gate_chi2 > 0 and chi2 > self.m.gate_chi2)
        return MatchOutcome(k, np.array([est.x(), est.y(), est.theta()]), self._last_cov, accepted, reason, why,
                            g if res is None else np.asarray(pose if accepted else res.pose, float),
                            float("nan") if res is None else float(res.fitness), chi2, beyond, self.failures, self.degenerate_run, local, offmap,
                            cov if accepted else None, carried_by_lidar)

    def _smooth(self, graph, values, k: int, stamp_ns: int, bkey: int | None, now: bool, g: np.ndarray, pred_cov: np.ndarray,
                pose: np.ndarray, cov: np.ndarray | None) -> bool:
        """This scan's factors into the smoother, which updates on every keyframe_every-th scan
        (and at once when `now`: a segment's start, a scan without an accepted match) with the
        factors of the scans since; sets the pose estimate and its covariance (body frame).
        Between two updates the estimate is the prediction (`g`, `pred_cov`, map frame) fused
        with the accepted match (`pose`, `cov`) by one Kalman update: what the smoother's newest
        pose would be without relinearising the poses before it. Whether the smoother ran."""
        pend = self._pending
        if pend is None:
            pend = self._pending = (gtsam.NonlinearFactorGraph(), gtsam.Values(), gtsam.FixedLagSmootherKeyTimestampMap(), [0])
        pend[0].push_back(graph)
        pend[1].insert(values)
        pend[2].insert((X(k), stamp_ns * 1e-9))
        if bkey is not None:
            pend[2].insert((bkey, stamp_ns * 1e-9))
        pend[3][0] += 1
        if now or pend[3][0] >= self.keyframe_every:
            self.smoother.update(pend[0], pend[1], pend[2])
            self.stats["smoother_updates"] += 1
            self._pending = None
            est = self.smoother.calculateEstimatePose2(X(k))
            self._last_est, self._last_cov = est, self.smoother.marginalCovariance(X(k))
            return True
        gain = pred_cov @ np.linalg.inv(pred_cov + cov)  # 3 x 3, map frame
        x = g + gain @ np.array([pose[0] - g[0], pose[1] - g[1], wrap_angle(pose[2] - g[2])])
        P = (np.eye(3) - gain) @ pred_cov
        c, s = np.cos(x[2]), np.sin(x[2])
        R = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # map -> body
        Pb = R @ P @ R.T
        self._last_est, self._last_cov = gtsam.Pose2(float(x[0]), float(x[1]), float(wrap_angle(x[2]))), 0.5 * (Pb + Pb.T)
        return False

    def _bridge(self, pts: np.ndarray, delta: gtsam.Pose2, q: np.ndarray):
        """The lidar odometry step of a scan that did not match the map (None: none, or rejected)."""
        if self.lidar is None or not self.lidar.ready:
            return None
        return self.lidar.register(pts, self._last_est, np.array([delta.x(), delta.y(), delta.theta()]), q, self._last_cov)

    def _mapped(self, pts: np.ndarray, g: np.ndarray) -> np.ndarray:
        """The scan points the map has something to say about at the predicted pose `g`: in a
        known cell, or within two cells of a wall (a return just behind a mapped wall). A point
        farther into unknown space (a wall the map never saw, or its continuation past where the
        map ends) is neither a fit nor a misfit: it would pull the match onto the end of the
        mapped wall, or count against a pose that is right."""
        c, s = np.cos(g[2]), np.sin(g[2])
        return mapped(self.field, pts @ np.array([[c, s], [-s, c]]) + g[:2])

    def _unmapped(self, pts: np.ndarray, g: np.ndarray) -> bool:
        """The scan at the predicted pose `g` does not contradict the map: fewer than MIN_POINTS
        of its points are ones the map has something to say about (`_mapped`), or
        match.min_fitness of those lie within match.max_distance_m of a wall. A scan that misfits
        known space (a wrong pose, a kidnapping) is not off the map."""
        keep = self._mapped(pts, g)
        if keep.sum() < MIN_POINTS:
            return True
        c, s = np.cos(g[2]), np.sin(g[2])
        xy = pts[keep] @ np.array([[c, s], [-s, c]]) + g[:2]
        return bool(np.mean(self.field.distance(xy) <= self.m.max_distance_m) >= self.m.min_fitness)

    def _offmap(self, accepted: bool, off: bool, starts: bool, delta: gtsam.Pose2) -> float | None:
        """The odometry distance since the last accepted map match, when this scan is off the
        map (None otherwise)."""
        if accepted or starts:
            self._since_map = 0.0 if accepted else None
            return None
        if self._since_map is not None:
            self._since_map += float(np.hypot(delta.x(), delta.y()))
        return (self._since_map or 0.0) if off else None

    def _match(self, pts: np.ndarray, g: np.ndarray, pred_cov: np.ndarray):
        """(match, reason, why, chi2, pose, covariance, local search used) of the scan at guess `g`."""
        nan = float("nan")
        if len(pts) < MIN_POINTS:
            return None, "points", "too few valid returns", nan, g, None, False
        m = self.m
        res = self.matcher.match(pts, g)
        failure, chi2 = self._judge(res, g, pred_cov)
        local = False
        if failure is not None and failure[0] != "degenerate" and self.rejected_run >= 1 and m.local_search_m > 0:
            # the second rejected match in a row (whether or not lidar odometry carried the one
            # before: the map match is what is to be found again): search a window around the
            # prediction before giving up
            alt = self._local_search(pts, g, *self._window(pred_cov), m.local_search_step_m)
            if alt is not None:
                res, failure, chi2, local = alt, None, self._chi2(alt, g, pred_cov), True
        if failure is not None and failure[0] == "degenerate" and m.partial_weak_sigma > 0:
            partial = self._partial(res, g, pred_cov)
            if partial is not None:
                self.degenerate_run += 1
                pose, cov, chi2 = partial
                return res, "partial", "", chi2, pose, cov, local
        self.degenerate_run = self.degenerate_run + 1 if failure is not None and failure[0] == "degenerate" else 0
        if failure is not None:
            return res, failure[0], failure[1], chi2, res.pose, None, local
        return res, "ok", "", chi2, res.pose, res.covariance, local

    def _chi2(self, res, g: np.ndarray, pred_cov: np.ndarray) -> float:
        e = np.array([res.pose[0] - g[0], res.pose[1] - g[1], wrap_angle(res.pose[2] - g[2])])
        return float(e @ np.linalg.solve(pred_cov + res.covariance, e))

    def _judge(self, res, g: np.ndarray, pred_cov: np.ndarray) -> tuple[tuple[str, str] | None, float]:
        """((reason, why) or None when the match may enter the graph, its gate chi2)."""
        m = self.m
        if res.fitness < m.min_fitness:
            return ("fitness", f"fitness {res.fitness:.2f} < {m.min_fitness:g}"), float("nan")
        if m.drop_ratio > 0 and len(self._fit_ref) >= 5:
            before = statistics.median(self._fit_ref)
            if res.fitness < m.drop_ratio * before:
                return ("fitness", f"fitness {res.fitness:.2f}, down from {before:.2f}"), float("nan")
        if res.degenerate:
            return ("degenerate", "degenerate match"), float("nan")
        chi2 = self._chi2(res, g, pred_cov)
        if m.gate_chi2 > 0 and chi2 > m.gate_chi2:
            dist, dyaw = np.hypot(res.pose[0] - g[0], res.pose[1] - g[1]), abs(wrap_angle(res.pose[2] - g[2]))
            if dist > m.gate_min_m or dyaw > np.radians(m.gate_min_deg):
                usual = self.usual_fitness()
                if usual is None or res.fitness < usual:  # a match as good as the recent ones passes
                    return ("gate", f"match {dist:.2f} m / {np.degrees(dyaw):.1f} deg off the prediction"), chi2
        return None, chi2

    def _partial(self, res, g: np.ndarray, pred_cov: np.ndarray):
        """A degenerate match reduced to the directions it constrains: (pose, covariance, gate
        chi2), or None when it fails the gate there. Its correction along the weak direction
        (the matcher's, else the covariance's largest eigenvector) is removed and its sigma
        there set to match.partial_weak_sigma."""
        m = self.m
        if res.fitness < m.min_fitness:
            return None
        v = np.asarray(res.weak_direction, float) if res.weak_direction is not None else np.linalg.eigh(res.covariance)[1][:, -1]
        P = np.eye(3) - np.outer(v, v)
        e = P @ np.array([res.pose[0] - g[0], res.pose[1] - g[1], wrap_angle(res.pose[2] - g[2])])
        S = P @ (pred_cov + res.covariance) @ P
        chi2 = float(e @ np.linalg.pinv(S, hermitian=True) @ e)
        if m.gate_chi2 > 0 and chi2 > m.gate_chi2 and (np.hypot(e[0], e[1]) > m.gate_min_m or abs(e[2]) > np.radians(m.gate_min_deg)):
            return None
        cov = P @ res.covariance @ P + m.partial_weak_sigma**2 * np.outer(v, v)
        return g + e, 0.5 * (cov + cov.T), chi2

    def _local_search(self, pts: np.ndarray, g: np.ndarray, radius_m: float, radius_rad: float, step_m: float):
        """A correlative search around `g`, then a match from its best seeds: accepted when not
        degenerate and as good as usual (a robot that slid out of the matcher's basin is found; a
        kidnapped one, whose best local fit is much poorer than usual, is not)."""
        usual = self.usual_fitness()
        if usual is None:
            return None
        need = max(self.m.min_fitness, usual)
        seeds = correlative_search(self.field, pts, g, radius_m=radius_m, step_m=step_m, radius_rad=radius_rad,
                                   step_rad=np.radians(1.0 if radius_rad <= np.radians(10.0) else 2.0))
        best = None
        for seed in seeds:
            res = self.matcher.match(pts, seed)
            if not res.degenerate and res.fitness >= need and (best is None or res.fitness > best.fitness):
                best = res
        return best

    def _window(self, pred_cov: np.ndarray) -> tuple[float, float]:
        """The local search window: 3 sigma of the prediction, within match.local_search_min_* and match.local_search_*."""
        m = self.m
        sd = np.sqrt(np.clip(np.diag(pred_cov), 0.0, None))
        return (float(np.clip(3 * max(sd[0], sd[1]), m.local_search_min_m, m.local_search_m)),
                float(np.clip(3 * sd[2], np.radians(m.local_search_min_deg), np.radians(m.local_search_deg))))
