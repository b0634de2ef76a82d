r"""Robust essential-matrix estimation: vectorized LO-MSAC and an OpenCV wrapper.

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
   on the essential manifold with a Cauchy loss (:meth:`RobustEstimator._polish`), as in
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
(see :meth:`RobustEstimator._check_structure`): first an F-test between the 6- and the
9-parameter weighted linear fits of the LO inliers (costs one 9x9 eigenvalue problem), then,
only if that fails, the inlier counts of a general linear fit and of a general 8-point
LO-MSAC. If the general essential model explains clearly more points (``structure_margin``)
it is returned and ``method`` becomes ``"<solver>->8point"``; if not (a wrong focal length
distorts every essential model alike) the structured estimate is kept. In both cases
``structure_ok`` is False and ``warnings`` says why.

An estimator instance keeps its random generator and scoring buffers between calls: it is
not thread-safe (use one per thread).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from scipy import special
from scipy.linalg import lapack

from epihome.errors import (
    DegenerateInputError,
    EpihomeError,
    InvalidParameterError,
    NoConsensusError,
)
from epihome.estimation.base import (
    EssentialEstimate,
    FloatArray,
    as_correspondences,
    hartley_matrix,
    hartley_normalization,
    lsq_null_vector,
    normalize_essential,
    sampson_error_sq,
)
from epihome.estimation.decompose import decompose_checked, skew
from epihome.estimation.fivepoint import essential_5point_batch
from epihome.estimation.linear import (
    design_matrix_8point,
    essential_8point,
    essential_8point_batch,
    project_to_essential,
)
from epihome.estimation.planar import (
    planar_design_matrix,
    planar_rows,
    project_planar,
    solve_planar_rows,
)
from epihome.estimation.refine import refine_checked
from epihome.estimation.upright import (
    _A9_TO_DESIGN,
    project_upright_fast,
    solve_upright_cm,
    upright_params_to_matrix,
    upright_prepare_cm,
)

# Raw LAPACK (a few microseconds less per call than numpy.linalg's wrappers; hot path only)
_dsyev = lapack.dsyev  # symmetric eigenproblem, ascending eigenvalues
_dgesv = lapack.dgesv  # general linear solve

DEFAULT_FOCAL_PX = 640.0
DEFAULT_THRESHOLD = 1.0 / DEFAULT_FOCAL_PX  # one pixel of the reference 640 px camera
SOLVERS = ("upright", "planar", "8point", "5point")


def resolve_threshold(
    threshold: float | None, threshold_px: float | None, focal_px: float | None
) -> float:
    """Threshold in normalized units from either ``threshold`` or ``threshold_px / focal_px``."""
    if threshold is not None and (threshold_px is not None or focal_px is not None):
        raise InvalidParameterError(
            "give either threshold (normalized units) or threshold_px with focal_px, not both"
        )
    if threshold is None:
        if threshold_px is None:
            return DEFAULT_THRESHOLD
        if focal_px is None or not focal_px > 0:
            raise InvalidParameterError(
                f"threshold_px={threshold_px} needs focal_px > 0 (got {focal_px}) to convert "
                "to normalized units"
            )
        threshold = float(threshold_px) / float(focal_px)
    if not (math.isfinite(threshold) and threshold > 0):
        raise InvalidParameterError(f"threshold must be finite and > 0, got {threshold}")
    return float(threshold)


# --------------------------------------------------------------------------------------------
# consensus significance
# --------------------------------------------------------------------------------------------
#: Chance, over all hypotheses tested, that a random consensus is accepted.
SIGNIFICANCE = 0.05
_gammainc = special.gammainc  # P(Poisson(lam) >= k) = gammainc(k, lam) for integer k >= 1
_ndtri = special.ndtri
_LOG_TINY = math.log(1e-300)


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
def _chance_extra(n_free: int, p: float, hypotheses: int) -> int:
    """Fewest extra agreeing points (``>= 2``) chance explains with probability
    ``<= SIGNIFICANCE / hypotheses`` when each of ``n_free`` points agrees with probability
    ``p`` (cached: the estimator asks for the same ``(n, hypotheses)`` up to 3 times a call,
    and a tracker keeps ``n`` nearly constant)."""
    return poisson_upper(n_free * p, math.log(SIGNIFICANCE) - math.log(hypotheses))


_Pose = tuple[FloatArray, FloatArray]  # (R, t) of a refined estimate
# The polish stops when a step moves the pose by less than this many of its own standard
# deviations (see RobustEstimator._polish); with the LM's linear convergence (each step about
# a third of the last) the rest of the way is then ~0.15 sigma, 1 % of the error in
# quadrature. Measured (general motion, 100 pairs; N = 100, 0.5 px, 20 %: median rot / trans
# errors and LM iterations): 0.1: 0.135 / 0.348 deg; 0.3: 0.132 / 0.355 deg, 1 iteration
# fewer; 0.5: 0.132 / 0.362 deg, 2 fewer.
_POLISH_STEP_SIGMA = 0.3


# --------------------------------------------------------------------------------------------
# per-solver strategies (private)
# --------------------------------------------------------------------------------------------
@dataclass
class _Data:
    h1: FloatArray
    h2: FloatArray
    x12t: FloatArray  # (6, N): x1 over x2, transposed
    a9: FloatArray  # (N, 9): rows x2 (outer) x1
    a9t: FloatArray  # (9, N): the same, transposed
    x12t32: np.ndarray  # float32 copies for the batched scoring
    a9t32: np.ndarray
    rows: FloatArray | None = None
    nodes: FloatArray | None = None
    design: FloatArray | None = None
    N9: FloatArray | None = None  # weighted normal matrix of the last structured LO fit
    rank_ok: bool = True  # rank of that fit's structured system
    lsq_struct: float = -1.0  # its smallest eigenvalue (residual of the structured fit)
    n_fit: int = 0  # its number of points


def _prepare_data(h1: FloatArray, h2: FloatArray) -> _Data:
    x12t = np.concatenate((h1, h2), axis=1).T.copy()
    a9 = (h2[:, :, None] * h1[:, None, :]).reshape(-1, 9)
    a9t = a9.T.copy()
    return _Data(h1, h2, x12t, a9, a9t, x12t.astype(np.float32), a9t.astype(np.float32))


def _score1(E: FloatArray, d: _Data) -> tuple[FloatArray, FloatArray]:
    """Squared Sampson distances and squared gradient norms ``(N,)`` of one ``(3, 3)`` E.

    ``den = (E x1)_1^2 + (E x1)_2^2 + (E^T x2)_1^2 + (E^T x2)_2^2`` from one ``(4, 6) @ (6, N)``
    product, ``d^2 = (x2^T E x1)^2 / den``.
    """
    W = np.zeros((4, 6))
    W[:2, :3] = E[:2]
    W[2:, 3:] = E[:, :2].T
    G = W @ d.x12t
    G *= G
    den = G.sum(axis=0)
    np.maximum(den, 1e-300, out=den)
    num = E.reshape(9) @ d.a9t
    return num * num / den, den


#: Samples the structure check's general 8-point LO-MSAC draws at most. It finds a general
#: model explaining at least 58.5 % of the points with 99.9 % confidence (0.585^8 = 0.0137 per
#: sample); one explaining fewer may be missed, and the structured estimate is then kept,
#: flagged (``structure_ok`` False) as in every case that reaches this search. The estimator's
#: 2000 cost ~40 ms a frame whenever no essential model fits (a wrong focal length).
STRUCTURE_CHECK_ITERATIONS = 500

_PREEMPT_POINTS = 24  # preemptive scoring subset (used when N >= 6 x this)
_PREEMPT_KEEP = 12  # hypotheses kept for the full scoring


class _Workspace:
    """Buffers reused across rounds and calls for the batched ``(H, N)`` scoring.

    Allocating (and page-faulting) fresh ``4 H x N`` temporaries every round costs more than
    the arithmetic; the buffers grow as needed and are kept by the estimator instance (which,
    like its random generator, is therefore not thread-safe).
    """

    def __init__(self) -> None:
        self._buf: dict[str, FloatArray] = {}

    def get(self, name: str, shape: tuple[int, ...]) -> np.ndarray:
        """A float32 buffer of ``shape`` (contents undefined)."""
        size = math.prod(shape)
        b = self._buf.get(name)
        if b is None or b.size < size:
            b = np.empty(max(size, 2 * (b.size if b is not None else 0)), dtype=np.float32)
            self._buf[name] = b
        return b[:size].reshape(shape)


def _score_batch(
    E9: FloatArray, d: _Data, ws: _Workspace, thr2: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Squared Sampson distances, squared gradient norms ``(H, N)`` and MSAC costs ``(H,)``.

    ``E9`` is ``(9, H)``: the row-major entries of ``H`` hypotheses as columns. The gradient
    components ``(E x1)_1, (E x1)_2, (E^T x2)_1, (E^T x2)_2`` come from one stacked product
    ``(4, H, 6) @ (6, N)``, the residuals ``x2^T E x1`` from one ``(H, 9) @ (9, N)``. Computed
    in float32 (ranking hypotheses needs ~1e-4 relative accuracy; local optimization rescores
    the winner in float64) with each hypothesis scaled to max-abs 1. The ``(H, N)`` arrays
    live in the workspace (views): copy what must outlive the next call.
    """
    H = E9.shape[1]
    n = d.x12t32.shape[1]
    E9 = (E9 / np.abs(E9).max(axis=0)).astype(np.float32)
    W = np.zeros((4, 6, H), dtype=np.float32)
    W[0, :3] = E9[0:3]
    W[1, :3] = E9[3:6]
    W[2, 3:] = E9[0::3]
    W[3, 3:] = E9[1::3]
    G = ws.get("G", (4, H, n))
    np.matmul(W.transpose(0, 2, 1), d.x12t32, out=G)
    np.multiply(G, G, out=G)
    den = ws.get("den", (H, n))
    np.add(G[0], G[1], out=den)
    den += G[2]
    den += G[3]
    np.maximum(den, 1e-30, out=den)
    d2 = ws.get("d2", (H, n))
    np.matmul(E9.T, d.a9t32, out=d2)
    np.multiply(d2, d2, out=d2)
    np.divide(d2, den, out=d2)
    tmp = ws.get("tmp", (H, n))
    np.minimum(d2, np.float32(thr2), out=tmp)
    return d2, den, tmp.sum(axis=1, dtype=np.float64)


