"""Settings and per-frame records of the image controller
(:class:`~epihome.pipeline.image_homing.ImageHomingController`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from numpy.typing import NDArray

from epihome.checks import check_fields, checked, choice, flag, integer, number
from epihome.errors import InvalidParameterError
from epihome.perception.features import MATCHINGS
from epihome.perception.tracking import TrackerConfig
from epihome.pipeline.geometry import Initialization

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
    background and using its features (0: in the step itself; see
    :mod:`epihome.pipeline.replenish`). ``replenish_wait``: a detection not done by then is
    waited for, so that a run is the same on any machine (offline loops, replay); off (the
    node's default), it is used on the first frame where it is done and a frame waits only
    when it has too few tracks without it. Measured in the rendered room at 8x gains: waits of
    41-72 ms on the collecting frames, which took 60-105 ms against a median frame of 8 ms.
    ``redetect_every_s`` (ours; None = off; with ``HomingConfig.target_reading``): tracking
    by detection. When fewer than ``redetect_below`` tracks remain, or the last target-view
    reading was not usable (for another reason than no parallax), the frame is matched to the
    target image directly (at most every ``redetect_every_s``) before it is estimated: a track
    moves to its target feature's fresh match within ``redetect_max_px`` and the other matches
    become tracks, on probation (one rejection drops them). On KITTI 2 px (re-anchoring's
    bound) left drifted tracks in place and 1 wrong "ok" state (turn_exit) in the six
    segments; 8 px none. A redetection is also that frame's re-anchoring and replenishment:
    its new tracks that the frame's estimates keep get virtual points by transfer
    (``may_transfer``), and no separate detection is started for ``reanchor_every_s`` and
    ``replenish_every_s``. Not inside ``HomingConfig.target_view_min_rho_bar`` unless the
    tracks are few (the reading is not used there).
    Measured on KITTI (1.2 m a frame): without it the tracks fall from 29 to 16 in 2 s and the
    reading's 1-sigma from 0.06 to 0.7 deg, while 40-200 target matches are there to find.
    ``redetect_below`` 150 rather than 60: KITTI 06 straight_031 read psi 0.21 against 0.29 deg
    (median) and far had a state on 30 of 30 frames against 27; the room's 13-run sweep
    2.48 / 5.00 mm (median / worst) against 2.38 / 5.40.
    ``redetect_flow_px``: a frame whose tracks moved more than this since the last frame
    (median, px) is matched to the target whatever the period, outside the virtual target's
    zone. LK over such motion drifts from the target features. Measured (median track motion
    a frame): KITTI in_turn 34 px, in_turn_hard 26, turn_exit 11, the KITTI 06 segments
    1.5-3.7; the rendered room at most 4.4 (median 0.17). With it in_turn read psi 0.25 /
    2.07 deg (median / p90) on 19 of 19 frames against 0.31 / 4.86 on 17, turn_exit 0.16 /
    0.40 against 0.38 / 1.72, at the price of a SIFT detection on every such frame
    (64-103 ms at 1241 x 376): 0.9-1.1x real time there instead of 2-3x.
    ``redetect_scale``: a redetection detects on the image resized by this factor (speed
    against accuracy; 1: full resolution). Measured on KITTI (1241 x 376, 2 cores), SIFT is
    71 % of a replay's time (76 ms a detection); at 0.5 the six segments replay at 2.1-4.5x
    real time instead of 1.1-2.6x, but with a quarter of the features turn_exit read psi
    0.37 deg (median) against 0.16, straight_010 0.46 against 0.09, and far had a state on 23
    of 30 frames: not the default. At 0.75 (1.5-3.3x) in_turn_hard had 4 "ok" frames over 10
    deg: a chance consensus (24 of 27 tracks) built the virtual target and the target view,
    read from the same matches, vouched for it (psi 104 deg off, 1-sigma 0.37 deg).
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
    ``calibrate_mount`` (ours, off by default): the camera's pitch and roll are not known;
    before homing the robot drives an arc of ``mount_turn_deg`` and ``mount_advance_m`` out and
    back in ``mount_turn_s`` and reads the mount from its frame pairs (refused above
    ``mount_max_sigma_deg``, 1-sigma); see :mod:`epihome.pipeline.mount_turn`. The camera's own
    mount, if any, is replaced by the calibrated one.
    """

    features: str = checked("sift", choice(("sift", "orb")))
    max_features: int = checked(3000, _COUNT)
    ratio: float = checked(0.8, number(lo=0.0, lo_open=True, hi=1.0, example="0.8"))
    matching: str = checked("one-way", choice((*MATCHINGS, "auto")))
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
    replenish_wait: bool = checked(True, flag())
    redetect_every_s: float | None = checked(0.3, number("s", lo=0.0, optional=True))
    redetect_below: int = checked(150, _COUNT)
    redetect_flow_px: float = checked(8.0, number("px", positive=True))
    redetect_max_px: float = checked(8.0, number("px", positive=True))
    redetect_scale: float = checked(1.0, number(lo=0.0, lo_open=True, hi=1.0, example="0.5"))
    refine_target: bool = checked(False, flag())
    reanchor_every_s: float | None = checked(2.0, number("s", positive=True, optional=True))
    reanchor_max_px: float = checked(2.0, number("px", positive=True))
    refine_ratio: float = checked(0.6, number(lo=0.0, lo_open=True, hi=1.0, hi_open=True))
    refine_every_s: float = checked(2.0, number("s", lo=0.0))
    calibrate_mount: bool = checked(False, flag())
    mount_turn_deg: float = checked(20.0, number("deg", example="20"))
    mount_advance_m: float = checked(0.0, number("m", example="0.1"))
    mount_turn_s: float = checked(6.0, number("s", positive=True))
    mount_max_sigma_deg: float = checked(0.2, number("deg", positive=True))
    tracker: TrackerConfig = field(default_factory=TrackerConfig)

    def __post_init__(self) -> None:
        check_fields(self)
        if self.calibrate_mount and self.mount_turn_deg == 0 and self.mount_advance_m == 0:
            raise InvalidParameterError(
                "calibrate_mount with mount_turn_deg = 0 and mount_advance_m = 0: the "
                "manoeuvre would not move; give it a turn (e.g. mount_turn_deg = 20)"
            )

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
        """The published pipeline: no replenishment, no re-anchoring, no redetection."""
        kw = {"reanchor_every_s": None, "redetect_every_s": None, **kw}
        return cls(replenish=False, **kw)  # type: ignore[arg-type]


@dataclass(frozen=True)
class ImageInitialization:
    """Outcome of :meth:`ImageHomingController.initialize`. ``core`` is None while the mount
    is being calibrated (``ImageConfig.calibrate_mount``): the target is in view, the virtual
    target is built when the manoeuvre ends (the controller's ``init`` is then replaced)."""

    n_target_features: int
    n_current_features: int
    n_matches: int
    n_tracks: int
    core: Initialization | None

    @property
    def alpha_star(self) -> float:
        """The goal's alpha (rad); NaN before the virtual target is built."""
        return self.core.alpha_star if self.core is not None else math.nan

    @property
    def n_virtual(self) -> int:
        """Virtual points built at initialization (0 when started at the goal or before the
        virtual target is built)."""
        if self.core is None or self.core.virtual is None:
            return 0
        return self.core.virtual.n_points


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
