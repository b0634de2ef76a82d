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

from epihome.closing import Closing
from epihome.control.law import PolarLaw, choose_alpha_star
from epihome.control.limits import CommandLimiter
from epihome.errors import InvalidParameterError
from epihome.estimation import make_estimator
from epihome.pipeline.command import NOT_INITIALIZED, TOO_FEW, Command
from epihome.pipeline.config import E_CT_SOLVER, HomingConfig
from epihome.pipeline.controller import History
from epihome.pipeline.inputs import as_ids, as_points
from epihome.pipeline.supervisor import Supervisor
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


class EctServoController(Closing):
    """Position-based servoing from ``E_ct`` (see the module docstring); a
    :class:`~epihome.pipeline.controller.Controller` on ``(x_c, ids)`` observations."""

    def __init__(self, config: HomingConfig | None = None, rho0_m: float | None = None) -> None:
        self.config = config or HomingConfig.ours(terminal_phase=False, state_filter=False)
        if rho0_m is not None and not (math.isfinite(rho0_m) and rho0_m > 0):
            raise InvalidParameterError(f"rho0_m must be a positive distance (m), got {rho0_m!r}")
        c = self.config
        kw: dict[str, Any] = {"threshold": c.threshold_px / c.focal_px}
        if c.solver != "opencv":
            kw["seed"] = c.seed
        self.estimator = make_estimator(E_CT_SOLVER[c.solver], **kw)
        self.law = PolarLaw(c.gains, c.saturation)
        limiter = CommandLimiter(c.limits) if c.limits is not None else None
        self.supervisor = Supervisor(c.max_gap_s, limiter, None)
        self.rho0_m = rho0_m
        self.history = History()
        self.last_frame = None
        self.init: EctInitialization | None = None
        self._ids = np.empty(0, dtype=np.int64)
        self._x_t = np.empty((0, 3))
        self.rho_hat = math.nan
        self._t_last: float | None = None
        self._alpha_last = self._phi_last = math.nan

    @property
    def closed(self) -> bool:
        return self.supervisor.closed

    def close(self) -> None:
        self.supervisor.close()

    def note_stop(self, t: float | None = None) -> None:
        self.supervisor.note_stop(t)

    def _pairs(self, x_c: np.ndarray, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The current points that have a target partner, and their partners (by id)."""
        if not len(self._ids):
            return x_c[:0], self._x_t[:0]
        pos = np.minimum(np.searchsorted(self._ids, ids), len(self._ids) - 1)
        keep = self._ids[pos] == ids
        return x_c[keep], self._x_t[pos[keep]]

    def initialize(self, x_c: Any, x_t: Any, ids: Any, t: float = 0.0) -> EctInitialization:
        """The target points by id, the first frame's state and ``alpha*``. Raises on failure
        (nothing to servo to)."""
        xc, xt = as_points(x_c, "x_c"), as_points(x_t, "x_t")
        ids = as_ids(ids, len(xc), "ids")
        order = np.argsort(ids)
        self._ids, self._x_t = ids[order], xt[order]  # sorted by id, for _pairs
        est = self.estimator(xc, xt)
        st = initial_state_from_E_ct(est.E, xc[est.inliers], xt[est.inliers])
        astar = float(choose_alpha_star(st.psi0, self.config.alpha_star))
        alpha0 = float(wrap_angle(st.alpha0, alpha_wrap_low(astar)))  # alpha*'s interval
        self.rho_hat = 1.0 if self.rho0_m is None else float(self.rho0_m)
        self._t_last, self._alpha_last, self._phi_last = float(t), alpha0, float(st.phi0)
        self.supervisor.reset(t)
        self.history.clear()
        self.init = EctInitialization(float(st.psi0), alpha0, float(st.phi0), astar,
                                      self.rho_hat, len(xc))  # fmt: skip
        return self.init

    def step(
        self, observation: Any, t: float, motion: tuple[float, float] | None = None,
        gap_s: float | None = None,
    ) -> Command:  # fmt: skip
        """One frame at time ``t`` (s) -> command; never raises (``status`` says why a
        command is zero). ``motion``: the measured ``(v, omega)`` since the last frame, used
        for the distance instead of the command sent."""
        sup = self.supervisor
        cmd = sup.admit(t, gap_s)
        if cmd is None:
            try:
                cmd = self._step(observation, float(t), motion)
            except Exception as exc:  # noqa: BLE001 (the robot gets a stop and the reason)
                cmd = sup.failure(exc, t)
        self.history.append(t, cmd)
        return cmd

    def _step(self, observation: Any, t: float, motion: tuple[float, float] | None) -> Command:
        sup = self.supervisor
        if self.init is None or self._t_last is None:
            return sup.stop(NOT_INITIALIZED, "call initialize() first", t=t)
        x_c, ids = observation
        xc = as_points(x_c, "x_c")
        xc, xt = self._pairs(xc, as_ids(ids, len(xc), "ids"))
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
