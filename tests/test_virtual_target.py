"""Virtual target (docs/method.md section 7): transfer against projection into the virtual
camera."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from epihome.errors import InvalidParameterError, TooFewPointsError
from epihome.perception.camera import PinholeCamera, camera_rotation
from epihome.perception.scene import reference_scene
from epihome.robot.kinematics import cartesian_to_polar, wrap_angle
from epihome.state.essential import epipolar_residuals, essential_ct, essential_cv, essential_tv
from epihome.state.virtual_target import (
    DEFAULT_MIN_ANGLE_DEG,
    build_virtual_target,
    epipolar_line_angle_deg,
    project_virtual_view,
    transfer_points,
    virtual_target_from_state,
)

CAM = PinholeCamera.reference()


def _views(P: np.ndarray, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normalized current and target points of world points P (through the pixel camera)."""
    uv_c, d_c = CAM.project_pose(P, pose)
    uv_t, d_t = CAM.project(P, np.zeros(3), 0.0)
    assert np.all(d_c > 0) and np.all(d_t > 0)
    return CAM.normalize(uv_c), CAM.normalize(uv_t)


def _independent_angle_deg(P: np.ndarray, pose: np.ndarray, Y: float) -> np.ndarray:
    """Angle between the epipolar lines in the virtual view, from epipoles and 3D geometry.

    Line through the virtual point and the current-camera epipole ``e_c = C_c - C_v``, and line
    through it and the target epipole ``C_t - C_v = (0, -Y, 0)`` (vertical).
    """
    p_v, _ = project_virtual_view(P, Y)
    e_c = np.array([pose[0], -Y, pose[1]])
    e_t = np.array([0.0, -Y, 0.0])
    l1 = np.cross(e_c, p_v)
    l2 = np.cross(e_t, p_v)
    cosang = np.abs(np.sum(l1[:, :2] * l2[:, :2], axis=1)) / (
        np.linalg.norm(l1[:, :2], axis=1) * np.linalg.norm(l2[:, :2], axis=1)
    )
    return np.degrees(np.arccos(np.clip(cosang, 0.0, 1.0)))


@pytest.mark.parametrize("k", [0, 1, 2])
def test_noise_free_transfer_equals_projection_into_the_virtual_camera(k: int) -> None:
    sc = reference_scene(k)
    pose = sc.starts[k]
    rho0, alpha0, phi0 = cartesian_to_polar(pose)
    x_c, x_t = _views(sc.points, pose)
    E_ct0 = (-1.0) ** k * 37.0 * essential_ct(rho0, alpha0, phi0)
    vt = build_virtual_target(E_ct0, x_c, x_t)
    assert vt.n_points + vt.n_dropped == len(sc.points)
    assert vt.min_angle_deg == DEFAULT_MIN_ANGLE_DEG and np.all(vt.angles_deg >= 2.0)
    expected, depth = project_virtual_view(sc.points[vt.indices], rho0)
    assert np.all(depth > 0)
    np.testing.assert_allclose(vt.points, expected, rtol=0, atol=1e-9)
    # independent route: the pixel camera placed at (0, rho0, 0), heading 0
    uv_v, _ = CAM.project(sc.points[vt.indices], np.array([0.0, rho0, 0.0]), 0.0)
    np.testing.assert_allclose(vt.points, CAM.normalize(uv_v), atol=1e-9)
    # the initial state and the matrices
    assert np.isclose(wrap_angle(vt.initial.phi0 - phi0), 0.0, atol=1e-12)
    assert np.isclose(wrap_angle(vt.initial.alpha0 - alpha0), 0.0, atol=1e-12)
    np.testing.assert_allclose(vt.E_cv0, essential_cv(1.0, alpha0, phi0, 1.0), atol=1e-12)
    np.testing.assert_array_equal(vt.E_tv, essential_tv(1.0))
    # the virtual points satisfy both epipolar constraints
    assert np.max(np.abs(epipolar_residuals(vt.E_cv0, x_c[vt.indices], vt.points))) < 1e-12
    assert np.max(np.abs(epipolar_residuals(vt.E_tv, x_t[vt.indices], vt.points))) < 1e-12


def test_conditioning_filter_drops_the_trifocal_plane_and_keeps_the_rest() -> None:
    rng = np.random.default_rng(0)
    pose = np.array([-4.0, -6.0, np.deg2rad(-50.0)])
    rho0, alpha0, phi0 = cartesian_to_polar(pose)
    # points on the vertical plane through the current and target centres, in front of both
    u = -np.array([pose[0], 0.0, pose[1]]) / rho0
    on_plane = rng.uniform(4, 12, (20, 1)) * u + np.column_stack(
        [np.zeros(20), rng.uniform(-3, 3, 20), np.zeros(20)]
    )
    cloud = reference_scene(3).points
    P = np.vstack([cloud[:60], on_plane, cloud[60:]])
    plane_idx = np.arange(60, 80)
    x_c, x_t = _views(P, pose)
    angle = _independent_angle_deg(P, pose, rho0)
    assert np.all(angle[plane_idx] < 1e-6)
    for thr in (1.0, 2.0, 5.0):
        vt = build_virtual_target(essential_ct(rho0, alpha0, phi0), x_c, x_t, min_angle_deg=thr)
        keep = np.flatnonzero(angle >= thr)
        np.testing.assert_array_equal(vt.indices, keep)
        assert vt.n_dropped == len(P) - keep.size
        assert not np.any(np.isin(plane_idx, vt.indices))
        np.testing.assert_allclose(vt.angles_deg, angle[keep], atol=1e-7)
        assert vt.n_dropped >= 20
    # the raw transfer angles agree with the independent geometry for every point
    _, raw_angles = transfer_points(
        essential_cv(1.0, alpha0, phi0, 1.0), essential_tv(1.0), x_c, x_t
    )
    np.testing.assert_allclose(raw_angles, angle, atol=1e-7)


