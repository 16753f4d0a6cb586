"""`fgloc ros2` on real ROS 2 middleware (rclpy + Fast DDS from PyPI): `make ros-test`.

A player process publishes the first 40 s of a simulated bag at its recorded rate (plus
/tf_static, the map transient-local and /initialpose); the node localizes; the player records
its answers. The poses must equal `fgloc localize` on the same records (1 mm), one per scan,
and the latency the node adds over the estimator's own wait for data is measured.

Marked `ros` (not collected into `make test`, which runs without rclpy)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import numpy as np
import pytest

from conftest import REPO

pytestmark = pytest.mark.ros

DURATION_S = 40.0


def _domain_id() -> int:
    return 20 + os.getpid() % 70  # a domain of its own per run (0..101 are safe on one host)


def _play(tmp, sim, *, node_args=(), player_args=(), duration_s=DURATION_S) -> dict:
    """The node and the player on a domain of their own; returns the player's record."""
    from fgloc.ros2.env import isolated_environment

    env = isolated_environment(_domain_id())
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    start = sim.truth["start_pose_map"]
    node_log = open(tmp / "node.log", "w")
    node = subprocess.Popen([sys.executable, "-m", "fgloc.cli.main", "ros2", "--method", "fg", *node_args],
                            env=env, cwd=REPO, stdout=node_log, stderr=subprocess.STDOUT)
    try:
        answers = tmp / "answers.json"
        done = subprocess.run([sys.executable, "-m", "fgloc.ros2.player", str(sim.bag), "--map",
                               str(sim.bag.parent / "map.yaml"), "--initial-pose", *map(str, start), "--duration",
                               str(duration_s), "--out", str(answers), *player_args],
                              env=env, cwd=REPO, capture_output=True, text=True, timeout=180)
        assert done.returncode == 0, done.stderr[-2000:]
    finally:
        node.send_signal(signal.SIGINT)
        try:
            code = node.wait(timeout=20)
        except subprocess.TimeoutExpired:
            node.kill()
            code = node.wait()
        node_log.close()
    return {"sim": sim, "tmp": tmp, "answers": json.loads(answers.read_text()), "node_code": code,
            "node_log": (tmp / "node.log").read_text()}


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    from fgloc.sim import simulate

    return simulate(tmp_path_factory.mktemp("ros2") / "sim", world="office", route="loop", seed=2)


@pytest.fixture(scope="module")
def played(sim):
    return _play(sim.bag.parent.parent, sim)


def _offline(tmp, duration_s=DURATION_S):
    """`fgloc localize` on the same records, with the stamp of the record whose feed gave each pose."""
    from fgloc import api
    from fgloc.estimators import MethodOptions, method_module
    from fgloc.io.mapfile import read_map
    from fgloc.method_config import default_method_config
    from fgloc.ros2.player import trim

    truth = json.loads((tmp / "sim" / "truth.json").read_text())
    sensor_log = trim(api.load_sensor_log(tmp / "sim" / "bag"), duration_s)
    options = MethodOptions(initial_pose=tuple(truth["start_pose_map"]), grid=read_map(tmp / "sim" / "map.yaml"), mode="online")
    result = api.localize(sensor_log, "fg", options=options)
    module = method_module("fg")
    estimator = module.build(sensor_log, default_method_config("fg"), options)
    completed = {}
    for record in sensor_log.records():
        if estimator.uses(record):
            for e in estimator.feed(record):
                completed[e.stamp_ns] = (record.stamp_ns, type(record).__name__.removesuffix("Record").lower())
    return sensor_log, result, completed


