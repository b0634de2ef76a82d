r"""Upright essential matrices: rotation about the vertical y axis only (docs/method.md section 6).

With ``R_y(theta) = [[c, 0, s], [0, 1, 0], [-s, 0, c]]`` (``c = cos theta, s = sin theta``) and a
general translation ``t = (tx, ty, tz)``, ``E = [t]_x R_y(theta)`` is::

    [[ -ty s,          -tz,  ty c         ],        [[ a, b,  c ],
     [ tz c + tx s,     0,   tz s - tx c  ],   =     [ d, 0,  e ],
     [ -ty c,           tx,  -ty s        ]]         [-c, f,  a ]]

(``E11 = E33``, ``E13 = -E31``, ``E22 = 0``; 3 dof up to scale; the method's ``E_cv``).

Minimal 3-point solver. ``x2^T [t]_x R x1 = t . ((R x1) x x2)``, so the three correspondences
give ``M(theta) t = 0`` with rows ``m_i = (R_y(theta) x1_i) x x2_i``: ``det M(theta) = 0``. Each
row is linear in ``(cos, sin, 1)``: ``R_y = cos RA + sin RB + RC`` (``RA = diag(1, 0, 1)``,
``RB = [[0,0,1],[0,0,0],[-1,0,0]]``, ``RC = diag(0, 1, 0)``), so ``m_i = cos ra_i + sin rb_i +
rc_i`` (see :func:`upright_rows`). With ``tau = tan(theta / 2)``,
``p(tau) = (1 + tau^2)^3 det M`` is a sextic. At the circular points ``(cos, sin) = (1, +-i)``
the rotation part ``RA + i RB`` has rank one, all rows are orthogonal to one vector and the
determinant vanishes, so ``(1 + tau^2)`` divides ``p``: the problem reduces to the **quartic**
``q(tau) = (1 + tau^2)^2 det M(theta(tau))`` (at most 4 solutions). Its coefficients come
exactly from its values at five nodes ``tau in {-1, -1/2, 0, 1/2, 1}`` (a fixed 5x5
interpolation matrix), its real roots from the closed-form Ferrari solution vectorized over all
samples (:func:`quartic_real_roots`; the reversed polynomial in ``1 / tau`` is used where
``|q4| < |q0|``, so ``theta = pi`` is not lost), ``(cos, sin) = ((1 - tau^2), 2 tau) /
(1 + tau^2)``, and ``t`` is the null vector of ``M(theta)``, the cross product of two rows.

Structured least squares. Over ``N >= 5`` points, ``x2^T E x1 = 0`` is linear in
``p = (a, b, c, d, e, f)`` (rows ``(x2x x1x + x2z x1z, x2x x1y, x2x x1z - x2z x1x, x2y x1x,
x2y x1z, x2z x1y)``): the (weighted) least-squares ``p`` is the right singular vector of the
smallest singular value. That 6-parameter matrix ``F`` has 5 dof; it is projected exactly onto
the upright essential manifold (Frobenius-nearest ``[t]_x R_y(theta)``): for fixed ``theta``,
``E`` is linear in ``t`` with ``|[t]_x R|_F^2 = 2 |t|^2``, so the best ``t`` is
``g(theta) / 2`` with ``g_k = <F, [e_k]_x R_y(theta)>`` and ``|E - F|^2 = |F|^2 - |g|^2 / 2``.
``g = cos(theta) alpha + sin(theta) beta + gamma`` is linear in ``(cos, sin)``, so
``|g|^2 = K0 + K1 cos 2theta + K2 sin 2theta + K3 cos theta + K4 sin theta`` and its stationary
points are the real roots of a quartic in ``tan(theta / 2)``: the global maximum is taken
exactly. Because the projection keeps ``t_y = <F, [e_y]_x R> / 2 = -s a + c c`` (for ``F`` of
the 6-parameter form), the vertical part ``(E11, E13)`` can only shrink when the
horizontal block disagrees with it by ``theta - atan2(-a, c) -> 90 deg``;
:func:`upright_structure_residual` measures that disagreement (calibration errors).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from epihome.errors import InvalidParameterError, TooFewPointsError
from epihome.estimation.base import (
    FloatArray,
    as_correspondences,
    homogeneous_samples,
    normalize_essential,
    sampson_refits,
    weighted_null_vector,
)

MIN_POINTS = 3  # minimal solver
MIN_POINTS_LSQ = 5  # structured least squares (6 unknowns up to scale)


# --------------------------------------------------------------------------------------------
# polynomial helpers
# --------------------------------------------------------------------------------------------
_H_SIGN = np.array([-1.0, -1.0, 1.0, 1.0])
_Y_SIGMA = np.array([1.0, 1.0, -1.0, -1.0])
_Y_ROOT = np.array([1.0, -1.0, 1.0, -1.0])


def quartic_real_roots(
    q: FloatArray, imag_tol: float = 1e-7, polish: bool = True
) -> tuple[FloatArray, ...]:
    r"""Real roots of quartics ``q0 + q1 tau + ... + q4 tau^4``, closed form, vectorized.

    Args:
        q: ``(S, 5)`` coefficients, lowest degree first.
        imag_tol: relative tolerance on negative discriminants of Ferrari's quadratic
            factors: a nearly double pair of real roots split by noise into a complex pair is
            kept as its real part (an extra hypothesis costs nothing in RANSAC).
        polish: one Newton step on the resolvent and one on the quartic (RANSAC skips them:
            local optimization refines the winner anyway).

    Returns:
        ``(z, reversed, valid)``: ``z`` ``(S, 4)`` roots, ``reversed`` ``(S,)`` bool,
        ``valid`` ``(S, 4)`` marks real roots. Where ``|q4| < |q0|`` the reversed polynomial
        is solved and ``z = 1 / tau`` (so a vanishing leading coefficient, ``theta = pi``, is
        harmless); elsewhere ``z = tau``. For ``tau = tan(theta / 2)`` in both cases
        ``sin theta = 2 z / (1 + z^2)`` and ``cos theta = +-(1 - z^2) / (1 + z^2)`` (minus when
        reversed).

    Ferrari: the monic ``z^4 + B z^3 + C z^2 + D z + E`` becomes ``y^4 + p y^2 + q y + r``
    with ``z = y - B/4``; with ``m`` the largest real root of the resolvent
    ``m^3 + p m^2 + (p^2/4 - r) m - q^2/8`` (Cardano or the trigonometric form, one Newton
    step when polishing; it is >= 0 because the resolvent is ``-q^2/8 <= 0`` at 0) and
    ``sigma = sqrt(2m)``
    it factors as ``(y^2 - sigma y + p/2 + m + q/(2 sigma)) (y^2 + sigma y + p/2 + m -
    q/(2 sigma))``. One Newton step on the quartic polishes the roots. Only the
    measure-zero case ``q = 0`` with ``m = 0`` loses roots (use :func:`quartic_real_roots_eig`
    where every case matters).
    """
    qcm = np.ascontiguousarray(np.asarray(q, dtype=float).T)
    z, rev, valid = _quartic_cm(qcm, imag_tol, polish)
    return z.T, rev, valid.T


def _ferrari(e: Any, d: Any, c: Any, b: Any) -> tuple[Any, ...]:
    """Ferrari's reduction of the monic quartic ``z^4 + b z^3 + c z^2 + d z + e``, for arrays
    (:func:`_quartic_cm`) and plain floats (:func:`_real_quartic_roots_scalar`) alike.

    With ``z = y - b / 4`` the depressed quartic is ``y^4 + p y^2 + qq y + r``; its resolvent
    cubic in ``m`` is ``m^3 + p m^2 + (p^2 / 4 - r) m + c0`` with ``c0 = -qq^2 / 8``, and
    ``m + p / 3`` solves the depressed cubic ``w^3 + P w + Q``. Returns
    ``(b / 4, p, qq, r, p^2, c0, P, Q)``.
    """
    b4 = 0.25 * b
    b4s = b4 * b4
    p = c - 6.0 * b4s
    qq = d - 2.0 * b4 * (c - 4.0 * b4s)
    r = e - b4 * (d - b4 * (c - 3.0 * b4s))
    pp = p * p
    c0 = -0.125 * qq * qq
    P = -pp / 12.0 - r
    Q = p * (r / 3.0 - pp / 108.0) + c0
    return b4, p, qq, r, pp, c0, P, Q


def _quartic_cm(q: FloatArray, imag_tol: float, polish: bool) -> tuple[FloatArray, ...]:
    """:func:`quartic_real_roots` on coefficient-major ``(5, S)`` input, ``(4, S)`` output.

    (Contiguous rows keep every elementwise operation on contiguous memory.)
    """
    rev = np.abs(q[4]) < np.abs(q[0])
    co = np.where(rev, q[::-1], q)
    il = 1.0 / co[4]  # lead = 0 only if q = 0: non-finite, rejected below
    E0 = co[0] * il
    D = co[1] * il
    C = co[2] * il
    B = co[3] * il
    B4, p, qq, r, pp, c, P, Q = _ferrari(E0, D, C, B)
    delta = 0.25 * Q * Q + P * P * P / 27.0
    sd = np.sqrt(np.abs(delta))
    hq = -0.5 * Q
    w1 = np.cbrt(hq + sd) + np.cbrt(hq - sd)
    rho = np.sqrt(np.maximum(-P, 1e-100) / 3.0)
    w3 = 2.0 * rho * np.cos(np.arccos(np.maximum(np.minimum(hq / rho**3, 1.0), -1.0)) / 3.0)
    m = np.where(delta > 0, w1, w3) - p / 3.0
    if polish:  # one Newton step on the resolvent
        b = 0.25 * pp - r
        m = m - (((m + p) * m + b) * m + c) / ((3.0 * m + 2.0 * p) * m + b)
    m = np.maximum(m, 1e-300)
    sigma = np.sqrt(2.0 * m)
    h = qq / sigma
    pm = p + m
    dd = -2.0 * pm + (2.0 * h) * _H_SIGN[:, None]  # (4, S)
    valid = dd >= -imag_tol * (np.abs(pm) + np.abs(h))
    z = 0.5 * (sigma * _Y_SIGMA[:, None] + np.sqrt(np.maximum(dd, 0.0)) * _Y_ROOT[:, None])
    z -= B4
    if polish:
        f = (((z + B) * z + C) * z + D) * z + E0
        z -= f / (((4.0 * z + 3.0 * B) * z + 2.0 * C) * z + D)
    valid &= np.isfinite(z)
    return z, rev, valid


def quartic_real_roots_eig(q: FloatArray, imag_tol: float = 1e-9) -> tuple[FloatArray, ...]:
    """Same contract as :func:`quartic_real_roots`, via companion-matrix eigenvalues.

    Slower per polynomial (one LAPACK call each) but exact in every case.
    """
    S = q.shape[0]
    rev = np.abs(q[:, 4]) < np.abs(q[:, 0])
    co = np.where(rev[:, None], q[:, ::-1], q)
    lead = co[:, 4]
    ok = np.abs(lead) > 0
    co = co[:, :4] / np.where(ok, lead, 1.0)[:, None]
    comp = np.zeros((S, 4, 4))
    comp[:, 0, :] = -co[:, ::-1]
    comp[:, 1, 0] = comp[:, 2, 1] = comp[:, 3, 2] = 1.0
    ev = np.linalg.eigvals(comp)
    z = ev.real
    valid = (np.abs(ev.imag) <= imag_tol * (1.0 + np.abs(z))) & ok[:, None]
    return z, rev, valid


def _roots_to_cs(z: FloatArray, rev: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``(cos theta, sin theta)`` of the roots of :func:`quartic_real_roots` (broadcasting)."""
    inv = 1.0 / (1.0 + z * z)
    c = (1.0 - z * z) * inv
    return np.where(rev, -c, c), 2.0 * z * inv


