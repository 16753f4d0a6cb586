"""Plain-text and markdown tables of evaluations (pipe-friendly: no colour, no box drawing).

Every number shown goes through `display_number`, which the HTML report uses too, so a table
and `results.json` agree to the printed precision.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any, Mapping

from fgloc.eval.metrics import TrajectoryEvaluation
from fgloc.eval.relations import RelationsEvaluation

__all__ = [
    "COMPARISON_COLUMNS",
    "PAPER_COLUMNS",
    "ReportColumn",
    "Column",
    "comparison_rows",
    "display_number",
    "format_comparison_table",
    "format_table",
    "lookup",
]

log = logging.getLogger(__name__)


def display_number(value: float | int | None, decimals: int, scale: float = 1.0) -> str:
    """`value * scale` with `decimals` decimals; 'n/a' for None or NaN."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "n/a"
    if decimals == 0 and scale == 1.0 and isinstance(value, int):
        return str(value)
    return f"{value * scale:.{decimals}f}"


def lookup(data: Mapping[str, Any], path: str) -> Any:
    """`data['a']['b'][0]['c']` for path 'a.b.0.c' (a to_dict() result)."""
    node: Any = data
    for part in path.split("."):
        node = node[int(part)] if isinstance(node, list) else node[part]
    return node


@dataclass(frozen=True, slots=True)
class Column:
    header: str
    path: str  # into TrajectoryEvaluation.to_dict()
    decimals: int
    scale: float = 1.0  # 100 for shares shown as percent


COMPARISON_COLUMNS: tuple[Column, ...] = (
    Column("scored", "scored", 0),
    Column("pos<=0.10m %", "success.paper.position", 1, 100.0),
    Column("head<=5deg %", "success.paper.heading", 1, 100.0),
    Column("both(0.10m,5deg) %", "success.paper.both", 1, 100.0),
    Column("pos<=0.05m %", "success.strict.position", 1, 100.0),
    Column("head<=2deg %", "success.strict.heading", 1, 100.0),
    Column("both(0.05m,2deg) %", "success.strict.both", 1, 100.0),
    Column("mean pos err m", "mean_position_error_m", 4),
    Column("mean head err deg", "mean_heading_error_deg", 3),
    Column("ATE RMSE m", "ate_m.rmse", 4),
    Column("RPE 1 frame m", "rpe.0.translation_m.rmse", 4),
    Column("RPE 1 m, m", "rpe.1.translation_m.rmse", 4),
    Column("Grubbs pos/head", "", 0),
)


@dataclass(frozen=True, slots=True)
class ReportColumn:
    """A column of the report's side-by-side table: `path` into results.json with `{method}`
    standing for the row's method label."""

    header: str
    path: str
    decimals: int
    scale: float = 1.0

    def path_for(self, method: str) -> str:
        return self.path.replace("{method}", method)


# The paper's table, side by side: success at both bounds, mean errors, latency, whole run, memory.
PAPER_COLUMNS: tuple[ReportColumn, ...] = (
    ReportColumn("ATE RMSE m", "evaluations.{method}.ate_m.rmse", 4),
    ReportColumn("pos<=0.10m %", "evaluations.{method}.success.paper.position", 1, 100.0),
    ReportColumn("head<=5deg %", "evaluations.{method}.success.paper.heading", 1, 100.0),
    ReportColumn("pos<=0.05m %", "evaluations.{method}.success.strict.position", 1, 100.0),
    ReportColumn("head<=2deg %", "evaluations.{method}.success.strict.heading", 1, 100.0),
    ReportColumn("mean pos err m", "evaluations.{method}.mean_position_error_m", 4),
    ReportColumn("mean head err deg", "evaluations.{method}.mean_heading_error_deg", 3),
    ReportColumn("median ms / update", "timings.{method}.median_update_ms", 3),
    ReportColumn("p99 ms / update", "timings.{method}.p99_update_ms", 3),
    ReportColumn("whole run s", "timings.{method}.wall_s", 2),
    ReportColumn("real-time factor", "timings.{method}.realtime_factor", 1),
    ReportColumn("peak RSS MB", "timings.{method}.peak_rss_mb", 0),
)


def _cell(data: Mapping[str, Any], column: Column) -> str:
    if column.header == "Grubbs pos/head":
        g = data["grubbs"]
        return f"{g['position_flagged']}/{g['heading_flagged']}"
    try:
        value = lookup(data, column.path)
    except (KeyError, IndexError):
        return "n/a"
    return display_number(value, column.decimals, column.scale)


