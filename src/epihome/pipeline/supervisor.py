"""Stage 4, the supervisor: one unit in front of every command the robot is sent.

It decides whether a frame may be used (*time admission*: finite, increasing, at most
``max_gap_s`` after the previous frame), owns the *lifecycle* (closed; the "estimate jumped"
latch until the next initialization; the restart of the estimators after a refused
timestamp), the *consistency stop* (the RANSAC inlier fraction against the run's first frames,
:class:`~epihome.estimation.consistency.InlierConsistency`), and the *limits*
(:class:`~epihome.control.limits.CommandLimiter`, and no non-finite command ever). Every zero
it hands out carries the status and the reason. It remembers the command sent, which is the
motion the estimators predict with.
"""

from __future__ import annotations

import math
from typing import Any

from epihome.control.limits import CommandLimiter
from epihome.errors import EpihomeError, InvalidParameterError, TooFewPointsError
from epihome.estimation.consistency import InlierConsistency
from epihome.pipeline.command import BAD_INPUT, CLOSED, ESTIMATE_FAILED, OK, TOO_FEW, Command
from epihome.pipeline.latency import FUTURE_TOLERANCE_S, CommandLog

#: The first frame after initialize() may come this long (s) after its time.
FIRST_FRAME_GAP_S = 5.0


