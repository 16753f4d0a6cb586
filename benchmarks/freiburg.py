"""Map-based localization on the real Freiburg logs (no IMU): fg online, fg batch and MCL (nav2
defaults) on the map `fgloc map` built from the same log, scored with the relations metric.

    .venv/bin/python benchmarks/freiburg.py [LOG ...]   (default: aces mit-csail intel fr079)
    FREIBURG_RUNS=fg-online .venv/bin/python benchmarks/freiburg.py   (a subset of the runs:
    any of fg-online, fg-batch, mcl, comma-separated; default all three)
    FREIBURG_FG_CONFIG=configs/fg_no_kidnap_recovery.yaml ...   (fg with that config)

Maps are read from /tmp/fgloc-maps/LOG.yaml (written by benchmarks/mapping.py; built here when
missing). Every method starts at the map frame's origin pose: the odometry pose at the first scan
(the mapper's map frame). fr079 gets the laser offset of its original log (benchmarks/mapping.py
STATIC_TF), as the map was built with it. fg's counters (local recoveries, relocalisations,
switches, losses, whole-map searches) are printed beside its numbers.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from mapping import BAGS, DATA, OUT, STATIC_TF  # noqa: E402

from fgloc.api import load_method_config, load_sensor_log, localize  # noqa: E402
from fgloc.estimators import MethodOptions  # noqa: E402
from fgloc.eval import evaluate_relations  # noqa: E402
from fgloc.io.mapfile import read_map  # noqa: E402
from fgloc.io.relations import read_relations  # noqa: E402
from fgloc.types import interpolate_poses, planar_from_matrix  # noqa: E402

FG_CONFIG = os.environ.get("FREIBURG_FG_CONFIG")
RUNS = tuple(r for r in (("fg-online", "fg", "online"), ("fg-batch", "fg", "batch"), ("mcl", "mcl", None))
             if r[0] in os.environ.get("FREIBURG_RUNS", "fg-online,fg-batch,mcl").split(","))


def map_for(name: str) -> Path:
    path = OUT / f"{name}.yaml"
    if not path.is_file():
        import mapping

        mapping.main([name])
    return path


def load_log(name: str):
    """The log's odometry and scans (fr079 with its laser offset, STATIC_TF)."""
    tf = [STATIC_TF[name]] if name in STATIC_TF else []
    return load_sensor_log(DATA / BAGS[name], static_tf_words=tf, require=("odom", "scan"))


def start_pose(log) -> np.ndarray:
    """The odometry pose at the first scan (x, y, yaw): the mapper's map frame, where every
    method starts."""
    stamps = np.array([o.stamp_ns for o in log.odom])
    return planar_from_matrix(interpolate_poses(stamps, np.stack([o.matrix for o in log.odom]), np.array([log.scans[0].stamp_ns]))[0])


def main(names: list[str]) -> None:
    rows = []
    for name in names:
        relations = read_relations((DATA / BAGS[name]).parent / f"{name}.relations")
        log = load_log(name)
        start = start_pose(log)
        map_path = map_for(name)
        grid = read_map(map_path)
        for label, method, mode in RUNS:
            t0 = time.perf_counter()
            config = load_method_config(method, FG_CONFIG) if method == "fg" and FG_CONFIG else None
            r = localize(log, method, config=config,
                         options=MethodOptions(initial_pose=tuple(float(v) for v in start), grid=grid, map_path=map_path, mode=mode))
            wall = time.perf_counter() - t0
            ev = evaluate_relations(relations, r.trajectory)
            stats = r.run.config.get("stats", {})
            extra = ", ".join(f"{k} {stats[k]}" for k in ("local_recoveries", "relocalisations", "switches", "rearms", "searches") if k in stats)
            not_ok = float(np.mean([s != "ok" for _, s, _ in r.run.status])) if r.run.status else 0.0
            rows.append((name, label, ev, wall, not_ok, extra))
            print(f"{name} {label}: {ev.translation.mean:.4f} m, {ev.rotation_deg.mean:.3f} deg, {wall:.0f} s, not ok {100 * not_ok:.1f} % {extra}", flush=True)
    print()
    print("| log | method | translation mean / std m | rotation mean / std deg | run time s | poses not ok % | fg counters |")
    print("|---|---|---|---|---:|---:|---|")
    for name, label, ev, wall, not_ok, extra in rows:
        print(f"| {name} | {label} | {ev.translation.mean:.4f} / {ev.translation.std:.4f} | {ev.rotation_deg.mean:.3f} / {ev.rotation_deg.std:.3f} "
              f"| {wall:.0f} | {100 * not_ok:.1f} | {extra} |")


if __name__ == "__main__":
    main(sys.argv[1:] or ["aces", "mit-csail", "intel", "fr079"])
