"""The image controller run open loop over a recording: what it would have commanded, frame by
frame, and (with a truth file) how well it knew where it was.

Wiring only: frames from :func:`epihome.io.sources.open_source`, the robot's measured motion
from :class:`epihome.io.motion.MotionTrack` (odometry, or velocities from the truth), the truth
from :mod:`epihome.io.truth`, the controller
:class:`~epihome.pipeline.image_homing.ImageHomingController` and, optionally, an MCAP log
(:class:`~epihome.io.mcap_log.McapRecorder`).

Open loop, the robot moved by itself: each frame's ``motion`` is the mean measured velocity
since the previous frame; without any, the motion is ``"unknown"`` (the state filter checks
nothing against it) and the distance is only known up to the unknown scale (``rho / Y``; the
summary says so). Where the controller stops (too few tracks, no consensus, ...) the replay
records it and goes on, as the robot would (stopped; re-acquiring if replenishment can).
Frames before the first successful initialization are recorded as ``not initialized``
(initialization is retried on each frame).
"""

from __future__ import annotations

import math
import re
import time
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from epihome.errors import EpihomeError, InvalidParameterError
from epihome.io.motion import MotionTrack
from epihome.io.truth import (
    CameraTrajectory,
    PlanarTruth,
    camera_offset_to_axle,
    interpolate,
    replay_errors,
    to_target_frame,
    velocities_from_truth,
)
from epihome.perception.camera import PinholeCamera
from epihome.pipeline.homing import NOT_INITIALIZED, Command, HomingConfig
from epihome.pipeline.image_homing import ImageConfig, ImageHomingController
from epihome.pipeline.inputs import UNKNOWN_MOTION
from epihome.sim.metrics import settled_from

#: ``frames.csv`` columns (the issue's, then the truth's where there is one).
FRAME_COLUMNS = (
    "t_s", "status", "rho_hat_m", "rho_bar", "psi_deg", "alpha_deg", "phi_deg", "v_m_s",
    "omega_rad_s", "n_tracks", "n_inliers", "frame_ms", "state_from", "sigma_psi_deg",
    "sigma_phi_deg", "coasting", "message",
)  # fmt: skip
TRUTH_COLUMNS = ("rho_true_m", "psi_true_deg", "alpha_true_deg", "phi_true_deg")
#: the scale counts as converged once it stays within this fraction of its final value
SCALE_SETTLED_REL = 0.05
#: :func:`gap_for_rate`: a frame may come this many frame periods after the previous one
GAP_FRAME_PERIODS = 2.5
#: statuses of a frame with a state estimate
STATE_STATUSES = ("ok", "arrived")


def gap_for_rate(rate_hz: float | None, default_s: float) -> float:
    """The largest gap between frames to accept (s) for a source of ``rate_hz`` frames per
    second: ``GAP_FRAME_PERIODS`` (2.5) frame periods, and never less than ``default_s`` (the
    controller's ``max_gap_s``, 0.5 s, set for a live camera of 10 Hz and more). A keyframe
    recording at 1 Hz then gets 2.5 s instead of having every frame refused."""
    if rate_hz is None or not math.isfinite(rate_hz) or rate_hz <= 0:
        return default_s
    return max(default_s, GAP_FRAME_PERIODS / rate_hz)


def reason_of(status: str, message: str) -> str:
    """A frame's status and message with the numbers taken out (``N``), up to the first
    ``;``: the key under which ``summary.json`` counts the frames without a state."""
    text = re.sub(r"[-+]?\d+(\.\d*)?(e[-+]?\d+)?", "N", message.split(";", 1)[0]).strip()
    return f"{status}: {text}" if text else status


@dataclass(frozen=True)
class ReplayConfig:
    """Settings of a replay: the controller's, and what drives its prediction."""

    homing: HomingConfig = field(default_factory=HomingConfig)
    image: ImageConfig = field(default_factory=ImageConfig)


