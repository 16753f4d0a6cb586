"""The along-track question of issue 17, answered by geometry: how well can any estimator fix the
position along the track and across it from the harsh profile's scans, against the world the
robot really drives in?

    .venv/bin/python benchmarks/track_bound.py [--worlds office,...] [--routes straight,curve,loop]
        [--seeds 501-502] [--every 2] [--rows ROWS.jsonl] [--out benchmarks/track_bound.md]

Per scan, the Fisher information of the lidar ranges about the base pose (x, y, yaw) at the true
pose, against the mapped surfaces of the true world (the walls and mapped furniture; a beam whose
first hit is unmapped clutter or nothing carries no information about the pose in the map):
range r_i = n.(a - p) / (n.u) for a ray from the laser position p in direction u hitting a
surface of normal n through a, so dr/dp = -n / (n.u), dr/dyaw = dr/dp . dp/dyaw - r (n.u_perp)
/ (n.u) (the laser sits off base_link); each range has the sim's noise std const + rel x r, and a
share `dropout` of the beams is lost: I = (1 - dropout) sum J J^T / sigma^2 (3 x 3). Its inverse
is the Cramer-Rao bound of one scan (the sweep is taken as perfectly deskewed, the map as exact:
both only add error). The position block, rotated into the true heading, gives the along- and
cross-track standard deviation of the best unbiased scan-alone estimate.

A scan alone is not what fg does: it chains the scans with odometry. The second bound is the
posterior Cramer-Rao bound of a filter that takes every scan with the information above and
predicts between them with fg's own odometry noise model (graph.odom OdomNoise, the true
increments): the along / cross std an estimator whose models were all exact would reach online.
Measured fg and MCL along / cross stds (from harsh.py's rows of the same runs) beside it tell
whether fg is at the geometry's limit (ratio equal to the bound's) or loses along the track.

The bound is computed from geometry and the sim's noise model only: nothing in it is fitted, so
it may be computed on the reserved seeds (it tunes nothing).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

from harsh import ROUTES, WORLDS  # noqa: E402


def ray_hits(origin: np.ndarray, angles: np.ndarray, segments: np.ndarray, circles: np.ndarray):
    """(range, index of the segment hit or -1 for a circle / nothing) of each ray from `origin`
    at world bearings `angles` against segments (S x 4) and circles (C x 3): the first hit."""
    from fgloc.sim.sensors import cast_rays

    d = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    p = segments[:, :2] - origin
    e = segments[:, 2:] - segments[:, :2]
    denom = d[:, :1] * e[None, :, 1] - d[:, 1:] * e[None, :, 0]
    pe = p[:, 0] * e[:, 1] - p[:, 1] * e[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = pe[None, :] / denom
        u = (p[None, :, 0] * d[:, 1:] - p[None, :, 1] * d[:, :1]) / denom
    t = np.where((t > 1e-9) & (u >= 0.0) & (u <= 1.0) & (denom != 0.0), t, np.inf)
    idx = np.argmin(t, axis=1)
    r_seg = t[np.arange(len(angles)), idx]
    r_circ = cast_rays(origin, angles, np.zeros((0, 4)), circles) if len(circles) else np.full(len(angles), np.inf)
    idx = np.where(np.isfinite(r_seg) & (r_seg <= r_circ), idx, -1)
    return np.minimum(r_seg, r_circ), idx


def scan_information(pose: np.ndarray, mount: tuple[float, float, float], beam_angles: np.ndarray, segments: np.ndarray,
                     mapped: np.ndarray, circles: np.ndarray, lidar) -> np.ndarray:
    """Fisher information (3 x 3, about base_link's x, y, yaw in the world) of one scan at `pose`
    (module docstring). `mapped`: True for the segments the map holds."""
    x, y, th = pose
    lx, ly, lyaw = mount
    c, s = np.cos(th), np.sin(th)
    p = np.array([x + c * lx - s * ly, y + s * lx + c * ly])
    dp_dth = np.array([-s * lx - c * ly, c * lx - s * ly])
    ang = th + lyaw + beam_angles
    r, idx = ray_hits(p, ang, segments, circles)
    ok = (idx >= 0) & np.isfinite(r) & (r >= lidar.range_min_m) & (r <= lidar.range_max_m)
    ok[ok] = mapped[idx[ok]]
    r, idx, ang = r[ok], idx[ok], ang[ok]
    seg = segments[idx]
    e = seg[:, 2:] - seg[:, :2]
    n = np.stack([-e[:, 1], e[:, 0]], axis=1) / np.linalg.norm(e, axis=1)[:, None]
    u = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    uperp = np.stack([-np.sin(ang), np.cos(ang)], axis=1)
    nu = np.sum(n * u, axis=1)
    keep = np.abs(nu) > 0.05  # beams grazing a surface at < 3 deg: the range model is not smooth there
    n, u, uperp, nu, r = n[keep], u[keep], uperp[keep], nu[keep], r[keep]
    J = np.empty((len(r), 3))
    J[:, :2] = -n / nu[:, None]
    J[:, 2] = -(n @ dp_dth) / nu - r * np.sum(n * uperp, axis=1) / nu
    sigma = lidar.noise_const_m + lidar.noise_rel * r
    return (1.0 - lidar.dropout) * (J / sigma[:, None] ** 2).T @ J


def _track_block(cov: np.ndarray, heading: float) -> tuple[float, float]:
    """(along, cross) std of a 3 x 3 pose covariance's position block in the track frame."""
    c, s = np.cos(heading), np.sin(heading)
    R = np.array([[c, s], [-s, c]])
    P = R @ cov[:2, :2] @ R.T
    return float(np.sqrt(max(P[0, 0], 0.0))), float(np.sqrt(max(P[1, 1], 0.0)))


def _rel(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pose b in the frame of pose a (x, y, yaw)."""
    c, s = np.cos(a[2]), np.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return np.array([c * dx + s * dy, -s * dx + c * dy, np.arctan2(np.sin(b[2] - a[2]), np.cos(b[2] - a[2]))])


def run_bound(world: str, route: str, seed: int, every: int = 1, along_var_per_m: float | None = None) -> dict:
    """The two bounds of one harsh run (module docstring): RMS over its scans of the along and
    cross-track std, scan alone and filtered with fg's odometry model."""
    from fgloc.estimators.graph.config import OdomNoise
    from fgloc.estimators.graph.factors import odom_sigmas
    from fgloc.sim import get_world
    from fgloc.sim.effects import add_clutter
    from fgloc.sim.profiles import sensor_profile
    from fgloc.sim.scenario import make_controller
    from fgloc.sim.world import _outline

    cfg = sensor_profile("harsh")
    w = get_world(world)
    motion = make_controller(cfg).run(w.route(route))
    # the same random streams simulate_records draws the run's clutter from (fgloc.sim.scenario)
    root = np.random.SeedSequence(int(seed))
    root.spawn(5)
    clutter_ss = root.spawn(5)[4]
    if cfg.clutter.extra > 0:
        w, _ = add_clutter(w, motion.poses[:, :2], count=cfg.clutter.extra, clearance_m=cfg.clutter.clearance_m,
                           rng=np.random.default_rng(clutter_ss))
    mapped_segments = w.mapped_segments
    clutter_segments = [_outline(p) for p in w.clutter_polygons]
    segments = np.concatenate([mapped_segments] + clutter_segments)
    mapped = np.zeros(len(segments), bool)
    mapped[: len(mapped_segments)] = True
    m = cfg.mounting.lidar
    mount = (m.x, m.y, m.yaw)
    L = cfg.lidar
    beam_angles = -np.pi + 2 * np.pi / L.beams * np.arange(L.beams)
    every_scan = int(round(cfg.physics.rate_hz / L.rate_hz))
    phase = int(round(L.phase_s * cfg.physics.rate_hz))
    ks = np.arange(phase, motion.steps + 1, every_scan * every)
    noise = OdomNoise() if along_var_per_m is None else OdomNoise(along_var_per_m=along_var_per_m)
    P = np.diag([1e-6, 1e-6, 1e-6])  # the start pose is given
    scan_a, scan_c, filt_a, filt_c, info_ratio = [], [], [], [], []
    prev = None
    for k in ks:
        pose = motion.poses[k]
        info = scan_information(pose, mount, beam_angles, segments, mapped, circles=w.circles, lidar=L)
        # a direction no beam constrains (a corridor's end walls out of range) gets a 1 km std
        cov = np.linalg.inv(info + 1e-6 * np.eye(3))
        a, c = _track_block(cov, pose[2])
        scan_a.append(a)
        scan_c.append(c)
        if prev is not None:
            d = _rel(prev, pose)
            # world-frame linearisation of x_k = x_{k-1} (+) d with body-frame noise on d
            cp, sp = np.cos(prev[2]), np.sin(prev[2])
            F = np.array([[1, 0, -sp * d[0] - cp * d[1]], [0, 1, cp * d[0] - sp * d[1]], [0, 0, 1]])
            G = np.array([[cp, -sp, 0], [sp, cp, 0], [0, 0, 1]])
            # fg steps the odometry at the scan rate; `every` > 1 sums `every` such steps
            sig = odom_sigmas(d / every, noise)
            P = F @ P @ F.T + every * G @ np.diag(sig**2) @ G.T
        P = np.linalg.inv(np.linalg.inv(P) + info)
        fa, fc = _track_block(P, pose[2])
        filt_a.append(fa)
        filt_c.append(fc)
        prev = pose
    rms = lambda v: float(np.sqrt(np.mean(np.square(v))))  # noqa: E731
    scan_a, scan_c = np.asarray(scan_a), np.asarray(scan_c)
    return {"world": world, "route": route, "seed": seed, "scans": len(ks),
            "scan_along_m": float(np.median(scan_a)), "scan_cross_m": float(np.median(scan_c)),
            "scan_unobservable": float(np.mean(scan_a > 1.0)),
            "filter_along_m": rms(filt_a), "filter_cross_m": rms(filt_c)}


def _measured(rows_path: Path | None) -> dict:
    """{(world, route, seed, method): (along std, cross std)} from harsh.py rows."""
    if rows_path is None or not rows_path.exists():
        return {}
    out = {}
    for line in rows_path.read_text().splitlines():
        if line.strip():
            r = json.loads(line)
            out[(r["world"], r["route"], r["seed"], r["method"])] = (r["along_std_m"], r["cross_std_m"])
    return out


def table(bounds: list[dict], measured: dict, by_route: bool = False) -> str:
    """The bounds beside the measured stds, per world (or per world / route) and over all."""
    rms = lambda v: float(np.sqrt(np.mean(np.square(v)))) if len(v) else float("nan")  # noqa: E731
    group = (lambda b: f"{b['world']}/{b['route']}") if by_route else (lambda b: b["world"])
    out = [f"| {'world / route' if by_route else 'world'} | runs | scan-alone bound along / cross mm (median) | ratio | scans unconstrained along % | filter bound along / cross mm | ratio | "
           "fg along / cross mm | ratio | fg / filter bound, along / cross | MCL per-scan along / cross mm | ratio |",
           "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    worlds = list(dict.fromkeys(group(b) for b in bounds)) + ["all"]
    for world in worlds:
        sel = [b for b in bounds if world in ("all", group(b))]
        sa, sc = rms([b["scan_along_m"] for b in sel]), rms([b["scan_cross_m"] for b in sel])
        fa, fc = rms([b["filter_along_m"] for b in sel]), rms([b["filter_cross_m"] for b in sel])
        cells = []
        for method in ("fg", "mcl-perscan"):
            got = [measured[k] for k in ((b["world"], b["route"], b["seed"], method) for b in sel) if k in measured]
            ma, mc = rms([g[0] for g in got]), rms([g[1] for g in got])
            cells.append((ma, mc, len(got)))
        (ga, gc, gn), (ma, mc, mn) = cells
        fgc = f"{1e3 * ga:.2f} / {1e3 * gc:.2f} | {ga / gc:.2f} | {ga / fa:.1f} / {gc / fc:.1f}" if gn else "n/a | n/a | n/a"
        mcc = f"{1e3 * ma:.2f} / {1e3 * mc:.2f} | {ma / mc:.2f}" if mn else "n/a | n/a"
        un = 100 * float(np.mean([b["scan_unobservable"] for b in sel]))
        scan = f"{1e3 * sa:.2f} / {1e3 * sc:.2f} | {sa / sc:.2f}" if sa < 1.0 else f"unbounded / {1e3 * sc:.2f} | inf"
        out.append(f"| {world} | {len(sel)} | {scan} | {un:.1f} | {1e3 * fa:.2f} / {1e3 * fc:.2f} | "
                   f"{fa / fc:.2f} | {fgc} | {mcc} |")
    return "\n".join(out) + "\n"


def main() -> int:
    from harsh import seeds_of

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--worlds", default=",".join(WORLDS))
    parser.add_argument("--routes", default=",".join(ROUTES))
    parser.add_argument("--seeds", default="501-502")
    parser.add_argument("--dev-seeds", default=None, help="non-reserved seeds instead (e.g. 510-512)")
    parser.add_argument("--every", type=int, default=2, help="use every n-th scan (the filter bound sums the odometry between)")
    parser.add_argument("--along-var-per-m", type=float, default=None,
                        help="the filter bound's odometry along-track variance per m (default: fg's graph.odom.along_var_per_m)")
    parser.add_argument("--rows", type=Path, default=None, help="harsh.py rows of the same runs: the measured along / cross stds")
    parser.add_argument("--bounds", type=Path, default=Path("/tmp/fgloc-track-bound.jsonl"), help="cache of the bounds")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    if args.dev_seeds:
        a, _, b = args.dev_seeds.partition("-")
        seeds = list(range(int(a), int(b or a) + 1))
    else:
        seeds = seeds_of(args.seeds)
    cached = [json.loads(x) for x in args.bounds.read_text().splitlines() if x.strip()] if args.bounds.exists() else []
    t0 = time.perf_counter()
    bounds = []
    for seed in seeds:
        for world in args.worlds.split(","):
            for route in args.routes.split(","):
                hit = [b for b in cached if (b["world"], b["route"], b["seed"]) == (world, route, seed)]
                if hit:
                    bounds.append(hit[0])
                    continue
                b = run_bound(world, route, seed, args.every, args.along_var_per_m)
                with args.bounds.open("a") as f:
                    f.write(json.dumps(b) + "\n")
                bounds.append(b)
                print(f"{world}/{route}/{seed}: scan {1e3 * b['scan_along_m']:.2f} / {1e3 * b['scan_cross_m']:.2f} mm, "
                      f"filter {1e3 * b['filter_along_m']:.2f} / {1e3 * b['filter_cross_m']:.2f} mm", flush=True)
    text = (f"`benchmarks/track_bound.py {' '.join(sys.argv[1:])}` ({time.perf_counter() - t0:.0f} s): scan-alone: the median over "
            "scans (a scan may leave the along-track direction unconstrained), the share of such scans (std > 1 m); filter bound: the RMS "
            "over scans; both RMS over runs; measured stds (RMS over runs) from the rows file.\n\n" + table(bounds, _measured(args.rows))
            + "\n" + table(bounds, _measured(args.rows), by_route=True))
    print(text)
    if args.out:
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
