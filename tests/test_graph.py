"""Factor-graph localization on the simulated office loop (seed 0): map-based online and batch,
mapless against dead reckoning, IMU preintegration against a closed form, the CLI."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from conftest import run_cli
from fgloc.api import localize
from fgloc.estimators import MethodOptions
from fgloc.estimators.graph.config import ImuNoise, OdomNoise
from fgloc.estimators.graph.factors import cov6_from_pose2, imu_params, odom_between_pose2, odom_sigmas
from fgloc.eval import evaluate_trajectory
from fgloc.io.mapfile import read_map
from fgloc.io.tum import read_tum
from fgloc.types import SensorLog


def _log(sim, imu=True) -> SensorLog:
    return SensorLog("sim", odom=sim.odom, imu=sim.imu if imu else [], scans=sim.scans, extrinsics=sim.extrinsics)


def test_odometry_noise_grows_with_distance_and_rotation():
    n = OdomNoise()
    s0 = odom_sigmas(np.array([0.0, 0.0, 0.0]), n)
    s1 = odom_sigmas(np.array([0.1, 0.0, 0.0]), n)
    s2 = odom_sigmas(np.array([0.1, 0.0, 0.2]), n)
    assert np.all(s1 > s0) and np.all(s2 > s1)
    assert s2[2] == pytest.approx(n.alpha1 * 0.2 + n.alpha2 * 0.1 + n.min_sigma_rad)


def test_odometry_between_factor_error_is_zero_at_the_measurement():
    delta = gtsam.Pose2(0.1, 0.01, 0.05)
    f = odom_between_pose2(0, 1, delta, OdomNoise())
    v = gtsam.Values()
    v.insert(0, gtsam.Pose2(1.0, 2.0, 0.3))
    v.insert(1, gtsam.Pose2(1.0, 2.0, 0.3).compose(delta))
    assert f.error(v) < 1e-12


def test_pose2_covariance_rotates_into_the_map_frame():
    cov = np.diag([0.04, 0.01, 0.001])
    c6 = cov6_from_pose2(gtsam.Pose2(0, 0, np.pi / 2), cov)
    assert c6[0, 0] == pytest.approx(0.01) and c6[1, 1] == pytest.approx(0.04) and c6[5, 5] == pytest.approx(0.001)
    assert c6[2, 2] == c6[3, 3] == c6[4, 4] == 0.0


def test_imu_preintegration_matches_constant_rate_closed_form():
    """At rest with gravity (+g up) and a constant yaw rate w plus forward specific force a
    (in the body frame) for T s: yaw = w T and, starting from rest, the closed-form body-frame
    integration of a rotating constant acceleration."""
    p = imu_params(ImuNoise(), np.eye(4))
    pim = gtsam.PreintegratedCombinedMeasurements(p, gtsam.imuBias.ConstantBias())
    w, a, dt, n = 0.5, 0.2, 0.01, 200
    for _ in range(n):
        pim.integrateMeasurement(np.array([a, 0.0, 9.80665]), np.array([0.0, 0.0, w]), dt)
    state = pim.predict(gtsam.NavState(gtsam.Pose3(), np.zeros(3)), gtsam.imuBias.ConstantBias())
    T = n * dt
    assert state.pose().rotation().yaw() == pytest.approx(w * T, abs=1e-9)
    # v(T) = a/w (sin wT, 1 - cos wT); p(T) = a/w^2 (1 - cos wT, wT - sin wT)
    v_ref = a / w * np.array([np.sin(w * T), 1 - np.cos(w * T), 0.0])
    p_ref = a / w**2 * np.array([1 - np.cos(w * T), w * T - np.sin(w * T), 0.0])
    np.testing.assert_allclose(state.velocity(), v_ref, atol=2e-3)
    np.testing.assert_allclose(state.pose().translation(), p_ref, atol=2e-3)


@pytest.fixture(scope="module")
def office(office_loop):
    return office_loop, read_map(office_loop.map_yaml)


@pytest.mark.parametrize("mode", ["online", "batch"])
def test_map_based_on_the_office_loop(office, mode):
    sim, grid = office
    r = localize(_log(sim, imu=False), "fg", options=MethodOptions(initial_pose=tuple(sim.truth["start_pose_map"]), grid=grid, mode=mode))
    ev = evaluate_trajectory(sim.groundtruth, r.trajectory)
    assert len(r.trajectory) == len(sim.scans)
    # measured 0.035 m (online and batch): the bundled map puts walls that lie on cell edges
    # into the upper cell, a half-cell (0.025 m in x and y) bias; 0.003 m with that corrected
    assert ev.ate.rmse < 0.045
    assert ev.success["strict"].both >= 0.99
    assert ev.success["paper"].both == 1.0
    assert r.trajectory.covariance is not None and np.all(r.trajectory.covariance[:, 0, 0] > 0)


def test_mapless_beats_dead_reckoning(office):
    sim, _ = office
    dr = evaluate_trajectory(sim.groundtruth, localize(_log(sim), "odom").trajectory, align_start=True)
    r = localize(_log(sim), "fg")
    fg = evaluate_trajectory(sim.groundtruth, r.trajectory, align_start=True)
    # measured on seed 0: odometry 4.40 m, EKF 1.71 m, fg (odometry twist + IMU + self-calibration)
    # 0.105 m, final drift 0.39 % of the 57 m
    assert fg.ate.rmse < 0.06 * dr.ate.rmse
    assert fg.position_error_m[-1] < 0.01 * sim.truth["path_length_m"]
    # the odometry self-calibration converges near the truth: measured angular scale 0.8702
    # (truth 0.8704), yaw per metre -0.0298 rad/m (wheel radii +0.4 % / -0.2 %: predicted
    # (eR - eL) / (2 b) = -0.0307), gyro z bias 0.00463 rad/s (initial truth 0.00524, walks)
    cal = r.run.config["odom_calibration"]
    wheels, track = sim.truth["wheels"], sim.truth["track"]
    yaw_per_m = (wheels["right_error"] - wheels["left_error"]) / (2 * track["effective_half_track_m"])
    assert cal["updates"] > 1000
    assert cal["angular_scale"] == pytest.approx(sim.truth["odometry"]["angular_factor"], abs=0.005)
    assert cal["yaw_per_m"] == pytest.approx(yaw_per_m, abs=0.004)
    assert cal["gyro_bias_z"] == pytest.approx(sim.truth["gyro"]["bias_init_rad_s"][2], abs=0.0015)


def test_cli_localize_writes_tum_and_covariance(office, tmp_path):
    sim, _ = office
    x, y, yaw = sim.truth["start_pose_map"]
    out = tmp_path / "est.tum"
    res = run_cli("localize", sim.bag, "--method", "fg", "--map", sim.map_yaml, "--initial-pose", x, y, yaw, "--out", out)
    assert res.code == 0, res.stderr
    assert out.is_file() and (tmp_path / "est.cov.csv").is_file()
    traj = read_tum(out)
    assert traj.covariance is not None and len(traj) == len(sim.scans)
    assert evaluate_trajectory(sim.groundtruth, traj).ate.rmse < 0.045


def _errors(sim, traj):
    from fgloc.types import interpolate_poses, planar_from_matrix

    gt = planar_from_matrix(interpolate_poses(sim.groundtruth.stamps_ns, sim.groundtruth.poses, traj.stamps_ns))
    t = (traj.stamps_ns - traj.stamps_ns[0]) * 1e-9
    return t, np.hypot(*(traj.planar[:, :2] - gt[:, :2]).T)


def test_global_start_converges_on_the_office_loop(office):
    """The particle-filter initialiser: uniform over the free cells, hand-over to the graph once
    unimodal and confirmed by a scan match. Measured on seed 0: hand-over after 5.6 s, and the
    error below 0.10 m from then on (ATE 0.003 m after it)."""
    sim, grid = office
    r = localize(_log(sim, imu=False), "fg", options=MethodOptions(grid=grid, global_start=True))
    t, err = _errors(sim, r.trajectory)
    assert len(r.trajectory) == len(sim.scans)
    d = r.run.diagnostics
    assert len(d["converged_stamp_ns"]) == 1
    t_conv = (d["converged_stamp_ns"][0] - r.trajectory.stamps_ns[0]) * 1e-9
    assert t_conv < 8.0
    assert np.all(err[t >= t_conv] < 0.10) and np.sqrt(np.mean(err[t >= t_conv] ** 2)) < 0.01
    # before the hand-over the particle filter's covariance is reported (large at the start)
    cov = r.trajectory.covariance
    assert cov[0, 0, 0] > 1.0 and cov[-1, 0, 0] < 0.01
    # diagnostics: one entry per scan, the first ones the initialiser's
    assert len(d["stamp_ns"]) == len(sim.scans) and d["reason"][0] == "init" and not d["accepted"][0]
    assert np.mean(d["accepted"][t >= t_conv]) > 0.95 and set(d) >= {"x", "y", "yaw", "fitness"}


def test_rearms_after_failing_matches(office):
    """A start pose 2 m off (the robot 'kidnapped' before the run): matches fail on fitness,
    the particle filter is re-armed after rearm_after of them and relocalises the robot."""
    sim, grid = office
    x, y, yaw = sim.truth["start_pose_map"]
    r = localize(_log(sim, imu=False), "fg", options=MethodOptions(initial_pose=(x + 2.0, y, yaw + 0.5), grid=grid))
    assert r.run.config["stats"]["rearms"] >= 1
    t, err = _errors(sim, r.trajectory)
    assert np.all(err[t > 15.0] < 0.10)


def test_poses_while_lost_after_a_rearm_are_dead_reckoned(office):
    """The lidar reads every range at half its length for 3 s at 30 s: the matches fail on
    fitness with the pose right and the particle filter is re-armed; until it converges the pose
    put out is the last graph pose carried on by odometry (status lost, the filter's covariance),
    not the mean of a filter spread over the whole map (fault suite, 30 % of the beams blocked:
    6 m off before)."""
    import dataclasses

    sim, grid = office
    t0 = sim.scans[0].stamp_ns
    scans = [dataclasses.replace(s, ranges=(s.ranges * 0.5).astype(np.float32)) if 30e9 <= s.stamp_ns - t0 < 33e9 else s
             for s in sim.scans]
    log = SensorLog("sim", odom=sim.odom, scans=scans, extrinsics=sim.extrinsics)
    r = localize(log, "fg", options=MethodOptions(initial_pose=tuple(sim.truth["start_pose_map"]), grid=grid))
    t, err = _errors(sim, r.trajectory)
    lost = np.array(["particle filter not converged" in why for _, _, why in r.run.status])
    assert r.run.config["stats"]["rearms"] >= 1 and lost.sum() >= 10
    assert np.all(err[lost] < 0.2)
    assert np.all(np.sqrt(r.trajectory.covariance[lost, 0, 0]) > 0.3)  # and says it does not know
    assert np.all(err[t > 40.0] < 0.10)


def test_kidnapping_is_reported_and_no_wrong_pose_claims_confidence(office):
    """Kidnapped at 40 s (carried >= 3 m, fgloc.sim.faults.kidnap): the innovation gate rejects
    the matches at once, the status turns lost within 1 s and the particle filter is re-armed;
    no pose off by more than 0.5 m is reported with status ok; after the probation the robot is
    relocalised."""
    from fgloc.sim.faults import kidnap

    sim, grid = office
    kid = kidnap(sim, 40.0, keep_s=30.0)
    r = localize(_log(kid, imu=False), "fg", options=MethodOptions(initial_pose=tuple(sim.truth["start_pose_map"]), grid=grid))
    t, err = _errors(kid, r.trajectory)
    status = np.array([s for _, s, _ in r.run.status])
    assert r.run.config["stats"]["rearms"] >= 1 and r.run.config["stats"]["dropped_gate"] >= 1
    assert np.all(status[t < 39.0] == "ok") and np.all(err[t < 39.0] < 0.05)
    first_bad = np.flatnonzero((t > 40.5) & (status == "lost"))
    assert len(first_bad) and t[first_bad[0]] < 42.5
    assert not np.any((status == "ok") & (err > 0.5))
    assert np.all(err[t > t[-1] - 3.0] < 0.10)
    reasons = {why for _, s, why in r.run.status if s != "ok"}
    assert any("particle filter" in why for why in reasons)


def _kidnap_trial(world: str, seed: int):
    """(faulted run, MethodOptions, set-down time s) of the randomised kidnapping of `world`
    loop seed `seed`, trial `seed` (fgloc.sim.faults.kidnap_trial_run)."""
    from fgloc.sim import simulate_records
    from fgloc.sim.faults import kidnap_trial_run
    from fgloc.sim.world import get_world, world_map

    sim = simulate_records(world=world, route="loop", seed=seed)
    kid = kidnap_trial_run(sim, seed)
    options = MethodOptions(initial_pose=tuple(sim.truth["start_pose_map"]), grid=world_map(get_world(world)))
    return kid, options, kid.truth["faults"][-1]["end_s"]


def _fg_config(**init):
    """fg's default config with InitConfig fields overridden."""
    from fgloc.estimators import method_module

    cfg = method_module("fg").load_config(None)
    for key, value in init.items():
        setattr(cfg.graph.init, key, value)
    return cfg


def _recovers(kid, options, set_down: float):
    """fg (default config) on a kidnapping trial: never status ok and > 0.5 m off, and within
    0.10 m from 15 s after the set-down on. Returns the result."""
    r = localize(_log(kid, imu=False), "fg", options=options)
    t, err = _errors(kid, r.trajectory)
    status = np.array([s for _, s, _ in r.run.status])
    assert not np.any((status == "ok") & (err > 0.5))
    assert np.all(err[t > set_down + 15.0] < 0.10)
    return r


def test_kidnapping_into_a_twin_room_is_not_trusted_and_is_corrected():
    """Randomised kidnapping of office loop seed 12, trial 12: a room 5 m from the truth fits
    its scans nearly as well. The default hands over to the truth: the whole-map search tracks
    both poses and a hand-over to either waits while the other fits as well. Without the
    whole-map search and that wait (init.global_search_s 0, init.rival_check false) the
    particle filter hands over to the twin; the pose that fitted best at
    the hypothesis checks is tracked and takes over once its matches fit clearly better (a
    switch). With the kidnap recovery off (configs/fg_no_kidnap_recovery.yaml, as a user would
    pass it) the graph stays 5 m off with status ok."""
    from pathlib import Path

    from fgloc.estimators import method_module

    kid, options, set_down = _kidnap_trial("office", 12)
    for cfg, switches in ((None, 0), (_fg_config(global_search_s=0.0, rival_check=False), 1)):
        r = localize(_log(kid, imu=False), "fg", config=cfg, options=options)
        t, err = _errors(kid, r.trajectory)
        status = np.array([s for _, s, _ in r.run.status])
        assert r.run.config["stats"]["switches"] >= switches
        assert not np.any((status == "ok") & (err > 0.5))
        assert np.all(err[t > set_down + 15.0] < 0.10)
    off = method_module("fg").load_config(Path(__file__).resolve().parents[1] / "configs" / "fg_no_kidnap_recovery.yaml")
    r = localize(_log(kid, imu=False), "fg", config=off, options=options)
    t, err = _errors(kid, r.trajectory)
    status = np.array([s for _, s, _ in r.run.status])
    assert r.run.config["stats"]["switches"] == 0 and np.any((status == "ok") & (err > 0.5))


def test_whole_map_search_finds_a_truth_the_particle_filter_missed():
    """Randomised kidnapping of office loop seed 16, trial 16: the truth fits its scans at
    0.94, but the filter's clusters there face the other way (0.84) and die out; the filter
    has not converged 30 s later. The whole-map search finds the truth and gives it particles:
    relocalised within 15 s, no confident wrong pose. Without it (init.global_search_s 0) the
    robot is still lost 15 s after the set-down (the filter's own clusters find the truth 23 s
    after it; before the see-through score, init.see_through_weight, never)."""
    kid, options, set_down = _kidnap_trial("office", 16)
    _recovers(kid, options, set_down)
    r = localize(_log(kid, imu=False), "fg", config=_fg_config(global_search_s=0.0), options=options)
    t, err = _errors(kid, r.trajectory)
    assert np.all(err[(t > set_down + 2.0) & (t < set_down + 15.0)] > 1.0)


def test_no_reacquisition_before_a_whole_map_search_looked_for_rivals():
    """Randomised kidnapping of office loop seed 36, trial 36: on the first scan after the
    re-arm the reacquisition (a wide search around the dead-reckoned pose) matches a room 5 m
    from the truth (0.85; the truth 0.88). A whole-map search runs before that hand-over and
    finds the truth, which vetoes it: relocalised within 15 s, never confident and wrong.
    Without the veto (init.rival_check false) the graph takes the twin room and is still
    there 15 s after the set-down."""
    kid, options, set_down = _kidnap_trial("office", 36)
    _recovers(kid, options, set_down)
    r = localize(_log(kid, imu=False), "fg", config=_fg_config(rival_check=False), options=options)
    t, err = _errors(kid, r.trajectory)
    assert np.all(err[(t > set_down + 2.0) & (t < set_down + 15.0)] > 4.0)


def test_a_kidnapping_along_the_corridor_that_keeps_fitting_is_found_by_the_watch():
    """Randomised kidnapping of office loop seed 59, trial 59: carried 3.7 m back along the
    corridor, same heading. The old pose goes on fitting (0.8, 0.97 before), so no match fails
    and nothing re-arms. The watch (init.watch_s) sees the drop, marks the pose degraded, finds
    the truth with a whole-map search and switches there: relocalised within 15 s, never
    confident and wrong. Without it (init.watch_s 0) the graph stays 3.7 m off with status ok."""
    kid, options, set_down = _kidnap_trial("office", 59)
    r = _recovers(kid, options, set_down)
    assert any("a pose 3.7 m away fits better" in why for _, _, why in r.run.status)
    r = localize(_log(kid, imu=False), "fg", config=_fg_config(watch_s=0.0), options=options)
    t, err = _errors(kid, r.trajectory)
    status = np.array([s for _, s, _ in r.run.status])
    late = (t > set_down + 5.0) & (t < set_down + 15.0)
    assert np.all(err[late] > 3.0) and np.all(status[late] == "ok")


def test_a_room_that_fits_by_seeing_through_walls_loses_to_the_truth():
    """Randomised kidnapping of office loop seed 38, trial 38: set down in the north-east
    room, whose unmapped clutter hides its walls, so a room 7 m away fits its scans about as
    well (0.77 against 0.82) - but with 6-27 % of its beams passing through mapped walls
    (the truth: < 2 %). Counting those against the fit (init.see_through_weight) relocalises
    within 15 s, never confident and wrong. Without it (weight 0) the probation in the other
    room passes and the graph reports it, 7 m off, with status ok."""
    kid, options, set_down = _kidnap_trial("office", 38)
    _recovers(kid, options, set_down)
    r = localize(_log(kid, imu=False), "fg", config=_fg_config(see_through_weight=0.0), options=options)
    t, err = _errors(kid, r.trajectory)
    status = np.array([s for _, s, _ in r.run.status])
    assert np.sum((status == "ok") & (err > 5.0)) > 50


def test_a_gap_in_the_scans_that_ends_in_a_jump_makes_the_watch_look_at_once():
    """Randomised kidnapping of warehouse loop seed 3, trial 3: set down 10 m away in the next
    aisle facing the other way, where the old pose fits the scans perfectly (1.00) for 5 s. The
    first match after the 1.1 s gap lies beyond the gate, so the watch searches the map at once
    (init.gap_watch_s): the truth fits as well, the status says so ("a pose 9.5 m away fits as
    well") and fg switches there once it fits better; never confident and wrong. Without it
    (gap_watch_s 0) the old pose is reported with status ok, 10 m off."""
    kid, options, set_down = _kidnap_trial("warehouse", 3)
    r = _recovers(kid, options, set_down)
    assert any("no scan for 1.1 s; a pose" in why and "fits as well" in why for _, _, why in r.run.status)
    r = localize(_log(kid, imu=False), "fg", config=_fg_config(gap_watch_s=0.0), options=options)
    t, err = _errors(kid, r.trajectory)
    status = np.array([s for _, s, _ in r.run.status])
    assert np.sum((status == "ok") & (err > 5.0)) > 30


def test_whole_map_search_ranks_the_true_pose_among_its_best(office):
    """GlobalSearch (the coarse lattice over the whole map): on scans along the office loop,
    the true pose is among the 8 best (within 0.4 m and 8 deg) every time."""
    from fgloc.estimators.graph.init import GlobalSearch
    from fgloc.maps.field import DistanceField
    from fgloc.match import scan_points_in_base
    from fgloc.types import interpolate_poses, planar_from_matrix, wrap_angle

    sim, grid = office
    search = GlobalSearch(DistanceField(grid, 2.0), step_m=0.25, yaw_step_rad=np.radians(5.0), max_positions=2000)
    assert 0 < len(search.cells) <= 2000
    gt = sim.groundtruth
    for scan in sim.scans[100:1000:60]:
        truth = planar_from_matrix(interpolate_poses(gt.stamps_ns, gt.poses, np.array([scan.stamp_ns]))[0])
        pts = scan_points_in_base(scan, sim.extrinsics.get(scan.frame_id, np.eye(4)), max_points=200)
        best = search.search(pts, 8)
        assert len(best) == 8
        assert any(np.hypot(*(p[:2] - truth[:2])) < 0.4 and abs(wrap_angle(p[2] - truth[2])) < np.radians(8.0) for p in best)


def test_injected_particles_sit_around_the_pose_and_replace_others(office):
    """GlobalInitializer.inject: `count` particles move next to the pose (0.05 m, 0.03 rad
    spread), the set keeps its size and uniform weights."""
    from fgloc.estimators.graph.config import InitConfig
    from fgloc.estimators.graph.init import GlobalInitializer

    _, grid = office
    init = GlobalInitializer(grid, InitConfig(max_particles=2000), np.random.default_rng(0))
    pose = np.array([5.0, 4.0, 3.1])
    init.inject(pose, 300)
    p = init.particles
    near = (np.hypot(p[:, 0] - pose[0], p[:, 1] - pose[1]) < 0.25) & (np.abs(np.angle(np.exp(1j * (p[:, 2] - pose[2])))) < 0.15)
    assert len(p) == 2000 and 300 <= near.sum() < 320
    assert np.allclose(init.weights, 1.0 / 2000)


def test_correlative_search_finds_a_pose_outside_the_matcher_basin(office):
    """The seeds of the confirming match: a 0.45 m / 4 deg offset is found to within one step."""
    from fgloc.estimators.graph.init import correlative_search
    from fgloc.maps.field import DistanceField
    from fgloc.match import scan_points_in_base
    from fgloc.types import interpolate_poses, planar_from_matrix

    sim, grid = office
    scan = sim.scans[200]
    truth = planar_from_matrix(interpolate_poses(sim.groundtruth.stamps_ns, sim.groundtruth.poses, np.array([scan.stamp_ns]))[0])
    pts = scan_points_in_base(scan, sim.extrinsics.get(scan.frame_id, np.eye(4)), max_points=200)
    start = truth + np.array([0.45, -0.3, np.radians(4.0)])
    seeds = correlative_search(DistanceField(grid, 2.0), pts, start, radius_m=0.6, step_m=0.1, radius_rad=np.radians(6.0), step_rad=np.radians(2.0))
    assert len(seeds) == 3
    best = seeds[0]
    assert np.hypot(*(best[:2] - truth[:2])) < 0.1 and abs(best[2] - truth[2]) < np.radians(2.5)


@pytest.mark.parametrize("jump", [(0.45, 0.15, 10.0), (0.9, 0.3, 25.0)])
def test_odometry_glitch_is_recovered_without_a_global_search(office, jump):
    """A jump of the odometry at 30 s (a wheel glitch; x, y in m and yaw in deg in the robot's
    frame) puts the prediction off: a moderate one is absorbed by the matcher (the gate lets a
    match through that fits as well as the recent ones), a large one outside its basin is
    found by the local search or the reacquisition; the error is back below 0.05 m within 2 s."""
    import dataclasses

    from fgloc.types import matrix_from_planar, quat_from_matrix

    sim, grid = office
    t0 = sim.odom[0].stamp_ns
    at = next(o for o in sim.odom if o.stamp_ns - t0 > 30e9).matrix
    J = at @ matrix_from_planar(jump[0], jump[1], np.radians(jump[2])) @ np.linalg.inv(at)
    odom = []
    for o in sim.odom:
        if o.stamp_ns - t0 > 30e9:
            T = J @ o.matrix
            o = dataclasses.replace(o, position=T[:3, 3].copy(), orientation=quat_from_matrix(T))
        odom.append(o)
    log = SensorLog("sim", odom=odom, scans=sim.scans, extrinsics=sim.extrinsics)
    r = localize(log, "fg", options=MethodOptions(initial_pose=tuple(sim.truth["start_pose_map"]), grid=grid))
    stats = r.run.config["stats"]
    assert stats["initialisations"] == 0  # never handed over by the global particle filter
    assert stats["local_recoveries"] + stats["reacquisitions"] >= (1 if jump[0] > 0.5 else 0)
    t, err = _errors(sim, r.trajectory)
    assert np.all(err[t > 32.0] < 0.05)
