"""Robust estimators: vectorized LO-MSAC (upright / planar / 8-point) and the OpenCV wrapper."""

from __future__ import annotations

import math

import numpy as np
import pytest
from _helpers import assert_refuses_degenerate_points, corrupt, line_matches

from epihome.errors import (
    DegenerateInputError,
    InvalidParameterError,
    NoConsensusError,
    TooFewPointsError,
)
from epihome.estimation import (
    DEFAULT_THRESHOLD,
    EssentialEstimate,
    EssentialEstimator,
    OpenCVEstimator,
    Ransac,
    RobustEstimator,
    decompose_essential,
    essential_from_pose,
    make_estimator,
    relative_pose_error,
    rotation_y,
    skew,
)
from epihome.estimation.robust import poisson_upper

F_PX = 640.0
K_TRUE = np.diag([F_PX, F_PX, 1.0])


def make_scene(rng, n, R, t, noise_px=0.0, outliers=0.0, K_true=K_TRUE, K_used=K_TRUE):
    """Correspondences of points in front of both cameras (``X2 = R X1 + t``), 640 x 480 px.

    Imaged with ``K_true`` (pixel noise added there, outliers uniform in the image) and
    normalized with ``K_used`` (a wrong ``K_used`` simulates a calibration error).
    """
    Kti = np.linalg.inv(K_true)
    rows = []
    while sum(len(r) for r in rows) < n:
        m = 4 * n
        uv = np.column_stack((rng.uniform(-320, 320, m), rng.uniform(-240, 240, m), np.ones(m)))
        X1 = (uv @ Kti.T) * rng.uniform(3.0, 10.0, m)[:, None]
        X2 = X1 @ np.asarray(R).T + t
        p2 = X2 @ K_true.T
        ok = X2[:, 2] > 0.5
        p2 = p2[:, :2] / p2[:, 2:]
        ok &= (np.abs(p2[:, 0]) < 320) & (np.abs(p2[:, 1]) < 240)
        rows.append(np.column_stack((uv[:, :2], p2))[ok])
    P = np.concatenate(rows)[:n]
    u1, u2 = P[:, :2].copy(), P[:, 2:].copy()
    inl = corrupt(rng, u1, u2, noise_px, outliers, f_px=1.0)  # in pixels
    Kui = np.linalg.inv(K_used)
    h1 = np.column_stack((u1, np.ones(n))) @ Kui.T
    h2 = np.column_stack((u2, np.ones(n))) @ Kui.T
    return h1[:, :2] / h1[:, 2:], h2[:, :2] / h2[:, 2:], inl


def upright_pose(rng, planar=False):
    theta = rng.uniform(-0.7, 0.7)
    t = np.array([rng.uniform(-1, 1), 0.0, rng.uniform(-1, 1)])
    if not planar:
        t[1] = rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 1.0)  # clear vertical baseline
    return rotation_y(theta), t / np.linalg.norm(t)


def general_pose(rng):
    k = rng.normal(size=3)
    K = skew(k / np.linalg.norm(k))
    a = rng.uniform(0.1, 0.4)
    R = np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K
    t = rng.normal(size=3)
    return R, t / np.linalg.norm(t)


def err_up_to_sign(E, E_true):
    return min(np.linalg.norm(E - E_true), np.linalg.norm(E + E_true))


def pose_errors(est, x1, x2, R, t):
    Re, te, _ = decompose_essential(est.E, x1[est.inliers], x2[est.inliers])
    return relative_pose_error(Re, te, R, t)


def estimator(name, seed=0, **kw):
    if name.startswith("opencv"):
        return make_estimator(name, **kw)
    return make_estimator(name, seed=seed, **kw)


CASES = [("upright", False), ("8point", False), ("planar", True), ("opencv", False)]


