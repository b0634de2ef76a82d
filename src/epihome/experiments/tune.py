"""``epihome tune``: the fastest certified gains for a set of starts and a robot's limits.

The objective is the median settle time (arrival within 1 mm and 0.1 deg, the simulator's
tolerance) of the law on the true state over the starts, with the robot's velocity limits as
a saturation (:func:`epihome.sim.truth.simulate_batch`); a gain set from which any start does
not arrive within the horizon scores infinity. The constraint: the three certificates of
docs/method.md section 4 (:func:`epihome.control.stability.certify`): local exponential
stability (``k_alpha - k_phi - k_rho > 0``), and the global and unknown-scale Lyapunov
conditions, each with ``margin <= 1 - left side``.

The search uses a property of the certificates: scaling all three gains by ``s`` scales both
Lyapunov left sides by ``s`` (the linearization ``A`` scales by ``s``, so ``P`` by ``1/s``,
and their ``k_rho^2`` by ``s^2``), and leaves the local one's sign. So for each gain *shape*
``(k_phi / k_rho, k_alpha / k_rho)`` the largest certified gains are that shape at the scale
``s* = (1 - margin) / max(left sides)``, and only the shape is searched: a log grid of
``grid x grid`` shapes, then the same grid again around the best one, at a third of the
spacing. Each candidate is one batch simulation of all the starts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from epihome.control.law import MAX_GAIN, Gains, PolarLaw, Saturation
from epihome.control.stability import certify
from epihome.errors import InvalidParameterError
from epihome.sim.truth import SimConfig, simulate_batch

#: shape ranges searched: k_phi / k_rho and (k_alpha - k_phi - k_rho) / k_rho (log spaced; the
#: second positive keeps the local certificate)
PHI_RATIO = (0.3, 30.0)
C_RATIO = (0.1, 30.0)


@dataclass(frozen=True)
class Tuned:
    """What :func:`tune` found: the gains, their certificates' margins, and the median settle
    times (s) of the tuned and of the reference gains over the starts."""

    gains: Gains
    margins: dict[str, float]
    settle_median_s: float
    reference: Gains
    reference_settle_median_s: float
    reference_margins: dict[str, float]
    n_starts: int
    n_evaluated: int

    @property
    def speedup(self) -> float:
        """Reference median settle time over the tuned one."""
        return self.reference_settle_median_s / self.settle_median_s


def margins(gains: Gains) -> dict[str, float]:
    """The three certificates' margins (local: ``k_alpha - k_phi - k_rho`` in 1/s; the others
    ``1 - left side``)."""
    r = certify(gains)
    return {"local": r.local.margin, "global": r.global_.margin, "scaled": r.scaled.margin}


def certified_scale(shape: Gains, margin: float) -> float:
    """The largest ``s`` with ``s * shape`` certified at ``margin`` (0 if the shape fails the
    local certificate)."""
    m = margins(shape)
    if not m["local"] > 0:
        return 0.0
    left = max(1.0 - m["global"], 1.0 - m["scaled"])
    return (1.0 - margin) / left


def settle_median_s(gains: Gains, starts_rad: np.ndarray, saturation: Saturation | None,
                    horizon_s: float) -> float:  # fmt: skip
    """Median arrival time (s) of the law from ``starts_rad`` (N, 3); inf if one never
    arrives within ``horizon_s``."""
    res = simulate_batch(starts_rad, PolarLaw(gains, saturation), SimConfig(duration=horizon_s),
                         record=False)  # fmt: skip
    if np.any(res.converge_step < 0):
        return math.inf
    return float(np.median(res.converge_step * res.dt))


def _shapes(phi_lo: float, phi_hi: float, c_lo: float, c_hi: float, n: int) -> list[Gains]:
    out = []
    for rp in np.geomspace(phi_lo, phi_hi, n):
        for rc in np.geomspace(c_lo, c_hi, n):
            out.append(Gains(1.0 * 0.01, rp * 0.01, (1.0 + rp + rc) * 0.01))  # k_rho = 0.01
    return out


def _scaled(shape: Gains, s: float) -> Gains | None:
    k = (shape.k_rho * s, shape.k_phi * s, shape.k_alpha * s)
    if not all(0 < v <= MAX_GAIN for v in k):
        return None
    return Gains(*k)


def tune(
    starts_deg: np.ndarray, margin: float = 0.05, v_max: float | None = None,
    omega_max: float | None = None, horizon_s: float = 900.0,
    reference: Gains | None = None, grid: int = 7,
) -> Tuned:  # fmt: skip
    """The certified gains of least median settle time from ``starts_deg`` (N, 3: x m, z m,
    phi deg), under the velocity limits ``v_max`` (m/s) and ``omega_max`` (rad/s) (see the
    module docstring). ``reference``: the gains to compare with (default the published)."""
    if not (isinstance(margin, int | float) and 0.0 <= margin < 1.0):
        raise InvalidParameterError(f"margin must be in [0, 1), got {margin!r}")
    if isinstance(grid, bool) or not isinstance(grid, int) or grid < 2:
        raise InvalidParameterError(f"grid must be an integer >= 2, got {grid!r}")
    starts = np.asarray(starts_deg, dtype=float).reshape(-1, 3).copy()
    if not len(starts):
        raise InvalidParameterError("tune needs at least one start")
    starts[:, 2] = np.radians(starts[:, 2])
    sat = None
    if v_max is not None or omega_max is not None:
        sat = Saturation(v_max=v_max or math.inf, omega_max=omega_max or math.inf)
    reference = reference or Gains.reference()
    n_eval = 0
    best: tuple[float, Gains, tuple[float, float]] | None = None
    phi_lo, phi_hi, c_lo, c_hi = *PHI_RATIO, *C_RATIO
    for _ in range(2):
        for shape in _shapes(phi_lo, phi_hi, c_lo, c_hi, grid):
            g = _scaled(shape, certified_scale(shape, margin))
            if g is None:
                continue
            n_eval += 1
            t = settle_median_s(g, starts, sat, horizon_s)
            ratios = (shape.k_phi / shape.k_rho,
                      (shape.k_alpha - shape.k_phi - shape.k_rho) / shape.k_rho)  # fmt: skip
            if best is None or t < best[0]:
                best = (t, g, ratios)
        if best is None or not math.isfinite(best[0]):
            break
        # again around the best shape, at a third of the spacing
        step_p = (phi_hi / phi_lo) ** (1.0 / (grid - 1))
        step_c = (c_hi / c_lo) ** (1.0 / (grid - 1))
        half_p, half_c = step_p ** ((grid - 1) / 6), step_c ** ((grid - 1) / 6)
        rp, rc = best[2]
        phi_lo, phi_hi, c_lo, c_hi = rp / half_p, rp * half_p, rc / half_c, rc * half_c
    if best is None or not math.isfinite(best[0]):
        raise InvalidParameterError(
            f"no certified gains (margin {margin}) bring every start home within {horizon_s} s:"
            " lengthen the horizon, lower the margin, or relax the limits"
        )
    t_ref = settle_median_s(reference, starts, sat, horizon_s)
    return Tuned(best[1], margins(best[1]), best[0], reference, t_ref, margins(reference),
                 len(starts), n_eval)  # fmt: skip


__all__ = ["Tuned", "certified_scale", "margins", "settle_median_s", "tune"]
