"""The mapper's consistency checks (issue 18): a registration that disagrees with the odometry
and that the scan does not support falls back to the odometry's step; a loop closure the pose
graph cannot absorb is rejected; on a thinned real log the mapper is not worse than odometry."""

from __future__ import annotations

import numpy as np

from conftest import data_file
from fgloc.io import read_log
from fgloc.io.relations import read_relations
from fgloc.maps import build as build_module
from fgloc.maps.build import MappingConfig, build_map
from fgloc.maps.slam.checks import OdometryGate, information_covariance, loop_innovation_chi2
from fgloc.maps.slam.matcher import IcpResult, compose, relative
from fgloc.eval.relations import anchor_relations
from fgloc.maps.thin import odometry_trajectory, thin_scans
from fgloc.types import OdomRecord, ScanRecord, SensorLog, planar_from_matrix

MIT = ("freiburg-mit-csail", "mit-csail.sort.bag")


def _segments_corridor() -> np.ndarray:
    """A 40 m corridor (walls at y = +-1) with a 0.4 m deep door recess every 2 m on the left."""
    segs = [[-2, -1, 40, -1], [-2, -1, -2, 1], [40, -1, 40, 1]]
    x = -2.0
    while x < 40:
        segs += [[x, 1, x + 1.6, 1], [x + 1.6, 1, x + 1.6, 1.4], [x + 1.6, 1.4, x + 2.0, 1.4], [x + 2.0, 1.4, x + 2.0, 1]]
        x += 2.0
    return np.array(segs, float)


def _ray_cast(pose: np.ndarray, angles: np.ndarray, segs: np.ndarray, max_range: float) -> np.ndarray:
    d = np.stack([np.cos(pose[2] + angles), np.sin(pose[2] + angles)], 1)  # b x 2
    p, q = segs[:, :2], segs[:, 2:] - segs[:, :2]  # s x 2
    o = pose[:2]
    den = d[:, None, 0] * q[None, :, 1] - d[:, None, 1] * q[None, :, 0]  # b x s
    w = p[None] - o
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (w[..., 0] * q[None, :, 1] - w[..., 1] * q[None, :, 0]) / den
        u = (w[..., 0] * d[:, None, 1] - w[..., 1] * d[:, None, 0]) / den
    t = np.where((np.abs(den) > 1e-12) & (t > 0) & (u >= 0) & (u <= 1), t, np.inf)
    r = t.min(axis=1)
    return np.where(r <= max_range, r, np.inf).astype(np.float32)


def _corridor_log(n: int = 40, step_m: float = 0.7) -> tuple[SensorLog, np.ndarray]:
    """Sparse scans (181 beams over 180 deg, one per `step_m`) along the corridor, exact odometry."""
    segs = _segments_corridor()
    angles = np.radians(np.linspace(-90, 90, 181))
    truth = np.array([[i * step_m, 0.0, 0.0] for i in range(n)])
    rng = np.random.default_rng(0)
    odom, scans = [], []
    for i, pose in enumerate(truth):
        stamp = 1_000_000_000 + i * 700_000_000
        q = np.array([0.0, 0.0, np.sin(pose[2] / 2), np.cos(pose[2] / 2)])
        odom.append(OdomRecord(stamp, np.array([pose[0], pose[1], 0.0]), q, np.zeros(3), np.zeros(3), np.eye(6), np.eye(6)))
        r = _ray_cast(pose, angles, segs, 8.0) + rng.normal(0, 0.005, len(angles)).astype(np.float32)
        scans.append(ScanRecord(stamp, float(angles[0]), float(angles[1] - angles[0]), 0.1, 8.0, r, frame_id="base_link"))
    return SensorLog(source="corridor", odom=odom, scans=scans), truth


def _max_error(result, truth) -> float:
    est = planar_from_matrix(result.trajectory.poses)
    return float(np.hypot(*(est[:, :2] - truth[:, :2]).T).max())


