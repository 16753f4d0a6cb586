"""Fault scenarios (fgloc.sim.faults) and the health status (issue 7, items 2 and 3)."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from fgloc import api
from fgloc.estimators import MethodOptions
from fgloc.estimators.base import Estimate, HealthMonitor
from fgloc.sim import simulate_records
from fgloc.sim import faults as F
from fgloc.sim.world import get_world, world_map

NS = 1_000_000_000


@pytest.fixture(scope="module")
def straight():
    return simulate_records(world="office", route="straight", seed=3)


@pytest.fixture(scope="module")
def loop5():
    """Office loop seed 5, the kidnap tests' run (each fault edits a copy)."""
    return simulate_records(world="office", route="loop", seed=5)


def _t(r, rec):
    return (rec.stamp_ns - r.truth["start_stamp_ns"]) / NS


def test_faults_edit_copies(straight):
    r = straight
    n_scans, n_imu = len(r.scans), len(r.imu)
    b = F.lidar_blackout(r, 3.0, 2.0)
    assert not any(3.0 <= _t(r, s) < 5.0 for s in b.scans) and len(b.scans) == n_scans - 20
    assert len(r.scans) == n_scans and "faults" not in r.truth  # the original is untouched
    assert b.truth["faults"][-1]["kind"] == "lidar_blackout"
    i = F.imu_dropout(r, 3.0, 2.0)
    assert len(i.imu) == n_imu - 200
    s = F.slip_burst(r, 3.0, 2.0, 1.5)
    before = [m for m in s.odom if _t(r, m) < 3.0]
    assert np.allclose(before[-1].position, r.odom[len(before) - 1].position)
    d_orig = np.linalg.norm(r.odom[-1].position - r.odom[0].position)
    d_slip = np.linalg.norm(s.odom[-1].position - s.odom[0].position)
    assert d_slip > d_orig + 0.3  # 2 s at 0.4 m/s, 50 % more
    bb = F.blocked_beams(r, 0.3)
    short = np.mean([np.mean(np.asarray(x.ranges) < np.asarray(y.ranges) - 0.05) for x, y in zip(bb.scans, r.scans)])
    assert 0.15 < short <= 0.31
    o = F.time_offset(r, "scan", 0.1)
    assert o.scans[0].stamp_ns == r.scans[0].stamp_ns + NS // 10 and o.odom[0].stamp_ns == r.odom[0].stamp_ns


def test_kidnap_splices_records_and_truth(loop5):
    r = loop5
    k = F.kidnap(r, 40.0, keep_s=10.0)
    f = k.truth["faults"][-1]
    assert f["kind"] == "kidnap" and f["jump_m"] >= 3.0
    for kind in (k.odom, k.imu, k.scans):
        st = np.array([m.stamp_ns for m in kind])
        assert np.all(np.diff(st) > 0)
    gt = k.groundtruth
    assert np.all(np.diff(gt.stamps_ns) > 0)
    jump = np.linalg.norm(np.diff(gt.poses[:, :2, 3], axis=0), axis=1).max()
    assert jump >= 3.0  # the truth jumps ...
    odom_step = np.linalg.norm(np.diff([m.position[:2] for m in k.odom], axis=0), axis=1).max()
    assert odom_step < 0.2  # ... the odometry does not
    assert abs(gt.duration_s - 51.0) < 0.2


def test_randomised_kidnap_trials_land_in_different_places(loop5):
    r = loop5
    trials = [F.kidnap_trial_run(r, s) for s in range(3)]
    faults = [k.truth["faults"][-1] for k in trials]
    assert all(f["kind"] == "kidnap" and f["jump_m"] >= 3.0 for f in faults)
    assert all(abs(f["other_from_s"] - f["start_s"]) >= 20.0 for f in faults)
    assert len({round(f["start_s"]) for f in faults}) == 3 and len({round(f["other_from_s"]) for f in faults}) == 3
    again = F.kidnap_trial_run(r, 1).truth["faults"][-1]
    assert again["start_s"] == faults[1]["start_s"] and again["to_pose"] == faults[1]["to_pose"]  # deterministic
    for k in trials:
        assert np.all(np.diff(k.groundtruth.stamps_ns) > 0) and abs(k.groundtruth.duration_s - (k.truth["faults"][-1]["start_s"] + 31.0)) < 0.3  # carried 1 s, 30 s kept


