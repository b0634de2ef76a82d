r"""A ground robot's prior on the relative pose: near-planar motion (hypothesis filter).

Two views of a robot that drives on a plane differ by a rotation about the plane's normal
(the camera's y axis, once the mount is levelled) and a translation in the plane. Road grade,
suspension and a mount that is not quite level add a few degrees out of the plane. A
five-point hypothesis whose pose is far from that (its rotation tilts the normal by tens of
degrees, or its translation climbs steeply) is not a motion the robot can make: on real
imagery such hypotheses are what a wrong consensus of 15-20 chance matches looks like (KITTI
01, frames 16-20 against frame 35: tilts of 41-86 deg, 12 deg of elevation).

For ``E = U diag(1, 1, 0) V^T`` (``x2^T E x1 = 0``, ``X2 = R X1 + t``) the translation is
``+-U[:, 2]`` and the rotation one of ``U W V^T``, ``U W^T V^T`` (each up to its determinant's
sign). A hypothesis is plausible when ``asin(|t_y|) <= max_elevation_deg`` and the smaller of
its two rotations' tilts, ``acos(|R[1, 1]|)`` (the angle between the two cameras' y axes),
is ``<= max_tilt_deg``. Cheirality is not needed: both candidates of a translation have the
same elevation, and the twisted pair's spurious rotation tilts by about 180 deg.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

_W = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def near_planar(E9: NDArray, max_tilt_deg: float, max_elevation_deg: float) -> NDArray[np.bool_]:
    """Which of the ``(9, H)`` row-major hypotheses ``E9`` are near-planar motions (module
    docstring); non-finite hypotheses are not."""
    H = E9.shape[1]
    if H == 0:
        return np.zeros(0, dtype=bool)
    E = np.ascontiguousarray(E9.T, dtype=float).reshape(H, 3, 3)
    finite = np.isfinite(E).all(axis=(1, 2))
    E = np.where(finite[:, None, None], E, 0.0)
    U, _, Vt = np.linalg.svd(E)
    sin_elev = np.abs(U[:, 1, 2])  # |t_y| of the unit translation
    cos_tilt = np.zeros(H)
    for W in (_W, _W.T):
        # R[1, 1] of U W V^T, with the determinant's sign: only row 1 of U W and column 1 of V^T
        R = U @ W @ Vt
        r11 = R[:, 1, 1] * np.sign(np.linalg.det(R))
        cos_tilt = np.maximum(cos_tilt, np.abs(r11))
    ok = sin_elev <= np.sin(np.radians(max_elevation_deg))
    ok &= cos_tilt >= np.cos(np.radians(max_tilt_deg))
    return ok & finite


__all__ = ["near_planar"]
