"""The MCAP log of a run (``--record FILE.mcap``): a file Foxglove opens with no set-up.

:class:`McapRecorder` writes Foxglove's well-known schemas (protobuf) and epihome's own JSON
records. Every message's log time is the run's clock ``t_s`` in integer nanoseconds (the SDK
takes 0, so a run starting at t = 0 is recorded as is, near 1970-01-01 in Foxglove's
timeline); messages that carry a timestamp get the same time, which is what the Image panel
uses to pair an image with its annotations.

Channels and the panels that show them:

============================  ===========================  ===================================
topic                         schema (encoding)            panel
============================  ===========================  ===================================
``/camera/image/compressed``  foxglove.CompressedImage     Image panel (JPEG, frame ``camera``)
``/camera/calibration``       foxglove.CameraCalibration   Image / 3D panel (with each image)
``/camera/tracks``            foxglove.ImageAnnotations    Image panel, as the image's
                                                           annotations: inliers green, rejected
                                                           red dots, lost red crosses, virtual
                                                           view points blue, a count label
``/tf``                       foxglove.FrameTransforms     3D panel: frames ``plane`` (root)
                                                           -> ``target`` -> ``camera_estimated``,
                                                           ``camera_true``, ``goal``
``/pose/estimated``           foxglove.PoseInFrame         3D panel (pose arrow), Plot panel
``/pose/true``                foxglove.PoseInFrame         (``.pose.position.x`` ...)
``/epihome/state``            epihome.State (JSON)         Plot panel: ``/epihome/state.rho_hat_m``,
                                                           ``.alpha_deg``, ``.phi_deg``, ...
``/epihome/cmd``              epihome.Command (JSON)       Plot panel: ``/epihome/cmd.v_m_s``
``/epihome/status``           epihome.Status (JSON)        Raw Messages panel
``/epihome/timing``           epihome.Timing (JSON)        Plot panel: ``/epihome/timing.total_ms``
============================  ===========================  ===================================

The JSON channels carry a JSON schema (so the Plot panel offers their fields); a value that is
not finite (NaN: not measured) is written as ``null``.

Frames. The world frame (``target`` by default) is the target camera frame: ``x`` right, ``y``
down, ``z`` forward, motion in the plane ``y = 0``. A planar pose ``(x, z, phi)`` becomes the
translation ``(x, 0, z)`` and a rotation about ``y`` (:func:`planar_quaternion`). Because the
3D panel draws its grid in the x-y plane of a z-up frame, the tree's root is ``plane``: a z-up
frame at the target camera centre (``x`` = target forward, ``y`` = target left, ``z`` = up),
fixed by the static rotation :data:`PLANE_TO_TARGET`; ``goal`` is the ``target`` argument of
:meth:`McapRecorder.poses` (the origin by default). The image frame ``camera`` is not in the
tree (the Image panel does not need it).

Pixels. Track coordinates are in the camera model's pixel convention (OpenCV, origin at the
centre of the top-left pixel, for the image controller's camera); annotations are shifted to
Foxglove's (origin at the top-left *corner* of the image: ``+0.5`` px, and ``-origin_px`` for a
camera with another origin). The calibration's ``K`` has its principal point moved the same
way to the image corner (ROS convention).
"""

from __future__ import annotations

import json
import math
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import foxglove
import numpy as np
from foxglove.channels import (
    CameraCalibrationChannel,
    CompressedImageChannel,
    FrameTransformsChannel,
    ImageAnnotationsChannel,
    PoseInFrameChannel,
)
from foxglove.messages import (
    CameraCalibration,
    Color,
    CompressedImage,
    FrameTransform,
    FrameTransforms,
    ImageAnnotations,
    Point2,
    PointsAnnotation,
    PointsAnnotationType,
    Pose,
    PoseInFrame,
    Quaternion,
    TextAnnotation,
    Timestamp,
    Vector3,
)
from numpy.typing import ArrayLike, NDArray

from epihome.closing import Closing
from epihome.errors import EpihomeError, InvalidParameterError
from epihome.robot.kinematics import polar_to_cartesian

