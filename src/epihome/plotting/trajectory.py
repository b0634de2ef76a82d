"""Figures like the published ones: top view of the paths, state and velocities over time.

Figures are built with the object-oriented API (``matplotlib.figure.Figure``), so nothing here
touches pyplot's global state or needs a display.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Polygon

from epihome.sim.truth import Trajectory


def draw_robot(ax: Axes, pose: Sequence[float], size: float = 0.35, **kwargs) -> Polygon:
    """A triangle at ``(x, z)`` pointing along the robot's forward axis ``(-sin phi, cos phi)``."""
    x, z, phi = (float(p) for p in pose)
    fwd = np.array([-np.sin(phi), np.cos(phi)])
    left = np.array([-fwd[1], fwd[0]])
    c = np.array([x, z])
    pts = np.array([c + size * fwd, c - 0.6 * size * fwd + 0.5 * size * left,
                    c - 0.6 * size * fwd - 0.5 * size * left])  # fmt: skip
    kwargs.setdefault("facecolor", "none")
    kwargs.setdefault("edgecolor", "k")
    patch = Polygon(pts, closed=True, **kwargs)
    ax.add_patch(patch)
    return patch


def plot_top_view(
    ax: Axes,
    trajectories: Sequence[Trajectory],
    labels: Sequence[str] | None = None,
    robot_size: float | None = None,
    draw_ends: bool = True,
) -> None:
    """Paths in the x-z plane (m), target at the origin, robot drawn at start and end."""
    extent = max(
        (float(np.max(np.abs(tr.pose[:, :2]))) for tr in trajectories if len(tr.t)), default=1.0
    )
    size = robot_size or max(0.04 * extent, 0.02)
    for i, tr in enumerate(trajectories):
        label = labels[i] if labels else None
        (line,) = ax.plot(tr.pose[:, 0], tr.pose[:, 1], lw=1.2, label=label)
        if draw_ends:
            draw_robot(ax, tr.pose[0], size, edgecolor=line.get_color())
            draw_robot(ax, tr.pose[-1], size, edgecolor=line.get_color(), facecolor="0.8")
    draw_robot(ax, (0.0, 0.0, 0.0), size, edgecolor="r", lw=1.5)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, lw=0.3)
    if labels:
        ax.legend(fontsize=7, loc="best")


def plot_runs(
    trajectories: Sequence[Trajectory],
    labels: Sequence[str] | None = None,
    title: str | None = None,
) -> Figure:
    """Top view beside ``rho``, ``alpha``, ``phi``, ``v`` and ``omega`` over time."""
    fig = Figure(figsize=(12, 7), layout="constrained")
    grid = fig.add_gridspec(5, 2, width_ratios=[1.1, 1])
    plot_top_view(fig.add_subplot(grid[:, 0]), trajectories, labels)
    rows = [
        ("rho (m)", lambda tr: tr.state[:, 0]),
        ("alpha (deg)", lambda tr: np.degrees(tr.state[:, 1])),
        ("phi (deg)", lambda tr: np.degrees(tr.state[:, 2])),
        ("v (m/s)", lambda tr: tr.v),
        ("omega (rad/s)", lambda tr: tr.omega),
    ]
    axes = []
    for r, (name, get) in enumerate(rows):
        ax = fig.add_subplot(grid[r, 1], sharex=axes[0] if axes else None)
        for tr in trajectories:
            ax.plot(tr.t, get(tr), lw=1.0)
        ax.set_ylabel(name, fontsize=8)
        ax.grid(True, lw=0.3)
        ax.tick_params(labelsize=7)
        axes.append(ax)
    axes[-1].set_xlabel("t (s)")
    if title:
        fig.suptitle(title)
    return fig
