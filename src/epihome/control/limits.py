r"""Command limits for a real robot: speed bounds and a slew-rate (acceleration) limit.

Whatever the law and the estimators produce, the command that leaves a controller passes
through :class:`CommandLimiter` (on by default in both controllers; ``HomingConfig.limits``).
Given the law's ``(v, omega)`` at time ``t_k`` and the command sent at ``t_{k-1}``:

1. a non-finite command is replaced by zero (and said so);
2. *speed*: ``(v, omega)`` is scaled by ``s = min(1, v_max / |v|, omega_max / |omega|)``, which
   keeps the curvature ``omega / v`` (the path) and only slows the robot along it;
3. *slew rate*: the change from the previous command is scaled by
   ``r = min(1, a_max dt / |dv|, alpha_max dt / |domega|)`` with ``dt = t_k - t_{k-1}`` capped
   at ``max_dt_s``, i.e. the command moves along the straight line from the previous one
   towards the requested one as far as the accelerations allow.

4. *deadband* (``v_min``, ``omega_min`` > 0: a base that does not move below them): a slewed
   command inside the deadband, ``0 < |v| < v_min``, is one the base ignores, so it becomes
   ``v_min`` towards the request (the step up exceeds the acceleration bound by less than
   ``v_min``: the base jumps to its minimum anyway), or 0 when the request is 0. Without it, a
   ramp through the deadband loses a period to each crossing, which the estimators take for
   motion. (:mod:`epihome.control.deadband` keeps the law's requests out of the deadband.)

A stop (zero command on any doubt: a fault, a refused input) is **not** rate-limited: it is
sent at once, and the next command ramps up from zero. Step 3 after step 2 keeps both bounds:
the result lies on the segment between two commands inside the speed box.

Defaults (:meth:`RobotLimits.p3dx`): a Pioneer P3-DX with the factory settings of its ARIA
driver, 0.75 m/s, 100 deg/s, 0.3 m/s^2, 100 deg/s^2 (below the robot's 1.2 m/s and 300 deg/s
hardware maxima). For another robot, take the velocity and acceleration limits of its base
driver (ROS 2: the ``max_velocity`` / ``max_accel`` of ``nav2_velocity_smoother``, or the
``diff_drive_controller`` ``linear.x`` / ``angular.z`` limits).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

from epihome.errors import InvalidParameterError
from epihome.robot.base import check_minimums


@dataclass(frozen=True)
class RobotLimits:
    """Velocity (m/s, rad/s) and acceleration (m/s^2, rad/s^2) bounds of the robot's base."""

    v_max: float = 0.75
    omega_max: float = math.radians(100.0)
    a_max: float = 0.3
    alpha_max: float = math.radians(100.0)
    #: longest interval (s) over which one slew step may accumulate acceleration: a command
    #: after a long silence still ramps from the previous one instead of jumping
    max_dt_s: float = 0.25
    #: the base's deadband (m/s, rad/s): it does not move below these (its firmware minimum);
    #: 0: it executes any command. Non-zero turns on the minimum-speed strategy near the goal
    #: (epihome.control.deadband)
    v_min: float = 0.0
    omega_min: float = 0.0

    def __post_init__(self) -> None:
        check_minimums(self)
        if self.v_min >= self.v_max or self.omega_min >= self.omega_max:
            raise InvalidParameterError(
                f"RobotLimits: the minimum speeds ({self.v_min:g} m/s, {self.omega_min:g} rad/s) "
                f"must be below the maximums ({self.v_max:g} m/s, {self.omega_max:g} rad/s)"
            )
        for name in ("v_max", "omega_max", "a_max", "alpha_max", "max_dt_s"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise InvalidParameterError(f"RobotLimits.{name} must be a number, got {value!r}")
            if math.isnan(value) or value <= 0:
                raise InvalidParameterError(
                    f"RobotLimits.{name} must be positive (inf for no limit), got {value!r}; "
                    "e.g. RobotLimits.p3dx() or RobotLimits(v_max=0.5, omega_max=1.0, "
                    "a_max=0.5, alpha_max=2.0)"
                )
            object.__setattr__(self, name, float(value))
        if math.isinf(self.max_dt_s):
            raise InvalidParameterError("RobotLimits.max_dt_s must be finite (s)")

    @classmethod
    def p3dx(cls) -> RobotLimits:
        """Pioneer P3-DX, ARIA defaults: 0.75 m/s, 100 deg/s, 0.3 m/s^2, 100 deg/s^2."""
        return cls()

    @classmethod
    def parse(cls, text: str) -> RobotLimits | None:
        """``"p3dx"``, ``"none"`` (no limits: ``None``) or ``"V,W,A,ALPHA"`` (m/s, deg/s,
        m/s^2, deg/s^2), as the command line takes them."""
        key = text.strip().lower()
        if key == "p3dx":
            return cls.p3dx()
        if key == "none":
            return None
        try:
            v, w, a, al = (float(p) for p in key.split(","))
        except ValueError:
            raise InvalidParameterError(
                f"limits {text!r}: expected 'p3dx', 'none' or V,W,A,ALPHA (m/s, deg/s, m/s^2, "
                "deg/s^2), e.g. 0.5,90,0.5,180"
            ) from None
        return cls(v, math.radians(w), a, math.radians(al))

    def with_deadband(self, v_min: float, omega_min: float) -> RobotLimits:
        """These limits on a base with a deadband (m/s, rad/s)."""
        return dataclasses.replace(self, v_min=v_min, omega_min=omega_min)

    @property
    def has_deadband(self) -> bool:
        return self.v_min > 0.0 or self.omega_min > 0.0

    def describe(self) -> str:
        dead = ""
        if self.has_deadband:
            dead = (f", deadband |v| >= {self.v_min:g} m/s, |omega| >= "
                    f"{math.degrees(self.omega_min):g} deg/s")  # fmt: skip
        return (
            f"|v| <= {self.v_max:g} m/s, |omega| <= {math.degrees(self.omega_max):g} deg/s, "
            f"|dv/dt| <= {self.a_max:g} m/s^2, |domega/dt| <= "
            f"{math.degrees(self.alpha_max):g} deg/s^2{dead}"
        )


def _through_deadband(x: float, requested: float, minimum: float) -> float:
    """A slewed ``x`` inside the deadband ``0 < |x| < minimum``: the minimum towards the
    request, or 0 when the request is 0 or below the minimum itself."""
    if not 0.0 < abs(x) < minimum:
        return x
    return math.copysign(minimum, requested) if abs(requested) >= minimum else 0.0


def parse_deadband(value: object) -> tuple[float, ...]:
    """``"V_MIN,OMEGA_MIN_DEG"`` (or a list of them; a third number is the simulated base's
    breakaway factor) -> ``(v_min m/s, omega_min rad/s[, breakaway])``."""
    parts = value if isinstance(value, list | tuple) else str(value).split(",")
    try:
        nums = [float(p) for p in parts]
    except (TypeError, ValueError):
        nums = []
    if len(nums) not in (2, 3) or not all(math.isfinite(n) and n >= 0 for n in nums):
        raise InvalidParameterError(
            f"deadband {value!r}: expected V_MIN,OMEGA_MIN_DEG (m/s, deg/s, >= 0), e.g. "
            "0.05,5.7 for a base that does not move below 0.05 m/s and 5.7 deg/s"
        )
    return (nums[0], math.radians(nums[1]), *nums[2:])


@dataclass(frozen=True)
class LimitedCommand:
    """What :meth:`CommandLimiter.limit` returns: the command to send and why it differs."""

    v: float
    omega: float
    limited: bool  # the command differs from the law's
    reason: str  # "" or what limited it ("speed", "acceleration", "non-finite")


@dataclass
class CommandLimiter:
    """Applies :class:`RobotLimits` to a stream of commands (see the module docstring)."""

    limits: RobotLimits = field(default_factory=RobotLimits.p3dx)
    _v: float = field(default=0.0, init=False)
    _omega: float = field(default=0.0, init=False)
    _t: float | None = field(default=None, init=False)

    def reset(self, t: float | None = None) -> None:
        """The robot is at rest at time ``t`` (s)."""
        self._v, self._omega, self._t = 0.0, 0.0, t

    def stop(self, t: float | None = None) -> None:
        """A zero command was sent (at once, not rate-limited) at ``t`` (None: unknown)."""
        self._v, self._omega = 0.0, 0.0
        if t is not None and math.isfinite(t):
            self._t = t

    def limit(self, v: float, omega: float, t: float) -> LimitedCommand:
        """The command to send at time ``t`` (s) for the law's ``(v, omega)``."""
        lim = self.limits
        reasons = []
        if not (math.isfinite(v) and math.isfinite(omega)):
            self.stop(t)
            return LimitedCommand(0.0, 0.0, True, f"non-finite command ({v!r}, {omega!r})")
        s = 1.0
        if abs(v) > lim.v_max:
            s = lim.v_max / abs(v)
        if abs(omega) > lim.omega_max:
            s = min(s, lim.omega_max / abs(omega))
        if s < 1.0:
            v, omega = v * s, omega * s
            reasons.append("speed")
        dt = lim.max_dt_s if self._t is None else min(max(t - self._t, 0.0), lim.max_dt_s)
        dv, dw = v - self._v, omega - self._omega
        r = 1.0
        if abs(dv) > lim.a_max * dt:
            r = lim.a_max * dt / abs(dv)
        if abs(dw) > lim.alpha_max * dt:
            r = min(r, lim.alpha_max * dt / abs(dw))
        if r < 1.0:
            v, omega = self._v + r * dv, self._omega + r * dw
            reasons.append("acceleration")
        if lim.has_deadband:  # a ramp through the deadband: the base executes 0 or the minimum
            v_req, w_req = v + (1.0 - r) * dv, omega + (1.0 - r) * dw  # the speed-bounded request
            v, omega = (
                _through_deadband(v, v_req, lim.v_min),
                _through_deadband(omega, w_req, lim.omega_min),
            )
        self._v, self._omega, self._t = v, omega, t
        return LimitedCommand(v, omega, bool(reasons), "+".join(reasons))


__all__ = ["CommandLimiter", "LimitedCommand", "RobotLimits", "parse_deadband"]
