r"""Non-linear refinement of a relative pose on its manifold (Levenberg-Marquardt, robust loss).

The final step of current robust estimators (PoseLib, MAGSAC++ / OpenCV USAC): starting from
a pose ``(R, t)`` (``X2 = R X1 + t``, ``|t| = 1``, ``E = [t]_x R``, ``x2^T E x1 = 0``), minimize
a robust cost of the Sampson residuals over the pose manifold itself, so that every iterate is
an exact essential matrix of the chosen structure.

Residual. For a correspondence ``(x1, x2)`` (homogeneous, third coordinate 1) let
``a = x2^T E x1``, ``u = E x1``, ``v = E^T x2``, ``P = diag(1, 1, 0)`` and
``g = u1^2 + u2^2 + v1^2 + v2^2 = |P u|^2 + |P v|^2``. The signed Sampson residual is::

    r = a / sqrt(g)            (r^2 = squared Sampson distance, normalized image units)

Its derivative with respect to ``E`` is a 3x3 matrix per point (``da/dE = x2 x1^T``,
``dg/dE = 2 (P u x1^T + x2 (P v)^T)``)::

    dr/dE = (x2 x1^T - (a / g) (P u x1^T + x2 (P v)^T)) / sqrt(g)

``r`` is homogeneous of degree 0 in ``E``, so ``<dr/dE, E> = 0``: the scale of ``E`` is not a
direction of the problem. With ``dE/dp_k`` the derivative of ``E`` along the k-th local
parameter, the Jacobian is ``J_ik = <dr_i/dE, dE/dp_k>_F``. It is computed without forming
``dr/dE``: ``a`` and the four entries ``q = (P u, P v)`` of the gradient are linear in ``E``,
so one ``(5 N, 9) @ (9, K + 1)`` product gives them for ``E`` and their derivatives ``da_k``,
``dq_k`` along every ``dE/dp_k``, and ``J_ik = (da_k - (a / g) q . dq_k) / sqrt(g)``.

Manifolds (local parameters ``p`` around the current point, retraction, ``dE/dp`` at 0;
``e_y = (0, 1, 0)``, ``R_y(theta) = exp(theta [e_y]_x)``, ``B = (b1, b2)`` an orthonormal basis
of the tangent plane of the unit sphere at ``t``):

- general (5 dof), ``p = (w, beta) in R^3 x R^2``: ``R <- exp([w]_x) R`` (Rodrigues),
  ``t <- normalize(t + B beta)``;
  ``dE/dw_k = [t]_x [e_k]_x R``, ``dE/dbeta_j = [b_j]_x R``.
- upright (3 dof; rotation about y, any ``t``: ``E22 = 0``, ``E11 = E33``, ``E13 = -E31``, see
  :mod:`epihome.estimation.upright`), ``p = (dtheta, beta)``: ``theta <- theta + dtheta``,
  ``t <- normalize(t + B beta)``; ``dE/dtheta = [t]_x [e_y]_x R_y``, ``dE/dbeta_j = [b_j]_x R_y``.
- planar (2 dof; upright with ``t_y = 0``: only ``E12, E21, E23, E32`` non-zero, see
  :mod:`epihome.estimation.planar`), ``t = (sin phi, 0, cos phi)``, ``p = (dtheta, dphi)``:
  additive; ``dE/dtheta = [t]_x [e_y]_x R_y``, ``dE/dphi = [(cos phi, 0, -sin phi)]_x R_y``.

The structured matrices are built entry by entry from ``(theta, t)``, so their zero and equal
entries hold exactly (not only to rounding) at every iterate.

Robust cost and its curvature. ``C = sum_i w_i rho(r_i^2)`` with user weights ``w_i``
(default 1) and ``c`` = ``scale`` (the inlier threshold, normalized units). Its gradient is
``2 J^T Omega r`` with the IRLS weights ``omega_i = w_i rho'(r_i^2)``; its Gauss-Newton
Hessian is ``2 J^T K J`` with the loss's own curvature ``kappa_i = w_i (rho' + 2 s rho'')``
at ``s = r_i^2`` (half of ``d^2 rho(r^2) / dr^2``; Triggs et al. 2000, "Bundle adjustment: a
modern synthesis", sec. 4.3)::

    loss       rho(s)                     rho'(s)  (IRLS weight)        rho' + 2 s rho''
    none       s                          1                             1
    huber      s if q <= 1                1 if q <= 1 else 1 / sqrt(q)  1 if q <= 1 else 0
               else c^2 (2 sqrt(q) - 1)
    cauchy     c^2 log(1 + q)             1 / (1 + q)                   (1 - q) / (1 + q)^2
    truncated  min(s, c^2)    (MSAC)      1 if q < 1 else 0             rho'

with ``q = s / c^2``. Beyond the loss's inflection (``q > 1`` for Cauchy) the curvature is
<= 0 and would make the system indefinite, so ``K = diag(max(kappa, omega / 2))``. Plain IRLS
(``K = Omega``, the ``rho''`` term dropped, as PoseLib does) overstates the curvature of the
inliers whose residual is near ``c`` and converges only linearly, each step about two thirds
of the remaining distance at 0.5 px of noise under a 1 px scale. Measured (the five-point
estimator's polish, 200 general-motion pairs, N = 100, 20 % outliers, Cauchy at 1 px): mean
LM iterations 3.9 -> 3.7 at 0.1 px of noise, 5.4 -> 4.3 at 0.5 px, 8.6 -> 6.1 at 1 px, the
median errors within 1.5 %. From a start far outside ``c`` most points are past the inflection and
the curvature model overshoots: at its first rejected step the LM switches to the IRLS weights
(``K = Omega``) for the rest of the run, at the same damping. The robust losses are not
convex, and the two weightings can end in different local minima from the same start (1 of
24 in the tests, 0.4 % apart in cost).

Levenberg-Marquardt: ``(H + lambda diag(H)) delta = -J^T Omega r`` with ``H = J^T K J``; a
step is kept only if it lowers ``C`` (then ``lambda /= 10`` and the Jacobian is recomputed),
else ``lambda *= 10``. One iteration is one linear solve and one cost evaluation. It stops
(``converged``) when a step is shorter than ``1e-8`` (radians) or lowers ``C`` by less than
``1e-10`` relative, when the gradient or the cost vanishes or no step length descends, else
after ``max_iter`` iterations. Only cost-decreasing steps are taken, so the result is never
worse than the start, and it is the start itself when no step helped.

The losses are not convex: from a start far outside ``scale`` (most inliers beyond it) the
truncated loss sees too few inliers and may stop in a wrong minimum. It is meant for a start
from a robust estimator (a RANSAC / LO winner); the Cauchy loss with ``scale`` near the noise
level has the widest basin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol, TypedDict, Unpack

import numpy as np
from numpy.typing import ArrayLike
from scipy.linalg import lapack

from epihome.errors import DegenerateInputError, InvalidParameterError, TooFewPointsError
from epihome.estimation.base import (
    BoolArray,
    FloatArray,
    as_correspondences,
    normalize_essential,
    signed_sampson_residuals,
)
from epihome.estimation.decompose import (
    any_pose_checked,
    decompose_checked,
    decompose_essential,
    skew,
)
from epihome.estimation.planar import _planar_from_cs
from epihome.estimation.upright import _upright_from_cs, rotation_y

__all__ = [
    "LOSSES",
    "MANIFOLDS",
    "RefineOptions",
    "RefineResult",
    "refine_essential",
    "refine_planar_lm",
    "refine_pose",
    "refine_upright_lm",
    "robust_cost",
    "sampson_residuals",
]

LOSSES = ("cauchy", "huber", "truncated", "none")
MANIFOLDS = ("general", "upright", "planar")

_EY = np.array([0.0, 1.0, 0.0])
_SKEW_EY = skew(_EY)
_STEP_TOL = 1e-8  # radians (2e-6 deg): far below any noise level
_LAMBDA0 = 1e-3
_LAMBDA_MAX = 1e12
_RTOL = 1e-10  # relative cost decrease that counts as converged
# K >= this times the IRLS weight (the module docstring): 0.6 / 0.7 / 0.8 measured as well, 0.5
# fewest iterations over 0.1-1 px of noise
_CURVATURE_FLOOR = 0.5
_dposv = lapack.dposv  # Cholesky solve of the damped normal equations (a 5x5: call cost only)


class _TooFewPoints(InvalidParameterError, TooFewPointsError):
    """Too few correspondences: an :class:`InvalidParameterError` and a TooFewPointsError."""


class _BadPoints(InvalidParameterError, DegenerateInputError):
    """NaN/inf or identical points: an :class:`InvalidParameterError` and a
    DegenerateInputError (so callers of either convention catch it)."""


@dataclass(frozen=True)
class RefineResult:
    """Result of a manifold refinement.

    Attributes:
        E: ``(3, 3)`` ``[t]_x R`` at unit Frobenius norm (exact structure of the manifold).
        R: ``(3, 3)`` rotation, ``X2 = R X1 + t``.
        t: ``(3,)`` unit translation direction.
        cost_before: robust cost ``sum w_i rho(r_i^2)`` at the start pose (for an ``E0``
            start: its decomposition, projected onto the manifold).
        cost_after: the same at the result (``<= cost_before``).
        iterations: LM iterations run (linear solves, accepted or not).
        converged: True when a stopping tolerance was met before ``max_iter``.
    """

    E: FloatArray
    R: FloatArray
    t: FloatArray
    cost_before: float
    cost_after: float
    iterations: int
    converged: bool


# --------------------------------------------------------------------------------------------
# residuals, Jacobian, losses
# --------------------------------------------------------------------------------------------
def _point_rows(x1: FloatArray, x2: FloatArray) -> FloatArray:
    """``(5 N, 9)``: the rows mapping ``vec(E)`` (row-major) to, per point, ``a = x2^T E x1``
    (block 0) and the four gradient entries ``(E x1)_1, (E x1)_2, (E^T x2)_1, (E^T x2)_2``
    (blocks 1-4), quantity-major. Built once per refinement: an iterate then costs one
    ``(5 N, 9) @ (9, K + 1)`` product for its residuals and Jacobian together."""
    n = x1.shape[0]
    L = np.zeros((5, n, 9))
    L[0] = (x2[:, :, None] * x1[:, None, :]).reshape(n, 9)
    L[1, :, 0:3] = x1
    L[2, :, 3:6] = x1
    L[3, :, 0::3] = x2
    L[4, :, 1::3] = x2
    return L.reshape(5 * n, 9)


def _residuals_jacobian(F: FloatArray, L: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Signed Sampson residuals ``(N,)`` and ``J = dr/dp`` ``(N, K)``.

    ``F`` ``(K + 1, 9)``: ``vec(E)`` and the ``K`` tangents ``vec(dE/dp_k)`` (a manifold's
    :meth:`frame`); ``L``: :func:`_point_rows`. With ``q_j`` the gradient entries of ``E``
    and ``dq_j`` their derivatives along ``p_k`` (linear in ``E``, so the same rows applied
    to the tangent), ``g = sum_j q_j^2`` and ``dr = (da - (a / g) sum_j q_j dq_j) / sqrt(g)``:
    the module docstring's ``<dr/dE, dE/dp_k>``, without forming ``dr/dE``.
    """
    n = L.shape[0] // 5
    Q = (L @ F.T).reshape(5, n, F.shape[0])
    p = np.einsum("jnk,jn->nk", Q[1:], Q[1:, :, 0])  # (N, K + 1): g, then sum_j q_j dq_j
    s = 1.0 / np.sqrt(np.maximum(p[:, 0], 1e-300))
    r = Q[0, :, 0] * s
    J = Q[0, :, 1:] - (r * s)[:, None] * p[:, 1:]
    J *= s[:, None]
    return r, J


