"""The node's inputs: image encodings, parameters, names, and bad messages over real DDS."""

from __future__ import annotations

import math
import random
import threading
import time

import cv2
import numpy as np
import pytest

from epihome.errors import InvalidParameterError
from epihome.ros import msgs
from epihome.ros.dds import Remaps, RosPeer, check_domain_id, loopback_xml
from epihome.ros.images import array_to_image, compressed_to_array, image_to_array
from epihome.ros.params import configs_from_params, read_params

RNG = np.random.default_rng(0)
RGB = RNG.integers(0, 256, size=(6, 5, 3), dtype=np.uint8)


def image(enc: str, data: bytes, w: int = 5, h: int = 6, step: int | None = None, be: int = 0):
    per = {"mono8": 1, "rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono16": 2}.get(enc, 3)
    return msgs.Image(
        header=msgs.Header(stamp=msgs.Time(sec=1, nanosec=5), frame_id="cam"), height=h,
        width=w, encoding=enc, is_bigendian=be, step=step or w * per, data=data,
    )  # fmt: skip


@pytest.mark.parametrize(
    "enc,arr",
    [
        ("rgb8", RGB),
        ("bgr8", RGB[..., ::-1]),
        ("rgba8", np.dstack([RGB, np.full(RGB.shape[:2], 255, np.uint8)])),
        ("bgra8", np.dstack([RGB[..., ::-1], np.zeros(RGB.shape[:2], np.uint8)])),
    ],
)
def test_colour_encodings_give_rgb(enc, arr):
    out = image_to_array(image(enc, np.ascontiguousarray(arr).tobytes()))
    assert out.dtype == np.uint8 and np.array_equal(out, RGB)


def test_mono8_with_padded_rows_and_mono16_both_byte_orders():
    grey = RNG.integers(0, 256, size=(6, 5), dtype=np.uint8)
    padded = np.zeros((6, 8), np.uint8)
    padded[:, :5] = grey
    assert np.array_equal(image_to_array(image("mono8", padded.tobytes(), step=8)), grey)
    deep = RNG.integers(0, 65536, size=(6, 5), dtype=np.uint16)
    want = (deep >> 8).astype(np.uint8)
    assert np.array_equal(image_to_array(image("mono16", deep.astype("<u2").tobytes())), want)
    be = image("mono16", deep.astype(">u2").tobytes(), be=1)
    assert np.array_equal(image_to_array(be), want)


def test_unknown_encoding_and_short_data_are_named():
    with pytest.raises(InvalidParameterError, match="'yuv422' is not supported"):
        image_to_array(image("yuv422", bytes(60)))
    with pytest.raises(InvalidParameterError, match="needs at least 90 bytes.*got 10"):
        image_to_array(image("rgb8", bytes(10)))


@pytest.mark.parametrize("ext,fmt", [(".png", "png"), (".jpg", "rgb8; jpeg compressed bgr8")])
def test_compressed_png_and_jpeg(ext, fmt):
    big = cv2.resize(RGB, (40, 48), interpolation=cv2.INTER_NEAREST)
    ok, buf = cv2.imencode(ext, cv2.cvtColor(big, cv2.COLOR_RGB2BGR))
    assert ok
    out = compressed_to_array(msgs.CompressedImage(format=fmt, data=buf.tobytes()))
    tol = 0 if ext == ".png" else 40
    assert out.shape == big.shape and np.abs(out.astype(int) - big).mean() <= tol
    with pytest.raises(InvalidParameterError, match="'tiff' is not supported"):
        compressed_to_array(msgs.CompressedImage(format="tiff", data=buf.tobytes()))
    with pytest.raises(InvalidParameterError, match="neither PNG nor JPEG"):
        compressed_to_array(msgs.CompressedImage(format="png", data=b"\x00" * 10))
    with pytest.raises(InvalidParameterError, match="could not be decoded"):  # header, no data
        compressed_to_array(msgs.CompressedImage(format=fmt, data=buf.tobytes()[:200]))


