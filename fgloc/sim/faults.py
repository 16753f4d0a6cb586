"""Sensor faults and kidnapping as edits of a simulated run (issue 7, fault suite).

Every function takes a `SimResult` (records + ground truth, from `simulate_records` or
`simulate`) and returns a modified copy; the simulator core is not touched. The copy's output
paths are cleared and its truth document gets a `faults` list describing what was done
(kind, window in seconds from the run's start, parameters), so a scorer knows the window.

- `lidar_blackout(r, start_s, duration_s=5)`: scans in [start, start + duration) are dropped.
- `imu_dropout(r, start_s, duration_s=5)`: IMU messages in the window are dropped.
- `slip_burst(r, start_s, duration_s, factor)`: the odometry increments (translation and yaw,
  in the robot frame) inside the window are multiplied by `factor` and the odometry poses are
  re-integrated from there on, so the error persists after the burst, as with real slip. The
  twist in the messages is scaled the same way. Truth is unchanged.
- `blocked_beams(r, share=0.3)`: in every scan (or only those in a window) `share` of the beams
  hit "people": three contiguous sectors (each share/3 of the beams) that drift slowly around
  the robot, ranges 0.4-1.5 m (shorter than what was there; never longer).
- `time_offset(r, kind, offset_s)`: one sensor's stamps ("scan", "imu" or "odom") shifted by
  offset_s (the sensor's clock is late by offset_s for a positive value). Truth unchanged.
- `kidnap(r, at_s, other=...)`: the robot is lifted at `at_s` and set down elsewhere. Built by
  splicing two runs in the same world without touching the simulator: the records of run A up
  to at_s, then run B's records from `other_from_s` on (B: by default A itself later in the run,
  or another SimResult, or "seed" for the same route with another seed; from a moment where B
  is at least `min_jump_m` away from where A was lifted), B's stamps shifted to follow A's
  after `carry_s`. The odometry continues from A's
  last odometry pose with B's increments (wheels do not turn while carried, so odometry does
  not see the jump); IMU and scans are B's. The truth is spliced the same way (A's, then B's
  shifted). The IMU shows no carrying motion (B's IMU starts at rest or moving as B was).

Two faults change the world rather than the records:
- `furniture_moved(world, route, seed)`: the map was made when the world's furniture (its
  clutter boxes) stood where the world file puts it, so the map handed to the localizer has
  those boxes drawn in; the run is simulated after every box was moved by `shift_m` (a random
  direction, kept clear of the route, the walls and the building's outline) and `added` new
  boxes appeared near the route. Returns the run and that (stale) map.
- `corridor_run(route, seed)`: a run in the `corridor` world (fgloc.sim.world: two rooms joined
  by a 44 m bare corridor); the fault window is the time the robot is more than the lidar's
  range from both corridor mouths, where the scan shows two parallel walls only.

`write_fault(out_dir, r)` writes OUT/bag (ROS2) and OUT/groundtruth.tum; `sensor_log(r)` makes
the SensorLog an estimator takes directly, skipping the bag round trip.
"""

from __future__ import annotations

import copy
import dataclasses
from pathlib import Path

import numpy as np

from fgloc.maps.grid import OccupancyGrid
from fgloc.sim.config import SimConfig
from fgloc.sim.scenario import NS_PER_S, SimResult, make_controller, simulate_records, write_bag
from fgloc.sim.world import CORRIDOR_LENGTH_M, World, get_world, world_map
from fgloc.sim.world import _box, _inside_polygon, _outline, _point_segment_distance
from fgloc.types import OdomRecord, SensorLog, Trajectory, interpolate_poses, planar_between as _between, planar_compose as _compose, planar_from_matrix

__all__ = [
    "kidnap_trial_run",
    "blocked_beams",
    "corridor_run",
    "fault_windows",
    "furniture_moved",
    "imu_dropout",
    "kidnap",
    "lidar_blackout",
    "score_run",
    "sensor_log",
    "slip_burst",
    "time_offset",
    "trim",
    "write_fault",
]


