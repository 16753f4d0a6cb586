"""The mapper's odometry error scale measured from the log (issue 18): the robust scatter of the
odometry's steps against the well-constrained registrations, the scan data's own (the ICP
prior's pull undone), may fall below the generic model down to `floor`."""

from __future__ import annotations

import numpy as np

from fgloc.maps.slam.checks import OdometryGate
from fgloc.maps.slam.matcher import compose

MODEL_XY, MODEL_YAW = (0.02, 0.2), (0.01, 0.2)


def _fused(z: np.ndarray, H: np.ndarray, prior: np.ndarray, prior_sigma: np.ndarray) -> np.ndarray:
    """The optimum of the data (optimum z, information H) fused with a Gaussian prior."""
    P = np.diag(1.0 / prior_sigma**2)
    return np.linalg.solve(H + P, H @ z + P @ prior)


def test_good_wheels_give_a_scale_below_the_model_down_to_the_floor():
    step = np.array([0.1, 0.0, 0.05])
    rng = np.random.default_rng(1)
    sharp = np.diag([1e8, 1e8, 1e9])  # registrations far sharper than the odometry
    gate = OdometryGate(MODEL_XY, MODEL_YAW, chi2=16.27, floor=0.05)
    model = gate.model_sigmas(step)
    pred = np.array([1.0, 2.0, 0.3])
    for _ in range(200):  # the odometry errs 0.25x its model in x, y and yaw
        gate.observe(pred, pred + rng.normal(0.0, 0.25 * model), sharp, step)
    s_xy, s_yaw = gate.scale()
    # measured: 0.28 / 0.23 (xy: 1.23x a Gaussian's sigma by construction, the safe side)
    assert 0.2 < s_xy < 0.35 and 0.2 < s_yaw < 0.3, (s_xy, s_yaw)
    # the ICP prior and the step check follow the scale
    assert np.allclose(gate.sigmas(step), model * np.array([s_xy, s_xy, s_yaw]))
    # the model stays the lower bound with the default floor (the previous behaviour) ...
    old = OdometryGate(MODEL_XY, MODEL_YAW, chi2=16.27)
    for _ in range(200):
        old.observe(pred, pred + rng.normal(0.0, 0.25 * model), sharp, step)
    assert old.scale() == (1.0, 1.0)
    # ... and perfect wheels stop at the floor
    exact = OdometryGate(MODEL_XY, MODEL_YAW, chi2=16.27, floor=0.05)
    for _ in range(50):
        exact.observe(pred, pred.copy(), sharp, step)
    assert exact.scale() == (0.05, 0.05)


def test_the_prior_pull_is_undone_before_the_scatter_is_measured():
    """Registrations fused with a tight odometry prior are pulled toward it: measured on the
    fused poses the scatter would shrink with the prior (and the prior with it, step after
    step); undone, the scale is the odometry's own error."""
    step = np.array([0.1, 0.0, 0.0])
    gate = OdometryGate(MODEL_XY, MODEL_YAW, chi2=16.27, floor=0.01)
    naive = OdometryGate(MODEL_XY, MODEL_YAW, chi2=16.27, floor=0.01)
    model = gate.model_sigmas(step)
    H = np.diag(1.0 / (0.5 * model) ** 2)  # data as precise as half the model
    prior_sigma = 0.3 * model  # a prior already tightened to 0.3x the model
    rng = np.random.default_rng(2)
    pred = np.array([0.0, 0.0, 0.0])
    for _ in range(300):
        truth = compose(pred, rng.normal(0.0, 0.3 * model))  # the odometry errs 0.3x its model
        fused = _fused(truth, H, pred, prior_sigma)  # the data's optimum at the truth
        gate.observe(pred, fused, H, step, prior=pred, prior_sigma=prior_sigma)
        naive.observe(pred, fused, H, step)
    # measured: 0.37 / 0.29 undone (the xy estimate is 1.23x a Gaussian's sigma by construction,
    # the safe side: 0.3 x 1.23), 0.097 / 0.077 on the fused poses
    s_xy, s_yaw = gate.scale()
    assert 0.3 < s_xy < 0.45 and 0.24 < s_yaw < 0.36, gate.scale()
    assert all(s < 0.15 for s in naive.scale()), naive.scale()


def test_weak_registrations_say_nothing_about_the_odometry():
    """A corridor match (no information along it) never feeds the translation scale."""
    step = np.array([0.1, 0.0, 0.0])
    gate = OdometryGate(MODEL_XY, MODEL_YAW, chi2=16.27, floor=0.05)
    corridor = np.diag([0.0, 1e8, 1e9])
    pred = np.zeros(3)
    for _ in range(100):
        gate.observe(pred, pred + np.array([0.5, 0.0, 0.0]), corridor, step)
    assert gate.scale()[0] == 1.0  # no evidence: the model
    assert gate.scale()[1] == 0.05  # the yaw is pinned down, and the odometry's is exact


def test_a_systematic_yaw_error_per_metre_is_measured_and_corrected():
    """Wheels of slightly different size turn the odometry by a fixed angle per metre: its
    scatter hides it (a tight prior would then let it add up step after step in the submap the
    front end matches against); measured as a bias and corrected, the scatter left is the noise."""
    step = np.array([0.06, 0.0, 0.0])
    bias_per_m = np.radians(3.0)
    sharp = np.diag([1e8, 1e8, 1e9])
    rng = np.random.default_rng(4)
    gate = OdometryGate(MODEL_XY, MODEL_YAW, chi2=16.27, floor=0.05, learn_bias=True)
    plain = OdometryGate(MODEL_XY, MODEL_YAW, chi2=16.27, floor=0.05)
    noise = np.radians(0.05)
    pred = np.zeros(3)
    for _ in range(200):
        # the truth turns less than the odometry says by bias_per_m per metre (plus noise)
        true_step = step + np.array([0.0, 0.0, -bias_per_m * 0.06 + rng.normal(0.0, noise)])
        for g in (gate, plain):
            corrected = g.correct(step)
            g.observe(compose(pred, corrected), compose(pred, true_step), sharp, step)
    b_x, b_yaw = gate.bias()
    # measured: -3.00 deg/m, along 0.0
    assert abs(np.degrees(b_yaw) + 3.0) < 0.2 and abs(b_x) < 0.01, (b_x, np.degrees(b_yaw))
    assert abs(gate.correct(step)[2] - (-bias_per_m * 0.06)) < np.radians(0.02)
    model_yaw = gate.model_sigmas(step)[2]
    # measured: 0.089 around the bias; without it the scatter holds the bias, 0.47
    assert gate.scale()[1] < 0.1 < 0.2 < plain.scale()[1], (gate.scale(), plain.scale(), model_yaw)
    assert plain.bias() == (0.0, 0.0) and np.array_equal(plain.correct(step), step)
