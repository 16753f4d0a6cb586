"""Scan registration over a window or the whole map, and the one likelihood of a scan at a pose.

    field = shared_field(grid)                         # built once per map, shared by every user
    correlative_search(field, pts, centre, ...)        # best poses in a window (seeds of a match)
    GlobalSearch(field, ...).search(pts, top)          # best poses on a lattice over the free space
    scan_log_likelihood(field, pts, origin, poses, sigma_m=..., p_rand=..., p_through=...)
    refine_near(matcher, field, pts, origin, centre, ...)  # the best-scoring match near a proposal

`scan_log_likelihood` is the measure by which poses are compared: the mean over the beams of the
log-likelihood of each return (an endpoint near a wall is likely, one far from every wall is a
random return, one the map puts behind a wall is the least likely of all).
"""

from __future__ import annotations

import logging
import math

import numpy as np

from fgloc.maps.field import DistanceField
from fgloc.types import wrap_angle

__all__ = ["GlobalSearch", "aligned", "correlative_search", "refine_near", "scan_log_likelihood", "shared_field"]

log = logging.getLogger(__name__)

FIELD_MAX_DISTANCE_M = 2.0  # cap of the shared distance field (every user looks much closer)
SAME_MATCH_M, SAME_MATCH_RAD = 0.005, 0.001  # two scan matches this close reached one minimum (the matcher stops at steps of 5e-4)


_FIELDS: dict[int, tuple[object, DistanceField]] = {}  # id(grid) -> (grid, its field); a few maps at most


def shared_field(grid) -> DistanceField:
    """The distance field of `grid` (over the grid padded by the field's cap, DistanceField
    margin_m), built at its first call and shared by every later one."""
    hit = _FIELDS.get(id(grid))
    if hit is not None and hit[0] is grid:
        return hit[1]
    if len(_FIELDS) >= 4:
        _FIELDS.clear()
    # padded by the cap with unknown space: a map is often cropped with its outer walls on the
    # image border, and a return just beyond the border is a hit on that wall, not a misfit
    field = DistanceField(grid, max_distance_m=FIELD_MAX_DISTANCE_M, margin_m=FIELD_MAX_DISTANCE_M)
    _FIELDS[id(grid)] = (grid, field)
    return field


def _thin(pts: np.ndarray, max_points: int) -> np.ndarray:
    pts = np.asarray(pts, dtype=float)
    if len(pts) > max_points:
        pts = pts[np.linspace(0, len(pts) - 1, max_points).astype(int)]
    return pts


def correlative_search(
    field: DistanceField,
    points_base: np.ndarray,
    centre: np.ndarray,
    *,
    radius_m: float,
    step_m: float,
    radius_rad: float,
    step_rad: float,
    sigma_m: float = 0.05,
    top: int = 3,
    max_points: int = 100,
) -> list[np.ndarray]:
    """The `top` best poses (x, y, yaw) of an exhaustive search over a window around `centre`
    (+-radius_m in x and y, +-radius_rad in yaw): each candidate scored by the sum of
    exp(-d^2 / 2 sigma^2) over the scan points (d: distance to the nearest wall), one numpy
    evaluation per yaw. The seeds of a match when a guess may sit outside the matcher's basin."""
    pts = _thin(points_base, max_points)
    offs = np.arange(-radius_m, radius_m + 1e-9, step_m)
    dx, dy = (g.ravel() for g in np.meshgrid(offs, offs, indexing="ij"))
    yaws = centre[2] + np.arange(-radius_rad, radius_rad + 1e-9, step_rad)
    scores = np.empty((len(yaws), len(dx)))
    shifts = _cell_shifts(field, dx, dy)
    for i, yaw in enumerate(yaws):
        c, s = math.cos(yaw), math.sin(yaw)
        wx = c * pts[:, 0] - s * pts[:, 1] + centre[0]
        wy = s * pts[:, 0] + c * pts[:, 1] + centre[1]
        if shifts is not None:
            d = _shifted_distance(field, np.stack([wx, wy], axis=1), *shifts)
        else:
            xy = np.stack([(wx[None, :] + dx[:, None]).ravel(), (wy[None, :] + dy[:, None]).ravel()], axis=1)
            d = field.distance(xy).reshape(len(dx), len(pts))
        scores[i] = np.exp(-0.5 * (d / sigma_m) ** 2).sum(axis=1)
    order = np.argsort(scores, axis=None)[::-1]
    out: list[np.ndarray] = []
    for flat in order:
        i, j = divmod(int(flat), len(dx))
        pose = np.array([centre[0] + dx[j], centre[1] + dy[j], wrap_angle(yaws[i])])
        if all(math.hypot(*(pose[:2] - q[:2])) > 2 * step_m or abs(wrap_angle(pose[2] - q[2])) > 2 * step_rad for q in out):
            out.append(pose)
        if len(out) >= top:
            break
    return out


