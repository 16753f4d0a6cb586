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
    assert np.all(s1 >= s0) and s1[0] > s0[0] and np.all(s2 > s1)
    assert s2[2] ** 2 == pytest.approx(n.yaw_var_per_rad * 0.2 + n.yaw_var_per_m * 0.1 + n.min_sigma_rad**2)


def test_odometry_variance_is_a_random_walk_per_metre_and_per_radian():
    """A 1 m straight step: along-track sigma sqrt(along_var_per_m) (+ floor), far more than
    sideways; a 90 deg turn in place: yaw sigma sqrt(yaw_var_per_rad * pi / 2), far more than the
    straight's; ten 0.1 m steps sum to the variance of one 1 m step (the rate does not matter)
    but for the per-step floors; the floor is the tick quantisation tick / sqrt(6) when larger."""
    n = OdomNoise()
    floor2 = max(n.min_sigma_m, n.tick_m / np.sqrt(6)) ** 2
    straight = odom_sigmas(np.array([1.0, 0.0, 0.0]), n)
    turn = odom_sigmas(np.array([0.0, 0.0, np.pi / 2]), n)
    assert straight[0] == pytest.approx(np.sqrt(n.along_var_per_m + floor2))
    assert 0.008 < straight[0] < 0.012 and straight[1] < 0.6 * straight[0]
    assert turn[2] == pytest.approx(np.sqrt(n.yaw_var_per_rad * np.pi / 2 + n.min_sigma_rad**2))
    assert turn[2] > 0.07 and turn[2] > 5 * straight[2]
    tenth = odom_sigmas(np.array([0.1, 0.0, 0.0]), n)
    assert 10 * (tenth[0] ** 2 - floor2) == pytest.approx(straight[0] ** 2 - floor2)
    coarse = OdomNoise(tick_m=0.01, min_sigma_m=0.0)
    assert odom_sigmas(np.zeros(3), coarse)[0] == pytest.approx(0.01 / np.sqrt(6))


