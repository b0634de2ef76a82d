r"""A baseline controller: position-based servoing from ``E_ct`` alone, no virtual target.

Each frame, ``E_ct`` between the current and the target points (the estimator the scheme
uses for ``E_ct0``: the planar two-point solver with the upright one), decomposed with the
cheirality rule into the bearing ``psi``, ``alpha`` and ``phi``
(:func:`~epihome.state.reading.initial_state_from_E_ct`), drives the same polar law through
the same supervisor (limits, admission, stops). ``alpha*`` is chosen from the first frame's
bearing, as the scheme does.

``E_ct`` holds no distance: its translation is known up to scale. The distance is therefore
dead-reckoned from what moved the robot (the command sent, or the measured ``motion``) over
each period, from the last frame's state, by the exact unicycle integration of the simulators
(:func:`~epihome.robot.kinematics.integrate_exact`; to first order ``rho' = cos(alpha) v``,
docs/method.md section 1), from a prior ``rho0_m``: in a sweep the true start distance, as the
published experiments give the true scale to their observer (``true_scale``). With the true
prior and exact odometry this baseline is as well informed about ``rho`` as the scheme with a
converged observer, so what differs is the angles: as the robot nears the goal the baseline
between the views shrinks, the translation of ``E_ct`` drowns in the noise, and with it the
bearing, which is what the virtual target is there to keep (docs/method.md section 6). When
``E_ct`` has no baseline left, the step stops the robot ("estimate failed") and says why.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from epihome.control.law import choose_alpha_star
from epihome.errors import InvalidParameterError
from epihome.estimation import make_estimator
from epihome.pipeline.command import NOT_INITIALIZED, TOO_FEW, Command
from epihome.pipeline.config import E_CT_SOLVER, HomingConfig
from epihome.pipeline.target_servo import TargetServo
from epihome.robot.kinematics import (
    alpha_wrap_low,
    integrate_exact,
    polar_to_cartesian,
    wrap_angle,
)
from epihome.state.reading import initial_state_from_E_ct


@dataclass(frozen=True)
class EctInitialization:
    """The first frame: its state, ``alpha*`` and the distance prior. ``y_ratio`` is 1 and
    ``virtual`` None: there is no virtual target (the simulators read both)."""

    psi0: float
    alpha0: float
    phi0: float
    alpha_star: float
    rho0_m: float
    n_matches: int
    y_ratio: float = 1.0
    virtual: None = None


class EctServoController(TargetServo):
    """Position-based servoing from ``E_ct`` (see the module docstring); a
    :class:`~epihome.pipeline.controller.Controller` on ``(x_c, ids)`` observations."""

    def __init__(self, config: HomingConfig | None = None, rho0_m: float | None = None) -> None:
        super().__init__(config or HomingConfig.ours(terminal_phase=False, state_filter=False))
        if rho0_m is not None and not (math.isfinite(rho0_m) and rho0_m > 0):
            raise InvalidParameterError(f"rho0_m must be a positive distance (m), got {rho0_m!r}")
        c = self.config
        kw: dict[str, Any] = {"threshold": c.threshold_px / c.focal_px}
        if c.solver != "opencv":
            kw["seed"] = c.seed
        self.estimator = make_estimator(E_CT_SOLVER[c.solver], **kw)
        self.rho0_m = rho0_m
        self.init: EctInitialization | None = None
        self.rho_hat = math.nan
        self._t_last: float | None = None
        self._alpha_last = self._phi_last = math.nan

    def initialize(self, x_c: Any, x_t: Any, ids: Any, t: float = 0.0) -> EctInitialization:
        """The target points by id, the first frame's state and ``alpha*``. Raises on failure
        (nothing to servo to)."""
        xc, xt = self._set_target(x_c, x_t, ids, t)
        est = self.estimator(xc, xt)
        st = initial_state_from_E_ct(est.E, xc[est.inliers], xt[est.inliers])
        astar = float(choose_alpha_star(st.psi0, self.config.alpha_star))
        alpha0 = float(wrap_angle(st.alpha0, alpha_wrap_low(astar)))  # alpha*'s interval
        self.rho_hat = 1.0 if self.rho0_m is None else float(self.rho0_m)
        self._t_last, self._alpha_last, self._phi_last = float(t), alpha0, float(st.phi0)
        self.init = EctInitialization(float(st.psi0), alpha0, float(st.phi0), astar,
                                      self.rho_hat, len(xc))  # fmt: skip
        return self.init

    def _step(self, observation: Any, t: float, motion: tuple[float, float] | None) -> Command:
        sup = self.supervisor
        if self.init is None or self._t_last is None:
            return sup.stop(NOT_INITIALIZED, "call initialize() first", t=t)
        xc, xt = self._pairs(observation)
        need = self.estimator.min_points
        # the distance, dead-reckoned over the last period from the last state and what moved
        # the robot (exact unicycle integration, as the simulators move it)
        v_w = motion if motion is not None else sup.sent
        if t > self._t_last:
            pose = polar_to_cartesian([self.rho_hat, self._alpha_last, self._phi_last])
            moved = integrate_exact(pose, v_w[0], v_w[1], t - self._t_last)
            self.rho_hat = float(math.hypot(moved[0], moved[1]))
            self._t_last = t
        if len(xc) < need:
            return sup.stop(TOO_FEW, f"{len(xc)} current/target pairs, fewer than {need}", t=t)
        est = self.estimator(xc, xt)
        astar = self.init.alpha_star
        st = initial_state_from_E_ct(est.E, xc[est.inliers], xt[est.inliers], alpha_star=astar)
        self._alpha_last, self._phi_last = float(st.alpha0), float(st.phi0)
        v, omega = self.law(self.rho_hat, st.alpha0, st.phi0, astar)
        return sup.send(
            float(v), float(omega), t, rho_hat=self.rho_hat, alpha=float(st.alpha0),
            phi=float(st.phi0), psi=float(st.psi0), n_correspondences=len(xc),
            n_inliers=int(np.count_nonzero(est.inliers)),
        )  # fmt: skip


__all__ = ["EctInitialization", "EctServoController"]
