"""Distance-field Gauss-Newton scan-to-map registration (3-DoF SE(2)).

Each scan point p_i (base_link) is moved by the pose (x, y, yaw): q_i = R(yaw) p_i + t; its
residual is the map's distance field D(q_i) (distance to the nearest occupied cell), its
Jacobian grad D(q_i)^T [I_2, dR/dyaw p_i]. Huber weights, points farther than
`max_distance_m` from the map (unmapped clutter) are left out; with `redescend` = (a, b) the
weights also fall to 0 at a + b x the point's range (Tukey's biweight: a surface that moved since
mapping pulls nothing; `outlier_cuts`). The covariance is the sandwich
H^-1 (sum w_i^2 r_i^2 J_i J_i^T) H^-1 of the inliers (the range noise grows with range, so the
far walls that fix the along-corridor direction are the noisiest: one pooled residual variance
gets the shape wrong; made the straight route overconfident along track and underconfident
across), times n / n_eff from the lag-1 autocorrelation of the residuals along the scan
(neighbouring beams share map-discretisation errors), times `covariance_scale`, plus an optional
floor; fitness is the share of inliers; the match
is degenerate when the smallest eigenvalue of the per-point information is below
`min_eigenvalue` (a long featureless corridor leaves the along-corridor direction weak); its
eigenvector is returned as `weak_direction`, and the covariance of a degenerate match is computed
as if that direction had `min_eigenvalue` of information per point (users such as the factor
graph's partial factor replace it there).
"""

from __future__ import annotations

import logging
import math

import numpy as np

from fgloc.maps.field import DistanceField
from fgloc.match.base import MatchResult, ScanMatcher

__all__ = ["FieldMatcher", "bilinear_distance_and_gradient", "field_statistics"]

log = logging.getLogger(__name__)


def _corners(field: DistanceField) -> np.ndarray:
    """The four corner values of every bilinear patch, (H-1) x (W-1) x 4, built once per field."""
    f4 = getattr(field, "_fgloc_corners", None)
    if f4 is None:
        f = field.distance_grid
        f4 = np.ascontiguousarray(np.stack([f[:-1, :-1], f[1:, :-1], f[:-1, 1:], f[1:, 1:]], axis=-1))
        field._fgloc_corners = f4  # cached on the field (DistanceField has no __slots__)
    return f4


