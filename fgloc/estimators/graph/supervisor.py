"""The supervisor of the map-based graph: which pose the graph follows, and how sure it is.

A mode enum with a transition table; `step(state, evidence, rules) -> Decision` is pure (the
evidence is what the tracker and the hypothesis set saw at one scan). One rule moves the graph,
a sequential probability ratio test: a pose is taken once its log-likelihood ratio over every
other candidate, accumulated along the drive (graph/hypotheses.py `log_ratio`), reaches
`rules.ratio`. Decisive evidence (a pose that fits where every other fails) is taken on one
scan; poses that look alike take the drive it needs to tell them apart. While a rival is within
the ratio the pose is not trusted: `status(state, evidence, rules)` derives ok / degraded / lost
from the mode (ok only in TRACKING) and never changes it.

    GLOBAL      no pose yet: the map is searched                      -> CONFIRMING (TAKEN)
    LOST        the tracked pose failed: the map is searched           -> CONFIRMING (TAKEN)
    CONFIRMING  relocalised; rivals are looked for for confirm_s        -> TRACKING (SETTLED),
                                                                          CONFIRMING (OVERTAKEN: a switch), LOST (FAILED)
    AMBIGUOUS   the tracked pose is in doubt (its fit dropped, a gap):  -> TRACKING (SETTLED: it beats every rival, or,
                the map is searched (status degraded)                     while it matched every scan with no gap, no
                                                                          other pose beats it by the ratio),
                                                                          CONFIRMING (OVERTAKEN: only after a gap in
                                                                          the scans or a failed match), LOST (FAILED)
    TRACKING    confident                                              -> AMBIGUOUS (DOUBT), LOST (FAILED)
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass

__all__ = ["Action", "Decision", "Event", "Evidence", "Mode", "Rules", "State", "TRANSITIONS", "status", "step"]


class Mode(enum.Enum):
    GLOBAL = "global"
    LOST = "lost"
    CONFIRMING = "confirming"
    AMBIGUOUS = "ambiguous"
    TRACKING = "tracking"

    @property
    def tracking(self) -> bool:
        """The graph follows a pose (its tracker runs)."""
        return self in (Mode.CONFIRMING, Mode.AMBIGUOUS, Mode.TRACKING)

    @property
    def searching(self) -> bool:
        """Candidate poses are looked for (every mode but TRACKING)."""
        return self is not Mode.TRACKING


class Event(enum.Enum):
    TAKEN = "a candidate beat every other by the likelihood ratio"
    OVERTAKEN = "another pose beat the tracked one and every other by the likelihood ratio"
    SETTLED = "the tracked pose beats every rival by the likelihood ratio"
    DOUBT = "the tracked pose's fit dropped, or the scans stopped for a while"
    FAILED = "the scan matches failed too often in a row"


class Action(enum.Enum):
    NONE = "none"
    START = "start the graph at the leader"
    SWITCH = "move the graph to the leader"
    LOSE = "the graph's pose is lost: search the map"


TRANSITIONS: dict[tuple[Mode, Event], tuple[Mode, Action]] = {
    (Mode.GLOBAL, Event.TAKEN): (Mode.CONFIRMING, Action.START),
    (Mode.LOST, Event.TAKEN): (Mode.CONFIRMING, Action.START),
    (Mode.CONFIRMING, Event.FAILED): (Mode.LOST, Action.LOSE),
    (Mode.CONFIRMING, Event.OVERTAKEN): (Mode.CONFIRMING, Action.SWITCH),
    (Mode.CONFIRMING, Event.SETTLED): (Mode.TRACKING, Action.NONE),
    (Mode.AMBIGUOUS, Event.FAILED): (Mode.LOST, Action.LOSE),
    (Mode.AMBIGUOUS, Event.OVERTAKEN): (Mode.CONFIRMING, Action.SWITCH),
    (Mode.AMBIGUOUS, Event.SETTLED): (Mode.TRACKING, Action.NONE),
    (Mode.TRACKING, Event.FAILED): (Mode.LOST, Action.LOSE),
    (Mode.TRACKING, Event.DOUBT): (Mode.AMBIGUOUS, Action.NONE),
}


@dataclass(frozen=True)
class Rules:
    lost_after: int = 5  # consecutive failed matches: lost
    ratio: float = 1.0  # accumulated log-likelihood ratio by which a pose must beat every other
    confirm_s: float = 10.0  # CONFIRMING at least this long
    degenerate_after: int = 10  # degenerate matches in a row: degraded (0: never)


@dataclass(frozen=True)
class Evidence:
    """What one scan showed."""

    stamp_s: float
    failures: int = 0  # consecutive failed scan matches of the tracker
    why: str = ""  # why the last match failed
    degenerate_run: int = 0  # consecutive degenerate matches
    doubt: str = ""  # why the tracked pose is in doubt ("": it is not)
    leader: int | None = None  # id of the best-fitting candidate
    lead: float = 0.0  # its smallest log-likelihood ratio over the others (inf: alone)
    leader_tracked: bool = False  # the leader is the graph's own pose
    leader_fits: bool = False  # the leader fits the scan at all
    leader_expected: bool = False  # the leader lies where the odometry carried the pose held before a loss (graph/dead_reckoning.py)
    rival_m: float | None = None  # distance of the best-fitting other pose the tracked one does not beat by the ratio
    continuous: bool = False  # every scan since the doubt arose matched at the tracked pose, with no gap in the scans
    beaten_by: float | None = None  # the largest log-likelihood ratio of another pose over the tracked one (-inf: none; None: not measured)
    offmap_m: float | None = None  # the scan does not match the map; lidar odometry carried the pose this far since the last map match
    carried: bool = False  # the scan match was rejected, lidar odometry carried the pose
    hold_s: float = 0.0  # GLOBAL / LOST: how long the leader must have led before it is taken (graph/lost_carry.py: a candidate far from the carried pose)
    lost_carried_m: float | None = None  # LOST: lidar odometry carries the lost pose where the map says nothing, this far since the loss


@dataclass(frozen=True)
class State:
    mode: Mode
    since_s: float = -math.inf  # when the mode was entered
    leader: int | None = None  # the candidate that fits and leads the others ...
    leader_since_s: float = math.inf  # ... since then


@dataclass(frozen=True)
class Decision:
    state: State
    action: Action = Action.NONE
    event: Event | None = None


def _leading(state: State, ev: Evidence) -> tuple[int | None, float]:
    """The candidate that fits (or lies where the odometry puts the robot) and leads the others
    now (by any ratio), and since when. A pose the odometry puts there needs no absolute fit:
    after a loss by failed matches its fit is what failed (returns hidden by unmapped objects
    lower every pose's fit alike), and its prior is the evidence the ratio carries."""
    if ev.leader is None or not (ev.leader_fits or ev.leader_expected) or not ev.lead > 0.0:
        return None, math.inf
    if state.leader == ev.leader:
        return ev.leader, state.leader_since_s
    return ev.leader, ev.stamp_s


def _event(state: State, ev: Evidence, rules: Rules, decisive: bool) -> Event | None:
    mode = state.mode
    if mode in (Mode.GLOBAL, Mode.LOST):
        return Event.TAKEN if decisive and ev.stamp_s - state.leader_since_s >= ev.hold_s else None
    if ev.failures >= rules.lost_after:
        return Event.FAILED
    if mode is Mode.TRACKING:
        return Event.DOUBT if ev.doubt else None
    if decisive and not ev.leader_tracked and not (mode is Mode.AMBIGUOUS and ev.continuous):
        # a robot's motion is continuous and its odometry observes it: a confirmed pose whose
        # every scan still matches, with no gap in which it could have been moved unseen, is not
        # left for a pose elsewhere (it stays in doubt until it wins or its matches fail)
        return Event.OVERTAKEN
    least = rules.confirm_s if mode is Mode.CONFIRMING else 0.0
    if ev.stamp_s - state.since_s >= least and decisive and ev.leader_tracked:
        return Event.SETTLED
    if mode is Mode.AMBIGUOUS and ev.continuous and ev.beaten_by is not None and ev.beaten_by < rules.ratio:
        # a pose in doubt that the continuity rule keeps is doubted only while another pose has
        # evidence of its own against it; one that merely ties (a look-alike, or a candidate not
        # yet compared on any evidence scan) is no reason to stay in doubt
        return Event.SETTLED
    return None


def step(state: State, ev: Evidence, rules: Rules) -> Decision:
    """The next state and what to do, from the state and this scan's evidence (pure)."""
    leader, since = _leading(state, ev)
    decisive = leader is not None and ev.lead >= rules.ratio
    state = dataclasses.replace(state, leader=leader, leader_since_s=since)
    event = _event(state, ev, rules, decisive)
    if event is None or (state.mode, event) not in TRANSITIONS:
        return Decision(state)
    mode, action = TRANSITIONS[(state.mode, event)]
    return Decision(State(mode, ev.stamp_s), action, event)


def status(state: State, ev: Evidence, rules: Rules) -> tuple[str, str]:
    """(ok | degraded | lost, reason) of the pose put out in `state` (a query: changes nothing)."""
    mode = state.mode
    rival = "" if ev.rival_m is None else f"; a pose {ev.rival_m:.1f} m away fits as well"
    if mode is Mode.GLOBAL:
        return "lost", "global localization: searching the map for the pose"
    if mode is Mode.LOST and ev.lost_carried_m is not None:
        return "degraded", f"off the map, lost the map match: carried by lidar odometry ({ev.lost_carried_m:.1f} m since the loss){rival}"
    if mode is Mode.LOST:
        return "lost", f"scan matches failed ({ev.why or 'lost'}): searching the map for the pose"
    if ev.offmap_m is not None:
        return "degraded", f"off the map ({ev.offmap_m:.1f} m since the last map match){rival}"
    if ev.failures >= 1:
        return "degraded", f"scan match rejected ({ev.why})"
    if ev.carried:
        return "degraded", f"scan match rejected ({ev.why}); carried by lidar odometry{rival}"
    if mode is Mode.CONFIRMING:
        left = rules.confirm_s - (ev.stamp_s - state.since_s)
        return "degraded", ("relocalised, ambiguous" + rival) if rival else f"relocalised, confirming for {max(left, 0.0):.1f} s more"
    if mode is Mode.AMBIGUOUS:  # until the tracked pose beats every pose the search proposes
        return "degraded", (ev.doubt or "in doubt") + (rival or ("; a pose elsewhere fits better" if not ev.leader_tracked else "; searching the map"))
    if ev.degenerate_run >= rules.degenerate_after > 0:
        return "degraded", f"{ev.degenerate_run} degenerate scan matches in a row: the position along the weak direction is dead-reckoned"
    return "ok", ""