def _check_loss(loss: str, scale: float | None) -> float:
    if loss not in LOSSES:
        raise InvalidParameterError(f"loss={loss!r} is not one of {LOSSES}")
    if loss == "none":
        return 1.0
    if scale is None:
        raise InvalidParameterError(
            f"loss={loss!r} needs scale (the inlier threshold in normalized units, e.g. "
            "threshold_px / focal_px); pass scale=... or loss='none'"
        )
    c = float(scale)
    if not (math.isfinite(c) and c > 0):
        raise InvalidParameterError(f"scale must be finite and > 0, got {scale}")
    return c


def _rho(s: FloatArray, loss: str, c: float) -> FloatArray:
    c2 = c * c
    if loss == "cauchy":
        return c2 * np.log1p(s / c2)
    if loss == "huber":
        return np.where(s <= c2, s, 2.0 * c * np.sqrt(s) - c2)
    if loss == "truncated":
        return np.minimum(s, c2)
    return s


def _rho_prime(s: FloatArray, loss: str, c: float) -> FloatArray:
    c2 = c * c
    if loss == "cauchy":
        return 1.0 / (1.0 + s / c2)
    if loss == "huber":
        return np.where(s <= c2, 1.0, c / np.sqrt(np.maximum(s, c2)))
    if loss == "truncated":
        return (s < c2).astype(float)
    return np.ones_like(s)


