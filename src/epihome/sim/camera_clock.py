"""The simulated camera's clock: an image rate apart from the command rate, and a latency.

A robot's commands go out every control period ``dt`` (``SimConfig.dt``); its camera takes an
image every ``image_period_s`` and delivers it ``image_delay_s`` later. At each command tick
``now`` the controller has the newest image delivered by then: the one taken at ``c = j
image_period_s``, the largest such ``c`` with ``c + image_delay_s <= now``. The image shows the
robot where it was at ``c``, and it is stamped ``c``. A tick with no new image sends nothing:
the base holds the last command, as a ROS base does between two ``cmd_vel``.

:class:`PoseHistory` gives that pose. It keeps the command ticks' poses and commands, and
integrates the unicycle exactly from the tick before ``c``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from epihome.pipeline.command import OK, Command
from epihome.robot.kinematics import integrate_exact

_EPS = 1e-9  # s: tick and capture times are sums of floats
#: What a tick records before the first delayed image has arrived: the robot stands still.
WAITING = Command(0.0, 0.0, OK, "waiting for the first image")


@dataclass
class CameraClock:
    """Which image is the newest at each tick (module docstring); times in seconds."""

    image_period_s: float
    image_delay_s: float = 0.0
    _last: int = -1

    def new_image(self, now: float) -> float | None:
        """The capture time of an image delivered by ``now`` and not handed out yet, or
        None (no new image: the command is held)."""
        j = math.floor((now - self.image_delay_s) / self.image_period_s + _EPS)
        if j < 0 or j <= self._last:
            return None
        self._last = j
        return j * self.image_period_s


class PoseHistory:
    """The robot's pose at any past time, from its command ticks."""

    def __init__(self, dt: float, keep: bool = True) -> None:
        self.dt = float(dt)
        self.keep = keep  # False: no delayed image will ask, nothing is kept
        self._ticks: list[tuple[NDArray, float, float]] = []  # (pose, v, omega) from k dt on

    def record(self, pose: NDArray, v: float, omega: float) -> None:
        """Tick ``len(self)``: the robot at ``pose`` moves with ``(v, omega)`` until the next."""
        if not self.keep:
            return
        self._ticks.append((np.array(pose, dtype=float), float(v), float(omega)))

    def __len__(self) -> int:
        return len(self._ticks)

    def pose_at(self, t: float) -> NDArray:
        """The pose at ``t`` (s), ``0 <= t`` and not after the last recorded tick's period."""
        k = min(max(int(math.floor(t / self.dt + _EPS)), 0), len(self._ticks) - 1)
        pose, v, w = self._ticks[k]
        since = t - k * self.dt
        return integrate_exact(pose, v, w, since) if since > 0 else pose.copy()


__all__ = ["WAITING", "CameraClock", "PoseHistory"]
