"""Figures of trajectories and evaluations. Plotting never computes a metric: it draws what
the evaluation objects hold."""

from __future__ import annotations

import io
import logging
from typing import Mapping

import numpy as np

from fgloc.eval.health import MAX_POSE_INTERVAL_S
from fgloc.eval.metrics import TrajectoryEvaluation
from fgloc.maps.grid import OccupancyGrid
from fgloc.types import Trajectory

__all__ = [
    "STATUS_COLOURS",
    "draw_map",
    "figure_png",
    "plot_covariance_ellipses",
    "plot_error_cdf",
    "plot_errors_over_distance",
    "plot_errors_over_time",
    "plot_latency",
    "plot_particle_snapshot",
    "plot_scan_matches",
    "plot_status_path",
    "plot_status_time",
    "plot_trajectories",
]

# one colour per method, the same in every figure
_COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22"]


STATUS_COLOURS = {"ok": "#2ca02c", "degraded": "#ff7f0e", "lost": "#d62728", "unknown": "#9e9e9e"}


def method_colours(names) -> dict[str, str]:
    return {name: _COLOURS[i % len(_COLOURS)] for i, name in enumerate(names)}

log = logging.getLogger(__name__)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def grid_image(grid: OccupancyGrid) -> np.ndarray:
    """Grey image (H x W, row 0 = lowest y, for imshow with origin='lower'): occupied black,
    free white, unknown grey."""
    image = np.full(grid.data.shape, 0.8)
    image[grid.free] = 1.0
    image[grid.occupied] = 0.0
    return image


def draw_map(ax, grid: OccupancyGrid | None) -> None:
    """The occupancy grid at its origin and resolution (nothing without a grid)."""
    if grid is not None:
        x0, y0, yaw = grid.origin
        from matplotlib.transforms import Affine2D

        im = ax.imshow(grid_image(grid), cmap="gray", vmin=0.0, vmax=1.0, origin="lower",
                       extent=grid.extent, interpolation="nearest", zorder=0)
        if yaw != 0.0:
            im.set_transform(Affine2D().rotate_around(x0, y0, yaw) + ax.transData)


def plot_trajectories(ax, trajectories: Mapping[str, Trajectory], grid: OccupancyGrid | None = None,
                      groundtruth: Trajectory | None = None, colours: Mapping[str, str] | None = None) -> None:
    """Trajectories (x, y) over the occupancy grid, drawn at its origin and resolution."""
    draw_map(ax, grid)
    colours = colours or method_colours(trajectories)
    if groundtruth is not None and len(groundtruth):
        ax.plot(groundtruth.xy[:, 0], groundtruth.xy[:, 1], "k--", lw=1.2, label="ground truth", zorder=2)
    for name, trajectory in trajectories.items():
        if len(trajectory):
            ax.plot(trajectory.xy[:, 0], trajectory.xy[:, 1], lw=1.0, label=name, zorder=3, color=colours.get(name))
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="best", fontsize="small")


def _errors_against(ax_position, ax_heading, evaluations, x_of, xlabel, colours) -> None:
    colours = colours or method_colours(evaluations)
    for name, ev in evaluations.items():
        ax_position.plot(x_of(ev), ev.position_error_m, lw=0.9, label=name, color=colours.get(name))
        ax_heading.plot(x_of(ev), ev.heading_error_abs_deg, lw=0.9, label=name, color=colours.get(name))
    ax_position.set_ylabel("position error [m]")
    ax_heading.set_ylabel("|heading error| [deg]")
    ax_heading.set_xlabel(xlabel)
    for ax in (ax_position, ax_heading):
        ax.grid(alpha=0.3)
        if any(len(ev.position_error_m) for ev in evaluations.values()):
            ax.set_yscale("symlog", linthresh=0.01 if ax is ax_position else 0.5)
    ax_position.legend(loc="best", fontsize="small")


def plot_errors_over_time(ax_position, ax_heading, evaluations: Mapping[str, TrajectoryEvaluation],
                          colours: Mapping[str, str] | None = None) -> None:
    """Position error and |heading error| against time since the first scored estimate."""
    _errors_against(ax_position, ax_heading, evaluations, lambda ev: ev.time_s, "time [s]", colours)


def plot_errors_over_distance(ax_position, ax_heading, evaluations: Mapping[str, TrajectoryEvaluation],
                              colours: Mapping[str, str] | None = None) -> None:
    """Position error and |heading error| against the ground-truth path travelled."""
    _errors_against(ax_position, ax_heading, evaluations, lambda ev: ev.distance_m, "distance travelled [m]", colours)


