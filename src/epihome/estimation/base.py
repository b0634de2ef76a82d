r"""Shared types and helpers of the essential-matrix estimators (docs/method.md section 6).

Convention: ``x2^T E x1 = 0`` for normalized homogeneous image points ``x = K^-1 (u, v, 1)``,
with ``E = [t]_x R`` for the relative pose ``X2 = R X1 + t`` (a point's coordinates in camera 2
from its coordinates in camera 1). Points are passed as ``(N, 2)`` normalized coordinates or
``(N, 3)`` homogeneous ones (rescaled here to a third coordinate of 1, so that distances are in
normalized image units, i.e. pixels divided by the focal length in pixels).

Sampson distance of a correspondence to ``E`` (first-order geometric distance in the joint
image space, in normalized image units)::

    d = |x2^T E x1| / sqrt((E x1)_1^2 + (E x1)_2^2 + (E^T x2)_1^2 + (E^T x2)_2^2)

The Sampson distance is computed in four places, each in the layout its callers need (the
same formula; results agree to rounding, not bit for bit): :func:`sampson_error_sq` for a stack
of matrices (the reference, behind :func:`sampson_distance`); :func:`sampson_weights` and
:func:`signed_sampson_residuals` for one matrix, row by row; the robust estimator's
:func:`~epihome.estimation.scoring.sampson_sq` (one or many hypotheses, float64 or float32,
from one preparation of the points); and the Levenberg-Marquardt's residuals with their
Jacobian (:mod:`epihome.estimation.refine`). The tests check each against
:func:`sampson_distance`.

Hartley normalization: ``T = [[s, 0, -s cx], [0, s, -s cy], [0, 0, 1]]`` with ``(cx, cy)`` the
centroid and ``s = sqrt(2) / mean distance to it``, so that ``T x`` has centroid 0 and mean
distance ``sqrt(2)``. A matrix ``F`` fitted to normalized points ``T2 x2, T1 x1`` maps back as
``E = T2^T F T1``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from epihome.errors import DegenerateInputError, InvalidParameterError, TooFewPointsError

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

# |third coordinate| below this: a homogeneous point at infinity, no normalized coordinates.
_MIN_W = 1e-12
# Points whose spread (largest centred singular value) is below this are "all identical".
_IDENTICAL_TOL = 1e-12
# Relative singular-value gap below which a design matrix counts as rank deficient.
RANK_TOL = 1e-9


@dataclass(frozen=True)
class EssentialEstimate:
    """Result of an essential-matrix estimator.

    Attributes:
        E: ``(3, 3)`` essential matrix, unit Frobenius norm, sign arbitrary
            (``x2^T E x1 = 0``).
        inliers: ``(N,)`` bool, the correspondences the estimate was fitted to / supported by.
        n_iterations: minimal samples drawn (robust estimators), 1 for a direct fit, -1 when
            the backend does not report it.
        method: name of the estimator (e.g. ``"upright"``, ``"8point"``, ``"opencv_magsac"``);
            ``"upright->8point"`` when a structured estimator fell back to the general model.
        residuals: ``(N,)`` Sampson distances of all correspondences to ``E`` (normalized
            image units), or None.
        score: the robust (truncated-quadratic / MSAC) cost of ``E`` if computed, else None.
        structure_ok: False when a structured solver found the data inconsistent with its
            structure (e.g. calibration error) and fell back to, or was beaten by, the general
            model; ``warnings`` then says why.
        warnings: human-readable notes about the estimate.
        R, t: the relative pose ``X2 = R X1 + t`` (``t`` unit, ``E`` proportional to
            ``[t]_x R``) when the estimator computed it (the manifold refinement does, with
            the cheirality of the inliers), else None: then
            :func:`~epihome.estimation.decompose_essential` gives it.
    """

    E: FloatArray
    inliers: BoolArray
    n_iterations: int
    method: str
    residuals: FloatArray | None = None
    score: float | None = None
    structure_ok: bool = True
    warnings: tuple[str, ...] = field(default_factory=tuple)
    R: FloatArray | None = None
    t: FloatArray | None = None

    def __post_init__(self) -> None:
        E = _frozen(self.E, float)
        if E.shape != (3, 3):
            raise InvalidParameterError(f"EssentialEstimate.E must be (3, 3), got {E.shape}")
        object.__setattr__(self, "E", E)
        object.__setattr__(self, "inliers", _frozen(self.inliers, bool))
        if self.residuals is not None:
            object.__setattr__(self, "residuals", _frozen(self.residuals, float))
        if (self.R is None) != (self.t is None):
            raise InvalidParameterError("EssentialEstimate: give both R and t, or neither")
        if self.R is not None:
            R, t = _frozen(self.R, float), _frozen(self.t, float)
            if R.shape != (3, 3) or t.shape != (3,):
                raise InvalidParameterError(
                    f"EssentialEstimate: R must be (3, 3) and t (3,), got {R.shape}, {t.shape}"
                )
            object.__setattr__(self, "R", R)
            object.__setattr__(self, "t", t)

    @property
    def n_inliers(self) -> int:
        """Number of inliers."""
        return int(np.count_nonzero(self.inliers))


def _frozen(a: ArrayLike, dtype: type) -> np.ndarray:
    """A read-only array: ``a`` itself if it already is one of ``dtype``, else a copy."""
    if isinstance(a, np.ndarray) and a.dtype == dtype and not a.flags.writeable:
        return a
    out = np.array(a, dtype=dtype, copy=True)
    out.setflags(write=False)
    return out


@runtime_checkable
class EssentialEstimator(Protocol):
    """Anything that maps correspondences to an :class:`EssentialEstimate`."""

    min_points: int

    def __call__(self, x1: ArrayLike, x2: ArrayLike) -> EssentialEstimate:
        """Estimate ``E`` with ``x2^T E x1 = 0`` from ``(N, 2)``/``(N, 3)`` normalized points."""
        ...


def as_homogeneous(x: ArrayLike, name: str = "x") -> FloatArray:
    """Validate image points and return them as ``(N, 3)`` homogeneous with third coordinate 1.

    Args:
        x: ``(N, 2)`` normalized coordinates or ``(N, 3)`` homogeneous points.
        name: the argument's name, used in error messages.

    Raises:
        InvalidParameterError: wrong shape.
        DegenerateInputError: NaN/inf entries, or a homogeneous point at infinity.
    """
    a = np.asarray(x, dtype=float)
    if a.ndim != 2 or a.shape[1] not in (2, 3):
        raise InvalidParameterError(
            f"{name} must have shape (N, 2) (normalized coordinates) or (N, 3) (homogeneous), "
            f"got {a.shape}; pass one point per row"
        )
    if not math.isfinite(float(np.abs(a).sum())):  # one reduction; locate only on failure
        bad = np.flatnonzero(~np.all(np.isfinite(a), axis=1))
        if bad.size:
            raise DegenerateInputError(
                f"{name} has non-finite (NaN/inf) entries in {bad.size} row(s), first at row "
                f"{int(bad[0])}: {a[bad[0]].tolist()}; drop those correspondences before "
                "estimating"
            )
    if a.shape[1] == 2:
        h = np.ones((a.shape[0], 3))
        h[:, :2] = a
        return h
    w = a[:, 2]
    if np.any(np.abs(w) < _MIN_W):
        i = int(np.flatnonzero(np.abs(w) < _MIN_W)[0])
        raise DegenerateInputError(
            f"{name} row {i} = {a[i].tolist()} has third coordinate ~0 (a point at infinity); "
            "image points must be x = K^-1 (u, v, 1)"
        )
    return a / w[:, None]


def as_correspondences(
    x1: ArrayLike, x2: ArrayLike, min_points: int, solver: str = "solver"
) -> tuple[FloatArray, FloatArray]:
    """Validate a pair of point arrays: same length, at least ``min_points``, not all identical.

    Returns both as ``(N, 3)`` homogeneous arrays with third coordinate 1.

    Raises:
        InvalidParameterError: shape problems or different lengths.
        TooFewPointsError: fewer than ``min_points`` correspondences.
        DegenerateInputError: NaN/inf, or all points of one image identical.
    """
    a1, a2 = np.asarray(x1, dtype=float), np.asarray(x2, dtype=float)
    if a1.ndim == 2 and a1.shape[1] == 2 and a1.shape == a2.shape:
        # fast path for (N, 2) pairs: one array for the finite test and the spread
        X = np.concatenate((a1, a2), axis=1)
        if not math.isfinite(float(np.abs(X).sum())):
            as_homogeneous(a1, "x1")  # raises with the row
            as_homogeneous(a2, "x2")
        h1 = np.ones((a1.shape[0], 3))
        h1[:, :2] = a1
        h2 = np.ones((a1.shape[0], 3))
        h2[:, :2] = a2
    else:
        h1 = as_homogeneous(a1, "x1")
        h2 = as_homogeneous(a2, "x2")
        if h1.shape[0] != h2.shape[0]:
            raise InvalidParameterError(
                f"x1 has {h1.shape[0]} points but x2 has {h2.shape[0]}; pass matched "
                "correspondences (row i of x1 matches row i of x2)"
            )
        X = np.concatenate((h1[:, :2], h2[:, :2]), axis=1)
    n = h1.shape[0]
    if n < min_points:
        raise TooFewPointsError(
            f"{solver} needs at least {min_points} correspondences, got {n}; "
            "track more points or use a solver with a smaller minimal set"
        )
    spread = (X.max(axis=0) - X.min(axis=0)).tolist()
    for k, (h, nm) in enumerate(((h1, "x1"), (h2, "x2"))):
        if max(spread[2 * k], spread[2 * k + 1]) <= _IDENTICAL_TOL:
            raise DegenerateInputError(
                f"all {n} points of {nm} are identical ({h[0, :2].tolist()}): they determine no "
                "essential matrix; check the feature matching"
            )
    return h1, h2


def normalize_essential(E: ArrayLike) -> FloatArray:
    """Scale one ``(3, 3)`` or a stack ``(..., 3, 3)`` of matrices to unit Frobenius norm."""
    a = np.asarray(E, dtype=float)
    n = np.sqrt(np.sum(a * a, axis=(-2, -1), keepdims=True))
    return a / np.where(n > 0, n, 1.0)


def sampson_error_sq(E: FloatArray, x1: FloatArray, x2: FloatArray) -> FloatArray:
    """Squared Sampson distances, ``(H, 3, 3)`` x ``(N, 3)`` -> ``(H, N)`` (no validation).

    ``x1``/``x2`` must be homogeneous with third coordinate 1. One matmul per term, no loops.
    """
    Ex1 = E @ x1.T  # (H, 3, N)
    Etx2 = np.swapaxes(E, -1, -2) @ x2.T  # (H, 3, N)
    num = np.sum(Ex1 * x2.T, axis=-2)  # (H, N) = x2^T E x1
    den = Ex1[..., 0, :] ** 2 + Ex1[..., 1, :] ** 2 + Etx2[..., 0, :] ** 2 + Etx2[..., 1, :] ** 2
    return num * num / np.maximum(den, 1e-300)


def _sampson_rows(E: FloatArray, x1: FloatArray, x2: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``E x1`` as rows ``(N, 3)`` and the squared gradient norms ``|grad|^2`` ``(N,)`` of one
    ``(3, 3)`` ``E`` (homogeneous points, no validation)."""
    Ex1 = x1 @ E.T
    Etx2 = x2 @ E
    return Ex1, Ex1[:, 0] ** 2 + Ex1[:, 1] ** 2 + Etx2[:, 0] ** 2 + Etx2[:, 1] ** 2


