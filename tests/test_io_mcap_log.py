"""The MCAP recorder: channels, schemas, log times and contents, read back with ``mcap``.

Protobuf messages are decoded through the schema stored in the file (its FileDescriptorSet),
with the small wire-format reader below: ``protobuf`` is not a dependency of the project.
"""

from __future__ import annotations

import json
import math
import struct
from pathlib import Path
from typing import Any

import cv2
import foxglove
import numpy as np
import pytest
from mcap.reader import make_reader

from epihome.errors import EpihomeError, InvalidParameterError
from epihome.io.mcap_log import (
    INLIER_RGBA,
    PLANE_TO_TARGET,
    REJECTED_RGBA,
    VIRTUAL_RGBA,
    McapRecorder,
    estimated_pose,
    planar_quaternion,
    time_ns,
)
from epihome.perception.camera import PinholeCamera, camera_rotation
from epihome.pipeline.homing import Command
from epihome.pipeline.image_homing import FrameInfo
from epihome.robot.kinematics import cartesian_to_polar

# ------------------------------------------------------------------ protobuf through the schema


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    shift = value = 0
    while True:
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        if b < 0x80:
            return value, i
        shift += 7


def _wire(buf: bytes):
    """(field number, wire type, raw value) of each field of a protobuf message."""
    i = 0
    while i < len(buf):
        key, i = _varint(buf, i)
        number, wt = key >> 3, key & 7
        if wt == 0:
            value, i = _varint(buf, i)
        elif wt == 1:
            value, i = buf[i : i + 8], i + 8
        elif wt == 2:
            n, i = _varint(buf, i)
            value, i = buf[i : i + n], i + n
        elif wt == 5:
            value, i = buf[i : i + 4], i + 4
        else:
            raise AssertionError(f"unexpected wire type {wt}")
        yield number, wt, value


def _descriptors(fds: bytes) -> dict[str, dict[int, tuple[str, int, int, str]]]:
    """Message full name -> {number: (name, type, label, type_name)} from a FileDescriptorSet
    (descriptor.proto: set.file = 1; file.package = 2, message_type = 4; message.name = 1,
    field = 2, nested_type = 3; field.name = 1, number = 3, label = 4, type = 5, type_name =
    6)."""
    out: dict[str, dict[int, tuple[str, int, int, str]]] = {}

    def message(buf: bytes, prefix: str) -> None:
        name, fields, nested = "", {}, []
        for n, _, v in _wire(buf):
            if n == 1:
                name = v.decode()
            elif n == 2:
                f = {k: v2 for k, _, v2 in _wire(v)}
                fields[f[3]] = (f[1].decode(), f[5], f.get(4, 1), f.get(6, b"").decode())
            elif n == 3:
                nested.append(v)
        out[f"{prefix}.{name}"] = fields
        for sub in nested:
            message(sub, f"{prefix}.{name}")

    for n, _, file in _wire(fds):
        assert n == 1
        parts = list(_wire(file))
        package = next((v.decode() for k, _, v in parts if k == 2), "")
        for k, _, v in parts:
            if k == 4:
                message(v, f".{package}" if package else "")
    return out


_FIXED = {1: "<d", 2: "<f", 6: "<Q", 7: "<I", 15: "<i", 16: "<q"}
_VARINT = {3, 4, 5, 8, 13, 14, 17, 18}


def _scalar(ftype: int, wt: int, raw: Any) -> Any:
    if ftype in _FIXED:
        return struct.unpack(_FIXED[ftype], raw)[0]
    if ftype == 9:
        return raw.decode()
    if ftype == 12:
        return bytes(raw)
    if ftype in (17, 18):
        return (raw >> 1) ^ -(raw & 1)
    if ftype == 8:
        return bool(raw)
    return raw


def decode(descs: dict, full_name: str, buf: bytes) -> dict[str, Any]:
    """The message as a dict (absent proto3 fields are absent here; repeated ones are lists)."""
    fields = descs[full_name]
    out: dict[str, Any] = {}
    for number, wt, raw in _wire(buf):
        name, ftype, label, type_name = fields[number]
        if ftype == 11:
            values = [decode(descs, type_name, raw)]
        elif wt == 2 and (ftype in _FIXED or ftype in _VARINT):  # packed repeated
            if ftype in _FIXED:
                fmt = _FIXED[ftype]
                values = [v[0] for v in struct.iter_unpack(fmt, raw)]
            else:
                values, i = [], 0
                while i < len(raw):
                    v, i = _varint(raw, i)
                    values.append(_scalar(ftype, 0, v))
        else:
            values = [_scalar(ftype, wt, raw)]
        if label == 3:
            out.setdefault(name, []).extend(values)
        else:
            out[name] = values[-1]
    return out


