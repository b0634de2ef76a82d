"""The image-based controller: camera images in, ``(v, omega)`` and a status out.

The code a real robot runs (it knows nothing of the simulator). It wires image stages to the
correspondence controller :class:`~epihome.pipeline.homing.VisualHomingController`::

    initialize(target_image, first_image):
        features (SIFT or ORB) in both -> ratio test + mutual check -> robust E_ct0 ->
        virtual target; the current keypoints that got a virtual point become the tracks
        (at most ``max_tracks``, spread over the image)
    step(image, t):
        pyramidal LK from the previous image (forward-backward check) -> normalized points ->
        robust E_cv -> state -> observer -> law; tracks that leave the image, fail the check
        or are rejected by RANSAC ``outlier_frames`` times in a row are dropped;
        replenishment when fewer than ``replenish_below`` tracks remain (below)

Ids. A track's id is the index of the *target-image feature* it was matched to, so the
target feature, its virtual point and the track share one name for the whole run.

Replenishment (beyond the published method, which stops once too few correspondences
remain). New features are detected in the current image away from the live tracks and matched
to the target image's features. A match whose target feature already has a virtual point
(its track was lost) is *re-acquired* if it is consistent with the current ``E_cv`` estimate;
a match to a target feature without one gets a new virtual point by transfer with the current
state estimate (:meth:`VisualHomingController.add_points`: epipolar check against the estimated
``E_ct``, conditioning check). Attempts are at least ``replenish_every_s`` apart.

The detection and matching (80-110 ms at 640 x 480 here: SIFT 65-90 ms, matching about 18 ms;
more than a frame at 12 Hz) run in a background thread: started on frame ``k``, collected on
frame ``k + replenish_latency_frames`` (waiting only if not done yet), the new features are
tracked with LK through the frames in between and checked with that frame's estimate.
Collecting on a fixed frame, not "when done", keeps a run the same whatever the machine's load.
With ``replenish_latency_frames=0``, or when too few tracks remain to estimate at all, it runs
inside the step.

Re-anchoring (``ImageConfig.reanchor_every_s``, default every 2 s, beyond the published
method). LK drifts (0.76 px median from the truth after 30 s); a background detection over
the whole image, matched to the target, moves each track to the fresh match of its target
feature when within ``reanchor_max_px`` (0.13 px after 30 s), which lets the position floor
be 3 mm instead of 1 cm.

Refinement of the virtual target (``ImageConfig.refine_target``, beyond the published
method). Each time the estimated distance has shrunk to ``refine_ratio`` of the distance the
virtual target was last built at, the tracks (each named after its target feature, so each a
current/target match) give a new ``E_ct``; if its reading agrees with the filtered state, the
virtual target is rebuilt from it (:meth:`VisualHomingController.refine_target`) and tracks
left without a virtual point are dropped.

:meth:`ImageHomingController.step` never raises: a wrong image (size, type, NaN) or any
failure returns zero velocity and a status; the per-frame details are in :attr:`last_frame`.
"""

from __future__ import annotations

import math
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from epihome.checks import check_fields, checked, choice, flag, integer, number
from epihome.errors import InvalidParameterError, NoConsensusError, TooFewPointsError
from epihome.estimation.base import sampson_distance
from epihome.perception.camera import PinholeCamera
from epihome.perception.features import (
    MATCHINGS,
    Features,
    detect_features,
    match_features,
    match_features_with,
)
from epihome.perception.tracking import LKTracker, TrackerConfig
from epihome.pipeline.controller import History
from epihome.pipeline.homing import (
    NOT_INITIALIZED,
    TOO_FEW,
    Command,
    HomingConfig,
    Initialization,
    TargetRefinement,
    VisualHomingController,
)

#: Default ``HomingConfig.position_floor_m`` on images (m): tracked features drift from their
#: true projections (median 0.4 px after 1 s, 1.0 px after 20 s of a run, measured against the
#: rendered truth), an error that is correlated from frame to frame; without a floor the state
#: filter became overconfident near the target (1-sigma 0.02 mm against a true error of 2 cm),
#: gated out the correct measurements and re-initialized with a jump.
IMAGE_POSITION_FLOOR_M = 0.01
#: The same default when the tracks are re-anchored (``ImageConfig.reanchor_every_s``): their
#: drift no longer accumulates. Measured (``benchmarks/image_sweep.py``, 13 runs): 3 mm with
#: re-anchoring every 2 s ended 1.7-5.5 mm from the goal (median 2.3 mm); 3 mm without it
#: let the filter become overconfident and one run "arrived" 0.89 m away.
REANCHORED_POSITION_FLOOR_M = 0.003


