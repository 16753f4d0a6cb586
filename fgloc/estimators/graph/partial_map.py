"""The scan likelihood on a map that covers only part of the world (lidar odometry on: the map
may end where the robot drives on).

The likelihood the candidate poses are compared by (fgloc.match.search.scan_log_likelihood)
scores a return by its distance to the nearest mapped wall: a return in space the map never saw
reads the field's cap, i.e. a random return (p_rand). On a map of the whole building that is
rare (a window, an open door to the outside). On a map that covers only part of the building it
is most of the scan wherever the robot stands near the map's edge, and it biases every
comparison: the true pose, whose returns hit walls the map does not have, scores as badly as a
pose whose returns miss mapped walls, and a look-alike in a fully mapped part wins. A return in
unknown space is no evidence either way: the map cannot say whether there is a wall. So here it
scores what a return on a wall scores on average (the expected log-likelihood of a hit with the
model's own noise, `hit_log_likelihood`): neither a fit's reward nor a misfit's penalty
relative to a pose where it hits a wall. A beam that crossed a mapped wall before reaching
unknown space still contradicts the pose (p_through), as in the full model.

    mask = mapped(field, xy)                                   # returns the map can judge
    s = partial_map_log_likelihood(field, pts, origin, pose, sigma_m=0.1, p_rand=0.05, p_through=0.0025)
"""

from __future__ import annotations

import functools
import math

import numpy as np

from fgloc.maps.grid import UNKNOWN
from fgloc.match.search import scan_log_likelihood

__all__ = ["hit_log_likelihood", "mapped", "partial_map_log_likelihood"]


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
