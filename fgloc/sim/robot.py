"""The car: a route controller that produces the true motion, skid-steer wheel kinematics,
quadrature encoders with slip, and the wheel odometry integrated with the nominal parameters.

The truth is sampled on the physics grid (step dt): `poses[k]` is the pose at step k, and the
body speed `v[k]`, yaw rate `w[k]` are held over [k, k+1) (exact arc integration).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from fgloc.errors import FglocError
from fgloc.sim.world import Follow, Route, Straight, Turn, Wait
from fgloc.types import wrap_angle

__all__ = ["Encoders", "Motion", "RouteController", "SkidSteerCar", "integrate_odometry"]

log = logging.getLogger(__name__)


@dataclass
class Motion:
    """True planar motion on the physics grid."""

    dt: float  # physics step, s
    poses: np.ndarray  # (K + 1) x 3: x, y, yaw of base_link in map
    v: np.ndarray  # K body forward speed over each step, m/s
    w: np.ndarray  # K yaw rate over each step, rad/s
    still_s: tuple[float, float] = (0.0, 0.0)  # standstill before and after the route, s
    stops: list = field(default_factory=list)  # (time from the start, duration) of each stop during it, s

    @property
    def steps(self) -> int:
        return len(self.v)


def _arc_step(pose: np.ndarray, v: float, w: float, dt: float) -> np.ndarray:
    x, y, th = pose
    d, dth = v * dt, w * dt
    if abs(dth) < 1e-9:
        hc, hs = np.cos(th + dth / 2), np.sin(th + dth / 2)
        return np.array([x + d * hc, y + d * hs, th + dth])
    r = d / dth
    return np.array([x + r * (np.sin(th + dth) - np.sin(th)), y - r * (np.cos(th + dth) - np.cos(th)), th + dth])


def _trapezoid(total: float, cruise: float, accel: float, dt: float) -> np.ndarray:
    """Per-step rates whose sum times dt is exactly `total` (sign included): ramp, cruise, ramp."""
    mag = abs(total)
    if mag == 0.0:
        return np.zeros(0)
    cruise = min(cruise, np.sqrt(mag * accel))  # triangle when too short to reach cruise
    t_ramp = cruise / accel
    duration = mag / cruise + t_ramp
    n = max(int(np.ceil(duration / dt)), 2)
    t = (np.arange(n) + 0.5) * dt * duration / (n * dt)  # step midpoints, stretched to n steps
    rate = np.minimum.reduce([np.full(n, cruise), accel * t, accel * (duration - t)])
    rate = np.maximum(rate, 0.0)
    rate *= mag / (rate.sum() * dt)
    return np.sign(total) * rate


def _fillet_path(points: np.ndarray, radius: float, ds: float) -> np.ndarray:
    """Polyline (n x 2) with each corner replaced by a circular arc, densified every ds, m x 2."""
    out = [points[0]]
    for i in range(1, len(points) - 1):
        a, p, b = points[i - 1], points[i], points[i + 1]
        u1, u2 = p - a, b - p
        l1, l2 = np.linalg.norm(u1), np.linalg.norm(u2)
        u1, u2 = u1 / l1, u2 / l2
        turn = np.arctan2(u1[0] * u2[1] - u1[1] * u2[0], u1 @ u2)
        if abs(turn) < 1e-3:
            out.append(p)
            continue
        tan_half = np.tan(abs(turn) / 2)
        t = min(radius * tan_half, 0.45 * l1, 0.45 * l2)
        r = t / tan_half
        p0 = p - u1 * t
        normal = np.array([-u1[1], u1[0]]) * np.sign(turn)
        centre = p0 + normal * r
        a0 = np.arctan2(p0[1] - centre[1], p0[0] - centre[0])
        n = max(int(np.ceil(abs(turn) * r / ds)), 2)
        ang = a0 + np.sign(turn) * np.linspace(0.0, abs(turn), n)
        out.extend(np.stack([centre[0] + r * np.cos(ang), centre[1] + r * np.sin(ang)], axis=1))
    out.append(points[-1])
    pts = np.asarray(out)
    dense = [pts[0]]
    for a, b in zip(pts[:-1], pts[1:]):
        n = max(int(np.ceil(np.linalg.norm(b - a) / ds)), 1)
        dense.extend(a + (b - a) * (np.arange(1, n + 1)[:, None] / n))
    dense = np.asarray(dense)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(dense, axis=0), axis=1) > 1e-9])
    return dense[keep]


class RouteController:
    """Turns a route into smooth true motion: pure pursuit along filleted waypoints with a
    curvature- and stop-aware speed profile, rate-limited speed and yaw rate; exact trapezoids
    for `Straight` and `Turn` legs."""

    def __init__(
        self,
        *,
        dt: float,
        max_speed: float = 0.4,
        max_accel: float = 0.3,
        max_yaw_rate: float = 1.0,
        max_yaw_accel: float = 1.5,
        max_lateral_accel: float = 0.25,
        lookahead: float = 0.35,
        calib_speed: float = 0.2,
        calib_yaw_rate: float = 0.6,
        standstill_s: float = 1.0,
        fillet_radius: float = 0.45,
        standstill_max_s: float = 0.0,
        stops_per_m: float = 0.0,
        stop_median_s: float = 1.5,
        stop_sigma_ln: float = 1.0,
        rng: np.random.Generator | None = None,
    ) -> None:
        self.dt = dt
        self.max_speed, self.max_accel = max_speed, max_accel
        self.max_yaw_rate, self.max_yaw_accel = max_yaw_rate, max_yaw_accel
        self.max_lateral_accel, self.lookahead = max_lateral_accel, lookahead
        self.calib_speed, self.calib_yaw_rate = calib_speed, calib_yaw_rate
        self.standstill_s, self.fillet_radius = standstill_s, fillet_radius
        self.standstill_max_s, self.stops_per_m = standstill_max_s, stops_per_m
        self.stop_median_s, self.stop_sigma_ln = stop_median_s, stop_sigma_ln
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self._stops: list[tuple[float, float]] = []  # (time, duration) of the stops made, s

    def _standstill(self) -> float:
        lo, hi = self.standstill_s, self.standstill_max_s
        if hi <= lo or lo <= 0:
            return lo
        return float(np.exp(self.rng.uniform(np.log(lo), np.log(hi))))

    def _draw_stops(self, total: float) -> list[tuple[float, float]]:
        """(arc length, duration) of the stops along a followed path of `total` metres: Poisson
        in distance, not within 0.5 m of its ends; durations log-normal, clipped to [0.5, 40] s."""
        if self.stops_per_m <= 0 or total <= 1.0:
            return []
        n = int(self.rng.poisson(self.stops_per_m * (total - 1.0)))
        at = np.sort(self.rng.uniform(0.5, total - 0.5, n))
        dur = np.clip(self.stop_median_s * np.exp(self.stop_sigma_ln * self.rng.standard_normal(n)), 0.5, 40.0)
        return [(float(a), float(d)) for a, d in zip(at, dur)]

    def run(self, route: Route) -> Motion:
        pose = np.array(route.start, dtype=float)
        vs: list[np.ndarray] = []
        ws: list[np.ndarray] = []
        still_s = (self._standstill(), self._standstill())
        self._stops = []
        still = int(round(still_s[0] / self.dt))
        vs.append(np.zeros(still))
        ws.append(np.zeros(still))
        self._t = still * self.dt  # time since the start, for the stops' record
        for leg in route.legs:
            if isinstance(leg, Wait):
                n = int(round(leg.duration_s / self.dt))
                v, w = np.zeros(n), np.zeros(n)
            elif isinstance(leg, Straight):
                v = _trapezoid(leg.distance_m, leg.speed_mps or self.calib_speed, self.max_accel, self.dt)
                w = np.zeros_like(v)
            elif isinstance(leg, Turn):
                w = _trapezoid(leg.angle_rad, self.calib_yaw_rate, self.max_yaw_accel, self.dt)
                v = np.zeros_like(w)
            elif isinstance(leg, Follow):
                v, w = self._follow(pose, np.asarray(leg.waypoints, dtype=float))
            else:  # pragma: no cover
                raise FglocError(f"unknown route leg {leg!r}")
            for vk, wk in zip(v, w):
                pose = _arc_step(pose, vk, wk, self.dt)
            vs.append(v)
            ws.append(w)
            self._t += len(v) * self.dt
        still = int(round(still_s[1] / self.dt))
        vs.append(np.zeros(still))
        ws.append(np.zeros(still))
        v_all, w_all = np.concatenate(vs), np.concatenate(ws)
        poses = np.empty((len(v_all) + 1, 3))
        poses[0] = route.start
        for k in range(len(v_all)):
            poses[k + 1] = _arc_step(poses[k], v_all[k], w_all[k], self.dt)
        poses[:, 2] = wrap_angle(poses[:, 2])
        return Motion(self.dt, poses, v_all, w_all, still_s, list(self._stops))

    def _follow(self, pose: np.ndarray, waypoints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ds = 0.01
        path = _fillet_path(np.vstack([pose[:2], waypoints]), self.fillet_radius, ds)  # m x 2
        seg = np.diff(path, axis=0)
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(seg, axis=1))])  # m
        heading = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))
        kappa = np.abs(np.gradient(heading, s[1:])) if len(heading) > 1 else np.zeros(1)
        kappa = np.concatenate([kappa, kappa[-1:]])
        # smooth the curvature over the lookahead so speed drops before a bend
        win = max(int(self.lookahead / ds), 1)
        kappa = np.convolve(kappa, np.ones(2 * win + 1), "same") / (2 * win + 1)
        kappa = np.maximum.reduce([kappa, np.roll(kappa, -win), np.roll(kappa, win)])
        vlim = np.minimum(self.max_speed, np.sqrt(self.max_lateral_accel / np.maximum(kappa, 1e-9)))
        vlim = np.minimum(vlim, self.max_yaw_rate / np.maximum(kappa, 1e-9))
        vlim[-1] = 0.0
        for i in range(len(vlim) - 2, -1, -1):  # braking pass
            vlim[i] = min(vlim[i], np.sqrt(vlim[i + 1] ** 2 + 2 * 0.8 * self.max_accel * (s[i + 1] - s[i])))
        total = s[-1]
        stops = self._draw_stops(total)
        for at, _ in stops:  # brake to a halt at each stop
            i = min(int(np.searchsorted(s, at)), len(vlim) - 1)
            vlim[i] = 0.0
            for j in range(i - 1, -1, -1):
                vlim[j] = min(vlim[j], np.sqrt(vlim[j + 1] ** 2 + 2 * 0.8 * self.max_accel * (s[j + 1] - s[j])))
        x, y, th = pose
        v = w = 0.0
        idx = 0
        out_v, out_w = [], []
        max_steps = int((4 * total / min(self.max_speed, 0.1) + 60) / self.dt)
        for _ in range(max_steps):
            lo, hi = idx, min(idx + 200, len(path))
            d2 = ((path[lo:hi] - [x, y]) ** 2).sum(axis=1)
            idx = lo + int(np.argmin(d2))
            remaining = total - s[idx]
            if remaining < 0.004 and abs(v) < 1e-3 and abs(w) < 1e-3:
                break
            if stops and s[idx] >= stops[0][0] - 0.01:  # at a stop: halt, stand, go on
                v = float(max(v - self.max_accel * self.dt, 0.0))
                w = float(np.clip(0.0, w - self.max_yaw_accel * self.dt, w + self.max_yaw_accel * self.dt))
                if v == 0.0 and w == 0.0:
                    n = int(round(stops[0][1] / self.dt))
                    self._stops.append((self._t + len(out_v) * self.dt, n * self.dt))
                    out_v += [0.0] * n
                    out_w += [0.0] * n
                    stops.pop(0)
                    continue
                out_v.append(v)
                out_w.append(w)
                x, y, th = _arc_step(np.array([x, y, th]), v, w, self.dt)
                continue
            target_s = min(s[idx] + self.lookahead, total)
            j = min(int(np.searchsorted(s, target_s)), len(path) - 1)
            dx, dy = path[j, 0] - x, path[j, 1] - y
            c, sn = np.cos(th), np.sin(th)
            lx, ly = c * dx + sn * dy, -sn * dx + c * dy
            L2 = lx * lx + ly * ly
            curv = 2.0 * ly / L2 if L2 > 1e-6 else 0.0
            v_des = vlim[idx] if remaining > 0.004 else 0.0
            if remaining > 0.004:
                v_des = max(v_des, 0.01)
            if lx < 0 and L2 > 1e-4:  # target behind: turn towards it in place
                v_des = 0.0
            v = float(np.clip(v_des, v - self.max_accel * self.dt, v + self.max_accel * self.dt))
            if remaining > 0.004 and lx < 0:
                w_des = np.sign(ly or 1.0) * self.max_yaw_rate * 0.5
            else:
                w_des = v * curv
            w_des = float(np.clip(w_des, -self.max_yaw_rate, self.max_yaw_rate))
            w = float(np.clip(w_des, w - self.max_yaw_accel * self.dt, w + self.max_yaw_accel * self.dt))
            out_v.append(v)
            out_w.append(w)
            x, y, th = _arc_step(np.array([x, y, th]), v, w, self.dt)
        else:
            raise FglocError(f"route controller did not reach the end of a {total:.1f} m path")
        return np.asarray(out_v), np.asarray(out_w)


class SkidSteerCar:
    """Skid-steer kinematics: true wheel ground speeds from body speed and yaw rate with the
    effective half-track (wider than the geometric one on a skid-steer car)."""

    def __init__(self, *, effective_half_track_m: float) -> None:
        self.b = effective_half_track_m

    def wheel_ground_speeds(self, v: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """K body speeds and yaw rates -> left and right wheel ground speeds, K each."""
        return v - w * self.b, v + w * self.b


class Encoders:
    """Quadrature encoders on both sides: cumulative integer counts of the true wheel rotation.
    The wheel turns by ground distance / true radius times (1 + slip noise) each physics step."""

    def __init__(
        self,
        *,
        counts_per_rev: int,
        radius_left_m: float,
        radius_right_m: float,
        slip_sigma: float,
        rng: np.random.Generator,
    ) -> None:
        self.counts_per_rev = counts_per_rev
        self.radius = np.array([radius_left_m, radius_right_m])
        self.slip_sigma = slip_sigma
        self.rng = rng

    def counts(self, ds_left: np.ndarray, ds_right: np.ndarray, burst: np.ndarray | None = None) -> np.ndarray:
        """K ground displacements per wheel -> (K + 1) x 2 cumulative counts (left, right).
        `burst` (K x 2) multiplies each wheel's rotation on top of the noise (slip bursts)."""
        ds = np.stack([ds_left, ds_right], axis=1)  # K x 2
        slip = 1.0 + self.slip_sigma * self.rng.standard_normal(ds.shape)
        if burst is not None:
            slip = slip * burst
        angle = np.concatenate([np.zeros((1, 2)), np.cumsum(ds / self.radius * slip, axis=0)])  # rad
        return np.floor(angle * self.counts_per_rev / (2.0 * np.pi) + 1e-9).astype(np.int64)


