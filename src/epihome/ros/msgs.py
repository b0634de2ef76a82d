"""ROS 2 message types as Cyclone DDS IDL structs, byte for byte what ROS 2 nodes send.

A ROS 2 type ``pkg/msg/Name`` is the DDS type ``pkg::msg::dds_::Name_``
(:func:`dds_type_name`) and the ROS topic ``/a/b`` the DDS topic ``rt/a/b``
(:func:`topic_name`). Payloads are XCDR1 (plain CDR, little endian here) after the 4-byte
encapsulation header ``00 01 00 00``: ``msg.serialize()`` gives exactly the bytes of a ROS 2
publisher (checked against ``rosbags``, Humble and Jazzy definitions, which agree for every
type here) and ``Cls.deserialize(data)`` reads them. Fields are in ROS 2 order with ROS 2
types and defaults (zeros, empty strings, ``Quaternion.w = 1.0``).

``sequence<uint8>`` fields (``Image.data``, ``CompressedImage.data``) take ``bytes``,
``bytearray``, ``memoryview``, a uint8 NumPy array of any shape, or a list of ints, and are
copied once into the sample. Received, they are a read-only ``memoryview`` of the sample (no
copy: ``np.frombuffer(msg.data, np.uint8)`` reads the pixels, ``bytes(msg.data)`` copies them;
it compares equal to ``bytes``). Fixed-size ``float64`` arrays and ``float64``
sequences also take NumPy arrays (flattened, so a 3x3 ``K`` goes straight into
``CameraInfo.k``); they read back as lists.
"""

import math
import re
import struct
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, TypeVar, dataclass_transform

import numpy as np
from cyclonedds.idl import IdlStruct
from cyclonedds.idl import annotations as annotate
from cyclonedds.idl._machinery import (
    PlainCdrV2ArrayOfPrimitiveMachine,
    PlainCdrV2SequenceOfPrimitiveMachine,
)
from cyclonedds.idl.types import (
    array,
    bounded_str,
    byte,
    float64,
    int8,
    int32,
    sequence,
    uint8,
    uint32,
)

from epihome.errors import InvalidParameterError

_T = TypeVar("_T", bound=type)

_ROS_TYPE = re.compile(r"^([a-z][a-z0-9_]*)/(msg|srv|action)/([A-Z][A-Za-z0-9_]*)$")
_DDS_TYPE = re.compile(r"^([a-z][a-z0-9_]*)::(msg|srv|action)::dds_::([A-Z][A-Za-z0-9_]*)_$")
_TOPIC = re.compile(r"^(/[A-Za-z_][A-Za-z0-9_]*)+$")
#: ``RMW_TOPIC_MAX_NAME_LENGTH``: 255 minus 8 reserved for the DDS prefixes.
TOPIC_MAX_LENGTH = 247
INT32_MIN, INT32_MAX = -(2**31), 2**31 - 1
NS_PER_S = 1_000_000_000


# --------------------------------------------------------------------------------------------
# names


def dds_type_name(ros_name: str) -> str:
    """``"geometry_msgs/msg/Twist"`` -> ``"geometry_msgs::msg::dds_::Twist_"``."""
    m = _ROS_TYPE.match(ros_name) if isinstance(ros_name, str) else None
    if m is None:
        raise InvalidParameterError(
            f"ROS type name {ros_name!r} is not of the form package/msg/Name "
            "(e.g. geometry_msgs/msg/Twist)"
        )
    pkg, kind, name = m.groups()
    return f"{pkg}::{kind}::dds_::{name}_"


def ros_type_name(cls: Any) -> str:
    """The ROS 2 name (``"geometry_msgs/msg/Twist"``) of a message class or instance."""
    typename = getattr(cls, "__idl_typename__", None)
    m = _DDS_TYPE.match(typename) if isinstance(typename, str) else None
    if m is None:
        raise InvalidParameterError(
            f"{cls!r} is not a ROS 2 message type (DDS type name {typename!r} is not of the "
            "form pkg::msg::dds_::Name_)"
        )
    pkg, kind, name = m.groups()
    return f"{pkg}/{kind}/{name}"