def _rho_curvature(s: FloatArray, loss: str, c: float) -> FloatArray:
    """``rho'(s) + 2 s rho''(s)`` (the module docstring's ``kappa``; ``<= 0`` past the
    inflection)."""
    c2 = c * c
    if loss == "cauchy":
        q1 = 1.0 + s / c2
        return (2.0 - q1) / (q1 * q1)
    if loss == "huber":
        return (s <= c2).astype(float)
    return _rho_prime(s, loss, c)


def _weights(
    s: FloatArray, loss: str, c: float, w: FloatArray | None, newton: bool
) -> tuple[FloatArray, FloatArray]:
    """The IRLS weights ``omega`` and the Hessian weights ``K`` of the module docstring
    (``max(kappa, omega / 2)``, or ``omega`` when not ``newton``), user weights included."""
    if loss == "cauchy" and w is None:  # the polish's case, in fewer array operations
        om = 1.0 / (1.0 + s / (c * c))
        # kappa = (1 - q) / (1 + q)^2 = omega (2 omega - 1)
        return om, om * np.maximum(2.0 * om - 1.0, _CURVATURE_FLOOR) if newton else om
    om = _rho_prime(s, loss, c)
    if w is not None:
        om = om * w
    if not newton:
        return om, om
    kap = _rho_curvature(s, loss, c)
    return om, np.maximum(kap if w is None else kap * w, _CURVATURE_FLOOR * om)


