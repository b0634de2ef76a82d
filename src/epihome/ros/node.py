"""``epihome node``: the image controller as a ROS 2 node, on the wire through Cyclone DDS.

Data flow (each arrow a ROS 2 topic, names remappable)::

    /camera/image_raw (Image; or .../compressed)  --> worker thread --> /cmd_vel (Twist or
    /camera/camera_info (CameraInfo)                                     TwistStamped)
    /epihome/capture_target (Empty)                                 --> /epihome/status
    /epihome/goal (Image), /epihome/cancel (Empty)                      (DiagnosticArray)
                                                                    --> /epihome/goal_status
                                                                        (GoalStatusArray)
                                                                    --> /epihome/pose
                                                                        (PoseStamped)
                                                                    --> /epihome/debug_image

Threads. Cyclone's listener thread only stores the newest image in a one-frame slot; a frame
that arrives while the previous one is still being processed is dropped and counted (never
queued: the robot must act on the newest view). One worker thread converts and runs
:class:`~epihome.pipeline.image_homing.ImageHomingController`. A watchdog thread sends a zero
command when no image has arrived for ``watchdog_s`` (0.5 s), and when the last command was not
zero and no command has followed it for ``watchdog_s`` (the worker held up by one frame, say);
the command such a frame yields is then withheld too (status ``late frame``), as it comes from
an image more than ``watchdog_s`` old. Every stop status, an arrival, a bad message, a missing
camera model or target, and :meth:`HomingNode.stop` (SIGINT/SIGTERM in the CLI: sent 3 times)
publish a zero command; the node never raises on a message.

Dropped frames. A gap the node made itself, frames dropped while the worker was busy, is not a
fault of the stream: when the stream itself had no stamp gap over ``max_gap_s``, the next frame
is accepted, the mean of the commands sent meanwhile is the robot's motion over it, and the
estimators go on (no restart). The status counts the dropped frames (``frames_dropped``,
``frames_dropped_per_s`` over the last 5 s) and the gaps so bridged (``own_gaps_bridged``).

Input checks. A compressed image is refused by the size in its header (PNG ``IHDR``, JPEG
``SOF``) before it is decoded unless it has the camera model's size (a small PNG can decode to
gigabytes). A ``camera_info`` that fails
:meth:`~epihome.perception.camera.PinholeCamera.check_plausible` is refused with the reason. The
first valid ``camera_info`` is the model for the whole run: one that differs from it later stops
the robot for good (status ``camera model changed``; every later frame gets a zero command and
the difference); restart the node to use a new calibration.

Status: ``diagnostic_msgs/DiagnosticArray`` with one ``DiagnosticStatus`` ("epihome homing"):
level OK (moving, aligning, arrived) / WARN (stopped: the message says why) / ERROR (no camera
model, no target, bad input) / STALE (watchdog); ``values`` carry the controller's state
(``rho_hat_m``, ``alpha_deg``, ``phi_deg``, ``psi_deg``, ``scale_m``, ``v_m_s``,
``omega_rad_s``, ``n_tracks``, ``n_inliers``, ``frames_dropped``, ``stamp_source``, ...) and
where a frame's time went: ``image_age_ms`` (receive time minus the header stamp: the camera
driver's and the transport's delay, ``nan`` without a stamp; both clocks are wall clocks, so
across machines it also holds their offset), ``wait_ms`` (receive to the worker's start) and
``frame_ms`` (conversion and controller, up to the command). Standard tools show it
(``rqt_runtime_monitor``, Foxglove's diagnostics panel, ``ros2 topic echo``).

Goals (a topic API with an action's shape; the ROS 2 action protocol itself is not spoken).
The target given at the start (or captured) is the first goal. A ``sensor_msgs/Image`` on
``/epihome/goal`` is a new goal: the target is replaced, a fresh controller initializes on the
next frame, and a goal still executing is aborted. ``std_msgs/Empty`` on ``/epihome/cancel``
stops the robot and holds it until the next goal. ``/epihome/goal_status`` carries the goal's
state as an action's status topic does (``action_msgs/GoalStatusArray``: a 16-byte goal id,
the time it was accepted, EXECUTING, then SUCCEEDED on arrival, CANCELED, or ABORTED when the
search and its retries gave up or a new goal replaced it; reliable, transient local, keep last
1). The feedback is ``/epihome/status``, the result's reason its last message.

Time. ``t`` is the image header stamp; a zero stamp is replaced by the receive time (wall
clock) and ``stamp_source`` says ``"receive time"``. The camera's latency: the controller
estimates the state at the stamp and moves it to the wall clock's now with the commands sent
since (:mod:`epihome.pipeline.latency`), when the stamp is within ``OTHER_CLOCK_S`` (10 s) of
the wall clock; a stamp farther away is on another clock and is used as is. Stamps that are
not trustworthy (a driver that stamps on reception): set the ``homing.latency_s`` parameter.

Pose. ``/epihome/pose`` is the estimated camera pose in the target camera's frame
(``frame_id`` ``epihome_target``; axes as a ROS optical frame: x right, y down, z forward):
position ``(-rho sin psi, 0, rho cos psi)`` m, orientation the rotation by ``-phi`` about y.
"""

