"""The analogue of the paper's Fig. 12 from a rendered run: the target image and its features,
the first image with the initial features and where each track went, the virtual points."""

from __future__ import annotations

import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from epihome.sim.tracks import TrackLog


def plot_tracks(log: TrackLog, title: str = "") -> Figure:
    """Three panels in image pixels (OpenCV convention, v down): (a) the target image with the
    features of the initial tracks, (b) the first current image with the initial features and
    each track's path over the run (lighter = later), (c) the virtual points: where the
    virtual camera above the target sees the same points, the target features for scale."""
    h, w = log.first_rgb.shape[:2]
    fig = Figure(figsize=(15, 4.6), layout="constrained")
    ax_t, ax_c, ax_v = fig.subplots(1, 3)
    ax_t.imshow(log.target_rgb)
    ax_t.plot(*log.target_uv.T, "o", ms=3, mfc="none", color="tab:green")
    ax_t.set_title(f"(a) target image, {len(log.target_uv)} matched features")
    ax_c.imshow(log.first_rgb)
    paths = [p for p in log.paths() if len(p) > 1]
    if paths:
        ax_c.add_collection(LineCollection(paths, colors="yellow", linewidths=0.7, alpha=0.8))
    ax_c.plot(*log.first_uv.T, "o", ms=3, mfc="none", color="tab:green")
    t_end = float(log.t.max()) if log.t.size else 0.0
    ax_c.set_title(f"(b) first image: {len(log.first_uv)} initial features, tracks over "
                   f"{t_end:.0f} s")  # fmt: skip
    ax_v.plot(*log.target_uv.T, ".", ms=2, color="0.7", label="target features")
    ax_v.plot(*log.virtual_uv.T, "s", ms=3, mfc="none", color="tab:red", label="virtual points")
    ax_v.set_title(f"(c) {len(log.virtual_uv)} virtual points (virtual view above the target)")
    ax_v.legend(fontsize=7, loc="lower right")
    # the virtual points may fall outside the virtual camera's frame: show them all
    pts = np.vstack([log.virtual_uv, [[0.0, 0.0], [w, h]]])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    limits = {ax_t: (0, w, h, 0), ax_c: (0, w, h, 0), ax_v: (lo[0], hi[0], hi[1], lo[1])}
    for ax, (u0, u1, v0, v1) in limits.items():
        ax.set_xlim(u0, u1)
        ax.set_ylim(v0, v1)
        ax.set_aspect("equal")
        ax.set_xlabel("u (px)")
    ax_v.add_patch(Rectangle((0, 0), w, h, fill=False, lw=0.8, color="0.4"))
    ax_t.set_ylabel("v (px)")
    ax_v.grid(True, lw=0.3)
    if title:
        fig.suptitle(title)
    return fig


__all__ = ["plot_tracks"]