def _cost(r: FloatArray, w: FloatArray | None, loss: str, c: float) -> float:
    rho = _rho(r * r, loss, c)
    return float(np.sum(rho) if w is None else w @ rho)


# --------------------------------------------------------------------------------------------
# manifolds (strategies of the LM core): E(state), dE/dp at 0, retraction, pose
# --------------------------------------------------------------------------------------------
class _Manifold(Protocol):
    name: str
    dof: int
    min_points: int

    def essential(self, state: Any) -> FloatArray: ...

    def tangent(self, state: Any) -> FloatArray: ...

    def frame(self, state: Any) -> FloatArray: ...

    def retract(self, state: Any, delta: FloatArray) -> Any: ...

    def pose(self, state: Any) -> tuple[FloatArray, FloatArray]: ...


Vec3 = tuple[float, float, float]


def _sphere_basis_of(x: float, y: float, z: float) -> tuple[Vec3, Vec3]:
    """Orthonormal basis ``(b1, b2)`` of the tangent plane of the unit sphere at ``(x, y, z)``,
    in plain floats (``np.cross`` costs more than the rest of an iteration)."""
    # cross t with the axis least aligned with it (well-conditioned)
    ax, ay, az = abs(x), abs(y), abs(z)
    if ax <= ay and ax <= az:
        b = (0.0, z, -y)  # t x e_x
    elif ay <= az:
        b = (-z, 0.0, x)  # t x e_y
    else:
        b = (y, -x, 0.0)  # t x e_z
    n = math.sqrt(b[0] * b[0] + b[1] * b[1] + b[2] * b[2])
    b1 = (b[0] / n, b[1] / n, b[2] / n)
    b2 = (y * b1[2] - z * b1[1], z * b1[0] - x * b1[2], x * b1[1] - y * b1[0])  # t x b1
    return b1, b2


def _sphere_basis(t: FloatArray) -> FloatArray:
    """``(2, 3)`` orthonormal basis of the tangent plane of the unit sphere at ``t``."""
    return np.array(_sphere_basis_of(*t.tolist()))


def _so3_exp(w: Vec3) -> FloatArray:
    """Rodrigues ``exp([w]_x)``, in plain floats (a 3x3 is cheaper than NumPy's call cost)."""
    x, y, z = w
    th2 = x * x + y * y + z * z
    if th2 < 1e-16:  # series: the closed form loses precision
        a, b = 1.0, 0.5
    else:
        th = math.sqrt(th2)
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th2
    # I + a K + b K^2 with K = [w]_x, K^2 = w w^T - |w|^2 I
    return np.array(
        [
            [1.0 + b * (x * x - th2), b * x * y - a * z, b * x * z + a * y],
            [b * x * y + a * z, 1.0 + b * (y * y - th2), b * y * z - a * x],
            [b * x * z - a * y, b * y * z + a * x, 1.0 + b * (z * z - th2)],
        ]
    )


def _unit(t: FloatArray) -> FloatArray:
    return t / np.linalg.norm(t)


def _skew_rows(v: Vec3) -> list[list[float]]:
    x, y, z = v
    return [[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]]


class _General:
    """``(R, t)`` in SO(3) x S^2; the state is ``(R, t, B)``: ``t`` and the sphere's tangent
    basis ``B = (b1, b2)`` at it in plain floats (the retraction computes ``B`` once for both
    the next frame and the next step)."""

    name, dof, min_points = "general", 5, 5

    @staticmethod
    def state(R: FloatArray, t: FloatArray) -> tuple[FloatArray, Vec3, tuple[Vec3, Vec3]]:
        x, y, z = t.tolist()
        return R, (x, y, z), _sphere_basis_of(x, y, z)

    def essential(self, state: tuple[FloatArray, Vec3, Any]) -> FloatArray:
        return np.array(_skew_rows(state[1])) @ state[0]

    def frame(self, state: tuple[FloatArray, Vec3, tuple[Vec3, Vec3]]) -> FloatArray:
        """``(6, 9)``: ``E = [t]_x R``, then ``dE/dw_k = [t]_x [e_k]_x R = (e_k t^T - t_k I) R``
        and ``dE/dbeta_j = [b_j]_x R``, as one ``(6, 3, 3) @ R`` product."""
        R, t, (b1, b2) = state
        tx, ty, tz = t
        L = [
            _skew_rows(t),
            [[0.0, ty, tz], [0.0, -tx, 0.0], [0.0, 0.0, -tx]],  # e_x t^T - t_x I
            [[-ty, 0.0, 0.0], [tx, 0.0, tz], [0.0, 0.0, -ty]],
            [[-tz, 0.0, 0.0], [0.0, -tz, 0.0], [tx, ty, 0.0]],
            _skew_rows(b1),
            _skew_rows(b2),
        ]
        return (np.array(L) @ R).reshape(6, 9)

    def tangent(self, state: tuple[FloatArray, Vec3, tuple[Vec3, Vec3]]) -> FloatArray:
        """``(5, 3, 3)``: ``dE/dp`` at 0 (rows 1-5 of :meth:`frame`)."""
        return self.frame(state)[1:].reshape(5, 3, 3)

    def retract(
        self, state: tuple[FloatArray, Vec3, tuple[Vec3, Vec3]], delta: FloatArray
    ) -> tuple[FloatArray, Vec3, tuple[Vec3, Vec3]]:
        R, (tx, ty, tz), (b1, b2) = state
        w0, w1, w2, d1, d2 = delta.tolist()
        x = tx + d1 * b1[0] + d2 * b2[0]
        y = ty + d1 * b1[1] + d2 * b2[1]
        z = tz + d1 * b1[2] + d2 * b2[2]
        n = math.sqrt(x * x + y * y + z * z)
        x, y, z = x / n, y / n, z / n
        return _so3_exp((w0, w1, w2)) @ R, (x, y, z), _sphere_basis_of(x, y, z)

    def pose(self, state: tuple[FloatArray, Vec3, Any]) -> tuple[FloatArray, FloatArray]:
        return state[0].copy(), np.array(state[1])


