"""The odometry's random-walk noise measured over 1-10 s windows of clean keyframes
(fgloc.maps.slam.odom_noise): fabricated drives with known errors."""

import numpy as np

from fgloc.maps.slam.matcher import compose
from fgloc.maps.slam.odom_noise import WindowedOdometryNoise


def _drive(n: int, step_m: float, turn_rad: float, rng, q_xy: float = 0.0, q_yaw: float = 0.0, yaw_bias_per_m: float = 0.0):
    """Keyframes every `step_m` (0.6 s apart): the true poses (the front end) and an odometry
    whose every step errs by a random walk of q per sqrt-metre plus a yaw bias per metre."""
    truth, odom = [np.zeros(3)], [np.zeros(3)]
    for k in range(n):
        turn = turn_rad if (k // 20) % 2 else 0.0
        d = np.array([step_m, 0.0, turn])
        noise = np.array([rng.normal(0, q_xy * np.sqrt(step_m)), rng.normal(0, q_xy * np.sqrt(step_m)),
                          rng.normal(0, q_yaw * np.sqrt(step_m)) + yaw_bias_per_m * step_m])
        truth.append(compose(truth[-1], d))
        odom.append(compose(odom[-1], d + noise))
    return np.array(truth), np.array(odom)


def _feed(est: WindowedOdometryNoise, truth, odom, clean=lambda k: True, dt_s: float = 0.6) -> None:
    for k in range(len(truth)):
        est.observe(k * dt_s, odom[k], truth[k], clean(k))


def test_a_random_walk_in_translation_is_measured_per_sqrt_metre():
    rng = np.random.default_rng(3)
    truth, odom = _drive(600, 0.3, 0.0, rng, q_xy=0.01)
    est = WindowedOdometryNoise()
    _feed(est, truth, odom)
    q_xy, q_ym, _ = est.rates()
    assert 0.0075 < q_xy < 0.0125, q_xy  # the drive's 0.01 m per sqrt-metre
    assert q_ym < 1e-6  # no yaw error: none measured
    sig = est.sigmas(np.array([0.3, 0.0, 0.0]))
    assert abs(sig[0] - np.hypot(q_xy * np.sqrt(0.3), 0.002)) < 1e-9  # chained over a window: its scatter


def test_a_yaw_bias_per_metre_counts_as_noise():
    """A systematic yaw error (the same sign every step) is no scatter around its mean, but it
    adds up over the window: it must come out as noise, not vanish."""
    rng = np.random.default_rng(4)
    truth, odom = _drive(600, 0.3, 0.0, rng, yaw_bias_per_m=np.radians(3.0))
    est = WindowedOdometryNoise()
    _feed(est, truth, odom)
    _, q_ym, _ = est.rates()
    # 3 deg per metre over windows of 0.6-5 m is 0.04-0.12 rad per sqrt-metre
    assert 0.04 < q_ym < 0.15, q_ym
    assert est.sigmas(np.array([0.3, 0.0, 0.0]))[2] > np.radians(3.0) * 0.3 * 0.5


def test_a_turning_random_walk_is_measured_per_sqrt_radian():
    rng = np.random.default_rng(5)
    truth, odom = [np.zeros(3)], [np.zeros(3)]
    for k in range(800):
        turn = 0.1 if (k // 20) % 2 else 0.0
        d = np.array([0.3, 0.0, turn])
        e = np.array([0.0, 0.0, rng.normal(0, 0.02 * np.sqrt(turn))])
        truth.append(compose(truth[-1], d))
        odom.append(compose(odom[-1], d + e))
    est = WindowedOdometryNoise()
    _feed(est, np.array(truth), np.array(odom))
    q_xy, q_ym, q_yr = est.rates()
    assert q_ym < 0.003  # straight stretches: no yaw error
    assert 0.012 < q_yr < 0.03, q_yr


def test_windows_never_span_a_step_that_was_not_a_clean_registration():
    rng = np.random.default_rng(6)
    truth, odom = _drive(300, 0.3, 0.0, rng, q_xy=0.01)
    est = WindowedOdometryNoise()
    _feed(est, truth, odom, clean=lambda k: k % 2 == 0)  # every second keyframe's step was not clean
    assert est.n_windows == 0 and est.rates() is None and est.sigmas(np.array([0.3, 0, 0])) is None
    # a wild error on the unclean steps never enters the estimate
    truth, odom = _drive(600, 0.3, 0.0, rng, q_xy=0.01)
    odom = odom.copy()
    odom[300:, 0] += 1.0  # the odometry jumps by a metre at keyframe 300
    est = WindowedOdometryNoise()
    _feed(est, truth, odom, clean=lambda k: k != 300)
    assert est.rates()[0] < 0.0125


def test_on_good_wheels_the_measured_noise_refuses_a_registration_the_model_lets_pull_a_short_step():
    """A 0.1 m step on wheels that err 0.01 m per sqrt-metre; the registration (1.7 cm standard
    deviation, as a scan in a sparse stretch claims) puts it 0.15 m off. Under the generic model
    (0.02 m + 20 % of the step) that is within 99.9 %, under the measured noise it is not."""
    from fgloc.maps.config import MappingConfig
    from fgloc.maps.build import _gate_sigmas
    from fgloc.maps.slam.checks import OdometryGate

    rng = np.random.default_rng(7)
    truth, odom = _drive(400, 0.3, 0.0, rng, q_xy=0.01, q_yaw=0.002)
    est = WindowedOdometryNoise()
    _feed(est, truth, odom)
    cfg = MappingConfig(odom_noise="gate")
    gate = OdometryGate(cfg.odom_prior_xy, cfg.odom_prior_yaw, chi2=cfg.step_gate_chi2)
    step = np.array([0.1, 0.0, 0.0])
    pred = np.array([2.0, 1.0, 0.3])
    H = np.diag([1 / 0.017**2, 1 / 0.017**2, 1 / 0.003**2])
    off = compose(pred, np.array([0.15, 0.0, 0.0]))
    ok_model, d2_model = gate.check(pred, off, H, step)
    ok_measured, d2_measured = gate.check(pred, off, H, step, _gate_sigmas(cfg, est, step))
    assert ok_model and d2_model < 16.27
    assert not ok_measured and d2_measured > 3 * 16.27
    # a registration 1 cm off is consistent with both
    near = compose(pred, np.array([0.01, 0.0, 0.0]))
    assert gate.check(pred, near, H, step, _gate_sigmas(cfg, est, step))[0]
    assert _gate_sigmas(MappingConfig(), est, step) is None  # the default keeps the model
