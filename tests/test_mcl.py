"""MCL after nav2 AMCL: the pieces against their formulas, nav2 parameter files, and tracking /
global localization on simulated office runs (seeds 0..9 only; 1000-1099 are for benchmarks)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fgloc.errors import ConfigError
from fgloc.estimators.amcl_params import AmclParams, params_from_mapping
from fgloc.method_config import load_amcl_params
from fgloc.estimators.particles import (
    blocking_field,
    cluster_stats,
    expected_ranges,
    histogram_bins,
    kld_limit,
    kld_sample_count,
    likelihood_field_weights,
    low_variance_indices,
    sample_differential,
    sample_omni,
    scan_beams,
    uniform_free_poses,
)
from fgloc.maps.field import DistanceField
from fgloc.maps.grid import OccupancyGrid
from conftest import assert_one_line_error, run_cli


def _small_grid() -> OccupancyGrid:
    data = np.zeros((24, 30), np.int8)
    data[0, :] = data[-1, :] = 100
    data[:, 0] = data[:, -1] = 100
    data[8:12, 14] = 100
    data[18, 5:9] = 100
    data[3:5, 24:26] = -1
    return OccupancyGrid(data, 0.1, origin=(-1.0, 0.5, 0.0))


# ------------------------------------------------------------------------------- sensor models


def test_likelihood_field_matches_brute_force_nearest_obstacle():
    grid = _small_grid()
    field = DistanceField(grid, max_distance_m=0.4)
    rng = np.random.default_rng(0)
    particles = np.column_stack([rng.uniform(-0.8, 1.8, 40), rng.uniform(0.7, 2.7, 40), rng.uniform(-np.pi, np.pi, 40)])
    laser = np.eye(4)
    laser[:2, :2] = [[-1, 0], [0, -1]]  # yaw = pi mount, 0.06 m ahead
    laser[0, 3] = 0.06
    angles = np.linspace(-np.pi, np.pi, 50, endpoint=False)
    ranges = rng.uniform(0.1, 2.5, 50)
    ranges[[3, 7]] = np.inf  # no-returns are skipped
    ranges[11] = 12.0  # at range_max: skipped
    r, d, o, rmax = scan_beams(ranges, angles, 0.05, 12.0, 60, laser)
    got = likelihood_field_weights(particles, field, r, d, o, rmax, z_hit=0.5, z_rand=0.5, sigma_hit=0.2)

    occ = grid.cell_to_world(np.argwhere(grid.occupied))  # occupied cell centres
    want = np.ones(len(particles))
    for i, (px, py, pa) in enumerate(particles):
        for rng_j, a in zip(ranges, angles):
            if not np.isfinite(rng_j) or rng_j >= 12.0:
                continue
            bearing = pa + math.pi + a  # laser yaw = pi
            lx, ly = px + 0.06 * math.cos(pa), py + 0.06 * math.sin(pa)
            hx, hy = lx + rng_j * math.cos(bearing), ly + rng_j * math.sin(bearing)
            cell = grid.world_to_cell(np.array([[hx, hy]]))
            if grid.inside(cell)[0]:
                centre = grid.cell_to_world(cell)[0]
                z = min(np.min(np.hypot(*(occ - centre).T)), 0.4)
            else:
                z = 0.4
            pz = 0.5 * math.exp(-z * z / (2 * 0.2**2)) + 0.5 / 12.0
            want[i] += pz**3
    np.testing.assert_allclose(got, want, rtol=1e-9)


def test_expected_ranges_match_a_cell_by_cell_march():
    grid = _small_grid()
    field = blocking_field(grid)
    rng = np.random.default_rng(1)
    free = grid.cell_to_world(np.argwhere(grid.free))
    starts = free[rng.integers(0, len(free), 60)]
    theta = rng.uniform(-np.pi, np.pi, 60)
    got = expected_ranges(grid, field, starts[:, 0], starts[:, 1], np.cos(theta), np.sin(theta), 5.0)
    for (x, y), a, g in zip(starts, theta, got):
        t = 0.0
        while t < 5.0:
            if grid.value_at(np.array([[x + t * math.cos(a), y + t * math.sin(a)]]))[0] != 0:
                break
            t += 0.001
        assert abs(g - min(t, 5.0)) <= 0.5 * grid.resolution + 1e-3, (x, y, a, g, t)


# ------------------------------------------------------------------------------- motion models


def test_differential_motion_sample_statistics_follow_the_alphas():
    alphas = (0.02, 0.01, 0.03, 0.005, 0.0)  # small enough that no sample reverses
    old_yaw, delta = 0.3, np.array([0.25, 0.12, 0.5])
    trans = math.hypot(0.25, 0.12)
    rot1 = math.atan2(0.12, 0.25) - old_yaw
    rot2 = 0.5 - rot1
    sd_rot1 = math.sqrt(0.02 * rot1**2 + 0.01 * trans**2)
    sd_rot2 = math.sqrt(0.02 * rot2**2 + 0.01 * trans**2)
    sd_trans = math.sqrt(0.03 * trans**2 + 0.005 * (rot1**2 + rot2**2))
    n = 200_000
    start = np.tile([1.0, 2.0, -1.0], (n, 1))  # a particle elsewhere: the step is applied relative to it
    out = sample_differential(start, delta, old_yaw, alphas, np.random.default_rng(2))
    step = out[:, :2] - start[:, :2]
    dist = np.hypot(step[:, 0], step[:, 1])
    heading = np.arctan2(step[:, 1], step[:, 0]) - (-1.0)  # = rot1_hat
    dyaw = (out[:, 2] - start[:, 2] + np.pi) % (2 * np.pi) - np.pi
    assert abs(dist.mean() - trans) < 0.003
    assert abs(dist.std() / sd_trans - 1) < 0.02
    assert abs(heading.mean() - rot1) < 0.002
    assert abs(heading.std() / sd_rot1 - 1) < 0.02
    assert abs(dyaw.mean() - 0.5) < 0.002
    assert abs(dyaw.std() / math.hypot(sd_rot1, sd_rot2) - 1) < 0.02


def test_omni_motion_sample_statistics_follow_the_alphas():
    alphas = (0.2, 0.1, 0.3, 0.05, 0.4)
    old_yaw, delta = 0.0, np.array([0.3, 0.0, 0.2])
    trans, rot = 0.3, 0.2
    n = 200_000
    start = np.tile([0.0, 0.0, math.pi / 2], (n, 1))
    out = sample_omni(start, delta, old_yaw, alphas, np.random.default_rng(3))
    forward = out[:, 1]  # the particle faces +y: forward is y, strafe is -x
    strafe = out[:, 0]
    dyaw = out[:, 2] - math.pi / 2
    assert abs(forward.mean() - trans) < 0.002
    assert abs(forward.std() / math.sqrt(0.3 * trans**2 + 0.05 * rot**2) - 1) < 0.02
    assert abs(strafe.mean()) < 0.002
    assert abs(strafe.std() / math.sqrt(0.05 * rot**2 + 0.4 * trans**2) - 1) < 0.02
    assert abs(dyaw.std() / math.sqrt(0.2 * rot**2 + 0.1 * trans**2) - 1) < 0.02


# ------------------------------------------------------------------------------ KLD, resampling


def test_kld_limit_against_the_formula():
    assert kld_limit(100, pf_err=0.05, pf_z=0.99, min_particles=1, max_particles=10**6) == 1129  # by hand
    for k in (2, 5, 37, 300, 3000):
        b = 2 / (9 * (k - 1))
        n = math.ceil((k - 1) / (2 * 0.01) * (1 - b + math.sqrt(b) * 3) ** 3)
        assert kld_limit(k, pf_err=0.01, pf_z=3, min_particles=100, max_particles=5000) == min(max(n, 100), 5000)
    assert kld_limit(1, pf_err=0.05, pf_z=0.99, min_particles=500, max_particles=2000) == 2000


@pytest.mark.parametrize("k", [1, 3, 40, 150])
def test_kld_sample_count_for_a_known_number_of_bins(k):
    # candidates cycling through k bins: all k are occupied after the first k samples
    centres = np.column_stack([np.arange(k) * 0.5 + 0.25, np.full(k, 0.25), np.full(k, 0.05)])
    candidates = centres[np.arange(3000) % k]
    count = kld_sample_count(candidates, pf_err=0.05, pf_z=0.99, min_particles=50, max_particles=3000)
    assert len(np.unique(histogram_bins(candidates), axis=0)) == k
    limit = int(kld_limit(k, pf_err=0.05, pf_z=0.99, min_particles=50, max_particles=3000))
    assert count == (3000 if k == 1 else min(limit + 1, 3000))


def test_low_variance_resampling_counts_follow_the_weights():
    w = np.array([0.05, 0.15, 0.3, 0.5, 0.0])
    for seed in range(5):
        idx = low_variance_indices(w, 1000, np.random.default_rng(seed))
        counts = np.bincount(idx, minlength=len(w))
        assert np.all(np.abs(counts - 1000 * w) <= 1), counts
        assert counts[-1] == 0


def test_clusters_and_circular_covariance():
    rng = np.random.default_rng(4)
    a = np.column_stack([rng.normal(1, 0.05, 300), rng.normal(1, 0.05, 300), rng.normal(np.pi - 0.02, 0.05, 300)])
    a[:, 2] = (a[:, 2] + np.pi) % (2 * np.pi) - np.pi  # straddles the yaw wrap: still one cluster
    b = np.column_stack([rng.normal(5, 0.05, 100), rng.normal(5, 0.05, 100), rng.normal(0, 0.05, 100)])
    stats = cluster_stats(np.vstack([a, b]), np.full(400, 1 / 400))
    assert len(stats.cluster_weights) == 2
    np.testing.assert_allclose(sorted(stats.cluster_weights), [0.25, 0.75])
    best = stats.best_mean
    assert abs(best[0] - 1) < 0.02 and abs(abs(best[2]) - (np.pi - 0.02)) < 0.02
    one = cluster_stats(a, np.full(300, 1 / 300))
    assert abs(math.sqrt(one.set_cov[2, 2]) - 0.05) < 0.01
    assert abs(math.sqrt(one.set_cov[0, 0]) - 0.05) < 0.01


def test_uniform_free_poses_only_on_free_cells():
    grid = _small_grid()
    poses = uniform_free_poses(grid, 5000, np.random.default_rng(5))
    assert np.all(grid.value_at(poses[:, :2]) == 0)
    assert poses[:, 2].min() < -3.0 and poses[:, 2].max() > 3.0


# ----------------------------------------------------------------------------- nav2 parameters

NAV2_PARAMS = """\
amcl:
  ros__parameters:
    alpha1: 0.2
    alpha2: 0.2
    alpha3: 0.2
    alpha4: 0.2
    alpha5: 0.2
    base_frame_id: "base_footprint"
    beam_skip_distance: 0.5
    beam_skip_error_threshold: 0.9
    beam_skip_threshold: 0.3
    do_beamskip: false
    global_frame_id: "map"
    lambda_short: 0.1
    laser_likelihood_max_dist: 2.0
    laser_max_range: 100.0
    laser_min_range: -1.0
    laser_model_type: "likelihood_field"
    max_beams: 60
    max_particles: 3000
    min_particles: 400
    odom_frame_id: "odom"
    pf_err: 0.05
    pf_z: 0.99
    recovery_alpha_fast: 0.1
    recovery_alpha_slow: 0.001
    random_seed: -1
    resample_interval: 2
    robot_model_type: "nav2_amcl::OmniMotionModel"
    save_pose_rate: 0.5
    sigma_hit: 0.2
    tf_broadcast: true
    transform_tolerance: 1.0
    introspection_mode: "disabled"
    update_min_a: 0.2
    update_min_d: 0.25
    z_hit: 0.5
    z_max: 0.05
    z_rand: 0.5
    z_short: 0.05
    scan_topic: scan
    set_initial_pose: true
    initial_pose:
      x: 1.5
      y: -2.0
      z: 0.0
      yaw: 0.25