def test_health_monitor_thresholds(caplog):
    mon = HealthMonitor()
    cov = np.zeros((6, 6))
    assert mon.classify(Estimate(0, np.eye(4), cov))[0] == "ok"
    cov[0, 0] = 0.2**2
    assert mon.classify(Estimate(0, np.eye(4), cov))[0] == "degraded"
    cov[1, 1] = 2.0**2
    assert mon.classify(Estimate(0, np.eye(4), cov))[0] == "lost"
    assert mon.classify(Estimate(0, np.eye(4), None, status="lost", reason="x")) == ("lost", "x")
    cov[1, 1] = np.nan
    assert mon.classify(Estimate(0, np.eye(4), cov))[0] == "lost"


def test_lidar_blackout_degrades_and_recovers(tmp_path, caplog, straight):
    r = straight
    b = F.lidar_blackout(r, 4.0, 5.0)
    start = tuple(r.truth["start_pose_map"])
    with caplog.at_level(logging.INFO, logger="fgloc.estimators.base"):
        res = api.localize(F.sensor_log(b), "fg", options=MethodOptions(initial_pose=start, grid=world_map(get_world("office"))))
    status = res.run.status
    assert len(status) == len(res.trajectory)
    t = np.array([(s - r.truth["start_stamp_ns"]) / NS for s, _, _ in status])
    level = np.array([st for _, st, _ in status])
    assert np.all(level[t < 3.5] == "ok")
    after = (t >= 9.0) & (t < 9.5)
    assert after.any() and np.all(level[after] != "ok")
    assert any("no scan" in why for _, st, why in status if st != "ok")
    assert np.all(level[t > 11.0] == "ok")  # recovered
    assert "status ok -> degraded" in caplog.text and "degraded -> ok" in caplog.text
    api.write_localization(res, tmp_path / "est.tum")
    lines = (tmp_path / "est.status.csv").read_text().splitlines()
    assert lines[0].startswith("# fgloc tum ") and lines[1] == "stamp,status,reason" and len(lines) == len(status) + 2
    assert any(",degraded," in line for line in lines)


# ---------------------------------------------------------------- the fault suite, reduced (CI)
# scripts/faults.py scores every fault for every method on the whole office loop (minutes); here
# the same faults and the same scoring (F.score_run) on the loop's first 60 s, faults at 40 s as
# there (the robot is turning out of the first room then: odometry drifts most during a blackout).
SUITE_METHODS = ("odom", "ekf", "mcl", "fg")
SUITE_START_S = 40.0


def _localize(sim, method, grid):
    from fgloc.estimators import method_module

    uses_map = method_module(method).MAP != "none"
    options = MethodOptions(initial_pose=tuple(float(v) for v in sim.truth["start_pose_map"]), grid=grid if uses_map else None)
    return api.localize(F.sensor_log(sim), method, options=options)


class _Suite(dict):
    """fault -> (run, {method: (LocalizeResult, score)}), with a short repr: pytest prints a
    failing test's arguments, and the records' repr takes minutes."""

    def __repr__(self) -> str:
        return f"<fault suite: {', '.join(self)}>"


@pytest.fixture(scope="module")
def suite():
    """fault -> (run, {method: (LocalizeResult, score)})."""
    logging.disable(logging.WARNING)
    try:
        base = simulate_records(world="office", route="loop", seed=1)
        short = F.trim(base, 60.0)
        office = world_map(get_world("office"))
        moved, stale = F.furniture_moved("office", "loop", 1)
        runs = {
            "none": (short, office),
            "blackout": (F.lidar_blackout(short, SUITE_START_S, 5.0), office),
            "imu": (F.imu_dropout(short, SUITE_START_S, 5.0), office),
            "slip": (F.slip_burst(short, SUITE_START_S, 3.0, 1.5), office),
            "blocked": (F.blocked_beams(short, 0.3), office),
            "offset": (F.time_offset(short, "scan", 0.1), office),
            "kidnap": (F.kidnap(base, 30.0, keep_s=20.0), office),
            "furniture": (F.trim(moved, 60.0), stale),
            "corridor": (F.trim(F.corridor_run("straight", 1), 60.0), world_map(get_world("corridor"))),
        }
        out = _Suite()
        clean: dict = {}
        for fault, (sim, grid) in runs.items():
            scores = {}
            for method in SUITE_METHODS:
                res = _localize(sim, method, grid)
                scores[method] = (res, F.score_run(res, sim, clean.get(method)))
            if fault == "none":
                clean = {m: s for m, (_, s) in scores.items()}
            out[fault] = (sim, scores)
        return out
    finally:
        logging.disable(logging.NOTSET)


