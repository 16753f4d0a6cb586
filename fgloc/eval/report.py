"""The comparison report: OUT_DIR/index.html (self-contained, figures embedded as base64 PNG),
OUT_DIR/summary.md (the same table as markdown) and OUT_DIR/results.json. Everything shown is
computed beforehand into one document (`fgloc.eval.results.report_results`: evaluations,
agreement, health, latency, diagnostics); this module only prints and draws it. The HTML table
and summary.md print the JSON numbers through the same `table.display_number`, so they agree to
the printed precision.

Health status (ok / degraded / lost / unknown + reason per pose, as RunResult.status holds it;
`fgloc.io.status.read_statuses_beside` reads the EST.status.csv files) is summarised per method
under `health` in results.json and drawn along each path and over time; per-update latency
(`fgloc.eval.latency`) is drawn over the run with its median and p99."""

from __future__ import annotations

import base64
import html
import json
import logging
import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from fgloc.eval.health import STATES, Status, status_levels
from fgloc.eval.latency import LatencySeries
from fgloc.eval.metrics import BOUNDS, TrajectoryEvaluation
from fgloc.eval.plot import (
    STATUS_COLOURS,
    _pyplot, figure_png, method_colours, plot_covariance_ellipses, plot_error_cdf, plot_errors_over_distance,
    plot_errors_over_time, plot_particle_snapshot, plot_scan_matches, plot_trajectories,
    plot_latency,
    plot_status_path,
    plot_status_time,
)
from fgloc.eval.relations import RelationsEvaluation
from fgloc.eval.results import report_origin_ns, report_results, scan_matches_of
from fgloc.eval.table import PAPER_COLUMNS, comparison_rows, display_number, format_comparison_table, lookup
from fgloc.io.atomic import atomic_path
from fgloc.maps.grid import OccupancyGrid
from fgloc.types import Trajectory

__all__ = ["write_report"]

log = logging.getLogger(__name__)

_CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", sans-serif; margin: 1.5em auto; max-width: 1250px;
       color: #222; line-height: 1.45; padding: 0 1em; background: #fff; }
