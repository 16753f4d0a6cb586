"""When the map-based graph searches the whole map for candidate poses.

A whole-map search is worth its cost only when the hypothesis set could be missing the truth.
With no pose followed (a global start, a loss) that is always so: the search runs every
`period_s`. While the graph follows a pose in doubt or being confirmed, the set already holds
every candidate near that pose (the tracked one follows its own scan match), and a pose far away
that the last search did not find becomes a rival only if the followed pose's evidence gets worse.
So there the search runs at once when the doubt arises, then at intervals that double while the
followed pose fits the scans no worse than at every search before (its recent likelihood not
below the lowest it had at one); the interval falls back to `period_s` when it does fit worse
or loses evidence outright (a scan whose match did not hold, a gap in the scans).

    sched = SearchSchedule(period_s=1.0)
    sched.restart()                          # a new doubt, a loss, a global start: search at once
    if sched.due(stamp_ns): ... sched.ran(stamp_ns, level)   # level: the followed pose's recent likelihood (None: no pose)
    sched.evidence_lost()                    # the followed pose's match failed, or the scans stopped
"""

from __future__ import annotations

__all__ = ["SearchSchedule"]

MAX_DOUBLINGS = 5  # the longest interval is period_s x 2^5 (32 s at 1 s): a pose in doubt is still searched for now and then


class SearchSchedule:
    """The next whole-map search time (module docstring)."""

    def __init__(self, period_s: float) -> None:
        self.period_ns = int(period_s * 1e9)
        self.restart()

    def restart(self) -> None:
        """Search at the next scan, then at the base period."""
        self._next_ns = -1
        self._last_ns: int | None = None
        self._doublings = 0
        self._low = float("inf")  # the followed pose's lowest likelihood at a search since the restart

    def due(self, stamp_ns: int) -> bool:
        return self.period_ns > 0 and stamp_ns >= self._next_ns

    def ran(self, stamp_ns: int, level: float | None) -> None:
        """A search ran at `stamp_ns`. `level`: the followed pose's recent likelihood of the scans
        (mean log-likelihood per beam), None when the graph follows no pose (the base period)."""
        worse = level is None or level < self._low
        if level is not None:
            self._low = min(self._low, level)
        if not worse:
            interval = self.period_ns << self._doublings
            self._doublings = min(self._doublings + 1, MAX_DOUBLINGS)
        else:
            interval, self._doublings = self.period_ns, 0
        self._last_ns, self._next_ns = stamp_ns, stamp_ns + interval

    def evidence_lost(self) -> None:
        """The followed pose's evidence got worse: back to the base period from the last search."""
        self._doublings = 0
        if self._last_ns is not None:
            self._next_ns = min(self._next_ns, self._last_ns + self.period_ns)
