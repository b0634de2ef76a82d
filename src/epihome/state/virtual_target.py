r"""The virtual target view, built once at t = 0 (docs/method.md section 7).

The virtual camera is the target camera lifted to ``(0, Y, 0)`` (heading 0). With the initial
state ``(psi0, alpha0, phi0)`` read from ``E_ct0`` and the free scale ``Y / rho0 = 1``::

    E_cv0 = E_cv(rho = 1, alpha0, phi0, Y = 1),     E_tv = E_tv(Y = 1)

Every matched pair (current point ``p_c``, target point ``p_t``, normalized homogeneous) gives
two epipolar lines in the virtual image, ``l_c = E_cv0 p_c`` and ``l_t = E_tv p_t = (-1, 0,
u_t)`` (the vertical line ``x = u_t``); the virtual point is their intersection::

    p_v = (E_cv0 p_c) x (E_tv p_t),   divided by its third coordinate.

Noise-free this is exactly the projection of the 3D point into a camera at ``(0, rho0, 0)``
with heading 0 (:func:`project_virtual_view`).

Conditioning. A pixel error ``delta`` on either line moves the intersection by about
``delta / sin(theta)``, with ``theta`` the angle between the lines (from their 2D normals, in
normalized coordinates). ``theta -> 0`` on the trifocal plane (the vertical plane through the
current and target centres), where both lines coincide. Points with ``theta`` below
``min_angle_deg`` are dropped, as are intersections at infinity (``theta = 0``).

Default 2 deg. It caps the noise amplification at ``1 / sin 2 deg = 28.6`` (a point at 0.1 deg
would amplify 573 times, and that error stays for the whole run as a bias,
docs/method.md section 11). The threshold is a guard against near-degenerate points, not a
precision knob: on the reference scene with 0.5 px noise and a plain 8-point E, the error of
the state read at the goal and half-way is the same for thresholds 0, 1 and 2 deg (about 1 cm
of final position), while 5 and 10 deg drop 20-55 % of the points and make it worse. With
``Y / rho0 = 1`` the lines from the current view are steep in the virtual image, so the angles
are small for many points: 2 deg drops about 6-11 % of the reference cloud from the published
starts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from epihome.errors import InvalidParameterError, TooFewPointsError
from epihome.state.essential import as_homogeneous, essential_cv, essential_tv
from epihome.state.reading import CtState, initial_state_from_E_ct

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int_]
BoolArray = NDArray[np.bool_]

#: Default smallest angle (deg) between the two epipolar lines of a kept virtual point.
DEFAULT_MIN_ANGLE_DEG = 2.0
#: A transferred point with |w| <= this times its norm is at infinity and dropped.
_MIN_W_RATIO = 1e-12
#: An epipolar line whose normal is below this times ||E|| ||p|| is undefined (p at the epipole).
_MIN_LINE_RATIO = 1e-12


@dataclass(frozen=True, eq=False)
class VirtualTarget:
    """The virtual target view.

    Attributes:
        E_cv0: ``E_cv(1, alpha0, phi0, 1)`` (3, 3).
        E_tv: ``E_tv(1)`` (3, 3).
        points: (M, 3) normalized homogeneous virtual points, third coordinate 1.
        indices: (M,) indices of the kept points in the input matches.
        angles_deg: (M,) angle (deg) between the two epipolar lines of each kept point.
        n_dropped: number of input matches dropped (``N - M``): ill-conditioned (angle below
            ``min_angle_deg``) or at infinity.
        min_angle_deg: threshold used.
        initial: the initial state read from ``E_ct0`` (None if built from a given state).
    """

    E_cv0: FloatArray
    E_tv: FloatArray
    points: FloatArray
    indices: IntArray
    angles_deg: FloatArray
    n_dropped: int
    min_angle_deg: float
    initial: CtState | None = None

    @property
    def n_points(self) -> int:
        """Number of virtual points kept."""
        return int(self.points.shape[0])


def epipolar_line_angle_deg(lines_1: ArrayLike, lines_2: ArrayLike) -> FloatArray:
    """Angle (deg, in ``[0, 90]``) between 2D lines ``l = (a, b, c)`` (``a x + b y + c = 0``).

    ``theta = atan2(|a1 b2 - a2 b1|, |a1 a2 + b1 b2|)`` from the normals ``(a, b)``; NaN where a
    normal is zero (the line at infinity).
    """
    l1 = np.asarray(lines_1, dtype=float)
    l2 = np.asarray(lines_2, dtype=float)
    cross = l1[..., 0] * l2[..., 1] - l1[..., 1] * l2[..., 0]
    dot = l1[..., 0] * l2[..., 0] + l1[..., 1] * l2[..., 1]
    theta = np.degrees(np.arctan2(np.abs(cross), np.abs(dot)))
    degenerate = (np.hypot(l1[..., 0], l1[..., 1]) == 0) | (np.hypot(l2[..., 0], l2[..., 1]) == 0)
    return np.where(degenerate, np.nan, theta)


def transfer_points(
    E_cv0: ArrayLike, E_tv: ArrayLike, x_c: ArrayLike, x_t: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Raw transfer ``p_v = (E_cv0 p_c) x (E_tv p_t)`` (N, 3, not normalized) and line angles.

    ``x_c``, ``x_t``: matched normalized points (N, 2) or (N, 3). Returns ``(p_v, angles_deg)``;
    the angle is NaN where a point sits at its epipole (``||(l_1, l_2)|| <= 1e-12 ||E|| ||p||``),
    so that its line is undefined.
    """
    pc = as_homogeneous(x_c, "x_c")
    pt = as_homogeneous(x_t, "x_t")
    if pc.shape[0] != pt.shape[0]:
        raise InvalidParameterError(
            f"x_c has {pc.shape[0]} points but x_t has {pt.shape[0]}; pass matched pairs"
        )
    M_c = np.asarray(E_cv0, dtype=float)
    M_t = np.asarray(E_tv, dtype=float)
    l_c = pc @ M_c.T
    l_t = pt @ M_t.T
    angles = epipolar_line_angle_deg(l_c, l_t)
    # A point at (or numerically at) the epipole maps to no line: its angle is undefined.
    n_c = np.hypot(l_c[:, 0], l_c[:, 1])
    n_t = np.hypot(l_t[:, 0], l_t[:, 1])
    undefined = (n_c <= _MIN_LINE_RATIO * np.linalg.norm(M_c) * np.linalg.norm(pc, axis=1)) | (
        n_t <= _MIN_LINE_RATIO * np.linalg.norm(M_t) * np.linalg.norm(pt, axis=1)
    )
    return np.cross(l_c, l_t), np.where(undefined, np.nan, angles)


