"""Monte Carlo localization after nav2_amcl (`fgloc localize BAG --method mcl --map MAP.yaml`).

What AMCL does, with its parameter names and defaults (`fgloc.estimators.amcl_params`):

- motion: the odometry step since the last filter update, sampled per particle with the
  differential or omni model (alpha1..alpha5);
- sensor: the likelihood field (z_hit, z_rand, sigma_hit, laser_likelihood_max_dist) or the
  beam model, on every `step`-th beam (max_beams), endpoints through the laser's extrinsic
  (a yaw = pi mount just works), per-beam pz combined as 1 + sum(pz^3);
- the filter updates only once the odometry moved more than update_min_d / update_min_a (and at
  the first scan); resampling every resample_interval updates, KLD-adaptive
  (min/max_particles, pf_err, pf_z; 0.5 m x 0.5 m x 10 deg bins), low-variance by default
  (`resample_method: multinomial` samples as nav2's pf.c does); recovery particles uniform over
  free space with probability max(0, 1 - w_fast / w_slow) (recovery_alpha_slow / _fast);
- start: a Gaussian around the initial pose with nav2's covariance (0.5 m, 0.5 m, pi/12), or a
  uniform spread over the free cells with `--global`;
- output: at EVERY scan stamp, the pose map_T_odom * odom_T_base(stamp), where map_T_odom is
  set from the heaviest cluster's mean at each resampling (as AMCL's map -> odom TF), and the
  particle set's covariance (x, y, yaw in the 6 x 6).

The paper's variant (`odom_source: ekf`) uses an EKF of wheel odometry + IMU as the motion
input instead of the raw odometry (fgloc.estimators.ekf with its planar defaults).
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from typing import Callable

import numpy as np

from fgloc.config import InputConfig
from fgloc.errors import ConfigError, DataError
from fgloc.estimators.amcl_params import AmclParams, parse_amcl_params
from fgloc.estimators.base import Estimate, Estimator, OdometryBuffer
from fgloc.estimators.particles import (
    ClusterStats,
    beam_model_weights,
    blocking_field,
    cluster_stats,
    kld_sample_count,
    likelihood_field_weights,
    low_variance_indices,
    multinomial_indices,
    sample_differential,
    sample_omni,
    scan_beams,
    uniform_free_poses,
)
from fgloc.maps.field import DistanceField
from fgloc.maps.grid import OccupancyGrid
from fgloc.types import ImuRecord, OdomRecord, Record, ScanRecord, matrix_from_planar, planar_from_matrix

__all__ = ["DESCRIPTION", "MAP", "REQUIRES", "MonteCarloLocalization", "build", "config_input", "default_config", "dump_default_config",
           "parse_config"]

log = logging.getLogger(__name__)

DESCRIPTION = "Monte Carlo localization after nav2 AMCL (likelihood field or beam model, KLD sampling)"
REQUIRES = ("odom", "scan")
MAP = "required"


def _angle_diff(a: float, b: float) -> float:
    return (a - b + math.pi) % (2 * math.pi) - math.pi


class MonteCarloLocalization(Estimator):
    """AMCL's particle filter behind the streaming API (see the module docstring).

    `extrinsic(frame)` gives the 4 x 4 pose of a laser frame in base_link. `filter_update_ms`
    holds the time of each filter update (motion + sensor + resampling), the latency AMCL
    users quote."""

    name = "mcl"

    def __init__(
        self,
        grid: OccupancyGrid,
        params: AmclParams,
        *,
        extrinsic: Callable[[str], np.ndarray],
        initial_pose: tuple[float, float, float] | None = None,
        global_start: bool = False,
        seed: int | None = None,
        motion_poses: dict[int, tuple[np.ndarray, np.ndarray]] | None = None,
    ) -> None:
        if initial_pose is None and not global_start:
            raise ConfigError("mcl needs a start: --initial-pose X Y YAW, --global, or set_initial_pose in the AMCL config")
        self.grid = grid
        self.params = params
        self._extrinsic = extrinsic
        self._laser_in_base: dict[str, np.ndarray] = {}
        seed = params.random_seed if seed is None else seed
        self.rng = np.random.default_rng(max(seed, 0))
        self.field = DistanceField(grid, max_distance_m=params.laser_likelihood_max_dist)
        self._blocking = blocking_field(grid) if params.laser_model_type == "beam" else None
        self._free_cells = np.argwhere(grid.free)
        if not len(self._free_cells):
            raise DataError("the map has no free cells")
        self._odom = OdometryBuffer()
        self._motion_poses = motion_poses  # odometry stamp -> (position, quaternion) replacing the odometry's
        self._pending: deque[ScanRecord] = deque()
        self.initial_pose = initial_pose
        self.global_start = global_start
        self.alphas = (params.alpha1, params.alpha2, params.alpha3, params.alpha4, params.alpha5)
        self._sample_motion = sample_omni if params.motion_model == "omnidirectional" else sample_differential
        n = params.max_particles
        if global_start:
            self.particles = uniform_free_poses(grid, n, self.rng, self._free_cells)
        else:
            x, y, yaw = initial_pose  # type: ignore[misc]
            sd = np.sqrt(params.initial_cov)
            self.particles = np.array([x, y, yaw]) + self.rng.standard_normal((n, 3)) * sd
            self.particles[:, 2] = (self.particles[:, 2] + np.pi) % (2 * np.pi) - np.pi
        self.weights = np.full(n, 1.0 / n)
        self.w_slow = 0.0
        self.w_fast = 0.0
        self.stats: ClusterStats = cluster_stats(self.particles, self.weights)
        self._pf_odom: np.ndarray | None = None  # odometry (x, y, yaw) at the last filter update
        self._resample_count = 0
        self._map_T_odom: np.ndarray | None = None
        self._cov6 = np.zeros((6, 6))
        self.filter_update_ms: list[float] = []
        self.particle_counts: list[int] = []
        self.snapshot_every = 10  # filter updates between particle cloud snapshots (diagnostics())
        self.snapshot_max_particles = 300  # particles kept per snapshot (an evenly strided subset)
        self._snapshots: list[dict] = []
        if params.do_beamskip:
            log.warning("do_beamskip is not implemented; all sampled beams are used")

    # ------------------------------------------------------------------ streaming API

    def uses(self, record: Record) -> bool:
        return isinstance(record, (OdomRecord, ScanRecord))

    def feed(self, record: Record) -> list[Estimate]:
        if isinstance(record, OdomRecord):
            if self._motion_poses is not None:
                if record.stamp_ns not in self._motion_poses:
                    return []
                self._odom.add(record.stamp_ns, *self._motion_poses[record.stamp_ns])
            else:
                self._odom.add(record.stamp_ns, record.position, record.orientation)
        elif isinstance(record, ScanRecord):
            self._pending.append(record)
        else:
            return []
        out = []
        while self._pending and self._odom.covers(self._pending[0].stamp_ns):
            out.extend(self._on_scan(self._pending.popleft()))
        return out

    def finish(self) -> list[Estimate]:
        out = []
        if len(self._odom):
            while self._pending:  # beyond the last odometry: held / extrapolated by the buffer
                out.extend(self._on_scan(self._pending.popleft()))
        self._pending.clear()
        return out

    # ------------------------------------------------------------------ the filter

    def _laser(self, frame: str) -> np.ndarray:
        if frame not in self._laser_in_base:
            try:
                self._laser_in_base[frame] = np.asarray(self._extrinsic(frame), dtype=float)
            except KeyError as err:
                raise DataError(
                    f"no transform from base_link to the scan frame {frame!r}; give it with "
                    f"--static-tf base_link {frame} X Y Z ROLL PITCH YAW"
                ) from err
        return self._laser_in_base[frame]

    def _on_scan(self, scan: ScanRecord) -> list[Estimate]:
        odom_T_base = self._odom.pose_at(scan.stamp_ns)
        pose = planar_from_matrix(odom_T_base)
        resampled = False
        if self._pf_odom is None:  # the first scan: sensor update without motion, as AMCL
            t0 = time.perf_counter()
            self._pf_odom = pose
            resampled = self._update(scan, pose)
            self.filter_update_ms.append((time.perf_counter() - t0) * 1e3)
            self._snapshot(scan.stamp_ns)
        else:
            delta = np.array([pose[0] - self._pf_odom[0], pose[1] - self._pf_odom[1], _angle_diff(pose[2], self._pf_odom[2])])
            p = self.params
            if abs(delta[0]) > p.update_min_d or abs(delta[1]) > p.update_min_d or abs(delta[2]) > p.update_min_a:
                t0 = time.perf_counter()
                self.particles = self._sample_motion(self.particles, delta, float(self._pf_odom[2]), self.alphas, self.rng)
                self._pf_odom = pose
                resampled = self._update(scan, pose)
                self.filter_update_ms.append((time.perf_counter() - t0) * 1e3)
                self._snapshot(scan.stamp_ns)
        if resampled or self._map_T_odom is None:
            mean = self.stats.best_mean
            self._map_T_odom = matrix_from_planar(*mean) @ np.linalg.inv(odom_T_base)
            cov = self.stats.set_cov
            self._cov6 = np.zeros((6, 6))
            self._cov6[:2, :2] = cov[:2, :2]
            self._cov6[5, 5] = cov[2, 2]
        return [Estimate(scan.stamp_ns, self._map_T_odom @ odom_T_base, self._cov6.copy())]

    def _update(self, scan: ScanRecord, pose: np.ndarray) -> bool:
        """Sensor update, then resampling every resample_interval updates; True if resampled."""
        if self._sensor_update(scan):
            self._resample_count += 1
            if self._resample_count % self.params.resample_interval == 0:
                self._resample()
                return True
        return False

    def _sensor_update(self, scan: ScanRecord) -> bool:
        p = self.params
        if p.max_beams < 2 or not len(scan.ranges):
            return False
        range_max = min(scan.range_max, p.laser_max_range) if p.laser_max_range > 0 else scan.range_max
        range_min = max(scan.range_min, p.laser_min_range) if p.laser_min_range > 0 else scan.range_min
        if not range_max > 0:
            return False
        ranges, directions, origin, range_max = scan_beams(
            scan.ranges, scan.angles, range_min, range_max, p.max_beams, self._laser(scan.frame_id)
        )
        if p.laser_model_type == "beam":
            factor = beam_model_weights(
                self.particles, self.grid, self._blocking, ranges, directions, origin, range_max,
                z_hit=p.z_hit, z_short=p.z_short, z_max=p.z_max, z_rand=p.z_rand,
                sigma_hit=p.sigma_hit, lambda_short=p.lambda_short,
            )
        else:  # likelihood_field (likelihood_field_prob without beam skipping is the same field)
            factor = likelihood_field_weights(
                self.particles, self.field, ranges, directions, origin, range_max,
                z_hit=p.z_hit, z_rand=p.z_rand, sigma_hit=p.sigma_hit,
            )
        weights = self.weights * factor
        total = float(weights.sum())
        if total > 0.0:
            w_avg = total / len(weights)
            self.weights = weights / total
            self.w_slow = w_avg if self.w_slow == 0.0 else self.w_slow + p.recovery_alpha_slow * (w_avg - self.w_slow)
            self.w_fast = w_avg if self.w_fast == 0.0 else self.w_fast + p.recovery_alpha_fast * (w_avg - self.w_fast)
        else:
            self.weights = np.full(len(weights), 1.0 / len(weights))
        return True

    def _resample(self) -> None:
        p = self.params
        w_diff = max(0.0, 1.0 - self.w_fast / self.w_slow) if self.w_slow > 0 else 0.0
        n_max = p.max_particles
        kld = dict(pf_err=p.pf_err, pf_z=p.pf_z, min_particles=p.min_particles, max_particles=n_max)

        def draw(count: int, low_variance: bool) -> np.ndarray:
            if low_variance:
                idx = low_variance_indices(self.weights, count, self.rng)
                new = self.particles[idx[self.rng.permutation(count)]]
            else:
                new = self.particles[multinomial_indices(self.weights, count, self.rng)]
            if w_diff > 0.0:
                rand = self.rng.random(count) < w_diff
                if rand.any():
                    new[rand] = uniform_free_poses(self.grid, int(rand.sum()), self.rng, self._free_cells)
            return new

        low_variance = p.resample_method == "low_variance"
        candidates = draw(n_max, low_variance)  # in draw order, as nav2's loop adds them
        count = kld_sample_count(candidates, **kld)
        new = candidates[:count] if not low_variance else draw(count, True)
        if w_diff > 0.0:
            self.w_slow = self.w_fast = 0.0
        self.particles = new
        self.weights = np.full(count, 1.0 / count)
        self.particle_counts.append(count)
        self.stats = cluster_stats(self.particles, self.weights)

    def _snapshot(self, stamp_ns: int) -> None:
        """Keep the particle cloud after every `snapshot_every`-th filter update (outside the
        timed section; an evenly strided subset of at most `snapshot_max_particles`, with their weights)."""
        if (len(self.filter_update_ms) - 1) % self.snapshot_every:
            return
        n = len(self.particles)
        # an evenly strided subset: no draw from the filter's random stream
        keep = slice(None) if n <= self.snapshot_max_particles else np.linspace(0, n - 1, self.snapshot_max_particles).astype(int)
        cloud = self.particles[keep]  # k x 3
        self._snapshots.append({
            "stamp_ns": int(stamp_ns), "particles": n,
            "x": cloud[:, 0].copy(), "y": cloud[:, 1].copy(), "yaw": cloud[:, 2].copy(),
            "weight": self.weights[keep].copy(),
        })

    def diagnostics(self) -> dict:
        """`particle_snapshots`: every `snapshot_every`-th filter update's cloud (stamp_ns, the
        cloud's size, x / y / yaw / weight arrays of a subset)."""
        return {"particle_snapshots": list(self._snapshots), "snapshot_every": self.snapshot_every}

    def config_in_effect(self) -> dict:
        ms = np.asarray(self.filter_update_ms) if self.filter_update_ms else np.zeros(1)
        return {
            "method": "mcl",
            "amcl": self.params.model_dump(mode="json"),
            "initial_pose": self.initial_pose,
            "global_start": self.global_start,
            "filter_updates": len(self.filter_update_ms),
            "median_filter_update_ms": float(np.median(ms)),
            "p99_filter_update_ms": float(np.percentile(ms, 99)),
            "mean_particles": float(np.mean(self.particle_counts)) if self.particle_counts else float(self.params.max_particles),
        }


