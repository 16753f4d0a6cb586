"""The returns a scan match leaves out near the lidar's range limit (map-based fg, issue 17).

A lidar reports no return for an echo measured beyond its range_max. Of the beams whose true
range lies within a few noise sigmas of the limit only those whose noise made them short
survive, so the surviving returns are biased short: by 0.8 sigma at the limit, 0.3 sigma one
sigma inside it (a truncated normal). A wall entering or leaving the range limit is then seen
closer than it is; where it is the only surface that faces the robot (the far end of a corridor)
the match moves by that bias along the track, scan after scan with the same sign, and the
smoother takes the run of biased matches as independent evidence.

Any selection by the measured range has the same bias at its own threshold, so the beams are
selected by the range the map predicts: a beam whose ray from the predicted pose reaches no
mapped wall before range_max x (1 - margin) is left out, however long or short its return.
Only beams whose return is beyond range_max x (1 - 2 margin) are cast (a return 3 sigma
shorter than its beam's predicted range is not on that wall anyway), so the cost is a few rays
per scan. The default margin, 3 %, is 3 sigma of a range noise of 1 % of the range.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["beyond_range_limit", "predicted_ranges"]

def predicted_ranges(field, origin: np.ndarray, directions: np.ndarray, limit_m: float) -> np.ndarray:
    """Range (m) at which each ray from `origin` (2, world) along `directions` (n x 2 unit,
    world) first comes within one cell of a mapped wall, sampled every cell along the ray (a
    fixed step: sphere tracing stalls on rays that graze a wall, as the long ones along a
    corridor do); inf when it does not before `limit_m`."""
    res = field.grid.resolution
    t = np.arange(res, limit_m + res, res)
    out = np.full(len(directions), np.inf)
    if not len(directions):
        return out
    xy = origin + (directions[:, None, :] * t[None, :, None])  # n x m x 2
    hit = field.distance(xy.reshape(-1, 2)).reshape(len(directions), len(t)) < res
    any_hit = hit.any(axis=1)
    out[any_hit] = t[hit[any_hit].argmax(axis=1)]
    return out


def beyond_range_limit(field, points_base: np.ndarray, pose: np.ndarray, origin_base: np.ndarray, range_max: float,
                       margin: float) -> np.ndarray:
    """Mask (n) of the scan points (base_link) whose beam, cast from `pose` (x, y, yaw) on the
    map, reaches no wall before range_max x (1 - margin) (module docstring)."""
    keep_out = np.zeros(len(points_base), bool)
    if margin <= 0 or not np.isfinite(range_max) or not len(points_base):
        return keep_out
    rel = points_base - origin_base
    r = np.hypot(rel[:, 0], rel[:, 1])
    cand = np.flatnonzero(r > range_max * (1.0 - 2.0 * margin))
    if not len(cand):
        return keep_out
    c, s = math.cos(pose[2]), math.sin(pose[2])
    R = np.array([[c, -s], [s, c]])
    origin = R @ origin_base + np.asarray(pose[:2], float)
    dirs = (rel[cand] / r[cand, None]) @ R.T
    limit = range_max * (1.0 - margin)
    keep_out[cand] = ~(predicted_ranges(field, origin, dirs, limit) <= limit)
    return keep_out
