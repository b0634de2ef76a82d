"""General 6-DoF two-view geometry: the five-point solver in LO-MSAC with the non-linear
refinement on the essential manifold (issue #13)."""

from __future__ import annotations

import numpy as np
import pytest

from epihome.errors import DegenerateInputError, TooFewPointsError
from epihome.estimation import (
    RobustEstimator,
    decompose_essential,
    make_estimator,
    relative_pose_error,
)
from epihome.estimation.upright import rotation_y

F_PX = 640.0


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    k = axis / np.linalg.norm(axis)
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * K @ K


def _pair(rng, n: int, noise_px: float, outliers: float, upright: bool = False):  # noqa: ANN001, ANN202
    if upright:
        R = rotation_y(np.radians(rng.uniform(-30, 30)))
    else:
        R = _rotation(rng.normal(size=3), np.radians(rng.uniform(0.0, 30.0)))
    t = rng.normal(size=3)
    t /= np.linalg.norm(t)
    X = np.column_stack([rng.uniform(-3, 3, 4 * n), rng.uniform(-2, 2, 4 * n),
                         rng.uniform(3, 10, 4 * n)])  # fmt: skip
    X2 = X @ R.T + t
    keep = X2[:, 2] > 0.5
    X, X2 = X[keep][:n], X2[keep][:n]
    x1 = X[:, :2] / X[:, 2:] + rng.normal(scale=noise_px / F_PX, size=(n, 2))
    x2 = X2[:, :2] / X2[:, 2:] + rng.normal(scale=noise_px / F_PX, size=(n, 2))
    k = int(round(outliers * n))
    x2[:k] = rng.uniform(-0.5, 0.5, (k, 2))
    return x1, x2, R, t, k


def _errors(solver: str, trials: int, n: int, noise: float, outl: float, **kw):  # noqa: ANN003, ANN202
    rng = np.random.default_rng(11)
    out = []
    for trial in range(trials):
        x1, x2, R, t, _ = _pair(rng, n, noise, outl)
        est = RobustEstimator(solver, threshold_px=1.0, focal_px=F_PX, seed=trial, **kw)
        try:
            e = est(x1, x2)
            Rh, th, _ = decompose_essential(e.E, x1[e.inliers], x2[e.inliers])
            out.append(relative_pose_error(Rh, th, R, t))
        except Exception:  # noqa: BLE001 (a failure is a result here)
            out.append((180.0, 180.0))
    return np.array(out)


def test_five_point_recovers_general_motion_under_noise_and_outliers():
    err = _errors("5point", 40, 100, 0.5, 0.2)
    rot, tra = np.median(err, axis=0)
    # measured 0.094 / 0.220 deg on these 40 pairs
    assert rot < 0.15 and tra < 0.5, (rot, tra)
    assert np.mean(np.max(err, axis=1) > 5.0) == 0.0


def test_the_manifold_refinement_lowers_the_errors():
    with_lm = _errors("5point", 40, 100, 0.5, 0.2)
    without = _errors("5point", 40, 100, 0.5, 0.2, final_refinement=False)
    # measured: mean errors 0.098 / 0.255 deg against 0.140 / 0.407 without; medians 0.094 /
    # 0.221 against 0.101 / 0.335
    assert np.all(np.mean(with_lm, axis=0) < 0.85 * np.mean(without, axis=0))
    assert np.median(with_lm[:, 1]) < 0.8 * np.median(without[:, 1])


def test_five_point_on_few_points_and_many_outliers():
    # a threshold at the noise level drops about half the inliers: measured 12.5 % failures
    # over these 40 pairs (the 8-point solver: 92.5 %; see benchmarks/README.md for MAGSAC
    # and PoseLib)
    err = _errors("5point", 40, 30, 1.0, 0.4)
    assert np.mean(np.max(err, axis=1) > 5.0) <= 0.25


def test_an_exact_plane_is_named_in_the_degeneracy_error_and_noise_lifts_it():
    # every point on one plane, noise-free: the consensus set's 8-point system has rank 6
    rng = np.random.default_rng(0)
    X = np.c_[rng.uniform(-2, 2, 100), rng.uniform(-1, 1, 100), np.zeros(100)]
    X[:, 2] = 5.0 + 0.3 * X[:, 0]
    X2 = X @ rotation_y(0.2).T + np.array([0.5, 0.1, 0.2])
    x1, x2 = X[:, :2] / X[:, 2:], X2[:, :2] / X2[:, 2:]
    with pytest.raises(DegenerateInputError, match="one scene plane .*check_plane"):
        make_estimator("5point", seed=0)(x1, x2)
    e = make_estimator("5point", seed=0)(x1 + rng.normal(0, 0.5 / 640, x1.shape), x2)
    assert np.count_nonzero(e.inliers) >= 90


