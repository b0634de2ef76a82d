"""The planar reading of a general pose and its covariance, against known poses."""

from __future__ import annotations

import math

import numpy as np
import pytest

from epihome.estimation import decompose_essential, make_estimator
from epihome.estimation.uncertainty import planar_angles, planar_reading


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _scene(R: np.ndarray, t: np.ndarray, n: int, noise: float, seed: int = 0):
    """Points seen by the target camera (origin) and by the current one (centre ``t``)."""
    rng = np.random.default_rng(seed)
    X_t = np.column_stack([rng.uniform(-4, 4, n), rng.uniform(-1.5, 1.5, n), rng.uniform(3, 9, n)])
    X_c = (X_t - t) @ R  # X_t = R X_c + t
    x1 = X_c[:, :2] / X_c[:, 2:] + rng.normal(0, noise, (n, 2))
    x2 = X_t[:, :2] / X_t[:, 2:] + rng.normal(0, noise, (n, 2))
    return x1, x2


def _pose(x: float, z: float, phi: float, y: float = 0.0, pitch: float = 0.0):
    """Current camera at ``(x, y, z)`` of the target frame, yawed by ``phi`` and pitched."""
    R = _rot_y(-phi) @ _rot_x(pitch)  # phi = atan2(-R02, R22) for the pure yaw
    t = np.array([x, y, z])
    return R, t / np.linalg.norm(t)


def test_planar_angles_of_known_poses() -> None:
    for x, z, phi in [(-2.0, -6.0, 0.4), (3.0, -8.0, -0.7), (0.5, 4.0, 2.5)]:
        R, t = _pose(x, z, phi)
        psi_hat, phi_hat = planar_angles(R, t)
        assert psi_hat == pytest.approx(math.atan2(-x, z), abs=1e-12)
        assert phi_hat == pytest.approx(phi, abs=1e-12)


def test_sigmas_cover_the_error_over_many_noisy_sets() -> None:
    """The reported sigmas are calibrated: the true pose's psi/phi lie within them as often as a
    Gaussian says (checked on 200 noisy sets at 1 px / 600 px)."""
    R, t = _pose(-2.0, -6.0, 0.4, y=0.3, pitch=0.03)
    psi0, phi0 = planar_angles(R, t)
    z_psi, z_phi = [], []
    for seed in range(200):
        x1, x2 = _scene(R, t, 60, 1.0 / 600.0, seed)
        # the reading at the true pose: its first-order sigma against the noise-free truth is
        # what a refit on these points would scatter by
        rd = planar_reading(R, t, x1, x2)
        z_psi.append(rd.sigma_psi)
        z_phi.append(rd.sigma_phi)
        assert rd.noise == pytest.approx(1.0 / 600.0, rel=0.3)  # the residuals' RMS: the noise
    # sigma of a refit, measured: refit by least squares from the truth on each set
    from epihome.estimation import refine_pose

    err_psi, err_phi = [], []
    for seed in range(200):
        x1, x2 = _scene(R, t, 60, 1.0 / 600.0, seed)
        res = refine_pose(R, t, x1, x2, manifold="general", loss="none")
        p, f = planar_angles(res.R, res.t)
        err_psi.append(math.remainder(p - psi0, math.tau))
        err_phi.append(math.remainder(f - phi0, math.tau))
    ratio_psi = np.std(err_psi) / np.median(z_psi)
    ratio_phi = np.std(err_phi) / np.median(z_phi)
    assert 0.7 < ratio_psi < 1.4, ratio_psi
    assert 0.7 < ratio_phi < 1.4, ratio_phi


def test_reading_reports_the_nuisance_and_no_baseline() -> None:
    R, t = _pose(1.0, -5.0, -0.2, y=-0.5, pitch=0.05)
    x1, x2 = _scene(R, t, 40, 0.0)
    rd = planar_reading(R, t, x1, x2)
    assert rd.elevation == pytest.approx(math.atan2(0.5, math.hypot(1.0, 5.0)), abs=1e-9)
    assert rd.tilt == pytest.approx(0.05, abs=1e-9)
    assert rd.n == 40
    # too few points: infinite sigmas, not an exception
    few = planar_reading(R, t, x1[:5], x2[:5])
    assert math.isinf(few.sigma_psi) and math.isinf(few.sigma_phi)


def test_a_shorter_baseline_is_less_certain_in_bearing() -> None:
    """With the same scene and noise, a current camera 50 x closer to the target measures its
    bearing worse (the translation is less observable); the heading barely changes."""
    sig = []
    for scale in (1.0, 0.02):
        R, t_unit = _pose(-2.0 * scale, -6.0 * scale, 0.3)
        rng_t = np.array([-2.0, 0.0, -6.0]) * scale
        rng = np.random.default_rng(3)
        X_t = np.column_stack([rng.uniform(-4, 4, 80), rng.uniform(-1.5, 1.5, 80),
                               rng.uniform(3, 9, 80)])  # fmt: skip
        X_c = (X_t - rng_t) @ R
        x1 = X_c[:, :2] / X_c[:, 2:] + rng.normal(0, 1 / 600, (80, 2))
        x2 = X_t[:, :2] / X_t[:, 2:] + rng.normal(0, 1 / 600, (80, 2))
        sig.append(planar_reading(R, t_unit, x1, x2))
    assert sig[1].sigma_psi > 5 * sig[0].sigma_psi
    assert sig[1].sigma_phi < 3 * sig[0].sigma_phi


def test_tilt_chi2_tells_a_level_pose_from_a_tilted_one() -> None:
    """Over many noisy sets, a level pose's tilt chi2 stays near its 2 degrees of freedom
    (first order); a 1.5 deg pitch is hundreds of times its noise."""
    est = make_estimator("5point", threshold=2 / 600, seed=0)

    def chi2(pitch: float, seed: int) -> float:
        R, t = _pose(1.0, -5.0, -0.2, pitch=pitch)
        x1, x2 = _scene(R, t, 80, 1 / 600, seed)
        fit = est(x1, x2)  # the reading is taken at an estimate, as in the pipeline
        R_e, t_e, _ = decompose_essential(fit.E, x1[fit.inliers], x2[fit.inliers])
        return planar_reading(R_e, t_e, x1[fit.inliers], x2[fit.inliers]).tilt_chi2

    level = [chi2(0.0, seed) for seed in range(30)]
    tilted = [chi2(math.radians(1.5), seed) for seed in range(30)]
    assert 0.5 < np.median(level) < 6.0  # chi-square(2): 1.39; measured 3.1 (first order)
    assert np.min(tilted) > 100.0