@pytest.mark.parametrize(
    ("name", "planar", "tol"), [*[(n, p, 1e-8) for n, p in CASES], ("opencv_magsac", False, 1e-5)]
)
def test_noise_free_exact(name, planar, tol):
    """Noise-free, no outliers: E to 1e-8 (OpenCV's MAGSAC++ refines only to ~1e-6)."""
    rng = np.random.default_rng(10)
    for _ in range(3):
        R, t = upright_pose(rng, planar) if name != "8point" else general_pose(rng)
        if name.startswith("opencv"):
            R, t = general_pose(rng)
        x1, x2, _ = make_scene(rng, 60, R, t)
        est = estimator(name)(x1, x2)
        assert isinstance(est, EssentialEstimate)
        assert err_up_to_sign(est.E, essential_from_pose(R, t)) < tol
        assert est.inliers.all() and est.n_inliers == 60
        assert np.linalg.norm(est.E) == pytest.approx(1.0)
        assert est.residuals is not None and est.residuals.max() < 1e-6


# (solver, planar data, N, outlier fraction) -> median rotation / direction tolerances (deg)
ROBUST = [
    ("upright", False, 150, 0.0, 0.1, 1.0),
    ("upright", False, 150, 0.3, 0.1, 1.0),
    ("upright", False, 150, 0.5, 0.15, 1.5),
    ("planar", True, 150, 0.3, 0.15, 1.0),
    ("planar", True, 150, 0.5, 0.2, 1.5),
    ("8point", False, 200, 0.0, 0.5, 2.0),
    ("8point", False, 200, 0.3, 0.5, 2.0),
    ("opencv", False, 150, 0.3, 1.0, 3.0),
    ("opencv_magsac", False, 150, 0.5, 1.0, 3.0),
]


@pytest.mark.parametrize("noise_px", [0.5, 1.0])
@pytest.mark.parametrize(("name", "planar", "n", "outl", "rot_tol", "tr_tol"), ROBUST)
def test_robust_with_outliers(name, planar, n, outl, rot_tol, tr_tol, noise_px):
    """Median errors over 6 scenes (tolerances doubled at 1 px) and outlier rejection."""
    rng = np.random.default_rng(20)
    scale = noise_px / 0.5
    errs, precision = [], []
    est_fn = estimator(name, threshold_px=2.0 * noise_px, focal_px=F_PX)
    for _ in range(6):
        R, t = general_pose(rng) if name in ("8point", "opencv") else upright_pose(rng, planar)
        if name == "opencv_magsac":
            R, t = general_pose(rng)
        x1, x2, inl = make_scene(rng, n, R, t, noise_px, outl)
        est = est_fn(x1, x2)
        errs.append(pose_errors(est, x1, x2, R, t))
        precision.append(np.mean(inl[est.inliers]))
        assert est.n_inliers >= 0.6 * inl.sum()
    med = np.median(np.array(errs), axis=0)
    assert med[0] < rot_tol * scale and med[1] < tr_tol * scale, med
    assert np.median(precision) > 0.95


def test_degenerate_inputs_raise():
    rng = np.random.default_rng(30)
    R, t = upright_pose(rng)
    x1, x2, _ = make_scene(rng, 40, R, t)
    for name, m in (("upright", 3), ("planar", 2), ("8point", 8)):
        est = estimator(name)
        assert est.min_points == m
        with pytest.raises(TooFewPointsError, match=rf"at least {m}.*got {m - 1}"):
            est(x1[: m - 1], x2[: m - 1])
        assert_refuses_degenerate_points(est, x1, x2, row=7)
    # 3-D points on a line: collinear images, E not unique
    l1, l2 = line_matches(R, t, 40, y0=0.2)
    for name in ("upright", "8point"):
        with pytest.raises(DegenerateInputError, match="rank deficient"):
            estimator(name)(l1, l2)
    with pytest.raises(TooFewPointsError):
        OpenCVEstimator()(x1[:4], x2[:4])


@pytest.mark.parametrize("name", ["upright", "planar", "8point"])
def test_no_consensus_on_random_correspondences(name):
    rng = np.random.default_rng(31)
    x1 = np.column_stack((rng.uniform(-0.5, 0.5, 60), rng.uniform(-0.375, 0.375, 60)))
    x2 = np.column_stack((rng.uniform(-0.5, 0.5, 60), rng.uniform(-0.375, 0.375, 60)))
    with pytest.raises(NoConsensusError, match=r"inliers of 60.*fewer than the \d+ required"):
        estimator(name, max_iterations=300)(x1, x2)