def _cell_shifts(field: DistanceField, dx: np.ndarray, dy: np.ndarray):
    """The world offsets (dx, dy) as whole-cell (row, col) shifts of the field's grid, or None when
    they are not whole cells (or the grid is rotated)."""
    grid = field.grid
    if grid.origin[2] != 0.0:
        return None
    di, dj = dy / grid.resolution, dx / grid.resolution
    ri, rj = np.rint(di), np.rint(dj)
    if np.abs(di - ri).max(initial=0.0) > 1e-6 or np.abs(dj - rj).max(initial=0.0) > 1e-6:
        return None
    return ri.astype(np.int64), rj.astype(np.int64)


def _shifted_distance(field: DistanceField, xy: np.ndarray, di: np.ndarray, dj: np.ndarray) -> np.ndarray:
    """field.distance at the world points xy (n x 2) shifted by (di, dj) whole cells (row, col):
    len(di) x n. A whole-cell shift leaves each point's bilinear weights as they are, so the
    points are put on the grid once and only the cells read move."""
    grid, dist = field.grid, field.distance_grid
    h, w = dist.shape
    res = grid.resolution
    r = (xy[:, 1] - grid.origin[1]) / res - 0.5
    c = (xy[:, 0] - grid.origin[0]) / res - 0.5
    r0, c0 = np.floor(r).astype(np.int64), np.floor(c).astype(np.int64)
    fr, fc = r - r0, c - c0
    R, C = r0[None, :] + di[:, None], c0[None, :] + dj[:, None]  # shifts x points
    inside = (R >= 0) & (C >= 0) & (R < h - 1) & (C < w - 1)
    R, C = np.clip(R, 0, h - 2), np.clip(C, 0, w - 2)
    flat = dist.ravel()
    k = R * w + C
    v = (flat[k] * ((1 - fr) * (1 - fc)) + flat[k + w] * (fr * (1 - fc)) + flat[k + 1] * ((1 - fr) * fc) + flat[k + w + 1] * (fr * fc))
    return np.where(inside, v, field.max_distance_m)


class GlobalSearch:
    """A coarse exhaustive scan search over the whole map's free space: candidate positions on a
    lattice of free cells (at most `max_positions`, spacing at least `step_m`), every
    `yaw_step_rad`, each scored by the sum over the scan points of exp(-d^2 / 2 sigma^2) read at
    the nearest cell (d: distance to the nearest wall; sigma = 0.6 x the spacing, so a lattice
    point next to the pose still scores high)."""

    def __init__(self, field: DistanceField, *, yaw_step_rad: float, max_positions: int, step_m: float = 0.0) -> None:
        grid = field.grid
        res = grid.resolution
        free = np.argwhere(grid.free)
        area = len(free) * res * res
        step = max(step_m, 2 * res, math.sqrt(area / max(max_positions, 1)) if len(free) else step_m)
        stride = max(1, int(round(step / res)))
        while True:
            keep = (free[:, 0] % stride == 0) & (free[:, 1] % stride == 0)
            if keep.sum() <= max(max_positions, 1):
                break
            stride += 1
        self.cells = free[keep]  # row, col of the candidate positions
        self.step_m = stride * res
        sigma = 0.6 * self.step_m
        self.score = np.exp(-0.5 * (field.distance_grid / sigma) ** 2)  # H x W
        self.grid = grid
        self.centres = grid.cell_to_world(self.cells)  # world x, y of the candidate positions
        self.yaws = np.arange(-math.pi, math.pi, yaw_step_rad)

    def search(self, points_base: np.ndarray, top: int, *, max_points: int = 60, separation_m: float = 1.0) -> list[np.ndarray]:
        """The `top` best poses (x, y, yaw, world frame), at least separation_m (or 30 deg) apart."""
        pts = _thin(points_base, max_points)
        if not len(self.cells) or not len(pts):
            return []
        g = self.grid
        res = g.resolution
        h, w = self.score.shape
        rows, cols = self.cells[:, 0][:, None], self.cells[:, 1][:, None]
        flat = self.score.ravel()
        best = np.empty((len(self.yaws), len(self.cells)))
        for i, yaw in enumerate(self.yaws):  # yaw in the grid's frame
            c, s = math.cos(yaw), math.sin(yaw)
            dc = np.rint((c * pts[:, 0] - s * pts[:, 1]) / res).astype(np.int64)  # cells from the cell centre
            dr = np.rint((s * pts[:, 0] + c * pts[:, 1]) / res).astype(np.int64)
            r = rows + dr[None, :]  # positions x points: the cell each point falls in, clipped to the grid
            np.clip(r, 0, h - 1, out=r)
            q = cols + dc[None, :]
            np.clip(q, 0, w - 1, out=q)
            r *= w
            r += q
            best[i] = flat.take(r).sum(axis=1)
        order = np.argsort(best, axis=None)[::-1]
        centres = self.centres
        out: list[np.ndarray] = []
        for flat in order[: 50 * top]:
            i, j = divmod(int(flat), len(self.cells))
            pose = np.array([centres[j, 0], centres[j, 1], wrap_angle(self.yaws[i] + g.origin[2])])
            if all(math.hypot(*(pose[:2] - q[:2])) > separation_m or abs(wrap_angle(pose[2] - q[2])) > math.radians(30.0) for q in out):
                out.append(pose)
            if len(out) >= top:
                break
        return out