_COUNT = integer(lo=1)


@dataclass(frozen=True)
class ImageConfig:
    """Image stages of :class:`ImageHomingController`.

    ``features``: ``"sift"`` or ``"orb"``; ``max_features`` per image; ``ratio`` of Lowe's test;
    ``matching`` of the target matches at initialization (``"two-way"``, ``"mutual"``,
    ``"one-way"`` or ``"auto"``: two-way, looser while fewer than 30 survive; see
    :mod:`epihome.perception.features`; replenishment always matches two-way, as it adds points
    to an estimate that already runs).
    ``max_tracks``: most points tracked at once (spread over a ``grid`` of cells);
    ``min_tracks``: fewer tracks with a virtual point than this stops the robot ("too few
    correspondences"; a robust E from fewer is not trustworthy).
    ``outlier_frames``: a track rejected by RANSAC this many frames in a row is dropped.
    ``replenish`` (ours; off = the published method), ``replenish_below`` (tracks with a
    virtual point), ``replenish_every_s``, ``min_spacing_px`` of new features from live tracks,
    ``transfer_min_inliers``: new virtual points are transferred only from an estimate with at
    least this many inliers (a transfer bakes the state's error at that time into the points
    for the rest of the run; re-acquiring a known point needs no transfer and is always on);
    while fewer correspondences than that remain (a run starved of points), an estimate that
    at least ``starved_min_inliers`` and 90% of them support is enough. Measured on 12 starts
    around the published ones (4x gains): with 40 alone, starts that began with 36 virtual
    points never transferred, fell to 19-23 tracks and 1 of 12 ended on a wrong E_cv.
    ``replenish_latency_frames``: frames between starting a replenishment's detection in the
    background and using its features (0: in the step itself; see the module docstring).
    ``refine_target`` (ours, off by default): rebuild the virtual target from closer views
    (see :meth:`VisualHomingController.refine_target`), tried every ``refine_every_s`` once the
    estimated distance is below ``refine_ratio`` times the distance it was last built at. Off
    because it measured no gain (``benchmarks/image_sweep.py``, 13 runs: median 8.88 against
    8.33 mm, worst 17.1 against 17.7 mm): the final error is the tracks' drift near the goal,
    which a target rebuilt from the same tracks keeps.
    ``reanchor_every_s`` (ours; None = off): that often, features detected over the whole
    image and matched to the target re-anchor the tracks of the same target features (a
    track moves to its fresh match when within ``reanchor_max_px``), so LK drift does not
    accumulate; it runs as a background replenishment does, when none is due. With it the
    default position floor is :data:`REANCHORED_POSITION_FLOOR_M` (3 mm) instead of
    :data:`IMAGE_POSITION_FLOOR_M` (1 cm). Measured on the 13-run sweep: median final error
    2.33 mm (worst 5.49 mm, heading within 0.05 deg) against 8.33 mm (17.66 mm, 0.15 deg)
    without.
    """

    features: str = checked("sift", choice(("sift", "orb")))
    max_features: int = checked(3000, _COUNT)
    ratio: float = checked(0.8, number(lo=0.0, lo_open=True, hi=1.0, example="0.8"))
    matching: str = checked("two-way", choice((*MATCHINGS, "auto")))
    max_tracks: int = checked(300, _COUNT)
    min_tracks: int = checked(12, _COUNT)
    grid: tuple[int, int] = (8, 6)
    outlier_frames: int = checked(3, _COUNT)
    replenish: bool = checked(True, flag())
    replenish_below: int = checked(120, _COUNT)
    replenish_every_s: float = checked(1.0, number("s", lo=0.0))
    transfer_min_inliers: int = checked(40, _COUNT)
    starved_min_inliers: int = checked(20, _COUNT)
    min_spacing_px: float = checked(8.0, number("px", lo=0.0))
    replenish_latency_frames: int = checked(
        2, integer("frames", lo=0, example="0 (in the step) or 2")
    )
    refine_target: bool = checked(False, flag())
    reanchor_every_s: float | None = checked(2.0, number("s", positive=True, optional=True))
    reanchor_max_px: float = checked(2.0, number("px", positive=True))
    refine_ratio: float = checked(0.6, number(lo=0.0, lo_open=True, hi=1.0, hi_open=True))
    refine_every_s: float = checked(2.0, number("s", lo=0.0))
    tracker: TrackerConfig = field(default_factory=TrackerConfig)

    def __post_init__(self) -> None:
        check_fields(self)

    def may_transfer(self, n_correspondences: int, n_inliers: int) -> bool:
        """Whether an estimate supported by ``n_inliers`` of ``n_correspondences`` may
        transfer new virtual points (``transfer_min_inliers``, or, while starved of points,
        ``starved_min_inliers`` and 90%)."""
        if n_inliers >= self.transfer_min_inliers:
            return True
        starved = n_correspondences < self.transfer_min_inliers
        return starved and n_inliers >= max(self.starved_min_inliers, 0.9 * n_correspondences)

    @classmethod
    def published(cls, **kw: object) -> ImageConfig:
        """The published pipeline: no replenishment, no re-anchoring."""
        kw = {"reanchor_every_s": None, **kw}
        return cls(replenish=False, **kw)  # type: ignore[arg-type]


