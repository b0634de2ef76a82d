"""Stage 3, modes: the law, and what takes over from it near the goal.

- *approach*: the polar law ``(v, omega)`` on ``(rho_hat, alpha, phi)``
  (docs/method.md section 2);
- *terminal* (epihome's scheme): inside its own uncertainty the robot stops translating and
  aligns ``phi`` in place (:class:`~epihome.control.terminal.TerminalPhase`);
- *align on the view*: a bearing lost near the goal (inside a calibration bias) hands over to
  the in-place alignment when the image already matches the target view;
- *arrived*: vouched by the image (:meth:`Modes.confirm_arrival`);
- *at the goal from the start*: no baseline; the heading read from the image is aligned
  (:meth:`Modes.at_goal`);
- *a base with a deadband* (``RobotLimits.v_min`` / ``omega_min``): whatever the mode, the
  command is one the base executes, or zero (:class:`~epihome.control.deadband.MinimumSpeed`).

Each call returns the law's command before the limits; the supervisor sends it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from numpy.typing import NDArray

from epihome.control.aicardi import AicardiLaw
from epihome.control.deadband import MinimumSpeed
from epihome.control.law import PolarLaw
from epihome.control.terminal import APPROACH, ARRIVED, TerminalPhase
from epihome.pipeline.command import NO_BASELINE, NOT_INITIALIZED, OK, TOO_FEW, UNCONFIRMED
from epihome.pipeline.geometry import TargetGeometry
from epihome.state.filter import FilteredState

#: Near the goal (rho / Y below NEAR_RHO_BAR) a bearing this far from alpha* means the position
#: is inside its own (calibration) bias: align on the image (see ``Modes._align_on_view``).
NEAR_RHO_BAR = 0.1
BEARING_LOST_RAD = math.radians(20.0)
#: The arrival check's bound on the heading read from the image (rad): the terminal phase
#: already aligns ``phi`` to 0.05 deg; the image must agree within this.
ARRIVE_CHECK_HEADING_RAD = math.radians(1.0)


@dataclass(frozen=True)
class Decision:
    """A mode's verdict: send ``(v, omega)`` with ``status`` (``stop`` False), or stop."""

    stop: bool
    status: str
    message: str
    v: float = 0.0
    omega: float = 0.0
    fields: dict[str, Any] = field(default_factory=dict)