class _StackedFrame:
    """:meth:`frame` from :meth:`essential` and :meth:`tangent` (the structured manifolds)."""

    def essential(self, state: Any) -> FloatArray:
        raise NotImplementedError

    def tangent(self, state: Any) -> FloatArray:
        raise NotImplementedError

    def frame(self, state: Any) -> FloatArray:
        """``(dof + 1, 9)``: ``vec(E)``, then the ``vec(dE/dp_k)``."""
        return np.concatenate((self.essential(state)[None], self.tangent(state))).reshape(-1, 9)


class _Upright(_StackedFrame):
    """``(theta, t)``: ``R = R_y(theta)``, ``t`` in S^2."""

    name, dof, min_points = "upright", 3, 3

    def essential(self, state: tuple[float, FloatArray]) -> FloatArray:
        th, t = state
        # entry by entry: E22 = 0, E11 = E33, E13 = -E31 hold exactly
        return _upright_from_cs(np.float64(math.cos(th)), np.float64(math.sin(th)), t, False)

    def tangent(self, state: tuple[float, FloatArray]) -> FloatArray:
        th, t = state
        R = rotation_y(th)
        dth = skew(t) @ _SKEW_EY @ R
        return np.concatenate((dth[None], skew(_sphere_basis(t)) @ R))

    def retract(self, state: tuple[float, FloatArray], delta: FloatArray) -> tuple[float, Any]:
        th, t = state
        return th + float(delta[0]), _unit(t + delta[1:] @ _sphere_basis(t))

    def pose(self, state: tuple[float, FloatArray]) -> tuple[FloatArray, FloatArray]:
        return rotation_y(state[0]), state[1].copy()


class _Planar(_StackedFrame):
    """``(theta, phi)``: ``R = R_y(theta)``, ``t = (sin phi, 0, cos phi)``."""

    name, dof, min_points = "planar", 2, 2

    def essential(self, state: tuple[float, float]) -> FloatArray:
        th, ph = state
        c, s = np.float64(math.cos(th)), np.float64(math.sin(th))
        return _planar_from_cs(c, s, np.float64(math.sin(ph)), np.float64(math.cos(ph)), False)

    def tangent(self, state: tuple[float, float]) -> FloatArray:
        th, ph = state
        R = rotation_y(th)
        t = np.array([math.sin(ph), 0.0, math.cos(ph)])
        dt = np.array([math.cos(ph), 0.0, -math.sin(ph)])
        return np.stack((skew(t) @ _SKEW_EY @ R, skew(dt) @ R))

    def retract(self, state: tuple[float, float], delta: FloatArray) -> tuple[float, float]:
        return state[0] + float(delta[0]), state[1] + float(delta[1])

    def pose(self, state: tuple[float, float]) -> tuple[FloatArray, FloatArray]:
        th, ph = state
        return rotation_y(th), np.array([math.sin(ph), 0.0, math.cos(ph)])


_MANIFOLD_TYPES: dict[str, type] = {"general": _General, "upright": _Upright, "planar": _Planar}


