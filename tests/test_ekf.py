"""EKF after robot_localization: motion model Jacobian, parameter files, RL's own test bag 2,
simulated heading drift against dead reckoning, and the CLI."""

from __future__ import annotations

import math
import textwrap

import numpy as np
import pytest
import yaml

from conftest import assert_one_line_error, data_file, run_cli
from fgloc import api
from fgloc.errors import ConfigError
from fgloc.estimators import ekf
from fgloc.estimators.rl_params import parse_rl_params, planar_defaults
from fgloc.method_config import load_method_config, load_rl_params

# RL's expected final position for its bag2 EKF test, and the tolerance (SOURCE.md)
BAG2_FINAL = np.array([1.0206, 3.4292, 0.7419])
BAG2_TOLERANCE_M = 0.1383

CONFIG_BAG2 = [False, False, False, False, False, False, True, True, True, False, False, True, False, False, False]
IMU_BAG2 = [False, False, False, True, True, True, False, False, False, True, True, True, True, True, True]
Q_BAG2 = [0.03, 0.03, 0.04, 0.03, 0.03, 0.06, 0.025, 0.025, 0.05, 0.002, 0.002, 0.004, 0.01, 0.01, 0.01]


def _matrix_text(diagonal: list[float], indent: int) -> str:
    """A 15 x 15 matrix as users write it in RL files (rows of 15, `1e-9` spelled without a dot)."""
    rows = []
    for i, d in enumerate(diagonal):
        row = ["0.0"] * 15
        row[i] = "1e-9" if d == 1e-9 else repr(d)
        rows.append(", ".join(row))
    pad = " " * indent
    return "[" + (",\n" + pad).join(rows) + "]"


def bag2_ros2_yaml() -> str:
    """Written like robot_localization's test_ekf_localization_node_bag2.yaml (two nodes)."""
    params = f"""\
        use_sim_time: true
        clear_params: true
        filter_type: "ekf"
        frequency: 50.0
        sensor_timeout: 0.1
        odom0: /jackal_velocity_controller/odom
        imu0: /imu/data
        map_frame: map
        odom_frame: odom
        base_link_frame: base_link
        world_frame: odom
        odom0_config: {yaml.safe_dump(CONFIG_BAG2, default_flow_style=True).strip()}
        odom0_relative: false
        imu0_config: {yaml.safe_dump(IMU_BAG2, default_flow_style=True).strip()}
        odom0_queue_size: 10
        imu0_queue_size: 10
        imu0_remove_gravitational_acceleration: true
        process_noise_covariance: {_matrix_text(Q_BAG2, 36)}
        initial_estimate_covariance: {_matrix_text([1e-9] * 15, 36)}
"""
    return (
        "# filter node and test node, as in robot_localization's test file\n"
        "test_ekf_localization_node_bag2_ekf:\n    ros__parameters:\n"
        + textwrap.indent(textwrap.dedent(params), " " * 8)
        + "\ntest_ekf_localization_node_bag2_pose:\n    ros__parameters:\n"
        "        clear_params: true\n        final_x: 1.0206\n        final_y: 3.4292\n"
        "        final_z: 0.7419\n        tolerance: 0.1383\n        output_final_position: true\n"
    )


def bag2_ros1_yaml() -> str:
    """The same parameters in the ROS 1 flat rosparam layout."""
    doc = yaml.safe_load(bag2_ros2_yaml())["test_ekf_localization_node_bag2_ekf"]["ros__parameters"]
    return yaml.safe_dump(doc, sort_keys=False)


# ---------------------------------------------------------------------------- motion model


def test_motion_jacobian_matches_numerical_differences():
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(200):
        x = rng.normal(size=15)
        x[3:6] = rng.uniform(-1.2, 1.2, 3)  # keep pitch away from +-90 deg
        dt = float(rng.uniform(0.005, 0.3))
        J = ekf.motion_jacobian(x, dt)
        num = np.zeros((15, 15))
        eps = 1e-6
        for j in range(15):
            d = np.zeros(15)
            d[j] = eps
            fp, fm = ekf.motion_model(x + d, dt), ekf.motion_model(x - d, dt)
            diff = fp - fm
            diff[3:6] = (diff[3:6] + np.pi) % (2 * np.pi) - np.pi
            num[:, j] = diff / (2 * eps)
        worst = max(worst, float(np.abs(J - num).max()))
    assert worst < 1e-6, worst