def _real_quartic_roots_scalar(q: list[float]) -> list[tuple[float, float]]:
    """Real roots of one quartic ``q[0] + ... + q[4] tau^4`` as ``(cos, sin)`` of theta.

    Pure Python, the same Ferrari steps as :func:`quartic_real_roots` in real arithmetic
    (biquadratic branch when the resolvent root vanishes) and two Newton steps per root; a few
    microseconds, no NumPy call. The root at infinity (``theta = pi``) is the caller's to add.
    """
    rev = abs(q[4]) < abs(q[0])
    co = q[::-1] if rev else q
    if co[4] == 0.0:
        return []
    il = 1.0 / co[4]
    e, d, c, b = co[0] * il, co[1] * il, co[2] * il, co[3] * il
    b4, p, qq, r, pp, c_, P, Q = _ferrari(e, d, c, b)
    delta = 0.25 * Q * Q + P * P * P / 27.0
    if delta > 0:
        sd = math.sqrt(delta)
        w = math.cbrt(-0.5 * Q + sd) + math.cbrt(-0.5 * Q - sd)
    else:
        rho = math.sqrt(max(-P, 0.0) / 3.0)
        arg = -0.5 * Q / rho**3 if rho > 0 else 0.0
        w = 2.0 * rho * math.cos(math.acos(min(1.0, max(-1.0, arg))) / 3.0)
    m = w - p / 3.0
    b_ = 0.25 * pp - r
    dfm = (3.0 * m + 2.0 * p) * m + b_
    if dfm != 0.0:
        m -= (((m + p) * m + b_) * m + c_) / dfm
    scale = abs(p) + math.sqrt(abs(r)) + 1e-300
    ys: list[float] = []
    if m > 1e-12 * scale:
        sigma = math.sqrt(2.0 * m)
        h = qq / sigma
        tol = -1e-9 * (abs(p) + m + abs(h))
        for sg, dd in ((1.0, -2.0 * (p + m + h)), (-1.0, -2.0 * (p + m - h))):
            if dd >= tol:
                sq = math.sqrt(max(dd, 0.0))
                ys += [0.5 * (sg * sigma + sq), 0.5 * (sg * sigma - sq)]
    else:  # biquadratic y^4 + p y^2 + r
        disc = pp - 4.0 * r
        if disc >= 0.0:
            sq = math.sqrt(disc)
            for y2 in (0.5 * (-p + sq), 0.5 * (-p - sq)):
                if y2 >= 0.0:
                    ys += [math.sqrt(y2), -math.sqrt(y2)]
    out = []
    for y in ys:
        z = y - b4
        for _ in range(2):
            df = ((4.0 * z + 3.0 * b) * z + 2.0 * c) * z + d
            if df != 0.0:
                z -= ((((z + b) * z + c) * z + d) * z + e) / df
        inv = 1.0 / (1.0 + z * z)
        cs = (1.0 - z * z) * inv
        out.append((-cs if rev else cs, 2.0 * z * inv))
    return out