h1 { font-size: 1.6em; margin-bottom: 0.2em; } h2 { font-size: 1.25em; margin-top: 1.8em; border-bottom: 1px solid #ddd; }
h3 { font-size: 1.02em; margin: 1.2em 0 0.3em; }
table { border-collapse: collapse; font-size: 0.88em; margin: 0.6em 0; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.55em; } th { background: #f3f3f3; font-weight: 600; }
td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
tr.best td { background: #eef8ee; font-weight: 600; }
img { max-width: 100%; border: 1px solid #eee; }
pre { background: #f7f7f7; padding: 0.8em; overflow-x: auto; font-size: 0.8em; max-height: 30em; }
.meta { color: #555; font-size: 0.9em; }
.headline { background: #f4f8fc; border: 1px solid #c9d9ea; border-radius: 6px; padding: 0.8em 1.2em; margin: 1em 0; }
.headline .big { font-size: 1.35em; font-weight: 600; margin: 0 0 0.3em; }
.headline ul { margin: 0.3em 0; padding-left: 1.3em; }
.warn { color: #a33; }
nav a { margin-right: 1em; font-size: 0.9em; }
details { margin: 0.4em 0; } summary { cursor: pointer; font-weight: 600; }
.wide { overflow-x: auto; max-width: 100%; }
.grid2 { display: grid; grid-template-columns: 1fr 1fr; gap: 1em; align-items: start; }
"""


def _timing_cell(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return "" if value is None else str(value)


def _img(png: bytes, alt: str) -> str:
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{base64.b64encode(png).decode()}">'




def _flat(prefix: str, value: Any) -> dict[str, Any]:
    """{'a': {'b': 1}} -> {'a.b': 1} (timing documents hold the method's own figures nested)."""
    if isinstance(value, Mapping):
        out: dict[str, Any] = {}
        for k, v in value.items():
            out.update(_flat(f"{prefix}.{k}" if prefix else str(k), v))
        return out
    return {prefix: value}


def _num(results: Mapping[str, Any], path: str, decimals: int, scale: float = 1.0, *, tag: str = "td", suffix: str = "") -> str:
    """A number of results.json, printed through display_number and tagged with its path (the
    test reads every data-path back and compares it with results.json)."""
    try:
        value = lookup(results, path)
    except (KeyError, IndexError, TypeError):
        value = None
    text = display_number(value, decimals, scale) if not isinstance(value, bool) else str(value)
    cls = ' class="num"' if tag == "td" else ""
    return (f'<{tag}{cls} data-path="{html.escape(path)}" data-decimals="{decimals}" data-scale="{scale:g}">'
            f"{html.escape(text)}</{tag}>{suffix}")


def _pose_at(trajectory: Trajectory, stamp_ns: int) -> tuple[float, float, float] | None:
    """The trajectory's planar pose nearest to `stamp_ns` (for drawing)."""
    if not len(trajectory):
        return None
    i = int(np.clip(np.searchsorted(trajectory.stamps_ns, stamp_ns), 0, len(trajectory) - 1))
    T = trajectory.poses[i]
    return float(T[0, 3]), float(T[1, 3]), float(np.arctan2(T[1, 0], T[0, 0]))


def _figures(groundtruth, estimates, evaluations, grid, diagnostics, statuses=None, origin_ns=0, latencies=None) -> list[tuple[str, str, bytes]]:
    """(section id, caption, PNG) of every figure the data allows."""
    plt = _pyplot()
    colours = method_colours(estimates)
    figures = []
    fig, ax = plt.subplots(figsize=(8, 6.5))
    plot_trajectories(ax, estimates, grid, groundtruth, colours)
    ax.set_title("trajectories" + (" over the map" if grid is not None else ""))
    figures.append(("fig-trajectories", "Trajectories of all methods" + (" over the map" if grid is not None else ""), figure_png(fig)))
    if evaluations:
        fig, (a, b) = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
        plot_errors_over_time(a, b, evaluations, colours)
        figures.append(("fig-error-time", "Position and heading error against time", figure_png(fig)))
        fig, (a, b) = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
        plot_errors_over_distance(a, b, evaluations, colours)
        figures.append(("fig-error-distance", "Position and heading error against distance travelled", figure_png(fig)))
        fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8))
        plot_error_cdf(a, b, evaluations, colours, BOUNDS)
        figures.append(("fig-cdf", "Error CDFs (dotted: the success bounds)", figure_png(fig)))
    with_cov = [name for name, t in estimates.items() if t.covariance is not None and len(t)]
    if with_cov:
        cols = min(3, len(with_cov))
        rows = -(-len(with_cov) // cols)
        fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 4.2 * rows), squeeze=False)
        for ax, name in zip(axes.ravel(), with_cov):
            scale = plot_covariance_ellipses(ax, estimates[name], grid, groundtruth=groundtruth, colour=colours[name])
            ax.set_title(f"{name}: 3-sigma" + (f" x {scale:g}" if scale != 1.0 else ""), fontsize="medium")
            ax.tick_params(labelsize="x-small")
        for ax in axes.ravel()[len(with_cov):]:
            ax.axis("off")
        figures.append(("fig-covariance", "Covariance ellipses (x-y, 3-sigma) at intervals along each path", figure_png(fig)))
    with_status = [name for name in estimates if (statuses or {}).get(name) and len(estimates[name])]
    if with_status:
        levels = {name: status_levels(estimates[name], statuses[name]) for name in with_status}
        cols = min(3, len(with_status))
        rows = -(-len(with_status) // cols)
        fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 4.2 * rows), squeeze=False)
        for ax, name in zip(axes.ravel(), with_status):
            plot_status_path(ax, estimates[name], levels[name], grid, groundtruth)
            ax.set_title(f"{name}: health status along the path", fontsize="medium")
            ax.tick_params(labelsize="x-small")
        for ax in axes.ravel()[len(with_status):]:
            ax.axis("off")
        figures.append(("fig-health-path", "Health status along each path (green ok, orange degraded, red lost, grey unknown, "
                        "thin grey across a time without poses; a circle where a stretch not ok begins)", figure_png(fig)))
        fig, ax = plt.subplots(figsize=(9, 0.6 + 0.45 * len(with_status)))
        plot_status_time(ax, estimates, levels, origin_ns)
        figures.append(("fig-health-time", "Health status over time (white: no pose)", figure_png(fig)))
    if latencies:
        fig, ax = plt.subplots(figsize=(9, 4.2))
        plot_latency(ax, latencies, colours)
        figures.append(("fig-latency", "Time per update over the run (dashed: median, dotted: p99)", figure_png(fig)))
    for name, diag in diagnostics.items():
        snapshots = diag.get("particle_snapshots") or []
        if snapshots:
            pick = np.unique(np.linspace(0, len(snapshots) - 1, min(8, len(snapshots))).astype(int))
            cols = min(4, len(pick))
            rows = -(-len(pick) // cols)
            fig, axes = plt.subplots(rows, cols, figsize=(3.3 * cols, 3.3 * rows), squeeze=False)
            t0 = snapshots[0]["stamp_ns"]
            for ax, i in zip(axes.ravel(), pick):
                snap = snapshots[i]
                truth = _pose_at(groundtruth, snap["stamp_ns"]) if groundtruth is not None else None
                est = _pose_at(estimates[name], snap["stamp_ns"]) if name in estimates else None
                plot_particle_snapshot(ax, snap, grid, truth_xy=None if truth is None else truth[:2], estimate_pose=est)
                ax.set_title(f"t = {(snap['stamp_ns'] - t0) / 1e9:.1f} s, {snap.get('particles', len(snap['x']))} particles",
                             fontsize="small")
            for ax in axes.ravel()[len(pick):]:
                ax.axis("off")
            figures.append((f"fig-particles-{name}", f"{name}: particle clouds (colour: weight; black +: ground truth; "
                            "red arrow: the estimate)", figure_png(fig)))
        matches = scan_matches_of(diag)
        if matches is not None:
            fig, (a, b) = plt.subplots(2, 1, figsize=(8, 8.5), gridspec_kw={"height_ratios": [3, 1]})
            plot_scan_matches(a, b, matches, grid, estimates.get(name))
            a.set_title(f"{name}: scan-to-map matches along the path")
            figures.append((f"fig-matches-{name}", f"{name}: scan matches accepted / rejected along the path", figure_png(fig)))
    return figures


def _table(headers: list[str], rows: list[str], table_id: str = "") -> str:
    ident = f' id="{table_id}"' if table_id else ""
    return (f'<div class="wide"><table{ident}><thead><tr>' + "".join(f"<th>{html.escape(h)}</th>" for h in headers) + "</tr></thead><tbody>"
            + "".join(rows) + "</tbody></table></div>")


def write_report(
    out_dir: str | Path,
    *,
    groundtruth: Trajectory | None,
    estimates: Mapping[str, Trajectory],
    evaluations: Mapping[str, TrajectoryEvaluation] | None,
    grid: OccupancyGrid | None,
    title: str,
    config: Mapping[str, Any],
    timings: Mapping[str, Mapping[str, Any]] | None,
    relations: Mapping[str, RelationsEvaluation] | None = None,
    diagnostics: Mapping[str, Mapping[str, Any]] | None = None,
    statuses: Mapping[str, Status] | None = None,
    latencies: Mapping[str, LatencySeries] | None = None,
) -> Path:
    """Write index.html, summary.md and results.json into `out_dir`; returns the HTML path.

    `diagnostics` maps a method label to its RunResult.diagnostics (MCL particle snapshots,
    the factor graph's scan matches); the covariance ellipses come from the estimates'
    covariance. `statuses` maps a label to its status rows ((stamp_ns, status, reason) per
    pose: RunResult.status, or `fgloc.io.status.read_statuses_beside`); `latencies` maps a
    label to its per-update times (`fgloc.eval.latency.latency_series`). Every number of the
    HTML is a results.json number (its `data-path`)."""
    out_dir = Path(out_dir)
    evaluations = dict(evaluations or {})
    diagnostics = {k: dict(v) for k, v in (diagnostics or {}).items() if v}
    statuses = {k: list(v) for k, v in (statuses or {}).items() if v}
    latencies = {k: v for k, v in (latencies or {}).items() if len(v.update_ms)}
    origin_ns = report_origin_ns(groundtruth, estimates)
    results = report_results(title=title, groundtruth=groundtruth, estimates=estimates, evaluations=evaluations,
                             relations=relations, config=config, timings=timings, diagnostics=diagnostics,
                             statuses=statuses, latencies=latencies)
    health = results["health"]["methods"]
    generated, env, eval_dicts, agreement = results["generated"], results["versions"], results["evaluations"], results["agreement"]
    names = list(estimates)
    timings = results["timings"]
    head = results["headline"]

    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8"><meta name="viewport" content="width=device-width">',
        f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
        f'<p class="meta">generated {generated} &middot; methods: {html.escape(", ".join(names) or "none")} &middot; '
        f"ground truth: {'yes, ' + str(len(groundtruth)) + ' poses' if groundtruth is not None else 'none'} &middot; "
        f"map: {'%d x %d cells at %g m' % (grid.width, grid.height, grid.resolution) if grid is not None else 'none'} &middot; "
        + " ".join(f"{html.escape(k)} {html.escape(env[k])}" for k in ("fgloc", "gtsam", "numpy")) + "</p>",
    ]
    # ---------------------------------------------------------------- the first screen
    parts.append('<div class="headline" id="headline">')
    if head is not None:
        best = head["best"]
        def cost(name: str) -> str:
            if name not in timings:
                return ""
            own = ""
            if (timings[name].get("method") or {}).get("median_filter_update_ms") is not None:
                own = (" (filter update: " + _num(results, f"timings.{name}.method.median_filter_update_ms", 2, tag="span")
                       + " ms median / " + _num(results, f"timings.{name}.method.p99_filter_update_ms", 2, tag="span") + " ms p99)")
            return (", " + _num(results, f"timings.{name}.median_update_ms", 2, tag="span") + " ms median / "
                    + _num(results, f"timings.{name}.p99_update_ms", 2, tag="span") + " ms p99 per update" + own)

        parts.append(f'<p class="big">Best: {html.escape(best)}, ATE RMSE '
                     + _num(results, "headline.ate_rmse_m", 4, tag="span") + " m, "
                     + _num(results, f"evaluations.{best}.success.strict.position", 1, 100.0, tag="span")
                     + " % of positions within 0.05 m</p>"
                     + f"<p>{html.escape(best)}" + cost(best) + ". The others, by ATE RMSE:</p><ul>")
        for other in sorted(head["ratio_to_best"], key=lambda m: head["ratio_to_best"][m] or math.inf):
            parts.append(f"<li><b>{html.escape(other)}</b>: " + _num(results, f"headline.ratio_to_best.{other}", 2, tag="span")
                         + f" x the error of {html.escape(best)} (ATE RMSE "
                         + _num(results, f"evaluations.{other}.ate_m.rmse", 4, tag="span") + " m, "
                         + _num(results, f"evaluations.{other}.success.strict.position", 1, 100.0, tag="span")
                         + " % within 0.05 m)" + cost(other) + "</li>")
        parts.append("</ul>")
    elif agreement:
        pairs = [(a, b) for a in names for b in names if a < b and results["agreement"][a][b]["position_rms_m"] is not None]
        parts.append('<p class="big">No ground truth: how far the methods are apart</p><ul>')
        for a, b in sorted(pairs, key=lambda p: results["agreement"][p[0]][p[1]]["position_rms_m"]):
            parts.append(f"<li>{html.escape(a)} vs {html.escape(b)}: "
                         + _num(results, f"agreement.{a}.{b}.position_rms_m", 3, tag="span") + " m RMS, "
                         + _num(results, f"agreement.{a}.{b}.heading_rms_deg", 2, tag="span") + " deg RMS</li>")
        parts.append("</ul>")
    else:
        parts.append('<p class="big">No ground truth: trajectories only.</p>')
    if timings and head is None:
        fastest = min(timings, key=lambda m: timings[m].get("median_update_ms") or math.inf)
        parts.append(f"<p>Fastest per update: {html.escape(fastest)}, median "
                     + _num(results, f"timings.{fastest}.median_update_ms", 3, tag="span") + " ms, p99 "
                     + _num(results, f"timings.{fastest}.p99_update_ms", 3, tag="span") + " ms.</p>")
    parts.append("</div>")
    parts.append("<nav>" + "".join(f'<a href="#{a}">{t}</a>' for a, t in (
        ("paper", "side by side"), ("agreement", "agreement"), ("health", "health"), ("timing", "timing"),
        ("figures", "figures"), ("config", "config"), ("versions", "versions"))) + "</nav>")

    # ---------------------------------------------------------------- the paper's table
    parts.append('<h2 id="paper">Side by side (the paper\'s table)</h2>')
    columns = [c for c in PAPER_COLUMNS if evaluations or not c.path.startswith("evaluations.")]
    rows = []
    for name in names:
        best_row = head is not None and name == head["best"]
        row_class = ' class="best"' if best_row else ""
        rows.append(f'<tr{row_class}><td class="label">{html.escape(name)}</td>'
                    + "".join(_num(results, c.path_for(name), c.decimals, c.scale) for c in columns) + "</tr>")
    parts.append(_table(["method"] + [c.header for c in columns], rows, "paper-table"))
    parts.append('<p class="meta">Success: share of scored estimates within the bound, position and heading apart as the '
                 "paper reports them (paper-style 0.10 m / 5 deg, strict 0.05 m / 2 deg). Time per update: one scan "
                 "cycle (the scan plus the odometry / IMU records since the previous one), measured in-process. Peak RSS "
                 "is the process's high-water mark after the method ran (the methods run one after another in one process).</p>")
    if evaluations:
        headers, rows_text = comparison_rows(evaluations)
        parts.append("<h3>All accuracy measures</h3>")
        parts.append('<div class="wide"><table id="metrics"><thead><tr>' + "".join(f"<th>{html.escape(h)}</th>" for h in headers)
                     + "</tr></thead><tbody>")
        for row in rows_text:
            cells = [f'<td class="method">{html.escape(row[0])}</td>'] + [f'<td class="num">{html.escape(c)}</td>' for c in row[1:]]
            parts.append("<tr>" + "".join(cells) + "</tr>")
        parts.append("</tbody></table></div>")
        parts.append('<p class="meta">RPE: translation RMSE over consecutive pairs 1 frame and 1 m of path apart. '
                     "Grubbs: outliers flagged by the iterative two-sided test (alpha 0.05) on position / heading errors; "
                     "the numbers above are raw, the screened ones are in results.json.</p>")
    if relations:
        parts.append("<h3>Freiburg relations</h3>")
        rows = []
        for name, rel in relations.items():
            rows.append(f"<tr><td>{html.escape(name)}</td><td>{rel.matched} / {rel.total}</td>"
                        + _num(results, f"relations.{name}.translation_m.mean", 4) + _num(results, f"relations.{name}.translation_m.std", 4)
                        + _num(results, f"relations.{name}.rotation_deg.mean", 3) + _num(results, f"relations.{name}.rotation_deg.std", 3) + "</tr>")
        parts.append(_table(["method", "matched", "translation mean m", "translation std m", "rotation mean deg", "rotation std deg"], rows))

    # ---------------------------------------------------------------- agreement between methods
    if agreement:
        parts.append('<h2 id="agreement">Agreement between methods</h2>')
        parts.append('<p class="meta">Position (and heading) difference of the row method\'s trajectory against the column '
                     "method's, interpolated at the row's stamps: RMS over the common stamps. Needs no ground truth. "
                     "Mapless methods without a start pose are drawn in their own odom frame.</p>")
        parts.append('<div class="grid2">')
        for key, unit, decimals, caption in (("position_rms_m", "m", 3, "position RMS [m]"), ("heading_rms_deg", "deg", 2, "heading RMS [deg]")):
            rows = []
            for a in names:
                cells = "".join(_num(results, f"agreement.{a}.{b}.{key}", decimals) if b != a else '<td class="num">&ndash;</td>' for b in names)
                rows.append(f"<tr><td>{html.escape(a)}</td>{cells}</tr>")
            parts.append("<div>" + f"<h3>{caption}</h3>" + _table(["row vs column"] + names, rows, f"agreement-{key}") + "</div>")
        parts.append("</div>")

    # ---------------------------------------------------------------- health
    parts.append('<h2 id="health">Health</h2>')
    rows = []
    for name in names:
        e = results["estimates"][name]
        scored = "" if name not in eval_dicts else (
            f'<td class="num">{eval_dicts[name]["scored"]} / {eval_dicts[name]["estimates"]}</td>')
        d = results["diagnostics"].get(name, {})
        notes = []
        if "scan_matches" in d:
            m = d["scan_matches"]
            why = ", ".join(f"{k} {v}" for k, v in m["rejected_by_reason"].items())
            notes.append(f"scan matches accepted {m['accepted']} / {m['total']}" + (f" (rejected: {why})" if why else ""))
        if "particle_snapshots" in d:
            notes.append(f"{d['particle_snapshots']} particle snapshots")
        cfg = (config.get("methods") or {}).get(name, {}) if isinstance(config, Mapping) else {}
        if isinstance(cfg, Mapping) and "filter_updates" in cfg:
            notes.append(f"{cfg['filter_updates']} filter updates, mean {cfg.get('mean_particles', 0):.0f} particles")
        if isinstance(cfg, Mapping) and isinstance(cfg.get("stats"), Mapping):
            notes.append(", ".join(f"{k} {v}" for k, v in cfg["stats"].items()))
        rows.append(f"<tr><td>{html.escape(name)}</td>" + _num(results, f"estimates.{name}.poses", 0)
                    + _num(results, f"estimates.{name}.duration_s", 1) + _num(results, f"estimates.{name}.path_length_m", 2)
                    + f"<td>{'yes' if e['covariance'] else 'no'}</td>" + scored
                    + f"<td>{html.escape('; '.join(notes))}</td></tr>")
    headers = ["method", "poses", "duration s", "path m", "covariance"] + (["scored"] if eval_dicts else []) + ["notes"]
    parts.append(_table(headers, rows, "health"))
    # the unknown state (no covariance, no status of the method's own) only when some method has it
    shown = [st for st in STATES if st != "unknown" or any("unknown" in h["states"] for h in health.values())]
    if health:
        parts.append("<h3>Health status (" + " / ".join(shown) + ")</h3>")
        rows = []
        for name, h in results["health"]["methods"].items():
            base = f"health.methods.{name}"
            reasons = "; ".join(
                f"{html.escape(r['status'])}: {html.escape(r['reason'])} "
                + _num(results, f"{base}.reasons.{i}.poses", 0, tag="span") + " poses, "
                + _num(results, f"{base}.reasons.{i}.time_s", 1, tag="span") + " s"
                for i, r in enumerate(h["reasons"]))
            rows.append(f"<tr><td>{html.escape(name)}</td>" + _num(results, f"{base}.poses", 0)
                        + "".join(_num(results, f"{base}.states.{st}.share", 1, 100.0) + _num(results, f"{base}.states.{st}.time_s", 1)
                                  for st in shown)
                        + _num(results, f"{base}.no_pose_s", 1) + _num(results, f"{base}.changes", 0)
                        + f"<td>{reasons}</td></tr>")
        parts.append(_table(["method", "poses"] + [f"{st} {unit}" for st in shown for unit in ("%", "s")] + ["no pose s",
                             "changes", "reasons (poses not ok)"], rows, "status-table"))
        rows = []
        for name, h in results["health"]["methods"].items():
            order = sorted(range(len(h["stretches"])), key=lambda i: -h["stretches"][i]["duration_s"])[:8]
            for i in sorted(order):
                st = h["stretches"][i]
                base = f"health.methods.{name}.stretches.{i}"
                rows.append(f"<tr><td>{html.escape(name)}</td>"
                            f'<td style="color:{STATUS_COLOURS.get(st["status"], "#333")}">{html.escape(st["status"])}</td>'
                            + _num(results, f"{base}.start_s", 1) + _num(results, f"{base}.end_s", 1)
                            + _num(results, f"{base}.duration_s", 1) + _num(results, f"{base}.poses", 0)
                            + f"<td>{html.escape(st['reason'])}</td></tr>")
        if rows:
            parts.append('<p class="meta">The longest stretches not ok of each method (up to 8, in time order; '
                         "seconds from the first ground-truth pose, or the first estimate without ground truth):</p>")
            parts.append(_table(["method", "status", "from s", "to s", "duration s", "poses", "reason"], rows, "status-stretches"))
        parts.append('<p class="meta">Status per pose: the method\'s own, or the runner\'s health monitor (xy position std > '
                     "0.10 m degraded, > 1 m lost; an input gap degrades the poses after it); unknown: the method has no "
                     "covariance and says nothing itself, so an ok would claim what nobody checked. Each pose holds its state "
                     "until the next pose; intervals longer than 1 s count as no pose. Reasons are grouped without their "
                     "numbers; the full reason of each pose is in the method's EST.status.csv.</p>")
    warnings = (config.get("input_warnings") if isinstance(config, Mapping) else None) or []
    if warnings:
        parts.append('<p class="warn">Input warnings: ' + html.escape("; ".join(map(str, warnings))) + "</p>")

    # ---------------------------------------------------------------- timing
    if timings:
        flat = {name: _flat("", t) for name, t in timings.items()}
        keys = sorted({k for t in flat.values() for k in t})
        parts.append('<h2 id="timing">Timing</h2>')
        rows = []
        for name in names if set(names) >= set(flat) else flat:
            t = flat.get(name, {})
            rows.append(f"<tr><td>{html.escape(name)}</td>" + "".join(
                f'<td class="num">{html.escape(_timing_cell(t.get(k)))}</td>' for k in keys) + "</tr>")
        parts.append(_table(["method"] + [k.replace("method.", "own: ") for k in keys], rows, "timing-table"))
        parts.append('<p class="meta">"own:" columns are the method\'s own figures (e.g. MCL per filter update, '
                     "which runs only after the robot moved update_min_d / update_min_a).</p>")

    # ---------------------------------------------------------------- figures
    parts.append('<h2 id="figures">Figures</h2>')
    for ident, caption, png in _figures(groundtruth, estimates, evaluations, grid, diagnostics, statuses, origin_ns, latencies):
        parts.append(f'<h3 id="{html.escape(ident)}">{html.escape(caption)}</h3>{_img(png, caption)}')

    # ---------------------------------------------------------------- reproducibility
    parts.append('<h2 id="config">Config in effect</h2>')
    method_cfgs = (results["config"].get("methods") or {}) if isinstance(results["config"], Mapping) else {}
    for name, cfg in method_cfgs.items():
        parts.append(f"<details><summary>{html.escape(name)}</summary><pre>"
                     + html.escape(json.dumps(cfg, indent=2, sort_keys=True)) + "</pre></details>")
    rest = {k: v for k, v in results["config"].items() if k != "methods"} if isinstance(results["config"], Mapping) else {}
    parts.append("<details open><summary>inputs</summary><pre>" + html.escape(json.dumps(rest, indent=2, sort_keys=True)) + "</pre></details>")
    parts.append('<h2 id="versions">Versions</h2><table>' + "".join(
        f"<tr><td>{html.escape(k)}</td><td>{html.escape(v)}</td></tr>" for k, v in env.items()) + "</table>")
    parts.append("</body></html>\n")

    # ---------------------------------------------------------------- summary.md
    summary = [f"# {title}", "", f"generated {generated}; " + ", ".join(f"{k} {env[k]}" for k in ("fgloc", "gtsam", "numpy")), ""]
    if head is not None:
        summary.append(f"**Best: {head['best']}**, ATE RMSE {display_number(head['ate_rmse_m'], 4)} m; "
                       + "; ".join(f"{o} {display_number(r, 1)} x" for o, r in head["ratio_to_best"].items()) + "\n")
    md_rows = [[name] + [display_number(_lookup_or_none(results, c.path_for(name)), c.decimals, c.scale) for c in columns] for name in names]
    summary.append("| " + " | ".join(["method"] + [c.header for c in columns]) + " |")
    summary.append("|" + "|".join(["---"] + ["---:"] * len(columns)) + "|")
    summary += ["| " + " | ".join(r) + " |" for r in md_rows]
    summary.append("")
    summary.append(format_comparison_table(evaluations, markdown=True) if evaluations else "No ground truth: trajectories only.\n")
    if health:
        summary += ["", "Health status, share of poses (time):", "",
                    "| method | " + " | ".join(shown) + " | changes |", "|---|" + "---:|" * (len(shown) + 1)]
        for name, h in results["health"]["methods"].items():
            state = lambda st: h["states"].get(st, {"share": 0.0, "time_s": 0.0})  # noqa: E731
            cells = [f"{display_number(state(st)['share'], 1, 100.0)} % ({display_number(state(st)['time_s'], 1)} s)"
                     for st in shown]
            summary.append(f"| {name} | " + " | ".join(cells) + f" | {h['changes']} |")
        summary.append("")

    out_dir.mkdir(parents=True, exist_ok=True)
    with atomic_path(out_dir / "results.json") as tmp:
        tmp.write_text(json.dumps(results, indent=2, allow_nan=False) + "\n")
    with atomic_path(out_dir / "summary.md") as tmp:
        tmp.write_text("\n".join(summary))
    index = out_dir / "index.html"
    with atomic_path(index) as tmp:
        tmp.write_text("\n".join(parts))
    return index


def _lookup_or_none(data: Mapping[str, Any], path: str) -> Any:
    try:
        return lookup(data, path)
    except (KeyError, IndexError, TypeError):
        return None