def topic_name(ros_topic: str) -> str:
    """The DDS topic of a fully qualified ROS 2 topic: ``"/cmd_vel"`` -> ``"rt/cmd_vel"``.

    The name must start with ``/``, hold only letters, digits, ``_`` and single ``/``
    separators, have no token starting with a digit, no trailing ``/``, and at most
    :data:`TOPIC_MAX_LENGTH` characters (rmw's rules for a fully qualified name).
    """
    if (
        not isinstance(ros_topic, str)
        or not _TOPIC.match(ros_topic)
        or len(ros_topic) > TOPIC_MAX_LENGTH
    ):
        raise InvalidParameterError(
            f"ROS topic {ros_topic!r} is not a fully qualified ROS 2 topic name: it must start "
            "with '/' and hold only letters, digits, '_' and single '/' separators, no token "
            f"starting with a digit, no trailing '/', at most {TOPIC_MAX_LENGTH} characters "
            "(e.g. /cmd_vel)"
        )
    return "rt" + ros_topic


# --------------------------------------------------------------------------------------------
# serialization machinery


def _octets(value: Any) -> bytes | memoryview:
    if isinstance(value, bytes):
        return value
    if isinstance(value, np.ndarray):
        if value.dtype != np.uint8:
            raise InvalidParameterError(
                f"a uint8 sequence takes a uint8 array, got dtype {value.dtype}: convert it "
                "(e.g. arr.view(np.uint8) for raw bytes)"
            )
        return memoryview(np.ascontiguousarray(value).reshape(-1))
    return bytes(value)  # bytearray, memoryview (raw bytes), list of ints in 0-255


def _floats(value: Any) -> Any:
    return value.ravel().tolist() if isinstance(value, np.ndarray) else value


class _OctetSequence(PlainCdrV2SequenceOfPrimitiveMachine):
    """``sequence<uint8>`` copied in one block (cyclonedds packs it one int at a time)."""

    def __init__(self, max_length: int | None = None) -> None:
        super().__init__(uint8, max_length=max_length)

    def serialize(self, buffer: Any, value: Any, *args: Any) -> None:
        data = _octets(value)
        if self.max_length is not None and len(data) > self.max_length:
            raise InvalidParameterError(f"{len(data)} bytes exceed the bound {self.max_length}")
        buffer.align(4)
        buffer.write("I", 4, len(data))
        buffer.write_bytes(data)

    def deserialize(self, buffer: Any, *args: Any) -> bytes:
        buffer.align(4)
        return buffer.read_bytes(buffer.read("I", 4))

    def default_initialize(self) -> bytes:
        return b""


class _NumericSequence(PlainCdrV2SequenceOfPrimitiveMachine):
    """A primitive sequence that also takes a NumPy array."""

    def serialize(self, buffer: Any, value: Any, *args: Any) -> None:
        super().serialize(buffer, _floats(value), *args)


class _NumericArray(PlainCdrV2ArrayOfPrimitiveMachine):
    """A fixed-size primitive array that also takes a NumPy array (flattened)."""

    def serialize(self, buffer: Any, value: Any, *args: Any) -> None:
        value = _floats(value)
        if len(value) != self.length:
            raise InvalidParameterError(f"array needs {self.length} values, got {len(value)}")
        super().serialize(buffer, value, *args)


def _tune(machine: Any) -> Any:
    if type(machine) is PlainCdrV2SequenceOfPrimitiveMachine:
        if machine.code == "B":
            return _OctetSequence(machine.max_length)
        tuned = _NumericSequence.__new__(_NumericSequence)
    elif type(machine) is PlainCdrV2ArrayOfPrimitiveMachine:
        tuned = _NumericArray.__new__(_NumericArray)
    else:
        return machine
    tuned.__dict__.update(machine.__dict__)
    return tuned


