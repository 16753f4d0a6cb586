"""When the map-based graph searches the whole map for candidate poses.

A whole-map search is worth its cost only when the hypothesis set could be missing the truth.
With no pose followed (a global start, a loss) that is always so: the search runs every
`period_s`; the same after a gap in the scans or a failed match (the robot may have been moved)
and while a relocalised pose is confirmed. While the graph follows a pose in doubt that matched
every scan since the doubt arose, with no gap (supervisor.Evidence.continuous), the set holds
every candidate near that pose (the tracked one follows its own scan match), and a pose far away
that the last search did not find becomes a rival only if the followed pose's evidence gets
worse. So there the search runs at once when the doubt arises, then at intervals that double;
the interval falls back to `period_s` when the followed pose loses evidence (a scan whose match
did not hold, a gap in the scans). Its likelihood is not the measure of that: it changes with
what the scans see as the robot drives (a view across an open room fits worse than one along a
corridor), however right the pose.

    sched = SearchSchedule(period_s=1.0)
    sched.restart()                          # a new doubt, a loss, a global start: search at once
    if sched.due(stamp_ns): ... sched.ran(stamp_ns, followed=True)   # followed: a pose in doubt, continuously matched
    sched.evidence_lost()                    # the followed pose's match failed, or the scans stopped
    sched.recent                             # the poses refined lately (graph/proposals.py), forgotten at restart()
"""

from __future__ import annotations

from fgloc.estimators.graph.proposals import RecentProposals

__all__ = ["SearchSchedule"]

MAX_DOUBLINGS = 5  # the longest interval is period_s x 2^5 (32 s at 1 s): a pose in doubt is still searched for now and then


class SearchSchedule:
    """The next whole-map search time (module docstring)."""

    def __init__(self, period_s: float) -> None:
        self.period_ns = int(period_s * 1e9)
        self.recent = RecentProposals(2.0 * period_s)  # poses refined lately: not refined again before the next search but one
        self.restart()

    def restart(self) -> None:
        """Search at the next scan, then at the base period; the poses refined before are forgotten."""
        self.recent.clear()
        self._next_ns = -1
        self._last_ns: int | None = None
        self._doublings = 0

    def due(self, stamp_ns: int) -> bool:
        return self.period_ns > 0 and stamp_ns >= self._next_ns

    def ran(self, stamp_ns: int, *, followed: bool) -> None:
        """A search ran at `stamp_ns`; `followed`: the graph follows a pose in doubt that matched
        every scan since (the interval doubles), else the base period."""
        if followed:
            interval = self.period_ns << self._doublings
            self._doublings = min(self._doublings + 1, MAX_DOUBLINGS)
        else:
            interval, self._doublings = self.period_ns, 0
        self._last_ns, self._next_ns = stamp_ns, stamp_ns + interval

    def evidence_lost(self) -> None:
        """The followed pose lost evidence: back to the base period from the last search."""
        self._doublings = 0
        if self._last_ns is not None:
            self._next_ns = min(self._next_ns, self._last_ns + self.period_ns)
