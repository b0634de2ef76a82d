"""Recorded camera images for replay: ROS 1 and ROS 2 bags, bare MCAP, video files, image folders.

:func:`open_source` detects the kind of a recording from its path and returns a
:class:`Source`: an iterable of :class:`Frame` ``(t_s, image, name)`` in time order, read lazily
(one message or video frame at a time, so a long recording is never in memory at once), with
the camera model (:class:`~epihome.perception.camera.PinholeCamera`) and the odometry
(:class:`Odometry`) of the recording when it has them.

Kinds:

* a ROS 2 bag directory (``metadata.yaml``, ``sqlite3`` or ``mcap`` storage), a ROS 1 ``.bag``
  file, a bare ``.mcap`` file of ROS 2 CDR messages (``ros2msg`` / ``ros2idl`` schemas) and a
  bare ``.db3`` file, all read by ``rosbags.highlevel.AnyReader``. Images are
  ``sensor_msgs/msg/Image`` (``mono8``, ``rgb8``, ``bgr8``, ``rgba8``, ``bgra8``, ``mono16``) or
  ``sensor_msgs/msg/CompressedImage`` (jpeg, png), converted by :mod:`epihome.ros.images`. A
  frame's time is its header stamp, or the bag's receive time when the stamp is zero; the
  stamps must increase (a frame that does not is refused when it is reached). The camera is the
  first valid ``sensor_msgs/msg/CameraInfo`` message; the odometry is read from
  ``nav_msgs/msg/Odometry`` when first asked for.
* a video file (``.mp4``, ``.avi``, ``.mkv``, ``.mov``) read by OpenCV, frames in RGB; frame
  ``i`` is at ``i / rate_hz`` (the container's frame rate unless ``rate_hz`` is given) or at
  ``times[i]``.
* a folder of images (``.png``, ``.jpg``, ``.jpeg``, ``.bmp``, ``.tif``, ``.tiff``) in name order;
  ``rate_hz`` or ``times`` (one stamp per image) is required.

Every refusal is an :class:`~epihome.errors.InvalidParameterError` naming the recording, what is
wrong with it and the fix.
"""

from __future__ import annotations

import math
import os
from abc import ABC, abstractmethod
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from epihome.checks import float_array
from epihome.closing import Closing
from epihome.errors import InvalidParameterError
from epihome.perception.camera import PinholeCamera
from epihome.ros.images import compressed_to_array, image_to_array

if TYPE_CHECKING:
    from rosbags.highlevel import AnyReader
    from rosbags.interfaces import Connection

FloatArray = NDArray[np.float64]

IMAGE_TYPE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE_TYPE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"
ODOMETRY_TYPE = "nav_msgs/msg/Odometry"
VIDEO_EXTENSIONS = (".mp4", ".avi", ".mkv", ".mov")
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")

_BAG_LABELS = {"ros1": "ROS 1 bag", "mcap": "MCAP file", "db3": "ROS 2 sqlite3 file"}
_KINDS_HELP = (
    "a ROS 2 bag folder (with metadata.yaml), a ROS 1 .bag, a .mcap, a video "
    f"({', '.join(VIDEO_EXTENSIONS)}) or a folder of images ({', '.join(IMAGE_EXTENSIONS)})"
)
#: CameraInfo messages looked at for a valid calibration before giving up (a driver without a
#: calibration publishes K = 0 forever; scanning them all would read the whole bag)
_CAMERA_INFO_SCAN = 100


@dataclass(frozen=True, eq=False)
class Frame:
    """One recorded image: ``t_s`` (s: the header stamp for bags, else from the start or
    ``times``), ``image`` ``(H, W)`` grey or ``(H, W, 3)`` RGB uint8 (owned, writable), ``name``
    (``topic[index]``, the file name, or ``video:index``)."""

    t_s: float
    image: NDArray[np.uint8]
    name: str