def comparison_rows(evaluations: Mapping[str, TrajectoryEvaluation]) -> tuple[list[str], list[list[str]]]:
    """Headers and one row of display strings per method (the method name first)."""
    headers = ["method"] + [c.header for c in COMPARISON_COLUMNS]
    rows = []
    for name, evaluation in evaluations.items():
        data = evaluation.to_dict()
        rows.append([name] + [_cell(data, c) for c in COMPARISON_COLUMNS])
    return headers, rows


def _render(headers: list[str], rows: list[list[str]], markdown: bool) -> str:
    if markdown:
        lines = ["| " + " | ".join(headers) + " |", "|" + "|".join(["---"] + ["---:"] * (len(headers) - 1)) + "|"]
        lines += ["| " + " | ".join(r) + " |" for r in rows]
        return "\n".join(lines) + "\n"
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(headers)]
    fmt = lambda cells: "  ".join(  # noqa: E731
        c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths))
    ).rstrip()
    return "\n".join([fmt(headers), fmt(["-" * w for w in widths])] + [fmt(r) for r in rows]) + "\n"


def format_comparison_table(evaluations: Mapping[str, TrajectoryEvaluation], *, markdown: bool = False) -> str:
    """The paper's metrics, one row per method."""
    headers, rows = comparison_rows(evaluations)
    return _render(headers, rows, markdown)


def _format_trajectory(ev: TrajectoryEvaluation) -> str:
    d = ev.to_dict()
    g = d["grubbs"]
    out = [
        f"estimates {ev.estimate_count}, scored {ev.scored}, not scored {ev.not_scored} "
        f"({ev.outside_span} outside the ground truth's span, {ev.in_gap} in gaps > {ev.max_gap_s} s)"
        + (", aligned at the start" if ev.align_start else ""),
        f"Grubbs (alpha {g['alpha']}): {g['position_flagged']} position and {g['heading_flagged']} heading outliers flagged",
        "",
    ]
    rows = [
        ["mean position error m", display_number(d["mean_position_error_m"], 4), display_number(g["mean_position_error_m"], 4)],
        ["mean heading error deg", display_number(d["mean_heading_error_deg"], 3), display_number(g["mean_heading_error_deg"], 3)],
    ]
    for name in d["success"]:
        raw, screened = d["success"][name], g["success"][name]
        b = f"({raw['bound_m']:g} m, {raw['bound_deg']:g} deg)"
        for part in ("position", "heading", "both"):
            rows.append([f"success {name} {b} {part} %", display_number(raw[part], 1, 100.0), display_number(screened[part], 1, 100.0)])
    out.append(_render(["measure", "raw", "after Grubbs"], rows, markdown=False))
    stats = [["ATE (APE translation) m"] + [display_number(d["ate_m"][k], 4) for k in ("rmse", "mean", "median", "std", "max")]]
    stats.append(["|heading error| deg"] + [display_number(d["heading_error_deg"][k], 3) for k in ("rmse", "mean", "median", "std", "max")])
    for r in d["rpe"]:
        unit = "frame" if r["delta_unit"] == "frames" else "m"
        stats.append([f"RPE {r['delta']:g} {unit} translation m ({r['pairs']} pairs)"] + [display_number(r["translation_m"][k], 4) for k in ("rmse", "mean", "median", "std", "max")])
        stats.append([f"RPE {r['delta']:g} {unit} rotation deg"] + [display_number(r["rotation_deg"][k], 3) for k in ("rmse", "mean", "median", "std", "max")])
    out.append(_render(["error", "rmse", "mean", "median", "std", "max"], stats, markdown=False))
    return "\n".join(out)


def _format_relations(ev: RelationsEvaluation) -> str:
    d = ev.to_dict()
    rows = [
        ["translation m", display_number(d["translation_m"]["mean"], 4), display_number(d["translation_m"]["std"], 4)],
        ["rotation deg", display_number(d["rotation_deg"]["mean"], 3), display_number(d["rotation_deg"]["std"], 3)],
        ["rotation rad", display_number(d["rotation_rad"]["mean"], 5), display_number(d["rotation_rad"]["std"], 5)],
    ]
    head = f"relations matched {ev.matched} of {ev.total} (nearest estimate within {ev.max_diff_s} s)\n"
    return head + _render(["relation error", "mean", "std"], rows, markdown=False)


def format_table(evaluation: TrajectoryEvaluation | RelationsEvaluation) -> str:
    """A plain-text summary of one evaluation (raw numbers beside the Grubbs-screened ones)."""
    if isinstance(evaluation, RelationsEvaluation):
        return _format_relations(evaluation)
    return _format_trajectory(evaluation)
