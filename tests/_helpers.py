"""Synthetic two-view data and checks shared by the estimation tests.

Imported as ``from _helpers import ...`` (pytest puts this folder on ``sys.path``). Each
builder draws from the caller's generator in a fixed order, so a seeded test sees the same
data wherever the builder lives.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from numpy.typing import ArrayLike

from epihome.errors import DegenerateInputError
from epihome.estimation import decompose_essential, relative_pose_error

#: Half the width and height (px) of the 640 x 480 image the scenes are drawn in.
HALF_W, HALF_H = 320.0, 240.0


def rot(axis: ArrayLike, angle: float) -> np.ndarray:
    """Rodrigues rotation about ``axis`` by ``angle`` (rad)."""
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def make_scene(
    rng: np.random.Generator,
    n: int,
    R: np.ndarray,
    t: np.ndarray,
    noise_px: float = 0.0,
    outliers: float = 0.0,
    *,
    f_px: float = 640.0,
    z_range: tuple[float, float] = (3.0, 10.0),
    bounded: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` correspondences ``(x1, x2, inliers)`` of random points in front of both cameras
    (``X2 = R X1 + t``), normalized coordinates.

    Points are drawn in the 640 x 480 image of camera 1 (focal ``f_px``) at depths
    ``z_range`` and kept if at depth > 0.5 in camera 2 and (``bounded``) inside its image; then
    :func:`corrupt` adds the noise and the outliers.
    """
    rows = []
    while sum(len(r) for r in rows) < n:
        m = 4 * n
        u = rng.uniform(-HALF_W, HALF_W, m)
        v = rng.uniform(-HALF_H, HALF_H, m)
        z = rng.uniform(*z_range, m)
        X1 = np.column_stack((u / f_px * z, v / f_px * z, z))
        X2 = X1 @ np.asarray(R).T + t
        ok = X2[:, 2] > 0.5
        p2 = X2[:, :2] / X2[:, 2:]
        if bounded:
            ok &= (np.abs(p2[:, 0]) < HALF_W / f_px) & (np.abs(p2[:, 1]) < HALF_H / f_px)
        rows.append(np.column_stack((X1[:, :2] / X1[:, 2:], p2))[ok])
    P = np.concatenate(rows)[:n]
    x1, x2 = P[:, :2].copy(), P[:, 2:].copy()
    return x1, x2, corrupt(rng, x1, x2, noise_px, outliers, f_px)


def corrupt(
    rng: np.random.Generator,
    x1: np.ndarray,
    x2: np.ndarray,
    noise_px: float,
    outliers: float,
    f_px: float,
) -> np.ndarray:
    """Add Gaussian noise of ``noise_px`` to both images and replace ``x2`` of a fraction
    ``outliers`` of the matches by uniform points of the 640 x 480 image, in place (``x1``,
    ``x2`` in units of ``f_px`` pixels: 1 for pixel coordinates). Returns the inlier mask."""
    n = x1.shape[0]
    if noise_px > 0:
        x1 += rng.normal(0, noise_px / f_px, x1.shape)
        x2 += rng.normal(0, noise_px / f_px, x2.shape)
    inl = np.ones(n, bool)
    k = int(round(outliers * n))
    if k:
        bad = rng.choice(n, k, replace=False)
        inl[bad] = False
        u = rng.uniform(-HALF_W, HALF_W, k)
        v = rng.uniform(-HALF_H, HALF_H, k)
        x2[bad] = np.column_stack((u, v)) / f_px
    return inl


def line_matches(
    R: np.ndarray, t: np.ndarray, n: int, y0: float = 0.0, dy: float = 0.3
) -> tuple[np.ndarray, np.ndarray]:
    """The images ``(x1, x2)`` of ``n`` points on a 3-D line (collinear in both images: no
    unique essential matrix), ``X2 = R X1 + t``."""
    s = np.linspace(0, 1, n)
    X1 = np.column_stack((-1 + 2 * s, y0 + dy * s, 4 + 3 * s))
    X2 = X1 @ R.T + t
    return X1[:, :2] / X1[:, 2:], X2[:, :2] / X2[:, 2:]


def pose_error(
    E: np.ndarray, x1: np.ndarray, x2: np.ndarray, R: np.ndarray, t: np.ndarray
) -> tuple[float, float]:
    """Rotation and translation-direction errors (deg) of the pose of ``E`` against ``(R, t)``."""
    Re, te, _ = decompose_essential(E, x1, x2)
    return relative_pose_error(Re, te, R, t)


def assert_median_errors_below(
    errors: list[tuple[float, float]], rot_tol: float, trans_tol: float
) -> None:
    """The medians of ``(rotation, translation)`` error pairs are below the tolerances (deg)."""
    med = np.median(np.array(errors), axis=0)
    assert med[0] < rot_tol and med[1] < trans_tol, med


def assert_refuses_degenerate_points(
    estimate: Callable[[np.ndarray, np.ndarray], Any], x1: np.ndarray, x2: np.ndarray, row: int
) -> None:
    """``estimate(x1, x2)`` refuses identical points, and a NaN in point ``row`` of either
    image with a DegenerateInputError naming the row."""
    with pytest.raises(DegenerateInputError, match="identical"):
        estimate(np.tile(x1[:1], (len(x1), 1)), x2)
    bad1, bad2 = x1.copy(), x2.copy()
    bad1[row, 1] = bad2[row, 0] = np.nan
    for a, b in ((bad1, x2), (x1, bad2)):
        with pytest.raises(DegenerateInputError, match=f"row {row}"):
            estimate(a, b)
