"""The visual homing controller: correspondences in, ``(v, omega)`` and a status out.

This is the code a robot runs; it knows nothing of simulation. It only wires the stages
(docs/architecture.md)::

    initialize(x_c0, x_t, ids):  geometry: E_ct0 (robust) -> virtual target -> E_cv0, alpha*
    step((x_c, ids), t):         supervisor (time) -> geometry (pairs) -> estimate: E_cv ->
                                 (rho_bar, alpha, phi) -> observer (rho_hat) -> filter ->
                                 modes: polar law / terminal -> supervisor (limits) -> command

:mod:`~epihome.pipeline.geometry`, :mod:`~epihome.pipeline.estimate`,
:mod:`~epihome.pipeline.modes` and :mod:`~epihome.pipeline.supervisor` hold the logic.

Points are normalized homogeneous image points ``K^-1 (u, v, 1)`` of the controller's camera
model, identified by integer ids (tracked features or, in simulation, scene point indices).
:meth:`VisualHomingController.step` never raises: any failure (too few correspondences, no
consensus, a state that cannot be read, bad input) returns ``v = omega = 0`` with a status that
says why, so a robot driver can forward the command unconditionally.

With the state filter on (epihome's scheme; :meth:`HomingConfig.published` turns all of this
off) two more things happen on a frame whose sampled ``E_cv`` is wrong or missing:

- *prior hypothesis*: if the filter's gate rejects the sampled estimate (or there is none),
  the model implied by the filter's prediction is refined on the same points
  (:meth:`~epihome.estimation.robust.RobustEstimator.refine`) and used if it explains them
  nearly as well and passes the gate. Near-planar point sets fit two essential matrices, and
  RANSAC returns either; measured in the rendered room, a run whose points had all been
  replaced after an occlusion jumped to the twin (24 deg of bearing error) and ended 30 cm
  from the target, and ends 1 cm from it with the prior;
- *coasting*: if no estimate is usable, the law runs on the filter's prediction for up to
  ``coast_s`` (status ``ok``, ``Command.coasting``), then the robot stops.

Safety of the command (always on, published scheme included, except the speed limits):

- *limits*: every command passes :class:`~epihome.control.limits.CommandLimiter` with
  ``HomingConfig.limits`` (default :meth:`RobotLimits.p3dx`; ``None`` = the paper's unbounded
  law, the default of :meth:`HomingConfig.published`); ``Command.limited`` says when;
- *time*: ``t`` must be finite, increasing, and at most ``max_gap_s`` after the previous frame;
  any other ``t`` is refused (zero, ``"bad input"``, the value named), and the next good frame
  restarts the observer (a new segment: the scale is kept, nothing is integrated across the
  gap) and the state filter (on the measurement, keeping its noise estimate);
- *arrival is vouched by the image*: the terminal phase's "arrived" is reported only if the
  current points, derotated by their heading, lie within ``arrive_match_px`` (median) of their
  positions in the target image (:func:`~epihome.state.target_view.compare_with_target`); else
  the robot stops with ``"arrival not confirmed"`` (a calibration or scale error can make the
  state estimate converge away from the goal);
- *the tracks must fit one motion*: if the RANSAC inlier fraction (pooled over 5 frames)
  falls below ``min_inlier_retention`` (0.5) of the run's first 12 frames, the robot stops with
  ``"tracks inconsistent"`` (:class:`~epihome.estimation.consistency.InlierConsistency`): with a
  wrong camera model the misfit grows with the baseline, and the scale fit follows the wrong
  geometry (a 50 % focal error drove at 0.71 m/s, 3 x the true law's peak);
- *the estimate must follow the motion*: with the state filter, when its gate has rejected
  ``max_rejects`` measurements in a row and it re-initializes on the measurement, the position
  may move by at most ``max_state_jump`` (0.1) plus the scale's relative 1-sigma times the
  predicted distance to the goal, or ``state_jump_floor_m`` (2 cm) if more (no bound before the
  first scale fit); a larger jump stops the robot with ``"estimate jumped"`` until the next
  :meth:`initialize`. In the rendered room a controller focal length 1.5 x the true one kept
  95 % inliers, and near the goal its state jumped 18-44 % in one frame (the robot moved 4 mm;
  the scale fit, wrong, was sure of itself: sigma 0.3 %), the bearing flipped from -176 to 83
  deg and omega reached 1.2 rad/s (the true law's peak: 0.16). Re-initializations without a
  camera error moved the position by at most 4.8 % (2 px noise, 10 % outliers, far starts),
  by millimetres at the goal, and by 12.9 % from the near start (-0.2, 0.3, 45 deg) at 0.5 px
  while the scale was still 6 x off (sigma 81 %);
- *already there*: if the first current view already matches the target view (no parallax
  after derotation), :meth:`initialize` builds no virtual target (``E_ct`` has no baseline);
  the controller aligns the heading in place and reports ``"arrived"``.
"""

