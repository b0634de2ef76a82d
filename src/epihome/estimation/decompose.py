r"""Relative pose from an essential matrix, and pose errors (docs/method.md section 6).

Convention: ``X2 = R X1 + t`` and ``E = [t]_x R`` (so ``x2^T E x1 = 0``).

With ``E = U diag(1, 1, 0) V^T`` (``det U = det V = +1``, allowed because the sign of ``E`` is
arbitrary) and ``W = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]`` the four candidates are
``R in {U W V^T, U W^T V^T}``, ``t = +-u3`` (third column of ``U``). For each candidate every
correspondence is triangulated by the midpoint method: the depths ``(l1, l2)`` minimizing
``|l1 R x1 - l2 x2 + t|^2`` are, with ``a = R x1``, ``b = x2``,
``D = |a|^2 |b|^2 - (a.b)^2 >= 0``::

    l1 = ((a.b)(b.t) - (a.t)|b|^2) / D,    l2 = (|a|^2 (b.t) - (a.b)(a.t)) / D

(depths along ``x = (u, v, 1)``, i.e. the z coordinates in each camera). Only the signs of
``D l1`` and ``D l2`` are needed (parallel rays give 0: not in front). Flipping ``t`` flips
both depths, so two triangulations serve the four candidates. The candidate with the most
points in front of both cameras (``l1 > 0`` and ``l2 > 0``) wins.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike
from scipy.linalg import lapack

from epihome.errors import DegenerateInputError, InvalidParameterError
from epihome.estimation.base import BoolArray, FloatArray, as_homogeneous

_W = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
_WS = np.stack((_W, _W.T))


def skew(v: ArrayLike) -> FloatArray:
    """``[v]_x`` with ``[v]_x w = v x w``, for ``(3,)`` or ``(..., 3)``."""
    a = np.asarray(v, dtype=float)
    S = np.zeros((*a.shape[:-1], 3, 3))
    S[..., 0, 1] = -a[..., 2]
    S[..., 0, 2] = a[..., 1]
    S[..., 1, 0] = a[..., 2]
    S[..., 1, 2] = -a[..., 0]
    S[..., 2, 0] = -a[..., 1]
    S[..., 2, 1] = a[..., 0]
    return S


def _det3(m: list[list[float]]) -> float:
    (a, b, c), (d, e, f), (g, h, i) = m
    return a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)


def essential_from_pose(R: ArrayLike, t: ArrayLike) -> FloatArray:
    """``E = [t]_x R`` scaled to unit Frobenius norm (``X2 = R X1 + t``)."""
    E = skew(t) @ np.asarray(R, dtype=float)
    n = np.linalg.norm(E, axis=(-2, -1), keepdims=True)
    if np.any(n == 0):
        raise InvalidParameterError("t = 0 (pure rotation) has no essential matrix")
    return E / n


def triangulate_depths(
    R: ArrayLike, t: ArrayLike, x1: ArrayLike, x2: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Depths ``(l1, l2)`` of matched points in both views (midpoint triangulation).

    ``X2 = R X1 + t``; points ``x = (u, v, 1)`` so ``l_i`` is the z coordinate in view i, in
    the units of ``t``. With ``a = R x1``, ``b = x2``, ``D = |a|^2 |b|^2 - (a.b)^2``::

        l1 = ((a.b)(b.t) - (a.t)|b|^2) / D,    l2 = (|a|^2 (b.t) - (a.b)(a.t)) / D

    ``R`` may be a stack ``(K, 3, 3)`` (depths ``(K, N)``). Parallel rays (``D = 0``) give NaN.
    """
    h1 = as_homogeneous(x1, "x1")
    h2 = as_homogeneous(x2, "x2")
    return _depths(np.asarray(R, dtype=float), np.asarray(t, dtype=float), h1, h2)


