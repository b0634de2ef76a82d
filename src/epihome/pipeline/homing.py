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
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from epihome.checks import check_fields, checked, choice, flag, integer, number
from epihome.control.law import Gains, PolarLaw, Saturation, choose_alpha_star
from epihome.control.limits import CommandLimiter, RobotLimits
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
from epihome.estimation.consistency import InlierConsistency
from epihome.estimation.decompose import triangulate_depths
from epihome.observer.scale import OBSERVERS, ScaleObserver, make_observer
from epihome.robot.kinematics import wrap_angle
from epihome.state.essential import essential_ct, essential_cv
from epihome.state.filter import FilteredState, StateFilter
from epihome.state.reading import CvState, initial_state_from_E_ct, state_from_E_cv
from epihome.state.target_view import TargetViewMatch, compare_with_target
from epihome.state.virtual_target import VirtualTarget, build_virtual_target, transfer_at_state

#: E_cv solver -> the solver used once for E_ct0 (planar motion has its own minimal solver).
_E_CT_SOLVER = {"upright": "planar", "5point": "5point", "8point": "8point", "opencv": "opencv",
                "8point_lsq": "8point_lsq"}  # fmt: skip

OK = "ok"
TOO_FEW = "too few correspondences"
ESTIMATE_FAILED = "estimate failed"
BAD_INPUT = "bad input"
NOT_INITIALIZED = "not initialized"
CLOSED = "closed"
UNCONFIRMED = "arrival not confirmed"
NO_BASELINE = "no baseline"
INCONSISTENT = "tracks inconsistent"
JUMPED = "estimate jumped"


_POSITIVE_PX = number("px", positive=True)
_OPTIONAL_M = number("m", positive=True, optional=True)