def test_motion_model_moves_in_the_body_frame():
    x = np.zeros(15)
    x[5] = math.pi / 2  # facing +y
    x[6] = 1.0  # 1 m/s forward
    x[11] = 0.1  # yaw rate
    y = ekf.motion_model(x, 0.5)
    assert y[0] == pytest.approx(0.0, abs=1e-12)
    assert y[1] == pytest.approx(0.5)
    assert y[5] == pytest.approx(math.pi / 2 + 0.05)


def test_correct_gates_by_mahalanobis_distance():
    f = ekf.Ekf(initial_covariance=np.eye(15) * 0.01)
    mask = np.zeros(15, bool)
    mask[0] = True
    z = np.zeros(15)
    z[0] = 1.0  # 1 m against sigma ~0.1: about 10 sigmas
    cov = np.eye(15) * 1e-4
    assert not f.correct(z, cov, mask, threshold=5.0)
    assert f.state[0] == 0.0 and f.rejected == 1
    assert f.correct(z, cov, mask, threshold=20.0)
    assert f.state[0] == pytest.approx(0.01 / (0.01 + 1e-4))


# ---------------------------------------------------------------------------- parameter files


def test_ros2_and_ros1_layouts_give_the_same_parameters(tmp_path):
    (tmp_path / "ros2.yaml").write_text(bag2_ros2_yaml())
    (tmp_path / "ros1.yaml").write_text(bag2_ros1_yaml())
    a, b = load_rl_params(tmp_path / "ros2.yaml"), load_rl_params(tmp_path / "ros1.yaml")
    assert (a.layout, b.layout) == ("ros2", "ros1")
    da, db = a.to_dict(), b.to_dict()
    for d in (da, db):
        d.pop("source"), d.pop("layout")
    assert da == db
    assert a.frequency == 50.0 and a.sensor_timeout_s == 0.1 and not a.two_d_mode
    assert a.odom.topic == "/jackal_velocity_controller/odom" and a.imu.topic == "/imu/data"
    assert list(a.odom.config) == CONFIG_BAG2 and list(a.imu.config) == IMU_BAG2
    assert a.imu.remove_gravitational_acceleration
    assert np.allclose(np.diag(a.process_noise_covariance), Q_BAG2)
    assert np.allclose(a.initial_estimate_covariance, 1e-9 * np.eye(15))  # `1e-9` read as a number
    assert "queue_size" not in da and "odom0_queue_size" in a.ignored
    cfg_in = ekf.config_input(a)
    assert cfg_in.odom_topic == "/jackal_velocity_controller/odom" and cfg_in.imu_topic == "/imu/data"


def test_ros1_namespaced_layout_and_diagonal_covariance():
    doc = {"ekf_se_odom": {"frequency": 30, "two_d_mode": True, "odom0": "/odom",
                           "odom0_config": [False] * 6 + [True] + [False] * 8,
                           "process_noise_covariance": [0.1] * 15,
                           "odom0_twist_rejection_threshold": 3}}
    p = parse_rl_params(doc, "x.yaml")
    assert p.two_d_mode and p.frequency == 30.0
    assert np.allclose(p.process_noise_covariance, 0.1 * np.eye(15))
    assert p.odom.twist_rejection_threshold == 3.0 and p.imu is None


@pytest.mark.parametrize(
    "doc, needle",
    [
        ({"frequency": 30, "odom0": "/odom", "odom0_cnofig": [True] * 15}, "odom0_cnofig"),
        ({"frequency": 30, "odom0": "/odom", "two_d_mod": True}, "two_d_mod"),
        ({"frequency": "fast", "odom0": "/odom"}, "frequency"),
        ({"odom0": "/odom", "two_d_mode": "yes"}, "two_d_mode"),
        ({"odom0": "/odom", "odom0_config": [True] * 14}, "odom0_config"),
        ({"odom0": "/odom", "process_noise_covariance": [0.1] * 20}, "process_noise_covariance"),
        ({"odom0": "/odom", "odom1_config": [True] * 15}, "odom1"),  # settings without the odom1 topic
        ({"odom0": "/odom", "pose0": "/pose", "pose0_remove_gravitational_acceleration": True}, "pose0_remove"),
        ({"odom0": "/odom", "twist0": "/twist", "twist0_rejection_threshold": -1.0}, "twist0_rejection_threshold"),
        ({"imu0": "/imu"}, "odom0"),
    ],
)
def test_bad_parameters_are_errors_naming_file_and_key(tmp_path, doc, needle):
    path = tmp_path / "rl.yaml"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ConfigError) as err:
        load_rl_params(path)
    assert needle in str(err.value) and str(path) in str(err.value)


