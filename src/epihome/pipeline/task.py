r"""Homing as an action: a goal, feedback while it runs, a result, and cancel.

This is the shape of Nav2's ``DockRobot`` and of any ROS 2 action, as a Python object:

- the **goal** is the target image (taken at the goal pose, or captured there earlier);
- the **feedback** arrives once a frame (:class:`Feedback`): the distance estimate and its
  1-sigma, the heading, the status and mode, the attempt;
- the **result** (:class:`Result`) says whether the robot arrived, or how the task failed and
  why (every attempt's reason), or that it was canceled;
- **cancel** (:meth:`HomingTask.cancel`, from any thread) stops the robot on the next frame.

The task drives a :class:`~epihome.pipeline.recovery.RecoveringHoming`, which looks for the
target and retries. ``frames`` is any iterable of ``(image, t)``, ``t`` in seconds (the
images' stamps); ``send(v, omega)`` reaches the robot. :meth:`HomingTask.feedback` is a
generator of feedback whose return value is the result. :meth:`HomingTask.run` calls
``on_feedback`` instead, and returns the result.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Generator, Iterable
from dataclasses import dataclass, field
from typing import Any

from numpy.typing import ArrayLike

from epihome.control.terminal import ARRIVED
from epihome.perception.camera import PinholeCamera
from epihome.pipeline.command import Command
from epihome.pipeline.config import HomingConfig
from epihome.pipeline.image_config import ImageConfig
from epihome.pipeline.image_homing import ImageHomingController
from epihome.pipeline.recovery import FAILED, Attempt, RecoveringHoming, RetryConfig, SearchConfig

CANCELED = "canceled"


@dataclass(frozen=True)
class Feedback:
    """One frame of a running task (m, rad, s; NaN where not measured)."""

    t: float
    status: str
    mode: str  # "approach", "align", "search", "back off", ...
    attempt: int
    distance_m: float
    sigma_m: float
    heading_rad: float
    v: float
    omega: float
    message: str


@dataclass(frozen=True)
class Result:
    """How a task ended: ``arrived``, or the status and the reason; every attempt."""

    arrived: bool
    status: str
    reason: str
    canceled: bool = False
    attempts: tuple[Attempt, ...] = ()
    duration_s: float = 0.0
    frames: int = 0


@dataclass
class HomingTask:
    """Homing to ``target_image`` as an action (module docstring)."""

    camera: PinholeCamera
    target_image: ArrayLike
    config: HomingConfig = field(default_factory=HomingConfig)
    image: ImageConfig = field(default_factory=ImageConfig)
    search: SearchConfig = field(default_factory=SearchConfig)
    retry: RetryConfig = field(default_factory=RetryConfig)
    _cancel: threading.Event = field(default_factory=threading.Event, init=False)
    controller: RecoveringHoming | None = field(default=None, init=False)

    def cancel(self) -> None:
        """Stop the robot on the next frame and end the task (canceled). Thread-safe."""
        self._cancel.set()

    def feedback(
        self, frames: Iterable[tuple[ArrayLike, float]],
        send: Callable[[float, float], Any] | None = None,
    ) -> Generator[Feedback, None, Result]:  # fmt: skip
        """Run on ``frames``, sending each command with ``send(v, omega)``; yields a
        :class:`Feedback` a frame and returns the :class:`Result`."""
        ctl = RecoveringHoming(ImageHomingController(self.camera, self.config, self.image),
                               self.search, self.retry)  # fmt: skip
        self.controller = ctl
        t0 = math.nan
        n = 0
        try:
            for n, (img, t) in enumerate(frames, start=1):
                t = float(t)
                if n == 1:
                    t0 = t
                    ctl.initialize(self.target_image, img, t)
                if self._cancel.is_set():
                    if send is not None:
                        send(0.0, 0.0)
                    return self._result(ctl, CANCELED, "canceled", t - t0, n, canceled=True)
                cmd = ctl.step(img, t)
                if send is not None:
                    send(cmd.v, cmd.omega)
                yield self._feedback(ctl, cmd, t)
                if cmd.status == ARRIVED or ctl.state == FAILED:
                    return self._result(ctl, cmd.status, cmd.message, t - t0, n)
        finally:
            ctl.close()
        if send is not None:  # the frames ended first
            send(0.0, 0.0)
        return self._result(ctl, "no more frames", "the frames ended before the task did",
                            0.0 if math.isnan(t0) else t - t0, n)  # fmt: skip

    def run(
        self, frames: Iterable[tuple[ArrayLike, float]],
        send: Callable[[float, float], Any] | None = None,
        on_feedback: Callable[[Feedback], Any] | None = None,
    ) -> Result:  # fmt: skip
        """:meth:`feedback` to its end, calling ``on_feedback`` a frame; returns the result."""
        gen = self.feedback(frames, send)
        while True:
            try:
                fb = next(gen)
            except StopIteration as stop:
                return stop.value
            if on_feedback is not None:
                on_feedback(fb)

    @staticmethod
    def _feedback(ctl: RecoveringHoming, cmd: Command, t: float) -> Feedback:
        return Feedback(t, cmd.status, cmd.mode, len(ctl.attempts), cmd.rho_hat,
                        cmd.sigma_pos_m, cmd.phi, cmd.v, cmd.omega, cmd.message)  # fmt: skip

    @staticmethod
    def _result(
        ctl: RecoveringHoming, status: str, reason: str, duration_s: float, frames: int,
        canceled: bool = False,
    ) -> Result:  # fmt: skip
        return Result(status == ARRIVED, status, reason, canceled, tuple(ctl.attempts),
                      duration_s, frames)  # fmt: skip


__all__ = ["CANCELED", "Feedback", "HomingTask", "Result"]
