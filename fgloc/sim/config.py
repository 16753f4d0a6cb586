"""Simulator configuration: the paper's car with DESIGN.md's default sensor errors.

One nested pydantic section per part; every field has a default and says what it means.
Core classes (`SkidSteerCar`, `Encoders`, `ImuModel`, `LidarModel`) never see this object:
`fgloc.sim.scenario` turns it into plain constructor arguments.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

__all__ = [
    "AccelConfig",
    "ClutterConfig",
    "ControllerConfig",
    "EncoderConfig",
    "GyroConfig",
    "ImuConfig",
    "LidarConfig",
    "MountConfig",
    "MountingConfig",
    "OdometryConfig",
    "PhysicsConfig",
    "SimConfig",
    "SlipConfig",
    "TrackConfig",
    "WheelConfig",
]


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid")


class EncoderConfig(_Section):
    counts_per_rev: int = Field(1560, gt=0)  # encoder counts per wheel revolution (13 PPR x 30:1 x 4)


class WheelConfig(_Section):
    nominal_radius_m: float = Field(0.0325, gt=0)  # wheel radius the odometry integrates with
    left_error: float = 0.004  # true left radius = nominal * (1 + left_error)
    right_error: float = -0.002  # true right radius = nominal * (1 + right_error)
    error_spread: float = Field(0.0, ge=0, le=0.2)  # plus a per-run error uniform in +-this per wheel, from the seed


class TrackConfig(_Section):
    nominal_half_track_m: float = Field(0.085, gt=0)  # half track c the odometry integrates with
    effective_factor: float = Field(1.15, gt=0)  # true (skid-steer) effective half-track = factor * c


class SlipConfig(_Section):
    sigma: float = Field(0.01, ge=0)  # multiplicative wheel-rotation noise, per wheel per physics step
    burst_rate_hz: float = Field(0.0, ge=0)  # slip bursts (a wheel spins or skids) start at this mean rate (Poisson)
    burst_duration_s: float = Field(0.5, gt=0)  # mean burst length (exponential, at least one physics step)
    burst_extra: float = Field(0.15, ge=0, le=1)  # a burst's wheel turns (1 + u) x its ground distance, |u| uniform in [this / 2, this], either sign


class OdometryConfig(_Section):
    rate_hz: float = Field(20.0, gt=0)  # nav_msgs/Odometry rate (must divide physics.rate_hz)
    model: str = Field("midpoint", pattern="^(midpoint|arc)$")  # integration of each tick interval
    pose_covariance_diagonal: list[float] = [1e-3, 1e-3, 1e6, 1e6, 1e6, 1e-2]  # x y z r p y (diff_drive style)
    twist_covariance_diagonal: list[float] = [1e-3, 1e-3, 1e6, 1e6, 1e6, 1e-2]  # vx vy vz wx wy wz
    frame_id: str = "odom"  # parent frame of the odometry pose
    child_frame_id: str = "base_link"  # frame of the twist
    stamp_lag_s: float = Field(0.0, ge=0, le=0.5)  # each message is stamped this much after the counts were read
    stamp_jitter_s: float = Field(0.0, ge=0, le=0.02)  # plus Gaussian jitter of this std (clipped to +-3 std)


class GyroConfig(_Section):
    noise_dps: float = Field(0.3, ge=0)  # white noise std per sample, deg/s
    bias_init_dps: list[float] = [0.3, -0.3, 0.3]  # initial bias per axis x y z, deg/s
    bias_walk_dps_sqrt_s: float = Field(0.002, ge=0)  # bias random walk, deg/s per sqrt(s)


class AccelConfig(_Section):
    noise_mps2: float = Field(0.04, ge=0)  # white noise std per sample, m/s^2
    bias_max_mps2: float = Field(0.1, ge=0)  # initial bias drawn uniformly in +-this per axis, m/s^2
    bias_walk_mps2_sqrt_s: float = Field(0.0005, ge=0)  # bias random walk, m/s^2 per sqrt(s)
    gravity_mps2: float = Field(9.80665, gt=0)  # gravity magnitude (specific force +g up at rest)


class ImuConfig(_Section):
    rate_hz: float = Field(100.0, gt=0)  # sensor_msgs/Imu rate (must divide physics.rate_hz)
    frame_id: str = "imu_link"  # frame of the IMU messages


class LidarConfig(_Section):
    rate_hz: float = Field(10.0, gt=0)  # scans per second (must divide physics.rate_hz)
    beams: int = Field(800, ge=4)  # beams per 360 deg scan; angle_min = -pi, increment = 2 pi / beams
    range_min_m: float = Field(0.15, gt=0)  # shorter returns are reported as inf
    range_max_m: float = Field(12.0, gt=0)  # longer returns (and no hit) are reported as inf
    noise_const_m: float = Field(0.004, ge=0)  # range noise std = const + rel * range
    noise_rel: float = Field(0.01, ge=0)  # range noise std share of the range
    dropout: float = Field(0.03, ge=0, le=1)  # share of beams reported as inf at random
    frame_id: str = "laser"  # frame of the scans
    phase_s: float = Field(0.035, ge=0)  # first scan this long after the start (multiple of a physics step)
    sweep: bool = False  # each beam cast from the pose at its own time (time_increment = 1 / rate / beams); else all at the stamp
    stamp_lag_s: float = Field(0.0, ge=0, le=0.5)  # the scan stamp is this much after its first beam
    stamp_jitter_s: float = Field(0.0, ge=0, le=0.02)  # plus Gaussian jitter of this std (clipped to +-3 std)


class ClutterConfig(_Section):
    extra: int = Field(0, ge=0, le=200)  # unmapped objects (boxes, bins, legs) added per run at random, from the seed
    clearance_m: float = Field(0.35, ge=0.15)  # an added object keeps this far from the robot's true path


class MountConfig(_Section):
    x: float = 0.0  # metres ahead of base_link
    y: float = 0.0  # metres left of base_link
    z: float = 0.0  # metres above base_link
    roll: float = 0.0  # radians
    pitch: float = 0.0  # radians
    yaw: float = 0.0  # radians


class MountingConfig(_Section):
    lidar: MountConfig = MountConfig(x=0.06, z=0.12, yaw=3.141592653589793)  # base_link -> laser (backwards)
    imu: MountConfig = MountConfig(x=0.01, y=-0.005, z=0.03)  # base_link -> imu_link, near the centre


class ControllerConfig(_Section):
    max_speed_mps: float = Field(0.4, gt=0)  # pure-pursuit cruise speed
    max_accel_mps2: float = Field(0.3, gt=0)  # linear acceleration limit
    max_yaw_rate_rps: float = Field(1.0, gt=0)  # yaw-rate limit
    max_yaw_accel_rps2: float = Field(1.5, gt=0)  # yaw acceleration limit
    max_lateral_accel_mps2: float = Field(0.25, gt=0)  # speed limit on curves: v^2 kappa <= this
    lookahead_m: float = Field(0.35, gt=0)  # pure-pursuit lookahead distance
    calib_speed_mps: float = Field(0.2, gt=0)  # cruise speed of the calib-1m run
    calib_yaw_rate_rps: float = Field(0.6, gt=0)  # cruise yaw rate of calib-360 and in-place turns
    standstill_s: float = Field(1.0, ge=0)  # the car stands still this long before and after a route
    standstill_max_s: float = Field(0.0, ge=0)  # > standstill_s: each of the two drawn log-uniform in [standstill_s, this] per seed
    stops_per_m: float = Field(0.0, ge=0)  # stops along a followed path (Poisson in distance; people, doors), per metre
    stop_median_s: float = Field(1.5, gt=0)  # a stop's duration: log-normal with this median ...
    stop_sigma_ln: float = Field(1.0, ge=0)  # ... and this std of its log, clipped to [0.5, 40] s


class PhysicsConfig(_Section):
    rate_hz: float = Field(200.0, gt=0)  # internal simulation rate; sensor rates must divide it
    start_stamp_ns: int = 1_700_000_000_123_456_789  # stamp of the first physics step (ns)
    groundtruth_rate_hz: float = Field(50.0, gt=0)  # ground-truth TUM rate


class SimConfig(_Section):
    encoders: EncoderConfig = EncoderConfig()
    wheels: WheelConfig = WheelConfig()
    track: TrackConfig = TrackConfig()
    slip: SlipConfig = SlipConfig()
    odometry: OdometryConfig = OdometryConfig()
    gyro: GyroConfig = GyroConfig()
    accel: AccelConfig = AccelConfig()
    imu: ImuConfig = ImuConfig()
    lidar: LidarConfig = LidarConfig()
    mounting: MountingConfig = MountingConfig()
    clutter: ClutterConfig = ClutterConfig()
    controller: ControllerConfig = ControllerConfig()
    physics: PhysicsConfig = PhysicsConfig()
