r"""Robust essential-matrix estimation: vectorized LO-MSAC, and the estimator factory.

:class:`RobustEstimator` (alias :class:`Ransac`) runs rounds; each round

1. draws a batch of minimal samples with a seeded ``np.random.Generator`` (``batch_size`` in
   the first round, twice that later);
2. solves all of them in one vectorized call (upright 3-point, planar 2-point, five-point
   or the normalized 8-point), giving a stack of ``H`` hypotheses;
3. scores all hypotheses against all ``N`` points in one ``(H, N)`` array operation with the
   squared Sampson distance ``d^2`` and the truncated-quadratic (MSAC) cost
   ``C(E) = sum_i min(d_i^2, tau^2)`` (for ``N >= 144`` all hypotheses are first ranked on a
   random subset of 24 points and only the best 12 scored on all points); the best is kept;
4. if the samples drawn do not yet reach the bound of step 5, runs local optimization (LO) on
   the new best right away (a tighter bound may end the sampling), otherwise once at the end:
   a few iterations of the structured (or general) weighted least-squares refit on the
   inliers, with Sampson weights ``w_i = 1 / |grad_i|`` (so the algebraic fit approximates the
   Sampson error) and a threshold shrinking from ``lo_threshold_factor * tau`` to ``tau``; a
   refit is kept only if it lowers the MSAC cost. For the five-point solver with
   ``final_refinement`` (the default) the LO is that refinement itself, Levenberg-Marquardt
   on the essential manifold with a Cauchy loss (:func:`.local_opt.polish`), as in
   PoseLib: as accurate as the refits followed by it, at half the time;
5. updates the adaptive bound on the number of samples ``k = log(1 - p) / log(1 - w^m)``
   (``w`` the inlier ratio of the best model after its LO, ``m`` the sample size) and stops
   as soon as the samples drawn reach it; the first round is always drawn whole, so
   ``batch_size`` is the fewest samples (``min_iterations`` may ask more). ``w`` comes from
   the support within ``support_factor * tau`` less the outliers expected there by chance:
   an all-inlier sample needs true matches, not matches within ``tau``, and a threshold near
   the noise leaves many of those outside it (0.5 px noise per coordinate in both images
   gives Sampson residuals of ~0.7 px, of which a 1 px threshold keeps 84 %, 2 px 99.5 %).

``tau`` (``threshold``) is in normalized image units, i.e. a pixel threshold divided by the
focal length in pixels (``threshold_px`` / ``focal_px`` do the conversion). A correspondence
is an inlier when its Sampson distance is at most ``tau``.

Calibration errors (docs/method.md section 11): with a wrong ``K`` the true ``E`` is no longer of
the structured (upright/planar) form. The exact structured projection cannot zero
``(E11, E13)`` unless the data say so (see :mod:`epihome.estimation.upright`), and with
``structure_check=True`` (default) the structured result is checked against a general model
(see :func:`.structure.check_structure`): first an F-test between the 6- and the
9-parameter weighted linear fits of the LO inliers (costs one 9x9 eigenvalue problem), then,
only if that fails, the inlier counts of a general linear fit and of a general 8-point
LO-MSAC. If the general essential model explains clearly more points (``structure_margin``)
it is returned and ``method`` becomes ``"<solver>->8point"``; if not (a wrong focal length
distorts every essential model alike) the structured estimate is kept. In both cases
``structure_ok`` is False and ``warnings`` says why.

The estimator composes its units: :mod:`.sampling` (minimal samples, the stopping bound, the
consensus significance), :mod:`.strategies` (each solver's hypotheses and refits),
:mod:`.scoring` (Sampson distances of one or many hypotheses), :mod:`.local_opt` (LO) and
:mod:`.structure` (the structure check). :class:`~.baselines.OpenCVEstimator` and
:class:`~.baselines.LinearEstimator`, which :func:`make_estimator` also makes, are importable
from here too.

An estimator instance keeps its random generator and scoring buffers between calls: it is
not thread-safe (use one per thread).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from epihome.errors import InvalidParameterError, NoConsensusError
from epihome.estimation.base import EssentialEstimate, FloatArray, as_correspondences
from epihome.estimation.baselines import LinearEstimator, OpenCVEstimator
from epihome.estimation.local_opt import Pose, iterated_refits, polish
from epihome.estimation.plausibility import near_planar
from epihome.estimation.sampling import (
    SIGNIFICANCE,
    chance_extra,
    draw_samples,
    poisson_upper,
    samples_needed,
    support,
)
from epihome.estimation.scoring import (
    DEFAULT_FOCAL_PX,
    DEFAULT_THRESHOLD,
    CallData,
    Scored,
    Workspace,
    prepare_data,
    resolve_threshold,
    score_batch,
    score_model,
)
from epihome.estimation.strategies import (
    GENERAL,
    SOLVERS,
    STRATEGIES,
    degenerate_error,
    rank_deficient,
)
from epihome.estimation.structure import STRUCTURE_CHECK_ITERATIONS, check_structure

__all__ = [
    "DEFAULT_FOCAL_PX",
    "DEFAULT_THRESHOLD",
    "SIGNIFICANCE",
    "SOLVERS",
    "STRUCTURE_CHECK_ITERATIONS",
    "LinearEstimator",
    "OpenCVEstimator",
    "Ransac",
    "RobustEstimator",
    "make_estimator",
    "poisson_upper",
    "resolve_threshold",
]

_PREEMPT_POINTS = 24  # preemptive scoring subset (used when N >= 6 x this)
_PREEMPT_KEEP = 12  # hypotheses kept for the full scoring


class RobustEstimator:
    """Vectorized LO-MSAC over minimal samples of a chosen solver (see module docstring).

    Args:
        solver: ``"upright"`` (3-point, rotation about y), ``"planar"`` (2-point, planar
            motion), ``"5point"`` (general, Nister/Stewenius five-point, :mod:`.fivepoint`)
            or ``"8point"`` (general, normalized 8-point).
        threshold: inlier threshold on the Sampson distance, normalized units (pixels /
            focal length in pixels). Default: 1 px of the reference 640 px camera.
        threshold_px, focal_px: alternatively the threshold in pixels and the focal length.
        confidence: probability ``p`` of drawing at least one all-inlier sample.
        max_iterations: cap on the minimal samples drawn.
        min_iterations: minimal samples always drawn.
        batch_size: samples in the first round (default 32 for the structured solvers, 16 for
            8-point, 20 for five-point); later rounds draw twice as many.
        local_optimization: run LO (on a new best while sampling goes on, else once at the
            end; see the module docstring).
        lo_iterations: maximal LO refits per LO run.
        lo_threshold_factor: LO starts at this multiple of the threshold, shrinking to 1.
        min_inliers: fewest inliers accepted. Default (None): significance-based, ``m + k``
            with ``k >= 2`` the fewest extra agreeing points that chance explains with
            probability below 5 % over all hypotheses tested (see :meth:`needed_inliers`).
        min_inlier_ratio: fewest inliers as a fraction of ``N`` (default 0.1).
        structure_check: structured solvers only: compare with the general model and fall back
            (flagged) when the structure does not hold (calibration error).
        structure_margin: the general model must have more than ``(1 + margin)`` times the
            structured inliers (and at least 5 more) to win.
        seed: seed or ``np.random.Generator``; the generator persists across calls, so two
            estimators built with the same seed give the same sequence of results.
        final_refinement: after LO, refine ``(R, t)`` on the solver's manifold
            (Levenberg-Marquardt, Cauchy loss at the threshold on the Sampson error of all
            points, :mod:`.refine`); the estimate then carries its pose (``R``, ``t``).
            For ``"5point"`` this refinement *is* the LO (run on each new best while sampling
            goes on). Default: on for ``"5point"``, off for the others. Upright, measured
            (200 pairs, N = 100, 0.5 px, 20 %): median errors 0.023 / 0.263 deg without,
            0.018 / 0.201 deg with, at 1.7 times the time (0.48 of OpenCV's MAGSAC's in the
            same run); the control loop estimates every frame, hence off there.
        support_factor: ``k >= 1`` of the stopping bound's support (step 5 of the module
            docstring; 1: the plain inlier count). Default 2 for ``"5point"``, whose samples
            cost ~25 us each, 1 for the others (a sample costs ~1-2 us: the extra samples of
            the plain count are nearly free).

    Calling it with ``(x1, x2)`` (``(N, 2)``/``(N, 3)`` normalized points, ``x2^T E x1 = 0``)
    returns an :class:`EssentialEstimate`.

    Raises (from ``__call__``):
        TooFewPointsError: fewer points than the minimal sample.
        DegenerateInputError: NaN/inf, identical points, or the points (upright: the consensus
            set) rank-deficient for the model (collinear, ...).
        NoConsensusError: the best model has fewer inliers than required.
    """

    def __init__(
        self,
        solver: str = "upright",
        threshold: float | None = None,
        *,
        threshold_px: float | None = None,
        focal_px: float | None = None,
        confidence: float = 0.999,
        max_iterations: int = 2000,
        min_iterations: int = 0,
        batch_size: int | None = None,
        local_optimization: bool = True,
        lo_iterations: int = 4,
        lo_threshold_factor: float = 2.0,
        min_inliers: int | None = None,
        min_inlier_ratio: float = 0.1,
        structure_check: bool = True,
        structure_margin: float = 0.15,
        seed: int | np.random.Generator | None = None,
        final_refinement: bool | None = None,
        support_factor: float | None = None,
        max_tilt_deg: float | None = None,
        max_elevation_deg: float | None = None,
    ) -> None:
        if solver not in STRATEGIES:
            raise InvalidParameterError(
                f"unknown solver {solver!r}; choose one of {', '.join(SOLVERS)}"
            )
        self.solver = solver
        self._strategy = STRATEGIES[solver]()
        self.threshold = resolve_threshold(threshold, threshold_px, focal_px)
        if not 0.0 < confidence < 1.0:
            raise InvalidParameterError(f"confidence must be in (0, 1), got {confidence}")
        if max_iterations < 1 or min_iterations < 0 or min_iterations > max_iterations:
            raise InvalidParameterError(
                f"need 1 <= max_iterations and 0 <= min_iterations <= max_iterations, got "
                f"max_iterations={max_iterations}, min_iterations={min_iterations}"
            )
        if batch_size is not None and batch_size < 1:
            raise InvalidParameterError(f"batch_size must be >= 1, got {batch_size}")
        if lo_iterations < 0 or lo_threshold_factor < 1.0:
            raise InvalidParameterError(
                f"need lo_iterations >= 0 and lo_threshold_factor >= 1, got {lo_iterations}, "
                f"{lo_threshold_factor}"
            )
        if not 0.0 <= min_inlier_ratio <= 1.0:
            raise InvalidParameterError(
                f"min_inlier_ratio must be in [0, 1], got {min_inlier_ratio}"
            )
        self.confidence = float(confidence)
        self.max_iterations = int(max_iterations)
        self.min_iterations = int(min_iterations)
        # five-point: one round of 20 covers 20 % outliers (the bound is 17 samples), and 98
        # of 100 benchmark pairs at N = 100 stop after it
        default_batch = {"8point": 16, "5point": 20}.get(solver, 32)
        self.batch_size = int(batch_size or default_batch)
        self.local_optimization = bool(local_optimization)
        self.lo_iterations = int(lo_iterations)
        self.lo_threshold_factor = float(lo_threshold_factor)
        m = self._strategy.m
        self.min_inliers = int(min_inliers) if min_inliers is not None else None
        if self.min_inliers is not None and self.min_inliers < m:
            raise InvalidParameterError(
                f"min_inliers must be >= the sample size {m}, got {self.min_inliers}"
            )
        self.min_inlier_ratio = float(min_inlier_ratio)
        self.structure_check = bool(structure_check)
        self.structure_margin = float(structure_margin)
        # the non-linear refinement on the essential manifold after LO (robust loss on the
        # Sampson error, estimation.refine): default on for the five-point solver
        self.final_refinement = (
            solver == "5point" if final_refinement is None else bool(final_refinement)
        )
        k = (2.0 if solver == "5point" else 1.0) if support_factor is None else support_factor
        if isinstance(k, bool) or not (
            isinstance(k, (int, float)) and math.isfinite(k) and k >= 1.0
        ):
            raise InvalidParameterError(
                f"support_factor must be a finite number >= 1, got {support_factor!r}"
            )
        self.support_factor = float(k)
        # a ground robot's prior (estimation.plausibility): hypotheses of general motion far
        # out of the plane are not scored
        self.prior = None
        if max_tilt_deg is not None or max_elevation_deg is not None:
            if solver not in GENERAL:
                raise InvalidParameterError(
                    f"max_tilt_deg / max_elevation_deg filter general hypotheses; the {solver} "
                    "solver's are planar already: leave them None"
                )
            prior = (max_tilt_deg if max_tilt_deg is not None else 90.0,
                     max_elevation_deg if max_elevation_deg is not None else 90.0)  # fmt: skip
            for name, value in zip(("max_tilt_deg", "max_elevation_deg"), prior, strict=True):
                if isinstance(value, bool) or not (
                    isinstance(value, (int, float)) and 0.0 < value <= 90.0
                ):
                    raise InvalidParameterError(
                        f"{name} must be in (0, 90] deg, got {value!r} (e.g. 5: a few degrees "
                        "of road grade and suspension)"
                    )
            self.prior = (float(prior[0]), float(prior[1]))
        self._rng = np.random.default_rng(seed)
        self._ws = Workspace()
        self._tested = 0  # hypotheses scored by the last call (consensus significance)

    @property
    def min_points(self) -> int:
        """Sample size of the minimal solver."""
        return int(self._strategy.m)

    def reseed(self, seed: int | np.random.Generator | None) -> None:
        """Replace the random generator (e.g. to rerun a call with the same samples)."""
        self._rng = np.random.default_rng(seed)

    def __repr__(self) -> str:
        return (
            f"RobustEstimator(solver={self.solver!r}, threshold={self.threshold:.3g}, "
            f"confidence={self.confidence}, max_iterations={self.max_iterations})"
        )

    # -- consensus -------------------------------------------------------------------------
    def _consensus_need(self, n: int, hypotheses: int) -> tuple[int, int]:
        """``(significance part, min_inlier_ratio part)`` of the required inliers, either
        possibly above ``n`` (see :meth:`needed_inliers`)."""
        m = self._strategy.m
        if self.min_inliers is None:
            h = hypotheses if hypotheses > 1 else 1
            if h > 4 * n:  # 4 comb(n, m) >= 4 n for n > m (n = m gives lambda = 0)
                h = min(h, 4 * math.comb(n, m))  # at most 4 solutions per distinct sample
            sig = m + chance_extra(n - m if n > m else 0, min(0.5, 8.0 * self.threshold), h)
        else:
            sig = self.min_inliers
        return sig, math.ceil(self.min_inlier_ratio * n)

    def needed_inliers(self, n: int, hypotheses: int) -> int:
        r"""Fewest inliers accepted for ``n`` points after testing ``hypotheses`` models.

        With ``min_inliers`` unset: a correspondence outside a model's ``m``-point sample lies
        within its threshold by chance with probability ``p = min(0.5, 8 tau)`` (image extent
        ~1 normalized unit; measured ~6.4 tau), so the chance support beyond the sample is
        about Poisson(``lambda = (n - m) p``); the consensus must have ``k >= 2`` extra points
        with ``H * P(Poisson(lambda) >= k) <= SIGNIFICANCE`` (0.05), ``H`` the hypotheses
        tested (at most ``4 comb(n, m)``). ``k`` comes from :func:`poisson_upper` (log space,
        constant time, exact for any ``n``), so the result is non-decreasing in ``n``. It is at
        least ``ceil(min_inlier_ratio * n)`` and never more than ``n``: when even all ``n``
        points agreeing would not be significant (e.g. ``n <= m + 1``), a call raises
        :class:`NoConsensusError` saying so.
        """
        sig, ratio = self._consensus_need(n, hypotheses)
        return min(max(sig, ratio), n)

    def _no_consensus(self, method: str, n_in: int, n: int) -> NoConsensusError:
        """The error for a best model with ``n_in`` inliers of ``n``: which requirement failed,
        and the fix that helps for that one."""
        sig, ratio = self._consensus_need(n, self._tested)
        need = max(sig, ratio)
        m = self._strategy.m
        p = min(0.5, 8.0 * self.threshold)
        head = (
            f"{method} RANSAC: best model has {n_in} inliers of {n} (threshold "
            f"{self.threshold:.3g} normalized = {self.threshold * DEFAULT_FOCAL_PX:.2f} px at "
            "640 px)"
        )
        chance = (
            f"a random correspondence falls within the threshold of a model with probability "
            f"~{p:.2g} (8 x threshold), ~{max(n - m, 0) * p:.3g} of the {n} by chance, over "
            f"{max(1, self._tested)} hypotheses tested"
        )
        if need > n:
            if self.min_inliers is not None and sig > n:
                why = "lower min_inliers or give more correspondences"
                what = f"min_inliers={self.min_inliers} exceeds the {n} correspondences"
            else:
                what = f"even all {n} agreeing would not be significant"
                why = (
                    f"{chance}, so a consensus needs the {m}-point sample and {sig - m} more; "
                    "give more correspondences, or a smaller threshold if the noise allows"
                )
            return NoConsensusError(f"{head}: {what}: {why}")
        if ratio >= sig:
            why = (
                f"min_inlier_ratio={self.min_inlier_ratio:g} of the points; the correspondences "
                "may be mostly wrong (lower min_inlier_ratio if that many outliers are expected)"
            )
        elif self.min_inliers is not None:
            why = (
                f"min_inliers={self.min_inliers}; the correspondences may be mostly wrong (or "
                "lower min_inliers)"
            )
        else:
            why = (
                f"significance: {chance}; the correspondences may be mostly wrong. Keep the "
                "threshold at 2-3 times the matching noise: a smaller one drops true inliers, a "
                "larger one lets chance explain more points and raises the count required"
            )
        return NoConsensusError(f"{head}, fewer than the {need} required by {why}")

    # -- the units, with this estimator's settings -------------------------------------------
    def _support(self, d2: FloatArray) -> int:
        """:func:`~.sampling.support` at this threshold and ``support_factor``."""
        return support(d2, self.threshold**2, self.threshold, self.support_factor)

    def _bound(self, n_inl: int, n: int, m: int) -> float:
        """Samples needed (:func:`~.sampling.samples_needed`) for ``n_inl`` inliers of ``n``."""
        return samples_needed((n_inl / n) ** m, self.confidence)

    def _lo(self, strategy: Any, d: CallData, model: Scored) -> Scored:
        """:func:`~.local_opt.iterated_refits` with this estimator's LO settings."""
        return iterated_refits(
            strategy, d, model, self.threshold, self.lo_iterations, self.lo_threshold_factor
        )

    def _polish(self, strategy: Any, d: CallData, model: Scored) -> tuple[Scored, Pose | None]:
        """:func:`~.local_opt.polish` (the manifold LM) at this threshold."""
        return polish(strategy, d, model, self.threshold)

    def _local(self, strategy: Any, d: CallData, model: Scored) -> tuple[Scored, Pose | None]:
        """Local optimization of a new best: the manifold refinement for the five-point solver
        (with ``final_refinement``), else the iterated refits (:meth:`_lo`)."""
        if strategy.lo_refines and self.final_refinement:
            return self._polish(strategy, d, model)
        return self._lo(strategy, d, model), None

    def _run(self, strategy: Any, d: CallData, target: int = 0) -> tuple[Scored, int, Pose | None]:
        """The sampling loop; returns (the best model, samples drawn, pose or None).

        ``target``: only a model with at least this many inliers matters (the structure
        check), so the stopping bound uses ``max(support, target)``: enough samples to find
        such a model with the estimator's confidence, if one exists."""
        n = d.h1.shape[0]
        m = strategy.m
        thr2 = self.threshold**2
        best_cost = math.inf
        best: Scored | None = None
        pose: Pose | None = None
        optimized = True
        best_minimal = None
        bound = math.inf
        drawn = 0
        tested = 0
        sub = None
        if n >= 6 * _PREEMPT_POINTS:
            pick = self._rng.choice(n, _PREEMPT_POINTS, replace=False)
            sub = CallData(
                d.h1, d.h2, d.x12t, d.a9, d.a9t, d.x12t32[:, pick].copy(), d.a9t32[:, pick].copy()
            )
        rounds = 0
        while drawn < self.max_iterations and (drawn < bound or drawn < self.min_iterations):
            # the first round is small (most easy cases end after it), later ones twice larger
            b = min(self.batch_size * (1 if rounds == 0 else 2), self.max_iterations - drawn)
            rounds += 1
            idx = draw_samples(self._rng, n, b, m)
            drawn += b
            if idx.shape[0] == 0:
                continue
            E9 = strategy.hypotheses(d, idx)
            tested += E9.shape[1]
            if self.prior is not None:
                E9 = E9[:, near_planar(E9, *self.prior)]
            if E9.shape[1] == 0:
                continue
            if sub is not None and E9.shape[1] > 2 * _PREEMPT_KEEP:
                # preemptive scoring: rank all hypotheses on a random subset of the points,
                # score only the best few on all of them
                _, _, c_sub = score_batch(E9, sub, self._ws, thr2)
                E9 = E9[:, np.argpartition(c_sub, _PREEMPT_KEEP)[:_PREEMPT_KEEP]]
            d2, den, costs = score_batch(E9, d, self._ws, thr2)
            k = int(np.argmin(costs))
            if not costs[k] < best_cost:
                continue
            best_cost = float(costs[k])
            best = Scored(
                E9[:, k].reshape(3, 3), d2[k].astype(float), den[k].astype(float), best_cost
            )
            best_minimal = best.E
            pose = None
            optimized = False
            bound = self._bound(max(self._support(d2[k]), target), n, m)
            if self.local_optimization and drawn < bound and drawn < self.max_iterations:
                # LO now only if sampling goes on: a tighter bound may end it sooner
                best, pose = self._local(strategy, d, best)
                best_cost = best.cost
                optimized = True
                bound = self._bound(max(self._support(best.d2), target), n, m)
        self._tested = tested
        if best is None:
            raise NoConsensusError(
                f"{strategy.name}: no hypothesis from {drawn} samples of {n} points (all "
                "samples degenerate); check the correspondences"
            )
        if self.local_optimization and not optimized:
            best, pose = self._local(strategy, d, best)
        if best.E is best_minimal:
            # the winner is still a minimal hypothesis scored in float32: rescore in float64
            return score_model(best.E, d, thr2), drawn, pose
        return best, drawn, pose

    def _check_structure(
        self, strategy: Any, d: CallData, E: FloatArray, d2: FloatArray, den: FloatArray
    ) -> tuple[FloatArray, FloatArray, float, str, list[str]] | None:
        """:func:`~.structure.check_structure` with this estimator's settings, LO and general
        search (:meth:`_general_search`)."""
        return check_structure(
            strategy, d, E, d2, den, threshold=self.threshold,
            structure_margin=self.structure_margin,
            need=self.needed_inliers(d2.shape[0], self._tested), refit=self._lo,
            search=lambda target: self._general_search(d, target),
        )  # fmt: skip

    def _general_search(self, d: CallData, target: int) -> tuple[FloatArray, FloatArray, float]:
        """The structure check's general 8-point LO-MSAC on this call's data, sharing this
        estimator's random generator, at most :data:`STRUCTURE_CHECK_ITERATIONS` samples;
        its stopping bound uses at least ``target`` inliers."""
        general = RobustEstimator(
            "8point",
            self.threshold,
            confidence=self.confidence,
            max_iterations=min(self.max_iterations, STRUCTURE_CHECK_ITERATIONS),
            structure_check=False,
            min_inliers=8,
            min_inlier_ratio=0.0,
            seed=self._rng,
        )
        found = general._run(general._strategy, d, target=target)[0]
        return found.E, found.d2, found.cost

    def __call__(self, x1: ArrayLike, x2: ArrayLike) -> EssentialEstimate:
        """Estimate ``E`` (``x2^T E x1 = 0``) robustly; see the class docstring."""
        strategy = self._strategy
        h1, h2 = as_correspondences(x1, x2, strategy.m, f"{strategy.name} RANSAC")
        n = h1.shape[0]
        d = prepare_data(h1, h2)
        with np.errstate(all="ignore"):
            strategy.prepare(d)
            lazy = strategy.lazy_rank and self.local_optimization
            if not lazy and n >= strategy.rank + 1 and rank_deficient(strategy, d):
                raise degenerate_error(strategy.name, n, "all")
            best, drawn, pose = self._run(strategy, d)
            if lazy and (d.N9 is None or not d.rank_ok):
                # the consensus set decides: is its structured system rank deficient?
                inl = best.d2 <= self.threshold**2
                if np.count_nonzero(inl) >= strategy.lsq_min:
                    sub = CallData(
                        d.h1[inl], d.h2[inl], d.x12t, d.a9[inl], d.a9t, d.x12t32, d.a9t32
                    )
                    if rank_deficient(strategy, sub):
                        raise degenerate_error(strategy.name, n, f"the {sub.a9.shape[0]} inlier")
            if self.final_refinement and not (strategy.lo_refines and self.local_optimization):
                best, pose = self._polish(strategy, d, best)
            E, d2, den, cost = best
            method = strategy.name
            structure_ok = True
            warnings: list[str] = []
            if self.structure_check and strategy.name not in GENERAL and n >= 16:
                verdict = self._check_structure(strategy, d, E, d2, den)
                if verdict is not None:
                    E, d2, cost, method, warnings = verdict
                    structure_ok = False
                    pose = None
        thr2 = self.threshold**2
        inliers = d2 <= thr2
        n_in = int(np.count_nonzero(inliers))
        if n_in < max(self._consensus_need(n, self._tested)):  # also when above n
            raise self._no_consensus(method, n_in, n)
        return _estimate(
            E, d2, inliers, n_iterations=drawn, method=method, score=cost,
            structure_ok=structure_ok, warnings=tuple(warnings),
            R=None if pose is None else pose[0], t=None if pose is None else pose[1],
        )  # fmt: skip

    def refine(self, x1: ArrayLike, x2: ArrayLike, E0: ArrayLike) -> EssentialEstimate:
        """Local optimization of the solver's model from a given ``E0`` (for example the one a
        temporal prediction implies) instead of from random samples: score ``E0``, then the
        same iterated refits as LO. No consensus threshold is applied: compare ``score`` and
        inliers with a sampled estimate's to choose."""
        strategy = self._strategy
        h1, h2 = as_correspondences(x1, x2, strategy.m, f"{strategy.name} refine")
        E0 = np.asarray(E0, dtype=float)
        if E0.shape != (3, 3) or not np.all(np.isfinite(E0)):
            raise InvalidParameterError(f"E0 must be a finite (3, 3) matrix, got {E0.shape}")
        d = prepare_data(h1, h2)
        thr2 = self.threshold**2
        with np.errstate(all="ignore"):
            strategy.prepare(d)
            E, d2, _, cost = self._lo(strategy, d, score_model(E0, d, thr2))
        return _estimate(
            E, d2, d2 <= thr2, n_iterations=0, method=f"{strategy.name} refined", score=cost
        )