def virtual_target_from_state(
    alpha0: float,
    phi0: float,
    x_c: ArrayLike,
    x_t: ArrayLike,
    min_angle_deg: float = DEFAULT_MIN_ANGLE_DEG,
    *,
    min_points: int = 8,
    initial: CtState | None = None,
    y_ratio: float = 1.0,
) -> VirtualTarget:
    """Virtual target from a known initial state ``(alpha0, phi0)`` (rad) and matches.

    ``y_ratio = Y / rho0`` is the free height of the virtual view in units of the unknown
    initial distance (1 in the published method). Builds ``E_cv0 = E_cv(1, alpha0, phi0,
    y_ratio)`` and ``E_tv = E_tv(y_ratio)``, transfers every pair
    (:func:`transfer_points`), drops pairs whose lines meet at less than ``min_angle_deg`` or
    at infinity, and normalizes the rest to third coordinate 1. Raises
    :class:`TooFewPointsError` if fewer than ``min_points`` survive.
    """
    thr = float(min_angle_deg)
    if not np.isfinite(thr) or thr < 0.0 or thr >= 90.0:
        raise InvalidParameterError(f"min_angle_deg must be in [0, 90) deg, got {min_angle_deg!r}")
    if not (np.isfinite(y_ratio) and y_ratio > 0):
        raise InvalidParameterError(f"y_ratio (Y / rho0) must be positive, got {y_ratio!r}")
    E_cv0 = essential_cv(1.0, alpha0, phi0, y_ratio)
    E_tv = essential_tv(y_ratio)
    points, idx, angles = _transfer_kept(E_cv0, E_tv, x_c, x_t, thr)
    n = len(as_homogeneous(x_c, "x_c"))
    if idx.size < min_points:
        raise TooFewPointsError(
            f"only {idx.size} of {n} matches give a well-conditioned virtual point "
            f"(epipolar lines meeting at >= {thr:g} deg); need {min_points}: lower "
            "min_angle_deg or add matches away from the trifocal plane"
        )
    return VirtualTarget(
        E_cv0=E_cv0,
        E_tv=E_tv,
        points=points,
        indices=idx,
        angles_deg=angles,
        n_dropped=int(n - idx.size),
        min_angle_deg=thr,
        initial=initial,
    )