@dataclass(frozen=True)
class HomingConfig:
    """Settings of the controller.

    ``solver``: E_cv estimator, ``"upright"`` (3-point, structure-aware), ``"5point"``
    (general five-point LO-MSAC with manifold refinement), ``"8point"``, ``"opencv"``
    (OpenCV's five-point RANSAC) or ``"8point_lsq"`` (the linear 8-point on all points, no
    rejection, as the paper's simulations); E_ct0 uses the planar 2-point solver with
    ``upright``, the same estimator otherwise.
    ``threshold_px`` and ``focal_px`` give the RANSAC inlier threshold (Sampson distance, px).
    ``observer``: ``"lsq"`` (ours), ``"paper"`` or ``"none"`` (or an instance); ``L_rho`` the
    paper observer's gain. ``min_angle_deg``: conditioning filter of the transfer. ``seed``
    makes RANSAC repeatable. ``state_filter`` and ``terminal_phase`` are epihome's additions
    (default on); :meth:`published` gives exactly the published scheme.
    """

    gains: Gains = field(default_factory=Gains)
    saturation: Saturation | None = None
    solver: str = checked("upright", choice(_E_CT_SOLVER))
    threshold_px: float = checked(1.0, _POSITIVE_PX)
    focal_px: float = checked(640.0, _POSITIVE_PX)
    observer: str | ScaleObserver = "lsq"
    L_rho: float = checked(0.5, number("1/s", positive=True))
    min_angle_deg: float = checked(2.0, number("deg", lo=0.0, hi=90.0, hi_open=True))
    # Y / rho0, the virtual view's height in units of rho0: 1 as published, or "auto" =
    # AUTO_Y_FACTOR x the median depth of the scene in the target view (in units of rho0)
    y_ratio: float | str = "auto"
    alpha_star: str = "auto"
    seed: int | None = checked(0, integer(lo=0, optional=True, none_means="unseeded"))
    # Beyond the published scheme (each switchable; all off = exactly as published):
    # EKF on (x/Y, z/Y, phi) with the commanded velocities
    state_filter: bool = checked(True, flag())
    # stop translating and align phi inside the uncertainty
    terminal_phase: bool = checked(True, flag())
    # smallest 1-sigma (m) of one frame's position: floors the filter's measurement noise and
    # the terminal radius; None = no filter floor and a 0.5 mm terminal radius (synthetic
    # points with white noise); images need more (tracking drift is correlated)
    position_floor_m: float | None = checked(None, _OPTIONAL_M)
    # smallest radius (m) of the terminal phase (v = 0 inside it): None = position_floor_m
    # (0.5 mm without a floor). The phase is entered within max(this, sigma_pos) of the goal,
    # so below the filter's position sigma it changes nothing
    terminal_radius_m: float | None = checked(None, _OPTIONAL_M)
    # with the state filter: a frame whose E_cv cannot be estimated or read (no consensus,
    # degenerate sample, cheirality) is bridged on the filter's prediction for at most this
    # long (s) before the robot stops; 0 = stop at once (as published)
    coast_s: float = checked(0.5, number("s", lo=0.0, example="0 (no coasting) or 0.5"))
    # with the state filter: when the sampled E_cv contradicts the filter's prediction (or
    # none was found), refine the model the prediction implies on the same points and take
    # it if it explains them nearly as well: near-planar point sets have two E's that fit
    # them, and RANSAC picks either
    prior_hypothesis: bool = checked(True, flag())
    # Safety of the command (see the module docstring). ``limits``: speed and acceleration
    # bounds of the robot (None: the unbounded law, as published)
    limits: RobotLimits | None = field(default_factory=RobotLimits.p3dx)
    # longest accepted interval between two frames' timestamps (s)
    max_gap_s: float = checked(0.5, number("s", positive=True))
    # arrival is reported only if the image agrees: median offset (px) of the current points
    # from the target image after derotation; None = max(2, threshold_px)
    arrive_match_px: float | None = checked(
        None, number("px", positive=True, optional=True, none_means="max(2, threshold_px)")
    )
    # scale observers refuse and rate-limit implausible scale samples (the paper observer does
    # not, as published)
    robust_scale: bool = checked(True, flag())
    # stop when the RANSAC inlier fraction (last 5 frames) falls below this fraction of the
    # run's first frames: the tracks no longer fit one camera motion, the signature of a
    # calibration error (:class:`~epihome.estimation.consistency.InlierConsistency`); None = off
    min_inlier_retention: float | None = checked(
        0.5, number(lo=0.0, lo_open=True, hi=1.0, hi_open=True, optional=True, example="0.5")
    )
    # the camera's distance ahead of the robot's rotation axis (m): the state filter's motion
    # model swings it sideways when the robot turns (0: on the axis, as in the method)
    camera_offset_m: float = checked(0.0, number("m ahead of the rotation axis"))
    # with the state filter: when it re-initializes on the measurement (its gate rejected
    # several in a row), the position may move by at most this fraction (plus the scale's
    # relative 1-sigma) of the predicted distance to the goal, or state_jump_floor_m (m) if
    # more; a larger jump latches a stop
    # ("estimate jumped") until the next initialize(); None = off. See the module docstring
    max_state_jump: float | None = checked(
        0.1, number("fraction of the distance", positive=True, optional=True, example="0.1")
    )
    state_jump_floor_m: float = checked(0.02, number("m", lo=0.0, example="0.02"))

    @classmethod
    def published(cls, **kw: Any) -> HomingConfig:
        """Exactly the published scheme: paper observer, no filter, no terminal phase, the
        unbounded law (``limits=None`` unless given)."""
        kw.setdefault("observer", "paper")
        kw.setdefault("y_ratio", 1.0)
        kw.setdefault("limits", None)
        kw.setdefault("robust_scale", False)
        kw.setdefault("min_inlier_retention", None)
        return cls(
            state_filter=False, terminal_phase=False, coast_s=0.0, prior_hypothesis=False, **kw
        )

    @classmethod
    def ours(cls, **kw: Any) -> HomingConfig:
        """epihome's scheme: integral scale estimator, state filter, terminal phase."""
        kw.setdefault("observer", "lsq")
        return cls(state_filter=True, terminal_phase=True, **kw)

    def __post_init__(self) -> None:
        check_fields(self)
        if self.y_ratio != "auto" and not (
            isinstance(self.y_ratio, int | float) and not isinstance(self.y_ratio, bool)
            and math.isfinite(self.y_ratio) and self.y_ratio > 0
        ):  # fmt: skip
            raise InvalidParameterError(
                f"y_ratio (Y / rho0) must be a positive number or 'auto', got {self.y_ratio!r}"
            )
        if not isinstance(self.gains, Gains):
            raise InvalidParameterError(
                f"gains must be a Gains, got {type(self.gains).__name__}; e.g. Gains(0.03, 0.1, "
                "0.2)"
            )
        if self.limits is not None and not isinstance(self.limits, RobotLimits):
            raise InvalidParameterError(
                f"limits must be a RobotLimits or None, got {type(self.limits).__name__}; "
                "e.g. RobotLimits.p3dx()"
            )
        choose_alpha_star(0.0, self.alpha_star)
        if isinstance(self.observer, str) and self.observer not in OBSERVERS:
            raise InvalidParameterError(  # here, not at the first frame
                f"observer must be one of {', '.join(OBSERVERS)} (or a ScaleObserver), got "
                f"{self.observer!r}"
            )

    @property
    def match_px(self) -> float:
        """The arrival check's bound (px): ``arrive_match_px`` or ``max(2, threshold_px)``."""
        if self.arrive_match_px is not None:
            return float(self.arrive_match_px)
        return max(2.0, float(self.threshold_px))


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
    limited: bool = False  # RobotLimits changed the law's command (``message`` says how)
    scale_m: float = math.nan  # Y, the scale of rho_bar (m), as the observer estimates it
    sigma_scale_m: float = math.nan  # its 1-sigma (m); NaN where the observer has none
    view_offset_px: float = math.nan  # median offset from the target view (arrival check)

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
class TargetRefinement:
    """Outcome of :meth:`VisualHomingController.refine_target`: ``accepted`` (the virtual
    target was rebuilt), ``reason`` (why not, or ""), the current/target matches offered and
    the inliers of their ``E_ct``, the parallax (median offset after derotation, px), and the
    new reading against the filter's: bearing and heading differences (rad) and the lateral
    position difference (m), with the bounds they were held to."""

    accepted: bool
    reason: str
    n_matches: int = 0
    n_inliers: int = 0
    parallax_px: float = math.nan
    d_psi: float = math.nan
    d_phi: float = math.nan
    lateral_m: float = math.nan
    lateral_bound_m: float = math.nan
    phi_bound: float = math.nan
    n_virtual: int = 0


@dataclass(frozen=True)
class Initialization:
    """Outcome of :meth:`VisualHomingController.initialize`."""

    virtual: VirtualTarget | None
    E_ct0: NDArray | None
    n_matches: int
    n_inliers: int
    alpha_star: float
    state0: CvState | None
    y_ratio: float  # Y / rho0 used for the virtual view
    # the first view already matched the target view: no virtual target was built
    at_goal: TargetViewMatch | None = None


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