from __future__ import annotations

import math
from dataclasses import replace
from types import SimpleNamespace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from epihome.closing import Closing
from epihome.control.aicardi import AicardiGains, AicardiLaw
from epihome.control.deadband import MinimumSpeed
from epihome.control.law import PolarLaw
from epihome.control.limits import CommandLimiter
from epihome.control.terminal import ARRIVED, TerminalPhase
from epihome.errors import InvalidParameterError, TooFewPointsError
from epihome.estimation import EssentialEstimate, make_estimator
from epihome.estimation.consistency import InlierConsistency
from epihome.estimation.uncertainty import level_points
from epihome.observer.scale import make_observer
from epihome.pipeline.command import (
    BAD_INPUT,
    CLOSED,
    ESTIMATE_FAILED,
    INCONSISTENT,
    JUMPED,
    NO_BASELINE,
    NOT_INITIALIZED,
    OK,
    TOO_FEW,
    UNCERTAIN,
    UNCONFIRMED,
    UNCONFIRMED_STATE,
    Command,
)
from epihome.pipeline.config import E_CT_SOLVER, HomingConfig
from epihome.pipeline.controller import History
from epihome.pipeline.estimate import Estimate, StateEstimator
from epihome.pipeline.geometry import (
    AUTO_Y_FACTOR,
    AUTO_Y_RANGE,
    Initialization,
    Replenishment,
    TargetGeometry,
    TargetRefinement,
    scene_height_ratio,
)
from epihome.pipeline.inputs import as_matches, as_motion, as_observation
from epihome.pipeline.latency import predict_state
from epihome.pipeline.modes import ARRIVE_CHECK_HEADING_RAD, BEARING_LOST_RAD, NEAR_RHO_BAR, Modes
from epihome.pipeline.supervisor import FIRST_FRAME_GAP_S, Supervisor
from epihome.pipeline.target_reading import TargetReader, TargetReading, near_planar_estimator
from epihome.robot.kinematics import alpha_wrap_low, wrap_angle
from epihome.state.filter import StateFilter
from epihome.state.reading import CvState


def _of(stage: str, name: str, doc: str, settable: bool = False) -> Any:
    """A property that reads (and, if ``settable``, replaces) ``name`` of a stage."""

    def get(self: Any) -> Any:
        return getattr(getattr(self, stage), name)

    def put(self: Any, value: Any) -> None:
        setattr(getattr(self, stage), name, value)

    return property(get, put if settable else None, doc=doc)