class _Upright:
    name = "upright"
    lo_refines = False  # LO: the structured weighted refits (the manifold LM at the end)
    m = 3
    lsq_min = 5
    rank = 5

    def prepare(self, d: _Data) -> None:
        d.rows, d.nodes = upright_prepare_cm(d.a9t)  # (3, 3, N), (3, 5, N)
        d.design = None

    def hypotheses(self, d: _Data, idx: np.ndarray) -> FloatArray:
        return solve_upright_cm(d.rows, d.nodes, idx.T, polish=False)[0]

    lazy_rank = True  # rank deficiency detected from the LO normal matrix (no upfront test)

    def fit(self, d: _Data, mask: np.ndarray, w: FloatArray) -> FloatArray | None:
        A = d.a9[mask] * w[:, None]
        d.N9 = A.T @ A
        # orthonormal basis of the 6-parameter subspace: |E|_F = |v|, residuals comparable
        # with the general 9-parameter fit (structure check)
        ev, V, info = _dsyev(_UPRIGHT_BASIS.T @ d.N9 @ _UPRIGHT_BASIS)
        d.rank_ok = bool(info == 0 and ev[1] > _RANK_TOL2 * ev[-1])
        d.lsq_struct = float(ev[0])  # weighted residual of the 6-parameter linear fit
        d.n_fit = A.shape[0]
        if not d.rank_ok:
            return None
        return project_upright_fast((_UPRIGHT_BASIS @ V[:, 0]).tolist())