Ransac = RobustEstimator


def _estimate(
    E: FloatArray, d2: FloatArray, inliers: np.ndarray, **fields: Any
) -> EssentialEstimate:
    """The estimate of ``E`` scaled to unit norm, with its inliers and Sampson residuals
    ``sqrt(d2)``: fresh arrays, handed over read-only (no copies)."""
    E = E / math.sqrt(float(np.sum(E * E)))
    res = np.sqrt(d2)
    for a in (E, inliers, res):
        a.setflags(write=False)
    return EssentialEstimate(E=E, inliers=inliers, residuals=res, **fields)


def make_estimator(name: str, **kwargs: Any) -> RobustEstimator | OpenCVEstimator | LinearEstimator:
    """Estimator by name: ``"upright"``, ``"5point"``, ``"8point"``, ``"planar"``
    (:class:`RobustEstimator`), ``"opencv"`` (= OpenCV RANSAC), ``"opencv_magsac"`` or
    ``"8point_lsq"`` (:class:`LinearEstimator`, no rejection); ``kwargs`` go to the
    constructor."""
    if name in STRATEGIES:
        return RobustEstimator(name, **kwargs)
    if name in ("opencv", "opencv_ransac"):
        return OpenCVEstimator("ransac", **kwargs)
    if name == "opencv_magsac":
        return OpenCVEstimator("magsac", **kwargs)
    if name == "8point_lsq":
        return LinearEstimator(**kwargs)
    raise InvalidParameterError(
        f"unknown estimator {name!r}; choose one of upright, 5point, 8point, planar, opencv, "
        "opencv_magsac, 8point_lsq"
    )
