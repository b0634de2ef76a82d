"""Terminal phase (beyond the published scheme): stop translating, align the heading.

Near the target ``alpha = phi - psi`` is unobservable (``psi`` is the bearing of a position
that is inside its own uncertainty), so ``omega = -k_alpha (alpha - alpha*) + ...`` turns image
noise into heading wander (docs/method.md section 11). ``phi`` itself stays accurate. The terminal
phase therefore replaces the law, once the robot is *confidently* at the target, by::

    v = 0,    omega = -k_align * phi

Entry: ``rho_hat < r_enter = max(min_radius_m, n_sigma * sigma_pos_m)`` for ``confirm_steps``
consecutive steps (a single noisy sample cannot trigger it). Exit (hysteresis): ``rho_hat >
exit_factor * r_enter`` for ``confirm_steps`` consecutive steps too (the estimate moved away:
resume the law). One noisy sample used to: 1.7 mm against a 1.5 mm exit radius, with a 10 px
principal-point error, handed the law back its unobservable bearing for one frame, which asked
for 0.60 rad/s (0.14 after the acceleration limit, against 0.03 for the true law's peak).
Arrival: in the terminal phase with ``|phi| < arrive_heading_rad`` for ``confirm_steps`` steps;
the command is then zero.

``k_align`` (1/s): :meth:`for_gains` takes the law's own in-place rate, ``k_alpha - k_phi``
(the law's ``omega`` with ``v = 0`` and the bearing ``psi = 0``, so ``alpha = phi``), so the
alignment is no faster than the approach was; a fixed 0.3 1/s turned a 28 deg heading error
at 6 mm from the goal into 0.149 rad/s with the reference gains, 3.8 x the true law's peak.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from epihome.errors import InvalidParameterError

APPROACH = "approach"
ALIGN = "align"
ARRIVED = "arrived"


@dataclass
class TerminalPhase:
    """State machine of the terminal phase (see module docstring); distances in metres."""

    n_sigma: float = 1.0
    min_radius_m: float = 5e-4
    confirm_steps: int = 12
    exit_factor: float = 3.0
    k_align: float = 0.3  # 1/s
    arrive_heading_rad: float = math.radians(0.05)
    mode: str = field(default=APPROACH, init=False)
    _count: int = field(default=0, init=False)
    _out: int = field(default=0, init=False)  # consecutive steps outside the exit radius
    _r_enter: float = field(default=0.0, init=False)

    def __post_init__(self) -> None:
        for name in ("n_sigma", "min_radius_m", "k_align", "arrive_heading_rad"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InvalidParameterError(f"TerminalPhase.{name} must be positive, got {value!r}")
        if self.confirm_steps < 1 or self.exit_factor < 1:
            raise InvalidParameterError("confirm_steps must be >= 1 and exit_factor >= 1")

    @classmethod
    def for_gains(cls, k_rho: float, k_phi: float, k_alpha: float, **kw: float) -> TerminalPhase:
        """The phase for the law with these gains: ``k_align = k_alpha - k_phi``, the law's
        own in-place rate (at least ``k_rho``: gains that fail the local certificate may make
        the difference small or negative)."""
        return cls(k_align=max(k_alpha - k_phi, k_rho), **kw)  # type: ignore[arg-type]

    def reset(self) -> None:
        self.mode, self._count, self._out, self._r_enter = APPROACH, 0, 0, 0.0

    def start_aligned(self, r_enter_m: float | None = None) -> None:
        """Begin in the alignment mode (the robot is known to be at the target position)."""
        self.mode, self._count, self._out = ALIGN, 0, 0
        self._r_enter = self.min_radius_m if r_enter_m is None else r_enter_m

    def __call__(
        self, rho_hat: float, sigma_pos_m: float, phi: float, v: float, omega: float,
        floor_m: float = 0.0, heading_floor_rad: float = 0.0,
    ) -> tuple[float, float, str]:  # fmt: skip
        """Return the command to send and the mode, given the law's ``(v, omega)``.
        ``floor_m`` and ``heading_floor_rad``: the closest the base can place the robot (a
        deadband's quanta, :meth:`~epihome.control.deadband.MinimumSpeed.quanta`), which
        raise the entry radius and the arrival heading (the latter by 25 %, for the noise)."""
        r_enter = max(self.min_radius_m, self.n_sigma * sigma_pos_m, floor_m)
        if self.mode == APPROACH:
            self._count = self._count + 1 if rho_hat < r_enter else 0
            if self._count >= self.confirm_steps:
                self.mode, self._count, self._out, self._r_enter = ALIGN, 0, 0, r_enter
        else:
            self._out = self._out + 1 if rho_hat > self.exit_factor * self._r_enter else 0
            if self._out >= self.confirm_steps:
                self.mode, self._count, self._out = APPROACH, 0, 0
        if self.mode == APPROACH:
            return v, omega, self.mode
        if self.mode == ALIGN:
            arrive = max(self.arrive_heading_rad, 1.25 * heading_floor_rad)
            self._count = self._count + 1 if abs(phi) < arrive else 0
            if self._count >= self.confirm_steps:
                self.mode = ARRIVED
        if self.mode == ARRIVED:
            return 0.0, 0.0, self.mode
        return 0.0, -self.k_align * phi, self.mode
