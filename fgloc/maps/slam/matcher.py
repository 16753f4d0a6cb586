"""2-D scan registration for mapping: point-to-line ICP against a local submap (front end and
loop refinement) and a correlative search over a likelihood grid (loop-closure place search).

Poses are planar (x, y, yaw) numpy arrays; points are n x 2 arrays. Everything is vectorised
over points (and, in the correlative search, over rotations and translations).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

__all__ = [
    "CorrelativeResult",
    "IcpResult",
    "Submap",
    "compose",
    "correlative_search",
    "icp_point_to_line",
    "inverse",
    "relative",
    "transform_points",
    "voxel_downsample",
]

log = logging.getLogger(__name__)


# ---------------------------------------------------------------- planar pose helpers

def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a (+) b for planar poses (3,)."""
    c, s = np.cos(a[2]), np.sin(a[2])
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], _wrap(a[2] + b[2])])


def inverse(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a[2]), np.sin(a[2])
    return np.array([-c * a[0] - s * a[1], s * a[0] - c * a[1], -a[2]])


def relative(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a^-1 (+) b."""
    return compose(inverse(a), b)


def _wrap(t: float) -> float:
    return float((t + np.pi) % (2 * np.pi) - np.pi)


def transform_points(pose: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Points (n x 2) in the frame `pose` -> world (n x 2)."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    return pts @ np.array([[c, s], [-s, c]]) + pose[:2]


def voxel_downsample(pts: np.ndarray, voxel_m: float, *, centroid: bool = False) -> np.ndarray:
    """One point per voxel_m square cell (the first, or the centroid of the cell's points): m x 2."""
    if len(pts) == 0:
        return pts
    keys = np.floor(pts / voxel_m).astype(np.int64)
    _, first, inverse = np.unique(keys[:, 0] * 1_000_003 + keys[:, 1], return_index=True, return_inverse=True)
    if not centroid:
        return pts[np.sort(first)]
    count = np.bincount(inverse)
    return np.stack([np.bincount(inverse, pts[:, 0]) / count, np.bincount(inverse, pts[:, 1]) / count], axis=1)


# ---------------------------------------------------------------- submap with normals

class Submap:
    """World points (n x 2) with unit normals from the local line fit of their neighbours, in a
    KD-tree. Points without a clear line (isolated, or scattered) are dropped."""

    def __init__(self, points: np.ndarray, *, neighbours: int = 10, normal_radius_m: float = 0.4, max_flatness: float = 0.25) -> None:
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        if len(pts) >= neighbours:
            tree = cKDTree(pts)
            dist, idx = tree.query(pts, k=neighbours, distance_upper_bound=normal_radius_m)
            ok_nb = np.isfinite(dist)  # n x k
            count = ok_nb.sum(axis=1)
            idx = np.where(ok_nb, idx, np.arange(len(pts))[:, None])
            nb = pts[idx]  # n x k x 2
            w = ok_nb[..., None].astype(float)
            mean = (nb * w).sum(axis=1) / np.maximum(count, 1)[:, None]
            d = (nb - mean[:, None, :]) * w
            cxx = (d[..., 0] ** 2).sum(1)
            cyy = (d[..., 1] ** 2).sum(1)
            cxy = (d[..., 0] * d[..., 1]).sum(1)
            # smallest eigenvector of [[cxx, cxy], [cxy, cyy]]: the normal
            theta = 0.5 * np.arctan2(2 * cxy, cxx - cyy)  # direction of the line
            normals = np.stack([-np.sin(theta), np.cos(theta)], axis=1)
            tr = cxx + cyy
            det = cxx * cyy - cxy**2
            lam_small = 0.5 * tr - np.sqrt(np.maximum(0.25 * tr**2 - det, 0.0))
            lam_big = tr - lam_small
            good = (count >= 4) & (lam_small < max_flatness * np.maximum(lam_big, 1e-12))
            pts, normals = pts[good], normals[good]
        else:
            normals = np.zeros((0, 2))
            pts = np.zeros((0, 2))
        self.points = pts  # m x 2
        self.normals = normals  # m x 2
        self.tree = cKDTree(pts) if len(pts) else None

    def __len__(self) -> int:
        return len(self.points)


@dataclass(frozen=True, slots=True)
class IcpResult:
    pose: np.ndarray  # 3, world pose of the scan
    inlier_ratio: float  # share of scan points within `inlier_m` of the submap surface
    rms_m: float  # RMS point-to-line distance of the inliers
    information: np.ndarray  # 3 x 3, J^T J / sigma^2 of the final fit (without the prior)
    iterations: int


def icp_point_to_line(
    submap: Submap,
    scan_pts: np.ndarray,
    initial: np.ndarray,
    *,
    prior: np.ndarray | None = None,
    prior_sigma: np.ndarray | None = None,
    max_iterations: int = 20,
    max_correspondence_m: tuple[float, ...] = (0.5, 0.3, 0.2, 0.12),
    huber_m: float = 0.02,
    inlier_m: float = 0.05,
    sigma_m: float = 0.03,
    range_scale_m: float = 4.0,
) -> IcpResult:
    """Point-to-line ICP (Gauss-Newton, Huber weights) of `scan_pts` (n x 2, scan frame) against
    `submap`, from `initial` (world pose). `prior` with `prior_sigma` (3) adds a Gaussian prior
    on the pose (the odometry prediction), which keeps corridors from sliding. Range noise grows
    with range: a point at range r has its Huber width, inlier gate and sigma scaled by
    1 + r / `range_scale_m`."""
    pose = np.asarray(initial, dtype=float).copy()
    scale_all = 1.0 + np.hypot(scan_pts[:, 0], scan_pts[:, 1]) / range_scale_m  # n
    if submap.tree is None or len(scan_pts) < 5:
        return IcpResult(pose, 0.0, np.inf, np.zeros((3, 3)), 0)
    p_info = None if prior is None else np.diag(1.0 / np.asarray(prior_sigma) ** 2)
    it = 0
    H_data = np.zeros((3, 3))
    for it in range(1, max_iterations + 1):
        stage = min((it - 1) // 3, len(max_correspondence_m) - 1)
        max_d = max_correspondence_m[stage]
        world = transform_points(pose, scan_pts)  # n x 2
        dist, idx = submap.tree.query(world, distance_upper_bound=max_d)
        ok = np.isfinite(dist)
        if ok.sum() < 5:
            break
        q = submap.points[idx[ok]]
        n = submap.normals[idx[ok]]
        w_pts = world[ok]
        r = np.sum(n * (w_pts - q), axis=1)  # m
        rp = w_pts - pose[:2]  # rotated scan points
        J = np.stack([n[:, 0], n[:, 1], n[:, 0] * -rp[:, 1] + n[:, 1] * rp[:, 0]], axis=1)  # m x 3
        sc = scale_all[ok]
        a = np.abs(r) / sc
        wgt = np.where(a <= huber_m, 1.0, huber_m / np.maximum(a, 1e-12)) / sc**2
        H_data = (J * wgt[:, None]).T @ J / sigma_m**2
        g = (J.T @ (wgt * r)) / sigma_m**2
        H = H_data.copy()
        if p_info is not None:
            e = pose - prior
            e[2] = _wrap(e[2])
            H += p_info
            g = g + p_info @ e
        try:
            dx = -np.linalg.solve(H + 1e-9 * np.eye(3), g)
        except np.linalg.LinAlgError:
            break
        pose = pose + dx
        pose[2] = _wrap(pose[2])
        if stage == len(max_correspondence_m) - 1 and np.abs(dx[:2]).max() < 1e-4 and abs(dx[2]) < 1e-4:
            break
    world = transform_points(pose, scan_pts)
    dist, idx = submap.tree.query(world, distance_upper_bound=3 * inlier_m * scale_all.max())
    ok = np.isfinite(dist) & (dist < 3 * inlier_m * scale_all)
    if ok.any():
        r = np.abs(np.sum(submap.normals[idx[ok]] * (world[ok] - submap.points[idx[ok]]), axis=1)) / scale_all[ok]
        inl = r < inlier_m
        ratio = float(inl.sum()) / len(scan_pts)
        rms = float(np.sqrt(np.mean(r[inl] ** 2))) if inl.any() else np.inf
    else:
        ratio, rms = 0.0, np.inf
    return IcpResult(pose, ratio, rms, H_data, it)


# ---------------------------------------------------------------- correlative search

@dataclass(frozen=True, slots=True)
class CorrelativeResult:
    pose: np.ndarray  # 3, best world pose
    score: float  # mean likelihood of the scan points at the best pose, 0..1


class LikelihoodGrid:
    """exp(-d^2 / 2 sigma^2) of the distance d to the nearest submap point, on a grid, with a
    coarse max-pooled copy (an upper bound for branch-and-bound-style pruning)."""

    def __init__(self, points: np.ndarray, *, resolution: float = 0.05, sigma_m: float = 0.07,
                 margin_m: float = 3.0, coarse: int = 4) -> None:
        lo = points.min(axis=0) - margin_m
        hi = points.max(axis=0) + margin_m
        shape = np.ceil((hi - lo) / resolution).astype(int) + 1  # (nx, ny)
        occ = np.zeros((shape[1], shape[0]), dtype=bool)  # rows = y
        c = np.floor((points - lo) / resolution).astype(int)
        occ[c[:, 1], c[:, 0]] = True
        d = ndimage.distance_transform_edt(~occ) * resolution
        self.fine = np.exp(-0.5 * (d / sigma_m) ** 2)  # H x W
        self.coarse_factor = coarse
        self.coarse = ndimage.maximum_filter(self.fine, size=2 * coarse + 1, mode="constant")
        self.origin = lo
        self.resolution = resolution
        self._padded: dict[int, tuple[np.ndarray, np.ndarray, int]] = {}

    def score(self, table: np.ndarray, world: np.ndarray) -> np.ndarray:
        """Mean likelihood over the last-but-one axis of world points (... x n x 2) -> ..."""
        c = np.floor((world - self.origin) / self.resolution).astype(np.int64)
        h, w = table.shape
        inside = (c[..., 0] >= 0) & (c[..., 0] < w) & (c[..., 1] >= 0) & (c[..., 1] < h)
        v = table[np.clip(c[..., 1], 0, h - 1), np.clip(c[..., 0], 0, w - 1)]
        return np.where(inside, v, 0.0).mean(axis=-1)


def _padded(grid: "LikelihoodGrid", pad: int) -> tuple[np.ndarray, np.ndarray, int]:
    """The fine and coarse tables with `pad` zero cells on every side, flattened, and their row
    length (cached per pad on the grid)."""
    key = int(pad)
    if key not in grid._padded:
        fine = np.pad(grid.fine, key).ravel()
        coarse = np.pad(grid.coarse, key).ravel()
        grid._padded[key] = (fine, coarse, grid.fine.shape[1] + 2 * key)
    return grid._padded[key]


def correlative_search(
    grid: LikelihoodGrid,
    scan_pts: np.ndarray,
    center: np.ndarray,
    *,
    window_m: float = 2.0,
    window_rad: float = np.radians(20.0),
    angle_step_rad: float = np.radians(1.0),
    top: int = 8,
) -> CorrelativeResult:
    """Exhaustive search of (x, y, yaw) in a window around `center`: a coarse pass on the
    max-pooled grid at the coarse step keeps the `top` best cells (their coarse score bounds the
    fine score from above), then a fine pass inside each at the grid resolution.

    Translations are whole cells, so a point's cell under a shift is its cell at `center` plus
    the shift in cells: each rotation costs one integer add and one gather per (shift, point),
    on tables padded with zeros so that no bounds test is needed inside the loop."""
    res = grid.resolution
    cf = grid.coarse_factor
    n_c = int(np.floor(window_m / (res * cf) + 1e-9))  # coarse steps each side
    span = n_c * cf + cf  # largest shift in cells (coarse window plus the fine pass)
    pad = 2 * span + 1
    fine_flat, coarse_flat, row = _padded(grid, 3 * span + 1)
    h, w = grid.fine.shape
    angles = center[2] + np.arange(-window_rad, window_rad + 1e-9, angle_step_rad)  # a
    ca, sa = np.cos(angles), np.sin(angles)
    rot = np.einsum("aij,nj->ani", np.stack([np.stack([ca, -sa], -1), np.stack([sa, ca], -1)], 1), scan_pts)  # a x n x 2
    cells = np.floor((rot + (center[:2] - grid.origin)) / res).astype(np.int64)  # a x n x 2 (x, y) at the centre
    # points far outside stay far outside under any shift (their likelihood is 0 either way)
    cx = np.clip(cells[..., 0], -pad, w - 1 + pad) + 3 * span + 1
    cy = np.clip(cells[..., 1], -pad, h - 1 + pad) + 3 * span + 1
    base = cy * row + cx  # a x n flat indices in the padded tables
    k = np.arange(-n_c, n_c + 1) * cf
    kx, ky = np.meshgrid(k, k, indexing="ij")
    shift_c = np.stack([kx.ravel(), ky.ravel()], 1)  # t x 2 cells
    off_c = shift_c[:, 1] * row + shift_c[:, 0]  # t
    inv_n = 1.0 / max(scan_pts.shape[0], 1)
    scores = np.empty((len(angles), len(off_c)))
    for a in range(len(angles)):  # a x t x n would not fit in memory for wide windows
        scores[a] = coarse_flat[base[a][None, :] + off_c[:, None]].sum(axis=1) * inv_n
    flat = np.argsort(scores.ravel())[::-1][:top]
    best_pose, best_score = center.copy(), -1.0
    m = np.arange(-cf, cf + 1)
    mx, my = np.meshgrid(m, m, indexing="ij")
    fine_c = np.stack([mx.ravel(), my.ravel()], 1)  # f x 2 cells
    for kk in flat:
        if scores.ravel()[kk] <= best_score:
            break  # the coarse score is an upper bound: nothing better can be inside
        a, ti = divmod(int(kk), len(off_c))
        sh = shift_c[ti] + fine_c  # f x 2
        s = fine_flat[base[a][None, :] + (sh[:, 1] * row + sh[:, 0])[:, None]].sum(axis=1) * inv_n
        j = int(np.argmax(s))
        if s[j] > best_score:
            best_score = float(s[j])
            best_pose = np.array([center[0] + sh[j, 0] * res, center[1] + sh[j, 1] * res, _wrap(angles[a])])
    return CorrelativeResult(best_pose, best_score)
