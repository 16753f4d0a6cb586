"""Pose helpers and Trajectory: checked against scipy on random rotations."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from fgloc.types import (
    Trajectory,
    interpolate_poses,
    matrix_from_planar,
    matrix_from_xyz_quat,
    matrix_from_xyz_rpy,
    planar_from_matrix,
    quat_from_matrix,
    rotation_from_quat,
    wrap_angle,
)


def test_quaternion_conversions_match_scipy():
    R = Rotation.random(500, random_state=3)
    ref = R.as_quat()
    ref = np.where(ref[:, 3:] < 0, -ref, ref)
    assert np.abs(quat_from_matrix(R.as_matrix()) - ref).max() < 1e-12
    assert np.abs(rotation_from_quat(ref) - R.as_matrix()).max() < 1e-12
    # the 180 deg cases, where w = 0 and Shepperd's method must pick another component
    assert np.allclose(quat_from_matrix(np.diag([1.0, -1.0, -1.0])), [1, 0, 0, 0])
    assert np.allclose(quat_from_matrix(matrix_from_planar(0, 0, np.pi)), [0, 0, 1, 0])


def test_rpy_is_fixed_axis_like_tf():
    T = matrix_from_xyz_rpy(1, 2, 3, 0.1, -0.2, 0.3)
    assert np.allclose(T[:3, :3], Rotation.from_euler("xyz", [0.1, -0.2, 0.3]).as_matrix())
    assert np.allclose(T[:3, 3], [1, 2, 3])
    assert np.allclose(matrix_from_xyz_quat([0, 0, 0], [0, 0, 0, 0]), np.eye(4))


def test_interpolation_is_linear_and_slerp():
    R = Rotation.random(2, random_state=7)
    T = np.repeat(np.eye(4)[None], 2, axis=0)
    T[:, :3, :3] = R.as_matrix()
    T[1, :3, 3] = [2.0, -4.0, 1.0]
    out = interpolate_poses(np.array([10, 20]), T, np.array([10, 12, 20, 25]))
    assert np.allclose(out[1, :3, 3], [0.4, -0.8, 0.2])
    assert np.allclose(out[1, :3, :3], Slerp([10, 20], R)([12]).as_matrix()[0], atol=1e-12)
    assert np.allclose(out[0], T[0]) and np.allclose(out[2], T[1]) and np.allclose(out[3], T[1])


def test_trajectory_planar_helpers():
    xyyaw = np.array([[0.0, 0.0, 0.0], [3.0, 4.0, np.pi / 2], [3.0, 4.0, -3.0]])
    traj = Trajectory.from_planar(np.array([0, 1, 2]) * 10**9, xyyaw)
    assert np.allclose(traj.planar, xyyaw)
    assert np.isclose(traj.path_length_m, 5.0)
    assert np.isclose(traj.duration_s, 2.0)
    rel = traj.relative_to_first()
    assert np.allclose(rel.poses[0], np.eye(4))
    assert np.allclose(planar_from_matrix(rel.poses[1]), [3.0, 4.0, np.pi / 2])
    assert np.isclose(wrap_angle(3 * np.pi), -np.pi)
