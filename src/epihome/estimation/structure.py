r"""Structure check of the robust estimator: does the structured model fit the data?

A structured (upright or planar) estimate is checked against a general essential model
(calibration errors, docs/method.md section 11) by :func:`check_structure`; see its steps.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from epihome.errors import NoConsensusError
from epihome.estimation.base import FloatArray
from epihome.estimation.linear import project_to_essential
from epihome.estimation.scoring import CallData, Scored, msac_cost, score_model, score_one
from epihome.estimation.strategies import EightPointStrategy, _dsyev

#: Samples the structure check's general 8-point LO-MSAC draws at most. It finds a general
#: model explaining at least 58.5 % of the points with 99.9 % confidence (0.585^8 = 0.0137 per
#: sample); one explaining fewer may be missed, and the structured estimate is then kept,
#: flagged (``structure_ok`` False) as in every case that reaches this search. The estimator's
#: 2000 cost ~40 ms a frame whenever no essential model fits (a wrong focal length).
STRUCTURE_CHECK_ITERATIONS = 500

#: ``refit(strategy, d, model) -> model``: the estimator's LO.
Refit = Callable[[Any, CallData, Scored], Scored]
#: ``search(target) -> (E, d2, cost)``: the general LO-MSAC whose stopping bound uses at least
#: ``target`` inliers (raises NoConsensusError when it finds nothing).
Search = Callable[[int], tuple[FloatArray, FloatArray, float]]


def check_structure(
    strategy: Any,
    d: CallData,
    E: FloatArray,
    d2: FloatArray,
    den: FloatArray,
    *,
    threshold: float,
    structure_margin: float,
    need: int,
    refit: Refit,
    search: Search,
) -> tuple[FloatArray, FloatArray, float, str, list[str]] | None:
    """General model against the structured one (calibration errors,
    docs/method.md section 11).

    0. F-test on the last LO fit: if the general 9-parameter linear least squares on the
       same weighted inliers lowers the residual of the 6-parameter structured one by no
       more than chance (ratio <= 1 + 21 / (n - 8)), the structure holds (the usual case,
       one 9x9 eigenvalue problem).
    1. Otherwise an unconstrained weighted linear fit of a general ``3 x 3`` matrix on
       the structured inliers is scored on all points. If even it does not explain clearly
       more points (``> (1 + structure_margin)`` times and ``>= 5`` more), the structure
       holds: None is returned.
    2. Otherwise the data do not follow the structure: a general essential model is
       estimated (an 8-point LO-MSAC and an LO from the projected linear fit, the
       better of the two). The LO-MSAC draws enough samples to find, with the estimator's
       confidence, a model that would win (its stopping bound uses at least the inlier
       count that wins), and at most :data:`STRUCTURE_CHECK_ITERATIONS`. If the general
       model explains clearly more points it replaces the structured estimate; if not
       (e.g. a wrong focal length breaks every essential model alike) the structured
       estimate is kept. Either way ``structure_ok`` becomes False with a
       warning.

    ``need``: the inliers a consensus needs (the estimator's ``needed_inliers``); ``refit``:
    the estimator's LO; ``search``: its general LO-MSAC (see :data:`Search`).

    Returns ``(E, d2, cost, method, warnings)`` or None.
    """
    thr2 = threshold**2
    mask = d2 <= thr2
    n = d2.shape[0]
    n_s = int(np.count_nonzero(mask))
    margin = 1.0 + structure_margin
    g = EightPointStrategy()
    cands = []
    if n_s >= max(12, need):
        if d.N9 is not None and d.n_fit > 18 and d.lsq_struct >= 0.0:
            # F-test: 3 more parameters lower the weighted residual by chi2_3-like amounts
            # under the structure (ratio <= 1 + 3 F_crit / dof, F_crit ~ 7 at 1e-4)
            lsq_general = float(_dsyev(d.N9, compute_v=0)[0][0])
            if d.lsq_struct <= max(lsq_general, 0.0) * (1.0 + 21.0 / (d.n_fit - 8)):
                return None
        if d.N9 is None:
            A = d.a9[mask] * (1.0 / np.sqrt(den[mask]))[:, None]
            d.N9 = A.T @ A
        F = g.quick_fit(d.N9, E)
        if F is None:
            return None
        d2f, _ = score_one(F, d)
        n_f = int(np.count_nonzero(d2f <= thr2))
        if not (n_f > margin * n_s and n_f >= n_s + 5):
            return None
        # the structure is violated: best general essential model
        cands.append(refit(g, d, score_model(project_to_essential(F), d, thr2)))
        detail = f"a general 3x3 model explains {n_f} points against {n_s}"
    else:
        detail = f"only {n_s} of {n} points fit it"

    try:
        # only a model that would win matters: the bound uses at least its inlier count
        win = max(math.floor(margin * n_s) + 1, n_s + 5)
        Er, d2r, costr = search(min(win, n))
        cands.append((Er, d2r, None, costr))
    except NoConsensusError:
        pass
    if not cands:
        return None
    Eg, d2g, _, costg = min(cands, key=lambda c: c[3])
    n_g = int(np.count_nonzero(d2g <= thr2))
    name = strategy.name
    if n_g > margin * n_s and n_g >= n_s + 5:
        msg = (
            f"{name} structure does not fit the data (calibration error or general "
            f"motion?): {detail}; the general essential model has {n_g} inliers and "
            "was returned"
        )
        return Eg, d2g, costg, f"{name}->8point", [msg]
    if n_s < max(12, need):
        return None  # neither model has a consensus: NoConsensusError follows
    msg = (
        f"{name} structure does not fit the data (calibration error?): {detail}, but "
        f"the general essential model only {n_g}; kept the {name} estimate"
    )
    return E, d2, msac_cost(d2, thr2), name, [msg]