def default_config() -> AmclParams:
    """nav2's defaults."""
    return AmclParams()


def parse_config(doc, source) -> AmclParams:
    """A loaded nav2 AMCL parameter file (or ROS 1 amcl names)."""
    return parse_amcl_params(doc, source)


def dump_default_config() -> str:
    """mcl's --config defaults as a nav2 AMCL parameter file (`fgloc dump-config --method mcl`)."""
    import yaml

    params = AmclParams().model_dump(mode="json", exclude_none=True)
    header = "# fgloc MCL defaults as a nav2 AMCL parameter file (fgloc dump-config --method mcl)\n"
    return header + yaml.safe_dump({"amcl": {"ros__parameters": params}}, sort_keys=False, width=200)


def config_input(cfg: AmclParams) -> InputConfig:
    """Topics the AMCL parameters name (scan_topic "scan" is the bag's /scan)."""

    def topic(name: str | None) -> str | None:
        return None if name is None else (name if name.startswith("/") else "/" + name)

    return InputConfig(scan_topic=topic(cfg.scan_topic), odom_topic=topic(cfg.odom_topic), imu_topic=topic(cfg.imu_topic))


def build(sensor_log, cfg: AmclParams, options) -> MonteCarloLocalization:
    if options.grid is None:
        raise ConfigError("mcl needs a map (--map MAP.yaml)")
    if not sensor_log.odom:
        raise DataError("mcl needs odometry and the log has none", sensor_log.source)
    if not sensor_log.scans:
        raise DataError("mcl needs laser scans and the log has none", sensor_log.source)
    initial = options.initial_pose
    if initial is None and not options.global_start and cfg.set_initial_pose:
        initial = (cfg.initial_pose.x, cfg.initial_pose.y, cfg.initial_pose.yaw)
    motion_poses = _ekf_motion_poses(sensor_log) if cfg.odom_source == "ekf" else None
    return MonteCarloLocalization(
        options.grid, cfg, extrinsic=sensor_log.extrinsic, initial_pose=initial, global_start=options.global_start,
        motion_poses=motion_poses,
    )


def _ekf_motion_poses(sensor_log) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """The paper's variant: the motion input is the EKF of odometry + IMU
    (fgloc.estimators.ekf with its planar defaults), evaluated at each odometry stamp in the
    odom frame. The EKF is causal, so this equals running it alongside the filter."""
    import dataclasses

    from fgloc.estimators import MethodOptions, run_estimator
    from fgloc.estimators import ekf

    if not sensor_log.imu:
        log.warning("%s: odom_source ekf without IMU records: the EKF runs on odometry alone", sensor_log.source)
    odom_only = dataclasses.replace(sensor_log, scans=[])
    estimator = ekf.build(odom_only, ekf.default_config(), MethodOptions())
    traj = run_estimator(estimator, odom_only.records()).trajectory
    from fgloc.types import quat_from_matrix

    poses = {int(t): (T[:3, 3].copy(), quat_from_matrix(T)) for t, T in zip(traj.stamps_ns, traj.poses)}
    if not poses:
        raise DataError("odom_source ekf: the EKF gave no poses", sensor_log.source)
    return poses
