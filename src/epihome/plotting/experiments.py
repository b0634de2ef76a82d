"""Figures of the published experiments: E entries, observer, calibration sweeps."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from numpy.typing import NDArray

from epihome.sim.truth import Trajectory

_ENTRY_NAMES = [f"E{i + 1}{j + 1}" for i in range(3) for j in range(3)]


def plot_E_entries(
    t: NDArray, E_ct_true: NDArray, E_ct_hat: NDArray, E_cv_hat: NDArray, title: str = ""
) -> Figure:
    """Entries over time of ``E_ct`` (metric, from the true state; and as estimated, unit
    norm) and of the estimated ``E_cv`` normalized by ``sqrt(E11^2 + E13^2)``."""
    # the sign of an estimated E is arbitrary: show E_ct's with the sign of the true one
    sign = np.sign(np.einsum("kij,kij->k", np.nan_to_num(E_ct_hat), E_ct_true))
    E_ct_hat = E_ct_hat * np.where(sign == 0, 1.0, sign)[:, None, None]
    fig = Figure(figsize=(11, 8), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    panels = [
        (E_ct_true, "E_ct from the true state (m): collapses with the baseline"),
        (E_ct_hat, "E_ct estimated (unit norm): noise once the baseline vanishes"),
        (E_cv_hat, "E_cv estimated, / sqrt(E11^2 + E13^2): stays well defined"),
    ]
    for ax, (E, name) in zip(axes, panels, strict=True):
        flat = E.reshape(len(E), 9)
        for j in range(9):
            if np.nanmax(np.abs(flat[:, j]), initial=0.0) > 1e-12:
                ax.plot(t[: len(flat)], flat[:, j], lw=0.9, label=_ENTRY_NAMES[j])
        ax.set_title(name, fontsize=9)
        ax.grid(True, lw=0.3)
        ax.legend(fontsize=6, ncol=9, loc="upper right")
    axes[-1].set_xlabel("t (s)")
    if title:
        fig.suptitle(title)
    return fig


def _rho_phi_axes() -> tuple[Figure, Axes, Axes]:
    fig = Figure(figsize=(10, 6), layout="constrained")
    ax_rho, ax_phi = fig.subplots(2, 1, sharex=True)
    ax_rho.set_ylabel("rho (m)")
    ax_phi.set_ylabel("phi (deg)")
    ax_phi.set_xlabel("t (s)")
    return fig, ax_rho, ax_phi


def _finish(fig: Figure, axes: Sequence[Axes], title: str, ncol: int = 1) -> Figure:
    for ax in axes:
        ax.grid(True, lw=0.3)
        ax.legend(fontsize=7, ncol=ncol)
    if title:
        fig.suptitle(title)
    return fig


def plot_observer(runs: Sequence[Trajectory], labels: Sequence[str], title: str = "") -> Figure:
    """True ``rho`` against the ``rho`` the law used (``rho_hat_m``), and ``phi``, over time."""
    fig, ax_rho, ax_phi = _rho_phi_axes()
    for tr, label in zip(runs, labels, strict=True):
        (line,) = ax_rho.plot(tr.t, tr.state[:, 0], lw=1.2, label=f"{label}: true rho")
        if "rho_hat_m" in tr.extra:
            ax_rho.plot(tr.t, tr.extra["rho_hat_m"], "--", color=line.get_color(), lw=1.0,
                        label=f"{label}: rho used by the law")  # fmt: skip
        ax_phi.plot(tr.t, np.degrees(tr.state[:, 2]), color=line.get_color(), lw=1.0,
                    label=label)  # fmt: skip
    return _finish(fig, (ax_rho, ax_phi), title)


def plot_sweep(runs: Sequence[Trajectory], labels: Sequence[str], title: str = "") -> Figure:
    """``rho(t)`` (log scale) and ``phi(t)`` for each value of a swept parameter."""
    fig, ax_rho, ax_phi = _rho_phi_axes()
    for tr, label in zip(runs, labels, strict=True):
        ax_rho.plot(tr.t, tr.state[:, 0], lw=1.0, label=label)
        ax_phi.plot(tr.t, np.degrees(tr.state[:, 2]), lw=1.0, label=label)
    ax_rho.set_yscale("log")
    return _finish(fig, (ax_rho, ax_phi), title, ncol=2)


def plot_noise_errors(
    published: Sequence[tuple[float, float, float]], ours: Sequence[tuple[float, float, float]]
) -> Figure:
    """Final position error (m) and final heading error (deg), both log scale, against image
    noise (px): every run ``(noise, position error, heading error)`` as a dot, the median as a
    line, for the published scheme and for epihome's. Errors below the axis floor (1e-5 m,
    1e-3 deg) are drawn on it."""
    fig = Figure(figsize=(11, 4.5), layout="constrained")
    ax_pos, ax_head = fig.subplots(1, 2)
    floors = (1e-5, 1e-3)
    for data, label, marker in ((published, "published", "o"), (ours, "epihome", "s")):
        if not data:
            continue
        arr = np.array(data, dtype=float)
        levels = np.unique(arr[:, 0])
        for ax, col, floor in ((ax_pos, 1, floors[0]), (ax_head, 2, floors[1])):
            (line,) = ax.plot(arr[:, 0], np.maximum(arr[:, col], floor), marker, alpha=0.5,
                              label=f"{label}: runs")  # fmt: skip
            med = [np.median(arr[arr[:, 0] == n, col]) for n in levels]
            ax.plot(levels, np.maximum(med, floor), "-", color=line.get_color(),
                    label=f"{label}: median")  # fmt: skip
    for ax, what in ((ax_pos, "final position error (m)"), (ax_head, "final heading error (deg)")):
        ax.set_yscale("log")
        ax.set_xlabel("image noise (px), 10% outliers")
        ax.set_ylabel(what)
        ax.grid(True, which="both", lw=0.3)
        ax.legend(fontsize=8)
    return fig