_U32, _I32 = struct.Struct("<I"), struct.Struct("<i")
_ENCAPSULATION_LE = b"\x00\x01\x00\x00"  # XCDR1, little endian


def _one_copy_cdr(*fields: tuple[str, str]) -> Callable[[_T], _T]:
    """Plain CDR of an image message in one pass: ``serialize`` copies the pixels once (the
    generic machinery copies them four times), ``deserialize`` reads a little- or big-endian
    XCDR1 sample without copying them. ``fields``: those after ``header`` as ``(name, kind)``, kind
    ``"I"`` uint32, ``"B"`` uint8, ``"s"`` string; the message ends with the
    ``sequence<uint8>`` ``data``. Other requests (a buffer, XCDR2, big endian out, no header)
    take the generic path; the byte tests check both against rosbags. (Methods set on the
    class, not a mixin base: cyclonedds reads a struct's first base as IDL inheritance.)"""

    def decorate(cls: _T) -> _T:
        generic_serialize, generic_deserialize = cls.serialize, cls.deserialize

        def serialize(
            self: Any, buffer: Any = None, endianness: Any = None,
            use_version_2: bool | None = None,
        ) -> bytes:  # fmt: skip
            if (
                buffer is not None
                or use_version_2
                or getattr(endianness, "name", "Little") != "Little"
            ):
                return generic_serialize(self, buffer, endianness, use_version_2)
            head = bytearray(_ENCAPSULATION_LE)
            try:
                head += _I32.pack(self.header.stamp.sec) + _U32.pack(self.header.stamp.nanosec)
                _put_string(head, self.header.frame_id)
                for name, kind in fields:
                    value = getattr(self, name)
                    if kind == "s":
                        _put_string(head, value)
                    elif kind == "B":
                        head += struct.pack("<B", value)
                    else:
                        head += bytes(-(len(head) - 4) % 4) + _U32.pack(value)
            except struct.error as exc:
                raise InvalidParameterError(f"{cls.__name__}: {exc}") from None
            try:
                data = _octets(self.data)
            except (InvalidParameterError, TypeError, ValueError) as exc:
                raise InvalidParameterError(f"{cls.__name__}.data: {exc}") from exc
            head += bytes(-(len(head) - 4) % 4) + _U32.pack(len(data))
            return b"".join((head, data))

        def deserialize(
            data: bytes, has_header: bool = True, use_version_2: bool | None = None
        ) -> Any:
            if (not has_header or use_version_2 is not None or len(data) < 4 or data[0] != 0
                    or data[1] not in (0, 1)):  # fmt: skip
                return generic_deserialize(data, has_header, use_version_2)
            reader = _CdrReader(data, "<" if data[1] == 1 else ">")
            stamp = Time(sec=reader.read("i"), nanosec=reader.read("I"))
            values: dict[str, Any] = {"header": Header(stamp=stamp, frame_id=reader.string())}
            for name, kind in fields:
                values[name] = reader.string() if kind == "s" else reader.read(kind)
            values["data"] = reader.octets()
            return cls(**values)

        cls.serialize = serialize
        cls.deserialize = staticmethod(deserialize)
        return cls

    return decorate


def _put_string(head: bytearray, text: str) -> None:
    raw = text.encode("utf-8") + b"\0"
    head += bytes(-(len(head) - 4) % 4) + _U32.pack(len(raw)) + raw


