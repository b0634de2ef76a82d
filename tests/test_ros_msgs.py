"""epihome.ros.msgs against rosbags' ROS 2 definitions: same bytes, both directions."""

import math
import re
import struct
import time
from dataclasses import fields

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rosbags.interfaces import Nodetype
from rosbags.typesys import Stores, get_typestore

from epihome.errors import InvalidParameterError
from epihome.ros import msgs
from epihome.ros.msgs import (
    INT32_MAX,
    INT32_MIN,
    MESSAGE_TYPES,
    CameraInfo,
    DiagnosticStatus,
    Header,
    Image,
    Pose,
    PoseWithCovariance,
    Quaternion,
    Time,
    Twist,
    Vector3,
    dds_type_name,
    message_type,
    quaternion_from_axis_angle,
    quaternion_from_yaw,
    ros_type_name,
    stamp_to_ns,
    stamp_to_s,
    time_from_ns,
    time_from_s,
    time_now,
    topic_name,
    yaw_from_quaternion,
)

JAZZY = get_typestore(Stores.ROS2_JAZZY)
HUMBLE = get_typestore(Stores.ROS2_HUMBLE)

EXPECTED = [
    "builtin_interfaces/msg/Time",
    "std_msgs/msg/Header",
    "std_msgs/msg/Empty",
    "std_msgs/msg/String",
    "geometry_msgs/msg/Vector3",
    "geometry_msgs/msg/Point",
    "geometry_msgs/msg/Quaternion",
    "geometry_msgs/msg/Pose",
    "geometry_msgs/msg/Twist",
    "geometry_msgs/msg/TwistStamped",
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/PoseWithCovariance",
    "geometry_msgs/msg/TwistWithCovariance",
    "nav_msgs/msg/Odometry",
    "sensor_msgs/msg/Image",
    "sensor_msgs/msg/CompressedImage",
    "sensor_msgs/msg/RegionOfInterest",
    "sensor_msgs/msg/CameraInfo",
    "diagnostic_msgs/msg/KeyValue",
    "diagnostic_msgs/msg/DiagnosticStatus",
    "diagnostic_msgs/msg/DiagnosticArray",
    "rmw_dds_common/msg/Gid",
    "rmw_dds_common/msg/NodeEntitiesInfo",
    "rmw_dds_common/msg/ParticipantEntitiesInfo",
    "unique_identifier_msgs/msg/UUID",
    "action_msgs/msg/GoalInfo",
    "action_msgs/msg/GoalStatus",
    "action_msgs/msg/GoalStatusArray",
]

# ---------------------------------------------------------------------------------------------
# strategies, built from rosbags' field definitions (the reference), not from ours

_CHARS = st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00")
TEXT = st.one_of(
    st.text(_CHARS, max_size=12),
    st.builds(lambda s, n: s * n, st.text(_CHARS, min_size=1, max_size=6), st.integers(30, 200)),
)
FLOAT = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e308, -1.7976931348623157e308, 5e-324, -5e-324, math.nan]),
)


def _ints(lo: int, hi: int) -> st.SearchStrategy[int]:
    return st.one_of(st.integers(lo, hi), st.sampled_from([lo, hi, lo + 1, hi - 1, 0]))


BASE = {
    "int32": _ints(INT32_MIN, INT32_MAX),
    "int8": _ints(-128, 127),
    "uint32": _ints(0, 2**32 - 1),
    "uint8": _ints(0, 255),
    "byte": _ints(0, 255),
    "bool": st.booleans(),
    "float64": FLOAT,
    "string": TEXT,
}


def _random_bytes(n: int, seed: int) -> bytes:
    return np.random.default_rng(seed).integers(0, 256, n, dtype=np.uint8).tobytes()


def _random_floats(n: int, seed: int) -> list[float]:
    """Any bit pattern: NaNs with payloads, infinities, subnormals, -0.0."""
    bits = np.random.default_rng(seed).integers(0, 2**64, n, dtype=np.uint64, endpoint=False)
    return bits.view(np.float64).tolist()


SEEDS = st.integers(0, 2**32 - 1)
OCTETS = st.one_of(
    st.binary(max_size=40),
    st.builds(_random_bytes, st.integers(1000, 300_000), SEEDS),
).flatmap(
    lambda b: st.sampled_from(
        [b, bytearray(b), memoryview(b), np.frombuffer(b, np.uint8), list(b[:64])]
    )
)
FLOAT_SEQ = st.one_of(
    st.lists(FLOAT, max_size=8),
    st.builds(_random_floats, st.integers(100, 2000), SEEDS),
)


