"""The bad-input suite (issue 7, item 1; DESIGN.md "Errors and exit codes").

Fatal input: exit 1, one stderr line naming the file, no traceback, no output (an existing
output untouched). Repairable input: one warning line per kind of repair with its count, exit 0,
and a run whose trajectory is close to the clean run's, for every method (odom, ekf, mcl, fg).

Decisions recorded here (fgloc/io/tidy.py):
- a stream whose stamps jump back by more than 1 s in recording order, or pause for more than
  10 min, is fatal (a clock reset: neither side can be trusted to line up with the other);
- odometry that jumps back to the origin mid-run is a reset: warned and re-anchored;
- NaN / inf covariance entries are read as unknown; NaN / inf poses, twists, IMU values and scan
  geometry drop the message; IMU values beyond 20 rad/s or 100 m/s^2 are saturation, dropped;
- a scan whose every beam reads range_max has no returns.
"""

from __future__ import annotations

import dataclasses
import json
import re
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from badinput_tools import S, T0, cli, mutate, odom_record, ros2_bag, storage_file, tiny_records
from bagtools import odometry, scan, simple_log, write_ros1
from conftest import assert_one_line_error
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fgloc.io.tum import read_tum

METHODS = ("odom", "ekf", "mcl", "fg")


def assert_fatal(result, path, out: Path, *, message: str | None = None) -> None:
    assert_one_line_error(result, path)
    assert not out.exists() or out.read_text() == "old\n", "output written or overwritten"
    assert not list(out.parent.glob(f".{out.name}.*")), "temporary left behind"
    if message is not None:
        assert message in result.stderr, result.stderr


def old_output(tmp_path: Path) -> Path:
    out = tmp_path / "est.tum"
    out.write_text("old\n")
    return out


def localize(bag, out, method="odom", *extra):
    return cli("localize", bag, "--method", method, "--out", out, *extra)


# --- the simulated run that every method localizes, clean and with repairable faults ----------


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    from fgloc.sim import simulate

    result = simulate(tmp_path_factory.mktemp("bad") / "sim", world="office", route="calib-360", seed=5)
    start = json.loads(Path(result.truth_json).read_text())["start_pose_map"]
    clean = {}
    for method in METHODS:
        out = tmp_path_factory.mktemp("clean") / f"{method}.tum"
        res = localize(result.bag, out, method, *_map_args(result, start, method))
        assert res.code == 0, res.stderr
        clean[method] = read_tum(out)
    return SimpleNamespace(result=result, start=start, clean=clean)


def _map_args(result, start, method):
    if method in ("mcl", "fg"):
        return ["--map", result.map_yaml, "--initial-pose", *map(str, start)]
    return []


def _nan_at(arr, index):
    arr = np.array(arr, dtype=float)
    arr.reshape(-1)[index] = np.nan
    return arr


