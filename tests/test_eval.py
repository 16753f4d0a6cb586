"""Evaluation: association, per-estimate errors, ATE/RPE against evo, success rates, Grubbs,
the Freiburg relations metric (fabricated and the SOURCE.md reproduction on intel)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fgloc.errors import DataError, TrajectoryError
from fgloc.eval import evaluate_relations, evaluate_trajectory
from fgloc.eval.grubbs import grubbs_critical, grubbs_outliers
from fgloc.eval.metrics import success_rates
from fgloc.eval.table import format_table
from fgloc.io.relations import Relations, read_relations
from fgloc.io.tum import format_stamp, read_tum, write_tum
from fgloc.types import Trajectory, matrix_from_planar

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
S = 1_000_000_000


def line_groundtruth(n: int = 11, dt_ns: int = S) -> Trajectory:
    """x = t (m, s), y = 0, yaw = 0.1 t."""
    t = np.arange(n, dtype=np.int64) * dt_ns + 100 * S
    s = (t - t[0]) / S
    return Trajectory.from_planar(t, np.column_stack([s, np.zeros(n), 0.1 * s]))


def curvy(n: int, seed: int, dt_ns: int = 100_000_000) -> Trajectory:
    t = 1_700_000_000 * S + np.arange(n, dtype=np.int64) * dt_ns
    s = np.arange(n) * 0.1
    return Trajectory.from_planar(t, np.column_stack([2 * np.cos(0.3 * s) + 0.2 * s, 3 * np.sin(0.2 * s), 0.3 * s + 0.5 * np.sin(s)]))


def noisy(traj: Trajectory, seed: int, sigma=(0.05, 0.05, 0.02), shift_ns: int = 0) -> Trajectory:
    rng = np.random.default_rng(seed)
    return Trajectory.from_planar(traj.stamps_ns + shift_ns, traj.planar + rng.normal(0, sigma, (len(traj), 3)))


# ---- per-estimate errors and association -------------------------------------------------

def test_hand_computed_errors_at_interpolated_stamps():
    gt = line_groundtruth()
    t = gt.stamps_ns[0] + np.array([500_000_000, 2 * S, 7_250_000_000])  # 0.5 s, 2 s, 7.25 s
    s = (t - gt.stamps_ns[0]) / S
    # estimate: 0.024 m left and 0.032 m ahead of the interpolated truth, yaw off by +3 / -4 / +1 deg
    yaw_off = np.radians([3.0, -4.0, 1.0])
    est = Trajectory.from_planar(t, np.column_stack([s + 0.032, np.full(3, 0.024), 0.1 * s + yaw_off]))
    ev = evaluate_trajectory(gt, est)
    np.testing.assert_allclose(ev.position_error_m, [0.04, 0.04, 0.04], atol=1e-12)
    np.testing.assert_allclose(ev.heading_error_deg, [3.0, -4.0, 1.0], atol=1e-9)
    np.testing.assert_allclose(ev.distance_m, [0.0, 1.5, 6.75], atol=1e-12)
    assert ev.ate.rmse == pytest.approx(0.04)
    assert ev.heading.mean == pytest.approx(8.0 / 3.0)
    assert ev.success["paper"].position == 1.0 and ev.success["strict"].position == 1.0
    assert ev.success["paper"].heading == 1.0
    assert ev.success["strict"].heading == pytest.approx(1 / 3)
    assert ev.success["strict"].both == pytest.approx(1 / 3)


def test_outside_span_and_gaps_are_not_scored_but_counted():
    gt = line_groundtruth()
    keep = np.array([0, 1, 2, 3, 7, 8, 9, 10])  # 4 s gap between 3 s and 7 s
    gt = gt.subset(keep)
    t = gt.stamps_ns[0] + np.array([-S, 1_500_000_000, 5 * S, 7 * S, 12 * S], dtype=np.int64)
    est = Trajectory.from_planar(t, np.zeros((5, 3)))
    ev = evaluate_trajectory(gt, est, max_gap_s=2.0)
    assert (ev.scored, ev.outside_span, ev.in_gap) == (2, 2, 1)
    np.testing.assert_array_equal(ev.stamps_ns, t[[1, 3]])
    np.testing.assert_allclose(ev.position_error_m, [1.5, 7.0])
    assert evaluate_trajectory(gt, est, max_gap_s=None).scored == 3
    with pytest.raises(DataError):
        evaluate_trajectory(gt, Trajectory.from_planar(t[[0, 4]], np.zeros((2, 3))))


def test_align_start_removes_a_rigid_offset():
    gt = curvy(80, 1)
    offset = matrix_from_planar(5.0, -2.0, 1.2)
    est = Trajectory(gt.stamps_ns, offset @ gt.poses)
    assert evaluate_trajectory(gt, est).ate.mean > 1.0
    ev = evaluate_trajectory(gt, est, align_start=True)
    assert ev.ate.max < 1e-9 and ev.heading.max < 1e-9


def test_success_rates_on_constructed_errors():
    d = np.array([0.01, 0.04, 0.05, 0.06, 0.10, 0.11, 0.3, 0.02])
    h = np.array([0.5, -2.5, 1.9, -4.0, 5.0, 0.1, 6.0, -1.0])
    paper = success_rates(d, h, 0.10, 5.0)
    strict = success_rates(d, h, 0.05, 2.0)
    assert (paper.position, paper.heading, paper.both) == (6 / 8, 7 / 8, 6 / 8)
    assert (strict.position, strict.heading, strict.both) == (4 / 8, 4 / 8, 3 / 8)


# ---- Grubbs ------------------------------------------------------------------------------

def test_grubbs_critical_matches_tables():
    # NIST / Grubbs (1969) two-sided 5 % critical values
    assert grubbs_critical(10) == pytest.approx(2.290, abs=1e-3)
    assert grubbs_critical(20) == pytest.approx(2.709, abs=1e-3)


def test_grubbs_flags_known_outliers_iteratively():
    rng = np.random.default_rng(3)
    x = rng.normal(1.0, 0.1, 60)
    x[[5, 40]] = [3.0, 2.2]  # both far out; 2.2 only stands out once 3.0 is removed
    mask = grubbs_outliers(x)
    assert set(np.flatnonzero(mask)) == {5, 40}
    assert not grubbs_outliers(rng.normal(0, 1, 30)).any()


def test_grubbs_screening_beside_raw_numbers():
    gt = line_groundtruth(41, S // 4)
    est_xy = gt.planar.copy()
    est_xy[:, 1] += 0.02 + 0.001 * np.sin(np.arange(41))
    est_xy[20, 1] += 1.0  # one position outlier
    ev = evaluate_trajectory(gt, Trajectory.from_planar(gt.stamps_ns, est_xy))
    assert ev.grubbs.position_flagged == 1 and ev.position_outlier[20]
    assert ev.success["paper"].position == pytest.approx(40 / 41)
    assert ev.grubbs.success["paper"].position == 1.0
    assert ev.ate.mean > 0.04 and ev.grubbs.mean_position_error_m < 0.022
    d = ev.to_dict()
    assert d["grubbs"]["position_flagged"] == 1 and d["mean_position_error_m"] == ev.ate.mean
    assert "after Grubbs" in format_table(ev)


# ---- evo agreement -----------------------------------------------------------------------

def _evo(gt_path, est_path, *, sync_method, align_origin=False, delta=1, unit="frames"):
    from evo.core import metrics, sync
    from evo.tools import file_interface

    ref = file_interface.read_tum_trajectory_file(str(gt_path))
    est = file_interface.read_tum_trajectory_file(str(est_path))
    ref, est = sync.associate_trajectories(ref, est, max_diff=0.01, sync_method=sync_method)
    if align_origin:
        est.align_origin(ref)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    unit_enum = metrics.Unit.frames if unit == "frames" else metrics.Unit.meters
    rpe = metrics.RPE(metrics.PoseRelation.translation_part, delta=delta, delta_unit=unit_enum, all_pairs=False)
    rpe.process_data((ref, est))
    rpe_rot = metrics.RPE(metrics.PoseRelation.rotation_angle_deg, delta=delta, delta_unit=unit_enum, all_pairs=False)
    rpe_rot.process_data((ref, est))
    return ape.get_all_statistics(), rpe.get_all_statistics(), rpe_rot.get_all_statistics()


@pytest.mark.parametrize("align", [False, True])
def test_ate_rpe_agree_with_evo_same_stamps(tmp_path, align):
    from evo.core import sync

    gt = curvy(300, 0)
    est = noisy(gt, 1)
    write_tum(gt, tmp_path / "gt.tum")
    write_tum(est, tmp_path / "est.tum")
    gt_r, est_r = read_tum(tmp_path / "gt.tum"), read_tum(tmp_path / "est.tum")
    for delta, unit in ((1, "frames"), (5, "frames"), (1.0, "m")):
        ev = evaluate_trajectory(gt_r, est_r, align_start=align, rpe_deltas=[(delta, unit)])
        ape, rpe_t, rpe_r = _evo(tmp_path / "gt.tum", tmp_path / "est.tum", sync_method=sync.SyncMethod.nearest_time,
                                 align_origin=align, delta=delta, unit=unit)
        for key in ("rmse", "mean", "median", "std", "max"):
            assert getattr(ev.ate, key) == pytest.approx(ape[key], abs=1e-6)
            assert getattr(ev.rpe[0].translation_m, key) == pytest.approx(rpe_t[key], abs=1e-6)
            assert getattr(ev.rpe[0].rotation_deg, key) == pytest.approx(rpe_r[key], abs=1e-6)


def test_ate_rpe_agree_with_evo_interpolation_on_offset_stamps(tmp_path):
    """Estimates 3 ms off the ground-truth stamps: fgloc interpolates the ground truth at the
    estimate's stamp, as evo's SyncMethod.interpolation does (evo's default nearest_time snaps
    to the nearest ground-truth pose instead, and differs)."""
    from evo.core import sync

    gt = curvy(300, 0)
    est = noisy(gt, 2, shift_ns=3_000_000).subset(np.arange(0, 299))
    write_tum(gt, tmp_path / "gt.tum")
    write_tum(est, tmp_path / "est.tum")
    ev = evaluate_trajectory(read_tum(tmp_path / "gt.tum"), read_tum(tmp_path / "est.tum"))
    ape, rpe_t, _ = _evo(tmp_path / "gt.tum", tmp_path / "est.tum", sync_method=sync.SyncMethod.interpolation)
    assert ev.scored == 299
    assert ev.ate.rmse == pytest.approx(ape["rmse"], abs=1e-6)
    assert ev.ate.max == pytest.approx(ape["max"], abs=1e-6)
    assert ev.rpe[0].translation_m.rmse == pytest.approx(rpe_t["rmse"], abs=1e-6)


# ---- relations ---------------------------------------------------------------------------

def test_read_relations_and_malformed_line(tmp_path):
    path = tmp_path / "a.relations"
    path.write_text("10.5 11.25 1.0 2.0 0 0 0 0.5\n# comment\n\n11.25 12.000000001 0.5 0 0 0 0 -0.1\n")
    rel = read_relations(path)
    assert list(rel.t1_ns) == [10_500_000_000, 11_250_000_000] and rel.t2_ns[1] == 12_000_000_001
    np.testing.assert_allclose(rel.poses[0], matrix_from_planar(1.0, 2.0, 0.5), atol=1e-12)
    path.write_text("10.5 11.25 1.0 2.0 0 0 0 0.5\n10.5 11.25 1.0 2.0 0 0 0\n")
    with pytest.raises(TrajectoryError, match="line 2"):
        read_relations(path)
    path.write_text("10.5 x 1.0 2.0 0 0 0 0.5\n")
    with pytest.raises(TrajectoryError, match="line 1"):
        read_relations(path)


def test_relations_error_fabricated():
    # estimate at 1 s: (0, 0, 0); at 2 s: (1, 0, 90 deg); at 3 s: (1, 1, 90 deg)
    est = Trajectory.from_planar(np.array([1, 2, 3]) * S, [[0, 0, 0], [1, 0, np.pi / 2], [1, 1, np.pi / 2]])
    t1 = np.array([1, 2, 1, 1]) * S + np.array([0, 20_000_000, 0, 0])  # 20 ms off: still matched
    t2 = np.array([2, 3, 3, 9]) * S  # the last has no estimate within 50 ms
    rel_gt = matrix_from_planar([1.0, 1.3, 1.0, 0.0], [0.0, 0.0, 0.8, 0.0], np.radians([80.0, 0.0, 90.0, 0.0]))
    ev = evaluate_relations(Relations(t1, t2, rel_gt), est)
    assert (ev.matched, ev.total) == (3, 4)
    # rel_est: (1, 0, 90 deg), (1, 0, 0), (1, 1, 90 deg) -> translation errors 0, 0.3, 0.2
    np.testing.assert_allclose(ev.translation_error_m, [0.0, 0.3, 0.2], atol=1e-12)
    np.testing.assert_allclose(np.degrees(ev.rotation_error_rad), [10.0, 0.0, 0.0], atol=1e-9)
    d = ev.to_dict()
    assert d["translation_m"]["mean"] == pytest.approx(0.5 / 3)
    assert d["translation_m"]["std"] == pytest.approx(np.std([0.0, 0.3, 0.2]))
    assert d["rotation_deg"]["mean"] == pytest.approx(10.0 / 3)
    assert "matched 3 of 4" in format_table(ev)


def _bag_odometry(bag: Path) -> Trajectory:
    """The /odom poses of a ROS1 bag, read with rosbags directly (as the SOURCE.md check did)."""
    from rosbags.highlevel import AnyReader

    stamps, poses = [], []
    with AnyReader([bag]) as reader:
        connections = [c for c in reader.connections if c.topic == "/odom"]
        for conn, _, raw in reader.messages(connections=connections):
            msg = reader.deserialize(raw, conn.msgtype)
            p, q = msg.pose.pose.position, msg.pose.pose.orientation
            stamps.append(msg.header.stamp.sec * S + msg.header.stamp.nanosec)
            yaw = 2.0 * np.arctan2(q.z, q.w)
            poses.append((p.x, p.y, yaw))
    stamps_ns = np.array(stamps, dtype=np.int64)
    order = np.argsort(stamps_ns, kind="stable")
    keep = np.concatenate([[True], np.diff(stamps_ns[order]) > 0])
    return Trajectory.from_planar(stamps_ns[order][keep], np.asarray(poses)[order][keep])


def test_relations_reproduce_intel_raw_odometry():
    """SOURCE.md: raw odometry of intel against intel.relations: 7.38 m, 39.3 deg mean error.
    The odometry (10 Hz) is not at the scan stamps: each relation stamp takes the nearest
    odometry pose, with no time limit (max_diff_s=None)."""
    folder = DATA / "freiburg-intel"
    assert folder.is_dir(), f"shared data missing: {folder}"
    odom = _bag_odometry(folder / "intel.sort.bag")
    rel = read_relations(folder / "intel.relations")
    ev = evaluate_relations(rel, odom, max_diff_s=None)
    assert (ev.matched, ev.total) == (2984, 2984)
    assert ev.translation.mean == pytest.approx(7.38, abs=0.005)
    assert ev.rotation_deg.mean == pytest.approx(39.3, abs=0.05)
    # within the default 50 ms only part of the relations find an odometry pose
    assert evaluate_relations(rel, odom).matched == 2043