@dataclass(frozen=True)
class ImageInitialization:
    """Outcome of :meth:`ImageHomingController.initialize`."""

    n_target_features: int
    n_current_features: int
    n_matches: int
    n_tracks: int
    core: Initialization


@dataclass(frozen=True, eq=False)
class FrameInfo:
    """Per-frame details of :meth:`ImageHomingController.step` (px in OpenCV convention).

    ``uv``, ``ids``: the tracks after this frame; ``inlier``: RANSAC kept the track this frame;
    ``lost_uv``: tracks dropped this frame (for drawing); ``n_added`` and ``n_reacquired``:
    replenishment this frame; times in ms: ``track_ms`` (LK + checks), ``control_ms``
    (estimation + state + observer + law), ``replenish_ms`` (in this step: starting or
    collecting a background replenishment, or a whole one run in the step), of which
    ``replenish_wait_ms`` waiting for the background thread, ``total_ms``; ``virtual_uv``:
    where the virtual camera (the target's K) sees the tracks that have a virtual point (px;
    None on a stop), for drawing.
    """

    uv: NDArray
    ids: NDArray
    inlier: NDArray
    lost_uv: NDArray
    n_added: int = 0
    n_reacquired: int = 0
    track_ms: float = 0.0
    control_ms: float = 0.0
    replenish_ms: float = 0.0
    replenish_wait_ms: float = 0.0
    total_ms: float = 0.0
    virtual_uv: NDArray | None = None

    @property
    def n_tracked(self) -> int:
        return int(len(self.ids))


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


@dataclass
class _Pending:
    """A replenishment detecting in the background: features of ``gray0`` matched to the
    target (``future`` -> ``(uv, target ids)``), and the frames seen since."""

    future: Future[tuple[NDArray, NDArray]]
    gray0: NDArray[np.uint8]
    frames: list[NDArray[np.uint8]] = field(default_factory=list)


