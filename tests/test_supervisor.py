"""The map-based graph's supervisor and hypothesis set, driven by fabricated evidence streams
(no bag, no simulation): the switching rule, the transition table, the status."""

import math

import numpy as np
import pytest

from fgloc.estimators.graph.hypotheses import FitLevel, HypothesisSet, carried, lead_over, log_ratio
from fgloc.estimators.graph.supervisor import TRANSITIONS, Action, Event, Evidence, Mode, Rules, State, status, step
from fgloc.types import matrix_from_planar

RULES = Rules(lost_after=5, ratio=1.0, confirm_s=10.0)


def _run(state: State, stream):
    """Feed (stamp s, Evidence kwargs) pairs; return the states and decisions."""
    out = []
    for t, kw in stream:
        d = step(state, Evidence(t, **kw), RULES)
        out.append(d)
        state = d.state
    return out


def _first(decisions, action):
    return next((i for i, d in enumerate(decisions) if d.action is action), None)


def test_decisive_evidence_is_taken_on_one_scan():
    """Lost; on its first scan candidate 7 beats every other by 1.5 (>= ratio 1.0): taken at once,
    with no hold time."""
    ds = _run(State(Mode.LOST), [(0.1, dict(leader=7, lead=1.5, leader_fits=True))])
    assert ds[0].action is Action.START and ds[0].event is Event.TAKEN and ds[0].state.mode is Mode.CONFIRMING


def test_weak_evidence_is_taken_once_its_accumulated_ratio_reaches_the_threshold():
    """Lost; candidate 3's ratio grows by 0.08 per scan (a weak lead accumulating): taken on the
    scan it reaches 1.0 (the 13th), never before."""
    stream = [(i / 10, dict(leader=3, lead=0.08 * (i + 1), leader_fits=True)) for i in range(30)]
    ds = _run(State(Mode.GLOBAL), stream)
    i = _first(ds, Action.START)
    assert i == 12 and all(d.action is Action.NONE for d in ds[:12])


def test_a_leader_that_does_not_fit_the_scan_is_never_taken():
    ds = _run(State(Mode.LOST), [(i / 10, dict(leader=1, lead=math.inf, leader_fits=False)) for i in range(100)])
    assert all(d.action is Action.NONE and d.state.mode is Mode.LOST for d in ds)


def test_confirming_settles_after_confirm_s_and_switches_to_a_pose_that_leads():
    """CONFIRMING entered at 0 s: the tracked pose leads until 4 s, then pose 9 leads, by less
    than the ratio until 6 s: a switch at 6 s (no settling before confirm_s = 10 s); then pose 9
    (now tracked) settles at 16 s."""
    def kw(t):
        if t < 4.0:
            return dict(leader=1, lead=1.5, leader_tracked=True, leader_fits=True)
        if t < 6.0 - 1e-9:
            return dict(leader=9, lead=0.5, leader_tracked=False, leader_fits=True)
        if t < 6.0 + 1e-9:
            return dict(leader=9, lead=1.2, leader_tracked=False, leader_fits=True)
        return dict(leader=9, lead=1.5, leader_tracked=True, leader_fits=True)
    stream = [(i / 10, kw(i / 10)) for i in range(200)]
    ds = _run(State(Mode.CONFIRMING, 0.0), stream)
    i = _first(ds, Action.SWITCH)
    assert stream[i][0] == pytest.approx(6.0) and ds[i].state.mode is Mode.CONFIRMING
    j = next(k for k, d in enumerate(ds) if d.state.mode is Mode.TRACKING)
    assert stream[j][0] == pytest.approx(16.0) and ds[j].event is Event.SETTLED


def test_an_ambiguous_pose_stays_degraded_while_a_rival_fits_as_well():
    """A rival 6 m away within the ratio: never settled, never switched, status degraded saying so."""
    stream = [(i / 10, dict(leader=1, lead=0.3, leader_tracked=True, leader_fits=True, rival_m=6.0)) for i in range(300)]
    ds = _run(State(Mode.CONFIRMING, 0.0), stream)
    assert all(d.state.mode is Mode.CONFIRMING and d.action is Action.NONE for d in ds)
    st, why = status(ds[-1].state, Evidence(29.9, rival_m=6.0), RULES)
    assert st == "degraded" and "6.0 m away fits as well" in why


