"""fg started with `--global` (no initial pose) on the real Freiburg logs: when the particle
filter hands over to the graph, and how far the poses after it are from the mapper's
trajectory (benchmarks/mapping.py's LOG.tum, in the map's frame).

    .venv/bin/python benchmarks/freiburg_global.py [LOG ...]   (default: intel aces mit-csail)
    .venv/bin/python benchmarks/freiburg_global.py --no-global-search intel   (init.global_search_s 0,
    init.rival_check false: the particle filter on its own)

Maps come from /tmp/fgloc-maps/LOG.yaml (built by benchmarks/mapping.py when missing). "Confident
wrong" counts poses with status ok more than 0.5 m from the mapper's trajectory. Each log is run
a second time from the known start (benchmarks/freiburg.py's): where the mapper's trajectory
itself is off (aces at 510 s and 962 s), that run shows the same poses beyond 0.3 m.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from freiburg import map_for  # noqa: E402
from mapping import BAGS, DATA, OUT, STATIC_TF  # noqa: E402

from fgloc.api import load_sensor_log, localize  # noqa: E402
from fgloc.estimators import MethodOptions, method_module  # noqa: E402
from fgloc.io.mapfile import read_map  # noqa: E402
from fgloc.io.tum import read_tum  # noqa: E402
from fgloc.types import interpolate_poses, planar_from_matrix  # noqa: E402


def run(name: str, global_search: bool, known: bool) -> str:
    """One line: fg from a global start (or, with `known`, from the map frame's origin pose)."""
    bag = DATA / BAGS[name]
    tf = [STATIC_TF[name]] if name in STATIC_TF else []
    log = load_sensor_log(bag, static_tf_words=tf, require=("odom", "scan"))
    map_path = map_for(name)
    cfg = method_module("fg").load_config(None)
    if not global_search:
        cfg.graph.init.global_search_s = 0.0
        cfg.graph.init.rival_check = False
    options = MethodOptions(grid=read_map(map_path), map_path=map_path, mode="online", global_start=not known)
    if known:  # the odometry pose at the first scan, as benchmarks/freiburg.py starts
        stamps = np.array([o.stamp_ns for o in log.odom])
        start = planar_from_matrix(interpolate_poses(stamps, np.stack([o.matrix for o in log.odom]), np.array([log.scans[0].stamp_ns]))[0])
        options = MethodOptions(grid=options.grid, map_path=map_path, mode="online", initial_pose=tuple(float(v) for v in start))
    t0 = time.perf_counter()
    r = localize(log, "fg", config=cfg, options=options)
    wall = time.perf_counter() - t0
    ref = read_tum(OUT / f"{name}.tum")
    tr = r.trajectory
    ref_xy = planar_from_matrix(interpolate_poses(ref.stamps_ns, ref.poses, tr.stamps_ns))[:, :2]
    err = np.hypot(*(tr.planar[:, :2] - ref_xy).T)
    t = (tr.stamps_ns - tr.stamps_ns[0]) * 1e-9
    status = np.array([s for _, s, _ in r.run.status])
    graph = np.array(["global localization" not in why for _, _, why in r.run.status])
    stats = r.run.config.get("stats", {})
    head = f"{name:10s} {'known start' if known else 'global':11s} {t[-1]:6.0f} s of log, {wall:5.0f} s wall:"
    if not graph.any():
        return f"{head} the particle filter never handed over"
    after = t >= t[np.argmax(graph)]
    return (f"{head} first graph pose at {t[np.argmax(graph)]:6.1f} s; after it: median {np.median(err[after]):.3f} m from the "
            f"mapper's trajectory, {np.sum(err[after] > 0.3)} of {after.sum()} poses beyond 0.3 m, "
            f"{int(np.sum((status == 'ok') & (err > 0.5)))} confident wrong; re-arms {stats.get('rearms')}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("logs", nargs="*", default=["intel", "aces", "mit-csail"])
    ap.add_argument("--no-global-search", action="store_true")
    args = ap.parse_args()
    for name in args.logs:
        print(run(name, not args.no_global_search, known=False), flush=True)
        print(run(name, True, known=True), flush=True)


if __name__ == "__main__":
    main()