if TYPE_CHECKING:
    from epihome.perception.camera import PinholeCamera
    from epihome.pipeline.homing import Command
    from epihome.pipeline.image_homing import FrameInfo

TOPIC_IMAGE = "/camera/image/compressed"
TOPIC_CALIBRATION = "/camera/calibration"
TOPIC_TRACKS = "/camera/tracks"
TOPIC_TF = "/tf"
TOPIC_POSE_ESTIMATED = "/pose/estimated"
TOPIC_POSE_TRUE = "/pose/true"
TOPIC_STATE = "/epihome/state"
TOPIC_CMD = "/epihome/cmd"
TOPIC_STATUS = "/epihome/status"
TOPIC_TIMING = "/epihome/timing"

IMAGE_FRAME = "camera"
PLANE_FRAME = "plane"
ESTIMATED_FRAME = "camera_estimated"
TRUE_FRAME = "camera_true"
GOAL_FRAME = "goal"

#: Rotation (x, y, z, w) of ``target`` in ``plane``: columns of R are the target axes in the
#: plane frame, x_t = (0, -1, 0), y_t = (0, 0, -1), z_t = (1, 0, 0) (ROS's optical frame).
PLANE_TO_TARGET = (-0.5, 0.5, -0.5, 0.5)

# Colours of epihome.plotting.camera_view (BGR GREEN (0, 200, 0), RED (0, 0, 230)) as RGBA
# 0..1; not imported: that module pulls in the whole image pipeline.
INLIER_RGBA = (0.0, 200 / 255, 0.0, 1.0)
REJECTED_RGBA = (230 / 255, 0.0, 0.0, 1.0)
VIRTUAL_RGBA = (0.2, 0.6, 1.0, 1.0)
_WHITE = Color(r=1.0, g=1.0, b=1.0, a=1.0)
_LABEL_BG = Color(r=0.0, g=0.0, b=0.0, a=0.5)

_TIMING_KEYS = ("track_ms", "control_ms", "replenish_ms", "total_ms")
_FOXGLOVE_DISTORTION = {  # epihome (ROS) model -> Foxglove's name
    "plumb_bob": "plumb_bob",
    "rational_polynomial": "rational_polynomial",
    "equidistant": "kannala_brandt",
}

_NUM = {"type": ["number", "null"]}  # null: not measured (NaN)
_INT = {"type": "integer"}


def _object_schema(title: str, properties: dict[str, Any]) -> dict[str, Any]:
    return {
        "title": title,
        "type": "object",
        "properties": properties,
        "required": list(properties),
    }


STATE_SCHEMA = _object_schema(
    "epihome.State",
    {
        "rho_bar": _NUM,
        "rho_hat_m": _NUM,
        "alpha_deg": _NUM,
        "phi_deg": _NUM,
        "psi_deg": _NUM,
        "sigma_pos_m": _NUM,
        "sigma_phi_deg": _NUM,
        "scale_m": _NUM,
        "sigma_scale_m": _NUM,
        "n_correspondences": _INT,
        "n_inliers": _INT,
        "mode": {"type": "string"},
        "coasting": {"type": "boolean"},
        "limited": {"type": "boolean"},
    },
)
CMD_SCHEMA = _object_schema("epihome.Command", {"v_m_s": _NUM, "omega_rad_s": _NUM})
STATUS_SCHEMA = _object_schema(
    "epihome.Status", {"status": {"type": "string"}, "message": {"type": "string"}}
)
TIMING_SCHEMA = _object_schema("epihome.Timing", {k: _NUM for k in _TIMING_KEYS})


