"""How long real robots stand still: the start-up standstill and the stops during a run.

For every real recording in ../shared/data with wheel odometry: the odometry messages whose
wheels report no motion (pose unchanged from the previous message, and the twist zero when the
message fills it) grouped into stretches; a stretch longer than `--min-stop` seconds is a stop.
Reports the standstill before the first motion, the one after the last, and the stops between.
Where the recording has an IMU, the gyro over those stretches: its per-sample scatter (white
noise), the noise density that gives, and the mean per stretch (the bias, and how it moves
from stop to stop).

    .venv/bin/python benchmarks/standstill_real.py [--min-stop 0.5] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fgloc.io.frames import StaticTransform  # noqa: E402
from fgloc.io.rosbag import read_bag  # noqa: E402

DATA = ROOT.parent / "shared" / "data"

# test1's IMU frame is not in the bag (benchmarks/mapless.md gives the same mount)
_T1 = np.eye(4)
_T1[:3, 3] = (0.0, -0.3, 0.52)
_T1[:3, :3] = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # rpy (pi/2, 0, -pi/2)
SCAN = {"drl-crob-lab/jarvis_circular_path_fast.bag": "/driver_laser_navigation/laser_scan"}
STATIC = {"robot-localization-testbags/test1.bag": [StaticTransform("base_link", "imu_link", _T1)]}

# (name, bag, odometry topic, IMU topic or None)
BAGS = [
    ("rl test1 (Husky)", "robot-localization-testbags/test1.bag", "/husky_velocity_controller/odom", "/imu/data"),
    ("rl test2 (Jackal)", "robot-localization-testbags/test2.bag", "/jackal_velocity_controller/odom", "/imu/data"),
    ("freiburg aces", "freiburg-aces/aces.sort.bag", None, None),
    ("freiburg intel", "freiburg-intel/intel.sort.bag", None, None),
    ("freiburg fr079", "freiburg-fr079/fr079.sort.bag", None, None),
    ("freiburg mit-csail", "freiburg-mit-csail/mit-csail.sort.bag", None, None),
    ("freiburg mit-killian", "freiburg-mit-killian/mit-killian.clf2bag.bag", None, None),
    ("drl jarvis (AGV)", "drl-crob-lab/jarvis_circular_path_fast.bag", None, None),
    ("drl guardian_3", "drl-crob-lab/guardian_3.bag", "/guardian_node/odom", None),
    ("drl guardian_controller_2", "drl-crob-lab/guardian_controller_2.bag", "/guardian_node/odom", None),
]


def quat_to_yaw(q) -> float:
    x, y, z, w = q
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


ZERO = 1e-6  # a reading this small is a zero (drivers compute 0 counts into 1e-15 m/s)


def still_flags(odom) -> np.ndarray:
    """Per message (from the second on): True when the wheels report no motion since the previous
    one: pose unchanged (within ZERO m / rad), and a filled twist zero too (a pose-only message
    has an all-zero twist, which says nothing)."""
    pos = np.array([r.position for r in odom])
    yaw = np.array([quat_to_yaw(r.orientation) for r in odom])
    tw = np.array([np.r_[r.linear_velocity, r.angular_velocity] for r in odom])
    same = (np.abs(np.diff(pos, axis=0)).max(axis=1) <= ZERO) & (np.abs(np.diff(yaw)) <= ZERO)
    twist_zero = np.abs(tw[1:]).max(axis=1) <= ZERO
    return same & twist_zero


def stretches(t: np.ndarray, flags: np.ndarray) -> list[tuple[float, float]]:
    """(start, end) of each run of True flags; flag i covers the interval t[i] .. t[i + 1]."""
    out, start = [], None
    for i, f in enumerate(flags):
        if f and start is None:
            start = t[i]
        if not f and start is not None:
            out.append((start, t[i]))
            start = None
    if start is not None:
        out.append((start, t[len(flags)]))
    return out


def gyro_stats(imu, spans, t0, R) -> dict:
    """The gyro's yaw rate (about base_link's z, through the mount rotation R) over the stops."""
    if not imu or not spans:
        return {}
    ti = np.array([r.stamp_ns for r in imu]) * 1e-9 - t0
    wz = np.array([R @ r.angular_velocity for r in imu])[:, 2]
    rate = 1.0 / np.median(np.diff(ti))
    per, resid = [], []
    for a, b in spans:
        sel = (ti > a + 0.05) & (ti < b - 0.05)  # off the stop's edges (the wheels stop before the body settles)
        if sel.sum() < 10:
            continue
        w = wz[sel]
        per.append({"start_s": round(a, 2), "dur_s": round(b - a, 2), "n": int(sel.sum()),
                    "mean_rad_s": float(w.mean()), "std_rad_s": float(w.std(ddof=1))})
        resid.append(w - w.mean())
    if not per:
        return {}
    r = np.concatenate(resid)
    sigma = float(r.std(ddof=1))
    cov = imu[0].angular_velocity_covariance[2, 2]
    return {"rate_hz": round(float(rate), 1), "sigma_rad_s": sigma,
            "density_rad_s_rthz": sigma / np.sqrt(rate), "msg_cov_zz": float(cov),
            "stops": per, "distinct_values": int(np.unique(np.round(r, 9)).size)}


def gyro_motion(imu, R) -> dict:
    """Over the whole run (moving too): the white noise from successive differences of the yaw
    rate (std / sqrt 2, an upper bound: the true rate changes between samples), and the mean
    yaw-rate bias against the IMU's own orientation when the messages carry one (integrated
    gyro yaw minus the orientation's yaw change, over the run's duration)."""
    t = np.array([r.stamp_ns for r in imu]) * 1e-9
    w = np.array([R @ r.angular_velocity for r in imu])[:, 2]
    d = np.diff(w)
    mad = 1.4826 * np.median(np.abs(d - np.median(d)))
    out = {"diff_sigma_rad_s": float(mad / np.sqrt(2))}
    if all(r.orientation is not None for r in imu):
        Rq = [quat_matrix(r.orientation) for r in imu]
        yaw = np.unwrap([np.arctan2((R @ q)[1, 0], (R @ q)[0, 0]) for q in Rq])
        integ = np.sum(0.5 * (w[1:] + w[:-1]) * np.diff(t))
        out["bias_vs_orientation_rad_s"] = float((integ - (yaw[-1] - yaw[0])) / (t[-1] - t[0]))
        out["orientation_yaw_change_rad"] = float(yaw[-1] - yaw[0])
        out["gyro_yaw_change_rad"] = float(integ)
    return out


def quat_matrix(q) -> np.ndarray:
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def measure(name, rel, odom_topic, imu_topic, min_stop) -> dict:
    path = DATA / rel
    log = read_bag(path, odom_topic=odom_topic, imu_topic=imu_topic, require=("odom",),
                   static_tfs=STATIC.get(rel, ()), scan_topic=SCAN.get(rel))
    odom = log.odom
    t = np.array([r.stamp_ns for r in odom]) * 1e-9
    t0 = t[0]
    t = t - t0
    flags = still_flags(odom)
    spans = stretches(t, flags)
    moving = np.flatnonzero(~flags)
    first, last = (t[moving[0]], t[moving[-1] + 1]) if moving.size else (t[-1], t[-1])
    start = first  # still from the first message until the first motion
    end = t[-1] - last
    mid = [(a, b) for a, b in spans if a >= first and b <= last and b - a > min_stop]
    durs = np.array([b - a for a, b in mid])
    still_all = [(a, b) for a, b in spans if b - a > min_stop]
    dist = float(np.linalg.norm(np.diff(np.array([r.position for r in odom])[:, :2], axis=0), axis=1).sum())
    out = {"name": name, "duration_s": round(float(t[-1]), 1), "odom_hz": round(float(1 / np.median(np.diff(t))), 1),
           "distance_m": round(dist, 1), "start_still_s": round(float(start), 2), "end_still_s": round(float(end), 2),
           "stops": len(mid), "stop_s": [round(float(d), 2) for d in durs],
           "stop_share": round(float(durs.sum() / max(last - first, 1e-9)), 3),
           "twist_filled": bool(any(np.abs(r.linear_velocity).max() > 0 for r in odom))}
    if log.imu:
        T = log.extrinsics.get(log.imu[0].frame_id, np.eye(4))
        out["gyro"] = gyro_stats(log.imu, still_all, t0, np.asarray(T)[:3, :3])
        out["gyro_motion"] = gyro_motion(log.imu, np.asarray(T)[:3, :3])
    return out


def summary(rows) -> str:
    """Pooled over the recordings: stops per metre driven, their durations (log-normal fit), and
    the start / end standstills of the recordings that begin / end at rest."""
    d = np.concatenate([r["stop_s"] for r in rows if r["stop_s"]])
    dist = sum(r["distance_m"] for r in rows)
    per_m = [r["stops"] / r["distance_m"] for r in rows if r["distance_m"] > 0]
    ld = np.log(d)
    starts = sorted(r["start_still_s"] for r in rows if r["start_still_s"] > 0.5)
    ends = sorted(r["end_still_s"] for r in rows if r["end_still_s"] > 0.5)
    q = np.percentile(d, [10, 25, 50, 75, 90])
    return (f"pooled: {d.size} stops over {dist:.0f} m = {d.size / dist:.4f} per m (one per {dist / d.size:.0f} m); "
            f"per recording median {np.median(per_m):.4f} per m\n"
            f"stop durations s: p10 {q[0]:.2f}, p25 {q[1]:.2f}, median {q[2]:.2f}, p75 {q[3]:.2f}, p90 {q[4]:.2f}, "
            f"max {d.max():.1f}; log-normal fit: median {np.exp(ld.mean()):.2f} s, sigma of ln {ld.std(ddof=1):.2f}\n"
            f"start standstill of the {len(starts)} of {len(rows)} recordings that begin at rest: {starts} s; "
            f"the others begin moving\n"
            f"end standstill of the {len(ends)} that end at rest: {ends} s")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--min-stop", type=float, default=0.5, help="a stop lasts longer than this, s")
    ap.add_argument("--json", type=Path, help="write every number here")
    args = ap.parse_args(argv)
    rows = [measure(*b, args.min_stop) for b in BAGS]
    print("| recording | s | m | odom Hz | twist | start still s | stops > %.1f s (s) | stopped share | end still s |" % args.min_stop)
    print("|---|---:|---:|---:|---|---:|---|---:|---:|")
    for r in rows:
        stops = ", ".join(f"{d:.1f}" for d in r["stop_s"]) if r["stop_s"] else "none"
        print(f"| {r['name']} | {r['duration_s']} | {r['distance_m']} | {r['odom_hz']} | {'yes' if r['twist_filled'] else 'no'} "
              f"| {r['start_still_s']} | {r['stops']}: {stops} | {r['stop_share']} | {r['end_still_s']} |")
    print("\n" + summary(rows))
    for r in rows:
        m = r.get("gyro_motion")
        if m:
            extra = (f"; against the IMU's orientation: bias {m['bias_vs_orientation_rad_s']:+.2e} rad/s "
                     f"(gyro turned {m['gyro_yaw_change_rad']:+.3f} rad, orientation {m['orientation_yaw_change_rad']:+.3f} rad)"
                     if "bias_vs_orientation_rad_s" in m else "")
            print(f"\n{r['name']} gyro z over the whole run: successive-difference sigma {m['diff_sigma_rad_s']:.2e} rad/s{extra}")
        g = r.get("gyro")
        if not g:
            continue
        print(f"\n{r['name']} gyro z at {g['rate_hz']} Hz: per-sample sigma {g['sigma_rad_s']:.2e} rad/s "
              f"({np.degrees(g['sigma_rad_s']):.3f} deg/s), density {g['density_rad_s_rthz']:.2e} rad/s/sqrt(Hz), "
              f"message covariance zz {g['msg_cov_zz']:.2e}, {g['distinct_values']} distinct values")
        for s in g["stops"]:
            print(f"  still at {s['start_s']:7.2f} s for {s['dur_s']:6.2f} s: n {s['n']:4d}, "
                  f"mean {s['mean_rad_s']:+.2e}, std {s['std_rad_s']:.2e} rad/s")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
