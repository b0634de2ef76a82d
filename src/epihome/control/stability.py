r"""Stability certificates of the polar law, functions of the gains alone
(docs/method.md section 4).

Write ``c = k_alpha - k_phi - k_rho``.

*Local exponential stability* iff ``c > 0``. The linearization about the target is::

    A = [[-k_rho,          0,     0],
         [     0, k_rho - k_alpha, k_phi],
         [     0,     -k_alpha,    k_phi]]

    det(lambda I - A) = (lambda + k_rho) (lambda^2 + c lambda + k_rho k_phi)

*Global asymptotic stability*: with ``P`` solving ``A^T P + P A = -I`` (closed form below, with
``D = 2 k_phi k_rho c``)::

    P11 = 1 / (2 k_rho)
    P22 = (k_phi^2 + k_phi k_rho + k_alpha^2) / D
    P23 = P32 = (-k_phi^2 + k_alpha k_rho - k_alpha^2) / D
    P33 = (k_phi^2 + k_phi k_rho + (k_alpha - k_rho)^2) / D

    lambda_max(P) = (N1 + sqrt(N1 (N1 - 4 k_rho k_phi))) / (4 k_rho k_phi c),
    N1 = c^2 + (k_alpha + k_phi)^2

the certificate holds if ``2 M lambda_max(P) < 1`` with ``M = k_rho^2 (1 + 2/(3 pi))^2``.

*Under an unknown scale of rho* (the law uses ``rho / rho0``): holds if
``2 k_rho^2 N0 lambda_max(P) < 1`` with
``N0 = max{((3 pi + 2)/(3 pi - 2))^2, (1 - 1/rho0)^2}``.

The reported *margin* of a certificate is ``1 - (left side)``: positive means certified. These
are sufficient conditions: a gain set that fails one is not proven unstable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import solve_continuous_lyapunov

from epihome.control.law import Gains
from epihome.errors import InvalidParameterError

#: ``(1 + 2/(3 pi))^2``: the bound on the non-linear remainder of the closed loop.
GLOBAL_FACTOR = (1.0 + 2.0 / (3.0 * math.pi)) ** 2
#: ``((3 pi + 2)/(3 pi - 2))^2 = (1 + 4/(3 pi - 2))^2``: the rho0-independent term of ``N0``.
SCALED_FACTOR = ((3.0 * math.pi + 2.0) / (3.0 * math.pi - 2.0)) ** 2
#: Below this rho0 the ``(1 - 1/rho0)^2`` term of ``N0`` governs.
RHO0_GOVERNING = (3.0 * math.pi - 2.0) / (6.0 * math.pi)


def linearization(gains: Gains) -> NDArray:
    """The Jacobian ``A`` of the closed loop at the target (alpha* = 0)."""
    kr, kp, ka = gains.k_rho, gains.k_phi, gains.k_alpha
    return np.array([[-kr, 0.0, 0.0], [0.0, kr - ka, kp], [0.0, -ka, kp]])


def characteristic_roots(gains: Gains) -> NDArray:
    """Roots of ``(lambda + k_rho)(lambda^2 + c lambda + k_rho k_phi)``, sorted by real part."""
    c = gains.k_alpha - gains.k_phi - gains.k_rho
    quad = np.roots([1.0, c, gains.k_rho * gains.k_phi]).astype(complex)
    roots = np.concatenate([[complex(-gains.k_rho)], quad])
    return roots[np.lexsort((roots.imag, roots.real))]


def lyapunov_P_closed_form(gains: Gains) -> NDArray:
    """``P`` with ``A^T P + P A = -I`` in closed form (needs ``c > 0``; else raises)."""
    kr, kp, ka = gains.k_rho, gains.k_phi, gains.k_alpha
    c = ka - kp - kr
    if c <= 0:
        raise InvalidParameterError(
            f"P exists only when k_alpha - k_phi - k_rho > 0 (A Hurwitz); got {c:.6g}"
        )
    D = 2.0 * kp * kr * c
    p23 = (-(kp**2) + ka * kr - ka**2) / D
    return np.array(
        [
            [1.0 / (2.0 * kr), 0.0, 0.0],
            [0.0, (kp**2 + kp * kr + ka**2) / D, p23],
            [0.0, p23, (kp**2 + kp * kr + (ka - kr) ** 2) / D],
        ]
    )


def lyapunov_P_numeric(gains: Gains) -> NDArray:
    """``P`` with ``A^T P + P A = -I`` from SciPy's Lyapunov solver."""
    A = linearization(gains)
    return solve_continuous_lyapunov(A.T, -np.eye(3))


