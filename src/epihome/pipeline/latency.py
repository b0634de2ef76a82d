r"""Camera latency: the commands sent, and the state moved forward from an image's stamp.

An image describes the robot as it was when it was taken. A ROS driver stamps the image then,
and it reaches the controller ``latency = now - stamp`` later: 50-150 ms of exposure,
transfer and decoding. A law run on that state steers the robot where it was. With 150 ms at
4x the reference gains, that turns into overshoot and oscillation at the goal.

The controller therefore estimates the state at the image's stamp, as every estimator expects.
It then moves that state forward to ``now`` with the commands sent in between, before the
law:

- :class:`CommandLog` keeps each command from the time it was sent (until the next one);
- :meth:`CommandLog.predict` integrates the unicycle exactly over those pieces
  (:func:`~epihome.robot.kinematics.integrate_exact`, ``(x, z, phi)``);
- :meth:`CommandLog.mean` is the mean ``(v, omega)`` between two stamps. This is what moved
  the robot between two images, and the scale observer and the state filter predict with it;
- :func:`predict_state` does the same in the polar state ``(rho, alpha, phi)``.

Where the latency comes from: ``step(..., t=stamp, now=now)`` takes it from the stamps, the
header stamp against the clock. ``HomingConfig.latency_s`` fixes it instead, for stamps that
are not trustworthy (a driver that stamps at reception): then ``t`` is the time of arrival,
and the stamp is ``t - latency_s``. An image older than ``max_gap_s``, or stamped after
``now``, is refused: the robot is stopped, with the reason.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
from numpy.typing import NDArray

from epihome.robot.kinematics import cartesian_to_polar, integrate_exact, polar_to_cartesian

#: How long (s) a command is kept: longer than any latency the controller accepts.
HORIZON_S = 5.0
#: A stamp this far (s) after ``now`` is rounding or clock jitter: taken as ``now``.
FUTURE_TOLERANCE_S = 1e-3


class CommandLog:
    """The commands sent, each in force from its time until the next (module docstring)."""

    def __init__(self, horizon_s: float = HORIZON_S) -> None:
        self.horizon_s = float(horizon_s)
        self._log: deque[tuple[float, float, float]] = deque()

    def reset(self, t: float) -> None:
        """The robot at rest from ``t`` (s)."""
        self._log.clear()
        self._log.append((float(t), 0.0, 0.0))

    def record(self, t: float, v: float, omega: float) -> None:
        """``(v m/s, omega rad/s)`` sent at ``t`` (s), in force from then on."""
        t = float(t)
        if not math.isfinite(t):
            return
        while self._log and self._log[-1][0] >= t:  # sent again at the same time: replaced
            self._log.pop()
        self._log.append((t, float(v), float(omega)))
        while len(self._log) > 1 and self._log[1][0] < t - self.horizon_s:
            self._log.popleft()

    def pieces(self, t0: float, t1: float) -> list[tuple[float, float, float]]:
        """``(duration s, v, omega)`` of the commands in force over ``[t0, t1]``; before the
        first command the robot stood still."""
        out: list[tuple[float, float, float]] = []
        if not t1 > t0:
            return out
        log = list(self._log)
        for i, (ts, v, w) in enumerate(log):
            te = log[i + 1][0] if i + 1 < len(log) else math.inf
            a, b = max(ts, t0), min(te, t1)
            if b > a:
                out.append((b - a, v, w))
        return out

    def mean(self, t0: float, t1: float) -> tuple[float, float]:
        """The mean ``(v, omega)`` over ``[t0, t1]`` (the last command's if ``t1 <= t0``)."""
        parts = self.pieces(t0, t1)
        if len(parts) == 1:  # exactly the command in force, not a rounding of it
            return parts[0][1], parts[0][2]
        total = sum(d for d, _, _ in parts)
        if not total > 0:
            return (self._log[-1][1], self._log[-1][2]) if self._log else (0.0, 0.0)
        return (sum(d * v for d, v, _ in parts) / total, sum(d * w for d, _, w in parts) / total)

    def predict(self, pose: NDArray, t0: float, t1: float) -> NDArray:
        """``pose = (x, z, phi)`` at ``t0`` moved to ``t1`` by the commands in force."""
        p = np.asarray(pose, dtype=float)
        for d, v, w in self.pieces(t0, t1):
            p = integrate_exact(p, v, w, d)
        return p


def predict_state(
    rho: float, alpha: float, phi: float, alpha_star: float, log: CommandLog, t0: float,
    t1: float,
) -> tuple[float, float, float]:  # fmt: skip
    """The polar state ``(rho m, alpha, phi)`` at ``t0`` moved to ``t1`` by the commands in
    ``log``; ``alpha`` stays in ``alpha*``'s interval."""
    if not t1 > t0:
        return rho, alpha, phi
    pose = log.predict(polar_to_cartesian([rho, alpha, phi]), t0, t1)
    r, a, p = cartesian_to_polar(pose, alpha_star)  # alpha wrapped per alpha*
    return float(r), float(a), float(p)


__all__ = ["FUTURE_TOLERANCE_S", "HORIZON_S", "CommandLog", "predict_state"]