def plot_error_cdf(ax_position, ax_heading, evaluations: Mapping[str, TrajectoryEvaluation],
                   colours: Mapping[str, str] | None = None, bounds: Mapping[str, tuple[float, float]] | None = None) -> None:
    """Empirical CDFs of the position and |heading| errors (log x), with the success bounds."""
    colours = colours or method_colours(evaluations)
    for name, ev in evaluations.items():
        for ax, e in ((ax_position, ev.position_error_m), (ax_heading, ev.heading_error_abs_deg)):
            e = np.sort(e)
            ax.step(e, np.arange(1, len(e) + 1) / max(len(e), 1), where="post", label=name, color=colours.get(name))
    for bound_name, (bound_m, bound_deg) in (bounds or {}).items():
        ax_position.axvline(bound_m, color="0.5", ls=":", lw=0.8)
        ax_heading.axvline(bound_deg, color="0.5", ls=":", lw=0.8)
        ax_position.text(bound_m, 0.02, f" {bound_name}", color="0.4", fontsize="x-small", rotation=90, va="bottom")
        ax_heading.text(bound_deg, 0.02, f" {bound_name}", color="0.4", fontsize="x-small", rotation=90, va="bottom")
    for ax in (ax_position, ax_heading):
        if any(np.any(np.asarray(ev.position_error_m) > 0) for ev in evaluations.values()):
            ax.set_xscale("log")
    ax_position.set_xlabel("position error [m]")
    ax_heading.set_xlabel("|heading error| [deg]")
    ax_position.set_ylabel("share of estimates")
    for ax in (ax_position, ax_heading):
        ax.grid(alpha=0.3)
    ax_position.legend(loc="best", fontsize="small")


def _nice_up(value: float) -> float:
    """The smallest of 1, 2, 5 x 10^k that is >= value."""
    if not value > 0 or not np.isfinite(value):
        return 1.0
    exp = np.floor(np.log10(value))
    for m in (1.0, 2.0, 5.0, 10.0):
        if m * 10**exp >= value:
            return float(m * 10**exp)
    return float(10 ** (exp + 1))


def plot_covariance_ellipses(ax, trajectory: Trajectory, grid: OccupancyGrid | None = None, *, count: int = 15,
                             sigma: float = 3.0, groundtruth: Trajectory | None = None, colour: str = "#1f77b4") -> float:
    """The trajectory and its x-y covariance as `sigma`-sigma ellipses at `count` poses evenly
    spaced in index, magnified by a round factor (1, 2, 5 x 10^k) when they would be too small
    to see; returns that factor (drawn in the title by the caller)."""
    from matplotlib.patches import Ellipse

    draw_map(ax, grid)
    if groundtruth is not None and len(groundtruth):
        ax.plot(groundtruth.xy[:, 0], groundtruth.xy[:, 1], "k--", lw=0.8, zorder=2)
    ax.plot(trajectory.xy[:, 0], trajectory.xy[:, 1], lw=0.8, color=colour, zorder=3)
    ax.set_aspect("equal")
    if len(trajectory):  # the view is the map (or the path), not the ellipses: a filter's may be huge
        if grid is not None:
            x0, x1, y0, y1 = grid.extent
        else:
            (x0, y0), (x1, y1) = trajectory.xy.min(axis=0) - 1.0, trajectory.xy.max(axis=0) + 1.0
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
    if trajectory.covariance is None or not len(trajectory):
        return 1.0
    idx = np.unique(np.linspace(0, len(trajectory) - 1, count).astype(int))
    cov = trajectory.covariance[idx][:, :2, :2]  # k x 2 x 2
    values, vectors = np.linalg.eigh(cov)  # ascending; k x 2, k x 2 x 2
    values = np.clip(values, 0.0, None)
    major = 2 * sigma * np.sqrt(values[:, 1])  # full axis lengths, m
    extent = np.ptp(trajectory.xy, axis=0).max() if len(trajectory) > 1 else 1.0
    wanted = 0.04 * max(extent, 1.0)  # the median ellipse at least 4 % of the drawing
    median = float(np.median(major)) if len(major) else 0.0
    scale = _nice_up(wanted / median) if 0.0 < median < wanted else 1.0
    for i, k in enumerate(idx):
        angle = np.degrees(np.arctan2(vectors[i, 1, 1], vectors[i, 0, 1]))
        ax.add_patch(Ellipse(trajectory.xy[k], scale * major[i], scale * 2 * sigma * np.sqrt(values[i, 0]), angle=angle,
                             fill=False, color=colour, lw=1.1, zorder=4))
    ax.plot(trajectory.xy[idx, 0], trajectory.xy[idx, 1], ".", color=colour, ms=3, zorder=5)
    return scale