def _depths(
    Rs: FloatArray, tt: FloatArray, h1: FloatArray, h2: FloatArray
) -> tuple[FloatArray, FloatArray]:
    a = Rs @ h1.T  # (..., 3, N)
    aa = np.einsum("ni,ni->n", h1, h1)  # |R x1|^2 = |x1|^2
    bb = np.einsum("ni,ni->n", h2, h2)
    ab = np.einsum("...in,ni->...n", a, h2)
    at = np.einsum("i,...in->...n", tt, a)
    bt = h2 @ tt
    D = aa * bb - ab * ab
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(D > 1e-14 * aa * bb, 1.0 / D, np.nan)
    return (ab * bt - at * bb) * inv, (aa * bt - ab * at) * inv


def cheirality_votes(
    E: ArrayLike, x1: ArrayLike, x2: ArrayLike
) -> tuple[list[tuple[FloatArray, FloatArray]], list[int], list[BoolArray]]:
    """The four ``(R, t)`` candidates of ``E`` and, for each, how many correspondences it puts
    in front of both cameras (and which): ``(candidates, counts, masks)``, in the order
    ``(U W V^T, +t), (U W^T V^T, +t), (U W V^T, -t), (U W^T V^T, -t)``.

    Raises:
        DegenerateInputError: bad points or ``E`` not of rank 2.
    """
    Ea = np.asarray(E, dtype=float)
    if Ea.shape != (3, 3) or not math.isfinite(float(np.abs(Ea).sum())):
        raise InvalidParameterError(f"E must be a finite (3, 3) matrix, got shape {Ea.shape}")
    return _votes(Ea, *_checked_pair(x1, x2))


def _checked_pair(x1: ArrayLike, x2: ArrayLike) -> tuple[FloatArray, FloatArray]:
    h1 = as_homogeneous(x1, "x1")
    h2 = as_homogeneous(x2, "x2")
    if h1.shape[0] != h2.shape[0] or h1.shape[0] == 0:
        raise InvalidParameterError(
            f"x1 and x2 must hold the same number (>= 1) of points, got {h1.shape[0]} and "
            f"{h2.shape[0]}"
        )
    return h1, h2


def _votes(
    Ea: FloatArray, h1: FloatArray, h2: FloatArray
) -> tuple[list[tuple[FloatArray, FloatArray]], list[int], list[BoolArray]]:
    """:func:`cheirality_votes` on checked input (finite ``(3, 3)`` E, homogeneous points)."""
    U, Vt = _proper_svd(Ea)
    Rs = U @ _WS @ Vt  # (2, 3, 3): U W V^T, U W^T V^T
    t = U[:, 2]
    l1, l2 = _depths(Rs, t, h1, h2)  # (2, N) each; flipping t flips both
    with np.errstate(invalid="ignore"):
        pos = (l1 > 0) & (l2 > 0)  # in front of both cameras for +t
        neg = (l1 < 0) & (l2 < 0)  # ... for -t
    candidates = [(Rs[0], t), (Rs[1], t), (Rs[0], -t), (Rs[1], -t)]
    masks = [pos[0], pos[1], neg[0], neg[1]]
    return candidates, [int(m.sum()) for m in masks], masks


