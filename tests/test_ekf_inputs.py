"""robot_localization's inputs as RL takes them: any number of odomN / imuN / poseN / twistN,
each with its own config vector, flags and thresholds; RL's own sample parameter files
(params/ekf.yaml in the ROS 2 layout, params/ekf_template.yaml in the ROS 1 layout) accepted
with only their topics changed to the bag's; every bad key reported at once."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from fgloc import api
from fgloc.errors import ConfigError
from fgloc.estimators import ekf
from fgloc.eval import evaluate_trajectory
from fgloc.method_config import load_rl_params
from fgloc.types import matrix_from_planar, planar_from_matrix, quat_from_matrix

NS = 1_000_000_000
Q_DIAG = [0.05, 0.05, 0.06, 0.03, 0.03, 0.06, 0.025, 0.025, 0.04, 0.01, 0.01, 0.02, 0.01, 0.01, 0.015]
F, T = False, True

# The content of robot_localization's params/ekf.yaml (its comments left out), topics changed
# to the test bag's: example/odom -> /odom, example/odom2 -> /odom_visual, example/pose ->
# /pose, example/twist -> /twist, example/imu -> /imu.
RL_EKF_YAML = f"""
ekf_filter_node:
    ros__parameters:
        frequency: 30.0
        sensor_timeout: 0.1
        two_d_mode: false
        transform_time_offset: 0.0
        transform_timeout: 0.0
        print_diagnostics: true
        debug: false
        debug_out_file: /path/to/debug/file.txt
        permit_corrected_publication: false
        publish_acceleration: false
        publish_tf: true
        map_frame: map
        odom_frame: odom
        base_link_frame: base_link
        world_frame: odom
        odom0: /odom
        odom0_config: [true,  true,  false,
                       false, false, false,
                       false, false, false,
                       false, false, true,
                       false, false, false]
        odom0_queue_size: 2
        odom0_differential: false
        odom0_relative: false
        odom0_pose_use_child_frame: false
        odom0_pose_rejection_threshold: 5.0
        odom0_twist_rejection_threshold: 1.0
        odom1: /odom_visual
        odom1_config: [false, false, true,
                       false, false, false,
                       false, false, false,
                       false, false, true,
                       false, false, false]
        odom1_differential: false
        odom1_relative: true
        odom1_queue_size: 2
        odom1_pose_rejection_threshold: 2.0
        odom1_twist_rejection_threshold: 0.2
        pose0: /pose
        pose0_config: [true,  true,  false,
                       false, false, false,
                       false, false, false,
                       false, false, false,
                       false, false, false]
        pose0_differential: true
        pose0_relative: false
        pose0_queue_size: 5
        pose0_rejection_threshold: 2.0
        twist0: /twist
        twist0_config: [false, false, false,
                        false, false, false,
                        true,  true,  true,
                        false, false, false,
                        false, false, false]
        twist0_queue_size: 3
        twist0_rejection_threshold: 2.0
        imu0: /imu
        imu0_config: [false, false, false,
                      true,  true,  true,
                      false, false, false,
                      true,  true,  true,
                      true,  true,  true]
        imu0_differential: false
        imu0_relative: true
        imu0_queue_size: 5
        imu0_pose_rejection_threshold: 0.8
        imu0_twist_rejection_threshold: 0.8
        imu0_linear_acceleration_rejection_threshold: 0.8
        imu0_remove_gravitational_acceleration: true
        use_control: true
        stamped_control: false
        control_timeout: 0.2
        control_config: [true, false, false, false, false, true]
        acceleration_limits: [1.3, 0.0, 0.0, 0.0, 0.0, 3.4]
        deceleration_limits: [1.3, 0.0, 0.0, 0.0, 0.0, 4.5]
        acceleration_gains: [0.8, 0.0, 0.0, 0.0, 0.0, 0.9]
        deceleration_gains: [1.0, 0.0, 0.0, 0.0, 0.0, 1.0]
        process_noise_covariance: {[float(v) for v in np.diag(Q_DIAG).reshape(-1)]}
        initial_estimate_covariance: [1e-9, 1e-9, 1e-9, 1e-9, 1e-9, 1e-9, 1e-9, 1e-9, 1e-9, 1e-9, 1e-9, 1e-9, 1e-9, 1e-9, 1e-9]
"""

# robot_localization's params/ekf_template.yaml (ROS 1 flat layout), topics changed likewise;
# it repeats odom1_differential / odom1_relative where imu0's would be (YAML: the last wins).
RL_TEMPLATE_YAML = f"""
frequency: 30
sensor_timeout: 0.1
transform_time_offset: 0.0
two_d_mode: false
print_diagnostics: true

debug: false
debug_out_file: /path/to/debug/file.txt

