r"""The smooth time-invariant polar control law (docs/method.md sections 2-3).

.. math::

    v      = -k_\rho \, \rho \cos\alpha

    \omega = -k_\alpha (\alpha - \alpha^*) + k_\phi \, \phi

With the reference gains ``k_rho = 0.03, k_phi = 0.1, k_alpha = 0.2`` the closed loop
(``alpha* = 0``)::

    rhodot   = -k_rho rho cos^2(alpha)
    alphadot =  k_rho sin(alpha) cos(alpha) - k_alpha alpha + k_phi phi
    phidot   = -k_alpha alpha + k_phi phi

is locally exponentially and globally asymptotically stable (see :mod:`epihome.control.stability`).

The equivalent target (alpha*) is chosen once, from the initial bearing ``psi(0)``: ``alpha* = 0``
if ``|psi(0)| <= pi/2`` (alpha wrapped to ``[-pi, pi)``), otherwise ``alpha* = pi`` (alpha wrapped
to ``[0, 2 pi)``). Either way ``alpha - alpha*`` lies in ``[-pi, pi)``, so the loop written in the
error ``alpha - alpha*`` is the same for both choices.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from epihome.checks import check_fields, checked, number
from epihome.errors import InvalidParameterError
from epihome.robot.kinematics import TWO_PI, alpha_wrap_low

AlphaStarChoice = Literal["auto", "0", "pi"] | float


#: Largest gain (1/s): a time constant of 1 ms, far past any control period (a gain above
#: 1 / dt already overshoots in one step); 1e308 gave inf and NaN velocities
MAX_GAIN = 1e3


_GAIN = number(
    "1/s", positive=True, hi=MAX_GAIN, hi_name="MAX_GAIN",
    example="the reference gains k_rho=0.03, k_phi=0.1, k_alpha=0.2",
)  # fmt: skip


@dataclass(frozen=True)
class Gains:
    """Gains of the polar law (1/s): positive, at most ``MAX_GAIN``."""

    k_rho: float = checked(0.03, _GAIN)
    k_phi: float = checked(0.1, _GAIN)
    k_alpha: float = checked(0.2, _GAIN)

    def __post_init__(self) -> None:
        check_fields(self)

    @classmethod
    def reference(cls) -> Gains:
        """The gains of the published experiments."""
        return cls(0.03, 0.1, 0.2)


@dataclass(frozen=True)
class Saturation:
    """Velocity limits, applied by scaling ``(v, omega)`` together so the curvature is kept.

    ``s = min(1, v_max / |v|, omega_max / |omega|)``; the command becomes ``(s v, s omega)``, so
    ``omega / v`` (the path's curvature) is unchanged and only the speed along the path drops.
    """

    v_max: float = math.inf  # m/s
    omega_max: float = math.inf  # rad/s

    def __post_init__(self) -> None:
        for name in ("v_max", "omega_max"):
            value = float(getattr(self, name))
            if math.isnan(value) or value <= 0:
                raise InvalidParameterError(
                    f"Saturation.{name} must be positive (inf for no limit), got {value!r}"
                )
            object.__setattr__(self, name, value)

    @classmethod
    def p3dx(cls) -> Saturation:
        """Pioneer P3-DX-like limits: 0.75 m/s and 100 deg/s (safe indoor values, below the
        robot's 1.2 m/s and 300 deg/s hardware maxima)."""
        return cls(v_max=0.75, omega_max=math.radians(100.0))

    def apply(self, v: ArrayLike, omega: ArrayLike) -> tuple[NDArray, NDArray]:
        v = np.asarray(v, dtype=float)
        omega = np.asarray(omega, dtype=float)
        with np.errstate(divide="ignore"):
            scale = np.minimum(
                1.0, np.minimum(self.v_max / np.abs(v), self.omega_max / np.abs(omega))
            )
        return v * scale, omega * scale


def choose_alpha_star(psi0: ArrayLike, choice: AlphaStarChoice = "auto") -> NDArray:
    """alpha* (rad) from the initial bearing ``psi0`` (rad) by the section-3 rule, or forced.

    ``choice``: ``"auto"`` (the rule: 0 if ``|psi0| <= pi/2`` else pi), ``"0"``/``0`` or
    ``"pi"``/``pi``.
    """
    psi0 = np.asarray(psi0, dtype=float)
    if isinstance(choice, str):
        key = choice.strip().lower()
        if key == "auto":
            psi_w = np.mod(psi0 + np.pi, TWO_PI) - np.pi
            return np.where(np.abs(psi_w) <= np.pi / 2 + 1e-12, 0.0, np.pi)
        if key in ("0", "zero"):
            return np.zeros_like(psi0)
        if key == "pi":
            return np.full_like(psi0, np.pi)
        raise InvalidParameterError(f"alpha_star must be 'auto', '0' or 'pi', got {choice!r}")
    value = float(choice)
    if np.isclose(value, 0.0):
        return np.zeros_like(psi0)
    if np.isclose(value, np.pi):
        return np.full_like(psi0, np.pi)
    raise InvalidParameterError(f"alpha_star must be 0 or pi (rad), got {choice!r}")


@dataclass(frozen=True)
class PolarLaw:
    """``v = -k_rho rho cos(alpha)``, ``omega = -k_alpha (alpha - alpha*) + k_phi phi``.

    Call with ``(rho, alpha, phi)`` (scalars or arrays of one shape; rho in metres, angles in
    rad) and, for a batch, a per-robot ``alpha_star`` array. ``alpha - alpha*`` is wrapped to
    ``[-pi, pi)``, which is the same as wrapping alpha to the interval of its alpha*.
    Returns ``(v, omega)`` in m/s and rad/s, saturated if a :class:`Saturation` is set.
    """

    gains: Gains = Gains()
    saturation: Saturation | None = None

    def __call__(
        self, rho: ArrayLike, alpha: ArrayLike, phi: ArrayLike, alpha_star: ArrayLike = 0.0
    ) -> tuple[NDArray, NDArray]:
        g = self.gains
        alpha = np.asarray(alpha, dtype=float)
        err = np.mod(alpha - alpha_star + np.pi, TWO_PI) - np.pi
        v = -g.k_rho * np.asarray(rho, dtype=float) * np.cos(alpha)
        omega = -g.k_alpha * err + g.k_phi * np.asarray(phi, dtype=float)
        if self.saturation is not None:
            return self.saturation.apply(v, omega)
        return v, omega

    def from_pose_terms(
        self,
        rho_cos_alpha: NDArray,
        alpha_err: NDArray,
        phi: NDArray,
    ) -> tuple[NDArray, NDArray]:
        """The same law from precomputed ``rho cos(alpha)`` and wrapped ``alpha - alpha*``.

        ``rho cos(alpha) = z cos(phi) - x sin(phi)`` is exact and trig-free from a Cartesian
        pose, which is what the batch simulator uses on its hot path.
        """
        g = self.gains
        v = -g.k_rho * rho_cos_alpha
        omega = -g.k_alpha * alpha_err + g.k_phi * phi
        if self.saturation is not None:
            return self.saturation.apply(v, omega)
        return v, omega


def alpha_interval(alpha_star: float) -> tuple[float, float]:
    """The interval ``[low, low + 2 pi)`` alpha is wrapped to for this alpha*."""
    low = alpha_wrap_low(alpha_star)
    return low, low + TWO_PI