class Modes:
    """The law and the terminal behaviour (see the module docstring)."""

    def __init__(
        self, law: PolarLaw | AicardiLaw, terminal: TerminalPhase | None,
        geometry: TargetGeometry,
        match_px: float, focal_px: float, minimum: MinimumSpeed | None = None,
    ) -> None:  # fmt: skip
        self.law = law
        self.terminal = terminal
        #: the minimum-speed strategy of a base with a deadband (None: none)
        self.minimum = minimum
        self.geometry = geometry
        self.match_px = match_px
        self.focal_px = focal_px
        self._view_aligned = False  # the terminal alignment was entered on the image

    def reset(self) -> None:
        if self.terminal is not None:
            self.terminal.reset()
        if self.minimum is not None:
            self.minimum.reset()
        self._view_aligned = False

    def tick(self, t: float) -> None:
        """A control step at ``t`` (s): the minimum-speed strategy's period."""
        if self.minimum is not None:
            self.minimum.tick(t)

    def restart(self) -> None:
        """After a refused timestamp: the terminal phase starts over (the view flag stays)."""
        if self.terminal is not None:
            self.terminal.reset()

    def start_at_goal(self) -> None:
        if self.terminal is not None:
            self.terminal.start_aligned()

    def command(
        self, rho_hat: float, alpha: float, phi: float, f: FilteredState | None
    ) -> tuple[float, float, str, str]:
        """The law, then the terminal phase: ``(v, omega, mode, status)`` (before limits)."""
        v, omega = self.law(rho_hat, alpha, phi, self.geometry.alpha_star)
        v, omega = float(v), float(omega)
        mode, status = APPROACH, OK
        quanta = self.minimum.quanta() if self.minimum is not None else (0.0, 0.0)
        if self.terminal is not None:
            # "inside its own uncertainty": the online per-frame position noise (which bounds
            # the heading-coupled bias of the transfer), not the filter's smaller sigma
            sigma = f.sigma_meas_m if f is not None and f.sigma_meas_m == f.sigma_meas_m else 0.0
            v, omega, mode = self.terminal(rho_hat, sigma, phi, v, omega, *quanta)
            status = ARRIVED if mode == ARRIVED else OK
        if self.minimum is not None:  # what a base with a deadband will execute
            v, omega = self.minimum(v, omega, rho_hat, alpha, phi, mode)
        return v, omega, mode, status

    def approach(
        self, x_c: NDArray, ids: NDArray, rho_bar: float, rho_hat: float, alpha: float,
        phi: float, f: FilteredState | None,
    ) -> tuple[float, float, str, str]:  # fmt: skip
        """:meth:`command` on a measured state, with the hand-over to the view alignment."""
        mode_before = None
        if self.terminal is not None:
            self._align_on_view(x_c, ids, rho_bar, alpha)
            mode_before = self.terminal.mode
        v, omega, mode, status = self.command(rho_hat, alpha, phi, f)
        if mode_before not in (None, APPROACH) and mode == APPROACH:
            # the terminal phase let go: not to a law whose bearing is the unobservable one
            # (a 10 px principal-point error: 1.8 mm from the goal alpha was 173 deg off
            # alpha*, and the law asked for 0.60 rad/s)
            self._align_on_view(x_c, ids, rho_bar, alpha)
            if self.terminal is not None and self.terminal.mode != APPROACH:
                v, omega, mode, status = self.command(rho_hat, alpha, phi, f)
        return v, omega, mode, status

    def _align_on_view(self, x_c: NDArray, ids: NDArray, rho_bar: float, alpha: float) -> None:
        """Enter the terminal alignment on the image when the bearing is lost near the goal.

        A calibration error leaves the position estimate a bias its uncertainty does not show;
        inside that bias the bearing ``alpha`` swings and the law turns (``x0`` off by 10 px:
        alpha 179 -> 87 deg in 5 s 1 cm from the goal, the robot turned 140 deg and lost the
        scene). If ``alpha`` is off ``alpha*`` by more than ``BEARING_LOST_RAD`` this close
        (``rho_bar < NEAR_RHO_BAR``) and the view already matches the target view, stop
        translating and align; leave when the view no longer matches (2 x the bound)."""
        term = self.terminal
        assert term is not None
        bound = self.match_px
        if term.mode == APPROACH:
            if rho_bar >= NEAR_RHO_BAR:
                return
            alpha_star = self.geometry.alpha_star
            if abs(math.remainder(alpha - alpha_star, 2 * math.pi)) <= BEARING_LOST_RAD:
                return
            match = self.geometry.view_match(x_c, ids)
            if match is not None and match.offset * self.focal_px <= bound:
                term.start_aligned(r_enter_m=math.inf)  # no exit on the biased rho_hat
                self._view_aligned = True
        elif self._view_aligned and term.mode != ARRIVED:
            match = self.geometry.view_match(x_c, ids)
            if match is None or match.offset * self.focal_px > 2 * bound:
                term.reset()
                self._view_aligned = False

    def confirm_arrival(self, x_c: NDArray, ids: NDArray) -> tuple[str, str, float]:
        """``(status, message, offset px)``: "arrived" only if the image agrees."""
        match = self.geometry.view_match(x_c, ids)
        bound = self.match_px
        if match is None:
            return UNCONFIRMED, "no point with a known target-view position to check", math.nan
        offset = match.offset * self.focal_px
        heading_ok = abs(match.phi) <= ARRIVE_CHECK_HEADING_RAD
        if offset <= bound and heading_ok:
            return ARRIVED, f"the view matches the target view ({offset:.2f} px)", offset
        return UNCONFIRMED, (
            f"the state estimate is at the goal but the image is not: the current points lie "
            f"{offset:.1f} px (median of {match.n_points}) from the target image after "
            f"derotation, heading {math.degrees(match.phi):+.2f} deg (bounds {bound:g} px, "
            f"{math.degrees(ARRIVE_CHECK_HEADING_RAD):g} deg); a calibration (K) or scale "
            "error? the robot is stopped"
        ), offset  # fmt: skip

    def at_goal(self, x_c: NDArray, ids: NDArray) -> Decision:
        """Started at the target position: align the heading read from the image directly."""
        match = self.geometry.view_match(x_c, ids)
        if match is None:
            return Decision(True, TOO_FEW, "no point with a known target-view position")
        offset = match.offset * self.focal_px
        kw = {"phi": match.phi, "rho_bar": 0.0, "rho_hat": 0.0, "view_offset_px": offset,
              "n_correspondences": match.n_points}  # fmt: skip
        if offset > self.match_px:
            return Decision(
                True, NOT_INITIALIZED, f"the view no longer matches the target view "
                f"({offset:.1f} px > {self.match_px:g} px): initialize() again to drive back",
                fields=kw,
            )  # fmt: skip
        why = f"no baseline: the current view is the target view ({offset:.2f} px after derotation)"
        if self.terminal is None:  # the published scheme cannot turn in place
            if abs(match.phi) <= ARRIVE_CHECK_HEADING_RAD:
                return Decision(True, ARRIVED, why, fields={"mode": ARRIVED, **kw})
            return Decision(
                True, NO_BASELINE, f"{why}, turned by {math.degrees(match.phi):+.2f} deg: turn "
                "the robot, or start from a pose with parallax", fields=kw,
            )  # fmt: skip
        quanta = self.minimum.quanta() if self.minimum is not None else (0.0, 0.0)
        v, omega, mode = self.terminal(0.0, 0.0, match.phi, 0.0, 0.0, *quanta)
        if self.minimum is not None:
            v, omega = self.minimum(v, omega, 0.0, 0.0, match.phi, mode)
        status = ARRIVED if mode == ARRIVED else OK
        return Decision(False, status, why, v, omega, {"mode": mode, **kw})
