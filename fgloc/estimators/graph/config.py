"""The `graph` config section of `--method fg` (defaults with their meaning)."""

from __future__ import annotations

from pathlib import Path
from typing import Literal, Union

from pydantic import BaseModel, ConfigDict, Field

__all__ = ["FgConfig", "GraphConfig", "ImuCheck", "ImuNoise", "LidarOdomConfig", "OdomScaleConfig", "RecoveryConfig", "TimeOffsetConfig", "load_fg_config"]


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid")


class OdomNoise(_Section):
    """Wheel odometry as a random walk (as AMCL's alpha1..4 and robot_localization's process
    noise): each increment's variance grows linearly with the distance and the angle it covers,
    so the noise summed over a path does not depend on the odometry rate; a floor per step
    (encoder tick quantisation, stamp jitter); a robust kernel for steps the scans contradict
    (slip, a wheel that spun: the wheels lied)."""

    along_var_per_m: float = 1e-4  # m^2 of along-track variance per m driven (1 cm sigma after 1 m: radius error, tread)
    cross_var_per_m: float = 1e-5  # m^2 of sideways variance per m driven (a wheeled base does not strafe)
    trans_var_per_rad: float = 2e-5  # m^2 of translation variance per rad turned (skid-steer scrub)
    yaw_var_per_rad: float = 0.005  # rad^2 of yaw variance per rad turned (0.07 rad after 1 rad: a skid-steer track)
    yaw_var_per_m: float = 3e-4  # rad^2 of yaw variance per m driven (unequal wheel radii turn a straight drive)
    tick_m: float = 0.0005  # wheel travel per encoder tick: the translation sigma of a step is at least tick / sqrt(6)
    min_sigma_m: float = 0.0005  # floor of the translation sigma per step (stamp jitter, quantisation)
    min_sigma_rad: float = 0.001  # floor of the yaw sigma per step
    robust_k: float = 3.0  # Huber threshold (whitened) of the odometry factor: a step the scans contradict is down-weighted (0: Gaussian)


class OdomScaleConfig(_Section):
    """The wheel odometry's distance and turn scales, estimated online from the scan-to-map
    matches and applied to every odometry increment (graph/odom_scale.py): a wheel radius off by
    e reports distances 1 / (1 + e) of the true ones, a skid-steer track reports turns too large."""

    enabled: bool = True
    prior_sigma: float = 0.02  # sigma of the distance scale's prior (1): radius errors of a few per cent
    walk_var_per_m: float = 1e-7  # variance per m driven of the distance scale's random walk (tyre wear, load)
    max_dev: float = 0.05  # the distance scale stays within 1 +- this
    turn_prior_sigma: float = 0.2  # sigma of the turn scale's prior (1): skid-steer tracks over-report turns by 10-50 %
    turn_walk_var_per_rad: float = 1e-5  # variance per rad turned of the turn scale's random walk (floor, load)
    # the turn scale stays within 1 +- this; 0 (default): not estimated. With a gyro (the default
    # with an IMU) the gyro sets the heading and the turn scale changed nothing measured; without
    # one, on a real differential-drive robot it cost rotation accuracy (docs/odometry.md)
    turn_max_dev: float = 0.0
    baseline_m: float = 1.0  # a measurement spans this much odometry distance ...
    baseline_rad: float = 0.5  # ... or this much turn (and only a turn this large measures the turn scale)
    straight_max_rad: float = 0.1  # a stretch ends when the odometry turns more than this (the distance scale is measured on straights)
    random_var_per_m: float = 1e-5  # m^2 per m: the odometry's random walk along the track once its scale is taken out (slip, ticks)
    lag_sigma_s: float = 0.2  # prior sigma of the scans' stamp offset the distance fit takes with a speed term (0: no such term)
    gate: float = 4.0  # innovation gate (sigmas): a slip burst or a wrong match is not taken


