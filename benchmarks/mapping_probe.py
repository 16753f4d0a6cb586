"""The mapper, its front end alone and the raw odometry scored on the same relations, on a
stretch of a Freiburg log (the mapping.md "why no single parameter set" runs):

    .venv/bin/python benchmarks/mapping_probe.py LOG N CONFIG.yaml|- OUT.npz [THIN_S]

maps the first N scans (0: all; THIN_S: thinned to one scan per THIN_S seconds first, as
benchmarks/mapping.py --thin), prints one JSON line (mapper / front end / odometry: all, local,
long-range relation errors, and the mapper's summary) and writes OUT.npz with the trajectories
and the per-relation translation errors, to list the relations where the mapper is worse
than the odometry."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import mapping as bm  # noqa: E402

from fgloc.config import load_config  # noqa: E402
from fgloc.eval import evaluate_relations  # noqa: E402
from fgloc.eval.relations import anchor_relations  # noqa: E402
from fgloc.io import read_log  # noqa: E402
from fgloc.io.frames import StaticTransform  # noqa: E402
from fgloc.io.relations import read_relations  # noqa: E402
from fgloc.maps.build import build_map  # noqa: E402
from fgloc.maps.thin import odometry_trajectory, thin_scans  # noqa: E402


def main(name: str, n: int, cfg_path: str, out: str, thin: float | None = None) -> None:
    bag = bm.DATA / bm.BAGS[name]
    rel = read_relations(bag.parent / f"{name}.relations")
    tfs = [StaticTransform.from_words(bm.STATIC_TF[name])] if name in bm.STATIC_TF else []
    log = read_log(bag, require=("odom", "scan"), static_tfs=tfs)
    if thin:
        log = thin_scans(log, period_s=thin, prefer_ns=np.concatenate([rel.t1_ns, rel.t2_ns]))
        rel = anchor_relations(rel, np.array([s.stamp_ns for s in log.scans]))
    if n > 0:
        log, rel = bm.first_scans(log, rel, n)
    cfg = load_config(cfg_path).map if cfg_path != "-" else None
    t0 = time.perf_counter()
    res = build_map(log, cfg)
    wall = time.perf_counter() - t0
    trajs = {"mapper": res.trajectory, "front": res.frontend, "odom": odometry_trajectory(log, res.trajectory.stamps_ns)}
    row = {"wall_s": wall, "summary": {k: v for k, v in res.summary.items() if k != "loops_rejected_list"}}
    row.update({k: bm.score(rel, tr) for k, tr in trajs.items()})
    print(json.dumps(row))
    evs = {k: evaluate_relations(rel, tr) for k, tr in trajs.items()}
    np.savez(out, stamps=res.trajectory.stamps_ns, traj=res.trajectory.planar, front=res.frontend.planar, t1=rel.t1_ns, t2=rel.t2_ns,
             **{f"{k}_err": e.translation_error_m for k, e in evs.items()}, **{f"{k}_idx": e.matched_index for k, e in evs.items()})


if __name__ == "__main__":
    a = sys.argv[1:]
    main(a[0], int(a[1]), a[2], a[3], float(a[4]) if len(a) > 4 else None)
