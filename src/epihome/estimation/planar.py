r"""Planar essential matrices: rotation about y, translation in the x-z plane
(docs/method.md section 6).

With ``t = (tx, 0, tz)`` and ``R_y(theta)`` (see :mod:`epihome.estimation.upright`),
``E = [t]_x R_y(theta)`` has only four non-zero entries::

    [[ 0,            -tz,  0           ],        [[0, b, 0],
     [ tz c + tx s,   0,   tz s - tx c ],   =     [d, 0, e],
     [ 0,             tx,  0           ]]         [0, f, 0]]

and ``b^2 + f^2 = d^2 + e^2`` (``= tx^2 + tz^2``): 2 dof up to scale (the method's ``E_ct``).
Conversely any ``(b, d, e, f)`` with ``|(b, f)| = |(d, e)|`` is such a matrix: ``(d, e)`` is
the reflection ``[[c, s], [s, -c]]`` of ``(tz, tx) = (-b, f)``, which fixes ``theta``.

Minimal 2-point solver. Each correspondence gives ``tx m_x + tz m_z = 0`` with
``m = (R_y(theta) x1) x x2``; two of them have a non-zero ``(tx, tz)`` iff
``det [[m1_x, m1_z], [m2_x, m2_z]] = 0``. ``m = cos ra + sin rb + rc`` is linear in
``(cos, sin, 1)``; with ``tau = tan(theta / 2)`` the determinant times ``(1 + tau^2)^2`` is a
quartic in ``tau`` which vanishes at ``tau = +-i`` (the rotation part has rank one at the
circular points and both rows become proportional), so it is ``(1 + tau^2)`` times the
**quadratic** ``q(tau) = (1 + tau^2) det(theta(tau))``: at most 2 solutions. Its coefficients
come exactly from its values at ``tau = -1, 0, 1``, its roots from the numerically stable
closed form (each as ``tau`` or ``1 / tau``, whichever is at most 1 in magnitude, so
``theta = pi`` is not lost), then ``(tx, tz) = (m_z, -m_x)`` of the longer row.

Structured least squares (:func:`refine_planar`). ``x2^T E x1 = b x2x x1y + d x2y x1x +
e x2y x1z + f x2z x1y`` is
linear in ``p = (b, d, e, f)``; the (weighted) least-squares ``p`` (``N >= 3``) is projected
exactly onto the manifold: the Frobenius-nearest pair with ``|u| = |w|`` to ``u0 = (b, f)``,
``w0 = (d, e)`` keeps both directions and sets both norms to ``(|u0| + |w0|) / 2`` (for fixed
norms the directions are best kept; then ``(|u0| - r)^2 + (|w0| - r)^2`` is minimal at the
mean). Any ``(3, 3)`` matrix is first projected on the linear subspace (its four entries),
which keeps the result the Frobenius-nearest planar essential matrix. Sampson-reweighted refits
and a Gauss-Newton polish in ``(theta, phi)`` follow (see :func:`refine_planar`).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from epihome.errors import DegenerateInputError
from epihome.estimation.base import (
    FloatArray,
    as_correspondences,
    homogeneous_samples,
    normalize_essential,
    sampson_refits,
    sampson_weights,
    weighted_null_vector,
)
from epihome.estimation.upright import _ROW_BASIS, _check_weights, _roots_to_cs

MIN_POINTS = 2  # minimal solver
MIN_POINTS_LSQ = 3  # structured least squares (4 unknowns up to scale)

_NODES = np.array([-1.0, 0.0, 1.0])
_NODE_CS1 = np.stack(
    ((1.0 - _NODES**2) / (1.0 + _NODES**2), 2.0 * _NODES / (1.0 + _NODES**2), np.ones(3)), axis=1
)  # (3, 3): cos, sin, 1 at the nodes
# q(tau) = (1 + tau^2) det2 M(theta(tau)) is a quadratic: interpolate it from three nodes.
_INTERP = np.linalg.inv(_NODES[:, None] ** np.arange(3)) * (1.0 + _NODES**2)


def planar_essential(theta: ArrayLike, tx: ArrayLike, tz: ArrayLike) -> FloatArray:
    """``E = [(tx, 0, tz)]_x R_y(theta)`` scaled to unit Frobenius norm (broadcasting)."""
    th, a, b = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (theta, tx, tz)))
    return _planar_from_cs(np.cos(th), np.sin(th), a, b)


def _planar_from_cs(
    c: FloatArray, s: FloatArray, tx: FloatArray, tz: FloatArray, normalize: bool = True
) -> FloatArray:
    E = np.zeros((*c.shape, 3, 3))
    E[..., 0, 1] = -tz
    E[..., 1, 0] = tz * c + tx * s
    E[..., 1, 2] = tz * s - tx * c
    E[..., 2, 1] = tx
    return normalize_essential(E) if normalize else E


def planar_rows(x1: FloatArray, x2: FloatArray) -> FloatArray:
    """``(N, 3)`` x2 -> ``(N, 3, 2)``: x and z components of ``ra, rb, rc`` (see upright).

    ``m(theta) = (R_y(theta) x1) x x2 = cos ra + sin rb + rc``.
    """
    ox1 = np.einsum("jab,nb->nja", _ROW_BASIS, x1)
    X2 = x2[:, None, :]
    mx = ox1[..., 1] * X2[..., 2] - ox1[..., 2] * X2[..., 1]
    mz = ox1[..., 0] * X2[..., 1] - ox1[..., 1] * X2[..., 0]
    return np.stack((mx, mz), axis=-1)


def solve_planar_rows(rows: FloatArray) -> tuple[FloatArray, np.ndarray]:
    """Minimal planar solutions from precomputed rows ``(S, 2 points, 3, 2)``.

    Returns ``(E (H, 3, 3) not normalized, sample (H,))``; see :func:`solve_planar_2pt`.
    """
    Mk = np.einsum("kj,spja->skpa", _NODE_CS1, rows)  # (S, 3 nodes, 2 points, 2)
    det = Mk[..., 0, 0] * Mk[..., 1, 1] - Mk[..., 0, 1] * Mk[..., 1, 0]  # (S, 3)
    q = det @ _INTERP.T  # q0 + q1 tau + q2 tau^2
    q0, q1, q2 = q[:, 0], q[:, 1], q[:, 2]
    disc = q1 * q1 - 4.0 * q2 * q0
    sq = np.sqrt(np.maximum(disc, 0.0))
    w = -0.5 * (q1 + np.where(q1 >= 0, sq, -sq))
    # roots tau = w / q2 and q0 / w; solved as z = tau where |tau| <= 1 else z = 1/tau
    num = np.stack((w, q0), axis=1)
    den = np.stack((q2, w), axis=1)
    rev = np.abs(num) > np.abs(den)
    z = np.where(rev, den, num) / np.where(rev, num, den)
    valid = (disc >= -1e-12 * (q1 * q1 + np.abs(q2 * q0)))[:, None] & np.isfinite(z)
    si, ri = np.nonzero(valid)
    c, s = _roots_to_cs(z[si, ri], rev[si, ri])
    r = rows[si]  # (H, 2 points, 3, 2)
    M = c[:, None, None] * r[:, :, 0] + s[:, None, None] * r[:, :, 1] + r[:, :, 2]  # (H, 2, 2)
    l0 = np.sum(M[:, 0] ** 2, axis=-1)
    l1 = np.sum(M[:, 1] ** 2, axis=-1)
    m = np.where((l0 >= l1)[:, None], M[:, 0], M[:, 1])
    return _planar_from_cs(c, s, m[:, 1], -m[:, 0], normalize=False), si


def solve_planar_2pt(x1: ArrayLike, x2: ArrayLike) -> tuple[FloatArray, np.ndarray]:
    """All real planar essential matrices through each of ``S`` 2-point samples, as
    :func:`~epihome.estimation.upright.solve_upright_3pt` does for 3-point ones: ``x1``, ``x2``
    ``(S, 2, 3)`` (or one sample ``(2, 3)`` / ``(2, 2)``); up to 2 solutions per sample, the
    real roots of the quadratic of the module docstring. No validation (RANSAC hot path).
    """
    a1, a2 = homogeneous_samples(x1, x2)
    S = a1.shape[0]
    with np.errstate(all="ignore"):
        rows = planar_rows(a1.reshape(-1, 3), a2.reshape(-1, 3)).reshape(S, 2, 3, 2)
        E, si = solve_planar_rows(rows)
        E = normalize_essential(E)
    ok = np.all(np.isfinite(E), axis=(1, 2))
    return E[ok], si[ok]


def planar_design_matrix(x1: FloatArray, x2: FloatArray) -> FloatArray:
    """Rows of ``x2^T E x1`` in ``p = (b, d, e, f)``: ``(N, 3)`` x2 -> ``(N, 4)``."""
    return np.stack(
        (x2[:, 0] * x1[:, 1], x2[:, 1] * x1[:, 0], x2[:, 1] * x1[:, 2], x2[:, 2] * x1[:, 1]), -1
    )


def project_planar(F: ArrayLike) -> FloatArray:
    """Frobenius-nearest planar essential matrix to ``(3, 3)`` or ``(K, 3, 3)`` ``F``, unit norm.

    Keeps the four entries ``F12, F21, F23, F32``; sets ``|(F12, F32)|`` and ``|(F21, F23)|``
    to their mean, keeping both directions.

    Raises:
        DegenerateInputError: one of the two halves is zero (the direction, hence ``theta``
            or ``t``, is undetermined).
    """
    Fa = np.asarray(F, dtype=float)
    u = np.stack((Fa[..., 0, 1], Fa[..., 2, 1]), -1)  # (-tz, tx)
    w = np.stack((Fa[..., 1, 0], Fa[..., 1, 2]), -1)
    nu = np.linalg.norm(u, axis=-1, keepdims=True)
    nw = np.linalg.norm(w, axis=-1, keepdims=True)
    tiny = 1e-14 * (nu + nw + 1e-300)
    if np.any(nu <= tiny) or np.any(nw <= tiny):
        raise DegenerateInputError(
            f"planar projection: |(E12, E32)| = {float(np.min(nu)):.3g} or |(E21, E23)| = "
            f"{float(np.min(nw)):.3g} is zero, the rotation angle is undetermined; the points "
            "do not constrain a planar motion (use more, better spread points)"
        )
    r = 0.5 * (nu + nw)
    u = u * (r / nu)
    w = w * (r / nw)
    E = np.zeros(Fa.shape)
    E[..., 0, 1] = u[..., 0]
    E[..., 2, 1] = u[..., 1]
    E[..., 1, 0] = w[..., 0]
    E[..., 1, 2] = w[..., 1]
    return normalize_essential(E)


def planar_params(E: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``(theta, tx, tz)`` of a planar ``E ~ [(tx, 0, tz)]_x R_y(theta)`` (same scale/sign).

    ``tz = -E12``, ``tx = E32``, and ``(cos, sin)`` from ``(E21, E23) = R (tz, tx)`` with the
    reflection ``R = [[c, s], [s, -c]]``: ``c = (E21 tz - E23 tx) / |t|^2``,
    ``s = (E21 tx + E23 tz) / |t|^2``.
    """
    Ea = np.asarray(E, dtype=float)
    tz = -Ea[..., 0, 1]
    tx = Ea[..., 2, 1]
    d, e = Ea[..., 1, 0], Ea[..., 1, 2]
    c = d * tz - e * tx
    s = d * tx + e * tz
    return np.arctan2(s, c), tx, tz


