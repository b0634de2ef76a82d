"""Dominant-plane check (epihome.estimation.degeneracy), built from known poses.

Scenes: 500 matches seen by a 640 x 480 px camera (focal 640 px) before and after a motion
``X2 = R X1 + t``, 0.5 px noise on both views, 10-20 % outliers uniform in image 2; threshold
``tau = 1.5 px`` (the project's rule, 3 sigma). Points lie on a wall ``n^T X1 = d`` (d = 5 m,
tilted), in a 3-D cloud (depths 3-10 m) or both.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from epihome.errors import DegenerateInputError, InvalidParameterError, TooFewPointsError
from epihome.estimation import EssentialEstimate, make_estimator, relative_pose_error
from epihome.estimation.degeneracy import PlaneCheck, check_plane, homographies_4pt

F_PX = 640.0
N = 500
TAU = 1.5 / F_PX
R_TRUE = Rotation.from_euler("xyz", [3.0, -8.0, 4.0], degrees=True).as_matrix()
T_TRUE = np.array([0.6, 0.1, 0.2])
NORMAL = np.array([0.2, -0.1, 1.0]) / np.linalg.norm([0.2, -0.1, 1.0])
DIST = 5.0


def _bearings(rng, n):
    uv = np.column_stack((rng.uniform(-0.5, 0.5, n), rng.uniform(-0.375, 0.375, n)))
    return np.column_stack((uv, np.ones(n)))


def wall(rng, n):
    x = _bearings(rng, n)
    return x * (DIST / (x @ NORMAL))[:, None]


def cloud(rng, n, depth=(3.0, 10.0)):
    return _bearings(rng, n) * rng.uniform(*depth, n)[:, None]


def observe(rng, X1, R=R_TRUE, t=T_TRUE, noise_px=0.5, outliers=0.15):
    X2 = X1 @ R.T + t
    assert np.all(X1[:, 2] > 0) and np.all(X2[:, 2] > 0)
    n = len(X1)
    x1 = X1[:, :2] / X1[:, 2:] + rng.normal(0, noise_px / F_PX, (n, 2))
    x2 = X2[:, :2] / X2[:, 2:] + rng.normal(0, noise_px / F_PX, (n, 2))
    bad = rng.choice(n, int(round(outliers * n)), replace=False)
    x2[bad] = _bearings(rng, len(bad))[:, :2]
    return x1, x2


def true_h() -> np.ndarray:
    H = R_TRUE + np.outer(T_TRUE, NORMAL) / DIST
    return H / np.linalg.svd(H, compute_uv=False)[1]  # the scale check_plane returns


def pose_errors(pc: PlaneCheck, R=R_TRUE, t=T_TRUE) -> list[tuple[float, float]]:
    return [relative_pose_error(Rc, tc, R, t) for Rc, tc in pc.candidates]


@pytest.mark.parametrize(("seed", "outliers"), [(0, 0.1), (1, 0.2)])
def test_wall_is_a_dominant_plane_with_the_true_homography_and_motion(seed, outliers):
    rng = np.random.default_rng(seed)
    x1, x2 = observe(rng, wall(rng, N), outliers=outliers)
    pc = check_plane(x1, x2, TAU, seed=seed)
    assert pc.dominant_plane, pc.reason
    assert pc.gric_h < pc.gric_e
    assert np.abs(pc.H - true_h()).max() < 5e-3
    assert pc.n_h_inliers >= 0.95 * (1 - outliers) * N
    assert pc.plane_fraction == pytest.approx(1.0, abs=0.03)
    errs = pose_errors(pc)
    assert errs and min(max(e) for e in errs) < 1.0, errs
    for R, t in pc.candidates:
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
        assert np.linalg.norm(t) == pytest.approx(1.0)
    assert "a dominant plane" in pc.reason and "\n" not in pc.reason


@pytest.mark.parametrize("seed", [0, 1])
def test_3d_scene_has_no_dominant_plane(seed):
    rng = np.random.default_rng(seed)
    x1, x2 = observe(rng, cloud(rng, N))
    pc = check_plane(x1, x2, TAU, seed=seed)
    assert not pc.dominant_plane, pc.reason
    assert pc.gric_h > pc.gric_e + 300  # a clear margin, not a coin toss
    assert pc.plane_fraction < 0.3 and pc.candidates == []
    assert "3-D structure" in pc.reason


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4, 5])
def test_90_percent_on_a_plane_is_reported_as_a_dominant_plane(seed):
    """Documented decision: GRIC prefers the homography down to ~75 % of the explained matches
    on the plane, so 90 % is a dominant plane; the 10 % off it pick the right motion."""
    rng = np.random.default_rng(seed)
    X1 = np.vstack((wall(rng, 450), cloud(rng, 50, (2.0, 4.0))))  # off-plane: well in front
    x1, x2 = observe(rng, X1)
    pc = check_plane(x1, x2, TAU, seed=seed)
    assert pc.plane_fraction == pytest.approx(0.9, abs=0.03)
    assert pc.dominant_plane, pc.reason
    assert pc.candidates
    rot_err, t_err = relative_pose_error(*pc.candidates[0], R_TRUE, T_TRUE)
    assert rot_err < 1.0 and t_err < 1.0


def test_a_plane_only_essential_fit_is_replaced_by_the_homography_motion():
    """A plane fits every E = [t']_x H: an essential fit that stopped at such a model explains
    the plane but not the matches off it. The decomposition's true motion explains both and
    replaces it (and the reason says so); the plane fraction is then the true 0.9."""
    rng = np.random.default_rng(4)
    X1 = np.vstack((wall(rng, 450), cloud(rng, 50, (2.0, 4.0))))
    x1, x2 = observe(rng, X1)
    wrong_t = np.array([0.1, 0.9, -0.3])
    E_wrong = np.cross(np.eye(3), wrong_t / np.linalg.norm(wrong_t)).T @ true_h()  # [t']_x H
    h1 = np.column_stack((x1, np.ones(N)))
    h2 = np.column_stack((x2, np.ones(N)))
    r = np.abs(np.einsum("ni,ij,nj->n", h2, E_wrong, h1))
    grad = np.hypot(*(h1 @ E_wrong.T)[:, :2].T) ** 2 + np.hypot(*(h2 @ E_wrong)[:, :2].T) ** 2
    res = r / np.sqrt(grad)
    plane_only = EssentialEstimate(E_wrong, res <= TAU, 1, "plane only", residuals=res)
    assert plane_only.n_inliers < 0.9 * N * 0.85 + 10  # the plane's inliers, few off it
    pc = check_plane(x1, x2, TAU, essential=plane_only)
    assert "replaces the essential model" in pc.reason, pc.reason
    assert pc.n_e_inliers > plane_only.n_inliers + 20
    assert pc.plane_fraction == pytest.approx(0.9, abs=0.03)
    assert pc.dominant_plane
    rot_err, t_err = relative_pose_error(*pc.candidates[0], R_TRUE, T_TRUE)
    assert rot_err < 1.0 and t_err < 1.0
    # a right essential fit is kept as it is
    good = check_plane(x1, x2, TAU, seed=4)
    assert "replaces" not in good.reason


def test_pure_rotation_is_a_dominant_plane():
    """A rotation is a homography (H = R): dominant_plane True; check_parallax tells it apart.
    The decomposition's translation (|t| / d ~ noise) has no meaningful direction and its normal
    is undetermined, so the visibility test may keep no candidate (here it keeps none); any kept
    has the true rotation."""
    rng = np.random.default_rng(3)
    R = Rotation.from_euler("xyz", [5.0, -10.0, 3.0], degrees=True).as_matrix()
    x1, x2 = observe(rng, cloud(rng, N, (2.0, 10.0)), R=R, t=np.zeros(3))
    pc = check_plane(x1, x2, TAU)
    assert pc.dominant_plane, pc.reason
    assert np.abs(pc.H - R).max() < 5e-3
    assert pc.n_h_inliers >= 0.95 * 0.85 * N
    for Rc, _ in pc.candidates:
        assert relative_pose_error(Rc, [1, 0, 0], R, [1, 0, 0])[0] < 1.0


def test_bad_input_raises_clearly():
    rng = np.random.default_rng(4)
    x1, x2 = observe(rng, wall(rng, 20), outliers=0.0)
    with pytest.raises(TooFewPointsError, match="at least 4"):
        check_plane(x1[:3], x2[:3], TAU)
    bad = x1.copy()
    bad[5, 1] = np.nan
    with pytest.raises(DegenerateInputError, match="non-finite"):
        check_plane(bad, x2, TAU)
    with pytest.raises(InvalidParameterError, match="shape"):
        check_plane(np.ones((20, 4)), x2, TAU)
    with pytest.raises(InvalidParameterError, match="20 points but x2 has 19"):
        check_plane(x1, x2[:19], TAU)
    for tau in (0.0, -1.0, np.nan):
        with pytest.raises(InvalidParameterError, match="tau"):
            check_plane(x1, x2, tau)
    line = np.column_stack((np.linspace(-0.3, 0.3, 20), np.zeros(20)))
    with pytest.raises(DegenerateInputError, match="homography"):
        check_plane(line, line * 1.1, TAU)
    est = make_estimator("5point", threshold=TAU)(x1, x2)
    with pytest.raises(InvalidParameterError, match="these 19 matches"):
        check_plane(x1[:19], x2[:19], TAU, essential=est)


def test_minimal_solver_is_exact_and_batched():
    rng = np.random.default_rng(5)
    X1 = wall(rng, 4 * 50)
    x1 = np.column_stack((X1[:, :2] / X1[:, 2:], np.ones(len(X1))))
    X2 = X1 @ R_TRUE.T + T_TRUE
    x2 = np.column_stack((X2[:, :2] / X2[:, 2:], np.ones(len(X2))))
    Hs = homographies_4pt(x1.reshape(50, 4, 3), x2.reshape(50, 4, 3))
    Ht = true_h() / np.linalg.norm(true_h())
    Hs *= np.sign(np.einsum("sij,ij->s", Hs, Ht))[:, None, None]
    np.testing.assert_allclose(Hs, np.broadcast_to(Ht, Hs.shape), atol=1e-9)
    same = np.repeat(x1[:1], 4, axis=0)[None]  # repeated point: rank < 8
    assert np.isnan(homographies_4pt(same, same)).all()


@pytest.mark.parametrize("kind", ["wall", "cloud"])
def test_reusing_the_essential_estimate_gives_the_same_decision(kind):
    rng = np.random.default_rng(6)
    x1, x2 = observe(rng, wall(rng, N) if kind == "wall" else cloud(rng, N))
    inside = check_plane(x1, x2, TAU, seed=0)
    est = make_estimator("5point", threshold=TAU, seed=0)(x1, x2)
    reused = check_plane(x1, x2, TAU, seed=0, essential=est)
    assert reused.dominant_plane == inside.dominant_plane == (kind == "wall")
    assert reused.gric_e == inside.gric_e and reused.n_e_inliers == inside.n_e_inliers
    assert reused.gric_h == inside.gric_h and reused.reason == inside.reason
    # without residuals the Sampson distances come from E
    bare = EssentialEstimate(est.E, est.inliers, est.n_iterations, est.method)
    from_e = check_plane(x1, x2, TAU, seed=0, essential=bare)
    assert from_e.dominant_plane == inside.dominant_plane
    assert from_e.gric_e == pytest.approx(inside.gric_e, rel=1e-9)
    # an essential fit that failed: the homography's consensus alone decides
    failed = check_plane(x1, x2, TAU, essential=DegenerateInputError("rank deficient"))
    assert failed.dominant_plane == (kind == "wall") and failed.gric_e == np.inf
    assert "no essential matrix" in failed.reason and "rank deficient" in failed.reason