@dataclass(frozen=True, eq=False)
class Odometry:
    """``nav_msgs/Odometry`` samples sorted by time (duplicate stamps dropped, first kept):
    ``t_s`` (s, increasing), ``v_m_s`` (``twist.linear.x``), ``omega_rad_s``
    (``twist.angular.z``) and the pose ``x_m``, ``y_m``, ``yaw_rad`` (in ``header.frame_id``);
    ``topic`` is where they came from."""

    t_s: FloatArray
    v_m_s: FloatArray
    omega_rad_s: FloatArray
    x_m: FloatArray
    y_m: FloatArray
    yaw_rad: FloatArray
    topic: str = "odometry"

    def __len__(self) -> int:
        return int(self.t_s.size)


class Source(Closing, ABC):
    """Frames of a recording, in time order, read lazily by iteration.

    Attributes:
        path: the recording. kind: ``"ros2"``, ``"ros1"``, ``"mcap"``, ``"db3"``, ``"video"`` or
        ``"folder"``. topic, msgtype: the image topic and its type (bags; else ``None``).
        count: number of frames when cheap to know (``len(source)``), else ``None``.
        rate_hz: frame rate (exact for folders, the container's for videos, an estimate over
        the bag's span for bags). camera: the camera model from ``camera_info`` or ``None``.
        notes: why something was left out (e.g. an uncalibrated ``camera_info``).
    """

    def __init__(self, path: Path, kind: str, label: str) -> None:
        self.path = path
        self.kind = kind
        self.label = label
        self.topic: str | None = None
        self.msgtype: str | None = None
        self.count: int | None = None
        self.rate_hz: float | None = None
        self.rate_how = ""
        self.camera: PinholeCamera | None = None
        self.notes: list[str] = []
        self.closed = False

    @property
    def odometry(self) -> Odometry | None:
        """The recording's odometry, or ``None`` (videos and folders have none)."""
        return None

    @abstractmethod
    def __iter__(self) -> Iterator[Frame]: ...

    def __len__(self) -> int:
        if self.count is None:
            raise TypeError(f"{self.label} {self.path} does not know its frame count; iterate it")
        return self.count

    def describe(self) -> str:
        """One line: kind, path, topic, frame count, rate, camera, odometry, notes."""
        parts = [f"{self.label} {self.path}"]
        if self.topic is not None:
            parts.append(f"{self.topic} ({self.msgtype})")
        parts.append("frame count unknown" if self.count is None else f"{self.count} frames")
        if self.rate_hz is not None:
            parts.append(f"{self.rate_hz:.4g} Hz ({self.rate_how})")
        parts.extend(self._describe_extra())
        parts.extend(self.notes)
        return ", ".join(parts)

    def _describe_extra(self) -> list[str]:
        return []

    def close(self) -> None:
        """Release the file (idempotent); iterating a closed source is refused."""
        self.closed = True

    def _check_open(self) -> None:
        if self.closed:
            raise InvalidParameterError(f"{self.label} {self.path} is closed: open it again")