def test_array_to_image_round_trips():
    msg = array_to_image(RGB, msgs.Time(sec=3, nanosec=0))
    assert (msg.encoding, msg.width, msg.height, msg.step) == ("rgb8", 5, 6, 15)
    back = msgs.Image.deserialize(msg.serialize())
    assert np.array_equal(image_to_array(back), RGB)


def test_params_file_sets_gains_limits_and_configs(tmp_path):
    p = tmp_path / "p.yaml"
    p.write_text(
        "epihome:\n  ros__parameters:\n    k_rho: 0.12\n    k_phi: 0.4\n    k_alpha: 0.8\n"
        "    limits: [0.5, 90, 0.4, 120]\n    stamped: true\n"
        "    homing:\n      threshold_px: 1.5\n    image:\n      max_tracks: 200\n"
    )
    homing, image_cfg, node = configs_from_params(read_params(p), {"k_rho": 0.2})
    assert homing.gains.k_rho == 0.2 and homing.gains.k_alpha == 0.8  # the flag wins
    assert homing.limits.v_max == 0.5 and math.isclose(homing.limits.omega_max, math.pi / 2)
    assert homing.threshold_px == 1.5 and image_cfg.max_tracks == 200 and node == {"stamped": True}
    # replay reads the same file and waits for background detections (reproducible); the node
    # does not (its CLI sets replenish_wait off unless the file sets it)
    from epihome.ros.node import NodeConfig

    assert image_cfg.replenish_wait and not NodeConfig().image.replenish_wait


def test_params_file_turns_the_mount_calibration_on(tmp_path):
    p = tmp_path / "p.yaml"
    p.write_text(
        "epihome:\n  ros__parameters:\n    image:\n      calibrate_mount: true\n"
        "      mount_turn_deg: 15\n      mount_max_sigma_deg: 0.3\n"
    )
    _, image_cfg, _ = configs_from_params(read_params(p))
    assert image_cfg.calibrate_mount and image_cfg.mount_turn_deg == 15.0
    assert image_cfg.mount_max_sigma_deg == 0.3 and image_cfg.mount_turn_s == 6.0
    p.write_text(
        "epihome:\n  ros__parameters:\n    image:\n      calibrate_mount: true\n"
        "      mount_turn_deg: 0\n"
    )
    with pytest.raises(InvalidParameterError, match="would not move"):
        configs_from_params(read_params(p))


@pytest.mark.parametrize(
    "text,match",
    [
        ("epihome:\n  ros__parameters:\n    k_roh: 0.1\n", "unknown parameter.*k_roh"),
        ("other:\n  ros__parameters: {}\n", "no 'epihome'"),
        ("epihome:\n  ros__parameters:\n    homing:\n      solver: magic\n", "solver"),
        ("[1, 2", "not YAML"),
    ],
)
def test_params_file_errors_name_the_problem(tmp_path, text, match):
    p = tmp_path / "p.yaml"
    p.write_text(text)
    with pytest.raises(InvalidParameterError, match=match):
        configs_from_params(read_params(p))


def test_remaps_and_domain_ids():
    r = Remaps(["/cmd_vel:=/base/cmd_vel"])
    assert r("/cmd_vel") == "/base/cmd_vel" and r("/odom") == "/odom"
    for bad in ["/cmd_vel=/x", "cmd_vel:=/x", "/a:=/b//c"]:
        with pytest.raises(InvalidParameterError):
            Remaps([bad])
    assert check_domain_id("7") == 7
    for bad in [-1, 233, "x", True]:
        with pytest.raises(InvalidParameterError, match="domain id"):
            check_domain_id(bad)


