"""The correlative check of a scan match's uniqueness along its weakest direction
(`fgloc.maps.slam.unique`): in a long corridor with a few far, noisy points the ICP's own
information claims centimetres along the corridor, the cost profile shows the scan fits the
same for +-0.5 m, and the fused pose goes back to the odometry's prediction there; in a room
the profile is sharp and the match is left as it is."""

from __future__ import annotations

import numpy as np
import pytest

from fgloc.maps.slam.matcher import Submap, compose, icp_point_to_line, relative
from fgloc.maps.slam.unique import fuse_along_weak_direction, profile_information


def _scene(rng, *, end_wall: bool):
    x = np.arange(-12.0, 12.0, 0.05)
    walls = [np.stack([x, np.full_like(x, 1.2)], 1), np.stack([x, np.full_like(x, -1.2)], 1)]
    if end_wall:  # a room: a wall 3 m ahead closes it
        y = np.arange(-1.2, 1.2, 0.05)
        walls.append(np.stack([np.full_like(y, 3.0), y], 1))
    # exact walls: with noisy map points the ICP's optimum fits their noise and the profile
    # looks sharper there than it is (the check then leaves the match as it was)
    return np.concatenate(walls)


def _scan_of(world, pose, rng, n=160):
    pts = world[rng.choice(len(world), n, replace=False)]
    c, s = np.cos(pose[2]), np.sin(pose[2])
    return (pts - pose[:2]) @ np.array([[c, -s], [s, c]]) + rng.normal(0, 0.01, (n, 2))


@pytest.mark.parametrize("end_wall", [False, True])
def test_profile_sees_what_the_hessian_does_not(end_wall):
    rng = np.random.default_rng(3)
    world = _scene(rng, end_wall=end_wall)
    submap = Submap(world)
    true = np.array([0.4, 0.05, np.radians(2.0)])
    pts = _scan_of(world, true, rng)
    res = icp_point_to_line(submap, pts, true)
    chk = profile_information(submap, pts, res.pose, res.information, window_m=0.5)
    assert chk is not None
    assert abs(chk.direction[0]) > 0.95  # the weakest direction runs along the corridor (world x)
    if end_wall:
        assert chk.sd_profile_m < 0.03  # the end wall pins it: a sharp basin
    else:
        assert chk.sd_profile_m > 0.2  # flat over the whole +-0.5 m window
        # the curvature a few far or oblique points give a real corridor scan: 2 cm along it
        claimed = res.information + np.diag([1 / 0.02**2, 0.0, 0.0])
        chk = profile_information(submap, pts, res.pose, claimed, window_m=0.5)
        assert chk.sd_hessian_m == pytest.approx(0.02, rel=0.05) and chk.sd_profile_m > 0.2
        cov = np.linalg.inv(chk.information)
        assert np.sqrt(cov[0, 0]) == pytest.approx(chk.sd_profile_m, rel=0.05)
        assert np.sqrt(cov[1, 1]) < 0.01  # across the corridor it stays as sharp as the ICP said
    assert np.all(np.linalg.eigvalsh(chk.information) > 0)


def test_a_flat_match_along_the_corridor_goes_back_to_the_prediction():
    """The ICP was pulled 0.3 m along the corridor by the prior-free data (as a wrong local
    minimum does); with the profile's honest variance the odometry's prediction wins there, while
    the offset across the corridor (which the scan does see) is kept."""
    rng = np.random.default_rng(4)
    world = _scene(rng, end_wall=False)
    submap = Submap(world)
    true = np.array([0.0, 0.0, 0.0])
    pts = _scan_of(world, true, rng)
    res = icp_point_to_line(submap, pts, true)
    matched = compose(res.pose, np.array([0.3, 0.0, 0.0]))  # the match slid along the corridor
    pred = np.array([0.02, 0.06, 0.0])  # the odometry: 6 cm off across the corridor, 2 cm along
    chk = profile_information(submap, pts, matched, res.information, window_m=0.5)
    # a hessian that claims 2 cm along the corridor, as the far points of a real scan do
    from fgloc.maps.slam.unique import ProfileCheck

    chk = ProfileCheck(chk.information, chk.direction, 0.02, chk.sd_profile_m)
    fused = fuse_along_weak_direction(pred, matched, chk, 0.1, None)
    d = relative(pred, fused)
    assert abs(d[0]) < 0.3 * 0.3  # most of the slide along the corridor is undone
    assert fused[1] == pytest.approx(matched[1], abs=2e-3)  # across: the match's
    # a sharp profile (not larger than the hessian's) changes nothing
    sharp = ProfileCheck(chk.information, chk.direction, 0.02, 0.015)
    assert np.array_equal(fuse_along_weak_direction(pred, matched, sharp, 0.1, None), matched)


def test_a_noisy_but_sharp_basin_keeps_the_information():
    """Scan noise (3 cm) over many points (400) spreads the per-point costs, so the threshold of
    one standard error is crossed further out than the step's real deviation: the uncalibrated
    extent claims 1.5x the ICP's deviation although the basin is the quadratic its own
    curvature says. Calibrated against that quadratic's extent under the same threshold, the
    match keeps (within 15 %) the deviation its information gives."""
    rng = np.random.default_rng(5)
    world = _scene(rng, end_wall=True)
    submap = Submap(world)
    true = np.array([0.4, 0.05, np.radians(2.0)])
    pts = world[rng.choice(len(world), 400, replace=False)]
    c, s = np.cos(true[2]), np.sin(true[2])
    pts = (pts - true[:2]) @ np.array([[c, -s], [s, c]]) + rng.normal(0, 0.03, pts.shape)
    res = icp_point_to_line(submap, pts, true)
    raw = profile_information(submap, pts, res.pose, res.information, window_m=0.5)
    chk = profile_information(submap, pts, res.pose, res.information, window_m=0.5, calibrated=True)
    # measured: Hessian 0.0141 m, uncalibrated extent 0.0216 m, calibrated 0.0151 m
    assert raw.sd_profile_m > 1.3 * raw.sd_hessian_m
    assert chk.sd_profile_m < 1.15 * chk.sd_hessian_m
    assert abs(chk.direction[0]) > 0.95