map_frame: map
odom_frame: odom
base_link_frame: base_link
world_frame: odom

use_control: true
stamped_control: false
control_timeout: 0.2
control_config: [true, false, false, false, false, true]
acceleration_limits: [1.3, 0.0, 0.0, 0.0, 0.0, 3.4]
deceleration_limits: [1.3, 0.0, 0.0, 0.0, 0.0, 4.5]
acceleration_gains: [0.8, 0.0, 0.0, 0.0, 0.0, 0.9]
deceleration_gains: [1.0, 0.0, 0.0, 0.0, 0.0, 1.0]

odom0: /odom
odom0_config: [true,true,false,
               false, false, false,
               false, false, false,
               false, false, true,
               false, false, false]
odom0_differential: false
odom0_relative: false
odom0_queue_size: 2
odom0_pose_rejection_threshold: 5
odom0_twist_rejection_threshold: 1

odom1: /odom_visual
odom1_config: [false, false, true,
               false, false, false,
               false, false, false,
               false, false, true,
               false, false, false]
odom1_differential: false
odom1_relative: true
odom1_queue_size: 2
odom1_pose_rejection_threshold: 2
odom1_twist_rejection_threshold: 0.2

pose0: /pose
pose0_config: [true,  true,  false,
               false, false, false,
               false, false, false,
               false, false, false,
               false, false, false]
pose0_differential: true
pose0_relative: false
pose0_queue_size: 5
pose0_rejection_threshold: 2

twist0: /twist
twist0_config: [false, false, false,
                false, false, false,
                true,  true,  true,
                false, false, false,
                false, false, false]
twist0_queue_size: 3
twist0_rejection_threshold: 2

imu0: /imu
imu0_config: [false, false, false,
              true,  true,  true,
              false, false, false,
              true,  true,  true,
              true,  true,  true]
odom1_differential: false
odom1_relative: true
imu0_queue_size: 5
imu0_pose_rejection_threshold: 0.8
imu0_twist_rejection_threshold: 0.8
imu0_linear_acceleration_rejection_threshold: 0.8

