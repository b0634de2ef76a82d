r"""Minimum-speed strategy: reach the goal on a base that does not move below a minimum.

The law's ``v = k_rho rho cos(alpha)`` decays exponentially near the goal. A base with a
deadband ``v_min`` (:class:`~epihome.control.limits.RobotLimits`) ignores it once it falls
below ``v_min``, so the robot stops ``v_min / k_rho`` short: 0.42 m at 4x the reference gains
with ``v_min = 0.05`` m/s. This strategy sits between the law (and the terminal phase) and the
limits. Each step it replaces a command the base would not execute by one it will, or by zero:

- **Approach, ``v``.** A non-zero ``|v| < v_min`` becomes ``v_min`` with the law's sign while
  the distance along the heading, ``rho_hat |cos(alpha)|``, is more than half of one period's
  minimum travel, ``v_min dt / 2``. Moving then brings the robot closer than standing still,
  and it overshoots by at most one period's travel. Below that distance ``v`` is 0.
- **Approach, ``omega``.** A non-zero ``|omega| < omega_min`` is rounded to the nearest
  rotation the base can make over the period: ``omega_min`` with its sign if
  ``|omega| >= omega_min / 2``, else 0.
- **Alignment (the terminal phase).** ``omega = -k_align phi`` below ``omega_min`` becomes
  ``omega_min`` towards ``phi = 0`` while ``|phi| > omega_min dt / 2``, else 0. The heading
  therefore ends within half a period's minimum turn, and never overshoots by more than one
  period's turn.
- **The terminal phase's radii** (:meth:`quanta`). The base cannot place the robot closer
  than one period's minimum travel, ``v_min dt``, or align it closer than ``omega_min dt /
  2``. The phase's entry radius and arrival heading are raised to at least these, or the
  robot would stand still short of an arrival it can never reach.

``dt`` is the interval between the last two steps, which is the control period.

At 12 Hz, ``omega_min = 0.1`` rad/s turns the robot by 0.48 deg a period, so the heading ends
within 0.24 deg. A heading finer than that needs a faster command rate: 0.14 deg at 20 Hz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from epihome.control.terminal import ALIGN, APPROACH, ARRIVED
from epihome.errors import InvalidParameterError


@dataclass
class MinimumSpeed:
    """The minimum-speed strategy for a base with a deadband (module docstring)."""

    v_min: float
    omega_min: float
    _t: float = field(default=math.nan, init=False)
    dt: float = field(default=math.nan, init=False)  # s, the last step's period

    def __post_init__(self) -> None:
        for name in ("v_min", "omega_min"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise InvalidParameterError(f"MinimumSpeed.{name} must be >= 0, got {value!r}")

    def reset(self) -> None:
        self._t, self.dt = math.nan, math.nan

    def tick(self, t: float) -> None:
        """A step at ``t`` (s): the period is the interval since the last one."""
        if math.isfinite(self._t) and t > self._t:
            self.dt = t - self._t
        self._t = t

    def quanta(self) -> tuple[float, float]:
        """``(v_min dt m, omega_min dt / 2 rad)``: how close the base can bring the robot to
        the goal's position and heading (0 before the second step)."""
        dt = self.dt if math.isfinite(self.dt) else 0.0
        return self.v_min * dt, 0.5 * self.omega_min * dt

    def __call__(
        self, v: float, omega: float, rho_hat: float, alpha: float, phi: float, mode: str
    ) -> tuple[float, float]:
        """The command the base will execute for the law's (or the terminal phase's)
        ``(v, omega)`` in ``mode``, given the state estimate."""
        if mode == ARRIVED:
            return 0.0, 0.0
        dt = self.dt if math.isfinite(self.dt) else 0.0
        if mode == ALIGN:
            v = 0.0
            if 0.0 < abs(omega) < self.omega_min:
                omega = (math.copysign(self.omega_min, -phi)
                         if abs(phi) > 0.5 * self.omega_min * dt else 0.0)  # fmt: skip
            return v, omega
        if mode != APPROACH:
            return v, omega
        if 0.0 < abs(v) < self.v_min:
            ahead = rho_hat * abs(math.cos(alpha))
            v = math.copysign(self.v_min, v) if ahead > 0.5 * self.v_min * dt else 0.0
        if 0.0 < abs(omega) < self.omega_min:
            omega = (
                math.copysign(self.omega_min, omega) if abs(omega) >= 0.5 * self.omega_min else 0.0
            )
        return v, omega


__all__ = ["MinimumSpeed"]