def plot_particle_snapshot(ax, snapshot: Mapping, grid: OccupancyGrid | None = None, *, truth_xy=None,
                           estimate_pose=None, window_m: float = 1.0) -> None:
    """One particle cloud (x, y arrays, weights as colour) around its spread, with the ground
    truth (black cross) and the estimate (red arrow) at the snapshot's stamp when given."""
    x, y = np.asarray(snapshot["x"]), np.asarray(snapshot["y"])
    draw_map(ax, grid)
    w = np.asarray(snapshot.get("weight", np.ones(len(x))))
    ax.scatter(x, y, s=3, c=w, cmap="viridis", zorder=3, linewidths=0)
    yaw = np.asarray(snapshot.get("yaw", np.zeros(len(x))))
    step = max(1, len(x) // 60)
    ax.quiver(x[::step], y[::step], np.cos(yaw[::step]), np.sin(yaw[::step]), angles="xy", scale_units="xy",
              scale=1 / (0.08 * window_m), width=0.004, color="0.35", zorder=3)
    if truth_xy is not None:
        ax.plot(*truth_xy, "k+", ms=12, mew=2, zorder=5)
    if estimate_pose is not None:
        ex, ey, eyaw = estimate_pose
        ax.arrow(ex, ey, 0.15 * window_m * np.cos(eyaw), 0.15 * window_m * np.sin(eyaw), color="red",
                 width=0.01 * window_m, zorder=6, length_includes_head=True)
    cx, cy = (float(np.median(x)), float(np.median(y))) if len(x) else (0.0, 0.0)
    half = max(window_m / 2, 1.2 * float(np.max(np.hypot(x - cx, y - cy))) if len(x) else 0.0)
    half = min(half, 5.0)
    ax.set_xlim(cx - half, cx + half)
    ax.set_ylim(cy - half, cy + half)
    ax.set_aspect("equal")
    ax.tick_params(labelsize="x-small")


def plot_scan_matches(ax_map, ax_fitness, matches: Mapping[str, np.ndarray], grid: OccupancyGrid | None = None,
                      trajectory: Trajectory | None = None) -> None:
    """Scan matches along the path: accepted (green dots) and rejected (crosses, one colour per
    reason) over the map; fitness against time below. `matches` holds equal-length arrays
    stamp_ns, x, y, accepted, and optionally reason, fitness."""
    draw_map(ax_map, grid)
    if trajectory is not None and len(trajectory):
        ax_map.plot(trajectory.xy[:, 0], trajectory.xy[:, 1], color="0.6", lw=0.8, zorder=2)
    x, y = np.asarray(matches["x"], float), np.asarray(matches["y"], float)
    ok = np.asarray(matches["accepted"], bool)
    reason = np.asarray(matches.get("reason", np.where(ok, "", "rejected")), dtype=object)
    ax_map.plot(x[ok], y[ok], ".", color="#2ca02c", ms=3, label=f"accepted ({int(ok.sum())})", zorder=3)
    markers = iter(["#d62728", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2"])
    for why in sorted({str(r) for r in reason[~ok]}):
        sel = (~ok) & (reason.astype(str) == why)
        ax_map.plot(x[sel], y[sel], "x", color=next(markers, "#d62728"), ms=5, mew=1.2,
                    label=f"rejected: {why or 'unknown'} ({int(sel.sum())})", zorder=4)
    ax_map.set_aspect("equal")
    ax_map.set_xlabel("x [m]")
    ax_map.set_ylabel("y [m]")
    ax_map.legend(loc="best", fontsize="small")
    if ax_fitness is not None and "fitness" in matches:
        t = (np.asarray(matches["stamp_ns"], np.int64) - int(np.min(matches["stamp_ns"]))) / 1e9
        f = np.asarray(matches["fitness"], float)
        ax_fitness.plot(t[ok], f[ok], ".", color="#2ca02c", ms=2)
        ax_fitness.plot(t[~ok], f[~ok], "x", color="#d62728", ms=4)
        ax_fitness.set_xlabel("time [s]")
        ax_fitness.set_ylabel("fitness")
        ax_fitness.grid(alpha=0.3)


def plot_status_path(ax, trajectory: Trajectory, levels: np.ndarray, grid, groundtruth) -> None:
    """The path coloured by status (segment i -> i+1 in the colour of pose i) over the map."""
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D

    draw_map(ax, grid)
    if groundtruth is not None and len(groundtruth):
        ax.plot(groundtruth.xy[:, 0], groundtruth.xy[:, 1], "k--", lw=0.7, zorder=2)
    xy = trajectory.xy
    if len(xy) > 1:
        segments = np.stack([xy[:-1], xy[1:]], axis=1)  # n-1 x 2 x 2
        gap = np.diff(trajectory.stamps_ns) > MAX_POSE_INTERVAL_S * 1e9  # no pose for a while: thin grey
        colours = ["#bbbbbb" if g else STATUS_COLOURS.get(str(lv), "#7f7f7f") for lv, g in zip(levels[:-1], gap)]
        widths = [0.6 if g else 1.0 if lv in ("ok", "unknown") else 2.2 for lv, g in zip(levels[:-1], gap)]
        ax.add_collection(LineCollection(segments, colors=colours, linewidths=widths, zorder=3))
    starts = [i for i in range(len(levels)) if levels[i] in ("degraded", "lost") and (i == 0 or levels[i - 1] != levels[i])]
    for i in starts:  # a marker where each stretch not ok begins
        ax.plot(xy[i, 0], xy[i, 1], "o", ms=4, mfc="none", mec=STATUS_COLOURS.get(str(levels[i]), "#7f7f7f"), zorder=4)
    ax.set_aspect("equal")
    if grid is not None:
        x0, x1, y0, y1 = grid.extent
    elif len(xy):
        (x0, y0), (x1, y1) = xy.min(axis=0) - 1.0, xy.max(axis=0) + 1.0
    else:
        x0, x1, y0, y1 = -1.0, 1.0, -1.0, 1.0
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.legend([Line2D([], [], color=c, lw=2) for c in STATUS_COLOURS.values()] + [Line2D([], [], color="k", ls="--", lw=0.7)],
              list(STATUS_COLOURS) + ["ground truth"], loc="best", fontsize="x-small")


def plot_status_time(ax, trajectories: Mapping[str, Trajectory], levels: Mapping[str, np.ndarray], origin_ns: int) -> None:
    """One bar per method over time, coloured by status; white where the method gave no pose."""
    from matplotlib.patches import Patch

    names = list(levels)
    for row, name in enumerate(names):
        t = (trajectories[name].stamps_ns - origin_ns) / 1e9
        lv = levels[name]
        if len(t) < 2:
            continue
        dt = np.diff(t)
        for state, colour in STATUS_COLOURS.items():
            idx = np.flatnonzero((lv[:-1] == state) & (dt <= MAX_POSE_INTERVAL_S))
            if len(idx):
                ax.broken_barh(list(zip(t[idx], dt[idx])), (row - 0.35, 0.7), facecolors=colour, edgecolors="none")
    ax.set_yticks(range(len(names)))
    ax.set_yticklabels(names)
    ax.invert_yaxis()
    ax.set_xlabel("time [s]")
    ax.legend([Patch(color=c) for c in STATUS_COLOURS.values()], list(STATUS_COLOURS), loc="lower right",
              bbox_to_anchor=(1.0, 1.0), fontsize="x-small", ncol=3, frameon=False)


def plot_latency(ax, latencies: Mapping, colours: Mapping[str, str]) -> None:
    """Per-update time over the run, one series per method (`fgloc.eval.latency.LatencySeries`),
    with its median (dashed) and p99 (dotted) as horizontal lines; log scale when the times span
    more than two decades."""
    values = []
    for name, s in latencies.items():
        if not len(s.update_ms):
            continue
        c = colours.get(name, "#333333")
        ax.plot(s.t_s, s.update_ms, ".", ms=1.5, color=c, alpha=0.5, label=f"{name}: median {s.median_ms:.3g} / p99 {s.p99_ms:.3g} ms")
        ax.axhline(s.median_ms, color=c, ls="--", lw=1.0)
        ax.axhline(s.p99_ms, color=c, ls=":", lw=1.2)
        values.append(s.update_ms[s.update_ms > 0])
    positive = np.concatenate(values) if values else np.zeros(0)
    if len(positive) and positive.max() > 100 * positive.min():
        ax.set_yscale("log")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("time per update [ms]")
    ax.legend(loc="upper right", fontsize="x-small", markerscale=6)


def figure_png(fig) -> bytes:
    """Render a figure to PNG bytes and close it."""
    plt = _pyplot()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return buffer.getvalue()
