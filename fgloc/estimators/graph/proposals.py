"""The poses the map-based graph's candidate sources refined lately (graph/mapbased.py
`_propose`), each carried on by the odometry since, so that a proposal that lands where one of
them is now is not refined again for a while.

A proposal's refinement (a correlative search and scan matches around it) is most of what the
recovery costs. The sources propose the same places over and over: the whole-map search finds
the same look-alike places every `recovery.search_s`, and the particle filter keeps clusters
where its particles agree with the scan. A refined place that the hypothesis set holds is
skipped already (it follows its own scan match); one the set dropped (it fit worse than the
poses held) or whose match left the window would be refined, scored on one scan and dropped
again. Remembering where each refinement ended for `keep_s` (the next search but one at the
default period) saves that; after `keep_s` the place is refined afresh, as the view has changed.

    recent = RecentProposals(keep_s=2.0)
    if not recent.near(seed, odom_T, stamp_ns, dist_m, yaw_deg): found = refine(seed); recent.add(found or seed, odom_T, stamp_ns)
    recent.clear()   # a new situation: a doubt, a loss, a gap in the scans, a settled pose
"""

from __future__ import annotations

import numpy as np

from fgloc.estimators.graph.hypotheses import carried, near

__all__ = ["RecentProposals"]


class RecentProposals:
    """Poses refined within the last `keep_s`, carried by the odometry (module docstring)."""

    def __init__(self, keep_s: float) -> None:
        self.keep_ns = int(max(keep_s, 0.0) * 1e9)
        self._items: list[tuple[np.ndarray, np.ndarray, int]] = []  # (pose, odometry at it, stamp refined)

    def __len__(self) -> int:
        return len(self._items)

    def clear(self) -> None:
        self._items = []

    def add(self, pose: np.ndarray, odom_T: np.ndarray, stamp_ns: int) -> None:
        if self.keep_ns > 0:
            self._items.append((np.asarray(pose, float), odom_T, int(stamp_ns)))

    def near(self, pose: np.ndarray, odom_T: np.ndarray, stamp_ns: int, dist_m: float, yaw_deg: float) -> bool:
        """A pose refined within keep_s lies within dist_m and yaw_deg of `pose`, once carried to
        `odom_T` (the entries older than keep_s are forgotten)."""
        kept = []
        for p, o, t in self._items:
            if stamp_ns - t < self.keep_ns:
                kept.append((carried(p, o, odom_T) if o is not odom_T else p, odom_T, t))
        self._items = kept
        return any(near(p, pose, dist_m, yaw_deg) for p, _, _ in kept)
