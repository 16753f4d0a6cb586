"""Figures of trajectories and evaluations. Plotting never computes a metric: it draws what
the evaluation objects hold."""

from __future__ import annotations

import io
import logging
from typing import Mapping

import numpy as np

from fgloc.eval.metrics import TrajectoryEvaluation
from fgloc.maps.grid import OccupancyGrid
from fgloc.types import Trajectory

__all__ = ["figure_png", "plot_error_cdf", "plot_errors_over_time", "plot_trajectories"]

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


def plot_trajectories(ax, trajectories: Mapping[str, Trajectory], grid: OccupancyGrid | None = None,
                      groundtruth: Trajectory | None = None) -> None:
    """Trajectories (x, y) over the occupancy grid, drawn at its origin and resolution."""
    if grid is not None:
        x0, y0, yaw = grid.origin
        from matplotlib.transforms import Affine2D

        im = ax.imshow(grid_image(grid), cmap="gray", vmin=0.0, vmax=1.0, origin="lower",
                       extent=grid.extent, interpolation="nearest", zorder=0)
        if yaw != 0.0:
            im.set_transform(Affine2D().rotate_around(x0, y0, yaw) + ax.transData)
    if groundtruth is not None and len(groundtruth):
        ax.plot(groundtruth.xy[:, 0], groundtruth.xy[:, 1], "k--", lw=1.2, label="ground truth", zorder=2)
    for name, trajectory in trajectories.items():
        if len(trajectory):
            ax.plot(trajectory.xy[:, 0], trajectory.xy[:, 1], lw=1.0, label=name, zorder=3)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="best", fontsize="small")


def plot_errors_over_time(ax_position, ax_heading, evaluations: Mapping[str, TrajectoryEvaluation]) -> None:
    """Position error and |heading error| against time since the first scored estimate."""
    for name, ev in evaluations.items():
        ax_position.plot(ev.time_s, ev.position_error_m, lw=0.9, label=name)
        ax_heading.plot(ev.time_s, ev.heading_error_abs_deg, lw=0.9, label=name)
    ax_position.set_ylabel("position error [m]")
    ax_heading.set_ylabel("|heading error| [deg]")
    ax_heading.set_xlabel("time [s]")
    for ax in (ax_position, ax_heading):
        ax.grid(alpha=0.3)
    ax_position.legend(loc="best", fontsize="small")


def plot_error_cdf(ax_position, ax_heading, evaluations: Mapping[str, TrajectoryEvaluation]) -> None:
    """Empirical CDFs of the position and |heading| errors."""
    for name, ev in evaluations.items():
        for ax, e in ((ax_position, ev.position_error_m), (ax_heading, ev.heading_error_abs_deg)):
            e = np.sort(e)
            ax.step(e, np.arange(1, len(e) + 1) / max(len(e), 1), where="post", label=name)
    ax_position.set_xlabel("position error [m]")
    ax_heading.set_xlabel("|heading error| [deg]")
    ax_position.set_ylabel("share of estimates")
    for ax in (ax_position, ax_heading):
        ax.grid(alpha=0.3)
    ax_position.legend(loc="best", fontsize="small")


def figure_png(fig) -> bytes:
    """Render a figure to PNG bytes and close it."""
    plt = _pyplot()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return buffer.getvalue()
