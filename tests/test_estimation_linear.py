"""General essential matrix: normalized 8-point, Sampson distance, Hartley normalization."""

from __future__ import annotations

import numpy as np
import pytest
from _helpers import (
    assert_median_errors_below,
    assert_refuses_degenerate_points,
    line_matches,
    make_scene,
    pose_error,
    rot,
)

from epihome.errors import DegenerateInputError, InvalidParameterError, TooFewPointsError
from epihome.estimation import (
    as_homogeneous,
    essential_8point,
    essential_8point_batch,
    essential_from_pose,
    hartley_normalization,
    hartley_normalization_batch,
    project_to_essential,
    sampson_distance,
)

F_PX = 640.0  # focal length (px) used to convert pixel noise


def general_pose(rng):
    R = rot(rng.normal(size=3), rng.uniform(0.1, 0.5))
    t = rng.normal(size=3)
    return R, t / np.linalg.norm(t)


def err_up_to_sign(E, E_true):
    return min(np.linalg.norm(E - E_true), np.linalg.norm(E + E_true))


def test_8point_exact_noise_free():
    rng = np.random.default_rng(1)
    for _ in range(5):
        R, t = general_pose(rng)
        x1, x2, _ = make_scene(rng, 60, R, t)
        E = essential_8point(x1, x2)
        assert err_up_to_sign(E, essential_from_pose(R, t)) < 1e-8
        assert np.linalg.norm(E) == pytest.approx(1.0)


def test_8point_minimal_8_points_and_homogeneous_input():
    rng = np.random.default_rng(2)
    R, t = general_pose(rng)
    x1, x2, _ = make_scene(rng, 8, R, t)
    E = essential_8point(x1, x2)
    assert err_up_to_sign(E, essential_from_pose(R, t)) < 1e-8
    # (N, 3) homogeneous with arbitrary scale gives the same matrix
    w = rng.uniform(0.5, 3.0, 8)[:, None]
    h1 = np.column_stack((x1, np.ones(8))) * w
    h2 = np.column_stack((x2, np.ones(8))) * w[::-1]
    assert err_up_to_sign(essential_8point(h1, h2), E) < 1e-12


def test_projection_onto_essential_manifold():
    rng = np.random.default_rng(3)
    F = rng.normal(size=(4, 3, 3))
    E = project_to_essential(F)
    s = np.linalg.svd(E, compute_uv=False)
    np.testing.assert_allclose(s[:, 0], s[:, 1], atol=1e-14)
    np.testing.assert_allclose(s[:, 2], 0.0, atol=1e-14)
    np.testing.assert_allclose(np.linalg.norm(E, axis=(1, 2)), 1.0)
    # an essential matrix is its own projection (up to scale)
    R, t = general_pose(rng)
    E0 = essential_from_pose(R, t)
    assert err_up_to_sign(project_to_essential(3.0 * E0), E0) < 1e-14


@pytest.mark.parametrize(("noise_px", "rot_tol", "trans_tol"), [(0.5, 0.5, 2.0), (1.0, 1.0, 4.0)])
def test_8point_noise_tolerance(noise_px, rot_tol, trans_tol):
    """Median over 10 scenes of 200 points: rotation < rot_tol deg, direction < trans_tol deg."""
    rng = np.random.default_rng(4)
    errs = []
    for _ in range(10):
        R, t = general_pose(rng)
        x1, x2, _ = make_scene(rng, 200, R, t, noise_px)
        errs.append(pose_error(essential_8point(x1, x2), x1, x2, R, t))
    assert_median_errors_below(errs, rot_tol, trans_tol)


def test_8point_batch_matches_single():
    rng = np.random.default_rng(5)
    R, t = general_pose(rng)
    x1, x2, _ = make_scene(rng, 80, R, t, 0.5)
    h1, h2 = as_homogeneous(x1), as_homogeneous(x2)
    idx = np.array([rng.choice(80, 8, replace=False) for _ in range(6)])
    Eb = essential_8point_batch(h1[idx], h2[idx])
    assert Eb.shape == (6, 3, 3)
    for k in range(6):
        assert err_up_to_sign(Eb[k], essential_8point(h1[idx[k]], h2[idx[k]])) < 1e-8


