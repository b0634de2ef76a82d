r"""Sampling unit of the robust estimators: minimal samples, the stopping bound, significance.

- :func:`draw_samples`: ``b`` minimal samples of ``m`` distinct indices out of ``n``.
- :func:`samples_needed`: the adaptive bound ``k = log(1 - p) / log(1 - w^m)`` on the number
  of samples (``w^m`` the probability that a sample is all-inlier, ``p`` the confidence).
- :func:`support`: the inlier count the bound uses (optionally corrected for chance).
- :func:`msac_best`: the lowest truncated-quadratic (MSAC) cost of a batch of hypotheses.
- :func:`poisson_upper` and :func:`chance_extra`: how many agreeing points chance explains
  (the consensus significance of :meth:`~epihome.estimation.RobustEstimator.needed_inliers`).

Shared by :class:`~epihome.estimation.RobustEstimator` and the homography and rotation
MSACs of :mod:`.degeneracy` and :mod:`.parallax`.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from scipy import special

from epihome.estimation.base import FloatArray

#: Chance, over all hypotheses tested, that a random consensus is accepted.
SIGNIFICANCE = 0.05
_gammainc = special.gammainc  # P(Poisson(lam) >= k) = gammainc(k, lam) for integer k >= 1
_ndtri = special.ndtri
_LOG_TINY = math.log(1e-300)


def draw_samples(rng: np.random.Generator, n: int, b: int, m: int) -> np.ndarray:
    """Up to ``b`` samples ``(b', m)`` of ``m`` distinct indices in ``[0, n)``.

    For ``n < 4 m`` every sample is a random permutation's first ``m`` (all ``b`` kept);
    otherwise ``m`` independent uniform indices per sample, and the samples with a repeated
    index are dropped (few: ``n >= 4 m``), so that a sample costs ``m`` random numbers.
    """
    if n < 4 * m:
        return np.argsort(rng.random((b, n)), axis=1)[:, :m]
    idx = (rng.random((b, m)) * n).astype(np.intp)
    if m == 2:
        return idx[idx[:, 0] != idx[:, 1]]
    if m == 3:
        a, b_, c = idx.T
        return idx[(a - b_) * (a - c) * (b_ - c) != 0]
    s = np.sort(idx, axis=1)
    return idx[np.all(s[:, 1:] != s[:, :-1], axis=1)]


def samples_needed(w_m: float, confidence: float) -> float:
    """Samples that contain an all-inlier one with probability ``confidence`` when each is
    all-inlier with probability ``w_m``: inf for ``w_m <= 0``, 0 when (nearly) every one is."""
    if w_m <= 0.0:
        return math.inf
    if w_m >= 1.0 - 1e-12:
        return 0.0
    return math.log(1.0 - confidence) / math.log1p(-w_m)


def support(d2: FloatArray, thr2: float, threshold: float, factor: float) -> int:
    """Inliers for the stopping bound: the count within ``factor * threshold``, less the
    outliers expected there by chance (probability ``min(0.5, 8 factor threshold)`` each, as
    in the consensus significance), and never fewer than the count within the threshold
    (``thr2`` its square). ``factor`` 1: the plain count."""
    inl = int(np.count_nonzero(d2 <= thr2))
    k = factor
    if k == 1.0:
        return inl
    n = d2.size
    wide = int(np.count_nonzero(d2 <= k * k * thr2))
    p = min(0.5, 8.0 * k * threshold)
    # wide = inliers + (n - inliers) p  =>  inliers = (wide - n p) / (1 - p)
    return max(inl, min(wide, int((wide - n * p) / (1.0 - p))))


def msac_best(d2: FloatArray, thr2: float) -> tuple[int, float, int]:
    """Row index, MSAC cost ``sum_i min(d_i^2, thr2)`` and inlier count (``d_i^2 <= thr2``)
    of the lowest-cost row of the squared residuals ``(H, N)`` of ``H`` hypotheses."""
    costs = np.minimum(d2, thr2).sum(axis=1)
    k = int(np.argmin(costs))
    return k, float(costs[k]), int(np.count_nonzero(d2[k] <= thr2))


def poisson_upper(lam: float, log_q: float) -> int:
    r"""Smallest ``k >= 2`` with ``log P(X >= k) <= log_q``, ``X ~ Poisson(lam)``.

    Computed in log space, in constant time whatever ``lam`` (the former ``exp(-lam)``
    recurrence underflowed past ``lam ~ 745`` and looped ``k`` up to ``n``):

    1. A guess ``k0`` at or above the answer, from the Cornish-Fisher quantile
       ``c = lam + z sqrt(lam) + (z^2 - 1) / 6 + (z - z^3) / (72 sqrt(lam))``
       (``z = Phi^-1(1 - q)``, skewness ``lam^-1/2``, excess kurtosis ``1 / lam``). For
       ``lam >= 5``: ``ceil(c) + 2``, measured 0-2 above the answer for ``lam`` in [5, 5e5]
       and ``q`` in [1e-14, 0.05]. For ``lam < 5``, where ``c`` is up to 4 below the answer
       (and meaningless below ``lam = 1``): from ``max(2, ceil(lam), ceil(c))`` up to the
       first ``k`` whose geometric tail bound ``pmf(k) / (1 - lam / (k + 1)) >= P(X >= k)`` is
       at most ``q`` (a few steps).
    2. The exact tail there, ``P(X >= k0) = gammainc(k0, lam)`` (regularized lower incomplete
       gamma; where it underflows, ``q < 1e-300``, the geometric bound again). If it is above
       ``q`` (a Cornish-Fisher guess for a tinier ``q``), ``k0`` moves up by
       ``2 + ceil(sqrt(lam))`` and is tried again.
    3. Steps down while ``log P(X >= k - 1) = logaddexp(log P(X >= k), log pmf(k - 1))``
       stays ``<= log_q`` (an addition: no cancellation), with
       ``log pmf(j) = j log lam - lam - lgamma(j + 1)``.
    """
    if lam <= 0.0:
        return 2
    llam = math.log(lam)
    if lam >= 1.0:
        z = -float(_ndtri(math.exp(max(log_q, _LOG_TINY))))
        s = math.sqrt(lam)
        c = math.ceil(lam + z * s + (z * z - 1.0) / 6.0 + (z - z**3) / (72.0 * s))
    if lam < 5.0:
        k = max(2, math.ceil(lam), c if lam >= 1.0 else 2)
        lp = k * llam - lam - math.lgamma(k + 1.0)  # log pmf(k)
        while lp - math.log1p(-lam / (k + 1.0)) > log_q:
            k += 1
            lp += llam - math.log(k)
    else:
        k = c + 2
    while True:
        tail = float(_gammainc(k, lam))
        if tail > 0.0:
            lt = math.log(tail)
        else:  # below 1e-300: the geometric bound (k is then far above lam)
            lt = k * llam - lam - math.lgamma(k + 1.0) - math.log1p(-lam / (k + 1.0))
        if lt <= log_q:
            break
        k += 2 + math.ceil(math.sqrt(lam))
    lp = (k - 1) * llam - lam - math.lgamma(k)  # log pmf(k - 1)
    while k > 2:
        d = lp - lt
        lt1 = lt + math.log1p(math.exp(d)) if d < 0.0 else lp + math.log1p(math.exp(-d))
        if lt1 > log_q:
            break
        lt = lt1
        k -= 1
        lp += math.log(k) - llam  # pmf(k - 1) = pmf(k) k / lam
    return k


@functools.lru_cache(maxsize=4096)
def chance_extra(n_free: int, p: float, hypotheses: int) -> int:
    """Fewest extra agreeing points (``>= 2``) chance explains with probability
    ``<= SIGNIFICANCE / hypotheses`` when each of ``n_free`` points agrees with probability
    ``p`` (cached: the estimator asks for the same ``(n, hypotheses)`` up to 3 times a call,
    and a tracker keeps ``n`` nearly constant)."""
    return poisson_upper(n_free * p, math.log(SIGNIFICANCE) - math.log(hypotheses))