class MatchConfig(_Section):
    backend: Literal["field", "icp", "kiss"] = "field"  # scan-to-map registration back end
    # scan points used per match (evenly thinned). More points give more along-track information
    # in rooms, but where the matches already claim too little along-track variance (corridors)
    # they make it worse (benchmarks/harsh.md)
    max_points: int = 200
    # a beam that the map, cast from the predicted pose, ends beyond range_max x (1 - this) is not
    # matched: near the range limit only the returns measured short survive, so they are biased
    # short (graph/range_limit.py; 0.03 = 3 sigma of a range noise of 1 % of the range). Off (0)
    # by default: on the harsh corridor it removes the jumps at the range limit but the corridor's
    # ATE, set by the odometry scale's dead reckoning, got worse on 3 of 4 runs (docs/odometry.md)
    range_max_margin: float = 0.0
    iterations: int = 4  # Gauss-Newton steps at most (early exit below 1e-4)
    max_distance_m: float = 0.25  # points farther from the map are clutter (not inliers)
    huber_m: float = 0.03  # Huber threshold of the registration residuals
    covariance_scale: float = 0.9  # inflation of the sandwich covariance x beam-correlation factor
    sandwich: bool = True  # covariance H^-1 (sum w^2 r^2 J J^T) H^-1 (per-point residuals) instead of H^-1 times one pooled variance
    beam_correlation: bool = True  # inflate by n / n_eff from the lag-1 autocorrelation of the residuals along the scan (all directions alike)
    # the weakest direction of a match (along a corridor, along the track when only the far end
    # walls fix it) takes the variance of the M-estimator sandwich whose bread is the Huber
    # curvature (only points inside huber_m count; the far, noisy returns that alone fix that
    # direction lie mostly beyond it), when larger: honest along-track sigmas (docs/odometry.md),
    # (a direction without such points is bounded at 4x the Gauss-Newton-weight variance)
    huber_curvature: bool = True
    # redescending weights: a point farther from the map than redescend_m + redescend_per_m x
    # its range has no pull on the match (Tukey's biweight on top of Huber, fgloc.match.field
    # outlier_cuts): a moved surface seen by many points cannot drag the match onto the stale
    # map's copy of it. configs/fg_redescend.yaml: 0.08 + 0.04 / m, 4 x a point's expected
    # residual (2 cm: the map's cells, the deskew; 1 % of the range: range noise). Off by default
    # (redescend_m 0: Huber alone, every point within max_distance_m pulls): with it on the
    # innovation gate can miss a kidnapping, and a real log's error grew (benchmarks/harsh.md)
    redescend_m: float = 0.0
    redescend_per_m: float = 0.04
    # with the cut on: a match that keeps fewer than this share of its near-map points (within
    # max_distance_m) within their cuts is redone with Huber alone (a guess off by more than the
    # cut: a kidnapping; fgloc.match.field FieldMatcher.match). 0: off. 0.5 did not make the cut
    # fit for the real mit-csail log (docs/odometry.md)
    redescend_min_share: float = 0.0
    floor_sigma_m: float = 0.0  # added in quadrature to the x, y sigmas of a match
    floor_sigma_rad: float = 0.0  # added in quadrature to the yaw sigma of a match
    min_fitness: float = 0.5  # share of inlier points below which a match is dropped
    min_eigenvalue: float = 0.02  # per-point information below which a match is degenerate
    # a degenerate match (a featureless corridor: two parallel walls) enters the graph as a
    # partial factor: its correction along the weak eigenvector is removed and that direction
    # gets sigma partial_weak_sigma (the walls still fix heading and the across-corridor offset);
    # 0 drops degenerate matches. After degenerate_degraded_after degenerate matches in a row
    # the status is degraded (the along-corridor position is dead-reckoned)
    partial_weak_sigma: float = 10.0
    degenerate_degraded_after: int = 10
    robust_k: float = 1.345  # Huber kernel of the scan-to-map factor (whitened units)
    # innovation gate: a match is rejected when its pose disagrees with the prediction (last
    # estimate + odometry) beyond gate_chi2 (Mahalanobis^2, 3 dof, prediction + match covariance)
    # AND by more than gate_min_m / gate_min_deg, unless it fits as well as the recent matches
    # (local_fitness_ratio; real odometry errs beyond its model in turns) (a wrong local minimum
    # after kidnapping passes min_fitness in a room full of walls, but jumps away from the
    # prediction and fits worse than usual); 0 disables
    gate_chi2: float = 25.0
    gate_min_m: float = 0.15
    gate_min_deg: float = 5.0
    # a match that passes the gate by fitting as well as usual is believed over the odometry:
    # that step's odometry sigmas are scaled by sqrt(chi2) (odometry that runs ahead of the
    # scans would otherwise hold the graph and let it slide out of the matcher's basin)
    odom_outlier: bool = True
    # a sudden drop: a match fitting below drop_ratio x the median of the last drop_window
    # accepted matches is rejected as a fitness failure (local search from the second; the pose
    # is lost after recovery.lost_after): a robot carried off, or a slide into a neighbouring
    # minimum. A gradual decline follows the median; 0 disables
    drop_ratio: float = 0.7
    drop_window: int = 10
    # local search: from the second failed match in a row, a correlative search around the
    # prediction (3 sigma, within local_search_min_* and local_search_*), accepted at
    # local_fitness_ratio x the median fitness of the recent accepted matches; 0 disables
    local_search_m: float = 0.6
    local_search_deg: float = 20.0
    local_search_min_m: float = 0.3
    local_search_min_deg: float = 6.0
    local_search_step_m: float = 0.05
    local_fitness_ratio: float = 0.9
    # a scan taken while turning faster than this is smeared (no motion compensation): its failed
    # match does not count towards recovery.lost_after
    fast_rotation_rad_s: float = 1.0


