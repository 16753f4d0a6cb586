"""The comparison report: OUT_DIR/index.html (self-contained, figures embedded as base64 PNG),
OUT_DIR/summary.md (the same table as markdown) and OUT_DIR/results.json (the evaluations'
to_dict()). The HTML table and summary.md print the JSON numbers through the same
`table.display_number`, so they agree to the printed precision."""

from __future__ import annotations

import base64
import html
import importlib
import json
import logging
import math
import platform
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Mapping

import numpy as np

import fgloc
from fgloc.eval.metrics import TrajectoryEvaluation
from fgloc.eval.plot import _pyplot, figure_png, plot_error_cdf, plot_errors_over_time, plot_trajectories
from fgloc.eval.relations import RelationsEvaluation
from fgloc.eval.table import comparison_rows, display_number, format_comparison_table
from fgloc.io.atomic import atomic_path
from fgloc.maps.grid import OccupancyGrid
from fgloc.types import Trajectory

__all__ = ["versions", "write_report"]

log = logging.getLogger(__name__)

_CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", sans-serif; margin: 2em auto; max-width: 1200px;
       color: #222; line-height: 1.45; padding: 0 1em; }
h1 { font-size: 1.6em; margin-bottom: 0.2em; } h2 { font-size: 1.2em; margin-top: 1.8em; border-bottom: 1px solid #ddd; }
table { border-collapse: collapse; font-size: 0.9em; margin: 0.8em 0; }
th, td { border: 1px solid #ccc; padding: 0.3em 0.6em; } th { background: #f3f3f3; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
img { max-width: 100%; border: 1px solid #eee; }
pre { background: #f7f7f7; padding: 0.8em; overflow-x: auto; font-size: 0.85em; }
.meta { color: #555; font-size: 0.9em; }
"""


def versions() -> dict[str, str]:
    """Versions of fgloc, Python, numpy and gtsam (if importable)."""
    out = {"fgloc": fgloc.__version__, "python": platform.python_version(), "numpy": np.__version__}
    for name in ("gtsam", "scipy", "matplotlib"):
        try:
            module = importlib.import_module(name)
            out[name] = str(getattr(module, "__version__", "unknown"))
        except Exception:  # noqa: BLE001 - an optional module may fail to import in many ways
            out[name] = "not importable"
    return out


def _json_ready(value: Any) -> Any:
    """NaN / inf -> None, numpy scalars -> Python, recursively (strict JSON)."""
    if isinstance(value, dict):
        return {str(k): _json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_ready(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Path):
        return str(value)
    return value


def _timing_cell(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return "" if value is None else str(value)


def _img(png: bytes, alt: str) -> str:
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{base64.b64encode(png).decode()}">'


def _figures(groundtruth, estimates, evaluations, grid) -> list[tuple[str, bytes]]:
    plt = _pyplot()
    figures = []
    fig, ax = plt.subplots(figsize=(8, 7))
    plot_trajectories(ax, estimates, grid, groundtruth)
    ax.set_title("trajectories" + (" over the map" if grid is not None else ""))
    figures.append(("Trajectories", figure_png(fig)))
    if evaluations:
        fig, (a, b) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
        plot_errors_over_time(a, b, evaluations)
        figures.append(("Position and heading error against time", figure_png(fig)))
        fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
        plot_error_cdf(a, b, evaluations)
        figures.append(("Error CDF", figure_png(fig)))
    return figures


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
) -> Path:
    """Write index.html, summary.md and results.json into `out_dir`; returns the HTML path."""
    out_dir = Path(out_dir)
    evaluations = dict(evaluations or {})
    generated = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")
    env = versions()
    results = _json_ready({
        "title": title,
        "generated": generated,
        "versions": env,
        "config": dict(config),
        "evaluations": {name: ev.to_dict() for name, ev in evaluations.items()},
        "relations": {name: ev.to_dict() for name, ev in (relations or {}).items()},
        "timings": dict(timings or {}),
        "estimates": {name: {"poses": len(t), "duration_s": t.duration_s, "path_length_m": t.path_length_m}
                      for name, t in estimates.items()},
    })

    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
        f'<p class="meta">generated {generated}; methods: {html.escape(", ".join(estimates) or "none")}; '
        f"ground truth: {'yes, ' + str(len(groundtruth)) + ' poses' if groundtruth is not None else 'none'}; "
        f"map: {'%d x %d cells at %g m' % (grid.width, grid.height, grid.resolution) if grid is not None else 'none'}</p>",
    ]
    if evaluations:
        headers, rows = comparison_rows(evaluations)
        parts.append("<h2>Metrics</h2>")
        parts.append('<table id="metrics"><thead><tr>' + "".join(f"<th>{html.escape(h)}</th>" for h in headers)
                     + "</tr></thead><tbody>")
        for row in rows:
            cells = [f'<td class="method">{html.escape(row[0])}</td>'] + [f'<td class="num">{html.escape(c)}</td>' for c in row[1:]]
            parts.append("<tr>" + "".join(cells) + "</tr>")
        parts.append("</tbody></table>")
        parts.append('<p class="meta">Success rates: share of scored estimates within the bound (paper-style '
                     "0.10 m / 5 deg, strict 0.05 m / 2 deg). RPE: translation RMSE over consecutive pairs "
                     "1 frame and 1 m of path apart. Grubbs: outliers flagged by the iterative two-sided test "
                     "(alpha 0.05) on position / heading errors; the numbers above are raw, the screened ones are "
                     "in results.json.</p>")
    elif not relations:
        parts.append("<p>No ground truth: trajectories only.</p>")
    if relations:
        parts.append("<h2>Freiburg relations</h2><table><tr><th>method</th><th>matched</th>"
                     "<th>translation mean m</th><th>translation std m</th><th>rotation mean deg</th>"
                     "<th>rotation std deg</th></tr>")
        for name, rel in relations.items():
            d = results["relations"][name]
            cells = [f"{rel.matched} / {rel.total}",
                     display_number(d["translation_m"]["mean"], 4), display_number(d["translation_m"]["std"], 4),
                     display_number(d["rotation_deg"]["mean"], 3), display_number(d["rotation_deg"]["std"], 3)]
            parts.append(f"<tr><td>{html.escape(name)}</td>" + "".join(f'<td class="num">{html.escape(c)}</td>' for c in cells) + "</tr>")
        parts.append("</table>")
    if timings:
        keys = sorted({k for t in timings.values() for k in t})
        parts.append("<h2>Timing</h2><table><tr><th>method</th>" + "".join(f"<th>{html.escape(k)}</th>" for k in keys) + "</tr>")
        for name, t in timings.items():
            parts.append(f"<tr><td>{html.escape(name)}</td>" + "".join(
                f'<td class="num">{html.escape(_timing_cell(t.get(k)))}</td>' for k in keys) + "</tr>")
        parts.append("</table>")
    parts.append("<h2>Figures</h2>")
    for caption, png in _figures(groundtruth, estimates, evaluations, grid):
        parts.append(f"<h3>{html.escape(caption)}</h3>{_img(png, caption)}")
    parts.append("<h2>Versions</h2><table>" + "".join(
        f"<tr><td>{html.escape(k)}</td><td>{html.escape(v)}</td></tr>" for k, v in env.items()) + "</table>")
    parts.append("<h2>Config in effect</h2><pre>" + html.escape(json.dumps(results["config"], indent=2, sort_keys=True)) + "</pre>")
    parts.append("</body></html>\n")

    summary = [f"# {title}", "", f"generated {generated}", ""]
    summary.append(format_comparison_table(evaluations, markdown=True) if evaluations else "No ground truth: trajectories only.\n")

    out_dir.mkdir(parents=True, exist_ok=True)
    with atomic_path(out_dir / "results.json") as tmp:
        tmp.write_text(json.dumps(results, indent=2, allow_nan=False) + "\n")
    with atomic_path(out_dir / "summary.md") as tmp:
        tmp.write_text("\n".join(summary))
    index = out_dir / "index.html"
    with atomic_path(index) as tmp:
        tmp.write_text("\n".join(parts))
    return index