def test_odometry_factor_is_robust_to_a_step_the_scans_contradict():
    """Huber kernel (robust_k whitened): within k the Gaussian cost; a 10 sigma slip costs
    linearly (k |e| - k^2 / 2), far less than the Gaussian e^2 / 2; robust_k 0 is Gaussian."""
    delta = gtsam.Pose2(0.04, 0.0, 0.0)
    n = OdomNoise()
    sig = odom_sigmas(np.array([0.04, 0.0, 0.0]), n)
    v = gtsam.Values()
    v.insert(0, gtsam.Pose2())
    v.insert(1, gtsam.Pose2(0.04 + 10 * sig[0], 0.0, 0.0))  # the wheels said 4 cm, the robot moved 10 sigma more
    robust = odom_between_pose2(0, 1, delta, n).error(v)
    gauss = odom_between_pose2(0, 1, delta, OdomNoise(robust_k=0.0)).error(v)
    k = n.robust_k
    assert gauss == pytest.approx(0.5 * 100, rel=0.02)
    assert robust == pytest.approx(k * 10 - 0.5 * k * k, rel=0.02) and robust < 0.6 * gauss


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
    assert len(d["stamp_ns"]) == len(sim.scans) and d["reason"][0] == "search" and not d["accepted"][0]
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
    fitness with the pose right and the map is searched; until a candidate is taken the pose
    put out is the last graph pose carried on by odometry, or a leading candidate near it
    (status lost, the filter's covariance),
    not the mean of a filter spread over the whole map."""
    import dataclasses

    sim, grid = office
    t0 = sim.scans[0].stamp_ns
    scans = [dataclasses.replace(s, ranges=(s.ranges * 0.5).astype(np.float32)) if 30e9 <= s.stamp_ns - t0 < 33e9 else s
             for s in sim.scans]
    log = SensorLog("sim", odom=sim.odom, scans=scans, extrinsics=sim.extrinsics)
    r = localize(log, "fg", options=MethodOptions(initial_pose=tuple(sim.truth["start_pose_map"]), grid=grid))
    t, err = _errors(sim, r.trajectory)
    lost = np.array([s == "lost" and "searching the map" in why for _, s, why in r.run.status])
    assert r.run.config["stats"]["rearms"] >= 1 and lost.sum() >= 10
    # the dead-reckoned pose, or a candidate that leads within recovery.local_m of it (measured:
    # up to 1.35 m off while the half-length ranges fit a shifted pose best), never the filter's mean
    assert np.all(err[lost] < 1.5)
    assert np.all(np.sqrt(r.trajectory.covariance[lost, 0, 0]) > 0.3)  # and says it does not know
    assert np.all(err[t > 40.0] < 0.10)


def test_kidnapping_is_reported_and_no_wrong_pose_claims_confidence(office):
    """Kidnapped at 40 s (carried >= 3 m, fgloc.sim.faults.kidnap): the innovation gate rejects
    the matches at once, the status turns lost within 2.5 s and the map is searched;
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
    assert any("searching the map" in why for why in reasons)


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


def _fg_config(**recovery):
    """fg's default config with RecoveryConfig fields overridden."""
    from fgloc.estimators import method_module

    cfg = method_module("fg").load_config(None)
    for key, value in recovery.items():
        setattr(cfg.graph.recovery, key, value)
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
    its scans nearly as well. Both are held as candidates and the graph follows the one that
    leads: relocalised within 15 s, never confident and wrong."""
    kid, options, set_down = _kidnap_trial("office", 12)
    _recovers(kid, options, set_down)


@pytest.mark.parametrize("world,seed", [("office", 16), ("office", 36), ("office", 59), ("office", 38), ("warehouse", 3)])
def test_randomised_kidnappings_are_recovered_and_never_confidently_wrong(world, seed):
    """Randomised kidnappings that each defeat one simple rule: the filter's clusters miss the
    truth (office 16), a search around the dead-reckoned pose finds a twin room first (36), the
    old pose keeps fitting along a corridor (59: only its fit drops), a room fits by seeing
    through walls (38), the robot is set down in the next aisle during a gap in the scans
    (warehouse 3). Each is relocalised within 15 s of the set-down, never ok and > 0.5 m off."""
    kid, options, set_down = _kidnap_trial(world, seed)
    _recovers(kid, options, set_down)


def test_beams_through_walls_count_against_a_pose():
    """The scan likelihood of a pose whose returns lie behind a mapped wall is lower than that of
    a pose whose returns fall on the same walls unobstructed (the see-through evidence)."""
    from fgloc.maps.grid import OccupancyGrid
    from fgloc.match.search import scan_log_likelihood, shared_field

    data = np.zeros((100, 100), dtype=np.int8)  # 5 m x 5 m, 0.05 m cells
    data[:, 60] = 100  # a wall at x = 3.0 m
    data[:, 20] = 100  # and one at x = 1.0 m
    grid = OccupancyGrid(data, 0.05, (0.0, 0.0, 0.0))
    field = shared_field(grid)
    assert shared_field(grid) is field  # built once per map
    pts = np.stack([np.full(20, 1.0), np.linspace(-0.5, 0.5, 20)], axis=1)  # returns 1 m ahead
    kw = dict(sigma_m=0.1, p_rand=0.05, p_through=0.0025)
    clear = scan_log_likelihood(field, pts, np.zeros(2), np.array([2.0, 2.5, 0.0]), **kw)  # hits the x = 3 m wall
    behind = scan_log_likelihood(field, pts + [2.0, 0.0], np.zeros(2), np.array([0.0 + 0.025, 2.5, 0.0]), **kw)  # 3 m ahead, through x = 1 m
    assert clear > -0.15 and behind < np.log(0.01)


def test_whole_map_search_ranks_the_true_pose_among_its_best(office):
    """GlobalSearch (the coarse lattice over the whole map): on scans along the office loop,
    the true pose is among the 8 best (within 0.4 m and 8 deg) every time."""
    from fgloc.maps.field import DistanceField
    from fgloc.match.search import GlobalSearch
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
    from fgloc.estimators.graph.init import GlobalInitializer

    _, grid = office
    init = GlobalInitializer(grid, np.random.default_rng(0), max_particles=2000)
    pose = np.array([5.0, 4.0, 3.1])
    init.inject(pose, 300)
    p = init.particles
    near = (np.hypot(p[:, 0] - pose[0], p[:, 1] - pose[1]) < 0.25) & (np.abs(np.angle(np.exp(1j * (p[:, 2] - pose[2])))) < 0.15)
    assert len(p) == 2000 and 300 <= near.sum() < 320
    assert np.allclose(init.weights, 1.0 / 2000)


def test_correlative_search_finds_a_pose_outside_the_matcher_basin(office):
    """The seeds of the confirming match: a 0.45 m / 4 deg offset is found to within one step."""
    from fgloc.maps.field import DistanceField
    from fgloc.match.search import correlative_search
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
    found by the local search or, once lost, by the candidates; the error is back below 0.05 m within 2 s."""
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
    assert stats["rearms"] == 0 or jump[0] > 0.5  # the moderate jump never loses the pose
    assert stats["local_recoveries"] + stats["relocalisations"] >= (1 if jump[0] > 0.5 else 0)
    t, err = _errors(sim, r.trajectory)
    assert np.all(err[t > 32.0] < 0.05)
