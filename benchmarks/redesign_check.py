"""Issue 19's no-regression check: the same measurement on two commits, on the same input files,
with each run's CPU seconds (comparable across the shared machine's load, unlike wall time).

The script uses only API that both the pre-redesign commit and main have, so one copy of it runs
either commit: put that commit's tree first on PYTHONPATH (a scratch worktree for the old one).

    # Freiburg relations, fg online, on maps pinned in DIR (LOG.yaml + .pgm, copied once: the
    # shared /tmp/fgloc-maps is rebuilt by others' mapping runs)
    PYTHONPATH=TREE python benchmarks/redesign_check.py freiburg --maps DIR aces mit-csail fr079 intel
    # global start (benchmarks/graph.py --global-start's measure) on bags simulated once into
    # DIR/SEED (`fgloc simulate DIR/SEED --world office --route loop --seed SEED`)
    PYTHONPATH=TREE python benchmarks/redesign_check.py global --bags DIR 1000 1001 ...
    # the demo bag (`fgloc simulate DIR --world office --route loop --seed 0`): EKF, fg online,
    # fg batch in one process; ATE (RMSE), strict success, fg / EKF run time
    PYTHONPATH=TREE python benchmarks/redesign_check.py demo --sim DIR

Results: benchmarks/redesign_check.md.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

import fgloc
from fgloc.api import load_sensor_log, localize
from fgloc.estimators import MethodOptions
from fgloc.eval import evaluate_relations, evaluate_trajectory
from fgloc.io.mapfile import read_map
from fgloc.io.relations import read_relations
from fgloc.io.tum import read_tum
from fgloc.types import SensorLog, interpolate_poses, planar_from_matrix

sys.path.insert(0, str(Path(__file__).resolve().parent))
from settling import settling  # noqa: E402

# benchmarks/mapping.py's log table, repeated here: mapping.py imports API the pre-redesign commit lacks
DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
BAGS = {"mit-csail": "freiburg-mit-csail/mit-csail.sort.bag", "aces": "freiburg-aces/aces.sort.bag",
        "fr079": "freiburg-fr079/fr079.sort.bag", "intel": "freiburg-intel/intel.sort.bag"}
STATIC_TF = {"fr079": ["base_link", "laser", "-0.04", "0", "0", "0", "0", "0"]}  # robot_frontlaser_offset


def timed(log, method: str, options: MethodOptions):
    """localize(), with its wall and CPU seconds."""
    t0, c0 = time.perf_counter(), time.process_time()
    r = localize(log, method, options=options)
    return r, time.perf_counter() - t0, time.process_time() - c0


def freiburg(maps: Path, names: list[str]) -> None:
    """fg online from the map frame's origin (benchmarks/freiburg.py's run) on the pinned maps."""
    for name in names:
        tf = [STATIC_TF[name]] if name in STATIC_TF else []
        log = load_sensor_log(DATA / BAGS[name], static_tf_words=tf, require=("odom", "scan"))
        stamps = np.array([o.stamp_ns for o in log.odom])
        start = planar_from_matrix(interpolate_poses(stamps, np.stack([o.matrix for o in log.odom]), np.array([log.scans[0].stamp_ns]))[0])
        path = maps / f"{name}.yaml"
        r, wall, cpu = timed(log, "fg", MethodOptions(initial_pose=tuple(float(v) for v in start), grid=read_map(path), map_path=path, mode="online"))
        ev = evaluate_relations(read_relations((DATA / BAGS[name]).parent / f"{name}.relations"), r.trajectory)
        not_ok = float(np.mean([s != "ok" for _, s, _ in r.run.status])) if r.run.status else 0.0
        stats = r.run.config.get("stats", {})
        print(f"{name} fg-online: {ev.translation.mean:.4f} m, {ev.rotation_deg.mean:.3f} deg, not ok {100 * not_ok:.1f} %, "
              f"wall {wall:.0f} s, cpu {cpu:.1f} s, {stats}", flush=True)


def global_start(bags: Path, seeds: list[str]) -> None:
    """fg from a global start on odometry + scans: hand-over, and from when on the error stays < 0.10 m."""
    settled = []
    for seed in seeds:
        d = bags / seed
        log = load_sensor_log(d / "bag", require=("odom", "scan"))
        gt = read_tum(d / "groundtruth.tum")
        maplog = SensorLog("sim", odom=log.odom, scans=log.scans, extrinsics=log.extrinsics)
        r, wall, cpu = timed(maplog, "fg", MethodOptions(grid=read_map(d / "map.yaml"), map_path=d / "map.yaml", global_start=True))
        err, t, t_ok, t_hand = settling(r.trajectory, gt, r.run.diagnostics)
        settled.append(t_ok)
        print(f"seed {seed}: hand-over {t_hand:.1f} s, error < 0.10 m from {t_ok:.1f} s on, "
              f"mean error after 10 s {err[t > 10].mean():.4f} m, cpu {cpu:.1f} s", flush=True)
    s = np.asarray(settled)
    print(f"error < 0.10 m within 10 s in {np.mean(s <= 10.0):.0%} of {len(s)} runs, median from {np.median(s):.1f} s, max {s.max():.1f} s")


def demo(sim: Path) -> None:
    """EKF, fg online and fg batch on the demo bag in one process."""
    start = tuple(json.load(open(sim / "truth.json"))["start_pose_map"])
    grid, gt = read_map(sim / "map.yaml"), read_tum(sim / "groundtruth.tum")
    cpu_of = {}
    for label, method, mode in (("ekf", "ekf", None), ("fg-online", "fg", "online"), ("fg-batch", "fg", "batch")):
        log = load_sensor_log(sim / "bag")
        opts = MethodOptions(initial_pose=start) if method == "ekf" else MethodOptions(initial_pose=start, grid=grid, map_path=sim / "map.yaml", mode=mode)
        r, wall, cpu = timed(log, method, opts)
        ev = evaluate_trajectory(gt, r.trajectory)
        cpu_of[label] = cpu
        strict = ev.success["strict"].both if "strict" in ev.success else float("nan")
        print(f"{label}: ATE {ev.ate.rmse:.4f} m, strict {100 * strict:.1f} %, wall {wall:.1f} s, cpu {cpu:.1f} s"
              + (f", cpu / ekf {cpu / cpu_of['ekf']:.3f}" if label != "ekf" else ""), flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="what", required=True)
    f = sub.add_parser("freiburg")
    f.add_argument("--maps", type=Path, required=True)
    f.add_argument("logs", nargs="+")
    g = sub.add_parser("global")
    g.add_argument("--bags", type=Path, required=True)
    g.add_argument("seeds", nargs="+")
    d = sub.add_parser("demo")
    d.add_argument("--sim", type=Path, required=True)
    args = ap.parse_args(argv)
    print(f"fgloc from {Path(fgloc.__file__).parent}", flush=True)
    if args.what == "freiburg":
        freiburg(args.maps, args.logs)
    elif args.what == "global":
        global_start(args.bags, args.seeds)
    else:
        demo(args.sim)
    return 0


if __name__ == "__main__":
    sys.exit(main())
