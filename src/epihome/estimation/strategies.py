r"""Solver strategies of the robust estimator: minimal hypotheses and weighted refits.

One class per solver of :class:`~epihome.estimation.RobustEstimator` (``upright``,
``planar``, ``8point``, ``5point``), each with

- ``prepare(d)``: the per-call tables of its minimal solver in the :class:`.CallData`;
- ``hypotheses(d, idx)``: the ``(9, H)`` hypotheses of a batch of minimal samples ``idx``;
- ``fit(d, mask, w)``: the weighted structured (or general) least-squares refit of local
  optimization on the points ``mask`` with weights ``w``, projected to the model (None when
  the system is rank deficient);
- ``m`` (sample size), ``lsq_min`` (fewest points of a refit), ``rank`` (rank of the model's
  linear system), ``lo_refines`` (LO is the manifold refinement itself) and ``lazy_rank``
  (the consensus set, not all points, decides rank deficiency).

:func:`rank_deficient` and :func:`degenerate_error` are the rank test and its error.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.linalg import lapack

from epihome.errors import DegenerateInputError
from epihome.estimation.base import (
    FloatArray,
    hartley_matrix,
    hartley_normalization,
    lsq_null_vector,
)
from epihome.estimation.fivepoint import essential_5point_batch
from epihome.estimation.linear import (
    design_matrix_8point,
    essential_8point_batch,
    project_to_essential,
)
from epihome.estimation.planar import (
    planar_design_matrix,
    planar_rows,
    project_planar,
    solve_planar_rows,
)
from epihome.estimation.scoring import CallData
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

SOLVERS = ("upright", "planar", "8point", "5point")


class _Strategy:
    """What the strategies share unless they say otherwise: LO is the weighted refits (the
    manifold LM, with ``final_refinement``, comes at the end), all points decide rank
    deficiency, and the minimal solver needs no per-call tables."""

    lo_refines = False
    lazy_rank = False

    def prepare(self, d: CallData) -> None:
        d.rows = None
        d.design = None


class UprightStrategy(_Strategy):
    name = "upright"
    lazy_rank = True  # rank deficiency detected from the LO normal matrix (no upfront test)
    m = 3
    lsq_min = 5
    rank = 5

    def prepare(self, d: CallData) -> None:
        d.rows, d.nodes = upright_prepare_cm(d.a9t)  # (3, 3, N), (3, 5, N)
        d.design = None

    def hypotheses(self, d: CallData, idx: np.ndarray) -> FloatArray:
        return solve_upright_cm(d.rows, d.nodes, idx.T, polish=False)[0]

    def fit(self, d: CallData, mask: np.ndarray, w: FloatArray) -> FloatArray | None:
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


class PlanarStrategy(_Strategy):
    name = "planar"
    m = 2
    lsq_min = 3
    rank = 3

    def prepare(self, d: CallData) -> None:
        d.rows = planar_rows(d.h1, d.h2)
        d.design = planar_design_matrix(d.h1, d.h2)

    def hypotheses(self, d: CallData, idx: np.ndarray) -> FloatArray:
        return solve_planar_rows(d.rows[idx])[0].reshape(-1, 9).T

    def fit(self, d: CallData, mask: np.ndarray, w: FloatArray) -> FloatArray | None:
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


class EightPointStrategy(_Strategy):
    name = "8point"
    m = 8
    lsq_min = 8
    rank = 8

    def hypotheses(self, d: CallData, idx: np.ndarray) -> FloatArray:
        return essential_8point_batch(d.h1[idx], d.h2[idx]).reshape(-1, 9).T

    def fit(self, d: CallData, mask: np.ndarray, w: FloatArray) -> FloatArray | None:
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


class FivePointStrategy(EightPointStrategy):
    """General motion from the five-point minimal solver (up to 10 hypotheses a sample). LO is
    the manifold refinement itself when ``final_refinement`` is on (as in PoseLib): measured
    as accurate as weighted 8-point refits followed by it, at half the time; without
    ``final_refinement`` the 8-point refits of :class:`EightPointStrategy`."""

    name = "5point"
    lo_refines = True
    m = 5
    # the minimal solver gives models even where the 8-point system of the consensus set is
    # rank deficient (e.g. every bearing nearly parallel): that set decides, as for upright
    lazy_rank = True

    def hypotheses(self, d: CallData, idx: np.ndarray) -> FloatArray:
        # hypotheses are scored, then LO and the manifold refinement polish the winner: the
        # solver's own Gauss-Newton polish (1e-4 -> 1e-14 on ill-conditioned eliminations)
        # is not needed here
        E, _ = essential_5point_batch(d.h1[idx], d.h2[idx], n_refine=0)
        return E.reshape(-1, 9).T


#: Solvers of a general (unstructured) essential matrix.
GENERAL = ("8point", "5point")
#: The manifold of each solver's non-linear refinement (final_refinement, estimation.refine).
MANIFOLD = {"8point": "general", "5point": "general", "upright": "upright", "planar": "planar"}

# orthonormal basis (9, 6) of the row-major entries of [[a, b, c], [d, 0, e], [-c, f, a]]
_UPRIGHT_BASIS = np.linalg.qr(upright_params_to_matrix(np.eye(6)).reshape(6, 9).T)[0]
_RANK_TOL2 = 1e-14  # relative eigenvalue of a rank-deficient normal matrix (rounding ~1e-16)
_KEEP = [np.array([j for j in range(9) if j != k]) for k in range(9)]
#: The strategy class of each solver name.
STRATEGIES: dict[str, Any] = {
    "upright": UprightStrategy,
    "planar": PlanarStrategy,
    "8point": EightPointStrategy,
    "5point": FivePointStrategy,
}


def degenerate_error(name: str, n: int, which: str) -> DegenerateInputError:
    """The error of rank-deficient correspondences (``which``: "all", "the 40 inlier")."""
    # a general E needs rank 8: points on one scene plane (exactly, without noise) leave rank 6
    plane = (
        ", or all on one scene plane (a homography explains them: check_plane)"
        if name in GENERAL
        else ""
    )
    return DegenerateInputError(
        f"{name} RANSAC: {which} correspondences (of {n}) are rank deficient for the model "
        f"(collinear points, points coplanar with a camera centre{plane}): E is not unique; "
        "use better spread points"
    )


def rank_deficient(strategy: Any, d: CallData) -> bool:
    """True if all correspondences together leave more than one E of the model."""
    r = strategy.rank
    if d.a9.shape[0] < r:
        return True
    if strategy.name in GENERAL:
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