@dataclass
class ReplayResult:
    """Per-frame arrays (``t_s``, estimates in rad and m, NaN where none) and the rows of
    ``frames.csv``; ``summary`` is ``summary.json``."""

    rows: list[dict[str, Any]]
    t_s: NDArray
    rho_hat_m: NDArray
    rho_bar: NDArray
    psi_rad: NDArray
    alpha_rad: NDArray
    phi_rad: NDArray
    scale_m: NDArray
    status: list[str]
    names: list[str]
    summary: dict[str, Any] = field(default_factory=dict)
    truth_pose: NDArray | None = None  # (N, 3) planar truth at the frame times, target frame


def replay(
    frames: Iterable[Any],
    target: NDArray[np.uint8],
    camera: PinholeCamera,
    config: ReplayConfig | None = None,
    motion: MotionTrack | None = None,
    motion_of: Callable[[float, float, int], tuple[float, float]] | None = None,
    on_frame: Callable[[int, Any, Command, Any], None] | None = None,
) -> ReplayResult:
    """Run the controller over ``frames`` (objects with ``t_s``, ``image``, ``name``).

    The motion of frame ``k`` (mean velocity since frame ``k - 1``) comes from ``motion``
    (samples, e.g. odometry), or ``motion_of(t_prev, t, k)`` (e.g. from the truth), else
    ``(0, 0)``. ``on_frame(k, frame, cmd, frame_info)`` is called after each frame (an MCAP
    recorder, a progress bar)."""
    cfg = config or ReplayConfig()
    ctl = ImageHomingController(camera, cfg.homing, cfg.image)
    cols: dict[str, list[float]] = {k: [] for k in ("t", "rho", "rho_bar", "psi", "alpha",
                                                     "phi", "scale")}  # fmt: skip
    rows: list[dict[str, Any]] = []
    statuses: list[str] = []
    names: list[str] = []
    init_error = ""
    initialized_at: float | None = None
    t_prev: float | None = None
    tic = time.perf_counter()
    try:
        for k, frame in enumerate(frames):
            t = float(frame.t_s)
            if t_prev is not None and not t > t_prev:
                raise InvalidParameterError(
                    f"frame {k} ({frame.name}) at t = {t!r} s does not follow the previous "
                    f"frame's {t_prev!r} s: the source's timestamps must increase"
                )
            if initialized_at is None:
                try:
                    ctl.initialize(target, frame.image, t)
                    initialized_at = t
                except EpihomeError as exc:
                    init_error = f"{type(exc).__name__}: {exc}"
            if initialized_at is None:
                cmd = Command(0.0, 0.0, NOT_INITIALIZED, init_error)
                info = None
            else:
                mv: tuple[float, float] | str = (0.0, 0.0)
                if motion is None and motion_of is None:
                    mv = UNKNOWN_MOTION  # open loop, nothing measured: predict nothing
                elif t_prev is not None and t > initialized_at:
                    if motion is not None:
                        v, w = motion.means(np.array([t_prev, t]))
                        mv = (float(v[0]), float(w[0]))
                    elif motion_of is not None:
                        mv = motion_of(t_prev, t, k)
                cmd = ctl.step(frame.image, t, motion=mv)
                info = ctl.last_frame
            t_prev = t
            cols["t"].append(t)
            cols["rho"].append(cmd.rho_hat)
            cols["rho_bar"].append(cmd.rho_bar)
            cols["psi"].append(cmd.psi)
            cols["alpha"].append(cmd.alpha)
            cols["phi"].append(cmd.phi)
            cols["scale"].append(cmd.scale_m)
            statuses.append(cmd.status)
            names.append(str(frame.name))
            rows.append(_row(t, cmd, info))
            if on_frame is not None:
                on_frame(k, frame, cmd, info)
        core_filter = ctl.filter
        rejections = core_filter.n_rejected if core_filter is not None else None
    finally:
        ctl.close()
    elapsed = time.perf_counter() - tic
    arr = {k: np.asarray(v, dtype=float) for k, v in cols.items()}
    if not rows:
        raise InvalidParameterError("the source gave no frames: nothing to replay")
    result = ReplayResult(
        rows, arr["t"], arr["rho"], arr["rho_bar"], arr["psi"], arr["alpha"], arr["phi"],
        arr["scale"], statuses, names,
    )  # fmt: skip
    counts = Counter(statuses)
    ok = sum(counts[s] for s in STATE_STATUSES)
    reasons = Counter(
        reason_of(r["status"], r["message"]) for r in rows if r["status"] not in STATE_STATUSES
    )
    if motion is not None:
        source = motion.source
    elif motion_of is not None:
        source = "truth"
    else:
        source = "none"
    result.summary = {
        "frames": len(rows),
        "frames_ok": ok,
        "frames_per_s": len(rows) / elapsed if elapsed > 0 else math.nan,
        "duration_s": float(arr["t"][-1] - arr["t"][0]),
        "statuses": dict(counts),
        # why the frames without a state had none, most common first
        "no_state_reasons": dict(reasons.most_common()),
        "max_gap_s": cfg.homing.max_gap_s,
        "initialized_at_s": initialized_at,
        "initialization_error": init_error if initialized_at is None else "",
        "motion_source": source,
        "scale": (
            "unknown: no measured motion, so the filter checks nothing against the motion and "
            "the distance is rho / Y (rho_bar); rho_hat_m is not metric"
            if source == "none"
            else f"estimated by the observer from the {source} motion"
        ),
        "scale_m_final": _last_finite(arr["scale"]),
        "scale_settled_from_s": settled_from(arr["t"], arr["scale"], SCALE_SETTLED_REL),
        # measurements the state filter's gate refused since its last (re)initialization: a
        # motion model that disagrees with the recording (a camera offset, bad odometry) shows
        "filter_rejections": rejections,
    }
    return result


