"""One set of candidate poses of the robot, compared by one likelihood of the scan.

Two poses are compared by the log-likelihood ratio of the scans accumulated along the drive
(`log_ratio`): the sum, over the scans both were scored on that count as new evidence, of the
difference of their mean log-likelihoods per beam. A scan counts as new evidence when the robot
has moved since the last one far enough that its returns land on other parts of the walls
(the caller decides, `observe(..., new_evidence=)`): scans from one spot repeat one view, and
summing them would count one piece of evidence many times.

Every candidate source (the particle filter's clusters, the whole-map search, a search around
the dead-reckoned pose, the pose the graph tracks) only proposes poses here; the supervisor
(graph/supervisor.py) decides what to do with the leader. Bag-free: the scan enters as two
callables per scan, `score(pose) -> mean log-likelihood per beam` and `refine(pose) -> pose`
(a scan match from the pose carried by odometry).

    hyps = HypothesisSet(capacity=5)
    hyps.propagate(odom_T)                    # every pose carried on by the odometry
    hyps.track(pose, odom_T)                  # the graph's own pose (the tracked hypothesis)
    hyps.propose(pose, odom_T, score)         # a candidate from any source (merged if near one)
    hyps.observe(score, refine, new_evidence) # this scan's score of every pose
    hyps.prune()                              # keep the best `capacity`
    leader, lead = hyps.leader()              # the best pose and its log-likelihood ratio over every other
"""

from __future__ import annotations

import itertools
import logging
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from fgloc.types import wrap_angle

__all__ = ["FitLevel", "Hypothesis", "HypothesisSet", "carried", "log_ratio", "near"]

log = logging.getLogger(__name__)

WINDOW = 20  # scans over which a pose's fit is averaged
EVIDENCE = 100  # evidence scans a pose keeps for its log-likelihood ratios (the older ones are forgotten)
SAME_M, SAME_DEG = 0.5, 10.0  # poses this close are one hypothesis
HOPELESS = 1.0  # log-likelihood per beam: a pose trailing the leader by this much (over 5 scans or more) is dropped


def near(a, b, dist_m: float = SAME_M, yaw_deg: float = SAME_DEG) -> bool:
    """Poses (x, y, yaw) within dist_m and yaw_deg of each other."""
    return bool(math.hypot(a[0] - b[0], a[1] - b[1]) <= dist_m and abs(wrap_angle(a[2] - b[2])) <= math.radians(yaw_deg))


def _planar(T: np.ndarray) -> np.ndarray:
    return np.array([T[0, 3], T[1, 3], math.atan2(T[1, 0], T[0, 0])])


def carried(pose: np.ndarray, odom_from: np.ndarray, odom_to: np.ndarray) -> np.ndarray:
    """`pose` (x, y, yaw) moved by the odometry step between the 4 x 4 odometry poses."""
    d = _planar(np.linalg.inv(odom_from) @ odom_to)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.array([pose[0] + c * d[0] - s * d[1], pose[1] + s * d[0] + c * d[1], wrap_angle(pose[2] + d[2])])


@dataclass(eq=False)
class Hypothesis:
    id: int
    pose: np.ndarray  # x, y, yaw (map)
    odom: np.ndarray  # 4 x 4 odometry pose at `pose`
    scores: deque = field(default_factory=lambda: deque(maxlen=WINDOW))  # mean log-likelihood per beam, last scans
    tracked: bool = False  # the graph's own pose
    evidence: dict = field(default_factory=dict)  # evidence scan number -> mean log-likelihood per beam (the last EVIDENCE)

    def mean(self, last: int | None = None) -> float:
        s = list(self.scores)[-last:] if last else list(self.scores)
        return float(np.mean(s)) if s else float("-inf")


def lead_over(a: Hypothesis, b: Hypothesis) -> float:
    """How much better `a` fits than `b`: the difference of their mean scores over the scans
    both have been scored on (the younger one's window)."""
    k = min(len(a.scores), len(b.scores))
    if k == 0:
        return 0.0
    return a.mean(k) - b.mean(k)


def log_ratio(a: Hypothesis, b: Hypothesis) -> float:
    """The log-likelihood ratio of `a` over `b` accumulated along the drive: the sum of their
    score differences over the evidence scans both were scored on (0: none in common)."""
    common = a.evidence.keys() & b.evidence.keys()
    return float(sum(a.evidence[k] - b.evidence[k] for k in common))