def _proper_svd(Ea: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``U``, ``V^T`` of ``E = U diag(s) V^T`` with ``det U = det V = +1`` (allowed: the sign
    of ``E`` is arbitrary); raises :class:`DegenerateInputError` for a rank below 2."""
    U, s, Vt, info = lapack.dgesvd(Ea)
    if info != 0 or not s[1] > 1e-8 * s[0]:
        raise DegenerateInputError(
            f"E has rank < 2 (singular values {s.tolist()}): no relative pose; re-estimate E"
        )
    if _det3(U.tolist()) < 0:
        U = -U
    if _det3(Vt.tolist()) < 0:
        Vt = -Vt
    return U, Vt


def any_pose_checked(E: FloatArray) -> tuple[FloatArray, FloatArray]:
    """One of the four ``(R, t)`` of a checked ``E``, ``(U W V^T, u_3)``, no cheirality: all
    four give the same ``E`` up to sign (a start for a refinement on the general manifold)."""
    U, Vt = _proper_svd(E)
    return U @ _W @ Vt, U[:, 2].copy()


def decompose_checked(
    E: FloatArray, h1: FloatArray, h2: FloatArray
) -> tuple[FloatArray, FloatArray, BoolArray]:
    """:func:`decompose_essential` without argument checks, for callers that have checked
    them (a finite ``(3, 3)`` ``E``; ``(N, 3)`` finite points with third coordinate 1)."""
    candidates, counts, masks = _votes(E, h1, h2)
    k = max(range(4), key=counts.__getitem__)
    if counts[k] == 0:
        raise DegenerateInputError(
            f"no correspondence of {len(masks[0])} triangulates in front of both cameras for "
            "any (R, t) of E: E does not explain these points (wrong matches or wrong E)"
        )
    R, t = candidates[k]
    return R, t, masks[k]


def decompose_essential(
    E: ArrayLike, x1: ArrayLike, x2: ArrayLike
) -> tuple[FloatArray, FloatArray, BoolArray]:
    """The relative pose ``(R, t)`` encoded by ``E``, chosen by cheirality.

    Args:
        E: ``(3, 3)`` essential matrix (any scale and sign), ``x2^T E x1 = 0``.
        x1, x2: ``(N, 2)`` or ``(N, 3)`` normalized matched points (use inliers).

    Returns:
        ``(R, t, in_front)``: rotation ``(3, 3)``, unit translation ``(3,)`` with
        ``X2 = R X1 + t`` (scale unknown), and ``(N,)`` bool of the points triangulated in front
        of both cameras by the chosen candidate.

    Raises:
        DegenerateInputError: bad points, ``E`` not of rank 2, or no point in front of both
            cameras for any candidate.
    """
    Ea = np.asarray(E, dtype=float)
    if Ea.shape != (3, 3) or not math.isfinite(float(np.abs(Ea).sum())):
        raise InvalidParameterError(f"E must be a finite (3, 3) matrix, got shape {Ea.shape}")
    h1, h2 = _checked_pair(x1, x2)
    return decompose_checked(Ea, h1, h2)


def rotation_angle_deg(R: ArrayLike) -> float:
    """Rotation angle (deg) of a rotation: ``atan2(|vee(R - R^T)| / 2, (tr R - 1) / 2)``."""
    Ra = np.asarray(R, dtype=float)
    v = np.array([Ra[2, 1] - Ra[1, 2], Ra[0, 2] - Ra[2, 0], Ra[1, 0] - Ra[0, 1]])
    return float(np.degrees(np.arctan2(0.5 * np.linalg.norm(v), 0.5 * (np.trace(Ra) - 1.0))))


def relative_pose_error(
    R_est: ArrayLike, t_est: ArrayLike, R_true: ArrayLike, t_true: ArrayLike
) -> tuple[float, float]:
    """``(rotation error, translation-direction error)`` in degrees.

    Rotation error: the angle of ``R_est R_true^T``. Translation error: the angle between the
    directions of ``t_est`` and ``t_true`` (``atan2(|a x b|, a . b)``, in ``[0, 180]``; the sign
    matters, it is fixed by cheirality).
    """
    Re = np.asarray(R_est, dtype=float)
    Rt = np.asarray(R_true, dtype=float)
    te = np.asarray(t_est, dtype=float).reshape(3)
    tt = np.asarray(t_true, dtype=float).reshape(3)
    if np.linalg.norm(te) == 0 or np.linalg.norm(tt) == 0:
        raise InvalidParameterError("translation directions need non-zero t_est and t_true")
    rot = rotation_angle_deg(Re @ Rt.T)
    trans = float(np.degrees(np.arctan2(np.linalg.norm(np.cross(te, tt)), te @ tt)))
    return rot, trans