def test_tracking_doubt_and_failures():
    """TRACKING: a doubt opens AMBIGUOUS (searches, degraded), lost_after failures in a row lose
    the pose; fewer only degrade the status; the status is a query (the state is unchanged)."""
    s = State(Mode.TRACKING)
    d = step(s, Evidence(1.0, doubt="no scan for 1.5 s", leader=0, lead=math.inf, leader_tracked=True, leader_fits=True), RULES)
    assert d.state.mode is Mode.AMBIGUOUS and d.event is Event.DOUBT
    assert status(d.state, Evidence(1.0, doubt="no scan for 1.5 s"), RULES)[0] == "degraded"
    ds = _run(s, [(i / 10, dict(failures=i + 1, why="gate")) for i in range(6)])
    assert [x.state.mode for x in ds[:4]] == [Mode.TRACKING] * 4 and ds[4].action is Action.LOSE and ds[4].state.mode is Mode.LOST
    ev = Evidence(0.1, failures=2, why="fitness 0.30 < 0.5")
    assert status(s, ev, RULES) == ("degraded", "scan match rejected (fitness 0.30 < 0.5)") and s.mode is Mode.TRACKING
    assert status(s, Evidence(0.1), RULES) == ("ok", "")
    assert status(State(Mode.LOST), Evidence(0.1), RULES)[0] == "lost"


def test_every_transition_leaves_its_mode_by_a_named_event():
    for (mode, event), (to, action) in TRANSITIONS.items():
        assert isinstance(event, Event) and isinstance(to, Mode) and isinstance(action, Action)
        assert (action is Action.START) == (mode in (Mode.GLOBAL, Mode.LOST))
    assert {m for m, _ in TRANSITIONS} == set(Mode)


def _score_at(truth, sigma=0.3):
    """A fabricated scan likelihood: best at `truth`, falling with the distance to it."""
    return lambda pose: -0.1 - float(np.hypot(*(np.asarray(pose[:2]) - truth[:2]))) ** 2 / (2 * sigma**2) * 0.1


def test_hypotheses_are_carried_by_odometry_scored_and_the_best_leads():
    hs = HypothesisSet(capacity=3)
    o0 = matrix_from_planar(0.0, 0.0, 0.0)
    hs.propose(np.array([1.0, 0.0, 0.0]), o0)
    hs.propose(np.array([5.0, 5.0, math.pi / 2]), o0)
    hs.propose(np.array([1.2, 0.1, 0.05]), o0)  # near the first: the same hypothesis
    assert len(hs) == 2
    o1 = matrix_from_planar(1.0, 0.0, 0.0)  # drove 1 m forward
    hs.propagate(o1)
    poses = sorted(tuple(np.round(h.pose, 6)) for h in hs.items)
    assert poses[0] == pytest.approx((2.0, 0.0, 0.0)) and poses[1] == pytest.approx((5.0, 6.0, math.pi / 2))
    truth = np.array([2.0, 0.0, 0.0])
    for _ in range(5):
        hs.observe(_score_at(truth), lambda p: None)
    leader, lead = hs.leader()
    assert np.allclose(leader.pose[:2], truth[:2]) and lead > 1.0
    assert hs.rivals(leader, 0.1) == []


def test_a_young_rival_is_compared_over_the_scans_both_were_scored_on():
    hs = HypothesisSet(capacity=5)
    o = np.eye(4)
    old = hs.propose(np.zeros(3), o)
    for _ in range(10):
        old.scores.append(-1.0)
    old.scores.append(-0.2)  # fits well only on the last scan
    young = hs.propose(np.array([4.0, 0.0, 0.0]), o)
    young.scores.append(-0.3)
    assert lead_over(old, young) == pytest.approx(0.1) and lead_over(young, old) == pytest.approx(-0.1)


