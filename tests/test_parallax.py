"""Parallax / pure-rotation check (epihome.estimation.parallax), built from known poses.

Scenes: 500 points uniform in a 640 x 480 px view of camera 1 (focal 640 px) at 2-10 m depth,
seen by camera 2 with ``X2 = R X1 + t``; noise in pixels on both views, outliers uniform in
image 2.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from epihome.errors import (
    DegenerateInputError,
    InvalidParameterError,
    NoConsensusError,
    TooFewPointsError,
)
from epihome.estimation import ParallaxCheck, check_parallax, make_estimator, rotation_angle_deg
from epihome.estimation.parallax import kabsch, rotation_residuals_sq, rotations_2pt
from epihome.state.essential import relative_pose

F_PX = 640.0
N = 500


def scene(rng, R, t, n=N, noise_px=0.0, outliers=0.0, depth=(2.0, 10.0)):
    uv = np.column_stack((rng.uniform(-320, 320, n), rng.uniform(-240, 240, n)))
    X1 = np.column_stack((uv / F_PX, np.ones(n))) * rng.uniform(*depth, n)[:, None]
    X2 = X1 @ np.asarray(R).T + t
    assert np.all(X2[:, 2] > 0)
    x1 = X1[:, :2] / X1[:, 2:] + rng.normal(0, noise_px / F_PX, (n, 2))
    x2 = X2[:, :2] / X2[:, 2:] + rng.normal(0, noise_px / F_PX, (n, 2))
    bad = rng.choice(n, int(round(outliers * n)), replace=False)
    x2[bad] = np.column_stack(
        (rng.uniform(-0.5, 0.5, len(bad)), rng.uniform(-0.375, 0.375, len(bad)))
    )
    return x1, x2


def rot(axis: str, deg: float) -> np.ndarray:
    return Rotation.from_euler(axis, deg, degrees=True).as_matrix()


def rot_err_deg(Ra, Rb) -> float:
    return rotation_angle_deg(np.asarray(Ra) @ np.asarray(Rb).T)


def threshold(noise_px: float) -> float:
    return max(1.0, 3.0 * noise_px) / F_PX  # the project's rule: 3 sigma, at least 1 px


def test_identical_views_have_no_baseline():
    """The same image twice: E is rank deficient (every [t]x fits), the rotation is I."""
    rng = np.random.default_rng(1)
    x1, _ = scene(rng, np.eye(3), np.zeros(3))
    with pytest.raises(DegenerateInputError, match="rank deficient"):
        make_estimator("8point", threshold=threshold(0), seed=0)(x1, x1)
    pc = check_parallax(x1, x1.copy(), threshold(0))
    assert isinstance(pc, ParallaxCheck)
    assert pc.no_baseline
    np.testing.assert_allclose(pc.R, np.eye(3), atol=1e-12)
    assert pc.rotation_deg < 1e-6 and pc.parallax < 1e-12
    assert pc.n_points == pc.n_rotation_inliers == N
    assert "rank deficient" in pc.reason and "\n" not in pc.reason
    # homogeneous (N, 3) input, any scale of the third coordinate
    h = np.column_stack((x1, np.ones(N))) * 2.0
    assert check_parallax(h, h, threshold(0)).no_baseline


# a robot turning on the spot: camera 2 at the same centre, heading +10 deg (method frame)
YAW10 = relative_pose([0.0, 0.0, 0.0], 0.0, [0.0, 0.0, 0.0], np.radians(10.0))


@pytest.mark.parametrize(
    ("R", "noise_px", "outliers"),
    [
        (YAW10[0], 0.0, 0.0),
        (YAW10[0], 0.5, 0.1),
        (YAW10[0], 0.5, 0.3),
        (rot("z", 90.0), 0.0, 0.0),  # an image rotated in-plane
        (rot("z", 90.0), 0.5, 0.1),
        (rot("z", 90.0), 0.5, 0.3),
        (rot("xyz", [20.0, -35.0, 60.0]), 0.5, 0.2),
    ],
)
def test_pure_rotation_has_no_baseline_and_the_right_rotation(R, noise_px, outliers):
    assert np.allclose(YAW10[1], 0.0)
    rng = np.random.default_rng(2)
    x1, x2 = scene(rng, R, np.zeros(3), noise_px=noise_px, outliers=outliers)
    pc = check_parallax(x1, x2, threshold(noise_px))
    assert pc.no_baseline, pc.reason
    assert rot_err_deg(pc.R, R) < 0.02 + 0.05 * noise_px
    assert pc.rotation_deg == pytest.approx(rotation_angle_deg(R), abs=0.05)
    assert pc.n_rotation_inliers >= (1 - outliers) * N * (0.95 if noise_px else 1.0)
    assert pc.parallax < threshold(noise_px)


@pytest.mark.parametrize(
    ("t", "noise_px", "outliers"),
    [
        ([0.5, 0.0, 0.0], 0.0, 0.0),
        ([0.5, 0.0, 0.0], 0.5, 0.1),
        ([0.3, -0.1, 0.4], 0.5, 0.3),  # 0.5 m, oblique
        ([0.0, 0.0, 0.5], 0.5, 0.2),  # 0.5 m forward
    ],
)
def test_normal_baseline_is_detected(t, noise_px, outliers):
    rng = np.random.default_rng(3)
    x1, x2 = scene(rng, rot("y", 5.0), np.asarray(t), noise_px=noise_px, outliers=outliers)
    pc = check_parallax(x1, x2, threshold(noise_px))
    assert not pc.no_baseline, pc.reason
    assert pc.parallax > 5 * threshold(noise_px)
    assert "essential matrix explains the matches better" in pc.reason


@pytest.mark.parametrize("outliers", [0.0, 0.2])
def test_baseline_below_the_noise_is_no_baseline(outliers):
    """1 mm at 2-10 m: at most 0.3 px of parallax under 0.5 px noise."""
    rng = np.random.default_rng(4)
    R = rot("y", -7.0)
    x1, x2 = scene(rng, R, np.array([0.001, 0.0, 0.0]), noise_px=0.5, outliers=outliers)
    pc = check_parallax(x1, x2, threshold(0.5))
    assert pc.no_baseline, pc.reason
    assert rot_err_deg(pc.R, R) < 0.05


def test_seeded_and_reusing_an_essential_estimate():
    rng = np.random.default_rng(5)
    x1, x2 = scene(rng, rot("y", 5.0), np.array([0.5, 0.0, 0.0]), noise_px=0.5, outliers=0.2)
    tau = threshold(0.5)
    a, b = check_parallax(x1, x2, tau, seed=3), check_parallax(x1, x2, tau, seed=3)
    assert np.array_equal(a.R, b.R) and a.reason == b.reason
    est = make_estimator("5point", threshold=tau, seed=3)(x1, x2)
    c = check_parallax(x1, x2, tau, seed=3, essential=est)
    assert c.reason == a.reason and not c.no_baseline
    with pytest.raises(InvalidParameterError, match="residuals"):
        check_parallax(x1[:-1], x2[:-1], tau, essential=est)
    # the error of a failed fit stands for the essential model (no second fit)
    failed = check_parallax(x1, x1, tau, essential=NoConsensusError("the test's failure"))
    assert failed.no_baseline and failed.reason.endswith("no essential matrix: the test's failure")


def test_minimal_solver_and_refit_are_exact():
    rng = np.random.default_rng(7)
    Rs = Rotation.random(50, random_state=8).as_matrix()
    a = rng.normal(size=(50, 2, 3))
    a /= np.linalg.norm(a, axis=2, keepdims=True)
    c = np.einsum("hij,hkj->hki", Rs, a)
    np.testing.assert_allclose(rotations_2pt(a[:, 0], a[:, 1], c[:, 0], c[:, 1]), Rs, atol=1e-12)
    assert np.isnan(rotations_2pt(a[:1, 0], a[:1, 0], c[:1, 0], c[:1, 0])).all()  # coincident
    b1 = rng.normal(size=(30, 3))
    b1 /= np.linalg.norm(b1, axis=1, keepdims=True)
    np.testing.assert_allclose(kabsch(b1, b1 @ Rs[0].T), Rs[0], atol=1e-12)


def test_rotation_residual_is_the_joint_image_distance():
    """Zero on exact data; |r|^2 / 2 for an in-plane rotation (the image map is an isometry)."""
    rng = np.random.default_rng(9)
    R = rot("z", 30.0)
    x1, x2 = scene(rng, R, np.zeros(3), n=20)
    h1, h2 = np.column_stack((x1, np.ones(20))), np.column_stack((x2, np.ones(20)))
    assert np.all(rotation_residuals_sq(R, h1, h2) < 1e-28)
    shift = np.array([3e-3, -1e-3, 0.0])
    d2 = rotation_residuals_sq(R, h1, h2 + shift)
    np.testing.assert_allclose(d2, 0.5 * shift @ shift, rtol=1e-9)
    # behind camera 2: no transfer
    assert np.isinf(rotation_residuals_sq(rot("y", 180.0), h1, h2)).all()


def test_bad_input():
    x = np.zeros((1, 2))
    with pytest.raises(TooFewPointsError):
        check_parallax(x, x, 1e-3)
    rng = np.random.default_rng(10)
    x1, x2 = scene(rng, np.eye(3), np.zeros(3), n=20)
    for bad in (0.0, -1.0, np.nan, np.inf):
        with pytest.raises(InvalidParameterError, match="threshold"):
            check_parallax(x1, x2, bad)
    x2[3, 1] = np.nan
    with pytest.raises(DegenerateInputError, match="row 3"):
        check_parallax(x1, x2, 1e-3)


def test_random_matches_are_not_a_rotation():
    rng = np.random.default_rng(11)
    x1, x2 = (
        np.column_stack((rng.uniform(-0.5, 0.5, N), rng.uniform(-0.375, 0.375, N))) for _ in "ab"
    )
    pc = check_parallax(x1, x2, threshold(0))
    assert not pc.no_baseline and pc.n_rotation_inliers < 8
    assert "no model fits" in pc.reason and "NoConsensus" not in pc.reason


def test_rotation_with_most_matches_wrong():
    """75 % outliers: the 2-point rotation RANSAC still finds the rotation, and explains the
    matches as well as the essential matrix (seeded: its 8-point RANSAC finds the consensus
    too, else the check would not claim a rotation for a minority of the matches)."""
    rng = np.random.default_rng(12)
    R = rot("y", 25.0)
    x1, x2 = scene(rng, R, np.zeros(3), noise_px=0.3, outliers=0.75)
    pc = check_parallax(x1, x2, threshold(0.3))
    assert pc.no_baseline, pc.reason
    assert rot_err_deg(pc.R, R) < 0.1 and pc.n_rotation_inliers >= 0.24 * N
