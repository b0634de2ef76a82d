r"""Dominant-plane check: does a homography explain the matches as well as an essential matrix?

When (nearly) every match lies on one scene plane, ``n^T X1 = d`` in camera 1, the matches
satisfy ``x2 ~ H x1`` with ``H = R + t n^T / d`` (``X2 = R X1 + t``), and the essential matrix is
poorly conditioned: every ``E = [t']_x H`` fits the plane points (``x2^T [t']_x H x1 ~
x2^T [t']_x x2 = 0``), so a robust fit may return a confident but wrong ``(R, t)``.
:func:`check_plane` fits a general homography next to the essential matrix, decides with
Torr's GRIC which one the matches support, and with a dominant plane returns the motions of
the homography decomposition.

Homography model (normalized points ``x = K^-1 (u, v, 1)``).

- Minimal solver (4 matches, batched): direct linear transform. Each sample is Hartley
  normalized in both views (:func:`~epihome.estimation.base.hartley_normalization_batch`,
  ``T1``, ``T2``); each match gives the two rows
  ``[0, 0, 0, -x, -y, -1, v x, v y, v]`` and ``[x, y, 1, 0, 0, 0, -u x, -u y, -u]``
  (``(x, y)`` in view 1, ``(u, v)`` in view 2) of ``A h = 0``, ``h`` the rows of ``Hn``. The
  ``(S, 8, 9)`` systems, padded to ``(S, 9, 9)``, go through one batched SVD; ``h`` is the
  last right singular vector and ``H = T2^-1 Hn T1``. Samples with a rank < 8 system or a
  singular ``Hn`` (collinear or repeated points) are dropped.
- Residual: the first-order geometric (Sampson) distance of the 2-D constraint
  ``r = x2 - pi(H x1) = 0`` in the joint image space, ``d_H^2 = r^T (I + J J^T)^-1 r`` with
  ``J = d pi(H x1) / d x1 = (H[:2, :2] - pi(H x1) H[2, :2]) / (H x1)_z`` (the ``d_R`` of
  :mod:`.parallax` with ``R`` replaced by ``H``; invariant to the scale and sign of ``H``),
  used both for the MSAC scoring and for the final residuals.
- Inliers: ``d_H <= 1.25 tau`` (:data:`~epihome.estimation.parallax.ROTATION_INLIER_FACTOR`,
  the ratio of the 95 % chi^2 quantiles of a 2-D and a 1-D residual).
- Robust fit: MSAC over batches of 64 four-point hypotheses scored against all points in one
  ``(H, N)`` array, adaptive count for 99.9 % confidence (``w^4`` all-inlier samples), at most
  500; then up to 3 least-squares DLT refits on the inliers (Hartley normalized), each kept
  only if it lowers the MSAC cost.
- Returned scale: sign such that ``(H x1)_z > 0`` on most inliers (the points are in front of
  camera 2) and middle singular value 1, so that ``H = R + t n^T / d`` exactly for the true
  plane.

Essential model: ``essential`` if given, else ``make_estimator("5point", threshold=tau,
seed=seed)``; its Sampson distances ``d_E`` (inliers ``d_E <= tau``).

Decision (Torr's GRIC, as in :mod:`.parallax`): ``GRIC = sum_i min(e_i^2 / sigma^2,
lambda3 (r - d)) + lambda1 d n + lambda2 k``, ``r = 4``, ``lambda1 = log 4``,
``lambda2 = log(4 n)``, ``lambda3 = 2``, ``sigma = tau / 2``; the homography has ``d = 2``,
``k = 8`` (residual ``d_H``), the essential matrix ``d = 3``, ``k = 5`` (residual ``d_E``);
the sums run over the matches either model explains. ``dominant_plane`` is
``GRIC_H <= GRIC_E``. Per match the homography saves ``log 4 = 1.39`` and pays its 2-D
residual; a match off the plane costs it the cap ``lambda3 (4 - 2) = 4``. With matching noise
at a third of ``tau`` (the project's rule) a plane match favours the homography by about 0.9
and an off-plane match the essential matrix by about 2.2, so the homography wins down to
about 75 % of the explained matches on one plane (measured on 500 matches, 0.5 px noise: at
70 % it loses by 25-45, at 80 % it wins by 100-120). Torr's criterion says "the essential
matrix adds too little", not "every match is on the plane"; ``plane_fraction`` (homography
inliers / essential inliers) says how much is off the plane. A pure rotation (``t = 0``) is a
homography (``H = R``) and every ``[t']_x R`` fits it: ``dominant_plane`` is True (use
:func:`~epihome.estimation.parallax.check_parallax` to tell the two apart); its decomposition
has a translation at the noise level and an undetermined normal, so ``candidates`` may be
empty or meaningless in translation. When no essential matrix can be fitted (an
:class:`~epihome.errors.EpihomeError`), ``dominant_plane`` is True if the homography explains a
majority (at least half, and 8) of the matches.

Decomposition: ``cv2.decomposeHomographyMat(H, I)`` (Malis and Vargas) gives up to 4
``(R, t / d, n)``. A candidate is kept if at least 90 % of the homography inliers lie in front
of both cameras by their plane-induced depths (visibility, not triangulation, so that it also
holds for a small baseline): ``z1 = d / (n^T x1)`` and ``z2 = z1 ((R + t n^T / d) x1)_z``, both
positive. The kept ``(R, t / |t|)`` are ranked by the MSAC Sampson cost
``sum min(d^2, tau^2)`` of ``E = [t]_x R`` over the essential inliers (the homography inliers
when there is no essential matrix); the plane points fit every candidate, so the ranking rests
on the matches off the plane. A translation ``|t| / d <= 1e-9`` (no baseline) has no direction
and is dropped. The candidates are essential models too: when one explains more matches
(``d_E <= tau``) than the essential fit, it replaces that fit (a five-point RANSAC whose
samples mostly lie on the plane can stop at an ``E = [t']_x H`` that misses the matches off
it) and the decision is taken again with it; ``reason`` says so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from epihome.errors import DegenerateInputError, EpihomeError, InvalidParameterError
from epihome.estimation.base import (
    EssentialEstimate,
    as_correspondences,
    hartley_normalization,
    hartley_normalization_batch,
    sampson_error_sq,
)
from epihome.estimation.decompose import skew
from epihome.estimation.parallax import ROTATION_INLIER_FACTOR, SIGMA_PER_THRESHOLD, _gric
from epihome.estimation.robust import make_estimator
from epihome.estimation.sampling import msac_best, samples_needed

FloatArray = NDArray[np.float64]

#: Homography inlier threshold on ``d_H`` relative to ``tau`` (2-D residual, as parallax.py).
HOMOGRAPHY_INLIER_FACTOR = ROTATION_INLIER_FACTOR
#: Without an essential matrix: fewest homography inliers (count, fraction) for a plane.
MIN_PLANE_CONSENSUS = (8, 0.5)
#: Fraction of the homography inliers a decomposition candidate must put in front of both.
MIN_VISIBLE_FRACTION = 0.9
_CONFIDENCE = 0.999
_BATCH = 64
_MAX_HYPOTHESES = 500
_REFITS = 3
_MIN_Z = 1e-12  # |(H x1)_z| below this (unit-norm H): x1 maps to infinity, no transfer
_RANK_TOL = 1e-8  # s[7] / s[0] of a DLT system, |det Hn| / |Hn|^3: degenerate sample
_MIN_T = 1e-9  # |t| / d below this: no baseline, no translation direction


@dataclass(frozen=True, eq=False)
class PlaneCheck:
    """Result of :func:`check_plane` (compared by identity: it holds arrays).

    Attributes:
        dominant_plane: a homography explains the matches as well as an essential matrix
            (GRIC): the essential matrix is poorly conditioned.
        H: ``(3, 3)`` homography ``x2 ~ H x1`` (normalized coordinates), scaled to middle
            singular value 1 with ``(H x1)_z > 0`` on its inliers (read-only).
        h_inliers: ``(N,)`` bool, ``d_H <= 1.25 tau`` (read-only).
        n_h_inliers: matches the homography explains.
        n_e_inliers: matches the essential matrix explains (``d_E <= tau``; 0 without one).
        gric_h: GRIC of the homography over the matches either model explains.
        gric_e: GRIC of the essential matrix (inf without one).
        plane_fraction: ``n_h_inliers / n_e_inliers`` (inf / nan when ``n_e_inliers`` is 0).
        candidates: ``[(R, t_unit), ...]`` from the homography decomposition, best first
            (empty without a dominant plane).
        reason: one line with the numbers behind the decision.
    """

    dominant_plane: bool
    H: FloatArray
    h_inliers: NDArray[np.bool_]
    n_h_inliers: int
    n_e_inliers: int
    gric_h: float
    gric_e: float
    plane_fraction: float
    candidates: list[tuple[FloatArray, FloatArray]]
    reason: str


def _dlt_rows(p1: FloatArray, p2: FloatArray) -> FloatArray:
    """DLT rows ``(..., 2 m, 9)`` of matches ``(..., m, 3)`` (third coordinate 1)."""
    x, y = p1[..., 0], p1[..., 1]
    u, v = p2[..., 0], p2[..., 1]
    z, o = np.zeros_like(x), np.ones_like(x)
    r1 = np.stack((z, z, z, -x, -y, -o, v * x, v * y, v), axis=-1)
    r2 = np.stack((x, y, o, z, z, z, -u * x, -u * y, -u), axis=-1)
    return np.stack((r1, r2), axis=-2).reshape(*p1.shape[:-2], 2 * p1.shape[-2], 9)


def _denormalize(Hn: FloatArray, T1: FloatArray, T2: FloatArray) -> FloatArray:
    """``T2^-1 Hn T1`` for stacks; ``T^-1`` in closed form (scale and shift)."""
    T2i = np.zeros_like(T2)
    s = T2[..., 0, 0]
    T2i[..., 0, 0] = T2i[..., 1, 1] = 1.0 / s
    T2i[..., 0, 2] = -T2[..., 0, 2] / s
    T2i[..., 1, 2] = -T2[..., 1, 2] / s
    T2i[..., 2, 2] = 1.0
    H = T2i @ Hn @ T1
    return H / np.linalg.norm(H, axis=(-2, -1), keepdims=True)


def homographies_4pt(p1: FloatArray, p2: FloatArray) -> FloatArray:
    """Homographies ``(S, 3, 3)`` (unit Frobenius norm) with ``p2 ~ H p1`` from samples of 4
    matches ``(S, 4, 3)`` (third coordinate 1): Hartley-normalized DLT, one batched SVD.
    Degenerate samples (rank < 8, singular ``H``) give NaN."""
    n1, T1 = hartley_normalization_batch(p1)
    n2, T2 = hartley_normalization_batch(p2)
    A = np.zeros((p1.shape[0], 9, 9))
    A[:, :8] = _dlt_rows(n1, n2)  # zero 9th row: a square SVD keeps the null vector
    _, s, Vt = np.linalg.svd(A)
    Hn = Vt[:, -1].reshape(-1, 3, 3)  # unit norm
    bad = (s[:, 7] <= _RANK_TOL * s[:, 0]) | (np.abs(np.linalg.det(Hn)) <= _RANK_TOL)
    return np.where(bad[:, None, None], np.nan, _denormalize(Hn, T1, T2))


def homography_lsq(p1: FloatArray, p2: FloatArray) -> FloatArray:
    """Least-squares (algebraic, Hartley-normalized) DLT homography of ``m >= 4`` matches."""
    n1, T1 = hartley_normalization(p1)
    n2, T2 = hartley_normalization(p2)
    _, _, Vt = np.linalg.svd(_dlt_rows(n1, n2), full_matrices=False)
    return _denormalize(Vt[-1].reshape(3, 3), T1, T2)


def homography_residuals_sq(Hs: FloatArray, h1t: FloatArray, x2t: FloatArray) -> FloatArray:
    """First-order geometric distances ``d_H^2`` ``(B, N)`` of matches to homographies
    ``(B, 3, 3)`` (unit norm): ``r^T (I + J J^T)^-1 r`` (module docstring). ``h1t`` is
    ``(3, N)`` (third coordinate 1), ``x2t`` ``(2, N)``; inf where ``(H x1)_z ~ 0``."""
    Q = Hs @ h1t  # (B, 3, N)
    z = Q[:, 2]
    ok = np.abs(z) > _MIN_Z
    iz = np.where(ok, 1.0 / np.where(ok, z, 1.0), 0.0)
    p0, p1 = Q[:, 0] * iz, Q[:, 1] * iz
    r0, r1 = x2t[0] - p0, x2t[1] - p1
    h = Hs[:, :, :, None]  # broadcast the entries against N
    j00 = (h[:, 0, 0] - p0 * h[:, 2, 0]) * iz
    j01 = (h[:, 0, 1] - p0 * h[:, 2, 1]) * iz
    j10 = (h[:, 1, 0] - p1 * h[:, 2, 0]) * iz
    j11 = (h[:, 1, 1] - p1 * h[:, 2, 1]) * iz
    a = 1.0 + j00 * j00 + j01 * j01  # I + J J^T, symmetric 2x2: closed-form inverse
    b = j00 * j10 + j01 * j11
    c = 1.0 + j10 * j10 + j11 * j11
    d2 = (c * r0 * r0 - 2.0 * b * r0 * r1 + a * r1 * r1) / (a * c - b * b)
    return np.where(ok, d2, np.inf)


def _fit_homography(
    h1: FloatArray, h2: FloatArray, thr2: float, rng: np.random.Generator
) -> tuple[FloatArray, FloatArray]:
    """MSAC + least-squares refits of the homography; returns ``(H, d_H^2)``."""
    n = h1.shape[0]
    h1t = np.ascontiguousarray(h1.T)
    x2t = np.ascontiguousarray(h2[:, :2].T)
    best_cost, best_H = math.inf, None
    drawn, bound = 0, math.inf
    while drawn < min(bound, _MAX_HYPOTHESES):
        b = min(_BATCH, _MAX_HYPOTHESES - drawn)
        drawn += b
        # 4 distinct indices per sample: the smallest of b x n random keys
        idx = np.argpartition(rng.random((b, n)), 3, axis=1)[:, :4]
        Hs = homographies_4pt(h1[idx], h2[idx])
        Hs = Hs[np.isfinite(Hs[:, 0, 0])]
        if Hs.shape[0] == 0:
            continue
        d2 = homography_residuals_sq(Hs, h1t, x2t)
        k, cost, n_in = msac_best(d2, thr2)
        if cost < best_cost:
            best_cost, best_H = cost, Hs[k]
            bound = samples_needed((n_in / n) ** 4, _CONFIDENCE)  # all-inlier samples of 4
    if best_H is None:
        raise DegenerateInputError(
            f"no 4 of the {n} matches determine a homography ({drawn} samples): points "
            "collinear or repeated; use more, better spread points"
        )
    d2 = homography_residuals_sq(best_H[None], h1t, x2t)[0]
    for _ in range(_REFITS):
        mask = d2 <= thr2
        if np.count_nonzero(mask) < 5:  # 4 matches: the refit is the minimal solution
            break
        Hn = homography_lsq(h1[mask], h2[mask])
        d2n = homography_residuals_sq(Hn[None], h1t, x2t)[0]
        costn = float(np.minimum(d2n, thr2).sum())
        if not costn < best_cost:
            break
        best_H, d2, best_cost = Hn, d2n, costn
    return best_H, d2


def _physical_scale(H: FloatArray, h1: FloatArray, inl: NDArray[np.bool_]) -> FloatArray:
    """``H`` with middle singular value 1 and ``(H x1)_z > 0`` on most inliers."""
    z = (h1[inl] if inl.any() else h1) @ H[2]
    sign = 1.0 if np.count_nonzero(z > 0) >= np.count_nonzero(z < 0) else -1.0
    return sign * H / np.linalg.svd(H, compute_uv=False)[1]


def _motions(
    H: FloatArray,
    h1: FloatArray,
    h2: FloatArray,
    h_in: NDArray[np.bool_],
    rank_set: NDArray[np.bool_],
    tau: float,
) -> list[tuple[FloatArray, FloatArray]]:
    """Decomposition candidates ``(R, t_unit)`` visible on the inliers, best first."""
    _, Rs, ts, ns = cv2.decomposeHomographyMat(H, np.eye(3))
    p1 = h1[h_in]
    scored = []
    for R, t, nrm in zip(Rs, ts, ns, strict=True):
        t, nrm = t.reshape(3), nrm.reshape(3)
        tn = float(np.linalg.norm(t))
        if tn <= _MIN_T:
            continue
        with np.errstate(divide="ignore", invalid="ignore"):
            z1 = 1.0 / (p1 @ nrm)  # plane-induced depths (units of d)
            z2 = z1 * (p1 @ (R + np.outer(t, nrm))[2])
        if np.count_nonzero((z1 > 0) & (z2 > 0)) < MIN_VISIBLE_FRACTION * p1.shape[0]:
            continue
        E = skew(t / tn) @ R
        cost = float(
            np.minimum(sampson_error_sq(E[None], h1[rank_set], h2[rank_set]), tau**2).sum()
        )
        scored.append((cost, R, t / tn))
    scored.sort(key=lambda c: c[0])
    return [(R, t) for _, R, t in scored]


@dataclass(frozen=True, eq=False)
class HomographyFit:
    """A robust homography ``x2 ~ H x1`` (compared by identity: it holds arrays).

    Attributes:
        H: ``(3, 3)``, middle singular value 1 and ``(H x1)_z > 0`` on most inliers, so that
            ``H = R + t n^T / d`` exactly for the true plane (read-only).
        inliers: ``(N,)`` bool, ``d_H <= 1.25 tau`` (read-only).
        d2: ``(N,)`` squared Sampson distances ``d_H^2`` (normalized units).
    """

    H: FloatArray
    inliers: NDArray[np.bool_]
    d2: FloatArray

    @property
    def n_inliers(self) -> int:
        return int(np.count_nonzero(self.inliers))


def _homography(h1: FloatArray, h2: FloatArray, tau: float, seed: int | None) -> HomographyFit:
    thr_h2 = (HOMOGRAPHY_INLIER_FACTOR * tau) ** 2
    with np.errstate(all="ignore"):
        H, d2h = _fit_homography(h1, h2, thr_h2, np.random.default_rng(seed))
    h_in = d2h <= thr_h2
    H = _physical_scale(H, h1, h_in)
    H.setflags(write=False)
    h_in.setflags(write=False)
    return HomographyFit(H, h_in, d2h)


def fit_homography(x1: ArrayLike, x2: ArrayLike, tau: float, seed: int | None = 0) -> HomographyFit:
    """The homography ``x2 ~ H x1`` of :func:`check_plane` alone (MSAC over batched
    four-point DLTs, least-squares refits; module docstring), without the essential model.

    ``x1``, ``x2``: ``(N, 2)`` or ``(N, 3)`` normalized points, ``N >= 4``; ``tau``: the
    threshold in normalized units (the homography's is ``1.25 tau``). Raises as
    :func:`check_plane`.
    """
    t_ = float(tau)
    if not (math.isfinite(t_) and t_ > 0.0):
        raise InvalidParameterError(
            f"tau must be a finite positive number (normalized units, px / focal), got {tau!r}"
        )
    h1, h2 = as_correspondences(x1, x2, 4, "fit_homography")
    return _homography(h1, h2, t_, seed)


def check_plane(
    x1: ArrayLike,
    x2: ArrayLike,
    tau: float,
    *,
    essential: EssentialEstimate | EpihomeError | None = None,
    seed: int | None = 0,
) -> PlaneCheck:
    """Does a homography (a dominant plane) explain the matches as well as an essential matrix?

    Args:
        x1, x2: ``(N, 2)`` or ``(N, 3)`` normalized image points ``K^-1 (u, v, 1)``, row ``i``
            of ``x1`` matching row ``i`` of ``x2``, ``N >= 4``.
        tau: inlier threshold in normalized units (pixels / focal length), the essential
            matrix's Sampson threshold; the homography's is ``1.25 tau``.
        essential: an estimate already fitted to these matches (its ``residuals``, else its
            ``E``, are used), or the :class:`~epihome.errors.EpihomeError` that fit raised:
            skips the internal five-point fit.
        seed: seed of the homography MSAC and of the five-point estimator.

    Returns:
        :class:`PlaneCheck` (rule and constants in the module docstring).

    Raises:
        InvalidParameterError: bad ``tau``, shapes, or an ``essential`` of other matches.
        TooFewPointsError: fewer than 4 matches.
        DegenerateInputError: NaN/inf, all points of one view identical, or no 4 matches
            determine a homography.
    """
    t_ = float(tau)
    if not (math.isfinite(t_) and t_ > 0.0):
        raise InvalidParameterError(
            f"tau must be a finite positive number (normalized units, px / focal), got {tau!r}"
        )
    tau = t_
    h1, h2 = as_correspondences(x1, x2, 4, "check_plane")
    n = h1.shape[0]
    fit = _homography(h1, h2, tau, seed)
    H, d2h, h_in = fit.H, fit.d2, fit.inliers
    n_h = int(np.count_nonzero(h_in))

    if essential is None:
        try:
            essential = make_estimator("5point", threshold=tau, seed=seed)(h1, h2)
        except EpihomeError as exc:
            essential = exc
    failure = essential if isinstance(essential, EpihomeError) else None
    h_text = f"homography explains {n_h} of {n} matches"
    if failure is not None:  # no essential matrix: the homography alone decides
        k, frac = MIN_PLANE_CONSENSUS
        dominant = n_h >= max(k, math.ceil(frac * n))
        sigma2 = (SIGMA_PER_THRESHOLD * tau) ** 2
        g_h = _gric(d2h[h_in], sigma2, 2, 8)
        cands = _motions(H, h1, h2, h_in, h_in, tau) if dominant else []
        verdict = "a dominant plane" if dominant else "no model fits"
        reason = (
            f"{h_text} (GRIC {g_h:.1f}), no essential matrix: {verdict}; {len(cands)} "
            "motion(s) from the homography decomposition; essential fit: "
            + " ".join(str(failure).split())
        )
        pf = math.inf if n_h else math.nan
        return PlaneCheck(dominant, H, h_in, n_h, 0, g_h, math.inf, pf, cands, reason)

    if essential.residuals is not None:
        d2e = np.asarray(essential.residuals, dtype=float) ** 2
    else:
        d2e = sampson_error_sq(np.asarray(essential.E)[None], h1, h2)[0]
    if d2e.shape != (n,):
        raise InvalidParameterError(
            f"essential must be an estimate on these {n} matches, got {d2e.shape[0]} residuals"
        )
    e_in = d2e <= tau * tau
    n_e = int(np.count_nonzero(e_in))
    sigma2 = (SIGMA_PER_THRESHOLD * tau) ** 2

    def decide(e_in: NDArray[np.bool_], d2e: FloatArray) -> tuple[float, float, NDArray[np.bool_]]:
        explained = h_in | e_in
        if not explained.any():
            explained = np.ones(n, dtype=bool)
        return _gric(d2h[explained], sigma2, 2, 8), _gric(d2e[explained], sigma2, 3, 5), explained

    g_h, g_e, explained = decide(e_in, d2e)
    dominant = g_h <= g_e
    cands = _motions(H, h1, h2, h_in, e_in if n_e else h_in, tau) if dominant else []
    swapped = ""
    if cands:
        # a plane fits a family of essential matrices, and a five-point fit with most samples
        # on it may stop at one that misses the matches off the plane: the decomposition's
        # motions are essential models too, the one explaining the most matches is kept
        d2c = sampson_error_sq(np.stack([skew(t) @ R for R, t in cands]), h1, h2)
        counts = np.count_nonzero(d2c <= tau * tau, axis=1)
        best = int(np.argmax(counts))
        if counts[best] > n_e:
            swapped = (
                f"; a motion of the homography decomposition explains {int(counts[best])} "
                f"matches, the essential fit {n_e}: it replaces the essential model"
            )
            d2e = d2c[best]
            e_in = d2e <= tau * tau
            n_e = int(counts[best])
            g_h, g_e, explained = decide(e_in, d2e)
            dominant = g_h <= g_e
            cands = [cands[best]] + cands[:best] + cands[best + 1 :] if dominant else []
    pf = n_h / n_e if n_e else (math.inf if n_h else math.nan)
    if dominant:
        verdict = (
            f"<= {g_e:.1f} (essential): a dominant plane, the essential matrix is poorly "
            f"conditioned; {len(cands)} motion(s) from the homography decomposition"
        )
    else:
        verdict = f"> {g_e:.1f} (essential): 3-D structure, the essential matrix is preferred"
    reason = (
        f"{h_text}, the essential matrix {n_e} (plane fraction {pf:.2f}); GRIC {g_h:.1f} "
        f"(homography) {verdict}; over {int(np.count_nonzero(explained))} matches{swapped}"
    )
    return PlaneCheck(dominant, H, h_in, n_h, n_e, g_h, g_e, pf, cands, reason)


__all__ = [
    "HOMOGRAPHY_INLIER_FACTOR",
    "HomographyFit",
    "MIN_PLANE_CONSENSUS",
    "MIN_VISIBLE_FRACTION",
    "PlaneCheck",
    "check_plane",
    "fit_homography",
    "homographies_4pt",
    "homography_lsq",
    "homography_residuals_sq",
]
