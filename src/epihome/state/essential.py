r"""Analytic essential matrices of the method (docs/method.md section 6) and epipolar geometry
helpers.

Convention: ``p2^T E p1 = 0`` for normalized homogeneous image points ``p = K^-1 (u, v, 1)``.
For two cameras with centres ``C1, C2`` and orientations ``R1, R2`` (camera axes in world
coordinates), camera coordinates satisfy ``X2 = R_12 X1 + t_12`` with::

    R_12 = R2^T R1,     t_12 = R2^T (C1 - C2),     E = [t_12]_x R_12

Views: ``c`` current (centre ``(x, 0, z)``, heading ``phi``), ``t`` target (origin, heading 0),
``v`` virtual target (centre ``(0, Y, 0)``, heading 0). With ``x = -rho sin psi``,
``z = rho cos psi``, ``alpha = phi - psi`` and ``R_wc(phi)`` of :mod:`epihome.perception.camera`,
``E_cv = [C_c - C_v]_x R_wc(phi)`` is, entry by entry::

    E_cv = [[ -Y sin phi,      -rho cos psi,  -Y cos phi    ],
            [  rho cos alpha,   0,            -rho sin alpha ],
            [  Y cos phi,      -rho sin psi,  -Y sin phi    ]]

``E_ct`` is ``E_cv`` with ``Y = 0`` and ``E_tv`` is ``E_cv`` with ``rho = 0, phi = 0``.

The module also holds the generic tools the state readers need: the SVD decomposition of an
essential matrix into its four ``(R, t)`` candidates, two-view depths by linear triangulation and
the cheirality vote that picks the candidate with the points in front of both cameras.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from epihome.errors import DegenerateInputError, InvalidParameterError, StateEstimationError
from epihome.estimation.base import as_homogeneous
from epihome.estimation.decompose import cheirality_votes, skew
from epihome.perception.camera import camera_rotation

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

# Two rays closer than this in sin^2 of their angle do not vote in a cheirality test.


def _finite_array(value: ArrayLike, name: str) -> FloatArray:
    a = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(a)):
        raise InvalidParameterError(f"{name} must be finite, got {value!r}")
    return a


def essential_from_poses(R_12: ArrayLike, t_12: ArrayLike) -> FloatArray:
    """``E = [t_12]_x R_12`` for ``X2 = R_12 X1 + t_12`` (so ``p2^T E p1 = 0``)."""
    R = np.asarray(R_12, dtype=float)
    if R.shape[-2:] != (3, 3):
        raise InvalidParameterError(f"R_12 must have shape (..., 3, 3), got shape {R.shape}")
    return skew(t_12) @ R


def relative_pose(
    position_1: ArrayLike, phi_1: ArrayLike, position_2: ArrayLike, phi_2: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """``(R_12, t_12)`` with ``X2 = R_12 X1 + t_12`` for cameras at ``position_i`` (m) with
    heading ``phi_i`` (rad): ``R_12 = R_wc(phi_2)^T R_wc(phi_1)``, ``t_12 = R_wc(phi_2)^T (C1 -
    C2)``. Broadcasts over leading axes."""
    R1 = camera_rotation(phi_1)
    R2t = np.swapaxes(camera_rotation(phi_2), -1, -2)
    C1 = np.asarray(position_1, dtype=float)
    C2 = np.asarray(position_2, dtype=float)
    R_12 = R2t @ R1
    t_12 = np.einsum("...ij,...j->...i", R2t, C1 - C2)
    return R_12, t_12


def essential_between(
    position_1: ArrayLike, phi_1: ArrayLike, position_2: ArrayLike, phi_2: ArrayLike
) -> FloatArray:
    """``E`` with ``p2^T E p1 = 0`` between camera 1 and camera 2 (see :func:`relative_pose`)."""
    return essential_from_poses(*relative_pose(position_1, phi_1, position_2, phi_2))


def essential_cv(rho: ArrayLike, alpha: ArrayLike, phi: ArrayLike, Y: ArrayLike) -> FloatArray:
    """Current -> virtual-target essential matrix ``E_cv`` (``p_v^T E_cv p_c = 0``), (..., 3, 3).

    ``psi = phi - alpha``::

        [[ -Y sin phi,      -rho cos psi,  -Y cos phi    ],
         [  rho cos alpha,   0,            -rho sin alpha ],
         [  Y cos phi,      -rho sin psi,  -Y sin phi    ]]

    ``rho`` (m, >= 0) is the distance of the robot to the target, ``Y`` (m) the height of the
    virtual camera; both set the scale, so ``E_cv(k rho, alpha, phi, k Y) = k E_cv(rho, alpha,
    phi, Y)``. Arguments broadcast.
    """
    rho = _finite_array(rho, "rho")
    if np.any(rho < 0):
        raise InvalidParameterError(f"rho must be >= 0 (m), got {rho!r}")
    alpha = _finite_array(alpha, "alpha")
    phi = _finite_array(phi, "phi")
    Y = _finite_array(Y, "Y")
    rho, alpha, phi, Y = np.broadcast_arrays(rho, alpha, phi, Y)
    psi = phi - alpha
    sp, cp = np.sin(phi), np.cos(phi)
    zero = np.zeros_like(rho)
    return np.stack(
        [
            np.stack([-Y * sp, -rho * np.cos(psi), -Y * cp], axis=-1),
            np.stack([rho * np.cos(alpha), zero, -rho * np.sin(alpha)], axis=-1),
            np.stack([Y * cp, -rho * np.sin(psi), -Y * sp], axis=-1),
        ],
        axis=-2,
    )


def essential_ct(rho: ArrayLike, alpha: ArrayLike, phi: ArrayLike) -> FloatArray:
    """Current -> target essential matrix ``E_ct`` (``p_t^T E_ct p_c = 0``) = ``E_cv`` at ``Y = 0``.

    Only ``E12 = -rho cos psi``, ``E21 = rho cos alpha``, ``E23 = -rho sin alpha``,
    ``E32 = -rho sin psi`` are non-zero (planar motion), ``psi = phi - alpha``.
    """
    return essential_cv(rho, alpha, phi, np.zeros_like(np.asarray(rho, dtype=float)))


def essential_tv(Y: ArrayLike = 1.0) -> FloatArray:
    """Target -> virtual-target essential matrix ``E_tv = [[0, 0, -Y], [0, 0, 0], [Y, 0, 0]]``.

    (``p_v^T E_tv p_t = 0``; a pure vertical translation ``C_t - C_v = (0, -Y, 0)``; ``Y != 0``.)
    """
    Y = _finite_array(Y, "Y")
    if np.any(Y == 0):
        raise InvalidParameterError("Y must be non-zero (m): E_tv(0) is the zero matrix")
    zero = np.zeros_like(Y)
    return np.stack(
        [
            np.stack([zero, zero, -Y], axis=-1),
            np.stack([zero, zero, zero], axis=-1),
            np.stack([Y, zero, zero], axis=-1),
        ],
        axis=-2,
    )


def _as_matrices(E: ArrayLike, name: str = "E") -> FloatArray:
    M = np.asarray(E, dtype=float)
    if M.shape[-2:] != (3, 3):
        raise InvalidParameterError(f"{name} must have shape (..., 3, 3), got shape {M.shape}")
    return M


def is_upright(E: ArrayLike, tol: float = 1e-9) -> bool | BoolArray:
    """Whether ``E`` has the structure of a motion on the plane with a vertical offset.

    ``E = [t]_x R_y(phi)`` implies ``E11 = E33``, ``E13 = -E31``, ``E22 = 0``; tested relative
    to the Frobenius norm: each defect ``<= tol * ||E||_F``. Batches give a boolean array.
    """
    M = _as_matrices(E)
    n = np.linalg.norm(M, axis=(-2, -1))
    d = np.stack([M[..., 0, 0] - M[..., 2, 2], M[..., 0, 2] + M[..., 2, 0], M[..., 1, 1]], axis=-1)
    out = np.all(np.abs(d) <= tol * n[..., None], axis=-1) & (n > 0)
    return bool(out) if out.ndim == 0 else out


def is_planar(E: ArrayLike, tol: float = 1e-9) -> bool | BoolArray:
    """Whether ``E`` has the planar-motion structure of ``E_ct``: only ``E12, E21, E23, E32``
    non-zero (the other five entries ``<= tol * ||E||_F``)."""
    M = _as_matrices(E)
    n = np.linalg.norm(M, axis=(-2, -1))
    d = np.stack([M[..., 0, 0], M[..., 0, 2], M[..., 1, 1], M[..., 2, 0], M[..., 2, 2]], axis=-1)
    out = np.all(np.abs(d) <= tol * n[..., None], axis=-1) & (n > 0)
    return bool(out) if out.ndim == 0 else out


def _paired(x1: ArrayLike, x2: ArrayLike, names: tuple[str, str]) -> tuple[FloatArray, FloatArray]:
    a = as_homogeneous(x1, names[0])
    b = as_homogeneous(x2, names[1])
    if a.shape[0] != b.shape[0]:
        raise InvalidParameterError(
            f"{names[0]} has {a.shape[0]} points but {names[1]} has {b.shape[0]}; "
            "pass matched correspondences"
        )
    return a, b


def epipolar_residuals(E: ArrayLike, x1: ArrayLike, x2: ArrayLike) -> FloatArray:
    """Algebraic residuals ``x2_i^T E x1_i`` (N,) for a single ``E`` (3, 3) and matched points."""
    M = _as_matrices(E)
    if M.shape != (3, 3):
        raise InvalidParameterError(f"E must be a single 3 x 3 matrix, got shape {M.shape}")
    a, b = _paired(x1, x2, ("x1", "x2"))
    return np.einsum("ni,ij,nj->n", b, M, a)


class CheiralityVote(NamedTuple):
    """Outcome of a cheirality vote over correspondences.

    ``chosen``: points in front of both cameras for the chosen pose; ``runner_up``: the same
    count for the best other candidate; ``n_points``: correspondences that could vote (non-
    parallel rays).
    """

    chosen: int
    runner_up: int
    n_points: int


def cheirality_pose(
    E: ArrayLike, x1: ArrayLike, x2: ArrayLike
) -> tuple[FloatArray, FloatArray, CheiralityVote]:
    """The ``(R_12, t_12)`` decomposition of ``E`` that puts the most points in front of both.

    The vote of :func:`epihome.estimation.decompose.cheirality_votes` over the four
    candidates, with the winner's and the runner-up's counts. Raises
    :class:`StateEstimationError` when the vote is tied (e.g. no voting points).
    """
    p1, p2 = _paired(x1, x2, ("x1", "x2"))
    if len(p1) == 0:
        raise StateEstimationError(
            "cheirality vote is tied (0 vs 0 of 0 points): no correspondences to vote"
        )
    try:
        candidates, counts, _ = cheirality_votes(E, p1, p2)
    except DegenerateInputError as exc:
        raise StateEstimationError(f"no pose from E: {exc}") from exc
    order = np.argsort(counts)[::-1]
    best, second = int(order[0]), int(order[1])
    if counts[best] == counts[second]:
        raise StateEstimationError(
            f"cheirality vote is tied ({counts[best]} vs {counts[second]} of {len(p1)} points "
            "in front of both cameras): the correspondences do not fix the pose; check the "
            "matches"
        )
    R, t = candidates[best]
    return R, t, CheiralityVote(counts[best], counts[second], len(p1))
