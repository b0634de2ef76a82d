"""Ground-truth closed loop: the polar law on the true state, the robot by exact kinematics.

One array program serves one robot and N robots: :func:`simulate_batch` advances every robot of
the batch with the same vectorized step; :func:`simulate_truth` is the batch of one. Each control
period ``dt`` the law reads the state at ``t_k``, its command is held over ``[t_k, t_k + dt)``
(zero-order hold) and the pose is advanced by the exact arc
(:class:`~epihome.robot.kinematics.UnicycleBatch`).

A robot stops (zero command, pose frozen) at the first step where its position error
``rho < position_tol_m`` and its heading error ``|phi| < heading_tol_deg``; that step's time is
its convergence time. Row ``k`` of a recorded trajectory is ``(t_k, pose_k, state_k, v_k,
omega_k)``, with ``(v_k, omega_k)`` the command applied from ``t_k`` on (zero once converged).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from epihome.checks import check_fields, checked, flag, number
from epihome.control.aicardi import AicardiLaw
from epihome.control.law import AlphaStarChoice, PolarLaw, choose_alpha_star
from epihome.errors import InvalidParameterError
from epihome.robot.base import BaseModel
from epihome.robot.kinematics import TWO_PI, UnicycleBatch, cartesian_to_polar
from epihome.sim.camera_clock import CameraClock
from epihome.sim.metrics import run_metrics

#: Farthest start from the target (m, in x or z): far beyond any camera's view of the target,
#: and far below where the law's squares overflow (1e308 gave inf and NaN)
MAX_START_M = 1e6
DEFAULT_DT = 1.0 / 12.0  # s: the 12 Hz of the original real experiments


@dataclass(frozen=True)
class SimConfig:
    """Settings of a run (times in seconds, tolerances in metres and degrees).

    ``stop_at_tolerance`` (perception-in-the-loop runs, :func:`~epihome.sim.vision.
    simulate_vision`): True, a run ends the first time the robot is inside the tolerance
    (it stops there: "converged"); False, it runs its whole horizon under control and has
    converged only if it stays inside the tolerance to the end, its settle time the moment it
    last entered (:func:`~epihome.sim.metrics.settle_time`).
    """

    dt: float = checked(DEFAULT_DT, number("s", positive=True))
    duration: float = checked(600.0, number("s", positive=True))
    position_tol_m: float = checked(1e-3, number("m", positive=True))
    heading_tol_deg: float = checked(0.1, number("deg", positive=True))
    alpha_star: AlphaStarChoice = "auto"
    stop_at_tolerance: bool = checked(True, flag())
    #: the simulated base: a deadband and static friction (robot.base; default: ideal).
    #: The perception loops (simulate_vision, simulate_images) use it, and the camera clock:
    base: BaseModel = BaseModel()
    #: the camera's latency (s): an image reaches the controller this long after it was
    #: taken, stamped when it was taken (sim.camera_clock)
    image_delay_s: float = checked(0.0, number("s", lo=0.0))
    #: the camera's period (s); None: one image a command period dt
    image_period_s: float | None = checked(
        None, number("s", positive=True, optional=True, none_means="dt")
    )

    def __post_init__(self) -> None:
        check_fields(self)
        if self.dt > self.duration:
            raise InvalidParameterError(
                f"dt ({self.dt} s) is longer than the duration ({self.duration} s)"
            )
        if not math.isfinite(self.duration / self.dt):
            raise InvalidParameterError(
                f"duration / dt ({self.duration} s / {self.dt} s) is not a finite number of steps"
            )
        choose_alpha_star(0.0, self.alpha_star)  # validates the choice
        if not isinstance(self.base, BaseModel):
            raise InvalidParameterError(
                f"base must be a robot.base.BaseModel, got {type(self.base).__name__}"
            )

    @property
    def camera_clock(self) -> CameraClock | None:
        """The camera's clock, or None when each tick's image is taken then and there."""
        period = self.dt if self.image_period_s is None else self.image_period_s
        if self.image_delay_s == 0.0 and period == self.dt:
            return None
        return CameraClock(period, self.image_delay_s)

    @property
    def n_steps(self) -> int:
        """Number of control periods in ``duration`` (rounded, so 300 s at 12 Hz is 3600)."""
        return int(round(self.duration / self.dt))


@dataclass
class Trajectory:
    """One recorded run. Arrays have one row per control step."""

    t: NDArray  # (T,) s
    pose: NDArray  # (T, 3) x (m), z (m), phi (rad, wrapped to [-pi, pi))
    state: NDArray  # (T, 3) rho (m), alpha (rad, wrapped per alpha*), phi (rad)
    v: NDArray  # (T,) m/s
    omega: NDArray  # (T,) rad/s
    alpha_star: float
    converged: bool
    converge_time_s: float | None
    stop_reason: str
    dt: float = DEFAULT_DT
    extra: dict[str, NDArray] = field(default_factory=dict)  # further per-step columns

    @property
    def final_pose(self) -> NDArray:
        return self.pose[-1]

    def metrics(self) -> dict[str, float | int | None]:
        """:func:`~epihome.sim.metrics.run_metrics` of this run, plus its outcome."""
        out: dict = {"converged": self.converged, "stop_reason": self.stop_reason}
        out.update(
            run_metrics(self.t, self.pose, self.v, self.omega, self.dt, self.converge_time_s)
        )
        return out

    def columns(self) -> dict[str, NDArray]:
        """Per-step columns with units in the names (what ``trajectory.csv`` holds)."""
        cols = {
            "t_s": self.t,
            "x_m": self.pose[:, 0],
            "z_m": self.pose[:, 1],
            "phi_rad": self.pose[:, 2],
            "rho_m": self.state[:, 0],
            "alpha_rad": self.state[:, 1],
            "v_m_s": self.v,
            "omega_rad_s": self.omega,
        }
        cols.update(self.extra)
        return cols


@dataclass
class BatchResult:
    """N runs of one batch. ``pose``/``v``/``omega`` are ``(T, N, ...)`` when recorded, else
    ``None``; the per-robot metrics are always accumulated."""

    t: NDArray
    alpha_star: NDArray  # (N,)
    final_pose: NDArray  # (N, 3)
    converged: NDArray  # (N,) bool
    converge_step: NDArray  # (N,) int, -1 if not converged
    path_length_m: NDArray  # (N,)
    cusps: NDArray  # (N,) int
    peak_v: NDArray  # (N,) m/s
    peak_omega: NDArray  # (N,) rad/s
    dt: float
    pose: NDArray | None = None
    v: NDArray | None = None
    omega: NDArray | None = None

    def trajectory(self, i: int) -> Trajectory:
        """Robot ``i`` as a :class:`Trajectory`, cut at its convergence step."""
        if self.pose is None or self.v is None or self.omega is None:
            raise InvalidParameterError("trajectories were not recorded: run with record=True")
        k = int(self.converge_step[i])
        end = len(self.t) if k < 0 else k + 1
        pose = self.pose[:end, i].copy()
        astar = float(self.alpha_star[i])
        return Trajectory(
            t=self.t[:end].copy(),
            pose=pose,
            state=cartesian_to_polar(pose, astar),
            v=self.v[:end, i].copy(),
            omega=self.omega[:end, i].copy(),
            alpha_star=astar,
            converged=k >= 0,
            converge_time_s=None if k < 0 else float(self.t[k]),
            stop_reason="converged" if k >= 0 else "time limit",
            dt=self.dt,
        )


def check_starts(starts: ArrayLike) -> NDArray:
    """Start poses ``(N, 3)`` (x m, z m, phi rad) as a float array, or an error naming the
    problem: the shape, NaN or inf, or a start farther than ``MAX_START_M`` in x or z."""
    starts = np.atleast_2d(np.asarray(starts, dtype=float))
    if starts.ndim != 2 or starts.shape[1] != 3:
        raise InvalidParameterError(f"starts must have shape (N, 3), got {starts.shape}")
    if not np.all(np.isfinite(starts)):
        raise InvalidParameterError("starts contain NaN or inf; give finite (x m, z m, phi rad)")
    far = float(np.max(np.abs(starts[:, :2]))) if starts.size else 0.0
    if not far <= MAX_START_M:
        raise InvalidParameterError(
            f"a start is {far:.3g} m from the target, more than MAX_START_M = {MAX_START_M:g} m: "
            "give starts within it (a homing run starts where the target is in view)"
        )
    return starts


def simulate_batch(
    starts: ArrayLike,
    law: PolarLaw | AicardiLaw | None = None,
    config: SimConfig | None = None,
    record: bool = True,
) -> BatchResult:
    """Simulate N robots from ``starts`` (shape ``(N, 3)``: x m, z m, phi rad) in one program.
    ``law``: the published law (:class:`PolarLaw`, default) or a baseline law with a
    ``from_pose(x, z, phi)`` (:class:`~epihome.control.aicardi.AicardiLaw`).

    ``record=False`` keeps only the final poses and the per-robot metrics (memory ``O(N)``: the
    benchmark's 10,000 robots x 3,600 steps would otherwise need gigabytes).
    """
    law = law or PolarLaw()
    pose_law = not isinstance(law, PolarLaw)  # e.g. AicardiLaw: from_pose(x, z, phi)
    config = config or SimConfig()
    starts = check_starts(starts)
    n = starts.shape[0]
    steps = config.n_steps
    dt = config.dt
    robots = UnicycleBatch(starts[:, 0], starts[:, 1], starts[:, 2], wrap=True)
    x, z, phi = robots.x, robots.z, robots.phi  # views, updated in place by robots.step
    alpha_star = choose_alpha_star(np.arctan2(-x, z), config.alpha_star)
    tol_rho2 = config.position_tol_m**2
    tol_phi = math.radians(config.heading_tol_deg)

    active = np.ones(n)  # 1.0 while moving, 0.0 once converged (multiplies the command)
    converge_step = np.full(n, -1, dtype=np.int64)
    path = np.zeros(n)
    cusps = np.zeros(n, dtype=np.int64)
    peak_v = np.zeros(n)
    peak_w = np.zeros(n)
    last_sign = np.zeros(n)
    err = np.empty(n)
    t = np.arange(steps + 1) * dt
    if record:
        rec_pose = np.empty((steps + 1, n, 3))
        rec_v = np.empty((steps + 1, n))
        rec_w = np.empty((steps + 1, n))

    for k in range(steps + 1):
        # State at t_k. rho cos(alpha) = z cos(phi) - x sin(phi) needs no arctan; the alpha error
        # alpha - alpha* = phi - psi - alpha* is wrapped to [-pi, pi] by rounding (no np.mod).
        np.arctan2(x, z, out=err)  # = -psi
        err += phi
        err -= alpha_star
        err -= TWO_PI * np.rint(err * (1.0 / TWO_PI))
        if pose_law:  # a law that needs the pose itself (a baseline: control.aicardi)
            v, w = law.from_pose(x, z, phi)
        else:
            v, w = law.from_pose_terms(z * robots.cos_phi - x * robots.sin_phi, err, phi)

        done = (x * x + z * z < tol_rho2) & (np.abs(phi) < tol_phi) & (active > 0)
        if done.any():
            converge_step[done] = k
            active[done] = 0.0
        v *= active
        w *= active
        if record:
            rec_pose[k, :, 0] = x
            rec_pose[k, :, 1] = z
            rec_pose[k, :, 2] = phi
            rec_v[k] = v
            rec_w[k] = w
        if k == steps or not active.any():
            if record and k < steps:  # everyone stopped: the rest of the record is constant
                rec_pose[k + 1 :] = rec_pose[k]
                rec_v[k + 1 :] = 0.0
                rec_w[k + 1 :] = 0.0
            break

        abs_v = np.abs(v)
        path += abs_v * dt
        np.maximum(peak_v, abs_v, out=peak_v)
        np.maximum(peak_w, np.abs(w), out=peak_w)
        sign = np.sign(v)
        cusps += sign * last_sign < 0
        np.copyto(last_sign, sign, where=sign != 0)
        robots.step(v, w, dt)

    final = np.stack([x, z, phi], axis=-1)
    return BatchResult(
        t=t,
        alpha_star=alpha_star,
        final_pose=final,
        converged=converge_step >= 0,
        converge_step=converge_step,
        path_length_m=path,
        cusps=cusps,
        peak_v=peak_v,
        peak_omega=peak_w,
        dt=dt,
        pose=rec_pose if record else None,
        v=rec_v if record else None,
        omega=rec_w if record else None,
    )


def simulate_truth(
    start: ArrayLike, law: PolarLaw | None = None, config: SimConfig | None = None
) -> Trajectory:
    """One ground-truth run from ``start = (x m, z m, phi rad)``: the batch of one."""
    start = np.asarray(start, dtype=float)
    if start.shape != (3,):
        raise InvalidParameterError(
            f"start must be (x m, z m, phi rad) of shape (3,), got shape {start.shape}"
        )
    return simulate_batch(start[None, :], law, config, record=True).trajectory(0)