def test_planar_defaults():
    p = planar_defaults()
    assert p.two_d_mode
    names = ekf.STATE_NAMES
    assert [names[i] for i in np.flatnonzero(p.odom.config)] == ["vx", "vy", "vyaw"]
    assert [names[i] for i in np.flatnonzero(p.imu.config)] == ["vyaw", "ax", "ay"]


# ---------------------------------------------------------------------------- robot_localization's bag 2


def test_bag2_ends_within_rl_tolerance(tmp_path):
    path = tmp_path / "bag2.yaml"
    path.write_text(bag2_ros2_yaml())
    cfg = load_rl_params(path)
    bag = data_file("robot-localization-testbags", "test2.bag")
    sensor_log = api.load_sensor_log(bag, input_cfg=ekf.config_input(cfg), require=ekf.REQUIRES)
    assert sensor_log.topics["odom"] == "/jackal_velocity_controller/odom"
    result = api.localize(sensor_log, "ekf", config=cfg)
    traj = result.trajectory
    assert len(traj) == len(sensor_log.odom)  # one estimate per odometry stamp (no scans)
    error = float(np.linalg.norm(traj.positions[-1] - BAG2_FINAL))
    assert error < BAG2_TOLERANCE_M, (traj.positions[-1], error)
    assert traj.covariance is not None and np.all(np.linalg.eigvalsh(traj.covariance[-1]) > -1e-12)
    assert result.run.config["rejected"] == 0


# ---------------------------------------------------------------------------- simulated heading drift


@pytest.mark.parametrize("route", ["straight", "curve"])
def test_ekf_drifts_less_in_heading_than_odometry(route):
    from fgloc.eval import evaluate_trajectory
    from fgloc.sim import simulate_records
    from fgloc.types import SensorLog

    for seed in (0, 1):
        sim = simulate_records(world="office", route=route, seed=seed)
        log = SensorLog(source=f"sim:{route}:{seed}", odom=sim.odom, imu=sim.imu, scans=sim.scans, extrinsics=sim.extrinsics)
        err = {}
        for method in ("odom", "ekf"):
            ev = evaluate_trajectory(sim.groundtruth, api.localize(log, method).trajectory, align_start=True)
            err[method] = float(np.mean(np.abs(ev.heading_error_deg)))
        assert err["ekf"] < 0.6 * err["odom"], (route, seed, err)


# ---------------------------------------------------------------------------- CLI


def test_cli_localize_with_rl_config(tmp_path):
    cfg = tmp_path / "rl.yaml"
    cfg.write_text(bag2_ros1_yaml())
    out = tmp_path / "est.tum"
    bag = data_file("robot-localization-testbags", "test2.bag")
    res = run_cli("localize", bag, "--method", "ekf", "--config", cfg, "--out", out)
    assert res.code == 0, res.stderr
    assert out.is_file() and (tmp_path / "est.cov.csv").is_file()
    last = np.array(out.read_text().split("\n")[-2].split()[1:4], float)
    assert np.linalg.norm(last - BAG2_FINAL) < BAG2_TOLERANCE_M


def test_cli_bad_config_is_one_line_error(tmp_path):
    cfg = tmp_path / "rl.yaml"
    cfg.write_text("frequency: 30\nodom0: /odom\nodom0_confg: [true]\n")
    out = tmp_path / "est.tum"
    res = run_cli("localize", data_file("robot-localization-testbags", "test2.bag"), "--method", "ekf", "--config", cfg, "--out", out)
    assert_one_line_error(res, cfg)
    assert "odom0_confg" in res.stderr
    assert not out.exists()


def test_dump_config_round_trips_the_defaults(tmp_path):
    from conftest import run_cli

    res = run_cli("dump-config", "--method", "ekf")
    assert res.code == 0, res.stderr
    path = tmp_path / "ekf.yaml"
    path.write_text(res.stdout)
    back, default = load_method_config("ekf", path).to_dict(), load_method_config("ekf", None).to_dict()
    for key in ("source", "layout"):
        back.pop(key), default.pop(key)
    assert back == default