class _Planar:
    name = "planar"
    lo_refines = False
    lazy_rank = False
    m = 2
    lsq_min = 3
    rank = 3

    def prepare(self, d: _Data) -> None:
        d.rows = planar_rows(d.h1, d.h2)
        d.design = planar_design_matrix(d.h1, d.h2)

    def hypotheses(self, d: _Data, idx: np.ndarray) -> FloatArray:
        return solve_planar_rows(d.rows[idx])[0].reshape(-1, 9).T

    def fit(self, d: _Data, mask: np.ndarray, w: FloatArray) -> FloatArray | None:
        A = d.design[mask] * w[:, None]
        ev, V, info = _dsyev(A.T @ A)
        if info != 0 or not ev[1] > _RANK_TOL2 * ev[-1]:
            return None
        b, dd, e, f = V[:, 0]
        F = np.array([[0.0, b, 0.0], [dd, 0.0, e], [0.0, f, 0.0]])
        try:
            return project_planar(F)
        except DegenerateInputError:
            return None


class _EightPoint:
    name = "8point"
    lo_refines = False
    lazy_rank = False
    m = 8
    lsq_min = 8
    rank = 8

    def prepare(self, d: _Data) -> None:
        d.rows = None
        d.design = None

    def hypotheses(self, d: _Data, idx: np.ndarray) -> FloatArray:
        return essential_8point_batch(d.h1[idx], d.h2[idx]).reshape(-1, 9).T

    def fit(self, d: _Data, mask: np.ndarray, w: FloatArray) -> FloatArray | None:
        n1, T1 = hartley_normalization(d.h1[mask])
        n2, T2 = hartley_normalization(d.h2[mask])
        A = design_matrix_8point(n1, n2) * w[:, None]
        f, sv = lsq_null_vector(A)
        if not sv[7] > 1e-12 * sv[0]:
            return None
        return project_to_essential(T2.T @ f.reshape(3, 3) @ T1)

    @staticmethod
    def quick_fit(N9: FloatArray, E0: FloatArray) -> FloatArray | None:
        """Unprojected weighted linear fit of a general 3x3 ``F`` from its normal matrix.

        ``N9 = sum_i w_i^2 a_i a_i^T`` over the structured inliers (points already
        normalized). Least squares with the entry of largest ``|E0|`` fixed to 1 (one 8x8
        solve): only used to count the points a general model explains (structure check).
        """
        k = int(np.argmax(np.abs(E0)))
        keep = _KEEP[k]
        _, _, f, info = _dgesv(N9[np.ix_(keep, keep)], -N9[keep, k])
        if info != 0:
            return None
        F = np.empty(9)
        F[keep] = f
        F[k] = 1.0
        return F.reshape(3, 3)