# --------------------------------------------------------------------------------------------
# parametrization
# --------------------------------------------------------------------------------------------
def rotation_y(theta: ArrayLike) -> FloatArray:
    """``R_y(theta) = [[c, 0, s], [0, 1, 0], [-s, 0, c]]`` for scalar or ``(K,)`` theta."""
    th = np.asarray(theta, dtype=float)
    c, s = np.cos(th), np.sin(th)
    R = np.zeros((*th.shape, 3, 3))
    R[..., 0, 0] = c
    R[..., 0, 2] = s
    R[..., 1, 1] = 1.0
    R[..., 2, 0] = -s
    R[..., 2, 2] = c
    return R


def _upright_from_cs(
    c: FloatArray, s: FloatArray, t: FloatArray, normalize: bool = True
) -> FloatArray:
    """``[t]_x R_y`` from ``cos``, ``sin`` ``(K,)`` and ``t`` ``(K, 3)`` (unit norm if asked)."""
    tx, ty, tz = t[..., 0], t[..., 1], t[..., 2]
    E = np.empty((*c.shape, 3, 3))
    a = -ty * s
    E[..., 0, 0] = a
    E[..., 0, 1] = -tz
    E[..., 0, 2] = ty * c
    E[..., 1, 0] = tz * c + tx * s
    E[..., 1, 1] = 0.0
    E[..., 1, 2] = tz * s - tx * c
    E[..., 2, 0] = -E[..., 0, 2]
    E[..., 2, 1] = tx
    E[..., 2, 2] = a
    return normalize_essential(E) if normalize else E


