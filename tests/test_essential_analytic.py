"""Analytic essential matrices (docs/method.md section 6) against projections of 3D points."""

from __future__ import annotations

import numpy as np
import pytest

from epihome.errors import InvalidParameterError, StateEstimationError
from epihome.estimation.decompose import cheirality_votes, skew
from epihome.perception.camera import camera_rotation
from epihome.robot.kinematics import wrap_angle
from epihome.state import essential as es


def _poses(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 4) rows (rho, psi, phi, Y) with the edge cases mixed in."""
    rho = 10 ** rng.uniform(-1, 1.3, n)
    psi = rng.uniform(-np.pi, np.pi, n)
    phi = rng.uniform(-np.pi, np.pi, n)
    Y = rng.uniform(0.2, 15.0, n) * rng.choice([-1.0, 1.0], n)
    k = n // 6
    phi[:k] = rng.choice([-1.0, 1.0], k) * (np.pi / 2 + rng.uniform(-1e-9, 1e-9, k))
    psi[k : 2 * k] = rng.choice([-1.0, 1.0], k) * (np.pi - rng.uniform(0, 1e-9, k))
    rho[2 * k : 3 * k] = 1e-6
    phi[3 * k : 4 * k] = np.pi - rng.uniform(0, 1e-9, k)
    return np.column_stack([rho, psi, phi, Y])


def _rays(P: np.ndarray, C: np.ndarray, phi: float) -> np.ndarray:
    """Camera coordinates R_wc(phi)^T (P - C), straight from the definition."""
    R = camera_rotation(phi)
    return np.einsum("ji,nj->ni", R, P - C)


def _matched(rng: np.random.Generator, C1, phi1, C2, phi2, n=40):
    """Normalized points (third coordinate 1) of random world points in two cameras."""
    P = rng.uniform([-20, -10, -20], [20, 10, 20], (4000, 3))
    X1, X2 = _rays(P, C1, phi1), _rays(P, C2, phi2)
    with np.errstate(divide="ignore", invalid="ignore"):
        p1, p2 = X1 / X1[:, 2:3], X2 / X2[:, 2:3]
    ok = (np.abs(X1[:, 2]) > 1) & (np.abs(X2[:, 2]) > 1)
    ok &= (np.abs(p1).max(axis=1) < 10) & (np.abs(p2).max(axis=1) < 10)
    idx = np.flatnonzero(ok)[:n]
    assert idx.size == n
    return P[idx], p1[idx], p2[idx]


def _unit(E: np.ndarray) -> np.ndarray:
    return E / np.linalg.norm(E)


def test_skew_is_the_cross_product() -> None:
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(7, 3)), rng.normal(size=(7, 3))
    np.testing.assert_allclose(np.einsum("nij,nj->ni", skew(a), b), np.cross(a, b), atol=1e-15)
    np.testing.assert_allclose(skew(a[0]), -skew(a[0]).T)


def test_formula_equals_cross_matrix_times_rotation() -> None:
    """E_cv == [C_c - C_v]_x R_wc(phi) == generic two-camera E, entry by entry."""
    rng = np.random.default_rng(1)
    for rho, psi, phi, Y in _poses(rng, 60):
        C_c = np.array([-rho * np.sin(psi), 0.0, rho * np.cos(psi)])
        C_v = np.array([0.0, Y, 0.0])
        E = es.essential_cv(rho, phi - psi, phi, Y)
        np.testing.assert_allclose(E, skew(C_c - C_v) @ camera_rotation(phi), atol=1e-12)
        np.testing.assert_allclose(E, es.essential_between(C_c, phi, C_v, 0.0), atol=1e-12)
        np.testing.assert_allclose(
            es.essential_ct(rho, phi - psi, phi),
            es.essential_between(C_c, phi, np.zeros(3), 0.0),
            atol=1e-12,
        )


def test_every_analytic_E_annihilates_projections() -> None:
    """|p2^T E p1| < 1e-12 for unit-norm E and normalized points, many random poses."""
    rng = np.random.default_rng(2)
    worst = 0.0
    for rho, psi, phi, Y in _poses(rng, 120):
        alpha = phi - psi
        C_c = np.array([-rho * np.sin(psi), 0.0, rho * np.cos(psi)])
        C_v = np.array([0.0, Y, 0.0])
        _, p_c, p_v = _matched(rng, C_c, phi, C_v, 0.0)
        worst = max(
            worst,
            np.max(
                np.abs(es.epipolar_residuals(_unit(es.essential_cv(rho, alpha, phi, Y)), p_c, p_v))
            ),
        )
        _, p_c, p_t = _matched(rng, C_c, phi, np.zeros(3), 0.0)
        worst = max(
            worst,
            np.max(
                np.abs(es.epipolar_residuals(_unit(es.essential_ct(rho, alpha, phi)), p_c, p_t))
            ),
        )
        _, p_t, p_v = _matched(rng, np.zeros(3), 0.0, C_v, 0.0)
        worst = max(
            worst, np.max(np.abs(es.epipolar_residuals(_unit(es.essential_tv(Y)), p_t, p_v)))
        )
    assert worst < 1e-12


def test_a_wrong_formula_is_caught() -> None:
    """The test can fail: the paper's printed +rho sin(psi) in (3,2) does not annihilate."""
    rng = np.random.default_rng(3)
    rho, psi, phi, Y = 3.0, 0.7, -0.4, 2.0
    E = es.essential_cv(rho, phi - psi, phi, Y)
    E_paper = E.copy()
    E_paper[2, 1] = +rho * np.sin(psi)
    C_c = np.array([-rho * np.sin(psi), 0.0, rho * np.cos(psi)])
    _, p_c, p_v = _matched(rng, C_c, phi, np.array([0.0, Y, 0.0]), 0.0)
    assert np.max(np.abs(es.epipolar_residuals(_unit(E_paper), p_c, p_v))) > 1e-3