# ------------------------------------------------------------------------------------ bags
class _BagSource(Source):
    """A ROS 1 / ROS 2 bag or bare MCAP / db3 file through ``rosbags``' AnyReader."""

    def __init__(
        self,
        path: Path,
        kind: str,
        image_topic: str | None,
        camera_info_topic: str | None,
        odom_topic: str | None,
    ) -> None:
        meta = _ros2_metadata(path) if kind == "ros2" else {}
        storage = meta.get("storage_identifier") or "unknown storage"
        super().__init__(path, kind, _BAG_LABELS.get(kind, f"ROS 2 bag ({storage})"))
        self._reader: AnyReader | None = _open_reader(path, kind, self.label, meta)
        self._odom_topic: str | None = None
        self._odom_count = 0
        self._camera_topic: str | None = None
        self._odometry: Odometry | None = None
        self._odometry_read = False
        try:
            self._setup(image_topic, camera_info_topic, odom_topic)
        except BaseException:
            self.close()
            raise

    # -- setup
    def _setup(
        self, image_topic: str | None, camera_info_topic: str | None, odom_topic: str | None
    ) -> None:
        reader = self._open()
        topics = reader.topics
        types = {name: info.msgtype for name, info in topics.items()}
        image_types = (IMAGE_TYPE, COMPRESSED_IMAGE_TYPE)
        if image_topic is None:
            found = sorted(t for t, ty in types.items() if ty in image_types)
            if not found:
                raise InvalidParameterError(
                    f"{self.label} {self.path} has no image topic ({IMAGE_TYPE} or "
                    f"{COMPRESSED_IMAGE_TYPE}); its topics: {_topic_list(types)}"
                )
            if len(found) > 1:
                raise InvalidParameterError(
                    f"{self.label} {self.path} has {len(found)} image topics "
                    f"({_topic_list({t: types[t] for t in found})}): choose one with image_topic"
                )
            image_topic = found[0]
        else:
            self._require(types, image_topic, image_types, "image_topic")
        self.topic, self.msgtype = image_topic, types[image_topic]
        self._conns = self._connections(image_topic)
        for conn in self._conns:
            # ROS 1 connections have no such field: AnyReader decodes ROS 1 messages itself
            fmt = getattr(conn.ext, "serialization_format", "cdr")
            if fmt != "cdr":
                raise InvalidParameterError(
                    f"{image_topic} in {self.path} is serialized as {fmt!r}: only ROS 2 CDR "
                    "messages are read; convert the recording with ros2 bag"
                )
        self.count = int(topics[image_topic].msgcount)
        if self.count == 0:
            raise InvalidParameterError(
                f"image topic {image_topic} of {self.label} {self.path} has no messages: "
                f"record the camera, or pick another topic ({_topic_list(types)})"
            )
        # decode the first frame now: an unsupported encoding fails here, not mid-replay
        gen = self._messages(self._conns)
        try:
            head = next(gen, None)
        finally:
            gen.close()
        if head is None:
            raise InvalidParameterError(
                f"image topic {image_topic} of {self.label} {self.path} has no messages"
            )
        first = self._frame(*head, 0)
        span_s = (reader.end_time - head[1]) * 1e-9
        if self.count > 1 and span_s > 0:
            self.rate_hz, self.rate_how = (self.count - 1) / span_s, "mean over the bag"
        self._read_camera(types, camera_info_topic, first.image.shape)
        self._pick_odometry(types, odom_topic)

    def _require(
        self, types: dict[str, str | None], topic: str, allowed: tuple[str, ...], what: str
    ) -> None:
        if topic not in types:
            raise InvalidParameterError(
                f"{what} {topic!r} is not in {self.label} {self.path}; its topics: "
                f"{_topic_list(types)}"
            )
        if types[topic] not in allowed:
            raise InvalidParameterError(
                f"{what} {topic!r} of {self.path} carries {types[topic] or 'mixed types'}, not "
                f"{' or '.join(allowed)}; its topics: {_topic_list(types)}"
            )

    def _pick(
        self, types: dict[str, str | None], given: str | None, msgtype: str, what: str
    ) -> str | None:
        """The topic of ``msgtype`` to read: ``given`` (checked), else the only one, else the
        one next to the image topic (``/cam/image_raw`` -> ``/cam/camera_info``), else none
        (with a note: the caller may not need it, so an ambiguity is no reason to refuse)."""
        if given is not None:
            self._require(types, given, (msgtype,), what)
            return given
        found = sorted(t for t, ty in types.items() if ty == msgtype)
        if len(found) <= 1:
            return found[0] if found else None
        ns = str(self.topic)
        while ns not in ("", "/"):
            ns = ns.rsplit("/", 1)[0]
            near = [t for t in found if t.rsplit("/", 1)[0] == ns]
            if len(near) == 1:
                return near[0]
        self.notes.append(f"{len(found)} {msgtype} topics ({', '.join(found)}): choose with {what}")
        return None

    def _read_camera(
        self, types: dict[str, str | None], given: str | None, shape: tuple[int, ...]
    ) -> None:
        topic = self._pick(types, given, CAMERA_INFO_TYPE, "camera_info_topic")
        if topic is None:
            return
        problem = f"{topic} has no messages"
        gen = self._messages(self._connections(topic))
        try:
            for n, (conn, _, raw) in enumerate(gen):
                if n == _CAMERA_INFO_SCAN:
                    break
                msg = self._deserialize(raw, conn, topic, n)
                try:
                    camera = PinholeCamera.from_camera_info_msg(msg)
                except InvalidParameterError as err:
                    problem = f"no valid message in the first {n + 1} of {topic} ({err})"
                    continue
                if (int(camera.height), int(camera.width)) != tuple(shape[:2]):
                    problem = (
                        f"{topic} is for {int(camera.width)}x{int(camera.height)} images but "
                        f"{self.topic} is {shape[1]}x{shape[0]}"
                    )
                    break
                self.camera, self._camera_topic = camera, topic
                return
        finally:
            gen.close()
        if given is not None:
            raise InvalidParameterError(
                f"camera_info_topic: {problem}; pass the camera_info of {self.topic}, or a "
                "calibration file instead"
            )
        # a camera_info picked on our own that is unusable leaves the calibration to the caller
        self.notes.append(f"camera_info not used: {problem}")

    def _pick_odometry(self, types: dict[str, str | None], given: str | None) -> None:
        topic = self._pick(types, given, ODOMETRY_TYPE, "odom_topic")
        if topic is None:
            return
        n = int(self._open().topics[topic].msgcount)
        if n == 0:
            if given is not None:
                raise InvalidParameterError(
                    f"odom_topic {topic!r} of {self.path} has no messages: pick another "
                    f"({_topic_list(types)}) or none"
                )
            self.notes.append(f"odometry {topic} is empty")
            return
        self._odom_topic, self._odom_count = topic, n

    # -- reading
    def _open(self) -> AnyReader:
        if self._reader is None:
            raise InvalidParameterError(f"{self.label} {self.path} is closed: open it again")
        return self._reader

    def _connections(self, topic: str) -> list[Connection]:
        return [c for c in self._open().connections if c.topic == topic]

    def _messages(self, conns: list[Connection]) -> Iterator[tuple[Connection, int, Any]]:
        """The raw messages of ``conns`` in receive order, read errors made one clear line."""
        gen = self._open().messages(connections=conns)
        n = 0
        try:
            while True:
                try:
                    item = next(gen)
                except StopIteration:
                    return
                except Exception as err:
                    raise InvalidParameterError(
                        f"{self.label} {self.path} is unreadable after {n} messages of "
                        f"{conns[0].topic} ({type(err).__name__}: {err}): the file is corrupt "
                        "or truncated"
                    ) from err
                yield item
                n += 1
        finally:
            gen.close()

    def _deserialize(self, raw: Any, conn: Connection, topic: str, index: int) -> Any:
        try:
            return self._open().deserialize(raw, conn.msgtype)
        except Exception as err:
            raise InvalidParameterError(
                f"{topic}[{index}] in {self.path} cannot be decoded as {conn.msgtype} "
                f"({type(err).__name__}: {err}): the message is corrupt"
            ) from err

    def _frame(self, conn: Connection, t_ns: int, raw: Any, index: int) -> Frame:
        topic = str(self.topic)
        msg = self._deserialize(raw, conn, topic, index)
        try:
            image = _message_image(msg, self.msgtype == COMPRESSED_IMAGE_TYPE)
        except InvalidParameterError as err:
            raise InvalidParameterError(f"{topic}[{index}] in {self.path}: {err}") from None
        return Frame(_stamp_s(msg.header.stamp, t_ns), image, f"{topic}[{index}]")

    def __iter__(self) -> Iterator[Frame]:
        prev = -math.inf
        gen = self._messages(self._conns)
        try:
            for i, item in enumerate(gen):
                frame = self._frame(*item, i)
                if not frame.t_s > prev:
                    raise InvalidParameterError(
                        f"{frame.name} in {self.path} is stamped {frame.t_s:.9f} s, not after "
                        f"the frame before ({prev:.9f} s): the stamps must increase; cut the "
                        "recording there or fix the camera clock"
                    )
                yield frame
                prev = frame.t_s
        finally:
            gen.close()

    @property
    def odometry(self) -> Odometry | None:
        """Odometry of ``odom_topic`` (read in one pass when first asked for), or ``None``."""
        if self._odom_topic is not None and not self._odometry_read:
            self._odometry = self._read_odometry(self._odom_topic)
            self._odometry_read = True
        return self._odometry

    def _read_odometry(self, topic: str) -> Odometry:
        rows = []
        for n, (conn, t_ns, raw) in enumerate(self._messages(self._connections(topic))):
            m = self._deserialize(raw, conn, topic, n)
            p, q, tw = m.pose.pose.position, m.pose.pose.orientation, m.twist.twist
            yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
            rows.append((_stamp_s(m.header.stamp, t_ns), tw.linear.x, tw.angular.z, p.x, p.y, yaw))
        a = np.array(rows, dtype=float).reshape(-1, 6)
        a = a[np.argsort(a[:, 0], kind="stable")]
        # the velocity integrators downstream need strictly increasing times
        a = a[np.r_[True, np.diff(a[:, 0]) > 0]]
        return Odometry(*(np.ascontiguousarray(c) for c in a.T), topic=topic)

    def _describe_extra(self) -> list[str]:
        extra = []
        if self.camera is not None:
            extra.append(f"camera from {self._camera_topic}")
        if self._odom_topic is not None:
            extra.append(f"odometry from {self._odom_topic} ({self._odom_count} messages)")
        return extra

    def close(self) -> None:
        super().close()
        reader, self._reader = self._reader, None
        if reader is not None:
            reader.close()


