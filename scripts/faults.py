"""Fault suite scoring (issue 7, item 2): every fault of fgloc.sim.faults on a simulated run,
every method through fgloc.api.localize, scored for detection, recovery and confident errors.
Prints a markdown table and writes benchmarks/faults.md.

    .venv/bin/python scripts/faults.py [--world office --route loop --seed 1]
        [--methods odom,ekf,mcl,fg] [--kidnap-seeds 0-19] [--out benchmarks/faults.md] [--bags DIR]
        [--sensors harsh] [--faults lidar,slip]

Method "fg-noimu" is fg with graph.use_imu off (what the IMU buys: benchmarks/faults_imu.md);
--sensors simulates every run with a sensor profile (fgloc.sim.profiles), --faults keeps the
faults whose labels start with one of the given prefixes (and the clean run).

Measures per (fault, method), the fault window [start, end] taken from the faulted truth:
- noticed: in [start, end + 2 s] the trace of the xy covariance reaches >= 2x its median over
  the 5 s before the fault, or the health status (RunResult.status, fgloc.estimators.base.
  HealthMonitor) is worse than it was just before the fault;
  For faults lasting the whole run (blocked beams, time offset, furniture moved): against the
  clean run, >= 10 points more poses not ok, or the median xy covariance trace doubled;
- recovered / recovery s (not for whole-run faults): first estimate at or after `end` from which the position error stays
  below 0.10 m for 1 s; the time from `end` to it;
- max err: the largest position error from `start` to the recovery (or the end of the run);
- confident wrong: estimates anywhere in the run with status ok, error > 0.5 m and the truth
  outside the 3-sigma ellipse (xy Mahalanobis^2 > 11.83, chi2 2 dof at 99.73 %).
Every method gets the true start pose (map frame), map-based ones the world's map (furniture
moved: the stale map with the boxes where they stood; the corridor: maps/corridor); "fg-global"
starts fg without a pose (global localization) and is run on the kidnapping only. The scoring is
fgloc.sim.faults.score_run, which tests/test_faults.py runs on a reduced suite in CI.

Furniture moved: the world's six clutter boxes drawn into the map where they stood, the run
simulated after each moved 0.8 m and three new boxes appeared near the route
(fgloc.sim.faults.furniture_moved, seeds as the run). Featureless corridor: the `corridor`
world's `straight` route (room A, 44 m of bare corridor, room B), the window being the 20 m
where both corridor mouths are beyond the lidar's 12 m.

Kidnapping trials (--kidnap-seeds): fg with the known start, kidnapped at 40 s, the robot set
down >= 3 m away (A's own later records, fgloc.sim.faults.kidnap), 30 s kept after: the share
of trials recovered within 15 s. These trials of the office loop all land at about the same
place; --kidnap-varied draws the kidnap and set-down moments per seed instead
(fgloc.sim.faults.kidnap_trial_run: other rooms, earlier or later parts of the run), and
--kidnap-worlds office,apartment,warehouse runs them in several worlds.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from fgloc.sim.faults import score_run as score  # noqa: E402 - the scoring the tests use too


def faulted_runs(base, world: str, route: str = "loop", seed: int = 1, sensors: str | None = None) -> dict:
    """fault label -> (faulted run, the map to hand the methods; None: the world's own map);
    `sensors`: the simulator's sensor profile of the runs simulated here (None: the default car)."""
    from fgloc.sim import faults as F
    from fgloc.sim.profiles import sensor_profile

    config = None if sensors is None else sensor_profile(sensors)
    moved, stale_map = F.furniture_moved(world, route, seed, config=config)
    return {
        "none": (base, None),
        "lidar blackout 5 s @40 s": (F.lidar_blackout(base, 40.0, 5.0), None),
        "IMU dropout 5 s @40 s": (F.imu_dropout(base, 40.0, 5.0), None),
        "slip burst x1.5 3 s @40 s": (F.slip_burst(base, 40.0, 3.0, 1.5), None),
        "30 % beams blocked (whole run)": (F.blocked_beams(base, 0.3), None),
        "scan stamps +0.1 s (whole run)": (F.time_offset(base, "scan", 0.1), None),
        "furniture moved 0.8 m + 3 new boxes (whole run)": (moved, stale_map),
        "featureless corridor (corridor/straight)": (F.corridor_run("straight", seed, config=config), None),
        "kidnap @40 s": (F.kidnap(base, 40.0), None),
    }


FG_SET: dict[str, str] = {}  # "section.key" -> value, from --fg-set (tuning without editing the graph's code)


def fg_config():
    from fgloc.estimators import method_module

    cfg = method_module("fg").load_config(None)
    for key, value in FG_SET.items():
        *path, last = key.split(".")
        obj = cfg.graph
        for part in path:
            obj = getattr(obj, part)
        old = getattr(obj, last)
        object.__setattr__(obj, last, type(old)(float(value)) if isinstance(old, (int, float)) else value)
    return cfg


def run_method(sim, label: str, grid):
    from fgloc import api
    from fgloc.estimators import MethodOptions, method_module
    from fgloc.sim.faults import sensor_log

    name = "fg" if label.startswith("fg") else label
    glob = label.endswith("-global")
    uses_map = method_module(name).MAP != "none"
    start = tuple(float(v) for v in sim.truth["start_pose_map"])
    options = MethodOptions(initial_pose=None if glob else start, global_start=glob, grid=grid if uses_map else None)
    config = fg_config() if name == "fg" and (FG_SET or label == "fg-noimu") else None
    if label == "fg-noimu":  # fg without the IMU (graph.use_imu off): what the gyro buys
        config.graph.use_imu = False
    return api.localize(sensor_log(sim), name, config=config, options=options)


def _f(v, fmt=".3f"):
    if v is None:
        return "-"
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, float) and not np.isfinite(v):
        return "n/a"
    return format(v, fmt) if isinstance(v, float) else str(v)