def test_prune_keeps_the_tracked_pose_and_the_best_others():
    hs = HypothesisSet(capacity=3)
    o = np.eye(4)
    hs.track(np.zeros(3), o).scores.extend([-2.0] * 6)  # tracked, fitting badly: kept
    for i, s in enumerate([-0.2, -0.5, -0.3, -1.9]):
        hs.propose(np.array([3.0 * (i + 1), 0.0, 0.0]), o).scores.extend([s] * 6)
    hs.prune()
    kept = sorted(round(h.mean(), 3) for h in hs.items)
    assert len(hs) == 3 and hs.tracked is not None and kept == [-2.0, -0.3, -0.2]


def test_a_hopeless_pose_is_dropped():
    hs = HypothesisSet(capacity=5)
    o = np.eye(4)
    hs.propose(np.zeros(3), o).scores.extend([-0.2] * 6)
    hs.propose(np.array([5.0, 0.0, 0.0]), o).scores.extend([-1.5] * 6)
    hs.prune()
    assert len(hs) == 1


def test_poses_that_converge_are_merged_keeping_the_older():
    hs = HypothesisSet(capacity=5)
    o = np.eye(4)
    a = hs.propose(np.zeros(3), o)
    a.scores.extend([-0.2] * 5)
    b = hs.propose(np.array([1.0, 0.0, 0.0]), o)
    hs.observe(lambda p: -0.2, lambda p: np.array([0.1, 0.0, 0.0]))  # both match to the same place
    assert hs.items == [a] and len(a.scores) == 6 and b not in hs.items


def test_carried_composes_in_the_pose_frame():
    p = carried(np.array([1.0, 2.0, math.pi / 2]), np.eye(4), matrix_from_planar(1.0, 0.0, 0.0))
    assert p == pytest.approx([1.0, 3.0, math.pi / 2])


def test_fit_level_sees_a_drop_and_forgets_it_on_reset():
    f = FitLevel(ratio=0.9)
    for _ in range(40):
        f.add(0.95)
    assert not f.dropped and f.usual == pytest.approx(0.95)
    for _ in range(4):
        f.add(0.80)
    assert not f.dropped  # 4 of the last 10: the median still usual
    for _ in range(2):
        f.add(0.80)
    assert f.dropped and f.recent_median == pytest.approx(0.80)  # below 0.9 x 0.95
    f.reset()
    for _ in range(30):
        f.add(0.80)
    assert not f.dropped


def _set_evidence(hs: HypothesisSet, ratio: float) -> Evidence:
    """The supervisor's evidence from a hypothesis set (as the map-based graph builds it)."""
    leader, lead = hs.leader()
    tracked = hs.tracked
    rivals = hs.rivals(tracked, ratio) if tracked is not None else []
    return dict(leader=leader.id, lead=lead, leader_tracked=leader.tracked, leader_fits=True,
                rival_m=float(np.hypot(*(rivals[0].pose[:2] - tracked.pose[:2]))) if rivals else None)


@pytest.mark.parametrize("mode", [Mode.CONFIRMING, Mode.AMBIGUOUS])
def test_two_poses_that_fit_alike_never_give_status_ok(mode):
    """The tracked pose and a lookalike 6 m away score the same (+- 0.02 noise) on 400 scans
    taken along the drive: the ratio never reaches 1.0, the status stays degraded and names the
    rival, and no switch happens."""
    rng = np.random.default_rng(0)
    hs = HypothesisSet(capacity=5)
    o = np.eye(4)
    hs.track(np.zeros(3), o)
    hs.propose(np.array([6.0, 0.0, 0.0]), o)
    state = State(mode, 0.0)
    for i in range(400):
        noise = {id(h): rng.normal(0.0, 0.02) for h in hs.items}
        hs.observe(lambda p, _n=noise: -0.1 + _n[id(next(h for h in hs.items if h.pose is p))], lambda p: None)
        ev = Evidence(i / 10, **_set_evidence(hs, RULES.ratio))
        d = step(state, ev, RULES)
        state = d.state
        assert d.action is Action.NONE and state.mode is mode
        st, why = status(state, ev, RULES)
        assert st == "degraded" and "6.0 m away fits as well" in why
    assert abs(log_ratio(*hs.items)) < 1.0