def _ros2_metadata(path: Path) -> dict[str, Any]:
    """``rosbag2_bagfile_information`` of a bag's metadata.yaml ({} if unreadable: rosbags
    then reports it)."""
    import yaml

    try:
        info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    except Exception:
        return {}
    return info if isinstance(info, dict) else {}


def _open_reader(path: Path, kind: str, label: str, meta: dict[str, Any]) -> AnyReader:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    if kind == "mcap":
        _check_mcap(path)
    # the typestore only serves bags without embedded message definitions (older ROS 2 bags)
    if kind == "ros1":
        store = Stores.ROS1_NOETIC
    else:
        distro = str(meta.get("ros_distro") or "").upper()
        store = Stores.__members__.get(f"ROS2_{distro}", Stores.LATEST)
    reader = AnyReader([path], default_typestore=get_typestore(store))
    try:
        reader.open()
    except Exception as err:
        raise InvalidParameterError(
            f"{path} is not a readable {label} ({type(err).__name__}: {err}): the file is corrupt "
            "or truncated (a ROS 2 bag can be repaired with `ros2 bag reindex`)"
        ) from err
    return reader


def _check_mcap(path: Path) -> None:
    """Refuse an MCAP whose schemas rosbags cannot read (Foxglove protobuf/JSON, ROS 1)."""
    from mcap.reader import make_reader

    try:
        with path.open("rb") as f:
            summary = make_reader(f).get_summary()
    except Exception as err:
        raise InvalidParameterError(
            f"{path} is not a readable MCAP file ({type(err).__name__}: {err}): the file is "
            "corrupt or truncated (`mcap recover` can repair it)"
        ) from err
    if summary is None:
        return  # no summary section: rosbags scans the file and reports what it finds
    ros2 = {"ros2msg", "ros2idl", "omgidl", ""}
    bad = sorted(
        f"{c.topic} ({summary.schemas[c.schema_id].encoding})"
        for c in summary.channels.values()
        if c.schema_id in summary.schemas and summary.schemas[c.schema_id].encoding not in ros2
    )
    if bad:
        raise InvalidParameterError(
            f"{path} has channels that are not ROS 2 messages: {', '.join(bad)}; only ROS 2 MCAP "
            "(ros2msg or ros2idl schemas, cdr messages) is read"
        )


