"""One simulated run: world + route + car + sensors -> records, a ROS2 bag, the map, ground
truth (TUM) and the true parameters (truth.json). `simulate()` is what `fgloc simulate` calls."""

from __future__ import annotations

import json
import logging
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import numpy as np

import fgloc
from fgloc.errors import ConfigError, FglocError
from fgloc.io.outputs import claim_folder, publish_folder
from fgloc.io.mapfile import write_map
from fgloc.io.tum import write_tum
from fgloc.sim.config import MountConfig, SimConfig
from fgloc.sim.effects import add_clutter, arc_poses, slip_bursts, stamp_offsets_ns, wheel_error_draw
from fgloc.sim.profiles import profile_config
from fgloc.sim.robot import Encoders, Motion, RouteController, SkidSteerCar, integrate_odometry
from fgloc.sim.sensors import ImuModel, LidarModel
from fgloc.sim.world import World, get_world, world_map
from fgloc.types import (
    ImuRecord,
    OdomRecord,
    ScanRecord,
    Trajectory,
    matrix_from_xyz_rpy,
    quat_from_matrix,
)

__all__ = [
    "SimResult",
    "make_controller",
    "make_encoders",
    "make_imu",
    "make_lidar",
    "simulate",
    "simulate_records",
]

log = logging.getLogger(__name__)

NS_PER_S = 1_000_000_000
TRUTH_SCHEMA = "fgloc.sim.truth/1"
TOPICS = {"scan": "/scan", "odom": "/odom", "imu": "/imu", "tf": "/tf", "tf_static": "/tf_static"}


@dataclass
class SimResult:
    """Paths of the written outputs (None when only records were generated), the records
    exactly as written to the bag, the ground truth and the truth document."""

    odom: list[OdomRecord]
    imu: list[ImuRecord]
    scans: list[ScanRecord]
    groundtruth: Trajectory  # base_link in map at groundtruth_rate_hz
    truth: dict  # the content of truth.json
    extrinsics: dict[str, np.ndarray] = field(default_factory=dict)  # frame -> 4 x 4 in base_link
    out_dir: Path | None = None
    bag: Path | None = None
    map_yaml: Path | None = None
    map_pgm: Path | None = None
    groundtruth_tum: Path | None = None
    truth_json: Path | None = None


# ---------------------------------------------------------------- factories (config -> plain args)
def make_controller(cfg: SimConfig, rng: np.random.Generator | None = None) -> RouteController:
    """`rng` draws the standstills and stops; without one (or with stops_per_m 0 and no
    standstill_max_s) the motion is the same on every seed."""
    c = cfg.controller
    return RouteController(
        dt=1.0 / cfg.physics.rate_hz,
        max_speed=c.max_speed_mps,
        max_accel=c.max_accel_mps2,
        max_yaw_rate=c.max_yaw_rate_rps,
        max_yaw_accel=c.max_yaw_accel_rps2,
        max_lateral_accel=c.max_lateral_accel_mps2,
        lookahead=c.lookahead_m,
        calib_speed=c.calib_speed_mps,
        calib_yaw_rate=c.calib_yaw_rate_rps,
        standstill_s=c.standstill_s,
        standstill_max_s=c.standstill_max_s,
        stops_per_m=c.stops_per_m,
        stop_median_s=c.stop_median_s,
        stop_sigma_ln=c.stop_sigma_ln,
        rng=rng,
    )


def _true_radii(cfg: SimConfig, extra: tuple[float, float] = (0.0, 0.0)) -> tuple[float, float]:
    """True wheel radii: nominal (1 + configured error + this run's drawn error `extra`)."""
    r = cfg.wheels.nominal_radius_m
    return r * (1.0 + cfg.wheels.left_error + extra[0]), r * (1.0 + cfg.wheels.right_error + extra[1])


def make_encoders(cfg: SimConfig, rng: np.random.Generator, extra_error: tuple[float, float] = (0.0, 0.0)) -> Encoders:
    left, right = _true_radii(cfg, extra_error)
    return Encoders(
        counts_per_rev=cfg.encoders.counts_per_rev,
        radius_left_m=left,
        radius_right_m=right,
        slip_sigma=cfg.slip.sigma,
        rng=rng,
    )


