r"""A baseline controller: homography-based homing on a scene plane, no essential matrix.

The closest rival family of epihome's scheme for planar scenes (Fang et al. 2005; Lopez-Nicolas
et al. 2010 servo on the homography of a plane between the current and the target image). This
baseline reads the pose from the homography's decomposition and drives epihome's polar law with
it, so that a comparison isolates the measurement, not the law:

- **Start.** The first frame's matches must show a dominant plane
  (:func:`~epihome.estimation.degeneracy.check_plane`: Torr's GRIC prefers a homography to an
  essential matrix). If they do not, the controller is *undefined* for this scene:
  ``initialize`` raises :class:`~epihome.errors.UndefinedControllerError` and says why.
- **Each frame.** A robust homography ``x_c ~ H x_t`` of the current points on their target
  partners (:func:`~epihome.estimation.degeneracy.fit_homography`, the same threshold as the
  scheme's estimators), the candidate of its decomposition whose plane normal is closest to the
  last one (the given ``normal`` at the start), and from it ``(rho, alpha, phi)``
  (:func:`~epihome.state.homography.state_from_homography`). ``alpha*`` is chosen from the first
  frame's bearing, as the scheme does.
- **Scale.** The translation comes in units of the target camera's distance to the plane,
  ``plane_distance_m`` (measured once at the goal; in a sweep the true one, as the published
  experiments give the true scale to their observer). No observer and no dead reckoning: every
  frame measures the distance afresh.

- **The end.** Near the goal the bearing of a position inside its own noise is meaningless,
  and the law turns it into heading wander (docs/method.md section 11). So this baseline ends
  as the scheme does, with the terminal phase (:class:`~epihome.control.terminal.
  TerminalPhase`: ``v = 0``, align ``phi``, arrive) when ``config.terminal_phase`` is on (the
  default here). The phase needs the position's sigma, which has no observer to come from: it
  is taken from the innovations, the measured position minus the last measured one moved by
  the command sent (exact unicycle integration), as ``sqrt(mean(|innovation|^2) / 4)`` over
  the last ``SIGMA_WINDOW`` frames (an innovation holds two frames' independent errors, in
  each of its two coordinates). The phase is entered inside ``N_SIGMA`` (3) sigmas, not the
  scheme's 1: this distance is one frame's measurement, not a filtered estimate. Without the
  phase the robot reaches the goal's position to a few millimetres at 0.5 px and then spins
  on the noise.

A homography keeps the motion as the baseline shrinks (at the goal ``H = I``), so unlike
``E_ct`` it needs no virtual target; what it needs is the plane, in view and dominant in the
matches.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from epihome.control.law import choose_alpha_star
from epihome.control.terminal import ARRIVED, TerminalPhase
from epihome.errors import InvalidParameterError, UndefinedControllerError
from epihome.estimation.degeneracy import check_plane, fit_homography
from epihome.pipeline.command import NOT_INITIALIZED, OK, TOO_FEW, Command
from epihome.pipeline.config import HomingConfig
from epihome.pipeline.target_servo import TargetServo
from epihome.robot.kinematics import integrate_exact
from epihome.state.homography import FACING_TARGET, state_from_homography, unit_vector

#: Fewest homography inliers a frame needs (4 determine H; more to trust it).
MIN_INLIERS = 8
#: Frames of innovations the position's sigma is taken over.
SIGMA_WINDOW = 20
#: Terminal entry radius in sigmas: the distance is one frame's, not a filtered one, and a 2-D
#: error exceeds 1 sigma 61 % of the time (Rayleigh), 3 sigma 1.1 %.
N_SIGMA = 3.0


class InnovationSigma:
    """The position's sigma (m) from the innovations of a measured position against the
    motion sent (see the module docstring); ``inf`` until ``min_frames`` innovations."""

    def __init__(self, window: int = SIGMA_WINDOW, min_frames: int = 5) -> None:
        self.window, self.min_frames = int(window), int(min_frames)
        self.reset()

    def reset(self) -> None:
        self._sq: deque[float] = deque(maxlen=self.window)
        self._last: np.ndarray | None = None  # (x, z, phi) of the last frame
        self._t = math.nan

    def update(self, pose: np.ndarray, t: float, v_w: tuple[float, float]) -> float:
        """Add the frame's measured ``pose = (x, z, phi)`` at ``t`` (s), ``v_w`` the command
        held since the last frame; returns the sigma (m)."""
        if self._last is not None and t > self._t:
            pred = integrate_exact(self._last, v_w[0], v_w[1], t - self._t)
            self._sq.append(float(np.sum((pose[:2] - pred[:2]) ** 2)))
        self._last, self._t = np.asarray(pose, dtype=float), float(t)
        if len(self._sq) < self.min_frames:
            return math.inf
        return math.sqrt(sum(self._sq) / (4.0 * len(self._sq)))


@dataclass(frozen=True)
class HomographyInitialization:
    """The first frame: its state, ``alpha*``, the plane and the check that found it.
    ``y_ratio`` is 1 and ``virtual`` None: there is no virtual target (the simulators read
    both)."""

    psi0: float
    alpha0: float
    phi0: float
    alpha_star: float
    rho0: float
    normal: np.ndarray
    plane_reason: str
    n_matches: int
    y_ratio: float = 1.0
    virtual: None = None


class HomographyServoController(TargetServo):
    """Homography-based homing (see the module docstring); a
    :class:`~epihome.pipeline.controller.Controller` on ``(x_c, ids)`` observations.

    Args:
        config: the law, limits, threshold, seed and terminal phase (default: epihome's, the
            state filter off: there is no observer to filter).
        plane_distance_m: the target camera's distance to the plane (m); None: distances are in
            units of it (the gains then act on ``rho / d``).
        normal: the plane's normal in the target camera frame at the start (default
            ``(0, 0, 1)``: a plane facing the target camera); it splits the decomposition's
            two candidates.
    """

    def __init__(
        self,
        config: HomingConfig | None = None,
        plane_distance_m: float | None = None,
        normal: ArrayLike = FACING_TARGET,
    ) -> None:
        super().__init__(config or HomingConfig.ours(state_filter=False))
        d = plane_distance_m
        if d is not None and not (math.isfinite(d) and d > 0):
            raise InvalidParameterError(
                f"plane_distance_m must be a positive distance (m), got {d!r}"
            )
        self.d_m = 1.0 if d is None else float(d)
        self.normal0 = unit_vector(normal, "normal")
        self.tau = self.config.threshold_px / self.config.focal_px
        self.normal = self.normal0
        self.init: HomographyInitialization | None = None
        g = self.config.gains
        self.terminal = (TerminalPhase.for_gains(g.k_rho, g.k_phi, g.k_alpha, n_sigma=N_SIGMA)
                         if self.config.terminal_phase else None)  # fmt: skip
        self.sigma = InnovationSigma()

    def initialize(self, x_c: Any, x_t: Any, ids: Any, t: float = 0.0) -> HomographyInitialization:
        """The target points by id, the plane check, the first state and ``alpha*``. Raises
        :class:`~epihome.errors.UndefinedControllerError` without a dominant plane."""
        xc, xt = self._set_target(x_c, x_t, ids, t)
        chk = check_plane(xt, xc, self.tau, seed=self.config.seed)
        if not chk.dominant_plane:
            raise UndefinedControllerError(
                "homography-based homing is undefined here: no dominant plane in the first "
                f"view's matches ({chk.reason}); use a scene with one plane in view, or "
                "another controller"
            )
        astar0 = state_from_homography(chk.H, xt[chk.h_inliers], self.d_m, self.normal0)
        astar = float(choose_alpha_star(astar0.psi, self.config.alpha_star))
        st = state_from_homography(chk.H, xt[chk.h_inliers], self.d_m, self.normal0, astar)
        self.normal = st.normal
        self.sigma.reset()
        if self.terminal is not None:
            self.terminal.reset()
        self.init = HomographyInitialization(st.psi, st.alpha, st.phi, astar, st.rho,
                                             st.normal, chk.reason, len(xc))  # fmt: skip
        return self.init

    def _step(self, observation: Any, t: float, motion: tuple[float, float] | None) -> Command:
        sup = self.supervisor
        if self.init is None:
            return sup.stop(NOT_INITIALIZED, "call initialize() first", t=t)
        xc, xt = self._pairs(observation)
        if len(xc) < MIN_INLIERS:
            return sup.stop(TOO_FEW, f"{len(xc)} current/target pairs, fewer than "
                            f"{MIN_INLIERS}", t=t)  # fmt: skip
        fit = fit_homography(xt, xc, self.tau, seed=self.config.seed)
        if fit.n_inliers < MIN_INLIERS:
            return sup.stop(TOO_FEW, f"the homography explains {fit.n_inliers} of {len(xc)} "
                            f"pairs, fewer than {MIN_INLIERS}: the plane is lost", t=t)  # fmt: skip
        astar = self.init.alpha_star
        st = state_from_homography(fit.H, xt[fit.inliers], self.d_m, self.normal, astar)
        self.normal = st.normal
        pose = np.array([st.position[0], st.position[1], st.phi])
        sigma = self.sigma.update(pose, t, motion if motion is not None else sup.sent)
        v, omega = self.law(st.rho, st.alpha, st.phi, astar)
        status, mode = OK, "approach"
        if self.terminal is not None:
            v, omega, mode = self.terminal(st.rho, sigma, st.phi, float(v), float(omega))
            status = ARRIVED if mode == ARRIVED else OK
        return sup.send(
            float(v), float(omega), t, status=status, rho_hat=st.rho, alpha=st.alpha,
            phi=st.phi, psi=st.psi, n_correspondences=len(xc), n_inliers=fit.n_inliers,
            mode=mode, sigma_pos_m=sigma,
        )  # fmt: skip


__all__ = [
    "MIN_INLIERS",
    "N_SIGMA",
    "SIGMA_WINDOW",
    "HomographyInitialization",
    "HomographyServoController",
    "InnovationSigma",
]
