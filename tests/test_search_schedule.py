"""graph/search_schedule.py: when the whole map is searched, from fabricated evidence (no bag)."""

from fgloc.estimators.graph.search_schedule import MAX_DOUBLINGS, SearchSchedule

S = 1_000_000_000  # ns per second


def _times(sched: SearchSchedule, followed: bool, until_s: float, step_s: float = 0.1, lost_at=()) -> list[float]:
    """Stamps (s) at which a search runs on a scan every step_s; the followed pose loses evidence
    at the scans at lost_at (s)."""
    out = []
    for i in range(int(until_s / step_s) + 1):
        t = round(i * step_s * S)
        if any(abs(t / S - x) < 1e-9 for x in lost_at):
            sched.evidence_lost()
        if sched.due(t):
            sched.ran(t, followed=followed)
            out.append(t / S)
    return out


def test_no_pose_followed_searches_every_period():
    assert _times(SearchSchedule(1.0), False, 5.0) == [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]


def test_a_followed_pose_is_searched_for_at_doubling_intervals():
    # the first search at once, the next ones 1, 2, 4, 8 s apart
    assert _times(SearchSchedule(1.0), True, 16.0) == [0.0, 1.0, 3.0, 7.0, 15.0]


def test_the_interval_stops_growing():
    t = _times(SearchSchedule(1.0), True, 200.0, step_s=0.5)
    gaps = [b - a for a, b in zip(t, t[1:])]
    assert max(gaps) == 2**MAX_DOUBLINGS and gaps[-1] == gaps[-2] == 2**MAX_DOUBLINGS


def test_lost_evidence_returns_to_the_period():
    # searches at 0, 1, 3, 7 (the next due at 15); a failed match at 7.5 s: the next a period
    # after the one at 7 s, then doubling again from the period
    assert _times(SearchSchedule(1.0), True, 14.0, lost_at=(7.5,)) == [0.0, 1.0, 3.0, 7.0, 8.0, 9.0, 11.0]


def test_a_lost_match_brings_the_next_search_forward():
    s = SearchSchedule(1.0)
    for t in (0, 1, 3, 7):
        assert s.due(t * S)
        s.ran(t * S, followed=True)
    assert not s.due(14 * S)  # next at 15 s
    s.evidence_lost()
    assert s.due(8 * S)  # one period after the last search
    s.ran(8 * S, followed=True)
    assert not s.due(int(8.9 * S)) and s.due(9 * S)  # and the doubling starts again


def test_restart_searches_at_once_and_from_the_period():
    s = SearchSchedule(1.0)
    for t in (0, 1, 2, 4):
        s.ran(t * S, followed=True)
    s.restart()
    assert s.due(4 * S + 1)
    s.ran(5 * S, followed=True)  # a new doubt: its first interval is the period again
    assert not s.due(int(5.9 * S)) and s.due(6 * S)


def test_period_zero_never_searches():
    s = SearchSchedule(0.0)
    assert not any(s.due(t * S) for t in range(10))


def test_a_pose_refined_lately_is_known_where_the_odometry_carried_it_until_it_is_two_periods_old():
    """RecentProposals: a refined pose (2, 0, 0) carried by 1 m of straight driving is found at
    (3, 0, 0), not at its old place; it is forgotten after 2 x the search period, and at restart()."""
    import numpy as np

    from fgloc.types import matrix_from_planar

    sched = SearchSchedule(period_s=1.0)
    o0, o1 = matrix_from_planar(0.0, 0.0, 0.0), matrix_from_planar(1.0, 0.0, 0.0)
    sched.recent.add(np.array([2.0, 0.0, 0.0]), o0, 0)
    assert sched.recent.near(np.array([3.0, 0.1, 0.05]), o1, int(0.5e9), 0.5, 10.0)
    assert not sched.recent.near(np.array([2.0, 0.0, 0.0]), o1, int(0.6e9), 0.5, 10.0)
    assert not sched.recent.near(np.array([3.0, 0.0, 0.5]), o1, int(0.7e9), 0.5, 10.0)  # 29 deg off
    assert sched.recent.near(np.array([3.0, 0.0, 0.0]), o1, int(1.9e9), 0.5, 10.0)
    assert not sched.recent.near(np.array([3.0, 0.0, 0.0]), o1, int(2.0e9), 0.5, 10.0) and len(sched.recent) == 0
    sched.recent.add(np.array([2.0, 0.0, 0.0]), o0, 0)
    sched.restart()
    assert not sched.recent.near(np.array([2.0, 0.0, 0.0]), o0, 1, 0.5, 10.0)
    assert len(SearchSchedule(period_s=0.0).recent) == 0  # no search: nothing remembered
    off = SearchSchedule(period_s=0.0)
    off.recent.add(np.array([2.0, 0.0, 0.0]), o0, 0)
    assert not off.recent.near(np.array([2.0, 0.0, 0.0]), o0, 1, 0.5, 10.0)
