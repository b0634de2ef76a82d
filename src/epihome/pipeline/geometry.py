"""Stage 1, geometry: the target view, the virtual target and its upkeep.

Holds two id-sorted tables: every target-view point seen so far (``target_ids``, for the
arrival check on the image) and the virtual points (``virtual_ids``, the partners of ``E_cv``).

- :meth:`TargetGeometry.initialize`: the first current/target matches -> robust ``E_ct0`` ->
  the virtual view at height ``Y`` (epipolar transfer, docs/method.md section 7) -> ``E_cv0``
  and ``alpha*``; or, when the two views already match, no virtual target (no baseline);
- :meth:`~TargetGeometry.add_points`: new matches get virtual points by transfer with the
  current state estimate (beyond the paper);
- :meth:`~TargetGeometry.refine_target`: the virtual target rebuilt from a closer view when its
  reading agrees with the filtered state (beyond the paper);
- :meth:`~TargetGeometry.matched` and :meth:`~TargetGeometry.view_match`: the current points'
  partners, by id (vectorized lookups).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from epihome.control.law import choose_alpha_star
from epihome.errors import (
    DegenerateInputError,
    EpihomeError,
    NoConsensusError,
    StateEstimationError,
)
from epihome.estimation import decompose_essential
from epihome.estimation.base import sampson_distance
from epihome.estimation.decompose import triangulate_depths
from epihome.estimation.model_selection import choose_motion_model
from epihome.estimation.uncertainty import level_points, level_rotation, planar_angles
from epihome.pipeline.config import HomingConfig
from epihome.robot.kinematics import wrap_angle
from epihome.state.essential import essential_ct
from epihome.state.filter import FilteredState
from epihome.state.reading import CvState, initial_state_from_E_ct, state_from_E_cv
from epihome.state.target_view import TargetViewMatch, compare_with_target
from epihome.state.virtual_target import VirtualTarget, build_virtual_target, transfer_at_state

#: ``Y = AUTO_Y_FACTOR x`` the median scene depth, clipped to ``AUTO_Y_RANGE`` (in units of
#: rho0). Measured (0.5 and 1 px, 10% outliers, 3 starts x 4 seeds, 4 scenes of 150 points
#: with depths 2-5, 4-12, 10-30 and 3-25 m): the best ``Y / rho0`` is 0.1-0.25 on every scene,
#: and the published 1 is 2-7x worse. The depth rule alone picked 0.5-0.8 on the far scene
#: (30 / 65 mm median at 0.5 / 1 px against 9.5-11 / 22-26 mm at 0.15-0.2), hence the upper
#: clip at 0.2; below 0.1 the far scene gave cheirality failures at 1 px.
AUTO_Y_FACTOR = 0.25
#: ``EssentialEstimate.method`` of an estimate that is planar motion by construction
_PLANAR_METHODS = ("planar", "upright")
AUTO_Y_RANGE = (0.05, 0.2)


@dataclass(frozen=True)
class Initialization:
    """Outcome of :meth:`TargetGeometry.initialize` (and the controller's ``initialize``)."""

    virtual: VirtualTarget | None
    E_ct0: NDArray | None
    n_matches: int
    n_inliers: int
    alpha_star: float
    state0: CvState | None
    y_ratio: float  # Y / rho0 used for the virtual view
    # the first view already matched the target view: no virtual target was built
    at_goal: TargetViewMatch | None = None
    inlier_ids: NDArray | None = None  # sorted ids of the matches E_ct0 kept
    L: NDArray | None = None  # the rotation that levelled the first view (a general E_ct0)
    # the motion model E_ct0 was estimated with: "planar", "general" (None: the estimator's
    # only one), chosen on the support of each (estimation.model_selection)
    ct_model: str | None = None


@dataclass(frozen=True)
class Replenishment:
    """Outcome of :meth:`TargetGeometry.add_points`: how many candidate matches were offered,
    failed the epipolar check against the current state, were ill-conditioned in the
    transfer, and were added (their ids in ``added_ids``)."""

    n_candidates: int
    n_epipolar_rejected: int
    n_ill_conditioned: int
    added_ids: NDArray

    @property
    def n_added(self) -> int:
        return int(len(self.added_ids))


@dataclass(frozen=True)
class TargetRefinement:
    """Outcome of :meth:`TargetGeometry.refine_target`: ``accepted`` (the virtual target was
    rebuilt), ``reason`` (why not, or ""), the current/target matches offered and the inliers
    of their ``E_ct``, the parallax (median offset after derotation, px), and the new reading
    against the filter's: bearing and heading differences (rad) and the lateral position
    difference (m), with the bounds they were held to."""

    accepted: bool
    reason: str
    n_matches: int = 0
    n_inliers: int = 0
    parallax_px: float = math.nan
    d_psi: float = math.nan
    d_phi: float = math.nan
    lateral_m: float = math.nan
    lateral_bound_m: float = math.nan
    phi_bound: float = math.nan
    n_virtual: int = 0


def planar_projection(
    E: NDArray, x_c: NDArray, x_t: NDArray, inliers: NDArray
) -> tuple[NDArray, NDArray, NDArray]:
    """A general ``E_ct0`` as planar motion: its pose by cheirality, the current view levelled
    (:func:`~epihome.estimation.uncertainty.level_rotation`: road grade, suspension) and the
    planar ``E_ct`` of the levelled pose's ``(psi, phi)``. Returns ``(E_ct, levelled x_c, L)``
    (the transfer of docs/method.md section 7 assumes planar motion; reading a general ``E``'s
    entries as if it were planar mixes its out-of-plane terms into the state)."""
    R, t, _ = decompose_essential(E, x_c[inliers], x_t[inliers])
    L = level_rotation(R)
    psi, phi = planar_angles(R @ L.T, t)
    return essential_ct(1.0, float(wrap_angle(phi - psi)), phi), level_points(x_c, L), L


def scene_height_ratio(E_ct0: NDArray, x_c: NDArray, x_t: NDArray) -> float:
    """``Y / rho0`` from the scene depth: ``AUTO_Y_FACTOR`` times the median depth of the
    matched points in the target view, in units of the baseline ``rho0`` (triangulated with
    the cheirality-chosen pose of ``E_ct0``, whose unit translation *is* ``rho0``), clipped to
    ``AUTO_Y_RANGE``."""
    R, t, front = decompose_essential(E_ct0, x_c, x_t)
    _, depth_t = triangulate_depths(R, t, x_c[front], x_t[front])
    depth = float(np.nanmedian(depth_t)) if np.any(np.isfinite(depth_t)) else 1.0
    return float(np.clip(AUTO_Y_FACTOR * depth, *AUTO_Y_RANGE))


class TargetGeometry:
    """The target view and the virtual target (see the module docstring).

    ``ct_estimator``: the robust ``E_ct`` estimator (initialization and refinement).
    ``planar_estimator``: a planar-motion ``E_ct`` estimator tried beside a general
    ``ct_estimator`` at initialization; the first view's matches choose between them
    (:func:`~epihome.estimation.model_selection.choose_motion_model`). None: only
    ``ct_estimator``.
    """

    def __init__(
        self, config: HomingConfig, ct_estimator: Any, planar_estimator: Any | None = None
    ) -> None:
        self.config = config
        self.ct_estimator = ct_estimator
        self.planar_estimator = planar_estimator
        self.reset()

    def reset(self) -> None:
        """Forget the target: no virtual target, no target-view points."""
        self.at_goal = False
        self.alpha_star = 0.0
        self.virtual_ids = np.empty(0, dtype=np.int64)  # sorted
        self.virtual_points = np.empty((0, 3))
        self.target_ids = np.empty(0, dtype=np.int64)  # sorted; every id seen in the target
        self.target_points = np.empty((0, 3))

    def initialize(self, x_c: NDArray, x_t: NDArray, ids: NDArray) -> Initialization:
        """Build the virtual target from checked matches (row i of ``x_c`` matches row i of
        ``x_t``; ``ids`` distinct). Raises when ``E_ct0`` or the transfer fails."""
        self.reset()
        order = np.argsort(ids)
        self.target_ids, self.target_points = ids[order], x_t[order]
        match = compare_with_target(x_c, x_t)
        if match.offset * self.config.focal_px <= self.config.match_px:
            self.at_goal = True
            return Initialization(
                None, None, len(ids), len(ids), 0.0, None, math.nan, at_goal=match
            )
        est, ct_model = self._estimate_ct0(x_c, x_t)
        inl = est.inliers
        need = self.config.target_min_inliers if self.config.target_reading else 0
        if est.n_inliers < need:  # a chance consensus builds a wrong target for the run
            raise NoConsensusError(
                f"E_ct0 has {est.n_inliers} inliers of {len(ids)} matches, fewer than "
                f"target_min_inliers = {need}: not enough evidence to build the virtual target "
                "on (initialize again on a later, closer view)"
            )
        E_ct0, xc0, L = est.E, x_c, None
        if est.method not in _PLANAR_METHODS:  # a general model (5point, a fallback)
            E_ct0, xc0, L = planar_projection(est.E, x_c, x_t, inl)
            inl = inl & np.isfinite(xc0).all(axis=1)
        y_ratio = self.config.y_ratio
        if y_ratio == "auto":
            y_ratio = scene_height_ratio(E_ct0, xc0[inl], x_t[inl])
        vt = build_virtual_target(
            E_ct0, xc0[inl], x_t[inl], min_angle_deg=self.config.min_angle_deg,
            y_ratio=y_ratio,
        )  # fmt: skip
        assert vt.initial is not None
        alpha_star = float(choose_alpha_star(vt.initial.psi0, self.config.alpha_star))
        order = np.argsort(ids[inl][vt.indices])
        self.virtual_ids = ids[inl][vt.indices][order]
        self.virtual_points = vt.points[order]
        self.alpha_star = alpha_star
        # E_cv0 is known exactly (rho_bar = 1 / y_ratio by construction): the first state.
        state0 = state_from_E_cv(vt.E_cv0, sign_hint=1.0, alpha_star=alpha_star)
        return Initialization(
            vt, E_ct0, len(ids), est.n_inliers, alpha_star, state0, float(y_ratio),
            inlier_ids=np.sort(ids[est.inliers]), L=L, ct_model=ct_model,
        )  # fmt: skip

    def _estimate_ct0(self, x_c: NDArray, x_t: NDArray) -> tuple[Any, str | None]:
        """``E_ct0`` by ``ct_estimator``, or by ``planar_estimator`` where the planar model
        explains nearly as many matches (a level camera on a floor: its estimate is the
        better one; a tilted road: it misfits). Returns the estimate and the model chosen."""
        if self.planar_estimator is None:
            return self.ct_estimator(x_c, x_t), None
        try:
            general = self.ct_estimator(x_c, x_t)
        except EpihomeError:
            planar = self.planar_estimator(x_c, x_t)
            return planar, "planar" if planar.method in _PLANAR_METHODS else "general"
        try:
            planar = self.planar_estimator(x_c, x_t)
        except EpihomeError:
            return general, "general"
        if planar.method not in _PLANAR_METHODS:  # it fell back to a general solver
            return general, "general"
        choice = choose_motion_model(planar.n_inliers, general.n_inliers)
        return (planar if choice.planar else general), choice.model

    # ------------------------------------------------------------------ lookups
    def matched(self, x_c: NDArray, ids: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        """``(x_c, x_v, ids)`` of the given points that have a virtual partner."""
        found, pos = lookup(self.virtual_ids, ids)
        return x_c[found], self.virtual_points[pos[found]], ids[found]

    def target_pairs(self, x_c: NDArray, ids: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        """``(x_c, x_t, ids)`` of the given points whose target-view position is known."""
        found, pos = lookup(self.target_ids, ids)
        return x_c[found], self.target_points[pos[found]], ids[found]

    def view_match(self, x_c: NDArray, ids: NDArray) -> TargetViewMatch | None:
        """The current points against their target-view positions (None if none is known)."""
        found, pos = lookup(self.target_ids, ids)
        if not np.any(found):
            return None
        return compare_with_target(x_c[found], self.target_points[pos[found]])

    # ------------------------------------------------------------------ upkeep
    def add_points(
        self, xc: NDArray, xt: NDArray, ids: NDArray, rho_bar: float, alpha: float, phi: float,
        epipolar_px: float | None = None,
    ) -> Replenishment:  # fmt: skip
        """Virtual points for new checked matches, by transfer at the state ``(rho_bar, alpha,
        phi)``; each must satisfy the epipolar constraint of ``E_ct(alpha, phi)`` (Sampson
        distance <= ``epipolar_px``, default 3 x ``threshold_px``) and be well-conditioned in
        the transfer (:func:`transfer_at_state`). Ids already in use are ignored."""
        fresh = ~np.isin(ids, self.virtual_ids)
        xc, xt, ids = xc[fresh], xt[fresh], ids[fresh]
        self._add_target(ids, xt)
        thr_px = 3.0 * self.config.threshold_px if epipolar_px is None else float(epipolar_px)
        E_ct = essential_ct(1.0, alpha, phi)  # the scale cancels in the Sampson distance
        d_px = sampson_distance(E_ct, xc, xt) * self.config.focal_px
        ep_ok = d_px <= thr_px
        pts, idx, _ = transfer_at_state(
            rho_bar, alpha, phi, xc[ep_ok], xt[ep_ok], self.config.min_angle_deg
        )
        new_ids = ids[ep_ok][idx]
        self.virtual_ids, self.virtual_points = merge(
            self.virtual_ids, self.virtual_points, new_ids, pts
        )
        return Replenishment(
            n_candidates=len(ids),
            n_epipolar_rejected=int(np.count_nonzero(~ep_ok)),
            n_ill_conditioned=int(np.count_nonzero(ep_ok) - len(idx)),
            added_ids=new_ids,
        )

    def refine_target(
        self, x_c: NDArray, ids: NDArray, f: FilteredState, y_scale: float, rho_bar: float, *,
        min_inliers: int = 60, min_parallax_px: float = 8.0, n_sigma: float = 3.0,
        lateral_floor_m: float = 0.01, phi_floor_deg: float = 0.2,
    ) -> TargetRefinement:  # fmt: skip
        """Rebuild the virtual target from the current view if its reading agrees with the
        filtered state ``f`` (see :meth:`VisualHomingController.refine_target`); ``y_scale``
        the observer's scale (m), ``rho_bar`` the last reading's distance (``E_ct`` has
        none)."""
        found, pos = lookup(self.target_ids, ids)
        xc, xt, mid = x_c[found], self.target_points[pos[found]], ids[found]
        n = len(xc)
        if n < min_inliers:
            return TargetRefinement(False, f"{n} target matches, fewer than {min_inliers}", n)
        parallax = compare_with_target(xc, xt).offset * self.config.focal_px
        if not parallax >= min_parallax_px:
            return TargetRefinement(
                False, f"parallax {parallax:.1f} px < {min_parallax_px:g} px: no baseline for "
                "E_ct", n, parallax_px=parallax,
            )  # fmt: skip
        try:
            est = self.ct_estimator(xc, xt)
            inl = est.inliers
            if est.n_inliers < min_inliers:
                return TargetRefinement(
                    False, f"{est.n_inliers} inliers of E_ct, fewer than {min_inliers}", n,
                    est.n_inliers, parallax,
                )  # fmt: skip
            new = initial_state_from_E_ct(est.E, xc[inl], xt[inl], alpha_star=self.alpha_star)
        except (NoConsensusError, DegenerateInputError, StateEstimationError) as exc:
            return TargetRefinement(False, f"E_ct: {type(exc).__name__}: {exc}", n)
        y_scale = y_scale if math.isfinite(y_scale) else 1.0
        rho_hat = f.rho_bar * y_scale
        d_psi = float(wrap_angle(new.psi0 - f.psi))
        d_phi = float(wrap_angle(new.phi0 - f.phi))
        lateral = rho_hat * abs(math.sin(d_psi))
        lat_bound = max(n_sigma * f.sigma_pos_m, lateral_floor_m)
        phi_bound = max(n_sigma * f.sigma_phi, math.radians(phi_floor_deg))
        report = {
            "n_matches": n, "n_inliers": est.n_inliers, "parallax_px": parallax,
            "d_psi": d_psi, "d_phi": d_phi, "lateral_m": lateral,
            "lateral_bound_m": lat_bound, "phi_bound": phi_bound,
        }  # fmt: skip
        if not (lateral <= lat_bound and abs(d_phi) <= phi_bound):
            why = (
                f"E_ct disagrees with the filter: lateral {1e3 * lateral:.1f} mm (bound "
                f"{1e3 * lat_bound:.1f}), heading {math.degrees(d_phi):+.3f} deg (bound "
                f"{math.degrees(phi_bound):.3f})"
            )
            return TargetRefinement(False, why, **report)
        pts, idx, _ = transfer_at_state(
            rho_bar, new.alpha0, new.phi0, xc[inl], xt[inl], self.config.min_angle_deg
        )
        if len(idx) < min_inliers:
            return TargetRefinement(
                False, f"{len(idx)} well-conditioned virtual points, fewer than {min_inliers}",
                **report,
            )  # fmt: skip
        new_ids = mid[inl][idx]
        order = np.argsort(new_ids)
        self.virtual_ids, self.virtual_points = new_ids[order], pts[order]
        return TargetRefinement(True, "", n_virtual=len(idx), **report)

    def add_target_points(self, ids: NDArray, x_t: NDArray) -> None:
        """Target-view positions ``x_t`` of features ``ids`` found later (ids already known
        are ignored): their current positions can then be read against the target view."""
        self._add_target(np.asarray(ids), np.asarray(x_t, dtype=float))

    def _add_target(self, ids: NDArray, x_t: NDArray) -> None:
        new = ~np.isin(ids, self.target_ids)
        self.target_ids, self.target_points = merge(
            self.target_ids, self.target_points, ids[new], x_t[new]
        )


def merge(
    ids: NDArray, pts: NDArray, new_ids: NDArray, new_pts: NDArray
) -> tuple[NDArray, NDArray]:
    """A sorted id table ``(ids, pts)`` with the rows ``(new_ids, new_pts)`` added, sorted."""
    all_ids = np.concatenate([ids, new_ids])
    order = np.argsort(all_ids, kind="stable")
    return all_ids[order], np.concatenate([pts, new_pts])[order]


def lookup(sorted_ids: NDArray, ids: NDArray) -> tuple[NDArray, NDArray]:
    """``(found, pos)``: which ``ids`` are in ``sorted_ids`` and where (vectorized)."""
    if len(sorted_ids) == 0:
        return np.zeros(len(ids), dtype=bool), np.zeros(len(ids), dtype=np.intp)
    pos = np.clip(np.searchsorted(sorted_ids, ids), 0, len(sorted_ids) - 1)
    return sorted_ids[pos] == ids, pos