class ImageHomingController:
    """Drives the robot to the pose of a target image from camera images.

    ``camera``: the controller's camera model in OpenCV pixel coordinates (origin at the
    centre of the top-left pixel; e.g. :func:`~epihome.world.room.world_camera`, or a
    calibration). ``homing``: the correspondence controller's settings (its ``focal_px`` is
    set from the camera so that ``threshold_px`` is in this camera's pixels).

    Holds a background thread for replenishment once one has started: :meth:`close` it, or
    use the controller as a context manager.
    """

    def __init__(
        self,
        camera: PinholeCamera,
        homing: HomingConfig | None = None,
        image: ImageConfig | None = None,
    ) -> None:
        if tuple(camera.origin_px) != (0.0, 0.0):  # type: ignore[arg-type]
            raise InvalidParameterError(
                "the image controller's camera must use OpenCV pixels (origin_px=(0, 0)), got "
                f"origin_px={camera.origin_px}"
            )
        self.camera = camera
        self.image_config = image or ImageConfig()
        homing = homing or HomingConfig()
        if homing.position_floor_m is None:
            reanchored = self.image_config.reanchor_every_s is not None
            floor = REANCHORED_POSITION_FLOOR_M if reanchored else IMAGE_POSITION_FLOOR_M
            homing = replace(homing, position_floor_m=floor)
        self.homing_config = replace(homing, focal_px=float(camera.fx))
        self.core = VisualHomingController(self.homing_config)
        self.history = History()
        self.tracker = LKTracker(self.image_config.tracker)
        self.init: ImageInitialization | None = None
        self.last_frame: FrameInfo | None = None
        #: the matching strategy of the last initialization (ImageConfig.matching "auto" says)
        self.matching_used: str | None = None
        self.n_added_total = 0
        self.n_reacquired_total = 0
        self.n_replenishments = 0  # attempts that added or re-acquired at least one track
        self.n_refinements = 0  # virtual targets rebuilt from closer views (refine_target)
        self.n_reanchored_total = 0  # tracks moved to a fresh match (reanchor_every_s)
        self._last_reanchor_t = -math.inf
        #: the last attempt of refine_target (a TargetRefinement: accepted, or why not)
        self.last_refinement: TargetRefinement | None = None
        self._refine_rho: float | None = None
        self._last_refine_t = 0.0
        self._target: Features | None = None
        self._uv = np.empty((0, 2))
        self._ids = np.empty(0, dtype=np.int64)
        self._misses = np.empty(0, dtype=np.int64)
        self._last_replenish_t = -math.inf
        self._last_ok: Command | None = None
        self._executor: ThreadPoolExecutor | None = None
        self._pending: _Pending | None = None
        self.last_replenish_error: str | None = None  # why a background detection failed

    @property
    def target_features(self) -> Features | None:
        """The target image's features (a track's id indexes them), once initialized."""
        return self._target

    def close(self) -> None:
        """Stop the replenishment thread (a running detection is let finish, not used); every
        later :meth:`step` returns status ``"closed"`` and starts nothing."""
        self.core.close()
        self._pending = None
        if self._executor is not None:
            self._executor.shutdown(wait=True)
            self._executor = None

    @property
    def closed(self) -> bool:
        return self.core.closed

    @property
    def filter(self) -> Any:
        """The state filter of the correspondence controller (None when off)."""
        return self.core.filter

    def __enter__(self) -> ImageHomingController:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ helpers
    def _gray(self, image: ArrayLike) -> NDArray[np.uint8]:
        """The image as ``(H, W)`` uint8 grey, checked against the camera size."""
        img = np.asarray(image)
        W, H = int(self.camera.width), int(self.camera.height)
        if img.ndim not in (2, 3) or img.shape[:2] != (H, W):
            raise InvalidParameterError(
                f"image has shape {img.shape}, the camera model is {W}x{H} px: pass images of "
                "that size or a camera model of the image's size"
            )
        if img.dtype != np.uint8:
            raise InvalidParameterError(
                f"image must be 8-bit (uint8), got {img.dtype}; convert it, e.g. "
                "(img * 255).astype(np.uint8) for floats in [0, 1]"
            )
        if img.ndim == 3:
            if img.shape[2] not in (3, 4):
                raise InvalidParameterError(
                    f"colour images must have 3 (RGB) or 4 (RGBA) channels, got {img.shape[2]}"
                )
            return cv2.cvtColor(
                img, cv2.COLOR_RGB2GRAY if img.shape[2] == 3 else cv2.COLOR_RGBA2GRAY
            )
        # a copy: the tracker and a background replenishment keep this frame, and a camera
        # driver may reuse its buffer for the next one
        return np.array(img, order="C", copy=True)

    def _detect(self, gray: NDArray[np.uint8], mask: NDArray | None = None) -> Features:
        c = self.image_config
        f = detect_features(gray, c.features, c.max_features, mask)
        if self.camera.distortion is None or not len(f):
            return f
        # a pixel the lens model cannot invert (beyond its valid radius) has no ray
        return f.subset(np.flatnonzero(np.isfinite(self.camera.normalize(f.uv)).all(axis=1)))

    # ------------------------------------------------------------------ initialization
    def initialize(
        self, target_image: ArrayLike, current_image: ArrayLike, t: float = 0.0
    ) -> ImageInitialization:
        """Match the target image with the first current image and build the virtual target.
        Raises on failure (the robot has not moved; there is nothing to servo to)."""
        if self.closed:
            raise InvalidParameterError("the controller is closed: build a new one")
        g_t = self._gray(target_image)
        g_c = self._gray(current_image)
        c = self.image_config
        f_t = self._detect(g_t)
        f_c = self._detect(g_c)
        i_c, i_t, used = match_features_with(f_c, f_t, c.ratio, matching=c.matching)
        if used == "one-way":  # a target feature claimed twice is ambiguous: drop all its claims
            ids, counts = np.unique(i_t, return_counts=True)
            once = np.isin(i_t, ids[counts == 1])
            i_c, i_t = i_c[once], i_t[once]
        self.matching_used = used
        need = self.core.ct_estimator.min_points
        if len(i_c) < max(need, 8):
            raise TooFewPointsError(
                f"only {len(i_c)} matches between the target image ({len(f_t)} features) and "
                f"the current image ({len(f_c)}); need {max(need, 8)}: is the target in view? "
                "(a wider lens, a textured scene or a closer start helps)"
            )
        cam = self.camera
        try:
            core_init = self.core.initialize(
                cam.normalize(f_c.uv[i_c]), cam.normalize(f_t.uv[i_t]), i_t, t
            )
        except NoConsensusError as exc:
            raise NoConsensusError(
                f"the {len(i_c)} matches between the target and the current image agree on no "
                f"relative pose ({exc}): is the target in view?"
            ) from exc
        # the tracks: matches with a virtual point (at the goal: with a target position)
        core = self.core
        has_virtual = np.isin(i_t, core.target_ids if core.at_goal else core.virtual_ids)
        uv, ids = f_c.uv[i_c][has_virtual], i_t[has_virtual]
        keep = spread_subset(uv, c.max_tracks, (int(cam.width), int(cam.height)), c.grid)
        self._target = f_t
        self._uv, self._ids = uv[keep], ids[keep]
        self._misses = np.zeros(len(keep), dtype=np.int64)
        self.tracker.reset(g_c)
        self._last_replenish_t = float(t)
        self._last_ok = None
        self._pending = None  # a detection from an earlier run is not used
        self.n_added_total = self.n_reacquired_total = self.n_replenishments = 0
        self.n_refinements = 0
        self.n_reanchored_total = 0
        self._last_reanchor_t = float(t)
        self._refine_rho = None
        self._last_refine_t = float(t)
        self.last_refinement = None
        self.history.clear()
        self.init = ImageInitialization(len(f_t), len(f_c), len(i_c), len(keep), core_init)
        self.last_frame = FrameInfo(
            self._uv.copy(), self._ids.copy(), np.ones(len(keep), dtype=bool), np.empty((0, 2))
        )
        return self.init

    # ------------------------------------------------------------------ the control step
    def step(
        self, image: ArrayLike, t: float, motion: tuple[float, float] | None = None,
        gap_s: float | None = None,
    ) -> Command:  # fmt: skip
        """One frame at time ``t`` (s) -> command. Never raises; ``status`` says why a
        command is zero. ``motion``: the robot's measured mean ``(v, omega)`` since the last
        frame when the commands are not what moved it (open loop; see
        :meth:`VisualHomingController.step`). ``gap_s``: a longer gap since the last frame to
        accept for this frame (s; see :meth:`VisualHomingController.admit`)."""
        tic = time.perf_counter()
        sup = self.core.supervisor  # the same supervisor in front of every command
        cmd = sup.admit(t, gap_s)  # closed, or a timestamp that is not usable
        if cmd is not None:
            cmd = self._stopped(cmd, tic)
        else:
            try:
                cmd = self._step(image, float(t), tic, motion)
            except Exception as exc:  # noqa: BLE001 (the robot must get a stop, not a traceback)
                cmd = self._stopped(sup.failure(exc, n_correspondences=len(self._ids)), tic)
        self.history.append(t, cmd)
        return cmd

    def note_stop(self, t: float | None = None) -> None:
        """The robot was stopped upstream (e.g. a bad image): predict with zero velocity."""
        self.core.note_stop(t)

    def _stop(self, status: str, message: str, tic: float) -> Command:
        cmd = self.core.supervisor.stop(status, message, n_correspondences=len(self._ids))
        return self._stopped(cmd, tic)

    def _stopped(self, cmd: Command, tic: float) -> Command:
        ms = 1e3 * (time.perf_counter() - tic)
        self.last_frame = FrameInfo(
            self._uv.copy(), self._ids.copy(), np.zeros(len(self._ids), dtype=bool),
            np.empty((0, 2)), total_ms=ms,
        )  # fmt: skip
        return cmd

    def _step(
        self, image: ArrayLike, t: float, tic: float, motion: tuple[float, float] | None = None
    ) -> Command:
        if self.init is None:
            return self._stop(NOT_INITIALIZED, "call initialize() with the target image first", tic)
        gray = self._gray(image)
        res = self.tracker.track(gray, self._uv)
        lost_uv = res.uv[~res.ok]
        self._uv, self._ids, self._misses = res.uv[res.ok], self._ids[res.ok], self._misses[res.ok]
        t_track = time.perf_counter()
        c = self.image_config
        n_added = n_reacq = 0
        wait_ms = 0.0
        found = None  # (uv, target ids) of a replenishment, to check with this frame's estimate
        if self._pending is not None:
            self._pending.frames.append(gray)
            if (
                len(self._pending.frames) >= c.replenish_latency_frames
                or len(self._ids) < c.min_tracks
            ):  # fmt: skip
                found, wait_ms = self._collect()
        if len(self._ids) < c.min_tracks and c.replenish and self._last_ok is not None:
            # too few to estimate: replenish now, from the last good estimate
            self._last_replenish_t = float(t)
            if found is None:
                found = self._detect_and_match(gray, self._uv)
            n_added, n_reacq = self._add_found(*found, self._last_ok)
            found = None
        t_pre = time.perf_counter()
        if len(self._ids) < c.min_tracks:
            return self._stop(
                TOO_FEW, f"{len(self._ids)} tracked points with a virtual partner, fewer than "
                f"min_tracks = {self.image_config.min_tracks}", tic,
            )  # fmt: skip
        x_c = self.camera.normalize(self._uv)
        if self.camera.distortion is not None:  # tracked beyond the lens model's valid radius
            ok = np.isfinite(x_c).all(axis=1)
            if not ok.all():
                self._uv, self._ids, self._misses = self._uv[ok], self._ids[ok], self._misses[ok]
                x_c = x_c[ok]
        cmd = self.core.control(x_c, self._ids, t, motion)
        t_ctrl = time.perf_counter()
        inlier = np.zeros(len(self._ids), dtype=bool)
        if cmd.inlier_ids is not None:
            inlier = np.isin(self._ids, cmd.inlier_ids)
            self._misses = np.where(inlier, 0, self._misses + 1)
            drop = self._misses >= self.image_config.outlier_frames
            if np.any(drop):
                lost_uv = np.concatenate([lost_uv, self._uv[drop]])
                self._uv, self._ids = self._uv[~drop], self._ids[~drop]
                self._misses, inlier = self._misses[~drop], inlier[~drop]
        measured = cmd.ok and not cmd.coasting  # a state read from this frame
        if measured:
            self._last_ok = cmd
        if (
            c.replenish and measured and self._pending is None and found is None
            and len(self._ids) < c.replenish_below
            and float(t) - self._last_replenish_t >= c.replenish_every_s
        ):  # fmt: skip
            self._last_replenish_t = float(t)
            if c.replenish_latency_frames == 0:
                found = self._detect_and_match(gray, self._uv)
            else:
                self._start(gray)
        elif (
            c.reanchor_every_s is not None and measured and self._pending is None
            and found is None and float(t) - self._last_reanchor_t >= c.reanchor_every_s
        ):  # fmt: skip
            self._last_reanchor_t = float(t)  # the whole image: the live tracks too
            if c.replenish_latency_frames == 0:
                found = self._detect_and_match(gray, np.empty((0, 2)))
            else:
                self._start(gray, np.empty((0, 2)))
        if found is not None and measured:
            added = self._add_found(*found, cmd)
            n_added, n_reacq = n_added + added[0], n_reacq + added[1]
            inlier = np.concatenate([inlier, np.ones(sum(added), dtype=bool)])
        if measured and c.refine_target:
            inlier = self._maybe_refine(cmd, t, inlier)
        t_end = time.perf_counter()
        self.last_frame = FrameInfo(
            self._uv.copy(), self._ids.copy(), inlier, lost_uv, n_added, n_reacq,
            track_ms=1e3 * (t_track - tic), control_ms=1e3 * (t_ctrl - t_pre),
            replenish_ms=1e3 * (t_pre - t_track + t_end - t_ctrl), replenish_wait_ms=wait_ms,
            total_ms=1e3 * (t_end - tic), virtual_uv=self._virtual_uv(),
        )  # fmt: skip
        return cmd

    def _maybe_refine(self, cmd: Command, t: float, inlier: NDArray) -> NDArray:
        """Rebuild the virtual target from this view once the robot is ``refine_ratio`` closer
        than where it was last built (at most every ``refine_every_s``); tracks left without a
        virtual point are dropped. Returns the ``inlier`` flags of the remaining tracks."""
        c = self.image_config
        if not math.isfinite(cmd.rho_hat):
            return inlier
        if self._refine_rho is None:  # the first measured frame: the t = 0 target's distance
            self._refine_rho = cmd.rho_hat
        if not (
            cmd.rho_hat <= c.refine_ratio * self._refine_rho
            and t - self._last_refine_t >= c.refine_every_s
        ):
            return inlier
        self._last_refine_t = t
        x_c = self.camera.normalize(self._uv)
        ok = np.isfinite(x_c).all(axis=1)  # a lens model's valid radius
        rep = self.core.refine_target(x_c[ok], self._ids[ok])
        self.last_refinement = rep
        if not rep.accepted:
            return inlier
        self.n_refinements += 1
        self._refine_rho = cmd.rho_hat
        keep = np.isin(self._ids, self.core.virtual_ids)
        self._uv, self._ids, self._misses = self._uv[keep], self._ids[keep], self._misses[keep]
        return inlier[keep]

    def _virtual_uv(self) -> NDArray:
        """Pixels of the live tracks' virtual points through the camera's K (pinhole: the
        virtual view is a perfect camera)."""
        _, x_v, _ = self.core.matched(self._uv, self._ids)
        K = self.camera.K
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = x_v[:, :2] / x_v[:, 2:3]
        return xy @ K[:2, :2].T + K[:2, 2]

    # ------------------------------------------------------------------ replenishment
    def _detect_and_match(
        self, gray: NDArray[np.uint8], live_uv: NDArray
    ) -> tuple[NDArray, NDArray[np.intp]]:
        """Features of ``gray`` away from ``live_uv`` matched to the target's: ``(uv, target
        ids)``. Reads only its arguments and the immutable target features (thread-safe)."""
        assert self._target is not None
        c = self.image_config
        # detect away from live tracks: their pixels dilated by a disc, inverted
        taken = np.zeros(gray.shape, dtype=np.uint8)
        px = np.clip(np.round(live_uv).astype(int), 0, [gray.shape[1] - 1, gray.shape[0] - 1])
        taken[px[:, 1], px[:, 0]] = 255
        r = max(1, round(c.min_spacing_px))
        disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        f_c = self._detect(gray, cv2.bitwise_not(cv2.dilate(taken, disc)))
        i_c, i_t = match_features(f_c, self._target, c.ratio, mutual=True)
        return f_c.uv[i_c], i_t

    def _start(self, gray: NDArray[np.uint8], away_from: NDArray | None = None) -> None:
        if self.closed:
            return
        if self._executor is None:
            self._executor = ThreadPoolExecutor(1, thread_name_prefix="epihome-replenish")
        live = self._uv.copy() if away_from is None else away_from
        fut = self._executor.submit(self._detect_and_match, gray, live)
        self._pending = _Pending(fut, gray)

    def _collect(self) -> tuple[tuple[NDArray, NDArray[np.intp]], float]:
        """The background replenishment's features, tracked to the current frame, and the ms
        spent waiting for it."""
        assert self._pending is not None
        pending, self._pending = self._pending, None
        tic = time.perf_counter()
        try:
            uv, ids = pending.future.result()
        except Exception as exc:  # noqa: BLE001 (a failed detection adds nothing, stops nothing)
            self.last_replenish_error = f"{type(exc).__name__}: {exc}"
            uv, ids = np.empty((0, 2)), np.empty(0, dtype=np.intp)
        wait_ms = 1e3 * (time.perf_counter() - tic)
        tracker = LKTracker(self.image_config.tracker)
        tracker.reset(pending.gray0)
        for g in pending.frames:
            res = tracker.track(g, uv)
            uv, ids = res.uv[res.ok], ids[res.ok]
        return (uv, ids), wait_ms

    def _add_found(self, uv: NDArray, i_t: NDArray[np.intp], cmd: Command) -> tuple[int, int]:
        """Re-acquire or transfer found features (``uv`` px now, matched to target features
        ``i_t``) with the estimate ``cmd``; returns (added, re-acquired)."""
        n_added, n_reacq = self._check_found(uv, i_t, cmd)
        self.n_added_total += n_added
        self.n_reacquired_total += n_reacq
        self.n_replenishments += int(n_added + n_reacq > 0)
        return n_added, n_reacq

    def _check_found(self, uv: NDArray, i_t: NDArray[np.intp], cmd: Command) -> tuple[int, int]:
        assert self._target is not None
        c = self.image_config
        tracked = np.isin(i_t, self._ids)
        if c.reanchor_every_s is not None and tracked.any():
            self._reanchor(uv[tracked], i_t[tracked])
        if not c.replenish:  # a re-anchoring's new matches are not added either
            return 0, 0
        free = ~tracked  # a target feature is tracked at most once
        uv, i_t = uv[free], i_t[free]
        room = c.max_tracks - len(self._ids)
        if len(i_t) == 0 or room <= 0:
            return 0, 0
        cam = self.camera
        size = (int(cam.width), int(cam.height))
        x_c = cam.normalize(uv)
        finite = np.isfinite(x_c).all(axis=1)  # a lens model's valid radius
        if not finite.all():
            uv, i_t, x_c = uv[finite], i_t[finite], x_c[finite]
        known = np.isin(i_t, self.core.virtual_ids)
        # re-acquire: the target feature has a virtual point; check it against E_cv now
        n_reacq = 0
        if np.any(known) and cmd.E_cv is not None:
            xc_k, xv_k, ids_k = self.core.matched(x_c[known], i_t[known])
            d_px = sampson_distance(cmd.E_cv, xc_k, xv_k) * self.homing_config.focal_px
            ok = d_px <= 3.0 * self.homing_config.threshold_px
            uv_ok, ids_ok = uv[known][ok], ids_k[ok]
            keep = spread_subset(uv_ok, room, size, c.grid)  # at most max_tracks in all
            self._append(uv_ok[keep], ids_ok[keep])
            n_reacq, room = len(keep), room - len(keep)
        if room <= 0 or not c.may_transfer(cmd.n_correspondences, cmd.n_inliers):
            return 0, n_reacq
        new = ~known
        rep = self.core.add_points(x_c[new], cam.normalize(self._target.uv[i_t[new]]), i_t[new])
        if not rep.n_added:
            return 0, n_reacq
        # every transferred point keeps its virtual point (re-acquirable later); at most
        # `room` of them become tracks now
        pos = np.flatnonzero(new)[np.isin(i_t[new], rep.added_ids)]
        pos = pos[spread_subset(uv[pos], room, size, c.grid)]
        self._append(uv[pos], i_t[pos])
        return len(pos), n_reacq

    def _reanchor(self, uv: NDArray, ids: NDArray) -> None:
        """Move the tracks of target features ``ids`` to their fresh matches ``uv`` where these
        lie within ``reanchor_max_px`` (farther: a different point, or a wrong match)."""
        order = np.argsort(self._ids)
        pos = order[np.searchsorted(self._ids, ids, sorter=order)]
        near = np.linalg.norm(self._uv[pos] - uv, axis=1) <= self.image_config.reanchor_max_px
        self._uv[pos[near]] = uv[near]
        self.n_reanchored_total += int(np.count_nonzero(near))

    def _append(self, uv: NDArray, ids: NDArray) -> None:
        self._uv = np.concatenate([self._uv, uv])
        self._ids = np.concatenate([self._ids, ids])
        self._misses = np.concatenate([self._misses, np.zeros(len(ids), dtype=np.int64)])


__all__ = [
    "IMAGE_POSITION_FLOOR_M",
    "REANCHORED_POSITION_FLOOR_M",
    "FrameInfo",
    "ImageConfig",
    "ImageHomingController",
    "ImageInitialization",
]