# --------------------------------------------------------------------------------------------
# LM core (one for all manifolds)
# --------------------------------------------------------------------------------------------
def _lm(
    man: _Manifold,
    state: Any,
    x1: FloatArray,
    x2: FloatArray,
    w: FloatArray | None,
    loss: str,
    c: float,
    max_iter: int,
    rtol: float = _RTOL,
    atol: float = 0.0,
    curvature: bool = True,
) -> tuple[Any, float, float, int, bool]:
    """``(state, cost_before, cost_after, iterations, converged)``; the cost never increases.

    ``curvature``: start with the loss's curvature weights ``K`` (the module docstring), else
    plain IRLS throughout.

    Converged: an accepted step shorter than ``_STEP_TOL`` or lowering the cost by less than
    ``rtol`` (relative) or ``atol`` (absolute), a zero gradient or cost, or no descending
    step length left. Each
    candidate gets its residuals and Jacobian at once (most steps are accepted, and then the
    next iteration needs both); the damped system is symmetric positive definite and solved
    by Cholesky (a failed factorization counts as a rejected step).
    """
    L = _point_rows(x1, x2)
    r, J = _residuals_jacobian(man.frame(state), L)
    cost0 = cost = _cost(r, w, loss, c)
    lam = _LAMBDA0
    it = 0
    converged = not cost > 0  # exact fit (or a NaN start, on which nothing can be done)
    need_normal = True
    newton = curvature
    H = g = D = np.zeros(0)
    diag = slice(None, None, man.dof + 1)  # the diagonal of a flattened dof x dof matrix
    while not converged and it < max_iter:
        if need_normal:
            om, kap = _weights(r * r, loss, c, w, newton)
            H = J.T @ (J * kap[:, None])
            g = J.T @ (om * r)
            need_normal = False
            if not float(g @ g) > 0.0:  # stationary (e.g. every point beyond the truncation)
                converged = True
                break
            D = np.maximum(H.flat[diag], 1e-12 * max(float(H.flat[diag].max()), 1e-300))
        it += 1
        A = H.copy()
        A.flat[diag] += lam * D
        _, delta, info = _dposv(A, g)  # delta = A^-1 g: the step is -delta
        step = math.sqrt(float(delta @ delta)) if info == 0 else math.inf
        if not math.isfinite(step):
            lam *= 10.0
            converged = lam > _LAMBDA_MAX
            continue
        cand = man.retract(state, -delta)
        rc, Jc = _residuals_jacobian(man.frame(cand), L)
        cc = _cost(rc, w, loss, c)
        if cc < cost:  # False for NaN: never accept a worse or undefined point
            # the step is taken before testing it, so a zero-residual fit ends at full precision
            converged = step < _STEP_TOL or not cc > 0 or cost - cc <= max(rtol * cost, atol)
            state, cost, r, J = cand, cc, rc, Jc
            lam = max(lam * 0.1, 1e-12)
            need_normal = True
        elif newton:  # the curvature model overshot: IRLS from here on, same damping
            newton = False
            need_normal = True
        else:
            lam *= 10.0
            # no descent at this resolution, or at any step length: a minimum
            converged = step < _STEP_TOL or lam > _LAMBDA_MAX
    return state, cost0, cost, it, converged


# --------------------------------------------------------------------------------------------
# public API
# --------------------------------------------------------------------------------------------
def _prepare(
    x1: ArrayLike, x2: ArrayLike, weights: ArrayLike | None, min_points: int, name: str
) -> tuple[FloatArray, FloatArray, FloatArray | None]:
    try:
        h1, h2 = as_correspondences(x1, x2, min_points, name)
    except TooFewPointsError as e:
        raise _TooFewPoints(str(e)) from e
    except DegenerateInputError as e:
        raise _BadPoints(str(e)) from e
    if weights is None:
        return h1, h2, None
    w = np.asarray(weights, dtype=float)
    n = h1.shape[0]
    if w.shape != (n,) or not np.all(np.isfinite(w)) or np.any(w < 0):
        raise InvalidParameterError(
            f"weights must be ({n},) finite and >= 0, got shape {w.shape}; pass one "
            "non-negative weight per correspondence"
        )
    if np.count_nonzero(w) < min_points:
        raise _TooFewPoints(
            f"{name} needs at least {min_points} points with weight > 0, got {np.count_nonzero(w)}"
        )
    return h1, h2, w


def _as_rotation(R0: ArrayLike) -> FloatArray:
    R = np.asarray(R0, dtype=float)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise InvalidParameterError(f"R0 must be a finite (3, 3) rotation, got shape {R.shape}")
    U, s, Vt = np.linalg.svd(R)
    if np.max(np.abs(s - 1.0)) > 1e-6 or np.linalg.det(R) < 0:
        raise InvalidParameterError(
            f"R0 is not a rotation (singular values {s.tolist()}, det {np.linalg.det(R):.3g}); "
            "pass an orthonormal matrix with det +1"
        )
    return U @ Vt  # exactly orthonormal to rounding


def _initial_state(man_name: str, R: FloatArray, t: FloatArray) -> Any:
    if man_name == "general":
        return _General.state(R, t)
    # nearest R_y(theta): maximizes tr(R_y^T R) = cos (R11 + R33) + sin (R13 - R31) + R22
    th = math.atan2(R[0, 2] - R[2, 0], R[0, 0] + R[2, 2])
    if man_name == "upright":
        return th, t
    if math.hypot(t[0], t[2]) < 1e-9:
        raise InvalidParameterError(
            f"t0 = {t.tolist()} is vertical: it has no direction in the x-z plane of planar "
            "motion; use manifold='upright' or 'general'"
        )
    return th, math.atan2(t[0], t[2])


