"""Online mode: replay on the recorded schedule (fgloc.online), `fgloc localize --realtime`,
and the ROS 2 node's logic (fgloc.ros2.logic) on fake messages through the streaming API (the
node itself on real middleware: tests/test_ros2.py, `make ros-test`)."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from fgloc import api
from fgloc.estimators import MethodOptions, method_module
from fgloc.online import replay
from fgloc.types import ImuRecord, OdomRecord, ScanRecord, SensorLog
from conftest import run_cli


@pytest.fixture(scope="module")
def short_run():
    from fgloc.sim import simulate_records

    return simulate_records(world="office", route="calib-1m", seed=4)


def _log(sim) -> SensorLog:
    return SensorLog(source="sim", odom=sim.odom, imu=sim.imu, scans=sim.scans, extrinsics=sim.extrinsics)


def test_replay_at_rate_50_reports_latency(short_run):
    sensor_log = _log(short_run)
    module = method_module("ekf")
    estimator = module.build(sensor_log, module.default_config(), MethodOptions())
    seen = []
    report = replay(estimator, sensor_log.records(), rate=50.0, on_estimate=lambda e, lat: seen.append(lat))
    doc = report.to_dict()
    assert doc["deadlines"] == len(sensor_log.scans) == len(report.latency_ms)
    assert len(report.estimates) == len(sensor_log.scans) == len(seen)
    assert 0 < doc["latency_median_ms"] <= doc["latency_p99_ms"] <= doc["latency_max_ms"]
    assert 0 <= doc["deadline_misses"] <= doc["deadlines"]
    # 7.7 s of data at 50x takes at least 0.15 s of wall time (the schedule is kept)
    assert report.wall_s >= report.data_s / 50.0 * 0.95
    # the poses equal an unscheduled run's
    offline = api.localize(sensor_log, "ekf").trajectory
    assert np.allclose(np.stack([e.pose for e in report.estimates]), offline.poses)


def test_replay_counts_a_missed_deadline():
    """A fake clock: scans 0.1 s apart, an update taking 0.15 s misses its deadline."""
    from fgloc.estimators import Estimate, Estimator

    now = [0.0]

    class Slow(Estimator):
        def feed(self, record):
            now[0] += 0.15 if record.stamp_ns == 100_000_000 else 0.001
            return [Estimate(record.stamp_ns, np.eye(4))]

    def scan(t_ns):
        return ScanRecord(t_ns, 0.0, 0.1, 0.1, 10.0, np.ones(3, np.float32))

    def sleep(dt):
        now[0] += dt

    report = replay(Slow(), [scan(i * 100_000_000) for i in range(4)], rate=1.0, clock=lambda: now[0], sleep=sleep)
    assert report.deadline_misses == 1 and report.cycles == 4
    assert report.latency_ms[1] == pytest.approx(150.0)
    assert report.max_behind_ms == pytest.approx(50.0)


def test_cli_realtime_rate(tmp_path):
    from fgloc.sim import simulate

    sim = simulate(tmp_path / "sim", world="office", route="calib-1m", seed=5)
    out, timing = tmp_path / "est.tum", tmp_path / "timing.json"
    res = run_cli("localize", sim.bag, "--method", "odom", "--out", out, "--realtime", "--rate", "50", "--timing", timing)
    assert res.code == 0, res.stderr
    assert "deadlines missed" in res.stdout and "latency" in res.stdout
    doc = json.loads(timing.read_text())
    assert doc["replay"]["rate"] == 50.0 and doc["replay"]["deadlines"] == len(sim.scans)
    assert {"updates", "median_update_ms", "p99_update_ms", "wall_s"} <= set(doc)
    assert len(out.read_text().splitlines()) == len(sim.scans)
    res = run_cli("localize", sim.bag, "--method", "odom", "--out", tmp_path / "x.tum", "--rate", "2")
    assert res.code == 2 and "--rate needs --realtime" in res.stderr


# ------------------------------------------------------------------------ the ROS 2 node's logic
def _header(stamp_ns, frame):
    return SimpleNamespace(stamp=SimpleNamespace(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000), frame_id=frame)


def _xyz(v):
    return SimpleNamespace(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _fake_msg(r):
    """A deserialized ROS message with rclpy's attribute names, from a record."""
    if isinstance(r, OdomRecord):
        q = SimpleNamespace(x=r.orientation[0], y=r.orientation[1], z=r.orientation[2], w=r.orientation[3])
        return SimpleNamespace(
            header=_header(r.stamp_ns, r.frame_id), child_frame_id=r.child_frame_id,
            pose=SimpleNamespace(pose=SimpleNamespace(position=_xyz(r.position), orientation=q), covariance=r.pose_covariance.ravel().tolist()),
            twist=SimpleNamespace(twist=SimpleNamespace(linear=_xyz(r.linear_velocity), angular=_xyz(r.angular_velocity)),
                                  covariance=r.twist_covariance.ravel().tolist()))
    if isinstance(r, ImuRecord):
        return SimpleNamespace(
            header=_header(r.stamp_ns, r.frame_id), orientation=SimpleNamespace(x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=r.orientation_covariance.ravel().tolist(), angular_velocity=_xyz(r.angular_velocity),
            angular_velocity_covariance=r.angular_velocity_covariance.ravel().tolist(),
            linear_acceleration=_xyz(r.linear_acceleration),
            linear_acceleration_covariance=r.linear_acceleration_covariance.ravel().tolist())
    return SimpleNamespace(
        header=_header(r.stamp_ns, r.frame_id), angle_min=r.angle_min, angle_max=r.angle_min + r.angle_increment * (len(r.ranges) - 1),
        angle_increment=r.angle_increment, time_increment=r.time_increment, scan_time=r.scan_time,
        range_min=r.range_min, range_max=r.range_max, ranges=r.ranges.tolist(), intensities=[])


@pytest.mark.parametrize(("method", "map_based"), [("ekf", False), ("fg", True)])
def test_ros2_node_logic_equals_localize(short_run, method, map_based):
    from fgloc.sim import get_world, world_map

    from fgloc.ros2.convert import imu_from_msg, odom_from_msg, scan_from_msg
    from fgloc.ros2.logic import LocalizerLogic

    sensor_log = _log(short_run)
    grid = world_map(get_world("office")) if map_based else None
    start = tuple(short_run.truth["start_pose_map"]) if map_based else None
    options = MethodOptions(initial_pose=start, grid=grid, mode="online")
    expected = api.localize(sensor_log, method, options=options).trajectory

    logic = LocalizerLogic(method, options=options, extrinsics=short_run.extrinsics, reorder_s=0.05)
    convert = {OdomRecord: odom_from_msg, ImuRecord: imu_from_msg, ScanRecord: scan_from_msg}
    outputs = []
    # arrival order as on a robot: each topic in order, topics interleaved out of stamp order
    records = list(sensor_log.records())
    for i in range(0, len(records) - 1, 2):
        if records[i + 1].stamp_ns - records[i].stamp_ns < 20_000_000 and type(records[i]) is not type(records[i + 1]):
            records[i], records[i + 1] = records[i + 1], records[i]
    for record in records:
        outputs += logic.push(convert[type(record)](_fake_msg(record)))
    outputs += logic.finish()
    assert logic.late == 0 and logic.invalid == 0
    assert [o.stamp_ns for o in outputs] == expected.stamps_ns.tolist()
    assert np.allclose(np.stack([o.pose for o in outputs]), expected.poses, atol=1e-9)
    assert all(o.frame_id == ("map" if map_based else "odom") for o in outputs)
    if map_based:
        # map->odom composed with the odometry at the stamp gives the published pose back
        from fgloc.estimators import OdometryBuffer

        odom = OdometryBuffer()
        for r in sensor_log.odom:
            odom.add(r.stamp_ns, r.position, r.orientation)
        assert all(np.allclose(o.map_to_odom @ odom.pose_at(o.stamp_ns), o.pose, atol=1e-9) for o in outputs)
        assert not np.allclose(outputs[-1].map_to_odom, np.eye(4), atol=1e-3)  # the map correction is there
    else:
        assert all(o.map_to_odom is None for o in outputs)


@pytest.mark.parametrize("with_imu", [False, True])
def test_ros2_node_logic_deskews_swept_scans_as_localize_does(with_imu):
    """A spinning lidar's scans (time_increment > 0) in a turn: the node deskews them as
    `fgloc localize` does (the gyro's bias from the standstill seen so far, not the whole log:
    with an IMU the two agree to well under the deskewing's own effect)."""
    import dataclasses

    from fgloc.ros2.convert import imu_from_msg, odom_from_msg, scan_from_msg
    from fgloc.ros2.logic import LocalizerLogic
    from fgloc.sim import get_world, simulate_records, world_map

    sim = simulate_records(world="office", route="calib-360", seed=6, sensors="harsh")
    sensor_log = _log(sim) if with_imu else dataclasses.replace(_log(sim), imu=[])
    assert all(s.time_increment > 0 for s in sensor_log.scans)
    options = MethodOptions(initial_pose=tuple(sim.truth["start_pose_map"]), grid=world_map(get_world("office")), mode="online")
    expected = api.localize(sensor_log, "fg", options=options).trajectory
    swept = api.localize(sensor_log, "fg", options=dataclasses.replace(options, deskew=False)).trajectory

    logic = LocalizerLogic("fg", options=options, extrinsics=sim.extrinsics, reorder_s=0.05, use_imu=with_imu)
    convert = {OdomRecord: odom_from_msg, ImuRecord: imu_from_msg, ScanRecord: scan_from_msg}
    outputs = []
    for record in sensor_log.records():
        outputs += logic.push(convert[type(record)](_fake_msg(record)))
    outputs += logic.finish()
    assert logic.late == 0
    assert [o.stamp_ns for o in outputs] == expected.stamps_ns.tolist()
    got = np.stack([o.pose for o in outputs])
    off = np.linalg.norm(got[:, :2, 3] - expected.poses[:, :2, 3], axis=1)
    effect = np.linalg.norm(swept.poses[:, :2, 3] - expected.poses[:, :2, 3], axis=1)
    assert effect.max() > 2e-3  # deskewing moves the poses in this turn
    assert off.max() < (1e-6 if not with_imu else 0.2 * effect.max()), (off.max(), effect.max())