class _CdrReader:
    """Reads XCDR1 primitives from ``data`` (alignment counted after the 4-byte header)."""

    def __init__(self, data: bytes, endian: str) -> None:
        self.data, self.endian, self.pos = data, endian, 4

    def _take(self, size: int, align: int) -> int:
        start = self.pos + (-(self.pos - 4) % align)
        if start + size > len(self.data):
            raise InvalidParameterError(
                f"CDR sample of {len(self.data)} bytes ends before its field at byte {start}: "
                "the message is truncated"
            )
        self.pos = start + size
        return start

    def read(self, code: str) -> int:
        size = struct.calcsize(code)
        return struct.unpack_from(self.endian + code, self.data, self._take(size, size))[0]

    def string(self) -> str:
        n = self.read("I")
        start = self._take(n, 1)
        return bytes(self.data[start : start + max(n - 1, 0)]).decode("utf-8")

    def octets(self) -> memoryview:
        n = self.read("I")
        start = self._take(n, 1)
        return memoryview(self.data)[start : start + n].toreadonly()  # no copy of the pixels


@dataclass_transform()
def _message(cls: _T) -> _T:
    """A ROS 2 message: final extensibility (plain CDR), a dataclass, tuned machines.

    cyclonedds builds its (de)serializers from the annotations; the primitive sequences and
    arrays among them are swapped for the faster / NumPy-aware ones above, with the same wire
    format (the XTypes type object is still built from the annotations).
    """
    cls = dataclass(annotate.final(cls))
    idl = cls.__idl__
    idl.populate()
    for machine in (idl.v1_machine, idl.v2_machine):
        members = machine.members_machines
        for name in members:
            members[name] = _tune(members[name])
    return cls


def _zeros(n: int) -> Callable[[], list[float]]:
    return lambda: [0.0] * n


# --------------------------------------------------------------------------------------------
# builtin_interfaces, std_msgs


@_message
class Time(IdlStruct, typename=dds_type_name("builtin_interfaces/msg/Time")):
    """``builtin_interfaces/msg/Time``: ``sec`` (floor of the time) and ``nanosec`` in
    [0, 1e9)."""

    sec: int32 = 0
    nanosec: uint32 = 0


@_message
class Header(IdlStruct, typename=dds_type_name("std_msgs/msg/Header")):
    """``std_msgs/msg/Header``."""

    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@_message
class Empty(IdlStruct, typename=dds_type_name("std_msgs/msg/Empty")):
    """``std_msgs/msg/Empty`` (ROS 2 gives it one dummy member, as IDL needs one)."""

    structure_needs_at_least_one_member: uint8 = 0


@_message
class String(IdlStruct, typename=dds_type_name("std_msgs/msg/String")):
    """``std_msgs/msg/String``."""

    data: str = ""


# --------------------------------------------------------------------------------------------
# geometry_msgs, nav_msgs


@_message
class Vector3(IdlStruct, typename=dds_type_name("geometry_msgs/msg/Vector3")):
    """``geometry_msgs/msg/Vector3``."""

    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@_message
class Point(IdlStruct, typename=dds_type_name("geometry_msgs/msg/Point")):
    """``geometry_msgs/msg/Point``."""

    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@_message
class Quaternion(IdlStruct, typename=dds_type_name("geometry_msgs/msg/Quaternion")):
    """``geometry_msgs/msg/Quaternion`` (default the identity, ``w = 1``, as ROS 2)."""

    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0
    w: float64 = 1.0


@_message
class Pose(IdlStruct, typename=dds_type_name("geometry_msgs/msg/Pose")):
    """``geometry_msgs/msg/Pose``."""

    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@_message
class Twist(IdlStruct, typename=dds_type_name("geometry_msgs/msg/Twist")):
    """``geometry_msgs/msg/Twist``."""

    linear: Vector3 = field(default_factory=Vector3)
    angular: Vector3 = field(default_factory=Vector3)


@_message
class TwistStamped(IdlStruct, typename=dds_type_name("geometry_msgs/msg/TwistStamped")):
    """``geometry_msgs/msg/TwistStamped``."""

    header: Header = field(default_factory=Header)
    twist: Twist = field(default_factory=Twist)


@_message
class PoseStamped(IdlStruct, typename=dds_type_name("geometry_msgs/msg/PoseStamped")):
    """``geometry_msgs/msg/PoseStamped``."""

    header: Header = field(default_factory=Header)
    pose: Pose = field(default_factory=Pose)