def faulted(result, kind: str):
    """Copies of the records with one kind of repairable fault, and the warning it must give."""
    odom, imu, scans = list(result.odom), list(result.imu), list(result.scans)
    rep = dataclasses.replace
    if kind == "nan-odom":
        for i in (10, 30):
            odom[i] = rep(odom[i], position=_nan_at(odom[i].position, 0))
        odom[50] = rep(odom[50], linear_velocity=np.array([np.inf, 0, 0]))
        odom[60] = rep(odom[60], orientation=np.zeros(4))
        return dict(odom=odom), {"/odom: messages with NaN / inf values dropped": 4}
    if kind == "nan-covariance":
        for i in range(5, 40, 5):
            odom[i] = rep(odom[i], pose_covariance=_nan_at(odom[i].pose_covariance, 0), twist_covariance=_nan_at(odom[i].twist_covariance, 7))
        imu[3] = rep(imu[3], angular_velocity_covariance=_nan_at(imu[3].angular_velocity_covariance, 8))
        return dict(odom=odom, imu=imu), {"/odom: covariances with NaN / inf entries read as unknown": 7,
                                         "/imu: covariances with NaN / inf entries read as unknown": 1}
    if kind == "nan-imu":
        for i in (4, 40, 41):
            imu[i] = rep(imu[i], angular_velocity=np.array([0, 0, np.nan]))
        imu[90] = rep(imu[90], linear_acceleration=np.array([-np.inf, 0, 9.8]))
        return dict(imu=imu), {"/imu: messages with NaN / inf values dropped": 4}
    if kind == "imu-saturation":
        for i in range(100, 110):
            imu[i] = rep(imu[i], angular_velocity=np.array([0, 0, 34.9]), linear_acceleration=np.array([156.9, 0, 9.8]))
        return dict(imu=imu), {"/imu: messages beyond 20 rad/s or 100 m/s^2 (saturated) dropped": 10}
    if kind == "nan-scan-geometry":
        scans[5] = rep(scans[5], angle_min=np.nan)
        scans[6] = rep(scans[6], angle_increment=np.inf)
        scans[7] = rep(scans[7], range_max=np.nan)
        scans[8] = rep(scans[8], range_min=np.nan)
        return dict(scans=scans), {"/scan: messages with NaN / inf values dropped": 4}
    if kind == "empty-and-max-range-scans":
        for i in (3, 9):
            scans[i] = rep(scans[i], ranges=np.zeros(0, np.float32))
        for i in (12, 13, 14):
            scans[i] = rep(scans[i], ranges=np.full(len(scans[i].ranges), scans[i].range_max, np.float32))
        return dict(scans=scans), {"/scan: zero-length scans skipped": 2, "/scan: scans with every beam at range_max read as no-returns": 3}
    if kind == "duplicate-stamps":
        odom.insert(21, rep(odom[20], position=odom[20].position + 5.0))  # a second message at a stamp: dropped
        scans.insert(20, scans[20])
        return dict(odom=odom, scans=scans), {"/odom: messages with duplicate stamps dropped": 1, "/scan: messages with duplicate stamps dropped": 1}
    if kind == "odometry-reset":
        k = len(odom) // 2
        base = np.linalg.inv(odom[k].matrix)
        for i in range(k, len(odom)):
            M = base @ odom[i].matrix  # the odometry restarts from zero at message k
            from fgloc.types import quat_from_matrix

            odom[i] = rep(odom[i], position=M[:3, 3].copy(), orientation=quat_from_matrix(M))
        return dict(odom=odom), {"/odom: resets to the origin re-anchored as new segments": 1}
    raise KeyError(kind)


FAULTS = ("nan-odom", "nan-covariance", "nan-imu", "imu-saturation", "nan-scan-geometry", "empty-and-max-range-scans",
          "duplicate-stamps", "odometry-reset")


def write_faulted(result, path, kinds):
    records = dict(odom=result.odom, imu=result.imu, scans=result.scans)
    expected: dict[str, int] = {}
    for kind in kinds:
        fault, warns = faulted(SimpleNamespace(**records), kind)
        records.update(fault)
        expected.update(warns)
    fake = SimpleNamespace(**records, extrinsics=result.extrinsics, groundtruth=result.groundtruth)
    return ros2_bag(path, fake), expected


# The CLI's plain progress line, printed every 5 s of wall time when stderr is a pipe: how many
# a run prints depends on the machine's load, not on the input (tests/test_cli_frictions.py).
PROGRESS_LINE = re.compile(r"fgloc: [\w-]+: \d+ % \(\d+ of \d+ records\), \d+ s$")


def warnings_of(res, bag) -> dict[str, int]:
    out = {}
    for line in res.stderr.splitlines():
        if not line.strip() or PROGRESS_LINE.match(line):
            continue
        prefix = f"fgloc: warning: {bag}: "
        assert line.startswith(prefix), line
        count, message = line[len(prefix):].split(" ", 1)
        out[message] = int(count)
    return out


def position_error(est, ref) -> float:
    """Largest distance between the two trajectories at their common stamps."""
    common, i, j = np.intersect1d(est.stamps_ns, ref.stamps_ns, return_indices=True)
    assert len(common) >= 0.8 * len(ref.stamps_ns)
    return float(np.max(np.linalg.norm(est.poses[i, :2, 3] - ref.poses[j, :2, 3], axis=1)))


NOISE_OK = {"odom": 0.05, "ekf": 0.05, "mcl": 0.25, "fg": 0.15}  # m from the clean run's trajectory