class HypothesisSet:
    """At most `capacity` poses, the tracked one included (module docstring)."""

    def __init__(self, capacity: int = 5) -> None:
        self.capacity = max(1, int(capacity))
        self.items: list[Hypothesis] = []
        self._ids = itertools.count()
        self.evidence_scans = 0  # evidence scans observed so far
        self.prior: Callable[[np.ndarray], float] | None = None  # log-prior of a pose (graph/dead_reckoning.py), None: uniform

    def __len__(self) -> int:
        return len(self.items)

    @property
    def tracked(self) -> Hypothesis | None:
        return next((h for h in self.items if h.tracked), None)

    def get(self, hid: int | None) -> Hypothesis | None:
        return next((h for h in self.items if h.id == hid), None)

    def clear(self, keep_tracked: bool = True) -> None:
        """Forget every pose (but the tracked one)."""
        self.items = [h for h in self.items if keep_tracked and h.tracked]

    def propagate(self, odom_T: np.ndarray) -> None:
        """Carry every untracked pose on by the odometry since it was last moved."""
        for h in self.items:
            if not h.tracked:
                h.pose, h.odom = carried(h.pose, h.odom, odom_T), odom_T

    def track(self, pose: np.ndarray, odom_T: np.ndarray) -> Hypothesis:
        """The graph's pose this scan: the tracked hypothesis follows it (created if none)."""
        h = self.tracked
        if h is None:
            h = Hypothesis(next(self._ids), np.asarray(pose, float), odom_T, tracked=True)
            self.items.insert(0, h)
        h.pose, h.odom = np.asarray(pose, float), odom_T
        return h

    def untrack(self) -> None:
        """The graph no longer follows its pose (lost): it stays as an ordinary candidate."""
        for h in self.items:
            h.tracked = False

    def retrack(self, hid: int) -> None:
        """The graph moves to hypothesis `hid` (a switch or a hand-over)."""
        for h in self.items:
            h.tracked = h.id == hid

    def holding(self, pose: np.ndarray, dist_m: float = SAME_M, yaw_deg: float = SAME_DEG) -> Hypothesis | None:
        """The held candidate at `pose` (within dist_m and yaw_deg, at least the set's merge
        distance SAME_M / SAME_DEG), or None."""
        dist_m, yaw_deg = max(SAME_M, dist_m), max(SAME_DEG, yaw_deg)
        return next((h for h in self.items if near(h.pose, pose, dist_m, yaw_deg)), None)

    def propose(self, pose: np.ndarray, odom_T: np.ndarray, score: float | None = None) -> Hypothesis:
        """Add a candidate pose (optionally with this scan's score); one near a held pose is
        that pose (which keeps its history)."""
        pose = np.asarray(pose, float)
        held = self.holding(pose)
        if held is not None:
            return held
        h = Hypothesis(next(self._ids), pose, odom_T)
        if score is not None:
            h.scores.append(float(score))
        self.items.append(h)
        return h

    def observe(self, score: Callable[[np.ndarray], float], refine: Callable[[np.ndarray], np.ndarray | None],
                new_evidence: bool = True) -> None:
        """This scan's score of every pose; untracked poses first follow their scan match
        (`refine`, None: the carried pose stays). `new_evidence`: the scan counts towards the
        log-likelihood ratios (module docstring). Poses that became one are merged (the one
        with the longer history stays)."""
        if new_evidence:
            self.evidence_scans += 1
        for h in self.items:
            if not h.tracked:
                r = refine(h.pose)
                if r is not None:
                    h.pose = np.asarray(r, float)
            h.scores.append(float(score(h.pose)))
            if new_evidence:
                h.evidence[self.evidence_scans] = h.scores[-1]
                h.evidence.pop(self.evidence_scans - EVIDENCE, None)
        keep: list[Hypothesis] = []
        for h in sorted(self.items, key=lambda h: (not h.tracked, -len(h.evidence), -len(h.scores))):
            if not any(near(h.pose, k.pose) for k in keep):
                keep.append(h)
        self.items = [h for h in self.items if h in keep]

    def prune(self) -> None:
        """Keep the tracked pose and the best-fitting others, `capacity` in all; drop poses that
        trail the best hopelessly."""
        if not self.items:
            return
        best = max(self.items, key=lambda h: h.mean())
        alive = [h for h in self.items if h.tracked or len(h.scores) < 5 or lead_over(best, h) < HOPELESS]
        alive.sort(key=lambda h: (not h.tracked, -h.mean()))
        self.items = alive[: self.capacity]

    def ratio(self, a: Hypothesis, b: Hypothesis) -> float:
        """The posterior log-odds of `a` over `b`: their log-likelihood ratio along the drive plus
        the difference of their log-priors (`self.prior`, when set)."""
        r = log_ratio(a, b)
        return r if self.prior is None else r + self.prior(a.pose) - self.prior(b.pose)

    def leader(self) -> tuple[Hypothesis | None, float]:
        """(the pose whose smallest ratio (`ratio`) over the others is largest, that ratio; inf
        alone). A pose not yet compared with another on any evidence scan has a log-likelihood
        ratio 0 over it (only the priors differ); ties go to the tracked pose, then to the better
        recent fit."""
        scored = [h for h in self.items if h.scores]
        if not scored:
            return None, 0.0
        if len(scored) == 1:
            return scored[0], math.inf
        best, best_key = None, None
        for a in scored:
            ratio = min(self.ratio(a, b) for b in scored if b is not a)
            key = (ratio, a.tracked, a.mean())
            if best_key is None or key > best_key:
                best, best_key = a, key
        return best, best_key[0]

    def rivals(self, h: Hypothesis, within: float) -> list[Hypothesis]:
        """The other poses `h` does not beat by the ratio (`ratio`) `within`."""
        return [o for o in self.items if o is not h and self.ratio(h, o) < within]


class FitLevel:
    """The usual fit of the tracked pose and whether it dropped: the median of the last `recent`
    values below `ratio` x the median of the (up to `usual`) values before them (the tracker's
    own measure of "fits as well as usual", applied to the recent matches as a whole)."""

    def __init__(self, ratio: float, recent: int = 10, usual: int = 50) -> None:
        self.ratio, self.recent = ratio, recent
        self._values: deque[float] = deque(maxlen=recent + usual)

    def reset(self) -> None:
        """From now on the fit is measured afresh (a new pose, or a lower level accepted)."""
        self._values.clear()

    def add(self, value: float) -> None:
        self._values.append(float(value))

    @property
    def usual(self) -> float | None:
        v = list(self._values)
        return float(np.median(v[: -self.recent])) if len(v) >= 3 * self.recent else None

    @property
    def recent_median(self) -> float:
        return float(np.median(list(self._values)[-self.recent:])) if self._values else float("nan")

    @property
    def dropped(self) -> bool:
        usual = self.usual
        return usual is not None and self.recent_median < self.ratio * usual
