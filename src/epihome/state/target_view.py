r"""The current view against the target view, directly: heading and residual offset.

When the robot is at the target *position*, the current and target cameras share their centre
and differ by the heading ``phi`` alone (a rotation about the vertical axis), so every
correspondence satisfies ``p_t ~ R_wc(phi) p_c`` (docs/method.md section 1) and its azimuth
``atan2(x, z)`` is shifted by exactly ``phi``::

    az(p_c) = az(p_t) + phi

:func:`compare_with_target` estimates ``phi`` as the (circular) median of the azimuth
differences, derotates the current points by it and returns the median remaining offset from
the target points: the parallax left after removing the heading. It is zero (up to image
noise) at the target position whatever the heading, and grows with the distance from it: a
lateral error ``e`` at depth ``d`` shifts a point by about ``f e / d`` px, an error along the
optical axis by ``r e / d`` px at ``r`` px from the principal point. It needs no essential
matrix, no calibration beyond the normalization and no virtual target, so it can vouch for an
arrival the state estimate claims (and say the robot is already there before a run starts,
where ``E_ct`` is undefined for lack of baseline).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from epihome.robot.kinematics import wrap_angle


@dataclass(frozen=True)
class TargetViewMatch:
    """``phi`` (rad) of the current view relative to the target view, and the median offset
    (normalized image units; multiply by the focal length for px) left after derotation, over
    ``n_points`` correspondences."""

    phi: float
    offset: float
    n_points: int


def compare_with_target(x_c: NDArray, x_t: NDArray) -> TargetViewMatch:
    """Heading and residual offset of ``x_c`` against ``x_t`` (row ``i`` of each the same
    scene point; ``(N, 3)`` normalized homogeneous points with third coordinate 1, ``N >= 1``).
    """
    az = wrap_angle(np.arctan2(x_c[:, 0], x_c[:, 2]) - np.arctan2(x_t[:, 0], x_t[:, 2]))
    # circular median: the median, then the median of the differences wrapped around it
    m = float(np.median(az))
    phi = float(wrap_angle(m + float(np.median(wrap_angle(az - m)))))
    c, s = np.cos(phi), np.sin(phi)
    xt_x = c * x_c[:, 0] - s * x_c[:, 2]
    xt_z = s * x_c[:, 0] + c * x_c[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = xt_x / xt_z
        v = x_c[:, 1] / xt_z
        d = np.hypot(u - x_t[:, 0] / x_t[:, 2], v - x_t[:, 1] / x_t[:, 2])
    d = np.where(xt_z > 0, d, np.inf)  # derotated behind the camera: not the same view
    return TargetViewMatch(phi=phi, offset=float(np.median(d)), n_points=len(d))


__all__ = ["TargetViewMatch", "compare_with_target"]
