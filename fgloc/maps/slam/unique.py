"""How unique is a scan match along its weakest direction? A correlative check of the
registration's own covariance.

The point-to-line ICP's information (J^T J / sigma^2 over the matched points) treats every
point's residual as independent and describes only the curvature of the cost at the optimum.
In a corridor whose walls run on for metres, a few far or oblique points (door frames, a
distant end wall, the noise of the normals) give that curvature a width of 2-4 cm along the
corridor although the scan fits equally well 0.5 m further on: the registration then
overrides the odometry along the corridor with a confidence it does not have (a wrong local
minimum, or a submap smeared along the corridor, pulls it off by tens of centimetres).

`profile_information` looks at the match's cost over a wide window along its weakest
translation direction: the mean truncated point-to-line cost of the scan points, with the
pose shifted by s, for s in [-window, window]. The offsets whose cost is within one standard
error of the minimum (the spread of the per-point costs over sqrt(n): a difference the scan
cannot tell from noise) form the set of poses the scan cannot tell apart; its extent (the
threshold's crossings interpolated between samples), as a uniform distribution, is the
match's honest variance along that direction (never below what
the information already says). A sharp basin keeps a few cm; a flat corridor gets the
window's width, so the odometry prediction carries the motion along it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fgloc.maps.slam.matcher import Submap, transform_points

__all__ = ["ProfileCheck", "fuse_along_weak_direction", "profile_information"]


@dataclass(frozen=True, slots=True)
class ProfileCheck:
    information: np.ndarray  # 3 x 3 world-frame information with the weakest direction made honest
    direction: np.ndarray  # 2, world-frame weakest translation direction (unit)
    sd_hessian_m: float  # standard deviation along it from the ICP's information
    sd_profile_m: float  # ... from the cost profile (the extent of the indistinguishable offsets)


def _costs(submap: Submap, pts: np.ndarray, pose: np.ndarray, tau: np.ndarray,
           direction: np.ndarray | None = None) -> np.ndarray | tuple[np.ndarray, float]:
    """Per-point truncated point-to-line cost (0 on the surface, 1 at `tau` or beyond / unmatched).
    With a `direction` (2, unit) also the curvature of their mean along it at `pose`: the points
    inside their width rise as (r + s n.v)^2 / tau^2 when the pose is shifted by s."""
    world = transform_points(pose, pts)
    dist, idx = submap.tree.query(world, distance_upper_bound=3.0 * float(tau.max()))
    ok = np.isfinite(dist) & (dist < 3.0 * tau)
    rho = np.ones(len(pts))
    i = np.flatnonzero(ok)
    r = np.sum(submap.normals[idx[i]] * (world[i] - submap.points[idx[i]]), axis=1)
    rho[i] = np.minimum(r**2, tau[i] ** 2) / tau[i] ** 2
    if direction is None:
        return rho
    inl = np.abs(r) < tau[i]
    nv = submap.normals[idx[i[inl]]] @ direction
    return rho, float(np.sum(nv**2 / tau[i[inl]] ** 2)) / len(pts)


def _edge(offsets: np.ndarray, prof: np.ndarray, thr: float, k: int, side: int) -> float:
    """Where the profile crosses `thr` beyond its outermost sample `k` at or below it, on
    `side` (+1 / -1), by linear interpolation to the next sample (the window's edge when there
    is none): the extent of the indistinguishable offsets to a fraction of a step, so that a
    basin narrower than the sampling step is not widened to whole steps."""
    j = k + side
    if j < 0 or j >= len(offsets):
        return float(offsets[k])
    f = (thr - prof[k]) / max(prof[j] - prof[k], 1e-12)
    return float(offsets[k] + np.clip(f, 0.0, 1.0) * (offsets[j] - offsets[k]))


def profile_information(submap: Submap, pts: np.ndarray, pose: np.ndarray, information: np.ndarray, *,
                        window_m: float, step_m: float = 0.025, inlier_m: float = 0.05,
                        range_scale_m: float = 4.0, calibrated: bool = False) -> ProfileCheck | None:
    """The registration's information with its weakest translation direction's variance raised
    to what the cost profile over +-`window_m` along it supports. `inlier_m` and
    `range_scale_m` are the ICP's (a point at range r has the width inlier_m * (1 + r / range_scale_m)).
    `calibrated`: compare the extent with the one the cost's own curvature predicts (below);
    otherwise the extent itself is the deviation (whatever the basin's shape).
    None when the match has too few points or no information to profile."""
    H = 0.5 * (np.asarray(information, float) + np.asarray(information, float).T)
    if submap.tree is None or len(pts) < 10 or H[2, 2] <= 0:
        return None
    S = H[:2, :2] - np.outer(H[:2, 2], H[2, :2]) / H[2, 2]  # translation information, yaw marginalised
    lam, vec = np.linalg.eigh(S)
    v = vec[:, 0]
    sd_h = 1.0 / np.sqrt(max(lam[0], 1e-12))
    tau = inlier_m * (1.0 + np.hypot(pts[:, 0], pts[:, 1]) / range_scale_m)
    offsets = np.arange(-window_m, window_m + 0.5 * step_m, step_m)
    at0, curv = _costs(submap, pts, pose, tau, v)
    prof = np.empty(len(offsets))
    for k, s in enumerate(offsets):
        shifted = np.array([pose[0] + s * v[0], pose[1] + s * v[1], pose[2]])
        prof[k] = at0.mean() if abs(s) < 0.5 * step_m else _costs(submap, pts, shifted, tau).mean()
    se = float(at0.std()) / np.sqrt(len(at0))
    thr = prof.min() + se
    inside = np.flatnonzero(prof <= thr)
    span = _edge(offsets, prof, thr, inside[-1], +1) - _edge(offsets, prof, thr, inside[0], -1)
    sd_p = span / np.sqrt(12.0)  # a uniform distribution over the indistinguishable offsets
    censored = inside[0] == 0 or inside[-1] == len(offsets) - 1  # flat to the window's edge
    if calibrated and not censored:
        # The same threshold on the profile the cost's own curvature at the match predicts (a
        # quadratic basin: the mean cost rises by curv * s^2). A basin as sharp as its curvature
        # says has the extent of that quadratic and keeps the information's deviation: the
        # threshold's width is then a property of the threshold, not of the match. One flatter
        # than its curvature (a dimple of a few points in a valley) is widened by the ratio of
        # the two extents. Flat to the window's edge, the extent is censored: the uniform over
        # the window stands.
        pred = at0.mean() + curv * offsets**2
        kq = np.flatnonzero(pred <= at0.mean() + se)
        span_q = _edge(offsets, pred, at0.mean() + se, kq[-1], +1) - _edge(offsets, pred, at0.mean() + se, kq[0], -1)
        sd_p = sd_h * span / max(span_q, 1e-9)
    out = H
    if sd_p > sd_h:
        C = np.linalg.inv(H + 1e-9 * np.eye(3))
        vv = np.zeros((3, 3))
        vv[:2, :2] = np.outer(v, v)
        C = C + (sd_p**2 - float(v @ C[:2, :2] @ v)) * vv
        out = np.linalg.inv(C)
        out = 0.5 * (out + out.T)
    return ProfileCheck(out, v, float(sd_h), float(sd_p))


def fuse_along_weak_direction(pred: np.ndarray, pose: np.ndarray, check: ProfileCheck, prior_sigma_m: float,
                              prior_center: np.ndarray | None) -> np.ndarray:
    """The registered `pose` with its offset from the odometry prediction `pred` along the weak
    direction re-weighted by the honest information. The ICP that gave `pose` fused the data's
    along-direction information 1 / sd_hessian^2 with a prior of `prior_sigma_m` at
    `prior_center` (None: no prior); undoing that gives the data's own offset, which is then
    fused with the prediction (the same sigma) at 1 / sd_profile^2."""
    if check.sd_profile_m <= check.sd_hessian_m:
        return pose
    h, h2, p = 1.0 / check.sd_hessian_m**2, 1.0 / check.sd_profile_m**2, 1.0 / prior_sigma_m**2
    v = check.direction
    a = float(v @ (np.asarray(pose[:2], float) - pred[:2]))  # the match's offset along v
    if prior_center is None:
        z = a
    else:
        c = float(v @ (np.asarray(prior_center[:2], float) - pred[:2]))
        z = c + (a - c) * (h + p) / h  # the data's own optimum along v, without the prior
    out = np.asarray(pose, float).copy()
    out[:2] += (h2 / (h2 + p) * z - a) * v
    return out