@pytest.mark.parametrize("kind", FAULTS)
def test_repairable_fault_warns_and_dead_reckoning_is_unchanged(sim, tmp_path, kind):
    bag, expected = write_faulted(sim.result, tmp_path / "bag", [kind])
    out = tmp_path / "est.tum"
    res = localize(bag, out, "odom")
    assert res.code == 0, res.stderr
    got = warnings_of(res, bag)
    assert got == expected
    assert position_error(read_tum(out), sim.clean["odom"]) < NOISE_OK["odom"]


@pytest.mark.parametrize("method", METHODS)
def test_every_method_runs_on_the_repaired_bag(sim, tmp_path, method):
    bag, expected = write_faulted(sim.result, tmp_path / "bag", FAULTS)
    out = tmp_path / "est.tum"
    res = localize(bag, out, method, *_map_args(sim.result, sim.start, method))
    assert res.code == 0, res.stderr
    assert "Traceback" not in res.stderr and "internal error" not in res.stderr
    got = warnings_of(res, bag)
    assert set(expected) <= set(got)  # counts overlap where two faults hit one message
    assert position_error(read_tum(out), sim.clean[method]) < NOISE_OK[method]


# --- ROS1: order, duplicates, clock jumps, truncation, corruption ------------------------------


def test_unsorted_stamps_are_resorted_with_one_warning(tmp_path):
    msgs = simple_log(n=30)
    odom = [i for i, m in enumerate(msgs) if m[0] == "/odom"]
    for a, b in ((odom[5], odom[6]), (odom[20], odom[21])):  # swapped in the bag: out of order
        msgs[a], msgs[b] = (msgs[a][0], msgs[a][1], msgs[a][2], msgs[b][3]), (msgs[b][0], msgs[b][1], msgs[b][2], msgs[a][3])
    bag = write_ros1(tmp_path / "unsorted.bag", msgs)
    clean = write_ros1(tmp_path / "clean.bag", simple_log(n=30))
    out, ref = tmp_path / "est.tum", tmp_path / "ref.tum"
    for method in ("odom", "ekf"):
        res = localize(bag, out, method)
        assert res.code == 0, res.stderr
        assert warnings_of(res, bag) == {"/odom: messages out of time order re-sorted": 2}
        assert localize(clean, ref, method).code == 0
        a, b = read_tum(out), read_tum(ref)
        assert np.array_equal(a.stamps_ns, b.stamps_ns) and np.allclose(a.poses, b.poses, atol=1e-9)
    assert read_tum(out if method == "odom" else ref).poses[-1, 0, 3] > 2.8


@pytest.mark.parametrize("jump_s", [3 * 3600, -3 * 3600, -30])
def test_clock_jump_mid_run_is_fatal(tmp_path, jump_s):
    msgs = simple_log(n=30)
    shifted = []
    for i, (topic, mtype, t, msg) in enumerate(msgs):
        if i > len(msgs) // 2 and topic == "/odom":
            t2 = t + jump_s * S
            msg = odometry(t2, msg.pose.pose.position.x, 0.0, 0.0)
        shifted.append((topic, mtype, t, msg))
    bag = write_ros1(tmp_path / "jump.bag", shifted)
    out = old_output(tmp_path)
    assert_fatal(localize(bag, out), bag, out, message="split the recording at the jump")


def test_odometry_reset_is_reanchored_not_a_teleport(tmp_path):
    msgs = simple_log(n=30)
    reset = []
    for topic, mtype, t, msg in msgs:
        if topic == "/odom" and msg.pose.pose.position.x > 1.45:  # restarts from zero at x = 1.5
            msg = odometry(t, msg.pose.pose.position.x - 1.5, 0.0, 0.0)
        reset.append((topic, mtype, t, msg))
    bag = write_ros1(tmp_path / "reset.bag", reset)
    out = tmp_path / "est.tum"
    res = localize(bag, out)
    assert res.code == 0 and warnings_of(res, bag) == {"/odom: resets to the origin re-anchored as new segments": 1}
    x = read_tum(out).poses[:, 0, 3]
    assert np.all(np.diff(x) >= 0)  # no jump back
    assert x[-1] == pytest.approx(2.95 - 0.1, abs=1e-6)  # the 0.1 m moved during the reset step is lost, no more


