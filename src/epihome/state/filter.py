r"""Temporal filter of the state read from ``E_cv`` (beyond the published scheme).

``E_cv`` normalized by ``Y`` gives the position *linearly*: ``q = (x/Y, z/Y) = (E32, -E12)``,
and the heading ``phi = atan2(-E11, -E13)``. Between frames the robot moves by the commanded
velocities held over the period (exact arc, as :func:`~epihome.robot.integrate_exact`)::

    q_{k+1}   = q_k + w d(phi_k),     phi_{k+1} = phi_k + 2 h,
    d = v dt sinc(h) (-sin(phi_k + h), cos(phi_k + h)),     h = omega dt / 2

with ``w = 1/Y`` (1/m) from the scale observer. A step predicted with a scale that is still
the prior is as uncertain as the observer says (``w_rel``, its ``sigma_Y / Y``: 100 % before
its first fit), which a measurement may need to be explained (:meth:`StateFilter.update`).
A camera mounted ``l = camera_offset_m`` ahead of the rotation axis (a car, most robots) also
swings sideways when the platform turns; its step gains
``2 l sin(h) (-cos(phi_k + h), -sin(phi_k + h))`` (the offset vector rotated by ``2 h``),
with ``(v, omega)`` the platform's velocities (odometry). ``l = 0``: the camera is on the
axis, as in the method. :class:`StateFilter` is the extended Kalman filter of this model on
``s = (q_x, q_z, phi)`` with measurement ``z = s + noise``.

The measurement noise is not modelled from the pixels: it is *estimated online* from the
first differences of the measurements corrected for the predicted motion (``r_k = z_k -
z_{k-1} - (s_pred_k - s_{k-1})`` has covariance ``~2 R``), an exponential average over
``noise_window`` steps. Innovations beyond ``gate_sigma`` (Mahalanobis) are rejected as failed
estimates (a sign flip or a wrong consensus), not taken as a new state; after ``max_rejects``
consecutive rejections the filter re-initializes on the measurement, and the output says how
far that moved the position (``jump_m``) from where the motion model had it (``jump_from_m``,
the predicted distance): a caller can refuse a jump no motion explains (a wrong camera model
makes the measurement drift from the motion near the goal).

The output carries the standard deviations of the position (m) and heading (rad), so a user
sees when the estimate is good.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from epihome.errors import InvalidParameterError
from epihome.robot.kinematics import wrap_angle

#: The largest relative uncertainty of the scale with which a predicted step is a reference
#: for learning the measurement noise R (see :meth:`StateFilter.update`)
LEARN_MAX_REL = 0.25


@dataclass(frozen=True)
class FilteredState:
    """Filtered state (``rho_bar`` in units of ``Y``; angles rad; sigmas in m and rad)."""

    rho_bar: float
    alpha: float
    phi: float
    psi: float
    sigma_pos_m: float  # 1-sigma of the position (largest axis), metres at the current scale
    sigma_phi: float  # 1-sigma of the heading, rad
    accepted: bool  # the measurement passed the gate
    sigma_meas_m: float = math.nan  # 1-sigma of one frame's position measurement, metres
    # re-initialized on the measurement after max_rejects rejections: how far that moved the
    # position (m) and the distance to the goal the motion model predicted (m); 0 otherwise
    reinitialized: bool = False
    jump_m: float = 0.0
    jump_from_m: float = 0.0


@dataclass
class StateFilter:
    """EKF on ``(x/Y, z/Y, phi)`` driven by the commanded velocities (see module docstring).

    ``speed_noise`` (relative, of the chord driven per step) and ``turn_noise`` (rad/s) are the
    process noise; ``scale_rel_sigma`` the relative uncertainty of ``w`` supplied by the
    observer (a wrong scale shows as motion noise). ``r_init`` is the measurement variance of
    ``(q_x, q_z, phi)`` assumed before it is estimated; ``min_sigma_m`` floors the estimated
    position noise (metres): errors that are correlated from frame to frame, as the drift of
    tracked features, do not show in first differences and would make the filter
    overconfident (it then gates out correct measurements).
    """

    speed_noise: float = 0.02
    turn_noise: float = 0.002
    scale_rel_sigma: float = 0.05
    noise_window: int = 60
    gate_sigma: float = 6.0
    # the gate's floor on the heading's measurement sigma (rad): R is learnt from first
    # differences only after two accepted frames, and a real first view is not as good as
    # r_init says (KITTI in_turn: its heading 1.4 deg off, the next readings within 0.3 deg
    # were all gated out against r_init's 0.06 deg and the law coasted on a diverging
    # prediction); a wrong consensus is off by tens of degrees
    gate_min_sigma_phi: float = math.radians(0.5)
    max_rejects: int = 6
    r_init: tuple[float, float, float] = (1e-6, 1e-6, 1e-6)
    r_floor: float = 1e-14
    min_sigma_m: float = 0.0  # floor of one frame's position noise, metres (0: none)
    camera_offset_m: float = 0.0  # camera ahead of the rotation axis, metres (module doc)
    # prediction with the motion unknown (a replay without odometry): 1-sigma change of the
    # position per second relative to the distance, and of the heading (rad/s)
    unknown_rel_per_s: float = 1.0
    unknown_turn_rad_s: float = 1.0
    s: np.ndarray = field(default_factory=lambda: np.zeros(3), init=False)
    P: np.ndarray = field(default_factory=lambda: np.eye(3), init=False)
    R: np.ndarray = field(default_factory=lambda: np.eye(3), init=False)
    _z_prev: np.ndarray | None = field(default=None, init=False)
    _pred_step: np.ndarray = field(default_factory=lambda: np.zeros(3), init=False)
    # the covariance the steps predicted since the last accepted measurement add when the
    # scale is as uncertain as the observer says (w_rel) rather than scale_rel_sigma
    _q_scale: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)), init=False)
    rejects: int = field(default=0, init=False)
    n_rejected: int = field(default=0, init=False)
    n_reinitialized: int = field(default=0, init=False)  # re-initializations on a measurement

    def __post_init__(self) -> None:
        for name in ("speed_noise", "turn_noise", "scale_rel_sigma", "gate_sigma",
                     "gate_min_sigma_phi"):  # fmt: skip
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise InvalidParameterError(f"{name} must be >= 0, got {value!r}")
        if not math.isfinite(self.camera_offset_m):
            raise InvalidParameterError(
                "camera_offset_m must be finite (m ahead of the axle), got "
                f"{self.camera_offset_m!r}"
            )
        if self.noise_window < 2 or self.max_rejects < 1:
            raise InvalidParameterError("noise_window must be >= 2 and max_rejects >= 1")

    @staticmethod
    def measurement(rho_bar: float, phi: float, psi: float) -> np.ndarray:
        """``(x/Y, z/Y, phi)`` from the state read from E."""
        return np.array([-rho_bar * math.sin(psi), rho_bar * math.cos(psi), phi])

    def reset(self, rho_bar: float, phi: float, psi: float) -> None:
        z = self.measurement(rho_bar, phi, psi)
        self.s = z.copy()
        self.R = np.diag(np.asarray(self.r_init, dtype=float))
        self.P = self.R.copy()
        self._z_prev = z
        self._pred_step = np.zeros(3)
        self._q_scale = np.zeros((3, 3))
        self.rejects = 0
        self.n_rejected = 0
        self.n_reinitialized = 0

    def restart(self, rho_bar: float, phi: float, psi: float) -> None:
        """Restart on a measurement after a gap the motion model cannot bridge (a refused
        timestamp): the state and its covariance from the measurement, the learnt
        measurement noise ``R`` kept."""
        z = self.measurement(rho_bar, phi, psi)
        self.s = z.copy()
        self.P = self.R.copy()
        self._z_prev = z
        self._pred_step = np.zeros(3)
        self._q_scale = np.zeros((3, 3))
        self.rejects = 0

    def predict(self, v: float, omega: float, dt: float, w: float, w_rel: float = 0.0) -> None:
        """Propagate over ``dt`` s with the command ``(v, omega)`` and scale ``w = 1/Y``.
        ``P`` grows by the step's noise with the scale good to ``scale_rel_sigma``; what a
        scale good only to ``w_rel`` (the observer's, if larger) adds is kept beside it, for
        a measurement only that explains (see :meth:`update`). ``v`` or ``omega`` NaN:
        the motion is unknown (no step; the position may have moved
        by ``unknown_rel_per_s`` of the distance per second, the heading by
        ``unknown_turn_rad_s``, each 1-sigma)."""
        if not (math.isfinite(v) and math.isfinite(omega)):
            q = self.unknown_rel_per_s * dt * max(math.hypot(self.s[0], self.s[1]), 0.05)
            a = self.unknown_turn_rad_s * dt
            self.P = self.P + np.diag([q * q, q * q, a * a])
            self._pred_step = np.full(3, np.nan)  # no step to learn R from
            return
        h = 0.5 * omega * dt
        sinc = 1.0 if abs(h) < 1e-9 else math.sin(h) / h
        chord = v * dt * sinc
        m = self.s[2] + h
        sin_m, cos_m = math.sin(m), math.cos(m)
        dx, dz = -chord * sin_m, chord * cos_m
        swing = 2.0 * self.camera_offset_m * math.sin(h)  # sideways arc of an offset camera
        dx, dz = dx - swing * cos_m, dz - swing * sin_m
        step = np.array([w * dx, w * dz, 2.0 * h])
        F = np.eye(3)
        F[0, 2] = -w * dz  # d(w dx)/dphi (the swing term rotates with phi like the chord)
        F[1, 2] = w * dx
        var_d = (self.speed_noise**2 + self.scale_rel_sigma**2) * (w * chord) ** 2
        Q = np.diag([var_d + 1e-16, var_d + 1e-16, (self.turn_noise * dt) ** 2 + 1e-16])
        rel = w_rel if math.isfinite(w_rel) else 1.0
        extra = max(rel**2 - self.scale_rel_sigma**2, 0.0) * (w * chord) ** 2
        self.s = self.s + step
        self.P = F @ self.P @ F.T + Q
        self._q_scale = F @ self._q_scale @ F.T + np.diag([extra, extra, 0.0])
        # a step whose scale is not known yet is no reference to learn R from (update)
        self._pred_step = step if rel <= LEARN_MAX_REL else np.full(3, np.nan)

    def would_accept(
        self, rho_bar: float, phi: float, psi: float, v: float, omega: float, dt: float,
        w: float, w_rel: float = 0.0,
    ) -> bool:  # fmt: skip
        """Whether the gate of :meth:`update` would pass this measurement after
        ``predict(v, omega, dt, w, w_rel)``, without changing the filter."""
        s, P, q = self._peek(v, omega, dt, w, w_rel)
        return self._gate(self.measurement(rho_bar, phi, psi), s, P, q)[0] > 0

    def _gate(
        self, z: np.ndarray, s: np.ndarray, P: np.ndarray, q_scale: np.ndarray
    ) -> tuple[int, np.ndarray]:
        """The innovation of ``z`` against ``(s, P)``: 1 if it passes the gate, 2 if it
        passes only with the scale's own uncertainty ``q_scale`` added, 0 if not; and it."""
        y = z - s
        y[2] = wrap_angle(y[2])
        R = self.R.copy()
        R[2, 2] = max(R[2, 2], self.gate_min_sigma_phi**2)
        bound = 3.0 * self.gate_sigma**2
        if float(y @ np.linalg.solve(P + R, y)) <= bound:
            return 1, y
        if q_scale.any() and float(y @ np.linalg.solve(P + q_scale + R, y)) <= bound:
            return 2, y
        return 0, y

    def predicted(
        self, v: float, omega: float, dt: float, w: float, w_rel: float = 0.0
    ) -> FilteredState:
        """The state :meth:`predict` would give, without changing the filter."""
        s, P, q = self._peek(v, omega, dt, w, w_rel)
        saved = self.s, self.P, self._q_scale
        self.s, self.P, self._q_scale = s, P, q
        try:
            return self.output(w, accepted=False)
        finally:
            self.s, self.P, self._q_scale = saved

    def _peek(
        self, v: float, omega: float, dt: float, w: float, w_rel: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        saved = self.s, self.P, self._pred_step, self._q_scale
        try:
            if dt > 0:
                # assigns new arrays: nothing shared is changed
                self.predict(v, omega, dt, w, w_rel)
            return self.s, self.P, self._q_scale
        finally:
            self.s, self.P, self._pred_step, self._q_scale = saved

    def update(self, rho_bar: float, phi: float, psi: float, w: float) -> FilteredState:
        """Fuse one measurement; return the filtered state and its uncertainty.

        A measurement that only the scale's own uncertainty explains (the steps predicted
        with a scale still the prior; KITTI with odometry: 3.6x off) is fused with that
        uncertainty in ``P``, and teaches ``R`` nothing: the difference from the last one
        less such a step is the step's error, not the measurement's (``R`` grew from them,
        the filter followed the prediction and its bearing went 98 deg wrong)."""
        z = self.measurement(rho_bar, phi, psi)
        gate, y = self._gate(z, self.s, self.P, self._q_scale)
        accepted = gate > 0
        if gate == 2:
            self.P = self.P + self._q_scale
        S = self.P + self.R  # before R learns from this measurement
        jump: tuple[float, float] | None = None
        if accepted:
            learn = gate == 1 and np.all(np.isfinite(self._pred_step))
            self._q_scale = np.zeros((3, 3))
            if self._z_prev is not None and learn:
                # two consecutive accepted frames, the motion between them known: update R
                r = z - self._z_prev - self._pred_step
                r[2] = wrap_angle(r[2])
                a = 2.0 / (self.noise_window + 1)
                self.R = (1 - a) * self.R + a * 0.5 * np.outer(r, r)
                self.R[np.diag_indices(3)] = np.maximum(np.diag(self.R), self.r_floor)
                # correlated errors (tracking drift) hide from first differences: floor them
                floor = (self.min_sigma_m * w) ** 2
                self.R[0, 0], self.R[1, 1] = max(self.R[0, 0], floor), max(self.R[1, 1], floor)
            K = self.P @ np.linalg.inv(S)
            self.s = self.s + K @ y
            self.P = (np.eye(3) - K) @ self.P
            self.rejects = 0
            self._z_prev = z
        else:
            self.rejects += 1
            self.n_rejected += 1
            self._z_prev = None
            if self.rejects >= self.max_rejects:  # lost: restart on the measurement
                jump = (math.hypot(y[0], y[1]), math.hypot(self.s[0], self.s[1]))
                self.n_reinitialized += 1
                self.s = z.copy()
                self.P = self.R.copy()
                self._q_scale = np.zeros((3, 3))
                self.rejects = 0
                self._z_prev = z
        self.s[2] = float(wrap_angle(self.s[2]))
        out = self.output(w, accepted)
        if jump is not None:
            scale = 1.0 / max(w, 1e-12)
            out = dataclasses.replace(
                out, reinitialized=True, jump_m=jump[0] * scale, jump_from_m=jump[1] * scale
            )
        return out

    def output(self, w: float, accepted: bool = True) -> FilteredState:
        qx, qz, phi = self.s
        rho_bar = math.hypot(qx, qz)
        psi = math.atan2(-qx, qz)
        # a prediction not confirmed since is as uncertain as its scale (zero once accepted)
        P = self.P + self._q_scale
        sig_q = math.sqrt(max(np.linalg.eigvalsh(P[:2, :2]).max(), 0.0))
        return FilteredState(
            rho_bar=rho_bar,
            alpha=float(wrap_angle(phi - psi)),
            phi=float(phi),
            psi=psi,
            sigma_pos_m=sig_q / max(w, 1e-12),
            sigma_phi=math.sqrt(max(P[2, 2], 0.0)),
            accepted=bool(accepted),
            sigma_meas_m=math.sqrt(max(np.linalg.eigvalsh(self.R[:2, :2]).max(), 0.0))
            / max(w, 1e-12),
        )