def integrate_odometry(
    counts: np.ndarray,
    *,
    counts_per_rev: int,
    nominal_radius_m: float,
    nominal_half_track_m: float,
    model: str = "midpoint",
) -> tuple[np.ndarray, np.ndarray]:
    """Dead reckoning from cumulative counts sampled at the odometry stamps (n x 2) with the
    nominal radius and half-track: poses n x 3 (starting at 0, 0, 0) and per-interval
    (distance, heading change), (n - 1) x 2."""
    per_count = 2.0 * np.pi * nominal_radius_m / counts_per_rev
    d = np.diff(counts, axis=0) * per_count  # (n-1) x 2
    dD = (d[:, 0] + d[:, 1]) / 2.0
    dth = (d[:, 1] - d[:, 0]) / (2.0 * nominal_half_track_m)
    poses = np.zeros((len(counts), 3))
    for i in range(len(dD)):
        x, y, th = poses[i]
        if model == "arc" and abs(dth[i]) > 1e-9:
            r = dD[i] / dth[i]
            poses[i + 1] = [x + r * (np.sin(th + dth[i]) - np.sin(th)), y - r * (np.cos(th + dth[i]) - np.cos(th)), th + dth[i]]
        else:
            poses[i + 1] = [x + dD[i] * np.cos(th + dth[i] / 2), y + dD[i] * np.sin(th + dth[i] / 2), th + dth[i]]
    return poses, np.stack([dD, dth], axis=1)