def make_imu(cfg: SimConfig, gyro_rng: np.random.Generator, accel_rng: np.random.Generator, bias_rng: np.random.Generator) -> ImuModel:
    accel_bias = bias_rng.uniform(-cfg.accel.bias_max_mps2, cfg.accel.bias_max_mps2, 3)
    return ImuModel(
        gyro_noise=np.deg2rad(cfg.gyro.noise_dps),
        gyro_bias_init=np.deg2rad(np.asarray(cfg.gyro.bias_init_dps, float)),
        gyro_bias_walk=np.deg2rad(cfg.gyro.bias_walk_dps_sqrt_s),
        accel_noise=cfg.accel.noise_mps2,
        accel_bias_init=accel_bias,
        accel_bias_walk=cfg.accel.bias_walk_mps2_sqrt_s,
        gyro_rng=gyro_rng,
        accel_rng=accel_rng,
    )


def make_lidar(cfg: SimConfig, rng: np.random.Generator) -> LidarModel:
    c = cfg.lidar
    model = LidarModel(
        beams=c.beams,
        range_min_m=c.range_min_m,
        range_max_m=c.range_max_m,
        noise_const_m=c.noise_const_m,
        noise_rel=c.noise_rel,
        dropout=c.dropout,
        rng=rng,
    )
    # the values the LaserScan message carries (float32), so the records round-trip exactly
    model.angle_min = float(np.float32(model.angle_min))
    model.angle_increment = float(np.float32(model.angle_increment))
    return model


def _mount_matrix(m: MountConfig) -> np.ndarray:
    return matrix_from_xyz_rpy(m.x, m.y, m.z, m.roll, m.pitch, m.yaw)


def _every(physics_hz: float, rate_hz: float, what: str) -> int:
    ratio = physics_hz / rate_hz
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise ConfigError(f"{what} rate {rate_hz} Hz must divide the physics rate {physics_hz} Hz")
    return int(round(ratio))


def _f32(x: float) -> float:
    return float(np.float32(x))