def scan_log_likelihood(
    field: DistanceField,
    points_base: np.ndarray,
    origin_base: np.ndarray,
    pose: np.ndarray,
    *,
    sigma_m: float,
    p_rand: float,
    p_through: float,
) -> float:
    """Mean log-likelihood per beam of the scan points (n x 2, base_link, beams from
    `origin_base`) at `pose` (x, y, yaw): a return at distance d from the nearest wall has
    likelihood (1 - p_rand) exp(-d^2 / 2 sigma^2) + p_rand (a wall hit, or a random return from
    something unmapped); a beam that passes through a mapped wall (DistanceField.see_through)
    has p_through instead: the map says it could not have got there."""
    pts = np.asarray(points_base, dtype=float)
    if not len(pts):
        return float("-inf")
    c, s = math.cos(pose[2]), math.sin(pose[2])
    R = np.array([[c, -s], [s, c]])
    xy = pts @ R.T + pose[:2]  # n x 2, world
    d = field.distance(xy)
    like = (1.0 - p_rand) * np.exp(-0.5 * (d / sigma_m) ** 2) + p_rand
    through = field.see_through(R @ np.asarray(origin_base, float)[:2] + pose[:2], xy)
    like = np.where(through, p_through, like)
    return float(np.mean(np.log(like)))


def refine_near(matcher, field: DistanceField, pts: np.ndarray, origin: np.ndarray, centre: np.ndarray, *, radius_m: float,
                step_m: float, radius_rad: float, sigma_m: float, p_rand: float, p_through: float):
    """The best-scoring (scan_log_likelihood) scan match started from `centre` and from the best
    poses of a correlative search around it (a proposal can sit outside the matcher's basin);
    None when every match leaves the window. A degenerate match (an aisle, a corridor) is kept
    too: where the scans cannot tell positions apart, every look-alike must stay a candidate."""
    seeds = [centre] + correlative_search(field, pts, centre, radius_m=radius_m, step_m=step_m, radius_rad=radius_rad,
                                          step_rad=math.radians(2.0))
    best, best_score = None, -math.inf
    scored: list[np.ndarray] = []
    for seed in seeds:
        pose, _ = aligned(matcher, pts, seed)
        if np.hypot(*(pose[:2] - centre[:2])) > radius_m:
            continue
        if any(abs(pose[0] - q[0]) < SAME_MATCH_M and abs(pose[1] - q[1]) < SAME_MATCH_M and abs(wrap_angle(pose[2] - q[2])) < SAME_MATCH_RAD
               for q in scored):
            continue  # seeds that converged into one minimum: scored once
        scored.append(pose)
        s = scan_log_likelihood(field, pts, origin, pose, sigma_m=sigma_m, p_rand=p_rand, p_through=p_through)
        if s > best_score:
            best, best_score = pose, s
    return best


def aligned(matcher, pts: np.ndarray, guess: np.ndarray) -> tuple[np.ndarray, float]:
    """(pose, fitness) of the scan match from `guess`, without the covariance where the matcher
    can skip it (FieldMatcher.align): a candidate pose is followed, not put into a graph."""
    align = getattr(matcher, "align", None)
    if align is not None:
        return align(pts, guess)
    res = matcher.match(pts, guess)
    return res.pose, res.fitness
