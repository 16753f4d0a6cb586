"""The report's latency plot (per-update time over the run, median and p99 marked) and the
health of methods without a covariance (unknown, not ok)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fgloc.eval.health import health_summary, unknown_without_covariance
from fgloc.eval.latency import latency_series
from fgloc.eval.plot import _pyplot, plot_latency
from fgloc.eval.report import write_report
from test_report import _MetricsTable, _case, assert_numbers_equal_json

S = 1_000_000_000


def test_latency_series_median_p99_and_times():
    stamps = 10 * S + np.arange(200, dtype=np.int64) * S // 10
    ms = np.r_[np.full(198, 2.0), 50.0, 80.0]
    s = latency_series(stamps, ms, origin_ns=10 * S)
    assert s.t_s[0] == 0.0 and s.t_s[-1] == pytest.approx(19.9)
    assert s.median_ms == 2.0 and s.max_ms == 80.0
    assert s.p99_ms == pytest.approx(np.percentile(ms, 99))  # 2.0 + 0.01 * 48: between the bulk and the spikes
    assert 2.0 < s.p99_ms < 50.0
    assert s.to_dict() == {"updates": 200, "median_ms": 2.0, "p99_ms": s.p99_ms, "max_ms": 80.0}
    with pytest.raises(ValueError, match="199 update stamps for 200"):
        latency_series(stamps[:-1], ms)


def test_plot_latency_marks_median_and_p99():
    plt = _pyplot()
    fig, ax = plt.subplots()
    a = latency_series(np.arange(100) * S // 10, np.linspace(1.0, 3.0, 100))
    b = latency_series(np.arange(50) * S // 5, np.full(50, 400.0))
    plot_latency(ax, {"fast": a, "slow": b}, {"fast": "#1f77b4", "slow": "#d62728"})
    flat = [line for line in ax.get_lines() if len(set(line.get_ydata())) == 1 and len(line.get_ydata()) == 2]
    levels = sorted(float(line.get_ydata()[0]) for line in flat)
    assert levels == pytest.approx(sorted([a.median_ms, a.p99_ms, b.median_ms, b.p99_ms]))
    assert ax.get_yscale() == "log"  # 1 ms against 400 ms
    assert "median 2 / p99 2.98 ms" in ax.get_legend().get_texts()[0].get_text()
    plt.close(fig)


def test_unknown_health_without_covariance():
    t = np.arange(100, dtype=np.int64) * S // 10
    own = [(int(x), "ok", "") for x in t[:60]] + [(int(x), "degraded", "no scan for 1.5 s") for x in t[60:]]
    marked = unknown_without_covariance(own)
    h = health_summary(t, marked, 0)
    assert h["states"]["unknown"]["poses"] == 60 and h["states"]["ok"]["poses"] == 0
    assert h["states"]["degraded"]["poses"] == 40  # what the monitor did see (an input gap) stays
    assert [st["status"] for st in h["stretches"]] == ["degraded"]  # unknown is no stretch "not ok"
    assert [r["reason"] for r in h["reasons"]] == ["no scan for"]
    assert "unknown" not in health_summary(t, own, 0)["states"]


def test_report_draws_latency_and_unknown(tmp_path):
    gt, estimates, grid = _case()
    statuses = {"ekf": [(int(x), "ok", "") for x in estimates["ekf"].stamps_ns]}
    statuses["ekf"] = unknown_without_covariance(statuses["ekf"])
    statuses["fg-batch"] = [(int(x), "ok", "") for x in estimates["fg-batch"].stamps_ns]
    t = estimates["ekf"].stamps_ns
    latencies = {"ekf": latency_series(t, np.full(len(t), 5.0), int(gt.stamps_ns[0])),
                 "fg-batch": latency_series(t, np.linspace(1, 2, len(t)), int(gt.stamps_ns[0]))}
    index = write_report(tmp_path / "l", groundtruth=gt, estimates=estimates, evaluations=None, grid=grid, title="lat",
                         config={}, timings=None, statuses=statuses, latencies=latencies)
    results = json.loads((tmp_path / "l" / "results.json").read_text())
    assert results["latency"]["ekf"] == {"updates": 400, "median_ms": 5.0, "p99_ms": 5.0, "max_ms": 5.0}
    assert results["latency"]["fg-batch"]["p99_ms"] == pytest.approx(np.percentile(np.linspace(1, 2, 400), 99))
    assert results["health"]["methods"]["ekf"]["states"]["unknown"]["share"] == 1.0
    assert "unknown" not in results["health"]["methods"]["fg-batch"]["states"]
    parser = _MetricsTable()
    parser.feed(index.read_text())
    assert "fig-latency" in parser.ids
    assert_numbers_equal_json(parser, results)
    assert "health.methods.ekf.states.unknown.share" in {p for p, *_ in parser.numbers}
    md = (tmp_path / "l" / "summary.md").read_text()
    assert "| method | ok | degraded | lost | unknown | changes |" in md
    assert "| ekf | 0.0 % (0.0 s) | 0.0 % (0.0 s) | 0.0 % (0.0 s) | 100.0 % (39.9 s) | 0 |" in md


def test_compare_odometry_health_unknown_and_latency(tmp_path):
    """End to end: dead reckoning (no covariance) is 'unknown' in the report, not 'ok'; the EKF
    (a covariance) is judged; each method's latency equals its TIMING.json figures."""
    from fgloc import api
    from fgloc.sim import simulate

    sim = simulate(tmp_path / "sim", world="office", route="straight", seed=1)
    res = api.compare(sim.bag, tmp_path / "rep", methods=["odom", "ekf"], groundtruth=sim.groundtruth_tum)
    results = json.loads((tmp_path / "rep" / "results.json").read_text())
    odom = results["health"]["methods"]["odom"]["states"]
    assert odom["unknown"]["share"] > 0.95 and odom["ok"]["poses"] == 0
    ekf = results["health"]["methods"]["ekf"]["states"]
    assert "unknown" not in ekf and ekf["ok"]["poses"] + ekf["degraded"]["poses"] + ekf["lost"]["poses"] > 0
    for method in ("odom", "ekf"):
        timing = json.loads((tmp_path / "rep" / f"{method}.timing.json").read_text())
        lat = results["latency"][method]
        assert lat["updates"] == timing["updates"] > 100
        assert lat["median_ms"] == pytest.approx(timing["median_update_ms"])
        assert lat["p99_ms"] == pytest.approx(timing["p99_update_ms"])
    parser = _MetricsTable()
    parser.feed(res.index.read_text())
    assert {"fig-latency", "status-table"} <= parser.ids
    assert "unknown" in (tmp_path / "rep" / "summary.md").read_text()
