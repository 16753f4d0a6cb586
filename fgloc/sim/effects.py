"""The harsher sensor effects a run can switch on (all off in the default car, so its runs do
not change): wheel slip bursts, a per-run wheel radius error, late and jittery message stamps,
a lidar that sweeps while the robot moves, and unmapped objects added at random.

Each takes its own random generator (a child of the run's SeedSequence), so switching one on
never changes the random numbers of the others."""

from __future__ import annotations

import dataclasses
import logging

import numpy as np

from fgloc.sim.robot import Motion
from fgloc.sim.world import World, _box

__all__ = ["add_clutter", "arc_poses", "slip_bursts", "stamp_offsets_ns", "wheel_error_draw"]

log = logging.getLogger(__name__)


def slip_bursts(
    steps: int, dt: float, *, rate_hz: float, mean_duration_s: float, extra: float, rng: np.random.Generator
) -> tuple[np.ndarray, list[dict]]:
    """Slip bursts over `steps` physics steps: a K x 2 factor on each wheel's rotation (1 outside
    bursts) and the list of bursts (start_s, end_s, wheel 0 left / 1 right, extra share u; the
    wheel turns (1 + u) times its ground distance: u > 0 spins, u < 0 skids). Starts are a
    Poisson process of `rate_hz`; lengths are exponential with mean `mean_duration_s`."""
    factor = np.ones((steps, 2))
    bursts: list[dict] = []
    if rate_hz <= 0 or steps == 0:
        return factor, bursts
    t, end = 0.0, steps * dt
    while True:
        t += rng.exponential(1.0 / rate_hz)
        if t >= end:
            break
        length = max(rng.exponential(mean_duration_s), dt)
        wheel = int(rng.integers(2))
        u = float(rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 1.0) * extra)
        k0, k1 = int(t / dt), min(int(np.ceil((t + length) / dt)), steps)
        factor[k0:k1, wheel] *= 1.0 + u
        bursts.append({"start_s": k0 * dt, "end_s": k1 * dt, "wheel": wheel, "extra": u})
    return factor, bursts


def wheel_error_draw(spread: float, rng: np.random.Generator) -> np.ndarray:
    """Per-run radius errors of the left and right wheel, uniform in +-spread (2)."""
    return rng.uniform(-spread, spread, 2) if spread > 0 else np.zeros(2)


def stamp_offsets_ns(n: int, *, lag_s: float, jitter_s: float, period_s: float, rng: np.random.Generator) -> np.ndarray:
    """How much later than the true sample time each of n messages is stamped (int ns): a fixed
    lag plus Gaussian jitter, clipped to +-3 std and to +-0.4 of the message period so stamps
    stay in order."""
    off = np.full(n, lag_s)
    if jitter_s > 0:
        bound = min(3.0 * jitter_s, 0.4 * period_s)
        off = off + np.clip(rng.standard_normal(n) * jitter_s, -bound, bound)
    return np.round(off * 1e9).astype(np.int64)


def arc_poses(motion: Motion, k: int, offsets_s: np.ndarray) -> np.ndarray:
    """True planar poses (B x 3) at `offsets_s` (B, >= 0) after physics step k: each on the
    exact arc of the step it falls in (speed and yaw rate are held over a step); at rest after
    the end of the motion."""
    dt, K = motion.dt, motion.steps
    n = np.floor(offsets_s / dt + 1e-9).astype(np.int64)
    j = k + n
    frac = np.clip(offsets_s - n * dt, 0.0, dt)
    out = np.empty((len(offsets_s), 3))
    after = j >= K
    out[after] = motion.poses[K]
    jj, f = j[~after], frac[~after]
    x, y, th = motion.poses[jj, 0], motion.poses[jj, 1], motion.poses[jj, 2]
    d, dth = motion.v[jj] * f, motion.w[jj] * f
    straight = np.abs(dth) < 1e-9
    hc, hs = np.cos(th + dth / 2), np.sin(th + dth / 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(straight, 0.0, d / np.where(straight, 1.0, dth))
    out[~after, 0] = np.where(straight, x + d * hc, x + r * (np.sin(th + dth) - np.sin(th)))
    out[~after, 1] = np.where(straight, y + d * hs, y - r * (np.cos(th + dth) - np.cos(th)))
    out[~after, 2] = th + dth
    return out


def add_clutter(world: World, path_xy: np.ndarray, *, count: int, clearance_m: float, rng: np.random.Generator) -> tuple[World, list[dict]]:
    """A copy of `world` with `count` unmapped objects at random places of its floor (boxes of
    0.2-0.9 m sides, or round legs / bins of 0.02-0.25 m radius), each clear of the walls and of
    everything already there, and at least `clearance_m` from the true path (path_xy n x 2).
    Returns the world and the objects added. Gives up on an object after 200 tries."""
    xmin, xmax, ymin, ymax = world.building
    boxes, circles, added = list(world.clutter_polygons), [list(c) for c in world.circles], []
    path = path_xy[:: max(1, len(path_xy) // 4000)]
    for _ in range(count):
        for _try in range(200):
            cx, cy = rng.uniform(xmin + 0.1, xmax - 0.1), rng.uniform(ymin + 0.1, ymax - 0.1)
            if rng.random() < 0.5:
                w, h = rng.uniform(0.2, 0.9, 2)
                size = 0.5 * float(np.hypot(w, h))
                shape = {"kind": "box", "xy": [cx, cy], "size": [float(w), float(h)]}
            else:
                size = float(rng.uniform(0.02, 0.25))
                shape = {"kind": "circle", "xy": [cx, cy], "radius": size}
            probe = dataclasses.replace(world, clutter_polygons=boxes, clutter_circles=np.asarray(circles, float).reshape(-1, 3))
            if probe.clearance(np.array([[cx, cy]]))[0] < size + 0.05:
                continue
            if np.min(np.hypot(path[:, 0] - cx, path[:, 1] - cy)) < size + clearance_m:
                continue
            if shape["kind"] == "box":
                boxes.append(_box(cx - w / 2, cx + w / 2, cy - h / 2, cy + h / 2))
            else:
                circles.append([cx, cy, size])
            added.append(shape)
            break
    out = dataclasses.replace(world, clutter_polygons=boxes, clutter_circles=np.asarray(circles, float).reshape(-1, 3))
    return out, added
