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

With ``ImageConfig.calibrate_mount`` the camera's pitch and roll are first read from a short
arc out and back (:mod:`epihome.pipeline.mount_turn`): ``initialize`` only checks that the
target is in view, ``step`` drives the manoeuvre, then builds the virtual target with the
calibrated mount on the frame where it ends and goes on homing from that frame.

Tracks are named after the target feature they were matched to; replenishment (new tracks,
re-acquired lost ones) and re-anchoring (drift removed) are beyond the published method and
live in :mod:`epihome.pipeline.replenish`.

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

import hashlib
import math
import time
from dataclasses import replace
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from epihome.closing import Closing
from epihome.errors import EpihomeError, InvalidParameterError, NoConsensusError, TooFewPointsError
from epihome.perception.camera import PinholeCamera
from epihome.perception.features import (
    Features,
    detect_features,
    match_features_with,
    unique_matches,
)
from epihome.perception.tracking import LKTracker
from epihome.pipeline.command import CALIBRATING, MOUNT_UNCALIBRATED, OK
from epihome.pipeline.controller import History
from epihome.pipeline.homing import (
    NOT_INITIALIZED,
    TOO_FEW,
    Command,
    HomingConfig,
    TargetRefinement,
    VisualHomingController,
)
from epihome.pipeline.image_config import (
    IMAGE_POSITION_FLOOR_M,
    REANCHORED_POSITION_FLOOR_M,
    FrameInfo,
    ImageConfig,
    ImageInitialization,
)
from epihome.pipeline.inputs import as_gray
from epihome.pipeline.mount_turn import MountTurn, MountTurnReport, mount_turn_of
from epihome.pipeline.replenish import Found, Replenisher, Tracks, spread_subset
from epihome.threads import one_blas_thread


