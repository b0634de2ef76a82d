"""Tests of :mod:`epihome.io.sources`: frames, times, camera and odometry read back from small
recordings written here (ROS 2 bags in sqlite3 and mcap storage, a ROS 1 bag, a bare MCAP, an
mp4 video, a folder of PNGs), and each refusal's message."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

from epihome.errors import InvalidParameterError
from epihome.io.sources import Frame, Odometry, Source, open_source

TS2 = get_typestore(Stores.ROS2_HUMBLE)
TS1 = get_typestore(Stores.ROS1_NOETIC)
H, W, N = 48, 64, 4
K = [500.0, 0.0, 31.5, 0.0, 505.0, 23.5, 0.0, 0.0, 1.0]
D = [0.1, -0.05, 0.001, 0.002, 0.01]
SEC0 = 1_700_000_000
STAMPS = [(SEC0 + i, 125_000_000 * i) for i in range(N)]  # header stamps (sec, nanosec)
T_S = [s + n / 1e9 for s, n in STAMPS]
RECV_DELAY_NS = 3_000_000  # the bag's receive time lags the stamp
IMG, CI, ODOM = "sensor_msgs/msg/Image", "sensor_msgs/msg/CameraInfo", "nav_msgs/msg/Odometry"
CIMG = "sensor_msgs/msg/CompressedImage"


def _rgb_frames() -> list[np.ndarray]:
    """Gradients plus seeded noise: every pixel and frame differs, content checks are exact."""
    rng = np.random.default_rng(0)
    y, x = np.mgrid[0:H, 0:W]
    out = []
    for i in range(N):
        base = np.stack([x * 4 + 30 * i, y * 5 + 20 * i, x + y + 50 * i], axis=-1)
        out.append(((base + rng.integers(0, 16, (H, W, 3))) % 256).astype(np.uint8))
    return out


RGB = _rgb_frames()
GREY = [np.ascontiguousarray(f[..., 1]) for f in RGB]


# --------------------------------------------------------------------------- messages
def _ns(ts: Any, sec: int, nsec: int) -> Any:
    header = ts.types["std_msgs/msg/Header"]
    extra = {"seq": 0} if "seq" in header.__dataclass_fields__ else {}
    stamp = ts.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)
    return header(stamp=stamp, frame_id="cam", **extra)


def _encode(i: int, encoding: str) -> tuple[np.ndarray, np.ndarray]:
    """(message pixels, expected array) of frame ``i`` in ``encoding``."""
    rgb, grey = RGB[i], GREY[i]
    alpha = np.full((H, W, 1), 200, np.uint8)
    pixels = {
        "mono8": grey,
        "rgb8": rgb,
        "bgr8": rgb[..., ::-1],
        "rgba8": np.concatenate([rgb, alpha], axis=-1),
        "bgra8": np.concatenate([rgb[..., ::-1], alpha], axis=-1),
        "mono16": (grey.astype(np.uint16) * 256 + 77).astype("<u2").view(np.uint8),
    }[encoding]
    return np.ascontiguousarray(pixels), grey if encoding.startswith("mono") else rgb


def image_msg(ts: Any, i: int, encoding: str, stamp: tuple[int, int], pad: int = 0) -> Any:
    pixels, _ = _encode(i, encoding)
    rows = pixels.reshape(H, -1)
    rows = np.concatenate([rows, np.full((H, pad), 9, np.uint8)], axis=1)  # padded step
    return ts.types[IMG](
        header=_ns(ts, *stamp), height=H, width=W, encoding=encoding, is_bigendian=0,
        step=rows.shape[1], data=rows.reshape(-1),
    )  # fmt: skip


def compressed_msg(ts: Any, i: int, stamp: tuple[int, int]) -> Any:
    ok, png = cv2.imencode(".png", RGB[i][..., ::-1])
    assert ok
    return ts.types[CIMG](header=_ns(ts, *stamp), format="png", data=png.reshape(-1))


def camera_info_msg(ts: Any, k: list[float], stamp: tuple[int, int], w: int = W) -> Any:
    cls = ts.types[CI]
    roi = ts.types["sensor_msgs/msg/RegionOfInterest"](
        x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
    )
    upper = "K" in cls.__dataclass_fields__  # ROS 1 names the arrays K, D, R, P
    arrays = {
        "k": np.array(k), "d": np.array(D), "r": np.eye(3).reshape(-1),
        "p": np.c_[np.reshape(k, (3, 3)), np.zeros(3)].reshape(-1),
    }  # fmt: skip
    arrays = {(n.upper() if upper else n): v for n, v in arrays.items()}
    return cls(
        header=_ns(ts, *stamp), height=H, width=w, distortion_model="plumb_bob",
        binning_x=0, binning_y=0, roi=roi, **arrays,
    )  # fmt: skip


def odom_msg(ts: Any, stamp: tuple[int, int], x: float, y: float, yaw: float, v: float, w: float):
    t = ts.types
    vec = t["geometry_msgs/msg/Vector3"]
    pose = t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
        orientation=t["geometry_msgs/msg/Quaternion"](
            x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)
        ),
    )
    twist = t["geometry_msgs/msg/Twist"](linear=vec(x=v, y=0.0, z=0.0), angular=vec(x=0, y=0, z=w))
    return t[ODOM](
        header=_ns(ts, *stamp), child_frame_id="base_link",
        pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=t["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)),
    )  # fmt: skip


def _recv(stamp: tuple[int, int]) -> int:
    return stamp[0] * 10**9 + stamp[1] + RECV_DELAY_NS


# ------------------------------------------------------------------------------ writers
Topics = dict[str, tuple[str, list[tuple[int, Any]]]]  # topic -> (msgtype, [(t_ns, msg)])


def write_recording(path: Path, kind: str, topics: Topics) -> Path:
    """A recording of ``kind`` (sqlite3, mcap, ros1, bare) with ``topics``; a ``bytes``
    message is written as is (a corrupt message)."""
    ts = TS1 if kind == "ros1" else TS2
    ser = ts.serialize_ros1 if kind == "ros1" else ts.serialize_cdr

    def raw(msg: Any, msgtype: str) -> bytes:
        return msg if isinstance(msg, bytes) else bytes(ser(msg, msgtype))

    if kind == "bare":
        from mcap.writer import Writer

        path = path.with_suffix(".mcap")
        with path.open("wb") as f:
            w = Writer(f)
            w.start(profile="ros2", library="test")
            for topic, (msgtype, msgs) in topics.items():
                schema = ts.generate_msgdef(msgtype, ros_version=2)[0].encode()
                sid = w.register_schema(name=msgtype, encoding="ros2msg", data=schema)
                cid = w.register_channel(topic=topic, message_encoding="cdr", schema_id=sid)
                for t_ns, msg in msgs:
                    w.add_message(cid, log_time=t_ns, publish_time=t_ns, data=raw(msg, msgtype))
            w.finish()
        return path
    if kind == "ros1":
        path = path.with_suffix(".bag")
        writer: Any = Writer1(path)
    else:
        plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
        writer = Writer2(path, version=9, storage_plugin=plugin)
    with writer:
        for topic, (msgtype, msgs) in topics.items():
            conn = writer.add_connection(topic, msgtype, typestore=ts)
            for t_ns, msg in msgs:
                writer.write(conn, t_ns, raw(msg, msgtype))
    return path


#: the image encoding of the main recording of each kind
MAIN_ENCODING = {"sqlite3": "rgb8", "mcap": "bgr8", "ros1": "mono8", "bare": "png"}
#: odometry samples (stamp, x, y, yaw, v, omega): the 3rd is stamped before the 2nd, the 5th
#: repeats the 4th's stamp (dropped)
ODOM_SAMPLES = [
    ((SEC0, 0), 0.0, 0.0, 0.0, 0.10, 0.00),
    ((SEC0, 600_000_000), 0.06, 0.01, 0.2, 0.30, 0.05),
    ((SEC0, 300_000_000), 0.03, 0.00, 0.1, 0.20, 0.02),
    ((SEC0 + 1, 0), 0.10, 0.02, -0.3, 0.40, -0.10),
    ((SEC0 + 1, 0), 9.9, 9.9, 1.0, 9.9, 9.9),
    ((SEC0 + 2, 500_000_000), 0.50, 0.10, 3.0, 0.25, 0.30),
]


def main_topics(kind: str) -> Topics:
    ts = TS1 if kind == "ros1" else TS2
    enc = MAIN_ENCODING[kind]
    if enc == "png":
        images = (CIMG, [(_recv(s), compressed_msg(ts, i, s)) for i, s in enumerate(STAMPS)])
    else:
        images = (IMG, [(_recv(s), image_msg(ts, i, enc, s)) for i, s in enumerate(STAMPS)])
    uncalibrated = camera_info_msg(ts, [0.0] * 9, STAMPS[0])
    infos = [(_recv(s), camera_info_msg(ts, K, s)) for s in STAMPS[1:3]]
    odom = [(_recv(STAMPS[0]) + k, odom_msg(ts, *sample)) for k, sample in enumerate(ODOM_SAMPLES)]
    return {
        "/cam/image_raw": images,
        "/cam/camera_info": (CI, [(_recv(STAMPS[0]), uncalibrated), *infos]),
        "/odom": (ODOM, odom),
    }


@pytest.fixture(scope="module", params=sorted(MAIN_ENCODING))
def recording(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):
    kind = request.param
    path = write_recording(tmp_path_factory.mktemp(kind) / "rec", kind, main_topics(kind))
    return kind, path


def _one_topic(tmp_path: Path, msgs: list[tuple[int, Any]], kind: str = "sqlite3", **more):
    return write_recording(tmp_path / "bag", kind, {"/cam/image_raw": (IMG, msgs), **more})


def _rgb_msgs(ts: Any = TS2, stamps: list[tuple[int, int]] = STAMPS) -> list[tuple[int, Any]]:
    return [(_recv(s), image_msg(ts, i, "rgb8", s)) for i, s in enumerate(stamps)]


# ------------------------------------------------------------------------------- bags
def test_bag_frames_in_order_with_stamps_and_content(recording: tuple[str, Path]) -> None:
    kind, path = recording
    expected = GREY if MAIN_ENCODING[kind] == "mono8" else RGB
    with open_source(path) as src:
        assert src.kind == {"sqlite3": "ros2", "mcap": "ros2", "ros1": "ros1", "bare": "mcap"}[kind]
        assert len(src) == src.count == N
        frames = list(src)
    assert [f.name for f in frames] == [f"/cam/image_raw[{i}]" for i in range(N)]
    np.testing.assert_allclose([f.t_s for f in frames], T_S, rtol=0, atol=1e-6)
    for frame, want in zip(frames, expected, strict=True):
        assert isinstance(frame, Frame) and frame.image.dtype == np.uint8
        assert frame.image.flags.writeable and frame.image.flags.c_contiguous
        np.testing.assert_array_equal(frame.image, want)


def test_bag_camera_is_the_first_valid_camera_info(recording: tuple[str, Path]) -> None:
    _, path = recording
    with open_source(path) as src:
        cam = src.camera
    assert cam is not None  # the first message (K = 0) is skipped, the second one used
    np.testing.assert_array_equal(cam.K, np.reshape(K, (3, 3)))
    assert cam.distortion is not None and cam.distortion.model == "plumb_bob"
    np.testing.assert_array_equal(cam.distortion.coefficients, D)
    assert (cam.width, cam.height) == (W, H)


def test_bag_odometry_sorted_by_stamp(recording: tuple[str, Path]) -> None:
    _, path = recording
    with open_source(path) as src:
        odom = src.odometry
    assert isinstance(odom, Odometry) and odom.topic == "/odom"
    order = [0, 2, 1, 3, 5]  # by stamp; sample 4 repeats sample 3's stamp and is dropped
    want = np.array([[s[0] + s[1] / 1e9, *rest] for s, *rest in ODOM_SAMPLES])[order]
    assert len(odom) == 5
    np.testing.assert_allclose(odom.t_s, want[:, 0], rtol=0, atol=1e-6)
    np.testing.assert_allclose(odom.x_m, want[:, 1], atol=1e-12)
    np.testing.assert_allclose(odom.y_m, want[:, 2], atol=1e-12)
    np.testing.assert_allclose(odom.yaw_rad, want[:, 3], atol=1e-12)
    np.testing.assert_allclose(odom.v_m_s, want[:, 4], atol=1e-12)
    np.testing.assert_allclose(odom.omega_rad_s, want[:, 5], atol=1e-12)


def test_bag_describe_is_one_line(recording: tuple[str, Path]) -> None:
    kind, path = recording
    with open_source(path) as src:
        line = src.describe()
    assert "\n" not in line
    label = {"sqlite3": "ROS 2 bag (sqlite3)", "mcap": "ROS 2 bag (mcap)", "ros1": "ROS 1 bag"}
    assert label.get(kind, "MCAP file") in line
    msgtype = CIMG if kind == "bare" else IMG
    for part in (
        f"/cam/image_raw ({msgtype})",
        f"{N} frames",
        "Hz",
        "camera from /cam/camera_info",
    ):
        assert part in line, line
    assert "odometry from /odom (6 messages)" in line


@pytest.fixture(scope="module")
def encodings_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    topics: Topics = {}
    for enc in ("mono8", "rgb8", "bgr8", "rgba8", "bgra8", "mono16"):
        msgs = [(_recv(s), image_msg(TS2, i, enc, s, pad=8)) for i, s in enumerate(STAMPS)]
        topics[f"/enc/{enc}"] = (IMG, msgs)
    topics["/enc/png"] = (
        CIMG,
        [(_recv(s), compressed_msg(TS2, i, s)) for i, s in enumerate(STAMPS)],
    )
    return write_recording(tmp_path_factory.mktemp("enc") / "bag", "sqlite3", topics)


@pytest.mark.parametrize("encoding", ["mono8", "rgb8", "bgr8", "rgba8", "bgra8", "mono16", "png"])
def test_every_encoding_with_padded_rows(encodings_bag: Path, encoding: str) -> None:
    with open_source(encodings_bag, image_topic=f"/enc/{encoding}") as src:
        images = [f.image for f in src]
    want = GREY if encoding.startswith("mono") else RGB
    assert len(images) == N
    for got, exp in zip(images, want, strict=True):
        np.testing.assert_array_equal(got, exp)


def test_zero_stamp_falls_back_to_receive_time(tmp_path: Path) -> None:
    msgs = [(_recv(s), image_msg(TS2, i, "rgb8", (0, 0))) for i, s in enumerate(STAMPS)]
    with open_source(_one_topic(tmp_path, msgs)) as src:
        t = [f.t_s for f in src]
    np.testing.assert_allclose(t, np.array(T_S) + RECV_DELAY_NS / 1e9, rtol=0, atol=1e-6)


def test_stamps_going_back_are_refused_at_that_frame(tmp_path: Path) -> None:
    stamps = [STAMPS[0], STAMPS[2], STAMPS[1], STAMPS[3]]  # received in order, stamped out of it
    msgs = [(_recv(STAMPS[i]), image_msg(TS2, i, "rgb8", s)) for i, s in enumerate(stamps)]
    with open_source(_one_topic(tmp_path, msgs)) as src:
        it = iter(src)
        assert [next(it).name for _ in range(2)] == ["/cam/image_raw[0]", "/cam/image_raw[1]"]
        with pytest.raises(InvalidParameterError, match=r"image_raw\[2\].*stamps must increase"):
            next(it)


def test_corrupt_message_fails_when_reached_frames_are_read_lazily(tmp_path: Path) -> None:
    msgs = _rgb_msgs()
    msgs[2] = (msgs[2][0], b"\x00\x01\x00\x00garbage")
    with open_source(_one_topic(tmp_path, msgs)) as src:
        it = iter(src)
        np.testing.assert_array_equal(next(it).image, RGB[0])
        np.testing.assert_array_equal(next(it).image, RGB[1])
        with pytest.raises(InvalidParameterError, match=r"image_raw\[2\].*cannot be decoded"):
            next(it)


def test_uncalibrated_camera_info_left_out_or_refused(tmp_path: Path) -> None:
    infos = (CI, [(_recv(s), camera_info_msg(TS2, [0.0] * 9, s)) for s in STAMPS])
    path = _one_topic(tmp_path, _rgb_msgs(), **{"/cam/camera_info": infos})
    with open_source(path) as src:
        assert src.camera is None
        assert "camera_info not used" in src.describe() and "uncalibrated" in src.describe()
    with pytest.raises(InvalidParameterError, match="camera_info_topic: no valid message"):
        open_source(path, camera_info_topic="/cam/camera_info")


def test_camera_info_of_another_image_size_is_refused(tmp_path: Path) -> None:
    infos = (CI, [(_recv(STAMPS[0]), camera_info_msg(TS2, K, STAMPS[0], w=640))])
    path = _one_topic(tmp_path, _rgb_msgs(), **{"/cam/camera_info": infos})
    with pytest.raises(
        InvalidParameterError, match="is for 640x48 images but /cam/image_raw is 64x48"
    ):
        open_source(path, camera_info_topic="/cam/camera_info")
    with open_source(path) as src:
        assert src.camera is None


def test_camera_info_beside_the_image_topic_is_chosen(tmp_path: Path) -> None:
    infos = [(_recv(STAMPS[0]), camera_info_msg(TS2, K, STAMPS[0]))]
    other = [
        (_recv(STAMPS[0]), camera_info_msg(TS2, [400.0, 0, 30, 0, 400.0, 20, 0, 0, 1], STAMPS[0]))
    ]
    path = _one_topic(
        tmp_path, _rgb_msgs(), **{"/cam/camera_info": (CI, infos), "/aux/camera_info": (CI, other)}
    )
    with open_source(path) as src:
        assert src.camera is not None and src.camera.fx == 500.0
    other_only = {"/aux/camera_info": (CI, other), "/aux2/camera_info": (CI, other)}
    with open_source(_one_topic(tmp_path / "b", _rgb_msgs(), **other_only)) as src:
        assert src.camera is None and "choose with camera_info_topic" in src.describe()


# ---------------------------------------------------------------------------- refusals
def test_missing_topic_lists_the_topics_with_types(recording: tuple[str, Path]) -> None:
    _, path = recording
    with pytest.raises(InvalidParameterError) as err:
        open_source(path, image_topic="/front/image")
    msg = str(err.value)
    assert "'/front/image' is not in" in msg and "\n" not in msg
    for part in ("/cam/camera_info (sensor_msgs/msg/CameraInfo)", "/odom (nav_msgs/msg/Odometry)"):
        assert part in msg
    with pytest.raises(InvalidParameterError, match="odom_topic '/wheel' is not in.*/odom"):
        open_source(path, odom_topic="/wheel")


def test_topic_of_the_wrong_type_is_refused(recording: tuple[str, Path]) -> None:
    _, path = recording
    with pytest.raises(InvalidParameterError, match="'/odom' of .* carries nav_msgs/msg/Odometry"):
        open_source(path, image_topic="/odom")
    with pytest.raises(InvalidParameterError, match="camera_info_topic '/cam/image_raw'"):
        open_source(path, camera_info_topic="/cam/image_raw")


def test_several_image_topics_need_a_choice(encodings_bag: Path) -> None:
    with pytest.raises(InvalidParameterError, match="7 image topics .*/enc/mono16.*choose one"):
        open_source(encodings_bag)


def test_bag_without_image_topic_or_images(tmp_path: Path) -> None:
    odom = (ODOM, [(_recv(STAMPS[0]), odom_msg(TS2, *ODOM_SAMPLES[0]))])
    path = write_recording(tmp_path / "odom_only", "sqlite3", {"/odom": odom})
    with pytest.raises(InvalidParameterError, match=r"no image topic .*topics: /odom \(nav_msgs"):
        open_source(path)
    with pytest.raises(InvalidParameterError, match="/cam/image_raw of .* has no messages"):
        open_source(_one_topic(tmp_path, []))


def test_several_odometry_topics_are_left_out_unless_one_is_chosen(tmp_path: Path) -> None:
    odom = (ODOM, [(_recv(STAMPS[0]), odom_msg(TS2, *ODOM_SAMPLES[0]))])
    path = _one_topic(tmp_path, _rgb_msgs(), **{"/odom": odom, "/odom_filtered": odom})
    with open_source(path) as src:
        assert src.odometry is None
        assert "2 nav_msgs/msg/Odometry topics (/odom, /odom_filtered): choose" in src.describe()
    with open_source(path, odom_topic="/odom_filtered") as src:
        assert src.odometry is not None and len(src.odometry) == 1


def test_unsupported_encoding_is_refused_on_opening(tmp_path: Path) -> None:
    msg = image_msg(TS2, 0, "rgb8", STAMPS[0])
    msg.encoding = "32FC1"
    with pytest.raises(InvalidParameterError, match=r"image_raw\[0\].*'32FC1' is not supported"):
        open_source(_one_topic(tmp_path, [(_recv(STAMPS[0]), msg)]))


def test_non_ros2_mcap_is_refused(tmp_path: Path) -> None:
    from mcap.writer import Writer

    path = tmp_path / "foxglove.mcap"
    with path.open("wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema(name="foxglove.RawImage", encoding="jsonschema", data=b"{}")
        cid = w.register_channel(topic="/img", message_encoding="json", schema_id=sid)
        w.add_message(cid, log_time=1, publish_time=1, data=b"{}")
        w.finish()
    with pytest.raises(InvalidParameterError, match=r"not ROS 2 messages: /img \(jsonschema\)"):
        open_source(path)


@pytest.mark.parametrize("name", ["garbage.bag", "garbage.mcap", "truncated.bag", "bag_db3"])
def test_corrupt_bags_are_refused(tmp_path: Path, name: str) -> None:
    if name == "truncated.bag":
        good = _one_topic(tmp_path, _rgb_msgs(TS1), kind="ros1")
        path = tmp_path / name
        path.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    elif name == "bag_db3":  # a ROS 2 bag whose database was overwritten
        path = _one_topic(tmp_path, _rgb_msgs())
        next(path.glob("*.db3")).write_bytes(b"not a database" * 100)
    else:
        path = tmp_path / name
        path.write_bytes(b"\x89 this is not a recording " * 50)
    with pytest.raises(InvalidParameterError, match="corrupt or truncated") as err:
        open_source(path)
    assert "\n" not in str(err.value)


def test_rate_and_times_are_refused_for_bags(recording: tuple[str, Path]) -> None:
    _, path = recording
    with pytest.raises(InvalidParameterError, match="carry their own stamps"):
        open_source(path, rate_hz=30.0)
    with pytest.raises(InvalidParameterError, match="carry their own stamps"):
        open_source(path, times=[0.0, 1.0])


def test_missing_path_unknown_kind_and_bare_folders(tmp_path: Path) -> None:
    (tmp_path / "notes.txt").write_text("hello")
    for name, error in (
        ("nowhere.bag", "nowhere.bag does not exist: pass"),
        ("notes.txt", "unknown kind of recording '.txt'"),
        ("", "has no images .*not a ROS 2 bag"),  # the folder itself
    ):
        with pytest.raises(InvalidParameterError, match=error):
            open_source(tmp_path / name)
    (tmp_path / "x.mcap").write_bytes(b"")
    with pytest.raises(
        InvalidParameterError, match="without metadata.yaml: run `ros2 bag reindex`"
    ):
        open_source(tmp_path)


def test_closed_source_refuses_to_iterate(recording: tuple[str, Path]) -> None:
    _, path = recording
    with open_source(path) as src:
        pass
    assert src.closed
    with pytest.raises(InvalidParameterError, match="is closed"):
        next(iter(src))
    src.close()  # idempotent


# ------------------------------------------------------------------------------- video
def _video_frames() -> list[np.ndarray]:
    """Smooth frames (mp4v keeps them within a few levels), each far from the others, with
    distinct channels so that an RGB/BGR swap shows."""
    y, x = np.mgrid[0:H, 0:W]
    return [
        np.stack([40 + 40 * i + x, 200 - 40 * i + 0 * x, 60 + y], axis=-1).astype(np.uint8)
        for i in range(N)
    ]


@pytest.fixture(scope="module")
def video(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("video") / "clip.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, (W, H))
    assert writer.isOpened()
    for f in _video_frames():
        writer.write(f[..., ::-1])
    writer.release()
    return path


def test_video_frames_times_and_content(video: Path) -> None:
    expected = _video_frames()
    with open_source(video) as src:
        assert src.kind == "video" and len(src) == N and src.rate_hz == 10.0
        assert "container fps" in src.describe() and src.camera is None and src.odometry is None
        frames = list(src)
    np.testing.assert_allclose([f.t_s for f in frames], np.arange(N) / 10.0)
    assert [f.name for f in frames] == [f"clip.mp4:{i}" for i in range(N)]
    for i, frame in enumerate(frames):
        assert frame.image.shape == (H, W, 3)
        err = [np.abs(frame.image.astype(int) - e).mean() for e in expected]
        assert err[i] < 6.0 and int(np.argmin(err)) == i, err


def test_video_rate_and_times(video: Path, tmp_path: Path) -> None:
    with open_source(video, rate_hz=4.0) as src:
        np.testing.assert_allclose([f.t_s for f in src], np.arange(N) / 4.0)
    times = [0.0, 0.5, 0.7, 2.0]
    with open_source(video, rate_hz=4.0, times=times) as src:  # times override the rate
        assert [f.t_s for f in src] == times
    with pytest.raises(InvalidParameterError, match=r"times has 3 stamps but video .* 4 frames"):
        open_source(video, times=times[:3])
    with pytest.raises(InvalidParameterError, match="rate_hz must be a positive"):
        open_source(video, rate_hz=0.0)
    bad = tmp_path / "broken.mp4"
    bad.write_bytes(b"\x00" * 1000)
    with pytest.raises(InvalidParameterError, match="cannot be opened: the file is corrupt"):
        open_source(bad)


# ------------------------------------------------------------------------------ folders
@pytest.fixture
def png_folder(tmp_path: Path) -> Path:
    folder = tmp_path / "frames"
    folder.mkdir()
    for i in (2, 0, 3, 1):  # written out of order: read back by name
        img = RGB[i][..., ::-1] if i != 1 else GREY[i]
        assert cv2.imwrite(str(folder / f"frame_{i:03d}.png"), img)
    (folder / "readme.txt").write_text("not an image")
    return folder


def test_folder_frames_in_name_order(png_folder: Path) -> None:
    with open_source(png_folder, rate_hz=5.0) as src:
        assert isinstance(src, Source) and src.kind == "folder" and len(src) == N
        assert "5 Hz (rate_hz)" in src.describe()
        frames = list(src)
    assert [f.name for f in frames] == [f"frame_{i:03d}.png" for i in range(N)]
    np.testing.assert_allclose([f.t_s for f in frames], np.arange(N) / 5.0)
    for i, frame in enumerate(frames):
        np.testing.assert_array_equal(frame.image, GREY[i] if i == 1 else RGB[i])


def test_folder_times_from_array_and_file(png_folder: Path, tmp_path: Path) -> None:
    with open_source(png_folder, times=np.array([1.0, 1.5, 1.75, 3.0])) as src:
        assert [f.t_s for f in src] == [1.0, 1.5, 1.75, 3.0]
    stamps = tmp_path / "times.txt"
    stamps.write_text("# t (s)\n10.0\n10.1\n\n10.25\n10.5\n")
    with open_source(png_folder, times=stamps) as src:
        assert [f.t_s for f in src] == [10.0, 10.1, 10.25, 10.5]
        assert src.rate_hz == pytest.approx(6.0)


def test_folder_refusals(png_folder: Path, tmp_path: Path) -> None:
    with pytest.raises(InvalidParameterError, match="has no times: pass rate_hz .* or times"):
        open_source(png_folder)
    with pytest.raises(InvalidParameterError, match="times has 3 stamps but folder .* 4 images"):
        open_source(png_folder, times=[0.0, 1.0, 2.0])
    with pytest.raises(InvalidParameterError, match=r"must increase: stamp 2 \(1.0 s\)"):
        open_source(png_folder, times=[0.0, 1.0, 1.0, 2.0])
    stamps = tmp_path / "t.txt"
    stamps.write_text("0.0\n0.1 frame_001.png\n")
    with pytest.raises(InvalidParameterError, match="line 2 is '0.1 frame_001.png': give one"):
        open_source(png_folder, times=stamps)
    with pytest.raises(InvalidParameterError, match="image_topic, odom_topic name bag topics"):
        open_source(png_folder, rate_hz=5.0, image_topic="/cam", odom_topic="/odom")
    (png_folder / "frame_002.png").write_bytes(b"broken")
    with open_source(png_folder, rate_hz=5.0) as src:  # a bad image fails when reached
        it = iter(src)
        next(it), next(it)
        with pytest.raises(InvalidParameterError, match="frame_002.png cannot be read"):
            next(it)
    (png_folder / "frame_000.png").write_bytes(b"broken")
    with pytest.raises(InvalidParameterError, match="frame_000.png cannot be read"):
        open_source(png_folder, rate_hz=5.0)