class RecoveryConfig(_Section):
    """How fg finds its pose when it has none (a global start) or may be wrong (a kidnapping):
    candidate poses are held in one set, compared by one likelihood of the scan accumulated along
    the drive, and the graph follows the one that beats every other by `ratio` (graph/supervisor.py)."""

    lost_after: int = 5  # consecutive failed scan matches after which the pose is lost and the map is searched
    gap_s: float = 1.0  # a gap in the scans longer than this puts the pose in doubt (the robot may have been moved)
    particles: int = 15000  # particles of the filter spread over the free space once the pose is lost
    hypotheses: int = 5  # candidate poses held and compared at most, the tracked one included
    search_s: float = 1.0  # period of the whole-map scan search with no pose (0: none); doubled after each search while a pose in doubt still matches every scan (graph/search_schedule.py)
    search_positions: int = 2000  # lattice positions of the whole-map search at most (its spacing follows)
    search_yaw_deg: float = 5.0  # yaw step of the whole-map search
    local_m: float = 1.5  # half-width of the window searched around a proposed pose before its scan match
    sigma_m: float = 0.1  # spread of a return around its wall in the scan likelihood
    p_rand: float = 0.05  # likelihood of a return the map does not explain (clutter, people)
    p_through: float = 0.0025  # likelihood of a return the map puts behind a mapped wall
    ratio: float = 1.0  # log-likelihood ratio (mean per beam, summed over scans taken 2 sigma_m of view apart) by which a pose must beat every other to be taken
    p_moved: float = 0.05  # prior probability that a robot lost by failed matches is not where its odometry carried it (1: no prior)
    confirm_s: float = 10.0  # after a relocalisation the status stays degraded this long while rivals are looked for
    seed: int = 0  # seed of the particle filter's random draws


class LidarOdomConfig(_Section):
    """Lidar odometry (graph/lidar_odom.py): a scan that does not match the map is registered
    against the last few scans and enters the graph as a between factor beside the wheel
    odometry; a scan so carried is not a failed match (the pose is "degraded", not lost: a loss
    needs the map and the lidar odometry to fail together; a rival pose is still taken by the
    recovery's one rule). A gap in the scans (recovery.gap_s) drops the submap. A map match beyond
    the gate that fits better than the carried pose raises a doubt and becomes a candidate
    (graph/gate_doubt.py), so a pose that drifted off the map is moved back by the same rule.
    Off by default (configs/fg_offmap.yaml turns it on): on a map of the whole log it leaves
    accuracy as it is but more poses degraded (benchmarks/offmap.md)."""

    enabled: bool = False
    keyframes: int = 10  # scans held in the local submap
    keyframe_m: float = 0.1  # a scan becomes a keyframe after this much motion ...
    keyframe_deg: float = 5.0  # ... or this much turning since the last keyframe
    iterations: int = 10  # Gauss-Newton steps at most (at least match.iterations)
    covariance_scale: float = 1.0  # times match.covariance_scale: inflation of the registration covariance


class TimeOffsetConfig(_Section):
    """With --map: the scans' lag behind the odometry and the gyro, estimated online from pairs
    of accepted map matches against the odometry's and the gyro's motion between them (a
    scalar Kalman filter each; graph/time_offset.py) and applied: the odometry read, the gyro
    integrated, at scan stamp - lag. Outputs keep the scan stamps."""

    # estimate (and report in the sidecar's config_in_effect.time_offset). Off by default: it
    # helps on logs with a lag, but on a log with none the estimate's swing while it settles
    # costs accuracy (benchmarks/lag.md)
    enabled: bool = False
    apply: bool = True  # ... and apply the estimate (False: estimate and report only)
    prior_sigma_s: float = 0.1  # 1-sigma of the prior (mean 0; with --calib: its lag, its sigma when given)
    max_s: float = 0.4  # the estimate is bounded to +- this
    walk_s_per_sqrt_s: float = 1e-4  # random walk of the lag (clock drift)
    pair_s: float = 0.5  # two matches at least this far apart form one measurement
    gate_chi2: float = 16.3  # a measurement beyond this chi2 (3 dof: p = 0.001) is rejected (slip, a wrong match)
    # the stamp of a scan's pose: "scan" (its own stamp, as --calib's lag leaves it) or
    # "odometry" (the scan stamp less the lag: the moment in the odometry's clock, the robot's
    # clock, the scan was taken; what a consumer pairing poses with other clocks needs)
    output_clock: Literal["scan", "odometry"] = "scan"