class ImageHomingController(Closing):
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
        reading = True if homing.target_reading is None else homing.target_reading  # images: on
        self.homing_config = replace(homing, focal_px=float(camera.fx), target_reading=reading)
        self.core = VisualHomingController(self.homing_config)
        self.history = History()
        self.tracker = LKTracker(self.image_config.tracker)
        self.init: ImageInitialization | None = None
        self.last_frame: FrameInfo | None = None
        self._now = math.nan  # the time the command being computed is for (s)
        self._flow_px = 0.0  # median track motion of the last frame (px)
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
        self.tracks = Tracks()
        self.replenisher = Replenisher(camera, self.image_config, self.homing_config, self._detect)
        self._last_replenish_t = -math.inf
        self._last_redetect_t = -math.inf
        self.n_redetections = 0  # frames matched to the target directly (redetect_every_s)
        self.n_redetect_moved_total = 0  # tracks those moved to their fresh matches
        self.n_redetect_transferred_total = 0  # their new tracks given virtual points
        self._last_ok: Command | None = None
        self._target_cache: tuple[bytes, Features] | None = None
        self._turn: MountTurn | None = None  # the mount's calibration manoeuvre, while it runs
        self._target_gray: NDArray[np.uint8] | None = None
        self._mount_refused: str | None = None
        #: the mount's calibration (``ImageConfig.calibrate_mount``): None before it ends
        self.mount_report: MountTurnReport | None = None

    @property
    def target_features(self) -> Features | None:
        """The target image's features (a track's id indexes them), once initialized."""
        return self.replenisher.target

    @property
    def last_replenish_error(self) -> str | None:
        """Why the last background detection failed (None: none did)."""
        return self.replenisher.last_error

    def close(self) -> None:
        """Stop the replenishment thread (a running detection is let finish, not used); every
        later :meth:`step` returns status ``"closed"`` and starts nothing."""
        self.core.close()
        self.replenisher.close()

    @property
    def closed(self) -> bool:
        return self.core.closed

    @property
    def filter(self) -> Any:
        """The state filter of the correspondence controller (None when off)."""
        return self.core.filter

    # ------------------------------------------------------------------ helpers
    @property
    def _rays_may_fail(self) -> bool:
        """A pixel may have no ray: beyond a lens model's valid radius, or (a tilted mount)
        behind the level camera."""
        return self.camera.distortion is not None or self.camera.mount is not None

    def _detect(
        self, gray: NDArray[np.uint8], mask: NDArray | None = None, scale: float = 1.0
    ) -> Features:
        """Features of ``gray`` (where ``mask`` is non-zero), detected on the image resized by
        ``scale`` (``ImageConfig.redetect_scale``) and returned in ``gray``'s pixels."""
        c = self.image_config
        if scale != 1.0:
            small = cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
            m = None if mask is None else cv2.resize(mask, small.shape[::-1],
                                                     interpolation=cv2.INTER_NEAREST)  # fmt: skip
            f = detect_features(small, c.features, c.max_features, m)
            # pixel centres: x_small = (x + 0.5) scale - 0.5
            f = Features((f.uv + 0.5) / scale - 0.5, f.descriptors, f.method)
        else:
            f = detect_features(gray, c.features, c.max_features, mask)
        if not self._rays_may_fail or not len(f):
            return f
        # a pixel the lens model cannot invert (beyond its valid radius) has no ray
        return f.subset(np.flatnonzero(np.isfinite(self.camera.normalize(f.uv)).all(axis=1)))

    def _target_features(self, g_t: NDArray[np.uint8]) -> Features:
        """The target image's features, detected once per target image (an initialization
        retried on later frames, as replay does, reuses them)."""
        key = hashlib.blake2b(g_t.tobytes(), digest_size=16).digest() + bytes(
            str(g_t.shape), "ascii"
        )
        if self._target_cache is None or self._target_cache[0] != key:
            self._target_cache = (key, self._detect(g_t))
        return self._target_cache[1]

    # ------------------------------------------------------------------ initialization
    def initialize(
        self, target_image: ArrayLike, current_image: ArrayLike, t: float = 0.0
    ) -> ImageInitialization:
        """Match the target image with the first current image and build the virtual target.
        Raises on failure (the robot has not moved; there is nothing to servo to)."""
        with one_blas_thread():  # see epihome.threads: BLAS workers slow the detections
            return self._initialize(target_image, current_image, t)

    def _initialize(
        self, target_image: ArrayLike, current_image: ArrayLike, t: float
    ) -> ImageInitialization:
        if self.closed:
            raise InvalidParameterError("the controller is closed: build a new one")
        g_t = as_gray(target_image, self.camera)
        g_c = as_gray(current_image, self.camera)
        c = self.image_config
        f_t = self._target_features(g_t)
        f_c = self._detect(g_c)
        i_c, i_t, used = match_features_with(f_c, f_t, c.ratio, matching=c.matching)
        if used == "one-way":  # a target feature claimed twice is ambiguous: drop all its claims
            i_c, i_t = unique_matches(i_c, i_t)
        self.matching_used = used
        need = self.core.ct_estimator.min_points
        if len(i_c) < max(need, 8):
            raise TooFewPointsError(
                f"only {len(i_c)} matches between the target image ({len(f_t)} features) and "
                f"the current image ({len(f_c)}); need {max(need, 8)}: is the target in view? "
                "(a wider lens, a textured scene or a closer start helps)"
            )
        cam = self.camera
        if c.calibrate_mount and not (self.mount_report and self.mount_report.accepted):
            return self._start_turn(g_t, g_c, f_t, f_c, len(i_c), float(t))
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
        useful = core.target_ids if core.at_goal else core.virtual_ids
        if core.target_reader is not None and core_init.inlier_ids is not None:
            useful = np.union1d(useful, core_init.inlier_ids)  # the target view reads them
        has_virtual = np.isin(i_t, useful)
        uv, ids = f_c.uv[i_c][has_virtual], i_t[has_virtual]
        keep = spread_subset(uv, c.max_tracks, (int(cam.width), int(cam.height)), c.grid)
        self.replenisher.target = f_t
        self.tracks = Tracks(uv[keep], ids[keep])
        self.tracker.reset(g_c)
        self._last_replenish_t = float(t)
        self._last_ok = None
        self.replenisher.pending = None  # a detection from an earlier run is not used
        self.n_added_total = self.n_reacquired_total = self.n_replenishments = 0
        self.n_refinements = 0
        self.n_reanchored_total = 0
        self._last_reanchor_t = float(t)
        self._last_redetect_t = float(t)
        self.n_redetections = self.n_redetect_moved_total = 0
        self.n_redetect_transferred_total = 0
        self._refine_rho = None
        self._last_refine_t = float(t)
        self.last_refinement = None
        self.history.clear()
        self.init = ImageInitialization(len(f_t), len(f_c), len(i_c), len(keep), core_init)
        self.last_frame = FrameInfo(
            self.tracks.uv.copy(),
            self.tracks.ids.copy(),
            np.ones(len(keep), dtype=bool),
            np.empty((0, 2)),
        )
        return self.init

    # ------------------------------------------------------------------ the control step
    def step(
        self, image: ArrayLike, t: float, motion: tuple[float, float] | None = None,
        gap_s: float | None = None, now: float | None = None,
    ) -> Command:  # fmt: skip
        """One frame stamped ``t`` (s) -> command. Never raises; ``status`` says why a
        command is zero. ``motion``: the robot's measured mean ``(v, omega)`` since the last
        frame when the commands are not what moved it (open loop; see
        :meth:`VisualHomingController.step`). ``gap_s``: a longer gap since the last frame to
        accept for this frame (s; see :meth:`VisualHomingController.admit`). ``now``: the
        time the command is for (None: ``t``); the camera's latency ``now - t`` is made up by
        moving the state forward with the commands sent since (pipeline.latency)."""
        tic = time.perf_counter()
        sup = self.core.supervisor  # the same supervisor in front of every command
        t, now, cmd = sup.stamp_and_now(t, now, self.core.config.latency_s)
        self._now = now
        if cmd is None:
            cmd = sup.admit(t, gap_s)  # closed, or a timestamp that is not usable
        if cmd is not None:
            cmd = self._stopped(cmd, tic)
        else:
            try:
                with one_blas_thread():  # see epihome.threads: BLAS workers slow the detections
                    cmd = self._step(image, float(t), tic, motion)
            except Exception as exc:  # noqa: BLE001 (the robot must get a stop, not a traceback)
                cmd = self._stopped(sup.failure(exc, n_correspondences=len(self.tracks)), tic)
        self.history.append(t, cmd)
        sup.log.record(now, cmd.v, cmd.omega)
        return cmd

    def note_stop(self, t: float | None = None, sent_at: float | None = None) -> None:
        """The robot was stopped upstream (e.g. a bad image): predict with zero velocity
        (``sent_at``: when, if not at ``t``, for the latency's command log)."""
        self.core.note_stop(t, sent_at)

    def _stop(self, status: str, message: str, tic: float) -> Command:
        cmd = self.core.supervisor.stop(status, message, n_correspondences=len(self.tracks))
        return self._stopped(cmd, tic)

    def _stopped(self, cmd: Command, tic: float) -> Command:
        ms = 1e3 * (time.perf_counter() - tic)
        self.last_frame = FrameInfo(
            self.tracks.uv.copy(), self.tracks.ids.copy(), np.zeros(len(self.tracks), dtype=bool),
            np.empty((0, 2)), total_ms=ms,
        )  # fmt: skip
        return cmd

    def _step(
        self, image: ArrayLike, t: float, tic: float, motion: tuple[float, float] | None = None
    ) -> Command:
        if self.init is None:
            return self._stop(NOT_INITIALIZED, "call initialize() with the target image first", tic)
        gray = as_gray(image, self.camera)
        if self._turn is not None or self._mount_refused is not None:
            return self._turn_step(gray, t, tic)
        tracks, rep = self.tracks, self.replenisher
        res = self.tracker.track(gray, tracks.uv)
        # the image motion since the last frame (px, median over the tracks kept)
        moved = np.linalg.norm(res.uv[res.ok] - tracks.uv[res.ok], axis=1)
        self._flow_px = float(np.median(moved)) if len(moved) else math.inf
        lost_uv = res.uv[~res.ok]
        tracks.uv = res.uv
        tracks.keep(res.ok)
        t_track = time.perf_counter()
        c = self.image_config
        n_added = n_reacq = 0
        wait_ms = 0.0
        found = None  # (uv, target ids) of a replenishment, to check with this frame's estimate
        if rep.pending is not None:
            rep.pending.frames.append(gray)
            if rep.collect_due(starved=len(tracks) < c.min_tracks):
                found, wait_ms = rep.collect()
        if len(tracks) < c.min_tracks and c.replenish and self._last_ok is not None:
            # too few to estimate: replenish now, from the last good estimate
            self._last_replenish_t = float(t)
            if found is None:
                found = rep.detect_and_match(gray, tracks.uv)
            n_added, n_reacq = self._add_found(found, self._last_ok)
            found = None
        redetected = self._redetect_due(t)
        if redetected:  # tracking by detection, on this frame
            # it re-anchors the tracks and finds new ones over the whole image: no separate
            # re-anchoring or replenishment detection is due for their periods
            self._last_redetect_t = self._last_reanchor_t = t
            if c.replenish:
                self._last_replenish_t = t
            uv_f, ids_f = rep.match_target(gray)
            assert rep.target is not None
            self.core.geometry.add_target_points(ids_f, self.camera.normalize(rep.target.uv[ids_f]))
            moved, added = rep.merge(tracks, uv_f, ids_f)
            self.n_redetections += 1
            self.n_redetect_moved_total += moved
            self.n_added_total += added
            n_added += added
        t_pre = time.perf_counter()
        if len(tracks) < c.min_tracks:
            return self._stop(
                TOO_FEW, f"{len(tracks)} tracked points with a virtual partner, fewer than "
                f"min_tracks = {self.image_config.min_tracks}", tic,
            )  # fmt: skip
        x_c = self.camera.normalize(tracks.uv)
        if self._rays_may_fail:  # beyond the lens model's valid radius, or behind a level camera
            ok = np.isfinite(x_c).all(axis=1)
            if not ok.all():
                tracks.keep(ok)
                x_c = x_c[ok]
        cmd = self.core.control(x_c, tracks.ids, t, motion, self._now)
        t_ctrl = time.perf_counter()
        inlier = np.zeros(len(tracks), dtype=bool)
        if cmd.inlier_ids is not None:
            inlier = np.isin(tracks.ids, cmd.inlier_ids)
            tracks.misses = np.where(inlier, 0, tracks.misses + 1)
            drop = tracks.misses >= self.image_config.outlier_frames
            if np.any(drop):
                lost_uv = np.concatenate([lost_uv, tracks.uv[drop]])
                tracks.keep(~drop)
                inlier = inlier[~drop]
        measured = cmd.ok and not cmd.coasting  # a state read from this frame
        if measured:
            self._last_ok = cmd
        if (
            c.replenish and measured and rep.pending is None and found is None
            and len(tracks) < c.replenish_below
            and float(t) - self._last_replenish_t >= c.replenish_every_s
        ):  # fmt: skip
            self._last_replenish_t = float(t)
            if c.replenish_latency_frames == 0:
                found = rep.detect_and_match(gray, tracks.uv)
            else:
                self._start(gray, tracks.uv.copy())
        elif (
            c.reanchor_every_s is not None and measured and rep.pending is None
            and found is None and float(t) - self._last_reanchor_t >= c.reanchor_every_s
        ):  # fmt: skip
            self._last_reanchor_t = float(t)  # the whole image: the live tracks too
            if c.replenish_latency_frames == 0:
                found = rep.detect_and_match(gray, np.empty((0, 2)))
            else:
                self._start(gray, np.empty((0, 2)))
        if found is not None and measured:
            added = self._add_found(found, cmd)
            n_added, n_reacq = n_added + added[0], n_reacq + added[1]
            inlier = np.concatenate([inlier, np.ones(sum(added), dtype=bool)])
        if redetected and measured and c.replenish:  # the new tracks' virtual points
            n_transferred = rep.transfer_tracks(tracks, cmd, self.core)
            self.n_redetect_transferred_total += n_transferred
        if measured and c.refine_target:
            inlier = self._maybe_refine(cmd, t, inlier)
        t_end = time.perf_counter()
        self.last_frame = FrameInfo(
            self.tracks.uv.copy(), self.tracks.ids.copy(), inlier, lost_uv, n_added, n_reacq,
            track_ms=1e3 * (t_track - tic), control_ms=1e3 * (t_ctrl - t_pre),
            replenish_ms=1e3 * (t_pre - t_track + t_end - t_ctrl), replenish_wait_ms=wait_ms,
            total_ms=1e3 * (t_end - tic), virtual_uv=self._virtual_uv(),
        )  # fmt: skip
        return cmd

    def _redetect_due(self, t: float) -> bool:
        """Whether this frame is matched to the target directly: the tracks moved more than
        ``redetect_flow_px`` since the last frame (every such frame); or, at most every
        ``redetect_every_s``, fewer than ``redetect_below`` tracks remain, or the last
        target-view reading was not usable though it had a baseline. Neither reason counts
        inside ``target_view_min_rho_bar`` (the virtual target's zone, where the reading is
        not used) unless the tracks are few."""
        c, reader = self.image_config, self.core.target_reader
        if c.redetect_every_s is None or reader is None or self.core.at_goal:
            return False
        if self._flow_px > c.redetect_flow_px and not self.core.near_goal:
            return True  # LK over large image motion: fresh matches on every such frame
        if t - self._last_redetect_t < c.redetect_every_s:
            return False
        if len(self.tracks) < c.redetect_below:
            return True
        if self.core.near_goal:  # the virtual target's zone: the reading is not used there
            return False
        last, floor = reader.last, self.homing_config.target_min_parallax_px
        if last is None or last.parallax_px < floor:
            return False
        return not last.usable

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
        x_c = self.camera.normalize(self.tracks.uv)
        ok = np.isfinite(x_c).all(axis=1)  # a lens model's valid radius
        rep = self.core.refine_target(x_c[ok], self.tracks.ids[ok])
        self.last_refinement = rep
        if not rep.accepted:
            return inlier
        self.n_refinements += 1
        self._refine_rho = cmd.rho_hat
        keep = np.isin(self.tracks.ids, self.core.virtual_ids)
        self.tracks.keep(keep)
        return inlier[keep]

    def _virtual_uv(self) -> NDArray:
        """Pixels of the live tracks' virtual points through the camera's K and mount (pinhole:
        the virtual view is a perfect camera; its points are level-frame, as the tracks')."""
        _, x_v, _ = self.core.matched(self.tracks.uv, self.tracks.ids)
        with np.errstate(divide="ignore", invalid="ignore"):
            return self.camera.denormalize(x_v, lens=False)

    # ------------------------------------------------------------------ mount calibration
    def _start_turn(
        self, g_t: NDArray[np.uint8], g_c: NDArray[np.uint8], f_t: Features, f_c: Features,
        n_matches: int, t: float,
    ) -> ImageInitialization:  # fmt: skip
        """Begin the mount's calibration manoeuvre at ``t`` on the first image."""
        c, cam = self.image_config, self.camera
        turn = mount_turn_of(cam, c, self.homing_config.threshold_px, self.homing_config.seed)
        keep = spread_subset(f_c.uv, c.max_tracks, (int(cam.width), int(cam.height)), c.grid)
        turn.start(g_c, f_c.uv[keep], t)
        self._turn, self._target_gray, self._mount_refused = turn, g_t, None
        self.mount_report = None
        self.core.supervisor.reset(t)
        self.tracks = Tracks()
        self.history.clear()
        self.init = ImageInitialization(len(f_t), len(f_c), n_matches, 0, None)
        self.last_frame = self._turn_frame()
        return self.init

    def _turn_frame(self, ms: float = 0.0) -> FrameInfo:
        uv = self._turn.uv if self._turn is not None else np.empty((0, 2))
        n = len(uv)
        return FrameInfo(uv, np.full(n, -1), np.ones(n, dtype=bool), np.empty((0, 2)),
                         total_ms=ms)  # fmt: skip

    def _turn_step(self, gray: NDArray[np.uint8], t: float, tic: float) -> Command:
        """A frame of the mount's calibration: the manoeuvre's command; at its end the mount,
        the virtual target built with it, and this frame's homing command."""
        if self._mount_refused is not None:
            return self._stop(MOUNT_UNCALIBRATED, self._mount_refused, tic)
        turn = self._turn
        assert turn is not None and turn.t0 is not None
        if t > turn.t0:  # the first frame is the one the manoeuvre started on
            try:
                turn.add(gray, t)
            except EpihomeError as exc:
                return self._refuse_mount(str(exc), tic)
        if not turn.done(t):
            v, w = turn.command(t)
            cmd = self.core.supervisor.send(
                v, w, t, f"calibrating the mount: {t - turn.t0:.1f} of {turn.duration_s:g} s, "
                f"{turn.n_frames} frames measured", status=OK, mode=CALIBRATING,
            )  # fmt: skip
            self.last_frame = self._turn_frame(1e3 * (time.perf_counter() - tic))
            return cmd
        report = turn.result()
        self.mount_report = report
        if not report.accepted:
            return self._refuse_mount(report.refused, tic)
        assert report.estimate is not None
        self.camera = self.camera.with_mount(report.estimate.mount)
        self.replenisher.camera = self.camera
        self._turn = None
        assert self._target_gray is not None
        kept = list(self.history)  # the manoeuvre stays in the run's history
        try:
            self.initialize(self._target_gray, gray, t)
            self.history.extend(kept)
        except EpihomeError as exc:
            return self._refuse_mount(
                f"the mount was calibrated, but the virtual target could not be built: {exc}",
                tic,
            )
        return self._step(gray, t, tic)

    def _refuse_mount(self, why: str, tic: float) -> Command:
        """Stop for good: the mount is not known (the manoeuvre failed or was uncertain)."""
        self._turn, self._mount_refused = None, why
        return self._stop(MOUNT_UNCALIBRATED, why, tic)

    # ------------------------------------------------------------------ replenishment
    def _start(self, gray: NDArray[np.uint8], live_uv: NDArray) -> None:
        if not self.closed:
            self.replenisher.start(gray, live_uv)

    def _add_found(self, found: Found, cmd: Command) -> tuple[int, int]:
        """Re-anchor, re-acquire or transfer found features with the estimate ``cmd``; returns
        (added, re-acquired)."""
        n_added, n_reacq, n_moved = self.replenisher.check(self.tracks, *found, cmd, self.core)
        self.n_reanchored_total += n_moved
        self.n_added_total += n_added
        self.n_reacquired_total += n_reacq
        self.n_replenishments += int(n_added + n_reacq > 0)
        return n_added, n_reacq


__all__ = [
    "IMAGE_POSITION_FLOOR_M",
    "REANCHORED_POSITION_FLOOR_M",
    "FrameInfo",
    "ImageConfig",
    "ImageHomingController",
    "ImageInitialization",
]
