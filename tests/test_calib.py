"""Calibration against the simulator's true parameters (truth.json), CALIB.yaml round trip,
apply() on dead reckoning, and the `fgloc calibrate` / `localize --calib` commands."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import assert_one_line_error, run_cli
from fgloc.calib import Calibration, OdometryCalibration, calibrate, read_calibration, write_calibration
from fgloc.calib.imu import allan_deviation, fit_accel_norm
from fgloc.calib.model import ImuCalibration
from fgloc.errors import ConfigError, DataError
from fgloc.sim import SimConfig, simulate, simulate_records
from fgloc.types import SensorLog

CHANGED = SimConfig.model_validate(
    {"wheels": {"left_error": 0.03, "right_error": 0.015}, "track": {"effective_factor": 1.3}}
)


def _log(res, name: str) -> SensorLog:
    return SensorLog(source=name, odom=res.odom, imu=res.imu, scans=res.scans, extrinsics=res.extrinsics)


def _straight_drift_truth(truth: dict) -> float:
    """Odometry heading change per odometry metre on a true straight, from the wheel radii."""
    w, c = truth["wheels"], truth["track"]["nominal_half_track_m"]
    kl, kr = w["nominal_radius_m"] / w["left_radius_m"], w["nominal_radius_m"] / w["right_radius_m"]
    return (kr - kl) / (c * (kl + kr))


@pytest.fixture(scope="module")
def runs():
    out = {}
    for cfg_name, cfg in (("default", None), ("changed", CHANGED)):
        for route in ("calib-1m", "calib-360"):
            res = simulate_records(world="office", route=route, seed=3, config=cfg)
            out[cfg_name, route] = (res, calibrate(_log(res, route)))
    return out


@pytest.fixture(scope="module")
def static_run():
    res = simulate_records(world="office", route="static", seed=5)
    return res, calibrate(_log(res, "static"), ["imu-static"])


@pytest.mark.parametrize("cfg_name", ["default", "changed"])
def test_linear_factor_within_1_percent(runs, cfg_name):
    res, run = runs[cfg_name, "calib-1m"]
    assert run.procedures == ["odom-1m"]  # found from the bag, with no flag
    truth = res.truth["odometry"]["linear_factor"]
    assert abs(run.linear.linear_factor / truth - 1) < 0.01
    # straight yaw drift (wheel asymmetry) within 10 % of the wheel radii's
    drift = _straight_drift_truth(res.truth)
    assert abs(run.linear.straight_yaw_drift_rad_per_m - drift) < 0.1 * abs(drift)


@pytest.mark.parametrize("cfg_name", ["default", "changed"])
def test_angular_factor_within_1_percent(runs, cfg_name):
    res, run = runs[cfg_name, "calib-360"]
    assert run.procedures == ["odom-360"]
    truth = res.truth["odometry"]["angular_factor"]
    assert abs(run.angular.angular_factor / truth - 1) < 0.01


def test_changed_robot_factors_really_differ(runs):
    # the changed robot is a meaningful check: the factors move by more than the tolerance
    lin = runs["changed", "calib-1m"][1].linear.linear_factor
    ang = runs["changed", "calib-360"][1].angular.angular_factor
    assert lin > 1.015 and ang < 0.8


def test_gyro_bias_within_10_percent(static_run):
    res, run = static_run
    truth = np.mean(res.truth["gyro"]["bias_samples"]["rad_s"], axis=0)
    est = run.imu.gyro_bias_rad_s
    assert np.all(np.abs(est - truth) < 0.1 * np.abs(truth)), (est, truth)


def test_accel_bias_within_002(static_run):
    res, run = static_run
    assert run.imu.accel_observable == "level"  # the simulated car sits level, IMU extrinsic known
    truth = np.mean(res.truth["accel"]["bias_samples"]["mps2"], axis=0)
    assert np.all(np.abs(run.imu.accel_bias_mps2 - truth) < 0.02), (run.imu.accel_bias_mps2, truth)
    # and it is not trivially passing: the bias is larger than the tolerance somewhere
    assert np.abs(truth).max() > 0.02


def test_allan_arw_matches_configured_noise(static_run):
    res, run = static_run
    noise = res.truth["gyro"]["noise_rad_s"]  # per sample
    dt = 1.0 / res.truth["rates_hz"]["imu"]
    expected = noise * np.sqrt(dt)  # 0.3 deg/s at 100 Hz -> 5.24e-4 rad/sqrt(s) = 1.8 deg/sqrt(h)
    arw = run.imu.gyro_allan.random_walk()
    assert np.all(np.abs(arw / expected - 1) < 0.2), (arw, expected)
    vrw = run.imu.accel_allan.random_walk()
    assert np.all(np.abs(vrw / (res.truth["accel"]["noise_mps2"] * np.sqrt(dt)) - 1) < 0.2)
    bi = run.imu.gyro_allan.bias_instability()
    assert np.all(bi > 0) and np.all(bi < noise)


def test_allan_deviation_of_white_noise_has_slope_minus_half():
    rng = np.random.default_rng(0)
    ad = allan_deviation(rng.normal(0, 0.01, (20000, 1)), 0.01)
    slope = np.polyfit(np.log(ad.tau_s[ad.tau_s < 5]), np.log(ad.adev[ad.tau_s < 5, 0]), 1)[0]
    assert abs(slope + 0.5) < 0.05
    assert abs(ad.random_walk()[0] / 1e-3 - 1) < 0.05


def test_accel_norm_fit_recovers_bias_and_scale():
    g = 9.80665
    dirs = np.array([[0, 0, 1], [0, 0, -1], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]], float)
    bias, scale = np.array([0.05, -0.08, 0.03]), 1.01
    b, s = fit_accel_norm(scale * g * dirs + bias, g)
    assert np.allclose(b, bias, atol=1e-6) and abs(s - scale) < 1e-6


def test_static_window_refused_when_too_short(runs):
    res, _ = runs["default", "calib-1m"]
    with pytest.raises(DataError, match="no static IMU period"):
        calibrate(_log(res, "calib-1m"), ["imu-static"])


# ------------------------------------------------------------------------ file
def test_calib_yaml_round_trip(tmp_path, runs, static_run):
    lin = runs["default", "calib-1m"][1].calibration
    ang = runs["default", "calib-360"][1].calibration
    cal = lin.merged(ang).merged(static_run[1].calibration)
    path = write_calibration(cal, tmp_path / "calib.yaml")
    text = path.read_text()
    assert text.startswith("# fgloc calibration") and "actual distance / odometry distance" in text
    back = read_calibration(path)
    assert back == cal
    assert back.odometry.linear_factor == lin.odometry.linear_factor  # exact float round trip
    assert back.odometry.angular_factor == ang.odometry.angular_factor
    assert back.imu.gyro_bias_rad_s == static_run[1].calibration.imu.gyro_bias_rad_s


def test_merge_keeps_what_the_newer_run_did_not_measure():
    old = Calibration(odometry=OdometryCalibration(linear_factor=1.02, straight_yaw_drift_rad_per_m=0.03))
    new = Calibration(odometry=OdometryCalibration(angular_factor=0.9))
    merged = old.merged(new)
    assert merged.odometry.linear_factor == 1.02 and merged.odometry.angular_factor == 0.9
    assert merged.odometry.straight_yaw_drift_rad_per_m == 0.03


@pytest.mark.parametrize(
    "text, what",
    [
        ("schema: fgloc.calib/1\nodometry: {linear_factr: 1.0}\n", "unknown key"),
        ("schema: fgloc.calib/1\nodometry: {linear_factor: fast}\n", "linear_factor"),
        ("schema: fgloc.calib/1\nimu: {gyro_bias_rad_s: [0, 0]}\n", "gyro_bias_rad_s"),
        ("schema: fgloc.calib/1\nodometry: {linear_factor: -1}\n", "greater than 0"),
        ("odometry: {linear_factor: 1.0}\n", "schema"),
        ("schema: fgloc.calib/1\nodometry: [\n", "not valid YAML"),
        ("- 1\n- 2\n", "mapping"),
    ],
)
def test_bad_calib_yaml_is_a_config_error_naming_the_file(tmp_path, text, what):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=what) as err:
        read_calibration(path)
    assert str(path) in str(err.value)


# ------------------------------------------------------------------------ apply
def test_apply_makes_a_new_log_and_leaves_the_input(runs):
    res, _ = runs["default", "calib-1m"]
    sl = _log(res, "calib-1m")
    before = [r.position.copy() for r in sl.odom]
    imu_before = sl.imu[5].angular_velocity.copy()
    cal = Calibration(
        odometry=OdometryCalibration(linear_factor=1.1, angular_factor=0.9),
        imu=ImuCalibration(gyro_bias_rad_s=(0.01, 0.0, 0.0), accel_bias_mps2=(0.0, 0.0, 0.1)),
    )
    out = cal.apply(sl)
    assert out is not sl and out.odom is not sl.odom
    assert all(np.array_equal(r.position, p) for r, p in zip(sl.odom, before))
    assert np.array_equal(sl.imu[5].angular_velocity, imu_before)
    # a straight: the net distance scales by the linear factor; the twist too
    d0 = np.linalg.norm(sl.odom[-1].position[:2] - sl.odom[0].position[:2])
    d1 = np.linalg.norm(out.odom[-1].position[:2] - out.odom[0].position[:2])
    assert abs(d1 / d0 - 1.1) < 1e-3
    i = int(np.argmax([r.linear_velocity[0] for r in sl.odom]))
    assert out.odom[i].linear_velocity[0] == pytest.approx(1.1 * sl.odom[i].linear_velocity[0])
    assert np.allclose(out.imu[5].angular_velocity, imu_before - [0.01, 0, 0])
    assert out.imu[5].linear_acceleration[2] == pytest.approx(sl.imu[5].linear_acceleration[2] - 0.1)


def test_apply_scales_a_turn_by_the_angular_factor(runs):
    res, run = runs["changed", "calib-360"]
    out = run.calibration.apply(_log(res, "calib-360"))
    yaw = np.unwrap([r.planar[2] for r in out.odom])
    assert abs(np.degrees(yaw[-1] - yaw[0]) - 360.0) < 0.5  # the odometry now turns the true angle


@pytest.fixture(scope="module")
def full_calibration(runs):
    return runs["default", "calib-1m"][1].calibration.merged(runs["default", "calib-360"][1].calibration)


@pytest.mark.parametrize("route", ["straight", "curve"])
def test_calibration_reduces_dead_reckoning_drift(route, full_calibration):
    from fgloc.api import localize
    from fgloc.estimators import MethodOptions
    from fgloc.eval import evaluate_trajectory

    res = simulate_records(world="office", route=route, seed=7)
    sl = _log(res, route)
    two_factor = Calibration(
        odometry=full_calibration.odometry.model_copy(update={"straight_yaw_drift_rad_per_m": 0.0})
    )
    scores = {}
    for name, cal in (("raw", None), ("paper", two_factor), ("full", full_calibration)):
        traj = localize(sl, "odom", options=MethodOptions(calibration=cal)).trajectory
        ev = evaluate_trajectory(res.groundtruth, traj, align_start=True).to_dict()
        scores[name] = (ev["mean_heading_error_deg"], ev["ate_m"]["rmse"])
    raw, paper, full = scores["raw"], scores["paper"], scores["full"]
    assert paper[0] < 0.95 * raw[0] and paper[1] < raw[1], scores  # the paper's two factors help
    assert full[0] < 0.2 * raw[0] and full[1] < 0.2 * raw[1], scores  # the yaw drift term removes most of the rest


# ------------------------------------------------------------------------ CLI
@pytest.fixture(scope="module")
def sim_bags(tmp_path_factory):
    root = tmp_path_factory.mktemp("calib-bags")
    return {r: simulate(root / r, world="office", route=r, seed=11) for r in ("calib-1m", "calib-360", "straight")}


def test_cli_calibrate_then_localize_with_calib(tmp_path, sim_bags):
    calib = tmp_path / "calib.yaml"
    r1 = run_cli("calibrate", sim_bags["calib-1m"].bag, "--out", calib)
    assert r1.code == 0, r1.stderr
    assert "ran odom-1m" in r1.stdout and "skipped odom-360" in r1.stdout
    r2 = run_cli("calibrate", sim_bags["calib-360"].bag, "--out", calib, "--odom-360", "--update")
    assert r2.code == 0, r2.stderr
    cal = read_calibration(calib)
    truth = sim_bags["calib-1m"].truth["odometry"]
    assert abs(cal.odometry.linear_factor / truth["linear_factor"] - 1) < 0.01
    assert abs(cal.odometry.angular_factor / truth["angular_factor"] - 1) < 0.01
    straight = sim_bags["straight"]
    raw, fixed = tmp_path / "raw.tum", tmp_path / "fixed.tum"
    assert run_cli("localize", straight.bag, "--method", "odom", "--out", raw).code == 0
    r3 = run_cli("localize", straight.bag, "--method", "odom", "--calib", calib, "--out", fixed)
    assert r3.code == 0, r3.stderr
    from fgloc.eval import evaluate_trajectory
    from fgloc.io.tum import read_tum

    e_raw = evaluate_trajectory(straight.groundtruth, read_tum(raw), align_start=True).to_dict()
    e_fix = evaluate_trajectory(straight.groundtruth, read_tum(fixed), align_start=True).to_dict()
    assert e_fix["mean_heading_error_deg"] < 0.3 * e_raw["mean_heading_error_deg"]


def test_cli_requested_procedure_the_bag_cannot_do(tmp_path, sim_bags):
    out = tmp_path / "calib.yaml"
    result = run_cli("calibrate", sim_bags["calib-360"].bag, "--out", out, "--imu-static")
    assert_one_line_error(result, sim_bags["calib-360"].bag)
    assert not out.exists()


def test_cli_bad_calib_yaml_exit_1_one_line(tmp_path, sim_bags):
    bad = tmp_path / "bad-calib.yaml"
    bad.write_text("schema: fgloc.calib/1\nodometry: {linear_factor: 1.0, wheel: 2}\n")
    result = run_cli("localize", sim_bags["straight"].bag, "--method", "odom", "--calib", bad, "--out", tmp_path / "x.tum")
    assert_one_line_error(result, bad)
    assert not (tmp_path / "x.tum").exists()