def test_evidence_accumulates_only_on_scans_that_count():
    """Scores of scans that do not count as new evidence (the robot stood still) enter the fit
    but not the log-likelihood ratio: 50 scans from one spot with a lead of 0.1 count once."""
    hs = HypothesisSet(capacity=5)
    o = np.eye(4)
    a = hs.propose(np.zeros(3), o)
    b = hs.propose(np.array([5.0, 0.0, 0.0]), o)
    score = lambda p: -0.1 if p[0] < 1.0 else -0.2  # noqa: E731
    for i in range(50):
        hs.observe(score, lambda p: None, new_evidence=i == 0)
    assert log_ratio(a, b) == pytest.approx(0.1) and len(a.scores) == 20
    for _ in range(9):
        hs.observe(score, lambda p: None, new_evidence=True)
    assert log_ratio(a, b) == pytest.approx(1.0) and log_ratio(b, a) == pytest.approx(-1.0)
    leader, lead = hs.leader()
    assert leader is a and lead == pytest.approx(1.0)


def test_a_new_rival_blocks_the_leader_until_compared():
    """A pose proposed after the leader has been scored alone: ratio 0 over it until both are
    scored on an evidence scan (a rival not yet compared is not beaten)."""
    hs = HypothesisSet(capacity=5)
    o = np.eye(4)
    a = hs.propose(np.zeros(3), o)
    hs.observe(lambda p: -0.1, lambda p: None)
    assert hs.leader() == (a, math.inf)
    b = hs.propose(np.array([5.0, 0.0, 0.0]), o)
    b.scores.append(-1.5)  # its first score, from the proposing source
    assert hs.leader()[1] == 0.0
    hs.observe(lambda p: -0.1 if p[0] < 1.0 else -1.5, lambda p: None)
    assert hs.leader()[0] is a and hs.leader()[1] == pytest.approx(1.4)


def test_ambiguous_is_degraded_until_the_tracked_pose_beats_every_rival():
    """In doubt (AMBIGUOUS) the status is degraded even with no rival yet; a decisive lead of the
    tracked pose settles at once (no hold time)."""
    s = State(Mode.AMBIGUOUS, 5.0)
    assert status(s, Evidence(5.1, doubt="no scan for 1.2 s", leader=0, lead=0.4, leader_tracked=True, leader_fits=True), RULES)[0] == "degraded"
    d = step(s, Evidence(5.1, doubt="no scan for 1.2 s", leader=0, lead=1.2, leader_tracked=True, leader_fits=True), RULES)
    assert d.event is Event.SETTLED and d.state.mode is Mode.TRACKING
    assert status(d.state, Evidence(5.2), RULES) == ("ok", "")


def test_a_scan_counts_as_new_evidence_once_its_returns_moved_two_sigma():
    """MapGraph._new_evidence on a 10 m room (sigma_m 0.1: 0.2 m): the first scan counts; 0.1 m
    of driving does not, 0.25 m does; turning 0.03 rad with returns 5 m away (0.15 m) does not,
    0.05 rad (0.25 m) does, each measured from the last counted scan."""
    from fgloc.estimators.graph.config import GraphConfig
    from fgloc.estimators.graph.mapbased import MapGraph
    from fgloc.maps.grid import OccupancyGrid

    data = np.zeros((100, 100), np.int8)
    data[[0, -1], :] = 100
    data[:, [0, -1]] = 100
    g = MapGraph(OccupancyGrid(data, 0.1), {}, GraphConfig(), initial_pose=(5.0, 5.0, 0.0), mode="online")
    ang = np.linspace(-math.pi, math.pi, 90, endpoint=False)
    pts, origin = 5.0 * np.stack([np.cos(ang), np.sin(ang)], axis=1), np.zeros(2)
    steps = [((0.0, 0.0, 0.0), True), ((0.1, 0.0, 0.0), False), ((0.25, 0.0, 0.0), True),
             ((0.25, 0.0, 0.03), False), ((0.25, 0.0, 0.05), True)]
    assert [g._new_evidence(pts, origin, matrix_from_planar(*p)) for p, _ in steps] == [want for _, want in steps]


