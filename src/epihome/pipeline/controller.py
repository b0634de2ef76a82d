"""The one interface every controller a robot can run implements, and its per-step history.

:class:`Controller` is what the simulators, the ROS 2 node, replay and the fault campaign
depend on; epihome's scheme and the published one (:class:`~epihome.pipeline.homing.
VisualHomingController` on points, :class:`~epihome.pipeline.image_homing.
ImageHomingController` on images) implement it, and so must a baseline. The shape is the
usual one of visual-servo toolboxes: ``initialize`` once, ``step`` per frame, a ``history``
of what each step did, and a plot of it.

A controller never raises from ``step``: a frame it cannot use gives ``v = omega = 0`` and a
status saying why (:mod:`epihome.pipeline.command`).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable
from dataclasses import astuple, dataclass, fields
from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from epihome.pipeline.command import Command


class Points(NamedTuple):
    """A points controller's observation: normalized image points ``(N, 2)`` or ``(N, 3)``
    and one integer id per point (a track or scene point index)."""

    x: ArrayLike
    ids: ArrayLike


@dataclass(frozen=True)
class StepRecord:
    """One step of a controller's history (SI units, rad; NaN where not measured)."""

    t: float
    v: float  # m/s, as sent
    omega: float  # rad/s
    status: str
    mode: str
    rho_hat: float
    alpha: float
    phi: float
    psi: float
    n_correspondences: int
    n_inliers: int
    coasting: bool
    limited: bool
    message: str

    @classmethod
    def of(cls, t: Any, cmd: Command) -> StepRecord:
        try:
            t = float(t)
        except (TypeError, ValueError):  # a refused, non-numeric stamp is still a step
            t = math.nan
        return cls(t, cmd.v, cmd.omega, cmd.status, cmd.mode, cmd.rho_hat, cmd.alpha, cmd.phi,
                   cmd.psi, cmd.n_correspondences, cmd.n_inliers, cmd.coasting, cmd.limited,
                   cmd.message)  # fmt: skip


#: Records kept by default: an hour of a 30 Hz camera (a node runs for hours).
HISTORY_STEPS = 108_000


class History:
    """The last ``maxlen`` :class:`StepRecord` of a controller (oldest first).

    ``arrays()`` gives one NumPy array per field; :meth:`plot` draws the commands and the
    state estimate against time (matplotlib, imported on use).
    """

    def __init__(self, maxlen: int = HISTORY_STEPS) -> None:
        self._records: deque[StepRecord] = deque(maxlen=maxlen)

    def append(self, t: Any, cmd: Command) -> None:
        self._records.append(StepRecord.of(t, cmd))

    def clear(self) -> None:
        self._records.clear()

    def extend(self, records: Iterable[StepRecord]) -> None:
        """Append records (e.g. kept across a re-initialization), oldest first."""
        self._records.extend(records)

    def __len__(self) -> int:
        return len(self._records)

    def __getitem__(self, k: int) -> StepRecord:
        return self._records[k]

    def __iter__(self) -> Any:
        return iter(self._records)

    def arrays(self) -> dict[str, NDArray]:
        """``{field: array}`` over the recorded steps."""
        names = [f.name for f in fields(StepRecord)]
        if not self._records:
            return {n: np.empty(0) for n in names}
        cols = zip(*(astuple(r) for r in self._records), strict=True)
        return {n: np.asarray(c) for n, c in zip(names, cols, strict=True)}

    def plot(self, axes: Any = None) -> Any:
        """``v``, ``omega`` and ``rho_hat``, ``alpha``, ``phi`` against ``t``, stops shaded;
        returns the axes (three, made if not given)."""
        import matplotlib.pyplot as plt

        a = self.arrays()
        if axes is None:
            _, axes = plt.subplots(3, 1, sharex=True, figsize=(7, 6))
        t = a["t"]
        stopped = np.array([s not in ("ok", "arrived") for s in a["status"]], dtype=bool)
        axes[0].plot(t, a["v"], label="v (m/s)")
        axes[0].plot(t, a["omega"], label="omega (rad/s)")
        axes[1].plot(t, a["rho_hat"], label="rho_hat (m)")
        axes[2].plot(t, np.degrees(a["alpha"]), label="alpha (deg)")
        axes[2].plot(t, np.degrees(a["phi"]), label="phi (deg)")
        for ax in axes:
            if stopped.any():
                ax.fill_between(t, 0, 1, where=stopped, color="0.85", step="mid",
                                transform=ax.get_xaxis_transform(), label="stopped")  # fmt: skip
            ax.legend(loc="best", fontsize="small")
        axes[-1].set_xlabel("t (s)")
        return axes


@runtime_checkable
class Controller(Protocol):
    """What a robot runs. ``initialize`` takes the controller's first observations (points:
    the matched current and target points and their ids; images: the target and the first
    image) and raises when there is nothing to servo to; ``step`` never raises."""

    history: History
    #: per-frame details of the last step beyond the command (the image controller's
    #: :class:`~epihome.pipeline.image_config.FrameInfo`; None where a controller has none)
    last_frame: Any

    def initialize(self, *first: Any, t: float = 0.0) -> Any: ...

    def step(
        self, observation: Any, t: float, motion: tuple[float, float] | None = None,
        gap_s: float | None = None, now: float | None = None,
    ) -> Command:  # fmt: skip
        """One frame stamped ``t`` (s) -> the command to send. ``motion``: the robot's
        measured mean ``(v m/s, omega rad/s)`` since the last frame when the commands are not
        what moved it; ``gap_s``: a longer gap since the last frame to accept for this frame;
        ``now``: the time the command is for (None: ``t``; later: the image is that old)."""
        ...

    def note_stop(self, t: float | None = None) -> None:
        """The robot was stopped upstream (e.g. a frame that never reached ``step``)."""
        ...

    def close(self) -> None:
        """Every later ``step`` returns status ``"closed"`` with zero velocity."""
        ...

    @property
    def closed(self) -> bool: ...
