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
        self.inside = False
        self.rows: list[list[str]] = []
        self.cell: list[str] | None = None
        self.images = 0

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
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
        if tag == "table":
            self.inside = False
        elif self.inside and tag in ("td", "th") and self.cell is not None:
            self.rows[-1].append("".join(self.cell).strip())
            self.cell = None

    def handle_data(self, data):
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
    assert parser.images == 3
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


def test_report_without_groundtruth_still_draws(tmp_path):
    _, estimates, _ = _case()
    index = write_report(tmp_path / "r", groundtruth=None, estimates=estimates, evaluations=None, grid=None,
                         title="mapless", config={}, timings=None)
    parser = _MetricsTable()
    parser.feed(index.read_text())
    assert parser.images == 1 and parser.rows == []
    results = json.loads((tmp_path / "r" / "results.json").read_text())
    assert results["evaluations"] == {} and results["estimates"]["ekf"]["poses"] == 400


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