@pytest.mark.parametrize("name", ["opencv", "opencv_magsac"])
def test_opencv_on_random_correspondences_has_no_consensus(name):
    """OpenCV returns some E for pure noise; its support stays at the chance level."""
    rng = np.random.default_rng(31)
    x1 = np.column_stack((rng.uniform(-0.5, 0.5, 60), rng.uniform(-0.375, 0.375, 60)))
    x2 = np.column_stack((rng.uniform(-0.5, 0.5, 60), rng.uniform(-0.375, 0.375, 60)))
    try:
        est = estimator(name)(x1, x2)
    except NoConsensusError:
        return
    assert est.n_inliers < 20


def test_reproducible_with_seed():
    rng = np.random.default_rng(32)
    R, t = upright_pose(rng)
    x1, x2, _ = make_scene(rng, 120, R, t, 1.0, 0.4)
    for name in ("upright", "8point"):
        a = estimator(name, seed=7)(x1, x2)
        b = estimator(name, seed=7)(x1, x2)
        np.testing.assert_array_equal(a.E, b.E)
        np.testing.assert_array_equal(a.inliers, b.inliers)
        assert a.n_iterations == b.n_iterations
    gen = RobustEstimator("upright", seed=np.random.default_rng(7))
    assert gen(x1, x2).n_inliers > 40


def test_thresholds_and_factory():
    e = RobustEstimator("upright", threshold_px=2.0, focal_px=800.0)
    assert e.threshold == pytest.approx(2.0 / 800.0)
    assert RobustEstimator().threshold == DEFAULT_THRESHOLD
    assert OpenCVEstimator("magsac", threshold_px=1.0, focal_px=500.0).threshold == 0.002
    with pytest.raises(InvalidParameterError):
        RobustEstimator("upright", 1e-3, threshold_px=1.0, focal_px=640.0)
    with pytest.raises(InvalidParameterError):
        RobustEstimator("upright", threshold_px=1.0)
    with pytest.raises(InvalidParameterError):
        RobustEstimator("nope")
    with pytest.raises(InvalidParameterError):
        RobustEstimator("upright", confidence=1.0)
    with pytest.raises(InvalidParameterError):
        make_estimator("nope")
    assert Ransac is RobustEstimator
    for name in ("upright", "8point", "planar", "opencv", "opencv_magsac"):
        est = make_estimator(name)
        assert isinstance(est, EssentialEstimator)
    assert make_estimator("opencv").method == "ransac"
    assert make_estimator("opencv_magsac").method == "magsac"


def test_estimate_is_immutable():
    rng = np.random.default_rng(33)
    R, t = upright_pose(rng)
    x1, x2, _ = make_scene(rng, 30, R, t, 0.5)
    est = RobustEstimator(seed=0)(x1, x2)
    with pytest.raises(AttributeError):
        est.method = "x"  # type: ignore[misc]
    with pytest.raises(ValueError):
        est.E[0, 0] = 1.0
    assert est.method == "upright" and est.structure_ok and est.n_iterations >= 32


def test_upright_falls_back_when_the_motion_is_not_upright():
    """A general rotation breaks the structure: the result is the general model, flagged."""
    rng = np.random.default_rng(34)
    R, t = general_pose(rng)
    x1, x2, _ = make_scene(rng, 150, R, t, 0.5, 0.2)
    est = RobustEstimator("upright", seed=0)(x1, x2)
    assert not est.structure_ok and est.method == "upright->8point"
    assert "structure does not fit" in est.warnings[0]
    rot_err, tr_err = pose_errors(est, x1, x2, R, t)
    assert rot_err < 1.0 and tr_err < 3.0


