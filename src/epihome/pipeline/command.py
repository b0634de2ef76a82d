"""What the stages hand the robot: the :class:`Command` and its statuses.

Every controller's ``step`` returns a :class:`Command`. A status other than ``"ok"`` or
``"arrived"`` means stop: the velocities are then zero and ``message`` says why.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from numpy.typing import NDArray

from epihome.control.terminal import APPROACH, ARRIVED

OK = "ok"
TOO_FEW = "too few correspondences"
ESTIMATE_FAILED = "estimate failed"
BAD_INPUT = "bad input"
NOT_INITIALIZED = "not initialized"
CLOSED = "closed"
UNCONFIRMED = "arrival not confirmed"
NO_BASELINE = "no baseline"
INCONSISTENT = "tracks inconsistent"
JUMPED = "estimate jumped"
UNCONFIRMED_STATE = "estimate unconfirmed"  # the target view contradicts the virtual target
UNCERTAIN = "state uncertain"  # a coasted state too uncertain to drive on
MOUNT_UNCALIBRATED = "mount not calibrated"  # ImageConfig.calibrate_mount's manoeuvre failed
#: ``Command.mode`` during the mount's calibration manoeuvre (status "ok": it moves the robot)
CALIBRATING = "calibrating mount"

#: The statuses that carry a state read from the frame (or coasted on the filter).
STATE_OK = (OK, ARRIVED)


@dataclass(frozen=True)
class Command:
    """What a controller's ``step`` returns (SI units; NaN where not measured)."""

    v: float  # m/s
    omega: float  # rad/s
    status: str
    message: str = ""
    rho_bar: float = math.nan
    alpha: float = math.nan
    phi: float = math.nan
    psi: float = math.nan
    rho_hat: float = math.nan  # m
    n_correspondences: int = 0
    n_inliers: int = 0
    E_cv: NDArray | None = None
    sigma_pos_m: float = math.nan  # 1-sigma of the position estimate (state filter)
    sigma_phi: float = math.nan  # 1-sigma of the heading estimate, rad
    mode: str = APPROACH
    inlier_ids: NDArray | None = None  # ids of the correspondences E_cv's estimate kept
    coasting: bool = False  # no measurement: the state filter's prediction drove the law
    limited: bool = False  # RobotLimits changed the law's command (``message`` says how)
    scale_m: float = math.nan  # Y, the scale of rho_bar (m), as the observer estimates it
    sigma_scale_m: float = math.nan  # its 1-sigma (m); NaN where the observer has none
    view_offset_px: float = math.nan  # median offset from the target view (arrival check)
    # this frame's reading, before the filter: 1-sigmas (rad) of the target view's bearing
    # and heading from its inliers (NaN: not measured), and which view gave the angles
    sigma_psi_meas: float = math.nan
    sigma_phi_meas: float = math.nan
    state_from: str = ""  # "target view", "virtual target" or "" (no reading)

    @property
    def ok(self) -> bool:
        """The robot may execute the command (moving, aligning, or arrived and holding)."""
        return self.status in STATE_OK
