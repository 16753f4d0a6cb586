"""The online odometry scale (graph/odom_scale.py) on fabricated streams: a drive whose wheel
odometry reports distances and turns off by known scales, matched poses = truth + noise."""

from __future__ import annotations

import math

import gtsam
import numpy as np

from fgloc.estimators.graph.config import OdomNoise, OdomScaleConfig
from fgloc.estimators.graph.odom_scale import OdomScale

MATCH_SIGMA_M, MATCH_SIGMA_RAD = 0.005, 0.002


def _T(x: float, y: float, yaw: float) -> np.ndarray:
    T = np.eye(4)
    c, s = math.cos(yaw), math.sin(yaw)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:2, 3] = (x, y)
    return T


def _drive(true_dist_scale: float, true_turn_scale: float, *, seed: int = 0, slip_at: int | None = None,
           cfg: OdomScaleConfig | None = None) -> OdomScale:
    """A 10 Hz drive of straights (0.04 m per step) and in-place-ish turns (0.1 rad per step):
    the odometry reports each true step's distance / true_dist_scale and turn / true_turn_scale;
    every scan matches at the true pose plus white noise of the claimed covariance. `slip_at`:
    from that step on, 10 steps where the wheels report 30 % more distance than driven."""
    rng = np.random.default_rng(seed)
    scale = OdomScale(cfg or OdomScaleConfig(enabled=True, turn_max_dev=0.5), OdomNoise())
    truth = np.zeros(3)
    odom = np.eye(4)
    cov = np.diag([MATCH_SIGMA_M**2, MATCH_SIGMA_M**2, MATCH_SIGMA_RAD**2])
    legs = [("straight", 60), ("turn", 16), ("straight", 40), ("turn", -16)] * 5
    i = 0
    for kind, n in legs:
        for _ in range(abs(n)):
            d, a = (0.04, 0.0) if kind == "straight" else (0.005, math.copysign(0.1, n))
            slip = 1.3 if slip_at is not None and slip_at <= i < slip_at + 10 else 1.0
            mid = truth[2] + 0.5 * a
            truth = truth + np.array([d * math.cos(mid), d * math.sin(mid), a])
            od, oa = slip * d / true_dist_scale, a / true_turn_scale
            step = pose_step(od, oa)
            reported = scale.apply(gtsam.Pose2(*step))  # what the tracker would put in its factor
            assert math.isclose(reported.x(), scale.distance.value * step[0], rel_tol=1e-9)
            odom = odom @ _T(*step)
            match = truth + rng.normal(0.0, [MATCH_SIGMA_M, MATCH_SIGMA_M, MATCH_SIGMA_RAD])
            scale.observe(match, cov, odom)
            i += 1
    return scale


def pose_step(d: float, a: float) -> tuple[float, float, float]:
    return d * math.cos(0.5 * a), d * math.sin(0.5 * a), a


def test_scale_estimate_recovers_a_known_distance_and_turn_scale():
    s = _drive(1.012, 0.87)
    assert s.distance.updates >= 15 and s.turn.updates >= 10
    assert abs(s.distance.value - 1.012) < 0.003  # started at 1.000 (prior), 1.2 % off
    assert abs(s.distance.value - 1.012) < 3 * s.distance.sigma
    assert s.distance.sigma < 0.002
    assert abs(s.turn.value - 0.87) < 0.02
    # the same stream without a scale error stays at 1
    s1 = _drive(1.0, 1.0, seed=1)
    assert abs(s1.distance.value - 1.0) < 0.004 and abs(s1.turn.value - 1.0) < 0.02


def test_scale_estimate_is_not_dragged_by_a_slip_burst():
    clean = _drive(1.012, 0.87, seed=2)
    slipped = _drive(1.012, 0.87, seed=2, slip_at=30)
    assert slipped.distance.rejected >= 1  # the baselines across the burst (30 % long) fail the gate
    assert abs(slipped.distance.value - clean.distance.value) < 0.003


def test_scale_estimate_is_bounded_and_off_when_disabled():
    s = _drive(1.2, 1.0, seed=3, cfg=OdomScaleConfig(enabled=True, gate=1e9))
    assert s.distance.value == 1.05  # 1 + max_dev: a 20 % error is a configuration fault, not wear
    off = _drive(1.012, 0.87, seed=3, cfg=OdomScaleConfig(enabled=False))
    assert off.distance.value == 1.0 and off.turn.value == 1.0 and off.distance.updates == 0
    default = _drive(1.012, 0.87, seed=3, cfg=OdomScaleConfig())  # the default: distance only
    assert default.turn.value == 1.0 and abs(default.distance.value - 1.012) < 0.003


def _ramped_drive(lag_steps: int, cfg: OdomScaleConfig, *, seed: int = 4, stamps: bool = True) -> OdomScale:
    """Straights on which the speed ramps up (0.1 -> 0.4 m/s at 10 Hz) between in-place turns;
    the odometry reports distances / 1.012; each scan is stamped `lag_steps` steps (0.1 s each)
    after the moment it shows, so its match is the truth of that earlier step."""
    rng = np.random.default_rng(seed)
    scale = OdomScale(cfg, OdomNoise())
    truth = [np.zeros(3)]
    odom = np.eye(4)
    cov = np.diag([MATCH_SIGMA_M**2, MATCH_SIGMA_M**2, MATCH_SIGMA_RAD**2])
    legs = [("straight", 40), ("turn", 16)] * 8
    k = 0
    for kind, n in legs:
        for i in range(n):
            d, a = (0.01 + 0.03 * i / (n - 1), 0.0) if kind == "straight" else (0.0, 0.1)
            mid = truth[-1][2] + 0.5 * a
            truth.append(truth[-1] + np.array([d * math.cos(mid), d * math.sin(mid), a]))
            odom = odom @ _T(*pose_step(d / 1.012, a))
            k += 1
            shown = truth[max(k - lag_steps, 0)]
            match = shown + rng.normal(0.0, [MATCH_SIGMA_M, MATCH_SIGMA_M, MATCH_SIGMA_RAD])
            scale.observe(match, cov, odom, k * 100_000_000 if stamps else None)
    return scale


def test_scale_estimate_is_not_biased_by_a_scan_stamp_offset_where_the_speed_ramps():
    """Scans stamped 0.1 s late show the robot v * 0.1 s behind the odometry; on a ramp that lag
    grows along the stretch and, unmodelled, reads as a distance scale several per cent low."""
    cfg = OdomScaleConfig(enabled=True, gate=1e9)
    on_time = _ramped_drive(0, cfg)
    late = _ramped_drive(1, cfg)
    late_no_term = _ramped_drive(1, OdomScaleConfig(enabled=True, gate=1e9, lag_sigma_s=0.0))
    late_no_stamps = _ramped_drive(1, cfg, stamps=False)
    assert on_time.distance.updates >= 8 and late.distance.updates >= 8
    assert abs(on_time.distance.value - 1.012) < 0.004
    assert abs(late.distance.value - 1.012) < 0.004
    assert late_no_term.distance.value < 1.012 - 0.01  # what the speed term removes
    assert late_no_stamps.distance.value == late_no_term.distance.value  # without stamps: the plain line fit