def test_structure_check_search_is_bounded_by_the_model_that_would_win(monkeypatch):
    """A wrong focal length: no essential model explains the points, and the check's general
    RANSAC would run to its 2000 samples every frame; it draws what is needed to find a model
    that would beat the structure (at most STRUCTURE_CHECK_ITERATIONS), and no more."""
    from epihome.estimation import robust

    calls = []
    run = robust.RobustEstimator._run

    def spy(self, strategy, d, target=0):
        out = run(self, strategy, d, target)
        calls.append((strategy.name, target, out[1]))  # (model, samples drawn, pose)
        return out

    monkeypatch.setattr(robust.RobustEstimator, "_run", spy)
    from epihome.perception.camera import PinholeCamera
    from epihome.perception.scene import reference_scene
    from epihome.pipeline.homing import HomingConfig
    from epihome.sim.truth import SimConfig
    from epihome.sim.vision import VisionConfig, simulate_vision

    cam = PinholeCamera.reference()
    vis = VisionConfig(camera=cam, ctrl_camera=cam.with_errors(focal_mm=3.0))  # true 6 mm
    start = np.array([3.0, -8.0, np.radians(40.0)])
    simulate_vision(start, reference_scene(0).points, HomingConfig.published(), vis,
                    SimConfig(duration=10.0))  # fmt: skip
    general = [c for c in calls if c[0] == "8point"]
    assert len(general) >= 20  # frames where the structure check searched a general model
    assert all(target > 0 for _, target, _ in general)
    drawn = [c[2] for c in general]
    assert max(drawn) <= robust.STRUCTURE_CHECK_ITERATIONS


def _phi_error_deg(E, E_true):
    """Heading read-out of docs/method.md section 8, phi = atan2(-E11, -E13), sign fixed by
    E_true."""
    E = E * np.sign(np.sum(E * E_true))
    d = np.arctan2(-E[0, 0], -E[0, 2]) - np.arctan2(-E_true[0, 0], -E_true[0, 2])
    return abs(np.degrees((d + np.pi) % (2 * np.pi) - np.pi))


# wrong K handed to the estimator: principal point off by 10 px, focal length off by 50 %
CALIB = {
    "pp_x+10": (np.array([[F_PX, 0, 10.0], [0, F_PX, 0], [0, 0, 1]]), 0.5, 8.0, 1.0),
    "pp_y-10": (np.array([[F_PX, 0, 0], [0, F_PX, -10.0], [0, 0, 1]]), 0.5, 8.0, 1.0),
    "pp_xy+10": (np.array([[F_PX, 0, 10.0], [0, F_PX, 10.0], [0, 0, 1]]), 0.5, 8.0, 1.0),
    "f*1.5": (np.diag([1.5 * F_PX, 1.5 * F_PX, 1.0]), 15.0, 20.0, 15.0),
    "f*0.5": (np.diag([0.5 * F_PX, 0.5 * F_PX, 1.0]), 30.0, 35.0, 30.0),
}
CALIB_SLACK = {"pp_x+10": 0.5, "pp_y-10": 0.5, "pp_xy+10": 0.5, "f*1.5": 5.0, "f*0.5": 5.0}


@pytest.mark.parametrize("case", list(CALIB))
def test_structured_estimate_under_calibration_error(case):
    """Usable estimates with a wrong K (10 scenes of 120 points, 0.5 px noise, 20 % outliers).

    Stated accuracy (medians): with the principal point 10 px off, rotation < 0.5 deg,
    direction < 8 deg and the heading phi read from E (docs/method.md section 8) < 1 deg; with the
    focal length 50 % off every essential model is biased (the geometry itself is distorted):
    rotation < 15 / 30 deg (x1.5 / x0.5), no worse than OpenCV MAGSAC + 5 deg (+ 0.5 deg
    with the principal point off). In all cases
    the vertical part |(E11, E13)| keeps at least half of its true size (no collapse to 0).
    """
    K_used, rot_tol, tr_tol, phi_tol = CALIB[case]
    rng = np.random.default_rng(40)
    ours = RobustEstimator("upright", threshold_px=1.5, focal_px=K_used[0, 0], seed=0)
    magsac = OpenCVEstimator("magsac", threshold_px=1.5, focal_px=K_used[0, 0])
    errs, ref, phi, vert = [], [], [], []
    for _ in range(10):
        R, t = upright_pose(rng)
        x1, x2, _ = make_scene(rng, 120, R, t, 0.5, 0.2, K_used=K_used)
        est = ours(x1, x2)
        errs.append(pose_errors(est, x1, x2, R, t))
        ref.append(pose_errors(magsac(x1, x2), x1, x2, R, t))
        E_true = essential_from_pose(R, t)
        phi.append(_phi_error_deg(est.E, E_true))
        vert.append(np.hypot(est.E[0, 0], est.E[0, 2]) / np.hypot(E_true[0, 0], E_true[0, 2]))
    med = np.median(np.array(errs), axis=0)
    med_ref = np.median(np.array(ref), axis=0)
    assert med[0] < rot_tol and med[1] < tr_tol, med
    assert np.median(phi) < phi_tol
    assert med[0] <= med_ref[0] + CALIB_SLACK[case], (med, med_ref)
    assert min(vert) > 0.5


