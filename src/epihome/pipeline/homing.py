"""The visual homing controller: correspondences in, ``(v, omega)`` and a status out.

This is the code a robot runs; it knows nothing of simulation. It wires the stages::

    initialize(x_c0, x_t, ids):  E_ct0 (robust) -> virtual target (transfer) -> E_cv0, alpha*
    step(x_c, ids, t):           E_cv (robust) -> state (rho_bar, alpha, phi) -> observer
                                 (rho_hat) -> polar law (v, omega)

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
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from epihome.control.law import Gains, PolarLaw, Saturation, choose_alpha_star
from epihome.control.terminal import APPROACH, ARRIVED, TerminalPhase
from epihome.errors import (
    DegenerateInputError,
    EpihomeError,
    InvalidParameterError,
    NoConsensusError,
    StateEstimationError,
    TooFewPointsError,
)
from epihome.estimation import decompose_essential, make_estimator
from epihome.estimation.base import EssentialEstimate, as_homogeneous, sampson_distance
from epihome.estimation.decompose import triangulate_depths
from epihome.observer.scale import ScaleObserver, make_observer
from epihome.state.essential import essential_ct, essential_cv
from epihome.state.filter import StateFilter
from epihome.state.reading import CvState, state_from_E_cv
from epihome.state.virtual_target import VirtualTarget, build_virtual_target, transfer_at_state

#: E_cv solver -> the solver used once for E_ct0 (planar motion has its own minimal solver).
_E_CT_SOLVER = {"upright": "planar", "8point": "8point", "opencv": "opencv"}

OK = "ok"
TOO_FEW = "too few correspondences"
ESTIMATE_FAILED = "estimate failed"
BAD_INPUT = "bad input"
NOT_INITIALIZED = "not initialized"


@dataclass(frozen=True)
class HomingConfig:
    """Settings of the controller.

    ``solver``: E_cv estimator, ``"upright"`` (3-point, structure-aware), ``"8point"`` or
    ``"opencv"`` (five-point RANSAC); E_ct0 uses the planar 2-point solver with ``upright``.
    ``threshold_px`` and ``focal_px`` give the RANSAC inlier threshold (Sampson distance, px).
    ``observer``: ``"lsq"`` (ours), ``"paper"`` or ``"none"`` (or an instance); ``L_rho`` the
    paper observer's gain. ``min_angle_deg``: conditioning filter of the transfer. ``seed``
    makes RANSAC repeatable. ``state_filter`` and ``terminal_phase`` are epihome's additions
    (default on); :meth:`published` gives exactly the published scheme.
    """

    gains: Gains = field(default_factory=Gains)
    saturation: Saturation | None = None
    solver: str = "upright"
    threshold_px: float = 1.0
    focal_px: float = 640.0
    observer: str | ScaleObserver = "lsq"
    L_rho: float = 0.5
    min_angle_deg: float = 2.0
    # Y / rho0, the virtual view's height in units of rho0: 1 as published, or "auto" =
    # AUTO_Y_FACTOR x the median depth of the scene in the target view (in units of rho0)
    y_ratio: float | str = "auto"
    alpha_star: str = "auto"
    seed: int | None = 0
    # Beyond the published scheme (each switchable; all off = exactly as published):
    state_filter: bool = True  # EKF on (x/Y, z/Y, phi) with the commanded velocities
    terminal_phase: bool = True  # stop translating and align phi inside the uncertainty
    # smallest 1-sigma (m) of one frame's position: floors the filter's measurement noise and
    # the terminal radius; None = no filter floor and a 0.5 mm terminal radius (synthetic
    # points with white noise); images need more (tracking drift is correlated)
    position_floor_m: float | None = None
    # with the state filter: a frame whose E_cv cannot be estimated or read (no consensus,
    # degenerate sample, cheirality) is bridged on the filter's prediction for at most this
    # long (s) before the robot stops; 0 = stop at once (as published)
    coast_s: float = 0.5
    # with the state filter: when the sampled E_cv contradicts the filter's prediction (or
    # none was found), refine the model the prediction implies on the same points and take
    # it if it explains them nearly as well: near-planar point sets have two E's that fit
    # them, and RANSAC picks either
    prior_hypothesis: bool = True

    @classmethod
    def published(cls, **kw: Any) -> HomingConfig:
        """Exactly the published scheme: paper observer, no filter, no terminal phase."""
        kw.setdefault("observer", "paper")
        kw.setdefault("y_ratio", 1.0)
        return cls(
            state_filter=False, terminal_phase=False, coast_s=0.0, prior_hypothesis=False, **kw
        )

    @classmethod
    def ours(cls, **kw: Any) -> HomingConfig:
        """epihome's scheme: integral scale estimator, state filter, terminal phase."""
        kw.setdefault("observer", "lsq")
        return cls(state_filter=True, terminal_phase=True, **kw)

    def __post_init__(self) -> None:
        if self.solver not in _E_CT_SOLVER:
            raise InvalidParameterError(
                f"solver must be one of {', '.join(_E_CT_SOLVER)}, got {self.solver!r}"
            )
        if self.y_ratio != "auto" and not (
            isinstance(self.y_ratio, int | float) and math.isfinite(self.y_ratio)
            and self.y_ratio > 0
        ):  # fmt: skip
            raise InvalidParameterError(
                f"y_ratio (Y / rho0) must be a positive number or 'auto', got {self.y_ratio!r}"
            )
        if self.position_floor_m is not None and not (
            math.isfinite(self.position_floor_m) and self.position_floor_m > 0
        ):
            raise InvalidParameterError(
                f"position_floor_m must be a positive distance (m) or None, got "
                f"{self.position_floor_m!r}"
            )
        if not (isinstance(self.coast_s, int | float) and 0 <= self.coast_s < math.inf):
            raise InvalidParameterError(
                f"coast_s must be a duration >= 0 s (0: no coasting), got {self.coast_s!r}"
            )
        for name in ("threshold_px", "focal_px", "L_rho"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InvalidParameterError(f"{name} must be positive, got {value!r}")
        choose_alpha_star(0.0, self.alpha_star)


@dataclass(frozen=True)
class Command:
    """What :meth:`VisualHomingController.step` returns (SI units; NaN where not measured)."""

    v: float  # m/s
    omega: float  # rad/s
    status: str
    message: str = ""
    rho_bar: float = math.nan
    alpha: float = math.nan
    phi: float = math.nan
    psi: float = math.nan
    rho_hat: float = math.nan  # m
    n_correspondences: int = 0
    n_inliers: int = 0
    E_cv: NDArray | None = None
    sigma_pos_m: float = math.nan  # 1-sigma of the position estimate (state filter)
    sigma_phi: float = math.nan  # 1-sigma of the heading estimate, rad
    mode: str = APPROACH
    inlier_ids: NDArray | None = None  # ids of the correspondences E_cv's estimate kept
    coasting: bool = False  # no measurement: the state filter's prediction drove the law

    @property
    def ok(self) -> bool:
        """The robot may execute the command (moving, aligning, or arrived and holding)."""
        return self.status in (OK, ARRIVED)


@dataclass(frozen=True)
class Replenishment:
    """Outcome of :meth:`VisualHomingController.add_points`: how many candidate matches were
    offered, failed the epipolar check against the current state, were ill-conditioned in the
    transfer, and were added (their ids in ``added_ids``)."""

    n_candidates: int
    n_epipolar_rejected: int
    n_ill_conditioned: int
    added_ids: NDArray

    @property
    def n_added(self) -> int:
        return int(len(self.added_ids))


@dataclass(frozen=True)
class Initialization:
    """Outcome of :meth:`VisualHomingController.initialize`."""

    virtual: VirtualTarget
    E_ct0: NDArray
    n_matches: int
    n_inliers: int
    alpha_star: float
    state0: CvState
    y_ratio: float  # Y / rho0 used for the virtual view


#: ``Y = AUTO_Y_FACTOR x`` the median scene depth, clipped to ``AUTO_Y_RANGE`` (in units of
#: rho0). Measured (0.5 and 1 px, 10% outliers, 3 starts x 4 seeds, 4 scenes of 150 points
#: with depths 2-5, 4-12, 10-30 and 3-25 m): the best ``Y / rho0`` is 0.1-0.25 on every scene,
#: and the published 1 is 2-7x worse. The depth rule alone picked 0.5-0.8 on the far scene
#: (30 / 65 mm median at 0.5 / 1 px against 9.5-11 / 22-26 mm at 0.15-0.2), hence the upper
#: clip at 0.2; below 0.1 the far scene gave cheirality failures at 1 px.
AUTO_Y_FACTOR = 0.25
AUTO_Y_RANGE = (0.05, 0.2)


def scene_height_ratio(E_ct0: NDArray, x_c: NDArray, x_t: NDArray) -> float:
    """``Y / rho0`` from the scene depth: ``AUTO_Y_FACTOR`` times the median depth of the
    matched points in the target view, in units of the baseline ``rho0`` (triangulated with
    the cheirality-chosen pose of ``E_ct0``, whose unit translation *is* ``rho0``), clipped to
    ``AUTO_Y_RANGE``."""
    R, t, front = decompose_essential(E_ct0, x_c, x_t)
    _, depth_t = triangulate_depths(R, t, x_c[front], x_t[front])
    depth = float(np.nanmedian(depth_t)) if np.any(np.isfinite(depth_t)) else 1.0
    return float(np.clip(AUTO_Y_FACTOR * depth, *AUTO_Y_RANGE))


class VisualHomingController:
    """Drives the robot to the pose of the target image (see the module docstring)."""

    def __init__(self, config: HomingConfig | None = None) -> None:
        self.config = config or HomingConfig()
        cfg = self.config
        kw: dict[str, Any] = {"threshold": cfg.threshold_px / cfg.focal_px}
        seeded = cfg.solver != "opencv"
        if seeded:
            kw["seed"] = cfg.seed
        self.estimator = make_estimator(cfg.solver, **kw)
        self.ct_estimator = make_estimator(_E_CT_SOLVER[cfg.solver], **kw)
        self.law = PolarLaw(cfg.gains, cfg.saturation)
        if isinstance(cfg.observer, str):
            kwargs = {"L_rho": cfg.L_rho} if cfg.observer == "paper" else {}
            self.observer: ScaleObserver = make_observer(cfg.observer, **kwargs)
        else:
            self.observer = cfg.observer
        floor = cfg.position_floor_m
        self.filter = StateFilter(min_sigma_m=floor or 0.0) if cfg.state_filter else None
        self.last_filtered = None
        radius = {} if floor is None else {"min_radius_m": floor}
        self.terminal = TerminalPhase(**radius) if cfg.terminal_phase else None
        self.init: Initialization | None = None
        self._virtual_ids: NDArray | None = None
        self._virtual_pts: NDArray | None = None
        self._prev: CvState | None = None
        self._last_t: float | None = None  # of the last state measurement
        self._last_cmd = (0.0, 0.0)
        self._coast = _Coast()
        self._y_scale = 1.0  # Y (m): rho_hat / rho_bar, the observer's scale
        self.n_prior_chosen = 0  # frames whose E_cv came from the prediction, not sampling

    # ------------------------------------------------------------------ initialization
    def initialize(
        self, x_c: ArrayLike, x_t: ArrayLike, ids: ArrayLike, t: float = 0.0
    ) -> Initialization:
        """Build the virtual target from the first current/target matches (row i of ``x_c``
        matches row i of ``x_t``; ``ids`` names them). Raises on failure: without a virtual
        target there is nothing to servo to, and the robot has not moved yet."""
        x_c = np.asarray(x_c, dtype=float)
        x_t = np.asarray(x_t, dtype=float)
        ids = np.asarray(ids)
        if not (len(x_c) == len(x_t) == len(ids)):
            raise InvalidParameterError(
                f"x_c, x_t and ids must have one length, got {len(x_c)}, {len(x_t)}, {len(ids)}"
            )
        est = self.ct_estimator(x_c, x_t)
        inl = est.inliers
        y_ratio = self.config.y_ratio
        if y_ratio == "auto":
            y_ratio = scene_height_ratio(est.E, x_c[inl], x_t[inl])
        vt = build_virtual_target(
            est.E, x_c[inl], x_t[inl], min_angle_deg=self.config.min_angle_deg,
            y_ratio=y_ratio,
        )  # fmt: skip
        assert vt.initial is not None
        alpha_star = float(choose_alpha_star(vt.initial.psi0, self.config.alpha_star))
        order = np.argsort(ids[inl][vt.indices])
        self._virtual_ids = ids[inl][vt.indices][order]
        self._virtual_pts = vt.points[order]
        self._alpha_star = alpha_star
        # E_cv0 is known exactly (rho_bar = 1 / y_ratio by construction): the first state.
        state0 = state_from_E_cv(vt.E_cv0, sign_hint=1.0, alpha_star=alpha_star)
        self._prev = state0
        rho_hat0 = self.observer.reset(state0)
        self._y_scale = rho_hat0 / state0.rho_bar if rho_hat0 > 0 and state0.rho_bar > 0 else 1.0
        self.last_filtered = None
        if self.filter is not None:
            self.filter.reset(state0.rho_bar, state0.phi, state0.psi)
        if self.terminal is not None:
            self.terminal.reset()
        self._last_t = float(t)
        self._last_cmd = (0.0, 0.0)
        self._coast = _Coast(t_pred=float(t))
        self.init = Initialization(
            vt, est.E, len(ids), est.n_inliers, alpha_star, state0, float(y_ratio)
        )
        return self.init

    @property
    def alpha_star(self) -> float:
        return self._alpha_star

    @property
    def virtual_ids(self) -> NDArray:
        if self._virtual_ids is None:
            raise InvalidParameterError("call initialize() first")
        return self._virtual_ids

    # ------------------------------------------------------------------ replenishment
    def add_points(
        self, x_c: ArrayLike, x_t: ArrayLike, ids: ArrayLike, epipolar_px: float | None = None
    ) -> Replenishment:
        """Add virtual points for new current/target matches, mid-run (beyond the paper).

        Each match (normalized ``x_c``, ``x_t``, new integer ``ids``) must satisfy the epipolar
        constraint of the *estimated* current-to-target geometry, ``E_ct(psi, phi)`` (Sampson
        distance <= ``epipolar_px``, default 3 x ``threshold_px``), and be well-conditioned in
        the transfer with the estimated ``E_cv`` (:func:`transfer_at_state`). The latest
        filtered state is used when the state filter is on. Ids already in use are ignored.
        """
        if self.init is None or self._prev is None:
            raise InvalidParameterError("call initialize() before add_points()")
        xc = as_homogeneous(x_c, "x_c")
        xt = as_homogeneous(x_t, "x_t")
        ids = np.asarray(ids)
        if not (len(xc) == len(xt) == len(ids)):
            raise InvalidParameterError(
                f"x_c, x_t and ids must have one length, got {len(xc)}, {len(xt)}, {len(ids)}"
            )
        assert self._virtual_ids is not None and self._virtual_pts is not None
        fresh = ~np.isin(ids, self._virtual_ids)
        xc, xt, ids = xc[fresh], xt[fresh], ids[fresh]
        f = self.last_filtered
        rho_bar, alpha, phi = (
            (f.rho_bar, f.alpha, f.phi) if f is not None
            else (self._prev.rho_bar, self._prev.alpha, self._prev.phi)
        )  # fmt: skip
        thr_px = 3.0 * self.config.threshold_px if epipolar_px is None else float(epipolar_px)
        E_ct = essential_ct(1.0, alpha, phi)  # the scale cancels in the Sampson distance
        d_px = sampson_distance(E_ct, xc, xt) * self.config.focal_px
        ep_ok = d_px <= thr_px
        pts, idx, _ = transfer_at_state(
            rho_bar, alpha, phi, xc[ep_ok], xt[ep_ok], self.config.min_angle_deg
        )
        new_ids = ids[ep_ok][idx]
        all_ids = np.concatenate([self._virtual_ids, new_ids])
        order = np.argsort(all_ids, kind="stable")
        self._virtual_ids = all_ids[order]
        self._virtual_pts = np.concatenate([self._virtual_pts, pts])[order]
        return Replenishment(
            n_candidates=len(ids),
            n_epipolar_rejected=int(np.count_nonzero(~ep_ok)),
            n_ill_conditioned=int(np.count_nonzero(ep_ok) - len(idx)),
            added_ids=new_ids,
        )

    # ------------------------------------------------------------------ the control step
    def correspondences(self, x_c: NDArray, ids: ArrayLike) -> tuple[NDArray, NDArray]:
        """Current points and their virtual partners, by id (vectorized lookup)."""
        xc, xv, _ = self.matched(np.asarray(x_c), np.asarray(ids))
        return xc, xv

    def matched(self, x_c: NDArray, ids: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        """``(x_c, x_v, ids)`` of the given points that have a virtual partner."""
        assert self._virtual_ids is not None and self._virtual_pts is not None
        pos = np.searchsorted(self._virtual_ids, ids)
        pos = np.clip(pos, 0, len(self._virtual_ids) - 1)
        found = self._virtual_ids[pos] == ids
        return x_c[found], self._virtual_pts[pos[found]], ids[found]

    def step(self, x_c: ArrayLike, ids: ArrayLike, t: float) -> Command:
        """One control period: current points (normalized, with ids) at time ``t`` (s) ->
        command. Never raises; ``status != "ok"`` means stop (the command is zero)."""
        try:
            return self._step(x_c, ids, t)
        except EpihomeError as exc:
            status = TOO_FEW if isinstance(exc, TooFewPointsError) else ESTIMATE_FAILED
            return self._stop(status, f"{type(exc).__name__}: {exc}")
        except Exception as exc:  # noqa: BLE001 (the robot must get a stop, not a traceback)
            return self._stop(ESTIMATE_FAILED, f"unexpected {type(exc).__name__}: {exc}")

    def note_stop(self) -> None:
        """The robot was stopped upstream (e.g. a bad image): predict with zero velocity."""
        self._last_cmd = (0.0, 0.0)

    def _stop(self, status: str, message: str, **kw: Any) -> Command:
        self._last_cmd = (0.0, 0.0)
        return Command(0.0, 0.0, status, message, **kw)

    def _step(self, x_c: ArrayLike, ids: ArrayLike, t: float) -> Command:
        if self.init is None:
            return self._stop(NOT_INITIALIZED, "call initialize() with the first images")
        x_c = np.asarray(x_c, dtype=float)
        if x_c.ndim != 2 or x_c.shape[1] not in (2, 3) or not np.all(np.isfinite(x_c)):
            return self._stop(BAD_INPUT, f"x_c must be finite (N, 2|3) points, got {x_c.shape}")
        if x_c.shape[1] == 2:
            x_c = np.column_stack([x_c, np.ones(len(x_c))])
        ids = np.asarray(ids)
        xc, xv, used = self.matched(x_c, ids)
        need = self.estimator.min_points
        if len(xc) < need:
            return self._stop(
                TOO_FEW, f"{len(xc)} current/virtual correspondences, the solver needs {need}",
                n_correspondences=len(xc),
            )  # fmt: skip
        t = float(t)
        est: EssentialEstimate | None = None
        state: CvState | None = None
        failure: EpihomeError | None = None
        try:
            est = self.estimator(xc, xv)
            state = self._read(est, xc, xv)
        except (NoConsensusError, DegenerateInputError, StateEstimationError) as exc:
            failure = exc
        if self.filter is not None and self.config.prior_hypothesis:
            est, state = self._against_prediction(xc, xv, est, state, t)
        if est is None or state is None:
            assert failure is not None
            if not self._can_coast(t):
                raise failure
            return self._coast_step(t, f"{type(failure).__name__}: {failure}", len(xc))
        inl = est.inliers
        c = self._coast
        # the commands held since the last measurement, averaged over the gap (one period
        # unless the controller coasted), for the observer
        dt = t - float(self._last_t if self._last_t is not None else t)
        v_prev, w_prev = self._last_cmd
        if c.since is not None and dt > 0:
            gap = t - c.t_pred
            v_prev = (c.v_dt + self._last_cmd[0] * gap) / dt
            w_prev = (c.w_dt + self._last_cmd[1] * gap) / dt
        if dt > 0:
            rho_hat = self.observer.update(state, v_prev, w_prev, dt)
        else:
            rho_hat = self.observer.reset(state)
        rho_bar, alpha, phi, psi = state.rho_bar, state.alpha, state.phi, state.psi
        sigma_pos = sigma_phi = math.nan
        if self.filter is not None:
            # the observer's scale turns the filtered rho/Y into metres
            y_scale = rho_hat / rho_bar if rho_bar > 0 and rho_hat > 0 else 1.0
            w = 1.0 / y_scale
            if t > c.t_pred:
                self.filter.predict(*self._last_cmd, t - c.t_pred, w)
            f = self.filter.update(rho_bar, phi, psi, w)
            rho_bar, alpha, phi, psi = f.rho_bar, f.alpha, f.phi, f.psi
            rho_hat, sigma_pos, sigma_phi = rho_bar * y_scale, f.sigma_pos_m, f.sigma_phi
            self.last_filtered = f
            self._y_scale = y_scale
        v, omega, mode, status = self._command(rho_hat, alpha, phi)
        self._prev = state
        self._last_t = t
        self._last_cmd = (v, omega)
        self._coast = _Coast(t_pred=t)
        return Command(
            v, omega, status, "", float(rho_bar), float(alpha), float(phi), float(psi),
            float(rho_hat), len(xc), est.n_inliers, state.E, sigma_pos, sigma_phi, mode,
            used[inl],
        )  # fmt: skip

    def _read(self, est: EssentialEstimate, xc: NDArray, xv: NDArray) -> CvState:
        inl = est.inliers
        return state_from_E_cv(
            est.E, previous=self._prev, x_c=xc[inl], x_v=xv[inl], alpha_star=self._alpha_star
        )

    def _against_prediction(
        self, xc: NDArray, xv: NDArray, est: EssentialEstimate | None, state: CvState | None,
        t: float,
    ) -> tuple[EssentialEstimate | None, CvState | None]:  # fmt: skip
        """The sampled estimate if the filter's gate accepts it; else the model refined from
        the prediction, if it explains the points nearly as well (within 10% or 2 inliers of
        the sampled one, or a consensus when there was none) and the gate accepts it."""
        assert self.filter is not None
        w, dt = 1.0 / self._y_scale, t - self._coast.t_pred
        v, omega = self._last_cmd
        if state is not None and self.filter.would_accept(
            state.rho_bar, state.phi, state.psi, v, omega, dt, w
        ):
            return est, state
        refine = getattr(self.estimator, "refine", None)
        if refine is None:
            return est, state
        p = self.filter.predicted(v, omega, dt, w)
        try:
            alt = refine(xc, xv, essential_cv(p.rho_bar, p.alpha, p.phi, 1.0))
            need = (
                est.n_inliers - max(2, round(0.1 * est.n_inliers)) if est is not None
                else self.estimator.needed_inliers(len(xc), 1)
            )  # fmt: skip
            if alt.n_inliers < max(need, self.estimator.min_points + 2):
                return est, state
            alt_state = self._read(alt, xc, xv)
        except (NoConsensusError, DegenerateInputError, StateEstimationError):
            return est, state
        if not self.filter.would_accept(
            alt_state.rho_bar, alt_state.phi, alt_state.psi, v, omega, dt, w
        ):
            return est, state
        self.n_prior_chosen += 1
        return alt, alt_state

    def _command(self, rho_hat: float, alpha: float, phi: float) -> tuple[float, float, str, str]:
        """The law, then the terminal phase: ``(v, omega, mode, status)``."""
        v, omega = self.law(rho_hat, alpha, phi, self._alpha_star)
        v, omega = float(v), float(omega)
        mode, status = APPROACH, OK
        if self.terminal is not None:
            # "inside its own uncertainty": the online per-frame position noise (which bounds
            # the heading-coupled bias of the transfer), not the filter's smaller sigma
            f = self.last_filtered
            sigma = f.sigma_meas_m if f is not None and f.sigma_meas_m == f.sigma_meas_m else 0.0
            v, omega, mode = self.terminal(rho_hat, sigma, phi, v, omega)
            status = ARRIVED if mode == ARRIVED else OK
        return v, omega, mode, status

    def _can_coast(self, t: float) -> bool:
        if self.filter is None or self.config.coast_s <= 0 or self._last_t is None:
            return False
        since = self._coast.since if self._coast.since is not None else self._last_t
        return t - since <= self.config.coast_s

    def _coast_step(self, t: float, why: str, n_corr: int) -> Command:
        """No measurement this frame: the filter's prediction drives the law (the state
        filter's model is the commanded motion), and the gap is remembered for the observer."""
        assert self.filter is not None
        c = self._coast
        if c.since is None:
            c.since = self._last_t
        dt = t - c.t_pred
        y_scale = self._y_scale
        if dt > 0:
            self.filter.predict(*self._last_cmd, dt, 1.0 / y_scale)
            c.v_dt += self._last_cmd[0] * dt
            c.w_dt += self._last_cmd[1] * dt
            c.t_pred = t
        f = self.filter.output(1.0 / y_scale, accepted=False)
        self.last_filtered = f
        rho_hat = f.rho_bar * y_scale
        v, omega, mode, _ = self._command(rho_hat, f.alpha, f.phi)
        status = OK  # arrival is declared on a measurement, not on a prediction
        self._last_cmd = (v, omega)
        return Command(
            v, omega, status, f"coasting on the filter's prediction: {why}", f.rho_bar,
            f.alpha, f.phi, f.psi, rho_hat, n_corr, 0, None, f.sigma_pos_m, f.sigma_phi, mode,
            coasting=True,
        )  # fmt: skip


@dataclass
class _Coast:
    """Bookkeeping of a coast: when it began (time of the last measurement), the time the
    filter was last predicted to, and the commanded ``v dt`` / ``omega dt`` summed over the
    coasted periods (m, rad)."""

    since: float | None = None
    t_pred: float = 0.0
    v_dt: float = 0.0
    w_dt: float = 0.0
