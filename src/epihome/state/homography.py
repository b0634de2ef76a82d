r"""Reading the robot state from the homography of a scene plane (the homography baseline).

The homography-based homing controllers (Fang et al. 2005, Lopez-Nicolas et al. 2010) servo on
a plane of the scene seen in both the target and the current image, not on an essential
matrix. With the target camera as the world frame (docs/method.md section 1), a current
camera at ``C = (x, 0, z)`` with orientation ``R_wc(phi)``, and a plane ``n^T P = d`` in the
target frame (``n`` a unit normal, ``d > 0`` the target camera's distance to it, metres), a
plane point seen as ``x_t`` in the target and ``x_c`` in the current image satisfies
``x_c ~ H x_t`` with::

    X_c = R_wc^T (P - C)   =>   H = R + t n^T / d,   R = R_wc(phi)^T,   t = -R_wc(phi)^T C

(:func:`planar_homography`). Conversely each of the decomposition's candidates ``(R, t / d,
n)`` (``cv2.decomposeHomographyMat``, Malis and Vargas) gives the pose::

    phi = atan2(R[0, 2], R[0, 0])        (R_wc = R^T)
    C / d = -R^T (t / d)                 (x, z) = d (C_x / d, C_z / d)

and with it the polar state (:func:`~epihome.robot.kinematics.cartesian_to_polar`). Unlike
``E_ct``, a homography does not lose the motion as the baseline shrinks: at the goal ``H = R =
I``, and the position ``C / d`` goes smoothly to zero (the plane's normal is what becomes
unobservable, not the pose). Near the goal the decomposition may call ``H`` a pure rotation
(``t = 0``, no normal) or fail (two singular values equal to rounding: NaN); then the
reference normal ``n`` gives the motion: ``R`` is the rotation that agrees with ``H`` on the
plane orthogonal to ``n`` (Kabsch), and ``t / d = (H - R) n``.

Choosing the candidate. At most four candidates come back, two pairs of opposite signs. The
plane must lie in front of both cameras on the matches: ``z_t = d / (n^T x_t) > 0`` and
``z_c = z_t (H x_t)_z > 0`` on at least 90 % of them (``MIN_VISIBLE_FRACTION``), which keeps
two. Both can be planar motions (a rotation about ``y`` with the plane's normal horizontal),
so the remaining pair is split by the normal: the candidate whose ``n`` is closest to a
reference (the plane's known normal at the start, e.g. ``(0, 0, 1)`` for a wall facing the
target camera; the last chosen normal afterwards) is kept. The true normal is fixed in the
target frame, the spurious one moves with the robot.

Scale. ``t / d`` holds the distance in units of ``d``: the controller needs ``d`` (metres) for
a metric ``rho``, measured once at the goal (or given by the experiment, as the published
experiments give the true scale to their observer). With ``d = 1`` the state's ``rho`` is
``rho / d``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from epihome.errors import InvalidParameterError, StateEstimationError
from epihome.perception.camera import camera_rotation
from epihome.robot.kinematics import cartesian_to_polar

FloatArray = NDArray[np.float64]

#: Fraction of the matches a candidate must put in front of both cameras.
MIN_VISIBLE_FRACTION = 0.9
#: The default reference normal: a plane facing the target camera (target frame).
FACING_TARGET = (0.0, 0.0, 1.0)


@dataclass(frozen=True)
class HomographyState:
    """The state read from a homography.

    Attributes:
        rho: distance to the goal (m when ``d`` is in metres; else in units of ``d``).
        alpha, phi, psi: the polar angles (rad; alpha wrapped per ``alpha*``).
        normal: the chosen candidate's plane normal in the target frame, unit (3,).
        position: ``(x, z)`` of the robot (m, or units of ``d``).
        n_candidates: how many candidates were visible (at most 4; usually 2).
    """

    rho: float
    alpha: float
    phi: float
    psi: float
    normal: FloatArray
    position: FloatArray
    n_candidates: int


def unit_vector(v: ArrayLike, name: str) -> FloatArray:
    """``v / |v|`` for a finite non-zero 3-vector; raises naming ``name`` otherwise."""
    n = np.asarray(v, dtype=float).reshape(-1)
    norm = float(np.linalg.norm(n)) if n.shape == (3,) else 0.0
    if not (math.isfinite(norm) and norm > 0.0):
        raise InvalidParameterError(f"{name} must be a non-zero finite 3-vector, got {v!r}")
    return n / norm


def planar_homography(pose: ArrayLike, normal: ArrayLike, d_m: float) -> FloatArray:
    """``H = R + t n^T / d`` mapping target points to a camera at ``pose = (x m, z m, phi
    rad)``, for the plane ``n^T P = d`` of the target frame (module docstring)."""
    x, z, phi = (float(v) for v in np.asarray(pose, dtype=float).reshape(3))
    if not (math.isfinite(d_m) and d_m > 0.0):
        raise InvalidParameterError(f"d_m must be a positive distance (m), got {d_m!r}")
    R = camera_rotation(phi).T
    t = -R @ np.array([x, 0.0, z])
    return R + np.outer(t, unit_vector(normal, "normal")) / d_m


def homography_candidates(
    H: ArrayLike, x_t: ArrayLike
) -> list[tuple[FloatArray, FloatArray, FloatArray]]:
    """The decomposition's ``(R, t / d, n)`` that put the plane in front of both cameras on at
    least 90 % of the target points ``x_t`` ((N, 3) normalized, the homography's inliers)."""
    Hm = np.asarray(H, dtype=float)
    if Hm.shape != (3, 3) or not np.all(np.isfinite(Hm)):
        raise InvalidParameterError(f"H must be a finite 3 x 3 matrix, got shape {Hm.shape}")
    p = np.asarray(x_t, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or not len(p):
        raise InvalidParameterError(f"x_t must have shape (N, 3), N >= 1, got {p.shape}")
    _, Rs, ts, ns = cv2.decomposeHomographyMat(Hm, np.eye(3))
    out = []
    for R, t, n in zip(Rs, ts, ns, strict=True):
        t, n = t.reshape(3), n.reshape(3)
        if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t)) and np.all(np.isfinite(n))):
            continue  # two equal singular values: a square root of a rounding error below 0
        with np.errstate(divide="ignore", invalid="ignore"):
            z_t = 1.0 / (p @ n)  # plane-induced depths, units of d
            z_c = z_t * (p @ (R + np.outer(t, n))[2])
        if np.count_nonzero((z_t > 0) & (z_c > 0)) >= MIN_VISIBLE_FRACTION * len(p):
            out.append((R, t, n))
    return out