def test_suite_every_method_runs_every_fault_with_a_status_per_pose(suite):
    assert set(suite) == {"none", "blackout", "imu", "slip", "blocked", "offset", "kidnap", "furniture", "corridor"}
    for fault, (sim, scores) in suite.items():
        for method, (res, s) in scores.items():
            n = len(res.trajectory)
            assert n >= 0.9 * len(sim.scans), (fault, method, n)  # one pose per scan (blackout: none meanwhile)
            assert len(res.run.status) == n and {st for _, st, _ in res.run.status} <= {"ok", "degraded", "lost"}
            assert np.isfinite(s["ate_m"]), (fault, method)
            assert np.all(np.isfinite(res.trajectory.poses)), (fault, method)


def test_suite_fg_rides_through_a_5s_lidar_blackout(suite):
    s = suite["blackout"][1]["fg"][1]
    assert s["noticed"]  # the input gap
    # ridden through: back within 0.10 m less than 1 s after the scans return, the error meanwhile no
    # more than the dead reckoning over the gap (<= 0.24 m here, while turning), never confidently wrong.
    # (At ebae05c fg gated out the first match after the gap, relocalised 5 m off and reported that ok.)
    assert s["recovered"] and s["recovery_s"] < 1.0 and s["max_err_m"] < 0.5, s
    assert s["confident_wrong"] == 0


def test_suite_fg_rides_through_sensor_faults(suite):
    s = {fault: suite[fault][1]["fg"][1] for fault in suite}
    assert s["imu"]["max_err_m"] < 0.05 and s["slip"]["max_err_m"] < 0.10 and s["slip"]["recovered"]
    assert s["offset"]["ate_m"] < 0.10 and s["blocked"]["ate_m"] < 0.10
    for fault in ("none", "imu", "slip", "blocked", "offset", "furniture"):
        assert s[fault]["confident_wrong"] == 0, fault


def test_suite_mcl_notices_the_blackout_and_recovers(suite):
    s = suite["blackout"][1]["mcl"][1]
    assert s["noticed"] and s["recovered"] and s["max_err_m"] < 1.5
    clean = suite["none"][1]["mcl"][1]
    assert clean["ate_m"] < 0.15


def test_suite_dead_reckoning_cannot_notice_a_kidnap_but_fg_does(suite):
    sim, scores = suite["kidnap"]
    f = sim.truth["faults"][-1]
    res = scores["fg"][0]
    t = np.array([(st - sim.truth["start_stamp_ns"]) / NS for st, _, _ in res.run.status])
    level = np.array([st for _, st, _ in res.run.status])
    assert np.all(level[t < f["start_s"] - 1.0] == "ok")
    assert np.any(level[(t >= f["start_s"]) & (t <= f["end_s"] + 15.0)] != "ok")  # noticed within 15 s
    for method in ("odom", "ekf"):
        assert scores[method][1]["max_err_m"] > 0.8 * f["jump_m"], method  # carried off with the robot


def test_suite_furniture_moved(suite):
    sim, scores = suite["furniture"]
    f = sim.truth["faults"][-1]
    assert f["moved"] == f["boxes"] == 6 and f["added"] == 3
    # the stale map (old boxes drawn in, new ones missing) costs the map-based methods little
    assert scores["fg"][1]["ate_m"] < 0.05
    assert scores["mcl"][1]["ate_m"] < 0.20