def test_a_wrong_registration_in_a_corridor_keeps_the_odometry_step(monkeypatch):
    """One front-end registration lands one door period (2 m) ahead, as a matcher that slides
    along repeated structure does, and claims to be sharp. With the check the mapper keeps the
    odometry's step there and ends as it does without the wrong registration; without the
    check the error is the full slide (so the test can fail)."""
    log, truth = _corridor_log()
    clean = build_map(log)
    real = build_module.icp_point_to_line
    calls = {"n": 0}

    def sliding(submap, pts, initial, **kw):
        res = real(submap, pts, initial, **kw)
        if kw.get("prior") is not None:  # a front-end registration
            calls["n"] += 1
            if calls["n"] == 15:
                calls["pred"] = np.array(initial, float)  # the odometry's prediction for this scan
                return IcpResult(compose(res.pose, np.array([2.0, 0.0, 0.0])), res.inlier_ratio, res.rms_m,
                                 res.information + np.diag([1e4, 0.0, 0.0]), res.iterations)
        return res

    monkeypatch.setattr(build_module, "icp_point_to_line", sliding)
    checked = build_map(log)
    assert checked.summary["steps_odometry_inconsistent"] == 1, checked.summary
    assert clean.summary["steps_odometry_inconsistent"] == 0, clean.summary
    front = planar_from_matrix(checked.frontend.poses)
    assert np.abs(front - calls["pred"]).sum(axis=1).min() < 1e-9  # that scan's front-end pose is the odometry's
    # measured: 0.14 m, without the wrong registration 0.11 m (exact odometry: the matcher's own drift
    # along the corridor), without the check 2 m
    assert _max_error(checked, truth) < _max_error(clean, truth) + 0.05
    calls["n"] = 0
    unchecked = build_map(log, MappingConfig(step_gate_chi2=0.0, unique_window_m=0.0))
    assert _max_error(unchecked, truth) > 1.5
    # the uncalibrated uniqueness check alone (no gate) with shaped keyframe factors (with the
    # diagonal ones of the default the slide stays, measured 1.71 m: the gate is what catches it):
    # the corridor's profile is flat around the slid pose,
    # so most of the slide goes back to the odometry (measured 0.30 m)
    calls["n"] = 0
    profiled = build_map(log, MappingConfig(step_gate_chi2=0.0, unique_calibrated=False, scan_factor="shaped"))
    assert _max_error(profiled, truth) < 0.5
    # Calibrated against the cost's curvature (`unique_calibrated`) it does not catch this slide:
    # one door period on, the scan sits in a real basin as sharp as its cost's curvature (the
    # profile over +-0.5 m cannot see a repetition 2 m away); that is the gate's to catch.
    calls["n"] = 0
    calibrated = build_map(log, MappingConfig(step_gate_chi2=0.0, unique_calibrated=True))
    assert _max_error(calibrated, truth) > 1.5  # measured 2.05 m


def test_the_gate_lets_a_match_refuting_the_odometry_through_and_learns_its_scale():
    gate = OdometryGate((0.02, 0.2), (0.01, 0.2), chi2=16.27)
    H = np.diag([1e6, 1e6, 1e7])  # a sharp match
    pred, step = np.array([1.0, 2.0, 0.3]), np.array([0.7, 0.0, 0.0])
    ok, d2 = gate.check(pred, compose(pred, np.array([0.05, 0.0, 0.0])), H, step)
    assert ok and d2 < 1.0  # 0.05 m against sigma 0.16 m
    ok, d2 = gate.check(pred, compose(pred, np.array([0.0, 0.8, 0.0])), H, step)
    assert not ok and d2 > 16.27
    # a match that knows nothing along its body x (a corridor) is never refused for it
    Hc = np.diag([0.0, 1e6, 1e7])
    c, s = np.cos(pred[2]), np.sin(pred[2])
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    ok, _ = gate.check(pred, compose(pred, np.array([1.5, 0.0, 0.0])), R @ Hc @ R.T, step)
    assert ok
    # odometry whose yaw errs 5x its model: the scale follows, and a 3-sigma yaw step passes
    g2 = OdometryGate((0.02, 0.2), (0.01, 0.2), chi2=16.27, min_history=20)
    rng = np.random.default_rng(3)
    for _ in range(60):
        g2.observe(pred, compose(pred, np.array([0.0, 0.0, rng.normal(0, 0.05)])), H, step)
    assert 3.0 < g2.scale()[1] < 7.0
    assert g2.check(pred, compose(pred, np.array([0.0, 0.0, 0.15])), H, step)[0]
    assert np.sqrt(information_covariance(np.diag([0.0, 4.0, 1.0]))[0, 0]) >= 1e3


