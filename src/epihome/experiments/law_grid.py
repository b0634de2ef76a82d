"""The "law only" experiment (docs/method.md section 10): true state, no vision.

Starts on a grid around the target with ``phi(0) = 0`` and with ``phi(0) = pi/2``; with
``alpha* = 0`` forced, ``alpha* = pi`` forced (the two columns of the paper's Fig. 3) and the
section-3 rule; top views of the paths, and per case the path lengths and cusps (the rule's
benefit shows there, for the starts behind the target: ``z < 0``, docs/method.md section 3,
where ``alpha* = 0`` forced, the paper's left column, turns back once).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from epihome.control.law import PolarLaw
from epihome.errors import InvalidParameterError
from epihome.plotting.trajectory import plot_top_view
from epihome.sim.truth import SimConfig, simulate_batch

#: Time limit of the grid's runs (s): from behind the target with alpha* = 0 forced, runs need
#: up to ~800 s (measured).
DURATION_S = 900.0


def grid_size(n_per_side: int) -> int:
    """Starts on a grid of ``n_per_side`` per side: the origin is on it (and left out) when
    ``n_per_side`` is odd."""
    return n_per_side * n_per_side - n_per_side % 2


def _check_grid(half_width_m: float, n_per_side: int) -> None:
    if isinstance(n_per_side, bool) or not isinstance(n_per_side, int | np.integer) or (
        n_per_side < 2
    ):  # fmt: skip
        raise InvalidParameterError(f"n_per_side must be an integer >= 2, got {n_per_side!r}")
    if isinstance(half_width_m, bool) or not isinstance(half_width_m, int | float | np.number) or (
        not (np.isfinite(half_width_m) and half_width_m > 0)
    ):  # fmt: skip
        raise InvalidParameterError(
            f"half_width_m must be a positive finite distance (m), got {half_width_m!r}"
        )


def grid_starts(half_width_m: float = 4.0, n_per_side: int = 5, phi0: float = 0.0) -> np.ndarray:
    """A square grid of start positions (origin excluded), all with heading ``phi0`` (rad)."""
    _check_grid(half_width_m, n_per_side)
    g = np.linspace(-half_width_m, half_width_m, n_per_side)
    xx, zz = np.meshgrid(g, g)
    keep = np.hypot(xx, zz) > 1e-9
    return np.column_stack([xx[keep], zz[keep], np.full(keep.sum(), phi0)])


@dataclass
class LawGridCase:
    phi0_deg: float
    alpha_star: str
    n_starts: int
    n_converged: int
    max_cusps: int
    median_converge_time_s: float
    max_final_position_error_m: float
    figure: Path
    n_with_cusps: int = 0
    median_path_length_m: float = float("nan")
    n_behind: int = 0  # starts behind the target (z < 0, docs/method.md section 3)
    n_behind_with_cusps: int = 0
    behind_median_path_length_m: float = float("nan")
    behind_max_cusps: int = 0


#: (SimConfig alpha_star, file tag, LawGridCase.alpha_star, title) of the three columns
_CASES = (
    ("0", "alpha0", "0", "alpha* = 0 forced"),
    ("pi", "alphapi", "pi", "alpha* = pi forced"),
    ("auto", "rule", "rule", "alpha* by the rule"),
)


def run_law_grid(
    out_dir: str | Path,
    law: PolarLaw | None = None,
    config: SimConfig | None = None,
    n_per_side: int = 5,
    half_width_m: float = 4.0,
) -> list[LawGridCase]:
    """Run the six cases (``phi(0)`` 0 and 90 deg; ``alpha*`` 0, pi, the rule), write one PNG
    each into ``out_dir``, return their summaries."""
    _check_grid(half_width_m, n_per_side)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    law = law or PolarLaw()
    base = config or SimConfig(duration=DURATION_S)
    cases = []
    for phi0_deg in (0.0, 90.0):
        starts = grid_starts(half_width_m, n_per_side, np.radians(phi0_deg))
        behind = starts[:, 1] < 0.0
        for choice, tag, label, name in _CASES:
            cfg = SimConfig(base.dt, base.duration, base.position_tol_m, base.heading_tol_deg,
                            choice)  # fmt: skip
            res = simulate_batch(starts, law, cfg, record=True)
            trajs = [res.trajectory(i) for i in range(len(starts))]
            fig = Figure(figsize=(6.5, 6.5), layout="constrained")
            ax = fig.add_subplot()
            plot_top_view(ax, trajs, robot_size=0.18)
            ax.set_title(f"law only, phi(0) = {phi0_deg:g} deg, {name}")
            path = out / f"law_grid_phi{int(phi0_deg)}_{tag}.png"
            fig.savefig(path, dpi=110)
            conv_t = res.converge_step[res.converged] * res.dt
            cases.append(
                LawGridCase(
                    phi0_deg=phi0_deg,
                    alpha_star=label,
                    n_starts=len(starts),
                    n_converged=int(res.converged.sum()),
                    max_cusps=int(res.cusps.max()),
                    median_converge_time_s=float(np.median(conv_t)) if conv_t.size else np.nan,
                    max_final_position_error_m=float(np.max(np.hypot(*res.final_pose[:, :2].T))),
                    figure=path,
                    n_with_cusps=int(np.count_nonzero(res.cusps > 0)),
                    median_path_length_m=float(np.median(res.path_length_m)),
                    n_behind=int(behind.sum()),
                    n_behind_with_cusps=int(np.count_nonzero(res.cusps[behind] > 0)),
                    behind_median_path_length_m=float(np.median(res.path_length_m[behind]))
                    if behind.any()
                    else float("nan"),
                    behind_max_cusps=int(res.cusps[behind].max()) if behind.any() else 0,
                )
            )
    return cases