@_message
class PoseWithCovariance(IdlStruct, typename=dds_type_name("geometry_msgs/msg/PoseWithCovariance")):
    """``geometry_msgs/msg/PoseWithCovariance`` (row-major 6x6 over x, y, z, rotX, rotY,
    rotZ)."""

    pose: Pose = field(default_factory=Pose)
    covariance: array[float64, 36] = field(default_factory=_zeros(36))


@_message
class TwistWithCovariance(
    IdlStruct, typename=dds_type_name("geometry_msgs/msg/TwistWithCovariance")
):
    """``geometry_msgs/msg/TwistWithCovariance``."""

    twist: Twist = field(default_factory=Twist)
    covariance: array[float64, 36] = field(default_factory=_zeros(36))


@_message
class Odometry(IdlStruct, typename=dds_type_name("nav_msgs/msg/Odometry")):
    """``nav_msgs/msg/Odometry``: pose in ``header.frame_id``, twist in ``child_frame_id``."""

    header: Header = field(default_factory=Header)
    child_frame_id: str = ""
    pose: PoseWithCovariance = field(default_factory=PoseWithCovariance)
    twist: TwistWithCovariance = field(default_factory=TwistWithCovariance)


# --------------------------------------------------------------------------------------------
# sensor_msgs


@_one_copy_cdr(("height", "I"), ("width", "I"), ("encoding", "s"), ("is_bigendian", "B"),
               ("step", "I"))  # fmt: skip
@_message
class Image(IdlStruct, typename=dds_type_name("sensor_msgs/msg/Image")):
    """``sensor_msgs/msg/Image`` (``data``: ``step * height`` bytes, see the module doc)."""

    header: Header = field(default_factory=Header)
    height: uint32 = 0
    width: uint32 = 0
    encoding: str = ""
    is_bigendian: uint8 = 0
    step: uint32 = 0
    data: sequence[uint8] = b""


@_one_copy_cdr(("format", "s"))
@_message
class CompressedImage(IdlStruct, typename=dds_type_name("sensor_msgs/msg/CompressedImage")):
    """``sensor_msgs/msg/CompressedImage`` (``format`` e.g. ``"jpeg"``)."""

    header: Header = field(default_factory=Header)
    format: str = ""
    data: sequence[uint8] = b""


@_message
class RegionOfInterest(IdlStruct, typename=dds_type_name("sensor_msgs/msg/RegionOfInterest")):
    """``sensor_msgs/msg/RegionOfInterest``."""

    x_offset: uint32 = 0
    y_offset: uint32 = 0
    height: uint32 = 0
    width: uint32 = 0
    do_rectify: bool = False


@_message
class CameraInfo(IdlStruct, typename=dds_type_name("sensor_msgs/msg/CameraInfo")):
    """``sensor_msgs/msg/CameraInfo`` (``k`` 3x3, ``r`` 3x3, ``p`` 3x4, all row-major)."""

    header: Header = field(default_factory=Header)
    height: uint32 = 0
    width: uint32 = 0
    distortion_model: str = ""
    d: sequence[float64] = field(default_factory=list)
    k: array[float64, 9] = field(default_factory=_zeros(9))
    r: array[float64, 9] = field(default_factory=_zeros(9))
    p: array[float64, 12] = field(default_factory=_zeros(12))
    binning_x: uint32 = 0
    binning_y: uint32 = 0
    roi: RegionOfInterest = field(default_factory=RegionOfInterest)


# --------------------------------------------------------------------------------------------
# diagnostic_msgs


@_message
class KeyValue(IdlStruct, typename=dds_type_name("diagnostic_msgs/msg/KeyValue")):
    """``diagnostic_msgs/msg/KeyValue``."""

    key: str = ""
    value: str = ""


