r"""Scoring unit of the robust estimator: Sampson distances of one or many hypotheses.

The squared Sampson distance (:func:`~epihome.estimation.base.sampson_distance`) is
``d^2 = a^2 / g`` with ``a = x2^T E x1 = <vec E, x2 (outer) x1>`` and
``g = (E x1)_1^2 + (E x1)_2^2 + (E^T x2)_1^2 + (E^T x2)_2^2``. Both are linear in ``E`` before
squaring, so one preparation of the points per call (:func:`prepare_data`: ``x1`` over ``x2``
transposed, ``(6, N)``, and the outer products, ``(9, N)``) serves every hypothesis:
:func:`sampson_sq` computes the four gradient entries of ``H`` hypotheses as one
``(4, H, 6) @ (6, N)`` product and their residuals as one ``(H, 9) @ (9, N)``.
:func:`score_one` runs it for one matrix in float64 (local optimization, final scores),
:func:`score_batch` for a stack of minimal hypotheses in float32 (ranking, reusing the
buffers of a :class:`Workspace`).

Thresholds are in normalized image units (:func:`resolve_threshold`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from epihome.errors import InvalidParameterError
from epihome.estimation.base import FloatArray

DEFAULT_FOCAL_PX = 640.0
DEFAULT_THRESHOLD = 1.0 / DEFAULT_FOCAL_PX  # one pixel of the reference 640 px camera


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


@dataclass
class CallData:
    """The correspondences of one estimator call, prepared for scoring, and the state the
    solver strategies keep during the call (:mod:`.strategies`)."""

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


def prepare_data(h1: FloatArray, h2: FloatArray) -> CallData:
    """:class:`CallData` of ``(N, 3)`` homogeneous points (third coordinate 1)."""
    x12t = np.concatenate((h1, h2), axis=1).T.copy()
    a9 = (h2[:, :, None] * h1[:, None, :]).reshape(-1, 9)
    a9t = a9.T.copy()
    return CallData(h1, h2, x12t, a9, a9t, x12t.astype(np.float32), a9t.astype(np.float32))


def gradient_rows(E9: np.ndarray) -> np.ndarray:
    """``(4, 6, H)`` (``(4, 6)`` for a ``(9,)`` input): the rows that map ``(x1, x2)`` to the
    gradient entries ``(E x1)_1, (E x1)_2, (E^T x2)_1, (E^T x2)_2`` of each hypothesis, from
    the row-major entries ``E9`` ``(9, H)`` (in ``E9``'s dtype)."""
    W = np.zeros((4, 6, *E9.shape[1:]), dtype=E9.dtype)
    W[0, :3] = E9[0:3]
    W[1, :3] = E9[3:6]
    W[2, 3:] = E9[0::3]
    W[3, 3:] = E9[1::3]
    return W


def sampson_sq(
    W: np.ndarray,
    e: np.ndarray,
    x12t: np.ndarray,
    a9t: np.ndarray,
    floor: float,
    G: np.ndarray | None = None,
    den: np.ndarray | None = None,
    d2: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Squared Sampson distances and squared gradient norms of one or ``H`` hypotheses.

    ``W``: :func:`gradient_rows`, ``(4, 6)`` or ``(4, H, 6)``; ``e``: the entries ``(9,)`` or
    ``(H, 9)``; ``x12t``, ``a9t``: :class:`CallData`'s (of the same dtype). Returns ``(d2,
    den)``, ``(N,)`` or ``(H, N)``, with ``den`` at least ``floor``. ``G`` (``(4, N)`` or
    ``(4, H, N)``), ``den`` and ``d2`` are optional output buffers.
    """
    G = np.matmul(W, x12t, out=G)
    np.multiply(G, G, out=G)
    den = np.add(G[0], G[1], out=den)
    den += G[2]
    den += G[3]
    np.maximum(den, floor, out=den)
    d2 = np.matmul(e, a9t, out=d2)
    np.multiply(d2, d2, out=d2)
    np.divide(d2, den, out=d2)
    return d2, den


def score_one(E: FloatArray, d: CallData) -> tuple[FloatArray, FloatArray]:
    """Squared Sampson distances and squared gradient norms ``(N,)`` of one ``(3, 3)`` E, in
    float64 (:func:`sampson_sq` with one ``(4, 6) @ (6, N)`` product)."""
    e = E.reshape(9)
    return sampson_sq(gradient_rows(e), e, d.x12t, d.a9t, 1e-300)


class Workspace:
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


def score_batch(
    E9: FloatArray, d: CallData, ws: Workspace, thr2: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Squared Sampson distances, squared gradient norms ``(H, N)`` and MSAC costs ``(H,)``.

    ``E9`` is ``(9, H)``: the row-major entries of ``H`` hypotheses as columns. Computed by
    :func:`sampson_sq` in float32 (ranking hypotheses needs ~1e-4 relative accuracy; local
    optimization rescores the winner in float64) with each hypothesis scaled to max-abs 1.
    The ``(H, N)`` arrays live in the workspace (views): copy what must outlive the next call.
    """
    H = E9.shape[1]
    n = d.x12t32.shape[1]
    E9 = (E9 / np.abs(E9).max(axis=0)).astype(np.float32)
    W = gradient_rows(E9).transpose(0, 2, 1)
    d2, den = sampson_sq(
        W, E9.T, d.x12t32, d.a9t32, 1e-30,
        ws.get("G", (4, H, n)), ws.get("den", (H, n)), ws.get("d2", (H, n)),
    )  # fmt: skip
    tmp = ws.get("tmp", (H, n))
    np.minimum(d2, np.float32(thr2), out=tmp)
    return d2, den, tmp.sum(axis=1, dtype=np.float64)


def msac_cost(d2: FloatArray, thr2: float) -> float:
    """The truncated-quadratic (MSAC) cost ``sum_i min(d_i^2, thr2)``."""
    return float(np.minimum(d2, thr2).sum())


class Scored(NamedTuple):
    """A model ``E`` with its squared Sampson distances ``d2``, squared gradient norms ``den``
    (:func:`score_one`) and MSAC cost: what local optimization takes and returns."""

    E: FloatArray
    d2: FloatArray
    den: FloatArray
    cost: float


def score_model(E: FloatArray, d: CallData, thr2: float) -> Scored:
    """``E`` scored in float64 (:func:`score_one`, :func:`msac_cost`)."""
    d2, den = score_one(E, d)
    return Scored(E, d2, den, msac_cost(d2, thr2))