def sampson_weights(E: FloatArray, x1: FloatArray, x2: FloatArray) -> FloatArray:
    """``1 / |grad|`` of each correspondence for ``E`` (``(N,)``; homogeneous points).

    Weighting the algebraic residuals ``x2^T E x1`` by these turns a linear least-squares fit
    into one step of iteratively reweighted minimization of the Sampson error.
    """
    _, den = _sampson_rows(E, x1, x2)
    return 1.0 / np.sqrt(np.maximum(den, 1e-300))


def signed_sampson_residuals(E: FloatArray, x1: FloatArray, x2: FloatArray) -> FloatArray:
    """Signed Sampson residuals ``x2^T E x1 / |grad|`` ``(N,)`` of one ``(3, 3)`` ``E``
    (homogeneous points, no validation); their squares are :func:`sampson_error_sq`'s."""
    Ex1, den = _sampson_rows(E, x1, x2)
    a = np.einsum("ni,ni->n", Ex1, x2)
    return a / np.sqrt(np.maximum(den, 1e-300))


def sampson_distance(E: ArrayLike, x1: ArrayLike, x2: ArrayLike) -> FloatArray:
    r"""Sampson distance of each correspondence to each hypothesis.

    ``d = |x2^T E x1| / sqrt((E x1)_1^2 + (E x1)_2^2 + (E^T x2)_1^2 + (E^T x2)_2^2)`` in
    normalized image units (multiply by the focal length in pixels for pixels).

    Args:
        E: ``(3, 3)`` or a stack ``(H, 3, 3)``.
        x1, x2: ``(N, 2)`` or ``(N, 3)`` matched points.

    Returns:
        ``(N,)`` for one matrix, ``(H, N)`` for a stack.
    """
    Ea = np.asarray(E, dtype=float)
    if Ea.shape[-2:] != (3, 3) or Ea.ndim not in (2, 3):
        raise InvalidParameterError(f"E must be (3, 3) or (H, 3, 3), got {Ea.shape}")
    h1 = as_homogeneous(x1, "x1")
    h2 = as_homogeneous(x2, "x2")
    if h1.shape[0] != h2.shape[0]:
        raise InvalidParameterError(f"x1 has {h1.shape[0]} points but x2 has {h2.shape[0]}")
    d = np.sqrt(sampson_error_sq(Ea.reshape(-1, 3, 3), h1, h2))
    return d[0] if Ea.ndim == 2 else d