@_message
class DiagnosticStatus(IdlStruct, typename=dds_type_name("diagnostic_msgs/msg/DiagnosticStatus")):
    """``diagnostic_msgs/msg/DiagnosticStatus`` (``level``: ``OK``, ``WARN``, ``ERROR``,
    ``STALE``; a ROS ``byte``, i.e. an IDL octet)."""

    OK = 0
    WARN = 1
    ERROR = 2
    STALE = 3

    level: byte = 0
    name: str = ""
    message: str = ""
    hardware_id: str = ""
    values: sequence[KeyValue] = field(default_factory=list)


@_message
class DiagnosticArray(IdlStruct, typename=dds_type_name("diagnostic_msgs/msg/DiagnosticArray")):
    """``diagnostic_msgs/msg/DiagnosticArray``."""

    header: Header = field(default_factory=Header)
    status: sequence[DiagnosticStatus] = field(default_factory=list)


# --------------------------------------------------------------------------------------------
# rmw_dds_common: the ROS 2 graph (``ros2 node list``)

#: The DDS topic on which each ROS 2 participant says which nodes it holds (no ``rt/``).
DISCOVERY_TOPIC = "ros_discovery_info"


@_message
class Gid(IdlStruct, typename=dds_type_name("rmw_dds_common/msg/Gid")):
    """``rmw_dds_common/msg/Gid``: a DDS entity's GUID, 16 bytes (Jazzy; ``char[16]``)."""

    data: array[uint8, 16] = field(default_factory=lambda: [0] * 16)


@_message
class NodeEntitiesInfo(IdlStruct, typename=dds_type_name("rmw_dds_common/msg/NodeEntitiesInfo")):
    """``rmw_dds_common/msg/NodeEntitiesInfo``: a node's name and its readers and writers."""

    node_namespace: bounded_str[256] = "/"
    node_name: bounded_str[256] = ""
    reader_gid_seq: sequence[Gid] = field(default_factory=list)
    writer_gid_seq: sequence[Gid] = field(default_factory=list)


@_message
class ParticipantEntitiesInfo(
    IdlStruct, typename=dds_type_name("rmw_dds_common/msg/ParticipantEntitiesInfo")
):
    """``rmw_dds_common/msg/ParticipantEntitiesInfo``: a participant's GUID and its nodes."""

    gid: Gid = field(default_factory=Gid)
    node_entities_info_seq: sequence[NodeEntitiesInfo] = field(default_factory=list)


# --------------------------------------------------------------------------------------------
# unique_identifier_msgs, action_msgs: a goal's state, as a ROS 2 action's status topic


@_message
class UUID(IdlStruct, typename=dds_type_name("unique_identifier_msgs/msg/UUID")):
    """``unique_identifier_msgs/msg/UUID``: 16 bytes (a goal's id)."""

    uuid: array[uint8, 16] = field(default_factory=lambda: [0] * 16)


@_message
class GoalInfo(IdlStruct, typename=dds_type_name("action_msgs/msg/GoalInfo")):
    """``action_msgs/msg/GoalInfo``: a goal's id and when it was accepted."""

    goal_id: UUID = field(default_factory=UUID)
    stamp: Time = field(default_factory=Time)


@_message
class GoalStatus(IdlStruct, typename=dds_type_name("action_msgs/msg/GoalStatus")):
    """``action_msgs/msg/GoalStatus`` (``status``: the ``STATUS_*`` constants, an int8)."""

    STATUS_UNKNOWN = 0
    STATUS_ACCEPTED = 1
    STATUS_EXECUTING = 2
    STATUS_CANCELING = 3
    STATUS_SUCCEEDED = 4
    STATUS_CANCELED = 5
    STATUS_ABORTED = 6

    goal_info: GoalInfo = field(default_factory=GoalInfo)
    status: int8 = 0


@_message
class GoalStatusArray(IdlStruct, typename=dds_type_name("action_msgs/msg/GoalStatusArray")):
    """``action_msgs/msg/GoalStatusArray``."""

    status_list: sequence[GoalStatus] = field(default_factory=list)