# ---------------------------------------------------------------- the simulation
def simulate_records(
    *, world: str | World = "office", route: str = "loop", seed: int = 0, config: SimConfig | None = None,
    sensors: str | None = None,
) -> SimResult:
    """Simulate without writing anything: records, ground truth and the truth document.

    `sensors` picks a sensor profile (fgloc.sim.profiles: ideal, default, harsh); the fields
    `config` sets explicitly win over the profile's. None: `config` as it is (default car)."""
    cfg, profile = profile_config(sensors, config)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise FglocError(f"seed must be a non-negative integer, got {seed!r}")
    w = get_world(world) if isinstance(world, str) else world
    r = w.route(route)
    phys_hz = cfg.physics.rate_hz
    if abs(NS_PER_S / phys_hz - round(NS_PER_S / phys_hz)) > 1e-6:
        raise ConfigError(f"physics rate {phys_hz} Hz must give a whole number of nanoseconds per step")
    dt_ns = int(round(NS_PER_S / phys_hz))
    dt = dt_ns / NS_PER_S
    every_odom = _every(phys_hz, cfg.odometry.rate_hz, "odometry")
    every_imu = _every(phys_hz, cfg.imu.rate_hz, "IMU")
    every_scan = _every(phys_hz, cfg.lidar.rate_hz, "lidar")
    every_gt = _every(phys_hz, cfg.physics.groundtruth_rate_hz, "ground truth")
    scan_phase = int(round(cfg.lidar.phase_s / dt))
    t0 = int(cfg.physics.start_stamp_ns)

    root = np.random.SeedSequence(int(seed))
    slip_ss, gyro_ss, accel_ss, lidar_ss, bias_ss = root.spawn(5)
    # the harsher effects' streams come after, so the default car's numbers never change
    burst_ss, wheel_ss, odom_stamp_ss, scan_stamp_ss, clutter_ss = root.spawn(5)
    (stops_ss,) = root.spawn(1)  # after the others: earlier streams keep their numbers
    motion: Motion = make_controller(cfg, np.random.default_rng(stops_ss)).run(r)
    K = motion.steps
    stamps = t0 + dt_ns * np.arange(K + 1, dtype=np.int64)  # physics grid
    wheel_extra = tuple(float(e) for e in wheel_error_draw(cfg.wheels.error_spread, np.random.default_rng(wheel_ss)))
    bursts: list[dict] = []
    burst = None
    if cfg.slip.burst_rate_hz > 0:
        burst, bursts = slip_bursts(K, dt, rate_hz=cfg.slip.burst_rate_hz, mean_duration_s=cfg.slip.burst_duration_s,
                                    extra=cfg.slip.burst_extra, rng=np.random.default_rng(burst_ss))
    clutter_added: list[dict] = []
    if cfg.clutter.extra > 0:
        w, clutter_added = add_clutter(w, motion.poses[:, :2], count=cfg.clutter.extra, clearance_m=cfg.clutter.clearance_m,
                                       rng=np.random.default_rng(clutter_ss))

    # --- wheels, encoders, odometry
    car = SkidSteerCar(effective_half_track_m=cfg.track.effective_factor * cfg.track.nominal_half_track_m)
    vl, vr = car.wheel_ground_speeds(motion.v, motion.w)
    encoders = make_encoders(cfg, np.random.default_rng(slip_ss), wheel_extra)
    counts = encoders.counts(vl * dt, vr * dt, burst)  # (K+1) x 2
    odom_idx = np.arange(0, K + 1, every_odom)
    odom_poses, odom_delta = integrate_odometry(
        counts[odom_idx],
        counts_per_rev=cfg.encoders.counts_per_rev,
        nominal_radius_m=cfg.wheels.nominal_radius_m,
        nominal_half_track_m=cfg.track.nominal_half_track_m,
        model=cfg.odometry.model,
    )
    T_odom = every_odom * dt
    odom_stamps = stamps[odom_idx]  # counts read on the physics grid, stamped late / with jitter if so configured
    if cfg.odometry.stamp_lag_s > 0 or cfg.odometry.stamp_jitter_s > 0:
        odom_stamps = odom_stamps + stamp_offsets_ns(len(odom_idx), lag_s=cfg.odometry.stamp_lag_s, jitter_s=cfg.odometry.stamp_jitter_s,
                                                     period_s=T_odom, rng=np.random.default_rng(odom_stamp_ss))
    pose_cov = np.diag(np.asarray(cfg.odometry.pose_covariance_diagonal, float))
    twist_cov = np.diag(np.asarray(cfg.odometry.twist_covariance_diagonal, float))
    odom: list[OdomRecord] = []
    for i, k in enumerate(odom_idx):
        x, y, th = odom_poses[i]
        v, om = (odom_delta[i - 1] / T_odom) if i > 0 else (0.0, 0.0)
        odom.append(
            OdomRecord(
                stamp_ns=int(odom_stamps[i]),
                position=np.array([x, y, 0.0]),
                orientation=np.array([0.0, 0.0, np.sin(th / 2), np.cos(th / 2)]),
                linear_velocity=np.array([float(v), 0.0, 0.0]),
                angular_velocity=np.array([0.0, 0.0, float(om)]),
                pose_covariance=pose_cov.copy(),
                twist_covariance=twist_cov.copy(),
                frame_id=cfg.odometry.frame_id,
                child_frame_id=cfg.odometry.child_frame_id,
            )
        )

    # --- IMU: true angular rate and specific force at the IMU's position, in imu_link
    T_imu = _mount_matrix(cfg.mounting.imu)
    R_bi = T_imu[:3, :3]
    r_imu = T_imu[:3, 3]
    v_ext = np.concatenate([[0.0], motion.v, [0.0]])  # v_ext[k + 1] = v over step k
    w_ext = np.concatenate([[0.0], motion.w, [0.0]])
    imu_idx = np.arange(0, K + 1, every_imu)
    v_prev, v_next = v_ext[imu_idx], v_ext[imu_idx + 1]
    w_prev, w_next = w_ext[imu_idx], w_ext[imu_idx + 1]
    speed, rate = (v_prev + v_next) / 2, (w_prev + w_next) / 2
    a_tan, alpha = (v_next - v_prev) / dt, (w_next - w_prev) / dt
    g = cfg.accel.gravity_mps2
    f_base = np.stack(
        [
            a_tan - alpha * r_imu[1] - rate**2 * r_imu[0],
            speed * rate + alpha * r_imu[0] - rate**2 * r_imu[1],
            np.full_like(rate, g),
        ],
        axis=1,
    )  # n x 3 specific force at the IMU position, base_link axes
    omega_base = np.stack([np.zeros_like(rate), np.zeros_like(rate), rate], axis=1)
    imu_model = make_imu(cfg, np.random.default_rng(gyro_ss), np.random.default_rng(accel_ss), np.random.default_rng(bias_ss))
    gyro, accel, bg, ba = imu_model.measure(omega_base @ R_bi, f_base @ R_bi, every_imu * dt)
    gcov = np.eye(3) * imu_model.gyro_noise**2
    acov = np.eye(3) * imu_model.accel_noise**2
    imu = [
        ImuRecord(
            stamp_ns=int(stamps[k]),
            angular_velocity=gyro[i].copy(),
            linear_acceleration=accel[i].copy(),
            orientation=None,
            orientation_covariance=np.diag([-1.0, 0.0, 0.0]),
            angular_velocity_covariance=gcov.copy(),
            linear_acceleration_covariance=acov.copy(),
            frame_id=cfg.imu.frame_id,
        )
        for i, k in enumerate(imu_idx)
    ]

    # --- lidar: cast from the laser's true planar pose
    T_laser = _mount_matrix(cfg.mounting.lidar)
    lx, ly = T_laser[0, 3], T_laser[1, 3]
    lyaw = float(np.arctan2(T_laser[1, 0], T_laser[0, 0]))
    lidar = make_lidar(cfg, np.random.default_rng(lidar_ss))
    segments, circles = w.segments, w.circles
    scans: list[ScanRecord] = []
    scan_ks = np.arange(scan_phase, K + 1, every_scan)
    scan_stamps = stamps[scan_ks]  # the first beam's time, stamped late / with jitter if so configured
    if cfg.lidar.stamp_lag_s > 0 or cfg.lidar.stamp_jitter_s > 0:
        scan_stamps = scan_stamps + stamp_offsets_ns(len(scan_ks), lag_s=cfg.lidar.stamp_lag_s, jitter_s=cfg.lidar.stamp_jitter_s,
                                                     period_s=every_scan * dt, rng=np.random.default_rng(scan_stamp_ss))
    # a sweeping lidar: beam i is measured i * time_increment after the first (ROS LaserScan)
    beam_dt = 1.0 / cfg.lidar.rate_hz / cfg.lidar.beams if cfg.lidar.sweep else 0.0
    beam_offsets = beam_dt * np.arange(cfg.lidar.beams)
    for i_scan, k in enumerate(scan_ks):
        if cfg.lidar.sweep:
            x, y, th = arc_poses(motion, int(k), beam_offsets).T  # B each
        else:
            x, y, th = motion.poses[k]
        c, s = np.cos(th), np.sin(th)
        laser_pose = np.array([x + c * lx - s * ly, y + s * lx + c * ly, th + lyaw])
        ranges = lidar.measure_sweep(laser_pose.T, segments, circles) if cfg.lidar.sweep else lidar.measure(laser_pose, segments, circles)
        scans.append(
            ScanRecord(
                stamp_ns=int(scan_stamps[i_scan]),
                angle_min=lidar.angle_min,
                angle_increment=lidar.angle_increment,
                range_min=_f32(lidar.range_min),
                range_max=_f32(lidar.range_max),
                ranges=ranges,
                frame_id=cfg.lidar.frame_id,
                time_increment=_f32(beam_dt),
                scan_time=_f32(1.0 / cfg.lidar.rate_hz),
            )
        )

    gt_idx = np.arange(0, K + 1, every_gt)
    groundtruth = Trajectory.from_planar(stamps[gt_idx], motion.poses[gt_idx])
    extrinsics = {cfg.lidar.frame_id: T_laser, cfg.imu.frame_id: T_imu}
    truth = _truth_document(cfg, w, r.name, int(seed), stamps, imu_idx, bg, ba, imu_model, extrinsics, motion, wheel_extra)
    truth["sensors"] = profile
    truth["slip"]["bursts"] = bursts
    truth["stamps"] = {
        kind: {"lag_s": sec.stamp_lag_s, "jitter_s": sec.stamp_jitter_s,
               "meaning": "stamp = true sample time (a scan: its first beam) + lag + jitter"}
        for kind, sec in (("odometry", cfg.odometry), ("lidar", cfg.lidar))
    }
    truth["lidar"].update({"sweep": cfg.lidar.sweep, "time_increment_s": beam_dt})
    truth["clutter_added"] = clutter_added
    return SimResult(odom, imu, scans, groundtruth, truth, extrinsics)