def fit_planar_linear(
    x1: FloatArray, x2: FloatArray, weights: FloatArray | None = None, check: bool = True
) -> FloatArray:
    """Weighted linear least squares of the 4-parameter planar form; ``(3, 3)``, unit norm.

    Raises:
        DegenerateInputError: rank of the design matrix below 3 (``check=True``).
    """
    A = planar_design_matrix(x1, x2)
    b, d, e, f = weighted_null_vector(A, weights, 3, "planar least squares", check)
    return normalize_essential(np.array([[0.0, b, 0.0], [d, 0.0, e], [0.0, f, 0.0]]))


def refine_planar(
    x1: ArrayLike,
    x2: ArrayLike,
    weights: ArrayLike | None = None,
    sampson_iterations: int = 2,
    polish_iterations: int = 3,
) -> FloatArray:
    """Structured least-squares planar ``E`` from ``N >= 3`` correspondences (unit norm).

    The 4-parameter weighted linear fit followed by the exact projection
    (:func:`project_planar`), then ``sampson_iterations`` Sampson-reweighted refits (as in
    :func:`epihome.estimation.upright.refine_upright`), then ``polish_iterations``
    Gauss-Newton steps of the Sampson-weighted residuals directly in the two parameters
    ``E(theta, phi) = [[0, -cos phi, 0], [cos(theta - phi), 0, sin(theta - phi)],
    [0, sin phi, 0]]`` (``t = (sin phi, 0, cos phi)``), which keeps the structure exactly and
    removes the bias of the Frobenius projection. Exact for noise-free planar data.

    Raises:
        TooFewPointsError: fewer than 3 correspondences (with weight > 0).
        DegenerateInputError: NaN/inf, identical points, rank-deficient system.
    """
    h1, h2 = as_correspondences(x1, x2, MIN_POINTS_LSQ, "planar least squares")
    w = _check_weights(weights, h1.shape[0], MIN_POINTS_LSQ, "planar least squares")
    E = sampson_refits(fit_planar_linear, project_planar, h1, h2, w, sampson_iterations)
    if polish_iterations > 0:
        E = _polish_planar(E, h1, h2, w, polish_iterations)
    return E


