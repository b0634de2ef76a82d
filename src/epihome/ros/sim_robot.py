"""``epihome sim-robot``: the rendered room as a ROS 2 robot, in real time.

At ``rate_hz`` the robot's camera image is rendered (:class:`~epihome.world.room.RoomWorld`)
and published as ``/camera/image_raw`` (``rgb8``) with ``/camera/camera_info`` and ``/odom``
(``nav_msgs/Odometry`` as REP 105: the true pose of the child frame ``base_link`` in the
target camera's frame ``epihome_target``, whose axes are a ROS optical frame, x right, y down,
z forward; the camera is on the rotation axis; twist in ``base_link``: ``linear.x = v``,
``angular.z = omega``). Commands come on ``/cmd_vel`` (``Twist``:
``linear.x = v`` m/s forward, ``angular.z = omega`` rad/s, positive to the left, as REP 103's
``base_link``). Between two frames the unicycle is integrated exactly
(:func:`~epihome.robot.kinematics.integrate_exact`), piecewise over the commands in the order
they arrived; a command older than ``watchdog_s`` (0.5 s) counts as zero. A ``base`` with a
deadband (:class:`~epihome.robot.base.BaseModel`) executes a command below its minimums as
zero, and needs its breakaway factor times them to start from rest. With ``image_delay_s``
each image is published that long after it was rendered (at the first frame time after, so
the delay is rounded up to the frame period), stamped when it was rendered: a camera's
latency, which the node reads from the stamps.

With a ``distortion`` the pinhole render is warped to the distorted camera (``cv2.remap``; the
map sends each distorted pixel to its undistorted position) and camera_info states the model
and coefficients. Stamps are the wall clock.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from epihome.errors import InvalidParameterError
from epihome.io.mcap_log import GuardedRecorder
from epihome.perception.camera import PinholeCamera
from epihome.robot.base import BaseModel, SimulatedBase
from epihome.robot.kinematics import integrate_exact, wrap_angle
from epihome.ros import msgs
from epihome.ros.dds import RosPeer
from epihome.ros.images import array_to_image


@dataclass(frozen=True)
class SimRobotConfig:
    """Settings of :class:`SimRobot` (a pose is ``(x m, z m, phi rad)``)."""

    start: tuple[float, float, float] = (-0.4, -1.6, math.radians(-10.0))
    rate_hz: float = 12.0
    watchdog_s: float = 0.5
    frame_id: str = "epihome_target"
    camera_frame_id: str = "camera"
    base_frame_id: str = "base_link"  # /odom's child frame (REP 105)
    #: the base's deadband and static friction (epihome.robot.base; default: ideal)
    base: BaseModel = BaseModel()
    #: the camera's latency (s): an image is published this long after it was taken (at the
    #: first frame time after that), stamped when it was taken
    image_delay_s: float = 0.0
    #: faults on the published images (sim.faults: a blackout, an occluder band), by the
    #: time since the start (s)
    faults: Any = None

    def __post_init__(self) -> None:
        if not (isinstance(self.rate_hz, int | float) and 0 < self.rate_hz <= 200):
            raise InvalidParameterError(f"rate must be in (0, 200] Hz, got {self.rate_hz!r}")
        if not (0 < self.watchdog_s < math.inf):
            raise InvalidParameterError(f"watchdog_s must be positive, got {self.watchdog_s!r}")
        if len(self.start) != 3 or not all(math.isfinite(float(v)) for v in self.start):
            raise InvalidParameterError(f"start must be finite (x, z, phi), got {self.start!r}")
        d = self.image_delay_s
        if isinstance(d, bool) or not isinstance(d, int | float) or not 0 <= d <= 2.0:
            raise InvalidParameterError(
                f"image_delay_s must be in [0, 2] s (a camera's latency), got {d!r}"
            )


@dataclass
class SimRobotResult:
    """What a run of :class:`SimRobot` recorded (one row per published frame)."""

    t: list[float] = field(default_factory=list)  # s since the start
    pose: list[tuple[float, float, float]] = field(default_factory=list)
    v: list[float] = field(default_factory=list)  # the command in force at the frame
    omega: list[float] = field(default_factory=list)
    commands_received: int = 0
    frames_published: int = 0

    def summary(self) -> dict[str, Any]:
        x, z, phi = self.pose[-1] if self.pose else (math.nan, math.nan, math.nan)
        return {
            "final_position_error_m": float(math.hypot(x, z)),
            "final_heading_error_deg": float(math.degrees(float(wrap_angle(phi)))),
            "final_pose": {"x_m": x, "z_m": z, "phi_deg": math.degrees(phi)},
            "duration_s": self.t[-1] if self.t else 0.0,
            "commands_received": self.commands_received,
            "frames_published": self.frames_published,
        }

    def write(self, out_dir: Path) -> None:
        """``trajectory.csv`` and ``summary.json`` into ``out_dir``."""
        out_dir.mkdir(parents=True, exist_ok=True)
        with open(out_dir / "trajectory.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["t_s", "x_m", "z_m", "phi_deg", "v_m_s", "omega_rad_s"])
            for t, (x, z, phi), v, om in zip(self.t, self.pose, self.v, self.omega, strict=True):
                w.writerow([f"{t:.4f}", f"{x:.6f}", f"{z:.6f}", f"{math.degrees(phi):.4f}",
                            f"{v:.5f}", f"{om:.5f}"])  # fmt: skip
        (out_dir / "summary.json").write_text(json.dumps(self.summary(), indent=2) + "\n")


def distortion_maps(camera: PinholeCamera) -> tuple[NDArray, NDArray] | None:
    """``cv2.remap`` maps from the distorted image to the pinhole render (None: no lens)."""
    dist = camera.distortion
    if dist is None or dist.is_identity:
        return None
    W, H = int(camera.width), int(camera.height)
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    uv = np.column_stack([u.ravel(), v.ravel()])
    xn = camera.normalize(uv)  # undistorted normalized points of every distorted pixel
    pinhole = dataclasses.replace(camera, distortion=None)
    src = pinhole.denormalize(xn)
    return (
        src[:, 0].reshape(H, W).astype(np.float32),
        src[:, 1].reshape(H, W).astype(np.float32),
    )


def camera_info_msg(camera: PinholeCamera, stamp: Any, frame_id: str) -> Any:
    """A ``sensor_msgs/CameraInfo`` for ``camera`` (OpenCV pixels)."""
    K = [float(camera.fx), float(camera.skew), float(camera.cx), 0.0, float(camera.fy),
         float(camera.cy), 0.0, 0.0, 1.0]  # fmt: skip
    P = K[:3] + [0.0] + K[3:6] + [0.0] + K[6:] + [0.0]
    dist = camera.distortion
    if dist is None or dist.model == "none":
        model, D = "plumb_bob", [0.0] * 5
    else:
        model, D = dist.model, [float(c) for c in dist.coefficients]
    return msgs.CameraInfo(
        header=msgs.Header(stamp=stamp, frame_id=frame_id), height=int(camera.height),
        width=int(camera.width), distortion_model=model, d=D, k=K,
        r=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0], p=P,
    )  # fmt: skip


class SimRobot:
    """The rendered room on ROS 2 topics (see the module docstring).

    ``world``: a :class:`~epihome.world.room.RoomWorld` (its camera is the pinhole render);
    ``camera``: the published camera (the world's, possibly with a distortion).
    """

    def __init__(
        self, peer: RosPeer, world: Any, camera: PinholeCamera | None = None,
        config: SimRobotConfig | None = None, recorder: Any = None,
    ) -> None:  # fmt: skip
        self.peer = peer
        # an MCAP log: the rendered image and the true pose per frame, every command received
        self._record = GuardedRecorder(recorder)  # a no-op without a recorder
        self.world = world
        self.camera = camera or world.camera
        self.config = config or SimRobotConfig()
        self._maps = distortion_maps(self.camera)
        self._lock = threading.Lock()
        self._cmds: list[tuple[float, float, float]] = []  # (monotonic s, v, omega) executed
        self._base = SimulatedBase(self.config.base)  # what the base executes of a command
        self._last_cmd: tuple[float, float, float] | None = None
        self._ended = False
        self.result = SimRobotResult()
        self._image_writer = peer.publisher("/camera/image_raw", msgs.Image, sensor=True)
        self._info_writer = peer.publisher("/camera/camera_info", msgs.CameraInfo, sensor=True)
        self._odom_writer = peer.publisher("/odom", msgs.Odometry)
        peer.subscribe("/cmd_vel", msgs.Twist, self._on_cmd)
        peer.announce("epihome_sim_robot")  # ros_discovery_info: `ros2 node list`

    def _on_cmd(self, msg: Any) -> None:
        v, w = float(msg.linear.x), float(msg.angular.z)
        if not (math.isfinite(v) and math.isfinite(w)):
            v = w = 0.0  # a robot base refuses a non-finite command
        with self._lock:
            if self._ended:  # after run(): the log may be closed, the count is final
                return
            now = time.monotonic()
            last = self._cmds[-1] if self._cmds else self._last_cmd
            if last is None or now - last[0] > self.config.watchdog_s:
                self._base = SimulatedBase(self.config.base)  # stood still: from rest again
            self._cmds.append((now, *self._base(v, w)))
            self.result.commands_received += 1
            # counted and logged together: a command that arrived while the run ended was
            # counted and not logged (413 logged of 414 counted, once in a loaded suite)
            self._record("command", time.time(), v, w)

    @property
    def record_error(self) -> str:
        """Why the MCAP log stopped ("" while it records, or without one)."""
        return self._record.error

    def _advance(self, pose: NDArray, t0: float, t1: float) -> tuple[NDArray, float, float]:
        """Integrate from monotonic ``t0`` to ``t1`` over the commands received."""
        with self._lock:
            cmds, self._cmds = self._cmds, []
        t, last = t0, self._last_cmd
        for c in cmds:  # each command holds from its arrival until the next one
            start = max(c[0], t0)
            pose = self._hold(pose, last, t, start)
            t, last = start, c
        pose = self._hold(pose, last, t, t1)
        self._last_cmd = last
        v, w = self._in_force(last, t1)
        return pose, v, w

    def _in_force(self, cmd: tuple[float, float, float] | None, t: float) -> tuple[float, float]:
        if cmd is None or t - cmd[0] > self.config.watchdog_s:
            return 0.0, 0.0
        return cmd[1], cmd[2]

    def _hold(
        self, pose: NDArray, cmd: tuple[float, float, float] | None, t0: float, t1: float
    ) -> NDArray:
        if t1 <= t0:
            return pose
        if cmd is not None:  # in force until the watchdog expires
            t_end = min(t1, cmd[0] + self.config.watchdog_s)
            if t_end > t0:
                pose = integrate_exact(pose, cmd[1], cmd[2], t_end - t0)
        return pose

    def run(self, duration_s: float, stop: threading.Event | None = None) -> SimRobotResult:
        """Publish frames in real time for ``duration_s`` (or until ``stop`` is set)."""
        import cv2

        cfg = self.config
        stop = stop or threading.Event()
        pose = np.array(cfg.start, dtype=float)
        period = 1.0 / cfg.rate_hz
        t_start = time.monotonic()
        t_prev = t_start
        k = 0
        pending: deque[tuple[float, Any, NDArray]] = deque()  # (due monotonic s, stamp, image)
        while not stop.is_set():
            now = time.monotonic()
            if now - t_start > duration_s:
                break
            pose, v, w = self._advance(pose, t_prev, now)
            t_prev = now
            try:
                rgb = self.world.render(pose)
            except InvalidParameterError:
                break  # left the room: the run is over
            if self._maps is not None:
                rgb = cv2.remap(rgb, self._maps[0], self._maps[1], cv2.INTER_LINEAR)
            if cfg.faults is not None:  # what the camera delivers: blacked out, occluded
                rgb = cfg.faults.image(now - t_start, rgb)
            stamp = msgs.time_from_s(time.time())
            pending.append((now + cfg.image_delay_s, stamp, rgb))  # taken now, stamped now
            while pending and pending[0][0] <= now + 1e-6:  # delivered: its latency is over
                _, taken, img = pending.popleft()
                self._info_writer.write(camera_info_msg(self.camera, taken, cfg.camera_frame_id))
                self._image_writer.write(array_to_image(img, taken, cfg.camera_frame_id))
            self._odom_writer.write(self._odom(pose, v, w, stamp))
            t_wall = msgs.stamp_to_s(stamp)
            self._record("image", t_wall, rgb)
            self._record("poses", t_wall, true=pose)
            r = self.result
            r.t.append(now - t_start)
            r.pose.append((float(pose[0]), float(pose[1]), float(pose[2])))
            r.v.append(v)
            r.omega.append(w)
            r.frames_published += 1
            k += 1
            delay = t_start + k * period - time.monotonic()
            if delay > 0:
                stop.wait(delay)
        with self._lock:
            self._ended = True
        return self.result

    def _odom(self, pose: NDArray, v: float, w: float, stamp: Any) -> Any:
        x, z, phi = (float(p) for p in pose)
        return msgs.Odometry(
            header=msgs.Header(stamp=stamp, frame_id=self.config.frame_id),
            child_frame_id=self.config.base_frame_id,
            pose=msgs.PoseWithCovariance(
                pose=msgs.planar_base_pose(x, z, phi), covariance=[0.0] * 36
            ),
            twist=msgs.TwistWithCovariance(
                twist=msgs.Twist(
                    linear=msgs.Vector3(x=v, y=0.0, z=0.0),
                    angular=msgs.Vector3(x=0.0, y=0.0, z=w),
                ),
                covariance=[0.0] * 36,
            ),
        )


__all__ = ["SimRobot", "SimRobotConfig", "SimRobotResult", "camera_info_msg", "distortion_maps"]
