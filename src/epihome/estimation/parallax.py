r"""Parallax / pure-rotation check: do two views show a measurable translation?

An essential matrix ``E = [t]_x R`` needs a baseline: with ``t = 0`` (the same view, or a camera
turning about its centre) every ``[t]_x R`` with the right ``R`` fits the matches, and a robust
estimator returns a confident but arbitrary ``t`` (or, for the same image twice, reports the
8-point system rank deficient). :func:`check_parallax` fits the model of no translation,
``x2 ~ R x1`` (a rotation homography in normalized coordinates, 3 parameters), next to a
general essential matrix and says which one the matches support.

Rotation model. Bearings ``b = x / |x|`` with ``x = (u, v, 1) = K^-1 (u_px, v_px, 1)``.

- Minimal solver (2 matches): with ``s = a1 + a2``, ``d = a1 - a2`` in view 1 and ``S``, ``D``
  the same in view 2 (orthogonal because the bearings are unit vectors), the rotation that
  maximizes ``sum_i c_i . R a_i`` (Kabsch) maps the frame ``(s, d, s x d) / norms`` onto
  ``(S, D, S x D) / norms``: ``R = F G^T``. Closed form, no SVD, vectorized over all
  hypotheses.
- Residual: the transfer error ``r = x2 - pi(R x1)`` (``pi`` the perspective division), turned
  into the first-order geometric distance in the joint image space of both views,
  ``d_R^2 = r^T (I + J J^T)^-1 r`` with ``J = d pi(R x1) / d x1`` (the Sampson distance of the
  2-D constraint; ``|r|^2 / 2`` where the map is an isometry). The RANSAC scoring uses that
  isometric value ``|r|^2 / 2``, the final residuals the exact first-order one.
- Inliers: ``d_R <= 1.25 tau``, ``1.25 = sqrt(5.99 / 3.84)`` the ratio of the 95 % chi^2
  quantiles of a 2-D and a 1-D residual (``tau`` applies to the essential matrix's 1-D
  Sampson distance).
- Robust fit: MSAC over batches of 64 two-point hypotheses scored against all points in one
  ``(H, N)`` array (with ``N >= 288`` a batch is first ranked on a random subset of 48 points
  and only its best 8 scored on all; adaptive count for 99.9 % confidence, at most 256), then
  up to 3 least-squares refits (Kabsch by SVD of ``sum b2 b1^T`` over the inliers), each kept
  only if it lowers the MSAC cost.

Essential model: ``make_estimator("5point", threshold=tau, seed=seed)`` (its Sampson residuals
``d_E``). It fails (rank deficiency) when every match is identical in both views, or for a
noise-free pure rotation.

Decision (Torr's GRIC, geometric robust information criterion): for a model of dimension
``d`` (a manifold of dimension ``d`` in the ``r = 4``-dimensional joint image space) with ``k``
parameters, over ``n`` matches,

    GRIC = sum_i min(e_i^2 / sigma^2, lambda3 (r - d)) + lambda1 d n + lambda2 k

with ``lambda1 = log r = log 4``, ``lambda2 = log(r n)``, ``lambda3 = 2`` (Torr's constants).
The rotation has ``d = 2, k = 3`` (residual ``d_R``), the essential matrix ``d = 3, k = 5``
(residual ``d_E``). ``sigma = tau / 2``: the threshold is meant to be 2-3 times the matching
noise, and erring towards a larger ``sigma`` favours "no baseline" only when the parallax is
at the noise level (where the translation direction is meaningless anyway). The sums run over
the matches that either model explains (an inlier of either): wrong matches say nothing about
the baseline, and counting them (at the larger cap of the 2-D rotation residual) would bias
the choice towards an essential matrix with many outliers. ``no_baseline`` is
``GRIC_rotation <= GRIC_essential``: per match the rotation saves ``log 4 = 1.39`` of
complexity and pays its larger residual, so it wins when the derotated parallax is below about
the noise. When no essential matrix can be fitted at all (rank deficient: every match
identical, or a noise-free pure rotation, where every ``[t]_x R`` fits; no consensus; fewer
than 8 matches), ``no_baseline`` is True if the rotation explains a majority (at least half,
and 8) of the matches. A match the rotation explains lies on the epipolar line of every
``E = [t]_x R`` (``x2^T [t]_x R x1 ~ x2^T [t]_x x2 = 0``), but a minority rotation fit with no
essential consensus at all is more likely a degenerate geometry (e.g. every bearing in a
narrow cone, from a principal point far outside the image) than a rotation the 8-point
RANSAC missed.

``parallax`` is the median, over the matches either model explains (all matches if none), of
the derotated angle ``atan2(|R b1 x b2|, R b1 . b2)`` (rad): the bearing change a rotation
cannot explain, i.e. the translation's visible effect.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from epihome.errors import DegenerateInputError, EpihomeError, InvalidParameterError
from epihome.estimation.base import EssentialEstimate, as_correspondences
from epihome.estimation.decompose import rotation_angle_deg
from epihome.estimation.robust import make_estimator
from epihome.estimation.sampling import msac_best, samples_needed

FloatArray = NDArray[np.float64]

#: Rotation inlier threshold on ``d_R`` relative to ``tau``: ``sqrt(chi2_2 / chi2_1)`` at 95 %.
ROTATION_INLIER_FACTOR = math.sqrt(5.991 / 3.841)
#: Noise ``sigma`` assumed by GRIC, as a fraction of the threshold ``tau``.
SIGMA_PER_THRESHOLD = 0.5
#: Torr's GRIC constant: residual cap ``lambda3 (r - d)``.
GRIC_LAMBDA3 = 2.0
_R = 4  # dimension of the joint image space of a match
_CONFIDENCE = 0.999
_BATCH = 64
_MAX_HYPOTHESES = 256
_REFITS = 3
_PREEMPT_POINTS = 48  # preemptive scoring subset (used when N >= 6 x this)
_PREEMPT_KEEP = 8  # hypotheses of a batch scored on all points
_MIN_DEPTH = 1e-6  # (R x1)_z below this: the point turns behind camera 2, no transfer
#: Without an essential matrix: fewest rotation inliers (count, fraction) for no baseline.
MIN_ROTATION_CONSENSUS = (8, 0.5)


@dataclass(frozen=True, eq=False)
class ParallaxCheck:
    """Result of :func:`check_parallax` (compared by identity: it holds an array).

    Attributes:
        R: ``(3, 3)`` rotation with ``x2 ~ R x1`` that best explains the matches (read-only).
        rotation_deg: its angle (deg).
        n_points: matches checked.
        n_rotation_inliers: matches the rotation explains (``d_R <= 1.25 tau``).
        parallax: median derotated angle between ``R x1`` and ``x2`` (rad) over the matches
            that the rotation or the essential matrix explains (all matches if none).
        no_baseline: a pure rotation (or identical views) explains the matches as well as an
            essential matrix (GRIC): no measurable translation.
        reason: one line saying why, with the numbers.
    """

    R: FloatArray
    rotation_deg: float
    n_points: int
    n_rotation_inliers: int
    parallax: float
    no_baseline: bool
    reason: str


def _unit(v: FloatArray) -> tuple[FloatArray, FloatArray]:
    n = np.sqrt(np.einsum("...i,...i->...", v, v))
    return v / np.maximum(n, 1e-300)[..., None], n


def rotations_2pt(a1: FloatArray, a2: FloatArray, c1: FloatArray, c2: FloatArray) -> FloatArray:
    """Rotations ``(H, 3, 3)`` taking unit bearings ``a1, a2`` (view 1) to ``c1, c2`` (view 2),
    each ``(H, 3)``: the Kabsch solution of two pairs, ``R = [S, D, S x D] [s, d, s x d]^T``
    with ``s = a1 + a2``, ``d = a1 - a2`` normalized (see the module docstring). Pairs with
    coincident bearings give NaN."""
    s, ns = _unit(a1 + a2)
    d, nd = _unit(a1 - a2)
    S, nS = _unit(c1 + c2)
    D, nD = _unit(c1 - c2)
    G = np.stack((s, d, np.cross(s, d)), axis=-1)  # columns
    F = np.stack((S, D, np.cross(S, D)), axis=-1)
    R = F @ np.swapaxes(G, -1, -2)
    bad = (np.minimum(np.minimum(ns, nd), np.minimum(nS, nD)) < 1e-12)[:, None, None]
    return np.where(bad, np.nan, R)


def kabsch(b1: FloatArray, b2: FloatArray) -> FloatArray:
    """Least-squares rotation ``R`` minimizing ``sum |b2 - R b1|^2`` (``(N, 3)`` unit
    bearings, ``N >= 2``): ``U diag(1, 1, det(U V^T)) V^T`` from the SVD of ``sum b2 b1^T``."""
    U, _, Vt = np.linalg.svd(b2.T @ b1)
    if np.linalg.det(U @ Vt) < 0.0:
        U = U.copy()
        U[:, 2] = -U[:, 2]
    return U @ Vt


def _transfer_sq(Rs: FloatArray, h1t: FloatArray, x2t: FloatArray) -> FloatArray:
    """``|x2 - pi(R x1)|^2`` ``(H, N)`` for rotations ``(H, 3, 3)``; inf where ``R x1`` is
    not in front of camera 2. ``h1t`` is ``(3, N)``, ``x2t`` ``(2, N)``. One ``(3 H, 3) @
    (3, N)`` product."""
    H = Rs.shape[0]
    Q = (Rs.reshape(3 * H, 3) @ h1t).reshape(H, 3, -1)
    z = Q[:, 2]
    iz = 1.0 / z
    du = Q[:, 0] * iz
    du -= x2t[0]
    dv = Q[:, 1] * iz
    dv -= x2t[1]
    du *= du
    dv *= dv
    du += dv
    du[z <= _MIN_DEPTH] = np.inf
    return du


def rotation_residuals_sq(R: FloatArray, h1: FloatArray, h2: FloatArray) -> FloatArray:
    """First-order geometric distances ``d_R^2`` ``(N,)`` of matches (homogeneous ``(N, 3)``,
    third coordinate 1) to the rotation model ``x2 ~ R x1``: ``r^T (I + J J^T)^-1 r``,
    ``r = x2 - pi(R x1)``, ``J = (R[:2, :2] - pi(R x1) R[2, :2]) / (R x1)_z``; inf where
    ``R x1`` is behind camera 2."""
    q = h1 @ R.T
    z = q[:, 2]
    ok = z > _MIN_DEPTH
    iz = np.where(ok, 1.0 / np.where(ok, z, 1.0), 0.0)
    p = q[:, :2] * iz[:, None]
    r = h2[:, :2] - p
    J = (R[None, :2, :2] - p[:, :, None] * R[None, 2:3, :2]) * iz[:, None, None]  # (N, 2, 2)
    A = np.eye(2) + J @ np.swapaxes(J, 1, 2)  # symmetric 2x2: closed-form inverse
    a, b, c = A[:, 0, 0], A[:, 0, 1], A[:, 1, 1]
    det = a * c - b * b
    r0, r1 = r[:, 0], r[:, 1]
    d2 = (c * r0 * r0 - 2.0 * b * r0 * r1 + a * r1 * r1) / np.where(ok, det, 1.0)
    return np.where(ok, d2, np.inf)


def _fit_rotation(
    h1: FloatArray, h2: FloatArray, thr2: float, rng: np.random.Generator
) -> tuple[FloatArray, FloatArray]:
    """MSAC + refits of the rotation model; returns ``(R, d_R^2)``."""
    n = h1.shape[0]
    b1, _ = _unit(h1)
    b2, _ = _unit(h2)
    h1t = np.ascontiguousarray(h1.T)
    x2t = np.ascontiguousarray(h2[:, :2].T)
    best_cost, best_R = math.inf, np.eye(3)
    drawn, bound = 0, math.inf
    sub = None
    if n >= 6 * _PREEMPT_POINTS:
        pick = rng.choice(n, _PREEMPT_POINTS, replace=False)
        sub = (h1t[:, pick].copy(), x2t[:, pick].copy())
    while drawn < min(bound, _MAX_HYPOTHESES):
        i = rng.integers(0, n, _BATCH)
        j = (i + rng.integers(1, n, _BATCH)) % n  # j != i
        drawn += _BATCH
        Rs = rotations_2pt(b1[i], b1[j], b2[i], b2[j])
        Rs = Rs[np.isfinite(Rs[:, 0, 0])]
        if Rs.shape[0] == 0:
            continue
        if sub is not None and Rs.shape[0] > _PREEMPT_KEEP:
            # preemptive scoring: rank on a random subset, score only the best few on all
            c_sub = np.minimum(0.5 * _transfer_sq(Rs, *sub), thr2).sum(axis=1)
            Rs = Rs[np.argpartition(c_sub, _PREEMPT_KEEP)[:_PREEMPT_KEEP]]
        d2 = 0.5 * _transfer_sq(Rs, h1t, x2t)  # isometric approximation of d_R^2
        k, cost, n_in = msac_best(d2, thr2)
        if cost < best_cost:
            best_cost, best_R = cost, Rs[k]
            bound = samples_needed((n_in / n) ** 2, _CONFIDENCE)  # all-inlier pairs
    d2 = rotation_residuals_sq(best_R, h1, h2)
    cost = float(np.minimum(d2, thr2).sum())
    for _ in range(_REFITS):
        mask = d2 <= thr2
        if np.count_nonzero(mask) < 2:
            break
        Rn = kabsch(b1[mask], b2[mask])
        d2n = rotation_residuals_sq(Rn, h1, h2)
        costn = float(np.minimum(d2n, thr2).sum())
        if not costn < cost:
            break
        best_R, d2, cost = Rn, d2n, costn
    return best_R, d2


def _gric(res2: FloatArray, sigma2: float, d: int, k: int) -> float:
    n = res2.shape[0]
    rho = np.minimum(res2 / sigma2, GRIC_LAMBDA3 * (_R - d)).sum()
    return float(rho + math.log(_R) * d * n + math.log(_R * max(n, 1)) * k)


def check_parallax(
    x1: ArrayLike,
    x2: ArrayLike,
    threshold: float,
    *,
    seed: int | None = 0,
    essential: EssentialEstimate | EpihomeError | None = None,
) -> ParallaxCheck:
    """Does a pure rotation explain the matches as well as an essential matrix?

    Args:
        x1, x2: ``(N, 2)`` or ``(N, 3)`` normalized image points ``K^-1 (u, v, 1)``, row ``i``
            of ``x1`` matching row ``i`` of ``x2``, ``N >= 2``.
        threshold: inlier threshold ``tau`` in normalized units (pixels / focal length), the
            essential matrix's Sampson threshold; the rotation's is ``1.25 tau``.
        seed: seed of the rotation RANSAC and of the 8-point estimator.
        essential: an estimate already fitted to these matches with this threshold (its
            ``residuals`` are used), or the :class:`~epihome.errors.EpihomeError` that fit
            raised: skips the internal 8-point fit.

    Returns:
        :class:`ParallaxCheck` (rule and constants in the module docstring).

    Raises:
        InvalidParameterError: bad threshold or shapes.
        TooFewPointsError: fewer than 2 matches.
        DegenerateInputError: NaN/inf, or all points of one view identical.
    """
    tau = float(threshold)
    if not (math.isfinite(tau) and tau > 0.0):
        raise InvalidParameterError(
            f"threshold must be a finite positive number (normalized units, px / focal), got "
            f"{threshold!r}"
        )
    h1, h2 = as_correspondences(x1, x2, 2, "check_parallax")
    n = h1.shape[0]
    rng = np.random.default_rng(seed)
    thr_r2 = (ROTATION_INLIER_FACTOR * tau) ** 2
    with np.errstate(all="ignore"):
        R, d2r = _fit_rotation(h1, h2, thr_r2, rng)
    R.setflags(write=False)
    rot_in = d2r <= thr_r2
    n_rot = int(np.count_nonzero(rot_in))
    rotation_deg = rotation_angle_deg(R)

    failure: str | EpihomeError | None = None
    if essential is None:
        try:
            essential = make_estimator("5point", threshold=tau, seed=seed)(h1, h2)
        except EpihomeError as exc:
            essential = exc
    if isinstance(essential, EpihomeError):
        failure, essential = essential, None
        if isinstance(failure, DegenerateInputError) and "rank deficient" in str(failure):
            # without its advice ("better spread points"): here the rotation says why
            failure = "the 8-point system is rank deficient (E is not unique)"
    if essential is not None and (essential.residuals is None or len(essential.residuals) != n):
        raise InvalidParameterError(
            f"essential must be an estimate on these {n} matches with residuals, got "
            f"{None if essential.residuals is None else len(essential.residuals)} residuals"
        )

    rb1, _ = _unit(h1 @ R.T)
    b2, _ = _unit(h2)
    angle = np.arctan2(np.linalg.norm(np.cross(rb1, b2), axis=1), np.einsum("ij,ij->i", rb1, b2))
    rot_text = f"rotation {rotation_deg:.3f} deg fits {n_rot} of {n} matches"

    if essential is None:  # no essential matrix: the rotation alone decides
        explained = rot_in
        parallax = float(np.median(angle[explained] if explained.any() else angle))
        k, frac = MIN_ROTATION_CONSENSUS
        no_baseline = n_rot >= max(k, math.ceil(frac * n))
        verdict = "no measurable translation" if no_baseline else "no model fits"
        reason = (
            f"{verdict}: {rot_text}, median parallax {parallax:.3g} rad = "
            f"{parallax / tau:.3g} x threshold; no essential matrix: "
            + " ".join(str(failure).split())
        )
        return ParallaxCheck(R, rotation_deg, n, n_rot, parallax, no_baseline, reason)

    d2e = np.asarray(essential.residuals, dtype=float) ** 2
    ess_in = d2e <= tau * tau
    explained = rot_in | ess_in
    if not explained.any():
        explained = np.ones(n, dtype=bool)
    parallax = float(np.median(angle[explained]))
    sigma2 = (SIGMA_PER_THRESHOLD * tau) ** 2
    g_rot = _gric(d2r[explained], sigma2, 2, 3)
    g_ess = _gric(d2e[explained], sigma2, 3, 5)
    no_baseline = g_rot <= g_ess
    n_ess = int(np.count_nonzero(ess_in))
    if no_baseline:
        head = "a pure rotation explains the matches as well as an essential matrix"
        cmp = "<="
    else:
        head = "an essential matrix explains the matches better than a pure rotation"
        cmp = ">"
    reason = (
        f"{head}: GRIC {g_rot:.1f} (rotation) {cmp} {g_ess:.1f} (essential) over "
        f"{int(np.count_nonzero(explained))} matches; {rot_text}, the essential matrix "
        f"{n_ess}; median parallax {parallax:.3g} rad = {parallax / tau:.3g} x threshold"
    )
    return ParallaxCheck(R, rotation_deg, n, n_rot, parallax, no_baseline, reason)


__all__ = [
    "GRIC_LAMBDA3",
    "MIN_ROTATION_CONSENSUS",
    "ROTATION_INLIER_FACTOR",
    "SIGMA_PER_THRESHOLD",
    "ParallaxCheck",
    "check_parallax",
    "kabsch",
    "rotation_residuals_sq",
    "rotations_2pt",
]
