"""Figures of a replay: the estimated bearing, heading and distance against the truth over time,
and the top view of both paths (target frame: x lateral, z the target's optical axis)."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure
from numpy.typing import NDArray

from epihome.experiments.replay import ReplayResult
from epihome.plotting.trajectory import draw_robot
from epihome.robot.kinematics import polar_to_cartesian


def replay_figure(result: ReplayResult, title: str = "") -> Figure:
    """Four panels: psi, phi and rho over time (estimate; truth where known), the top view."""
    fig = Figure(figsize=(11, 7.5), layout="constrained")
    axes = fig.subplots(2, 2)
    t = result.t_s
    truth = result.truth_pose
    true_polar = _polar(truth) if truth is not None else None
    metric = result.summary.get("motion_source", "none") != "none"
    panels = (
        (axes[0, 0], np.degrees(result.psi_rad), "bearing psi (deg)", 1, True),
        (axes[0, 1], np.degrees(result.phi_rad), "heading phi (deg)", 2, True),
        (
            axes[1, 0],
            result.rho_hat_m if metric else result.rho_bar,
            "distance rho (m)" if metric else "distance rho / Y (no scale: no motion given)",
            0,
            False,
        ),
    )
    for ax, est, label, col, angle in panels:
        ax.plot(t, est, ".", ms=2.5, color="C0", label="estimate")
        if true_polar is not None and (metric or not label.startswith("distance")):
            ref = np.degrees(true_polar[:, col]) if angle else true_polar[:, col]
            if angle:  # unwrap the estimate's +-180 seam onto the truth for the eye
                est_w = ref + (np.asarray(est) - ref + 180.0) % 360.0 - 180.0
                ax.lines[-1].set_ydata(est_w)
            ax.plot(t, ref, "-", lw=1.2, color="k", label="truth")
        ax.set_xlabel("t (s)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    ax = axes[1, 1]
    rho = result.rho_hat_m if metric else result.rho_bar
    ok = np.isfinite(rho) & np.isfinite(result.psi_rad) & np.isfinite(result.phi_rad)
    if ok.any():
        est_xy = polar_to_cartesian(
            np.column_stack([rho[ok], result.phi_rad[ok] - result.psi_rad[ok], result.phi_rad[ok]])
        )
        ax.plot(est_xy[:, 0], est_xy[:, 1], ".", ms=2.5, color="C0", label="estimate")
    if truth is not None:
        ax.plot(truth[:, 0], truth[:, 1], "-", color="k", lw=1.2, label="truth")
        draw_robot(ax, truth[0], size=0.05 * _extent(truth), edgecolor="k")
    draw_robot(ax, (0.0, 0.0, 0.0), size=0.05 * _extent(truth), edgecolor="g")
    ax.plot([0.0], [0.0], "g+", ms=10, label="target")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)" if metric else "x / Y")
    ax.set_ylabel("z (m)" if metric else "z / Y")
    ax.set_title("top view (target frame)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    if title:
        fig.suptitle(title)
    return fig


def _polar(pose: NDArray) -> NDArray:
    """``(rho, psi, phi)`` of planar poses ``(x, z, phi)``."""
    rho = np.hypot(pose[:, 0], pose[:, 1])
    psi = np.arctan2(-pose[:, 0], pose[:, 1])
    return np.column_stack([rho, psi, pose[:, 2]])


def _extent(pose: NDArray | None) -> float:
    if pose is None or not len(pose):
        return 1.0
    span = np.ptp(pose[:, :2], axis=0).max()
    return float(max(span, 0.2))


__all__ = ["replay_figure"]