def test_close_deletes_the_entities_now_even_in_reference_cycles(monkeypatch):
    """close() deletes in the caller's thread; nothing is left for the cyclic collector to
    delete later inside some other thread's write (the hang of issue #11's CI run)."""
    import gc

    from cyclonedds.core import Entity

    monkeypatch.setenv("CYCLONEDDS_URI", loopback_xml())
    domain = random.SystemRandom().randint(1, 232)
    other, peer = RosPeer(domain), RosPeer(domain)
    gc.disable()
    try:
        owner: dict = {}
        owner["self"] = owner  # a callback that holds its owner: a cycle through the listener
        owner["reader"] = peer.subscribe("/chatter", msgs.String, lambda m, o=owner: o.get(m))
        owner["writer"] = peer.publisher("/chatter", msgs.String)
        handles = [e._ref for e in peer._entities]
        writer = other.publisher("/chatter", msgs.String)
        end = time.monotonic() + 5.0
        while not writer.get_matched_subscriptions() and time.monotonic() < end:
            time.sleep(0.02)
        assert len(writer.get_matched_subscriptions()) == 1
        peer.close()
        del owner
        # the reader is gone for the other participant without any collection
        end = time.monotonic() + 5.0
        while writer.get_matched_subscriptions() and time.monotonic() < end:
            time.sleep(0.02)
        assert writer.get_matched_subscriptions() == []
        assert not any(h in Entity._entities for h in handles)
    finally:
        gc.enable()
        other.close()
    gc.collect()  # the finalizers of the deleted entities now have nothing to do
    peer.close()  # and a second close is a no-op


# ---------------------------------------------------------------- bad messages over DDS
class Rig:
    """A HomingNode on its own participant; the test publishes and listens on another."""

    def __init__(self, target: np.ndarray, recorder=None, **config) -> None:  # noqa: ANN001, ANN003
        from epihome.pipeline.homing import HomingConfig
        from epihome.ros.node import HomingNode, NodeConfig

        domain = random.SystemRandom().randint(1, 232)
        self.node_peer, self.peer = RosPeer(domain), RosPeer(domain)
        cfg = NodeConfig(homing=HomingConfig(), **config)
        self.node = HomingNode(self.node_peer, cfg, target, recorder=recorder)
        self.status: list[str] = []
        self.values: list[dict[str, str]] = []
        self.cmds: list[msgs.Twist] = []
        self.lock = threading.RLock()  # stream_until calls wanted() under it
        self.peer.subscribe("/epihome/status", msgs.DiagnosticArray, self._on_status)
        self.peer.subscribe("/cmd_vel", msgs.Twist, self._on_cmd)
        self.image = self.peer.publisher("/camera/image_raw", msgs.Image, sensor=True)
        self.compressed = self.peer.publisher(
            "/camera/image_raw/compressed", msgs.CompressedImage, sensor=True
        )
        self.info = self.peer.publisher("/camera/camera_info", msgs.CameraInfo, sensor=True)
        self.node.start()
        time.sleep(0.5)  # discovery

    def _on_status(self, m: msgs.DiagnosticArray) -> None:
        with self.lock:
            self.status.append(m.status[0].message)
            self.values.append({kv.key: kv.value for kv in m.status[0].values})

    def _on_cmd(self, m: msgs.Twist) -> None:
        with self.lock:
            self.cmds.append(m)

    def until(self, prefix: str, timeout: float = 5.0) -> str:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self.lock:
                hit = [s for s in self.status if s.startswith(prefix)]
            if hit:
                return hit[-1]
            time.sleep(0.05)
        raise AssertionError(f"no status {prefix!r} in {self.status[-5:]}")

    def stream_until(self, make_image, wanted, timeout: float = 30.0) -> list[dict[str, str]]:  # noqa: ANN001
        """Publish ``make_image()`` at 10 Hz until a frame's status values satisfy
        ``wanted`` (the first frame initializes, which takes long on a loaded machine);
        returns those values."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.send(make_image())
            time.sleep(0.1)
            with self.lock:
                hit = [v for v in self.values if wanted(v)]
            if hit:
                return hit
        raise AssertionError(f"no such frame status in {timeout:g} s: {self.values[-3:]}")

    def send(self, msg) -> None:  # noqa: ANN001
        """Publish an Image or a CompressedImage on the node's image topic."""
        (self.compressed if isinstance(msg, msgs.CompressedImage) else self.image).write(msg)

    def moving(self) -> list[msgs.Twist]:
        with self.lock:
            return [c for c in self.cmds if c.linear.x != 0.0 or c.angular.z != 0.0]

    def close(self) -> None:
        self.node.stop(zero_repeats=1)
        self.peer.close()
        self.node_peer.close()


