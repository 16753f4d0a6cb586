"""The wheel odometry's own noise, measured from the log over the span the pose graph spans.

A generic odometry model (so many cm plus so many per cent of the distance) is several times
looser than good wheels and may be tighter than poor ones; weighing the scan matches against
it, the mapper either lets a registration pull a short step off good wheels or trusts poor
ones. The error that matters is the one over the keyframes' span, seconds of driving: wheel
odometry errs in a correlated way (a yaw bias per metre, slip along a stretch), so a per-step
scatter, measured over single scan steps, says nothing about how the error adds up and
over-trusts it.

`WindowedOdometryNoise` compares, at each keyframe, the odometry's increment with the front
end's over windows of `min_s` to `max_s` seconds that end there and whose scan steps were all
matched and well constrained (a registration that cannot see a direction says nothing about
the odometry's error there). The robust scatter of their difference, normalised as a random
walk (error / sqrt(path)), gives the odometry's noise per sqrt-metre in translation and, in yaw,
per sqrt-metre driven and per sqrt-radian turned. A random walk is the model whose independent
per-keyframe factors, chained over a window, reproduce the scatter measured over that window;
a bias (an error growing with the path, not its root) is counted as noise at the windows'
lengths, so it is never hidden. The difference also holds the front end's own error: the
scatter is an upper bound of the odometry's, the safe side.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from fgloc.maps.slam.matcher import relative

__all__ = ["WindowedOdometryNoise"]

_RAYLEIGH_MEDIAN = 1.1774  # median of |e| for a 2-d Gaussian error of unit sigma per axis
_HALF_NORMAL_MEDIAN = 0.6745  # median of |e| for a 1-d Gaussian of unit sigma


class WindowedOdometryNoise:
    """Online estimate of the odometry's random-walk noise from windows of clean keyframes.

    `observe(stamp_s, odom, front, clean)` at every keyframe (`clean`: every scan step since the
    previous keyframe was a well-constrained registration accepted by the front end);
    `sigmas(d_odom)` the standard deviations (x, y, yaw) of an odometry increment, None until
    `min_windows` windows are in."""

    def __init__(self, *, min_s: float = 1.0, max_s: float = 10.0, min_windows: int = 30, history: int = 600,
                 floor: tuple[float, float] = (0.002, 0.001), spans_s: tuple[float, ...] = (1.0, 2.0, 4.0, 8.0)) -> None:
        self.min_s, self.max_s = float(min_s), float(max_s)
        self.min_windows = int(min_windows)
        self.floor = floor  # m, rad: a step never counts as exact
        self.spans_s = spans_s  # the windows ending at a keyframe start nearest these spans back
        self._kf: deque[tuple[float, np.ndarray, np.ndarray, float, float, int]] = deque()  # stamp, odom, front, path, turn, clean run id
        self._run = 0
        self._path = 0.0
        self._turn = 0.0
        # per window: |e_xy|, |e_yaw|, path m, turn rad
        self._w: deque[tuple[float, float, float, float]] = deque(maxlen=history)

    def observe(self, stamp_s: float, odom: np.ndarray, front: np.ndarray, clean: bool) -> None:
        if self._kf:
            d = relative(self._kf[-1][1], odom)
            self._path += float(np.hypot(d[0], d[1]))
            self._turn += abs(float(d[2]))
        if not clean:
            self._run += 1  # a window never spans a step that was not a clean registration
        self._kf.append((float(stamp_s), np.asarray(odom, float).copy(), np.asarray(front, float).copy(),
                         self._path, self._turn, self._run))
        while self._kf and stamp_s - self._kf[0][0] > self.max_s:
            self._kf.popleft()
        if not clean:
            return
        starts = [k for k in self._kf if k[5] == self._run and self.min_s <= stamp_s - k[0]]
        if not starts:
            return
        used: set[int] = set()
        for span in self.spans_s:
            j = int(np.argmin([abs(stamp_s - k[0] - span) for k in starts]))
            if j in used or not (self.min_s <= stamp_s - starts[j][0] <= self.max_s):
                continue
            used.add(j)
            t0, o0, f0, p0, r0, _ = starts[j]
            e = relative(relative(f0, front), relative(o0, odom))  # odometry increment in the front end's
            self._w.append((float(np.hypot(e[0], e[1])), abs(float(e[2])), self._path - p0, self._turn - r0))

    @property
    def n_windows(self) -> int:
        return len(self._w)

    def rates(self) -> tuple[float, float, float] | None:
        """(translation m per sqrt-m, yaw rad per sqrt-m driven, yaw rad per sqrt-rad turned), or
        None with too few windows. Yaw: the per-metre rate from the windows that mostly drove
        straight (turned less than 0.1 rad per metre), the per-radian one from those that turned
        at least 0.3 rad, with the driven part's variance taken off first."""
        w = np.array(self._w) if self._w else np.zeros((0, 4))
        moved = w[w[:, 2] >= 0.3] if len(w) else w
        if len(moved) < self.min_windows:
            return None
        q_xy = float(np.median(moved[:, 0] / np.sqrt(moved[:, 2]))) / _RAYLEIGH_MEDIAN
        straight = moved[moved[:, 3] < 0.1 * moved[:, 2]]
        src = straight if len(straight) >= self.min_windows // 2 else moved
        q_ym = float(np.median(src[:, 1] / np.sqrt(src[:, 2]))) / _HALF_NORMAL_MEDIAN
        turned = w[w[:, 3] >= 0.3] if len(w) else w
        q_yr = 0.0
        if len(turned) >= self.min_windows // 2:
            resid = np.sqrt(np.maximum(turned[:, 1] ** 2 - (_HALF_NORMAL_MEDIAN * q_ym) ** 2 * turned[:, 2], 0.0))
            q_yr = float(np.median(resid / np.sqrt(turned[:, 3]))) / _HALF_NORMAL_MEDIAN
        return q_xy, q_ym, q_yr

    def sigmas(self, d_odom: np.ndarray) -> np.ndarray | None:
        """Standard deviations (x, y, yaw) of the odometry increment `d_odom` (x, y, yaw), or None."""
        r = self.rates()
        if r is None:
            return None
        q_xy, q_ym, q_yr = r
        dist = float(np.hypot(d_odom[0], d_odom[1]))
        turn = abs(float(d_odom[2]))
        sxy = np.sqrt(q_xy**2 * dist + self.floor[0] ** 2)
        syaw = np.sqrt(q_ym**2 * dist + q_yr**2 * turn + self.floor[1] ** 2)
        return np.array([sxy, sxy, syaw])