def test_opencv_wrapper_candidates_and_failure(monkeypatch):
    import cv2

    rng = np.random.default_rng(50)
    R, t = general_pose(rng)
    x1, x2, _ = make_scene(rng, 50, R, t)
    E_true = essential_from_pose(R, t)
    garbage = essential_from_pose(rotation_y(1.0), [1.0, 0, 0])
    monkeypatch.setattr(
        cv2, "findEssentialMat", lambda *a, **k: (np.vstack((garbage, 3 * E_true)), None)
    )
    est = OpenCVEstimator()(x1, x2)
    assert err_up_to_sign(est.E, E_true) < 1e-12 and est.inliers.all()
    assert est.n_iterations == -1 and est.method == "opencv"
    monkeypatch.setattr(cv2, "findEssentialMat", lambda *a, **k: (None, None))
    with pytest.raises(NoConsensusError, match="no essential matrix"):
        OpenCVEstimator("magsac")(x1, x2)


# --------------------------------------------------------------------------------------------
# consensus significance (needed_inliers) in log space
# --------------------------------------------------------------------------------------------
LAMBDAS = np.concatenate(([0.0], np.geomspace(1e-4, 5e5, 150), np.linspace(0.5, 60.0, 120)))


@pytest.mark.parametrize("q", [0.05, 0.05 / 16, 0.05 / 200, 0.05 / 8000, 1e-9, 1e-14])
def test_poisson_upper_is_scipys_tail_quantile(q):
    """The smallest k >= 2 with P(Poisson(lam) >= k) <= q, checked with scipy's tail."""
    from scipy.stats import poisson

    k = np.array([poisson_upper(lam, np.log(q)) for lam in LAMBDAS])
    assert np.all(k >= 2)
    # P(X >= k) = sf(k - 1): at most q at k, above q one lower (unless k is the floor 2)
    assert np.all(poisson.sf(k - 1, LAMBDAS) <= q * (1 + 1e-9))
    above = poisson.sf(k - 2, LAMBDAS)
    assert np.all((k == 2) | (above > q * (1 - 1e-9)))
    assert np.all(np.diff(k[1:151]) >= 0)  # non-decreasing in lam


@pytest.mark.parametrize("solver", ["upright", "planar", "8point"])
@pytest.mark.parametrize("threshold_px", [0.5, 1.0, 20.0])
def test_needed_inliers_is_the_poisson_significance_test(solver, threshold_px):
    """needed_inliers - m is the Poisson tail quantile of scipy for (n - m) p, p = 8 tau."""
    from scipy.stats import poisson

    est = RobustEstimator(solver, threshold_px=threshold_px, focal_px=F_PX, min_inlier_ratio=0)
    m, p = est.min_points, min(0.5, 8 * threshold_px / F_PX)
    for n in (m + 5, 150, 1000, 10_000, 60_000, 10**6):
        for H in (1, 64, 2000):
            need = est.needed_inliers(n, H)
            k, lam = need - m, (n - m) * p
            q = 0.05 / min(H, 4 * math.comb(n, m))  # at most 4 models per distinct sample
            assert m + 2 <= need <= n
            if need < n:  # else even all n would not be significant (capped)
                assert poisson.sf(k - 1, lam) <= q * (1 + 1e-9), (n, H, need)
            assert k == 2 or poisson.sf(k - 2, lam) > q * (1 - 1e-9), (n, H, need)


