r"""A baseline law: the Astolfi / Aicardi et al. polar law, in PythonRobotics' conventions.

The "move to a pose" law (Aicardi, Casalino, Bicchi and Balestrino 1995; Astolfi 1999; in
PythonRobotics' ``move_to_pose`` and Corke's *Robotics, Vision and Control*) on epihome's
state, for comparisons with the published law (:class:`~epihome.control.law.PolarLaw`).

PythonRobotics' frame is the plane with the robot heading ``theta`` from its ``X`` axis and the
goal at the origin, heading 0. In epihome's frame (``x`` lateral, ``z`` the goal camera's axis,
forward ``(-sin phi, cos phi)``) that is ``X = z``, ``Y = -x``, ``theta = phi``, and with
``psi = atan2(-x, z)`` (the robot's bearing) and ``alpha = phi - psi``::

    a    = atan2(-Y, -X) - theta = pi - alpha      (the goal's direction from the heading)
    b    = theta_goal - theta - a = alpha - phi - pi = -(psi + pi)
    v    = k_rho rho,   reversed (v = -k_rho rho) while |a| > pi / 2
    omega = k_alpha a + k_beta b

with ``a`` and ``b`` wrapped to ``[-pi, pi)``. Astolfi's conditions for (strong) local
stability of the forward law: ``k_rho > 0``, ``k_beta < 0``, ``k_alpha + 5/3 k_beta - 2/pi
k_rho > 0``; :class:`AicardiGains` refuses gains that fail them. PythonRobotics uses
``(k_rho, k_alpha, k_beta) = (9, 15, -3)`` at 100 Hz; the defaults here keep the published
law's ``k_rho`` (0.03 1/s) and its ``k_alpha`` (0.2), with ``k_beta = -k_phi`` (-0.1), which
meets the conditions (0.014 > 0). The law has no ``alpha*``: the reversal at ``|a| > pi/2``
is PythonRobotics' (it flips ``v`` and keeps the angles, so the stability conditions above
are the forward law's only).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from epihome.control.law import Gains, Saturation
from epihome.errors import InvalidParameterError

TWO_PI = 2.0 * math.pi


def _wrap(a: NDArray) -> NDArray:
    return np.mod(a + np.pi, TWO_PI) - np.pi


@dataclass(frozen=True)
class AicardiGains:
    """Gains of :class:`AicardiLaw` (1/s): ``k_rho > 0``, ``k_beta < 0`` and Astolfi's
    ``k_alpha + 5/3 k_beta - 2/pi k_rho > 0``."""

    k_rho: float = 0.03
    k_alpha: float = 0.2
    k_beta: float = -0.1

    def __post_init__(self) -> None:
        for name in ("k_rho", "k_alpha", "k_beta"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise InvalidParameterError(
                    f"AicardiGains.{name} must be a finite number, got {v!r}"
                )
        if not (self.k_rho > 0 and self.k_beta < 0):
            raise InvalidParameterError(
                f"AicardiGains need k_rho > 0 and k_beta < 0, got k_rho={self.k_rho}, "
                f"k_beta={self.k_beta}; e.g. AicardiGains(0.03, 0.2, -0.1)"
            )
        margin = self.margin
        if not margin > 0:
            raise InvalidParameterError(
                f"AicardiGains fail Astolfi's condition k_alpha + 5/3 k_beta - 2/pi k_rho > 0 "
                f"({margin:.4g}); raise k_alpha, e.g. to {self.k_alpha - margin + 0.01:.3g}"
            )

    @property
    def margin(self) -> float:
        """``k_alpha + 5/3 k_beta - 2/pi k_rho`` (1/s): positive for strong stability."""
        return self.k_alpha + 5.0 / 3.0 * self.k_beta - 2.0 / math.pi * self.k_rho

    @classmethod
    def from_gains(cls, g: Gains) -> AicardiGains:
        """``(k_rho, k_alpha, -k_phi)`` of epihome's :class:`~epihome.control.law.Gains`."""
        return cls(g.k_rho, g.k_alpha, -g.k_phi)


@dataclass(frozen=True)
class AicardiLaw:
    """``(v, omega)`` of the Astolfi / Aicardi law from epihome's ``(rho, alpha, phi)`` (see
    the module docstring). Called as :class:`~epihome.control.law.PolarLaw` is; ``alpha_star``
    is accepted and not used."""

    gains: AicardiGains = AicardiGains()
    saturation: Saturation | None = None

    def __call__(
        self, rho: ArrayLike, alpha: ArrayLike, phi: ArrayLike, alpha_star: ArrayLike = 0.0
    ) -> tuple[NDArray, NDArray]:
        g = self.gains
        rho = np.asarray(rho, dtype=float)
        alpha = np.asarray(alpha, dtype=float)
        phi = np.asarray(phi, dtype=float)
        a = _wrap(np.pi - alpha)
        b = _wrap(alpha - phi - np.pi)
        v = g.k_rho * rho
        v = np.where(np.abs(a) > np.pi / 2, -v, v)
        omega = g.k_alpha * a + g.k_beta * b
        if self.saturation is not None:
            return self.saturation.apply(v, omega)
        return v, omega

    def from_pose(self, x: NDArray, z: NDArray, phi: NDArray) -> tuple[NDArray, NDArray]:
        """The law at poses ``(x, z, phi)`` (m, m, rad; arrays of one shape)."""
        psi = np.arctan2(-x, z)
        return self(np.hypot(x, z), phi - psi, phi)


__all__ = ["AicardiGains", "AicardiLaw"]
