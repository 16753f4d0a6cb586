"""The mapping pipeline: scan-to-submap odometry seeded by wheel odometry, a keyframe pose graph
(ISAM2) with verified loop closures, and the occupancy grid ray cast from the optimised poses.

`build_map(sensor_log)` returns a MappingResult (grid, trajectory at every scan stamp, loop
closures). Reading the recording and writing the map are the caller's (`api.map_bag`, the `fgloc map` command):
this package imports none of the readers and writers (they import `maps.grid.OccupancyGrid`).
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from fgloc.errors import DataError
from fgloc.maps.config import MappingConfig
from fgloc.maps.grid import OccupancyGrid
from fgloc.maps.slam.checks import OdometryGate, information_covariance, loop_innovation_chi2
from fgloc.maps.slam.graph import KeyframeGraph, robust_noise
from fgloc.maps.slam.matcher import (
    LikelihoodGrid,
    Submap,
    compose,
    correlative_search,
    inverse as inverse_pose,
    icp_point_to_line,
    relative,
    voxel_downsample,
)
from fgloc.maps.slam.odom_noise import WindowedOdometryNoise
from fgloc.maps.slam.raycast import occupancy_from_scans
from fgloc.maps.slam.unique import fuse_along_weak_direction, profile_information
from fgloc.types import SensorLog, Trajectory, interpolate_poses, planar_from_matrix

__all__ = ["MappingConfig", "MappingResult", "build_map", "map_agreement", "summary_line"]

log = logging.getLogger(__name__)


@dataclass(slots=True)
class MappingResult:
    grid: OccupancyGrid
    trajectory: Trajectory  # base_link in map at every scan stamp
    keyframe_stamps_ns: np.ndarray  # k
    keyframe_poses: np.ndarray  # k x 3 optimised
    loop_closures: list[tuple[int, int]] = field(default_factory=list)
    wall_s: float = 0.0
    frontend: Trajectory | None = None  # the scan-to-submap odometry alone, before the pose graph
    summary: dict = field(default_factory=dict)  # what the mapper accepted and rejected (`summary_line`)

    @property
    def n_loop_closures(self) -> int:
        return len(self.loop_closures)


def _scan_points(scan, extrinsic: np.ndarray, cfg: MappingConfig):
    """Returns (base-frame points for matching m x 2, sensor-frame endpoints of all beams, ranges, hit mask)."""
    r = scan.ranges.astype(float)
    a = scan.angles
    hit = scan.valid & (r >= cfg.min_range_m)
    rr = np.where(np.isfinite(r), r, 0.0)
    rr = np.where(hit, rr, 0.0)  # no-returns (81.9 m in the Freiburg logs) clear nothing
    pts_sensor = np.stack([rr * np.cos(a), rr * np.sin(a)], axis=1)
    use = hit & (rr <= cfg.max_range_m)
    ext = planar_from_matrix(extrinsic)
    c, s = np.cos(ext[2]), np.sin(ext[2])
    base = pts_sensor[use] @ np.array([[c, s], [-s, c]]) + ext[:2]
    return voxel_downsample(base, cfg.voxel_m), pts_sensor, rr, hit


def build_map(
    sensor_log: SensorLog,
    config: MappingConfig | None = None,
    *,
    initial_pose: Sequence[float] | None = None,
    on_progress: Callable[[int, int, int], None] | None = None,
) -> MappingResult:
    """SLAM over the log's scans and odometry. The map frame is the odometry frame at the first
    scan, or the frame in which that scan's base pose is `initial_pose` (x, y, yaw).
    `on_progress(done, total, loops)` is called per scan."""
    cfg = config or MappingConfig()
    t_start = time.perf_counter()
    scans = [s for s in sensor_log.scans if len(s.ranges)]
    if not scans:
        raise DataError("no laser scans to build a map from", sensor_log.source)
    if not sensor_log.odom:
        raise DataError("no odometry to seed the scan matcher", sensor_log.source)
    frame = scans[0].frame_id
    try:
        extrinsic = sensor_log.extrinsic(frame)
    except KeyError as err:
        raise DataError(f"no extrinsic for the laser frame {frame!r} in {sensor_log.base_frame!r}", sensor_log.source) from err
    sensor_pose = planar_from_matrix(extrinsic)

    odom_stamps = np.array([o.stamp_ns for o in sensor_log.odom], dtype=np.int64)
    odom_poses = np.stack([o.matrix for o in sensor_log.odom])
    scan_stamps = np.array([s.stamp_ns for s in scans], dtype=np.int64)
    odom_at_scan = planar_from_matrix(interpolate_poses(odom_stamps, odom_poses, scan_stamps))  # n x 3

    graph = KeyframeGraph()
    front = np.zeros((len(scans), 3))  # front-end pose of every scan
    scan_kf = np.zeros(len(scans), dtype=np.int64)  # last keyframe at or before each scan
    kf_scan: list[int] = []  # scan index of each keyframe
    kf_front: list[np.ndarray] = []
    kf_points: list[np.ndarray] = []  # base-frame points per keyframe
    kf_path: list[float] = []
    ray_data: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    submap: Submap | None = None
    submap_lik: LikelihoodGrid | None = None
    n_recovered = 0
    counts = {"matched": 0, "fallback_inconsistent": 0, "fallback_weak": 0, "refuted": 0, "not_unique": 0}
    gate = OdometryGate(cfg.odom_prior_xy, cfg.odom_prior_yaw, chi2=cfg.step_gate_chi2, floor=cfg.odom_scale_floor,
                        learn_bias=cfg.odom_bias_from_log)
    last_info: np.ndarray | None = None  # information of the registration behind the newest pose
    fallback_since_kf = False  # a step since the last keyframe came from the odometry alone
    odom_noise = WindowedOdometryNoise()  # the odometry's noise over 1-10 s, measured against clean registrations
    clean_since_kf = True  # every step since the last keyframe was a well-constrained registration
    loop_log: dict = {"accepted": [], "rejected": [], "pending": [], "paired": 0}
    path_m = 0.0
    last_loop_kf = -10**9
    noise_scan = robust_noise(np.array(cfg.scan_sigma), "huber", 1.345)
    kf_angle = np.radians(cfg.keyframe_angle_deg)

    for i, scan in enumerate(scans):
        pts, pts_sensor, rr, hit = _scan_points(scan, extrinsic, cfg)
        if i == 0:
            pose = odom_at_scan[0].copy() if initial_pose is None else np.asarray(initial_pose, dtype=float)
        else:
            d_odom = relative(odom_at_scan[i - 1], odom_at_scan[i])
            pred = compose(front[i - 1], gate.correct(d_odom))  # less the odometry's measured systematic error
            pose = pred
            if submap is None or len(pts) < 10:
                clean_since_kf = False
            if submap is not None and len(pts) >= 10:
                sig = gate.sigmas(d_odom)  # the odometry's error model, scaled by its measured errors
                if cfg.odom_noise == "graph_and_front":
                    measured = odom_noise.sigmas(d_odom)
                    sig = sig if measured is None else measured
                res = icp_point_to_line(submap, pts, pred, prior=pred, prior_sigma=sig)
                center: np.ndarray | None = pred  # the prior the chosen registration was fused with
                if i >= 2:  # odometry can stall and then jump: also try the constant-velocity seed
                    cv = compose(front[i - 1], relative(front[i - 2], front[i - 1]))
                    gap = relative(pred, cv)
                    if np.hypot(gap[0], gap[1]) > 0.05 or abs(gap[2]) > np.radians(3.0):
                        alt = icp_point_to_line(submap, pts, cv, prior=cv, prior_sigma=sig)
                        if alt.inlier_ratio > res.inlier_ratio + 0.02:
                            res, center = alt, cv
                if res.inlier_ratio < cfg.recover_below_inliers:  # odometry glitch or fast turn: search wider
                    if submap_lik is None:
                        submap_lik = LikelihoodGrid(submap.points, margin_m=cfg.recover_window_m + 1.0)
                    corr = correlative_search(submap_lik, pts, pred, window_m=cfg.recover_window_m,
                                              window_rad=np.radians(cfg.recover_window_deg))
                    alt = icp_point_to_line(submap, pts, corr.pose)
                    if alt.inlier_ratio > res.inlier_ratio + 0.05:
                        n_recovered += 1
                        res, center = alt, None
                if cfg.unique_window_m > 0 and res.inlier_ratio >= cfg.min_inlier_ratio:
                    res = _honest_registration(submap, pts, pred, res, float(sig[0]), center, cfg, counts)
                if res.inlier_ratio < cfg.min_inlier_ratio:
                    counts["fallback_weak"] += 1
                    fallback_since_kf = True
                    clean_since_kf = False
                elif cfg.step_gate_chi2 > 0 and not gate.check(pred, res.pose, res.information, d_odom, _gate_sigmas(cfg, odom_noise, d_odom))[0] \
                        and not _refutes_odometry(submap, pts, pred, res, cfg, counts):
                    counts["fallback_inconsistent"] += 1  # the match disagrees with the wheels: keep their step
                    fallback_since_kf = True
                    clean_since_kf = False
                else:
                    counts["matched"] += 1
                    clean_since_kf = clean_since_kf and _well_constrained(res.information)
                    pose = res.pose
                    last_info = res.information
                    # the prior's pull on the registration is undone when the prior may be tight; with
                    # the model as its lower bound it is loose and its pull small (scale measured as before)
                    measured_prior = (cfg.odom_scale_floor < 1.0 or cfg.odom_bias_from_log) and center is not None
                    gate.observe(pred, res.pose, res.information, d_odom,
                                 prior=center if measured_prior else None, prior_sigma=sig if measured_prior else None)
        front[i] = pose
        new_kf = not kf_front
        if kf_front:
            step = relative(kf_front[-1], pose)
            new_kf = np.hypot(step[0], step[1]) >= cfg.keyframe_distance_m or abs(step[2]) >= kf_angle
        if new_kf:
            k = graph.add_keyframe(pose if not kf_front else compose(graph.estimates[-1], relative(kf_front[-1], pose)))
            if k > 0:
                path_m += float(np.hypot(*relative(kf_front[-1], pose)[:2]))
                if not fallback_since_kf:  # a step from the odometry alone is no scan-match evidence
                    noise = noise_scan
                    if cfg.scan_factor == "shaped" and last_info is not None:  # weak where the match is (corridors)
                        noise = shaped_loop_noise(last_info, pose[2], cfg.scan_sigma, 1.345, kernel="huber")
                    graph.add_between(k - 1, k, relative(kf_front[-1], pose), noise)
                d_odom = relative(odom_at_scan[kf_scan[-1]], odom_at_scan[i])
                sig = np.array([0.02 + cfg.odom_sigma[0] * np.hypot(*d_odom[:2])] * 2 + [0.01 + cfg.odom_sigma[1] * abs(d_odom[2])])
                measured = odom_noise.sigmas(d_odom) if cfg.odom_noise != "model" else None
                graph.add_between(k - 1, k, d_odom, robust_noise(sig if measured is None else measured, "huber", 1.345))
            odom_noise.observe(scan_stamps[i] * 1e-9, odom_at_scan[i], pose, clean_since_kf and k > 0)
            fallback_since_kf = False
            clean_since_kf = True
            kf_scan.append(i)
            kf_front.append(pose.copy())
            kf_points.append(pts)
            kf_path.append(path_m)
            ray_data.append((pts_sensor, rr, hit))
            lo = max(0, len(kf_front) - cfg.submap_keyframes)
            world = np.concatenate([_to_world(kf_front[j], kf_points[j]) for j in range(lo, len(kf_front))])
            submap = Submap(voxel_downsample(world, cfg.voxel_m, centroid=True))
            submap_lik = None
            found = False
            if k > 0 and k % cfg.loop_every == 0:
                graph.update()
                found = _search_loop(graph, k, kf_points, kf_path, cfg, recent_loop=k - last_loop_kf <= cfg.loop_recent_keyframes,
                                     loop_log=loop_log)
                for p in [p for p in loop_log["pending"] if k - p[1] > cfg.loop_pair_keyframes]:  # never confirmed
                    loop_log["pending"].remove(p)
                    loop_log["rejected"].append((p[0], p[1], p[5]))
            graph.update(full=found, extra_iterations=3 if found else 0)
            if found:
                last_loop_kf = k
        scan_kf[i] = len(kf_front) - 1
        if on_progress is not None:
            on_progress(i + 1, len(scans), len(graph.loop_closures))

    loop_log["rejected"] += [(p[0], p[1], p[5]) for p in loop_log.pop("pending")]
    graph.update(full=True, extra_iterations=2)
    est = graph.estimates
    kf_front_arr = np.array(kf_front)
    poses = np.array([compose(est[scan_kf[i]], relative(kf_front_arr[scan_kf[i]], front[i])) for i in range(len(scans))])
    sensor_poses = np.array([compose(p, sensor_pose) for p in est])
    grid = occupancy_from_scans(sensor_poses, ray_data, resolution=cfg.resolution, max_range_m=cfg.map_max_range_m)
    summary = {
        "scans": len(scans), "keyframes": len(est),
        "steps_matched": counts["matched"], "steps_odometry_inconsistent": counts["fallback_inconsistent"],
        "steps_odometry_weak_match": counts["fallback_weak"], "steps_recovered_by_search": n_recovered,
        "steps_odometry_refuted_by_scan": counts["refuted"],
        "steps_not_unique_along_weak_direction": counts["not_unique"],
        "odometry_error_scale": [round(v, 3) for v in gate.scale()],
        "odometry_noise_per_sqrt_m_m_rad_per_sqrt_rad": [round(v, 4) for v in (odom_noise.rates() or ())],
        "odometry_noise_windows": odom_noise.n_windows,
        "loops_accepted": len(graph.loop_closures), "loops_rejected": len(loop_log["rejected"]),
        "loops_accepted_as_consistent_pairs": loop_log["paired"],
        "loops_accepted_chi2_p50_p90_max": [round(float(v), 1) for v in np.percentile([c for *_, c in loop_log["accepted"]], [50, 90, 100])]
        if loop_log["accepted"] else [],
        "loops_rejected_list": [
            {"keyframes": [a, b], "stamps_ns": [int(scan_stamps[kf_scan[a]]), int(scan_stamps[kf_scan[b]])], "chi2": round(c, 1)}
            for a, b, c in loop_log["rejected"]
        ],
    }
    log.info("mapping: %s", summary_line(summary))
    return MappingResult(
        grid=grid,
        trajectory=Trajectory.from_planar(scan_stamps, poses),
        keyframe_stamps_ns=scan_stamps[kf_scan],
        keyframe_poses=est.copy(),
        loop_closures=list(graph.loop_closures),
        wall_s=time.perf_counter() - t_start,
        frontend=Trajectory.from_planar(scan_stamps, front),
        summary=summary,
    )


def summary_line(summary: dict) -> str:
    """One line of what the mapper accepted and rejected."""
    fb = summary["steps_odometry_inconsistent"] + summary["steps_odometry_weak_match"]
    return (f"{summary['steps_matched']} scan steps matched ({summary['steps_odometry_refuted_by_scan']} against the odometry, "
            f"which the scan refuted; {summary.get('steps_not_unique_along_weak_direction', 0)} not unique along their weakest "
            f"direction, weighted toward the odometry there), {fb} from odometry "
            f"({summary['steps_odometry_inconsistent']} matches inconsistent with it, {summary['steps_odometry_weak_match']} too weak); "
            f"{summary['loops_accepted']} loop closures accepted, {summary['loops_rejected']} rejected as inconsistent with the graph")


def _refutes_odometry(submap: Submap, pts: np.ndarray, pred: np.ndarray, res, cfg: MappingConfig, counts: dict) -> bool:
    """A registration that disagrees with the odometry is kept only when the scan itself
    refutes the odometry's prediction: at the predicted pose clearly fewer of its points lie
    on the submap than at the registered one (wheels slip, stall and jump; a scan that fits
    as well at the prediction, as along a corridor or in repeated structure, gives no reason
    to leave it)."""
    at_pred = icp_point_to_line(submap, pts, pred, max_iterations=0)
    log.debug("inconsistent step: inliers %.2f at the match, %.2f at the odometry", res.inlier_ratio, at_pred.inlier_ratio)
    refuted = res.inlier_ratio - at_pred.inlier_ratio >= cfg.step_refute_inliers
    counts["refuted"] += int(refuted)
    return refuted


def _honest_registration(submap: Submap, pts: np.ndarray, pred: np.ndarray, res, prior_sigma_m: float,
                         prior_center: np.ndarray | None, cfg: MappingConfig, counts: dict):
    """The registration with its information made honest along its weakest direction by the
    cost profile there (`fgloc.maps.slam.unique`), and its pose re-fused with the odometry's
    prediction along that direction. A match whose profile is flat over much more than its
    information says (more than twice its standard deviation and over 5 cm) is counted as not
    unique."""
    chk = profile_information(submap, pts, res.pose, res.information, window_m=cfg.unique_window_m,
                              calibrated=cfg.unique_calibrated)
    if chk is None or chk.sd_profile_m <= chk.sd_hessian_m:
        return res
    counts["not_unique"] += int(chk.sd_profile_m > max(2.0 * chk.sd_hessian_m, 0.05))
    pose = fuse_along_weak_direction(pred, res.pose, chk, prior_sigma_m, prior_center)
    return dataclasses.replace(res, pose=pose, information=chk.information)


def _gate_sigmas(cfg: MappingConfig, odom_noise: WindowedOdometryNoise, d_odom: np.ndarray) -> np.ndarray | None:
    """The odometry step's sigmas for the step check: the noise measured from the log when
    `odom_noise` is "gate" (and it is measured yet), else None (the gate's own model)."""
    return odom_noise.sigmas(d_odom) if cfg.odom_noise == "gate" else None


def _well_constrained(information: np.ndarray, sd_xy_m: float = 0.02, sd_yaw_rad: float = 0.005) -> bool:
    """Does a registration pin its pose well enough to measure the odometry's error against it:
    a standard deviation under `sd_xy_m` in every translation direction and `sd_yaw_rad` in yaw
    (the keyframe scan factor's own sigmas)?"""
    C = information_covariance(information)
    return float(np.linalg.eigvalsh(C[:2, :2])[-1]) <= sd_xy_m**2 and float(C[2, 2]) <= sd_yaw_rad**2


def _to_world(pose: np.ndarray, pts: np.ndarray) -> np.ndarray:
    c, s = np.cos(pose[2]), np.sin(pose[2])
    return pts @ np.array([[c, s], [-s, c]]) + pose[:2]


def _ramp(params: Sequence[float], x: float) -> float:
    a, b, c = params
    return min(a + b * x, c)


def _search_loop(graph: KeyframeGraph, k: int, kf_points: list[np.ndarray], kf_path: list[float], cfg: MappingConfig,
                 *, recent_loop: bool, loop_log: dict) -> bool:
    """Place search for keyframe k: candidates near its current estimate, at least
    loop_min_path_m back along the path, searched within a radius and a correlative window
    that grow with the path travelled between them; verified by ICP before they enter."""
    est = graph.estimates
    path = np.asarray(kf_path)
    between = path[k] - path[:k]
    eligible = np.flatnonzero(between >= cfg.loop_min_path_m)
    if not len(eligible):
        return False
    d = np.hypot(*(est[eligible, :2] - est[k, :2]).T)
    radius = np.minimum(cfg.loop_radius_m[0] + cfg.loop_radius_m[1] * between[eligible], cfg.loop_radius_m[2])
    near = eligible[d <= radius]
    if not len(near):
        return False
    order = near[np.argsort(np.hypot(*(est[near, :2] - est[k, :2]).T))]
    chosen: list[int] = []
    for j in order:  # candidates from different stretches of the path
        if all(abs(path[j] - path[c]) > 3.0 for c in chosen):
            chosen.append(int(j))
        if len(chosen) >= cfg.loop_candidates:
            break
    scan = kf_points[k]
    if len(scan) < 20:
        return False
    rng = np.random.default_rng(k)
    coarse_pts = scan if len(scan) <= 150 else scan[rng.choice(len(scan), 150, replace=False)]
    found = False
    for j in chosen:
        lo, hi = max(0, j - cfg.loop_submap_keyframes), min(k - 1, j + cfg.loop_submap_keyframes + 1)
        members = [m for m in range(lo, hi) if path[k] - path[m] >= cfg.loop_min_path_m * 0.5]
        if not members:
            continue
        world = voxel_downsample(np.concatenate([_to_world(est[m], kf_points[m]) for m in members]), cfg.voxel_m)
        if len(world) < 50:
            continue
        trav = 0.0 if recent_loop else float(between[j])  # just closed a loop: the estimate is good here
        lik = LikelihoodGrid(world, margin_m=_ramp(cfg.loop_window_m, trav) + 1.0)
        corr = correlative_search(
            lik, coarse_pts, est[k],
            window_m=_ramp(cfg.loop_window_m, trav),
            window_rad=np.radians(_ramp(cfg.loop_window_deg, trav)),
        )
        if corr.score < cfg.loop_min_score:
            continue
        res = icp_point_to_line(Submap(world), scan, corr.pose)
        if res.inlier_ratio < cfg.loop_min_inliers or res.rms_m > cfg.loop_max_rms_m:
            log.debug("loop %d-%d rejected: inliers %.2f rms %.3f", j, k, res.inlier_ratio, res.rms_m)
            continue
        if cfg.loop_noise == "shaped":
            info = shaped_loop_information(res.information, res.pose[2], cfg.loop_sigma)
            noise = shaped_loop_noise(res.information, res.pose[2], cfg.loop_sigma, cfg.loop_kernel_k)
        else:
            info = np.diag(1.0 / np.asarray(cfg.loop_sigma, float) ** 2)
            noise = robust_noise(np.array(cfg.loop_sigma), "cauchy", cfg.loop_kernel_k)
        measured = relative(est[j], res.pose)
        if cfg.loop_gate_chi2 > 0:  # global check: does the graph, as it stands, allow this loop?
            from gtsam.symbol_shorthand import X

            chi2 = loop_innovation_chi2(graph.isam, X(j), X(k), est[j], est[k], measured, info)
            if chi2 > cfg.loop_gate_chi2:
                # the graph may be what is wrong (a long stretch without loops): a second loop
                # close by that agrees with this one around their cycle confirms both
                partner = _confirming_loop(loop_log["pending"], int(j), k, measured, info, est, path, cfg)
                if partner is None:
                    log.debug("loop %d-%d inconsistent with the graph (chi2 %.1f): pending", j, k, chi2)
                    loop_log["pending"].append((int(j), k, measured, info, noise, float(chi2), res.information))
                    continue
                loop_log["pending"].remove(partner)
                pj, pk, pz, _, pnoise, pchi2, pinfo = partner
                graph.loop_stats.append((pj, pk, translation_constraint(pinfo)))
                graph.add_loop(pj, pk, pz, pnoise)
                loop_log["accepted"].append((pj, pk, pchi2))
                loop_log["paired"] += 2
            loop_log["accepted"].append((int(j), int(k), float(chi2)))
        graph.loop_stats.append((j, k, translation_constraint(res.information)))
        graph.add_loop(j, k, measured, noise)
        found = True
    return found


def _confirming_loop(pending: list, j: int, k: int, measured: np.ndarray, info: np.ndarray, est: np.ndarray,
                     path: np.ndarray, cfg: MappingConfig):
    """A pending loop (j2, k2) from the last `loop_pair_keyframes` keyframes that agrees with
    the loop (j, k) around the cycle j -> k -> k2 -> j2 -> j, whose two short graph legs
    (k to k2, j2 to j) carry the odometry's error over their path; None when there is none."""
    from fgloc.maps.slam.checks import information_covariance

    for p in pending:
        j2, k2, z2, info2 = p[0], p[1], p[2], p[3]
        if k - k2 > cfg.loop_pair_keyframes or j2 == j:
            continue
        cycle = compose(compose(compose(measured, relative(est[k], est[k2])), inverse_pose(z2)), relative(est[j2], est[j]))
        legs = abs(path[k] - path[k2]) + abs(path[j] - path[j2])
        sxy, syaw = 0.02 + cfg.odom_sigma[0] * legs, 0.01 + 0.02 * legs
        S = np.diag([sxy**2, sxy**2, syaw**2]) + information_covariance(info) + information_covariance(info2)
        if float(cycle @ np.linalg.solve(S, cycle)) <= cfg.loop_gate_chi2:
            return p
    return None


def translation_constraint(information: np.ndarray) -> float:
    """How well a scan match pins the translation in its weakest direction: the smallest over
    the largest eigenvalue of the translation information with the yaw marginalised (Schur
    complement). Near 0 in a featureless corridor (the match may slide along it), 1 when every
    direction is equally constrained."""
    H = np.asarray(information, dtype=float)
    if H[2, 2] <= 0:
        return 0.0
    S = H[:2, :2] - np.outer(H[:2, 2], H[2, :2]) / H[2, 2]  # 2 x 2
    lam = np.linalg.eigvalsh(S)
    return float(max(lam[0], 0.0) / lam[1]) if lam[1] > 0 else 0.0


def shaped_loop_information(information: np.ndarray, yaw: float, sigmas: Sequence[float]) -> np.ndarray:
    """The loop factor's 3 x 3 information in the body frame of the matched keyframe: along the
    scan match's best-constrained direction 1 / sigma_xy^2, along the weakest that times the
    match's own weakest / strongest ratio (`translation_constraint`), so a match that could
    slide along a corridor holds the map across the corridor but hardly along it; yaw 1 / sigma_yaw^2."""
    H = np.asarray(information, dtype=float)
    sx, _, syaw = sigmas
    info = np.zeros((3, 3))
    info[2, 2] = 1.0 / syaw**2
    if H[2, 2] <= 0:
        info[:2, :2] = np.eye(2) / sx**2
        return info
    S = H[:2, :2] - np.outer(H[:2, 2], H[2, :2]) / H[2, 2]  # world-frame translation information
    lam, vec = np.linalg.eigh(S)  # ascending
    ratio = max(lam[0], 0.0) / lam[1] if lam[1] > 0 else 0.0
    world = (vec[:, 1:] @ vec[:, 1:].T + ratio * vec[:, :1] @ vec[:, :1].T) / sx**2
    c, s = np.cos(yaw), np.sin(yaw)
    Rm = np.array([[c, -s], [s, c]])  # body -> world
    info[:2, :2] = Rm.T @ world @ Rm
    return info


def shaped_loop_noise(information: np.ndarray, yaw: float, sigmas: Sequence[float], kernel_k: float, *, kernel: str = "cauchy"):
    import gtsam

    base = gtsam.noiseModel.Gaussian.Information(shaped_loop_information(information, yaw, sigmas))
    est = {"cauchy": gtsam.noiseModel.mEstimator.Cauchy, "huber": gtsam.noiseModel.mEstimator.Huber}[kernel]
    return gtsam.noiseModel.Robust.Create(est.Create(kernel_k), base)


def map_agreement(built: OccupancyGrid, truth: OccupancyGrid, *, tolerance_cells: int = 1) -> float:
    """Share of the built map's occupied cells whose centre lies within `tolerance_cells` cells
    of an occupied cell of `truth` (both in the same frame)."""
    from scipy import ndimage

    occ = np.argwhere(built.occupied)  # n x 2 row, col
    if not len(occ):
        return 0.0
    near = ndimage.binary_dilation(truth.occupied, iterations=tolerance_cells, structure=np.ones((3, 3), bool))
    rc = truth.world_to_cell(built.cell_to_world(occ))
    ok = truth.inside(rc)
    hit = np.zeros(len(rc), bool)
    hit[ok] = near[rc[ok, 0], rc[ok, 1]]
    return float(hit.mean())
