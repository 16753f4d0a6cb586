"""The simulator: calibration manoeuvres, determinism, collision-free routes, lidar geometry,
IMU statics, bundled maps and the written outputs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pydantic
import pytest

from fgloc.errors import FglocError
from fgloc.io.mapfile import read_map
from fgloc.io.tum import read_tum
from fgloc.sim import SimConfig, World, get_world, simulate, simulate_records, world_map
from fgloc.sim.scenario import make_controller
from fgloc.sim.sensors import LidarModel, cast_rays
from fgloc.sim.world import ROUTE_NAMES, WORLD_NAMES, Route, Wait

REPO = Path(__file__).resolve().parent.parent
ROBOT_RADIUS_M = 0.12
SEED = 7  # fixed test seed; 1000-1099 are reserved for benchmarks


def _config(**sections) -> SimConfig:
    return SimConfig.model_validate(sections)


def _odom_heading_change(result) -> float:
    yaw = np.array([r.planar[2] for r in result.odom])
    return float(np.unwrap(yaw)[-1] - yaw[0])


# ---------------------------------------------------------------- calibration manoeuvres
@pytest.mark.parametrize("seed", [SEED, 11])
def test_calib_1m_distance_error_equals_radius_error(seed):
    # slip noise is on (1 % per wheel per physics step at 200 Hz): over the ~1300 steps of the
    # run it averages to ~0.02 %, well inside the 0.1 % tolerance; one encoder count is 0.013 %.
    e = 0.02
    cfg = _config(wheels={"left_error": e, "right_error": e})
    res = simulate_records(world="office", route="calib-1m", seed=seed, config=cfg)
    gt = res.groundtruth
    true_dist = float(np.linalg.norm(gt.xy[-1] - gt.xy[0]))
    odom_dist = float(np.linalg.norm(res.odom[-1].position[:2]))
    assert true_dist == pytest.approx(1.0, abs=1e-9)  # the route is defined by the true motion
    assert true_dist / odom_dist == pytest.approx(1.0 + e, rel=1e-3)
    assert res.truth["odometry"]["linear_factor"] == pytest.approx(1.0 + e, rel=1e-12)


@pytest.mark.parametrize("seed", [SEED, 11])
def test_calib_360_heading_error_equals_track_factor(seed):
    k = 1.15
    cfg = _config(wheels={"left_error": 0.0, "right_error": 0.0}, track={"effective_factor": k})
    res = simulate_records(world="office", route="calib-360", seed=seed, config=cfg)
    true_turn = float(np.unwrap(res.groundtruth.yaw)[-1] - res.groundtruth.yaw[0])
    assert np.rad2deg(true_turn) == pytest.approx(360.0, abs=1e-6)
    error_deg = np.rad2deg(_odom_heading_change(res) - true_turn)
    assert error_deg == pytest.approx((k - 1.0) * 360.0, abs=1.0)
    # the car barely moves in place
    assert np.linalg.norm(res.groundtruth.xy - res.groundtruth.xy[0], axis=1).max() < 1e-9


def test_default_car_calib_factors_match_truth_json():
    res = simulate_records(world="office", route="calib-1m", seed=SEED)
    odom_dist = float(np.linalg.norm(res.odom[-1].position[:2]))
    assert 1.0 / odom_dist == pytest.approx(res.truth["odometry"]["linear_factor"], rel=1e-3)
    res = simulate_records(world="office", route="calib-360", seed=SEED)
    factor = 2 * np.pi / _odom_heading_change(res)
    assert factor == pytest.approx(res.truth["odometry"]["angular_factor"], rel=3e-3)


# ---------------------------------------------------------------- determinism
def _record_bytes(res) -> bytes:
    parts = []
    for r in res.odom:
        parts += [str(r.stamp_ns).encode(), r.position.tobytes(), r.orientation.tobytes(), r.linear_velocity.tobytes(),
                  r.angular_velocity.tobytes()]
    for r in res.imu:
        parts += [str(r.stamp_ns).encode(), r.angular_velocity.tobytes(), r.linear_acceleration.tobytes()]
    for r in res.scans:
        parts += [str(r.stamp_ns).encode(), r.ranges.tobytes()]
    return b"".join(parts)


def test_same_seed_same_records_different_seed_different():
    a = simulate_records(world="apartment", route="curve", seed=SEED)
    b = simulate_records(world="apartment", route="curve", seed=SEED)
    c = simulate_records(world="apartment", route="curve", seed=SEED + 1)
    assert _record_bytes(a) == _record_bytes(b)
    assert _record_bytes(a) != _record_bytes(c)
    assert np.array_equal(a.groundtruth.poses, c.groundtruth.poses)  # the route is the same
    assert not np.array_equal(a.scans[5].ranges, c.scans[5].ranges)
    assert not np.array_equal(a.imu[5].angular_velocity, c.imu[5].angular_velocity)


def test_same_seed_byte_identical_bag(tmp_path):
    a = simulate(tmp_path / "a", world="office", route="calib-1m", seed=SEED)
    b = simulate(tmp_path / "b", world="office", route="calib-1m", seed=SEED)
    for name in ("bag/bag.db3", "groundtruth.tum", "truth.json", "map.pgm"):
        assert (a.out_dir / name).read_bytes() == (b.out_dir / name).read_bytes(), name


# ---------------------------------------------------------------- routes
@pytest.mark.parametrize("world_name", WORLD_NAMES)
def test_every_route_is_collision_free_and_inside_the_map(world_name):
    world = get_world(world_name)
    grid = world_map(world)
    controller = make_controller(SimConfig())
    assert set(world.routes) == set(ROUTE_NAMES)
    for name, route in world.routes.items():
        motion = controller.run(route)
        xy = motion.poses[:, :2]
        clearance = world.clearance(xy[::2])
        assert clearance.min() > ROBOT_RADIUS_M, (name, float(clearance.min()))
        assert np.all(grid.value_at(xy[::2]) == 0), name  # known free cells of the map
        assert np.abs(np.diff(motion.v)).max() / motion.dt <= 0.3 + 1e-9  # accel limit (smooth)


def test_loop_is_a_few_minutes_and_returns_near_start():
    for name in WORLD_NAMES:
        route = get_world(name).route("loop")
        motion = make_controller(SimConfig()).run(route)
        duration = motion.steps * motion.dt
        assert 100.0 < duration < 300.0, (name, duration)
        assert np.linalg.norm(motion.poses[-1, :2] - motion.poses[0, :2]) < 1.5


def test_demo_world_is_office_about_15_by_10_m():
    w = get_world("office")
    xmin, xmax, ymin, ymax = w.building
    assert (xmax - xmin, ymax - ymin) == (15, 10)
    with pytest.raises(FglocError):
        get_world("moon")
    with pytest.raises(FglocError):
        w.route("spiral")


def test_bundled_maps_equal_generated():
    for name in WORLD_NAMES:
        committed = read_map(REPO / "maps" / f"{name}.yaml")
        generated = world_map(get_world(name))
        assert committed == generated, name
        assert committed.resolution == 0.05
        assert (committed.data == -1).any() and (committed.data == 0).any() and (committed.data == 100).any()


def test_clutter_is_not_in_the_map():
    w = get_world("office")
    grid = world_map(w)
    centres = np.array([p.mean(axis=0) for p in w.clutter_polygons] + [c[:2] for c in w.circles])
    assert np.all(grid.value_at(centres) == 0)


# ---------------------------------------------------------------- lidar
def _box_world(x_front: float, x_back: float) -> World:
    walls = np.array([[x_front, -20, x_front, 20], [x_back, -20, x_back, 20]], float)
    routes = {"static": Route("static", (0.0, 0.0, 0.0), (Wait(0.5),))}
    return World("box", (x_back, x_front, -20, 20), walls, [], [], np.zeros((0, 3)), routes)


def test_cast_rays_exact_segment_and_circle():
    seg = np.array([[2.0, -1.0, 2.0, 1.0]])
    circ = np.array([[0.0, 3.0, 0.5]])
    r = cast_rays(np.zeros(2), np.array([0.0, np.pi / 2, np.pi, np.arctan2(1.0, 2.0)]), seg, circ)
    assert r[0] == pytest.approx(2.0, abs=1e-12)
    assert r[1] == pytest.approx(2.5, abs=1e-12)
    assert np.isinf(r[2])
    assert r[3] == pytest.approx(np.hypot(2.0, 1.0), abs=1e-12)  # the segment's end point


def test_backwards_lidar_beam_geometry():
    cfg = _config(lidar={"noise_const_m": 0.0, "noise_rel": 0.0, "dropout": 0.0})
    res = simulate_records(world=_box_world(2.0, -3.0), route="static", seed=SEED, config=cfg)
    scan = res.scans[0]
    assert scan.angle_min == pytest.approx(-np.pi, abs=1e-6)
    assert scan.angle_increment == pytest.approx(2 * np.pi / 800, rel=1e-6)
    assert len(scan.ranges) == 800 and scan.ranges.dtype == np.float32
    # laser at x = +0.06 in base_link, yaw = pi: its bearing 0 (beam 400) looks backwards,
    # its beam 0 (bearing -pi) looks forwards
    assert scan.ranges[400] == pytest.approx(3.0 + 0.06, abs=1e-5)
    assert scan.ranges[0] == pytest.approx(2.0 - 0.06, abs=1e-5)
    # a beam 60 deg off the back axis in the laser frame (left of it) hits the back wall at 3.06 / cos
    i = 400 + 800 // 6
    assert scan.ranges[i] == pytest.approx(3.06 / np.cos(scan.angles[i]), rel=1e-5)
    assert np.isinf(scan.ranges[200]) and np.isinf(scan.ranges[600])  # along the walls: no hit


def test_forward_mount_when_configured():
    cfg = _config(lidar={"noise_const_m": 0.0, "noise_rel": 0.0, "dropout": 0.0},
                  mounting={"lidar": {"x": 0.06, "yaw": 0.0}})
    scan = simulate_records(world=_box_world(2.0, -3.0), route="static", seed=SEED, config=cfg).scans[0]
    assert scan.ranges[400] == pytest.approx(1.94, abs=1e-5)
    assert scan.ranges[0] == pytest.approx(3.06, abs=1e-5)


def test_lidar_noise_dropouts_and_range_limits():
    rng = np.random.default_rng(SEED)
    model = LidarModel(beams=800, range_min_m=0.15, range_max_m=12.0, noise_const_m=0.004, noise_rel=0.01,
                       dropout=0.03, rng=rng)
    seg = np.array([[5.0, -100.0, 5.0, 100.0]])  # straight ahead at 5 m
    n_scans = 50
    z = np.stack([model.measure(np.zeros(3), seg, np.zeros((0, 3))) for _ in range(n_scans)])
    truth = model.true_ranges(np.zeros(3), seg, np.zeros((0, 3)))
    hit = np.isfinite(truth) & (truth < 11.0)
    share_inf = np.isinf(z[:, hit]).mean()
    assert share_inf == pytest.approx(0.03, abs=0.008)
    err = (z[:, hit] - truth[hit]) / (0.004 + 0.01 * truth[hit])
    err = err[np.isfinite(err)]
    assert np.std(err) == pytest.approx(1.0, abs=0.05)
    assert abs(np.mean(err)) < 0.05
    finite = z[np.isfinite(z)]
    assert finite.min() >= 0.15 and finite.max() <= 12.0
    assert np.all(np.isinf(z[:, ~np.isfinite(truth) | (truth > 12.5)]))
    near = LidarModel(beams=8, range_min_m=0.15, range_max_m=12.0, noise_const_m=0.0, noise_rel=0.0, dropout=0.0,
                      rng=rng).measure(np.zeros(3), np.array([[0.1, -1, 0.1, 1], [-13, -1, -13, 1]]), np.zeros((0, 3)))
    assert np.isinf(near[4]) and np.isinf(near[0])  # 0.1 m (too near) and 13 m (too far)


# ---------------------------------------------------------------- IMU
def test_static_imu_mean_gyro_is_bias_and_accel_norm_is_gravity():
    res = simulate_records(world="office", route="static", seed=SEED)
    gyro = np.array([r.angular_velocity for r in res.imu])
    accel = np.array([r.linear_acceleration for r in res.imu])
    n = len(gyro)
    assert n == pytest.approx(62 * 100, abs=2)
    bias_g = np.mean(res.truth["gyro"]["bias_samples"]["rad_s"], axis=0)
    sigma_mean = res.truth["gyro"]["noise_rad_s"] / np.sqrt(n)
    walk = res.truth["gyro"]["bias_walk_rad_s_sqrt_s"] * np.sqrt(62.0)  # the 1 Hz samples vs. the full path
    assert np.all(np.abs(gyro.mean(axis=0) - bias_g) < 5 * sigma_mean + walk / 4)
    assert np.allclose(res.truth["gyro"]["bias_init_rad_s"], np.deg2rad([0.3, -0.3, 0.3]))
    bias_a = np.array(res.truth["accel"]["bias_init_mps2"])
    assert np.all(np.abs(bias_a) <= 0.1)
    expected = np.linalg.norm(np.array([0.0, 0.0, 9.80665]) + bias_a)
    assert np.linalg.norm(accel.mean(axis=0)) == pytest.approx(expected, abs=0.005)
    assert accel.mean(axis=0)[2] > 9.6  # +g up at rest (REP-145)
    assert np.std(accel[:, 0]) == pytest.approx(0.04, rel=0.1)
    assert all(r.orientation is None and r.orientation_covariance[0, 0] == -1.0 for r in res.imu)


def test_imu_sees_centripetal_acceleration_on_a_curve():
    res = simulate_records(world="office", route="curve", seed=SEED,
                           config=_config(accel={"noise_mps2": 0.0, "bias_max_mps2": 0.0, "bias_walk_mps2_sqrt_s": 0.0}))
    accel = np.array([r.linear_acceleration for r in res.imu])
    gyro_z = np.array([r.angular_velocity[2] for r in res.imu])
    # truth speed from ground truth at the IMU stamps (both on the physics grid)
    assert np.abs(accel[:, 1]).max() > 0.02
    assert np.corrcoef(accel[:, 1], gyro_z)[0, 1] > 0.8  # left turns push +y


# ---------------------------------------------------------------- odometry
def test_odometry_rate_twist_and_start_at_identity():
    res = simulate_records(world="office", route="straight", seed=SEED)
    stamps = np.array([r.stamp_ns for r in res.odom])
    assert np.all(np.diff(stamps) == 50_000_000)
    assert res.odom[0].position.tolist() == [0.0, 0.0, 0.0]
    assert res.odom[0].orientation.tolist() == [0.0, 0.0, 0.0, 1.0]
    v = np.array([r.linear_velocity[0] for r in res.odom])
    assert v.max() == pytest.approx(0.4 * (1 - 0.001), abs=0.01)  # cruise speed seen through the wheel errors
    assert all(r.frame_id == "odom" and r.child_frame_id == "base_link" for r in res.odom)
    assert np.all(np.diag(res.odom[5].pose_covariance) > 0)
    imu_stamps = np.array([r.stamp_ns for r in res.imu])
    assert np.all(np.diff(imu_stamps) == 10_000_000)
    scan_stamps = np.array([r.stamp_ns for r in res.scans])
    assert np.all(np.diff(scan_stamps) == 100_000_000)
    assert res.groundtruth.stamps_ns[1] - res.groundtruth.stamps_ns[0] == 20_000_000


# ---------------------------------------------------------------- outputs
def test_simulate_writes_all_outputs(tmp_path):
    out = tmp_path / "run"
    res = simulate(out, world="warehouse", route="calib-360", seed=SEED, storage="mcap")
    assert sorted(p.name for p in out.iterdir()) == ["bag", "groundtruth.tum", "map.pgm", "map.yaml", "truth.json"]
    assert list(out.parent.iterdir()) == [out]  # no temporary folder left
    gt = read_tum(res.groundtruth_tum)
    assert np.array_equal(gt.stamps_ns, res.groundtruth.stamps_ns)
    assert np.allclose(gt.planar, res.groundtruth.planar, atol=1e-8)
    assert read_map(res.map_yaml) == world_map(get_world("warehouse"))
    truth = json.loads(res.truth_json.read_text())
    assert truth["schema"] == "fgloc.sim.truth/1"
    assert truth["world"] == "warehouse" and truth["route"] == "calib-360" and truth["seed"] == SEED
    assert truth["wheels"]["left_radius_m"] == pytest.approx(0.0325 * 1.004)
    assert truth["track"]["effective_half_track_m"] == pytest.approx(0.085 * 1.15)
    assert truth["extrinsics"]["laser"]["rpy"][2] == pytest.approx(np.pi)
    assert any(p.suffix == ".mcap" for p in res.bag.iterdir())


def test_simulate_refuses_non_empty_output_and_leaves_nothing_on_failure(tmp_path, monkeypatch):
    out = tmp_path / "run"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    with pytest.raises(FglocError, match="not empty"):
        simulate(out, route="calib-1m", seed=SEED)
    assert (out / "keep.txt").exists()
    with pytest.raises(FglocError, match="did not write"):  # overwrite never deletes a user's file (issue 21)
        simulate(out, route="calib-1m", seed=SEED, overwrite=True)
    assert (out / "keep.txt").exists()
    (out / "keep.txt").unlink()
    simulate(out, route="calib-1m", seed=SEED)
    simulate(out, route="calib-1m", seed=SEED, overwrite=True)  # an earlier simulation is replaced
    assert sorted(p.name for p in out.iterdir()) == ["bag", "groundtruth.tum", "map.pgm", "map.yaml", "truth.json"]

    import fgloc.sim.scenario as scenario

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(scenario, "write_tum", boom)
    with pytest.raises(OSError):
        simulate(tmp_path / "failed", route="calib-1m", seed=SEED)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_bad_inputs_raise_fgloc_errors(tmp_path):
    with pytest.raises(FglocError):
        simulate_records(route="calib-1m", seed=-1)
    with pytest.raises(FglocError):
        simulate(tmp_path / "x", route="calib-1m", storage="zip")
    with pytest.raises(FglocError):
        simulate_records(route="calib-1m", config=_config(odometry={"rate_hz": 30.0}))
    with pytest.raises(pydantic.ValidationError):
        _config(lidar={"beam_count": 400})


def test_config_defaults_are_the_papers_car():
    cfg = SimConfig()
    assert cfg.encoders.counts_per_rev == 1560
    assert (cfg.wheels.nominal_radius_m, cfg.wheels.left_error, cfg.wheels.right_error) == (0.0325, 0.004, -0.002)
    assert (cfg.track.nominal_half_track_m, cfg.track.effective_factor) == (0.085, 1.15)
    assert cfg.slip.sigma == 0.01 and cfg.odometry.rate_hz == 20.0 and cfg.imu.rate_hz == 100.0
    assert (cfg.lidar.rate_hz, cfg.lidar.beams, cfg.lidar.range_min_m, cfg.lidar.range_max_m) == (10.0, 800, 0.15, 12.0)
    assert (cfg.lidar.noise_const_m, cfg.lidar.noise_rel, cfg.lidar.dropout) == (0.004, 0.01, 0.03)
    assert cfg.mounting.lidar.x == 0.06 and cfg.mounting.lidar.yaw == pytest.approx(np.pi)


def test_bag_reads_back_as_the_records(tmp_path):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    res = simulate(tmp_path / "run", world="apartment", route="calib-1m", seed=SEED)
    got: dict[str, list] = {}
    with AnyReader([res.bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        static = [c for c in reader.connections if c.topic == "/tf_static"][0]
        assert static.ext.offered_qos_profiles[0].durability.name == "TRANSIENT_LOCAL"
        for conn, stamp, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            got.setdefault(conn.topic, []).append((stamp, msg))
    assert len(got["/odom"]) == len(res.odom) and len(got["/tf"]) == len(res.odom)
    assert len(got["/imu"]) == len(res.imu) and len(got["/scan"]) == len(res.scans)
    tfs = {t.child_frame_id: t for t in got["/tf_static"][0][1].transforms}
    assert tfs["laser"].transform.translation.x == pytest.approx(0.06)
    assert tfs["laser"].transform.rotation.z == pytest.approx(1.0) and tfs["imu_link"].header.frame_id == "base_link"
    for rec, (stamp, msg) in zip(res.scans, got["/scan"]):
        assert stamp == rec.stamp_ns == msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        assert np.array_equal(msg.ranges, rec.ranges)
        assert (msg.angle_min, msg.angle_increment, msg.range_min, msg.range_max) == (
            rec.angle_min, rec.angle_increment, rec.range_min, rec.range_max)
    for rec, (stamp, msg) in zip(res.imu, got["/imu"]):
        assert stamp == rec.stamp_ns
        assert [msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z] == rec.angular_velocity.tolist()
        assert msg.linear_acceleration.z == rec.linear_acceleration[2] and msg.orientation_covariance[0] == -1.0
    for rec, (stamp, msg) in zip(res.odom, got["/odom"]):
        assert stamp == rec.stamp_ns and msg.child_frame_id == "base_link" and msg.header.frame_id == "odom"
        assert msg.pose.pose.position.x == rec.position[0] and msg.twist.twist.linear.x == rec.linear_velocity[0]
        assert np.array_equal(msg.pose.covariance.reshape(6, 6), rec.pose_covariance)


def test_perfect_car_odometry_follows_truth_in_the_odom_frame():
    cfg = _config(wheels={"left_error": 0.0, "right_error": 0.0}, track={"effective_factor": 1.0}, slip={"sigma": 0.0})
    res = simulate_records(world="office", route="curve", seed=SEED, config=cfg)
    rel = res.groundtruth.relative_to_first()  # truth in the odom frame (odom = start pose)
    gt_by_stamp = dict(zip(rel.stamps_ns.tolist(), rel.planar))
    common = [o for o in res.odom if o.stamp_ns in gt_by_stamp]  # every 100 ms
    assert len(common) > 100
    err = [np.linalg.norm(o.planar[:2] - gt_by_stamp[o.stamp_ns][:2]) for o in common]
    yaw_err = [abs(o.planar[2] - gt_by_stamp[o.stamp_ns][2]) for o in common]
    assert max(err) < 0.005 and max(yaw_err) < np.deg2rad(0.2)  # only the encoder quantisation is left
    assert max(err) > 0.0
