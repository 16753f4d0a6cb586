"""Map one half of a log, localize the other: fg and MCL (nav2 defaults) on a map that covers
only what the first half saw, scored on the relations of the second half.

    .venv/bin/python benchmarks/offmap.py [LOG ...]         (default: intel aces fr079)
    OFFMAP_RUNS=fg .venv/bin/python benchmarks/offmap.py   (a subset of fg, mcl)
    OFFMAP_OUT=/tmp/f .venv/bin/python benchmarks/offmap.py (where maps and tables go)
    OFFMAP_FG_CONFIG=FILE ...  (fg's config; default: configs/fg_offmap.yaml, lidar odometry on)

For each log: `build_map` (fgloc's mapper, as `fgloc map`) over the odometry and scans stamped
before the split (intel: 976054215.675, the stamp of issue 18; the others: the middle of the scan
time span); both localizers then run over the records from the split on, started at the
mapper's last pose, in the mapper's frame. Scored on the relations whose two stamps both lie
after the split: mean, median, share > 0.5 m; the share of poses whose status is "lost"; and the
largest jump: the largest difference, over one scan, between the step of the output pose and the
step of the odometry (a localizer that teleports shows here). fr079 gets its laser offset
(benchmarks/mapping.py STATIC_TF). Maps are cached under OUT (delete them to rebuild); each run
appends its table and the command to OUT/offmap.txt and writes every output pose (status, pose,
position sigma, reason), the relations off by more than 0.5 m and the counters to
OUT/LOG-METHOD.poses.txt.
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from mapping import BAGS, DATA, STATIC_TF  # noqa: E402

from fgloc.api import load_method_config, load_sensor_log, localize  # noqa: E402
from fgloc.estimators import MethodOptions  # noqa: E402
from fgloc.eval import evaluate_relations  # noqa: E402
from fgloc.io.mapfile import read_map, write_map  # noqa: E402
from fgloc.io.relations import Relations, read_relations  # noqa: E402
from fgloc.types import interpolate_poses, planar_from_matrix, wrap_angle  # noqa: E402

SPLIT_S = {"intel": 976054215.675}  # the others: the middle of the scan time span
OUT = Path(os.environ.get("OFFMAP_OUT", "/tmp/fgloc-offmap"))
RUNS = tuple(r for r in os.environ.get("OFFMAP_RUNS", "fg,mcl").split(",") if r)
LOGS = ("intel", "aces", "fr079")
FG_CONFIG = os.environ.get("OFFMAP_FG_CONFIG") or str(Path(__file__).resolve().parents[1] / "configs" / "fg_offmap.yaml")


@dataclass
class Row:
    log: str
    method: str
    relations: int
    mean_m: float
    median_m: float
    over_half_m: float  # share of relations > 0.5 m
    lost: float  # share of poses with status lost
    degraded: float
    max_jump_m: float
    wall_s: float


def split_log(log, split_ns: int):
    """(first half, second half) of a SensorLog at `split_ns` (records at the split go second)."""
    def part(keep):
        return replace(log, odom=[r for r in log.odom if keep(r.stamp_ns)], imu=[r for r in log.imu if keep(r.stamp_ns)],
                       scans=[r for r in log.scans if keep(r.stamp_ns)], warnings={})
    return part(lambda t: t < split_ns), part(lambda t: t >= split_ns)


def relations_after(rel: Relations, split_ns: int) -> Relations:
    keep = (rel.t1_ns >= split_ns) & (rel.t2_ns >= split_ns)
    return Relations(rel.t1_ns[keep], rel.t2_ns[keep], rel.poses[keep], rel.source)


def max_jump(trajectory, log) -> float:
    """The largest difference over one output step between the pose's step and the odometry's
    (m, the translation of inv(odometry step) * pose step)."""
    stamps = np.array([o.stamp_ns for o in log.odom])
    odom = interpolate_poses(stamps, np.stack([o.matrix for o in log.odom]), trajectory.stamps_ns)
    P = trajectory.poses
    d_est = np.linalg.inv(P[:-1]) @ P[1:]
    d_odom = np.linalg.inv(odom[:-1]) @ odom[1:]
    E = np.linalg.inv(d_odom) @ d_est
    return float(np.max(np.linalg.norm(E[:, :2, 3], axis=1))) if len(E) else 0.0


def map_first_half(name: str, first):
    """The mapper's grid (cached as OUT/NAME-half.yaml) and its last pose (x, y, yaw)."""
    from fgloc.maps.build import build_map

    path, pose_path = OUT / f"{name}-half.yaml", OUT / f"{name}-half.last.txt"
    if path.is_file() and pose_path.is_file():
        return read_map(path), path, np.loadtxt(pose_path)
    t0 = time.perf_counter()
    result = build_map(first)
    print(f"{name}: mapped the first half in {time.perf_counter() - t0:.0f} s", flush=True)
    write_map(result.grid, path)
    last = planar_from_matrix(result.trajectory.poses[-1])
    # the second half starts at its first scan: carry the mapper's last pose on by the odometry between them
    np.savetxt(pose_path, last)
    return read_map(path), path, last


