r"""The robot's measured motion between frames, for a controller run open loop (replay).

A recording's odometry gives velocity samples ``(t_i, v_i, omega_i)``; the controller wants,
for each frame ``k``, the mean velocity over ``[t_{k-1}, t_k]``:

    v_bar_k = (V(t_k) - V(t_{k-1})) / (t_k - t_{k-1}),    V(t) = \int_{t_0}^{t} v(s) ds

with ``V`` the trapezoidal integral of the samples (linear between them, held constant
beyond the first and last). Computed for all frames at once from one cumulative sum.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from epihome.errors import InvalidParameterError

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class MotionTrack:
    """Velocity samples of the robot: ``t_s`` (increasing, s), ``v_m_s``, ``omega_rad_s``;
    ``source`` names where they came from (for the summary)."""

    t_s: FloatArray
    v_m_s: FloatArray
    omega_rad_s: FloatArray
    source: str = "odometry"

    def __post_init__(self) -> None:
        t, v, w = (np.asarray(a, dtype=float) for a in (self.t_s, self.v_m_s, self.omega_rad_s))
        if t.ndim != 1 or v.shape != t.shape or w.shape != t.shape or t.size < 1:
            raise InvalidParameterError(
                f"motion samples need equal 1-D arrays, got t {t.shape}, v {v.shape}, "
                f"omega {w.shape}"
            )
        if not (np.isfinite(t).all() and np.isfinite(v).all() and np.isfinite(w).all()):
            bad = int(np.flatnonzero(~(np.isfinite(t) & np.isfinite(v) & np.isfinite(w)))[0])
            raise InvalidParameterError(
                f"{self.source}: sample {bad} is not finite (t, v, omega) = "
                f"({t[bad]!r}, {v[bad]!r}, {w[bad]!r}): drop it from the recording"
            )
        if np.any(np.diff(t) <= 0):
            bad = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1
            raise InvalidParameterError(
                f"{self.source}: sample times must increase; sample {bad} at {t[bad]!r} s "
                f"follows {t[bad - 1]!r} s"
            )
        object.__setattr__(self, "t_s", t)
        object.__setattr__(self, "v_m_s", v)
        object.__setattr__(self, "omega_rad_s", w)
        # the trapezoid areas once: a replay asks for one interval a frame
        object.__setattr__(self, "_areas", tuple(_areas(t, a) for a in (v, w)))

    @classmethod
    def per_interval(
        cls, t_s: ArrayLike, v_m_s: ArrayLike, omega_rad_s: ArrayLike, source: str
    ) -> MotionTrack:
        """Velocities held constant over ``[t_k, t_{k+1}]`` (``len(t_s) - 1`` of them, e.g.
        from consecutive truth poses): stored so that :meth:`means` over those same intervals
        gives them back (to about 1e-9 of the jump between neighbouring intervals)."""
        t = np.asarray(t_s, dtype=float)
        v, w = np.asarray(v_m_s, dtype=float), np.asarray(omega_rad_s, dtype=float)
        if t.ndim != 1 or v.shape != (t.size - 1,) or w.shape != v.shape:
            raise InvalidParameterError(
                f"{source}: {t.size} times need {t.size - 1} interval velocities, got "
                f"{v.shape} and {w.shape}"
            )
        # a step function as samples: each value at both ends of its interval (the ends
        # nudged inside by 1e-9 of the interval so the times still increase)
        eps = 1e-9 * np.diff(t)
        tt = np.column_stack([t[:-1] + eps, t[1:] - eps]).ravel()
        return cls(tt, np.repeat(v, 2), np.repeat(w, 2), source)

    def means(self, t_frames: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Mean ``(v, omega)`` over each interval between consecutive frame times: arrays of
        ``len(t_frames) - 1``; frames outside the samples' span see the nearest value held."""
        tf = np.asarray(t_frames, dtype=float)
        if tf.ndim != 1 or np.any(np.diff(tf) <= 0):
            raise InvalidParameterError("frame times must be a 1-D increasing array (s)")
        out = []
        for values, area in zip((self.v_m_s, self.omega_rad_s), self._areas, strict=True):
            cum = _cumulative(self.t_s, values, area, tf)
            out.append(np.diff(cum) / np.diff(tf))
        return out[0], out[1]

    def span_s(self) -> tuple[float, float]:
        return float(self.t_s[0]), float(self.t_s[-1])


def _areas(t: FloatArray, values: FloatArray) -> FloatArray:
    """``V(t_i)``: the trapezoidal integral of ``values`` up to each sample."""
    return np.concatenate([[0.0], np.cumsum(0.5 * (values[1:] + values[:-1]) * np.diff(t))])


def _cumulative(t: FloatArray, values: FloatArray, area: FloatArray, at: FloatArray) -> FloatArray:
    """``V(at)``: the trapezoidal integral of ``values(t)``, held at the end values outside."""
    inside = np.zeros_like(at)  # one sample: the value held (before/after below)
    if t.size >= 2:
        # linear between samples: the trapezoid up to ``at`` inside its interval
        i = np.clip(np.searchsorted(t, at, side="right") - 1, 0, t.size - 2)
        frac_t = np.clip(at, t[0], t[-1]) - t[i]
        slope = (values[i + 1] - values[i]) / (t[i + 1] - t[i])
        inside = area[i] + values[i] * frac_t + 0.5 * slope * frac_t**2
    before = np.minimum(at - t[0], 0.0) * values[0]
    after = np.maximum(at - t[-1], 0.0) * values[-1]
    return inside + before + after


__all__ = ["MotionTrack"]