def _topic_list(types: dict[str, str | None]) -> str:
    if not types:
        return "none"
    return ", ".join(f"{t} ({ty or 'mixed types'})" for t, ty in sorted(types.items()))


def _stamp_s(stamp: Any, receive_ns: int) -> float:
    """A header stamp in seconds; a zero stamp (a driver that does not stamp) falls back to
    the bag's receive time."""
    sec, nsec = int(stamp.sec), int(stamp.nanosec)
    if sec == 0 and nsec == 0:
        return receive_ns / 1e9
    return sec + nsec / 1e9


def _message_image(msg: Any, compressed: bool) -> NDArray[np.uint8]:
    """The pixels of a deserialized Image / CompressedImage message."""
    # rosbags gives ``data`` as a read-only uint8 ndarray, which images.py would copy through
    # bytes(); a memoryview is read in place, and the one copy below makes the frame own its
    # (writable, contiguous) pixels
    data = msg.data
    if isinstance(data, np.ndarray):
        data = memoryview(np.ascontiguousarray(data, dtype=np.uint8))
    if compressed:
        img = compressed_to_array(SimpleNamespace(format=msg.format, data=data))
    else:
        fields = ("encoding", "height", "width", "step", "is_bigendian")
        img = image_to_array(SimpleNamespace(data=data, **{f: getattr(msg, f) for f in fields}))
    if not (img.flags.writeable and img.flags.c_contiguous):
        img = np.array(img, order="C")
    return img


