"""Faults injected between the simulated world and the controller (the fault campaign).

A :class:`Faults` describes what goes wrong on the way from the camera to the controller; the
closed loops (:func:`~epihome.sim.vision.simulate_vision`,
:func:`~epihome.sim.image_loop.simulate_images`) apply it each control period ``k`` (true time
``t = k dt``):

- ``drop_every = n``: every ``n``-th frame never reaches the controller; the robot keeps
  executing the last command it received (a base holds its last ``cmd_vel``);
- ``jitter_s``: each timestamp is off by a uniform error in ``[-jitter_s, jitter_s]`` (the
  robot still moves for the true period);
- ``time_back_at_s``, ``time_back_s``: the frame nearest that time is stamped
  ``time_back_s`` in the past (a clock glitch);
- ``blackout``: ``(t0, duration)``: the camera sees nothing (a black image, or no points);
- ``occluder``: ``(t0, sweep_s, width_px)``: a dark band sweeps the image from left to right
  (images only), losing every track it covers.

The faults change what the controller is given, never the robot's true motion model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from epihome.errors import InvalidParameterError


@dataclass(frozen=True)
class Faults:
    """What goes wrong between the world and the controller (see the module docstring)."""

    drop_every: int = 0
    jitter_s: float = 0.0
    time_back_at_s: float | None = None
    time_back_s: float = 1.0
    blackout: tuple[float, float] | None = None
    occluder: tuple[float, float, int] | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        if not (
            isinstance(self.drop_every, int) and (self.drop_every == 0 or self.drop_every >= 2)
        ):
            raise InvalidParameterError(
                f"drop_every must be 0 (none) or an integer >= 2, got {self.drop_every!r}"
            )
        if not (math.isfinite(self.jitter_s) and self.jitter_s >= 0):
            raise InvalidParameterError(f"jitter_s must be >= 0 s, got {self.jitter_s!r}")
        for name in ("blackout", "occluder"):
            value = getattr(self, name)
            if value is not None and not (value[0] >= 0 and value[1] > 0):
                raise InvalidParameterError(
                    f"{name} must be (t0 >= 0, duration > 0), got {value!r}"
                )

    def rng(self) -> np.random.Generator:
        return np.random.default_rng(self.seed)

    def delivered(self, k: int) -> bool:
        """Whether frame ``k`` reaches the controller (frame 0 always does)."""
        return self.drop_every == 0 or k == 0 or k % self.drop_every != 0

    def stamp(self, t: float, dt: float, rng: np.random.Generator) -> float:
        """The timestamp the controller is given for a frame taken at true time ``t``."""
        s = t
        if self.jitter_s > 0 and t > 0:
            s += float(rng.uniform(-self.jitter_s, self.jitter_s))
        if self.time_back_at_s is not None and abs(t - self.time_back_at_s) < 0.5 * dt:
            s -= self.time_back_s
        return s

    def blind(self, t: float) -> bool:
        """The camera sees nothing at ``t`` (blackout)."""
        b = self.blackout
        return b is not None and b[0] <= t < b[0] + b[1]

    def image(self, t: float, rgb: NDArray[np.uint8]) -> NDArray[np.uint8]:
        """The image the controller gets at ``t``: blacked out, or with the occluder band."""
        if self.blind(t):
            return np.zeros_like(rgb)
        o = self.occluder
        if o is None or not (o[0] <= t <= o[0] + o[1]):
            return rgb
        t0, sweep_s, width = o
        c = -width + (rgb.shape[1] + width) * (t - t0) / sweep_s
        out = rgb.copy()
        out[:, max(0, int(c)) : max(0, int(c + width))] = 20
        return out


__all__ = ["Faults"]
