"""The simulator's sensor profiles and harsher models: their statistics (range noise against
range, encoder tick step, slip bursts, per-run radius error, stamp lag and jitter, the sweeping
lidar, added clutter), the default car unchanged, and the procedural worlds."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from conftest import run_cli

from fgloc.errors import ConfigError
from fgloc.sim import SimConfig, get_world, simulate_records, world_map
from fgloc.sim.effects import arc_poses, slip_bursts, stamp_offsets_ns, wheel_error_draw
from fgloc.sim.profiles import sensor_profile
from fgloc.sim.robot import Encoders
from fgloc.sim.scenario import make_controller
from fgloc.sim.sensors import LidarModel, cast_rays, cast_rays_from
from fgloc.sim.world import ROUTE_NAMES

SEED = 7  # fixed test seed; 1000-1099 and 500-504 are reserved for benchmarks
ROBOT_RADIUS_M = 0.12


def _cfg(**sections) -> SimConfig:
    return SimConfig.model_validate(sections)


def _same_records(a, b) -> bool:
    return (all(x.stamp_ns == y.stamp_ns and np.array_equal(x.position, y.position) for x, y in zip(a.odom, b.odom))
            and all(x.stamp_ns == y.stamp_ns and np.array_equal(x.ranges, y.ranges) for x, y in zip(a.scans, b.scans))
            and all(np.array_equal(x.angular_velocity, y.angular_velocity) for x, y in zip(a.imu, b.imu))
            and len(a.scans) == len(b.scans) and len(a.odom) == len(b.odom))


# ---------------------------------------------------------------- profiles
def test_default_profile_is_the_default_car_and_changes_nothing():
    assert sensor_profile("default") == SimConfig()
    plain = simulate_records(world="office", route="calib-1m", seed=SEED)
    named = simulate_records(world="office", route="calib-1m", seed=SEED, sensors="default")
    assert _same_records(plain, named)
    assert plain.truth["sensors"] == named.truth["sensors"] == "default"
    assert all(s.time_increment == 0.0 for s in plain.scans)
    assert plain.truth["standstill"] == {"start_s": 1.0, "end_s": 1.0, "stops": []}
    # the harsh effects have random streams of their own: with the default car's stands (the
    # motion the same), the IMU (untouched by the profile) is the same
    stands = {"controller": {"standstill_s": 1.0, "standstill_max_s": 0.0, "stops_per_m": 0.0}}
    harsh = simulate_records(world="office", route="calib-1m", seed=SEED, sensors="harsh", config=_cfg(**stands))
    assert harsh.truth["sensors"] == "harsh+custom"
    assert len(harsh.imu) == len(plain.imu)
    assert all(np.array_equal(x.angular_velocity, y.angular_velocity) for x, y in zip(plain.imu, harsh.imu))


def test_harsh_stands_and_stops_are_drawn_per_seed_recorded_and_read_zero():
    """The harsh profile's start / end standstills (log-uniform 4-28 s) and its stops on the way
    (Poisson per metre, log-normal durations): recorded in the truth document, different per
    seed, and the wheels report exactly no motion throughout each."""
    draws, stops = [], 0
    more = _cfg(controller={"stops_per_m": 0.1})  # more stops than the profile's 0.03 per m, to see several
    for seed in (SEED, SEED + 1):
        sim = simulate_records(world="apartment", route="loop", seed=seed, sensors="harsh", config=more)
        st = sim.truth["standstill"]
        stops += len(st["stops"])
        draws.append(st["start_s"])
        assert 4.0 <= st["start_s"] <= 28.0 and 4.0 <= st["end_s"] <= 28.0
        t0 = sim.truth["start_stamp_ns"]
        t = (np.array([o.stamp_ns for o in sim.odom]) - t0) * 1e-9
        pos = np.array([o.position[:2] for o in sim.odom])
        moving = np.flatnonzero(np.abs(np.diff(pos, axis=0)).max(axis=1) > 0)
        assert abs(t[moving[0]] - st["start_s"]) < 0.1  # the wheels first turn when the standstill ends
        assert abs((t[-1] - t[moving[-1] + 1]) - st["end_s"]) < 0.1
        for stop in st["stops"]:
            assert 0.5 <= stop["duration_s"] <= 40.0
            inside = (t > stop["t_s"] + 0.06) & (t < stop["t_s"] + stop["duration_s"] - 0.06)
            assert inside.sum() >= 2 and np.ptp(pos[inside], axis=0).max() == 0.0
            assert np.abs(np.diff(pos[(t > stop["t_s"] - 1.0) & (t < stop["t_s"])], axis=0)).max() > 0  # it drove up to it
    assert len(set(draws)) == 2 and stops >= 3


def test_profile_fields_yield_to_explicit_config_and_unknown_profiles_fail():
    cfg = sensor_profile("harsh", _cfg(lidar={"dropout": 0.1}))
    assert cfg.lidar.dropout == 0.1 and cfg.lidar.sweep and cfg.encoders.counts_per_rev == 390
    assert sensor_profile("ideal").lidar.noise_rel == 0.0
    with pytest.raises(ConfigError):
        sensor_profile("brutal")


# ---------------------------------------------------------------- range noise
def test_range_noise_std_grows_with_range_as_configured():
    """Noise std = const + rel * range, measured in range bins from 1 to 11 m."""
    walls = np.array([[-8, -8, 8, -8], [8, -8, 8, 8], [8, 8, -8, 8], [-8, 8, -8, -8]], float)
    const, rel = 0.004, 0.01
    lidar = LidarModel(beams=720, range_min_m=0.15, range_max_m=12.0, noise_const_m=const, noise_rel=rel,
                       dropout=0.0, rng=np.random.default_rng(SEED))
    pose = np.array([-6.5, -6.0, 0.3])
    truth = lidar.true_ranges(pose, walls, np.zeros((0, 3)))
    z = np.stack([lidar.measure(pose, walls, np.zeros((0, 3))) for _ in range(300)]).astype(float)  # 300 x B
    ok = np.isfinite(truth) & (truth < 11.5)
    for lo, hi in ((1.0, 3.0), (4.0, 6.0), (8.0, 11.0)):
        sel = ok & (truth >= lo) & (truth < hi)
        assert sel.sum() > 10
        std = np.std((z[:, sel] - truth[sel]) / (const + rel * truth[sel]))
        assert 0.95 < std < 1.05, (lo, hi, std)  # normalised by the model's std
        mean_std = np.std(z[:, sel] - truth[sel])
        assert const + rel * lo < mean_std < const + rel * hi


# ---------------------------------------------------------------- encoders
def test_harsh_encoder_ticks_are_quantised_at_the_odometry_rate():
    r = simulate_records(world="office", route="straight", seed=SEED, sensors="harsh")
    cpr = r.truth["encoders"]["counts_per_rev"]
    assert cpr == 390
    per_count = 2 * np.pi * r.truth["wheels"]["nominal_radius_m"] / cpr  # 0.52 mm of wheel travel
    c = r.truth["track"]["nominal_half_track_m"]
    T = 1.0 / r.truth["rates_hz"]["odometry"]
    v = np.array([o.linear_velocity[0] for o in r.odom[1:]])
    w = np.array([o.angular_velocity[2] for o in r.odom[1:]])
    left = (v * T - w * T * c) / per_count  # counts of each wheel per interval
    right = (v * T + w * T * c) / per_count
    for counts in (left, right):
        assert np.max(np.abs(counts - np.round(counts))) < 1e-6  # whole ticks
    steps = np.unique(np.round(right).astype(int))
    assert len(steps) > 10 and np.all(np.diff(steps) >= 1) and 1 in np.diff(steps)  # the step is one tick
    # the twist is quantised too: speeds are whole half-ticks per interval (10.5 mm/s at 20 Hz)
    half_ticks = v * T / (per_count / 2)
    assert np.max(np.abs(half_ticks - np.round(half_ticks))) < 1e-6 and per_count / T > 0.01


# ---------------------------------------------------------------- slip bursts
def test_slip_bursts_rate_duration_and_size():
    dt, steps = 0.005, 400_000  # 2000 s
    factor, bursts = slip_bursts(steps, dt, rate_hz=0.5, mean_duration_s=0.3, extra=0.2, rng=np.random.default_rng(SEED))
    n = len(bursts)
    assert abs(n - 1000) < 4 * np.sqrt(1000)  # Poisson starts at 0.5 Hz
    lengths = np.array([b["end_s"] - b["start_s"] for b in bursts])
    assert abs(lengths.mean() - 0.3) < 0.03
    u = np.abs([b["extra"] for b in bursts])
    assert u.min() >= 0.1 - 1e-12 and u.max() <= 0.2 + 1e-12
    signs = np.sign([b["extra"] for b in bursts])
    assert 0.4 < np.mean(signs > 0) < 0.6  # spins and skids alike
    b = bursts[0]
    k = int(round(b["start_s"] / dt)) + 1
    assert factor[k, b["wheel"]] == pytest.approx(1 + b["extra"])
    assert factor[k, 1 - b["wheel"]] == 1.0 or any(x["wheel"] != b["wheel"] for x in bursts[:3])


def test_slip_burst_turns_the_wheel_by_its_factor():
    enc = Encoders(counts_per_rev=100_000, radius_left_m=0.03, radius_right_m=0.03, slip_sigma=0.0, rng=np.random.default_rng(0))
    ds = np.full(1000, 0.002)
    burst = np.ones((1000, 2))
    burst[200:400, 0] = 1.25  # left wheel spins 25 % over 200 steps
    plain = enc.counts(ds, ds)
    slipped = enc.counts(ds, ds, burst)
    extra = (slipped[-1] - plain[-1]) / 100_000 * 2 * np.pi * 0.03  # metres of wheel travel
    assert extra[0] == pytest.approx(0.25 * 200 * 0.002, abs=1e-4) and extra[1] == 0


def test_harsh_run_records_its_bursts():
    cfg = _cfg(slip={"burst_rate_hz": 1.0})
    r = simulate_records(world="office", route="straight", seed=SEED, config=cfg)
    assert len(r.truth["slip"]["bursts"]) > 5
    assert all(b["end_s"] > b["start_s"] for b in r.truth["slip"]["bursts"])


# ---------------------------------------------------------------- radius error
def test_per_run_radius_error_is_drawn_within_the_spread_and_drives_the_odometry():
    draws = np.array([wheel_error_draw(0.01, np.random.default_rng(s)) for s in range(400)])  # 400 x 2
    assert np.abs(draws).max() <= 0.01 and np.abs(draws.mean()) < 0.001
    assert np.std(draws) == pytest.approx(0.01 / np.sqrt(3), rel=0.1)  # uniform in +-0.01
    cfg = _cfg(wheels={"error_spread": 0.01})
    r = simulate_records(world="office", route="calib-1m", seed=SEED, sensors="ideal", config=cfg)
    wh = r.truth["wheels"]
    assert wh["left_error"] != 0.0 and abs(wh["left_error"]) <= 0.01 and abs(wh["right_error"]) <= 0.01
    assert wh["left_radius_m"] == pytest.approx(0.0325 * (1 + wh["left_error"]))
    odo = sum(o.linear_velocity[0] for o in r.odom[1:]) / r.truth["rates_hz"]["odometry"]  # path length (the odometry arcs)
    assert odo * r.truth["odometry"]["linear_factor"] == pytest.approx(1.0, abs=2e-4)  # the true 1 m
    other = simulate_records(world="office", route="calib-1m", seed=SEED + 1, sensors="ideal", config=cfg)
    assert other.truth["wheels"]["left_error"] != wh["left_error"]


# ---------------------------------------------------------------- stamps
def test_stamp_lag_and_jitter_statistics():
    off = stamp_offsets_ns(20_000, lag_s=0.01, jitter_s=0.002, period_s=0.1, rng=np.random.default_rng(SEED)) / 1e9
    assert off.mean() == pytest.approx(0.01, abs=1e-4)
    assert off.std() == pytest.approx(0.002, rel=0.05)
    assert off.min() >= 0.01 - 0.006 - 1e-12 and off.max() <= 0.01 + 0.006 + 1e-12  # clipped to 3 std


def test_harsh_scan_and_odometry_stamps_are_late_and_jittered():
    r = simulate_records(world="office", route="calib-360", seed=SEED, sensors="harsh")
    t0 = r.truth["start_stamp_ns"]
    st = r.truth["stamps"]
    odom_off = (np.array([o.stamp_ns for o in r.odom]) - t0 - 50_000_000 * np.arange(len(r.odom))) / 1e9
    scan_off = (np.array([s.stamp_ns for s in r.scans]) - t0 - 35_000_000 - 100_000_000 * np.arange(len(r.scans))) / 1e9
    for off, kind in ((odom_off, "odometry"), (scan_off, "lidar")):
        lag, jit = st[kind]["lag_s"], st[kind]["jitter_s"]
        assert lag > 0 and jit > 0
        assert off.mean() == pytest.approx(lag, abs=4 * jit / np.sqrt(len(off)))
        assert off.std() == pytest.approx(jit, rel=0.25)
    assert np.all(np.diff([o.stamp_ns for o in r.odom]) > 0) and np.all(np.diff([s.stamp_ns for s in r.scans]) > 0)


# ---------------------------------------------------------------- sweeping lidar
def test_sweep_casts_each_beam_from_the_pose_at_its_time():
    cfg = _cfg(lidar={"sweep": True})
    r = simulate_records(world="office", route="calib-360", seed=SEED, sensors="ideal", config=cfg)
    scan = r.scans[len(r.scans) // 2]
    assert scan.time_increment == pytest.approx(0.1 / 800, rel=1e-6)
    motion = make_controller(sensor_profile("ideal", cfg)).run(get_world("office").route("calib-360"))
    k = int(round((scan.stamp_ns - r.truth["start_stamp_ns"]) / 5e6))
    w = get_world("office")
    offsets = np.arange(800) * 0.1 / 800
    base = arc_poses(motion, k, offsets)  # 800 x 3
    E = r.extrinsics["laser"]
    c, s = np.cos(base[:, 2]), np.sin(base[:, 2])
    origins = base[:, :2] + np.stack([c * E[0, 3] - s * E[1, 3], s * E[0, 3] + c * E[1, 3]], axis=1)
    yaw = base[:, 2] + np.arctan2(E[1, 0], E[0, 0])
    expected = cast_rays_from(origins, yaw + scan.angles, w.segments, w.circles)
    ok = np.isfinite(expected) & (expected < 12)
    assert np.allclose(scan.ranges[ok], expected[ok], atol=1e-5)
    static = cast_rays(origins[0], yaw[0] + scan.angles, w.segments, w.circles)
    assert np.abs(scan.ranges[ok] - static[ok]).max() > 0.05  # the robot turned 3.4 deg during the sweep
    assert np.allclose(cast_rays_from(np.repeat(origins[:1], 800, 0), yaw[0] + scan.angles, w.segments, w.circles), static)


def test_arc_poses_match_the_physics_grid():
    motion = make_controller(SimConfig()).run(get_world("office").route("curve"))
    k = 400
    got = arc_poses(motion, k, np.arange(20) * motion.dt)
    assert np.allclose(got, motion.poses[k:k + 20], atol=1e-12)


# ---------------------------------------------------------------- clutter
def test_added_clutter_is_unmapped_and_clear_of_the_path():
    cfg = _cfg(clutter={"extra": 12, "clearance_m": 0.35})
    r = simulate_records(world="apartment", route="curve", seed=SEED, config=cfg)
    added = r.truth["clutter_added"]
    assert len(added) >= 10
    grid = world_map(get_world("apartment"))
    xy = r.groundtruth.xy
    for obj in added:
        size = obj.get("radius", 0.5 * float(np.hypot(*obj.get("size", [0, 0]))))
        assert np.min(np.linalg.norm(xy - obj["xy"], axis=1)) >= size + 0.35 - 0.02
        assert grid.value_at(np.array([obj["xy"]]))[0] == 0  # the map shows free floor there
    plain = simulate_records(world="apartment", route="curve", seed=SEED)
    assert not _same_records(plain, r) and all(np.array_equal(a.position, b.position) for a, b in zip(plain.odom, r.odom))


# ---------------------------------------------------------------- procedural worlds
@pytest.mark.parametrize("layout", [1, 4])
def test_procedural_floor_routes_are_collision_free_and_inside_the_map(layout):
    """floor-1 (the harsh benchmark's) with its loop; another layout's short routes."""
    world = get_world(f"floor-{layout}")
    assert set(world.routes) == set(ROUTE_NAMES)
    grid = world_map(world)
    controller = make_controller(SimConfig())
    xmin, xmax, ymin, ymax = world.building
    assert xmax - xmin >= 24 and len(world.clutter_polygons) + len(world.circles) >= 10
    for name in ("straight", "curve", "loop") if layout == 1 else ("straight", "curve"):
        motion = controller.run(world.route(name))
        xy = motion.poses[::2, :2]
        assert world.clearance(xy).min() > ROBOT_RADIUS_M + 0.1, name
        assert np.all(grid.value_at(xy) == 0), name
    assert get_world(f"floor-{layout}").walls.tolist() == world.walls.tolist()  # from the seed alone
    assert get_world(f"floor-{layout + 10}").walls.shape != world.walls.shape or not np.allclose(
        get_world(f"floor-{layout + 10}").walls, world.walls)


# ---------------------------------------------------------------- CLI
def test_cli_simulate_harsh_records_the_profile(tmp_path):
    out = tmp_path / "sim"
    res = run_cli("simulate", out, "--world", "floor-3", "--route", "calib-1m", "--seed", SEED, "--sensors", "harsh")
    assert res.code == 0, res.stderr
    truth = json.loads((out / "truth.json").read_text())
    assert truth["sensors"] == "harsh" and truth["lidar"]["sweep"] and truth["world"] == "floor-3"
    meta = yaml.safe_load((out / "bag" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["custom_data"] == {"fgloc.sim.sensors": "harsh"}
    assert run_cli("simulate", tmp_path / "x", "--sensors", "brutal").code == 2
    assert not (tmp_path / "x").exists()
