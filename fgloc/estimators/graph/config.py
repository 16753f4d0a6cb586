"""The `graph` config section of `--method fg` (defaults with their meaning)."""

from __future__ import annotations

from pathlib import Path
from typing import Literal, Union

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from fgloc.errors import ConfigError, config_error
from fgloc.io.safeyaml import load_yaml

__all__ = ["FgConfig", "GraphConfig", "ImuCheck", "ImuNoise", "InitConfig", "load_fg_config"]


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid")


class OdomNoise(_Section):
    """The AMCL motion model (alpha1..alpha4) expressed as a between-factor covariance."""

    alpha1: float = 0.2  # rad of yaw noise per rad turned (skid-steer, uncalibrated track: ~15 %)
    alpha2: float = 0.01  # rad of yaw noise per m driven
    alpha3: float = 0.02  # m of translation noise per m driven
    alpha4: float = 0.005  # m of translation noise per rad turned
    min_sigma_m: float = 0.002  # floor of the translation sigma per step
    min_sigma_rad: float = 0.002  # floor of the yaw sigma per step


class MatchConfig(_Section):
    backend: Literal["field", "icp", "kiss"] = "field"  # scan-to-map registration back end
    max_points: int = 200  # scan points used per match (evenly thinned; 400: ATE 0.0029 -> 0.0033 m, 1.6x faster)
    iterations: int = 4  # Gauss-Newton steps at most (early exit below 1e-4)
    max_distance_m: float = 0.25  # points farther from the map are clutter (not inliers)
    huber_m: float = 0.03  # Huber threshold of the registration residuals
    covariance_scale: float = 0.9  # inflation of the sandwich covariance x beam-correlation factor (office seeds 0-3: mean NEES straight 2.5 / curve 2.8 / loop 2.7 at 1.0)
    sandwich: bool = True  # covariance H^-1 (sum w^2 r^2 J J^T) H^-1 (per-point residuals) instead of H^-1 times one pooled variance
    beam_correlation: bool = True  # inflate by n / n_eff from the lag-1 autocorrelation of the residuals along the scan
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
    # that step's odometry sigmas are scaled by sqrt(chi2) (fr079's odometry runs 0.1 m ahead of
    # the scans when the robot sets off; the graph held the odometry and slid out of the basin)
    odom_outlier: bool = True
    # a sudden drop: a match fitting below drop_ratio x the median of the last drop_window
    # accepted matches is rejected as a fitness failure (local search from the second, re-arm
    # after init.rearm_after); a kidnapped robot set down in a room that fits the old pose
    # poorly (apartment, varied seed 15: 0.94 -> 0.53 in one scan, 4.5 s status ok 3-5 m off),
    # a slide into a neighbouring minimum (fr079 at 1001 s: 1.00 -> 0.69 in 2 s, 0.34 m off).
    # A gradual decline (aces at 480 s: 0.94 -> 0.56 over 9 s, right) follows the median; 0 disables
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
    # after a re-arm: a wide local search around the last graph pose carried on by odometry,
    # accepted like the local search (a short loss on a large real map, where the global
    # particle filter may take long); 0 disables
    reacquire_m: float = 1.0
    reacquire_deg: float = 30.0
    # a scan taken while turning faster than this is smeared (no motion compensation): its failed
    # match does not count towards lost / re-arm (mit-csail turns at 1.6 rad/s at 5 Hz)
    fast_rotation_rad_s: float = 1.0


