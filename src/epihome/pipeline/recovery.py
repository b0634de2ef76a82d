r"""Search for the target, and retry: what a robot does when the target is not in view.

:class:`RecoveringHoming` wraps an :class:`~epihome.pipeline.image_homing.ImageHomingController`
in a small state machine. Every command still goes through the controller's supervisor, so the
limits, the ramps and the command log apply to it as well.

- **search** (at the start, or after a back-off): the robot turns in place at
  ``SearchConfig.omega_rad_s`` in the direction given. Every ``look_every_rad`` of turn (15
  deg: a third of the camera's field of view, so no view of the target is skipped) it stops for
  ``pause_s`` and matches the frame, taken at rest, against the target image (the controller's
  ``initialize``). On a robot the match takes about a second, and a view that kept turning
  meanwhile is not the view the tracks start from: over DDS the first homing attempt then
  ended "tracks inconsistent". It resumes homing once an
  initialization's first motion estimate is supported by at least ``min_matches`` matches and
  ``min_inlier_fraction`` of them: in the rendered room another wall gave 58-84 matches, of
  which 15-17 agreed on a motion, and the target 118-218, of which 55-86 % did. While the
  target is still coming into view (under ``good_fraction`` of the matches agree, and more
  than at the last look) it turns on, so that the robot homes from a view with the target in
  it rather than at its edge. After
  ``max_turn_rad`` of turning (a full turn) it fails with "target not found", and the best
  consensus is in the message.
- **homing**: the controller's own commands. When a stop status (too few tracks, tracks
  inconsistent, estimate jumped, ...) lasts ``RetryConfig.give_up_after_s``, the attempt has
  failed, and its reason is kept.
- **back off**: the robot reverses at ``backoff_v_m_s`` for ``backoff_m``, then searches
  again (re-initialization on the new view).
- After ``max_attempts`` failed attempts it fails for good ("failed"), with the reason of each
  attempt. A failure or an arrival holds the robot at zero.

While searching or backing off, the command's status is "ok" and its ``mode`` says
``"search"`` or ``"back off"``, so a driver executes it as any other. The turned angle and the
backed-off distance are integrated from the commands sent.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from epihome.control.terminal import ARRIVED
from epihome.errors import EpihomeError, InvalidParameterError
from epihome.pipeline.command import OK, Command
from epihome.pipeline.image_config import FrameInfo
from epihome.pipeline.image_homing import ImageHomingController

SEARCH = "search"
HOMING = "homing"
BACK_OFF = "back off"
FAILED = "failed"
DONE = "arrived"
#: The stop status of a search that turned a full turn without finding the target.
NOT_FOUND = "target not found"
NO_TRACKS = FrameInfo(np.empty((0, 2)), np.empty(0, dtype=np.int64), np.zeros(0, dtype=bool),
                      np.empty((0, 2)))  # fmt: skip


def _positive(obj: object, *names: str) -> None:
    for name in names:
        v = getattr(obj, name)
        if (
            isinstance(v, bool)
            or not isinstance(v, int | float)
            or not (math.isfinite(v) and v > 0)
        ):
            raise InvalidParameterError(
                f"{type(obj).__name__}.{name} must be a positive number, got {v!r}"
            )


@dataclass(frozen=True)
class SearchConfig:
    """The turn in place that looks for the target (rad/s, rad, s)."""

    omega_rad_s: float = 0.3
    max_turn_rad: float = 2.0 * math.pi
    #: turn between two looks (rad); a look is a match against the target: 30-100 ms here,
    #: about a second on a loaded robot, where looks by time kept it standing most of the turn
    look_every_rad: float = math.radians(15.0)
    pause_s: float = 0.25  # stopped this long before each look, so that it looks at rest
    min_matches: int = 30  # of the first view's E_ct0 consensus (inliers), not raw matches
    min_inlier_fraction: float = 0.35  # ... and this fraction of the matches
    #: below this fraction, while the consensus still grows from look to look, the target is
    #: at the edge of the view: the search turns on (a view past the peak is taken)
    good_fraction: float = 0.75
    direction: int = 1  # +1: to the left (omega > 0), -1: to the right

    def __post_init__(self) -> None:
        _positive(self, "omega_rad_s", "max_turn_rad", "look_every_rad", "pause_s", "min_matches",
                  "min_inlier_fraction", "good_fraction")  # fmt: skip
        if self.direction not in (-1, 1):
            raise InvalidParameterError(
                f"SearchConfig.direction must be 1 or -1, got {self.direction!r}"
            )


@dataclass(frozen=True)
class RetryConfig:
    """How an attempt ends and what follows (m, m/s, s)."""

    max_attempts: int = 3
    backoff_m: float = 0.3
    backoff_v_m_s: float = 0.1
    give_up_after_s: float = 2.0

    def __post_init__(self) -> None:
        _positive(self, "max_attempts", "backoff_m", "backoff_v_m_s", "give_up_after_s")


@dataclass
class Attempt:
    """One attempt: when it started (s), how it ended, and why."""

    start_s: float
    outcome: str = ""  # "", "arrived", or the stop that ended it
    reason: str = ""


@dataclass
class _Motion:
    """The angle turned (rad) and the distance driven (m), from the commands sent."""

    t: float = math.nan
    v: float = 0.0
    omega: float = 0.0
    turned: float = 0.0
    driven: float = 0.0

    def advance(self, t: float) -> None:
        if math.isfinite(self.t) and t > self.t:
            self.turned += abs(self.omega) * (t - self.t)
            self.driven += abs(self.v) * (t - self.t)
        self.t = t


@dataclass
class RecoveringHoming:
    """An image controller with a search for the target and retries (module docstring).

    A :class:`~epihome.pipeline.controller.Controller` on images: ``initialize(target,
    image, t)`` never raises (a first view without the target starts the search), and ``step``
    never raises.
    """

    controller: ImageHomingController
    search: SearchConfig = field(default_factory=SearchConfig)
    retry: RetryConfig = field(default_factory=RetryConfig)
    state: str = field(default=SEARCH, init=False)
    attempts: list[Attempt] = field(default_factory=list, init=False)
    _target: Any = field(default=None, init=False)
    _motion: _Motion = field(default_factory=_Motion, init=False)
    _best: int = field(default=0, init=False)
    _stopped_since: float | None = field(default=None, init=False)
    _final: str = field(default=FAILED, init=False)  # the failure's status
    _why: str = field(default="", init=False)  # why the last match against the target failed
    _pause_since: float | None = field(default=None, init=False)  # stopped to look since (s)
    _coming: int = field(default=0, init=False)  # the consensus of the last look, growing
    _turned_at_look: float = field(default=-1.0, init=False)

    # the controller's per-frame details and counters, as the simulators read them
    def __getattr__(self, name: str) -> Any:
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self.controller, name)

    @property
    def history(self) -> Any:
        return self.controller.history

    def initialize(self, target_image: ArrayLike, current_image: ArrayLike, t: float = 0.0) -> Any:
        """Keep the target; home at once if the first view shows it, else search. Returns
        the controller's initialization, or a :class:`SearchStart` while searching."""
        self._target = target_image
        self.attempts = [Attempt(float(t))]
        init = self._try(current_image, float(t), centre=False)  # in view: home from here
        if init is None:
            self._begin(SEARCH, float(t))
            return SearchStart(self._best)
        return init

    def _begin(self, state: str, t: float) -> None:
        self.state = state
        self._motion = _Motion(t=t)
        self._stopped_since = None
        self._pause_since = None
        self._coming = 0
        self._turned_at_look = -1.0  # turned (rad) at the last look; < 0: none yet

    def _try(self, image: ArrayLike, t: float, centre: bool = True) -> Any:
        """The controller initialized on this view, or None (too few matches, no geometry;
        ``centre``: the target still coming into view)."""
        try:
            init = self.controller.initialize(self._target, image, t)
        except EpihomeError as exc:
            self._why = " ".join(str(exc).split())
            return None
        core = getattr(init, "core", None)  # None while a mount calibration runs
        n_in = int(core.n_inliers) if core is not None else int(init.n_matches)
        self._best = max(self._best, n_in)
        c = self.search
        frac = n_in / max(int(init.n_matches), 1)
        if n_in < c.min_matches or frac < c.min_inlier_fraction:
            # another wall's texture can give 60-80 matches, of which a two-point solver
            # keeps 15-17 (measured in the room): a chance consensus, not the target
            self._why = (f"{n_in} of {init.n_matches} matches agree on a motion (need "
                         f"{c.min_matches} and {c.min_inlier_fraction:.0%})")  # fmt: skip
            return None
        if centre and frac < c.good_fraction and n_in > self._coming:
            # the target at the edge of the view: the virtual target built there led every
            # attempt over DDS to "estimate jumped" 0.2-0.5 m from the goal; turn on while
            # the consensus grows (measured in the room: 55 % at the edge, 79-86 % in view)
            self._coming = n_in
            self._why = (f"the target is coming into view ({n_in} of {init.n_matches} matches "
                         "agree): turning on")  # fmt: skip
            return None
        self.state = HOMING
        self._stopped_since = None
        return init

    def step(
        self, image: ArrayLike, t: float, motion: tuple[float, float] | None = None,
        gap_s: float | None = None, now: float | None = None,
    ) -> Command:  # fmt: skip
        """One frame -> command (module docstring); never raises."""
        try:
            return self._step(image, float(t), motion, gap_s, now)
        except Exception as exc:  # noqa: BLE001 (the robot gets a stop and the reason)
            self.state, self._final = FAILED, FAILED
            self.attempts[-1].reason = f"unexpected {type(exc).__name__}: {exc}"
            return self._stop(FAILED, self._failure(), t)

    def _stop(self, status: str, message: str, t: float) -> Command:
        """Zero, with the status and why (kept in the history and the command log)."""
        ctl = self.controller
        cmd = ctl.core.supervisor.stop(status, message, t=t)
        ctl.history.append(t, cmd)
        return cmd

    def _step(
        self, image: ArrayLike, t: float, motion: tuple[float, float] | None,
        gap_s: float | None, now: float | None,
    ) -> Command:  # fmt: skip
        if self.state == HOMING:
            cmd = self.controller.step(image, t, motion, gap_s, now)
            return self._homing(cmd, t)
        if self.state == DONE:
            return self._stop(ARRIVED, "holding at the goal", t)
        if self.state == FAILED:
            return self._stop(self._final, self._failure(), t)
        refused = self.controller.core.supervisor.admit(t, gap_s)  # the frame's time, as homing
        if refused is not None:  # a broken or jumping clock: no turn, no reverse on it
            self.controller.history.append(t, refused)
            return refused
        self._motion.advance(t)
        if self.state == BACK_OFF:
            if self._motion.driven >= self.retry.backoff_m:
                self._begin(SEARCH, t)
            else:
                return self._send(-self.retry.backoff_v_m_s, 0.0, t, BACK_OFF,
                                  f"backing off {self._motion.driven:.2f} of "
                                  f"{self.retry.backoff_m:g} m")  # fmt: skip
        # search: turn in place; now and then stop, and match a view taken at rest (on a
        # robot the match takes a second, and a view that turned meanwhile is not the one
        # the tracks start from)
        if self._pause_since is None and (
            self._motion.turned - self._turned_at_look >= self.search.look_every_rad
            or self._turned_at_look < 0  # the first look of a search: at once
        ):
            self._pause_since = t
        if self._pause_since is not None:
            if t - self._pause_since < self.search.pause_s:
                return self._send(0.0, 0.0, t, SEARCH, "searching for the target: stopped to "
                                  f"look (turned {math.degrees(self._motion.turned):.0f} "
                                  "deg)")  # fmt: skip
            self._pause_since = None
            self._turned_at_look = self._motion.turned
            if self._try(image, t) is not None:
                return self.controller.step(image, t, motion, gap_s, now)
        if self._motion.turned >= self.search.max_turn_rad:
            self.state, self._final = FAILED, NOT_FOUND
            why = (f"{NOT_FOUND} after turning {math.degrees(self._motion.turned):.0f} deg (best "
                   f"{self._best} matches; last: {self._why})")  # fmt: skip
            self.attempts[-1].outcome, self.attempts[-1].reason = NOT_FOUND, why
            return self._stop(NOT_FOUND, self._failure(), t)
        omega = self.search.direction * self.search.omega_rad_s
        return self._send(0.0, omega, t, SEARCH, f"searching for the target: turned "
                          f"{math.degrees(self._motion.turned):.0f} deg")  # fmt: skip

    def _send(self, v: float, omega: float, t: float, mode: str, message: str) -> Command:
        ctl = self.controller
        cmd = ctl.core.supervisor.send(v, omega, t, message, status=OK, mode=mode)
        ctl.core.supervisor.log.record(t, cmd.v, cmd.omega)
        ctl.history.append(t, cmd)
        ctl.last_frame = NO_TRACKS  # no tracks while it searches or backs off
        self._motion.v, self._motion.omega = cmd.v, cmd.omega
        return cmd

    def _homing(self, cmd: Command, t: float) -> Command:
        if cmd.status == ARRIVED:
            self.state = DONE
            self.attempts[-1].outcome = ARRIVED
            return cmd
        if cmd.ok:
            self._stopped_since = None
            return cmd
        if self._stopped_since is None:
            self._stopped_since = t
        if t - self._stopped_since < self.retry.give_up_after_s:
            return cmd  # a stop the controller may recover from by itself
        last = self.attempts[-1]
        last.outcome, last.reason = cmd.status, f"{cmd.status}: {cmd.message}"
        if len(self.attempts) >= self.retry.max_attempts:
            self.state, self._final = FAILED, FAILED
            return self._stop(FAILED, self._failure(), t)
        self.attempts.append(Attempt(t))
        self._begin(BACK_OFF, t)
        return self._send(-self.retry.backoff_v_m_s, 0.0, t, BACK_OFF,
                          f"attempt {len(self.attempts) - 1} failed ({last.reason[:80]}); "
                          "backing off")  # fmt: skip

    def _failure(self) -> str:
        parts = [f"attempt {i + 1}: {a.reason or a.outcome or 'unfinished'}"
                 for i, a in enumerate(self.attempts)]  # fmt: skip
        return f"gave up after {len(self.attempts)} attempt(s): " + "; ".join(parts)

    def close(self) -> None:
        self.controller.close()

    @property
    def closed(self) -> bool:
        return bool(self.controller.closed)

    def note_stop(self, t: float | None = None, sent_at: float | None = None) -> None:
        self.controller.note_stop(t, sent_at)


@dataclass(frozen=True)
class SearchStart:
    """What :meth:`RecoveringHoming.initialize` returns when the first view has no target:
    the search begins (the simulators read these fields)."""

    n_matches: int
    n_target_features: int = 0
    n_current_features: int = 0
    n_tracks: int = 0
    n_virtual: int = 0
    alpha_star: float = 0.0


__all__ = [
    "BACK_OFF",
    "DONE",
    "FAILED",
    "HOMING",
    "NOT_FOUND",
    "SEARCH",
    "Attempt",
    "RecoveringHoming",
    "RetryConfig",
    "SearchConfig",
    "SearchStart",
]