def _t0(r: SimResult) -> int:
    return int(r.truth.get("start_stamp_ns", r.groundtruth.stamps_ns[0]))


def _window(r: SimResult, start_s: float, duration_s: float) -> tuple[int, int]:
    a = _t0(r) + int(round(start_s * NS_PER_S))
    return a, a + int(round(duration_s * NS_PER_S))


def _derive(r: SimResult, fault: dict, **changes) -> SimResult:
    truth = copy.deepcopy(r.truth)
    truth["faults"] = list(truth.get("faults", [])) + [fault]
    return dataclasses.replace(
        r, truth=truth, out_dir=None, bag=None, map_yaml=None, map_pgm=None, groundtruth_tum=None, truth_json=None,
        **changes,
    )


def trim(r: SimResult, end_s: float) -> SimResult:
    """The run cut at `end_s` seconds from its start (records and truth; shorter test runs).
    Not a fault: the truth's fault list is kept as it is."""
    end = _t0(r) + int(round(end_s * NS_PER_S))
    gt = r.groundtruth
    keep = gt.stamps_ns <= end
    truth = copy.deepcopy(r.truth)
    truth["end_stamp_ns"] = int(gt.stamps_ns[keep][-1])
    truth["duration_s"] = float((truth["end_stamp_ns"] - _t0(r)) / NS_PER_S)
    return dataclasses.replace(
        r, odom=[m for m in r.odom if m.stamp_ns <= end], imu=[m for m in r.imu if m.stamp_ns <= end],
        scans=[m for m in r.scans if m.stamp_ns <= end], groundtruth=Trajectory(gt.stamps_ns[keep], gt.poses[keep]),
        truth=truth, out_dir=None, bag=None, map_yaml=None, map_pgm=None, groundtruth_tum=None, truth_json=None)


def fault_windows(r: SimResult) -> list[dict]:
    """The faults applied to `r` (kind, start_s, end_s, parameters)."""
    return list(r.truth.get("faults", []))


# ---------------------------------------------------------------- dropping and shifting
def lidar_blackout(r: SimResult, start_s: float, duration_s: float = 5.0) -> SimResult:
    a, b = _window(r, start_s, duration_s)
    scans = [s for s in r.scans if not a <= s.stamp_ns < b]
    return _derive(r, {"kind": "lidar_blackout", "start_s": start_s, "end_s": start_s + duration_s,
                       "dropped": len(r.scans) - len(scans)}, scans=scans)


def imu_dropout(r: SimResult, start_s: float, duration_s: float = 5.0) -> SimResult:
    a, b = _window(r, start_s, duration_s)
    imu = [m for m in r.imu if not a <= m.stamp_ns < b]
    return _derive(r, {"kind": "imu_dropout", "start_s": start_s, "end_s": start_s + duration_s,
                       "dropped": len(r.imu) - len(imu)}, imu=imu)


def time_offset(r: SimResult, kind: str, offset_s: float) -> SimResult:
    attr = {"scan": "scans", "scans": "scans", "imu": "imu", "odom": "odom"}.get(kind)
    if attr is None:
        raise ValueError(f"kind must be scan, imu or odom, got {kind!r}")
    d = int(round(offset_s * NS_PER_S))
    shifted = [dataclasses.replace(m, stamp_ns=m.stamp_ns + d) for m in getattr(r, attr)]
    return _derive(r, {"kind": "time_offset", "sensor": attr, "offset_s": offset_s, "start_s": 0.0,
                       "end_s": r.groundtruth.duration_s}, **{attr: shifted})


# ---------------------------------------------------------------- odometry
def _odom_planar(odom: list[OdomRecord]) -> np.ndarray:
    return np.array([m.planar for m in odom])


def _with_pose(m: OdomRecord, p: np.ndarray, stamp_ns: int | None = None, twist_scale: float = 1.0) -> OdomRecord:
    return dataclasses.replace(
        m,
        stamp_ns=m.stamp_ns if stamp_ns is None else stamp_ns,
        position=np.array([p[0], p[1], 0.0]),
        orientation=np.array([0.0, 0.0, np.sin(p[2] / 2), np.cos(p[2] / 2)]),
        linear_velocity=np.asarray(m.linear_velocity, float) * twist_scale,
        angular_velocity=np.asarray(m.angular_velocity, float) * twist_scale,
    )