def _points(value: ArrayLike, name: str) -> NDArray:
    """``(N, 3)`` finite homogeneous points, or InvalidParameterError naming the problem."""
    if value is None:
        raise InvalidParameterError(
            f"{name} is None: pass an (N, 2) or (N, 3) array of normalized image points"
        )
    try:
        return as_homogeneous(value, name)
    except InvalidParameterError:
        raise
    except DegenerateInputError as exc:  # NaN/inf or points at infinity: bad input here
        raise InvalidParameterError(str(exc)) from None
    except (TypeError, ValueError) as exc:
        raise InvalidParameterError(
            f"{name} must be an (N, 2) or (N, 3) array of numbers: {exc}"
        ) from None


def _ids(value: ArrayLike, n: int, name: str = "ids") -> NDArray:
    """A 1-D array of ``n`` distinct integer ids, or InvalidParameterError naming the problem."""
    if value is None:
        raise InvalidParameterError(f"{name} is None: pass one integer id per point")
    ids = np.asarray(value)
    if ids.ndim != 1 or len(ids) != n:
        raise InvalidParameterError(
            f"{name} must be one id per point: {n} points, {name} of shape {ids.shape}"
        )
    if ids.dtype.kind not in "iu":
        if ids.dtype.kind == "f" and np.all(np.isfinite(ids)) and np.all(ids == np.round(ids)):
            ids = ids.astype(np.int64)
        elif n:
            raise InvalidParameterError(
                f"{name} must be integers (a track or scene point index), got dtype {ids.dtype}"
            )
        else:
            ids = ids.astype(np.int64)
    if n > 1:
        srt = np.sort(ids)
        dup = srt[1:][srt[1:] == srt[:-1]]
        if dup.size:
            raise InvalidParameterError(
                f"{name} repeat: {np.unique(dup).size} id(s) occur more than once (first "
                f"{int(dup[0])}); each id names one point, give each match once"
            )
    return ids