def hartley_normalization(x: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Hartley-normalize ``(N, 3)`` points (third coordinate 1).

    Returns ``(T x, T)`` with ``T`` as in the module docstring (centroid 0, mean distance
    ``sqrt(2)``).
    """
    xn, T = hartley_normalization_batch(x[None])
    return xn[0], T[0]


def _hartley_centre_scale(x: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Centroids ``c`` ``(S, 2)``, centred coordinates ``(S, n, 2)`` and scales ``s`` ``(S,)``
    (mean distance ``sqrt(2)`` after scaling) of a stack of point sets ``(S, n, 3)``."""
    inv_n = 1.0 / x.shape[-2]
    c = x[..., :2].sum(axis=-2) * inv_n  # (S, 2)
    d = x[..., :2] - c[..., None, :]
    mean_dist = np.sqrt(np.sum(d * d, axis=-1)).sum(axis=-1) * inv_n  # (S,)
    return c, d, np.sqrt(2.0) / np.maximum(mean_dist, 1e-300)


def hartley_matrix(x: FloatArray) -> FloatArray:
    """The ``T`` (3, 3) of :func:`hartley_normalization` for ``(N, 3)`` points, or the
    ``(S, 3, 3)`` of a stack ``(S, N, 3)``, without the normalized copy of the points."""
    c, _, s = _hartley_centre_scale(x if x.ndim == 3 else x[None])
    T = _hartley_transforms(c, s)
    return T if x.ndim == 3 else T[0]


def _hartley_transforms(c: FloatArray, s: FloatArray) -> FloatArray:
    """``T = [[s, 0, -s c_x], [0, s, -s c_y], [0, 0, 1]]`` ``(S, 3, 3)`` per centroid and scale."""
    T = np.zeros((s.shape[0], 3, 3))
    T[:, 0, 0] = T[:, 1, 1] = s
    T[:, :2, 2] = -s[:, None] * c
    T[:, 2, 2] = 1.0
    return T


def hartley_normalization_batch(x: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Hartley-normalize a stack of point sets ``(S, n, 3)`` -> ``((S, n, 3), T (S, 3, 3))``."""
    c, d, s = _hartley_centre_scale(x)
    T = _hartley_transforms(c, s)
    xn = np.empty_like(x)
    xn[..., :2] = d * s[:, None, None]
    xn[..., 2] = 1.0
    return xn, T


def lsq_null_vector(A: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Unit ``v`` minimizing ``|A v|`` and the singular values of ``A`` (descending, padded).

    ``A`` with fewer rows than columns is padded with zero rows, so that the last right
    singular vector is a null vector (a thin SVD would drop it).
    """
    r, c = A.shape
    if r < c:
        A = np.vstack((A, np.zeros((c - r, c))))
    _, s, Vt = np.linalg.svd(A, full_matrices=False)
    return Vt[-1], s


def sampson_refits(
    fit: Callable[..., FloatArray],
    project: Callable[[FloatArray], FloatArray],
    h1: FloatArray,
    h2: FloatArray,
    w: FloatArray | None,
    iterations: int,
) -> FloatArray:
    """A structured least-squares ``E``: ``project(fit(h1, h2, w))`` (``fit(h1, h2, weights,
    check=True)`` a weighted linear fit of the model, ``project`` onto its essential
    matrices), then ``iterations`` refits with the rows weighted by ``w_i / |grad_i|`` of the
    current estimate (iteratively reweighted least squares of the Sampson error); only the
    first fit checks the rank."""
    E = project(fit(h1, h2, w))
    for _ in range(iterations):
        ws = sampson_weights(E, h1, h2) * (1.0 if w is None else w)
        E = project(fit(h1, h2, ws, check=False))
    return E


def weighted_null_vector(
    A: FloatArray, weights: FloatArray | None, needed_rank: int, solver: str, check: bool = True
) -> FloatArray:
    """:func:`lsq_null_vector` of the design matrix ``A`` (one row per correspondence) with its
    rows scaled by ``weights``; with ``check``, :func:`check_rank` first."""
    if weights is not None:
        A = A * weights[:, None]
    v, s = lsq_null_vector(A)
    if check:
        check_rank(s, needed_rank, solver, A.shape[0])
    return v


def homogeneous_samples(x1: ArrayLike, x2: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """``(S, m, 3)`` homogeneous points of ``S`` minimal samples given as ``(S, m, 3)`` or
    ``(S, m, 2)``, or one sample ``(m, 3)`` / ``(m, 2)``. No validation (RANSAC hot path)."""
    a1 = np.asarray(x1, dtype=float)
    a2 = np.asarray(x2, dtype=float)
    if a1.ndim == 2:
        a1, a2 = a1[None], a2[None]
    if a1.shape[-1] == 2:
        a1 = np.concatenate((a1, np.ones((*a1.shape[:-1], 1))), axis=-1)
        a2 = np.concatenate((a2, np.ones((*a2.shape[:-1], 1))), axis=-1)
    return a1, a2


def check_rank(s: FloatArray, needed_rank: int, solver: str, n: int) -> None:
    """Raise :class:`DegenerateInputError` when singular values ``s`` have rank < needed_rank.

    ``s`` are the (descending) singular values of a solver's design matrix; the solution is
    unique up to scale only if its rank is (number of unknowns - 1).
    """
    if s.size < needed_rank or s[needed_rank - 1] <= RANK_TOL * s[0]:
        ratio = float(s[needed_rank - 1] / s[0]) if s.size >= needed_rank and s[0] > 0 else 0.0
        raise DegenerateInputError(
            f"{solver}: the {n} correspondences leave more than one essential matrix "
            f"(design-matrix singular value ratio s[{needed_rank - 1}]/s[0] = {ratio:.2e} <= "
            f"{RANK_TOL:g}): points collinear, coplanar with a camera centre, or repeated; "
            "use more, better spread points"
        )