def _truth_document(cfg, w, route, seed, stamps, imu_idx, bg, ba, imu_model, extrinsics, motion, wheel_extra=(0.0, 0.0)) -> dict:
    rl, rr = _true_radii(cfg, wheel_extra)
    rn = cfg.wheels.nominal_radius_m
    c = cfg.track.nominal_half_track_m
    b = cfg.track.effective_factor * c
    inv = rn / rl + rn / rr
    per_s = max(int(round(cfg.imu.rate_hz)), 1)  # bias samples at 1 Hz
    sel = np.arange(0, len(imu_idx), per_s)

    def mount(frame: str, T: np.ndarray, m: MountConfig) -> dict:
        return {
            "parent": "base_link",
            "child": frame,
            "xyz": [m.x, m.y, m.z],
            "rpy": [m.roll, m.pitch, m.yaw],
            "quat_xyzw": [float(v) for v in quat_from_matrix(T)],
        }

    return {
        "schema": TRUTH_SCHEMA,
        "fgloc_version": fgloc.__version__,
        "world": w.name,
        "route": route,
        "seed": seed,
        "start_stamp_ns": int(stamps[0]),
        "end_stamp_ns": int(stamps[-1]),
        "duration_s": float((stamps[-1] - stamps[0]) / NS_PER_S),
        "start_pose_map": [float(v) for v in motion.poses[0]],
        "path_length_m": float(np.abs(motion.v).sum() * motion.dt),
        "turned_rad": float(np.abs(motion.w).sum() * motion.dt),
        "standstill": {"start_s": motion.still_s[0], "end_s": motion.still_s[1],
                       "stops": [{"t_s": t, "duration_s": d} for t, d in motion.stops]},
        "frames": {"map": "map", "odom": cfg.odometry.frame_id, "base": cfg.odometry.child_frame_id,
                   "laser": cfg.lidar.frame_id, "imu": cfg.imu.frame_id},
        "topics": TOPICS,
        "rates_hz": {"physics": cfg.physics.rate_hz, "odometry": cfg.odometry.rate_hz, "imu": cfg.imu.rate_hz,
                     "lidar": cfg.lidar.rate_hz, "groundtruth": cfg.physics.groundtruth_rate_hz},
        "encoders": {"counts_per_rev": cfg.encoders.counts_per_rev},
        "wheels": {"nominal_radius_m": rn, "left_radius_m": rl, "right_radius_m": rr,
                   "left_error": cfg.wheels.left_error + wheel_extra[0], "right_error": cfg.wheels.right_error + wheel_extra[1]},
        "track": {"nominal_half_track_m": c, "effective_half_track_m": b, "effective_factor": cfg.track.effective_factor},
        "slip": {"sigma": cfg.slip.sigma, "applies_per": "wheel per physics step"},
        "odometry": {"model": cfg.odometry.model, "integrated_with": "nominal radius and half-track",
                     "linear_factor": 2.0 / inv, "angular_factor": 2.0 * c / (b * inv)},
        "gyro": {
            "noise_rad_s": imu_model.gyro_noise,
            "bias_init_rad_s": [float(v) for v in imu_model.gyro_bias_init],
            "bias_walk_rad_s_sqrt_s": imu_model.gyro_bias_walk,
            "bias_samples": {"stamp_ns": [int(stamps[imu_idx[i]]) for i in sel], "rad_s": bg[sel].tolist()},
        },
        "accel": {
            "noise_mps2": imu_model.accel_noise,
            "gravity_mps2": cfg.accel.gravity_mps2,
            "bias_init_mps2": [float(v) for v in imu_model.accel_bias_init],
            "bias_walk_mps2_sqrt_s": imu_model.accel_bias_walk,
            "bias_samples": {"stamp_ns": [int(stamps[imu_idx[i]]) for i in sel], "mps2": ba[sel].tolist()},
        },
        "lidar": {"beams": cfg.lidar.beams, "range_min_m": cfg.lidar.range_min_m, "range_max_m": cfg.lidar.range_max_m,
                  "noise_const_m": cfg.lidar.noise_const_m, "noise_rel": cfg.lidar.noise_rel, "dropout": cfg.lidar.dropout},
        "extrinsics": {
            cfg.lidar.frame_id: mount(cfg.lidar.frame_id, extrinsics[cfg.lidar.frame_id], cfg.mounting.lidar),
            cfg.imu.frame_id: mount(cfg.imu.frame_id, extrinsics[cfg.imu.frame_id], cfg.mounting.imu),
        },
        "config": cfg.model_dump(mode="json"),
    }