def gid(guid: Any) -> Gid:
    """The ``Gid`` of a DDS entity's GUID (a ``uuid.UUID``, as cyclonedds gives it)."""
    return Gid(data=list(guid.bytes))


#: Every message type here by its ROS 2 name (``"geometry_msgs/msg/Twist"``).
MESSAGE_TYPES: dict[str, type] = {
    ros_type_name(cls): cls
    for cls in (
        Time,
        Header,
        Empty,
        String,
        Vector3,
        Point,
        Quaternion,
        Pose,
        Twist,
        TwistStamped,
        PoseStamped,
        PoseWithCovariance,
        TwistWithCovariance,
        Odometry,
        Image,
        CompressedImage,
        RegionOfInterest,
        CameraInfo,
        KeyValue,
        DiagnosticStatus,
        DiagnosticArray,
        Gid,
        NodeEntitiesInfo,
        ParticipantEntitiesInfo,
        UUID,
        GoalInfo,
        GoalStatus,
        GoalStatusArray,
    )
}


def message_type(ros_name: str) -> type:
    """The class of the ROS 2 type ``ros_name``, or InvalidParameterError listing the known."""
    try:
        return MESSAGE_TYPES[ros_name]
    except (KeyError, TypeError):
        raise InvalidParameterError(
            f"ROS type {ros_name!r} is not available: use one of {', '.join(MESSAGE_TYPES)}"
        ) from None


# --------------------------------------------------------------------------------------------
# time


def stamp_to_s(stamp: Time) -> float:
    """A ``Time`` as float seconds: ``sec + nanosec / 1e9`` (about 0.2 us resolution at the
    int32 limits of ``sec``, use :func:`stamp_to_ns` to stay exact)."""
    return stamp.sec + stamp.nanosec / NS_PER_S


def stamp_to_ns(stamp: Time) -> int:
    """A ``Time`` as integer nanoseconds."""
    return stamp.sec * NS_PER_S + stamp.nanosec


def _checked(sec: int, nanosec: int, value: Any) -> Time:
    if not INT32_MIN <= sec <= INT32_MAX:
        raise InvalidParameterError(
            f"time {value!r} is outside the builtin_interfaces/Time range (int32 seconds)"
        )
    return Time(sec=sec, nanosec=nanosec)


def time_from_s(seconds: float) -> Time:
    """Float seconds as a ``Time``, the ROS 2 way: ``sec = floor(t)`` and ``nanosec`` the
    rest in [0, 1e9) rounded to the nearest ns, so ``-1.25`` is ``sec=-2, nanosec=750000000``.
    """
    try:
        t = float(seconds)
    except (TypeError, ValueError):
        raise InvalidParameterError(f"time must be a number of seconds, got {seconds!r}") from None
    if not math.isfinite(t):
        raise InvalidParameterError(f"time must be finite, got {seconds!r}")
    sec = math.floor(t)
    nanosec = round((t - sec) * NS_PER_S)  # t - floor(t) is exact
    if nanosec >= NS_PER_S:
        sec, nanosec = sec + 1, nanosec - NS_PER_S
    return _checked(sec, nanosec, seconds)


def time_from_ns(ns: int) -> Time:
    """Integer nanoseconds as a ``Time`` (floor division, as ROS 2)."""
    sec, nanosec = divmod(int(ns), NS_PER_S)
    return _checked(sec, nanosec, ns)


def time_now() -> Time:
    """The wall clock (``time.time_ns``) as a ``Time``, as a ROS 2 node's system clock."""
    return time_from_ns(time.time_ns())


# --------------------------------------------------------------------------------------------
# orientation


