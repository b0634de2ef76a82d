r"""The planar state of a general relative pose, and its uncertainty from the inliers.

A general essential matrix ``E = [t]_x R`` between the current view (``x1``) and the target
view (``x2``; ``X_t = R X_c + t``, so ``t`` is the current camera's centre in the target
frame, scale unknown) is read as the method's planar state (docs/method.md section 2; camera
x right, y down, z forward, the plane of motion is x-z)::

    psi = atan2(-t_x, t_z)                  bearing of the robot seen from the target
    phi = atan2(-R[0, 2], R[2, 2])          heading (yaw of the current camera)

The rest of the pose (the translation's elevation, pitch and roll) is a nuisance: road grade,
suspension, a tilted mount. Its uncertainty is first order (Gauss-Newton) on the signed
Sampson residuals ``r_i`` of the inliers, in five local coordinates ``delta = (w, b)`` of the
pose, ``R = R_0 exp([w]_x)`` and ``t = t_0 + B b`` (``B`` a basis of the tangent plane of the
unit sphere at ``t_0``)::

    Sigma_delta = s^2 (J^T J)^-1,   s^2 = sum r_i^2 / (n - 5),   J = d r / d delta
    Sigma_(psi, phi) = G Sigma_delta G^T,   G = d (psi, phi) / d delta

(both Jacobians by central differences, one residual evaluation per coordinate and side).
``s`` is measured, so a consensus of matches that fit loosely is less certain than one that
fits to the noise of the tracker; a set with no baseline (``t`` unobservable) gives a large
``sigma_psi``. The covariance does not see a wrong consensus (a set of wrong matches that
agree): that is what the support and the temporal checks are for.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from epihome.estimation.base import as_correspondences, signed_sampson_residuals
from epihome.estimation.decompose import skew

FloatArray = NDArray[np.float64]

#: Central-difference step of the local coordinates (rad, and unit-sphere tangent).
_STEP = 1e-6


@dataclass(frozen=True)
class PlanarReading:
    """The planar state of a pose and its first-order uncertainty (rad).

    ``sigma_psi``, ``sigma_phi``: 1-sigma; ``cov``: the 2 x 2 covariance of ``(psi, phi)``;
    ``noise``: ``s``, the residuals' RMS (normalized image units); ``n``: inliers used;
    ``elevation`` (rad): angle of the translation out of the plane of motion; ``tilt`` (rad):
    the rotation's angle not about the plane normal (both 0 for planar motion);
    ``tilt_chi2``: the tilt's squared Mahalanobis distance from 0 (chi-square with 2 degrees
    of freedom for a level pose; NaN without a covariance).
    """

    psi: float
    phi: float
    sigma_psi: float
    sigma_phi: float
    cov: FloatArray
    noise: float
    n: int
    elevation: float
    tilt: float
    tilt_chi2: float = math.nan


def planar_angles(R: ArrayLike, t: ArrayLike) -> tuple[float, float]:
    """``(psi, phi)`` (rad) of the pose ``X_t = R X_c + t`` (module docstring)."""
    Ra, ta = np.asarray(R, dtype=float), np.asarray(t, dtype=float)
    return math.atan2(-ta[0], ta[2]), math.atan2(-Ra[0, 2], Ra[2, 2])


def _rotvec_exp(w: FloatArray) -> FloatArray:
    """Rodrigues: ``exp([w]_x)`` for one rotation vector (rad)."""
    a = float(np.linalg.norm(w))
    K = skew(w)
    if a < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + math.sin(a) / a * K + (1.0 - math.cos(a)) / a**2 * (K @ K)


def _tangent_basis(t: FloatArray) -> FloatArray:
    """``(3, 2)`` orthonormal basis of the plane orthogonal to the unit vector ``t``."""
    a = np.eye(3)[int(np.argmin(np.abs(t)))]
    b1 = np.cross(t, a)
    b1 /= np.linalg.norm(b1)
    return np.stack([b1, np.cross(t, b1)], axis=1)


def planar_reading(R: ArrayLike, t: ArrayLike, x1: ArrayLike, x2: ArrayLike) -> PlanarReading:
    """``(psi, phi)`` of the pose ``(R, t)`` and their covariance from the inliers ``x1``
    (current) and ``x2`` (target), ``(N, 2)`` or ``(N, 3)`` normalized points, ``N >= 6``
    (module docstring). Fewer points, or points that do not constrain the pose, give infinite
    sigmas (never an exception: the caller refuses the reading)."""
    R0 = np.asarray(R, dtype=float)
    t0 = np.asarray(t, dtype=float)
    t0 = t0 / np.linalg.norm(t0)
    h1, h2 = as_correspondences(x1, x2, min_points=0)
    psi, phi = planar_angles(R0, t0)
    elevation = math.atan2(-t0[1], math.hypot(t0[0], t0[2]))
    tilt = math.acos(min(1.0, abs(float(R0[1, 1]))))
    n = len(h1)
    inf = PlanarReading(psi, phi, math.inf, math.inf, np.full((2, 2), math.inf), math.nan, n,
                        elevation, tilt)  # fmt: skip
    if n < 6:
        return inf
    B = _tangent_basis(t0)

    def pose(d: FloatArray) -> tuple[FloatArray, FloatArray]:
        t = t0 + B @ d[3:]
        return R0 @ _rotvec_exp(d[:3]), t / np.linalg.norm(t)

    def residuals(d: FloatArray) -> FloatArray:
        Rd, td = pose(d)
        return signed_sampson_residuals(skew(td) @ Rd, h1, h2)

    steps = _STEP * np.eye(5)
    J = np.empty((n, 5))
    G = np.empty((4, 5))  # d (psi, phi, n_x, n_z) / d delta
    for k in range(5):  # 5 coordinates, each residual evaluation vectorized over the points
        J[:, k] = (residuals(steps[k]) - residuals(-steps[k])) / (2 * _STEP)
        (Rp, tp), (Rm, tm) = pose(steps[k]), pose(-steps[k])
        (pp, fp), (pm, fm) = planar_angles(Rp, tp), planar_angles(Rm, tm)
        G[:2, k] = (math.remainder(pp - pm, math.tau), math.remainder(fp - fm, math.tau))
        G[2:, k] = (Rp[1, 0] - Rm[1, 0], Rp[1, 2] - Rm[1, 2])
    G /= 2 * _STEP
    r = residuals(np.zeros(5))
    s2 = float(r @ r) / (n - 5)
    JtJ = J.T @ J
    if not np.all(np.isfinite(JtJ)) or np.linalg.cond(JtJ) > 1e14:
        return PlanarReading(psi, phi, math.inf, math.inf, np.full((2, 2), math.inf),
                             math.sqrt(s2), n, elevation, tilt)  # fmt: skip
    cov4 = G @ (s2 * np.linalg.inv(JtJ)) @ G.T
    cov = cov4[:2, :2]
    # the tilt's significance: the plane normal's off-axis components (n_x, n_z) ~ the tilt
    # vector (rad), against their covariance (Mahalanobis; chi-square with 2 dof)
    n_xz = np.array([R0[1, 0], R0[1, 2]])
    try:
        tilt_chi2 = float(n_xz @ np.linalg.solve(cov4[2:, 2:], n_xz))
    except np.linalg.LinAlgError:
        tilt_chi2 = math.nan
    return PlanarReading(
        psi, phi, math.sqrt(max(cov[0, 0], 0.0)), math.sqrt(max(cov[1, 1], 0.0)), cov,
        math.sqrt(s2), n, elevation, tilt, tilt_chi2,
    )  # fmt: skip


def level_rotation(R: ArrayLike) -> FloatArray:
    """The rotation ``L`` that levels the current camera of the pose ``X_t = R X_c + t``: the
    smallest rotation taking the target's plane normal seen from the current camera,
    ``n_c = R^T e_y``, to ``e_y``. Rays ``L x_c`` are those of a current camera whose y axis is
    the target's, and ``R L^T`` is a pure rotation about y (the planar motion's yaw)."""
    Ra = np.asarray(R, dtype=float)
    n_c = Ra[1]  # = R^T e_y
    axis = np.cross(n_c, np.array([0.0, 1.0, 0.0]))
    s, c = float(np.linalg.norm(axis)), float(n_c[1])
    if s < 1e-15:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    return _rotvec_exp(axis / s * math.atan2(s, c))


def level_points(x: ArrayLike, L: ArrayLike) -> FloatArray:
    """Normalized points ``(N, 2)`` or ``(N, 3)`` rotated by ``L`` and rescaled to ``z = 1``
    (``(N, 3)``; NaN where the rotated ray points behind the camera)."""
    a = np.asarray(x, dtype=float)
    h = np.column_stack([a[:, :2], np.ones(len(a))]) if a.shape[1] == 2 else a
    r = h @ np.asarray(L, dtype=float).T
    with np.errstate(divide="ignore", invalid="ignore"):
        out = r / r[:, 2:3]
    out[r[:, 2] <= 0] = np.nan
    return out


__all__ = ["PlanarReading", "level_points", "level_rotation", "planar_angles", "planar_reading"]
