"""The demo path, as `make demo` runs it: simulate, localize, evaluate --json, compare. The
report's numbers equal those of `fgloc evaluate --json` on the same files."""

from __future__ import annotations

import json
import re

import pytest
from conftest import run_cli

from fgloc.eval.table import COMPARISON_COLUMNS, display_number, lookup


def test_demo_report_equals_evaluate_json(tmp_path, office_loop):
    sim = office_loop.out_dir
    est = tmp_path / "odom.tum"
    res = run_cli("localize", sim / "bag", "--method", "odom", "--out", est, "--timing", tmp_path / "timing.json")
    assert res.code == 0, res.stderr
    res = run_cli("evaluate", sim / "groundtruth.tum", est, "--align-start", "--json", tmp_path / "eval.json")
    assert res.code == 0, res.stderr
    evaluated = json.loads((tmp_path / "eval.json").read_text())
    report = tmp_path / "report"
    res = run_cli("compare", sim / "bag", "--map", sim / "map.yaml", "--groundtruth", sim / "groundtruth.tum",
                  "--methods", "odom", "--out", report)
    assert res.code == 0, res.stderr
    results = json.loads((report / "results.json").read_text())
    assert results["evaluations"]["odom"] == evaluated
    assert (report / "odom.tum").read_text() == est.read_text()

    page = (report / "index.html").read_text()
    assert page.count("data:image/png;base64,") >= 3  # trajectories over the map, error vs time, CDF
    row = re.search(r'<tr><td class="method">odom</td>(.*?)</tr>', page).group(1)
    cells = re.findall(r'<td class="num">([^<]*)</td>', row)
    expected = [display_number(lookup(evaluated, c.path), c.decimals, c.scale) for c in COMPARISON_COLUMNS if c.path]
    assert cells[: len(expected)] == expected
    # the dead reckoning of the paper's uncalibrated car drifts: the paper's finding
    assert evaluated["ate_m"]["rmse"] > 0.5
