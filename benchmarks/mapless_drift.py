"""Where mapless fg's final error on a harsh simulated loop comes from: its position error
split into the along-track part (distance: wheel radius / scale) and the cross-track part
(heading: gyro bias, odometry yaw), the heading error and the graph's gyro z bias error over
time, and the stands and stops of the run.

Per step between output poses the estimated displacement minus the true one is split along
and across the true direction of travel; the along parts summed as vectors (each along its
step's direction) and the cross parts likewise add up to the final position error (start
aligned as `fgloc evaluate --align-start`). `sum along` is the scalar sum: the path-length
error.

    .venv/bin/python benchmarks/mapless_drift.py WORLD SEED [--every 5] [--set graph.key=value ...]
"""

from __future__ import annotations

import argparse

import numpy as np

from fgloc.api import localize
from fgloc.estimators import method_module
from fgloc.estimators.graph import mapless as M
from fgloc.eval import evaluate_trajectory
from fgloc.sim import simulate_records
from fgloc.types import SensorLog, interpolate_poses


def _set(cfg, assignment: str) -> None:
    key, _, val = assignment.partition("=")
    *path, last = key.removeprefix("graph.").split(".")
    obj = cfg.graph
    for p in path:
        obj = getattr(obj, p)
    old = getattr(obj, last)
    new = val if isinstance(old, str) else (val in ("1", "true") if isinstance(old, bool) else float(val))
    object.__setattr__(obj, last, type(old)(new) if isinstance(old, (int, float)) and not isinstance(old, bool) else new)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("world")
    ap.add_argument("seed", type=int)
    ap.add_argument("--every", type=float, default=5.0, help="s between the rows over time (0: none)")
    ap.add_argument("--set", action="append", default=[], help="graph config override, e.g. standstill_settle_s=0")
    args = ap.parse_args()
    sim = simulate_records(world=args.world, route="loop", seed=args.seed, sensors="harsh")
    log = SensorLog(f"sim:{args.world}:{args.seed}", odom=sim.odom, imu=sim.imu, scans=sim.scans, extrinsics=sim.extrinsics)
    cfg = method_module("fg").load_config(None)
    for a in args.set:
        _set(cfg, a)
    trace: list[tuple[int, float]] = []
    orig = M.MaplessGraph._process_pose3

    def traced(self, k, stamp, odom_T, graph, values):
        out = orig(self, k, stamp, odom_T, graph, values)
        trace.append((stamp, float(self._Rz @ self._bias.gyroscope())))
        return out

    M.MaplessGraph._process_pose3 = traced
    try:
        res = localize(log, "fg", config=cfg)
    finally:
        M.MaplessGraph._process_pose3 = orig
    tr, gt = res.trajectory, sim.groundtruth
    ev = evaluate_trajectory(gt, tr, align_start=True)
    dist = sim.truth["path_length_m"]
    t = tr.stamps_ns
    G = interpolate_poses(gt.stamps_ns, gt.poses, t)
    E = np.einsum("ij,njk->nik", G[0] @ np.linalg.inv(tr.poses[0]), tr.poses)
    yaw = lambda P: np.unwrap(np.arctan2(P[:, 1, 0], P[:, 0, 0]))  # noqa: E731
    herr = yaw(E) - yaw(G)
    dG, dE = np.diff(G[:, :2, 3], axis=0), np.diff(E[:, :2, 3], axis=0)
    ln = np.linalg.norm(dG, axis=1)
    u = dG / np.maximum(ln, 1e-12)[:, None]
    n = np.c_[-u[:, 1], u[:, 0]]
    along, cross = np.sum((dE - dG) * u, axis=1), np.sum((dE - dG) * n, axis=1)
    e_al, e_cr = (along[:, None] * u).sum(0), (cross[:, None] * n).sum(0)
    bs = sim.truth["gyro"]["bias_samples"]
    bt, bz = np.array(bs["stamp_ns"], float), np.array(bs["rad_s"])[:, 2]
    tb = np.array([s for s, _ in trace], float)
    berr = np.array([b for _, b in trace]) - np.interp(tb, bt, bz)
    st = sim.truth["standstill"]
    print(f"{args.world} {args.seed} {' '.join(args.set) or 'default'}: final {100 * ev.position_error_m[-1] / dist:.2f} % of "
          f"{dist:.1f} m, ATE {ev.ate.rmse:.3f} m; along-track part {np.linalg.norm(e_al):.3f} m (sum along {100 * along.sum() / dist:+.2f} %), "
          f"cross-track part {np.linalg.norm(e_cr):.3f} m; heading error final {np.degrees(herr[-1]):+.2f} deg, max "
          f"{np.degrees(np.abs(herr).max()):.2f} deg; graph bias error RMS {1e3 * np.sqrt(np.mean(berr[len(berr) // 50:] ** 2)):.3f}e-3 rad/s")
    print(f"  stands: start {st['start_s']:.1f} s, end {st['end_s']:.1f} s, stops (t, s) "
          f"{[(round(x['t_s'], 1), round(x['duration_s'], 1)) for x in st['stops']] or 'none'}")
    if args.every > 0:
        t0, cum = sim.truth["start_stamp_ns"], np.r_[0.0, np.cumsum(ln)]
        for ts in np.arange(0.0, (t[-1] - t0) * 1e-9, args.every):
            i = min(int(np.searchsorted(t, t0 + ts * 1e9)), len(t) - 1)
            j = min(int(np.searchsorted(tb, t0 + ts * 1e9)), len(tb) - 1)
            print(f"  t {ts:6.1f} s  d {cum[i]:6.1f} m  heading error {np.degrees(herr[i]):+6.2f} deg  bias error {1e3 * berr[j]:+.3f}e-3 rad/s")


if __name__ == "__main__":
    main()
