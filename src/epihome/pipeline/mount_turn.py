r"""The camera's mount self-calibrated by a short manoeuvre before homing (beyond the published
method; ``ImageConfig.calibrate_mount``; docs/method.md section 12.12).

The upright and planar solvers need the rays in the level frame, so a pitched or rolled camera
whose mount is not known cannot start homing: in the rendered room a level model of a camera
pitched 5 deg down stopped within 11 s from every published start. So the controller first
turns the robot in place and back (by default; with ``mount_advance_m`` along an arc)::

    v(tau) = V sin(2 pi tau / T),  omega(tau) = W sin(2 pi tau / T),  0 <= tau <= T,
    V = pi * advance_m / T,  W = pi * turn / T

(``T = mount_turn_s``): by ``T / 2`` the robot has turned ``mount_turn_deg`` (and advanced
``mount_advance_m``), then it comes back the same way, the velocities starting and ending at
zero. Meanwhile the first frame's features are tracked (LK) and, every
:data:`PAIR_SPACING_S` at most once the tracks moved :data:`MIN_PAIR_MOTION_PX`, the frame's
pose relative to the first, ``X_k = R_k X_0 + t_k`` in the camera's own frame (no mount): the
five-point estimate or, when a pure rotation explains the tracks as well (GRIC,
:func:`~epihome.estimation.parallax.check_parallax`: a camera on the turning axis), the
rotation alone with ``t_k = 0``.

A planar motion turns the camera about the floor's normal and moves it within the floor,
whatever the camera's offset from the axle, so
:func:`~epihome.perception.mount_calibration.estimate_mount` reads the normal from rotation
axes and translation directions. The rotations enter as the pairs between two measured frames,
``R_k R_j^T``, after a 1 s average (:data:`SMOOTH_S`), so that a suspension's swing cancels (its
share of each rotation is about the camera's x axis, i.e. the roll); the translations enter as
they are. The 1-sigma is a jackknife over consecutive blocks of frames (:meth:`MountTurn.result`).

A mount whose 1-sigma (pitch or roll) is above ``mount_max_sigma_deg`` is refused: the robot
stays stopped with the figures ("mount not calibrated"), and so does a manoeuvre that loses its
tracks; a new ``initialize`` starts a new manoeuvre. A turn in place needs no free space; an
arc needs ``mount_advance_m`` of it ahead (or behind, for a negative one).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from epihome.errors import EpihomeError, InvalidParameterError
from epihome.estimation import decompose_essential
from epihome.estimation.base import EssentialEstimate
from epihome.estimation.parallax import check_parallax
from epihome.estimation.robust import make_estimator
from epihome.perception.camera import PinholeCamera
from epihome.perception.mount_calibration import (
    MountEstimate,
    axis_angle_rotation,
    estimate_mount,
    rotation_axis_angle,
)
from epihome.perception.tracking import LKTracker, TrackerConfig
from epihome.pipeline.image_config import ImageConfig

#: Fewest tracks left for a pair's five-point estimate (and for the manoeuvre to go on).
MIN_TRACKS = 30
#: A pair needs this median image motion from the first frame (px): less is no parallax.
MIN_PAIR_MOTION_PX = 3.0
#: Measured frames are at least this far apart in time (s): neighbours add cost, not
#: information.
PAIR_SPACING_S = 0.2
#: Rotations between measured frames that turn less than this (deg) are left out: their axes
#: are poorly determined (a swing of the camera dominates them).
MIN_PAIR_ROTATION_DEG = 3.0
#: Blocks of consecutive measured frames of the jackknife's 1-sigma.
JACKKNIFE_BLOCKS = 6
#: The frames' rotations are averaged over this window (s, centred) before their axes are
#: read: a suspension's swing (1-3 Hz) is faster than the manoeuvre, the floor's normal is what
#: the slow turn shows. A 1 s window nulls a 1 Hz swing; measured in the rendered room with
#: +-1.5 deg at 1 Hz, the roll's jackknife 1-sigma fell from 0.86 to 0.10 deg.
SMOOTH_S = 1.0


@dataclass(frozen=True)
class MountTurnReport:
    """The manoeuvre's outcome: the estimate (None: failed), how many measured frames went in,
    and why it was refused (``""``: accepted)."""

    estimate: MountEstimate | None
    n_frames: int
    refused: str = ""

    @property
    def accepted(self) -> bool:
        return self.estimate is not None and not self.refused


class MountTurn:
    """The manoeuvre's commands and the mount it measures (see the module docstring).

    ``camera``: the camera model (its mount, if any, is ignored: the pairs are measured in the
    camera's own frame); ``threshold_px``: the five-point solver's inlier threshold;
    ``seed``: its sampling.
    """

    def __init__(
        self,
        camera: PinholeCamera,
        *,
        turn_deg: float,
        advance_m: float,
        duration_s: float,
        max_sigma_deg: float,
        threshold_px: float = 1.0,
        tracker: TrackerConfig | None = None,
        seed: int | None = 0,
    ) -> None:
        for name, value in (("duration_s", duration_s), ("max_sigma_deg", max_sigma_deg)):
            if not (math.isfinite(value) and value > 0):
                raise InvalidParameterError(f"{name} = {value!r} must be a positive number")
        if not (math.isfinite(turn_deg) and math.isfinite(advance_m)):
            raise InvalidParameterError(
                f"turn_deg = {turn_deg!r} and advance_m = {advance_m!r} must be finite"
            )
        if turn_deg == 0 and advance_m == 0:
            raise InvalidParameterError(
                "turn_deg and advance_m are both 0: the manoeuvre would not move; give it a "
                "turn and an advance (e.g. 10 deg and 0.15 m)"
            )
        self.camera = camera.with_mount(None)
        self.duration_s = float(duration_s)
        self.max_sigma_deg = float(max_sigma_deg)
        self.V = math.pi * float(advance_m) / self.duration_s  # m/s, the profile's peak
        self.W = math.pi * math.radians(turn_deg) / self.duration_s  # rad/s
        self._tau = float(threshold_px) / float(camera.fx)  # normalized units
        self._seed = seed
        self._estimator = make_estimator("5point", threshold=self._tau, seed=seed)
        self._tracker = LKTracker(tracker)
        self.t0: float | None = None
        self._x0 = np.empty((0, 2))  # first-frame normalized points of the live tracks
        self._uv0 = np.empty((0, 2))
        self._uv = np.empty((0, 2))
        self._R: list[NDArray] = []
        self._t: list[NDArray] = []
        self._tk: list[float] = []  # the measured frames' times (s)
        self._last_pair_t = -math.inf

    @property
    def n_frames(self) -> int:
        """Frames measured against the first so far."""
        return len(self._R)

    @property
    def n_tracks(self) -> int:
        return len(self._uv)

    @property
    def uv(self) -> NDArray:
        """The tracks' pixels in the last frame (a copy)."""
        return self._uv.copy()

    def start(self, gray: NDArray[np.uint8], uv: NDArray, t: float) -> None:
        """Begin at time ``t`` (s) on ``gray`` with features ``uv`` ``(N, 2)`` px to track."""
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        x = self.camera.normalize(uv)
        ok = np.isfinite(x).all(axis=1)
        if ok.sum() < MIN_TRACKS:
            raise InvalidParameterError(
                f"{int(ok.sum())} features to track on the first frame; the mount's "
                f"calibration needs at least {MIN_TRACKS} (a textured scene in view)"
            )
        self._uv0, self._uv = uv[ok], uv[ok]
        self._x0 = x[ok]
        self._tracker.reset(gray)
        self.t0 = float(t)
        self._R, self._t, self._tk = [], [], []
        self._last_pair_t = -math.inf

    def command(self, t: float) -> tuple[float, float]:
        """The manoeuvre's ``(v, omega)`` (m/s, rad/s) at ``t``; zero outside it."""
        if self.t0 is None:
            return 0.0, 0.0
        tau = float(t) - self.t0
        if not 0.0 <= tau < self.duration_s:
            return 0.0, 0.0
        s = math.sin(2.0 * math.pi * tau / self.duration_s)
        return self.V * s, self.W * s

    def done(self, t: float) -> bool:
        """Whether the manoeuvre is over at ``t`` (s)."""
        return self.t0 is not None and float(t) - self.t0 >= self.duration_s

    def add(self, gray: NDArray[np.uint8], t: float) -> None:
        """Track the features into ``gray`` (time ``t``, s) and, when due, measure the frame's
        pose relative to the first frame. Raises :class:`~epihome.errors.EpihomeError` when
        fewer than :data:`MIN_TRACKS` tracks survive."""
        if self.t0 is None:
            raise InvalidParameterError("call start() with the first frame before add()")
        res = self._tracker.track(gray, self._uv)
        x = self.camera.normalize(res.uv)
        ok = res.ok & np.isfinite(x).all(axis=1)
        self._uv, self._uv0, self._x0, x = res.uv[ok], self._uv0[ok], self._x0[ok], x[ok]
        if len(self._uv) < MIN_TRACKS:
            raise EpihomeError(
                f"the mount's calibration lost its tracks: {len(self._uv)} left, fewer than "
                f"{MIN_TRACKS}, {t - self.t0:.2f} s into the manoeuvre (a scene that leaves "
                "the view? try a smaller mount_turn_deg)"
            )
        moved = float(np.median(np.linalg.norm(self._uv - self._uv0, axis=1)))
        if moved < MIN_PAIR_MOTION_PX or t - self._last_pair_t < PAIR_SPACING_S:
            return
        pose = self._pose(x)
        if pose is not None:
            self.add_pose(*pose, t)

    def add_pose(self, R: ArrayLike, t_dir: ArrayLike, t: float) -> None:
        """A frame's measured pose relative to the first frame, ``X = R X_0 + t_dir`` in the
        camera's frame (``t_dir`` of any length; zero: a pure rotation), at time ``t`` (s;
        increasing). :meth:`add` calls it; a caller with its own relative poses may too."""
        R = np.asarray(R, dtype=float)
        t_dir = np.asarray(t_dir, dtype=float).ravel()
        if (
            R.shape != (3, 3)
            or t_dir.shape != (3,)
            or not (np.isfinite(R).all() and np.isfinite(t_dir).all() and math.isfinite(t))
        ):
            raise InvalidParameterError(
                f"a pose is a finite (3, 3) rotation and (3,) translation at a finite time, "
                f"got {R.shape}, {t_dir.shape} at t = {t!r}"
            )
        if self._tk and not t > self._tk[-1]:
            raise InvalidParameterError(
                f"t = {t!r} s does not follow the last pose's {self._tk[-1]!r} s"
            )
        self._R.append(R)
        self._t.append(t_dir)
        self._tk.append(float(t))
        self._last_pair_t = float(t)

    def _pose(self, x: NDArray) -> tuple[NDArray, NDArray] | None:
        """``(R, t)`` of the current frame relative to the first (``t`` unit, or zero when a
        pure rotation explains the tracks as well: GRIC, :func:`check_parallax`); None when
        neither model has :data:`MIN_TRACKS` inliers."""
        try:
            est: EssentialEstimate | EpihomeError = self._estimator(self._x0, x)
        except EpihomeError as exc:
            est = exc
        chk = check_parallax(self._x0, x, self._tau, seed=self._seed, essential=est)
        if chk.no_baseline:
            if chk.n_rotation_inliers < MIN_TRACKS:
                return None
            return np.array(chk.R, dtype=float), np.zeros(3)
        if isinstance(est, EpihomeError) or est.inliers.sum() < MIN_TRACKS:
            return None
        if est.R is not None and est.t is not None:
            return np.asarray(est.R, dtype=float), np.asarray(est.t, dtype=float).ravel()
        inl = est.inliers
        R, tt, _ = decompose_essential(est.E, self._x0[inl], x[inl])
        return np.asarray(R, dtype=float), np.asarray(tt, dtype=float).ravel()

    def usable(self) -> NDArray:
        """Indices of the measured frames whose whole smoothing window (:data:`SMOOTH_S`) lies
        within the measured ones."""
        tk = np.array(self._tk)
        if not len(tk):
            return np.arange(0)
        return np.flatnonzero((tk - 0.5 * SMOOTH_S >= tk[0]) & (tk + 0.5 * SMOOTH_S <= tk[-1]))

    def pairs(self, frames: NDArray | None = None) -> tuple[NDArray, NDArray]:
        """The frame pairs for :func:`estimate_mount` from the measured frames ``frames``
        (indices; None: :meth:`usable`), their rotations smoothed (:data:`SMOOTH_S`): the
        translation ``t`` of each relative to the first frame (with no rotation), then the
        rotations between every two of them ``j < k`` (``R_k R_j^T``, with no translation:
        the frames' translations have no common scale) that turn at least
        :data:`MIN_PAIR_ROTATION_DEG`. A swing (suspension) of the first frame would bias
        every rotation relative to it; between two later frames it cancels."""
        keep = self.usable() if frames is None else frames
        return _pairs(self._smoothed(), np.array(self._t).reshape(-1, 3), keep)

    def _smoothed(self) -> NDArray:
        """The measured frames' rotations averaged over :data:`SMOOTH_S`."""
        return _smoothed(np.array(self._R).reshape(-1, 3, 3), np.array(self._tk), SMOOTH_S)

    def result(self) -> MountTurnReport:
        """The mount from the measured frames, with a delete-a-block jackknife 1-sigma over
        :data:`JACKKNIFE_BLOCKS` consecutive blocks of them, or why there is none (never
        raises). Blocks in time, not single pairs or frames: a swing makes the frames' errors
        correlated in time, and a pair bootstrap read 0.001 deg where the static mounts were
        0.03 deg off."""
        R, t, usable = self._smoothed(), np.array(self._t).reshape(-1, 3), self.usable()
        try:
            est = estimate_mount(*_pairs(R, t, usable), n_bootstrap=0)
        except EpihomeError as exc:
            return MountTurnReport(None, self.n_frames, str(exc))
        angles = []
        for b in np.array_split(usable, JACKKNIFE_BLOCKS):
            try:
                e = estimate_mount(*_pairs(R, t, np.setdiff1d(usable, b)), n_bootstrap=0)
            except EpihomeError:
                angles.append((math.inf, math.inf))
                continue
            angles.append((e.pitch_deg, e.roll_deg))
        a = np.array(angles)
        g = len(a)
        with np.errstate(invalid="ignore"):
            sig = np.sqrt((g - 1) / g * ((a - a.mean(axis=0)) ** 2).sum(axis=0))
        sp, sr = (float(v) if np.isfinite(v) else math.inf for v in sig)
        est = replace(est, sigma_pitch_deg=sp, sigma_roll_deg=sr)
        worst = max(sp, sr)
        if not worst <= self.max_sigma_deg:
            return MountTurnReport(
                est, len(usable),
                f"the mount reads pitch {est.pitch_deg:.2f} +- {sp:.2f} deg, roll "
                f"{est.roll_deg:.2f} +- {sr:.2f} deg from {len(usable)} frames: 1-sigma "
                f"above mount_max_sigma_deg = {self.max_sigma_deg:g} (turn further, or longer: "
                "mount_turn_deg, mount_turn_s; or give the mount)",
            )  # fmt: skip
        return MountTurnReport(est, len(usable))


def _pairs(R: NDArray, t: NDArray, keep: NDArray) -> tuple[NDArray, NDArray]:
    """:meth:`MountTurn.pairs` of the (smoothed) rotations ``R`` and translations ``t`` of
    the frames ``keep``."""
    R, t = R[keep], t[keep]
    j, k = np.triu_indices(len(R), 1)
    Rjk = R[k] @ np.swapaxes(R[j], 1, 2)
    _, angle = rotation_axis_angle(Rjk)
    Rjk = Rjk[angle >= math.radians(MIN_PAIR_ROTATION_DEG)]
    # the first frame's own swing is in every R_k: its rotations enter only through the
    # pairs between later frames, where it cancels; its translations enter as they are
    eye = np.broadcast_to(np.eye(3), R.shape)
    return np.concatenate([eye, Rjk]), np.concatenate([t, np.zeros((len(Rjk), 3))])


def _smoothed(R: NDArray, t: NDArray, window_s: float) -> NDArray:
    """Rotations ``(N, 3, 3)`` at times ``t`` (s) averaged over a centred window: the mean
    rotation vector of the frames within ``window_s / 2``, back to a rotation (Rodrigues;
    rotation vectors add to first order, and these turn by a few tens of degrees at most)."""
    if len(R) == 0:
        return R
    axis, angle = rotation_axis_angle(R)
    w = axis * angle[:, None]
    dt = t[None, :] - t[:, None]
    near = (dt >= -0.5 * window_s) & (dt < 0.5 * window_s)  # half-open: a period's samples
    w = (near @ w) / near.sum(axis=1)[:, None]
    th = np.linalg.norm(w, axis=1)
    return axis_angle_rotation(w / np.where(th > 0, th, 1.0)[:, None], th)


def mount_turn_of(
    camera: PinholeCamera, config: ImageConfig, threshold_px: float, seed: int | None = 0
) -> MountTurn:
    """The :class:`MountTurn` an :class:`~epihome.pipeline.image_config.ImageConfig` asks for."""
    return MountTurn(
        camera,
        turn_deg=config.mount_turn_deg,
        advance_m=config.mount_advance_m,
        duration_s=config.mount_turn_s,
        max_sigma_deg=config.mount_max_sigma_deg,
        threshold_px=threshold_px,
        tracker=config.tracker,
        seed=seed,
    )


__all__ = ["MIN_TRACKS", "MountTurn", "MountTurnReport", "mount_turn_of"]
