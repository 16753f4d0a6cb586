"""Mapping on the Freiburg logs: relations error (nearest pose within 50 ms) of `build_map`'s
trajectory and of the raw odometry, loop closures, run time; maps (YAML + PGM + PNG) and the
trajectories (TUM) under /tmp/fgloc-maps.

    .venv/bin/python benchmarks/mapping.py [--config FGLOC.yaml] [LOG ...]
        (default: mit-csail aces fr079 intel; the config's `map:` section sets the mapper)

One mapper parameter set for every log. The only per-log input is the laser mounting, which is
sensor data, not a tuning: fr079's bag says base_link -> laser = (+0.04, 0, 0) m, but the
original log's own parameters (kept in the Radish/GMapping copy,
radish-gmapping-corrected/freiburg-079-corrected.log.gz) say `robot_frontlaser_offset -0.04`:
the laser is 4 cm *behind* the robot centre, and the relations are between robot-centre poses
(both GMapping's poses and ours score best with the centre 0.04-0.08 m ahead of the bag's
laser-derived base pose, see benchmarks/mapping.md). The other three logs have offset 0 in both.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from fgloc.eval import evaluate_relations
from fgloc.io import read_log
from fgloc.io.mapfile import write_map
from fgloc.io.relations import read_relations
from fgloc.maps.build import build_map
from fgloc.types import Trajectory, interpolate_poses

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
BAGS = {
    "mit-csail": "freiburg-mit-csail/mit-csail.sort.bag",
    "aces": "freiburg-aces/aces.sort.bag",
    "fr079": "freiburg-fr079/fr079.sort.bag",
    "intel": "freiburg-intel/intel.sort.bag",
}
OUT = Path("/tmp/fgloc-maps")
STATIC_TF = {  # the original logs' robot_frontlaser_offset where the bag's /tf_static disagrees
    "fr079": ["base_link", "laser", "-0.04", "0", "0", "0", "0", "0"],
}


def png(grid, path: Path) -> None:
    from PIL import Image

    img = np.full(grid.data.shape, 205, np.uint8)
    img[grid.free] = 254
    img[grid.occupied] = 0
    Image.fromarray(img[::-1]).save(path)


def main(names: list[str], config_path: str | None = None) -> None:
    from fgloc.config import load_config
    from fgloc.io.frames import StaticTransform
    from fgloc.io.tum import write_tum

    cfg = load_config(config_path).map if config_path else None
    OUT.mkdir(parents=True, exist_ok=True)
    rows = []
    for name in names:
        bag = DATA / BAGS[name]
        relations = read_relations(bag.parent / f"{name}.relations")
        tfs = [StaticTransform.from_words(STATIC_TF[name])] if name in STATIC_TF else []
        log = read_log(bag, require=("odom", "scan"), static_tfs=tfs)
        t0 = time.perf_counter()
        result = build_map(log, cfg)
        wall = time.perf_counter() - t0
        ev = evaluate_relations(relations, result.trajectory)
        stamps = result.trajectory.stamps_ns
        odom = Trajectory(stamps, interpolate_poses(
            np.array([o.stamp_ns for o in log.odom]), np.stack([o.matrix for o in log.odom]), stamps))
        ev_odom = evaluate_relations(relations, odom)
        write_map(result.grid, OUT / f"{name}.yaml")
        png(result.grid, OUT / f"{name}.png")
        write_tum(result.trajectory, OUT / f"{name}.tum")
        rows.append((name, ev, ev_odom, result.n_loop_closures, len(result.keyframe_poses), wall))
        print(f"{name}: {ev.translation.mean:.4f} m, {ev.rotation_deg.mean:.3f} deg, {result.n_loop_closures} loops, {wall:.0f} s", flush=True)
    print()
    print("| log | trans. mean (m) | trans. std (m) | rot. mean (deg) | rot. std (deg) | loops | keyframes | run time (s) | odometry trans. mean / std (m) | odometry rot. mean / std (deg) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name, ev, eo, loops, kfs, wall in rows:
        print(f"| {name} | {ev.translation.mean:.4f} | {ev.translation.std:.4f} | {ev.rotation_deg.mean:.3f} | {ev.rotation_deg.std:.3f} "
              f"| {loops} | {kfs} | {wall:.0f} | {eo.translation.mean:.3f} / {eo.translation.std:.3f} | {eo.rotation_deg.mean:.2f} / {eo.rotation_deg.std:.2f} |")
    print(f"\nmaps (YAML + PGM + PNG) in {OUT}")


if __name__ == "__main__":
    args = sys.argv[1:]
    config = None
    if "--config" in args:
        i = args.index("--config")
        config = args[i + 1]
        del args[i:i + 2]
    main(args or list(BAGS), config)