# ---------------------------------------------------------------- the outputs
def simulate(
    out_dir: str | Path,
    *,
    world: str = "office",
    route: str = "loop",
    seed: int = 0,
    storage: str = "sqlite3",
    config: SimConfig | None = None,
    overwrite: bool = False,
    sensors: str | None = None,
) -> SimResult:
    """Simulate one run and write OUT_DIR/{bag/, map.yaml, map.pgm, groundtruth.tum, truth.json}.

    Everything is written into a temporary folder beside OUT_DIR and renamed at the end, so a
    failure leaves no partial OUT_DIR. An existing non-empty OUT_DIR is refused unless
    `overwrite`."""
    out = Path(out_dir)
    if storage not in ("sqlite3", "mcap"):
        raise FglocError(f"storage must be sqlite3 or mcap, got {storage!r}")
    claim_folder(out, "simulate", replace=overwrite, legacy=_earlier_simulation)
    w = get_world(world)
    result = simulate_records(world=w, route=route, seed=seed, config=config, sensors=sensors)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    try:
        write_bag(tmp / "bag", result, storage=storage)
        write_map(world_map(w), tmp / "map.yaml")
        write_tum(result.groundtruth, tmp / "groundtruth.tum")
        (tmp / "truth.json").write_text(json.dumps(result.truth, indent=1) + "\n")
        os.chmod(tmp, 0o755)
        publish_folder(tmp, out, "simulate", marker=False)  # truth.json marks it (_earlier_simulation)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    result.out_dir = out
    result.bag = out / "bag"
    result.map_yaml, result.map_pgm = out / "map.yaml", out / "map.pgm"
    result.groundtruth_tum, result.truth_json = out / "groundtruth.tum", out / "truth.json"
    log.info("simulated %s/%s seed %d into %s", world, route, seed, out)
    return result