# ---------------------------------------------------------------------------- video, folder
class _VideoSource(Source):
    """A video file through OpenCV's VideoCapture, frames converted to RGB."""

    def __init__(self, path: Path, rate_hz: float | None, times: Any) -> None:
        super().__init__(path, "video", "video")
        cap = cv2.VideoCapture(str(path))
        try:
            if not cap.isOpened():
                raise InvalidParameterError(
                    f"video {path} cannot be opened: the file is corrupt or its codec is not in "
                    "this OpenCV build (re-encode it to H.264 mp4 with ffmpeg)"
                )
            fps = float(cap.get(cv2.CAP_PROP_FPS))
            n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
            ok, first = cap.read()
        finally:
            cap.release()
        if not ok or first is None:
            raise InvalidParameterError(f"video {path} has no frames it can decode: no images")
        self.count = n if n > 0 else None
        self._times: FloatArray | None = None
        if times is not None:
            self._times = _parse_times(times, self.count, f"video {path}", "frames")
            self.count = len(self._times)
            self.rate_hz, self.rate_how = _times_rate(self._times), "from times"
        elif rate_hz is not None:
            self.rate_hz, self.rate_how = _check_rate(rate_hz), "rate_hz"
        elif math.isfinite(fps) and fps > 0:
            self.rate_hz, self.rate_how = fps, "container fps"
        else:
            raise InvalidParameterError(
                f"video {path} does not state its frame rate: pass rate_hz or times"
            )

    def __iter__(self) -> Iterator[Frame]:
        self._check_open()
        cap = cv2.VideoCapture(str(self.path))
        times, rate = self._times, float(self.rate_hz or 1.0)
        i = 0
        try:
            while True:
                ok, bgr = cap.read()
                if not ok:
                    break
                if times is not None and i >= len(times):
                    raise InvalidParameterError(
                        f"video {self.path} has more frames than the {len(times)} times given: "
                        "give one stamp per frame"
                    )
                t = float(times[i]) if times is not None else i / rate
                yield Frame(t, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), f"{self.path.name}:{i}")
                i += 1
        finally:
            cap.release()
        if times is not None and i != len(times):
            raise InvalidParameterError(
                f"video {self.path} has {i} frames but {len(times)} times were given: give one "
                "stamp per frame"
            )