def planar_quaternion(phi: float) -> tuple[float, float, float, float]:
    """Rotation ``(x, y, z, w)`` of a camera with heading ``phi`` (rad) in the world frame.

    The camera axes in world coordinates are ``R_wc(phi) = [[cos phi, 0, -sin phi], [0, 1, 0],
    [sin phi, 0, cos phi]]`` (:func:`epihome.perception.camera.camera_rotation`), a rotation by
    ``-phi`` about ``y``, so::

        q = (x, y, z, w) = (0, -sin(phi / 2), 0, cos(phi / 2))

    and ``q`` rotates the optical axis ``(0, 0, 1)`` to ``(-sin phi, 0, cos phi)``.
    """
    h = 0.5 * float(phi)
    return (0.0, -math.sin(h), 0.0, math.cos(h))


def time_ns(t_s: float) -> int:
    """``t_s`` (s, finite, >= 0) as integer nanoseconds (MCAP log times are unsigned)."""
    try:
        t = float(t_s)
    except (TypeError, ValueError):
        raise InvalidParameterError(f"t_s must be a time in s, got {t_s!r}") from None
    if not (math.isfinite(t) and t >= 0.0):
        raise InvalidParameterError(f"t_s must be a finite time >= 0 s, got {t_s!r}")
    return round(t * 1e9)


def _timestamp(ns: int) -> Timestamp:
    return Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


