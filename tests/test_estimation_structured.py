"""Structured essential matrices: upright 3-point and planar 2-point solvers, refinements."""

from __future__ import annotations

import numpy as np
import pytest
from _helpers import assert_median_errors_below, line_matches, make_scene, pose_error

from epihome.errors import DegenerateInputError, TooFewPointsError
from epihome.estimation import (
    as_homogeneous,
    essential_from_pose,
    fit_upright_linear,
    planar_essential,
    planar_params,
    project_planar,
    project_upright,
    refine_planar,
    refine_upright,
    rotation_y,
    solve_planar_2pt,
    solve_upright_3pt,
    upright_essential,
    upright_structure_residual,
)
from epihome.estimation.upright import quartic_real_roots, quartic_real_roots_eig


def upright_pose(rng, planar=False):
    theta = rng.uniform(-0.8, 0.8)
    t = np.array([rng.uniform(-1, 1), 0.0, rng.uniform(-1, 1)])
    if not planar:
        t[1] = rng.choice([-1.0, 1.0]) * rng.uniform(0.4, 1.0)  # clear vertical baseline
    return theta, rotation_y(theta), t / np.linalg.norm(t)


def err_up_to_sign(E, E_true):
    return min(np.linalg.norm(E - E_true), np.linalg.norm(E + E_true))


def is_upright(E, tol=1e-12):
    return abs(E[1, 1]) < tol and abs(E[0, 0] - E[2, 2]) < tol and abs(E[0, 2] + E[2, 0]) < tol


def is_essential(E, tol=1e-10):
    s = np.linalg.svd(E, compute_uv=False)
    return abs(s[0] - s[1]) < tol * s[0] and s[2] < tol * s[0]


def test_upright_form_of_the_parametrization():
    E = upright_essential(0.3, [0.2, -0.5, 0.7])
    assert is_upright(E) and is_essential(E)
    np.testing.assert_allclose(
        E, essential_from_pose(rotation_y(0.3), [0.2, -0.5, 0.7]), atol=1e-15
    )


def test_quartic_roots_closed_form_matches_eigenvalues():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(500, 5))
    q[:20, 4] = 0.0  # a vanishing leading coefficient (root at infinity) is harmless
    z, rev, ok = quartic_real_roots(q)
    z2, rev2, ok2 = quartic_real_roots_eig(q)
    for i in range(500):
        np.testing.assert_allclose(np.sort(z[i][ok[i]]), np.sort(z2[i][ok2[i]]), atol=1e-7)


def test_upright_3pt_noise_free_batched():
    """Each of 300 samples has a solution equal to the true E (99% to 1e-9, all to 1e-6)."""
    rng = np.random.default_rng(1)
    S = 300
    X1, X2, Et = [], [], []
    for _ in range(S):
        theta, R, t = upright_pose(rng)
        a, b, _ = make_scene(rng, 3, R, t)
        X1.append(as_homogeneous(a))
        X2.append(as_homogeneous(b))
        Et.append(upright_essential(theta, t))
    X1, X2, Et = np.array(X1), np.array(X2), np.array(Et)
    E, sample = solve_upright_3pt(X1, X2)
    assert E.shape[1:] == (3, 3) and sample.shape == (E.shape[0],)
    counts = np.bincount(sample, minlength=S)
    assert counts.max() <= 4 and counts.min() >= 1
    for k in range(E.shape[0]):
        assert is_upright(E[k]) and is_essential(E[k], 1e-8)
        res = np.einsum("ni,ij,nj->n", X2[sample[k]], E[k], X1[sample[k]])
        assert np.max(np.abs(res)) < 1e-10
    d = np.minimum(
        np.linalg.norm(E - Et[sample], axis=(1, 2)), np.linalg.norm(E + Et[sample], axis=(1, 2))
    )
    best = np.full(S, np.inf)
    np.minimum.at(best, sample, d)
    assert np.quantile(best, 0.99) < 1e-9 and best.max() < 1e-6


def test_upright_3pt_single_sample_and_theta_pi():
    # camera 2 faces camera 1 (theta = pi about y), points between them
    rng = np.random.default_rng(2)
    R = rotation_y(np.pi)
    t = np.array([0.3, 0.6, 10.0])
    x1, x2, _ = make_scene(rng, 3, R, t, z_range=(3.0, 7.0), bounded=False)
    E, sample = solve_upright_3pt(x1, x2)
    assert np.all(sample == 0)
    assert min(err_up_to_sign(e, essential_from_pose(R, t)) for e in E) < 1e-9