# ------------------------------------------------------------------ reading a recording


def read(path: Path) -> dict[str, Any]:
    """topic -> {schema, schema_encoding, encoding, log_times, messages (decoded)}."""
    topics: dict[str, Any] = {}
    descs: dict[int, dict] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None  # the writer was closed: summary and index are there
        for ch in summary.channels.values():
            sc = summary.schemas[ch.schema_id]
            topics[ch.topic] = {
                "schema": sc.name, "schema_encoding": sc.encoding, "schema_data": sc.data,
                "encoding": ch.message_encoding, "log_times": [], "messages": [],
            }  # fmt: skip
        for sc, ch, msg in reader.iter_messages(log_time_order=False):
            entry = topics[ch.topic]
            entry["log_times"].append(msg.log_time)
            if ch.message_encoding == "json":
                entry["messages"].append(json.loads(msg.data))
            else:
                assert ch.message_encoding == "protobuf"
                if sc.id not in descs:
                    descs[sc.id] = _descriptors(sc.data)
                entry["messages"].append(decode(descs[sc.id], f".{sc.name}", msg.data))
    return topics


def stamp_ns(msg: dict[str, Any]) -> int:
    ts = msg.get("timestamp", {})
    return ts.get("seconds", 0) * 1_000_000_000 + ts.get("nanos", 0)


def vec(d: dict[str, Any], keys: str = "xyz") -> np.ndarray:
    return np.array([d.get(k, 0.0) for k in keys])