def truth_motion(
    traj: CameraTrajectory, camera_offset_m: float = 0.0
) -> Callable[[float, float, int], tuple[float, float]]:
    """``motion_of`` for :func:`replay`: the platform's exact unicycle velocities between two
    frames from the truth (``--velocities-from truth``, for evaluation). The truth is the
    camera's pose; with the camera ``camera_offset_m`` ahead of the axle the velocities are the
    axle's (what odometry reports). Untimed truth (KITTI without times) has one pose per frame."""
    planar = to_target_frame(traj, None if traj.is_planar else 0)  # v, omega: any frame

    def motion_of(t_prev: float, t: float, k: int) -> tuple[float, float]:
        if planar.t_s is not None:
            pair = interpolate(planar, np.array([t_prev, t])).pose
        else:
            if k >= len(planar):
                raise InvalidParameterError(
                    f"{traj.source}: the truth has {len(planar)} poses, fewer than the frames "
                    f"(frame {k} has none): give one pose per frame, or timestamps"
                )
            pair = planar.pose[k - 1 : k + 1]
        axle = camera_offset_to_axle(pair, camera_offset_m)
        vel = velocities_from_truth(np.array([t_prev, t]), axle)
        return float(vel.v_m_s[0]), float(vel.omega_rad_s[0])

    return motion_of