def carried_to(pose: np.ndarray, first, second) -> np.ndarray:
    """The mapper's last pose (at the first half's last scan) carried by the odometry to the
    second half's first scan."""
    odom = first.odom + second.odom
    stamps = np.array([o.stamp_ns for o in odom])
    Ts = interpolate_poses(stamps, np.stack([o.matrix for o in odom]), np.array([first.scans[-1].stamp_ns, second.scans[0].stamp_ns]))
    d = planar_from_matrix(np.linalg.inv(Ts[0]) @ Ts[1])
    c, s = np.cos(pose[2]), np.sin(pose[2])
    return np.array([pose[0] + c * d[0] - s * d[1], pose[1] + s * d[0] + c * d[1], wrap_angle(pose[2] + d[2])])


def run_log(name: str, runs=RUNS) -> list[Row]:
    bag = DATA / BAGS[name]
    log = load_sensor_log(bag, static_tf_words=[STATIC_TF[name]] if name in STATIC_TF else [], require=("odom", "scan"))
    stamps = np.array([s.stamp_ns for s in log.scans])
    split_ns = int(round(SPLIT_S[name] * 1e9)) if name in SPLIT_S else int((stamps[0] + stamps[-1]) // 2)
    first, second = split_log(log, split_ns)
    grid, map_path, last = map_first_half(name, first)
    start = carried_to(last, first, second)
    rel = relations_after(read_relations(bag.parent / f"{name}.relations"), split_ns)
    rows = []
    for method in runs:
        t0 = time.perf_counter()
        config = load_method_config("fg", FG_CONFIG) if method == "fg" and FG_CONFIG else None
        r = localize(second, method, config=config, options=MethodOptions(initial_pose=tuple(float(v) for v in start), grid=grid, map_path=map_path))
        wall = time.perf_counter() - t0
        ev = evaluate_relations(rel, r.trajectory)
        e = ev.translation_error_m
        st = [s for _, s, _ in r.run.status]
        lost = float(np.mean([s == "lost" for s in st])) if st else 0.0
        degraded = float(np.mean([s == "degraded" for s in st])) if st else 0.0
        row = Row(name, method, ev.matched, float(np.mean(e)), float(np.median(e)), float(np.mean(e > 0.5)), lost, degraded,
                  max_jump(r.trajectory, second), wall)
        rows.append(row)
        write_poses(OUT / f"{name}-{method}.poses.txt", r, rel, ev)
        print(f"{name} {method}: mean {row.mean_m:.4f} m, median {row.median_m:.4f} m, > 0.5 m {100 * row.over_half_m:.1f} %, "
              f"lost {100 * lost:.1f} %, degraded {100 * degraded:.1f} %, max jump {row.max_jump_m:.2f} m, {wall:.0f} s", flush=True)
    return rows


def write_poses(path: Path, r, rel: Relations, ev) -> None:
    """Per output pose: seconds since the first, status, x, y, yaw, position sigma (m), reason;
    then the relations off by more than 0.5 m (seconds of their two stamps, error), and the run's
    counters: where each large error came from."""
    T = r.trajectory
    t0 = T.stamps_ns[0]
    sd = np.full(len(T.stamps_ns), np.nan) if T.covariance is None else np.sqrt(T.covariance[:, 0, 0] + T.covariance[:, 1, 1])
    with open(path, "w") as f:
        for (s, st, why), p, sig in zip(r.run.status, T.planar, sd):
            f.write(f"{(s - t0) * 1e-9:9.2f} {st:8s} {p[0]:8.2f} {p[1]:8.2f} {p[2]:6.2f} {sig:7.3f} {why}\n")
        f.write("# relations > 0.5 m: t1 s, t2 s, error m\n")
        for k in np.flatnonzero(ev.translation_error_m > 0.5):
            i = ev.matched_index[k]
            f.write(f"# {(rel.t1_ns[i] - t0) * 1e-9:9.2f} {(rel.t2_ns[i] - t0) * 1e-9:9.2f} {ev.translation_error_m[k]:7.2f}\n")
        f.write(f"# stats {r.run.config.get('stats', {})}\n")


def table(rows: list[Row]) -> str:
    lines = ["| log | method | relations | mean m | median m | > 0.5 m % | lost % | degraded % | max jump m | run time s |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r.log} | {r.method} | {r.relations} | {r.mean_m:.4f} | {r.median_m:.4f} | {100 * r.over_half_m:.1f} | "
                     f"{100 * r.lost:.1f} | {100 * r.degraded:.1f} | {r.max_jump_m:.2f} | {r.wall_s:.0f} |")
    return "\n".join(lines)


def write_report(rows: list[Row], path: Path, command: str) -> None:
    """Append the table and the command that produced it to `path`."""
    with open(path, "a") as f:
        f.write(f"$ {command}\n\n{table(rows)}\n\n")


def main(names: list[str]) -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    rows = [row for name in names for row in run_log(name)]
    print()
    print(table(rows))
    command = " ".join([f"OFFMAP_RUNS={','.join(RUNS)}", "python", "benchmarks/offmap.py", *names])
    write_report(rows, OUT / "offmap.txt", command)
    print(f"\nappended to {OUT / 'offmap.txt'}")


if __name__ == "__main__":
    main(sys.argv[1:] or list(LOGS))