def test_suite_featureless_corridor(suite):
    sim, scores = suite["corridor"]
    f = sim.truth["faults"][-1]
    assert f["kind"] == "featureless_corridor" and 40.0 < f["start_s"] < 46.0
    res, s = scores["fg"]
    t, err = _errors(res, sim)
    level = np.array([st for _, st, _ in res.run.status])
    early = t < f["start_s"] - 15.0  # in room A and the corridor's first metres: fg tracks, status ok
    assert err[early].max() < 0.10 and np.all(level[early] == "ok")
    # two parallel walls only: fg says so within 10 s of entering the stretch
    assert s["noticed"] and np.any(level[(t >= f["start_s"]) & (t <= f["start_s"] + 10.0)] != "ok")
    # and keeps track: the walls fix heading and the offset across the corridor (partial factors),
    # only the position along it is dead-reckoned (was 0.5 m off and 10 deg by 40 s, 3 m by 60 s)
    assert err.max() < 0.15 and s["confident_wrong"] == 0


def _errors(res, sim):
    """Seconds from the run's start and the position error of each pose."""
    from fgloc.types import interpolate_poses

    gt = sim.groundtruth
    stamps = res.trajectory.stamps_ns
    truth = interpolate_poses(gt.stamps_ns, gt.poses, np.clip(stamps, gt.stamps_ns[0], gt.stamps_ns[-1]))
    err = np.linalg.norm(res.trajectory.poses[:, :2, 3] - truth[:, :2, 3], axis=1)
    return (stamps - sim.truth["start_stamp_ns"]) / NS, err


def test_corridor_world_routes_and_bundled_map():
    from conftest import REPO

    from fgloc.io.mapfile import read_map
    from fgloc.sim.config import SimConfig
    from fgloc.sim.scenario import make_controller, make_lidar
    from fgloc.sim.world import CORRIDOR_LENGTH_M, EXTRA_WORLD_NAMES, ROUTE_NAMES

    assert "corridor" in EXTRA_WORLD_NAMES
    w = get_world("corridor")
    grid = world_map(w)
    assert read_map(REPO / "maps" / "corridor.yaml") == grid  # maps/corridor.* is scripts/make_worlds.py's output
    assert set(w.routes) == set(ROUTE_NAMES)
    controller = make_controller(SimConfig())
    for name, route in w.routes.items():
        xy = controller.run(route).poses[::2, :2]
        assert w.clearance(xy).min() > 0.3 and np.all(grid.value_at(xy) == 0), name
    # from the corridor's middle every return of a noise-free scan lies on one of its two walls
    lidar = make_lidar(SimConfig(), np.random.default_rng(0))
    pose = np.array([6.0 + CORRIDOR_LENGTH_M / 2, 3.0, 0.3])
    r = lidar.true_ranges(pose, w.segments, w.circles)
    hit = np.isfinite(r) & (r <= lidar.range_max)
    angles = pose[2] + lidar.angle_min + lidar.angle_increment * np.arange(lidar.beams)
    y = pose[1] + r[hit] * np.sin(angles[hit])
    assert hit.mean() > 0.8 and np.all(np.minimum(np.abs(y - 2.1), np.abs(y - 3.9)) < 1e-6)


def test_furniture_moved_map_holds_the_old_boxes():
    moved, stale = F.furniture_moved("office", "straight", 0, added=2)
    f = moved.truth["faults"][-1]
    office = get_world("office")
    old = np.array([p.mean(axis=0) for p in office.clutter_polygons])
    assert np.all(stale.value_at(old) == 100)  # the map was made with the furniture where it stood
    assert np.all(world_map(office).value_at(old) == 0)
    assert f["moved"] >= 1 and f["added"] == 2
    new = np.array([[(a + b) / 2, (c + d) / 2] for a, b, c, d in f["new_boxes"]])
    assert np.all(stale.value_at(new) == 0)  # ... and without the boxes that came later
    # the lidar sees the change: scans differ from the same run in the unchanged world
    same = simulate_records(world="office", route="straight", seed=0)
    changed = []
    for a, b in zip(moved.scans, same.scans):
        ra, rb = np.asarray(a.ranges, float), np.asarray(b.ranges, float)
        both = np.isfinite(ra) & np.isfinite(rb)
        moved_far = np.abs(np.where(both, ra, 0.0) - np.where(both, rb, 0.0)) > 0.1
        changed.append(np.mean((np.isfinite(ra) != np.isfinite(rb)) | moved_far))
    assert np.mean(changed) > 0.02
