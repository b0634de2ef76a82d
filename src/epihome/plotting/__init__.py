"""Figures (matplotlib, object-oriented API: no display needed)."""

from epihome.plotting.trajectory import draw_robot, plot_runs, plot_top_view

__all__ = ["draw_robot", "plot_runs", "plot_top_view"]