def evaluate(
    result: ReplayResult,
    traj: CameraTrajectory,
    target_frame: int | None = None,
    target_name: str | None = None,
) -> dict[str, Any]:
    """Compare the replay's estimates with the truth, in the target camera's frame; fills
    ``result.truth_pose``, adds the truth columns to ``result.rows`` and returns the summary's
    error entries.

    The target is the truth pose of frame ``target_frame`` (an index into the replayed
    frames), else of the frame named like the target image (``target_name``), else of the
    last frame; a CSV truth is already in the target frame unless ``target_frame`` is given.
    """
    n = len(result.t_s)
    if target_frame is not None and not -n <= target_frame < n:
        raise InvalidParameterError(
            f"--target-frame {target_frame} is outside the {n} replayed frames (0..{n - 1})"
        )
    if target_frame is None and target_name:
        stem = _stem(target_name)
        named = [i for i, name in enumerate(result.names) if _stem(name) == stem]
        how = f"frame {named[0]}, named like the target image" if named else ""
        index = named[0] if named else n - 1
    else:
        index = n - 1 if target_frame is None else target_frame % n
        how = f"frame {index}" + (" (--target-frame)" if target_frame is not None else "")
    if not how:
        how = f"frame {index}, the last (no frame is named like the target image)"
    if traj.t_s is None and len(traj) < n:
        raise InvalidParameterError(
            f"{traj.source}: the truth has {len(traj)} poses for {n} frames and no timestamps: "
            "give one pose per frame, or timestamps"
        )
    if traj.is_planar and target_frame is None:
        planar = to_target_frame(traj, None)
        how = "the truth file's own frame (CSV: already in the target frame)"
    else:
        row = index if traj.t_s is None else int(np.argmin(np.abs(traj.t_s - result.t_s[index])))
        planar = to_target_frame(traj, row)
    if planar.t_s is not None:
        sampled = interpolate(planar, result.t_s)
    else:
        sampled = PlanarTruth(None, planar.pose[:n])
    est = {
        "rho_hat_m": result.rho_hat_m, "psi_rad": result.psi_rad, "phi_rad": result.phi_rad,
        "alpha_rad": result.alpha_rad,
    }  # fmt: skip
    metric = result.summary.get("motion_source", "none") != "none"
    scale_from = result.summary.get("scale_settled_from_s") if metric else None
    errors: dict[str, Any] = dict(
        replay_errors(result.t_s, est, PlanarTruth(None, sampled.pose), scale_from)
    )
    if not metric:
        errors["rho_rel_err_median"] = None
        errors["rho_note"] = "no measured motion: rho_hat_m is not metric, not compared"
    elif scale_from is None:
        errors["rho_rel_err_median"] = None
        errors["rho_note"] = "the scale estimate never settled: not compared"
    else:
        errors["rho_note"] = (
            f"from {scale_from:.2f} s, when the scale estimate settled within "
            f"{100 * SCALE_SETTLED_REL:g} % of its final value"
        )
    errors.update(
        target=how,
        out_of_plane_ignored={
            "max_abs_dy_m": planar.max_abs_dy_m, "max_tilt_deg": planar.max_tilt_deg,
            "max_abs_roll_deg": planar.max_abs_roll_deg,
            "max_abs_pitch_deg": planar.max_abs_pitch_deg,
        },
    )  # fmt: skip
    result.truth_pose = sampled.pose
    polar = PlanarTruth(None, sampled.pose)
    rho_phi = polar.polar()
    for row, rho, alpha, phi, psi in zip(
        result.rows, rho_phi[:, 0], rho_phi[:, 1], rho_phi[:, 2], polar.psi, strict=True
    ):
        row.update(
            rho_true_m=float(rho), psi_true_deg=math.degrees(psi),
            alpha_true_deg=math.degrees(alpha), phi_true_deg=math.degrees(phi),
        )  # fmt: skip
    result.summary.update(errors)
    return errors


def _stem(name: str) -> str:
    return name.replace("\\", "/").rsplit("/", 1)[-1].rsplit(".", 1)[0]


def _row(t: float, cmd: Command, info: Any) -> dict[str, Any]:
    deg = math.degrees
    return {
        "t_s": t,
        "status": cmd.status,
        "rho_hat_m": cmd.rho_hat,
        "rho_bar": cmd.rho_bar,
        "psi_deg": deg(cmd.psi),
        "alpha_deg": deg(cmd.alpha),
        "phi_deg": deg(cmd.phi),
        "v_m_s": cmd.v,
        "omega_rad_s": cmd.omega,
        "n_tracks": info.n_tracked if info is not None else 0,
        "n_inliers": cmd.n_inliers,
        "frame_ms": info.total_ms if info is not None else math.nan,
        # which view gave the angles, and this frame's 1-sigmas from its inliers (target view)
        "state_from": cmd.state_from,
        "sigma_psi_deg": deg(cmd.sigma_psi_meas),
        "sigma_phi_deg": deg(cmd.sigma_phi_meas),
        "coasting": int(cmd.coasting),
        "message": cmd.message,
    }


def _last_finite(values: NDArray) -> float | None:
    finite = values[np.isfinite(values)]
    return float(finite[-1]) if finite.size else None


__all__ = [
    "FRAME_COLUMNS",
    "TRUTH_COLUMNS",
    "ReplayConfig",
    "ReplayResult",
    "evaluate",
    "gap_for_rate",
    "reason_of",
    "replay",
    "truth_motion",
]
