"""Stage 2a, the target-view reading: bearing and heading from the target image itself.

The method reads the whole state from ``E_cv``, the essential matrix to the virtual target.
The virtual points are transferred once from the first view (docs/method.md section 7), so
every error of that first ``E_ct0`` and of the transferred points stays in them for the
run: on real imagery (KITTI, 20-30 m from the goal, 1-2.5 deg of out-of-plane rotation) it
measured 0.6 deg of heading error with exact matches, where a plain two-view estimate
against the goal image had 0.1 deg. While the current view has a baseline to the target,
the target view itself measures ``psi`` and ``phi`` better: this stage estimates ``E_ct``
from the tracks' target matches each frame and reads them, with their uncertainty:

- robust five-point ``E_ct`` restricted to near-planar motion
  (:mod:`epihome.estimation.plausibility`: ``max_tilt_deg``, ``max_elevation_deg``);
- the pose by cheirality, read as ``(psi, phi)`` with their first-order covariance from the
  inliers (:func:`epihome.estimation.uncertainty.planar_reading`);
- usable only with ``target_min_inliers`` inliers, ``target_min_parallax_px`` of median
  parallax after derotation (without a baseline ``E_ct`` has no bearing: near the goal the
  virtual target takes over, which is what it is for), and both 1-sigmas within
  ``target_max_sigma_deg``; :attr:`TargetReading.why` says which test failed.

The virtual target's ``E_cv`` still gives ``rho_bar`` (the distance in units of ``Y``, which
the observer scales) and the whole state once the target view has no baseline.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from epihome.errors import EpihomeError
from epihome.estimation import decompose_essential, make_estimator
from epihome.estimation.decompose import rotation_angle_deg
from epihome.estimation.uncertainty import PlanarReading, level_rotation, planar_reading
from epihome.pipeline.config import HomingConfig
from epihome.state.target_view import compare_with_target

#: Below this parallax to the target (px), a frame whose reading is not usable is levelled by
#: the rotation onto the target view (TargetReader._rotation_levelling) instead of the last
#: usable reading's levelling: a translation shows there as at most about this much tilt
#: (3 px at a focal of 500 px: 0.3 deg), a suspension's swing as all of it. Measured with a
#: +-1.5 deg swing at 1 Hz: the last 2.8 cm read 1.0-1.6 px and few usable readings, the kept
#: levelling froze at 1.25 deg while the camera swung, and the robot stopped on "estimate
#: jumped" 2.6 cm from the goal.
ROTATION_LEVEL_MAX_PX = 3.0
#: Smallest out-of-plane rotation (rad) that levels the current view before E_cv (0.3 deg:
#: KITTI's are 0.8-2.5 deg, a level camera's estimate a few hundredths)
LEVEL_MIN_TILT_RAD = math.radians(0.3)
#: ... and smallest squared Mahalanobis distance of the tilt from 0 (the reading's first-order
#: covariance, 2 degrees of freedom). The sigmas are overconfident (3-25 x on KITTI), hence
#: 100 (10 sigma): a level camera in the rendered room read 0.03 deg median, 0.68 deg at the
#: 99th percentile with chi2 4.8 median and 58 at the 99th; on in_turn and turn_exit (KITTI)
#: the usable readings' chi2 was 465-8000 from the 10th to the 90th percentile. Single-frame
#: noise tilts of 0.4-1.8 deg still passed both tests in the first 3 s of a level rendered
#: run, hence also the previous reading's agreement (TargetReader._levelling)
LEVEL_MIN_CHI2 = 100.0


@dataclass(frozen=True)
class TargetReading:
    """One frame's reading of the target view (rad; NaN where not measured).

    ``usable``: the law may use ``psi`` and ``phi``; else ``why`` says which test failed.
    ``inlier_ids``: ids of the matches the estimate kept.
    """

    usable: bool
    why: str
    n_pairs: int
    n_inliers: int = 0
    parallax_px: float = math.nan
    psi: float = math.nan
    phi: float = math.nan
    sigma_psi: float = math.nan
    sigma_phi: float = math.nan
    elevation: float = math.nan
    tilt: float = math.nan
    tilt_chi2: float = math.nan
    L: NDArray = field(default_factory=lambda: np.eye(3))  # levels the current view
    inlier_ids: NDArray = field(default_factory=lambda: np.empty(0, dtype=np.int64))


def near_planar_estimator(config: HomingConfig) -> Any:
    """The five-point ``E_ct`` estimator of the target view (and of ``E_ct0`` with it):
    ``threshold_px``, ``seed``, and the near-planar prior ``max_tilt_deg`` /
    ``max_elevation_deg``."""
    return make_estimator(
        "5point", threshold=config.threshold_px / config.focal_px, seed=config.seed,
        max_tilt_deg=config.max_tilt_deg, max_elevation_deg=config.max_elevation_deg,
    )  # fmt: skip


class TargetReader:
    """The target-view reading of :class:`HomingConfig` (see the module docstring)."""

    def __init__(self, config: HomingConfig, estimator: Any | None = None) -> None:
        self.config = config
        #: the robust E_ct estimator (default: :func:`near_planar_estimator`)
        self.estimator = estimator or near_planar_estimator(config)
        self.L = np.eye(3)  # the last usable reading's levelling rotation
        self.last: TargetReading | None = None
        self._normal: NDArray | None = None  # plane normal of the last significant tilt

    def reset(self) -> None:
        """A new run: no reading yet, the view level."""
        self.last = None
        self.L = np.eye(3)
        self._normal = None

    def read(self, x_c: NDArray, x_t: NDArray, ids: NDArray) -> TargetReading:
        """The reading of the current points ``x_c`` against their target-view positions
        ``x_t`` (normalized, row ``i`` of each the same feature ``ids[i]``). Never raises."""
        self.last = out = self._read(x_c, x_t, ids)
        return out

    def _read(self, x_c: NDArray, x_t: NDArray, ids: NDArray) -> TargetReading:
        c = self.config
        n = len(x_c)
        if n < c.target_min_inliers:
            return TargetReading(False, f"{n} target matches < {c.target_min_inliers}", n)
        match = compare_with_target(x_c, x_t)
        parallax = match.offset * c.focal_px
        if not parallax >= c.target_min_parallax_px:
            self.L = self._rotation_levelling(match.rotation)
            return TargetReading(
                False, f"parallax {parallax:.1f} px < {c.target_min_parallax_px:g} px: no "
                "baseline to the target", n, parallax_px=parallax,
            )  # fmt: skip
        if parallax < ROTATION_LEVEL_MAX_PX:  # until a usable reading says otherwise
            self.L = self._rotation_levelling(match.rotation)
        try:
            est = self.estimator(x_c, x_t)
            inl = est.inliers
            R, t, _ = decompose_essential(est.E, x_c[inl], x_t[inl])
        except EpihomeError as exc:
            return TargetReading(False, f"{type(exc).__name__}: {exc}", n, parallax_px=parallax)
        rd: PlanarReading = planar_reading(R, t, x_c[inl], x_t[inl])
        fields = {
            "n_pairs": n, "n_inliers": est.n_inliers, "parallax_px": parallax, "psi": rd.psi,
            "phi": rd.phi, "sigma_psi": rd.sigma_psi, "sigma_phi": rd.sigma_phi,
            "elevation": rd.elevation, "tilt": rd.tilt, "tilt_chi2": rd.tilt_chi2,
            "inlier_ids": ids[inl],
            "L": level_rotation(R),
        }  # fmt: skip
        if est.n_inliers < c.target_min_inliers:
            why = f"{est.n_inliers} inliers < {c.target_min_inliers}"
            return TargetReading(False, why, **fields)
        worst = math.degrees(max(rd.sigma_psi, rd.sigma_phi))
        if not worst <= c.target_max_sigma_deg:
            why = f"1-sigma {worst:.2g} deg > {c.target_max_sigma_deg:g} deg"
            return TargetReading(False, why, **fields)
        self.L = self._levelling(R, rd, fields["L"])
        return TargetReading(True, "", **fields)

    def _rotation_levelling(self, R: NDArray | None) -> NDArray:
        """The levelling with no baseline to the target (near the goal): the current view's
        attitude to the target's is then the rotation that maps its points onto the target's
        (``compare_with_target``), and its part beyond the heading is the camera's tilt (a
        ground robot neither climbs nor sinks, so no translation looks like it). Levelled by
        it when it is at least ``LEVEL_MIN_TILT_RAD``, else not at all: the last usable
        reading's levelling, kept instead, was wrong half the time under a swing (a +-1.5 deg
        pitch at 1 Hz moved E_cv's state 4 cm at 2 cm from the goal, and the robot stopped
        on "estimate jumped")."""
        if R is None:
            return np.eye(3)
        self._normal = np.asarray(R, dtype=float)[1]
        L = level_rotation(R)
        if math.radians(rotation_angle_deg(L)) < LEVEL_MIN_TILT_RAD:
            return np.eye(3)
        return L

    def _levelling(self, R: NDArray, rd: PlanarReading, L: NDArray) -> NDArray:
        """The current view's levelling rotation from a usable reading: only a tilt well
        above the reading's noise (``LEVEL_MIN_TILT_RAD``, ``LEVEL_MIN_CHI2``) that the
        previous usable reading also showed (plane normals within the tilt of each other;
        the previous normal counts even when its own tilt was too small to level by, so a
        swing through level is levelled again on its next frame). A level camera's noise
        tilt would only add itself to E_cv's rays, for as long as the readings that follow
        are not usable (near the goal: the whole terminal phase); a real one (a mount, a
        road's grade, a suspension's swing) persists from frame to frame. ``L``: the
        reading's own levelling rotation of ``R``."""
        normal = np.asarray(R, dtype=float)[1]  # the target's plane normal, current frame
        prev, self._normal = self._normal, normal
        if not (rd.tilt >= LEVEL_MIN_TILT_RAD and rd.tilt_chi2 >= LEVEL_MIN_CHI2):
            return np.eye(3)
        if prev is None or math.acos(min(1.0, float(prev @ normal))) > rd.tilt:
            return np.eye(3)
        return L


__all__ = ["TargetReader", "TargetReading", "near_planar_estimator"]
