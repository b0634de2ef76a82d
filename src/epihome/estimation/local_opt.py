r"""Local optimization unit of the robust estimator: iterated refits and the manifold polish.

- :func:`iterated_refits`: a few Sampson-weighted least-squares refits of the solver's model
  (:mod:`.strategies`) on the inliers of a threshold shrinking from ``factor * tau`` to
  ``tau``, each kept only if it lowers the MSAC cost (never raises it).
- :func:`polish`: Levenberg-Marquardt of the pose on the solver's manifold (general, upright
  or planar) with a Cauchy loss at the threshold (:func:`~epihome.estimation.refine.
  refine_checked`), and the pose by the cheirality of the final inliers.

Both take and return the model with its squared Sampson distances ``d2``, squared gradient
norms ``den`` and MSAC cost (a :class:`~epihome.estimation.scoring.Scored`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from epihome.errors import EpihomeError
from epihome.estimation.base import FloatArray
from epihome.estimation.decompose import decompose_checked, skew
from epihome.estimation.refine import refine_checked
from epihome.estimation.scoring import CallData, Scored, msac_cost, score_model, score_one
from epihome.estimation.strategies import MANIFOLD

Pose = tuple[FloatArray, FloatArray]  # (R, t) of a refined estimate
# The polish stops when a step moves the pose by less than this many of its own standard
# deviations (see polish); with the LM's linear convergence (each step about a third of the
# last) the rest of the way is then ~0.15 sigma, 1 % of the error in quadrature. Measured
# (general motion, 100 pairs; N = 100, 0.5 px, 20 %: median rot / trans errors and LM
# iterations): 0.1: 0.135 / 0.348 deg; 0.3: 0.132 / 0.355 deg, 1 iteration fewer; 0.5:
# 0.132 / 0.362 deg, 2 fewer.
POLISH_STEP_SIGMA = 0.3


def iterated_refits(
    strategy: Any, d: CallData, model: Scored, threshold: float, iterations: int, factor: float
) -> Scored:
    """Iterated Sampson-weighted refits from ``model``; returns the best.

    The inlier threshold shrinks geometrically from ``factor * threshold`` to ``threshold``
    over the ``iterations``; a refit replaces the current model only if it lowers the MSAC
    cost; the loop stops early when the inlier set no longer changes.
    """
    thr2 = threshold**2
    n_it = iterations
    prev = None
    for it in range(n_it):
        f = factor ** (1.0 - it / max(1, n_it - 1))
        mask = model.d2 <= thr2 * f * f
        if np.count_nonzero(mask) < strategy.lsq_min:
            break
        if prev is not None and np.array_equal(mask, prev):
            break
        prev = mask
        En = strategy.fit(d, mask, 1.0 / np.sqrt(model.den[mask]))
        if En is None:
            break
        refit = score_model(En, d, thr2)
        if refit.cost < model.cost:
            model = refit
    return model


def polish(
    strategy: Any, d: CallData, model: Scored, threshold: float
) -> tuple[Scored, Pose | None]:
    """Levenberg-Marquardt on the solver's manifold (general, upright or planar) over all
    points with a Cauchy loss at the threshold: inliers beyond the threshold still count
    (softly), outliers hardly. The start is :func:`~epihome.estimation.refine.
    refine_checked`'s (any pose of ``E`` on the general manifold; the inliers' cheirality
    on the structured ones); the returned pose is by the cheirality of the final inliers,
    with ``E = [t]_x R``.
    Returns ``(polished model, (R, t))``, or ``(model, None)`` when there are too few
    inliers or the start has no pose. Measured as the five-point LO (general motion,
    benchmarks/estimators.py data, 2000 pairs): N = 100, 0.5 px, 20 % outliers: median
    errors 0.109 / 0.328 deg (PoseLib 0.114 / 0.333; the 95 % interval of the median
    difference excludes 0 for the rotation, contains it for the translation); N = 30,
    1 px, 40 %: 21.0 % failures (PoseLib 23.5 %). A second pass on the inliers only, or
    an MSAC-loss pass after it, changed the medians by under 1 %; a Cauchy scale of 0.5,
    0.7 or 0.85 times the threshold by under 3 % (1.5, 2, 3 times: up to 70 % worse)."""
    thr2 = threshold**2
    inl = model.d2 <= thr2
    if np.count_nonzero(inl) < max(strategy.lsq_min, 8):
        return model, None
    # Stopping: a Gauss-Newton step of Mahalanobis length m (in the pose's own covariance
    # sigma_r^2 H^-1) lowers the cost by ~m^2 sigma_r^2 / 2, sigma_r^2 the inliers' mean
    # squared residual; the LM stops once an accepted step lowered it by less than that
    # for m = POLISH_STEP_SIGMA
    sigma2 = float(np.mean(model.d2[inl]))
    try:
        res = refine_checked(
            model.E, d.h1, d.h2, MANIFOLD[strategy.name], threshold, cheirality=inl,
            max_iter=20, atol=0.5 * POLISH_STEP_SIGMA**2 * sigma2,
        )  # fmt: skip
        d2n, denn = score_one(res.E, d)
        # the pose by the cheirality of the final inliers (the start's inliers may differ)
        fin = d2n <= thr2
        R, t, _ = decompose_checked(res.E, d.h1[fin], d.h2[fin])
    except EpihomeError:
        return model, None
    Ep = res.E if float(np.sum(res.E * (skew(t) @ R))) > 0.0 else -res.E  # = [t]_x R
    return Scored(Ep, d2n, denn, msac_cost(d2n, thr2)), (R, t)
