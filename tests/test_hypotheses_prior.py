"""The dead-reckoned prior of candidate poses after a loss (graph/dead_reckoning.py), added to the
hypothesis set's log-likelihood ratios and read by the supervisor, from fabricated evidence
streams (no bag, no simulation)."""

import math

import numpy as np
import pytest

from fgloc.estimators.graph.config import OdomNoise
from fgloc.estimators.graph.dead_reckoning import DeadReckoning
from fgloc.estimators.graph.hypotheses import HypothesisSet
from fgloc.estimators.graph.supervisor import Action, Evidence, Mode, Rules, State, step
from fgloc.types import matrix_from_planar

RULES = Rules(lost_after=5, ratio=1.0, confirm_s=10.0)
MATCH_COV = np.diag(np.array([0.1, 0.1, math.radians(3.0)]) ** 2)


def _dead(p_moved=0.05, pose=(0.0, 0.0, 0.0)):
    dr = DeadReckoning(OdomNoise(), p_moved=p_moved, match_cov=MATCH_COV)
    dr.start(np.array(pose, float), np.diag([0.02**2, 0.02**2, 0.01**2]), np.eye(4))
    return dr


def _evidence(hs: HypothesisSet, dr: DeadReckoning, t: float) -> Evidence:
    leader, lead = hs.leader()
    return Evidence(t, leader=leader.id, lead=lead, leader_fits=leader.mean() >= -1.5, leader_expected=dr.expected(leader.pose))


def test_the_prior_is_log_one_over_p_moved_at_the_dead_reckoned_pose_and_zero_far_from_it():
    dr = _dead(p_moved=0.05)
    assert dr.log_prior(np.zeros(3)) == pytest.approx(math.log(1 / 0.05), rel=1e-6)
    assert dr.log_prior(np.array([3.0, 0.0, 0.0])) == pytest.approx(0.0, abs=1e-9)
    assert dr.log_prior(np.array([0.0, 0.0, math.pi])) == pytest.approx(0.0, abs=1e-9)  # turned around: not near
    assert dr.expected(np.array([0.15, 0.0, 0.0])) and not dr.expected(np.array([1.0, 0.0, 0.0]))
    dr.stop()
    assert dr.log_prior(np.zeros(3)) == 0.0 and not dr.expected(np.zeros(3))
    off = DeadReckoning(OdomNoise(), p_moved=1.0, match_cov=MATCH_COV)  # p_moved 1: no prior
    off.start(np.zeros(3), np.eye(3) * 1e-4, np.eye(4))
    assert off.log_prior(np.zeros(3)) == 0.0


def test_the_dead_reckoned_pose_follows_the_odometry_and_its_uncertainty_grows_with_the_drive():
    """10 m driven straight in 0.1 m steps after a 90 deg turn: the pose is carried to (0, 10);
    the covariance grows, most across the drive (the yaw uncertainty swept along it), so a pose
    0.5 m to the side of the dead-reckoned one, outside the 99 % region at the start, is inside
    after the drive, and one 3 m off stays outside."""
    dr = _dead()
    assert not dr.expected(np.array([0.5, 0.0, math.pi / 2]))
    odom = np.eye(4)
    dr.step(matrix_from_planar(0.0, 0.0, math.pi / 2))
    for i in range(1, 101):
        dr.step(matrix_from_planar(0.0, 0.1 * i, math.pi / 2))
    assert dr.pose == pytest.approx([0.0, 10.0, math.pi / 2], abs=1e-9)
    assert dr.cov[0, 0] > 5 * dr.cov[1, 1] > 0  # across the drive (x) more than along it (y)
    assert dr.expected(np.array([0.5, 10.0, math.pi / 2])) and not dr.expected(np.array([3.0, 10.0, math.pi / 2]))
    del odom


def _two_candidates(near_score: float, far_score: float, prior):
    hs = HypothesisSet(capacity=5)
    hs.prior = prior
    o = np.eye(4)
    near = hs.propose(np.array([0.05, 0.0, 0.0]), o)
    far = hs.propose(np.array([6.0, 2.0, 1.0]), o)
    score = lambda p: near_score if p[0] < 1.0 else far_score  # noqa: E731
    return hs, near, far, score


def test_a_candidate_at_the_dead_reckoned_pose_that_fits_as_well_as_a_far_one_is_retaken_at_once():
    """Lost after failed matches: a candidate at the dead-reckoned pose and a lookalike 6 m away
    score the same (-1.6 per beam, below the absolute floor of the fit: returns hidden by
    unmapped objects). With the prior the near one is taken on the first scan; without it
    (p_moved 1) nothing is ever taken: the two cannot be told apart and neither fits."""
    dr = _dead(p_moved=0.05)
    hs, near, far, score = _two_candidates(-1.6, -1.6, dr.log_prior)
    hs.observe(score, lambda p: None)
    d = step(State(Mode.LOST), _evidence(hs, dr, 0.1), RULES)
    assert d.action is Action.START and hs.leader()[0] is near
    assert hs.leader()[1] == pytest.approx(math.log1p(0.95 / 0.05 * math.exp(-0.5 * dr.mahalanobis2(near.pose))))

    none = _dead(p_moved=1.0)
    hs, near, far, score = _two_candidates(-1.6, -1.6, none.log_prior)
    state = State(Mode.LOST)
    for i in range(50):
        hs.observe(score, lambda p: None)
        state = step(state, _evidence(hs, none, 0.1 * i), RULES).state
        assert state.mode is Mode.LOST


def test_a_far_candidate_with_decisive_evidence_still_wins_over_the_prior():
    """A kidnapping without a gap: the candidate at the dead-reckoned pose fits badly (-2.0 per
    beam), the true pose far away well (-0.3), 1.7 per evidence scan. The near one's prior edge
    (log1p(19 exp(-m^2/2)) = 2.88 at 5 cm off) outweighs one scan (2.88 - 1.7 >= 1.0): it is
    taken first; the far one beats it by the ratio on the third scan (3 x 1.7 - 2.88 = 2.2;
    2 x 1.7 - 2.88 = 0.5 is not enough) and the graph switches to it."""
    dr = _dead(p_moved=0.05)
    hs, near, far, score = _two_candidates(-2.0, -0.3, dr.log_prior)
    state = State(Mode.LOST)
    actions = []
    for i in range(10):
        hs.observe(score, lambda p: None)
        ev = _evidence(hs, dr, 0.1 * i)
        ev = Evidence(ev.stamp_s, leader=ev.leader, lead=ev.lead, leader_fits=ev.leader_fits, leader_expected=ev.leader_expected,
                      leader_tracked=hs.tracked is not None and ev.leader == hs.tracked.id)
        d = step(state, ev, RULES)
        state = d.state
        if d.action in (Action.START, Action.SWITCH):
            leader = hs.leader()[0]  # as MapGraph._act: the state after a transition starts afresh
            hs.retrack(leader.id)
            actions.append((i, d.action, leader.id))
    assert actions == [(0, Action.START, near.id), (2, Action.SWITCH, far.id)]


def test_a_pose_where_the_odometry_puts_the_robot_is_taken_without_fitting_but_one_elsewhere_is_not():
    """The supervisor: a leader below the absolute fit floor is taken only when it lies in the
    dead-reckoned pose's 99 % region (Evidence.leader_expected)."""
    ev = dict(leader=4, lead=3.0, leader_fits=False)
    assert step(State(Mode.LOST), Evidence(0.1, **ev, leader_expected=True), RULES).action is Action.START
    assert step(State(Mode.LOST), Evidence(0.1, **ev, leader_expected=False), RULES).action is Action.NONE
