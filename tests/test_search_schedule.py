"""graph/search_schedule.py: when the whole map is searched, from fabricated evidence (no bag)."""

from fgloc.estimators.graph.search_schedule import MAX_DOUBLINGS, SearchSchedule

S = 1_000_000_000  # ns per second


def _times(sched: SearchSchedule, levels, until_s: float, step_s: float = 0.1) -> list[float]:
    """Stamps (s) at which a search runs on a scan every step_s, the followed pose's level at the
    k-th search levels(k) (None: no pose followed)."""
    out = []
    for i in range(int(until_s / step_s) + 1):
        t = round(i * step_s * S)
        if sched.due(t):
            sched.ran(t, levels(len(out)))
            out.append(t / S)
    return out


def test_no_pose_followed_searches_every_period():
    assert _times(SearchSchedule(1.0), lambda k: None, 5.0) == [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]


def test_a_pose_that_fits_no_worse_is_searched_for_at_doubling_intervals():
    # the first search at once, one more a period later, then 2, 4, 8 s apart
    assert _times(SearchSchedule(1.0), lambda k: -0.2, 16.0) == [0.0, 1.0, 2.0, 4.0, 8.0, 16.0]


def test_the_interval_stops_growing():
    t = _times(SearchSchedule(1.0), lambda k: -0.2, 200.0, step_s=0.5)
    gaps = [b - a for a, b in zip(t, t[1:])]
    assert max(gaps) == 2**MAX_DOUBLINGS and gaps[-1] == gaps[-2] == 2**MAX_DOUBLINGS


def test_a_pose_that_fits_worse_at_every_search_is_searched_for_every_period():
    assert _times(SearchSchedule(1.0), lambda k: -0.2 - 0.1 * k, 5.0) == [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]


def test_a_new_low_of_the_fit_returns_to_the_period():
    # no worse for four searches (0, 1, 2, 4 s), then below every level before at the search at 8 s
    levels = [-0.2, -0.2, -0.2, -0.2, -0.5, -0.3, -0.3]
    assert _times(SearchSchedule(1.0), lambda k: levels[min(k, len(levels) - 1)], 14.0) == [0.0, 1.0, 2.0, 4.0, 8.0, 9.0, 10.0, 12.0]


def test_a_lost_match_brings_the_next_search_forward():
    s = SearchSchedule(1.0)
    for t in (0, 1, 2, 4):
        assert s.due(t * S)
        s.ran(t * S, -0.2)
    assert not s.due(7 * S)  # next at 8 s
    s.evidence_lost()
    assert s.due(5 * S)  # one period after the last search
    s.ran(5 * S, -0.2)
    assert not s.due(int(5.9 * S)) and s.due(6 * S)  # and the doubling starts again


def test_restart_searches_at_once_and_forgets_the_low():
    s = SearchSchedule(1.0)
    for t in (0, 1, 2, 4):
        s.ran(t * S, -0.9)
    s.restart()
    assert s.due(4 * S + 1)
    s.ran(5 * S, -0.5)  # a new doubt: its first search is at the period again, though -0.5 > -0.9
    assert not s.due(int(5.9 * S)) and s.due(6 * S)


def test_period_zero_never_searches():
    s = SearchSchedule(0.0)
    assert not any(s.due(t * S) for t in range(10))
