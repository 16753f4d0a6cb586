"""The supervisor of the map-based graph: which pose the graph follows, and how sure it is.

A mode enum with a transition table; `step(state, evidence, rules) -> Decision` is pure (the
evidence is what the tracker and the hypothesis set saw at one scan). One rule moves the graph:
a pose is taken when it leads every other candidate by `rules.lead` (mean log-likelihood per
beam) continuously for `rules.hold_s`. `status(state, evidence, rules)` derives ok / degraded /
lost from the mode and never changes it.

    GLOBAL      no pose yet: the map is searched                      -> CONFIRMING (TAKEN)
    LOST        the tracked pose failed: the map is searched           -> CONFIRMING (TAKEN)
    CONFIRMING  relocalised; rivals are looked for for confirm_s        -> TRACKING (SETTLED),
                                                                          CONFIRMING (OVERTAKEN: a switch), LOST (FAILED)
    AMBIGUOUS   the tracked pose is in doubt (its fit dropped, a gap)   -> TRACKING (SETTLED),
                (status ok unless a pose elsewhere fits as well or better)
                                                                          CONFIRMING (OVERTAKEN), LOST (FAILED)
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
    TAKEN = "a candidate led every other for the hold time"
    OVERTAKEN = "another pose led the tracked one for the hold time"
    SETTLED = "the tracked pose leads every rival"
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
    lead: float = 0.1  # log-likelihood per beam a pose must lead by ...
    hold_s: float = 2.0  # ... for this long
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
    lead: float = 0.0  # its lead over every other (inf: alone)
    leader_tracked: bool = False  # the leader is the graph's own pose
    leader_fits: bool = False  # the leader fits the scan at all
    rival_m: float | None = None  # distance of the closest-fitting other pose within `lead` of the tracked one
    offmap_m: float | None = None  # the scan does not match the map; lidar odometry carried the pose this far since the last map match


@dataclass(frozen=True)
class State:
    mode: Mode
    since_s: float = -math.inf  # when the mode was entered
    leader: int | None = None  # the candidate leading by `lead` ...
    leader_since_s: float = math.inf  # ... since then


@dataclass(frozen=True)
class Decision:
    state: State
    action: Action = Action.NONE
    event: Event | None = None


def _leading(state: State, ev: Evidence, rules: Rules) -> tuple[int | None, float]:
    """The candidate that leads by rules.lead now, and since when (the hold restarts whenever
    the leader changes or its lead falls short)."""
    if ev.leader is None or not ev.leader_fits or ev.lead < rules.lead:
        return None, math.inf
    if state.leader == ev.leader:
        return ev.leader, state.leader_since_s
    return ev.leader, ev.stamp_s


def _event(state: State, ev: Evidence, rules: Rules, held: bool) -> Event | None:
    mode = state.mode
    if mode in (Mode.GLOBAL, Mode.LOST):
        return Event.TAKEN if held else None
    if ev.failures >= rules.lost_after:
        return Event.FAILED
    if mode is Mode.TRACKING:
        return Event.DOUBT if ev.doubt else None
    if held and not ev.leader_tracked:
        return Event.OVERTAKEN
    least = rules.confirm_s if mode is Mode.CONFIRMING else rules.hold_s
    if ev.stamp_s - state.since_s >= least and ev.leader_tracked and ev.lead >= rules.lead:
        return Event.SETTLED
    return None


def step(state: State, ev: Evidence, rules: Rules) -> Decision:
    """The next state and what to do, from the state and this scan's evidence (pure)."""
    leader, since = _leading(state, ev, rules)
    held = leader is not None and ev.stamp_s - since >= rules.hold_s
    state = dataclasses.replace(state, leader=leader, leader_since_s=since)
    event = _event(state, ev, rules, held)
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
    if mode is Mode.LOST:
        return "lost", f"scan matches failed ({ev.why or 'lost'}): searching the map for the pose"
    if ev.offmap_m is not None:
        return "degraded", f"off the map ({ev.offmap_m:.1f} m since the last map match){rival}"
    if ev.failures >= 1:
        return "degraded", f"scan match rejected ({ev.why})"
    if mode is Mode.CONFIRMING:
        left = rules.confirm_s - (ev.stamp_s - state.since_s)
        return "degraded", ("relocalised, ambiguous" + rival) if rival else f"relocalised, confirming for {max(left, 0.0):.1f} s more"
    if mode is Mode.AMBIGUOUS and (rival or not ev.leader_tracked):
        return "degraded", (ev.doubt or "in doubt") + (rival or "; a pose elsewhere fits better")
    if ev.degenerate_run >= rules.degenerate_after > 0:
        return "degraded", f"{ev.degenerate_run} degenerate scan matches in a row: the position along the weak direction is dead-reckoned"
    return "ok", ""