def test_a_robot_driving_through_the_origin_is_not_a_reset():
    from fgloc.io.tidy import reanchor_odometry_resets

    odom = [odom_record(T0 + i * S // 10, -1.0 + 0.05 * i) for i in range(41)]  # passes x = 0 at i = 20
    out, resets = reanchor_odometry_resets(odom)
    assert resets == 0 and out == odom


def _back_and_forth(unsigned: bool):
    """A robot driving 1.05 m forward along x and 0.95 m back at 0.5 m/s (odometry at 10 Hz);
    with `unsigned` its pose integrates the speed without its sign (forward all the way)."""
    odom, x, pose_x = [], 0.0, 0.0
    for i in range(41):
        v = 0.5 if i <= 20 else -0.5
        odom.append(odom_record(T0 + i * S // 10, pose_x, v=v))
        step = 0.05 * np.sign(v) if i < 40 else 0.0
        x += step
        pose_x += abs(step) if unsigned else step
    return odom, x


def test_unsigned_speed_odometry_gets_its_sign_back():
    from fgloc.io.tidy import sign_unsigned_odometry

    odom, true_end = _back_and_forth(unsigned=True)
    assert odom[-1].position[0] == pytest.approx(2.0)  # never backward
    out, flipped = sign_unsigned_odometry(odom)
    assert flipped == 19  # the steps whose twist is negative (the mean of both ends)
    assert out[-1].position[0] == pytest.approx(0.1, abs=1e-9) and true_end == pytest.approx(0.1)
    assert [r.stamp_ns for r in out] == [r.stamp_ns for r in odom] and out[0] == odom[0]
    # a signed pose (it goes backward) or a twist that never reverses is left alone
    signed, _ = _back_and_forth(unsigned=False)
    assert sign_unsigned_odometry(signed) == (signed, 0)
    forward = [odom_record(T0 + i * S // 10, 0.05 * i) for i in range(41)]
    assert sign_unsigned_odometry(forward) == (forward, 0)
    # nor a twist of the wrong sign throughout (it would turn the whole run round)
    wrong = [odom_record(T0 + i * S // 10, 0.05 * i, v=-0.5) for i in range(41)]
    assert sign_unsigned_odometry(wrong) == (wrong, 0)


@pytest.fixture(scope="module")
def ros1_bytes(tmp_path_factory):
    return write_ros1(tmp_path_factory.mktemp("r1") / "seed.bag", simple_log(n=40)).read_bytes()


@settings(max_examples=8, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(frac=st.floats(0.05, 0.97))
def test_truncated_ros1_bag_is_fatal(tmp_path_factory, ros1_bytes, frac):
    tmp = tmp_path_factory.mktemp("trunc")
    bag = tmp / "t.bag"
    bag.write_bytes(ros1_bytes[: int(frac * len(ros1_bytes))])
    out = old_output(tmp)
    assert_fatal(localize(bag, out), bag, out, message="rosbag reindex")


@settings(max_examples=8, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(frac=st.floats(0.05, 0.9), n=st.integers(8, 400))
def test_corrupted_ros1_bag_fails_cleanly_or_reads(tmp_path_factory, ros1_bytes, frac, n):
    tmp = tmp_path_factory.mktemp("corrupt")
    bag = tmp / "c.bag"
    at = int(frac * len(ros1_bytes))
    bag.write_bytes(ros1_bytes[:at] + b"\xff" * n + ros1_bytes[at + n :])
    out = old_output(tmp)
    res = localize(bag, out)
    if res.code == 0:  # the bytes hit a value (a range, a stamp) and the repairs handled it
        assert all(line.startswith("fgloc: warning:") for line in res.stderr.splitlines() if line.strip() and not PROGRESS_LINE.match(line))
    else:
        assert_fatal(res, bag, out)


def test_declared_type_with_another_payload(tmp_path):
    """A connection that says Odometry but carries LaserScan bytes."""
    from bagtools import TS
    from rosbags.rosbag1 import Writer

    bag = tmp_path / "liar.bag"
    with Writer(bag) as writer:
        conn = writer.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=TS)
        for i in range(5):
            raw = TS.serialize_ros1(scan(T0 + i * S, [1.0, 2.0, 3.0]), "sensor_msgs/msg/LaserScan")
            writer.write(conn, T0 + i * S, raw)
    out = old_output(tmp_path)
    assert_fatal(localize(bag, out), bag, out, message="truncated or corrupt")


def test_scan_over_the_beam_limit_is_fatal(tmp_path):
    from fgloc.io.tidy import MAX_SCAN_BEAMS

    msgs = simple_log(n=3)
    msgs.append(("/scan", "sensor_msgs/msg/LaserScan", msgs[-1][2] + 1, scan(msgs[-1][2] + 1, np.ones(MAX_SCAN_BEAMS + 1))))
    bag = write_ros1(tmp_path / "wide.bag", msgs)
    out = old_output(tmp_path)
    assert_fatal(localize(bag, out), bag, out, message=f"over the limit of {MAX_SCAN_BEAMS}")


def test_message_over_the_size_limit_is_fatal(tmp_path, monkeypatch):
    import fgloc.io.rosbag

    monkeypatch.setattr(fgloc.io.rosbag, "MAX_MESSAGE_BYTES", 100)
    bag = write_ros1(tmp_path / "big.bag", simple_log(n=3))
    out = old_output(tmp_path)
    assert_fatal(localize(bag, out), bag, out, message="bytes, over the limit of 100")


# --- ROS2: truncated and corrupted sqlite3 / mcap, wrong types, empty topics --------------------


@pytest.fixture(scope="module")
def tiny2(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny2")
    result = tiny_records(n_odom=40)
    return {"result": result, "sqlite3": ros2_bag(root / "sqlite", result), "mcap": ros2_bag(root / "mcap", result, storage="mcap")}


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
@pytest.mark.parametrize("damage", ["truncate-third", "truncate-end", "zeros-middle", "garbage-start", "empty"])
def test_damaged_ros2_bag(tmp_path, tiny2, storage, damage):
    bag = tmp_path / "bag"
    shutil.copytree(tiny2[storage], bag)
    store = storage_file(bag)
    data = store.read_bytes()
    n = len(data)
    store.write_bytes({
        "truncate-third": data[: n // 3],
        "truncate-end": data[: n - 7],
        "zeros-middle": data[: n // 2] + bytes(512) + data[n // 2 + 512 :],
        "garbage-start": mutate(data, [(i / 64, 0xA5) for i in range(4)]),
        "empty": b"",
    }[damage])
    out = old_output(tmp_path)
    res = localize(bag, out)
    if res.code == 0:  # mcap's index at the end can make a damaged summary harmless
        assert damage in ("truncate-end", "zeros-middle") and res.stderr == "", res.stderr
        assert len(read_tum(out)) == len(tiny2["result"].scans)
    else:
        assert_fatal(res, bag, out)


def test_ros2_metadata_that_is_not_yaml(tmp_path, tiny2):
    bag = tmp_path / "bag"
    shutil.copytree(tiny2["sqlite3"], bag)
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
    out = old_output(tmp_path)
    assert_fatal(localize(bag, out), bag, out, message="cannot open bag")


def test_wrong_message_type_on_the_expected_topic(tmp_path, tiny2):
    bag = ros2_bag(tmp_path / "bag", tiny2["result"], topics={"odom": None, "imu": "/odom"})
    out = old_output(tmp_path)
    assert_fatal(localize(bag, out), bag, out, message="no nav_msgs/msg/Odometry topic")
    assert "/odom (sensor_msgs/msg/Imu)" in localize(bag, out).stderr


def test_empty_topic(tmp_path, tiny2):
    empty = SimpleNamespace(**{**vars(tiny2["result"]), "odom": []})
    bag = ros2_bag(tmp_path / "bag", empty)
    out = old_output(tmp_path)
    assert_fatal(localize(bag, out), bag, out, message="needs odometry")
    only_empty = SimpleNamespace(**{**vars(tiny2["result"]), "odom": [], "imu": [], "scans": []})
    bag2 = ros2_bag(tmp_path / "bag2", only_empty)
    assert_fatal(localize(bag2, out), bag2, out, message="hold no usable messages")


# --- text formats: TUM, covariance, relations, CARMEN --------------------------------------------

GOOD_TUM = "1.0 0 0 0 0 0 0 1\n2.0 1 0 0 0 0 0 1\n3.0 2 0 0 0 0 0 1\n"


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "NaN", "1e999"])
@pytest.mark.parametrize("column", [1, 4, 7])
def test_non_finite_tum(tmp_path, value, column):
    est = tmp_path / "est.tum"
    rows = [line.split() for line in GOOD_TUM.splitlines()]
    rows[1][column] = value
    est.write_text("\n".join(" ".join(r) for r in rows) + "\n")
    (tmp_path / "gt.tum").write_text(GOOD_TUM)
    res = cli("evaluate", tmp_path / "gt.tum", est, "--json", tmp_path / "e.json")
    assert_one_line_error(res, est)
    assert "line 2" in res.stderr and not (tmp_path / "e.json").exists()


@pytest.mark.parametrize("stamp", ["nan", "inf", "1e999999999", "99999999999999999999", "abc"])
def test_bad_tum_stamp(tmp_path, stamp):
    est = tmp_path / "est.tum"
    est.write_text(f"{stamp} 0 0 0 0 0 0 1\n")
    (tmp_path / "gt.tum").write_text(GOOD_TUM)
    assert_one_line_error(cli("evaluate", tmp_path / "gt.tum", est), est)


def test_non_finite_covariance_file(tmp_path):
    est = tmp_path / "est.tum"
    est.write_text(GOOD_TUM)
    row = ",".join(["0.1"] * 35 + ["nan"])
    (tmp_path / "est.cov.csv").write_text("".join(f"{t},{row}\n" for t in ("1.0", "2.0", "3.0")))
    (tmp_path / "gt.tum").write_text(GOOD_TUM)
    assert_one_line_error(cli("evaluate", tmp_path / "gt.tum", est), tmp_path / "est.cov.csv")


@pytest.mark.parametrize("value", ["nan", "inf", "1e999"])
def test_non_finite_relations(tmp_path, value):
    rel = tmp_path / "f.relations"
    rel.write_text(f"1.0 2.0 1 0 0 0 0 0\n2.0 3.0 {value} 0 0 0 0 0\n")
    est = tmp_path / "est.tum"
    est.write_text(GOOD_TUM)
    res = cli("evaluate", "--relations", rel, est)
    assert_one_line_error(res, rel)
    assert "line 2" in res.stderr


def test_carmen_with_non_finite_values_warns_and_runs(tmp_path):
    lines = []
    for i in range(20):
        t = 1000.0 + 0.1 * i
        x = "nan" if i == 7 else f"{0.1 * i:.3f}"
        beams = " ".join(["inf" if i == 3 else "1.5"] * 5)
        lines.append(f"ODOM {x} 0.0 0.0 0.1 0.0 0.0 {t:.3f} host 0")
        lines.append(f"FLASER 5 {beams} 0.1 0 0 0 0 0 {t + 0.05:.3f} host 0")
    lines.append("FLASER 3 1.0 1e999\n")  # too few fields: unreadable, skipped
    log = tmp_path / "r.clf"
    log.write_text("\n".join(lines) + "\n")
    out = tmp_path / "est.tum"
    res = localize(log, out)
    assert res.code == 0, res.stderr
    assert warnings_of(res, log) == {
        "unreadable log lines skipped": 1,
        "odometry: messages with NaN / inf values dropped": 1,
    }
    assert len(read_tum(out)) == 20


def test_carmen_limits(tmp_path, monkeypatch):
    import fgloc.io.carmen

    log = tmp_path / "wide.clf"
    log.write_text("FLASER 200001 " + "1.0 " * 200001 + "0 0 0 0 0 0 1000.0 host 0\n")
    out = old_output(tmp_path)
    assert_fatal(localize(log, out), log, out, message="over the limit of 100000")
    monkeypatch.setattr(fgloc.io.carmen, "MAX_LINE_CHARS", 1000)
    long = tmp_path / "long.clf"
    long.write_text("ODOM " + "1" * 5000 + "\n")
    assert_fatal(localize(long, out), long, out, message="over 1000 characters")


def test_corrupt_gzip_carmen(tmp_path):
    import gzip

    data = bytearray(gzip.compress(b"".join(b"ODOM %d 0 0 0 0 0 %d.0 h 0\n" % (i, i) for i in range(2000))))
    data[len(data) // 2 : len(data) // 2 + 40] = bytes(40)
    log = tmp_path / "bad.clf.gz"
    log.write_bytes(bytes(data))
    out = old_output(tmp_path)
    assert_fatal(localize(log, out), log, out, message="cannot read log to its end")