def _transfer_kept(
    E_cv: ArrayLike, E_tv: ArrayLike, x_c: ArrayLike, x_t: ArrayLike, min_angle_deg: float
) -> tuple[FloatArray, IntArray, FloatArray]:
    """Transfer, keep the well-conditioned finite points: ``(points (M, 3), indices (M,),
    angles_deg (M,))``."""
    p_v, angles = transfer_points(E_cv, E_tv, x_c, x_t)
    w = p_v[:, 2]
    with np.errstate(invalid="ignore"):
        keep = (
            np.isfinite(angles)
            & (angles >= min_angle_deg)
            & (np.abs(w) > _MIN_W_RATIO * np.linalg.norm(p_v, axis=1))
        )
    idx = np.flatnonzero(keep)
    points = p_v[idx] / w[idx, None]
    points[:, 2] = 1.0
    return points, idx, angles[idx]


def transfer_at_state(
    rho_bar: float,
    alpha: float,
    phi: float,
    x_c: ArrayLike,
    x_t: ArrayLike,
    min_angle_deg: float = DEFAULT_MIN_ANGLE_DEG,
) -> tuple[FloatArray, IntArray, FloatArray]:
    """Virtual points for matches made *later in the run* (replenishment).

    The current view's geometry to the virtual one is the state estimate ``(rho_bar = rho / Y,
    alpha, phi)``: ``E_cv = E_cv(rho_bar, alpha, phi, 1)`` (the scale ``Y`` cancels in epipolar
    lines), with ``E_tv = E_tv(1)``. Each current/target match ``(x_c, x_t)`` is transferred as
    at t = 0 and kept if its lines meet at ``>= min_angle_deg``. Returns ``(points (M, 3),
    indices (M,) into the matches, angles_deg (M,))``. The state's error at this time becomes
    the new points' error, so replenish from a filtered state.
    """
    thr = float(min_angle_deg)
    if not np.isfinite(thr) or thr < 0.0 or thr >= 90.0:
        raise InvalidParameterError(f"min_angle_deg must be in [0, 90) deg, got {min_angle_deg!r}")
    if not (np.isfinite(rho_bar) and rho_bar >= 0):
        raise InvalidParameterError(f"rho_bar must be finite and >= 0, got {rho_bar!r}")
    return _transfer_kept(essential_cv(rho_bar, alpha, phi, 1.0), essential_tv(1.0), x_c, x_t, thr)


def build_virtual_target(
    E_ct0: ArrayLike,
    x_c: ArrayLike,
    x_t: ArrayLike,
    min_angle_deg: float = DEFAULT_MIN_ANGLE_DEG,
    *,
    min_points: int = 8,
    alpha_star: float = 0.0,
    y_ratio: float = 1.0,
) -> VirtualTarget:
    """Build the virtual target from an estimate of ``E_ct0`` and the t = 0 matches
    (``y_ratio = Y / rho0``: see :func:`virtual_target_from_state`).

    1. :func:`~epihome.state.reading.initial_state_from_E_ct` with the cheirality of
       ``(x_c, x_t)`` fixes the sign and reads ``(psi0, alpha0, phi0)``;
    2. :func:`virtual_target_from_state` builds ``E_cv0``, ``E_tv``, transfers and filters
       (``min_angle_deg``, default :data:`DEFAULT_MIN_ANGLE_DEG`).
    """
    initial = initial_state_from_E_ct(E_ct0, x_c, x_t, alpha_star=alpha_star)
    return virtual_target_from_state(
        initial.alpha0,
        initial.phi0,
        x_c,
        x_t,
        min_angle_deg,
        min_points=min_points,
        initial=initial,
        y_ratio=y_ratio,
    )


def project_virtual_view(points_world: ArrayLike, Y: float) -> tuple[FloatArray, FloatArray]:
    """Normalized image (N, 3) and depth (N,) m of world points in the virtual camera.

    The camera is at ``(0, Y, 0)`` with heading 0 (``R_wc = I``): ``X = P - (0, Y, 0)``,
    ``p = X / X_z``. For the transfer built with ``Y / rho0 = 1``, use ``Y = rho0``.
    """
    P = np.asarray(points_world, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3:
        raise InvalidParameterError(f"points_world must have shape (N, 3), got {P.shape}")
    X = P - np.array([0.0, float(Y), 0.0])
    depth = X[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        return X / depth[:, None], depth