def slip_burst(r: SimResult, start_s: float, duration_s: float, factor: float) -> SimResult:
    a, b = _window(r, start_s, duration_s)
    P = _odom_planar(r.odom)
    out = [r.odom[0]]
    cur = P[0]
    for i in range(1, len(P)):
        d = _between(P[i - 1], P[i])
        inside = a <= r.odom[i].stamp_ns < b
        if inside:
            d = d * factor
        cur = _compose(cur, d)
        out.append(_with_pose(r.odom[i], cur, twist_scale=factor if inside else 1.0))
    return _derive(r, {"kind": "slip_burst", "start_s": start_s, "end_s": start_s + duration_s, "factor": factor},
                   odom=out)


# ---------------------------------------------------------------- people in front of the lidar
def blocked_beams(r: SimResult, share: float = 0.3, start_s: float | None = None, duration_s: float | None = None,
                  seed: int = 0) -> SimResult:
    if not 0.0 <= share <= 1.0:
        raise ValueError(f"share must be in [0, 1], got {share}")
    rng = np.random.default_rng(seed)
    if start_s is None:
        a, b = -(2**62), 2**62
        w0, w1 = 0.0, r.groundtruth.duration_s
    else:
        a, b = _window(r, start_s, duration_s if duration_s is not None else r.groundtruth.duration_s)
        w0, w1 = start_s, start_s + (duration_s if duration_s is not None else r.groundtruth.duration_s)
    centers = rng.uniform(0, 2 * np.pi, 3)
    drift = rng.uniform(-0.3, 0.3, 3)  # rad/s
    scans = []
    for s in r.scans:
        if not a <= s.stamp_ns < b:
            scans.append(s)
            continue
        ranges = np.array(s.ranges, dtype=np.float32, copy=True)
        n = len(ranges)
        width = int(round(share * n / 3))
        t = (s.stamp_ns - _t0(r)) / NS_PER_S
        angles = s.angle_min + s.angle_increment * np.arange(n)
        for c, dr in zip(centers, drift):
            centre = (c + dr * t) % (2 * np.pi)
            j = int(np.argmin(np.abs(np.angle(np.exp(1j * (angles - centre))))))
            idx = (j - width // 2 + np.arange(width)) % n
            body = rng.uniform(0.4, 1.5) + rng.normal(0, 0.02, width)
            body = np.maximum(body, s.range_min + 0.01)
            old = ranges[idx]
            ranges[idx] = np.where(np.isfinite(old), np.minimum(old, body), body).astype(np.float32)
        scans.append(dataclasses.replace(s, ranges=ranges))
    return _derive(r, {"kind": "blocked_beams", "start_s": w0, "end_s": w1, "share": share}, scans=scans)


# ---------------------------------------------------------------- kidnapping
def _gt_xy(r: SimResult, stamps_ns) -> np.ndarray:
    P = interpolate_poses(r.groundtruth.stamps_ns, r.groundtruth.poses, np.asarray(stamps_ns, np.int64))
    return P[:, :2, 3]


def kidnap(
    r: SimResult,
    at_s: float,
    *,
    other: SimResult | str | None = None,
    other_from_s: float | None = None,
    carry_s: float = 1.0,
    min_jump_m: float = 3.0,
    keep_s: float | None = None,
    seed_offset: int = 1000,
) -> SimResult:
    """Run A (`r`) up to at_s, then run B from other_from_s, for keep_s seconds (default: to B's end).

    B is `other` when given, "self" (default) for A itself later on (one simulation: the robot
    is carried to where it would have been later in the run; the records after the splice point
    are A's own, later ones), or "seed" for the same world and route simulated with seed +
    seed_offset. Default other_from_s: the first moment (after 10 s of B, and for "self" at
    least 20 s after at_s) at which B is at least min_jump_m from A's position at at_s."""
    if other is None or (isinstance(other, str) and other == "self"):
        other, earliest_s = r, at_s + 20.0
    elif isinstance(other, str) and other == "seed":
        other = simulate_records(world=r.truth["world"], route=r.truth["route"], seed=int(r.truth["seed"]) + seed_offset)
        earliest_s = 10.0
    else:
        earliest_s = 10.0
    tA = _t0(r) + int(round(at_s * NS_PER_S))
    t0B = _t0(other)
    posA = _gt_xy(r, [tA])[0]
    if other_from_s is None:
        cand = other.groundtruth.stamps_ns[other.groundtruth.stamps_ns >= t0B + int(earliest_s * NS_PER_S)]
        far = cand[np.linalg.norm(_gt_xy(other, cand) - posA, axis=1) >= min_jump_m] if len(cand) else cand
        if not len(far):
            raise ValueError(f"run B never gets {min_jump_m} m away from A's position at {at_s} s")
        tB = int(far[0])
    else:
        tB = t0B + int(round(other_from_s * NS_PER_S))
    tB_end = tB + int(round(keep_s * NS_PER_S)) if keep_s is not None else 2**62
    shift = tA + int(round(carry_s * NS_PER_S)) - tB  # B stamp + shift = spliced stamp

    def splice(a_list, b_list):
        return [m for m in a_list if m.stamp_ns <= tA] + [
            dataclasses.replace(m, stamp_ns=m.stamp_ns + shift) for m in b_list if tB <= m.stamp_ns <= tB_end]

    # odometry: A's up to tA, then B's increments from tB on, composed onto A's last pose
    odomA = [m for m in r.odom if m.stamp_ns <= tA]
    odomB = [m for m in other.odom if tB <= m.stamp_ns <= tB_end]
    PA = _odom_planar(odomA)[-1]
    PB = _odom_planar(odomB)
    odom = odomA + [_with_pose(m, _compose(PA, _between(PB[0], p)), stamp_ns=m.stamp_ns + shift) for m, p in zip(odomB, PB)]

    gA, gB = r.groundtruth, other.groundtruth
    ka, kb = gA.stamps_ns <= tA, (gB.stamps_ns >= tB) & (gB.stamps_ns <= tB_end)
    gt = Trajectory(np.concatenate([gA.stamps_ns[ka], gB.stamps_ns[kb] + shift]), np.concatenate([gA.poses[ka], gB.poses[kb]]))
    posB = planar_from_matrix(gB.poses[kb][0])
    truth = copy.deepcopy(r.truth)
    truth["end_stamp_ns"] = int(gt.stamps_ns[-1])
    truth["duration_s"] = float((gt.stamps_ns[-1] - _t0(r)) / NS_PER_S)
    out = dataclasses.replace(r, truth=truth)
    return _derive(out, {
        "kind": "kidnap", "start_s": at_s, "end_s": at_s + carry_s, "carry_s": carry_s,
        "from_xy": [float(v) for v in posA], "to_pose": [float(v) for v in posB],
        "jump_m": float(np.linalg.norm(posB[:2] - posA)), "other_seed": int(other.truth["seed"]),
        "other_from_s": (tB - t0B) / NS_PER_S,
    }, odom=odom, imu=splice(r.imu, other.imu), scans=splice(r.scans, other.scans), groundtruth=gt)


def kidnap_trial_run(r: SimResult, trial_seed: int, *, min_jump_m: float = 3.0, keep_s: float = 30.0) -> SimResult:
    """A randomised kidnapping of run `r` (its own later or earlier records, as `kidnap` with
    B = A): the kidnap moment uniform in [20 s, end - keep_s - 5 s], the set-down moment
    uniform among the moments >= min_jump_m from the robot's position then and >= 20 s from
    it (so the trials of one run land in different rooms). Deterministic in trial_seed."""
    rng = np.random.default_rng(1000 + int(trial_seed))
    t0 = _t0(r)
    dur = (r.groundtruth.stamps_ns[-1] - t0) / NS_PER_S
    if dur < keep_s + 30.0:
        raise ValueError(f"the run is {dur:.0f} s long: too short for a {keep_s:.0f} s kidnapping trial")
    at_s = float(rng.uniform(20.0, dur - keep_s - 5.0))
    posA = _gt_xy(r, [t0 + int(at_s * NS_PER_S)])[0]
    cand = np.arange(10.0, dur - keep_s - 1.0, 0.5)
    xy = _gt_xy(r, (t0 + cand * NS_PER_S).astype(np.int64))
    far = cand[(np.linalg.norm(xy - posA, axis=1) >= min_jump_m) & (np.abs(cand - at_s) >= 20.0)]
    if not len(far):
        raise ValueError(f"the run never gets {min_jump_m} m away from its position at {at_s:.0f} s")
    return kidnap(r, at_s, other_from_s=float(rng.choice(far)), min_jump_m=min_jump_m, keep_s=keep_s)


# ---------------------------------------------------------------- a changed world
def _box_fits(world: World, box: np.ndarray, path_xy: np.ndarray, clear_m: float) -> bool:
    """`box` (4 x 2) lies inside the building, crosses no mapped wall or polygon and keeps
    `clear_m` from the route's path (n x 2)."""
    xmin, xmax, ymin, ymax = world.building
    if box[:, 0].min() < xmin + 0.05 or box[:, 0].max() > xmax - 0.05 or box[:, 1].min() < ymin + 0.05 \
            or box[:, 1].max() > ymax - 0.05:
        return False
    edges = _outline(box)  # 4 x 4
    # points along the box's outline every 2.5 cm: none may touch a wall or sit in a mapped polygon
    pts = np.concatenate([np.linspace(e[:2], e[2:], max(int(np.hypot(*(e[2:] - e[:2])) / 0.025), 2)) for e in edges])
    if _point_segment_distance(pts, world.mapped_segments).min() < 0.05:
        return False
    if any(_inside_polygon(pts, p).any() for p in world.mapped_polygons):
        return False
    if _inside_polygon(path_xy, box).any():
        return False
    return bool(_point_segment_distance(path_xy, edges).min() >= clear_m)


def furniture_moved(
    world: str | World = "office",
    route: str = "loop",
    seed: int = 0,
    *,
    shift_m: float = 0.8,
    added: int = 3,
    furniture_seed: int = 0,
    clear_m: float = 0.45,
    config: SimConfig | None = None,
    sensors: str | None = None,
) -> tuple[SimResult, OccupancyGrid]:
    """A run in `world` after its furniture moved, and the map made before (see the module
    docstring). Boxes that cannot move `shift_m` in any of 64 tried directions without hitting
    a wall or the path stay where they were (counted in the fault's `moved`). `sensors`: a
    sensor profile (fgloc.sim.profiles), as simulate_records takes it."""
    from fgloc.sim.profiles import profile_config

    w = get_world(world) if isinstance(world, str) else world
    cfg = profile_config(sensors, config)[0]
    rng = np.random.default_rng(furniture_seed)
    motion = make_controller(cfg).run(w.route(route))  # the path does not depend on the world's contents
    path = motion.poses[::5, :2]  # n x 2
    moved, n_moved = [], 0
    for box in w.clutter_polygons:
        box = np.asarray(box, float)
        for angle in rng.uniform(0, 2 * np.pi, 64):
            cand = box + shift_m * np.array([np.cos(angle), np.sin(angle)])
            if _box_fits(w, cand, path, clear_m):
                moved.append(cand)
                n_moved += 1
                break
        else:
            moved.append(box)
    new = []
    for _ in range(200 * max(added, 1)):
        if len(new) >= added:
            break
        i = int(rng.integers(len(path)))
        angle, dist = rng.uniform(0, 2 * np.pi), rng.uniform(clear_m + 0.4, 2.0)
        cx, cy = path[i] + dist * np.array([np.cos(angle), np.sin(angle)])
        hx, hy = rng.uniform(0.2, 0.5, 2)
        cand = _box(cx - hx, cx + hx, cy - hy, cy + hy)
        if _box_fits(w, cand, path, clear_m):
            new.append(cand)
    then = dataclasses.replace(w, mapped_polygons=list(w.mapped_polygons) + [np.asarray(b, float) for b in w.clutter_polygons],
                               clutter_polygons=[])
    now = dataclasses.replace(w, clutter_polygons=moved + new)
    sim = simulate_records(world=now, route=route, seed=seed, config=config, sensors=sensors)
    fault = {"kind": "furniture_moved", "start_s": 0.0, "end_s": sim.groundtruth.duration_s, "shift_m": shift_m,
             "boxes": len(w.clutter_polygons), "moved": n_moved, "added": len(new),
             "new_boxes": [[float(v) for v in (b[:, 0].min(), b[:, 0].max(), b[:, 1].min(), b[:, 1].max())] for b in new]}
    return _derive(sim, fault), world_map(then)


def corridor_run(route: str = "straight", seed: int = 0, *, config: SimConfig | None = None) -> SimResult:
    """A run in the `corridor` world; its fault window: the (first) stretch where the robot is
    more than the lidar's range from both corridor mouths (only two parallel walls in view)."""
    cfg = config if config is not None else SimConfig()
    sim = simulate_records(world="corridor", route=route, seed=seed, config=cfg)
    reach = cfg.lidar.range_max_m
    lo, hi = 6.0 + reach, 6.0 + CORRIDOR_LENGTH_M - reach  # the corridor runs from x = 6 to 6 + L
    gt = sim.groundtruth
    t = (gt.stamps_ns - _t0(sim)) / NS_PER_S
    inside = (gt.poses[:, 0, 3] > lo) & (gt.poses[:, 0, 3] < hi)
    if not inside.any():
        raise ValueError(f"route {route!r} never enters the featureless stretch x in ({lo:g}, {hi:g}) m")
    edges = np.flatnonzero(np.diff(np.concatenate([[0], inside.astype(int), [0]])))
    windows = [(float(t[a]), float(t[b - 1])) for a, b in zip(edges[0::2], edges[1::2])]
    fault = {"kind": "featureless_corridor", "start_s": windows[0][0], "end_s": windows[0][1],
             "windows_s": [list(w) for w in windows], "x_range_m": [lo, hi]}
    return _derive(sim, fault)


# ---------------------------------------------------------------- scoring
CHI2_2DOF_3SIGMA = 11.829  # chi2, 2 dof, 99.73 %
RECOVER_M = 0.10
WRONG_M = 0.5
LEVEL = {"ok": 0, "degraded": 1, "lost": 2}


def score_run(result, sim: SimResult, clean: dict | None = None) -> dict:
    """The measures for one run of one method on one faulted simulation (`clean`: the same
    method's score on the clean run, for faults that last the whole run). `result` is what
    fgloc.api.localize returned. The measures (scripts/faults.py prints them per fault and
    method), over the window [start, end] of the run's last fault:
    - noticed: in [start, end + 2 s] the xy covariance trace reaches >= 2x its median over the
      5 s before, or the health status is worse than just before; whole-run faults (> 60 s):
      against `clean`, >= 10 points more poses not ok or the median covariance trace doubled;
    - recovered / recovery_s (windowed faults only): the first estimate at or after `end` from
      which the position error stays below RECOVER_M for 1 s, and its time after `end`;
    - max_err_m / mean_err_m: from `start` to the recovery (or the end of the run); ate_m;
    - confident_wrong: poses with status ok, error > WRONG_M and the truth outside the
      3-sigma ellipse (without a covariance: status ok and error > WRONG_M).
    A fault from the run's start to (at least) its end counts as whole-run."""
    traj = result.trajectory
    gt = sim.groundtruth
    t0 = int(sim.truth["start_stamp_ns"])
    stamps = traj.stamps_ns
    inside = (stamps >= gt.stamps_ns[0]) & (stamps <= gt.stamps_ns[-1])
    stamps = stamps[inside]
    est = traj.poses[inside][:, :2, 3]
    truth = interpolate_poses(gt.stamps_ns, gt.poses, stamps)[:, :2, 3]
    err = np.linalg.norm(est - truth, axis=1)
    t = (stamps - t0) / 1e9
    status = [s for s, keep in zip(result.run.status, inside) if keep]
    level = np.array([LEVEL.get(s[1], 1) for s in status]) if status else np.zeros(len(t), int)
    cov = traj.covariance[inside][:, :2, :2] if traj.covariance is not None else None
    faults = sim.truth.get("faults", [])
    if faults:
        start, end = faults[-1]["start_s"], faults[-1]["end_s"]
    else:
        start, end = 40.0, 45.0  # the clean run: the same window, for comparison
    whole = (start <= 0.0 and end >= (t[-1] if len(t) else 0.0) - 1.0) or end - start > 60
    out: dict = {}
    # noticed
    before = (t >= start - 5) & (t < start)
    win = (t >= start) & (t <= end + 2)
    noticed = False
    out["nonok_share"] = float(np.mean(level > 0)) if len(level) else 0.0
    out["cov_trace_median"] = float(np.median(cov[:, 0, 0] + cov[:, 1, 1])) if cov is not None and len(cov) else None
    if whole:
        # against the clean run: 10 points more non-ok poses, or the median xy covariance trace doubled
        if clean is not None:
            noticed = out["nonok_share"] >= clean["nonok_share"] + 0.10
            if out["cov_trace_median"] is not None and clean.get("cov_trace_median"):
                noticed |= out["cov_trace_median"] >= 2 * clean["cov_trace_median"]
    elif win.any():
        if cov is not None and before.any():
            tr = cov[:, 0, 0] + cov[:, 1, 1]
            noticed |= bool(tr[win].max() >= 2 * np.median(tr[before]))
        prior = int(np.median(level[before])) if before.any() else 0
        noticed |= bool(level[win].max() > prior)
    out["noticed"] = noticed
    # recovery
    after = np.flatnonzero(t >= end)
    rec_t = None
    good = err < RECOVER_M
    for i in after:
        j = np.flatnonzero((t >= t[i]) & (t <= t[i] + 1.0))
        if good[j].all():
            rec_t = t[i]
            break
    out["recovered"] = None if whole else rec_t is not None
    out["recovery_s"] = None if rec_t is None or whole else float(rec_t - end)
    stop = rec_t if rec_t is not None and not whole else t[-1]
    during = (t >= start) & (t <= stop)
    out["max_err_m"] = float(err[during].max()) if during.any() else float("nan")
    out["mean_err_m"] = float(err[during].mean()) if during.any() else float("nan")
    out["ate_m"] = float(np.sqrt(np.mean(err**2)))
    # confident and wrong
    wrong = 0
    if cov is not None:
        d = (truth - est)[:, :, None]
        try:
            m2 = (np.transpose(d, (0, 2, 1)) @ np.linalg.solve(cov + 1e-12 * np.eye(2), d))[:, 0, 0]
        except np.linalg.LinAlgError:
            m2 = np.full(len(t), np.inf)
        wrong = int(np.sum((level == 0) & (err > WRONG_M) & (m2 > CHI2_2DOF_3SIGMA)))
    else:
        wrong = int(np.sum((level == 0) & (err > WRONG_M)))  # no covariance: every pose claims certainty
    out["confident_wrong"] = wrong
    return out


# ---------------------------------------------------------------- outputs
def sensor_log(r: SimResult, source: str = "sim-fault") -> SensorLog:
    """The records as a SensorLog (what read_log would give for the written bag)."""
    return SensorLog(source, odom=list(r.odom), imu=list(r.imu), scans=list(r.scans), extrinsics=dict(r.extrinsics),
                     topics={"odom": "/odom", "imu": "/imu", "scan": "/scan"})


def write_fault(out_dir: str | Path, r: SimResult, storage: str = "sqlite3") -> Path:
    """OUT/bag (ROS2) and OUT/groundtruth.tum of a faulted run; returns OUT."""
    from fgloc.io.tum import write_tum

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_bag(out / "bag", r, storage=storage)
    write_tum(r.groundtruth, out / "groundtruth.tum")
    return out