class Supervisor:
    """Admission, lifecycle, consistency and limits (see the module docstring)."""

    def __init__(
        self, max_gap_s: float, limiter: CommandLimiter | None,
        consistency: InlierConsistency | None,
    ) -> None:  # fmt: skip
        self.max_gap_s = max_gap_s
        self.limiter = limiter
        self.consistency = consistency
        self.sent = (0.0, 0.0)  # the command sent (after the limits): what moved the robot
        #: every command with the time it was sent (pipeline.latency): the motion between an
        #: image's stamp and now
        self.log = CommandLog()
        self.restart = False  # the next good frame restarts the observer and the filter
        self.latched: str | None = None  # why the estimate was refused for good
        self._closed = False
        self._clock: float | None = None  # timestamp of the last admitted frame
        self._refused_t: float | None = None  # of the last refused frame, if the last was
        self._first_frame = False

    def reset(self, t: float) -> None:
        """A new run from time ``t`` (s)."""
        self.latched = None
        if self.limiter is not None:
            self.limiter.reset(t)
        if self.consistency is not None:
            self.consistency.reset()
        self._clock = t
        self._refused_t = None
        self._first_frame = True
        self.restart = False
        self.sent = (0.0, 0.0)
        self.log.reset(t)

    # ------------------------------------------------------------------ lifecycle
    def close(self) -> None:
        self._closed = True

    @property
    def closed(self) -> bool:
        return self._closed

    # ------------------------------------------------------------------ admission
    def admit(self, t: float, gap_s: float | None = None) -> Command | None:
        """Check a frame's timestamp (s): None if it is accepted, else the stop command.

        ``gap_s``: a larger gap to accept for this frame alone (s; None: ``max_gap_s``), for a
        caller that knows the gap is its own doing, e.g. a node that dropped the frames in
        between while it was busy and knows the commands that moved the robot meanwhile.
        Accepted: finite, and ``0 < t - t_prev <= max_gap_s`` for ``t_prev`` the previous
        accepted frame's time or, right after a refusal, the refused frame's (so a clock that
        jumped for good is followed from its second frame on); the first frame after
        ``initialize`` may be up to ``FIRST_FRAME_GAP_S`` after its time (the robot has not
        moved). After a refusal the next accepted frame restarts the observer and the filter."""
        if self._closed:
            return self.stop(CLOSED, "the controller is closed: build a new one")
        try:
            t = float(t)
        except (TypeError, ValueError):
            return self._refuse(None, f"t = {t!r} is not a time: pass the frame's time in s")
        if not math.isfinite(t):
            return self._refuse(None, f"t = {t!r} s is not finite: the clock is broken")
        gap = self.max_gap_s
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

    def stamp_and_now(
        self, t: float, now: float | None, latency_s: float | None
    ) -> tuple[float, float, Command | None]:
        """``(stamp, now, None)`` of a frame given at ``t`` (s), or the stop when its age is
        not usable (pipeline.latency). ``t`` is the image's stamp and ``now`` (None: ``t``)
        the time the command is for; with ``latency_s`` (the config's) the stamp is ``now -
        latency_s`` instead (``t`` is then the image's arrival when ``now`` is None)."""
        try:
            t = float(t)
            now = t if now is None else float(now)
        except (TypeError, ValueError):
            return math.nan, math.nan, None  # admit() refuses the time and says why
        if not math.isfinite(t):
            return t, t, None  # admit() refuses it and says why
        if latency_s is not None:  # the stamps are not trusted: the image is latency_s old
            t = now - latency_s
        if not math.isfinite(now):
            return t, t, self.stop(BAD_INPUT, f"now = {now!r} s is not finite: the clock is "
                                   "broken")  # fmt: skip
        age = now - t
        if age < -FUTURE_TOLERANCE_S:
            return t, now, self.stop(BAD_INPUT, f"the image is stamped {-age:.3g} s after now "
                                     f"({t:.6g} against {now:.6g} s): the camera's clock and "
                                     "the controller's differ; stamp both on one clock, or set "
                                     "latency_s", t=now)  # fmt: skip
        if age > self.max_gap_s:
            why = (f"the image is {age:.3g} s old (stamped {t:.6g} s, now {now:.6g} s), more "
                   f"than max_gap_s = {self.max_gap_s:g} s: too old to drive on")  # fmt: skip
            return t, now, self.stop(BAD_INPUT, why, t=now)
        return t, max(now, t), None

    def _refuse(self, t: float | None, why: str) -> Command:
        self._refused_t = t
        self.restart = True
        return self.stop(BAD_INPUT, why)

    def inconsistent(self, n_inliers: int, n_correspondences: int) -> str | None:
        """Why the tracks no longer fit one motion (None: they do, or the check is off)."""
        if self.consistency is None:
            return None
        return self.consistency.update(n_inliers, n_correspondences)

    # ------------------------------------------------------------------ commands
    def note_stop(self, t: float | None = None, sent_at: float | None = None) -> None:
        """The robot was stopped (here or upstream, e.g. a bad image): predict zero motion.
        ``sent_at``: when the zero was sent, if not at ``t`` (s, the stamps' clock), for the
        command log."""
        self.sent = (0.0, 0.0)
        if self.limiter is not None:
            self.limiter.stop(t)
        at = sent_at if sent_at is not None else t
        if at is not None:
            self.log.record(at, 0.0, 0.0)

    def stop(self, status: str, message: str, t: float | None = None, **kw: Any) -> Command:
        """Zero velocity, ``status`` and why."""
        self.note_stop(t)
        return Command(0.0, 0.0, status, message, **kw)

    def failure(self, exc: Exception, t: float | None = None, **kw: Any) -> Command:
        """The stop for an exception raised while a command was computed: bad input, too few
        correspondences, or a failed estimate (named, with its message)."""
        if isinstance(exc, InvalidParameterError):
            return self.stop(BAD_INPUT, str(exc), t=t, **kw)
        if isinstance(exc, EpihomeError):
            status = TOO_FEW if isinstance(exc, TooFewPointsError) else ESTIMATE_FAILED
            return self.stop(status, f"{type(exc).__name__}: {exc}", t=t, **kw)
        return self.stop(ESTIMATE_FAILED, f"unexpected {type(exc).__name__}: {exc}", t=t, **kw)

    def send(
        self, v: float, omega: float, t: float, message: str = "", status: str = OK, **kw: Any
    ) -> Command:
        """The law's command through the limits: what the robot is sent (and remembered)."""
        if not (math.isfinite(v) and math.isfinite(omega)):  # with or without limits
            return self.stop(ESTIMATE_FAILED, f"non-finite command ({v!r}, {omega!r})", t=t)
        limited = False
        if self.limiter is not None:
            lim = self.limiter.limit(v, omega, t)
            v, omega, limited = lim.v, lim.omega, lim.limited
            if limited:
                note = f"limited ({lim.reason})"
                message = f"{message}; {note}" if message else note
        self.sent = (v, omega)
        return Command(v, omega, status, message, limited=limited, **kw)
