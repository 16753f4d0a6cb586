"""NEES per direction of fg's odometry steps and scan matches on the harsh simulator (issue 17 diagnostic;
docs/odometry.md). Wraps the tracker to record each step's odometry, match and estimate, then compares
them with the truth (along / across the true heading, yaw). Never run it on the reserved seeds 500-505.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/nees.py - office/straight/510 warehouse/loop/511   (- : default config; else a YAML)
"""
import sys, json, math
import numpy as np

from fgloc import api
from fgloc.estimators import MethodOptions
from fgloc.method_config import load_method_config
from fgloc.eval import evaluate_trajectory
from fgloc.sim import get_world, simulate_records, world_map
from fgloc.sim.faults import sensor_log
from fgloc.types import interpolate_poses
from fgloc.estimators.graph import tracker as T
from fgloc.estimators.graph.factors import odom_sigmas, pose2_from_matrix

LOG = []
orig_step = T.Tracker.step
def step(self, pts, odom_T, stamp_ns, *, confirmed):
    rec = {"stamp": stamp_ns, "odom": odom_T.copy()}
    orig_match = self.matcher.match
    out = orig_step(self, pts, odom_T, stamp_ns, confirmed=confirmed)
    rec.update(reason=out.reason, mpose=out.match_pose, est=out.pose, estcov=out.covariance)
    LOG.append(rec)
    return out
T.Tracker.step = step
orig_mm = T.Tracker._match
def _match(self, pts, g, pred_cov):
    r = orig_mm(self, pts, g, pred_cov)
    LOG_M.append(r)
    return r
LOG_M = []
T.Tracker._match = _match

def run(world, route, seed, cfgpath=None):
    LOG.clear(); LOG_M.clear()
    w = get_world(world); grid = world_map(w)
    sim = simulate_records(world=w, route=route, seed=seed, sensors="harsh")
    start = tuple(float(v) for v in sim.truth["start_pose_map"])
    log = sensor_log(sim, f"{world}/{route}/{seed}")
    config = load_method_config("fg", cfgpath)
    options = MethodOptions(initial_pose=start, grid=grid, mode="online", deskew=True)
    result = api.localize(log, "fg", config=config, options=options)
    ev = evaluate_trajectory(sim.groundtruth, result.trajectory)
    gt = sim.groundtruth
    stamps = np.array([r["stamp"] for r in LOG])
    lag = 0.010e9
    G = interpolate_poses(gt.stamps_ns, gt.poses, (stamps - lag).astype(np.int64))
    G0 = interpolate_poses(gt.stamps_ns, gt.poses, stamps.astype(np.int64))
    cfgo = config.graph.odom if hasattr(config, "graph") else None
    return sim, ev, stamps, G, G0, config

def planar(M):
    return np.array([M[0, 3], M[1, 3], math.atan2(M[1, 0], M[0, 0])])

def analyse(world, route, seed, cfgpath=None):
    sim, ev, stamps, G, G0, config = run(world, route, seed, cfgpath)
    noise = config.graph.odom
    # odometry steps: error in the body frame
    oe, osig = [], []
    for k in range(1, len(LOG)):
        d_od = np.linalg.inv(LOG[k-1]["odom"]) @ LOG[k]["odom"]
        d_gt = np.linalg.inv(G[k-1]) @ G[k]
        e = planar(np.linalg.inv(d_gt) @ d_od)
        oe.append(e); osig.append(odom_sigmas(planar(d_od), noise))
    oe, osig = np.array(oe), np.array(osig)
    # windowed (20 steps = 2 s lag)
    W = 20; we, ws = [], []
    for k in range(0, len(LOG) - W, W):
        d_od = np.linalg.inv(LOG[k]["odom"]) @ LOG[k+W]["odom"]
        d_gt = np.linalg.inv(G[k]) @ G[k+W]
        e = planar(np.linalg.inv(d_gt) @ d_od)
        we.append(e); ws.append(np.sqrt((osig[k:k+W]**2).sum(0)))
    we, ws = np.array(we), np.array(ws)
    # matches
    me, mv = [], []
    for rec, mres in zip(LOG, LOG_M):
        pass
    rows = []
    for k, (rec, mres) in enumerate(zip(LOG, LOG_M)):
        res, reason, why, chi2, pose, cov, local = mres
        if reason != "ok":
            continue
        g = planar(G[k]); h = g[2]
        R = np.array([[math.cos(h), math.sin(h)], [-math.sin(h), math.cos(h)]])
        e = R @ (np.asarray(pose[:2]) - g[:2])
        C = R @ cov[:2, :2] @ R.T
        eyaw = (pose[2] - g[2] + math.pi) % (2*math.pi) - math.pi
        rows.append([e[0], e[1], eyaw, C[0, 0], C[1, 1], cov[2, 2]])
    M = np.array(rows)
    # estimate error along/cross
    ee = []
    for k, rec in enumerate(LOG):
        g = planar(G0[k]); h = g[2]
        R = np.array([[math.cos(h), math.sin(h)], [-math.sin(h), math.cos(h)]])
        e = R @ (rec["est"][:2] - g[:2]); c = rec["estcov"]  # body frame ~ heading frame
        g1 = planar(G[k]); e1 = R @ (rec["est"][:2] - g1[:2])
        ee.append([e[0], e[1], c[0, 0], c[1, 1], e1[0], e1[1]])
    ee = np.array(ee)
    out = {
        "run": f"{world}/{route}/{seed}", "ate": ev.ate.rmse, "strict": ev.success["strict"].both,
        "odom_step_nees_xyyaw": (oe**2 / osig**2).mean(0).round(3).tolist(),
        "odom_step_err_std": oe.std(0).round(5).tolist(), "odom_step_sig_rms": np.sqrt((osig**2).mean(0)).round(5).tolist(),
        "odom_win2s_nees": (we**2 / ws**2).mean(0).round(3).tolist(),
        "odom_win2s_err_rms": np.sqrt((we**2).mean(0)).round(4).tolist(), "odom_win2s_sig_rms": np.sqrt((ws**2).mean(0)).round(4).tolist(),
        "match_n": len(M), "match_nees_along_cross_yaw": (M[:, :3]**2 / M[:, 3:]).mean(0).round(3).tolist(),
        "match_err_rms": np.sqrt((M[:, :3]**2).mean(0)).round(4).tolist(), "match_err_mean": M[:, :3].mean(0).round(4).tolist(),
        "match_sig_rms": np.sqrt(M[:, 3:].mean(0)).round(4).tolist(),
        "est_err_std_along_cross": ee[:, :2].std(0).round(4).tolist(), "est_err_mean": ee[:, :2].mean(0).round(4).tolist(),
        "est_nees_along_cross": (ee[:, :2]**2 / ee[:, 2:4]).mean(0).round(2).tolist(),
        "est_err_vs_lagged_truth_std": ee[:, 4:].std(0).round(4).tolist(), "est_lagged_mean": ee[:, 4:].mean(0).round(4).tolist(),
        "reasons": {r: sum(1 for x in LOG if x["reason"] == r) for r in set(x["reason"] for x in LOG)},
    }
    print(json.dumps(out), flush=True)
    return out

if __name__ == "__main__":
    cfg = None if sys.argv[1] == "-" else sys.argv[1]
    for spec in sys.argv[2:]:
        w, r, s = spec.split("/")
        analyse(w, r, int(s), cfg)
