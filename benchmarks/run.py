"""Benchmarks: every method on the bundled scenarios (every localization route of every world),
accuracy and latency side by side with ratios to the baselines, measured in one process.
Prints markdown tables and writes them to benchmarks/results.md (linked from the README).

    .venv/bin/python benchmarks/run.py [--quick] [--seeds 1000-1004] [--methods odom,ekf,mcl,fg-online,fg-batch]
        [--sensors harsh|default|ideal]

`--sensors` is the simulator's sensor profile (docs/simulator.md): `harsh` by default (a
sweeping lidar, quantised encoders, slip bursts, stamp lag and jitter, unmapped clutter: issue
17), `default` for the paper's car as the tables before 2026-12-17 were made.

`--methods` also takes mcl-gates0.1: the MCL with configs/nav2_amcl_gates_0.1.yaml (nav2's
defaults, filter updates after 0.1 m / 0.1 rad instead of 0.25 m / 0.2 rad).

Seeds 1000-1099 are the reserved benchmark seeds: nothing is tuned on them. Every method gets
the start pose from the simulator's truth.json (`start_pose_map`), as `make demo` does, and is
scored in the map frame against the ground truth. Per method: ATE RMSE, strict (0.05 m, 2 deg)
and paper-style (0.10 m, 5 deg) success of position and heading together, median and p99 time
per update (one scan cycle, TIMING.json's `median_update_ms` / `p99_update_ms`), for MCL also
per filter update (its own figure in TIMING.json's `method` entry), and the real-time factor.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
ROUTES = ("straight", "curve", "loop")  # the localization routes (calib-* and static are for calibration)
METHODS = "odom,ekf,mcl,fg-online,fg-batch"
# labels beyond `method[-mode]`: a method with a parameter file of the repository
CONFIGURED = {"mcl-gates0.1": ("mcl", None, REPO / "configs" / "nav2_amcl_gates_0.1.yaml")}


def seeds_of(text: str) -> list[int]:
    a, _, b = text.partition("-")
    seeds = list(range(int(a), int(b or a) + 1))
    if any(not 1000 <= s <= 1099 for s in seeds):
        raise SystemExit(f"benchmark seeds are 1000-1099, got {text}")
    return seeds


def run_scenario(world: str, route: str, seed: int, methods: list[str], tmp: Path, sensors: str = "harsh") -> list[dict]:
    """One simulated run, every method on it: a row of measurements per method."""
    from fgloc import api
    from fgloc.estimators import MethodOptions, method_module
    from fgloc.eval import evaluate_trajectory
    from fgloc.io.mapfile import read_map
    from fgloc.sim import simulate

    sim = simulate(tmp / f"{world}-{route}-{seed}", world=world, route=route, seed=seed, sensors=sensors)
    grid = read_map(sim.map_yaml)
    start = tuple(float(v) for v in sim.truth["start_pose_map"])
    rows = []
    modules = {label: CONFIGURED[label] if label in CONFIGURED else (*api.parse_method_label(label), None) for label in methods}
    require = sorted({k for name, _, _ in modules.values() for k in method_module(name).REQUIRES})
    sensor_log = api.load_sensor_log(sim.bag, require=require)
    for label, (name, mode, config) in modules.items():
        uses_map = method_module(name).MAP != "none"
        options = MethodOptions(initial_pose=start, grid=grid if uses_map else None,
                                map_path=sim.map_yaml if uses_map else None, mode=mode)
        cfg = api.load_method_config(name, config) if config is not None else None
        result = api.localize(sensor_log, name, config=cfg, options=options)
        ev = evaluate_trajectory(sim.groundtruth, result.trajectory)
        timing = api.timing_document(result.run)
        own = timing.get("method", {})
        rows.append({
            "world": world, "route": route, "seed": seed, "method": label,
            "ate_m": ev.ate.rmse,
            "strict": ev.success["strict"].both, "paper": ev.success["paper"].both,
            "median_ms": timing["median_update_ms"], "p99_ms": timing["p99_update_ms"],
            "filter_median_ms": own.get("median_filter_update_ms"), "filter_p99_ms": own.get("p99_filter_update_ms"),
            "rtf": timing["realtime_factor"], "wall_s": timing["wall_s"],
        })
    return rows


def _f(value, fmt: str) -> str:
    return "n/a" if value is None or (isinstance(value, float) and not np.isfinite(value)) else format(value, fmt)


def _aggregate(rows: list[dict]) -> dict:
    """Mean ATE / success / RTF over runs; median of the per-run medians, max of the p99s."""
    pick = lambda key: [r[key] for r in rows if r[key] is not None]  # noqa: E731
    return {
        "runs": len(rows),
        "ate_m": float(np.mean(pick("ate_m"))),
        "strict": float(np.mean(pick("strict"))), "paper": float(np.mean(pick("paper"))),
        "median_ms": float(np.median(pick("median_ms"))), "p99_ms": float(np.max(pick("p99_ms"))),
        "filter_median_ms": float(np.median(pick("filter_median_ms"))) if pick("filter_median_ms") else None,
        "filter_p99_ms": float(np.max(pick("filter_p99_ms"))) if pick("filter_p99_ms") else None,
        "rtf": float(np.mean(pick("rtf"))),
    }


def tables(rows: list[dict], methods: list[str]) -> str:
    out = []
    header = ("| method | runs | ATE RMSE m | strict success % | paper success % | median ms / update | p99 ms / update "
              "| MCL filter update median / p99 ms | real-time factor |")
    rule = "|---|---:|---:|---:|---:|---:|---:|---:|---:|"
    overall = {m: _aggregate([r for r in rows if r["method"] == m]) for m in methods}

    def line(name: str, a: dict) -> str:
        filt = f"{_f(a['filter_median_ms'], '.2f')} / {_f(a['filter_p99_ms'], '.2f')}" if a["filter_median_ms"] is not None else ""
        return (f"| {name} | {a['runs']} | {a['ate_m']:.4f} | {100 * a['strict']:.1f} | {100 * a['paper']:.1f} "
                f"| {a['median_ms']:.3f} | {a['p99_ms']:.3f} | {filt} | {a['rtf']:.1f} |")

    out += ["### All scenarios", "", header, rule] + [line(m, overall[m]) for m in methods] + [""]
    if any(m.endswith("-batch") for m in methods):
        out += ["Batch methods solve once at the end of the run: their time per update covers only building the "
                "graph (and the scan matching); the solve is in the whole-run time, hence in the real-time factor.", ""]
    fg = [m for m in methods if m.startswith("fg")]
    baselines = [m for m in ("mcl", "mcl-gates0.1", "ekf") if m in methods]
    if fg and baselines:
        out += ["### The factor graph against the baselines (all scenarios)", "",
                "ATE ratio: the baseline's ATE RMSE / fg's (> 1: fg is more accurate), from the means over all runs and "
                "as the geometric mean of the run-by-run ratios. Latency ratio: fg's median time per update / the "
                "baseline's (> 1: fg is slower); per scan cycle, and against MCL's own per-filter-update median (MCL "
                "updates its filter only after the robot moved update_min_d / update_min_a, so most of its scan cycles "
                "only propagate odometry).", "",
                "| fg | vs | ATE ratio (means) | ATE ratio (geometric mean of runs) | latency ratio per scan cycle | "
                "latency ratio vs MCL filter update | strict success fg / baseline % |", "|---|---|---:|---:|---:|---:|---:|"]
        for f in fg:
            for b in baselines:
                pairs = [(rf["ate_m"], rb["ate_m"]) for rf in rows if rf["method"] == f
                         for rb in rows if rb["method"] == b and (rb["world"], rb["route"], rb["seed"]) == (rf["world"], rf["route"], rf["seed"])]
                geo = float(np.exp(np.mean([np.log(bb / ff) for ff, bb in pairs if ff > 0 and bb > 0]))) if pairs else float("nan")
                of, ob = overall[f], overall[b]
                per_filter = _f(of["median_ms"] / ob["filter_median_ms"], ".2f") if ob["filter_median_ms"] else ""
                out.append(f"| {f} | {b} | {ob['ate_m'] / of['ate_m']:.1f} | {geo:.1f} | {of['median_ms'] / ob['median_ms']:.2f} "
                           f"| {per_filter} | {100 * of['strict']:.1f} / {100 * ob['strict']:.1f} |")
        out.append("")
    out += ["### Per scenario (mean over seeds)", "",
            "| world / route | method | runs | ATE RMSE m | strict % | paper % | median ms | p99 ms | real-time factor |",
            "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    scenarios = sorted({(r["world"], r["route"]) for r in rows}, key=lambda s: (s[0], ROUTES.index(s[1])))
    for world, route in scenarios:
        for m in methods:
            sel = [r for r in rows if r["method"] == m and (r["world"], r["route"]) == (world, route)]
            if sel:
                a = _aggregate(sel)
                out.append(f"| {world}/{route} | {m} | {a['runs']} | {a['ate_m']:.4f} | {100 * a['strict']:.1f} "
                           f"| {100 * a['paper']:.1f} | {a['median_ms']:.3f} | {a['p99_ms']:.3f} | {a['rtf']:.1f} |")
    return "\n".join(out) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="one seed (1000) per scenario")
    parser.add_argument("--seeds", default=None, help="a seed range in 1000-1099 (default 1000-1004; --quick: 1000)")
    parser.add_argument("--worlds", default=None, help="comma-separated (default: every bundled world)")
    parser.add_argument("--routes", default=",".join(ROUTES))
    parser.add_argument("--methods", default=METHODS)
    parser.add_argument("--sensors", default="harsh", choices=("harsh", "default", "ideal"), help="the simulator's sensor profile")
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results.md")
    parser.add_argument("--json", type=Path, default=None, help="also write every run's measurements here")
    args = parser.parse_args()

    from fgloc.eval.results import versions
    from fgloc.sim.world import WORLD_NAMES

    seeds = seeds_of(args.seeds or ("1000" if args.quick else "1000-1004"))
    worlds = args.worlds.split(",") if args.worlds else list(WORLD_NAMES)
    routes = args.routes.split(",")
    methods = args.methods.split(",")
    rows: list[dict] = []
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for world in worlds:
            for route in routes:
                for seed in seeds:
                    for r in run_scenario(world, route, seed, methods, Path(tmp), args.sensors):
                        rows.append(r)
                        print(f"{world}/{route} seed {seed} {r['method']:10s} ATE {r['ate_m']:.4f} m  strict {100 * r['strict']:5.1f} %  "
                              f"paper {100 * r['paper']:5.1f} %  median {r['median_ms']:.3f} ms  p99 {r['p99_ms']:.3f} ms  "
                              f"RTF {_f(r['rtf'], '.1f')}", flush=True)
    if args.json is not None:
        import json

        args.json.write_text(json.dumps(rows, indent=1) + "\n")
    text = tables(rows, methods)
    env = versions()
    command = ("benchmarks/run.py" + (" --quick" if args.quick else "") + (f" --seeds {args.seeds}" if args.seeds else "")
               + (f" --methods {args.methods}" if args.methods != METHODS else "") + (f" --worlds {args.worlds}" if args.worlds else "")
               + (f" --routes {args.routes}" if args.routes != ",".join(ROUTES) else "") + f" --sensors {args.sensors}")
    head = (f"Measured {time.strftime('%Y-%m-%d')} by `{command}` in {time.perf_counter() - t0:.0f} s: worlds "
            f"{', '.join(worlds)}; routes {', '.join(routes)}; seeds {seeds[0]}-{seeds[-1]}; sensor profile {args.sensors}; start pose from truth.json; "
            f"fgloc {env['fgloc']}, gtsam {env['gtsam']}, numpy {env['numpy']}, Python {env['python']}. "
            "Times are in-process on a shared 2-core machine.\n\n")
    print(text)
    args.out.write_text(head + text)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
