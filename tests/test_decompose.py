"""Relative pose from E by cheirality; pose errors."""

from __future__ import annotations

import numpy as np
import pytest
from _helpers import rot

from epihome.errors import DegenerateInputError, InvalidParameterError
from epihome.estimation import (
    decompose_essential,
    essential_from_pose,
    relative_pose_error,
    rotation_angle_deg,
    rotation_y,
    skew,
)


def scene(rng, n, R, t):
    """Points in front of both cameras (``X2 = R X1 + t``), normalized coordinates."""
    X1 = np.column_stack((rng.uniform(-2, 2, 4 * n), rng.uniform(-1.5, 1.5, 4 * n)))
    X1 = np.column_stack((X1, rng.uniform(4, 10, 4 * n)))
    X2 = X1 @ R.T + t
    ok = X2[:, 2] > 0.5
    X1, X2 = X1[ok][:n], X2[ok][:n]
    return X1[:, :2] / X1[:, 2:], X2[:, :2] / X2[:, 2:]


def test_skew_and_essential_from_pose():
    v, w = np.array([1.0, -2.0, 0.5]), np.array([0.3, 0.1, -1.0])
    np.testing.assert_allclose(skew(v) @ w, np.cross(v, w))
    E = essential_from_pose(rotation_y(0.2), v)
    assert np.linalg.norm(E) == pytest.approx(1.0)
    with pytest.raises(InvalidParameterError):
        essential_from_pose(np.eye(3), np.zeros(3))


@pytest.mark.parametrize("kind", ["general", "upright", "planar", "forward", "sideways"])
def test_decompose_recovers_the_pose(kind):
    rng = np.random.default_rng({"general": 0, "upright": 1, "planar": 2}.get(kind, 3))
    for _ in range(10):
        if kind == "general":
            R = rot(rng.normal(size=3), rng.uniform(0.05, 0.6))
            t = rng.normal(size=3)
        elif kind == "forward":
            R = rotation_y(rng.uniform(-0.3, 0.3))
            t = np.array([0.0, 0.0, -1.0]) + rng.normal(0, 0.05, 3)
        elif kind == "sideways":
            R = rotation_y(rng.uniform(-0.3, 0.3))
            t = np.array([1.0, 0.0, 0.0]) + rng.normal(0, 0.05, 3)
        else:
            R = rotation_y(rng.uniform(-0.8, 0.8))
            t = np.array([rng.uniform(-1, 1), 0.0 if kind == "planar" else 0.6, rng.uniform(-1, 1)])
        t = t / np.linalg.norm(t)
        x1, x2 = scene(rng, 50, R, t)
        E = essential_from_pose(R, t)
        for scale in (1.0, -3.0):  # the sign and scale of E do not matter
            Re, te, front = decompose_essential(scale * E, x1, x2)
            np.testing.assert_allclose(Re, R, atol=1e-10)
            np.testing.assert_allclose(te, t, atol=1e-10)
            assert np.linalg.det(Re) == pytest.approx(1.0)
            assert np.linalg.norm(te) == pytest.approx(1.0)
            assert front.shape == (50,) and front.all()


def test_decompose_flags_points_behind():
    rng = np.random.default_rng(4)
    R, t = rotation_y(0.2), np.array([0.5, 0.3, -0.8]) / np.linalg.norm([0.5, 0.3, -0.8])
    x1, x2 = scene(rng, 40, R, t)
    # a few correspondences whose point lies behind the cameras (mirrored through camera 1)
    X1 = np.column_stack((x1[:5], np.ones(5))) * -5.0
    X2 = X1 @ R.T + t
    x1b = np.vstack((x1, X1[:, :2] / X1[:, 2:]))
    x2b = np.vstack((x2, X2[:, :2] / X2[:, 2:]))
    Re, te, front = decompose_essential(essential_from_pose(R, t), x1b, x2b)
    np.testing.assert_allclose(Re, R, atol=1e-10)
    assert front[:40].all() and not front[40:].any()


def test_decompose_errors():
    rng = np.random.default_rng(5)
    R, t = rotation_y(0.1), np.array([0.0, 0.6, 0.8])
    x1, x2 = scene(rng, 10, R, t)
    with pytest.raises(DegenerateInputError, match="rank"):
        decompose_essential(np.outer([1.0, 0, 0], [0, 1.0, 0]), x1, x2)
    with pytest.raises(InvalidParameterError):
        decompose_essential(np.eye(2), x1, x2)
    with pytest.raises(InvalidParameterError):
        decompose_essential(essential_from_pose(R, t), x1, x2[:5])
    with pytest.raises(DegenerateInputError, match="non-finite"):
        decompose_essential(essential_from_pose(R, t), np.full((10, 2), np.nan), x2)


def test_relative_pose_error():
    R = rot([0.2, 1.0, -0.3], 0.4)
    t = np.array([0.3, -0.2, 0.9])
    assert relative_pose_error(R, t, R, 2 * t) == pytest.approx((0.0, 0.0), abs=1e-6)
    rot_err, tr_err = relative_pose_error(rotation_y(np.radians(10)) @ R, [1, 0, 0], R, [0, 0, 1])
    assert rot_err == pytest.approx(10.0)
    assert tr_err == pytest.approx(90.0)
    assert relative_pose_error(R, -t, R, t)[1] == pytest.approx(180.0)  # the sign counts
    assert rotation_angle_deg(rot([1, 1, 1], np.radians(179.0))) == pytest.approx(179.0)
    assert rotation_angle_deg(rot([1, 0, 0], 1e-9)) == pytest.approx(np.degrees(1e-9))
    with pytest.raises(InvalidParameterError):
        relative_pose_error(R, np.zeros(3), R, t)
