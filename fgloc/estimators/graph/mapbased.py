"""Map-based factor graph: Pose2 keyframes at scan stamps, odometry between-factors, and
scan-to-map pose factors (registration outside the graph, entered as a robust Pose2 prior with
the registration covariance). Online: a fixed-lag smoother, only new factors / values per update,
each pose emitted with its marginal covariance as its scan is processed. Batch: the whole run,
Levenberg-Marquardt, covariances from gtsam.Marginals.

With `--global` (or no initial pose) a particle filter (fgloc.estimators.graph.init) runs
first and hands its pose and covariance to the graph once it is unimodal, tight and confirmed
by a scan-to-map match; it is re-armed when matches keep failing on fitness (kidnapping)."""

from __future__ import annotations

import dataclasses
import logging
from collections import deque

import gtsam
import numpy as np

from fgloc.estimators.base import Estimate, Estimator, OdometryBuffer
from fgloc.estimators.graph.config import GraphConfig
from fgloc.estimators.graph.factors import (
    cov3_world, cov6_from_pose2, odom_between_pose2, odom_sigmas, pose2_from_matrix, pose_prior_pose2, scan_to_map_factor,
)
from fgloc.estimators.graph.init import GlobalInitializer, GlobalSearch, correlative_search
from fgloc.estimators.graph.keys import X
from fgloc.match import make_matcher, scan_points_in_base
from fgloc.types import OdomRecord, Record, ScanRecord, matrix_from_planar, planar_from_matrix, wrap_angle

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


_HANDOVER_COV = np.diag(np.array([0.1, 0.1, np.radians(3.0)]) ** 2)  # prior of a pose handed to the graph by a scan match


def _near(a, b, dist_m: float, yaw_deg: float) -> bool:
    """Poses (x, y, yaw) within dist_m and yaw_deg of each other."""
    return bool(np.hypot(a[0] - b[0], a[1] - b[1]) <= dist_m and abs(wrap_angle(a[2] - b[2])) <= np.radians(yaw_deg))


def _held(last: tuple | None, pose: np.ndarray, odom_T: np.ndarray, stamp_ns: int) -> tuple:
    """(pose, odometry, since): `since` is carried over from `last` when `pose` is last's pose
    carried on by the odometry (within 0.3 m / 5 deg), else it is `stamp_ns`."""
    since = stamp_ns
    if last is not None:
        p = gtsam.Pose2(*map(float, last[0])).compose(pose2_from_matrix(np.linalg.inv(last[1]) @ odom_T))
        if _near((p.x(), p.y(), p.theta()), pose, 0.3, 5.0):
            since = last[2]
    return (np.asarray(pose, float), odom_T, since)


