"""What a ROS user hits first on the command line: --version, shell completion, choices and
--debug in --help, each method's own config in `compare`, progress lines when stderr is piped,
and no warning for a lidar's normal no-returns."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys

import numpy as np
import yaml

from conftest import REPO, run_cli
from fgloc import __version__
from fgloc.types import ScanRecord, SensorLog


def test_version():
    res = run_cli("--version")
    assert res.code == 0 and res.stdout.strip() == f"fgloc {__version__}"


def test_help_lists_debug_completion_and_choices():
    res = run_cli("--help")
    assert res.code == 0
    for option in ("--version", "--debug", "--install-completion", "--show-completion"):
        assert option in res.stdout, option
    res = run_cli("localize", "--help")
    assert "--method odom|ekf|mcl|fg" in res.stdout and "<batch|online>" in res.stdout
    compare = " ".join(run_cli("compare", "--help").stdout.split())
    assert "Comma-separated: odom, ekf, mcl, fg (or fg" in compare and "--config-mcl" in compare


def test_shell_completion():
    res = run_cli("--show-completion", "bash")
    assert res.code == 0 and "_FGLOC_COMPLETE" in res.stdout and "complete " in res.stdout

    def complete(words: str, cword: int) -> list[str]:
        env = dict(os.environ, _FGLOC_COMPLETE="complete_bash", COMP_WORDS=words, COMP_CWORD=str(cword))
        done = subprocess.run([sys.executable, "-m", "fgloc.cli.main"], env=env, cwd=REPO, capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, done.stderr
        return done.stdout.split()

    assert complete("fgloc loc", 1) == ["localize"]
    assert complete("fgloc localize --method ", 3) == ["odom", "ekf", "mcl", "fg"]
    assert complete("fgloc localize --method e", 3) == ["ekf"]


def test_compare_takes_each_methods_own_config(tmp_path):
    from fgloc.sim import simulate

    sim = simulate(tmp_path / "sim", world="office", route="calib-1m", seed=8)
    amcl = tmp_path / "amcl.yaml"
    amcl.write_text(yaml.safe_dump({"amcl": {"ros__parameters": {"max_particles": 321, "min_particles": 100}}}))
    ekf = tmp_path / "ekf.yaml"
    ekf_doc = yaml.safe_load(run_cli("dump-config", "--method", "ekf").stdout)
    ekf_doc["ekf_filter_node"]["ros__parameters"]["frequency"] = 25.0
    ekf.write_text(yaml.safe_dump(ekf_doc))
    start = [str(v) for v in sim.truth["start_pose_map"]]
    out = tmp_path / "report"
    res = run_cli("compare", sim.bag, "--methods", "ekf,mcl", "--map", sim.bag.parent / "map.yaml", "--initial-pose", *start,
                  "--config-mcl", amcl, "--config-ekf", ekf, "--out", out)
    assert res.code == 0, res.stderr
    doc = json.loads((out / "results.json").read_text())
    text = json.dumps(doc)
    assert '"max_particles": 321' in text and '"frequency": 25.0' in text
    # a method's config for a method not compared is a usage error, a missing file exit 1
    res = run_cli("compare", sim.bag, "--methods", "ekf", "--config-mcl", amcl, "--out", tmp_path / "r2")
    assert res.code == 2 and "--config-mcl given but --methods has no mcl" in res.stderr
    res = run_cli("compare", sim.bag, "--methods", "ekf", "--config-ekf", tmp_path / "none.yaml", "--out", tmp_path / "r3")
    assert res.code == 1 and "none.yaml" in res.stderr and not (tmp_path / "r3").exists()


def test_progress_lines_when_stderr_is_not_a_terminal():
    from fgloc.cli.main import _progress

    stream, now = io.StringIO(), [0.0]
    with _progress("fg", 12_000, stream=stream, interval_s=5.0, clock=lambda: now[0]) as tick:
        for _ in range(12_000):
            now[0] += 0.001  # 12 s of work over the run
            tick(None)
    lines = stream.getvalue().splitlines()
    assert len(lines) == 2  # at 5 s and 10 s
    assert lines[0] == "fgloc: fg: 42 % (5000 of 12000 records), 5 s"
    # a short run prints nothing
    stream = io.StringIO()
    with _progress("fg", 500, stream=stream) as tick:
        for _ in range(500):
            tick(None)
    assert stream.getvalue() == ""


def _scan(stamp_ns: int, ranges) -> ScanRecord:
    return ScanRecord(stamp_ns, -np.pi, 2 * np.pi / len(ranges), 0.15, 12.0, np.asarray(ranges, np.float32), frame_id="laser")


def test_no_warning_for_a_lidars_no_returns():
    from fgloc.io.tidy import tidy_stream

    log = SensorLog(source="x")
    normal = [_scan(i * 100_000_000, [1.0, np.inf, 12.0, 30.0, 0.0, 0.1, 2.0, 3.0]) for i in range(5)]  # inf, max, beyond, below
    assert len(tidy_stream(normal, "/scan", log)) == 5 and log.warnings == {}
    broken = normal + [_scan(9 * 100_000_000, [1.0, np.nan, -1.0, 2.0, 2.0, 2.0, 2.0, 2.0])]
    tidy_stream(broken, "/scan", log)
    assert log.warnings == {"/scan: beams NaN or negative read as no-returns": 2}