class InitConfig(_Section):
    """The particle-filter initialiser (`--global`, re-armed after failing matches)."""

    max_particles: int = 15000  # uniform spread over the free cells at the start / re-arm (office kidnap seeds 0-9 within 15 s: 5000 -> 6/10, 15000 -> 8/10)
    min_particles: int = 300  # KLD lower bound
    pf_err: float = 0.01  # KLD error bound (nav2 kld_err)
    pf_z: float = 0.99  # KLD quantile (nav2 kld_z)
    max_beams: int = 60  # beams per likelihood-field update
    z_hit: float = 0.95
    z_rand: float = 0.05
    sigma_hit: float = 0.1  # m
    alpha1: float = 0.1  # motion noise (AMCL alpha1..alpha4, variances per unit motion)
    alpha2: float = 0.1
    alpha3: float = 0.1
    alpha4: float = 0.1
    update_min_d: float = 0.05  # m driven between filter updates
    update_min_a: float = 0.05  # rad turned between filter updates
    min_updates: int = 3  # filter updates before the estimate may be trusted
    converge_weight: float = 0.9  # heaviest cluster's share of the weight
    converge_std_m: float = 0.1  # position std of the heaviest cluster
    converge_std_deg: float = 3.0  # yaw std of the heaviest cluster
    confirm_fitness: float = 0.6  # the confirming scan-to-map match's inlier share (0.8 refused right poses in a room with far walls: office kidnap seeds 0-9)
    confirm_distance_m: float = 0.6  # the confirming match may move the PF mean at most this far (the correlative search window, +-)
    confirm_offset_deg: float = 6.0  # yaw window (+-) of the correlative search seeding the confirming match
    # after a re-arm, the best matches around the filter's `hypotheses` heaviest clusters are
    # compared at every filter update (MapGraph._hypotheses; 0: wait for the filter to converge).
    # Chosen on office kidnap trials (seeds 0-19 varied, 0-9 fixed) and warehouse seed 0, from a
    # log of every check: the setting with no wrong hand-over and the most early right ones
    # on by default since 2026-12-16, with shadow_filter and probe_m below: on the randomised
    # kidnappings (office + apartment, seeds 0-19) 92.5 % back within 15 s and no confident wrong
    # pose (all off: 77.5 %, 125 confident wrong poses in a twin room), the fixed office trials
    # 10 of 10 (8), the fault suite's kidnapping from a global start 2.7 s (12.1 s); with the
    # whole-map search (global_search_s) and rival_check below: seeds 0-19 100 %, held-out seeds
    # 20-39 87.5 % (75 % without); with the watch (watch_s) too, seeds 0-59 94.2 % (benchmarks/
    # kidnap.md). On the four real logs they change nothing after a known start (fg does not
    # re-arm there; the watch marks 0.2-1.2 % more poses degraded).
    # configs/fg_no_kidnap_recovery.yaml turns them off.
    hypotheses: int = 5
    hypothesis_handover: bool = True  # False: the checks only feed the tracked alternatives (the filter hands over once confident)
    hypothesis_after_fitness_only: bool = False  # True: hand over from hypotheses only when the re-arm followed failures on fitness (a kidnapping), not on the gate (kept fr079's tracking failures from twin offices; fr079 no longer re-arms, and gate re-arms are how most kidnappings show: fixed office trials 8 -> 10 of 10)
    hypothesis_fitness_ratio: float = 0.9  # x the median fitness of the confirmed matches before the loss
    hypothesis_margin: float = 0.05  # no other hypothesis (> 0.5 m / 10 deg away) fits within this of the best
    hypothesis_min_weight: float = 0.1  # the winner's cluster holds this share of the filter's weight
    hypothesis_max_std_m: float = 1.0  # and is this compact (the uniform spread is one huge cluster)
    hypothesis_hold_s: float = 1.0  # the same pose, carried by odometry, wins every check for this long
    reacquire_hold_s: float = 0.0  # a reacquisition (MatchConfig.reacquire_m) must find the same pose for this long (1.0 lost mit-csail once: 0.068 m, was 0.040; a wrong reacquisition is left to the probation probe and switch)
    hypothesis_search_m: float = 1.5  # each cluster's match is seeded by a correlative search this wide (+-; cluster means sit up to ~1 m off)
    # while the re-armed filter has not converged: every global_search_s a coarse scan search
    # over the whole map (GlobalSearch: a lattice of free cells global_search_step_m apart, at
    # most global_search_max_positions, every global_search_yaw_deg), its global_search_top
    # poses refined by a scan match; those fitting as well as the hypotheses must
    # (hypothesis_fitness_ratio, hypothesis_margin) get inject_share of the particles each and
    # are tracked as alternatives (sensor resetting; 0: off)
    global_search_s: float = 1.0
    global_search_top: int = 8
    global_search_step_m: float = 0.25
    global_search_yaw_deg: float = 5.0
    global_search_max_positions: int = 2000
    inject_share: float = 0.05
    # no hand-over (particle filter, reacquisition) while a tracked alternative elsewhere fits within
    # hypothesis_margin of it (MapGraph._rivalled), and no reacquisition before one whole-map search
    # since the re-arm has looked for such alternatives
    rival_check: bool = True
    # off probation, while the recent matches fit worse than usual (the median of the last 10 below
    # MatchConfig.local_fitness_ratio x that of the 50 before): status degraded, and every watch_s a
    # whole-map search; a pose elsewhere fitting switch_margin better is tracked and takes over as on
    # probation (MapGraph._watch; 0: off)
    watch_s: float = 1.0
    watch_max_s: float = 10.0  # ... for at most this long: then the lower fitness is the usual one
    # a gap in the scans longer than this, after which the first accepted match lies beyond the
    # gate or matches failed before it (the robot may have been moved meanwhile), starts the watch at once,
    # looking for poses elsewhere that fit within ambiguity_margin as well (degraded while one
    # does: "no scan for 1.1 s; a pose 10.3 m away fits as well"); 0: off
    gap_watch_s: float = 1.0
    # where poses are compared to tell a kidnapped robot's place (hypotheses, tracked alternatives,
    # the reacquisition, the probation's and the watch's own matches), a match's fitness counts less this x the share of its beams
    # that pass through a mapped wall (DistanceField.see_through): a return behind a wall
    # contradicts the pose, one short of it (clutter) does not (office kidnap, varied seed 38: the
    # room 7 m away fitted 0.77 with 6-27 % of its beams through walls, the truth 0.82 with < 2 %)
    see_through_weight: float = 1.0
    respread_s: float = 4.0  # no hypothesis fits init.confirm_fitness for this long: the filter is spread again (0: never)
    respread_updates: int = 40  # ... once it has run this many updates
    # poses other than the handed-over one that fitted as well at a hypothesis check are tracked
    # (matched at every scan) through the probation: while one still fits within
    # ambiguity_margin of the handed-over pose, the probation goes on ("ambiguous", degraded);
    # one that fits switch_margin better takes over (MapGraph._switch)
    ambiguity_poses: int = 4
    ambiguity_margin: float = 0.03
    shadow_filter: bool = True  # the particle filter keeps running on probation, its clusters tracked as alternatives
    probe_m: float = 3.0  # on probation, a correlative search this wide (+-) around the pose adds alternatives (0: none)
    probe_s: float = 2.0  # ... every this many seconds
    switch_margin: float = 0.05  # an alternative fitting this much better (median of 20 matches) takes over ...
    switch_margin_per_m: float = 0.01  # ... plus this per metre between them (fr079: a switch to a twin office 20 m away, 0.82 against 0.71)
    switch_hold_s: float = 2.0  # ... at every scan for this long
    probation_s: float = 10.0  # after a hand-over the status stays degraded this long, and probation_failures failed matches re-arm at once (a symmetric room can fool the filter: office kidnap seed 2 was handed over 5 m off, matched for 7 s)
    probation_failures: int = 2  # consecutive failed matches on probation after a reacquisition that re-arm at once (after a particle-filter hand-over: one)
    probation_max_s: float = 30.0  # the probation goes on while the matches fit worse than before the loss, at most this long
    degraded_after: int = 1  # consecutive failed matches (fitness, gate) before the status is degraded
    lost_after: int = 5  # consecutive failed matches before the status is lost
    rearm_after: int = 5  # consecutive failed matches (fitness or gate, local search included): re-arm the particle filter (kidnapping)
    seed: int = 0  # random seed of the particle filter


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
    initial_sigma: tuple[float, float, float] = (0.05, 0.05, 0.03)  # m, m, rad of the initial-pose prior
    odom: OdomNoise = Field(default_factory=OdomNoise)
    match: MatchConfig = Field(default_factory=MatchConfig)
    init: InitConfig = Field(default_factory=InitConfig)
    use_imu: bool = True  # mapless: IMU preintegration when the log has an IMU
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
    # straights and at standstill, which makes the gyro bias observable (office loop seed 0:
    # drift 14.4 % with 0.3 / 0.002 / 0.01, 1.5 % with these)
    odom_yaw_sigma_with_imu: float = 10.0  # rad of yaw noise per rad turned
    odom_yaw_floor_with_imu: float = 5e-5  # rad, floor of the yaw sigma per keyframe
    odom_yaw_per_m_with_imu: float = 0.002  # rad of yaw noise per m driven
    # mapless with IMU: odometry self-calibration (outer loop): a recursive least-squares fit of
    # the gyro's yaw increment per keyframe = angular_scale * odometry yaw + yaw_per_m * odometry
    # distance + gyro bias * dt (the skid-steer track error, the wheel-radius asymmetry); every
    # odometry increment enters the graph corrected by the current fit
    odom_calibration: bool = True
    calib_prior_sigma: tuple[float, float, float] = (0.3, 0.1, 0.02)  # angular scale, rad per m, rad/s
    calib_meas_sigma: float = 0.002  # rad, gyro-vs-odometry yaw misfit per keyframe (slip, noise)
    planar_sigma: tuple[float, float] = (0.01, 0.01)  # m of z, rad of roll / pitch (planar prior)
    keyframe_rate_hz: float = 10.0  # mapless without scans: keyframes from odometry at this rate


class FgConfig(_Section):
    """fgloc's config sections plus `graph`."""

    graph: GraphConfig = Field(default_factory=GraphConfig)


def load_fg_config(path: Path | None):
    """(FglocConfig of the other sections, GraphConfig) from one YAML file."""
    from fgloc.config import FglocConfig

    if path is None:
        return FglocConfig(), GraphConfig()
    path = Path(path)
    doc = load_yaml(path, ConfigError, "config")
    doc = doc or {}
    if not isinstance(doc, dict):
        raise ConfigError("config must be a mapping of sections", path)
    graph_doc = doc.pop("graph", {}) or {}
    try:
        return FglocConfig.model_validate(doc), GraphConfig.model_validate(graph_doc)
    except ValidationError as err:
        raise config_error(err, path) from err