def build_stages(cfg: HomingConfig) -> tuple[TargetGeometry, StateEstimator, Modes, Supervisor]:
    """The four stages a :class:`HomingConfig` describes, ready to be wired."""
    kw: dict[str, Any] = {"threshold": cfg.threshold_px / cfg.focal_px}
    if cfg.solver != "opencv":
        kw["seed"] = cfg.seed
    estimator = make_estimator(cfg.solver, **kw)
    planar = None
    if cfg.target_reading:  # E_ct0 and each frame's target view: near-planar five-point
        ct_estimator = near_planar_estimator(cfg)
        if E_CT_SOLVER[cfg.solver] == "planar":  # E_ct0: planar where the first view says so
            planar = make_estimator("planar", **kw)
    else:
        ct_estimator = make_estimator(E_CT_SOLVER[cfg.solver], **kw)
    observer = cfg.observer
    if isinstance(observer, str):
        okw = {"L_rho": cfg.L_rho, "robust": cfg.robust_scale} if observer == "paper" else {}
        observer = make_observer(observer, **okw)
    floor = cfg.position_floor_m
    filt = None
    if cfg.state_filter:
        filt = StateFilter(min_sigma_m=floor or 0.0, camera_offset_m=cfg.camera_offset_m)
    terminal = None
    if cfg.terminal_phase:
        r_min = cfg.terminal_radius_m if cfg.terminal_radius_m is not None else floor
        g = cfg.gains
        terminal = TerminalPhase.for_gains(
            g.k_rho, g.k_phi, g.k_alpha, **({} if r_min is None else {"min_radius_m": r_min})
        )
    retention = cfg.min_inlier_retention
    geometry = TargetGeometry(cfg, ct_estimator, planar)
    estimate = StateEstimator(cfg, estimator, observer, filt)
    if cfg.law == "aicardi":  # a baseline law, for comparisons
        law: Any = AicardiLaw(AicardiGains.from_gains(cfg.gains), cfg.saturation)
    else:
        law = PolarLaw(cfg.gains, cfg.saturation)
    lim = cfg.limits
    minimum = (
        MinimumSpeed(lim.v_min, lim.omega_min) if lim is not None and lim.has_deadband else None
    )
    modes = Modes(law, terminal, geometry, cfg.match_px, cfg.focal_px, minimum)
    supervisor = Supervisor(
        cfg.max_gap_s, CommandLimiter(cfg.limits) if cfg.limits is not None else None,
        InlierConsistency(retention) if retention is not None else None,
    )  # fmt: skip
    return geometry, estimate, modes, supervisor


