"""Mapping on the Freiburg logs: relations error of `build_map`'s trajectory and of the raw
odometry, split into local relations (stamps at most 10 s apart) and long-range ones (further
apart: revisits, loop closures), with loop closures, front-end fallbacks, run time; maps (YAML +
PGM + PNG) and the trajectories (TUM) under /tmp/fgloc-maps.

    .venv/bin/python benchmarks/mapping.py [--config FGLOC.yaml] [--thin S | --thin-m M] [--scans N] [--json OUT] [--out DIR] [LOG ...]
        (default: mit-csail aces fr079 intel; the config's `map:` section sets the mapper;
        --thin S keeps one scan per S seconds, --thin-m M one per M metres of odometry path:
        the sparse-scan regime of slower lasers; --out DIR writes the maps and trajectories
        there instead of /tmp/fgloc-maps, which other tools read; --scans N maps the first N scans
        only, scored on the relations within them)

Both trajectories are scored at the scan stamps (nearest pose within 50 ms). Thinned, the kept
scans are those due (one to two times the spacing after the last) nearest the relations' stamps,
and each relation's ends are moved onto kept scans through chains of the reference's own
relations (`fgloc.maps.thin.anchor_relations`); at full rate the relations are used as they are.

One mapper parameter set for every log. The only per-log input is the laser mounting, which is
sensor data, not a tuning: fr079's bag says base_link -> laser = (+0.04, 0, 0) m, but the
original log's own parameters (kept in the Radish/GMapping copy,
radish-gmapping-corrected/freiburg-079-corrected.log.gz) say `robot_frontlaser_offset -0.04`:
the laser is 4 cm *behind* the robot centre, and the relations are between robot-centre poses
(both GMapping's poses and ours score best with the centre 0.04-0.08 m ahead of the bag's
laser-derived base pose, see benchmarks/mapping.md). The other three logs have offset 0 in both.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from fgloc.eval import evaluate_relations
from fgloc.io import read_log
from fgloc.io.mapfile import write_map
from fgloc.io.relations import read_relations
from fgloc.maps.build import build_map
from fgloc.eval.relations import anchor_relations
from fgloc.maps.thin import odometry_trajectory, thin_scans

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
LOCAL_S = 10.0  # relations whose stamps are at most this far apart are "local"


def png(grid, path: Path) -> None:
    from PIL import Image

    img = np.full(grid.data.shape, 205, np.uint8)
    img[grid.free] = 254
    img[grid.occupied] = 0
    Image.fromarray(img[::-1]).save(path)


def score(relations, trajectory) -> dict:
    """Mean translation (m) / rotation (deg) error over all, local and long-range relations."""
    ev = evaluate_relations(relations, trajectory)
    dt = np.abs(relations.t2_ns - relations.t1_ns)[ev.matched_index] / 1e9
    out = {"n": ev.matched}
    for name, sel in (("all", np.ones(len(dt), bool)), ("local", dt <= LOCAL_S), ("long", dt > LOCAL_S)):
        out[name] = {"n": int(sel.sum()), "m": float(ev.translation_error_m[sel].mean()) if sel.any() else float("nan"),
                     "deg": float(np.degrees(ev.rotation_error_rad[sel]).mean()) if sel.any() else float("nan")}
    return out


def first_scans(log, relations, n: int):
    """The log's first `n` scans (the odometry as it is) and the relations whose both ends lie
    before the last of them: a stretch of a long log to compare mapper settings on."""
    import dataclasses

    log.scans = log.scans[:n]
    end = log.scans[-1].stamp_ns
    keep = (relations.t1_ns <= end) & (relations.t2_ns <= end)
    return log, type(relations)(**{f.name: getattr(relations, f.name)[keep]
                                   if isinstance(getattr(relations, f.name), np.ndarray) and len(getattr(relations, f.name)) == len(keep)
                                   else getattr(relations, f.name) for f in dataclasses.fields(relations)})


def main(names: list[str], config_path: str | None = None, thin: tuple[str, float] | None = None,
         json_out: str | None = None, out_dir: str | None = None, scans: int | None = None) -> None:
    from fgloc.config import load_config
    from fgloc.io.frames import StaticTransform
    from fgloc.io.tum import write_tum

    cfg = load_config(config_path).map if config_path else None
    out = Path(out_dir) if out_dir else OUT
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    tag = ("" if thin is None else f"-thin{thin[1]:g}{'s' if thin[0] == 'period' else 'm'}") + (f"-first{scans}" if scans else "")
    for name in names:
        bag = DATA / BAGS[name]
        relations = read_relations(bag.parent / f"{name}.relations")
        tfs = [StaticTransform.from_words(STATIC_TF[name])] if name in STATIC_TF else []
        log = read_log(bag, require=("odom", "scan"), static_tfs=tfs)
        if thin is not None:
            ref = np.concatenate([relations.t1_ns, relations.t2_ns])
            log = thin_scans(log, **{"period_s" if thin[0] == "period" else "distance_m": thin[1]}, prefer_ns=ref)
            relations = anchor_relations(relations, np.array([s.stamp_ns for s in log.scans]))
        if scans:
            log, relations = first_scans(log, relations, scans)
        t0 = time.perf_counter()
        result = build_map(log, cfg)
        wall = time.perf_counter() - t0
        ev = score(relations, result.trajectory)
        ev_odom = score(relations, odometry_trajectory(log, result.trajectory.stamps_ns))
        write_map(result.grid, out / f"{name}{tag}.yaml")
        png(result.grid, out / f"{name}{tag}.png")
        write_tum(result.trajectory, out / f"{name}{tag}.tum")
        row = {"log": name + tag, "scans": len(log.scans), "mapper": ev, "odometry": ev_odom, "wall_s": wall,
               "keyframes": len(result.keyframe_poses), "summary": getattr(result, "summary", {}), "loops": result.n_loop_closures}
        rows.append(row)
        print(json.dumps(row), flush=True)
    print()
    print("| log | scans | mapper local m / deg | odometry local m / deg | mapper long-range m / deg | odometry long-range m / deg "
          "| mapper all m | loops accepted / rejected | front-end fallbacks | run time s |")
    print("|---|---:|---|---|---|---|---|---|---|---:|")
    for r in rows:
        m, o, s = r["mapper"], r["odometry"], r["summary"]
        print(f"| {r['log']} | {r['scans']} | {m['local']['m']:.4f} / {m['local']['deg']:.2f} | {o['local']['m']:.4f} / {o['local']['deg']:.2f} "
              f"| {m['long']['m']:.3f} / {m['long']['deg']:.2f} | {o['long']['m']:.3f} / {o['long']['deg']:.2f} | {m['all']['m']:.4f} "
              f"| {s.get('loops_accepted', '-')} / {s.get('loops_rejected', '-')} | {s.get('frontend_fallbacks', '-')} | {r['wall_s']:.0f} |")
    print(f"\nmaps (YAML + PGM + PNG) in {out}")
    if json_out:
        Path(json_out).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    args = sys.argv[1:]
    opts: dict[str, str] = {}
    for flag in ("--config", "--thin", "--thin-m", "--json", "--out", "--scans"):
        if flag in args:
            i = args.index(flag)
            opts[flag] = args[i + 1]
            del args[i:i + 2]
    thin = ("period", float(opts["--thin"])) if "--thin" in opts else ("distance", float(opts["--thin-m"])) if "--thin-m" in opts else None
    main(args or list(BAGS), opts.get("--config"), thin, opts.get("--json"), opts.get("--out"),
         int(opts["--scans"]) if "--scans" in opts else None)