def kidnap_trial(args: tuple) -> dict:
    world, route, seed, label, fg_set, varied = args
    FG_SET.update(fg_set)
    logging.disable(logging.WARNING)
    from fgloc.sim import simulate_records
    from fgloc.sim.faults import kidnap, kidnap_trial_run
    from fgloc.sim.world import get_world, world_map

    base = simulate_records(world=world, route=route, seed=seed)
    sim = kidnap_trial_run(base, seed) if varied else kidnap(base, 40.0, keep_s=30.0)
    s = score(run_method(sim, label, world_map(get_world(world))), sim)
    s.update(seed=seed, method=label, jump_m=sim.truth["faults"][-1]["jump_m"])
    return s


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--world", default="office")
    ap.add_argument("--route", default="loop")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--methods", default="odom,ekf,mcl,fg", help="odom, ekf, mcl, fg, fg-noimu (fg with graph.use_imu off)")
    ap.add_argument("--sensors", default=None, help="the simulator's sensor profile (default, harsh; fgloc.sim.profiles)")
    ap.add_argument("--faults", default=None, help="comma-separated prefixes of the fault labels to run (default: all)")
    ap.add_argument("--kidnap-seeds", default="0-9")
    ap.add_argument("--kidnap-methods", default="fg")
    ap.add_argument("--kidnap-varied", action="store_true",
                    help="randomised trials (fgloc.sim.faults.kidnap_trial_run): kidnap and set-down moments drawn per seed")
    ap.add_argument("--kidnap-worlds", default=None, help="comma-separated worlds for the kidnapping trials (default --world)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--skip-table", action="store_true")
    ap.add_argument("--bags", type=Path, help="also write each faulted run as DIR/<fault>/bag + groundtruth.tum + map.yaml")
    ap.add_argument("--fg-set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="override an fg config value, e.g. init.rearm_after=10")
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "faults.md")
    a = ap.parse_args(argv)
    FG_SET.update(dict(kv.split("=", 1) for kv in a.fg_set))
    logging.basicConfig(level=logging.WARNING)
    from fgloc.sim import simulate_records
    from fgloc.sim.faults import write_fault
    from fgloc.sim.world import get_world, world_map

    methods = a.methods.split(",")
    grid = world_map(get_world(a.world))
    lines = [f"# Fault suite ({a.world}/{a.route}, seed {a.seed}{', sensors ' + a.sensors if a.sensors else ''})", "",
             *([f"fg config overrides: {', '.join(f'{k}={v}' for k, v in FG_SET.items())}", ""] if FG_SET else []),
             "Generated by `scripts/faults.py`; the measures are defined in its docstring. "
             "Windows are seconds from the run's start; every method starts from the true pose.", ""]
    if not a.skip_table:
        t_start = time.time()
        base = simulate_records(world=a.world, route=a.route, seed=a.seed, sensors=a.sensors)
        runs = faulted_runs(base, a.world, a.route, a.seed, a.sensors)
        if a.faults:
            runs = {k: v for k, v in runs.items() if k == "none" or any(k.startswith(p) for p in a.faults.split(","))}
        clean: dict[str, dict] = {}
        header = ("| fault | method | noticed | recovered | recovery s | max err m (fault to recovery) | "
                  "mean err m | confident wrong poses | ATE m |")
        lines += [header, "|---|---|---|---|---:|---:|---:|---:|---:|"]
        print("\n".join(lines), flush=True)
        for fault, (sim, fault_map) in runs.items():
            labels = methods + (["fg-global"] if fault.startswith("kidnap") and "fg" in methods else [])
            fault_grid = fault_map if fault_map is not None else (
                grid if sim.truth["world"] == a.world else world_map(get_world(sim.truth["world"])))
            if a.bags:  # the bag, its ground truth and the map the methods get: `fgloc localize` reproduces a row
                from fgloc.io.mapfile import write_map

                folder = write_fault(a.bags / fault.split()[0], sim)
                write_map(fault_grid, folder / "map.yaml")
            for label in labels:
                s = score(run_method(sim, label, fault_grid), sim, clean.get(label))
                if fault == "none":
                    clean[label] = s
                row = (f"| {fault} | {label} | {_f(s['noticed'])} | {_f(s['recovered'])} | {_f(s['recovery_s'], '.1f')} "
                       f"| {_f(s['max_err_m'])} | {_f(s['mean_err_m'])} | {s['confident_wrong']} | {_f(s['ate_m'])} |")
                lines.append(row)
                print(row, flush=True)
        lines += ["", f"({time.time() - t_start:.0f} s wall.) odom and ekf are mapless: their covariance only grows, "
                  "so they are 'lost' by the health monitor after a few seconds and cannot recover from anything that "
                  "moves the pose; 'recovered' for them means the error happened to stay under 0.10 m. odom has no covariance, "
                  "so all its poses claim certainty and every pose off by > 0.5 m counts as confident and wrong. "
                  "Methods emit no pose while scans are missing; the health monitor marks the first second after a "
                  "scan gap > 1 s degraded ('no scan for 5.1 s'), which is how a blackout is noticed.", ""]
    if a.kidnap_seeds:
        lo, _, hi = a.kidnap_seeds.partition("-")
        seeds = list(range(int(lo), int(hi or lo) + 1))
        worlds = (a.kidnap_worlds or a.world).split(",")
        jobs = [(w, a.route, s, m, dict(FG_SET), a.kidnap_varied) for w in worlds for m in a.kidnap_methods.split(",") for s in seeds]
        t_start = time.time()
        with ProcessPoolExecutor(max_workers=a.workers) as pool:
            trials = list(pool.map(kidnap_trial, jobs))
        for x, job in zip(trials, jobs):
            x["world"] = job[0]
        how = ("kidnap and set-down moments drawn per seed (kidnap_trial_run), >= 3 m" if a.kidnap_varied
               else "kidnapped at 40 s, >= 3 m")
        lines += [f"## Kidnapping trials ({', '.join(worlds)} / {a.route}, {how}, 30 s kept; seeds {a.kidnap_seeds})", "",
                  "| world | method | trials | recovered within 15 s % | median recovery s | max recovery s | noticed % | "
                  "confident wrong poses (sum) | trials with any |", "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
        for w, m in [(w, m) for w in worlds + (["all"] if len(worlds) > 1 else []) for m in a.kidnap_methods.split(",")]:
            tr = [x for x in trials if x["method"] == m and w in ("all", x["world"])]
            rec = [x["recovery_s"] for x in tr if x["recovery_s"] is not None]
            ok15 = np.mean([x["recovery_s"] is not None and x["recovery_s"] <= 15 for x in tr])
            lines.append(f"| {w} | {m} | {len(tr)} | {100 * ok15:.1f} | {_f(float(np.median(rec)) if rec else None, '.1f')} "
                         f"| {_f(float(max(rec)) if rec else None, '.1f')} | {100 * np.mean([x['noticed'] for x in tr]):.0f} "
                         f"| {sum(x['confident_wrong'] for x in tr)} | {sum(x['confident_wrong'] > 0 for x in tr)} |")
        failed = [x for x in trials if x["recovery_s"] is None or x["recovery_s"] > 15]
        if failed:
            lines += ["", "Not recovered within 15 s: " + ", ".join(
                f"{x['method']} {x['world']} seed {x['seed']} (jump {x['jump_m']:.1f} m, max err {x['max_err_m']:.2f} m)" for x in failed)]
        wrong = [x for x in trials if x["confident_wrong"] > 0]
        if wrong:
            lines += ["", "Confident wrong poses: " + ", ".join(
                f"{x['method']} {x['world']} seed {x['seed']} ({x['confident_wrong']})" for x in wrong)]
        lines += ["", f"({time.time() - t_start:.0f} s wall, {a.workers} workers.)", ""]
        print("\n".join(lines[-(len(a.kidnap_methods.split(",")) * (len(worlds) + 1) + 10):]), flush=True)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text("\n".join(lines) + "\n")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