def lambda_max_closed_form(gains: Gains) -> float:
    """``lambda_max(P)`` from the closed form of docs/method.md section 4."""
    kr, kp, ka = gains.k_rho, gains.k_phi, gains.k_alpha
    c = ka - kp - kr
    n1 = c**2 + (ka + kp) ** 2
    return (n1 + math.sqrt(n1 * (n1 - 4.0 * kr * kp))) / (4.0 * kr * kp * c)


@dataclass(frozen=True)
class Certificate:
    """One sufficient condition: whether it holds, and its margin ``1 - left side``.

    ``quantity`` names the figure the condition compares, by its equation: ``"k_alpha - k_phi
    - k_rho"`` (local, ``> 0``), ``"left side of (57)"`` (global, ``< 1``), ``"left side of
    (58)"`` (unknown scale, ``< 1``); ``value`` is that figure."""

    name: str
    holds: bool
    margin: float
    condition: str
    quantity: str = "left side"

    @property
    def left_side(self) -> float:
        """``1 - margin``: the left-hand side of the condition as the paper prints it (its
        (57) and (58) for the global and the scaled certificates; ``< 1`` holds). The local
        condition has none (NaN): its figure is ``k_alpha - k_phi - k_rho`` (:attr:`value`)."""
        return math.nan if self.name == LOCAL else 1.0 - self.margin

    @property
    def value(self) -> float:
        """The figure named by :attr:`quantity`."""
        return self.margin if self.name == LOCAL else self.left_side

    def as_dict(self) -> dict:
        return {
            "holds": self.holds,
            "margin": _finite_or_none(self.margin),
            "left_side": _finite_or_none(self.left_side),
            "quantity": self.quantity,
            "value": _finite_or_none(self.value),
            "condition": self.condition,
        }


LOCAL = "local exponential"
#: The two Lyapunov certificates, each ``left side < 1``: (name, condition, quantity).
_GLOBAL = (
    "global asymptotic",
    "2 k_rho^2 (1 + 2/(3 pi))^2 lambda_max(P) < 1",
    "left side of (57)",
)
_SCALED = (
    "global under unknown rho scale",
    "2 k_rho^2 max{((3pi+2)/(3pi-2))^2, (1 - 1/rho0)^2} lambda_max(P) < 1",
    "left side of (58)",
)


def _below_one(
    spec: tuple[str, str, str], left_side: float, condition: str | None = None
) -> Certificate:
    """The certificate ``spec`` at ``left_side`` (NaN when it does not apply, ``condition``
    then saying why): it holds if ``left_side < 1``, with margin ``1 - left_side``."""
    name, cond, quantity = spec
    return Certificate(name, bool(left_side < 1.0), 1.0 - left_side, condition or cond, quantity)


@dataclass(frozen=True)
class StabilityReport:
    """All three certificates for one gain triple, plus what they are computed from."""

    gains: Gains
    local: Certificate
    global_: Certificate
    scaled: Certificate
    eigenvalues: NDArray
    P: NDArray | None
    lambda_max_P: float | None
    rho0_interval: tuple[float, float] | None
    rho0: float | None = None
    notes: list[str] = field(default_factory=list)

    def as_dict(self) -> dict:
        """JSON-ready dict (keys ``local``, ``global``, ``scaled``, ``lambda_max_P``, ``P``,
        ``eigenvalues``, ``rho0_interval``)."""
        return {
            "gains": {
                "k_rho": self.gains.k_rho,
                "k_phi": self.gains.k_phi,
                "k_alpha": self.gains.k_alpha,
            },
            "local": self.local.as_dict(),
            "global": self.global_.as_dict(),
            "scaled": self.scaled.as_dict(),
            "lambda_max_P": self.lambda_max_P,
            "P": None if self.P is None else self.P.tolist(),
            "eigenvalues": [{"re": float(z.real), "im": float(z.imag)} for z in self.eigenvalues],
            "rho0_interval": None
            if self.rho0_interval is None
            else [_finite_or_none(x) for x in self.rho0_interval],
            "rho0": self.rho0,
            "notes": self.notes,
        }


