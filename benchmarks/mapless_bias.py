"""Where mapless fg's heading drift on the harsh profile comes from: how well the data can tell
the gyro z bias (yaw per second) from the odometry's yaw per metre, and how much final error a
given bias error costs. Per simulated loop (harsh sensors, mapless fg with its default config):

- `still`: the gyro z mean while the robot stands still before it first moves (the only
  direct bias observation in these loops: wheels at zero, the gyro reads the bias alone), its
  error against the simulator's bias and its sigma (the gyro's per-sample scatter / sqrt(n));
- `ls`: the least-squares fit of raw gyro yaw = s * odometry yaw + k * distance + b * dt over
  every keyframe of the run (non-causal: more than any online estimator has), b's error;
- `graph`: the RMS over the run of the graph's own gyro z bias estimate against the truth;
- `fg %`: the final error of the default run, and of runs with the graph's bias held at the
  truth + delta (a tight prior on every bias state: `--deltas`), i.e. what a bias error costs.

    .venv/bin/python benchmarks/mapless_bias.py [--seeds 1000-1001] [--worlds office,warehouse,apartment]
        [--deltas 0,5e-4] [--standstill 1.0]
"""

from __future__ import annotations

import argparse

import gtsam
import numpy as np

from fgloc.api import localize
from fgloc.estimators.graph import mapless as M
from fgloc.estimators.graph.keys import B
from fgloc.eval import evaluate_trajectory
from fgloc.sim import simulate_records
from fgloc.sim.config import SimConfig
from fgloc.types import SensorLog

_TRACE: list = []
_HOLD: dict = {}
_calibrate, _process_pose3 = M.MaplessGraph._calibrate, M.MaplessGraph._process_pose3


def _traced_calibrate(self, yaw, dist, dt):
    y = self._gyro_yaw
    out = _calibrate(self, yaw, dist, dt)
    _TRACE.append((self._last_stamp, yaw, dist, dt, y, float(self._Rz @ self._bias.gyroscope())))
    return out


def _held_process_pose3(self, k, stamp, odom_T, graph, values):
    """The bias state before this keyframe held at truth + delta (z axis; the others free)."""
    if _HOLD and self._imu_k0 is not None and k > self._imu_k0 + 1:
        g = np.array(self._bias.gyroscope())
        g[2] = float(np.interp(stamp, _HOLD["t"], _HOLD["b"])) + _HOLD["delta"]
        noise = gtsam.noiseModel.Diagonal.Sigmas(np.r_[np.full(5, 1e3), 1e-5])
        prior = gtsam.imuBias.ConstantBias(np.array(self._bias.accelerometer()), g)
        graph.append(("bz", gtsam.PriorFactorConstantBias(B(k - 1), prior, noise)))
    return _process_pose3(self, k, stamp, odom_T, graph, values)


M.MaplessGraph._calibrate = _traced_calibrate
M.MaplessGraph._process_pose3 = _held_process_pose3


def _final_pct(sim, log) -> float:
    ev = evaluate_trajectory(sim.groundtruth, localize(log, "fg").trajectory, align_start=True)
    return 100.0 * ev.position_error_m[-1] / sim.truth["path_length_m"]


def one(world: str, seed: int, deltas: list[float], standstill: float | None) -> str:
    cfg = None if standstill is None else SimConfig.model_validate(  # fixed, no stops (as benchmarks/mapless.py)
        {"controller": {"standstill_s": standstill, "standstill_max_s": 0.0, "stops_per_m": 0.0}})
    sim = simulate_records(world=world, route="loop", seed=seed, sensors="harsh", config=cfg)
    log = SensorLog(f"sim:{world}:{seed}", odom=sim.odom, imu=sim.imu, scans=sim.scans, extrinsics=sim.extrinsics)
    bs = sim.truth["gyro"]["bias_samples"]
    bt, bz = np.array(bs["stamp_ns"], float), np.array(bs["rad_s"])[:, 2]
    # the standstill before the first wheel motion
    t_move = next(o.stamp_ns for o in sim.odom if abs(o.linear_velocity[0]) > 0 or abs(o.angular_velocity[2]) > 0)
    g = np.array([m.angular_velocity[2] for m in sim.imu if m.stamp_ns < t_move - 50_000_000])
    still = (g.mean() - bz[0], g.std() / np.sqrt(len(g)))
    period = float(np.median(np.diff([m.stamp_ns for m in sim.imu]))) * 1e-9
    _TRACE.clear()
    _HOLD.clear()
    default = _final_pct(sim, log)
    r = np.array(_TRACE)
    A, y = r[:, 1:4], r[:, 4]
    moving = A[:, 1] > 0
    w = np.where(moving, 1.0 / np.median(np.abs(y - A @ np.linalg.lstsq(A, y, rcond=None)[0]) / 0.6745) ** 2,
                 1.0 / (g.std() ** 2 * period * np.maximum(A[:, 2], period)))  # standstill: the gyro's noise alone
    th = np.linalg.lstsq(A * np.sqrt(w)[:, None], y * np.sqrt(w), rcond=None)[0]
    b_t = np.interp(r[:, 0], bt, bz)
    ls_err = th[2] - float(np.mean(b_t))
    graph_rms = float(np.sqrt(np.mean((r[:, 5] - b_t)[r[:, 0] > r[0, 0] + 2e9] ** 2)))
    held = []
    for d in deltas:
        _HOLD.update(t=bt, b=bz, delta=d)
        held.append(f"{_final_pct(sim, log):.2f}")
    _HOLD.clear()
    return (f"| {world} | {seed} | {sim.truth['duration_s']:.0f} | {1e3 * still[0]:+.2f} ({1e3 * still[1]:.2f}) | {1e3 * ls_err:+.2f} | "
            f"{1e3 * graph_rms:.2f} | {default:.2f} | " + " | ".join(held) + " |")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", default="1000-1001")
    ap.add_argument("--worlds", default="office,warehouse,apartment")
    ap.add_argument("--deltas", default="0,5e-4", help="bias errors (rad/s) the graph is held at, comma-separated")
    ap.add_argument("--standstill", type=float, default=None, help="the simulated standstill before and after the loop, s (default 1)")
    args = ap.parse_args()
    a, _, b = args.seeds.partition("-")
    deltas = [float(v) for v in args.deltas.split(",") if v]
    print("| world | seed | s | still: bias error 1e-3 rad/s (sigma) | ls: b error 1e-3 | graph bias RMS 1e-3 | fg % | "
          + " | ".join(f"fg %, bias truth {d:+g}" for d in deltas) + " |\n|---|---:|---:|---:|---:|---:|---:|" + "---:|" * len(deltas))
    for world in args.worlds.split(","):
        for seed in range(int(a), int(b or a) + 1):
            print(one(world, seed, deltas, args.standstill), flush=True)


if __name__ == "__main__":
    main()