process_noise_covariance: {[float(v) for v in np.diag(Q_DIAG).reshape(-1)]}
initial_estimate_covariance: {[float(v) for v in (1e-9 * np.eye(15)).reshape(-1)]}
"""


def _write_bag_with_inputs(sim, path):
    """The simulated run as a ROS 2 bag (/odom wheel odometry, /imu, /scan, /tf_static) plus a
    second odometry (/odom_visual: the true path from the start, 1 cm noise, in the odom
    frame), /pose (PoseWithCovarianceStamped of the same) and /twist (the true body velocity,
    TwistWithCovarianceStamped in base_link), all at the wheel odometry's stamps."""
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    from fgloc.sim.scenario import write_bag

    base = write_bag(path.parent / "base_bag", sim)
    ts = get_typestore(Stores.ROS2_HUMBLE)
    M = ts.types
    Header, Time = M["std_msgs/msg/Header"], M["builtin_interfaces/msg/Time"]
    Pose, Point, Quaternion = M["geometry_msgs/msg/Pose"], M["geometry_msgs/msg/Point"], M["geometry_msgs/msg/Quaternion"]
    PoseCov, TwistCov, Twist, Vector3 = (M["geometry_msgs/msg/PoseWithCovariance"], M["geometry_msgs/msg/TwistWithCovariance"],
                                         M["geometry_msgs/msg/Twist"], M["geometry_msgs/msg/Vector3"])
    Odometry = M["nav_msgs/msg/Odometry"]
    PoseStamped = M["geometry_msgs/msg/PoseWithCovarianceStamped"]
    TwistStamped = M["geometry_msgs/msg/TwistWithCovarianceStamped"]
    gt = sim.groundtruth
    rng = np.random.default_rng(5)
    start_inv = np.linalg.inv(gt.poses[0])
    stamps = np.array([r.stamp_ns for r in sim.odom], np.int64)
    planar = gt.planar  # n x 3 in the map
    xy = np.column_stack([np.interp(stamps, gt.stamps_ns, planar[:, 0]), np.interp(stamps, gt.stamps_ns, planar[:, 1])])
    yaw = np.interp(stamps, gt.stamps_ns, np.unwrap(planar[:, 2]))
    extra = []
    for i, t in enumerate(stamps):
        rel = start_inv @ matrix_from_planar(xy[i, 0], xy[i, 1], yaw[i])
        x, y, th = planar_from_matrix(rel) + rng.normal(0, [0.01, 0.01, 0.005])
        q = quat_from_matrix(matrix_from_planar(x, y, th))
        sec, nsec = divmod(int(t), NS)
        hdr = lambda frame: Header(stamp=Time(sec=sec, nanosec=nsec), frame_id=frame)  # noqa: E731
        pose = Pose(position=Point(x=float(x), y=float(y), z=0.0),
                    orientation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])))
        pcov = np.diag([1e-4, 1e-4, 1e-4, 1e-4, 1e-4, 2.5e-5]).reshape(36)
        j = min(i + 1, len(stamps) - 1)
        dt = max((stamps[j] - stamps[i]) / NS, 1e-3)
        dx, dy = xy[j] - xy[i]
        v = float(np.cos(yaw[i]) * dx + np.sin(yaw[i]) * dy) / dt
        w = float(yaw[j] - yaw[i]) / dt
        twist = Twist(linear=Vector3(x=v, y=0.0, z=0.0), angular=Vector3(x=0.0, y=0.0, z=w))
        tcov = np.diag([1e-4] * 6).reshape(36)
        extra.append((int(t), "/odom_visual", Odometry(header=hdr("odom"), child_frame_id="base_link",
                                                      pose=PoseCov(pose=pose, covariance=pcov),
                                                      twist=TwistCov(twist=Twist(linear=Vector3(x=0.0, y=0.0, z=0.0),
                                                                                 angular=Vector3(x=0.0, y=0.0, z=0.0)),
                                                                     covariance=tcov))))
        extra.append((int(t), "/pose", PoseStamped(header=hdr("odom"), pose=PoseCov(pose=pose, covariance=pcov))))
        extra.append((int(t), "/twist", TwistStamped(header=hdr("base_link"), twist=TwistCov(twist=twist, covariance=tcov))))
    types = {"/odom_visual": "nav_msgs/msg/Odometry", "/pose": "geometry_msgs/msg/PoseWithCovarianceStamped",
             "/twist": "geometry_msgs/msg/TwistWithCovarianceStamped"}
    with AnyReader([base]) as reader, Writer(path, version=9) as writer:
        conns = {}
        for c in reader.connections:
            conns[c.topic] = writer.add_connection(c.topic, c.msgtype, typestore=ts)
        for topic, msgtype in types.items():
            conns[topic] = writer.add_connection(topic, msgtype, typestore=ts)
        messages = [(t, topic, None, raw) for c, t, raw in reader.messages() for topic in [c.topic]]
        messages += [(t, topic, msg, None) for t, topic, msg in extra]
        for t, topic, msg, raw in sorted(messages, key=lambda m: m[0]):
            writer.write(conns[topic], t, raw if raw is not None else ts.serialize_cdr(msg, types[topic]))
    return path


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    from fgloc.sim import simulate_records

    sim = simulate_records(world="office", route="curve", seed=3)
    out = tmp_path_factory.mktemp("inputs")
    return _write_bag_with_inputs(sim, out / "bag"), sim


@pytest.mark.parametrize("text, layout", [(RL_EKF_YAML, "ros2"), (RL_TEMPLATE_YAML, "ros1")])
def test_rl_sample_parameter_files_are_accepted(tmp_path, text, layout):
    path = tmp_path / "ekf.yaml"
    path.write_text(text)
    p = load_rl_params(path)
    assert p.layout == layout
    assert [s.name for s in p.sensors] == ["odom0", "odom1", "imu0", "pose0", "twist0"]
    by = {s.name: s for s in p.sensors}
    assert by["odom1"].topic == "/odom_visual" and by["odom1"].relative and not by["odom1"].differential
    assert [ekf.STATE_NAMES[i] for i in np.flatnonzero(by["odom1"].config)] == ["z", "vyaw"]
    assert by["odom1"].pose_rejection_threshold == 2.0 and by["odom1"].twist_rejection_threshold == 0.2
    assert by["pose0"].differential and by["pose0"].pose_rejection_threshold == 2.0
    assert by["twist0"].twist_rejection_threshold == 2.0 and by["twist0"].pose_rejection_threshold == np.inf
    assert by["imu0"].linear_acceleration_rejection_threshold == 0.8
    assert by["imu0"].remove_gravitational_acceleration == (layout == "ros2")  # the template does not set it
    assert {"use_control", "control_config", "print_diagnostics"} <= set(p.ignored)
    cfg_in = ekf.config_input(p)
    assert (cfg_in.odom_topic, cfg_in.imu_topic) == ("/odom", "/imu")
    assert cfg_in.inputs == {"/odom_visual": "odom", "/pose": "pose", "/twist": "twist"}