class _FivePoint(_EightPoint):
    """General motion from the five-point minimal solver (up to 10 hypotheses a sample). LO is
    the manifold refinement itself when ``final_refinement`` is on (as in PoseLib): measured
    as accurate as weighted 8-point refits followed by it, at half the time; without
    ``final_refinement`` the 8-point refits of :class:`_EightPoint`."""

    name = "5point"
    lo_refines = True
    m = 5
    # the minimal solver gives models even where the 8-point system of the consensus set is
    # rank deficient (e.g. every bearing nearly parallel): that set decides, as for upright
    lazy_rank = True

    def hypotheses(self, d: _Data, idx: np.ndarray) -> FloatArray:
        # hypotheses are scored, then LO and the manifold refinement polish the winner: the
        # solver's own Gauss-Newton polish (1e-4 -> 1e-14 on ill-conditioned eliminations)
        # is not needed here
        E, _ = essential_5point_batch(d.h1[idx], d.h2[idx], n_refine=0)
        return E.reshape(-1, 9).T


#: Solvers of a general (unstructured) essential matrix.
_GENERAL = ("8point", "5point")
#: The manifold of each solver's non-linear refinement (final_refinement, estimation.refine).
_MANIFOLD = {"8point": "general", "5point": "general", "upright": "upright", "planar": "planar"}

# orthonormal basis (9, 6) of the row-major entries of [[a, b, c], [d, 0, e], [-c, f, a]]
_UPRIGHT_BASIS = np.linalg.qr(upright_params_to_matrix(np.eye(6)).reshape(6, 9).T)[0]
_RANK_TOL2 = 1e-14  # relative eigenvalue of a rank-deficient normal matrix (rounding ~1e-16)
_KEEP = [np.array([j for j in range(9) if j != k]) for k in range(9)]
_STRATEGIES: dict[str, Any] = {
    "upright": _Upright, "planar": _Planar, "8point": _EightPoint, "5point": _FivePoint,
}  # fmt: skip


def _degenerate(name: str, n: int, which: str) -> DegenerateInputError:
    # a general E needs rank 8: points on one scene plane (exactly, without noise) leave rank 6
    plane = (
        ", or all on one scene plane (a homography explains them: check_plane)"
        if name in _GENERAL
        else ""
    )
    return DegenerateInputError(
        f"{name} RANSAC: {which} correspondences (of {n}) are rank deficient for the model "
        f"(collinear points, points coplanar with a camera centre{plane}): E is not unique; "
        "use better spread points"
    )


def _rank_deficient(strategy: Any, d: _Data) -> bool:
    """True if all correspondences together leave more than one E of the model."""
    r = strategy.rank
    if d.a9.shape[0] < r:
        return True
    if strategy.name in _GENERAL:
        # Hartley-normalized: "normalized" coordinates can still be huge (a principal point
        # far off the image), and the relative eigenvalue test at 1e-14 needs the conditioning.
        # The normalized rows are (T2 x2) (outer) (T1 x1) = (T2 kron T1) a: their Gram matrix
        # is K (A^T A) K^T with K = T2 kron T1, no normalized copy of the points needed.
        T1, T2 = hartley_matrix(np.stack((d.h1, d.h2)))
        K = (T2[:, None, :, None] * T1[None, :, None, :]).reshape(9, 9)
        gram = K @ (d.a9.T @ d.a9) @ K.T
    else:
        # upright: the design matrix is a linear map of the outer products
        A = d.a9 @ _A9_TO_DESIGN if d.design is None else d.design
        gram = A.T @ A
    ev = _dsyev(gram, compute_v=0)[0][::-1]  # squared singular values, descending
    return not ev[r - 1] > _RANK_TOL2 * ev[0]