def _num(x: Any) -> float | None:
    """A float for JSON, ``None`` (null) where not finite: json would write NaN otherwise."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _deg(x: Any) -> float | None:
    x = _num(x)
    return None if x is None else math.degrees(x)


def _color(rgba: tuple[float, float, float, float]) -> Color:
    return Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def _points(uv: NDArray) -> list[Point2]:
    # the SDK takes only a list of Point2: this comprehension is the only per-point work
    return [Point2(x=u, y=v) for u, v in uv.tolist()]


def _pose_parts(pose: NDArray) -> tuple[Vector3, Quaternion]:
    """Translation ``(x, 0, z)`` and rotation of a planar pose (SDK messages have no getters,
    so the parts are built once and shared by the transform and the pose)."""
    qx, qy, qz, qw = planar_quaternion(pose[2])
    return (
        Vector3(x=float(pose[0]), y=0.0, z=float(pose[1])),
        Quaternion(x=qx, y=qy, z=qz, w=qw),
    )


def _planar(pose: ArrayLike | None, name: str) -> NDArray | None:
    """``(x, z, phi)`` as floats, or None when absent or not finite (nothing to draw)."""
    if pose is None:
        return None
    p = np.asarray(pose, dtype=float)
    if p.shape != (3,):
        raise InvalidParameterError(f"{name} must be a planar pose (x, z, phi), got {pose!r}")
    return p if np.all(np.isfinite(p)) else None


class McapRecorder(Closing):
    """Records a run into an MCAP file for Foxglove (channels in the module docstring).

    ``path``: a ``.mcap`` file in an existing folder (an existing file is replaced unless
    ``overwrite=False``); ``camera``: the camera model, for ``/camera/calibration`` and the
    pixel origin of the tracks (without it: no calibration, OpenCV pixels); ``frame_id_world``:
    the name of the world (target camera) frame; ``jpeg_quality``: 1..100.

    The recorder owns a private :class:`foxglove.Context`: its channels go to its file only,
    never to the SDK's global context or another recorder. Use it as a context manager or call
    :meth:`close` (idempotent); recording after close raises :class:`EpihomeError`.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        camera: PinholeCamera | None = None,
        frame_id_world: str = "target",
        jpeg_quality: int = 85,
        overwrite: bool = True,
    ) -> None:
        self.path = Path(path)
        if self.path.suffix.lower() != ".mcap":
            raise InvalidParameterError(
                f"the recording must be a .mcap file, got {str(path)!r}; e.g. run.mcap"
            )
        if not self.path.parent.is_dir():
            raise InvalidParameterError(
                f"the folder of the recording {str(path)!r} does not exist; create it first"
            )
        if self.path.is_dir():
            raise InvalidParameterError(f"the recording {str(path)!r} is a folder, not a file")
        if not (isinstance(jpeg_quality, int) and 1 <= jpeg_quality <= 100):
            raise InvalidParameterError(f"jpeg_quality must be 1..100, got {jpeg_quality!r}")
        names = {PLANE_FRAME, ESTIMATED_FRAME, TRUE_FRAME, GOAL_FRAME, IMAGE_FRAME}
        if not isinstance(frame_id_world, str) or not frame_id_world or frame_id_world in names:
            raise InvalidParameterError(
                f"frame_id_world must be a non-empty name other than {sorted(names)}, got "
                f"{frame_id_world!r}"
            )
        self.camera = camera
        self.frame_id_world = frame_id_world
        self.jpeg_quality = jpeg_quality
        self._closed = False
        if camera is not None:
            u0, v0 = camera.origin_px  # type: ignore[misc]
            self._shift = np.array([0.5 - u0, 0.5 - v0])
            self._calib_args = _calibration_args(camera)
            self._marker_px = float(max(2, int(camera.width) // 213))
        else:
            self._shift = np.array([0.5, 0.5])
            self._calib_args = None
            self._marker_px = 3.0  # camera_view's radius at 640 px
        self._context = foxglove.Context()
        ctx = self._context
        self._ch_image = CompressedImageChannel(TOPIC_IMAGE, context=ctx)
        self._ch_calibration = CameraCalibrationChannel(TOPIC_CALIBRATION, context=ctx)
        self._ch_tracks = ImageAnnotationsChannel(TOPIC_TRACKS, context=ctx)
        self._ch_tf = FrameTransformsChannel(TOPIC_TF, context=ctx)
        self._ch_pose = {
            "estimated": PoseInFrameChannel(TOPIC_POSE_ESTIMATED, context=ctx),
            "true": PoseInFrameChannel(TOPIC_POSE_TRUE, context=ctx),
        }
        self._ch_state = foxglove.Channel(TOPIC_STATE, schema=STATE_SCHEMA, context=ctx)
        self._ch_cmd = foxglove.Channel(TOPIC_CMD, schema=CMD_SCHEMA, context=ctx)
        self._ch_status = foxglove.Channel(TOPIC_STATUS, schema=STATUS_SCHEMA, context=ctx)
        self._ch_timing = foxglove.Channel(TOPIC_TIMING, schema=TIMING_SCHEMA, context=ctx)
        try:
            self._writer = foxglove.open_mcap(self.path, allow_overwrite=overwrite, context=ctx)
        except OSError as exc:
            for ch in self._channels():
                ch.close()
            raise InvalidParameterError(
                f"cannot write the recording {str(path)!r}: {exc}"
                + ("; pass overwrite=True to replace it" if self.path.exists() else "")
            ) from exc

    # ------------------------------------------------------------------------- life cycle
    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Finish the file (summary, index) and release the channels; safe to call again."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.close()
        finally:
            for ch in self._channels():
                ch.close()

    def _channels(self) -> list[Any]:
        return [
            self._ch_image, self._ch_calibration, self._ch_tracks, self._ch_tf,
            *self._ch_pose.values(), self._ch_state, self._ch_cmd, self._ch_status,
            self._ch_timing,
        ]  # fmt: skip

    def _ns(self, t_s: float) -> int:
        if self._closed:
            raise EpihomeError(f"the recorder of {str(self.path)!r} is closed")
        return time_ns(t_s)

    def _json(self, channel: foxglove.Channel, ns: int, record: dict[str, Any]) -> None:
        # serialized here, not by Channel.log: allow_nan=False proves no NaN slipped through
        channel.log(json.dumps(record, allow_nan=False).encode(), log_time=ns)

    # ------------------------------------------------------------------------- camera
    def image(self, t_s: float, rgb_or_gray: NDArray) -> None:
        """The frame (RGB ``(H, W, 3)``, RGBA or gray ``(H, W)``, uint8) as JPEG, with the
        calibration (when the recorder has a camera) at the same time."""
        ns = self._ns(t_s)
        img = np.asarray(rgb_or_gray)
        if img.dtype != np.uint8 or not (
            img.ndim == 2 or (img.ndim == 3 and img.shape[2] in (1, 3, 4))
        ):
            raise InvalidParameterError(
                "image must be uint8 RGB (H, W, 3), RGBA (H, W, 4) or gray (H, W), got "
                f"{img.dtype} {img.shape}"
            )
        if img.ndim == 3 and img.shape[2] == 3:
            img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
        elif img.ndim == 3 and img.shape[2] == 4:
            img = cv2.cvtColor(img, cv2.COLOR_RGBA2BGR)
        ok, jpeg = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if not ok:
            raise InvalidParameterError(f"OpenCV could not JPEG-encode an image {img.shape}")
        stamp = _timestamp(ns)
        self._ch_image.log(
            CompressedImage(
                timestamp=stamp, frame_id=IMAGE_FRAME, data=jpeg.tobytes(), format="jpeg"
            ),
            log_time=ns,
        )
        if self._calib_args is not None:
            # with every image (~100 bytes): a seek or a cut file still has it, same stamp
            self._ch_calibration.log(
                CameraCalibration(timestamp=stamp, **self._calib_args), log_time=ns
            )

    def tracks(
        self,
        t_s: float,
        uv: ArrayLike,
        inlier: ArrayLike,
        lost_uv: ArrayLike | None = None,
        virtual_uv: ArrayLike | None = None,
    ) -> None:
        """Track annotations for the image of time ``t_s``: ``uv`` ``(N, 2)`` px with the
        boolean ``inlier`` ``(N,)`` (green dots, red if rejected), ``lost_uv`` ``(M, 2)``
        (dropped this frame: red crosses), ``virtual_uv`` ``(K, 2)`` (the virtual view's
        points: blue dots); non-finite points are left out."""
        ns = self._ns(t_s)
        uv = _uv(uv, "uv")
        good = np.asarray(inlier, dtype=bool).reshape(-1)
        if good.shape != (len(uv),):
            raise InvalidParameterError(
                f"inlier must have one flag per track ({len(uv)}), got shape {good.shape}"
            )
        stamp = _timestamp(ns)
        r = self._marker_px
        uv = uv + self._shift
        finite = np.all(np.isfinite(uv), axis=1)
        sets = [
            (uv[good & finite], INLIER_RGBA, PointsAnnotationType.Points),
            (uv[~good & finite], REJECTED_RGBA, PointsAnnotationType.Points),
        ]
        if lost_uv is not None:
            lost = _uv(lost_uv, "lost_uv") + self._shift
            lost = lost[np.all(np.isfinite(lost), axis=1)]
            # a tilted cross per point: two segments of a LINE_LIST, corners built at once
            d = r + 1.0
            offsets = np.array([[-d, -d], [d, d], [-d, d], [d, -d]])
            cross = (lost[:, None, :] + offsets[None, :, :]).reshape(-1, 2)
            sets.append((cross, REJECTED_RGBA, PointsAnnotationType.LineList))
        if virtual_uv is not None:
            virt = _uv(virtual_uv, "virtual_uv") + self._shift
            virt = virt[np.all(np.isfinite(virt), axis=1)]
            sets.append((virt, VIRTUAL_RGBA, PointsAnnotationType.Points))
        annotations = []
        for pts, rgba, kind in sets:
            if len(pts) == 0:
                continue
            color = _color(rgba)
            points_mode = kind == PointsAnnotationType.Points
            annotations.append(
                PointsAnnotation(
                    timestamp=stamp,
                    type=kind,
                    points=_points(pts),
                    outline_color=color,
                    fill_color=color if points_mode else None,
                    thickness=2.0 * r if points_mode else 1.0,
                )
            )
        label = TextAnnotation(
            timestamp=stamp,
            position=Point2(x=6.0, y=18.0),
            text=f"{len(uv)} tracks, {int(np.count_nonzero(good))} inliers",
            font_size=14.0,
            text_color=_WHITE,
            background_color=_LABEL_BG,
        )
        self._ch_tracks.log(
            ImageAnnotations(timestamp=stamp, points=annotations, texts=[label]), log_time=ns
        )

    # ------------------------------------------------------------------------- poses
    def poses(
        self,
        t_s: float,
        estimated: ArrayLike | None = None,
        true: ArrayLike | None = None,
        target: ArrayLike | None = (0.0, 0.0, 0.0),
    ) -> None:
        """Planar poses ``(x, z, phi)`` (m, m, rad) in the world frame as one ``/tf`` message
        (``plane -> world``, ``world -> camera_estimated / camera_true / goal``) and as
        ``/pose/estimated``, ``/pose/true``. A pose that is None or not finite is left out."""
        ns = self._ns(t_s)
        stamp = _timestamp(ns)
        world = self.frame_id_world
        qx, qy, qz, qw = PLANE_TO_TARGET
        transforms = [
            FrameTransform(
                timestamp=stamp,
                parent_frame_id=PLANE_FRAME,
                child_frame_id=world,
                translation=Vector3(x=0.0, y=0.0, z=0.0),
                rotation=Quaternion(x=qx, y=qy, z=qz, w=qw),
            )
        ]
        for key, child, pose in (
            ("estimated", ESTIMATED_FRAME, _planar(estimated, "estimated")),
            ("true", TRUE_FRAME, _planar(true, "true")),
            (None, GOAL_FRAME, _planar(target, "target")),
        ):
            if pose is None:
                continue
            position, orientation = _pose_parts(pose)
            transforms.append(
                FrameTransform(
                    timestamp=stamp,
                    parent_frame_id=world,
                    child_frame_id=child,
                    translation=position,
                    rotation=orientation,
                )
            )
            if key is not None:
                p = Pose(position=position, orientation=orientation)
                self._ch_pose[key].log(
                    PoseInFrame(timestamp=stamp, frame_id=world, pose=p), log_time=ns
                )
        self._ch_tf.log(FrameTransforms(transforms=transforms), log_time=ns)

    # ------------------------------------------------------------------------- JSON records
    def state(self, t_s: float, cmd: Command) -> None:
        """``/epihome/state``: the controller's state estimate of ``cmd`` (angles in deg)."""
        ns = self._ns(t_s)
        self._json(
            self._ch_state,
            ns,
            {
                "rho_bar": _num(cmd.rho_bar),
                "rho_hat_m": _num(cmd.rho_hat),
                "alpha_deg": _deg(cmd.alpha),
                "phi_deg": _deg(cmd.phi),
                "psi_deg": _deg(cmd.psi),
                "sigma_pos_m": _num(cmd.sigma_pos_m),
                "sigma_phi_deg": _deg(cmd.sigma_phi),
                "scale_m": _num(cmd.scale_m),
                "sigma_scale_m": _num(cmd.sigma_scale_m),
                "n_correspondences": int(cmd.n_correspondences),
                "n_inliers": int(cmd.n_inliers),
                "mode": str(cmd.mode),
                "coasting": bool(cmd.coasting),
                "limited": bool(cmd.limited),
            },
        )

    def command(self, t_s: float, v: float, omega: float) -> None:
        """``/epihome/cmd``: the velocity command (m/s, rad/s)."""
        self._json(self._ch_cmd, self._ns(t_s), {"v_m_s": _num(v), "omega_rad_s": _num(omega)})

    def status(self, t_s: float, status: str, message: str = "") -> None:
        """``/epihome/status``: the controller's status and its message."""
        record = {"status": str(status), "message": str(message)}
        self._json(self._ch_status, self._ns(t_s), record)

    def timings(self, t_s: float, frame_info_or_dict: FrameInfo | Mapping[str, float]) -> None:
        """``/epihome/timing``: ``track_ms, control_ms, replenish_ms, total_ms`` of a
        :class:`~epihome.pipeline.image_homing.FrameInfo` or a mapping (missing keys: null)."""
        ns = self._ns(t_s)
        src = frame_info_or_dict
        if isinstance(src, Mapping):
            record = {k: _num(src.get(k)) for k in _TIMING_KEYS}
        else:
            record = {k: _num(getattr(src, k, None)) for k in _TIMING_KEYS}
        self._json(self._ch_timing, ns, record)

    # ------------------------------------------------------------------------- one step
    def step(
        self,
        t_s: float,
        cmd: Command,
        frame: FrameInfo | None = None,
        image: NDArray | None = None,
        true_pose: ArrayLike | None = None,
    ) -> None:
        """Everything of one control step at ``t_s``: image (if given), tracks and timings (if
        ``frame``), poses (estimated from ``cmd`` when finite; ``true_pose`` if given), state,
        command and status."""
        if image is not None:
            self.image(t_s, image)
        if frame is not None:
            self.tracks(t_s, frame.uv, frame.inlier, frame.lost_uv,
                        getattr(frame, "virtual_uv", None))  # fmt: skip
            self.timings(t_s, frame)
        self.poses(t_s, estimated=estimated_pose(cmd), true=true_pose)
        self.state(t_s, cmd)
        self.command(t_s, cmd.v, cmd.omega)
        self.status(t_s, cmd.status, cmd.message)


def estimated_pose(cmd: Command) -> NDArray | None:
    """The pose ``(x, z, phi)`` the controller believes in: ``polar_to_cartesian((rho_hat,
    phi - psi, phi))`` (alpha = phi - psi), or None if any of them is not finite."""
    polar = np.array([cmd.rho_hat, cmd.phi - cmd.psi, cmd.phi], dtype=float)
    if not np.all(np.isfinite(polar)):
        return None
    return polar_to_cartesian(polar)


def _uv(points: ArrayLike, name: str) -> NDArray:
    p = np.asarray(points, dtype=float)
    if p.size == 0:
        return np.empty((0, 2))
    if p.ndim != 2 or p.shape[1] != 2:
        raise InvalidParameterError(f"{name} must have shape (N, 2) px, got {p.shape}")
    return p


def _calibration_args(camera: PinholeCamera) -> dict[str, Any]:
    """CameraCalibration fields of ``camera``: K with the principal point at the image corner
    origin (ROS), D in ROS order, R = I, P = [K | 0] (raw, unrectified images)."""
    u0, v0 = camera.origin_px  # type: ignore[misc]
    K = np.array(camera.K, dtype=float)
    K[0, 2] -= u0
    K[1, 2] -= v0
    d = camera.distortion
    if d is None or d.model == "none":
        model, D = "plumb_bob", [0.0] * 5
    else:
        model, D = _FOXGLOVE_DISTORTION[d.model], [float(c) for c in d.coefficients]
    P = np.hstack([K, np.zeros((3, 1))])
    return {
        "frame_id": IMAGE_FRAME,
        "width": int(round(camera.width)),
        "height": int(round(camera.height)),
        "distortion_model": model,
        "D": D,
        "K": K.ravel().tolist(),
        "R": np.eye(3).ravel().tolist(),
        "P": P.ravel().tolist(),
    }


class GuardedRecorder:
    """A recorder on a robot's command path: calls (``guarded("step", t, cmd, ...)``) are
    serialized by one lock (several threads publish), and the first failure (a full disk, a
    bad value) drops the recorder and keeps the reason in :attr:`error` instead of raising
    into the code that commands the robot. ``GuardedRecorder(None)`` records nothing."""

    def __init__(self, recorder: Any = None) -> None:
        self.recorder = recorder
        self.error = ""
        self._lock = threading.Lock()

    def __call__(self, what: str, *args: Any, **kw: Any) -> None:
        rec = self.recorder
        if rec is None:
            return
        try:
            with self._lock:
                getattr(rec, what)(*args, **kw)
        except Exception as exc:  # noqa: BLE001 (a log must never stop the commands)
            self.recorder = None
            self.error = f"recording stopped: {type(exc).__name__}: {exc}"


__all__ = [
    "CMD_SCHEMA",
    "PLANE_TO_TARGET",
    "STATE_SCHEMA",
    "STATUS_SCHEMA",
    "TIMING_SCHEMA",
    "GuardedRecorder",
    "McapRecorder",
    "estimated_pose",
    "planar_quaternion",
    "time_ns",
]