def test_every_bad_key_is_listed_at_once(tmp_path):
    path = tmp_path / "rl.yaml"
    path.write_text(yaml.safe_dump({"frequency": "fast", "odom0": "/odom", "odom0_cnofig": [True] * 15, "odom1": "/o2",
                                    "odom1_config": [True] * 3, "imu0_remove_gravity": True, "two_d_mod": True}))
    with pytest.raises(ConfigError) as err:
        load_rl_params(path)
    text = str(err.value)
    assert text.startswith(f"{path}: ") and text.count(str(path)) == 1
    for key in ("frequency", "odom0_cnofig", "odom1_config", "imu0_remove_gravity", "two_d_mod"):
        assert key in text, key
    assert text.count(";") == 4


def test_rl_sample_runs_on_a_bag_with_every_input(bag, tmp_path):
    path, sim = bag
    cfg_path = tmp_path / "ekf.yaml"
    cfg_path.write_text(RL_EKF_YAML)
    cfg = load_rl_params(cfg_path)
    sensor_log = api.load_sensor_log(path, input_cfg=ekf.config_input(cfg), require=ekf.REQUIRES)
    assert set(sensor_log.inputs) == {"/odom_visual", "/pose", "/twist"}
    assert all(len(r) == len(sensor_log.odom) for r in sensor_log.inputs.values())
    run = api.localize(sensor_log, "ekf", config=cfg).run
    inputs = run.config["inputs"]
    for name in ("odom0", "odom1", "pose0", "twist0", "imu0"):
        assert inputs[name]["fused"] + inputs[name]["rejected"] > 100, (name, inputs[name])
    assert np.all(np.isfinite(run.trajectory.poses))


def test_two_odometry_topics_are_both_fused(bag, tmp_path):
    """Wheel odometry (twist) alone drifts (ATE 0.40 m on this run); with a second odometry
    topic giving the pose (as a visual odometry would) the EKF fuses both and follows the
    truth (0.014 m)."""
    path, sim = bag
    base = {"frequency": 50.0, "two_d_mode": True, "odom0": "/odom", "odom0_config": [F] * 6 + [T, T, F, F, F, T] + [F] * 3}
    both = dict(base, odom1="/odom_visual", odom1_config=[T, T, F, F, F, T] + [F] * 9, odom1_pose_rejection_threshold=5.0)
    errors, runs = {}, {}
    for name, params in (("wheel", base), ("both", both)):
        cfg_path = tmp_path / f"{name}.yaml"
        cfg_path.write_text(yaml.safe_dump({"ekf_filter_node": {"ros__parameters": params}}))
        cfg = load_rl_params(cfg_path)
        sensor_log = api.load_sensor_log(path, input_cfg=ekf.config_input(cfg), require=ekf.REQUIRES)
        runs[name] = api.localize(sensor_log, "ekf", config=cfg).run
        errors[name] = evaluate_trajectory(sim.groundtruth, runs[name].trajectory, align_start=True).to_dict()["ate_m"]["rmse"]
    assert set(runs["wheel"].config["inputs"]) == {"odom0"}
    assert runs["both"].config["inputs"]["odom1"]["fused"] > 0.95 * len(sim.odom)
    assert errors["both"] < 0.03 and errors["wheel"] > 5 * errors["both"], errors


def test_extra_odometry_without_scans_gives_one_pose_per_own_odometry_stamp(tmp_path):
    """Without scans the EKF puts out a pose per stamp of the log's own odometry; a second
    odometry topic (same stamps here) is fused but adds no poses of its own."""
    import dataclasses

    from fgloc.sim import simulate_records
    from fgloc.types import SensorLog

    sim = simulate_records(world="office", route="calib-1m", seed=4)
    second = [dataclasses.replace(r, topic="/odom2") for r in sim.odom]
    sensor_log = SensorLog(source="sim", odom=sim.odom, imu=sim.imu, extrinsics=sim.extrinsics,
                           topics={"odom": "/odom", "imu": "/imu"}, inputs={"/odom2": second})
    path = tmp_path / "two.yaml"
    path.write_text(yaml.safe_dump({"frequency": 30.0, "two_d_mode": True, "odom0": "/odom",
                                    "odom0_config": [F] * 6 + [T, T, F, F, F, T] + [F] * 3, "odom1": "odom2",
                                    "odom1_config": [T, T, F, F, F, T] + [F] * 9}))
    cfg = load_rl_params(path)
    assert cfg.sensors[1].topic == "/odom2"  # a relative topic, resolved as RL's node resolves it
    run = api.localize(sensor_log, "ekf", config=cfg).run
    assert len(run.trajectory) == len(sim.odom)
    assert np.all(np.diff(run.trajectory.stamps_ns) > 0)
    assert run.config["inputs"]["odom1"]["fused"] > 0.9 * len(sim.odom)
    assert run.timing.to_dict()["updates"] == len(sim.odom)  # a cycle per own odometry message, not per input message