def rotate(q: tuple[float, ...] | np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate ``v`` by the unit quaternion ``q = (x, y, z, w)``."""
    u, w = np.asarray(q[:3], dtype=float), float(q[3])
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


# ------------------------------------------------------------------ a synthetic run

TIMES = [0.0, 1 / 12, 2 / 12, 0.25]  # t = 0 included: log time 0 must survive
N_TRACKS = 40


def make_image(k: int) -> np.ndarray:
    """RGB 480 x 640: red left half, blue right half, a little noise (checks RGB order)."""
    rng = np.random.default_rng(k)
    img = np.zeros((480, 640, 3), dtype=np.uint8)
    img[:, :320, 0] = 220
    img[:, 320:, 2] = 220
    return np.clip(img + rng.integers(0, 20, img.shape), 0, 255).astype(np.uint8)


def make_frame(k: int) -> FrameInfo:
    rng = np.random.default_rng(100 + k)
    uv = rng.uniform([-300, -220], [300, 220], (N_TRACKS, 2))  # centred pixels (reference)
    inlier = rng.random(N_TRACKS) > 0.3
    lost = rng.uniform(-200, 200, (3, 2))
    return FrameInfo(
        uv=uv, ids=np.arange(N_TRACKS), inlier=inlier, lost_uv=lost, track_ms=1.5 + k,
        control_ms=2.0, replenish_ms=math.nan, total_ms=4.0 + k,
    )  # fmt: skip


def make_cmd(k: int) -> Command:
    if k == 2:  # estimate failed: no state, so no estimated pose this step
        return Command(v=0.0, omega=0.0, status="estimate failed", message="no consensus")
    return Command(
        v=0.1 * k, omega=-0.05, status="ok", rho_bar=1.5 - 0.1 * k, alpha=0.2, phi=0.3 - 0.05 * k,
        psi=0.1, rho_hat=2.0 - 0.1 * k, n_correspondences=N_TRACKS, n_inliers=30,
        sigma_pos_m=0.01, sigma_phi=math.radians(2.0), mode="approach", coasting=k == 1,
        scale_m=1.3,
    )  # fmt: skip


def true_pose(k: int) -> tuple[float, float, float]:
    return (0.4 - 0.05 * k, -2.0 + 0.1 * k, 0.35 - 0.05 * k)


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> tuple[Path, dict[str, Any]]:
    path = tmp_path_factory.mktemp("mcap") / "run.mcap"
    with McapRecorder(path, camera=PinholeCamera.reference(), jpeg_quality=90) as rec:
        for k, t in enumerate(TIMES):
            rec.step(t, make_cmd(k), frame=make_frame(k), image=make_image(k),
                     true_pose=true_pose(k))  # fmt: skip
        # the tracks call with everything: lost crosses, virtual points, one non-finite track
        uv = np.array([[0.0, 0.0], [10.0, -5.0], [np.nan, 1.0]])
        rec.tracks(0.5, uv, [True, False, True], lost_uv=[[1.0, 2.0]],
                   virtual_uv=[[3.0, 4.0], [5.0, 6.0]])  # fmt: skip
    return path, read(path)


EXPECTED = {  # topic: (schema name, schema encoding, message encoding, messages)
    "/camera/image/compressed": ("foxglove.CompressedImage", "protobuf", "protobuf", 4),
    "/camera/calibration": ("foxglove.CameraCalibration", "protobuf", "protobuf", 4),
    "/camera/tracks": ("foxglove.ImageAnnotations", "protobuf", "protobuf", 5),
    "/tf": ("foxglove.FrameTransforms", "protobuf", "protobuf", 4),
    "/pose/estimated": ("foxglove.PoseInFrame", "protobuf", "protobuf", 3),
    "/pose/true": ("foxglove.PoseInFrame", "protobuf", "protobuf", 4),
    "/epihome/state": ("epihome.State", "jsonschema", "json", 4),
    "/epihome/cmd": ("epihome.Command", "jsonschema", "json", 4),
    "/epihome/status": ("epihome.Status", "jsonschema", "json", 4),
    "/epihome/timing": ("epihome.Timing", "jsonschema", "json", 4),
}


# ------------------------------------------------------------------ tests


def test_channels_schemas_counts_and_log_times(recording):
    _, topics = recording
    got = {
        t: (e["schema"], e["schema_encoding"], e["encoding"], len(e["messages"]))
        for t, e in topics.items()
    }
    assert got == EXPECTED
    ns = [round(t * 1e9) for t in TIMES]
    assert ns[0] == 0
    for topic, entry in topics.items():
        times = entry["log_times"]
        if topic == "/pose/estimated":
            assert times == [ns[0], ns[1], ns[3]]  # step 2 had no estimate
        elif topic == "/camera/tracks":
            assert times == ns + [500_000_000]
        else:
            assert times == ns, topic
        if entry["encoding"] == "protobuf" and topic != "/tf":  # FrameTransforms: no stamp
            assert [stamp_ns(m) for m in entry["messages"]] == times, topic


def test_json_records_null_for_nan_and_schemas(recording):
    _, topics = recording
    for topic in ("/epihome/state", "/epihome/cmd", "/epihome/status", "/epihome/timing"):
        schema = json.loads(topics[topic]["schema_data"])
        assert schema["type"] == "object"
        for msg in topics[topic]["messages"]:
            assert set(msg) == set(schema["properties"]), topic
    state = topics["/epihome/state"]["messages"]
    s0 = state[0]
    assert s0["rho_hat_m"] == pytest.approx(2.0)
    assert s0["phi_deg"] == pytest.approx(math.degrees(0.3))
    assert s0["psi_deg"] == pytest.approx(math.degrees(0.1))
    assert s0["sigma_phi_deg"] == pytest.approx(2.0)
    assert s0["sigma_scale_m"] is None  # NaN in the Command
    assert (s0["n_correspondences"], s0["n_inliers"], s0["mode"]) == (N_TRACKS, 30, "approach")
    assert [s["coasting"] for s in state] == [False, True, False, False]
    assert state[2]["rho_hat_m"] is None and state[2]["alpha_deg"] is None
    assert [m["v_m_s"] for m in topics["/epihome/cmd"]["messages"]] == pytest.approx(
        [0.0, 0.1, 0.0, 0.3]
    )
    assert topics["/epihome/status"]["messages"][2] == {
        "status": "estimate failed", "message": "no consensus",
    }  # fmt: skip
    t1 = topics["/epihome/timing"]["messages"][1]
    assert t1 == {"track_ms": 2.5, "control_ms": 2.0, "replenish_ms": None, "total_ms": 5.0}


def test_image_and_calibration_decode(recording):
    _, topics = recording
    img = topics["/camera/image/compressed"]["messages"][1]
    assert (img["format"], img["frame_id"]) == ("jpeg", "camera")
    bgr = cv2.imdecode(np.frombuffer(img["data"], np.uint8), cv2.IMREAD_COLOR)
    assert bgr.shape == (480, 640, 3)
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB).astype(float)
    assert np.abs(rgb - make_image(1)).mean() < 8.0  # JPEG loss only; a BGR swap is ~150
    cal = topics["/camera/calibration"]["messages"][0]
    assert (cal["width"], cal["height"], cal["frame_id"]) == (640, 480, "camera")
    # the reference camera's principal point (0, 0) in centred pixels is (320, 240) in ROS's
    K = np.array(cal["K"]).reshape(3, 3)
    np.testing.assert_allclose(K, [[640, 0, 320], [0, 480, 240], [0, 0, 1]])
    np.testing.assert_allclose(np.array(cal["P"]).reshape(3, 4)[:, :3], K)
    assert cal["distortion_model"] == "plumb_bob" and cal["D"] == [0.0] * 5


def test_tracks_annotations(recording):
    _, topics = recording
    frame = make_frame(0)
    shift = np.array([320.5, 240.5])  # centred pixels -> Foxglove's corner origin
    ann = topics["/camera/tracks"]["messages"][0]
    inl, rej, lost = ann["points"]  # inliers, rejected, lost crosses

    def uv(a: dict) -> np.ndarray:
        return np.array([vec(p, "xy") for p in a["points"]])

    np.testing.assert_allclose(uv(inl), frame.uv[frame.inlier] + shift)
    np.testing.assert_allclose(uv(rej), frame.uv[~frame.inlier] + shift)
    assert vec(inl["outline_color"], "rgba") == pytest.approx(INLIER_RGBA)
    assert vec(rej["outline_color"], "rgba") == pytest.approx(REJECTED_RGBA)
    assert inl.get("type") == rej.get("type") == 1  # POINTS
    assert lost["type"] == 4 and len(lost["points"]) == 4 * len(frame.lost_uv)  # LINE_LIST
    centres = uv(lost).reshape(-1, 4, 2).mean(axis=1)
    np.testing.assert_allclose(centres, frame.lost_uv + shift)
    n_in = int(frame.inlier.sum())
    assert ann["texts"][0]["text"] == f"{N_TRACKS} tracks, {n_in} inliers"
    last = topics["/camera/tracks"]["messages"][-1]
    colours = [vec(a["outline_color"], "rgba") for a in last["points"]]
    np.testing.assert_allclose(colours, [INLIER_RGBA, REJECTED_RGBA, REJECTED_RGBA, VIRTUAL_RGBA])
    assert len(last["points"][0]["points"]) == 1  # the NaN track is left out
    np.testing.assert_allclose(uv(last["points"][3]), np.array([[3, 4], [5, 6]]) + shift)


def test_tf_tree_and_poses(recording):
    _, topics = recording
    tf = topics["/tf"]["messages"][0]["transforms"]
    edges = {(t["parent_frame_id"], t["child_frame_id"]): t for t in tf}
    assert set(edges) == {
        ("plane", "target"), ("target", "camera_estimated"), ("target", "camera_true"),
        ("target", "goal"),
    }  # fmt: skip
    cmd = make_cmd(0)
    est = estimated_pose(cmd)
    # the convention: psi is the bearing, alpha = phi - psi
    np.testing.assert_allclose(cartesian_to_polar(est)[[0, 2]], [cmd.rho_hat, cmd.phi])
    assert math.atan2(-est[0], est[1]) == pytest.approx(cmd.psi)
    e = edges[("target", "camera_estimated")]
    np.testing.assert_allclose(vec(e["translation"]), [est[0], 0.0, est[1]], atol=1e-12)
    np.testing.assert_allclose(vec(e["rotation"], "xyzw"), planar_quaternion(est[2]))
    t_true = edges[("target", "camera_true")]
    x, z, phi = true_pose(0)
    np.testing.assert_allclose(vec(t_true["translation"]), [x, 0.0, z])
    fwd = rotate(vec(t_true["rotation"], "xyzw"), np.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(fwd, [-math.sin(phi), 0.0, math.cos(phi)], atol=1e-12)
    np.testing.assert_allclose(vec(edges[("target", "goal")]["rotation"], "xyzw"), [0, 0, 0, 1])
    assert len(topics["/tf"]["messages"][2]["transforms"]) == 3  # step 2: no estimate
    pose = topics["/pose/true"]["messages"][0]
    assert pose["frame_id"] == "target"
    np.testing.assert_allclose(vec(pose["pose"]["position"]), [x, 0.0, z])


@pytest.mark.parametrize("phi", [0.0, 0.3, -1.2, math.pi / 2, 3.0])
def test_planar_quaternion_rotates_forward_axis(phi):
    q = planar_quaternion(phi)
    assert np.linalg.norm(q) == pytest.approx(1.0)
    fwd = rotate(q, np.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(fwd, [-math.sin(phi), 0.0, math.cos(phi)], atol=1e-12)
    R = np.column_stack([rotate(q, e) for e in np.eye(3)])
    np.testing.assert_allclose(R, camera_rotation(phi), atol=1e-12)


def test_plane_frame_is_z_up():
    q = PLANE_TO_TARGET
    np.testing.assert_allclose(rotate(q, np.array([0.0, 0.0, 1.0])), [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(rotate(q, np.array([0.0, 1.0, 0.0])), [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(rotate(q, np.array([1.0, 0.0, 0.0])), [0, -1, 0], atol=1e-12)


def test_colours_mirror_camera_view():
    from epihome.plotting.camera_view import GREEN, RED

    for bgr, rgba in ((GREEN, INLIER_RGBA), (RED, REJECTED_RGBA)):
        assert [round(255 * c) for c in rgba[2::-1]] == list(bgr)


def test_opencv_camera_tracks_and_calibration(tmp_path):
    cam = PinholeCamera.from_intrinsics(500.0, 510.0, 330.0, 250.0, 640, 480, origin_px=(0, 0))
    path = tmp_path / "cv.mcap"
    with McapRecorder(path, camera=cam) as rec:
        rec.image(1.0, np.zeros((480, 640), np.uint8))  # gray
        rec.tracks(1.0, [[100.0, 200.0]], [True])
    topics = read(path)
    K = np.array(topics["/camera/calibration"]["messages"][0]["K"]).reshape(3, 3)
    np.testing.assert_allclose(K, cam.K)  # already corner-origin: unchanged
    p = topics["/camera/tracks"]["messages"][0]["points"][0]["points"][0]
    assert vec(p, "xy") == pytest.approx([100.5, 200.5])


def test_two_recorders_do_not_mix(tmp_path):
    # a writer on the SDK's global context must receive none of the recorders' channels
    global_writer = foxglove.open_mcap(tmp_path / "global.mcap")
    try:
        with McapRecorder(tmp_path / "a.mcap") as a, McapRecorder(tmp_path / "b.mcap") as b:
            for k in range(3):
                a.command(k, 1.0, 0.0)
                b.status(k, "ok", "b")
                b.status(k + 0.5, "ok", "b")
            foxglove.log("/global/only", {"x": 1})
    finally:
        global_writer.close()
    ta, tb = read(tmp_path / "a.mcap"), read(tmp_path / "b.mcap")
    counts = {t: len(e["messages"]) for t, e in ta.items() if e["messages"]}
    assert counts == {"/epihome/cmd": 3}
    counts = {t: len(e["messages"]) for t, e in tb.items() if e["messages"]}
    assert counts == {"/epihome/status": 6}
    tg = read(tmp_path / "global.mcap")
    assert not any(t.startswith("/epihome") or t.startswith("/camera") for t in tg)
    assert len(tg["/global/only"]["messages"]) == 1


def test_bad_paths_refused(tmp_path):
    with pytest.raises(InvalidParameterError, match="does not exist"):
        McapRecorder(tmp_path / "missing" / "run.mcap")
    with pytest.raises(InvalidParameterError, match=r"\.mcap"):
        McapRecorder(tmp_path / "run.bag")
    (tmp_path / "dir.mcap").mkdir()
    with pytest.raises(InvalidParameterError, match="folder"):
        McapRecorder(tmp_path / "dir.mcap")
    (tmp_path / "old.mcap").write_bytes(b"x")
    with pytest.raises(InvalidParameterError, match="overwrite"):
        McapRecorder(tmp_path / "old.mcap", overwrite=False)
    with McapRecorder(tmp_path / "old.mcap") as rec:  # replaced by default
        rec.command(0.0, 0.0, 0.0)
    assert len(read(tmp_path / "old.mcap")["/epihome/cmd"]["messages"]) == 1


def test_bad_times_and_close(tmp_path):
    path = tmp_path / "c.mcap"
    rec = McapRecorder(path)
    for bad in (-0.1, math.nan, math.inf):
        with pytest.raises(InvalidParameterError, match="t_s"):
            rec.command(bad, 0.0, 0.0)
    with pytest.raises(InvalidParameterError, match="uint8"):
        rec.image(0.0, np.zeros((4, 4), dtype=float))
    rec.command(2.0, 0.5, 0.1)
    rec.close()
    rec.close()  # idempotent
    assert rec.closed
    with pytest.raises(EpihomeError, match="closed"):
        rec.command(3.0, 0.0, 0.0)
    assert read(path)["/epihome/cmd"]["log_times"] == [2_000_000_000]
    assert time_ns(1 / 3) == 333_333_333


def test_file_finished_when_the_run_raises(tmp_path):
    path = tmp_path / "crash.mcap"
    with pytest.raises(RuntimeError), McapRecorder(path) as rec:
        rec.status(0.0, "ok", "")
        raise RuntimeError("the run failed")
    assert read(path)["/epihome/status"]["messages"] == [{"status": "ok", "message": ""}]
