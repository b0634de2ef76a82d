"""Planar or general motion: which model the matches support.

The upright and planar solvers assume a camera whose y axis is the plane's normal; the
five-point solver assumes nothing. Where the motion is planar the two-parameter model is
the better estimate (its three extra degrees of freedom only fit noise); where the road tilts
(KITTI: 0.8-2.5 deg of out-of-plane rotation against the goal) it misfits the matches and
its consensus shrinks. The test: the planar model is kept when its robust fit explains at
least ``min_support`` (0.9) of the matches the general one explains.

Measured on the first views (the same matches, 1 px threshold): in the rendered room (level
camera, 13 starts) the planar consensus was 0.96-1.14 x the general one; on the five KITTI
segments that initialize, 0.37-0.74 x. Building the virtual target on the planar model where
it holds took the rendered 13-run sweep's two worst runs from 13.5 and 9.6 mm to 2.8 and
2.7 mm; building it on the planar model on KITTI made in_turn's bearing median 2.9 deg
against 0.3. Torr's GRIC (``3 log(4 n)`` for the three extra parameters, residuals capped at
the threshold) picked the planar model on three of the five KITTI views (19 of 29, 17 of 28
and 14 of 19 matches), two of which then read worse: the penalty outweighs a third of the
support on 60-100 matches.
"""

from __future__ import annotations

from dataclasses import dataclass

from epihome.errors import InvalidParameterError

#: The planar model is kept when it explains this fraction of the general model's inliers.
MIN_PLANAR_SUPPORT = 0.9


@dataclass(frozen=True)
class ModelChoice:
    """Which motion model the matches support: ``planar`` (True) or general, and the two
    consensus sizes it was decided on."""

    planar: bool
    n_planar: int
    n_general: int

    @property
    def model(self) -> str:
        return "planar" if self.planar else "general"


def choose_motion_model(
    n_planar: int, n_general: int, min_support: float = MIN_PLANAR_SUPPORT
) -> ModelChoice:
    """Planar motion when the planar consensus ``n_planar`` is at least ``min_support`` of
    the general one ``n_general`` (the same matches and threshold; module docstring)."""
    if not 0.0 < min_support <= 1.0:
        raise InvalidParameterError(f"min_support must be in (0, 1], got {min_support!r}")
    if n_planar < 0 or n_general < 0:
        raise InvalidParameterError(
            f"consensus sizes must be >= 0, got {n_planar} (planar) and {n_general} (general)"
        )
    return ModelChoice(n_planar >= min_support * n_general, int(n_planar), int(n_general))


__all__ = ["MIN_PLANAR_SUPPORT", "ModelChoice", "choose_motion_model"]