class ImuNoise(_Section):
    """IMU noise of the mapless graph. White noise densities come, per sensor, from the IMU
    messages' own covariances when filled (per-sample variance at the IMU rate), else from
    `--calib` (Allan deviation of `fgloc calibrate`), else from the values below: a
    conservative consumer MEMS IMU on a driving robot (vibration included), not a datasheet's
    bench figures. Never below the sample-to-sample scatter the data itself shows
    (`scatter_floor`): real drivers often claim far less noise than their samples carry."""

    accel_noise_mps2_sqrt_hz: float = 0.02  # white noise density (2 mg/sqrt(Hz): 0.2 m/s^2 per sample at 100 Hz)
    gyro_noise_rad_s_sqrt_hz: float = 0.001  # white noise density (0.06 deg/s/sqrt(Hz))
    accel_bias_walk: float = 0.003  # m/s^2 / sqrt(s), bias random walk (no message carries it; from --calib's bias instability when given)
    gyro_bias_walk: float = 0.0001  # rad/s / sqrt(s) (a consumer MEMS gyro: ~1e-5..1e-4)
    integration_sigma: float = 1e-3
    accel_bias_prior: float = 0.1  # m/s^2, sigma of the initial accelerometer bias
    gyro_bias_prior: float = 0.01  # rad/s, sigma of the initial gyro bias
    gravity_mps2: float = 9.80665
    use_message_covariance: bool = True  # take the densities from the messages' covariances when filled
    scatter_floor: bool = True  # densities at least the scatter of consecutive samples (robust, per axis)
    # the IMU's own orientation (sensor_msgs/Imu.orientation, when orientation_covariance[0] != -1)
    # as factors with the message's covariance: roll, pitch, yaw each on or off (as RL's
    # imu0_config). Yaw is absolute (the IMU's reference, e.g. magnetic north, becomes the
    # output frame's heading) unless --initial-pose is given or orientation_relative is set:
    # then it counts from the IMU's first reading
    orientation: tuple[bool, bool, bool] = (True, True, True)
    orientation_relative: bool = False
    orientation_sigma_rad: tuple[float, float, float] = (0.02, 0.02, 0.1)  # roll, pitch, yaw when the message leaves a variance 0 (unknown)
    orientation_huber: float = 1.345  # robust kernel of the orientation factors (whitened; a disturbed magnetometer)


class ImuCheck(_Section):
    """Sanity of the IMU against physics and the odometry, per window of IMU data: a sensor
    that fails a check in `fault_windows` consecutive windows is dropped with a warning and the
    graph goes on with odometry for it (never a diverged track)."""

    window_s: float = 1.0  # length of a check window
    fault_windows: int = 2  # consecutive failing windows before the sensor is dropped
    gravity_tolerance: float = 0.15  # |mean specific force| within this fraction of gravity (m/s^2 units)
    max_tilt_deg: float = 30.0  # mean specific force within this of base_link +z (IMU frame, sign)
    static_tilt_warn_deg: float = 5.0  # standing still: a warning (extrinsic or slope) beyond this
    gyro_odom_tolerance: float = 0.3  # gyro yaw vs odometry yaw over a window: relative disagreement
    gyro_odom_min_turn_rad: float = 0.15  # ... checked when the odometry turns at least this much in the window
    # a gyro that disagrees with the odometry is kept when the IMU's own orientation (an
    # independent reference, e.g. a magnetometer) agrees with the gyro within gyro_odom_tolerance:
    # then it is the odometry's rotation that is wrong (skid-steer slip); it is ignored instead
    referee_orientation: bool = True