from __future__ import annotations

import math
import threading
import time
import uuid
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from epihome.checks import check_fields, checked, flag, number
from epihome.errors import EpihomeError, InvalidParameterError
from epihome.io.mcap_log import GuardedRecorder
from epihome.perception.camera import MOUNT_ANGLE_CHECK, Mount, PinholeCamera
from epihome.pipeline.homing import ARRIVED, BAD_INPUT, OK, Command, HomingConfig
from epihome.pipeline.image_homing import ImageConfig, ImageHomingController
from epihome.pipeline.recovery import RecoveringHoming, SearchStart
from epihome.robot.kinematics import polar_to_cartesian
from epihome.ros import msgs
from epihome.ros.dds import RosPeer, check_topic
from epihome.ros.images import compressed_to_array, image_to_array

#: DiagnosticStatus levels (diagnostic_msgs/DiagnosticStatus).
_D = msgs.DiagnosticStatus
LEVEL_OK, LEVEL_WARN, LEVEL_ERROR, LEVEL_STALE = _D.OK, _D.WARN, _D.ERROR, _D.STALE
#: Node statuses beyond the controller's.
NO_CAMERA = "no camera model"
NO_TARGET = "no target"
NOT_INITIALIZED = "not initialized"
WATCHDOG = "watchdog"
CAMERA_CHANGED = "camera model changed"
LATE = "late frame"
TARGET_CAPTURED = "target captured"
GOAL_ACCEPTED = "goal accepted"
CANCELED = "canceled"
#: the statuses that end a goal as aborted (the search and retries gave up)
ABORTING = ("failed", "target not found")
SHUTDOWN = "shutdown"
#: An initialization that failed is retried at most this often (s).
INIT_RETRY_S = 1.0
#: The window of the status value ``frames_dropped_per_s`` (s).
DROP_WINDOW_S = 5.0


#: A header stamp this far (s) from the wall clock is on another clock: not an image's age.
OTHER_CLOCK_S = 10.0
#: The node's ROS 2 name (``ros2 node list``: ``/epihome``), as its parameters file's section.
NODE_NAME = "epihome"


@dataclass(frozen=True)
class NodeTopics:
    """ROS 2 topic names the node uses (before remapping)."""

    image: str = "/camera/image_raw"
    compressed: str = "/camera/image_raw/compressed"
    camera_info: str = "/camera/camera_info"
    capture: str = "/epihome/capture_target"
    goal: str = "/epihome/goal"  # sensor_msgs/Image: a new target image, a new goal
    cancel: str = "/epihome/cancel"  # std_msgs/Empty: stop, and wait for a new goal
    goal_status: str = "/epihome/goal_status"  # action_msgs/GoalStatusArray, latched
    cmd_vel: str = "/cmd_vel"
    status: str = "/epihome/status"
    pose: str = "/epihome/pose"
    debug_image: str = "/epihome/debug_image"

    def __post_init__(self) -> None:
        for name in self.__dataclass_fields__:
            check_topic(getattr(self, name))


@dataclass(frozen=True)
class NodeConfig:
    """Settings of :class:`HomingNode` (the controller's in ``homing`` and ``image``)."""

    homing: HomingConfig = field(default_factory=HomingConfig)
    # in real time a frame never waits for a background detection (ImageConfig.replenish_wait)
    image: ImageConfig = field(default_factory=lambda: ImageConfig(replenish_wait=False))
    stamped: bool = checked(False, flag())  # TwistStamped on cmd_vel
    compressed: bool = checked(False, flag())  # subscribe .../compressed (jpeg, png)
    # the first image (or the next after Empty) is the target
    capture_target: bool = checked(False, flag())
    debug_image: bool = checked(False, flag())
    # turn in place to find the target when it is not in view, and retry a failed attempt
    # (epihome.pipeline.recovery, its default settings)
    search: bool = checked(False, flag())
    watchdog_s: float = checked(0.5, number("s", positive=True, example="0.5"))
    # the camera's mount on the robot (deg): the rotation of base_link -> camera optical frame
    # beyond the axis swap (camera_info has none); pitch > 0 down, roll > 0 right side down
    camera_pitch_deg: float = checked(0.0, MOUNT_ANGLE_CHECK)
    camera_roll_deg: float = checked(0.0, MOUNT_ANGLE_CHECK)
    frame_id: str = "epihome_target"
    base_frame_id: str = "base_link"
    topics: NodeTopics = field(default_factory=NodeTopics)

    def __post_init__(self) -> None:
        check_fields(self)

    @property
    def mount(self) -> Mount | None:
        """The camera's :class:`~epihome.perception.camera.Mount` (None when level)."""
        if self.camera_pitch_deg == 0.0 and self.camera_roll_deg == 0.0:
            return None
        return Mount(self.camera_pitch_deg, self.camera_roll_deg)