def refine_pose(
    R0: ArrayLike,
    t0: ArrayLike,
    x1: ArrayLike,
    x2: ArrayLike,
    *,
    manifold: str = "general",
    weights: ArrayLike | None = None,
    loss: str = "cauchy",
    scale: float | None = None,
    max_iter: int = 20,
    rtol: float = _RTOL,
) -> RefineResult:
    """Refine a relative pose ``(R0, t0)`` by LM on its manifold (see the module docstring).

    Args:
        R0: ``(3, 3)`` start rotation (``X2 = R X1 + t``).
        t0: ``(3,)`` start translation (any non-zero length; only its direction is used).
        x1, x2: ``(N, 2)`` or ``(N, 3)`` normalized matched points, ``x2^T E x1 = 0``.
        manifold: ``"general"`` (5 dof), ``"upright"`` (rotation about y, 3 dof) or
            ``"planar"`` (upright with ``t_y = 0``, 2 dof). For the structured ones the start
            is first projected (nearest ``R_y``; ``t`` onto the x-z plane).
        weights: optional ``(N,)`` non-negative per-correspondence weights.
        loss: ``"cauchy"``, ``"huber"``, ``"truncated"`` (MSAC) or ``"none"``.
        scale: loss scale in normalized units (the inlier threshold); required unless
            ``loss="none"``.
        max_iter: maximum LM iterations (0 returns the start).
        rtol: converged when an accepted step lowers the cost by less than this fraction
            (default 1e-10; a RANSAC polish needs far less: 1e-6 measured as accurate).

    Raises:
        InvalidParameterError: bad arguments; fewer than ``dof`` correspondences (with weight
            > 0) or NaN/inf/identical points (these are also TooFewPointsError /
            DegenerateInputError).
    """
    if manifold not in _MANIFOLD_TYPES:
        raise InvalidParameterError(f"manifold={manifold!r} is not one of {MANIFOLDS}")
    if int(max_iter) != max_iter or max_iter < 0:
        raise InvalidParameterError(f"max_iter must be an integer >= 0, got {max_iter}")
    if not (math.isfinite(rtol) and 0.0 <= rtol < 1.0):
        raise InvalidParameterError(f"rtol must be in [0, 1), got {rtol!r}")
    c = _check_loss(loss, scale)
    man: _Manifold = _MANIFOLD_TYPES[manifold]()
    h1, h2, w = _prepare(x1, x2, weights, man.min_points, f"{manifold} refinement")
    R = _as_rotation(R0)
    t = np.asarray(t0, dtype=float).reshape(-1)
    nt = float(np.linalg.norm(t)) if t.shape == (3,) else 0.0
    if not (math.isfinite(nt) and nt > 0):
        raise InvalidParameterError(
            f"t0 must be a finite non-zero (3,) vector, got {np.asarray(t0).tolist()}; a pure "
            "rotation has no essential matrix"
        )
    return _refine(man, R, t / nt, h1, h2, w, loss, c, int(max_iter), rtol)


def _refine(
    man: _Manifold,
    R: FloatArray,
    t: FloatArray,
    h1: FloatArray,
    h2: FloatArray,
    w: FloatArray | None,
    loss: str,
    c: float,
    max_iter: int,
    rtol: float,
    atol: float = 0.0,
) -> RefineResult:
    """LM from a checked start (rotation ``R``, unit ``t``) on checked points."""
    state = _initial_state(man.name, R, t)
    state, cost0, cost, it, conv = _lm(man, state, h1, h2, w, loss, c, max_iter, rtol, atol)
    Rr, tr = man.pose(state)
    return RefineResult(
        E=normalize_essential(man.essential(state)),
        R=Rr,
        t=tr,
        cost_before=cost0,
        cost_after=cost,
        iterations=it,
        converged=conv,
    )


def refine_checked(
    E0: FloatArray,
    h1: FloatArray,
    h2: FloatArray,
    manifold: str,
    scale: float,
    *,
    loss: str = "cauchy",
    cheirality: BoolArray | None = None,
    max_iter: int = 20,
    rtol: float = _RTOL,
    atol: float = 0.0,
) -> RefineResult:
    """:func:`refine_essential` (and its upright / planar variants) without argument checks,
    for callers that have checked them already (the robust estimators' polish).

    ``atol``: also converged when an accepted step lowers the cost by less than this
    (absolute, cost units): a tolerance on the step's size against the estimate's own
    uncertainty (see :func:`~epihome.estimation.local_opt.polish`).

    ``h1``, ``h2``: ``(N, 3)`` finite homogeneous points; ``scale`` > 0; ``E0`` finite
    ``(3, 3)``. The start pose of the structured manifolds is decomposed by cheirality on the
    points ``cheirality`` selects (the inliers; default all): only the right candidate is
    near upright. On the general manifold the four candidates of ``E0`` give the same ``E``
    at every iterate, so any one starts it and the result's ``R``, ``t`` are that candidate's
    continuation: decide the pose by cheirality on the result (``decompose_checked``).
    Raises :class:`DegenerateInputError` when ``E0`` has rank < 2 or (structured manifolds)
    no selected point is in front of both cameras.
    """
    if manifold == "general":
        R0, t0 = any_pose_checked(E0)
    else:
        sel = (h1, h2) if cheirality is None else (h1[cheirality], h2[cheirality])
        R0, t0, _ = decompose_checked(E0, *sel)
    man: _Manifold = _MANIFOLD_TYPES[manifold]()
    return _refine(man, R0, t0, h1, h2, None, loss, float(scale), max_iter, rtol, atol)