def bilinear_distance_and_gradient(field: DistanceField, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance (n) and the exact gradient of its bilinear interpolant (n x 2, world x y) at
    world points (n x 2). (Central-difference gradients interpolated bilinearly are not the
    interpolant's slope: near a wall they are too small and Gauss-Newton overshoots.)"""
    grid = field.grid
    res = grid.resolution
    x0, y0, yaw = grid.origin
    c, s = np.cos(yaw), np.sin(yaw)
    dx, dy = xy[:, 0] - x0, xy[:, 1] - y0
    gr = (-s * dx + c * dy) / res - 0.5  # continuous row, cell centres at integers
    gc = (c * dx + s * dy) / res - 0.5
    f4 = _corners(field)  # (H-1) x (W-1) x 4
    h, w = field.distance_grid.shape
    r0f = np.floor(gr)
    c0f = np.floor(gc)
    inside = (r0f >= 0) & (c0f >= 0) & (r0f < h - 1) & (c0f < w - 1)
    np.minimum(np.maximum(r0f, 0.0, out=r0f), h - 2, out=r0f)
    np.minimum(np.maximum(c0f, 0.0, out=c0f), w - 2, out=c0f)
    fr = gr - r0f
    fc = gc - c0f
    np.minimum(np.maximum(fr, 0.0, out=fr), 1.0, out=fr)
    np.minimum(np.maximum(fc, 0.0, out=fc), 1.0, out=fc)
    flat = (r0f * (w - 1) + c0f).astype(np.int64)
    corners = np.take(f4.reshape(-1, 4), flat, axis=0)  # n x 4
    f00, f10, f01, f11 = corners[:, 0], corners[:, 1], corners[:, 2], corners[:, 3]
    top = f00 + fc * (f01 - f00)  # interpolated along the row r0, and along the row r0 + 1
    bot = f10 + fc * (f11 - f10)
    dr = bot - top
    d = top + fr * dr
    d_row = dr / res
    left = f01 - f00
    d_col = (left + fr * ((f11 - f10) - left)) / res
    g = np.empty((len(d), 2))
    g[:, 0] = c * d_col - s * d_row
    g[:, 1] = s * d_col + c * d_row
    out = ~inside
    if out.any():
        d[out] = field.max_distance_m
        g[out] = 0.0
    return d, g


def _patches(field: DistanceField) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per field, built once: the bilinear patches' coefficients (a, b, c, e) with
    D = a + b fc + c fr + e fr fc inside a patch (fr, fc the fractional row and column), as
    (H-1) (W-1) x 4; the world -> (column, row) map (2 x 2, and its offset: cell centres at
    integers); the last patch index per axis (column, row)."""
    cached = getattr(field, "_fgloc_patches", None)
    if cached is None:
        f4 = _corners(field)
        f00, f10, f01, f11 = f4[..., 0], f4[..., 1], f4[..., 2], f4[..., 3]
        coef = np.ascontiguousarray(np.stack([f00, f01 - f00, f10 - f00, f11 - f10 - f01 + f00], axis=-1).reshape(-1, 4))
        grid = field.grid
        x0, y0, yaw = grid.origin
        c, s = np.cos(yaw), np.sin(yaw)
        A = np.array([[c, -s], [s, c]]) / grid.resolution  # world xy (row vector) -> (column, row)
        off = -np.array([x0, y0]) @ A - 0.5
        h, w = field.distance_grid.shape
        cached = coef, A, off, np.array([w - 2.0, h - 2.0])
        field._fgloc_patches = cached  # cached on the field (DistanceField has no __slots__)
    return cached


def _residuals_jacobian(field: DistanceField, points: np.ndarray, pose: np.ndarray):
    """Residuals (n) and Jacobians (n x 3) of the distance field at the moved points: the
    bilinear interpolant of bilinear_distance_and_gradient and its exact gradient, with the
    pose and the grid's placement folded into one 2 x 2 map (a few array operations per call:
    at a few hundred points numpy's per-call cost, not the arithmetic, is what a match costs)."""
    coef, A, off, last = _patches(field)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    px, py = points[:, 0], points[:, 1]
    rx = c * px - s * py  # rotated points, n
    ry = s * px + c * py
    x, y = float(pose[0]), float(pose[1])
    gc = A[0, 0] * rx + A[1, 0] * ry + (x * A[0, 0] + y * A[1, 0] + off[0])  # continuous column and row, n
    gr = A[0, 1] * rx + A[1, 1] * ry + (x * A[0, 1] + y * A[1, 1] + off[1])
    c0, r0 = np.floor(gc), np.floor(gr)
    out = (c0 < 0.0) | (c0 > last[0]) | (r0 < 0.0) | (r0 > last[1])  # outside the field's patches
    clipped = bool(out.any())
    if clipped:
        np.minimum(np.maximum(c0, 0.0, out=c0), last[0], out=c0)
        np.minimum(np.maximum(r0, 0.0, out=r0), last[1], out=r0)
    fc, fr = gc - c0, gr - r0  # in [0, 1) inside (clipped to [0, 1] outside, where the result is replaced)
    k = np.take(coef, (r0 * (last[0] + 1.0) + c0).astype(np.int64), axis=0)  # n x 4
    d_row = k[:, 2] + k[:, 3] * fc  # the interpolant's slope along the row axis (per cell), and along the column axis
    d_col = k[:, 1] + k[:, 3] * fr
    d = k[:, 0] + k[:, 1] * fc + fr * d_row
    J = np.empty((len(points), 3))
    gx = A[0, 0] * d_col + A[0, 1] * d_row  # world gradient: (column, row) slopes through the grid map
    gy = A[1, 0] * d_col + A[1, 1] * d_row
    J[:, 0] = gx
    J[:, 1] = gy
    J[:, 2] = gy * rx - gx * ry
    if clipped:
        d[out] = field.max_distance_m
        J[out] = 0.0
    return d, J


def _weights(d: np.ndarray, huber_m: float, max_distance_m: float, cut: np.ndarray | None = None) -> np.ndarray:
    """Huber weights, 0 beyond `max_distance_m`; with `cut` (per point, m) they also redescend
    (Tukey's biweight (1 - (d / cut)^2)^2, 0 beyond the cut)."""
    w = np.where(d <= huber_m, 1.0, huber_m / np.maximum(d, 1e-12))
    w[d > max_distance_m] = 0.0
    if cut is not None:
        u = np.minimum(d / cut, 1.0)
        w *= (1.0 - u * u) ** 2
    return w


def outlier_cuts(points: np.ndarray, redescend: tuple[float, float] | None) -> np.ndarray | None:
    """Per point residual beyond which it has no weight: a + b x its range (the point's distance
    from base_link, the laser's range up to the mount offset), for `redescend` = (a, b); None
    when off (a <= 0). A point's expected residual grows with range (range noise is a share of
    the range, and a small heading error moves far points more), so a fixed cut would either
    drop the far returns that fix the along-track position or keep near ones that are not on
    any mapped surface. Huber alone gives every point within max_distance_m a pull bounded but
    not zero: a surface that moved a few decimetres (furniture, a door), seen by many points,
    then pulls the match onto the stale map's copy of it, a second minimum the gate cannot see
    because the match drifts there scan by scan."""
    if redescend is None or redescend[0] <= 0:
        return None
    a, b = redescend
    return a + b * np.hypot(points[:, 0], points[:, 1])


def field_statistics(
    field: DistanceField,
    points: np.ndarray,
    pose: np.ndarray,
    *,
    huber_m: float,
    redescend: tuple[float, float] | None = None,
    max_distance_m: float,
    covariance_scale: float,
    min_eigenvalue: float,
    min_sigma_m: float = 0.005,
    iterations: int = 0,
    beam_correlation: bool = True,
    floor_sigma: tuple[float, float] = (0.0, 0.0),
    sandwich: bool = True,
    huber_curvature: bool = False,
) -> MatchResult:
    """Covariance, fitness and degeneracy of `pose` from the distance field (also used to score
    the poses the ICP back ends return, so every back end reports the same kind of covariance)."""
    d, J = _residuals_jacobian(field, points, pose)
    return _statistics(d, J, pose, len(points), huber_m=huber_m, max_distance_m=max_distance_m, covariance_scale=covariance_scale,
                       cut=outlier_cuts(points, redescend),
                       min_eigenvalue=min_eigenvalue, min_sigma_m=min_sigma_m, iterations=iterations,
                       beam_correlation=beam_correlation, floor_sigma=floor_sigma, sandwich=sandwich, huber_curvature=huber_curvature)


def beam_inflation(r: np.ndarray, max_rho: float = 0.95) -> float:
    """n / n_eff of residuals `r` ordered by beam: (1 + rho) / (1 - rho) for their lag-1
    autocorrelation rho (AR(1)); neighbouring beams on one wall share map-discretisation and
    wall-placement errors, so n beams carry the information of fewer independent ones."""
    if len(r) < 4:
        return 1.0
    rc = r - r.mean()
    den = float(rc @ rc)
    if den <= 0.0:
        return 1.0
    rho = min(max(float(rc[1:] @ rc[:-1]) / den, 0.0), max_rho)
    return (1.0 + rho) / (1.0 - rho)


MAX_CURVATURE_INFLATION = 4.0  # the Huber-curvature sandwich never exceeds 4 x the Gauss-Newton-weight one (2 x sigma) in any direction


def _bounded(C: np.ndarray, C_ref: np.ndarray, kappa: float) -> np.ndarray:
    """C clipped to at most kappa x C_ref in every direction (Loewner order, through C_ref's
    Cholesky factor): with few points inside the Huber threshold the counted curvature is a
    noisy estimate of its expectation, and a match that fits badly (a kidnapped robot, a wrong
    minimum) would otherwise claim so little that no innovation gate could reject it."""
    try:
        L = np.linalg.cholesky(0.5 * (C_ref + C_ref.T))
    except np.linalg.LinAlgError:
        return C
    Li = np.linalg.inv(L)
    M = Li @ C @ Li.T
    e, U = np.linalg.eigh(0.5 * (M + M.T))
    return L @ (U * np.minimum(e, kappa)) @ U.T @ L.T


def _statistics(d, J, pose, n_points: int, *, huber_m, max_distance_m, covariance_scale, min_eigenvalue, min_sigma_m, iterations,
                beam_correlation: bool = True, floor_sigma: tuple[float, float] = (0.0, 0.0), sandwich: bool = True,
                huber_curvature: bool = False, cut: np.ndarray | None = None) -> MatchResult:
    w = _weights(d, huber_m, max_distance_m, cut)
    inl = w > 0
    n_in = int(inl.sum())
    n_fit = int(np.count_nonzero(d <= max_distance_m))  # fitness: the share near the map, with or without the redescending cut
    H = (J * w[:, None]).T @ J  # 3 x 3
    if n_in < 10:
        return MatchResult(np.asarray(pose, float), np.eye(3) * 1e6, n_in / max(n_points, 1), n_in, np.inf, True, np.zeros(3), iterations)
    var = float(np.sum(w[inl] * d[inl] ** 2) / max(n_in - 3, 1))
    var = max(var, min_sigma_m**2)
    eig, V = np.linalg.eigh(H / n_in)
    degenerate = bool(eig[0] < min_eigenvalue)
    if degenerate:
        # the weak direction gets min_eigenvalue per point (an exactly axis-aligned corridor
        # has none: H is singular); its covariance there means nothing (MatchResult.degenerate)
        H = H + n_in * (min_eigenvalue - eig[0]) * np.outer(V[:, 0], V[:, 0])
    try:
        Hi = np.linalg.inv(H)
        if sandwich:
            # the M-estimator's sandwich A^-1 B A^-1: B = sum psi(r)^2 J J^T (psi(r) = w r, the
            # Huber score, each |r| floored at min_sigma_m); A = sum psi'(r) J J^T, the curvature
            # of the robust cost, to which only the points inside the Huber threshold contribute
            # (psi' = 0 beyond it). The Gauss-Newton weights w = psi(r) / r would put the
            # down-weighted points into A too: far, noisy returns (range noise grows with range)
            # that alone fix the along-corridor position would then count as curvature they do
            # not give, and the match would be overconfident along the track.
            g = J[inl] * (w[inl] * np.sqrt(np.maximum(d[inl] ** 2, min_sigma_m**2)))[:, None]
            core = inl & (d <= huber_m)
            A = J[core].T @ J[core]
            if degenerate:
                A = A + n_in * (min_eigenvalue - eig[0]) * np.outer(V[:, 0], V[:, 0])
            # a direction no core point constrains gets a huge variance, never a zero one: a
            # ridge of lam per direction enters A, and as pseudo-points of min_sigma_m noise B
            lam = 1e-8 * n_in
            Ai = np.linalg.inv(A + lam * np.eye(3))
            meat = g.T @ g + lam * min_sigma_m**2 * np.eye(3)
            cov = Hi @ meat @ Hi
            if beam_correlation:
                cov = cov * beam_inflation(d[inl])
            # the weakest direction of the information (along a corridor, along the track in a
            # room seen end to end) takes the Huber-curvature sandwich's variance when larger
            v = V[:, 0]
            extra = float(v @ _bounded(Ai @ meat @ Ai, Hi @ meat @ Hi, MAX_CURVATURE_INFLATION) @ v) - float(v @ cov @ v)
            if huber_curvature and extra > 0:
                cov = cov + extra * np.outer(v, v)
            cov = cov * (n_in / max(n_in - 3, 1)) * covariance_scale
        else:
            cov = Hi * var * covariance_scale
            if beam_correlation:
                cov *= beam_inflation(d[inl])
        cov[0, 0] += floor_sigma[0] ** 2
        cov[1, 1] += floor_sigma[0] ** 2
        cov[2, 2] += floor_sigma[1] ** 2
    except np.linalg.LinAlgError:
        cov = np.eye(3) * 1e6
    return MatchResult(
        pose=np.asarray(pose, float),
        covariance=0.5 * (cov + cov.T),
        fitness=n_fit / n_points,
        inliers=n_in,
        rmse_m=float(np.sqrt(np.mean(d[inl] ** 2))),
        degenerate=degenerate,
        eigenvalues=eig,
        iterations=iterations,
        weak_direction=V[:, 0],
    )


class FieldMatcher(ScanMatcher):
    """Gauss-Newton on the distance field of `grid` (OccupancyGrid)."""

    name = "field"

    def __init__(
        self,
        grid,
        *,
        iterations: int = 6,
        huber_m: float = 0.03,
        max_distance_m: float = 0.25,
        covariance_scale: float = 1.0,
        min_eigenvalue: float = 0.02,
        tolerance: float = 5e-4,
        field: DistanceField | None = None,
        beam_correlation: bool = True,
        floor_sigma: tuple[float, float] = (0.0, 0.0),
        sandwich: bool = True,
        huber_curvature: bool = False,
        redescend: tuple[float, float] | None = None,
        redescend_min_share: float = 0.0,
    ) -> None:
        self.redescend = None if redescend is None else tuple(redescend)
        self.redescend_min_share = redescend_min_share
        self.fallbacks = 0  # matches the redescending cut could not hold (redescend_min_share): matched by Huber alone
        self.sandwich = sandwich
        self.huber_curvature = huber_curvature
        self.beam_correlation = beam_correlation
        self.floor_sigma = tuple(floor_sigma)
        # the field reaches past the map's border by its cap: a point beyond a cropped map's
        # edge reads its distance to the walls drawn there (DistanceField margin_m)
        field_max = max(1.0, 2 * max_distance_m)
        self.field = field if field is not None else DistanceField(grid, max_distance_m=field_max, margin_m=field_max)
        self.iterations = iterations
        self.huber_m = huber_m
        self.max_distance_m = max_distance_m
        self.covariance_scale = covariance_scale
        self.min_eigenvalue = min_eigenvalue
        self.tolerance = tolerance

    def match(self, points_base: np.ndarray, guess: np.ndarray) -> MatchResult:
        """Gauss-Newton from `guess`, at most `iterations` steps; stops once a step is below
        `tolerance`. The statistics (covariance, fitness, degeneracy) reuse the last
        linearisation, one step before the returned pose (that step is small by then: a
        fresh evaluation would cost as much as one more iteration for no measurable change).

        With the redescending cut and `redescend_min_share` > 0: when fewer than that share of
        the points near the map (within `max_distance_m`) lie within their cut at the converged
        pose, the match is redone from `guess` with Huber weights alone. A redescending cost's
        basin is no wider than its cut: a guess off by more than the cut (a kidnapping) leaves
        most points beyond it, none of them pulls, and the
        match stays near the guess however well another pose fits. A surface that moved since
        mapping is seen by a minority of the points while the rest still fit within their cuts:
        the cut is kept, and the moved surface pulls nothing."""
        pose, d, J, it, cut = self._iterate(points_base, guess)
        return _statistics(d, J, pose, len(points_base), huber_m=self.huber_m, max_distance_m=self.max_distance_m,
                           covariance_scale=self.covariance_scale, min_eigenvalue=self.min_eigenvalue, min_sigma_m=0.005, iterations=it, cut=cut,
                           beam_correlation=self.beam_correlation, floor_sigma=self.floor_sigma,
                           sandwich=self.sandwich, huber_curvature=self.huber_curvature)

    def align(self, points_base: np.ndarray, guess: np.ndarray) -> tuple[np.ndarray, float]:
        """(pose, fitness) of `match` without its covariance and degeneracy: the same Gauss-Newton
        steps, for callers that only follow a candidate pose (the recovery's hypotheses)."""
        pose, d, _, _, cut = self._iterate(points_base, guess)
        n_in = int(np.count_nonzero(_weights(d, self.huber_m, self.max_distance_m, cut) > 0))
        n = max(len(points_base), 1)
        return pose, (n_in if n_in < 10 else int(np.count_nonzero(d <= self.max_distance_m))) / n  # as _statistics

    def _iterate(self, points_base: np.ndarray, guess: np.ndarray):
        """The Gauss-Newton steps of `match` with the Huber fallback described there: (pose,
        residuals and Jacobian of the last linearisation, iterations, outlier cuts)."""
        cut = outlier_cuts(points_base, self.redescend)
        pose, d, J, it = self._gauss_newton(points_base, guess, cut)
        if cut is not None and self.redescend_min_share > 0:
            near = d <= self.max_distance_m
            if np.count_nonzero(near & (d < cut)) < self.redescend_min_share * np.count_nonzero(near):
                self.fallbacks += 1
                cut = None
                pose, d, J, it = self._gauss_newton(points_base, guess, None)
        return pose, d, J, it, cut

    def _gauss_newton(self, points_base: np.ndarray, guess: np.ndarray, cut: np.ndarray | None):
        """(pose, residuals and Jacobians of the last linearisation, iterations) from `guess`."""
        pose = np.array(guess, dtype=float)
        it = 0
        d = J = None
        for it in range(1, self.iterations + 1):
            d, J = _residuals_jacobian(self.field, points_base, pose)
            w = _weights(d, self.huber_m, self.max_distance_m, cut)
            Jw = J * w[:, None]
            H = Jw.T @ J
            H[0, 0] += 1e-6
            H[1, 1] += 1e-6
            H[2, 2] += 1e-6
            step = -np.linalg.solve(H, Jw.T @ d)
            np.minimum(np.maximum(step, -0.1, out=step), 0.1, out=step)
            pose += step
            if abs(step[0]) + abs(step[1]) + abs(step[2]) < self.tolerance:
                break
        return pose, d, J, it