bt_navigator:
  ros__parameters:
    global_frame: map
    robot_base_frame: base_link
"""


def test_nav2_parameter_file(tmp_path):
    path = tmp_path / "nav2_params.yaml"
    path.write_text(NAV2_PARAMS)
    cfg = load_amcl_params(path)
    assert (cfg.max_particles, cfg.min_particles, cfg.resample_interval) == (3000, 400, 2)
    assert (cfg.recovery_alpha_slow, cfg.recovery_alpha_fast) == (0.001, 0.1)
    assert cfg.motion_model == "omnidirectional"
    assert cfg.set_initial_pose and (cfg.initial_pose.x, cfg.initial_pose.yaw) == (1.5, 0.25)
    from fgloc.estimators import mcl

    assert mcl.config_input(cfg).scan_topic == "/scan"
    assert load_amcl_params(None) == AmclParams()
    assert AmclParams().update_min_d == 0.25 and AmclParams().max_beams == 60 and AmclParams().sigma_hit == 0.2


def test_ros1_amcl_names_and_flat_layout(tmp_path):
    path = tmp_path / "amcl.yaml"
    path.write_text("odom_model_type: diff-corrected\nodom_alpha1: 0.005\nlaser_z_hit: 0.95\nkld_err: 0.01\n"
                    "laser_max_beams: 30\ninitial_pose_x: 2.0\nuse_map_topic: true\n")
    cfg = load_amcl_params(path)
    assert (cfg.alpha1, cfg.z_hit, cfg.pf_err, cfg.max_beams, cfg.initial_pose.x) == (0.005, 0.95, 0.01, 30, 2.0)
    assert cfg.motion_model == "differential"


@pytest.mark.parametrize(
    "text, key",
    [
        ("amcl:\n  ros__parameters:\n    alpha1: 0.2\n    particle_count: 100\n", "particle_count"),
        ("max_particles: lots\n", "max_particles"),
        ("robot_model_type: nav2_amcl::Tank\n", "robot_model_type"),
        ("min_particles: 900\nmax_particles: 800\n", "min_particles"),
    ],
)
def test_bad_parameter_files_name_the_file_and_key(tmp_path, text, key):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_amcl_params(path)
    assert str(path) in str(err.value) and key in str(err.value)


# --------------------------------------------------------------------------- simulated runs


def _run(sim, overrides=None, *, global_start=False):
    from fgloc import api
    from fgloc.estimators import MethodOptions
    from fgloc.eval import evaluate_trajectory
    from fgloc.io.mapfile import read_map

    sensor_log = api.load_sensor_log(sim.bag, require=("odom", "scan"))
    options = MethodOptions(
        initial_pose=None if global_start else tuple(sim.truth["start_pose_map"]),
        global_start=global_start, grid=read_map(sim.map_yaml),
    )
    result = api.localize(sensor_log, "mcl", config=params_from_mapping(overrides or {}), options=options)
    return result, evaluate_trajectory(sim.groundtruth, result.trajectory)


@pytest.fixture(scope="module")
def office_loop_defaults(office_loop):
    return _run(office_loop)


def test_tracking_with_nav2_defaults_office_loop(office_loop_defaults):
    """nav2's defaults on the uncalibrated car (odometry over-reports rotation by 15 %, alpha
    0.2, filter updates only every 0.25 m / 0.2 rad): measured ATE 0.083 m, success 80.5 %."""
    result, ev = office_loop_defaults
    assert len(result.trajectory) == ev.estimate_count == 1572  # one pose per scan
    assert ev.ate.rmse < 0.10
    assert ev.success["paper"].position >= 0.75
    assert ev.success["paper"].heading >= 0.75
    cov = result.trajectory.covariance
    assert cov is not None and np.all(cov[:, 0, 0] > 0) and np.all(cov[:, 5, 5] > 0) and np.all(cov[:, 2, 2] == 0)


@pytest.fixture(scope="module")
def office_short_runs(tmp_path_factory):
    from fgloc.sim import simulate

    base = tmp_path_factory.mktemp("mcl-short")
    return {route: simulate(base / route, world="office", route=route, seed=1) for route in ("straight", "curve")}


@pytest.mark.parametrize("route", ["loop", "straight", "curve"])
def test_tracking_reaches_the_issue_bound_with_denser_updates(route, office_loop, office_short_runs):
    """nav2 defaults with update_min_d = update_min_a = 0.1 (and, on the short runs, the start
    known to 0.1 m / 3 deg instead of nav2's 0.5 m / 15 deg spread, which a 16 s run spends
    most of its time converging from): ATE < 0.06 m, success >= 97 %."""
    sim = office_loop if route == "loop" else office_short_runs[route]
    overrides = {"update_min_d": 0.1, "update_min_a": 0.1}
    if route != "loop":
        overrides.update(initial_cov_xx=0.01, initial_cov_yy=0.01, initial_cov_aa=0.0027)
    _, ev = _run(sim, overrides)
    assert ev.ate.rmse < 0.06, ev.ate.rmse
    assert ev.success["paper"].position >= 0.97, ev.success["paper"].position
    assert ev.success["paper"].heading >= 0.97, ev.success["paper"].heading


def test_global_localization_converges_within_20_s_of_driving(office_loop):
    """Uniform start over the free space: below 0.10 m within 20 s of driving (after the 1 s
    standstill), and never lost again (below 0.30 m for the rest of the run)."""
    _, ev = _run(office_loop, global_start=True)
    err, t = ev.position_error_m, ev.time_s
    assert err[0] > 1.0  # it really started lost
    converged = next(i for i in range(len(err)) if err[i] < 0.10 and np.all(err[i:] < 0.30))
    assert t[converged] < 21.0, t[converged]


def test_cli_localize_mcl_writes_tum_and_covariance(office_short_runs, tmp_path):
    sim = office_short_runs["straight"]
    x, y, yaw = sim.truth["start_pose_map"]
    out = tmp_path / "est.tum"
    res = run_cli("localize", sim.bag, "--method", "mcl", "--map", sim.map_yaml,
                  "--initial-pose", x, y, yaw, "--out", out)
    assert res.code == 0, res.stderr
    lines = out.read_text().splitlines()
    cov_lines = (tmp_path / "est.cov.csv").read_text().splitlines()
    assert len(lines) == len(sim.scans)
    assert len([c for c in cov_lines if c and not c.startswith("#") and not c.startswith("stamp")]) == len(sim.scans)


def test_cli_mcl_without_map_is_a_usage_error(office_short_runs, tmp_path):
    res = run_cli("localize", office_short_runs["straight"].bag, "--method", "mcl", "--initial-pose", 1, 5, 0, "--out", tmp_path / "e.tum")
    assert res.code == 2
    assert not (tmp_path / "e.tum").exists()


def test_cli_bad_amcl_config_is_one_line(office_short_runs, tmp_path):
    cfg = tmp_path / "amcl.yaml"
    cfg.write_text("amcl:\n  ros__parameters:\n    alpah1: 0.2\n")
    sim = office_short_runs["straight"]
    res = run_cli("localize", sim.bag, "--method", "mcl", "--map", sim.map_yaml,
                  "--initial-pose", 1, 5, 0, "--config", cfg, "--out", tmp_path / "e.tum")
    assert_one_line_error(res, cfg)
    assert not (tmp_path / "e.tum").exists()


def test_paper_variant_ekf_motion_input(office_short_runs):
    """odom_source: ekf (the paper's MCL): the EKF of odometry + IMU drives the particles."""
    sim = office_short_runs["curve"]
    result, ev = _run(sim, {"odom_source": "ekf", "update_min_d": 0.1, "update_min_a": 0.1,
                            "initial_cov_xx": 0.01, "initial_cov_yy": 0.01, "initial_cov_aa": 0.0027})
    assert len(result.trajectory) == len(sim.scans)
    assert ev.ate.rmse < 0.08
    assert ev.success["paper"].heading >= 0.97