class VisualHomingController(Closing):
    """Drives the robot to the pose of the target image (see the module docstring).

    Implements :class:`~epihome.pipeline.controller.Controller` on :class:`~epihome.pipeline.
    controller.Points` observations. A context manager: :meth:`close` (or the end of the
    ``with`` block) makes every later :meth:`step` return status ``"closed"``.
    """

    def __init__(self, config: HomingConfig | None = None) -> None:
        self.config = config or HomingConfig()
        self.geometry, self.estimate, self.modes, self.supervisor = build_stages(self.config)
        #: bearing and heading from the target view (None when ``target_reading`` is off)
        #: whether the virtual target agreed with the last usable target-view reading (None:
        #: not tested yet; see _unconfirmed)
        self.virtual_confirmed: bool | None = None
        self.virtual_disagreement = ""
        self._disagreements = 0
        self._target_state: CvState | None = None
        #: inside target_view_min_rho_bar: the virtual target gives the whole state
        self.near_goal = False
        self.target_reader = (
            TargetReader(self.config, self.geometry.ct_estimator)
            if self.config.target_reading else None
        )  # fmt: skip
        self.init: Initialization | None = None
        self.history, self.last_frame = History(), None
        self._now = math.nan  # the time the command being computed is for (s)
        self._stamp_prev: float | None = None  # the last admitted image's stamp (s)

    # ------------------------------------------------------------------ the method
    def initialize(
        self, x_c: ArrayLike, x_t: ArrayLike, ids: ArrayLike, t: float = 0.0
    ) -> Initialization:
        """The virtual target from the first matches (row i of ``x_c`` matches row i of ``x_t``,
        distinct integer ``ids``); raises on failure (the robot has not moved yet). Views that
        already match build none (``Initialization.at_goal``): the robot aligns in place."""
        if self.closed:
            raise InvalidParameterError("the controller is closed: build a new one")
        x_c, x_t, ids = as_matches(x_c, x_t, ids)
        t = float(t)
        if not math.isfinite(t):
            raise InvalidParameterError(f"t = {t!r}: the start time must be finite (s)")
        if len(x_c) == 0:
            raise TooFewPointsError("no matches between the current and the target view")
        self.init = None
        self._stamp_prev = t
        self.supervisor.reset(t)
        self.estimate.reset(t)
        self.modes.reset()
        self.history.clear()
        init = self.geometry.initialize(x_c, x_t, ids)
        self.virtual_confirmed, self._disagreements = True, 0
        self.near_goal = False
        if self.target_reader is not None:
            self.target_reader.reset()
            if init.L is not None:
                self.target_reader.L = init.L
            if init.at_goal is None:  # the first view's own reading vouches for it, or not
                kept = np.isin(ids, init.inlier_ids)  # E_ct0's own consensus
                first = self.target_reader.read(*self.geometry.target_pairs(x_c[kept], ids[kept]))
                self.virtual_confirmed = True if first.usable else None
        if init.at_goal is not None:
            self.modes.start_at_goal()
        else:
            assert init.state0 is not None
            self.estimate.start(init.state0, init.alpha_star)
        self.init = init
        return init

    def step(
        self, observation: Any, t: float, motion: tuple[float, float] | None = None,
        gap_s: float | None = None, now: float | None = None,
    ) -> Command:  # fmt: skip
        """One control period: ``Points(x_c, ids)`` stamped ``t`` (s) -> command; never raises.
        ``motion``: the measured mean ``(v m/s, omega rad/s)`` since the last frame when the
        commands sent did not move the robot (replay: odometry, or ``(0, 0)``). ``now``: the
        time the command is for (s, the stamps' clock; None: ``t``); from a later ``now`` the
        state is moved forward by the commands sent since the stamp (pipeline.latency)."""
        sup = self.supervisor
        t, now, cmd = sup.stamp_and_now(t, now, self.config.latency_s)  # a stop if too old
        if cmd is None and isinstance(observation, np.ndarray):  # the old step(x_c, ids, t)
            cmd = sup.stop(BAD_INPUT, "step takes the observation Points(x_c, ids) and the "
                           "time: call step((x_c, ids), t)")  # fmt: skip
        if cmd is None:
            cmd = self.admit(t, gap_s)
        if cmd is None:
            try:
                x_c, ids = observation
            except (TypeError, ValueError):
                why = f"the observation must be Points(x_c, ids), got {type(observation).__name__}"
                cmd = sup.stop(BAD_INPUT, why, t=t)
            else:
                cmd = self.control(x_c, ids, float(t), motion, now)
        self.history.append(t, cmd)
        sup.log.record(now, cmd.v, cmd.omega)
        return cmd

    def control(
        self, x_c: ArrayLike, ids: ArrayLike, t: float, motion: tuple[float, float] | None = None,
        now: float | None = None,
    ) -> Command:  # fmt: skip
        """:meth:`step` after :meth:`admit` accepted ``t``. Never raises."""
        sup = self.supervisor
        self._now = t if now is None else float(now)
        try:
            if motion is None and self._now > t and self._stamp_prev is not None:
                # the image is older than now: what moved the robot between the two images'
                # stamps is the commands then, not the last one sent
                motion = sup.log.mean(self._stamp_prev, t)
            if motion is not None:
                sup.sent = as_motion(motion)  # what moved the robot since the last frame
            return self._step(x_c, ids, t)
        except Exception as exc:  # noqa: BLE001 (the robot must get a stop, not a traceback)
            return sup.failure(exc, t=t)
        finally:
            self._stamp_prev = t

    def _ahead(self, rho_hat: float, alpha: float, phi: float, t: float) -> tuple[float, ...]:
        """The state at the image's stamp ``t`` moved to now by the commands sent since
        (pipeline.latency); as is without a latency."""
        if not self._now > t:
            return rho_hat, alpha, phi
        return predict_state(rho_hat, alpha, phi, self.geometry.alpha_star, self.supervisor.log,
                             t, self._now)  # fmt: skip

    def _step(self, x_c: ArrayLike, ids: ArrayLike, t: float) -> Command:
        sup, est, modes = self.supervisor, self.estimate, self.modes
        if self.init is None:
            return sup.stop(NOT_INITIALIZED, "call initialize() with the first images", t=t)
        if sup.latched is not None:
            return sup.stop(JUMPED, sup.latched, t=t)
        x_c, ids = as_observation(x_c, ids)
        modes.tick(self._now)
        if self.geometry.at_goal:
            d = modes.at_goal(x_c, ids)
            if d.stop:
                return sup.stop(d.status, d.message, t=t, **d.fields)
            return sup.send(d.v, d.omega, t, d.message, status=d.status, **d.fields,
                            **est.scale_fields())  # fmt: skip
        reading = self._read_target(x_c, ids)  # bearing and heading from the target view
        x_lvl = x_c if reading is None else level_points(x_c, self.target_reader.L)
        xc, xv, used = self.geometry.matched(x_lvl, ids)  # current/virtual pairs
        n = len(xc)
        if n < self.estimator.min_points:
            return sup.stop(TOO_FEW, f"{n} current/virtual correspondences, the solver needs "
                            f"{self.estimator.min_points}", t=t, n_correspondences=n)  # fmt: skip
        restart, sup.restart = sup.restart, False
        E, state, failure = est.measure(xc, xv, t, sup.sent, restart)  # E_cv -> its reading
        if (E is None or state is None) and reading is not None and reading.usable:
            E, state = self._target_only(n)  # the target view alone: angles, no distance
        if E is None or state is None:
            sup.restart = restart  # still to do on the next measurement
            if restart or not est.can_coast(t):
                raise failure  # type: ignore[misc]
            s, f = est.coast(t, sup.sent)  # the filter's prediction drives the law
            why = self._coast_refused(s)
            if why is not None:
                return sup.stop(UNCERTAIN, f"{type(failure).__name__}: {failure}; {why}", t=t,
                                n_correspondences=n)  # fmt: skip
            v, omega, mode, _ = modes.command(*self._ahead(s.rho_hat, s.alpha, s.phi, t), f)
            return sup.send(v, omega, t, f"coasting on the filter's prediction: "
                            f"{type(failure).__name__}: {failure}", status=OK, mode=mode,
                            coasting=True, n_correspondences=n, **_fields(s),
                            **est.scale_fields())  # fmt: skip
        # nothing of this frame reaches the estimators; a target-view-only frame has no E_cv
        # inlier fraction to pool
        target_only = state is self._target_state
        why = None if target_only else sup.inconsistent(E.n_inliers, n)
        if why is not None:
            sup.restart = restart
            return sup.stop(INCONSISTENT, why, t=t, n_correspondences=n, n_inliers=E.n_inliers)
        if not target_only:  # the filter's distance: one frame's E_cv may be far off
            f_prev = est.last_filtered
            self._update_near_goal(float((f_prev or state).rho_bar))
        why = self._unconfirmed(state, reading, E.n_inliers)
        if why is not None:
            sup.restart = restart
            return sup.stop(UNCONFIRMED_STATE, why, t=t, n_correspondences=n,
                            n_inliers=E.n_inliers)  # fmt: skip
        state, from_target = self._with_target_view(state, reading)
        s, f, why = est.update(state, t, sup.sent, restart)  # observer (rho_hat), filter
        seen = {"n_correspondences": n, "n_inliers": E.n_inliers, "E_cv": state.E,
                **from_target}  # fmt: skip
        if why is not None:
            sup.latched = why  # until the next initialize()
            return sup.stop(JUMPED, why, t=t, rho_bar=float(state.rho_bar),
                            alpha=float(state.alpha), phi=float(state.phi),
                            psi=float(state.psi), **seen)  # fmt: skip
        if f is not None and not f.accepted:  # the gate refused it: the prediction drives
            why = self._coast_refused(s)
            if why is not None:
                return sup.stop(UNCERTAIN, f"the filter's gate refused this frame's state; {why}",
                                t=t, **seen)  # fmt: skip
        if restart:
            modes.restart()
        rho_hat, alpha, phi = self._ahead(s.rho_hat, s.alpha, s.phi, t)  # at now
        v, omega, mode, status = modes.approach(x_c, ids, s.rho_bar, rho_hat, alpha, phi,
                                                est.last_filtered)  # law (v, omega)  # fmt: skip
        message, offset = "", math.nan
        if status == ARRIVED:  # vouched by the image
            status, message, offset = modes.confirm_arrival(x_c, ids)
            if status != ARRIVED:
                return sup.stop(status, message, t=t, **_fields(s, sigmas=False), **seen,
                                mode=mode, view_offset_px=offset)  # fmt: skip
        est.commit(state, t)
        kept = _kept(used[E.inliers], reading)
        refused = f is not None and not f.accepted  # the law ran on the filter's prediction
        if refused and not message:
            message = (
                "coasting on the filter's prediction: its gate refused this frame's state "
                f"({self.filter.rejects} in a row; at {self.filter.max_rejects} it restarts on "
                "the measurement)"
            )
        return sup.send(v, omega, t, message, status=status, **_fields(s), **seen,
                        mode=mode, inlier_ids=kept, view_offset_px=offset, coasting=refused,
                        **est.scale_fields())  # fmt: skip

    def _coast_refused(self, s: Estimate) -> str | None:
        """Why the coasted state ``s`` is too uncertain to drive on (``coast_max_rel_sigma``),
        or None."""
        c = self.config
        bound = c.coast_max_rel_sigma * s.rho_hat + c.state_jump_floor_m
        if s.sigma_pos_m <= bound:  # False for NaN
            return None
        return (
            f"its prediction's position 1-sigma is {s.sigma_pos_m:.3g} m at {s.rho_hat:.3g} m "
            f"from the goal (allowed coast_max_rel_sigma = {c.coast_max_rel_sigma:g} of that "
            f"+ {c.state_jump_floor_m:g} m; the scale's relative 1-sigma is "
            f"{self.estimate.scale_rel:.2g}): the bearing is not known"
        )

    def _read_target(self, x_c: NDArray, ids: NDArray) -> TargetReading | None:
        """This frame's target-view reading (None when ``target_reading`` is off)."""
        if self.target_reader is None:
            return None
        return self.target_reader.read(*self.geometry.target_pairs(x_c, ids))

    def _unconfirmed(self, state: CvState, rd: TargetReading | None, n_inliers: int) -> str | None:
        """Why this frame's state cannot be trusted (None: it can). Each usable target-view
        reading tests the virtual target: its E_cv reading must agree within
        ``confirm_deg`` (or 10 sigma) in heading, and in bearing within that or
        ``asin(NEAR_RHO_BAR / rho_bar)``, whichever is larger (not within ``2 NEAR_RHO_BAR``
        of the goal, where E_cv's bearing is noise). One agreeing reading confirms the virtual
        target, ``CONFIRM_FRAMES`` disagreeing in a row contradict it. A state from the
        virtual target alone (the target view unusable, or not used inside
        ``target_view_min_rho_bar``) needs ``target_min_inliers`` inliers,
        and is trusted only while the virtual target is not contradicted: a wrong
        first view (a chance consensus) builds a wrong virtual target, and the first frames
        with a usable target view show it."""
        if rd is None:
            return None
        if rd.usable and self.estimate.prev is not None and state is not self._target_state:
            # (a target-view-only state has no E_cv reading to test)
            tol = math.radians(self.config.confirm_deg)
            # the sigmas are first order: on KITTI the errors were 3-25 x them
            tol_phi = max(tol, 10.0 * rd.sigma_phi)
            # E_cv's position error is a fraction of Y, not of the distance (the transferred
            # points' error is fixed, docs/method.md section 11): its bearing may be off by
            # NEAR_RHO_BAR / rho_bar, and is not tested at all inside 2 NEAR_RHO_BAR
            rho_bar = float(state.rho_bar)
            lateral = math.asin(NEAR_RHO_BAR / rho_bar) if rho_bar > 2 * NEAR_RHO_BAR else math.pi
            tol_psi = max(tol, 10.0 * rd.sigma_psi, lateral)
            d_psi = abs(float(wrap_angle(float(state.psi) - rd.psi)))
            d_phi = abs(float(wrap_angle(float(state.phi) - rd.phi)))
            agree = d_psi <= tol_psi and d_phi <= tol_phi
            # one agreeing reading confirms; CONFIRM_FRAMES disagreeing in a row contradict
            self._disagreements = 0 if agree else self._disagreements + 1
            if agree:
                self.virtual_confirmed = True
            elif self._disagreements >= CONFIRM_FRAMES:
                self.virtual_confirmed = False
            if not agree:
                self.virtual_disagreement = (
                    f"the virtual target's reading is {math.degrees(d_psi):.1f} deg (bearing) and "
                    f"{math.degrees(d_phi):.1f} deg (heading) from the target view's"
                )
        if rd.usable and (not self.near_goal or state is self._target_state):
            return None  # the target view gives the angles
        need = self.config.target_min_inliers
        if self.virtual_confirmed and n_inliers < need:  # as little support as a chance one
            view = rd.why if not rd.usable else "not used inside target_view_min_rho_bar"
            return (
                f"the virtual target alone, on {n_inliers} inliers (fewer than "
                f"target_min_inliers = {need}); the target view: {view}"
            )
        if self.virtual_confirmed:
            return None
        if self.virtual_confirmed is None:
            return (
                "the target view cannot vouch for the virtual target yet "
                f"({rd.why}): no state is sent until it can"
            )
        return (
            f"{self.virtual_disagreement} (last usable target view); the target view now: {rd.why}"
        )

    def _target_only(self, n: int) -> tuple[EssentialEstimate | None, CvState | None]:
        """No E_cv this frame but a usable target view: a state to put its angles in, with
        the distance of the filter's latest state (not measured this frame), and the target
        view's support as the estimate's (None, None before any state)."""
        est, rd = self.estimate, self.target_reader.last if self.target_reader else None
        prev = est.last_filtered if est.last_filtered is not None else est.prev
        if prev is None or est.prev is None or rd is None:
            return None, None
        state = replace(est.prev, rho_bar=float(prev.rho_bar))
        self._target_state = state  # not an E_cv reading: nothing to test the target with
        fake = SimpleNamespace(n_inliers=rd.n_inliers, inliers=np.zeros(n, dtype=bool))
        return fake, state  # type: ignore[return-value]

    def _update_near_goal(self, rho_bar: float) -> None:
        """Enter the hand-over zone inside ``target_view_min_rho_bar``, leave it beyond 1.5x."""
        edge = self.config.target_view_min_rho_bar
        if not math.isfinite(rho_bar):
            return
        if rho_bar < edge:
            self.near_goal = True
        elif rho_bar > 1.5 * edge:
            self.near_goal = False

    def _with_target_view(
        self, state: CvState, rd: TargetReading | None
    ) -> tuple[CvState, dict[str, Any]]:
        """The E_cv reading with the target view's bearing and heading when it is usable
        (:mod:`~epihome.pipeline.target_reading`) and the robot is not inside
        ``target_view_min_rho_bar`` of the goal, and the reading's Command fields."""
        if rd is None:
            return state, {}
        fields = {"sigma_psi_meas": rd.sigma_psi, "sigma_phi_meas": rd.sigma_phi}
        if not rd.usable or (self.near_goal and state is not self._target_state):
            return state, {**fields, "state_from": "virtual target"}
        alpha = float(wrap_angle(rd.phi - rd.psi, alpha_wrap_low(self.estimate.alpha_star)))
        state = replace(state, psi=rd.psi, phi=rd.phi, alpha=alpha)
        return state, {**fields, "state_from": "target view"}

    # ------------------------------------------------------------------ the stages' services
    def admit(self, t: float, gap_s: float | None = None) -> Command | None:
        """None if the frame's time is accepted, else the stop (:meth:`Supervisor.admit`)."""
        return self.supervisor.admit(t, gap_s)

    def note_stop(self, t: float | None = None, sent_at: float | None = None) -> None:
        """The robot was stopped upstream (e.g. a bad image): predict with zero velocity
        (``sent_at``: when, if not at ``t``; see :meth:`Supervisor.note_stop`)."""
        self.supervisor.note_stop(t, sent_at)

    def add_points(
        self, x_c: ArrayLike, x_t: ArrayLike, ids: ArrayLike, epipolar_px: float | None = None
    ) -> Replenishment:
        """Virtual points for new matches by transfer at the latest state (beyond the paper;
        :meth:`TargetGeometry.add_points <epihome.pipeline.geometry.TargetGeometry.add_points>`)."""
        prev = self.estimate.prev
        if self.init is None or prev is None:
            raise InvalidParameterError("call initialize() before add_points()")
        xc, xt, ids = as_matches(x_c, x_t, ids)
        f = self.estimate.last_filtered
        s = f if f is not None else prev
        return self.geometry.add_points(xc, xt, ids, s.rho_bar, s.alpha, s.phi, epipolar_px)

    def refine_target(self, x_c: ArrayLike, ids: ArrayLike, **kw: Any) -> TargetRefinement:
        """Rebuild the virtual target from the current view if it agrees with the filtered state
        (beyond the paper; right after :meth:`step` on the same view; :meth:`TargetGeometry.
        refine_target <epihome.pipeline.geometry.TargetGeometry.refine_target>`)."""
        prev = self.estimate.prev
        if self.init is None or prev is None or self.geometry.at_goal:
            return TargetRefinement(False, "no virtual target to refine (not initialized)")
        f = self.estimate.last_filtered
        if f is None or not (math.isfinite(f.sigma_pos_m) and math.isfinite(f.sigma_phi)):
            return TargetRefinement(False, "no filtered state (state_filter off?)")
        x_c, ids = as_observation(x_c, ids)
        return self.geometry.refine_target(x_c, ids, f, self.estimate.scale, prev.rho_bar, **kw)

    def matched(self, x_c: NDArray, ids: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        """``(x_c, x_v, ids)`` of the given points that have a virtual partner."""
        return self.geometry.matched(x_c, ids)

    @property
    def virtual_ids(self) -> NDArray:
        """Sorted ids that have a virtual point."""
        if self.init is None:
            raise InvalidParameterError("call initialize() first")
        return self.geometry.virtual_ids

    ct_estimator = _of("geometry", "ct_estimator", "The E_ct estimator (start, refinement).")
    target_ids = _of("geometry", "target_ids", "Sorted ids with a known target-view position.")
    at_goal = _of("geometry", "at_goal", "The first view was the target view: align in place.")
    alpha_star = _of("geometry", "alpha_star", "The equivalent target's bearing (rad).")
    scale = _of("estimate", "scale", "``Y`` (m), the observer's scale: rho_hat = Y rho_bar.")
    estimator = _of("estimate", "estimator", "The E_cv estimator (any EssentialEstimator).", True)
    observer = _of("estimate", "observer", "The scale observer (a ScaleObserver).")
    filter = _of("estimate", "filter", "The state filter (None when off).")
    closed = _of("supervisor", "closed", "Every later step returns status 'closed'.")

    # ------------------------------------------------------------------ lifecycle
    def close(self) -> None:
        """Stop for good: every later :meth:`step` is zero with status ``"closed"``."""
        self.supervisor.close()


#: Usable target-view readings in a row that must disagree with the virtual target before
#: its states are refused (one disagreeing frame is more often the target view's own error)
CONFIRM_FRAMES = 3


def _kept(cv_ids: NDArray, reading: TargetReading | None) -> NDArray:
    """Ids of the correspondences this frame's estimates kept: E_cv's and the target view's."""
    if reading is None or not len(reading.inlier_ids):
        return cv_ids
    return np.union1d(cv_ids, reading.inlier_ids)


def _fields(s: Any, sigmas: bool = True) -> dict[str, float]:
    """The state estimate as :class:`Command` fields."""
    out = {"rho_bar": float(s.rho_bar), "alpha": float(s.alpha), "phi": float(s.phi),
           "psi": float(s.psi), "rho_hat": float(s.rho_hat)}  # fmt: skip
    if sigmas:
        out.update(sigma_pos_m=s.sigma_pos_m, sigma_phi=s.sigma_phi)
    return out


__all__ = [
    "ARRIVED", "ARRIVE_CHECK_HEADING_RAD", "AUTO_Y_FACTOR", "AUTO_Y_RANGE", "BAD_INPUT",
    "BEARING_LOST_RAD", "CLOSED", "ESTIMATE_FAILED", "FIRST_FRAME_GAP_S", "INCONSISTENT",
    "JUMPED", "NEAR_RHO_BAR", "NOT_INITIALIZED", "NO_BASELINE", "OK", "TOO_FEW", "UNCONFIRMED",
    "Command", "HomingConfig", "Initialization", "Replenishment", "TargetRefinement",
    "VisualHomingController", "scene_height_ratio",
]  # fmt: skip