def test_a_line_error_is_amplified_by_one_over_sin_angle() -> None:
    """Shifting the target point by delta moves the virtual point by delta / sin(theta)."""
    sc = reference_scene(1)
    pose = sc.starts[2]
    rho0, alpha0, phi0 = cartesian_to_polar(pose)
    x_c, x_t = _views(sc.points, pose)
    vt = virtual_target_from_state(alpha0, phi0, x_c, x_t, min_angle_deg=1.0)
    delta = 1e-7
    shifted = x_t.copy()
    shifted[:, 0] += delta
    vt2 = virtual_target_from_state(alpha0, phi0, x_c, shifted, min_angle_deg=1.0)
    np.testing.assert_array_equal(vt.indices, vt2.indices)
    moved = np.linalg.norm(vt2.points - vt.points, axis=1)
    np.testing.assert_allclose(moved, delta / np.sin(np.radians(vt.angles_deg)), rtol=1e-5)


def test_points_at_infinity_and_degenerate_lines_are_dropped() -> None:
    pose = np.array([2.0, -5.0, 0.3])
    rho0, alpha0, phi0 = cartesian_to_polar(pose)
    P = reference_scene(0).points[:20]
    x_c, x_t = _views(P, pose)
    E_cv0 = essential_cv(1.0, alpha0, phi0, 1.0)
    epipole = np.linalg.svd(E_cv0)[2][-1]  # E_cv0 e = 0: the line of this point is undefined
    x_c[5] = epipole / epipole[2]
    _, angles = transfer_points(E_cv0, essential_tv(1.0), x_c, x_t)
    assert np.isnan(angles[5])
    vt = virtual_target_from_state(alpha0, phi0, x_c, x_t, min_angle_deg=0.0)
    assert 5 not in vt.indices and vt.n_dropped >= 1
    np.testing.assert_array_equal(
        epipolar_line_angle_deg([[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]]), [np.nan]
    )
    np.testing.assert_allclose(
        epipolar_line_angle_deg(
            [[1.0, 0.0, 3.0], [1.0, 1.0, 0.0]], [[0.0, 2.0, 1.0], [-1.0, 0.0, 5.0]]
        ),
        [90.0, 45.0],
    )


def test_errors() -> None:
    pose = np.array([-2.0, -10.0, 0.0])
    rho0, alpha0, phi0 = cartesian_to_polar(pose)
    P = reference_scene(0).points
    x_c, x_t = _views(P, pose)
    with pytest.raises(TooFewPointsError, match="need 8"):
        build_virtual_target(essential_ct(rho0, alpha0, phi0), x_c[:6], x_t[:6])
    with pytest.raises(InvalidParameterError, match="min_angle_deg"):
        virtual_target_from_state(alpha0, phi0, x_c, x_t, min_angle_deg=-1.0)
    with pytest.raises(InvalidParameterError, match="matched"):
        transfer_points(np.eye(3), np.eye(3), x_c[:5], x_t[:4])


def test_project_virtual_view_hand_computed() -> None:
    p, d = project_virtual_view(np.array([[1.0, 3.0, 4.0], [0.0, 2.0, 2.0]]), 2.0)
    np.testing.assert_allclose(p, [[0.25, 0.25, 1.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(d, [4.0, 2.0])


@settings(max_examples=100, deadline=None)
@given(
    st.floats(0.5, 15.0),  # rho0 (m)
    st.floats(-np.pi, np.pi),  # psi0
    st.floats(-0.8, 0.8),  # heading offset from the cloud direction
    st.sampled_from([-1.0, 1.0]),
    st.floats(-3.0, 3.0),
    st.integers(0, 2**31 - 1),
)
def test_property_transfer_matches_projection(
    rho0: float, psi0: float, offset: float, sign: float, log_k: float, seed: int
) -> None:
    rng = np.random.default_rng(seed)
    C = np.array([-rho0 * np.sin(psi0), 0.0, rho0 * np.cos(psi0)])
    d = np.array([0.0, 0.0, 9.0]) - C
    phi0 = float(wrap_angle(np.arctan2(-d[0], d[2]) + offset))
    P = rng.uniform([-6, -3, 3], [6, 3, 15], (200, 3))
    depth_c = (P - C) @ camera_rotation(phi0)[:, 2]
    P = P[depth_c > 0.5][:60]
    assume(len(P) >= 20)
    X_c = (P - C) @ camera_rotation(phi0)
    x_c, x_t = X_c / X_c[:, 2:3], P / P[:, 2:3]
    E_ct0 = sign * 10**log_k * essential_ct(rho0, phi0 - psi0, phi0)
    try:
        vt = build_virtual_target(E_ct0, x_c, x_t)
    except TooFewPointsError:
        assume(False)
    assert vt.initial.sign == sign
    expected, _ = project_virtual_view(P[vt.indices], rho0)
    scale = np.maximum(1.0, np.abs(expected).max(axis=1, keepdims=True))
    np.testing.assert_allclose(vt.points / scale, expected / scale, rtol=0, atol=1e-9)
    assert np.all(vt.angles_deg >= DEFAULT_MIN_ANGLE_DEG)