class _FolderSource(Source):
    """Image files of a folder, in name order."""

    def __init__(self, path: Path, files: list[Path], rate_hz: float | None, times: Any) -> None:
        super().__init__(path, "folder", "image folder")
        self._files = files
        self.count = len(files)
        if times is not None:
            self._times = _parse_times(times, len(files), f"folder {path}", "images")
            self.rate_hz, self.rate_how = _times_rate(self._times), "from times"
        elif rate_hz is not None:
            self.rate_hz, self.rate_how = _check_rate(rate_hz), "rate_hz"
            self._times = np.arange(len(files)) / self.rate_hz
        else:
            raise InvalidParameterError(
                f"folder {path} of {len(files)} images has no times: pass rate_hz (frames per "
                "second) or times (an array or a file with one stamp per line)"
            )
        _read_image(files[0])  # an unreadable first file fails here, not mid-replay

    def __iter__(self) -> Iterator[Frame]:
        self._check_open()
        for f, t in zip(self._files, self._times, strict=True):
            yield Frame(float(t), _read_image(f), f.name)


def _read_image(path: Path) -> NDArray[np.uint8]:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InvalidParameterError(f"image {path} cannot be read: the file is corrupt")
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)  # the high byte, as images.py does for mono16
    elif img.dtype != np.uint8:
        raise InvalidParameterError(
            f"image {path} has {img.dtype} pixels: save it as 8 or 16 bits per channel"
        )
    if img.ndim == 3 and img.shape[2] == 1:
        return np.ascontiguousarray(img[..., 0])
    if img.ndim == 3:
        code = cv2.COLOR_BGR2RGB if img.shape[2] == 3 else cv2.COLOR_BGRA2RGB
        return cv2.cvtColor(img, code)
    return img


def _check_rate(rate_hz: float) -> float:
    try:
        r = float(rate_hz)
    except (TypeError, ValueError):
        r = math.nan
    if not (math.isfinite(r) and r > 0):
        raise InvalidParameterError(f"rate_hz must be a positive frame rate (Hz), got {rate_hz!r}")
    return r


def _parse_times(times: Any, n: int | None, what: str, items: str) -> FloatArray:
    """``times`` (an array, or a file of one stamp per line; blank and ``#`` lines skipped) as
    increasing seconds, one per frame when ``n`` is known."""
    if isinstance(times, str | os.PathLike):
        src = Path(times)
        if not src.is_file():
            raise InvalidParameterError(f"times file {src} does not exist")
        values = []
        for k, line in enumerate(src.read_text().splitlines(), 1):
            line = line.strip()
            if not line or line.startswith("#"):
                continue
            try:
                values.append(float(line))
            except ValueError:
                raise InvalidParameterError(
                    f"times file {src} line {k} is {line!r}: give one stamp (s) per line"
                ) from None
        t = np.array(values, dtype=float)
        name = f"times file {src}"
    else:
        # a copy: the caller may change its array after the source is made
        t = float_array(times, "times must be numbers (s) or a file path").copy()
        name = "times"
        if t.ndim != 1:
            raise InvalidParameterError(f"times must be 1-D (one stamp per frame), got {t.shape}")
    if n is not None and t.size != n:
        raise InvalidParameterError(
            f"{name} has {t.size} stamps but {what} has {n} {items}: give one stamp per "
            f"{items[:-1]} (in order)"
        )
    if t.size == 0 or not np.all(np.isfinite(t)):
        raise InvalidParameterError(f"{name} must be finite stamps (s), got {t.size} values")
    if np.any(np.diff(t) <= 0):
        k = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1
        raise InvalidParameterError(
            f"{name} must increase: stamp {k} ({float(t[k])!r} s) does not follow stamp "
            f"{k - 1} ({float(t[k - 1])!r} s)"
        )
    return t