def upright_essential(theta: ArrayLike, t: ArrayLike) -> FloatArray:
    """``E = [t]_x R_y(theta)`` scaled to unit Frobenius norm; scalar/(K,) theta, (3,)/(K,3) t."""
    th = np.asarray(theta, dtype=float)
    tt = np.asarray(t, dtype=float)
    return _upright_from_cs(np.cos(th), np.sin(th), tt)


# --------------------------------------------------------------------------------------------
# minimal solver
# --------------------------------------------------------------------------------------------
# R_y(theta) = cos * _RA + sin * _RB + _RC, so the row of a correspondence is
# m(theta) = (R_y x1) x x2 = cos * ra + sin * rb + rc with r. = (_R. x1) x x2.
_RA = np.diag([1.0, 0.0, 1.0])
_RB = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
_RC = np.diag([0.0, 1.0, 0.0])
_ROW_BASIS = np.stack((_RA, _RB, _RC))
# q(tau) = (1 + tau^2)^2 det M(theta(tau)) is a quartic in tau = tan(theta/2) (module doc):
# evaluate it at five nodes and interpolate (exact for degree 4).
_TAU_NODES = np.array([-1.0, -0.5, 0.0, 0.5, 1.0])
_NODE_CS1 = np.stack(
    (
        (1.0 - _TAU_NODES**2) / (1.0 + _TAU_NODES**2),
        2.0 * _TAU_NODES / (1.0 + _TAU_NODES**2),
        np.ones(5),
    ),
    axis=1,
)  # (5, 3): cos, sin, 1 at the nodes
_INTERP = np.linalg.inv(_TAU_NODES[:, None] ** np.arange(5)) * (1.0 + _TAU_NODES**2) ** 2
# (a x b)_c = sum_ab eps_abc a_a b_b: the cross product as a (9, 3) map of the outer product
_EPS93 = np.zeros((9, 3))
for _a, _b, _c, _v in ((0, 1, 2, 1), (1, 2, 0, 1), (2, 0, 1, 1), (1, 0, 2, -1), (2, 1, 0, -1)):
    _EPS93[3 * _a + _b, _c] = _v
_EPS93[3 * 0 + 2, 1] = -1.0
# E = [t]_x R_y = sum_kj t_k (cos, sin, 1)_j [e_k]_x R_j: a (9, 9) map of the outer product
_TCS_TO_E = np.array(
    [
        (np.cross(np.eye(3)[k][None, :], np.eye(3)).T @ _ROW_BASIS[j]).ravel()
        for k in range(3)
        for j in range(3)
    ]
)


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def _rows_reference(x1: FloatArray, x2: FloatArray) -> FloatArray:
    """``(N, 3 basis, 3)``: ``(ra, rb, rc)`` by explicit cross products (defines the maps)."""
    return _cross(np.einsum("jab,nb->nja", _ROW_BASIS, x1), x2[:, None, :])