class RefineOptions(TypedDict, total=False):
    """The keywords of :func:`refine_essential`, :func:`refine_upright_lm` and
    :func:`refine_planar_lm`: those of :func:`refine_pose` but ``manifold`` (documented and
    defaulted there, so the four agree)."""

    weights: ArrayLike | None
    loss: str
    scale: float | None
    max_iter: int
    rtol: float


def _refine_from_e(
    E0: ArrayLike, x1: ArrayLike, x2: ArrayLike, manifold: str, options: RefineOptions
) -> RefineResult:
    man = _MANIFOLD_TYPES[manifold]()
    _prepare(x1, x2, None, man.min_points, f"{manifold} refinement")  # errors before decompose
    R0, t0, _ = decompose_essential(E0, x1, x2)  # cheirality on all points: a majority vote
    return refine_pose(R0, t0, x1, x2, manifold=manifold, **options)


def refine_essential(
    E0: ArrayLike, x1: ArrayLike, x2: ArrayLike, **options: Unpack[RefineOptions]
) -> RefineResult:
    """Refine a general essential matrix ``E0`` over ``SO(3) x S^2`` (5 dof, ``N >= 5``).

    The start pose is ``decompose_essential(E0, x1, x2)`` (cheirality on all points); see
    :func:`refine_pose` for the arguments. The returned ``E`` is ``[t]_x R`` at unit norm
    (``+-E0`` normalized when ``E0`` is essential and no step lowered the cost).

    Raises:
        InvalidParameterError: see :func:`refine_pose`.
        DegenerateInputError: ``E0`` of rank < 2 or with no point in front of both cameras.
    """
    return _refine_from_e(E0, x1, x2, "general", options)


def refine_upright_lm(
    E0: ArrayLike, x1: ArrayLike, x2: ArrayLike, **options: Unpack[RefineOptions]
) -> RefineResult:
    """Refine on the upright manifold (``R_y(theta)``, any ``t``; 3 dof, ``N >= 3``).

    (:func:`epihome.estimation.upright.refine_upright` is the structured linear fit.) The
    start is the pose of ``E0`` (need not be upright) projected to the nearest ``R_y``.
    """
    return _refine_from_e(E0, x1, x2, "upright", options)


def refine_planar_lm(
    E0: ArrayLike, x1: ArrayLike, x2: ArrayLike, **options: Unpack[RefineOptions]
) -> RefineResult:
    """Refine on the planar manifold (``R_y(theta)``, ``t = (sin phi, 0, cos phi)``; 2 dof).

    (:func:`epihome.estimation.planar.refine_planar` is the structured linear fit.) The start
    is the pose of ``E0`` projected to the nearest ``R_y`` and ``t`` to the x-z plane.
    """
    return _refine_from_e(E0, x1, x2, "planar", options)


def sampson_residuals(E: ArrayLike, x1: ArrayLike, x2: ArrayLike) -> FloatArray:
    """Signed Sampson residuals ``x2^T E x1 / |grad|`` ``(N,)`` (their squares: Sampson errors)."""
    Ea = np.asarray(E, dtype=float)
    if Ea.shape != (3, 3):
        raise InvalidParameterError(f"E must be (3, 3), got {Ea.shape}")
    h1, h2 = _prepare(x1, x2, None, 1, "sampson_residuals")[:2]
    return signed_sampson_residuals(Ea, h1, h2)


def robust_cost(
    E: ArrayLike,
    x1: ArrayLike,
    x2: ArrayLike,
    *,
    weights: ArrayLike | None = None,
    loss: str = "cauchy",
    scale: float | None = None,
) -> float:
    """The cost ``sum w_i rho(r_i^2)`` the refinement minimizes, for any ``(3, 3)`` ``E``."""
    c = _check_loss(loss, scale)
    Ea = np.asarray(E, dtype=float)
    if Ea.shape != (3, 3):
        raise InvalidParameterError(f"E must be (3, 3), got {Ea.shape}")
    h1, h2, w = _prepare(x1, x2, weights, 1, "robust_cost")
    return _cost(signed_sampson_residuals(Ea, h1, h2), w, loss, c)