def test_weighted_8point_ignores_zero_weight_outliers():
    rng = np.random.default_rng(6)
    R, t = general_pose(rng)
    x1, x2, inl = make_scene(rng, 60, R, t, outliers=0.3)
    E = essential_8point(x1, x2, weights=inl.astype(float))
    assert err_up_to_sign(E, essential_from_pose(R, t)) < 1e-8
    assert err_up_to_sign(essential_8point(x1, x2), essential_from_pose(R, t)) > 1e-3


def test_8point_degenerate_inputs():
    rng = np.random.default_rng(7)
    R, t = general_pose(rng)
    x1, x2, _ = make_scene(rng, 20, R, t)
    with pytest.raises(TooFewPointsError, match=r"at least 8.*got 7"):
        essential_8point(x1[:7], x2[:7])
    assert_refuses_degenerate_points(essential_8point, x1, x2, row=3)
    with pytest.raises(DegenerateInputError, match="more than one essential"):
        essential_8point(*line_matches(R, t, 20))
    with pytest.raises(InvalidParameterError):
        essential_8point(x1, x2[:10])
    with pytest.raises(InvalidParameterError):
        essential_8point(x1[:, :1], x2)


def test_sampson_distance_vectorized_and_first_order():
    rng = np.random.default_rng(8)
    R, t = general_pose(rng)
    x1, x2, _ = make_scene(rng, 30, R, t)
    E = essential_from_pose(R, t)
    np.testing.assert_allclose(sampson_distance(E, x1, x2), 0.0, atol=1e-15)
    # stack of hypotheses -> (H, N), equal to one-by-one, invariant to the scale of E
    Es = np.stack([E, project_to_essential(E + 0.01 * rng.normal(size=(3, 3))), -2.5 * E])
    x2n = x2 + rng.normal(0, 1e-3, x2.shape)
    D = sampson_distance(Es, x1, x2n)
    assert D.shape == (3, 30)
    for k in range(3):
        np.testing.assert_allclose(D[k], sampson_distance(Es[k], x1, x2n), rtol=1e-10)
    np.testing.assert_allclose(D[0], D[2], rtol=1e-10)
    # moving x2 off its epipolar line by delta along the line normal: the Sampson distance is
    # |delta| |l2| / sqrt(|l1|^2 + |l2|^2) to first order (l2 = (E x1)_12, l1 = (E^T x2)_12)
    h1, h2 = as_homogeneous(x1), as_homogeneous(x2)
    l2 = (h1 @ E.T)[:, :2]
    l1 = (h2 @ E)[:, :2]
    delta = 1e-6
    moved = x2 + delta * l2 / np.linalg.norm(l2, axis=1, keepdims=True)
    expected = (
        delta * np.linalg.norm(l2, axis=1) / np.sqrt(np.sum(l1**2, axis=1) + np.sum(l2**2, axis=1))
    )
    np.testing.assert_allclose(sampson_distance(E, x1, moved), expected, rtol=1e-4)


def test_hartley_normalization():
    rng = np.random.default_rng(9)
    x = as_homogeneous(rng.normal([0.2, -0.1], [0.3, 0.1], (50, 2)))
    xn, T = hartley_normalization(x)
    np.testing.assert_allclose(xn[:, :2].mean(axis=0), 0.0, atol=1e-14)
    assert np.mean(np.linalg.norm(xn[:, :2], axis=1)) == pytest.approx(np.sqrt(2))
    np.testing.assert_allclose(x @ T.T, xn, atol=1e-14)
    xb, Tb = hartley_normalization_batch(np.stack([x, 2 * x - 1]))
    np.testing.assert_allclose(xb[0], xn)
    np.testing.assert_allclose(Tb[0], T)
