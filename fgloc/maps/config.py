"""The mapper's parameters (the `map:` section of an fgloc config file). Kept free of heavy
imports so that `fgloc.config` can load it without GTSAM."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict

__all__ = ["MappingConfig"]


class MappingConfig(BaseModel):
    """One parameter set for every log (no per-log tuning)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    resolution: float = 0.05  # m per cell of the written grid
    max_range_m: float = 30.0  # beams beyond this are not matched nor marked occupied
    min_range_m: float = 0.2  # returns closer than this (the robot itself) are dropped
    voxel_m: float = 0.05  # scan and submap down-sampling cell
    keyframe_distance_m: float = 0.3  # a new keyframe after this much travel ...
    keyframe_angle_deg: float = 10.0  # ... or this much turning
    submap_keyframes: int = 30  # the front end matches against the last N keyframes
    odom_prior_xy: tuple[float, float] = (0.02, 0.2)  # ICP prior sigma on the odometry prediction: a + b * distance (m)
    odom_prior_yaw: tuple[float, float] = (0.01, 0.2)  # a + b * |turn| (rad)
    odom_scale_floor: float = 1.0  # the odometry's error scale over odom_prior_* (measured online: the robust scatter of the odometry's steps against the well-constrained registrations; below 1, those of the scan data alone, the ICP prior's pull undone) is not let below this; it sets the ICP prior and the step check (1: the model is a lower bound)
    odom_bias_from_log: bool = False  # the front end's odometry prediction corrected by the odometry's systematic error per metre (along-track scale, yaw), measured online as the median of the same innovations over their steps' length; the scale above is then the scatter around it
    scan_factor: Literal["diagonal", "shaped"] = "shaped"  # the keyframe scan-match factor: scan_sigma along the match's best-constrained direction and weaker along its weakest by their information ratio (shaped), or scan_sigma in every direction (diagonal). With unique_calibrated the uniqueness check already hands a direction the scan cannot see to the odometry in the front end, and shaping the factor as well counts that weakness twice (diagonal is then better where matches are well constrained; benchmarks/mapping.md)
    min_inlier_ratio: float = 0.3  # front-end matches below this fall back to odometry
    step_refute_inliers: float = 0.15  # ... unless the scan refutes the odometry: this much larger a share of its points on the submap at the match than at the odometry's prediction
    step_gate_chi2: float = 16.27  # a match whose step differs from the odometry's by more than this chi-square (3 dof; 99.9 %) under the odometry's error (odom_prior_*, scaled by its measured errors) plus the match's own falls back to odometry (0: off)
    unique_window_m: float = 0.5  # each registration's cost is profiled over +- this along its weakest direction; where the scan cannot tell the offsets apart the match's variance there is raised to their extent and the odometry's prediction carries it (0: off)
    unique_calibrated: bool = False  # ... and that extent is compared with the one the cost's own curvature at the match predicts under the same threshold: the information's deviation is widened by their ratio, so a basin as sharp as its curvature is left as it is (false: the extent itself is the deviation, which widens nearly every basin and moves weight from the scans to the wheels everywhere; true, with scan_factor diagonal, lowers the error where matches are well constrained, but where the wheels are better than the front end's odometry model it can lift the local error above the odometry's, benchmarks/mapping.md)
    recover_below_inliers: float = 0.6  # below this the front end also tries a correlative search ...
    recover_window_m: float = 0.4  # ... over this translation window around the prediction ...
    recover_window_deg: float = 40.0  # ... and this yaw window
    scan_sigma: tuple[float, float, float] = (0.02, 0.02, 0.005)  # keyframe-to-keyframe scan-match factor (m, m, rad)
    odom_sigma: tuple[float, float] = (0.1, 0.1)  # odometry factor: sigma per metre travelled (xy) and per rad turned (yaw)
    odom_noise: Literal["model", "gate", "graph", "graph_and_front"] = "model"  # the odometry's random-walk noise measured from the log (the robust scatter of its increments against clean, well-constrained front-end registrations over 1-10 s windows, per sqrt-metre and per sqrt-radian; fgloc/maps/slam/odom_noise.py), once 30 windows are in, as the odometry's sigmas of the front end's step check (gate), of the keyframe odometry factors (graph), or of those and the front end's ICP prior (graph_and_front); model: odom_prior_* and odom_sigma everywhere. All three are opt-in: the windows measure the error that adds up over seconds, which is not the error of a single scan step (timing and slip between scans), so as the step check's noise it refuses good matches where the wheels err more per step than the random walk extrapolates, as the ICP prior it makes the front end follow the wheels, and in the graph it hardly moves a trajectory that follows its front end (benchmarks/mapping.md)
    loop_every: int = 2  # search for a loop closure at every n-th keyframe
    loop_min_path_m: float = 8.0  # candidates lie at least this far back along the path
    loop_radius_m: tuple[float, float, float] = (2.0, 0.05, 10.0)  # search radius: a + b * path between, at most c
    loop_window_m: tuple[float, float, float] = (0.5, 0.02, 3.0)  # correlative window: a + b * path, at most c
    loop_window_deg: tuple[float, float, float] = (8.0, 0.2, 30.0)  # the same for the yaw window
    loop_submap_keyframes: int = 10  # a candidate's submap spans its +- n keyframes
    loop_candidates: int = 2  # at most this many candidates per search
    loop_recent_keyframes: int = 0  # within this many keyframes of the last loop closure the windows stay at their minimum (0: off; kept small windows let a wrong loop along a corridor reinforce itself)
    loop_min_score: float = 0.45  # correlative score (mean likelihood) to refine a candidate
    loop_min_inliers: float = 0.65  # verified: share of scan points on the submap after ICP
    loop_max_rms_m: float = 0.035  # verified: RMS point-to-line distance of the inliers
    loop_sigma: tuple[float, float, float] = (0.05, 0.05, 0.01)  # loop factor sigmas (Cauchy kernel)
    loop_noise: Literal["diagonal", "shaped"] = "shaped"  # shaped: loop_sigma along the match's best-constrained direction, weaker along its weakest (corridors)
    loop_kernel_k: float = 1.0  # Cauchy kernel width (in sigmas)
    loop_gate_chi2: float = 16.27  # a verified loop whose relative pose differs from the graph's by more than this chi-square (3 dof; 99.9 %) under their joint covariance plus the loop's own is held back ... (0: off)
    loop_pair_keyframes: int = 10  # ... until another loop within this many keyframes, itself inconsistent with the graph, agrees with it around their cycle (both are then accepted); else it is rejected
    map_max_range_m: float = 30.0  # ray casting: beams are used up to this range