def certify(gains: Gains, rho0: float | None = None) -> StabilityReport:
    """Evaluate the three certificates of docs/method.md section 4 for ``gains``.

    ``rho0`` (the unknown scale, metres of rho per unit of the measured rho): the scaled
    certificate is evaluated at it; by default at any ``rho0 >= (3 pi - 2)/(6 pi)``, where the
    rho0-independent term governs. The ``rho0_interval`` is where the scaled certificate holds
    (``None`` when it holds nowhere). Gains that fail a certificate are reported, never raised.
    """
    if rho0 is not None and not (math.isfinite(rho0) and rho0 > 0):
        raise InvalidParameterError(f"rho0 must be a positive finite number, got {rho0!r}")
    kr, kp, ka = gains.k_rho, gains.k_phi, gains.k_alpha
    c = ka - kp - kr
    eig = characteristic_roots(gains)
    local = Certificate(
        LOCAL,
        bool(c > 0),
        c,
        "k_alpha - k_phi - k_rho > 0 (the margin is this figure itself)",
        "k_alpha - k_phi - k_rho",
    )
    notes = []
    if c <= 0:
        notes.append(
            "A is not Hurwitz (k_alpha - k_phi - k_rho <= 0): no quadratic Lyapunov function "
            "exists, so neither global certificate applies. Not certified is not proven unstable."
        )
        fail = "requires k_alpha - k_phi - k_rho > 0"
        global_, scaled = (_below_one(spec, math.nan, fail) for spec in (_GLOBAL, _SCALED))
        return StabilityReport(gains, local, global_, scaled, eig, None, None, None, rho0, notes)
    P = lyapunov_P_closed_form(gains)
    lam = lambda_max_closed_form(gains)
    global_ = _below_one(_GLOBAL, 2.0 * kr**2 * GLOBAL_FACTOR * lam)
    n0 = SCALED_FACTOR if rho0 is None else max(SCALED_FACTOR, (1.0 - 1.0 / rho0) ** 2)
    scaled = _below_one(_SCALED, 2.0 * kr**2 * n0 * lam)
    interval = rho0_interval(gains)
    for cert in (global_, scaled):
        if not cert.holds:
            notes.append(f"{cert.name}: not certified (sufficient condition only).")
    return StabilityReport(gains, local, global_, scaled, eig, P, lam, interval, rho0, notes)


#: ``(3 pi - 2) / (6 pi)``: from this ``rho0`` up, the first term of ``N0`` governs and the
#: scaled certificate does not depend on ``rho0`` (the paper's "rho0 >= 0.3939").
RHO0_FIRST_TERM = (3.0 * math.pi - 2.0) / (6.0 * math.pi)


def rho0_interval(gains: Gains) -> tuple[float, float] | None:
    """Interval of ``rho0`` over which the scaled certificate holds (upper end may be inf).

    With ``B = 1 / (2 k_rho^2 lambda_max(P))`` it holds iff ``SCALED_FACTOR < B`` and
    ``(1 - 1/rho0)^2 < B``, i.e. ``1/(1 + sqrt B) < rho0 < 1/(1 - sqrt B)`` (no upper end when
    ``sqrt B >= 1``). Open interval; endpoints are where the margin is exactly zero.
    """
    c = gains.k_alpha - gains.k_phi - gains.k_rho
    if c <= 0:
        return None
    bound = 1.0 / (2.0 * gains.k_rho**2 * lambda_max_closed_form(gains))
    if SCALED_FACTOR >= bound:
        return None
    root = math.sqrt(bound)
    upper = math.inf if root >= 1.0 else 1.0 / (1.0 - root)
    return 1.0 / (1.0 + root), upper


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None