@dataclass
class NodeStats:
    """Counters of a node's life (read by the CLI and the tests)."""

    frames_received: int = 0
    frames_processed: int = 0
    frames_dropped: int = 0
    own_gaps_bridged: int = 0  # frames accepted past max_gap_s because the node dropped frames
    late_frames: int = 0  # frames whose command was withheld: older than watchdog_s
    commands_sent: int = 0
    zero_commands_sent: int = 0
    watchdog_stops: int = 0
    last_status: str = ""
    last_message: str = ""


def _camera_info_fields(msg: Any) -> tuple:
    """``(K, D, model, width, height)`` of a CameraInfo, as :meth:`PinholeCamera.
    from_camera_info` takes them."""
    K = tuple(float(x) for x in msg.k)
    D = tuple(float(x) for x in msg.d)
    return K, D, str(msg.distortion_model), int(msg.width), int(msg.height)


def _fields_diff(old: tuple, new: tuple) -> str:
    names = ("K", "D", "distortion_model", "width", "height")
    parts = [f"{n} {o!r} -> {m!r}" for n, o, m in zip(names, old, new, strict=True) if o != m]
    return "; ".join(parts)


def pose_from_state(rho: float, psi: float, phi: float) -> tuple[NDArray, NDArray]:
    """Camera position (m) and orientation quaternion ``(x, y, z, w)`` in the target frame."""
    pose = _pose_msg(rho, psi, phi)
    p, q = pose.position, pose.orientation
    return np.array([p.x, p.y, p.z]), np.array([q.x, q.y, q.z, q.w])


def _pose_msg(rho: float, psi: float, phi: float) -> msgs.Pose:
    x, z, _ = polar_to_cartesian(np.array([rho, phi - psi, phi]))
    return msgs.planar_pose(x, z, phi)


