"""The candidate sources of the map-based graph (graph/mapbased.py `MapGraph` inherits them):
while the pose is in doubt they propose poses to the hypothesis set, which scores them; none of
them decides which pose is followed (graph/supervisor.py does).

    _spread()    (re)start the particle filter uniform over the free space, and search at once
    _propose()   the filter's clusters, the whole-map search when the schedule says it is due,
                 and the neighbourhood of the pose held before a loss, each refined by a local
                 correlative search and scan match before it is proposed
"""

from __future__ import annotations

import math

import numpy as np

from fgloc.estimators.graph.hypotheses import SAME_DEG, SAME_M, carried
from fgloc.estimators.graph.init import GlobalInitializer
from fgloc.estimators.graph.supervisor import Mode
from fgloc.match.search import GlobalSearch, refine_near
from fgloc.types import ScanRecord, planar_from_matrix

INJECT_SHARE = 0.05  # of the filter's particles put around each new pose a whole-map search found
REACQUIRE_DEG = 30.0  # yaw window (+-) of the search around the pose held before a loss


class CandidateSources:
    """Mixin of MapGraph: uses its grid, field, matcher, config, hypotheses, schedule, state,
    stats, `_filter`, `_search`, `_dead`, `carry`, `_continuous`."""

    def _spread(self) -> None:
        """(Re)start the particle filter uniform over the free space, and search at once."""
        if self._filter is None:
            self._filter = GlobalInitializer(self.grid, np.random.default_rng(self.cfg.recovery.seed), max_particles=self.cfg.recovery.particles,
                                             field=self.field)
        else:
            self._filter.reset()
        self.schedule.restart()

    def _propose(self, scan: ScanRecord, pts: np.ndarray, origin: np.ndarray, ext: np.ndarray, odom_T: np.ndarray) -> None:
        r = self.cfg.recovery
        f = self._filter
        if f is not None and f.update(scan, planar_from_matrix(odom_T), ext):  # the filter's clusters
            for mean, _, _ in f.clusters(r.hypotheses, 0.02):
                # the held pose follows its own scan match (observe); one refined lately ended where it did then
                if self.hyps.holding(mean) is not None or self.schedule.recent.near(mean, odom_T, scan.stamp_ns, SAME_M, SAME_DEG):
                    continue
                found = self._refine(pts, origin, mean, r.local_m, 0.15, math.radians(6.0))
                self.schedule.recent.add(mean if found is None else found, odom_T, scan.stamp_ns)
                if found is not None:
                    self.hyps.propose(found, odom_T)
        if not self.schedule.due(scan.stamp_ns):
            return
        self.stats["searches"] += 1
        # the interval grows only while the followed pose matched every scan since its doubt, with no gap (the set holds its neighbours)
        self.schedule.ran(scan.stamp_ns, followed=self.state.mode.tracking and self._continuous)
        if self._search is None:
            self._search = GlobalSearch(self.field, yaw_step_rad=math.radians(r.search_yaw_deg), max_positions=r.search_positions)
        cell_m, cell_deg = self._search.step_m / math.sqrt(2.0), math.degrees(self._search.yaws[1] - self._search.yaws[0])
        for seed in self._search.search(pts, 2 * r.hypotheses):  # the whole-map search
            if self.hyps.holding(seed, cell_m, cell_deg) is not None or self.schedule.recent.near(seed, odom_T, scan.stamp_ns, max(SAME_M, cell_m), max(SAME_DEG, cell_deg)):
                continue  # a held pose, or one refined lately, lies within this seed's lattice cell
            found = self._refine(pts, origin, seed, self._search.step_m, 0.1, math.radians(6.0))  # +-1 lattice step: the lattice point nearest a pose lies within 0.71 step of it
            self.schedule.recent.add(seed if found is None else found, odom_T, scan.stamp_ns)
            if found is not None:
                h = self.hyps.propose(found, odom_T)
                if f is not None and not h.scores:  # sensor resetting: the filter's own samples can miss it
                    f.inject(found, max(20, int(INJECT_SHARE * len(f.particles))))
        if self.state.mode is Mode.LOST and self._dead is not None:  # around the pose held before the loss
            centre = self.carry.pose if self.carry is not None and self.carry.active else carried(self._dead[0], self._dead[1], odom_T)
            found = self._refine(pts, origin, centre, r.local_m, 0.1, math.radians(REACQUIRE_DEG))
            if found is not None:
                self.hyps.propose(found, odom_T)

    def _refine(self, pts: np.ndarray, origin: np.ndarray, centre: np.ndarray, radius_m: float, step_m: float, radius_rad: float):
        r = self.cfg.recovery
        return refine_near(self.matcher, self.field, pts, origin, centre, radius_m=radius_m, step_m=step_m, radius_rad=radius_rad,
                           sigma_m=r.sigma_m, p_rand=r.p_rand, p_through=r.p_through)