def _planar_from_angles(theta: float, phi: float) -> FloatArray:
    c, s = math.cos(phi), math.sin(phi)
    return np.array(
        [[0.0, -c, 0.0], [math.cos(theta - phi), 0.0, math.sin(theta - phi)], [0.0, s, 0.0]]
    )


def _polish_planar(
    E: FloatArray, h1: FloatArray, h2: FloatArray, w: FloatArray | None, iterations: int
) -> FloatArray:
    """Gauss-Newton on ``(theta, phi)`` of the Sampson-weighted algebraic residuals."""
    th, tx, tz = planar_params(E)
    theta, phi = float(th), float(math.atan2(tx, tz))
    # x2^T E x1 = -cos(phi) X2 Y1 + sin(phi) Z2 Y1 + Y2 (cos(theta-phi) X1 + sin(theta-phi) Z1)
    a12 = h2[:, 0] * h1[:, 1]
    a32 = h2[:, 2] * h1[:, 1]
    a21 = h2[:, 1] * h1[:, 0]
    a23 = h2[:, 1] * h1[:, 2]
    for _ in range(iterations):
        Ec = _planar_from_angles(theta, phi)
        ws = sampson_weights(Ec, h1, h2) * (1.0 if w is None else w)
        c, s = math.cos(phi), math.sin(phi)
        cd, sd = math.cos(theta - phi), math.sin(theta - phi)
        r = (-c * a12 + s * a32 + cd * a21 + sd * a23) * ws
        d_theta = (-sd * a21 + cd * a23) * ws
        d_phi = (s * a12 + c * a32 + sd * a21 - cd * a23) * ws
        J = np.stack((d_theta, d_phi), axis=1)
        step, *_ = np.linalg.lstsq(J, -r, rcond=None)
        theta += float(step[0])
        phi += float(step[1])
    Ep = _planar_from_angles(theta, phi)
    Ep /= np.linalg.norm(Ep)
    return Ep if np.sum(Ep * E) >= 0 else -Ep
