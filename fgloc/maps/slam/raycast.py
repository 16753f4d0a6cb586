"""Occupancy grid by log-odds ray casting of scans from known poses (vectorised: the samples
of all beams of a scan are built with one np.repeat, never a per-beam Python loop)."""

from __future__ import annotations

import logging
from typing import Sequence

import numpy as np

from fgloc.maps.grid import FREE, OCCUPIED, UNKNOWN, OccupancyGrid

__all__ = ["occupancy_from_scans"]

log = logging.getLogger(__name__)


def _logit(p: float) -> float:
    return float(np.log(p / (1 - p)))


def occupancy_from_scans(
    poses: np.ndarray,
    scans: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]],
    *,
    resolution: float = 0.05,
    max_range_m: float = 30.0,
    p_hit: float = 0.7,
    p_miss: float = 0.4,
    clamp: float = 5.0,
    occupied_thresh: float = 0.65,
    free_thresh: float = 0.196,
    margin_m: float = 1.0,
) -> OccupancyGrid:
    """Grid from sensor poses (k x 3 world x, y, yaw) and per-scan (origin-frame beam endpoints
    m x 2, ranges m, hit mask m): cells along each beam get the miss log-odds once per scan, the
    end cell of a real return gets the hit log-odds. Beams longer than `max_range_m` (and
    no-returns, given with hit False) only clear free space up to `max_range_m`."""
    ends_world, hits_world = [], []
    for pose, (pts, rng, hit) in zip(poses, scans):
        c, s = np.cos(pose[2]), np.sin(pose[2])
        ends_world.append(pts[hit & (rng <= max_range_m)] @ np.array([[c, s], [-s, c]]) + pose[:2])
    all_hits = np.concatenate(ends_world) if ends_world else np.zeros((0, 2))
    pts_all = np.concatenate([all_hits, poses[:, :2]]) if len(poses) else all_hits
    if not len(pts_all):
        return OccupancyGrid(np.full((1, 1), UNKNOWN, np.int8), resolution)
    lo = np.floor((pts_all.min(axis=0) - margin_m) / resolution) * resolution
    hi = pts_all.max(axis=0) + margin_m
    w, h = (np.ceil((hi - lo) / resolution).astype(int) + 1).tolist()
    logodds = np.zeros(h * w, dtype=np.float32)
    seen = np.zeros(h * w, dtype=bool)
    l_hit, l_miss = _logit(p_hit), _logit(p_miss)
    step = resolution * 0.5
    for pose, (pts, rng, hit) in zip(poses, scans):
        c, s = np.cos(pose[2]), np.sin(pose[2])
        R = np.array([[c, s], [-s, c]])
        r = np.minimum(rng, max_range_m)
        direction = pts / np.maximum(rng, 1e-9)[:, None]  # m x 2 unit beams (origin frame)
        free_len = np.where(hit & (rng <= max_range_m), r - resolution, r)  # stop short of the hit cell
        n = np.maximum((free_len / step).astype(np.int64), 0)
        if n.sum() > 0:
            beam = np.repeat(np.arange(len(r)), n)
            starts = np.cumsum(n) - n
            k = np.arange(n.sum()) - np.repeat(starts, n)
            samples = direction[beam] * ((k + 0.5) * step)[:, None]  # N x 2 origin frame
            wpts = samples @ R + pose[:2]
            cell = np.floor((wpts - lo) / resolution).astype(np.int64)
            ok = (cell[:, 0] >= 0) & (cell[:, 0] < w) & (cell[:, 1] >= 0) & (cell[:, 1] < h)
            free_idx = np.unique(cell[ok, 1] * w + cell[ok, 0])
        else:
            free_idx = np.zeros(0, np.int64)
        hm = hit & (rng <= max_range_m)
        hcell = np.floor((pts[hm] @ R + pose[:2] - lo) / resolution).astype(np.int64)
        ok = (hcell[:, 0] >= 0) & (hcell[:, 0] < w) & (hcell[:, 1] >= 0) & (hcell[:, 1] < h)
        hit_idx = np.unique(hcell[ok, 1] * w + hcell[ok, 0])
        free_idx = np.setdiff1d(free_idx, hit_idx, assume_unique=True)
        logodds[free_idx] = np.maximum(logodds[free_idx] + l_miss, -clamp)
        logodds[hit_idx] = np.minimum(logodds[hit_idx] + l_hit, clamp)
        seen[free_idx] = True
        seen[hit_idx] = True
    p = 1.0 - 1.0 / (1.0 + np.exp(logodds))
    data = np.full(h * w, UNKNOWN, dtype=np.int8)
    data[seen] = np.rint(p[seen] * 100).astype(np.int8)
    data[seen & (p >= occupied_thresh)] = OCCUPIED
    data[seen & (p <= free_thresh)] = FREE
    data = data.reshape(h, w)
    return OccupancyGrid(data, resolution, (float(lo[0]), float(lo[1]), 0.0), occupied_thresh, free_thresh)