SIM_FILES = {"bag", "map.yaml", "map.pgm", "groundtruth.tum", "truth.json"}


def _earlier_simulation(folder: Path) -> bool:
    """A folder `simulate` wrote before its outputs carried a marker: only its own files, and
    its truth.json of the simulator's schema."""
    import json as _json

    names = {p.name for p in folder.iterdir()}
    if not names <= SIM_FILES or "truth.json" not in names:
        return False
    try:
        return str(_json.loads((folder / "truth.json").read_text()).get("schema", "")).startswith("fgloc.sim.truth/")
    except (OSError, ValueError, AttributeError):
        return False


def write_bag(
    path: Path, result: SimResult, *, storage: str = "sqlite3", topics: Mapping[str, str | None] | None = None
) -> Path:
    """Write the records of `result` as a ROS2 bag (/odom, /imu, /scan, /tf, /tf_static).

    `topics` renames topics by kind (scan, odom, imu, tf, tf_static); a kind mapped to None is
    left out (tests use this to make bags without /tf_static or with unusual topic names)."""
    names = {**TOPICS, **(topics or {})}
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    Vector3, Quaternion, Point = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"], T["geometry_msgs/msg/Point"]
    Pose, PoseCov = T["geometry_msgs/msg/Pose"], T["geometry_msgs/msg/PoseWithCovariance"]
    Twist, TwistCov = T["geometry_msgs/msg/Twist"], T["geometry_msgs/msg/TwistWithCovariance"]
    Transform, TransformStamped = T["geometry_msgs/msg/Transform"], T["geometry_msgs/msg/TransformStamped"]
    Odometry, Imu, LaserScan = T["nav_msgs/msg/Odometry"], T["sensor_msgs/msg/Imu"], T["sensor_msgs/msg/LaserScan"]
    TFMessage = T["tf2_msgs/msg/TFMessage"]

    def header(stamp_ns: int, frame: str):
        sec, nsec = divmod(int(stamp_ns), NS_PER_S)
        return Header(stamp=Time(sec=sec, nanosec=nsec), frame_id=frame)

    def vec(v) -> object:
        return Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def quat(q) -> object:
        return Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))

    def tf(stamp_ns: int, parent: str, child: str, xyz, q):
        return TransformStamped(header=header(stamp_ns, parent), child_frame_id=child,
                                transform=Transform(translation=vec(xyz), rotation=quat(q)))

    messages: list[tuple[int, int, str, object]] = []  # stamp, order, topic, message
    t_start = result.odom[0].stamp_ns if result.odom else result.groundtruth.stamps_ns[0]
    static = [tf(t_start, "base_link", frame, M[:3, 3], quat_from_matrix(M)) for frame, M in result.extrinsics.items()]
    messages.append((t_start, 0, names["tf_static"], TFMessage(transforms=static)))
    for rec in result.odom:
        pose = Pose(position=Point(x=float(rec.position[0]), y=float(rec.position[1]), z=float(rec.position[2])),
                    orientation=quat(rec.orientation))
        msg = Odometry(
            header=header(rec.stamp_ns, rec.frame_id),
            child_frame_id=rec.child_frame_id,
            pose=PoseCov(pose=pose, covariance=np.asarray(rec.pose_covariance, float).reshape(36)),
            twist=TwistCov(twist=Twist(linear=vec(rec.linear_velocity), angular=vec(rec.angular_velocity)),
                           covariance=np.asarray(rec.twist_covariance, float).reshape(36)),
        )
        messages.append((rec.stamp_ns, 1, names["odom"], msg))
        messages.append((rec.stamp_ns, 2, names["tf"], TFMessage(transforms=[
            tf(rec.stamp_ns, rec.frame_id, rec.child_frame_id, rec.position, rec.orientation)])))
    for rec in result.imu:
        msg = Imu(
            header=header(rec.stamp_ns, rec.frame_id),
            orientation=quat(rec.orientation if rec.orientation is not None else (0.0, 0.0, 0.0, 1.0)),
            orientation_covariance=np.asarray(rec.orientation_covariance, float).reshape(9),
            angular_velocity=vec(rec.angular_velocity),
            angular_velocity_covariance=np.asarray(rec.angular_velocity_covariance, float).reshape(9),
            linear_acceleration=vec(rec.linear_acceleration),
            linear_acceleration_covariance=np.asarray(rec.linear_acceleration_covariance, float).reshape(9),
        )
        messages.append((rec.stamp_ns, 3, names["imu"], msg))
    for rec in result.scans:
        n = len(rec.ranges)
        msg = LaserScan(
            header=header(rec.stamp_ns, rec.frame_id),
            angle_min=rec.angle_min,
            angle_max=_f32(rec.angle_min + (n - 1) * rec.angle_increment),
            angle_increment=rec.angle_increment,
            time_increment=rec.time_increment,
            scan_time=rec.scan_time,
            range_min=rec.range_min,
            range_max=rec.range_max,
            ranges=np.asarray(rec.ranges, dtype=np.float32),
            intensities=np.zeros(0, dtype=np.float32),
        )
        messages.append((rec.stamp_ns, 4, names["scan"], msg))
    messages.sort(key=lambda m: (m[0], m[1]))

    zero = QosTime(sec=0, nsec=0)
    latched = Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL,
                  zero, zero, QosLiveliness.AUTOMATIC, zero, False)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    kinds = {"tf_static": "tf2_msgs/msg/TFMessage", "odom": "nav_msgs/msg/Odometry",
             "tf": "tf2_msgs/msg/TFMessage", "imu": "sensor_msgs/msg/Imu", "scan": "sensor_msgs/msg/LaserScan"}
    msgtypes = {names[kind]: msgtype for kind, msgtype in kinds.items() if names[kind] is not None}
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        sensors = (getattr(result, "truth", None) or {}).get("sensors", "default")
        if sensors != "default":  # the default car's bags stay as they were
            writer.set_custom_data("fgloc.sim.sensors", str(sensors))
        conns = {}
        for topic, msgtype in msgtypes.items():
            qos = [latched] if topic == names["tf_static"] else []
            conns[topic] = writer.add_connection(topic, msgtype, typestore=ts, offered_qos_profiles=qos)
        for stamp, _, topic, msg in messages:
            if topic is not None:
                writer.write(conns[topic], stamp, ts.serialize_cdr(msg, msgtypes[topic]))
    return path
