"""What the points-mode baselines share: target points by id, the polar law, the supervisor.

:class:`TargetServo` is a :class:`~epihome.pipeline.controller.Controller` on ``(x_c, ids)``
observations whose state comes from the current points and their target partners alone
(:class:`~epihome.pipeline.pbvs.EctServoController`: ``E_ct``;
:class:`~epihome.pipeline.homography.HomographyServoController`: a plane's homography). A
subclass reads the state in ``_step``; this class pairs the points, drives the same law through
the same supervisor (limits, admission, stops), and turns any exception into a stop with its
reason, so ``step`` never raises.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from epihome.closing import Closing
from epihome.control.law import PolarLaw
from epihome.control.limits import CommandLimiter
from epihome.pipeline.command import Command
from epihome.pipeline.config import HomingConfig
from epihome.pipeline.controller import History
from epihome.pipeline.inputs import as_ids, as_points
from epihome.pipeline.supervisor import Supervisor


class TargetServo(Closing):
    """The shared part of the points-mode baselines (module docstring)."""

    def __init__(self, config: HomingConfig) -> None:
        self.config = config
        self.law = PolarLaw(config.gains, config.saturation)
        limiter = CommandLimiter(config.limits) if config.limits is not None else None
        self.supervisor = Supervisor(config.max_gap_s, limiter, None)
        self.history = History()
        self.last_frame = None
        self._ids = np.empty(0, dtype=np.int64)
        self._x_t = np.empty((0, 3))

    @property
    def closed(self) -> bool:
        return self.supervisor.closed

    def close(self) -> None:
        self.supervisor.close()

    def note_stop(self, t: float | None = None) -> None:
        self.supervisor.note_stop(t)

    def _set_target(self, x_c: Any, x_t: Any, ids: Any, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Keep the target points by id (sorted, for :meth:`_pairs`), reset the supervisor and
        the history; returns the checked ``(x_c, x_t)``."""
        xc, xt = as_points(x_c, "x_c"), as_points(x_t, "x_t")
        ids = as_ids(ids, len(xc), "ids")
        order = np.argsort(ids)
        self._ids, self._x_t = ids[order], xt[order]
        self.supervisor.reset(t)
        self.history.clear()
        return xc, xt

    def _pairs(self, observation: Any) -> tuple[np.ndarray, np.ndarray]:
        """The current points that have a target partner, and their partners (by id)."""
        x_c, ids = observation
        xc = as_points(x_c, "x_c")
        ids = as_ids(ids, len(xc), "ids")
        if not len(self._ids):
            return xc[:0], self._x_t[:0]
        pos = np.minimum(np.searchsorted(self._ids, ids), len(self._ids) - 1)
        keep = self._ids[pos] == ids
        return xc[keep], self._x_t[pos[keep]]

    def step(
        self, observation: Any, t: float, motion: tuple[float, float] | None = None,
        gap_s: float | None = None, now: float | None = None,
    ) -> Command:  # fmt: skip
        """One frame at time ``t`` (s) -> command; never raises (``status`` says why a
        command is zero). ``motion``: the measured ``(v, omega)`` since the last frame.
        ``now`` is accepted and not used: the baselines do not make up a camera latency."""
        sup = self.supervisor
        cmd = sup.admit(t, gap_s)
        if cmd is None:
            try:
                cmd = self._step(observation, float(t), motion)
            except Exception as exc:  # noqa: BLE001 (the robot gets a stop and the reason)
                cmd = sup.failure(exc, t)
        self.history.append(t, cmd)
        return cmd

    def _step(self, observation: Any, t: float, motion: tuple[float, float] | None) -> Command:
        raise NotImplementedError


__all__ = ["TargetServo"]
