r"""General essential matrix: the normalized 8-point algorithm (docs/method.md section 6).

Each correspondence gives one linear equation in the 9 entries of ``E`` (row-major ``e``)::

    x2^T E x1 = sum_ij x2_i x1_j E_ij = a^T e = 0,    a = x2 (outer) x1

In Hartley-normalized coordinates ``x' = T x`` the least-squares solution ``f`` (unit norm
minimizing ``|A f|``) is the right singular vector of the smallest singular value of the
stacked rows ``A`` (``N >= 8``; exact for 8 points in general position). It maps back as
``E = T2^T F T1`` and is projected onto the essential manifold (two equal singular values,
one zero, the Frobenius-nearest essential matrix)::

    E = U diag(sigma1, sigma2, sigma3) V^T  ->  U diag(1, 1, 0) V^T / sqrt(2)

A weighted variant minimizes ``sum_i w_i^2 (a_i^T e)^2`` (with ``w_i`` the inverse Sampson
gradient norm of a previous estimate this approximates the Sampson error).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from epihome.errors import InvalidParameterError, TooFewPointsError
from epihome.estimation.base import (
    FloatArray,
    as_correspondences,
    check_rank,
    hartley_normalization,
    hartley_normalization_batch,
    lsq_null_vector,
)

MIN_POINTS = 8

_DIAG110 = np.array([1.0, 1.0, 0.0]) / np.sqrt(2.0)


def design_matrix_8point(x1: FloatArray, x2: FloatArray) -> FloatArray:
    """Rows ``a = x2 (outer) x1`` flattened row-major: ``(..., n, 3)`` -> ``(..., n, 9)``."""
    return (x2[..., :, None] * x1[..., None, :]).reshape(*x1.shape[:-1], 9)


def project_to_essential(E: ArrayLike) -> FloatArray:
    """Frobenius-nearest essential matrices of ``(3, 3)`` or ``(S, 3, 3)``, unit norm.

    ``U diag(s) V^T -> U diag(1, 1, 0) V^T / sqrt(2)``.
    """
    a = np.asarray(E, dtype=float)
    U, _, Vt = np.linalg.svd(a)
    return (U * _DIAG110) @ Vt


def essential_8point(x1: ArrayLike, x2: ArrayLike, weights: ArrayLike | None = None) -> FloatArray:
    """Normalized (optionally weighted) 8-point estimate of ``E`` from ``N >= 8`` points.

    Args:
        x1, x2: ``(N, 2)`` or ``(N, 3)`` normalized points, ``x2^T E x1 = 0``.
        weights: optional ``(N,)`` non-negative row weights ``w_i`` (minimizes
            ``sum w_i^2 (x2_i^T E x1_i)^2`` in Hartley coordinates).

    Returns:
        ``(3, 3)`` essential matrix of unit Frobenius norm.

    Raises:
        TooFewPointsError: fewer than 8 correspondences (or fewer than 8 with weight > 0).
        DegenerateInputError: NaN/inf, identical points, or a rank-deficient system
            (collinear points, planar scene, ...): ``E`` would not be unique.
    """
    h1, h2 = as_correspondences(x1, x2, MIN_POINTS, "8-point solver")
    n1, T1 = hartley_normalization(h1)
    n2, T2 = hartley_normalization(h2)
    A = design_matrix_8point(n1, n2)
    if weights is not None:
        w = np.asarray(weights, dtype=float)
        if w.shape != (h1.shape[0],) or not np.all(np.isfinite(w)) or np.any(w < 0):
            raise InvalidParameterError(
                f"weights must be ({h1.shape[0]},) finite and >= 0, got shape {w.shape}"
            )
        if np.count_nonzero(w) < MIN_POINTS:
            raise TooFewPointsError(
                f"8-point solver needs at least {MIN_POINTS} points with weight > 0, "
                f"got {np.count_nonzero(w)}"
            )
        A = A * w[:, None]
    f, s = lsq_null_vector(A)
    check_rank(s, 8, "8-point solver", h1.shape[0])
    F = f.reshape(3, 3)
    return project_to_essential(T2.T @ F @ T1)


def essential_8point_batch(x1: ArrayLike, x2: ArrayLike) -> FloatArray:
    """Normalized 8-point on a stack of samples: ``(S, 8, 3)`` x2 -> ``(S, 3, 3)`` unit norm.

    No validation (hot path of RANSAC): degenerate samples give meaningless but finite
    matrices, which the robust scoring discards. Hartley normalization is per sample.
    """
    a1 = np.asarray(x1, dtype=float)
    a2 = np.asarray(x2, dtype=float)
    n1, T1 = hartley_normalization_batch(a1)
    n2, T2 = hartley_normalization_batch(a2)
    A = design_matrix_8point(n1, n2)  # (S, n, 9)
    # Null vector = eigenvector of the smallest eigenvalue of A^T A (one batched eigh).
    _, V = np.linalg.eigh(np.swapaxes(A, -1, -2) @ A)
    F = V[..., :, 0].reshape(-1, 3, 3)
    E = np.swapaxes(T2, -1, -2) @ F @ T1
    return project_to_essential(E)
