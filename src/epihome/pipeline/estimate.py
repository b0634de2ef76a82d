"""Stage 2, the state estimate: ``E_cv`` -> ``(rho_bar, alpha, phi)`` -> observer -> filter.

One frame goes through two calls, so that the supervisor's consistency check sits between
them (a frame it refuses reaches neither the observer nor the filter):

- :meth:`StateEstimator.measure`: the robust ``E_cv`` of the current/virtual pairs and its
  reading (docs/method.md section 8); with the state filter and its *prior hypothesis*, the
  model the filter's prediction implies, refined on the same points, when the gate refuses the
  sampled one (near-planar point sets fit two essential matrices);
- :meth:`StateEstimator.update`: the observer's scale ``Y`` (``rho_hat = Y rho_bar``) from the
  commanded motion since the last measurement, then the state filter (EKF on ``(x/Y, z/Y,
  phi)``); a re-initialization that moves the position further than the motion and the
  scale's uncertainty allow is refused (:meth:`jump_refused`).

With no usable measurement, :meth:`coast` runs the filter's prediction for up to ``coast_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from numpy.typing import NDArray

from epihome.errors import DegenerateInputError, NoConsensusError, StateEstimationError
from epihome.estimation.base import EssentialEstimate
from epihome.observer.scale import ScaleObserver
from epihome.pipeline.config import HomingConfig
from epihome.pipeline.inputs import motion_known
from epihome.state.essential import essential_cv
from epihome.state.filter import FilteredState, StateFilter
from epihome.state.reading import CvState, state_from_E_cv

#: What :meth:`StateEstimator.measure` may fail with: a frame without a usable ``E_cv``.
MEASUREMENT_ERRORS = (NoConsensusError, DegenerateInputError, StateEstimationError)


@dataclass(frozen=True)
class Estimate:
    """The state the law runs on (rad, m; NaN sigmas without the state filter)."""

    rho_bar: float
    alpha: float
    phi: float
    psi: float
    rho_hat: float  # m
    sigma_pos_m: float = math.nan
    sigma_phi: float = math.nan


@dataclass
class _Coast:
    """Bookkeeping of a coast: when it began (time of the last measurement), the time the
    filter was last predicted to, and the commanded ``v dt`` / ``omega dt`` summed over the
    coasted periods (m, rad)."""

    since: float | None = None
    t_pred: float = 0.0
    v_dt: float = 0.0
    w_dt: float = 0.0


class StateEstimator:
    """``E_cv`` estimation, reading, scale observer, state filter, prior and coasting."""

    def __init__(
        self, config: HomingConfig, estimator: Any, observer: ScaleObserver,
        state_filter: StateFilter | None,
    ) -> None:  # fmt: skip
        self.config = config
        self.estimator = estimator
        self.observer = observer
        self.filter = state_filter
        self.last_filtered: FilteredState | None = None
        self.n_prior_chosen = 0  # frames whose E_cv came from the prediction, not sampling
        self.scale = 1.0  # Y (m): rho_hat / rho_bar, the observer's scale
        self.alpha_star = 0.0
        self.prev: CvState | None = None
        self._last_t: float | None = None  # of the last state measurement
        self._coast = _Coast()

    def reset(self, t: float) -> None:
        """A new run at time ``t`` (s): nothing measured yet (the scale is kept)."""
        self.prev = None
        self.last_filtered = None
        self._last_t = t
        self._coast = _Coast(t_pred=t)

    def start(self, state0: CvState, alpha_star: float) -> None:
        """The first state, read from the virtual target's ``E_cv0`` (known exactly)."""
        self.prev = state0
        self.alpha_star = alpha_star
        rho_hat0 = self.observer.reset(state0)
        self.scale = rho_hat0 / state0.rho_bar if rho_hat0 > 0 and state0.rho_bar > 0 else 1.0
        if self.filter is not None:
            self.filter.reset(state0.rho_bar, state0.phi, state0.psi)

    @property
    def scale_sigma(self) -> float:
        """1-sigma of the observer's scale (m); NaN where it has none."""
        sigma = getattr(self.observer, "scale_sigma", math.nan)
        return float(sigma) if sigma is not None else math.nan

    @property
    def scale_rel(self) -> float:
        """Relative 1-sigma of the scale in use (``sigma_Y / Y``; the prior's before a fit):
        the filter's prediction of a step driven is that uncertain."""
        sigma = self.scale_sigma
        return sigma / self.scale if math.isfinite(sigma) and self.scale > 0 else 0.0

    def scale_fields(self) -> dict[str, float]:
        """The scale and its sigma as :class:`~epihome.pipeline.command.Command` fields."""
        return {"scale_m": self.scale, "sigma_scale_m": self.scale_sigma}

    # ------------------------------------------------------------------ a measurement
    def measure(
        self, xc: NDArray, xv: NDArray, t: float, sent: tuple[float, float], restart: bool
    ) -> tuple[EssentialEstimate | None, CvState | None, Exception | None]:
        """``(estimate, state, failure)`` of this frame's pairs; ``sent`` the command that
        moved the robot since the last frame."""
        est: EssentialEstimate | None = None
        state: CvState | None = None
        failure: Exception | None = None
        try:
            est = self.estimator(xc, xv)
            state = self._read(est, xc, xv)
        except MEASUREMENT_ERRORS as exc:
            failure = exc
        if self.filter is not None and self.config.prior_hypothesis and not restart:
            est, state = self._against_prediction(xc, xv, est, state, t, sent)
        return est, state, failure

    def update(
        self, state: CvState, t: float, sent: tuple[float, float], restart: bool
    ) -> tuple[Estimate, FilteredState | None, str | None]:
        """Observer, then filter: ``(estimate, filtered, why)``; ``why`` not None: the filter's
        re-initialization jumped (see :meth:`jump_refused`), nothing else is committed."""
        c = self._coast
        # the commands held since the last measurement, averaged over the gap (one period
        # unless the controller coasted), for the observer
        dt = t - float(self._last_t if self._last_t is not None else t)
        v_prev, w_prev = sent
        if c.since is not None and dt > 0:
            gap = t - c.t_pred
            v_prev = (c.v_dt + sent[0] * gap) / dt
            w_prev = (c.w_dt + sent[1] * gap) / dt
        if restart or not motion_known((v_prev, w_prev)):
            # after a refused timestamp, or an unknown motion: nothing is integrated across
            # the gap (the scale is kept)
            rho_hat = self.observer.break_segment(state)
        elif dt > 0:
            rho_hat = self.observer.update(state, v_prev, w_prev, dt)
        else:
            rho_hat = self.observer.reset(state)
        rho_bar, alpha, phi, psi = state.rho_bar, state.alpha, state.phi, state.psi
        y_scale = rho_hat / rho_bar if rho_bar > 0 and rho_hat > 0 else self.scale
        f = None
        if self.filter is None:
            out = Estimate(rho_bar, alpha, phi, psi, rho_hat)
        else:
            # the observer's scale turns the filtered rho/Y into metres
            w = 1.0 / y_scale
            if restart:
                self.filter.restart(rho_bar, phi, psi)
                f = self.filter.output(w)
            else:
                if t > c.t_pred:
                    self.filter.predict(*sent, t - c.t_pred, w, self.scale_rel)
                f = self.filter.update(rho_bar, phi, psi, w)
                why = self.jump_refused(f)
                if why is not None:  # the unfiltered reading, for the stop's record
                    return Estimate(rho_bar, alpha, phi, psi, rho_hat), f, why
            out = Estimate(f.rho_bar, f.alpha, f.phi, f.psi, f.rho_bar * y_scale,
                           f.sigma_pos_m, f.sigma_phi)  # fmt: skip
            self.last_filtered = f
        self.scale = y_scale
        return out, f, None

    def commit(self, state: CvState, t: float) -> None:
        """The frame's command is sent: its reading is the next frame's previous state."""
        self.prev = state
        self._last_t = t
        self._coast = _Coast(t_pred=t)

    def jump_refused(self, f: FilteredState) -> str | None:
        """Why the filter's re-initialization ``f`` moved the state further than the motion
        allows (None: it did not re-initialize, or within the bound).

        The filter predicts the motion with the scale estimate, so a jump within the scale's
        own relative uncertainty of the distance is the scale catching up, not a wrong camera:
        the bound is ``(max_state_jump + sigma_Y / Y) x distance`` (measured: from (-0.2, 0.3,
        45 deg) at 0.5 px, re-initializations moved 12.9 % with sigma_Y / Y = 0.81; a wrong
        focal length in the image loop, 18-44 % with 0.003). Before the first scale fit there
        is no bound (the scale is the prior: the first jumps correct it)."""
        frac = self.config.max_state_jump
        if not f.reinitialized or frac is None or self.observer.scale is None:
            return None
        sigma = self.observer.scale_sigma
        rel = sigma / self.observer.scale if math.isfinite(sigma) else 0.0
        bound = max((frac + rel) * f.jump_from_m, self.config.state_jump_floor_m)
        if f.jump_m <= bound:
            return None
        assert self.filter is not None
        return (
            f"the state estimate jumped {f.jump_m:.3g} m from where the commanded motion put "
            f"it ({f.jump_from_m:.3g} m from the goal; allowed max(({frac:g} + the scale's "
            f"relative sigma {rel:.2g}) x that, {self.config.state_jump_floor_m:g} m)) after "
            f"{self.filter.max_rejects} frames in a row disagreed with the motion: a wrong "
            "camera model (fx, fy, cx, cy, distortion) does this near the goal; stopped until "
            "initialize() is called again"
        )

    # ------------------------------------------------------------------ no measurement
    def can_coast(self, t: float) -> bool:
        if self.filter is None or self.config.coast_s <= 0 or self._last_t is None:
            return False
        since = self._coast.since if self._coast.since is not None else self._last_t
        return t - since <= self.config.coast_s

    def coast(self, t: float, sent: tuple[float, float]) -> tuple[Estimate, FilteredState]:
        """No measurement this frame: the filter's prediction (its model is the commanded
        motion ``sent``); the gap is remembered for the observer."""
        assert self.filter is not None
        c = self._coast
        if c.since is None:
            c.since = self._last_t
        dt = t - c.t_pred
        y_scale = self.scale
        if dt > 0:
            self.filter.predict(*sent, dt, 1.0 / y_scale, self.scale_rel)
            c.v_dt += sent[0] * dt  # NaN once unknown: the observer integrates nothing
            c.w_dt += sent[1] * dt
            c.t_pred = t
        f = self.filter.output(1.0 / y_scale, accepted=False)
        self.last_filtered = f
        est = Estimate(f.rho_bar, f.alpha, f.phi, f.psi, f.rho_bar * y_scale,
                       f.sigma_pos_m, f.sigma_phi)  # fmt: skip
        return est, f

    # ------------------------------------------------------------------ helpers
    def _read(self, est: EssentialEstimate, xc: NDArray, xv: NDArray) -> CvState:
        inl = est.inliers
        return state_from_E_cv(
            est.E, previous=self.prev, x_c=xc[inl], x_v=xv[inl], alpha_star=self.alpha_star
        )

    def _against_prediction(
        self, xc: NDArray, xv: NDArray, est: EssentialEstimate | None, state: CvState | None,
        t: float, sent: tuple[float, float],
    ) -> tuple[EssentialEstimate | None, CvState | None]:  # fmt: skip
        """The sampled estimate if the filter's gate accepts it; else the model refined from
        the prediction, if it explains the points nearly as well (within 10% or 2 inliers of
        the sampled one, or a consensus when there was none) and the gate accepts it."""
        assert self.filter is not None
        w, dt, rel = 1.0 / self.scale, t - self._coast.t_pred, self.scale_rel
        v, omega = sent
        if state is not None and self.filter.would_accept(
            state.rho_bar, state.phi, state.psi, v, omega, dt, w, rel
        ):
            return est, state
        refine = getattr(self.estimator, "refine", None)
        if refine is None:
            return est, state
        p = self.filter.predicted(v, omega, dt, w, rel)
        try:
            alt = refine(xc, xv, essential_cv(p.rho_bar, p.alpha, p.phi, 1.0))
            need = (
                est.n_inliers - max(2, round(0.1 * est.n_inliers)) if est is not None
                else self.estimator.needed_inliers(len(xc), 1)
            )  # fmt: skip
            if alt.n_inliers < max(need, self.estimator.min_points + 2):
                return est, state
            alt_state = self._read(alt, xc, xv)
        except MEASUREMENT_ERRORS:
            return est, state
        if not self.filter.would_accept(
            alt_state.rho_bar, alt_state.phi, alt_state.psi, v, omega, dt, w, rel
        ):
            return est, state
        self.n_prior_chosen += 1
        return alt, alt_state