class VisualHomingController:
    """Drives the robot to the pose of the target image (see the module docstring).

    A context manager: :meth:`close` (or the end of the ``with`` block) makes every later
    :meth:`step` return status ``"closed"`` with zero velocity.
    """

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
            kwargs: dict[str, Any] = {}
            if cfg.observer == "paper":
                kwargs = {"L_rho": cfg.L_rho, "robust": cfg.robust_scale}
            self.observer: ScaleObserver = make_observer(cfg.observer, **kwargs)
        else:
            self.observer = cfg.observer
        floor = cfg.position_floor_m
        self.filter = (
            StateFilter(min_sigma_m=floor or 0.0, camera_offset_m=cfg.camera_offset_m)
            if cfg.state_filter
            else None
        )
        self.last_filtered = None
        r_min = cfg.terminal_radius_m if cfg.terminal_radius_m is not None else floor
        radius = {} if r_min is None else {"min_radius_m": r_min}
        g = cfg.gains
        self.terminal = (
            TerminalPhase.for_gains(g.k_rho, g.k_phi, g.k_alpha, **radius)
            if cfg.terminal_phase else None
        )  # fmt: skip
        self.limiter = CommandLimiter(cfg.limits) if cfg.limits is not None else None
        retention = cfg.min_inlier_retention
        self.consistency = InlierConsistency(retention) if retention is not None else None
        self.init: Initialization | None = None
        self._virtual_ids: NDArray | None = None
        self._virtual_pts: NDArray | None = None
        self._target_ids = np.empty(0, dtype=np.int64)  # sorted; every id seen in the target
        self._target_pts = np.empty((0, 3))
        self._prev: CvState | None = None
        self._last_t: float | None = None  # of the last state measurement
        self._last_cmd = (0.0, 0.0)  # the command sent (after the limits)
        self._coast = _Coast()
        self._y_scale = 1.0  # Y (m): rho_hat / rho_bar, the observer's scale
        self._clock: float | None = None  # timestamp of the last admitted frame
        self._refused_t: float | None = None  # of the last refused frame, if the last was
        self._restart = False  # the next good frame restarts the observer and the filter
        self._first_frame = False
        self._closed = False
        self._at_goal = False
        self._view_aligned = False  # the terminal alignment was entered on the image
        self._jumped: str | None = None  # why the estimate was refused for good (latched)
        self.n_prior_chosen = 0  # frames whose E_cv came from the prediction, not sampling

    # ------------------------------------------------------------------ lifecycle
    def close(self) -> None:
        """Stop for good: every later :meth:`step` is zero with status ``"closed"``."""
        self._closed = True

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> VisualHomingController:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def at_goal(self) -> bool:
        """The first view matched the target view: no virtual target, align in place."""
        return self._at_goal

    # ------------------------------------------------------------------ initialization
    def initialize(
        self, x_c: ArrayLike, x_t: ArrayLike, ids: ArrayLike, t: float = 0.0
    ) -> Initialization:
        """Build the virtual target from the first current/target matches (row i of ``x_c``
        matches row i of ``x_t``; ``ids`` names them: distinct integers). Raises on failure
        (:class:`InvalidParameterError` for malformed input): without a virtual target there
        is nothing to servo to, and the robot has not moved yet.

        If the two views already match (no parallax after derotation, within
        ``arrive_match_px``), no virtual target is built (``Initialization.at_goal``): there is
        no baseline for ``E_ct0``, and the robot is at the target position."""
        if self._closed:
            raise InvalidParameterError("the controller is closed: build a new one")
        x_c = _points(x_c, "x_c")
        x_t = _points(x_t, "x_t")
        if len(x_c) != len(x_t):
            raise InvalidParameterError(
                f"x_c and x_t must have one row per match, got {len(x_c)} and {len(x_t)} rows"
            )
        ids = _ids(ids, len(x_c))
        t = float(t)
        if not math.isfinite(t):
            raise InvalidParameterError(f"t = {t!r}: the start time must be finite (s)")
        if len(x_c) == 0:
            raise TooFewPointsError("no matches between the current and the target view")
        self._reset_run(t)
        order = np.argsort(ids)
        self._target_ids, self._target_pts = ids[order], x_t[order]
        match = compare_with_target(x_c, x_t)
        if match.offset * self.config.focal_px <= self.config.match_px:
            return self._init_at_goal(match, ids, t)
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
        if self.filter is not None:
            self.filter.reset(state0.rho_bar, state0.phi, state0.psi)
        self.init = Initialization(
            vt, est.E, len(ids), est.n_inliers, alpha_star, state0, float(y_ratio)
        )
        return self.init

    def _reset_run(self, t: float) -> None:
        self.init = None
        self._jumped = None
        self._at_goal = False
        self._view_aligned = False
        self._virtual_ids = np.empty(0, dtype=np.int64)
        self._virtual_pts = np.empty((0, 3))
        self._prev = None
        self.last_filtered = None
        if self.terminal is not None:
            self.terminal.reset()
        if self.limiter is not None:
            self.limiter.reset(t)
        if self.consistency is not None:
            self.consistency.reset()
        self._last_t = self._clock = t
        self._refused_t = None
        self._first_frame = True
        self._restart = False
        self._last_cmd = (0.0, 0.0)
        self._coast = _Coast(t_pred=t)

    def _init_at_goal(self, match: TargetViewMatch, ids: NDArray, t: float) -> Initialization:
        self._at_goal = True
        self._alpha_star = 0.0
        if self.terminal is not None:
            self.terminal.start_aligned()
        self.init = Initialization(
            None, None, len(ids), len(ids), 0.0, None, math.nan, at_goal=match
        )
        return self.init

    @property
    def alpha_star(self) -> float:
        return self._alpha_star

    @property
    def virtual_ids(self) -> NDArray:
        """Sorted ids that have a virtual point."""
        if self._virtual_ids is None:
            raise InvalidParameterError("call initialize() first")
        return self._virtual_ids

    @property
    def target_ids(self) -> NDArray:
        """Sorted ids whose target-view position is known (the arrival check uses them)."""
        return self._target_ids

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
        xc = _points(x_c, "x_c")
        xt = _points(x_t, "x_t")
        if len(xc) != len(xt):
            raise InvalidParameterError(
                f"x_c and x_t must have one row per match, got {len(xc)} and {len(xt)} rows"
            )
        ids = _ids(ids, len(xc))
        assert self._virtual_ids is not None and self._virtual_pts is not None
        fresh = ~np.isin(ids, self._virtual_ids)
        xc, xt, ids = xc[fresh], xt[fresh], ids[fresh]
        self._add_target(ids, xt)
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
        self._virtual_ids, self._virtual_pts = _merge(
            self._virtual_ids, self._virtual_pts, new_ids, pts
        )
        return Replenishment(
            n_candidates=len(ids),
            n_epipolar_rejected=int(np.count_nonzero(~ep_ok)),
            n_ill_conditioned=int(np.count_nonzero(ep_ok) - len(idx)),
            added_ids=new_ids,
        )

    def refine_target(
        self, x_c: ArrayLike, ids: ArrayLike, *, min_inliers: int = 60,
        min_parallax_px: float = 8.0, n_sigma: float = 3.0, lateral_floor_m: float = 0.01,
        phi_floor_deg: float = 0.2,
    ) -> TargetRefinement:  # fmt: skip
        """Rebuild the virtual target from the current view (beyond the paper).

        The virtual target built at t = 0 carries the error of ``E_ct0``, estimated from a
        few wide-baseline matches, and nothing corrects it later. Closer to the target, the
        current points that have a target-view position (in the image loop the tracks, each
        named after its target feature) give a new ``E_ct`` from many more matches. Its
        reading ``(psi, alpha, phi)`` (:func:`initial_state_from_E_ct`, the cheirality of the
        inliers fixing the sign) must agree with the filtered state: the lateral position
        difference ``rho_hat |sin(psi - psi_f)|`` within ``n_sigma`` times the filter's
        position sigma or ``lateral_floor_m``, and ``|phi - phi_f|`` within ``n_sigma`` times
        its heading sigma or ``phi_floor_deg`` (floors, because the filter's sigmas do not
        contain the old target's bias, which is what is being corrected).

        Accepted, every inlier is transferred afresh with ``E_cv(rho_bar, alpha, phi)``
        (:func:`transfer_at_state`; ``rho_bar`` as the last step read it, since ``E_ct`` has
        no scale: call this right after :meth:`step` on the same view) and these points
        replace the virtual target. Their reading is the new state by construction, so the
        state moves by no more than the agreement allowed. At the goal itself every virtual
        target reads exactly zero (its points lie on the target view's epipolar lines by
        construction): what a rebuilt target changes is the reading on the way there.

        Refused (``accepted`` False, the virtual target unchanged) with fewer than
        ``min_inliers`` matches or inliers, a parallax below ``min_parallax_px`` (the
        baseline no longer determines ``E_ct``: near the goal), no filtered state, or no
        agreement; ``reason`` says which.
        """
        if self.init is None or self._prev is None or self._at_goal:
            return TargetRefinement(False, "no virtual target to refine (not initialized)")
        f = self.last_filtered
        if f is None or not (math.isfinite(f.sigma_pos_m) and math.isfinite(f.sigma_phi)):
            return TargetRefinement(False, "no filtered state (state_filter off?)")
        x_c = _points(x_c, "x_c")
        ids = _ids(ids, len(x_c))
        found, pos = _lookup(self._target_ids, ids)
        xc, xt, mid = x_c[found], self._target_pts[pos[found]], ids[found]
        n = len(xc)
        if n < min_inliers:
            return TargetRefinement(False, f"{n} target matches, fewer than {min_inliers}", n)
        parallax = compare_with_target(xc, xt).offset * self.config.focal_px
        if not parallax >= min_parallax_px:
            return TargetRefinement(
                False, f"parallax {parallax:.1f} px < {min_parallax_px:g} px: no baseline for "
                "E_ct", n, parallax_px=parallax,
            )  # fmt: skip
        try:
            est = self.ct_estimator(xc, xt)
            inl = est.inliers
            if est.n_inliers < min_inliers:
                return TargetRefinement(
                    False, f"{est.n_inliers} inliers of E_ct, fewer than {min_inliers}", n,
                    est.n_inliers, parallax,
                )  # fmt: skip
            new = initial_state_from_E_ct(est.E, xc[inl], xt[inl], alpha_star=self._alpha_star)
        except (NoConsensusError, DegenerateInputError, StateEstimationError) as exc:
            return TargetRefinement(False, f"E_ct: {type(exc).__name__}: {exc}", n)
        y_scale = self._y_scale if math.isfinite(self._y_scale) else 1.0
        rho_hat = f.rho_bar * y_scale
        d_psi = float(wrap_angle(new.psi0 - f.psi))
        d_phi = float(wrap_angle(new.phi0 - f.phi))
        lateral = rho_hat * abs(math.sin(d_psi))
        lat_bound = max(n_sigma * f.sigma_pos_m, lateral_floor_m)
        phi_bound = max(n_sigma * f.sigma_phi, math.radians(phi_floor_deg))
        report = {
            "n_matches": n, "n_inliers": est.n_inliers, "parallax_px": parallax,
            "d_psi": d_psi, "d_phi": d_phi, "lateral_m": lateral,
            "lateral_bound_m": lat_bound, "phi_bound": phi_bound,
        }  # fmt: skip
        if not (lateral <= lat_bound and abs(d_phi) <= phi_bound):
            why = (
                f"E_ct disagrees with the filter: lateral {1e3 * lateral:.1f} mm (bound "
                f"{1e3 * lat_bound:.1f}), heading {math.degrees(d_phi):+.3f} deg (bound "
                f"{math.degrees(phi_bound):.3f})"
            )
            return TargetRefinement(False, why, **report)
        pts, idx, _ = transfer_at_state(
            self._prev.rho_bar, new.alpha0, new.phi0, xc[inl], xt[inl], self.config.min_angle_deg
        )
        if len(idx) < min_inliers:
            return TargetRefinement(
                False, f"{len(idx)} well-conditioned virtual points, fewer than {min_inliers}",
                **report,
            )  # fmt: skip
        new_ids = mid[inl][idx]
        order = np.argsort(new_ids)
        self._virtual_ids, self._virtual_pts = new_ids[order], pts[order]
        return TargetRefinement(True, "", n_virtual=len(idx), **report)

    def _add_target(self, ids: NDArray, x_t: NDArray) -> None:
        new = ~np.isin(ids, self._target_ids)
        self._target_ids, self._target_pts = _merge(
            self._target_ids, self._target_pts, ids[new], x_t[new]
        )

    # ------------------------------------------------------------------ the control step
    def correspondences(self, x_c: NDArray, ids: ArrayLike) -> tuple[NDArray, NDArray]:
        """Current points and their virtual partners, by id (vectorized lookup)."""
        xc, xv, _ = self.matched(np.asarray(x_c), np.asarray(ids))
        return xc, xv

    def matched(self, x_c: NDArray, ids: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        """``(x_c, x_v, ids)`` of the given points that have a virtual partner."""
        assert self._virtual_ids is not None and self._virtual_pts is not None
        found, pos = _lookup(self._virtual_ids, ids)
        return x_c[found], self._virtual_pts[pos[found]], ids[found]

    def view_match(self, x_c: NDArray, ids: NDArray) -> TargetViewMatch | None:
        """The current points against their target-view positions (None if none is known)."""
        found, pos = _lookup(self._target_ids, ids)
        if not np.any(found):
            return None
        return compare_with_target(x_c[found], self._target_pts[pos[found]])

    def step(
        self, x_c: ArrayLike, ids: ArrayLike, t: float,
        motion: tuple[float, float] | None = None,
    ) -> Command:  # fmt: skip
        """One control period: current points (normalized, with ids) at time ``t`` (s) ->
        command. Never raises; ``status`` not ``"ok"``/``"arrived"`` means stop (the command is
        zero) and ``message`` says why.

        ``motion``: the robot's measured mean velocity ``(v m/s, omega rad/s)`` since the
        previous frame, for the observer and the filter's prediction. None (closed loop): the
        command last sent, which the robot executed. Open loop (replay: the robot moved by
        itself) pass odometry, or ``(0, 0)`` to predict no motion."""
        refused = self.admit(t)
        if refused is not None:
            return refused
        return self.control(x_c, ids, float(t), motion)

    def admit(self, t: float, gap_s: float | None = None) -> Command | None:
        """Check a frame's timestamp (s): None if it is accepted, else the stop command.

        ``gap_s``: a larger gap to accept for this frame alone (s; None: ``max_gap_s``), for a
        caller that knows the gap is its own doing, e.g. a node that dropped the frames in
        between while it was busy and knows the commands that moved the robot meanwhile.
        Accepted: finite, and ``0 < t - t_prev <= max_gap_s`` for ``t_prev`` the previous
        accepted frame's time or, right after a refusal, the refused frame's (so a clock that
        jumped for good is followed from its second frame on); the first frame after
        :meth:`initialize` may be up to ``FIRST_FRAME_GAP_S`` after its time (the robot has not
        moved). After a refusal the next accepted frame restarts the observer and the filter."""
        if self._closed:
            return self._stop(CLOSED, "the controller is closed: build a new one")
        try:
            t = float(t)
        except (TypeError, ValueError):
            return self._refuse(None, f"t = {t!r} is not a time: pass the frame's time in s")
        if not math.isfinite(t):
            return self._refuse(None, f"t = {t!r} s is not finite: the clock is broken")
        gap = self.config.max_gap_s
        if gap_s is not None and math.isfinite(gap_s):
            gap = max(gap, float(gap_s))
        refs = [r for r in (self._clock, self._refused_t) if r is not None]
        # the first frame may carry the time of initialize() (its image may be the first
        # image), and may come up to FIRST_FRAME_GAP_S later: feature matching in initialize()
        # takes long (0.9 s measured on a ROS 2 stream) and the robot stood still meanwhile
        if (
            not refs
            or any(0.0 < t - r <= gap for r in refs)
            or (self._first_frame and 0.0 <= t - refs[0] <= max(gap, FIRST_FRAME_GAP_S))
        ):
            self._clock, self._refused_t, self._first_frame = t, None, False
            return None
        last = self._clock if self._clock is not None else t
        if t <= last:
            why = (
                f"t = {t:.6g} s is not after the previous frame's {last:.6g} s: timestamps "
                "must increase (a clock reset or frames out of order?)"
            )
        else:
            why = (
                f"t = {t:.6g} s jumped {t - last:.6g} s past the previous frame "
                f"(max_gap_s = {gap:g} s): frames were lost or the clock jumped"
            )
        return self._refuse(t, why + "; the robot is stopped, the estimators restart on the "
                            "next frame")  # fmt: skip

    def _refuse(self, t: float | None, why: str) -> Command:
        self._refused_t = t
        self._restart = True
        return self._stop(BAD_INPUT, why)

    def control(
        self, x_c: ArrayLike, ids: ArrayLike, t: float,
        motion: tuple[float, float] | None = None,
    ) -> Command:  # fmt: skip
        """:meth:`step` after :meth:`admit` accepted ``t``. Never raises."""
        try:
            if motion is not None:
                self._last_cmd = _motion(motion)  # what moved the robot since the last frame
            return self._step(x_c, ids, t)
        except InvalidParameterError as exc:
            return self._stop(BAD_INPUT, str(exc), t=t)
        except EpihomeError as exc:
            status = TOO_FEW if isinstance(exc, TooFewPointsError) else ESTIMATE_FAILED
            return self._stop(status, f"{type(exc).__name__}: {exc}", t=t)
        except Exception as exc:  # noqa: BLE001 (the robot must get a stop, not a traceback)
            return self._stop(ESTIMATE_FAILED, f"unexpected {type(exc).__name__}: {exc}", t=t)

    def note_stop(self, t: float | None = None) -> None:
        """The robot was stopped upstream (e.g. a bad image): predict with zero velocity."""
        self._last_cmd = (0.0, 0.0)
        if self.limiter is not None:
            self.limiter.stop(t)

    def _stop(self, status: str, message: str, t: float | None = None, **kw: Any) -> Command:
        self.note_stop(t)
        return Command(0.0, 0.0, status, message, **kw)

    def _send(self, v: float, omega: float, t: float, message: str = "", **kw: Any) -> Command:
        """The law's command through the limits: what the robot is sent (and remembered)."""
        if not (math.isfinite(v) and math.isfinite(omega)):  # with or without limits
            return self._stop(ESTIMATE_FAILED, f"non-finite command ({v!r}, {omega!r})", t=t)
        limited = False
        if self.limiter is not None:
            lim = self.limiter.limit(v, omega, t)
            v, omega, limited = lim.v, lim.omega, lim.limited
            if limited:
                note = f"limited ({lim.reason})"
                message = f"{message}; {note}" if message else note
        self._last_cmd = (v, omega)
        scale_kw = {"scale_m": self._y_scale, "sigma_scale_m": self._scale_sigma()}
        return Command(v, omega, message=message, limited=limited, **scale_kw, **kw)

    def _scale_sigma(self) -> float:
        sigma = getattr(self.observer, "scale_sigma", math.nan)
        return float(sigma) if sigma is not None else math.nan

    def _step(self, x_c: ArrayLike, ids: ArrayLike, t: float) -> Command:
        if self.init is None:
            return self._stop(NOT_INITIALIZED, "call initialize() with the first images", t=t)
        if self._jumped is not None:
            return self._stop(JUMPED, self._jumped, t=t)
        x_c = _points(x_c, "x_c")
        ids = _ids(ids, len(x_c))
        if self._at_goal:
            return self._goal_step(x_c, ids, t)
        xc, xv, used = self.matched(x_c, ids)
        need = self.estimator.min_points
        if len(xc) < need:
            return self._stop(
                TOO_FEW, f"{len(xc)} current/virtual correspondences, the solver needs {need}",
                t=t, n_correspondences=len(xc),
            )  # fmt: skip
        restart, self._restart = self._restart, False
        est: EssentialEstimate | None = None
        state: CvState | None = None
        failure: EpihomeError | None = None
        try:
            est = self.estimator(xc, xv)
            state = self._read(est, xc, xv)
        except (NoConsensusError, DegenerateInputError, StateEstimationError) as exc:
            failure = exc
        if self.filter is not None and self.config.prior_hypothesis and not restart:
            est, state = self._against_prediction(xc, xv, est, state, t)
        if est is None or state is None:
            assert failure is not None
            self._restart = restart  # still to do on the next measurement
            if restart or not self._can_coast(t):
                raise failure
            return self._coast_step(t, f"{type(failure).__name__}: {failure}", len(xc))
        if self.consistency is not None:
            why = self.consistency.update(est.n_inliers, len(xc))
            if why is not None:  # nothing from this frame reaches the observer or filter
                self._restart = restart
                return self._stop(
                    INCONSISTENT, why, t=t, n_correspondences=len(xc), n_inliers=est.n_inliers
                )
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
        if restart:  # after a refused timestamp: nothing is integrated across the gap
            rho_hat = self.observer.break_segment(state)
        elif dt > 0:
            rho_hat = self.observer.update(state, v_prev, w_prev, dt)
        else:
            rho_hat = self.observer.reset(state)
        rho_bar, alpha, phi, psi = state.rho_bar, state.alpha, state.phi, state.psi
        y_scale = rho_hat / rho_bar if rho_bar > 0 and rho_hat > 0 else self._y_scale
        sigma_pos = sigma_phi = math.nan
        if self.filter is not None:
            # the observer's scale turns the filtered rho/Y into metres
            w = 1.0 / y_scale
            if restart:
                self.filter.restart(rho_bar, phi, psi)
                f = self.filter.output(w)
            else:
                if t > c.t_pred:
                    self.filter.predict(*self._last_cmd, t - c.t_pred, w)
                f = self.filter.update(rho_bar, phi, psi, w)
                why = self._jump_refused(f)
                if why is not None:
                    self._jumped = why
                    return self._stop(
                        JUMPED, why, t=t, rho_bar=float(state.rho_bar), alpha=float(state.alpha),
                        phi=float(state.phi), psi=float(state.psi), n_correspondences=len(xc),
                        n_inliers=est.n_inliers, E_cv=state.E,
                    )  # fmt: skip
            rho_bar, alpha, phi, psi = f.rho_bar, f.alpha, f.phi, f.psi
            rho_hat, sigma_pos, sigma_phi = rho_bar * y_scale, f.sigma_pos_m, f.sigma_phi
            self.last_filtered = f
        self._y_scale = y_scale
        if restart and self.terminal is not None:
            self.terminal.reset()
        mode_before = None
        if self.terminal is not None:
            self._align_on_view(x_c, ids, rho_bar, alpha)
            mode_before = self.terminal.mode
        v, omega, mode, status = self._command(rho_hat, alpha, phi)
        if mode_before not in (None, APPROACH) and mode == APPROACH:
            # the terminal phase let go: not to a law whose bearing is the unobservable one
            # (a 10 px principal-point error: 1.8 mm from the goal alpha was 173 deg off
            # alpha*, and the law asked for 0.60 rad/s)
            self._align_on_view(x_c, ids, rho_bar, alpha)
            if self.terminal is not None and self.terminal.mode != APPROACH:
                v, omega, mode, status = self._command(rho_hat, alpha, phi)
        message, offset = "", math.nan
        if status == ARRIVED:
            status, message, offset = self._confirm_arrival(x_c, ids)
            if status != ARRIVED:
                return self._stop(
                    status, message, t=t, rho_bar=float(rho_bar), alpha=float(alpha),
                    phi=float(phi), psi=float(psi), rho_hat=float(rho_hat),
                    n_correspondences=len(xc), n_inliers=est.n_inliers, E_cv=state.E,
                    mode=mode, view_offset_px=offset,
                )  # fmt: skip
        self._prev = state
        self._last_t = t
        self._coast = _Coast(t_pred=t)
        return self._send(
            v, omega, t, message, status=status, rho_bar=float(rho_bar), alpha=float(alpha),
            phi=float(phi), psi=float(psi), rho_hat=float(rho_hat), n_correspondences=len(xc),
            n_inliers=est.n_inliers, E_cv=state.E, sigma_pos_m=sigma_pos,
            sigma_phi=sigma_phi, mode=mode, inlier_ids=used[inl], view_offset_px=offset,
        )  # fmt: skip

    def _jump_refused(self, f: FilteredState) -> str | None:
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
        bound = self.config.match_px
        if term.mode == APPROACH:
            if rho_bar >= NEAR_RHO_BAR:
                return
            if abs(math.remainder(alpha - self._alpha_star, 2 * math.pi)) <= BEARING_LOST_RAD:
                return
            match = self.view_match(x_c, ids)
            if match is not None and match.offset * self.config.focal_px <= bound:
                term.start_aligned(r_enter_m=math.inf)  # no exit on the biased rho_hat
                self._view_aligned = True
        elif self._view_aligned and term.mode != ARRIVED:
            match = self.view_match(x_c, ids)
            if match is None or match.offset * self.config.focal_px > 2 * bound:
                term.reset()
                self._view_aligned = False

    def _confirm_arrival(self, x_c: NDArray, ids: NDArray) -> tuple[str, str, float]:
        """``(status, message, offset px)``: "arrived" only if the image agrees."""
        match = self.view_match(x_c, ids)
        bound = self.config.match_px
        if match is None:
            return UNCONFIRMED, "no point with a known target-view position to check", math.nan
        offset = match.offset * self.config.focal_px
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

    def _goal_step(self, x_c: NDArray, ids: NDArray, t: float) -> Command:
        """Started at the target position: align the heading read from the image directly."""
        match = self.view_match(x_c, ids)
        if match is None:
            return self._stop(TOO_FEW, "no point with a known target-view position", t=t)
        offset = match.offset * self.config.focal_px
        kw = {"phi": match.phi, "rho_bar": 0.0, "rho_hat": 0.0, "view_offset_px": offset,
              "n_correspondences": match.n_points}  # fmt: skip
        if offset > self.config.match_px:
            return self._stop(
                NOT_INITIALIZED, f"the view no longer matches the target view ({offset:.1f} "
                f"px > {self.config.match_px:g} px): initialize() again to drive back", t=t,
                **kw,
            )  # fmt: skip
        why = f"no baseline: the current view is the target view ({offset:.2f} px after derotation)"
        if self.terminal is None:  # the published scheme cannot turn in place
            if abs(match.phi) <= ARRIVE_CHECK_HEADING_RAD:
                return self._stop(ARRIVED, why, t=t, mode=ARRIVED, **kw)
            return self._stop(
                NO_BASELINE, f"{why}, turned by {math.degrees(match.phi):+.2f} deg: turn the "
                "robot, or start from a pose with parallax", t=t, **kw,
            )  # fmt: skip
        v, omega, mode = self.terminal(0.0, 0.0, match.phi, 0.0, 0.0)
        status = ARRIVED if mode == ARRIVED else OK
        return self._send(v, omega, t, why, status=status, mode=mode, **kw)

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
        """The law, then the terminal phase: ``(v, omega, mode, status)`` (before limits)."""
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
        # arrival is declared on a measurement, not on a prediction
        return self._send(
            v, omega, t, f"coasting on the filter's prediction: {why}", status=OK,
            rho_bar=f.rho_bar, alpha=f.alpha, phi=f.phi, psi=f.psi, rho_hat=rho_hat,
            n_correspondences=n_corr, sigma_pos_m=f.sigma_pos_m, sigma_phi=f.sigma_phi,
            mode=mode, coasting=True,
        )  # fmt: skip


def _motion(motion: tuple[float, float]) -> tuple[float, float]:
    try:
        v, omega = (float(m) for m in motion)
    except (TypeError, ValueError):
        raise InvalidParameterError(
            f"motion must be (v m/s, omega rad/s), got {motion!r}"
        ) from None
    if not (math.isfinite(v) and math.isfinite(omega)):
        raise InvalidParameterError(
            f"motion ({v!r}, {omega!r}) is not finite: the odometry is broken; pass (0, 0) to "
            "predict no motion"
        )
    return v, omega


#: Near the goal (rho / Y below NEAR_RHO_BAR) a bearing this far from alpha* means the position
#: is inside its own (calibration) bias: align on the image (see ``_align_on_view``).
NEAR_RHO_BAR = 0.1
BEARING_LOST_RAD = math.radians(20.0)
#: The first frame after initialize() may come this long (s) after its time.
FIRST_FRAME_GAP_S = 5.0
#: The arrival check's bound on the heading read from the image (rad): the terminal phase
#: already aligns ``phi`` to 0.05 deg; the image must agree within this.
ARRIVE_CHECK_HEADING_RAD = math.radians(1.0)


def _merge(
    ids: NDArray, pts: NDArray, new_ids: NDArray, new_pts: NDArray
) -> tuple[NDArray, NDArray]:
    """A sorted id table ``(ids, pts)`` with the rows ``(new_ids, new_pts)`` added, sorted."""
    all_ids = np.concatenate([ids, new_ids])
    order = np.argsort(all_ids, kind="stable")
    return all_ids[order], np.concatenate([pts, new_pts])[order]


def _lookup(sorted_ids: NDArray, ids: NDArray) -> tuple[NDArray, NDArray]:
    """``(found, pos)``: which ``ids`` are in ``sorted_ids`` and where (vectorized)."""
    if len(sorted_ids) == 0:
        return np.zeros(len(ids), dtype=bool), np.zeros(len(ids), dtype=np.intp)
    pos = np.clip(np.searchsorted(sorted_ids, ids), 0, len(sorted_ids) - 1)
    return sorted_ids[pos] == ids, pos


@dataclass
class _Coast:
    """Bookkeeping of a coast: when it began (time of the last measurement), the time the
    filter was last predicted to, and the commanded ``v dt`` / ``omega dt`` summed over the
    coasted periods (m, rad)."""

    since: float | None = None
    t_pred: float = 0.0
    v_dt: float = 0.0
    w_dt: float = 0.0
