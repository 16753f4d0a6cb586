"""fg off the map: a simulated robot drives out of the mapped half of a world and back. Lidar
odometry carries the pose (status "degraded: off the map", never lost), and it comes back onto
the map without a jump larger than its uncertainty."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

from fgloc.estimators.graph.config import LidarOdomConfig, MatchConfig
from fgloc.estimators.graph.lidar_odom import LidarOdometry
from fgloc.estimators.graph.supervisor import Evidence, Mode, Rules, State, status
from fgloc.maps.grid import UNKNOWN
from fgloc.types import interpolate_poses, planar_from_matrix
from offmap_run import localize_on_half, room_scan, simulate_corridor

MAPPED_X = 7.0  # the map knows the office world only west of this


@pytest.fixture(scope="module")
def out_and_back(tmp_path_factory):
    """The office corridor (y = 5.25) from x = 1 east to x = 13.5 and back to x = 2: about 6.5 m
    each way beyond the mapped half, where the lidar sees walls, doors and the corridor's end the
    map does not have (and, down the corridor, a few mapped walls)."""
    world, sim = simulate_corridor("out-and-back", (1.0, 5.25, 0.0), 13.5, 2.0, seed=3)
    r, truth = localize_on_half(world, sim, sim.scans, MAPPED_X, "sim-offmap")
    return sim, r, truth


def test_off_the_map_is_degraded_never_lost(out_and_back):
    sim, r, truth = out_and_back
    st = [s for _, s, _ in r.run.status]
    why = [w for _, _, w in r.run.status]
    assert len(st) == len(truth)
    assert "lost" not in st
    off = np.array([s == "degraded" and w.startswith("off the map (") for s, w in zip(st, why)])
    assert off.sum() >= 30  # scans with too few returns on mapped walls, carried by lidar odometry
    assert np.all(truth[off, 0] > MAPPED_X)  # only beyond the map's edge
    stats = r.run.config["stats"]
    assert stats["rearms"] == 0 and stats["relocalisations"] == 0
    assert stats["lidar_odom"] >= off.sum()


def test_back_on_the_map_without_a_jump(out_and_back):
    sim, r, truth = out_and_back
    T = r.trajectory
    est = planar_from_matrix(T.poses)
    err = np.hypot(*(est[:, :2] - truth[:, :2]).T)
    out = np.flatnonzero(truth[:, 0] > MAPPED_X)
    back = np.flatnonzero((truth[:, 0] < MAPPED_X - 1.0) & (np.arange(len(truth)) > out[-1]))
    assert len(back) > 20
    assert err[out].max() < 0.15  # lidar and wheel odometry carried the pose beyond the map
    assert err[back].max() < 0.1  # back on the map: no wrong pull at the map's edge
    # back on the map, no jump beyond 3 sigma: each step of the pose against the odometry's step
    # over the 10 scans after every off-map stretch, in units of the position sigma before it
    ostamps = np.array([m.stamp_ns for m in sim.odom])
    odom = interpolate_poses(ostamps, np.stack([m.matrix for m in sim.odom]), T.stamps_ns)
    d_est = np.linalg.inv(T.poses[:-1]) @ T.poses[1:]
    d_odom = np.linalg.inv(odom[:-1]) @ odom[1:]
    jump = np.linalg.norm((np.linalg.inv(d_odom) @ d_est)[:, :2, 3], axis=1)
    sigma = np.sqrt(T.covariance[:-1, 0, 0] + T.covariance[:-1, 1, 1])
    off = np.array([w.startswith("off the map (") for _, _, w in r.run.status])
    ends = np.flatnonzero(off[:-1] & ~off[1:])
    assert len(ends) >= 1
    steps = np.unique(np.concatenate([np.arange(i, min(i + 10, len(jump))) for i in ends]))
    assert np.all(jump[steps] <= 3 * sigma[steps]), float((jump[steps] / sigma[steps]).max())


def test_the_covariance_grows_while_lidar_odometry_carries_the_pose(out_and_back):
    """Beyond the map the pose is dead reckoning on scans: its covariance grows by each
    registration's covariance (the lidar between factor), so over the longest off-map stretch the
    position sigma at least doubles, and the error stays within 3 sigma there (an honest gate for
    the map match that ends the stretch)."""
    sim, r, truth = out_and_back
    T = r.trajectory
    est = planar_from_matrix(T.poses)
    err = np.hypot(*(est[:, :2] - truth[:, :2]).T)
    sigma = np.sqrt(T.covariance[:, 0, 0] + T.covariance[:, 1, 1])
    off = np.array([w.startswith("off the map (") for _, _, w in r.run.status])
    edges = np.flatnonzero(np.diff(np.concatenate([[0], off.astype(int), [0]])))
    runs = list(zip(edges[::2], edges[1::2]))
    a, b = max(runs, key=lambda ab: ab[1] - ab[0])
    assert b - a >= 30
    assert sigma[b - 1] >= 2.0 * sigma[a], (sigma[a], sigma[b - 1])
    assert np.all(np.diff(sigma[a:b]) > -0.1 * sigma[a:b - 1])  # no shrinking without a map match
    assert np.all(err[off] <= 3.0 * sigma[off]), float((err[off] / sigma[off]).max())


def test_lidar_odometry_recovers_a_known_step_and_rejects_a_teleport():
    import gtsam

    rng = np.random.default_rng(0)

    def scan_at(x, y, yaw):
        return room_scan(rng, x, y, yaw)

    lo = LidarOdometry(LidarOdomConfig(), MatchConfig(), resolution_m=0.05)
    lo.insert(scan_at(0, 0, 0), gtsam.Pose2(0, 0, 0))
    q = np.diag([0.05, 0.05, 0.05]) ** 2
    step = lo.register(scan_at(0.3, 0.1, 0.05), gtsam.Pose2(0, 0, 0), np.array([0.25, 0.05, 0.03]), q)
    assert step is not None
    np.testing.assert_allclose(step.delta, [0.3, 0.1, 0.05], atol=0.01)
    sd = np.sqrt(np.diag(step.covariance))
    assert np.all(sd < 0.01) and np.all(sd > 1e-4)
    # the odometry says the robot stood still, the scan was taken 1 m away in x and y: not believed
    assert lo.register(scan_at(1.0, 1.0, 0.0), gtsam.Pose2(0, 0, 0), np.zeros(3), q) is None


def test_off_the_map_status_names_the_distance():
    ev = Evidence(10.0, failures=0, offmap_m=3.25)
    assert status(State(Mode.TRACKING), ev, Rules()) == ("degraded", "off the map (3.2 m since the last map match)")
    assert status(State(Mode.LOST), ev, Rules())[0] == "lost"


def test_offmap_benchmark_writes_its_numbers_with_the_command(tmp_path):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import offmap

    rows = [offmap.Row("intel", "fg", 100, 0.0312, 0.02, 0.004, 0.0, 0.1, 0.21, 12.0)]
    path = tmp_path / "offmap.txt"
    offmap.write_report(rows, path, "python benchmarks/offmap.py intel")
    text = path.read_text()
    assert text.startswith("$ python benchmarks/offmap.py intel\n")
    assert "| intel | fg | 100 | 0.0312 | 0.0200 | 0.4 | 0.0 | 10.0 | 0.21 | 12 |" in text


def test_a_scan_carried_by_lidar_odometry_is_degraded_not_a_failure():
    ev = Evidence(10.0, failures=0, why="fitness 0.31 < 0.5", carried=True)
    assert status(State(Mode.TRACKING), ev, Rules()) == ("degraded", "scan match rejected (fitness 0.31 < 0.5); carried by lidar odometry")
    assert status(State(Mode.TRACKING), dataclasses.replace(ev, carried=False), Rules()) == ("ok", "")


def test_a_map_match_beyond_the_gate_raises_a_doubt_only_when_it_fits_better():
    from types import SimpleNamespace

    from fgloc.estimators.graph.gate_doubt import fits_beyond_gate

    pose = np.array([0.0, 0.0, 0.0])
    far = np.array([1.2, 0.0, 0.0])  # a pose of its own (beyond hypotheses.SAME_M)

    def outcome(reason, match_pose):
        return SimpleNamespace(reason=reason, pose=pose, match_pose=match_pose, chi2=80.0)

    # the scan fits at the matched pose (-0.2 per beam) and poorly at the tracked one (-1.5)
    def score(p):
        return -0.2 if np.allclose(p, far) else -1.5

    floor = -1.0
    assert fits_beyond_gate(outcome("gate", far), score, floor) == "a map match 1.20 m away fits better, beyond the gate (chi2 80)"
    assert fits_beyond_gate(outcome("fitness", far), score, floor) == ""  # rejected for its fit, not by the gate
    assert fits_beyond_gate(outcome("gate", np.array([0.3, 0.0, 0.0])), score, floor) == ""  # one hypothesis with the pose
    assert fits_beyond_gate(outcome("gate", far), lambda p: -1.5 if np.allclose(p, far) else -0.2, floor) == ""  # fits worse
    assert fits_beyond_gate(outcome("gate", far), lambda p: -1.2 if np.allclose(p, far) else -2.0, floor) == ""  # fits nowhere
    assert fits_beyond_gate(None, score, floor) == ""


def test_a_return_in_unknown_space_is_no_evidence_against_a_pose():
    """A map that knows x < 5 m of a wall at y = 4 m. At the true pose half the returns hit the
    mapped wall and half go on along it into the unknown half; a look-alike 3 m west and 0.12 m
    south puts them on known ground, each 0.12 m short of the wall. The full scan likelihood
    scores the unknown returns as random ones and prefers the look-alike; the partial-map one
    (graph/partial_map.py) scores them as an average hit and prefers the truth. A beam that
    crosses the mapped wall still counts against a pose."""
    from fgloc.estimators.graph.partial_map import hit_log_likelihood, partial_map_log_likelihood
    from fgloc.maps.grid import FREE, OCCUPIED, OccupancyGrid
    from fgloc.match.search import scan_log_likelihood, shared_field

    data = np.full((120, 200), UNKNOWN, dtype=np.int8)  # 10 m x 6 m, 0.05 m cells
    data[:81, :100] = FREE  # known: x < 5 m, y <= 4 m
    data[80, :100] = OCCUPIED  # the wall at y = 4 m
    field = shared_field(OccupancyGrid(data, 0.05, (0.0, 0.0, 0.0)))
    pts = np.stack([np.linspace(-4.0, 2.0, 60), np.full(60, 2.0)], axis=1)  # returns 2 m to the left
    kw = dict(sigma_m=0.1, p_rand=0.05, p_through=0.0025)
    truth, lookalike = np.array([6.0, 2.025, 0.0]), np.array([3.0, 1.905, 0.0])
    full = [scan_log_likelihood(field, pts, np.zeros(2), p, **kw) for p in (truth, lookalike)]
    part = [partial_map_log_likelihood(field, pts, np.zeros(2), p, **kw) for p in (truth, lookalike)]
    assert full[0] < full[1] - 0.1  # the bias: the look-alike wins on the full model
    assert part[0] > part[1] + 0.2  # no evidence against the truth's unknown returns: it wins
    assert -0.6 < hit_log_likelihood(0.1, 0.05) < -0.3 < part[0]
    behind = np.stack([np.linspace(-2.0, 1.0, 30), np.full(30, 3.5)], axis=1)  # 1.5 m beyond the wall, in unknown space
    assert partial_map_log_likelihood(field, behind, np.zeros(2), np.array([2.0, 2.0, 0.0]), **kw) < np.log(0.01)
    # the hypothesis set's score: the partial model at the held (tracked) pose only; a candidate
    # the map proposed is scored by the full model, so the truth held wins, and a look-alike held
    # against the true pose proposed as a candidate loses too
    from types import SimpleNamespace

    from fgloc.estimators.graph.partial_map import held_pose_score

    def full_score(p):
        return scan_log_likelihood(field, pts, np.zeros(2), p, **kw)

    held = SimpleNamespace(pose=truth.copy())
    score = held_pose_score(full_score, field, pts, np.zeros(2), lambda: held, **kw)
    assert score(truth) == part[0] and score(lookalike) == full[1] and score(truth) > score(lookalike)
    assert held_pose_score(full_score, field, pts, np.zeros(2), lambda: None, **kw)(truth) == full[0]
