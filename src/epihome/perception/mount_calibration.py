r"""Self-calibration of the camera's mount (pitch, roll) from the robot's own planar motion.

Between two frames of a robot moving in a plane, the camera (on the robot's vertical rotation
axis) turns about the plane's normal and translates within the plane. In the camera's frame,
with ``n`` the normal (unit, the level frame's ``y`` axis, pointing down), each relative pose
``(R_k, t_k)`` (``X_2 = R_k X_1 + t_k``, e.g. a five-point estimate between two frames) gives

* a rotation axis ``a_k`` parallel to ``n``: ``|a_k x n|^2 = n^T (I - a_k a_k^T) n = 0``;
* a translation direction ``t_k`` orthogonal to ``n``: ``(t_k . n)^2 = n^T t_k t_k^T n = 0``.

The normal minimizes ``n^T M n`` over unit vectors, ``M = sum_k w_k (I - a_k a_k^T) + sum_k
u_k t_k t_k^T``: the eigenvector of ``M``'s smallest eigenvalue, signed to point down (``n_y >
0``). The axis of a small rotation is poorly determined (its error grows as 1 / angle), so
``w_k = theta_k^2`` (theta in rad), capped at the mean of the non-zero ones times 10 so that a
few large turns do not decide alone; ``u_k = 1`` (unit translation directions).

The mount's rotation ``R = R_x(-pitch) R_z(roll)`` (:class:`~epihome.perception.camera.Mount`)
has ``R^T e_y = (cos p sin r, cos p cos r, sin p)``, so ``pitch = asin(n_z)``, ``roll =
atan2(n_x, n_y)``. Uncertainty: a bootstrap over the frame pairs (resampled with
replacement), the standard deviation of the angles (deg).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from epihome.errors import InvalidParameterError
from epihome.perception.camera import Mount, RngLike, as_generator

#: Fewest frame pairs for an estimate (two turns or two translations fix the normal).
MIN_PAIRS = 3


@dataclass(frozen=True)
class MountEstimate:
    """The estimated mount (deg) and its 1-sigma (deg, bootstrap), the normal in the camera
    frame, and how many pairs went in."""

    pitch_deg: float
    roll_deg: float
    sigma_pitch_deg: float
    sigma_roll_deg: float
    normal: NDArray
    n_pairs: int

    @property
    def mount(self) -> Mount:
        """The :class:`Mount` to give the camera model."""
        return Mount(self.pitch_deg, self.roll_deg)


def rotation_axis_angle(R: ArrayLike) -> tuple[NDArray, NDArray]:
    """Unit axes ``(N, 3)`` and angles ``(N,)`` (rad, in ``[0, pi]``) of rotations ``(N, 3, 3)``
    (axis arbitrary, here ``(0, 1, 0)``, for an angle of 0)."""
    R = np.asarray(R, dtype=float).reshape(-1, 3, 3)
    w = np.stack(
        [R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=1
    )
    s = 0.5 * np.linalg.norm(w, axis=1)
    c = 0.5 * (np.trace(R, axis1=1, axis2=2) - 1.0)
    angle = np.arctan2(s, np.clip(c, -1.0, 1.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        axis = w / (2.0 * s)[:, None]
    axis[~np.isfinite(axis).all(axis=1)] = (0.0, 1.0, 0.0)
    return axis, angle


def axis_angle_rotation(axis: ArrayLike, angle: ArrayLike) -> NDArray:
    """Rotations ``(N, 3, 3)`` of unit ``axis`` ``(N, 3)`` by ``angle`` ``(N,)`` (rad;
    Rodrigues), the inverse of :func:`rotation_axis_angle`."""
    k = np.asarray(axis, dtype=float).reshape(-1, 3)
    th = np.asarray(angle, dtype=float).reshape(-1)
    K = np.zeros((len(k), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K = K - np.swapaxes(K, 1, 2)
    s, c = np.sin(th)[:, None, None], np.cos(th)[:, None, None]
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)


def _normal(axes: NDArray, weights: NDArray, t: NDArray) -> NDArray:
    """The unit ``n`` minimizing ``n^T M n`` (module docstring), ``n_y >= 0``."""
    eye = np.eye(3)
    M = np.einsum("k,kij->ij", weights, eye - axes[:, :, None] * axes[:, None, :])
    M += t.T @ t
    n = np.linalg.eigh(M)[1][:, 0]
    return n if n[1] >= 0 else -n


def _angles_deg(n: NDArray) -> tuple[NDArray, NDArray]:
    n = np.atleast_2d(n)
    return np.degrees(np.arcsin(np.clip(n[:, 2], -1, 1))), np.degrees(np.arctan2(n[:, 0], n[:, 1]))


def estimate_mount(
    rotations: ArrayLike, translations: ArrayLike, *, n_bootstrap: int = 200, rng: RngLike = 0
) -> MountEstimate:
    """The mount from frame-pair poses in the camera frame: ``rotations (N, 3, 3)``,
    ``translations (N, 3)`` (any scale; a zero row is left out of the translation term).

    Raises :class:`~epihome.errors.InvalidParameterError` for fewer than :data:`MIN_PAIRS`
    pairs, shapes that do not match, non-finite values, or motion that does not fix the
    normal (neither turns nor translations in two directions); the bootstrap draws from
    ``rng`` (a seed or a Generator); ``n_bootstrap = 0`` skips it (NaN sigmas).
    """
    R = np.asarray(rotations, dtype=float)
    t = np.asarray(translations, dtype=float)
    if R.ndim != 3 or R.shape[1:] != (3, 3) or t.shape != (len(R), 3):
        raise InvalidParameterError(
            f"rotations must be (N, 3, 3) and translations (N, 3) for the same N, got "
            f"{R.shape} and {t.shape}"
        )
    if len(R) < MIN_PAIRS:
        raise InvalidParameterError(
            f"{len(R)} frame pairs; need at least {MIN_PAIRS} (drive and turn for a few seconds)"
        )
    if not (np.isfinite(R).all() and np.isfinite(t).all()):
        raise InvalidParameterError("rotations and translations must be finite; drop failed pairs")
    axes, angle = rotation_axis_angle(R)
    w = angle**2
    if np.any(w > 0):
        w = np.minimum(w, 10.0 * w[w > 0].mean())
    norm = np.linalg.norm(t, axis=1)
    tu = np.where(norm[:, None] > 0, t / np.where(norm > 0, norm, 1.0)[:, None], 0.0)
    # the normal is fixed by one turn, or by translations in two directions
    n_dirs = np.linalg.matrix_rank(tu, tol=0.05) if len(tu) else 0
    if not (np.any(angle > math.radians(0.5)) or n_dirs >= 2):
        raise InvalidParameterError(
            "the motion does not fix the floor's normal: neither a turn of 0.5 deg or more nor "
            "translations in two directions; calibrate over a curved path"
        )
    n = _normal(axes, w, tu)
    pitch, roll = _angles_deg(n)
    if n_bootstrap <= 0:  # no uncertainty asked for (e.g. a caller's own jackknife)
        return MountEstimate(float(pitch[0]), float(roll[0]), math.nan, math.nan, n, len(R))
    gen = as_generator(rng)
    idx = gen.integers(0, len(R), size=(int(n_bootstrap), len(R)))
    boot = np.array([_normal(axes[i], w[i], tu[i]) for i in idx])
    bp, br = _angles_deg(boot)
    return MountEstimate(
        float(pitch[0]), float(roll[0]), float(np.std(bp)), float(np.std(br)), n, len(R)
    )


__all__ = [
    "MIN_PAIRS",
    "MountEstimate",
    "axis_angle_rotation",
    "estimate_mount",
    "rotation_axis_angle",
]