def quaternion_from_axis_angle(axis: Sequence[float], angle: float) -> Quaternion:
    """The rotation by ``angle`` (rad, right hand) about ``axis`` (any nonzero length)."""
    ax = np.asarray(axis, dtype=float).reshape(-1)
    norm = float(np.linalg.norm(ax)) if ax.size == 3 else 0.0
    if not (math.isfinite(norm) and norm > 0.0) or not math.isfinite(angle):
        raise InvalidParameterError(
            f"rotation needs a finite nonzero 3-vector axis and a finite angle, got axis "
            f"{axis!r}, angle {angle!r}"
        )
    s = math.sin(0.5 * angle) / norm
    return Quaternion(
        x=float(ax[0]) * s, y=float(ax[1]) * s, z=float(ax[2]) * s, w=math.cos(0.5 * angle)
    )


def planar_pose(x: float, z: float, phi: float) -> Pose:
    """The pose of a camera at ``(x, 0, z)`` m with heading ``phi`` (rad, epihome's
    convention) in an optical frame (x right, y down, z forward): its orientation
    ``R_wc(phi)`` is the rotation by ``-phi`` about y."""
    return Pose(
        position=Point(x=float(x), y=0.0, z=float(z)),
        orientation=quaternion_from_axis_angle((0.0, 1.0, 0.0), -float(phi)),
    )


#: ``base_link`` (REP 103: x forward, y left, z up) in a camera's optical frame (x right, y
#: down, z forward): base x = optical z, base y = optical -x, base z = optical -y.
BASE_IN_OPTICAL = Quaternion(x=0.5, y=-0.5, z=0.5, w=0.5)


def quaternion_multiply(a: Quaternion, b: Quaternion) -> Quaternion:
    """The Hamilton product ``a b`` (rotate by ``b``, then by ``a``)."""
    return Quaternion(
        x=a.w * b.x + a.x * b.w + a.y * b.z - a.z * b.y,
        y=a.w * b.y - a.x * b.z + a.y * b.w + a.z * b.x,
        z=a.w * b.z + a.x * b.y - a.y * b.x + a.z * b.w,
        w=a.w * b.w - a.x * b.x - a.y * b.y - a.z * b.z,
    )


def planar_base_pose(x: float, z: float, phi: float) -> Pose:
    """The pose of the robot's ``base_link`` (REP 103 axes) in the optical target frame, for a
    camera on the rotation axis at ``(x, 0, z)`` m with heading ``phi`` (see
    :func:`planar_pose`): the camera's orientation composed with :data:`BASE_IN_OPTICAL`."""
    cam = planar_pose(x, z, phi)
    return Pose(
        position=cam.position, orientation=quaternion_multiply(cam.orientation, BASE_IN_OPTICAL)
    )


def quaternion_from_yaw(yaw: float, axis: Sequence[float] = (0.0, 0.0, 1.0)) -> Quaternion:
    """The heading ``yaw`` (rad) about ``axis``, by default ``+z`` (ROS REP 103: z up)."""
    return quaternion_from_axis_angle(axis, yaw)


def yaw_from_quaternion(q: Quaternion) -> float:
    """The heading about ``+z`` (rad, in [-pi, pi]) of an orientation (its z-y-x yaw)."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


__all__ = [
    "INT32_MAX",
    "INT32_MIN",
    "MESSAGE_TYPES",
    "NS_PER_S",
    "TOPIC_MAX_LENGTH",
    "CameraInfo",
    "CompressedImage",
    "DiagnosticArray",
    "DiagnosticStatus",
    "Empty",
    "Header",
    "Image",
    "KeyValue",
    "Odometry",
    "Point",
    "Pose",
    "PoseStamped",
    "PoseWithCovariance",
    "Quaternion",
    "RegionOfInterest",
    "String",
    "Time",
    "Twist",
    "TwistStamped",
    "TwistWithCovariance",
    "Vector3",
    "dds_type_name",
    "message_type",
    "BASE_IN_OPTICAL",
    "planar_base_pose",
    "quaternion_from_axis_angle",
    "quaternion_multiply",
    "quaternion_from_yaw",
    "ros_type_name",
    "stamp_to_ns",
    "stamp_to_s",
    "time_from_ns",
    "time_from_s",
    "time_now",
    "topic_name",
    "yaw_from_quaternion",
]