def info_msg(world, k_scale: float = 1.0, size: tuple[int, int] | None = None):
    from epihome.ros.sim_robot import camera_info_msg

    msg = camera_info_msg(world.camera, msgs.Time(sec=1), "camera")
    if k_scale != 1.0:
        msg.k = [v * k_scale for v in msg.k]
    if size is not None:
        msg.width, msg.height = size
    return msg


@pytest.fixture
def rig(world, monkeypatch):
    monkeypatch.setenv("CYCLONEDDS_URI", loopback_xml())
    rigs: list[Rig] = []

    def make(target: np.ndarray | None = None, **config) -> Rig:  # noqa: ANN003
        r = Rig(world.render((0.0, 0.0, 0.0)) if target is None else target, **config)
        rigs.append(r)
        return r

    yield make
    for r in rigs:
        r.close()


def test_bad_messages_give_zero_and_a_status_naming_the_problem(rig, world):
    r = rig()
    frame = world.render((-0.1, -0.5, 0.0))
    stamp = msgs.time_from_s(time.time())
    r.image.write(array_to_image(frame, stamp))
    assert "waiting for camera_info" in r.until("no camera model")
    r.info.write(info_msg(world, k_scale=0.0))  # an uncalibrated camera: K = 0
    assert "camera_info refused" in r.until("no camera model: camera_info refused")
    r.info.write(info_msg(world, size=(320, 240)))  # camera_info of another size
    time.sleep(0.3)
    r.image.write(array_to_image(frame, msgs.time_from_s(time.time())))
    assert "320x240" in r.until("not initialized")
    bad = array_to_image(frame, msgs.time_from_s(time.time()))
    bad.encoding = "yuv422"
    r.image.write(bad)
    assert "'yuv422' is not supported" in r.until("bad input")
    with r.lock:
        assert r.cmds and all(c.linear.x == 0.0 and c.angular.z == 0.0 for c in r.cmds)
    assert r.node.stats.frames_received >= 3  # the node is alive and counting


def test_a_target_that_does_not_match_the_camera_is_named(rig, world):
    r = rig(target=np.zeros((100, 100, 3), np.uint8))
    r.info.write(info_msg(world))
    time.sleep(0.3)
    r.image.write(array_to_image(world.render((-0.1, -0.5, 0.0)), msgs.time_from_s(time.time())))
    assert "image has shape (100, 100, 3), the camera model is 640x480" in r.until(
        "not initialized"
    )


def test_a_zero_stamp_uses_the_receive_time_and_says_so(rig, world):
    r = rig()
    r.info.write(info_msg(world))
    time.sleep(0.3)
    frame = world.render((-0.1, -0.5, 0.0))
    timed = r.stream_until(
        lambda: array_to_image(frame, msgs.Time(sec=0)),
        lambda v: v.get("stamp_source") == "receive time",
    )
    # no age without a stamp; the wait for the worker is measured
    assert all(v["image_age_ms"] == "nan" and float(v["wait_ms"]) >= 0.0 for v in timed)


def test_the_status_gives_the_image_age_and_the_wait(rig, world):
    r = rig()
    r.info.write(info_msg(world))
    time.sleep(0.3)
    frame = world.render((-0.1, -0.5, 0.0))
    timed = r.stream_until(  # a camera whose stamps lag by 250 ms
        lambda: array_to_image(frame, msgs.time_from_s(time.time() - 0.25)),
        lambda v: v.get("stamp_source") == "header",
    )
    for v in timed:
        # lower bounds exact (the stamps lag by 250 ms); upper bounds only sanity, far above
        # loopback delivery, so that a loaded machine does not fail them
        assert 250.0 <= float(v["image_age_ms"]) < 2000.0, v
        assert 0.0 <= float(v["wait_ms"]) < 2000.0, v


