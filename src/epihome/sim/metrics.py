"""Metrics of a run: errors at the end, convergence time, path length, cusps, peak velocities."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from epihome.robot.kinematics import wrap_angle

if TYPE_CHECKING:  # sim.truth imports this module
    from epihome.sim.truth import Trajectory


def count_cusps(v: ArrayLike) -> int:
    """Number of sign changes of the forward velocity ``v`` (zeros are skipped: a robot that
    stops and goes on the same way makes no cusp)."""
    sign = np.sign(np.asarray(v, dtype=float))
    sign = sign[sign != 0]
    return int(np.count_nonzero(sign[1:] != sign[:-1]))


def path_length(v: ArrayLike, dt: float) -> float:
    """Arc length (m) driven under zero-order hold: ``sum |v_k| dt`` over the commanded steps
    (exact, since ``v`` is constant over each period; the last row's command is not driven)."""
    v = np.asarray(v, dtype=float)
    return float(np.sum(np.abs(v[:-1])) * dt)


def run_metrics(
    t: NDArray,
    pose: NDArray,
    v: NDArray,
    omega: NDArray,
    dt: float,
    converge_time_s: float | None,
    target: ArrayLike = (0.0, 0.0, 0.0),
) -> dict[str, float | int | None]:
    """Metrics of one run, with units in the key names (JSON-ready).

    ``final_position_error_m`` is the distance of the final position to the target's,
    ``final_heading_error_deg`` the absolute wrapped heading difference.
    """
    target = np.asarray(target, dtype=float)
    final = pose[-1]
    pos_err = float(math.hypot(final[0] - target[0], final[1] - target[1]))
    head_err = float(abs(np.degrees(wrap_angle(final[2] - target[2]))))
    return {
        "final_position_error_m": pos_err,
        "final_heading_error_deg": head_err,
        "converge_time_s": converge_time_s,
        "duration_s": float(t[-1] - t[0]),
        "path_length_m": path_length(v, dt),
        "cusps": count_cusps(v),
        "peak_abs_v_m_s": float(np.max(np.abs(v), initial=0.0)),
        "peak_abs_omega_rad_s": float(np.max(np.abs(omega), initial=0.0)),
    }


def settled_from(t: ArrayLike, values: ArrayLike, rel_tol: float) -> float | None:
    """The first time from which every finite ``values`` sample stays within ``rel_tol`` of
    the last finite one (e.g. when a scale estimate has converged); None if there is none."""
    t, x = np.asarray(t, dtype=float), np.asarray(values, dtype=float)
    ok = np.isfinite(x)
    if not ok.any():
        return None
    t, x = t[ok], x[ok]
    final = x[-1]
    outside = np.abs(x - final) > rel_tol * abs(final)
    if not outside.any():
        return float(t[0])
    last_out = int(np.flatnonzero(outside)[-1])
    return float(t[last_out + 1]) if last_out + 1 < t.size else None


def settle_time(
    t: ArrayLike,
    pose: ArrayLike,
    position_tol_m: float,
    heading_tol_deg: float,
    target: ArrayLike = (0.0, 0.0, 0.0),
) -> float | None:
    """When a run last entered the tolerance and stayed inside it to its end (s), or None if
    it ends outside. Inside: within ``position_tol_m`` of the target's position and
    ``heading_tol_deg`` of its heading (wrapped). A run that leaves and comes back settles at
    its last entry, not its first."""
    t = np.asarray(t, dtype=float)
    p = np.asarray(pose, dtype=float)
    goal = np.asarray(target, dtype=float)
    inside = (np.hypot(p[:, 0] - goal[0], p[:, 1] - goal[1]) < position_tol_m) & (
        np.abs(np.degrees(wrap_angle(p[:, 2] - goal[2]))) < heading_tol_deg
    )
    if inside.size == 0 or not inside[-1]:
        return None
    outside = np.flatnonzero(~inside)
    return float(t[outside[-1] + 1]) if outside.size else float(t[0])


def essential_direction_error_deg(E_hat: ArrayLike, E_true: ArrayLike) -> NDArray:
    """Angle (deg) between estimated and true essential matrices as 9-vectors, up to sign:
    ``arccos(|<E_hat, E_true>| / (||E_hat|| ||E_true||))`` for stacks ``(T, 3, 3)``; NaN where
    an estimate is missing (NaN) or either matrix is zero. 0 = the same model; a matrix that
    carries no information lies tens of degrees off."""
    a = np.asarray(E_hat, dtype=float).reshape(-1, 9)
    b = np.asarray(E_true, dtype=float).reshape(-1, 9)
    den = np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        c = np.abs(np.sum(a * b, axis=1)) / den
    return np.degrees(np.arccos(np.clip(np.where(den > 0, c, np.nan), 0.0, 1.0)))


def cv_entry_deviation(E_cv_hat: ArrayLike, E_cv_true: ArrayLike) -> NDArray:
    """Largest entry difference of ``(T, 3, 3)`` ``E_cv`` estimates from the truth, both
    normalized by ``s = sqrt(E11^2 + E13^2)`` (the estimate signed as read, the truth as
    given): 0 = exact; NaN where an estimate is missing."""
    h = np.asarray(E_cv_hat, dtype=float)
    g = np.asarray(E_cv_true, dtype=float)
    g = g / np.hypot(g[:, 0, 0], g[:, 0, 2])[:, None, None]
    h = h / np.hypot(h[:, 0, 0], h[:, 0, 2])[:, None, None]
    return np.max(np.abs(h - g), axis=(1, 2))


def oscillation(t: ArrayLike, phi: ArrayLike) -> dict[str, float | int]:
    """How a heading ``phi(t)`` (rad) swings: the number of sign changes (exact zeros
    skipped), the peak ``|phi|`` (deg) after the first sign change (over the whole run if it
    never changes sign) and when it occurs (s)."""
    t = np.asarray(t, dtype=float)
    phi = np.asarray(phi, dtype=float)
    nonzero = np.flatnonzero(np.sign(phi) != 0)
    sign = np.sign(phi[nonzero])
    flips = nonzero[1:][sign[1:] != sign[:-1]]
    after = int(flips[0]) if flips.size else 0
    k = after + int(np.argmax(np.abs(phi[after:])))
    return {"sign_changes": int(flips.size), "peak_deg": float(np.degrees(abs(phi[k]))),
            "peak_t_s": float(t[k])}  # fmt: skip


def trajectory_spread(runs: Sequence[Trajectory]) -> dict[str, float]:
    """How far apart runs on one time base are: the largest ``|rho_i(t) - rho_0(t)|`` (m) and
    ``|phi_i(t) - phi_0(t)|`` (deg, wrapped) against the first run, over the steps they all
    have."""
    n = min(len(tr.t) for tr in runs)
    rho = np.stack([tr.state[:n, 0] for tr in runs])
    phi = np.stack([tr.state[:n, 2] for tr in runs])
    return {"rho_m": float(np.max(np.abs(rho - rho[0]))),
            "phi_deg": float(np.degrees(np.max(np.abs(wrap_angle(phi - phi[0])))))}  # fmt: skip