def _field(node: tuple) -> st.SearchStrategy:
    kind, detail = node
    if kind == Nodetype.BASE:
        if detail[0] == "string" and detail[1]:  # string<=N: N bytes at most
            return TEXT.filter(lambda t, n=detail[1]: len(t.encode()) <= n)
        return BASE[detail[0]]
    if kind == Nodetype.NAME:
        return message(detail)
    sub, length = detail
    if kind == Nodetype.ARRAY and sub[0] == Nodetype.BASE and sub[1][0] in ("char", "uint8"):
        return st.lists(_ints(0, 255), min_size=length, max_size=length)
    if kind == Nodetype.ARRAY:
        assert sub == (Nodetype.BASE, ("float64", 0))
        values = st.lists(FLOAT, min_size=length, max_size=length)
        return st.one_of(values, values.map(np.array))
    assert kind == Nodetype.SEQUENCE and length == 0
    if sub == (Nodetype.BASE, ("uint8", 0)):
        return OCTETS
    if sub == (Nodetype.BASE, ("float64", 0)):
        return st.one_of(FLOAT_SEQ, FLOAT_SEQ.map(np.array))
    assert sub[0] == Nodetype.NAME
    return st.lists(message(sub[1]), max_size=3)


def message(name: str) -> st.SearchStrategy:
    """One of our messages of type ``name`` with random contents."""
    return st.deferred(
        lambda: st.builds(
            MESSAGE_TYPES[name], **{f: _field(node) for f, node in JAZZY.fielddefs[name][1]}
        )
    )


def _raw(v: object) -> bytes:
    return v.tobytes() if isinstance(v, np.ndarray) else bytes(v)


def to_rosbags(name: str, obj: object, store: object = JAZZY) -> object:
    """Our message as the rosbags message of the same ROS 2 type (of ``store``)."""
    kw = {}
    for f, (kind, detail) in JAZZY.fielddefs[name][1]:
        v = getattr(obj, f)
        if kind == Nodetype.BASE:
            # rosbags reads a ROS ``byte`` as int8; ROS 2 (and we) as an unsigned octet
            kw[f] = v - 256 if detail[0] == "byte" and v > 127 else v
        elif kind == Nodetype.NAME:
            kw[f] = to_rosbags(detail, v, store)
        elif detail[0][0] == Nodetype.NAME:
            kw[f] = [to_rosbags(detail[0][1], x, store) for x in v]
        elif detail[0][1][0] in ("uint8", "char"):
            kw[f] = np.frombuffer(_raw(v), np.uint8)
        else:
            kw[f] = np.asarray(v, dtype=np.float64).ravel()
    return store.types[name](**kw)


def plain(name: str, obj: object) -> object:
    """A message (ours or rosbags') as a tree of bit-exact values: floats by their 8 bytes, so
    NaN (with its payload) equals NaN and -0.0 differs from 0.0."""
    out = {}
    for f, (kind, detail) in JAZZY.fielddefs[name][1]:
        v = getattr(obj, f)
        if kind == Nodetype.BASE:
            if detail[0] == "float64":
                out[f] = struct.pack("<d", v)
            else:
                out[f] = bool(v) if detail[0] == "bool" else v & 0xFF if detail[0] == "byte" else v
        elif kind == Nodetype.NAME:
            out[f] = plain(detail, v)
        elif detail[0][0] == Nodetype.NAME:
            out[f] = [plain(detail[0][1], x) for x in v]
        elif detail[0][1][0] in ("uint8", "char"):
            out[f] = _raw(v)
        else:
            out[f] = np.asarray(v, dtype=np.float64).ravel().tobytes()
    return out


# ---------------------------------------------------------------------------------------------
# types and names


def test_registry_holds_every_type() -> None:
    assert sorted(MESSAGE_TYPES) == sorted(EXPECTED)


@pytest.mark.parametrize("name", EXPECTED)
def test_fields_and_names_match_ros2(name: str) -> None:
    cls = MESSAGE_TYPES[name]
    pkg, _, short = name.split("/")
    assert cls.__name__ == short
    assert cls.__idl_typename__ == f"{pkg}::msg::dds_::{short}_"
    assert dds_type_name(name) == cls.__idl_typename__
    assert ros_type_name(cls) == name
    assert ros_type_name(cls()) == name
    assert message_type(name) is cls
    assert cls.__idl_annotations__["extensibility"] == "final"
    # exact ROS 2 field order, and Humble agrees with Jazzy on every field
    assert [f.name for f in fields(cls)] == [f for f, _ in JAZZY.fielddefs[name][1]]
    if name == "rmw_dds_common/msg/Gid":  # Jazzy's 16 bytes; Humble's 24 (README says so)
        assert HUMBLE.fielddefs[name][1][0][1][1][1] == 24
    else:
        assert JAZZY.fielddefs[name] == HUMBLE.fielddefs[name]
    cls.__idl__.get_type_info()  # the XTypes type object (needed for a Topic) can be built