def test_capture_target_compressed_stamped_remapped_with_debug_image(world, monkeypatch):
    # one node with every option: the target is captured on std_msgs/Empty, images come
    # compressed on a remapped topic, commands are TwistStamped with the image's stamp
    from epihome.ros.dds import Remaps
    from epihome.ros.node import HomingNode, NodeConfig

    monkeypatch.setenv("CYCLONEDDS_URI", loopback_xml())
    domain = random.SystemRandom().randint(1, 232)
    remaps = Remaps(["/camera/image_raw/compressed:=/front/compressed", "/cmd_vel:=/base/cmd"])
    node_peer, peer = RosPeer(domain, remaps), RosPeer(domain)
    cfg = NodeConfig(capture_target=True, compressed=True, stamped=True, debug_image=True)
    node = HomingNode(node_peer, cfg)
    got: dict[str, list] = {"cmd": [], "debug": [], "status": []}
    lock = threading.Lock()

    def keep(key: str):  # noqa: ANN202
        def cb(m) -> None:  # noqa: ANN001
            with lock:
                got[key].append(m)

        return cb

    peer.subscribe("/base/cmd", msgs.TwistStamped, keep("cmd"))
    peer.subscribe("/epihome/debug_image", msgs.Image, keep("debug"), sensor=True)
    peer.subscribe("/epihome/status", msgs.DiagnosticArray, keep("status"))
    img_w = peer.publisher("/front/compressed", msgs.CompressedImage, sensor=True)
    info_w = peer.publisher("/camera/camera_info", msgs.CameraInfo, sensor=True)
    capture_w = peer.publisher("/epihome/capture_target", msgs.Empty)
    node.start()
    time.sleep(0.5)
    try:
        info_w.write(info_msg(world))
        time.sleep(0.2)

        def send(pose: tuple[float, float, float]) -> msgs.Time:
            stamp = msgs.time_from_s(time.time())
            bgr = cv2.cvtColor(world.render(pose), cv2.COLOR_RGB2BGR)
            data = cv2.imencode(".png", bgr)[1].tobytes()
            img_w.write(msgs.CompressedImage(header=msgs.Header(stamp=stamp), format="png",
                                             data=data))  # fmt: skip
            time.sleep(0.15)
            return stamp

        send((0.0, 0.0, 0.0))  # the first image is captured as the target
        time.sleep(0.3)
        capture_w.write(msgs.Empty())  # capture again: the next image replaces it
        time.sleep(0.3)
        send((0.0, 0.0, 0.0))
        for k in range(1, 12):
            stamp = send((-0.01 * k, -0.4 - 0.01 * k, 0.0))
        time.sleep(1.5)  # the first frame after the target initializes (feature matching)
        with lock:
            messages = [s.status[0].message for s in got["status"]]
            stamps = {(c.header.stamp.sec, c.header.stamp.nanosec) for c in got["cmd"]}
            n_debug = len(got["debug"])
        assert sum(m.startswith("target captured") for m in messages) == 2, messages
        assert any(m.startswith("ok: initialized") for m in messages), messages[-5:]
        assert (stamp.sec, stamp.nanosec) in stamps  # a command names its image
        assert n_debug >= 1
    finally:
        node.stop(zero_repeats=1)
        peer.close()
        node_peer.close()


