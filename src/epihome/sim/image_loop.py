"""The image-based closed loop: rendered frames -> :class:`ImageHomingController` -> robot.

Each control period the world renders the robot camera's image at the true pose; the
controller (which sees only the image and the time) returns a command, and the robot moves by
the exact unicycle motion over the period. The target image is rendered once at the target
pose ``(0, 0, 0)`` (the method's world frame is the target camera's). The run ends when the
true pose is within tolerance ("converged"), when the controller reports "arrived" or a
failure, when the robot would leave the room, or at the time limit.

Times: ``frame_ms`` is the controller's work per frame (tracking + estimation + state +
observer + law + the replenishment work done in the step), ``render_ms`` the renderer's, and
``replenish_wait_ms`` the time a step waited for a background replenishment, each apart. The
simulation renders a frame in 10-20 ms, far sooner than a 12 Hz camera delivers one, so a
replenishment started two frames earlier may not be done yet: that wait is an artefact of
running faster than real time and is not counted in ``frame_ms``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from epihome.control.terminal import ARRIVED
from epihome.errors import InvalidParameterError
from epihome.pipeline.homing import HomingConfig
from epihome.pipeline.image_homing import FrameInfo, ImageConfig, ImageHomingController
from epihome.robot.base import SimulatedBase
from epihome.robot.kinematics import UnicycleBatch
from epihome.sim.camera_clock import WAITING, PoseHistory
from epihome.sim.faults import Faults
from epihome.sim.recording import Patience, StepRecorder, StepSink
from epihome.sim.tracks import TrackLog
from epihome.sim.truth import SimConfig, Trajectory
from epihome.world.room import RoomWorld

#: ``frame_sink(k, t, rgb, info, target_rgb)``: called every frame (thumbnails, video).
FrameSink = Callable[[int, float, NDArray, FrameInfo, NDArray], None]
TARGET_POSE = (0.0, 0.0, 0.0)


@dataclass
class ImageRun:
    """An image-based run: the trajectory and what the image stages did."""

    trajectory: Trajectory
    n_target_features: int
    n_matches0: int
    n_tracks0: int
    n_virtual0: int
    frame_ms: NDArray  # controller time per frame, without waiting for replenishment
    render_ms: NDArray
    replenish_wait_ms: NDArray  # per frame
    n_tracked: NDArray  # live tracks after each frame
    n_added: int
    n_reacquired: int
    n_replenishments: int
    replenish_times_s: list[float]
    n_refinements: int = 0  # virtual targets rebuilt from closer views
    n_reanchored: int = 0  # tracks moved to a fresh match of their target feature
    tracks: TrackLog | None = None  # with a TrackRecorder (the paper's Fig. 12)

    def summary(self) -> dict:
        """What ``summary.json`` adds for an image run."""

        def stats(a: NDArray, q: float) -> float | None:
            return float(np.percentile(a, q)) if a.size else None

        return {
            "target_features": self.n_target_features,
            "initial_matches": self.n_matches0,
            "initial_tracks": self.n_tracks0,
            "virtual_points": self.n_virtual0,
            "tracked_points_min": int(self.n_tracked.min()) if self.n_tracked.size else None,
            "tracked_points_median": stats(self.n_tracked, 50),
            "replenishments": self.n_replenishments,
            "target_refinements": self.n_refinements,
            "tracks_reanchored": self.n_reanchored,
            "points_added": self.n_added,
            "points_reacquired": self.n_reacquired,
            "replenish_times_s": self.replenish_times_s,
            "frame_ms_median": stats(self.frame_ms, 50),
            "frame_ms_p95": stats(self.frame_ms, 95),
            "render_ms_median": stats(self.render_ms, 50),
            "render_ms_p95": stats(self.render_ms, 95),
            "replenish_wait_ms_max": float(self.replenish_wait_ms.max())
            if self.replenish_wait_ms.size
            else None,
        }


def simulate_images(
    start: ArrayLike,
    world: RoomWorld,
    homing: HomingConfig | None = None,
    image: ImageConfig | None = None,
    sim: SimConfig | None = None,
    controller: ImageHomingController | None = None,
    frame_sink: FrameSink | None = None,
    faults: Faults | None = None,
    patience_s: float = 0.0,
    on_step: StepSink | None = None,
) -> ImageRun:
    """One image-based run from ``start = (x m, z m, phi rad)`` in ``world``.

    ``controller`` may be given pre-built (e.g. with a wrong camera model, or a custom
    observer); by default it uses the world's true camera. ``faults`` are applied between the
    camera and the controller (:mod:`epihome.sim.faults`); a stop status ends the run once it
    has lasted more than ``patience_s`` (0: at once). ``on_step(t, true_pose, cmd, frame_info,
    image)`` is called after every step (e.g. :meth:`epihome.io.mcap_log.McapRecorder.step`).
    """
    sim = sim or SimConfig()
    start = np.asarray(start, dtype=float)
    if start.shape != (3,) or not np.all(np.isfinite(start)):
        raise InvalidParameterError(f"start must be finite (x m, z m, phi rad), got {start!r}")
    if not world.room.contains(start[0], start[1]):
        raise InvalidParameterError(
            f"start ({start[0]:g}, {start[1]:g}) m is not inside the room "
            f"x in {world.room.x_range_m}, z in {world.room.z_range_m} (0.3 m from the walls)"
        )
    own = controller is None
    ctl = controller or ImageHomingController(world.camera, homing, image)
    try:
        return _run(start, world, sim, ctl, frame_sink, faults, Patience(patience_s), on_step)
    finally:
        if own:
            ctl.close()


def _run(
    start: NDArray,
    world: RoomWorld,
    sim: SimConfig,
    ctl: ImageHomingController,
    frame_sink: FrameSink | None,
    faults: Faults | None = None,
    patience: Patience | None = None,
    on_step: StepSink | None = None,
) -> ImageRun:
    set_time = getattr(world, "set_time", None)  # the pitch oscillation's clock
    if set_time is not None:
        set_time(None)  # the target image: taken at rest
    target = world.render(TARGET_POSE)
    if set_time is not None:
        set_time(0.0)
    first = world.render(start)
    init = ctl.initialize(target, first, 0.0)
    alpha_star = init.alpha_star
    robot = UnicycleBatch([start[0]], [start[1]], [start[2]], wrap=True)
    rec = StepRecorder(("n_tracked", "n_added", "frame_ms", "render_ms"))
    frame_ms, render_ms, wait_ms, n_tracked, repl_t = [], [], [], [], []
    tol_rho, tol_phi = sim.position_tol_m, math.radians(sim.heading_tol_deg)
    stop_reason, converged, converge_time = "time limit", False, None
    rgb = first
    patience = patience or Patience()
    fault_rng = faults.rng() if faults is not None else None
    base = SimulatedBase(sim.base)  # what the base executes of each command
    clock = sim.camera_clock  # None: each tick's image is taken then and delivered at once
    history = PoseHistory(sim.dt, keep=clock is not None)  # where a delayed image was taken
    cmd = None
    v = w = 0.0
    for k in range(sim.n_steps + 1):
        t = k * sim.dt
        x, z, phi = float(robot.x[0]), float(robot.z[0]), float(robot.phi[0])
        pose = np.array([x, z, phi])
        done = math.hypot(x, z) < tol_rho and abs(phi) < tol_phi
        r_ms = 0.0
        taken = t if clock is None else clock.new_image(t)
        if k > 0 and not world.room.contains(x, z, margin_m=0.0):
            stop_reason = f"left the room at ({x:.2f}, {z:.2f}) m"
            break
        lost = k > 0 and cmd is not None and faults is not None and not faults.delivered(k)
        if lost or taken is None:
            # a lost frame, or no new image yet: the robot goes on with the command it has
            held = ctl.last_frame.n_tracked if ctl.last_frame is not None else 0
            rec.record(pose, v, w, cmd if cmd is not None else WAITING, n_tracked=held,
                       n_added=0, frame_ms=0.0, render_ms=0.0)  # fmt: skip
            history.record(pose, v, w)
            robot.step(np.array([v]), np.array([w]), sim.dt)
            continue
        if k > 0 or taken != t:
            tic = time.perf_counter()
            if set_time is not None:
                set_time(taken)
            rgb = world.render(pose if taken == t else history.pose_at(taken))
            r_ms = 1e3 * (time.perf_counter() - tic)
        stamp = taken
        if faults is not None:
            rgb = faults.image(taken, rgb)
            stamp = faults.stamp(taken, sim.dt, fault_rng)  # type: ignore[arg-type]
        # t = 0: the first image (which initialized the tracks) gives the first command
        if clock is None:
            cmd = ctl.step(rgb, stamp)
        else:  # stamped when taken, for a command now
            cmd = ctl.step(rgb, stamp, now=t)
        info = ctl.last_frame
        assert info is not None
        v, w = base(*((0.0, 0.0) if done else (cmd.v, cmd.omega)))
        rec.record(
            pose, v, w, cmd, n_tracked=info.n_tracked, n_added=info.n_added + info.n_reacquired,
            frame_ms=info.total_ms - info.replenish_wait_ms, render_ms=r_ms,
        )  # fmt: skip
        if k > 0:
            frame_ms.append(info.total_ms - info.replenish_wait_ms)
            render_ms.append(r_ms)
            wait_ms.append(info.replenish_wait_ms)
        n_tracked.append(info.n_tracked)
        if info.n_added + info.n_reacquired:
            repl_t.append(round(t, 4))
        if frame_sink is not None:
            frame_sink(k, t, rgb, info, target)
        if on_step is not None:
            on_step(t, pose, cmd, info, rgb)
        if done:
            stop_reason, converged, converge_time = "converged", True, t
            break
        if cmd.status == ARRIVED:
            stop_reason = "arrived"
            break
        if patience.expired(cmd, t):
            stop_reason = f"{cmd.status}: {cmd.message}"
            break
        if k == sim.n_steps:
            break
        history.record(pose, v, w)
        robot.step(np.array([v]), np.array([w]), sim.dt)
    traj = rec.trajectory(sim.dt, alpha_star, converged, converge_time, stop_reason)
    return ImageRun(
        trajectory=traj,
        n_target_features=init.n_target_features,
        n_matches0=init.n_matches,
        n_tracks0=init.n_tracks,
        n_virtual0=init.n_virtual,
        frame_ms=np.array(frame_ms),
        render_ms=np.array(render_ms),
        replenish_wait_ms=np.array(wait_ms),
        n_tracked=np.array(n_tracked),
        n_added=ctl.n_added_total,
        n_reacquired=ctl.n_reacquired_total,
        n_replenishments=ctl.n_replenishments,
        n_refinements=ctl.n_refinements,
        n_reanchored=ctl.n_reanchored_total,
        replenish_times_s=repl_t,
    )


__all__ = ["TARGET_POSE", "FrameSink", "ImageRun", "simulate_images"]
