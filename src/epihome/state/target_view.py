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

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from epihome.estimation.decompose import rotation_angle_deg
from epihome.estimation.parallax import kabsch
from epihome.robot.kinematics import wrap_angle


@dataclass(frozen=True)
class TargetViewMatch:
    """``phi`` (rad) of the current view relative to the target view, and the median offset
    (normalized image units; multiply by the focal length for px) left after derotation, over
    ``n_points`` correspondences."""

    phi: float
    offset: float
    n_points: int
    tilt: float = 0.0  # the rotation taken out beyond the heading (rad; 0: none)
    #: the whole rotation fitted, ``x_t ~ rotation @ x_c`` (the heading, then what was taken
    #: out beyond it): with no baseline it is the current camera's attitude to the target's
    rotation: NDArray | None = None


def compare_with_target(x_c: NDArray, x_t: NDArray, out_of_plane: bool = True) -> TargetViewMatch:
    """Heading and residual offset of ``x_c`` against ``x_t`` (row ``i`` of each the same
    scene point; ``(N, 3)`` normalized homogeneous points with third coordinate 1, ``N >= 1``).
    ``out_of_plane``: also take out a rotation of up to :data:`MAX_OUT_OF_PLANE_RAD` left
    after the heading (a suspension's pitch, a mount's error), when it lowers the offset: a
    ground robot cannot translate vertically, and a rotation moves every point alike.
    """
    az = wrap_angle(np.arctan2(x_c[:, 0], x_c[:, 2]) - np.arctan2(x_t[:, 0], x_t[:, 2]))
    # circular median: the median, then the median of the differences wrapped around it
    m = float(np.median(az))
    phi = float(wrap_angle(m + float(np.median(wrap_angle(az - m)))))
    c, s = np.cos(phi), np.sin(phi)
    b = np.column_stack([c * x_c[:, 0] - s * x_c[:, 2], x_c[:, 1], s * x_c[:, 0] + c * x_c[:, 2]])
    d = _offsets(b, x_t)
    tilt = 0.0
    rotation = np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])  # b = rotation @ x_c
    if out_of_plane and np.isfinite(d).sum() >= 3:
        # what is left of the rotation (suspension pitch and roll, the heading's residual),
        # fitted on the half the heading alone explains best (a wrong match is not in it)
        use = d <= np.median(d)
        R = kabsch(_unit(b[use]), _unit(x_t[use]))
        angle = math.radians(rotation_angle_deg(R))
        if angle <= MAX_OUT_OF_PLANE_RAD:
            d_r = _offsets(b @ R.T, x_t)
            if np.median(d_r) < np.median(d):
                d, tilt, rotation = d_r, angle, R @ rotation
    return TargetViewMatch(phi=phi, offset=float(np.median(d)), n_points=len(d), tilt=tilt,
                           rotation=rotation)  # fmt: skip


#: The largest rotation left after the heading that :func:`compare_with_target` takes out of
#: the offset (rad): a ground robot's suspension and a mount's error are a few degrees
MAX_OUT_OF_PLANE_RAD = math.radians(5.0)


def _offsets(b: NDArray, x_t: NDArray) -> NDArray:
    """Image distance of the rays ``b`` from the target points (inf behind the camera)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        d = np.hypot(b[:, 0] / b[:, 2] - x_t[:, 0] / x_t[:, 2],
                     b[:, 1] / b[:, 2] - x_t[:, 1] / x_t[:, 2])  # fmt: skip
    return np.where(b[:, 2] > 0, d, np.inf)  # behind the camera: not the same view


def _unit(x: NDArray) -> NDArray:
    return x / np.linalg.norm(x, axis=1, keepdims=True)


__all__ = ["MAX_OUT_OF_PLANE_RAD", "TargetViewMatch", "compare_with_target"]