@pytest.mark.parametrize(
    "args,match",
    [
        ([], "--target IMG, or --capture-target"),
        (["--target", "x.png", "--capture-target"], "exclude each other"),
        (["--target", "x.png", "--remap", "/a=/b"], "FROM:=TO"),
        (["--target", "x.png", "--params", "nope.yaml"], "does not exist"),
        (["--target", "missing.png"], "not an image file"),
    ],
)
def test_node_cli_refuses_bad_arguments_in_one_line(tmp_path, monkeypatch, capsys, args, match):
    from epihome.cli import main

    monkeypatch.chdir(tmp_path)
    if "x.png" in args:
        cv2.imwrite(str(tmp_path / "x.png"), np.zeros((4, 4, 3), np.uint8))
    assert main(["node", *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and match in err[0], err


class _FullDisk:
    """A recorder that fails on its third frame, as a log on a full disk would."""

    def __init__(self) -> None:
        self.steps = 0

    def step(self, *args, **kw) -> None:  # noqa: ANN002, ANN003
        self.steps += 1
        if self.steps == 3:
            raise OSError(28, "No space left on device")

    def command(self, *args) -> None:  # noqa: ANN002
        pass

    def status(self, *args) -> None:  # noqa: ANN002
        pass


def test_a_failing_recorder_is_dropped_and_the_node_goes_on(rig, world):
    rec = _FullDisk()
    r = rig(recorder=rec)
    r.info.write(info_msg(world))
    time.sleep(0.3)
    img = world.render((-0.1, -0.5, 0.0))
    end = time.monotonic() + 20.0
    while time.monotonic() < end:  # frames at 10 Hz until 10 have been processed after it
        r.image.write(array_to_image(img, msgs.time_from_s(time.time())))
        time.sleep(0.1)
        if r.node.record_error and r.node.stats.frames_processed >= 14:
            break
    assert rec.steps == 3  # dropped at its failure, never called again
    assert r.node.record_error == "recording stopped: OSError: [Errno 28] No space left on device"
    with r.lock:
        moving = [c for c in r.cmds if c.linear.x != 0.0 or c.angular.z != 0.0]
    assert len(moving) >= 8, r.status[-5:]  # the commands went on after the failure


def test_a_stalled_status_write_holds_back_no_zero_command(rig, world):
    """The status writer stuck (its lock held, as by a write that never returns): the
    watchdog's zero still reaches cmd_vel, and stop() still ends with zeros, in bounded time."""
    r = rig()
    r.info.write(info_msg(world))
    time.sleep(0.3)
    frame = world.render((-0.1, -0.5, 0.0))
    r.stream_until(lambda: array_to_image(frame, msgs.Time(sec=0)), lambda v: "t_s" in v)
    node = r.node
    assert node._status_lock.acquire(timeout=5.0)  # the telemetry path is now stalled
    try:
        with r.lock:
            n_cmds = len(r.cmds)
        zeros_before = node.stats.zero_commands_sent
        time.sleep(3 * node.config.watchdog_s)  # no image: the watchdog must stop the robot
        assert node.stats.watchdog_stops >= 1 and node.stats.zero_commands_sent > zeros_before
        end = time.monotonic() + 5.0
        while time.monotonic() < end:
            with r.lock:
                if any(c.linear.x == 0.0 and c.angular.z == 0.0 for c in r.cmds[n_cmds:]):
                    break
            time.sleep(0.05)
        else:
            raise AssertionError("no zero command on cmd_vel while the status write was stalled")
        tic = time.monotonic()
        sent = node.stats.zero_commands_sent
        node.stop(zero_repeats=2)
        assert time.monotonic() - tic < 8.0  # 2 s for the stuck lock, joins, two zeros
        assert node.stats.zero_commands_sent >= sent + 2
    finally:
        node._status_lock.release()


# ---------------------------------------------------------------- issue #23: hostile inputs
def _compressed(img: np.ndarray) -> msgs.CompressedImage:
    ok, buf = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    assert ok
    return msgs.CompressedImage(
        header=msgs.Header(stamp=msgs.time_from_s(time.time()), frame_id="camera"),
        format="png", data=buf.tobytes(),
    )  # fmt: skip


def test_a_png_bomb_is_refused_by_its_header_and_the_node_goes_on(rig, world):
    from test_hostile_inputs import png_bomb

    r = rig(compressed=True)
    r.info.write(info_msg(world))
    time.sleep(0.3)
    frame = world.render((-0.1, -0.5, 0.0))
    r.stream_until(lambda: _compressed(frame), lambda v: "t_s" in v)
    bomb = msgs.CompressedImage(
        header=msgs.Header(stamp=msgs.time_from_s(time.time()), frame_id="camera"),
        format="png", data=png_bomb(20000, 20000),
    )  # fmt: skip
    r.compressed.write(bomb)
    assert "compressed image is 20000x20000 px by its header" in r.until("bad input")
    n_moving = len(r.moving())
    r.stream_until(lambda: _compressed(frame), lambda v: len(r.moving()) > n_moving + 3)


def test_a_stuck_worker_is_stopped_by_the_watchdog_and_the_dropped_frames_bridged(rig, world):
    """Issue #23 items 1 and 4: the worker held up 1.5 s by one frame (the real controller,
    delayed). A zero goes out within watchdog_s of the last command; that frame's command is
    withheld; the frames dropped meanwhile are the node's own gap: the next frame is accepted
    and the estimators go on, with no "frames were lost" refusal."""
    r = rig()
    r.info.write(info_msg(world))
    time.sleep(0.3)
    frame = world.render((-0.1, -0.5, 0.0))
    times: list[tuple[float, bool]] = []  # (receive s, moving) of every command

    def timed(m: msgs.Twist) -> None:
        times.append((time.monotonic(), m.linear.x != 0.0 or m.angular.z != 0.0))

    r.peer.subscribe("/cmd_vel", msgs.Twist, timed)
    r.stream_until(lambda: array_to_image(frame, msgs.time_from_s(time.time())),
                   lambda v: len(r.moving()) > 5)  # fmt: skip
    ctl = r.node._ctl
    real_step, stalled = ctl.step, []

    def slow_step(*args, **kw):  # noqa: ANN002, ANN003, ANN202
        if not stalled:
            stalled.append(time.monotonic())
            time.sleep(1.5)
        return real_step(*args, **kw)

    ctl.step = slow_step
    n_status = len(r.status)
    end = time.monotonic() + 4.0
    while time.monotonic() < end:
        r.image.write(array_to_image(frame, msgs.time_from_s(time.time())))
        time.sleep(1 / 12)
    with r.lock:
        after = r.status[n_status:]
        values = r.values[-1]
    assert stalled and any(
        s.startswith("watchdog: no command for") and "the worker has been on one frame" in s
        for s in after
    ), after
    assert any(s.startswith("late frame: the frame took") for s in after), after
    assert not any("frames were lost" in s for s in after), after
    assert r.node.stats.own_gaps_bridged >= 1 and int(values["own_gaps_bridged"]) >= 1
    assert int(values["frames_dropped"]) >= 10 and float(values["frames_dropped_per_s"]) > 0
    # the longest a moving command stood before the next command: the watchdog's bound
    # (0.5 s) plus its 50 ms period and loopback delivery; 1.5 s without the command watchdog
    gaps = [b[0] - a[0] for a, b in zip(times, times[1:], strict=False) if a[1]]
    assert max(gaps) < r.node.config.watchdog_s + 0.4, max(gaps)
    moving_after = [t for t, m in times if m and t > stalled[0] + 1.5]
    assert len(moving_after) >= 5  # it drove on, without a restart


def test_an_implausible_camera_info_is_refused_and_each_frame_says_why(rig, world):
    r = rig()
    bad = info_msg(world)
    bad.d = [1e6] * 5
    r.info.write(bad)
    assert "distortion" in r.until("no camera model: camera_info refused: implausible")
    n = len(r.status)
    r.image.write(array_to_image(world.render((-0.1, -0.5, 0.0)), msgs.time_from_s(time.time())))
    time.sleep(0.5)
    with r.lock:
        assert any("camera_info refused: implausible" in s for s in r.status[n:]), r.status[n:]
        assert all(c.linear.x == 0.0 and c.angular.z == 0.0 for c in r.cmds)


def test_a_camera_info_that_changes_mid_run_stops_the_robot_for_good(rig, world):
    r = rig()
    r.info.write(info_msg(world))
    time.sleep(0.3)
    frame = world.render((-0.1, -0.5, 0.0))
    r.stream_until(lambda: array_to_image(frame, msgs.time_from_s(time.time())),
                   lambda v: len(r.moving()) > 3)  # fmt: skip
    r.info.write(info_msg(world))  # the same calibration again: nothing happens
    changed = info_msg(world)
    changed.k = [changed.k[0] * 1.1] + list(changed.k[1:])
    r.info.write(changed)
    msg = r.until("camera model changed")
    assert "K (320.0," in msg and "restart the node" in msg, msg
    with r.lock:
        n = len(r.cmds)
    end = time.monotonic() + 1.5
    while time.monotonic() < end:
        r.image.write(array_to_image(frame, msgs.time_from_s(time.time())))
        time.sleep(0.1)
    with r.lock:
        later = r.cmds[n:]
        assert r.status[-1].startswith("camera model changed"), r.status[-3:]
    assert len(later) >= 5 and all(c.linear.x == 0.0 and c.angular.z == 0.0 for c in later)
