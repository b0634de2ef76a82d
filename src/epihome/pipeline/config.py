"""The controller's settings (:class:`HomingConfig`), checked when built."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from epihome.checks import check_fields, checked, choice, flag, integer, number
from epihome.control.law import Gains, Saturation, choose_alpha_star
from epihome.control.limits import RobotLimits
from epihome.errors import InvalidParameterError
from epihome.observer.scale import OBSERVERS, ScaleObserver

#: E_cv solver -> the solver used once for E_ct0 (planar motion has its own minimal solver).
E_CT_SOLVER = {"upright": "planar", "5point": "5point", "8point": "8point", "opencv": "opencv",
                "8point_lsq": "8point_lsq"}  # fmt: skip

#: control laws of the controller (``HomingConfig.law``)
LAWS = ("polar", "aicardi")
_POSITIVE_PX = number("px", positive=True)
_OPTIONAL_M = number("m", positive=True, optional=True)


@dataclass(frozen=True)
class HomingConfig:
    """Settings of the controller.

    ``law``: ``"polar"`` (the published law) or ``"aicardi"`` (a baseline for comparisons:
    :class:`~epihome.control.aicardi.AicardiLaw` with the gains' ``k_rho``, ``k_alpha`` and
    ``k_beta = -k_phi``; with the terminal phase off: it is tuned for the published law).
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
    # the control law: "polar" (the published law) or "aicardi" (a baseline: the Astolfi /
    # Aicardi law of epihome.control.aicardi with k_rho, k_alpha and k_beta = -k_phi)
    law: str = checked("polar", choice(LAWS))
    solver: str = checked("upright", choice(E_CT_SOLVER))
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
    # a coasted state (no measurement, or one the filter's gate refused) drives the law only
    # while its position 1-sigma is at most this fraction of its distance (plus
    # state_jump_floor_m): the bearing is then known to about atan(fraction). A prediction
    # made with a scale that is still the prior is not (KITTI in_turn_hard with odometry:
    # coasted "ok" frames 115-175 deg off the bearing, 1-sigma 2.9 m at 2.9 m)
    coast_max_rel_sigma: float = checked(0.25, number(positive=True, example="0.25"))
    # with the state filter: when the sampled E_cv contradicts the filter's prediction (or
    # none was found), refine the model the prediction implies on the same points and take
    # it if it explains them nearly as well: near-planar point sets have two E's that fit
    # them, and RANSAC picks either
    prior_hypothesis: bool = checked(True, flag())
    # Safety of the command (see the module docstring). ``limits``: speed and acceleration
    # bounds of the robot (None: the unbounded law, as published)
    limits: RobotLimits | None = field(default_factory=RobotLimits.p3dx)
    # longest accepted interval between two frames' timestamps (s); also the oldest image
    # (now - its stamp) the controller drives on
    max_gap_s: float = checked(0.5, number("s", positive=True))
    # the camera's latency (s) when the image stamps are not trustworthy: a step's t is then
    # the image's arrival and its stamp t - latency_s (pipeline.latency); None: from the
    # stamps, step(..., t=stamp, now=now)
    latency_s: float | None = checked(
        None, number("s", lo=0.0, optional=True, none_means="from the stamps (step's now)")
    )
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
    # Bearing and heading from the target view (ours; pipeline.target_reading): each frame,
    # a robust five-point E_ct of the tracks' target matches, restricted to near-planar
    # motion (max_tilt_deg, max_elevation_deg; estimation.plausibility), gives psi and phi
    # when at least target_min_inliers support it, the points have target_min_parallax_px of
    # parallax after derotation and its 1-sigmas are within target_max_sigma_deg; the
    # virtual target's E_cv gives rho_bar, and the angles where the target view cannot
    # (near the goal). Off: every state from E_cv, as published. None (default): on in the
    # image controller (real imagery: tracking drift, few matches, out-of-plane motion), off
    # with given correspondences (there it measured no gain: 2.6-3.1 mm against 2.6-2.7 mm
    # from the published starts at 0.5 px, at 6.3 ms a step against 1.9)
    target_reading: bool | None = checked(
        None, flag(optional=True, none_means="on in the image controller, off with correspondences")
    )
    target_min_inliers: int = checked(15, integer(lo=6))
    target_min_parallax_px: float = checked(1.0, number("px", lo=0.0))
    target_max_sigma_deg: float = checked(0.5, number("deg", positive=True))
    max_tilt_deg: float = checked(10.0, number("deg", lo=0.0, lo_open=True, hi=90.0))
    max_elevation_deg: float = checked(5.0, number("deg", lo=0.0, lo_open=True, hi=90.0))
    # a usable target view tests the virtual target: their bearings and headings must agree
    # within this (or 10 sigma); a state from the virtual target alone is sent only while the
    # virtual target is not contradicted (VisualHomingController._unconfirmed)
    confirm_deg: float = checked(10.0, number("deg", positive=True))
    # inside this rho_bar (distance in units of Y) the target view's baseline is too short
    # for its bearing and heading: the virtual target gives the whole state, as the method
    # intends, until rho_bar is back beyond 1.5 x this (hysteresis: no source switching on
    # noise). In the rendered room (4x gains) the state had switched between the two sources
    # on the last 2.5 cm (the target view's 1-sigma hovering at its 0.5 deg bound) and its
    # unusable readings triggered 43 redetections there; with the hand-over, 10-13 in a run
    target_view_min_rho_bar: float = checked(0.2, number("Y", lo=0.0))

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
            state_filter=False, terminal_phase=False, coast_s=0.0, prior_hypothesis=False,
            target_reading=False, **kw,
        )  # fmt: skip

    @classmethod
    def ours(cls, **kw: Any) -> HomingConfig:
        """epihome's scheme: integral scale estimator, state filter, terminal phase."""
        kw.setdefault("observer", "lsq")
        kw.setdefault("terminal_phase", True)
        kw.setdefault("state_filter", True)
        return cls(**kw)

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
        if self.law == "aicardi":
            from epihome.control.aicardi import AicardiGains

            AicardiGains.from_gains(self.gains)  # Astolfi's conditions, or the fix
            if self.terminal_phase:
                raise InvalidParameterError(
                    "law='aicardi' needs terminal_phase=False (the terminal phase is tuned for "
                    "the published law): HomingConfig.ours(law='aicardi', terminal_phase=False)"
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
