"""Map-based factor graph (`--method fg --map`): one frame step of named parts.

    tracker     (graph/tracker.py)     predict, match, gate, factor, smoother: what the scan showed
    hypotheses  (graph/hypotheses.py)  candidate poses, each scored by one scan likelihood
    supervisor  (graph/supervisor.py)  mode + transition table: which pose to follow, and the status
    backend     (graph/backends.py)    online (each pose at once) or batch (one solve at the end)

While the pose is in doubt (a global start, a loss, a relocalisation, a fit that dropped) the
candidate sources propose poses to the hypothesis set: the particle filter's clusters
(graph/init.py), a whole-map scan search, and the poses held before. The graph follows the one
that leads every other by the supervisor's rule."""

from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np

from fgloc.estimators.base import Estimate, Estimator, OdometryBuffer
from fgloc.estimators.graph.candidate_sources import CandidateSources
from fgloc.estimators.graph.backends import make_backend, make_smoother  # noqa: F401  (make_smoother: re-exported for mapless)
from fgloc.estimators.graph.config import GraphConfig
from fgloc.estimators.graph.dead_reckoning import DeadReckoning
from fgloc.estimators.graph.factors import cov3_world, cov6_from_pose2
from fgloc.estimators.graph.gate_doubt import fits_beyond_gate
from fgloc.estimators.graph.hypotheses import FitLevel, HypothesisSet, carried
from fgloc.estimators.graph.init import GlobalInitializer
from fgloc.estimators.graph.lidar_odom import LidarOdometry
from fgloc.estimators.graph.lost_carry import CarriedPose, carried_evidence
from fgloc.estimators.graph.odom_scale import OdomScale
from fgloc.estimators.graph.partial_map import held_pose_score
from fgloc.estimators.graph.scanlog import ScanLog
from fgloc.estimators.graph.search_schedule import SearchSchedule
from fgloc.estimators.graph.supervisor import Action, Event, Evidence, Mode, Rules, State, status, step
from fgloc.estimators.graph.time_offset import TimeOffset
from fgloc.estimators.graph.tracker import MIN_POINTS, Tracker
from fgloc.match import make_matcher, scan_points_in_base
from fgloc.match.search import GlobalSearch, aligned, scan_log_likelihood, shared_field
from fgloc.types import ImuRecord, OdomRecord, Record, ScanRecord, matrix_from_planar, planar_from_matrix

__all__ = ["MapGraph"]

log = logging.getLogger(__name__)

HANDOVER_COV = np.diag(np.array([0.1, 0.1, np.radians(3.0)]) ** 2)  # prior of a pose the graph is started at by a candidate


