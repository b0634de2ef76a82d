r"""General essential matrix from five correspondences: the minimal 5-point solver.

Nister (2004), "An efficient solution to the five-point relative pose problem", IEEE PAMI
26(6): the ten cubic constraints of Stewenius, Engels and Nister (2006), "Recent developments
on direct relative orientation", ISPRS J. Photogramm. 60(4), eliminated with ``z`` hidden down
to one polynomial of degree 10.
Convention ``x2^T E x1 = 0``, ``E = [t]_x R``, ``X2 = R X1 + t`` (see :mod:`.base`).

1. Null space (Nister 2004). Each correspondence gives one linear equation
   ``(x2 (outer) x1) . e = 0`` in the 9 entries of ``E`` (row-major ``e``). Five generic
   correspondences leave a 4-dimensional null space; with ``X, Y, Z, W`` an orthonormal basis
   of it (the last four columns of ``Q`` in the complete QR factorization of the ``9 x 5``
   transposed matrix, one batched ``qr``)::

       E = x X + y Y + z Z + W                                          (scale fixed by W)

   A diagonal of that ``R`` with ``min |R_kk| <= RANK_TOL max |R_kk|`` (the rows are scaled
   to unit norm) means a larger null space (identical or collinear points, ...): such a
   sample gives no solution.

2. Cubic constraints (Nister 2004; Stewenius et al. 2006). ``E`` is essential iff::

       det(E) = 0,        2 E E^T E - trace(E E^T) E = 0                 (1 + 9 cubics)

   Substituting step 1 makes each a cubic polynomial in ``(x, y, z)``. Their coefficients over
   the 20 monomials of degree <= 3 in **grevlex** order with ``x > y > z``::

       x^3, x^2y, xy^2, y^3, x^2z, xyz, y^2z, xz^2, yz^2, z^3,          (columns 0..9)
       x^2, xy, y^2, xz, yz, z^2, x, y, z, 1                            (columns 10..19)

   form the ``10 x 20`` matrix ``M = [C | D]`` (row 0: the determinant, rows 1..9: the
   entries of the trace constraint). Here they are built by multiplying coefficient tensors
   (``E`` as a ``3 x 3`` matrix of linear forms in ``(x, y, z, 1)``) and summing the products
   into monomials with fixed 0/1 index tables built at import.

3. Elimination with ``z`` hidden (Nister 2004, sec. 3.2.2). Gauss-Jordan elimination of ``M``
   with its columns in the order ``x^3, y^3, x^2y, xy^2, x^2z, x^2, y^2z, y^2, xyz, xy`` (the
   ten eliminated monomials: ``C``) then ``xz^2, xz, x, yz^2, yz, y, z^3, z^2, z, 1`` (``D``):
   for generic data ``C`` is invertible and ``G = C^-1 D`` (one batched ``solve``) gives ten
   equations ``m_k + sum_j G_kj d_j = 0``. Those of ``x^2z`` and ``x^2`` (``<e>``, ``<f>``),
   ``y^2z`` and ``y^2`` (``<g>``, ``<h>``), ``xyz`` and ``xy`` (``<i>``, ``<j>``) combine into
   ``<k> = <e> - z <f>``, ``<l> = <g> - z <h>``, ``<m> = <i> - z <j>``: their leading monomials
   cancel and each is linear in ``(x, y, 1)`` with coefficients polynomial in ``z`` (degrees
   3, 3 and 4), ``B(z) (x, y, 1)^T = 0`` with ``B`` ``3 x 3``.

4. The degree-10 polynomial (Nister 2004). A solution needs ``det B(z) = 0``, a polynomial of
   degree 3 + 3 + 4 = 10 in ``z`` (the cofactor products of the coefficient arrays, summed into
   powers by fixed 0/1 tables built at import). Its roots are the eigenvalues of its
   companion matrix (one batched ``eigvals``; the action matrix of Stewenius et al. 2006 needs
   its eigenvectors too, about 50 % more per sample). For each real ``z``, ``(x, y, 1)`` is
   proportional to the cross product ``v`` of two rows of ``B(z)`` (the pair with the largest
   one), and ``c = (v_1, v_2, z v_3, v_3)`` gives ``E = c_1 X + c_2 Y + c_3 Z + c_4 W`` without
   dividing by ``v_3`` (a solution with a small ``W`` part stays finite). A sample whose
   polynomial has a zero leading coefficient (a root at infinity) gives no solution.

   Complex roots come in conjugate pairs and are dropped when ``|Im z| > imag_tol |z|``
   (default :data:`IMAG_TOL`); a pair within the tolerance (a nearly double real root split by
   rounding) is kept once, as the real part of its root with positive imaginary part.

5. Refinement (not in the papers; standard root polishing). ``C`` can be ill-conditioned,
   which leaves some solutions inaccurate: measured over 2000 general-motion samples, 1.6 %
   of the true solutions are worse than 1e-8 and 0.5 % worse than 1e-6 (at most ~1e-4).
   Each solution's coefficients ``c`` take :data:`N_REFINE` Gauss-Newton steps on the ten
   *raw* cubics of step 2 (homogeneous in ``c``, so solved in the affine chart that fixes the
   largest ``|c_a|`` at 1); an iterate is kept only if it lowers the residual. Four steps bring
   every solution of those 2000 samples to ~1e-14 (two steps leave two of the 9564 at 7e-10
   and 9e-5). A robust estimator scoring hypotheses at a pixel-level threshold does not need
   it.

Everything is batched over samples (and solutions): the per-call work is one QR, a few small
matmuls, one ``solve``, one ``eigvals`` and the element-wise refinement on stacks of matrices;
Python loops run only over the fixed monomial structure, at import.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from epihome.errors import DegenerateInputError, InvalidParameterError
from epihome.estimation.base import RANK_TOL, FloatArray

__all__ = ["IMAG_TOL", "MIN_POINTS", "N_REFINE", "essential_5point", "essential_5point_batch"]

MIN_POINTS = 5

# Relative |imaginary part| of a root of the degree-10 polynomial up to which it counts as real.
IMAG_TOL = 1e-8
# Gauss-Newton steps per solution (step 5 of the module docstring).
N_REFINE = 4


# --------------------------------------------------------------------------------------------
# fixed monomial structure (built once at import)
# --------------------------------------------------------------------------------------------
def _grevlex_monomials(max_deg: int) -> list[tuple[int, int, int]]:
    """Exponents ``(a, b, c)`` of ``x^a y^b z^c``, degree <= max_deg, grevlex (x > y > z),
    largest first: higher degree first, then the smaller power of z, then of y."""
    mons = [
        (d - b - c, b, c)
        for d in range(max_deg + 1)
        for c in range(d + 1)
        for b in range(d - c + 1)
    ]
    return sorted(mons, key=lambda m: (-sum(m), m[2], m[1]))


_MONOMIALS = _grevlex_monomials(3)  # 20: 10 cubic, then the 10 standard monomials b
_MON_INDEX = {m: i for i, m in enumerate(_MONOMIALS)}
_LINEAR = [(1, 0, 0), (0, 1, 0), (0, 0, 1), (0, 0, 0)]  # x, y, z, 1: the coefficient order of E


def _add(*ms: tuple[int, int, int]) -> tuple[int, int, int]:
    return (sum(m[0] for m in ms), sum(m[1] for m in ms), sum(m[2] for m in ms))


# (linear a) * (linear c) -> standard monomial (index into b = _MONOMIALS[10:])
_P2 = np.zeros((4, 4, 10))
for _a, _ma in enumerate(_LINEAR):
    for _c, _mc in enumerate(_LINEAR):
        _P2[_a, _c, _MON_INDEX[_add(_ma, _mc)] - 10] = 1.0
_P2 = _P2.reshape(16, 10)
# (standard monomial m of degree <= 2) * (linear d) -> monomial of degree <= 3
_P21 = np.zeros((10, 4, 20))
for _m, _mm in enumerate(_MONOMIALS[10:]):
    for _d, _md in enumerate(_LINEAR):
        _P21[_m, _d, _MON_INDEX[_add(_mm, _md)]] = 1.0
_P21 = _P21.reshape(40, 20)

# Elimination order (step 3 of the module docstring): the ten eliminated monomials, then the
# ten that remain, as (x, y, z) exponents.
_ELIM = np.array(
    [_MON_INDEX[m] for m in [(3, 0, 0), (0, 3, 0), (2, 1, 0), (1, 2, 0), (2, 0, 1), (2, 0, 0),
                             (0, 2, 1), (0, 2, 0), (1, 1, 1), (1, 1, 0)]]
)  # fmt: skip
_REST = np.array(
    [_MON_INDEX[m] for m in [(1, 0, 2), (1, 0, 1), (1, 0, 0), (0, 1, 2), (0, 1, 1), (0, 1, 0),
                             (0, 0, 3), (0, 0, 2), (0, 0, 1), (0, 0, 0)]]
)  # fmt: skip
# B(z) from the rows (e, g, i) and (f, h, j) of G: entry (row, column) of <e> - z <f> as the
# coefficients of z^4 .. z^0; the remaining monomials group as x (z^2, z, 1), y (z^2, z, 1) and
# 1 (z^3, z^2, z, 1).
_B_FROM_G = np.zeros((2, 10, 3, 5))
for _col, _ks in enumerate(([0, 1, 2], [3, 4, 5], [6, 7, 8, 9])):
    for _q, _k in enumerate(_ks):
        _B_FROM_G[0, _k, _col, 5 - len(_ks) + _q] = 1.0  # <e>
        _B_FROM_G[1, _k, _col, 4 - len(_ks) + _q] = -1.0  # -z <f>
_B_FROM_G = _B_FROM_G.reshape(20, 15)
# products of coefficient arrays (highest power first): (5) x (5) -> 9, (3 x 5) x (3 x 9) -> 13
_CONV55 = np.zeros((5, 5, 9))
_CONV59 = np.zeros((3, 5, 9, 13))
for _i in range(5):
    for _j in range(9):
        if _j < 5:
            _CONV55[_i, _j, _i + _j] = 1.0
        _CONV59[:, _i, _j, _i + _j] = 1.0
_CONV55 = _CONV55.reshape(25, 9)
_CONV59 = _CONV59.reshape(135, 13)
_PAIR_A = np.array([0, 0, 1])  # the row pairs of B(z) whose cross products are tried
_PAIR_B = np.array([1, 2, 2])
_COMPANION_SUB = (np.arange(1, 10), np.arange(9))

# Refinement (homogeneous coefficients c = (x, y, z, w), w that of W): column k of M is the
# monomial c[i] c[j] c[l] (_HOM[k]), so dF/dc_a = sum_k M[:, k] d(mono_k)/dc_a with each
# derivative a quadratic monomial c[p] c[q] (_QUAD) times an integer: dF/dc = (M @ _DJAC) quad(c).
_HOM = np.array(
    [[0] * m[0] + [1] * m[1] + [2] * m[2] + [3] * (3 - sum(m)) for m in _MONOMIALS]
)  # (20, 3)
_QUAD = [(p, q) for p in range(4) for q in range(p, 4)]
_QUAD_P = np.array([p for p, _ in _QUAD])
_QUAD_Q = np.array([q for _, q in _QUAD])
_DJAC = np.zeros((20, 4, 10))
for _k, _f in enumerate(_HOM.tolist()):
    for _p in range(3):
        _DJAC[_k, _f[_p], _QUAD.index(tuple(sorted(_f[:_p] + _f[_p + 1 :])))] += 1.0
_DJAC = _DJAC.reshape(20, 40)
_OTHERS = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]])

# Levi-Civita index pairs for the cofactor row (E_1 x E_2): cof_j = E1_k E2_l - E1_l E2_k
_CYC_K = np.array([1, 2, 0])
_CYC_L = np.array([2, 0, 1])


def _constraint_matrix(N: FloatArray) -> FloatArray:
    """``M`` ``(B, 10, 20)`` of the ten cubics for null-space bases ``N`` ``(B, 4, 9)``."""
    B = N.shape[0]
    Ec = N.reshape(B, 4, 3, 3).transpose(0, 2, 3, 1)  # (B, i, j, a): coefficient of lin a
    # E E^T: Q[b, i, k, m] (quadratic); one batched matmul over rows (i, a) x (k, c).
    Er = Ec.transpose(0, 1, 3, 2).reshape(B, 12, 3)
    EEt = (Er @ Er.transpose(0, 2, 1)).reshape(B, 3, 4, 3, 4).transpose(0, 1, 3, 2, 4)
    Q = EEt.reshape(B, 3, 3, 16) @ _P2  # (B, 3, 3, 10)
    tr = Q[:, 0, 0] + Q[:, 1, 1] + Q[:, 2, 2]  # (B, 10)
    # 2 (E E^T) E - tr(E E^T) E as (B, i, l, m, d), then monomials
    QE = (Q.transpose(0, 1, 3, 2).reshape(B, 30, 3) @ Ec.reshape(B, 3, 12)).reshape(B, 3, 10, 3, 4)
    T = 2.0 * QE.transpose(0, 1, 3, 2, 4) - tr[:, None, None, :, None] * Ec[:, :, :, None, :]
    M = np.empty((B, 10, 20))
    M[:, 1:] = T.reshape(B, 9, 40) @ _P21
    # det E = E_0 . (E_1 x E_2)
    E1 = Ec[:, 1]
    E2 = Ec[:, 2]
    cof = (
        E1[:, _CYC_K, :, None] * E2[:, _CYC_L, None, :]
        - E1[:, _CYC_L, :, None] * E2[:, _CYC_K, None, :]
    ).reshape(B, 3, 16) @ _P2  # (B, j, m)
    M[:, 0] = (cof.transpose(0, 2, 1) @ Ec[:, 0]).reshape(B, 40) @ _P21
    return M


# --------------------------------------------------------------------------------------------
# solver
# --------------------------------------------------------------------------------------------
def _as_batch(x: ArrayLike, name: str) -> FloatArray:
    a = np.asarray(x, dtype=float)
    if a.ndim != 3 or a.shape[1] != MIN_POINTS or a.shape[2] not in (2, 3):
        raise InvalidParameterError(
            f"{name} must have shape (B, 5, 2) (normalized coordinates) or (B, 5, 3) "
            f"(homogeneous), got {a.shape}; stack the 5-point samples along the first axis"
        )
    if a.shape[2] == 2:
        h = np.ones((*a.shape[:2], 3))
        h[..., :2] = a
        return h
    return a


def _null_spaces(x1: FloatArray, x2: FloatArray) -> tuple[FloatArray, np.ndarray]:
    """Bases ``(B, 4, 9)`` of the null spaces and a ``(B,)`` bool mask of rank-5 samples.

    The basis is the last four columns of the complete QR factorization of the ``9 x 5``
    matrix ``A^T`` (orthonormal, like the SVD's, at a sixth of its cost). The rank test reads
    the diagonal of its ``R``: a row of ``A`` in the span of the earlier ones gives a zero
    ``R_kk``, and ``s_min(A) <= min_k |R_kk|``.
    """
    A = (x2[..., :, None] * x1[..., None, :]).reshape(x1.shape[0], MIN_POINTS, 9)
    # unit rows (|x2 (outer) x1| = |x1| |x2|): the rank test does not depend on the scale of
    # homogeneous points; a zero point gives NaN and is caught with the non-finite ones
    with np.errstate(all="ignore"):
        A = A / np.sqrt(np.einsum("bik,bik->bi", A, A))[..., None]
    finite = np.isfinite(A).all(axis=(1, 2))
    if not finite.all():  # a NaN would make the batched QR fail for every sample
        A = np.where(finite[:, None, None], A, 0.0)
    Q, Rq = np.linalg.qr(np.swapaxes(A, 1, 2), mode="complete")  # (B, 9, 9), (B, 9, 5)
    d = np.abs(np.diagonal(Rq, axis1=1, axis2=2))  # (B, 5); rows of A are unit: max ~ 1
    ok = finite & (d.min(axis=1) > RANK_TOL * d.max(axis=1))
    return np.swapaxes(Q[:, :, MIN_POINTS:], 1, 2), ok


def _solve_batch(C: FloatArray, D: FloatArray) -> tuple[FloatArray, np.ndarray]:
    """``C^-1 D`` per sample and a mask of the samples where it exists (and is finite)."""
    ok = np.ones(C.shape[0], dtype=bool)
    try:
        G = np.linalg.solve(C, D)
    except np.linalg.LinAlgError:  # an exactly singular C somewhere: drop those, solve again
        det = np.linalg.det(C)
        ok = np.isfinite(det) & (det != 0.0)
        G = np.linalg.solve(np.where(ok[:, None, None], C, np.eye(C.shape[-1])), D)
    ok &= np.isfinite(G).all(axis=(1, 2))
    return G, ok


def _eigvals_batch(A: FloatArray) -> tuple[np.ndarray, np.ndarray]:
    """``np.linalg.eigvals`` of a stack, and a mask of the matrices where it converged.

    QR iterations that do not converge raise for the whole stack; then the stack is bisected
    (a rare path: O(log B) calls per failing matrix), so one bad sample cannot sink a batch.
    """
    try:
        return np.linalg.eigvals(A), np.ones(A.shape[0], dtype=bool)
    except np.linalg.LinAlgError:
        if A.shape[0] == 1:
            return np.zeros((1, A.shape[-1]), complex), np.zeros(1, bool)
        h = A.shape[0] // 2
        (w0, ok0), (w1, ok1) = _eigvals_batch(A[:h]), _eigvals_batch(A[h:])
        return np.concatenate((w0, w1)), np.concatenate((ok0, ok1))


def _hidden_z(G: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``B(z)`` ``(S, 3, 3, 5)`` (coefficients of ``z^4 .. z^0``) and the companion matrices
    ``(S, 10, 10)`` of ``det B(z)`` from the eliminated ``G`` (steps 3-4 of the module
    docstring); a zero leading coefficient gives a non-finite first row."""
    S = G.shape[0]
    Bz = (G[:, 4:].reshape(S, 3, 20) @ _B_FROM_G).reshape(S, 3, 3, 5)  # rows e-f, g-h, i-j
    B1, B2 = Bz[:, 1], Bz[:, 2]
    cof = (
        B1[:, _CYC_K, :, None] * B2[:, _CYC_L, None, :]
        - B1[:, _CYC_L, :, None] * B2[:, _CYC_K, None, :]
    ).reshape(S, 3, 25) @ _CONV55  # (S, 3, 9): the cofactors of row 0
    poly = ((Bz[:, 0, :, :, None] * cof[:, :, None, :]).reshape(S, 135) @ _CONV59)[:, 2:]
    Cm = np.zeros((S, 10, 10))
    Cm[:, 0] = -poly[:, 1:] / poly[:, :1]  # (the powers 12 and 11 are exactly zero)
    Cm[:, _COMPANION_SUB[0], _COMPANION_SUB[1]] = 1.0
    return Bz, Cm


def _back_substitute(Bz: FloatArray, z: FloatArray) -> FloatArray:
    """``c = (v_1, v_2, z v_3, v_3)`` ``(M, 4)`` at the real roots ``z`` ``(M,)`` of each one's
    ``B(z)`` ``(M, 3, 3, 5)``: ``v`` the largest cross product of two rows of ``B(z)``."""
    Bv = Bz[..., 0]
    for q in range(1, 5):  # Horner
        Bv = Bv * z[:, None, None] + Bz[..., q]
    P1 = Bv[:, _PAIR_A]
    P2 = Bv[:, _PAIR_B]
    cr = P1[..., _CYC_K] * P2[..., _CYC_L] - P1[..., _CYC_L] * P2[..., _CYC_K]  # (M, 3, 3)
    v = cr[np.arange(z.shape[0]), np.argmax(np.einsum("mpi,mpi->mp", cr, cr), axis=1)]
    return np.stack((v[:, 0], v[:, 1], z * v[:, 2], v[:, 2]), axis=1)


def _refine(c: FloatArray, Jc: FloatArray, n_iter: int) -> FloatArray:
    """Gauss-Newton on the ten cubics ``F(c)`` in the homogeneous coefficients ``c`` ``(m, 4)``.

    ``Jc`` ``(m, 40, 10)`` maps the quadratic monomials of ``c`` to the Jacobian ``dF/dc``
    (rows ``(equation, coefficient)``), built from the raw rows of ``M``, not the eliminated
    ones: this removes the error of an ill-conditioned elimination (``cond C`` reaches ~1e7 on
    random data). The cubics are homogeneous (``F = J c / 3``), so each solution is refined in
    the affine chart where its largest coefficient is fixed at 1 (3 unknowns, 3 x 3 normal
    equations solved by the adjugate). The iterate with the smallest scale-free residual
    ``|F|^2 / |c|^6`` is returned (a failed step changes nothing).
    """
    m = c.shape[0]
    rows = np.arange(m)
    a = np.argmax(np.abs(c), axis=1)
    c = c / c[rows, a][:, None]
    oth = _OTHERS[a]  # (m, 3): the free coordinates of each chart
    best, best_f2 = c, np.full(m, np.inf)
    for it in range(n_iter + 1):
        J = (Jc @ (c[:, _QUAD_P] * c[:, _QUAD_Q])[:, :, None]).reshape(m, 10, 4)
        F = (J @ c[:, :, None])[:, :, 0] / 3.0  # Euler: J c = 3 F
        n2 = np.einsum("ma,ma->m", c, c)
        f2 = np.einsum("mi,mi->m", F, F) / (n2 * n2 * n2)
        better = f2 < best_f2  # NaN (from a singular step) compares False
        best = np.where(better[:, None], c, best)
        best_f2 = np.where(better, f2, best_f2)
        if it == n_iter:
            break
        H4 = np.swapaxes(J, 1, 2) @ J
        H = H4[rows[:, None, None], oth[:, :, None], oth[:, None, :]]  # (m, 3, 3)
        g = np.einsum("mia,mi->ma", J, F)[rows[:, None], oth]
        h0, h1, h2 = H[:, 0], H[:, 1], H[:, 2]
        adj = np.stack((np.cross(h1, h2), np.cross(h2, h0), np.cross(h0, h1)), axis=1)
        det = np.einsum("ma,ma->m", h0, adj[:, 0])
        c = c.copy()
        c[rows[:, None], oth] -= np.einsum("mab,mb->ma", adj, g) / det[:, None]
    return best


def essential_5point_batch(
    x1: ArrayLike, x2: ArrayLike, imag_tol: float = IMAG_TOL, n_refine: int = N_REFINE
) -> tuple[FloatArray, np.ndarray]:
    """Every real essential matrix through each of ``B`` five-point samples (vectorized).

    Args:
        x1, x2: ``(B, 5, 3)`` homogeneous normalized points ``x = K^-1 (u, v, 1)`` (any
            non-zero scale per point: the constraint is homogeneous) or ``(B, 5, 2)``
            normalized coordinates; ``x2^T E x1 = 0``.
        imag_tol: roots ``z`` of the degree-10 polynomial with ``|Im z| > imag_tol * |z|``
            are complex solutions and dropped.
        n_refine: Gauss-Newton steps on the ten cubics per solution (0: the back-substituted
            roots, ~1e-4 at worst; the default 4 brings every measured solution to ~1e-14).

    Returns:
        ``(E, sample_of)``: ``E`` ``(M, 3, 3)`` unit Frobenius norm (sign arbitrary), at most
        10 per sample, grouped by sample in increasing order; ``sample_of`` ``(M,)`` the index
        of the sample each came from. Degenerate samples (non-finite, identical or collinear
        points: null space larger than 4; or a singular elimination) give no solution and
        raise nothing.

    Raises:
        InvalidParameterError: shapes other than ``(B, 5, 2)`` / ``(B, 5, 3)``, or different
            numbers of samples in ``x1`` and ``x2`` (one may be ``(B, 5, 2)``, the other
            ``(B, 5, 3)``).
    """
    h1 = _as_batch(x1, "x1")
    h2 = _as_batch(x2, "x2")
    if h1.shape != h2.shape:
        raise InvalidParameterError(
            f"x1 has shape {np.shape(x1)} but x2 has {np.shape(x2)}; pass matched samples "
            "(x1[s, i] matches x2[s, i])"
        )
    if h1.shape[0] == 0:
        return np.zeros((0, 3, 3)), np.zeros(0, dtype=np.intp)
    N, ok = _null_spaces(h1, h2)
    idx = np.flatnonzero(ok)
    N = N[idx]
    with np.errstate(all="ignore"):
        M = _constraint_matrix(N)
        G, ok = _solve_batch(M[:, :, _ELIM], M[:, :, _REST])
        Bz, Cm = _hidden_z(G)
        ok &= np.isfinite(Cm[:, 0]).all(axis=1)
        idx, N, Bz = idx[ok], N[ok], Bz[ok]
        w, conv = _eigvals_batch(Cm[ok])  # (S, 10)
        im = w.imag
        keep = (im == 0.0) | ((im > 0.0) & (im <= imag_tol * np.abs(w)))
        keep &= conv[:, None]
        si, ki = np.nonzero(keep)  # row-major: grouped by sample
        h = _back_substitute(Bz[si], w[si, ki].real)  # (M, 4): s (x, y, z, 1)
    if n_refine > 0:  # (the Jacobian tables cost a fifth of a call: not built for 0 steps)
        with np.errstate(all="ignore"):
            h = _refine(h, (M[ok] @ _DJAC).reshape(-1, 40, 10)[si], n_refine)
    E = (h[:, None, :] @ N[si])[:, 0]
    n = np.sqrt(np.einsum("mk,mk->m", E, E))
    good = np.isfinite(n) & (n > 0)
    E = E[good] / n[good, None]
    return E.reshape(-1, 3, 3), idx[si[good]]


def essential_5point(
    x1: ArrayLike, x2: ArrayLike, imag_tol: float = IMAG_TOL, n_refine: int = N_REFINE
) -> FloatArray:
    """Every real essential matrix through exactly five correspondences.

    Args:
        x1, x2: ``(5, 2)`` normalized coordinates or ``(5, 3)`` homogeneous points,
            ``x2^T E x1 = 0``.
        imag_tol, n_refine: see :func:`essential_5point_batch`.

    Returns:
        ``(M, 3, 3)`` unit-norm essential matrices, ``0 <= M <= 10`` (sign arbitrary).

    Raises:
        InvalidParameterError: a shape other than ``(5, 2)`` / ``(5, 3)``.
        DegenerateInputError: non-finite, identical or collinear points (the 5 x 9 epipolar
            system has rank < 5, so ``E`` is not determined up to finitely many solutions).
    """
    a1 = np.asarray(x1, dtype=float)
    a2 = np.asarray(x2, dtype=float)
    for a, name in ((a1, "x1"), (a2, "x2")):
        if a.shape not in ((5, 2), (5, 3)):
            raise InvalidParameterError(
                f"{name} must have shape (5, 2) or (5, 3) (one sample of exactly 5 points), "
                f"got {a.shape}; use essential_5point_batch for (B, 5, .) stacks or a robust "
                "estimator for more points"
            )
    h1, h2 = _as_batch(a1[None], "x1"), _as_batch(a2[None], "x2")
    _, ok = _null_spaces(h1, h2)
    if not ok[0]:
        raise DegenerateInputError(
            "the 5 correspondences leave more than a 4-dimensional space of matrices (epipolar "
            f"system of rank < 5, QR diagonal ratio <= {RANK_TOL:g}): points non-finite, "
            "identical or collinear; draw a better spread sample"
        )
    E, _ = essential_5point_batch(h1, h2, imag_tol, n_refine)
    return E