@pytest.mark.parametrize("solver", ["upright", "planar", "8point"])
@pytest.mark.parametrize(("threshold_px", "ratio"), [(1.0, 0.1), (2.0, 0.0), (20.0, 0.1)])
def test_needed_inliers_monotone_and_never_above_n(solver, threshold_px, ratio):
    """From the minimal sample to 10^6 points: non-decreasing in n, never above n (the old
    exp(-lambda) recurrence underflowed past lambda ~ 745 and asked for n + m + 1)."""
    est = RobustEstimator(solver, threshold_px=threshold_px, focal_px=F_PX, min_inlier_ratio=ratio)
    m = est.min_points
    ns = np.unique(np.concatenate((np.arange(m, 3000), np.geomspace(3000, 1e6, 300).astype(int))))
    for H in (1, 300, 8000):
        need = np.array([est.needed_inliers(int(n), H) for n in ns])
        assert np.all(np.diff(need) >= 0), ns[1:][np.diff(need) < 0][:5]
        assert np.all(need <= ns)
        assert need[-1] < ns[-1]  # a consensus is possible with many points
    assert est.needed_inliers(10**6, 2000) >= 10**6 * min(0.5, 8 * threshold_px / F_PX)


@pytest.mark.parametrize(
    ("n", "noise_px", "threshold_px"), [(60_000, 0.0, 1.0), (10_000, 2.0, 6.0), (3000, 0.5, 20.0)]
)
def test_many_points_reach_a_consensus(n, noise_px, threshold_px):
    """The simulate reproductions of issue #10 (planar E_ct0 from the start): with the old
    test 60000 inliers of 60000 were "fewer than the 60003 required"."""
    rng = np.random.default_rng(60)
    R, t = upright_pose(rng, planar=True)
    x1, x2, _ = make_scene(rng, n, R, t, noise_px)
    est = RobustEstimator("planar", threshold_px=threshold_px, focal_px=F_PX, seed=0)(x1, x2)
    assert est.n_inliers > 0.95 * n
    assert pose_errors(est, x1, x2, R, t)[0] < 0.2 + 0.5 * noise_px  # deg


def test_no_consensus_messages_name_the_failed_requirement():
    rng = np.random.default_rng(31)
    x1 = np.column_stack((rng.uniform(-0.5, 0.5, 60), rng.uniform(-0.375, 0.375, 60)))
    x2 = np.column_stack((rng.uniform(-0.5, 0.5, 60), rng.uniform(-0.375, 0.375, 60)))
    with pytest.raises(NoConsensusError, match="required by significance") as info:
        RobustEstimator("8point", seed=0, max_iterations=300)(x1, x2)
    msg = str(info.value)
    assert "2-3 times the matching noise" in msg and "raise the threshold" not in msg
    # 9 points for the 8-point solver: even a perfect fit would not be significant
    R, t = general_pose(rng)
    y1, y2, _ = make_scene(rng, 9, R, t)
    with pytest.raises(NoConsensusError, match="even all 9 agreeing would not be significant"):
        RobustEstimator("8point", seed=0)(y1, y2)
    assert RobustEstimator("8point").needed_inliers(9, 100) == 9
    with pytest.raises(NoConsensusError, match="min_inliers=50 exceeds the 40"):
        RobustEstimator("upright", seed=0, min_inliers=50)(*make_scene(rng, 40, R, t)[:2])
    # 30 % inliers against min_inlier_ratio 0.5
    Ru, tu = upright_pose(rng)
    z1, z2, _ = make_scene(rng, 200, Ru, tu, 0.5, 0.7)
    with pytest.raises(NoConsensusError, match="min_inlier_ratio=0.5 of the points"):
        RobustEstimator("upright", threshold_px=1.5, focal_px=F_PX, seed=0, min_inlier_ratio=0.5)(
            z1, z2
        )


def test_hartley_matrix_is_the_normalization_transform():
    from epihome.estimation.base import hartley_matrix, hartley_normalization

    rng = np.random.default_rng(7)
    h = np.c_[rng.normal(3.0, 2.0, (40, 2)), np.ones(40)]
    xn, T = hartley_normalization(h)
    assert np.array_equal(hartley_matrix(h), T)
    assert np.allclose(h @ T.T, xn)
    # a stack gives one transform per point set
    h2 = np.c_[rng.normal(-1.0, 0.5, (40, 2)), np.ones(40)]
    Ts = hartley_matrix(np.stack((h, h2)))
    assert Ts.shape == (2, 3, 3)
    assert np.array_equal(Ts[0], T) and np.allclose(Ts[1], hartley_normalization(h2)[1])
