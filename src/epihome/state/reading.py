r"""Reading the robot state from essential matrices (docs/method.md sections 7 and 8).

**State from E_cv** (current -> virtual target, virtual camera at ``(0, Y, 0)`` with
``Y > 0`` by construction). Normalize ``E <- sigma E / s`` with ``s = sqrt(E11^2 + E13^2)``
(``= |Y|``) and an overall sign ``sigma = +-1``; then, singularity-free::

    phi     = atan2(-E11, -E13)
    psi     = atan2(-E32, -E12)
    alpha   = atan2(-E23,  E21)          (= phi - psi, wrapped per alpha*)
    rho_bar = sqrt(E12^2 + E32^2)        (= rho / Y)

The sign. ``-E_cv(rho, alpha, phi, Y) = E_cv(rho, alpha + pi, phi, -Y)`` (with ``psi + pi``):
the other sign is the same projective E seen as "virtual camera below the plane, robot at
``-(x, z)``". Read with the ``Y > 0`` formulas, the wrong sign gives ``phi + pi``, ``psi + pi``
and ``alpha + pi``, so the state jumps by pi. Unlike for ``E_ct``, the wrong reading is also
*inconsistent*: ``alpha - (phi - psi) = pi`` instead of 0 (the two halves of the matrix disagree).
Rules, in the order ``sign_rule="auto"`` tries them:

``"cheirality"`` (needs ``x_c``, ``x_v``; robust, recommended)
    Decompose E into its four ``(R, t)`` candidates, keep the one with the most correspondences
    in front of both views (:func:`~epihome.state.essential.cheirality_pose`), and take
    ``sigma = sign(<E, [t]_x R>)`` so that ``sigma E`` is a positive multiple of ``[t]_x R``.
    The winner must have ``t_y = -Y < 0`` (virtual camera above the plane); otherwise the
    correspondences contradict the construction and :class:`StateEstimationError` is raised.
    Works at any ``rho`` (at ``rho = 0`` the twisted pair ``R_y(phi + pi)`` is upright too, and
    only cheirality separates it).
``"continuity"`` (needs ``previous``)
    ``sigma = sign(<E / s, E_prev>)`` with the previous signed normalized E: smooth in time but
    fragile (docs/method.md section 11: one flip drives the robot away).
``"hint"`` (needs ``sign_hint``)
    A given sign ``+-1`` or a reference matrix (e.g. the known ``E_cv0``): ``sigma = hint`` or
    ``sign(<E, hint>)``.
``"consistency"`` (needs nothing)
    The sign whose reading satisfies ``alpha = phi - psi``: ``sigma = sign(c)`` with
    ``c = cos(alpha_+ - phi_+ + psi_+)`` read from ``+E``. Exact for noise-free upright E when
    ``rho > 0``, but blind near the target where ``E21, E23, E12, E32`` are noise. When
    ``|c| < 0.5`` it falls back to ``"e13"``.
``"e13"``
    ``E13 = -Y cos phi < 0``: right while ``|phi| < 90 deg``.

**Initial state from E_ct** (current -> target, planar): after fixing the sign,
``psi0 = atan2(-E32, -E12)``, ``alpha0 = atan2(-E23, E21)``, ``phi0 = alpha0 + psi0``. Flipping
the sign of ``E_ct`` maps ``(psi, alpha) -> (psi + pi, alpha + pi)`` and leaves ``phi`` unchanged:
both readings are consistent, so the sign *is* the ``psi / psi + pi`` ambiguity (robot at
``(x, z)`` or at ``(-x, -z)``) and only cheirality or prior knowledge resolves it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from epihome.errors import InvalidParameterError, StateEstimationError
from epihome.robot.kinematics import alpha_wrap_low, wrap_angle
from epihome.state.essential import (
    CheiralityVote,
    as_homogeneous,
    cheirality_pose,
    essential_from_poses,
)

FloatArray = NDArray[np.float64]
SignRule = Literal["auto", "cheirality", "continuity", "hint", "consistency", "e13"]

#: Below this |c| the consistency rule is considered blind and falls back to the E13 rule.
CONSISTENCY_MIN = 0.5


def _out(a: NDArray) -> float | NDArray:
    return float(a) if np.ndim(a) == 0 else a


@dataclass(frozen=True, eq=False)
class CvState:
    """State read from ``E_cv`` (angles in rad; arrays for a batch of matrices).

    Attributes:
        rho_bar: ``rho / Y`` (dimensionless).
        alpha: ``phi - psi``, wrapped to ``[-pi, pi)`` (alpha* = 0) or ``[0, 2 pi)`` (pi).
        phi: heading, ``[-pi, pi)``.
        psi: bearing of the robot seen from the target, ``[-pi, pi)``.
        E: the signed normalized matrix ``sigma E / s`` (``s = sqrt(E11^2 + E13^2)``).
        sign: ``sigma`` applied to the input.
        sign_rule: rule that fixed the sign (``"cheirality"``, ``"continuity"``, ``"hint"``,
            ``"consistency"``, ``"e13"``, or ``"consistency/e13"`` for a batch that mixed both).
        votes: the cheirality vote when ``sign_rule == "cheirality"``, else None.
    """

    rho_bar: float | FloatArray
    alpha: float | FloatArray
    phi: float | FloatArray
    psi: float | FloatArray
    E: FloatArray
    sign: float | FloatArray
    sign_rule: str
    votes: CheiralityVote | None = None

    def as_array(self) -> FloatArray:
        """``(rho_bar, alpha, phi)`` stacked on the last axis."""
        return np.stack(np.broadcast_arrays(self.rho_bar, self.alpha, self.phi), axis=-1)


@dataclass(frozen=True, eq=False)
class CtState:
    """Initial state read from ``E_ct`` (rad).

    Attributes:
        psi0: bearing, ``[-pi, pi)``.
        alpha0: ``phi0 - psi0`` wrapped per alpha*.
        phi0: heading ``alpha0 + psi0``, ``[-pi, pi)``.
        E: signed ``E_ct`` normalized by ``sqrt(E12^2 + E32^2)`` (so it equals
            ``E_ct(1, alpha0, phi0)`` for an exact planar input).
        sign: sign applied to the input.
        sign_rule: ``"cheirality"`` or ``"prior"`` (from ``behind_target``).
        votes: cheirality vote (chosen / runner-up / voting points) or None.
    """

    psi0: float
    alpha0: float
    phi0: float
    E: FloatArray
    sign: float
    sign_rule: str
    votes: CheiralityVote | None = None


def read_cv(E_normalized: ArrayLike, alpha_star: float = 0.0) -> tuple[NDArray, ...]:
    """The section-8 formulas on an already signed and normalized ``E_cv`` (..., 3, 3).

    Returns ``(rho_bar, alpha, phi, psi)`` with ``phi = atan2(-E11, -E13)``,
    ``psi = atan2(-E32, -E12)``, ``alpha = atan2(-E23, E21)`` (wrapped per ``alpha_star``) and
    ``rho_bar = sqrt(E12^2 + E32^2)``. No sign handling: see :func:`state_from_E_cv`.
    """
    M = np.asarray(E_normalized, dtype=float)
    phi = wrap_angle(np.arctan2(-M[..., 0, 0], -M[..., 0, 2]))
    psi = wrap_angle(np.arctan2(-M[..., 2, 1], -M[..., 0, 1]))
    alpha = wrap_angle(np.arctan2(-M[..., 1, 2], M[..., 1, 0]), alpha_wrap_low(alpha_star))
    rho_bar = np.hypot(M[..., 0, 1], M[..., 2, 1])
    return rho_bar, alpha, phi, psi


def _sign(x: NDArray) -> NDArray:
    return np.where(np.asarray(x) >= 0.0, 1.0, -1.0)


def fix_sign_cheirality(
    E: ArrayLike, x_1: ArrayLike, x_2: ArrayLike
) -> tuple[float, FloatArray, FloatArray, CheiralityVote]:
    """Sign ``sigma`` making ``sigma E`` a positive multiple of the cheirality-chosen ``[t]_x R``.

    ``E`` relates ``x_2^T E x_1 = 0`` (normalized points, (N, 2) or (N, 3)). Returns ``(sigma,
    R_12, t_12, votes)`` where ``(R_12, t_12)`` (``t`` unit) is the decomposition of E with the
    most points in front of both views (:func:`~epihome.state.essential.cheirality_pose`).
    """
    M = np.asarray(E, dtype=float)
    R, t, votes = cheirality_pose(M, x_1, x_2)
    sigma = float(_sign(np.sum(M * essential_from_poses(R, t))))
    return sigma, R, t, votes


def _check_E(E: ArrayLike, name: str) -> FloatArray:
    M = np.asarray(E, dtype=float)
    if M.shape[-2:] != (3, 3):
        raise InvalidParameterError(f"{name} must have shape (..., 3, 3), got shape {M.shape}")
    if not np.all(np.isfinite(M)):
        raise StateEstimationError(f"{name} contains NaN or inf: the estimate failed")
    return M


def state_from_E_cv(
    E: ArrayLike,
    previous: CvState | ArrayLike | None = None,
    sign_hint: float | ArrayLike | None = None,
    *,
    x_c: ArrayLike | None = None,
    x_v: ArrayLike | None = None,
    alpha_star: float = 0.0,
    sign_rule: SignRule = "auto",
    min_vertical_ratio: float = 1e-9,
) -> CvState:
    """State ``(rho_bar, alpha, phi, psi)`` from an estimate of ``E_cv`` (docs/method.md section 8).

    ``E`` (3, 3), or (..., 3, 3) for every rule but cheirality, satisfies ``p_v^T E p_c = 0``
    for any overall scale and sign. It is normalized by ``s = sqrt(E11^2 + E13^2)``; if
    ``s <= min_vertical_ratio * ||E||_F`` there is no vertical baseline and
    :class:`StateEstimationError` is raised. The sign is fixed by ``sign_rule`` (see the module
    docstring); ``"auto"`` uses cheirality if ``x_c`` and ``x_v`` (normalized current and
    virtual points) are given, else continuity with ``previous`` (a :class:`CvState` or a
    previous signed normalized E), else ``sign_hint`` (``+-1`` or a reference (3, 3) matrix such
    as ``E_cv0``), else consistency (falling back to E13). Then ``phi = atan2(-E11, -E13)``,
    ``psi = atan2(-E32, -E12)``, ``alpha = atan2(-E23, E21)`` (wrapped to ``[-pi, pi)`` for
    ``alpha_star = 0`` and ``[0, 2 pi)`` for ``pi``), ``rho_bar = sqrt(E12^2 + E32^2)``.
    """
    M = _check_E(E, "E")
    s = np.hypot(M[..., 0, 0], M[..., 0, 2])
    norm = np.linalg.norm(M, axis=(-2, -1))
    if np.any(s <= min_vertical_ratio * norm) or np.any(norm == 0):
        raise StateEstimationError(
            "E11 = E13 = 0: no vertical baseline (s = sqrt(E11^2 + E13^2) is "
            f"{np.min(s / np.where(norm > 0, norm, 1.0)):.3g} of ||E||); E is not an E_cv to a "
            "virtual view at Y != 0 (the estimate degenerated: try the general 8-point solver)"
        )
    En = M / s[..., None, None]

    rule = sign_rule
    if rule == "auto":
        if x_c is not None and x_v is not None:
            rule = "cheirality"
        elif previous is not None:
            rule = "continuity"
        elif sign_hint is not None:
            rule = "hint"
        else:
            rule = "consistency"

    votes: CheiralityVote | None = None
    if rule == "cheirality":
        if x_c is None or x_v is None:
            raise InvalidParameterError("sign_rule='cheirality' needs x_c and x_v")
        if M.shape != (3, 3):
            raise InvalidParameterError(
                f"sign_rule='cheirality' takes a single 3 x 3 E, got shape {M.shape}"
            )
        sigma_f, _, t, votes = fix_sign_cheirality(M, as_homogeneous(x_c, "x_c"), x_v)
        if t[1] >= 0.0:
            raise StateEstimationError(
                "cheirality puts the virtual camera below the robot's plane (t_y = "
                f"{t[1]:.3g} >= 0, votes {votes.chosen}/{votes.n_points}): the correspondences "
                "contradict the virtual view at (0, Y > 0, 0); treat this E as a failed estimate"
            )
        sigma = np.asarray(sigma_f)
    elif rule == "continuity":
        if previous is None:
            raise InvalidParameterError("sign_rule='continuity' needs previous")
        prev = previous.E if isinstance(previous, CvState) else _check_E(previous, "previous")
        sigma = _sign(np.sum(En * prev, axis=(-2, -1)))
    elif rule == "hint":
        if sign_hint is None:
            raise InvalidParameterError("sign_rule='hint' needs sign_hint")
        h = np.asarray(sign_hint, dtype=float)
        if h.ndim >= 2 and h.shape[-2:] == (3, 3):
            sigma = _sign(np.sum(M * h, axis=(-2, -1)))
        else:
            if not np.all(np.isin(h, (-1.0, 1.0))):
                raise InvalidParameterError(
                    f"sign_hint must be +1, -1 or a reference 3 x 3 matrix, got {sign_hint!r}"
                )
            sigma = np.broadcast_to(h, s.shape).copy()
    elif rule in ("consistency", "e13"):
        by_e13 = _sign(-M[..., 0, 2])
        if rule == "e13":
            sigma = by_e13
        else:
            _, a_p, f_p, p_p = read_cv(En)
            c = np.cos(a_p - f_p + p_p)
            blind = np.abs(c) < CONSISTENCY_MIN
            sigma = np.where(blind, by_e13, _sign(c))
            if np.all(blind):
                rule = "e13"
            elif np.any(blind):
                rule = "consistency/e13"
    else:
        raise InvalidParameterError(
            f"sign_rule must be one of auto, cheirality, continuity, hint, consistency, e13; "
            f"got {sign_rule!r}"
        )

    En = En * np.asarray(sigma)[..., None, None]
    rho_bar, alpha, phi, psi = read_cv(En, alpha_star)
    return CvState(
        rho_bar=_out(rho_bar),
        alpha=_out(alpha),
        phi=_out(phi),
        psi=_out(psi),
        E=En,
        sign=_out(np.asarray(sigma, dtype=float)),
        sign_rule=rule,
        votes=votes,
    )


def initial_state_from_E_ct(
    E_ct: ArrayLike,
    x_c: ArrayLike | None = None,
    x_t: ArrayLike | None = None,
    *,
    behind_target: bool | None = None,
    alpha_star: float = 0.0,
    min_baseline_ratio: float = 1e-9,
) -> CtState:
    """Initial state ``(psi0, alpha0, phi0)`` from an estimate of ``E_ct``
    (docs/method.md section 7).

    ``p_t^T E_ct p_c = 0``, any scale and sign. Sign rule (in this order):

    * cheirality, if ``x_c`` and ``x_t`` (matched normalized current / target points) are given:
      the decomposition ``(R, t)`` of E with the most points in front of both cameras is
      chosen and ``sigma = sign(<E, [t]_x R>)``; ``votes`` reports how many points were in front
      for the chosen pose, for the runner-up, and how many voted;
    * else the prior ``behind_target``: ``z = rho cos psi0 = -sigma E12 / r`` must be negative
      (behind) or positive (in front); raises if ``E12 = 0`` (robot abeam of the target).

    With ``r = sqrt(E12^2 + E32^2)`` and ``E <- sigma E / r``: ``psi0 = atan2(-E32, -E12)``,
    ``alpha0 = atan2(-E23, E21)`` (wrapped per ``alpha_star``), ``phi0 = wrap(alpha0 + psi0)``
    (``phi0`` does not depend on the sign).
    """
    M = _check_E(E_ct, "E_ct")
    if M.shape != (3, 3):
        raise InvalidParameterError(f"E_ct must be a single 3 x 3 matrix, got shape {M.shape}")
    norm = float(np.linalg.norm(M))
    r = float(np.hypot(M[0, 1], M[2, 1]))
    if norm == 0.0 or r <= min_baseline_ratio * norm:
        raise StateEstimationError(
            "E12 = E32 = 0: no baseline between the current and target views (robot at the "
            "target?), psi0 is undefined"
        )
    votes: CheiralityVote | None = None
    if x_c is not None and x_t is not None:
        sigma, _, _, votes = fix_sign_cheirality(M, x_c, x_t)
        rule = "cheirality"
    elif behind_target is not None:
        if abs(M[0, 1]) <= min_baseline_ratio * norm:
            raise StateEstimationError(
                "E12 = 0 (robot abeam of the target): the behind/in-front prior cannot fix the "
                "sign; pass the correspondences x_c, x_t for the cheirality rule"
            )
        # z = -sigma E12 / r: behind (z < 0) needs sigma = sign(E12).
        sigma = float(np.sign(M[0, 1])) if behind_target else float(-np.sign(M[0, 1]))
        rule = "prior"
    else:
        raise InvalidParameterError(
            "the sign of E_ct is ambiguous (psi vs psi + pi): pass the correspondences x_c, x_t "
            "(cheirality) or behind_target=True/False (prior knowledge)"
        )
    En = sigma * M / r
    psi0 = float(wrap_angle(np.arctan2(-En[2, 1], -En[0, 1])))
    alpha0_raw = float(np.arctan2(-En[1, 2], En[1, 0]))
    phi0 = float(wrap_angle(alpha0_raw + psi0))
    alpha0 = float(wrap_angle(alpha0_raw, alpha_wrap_low(alpha_star)))
    return CtState(
        psi0=psi0, alpha0=alpha0, phi0=phi0, E=En, sign=sigma, sign_rule=rule, votes=votes
    )