def test_structure_and_special_cases() -> None:
    rng = np.random.default_rng(4)
    P = _poses(rng, 50)
    rho, psi, phi, Y = P.T
    E = es.essential_cv(rho, phi - psi, phi, Y)
    assert E.shape == (50, 3, 3)
    assert np.all(es.is_upright(E))
    assert not np.any(es.is_planar(E))  # Y != 0
    assert np.all(es.is_planar(es.essential_ct(rho, phi - psi, phi)))
    assert np.all(es.is_upright(es.essential_ct(rho, phi - psi, phi)))
    np.testing.assert_array_equal(
        es.essential_ct(rho, phi - psi, phi), es.essential_cv(rho, phi - psi, phi, 0.0)
    )
    np.testing.assert_array_equal(es.essential_tv(2.5), es.essential_cv(0.0, 0.0, 0.0, 2.5))
    np.testing.assert_array_equal(es.essential_tv(2.5), [[0, 0, -2.5], [0, 0, 0], [2.5, 0, 0]])
    # essential: singular values (s, s, 0)
    sv = np.linalg.svd(E, compute_uv=False)
    np.testing.assert_allclose(sv[:, 0], sv[:, 1], rtol=1e-10)
    assert np.all(sv[:, 2] < 1e-12 * sv[:, 0])
    # scale: linear in (rho, Y)
    np.testing.assert_allclose(es.essential_cv(3 * rho, phi - psi, phi, 3 * Y), 3 * E, atol=1e-12)
    # a general (tilted) motion is not upright
    R_tilt = np.array([[1, 0, 0], [0, np.cos(0.1), -np.sin(0.1)], [0, np.sin(0.1), np.cos(0.1)]])
    assert not es.is_upright(es.essential_from_poses(R_tilt, [0.3, -1.0, 0.5]))
    assert not es.is_planar(es.essential_from_poses(np.eye(3), [0.3, -1.0, 0.5]))


def test_broadcasting() -> None:
    rho = np.linspace(0.5, 3, 4)[:, None]
    phi = np.linspace(-1, 1, 5)[None, :]
    E = es.essential_cv(rho, 0.3, phi, 2.0)
    assert E.shape == (4, 5, 3, 3)
    np.testing.assert_allclose(E[2, 3], es.essential_cv(rho[2, 0], 0.3, phi[0, 3], 2.0))
    assert es.essential_tv(np.array([1.0, 2.0])).shape == (2, 3, 3)


def test_validation() -> None:
    with pytest.raises(InvalidParameterError, match="rho"):
        es.essential_cv(-1.0, 0.0, 0.0, 1.0)
    with pytest.raises(InvalidParameterError, match="phi"):
        es.essential_cv(1.0, 0.0, np.nan, 1.0)
    with pytest.raises(InvalidParameterError, match="Y"):
        es.essential_tv(0.0)


def test_decomposition_depths_and_cheirality_recover_the_pose() -> None:
    rng = np.random.default_rng(5)
    for _ in range(30):
        rho, psi = rng.uniform(1, 4), rng.uniform(-np.pi, np.pi)
        C1 = np.array([-rho * np.sin(psi), 0.0, rho * np.cos(psi)])
        C2 = np.array([0.0, rng.uniform(0.5, 5), 0.0])
        # heading of camera 1 toward a cloud in front of camera 2
        centre = np.array([0.0, 0.0, 12.0])
        phi = float(np.arctan2(-(centre - C1)[0], (centre - C1)[2]) + rng.uniform(-0.5, 0.5))
        P = centre + rng.uniform(-3, 3, (30, 3))
        X1, X2 = _rays(P, C1, phi), _rays(P, C2, 0.0)
        assert np.all(X1[:, 2] > 0) and np.all(X2[:, 2] > 0)
        p1, p2 = X1 / X1[:, 2:3], X2 / X2[:, 2:3]
        R_12, t_12 = es.relative_pose(C1, phi, C2, 0.0)
        # the relative pose maps camera-1 coordinates to camera-2 coordinates
        np.testing.assert_allclose(X1 @ R_12.T + t_12, X2, atol=1e-12)
        E = es.essential_from_poses(R_12, t_12) * rng.choice([-1, 1]) * rng.uniform(0.1, 10)
        candidates, counts, _ = cheirality_votes(E, p1, p2)
        assert sorted(counts)[-1] == 30 and sorted(counts)[-2] < 30
        for R, t in candidates:
            np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
            assert np.isclose(np.linalg.det(R), 1.0)
            M = es.essential_from_poses(R, t)
            assert np.isclose(abs(np.sum(_unit(M) * _unit(E))), 1.0)
        R, t_hat, votes = es.cheirality_pose(E, p1, p2)
        np.testing.assert_allclose(R, R_12, atol=1e-9)
        np.testing.assert_allclose(t_hat, t_12 / np.linalg.norm(t_12), atol=1e-9)
        assert votes.chosen == 30 and votes.n_points == 30 and votes.runner_up < 30
        assert np.isclose(wrap_angle(np.arctan2(R[2, 0], R[0, 0]) - phi), 0.0, atol=1e-9)


def test_cheirality_tie_raises() -> None:
    E = es.essential_ct(1.0, 0.2, 0.3)
    with pytest.raises(StateEstimationError, match="tied"):
        es.cheirality_pose(E, np.zeros((0, 2)), np.zeros((0, 2)))
