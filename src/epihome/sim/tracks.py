"""The point tracks of an image run, for the paper's Fig. 12: initial features, virtual
points and where each track went.

:class:`TrackRecorder` is a frame sink for :func:`~epihome.sim.image_loop.simulate_images`;
:meth:`TrackRecorder.log` gives a :class:`TrackLog` of plain arrays (pickles across worker
processes), drawn by :func:`epihome.plotting.tracks.plot_tracks`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from epihome.pipeline.image_homing import FrameInfo, ImageHomingController


@dataclass(frozen=True)
class TrackLog:
    """Pixels in OpenCV convention. At the start: ``target_rgb`` and ``first_rgb`` (the target
    and the first current image), ``target_uv`` and ``first_uv`` (the initial tracks' feature
    in each; row i is one track, ``first_ids[i]``), ``virtual_uv`` (where the virtual camera
    sees them). Then one row per track and sampled frame: ``t`` (s), ``ids``, ``uv``."""

    target_rgb: NDArray[np.uint8]
    first_rgb: NDArray[np.uint8]
    target_uv: NDArray
    first_uv: NDArray
    first_ids: NDArray
    virtual_uv: NDArray
    t: NDArray
    ids: NDArray
    uv: NDArray

    def paths(self) -> list[NDArray]:
        """Each track's pixels in time order, one ``(n_i, 2)`` array per track id."""
        order = np.lexsort((self.t, self.ids))
        ids, uv = self.ids[order], self.uv[order]
        return np.split(uv, np.flatnonzero(np.diff(ids)) + 1) if len(ids) else []


class TrackRecorder:
    """Frame sink that keeps the first frame's features and every ``every``-th frame's
    tracks (float32 pixels: a 300 s run at 12 Hz with 150 tracks is about 4 MB)."""

    def __init__(self, controller: ImageHomingController, every: int = 1) -> None:
        self.controller = controller
        self.every = max(1, int(every))
        self._first: dict[str, NDArray] | None = None
        self._t: list[NDArray] = []
        self._ids: list[NDArray] = []
        self._uv: list[NDArray] = []

    def __call__(self, k: int, t: float, rgb: NDArray, info: FrameInfo, target: NDArray) -> None:
        if self._first is None:
            ids = np.asarray(info.ids)
            features = self.controller.target_features
            assert features is not None  # the first frame comes after initialize()
            virtual = info.virtual_uv if info.virtual_uv is not None else np.empty((0, 2))
            self._first = {
                "target_rgb": np.asarray(target).copy(),
                "first_rgb": np.asarray(rgb).copy(),
                "target_uv": np.asarray(features.uv, dtype=float)[ids],
                "first_uv": np.asarray(info.uv, dtype=float).copy(),
                "first_ids": ids.copy(),
                "virtual_uv": np.asarray(virtual, dtype=float).copy(),
            }
        if k % self.every == 0 and len(info.ids):
            self._t.append(np.full(len(info.ids), t))
            self._ids.append(np.asarray(info.ids))
            self._uv.append(np.asarray(info.uv, dtype=np.float32))

    def log(self) -> TrackLog:
        if self._first is None:
            raise RuntimeError("no frame was recorded: the run did not start")
        cat = lambda a, shape: np.concatenate(a) if a else np.empty(shape)  # noqa: E731
        return TrackLog(**self._first, t=cat(self._t, (0,)), ids=cat(self._ids, (0,)).astype(int),
                        uv=cat(self._uv, (0, 2)))  # fmt: skip


__all__ = ["TrackLog", "TrackRecorder"]
