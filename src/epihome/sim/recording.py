"""Per-step recording shared by the closed loops that run a controller (vision, images)."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from epihome.control.terminal import ALIGN, APPROACH, ARRIVED
from epihome.errors import InvalidParameterError
from epihome.pipeline.homing import Command
from epihome.robot.kinematics import cartesian_to_polar, wrap_angle
from epihome.sim.truth import Trajectory

_MODES = {APPROACH: 0, ALIGN: 1, ARRIVED: 2}

#: Called after every control step of a closed loop: ``(t_s, true_pose, cmd, frame_info,
#: image)`` (the last two None without images), e.g. an MCAP recorder's ``step``.
StepSink = Callable[[float, NDArray, Command, Any, Any], None]  # terminal_mode column codes

#: The controller's view of each step, as ``trajectory.csv`` columns.
COMMAND_COLUMNS = (
    "rho_hat_m", "rho_bar", "alpha_meas_rad", "phi_meas_rad", "n_corr", "n_inliers",
    "sigma_pos_m", "sigma_phi_rad", "terminal_mode", "coasting",
)  # fmt: skip


class StepRecorder:
    """Collects the true pose, the executed command and the controller's outputs per step;
    ``extra_columns`` names further per-step values passed to :meth:`record`."""

    def __init__(self, extra_columns: tuple[str, ...] = ()) -> None:
        self.pose: list[NDArray] = []
        self.v: list[float] = []
        self.omega: list[float] = []
        self.extra: dict[str, list] = {k: [] for k in COMMAND_COLUMNS + tuple(extra_columns)}

    def record(self, pose: NDArray, v: float, omega: float, cmd: Command, **more: float) -> None:
        """One step: the executed ``(v, omega)`` (zero once converged) and ``cmd``'s estimates."""
        self.pose.append(pose)
        self.v.append(v)
        self.omega.append(omega)
        values = (
            cmd.rho_hat, cmd.rho_bar, cmd.alpha, cmd.phi, cmd.n_correspondences, cmd.n_inliers,
            cmd.sigma_pos_m, cmd.sigma_phi, _MODES.get(cmd.mode, 0), int(cmd.coasting),
        )  # fmt: skip
        for key, val in zip(COMMAND_COLUMNS, values, strict=True):
            self.extra[key].append(val)
        for key, val in more.items():
            self.extra[key].append(val)

    def trajectory(
        self, dt: float, alpha_star: float, converged: bool, converge_time_s: float | None,
        stop_reason: str,
    ) -> Trajectory:  # fmt: skip
        pose = np.array(self.pose).reshape(-1, 3)
        pose[:, 2] = wrap_angle(pose[:, 2])
        return Trajectory(
            t=np.arange(len(pose)) * dt,
            pose=pose,
            state=cartesian_to_polar(pose, alpha_star),
            v=np.array(self.v),
            omega=np.array(self.omega),
            alpha_star=alpha_star,
            converged=converged,
            converge_time_s=converge_time_s,
            stop_reason=stop_reason,
            dt=dt,
            extra={k: np.asarray(v, dtype=float) for k, v in self.extra.items()},
        )


class Patience:
    """When a closed loop gives up on a stopped controller: once a stop status (not ok) has
    lasted more than ``seconds`` (0: at the first one). A good command in between resets it."""

    def __init__(self, seconds: float = 0.0) -> None:
        if not (math.isfinite(seconds) and seconds >= 0):
            raise InvalidParameterError(f"patience_s must be >= 0 s, got {seconds!r}")
        self.seconds = float(seconds)
        self._since: float | None = None

    def expired(self, cmd: Command, t: float) -> bool:
        if cmd.ok:
            self._since = None
            return False
        if self._since is None:
            self._since = t
        return t - self._since >= self.seconds


__all__ = ["COMMAND_COLUMNS", "Patience", "StepRecorder", "StepSink"]