class MapGraph(CandidateSources, Estimator):
    """Map-based factor graph behind the streaming API (module docstring). `initial_pose`
    (x, y, yaw) starts the graph there; `global_start` (or no initial pose) searches the map."""

    name = "fg"

    def __init__(self, grid, extrinsics: dict, cfg: GraphConfig, *, initial_pose=None, mode: str, global_start: bool = False,
                 imu=None, calibration=None) -> None:
        self.cfg, self.mode, self.grid, self.extrinsics = cfg, mode, grid, extrinsics
        self.imu = imu  # graph/imu_link.py ImuLink (None: no IMU, or graph.use_imu off)
        m, r = cfg.match, cfg.recovery
        self.field = shared_field(grid)
        self.matcher = make_matcher(m.backend, grid, max_distance_m=m.max_distance_m, huber_m=m.huber_m,
                                    covariance_scale=m.covariance_scale, min_eigenvalue=m.min_eigenvalue,
                                    **({"iterations": m.iterations, "beam_correlation": m.beam_correlation, "sandwich": m.sandwich, "huber_curvature": m.huber_curvature,
                                        "redescend": (m.redescend_m, m.redescend_per_m), "redescend_min_share": m.redescend_min_share,
                                        "floor_sigma": (m.floor_sigma_m, m.floor_sigma_rad), "field": self.field} if m.backend == "field" else {}))
        self.rules = Rules(lost_after=r.lost_after, ratio=r.ratio, confirm_s=r.confirm_s, degenerate_after=m.degenerate_degraded_after)
        self.backend = make_backend(mode)
        lidar = LidarOdometry(cfg.lidar_odom, m, resolution_m=grid.resolution) if cfg.lidar_odom.enabled else None
        self.tracker = Tracker(self.matcher, self.field, m, cfg.odom, smoother=cfg.smoother, lag_s=cfg.lag_s, backend=self.backend,
                               imu=imu, lidar_odom=lidar, odom_scale=OdomScale(cfg.odom_scale, cfg.odom),
                               keyframe_every=cfg.keyframe_every if mode == "online" else 1)
        self.hyps = HypothesisSet(r.hypotheses)
        self.fit = FitLevel(m.local_fitness_ratio)
        # a pose "fits at all" when at least min_fitness of its returns hit a wall
        self._floor = m.min_fitness * math.log(1 - r.p_rand) + (1 - m.min_fitness) * math.log(r.p_rand)
        self._odom = OdometryBuffer()
        # the scans' lag behind the odometry and the gyro, estimated from the matches and applied (None: off)
        self.lag = TimeOffset(cfg.time_offset, cfg.odom, self._odom, calibration=calibration) if cfg.time_offset.enabled else None
        self._odom_stamp: int | None = None  # the latest odometry stamp
        self._pending: list[ScanRecord] = []
        self._filter: GlobalInitializer | None = None
        self._search: GlobalSearch | None = None
        self.schedule = SearchSchedule(r.search_s)  # when the whole map is searched (graph/search_schedule.py)
        self._last_stamp: int | None = None
        self._continuous = False  # the tracked pose matched every scan since its doubt arose, with no gap (supervisor.Evidence)
        self._gap: float | None = None  # length (s) of a gap in the scans the pose was tracked across, until the next scan
        self._doubt = ""  # why the pose is in doubt (AMBIGUOUS)
        self._seen_doubt = ""  # ... as this scan showed it
        self._why = ""  # why the last match failed
        self._dead: tuple[np.ndarray, np.ndarray] | None = None  # (pose, odometry) when the pose was lost
        self._last_cov: np.ndarray | None = None  # the tracker's last marginal covariance (body frame)
        self.dead = DeadReckoning(cfg.odom, p_moved=r.p_moved, match_cov=HANDOVER_COV)  # the prior of candidates after a loss
        self.hyps.prior = self.dead.log_prior
        # with lidar odometry on, a lost pose is still carried on and stays the pose to beat (graph/lost_carry.py)
        self.carry = CarriedPose(cfg.odom, lidar, self.matcher, self.tracker, match_cov=HANDOVER_COV) if lidar is not None else None
        self._unseen = False  # a gap in the scans since the pose was last settled: the robot may have been moved unseen
        self._evidence_odom: np.ndarray | None = None  # odometry at the last scan that counted as new evidence
        self.stats = {"relocalisations": 0, "switches": 0, "rearms": 0, "searches": 0}
        self.scanlog = ScanLog()  # per-scan outcomes: diagnostics()
        self.converged_stamps_ns = self.scanlog.converged_stamps_ns  # stamps at which the graph was started at a candidate
        if global_start or initial_pose is None:
            self.state = State(Mode.GLOBAL)
            self._spread()
        else:
            self.state = State(Mode.TRACKING)
            self.tracker.start(np.asarray(initial_pose, float), np.diag(np.asarray(cfg.initial_sigma, dtype=float) ** 2))

    # -- streaming -------------------------------------------------------------------------
    def uses(self, record: Record) -> bool:
        return isinstance(record, (OdomRecord, ScanRecord)) or (self.imu is not None and isinstance(record, ImuRecord))

    def feed(self, record: Record) -> list[Estimate]:
        if isinstance(record, ScanRecord):
            self._pending.append(record)
        elif isinstance(record, OdomRecord):
            self._odom.add(record.stamp_ns, record.position, record.orientation)
            self._odom_stamp = record.stamp_ns
        elif isinstance(record, ImuRecord) and self.imu is not None:
            self.imu.add(record)
            if self.lag is not None:
                self.lag.add_gyro(record.stamp_ns, float(self.imu.Rz @ np.asarray(record.angular_velocity, dtype=float)))
        out: list[Estimate] = []
        while self._pending and self._odom.covers(self._pending[0].stamp_ns - self._odom_lag_ns()) and (
                self.imu is None or self.imu.covers(self._pending[0].stamp_ns, self._odom_stamp)):
            out.extend(self._process(self._pending.pop(0)))
        return out

    def finish(self) -> list[Estimate]:
        out: list[Estimate] = []
        if len(self._odom):
            while self._pending:
                out.extend(self._process(self._pending.pop(0)))
        return out + self.backend.finish()

    # -- one scan ----------------------------------------------------------------------------
    def _process(self, scan: ScanRecord) -> list[Estimate]:
        r = self.cfg.recovery
        odom_T = self._odom.pose_at(scan.stamp_ns - self._odom_lag_ns())  # the odometry at the moment the scan was taken
        if self.imu is not None and self.lag is not None:
            self.imu.time_offset_ns = self.lag.imu_lag_ns()
        ext = self.extrinsics.get(scan.frame_id, np.eye(4)) if scan.frame_id else np.eye(4)
        pts = scan_points_in_base(scan, ext, max_points=self.cfg.match.max_points)  # n x 2
        origin = ext[:2, 3]
        self.tracker.range_limit = (origin, float(scan.range_max), self.cfg.match.range_max_margin) if self.cfg.match.range_max_margin > 0 else None
        gap_s = 0.0 if self._last_stamp is None else (scan.stamp_ns - self._last_stamp) * 1e-9
        self._last_stamp = scan.stamp_ns
        if gap_s > r.gap_s > 0 and self.state.mode is Mode.TRACKING:
            self._gap = gap_s
        if gap_s > r.gap_s > 0:  # the robot may have been moved unseen: the odometry no longer says where it is
            self.dead.stop()
            self.schedule.evidence_lost()
            self.schedule.recent.clear()  # where the poses refined before it lie now, the odometry does not say
            self._unseen = True
            self.tracker.gap()  # ... and the scans before the gap are no reference
            # a pose carried since a loss goes on (its submap restarts from it): a gap does not move
            # a candidate closer, and a robot moved unseen still shows as a carried pose the map
            # contradicts, which a candidate overtakes by the ratio after the hold
        mode = self.state.mode
        self.hyps.propagate(odom_T)
        self.dead.step(odom_T)
        if mode is Mode.LOST and self.carry is not None and self.carry.active:
            self.carry.step(pts, odom_T)
            self.hyps.track(self.carry.pose, odom_T)  # the pose to beat, scored as the held one
        outcome = None
        if mode.tracking:  # 1. the tracker: what the scan shows at the followed pose
            outcome = self.tracker.step(pts, odom_T, scan.stamp_ns, confirmed=mode is Mode.TRACKING)
            self.hyps.track(outcome.pose, odom_T)
            self._last_cov = outcome.covariance
            self._why = outcome.why or self._why
            self._record(scan.stamp_ns, outcome.match_pose, outcome.accepted, outcome.reason, outcome.fitness, outcome.chi2)
        if self.lag is not None:
            self.lag.track(scan.stamp_ns, mode is Mode.TRACKING and self._gap is None, outcome, self.imu)
        score = lambda pose: scan_log_likelihood(self.field, pts, origin, pose, sigma_m=r.sigma_m, p_rand=r.p_rand, p_through=r.p_through)  # noqa: E731
        if self.tracker.lidar is not None:  # the map may end where the robot drives (graph/partial_map.py)
            score = held_pose_score(score, self.field, pts, origin, lambda: self.hyps.tracked,
                                    sigma_m=r.sigma_m, p_rand=r.p_rand, p_through=r.p_through)
        # with lidar odometry off, a match rejected by the gate is a failed match and the loss
        # path (local search, lost, the map searched) already moves a drifted pose back
        beyond = fits_beyond_gate(outcome, score, self._floor) if self.tracker.lidar is not None and len(pts) >= MIN_POINTS else ""
        doubt = self._doubt_of(outcome, beyond)
        if len(pts) >= MIN_POINTS:
            if mode.searching or doubt:  # 2. the candidate sources propose poses
                self._propose(scan, pts, origin, ext, odom_T)
            if beyond:  # the map match beyond the gate is a candidate of its own
                self.hyps.propose(outcome.match_pose, odom_T)
            alone = self.hyps.tracked if (mode is Mode.TRACKING and not doubt and len(self.hyps) == 1) else None
            if alone is not None:  # confident, with nothing to compare it with: a ratio needs two poses scored on one scan
                alone.scores.clear()
                alone.evidence.clear()
            else:
                self.hyps.observe(score, lambda pose: self._follow(pts, pose), self._new_evidence(pts, origin, odom_T))  # 3. every candidate scored
                self.hyps.prune()
        ev = self._evidence(scan.stamp_ns, outcome, doubt)  # 4. the supervisor decides
        decision = step(self.state, ev, self.rules)
        est_pose = self._act(decision, scan.stamp_ns, odom_T)
        self.state = decision.state
        st, why = status(self.state, ev, self.rules)
        # 5. the pose put out
        if outcome is not None and est_pose is None and decision.action is not Action.LOSE:
            p, cov, key = outcome.pose, cov6_from_pose2(_pose2(outcome.pose), outcome.covariance), outcome.key
        else:
            p, cov3, key = self._untracked_pose(est_pose, odom_T)
            cov = cov6_from_pose2(_pose2(np.zeros(3)), cov3)  # cov3 is in the map frame already
            if outcome is None:
                self._record(scan.stamp_ns, p, False, "search", float("nan"))
        if self.lag is not None:
            self.scanlog.record_lag(self.lag.calib_lag_s + self.lag.odom.mean, self.lag.imu.mean if self.imu is not None else float("nan"))
        stamp = scan.stamp_ns if self.lag is None else self.lag.output_stamp_ns(scan.stamp_ns)
        return self.backend.put(Estimate(stamp, matrix_from_planar(*p), cov, status=st, reason=why), key)

    def _doubt_of(self, outcome, beyond: str = "") -> str:
        """Why the tracked pose is in doubt after this scan's match ("" if not): the scans stopped
        for longer than recovery.gap_s (the robot may have been moved meanwhile, and a match
        that is degenerate along the move, an aisle, cannot show it), a map match beyond the
        gate fits better than the pose (`beyond`, graph/gate_doubt.py), or the recent matches
        fit worse than usual."""
        # a scan carried by lidar odometry (the local submap registers it consistently with the
        # wheel odometry) keeps the pose continuous as a map match does: two sensors observed
        # the motion, so the robot was not carried off. Not so when a map match elsewhere fits
        # better (`beyond`): then the pose itself may have drifted
        held = outcome is not None and (outcome.accepted or outcome.offmap_m is not None or outcome.carried) and not beyond
        if not held:
            self.schedule.evidence_lost()
        if self.state.mode is Mode.TRACKING:
            self._continuous = held  # until a gap raises the doubt or a match fails after it
        elif not held:
            self._continuous = False
        if self.state.mode is not Mode.TRACKING or outcome is None:
            return ""
        if outcome.reason == "ok":
            self.fit.add(outcome.fitness)
        doubt = ""
        if self._gap is not None:
            doubt, self._gap = f"no scan for {self._gap:.1f} s", None
            self._continuous = False
        if not doubt and beyond:
            doubt = beyond
        if not doubt and self.fit.dropped:
            doubt = f"scan matches fit worse than usual ({self.fit.recent_median:.2f} against {self.fit.usual:.2f})"
        return doubt

    def _new_evidence(self, pts: np.ndarray, origin: np.ndarray, odom_T: np.ndarray) -> bool:
        """Whether this scan counts as new evidence for the likelihood ratios: its returns land at
        least 2 recovery.sigma_m (the likelihood's width) from where the same returns landed at
        the last counted scan, by the odometry since (a bound: translation + rotation x the mean
        range). Scans from one spot see the same walls and the same unmapped objects: their
        errors are one, and counting each would make a lookalike pose decisive by standing still."""
        if self._evidence_odom is not None:
            d = np.linalg.inv(self._evidence_odom) @ odom_T
            turn = abs(math.atan2(d[1, 0], d[0, 0]))
            moved = math.hypot(d[0, 3], d[1, 3]) + turn * float(np.mean(np.linalg.norm(pts - origin, axis=1)))
            if moved < 2.0 * self.cfg.recovery.sigma_m:
                return False
        self._evidence_odom = odom_T
        return True

    def _evidence(self, stamp_ns: int, outcome, doubt: str) -> Evidence:
        if self.state.mode is not Mode.TRACKING:
            doubt = self._doubt
        self._seen_doubt = doubt
        leader, lead = self.hyps.leader()
        tracked = self.hyps.tracked
        rival_m = beaten_by = None
        if tracked is not None:
            beaten_by = max((self.hyps.ratio(o, tracked) for o in self.hyps.items if o is not tracked and o.scores), default=-math.inf)
            rivals = self.hyps.rivals(tracked, self.rules.ratio)
            if rivals:
                best = max(rivals, key=lambda h: h.mean())
                rival_m = float(np.hypot(*(best.pose[:2] - tracked.pose[:2])))
        ev = Evidence(stamp_ns * 1e-9, failures=0 if outcome is None else outcome.failures, why=self._why,
                        offmap_m=None if outcome is None else outcome.offmap_m, carried=bool(outcome is not None and outcome.carried),
                        degenerate_run=0 if outcome is None else outcome.degenerate_run, doubt=doubt,
                        leader=None if leader is None else leader.id, lead=lead, leader_tracked=bool(leader is not None and leader.tracked),
                        leader_fits=bool(leader is not None and leader.mean() >= self._floor), rival_m=rival_m,
                        leader_expected=bool(leader is not None and self.dead.expected(leader.pose)),
                        continuous=self._continuous, beaten_by=beaten_by)
        return dataclasses.replace(ev, **carried_evidence(self.carry, self.state.mode is Mode.LOST, leader, self.rules.confirm_s))

    def _act(self, decision, stamp_ns: int, odom_T: np.ndarray) -> np.ndarray | None:
        """Carry out the decision; the pose to put out for this scan when it is not the tracker's."""
        leader = self.hyps.get(decision.state.leader) if decision.state.leader is not None else self.hyps.leader()[0]
        if decision.action in (Action.START, Action.SWITCH) and leader is not None:
            log.info("fg: %s at (%.2f, %.2f, %.2f)", "relocalised" if decision.action is Action.START else "switched",
                     *leader.pose)
            back = self.carry is not None and self.carry.active and leader.tracked  # the carried pose came back onto the map
            if back:  # its lidar submap goes on from it
                self.tracker.start(self.carry.pose, self.carry.cov_body(), odom_T, keep_submap=True)
            else:
                self.tracker.start(leader.pose, HANDOVER_COV, odom_T)
            if self.carry is not None:
                self.carry.stop()
            if self.lag is not None:
                self.lag.reset()
            self.hyps.retrack(leader.id)
            self.fit.reset()
            self._doubt = ""
            self.converged_stamps_ns.append(stamp_ns)
            self.stats["relocalisations" if decision.action is Action.START else "switches"] += 1
            return leader.pose if decision.action is Action.START else None
        if decision.action is Action.LOSE:
            log.info("fg: %d consecutive scan matches failed (%s): searching the map", self.tracker.failures, self._why)
            self._dead = (self.tracker.pose, odom_T)
            if self.tracker.pose is not None and self._last_cov is not None and not self._unseen:  # candidates near it get the odometry's prior
                self.dead.start(self.tracker.pose, cov3_world(_pose2(self.tracker.pose), self._last_cov), odom_T)
            self.tracker.stop()
            if self.carry is not None and self.tracker.pose is not None and self._last_cov is not None:
                self.carry.start(self.tracker.pose, cov3_world(_pose2(self.tracker.pose), self._last_cov), odom_T)  # stays tracked
            else:
                self.hyps.untrack()
            self._spread()
            self.stats["rearms"] += 1
        elif decision.event is Event.DOUBT:
            self._doubt = self._seen_doubt
            self.schedule.restart()
        elif decision.event is Event.SETTLED:
            self.dead.stop()
            self._unseen = False
            self.hyps.clear(keep_tracked=True)
            self.fit.reset()
            self._doubt = ""
            self._filter = None
            self.schedule.restart()  # the next doubt searches at once
        return None

    # -- candidate sources -----------------------------------------------------------------------
    def _follow(self, pts: np.ndarray, pose: np.ndarray) -> np.ndarray | None:
        """A candidate's pose this scan: its scan match, if that fits (else None: it is carried by odometry)."""
        found, fitness = aligned(self.matcher, pts, pose)
        return found if fitness >= self.cfg.match.min_fitness else None

    def _untracked_pose(self, pose: np.ndarray | None, odom_T: np.ndarray):
        """(pose, 3 x 3 covariance, graph key None) put out while no graph runs: the candidate the
        graph starts at, else the pose held before the loss carried on by odometry (replaced by
        the candidate that fits and leads every other when that lies within recovery.local_m of
        it), else (no pose held before) that leading candidate, else the filter's heaviest
        cluster; with the filter's covariance."""
        if pose is not None:
            return pose, HANDOVER_COV, None
        if self.carry is not None and self.carry.active:  # the carried pose (graph/lost_carry.py)
            return self.carry.pose.copy(), self.carry.cov.copy(), None
        mean, cov = self._filter.estimate(planar_from_matrix(odom_T)) if self._filter is not None else (None, np.eye(3) * 100.0)
        if self._dead is not None and self._dead[0] is not None:
            dead = carried(self._dead[0], self._dead[1], odom_T)
            leader = self.hyps.get(self.state.leader)
            if leader is not None and np.hypot(*(leader.pose[:2] - dead[:2])) <= self.cfg.recovery.local_m:
                return leader.pose, cov, None  # the candidate leading near it (status lost: not yet taken)
            return dead, cov, None
        leader = self.hyps.get(self.state.leader)  # scan-matched: a better guess than a cluster's mean
        return (leader.pose if leader is not None else mean if mean is not None else np.zeros(3)), cov, None

    # -- time offset ----------------------------------------------------------------------------
    def _odom_lag_ns(self) -> int:
        return 0 if self.lag is None else self.lag.odom_lag_ns()

    # -- diagnostics ----------------------------------------------------------------------------
    def _record(self, stamp: int, pose, accepted: bool, reason: str, fitness: float, chi2: float = float("nan")) -> None:
        self.scanlog.record(stamp, pose, accepted, reason, fitness, chi2, self.state.mode.value)

    def diagnostics(self) -> dict:
        """The scan matches along the path, one entry per scan (graph/scanlog.py lists the keys)."""
        return self.scanlog.arrays(lags=self.lag is not None)

    def config_in_effect(self) -> dict:
        stats = {**self.tracker.stats, **self.stats, **(self.tracker.lidar.stats if self.tracker.lidar is not None else {}),
                 **(self.carry.stats if self.carry is not None else {})}
        return {"method": "fg", "mode": self.mode, "map": True, "imu": None if self.imu is None else self.imu.summary(),
                "time_offset": None if self.lag is None else self.lag.summary(),
                "graph": self.cfg.model_dump(mode="json"), "stats": stats, "odom_scale": self.tracker.scale.summary()}


def _pose2(p):
    import gtsam

    return gtsam.Pose2(*map(float, p))
