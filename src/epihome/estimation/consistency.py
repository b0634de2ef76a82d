"""Does one camera motion still explain the tracks? The inlier fraction over a run.

With a correct camera model every tracked point satisfies the epipolar constraint of the true
motion, so the fraction of RANSAC inliers stays at what the outliers and the noise allow. With
a wrong model (focal length, principal point) no essential matrix fits the normalized points
exactly, and the misfit grows with the baseline: as the robot drives, the inlier fraction falls.
Measured at the reference gains, points mode, the three published starts (about 140 points,
1 px threshold, true focal length 6 mm): the fraction pooled over 5 frames, against its value
over the first 12 frames ("reference"):

=============================  =========  ===============================================
run                            reference  lowest later (x reference)
=============================  =========  ===============================================
exact camera, 0.5 px noise     0.95-0.97  0.88-0.93 (0.91-0.98 x)
50 % outliers                  0.49-0.50  0.40-0.41 (0.80-0.82 x)
2 px noise, 10 % outliers      0.85-0.87  0.80-0.82 (0.94-0.96 x)
principal point 10 px off      1.00       0.80-0.97 x
focal length 3 mm              0.76-1.00  0 (below 0.5 x after 1.3-7.5 s)
focal length 4.5 mm            1.00       0.14-0.30 x (below 0.5 x after 3.7-8.9 s)
=============================  =========  ===============================================

Without this check the 3 mm run from (3, -8, 40 deg) fitted the scale to the wrong geometry
(rho_hat 30 m for 5.6 m) and drove at 0.71 m/s, 3 x the true law's peak; the 4.5 mm runs
drove to a wrong goal and wandered there until the time limit.

:class:`InlierConsistency` compares the inlier fraction pooled over the last ``window`` frames
(counts, not a mean of ratios, so a frame with few points weighs little) with the fraction
pooled over the first ``reference_frames`` frames after :meth:`~InlierConsistency.reset`; below
``min_retention`` of it, the tracks no longer fit one rigid motion and the controller stops.
The reference is not the running best: the best of thousands of noisy frames is biased up.
"""

from __future__ import annotations

import math
from collections import deque

from epihome.errors import InvalidParameterError


class InlierConsistency:
    """Inlier fraction now against the start of the run.

    ``update(n_inliers, n_points)`` once per estimated frame returns ``None`` while the fraction
    pooled over the last ``window`` frames is at least ``min_retention`` x the fraction pooled
    over the first ``reference_frames`` frames, else a message saying what fell and to what.
    """

    def __init__(
        self, min_retention: float = 0.5, reference_frames: int = 12, window: int = 5
    ) -> None:
        if not (isinstance(min_retention, int | float) and 0 < min_retention < 1):
            raise InvalidParameterError(
                f"min_retention must be a fraction in (0, 1), got {min_retention!r}; e.g. 0.5 "
                "stops when half of the inlier fraction of the run's start is lost"
            )
        for name, value in (("reference_frames", reference_frames), ("window", window)):
            if not (isinstance(value, int) and value >= 1):
                raise InvalidParameterError(f"{name} must be an integer >= 1, got {value!r}")
        self.min_retention = float(min_retention)
        self.reference_frames = reference_frames
        self.window = window
        self._recent: deque[tuple[int, int]] = deque(maxlen=window)
        self.reset()

    def reset(self) -> None:
        """A new run: the next ``reference_frames`` frames set the reference."""
        self._ref_inliers = 0
        self._ref_points = 0
        self._ref_frames = 0
        self._recent.clear()

    @property
    def reference(self) -> float:
        """The inlier fraction of the run's first frames (NaN until there is one)."""
        return self._ref_inliers / self._ref_points if self._ref_points else math.nan

    @property
    def recent(self) -> float:
        """The inlier fraction pooled over the last ``window`` frames (NaN before any)."""
        n = sum(p for _, p in self._recent)
        return sum(i for i, _ in self._recent) / n if n else math.nan

    def update(self, n_inliers: int, n_points: int) -> str | None:
        """Record one frame's RANSAC result; a reason to stop, or None."""
        n_inliers, n_points = int(n_inliers), int(n_points)
        if n_points <= 0:
            return None
        if self._ref_frames < self.reference_frames:
            self._ref_inliers += n_inliers
            self._ref_points += n_points
            self._ref_frames += 1
        self._recent.append((n_inliers, n_points))
        if self._ref_frames < self.reference_frames or len(self._recent) < self.window:
            return None
        ref, now = self.reference, self.recent
        if now >= self.min_retention * ref:
            return None
        return (
            f"the tracks no longer fit one camera motion: the inlier fraction fell from "
            f"{ref:.2f} (first {self.reference_frames} frames) to {now:.2f} (last "
            f"{self.window}), below {self.min_retention:g} x; a calibration (K) error grows "
            "like this with the baseline (check fx, fy, cx, cy and the distortion)"
        )


__all__ = ["InlierConsistency"]
