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

from freiburg import load_log, map_for, start_pose  # noqa: E402
from mapping import OUT  # noqa: E402

from fgloc.api import localize  # noqa: E402
from fgloc.estimators import MethodOptions, method_module  # noqa: E402
from fgloc.io.mapfile import read_map  # noqa: E402
from fgloc.io.tum import read_tum  # noqa: E402
from fgloc.types import interpolate_poses, planar_from_matrix  # noqa: E402


def run(name: str, log, grid, global_search: bool, known: bool) -> str:
    """One line: fg from a global start (or, with `known`, from benchmarks/freiburg.py's start)."""
    map_path = map_for(name)
    cfg = method_module("fg").load_config(None)
    if not global_search:
        cfg.graph.recovery.search_s = 0.0
    start = tuple(float(v) for v in start_pose(log)) if known else None
    options = MethodOptions(grid=grid, map_path=map_path, mode="online", global_start=not known, initial_pose=start)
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
        log, grid = load_log(name), read_map(map_for(name))
        print(run(name, log, grid, not args.no_global_search, known=False), flush=True)
        print(run(name, log, grid, True, known=True), flush=True)


if __name__ == "__main__":
    main()
