"""The image controller's tracks, and how new ones are found (beyond the published method).

:class:`Tracks`: the tracked pixels, each named by the index of the *target-image feature* it
was matched to (so the target feature, its virtual point and the track share one name for the
whole run), and how many frames in a row RANSAC has rejected each.

:class:`Replenisher`. *Replenishment*: new features are detected in the current image away
from the live tracks and matched to the target image's features. A match whose target feature
already has a virtual point (its track was lost) is *re-acquired* if it is consistent with the
current ``E_cv`` estimate; a match to a target feature without one gets a new virtual point by
transfer with the current state estimate (:meth:`VisualHomingController.add_points`: epipolar
check against the estimated ``E_ct``, conditioning check). *Re-anchoring*: a detection over
the whole image moves each track to the fresh match of its target feature when within
``reanchor_max_px`` (LK drifts: 0.76 px median from the truth after 30 s, 0.13 px with
re-anchoring every 2 s).

The detection and matching (80-110 ms at 640 x 480 here: SIFT 65-90 ms, matching about 18 ms;
more than a frame at 12 Hz) run in a background thread: started on frame ``k``, collected on
frame ``k + replenish_latency_frames`` (waiting only if not done yet), the new features are
tracked with LK through the frames in between and checked with that frame's estimate.
Collecting on a fixed frame, not "when done", keeps a run the same whatever the machine's load
(the offline loops and replay). A robot cannot wait: with ``ImageConfig.replenish_wait`` off
(the node's default) a detection not done by then is collected on the first later frame where
it is, and one not done after :data:`MAX_PENDING_FRAMES` frames is dropped; only a frame with
fewer than ``min_tracks`` tracks, which cannot be estimated without it, still waits.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from epihome.estimation.base import sampson_distance
from epihome.perception.camera import PinholeCamera
from epihome.perception.features import (
    Features,
    match_features,
    match_features_with,
    unique_matches,
)
from epihome.perception.tracking import LKTracker
from epihome.pipeline.command import Command
from epihome.pipeline.config import HomingConfig
from epihome.pipeline.homing import VisualHomingController
from epihome.pipeline.image_config import ImageConfig

Found = tuple[NDArray, NDArray]  # (uv px, target feature ids)


def spread_subset(uv: NDArray, n: int, size: tuple[int, int], grid: tuple[int, int]) -> NDArray:
    """Indices of at most ``n`` points of ``uv`` spread over a ``grid`` of image cells: the
    first point of every cell, then the second of every cell, and so on (vectorized)."""
    m = len(uv)
    if m <= n:
        return np.arange(m)
    W, H = size
    gx, gy = grid
    cx = np.clip((uv[:, 0] * gx / W).astype(int), 0, gx - 1)
    cy = np.clip((uv[:, 1] * gy / H).astype(int), 0, gy - 1)
    cell = cy * gx + cx
    order = np.argsort(cell, kind="stable")
    sorted_cell = cell[order]
    first = np.searchsorted(sorted_cell, sorted_cell, side="left")
    rank = np.empty(m, dtype=int)
    rank[order] = np.arange(m) - first  # position of each point within its cell
    pick = np.lexsort((cell, rank))[:n]
    return np.sort(pick)


class Tracks:
    """Tracked pixels ``uv`` (px), their target-feature ``ids`` and RANSAC ``misses``."""

    def __init__(self, uv: NDArray | None = None, ids: NDArray | None = None) -> None:
        self.uv = np.empty((0, 2)) if uv is None else uv
        self.ids = np.empty(0, dtype=np.int64) if ids is None else ids
        self.misses = np.zeros(len(self.ids), dtype=np.int64)

    def __len__(self) -> int:
        return len(self.ids)

    def keep(self, mask: NDArray) -> None:
        self.uv, self.ids, self.misses = self.uv[mask], self.ids[mask], self.misses[mask]

    def append(self, uv: NDArray, ids: NDArray, misses: int = 0) -> None:
        self.uv = np.concatenate([self.uv, uv])
        self.ids = np.concatenate([self.ids, ids])
        self.misses = np.concatenate([self.misses, np.full(len(ids), misses, dtype=np.int64)])

    def reanchor(self, uv: NDArray, ids: NDArray, max_px: float) -> int:
        """Move the tracks of target features ``ids`` to their fresh matches ``uv`` where these
        lie within ``max_px`` (farther: a different point, or a wrong match); returns how many
        moved."""
        order = np.argsort(self.ids)
        pos = order[np.searchsorted(self.ids, ids, sorter=order)]
        near = np.linalg.norm(self.uv[pos] - uv, axis=1) <= max_px
        self.uv[pos[near]] = uv[near]
        return int(np.count_nonzero(near))


#: Frames a background detection may lag behind before it is dropped unused (``replenish_wait``
#: off): its features would be tracked through all of them on the frame that collects it.
MAX_PENDING_FRAMES = 12


@dataclass
class _Pending:
    """A detection running in the background: features of ``gray0`` matched to the target
    (``future`` -> ``(uv, target ids)``), and the frames seen since."""

    future: Future[Found]
    gray0: NDArray[np.uint8]
    frames: list[NDArray[np.uint8]] = field(default_factory=list)


class Replenisher:
    """Detection of new features, in the step or in the background, and their checks."""

    def __init__(
        self, camera: PinholeCamera, config: ImageConfig, homing: HomingConfig,
        detect: Callable[..., Features],  # (gray, mask, scale=1.0)
    ) -> None:  # fmt: skip
        self.camera = camera
        self.config = config
        self.homing = homing
        self.detect = detect
        self.target: Features | None = None
        self.pending: _Pending | None = None
        self.executor: ThreadPoolExecutor | None = None
        self.last_error: str | None = None  # why a background detection failed
        self.n_dropped = 0  # background detections dropped unused (MAX_PENDING_FRAMES)

    def close(self) -> None:
        """Stop the thread (a running detection is let finish, not used)."""
        self.pending = None
        if self.executor is not None:
            self.executor.shutdown(wait=True)
            self.executor = None

    def detect_and_match(self, gray: NDArray[np.uint8], live_uv: NDArray) -> Found:
        """Features of ``gray`` away from ``live_uv`` matched to the target's: ``(uv, target
        ids)``. Reads only its arguments and the immutable target features (thread-safe)."""
        assert self.target is not None
        c = self.config
        # detect away from live tracks: their pixels dilated by a disc, inverted
        taken = np.zeros(gray.shape, dtype=np.uint8)
        px = np.clip(np.round(live_uv).astype(int), 0, [gray.shape[1] - 1, gray.shape[0] - 1])
        taken[px[:, 1], px[:, 0]] = 255
        r = max(1, round(c.min_spacing_px))
        disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        f_c = self.detect(gray, cv2.bitwise_not(cv2.dilate(taken, disc)))
        i_c, i_t = match_features(f_c, self.target, c.ratio, mutual=True)
        return f_c.uv[i_c], i_t

    def match_target(self, gray: NDArray[np.uint8]) -> Found:
        """Tracking by detection: features of the whole of ``gray`` matched to the target's
        one way (ratio test; a target feature claimed twice drops all its claims), as the
        initialization matches: ``(uv, target ids)``."""
        assert self.target is not None
        f_c = self.detect(gray, None, self.config.redetect_scale)
        i_c, i_t, _ = match_features_with(f_c, self.target, self.config.ratio, matching="one-way")
        i_c, i_t = unique_matches(i_c, i_t)
        return f_c.uv[i_c], i_t

    def merge(self, tracks: Tracks, uv: NDArray, i_t: NDArray) -> tuple[int, int]:
        """A detection's target matches into the tracks: a tracked target feature moves to its
        fresh match when within ``redetect_max_px`` (no drift; farther, the track or the match
        is wrong, and the estimates decide), the others
        become tracks while there is room, on probation: a new track the frame's estimates
        reject once is dropped (a wrong match does not linger for ``outlier_frames``).
        Returns (moved, added)."""
        c = self.config
        tracked = np.isin(i_t, tracks.ids)
        n_moved = (
            tracks.reanchor(uv[tracked], i_t[tracked], c.redetect_max_px) if tracked.any() else 0
        )
        free = ~tracked
        room = c.max_tracks - len(tracks)
        if room <= 0 or not free.any():
            return n_moved, 0
        cam = self.camera
        uv, i_t = uv[free], i_t[free]
        keep = spread_subset(uv, room, (int(cam.width), int(cam.height)), c.grid)
        tracks.append(uv[keep], i_t[keep], misses=c.outlier_frames - 1)
        return n_moved, len(keep)

    def transfer_tracks(
        self, tracks: Tracks, cmd: Command, core: VisualHomingController
    ) -> int:  # fmt: skip
        """Virtual points for the tracks that have none (a redetection's new tracks) and
        that this frame's estimates kept, by transfer with the estimate ``cmd`` (as
        :meth:`check` transfers a replenishment's features); returns how many got one."""
        assert self.target is not None
        if cmd.inlier_ids is None or not self.config.may_transfer(
            cmd.n_correspondences, cmd.n_inliers
        ):
            return 0
        cand = ~np.isin(tracks.ids, core.virtual_ids) & np.isin(tracks.ids, cmd.inlier_ids)
        if not cand.any():
            return 0
        x_c = self.camera.normalize(tracks.uv[cand])
        ids = tracks.ids[cand]
        ok = np.isfinite(x_c).all(axis=1)  # a lens model's valid radius
        if not ok.any():
            return 0
        x_t = self.camera.normalize(self.target.uv[ids[ok]])
        return core.add_points(x_c[ok], x_t, ids[ok]).n_added

    def start(self, gray: NDArray[np.uint8], live_uv: NDArray) -> None:
        if self.executor is None:
            self.executor = ThreadPoolExecutor(1, thread_name_prefix="epihome-replenish")
        fut = self.executor.submit(self.detect_and_match, gray, live_uv)
        self.pending = _Pending(fut, gray)

    def collect_due(self, starved: bool) -> bool:
        """Whether the pending detection is collected on this frame (``starved``: too few
        tracks to estimate without it); drops one that lags :data:`MAX_PENDING_FRAMES` frames
        behind when ``replenish_wait`` is off."""
        assert self.pending is not None
        c, n = self.config, len(self.pending.frames)
        if starved or (n >= c.replenish_latency_frames and c.replenish_wait):
            return True
        if n >= c.replenish_latency_frames and self.pending.future.done():
            return True
        if n >= max(MAX_PENDING_FRAMES, c.replenish_latency_frames):
            self.pending = None
            self.n_dropped += 1
        return False

    def collect(self) -> tuple[Found, float]:
        """The background detection's features, tracked to the current frame, and the ms
        spent waiting for it."""
        assert self.pending is not None
        pending, self.pending = self.pending, None
        tic = time.perf_counter()
        try:
            uv, ids = pending.future.result()
        except Exception as exc:  # noqa: BLE001 (a failed detection adds nothing, stops nothing)
            self.last_error = f"{type(exc).__name__}: {exc}"
            uv, ids = np.empty((0, 2)), np.empty(0, dtype=np.intp)
        wait_ms = 1e3 * (time.perf_counter() - tic)
        tracker = LKTracker(self.config.tracker)
        tracker.reset(pending.gray0)
        for g in pending.frames:
            res = tracker.track(g, uv)
            uv, ids = res.uv[res.ok], ids[res.ok]
        return (uv, ids), wait_ms

    def check(
        self, tracks: Tracks, uv: NDArray, i_t: NDArray, cmd: Command,
        core: VisualHomingController,
    ) -> tuple[int, int, int]:  # fmt: skip
        """Re-anchor, re-acquire or transfer found features (``uv`` px now, matched to target
        features ``i_t``) with the estimate ``cmd``; returns (added, re-acquired,
        re-anchored)."""
        assert self.target is not None
        c = self.config
        tracked = np.isin(i_t, tracks.ids)
        n_moved = 0
        if c.reanchor_every_s is not None and tracked.any():
            n_moved = tracks.reanchor(uv[tracked], i_t[tracked], c.reanchor_max_px)
        if not c.replenish:  # a re-anchoring's new matches are not added either
            return 0, 0, n_moved
        free = ~tracked  # a target feature is tracked at most once
        uv, i_t = uv[free], i_t[free]
        room = c.max_tracks - len(tracks)
        if len(i_t) == 0 or room <= 0:
            return 0, 0, n_moved
        cam = self.camera
        size = (int(cam.width), int(cam.height))
        x_c = cam.normalize(uv)
        finite = np.isfinite(x_c).all(axis=1)  # a lens model's valid radius
        if not finite.all():
            uv, i_t, x_c = uv[finite], i_t[finite], x_c[finite]
        known = np.isin(i_t, core.virtual_ids)
        # re-acquire: the target feature has a virtual point; check it against E_cv now
        n_reacq = 0
        if np.any(known) and cmd.E_cv is not None:
            xc_k, xv_k, ids_k = core.matched(x_c[known], i_t[known])
            d_px = sampson_distance(cmd.E_cv, xc_k, xv_k) * self.homing.focal_px
            ok = d_px <= 3.0 * self.homing.threshold_px
            uv_ok, ids_ok = uv[known][ok], ids_k[ok]
            keep = spread_subset(uv_ok, room, size, c.grid)  # at most max_tracks in all
            tracks.append(uv_ok[keep], ids_ok[keep])
            n_reacq, room = len(keep), room - len(keep)
        if room <= 0 or not c.may_transfer(cmd.n_correspondences, cmd.n_inliers):
            return 0, n_reacq, n_moved
        new = ~known
        rep = core.add_points(x_c[new], cam.normalize(self.target.uv[i_t[new]]), i_t[new])
        if not rep.n_added:
            return 0, n_reacq, n_moved
        # every transferred point keeps its virtual point (re-acquirable later); at most
        # `room` of them become tracks now
        pos = np.flatnonzero(new)[np.isin(i_t[new], rep.added_ids)]
        pos = pos[spread_subset(uv[pos], room, size, c.grid)]
        tracks.append(uv[pos], i_t[pos])
        return len(pos), n_reacq, n_moved
