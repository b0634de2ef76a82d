r"""A simulated base with a motor deadband and static friction.

A real base does not execute every command. Its firmware ignores speeds below a minimum (the
deadband), and from rest the wheels need more than that to break away (static friction).
The law's ``v`` decays exponentially near the goal, so a base like this stops the robot short
of it. A mower raised its minimum linear speed from 0.05 to 0.13 m/s to stop ending 5-15 cm
short.

Model, per axis (``v`` with ``v_min``, ``omega`` with ``omega_min``):

- at rest, the axis moves only for ``|command| >= breakaway * minimum`` (``breakaway >= 1``);
- moving, it keeps moving for ``|command| >= minimum``, and stops below it;
- when it moves, it moves at the command (the firmware's speed loop holds it).

``BaseModel()`` (both minimums 0) executes every command. The model is vectorized over robots,
like :class:`~epihome.robot.kinematics.UnicycleBatch`: :meth:`BaseModel.apply` takes arrays and
the per-robot "moving" flags of the last period.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from epihome.errors import InvalidParameterError


def check_minimums(obj: object) -> None:
    """``obj.v_min`` and ``obj.omega_min`` are numbers >= 0 (0: no deadband), made floats
    (``obj`` a frozen dataclass: :class:`BaseModel`, ``RobotLimits``)."""
    for name in ("v_min", "omega_min"):
        value = getattr(obj, name)
        cls = type(obj).__name__
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise InvalidParameterError(f"{cls}.{name} must be a number, got {value!r}")
        if not (math.isfinite(value) and value >= 0):
            raise InvalidParameterError(
                f"{cls}.{name} must be >= 0 and finite (0: no deadband), got {value!r}"
            )
        object.__setattr__(obj, name, float(value))


@dataclass(frozen=True)
class BaseModel:
    """Deadband (``v_min`` m/s, ``omega_min`` rad/s) and static friction (``breakaway``, a
    factor on the minimums from rest) of a simulated base (module docstring)."""

    v_min: float = 0.0
    omega_min: float = 0.0
    breakaway: float = 1.0

    def __post_init__(self) -> None:
        check_minimums(self)
        b = self.breakaway
        if (
            isinstance(b, bool)
            or not isinstance(b, int | float)
            or not (math.isfinite(b) and b >= 1)
        ):
            raise InvalidParameterError(
                f"BaseModel.breakaway must be a factor >= 1 (1: no static friction), got {b!r}"
            )

    @property
    def ideal(self) -> bool:
        """True when every command is executed (no deadband)."""
        return self.v_min == 0.0 and self.omega_min == 0.0

    def apply(
        self, v: ArrayLike, omega: ArrayLike, moving_v: ArrayLike, moving_omega: ArrayLike
    ) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """What the base does with the commands ``(v, omega)``, given whether each axis was
        moving over the last period: ``(v, omega, moving_v, moving_omega)`` executed."""
        v_out, mv = _axis(np.asarray(v, dtype=float), np.asarray(moving_v, dtype=bool),
                          self.v_min, self.breakaway)  # fmt: skip
        w_out, mw = _axis(np.asarray(omega, dtype=float), np.asarray(moving_omega, dtype=bool),
                          self.omega_min, self.breakaway)  # fmt: skip
        return v_out, w_out, mv, mw


class SimulatedBase:
    """One robot's base over time: ``base(v, omega) -> (v, omega)`` executed this period,
    remembering whether each axis moves (static friction)."""

    def __init__(self, model: BaseModel | None = None) -> None:
        self.model = model or BaseModel()
        self._moving = (np.zeros(1, dtype=bool), np.zeros(1, dtype=bool))

    def __call__(self, v: float, omega: float) -> tuple[float, float]:
        if self.model.ideal:
            return v, omega
        vo, wo, mv, mw = self.model.apply([v], [omega], *self._moving)
        self._moving = (mv, mw)
        return float(vo[0]), float(wo[0])


def _axis(
    cmd: NDArray, moving: NDArray, minimum: float, breakaway: float
) -> tuple[NDArray, NDArray]:
    need = np.where(moving, minimum, breakaway * minimum)
    go = (np.abs(cmd) >= need) & (cmd != 0.0)
    return np.where(go, cmd, 0.0), go


__all__ = ["BaseModel", "SimulatedBase", "check_minimums"]