def test_planar_2pt_noise_free_batched_and_theta_pi():
    rng = np.random.default_rng(3)
    S = 200
    X1, X2, Et = [], [], []
    for _ in range(S):
        theta, R, t = upright_pose(rng, planar=True)
        a, b, _ = make_scene(rng, 2, R, t)
        X1.append(as_homogeneous(a))
        X2.append(as_homogeneous(b))
        Et.append(planar_essential(theta, t[0], t[2]))
    X1, X2, Et = np.array(X1), np.array(X2), np.array(Et)
    E, sample = solve_planar_2pt(X1, X2)
    assert np.bincount(sample, minlength=S).max() <= 2
    nz = np.abs(E).reshape(-1, 9)[:, [0, 2, 4, 6, 8]]
    assert nz.max() == 0.0
    d = np.minimum(
        np.linalg.norm(E - Et[sample], axis=(1, 2)), np.linalg.norm(E + Et[sample], axis=(1, 2))
    )
    best = np.full(S, np.inf)
    np.minimum.at(best, sample, d)
    assert np.quantile(best, 0.99) < 1e-9 and best.max() < 1e-6
    # theta = pi
    R = rotation_y(np.pi)
    t = np.array([0.4, 0.0, 10.0])
    x1, x2, _ = make_scene(rng, 2, R, t, z_range=(3.0, 7.0), bounded=False)
    E, _ = solve_planar_2pt(x1, x2)
    assert min(err_up_to_sign(e, essential_from_pose(R, t)) for e in E) < 1e-9


@pytest.mark.parametrize("planar", [False, True])
def test_refinements_exact_noise_free(planar):
    rng = np.random.default_rng(4)
    for _ in range(5):
        theta, R, t = upright_pose(rng, planar)
        x1, x2, _ = make_scene(rng, 40, R, t)
        E = (refine_planar if planar else refine_upright)(x1, x2)
        assert err_up_to_sign(E, essential_from_pose(R, t)) < 1e-8
        assert is_essential(E)
    # minimal sizes of the least squares: 5 (upright), 3 (planar)
    x1, x2, _ = make_scene(rng, 5, R, t)
    E = (refine_planar if planar else refine_upright)(x1, x2)
    assert err_up_to_sign(E, essential_from_pose(R, t)) < 1e-8


@pytest.mark.parametrize("planar", [False, True])
@pytest.mark.parametrize(("noise_px", "rot_tol", "trans_tol"), [(0.5, 0.15, 1.0), (1.0, 0.3, 2.0)])
def test_refinements_noise_tolerance(planar, noise_px, rot_tol, trans_tol):
    """Median over 10 scenes of 100 points: rotation < rot_tol deg, direction < trans_tol deg."""
    rng = np.random.default_rng(5)
    errs = []
    for _ in range(10):
        theta, R, t = upright_pose(rng, planar)
        x1, x2, _ = make_scene(rng, 100, R, t, noise_px)
        E = (refine_planar if planar else refine_upright)(x1, x2)
        assert is_essential(E)
        errs.append(pose_error(E, x1, x2, R, t))
    assert_median_errors_below(errs, rot_tol, trans_tol)


def test_project_upright_is_the_exact_nearest_point():
    rng = np.random.default_rng(6)
    thetas = np.linspace(-np.pi, np.pi, 200001)
    for _ in range(5):
        F = rng.normal(size=(3, 3))
        E, theta, t = project_upright(F)
        assert is_upright(E) and is_essential(E)
        P = E * np.sum(E * F)  # scaled projection
        # brute force: for each theta the best t is linear; |E - F|^2 = |F|^2 - |g|^2 / 2
        Rs = rotation_y(thetas)
        eye = np.eye(3)
        g = np.stack(
            [np.einsum("ij,nij->n", F, np.cross(eye[k], Rs, axisb=1)) for k in range(3)], 1
        )
        best = np.sum(F * F) - np.max(np.sum(g * g, 1)) / 2
        assert np.sum((F - P) ** 2) <= best + 1e-12
        # the batched path agrees with the single-matrix path
        Eb, thb, tb = project_upright(np.stack([F, 2 * F]))
        np.testing.assert_allclose(Eb[0], E, atol=1e-12)
        np.testing.assert_allclose(Eb[1], E, atol=1e-12)
    # idempotent on upright essential matrices
    E0 = upright_essential(0.4, [0.3, 0.5, -0.2])
    assert err_up_to_sign(project_upright(E0)[0], E0) < 1e-14
    assert upright_structure_residual(E0) < 1e-14
    assert upright_structure_residual(essential_from_pose(np.eye(3), [0, 0, 1.0])) < 1e-14


