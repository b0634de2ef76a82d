"""Synthetic scenes: seeded clouds in front of the target and of every camera on the paths."""

from __future__ import annotations

import numpy as np
import pytest

from epihome.errors import InvalidParameterError
from epihome.perception.camera import PinholeCamera
from epihome.perception.scene import (
    REFERENCE_STARTS_DEG,
    depths_in_cameras,
    random_point_cloud,
    reference_scene,
)
from epihome.robot.kinematics import bearing, cartesian_to_polar, integrate_exact


def test_random_cloud_is_seeded_and_inside_its_box() -> None:
    a = random_point_cloud(
        500,
        3,
        centre_distance_m=10.0,
        extent_m=(4.0, 2.0, 6.0),
        lateral_offset_m=1.0,
        height_offset_m=0.5,
    )
    b = random_point_cloud(500, np.random.default_rng(3), 10.0, (4.0, 2.0, 6.0), 1.0, 0.5)
    np.testing.assert_array_equal(a, b)
    assert a.shape == (500, 3)
    assert not np.array_equal(a, random_point_cloud(500, 4, 10.0, (4.0, 2.0, 6.0), 1.0, 0.5))
    lo, hi = np.array([-1.0, -0.5, 7.0]), np.array([3.0, 1.5, 13.0])
    assert np.all(a >= lo) and np.all(a <= hi)
    # uniform: fills the box (extremes near the faces)
    np.testing.assert_allclose(a.min(axis=0), lo, atol=0.1)
    np.testing.assert_allclose(a.max(axis=0), hi, atol=0.1)
    cube = random_point_cloud(100, 0, centre_distance_m=5.0, extent_m=2.0)
    assert np.all(np.abs(cube - [0, 0, 5]) <= 1.0)


def test_random_cloud_validation() -> None:
    with pytest.raises(InvalidParameterError, match="in front of the target"):
        random_point_cloud(10, 0, centre_distance_m=3.0, extent_m=(1.0, 1.0, 6.0))
    with pytest.raises(InvalidParameterError, match="n_points"):
        random_point_cloud(0, 0)
    with pytest.raises(InvalidParameterError, match="extent_m"):
        random_point_cloud(10, 0, extent_m=(1.0, -1.0, 1.0))


def test_reference_scene_layout() -> None:
    sc = reference_scene()
    P = sc.points
    assert P.shape == (150, 3)
    np.testing.assert_array_equal(P, reference_scene(0).points)
    assert not np.array_equal(P, reference_scene(1).points)
    assert np.all(P >= [-6, -3, 4]) and np.all(P <= [6, 3, 12])
    # both signs of y, well spread: not degenerate with the robot's plane y = 0
    assert (P[:, 1] > 1).sum() > 20 and (P[:, 1] < -1).sum() > 20
    assert np.linalg.matrix_rank(P - P.mean(axis=0), tol=1.0) == 3
    expected = np.array(REFERENCE_STARTS_DEG)
    expected[:, 2] = np.deg2rad(expected[:, 2])
    np.testing.assert_allclose(sc.starts, expected)
    np.testing.assert_allclose(sc.starts[:, 2], np.deg2rad([-50.0, 0.0, 40.0]))
    np.testing.assert_array_equal(sc.target, [0.0, 0.0, 0.0])


def test_depths_in_cameras_agrees_with_projection() -> None:
    P = reference_scene(2).points
    poses = np.array([[-4.0, -6.0, -0.87], [3.0, -8.0, 0.7], [0.5, 1.0, 2.5]])
    D = depths_in_cameras(P, poses)
    assert D.shape == (3, 150)
    cam = PinholeCamera.reference()
    for k, pose in enumerate(poses):
        np.testing.assert_allclose(D[k], cam.project_pose(P, pose)[1], atol=1e-12)
    # a camera looking away sees nothing
    assert np.all(depths_in_cameras(P, [0.0, 0.0, np.pi]) < 0)


def test_reference_scene_in_front_of_target_starts_and_closed_loop_paths() -> None:
    """Every point stays in front of every camera along the law's paths (true state)."""
    sc = reference_scene(0)
    assert np.all(depths_in_cameras(sc.points, sc.target) >= 4.0)
    assert np.all(depths_in_cameras(sc.points, sc.starts) > 4.5)
    # Closed loop of docs/method.md section 2 with the section-3 rule, all three starts at once.
    k_rho, k_alpha, k_phi, dt = 0.03, 0.2, 0.1, 1.0 / 12.0
    poses = sc.starts.copy()
    alpha_star = np.where(np.abs(bearing(poses)) <= np.pi / 2, 0.0, np.pi)
    assert np.all(alpha_star == np.pi)  # all starts are behind the target
    min_depth = np.inf
    for _ in range(int(400 / dt)):
        st = cartesian_to_polar(poses, np.pi)
        v = -k_rho * st[:, 0] * np.cos(st[:, 1])
        omega = -k_alpha * (st[:, 1] - alpha_star) + k_phi * st[:, 2]
        poses = integrate_exact(poses, v, omega, dt)
        min_depth = min(min_depth, float(depths_in_cameras(sc.points, poses).min()))
    assert min_depth > 1.5
    np.testing.assert_allclose(poses[:, :2], 0.0, atol=0.05)  # the paths reached the target