def test_type_name_errors() -> None:
    for bad in ["geometry_msgs/Twist", "Twist", "geometry_msgs/msg/twist", "", "a/msg/B/C"]:
        with pytest.raises(InvalidParameterError, match=re.escape(repr(bad))):
            dds_type_name(bad)
    with pytest.raises(InvalidParameterError, match="not a ROS 2 message type"):
        ros_type_name(int)
    with pytest.raises(InvalidParameterError, match="geometry_msgs/msg/Wrench"):
        message_type("geometry_msgs/msg/Wrench")
    assert dds_type_name("example_interfaces/srv/AddTwoInts_Request") == (
        "example_interfaces::srv::dds_::AddTwoInts_Request_"
    )


@pytest.mark.parametrize(
    ("ros", "dds"),
    [
        ("/cmd_vel", "rt/cmd_vel"),
        ("/camera/image_raw", "rt/camera/image_raw"),
        ("/_private/x2", "rt/_private/x2"),
        ("/robot_1/odom", "rt/robot_1/odom"),
    ],
)
def test_topic_name(ros: str, dds: str) -> None:
    assert topic_name(ros) == dds


@pytest.mark.parametrize(
    "bad",
    ["cmd_vel", "", "/", "/cmd_vel/", "//cmd_vel", "/a//b", "/cmd-vel", "/1cmd", "/a/2b",
     "/a b", "/é", "~/x", "/a{b}", "rt/cmd_vel", "/" + "a" * 247, None, 3],
)  # fmt: skip
def test_topic_name_refuses(bad: object) -> None:
    with pytest.raises(InvalidParameterError, match=re.escape(repr(bad))):
        topic_name(bad)  # type: ignore[arg-type]


_TOKEN = st.from_regex(r"\A[A-Za-z_][A-Za-z0-9_]{0,10}\Z")


@given(st.lists(_TOKEN, min_size=1, max_size=6))
def test_topic_name_maps_any_valid_name(tokens: list[str]) -> None:
    name = "/" + "/".join(tokens)
    assert topic_name(name) == "rt" + name


# ---------------------------------------------------------------------------------------------
# the wire


def test_twist_bytes() -> None:
    msg = Twist(linear=Vector3(x=0.5, y=-0.0), angular=Vector3(z=-1.25))
    data = msg.serialize()
    assert len(data) == 52
    assert data[:4] == b"\x00\x01\x00\x00"
    assert data[4:] == struct.pack("<6d", 0.5, -0.0, 0.0, 0.0, 0.0, -1.25)
    ref = JAZZY.serialize_cdr(to_rosbags("geometry_msgs/msg/Twist", msg), "geometry_msgs/msg/Twist")
    assert bytes(ref) == data


def test_ros2_defaults() -> None:
    assert Quaternion() == Quaternion(0.0, 0.0, 0.0, 1.0)
    assert Pose().orientation.w == 1.0
    assert PoseWithCovariance().covariance == [0.0] * 36
    assert CameraInfo().k == [0.0] * 9 and CameraInfo().p == [0.0] * 12 and CameraInfo().d == []
    assert Image().data == b"" and Image().encoding == ""
    assert DiagnosticStatus().level == DiagnosticStatus.OK == 0 and DiagnosticStatus.STALE == 3
    assert Header().stamp is not Header().stamp  # no shared mutable default
    for name, cls in MESSAGE_TYPES.items():
        data = cls().serialize()
        assert data[:4] == b"\x00\x01\x00\x00"
        assert data == bytes(JAZZY.serialize_cdr(to_rosbags(name, cls()), name))
    # every string empty (length 1, its NUL), every number zero: Empty is one zero octet
    assert msgs.Empty().serialize() == b"\x00\x01\x00\x00\x00"