def _bilinear_map(func: object, width: int) -> FloatArray:
    """``(9, width)`` matrix ``P`` with ``func(x1, x2).ravel() = (x2 (outer) x1) P``.

    Valid for functions bilinear in ``(x1, x2)``; built by probing basis vectors.
    """
    P = np.zeros((9, width))
    eye = np.eye(3)
    for i in range(3):
        for j in range(3):
            P[3 * i + j] = np.asarray(func(eye[j][None], eye[i][None])).ravel()  # type: ignore[operator]
    return P


_A9_TO_ROWS = _bilinear_map(_rows_reference, 9)  # -> (3 basis, 3) rows
_A9_TO_NODES = _A9_TO_ROWS.reshape(9, 3, 3).transpose(0, 2, 1) @ _NODE_CS1.T  # (9, 3, 5)
_A9_TO_NODES = _A9_TO_NODES.transpose(0, 2, 1).reshape(9, 15)  # -> (5 nodes, 3) rows


def upright_rows(x1: FloatArray, x2: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Per-correspondence quantities of the minimal solver, for ``(N, 3)`` points.

    Returns ``(rows, nodes)``: ``rows`` ``(N, 3, 3)`` = ``(ra, rb, rc)`` such that
    ``m(theta) = (R_y(theta) x1) x x2 = cos ra + sin rb + rc``, i.e.::

        ra = (-Z1 Y2, Z1 X2 - X1 Z2, X1 Y2),  rb = (X1 Y2, -X1 X2 - Z1 Z2, Z1 Y2),
        rc = (Y1 Z2, 0, -Y1 X2)

    and ``nodes`` ``(N, 5, 3)``: ``m`` at the five interpolation nodes. Both are linear in the
    outer products ``x2 (outer) x1``, so they come from one matrix product.
    """
    a9 = (x2[:, :, None] * x1[:, None, :]).reshape(-1, 9)
    return (a9 @ _A9_TO_ROWS).reshape(-1, 3, 3), (a9 @ _A9_TO_NODES).reshape(-1, 5, 3)


# component-major maps for the RANSAC layout (see upright_prepare_cm)
_CM_ROWS = _A9_TO_ROWS.T.copy()  # (9 = 3 basis x 3 comps, 9) @ a9t -> (3, 3, N)
_CM_NODES = _A9_TO_NODES.reshape(9, 5, 3).transpose(2, 1, 0).reshape(15, 9).copy()  # -> (3, 5, N)


def upright_prepare_cm(a9t: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Component-major rows ``(3 basis, 3 comps, N)`` and nodes ``(3 comps, 5, N)``.

    ``a9t`` is ``(9, N)``: the outer products ``x2 (outer) x1`` as columns. Gathering samples
    from these layouts gives contiguous per-component blocks, which keeps every elementwise
    operation of the solver on contiguous memory.
    """
    n = a9t.shape[1]
    return (_CM_ROWS @ a9t).reshape(3, 3, n), (_CM_NODES @ a9t).reshape(3, 5, n)


def solve_upright_cm(
    rows: FloatArray,
    nodes: FloatArray,
    idx_t: np.ndarray,
    polish: bool = True,
    imag_tol: float = 1e-7,
) -> tuple[FloatArray, np.ndarray]:
    """Minimal upright solutions of the samples ``idx_t`` ``(3, S)`` (point indices).

    Args:
        rows, nodes: from :func:`upright_prepare_cm` (all points).
        idx_t: ``(3, S)`` indices of the three points of each sample.
        polish: Newton-polish the quartic roots.
        imag_tol: see :func:`quartic_real_roots` (RANSAC keeps nearly real pairs).

    Returns:
        ``(E9, sample)``: ``E9`` ``(9, H)`` row-major entries of the (unnormalized)
        solutions as columns, ``sample`` ``(H,)`` the sample of each.

    Steps (all array operations over samples / hypotheses): ``det M`` at the five nodes by
    the triple product, the interpolation to the quartic's coefficients, the vectorized
    quartic, ``(cos, sin)`` of each real root, ``t = m_0 x m_1`` (the three rows of a sample
    have rank 2, so two of them fix the null vector) and ``E = [t]_x R_y`` as one linear map
    of ``t (outer) (cos, sin, 1)``.
    """
    S = idx_t.shape[1]
    g0 = nodes[:, :, idx_t[0]]  # (3 comps, 5, S)
    g1 = nodes[:, :, idx_t[1]]
    g2 = nodes[:, :, idx_t[2]]
    cross12 = _EPS93.T @ (g1[:, None] * g2[None, :]).reshape(9, 5 * S)  # (3, 5 S)
    det = (g0.reshape(3, 5 * S) * cross12).sum(axis=0).reshape(5, S)  # det M at the nodes
    z, rev, valid = _quartic_cm(_INTERP @ det, imag_tol, polish)
    ri, si = np.nonzero(valid)
    z = z[ri, si]
    z2 = z * z
    inv = 1.0 / (1.0 + z2)
    cs1 = np.empty((3, si.size))
    cs1[0] = (1.0 - z2) * inv
    cs1[0, rev[si]] *= -1.0
    cs1[1] = 2.0 * z * inv
    cs1[2] = 1.0
    r = rows[:, :, idx_t[:2, si]]  # (3 basis, 3 comps, 2 points, H)
    M = cs1[0] * r[0] + cs1[1] * r[1] + r[2]  # (3, 2, H): m_0, m_1 at each root
    t = _EPS93.T @ (M[:, None, 0] * M[None, :, 1]).reshape(9, -1)  # m_0 x m_1, (3, H)
    E9 = _TCS_TO_E.T @ (t[:, None, :] * cs1[None, :, :]).reshape(9, -1)
    return E9, si


def solve_upright_3pt(x1: ArrayLike, x2: ArrayLike) -> tuple[FloatArray, np.ndarray]:
    """All real upright essential matrices through each of ``S`` 3-point samples.

    Args:
        x1, x2: ``(S, 3, 3)`` homogeneous points (third coordinate 1), or one sample
            ``(3, 3)`` / ``(3, 2)``.

    Returns:
        ``(E, sample)``: ``E`` ``(H, 3, 3)`` unit-norm solutions (up to 4 per sample, the real
        roots of the quartic of the module docstring), ``sample`` ``(H,)`` the index of the
        sample each came from. No validation (RANSAC hot path): degenerate samples give no or
        meaningless solutions.
    """
    a1, a2 = homogeneous_samples(x1, x2)
    S = a1.shape[0]
    p1 = a1.reshape(-1, 3)
    p2 = a2.reshape(-1, 3)
    with np.errstate(all="ignore"):
        rows, nodes = upright_prepare_cm((p2[:, :, None] * p1[:, None, :]).reshape(-1, 9).T)
        E9, si = solve_upright_cm(rows, nodes, np.arange(3 * S).reshape(S, 3).T, True, 1e-10)
        E = normalize_essential(E9.T.reshape(-1, 3, 3))
    ok = np.all(np.isfinite(E), axis=(1, 2))
    return E[ok], si[ok]


# --------------------------------------------------------------------------------------------
# structured least squares and exact projection
# --------------------------------------------------------------------------------------------
def upright_design_matrix(x1: FloatArray, x2: FloatArray) -> FloatArray:
    """Rows of ``x2^T E x1`` in ``p = (a, b, c, d, e, f)``: ``(N, 3)`` x2 -> ``(N, 6)``."""
    X1, Y1, Z1 = x1[..., 0], x1[..., 1], x1[..., 2]
    X2, Y2, Z2 = x2[..., 0], x2[..., 1], x2[..., 2]
    return np.stack((X2 * X1 + Z2 * Z1, X2 * Y1, X2 * Z1 - Z2 * X1, Y2 * X1, Y2 * Z1, Z2 * Y1), -1)


_A9_TO_DESIGN = _bilinear_map(upright_design_matrix, 6)


def upright_params_to_matrix(p: ArrayLike) -> FloatArray:
    """``(a, b, c, d, e, f)`` -> ``[[a, b, c], [d, 0, e], [-c, f, a]]`` (``(..., 6)`` -> 3x3)."""
    v = np.asarray(p, dtype=float)
    idx = np.array([0, 1, 2, 3, 6, 4, 7, 5, 0])  # index 6 = 0, index 7 = -c
    ext = np.concatenate((v, np.zeros((*v.shape[:-1], 1)), -v[..., 2:3]), axis=-1)
    return ext[..., idx].reshape(*v.shape[:-1], 3, 3)


def fit_upright_linear(
    x1: FloatArray, x2: FloatArray, weights: FloatArray | None = None, check: bool = True
) -> FloatArray:
    """Weighted linear least squares of the 6-parameter upright form; ``(3, 3)``, unit norm.

    Minimizes ``sum_i w_i^2 (x2_i^T F x1_i)^2`` over ``F = [[a,b,c],[d,0,e],[-c,f,a]]``,
    ``|p| = 1``. The result satisfies the linear structure but not yet the quadratic
    constraints of an essential matrix (see :func:`project_upright`).

    Raises:
        DegenerateInputError: rank of the design matrix below 5 (``check=True``).
    """
    A = upright_design_matrix(x1, x2)
    v = weighted_null_vector(A, weights, 5, "upright least squares", check)
    return normalize_essential(upright_params_to_matrix(v))


# the half-angle parameter of the projection is tan((theta - theta0) / 2) for a fixed, generic
# theta0, so that exact symmetric inputs (stationary points at theta = 0 and pi, e.g. the pure
# forward translation) do not degenerate the quartic; the batched path adds a second one
_PROJ_THETA0 = (0.7312, 1.8312)


def _stationary_quartic(k1: float, k2: float, k3: float, k4: float) -> list[float]:
    """Stationary points of ``K1 cos 2th + K2 sin 2th + K3 cos th + K4 sin th`` (tan-half)."""
    return [2 * k2 + k4, -8 * k1 - 2 * k3, -12 * k2, 8 * k1 - 2 * k3, 2 * k2 - k4]


def _project_upright_single(f: list[float]) -> tuple[float, float, list[float]]:
    """Pure-Python exact projection of one matrix (row-major ``f``): ``(cos, sin, t)``."""
    f11, f12, f13, f21, _, f23, f31, f32, f33 = f
    al0 = (-f23, f13 - f31, f21)
    be0 = (f21, -(f11 + f33), f23)
    ga = (f32, 0.0, -f12)
    c0, s0 = math.cos(_PROJ_THETA0[0]), math.sin(_PROJ_THETA0[0])
    al = [al0[k] * c0 + be0[k] * s0 for k in range(3)]  # g in theta' = theta - theta0
    be = [be0[k] * c0 - al0[k] * s0 for k in range(3)]
    aa = al[0] * al[0] + al[1] * al[1] + al[2] * al[2]
    bb = be[0] * be[0] + be[1] * be[1] + be[2] * be[2]
    k1 = 0.5 * (aa - bb)
    k2 = al[0] * be[0] + al[1] * be[1] + al[2] * be[2]
    k3 = 2.0 * (al[0] * ga[0] + al[2] * ga[2])
    k4 = 2.0 * (be[0] * ga[0] + be[2] * ga[2])
    quart = _stationary_quartic(k1, k2, k3, k4)
    big = max(abs(v) for v in quart)
    if max(abs(quart[0]), abs(quart[4])) <= 1e-13 * big:  # rare: fall back to numpy.roots
        roots = np.roots(quart[::-1]) if big > 0 else np.zeros(0)
        cands = []
        for z in roots[np.abs(roots.imag) <= 1e-7 * (1 + np.abs(roots.real))].real.tolist():
            inv = 1.0 / (1.0 + z * z)
            cands.append(((1.0 - z * z) * inv, 2.0 * z * inv))
    else:
        cands = _real_quartic_roots_scalar(quart)
    cands += [(-1.0, 0.0), (1.0, 0.0)]  # theta' = pi (tau = inf) and 0
    best = None
    best_val = -1.0
    for c, s in cands:
        g = [c * al[k] + s * be[k] + ga[k] for k in range(3)]
        val = g[0] * g[0] + g[1] * g[1] + g[2] * g[2]
        if val > best_val:
            best_val, best = val, (c, s, g)
    assert best is not None
    c, s, g = best
    return c * c0 - s * s0, s * c0 + c * s0, [0.5 * g[0], 0.5 * g[1], 0.5 * g[2]]


def project_upright_fast(f: list[float]) -> FloatArray:
    """:func:`project_upright` of one row-major 3x3 ``f`` (list), unnormalized ``E`` only."""
    c, s, (tx, ty, tz) = _project_upright_single(f)
    a = -ty * s
    return np.array([[a, -tz, ty * c], [tz * c + tx * s, 0.0, tz * s - tx * c], [-ty * c, tx, a]])


def project_upright(F: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
    r"""Frobenius-nearest upright essential matrix ``[t]_x R_y(theta)`` to ``F``, exactly.

    Args:
        F: ``(3, 3)`` or ``(K, 3, 3)`` (any matrices; typically the 6-parameter fit).

    Returns:
        ``(E, theta, t)``: unit-norm ``E`` with the shape of ``F``, ``theta`` and ``t`` of the
        projection (before normalization: ``E ~ [t]_x R_y(theta)``).

    With ``g(theta) = cos alpha + sin beta + gamma``, ``alpha = (-F23, F13 - F31, F21)``,
    ``beta = (F21, -(F11 + F33), F23)``, ``gamma = (F32, 0, -F12)``, it maximizes
    ``|g|^2 = K0 + K1 cos 2theta + K2 sin 2theta + K3 cos theta + K4 sin theta``
    (``K1 = (|alpha|^2 - |beta|^2)/2``, ``K2 = alpha.beta``, ``K3 = 2 alpha.gamma``,
    ``K4 = 2 beta.gamma``) over all its stationary points, the real roots of
    ``(2K2 - K4) tau^4 + (8K1 - 2K3) tau^3 - 12 K2 tau^2 - (8K1 + 2K3) tau + 2K2 + K4``
    (``tau = tan(theta / 2)``), plus ``theta = pi``; then ``t = g(theta) / 2``.
    """
    Fa = np.asarray(F, dtype=float)
    if Fa.ndim == 2:
        c, s, t = _project_upright_single(Fa.ravel().tolist())
        tt = np.array(t)
        E = _upright_from_cs(np.float64(c), np.float64(s), tt)
        return E, np.float64(math.atan2(s, c)), tt
    f = Fa.reshape(-1, 9)
    K = f.shape[0]
    al0 = np.stack((-f[:, 5], f[:, 2] - f[:, 6], f[:, 3]), 1)
    be0 = np.stack((f[:, 3], -(f[:, 0] + f[:, 8]), f[:, 5]), 1)
    ga = np.stack((f[:, 7], np.zeros(K), -f[:, 1]), 1)
    cs_all, g_all, val_all = [], [], []
    for th0 in _PROJ_THETA0:  # two parametrizations (a fixed pair, not a loop over data)
        c0, s0 = math.cos(th0), math.sin(th0)
        al = al0 * c0 + be0 * s0
        be = be0 * c0 - al0 * s0
        K1 = 0.5 * (np.sum(al * al, 1) - np.sum(be * be, 1))
        K2 = np.sum(al * be, 1)
        K3 = 2.0 * np.sum(al * ga, 1)
        K4 = 2.0 * np.sum(be * ga, 1)
        quart = np.stack(_stationary_quartic(K1, K2, K3, K4), 1)  # type: ignore[arg-type]
        z, rev, valid = quartic_real_roots_eig(quart)
        c, s = _roots_to_cs(z, rev[:, None])
        c = np.concatenate((c, -np.ones((K, 1)), np.ones((K, 1))), 1)  # + theta' = pi, 0
        s = np.concatenate((s, np.zeros((K, 2))), 1)
        valid = np.concatenate((valid, np.ones((K, 2), bool)), 1)
        g = c[..., None] * al[:, None] + s[..., None] * be[:, None] + ga[:, None]  # (K, 6, 3)
        val_all.append(np.where(valid, np.sum(g * g, -1), -np.inf))
        cs_all.append(np.stack((c * c0 - s * s0, s * c0 + c * s0), -1))
        g_all.append(g)
    val = np.concatenate(val_all, 1)
    cs = np.concatenate(cs_all, 1)
    g = np.concatenate(g_all, 1)
    k = np.argmax(val, 1)
    i = np.arange(K)
    cb, sb, t = cs[i, k, 0], cs[i, k, 1], 0.5 * g[i, k]
    return _upright_from_cs(cb, sb, t), np.arctan2(sb, cb), t


def upright_structure_residual(F: ArrayLike) -> float:
    """Relative Frobenius distance of ``F`` from the upright essential manifold (0 = upright).

    ``|F - P(F)|_F / |F|_F`` with ``P`` the (unnormalized) exact projection.
    """
    Fa = np.asarray(F, dtype=float)
    nf = float(np.linalg.norm(Fa))
    if nf == 0:
        return 0.0
    Fn = Fa / nf
    E, _, _ = project_upright(Fn)
    return float(np.linalg.norm(Fn - E * np.sum(E * Fn)))


def refine_upright(
    x1: ArrayLike, x2: ArrayLike, weights: ArrayLike | None = None, sampson_iterations: int = 2
) -> FloatArray:
    """Structured least-squares upright ``E`` from ``N >= 5`` correspondences (unit norm).

    The 6-parameter weighted linear fit (:func:`fit_upright_linear`) followed by the exact
    projection (:func:`project_upright`), then ``sampson_iterations`` refits with the rows
    weighted by ``w_i / |grad_i|`` of the current estimate (iteratively reweighted least
    squares of the Sampson error). Exact for noise-free upright data.

    Raises:
        TooFewPointsError: fewer than 5 correspondences (with weight > 0).
        DegenerateInputError: NaN/inf, identical points, rank-deficient system.
    """
    h1, h2 = as_correspondences(x1, x2, MIN_POINTS_LSQ, "upright least squares")
    w = _check_weights(weights, h1.shape[0], MIN_POINTS_LSQ, "upright least squares")
    return sampson_refits(
        fit_upright_linear, lambda F: project_upright(F)[0], h1, h2, w, sampson_iterations
    )


def _check_weights(weights: ArrayLike | None, n: int, need: int, solver: str) -> FloatArray | None:
    """Validated ``(n,)`` non-negative weights with at least ``need`` non-zero (or None)."""
    if weights is None:
        return None
    w = np.asarray(weights, dtype=float)
    if w.shape != (n,) or not np.all(np.isfinite(w)) or np.any(w < 0):
        raise InvalidParameterError(f"weights must be ({n},) finite and >= 0, got shape {w.shape}")
    if np.count_nonzero(w) < need:
        raise TooFewPointsError(
            f"{solver} needs at least {need} points with weight > 0, got {np.count_nonzero(w)}"
        )
    return w
