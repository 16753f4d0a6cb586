"""The scan likelihood on a map that covers only part of the world (lidar odometry on: the map
may end where the robot drives on).

The likelihood the candidate poses are compared by (fgloc.match.search.scan_log_likelihood)
scores a return by its distance to the nearest mapped wall: a return in space the map never saw
reads the field's cap, i.e. a random return (p_rand). On a map of the whole building that is
rare (a window, an open door to the outside). On a map that covers only part of the building it
is most of the scan wherever the robot stands near the map's edge, and it biases every
comparison against the pose the robot holds: its returns hit walls the map does not have and
score as badly as returns that miss mapped walls, so a look-alike in a fully mapped part wins
the likelihood ratio and the graph jumps there.

The two poses of such a comparison are not alike, though. The held pose (the one the graph
tracks) is carried by the wheel and lidar odometry: where its returns land in unknown space the
map simply ends, and that is no evidence against it. So for it a return in unknown space scores
what a return on a wall scores on average (`hit_log_likelihood`: the expected log-likelihood of
a hit with the model's own noise), neither a fit's reward nor a misfit's penalty. A candidate
pose is a guess the map proposed (a whole-map search, the particle filter, a match beyond the
gate): it must be supported by the map, so its returns are scored by the full model, unknown
space as random returns (scoring a guess's unknown returns as hits let a pose outside the
building, whose returns all fall in unknown space, overtake the true one). A beam that crossed
a mapped wall before reaching unknown space contradicts the held pose too (p_through).

    mask = mapped(field, xy)                                   # returns the map can judge
    s = partial_map_log_likelihood(field, pts, origin, pose, sigma_m=0.1, p_rand=0.05, p_through=0.0025)
    score = held_pose_score(full_score, field, pts, origin, lambda: hyps.tracked, sigma_m=..., p_rand=..., p_through=...)
"""

from __future__ import annotations

import functools
import math
from typing import Callable

import numpy as np

from fgloc.maps.grid import UNKNOWN
from fgloc.match.search import scan_log_likelihood

__all__ = ["held_pose_score", "hit_log_likelihood", "mapped", "partial_map_log_likelihood"]


def mapped(field, xy: np.ndarray) -> np.ndarray:
    """The world points (n x 2) the map has something to say about: in a known cell, or within
    two cells of a wall (a return just behind a mapped wall, which a mapper draws thin)."""
    grid = field.grid
    return (grid.value_at(xy) != UNKNOWN) | (field.distance(xy) <= 2 * grid.resolution)


@functools.lru_cache(maxsize=16)
def hit_log_likelihood(sigma_m: float, p_rand: float) -> float:
    """E[log((1 - p_rand) exp(-d^2 / 2 sigma^2) + p_rand)] for a return on a wall, its distance d
    from the wall normal with sigma sigma_m (the likelihood's own noise model): what a correct
    return scores on average (a 41-point quadrature over +-5 sigma)."""
    z = np.linspace(-5.0, 5.0, 41)
    w = np.exp(-0.5 * z**2)
    like = (1.0 - p_rand) * np.exp(-0.5 * z**2) + p_rand
    return float(np.sum(w * np.log(like)) / np.sum(w))


def partial_map_log_likelihood(field, points_base: np.ndarray, origin_base: np.ndarray, pose: np.ndarray, *, sigma_m: float,
                               p_rand: float, p_through: float) -> float:
    """Mean log-likelihood per beam of the scan points (n x 2, base_link) at `pose` (module
    docstring): the returns the map can judge (`mapped`) as scan_log_likelihood scores them; the
    others p_through when their beam crossed a mapped wall, else `hit_log_likelihood`."""
    pts = np.asarray(points_base, dtype=float)
    if not len(pts):
        return float("-inf")
    c, s = math.cos(pose[2]), math.sin(pose[2])
    R = np.array([[c, -s], [s, c]])
    xy = pts @ R.T + np.asarray(pose[:2], float)
    known = mapped(field, xy)
    n_known = int(known.sum())
    total = 0.0
    if n_known:
        total += n_known * scan_log_likelihood(field, pts[known], origin_base, pose, sigma_m=sigma_m, p_rand=p_rand, p_through=p_through)
    if n_known < len(pts):
        through = field.see_through(R @ np.asarray(origin_base, float)[:2] + np.asarray(pose[:2], float), xy[~known])
        total += float(np.sum(np.where(through, math.log(p_through), hit_log_likelihood(float(sigma_m), float(p_rand)))))
    return total / len(pts)


def held_pose_score(full: Callable[[np.ndarray], float], field, points_base: np.ndarray, origin_base: np.ndarray,
                    held: Callable[[], object], *, sigma_m: float, p_rand: float, p_through: float) -> Callable[[np.ndarray], float]:
    """score(pose) for the hypothesis set (module docstring): `partial_map_log_likelihood` at the
    held pose (`held()`: the tracked hypothesis or None, read at each call), `full(pose)` (the
    full scan likelihood) at every other pose."""
    def score(pose: np.ndarray) -> float:
        h = held()
        if h is not None and np.array_equal(np.asarray(pose, float), np.asarray(h.pose, float)):
            return partial_map_log_likelihood(field, points_base, origin_base, pose, sigma_m=sigma_m, p_rand=p_rand, p_through=p_through)
        return full(pose)
    return score