def test_project_upright_keeps_the_vertical_part():
    """A tilted (not upright) E with a vertical baseline does not collapse E11 = E13 = 0."""
    tilt = 0.05
    ct, st = np.cos(tilt), np.sin(tilt)
    Rx = np.array([[1, 0, 0], [0, ct, -st], [0, st, ct]])
    for theta in (0.5, 1.2, -0.8):
        t = np.array([0.8, 0.3, -0.5])
        E_true = essential_from_pose(Rx @ rotation_y(theta) @ Rx.T, Rx @ t)
        E, th, _ = project_upright(E_true)
        s = np.sign(np.sum(E * E_true))
        assert np.hypot(E[0, 0], E[0, 2]) > 0.8 * np.hypot(E_true[0, 0], E_true[0, 2])
        phi = np.arctan2(-s * E[0, 0], -s * E[0, 2])
        assert abs(phi - np.arctan2(-E_true[0, 0], -E_true[0, 2])) < 0.1
        assert upright_structure_residual(E_true) > 1e-3


def test_project_planar():
    rng = np.random.default_rng(7)
    F = rng.normal(size=(3, 3))
    E = project_planar(F)
    assert is_essential(E)
    u = np.array([E[0, 1], E[2, 1]])
    w = np.array([E[1, 0], E[1, 2]])
    assert np.linalg.norm(u) == pytest.approx(np.linalg.norm(w))
    # directions of both halves are kept
    assert u[0] * F[2, 1] - u[1] * F[0, 1] == pytest.approx(0, abs=1e-12)
    assert w[0] * F[1, 2] - w[1] * F[1, 0] == pytest.approx(0, abs=1e-12)
    # Frobenius-nearest: no planar matrix built from perturbed (theta, t) is closer
    Es = E * np.sum(E * F)
    th, tx, tz = planar_params(Es)
    for _ in range(200):
        d = rng.normal(0, 0.05, 3)
        Ec = planar_essential(th + d[0], tx + d[1], tz + d[2])
        Ec *= np.sum(Ec * F)
        assert np.sum((F - Ec) ** 2) >= np.sum((F - Es) ** 2) - 1e-12
    E0 = planar_essential(0.3, 0.4, -0.9)
    assert err_up_to_sign(project_planar(5 * E0), E0) < 1e-14
    th, tx, tz = planar_params(E0)
    assert th == pytest.approx(0.3)
    with pytest.raises(DegenerateInputError):
        project_planar(np.diag([1.0, 2.0, 3.0]))


def test_structured_degenerate_inputs():
    rng = np.random.default_rng(8)
    theta, R, t = upright_pose(rng)
    x1, x2, _ = make_scene(rng, 20, R, t)
    with pytest.raises(TooFewPointsError, match=r"at least 5.*got 4"):
        refine_upright(x1[:4], x2[:4])
    with pytest.raises(TooFewPointsError, match=r"at least 3.*got 2"):
        refine_planar(x1[:2], x2[:2])
    with pytest.raises(DegenerateInputError, match="identical"):
        refine_upright(x1, np.tile(x2[:1], (20, 1)))
    bad = x2.copy()
    bad[5] = np.inf
    with pytest.raises(DegenerateInputError, match="non-finite"):
        refine_planar(x1, bad)
    # 3-D points on a line
    l1, l2 = line_matches(R, t, 20, y0=0.3, dy=0.1)
    with pytest.raises(DegenerateInputError, match="more than one essential"):
        refine_upright(l1, l2)
    # the 6-parameter fit alone reports the rank deficiency too
    with pytest.raises(DegenerateInputError):
        fit_upright_linear(as_homogeneous(l1), as_homogeneous(l2))