def test_node_on_middleware_equals_localize(played):
    assert played["node_code"] == 0, played["node_log"][-2000:]
    sensor_log, result, completed = _offline(played["tmp"])
    expected = result.trajectory
    poses = played["answers"]["poses"]
    scans = played["answers"]["scans"]
    assert len(scans) == len(sensor_log.scans) > 350
    # every scan answered, once, in order, at its own stamp
    assert [p[1] for p in poses] == expected.stamps_ns.tolist() == [s[0] for s in scans]
    assert {p[2] for p in poses} == {"map"}
    got = np.array([p[3] for p in poses])  # n x 7: x y z qx qy qz qw
    assert np.max(np.linalg.norm(got[:, :3] - expected.poses[:, :3, 3], axis=1)) < 1e-3
    yaw = 2 * np.arctan2(got[:, 5], got[:, 6])
    want = np.arctan2(expected.poses[:, 1, 0], expected.poses[:, 0, 0])
    assert np.max(np.abs(np.angle(np.exp(1j * (yaw - want))))) < 1e-3
    cov = np.array([p[4] for p in poses]).reshape(-1, 6, 6)
    assert np.allclose(cov, expected.covariance, atol=1e-9)
    # map -> odom on /tf: composed with the odometry at the stamp it gives the pose back
    from fgloc.estimators import OdometryBuffer
    from fgloc.types import matrix_from_xyz_quat

    odom = OdometryBuffer()
    for r in sensor_log.odom:
        odom.add(r.stamp_ns, r.position, r.orientation)
    tfs = [t for t in played["answers"]["tf"] if t[3] == "odom"]
    assert len(tfs) == len(poses) == len(played["answers"]["tf"]) and {(t[2], t[3]) for t in tfs} == {("map", "odom")}
    for tf, pose in zip(tfs[::25], expected.poses[::25]):
        stamp = tf[1] - 1_000_000_000  # post-dated by transform_tolerance (1 s), as amcl does
        T = matrix_from_xyz_quat(tf[4][:3], tf[4][3:]) @ odom.pose_at(stamp)
        assert np.linalg.norm(T[:3, 3] - pose[:3, 3]) < 1e-3
    # diagnostics carry the health status (the run stays well localized: ok)
    diags = played["answers"]["diagnostics"]
    assert diags and diags[-1][2] == 0 and diags[-1][3].startswith("ok")
    assert diags[-1][4]["late_messages"] == "0" and diags[-1][4]["poses"] == str(len(poses))
    assert any(d[3].startswith("waiting for") or d[3].startswith("ok") for d in diags)


def test_node_latency(played):
    """The latency the node adds: from the publication of the record that completes a pose
    (the odometry after the scan, as the same estimator fed the same records offline shows)
    to the pose received; and scan published -> pose received (e2e)."""
    _, result, completed = _offline(played["tmp"])
    sent = {s[0]: s[1] for s in played["answers"]["scans"]}
    published = {(stamp, kind): t for stamp, kind, t in played["answers"]["published"]}
    e2e, added = [], []
    for recv, stamp, *_ in played["answers"]["poses"]:
        e2e.append((recv - sent[stamp]) * 1e3)
        added.append((recv - published[completed[stamp]]) * 1e3)  # from the record that completes it
    e2e_ms, added_ms = np.array(e2e), np.array(added)
    offline = result.run.timing.to_dict()
    summary = {
        "poses": len(e2e), "e2e_median_ms": float(np.median(e2e_ms)), "e2e_p99_ms": float(np.percentile(e2e_ms, 99)),
        "added_median_ms": float(np.median(added_ms)), "added_p99_ms": float(np.percentile(added_ms, 99)),
        "localize_median_update_ms": offline["median_update_ms"], "localize_p99_update_ms": offline["p99_update_ms"],
        "player_behind_ms": played["answers"]["behind_ms"],
    }
    print("ros2 node latency:", json.dumps(summary))
    (played["tmp"] / "latency.json").write_text(json.dumps(summary, indent=1))
    # causality and a bound that a stalled node would break: a pose never arrives before its
    # data, and the node adds well under a scan period to what the method itself costs
    assert np.all(added_ms > -1.0)
    assert summary["added_median_ms"] < 50.0
    assert summary["added_median_ms"] - summary["localize_median_update_ms"] < 25.0


def test_odometry_from_tf(sim, tmp_path):
    """No Odometry topic: odom -> base_link on /tf (odom_from_tf), as amcl takes it; fg uses
    the odometry's poses only, so the poses are those of `fgloc localize` with the topic."""
    run = _play(tmp_path, sim, node_args=["--ros-args", "-p", "odom_from_tf:=true"], player_args=["--odom-as-tf"],
                duration_s=15.0)
    assert run["node_code"] == 0, run["node_log"][-2000:]
    (tmp_path / "sim").symlink_to(sim.bag.parent)
    _, result, _ = _offline(tmp_path, 15.0)
    poses = run["answers"]["poses"]
    assert [p[1] for p in poses] == result.trajectory.stamps_ns.tolist() and len(poses) > 140
    got = np.array([p[3] for p in poses])
    assert np.max(np.linalg.norm(got[:, :3] - result.trajectory.poses[:, :3, 3], axis=1)) < 1e-3