def _motion_given_normal(H: FloatArray, n: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``(R, t / d)`` of ``H = R + t n^T / d`` for a known unit normal ``n``: ``H`` and ``R``
    agree on the plane orthogonal to ``n``, so ``R`` is the rotation closest to ``H (I - n
    n^T)`` there (Kabsch), and ``t / d = (H - R) n``."""
    Hs = H / np.linalg.svd(H, compute_uv=False)[1]
    U, _, Vt = np.linalg.svd(Hs @ (np.eye(3) - np.outer(n, n)))
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    return R, (Hs - R) @ n


def state_from_homography(
    H: ArrayLike,
    x_t: ArrayLike,
    d_m: float = 1.0,
    normal_ref: ArrayLike = FACING_TARGET,
    alpha_star: float = 0.0,
) -> HomographyState:
    """The polar state from a homography ``x_c ~ H x_t`` (target to current, normalized
    points), its inlier target points ``x_t`` (N, 3), the plane distance ``d_m`` and the
    reference normal (module docstring). Raises :class:`~epihome.errors.StateEstimationError`
    when no candidate puts the plane in front of both cameras."""
    if not (math.isfinite(d_m) and d_m > 0.0):
        raise InvalidParameterError(f"d_m must be a positive distance (m), got {d_m!r}")
    ref = unit_vector(normal_ref, "normal_ref")
    cands = homography_candidates(H, x_t)
    if cands:
        R, t, n = max(cands, key=lambda c: float(c[2] @ ref))
    if not cands or not np.linalg.norm(n) > 0.5:  # H ~ a rotation: the known normal's motion
        R, t = _motion_given_normal(np.asarray(H, dtype=float), ref)
        n = ref
        p = np.asarray(x_t, dtype=float)
        if np.count_nonzero(p @ (R + np.outer(t, n))[2] * (p @ n) > 0) < (
            MIN_VISIBLE_FRACTION * len(p)
        ):
            raise StateEstimationError(
                "no motion of the homography puts the plane in front of both cameras on "
                f"{MIN_VISIBLE_FRACTION:.0%} of its {len(p)} inliers (wrong matches?)"
            )
    n = n / np.linalg.norm(n)
    C = -R.T @ t * d_m
    phi = math.atan2(R[0, 2], R[0, 0])
    rho, alpha, phi_w = cartesian_to_polar([C[0], C[2], phi], alpha_star)
    psi = math.atan2(-C[0], C[2])
    return HomographyState(float(rho), float(alpha), float(phi_w), psi, n,
                           np.array([C[0], C[2]]), len(cands))  # fmt: skip


__all__ = [
    "FACING_TARGET",
    "MIN_VISIBLE_FRACTION",
    "HomographyState",
    "homography_candidates",
    "planar_homography",
    "state_from_homography",
    "unit_vector",
]