@pytest.mark.parametrize("name", EXPECTED)
@settings(max_examples=25, deadline=None)
@given(data=st.data())
def test_same_bytes_as_rosbags(name: str, data: st.DataObject) -> None:
    cls = MESSAGE_TYPES[name]
    msg = data.draw(message(name))
    expected = plain(name, msg)

    ours = msg.serialize()
    theirs = bytes(JAZZY.serialize_cdr(to_rosbags(name, msg), name))
    assert ours == theirs
    if not name.startswith("rmw_dds_common/"):  # Humble's gid is 24 bytes: Jazzy's wire only
        assert bytes(HUMBLE.serialize_cdr(to_rosbags(name, msg, HUMBLE), name)) == ours

    back = cls.deserialize(theirs)
    assert type(back) is cls
    assert plain(name, back) == expected
    assert back.serialize() == ours

    assert plain(name, JAZZY.deserialize_cdr(ours, name)) == expected


# ---------------------------------------------------------------------------------------------
# images and arrays


def test_image_fast_path_640x480_rgb() -> None:
    img = np.random.default_rng(7).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    msg = Image(
        header=Header(stamp=Time(sec=12, nanosec=345), frame_id="camera"),
        height=480, width=640, encoding="rgb8", step=640 * 3, data=img,
    )  # fmt: skip
    wire = msg.serialize()
    assert len(wire) == 4 + 48 + 921_600  # encapsulation, header to data length, pixels
    ref = JAZZY.serialize_cdr(to_rosbags("sensor_msgs/msg/Image", msg), "sensor_msgs/msg/Image")
    assert bytes(ref) == wire
    back = Image.deserialize(wire)
    assert isinstance(back.data, memoryview) and back.data == img.tobytes()
    assert back.data.readonly and back.data.obj is wire  # a view of the sample, not a copy
    view = np.frombuffer(back.data, np.uint8).reshape(480, 640, 3)
    assert np.array_equal(view, img)
    # the same bytes from bytes, bytearray, memoryview and a non-contiguous array
    raw = img.tobytes()
    for data in (raw, bytearray(raw), memoryview(raw)):
        assert Image(header=msg.header, height=480, width=640, encoding="rgb8", step=1920,
                     data=data).serialize() == wire  # fmt: skip
    flipped = img[:, ::-1]
    assert Image.deserialize(Image(data=flipped).serialize()).data == flipped.tobytes()


@pytest.mark.parametrize("name", ["sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"])
@settings(max_examples=25, deadline=None)
@given(data=st.data())
def test_one_copy_codec_agrees_with_the_generic_one(name: str, data: st.DataObject) -> None:
    # the image types bypass cyclonedds' machinery: same bytes both ways, both endiannesses
    cls = MESSAGE_TYPES[name]
    msg = data.draw(message(name))
    wire = msg.serialize()
    assert wire == cls.__idl__.serialize(msg)
    assert cls.deserialize(wire) == cls.__idl__.deserialize(wire)
    big = bytes(JAZZY.serialize_cdr(to_rosbags(name, msg), name, little_endian=False))
    assert big[:2] == b"\x00\x00"
    assert plain(name, cls.deserialize(big)) == plain(name, msg)
    for cut in (len(wire) - 1, 10, 5):
        with pytest.raises(InvalidParameterError, match="truncated"):
            cls.deserialize(wire[:cut])


def test_octets_refuse_wrong_values() -> None:
    with pytest.raises(Exception, match="data") as err:
        Image(data=np.zeros(4, np.uint16)).serialize()
    assert isinstance(err.value.__cause__, InvalidParameterError)
    assert "uint16" in str(err.value.__cause__)
    with pytest.raises(Exception, match="data") as err:
        Image(data=[0, 256]).serialize()
    assert isinstance(err.value.__cause__, ValueError)


def test_camera_info_from_numpy() -> None:
    k = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])
    info = CameraInfo(k=k, d=np.zeros((1, 5)), r=np.eye(3), p=np.hstack([k, np.zeros((3, 1))]))
    back = CameraInfo.deserialize(info.serialize())
    assert back.k == k.ravel().tolist() and back.d == [0.0] * 5
    assert back.p[:3] == [500.0, 0.0, 320.0] and back.r[4] == 1.0
    with pytest.raises(Exception, match="k") as err:
        CameraInfo(k=np.eye(2)).serialize()
    assert isinstance(err.value.__cause__, InvalidParameterError)


# ---------------------------------------------------------------------------------------------
# time


