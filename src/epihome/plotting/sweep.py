"""Figures of a sweep (:mod:`epihome.experiments.sweep`): maps over the start plane, CDFs.

Each function takes the sweep's rows (dicts, as :func:`~epihome.experiments.sweep.read_rows`
returns them) and returns a matplotlib ``Figure`` (no pyplot state).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from matplotlib.figure import Figure

Rows = Sequence[dict[str, Any]]


def label(row: dict[str, Any]) -> str:
    """The name of a row's controller in a legend: ``controller (mode)``, or ``controller
    (mode, scene)`` on the plane scene."""
    if row.get("scene") == "plane":
        return f"{row['controller']} ({row['mode']}, plane)"
    return f"{row['controller']} ({row['mode']})"


def heading_bins(phi_deg: np.ndarray, n_bins: int) -> list[tuple[float, float]]:
    """``n_bins`` equal bins over the start headings' range (one bin per distinct heading
    when there are at most ``n_bins`` of them)."""
    values = np.unique(phi_deg)
    if len(values) <= n_bins:
        return [(float(v), float(v)) for v in values]
    edges = np.linspace(values[0], values[-1], n_bins + 1)
    return [(float(a), float(b)) for a, b in zip(edges[:-1], edges[1:], strict=True)]


def _per_start(rows: Rows, value: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(x, z, phi_deg, mean or median of value)`` per distinct start (over the other axes:
    noise levels, seeds)."""
    groups: dict[tuple[float, float, float], list[float]] = {}
    for r in rows:
        v = r[value]
        v = np.nan if v is None else float(v)
        groups.setdefault((r["start_x_m"], r["start_z_m"], r["start_phi_deg"]), []).append(v)
    keys = np.array(list(groups), dtype=float).reshape(-1, 3)
    agg = np.mean if value == "success" else np.nanmedian
    with np.errstate(all="ignore"):
        vals = np.array([agg(np.array(v)) if not np.all(np.isnan(v)) else np.nan
                         for v in groups.values()])  # fmt: skip
    return keys[:, 0], keys[:, 1], keys[:, 2], vals


def start_map(
    rows: Rows, value: str = "success", n_bins: int = 3, title: str = "",
    by: str = "noise_px",
) -> Figure:  # fmt: skip
    """A map over the start plane (x right, z forward; the goal at the origin facing +z):
    one column per heading bin and one row per value of ``by`` (the noise level by default).
    Each start shows the success rate (``value="success"``) or the median final position
    error (``value="final_position_error_m"``, log colour) over the rows' other axes (seeds,
    say)."""
    levels = sorted({r[by] for r in rows}, key=lambda v: (v is None, v))
    bins = heading_bins(np.array([r["start_phi_deg"] for r in rows], dtype=float), n_bins)
    fig = Figure(figsize=(3.8 * len(bins) + 1.2, 3.6 * len(levels) + 0.6), layout="constrained")
    axes = np.asarray(fig.subplots(len(levels), len(bins), sharex=True, sharey=True,
                                   squeeze=False))  # fmt: skip
    if value == "success":
        kw: dict[str, Any] = {"cmap": "RdYlGn", "vmin": 0.0, "vmax": 1.0}
        what = "success rate"
    else:
        from matplotlib.colors import LogNorm

        v_all = np.array([np.nan if r[value] is None else r[value] for r in rows], dtype=float)
        finite = v_all[np.isfinite(v_all) & (v_all > 0)]
        lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (1e-3, 1.0)
        kw = {"cmap": "viridis", "norm": LogNorm(vmin=lo, vmax=max(hi, lo * 10))}
        what = "median final position error (m)"
    sc = None
    for i, level in enumerate(levels):
        x, z, phi, v = _per_start([r for r in rows if r[by] == level], value)
        for j, (a, b) in enumerate(bins):
            ax = axes[i, j]
            last = j == len(bins) - 1
            sel = (phi == a) if a == b else (phi >= a) & ((phi <= b) if last else (phi < b))
            size = float(np.clip(6000.0 / max(1, int(sel.sum())), 4.0, 300.0))
            sc = ax.scatter(x[sel], z[sel], c=v[sel], s=size, marker="s", **kw)
            ax.plot([0.0], [0.0], marker="^", color="k", ms=8)
            head = f"phi0 = {a:g} deg" if a == b else f"phi0 in [{a:g}, {b:g}] deg"
            ax.set_title(f"{by} = {level}, {head}", fontsize=8)
            ax.set_aspect("equal", adjustable="box")
            ax.grid(True, lw=0.3)
        axes[i, 0].set_ylabel("z0 (m)")
    for ax in axes[-1]:
        ax.set_xlabel("x0 (m)")
    if sc is not None:
        fig.colorbar(sc, ax=list(axes.ravel()), label=what, shrink=0.8)
    fig.suptitle(title or what, fontsize=10)
    return fig


def cdf_figure(rows: Rows, title: str = "") -> Figure:
    """CDFs per controller of the final position error (log x) and of the settle time (runs
    that never arrived are the CDF's missing top)."""
    fig = Figure(figsize=(11, 4.2), layout="constrained")
    ax_e, ax_t = fig.subplots(1, 2)
    names = sorted({label(r) for r in rows})
    for name in names:
        sel = [r for r in rows if label(r) == name]
        n = len(sel)
        err = np.sort([r["final_position_error_m"] for r in sel
                       if r["final_position_error_m"] is not None])  # fmt: skip
        if err.size:
            ax_e.step(np.maximum(err, 1e-6), np.arange(1, err.size + 1) / n, where="post",
                      label=f"{name} (n={n})")  # fmt: skip
        st = np.sort([r["settle_time_s"] for r in sel if r["settle_time_s"] is not None])
        if st.size:
            ax_t.step(st, np.arange(1, st.size + 1) / n, where="post", label=name)
    ax_e.set_xscale("log")
    ax_e.set_xlabel("final position error (m)")
    ax_t.set_xlabel("settle time (s): arrival")
    for ax in (ax_e, ax_t):
        ax.set_ylabel("fraction of runs")
        ax.set_ylim(0.0, 1.02)
        ax.grid(True, lw=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="lower right")
    fig.suptitle(title or "final error and settle time", fontsize=10)
    return fig


__all__ = ["cdf_figure", "heading_bins", "label", "start_map"]
