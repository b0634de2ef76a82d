"""The report's figures that read more than one number per run (issue #24): the noise figure
shows the heading next to the position, the Fig. 12 analogue draws every track."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from epihome.plotting.experiments import plot_noise_errors
from epihome.plotting.tracks import plot_tracks
from epihome.sim.tracks import TrackLog


def test_the_noise_figure_shows_the_heading_error_too():
    """A published 0 px run that ended 134 deg off must be visible, not only its position."""
    published = [(0.0, 2e-4, 134.0), (0.5, 0.03, 2.0), (0.5, 0.02, 1.0)]
    ours = [(0.0, 1e-3, 0.05), (0.5, 4e-3, 0.08)]
    fig = plot_noise_errors(published, ours)
    pos, head = fig.axes
    assert head.get_ylabel() == "final heading error (deg)"
    assert pos.get_ylabel() == "final position error (m)"
    dots = [line for line in head.get_lines() if line.get_label() == "published: runs"]
    assert 134.0 in dots[0].get_ydata()


def _log() -> TrackLog:
    img = np.zeros((60, 80, 3), dtype=np.uint8)
    # two tracks, rows given out of time order: paths() sorts each by time
    t = np.array([1.0, 0.0, 0.0, 1.0, 2.0])
    ids = np.array([7, 7, 3, 3, 3])
    uv = np.array([[11, 11], [10, 10], [30, 20], [31, 21], [32, 22]], dtype=np.float32)
    return TrackLog(img, img, np.array([[5.0, 5.0], [6.0, 6.0]]),
                    np.array([[10.0, 10.0], [30.0, 20.0]]), np.array([7, 3]),
                    np.array([[-20.0, 15.0], [90.0, 70.0]]), t, ids, uv)  # fmt: skip


def test_track_paths_are_each_tracks_pixels_in_time_order():
    paths = _log().paths()
    assert [p.tolist() for p in paths] == [[[30, 20], [31, 21], [32, 22]], [[10, 10], [11, 11]]]


def test_the_fig12_analogue_shows_every_virtual_point_even_outside_the_frame():
    fig = plot_tracks(_log(), title="t")
    assert isinstance(fig, Figure) and len(fig.axes) == 3
    ax_v = fig.axes[2]
    u0, u1 = ax_v.get_xlim()
    v_bottom, v_top = ax_v.get_ylim()
    assert u0 <= -20.0 and u1 >= 90.0 and v_bottom >= 70.0 and v_top <= 0.0
    assert len(fig.axes[1].collections) == 1  # the tracks' paths