def _times_rate(t: FloatArray) -> float | None:
    return (t.size - 1) / float(t[-1] - t[0]) if t.size > 1 else None


# --------------------------------------------------------------------------------- opening
def _detect_kind(path: Path) -> tuple[str, Path, list[Path]]:
    """``(kind, path, image files)`` of a recording, or a refusal naming what was expected."""
    if path.is_file() and path.name == "metadata.yaml":
        path = path.parent
    if path.is_dir():
        if (path / "metadata.yaml").is_file():
            return "ros2", path, []
        files = sorted(
            (p for p in path.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS),
            key=lambda p: p.name,
        )
        if files:
            return "folder", path, files
        if any(p.suffix in (".db3", ".mcap") for p in path.iterdir()):
            raise InvalidParameterError(
                f"{path} looks like a ROS 2 bag without metadata.yaml: run `ros2 bag reindex` "
                "on it, or pass its .mcap / .db3 file"
            )
        raise InvalidParameterError(
            f"folder {path} has no images ({', '.join(IMAGE_EXTENSIONS)}) and is not a ROS 2 "
            "bag (no metadata.yaml)"
        )
    suffix = path.suffix.lower()
    if suffix == ".bag":
        return "ros1", path, []
    if suffix in (".mcap", ".db3"):
        return suffix[1:], path, []
    if suffix in VIDEO_EXTENSIONS:
        return "video", path, []
    raise InvalidParameterError(
        f"{path}: unknown kind of recording {suffix or '(no extension)'!r}; pass {_KINDS_HELP}"
    )


def open_source(
    path: str | os.PathLike[str],
    *,
    image_topic: str | None = None,
    camera_info_topic: str | None = None,
    odom_topic: str | None = None,
    rate_hz: float | None = None,
    times: ArrayLike | str | os.PathLike[str] | None = None,
) -> Source:
    """Open a recording (kind detected from ``path``) as a :class:`Source` of frames.

    Bags: ``image_topic`` (default: the only image topic), ``camera_info_topic`` (default: the
    only ``CameraInfo`` topic, or the one beside the image topic), ``odom_topic`` (default: the
    only ``Odometry`` topic). Videos and folders: ``rate_hz`` (frames per second) or ``times``
    (an array or a file of one stamp per line, s; it overrides ``rate_hz``); a folder needs one
    of them, a video defaults to its container's frame rate.
    """
    p = Path(path)
    if not p.exists():
        raise InvalidParameterError(f"{p} does not exist: pass {_KINDS_HELP}")
    kind, p, files = _detect_kind(p)
    if kind in ("ros2", "ros1", "mcap", "db3"):
        if rate_hz is not None or times is not None:
            raise InvalidParameterError(
                f"rate_hz and times are for videos and image folders; the frames of {p} carry "
                "their own stamps: leave them out"
            )
        return _BagSource(p, kind, image_topic, camera_info_topic, odom_topic)
    named = {"image_topic": image_topic, "camera_info_topic": camera_info_topic}
    given = [k for k, v in {**named, "odom_topic": odom_topic}.items() if v is not None]
    if given:
        raise InvalidParameterError(
            f"{', '.join(given)} name bag topics, but {p} is a {kind}: leave them out"
        )
    if kind == "video":
        return _VideoSource(p, rate_hz, times)
    return _FolderSource(p, files, rate_hz, times)


__all__ = [
    "CAMERA_INFO_TYPE",
    "COMPRESSED_IMAGE_TYPE",
    "IMAGE_EXTENSIONS",
    "IMAGE_TYPE",
    "ODOMETRY_TYPE",
    "VIDEO_EXTENSIONS",
    "Frame",
    "Odometry",
    "Source",
    "open_source",
]