class GraphConfig(_Section):
    mode: Literal["online", "batch"] = "online"  # default of --mode
    smoother: Literal["incremental", "batch"] = "incremental"  # fixed-lag smoother of the online mode
    lag_s: float = 2.0  # fixed-lag window (online)
    # online: the smoother updates on every k-th scan with the factors of the scans since (a scan
    # without an accepted match updates it at once); between, a pose is the prediction fused with
    # its match. 1: every scan (benchmarks/speed.md: what k costs and saves)
    keyframe_every: int = Field(1, ge=1, le=10)
    initial_sigma: tuple[float, float, float] = (0.05, 0.05, 0.03)  # m, m, rad of the initial-pose prior
    odom: OdomNoise = Field(default_factory=OdomNoise)
    odom_scale: OdomScaleConfig = Field(default_factory=OdomScaleConfig)
    match: MatchConfig = Field(default_factory=MatchConfig)
    recovery: RecoveryConfig = Field(default_factory=RecoveryConfig)
    lidar_odom: LidarOdomConfig = Field(default_factory=LidarOdomConfig)
    time_offset: TimeOffsetConfig = Field(default_factory=TimeOffsetConfig)
    use_imu: bool = True  # when the log has an IMU: mapless, its preintegration; with --map, the gyro's yaw and bias (graph/imu_link.py)
    # with --map: the gyro's yaw between two scans is trusted only within what a timing error
    # between the scan and IMU stamps makes of it: the change of the yaw rate x this (None: one
    # scan period, what a driver stamping a sweep's start, end or arrival can be off by), plus
    # the scan stamps' own scatter x the yaw rate
    imu_stamp_sigma_s: Union[float, None] = None
    imu: ImuNoise = Field(default_factory=ImuNoise)
    imu_check: ImuCheck = Field(default_factory=ImuCheck)
    # mapless: planar (z, roll, pitch held near 0 by a prior) or 3D. auto: 3D when the IMU's own
    # roll and pitch enter the graph (an absolute tilt reference; without one a slope cannot be
    # told from an accelerometer bias, so the indoor flat floor is assumed)
    two_d_mode: Union[Literal["auto"], bool] = "auto"
    # mapless: odometry increments from the twist (integrated, linear between messages, as an EKF takes
    # it) or from pose differences; auto: the twist when the message fills its covariance
    # (a real twist), else pose differences (logs with only the pose filled)
    odom_source: Literal["auto", "pose", "twist"] = "auto"
    odom_covariance: bool = True  # mapless: translation sigmas from the twist covariance when filled (per-message white noise)
    # mapless with IMU: the gyro leads the heading; odometry yaw is nearly ignored while turning
    # (it over-reports rotation by ~15 % on a skid-steer car) but holds "no rotation" tightly on
    # straights and at standstill, which makes the gyro bias observable
    odom_yaw_sigma_with_imu: float = 10.0  # rad of yaw noise per rad turned
    odom_yaw_floor_with_imu: float = 5e-5  # rad, floor of the yaw sigma per keyframe
    odom_yaw_per_m_with_imu: float = 0.002  # rad of yaw noise per m driven
    # ... the floor holds only standing: wheels without a tick for standstill_settle_s; a keyframe in
    # which the wheels move is off by up to a tick whatever it reads, sigma = the odometry's yaw
    # quantum / sqrt(3), the quantum (rad) measured as its smallest yaw step when None
    # (graph/wheel_stand.py)
    standstill_settle_s: float = 0.5
    odom_yaw_quantum_rad: Union[float, None] = None
    # mapless with IMU: odometry self-calibration (outer loop): a recursive least-squares fit of
    # the gyro's yaw increment per keyframe = angular_scale * odometry yaw + yaw_per_m * odometry
    # distance + gyro bias * dt (the skid-steer track error, the wheel-radius asymmetry); every
    # odometry increment enters the graph corrected by the current fit
    odom_calibration: bool = True
    calib_prior_sigma: tuple[float, float, float] = (0.3, 0.1, 0.02)  # angular scale, rad per m, rad/s
    calib_meas_sigma: float = 0.002  # rad, gyro-vs-odometry yaw misfit per keyframe (slip, noise)
    planar_sigma: tuple[float, float] = (0.01, 0.01)  # m of z, rad of roll / pitch (planar prior)
    keyframe_rate_hz: float = 10.0  # mapless without scans: keyframes from odometry at this rate
    # mapless with IMU, experimental: the odometry's yaw enters as one factor between keyframes this
    # far apart (s, inside lag_s) instead of per keyframe (tick quantisation does not add up; sigma
    # from the data's own misfit scatter to the gyro; graph/odom_yaw.py); 0: per keyframe
    odom_yaw_span_s: float = 0.0


class FgConfig(_Section):
    """fgloc's config sections plus `graph`."""

    graph: GraphConfig = Field(default_factory=GraphConfig)


def load_fg_config(path: Path | None):
    """(FglocConfig of the other sections, GraphConfig) from one YAML file (read by
    fgloc.config, the io layer: the estimators only get the typed config)."""
    from fgloc.config import load_config_with

    return load_config_with(path, "graph", GraphConfig)
