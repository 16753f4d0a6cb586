"""fg lost off the map (graph/lost_carry.py): a gap in the scans while the robot is beyond the
map's edge drops the lidar submap, the map match and the lidar odometry fail together and the
pose is lost. The last tracked pose is carried on (lidar odometry restarted from it), it is put
out, and a candidate far from it is not put out until it has led it by the ratio for the
confirmation time; the registration covariance grows by the scatter it shows."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from fgloc.estimators.graph.config import LidarOdomConfig, MatchConfig
from fgloc.estimators.graph.lidar_odom import LidarOdometry
from fgloc.estimators.graph.supervisor import Action, Event, Evidence, Mode, Rules, State, status, step
from fgloc.types import planar_from_matrix
from offmap_run import localize_on_half, room_scan, simulate_corridor

MAPPED_X = 7.0  # the map knows the office world only west of this
GAP_X = 9.5  # the scans stop for GAP_S on the way out, this far east (2.5 m beyond the map)
GAP_S = 1.5


@pytest.fixture(scope="module")
def lost_off_the_map():
    return run_lost_off_the_map()


def run_lost_off_the_map():
    """The office corridor from x = 5 east to 11.5 and back to 5.5, on a map of x < 7 only, at 5
    scans a second, with the scans stopped for GAP_S at x = GAP_X on the way out."""
    world, sim = simulate_corridor("out-and-back-short", (5.0, 5.25, 0.0), 11.5, 5.5, seed=5)
    gs = sim.groundtruth.stamps_ns
    gx = planar_from_matrix(sim.groundtruth.poses)[:, 0]
    t_gap = int(gs[np.argmax(gx > GAP_X)])
    scans = [s for s in sim.scans[::2] if not (t_gap <= s.stamp_ns < t_gap + int(GAP_S * 1e9))]
    assert len(scans) < len(sim.scans[::2]) - 5
    r, truth = localize_on_half(world, sim, scans, MAPPED_X, "sim-offmap-gap")
    return sim, r, truth, t_gap


def test_a_pose_lost_off_the_map_is_carried_and_put_out(lost_off_the_map):
    sim, r, truth, t_gap = lost_off_the_map
    T = r.trajectory
    est = planar_from_matrix(T.poses)
    err = np.hypot(*(est[:, :2] - truth[:, :2]).T)
    stats = r.run.config["stats"]
    assert stats["rearms"] >= 1  # the gap dropped the submap: the map and the lidar odometry failed together
    why = [w for _, _, w in r.run.status]
    carried = np.array([w.startswith("off the map, lost the map match: carried by lidar odometry") for w in why])
    assert carried.sum() >= 5
    st = np.array([s for _, s, _ in r.run.status])
    assert np.all(st[carried] == "degraded")
    # every pose put out, lost or not, is the carried one or the map's: never a candidate metres away
    assert err.max() < 0.3, float(err.max())
    after = np.flatnonzero(T.stamps_ns > t_gap)
    back = after[truth[after, 0] < MAPPED_X - 1.0]
    assert len(back) > 10 and err[back].max() < 0.1  # back on the map, at the pose carried there
    assert st[back[-10:]].tolist().count("lost") == 0


def test_a_far_candidate_is_taken_only_after_leading_for_the_hold():
    rules = Rules(ratio=1.0, confirm_s=10.0)
    state = State(Mode.LOST, since_s=0.0)
    far = dict(leader=7, lead=5.0, leader_fits=True, hold_s=10.0)
    taken_at = None
    for t in np.arange(1.0, 14.0, 0.5):
        d = step(state, Evidence(float(t), **far), rules)
        state = d.state
        if d.action is Action.START:
            taken_at = float(t)
            break
    assert taken_at == 11.0  # led from 1.0 s on; taken once it held the lead 10 s
    # the lead broken midway (another pose led a scan) restarts the hold
    state = State(Mode.LOST, since_s=0.0)
    for t in np.arange(1.0, 14.0, 0.5):
        ev = Evidence(float(t), **(dict(far, leader=8) if t == 6.0 else far))
        d = step(state, ev, rules)
        state = d.state
        assert d.action is not Action.START or t >= 16.0
    # without a hold (no carried pose) it is taken at once, as before
    d = step(State(Mode.LOST, since_s=0.0), Evidence(1.0, leader=7, lead=5.0, leader_fits=True), rules)
    assert d.action is Action.START and d.event is Event.TAKEN


def test_a_lost_pose_carried_by_lidar_odometry_is_degraded():
    ev = Evidence(10.0, lost_carried_m=2.46)
    assert status(State(Mode.LOST), ev, Rules()) == ("degraded", "off the map, lost the map match: carried by lidar odometry (2.5 m since the loss)")
    assert status(State(Mode.LOST), Evidence(10.0), Rules())[0] == "lost"


def test_the_registration_covariance_grows_by_its_scatter_against_the_odometry():
    """Registrations whose increments agree with the wheel odometry within their covariances keep
    the matcher's covariance; ones that scatter by more than they claim (here the scans are taken
    1-2 cm off where the odometry, sigma 1 mm, says) are inflated by that scatter."""
    rng = np.random.default_rng(1)
    q = np.diag([0.05, 0.05, 0.02]) ** 2
    lo = LidarOdometry(LidarOdomConfig(), MatchConfig(), resolution_m=0.05)
    lo.insert(room_scan(rng, 0, 0, 0), gtsam.Pose2(0, 0, 0))
    honest = [lo.register(room_scan(rng, 0.2, 0.0, 0.0), gtsam.Pose2(0, 0, 0), np.array([0.2, 0.0, 0.0]), q) for _ in range(5)]
    assert all(s is not None and s.inflation == 1.0 for s in honest)
    tight = np.diag([0.001, 0.001, 0.0005]) ** 2
    lo2 = LidarOdometry(LidarOdomConfig(), MatchConfig(), resolution_m=0.05)
    lo2.insert(room_scan(rng, 0, 0, 0), gtsam.Pose2(0, 0, 0))
    steps = []
    for i in range(6):
        off = 0.015 * (1 if i % 2 else -1)
        s = lo2.register(room_scan(rng, 0.2 + off, off, 0.0), gtsam.Pose2(0, 0, 0), np.array([0.2, 0.0, 0.0]), tight, prev_cov=np.diag([0.02, 0.02, 0.01]) ** 2)
        assert s is not None  # within the gate (the previous pose's marginal): accepted
        steps.append(s)
    assert steps[-1].inflation > 3.0, [s.inflation for s in steps]
    raw = steps[-1].covariance / steps[-1].inflation
    assert np.all(np.diag(steps[-1].covariance) > 3.0 * np.diag(raw))
    assert lo2.stats["lidar_odom_inflation"] >= steps[-1].inflation
