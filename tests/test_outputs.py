"""The output policy (fgloc/io/outputs.py, issue 21 and issue 20's outputs): no output over an
input or another output, special files written through, `--out -`, missing folders, folders
never deleted unless fgloc wrote them, all-or-none outputs on an interrupt, sidecar ids."""

from __future__ import annotations

import hashlib
import json
import logging
import os
import signal
import threading
from pathlib import Path

import pytest
from badinput_tools import cli, map_files
from bagtools import simple_log, write_ros1
from conftest import assert_one_line_error

from fgloc.io.tum import read_tum



def digest(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@pytest.fixture()
def bag(tmp_path):
    return write_ros1(tmp_path / "g.bag", simple_log(n=20))


def test_out_equal_to_the_input_bag_is_refused_and_the_bag_kept(tmp_path, bag):
    before = digest(bag)
    res = cli("localize", bag, "--method", "odom", "--out", bag)
    assert_one_line_error(res, bag)
    assert "refusing to overwrite an input" in res.stderr and digest(bag) == before


def test_out_through_a_hard_link_to_the_bag_is_refused(tmp_path, bag):
    os.link(bag, tmp_path / "link.tum")
    res = cli("localize", bag, "--method", "odom", "--out", tmp_path / "link.tum")
    assert_one_line_error(res, tmp_path / "link.tum")
    assert bag.read_bytes().startswith(b"#ROSBAG V2.0")


def test_timing_equal_to_out_is_refused(tmp_path, bag):
    res = cli("localize", bag, "--method", "odom", "--out", tmp_path / "e.tum", "--timing", tmp_path / "e.tum")
    assert_one_line_error(res, tmp_path / "e.tum")
    assert "same file" in res.stderr and not (tmp_path / "e.tum").exists()


def test_out_equal_to_the_map_yaml_or_its_image_is_refused(tmp_path, bag):
    yaml_path = map_files(tmp_path / "map")
    before = (digest(yaml_path), digest(yaml_path.with_suffix(".pgm")))
    for target in (yaml_path, yaml_path.with_suffix(".pgm")):
        res = cli("localize", bag, "--method", "mcl", "--map", yaml_path, "--initial-pose", "0", "0", "0", "--out", target)
        assert_one_line_error(res, target)
    assert (digest(yaml_path), digest(yaml_path.with_suffix(".pgm"))) == before


def test_out_inside_a_ros2_bag_folder_is_refused(tmp_path):
    from badinput_tools import ros2_bag, tiny_records

    b = ros2_bag(tmp_path / "bag", tiny_records())
    res = cli("localize", b, "--method", "odom", "--out", b / "metadata.yaml")
    assert_one_line_error(res, b / "metadata.yaml")
    assert "rosbag2_bagfile_information" in (b / "metadata.yaml").read_text()


def test_evaluate_json_equal_to_the_ground_truth_is_refused(tmp_path):
    gt, est = tmp_path / "gt.tum", tmp_path / "est.tum"
    gt.write_text("".join(f"{i} {0.1 * i} 0 0 0 0 0 1\n" for i in range(10)))
    est.write_text("".join(f"{i} {0.1 * i + 0.01} 0 0 0 0 0 1\n" for i in range(10)))
    before = digest(gt)
    res = cli("evaluate", gt, est, "--json", gt)
    assert_one_line_error(res, gt)
    assert digest(gt) == before
    res = cli("evaluate", gt, est, "--json", "-")  # the JSON alone on stdout
    assert res.code == 0 and json.loads(res.stdout)["ate_m"]["rmse"] == pytest.approx(0.01, abs=1e-6)


def test_out_through_a_symlink_writes_its_target_and_keeps_the_link(tmp_path, bag):
    (tmp_path / "real.tum").write_text("old\n")
    (tmp_path / "link.tum").symlink_to("real.tum")
    res = cli("localize", bag, "--method", "odom", "--out", tmp_path / "link.tum")
    assert res.code == 0, res.stderr
    assert (tmp_path / "link.tum").is_symlink()
    assert len(read_tum(tmp_path / "real.tum")) == 20


def test_out_a_fifo_is_written_through(tmp_path, bag):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    got = {}

    def drain():
        with open(fifo, "rb") as fh:
            got["data"] = fh.read()

    reader = threading.Thread(target=drain)
    reader.start()
    res = cli("localize", bag, "--method", "odom", "--out", fifo)
    reader.join(timeout=30)
    assert res.code == 0, res.stderr
    assert fifo.is_fifo()  # not replaced by a regular file
    lines = got["data"].decode().splitlines()
    assert len(lines) == 20 and lines[0].split()[0] == "1000.050000000"
    assert not list(tmp_path.glob("pipe.*"))  # no sidecars beside a pipe


def test_out_dash_writes_the_tum_to_stdout(tmp_path, bag, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = cli("localize", bag, "--method", "odom", "--out", "-")
    assert res.code == 0, res.stderr
    rows = [line.split() for line in res.stdout.splitlines()]
    assert len(rows) == 20 and all(len(r) == 8 for r in rows)  # the summary went to stderr
    assert float(rows[-1][1]) == pytest.approx(1.95)
    assert not (tmp_path / "-").exists()


@pytest.mark.parametrize("where", ["missing/e.tum", "folder", "file/e.tum"])
def test_out_in_a_missing_folder_or_a_folder_is_an_error(tmp_path, bag, where):
    (tmp_path / "folder").mkdir()
    (tmp_path / "file").write_text("x")
    res = cli("localize", bag, "--method", "odom", "--out", tmp_path / where)
    assert_one_line_error(res, tmp_path / where)
    assert not (tmp_path / "missing").exists() and list((tmp_path / "folder").iterdir()) == []


def test_unwritable_out_and_timing_are_exit_1_before_the_run(tmp_path, bag):
    res = cli("localize", bag, "--method", "odom", "--out", "/proc/version")
    assert_one_line_error(res, "/proc/version")
    (tmp_path / "file").write_text("x")
    res = cli("localize", bag, "--method", "odom", "--out", tmp_path / "e.tum", "--timing", tmp_path / "file" / "t.json")
    assert_one_line_error(res, tmp_path / "file" / "t.json")
    assert not (tmp_path / "e.tum").exists()


def test_simulate_overwrite_never_deletes_a_users_folder(tmp_path, monkeypatch):
    thesis = tmp_path / "thesis"
    thesis.mkdir()
    (thesis / "thesis.tex").write_text("\\documentclass{article}\n")
    res = cli("simulate", thesis, "--route", "straight", "--overwrite")
    assert_one_line_error(res, thesis)
    assert (thesis / "thesis.tex").read_text() == "\\documentclass{article}\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["thesis"]  # no temporary left
    monkeypatch.chdir(thesis)
    res = cli("simulate", ".", "--route", "straight", "--overwrite")
    assert res.code == 1 and "working folder" in res.stderr
    assert sorted(p.name for p in thesis.iterdir()) == ["thesis.tex"]


def test_simulate_overwrite_replaces_its_own_earlier_output(tmp_path):
    out = tmp_path / "run"
    assert cli("simulate", out, "--route", "straight").code == 0
    assert cli("simulate", out, "--route", "straight").code == 1  # without --overwrite
    res = cli("simulate", out, "--route", "straight", "--overwrite")
    assert res.code == 0, res.stderr
    assert sorted(p.name for p in out.iterdir()) == ["bag", "groundtruth.tum", "map.pgm", "map.yaml", "truth.json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_compare_into_an_earlier_report_leaves_no_stale_files(tmp_path, bag):
    rep = tmp_path / "rep"
    assert cli("compare", bag, "--methods", "odom,ekf", "--out", rep).code == 0
    assert (rep / "ekf.tum").exists()
    res = cli("compare", bag, "--methods", "odom", "--out", rep)
    assert res.code == 0, res.stderr
    assert not (rep / "ekf.tum").exists() and not (rep / "ekf.timing.json").exists()
    assert list(json.loads((rep / "results.json").read_text())["timings"]) == ["odom"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.bag", "rep"]


def test_compare_never_replaces_a_folder_it_did_not_write(tmp_path, bag):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("mine\n")
    res = cli("compare", bag, "--methods", "odom", "--out", mine)
    assert_one_line_error(res, mine)
    assert sorted(p.name for p in mine.iterdir()) == ["notes.txt"]


def test_a_failed_compare_leaves_nothing(tmp_path, bag):
    yaml_path = map_files(tmp_path / "map", shade=205)  # all unknown: fg fails after odom ran
    res = cli("compare", bag, "--methods", "odom,fg", "--map", yaml_path, "--initial-pose", "0", "0", "0", "--out", tmp_path / "rep")
    assert_one_line_error(res, yaml_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.bag", "map"]


@pytest.fixture()
def interactive_signals():
    """SIGINT and SIGTERM as an interactive shell leaves them (a background job starts with
    SIGINT ignored, and fgloc keeps an ignored signal ignored)."""
    old = {s: signal.signal(s, h) for s, h in ((signal.SIGINT, signal.default_int_handler), (signal.SIGTERM, signal.SIG_DFL))}
    yield
    for s, h in old.items():
        signal.signal(s, h)


def test_an_ignored_sigint_stays_ignored(tmp_path, bag):
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)  # nohup, a background job
    try:
        res = cli("localize", bag, "--method", "odom", "--out", tmp_path / "e.tum")
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, old)
    assert res.code == 0 and len(read_tum(tmp_path / "e.tum")) == 20


def _interrupt_during_run(monkeypatch, signum, after: int):
    """The estimator loop sends `signum` to this process at its `after`-th record."""
    import fgloc.api as api

    original = api.run_estimator

    def run(estimator, records, **kw):
        def gen():
            for i, r in enumerate(records):
                if i == after:
                    os.kill(os.getpid(), signum)
                yield r

        return original(estimator, gen(), **kw)

    monkeypatch.setattr(api, "run_estimator", run)


@pytest.mark.parametrize("signum, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_an_interrupted_localize_exits_128_plus_signal_and_leaves_nothing(tmp_path, bag, monkeypatch, interactive_signals, signum, code):
    (tmp_path / "e.tum").write_text("old\n")
    _interrupt_during_run(monkeypatch, signum, after=10)
    res = cli("localize", bag, "--method", "ekf", "--out", tmp_path / "e.tum", "--timing", tmp_path / "t.json")
    assert res.code == code, res.stderr
    assert "interrupted" in res.stderr
    assert (tmp_path / "e.tum").read_text() == "old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["e.tum", "g.bag"]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored after the run


def test_an_interrupted_compare_leaves_nothing(tmp_path, bag, monkeypatch, interactive_signals):
    _interrupt_during_run(monkeypatch, signal.SIGINT, after=30)  # odom has 40 records: ekf is interrupted
    res = cli("compare", bag, "--methods", "odom,ekf", "--out", tmp_path / "rep")
    assert res.code == 130, res.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.bag"]


def test_a_covariance_of_another_run_is_not_paired_with_the_tum(tmp_path, bag, caplog):
    est, other = tmp_path / "e.tum", tmp_path / "other.tum"
    assert cli("localize", bag, "--method", "ekf", "--out", est).code == 0
    assert read_tum(est).covariance is not None
    assert (tmp_path / "e.cov.csv").read_text().startswith("# fgloc tum ")
    # a second writer of the same name: its TUM won the race, the first run's covariance stayed
    assert cli("localize", bag, "--method", "odom", "--out", other).code == 0
    est.write_bytes(other.read_bytes())
    logging.getLogger().addHandler(caplog.handler)  # the CLI runs replaced the root handlers
    traj = read_tum(est)
    assert len(traj) == 20 and traj.covariance is None
    assert "another trajectory" in caplog.text
    timing_doc = tmp_path / "t.json"
    assert cli("localize", bag, "--method", "odom", "--out", tmp_path / "o.tum", "--timing", timing_doc).code == 0
    from fgloc.io.outputs import tum_id

    assert json.loads(timing_doc.read_text())["tum_id"] == tum_id((tmp_path / "o.tum").read_text())


def test_a_status_file_of_another_run_is_not_read_beside_the_tum(tmp_path, bag, caplog):
    from fgloc.io.status import read_status, read_statuses_beside
    from fgloc.io.outputs import tum_id

    assert cli("localize", bag, "--method", "ekf", "--out", tmp_path / "ekf.tum").code == 0
    assert cli("localize", bag, "--method", "odom", "--out", tmp_path / "odom.tum").code == 0
    status = tmp_path / "ekf.status.csv"
    assert status.read_text().startswith("# fgloc tum ")
    rows = read_status(status, tum_id((tmp_path / "ekf.tum").read_bytes()))
    assert len(rows) == len(read_tum(tmp_path / "ekf.tum"))
    assert set(read_statuses_beside(tmp_path, ["ekf", "odom"])) == {"ekf", "odom"}
    # the ekf TUM replaced by another run's: its status file no longer belongs to it
    (tmp_path / "ekf.tum").write_bytes((tmp_path / "odom.tum").read_bytes())
    logging.getLogger().addHandler(caplog.handler)  # the CLI runs replaced the root handlers
    with pytest.raises(ValueError, match="another trajectory"):
        read_status(status, tum_id((tmp_path / "ekf.tum").read_bytes()))
    assert set(read_statuses_beside(tmp_path, ["ekf", "odom"])) == {"odom"}
    assert "another trajectory" in caplog.text