def test_a_false_loop_closure_is_rejected_by_the_graph():
    """A square drive of 4 x 10 m with odometry drifting 2 % per metre: the true loop back to
    the start is within what the graph allows, a loop 3 m off (a look-alike room) is not."""
    from gtsam.symbol_shorthand import X

    from fgloc.maps.slam.graph import KeyframeGraph, robust_noise

    g = KeyframeGraph()
    truth = [np.zeros(3)]
    for side in range(4):
        for _ in range(20):
            truth.append(compose(truth[-1], np.array([0.5, 0.0, 0.0])))
        truth[-1] = compose(truth[-1], np.array([0.0, 0.0, np.pi / 2]))
    rng = np.random.default_rng(5)
    est = [truth[0]]
    g.add_keyframe(truth[0])
    for i in range(1, len(truth)):
        step = relative(truth[i - 1], truth[i])
        meas = step + np.array([0.01, rng.normal(0, 0.005), rng.normal(0, 0.003)])
        est.append(compose(est[-1], meas))
        g.add_keyframe(est[-1])
        g.add_between(i - 1, i, meas, robust_noise(np.array([0.01, 0.01, 0.005])))
    g.update(full=True)
    k = len(truth) - 1
    info = np.diag(1.0 / np.array([0.05, 0.05, 0.01]) ** 2)
    true_loop = relative(truth[0], truth[k])
    false_loop = compose(true_loop, np.array([3.0, 0.0, 0.0]))
    chi_true = loop_innovation_chi2(g.isam, X(0), X(k), g.estimates[0], g.estimates[k], true_loop, info)
    chi_false = loop_innovation_chi2(g.isam, X(0), X(k), g.estimates[0], g.estimates[k], false_loop, info)
    gate = MappingConfig().loop_gate_chi2
    # measured: 1.6 for the true loop, 183 for the false one (gate 16.27)
    assert chi_true < gate < chi_false, (chi_true, gate, chi_false)


def test_thinned_real_log_mapper_not_worse_than_odometry_locally():
    """mit-csail thinned to one scan per 0.7 s (preferring the relations' stamps), its first
    150 kept scans: local relations (<= 10 s) of the mapper against the raw odometry's."""
    log = read_log(data_file(*MIT), require=("odom", "scan"))
    rel = read_relations(data_file("freiburg-mit-csail", "mit-csail.relations"))
    thin = thin_scans(log, period_s=0.7, prefer_ns=np.concatenate([rel.t1_ns, rel.t2_ns]))
    thin.scans = thin.scans[:150]
    gaps = np.diff([s.stamp_ns for s in thin.scans]) / 1e9
    assert gaps.min() >= 0.7 and gaps.max() < 1.4
    result = build_map(thin)
    anchored = anchor_relations(rel, result.trajectory.stamps_ns)
    local = np.abs(anchored.t2_ns - anchored.t1_ns) <= 10e9
    from fgloc.eval import evaluate_relations

    ev = evaluate_relations(anchored, result.trajectory)
    eo = evaluate_relations(anchored, odometry_trajectory(thin, result.trajectory.stamps_ns))
    sel = local[ev.matched_index]
    assert sel.sum() > 80
    mapper, odom = ev.translation_error_m[sel].mean(), eo.translation_error_m[sel].mean()
    # measured: mapper 0.031 m, odometry 0.052 m over 133 local relations
    assert mapper <= odom, (mapper, odom)