# --------------------------------------------------------------------------------------------
# the robust estimator
# --------------------------------------------------------------------------------------------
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
    ) -> None:
        if solver not in _STRATEGIES:
            raise InvalidParameterError(
                f"unknown solver {solver!r}; choose one of {', '.join(SOLVERS)}"
            )
        self.solver = solver
        self._strategy = _STRATEGIES[solver]()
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
        self._rng = np.random.default_rng(seed)
        self._ws = _Workspace()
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

    # -- helpers ---------------------------------------------------------------------------
    def _samples(self, n: int, b: int, m: int) -> np.ndarray:
        if n < 4 * m:
            return np.argsort(self._rng.random((b, n)), axis=1)[:, :m]
        idx = (self._rng.random((b, m)) * n).astype(np.intp)
        if m == 2:
            return idx[idx[:, 0] != idx[:, 1]]
        if m == 3:
            a, b_, c = idx.T
            return idx[(a - b_) * (a - c) * (b_ - c) != 0]
        s = np.sort(idx, axis=1)
        return idx[np.all(s[:, 1:] != s[:, :-1], axis=1)]

    def _consensus_need(self, n: int, hypotheses: int) -> tuple[int, int]:
        """``(significance part, min_inlier_ratio part)`` of the required inliers, either
        possibly above ``n`` (see :meth:`needed_inliers`)."""
        m = self._strategy.m
        if self.min_inliers is None:
            h = hypotheses if hypotheses > 1 else 1
            if h > 4 * n:  # 4 comb(n, m) >= 4 n for n > m (n = m gives lambda = 0)
                h = min(h, 4 * math.comb(n, m))  # at most 4 solutions per distinct sample
            sig = m + _chance_extra(n - m if n > m else 0, min(0.5, 8.0 * self.threshold), h)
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

    def _support(self, d2: FloatArray) -> int:
        """Inliers for the stopping bound: the count within ``support_factor * tau``, less the
        outliers expected there by chance (probability ``min(0.5, 8 k tau)`` each, as in
        :meth:`needed_inliers`), and never fewer than the count within ``tau``."""
        thr2 = self.threshold**2
        inl = int(np.count_nonzero(d2 <= thr2))
        k = self.support_factor
        if k == 1.0:
            return inl
        n = d2.size
        wide = int(np.count_nonzero(d2 <= k * k * thr2))
        p = min(0.5, 8.0 * k * self.threshold)
        # wide = inliers + (n - inliers) p  =>  inliers = (wide - n p) / (1 - p)
        return max(inl, min(wide, int((wide - n * p) / (1.0 - p))))

    def _bound(self, n_inl: int, n: int, m: int) -> float:
        w = n_inl / n
        wm = w**m
        if wm <= 0.0:
            return math.inf
        if wm >= 1.0 - 1e-12:
            return 0.0
        return math.log(1.0 - self.confidence) / math.log1p(-wm)

    def _lo(
        self, strategy: Any, d: _Data, E: FloatArray, d2: FloatArray, den: FloatArray, cost: float
    ) -> tuple[FloatArray, FloatArray, FloatArray, float]:
        """Iterated Sampson-weighted refits from ``E``; returns the best (E, d2, den, cost).

        The inlier threshold shrinks geometrically from ``lo_threshold_factor * tau`` to
        ``tau`` over the iterations; a refit replaces the current model only if it lowers the
        MSAC cost; the loop stops early when the inlier set no longer changes.
        """
        thr2 = self.threshold**2
        n_it = self.lo_iterations
        prev = None
        for it in range(n_it):
            f = self.lo_threshold_factor ** (1.0 - it / max(1, n_it - 1))
            mask = d2 <= thr2 * f * f
            if np.count_nonzero(mask) < strategy.lsq_min:
                break
            if prev is not None and np.array_equal(mask, prev):
                break
            prev = mask
            En = strategy.fit(d, mask, 1.0 / np.sqrt(den[mask]))
            if En is None:
                break
            d2n, denn = _score1(En, d)
            costn = float(np.minimum(d2n, thr2).sum())
            if costn < cost:
                E, d2, den, cost = En, d2n, denn, costn
        return E, d2, den, cost

    def _local(
        self, strategy: Any, d: _Data, E: FloatArray, d2: FloatArray, den: FloatArray, cost: float
    ) -> tuple[FloatArray, FloatArray, FloatArray, float, _Pose | None]:
        """Local optimization of a new best: the manifold refinement for the five-point solver
        (with ``final_refinement``), else the iterated refits of :meth:`_lo`."""
        if strategy.lo_refines and self.final_refinement:
            return self._polish(strategy, d, E, d2, den, cost)
        return (*self._lo(strategy, d, E, d2, den, cost), None)

    def _run(
        self, strategy: Any, d: _Data, target: int = 0
    ) -> tuple[FloatArray, FloatArray, FloatArray, float, int, _Pose | None]:
        """The sampling loop; returns (E, d2, den, cost, samples drawn, pose or None).

        ``target``: only a model with at least this many inliers matters (the structure
        check), so the stopping bound uses ``max(support, target)``: enough samples to find
        such a model with the estimator's confidence, if one exists."""
        n = d.h1.shape[0]
        m = strategy.m
        thr2 = self.threshold**2
        best_cost = math.inf
        best: tuple[FloatArray, FloatArray, FloatArray] | None = None
        pose: _Pose | None = None
        optimized = True
        best_minimal = None
        bound = math.inf
        drawn = 0
        tested = 0
        sub = None
        if n >= 6 * _PREEMPT_POINTS:
            pick = self._rng.choice(n, _PREEMPT_POINTS, replace=False)
            sub = _Data(
                d.h1, d.h2, d.x12t, d.a9, d.a9t, d.x12t32[:, pick].copy(), d.a9t32[:, pick].copy()
            )
        rounds = 0
        while drawn < self.max_iterations and (drawn < bound or drawn < self.min_iterations):
            # the first round is small (most easy cases end after it), later ones twice larger
            b = min(self.batch_size * (1 if rounds == 0 else 2), self.max_iterations - drawn)
            rounds += 1
            idx = self._samples(n, b, m)
            drawn += b
            if idx.shape[0] == 0:
                continue
            E9 = strategy.hypotheses(d, idx)
            tested += E9.shape[1]
            if E9.shape[1] == 0:
                continue
            if sub is not None and E9.shape[1] > 2 * _PREEMPT_KEEP:
                # preemptive scoring: rank all hypotheses on a random subset of the points,
                # score only the best few on all of them
                _, _, c_sub = _score_batch(E9, sub, self._ws, thr2)
                E9 = E9[:, np.argpartition(c_sub, _PREEMPT_KEEP)[:_PREEMPT_KEEP]]
            d2, den, costs = _score_batch(E9, d, self._ws, thr2)
            k = int(np.argmin(costs))
            if not costs[k] < best_cost:
                continue
            best_cost = float(costs[k])
            best = (E9[:, k].reshape(3, 3), d2[k].astype(float), den[k].astype(float))
            best_minimal = best[0]
            pose = None
            optimized = False
            bound = self._bound(max(self._support(d2[k]), target), n, m)
            if self.local_optimization and drawn < bound and drawn < self.max_iterations:
                # LO now only if sampling goes on: a tighter bound may end it sooner
                Eb, d2b, denb, best_cost, pose = self._local(strategy, d, *best, best_cost)
                best = (Eb, d2b, denb)
                optimized = True
                bound = self._bound(max(self._support(d2b), target), n, m)
        self._tested = tested
        if best is None:
            raise NoConsensusError(
                f"{strategy.name}: no hypothesis from {drawn} samples of {n} points (all "
                "samples degenerate); check the correspondences"
            )
        if self.local_optimization and not optimized:
            Eb, d2b, denb, best_cost, pose = self._local(strategy, d, *best, best_cost)
            best = (Eb, d2b, denb)
        E = best[0]
        if E is best_minimal:
            # the winner is still a minimal hypothesis scored in float32: rescore in float64
            d2, den = _score1(E, d)
            return E, d2, den, float(np.minimum(d2, thr2).sum()), drawn, pose
        return E, best[1], best[2], best_cost, drawn, pose

    def _check_structure(
        self, strategy: Any, d: _Data, E: FloatArray, d2: FloatArray, den: FloatArray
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

        Returns ``(E, d2, cost, method, warnings)`` or None.
        """
        thr2 = self.threshold**2
        mask = d2 <= thr2
        n = d2.shape[0]
        n_s = int(np.count_nonzero(mask))
        margin = 1.0 + self.structure_margin
        g = _EightPoint()
        cands = []
        if n_s >= max(12, self.needed_inliers(n, self._tested)):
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
            d2f, _ = _score1(F, d)
            n_f = int(np.count_nonzero(d2f <= thr2))
            if not (n_f > margin * n_s and n_f >= n_s + 5):
                return None
            # the structure is violated: best general essential model
            Ep = project_to_essential(F)
            d2p, denp = _score1(Ep, d)
            costp = float(np.minimum(d2p, thr2).sum())
            cands.append(self._lo(g, d, Ep, d2p, denp, costp))
            detail = f"a general 3x3 model explains {n_f} points against {n_s}"
        else:
            detail = f"only {n_s} of {n} points fit it"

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
        try:
            # only a model that would win matters: the bound uses at least its inlier count
            win = max(math.floor(margin * n_s) + 1, n_s + 5)
            Er, d2r, _, costr, _, _ = general._run(general._strategy, d, target=min(win, n))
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
        if n_s < max(12, self.needed_inliers(n, self._tested)):
            return None  # neither model has a consensus: NoConsensusError follows
        msg = (
            f"{name} structure does not fit the data (calibration error?): {detail}, but "
            f"the general essential model only {n_g}; kept the {name} estimate"
        )
        return E, d2, float(np.minimum(d2, thr2).sum()), name, [msg]

    def _polish(
        self, strategy: Any, d: _Data, E: FloatArray, d2: FloatArray, den: FloatArray, cost: float
    ) -> tuple[FloatArray, FloatArray, FloatArray, float, _Pose | None]:
        """Levenberg-Marquardt on the solver's manifold (general, upright or planar) over all
        points with a Cauchy loss at the threshold: inliers beyond the threshold still count
        (softly), outliers hardly. The start is :func:`~epihome.estimation.refine.
        refine_checked`'s (any pose of ``E`` on the general manifold; the inliers' cheirality
        on the structured ones); the returned pose is by the cheirality of the final inliers,
        with ``E = [t]_x R``.
        Returns ``(E, d2, den, MSAC cost, (R, t))``, or the input and None when there are too
        few inliers or the start has no pose. Measured as the five-point LO (general motion,
        benchmarks/estimators.py data, 2000 pairs): N = 100, 0.5 px, 20 % outliers: median
        errors 0.109 / 0.328 deg (PoseLib 0.114 / 0.333; the 95 % interval of the median
        difference excludes 0 for the rotation, contains it for the translation); N = 30,
        1 px, 40 %: 21.0 % failures (PoseLib 23.5 %). A second pass on the inliers only, or
        an MSAC-loss pass after it, changed the medians by under 1 %; a Cauchy scale of 0.5,
        0.7 or 0.85 times the threshold by under 3 % (1.5, 2, 3 times: up to 70 % worse)."""
        thr2 = self.threshold**2
        inl = d2 <= thr2
        if np.count_nonzero(inl) < max(strategy.lsq_min, 8):
            return E, d2, den, cost, None
        # Stopping: a Gauss-Newton step of Mahalanobis length m (in the pose's own covariance
        # sigma_r^2 H^-1) lowers the cost by ~m^2 sigma_r^2 / 2, sigma_r^2 the inliers' mean
        # squared residual; the LM stops once an accepted step lowered it by less than that
        # for m = _POLISH_STEP_SIGMA
        sigma2 = float(np.mean(d2[inl]))
        try:
            res = refine_checked(
                E, d.h1, d.h2, _MANIFOLD[strategy.name], self.threshold, cheirality=inl,
                max_iter=20, atol=0.5 * _POLISH_STEP_SIGMA**2 * sigma2,
            )  # fmt: skip
            d2n, denn = _score1(res.E, d)
            # the pose by the cheirality of the final inliers (the start's inliers may differ)
            fin = d2n <= thr2
            R, t, _ = decompose_checked(res.E, d.h1[fin], d.h2[fin])
        except EpihomeError:
            return E, d2, den, cost, None
        Ep = res.E if float(np.sum(res.E * (skew(t) @ R))) > 0.0 else -res.E  # = [t]_x R
        return Ep, d2n, denn, float(np.minimum(d2n, thr2).sum()), (R, t)

    def __call__(self, x1: ArrayLike, x2: ArrayLike) -> EssentialEstimate:
        """Estimate ``E`` (``x2^T E x1 = 0``) robustly; see the class docstring."""
        strategy = self._strategy
        h1, h2 = as_correspondences(x1, x2, strategy.m, f"{strategy.name} RANSAC")
        n = h1.shape[0]
        d = _prepare_data(h1, h2)
        with np.errstate(all="ignore"):
            strategy.prepare(d)
            lazy = strategy.lazy_rank and self.local_optimization
            if not lazy and n >= strategy.rank + 1 and _rank_deficient(strategy, d):
                raise _degenerate(strategy.name, n, "all")
            E, d2, den, cost, drawn, pose = self._run(strategy, d)
            if lazy and (d.N9 is None or not d.rank_ok):
                # the consensus set decides: is its structured system rank deficient?
                inl = d2 <= self.threshold**2
                if np.count_nonzero(inl) >= strategy.lsq_min:
                    sub = _Data(d.h1[inl], d.h2[inl], d.x12t, d.a9[inl], d.a9t, d.x12t32, d.a9t32)
                    if _rank_deficient(strategy, sub):
                        raise _degenerate(strategy.name, n, f"the {sub.a9.shape[0]} inlier")
            if self.final_refinement and not (strategy.lo_refines and self.local_optimization):
                E, d2, den, cost, pose = self._polish(strategy, d, E, d2, den, cost)
            method = strategy.name
            structure_ok = True
            warnings: list[str] = []
            if self.structure_check and strategy.name not in _GENERAL and n >= 16:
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
        E = E / math.sqrt(float(np.sum(E * E)))
        res = np.sqrt(d2)
        for a in (E, inliers, res):  # fresh arrays: hand them over read-only, no copies
            a.setflags(write=False)
        return EssentialEstimate(
            E=E,
            inliers=inliers,
            n_iterations=drawn,
            method=method,
            residuals=res,
            score=cost,
            structure_ok=structure_ok,
            warnings=tuple(warnings),
            R=None if pose is None else pose[0],
            t=None if pose is None else pose[1],
        )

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
        d = _prepare_data(h1, h2)
        thr2 = self.threshold**2
        with np.errstate(all="ignore"):
            strategy.prepare(d)
            d2, den = _score1(E0, d)
            cost = float(np.minimum(d2, thr2).sum())
            E, d2, den, cost = self._lo(strategy, d, E0, d2, den, cost)
        E = E / math.sqrt(float(np.sum(E * E)))
        inliers = d2 <= thr2
        res = np.sqrt(d2)
        for a in (E, inliers, res):
            a.setflags(write=False)
        return EssentialEstimate(
            E=E, inliers=inliers, n_iterations=0, method=f"{strategy.name} refined",
            residuals=res, score=cost,
        )  # fmt: skip


Ransac = RobustEstimator


# --------------------------------------------------------------------------------------------
# OpenCV
# --------------------------------------------------------------------------------------------
class OpenCVEstimator:
    """``cv2.findEssentialMat`` on normalized points (``cameraMatrix = I``) behind the same call.

    Args:
        method: ``"ransac"`` (``cv2.RANSAC``, 5-point) or ``"magsac"`` (``cv2.USAC_MAGSAC``).
        threshold / threshold_px, focal_px: as in :class:`RobustEstimator` (normalized units,
            because ``K = I``).
        prob: confidence.
        max_iters: cap on RANSAC iterations.
        seed: accepted for a uniform call shape and ignored (OpenCV seeds each call itself).

    When OpenCV returns several stacked ``3 x 3`` candidates the one with the most Sampson
    inliers is kept; no result raises :class:`NoConsensusError`. ``n_iterations`` is -1
    (OpenCV does not report it).
    """

    min_points = 5

    def __init__(
        self,
        method: str = "ransac",
        threshold: float | None = None,
        *,
        threshold_px: float | None = None,
        focal_px: float | None = None,
        prob: float = 0.999,
        max_iters: int = 1000,
        seed: object = None,
    ) -> None:
        import cv2

        flags = {"ransac": cv2.RANSAC, "magsac": cv2.USAC_MAGSAC}
        if method not in flags:
            raise InvalidParameterError(f"method must be 'ransac' or 'magsac', got {method!r}")
        if not 0.0 < prob < 1.0 or max_iters < 1:
            raise InvalidParameterError(
                f"need 0 < prob < 1 and max_iters >= 1, got {prob}, {max_iters}"
            )
        self.method = method
        self._flag = flags[method]
        self.threshold = resolve_threshold(threshold, threshold_px, focal_px)
        self.prob = float(prob)
        self.max_iters = int(max_iters)

    def __call__(self, x1: ArrayLike, x2: ArrayLike) -> EssentialEstimate:
        """Estimate ``E`` with OpenCV; see the class docstring."""
        import cv2

        h1, h2 = as_correspondences(x1, x2, self.min_points, f"OpenCV {self.method}")
        p1 = np.ascontiguousarray(h1[:, :2])
        p2 = np.ascontiguousarray(h2[:, :2])
        name = "opencv" if self.method == "ransac" else "opencv_magsac"
        try:
            E, mask = cv2.findEssentialMat(
                p1, p2, np.eye(3), self._flag, self.prob, self.threshold, self.max_iters
            )
        except cv2.error as exc:  # pragma: no cover - depends on OpenCV internals
            raise NoConsensusError(f"{name}: cv2.findEssentialMat failed: {exc}") from exc
        if E is None or E.size == 0 or E.shape[0] % 3 != 0 or not np.all(np.isfinite(E)):
            raise NoConsensusError(
                f"{name}: cv2.findEssentialMat found no essential matrix for {h1.shape[0]} "
                "points; the correspondences may be mostly wrong or degenerate, or raise "
                "the threshold"
            )
        cands = normalize_essential(np.asarray(E, dtype=float).reshape(-1, 3, 3))
        d2 = sampson_error_sq(cands, h1, h2)
        thr2 = self.threshold**2
        if cands.shape[0] == 1 and mask is not None:
            k = 0
            inliers = np.asarray(mask).ravel().astype(bool)
        else:
            k = int(np.argmax(np.count_nonzero(d2 <= thr2, axis=1)))
            inliers = d2[k] <= thr2
        return EssentialEstimate(
            E=cands[k],
            inliers=inliers,
            n_iterations=-1,
            method=name,
            residuals=np.sqrt(d2[k]),
            score=float(np.minimum(d2[k], thr2).sum()),
        )


class LinearEstimator:
    """The normalized 8-point least squares on *all* correspondences, no rejection: how the
    paper's simulations estimate ``E`` (no outliers there), behind the same call.

    Args:
        threshold / threshold_px, focal_px: as in :class:`RobustEstimator`; only the reported
            ``score`` (MSAC cost) uses it: every correspondence is an inlier.
        seed: accepted for a uniform call shape and ignored (nothing is random).

    Raises (from ``__call__``): TooFewPointsError (fewer than 8), DegenerateInputError
    (NaN/inf, a rank-deficient system). One wrong match pulls the estimate: use it where the
    paper does, not on real images.
    """

    min_points = 8

    def __init__(
        self,
        threshold: float | None = None,
        *,
        threshold_px: float | None = None,
        focal_px: float | None = None,
        seed: object = None,
    ) -> None:
        self.threshold = resolve_threshold(threshold, threshold_px, focal_px)

    def needed_inliers(self, n: int, hypotheses: int) -> int:
        """Every correspondence counts: ``max(8, n)``."""
        return max(self.min_points, n)

    def __call__(self, x1: ArrayLike, x2: ArrayLike) -> EssentialEstimate:
        """``E`` by :func:`~epihome.estimation.linear.essential_8point` on all points."""
        h1, h2 = as_correspondences(x1, x2, self.min_points, "8point_lsq")
        E = essential_8point(h1, h2)
        d2 = sampson_error_sq(E[None], h1, h2)[0]
        return EssentialEstimate(
            E=E,
            inliers=np.ones(h1.shape[0], dtype=bool),
            n_iterations=1,
            method="8point_lsq",
            residuals=np.sqrt(d2),
            score=float(np.minimum(d2, self.threshold**2).sum()),
        )


def make_estimator(name: str, **kwargs: Any) -> RobustEstimator | OpenCVEstimator | LinearEstimator:
    """Estimator by name: ``"upright"``, ``"5point"``, ``"8point"``, ``"planar"``
    (:class:`RobustEstimator`), ``"opencv"`` (= OpenCV RANSAC), ``"opencv_magsac"`` or
    ``"8point_lsq"`` (:class:`LinearEstimator`, no rejection); ``kwargs`` go to the
    constructor."""
    if name in _STRATEGIES:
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
