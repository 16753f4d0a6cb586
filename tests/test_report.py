"""The HTML / markdown / JSON report: files exist, are self-contained, and the HTML table
holds the numbers of results.json to the printed precision."""

from __future__ import annotations

import json
from html.parser import HTMLParser

import numpy as np
import pytest

from fgloc.eval import evaluate_trajectory
from fgloc.eval.report import write_report
from fgloc.eval.table import COMPARISON_COLUMNS, lookup
from fgloc.maps.grid import OccupancyGrid
from fgloc.types import Trajectory

S = 1_000_000_000


class _MetricsTable(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.numbers: list[tuple[str, int, float, list[str]]] = []  # data-path, decimals, scale, text
        self.number: list[str] | None = None
        self.ids: set[str] = set()
        self.inside = False
        self.rows: list[list[str]] = []
        self.cell: list[str] | None = None
        self.images = 0

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if "id" in attrs:
            self.ids.add(attrs["id"])
        if "data-path" in attrs:
            self.number = []
            self.numbers.append((attrs["data-path"], int(attrs["data-decimals"]), float(attrs["data-scale"]), self.number))
        if tag == "table" and attrs.get("id") == "metrics":
            self.inside = True
        elif self.inside and tag == "tr":
            self.rows.append([])
        elif self.inside and tag in ("td", "th"):
            self.cell = []
        elif tag == "img":
            assert attrs["src"].startswith("data:image/png;base64,")
            self.images += 1

    def handle_endtag(self, tag):
        if tag in ("td", "span"):
            self.number = None
        if tag == "table":
            self.inside = False
        elif self.inside and tag in ("td", "th") and self.cell is not None:
            self.rows[-1].append("".join(self.cell).strip())
            self.cell = None

    def handle_data(self, data):
        if self.number is not None:
            self.number.append(data)
        if self.cell is not None:
            self.cell.append(data)


def _case():
    t = 50 * S + np.arange(400, dtype=np.int64) * 100_000_000
    s = np.arange(400) * 0.1
    gt = Trajectory.from_planar(t, np.column_stack([1.0 + 0.1 * s, 2.0 + np.sin(0.1 * s), 0.1 * s]))
    rng = np.random.default_rng(7)
    estimates = {
        "ekf": Trajectory.from_planar(t, gt.planar + rng.normal(0, [0.06, 0.06, 0.05], (400, 3))),
        "fg-batch": Trajectory.from_planar(t, gt.planar + rng.normal(0, [0.02, 0.02, 0.01], (400, 3))),
    }
    grid = OccupancyGrid(np.zeros((80, 120), np.int8), 0.05, (0.0, 0.5, 0.0))
    grid.data[0, :] = 100
    return gt, estimates, grid


def test_report_html_table_equals_json(tmp_path):
    gt, estimates, grid = _case()
    evaluations = {name: evaluate_trajectory(gt, est) for name, est in estimates.items()}
    index = write_report(tmp_path / "rep", groundtruth=gt, estimates=estimates, evaluations=evaluations, grid=grid,
                         title="demo run", config={"mcl": {"min_particles": 500}}, timings={"ekf": {"median_update_ms": 0.1}})
    assert index == tmp_path / "rep" / "index.html"
    results = json.loads((tmp_path / "rep" / "results.json").read_text())
    parser = _MetricsTable()
    parser.feed(index.read_text())
    assert parser.images == 4  # trajectories, error vs time, error vs distance, CDFs (no covariance here)
    header, *rows = parser.rows
    assert header[0] == "method" and len(rows) == 2
    checked = 0
    for row in rows:
        data = results["evaluations"][row[0]]
        for column, cell in zip(COMPARISON_COLUMNS, row[1:]):
            if not column.path:
                continue
            value = lookup(data, column.path) * column.scale
            assert float(cell) == pytest.approx(value, abs=0.5 * 10 ** -column.decimals + 1e-12), column.header
            checked += 1
    assert checked == 2 * 12
    # the two methods really differ, and the table shows it
    assert results["evaluations"]["fg-batch"]["ate_m"]["rmse"] < results["evaluations"]["ekf"]["ate_m"]["rmse"]
    assert results["evaluations"]["ekf"]["success"]["paper"]["position"] < 1.0
    md = (tmp_path / "rep" / "summary.md").read_text()
    for row in rows:
        assert "| " + " | ".join(row) + " |" in md
    assert "min_particles" in index.read_text()
    assert results["versions"]["numpy"] == np.__version__
    assert not list((tmp_path / "rep").glob(".*tmp"))
    # every tagged number of the page (headline, side-by-side table, agreement, health) is a results.json number
    assert_numbers_equal_json(parser, results)
    assert {"headline", "paper-table", "agreement-position_rms_m", "health", "fig-error-distance"} <= parser.ids
    assert results["headline"]["best"] == "fg-batch"
    ratio = results["headline"]["ratio_to_best"]["ekf"]
    assert ratio == pytest.approx(results["evaluations"]["ekf"]["ate_m"]["rmse"] / results["evaluations"]["fg-batch"]["ate_m"]["rmse"])
    assert ratio > 2.0
    # the two noisy estimates are about sqrt(0.06^2 + 0.02^2) * sqrt(2) apart in position
    apart = results["agreement"]["ekf"]["fg-batch"]["position_rms_m"]
    assert apart == pytest.approx(np.hypot(0.06, 0.02) * np.sqrt(2), rel=0.15)
    assert results["agreement"]["ekf"]["fg-batch"]["common"] == 400


def assert_numbers_equal_json(parser: _MetricsTable, results: dict) -> None:
    checked = 0
    for path, decimals, scale, text in parser.numbers:
        cell = "".join(text).strip()
        try:
            value = lookup(results, path)
        except (KeyError, IndexError):
            value = None  # e.g. a timing figure the run did not give
        if value is None:
            assert cell == "n/a", path
            continue
        assert float(cell) == pytest.approx(value * scale, abs=0.5 * 10 ** -decimals + 1e-12), path
        checked += 1
    assert checked > 0

def test_report_without_groundtruth_still_draws(tmp_path):
    _, estimates, _ = _case()
    index = write_report(tmp_path / "r", groundtruth=None, estimates=estimates, evaluations=None, grid=None,
                         title="mapless", config={}, timings=None)
    parser = _MetricsTable()
    parser.feed(index.read_text())
    assert parser.images == 1 and parser.rows == []
    results = json.loads((tmp_path / "r" / "results.json").read_text())
    assert results["evaluations"] == {} and results["estimates"]["ekf"]["poses"] == 400
    # without ground truth the first screen compares the methods with each other
    assert results["headline"] is None and "agreement" in parser.ids and "headline" in parser.ids
    assert "how far the methods are apart" in index.read_text()
    assert_numbers_equal_json(parser, results)
    assert results["agreement"]["fg-batch"]["ekf"]["position_rms_m"] > 0.05


def test_report_draws_particles_and_scan_matches(tmp_path):
    gt, estimates, grid = _case()
    t = estimates["ekf"].stamps_ns
    cov = np.zeros((len(t), 6, 6))
    cov[:, 0, 0], cov[:, 1, 1], cov[:, 5, 5] = 1e-4, 4e-4, 1e-3
    estimates["fg-online"] = Trajectory(t, estimates["fg-batch"].poses, cov)
    rng = np.random.default_rng(1)
    snapshots = [{"stamp_ns": int(t[i]), "particles": 500, "x": gt.planar[i, 0] + rng.normal(0, 0.1, 200),
                  "y": gt.planar[i, 1] + rng.normal(0, 0.1, 200), "yaw": rng.normal(0, 0.1, 200),
                  "weight": np.full(200, 1 / 200)} for i in range(0, 400, 40)]
    accepted = np.arange(400) % 7 != 0
    matches = [{"stamp_ns": int(t[i]), "x": gt.planar[i, 0], "y": gt.planar[i, 1], "yaw": gt.planar[i, 2],
                "accepted": bool(accepted[i]), "reason": None if accepted[i] else ("fitness" if i % 2 else "degenerate"),
                "fitness": 0.9 if accepted[i] else 0.2} for i in range(400)]
    evaluations = {name: evaluate_trajectory(gt, est) for name, est in estimates.items()}
    index = write_report(tmp_path / "d", groundtruth=gt, estimates=estimates, evaluations=evaluations, grid=grid,
                         title="diagnostics", config={"methods": {"ekf": {"method": "ekf"}}},
                         timings={"ekf": {"median_update_ms": 0.1, "p99_update_ms": 0.5,
                                          "method": {"median_filter_update_ms": 20.0, "p99_filter_update_ms": 40.0}}},
                         diagnostics={"ekf": {"particle_snapshots": snapshots}, "fg-online": {"scan_matches": matches}})
    parser = _MetricsTable()
    parser.feed(index.read_text())
    assert {"fig-particles-ekf", "fig-matches-fg-online", "fig-covariance"} <= parser.ids
    results = json.loads((tmp_path / "d" / "results.json").read_text())
    summary = results["diagnostics"]["fg-online"]["scan_matches"]
    assert summary["accepted"] == int(accepted.sum()) and summary["rejected"] == 400 - int(accepted.sum())
    assert sum(summary["rejected_by_reason"].values()) == summary["rejected"]
    assert results["diagnostics"]["ekf"]["particle_snapshots"] == 10
    assert "scan matches accepted" in index.read_text()
    assert "filter update: " in index.read_text()  # MCL-like methods: their own per-filter-update figure too
    assert_numbers_equal_json(parser, results)


def test_trajectory_plot_draws_grid_at_its_origin_and_resolution():
    from fgloc.eval.plot import _pyplot, grid_image, plot_trajectories

    gt, estimates, grid = _case()
    plt = _pyplot()
    fig, ax = plt.subplots()
    plot_trajectories(ax, estimates, grid, gt)
    image = ax.images[0]
    assert tuple(image.get_extent()) == pytest.approx((0.0, 6.0, 0.5, 4.5))
    assert image.origin == "lower"
    assert grid_image(grid)[0, 5] == 0.0 and grid_image(grid)[1, 5] == 1.0  # row 0 (lowest y) occupied
    plt.close(fig)


def test_scan_matches_in_the_graphs_own_layout():
    from fgloc.eval.results import scan_matches_of

    flat = {"stamp_ns": np.arange(5, dtype=np.int64), "x": np.zeros(5), "y": np.ones(5), "yaw": np.zeros(5),
            "accepted": np.array([1, 1, 0, 1, 0], bool), "reason": np.array(["ok", "ok", "fitness", "ok", "init"]),
            "fitness": np.array([0.9, 0.8, 0.1, 0.9, np.nan]), "converged_stamp_ns": np.array([3], np.int64)}
    matches = scan_matches_of(flat)
    assert matches is not None and "converged_stamp_ns" not in matches
    assert list(matches["reason"][~matches["accepted"]]) == ["fitness", "init"]
    assert scan_matches_of({"particle_snapshots": []}) is None


# ---------------------------------------------------------------- health status along the path
def _status_case():
    """ekf: ok 0-9.9 s, degraded 10-14.9 s ('position std ...'), a 3 s gap without poses,
    lost from 18 s to the end ('no scan for ...' then 'position std ...'); fg-batch all ok."""
    gt, estimates, grid = _case()
    t = estimates["ekf"].stamps_ns  # 400 poses 0.1 s apart
    keep = np.r_[0:150, 180:400]  # no pose in [15.0, 18.0) s
    estimates["ekf"] = Trajectory(t[keep], estimates["ekf"].poses[keep])
    status = []
    for i in keep:
        if i < 100:
            status.append((int(t[i]), "ok", ""))
        elif i < 150:
            status.append((int(t[i]), "degraded", f"position std {0.1 + i / 1000:.2f} m > 0.1 m"))
        elif i < 190:
            status.append((int(t[i]), "lost", "no scan for 3.1 s"))
        else:
            status.append((int(t[i]), "lost", f"position std {1 + i / 100:.2f} m > 1 m"))
    return gt, estimates, grid, {"ekf": status, "fg-batch": [(int(s), "ok", "") for s in t]}


def test_report_health_status_summary_and_figures(tmp_path):
    gt, estimates, grid, statuses = _status_case()
    evaluations = {name: evaluate_trajectory(gt, est) for name, est in estimates.items()}
    index = write_report(tmp_path / "h", groundtruth=gt, estimates=estimates, evaluations=evaluations, grid=grid,
                         title="health", config={}, timings=None, statuses=statuses)
    results = json.loads((tmp_path / "h" / "results.json").read_text())
    h = results["health"]["methods"]["ekf"]
    assert h["poses"] == 370
    assert h["states"]["ok"]["poses"] == 100 and h["states"]["degraded"]["poses"] == 50 and h["states"]["lost"]["poses"] == 220
    assert h["states"]["ok"]["time_s"] == pytest.approx(10.0)
    assert h["states"]["degraded"]["time_s"] == pytest.approx(4.9)  # the interval over the gap is not held
    assert h["states"]["lost"]["time_s"] == pytest.approx(21.9)
    assert h["no_pose_s"] == pytest.approx(3.1)
    assert h["changes"] == 2
    assert [(r["status"], r["reason"], r["poses"]) for r in h["reasons"]] == [
        ("lost", "position std", 210), ("degraded", "position std", 50), ("lost", "no scan for", 10)]
    assert [(st["status"], st["start_s"], st["end_s"], st["poses"], st["reason"]) for st in h["stretches"]] == [
        ("degraded", pytest.approx(10.0), pytest.approx(18.0), 50, "position std"),
        ("lost", pytest.approx(18.0), pytest.approx(39.9), 220, "position std")]
    ok = results["health"]["methods"]["fg-batch"]
    assert ok["states"]["ok"]["share"] == 1.0 and ok["stretches"] == [] and ok["changes"] == 0
    parser = _MetricsTable()
    parser.feed(index.read_text())
    assert {"status-table", "status-stretches", "fig-health-path", "fig-health-time"} <= parser.ids
    assert parser.images == 6  # the four of test_report_html_table_equals_json, the status along the path and over time
    assert_numbers_equal_json(parser, results)
    status_paths = {path for path, *_ in parser.numbers if path.startswith("health.")}
    assert "health.methods.ekf.states.lost.time_s" in status_paths and "health.methods.ekf.stretches.1.duration_s" in status_paths
    assert "no scan for" in index.read_text()
    md = (tmp_path / "h" / "summary.md").read_text()
    assert "| ekf | 27.0 % (10.0 s) | 13.5 % (4.9 s) | 59.5 % (21.9 s) | 2 |" in md


def test_report_takes_status_csv_beside_the_tum(tmp_path):
    from fgloc.estimators.base import RunResult
    from fgloc.api import write_status
    from fgloc.io.status import read_statuses_beside

    gt, estimates, grid, statuses = _status_case()
    out = tmp_path / "c"
    out.mkdir()
    run = RunResult(estimates["ekf"], None, {}, status=statuses["ekf"])
    write_status(run, out / "ekf.status.csv")
    (out / "fg-batch.status.csv").write_text("time,what\n1,ok\n")  # malformed: skipped with a warning
    statuses = read_statuses_beside(out, estimates)
    write_report(out, groundtruth=gt, estimates=estimates, evaluations=None, grid=grid, title="csv", config={}, timings=None,
                 statuses=statuses)
    results = json.loads((out / "results.json").read_text())
    assert list(results["health"]["methods"]) == ["ekf"]
    assert results["health"]["methods"]["ekf"]["states"]["lost"]["poses"] == 220
    assert results["health"]["methods"]["ekf"]["reasons"][2]["reason"] == "no scan for"


def test_reason_kind_groups_without_numbers():
    from fgloc.eval.health import reason_kind

    assert reason_kind("position std 0.13 m > 0.1 m") == "position std"
    assert reason_kind("no scan for 5.1 s") == "no scan for"
    assert reason_kind("covariance not finite") == "covariance not finite"
    assert reason_kind("scan match rejected (match 0.24 m / 8.2 deg off the prediction)") == "scan match rejected"
    assert reason_kind("") == "unspecified"
    assert reason_kind("-3 dB") == "-3 dB"


def test_compare_report_shows_a_lidar_blackout_along_the_path(tmp_path):
    """End to end: `compare` on a bag with a 4 s lidar blackout; the fg status written beside the
    TUM reaches the report as a degraded stretch right after the blackout."""
    from fgloc import api
    from fgloc.io.mapfile import write_map
    from fgloc.sim import faults as F
    from fgloc.sim import simulate_records
    from fgloc.sim.world import get_world, world_map

    sim = F.lidar_blackout(simulate_records(world="office", route="straight", seed=2), 4.0, 4.0)
    F.write_fault(tmp_path / "run", sim)
    write_map(world_map(get_world("office")), tmp_path / "run" / "map.yaml")
    res = api.compare(tmp_path / "run" / "bag", tmp_path / "rep", methods=["odom", "fg-online"],
                      map_yaml=tmp_path / "run" / "map.yaml", groundtruth=tmp_path / "run" / "groundtruth.tum",
                      initial_pose=tuple(sim.truth["start_pose_map"]))
    results = json.loads((tmp_path / "rep" / "results.json").read_text())
    fg = results["health"]["methods"]["fg-online"]
    assert fg["no_pose_s"] == pytest.approx(4.1, abs=0.15)
    gap = [st for st in fg["stretches"] if st["reason"] == "no scan for"]
    assert len(gap) == 1 and gap[0]["status"] == "degraded" and gap[0]["start_s"] == pytest.approx(8.0, abs=0.2)
    assert fg["states"]["ok"]["share"] > 0.85
    parser = _MetricsTable()
    parser.feed(res.index.read_text())
    assert {"fig-health-path", "status-table"} <= parser.ids
    assert_numbers_equal_json(parser, results)