class HomingNode:
    """The image controller on ROS 2 topics (see the module docstring).

    ``target``: the target image (``(H, W)`` or ``(H, W, 3)`` RGB uint8), or None with
    ``config.capture_target``. ``camera``: the camera model (OpenCV pixels), or None to take it
    from the first ``camera_info``. ``recorder``: an MCAP log
    (:class:`~epihome.io.mcap_log.McapRecorder`; the caller closes it after :meth:`stop`).
    Call :meth:`start`, then :meth:`stop` (or use ``with``).
    """

    def __init__(
        self,
        peer: RosPeer,
        config: NodeConfig | None = None,
        target: NDArray[np.uint8] | None = None,
        camera: PinholeCamera | None = None,
        recorder: Any = None,
    ) -> None:
        self.peer = peer
        self.config = config or NodeConfig()
        cfg = self.config
        if target is None and not cfg.capture_target:
            raise InvalidParameterError(
                "no target image: pass one (--target IMG) or capture it (--capture-target)"
            )
        self.stats = NodeStats()
        self._target = None if target is None else np.asarray(target)
        if camera is not None and cfg.mount is not None:
            if camera.mount is not None and camera.mount != cfg.mount:
                raise InvalidParameterError(
                    f"the camera model given has mount {camera.mount} but the node's parameters "
                    f"say camera_pitch_deg = {cfg.camera_pitch_deg:g}, camera_roll_deg = "
                    f"{cfg.camera_roll_deg:g}: give the mount once (the parameters)"
                )
            camera = camera.with_mount(cfg.mount)
        self._camera = camera
        self._camera_from_topic = camera is None
        self._ctl: ImageHomingController | RecoveringHoming | None = None
        self._initialized = False
        self._last_init_try = -math.inf
        self._capture_next = cfg.capture_target and target is None
        self._goal_msg: Any = None  # a goal image not taken yet
        self._cancel_next = False
        self._goal_id: list[int] | None = None  # the current goal's uuid (16 bytes)
        self._goal_stamp = msgs.Time()
        self._goal_state = msgs.GoalStatus.STATUS_UNKNOWN
        self._lock = threading.Lock()
        # commands and telemetry have their own locks: a stalled status write must never hold
        # back a zero command (the watchdog's, or stop's)
        self._pub_lock = threading.Lock()
        self._status_lock = threading.Lock()
        self._slot: tuple[Any, float, float] | None = None  # (msg, wall s, monotonic s)
        self._busy = False
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._stopping = False
        self._last_image_mono: float | None = None
        self._timed_out = False
        self._last_zero_mono = -math.inf
        # what went out on cmd_vel, (monotonic s, v, omega): the robot's motion over a gap
        self._cmd_log: deque[tuple[float, float, float]] = deque(maxlen=4096)
        self._last_cmd_mono: float | None = None
        self._moving = False  # the last command sent was not zero
        self._busy_since = math.inf
        self._drops: deque[float] = deque(maxlen=4096)  # monotonic time of each dropped frame
        # the stream's own largest stamp gap since the frame last taken by the worker (s), and
        # the frames dropped since then: a gap over max_gap_s is the node's doing only if
        # frames were dropped while the stream itself stayed within max_gap_s
        self._rx_last_t: float | None = None
        self._rx_gap = 0.0
        self._rx_dropped = 0
        self._prev_frame: tuple[float, float] | None = None  # (t s, monotonic s) last stepped
        self._step_mono = -math.inf  # monotonic s of the last stepped frame's command
        self._camera_info_fields: tuple | None = None  # the accepted camera_info's numbers
        self._camera_refused = ""  # why the last camera_info was refused
        self._camera_fault = ""  # set once the camera_info changed: the node stays stopped
        self._threads: list[threading.Thread] = []
        # an MCAP log (epihome.io.mcap_log.McapRecorder): each frame after its command, and
        # every zero command; a failing recorder is dropped, never the robot's commands
        self._record = GuardedRecorder(recorder)  # a no-op without a recorder
        t = cfg.topics
        twist_type = msgs.TwistStamped if cfg.stamped else msgs.Twist
        self._cmd_writer = peer.publisher(t.cmd_vel, twist_type)
        self._status_writer = peer.publisher(t.status, msgs.DiagnosticArray)
        self._goal_writer = peer.publisher(t.goal_status, msgs.GoalStatusArray, latched=True)
        self._pose_writer = peer.publisher(t.pose, msgs.PoseStamped)
        self._debug_writer = (
            peer.publisher(t.debug_image, msgs.Image, sensor=True) if cfg.debug_image else None
        )
        if cfg.compressed:
            peer.subscribe(t.compressed, msgs.CompressedImage, self._on_image, sensor=True)
        else:
            peer.subscribe(t.image, msgs.Image, self._on_image, sensor=True)
        peer.subscribe(t.camera_info, msgs.CameraInfo, self._on_camera_info, sensor=True)
        peer.subscribe(t.capture, msgs.Empty, self._on_capture)
        peer.subscribe(t.goal, msgs.Image, self._on_goal)
        peer.subscribe(t.cancel, msgs.Empty, self._on_cancel)
        if self._target is not None:  # the target given at the start is the first goal
            self._new_goal()
        peer.announce(NODE_NAME)  # ros_discovery_info: `ros2 node list` shows /epihome

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        """Start the worker and the watchdog threads."""
        for fn, name in ((self._work, "epihome-worker"), (self._watch, "epihome-watchdog")):
            th = threading.Thread(target=fn, name=name, daemon=True)
            th.start()
            self._threads.append(th)

    def stop(self, zero_repeats: int = 3, why: str = "the node is shutting down") -> None:
        """Publish a zero command ``zero_repeats`` times (50 ms apart) and stop the threads;
        nothing else is published after it."""
        # bounded: a publisher stuck in a write must not keep the zero commands from going out
        held = [lock for lock in (self._pub_lock, self._status_lock) if lock.acquire(timeout=2.0)]
        self._stopping = True
        for lock in held:
            lock.release()
        self._stop.set()
        self._wake.set()
        for th in self._threads:
            th.join(timeout=2.0)
        for i in range(max(1, zero_repeats)):
            self._write_cmd(0.0, 0.0, force=True)
            if i + 1 < zero_repeats:
                time.sleep(0.05)
        self._publish_status(SHUTDOWN, why, LEVEL_WARN, force=True)
        if self._ctl is not None:
            self._ctl.close()

    def __enter__(self) -> HomingNode:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ DDS callbacks
    def _on_image(self, msg: Any) -> None:
        wall, mono = time.time(), time.monotonic()
        try:
            t = msgs.stamp_to_s(msg.header.stamp) or wall
        except (AttributeError, TypeError, ValueError):
            t = wall
        with self._lock:
            self.stats.frames_received += 1
            self._last_image_mono = mono
            if self._rx_last_t is not None:
                self._rx_gap = max(self._rx_gap, t - self._rx_last_t)
            self._rx_last_t = t
            if self._busy or self._slot is not None:
                self.stats.frames_dropped += 1
                self._rx_dropped += 1
                self._drops.append(mono)
                if self._busy:
                    return
            self._slot = (msg, wall, mono)
        self._wake.set()

    def _on_camera_info(self, msg: Any) -> None:
        if not self._camera_from_topic:
            return  # the model was given (--camera-info YAML)
        try:
            fields = _camera_info_fields(msg)
        except (TypeError, ValueError) as exc:
            self._camera_refused = f"camera_info refused: malformed ({exc})"
            self._publish_status(NO_CAMERA, self._camera_refused, LEVEL_ERROR)
            return
        if self._camera_info_fields is not None:
            # the first valid camera_info is the model for the whole run
            # a driver republishes the same numbers; any change is a new calibration
            if self._camera_fault or fields == self._camera_info_fields:
                return
            self._camera_fault = (
                f"camera_info changed mid-run ({_fields_diff(self._camera_info_fields, fields)}): "
                "the estimate rests on the first model, so the robot stays stopped; restart "
                "the node to use the new calibration"
            )
            self._zero(CAMERA_CHANGED, self._camera_fault, LEVEL_ERROR)
            return
        try:
            cam = PinholeCamera.from_camera_info(*fields, mount=self.config.mount)
        except EpihomeError as exc:
            self._camera_refused = f"camera_info refused: {exc}"
            self._publish_status(NO_CAMERA, self._camera_refused, LEVEL_ERROR)
            return
        with self._lock:
            if self._camera is None:
                self._camera, self._camera_info_fields = cam, fields
                self._camera_refused = ""

    def _on_capture(self, msg: Any) -> None:
        with self._lock:
            self._capture_next = True

    def _on_goal(self, msg: Any) -> None:
        with self._lock:
            self._goal_msg = msg  # taken by the worker with the next frame

    def _on_cancel(self, msg: Any) -> None:
        with self._lock:
            self._cancel_next = True

    # ------------------------------------------------------------------ goals
    def _new_goal(self) -> None:
        """A goal for the current target: a new id, executing."""
        self._goal_id = list(uuid.uuid4().bytes)
        self._goal_stamp = msgs.time_from_s(time.time())
        self._set_goal(msgs.GoalStatus.STATUS_EXECUTING)

    def _set_goal(self, state: int) -> None:
        """Publish the goal's state on the goal-status topic (latched) when it changes."""
        if self._goal_id is None or state == self._goal_state:
            return
        self._goal_state = state
        info = msgs.GoalInfo(goal_id=msgs.UUID(uuid=self._goal_id), stamp=self._goal_stamp)
        arr = msgs.GoalStatusArray(status_list=[msgs.GoalStatus(goal_info=info, status=state)])
        with self._status_lock:
            if not self._stopping:
                self._goal_writer.write(arr)

    def _goal_events(self) -> bool:
        """A new goal or a cancel that came since the last frame; True: this frame is
        consumed (the robot was stopped and told why)."""
        with self._lock:
            goal, self._goal_msg = self._goal_msg, None
            cancel, self._cancel_next = self._cancel_next, False
        if cancel and goal is None:
            active = self._goal_state == msgs.GoalStatus.STATUS_EXECUTING
            self._set_goal(msgs.GoalStatus.STATUS_CANCELED)
            self._target, self._initialized = None, False
            self._zero(CANCELED, f"the goal was {'canceled' if active else 'already over'}: "
                       f"publish a target image on {self.config.topics.goal} for a new "
                       "one", LEVEL_WARN)  # fmt: skip
            return True
        if goal is not None:
            try:
                target = np.array(image_to_array(goal), copy=True)
            except InvalidParameterError as exc:
                self._zero(BAD_INPUT, f"goal image refused: {exc}", LEVEL_ERROR)
                return True
            if self._goal_state == msgs.GoalStatus.STATUS_EXECUTING:
                self._set_goal(msgs.GoalStatus.STATUS_ABORTED)  # replaced by the new one
            self._target, self._initialized = target, False
            self._last_init_try = -math.inf
            if self._ctl is not None:  # a fresh controller for the new target
                self._ctl.close()
                self._ctl = None
            self._new_goal()
            self._zero(GOAL_ACCEPTED, f"new goal: a {target.shape[1]} x {target.shape[0]} "
                       "target image", LEVEL_OK)  # fmt: skip
            return True
        return False

    # ------------------------------------------------------------------ threads
    def _work(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(timeout=0.1)
            self._wake.clear()
            with self._lock:
                item, self._slot = self._slot, None
                self._busy = item is not None
                if item is not None:
                    self._busy_since = time.monotonic()
                    gaps = (self._rx_gap, self._rx_dropped)
                    self._rx_gap, self._rx_dropped = 0.0, 0
            if item is None:
                continue
            try:
                self._process(*item, *gaps)
            except Exception as exc:  # noqa: BLE001 (a message must never kill the node)
                self._zero(BAD_INPUT, f"unexpected {type(exc).__name__}: {exc}", LEVEL_ERROR)
            finally:
                with self._lock:
                    self._busy = False
                    self._busy_since = math.inf
                    self.stats.frames_processed += 1

    def _watch(self) -> None:
        limit = self.config.watchdog_s
        period = min(0.05, limit / 5)
        while not self._stop.wait(period):
            now = time.monotonic()
            with self._lock:
                last_image, busy_since = self._last_image_mono, self._busy_since
            last_cmd = self._last_cmd_mono
            if last_image is None:
                continue  # nothing seen, nothing commanded yet
            no_image = now - last_image > limit
            # a stopped robot stays stopped; a moving one must hear from the node every
            # watchdog_s
            no_cmd = last_cmd is not None and self._moving and now - last_cmd > limit
            if not (no_image or no_cmd):
                self._timed_out = False
                continue
            # first at the timeout, then every watchdog_s while it lasts
            if self._timed_out and now - self._last_zero_mono < limit:
                continue
            if not self._timed_out:
                self.stats.watchdog_stops += 1
            self._timed_out = True
            if no_image:
                why = f"no image for {now - last_image:.2f} s (> {limit:g} s)"
            else:
                why = f"no command for {now - last_cmd:.2f} s (> {limit:g} s)"
                if now > busy_since:
                    why += f": the worker has been on one frame for {now - busy_since:.2f} s"
            self._zero(WATCHDOG, why, LEVEL_STALE)

    # ------------------------------------------------------------------ one frame
    def _process(
        self, msg: Any, wall: float, mono: float, rx_gap: float = 0.0, rx_dropped: int = 0
    ) -> None:
        tic = time.perf_counter()
        wait_ms = 1e3 * (time.monotonic() - mono)
        if self._camera_fault:
            self._zero(CAMERA_CHANGED, self._camera_fault, LEVEL_ERROR)
            return
        with self._lock:
            camera = self._camera
        if camera is None:
            why = self._camera_refused or (
                f"waiting for camera_info on {self.config.topics.camera_info} (or pass "
                "--camera-info YAML)"
            )
            self._zero(NO_CAMERA, why, LEVEL_ERROR)
            return
        try:
            if self.config.compressed:  # the size from the header first: a PNG can be a bomb
                img = compressed_to_array(msg, (int(camera.width), int(camera.height)))
            else:
                img = image_to_array(msg)
        except InvalidParameterError as exc:
            self._zero(BAD_INPUT, str(exc), LEVEL_ERROR)
            return
        t, source = msgs.stamp_to_s(msg.header.stamp), "header"
        if t == 0.0:
            t, source = wall, "receive time"
        if self._goal_events():
            return
        with self._lock:
            capture = self._capture_next
            self._capture_next = False
        if capture:
            self._target = np.array(img, copy=True)
            self._initialized = False
            self._last_init_try = -math.inf
            self._new_goal()
            self._zero(TARGET_CAPTURED, f"target captured at t = {t:.3f} s ({source})", LEVEL_OK)
            return
        if self._target is None:
            self._zero(NO_TARGET, f"no target: publish a target image on "
                       f"{self.config.topics.goal}, or std_msgs/Empty on "
                       f"{self.config.topics.capture} to capture one", LEVEL_ERROR)  # fmt: skip
            return
        if self._ctl is None:
            try:
                self._ctl = ImageHomingController(camera, self.config.homing, self.config.image)
                if self.config.search:  # a first view without the target starts a search
                    self._ctl = RecoveringHoming(self._ctl)
            except EpihomeError as exc:
                self._zero(NO_CAMERA, f"camera model refused: {exc}", LEVEL_ERROR)
                return
        if not self._initialized:
            self._initialize(img, t, mono)
            self._prev_frame = (t, mono)
            return
        # a zero sent since the last step (the watchdog's, a bad image's) stopped the robot
        # without the controller: its limiter must ramp up from rest again
        now: float | None = time.time()
        # the camera's latency is made up from the stamps when they are on this clock; a
        # stamp far from it (another clock: a camera's own, a simulation's) is not an age
        if source != "header" or abs(now - t) > OTHER_CLOCK_S:
            now = None
        stopped = self._last_zero_mono > self._step_mono
        if stopped:  # on the stamps' clock, the zero is in the commands the state moves by
            zero_at = None if now is None else now - (time.monotonic() - self._last_zero_mono)
            self._ctl.note_stop(sent_at=zero_at)
        gap_s, motion = self._own_gap(t, mono, rx_gap, rx_dropped, stopped)
        cmd = self._ctl.step(img, t, motion=motion, gap_s=gap_s, now=now)
        self._prev_frame = (t, mono)
        frame = self._ctl.last_frame
        frame_ms = 1e3 * (time.perf_counter() - tic)
        v, w = (cmd.v, cmd.omega) if cmd.ok and cmd.status != ARRIVED else (0.0, 0.0)
        age_s = time.monotonic() - mono
        if age_s > self.config.watchdog_s and (v != 0.0 or w != 0.0):
            # the watchdog has stopped the robot meanwhile; a command from an image this old
            # would drive it on a stale view
            self.stats.late_frames += 1
            self._ctl.note_stop(t)
            self._zero(LATE, f"the frame took {age_s:.2f} s from arrival to command (> "
                       f"watchdog_s = {self.config.watchdog_s:g} s): its command is withheld",
                       LEVEL_WARN)  # fmt: skip
            return
        self._write_cmd(v, w, stamp=msg.header.stamp)
        self._step_mono = time.monotonic()
        if cmd.status == ARRIVED:
            self._set_goal(msgs.GoalStatus.STATUS_SUCCEEDED)
        elif cmd.status in ABORTING:
            self._set_goal(msgs.GoalStatus.STATUS_ABORTED)
        level = LEVEL_OK if cmd.ok else (LEVEL_ERROR if cmd.status == BAD_INPUT else LEVEL_WARN)
        self._publish_status(
            cmd.status, cmd.message, level, cmd=cmd, t=t, source=source, frame_ms=frame_ms,
            n_tracks=frame.n_tracked if frame is not None else 0, wait_ms=wait_ms,
            age_ms=1e3 * (wall - t) if source == "header" else math.nan,
        )  # fmt: skip
        if cmd.ok and math.isfinite(cmd.rho_hat) and math.isfinite(cmd.psi):
            self._publish_pose(cmd, msg.header.stamp)
        if self._debug_writer is not None and frame is not None:
            self._publish_debug(img, frame, t, msg.header.stamp)
        self._record("step", t, cmd, frame=frame, image=img)

    def _own_gap(
        self, t: float, mono: float, rx_gap: float, rx_dropped: int, stopped: bool = False
    ) -> tuple[float | None, tuple[float, float] | None]:
        """``(gap_s, motion)`` for the controller: a gap since the last stepped frame that the
        node made itself (it dropped frames; the stream stayed within ``max_gap_s``) is
        accepted, and the robot's motion over it is the mean of the commands sent meanwhile,
        as it is after a zero the controller did not send (``stopped``); ``None`` for the
        controller's own rules (its last command is the motion, ``max_gap_s`` the gap)."""
        if self._prev_frame is None or not (rx_dropped or stopped):
            return None, None
        t0, mono0 = self._prev_frame
        motion = self._mean_command(mono0, mono)
        if not rx_dropped or rx_gap > self.config.homing.max_gap_s or not t > t0:
            return None, motion  # a gap of the stream itself is not bridged
        if t - t0 > self.config.homing.max_gap_s:
            self.stats.own_gaps_bridged += 1
        return t - t0, motion

    def _mean_command(self, a: float, b: float) -> tuple[float, float]:
        """Time-weighted mean of the commands in force over monotonic ``[a, b]`` (s)."""
        with self._pub_lock:  # the commands since a, and the one in force at a
            recent = []
            for c in reversed(self._cmd_log):
                recent.append(c)
                if c[0] <= a:
                    break
        if not recent:
            return 0.0, 0.0
        if b <= a:
            return recent[0][1], recent[0][2]
        v = w = 0.0
        end = b
        for t0, cv, cw in recent:  # newest first: each holds until the next one (or b)
            dt = max(end - max(t0, a), 0.0)
            v, w, end = v + cv * dt, w + cw * dt, min(end, t0)
        return v / (b - a), w / (b - a)

    def _initialize(self, img: NDArray, t: float, mono: float) -> None:
        if mono - self._last_init_try < INIT_RETRY_S:
            self._zero(NOT_INITIALIZED, "waiting to retry the initialization", LEVEL_WARN)
            return
        self._last_init_try = mono
        assert self._ctl is not None and self._target is not None
        try:
            init = self._ctl.initialize(self._target, img, t)
        except EpihomeError as exc:
            self._zero(NOT_INITIALIZED, f"{type(exc).__name__}: {exc} (retried every "
                       f"{INIT_RETRY_S:g} s)", LEVEL_ERROR)  # fmt: skip
            return
        self._initialized = True
        if isinstance(init, SearchStart):
            self._zero(OK, f"the target is not in view ({init.n_matches} matches): searching",
                       LEVEL_OK)  # fmt: skip
            return
        self._zero(OK, f"initialized: {init.n_matches} target matches, {init.n_tracks} tracks",
                   LEVEL_OK)  # fmt: skip

    # ------------------------------------------------------------------ publishing
    def _zero(self, status: str, message: str, level: int) -> None:
        self._write_cmd(0.0, 0.0)
        self._publish_status(status, message, level)
        now = time.time()
        self._record("command", now, 0.0, 0.0)
        self._record("status", now, status, message)

    @property
    def record_error(self) -> str:
        """Why the MCAP log stopped ("" while it records, or without one)."""
        return self._record.error

    def _write_cmd(self, v: float, omega: float, stamp: Any = None, force: bool = False) -> None:
        with self._pub_lock:
            if self._stopping and not force:
                return
            twist = msgs.Twist(
                linear=msgs.Vector3(x=float(v), y=0.0, z=0.0),
                angular=msgs.Vector3(x=0.0, y=0.0, z=float(omega)),
            )
            if self.config.stamped:
                header = msgs.Header(stamp=stamp or msgs.time_from_s(time.time()),
                                     frame_id=self.config.base_frame_id)  # fmt: skip
                self._cmd_writer.write(msgs.TwistStamped(header=header, twist=twist))
            else:
                self._cmd_writer.write(twist)
            self.stats.commands_sent += 1
            now = time.monotonic()
            self._last_cmd_mono = now
            self._moving = v != 0.0 or omega != 0.0
            self._cmd_log.append((now, float(v), float(omega)))
            if v == 0.0 and omega == 0.0:
                self.stats.zero_commands_sent += 1
                self._last_zero_mono = now

    def _publish_status(
        self, status: str, message: str, level: int, cmd: Command | None = None,
        t: float | None = None, source: str = "", frame_ms: float = math.nan,
        n_tracks: int = 0, wait_ms: float = math.nan, age_ms: float = math.nan,
        force: bool = False,
    ) -> None:  # fmt: skip
        values = {"status": status, "frames_received": self.stats.frames_received,
                  "frames_dropped": self.stats.frames_dropped,
                  "frames_dropped_per_s": f"{self._drop_rate():.2f}",
                  "own_gaps_bridged": self.stats.own_gaps_bridged}  # fmt: skip
        if t is not None:
            values.update(t_s=f"{t:.6f}", stamp_source=source, frame_ms=f"{frame_ms:.2f}",
                          wait_ms=f"{wait_ms:.2f}", image_age_ms=f"{age_ms:.2f}",
                          n_tracks=n_tracks)  # fmt: skip
        if cmd is not None:
            deg = math.degrees
            values.update(
                v_m_s=f"{cmd.v:.4f}", omega_rad_s=f"{cmd.omega:.4f}",
                rho_hat_m=f"{cmd.rho_hat:.4f}", rho_bar=f"{cmd.rho_bar:.5f}",
                alpha_deg=f"{deg(cmd.alpha):.3f}", phi_deg=f"{deg(cmd.phi):.3f}",
                psi_deg=f"{deg(cmd.psi):.3f}", scale_m=f"{cmd.scale_m:.4f}",
                sigma_scale_m=f"{cmd.sigma_scale_m:.4f}", sigma_pos_m=f"{cmd.sigma_pos_m:.4f}",
                n_correspondences=cmd.n_correspondences, n_inliers=cmd.n_inliers,
                mode=cmd.mode, limited=str(cmd.limited).lower(),
            )  # fmt: skip
        text = f"{status}: {message}" if message else status
        entry = msgs.DiagnosticStatus(
            level=level, name="epihome homing", message=text, hardware_id="epihome",
            values=[msgs.KeyValue(key=k, value=str(v)) for k, v in values.items()],
        )  # fmt: skip
        array = msgs.DiagnosticArray(
            header=msgs.Header(stamp=msgs.time_from_s(time.time()), frame_id=""), status=[entry]
        )
        # the last status (force, from stop) waits a bounded time for a stalled writer
        if not self._status_lock.acquire(timeout=1.0 if force else -1):
            return
        try:
            if self._stopping and not force:
                return
            self._status_writer.write(array)
            self.stats.last_status, self.stats.last_message = status, message
        finally:
            self._status_lock.release()

    def _drop_rate(self) -> float:
        """Frames dropped per second over the last ``DROP_WINDOW_S`` (s)."""
        now = time.monotonic()
        with self._lock:  # the window's drops only: older ones are let go
            while self._drops and now - self._drops[0] > DROP_WINDOW_S:
                self._drops.popleft()
            n = len(self._drops)
        return n / DROP_WINDOW_S

    def _publish_pose(self, cmd: Command, stamp: Any) -> None:
        pose = msgs.PoseStamped(
            header=msgs.Header(stamp=stamp, frame_id=self.config.frame_id),
            pose=_pose_msg(cmd.rho_hat, cmd.psi, cmd.phi),
        )
        with self._status_lock:
            if not self._stopping:
                self._pose_writer.write(pose)

    def _publish_debug(self, img: NDArray, frame: Any, t: float, stamp: Any) -> None:
        import cv2

        from epihome.plotting.camera_view import draw_camera_view
        from epihome.ros.images import array_to_image

        rgb = img if img.ndim == 3 else cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
        target = self._target
        if target is not None and target.ndim == 2:
            target = cv2.cvtColor(target, cv2.COLOR_GRAY2RGB)
        bgr = draw_camera_view(rgb, frame, target, t)
        out = array_to_image(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), stamp, "camera")
        with self._status_lock:
            if not self._stopping and self._debug_writer is not None:
                self._debug_writer.write(out)


__all__ = [
    "HomingNode",
    "NodeConfig",
    "NodeStats",
    "NodeTopics",
    "pose_from_state",
]