def test_five_point_finds_the_inliers_and_names_itself():
    rng = np.random.default_rng(5)
    x1, x2, _, _, k = _pair(rng, 120, 0.5, 0.25)
    e = make_estimator("5point", threshold=1.0 / F_PX, seed=0)(x1, x2)
    assert e.method == "5point" and e.structure_ok
    assert not e.inliers[:k].any() or e.inliers[:k].mean() < 0.05  # the outliers are out
    assert e.inliers[k:].mean() > 0.9
    with pytest.raises(TooFewPointsError):
        RobustEstimator("5point")(x1[:4], x2[:4])


def test_upright_refinement_keeps_the_structure():
    rng = np.random.default_rng(2)
    x1, x2, R, t, _ = _pair(rng, 100, 0.5, 0.1, upright=True)
    e = RobustEstimator("upright", threshold_px=1.0, focal_px=F_PX, seed=0,
                        final_refinement=True)(x1, x2)  # fmt: skip
    E = e.E
    # the upright form [[a, b, c], [d, 0, e], [-c, f, a]]
    assert E[1, 1] == pytest.approx(0.0, abs=1e-12)
    assert E[0, 0] == pytest.approx(E[2, 2], abs=1e-12)
    assert E[0, 2] == pytest.approx(-E[2, 0], abs=1e-12)
    Rh, th, _ = decompose_essential(E, x1[e.inliers], x2[e.inliers])
    assert max(relative_pose_error(Rh, th, R, t)) < 1.0


def test_a_real_rectified_stereo_pair_beats_magsac():
    # scikit-image's Middlebury 2014 motorcycle pair (Nesic, Westling, Wang, Kitajima,
    # Krathwohl, Scharstein; shipped with scikit-image, calibration from its docstring):
    # rectified, so R = I and the right camera sits along +x (t = (-1, 0, 0))
    import cv2
    from skimage import data

    from epihome.perception.camera import PinholeCamera
    from epihome.perception.features import detect_and_match

    left, right, _ = data.stereo_motorcycle()
    f, cx, cy, dcx = 994.978, 311.193, 254.877, 31.086
    cam0 = PinholeCamera.from_intrinsics(f, f, cx, cy, 741, 500, origin_px=(0.0, 0.0))
    cam1 = PinholeCamera.from_intrinsics(f, f, cx + dcx, cy, 741, 500, origin_px=(0.0, 0.0))
    gray = [cv2.cvtColor(im, cv2.COLOR_RGB2GRAY) for im in (left, right)]
    m = detect_and_match(*gray)
    x1, x2 = cam0.normalize(m.uv1), cam1.normalize(m.uv2)
    R_true, t_true = np.eye(3), np.array([-1.0, 0.0, 0.0])
    ours = []
    for seed in range(3):  # the answer must not hang on the seed
        e = make_estimator("5point", threshold=1.0 / f, seed=seed)(x1, x2)
        R, t, _ = decompose_essential(e.E, x1[e.inliers], x2[e.inliers])
        ours.append(relative_pose_error(R, t, R_true, t_true))
    E, mask = cv2.findEssentialMat(x1[:, :2], x2[:, :2], np.eye(3), cv2.USAC_MAGSAC, 0.999, 1 / f)
    _, R, t, _ = cv2.recoverPose(E[:3], x1[:, :2], x2[:, :2], np.eye(3), mask=mask)
    magsac = relative_pose_error(R, t.ravel(), R_true, t_true)
    worst = np.max(ours, axis=0)
    assert worst[0] <= max(magsac[0], 0.1) and worst[1] <= max(magsac[1], 1.0), (ours, magsac)


def test_refinement_tolerance_is_checked_and_loose_is_enough():
    from epihome.errors import InvalidParameterError
    from epihome.estimation import refine_essential

    rng = np.random.default_rng(8)
    x1, x2, R, t, k = _pair(rng, 150, 0.5, 0.0)
    e0 = RobustEstimator("5point", threshold_px=1.0, focal_px=F_PX, seed=0,
                         final_refinement=False)(x1, x2)  # fmt: skip
    tight = refine_essential(e0.E, x1, x2, loss="cauchy", scale=1 / F_PX, rtol=1e-12)
    loose = refine_essential(e0.E, x1, x2, loss="cauchy", scale=1 / F_PX, rtol=1e-6)
    assert loose.iterations <= tight.iterations
    assert loose.cost_after <= tight.cost_after * (1 + 1e-5)
    with pytest.raises(InvalidParameterError, match="rtol"):
        refine_essential(e0.E, x1, x2, loss="cauchy", scale=1 / F_PX, rtol=-1.0)