@pytest.mark.parametrize(
    ("t", "sec", "nanosec"),
    [
        (0.0, 0, 0),
        (1.5, 1, 500_000_000),
        (-0.5, -1, 500_000_000),
        (-1.25, -2, 750_000_000),
        (-1e-9, -1, 999_999_999),
        (2.0 - 1e-12, 2, 0),  # rounds up to the next second: nanosec stays below 1e9
        (-2.0, -2, 0),
        (7, 7, 0),
        (1_700_000_000.25, 1_700_000_000, 250_000_000),
    ],
)
def test_time_from_s(t: float, sec: int, nanosec: int) -> None:
    assert time_from_s(t) == Time(sec=sec, nanosec=nanosec)


@given(st.floats(min_value=-(2.0**31), max_value=2.0**31 - 1.0))
def test_time_from_s_round_trip(t: float) -> None:
    stamp = time_from_s(t)
    assert 0 <= stamp.nanosec < 1_000_000_000
    assert stamp.sec == math.floor(t) or (stamp.sec == math.floor(t) + 1 and stamp.nanosec == 0)
    assert abs(stamp_to_s(stamp) - t) <= 0.5e-9 + 2 * math.ulp(t)


@given(st.integers(-(2**20), 2**20), st.integers(0, 999_999_999))
def test_stamp_round_trip(sec: int, nanosec: int) -> None:
    stamp = Time(sec=sec, nanosec=nanosec)
    assert time_from_s(stamp_to_s(stamp)) == stamp
    assert time_from_ns(stamp_to_ns(stamp)) == stamp


@given(st.integers(INT32_MIN, INT32_MAX), st.integers(0, 999_999_999))
def test_ns_round_trip_full_range(sec: int, nanosec: int) -> None:
    stamp = Time(sec=sec, nanosec=nanosec)
    assert time_from_ns(stamp_to_ns(stamp)) == stamp
    assert abs(stamp_to_s(stamp) - (sec + nanosec * 1e-9)) <= 1e-6


def test_time_errors_and_now() -> None:
    for bad in [math.nan, math.inf, -math.inf, 2.0**31, -(2.0**31) - 1.0, "soon", None]:
        with pytest.raises(InvalidParameterError, match=re.escape(repr(bad))):
            time_from_s(bad)  # type: ignore[arg-type]
    with pytest.raises(InvalidParameterError):
        time_from_ns(2**31 * 1_000_000_000)
    assert time_from_s(INT32_MIN) == Time(sec=INT32_MIN, nanosec=0)
    assert abs(stamp_to_s(time_now()) - time.time()) < 5.0


# ---------------------------------------------------------------------------------------------
# orientation


@given(st.floats(-math.pi + 1e-9, math.pi - 1e-9))
def test_yaw_round_trip(yaw: float) -> None:
    q = quaternion_from_yaw(yaw)
    assert (q.x, q.y) == (0.0, 0.0)
    assert math.isclose(q.x**2 + q.y**2 + q.z**2 + q.w**2, 1.0, abs_tol=1e-12)
    assert math.isclose(yaw_from_quaternion(q), yaw, abs_tol=1e-9)


def test_axis_angle() -> None:
    q = quaternion_from_axis_angle((0.0, 2.0, 0.0), math.pi / 2)
    assert math.isclose(q.y, math.sqrt(0.5)) and math.isclose(q.w, math.sqrt(0.5))
    assert q.x == 0.0 and q.z == 0.0
    assert quaternion_from_yaw(0.0) == Quaternion()
    assert math.isclose(yaw_from_quaternion(quaternion_from_yaw(1.0, axis=(0, 1, 0))), 0.0)
    for axis, angle in [((0, 0, 0), 1.0), ((1, 0), 1.0), ((0, 0, 1), math.nan)]:
        with pytest.raises(InvalidParameterError, match="axis"):
            quaternion_from_axis_angle(axis, angle)


@pytest.mark.parametrize("phi", [0.0, 0.7, -2.0, math.pi])
def test_base_link_pose_follows_rep_103(phi):
    # base x (forward) is the camera's forward axis, base z (up) is optical -y, base y (left)
    # is minus the camera's x (right)
    q = msgs.planar_base_pose(1.0, 2.0, phi).orientation
    x, y, z, w = q.x, q.y, q.z, q.w
    R = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])  # fmt: skip
    np.testing.assert_allclose(R[:, 0], [-math.sin(phi), 0.0, math.cos(phi)], atol=1e-12)
    np.testing.assert_allclose(R[:, 2], [0.0, -1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(R[:, 1], [-math.cos(phi), 0.0, -math.sin(phi)], atol=1e-12)
    assert msgs.yaw_from_quaternion(msgs.quaternion_multiply(msgs.Quaternion(), q)) == (
        pytest.approx(msgs.yaw_from_quaternion(q))
    )