class MapGraph(Estimator):
    """Map-based factor graph behind the streaming API (module docstring). `initial_pose`
    (x, y, yaw) starts the graph there; `global_start` (or no initial pose) starts the particle
    filter instead."""

    name = "fg"

    def __init__(self, grid, extrinsics: dict, cfg: GraphConfig, *, initial_pose=None, mode: str, global_start: bool = False) -> None:
        self.cfg = cfg
        self.mode = mode
        self.grid = grid
        m = cfg.match
        self.matcher = make_matcher(m.backend, grid, max_distance_m=m.max_distance_m, huber_m=m.huber_m,
                                    covariance_scale=m.covariance_scale, min_eigenvalue=m.min_eigenvalue,
                                    **({"iterations": m.iterations, "beam_correlation": m.beam_correlation, "sandwich": m.sandwich,
                                       "floor_sigma": (m.floor_sigma_m, m.floor_sigma_rad)} if m.backend == "field" else {}))
        self.extrinsics = extrinsics
        self.initial_pose = None if initial_pose is None else np.asarray(initial_pose, dtype=float)
        self._odom = OdometryBuffer()
        self._pending: deque[ScanRecord] = deque()
        self._k = -1
        self._last_odom: np.ndarray | None = None  # odom pose at the last keyframe, 4 x 4
        self._last_est: gtsam.Pose2 | None = None
        self._stamps: list[int] = []  # stamp of each key (batch)
        self.stats = {"matches": 0, "dropped_fitness": 0, "dropped_gate": 0, "dropped_degenerate": 0, "dropped_points": 0,
                      "partial": 0, "hypotheses": 0, "switches": 0, "respreads": 0, "local_recoveries": 0, "reacquisitions": 0, "initialisations": 0, "rearms": 0}
        self._dr: tuple[gtsam.Pose2, np.ndarray] | None = None  # (graph pose, odometry) at the last re-arm
        self._handover = ""  # how the graph was last started: "pf" (particle filter), "reacquire" or "watch" (_watch)
        self._last_cov: np.ndarray | None = None  # marginal covariance of the last key (body frame)
        self._why = ""  # why the last match failed
        self._why_reason = ""  # and on what: "fitness" or "gate"
        self._probation_why = ""  # why the probation goes on past probation_s
        self._last_stamp: int | None = None  # stamp of the last key
        self._last_odom_prev: np.ndarray | None = None  # odom pose at the key before the last one
        self._degenerate_run = 0  # consecutive degenerate matches (a featureless corridor)
        self._fast = False  # the robot turns faster than match.fast_rotation_rad_s at this scan
        self._recent_fitness: deque[float] = deque(maxlen=50)  # of the last accepted matches off probation
        self._accepted = 0  # matches appended to _recent_fitness so far
        self._beam_origin = np.zeros(2)  # of the current scan's beams in base_link (_scored)
        self._watch_fit: deque[float] = deque(maxlen=20)  # fitness (_scored) of the last own matches while the watch looks (_drop)
        self._drop_floor = 0  # _accepted when the last drop expired: the usual level is measured from there
        self._gap_s = 0.0  # a gap in the scans > init.gap_watch_s before this scan, until a match after it is accepted (_gap)
        self._gap_failed = False  # ... and whether a match failed since it
        self._drop_at: tuple | None = None  # (_accepted, their median fitness before, stamp, gap s or 0) when the recent matches began to fit worse than usual, or a gap in the scans ended (_drop, _gap)
        self._next_watch_ns = -1  # the next whole-map search of _watch
        self._local_field = None  # DistanceField of the local search (built at its first use)
        self._probation_until_ns = -1  # after a particle-filter hand-over: degraded until then
        self._probation_limit_ns = -1  # the probation ends by then whatever the matches say
        self._probation_fit: list[float] = []  # fitness of the matches accepted on probation
        self._key_status: list[tuple[str, str]] = []  # batch: (status, reason) of each key
        self._init: GlobalInitializer | None = None
        self._global: GlobalSearch | None = None  # the whole-map scan search (built at its first use)
        self._alts: list[dict] = []
        self._rearmed_on = ""  # what the failures that re-armed the filter were: "fitness" or "gate"
        self._initialising = False
        self._lost = 0  # consecutive matches rejected on fitness
        self._fit_ref: deque[float] = deque(maxlen=cfg.match.drop_window)  # fitness of the last accepted matches (a sudden drop)
        self._odom_scale = 1.0  # sigma scale of this scan's odometry step (an outlier against a good match)
        self._segment_prior: tuple[np.ndarray, np.ndarray] | None = None  # (x y yaw, 3 x 3) starting the next key
        self.converged_stamps_ns: list[int] = []  # particle-filter hand-overs
        self._held: list[Estimate] = []  # batch: the particle filter's estimates, merged at the end
        self._diag: dict[str, list] = {k: [] for k in ("stamp_ns", "x", "y", "yaw", "accepted", "reason", "fitness", "gate_chi2")}
        if global_start or self.initial_pose is None:
            self._arm()
        else:
            self._segment_prior = (self.initial_pose, np.diag(np.asarray(cfg.initial_sigma, dtype=float) ** 2))
        if mode != "online":
            self.graph = gtsam.NonlinearFactorGraph()
            self.values = gtsam.Values()

    def _filter(self) -> GlobalInitializer:
        """The particle filter (built at its first use: a re-arm, a global start, the watch)."""
        if self._init is None:
            self._init = GlobalInitializer(self.grid, self.cfg.init, np.random.default_rng(self.cfg.init.seed))
        return self._init

    def _whole_map(self) -> GlobalSearch:
        """The whole-map scan search (built at its first use) on the filter's distance field."""
        if self._global is None:
            c = self.cfg.init
            self._global = GlobalSearch(self._filter().field, step_m=c.global_search_step_m, yaw_step_rad=np.radians(c.global_search_yaw_deg),
                                        max_positions=c.global_search_max_positions)
        return self._global

    def _arm(self) -> None:
        if self._init is None:
            self._filter()
        else:
            self._init.reset()
        self._initialising = True
        self._hypothesis = None  # (pose, odometry, stamp it first won) of the hypothesis that won the last check
        self._reacquired = None  # the same for the reacquisition
        self._poor_since = None  # since when no hypothesis fits (_respread)
        self._alts: list[dict] = []  # other poses that fit well since the re-arm, tracked by matching (ambiguity)
        self._lost = 0
        self._gap_s = 0.0
        self._fit_ref.clear()
        self._next_global_ns = -1  # the next _global_hypotheses
        self._cluster_fit: tuple[int, float] | None = None  # (stamp, best fitness) of the last matches around the filter's clusters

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
            out.extend(self._held)
            out.sort(key=lambda e: e.stamp_ns)
        return out

    def _laser(self, scan: ScanRecord) -> np.ndarray:
        return self.extrinsics.get(scan.frame_id, np.eye(4)) if scan.frame_id else np.eye(4)

    def _record(self, stamp: int, pose, accepted: bool, reason: str, fitness: float, chi2: float = float("nan")) -> None:
        d = self._diag
        d["gate_chi2"].append(float(chi2))
        d["stamp_ns"].append(stamp)
        d["x"].append(float(pose[0]))
        d["y"].append(float(pose[1]))
        d["yaw"].append(float(pose[2]))
        d["accepted"].append(accepted)
        d["reason"].append(reason)
        d["fitness"].append(float(fitness))

    def _initialise(self, scan: ScanRecord, odom_T: np.ndarray) -> Estimate | None:
        """One particle-filter step; hand over to the graph once confident and confirmed."""
        odom = planar_from_matrix(odom_T)
        ext = self._laser(scan)
        updated = self._init.update(scan, odom, ext)
        mean, cov = self._init.estimate(odom)
        fitness = float("nan")
        res = self._reacquire(scan, odom_T, ext)
        # the same pose (carried by odometry) must be found for init.reacquire_hold_s: a
        # kidnapped robot's old room can fit one scan (office kidnap, varied seed 4: reacquired
        # 4.4 m off, found out 9 s later)
        self._reacquired = None if res is None else _held(self._reacquired, res.pose, odom_T, scan.stamp_ns)
        if res is not None and (scan.stamp_ns - self._reacquired[2]) * 1e-9 < self.cfg.init.reacquire_hold_s:
            res = None
        if res is not None and self._next_global_ns < 0 and self.cfg.init.rival_check:
            # no hand-over before one whole-map search has looked for rivals (office kidnap,
            # varied seed 36: reacquired on the first scan after the re-arm in a room 5 m from
            # the truth, 0.85 against the truth's 0.88, and kept there for 24 s)
            self._global_hypotheses(scan, odom_T, ext)
        if res is not None and self._rivalled(res):
            res = None
        if res is not None:
            self._initialising = False
            self.stats["reacquisitions"] += 1
            self._handover = "reacquire"
            self._start_probation(scan.stamp_ns)
            self._segment_prior = (res.pose, _HANDOVER_COV)
            return None  # the graph takes this scan
        res = self._hypotheses(scan, odom_T, ext) if updated else None
        if updated and res is None:
            self._global_hypotheses(scan, odom_T, ext)
        if res is not None:
            self._initialising = False
            self.stats["initialisations"] += 1
            self.stats["hypotheses"] += 1
            self._handover = "pf"
            self.converged_stamps_ns.append(scan.stamp_ns)
            self._start_probation(scan.stamp_ns)
            self._segment_prior = (res.pose, _HANDOVER_COV)
            return None  # the graph takes this scan
        if self._init.confident:
            pts = scan_points_in_base(scan, ext, max_points=self.cfg.match.max_points)
            res = self._confirm(pts, mean) if len(pts) >= 20 else None
            if res is not None:
                fitness = res.fitness
                if res.fitness >= self.cfg.init.confirm_fitness and not self._rivalled(res):
                    self._initialising = False
                    self.stats["initialisations"] += 1
                    self._handover = "pf"
                    self.converged_stamps_ns.append(scan.stamp_ns)
                    self._start_probation(scan.stamp_ns)
                    self._segment_prior = (res.pose, cov)
                    return None  # the graph takes this scan
        self._record(scan.stamp_ns, mean, False, "init", fitness)
        why = "particle filter converged, waiting for a confirming scan match" if self._init.confident else "particle filter not converged"
        # the pose put out: the filter's mean once it converged; before, after a re-arm, the last
        # graph pose dead-reckoned (the mean of a filter spread over the map is its middle: 30 %
        # of the beams blocked, a re-arm on fitness 0.48 with the pose right put out poses 6 m off)
        pose = mean
        if not self._init.confident:
            dr = self._dead_reckoned(odom_T)
            pose = mean if dr is None else dr
        est = Estimate(scan.stamp_ns, matrix_from_planar(*pose), cov6_from_pose2(gtsam.Pose2(), cov),
                       status="lost", reason=f"global localization: {why}")
        if self.mode == "batch":
            self._held.append(est)
            return None
        return est

    def _rivalled(self, res) -> bool:
        """A tracked alternative > 0.5 m / 10 deg from the match `res` has fitted within
        init.hypothesis_margin of it over its last 5 matches: no hand-over there yet (office
        kidnap, varied seed 11: the reacquisition took a room 5 m from the truth, 0.84 against
        the truth's 0.85, while the whole-map search tracked both)."""
        if not self.cfg.init.rival_check:
            return False
        margin = self.cfg.init.hypothesis_margin
        for alt in self._alts:
            fits = list(alt["fits"])[-5:]
            if len(fits) < 5:  # a young one: its fitness when it was found counts too
                fits = [alt["found"]] + fits
            if not _near(alt["pose"], res.pose, 0.5, 10.0) and float(np.median(fits)) >= res.fitness - margin:
                return True
        return False

    def _hypotheses(self, scan: ScanRecord, odom_T: np.ndarray, ext: np.ndarray, hand_over: bool = True):
        """Before the particle filter is confident, after a re-arm: the best match seeded
        around each of its heaviest clusters (init.hypotheses clusters holding at least 2 % of
        the weight each; correlative search +-init.hypothesis_search_m). The best is handed
        over when it fits init.hypothesis_fitness_ratio x the median before the loss, no other
        hypothesis comes within init.hypothesis_margin of it, its cluster holds at least
        init.hypothesis_min_weight of the weight with a position std below
        init.hypothesis_max_std_m, and the same pose (carried by odometry) has won every filter
        update for init.hypothesis_hold_s. A scan match tells the clusters apart far sooner
        than the filter's own likelihood (office kidnap seed 9: the right cluster, 0.6 m off
        the truth, matched at 0.92 1.6 s after the set-down, the others at most 0.78; the
        filter then converged on a room 7 m away). None while that does not hold, and with no
        fitness from before the loss (the global start waits for the filter). With hand_over
        False (on probation, the filter still running) it only notes the alternatives."""
        c = self.cfg.init
        median = self._median_fitness()
        last, self._hypothesis = self._hypothesis, None
        if c.hypotheses <= 0 or median is None or self._init.updates < c.min_updates:
            return None
        clusters = self._init.clusters(c.hypotheses, 0.02)
        pts = scan_points_in_base(scan, ext, max_points=self.cfg.match.max_points)
        if not clusters or len(pts) < 20:
            return None
        found = self._cluster_matches(pts, clusters)
        self._cluster_fit = (scan.stamp_ns, max((r.fitness for r, _, _ in found), default=0.0))
        if not found:
            return None
        best, weight, sd = max(found, key=lambda f: f[0].fitness)
        # every pose that fits about as well as the best (or as before the loss) is tracked from
        # here on, whichever the filter hands over (office kidnap, varied seed 3: the truth fitted
        # 0.84 in a cluster of weight 0.09; the filter converged on the other, fitting 0.80)
        bar = max(c.confirm_fitness, min(c.hypothesis_fitness_ratio * median, best.fitness - c.hypothesis_margin))
        self._note_alternatives([r for r, _, _ in found if r.fitness >= bar], odom_T)
        # the filter only feeds the alternatives; it hands over itself after a tracking failure
        # (fr079: hypotheses handed over to twin offices 20 m away after gate failures, 0.30 -> 1.1 m)
        if not hand_over or not c.hypothesis_handover or (c.hypothesis_after_fitness_only and self._rearmed_on != "fitness"):
            return None
        self._respread(best.fitness, scan.stamp_ns)
        if best.fitness < max(c.confirm_fitness, c.hypothesis_fitness_ratio * median) or weight < c.hypothesis_min_weight or sd > c.hypothesis_max_std_m:
            return None
        for r, _, _ in found:
            if not _near(r.pose, best.pose, 0.5, 10.0) and r.fitness > best.fitness - c.hypothesis_margin:
                return None
        self._hypothesis = _held(last, best.pose, odom_T, scan.stamp_ns)
        return best if (scan.stamp_ns - self._hypothesis[2]) * 1e-9 >= c.hypothesis_hold_s else None

    def _cluster_matches(self, pts: np.ndarray, clusters: list) -> list:
        """(match, weight, std) of the best match around each cluster (mean, weight, std) that
        has one (correlative search +-init.hypothesis_search_m)."""
        found = ((self._confirm(pts, mean, self.cfg.init.hypothesis_search_m, 0.15), w, sd) for mean, w, sd in clusters)
        return [(r, w, sd) for r, w, sd in found if r is not None]

    def _global_hypotheses(self, scan: ScanRecord, odom_T: np.ndarray, ext: np.ndarray) -> None:
        """Until the filter is confident, every init.global_search_s: the best poses of a
        coarse scan search over the whole map (GlobalSearch), each refined by a match; those
        fitting as well as a hypothesis must are tracked as alternatives, and those fitting
        init.hypothesis_margin better than every cluster of the filter get init.inject_share
        of its particles. The filter's own samples can miss the truth: office kidnap,
        varied seed 16, the truth fitted 0.94 and the filter's clusters there faced the other
        way (0.84) and died out; apartment seed 6, the truth fitted 0.88 with no cluster near
        it and the filter converged on a room fitting 0.76."""
        c = self.cfg.init
        if c.global_search_s <= 0 or c.global_search_top <= 0 or scan.stamp_ns < self._next_global_ns or self._init.confident:
            return
        self._next_global_ns = scan.stamp_ns + int(c.global_search_s * 1e9)
        pts = scan_points_in_base(scan, ext, max_points=self.cfg.match.max_points)
        if len(pts) < 20:
            return
        search = self._whole_map()
        found = [r for r in (self._confirm(pts, seed, 2 * search.step_m, 0.1) for seed in search.search(pts, c.global_search_top))
                 if r is not None]
        if not found:
            return
        best = max(r.fitness for r in found)
        median = self._median_fitness()
        bar = best - c.hypothesis_margin if median is None else min(c.hypothesis_fitness_ratio * median, best - c.hypothesis_margin)
        keep = [r for r in found if r.fitness >= max(c.confirm_fitness, bar)]
        self._note_alternatives(keep, odom_T)
        # particles only for poses fitting clearly better than every cluster of the filter: one
        # that fits as well already has its cluster, and more particles there would only keep a
        # twin alive (office kidnap, varied seed 11: the truth 0.85, a room 5 m away 0.84)
        if self._cluster_fit is None or self._cluster_fit[0] != scan.stamp_ns:
            clusters = self._init.clusters(c.hypotheses, 0.02) if c.hypotheses > 0 else []
            self._cluster_fit = (scan.stamp_ns, max((r.fitness for r, _, _ in self._cluster_matches(pts, clusters)), default=0.0))
        for r in keep:
            if r.fitness > self._cluster_fit[1] + c.hypothesis_margin:
                self._init.inject(r.pose, max(20, int(c.inject_share * len(self._init.particles))))

    def _respread(self, fitness: float, stamp_ns: int) -> None:
        """The filter lost the truth (its clusters all fit worse than init.confirm_fitness for
        init.respread_s, after init.respread_updates updates): spread it over the map again
        (office kidnap, varied seed 16: the right cluster died out at 4 s, the rest fitted
        0.4-0.6 from 17 s on and the filter converged there)."""
        c = self.cfg.init
        if fitness >= c.confirm_fitness or c.respread_s <= 0 or self._init.updates < c.respread_updates:
            self._poor_since = None
            return
        if self._poor_since is None:
            self._poor_since = stamp_ns
        elif (stamp_ns - self._poor_since) * 1e-9 >= c.respread_s:
            log.info("fg: no cluster of the particle filter fits (best %.2f) for %.0f s: spreading it again", fitness, c.respread_s)
            self._init.reset()
            self.stats["respreads"] += 1
            self._poor_since = None

    def _note_alternatives(self, matches: list, odom_T: np.ndarray) -> None:
        """Add the poses of matches that fit well to the tracked alternatives (init.ambiguity_poses
        at most; one within 0.5 m / 10 deg of a tracked one replaces it)."""
        for res in matches:
            pose = np.asarray(res.pose, float)
            for alt in self._alts:
                if _near(alt["pose"], pose, 0.5, 10.0):
                    alt.update(pose=pose, odom=odom_T, found=float(res.fitness))
                    break
            else:
                self._alts.append({"pose": pose, "odom": odom_T, "fits": deque(maxlen=20), "misses": 0, "found": float(res.fitness)})
        if len(self._alts) > self.cfg.init.ambiguity_poses:  # keep the best fitting (new ones have no fits yet)
            self._alts.sort(key=lambda a: float(np.median(a["fits"])) if a["fits"] else 1.0, reverse=True)
            del self._alts[self.cfg.init.ambiguity_poses:]

    def _probe(self, scan: ScanRecord, odom_T: np.ndarray, current: np.ndarray) -> None:
        """On probation, every init.probe_s: a correlative search +-init.probe_m around the
        current pose; poses > 0.5 m away whose match fits at least as well as the probation's
        matches become tracked alternatives (_switch, _ambiguous). A wrong hand-over next to
        the right pose is found so (apartment kidnap, varied seed 3: 2.5 m off, fitting 0.7
        while the truth fitted 0.95)."""
        c = self.cfg.init
        if c.probe_m <= 0 or len(self._probation_fit) < 5 or scan.stamp_ns < self._next_probe_ns:
            return
        self._next_probe_ns = scan.stamp_ns + int(c.probe_s * 1e9)
        pts = scan_points_in_base(scan, self._laser(scan), max_points=self.cfg.match.max_points)
        if len(pts) < 20:
            return
        mine = float(np.median(self._probation_fit[-20:]))
        seeds = correlative_search(self._init.field, pts, current, radius_m=c.probe_m, step_m=0.2,
                                   radius_rad=np.radians(10.0), step_rad=np.radians(2.0), top=5)
        found = []
        for seed in seeds:
            if np.hypot(*(seed[:2] - current[:2])) <= 0.5:
                continue
            res = self._scored(pts, self.matcher.match(pts, seed))
            if not res.degenerate and res.fitness >= mine and np.hypot(*(res.pose[:2] - current[:2])) > 0.5:
                found.append(res)
        self._note_alternatives(found, odom_T)

    def _track_alternatives(self, scan: ScanRecord, odom_T: np.ndarray, current: np.ndarray | None) -> None:
        """Carry every tracked alternative by odometry and match it to this scan (it follows
        its match while that fits); drop it after five failed matches in a row, or once it is
        within 0.5 m / 10 deg of the `current` pose (the same hypothesis)."""
        if not self._alts:
            return
        pts = scan_points_in_base(scan, self._laser(scan), max_points=self.cfg.match.max_points)
        if len(pts) < 20:
            return
        keep = []
        for alt in self._alts:
            p = gtsam.Pose2(*map(float, alt["pose"])).compose(pose2_from_matrix(np.linalg.inv(alt["odom"]) @ odom_T))
            guess = np.array([p.x(), p.y(), p.theta()])
            res = self.matcher.match(pts, guess)
            ok = res.fitness >= self.cfg.match.min_fitness
            alt.update(pose=res.pose if ok else guess, odom=odom_T, misses=0 if ok else alt["misses"] + 1)
            alt["fits"].append(self._scored(pts, res).fitness)
            if alt["misses"] < 5 and not (current is not None and _near(alt["pose"], current, 0.5, 10.0)):
                keep.append(alt)
        self._alts = keep

    def _switch(self, scan: ScanRecord, current: np.ndarray, own: list[float]) -> bool:
        """On probation (or while _watch looks): a tracked alternative whose recent matches fit
        init.switch_margin (+ init.switch_margin_per_m per metre away) better than `own` (the
        current pose's recent fitness) takes over (the graph restarts there, on probation again;
        the pose left is tracked as an alternative in its turn). True if it did."""
        if len(own) < 10:
            return False
        c = self.cfg.init
        own = list(own)[-20:]
        mine = float(np.median(own))

        def lead(a: dict) -> float:  # how much better it fits than needed to take over (a far pose needs more)
            return float(np.median(a["fits"])) - mine - c.switch_margin - c.switch_margin_per_m * float(np.hypot(*(a["pose"][:2] - current[:2])))

        best = max((a for a in self._alts if len(a["fits"]) >= 10), key=lead, default=None)
        if best is None or lead(best) < 0:
            self._leader = None
            return False
        # the same alternative must lead for init.switch_hold_s (30 % of the beams blocked: the
        # fitness jumps from scan to scan and a pose found by the probe led for a moment)
        if self._leader is None or self._leader[0] is not best:
            self._leader = (best, scan.stamp_ns)
        if (scan.stamp_ns - self._leader[1]) * 1e-9 < c.switch_hold_s:
            return False
        self._leader = None
        log.info("fg: a pose %.1f m away fits better (%.2f against %.2f): the graph moves there",
                 np.hypot(*(best["pose"][:2] - current[:2])), float(np.median(best["fits"])), mine)
        self._alts = [a for a in self._alts if a is not best]
        self._alts.append({"pose": current, "odom": self._last_odom, "fits": deque(own, maxlen=20), "misses": 0, "found": mine})
        self.stats["switches"] += 1
        self._segment_prior = (best["pose"], _HANDOVER_COV)
        self._start_probation(scan.stamp_ns)
        self._probation_fit.extend(best["fits"])
        return True

    def _drop(self, stamp_ns: int) -> list[float] | None:
        """Off probation: the fitness of the matches (_watch_fit) since the recent ones began to
        fit worse than usual (the median of the last 10 below match.local_fitness_ratio x the
        median of the fits before them, of the last 50), None while they do not, and after
        init.watch_max_s of it (a part of the map that fits worse) unless a tracked pose
        elsewhere fits init.switch_margin better (_outdone). After a gap in the scans (_gap) the matches since the gap, until
        the first search found no pose elsewhere that fits as well (or none still does)."""
        c = self.cfg.init
        recent = list(self._recent_fitness)
        ratio = self.cfg.match.local_fitness_ratio
        if c.watch_s <= 0:
            self._drop_at = None
            return None
        if self._drop_at is None:
            n = min(len(recent), self._accepted - self._drop_floor)  # the fits since the last drop expired
            recent = recent[-n:] if n > 0 else []
            if len(recent) < 30 or float(np.median(recent[-10:])) >= ratio * float(np.median(recent)):
                return None
            self._drop_at = (self._accepted - 10, float(np.median(recent[:-10])), stamp_ns, 0.0)
            self._watch_fit = deque(recent[-10:], maxlen=20)
        start, before, since, gap = self._drop_at
        own = list(self._watch_fit)
        better = self._outdone()
        if (stamp_ns - since) * 1e-9 > c.watch_max_s and not better:
            # the new level is the usual one from here (a drop that never recovered to 0.9x the
            # old level kept the watch off for the rest of aces, from 50 s on)
            self._drop_at = None
            self._drop_floor = self._accepted
            return None
        if gap:
            if self._next_watch_ns > since and not self._alts:  # searched, and nothing elsewhere fits as well
                self._drop_at = None
                return None
        elif float(np.median(recent[-10:])) >= ratio * before and not better:
            self._drop_at = None
            return None
        return own

    def _watching(self, stamp_ns: int) -> bool:
        """The watch looks (_drop): since a drop or a gap, for init.watch_max_s or while a pose
        elsewhere fits clearly better (_outdone)."""
        return self._drop_at is not None and ((stamp_ns - self._drop_at[2]) * 1e-9 <= self.cfg.init.watch_max_s or self._outdone())

    def _outdone(self) -> bool:
        """A tracked pose elsewhere fits init.switch_margin better than the watch's own matches
        (a lead by noise does not keep the watch going past init.watch_max_s)."""
        own = list(self._watch_fit)
        return bool(own) and self._better_alternative(float(np.median(own)), -self.cfg.init.switch_margin) is not None

    def _better_alternative(self, mine: float, margin: float = 0.0) -> tuple[dict, float] | None:
        """(the tracked pose that fits best, its fitness) if its recent matches (or, found < 5
        scans ago, the match it was found with too) fit better than `mine` - margin; else None."""
        best = None
        for alt in self._alts:
            fits = list(alt["fits"]) if len(alt["fits"]) >= 5 else [alt["found"], *alt["fits"]]
            f = float(np.median(fits))
            if f > mine - margin and (best is None or f > best[1]):
                best = (alt, f)
        return best

    def _gap(self, stamp_ns: int, chi2: float) -> None:
        """Off probation, the first accepted match after a gap in the scans longer than
        init.gap_watch_s lies beyond the gate (`chi2`; it passed by fitting as well as usual), or
        matches failed before it: the robot may have been moved while nothing was recorded, so
        the watch starts at once, looking for poses elsewhere that fit as well (warehouse kidnap,
        varied seed 3: set down in the next aisle facing the other way, the old pose fitted 1.00
        for 5 s with status ok; intel: 26 of its 221 gaps > 1 s end beyond the gate)."""
        c, m = self.cfg.init, self.cfg.match
        if c.watch_s <= 0 or not self._gap_s or not (self._gap_failed or chi2 > m.gate_chi2 > 0):
            return
        recent = list(self._recent_fitness)
        self._drop_at = (self._accepted - 1, float(np.median(recent)), stamp_ns, self._gap_s)
        self._watch_fit = deque(recent[-1:], maxlen=20)
        self._next_watch_ns = -1
        self._alts, self._leader = [], None

    def _watch(self, scan: ScanRecord, odom_T: np.ndarray, current: np.ndarray) -> None:
        """Off probation, while the recent matches fit worse than usual (_drop): every
        init.watch_s a whole-map scan search; of its best 4 poses > 1 m / 20 deg away, those whose
        refined match fits init.switch_margin better than the recent matches are tracked, and one that keeps
        fitting better takes over as on probation (_switch). A kidnapping along a corridor can
        leave the old pose fitting well enough to pass every test (office kidnap, varied seed
        59: carried 3.7 m back along the corridor, the old pose went on fitting 0.80 against
        0.97 before, with status ok for 18 s). After a gap in the scans (_gap) the poses that
        fit within init.ambiguity_margin of the matches since are tracked."""
        own = self._drop(scan.stamp_ns)
        if own is None:
            if self._alts:
                self._alts = []
                self._leader = None
            return
        if self._alts and self._switch(scan, current, own):
            self._handover = "watch"  # no shadow filter on this probation: the filter was never armed
            # the fits of the pose left are not "usual" ones
            for _ in range(min(self._accepted - self._drop_at[0], len(self._recent_fitness))):
                self._recent_fitness.pop()
            self._drop_at = None
            return
        c = self.cfg.init
        if not own or scan.stamp_ns < self._next_watch_ns:
            return
        self._next_watch_ns = scan.stamp_ns + int(c.watch_s * 1e9)
        pts = scan_points_in_base(scan, self._laser(scan), max_points=self.cfg.match.max_points)
        if len(pts) < 20:
            return
        search = self._whole_map()
        mine = float(np.median(own[-20:]))
        need = mine - c.ambiguity_margin if self._drop_at[3] else mine + c.switch_margin
        # only poses away from the current one, the best 4, refined on a coarser grid than after
        # a re-arm: the watch runs while the pose is still tracked (aces fg-online: 10 searches;
        # 8 refines at 0.1 m took 0.43 s a search there, the lattice being 0.65 m apart)
        seeds = [p for p in search.search(pts, c.global_search_top) if not _near(p, current, 1.0, 20.0)][:4]
        found = [r for r in (self._confirm(pts, seed, 2 * search.step_m, 0.2) for seed in seeds)
                 if r is not None and r.fitness >= need and not _near(r.pose, current, 0.5, 10.0)]
        self._note_alternatives(found, odom_T)

    def _watch_status(self, stamp_ns: int) -> str:
        """Why the pose is doubtful off probation ("" if not): the recent matches fit worse than
        usual (_drop), and whether a tracked pose elsewhere fits better; after a gap in the
        scans, a tracked pose elsewhere that fits as well."""
        own = self._drop(stamp_ns)
        if not own or self._last_est is None:
            return ""
        mine = float(np.median(own[-20:]))
        gap = self._drop_at[3]
        why = f"no scan for {gap:.1f} s" if gap else f"scan matches fit worse than usual ({mine:.2f} against {self._drop_at[1]:.2f})"
        found = self._better_alternative(mine, self.cfg.init.ambiguity_margin if gap else 0.0)
        if found is None and self._next_watch_ns <= self._drop_at[2]:
            return f"{why}; the map is searched for other poses that fit"
        if found is None:  # searched, and no pose elsewhere fits better: a part of the map that fits worse
            return ""
        alt, theirs = found
        d = np.hypot(alt["pose"][0] - self._last_est.x(), alt["pose"][1] - self._last_est.y())
        return f"{why}; a pose {d:.1f} m away fits {'better' if theirs > mine else 'as well'} ({theirs:.2f} against {mine:.2f})"

    def _ambiguous(self) -> str:
        """Why the pose is ambiguous ("" if not): a tracked alternative whose recent matches
        fit within init.ambiguity_margin of the probation's (a symmetric building)."""
        if not self._probation_fit or self._last_est is None:
            return ""
        mine = float(np.median(self._probation_fit[-20:]))
        for alt in self._alts:
            if len(alt["fits"]) >= 10:
                theirs = float(np.median(alt["fits"]))
                if theirs >= mine - self.cfg.init.ambiguity_margin:
                    d = np.hypot(alt["pose"][0] - self._last_est.x(), alt["pose"][1] - self._last_est.y())
                    return f"ambiguous: a pose {d:.1f} m away fits as well ({theirs:.2f} against {mine:.2f})"
        return ""

    def _start_probation(self, stamp_ns: int) -> None:
        c = self.cfg.init
        self._probation_until_ns = stamp_ns + int(c.probation_s * 1e9)
        self._probation_limit_ns = stamp_ns + int(max(c.probation_max_s, c.probation_s) * 1e9)
        self._probation_fit: list[float] = []
        self._probation_why = ""  # why the probation goes on past probation_s
        self._next_probe_ns = -1  # the next _probe
        self._leader = None  # (alternative, since when) leading the switch test (_switch)

    def _probation_passed(self, stamp_ns: int) -> bool:
        """At the end of the probation: the matches since the hand-over must fit about as well
        as the confirmed ones before the loss (match.local_fitness_ratio x their median), else
        the probation goes on (a symmetric room fits the wrong pose, but worse), at most until
        init.probation_max_s after the hand-over."""
        usual = self._usual_fitness()
        if stamp_ns >= self._probation_limit_ns or usual is None or not self._probation_fit:
            return True
        return float(np.median(self._probation_fit[-20:])) >= usual

    def _confirm(self, pts: np.ndarray, mean: np.ndarray, radius_m: float | None = None, step_m: float = 0.1):
        """The best scan-to-map match (highest fitness, not degenerate, within radius_m, default
        confirm_distance_m, of the particle filter's mean), started from the mean and from the
        best poses of a correlative search around it: the cluster mean can sit a few decimetres
        off, outside the matcher's basin (max_distance_m)."""
        c = self.cfg.init
        radius = c.confirm_distance_m if radius_m is None else radius_m
        seeds = [mean] + correlative_search(self._init.field, pts, mean, radius_m=radius, step_m=step_m,
                                            radius_rad=np.radians(c.confirm_offset_deg), step_rad=np.radians(2.0))
        best = None
        for seed in seeds:
            res = self.matcher.match(pts, seed)
            if res.degenerate or np.hypot(*(res.pose[:2] - mean[:2])) > radius:
                continue
            if best is None or res.fitness > best.fitness:
                best = res
        return self._scored(pts, best)

    def _scored(self, pts: np.ndarray, res):
        """The match `res` of the scan points `pts` (base_link) with its fitness less
        init.see_through_weight x the share of the beams that pass through a mapped wall at its
        pose (DistanceField.see_through): the fitness at which poses are compared while the place
        is in doubt (hypotheses, alternatives, probation)."""
        w = self.cfg.init.see_through_weight
        if res is None or w <= 0 or not len(pts):
            return res
        c, s = np.cos(res.pose[2]), np.sin(res.pose[2])
        R = np.array([[c, -s], [s, c]])
        through = self._filter().field.see_through(R @ self._beam_origin + res.pose[:2], pts @ R.T + res.pose[:2])
        return dataclasses.replace(res, fitness=float(res.fitness - w * np.mean(through)))

    def _chi2(self, res, g: np.ndarray, pred_cov: np.ndarray) -> float:
        e = np.array([res.pose[0] - g[0], res.pose[1] - g[1], wrap_angle(res.pose[2] - g[2])])
        return float(e @ np.linalg.solve(pred_cov + res.covariance, e))

    def _usual_fitness(self) -> float | None:
        """match.local_fitness_ratio x the median fitness of the recent confirmed matches (None
        before there are 10 of them): what "fits as well as usual" means."""
        median = self._median_fitness()
        return None if median is None else self.cfg.match.local_fitness_ratio * median

    def _median_fitness(self) -> float | None:
        """The median fitness of the recent confirmed matches (None before there are 10)."""
        if len(self._recent_fitness) < 10:
            return None
        return float(np.median(self._recent_fitness))

    def _judge(self, res, g: np.ndarray, pred_cov: np.ndarray) -> tuple[tuple[str, str] | None, float]:
        """((reason, why) or None when the match may enter the graph, its gate chi2)."""
        m = self.cfg.match
        if res.fitness < m.min_fitness:
            return ("fitness", f"fitness {res.fitness:.2f} < {m.min_fitness:g}"), float("nan")
        if m.drop_ratio > 0 and len(self._fit_ref) >= 5:
            before = float(np.median(self._fit_ref))
            if res.fitness < m.drop_ratio * before:
                return ("fitness", f"fitness {res.fitness:.2f}, down from {before:.2f}"), float("nan")
        if res.degenerate:
            return ("degenerate", "degenerate match"), float("nan")
        chi2 = self._chi2(res, g, pred_cov)
        if m.gate_chi2 > 0 and chi2 > m.gate_chi2:
            dist, dyaw = np.hypot(res.pose[0] - g[0], res.pose[1] - g[1]), abs(wrap_angle(res.pose[2] - g[2]))
            if dist > m.gate_min_m or dyaw > np.radians(m.gate_min_deg):
                usual = self._usual_fitness()
                if usual is None or res.fitness < usual:  # a match as good as the recent ones passes
                    return ("gate", f"match {dist:.2f} m / {np.degrees(dyaw):.1f} deg off the prediction"), chi2
        return None, chi2

    def _partial(self, res, g: np.ndarray, pred_cov: np.ndarray):
        """A degenerate match reduced to the directions it constrains: (pose, covariance,
        gate chi2), or None when it fails the gate there. The weak direction is the matcher's (else
        the covariance's largest eigenvector; along a corridor); the match's correction along it is removed (the
        prediction's value is kept) and its sigma there set to match.partial_weak_sigma."""
        m = self.cfg.match
        if res.fitness < m.min_fitness:
            return None
        if res.weak_direction is not None:
            v = np.asarray(res.weak_direction, dtype=float)
        else:
            v = np.linalg.eigh(res.covariance)[1][:, -1]
        P = np.eye(3) - np.outer(v, v)
        e = np.array([res.pose[0] - g[0], res.pose[1] - g[1], wrap_angle(res.pose[2] - g[2])])
        e = P @ e
        S = P @ (pred_cov + res.covariance) @ P
        chi2 = float(e @ np.linalg.pinv(S, hermitian=True) @ e)
        if m.gate_chi2 > 0 and chi2 > m.gate_chi2:
            dist, dyaw = np.hypot(e[0], e[1]), abs(e[2])
            if dist > m.gate_min_m or dyaw > np.radians(m.gate_min_deg):
                return None
        cov = P @ res.covariance @ P + m.partial_weak_sigma**2 * np.outer(v, v)
        return g + e, 0.5 * (cov + cov.T), chi2

    def _local_search(self, pts: np.ndarray, g: np.ndarray, radius_m: float, radius_rad: float, step_m: float):
        """A correlative search in a window around `g` (+-radius_m, +-radius_rad), then a match
        from its best seeds: accepted when not degenerate and its fitness reaches
        match.local_fitness_ratio x the median of the recent accepted matches (a robot that
        drifted out of the matcher's basin is found; a kidnapped one, whose best local fit is
        much poorer than usual, is not)."""
        m = self.cfg.match
        usual = self._usual_fitness()
        if usual is None:
            return None
        need = max(m.min_fitness, usual)
        if self._local_field is None:
            from fgloc.maps.field import DistanceField

            self._local_field = DistanceField(self.grid, max_distance_m=1.0)
        seeds = correlative_search(self._local_field, pts, g, radius_m=radius_m, step_m=step_m,
                                   radius_rad=radius_rad, step_rad=np.radians(1.0 if radius_rad <= np.radians(10.0) else 2.0))
        best = None
        for seed in seeds:
            res = self.matcher.match(pts, seed)
            if not res.degenerate and res.fitness >= need and (best is None or res.fitness > best.fitness):
                best = res
        return best

    def _track_window(self, pred_cov: np.ndarray) -> tuple[float, float]:
        """The local search window while tracking: 3 sigma of the prediction, at least
        local_search_min_m / local_search_min_deg, at most local_search_m / local_search_deg."""
        m = self.cfg.match
        sd = np.sqrt(np.clip(np.diag(pred_cov), 0.0, None))
        return (float(np.clip(3 * max(sd[0], sd[1]), m.local_search_min_m, m.local_search_m)),
                float(np.clip(3 * sd[2], np.radians(m.local_search_min_deg), np.radians(m.local_search_deg))))

    def _reacquire(self, scan: ScanRecord, odom_T: np.ndarray, ext: np.ndarray):
        """While the particle filter runs after a re-arm: a wide local search around the last
        graph pose carried on by odometry (match.reacquire_m / reacquire_deg); a match as good
        as the recent ones hands the graph back at once (then on probation)."""
        m = self.cfg.match
        p = self._dead_reckoned(odom_T)
        if p is None or m.reacquire_m <= 0:
            return None
        pts = scan_points_in_base(scan, ext, max_points=self.cfg.match.max_points)
        if len(pts) < 20:
            return None
        return self._scored(pts, self._local_search(pts, p, m.reacquire_m, np.radians(m.reacquire_deg), 2 * m.local_search_step_m))

    def _dead_reckoned(self, odom_T: np.ndarray) -> np.ndarray | None:
        """The last graph pose before the re-arm carried on by odometry (x, y, yaw); None after
        a wrong hand-over or a global start."""
        if self._dr is None:
            return None
        pose0, odom0 = self._dr
        p = pose0.compose(pose2_from_matrix(np.linalg.inv(odom0) @ odom_T))
        return np.array([p.x(), p.y(), p.theta()])

    def _process(self, scan: ScanRecord) -> Estimate | None:
        odom_T = self._odom.pose_at(scan.stamp_ns)
        self._beam_origin = self._laser(scan)[:2, 3]  # of this scan's beams in base_link (_scored)
        current = None if self._initialising or self._last_est is None else np.array([self._last_est.x(), self._last_est.y(), self._last_est.theta()])
        if self._alts:
            self._track_alternatives(scan, odom_T, current)
        if current is not None and scan.stamp_ns < self._probation_until_ns:
            if self._init is not None and self.cfg.init.shadow_filter and self._handover != "watch":
                # the particle filter keeps running through the probation: its clusters feed the
                # alternatives (office kidnap, varied seed 4: a reacquisition 4.4 m off, the
                # truth beyond the probe's reach)
                ext = self._laser(scan)
                if self._init.update(scan, planar_from_matrix(odom_T), ext):
                    self._hypotheses(scan, odom_T, ext, hand_over=False)
            self._probe(scan, odom_T, current)
            if self._alts:
                self._switch(scan, current, self._probation_fit)
        elif current is not None and self._probation_until_ns < 0:  # (a probation ends in _status)
            self._watch(scan, odom_T, current)
        if self._initialising:
            est = self._initialise(scan, odom_T)
            if self._initialising or est is not None:
                return est
        k = self._k + 1
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        if self._segment_prior is not None:
            pose0, cov0 = self._segment_prior
            self._segment_prior = None
            guess = gtsam.Pose2(*map(float, pose0))
            graph.add(pose_prior_pose2(X(k), pose0, cov0))
            self.smoother = make_smoother(self.cfg.smoother, self.cfg.lag_s)
            pred_cov = np.asarray(cov0, dtype=float)
            delta = gtsam.Pose2()
            self._last_stamp = None
            starts = True  # a new segment: no odometry factor into this key
        else:
            starts = False
            delta = pose2_from_matrix(np.linalg.inv(self._last_odom) @ odom_T)
            guess = self._last_est.compose(delta)
            q = np.diag(odom_sigmas(np.array([delta.x(), delta.y(), delta.theta()]), self.cfg.odom) ** 2)
            pred_cov = cov3_world(self._last_est, self._last_cov + q)
        self._fast = self._last_stamp is not None and abs(delta.theta()) > self.cfg.match.fast_rotation_rad_s * max((scan.stamp_ns - self._last_stamp) * 1e-9, 1e-3)
        gap_s = 0.0 if self._last_stamp is None else (scan.stamp_ns - self._last_stamp) * 1e-9
        if gap_s > self.cfg.init.gap_watch_s > 0:
            self._gap_s, self._gap_failed = gap_s, False
        self._last_stamp = scan.stamp_ns
        self._odom_scale = 1.0
        matched = self._scan_factor(scan, k, guess, graph, pred_cov)
        if not starts:
            # the odometry step, its sigmas scaled when a match that fits as well as usual
            # disagrees with it beyond the gate (_scan_factor): the step is the outlier then
            graph.add(odom_between_pose2(X(k - 1), X(k), delta, self.cfg.odom, self._odom_scale))
        values.insert(X(k), matched if matched is not None else guess)
        self._last_odom_prev = self._last_odom
        self._k, self._last_odom = k, odom_T
        if self.mode == "batch":
            self._stamps.append(scan.stamp_ns)
        status, reason = self._status(scan.stamp_ns)
        on_probation = scan.stamp_ns < self._probation_until_ns
        if self._lost >= self.cfg.init.rearm_after or (on_probation and self._lost >= (1 if self._handover == "pf" else self.cfg.init.probation_failures)):
            self.stats["rearms"] += 1
            log.info("fg: %d consecutive scan matches failed%s; re-arming the particle filter", self._lost,
                     " on probation after a hand-over" if on_probation else "")
            # failures on probation after a particle-filter hand-over mean it was wrong: no
            # reacquisition around it (after a reacquisition, reacquire again)
            self._dr = None if on_probation and self._handover == "pf" else (self._last_est, self._last_odom_prev)
            # lost on fitness (the scans stopped fitting the map around the pose: carried away)
            # or on the gate (matches slid away from the odometry: a tracking failure near the pose)
            self._rearmed_on = self._why_reason
            self._arm()
            self._probation_until_ns = -1
            status, reason = "lost", f"scan matches failed ({self._why}): particle filter re-armed"
        if self.mode == "batch":
            self.graph.push_back(graph)
            self.values.insert(values)
            self._key_status.append((status, reason))
        # the fixed-lag smoother is the front end of both modes: the next scan's guess starts
        # from its estimate, never from one raw match (in batch mode a single wrong match then
        # dragged every later guess off: aces fg-batch lost track at 464 s)
        stamps = gtsam.FixedLagSmootherKeyTimestampMap()
        stamps.insert((X(k), scan.stamp_ns * 1e-9))
        self.smoother.update(graph, values, stamps)
        est = self.smoother.calculateEstimatePose2(X(k))
        cov = self.smoother.marginalCovariance(X(k))
        self._last_est, self._last_cov = est, cov
        if self.mode == "batch":
            return None
        return Estimate(scan.stamp_ns, matrix_from_planar(est.x(), est.y(), est.theta()), cov6_from_pose2(est, cov),
                        status=status, reason=reason)

    def _status(self, stamp_ns: int) -> tuple[str, str]:
        """ok / degraded / lost from the run of consecutive failed scan matches, and degraded
        while on probation after a particle-filter hand-over."""
        c = self.cfg.init
        if self._lost >= c.lost_after:
            return "lost", f"{self._lost} consecutive scan matches failed ({self._why})"
        if self._lost >= c.degraded_after:
            return "degraded", f"scan match rejected ({self._why})"
        if self._degenerate_run >= self.cfg.match.degenerate_degraded_after > 0:
            return "degraded", f"{self._degenerate_run} degenerate scan matches in a row: the position along the weak direction is dead-reckoned"
        if stamp_ns >= self._probation_until_ns > 0:
            ambiguous = self._ambiguous()
            self._probation_why = ""
            if ambiguous:
                self._probation_why = f"relocalised; {ambiguous}"
            elif not self._probation_passed(stamp_ns):
                self._probation_why = "relocalised; the scan matches fit worse than before the loss"
            if self._probation_why:
                self._probation_until_ns = stamp_ns + 1_000_000_000
                return "degraded", self._probation_why
            self._probation_until_ns = -1
            self._alts = []
        if stamp_ns < self._probation_until_ns:
            return "degraded", self._probation_why or f"relocalised, confirming for {(self._probation_until_ns - stamp_ns) / 1e9:.1f} s more"
        doubt = self._watch_status(stamp_ns)
        if doubt:
            return "degraded", doubt
        return "ok", ""

    def _scan_factor(self, scan: ScanRecord, k: int, guess: gtsam.Pose2, graph, pred_cov: np.ndarray) -> gtsam.Pose2 | None:
        pts = scan_points_in_base(scan, self._laser(scan), max_points=self.cfg.match.max_points)
        g = np.array([guess.x(), guess.y(), guess.theta()])
        if len(pts) < 20:
            self.stats["dropped_points"] += 1
            self._record(scan.stamp_ns, g, False, "points", 0.0)
            return None
        res = self.matcher.match(pts, g)
        m = self.cfg.match
        failure, chi2 = self._judge(res, g, pred_cov)
        if failure is not None and failure[0] != "degenerate" and self._lost >= 1 and m.local_search_m > 0:
            # the second failure in a row: search a window around the prediction before giving up
            alt = self._local_search(pts, g, *self._track_window(pred_cov), m.local_search_step_m)
            if alt is not None:
                res, failure, chi2 = alt, None, self._chi2(alt, g, pred_cov)
                self.stats["local_recoveries"] += 1
        if failure is not None and failure[0] == "degenerate" and m.partial_weak_sigma > 0:
            partial = self._partial(res, g, pred_cov)
            if partial is not None:
                pose, cov, chi2 = partial
                self._degenerate_run += 1
                self.stats["partial"] += 1
                self._record(scan.stamp_ns, pose, True, "partial", res.fitness, chi2)
                graph.add(scan_to_map_factor(X(k), pose, cov, m.robust_k))
                return gtsam.Pose2(*map(float, pose))
        if failure is None or failure[0] != "degenerate":
            self._degenerate_run = 0
        else:
            self._degenerate_run += 1
        if failure is not None:
            reason, why = failure
            self.stats[f"dropped_{reason}"] += 1
            if reason != "degenerate" and not self._fast:
                self._lost += 1
                self._gap_failed = self._gap_failed or self._gap_s > 0
                self._why = why
                self._why_reason = reason
            self._record(scan.stamp_ns, res.pose, False, reason, res.fitness, chi2)
            return None
        if scan.stamp_ns >= self._probation_until_ns:  # the reference of "as good as usual": confirmed poses only
            self._recent_fitness.append(res.fitness)
            self._accepted += 1
            if self._watching(scan.stamp_ns):  # compared with the alternatives' (_watch)
                self._watch_fit.append(self._scored(pts, res).fitness)
            else:
                self._gap(scan.stamp_ns, chi2)
        else:  # compared with the alternatives' (_switch, _ambiguous, _probe)
            self._probation_fit.append(self._scored(pts, res).fitness)
        self._gap_s = 0.0  # the first accepted match after a gap settles it
        self._lost = 0
        self._fit_ref.append(res.fitness)
        if m.odom_outlier and m.gate_chi2 > 0 and chi2 > m.gate_chi2:
            usual = self._usual_fitness()
            if usual is not None and res.fitness >= usual:
                self._odom_scale = float(np.sqrt(min(chi2, 1e4)))
        self.stats["matches"] += 1
        self._record(scan.stamp_ns, res.pose, True, "ok", res.fitness, chi2)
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
            status, reason = self._key_status[k]
            out.append(Estimate(stamp, matrix_from_planar(p.x(), p.y(), p.theta()), cov6_from_pose2(p, marginals.marginalCovariance(X(k))),
                                status=status, reason=reason))
        return out

    def diagnostics(self) -> dict:
        """The scan matches along the path, one entry per scan (numpy arrays of equal length):

        - `stamp_ns` (int64): the scan stamp;
        - `x`, `y`, `yaw` (float, m, m, rad, map frame): the registered pose (the guess when no
          match ran; the particle filter's estimate while it initialises);
        - `accepted` (bool): the match entered the graph as a scan-to-map factor;
        - `reason` (str): "ok" (accepted), "fitness" (inlier share below match.min_fitness, or
          below match.drop_ratio x the median of the last accepted matches: a sudden drop),
          "degenerate" (weak Hessian direction, e.g. a corridor), "gate" (the match disagrees
          with the prediction: match.gate_chi2), "points" (too few valid returns), "init" (the
          particle filter is running: no factor);
        - `fitness` (float): inlier share of the match (NaN when none ran);
        - `gate_chi2` (float): Mahalanobis^2 of the match against the prediction (NaN when the
          gate did not run);
        - `converged_stamp_ns` (int64): the stamps at which the particle filter handed over.
        """
        d = self._diag
        return {
            "stamp_ns": np.asarray(d["stamp_ns"], dtype=np.int64),
            "x": np.asarray(d["x"], dtype=float),
            "y": np.asarray(d["y"], dtype=float),
            "yaw": np.asarray(d["yaw"], dtype=float),
            "accepted": np.asarray(d["accepted"], dtype=bool),
            "reason": np.asarray(d["reason"], dtype=str),
            "fitness": np.asarray(d["fitness"], dtype=float),
            "gate_chi2": np.asarray(d["gate_chi2"], dtype=float),
            "converged_stamp_ns": np.asarray(self.converged_stamps_ns, dtype=np.int64),
        }

    def config_in_effect(self) -> dict:
        return {"method": "fg", "mode": self.mode, "map": True, "graph": self.cfg.model_dump(mode="json"), "stats": dict(self.stats)}