# --------------------------------------------------------------------------------------------
# the estimate's pose, the stopping bound's support, the polish's stopping rule
# --------------------------------------------------------------------------------------------
def test_the_five_point_estimate_carries_its_pose_by_the_inliers_cheirality():
    from epihome.estimation import EssentialEstimate, essential_from_pose

    rng = np.random.default_rng(21)
    for trial in range(10):
        x1, x2, R, t, _ = _pair(rng, 100, 0.5, 0.2)
        e = RobustEstimator("5point", threshold_px=1.0, focal_px=F_PX, seed=trial)(x1, x2)
        assert e.R is not None and e.t is not None
        assert np.allclose(e.R @ e.R.T, np.eye(3), atol=1e-12) and np.linalg.det(e.R) > 0
        assert np.linalg.norm(e.t) == pytest.approx(1.0)
        # E is [t]_x R at unit norm, and the pose is the inliers' cheirality choice
        assert np.allclose(e.E, essential_from_pose(e.R, e.t), atol=1e-12)
        Rd, td, _ = decompose_essential(e.E, x1[e.inliers], x2[e.inliers])
        assert np.allclose(Rd, e.R, atol=1e-9) and np.allclose(td, e.t, atol=1e-9)
        assert max(relative_pose_error(e.R, e.t, R, t)) < 2.0
    # estimators without a pose leave it to decompose_essential
    x1, x2, *_ = _pair(rng, 100, 0.5, 0.2, upright=True)
    assert RobustEstimator("upright", threshold_px=1.0, focal_px=F_PX, seed=0)(x1, x2).R is None
    f = RobustEstimator("5point", threshold_px=1.0, focal_px=F_PX, seed=0, final_refinement=False)
    assert f(x1, x2).R is None
    with pytest.raises(Exception, match="both R and t"):
        EssentialEstimate(np.eye(3), np.ones(3, bool), 1, "x", R=np.eye(3))


def test_the_stopping_bound_counts_the_true_matches_beyond_the_threshold():
    """A 1 px threshold over 0.5 px noise keeps 84 % of the inliers: the plain count asks
    for ~2.5x the samples the true inlier ratio needs. The wider support (2 tau, less the
    outliers expected there by chance) ends sampling after the first round in most pairs,
    without raising the errors."""
    from epihome.errors import InvalidParameterError

    rng = np.random.default_rng(31)
    drawn = {1.0: [], 2.0: []}
    err = {1.0: [], 2.0: []}
    for trial in range(30):
        x1, x2, R, t, _ = _pair(rng, 100, 0.5, 0.2)
        for k in drawn:
            est = RobustEstimator("5point", threshold_px=1.0, focal_px=F_PX, seed=trial,
                                  support_factor=k)  # fmt: skip
            e = est(x1, x2)
            drawn[k].append(e.n_iterations)
            err[k].append(max(relative_pose_error(e.R, e.t, R, t)))
    # measured: medians 20 and 60 samples; errors alike
    assert np.median(drawn[2.0]) == 20 and np.median(drawn[1.0]) >= 40, drawn
    assert np.median(err[2.0]) < 1.2 * np.median(err[1.0]) and max(err[2.0]) < 5.0
    # pure outliers: the chance correction keeps the wide count from inventing support
    est = RobustEstimator("5point", threshold_px=1.0, focal_px=F_PX, seed=0)
    d2 = rng.uniform(0.0, 0.5, 1000) ** 2  # residuals of random matches (normalized units)
    assert est._support(d2) <= np.count_nonzero(d2 <= est.threshold**2) + 5
    assert RobustEstimator("upright").support_factor == 1.0
    for bad in (0.5, float("nan"), "2", True):
        with pytest.raises(InvalidParameterError, match="support_factor"):
            RobustEstimator("5point", support_factor=bad)


def test_the_polish_stops_when_a_step_is_small_against_the_pose_noise():
    """The absolute tolerance ends the LM earlier than its relative default, within the
    noise: the stopped pose is within a fraction of the pose's own error of the converged."""
    from epihome.estimation.refine import refine_checked

    rng = np.random.default_rng(41)
    x1, x2, R, t, _ = _pair(rng, 150, 0.5, 0.2)
    h1 = np.column_stack((x1, np.ones(len(x1))))
    h2 = np.column_stack((x2, np.ones(len(x2))))
    e0 = RobustEstimator("5point", threshold_px=1.0, focal_px=F_PX, seed=0,
                         final_refinement=False)(x1, x2)  # fmt: skip
    full = refine_checked(e0.E, h1, h2, "general", 1 / F_PX, max_iter=50)
    sigma2 = float(np.mean(e0.residuals[e0.inliers] ** 2))
    early = refine_checked(e0.E, h1, h2, "general", 1 / F_PX, max_iter=50,
                           atol=0.5 * 0.3**2 * sigma2)  # fmt: skip
    assert early.converged and early.iterations < full.iterations
    Rf_, tf_, _ = decompose_essential(full.E, x1, x2)
    Re_, te_, _ = decompose_essential(early.E, x1, x2)
    gap = max(relative_pose_error(Re_, te_, Rf_, tf_))
    noise = max(relative_pose_error(Rf_, tf_, R, t))
    assert gap < 0.3 * max(noise, 0.05), (gap, noise)
    # the general manifold starts from any of E0's four poses: the same E as the public path
    from epihome.estimation import refine_essential

    pub = refine_essential(e0.E, x1, x2, loss="cauchy", scale=1 / F_PX, max_iter=50)
    assert min(np.abs(pub.E - full.E).max(), np.abs(pub.E + full.E).max()) < 1e-6