def test_a_pose_elsewhere_overtakes_an_ambiguous_pose_only_after_a_gap_or_a_failed_match():
    """AMBIGUOUS (the tracked pose's fit dropped); pose 4 elsewhere beats it decisively on every
    scan. While every scan still matches at the tracked pose with no gap (continuous), it is kept
    (degraded); once a match fails (continuous false), pose 4 is switched to on that scan."""
    stream = [(i / 10, dict(leader=4, lead=3.0, leader_fits=True, doubt="fit dropped", continuous=i < 20, failures=int(i >= 20)))
              for i in range(30)]
    ds = _run(State(Mode.AMBIGUOUS, since_s=0.0), stream)
    assert all(d.action is Action.NONE and d.state.mode is Mode.AMBIGUOUS for d in ds[:20])
    assert status(ds[10].state, Evidence(1.0, leader=4, lead=3.0, leader_fits=True, doubt="fit dropped", continuous=True, rival_m=50.0), RULES)[0] == "degraded"
    assert ds[20].action is Action.SWITCH and ds[20].event is Event.OVERTAKEN
    # CONFIRMING (a relocalised guess) is not protected: the same evidence switches at once
    ds = _run(State(Mode.CONFIRMING, since_s=0.0), [(0.1, dict(leader=4, lead=3.0, leader_fits=True, continuous=True))])
    assert ds[0].action is Action.SWITCH


def test_a_continuously_matched_doubt_ends_when_no_rival_has_evidence_of_its_own():
    """AMBIGUOUS with every scan matched (continuous): a rival that merely ties the tracked pose
    (ratio 0 over it, a look-alike or a candidate not yet compared) settles the doubt on that
    scan; a rival that beats the tracked pose by the ratio keeps it in doubt (degraded) until its
    lead falls below the ratio; after a failed match (not continuous) a tie keeps the doubt."""
    tie = dict(leader=0, lead=0.0, leader_tracked=True, leader_fits=True, doubt="fit dropped", continuous=True, beaten_by=0.0, rival_m=20.0)
    d = step(State(Mode.AMBIGUOUS, since_s=0.0), Evidence(0.1, **tie), RULES)
    assert d.event is Event.SETTLED and d.state.mode is Mode.TRACKING and d.action is Action.NONE
    # a rival ahead by 3.0, falling by 0.25 a scan: in doubt while its lead is >= 1.0 (9 scans), then settled
    stream = [(i / 10, dict(leader=4, lead=3.0 - 0.25 * i, leader_fits=True, doubt="fit dropped", continuous=True,
                            beaten_by=3.0 - 0.25 * i, rival_m=20.0)) for i in range(12)]
    ds = _run(State(Mode.AMBIGUOUS, since_s=0.0), stream)
    assert [d.state.mode for d in ds[:9]] == [Mode.AMBIGUOUS] * 9 and all(d.action is Action.NONE for d in ds)
    assert status(ds[4].state, Evidence(0.4, **stream[4][1]), RULES)[0] == "degraded"
    assert ds[9].event is Event.SETTLED and ds[9].state.mode is Mode.TRACKING
    # not continuous (a match failed since the doubt arose): a tie is no evidence for the tracked pose either
    d = step(State(Mode.AMBIGUOUS, since_s=0.0), Evidence(0.1, **{**tie, "continuous": False}), RULES)
    assert d.event is None and d.state.mode is Mode.AMBIGUOUS
    # not measured (None): the tracked pose must beat every rival, as before
    d = step(State(Mode.AMBIGUOUS, since_s=0.0), Evidence(0.1, **{**tie, "beaten_by": None}), RULES)
    assert d.event is None and d.state.mode is Mode.AMBIGUOUS
