"""``epihome node`` and ``epihome sim-robot`` as real processes over real DDS (issue #11).

Cyclone DDS is restricted to loopback (``loopback_xml``) and every test takes a random domain
id, so parallel runs never meet. The test process joins the domain as a third participant to
watch ``/cmd_vel``, ``/epihome/status`` and the images; what it receives is compared with
``rosbags``' ROS 2 serializer. No mocks: the node runs the real image controller on the room
rendered by the simulated robot, in real time.
"""

from __future__ import annotations

import json
import math
import os
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from epihome.ros import msgs
from epihome.ros.dds import RosPeer, loopback_xml

# 8x the reference gains: from START the node reports arrived about 48 s after launch (4x:
# 71 s), 0.1 cm and 0.03 deg from the goal; the real clock is the subject of these tests, so
# they are shortened by the gains and by ending the robot once the node has said its last word
FAST = ("--k-rho", "0.24", "--k-phi", "0.8", "--k-alpha", "1.6")
START = "--start=-0.4,-1.6,-10"
CLI = [sys.executable, "-m", "epihome.cli"]


@pytest.fixture
def domain(monkeypatch: pytest.MonkeyPatch) -> int:
    monkeypatch.setenv("CYCLONEDDS_URI", loopback_xml())
    return random.SystemRandom().randint(1, 232)


@pytest.fixture(scope="module")
def target_png(tmp_path_factory: pytest.TempPathFactory, world) -> Path:
    path = tmp_path_factory.mktemp("target") / "target.png"
    cv2.imwrite(str(path), cv2.cvtColor(world.render((0.0, 0.0, 0.0)), cv2.COLOR_RGB2BGR))
    return path


def start(args: list[str], domain: int) -> subprocess.Popen:
    env = dict(os.environ, CYCLONEDDS_URI=loopback_xml(), MPLBACKEND="Agg")
    return subprocess.Popen(
        [*CLI, *args, "--domain-id", str(domain)], env=env, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


def finish(proc: subprocess.Popen, timeout: float = 30.0) -> str:
    try:
        _, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate(timeout=10.0)
    return err


class Watcher:
    """The test's own participant: every cmd_vel, status and image with its receive time."""

    def __init__(self, domain: int) -> None:
        self.peer = RosPeer(domain)
        self.lock = threading.Lock()
        self.cmds: list[tuple[float, msgs.Twist]] = []
        self.status: list[msgs.DiagnosticArray] = []
        self.status_t: list[float] = []  # receive times of self.status
        self.images: list[float] = []
        self.peer.subscribe("/cmd_vel", msgs.Twist, self._on(self.cmds, True))
        self.peer.subscribe("/epihome/status", msgs.DiagnosticArray, self._on_status)
        self.peer.subscribe("/camera/image_raw", msgs.Image, self._on_image, sensor=True)

    def _on(self, into: list, timed: bool = False):  # noqa: ANN202
        def cb(msg) -> None:  # noqa: ANN001
            with self.lock:
                into.append((time.monotonic(), msg) if timed else msg)

        return cb

    def _on_status(self, msg) -> None:  # noqa: ANN001
        with self.lock:
            self.status.append(msg)
            self.status_t.append(time.monotonic())

    def _on_image(self, msg) -> None:  # noqa: ANN001
        with self.lock:
            self.images.append(time.monotonic())

    def wait_for(self, what, timeout: float) -> bool:  # noqa: ANN001
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self.lock:
                if what():
                    return True
            time.sleep(0.05)
        return False

    def close(self) -> None:
        self.peer.close()


def moving(w: Watcher) -> bool:
    return any(abs(c.linear.x) > 1e-3 for _, c in w.cmds[-5:])


#: Stops the node lifts by itself on the next frame in time: on a loaded machine (the suite's
#: other worker) one frame once took 0.48 s and the watchdog stopped the robot for it
TRANSIENT = ("watchdog", "late frame")


def settled(w: Watcher) -> bool:
    """The node has arrived, or, once the robot has moved, stopped it and said why (a WARN or
    ERROR status other than a TRANSIENT one; before the first move those say it is waiting,
    e.g. for camera_info)."""
    if any(s.status[0].message.startswith("arrived") for s in w.status):
        return True
    t_move = next((t for t, c in w.cmds if abs(c.linear.x) > 1e-3), None)
    return t_move is not None and any(
        t > t_move and s.status[0].level != msgs.DiagnosticStatus.OK
        and not s.status[0].message.startswith(TRANSIENT)
        for t, s in zip(w.status_t, w.status, strict=True)
    )  # fmt: skip


def run_until_settled(watcher: Watcher, robot: subprocess.Popen, limit_s: float) -> str:
    """Let the robot drive until the node has settled (plus 2 s, 24 frames at 12 Hz, so that
    the final pose is the resting one), or ``limit_s``; then end it as a user would (SIGTERM:
    it writes its summary) and return its stderr."""
    watcher.wait_for(lambda: settled(watcher) or robot.poll() is not None, limit_s)
    with watcher.lock:
        last = watcher.status[-1].status[0].message if watcher.status else "no status"
    print(f"node's status when the robot was ended: {last}")
    time.sleep(2.0)
    if robot.poll() is None:
        robot.send_signal(signal.SIGTERM)
    err = finish(robot, timeout=30)
    assert robot.returncode == 0, err
    return err


#: plumb_bob k1 = -0.35, k2 = 0.1, stated in the simulated robot's camera_info: a strong barrel
#: lens, monotonic for every radius (1 - 1.05 r^2 + 0.5 r^4 > 0); k1 = -0.25 alone folds back
#: before the corners of this 45 deg camera, and the node refuses it as no real lens. With
#: k1 = -0.25, k2 = 0.08 the lens left out once still arrived 3.3 cm from the goal; with this
#: one it stopped after 5-7 s, 56 cm away (2 runs), and arrives 1.7-2.3 mm away when stated
DISTORTION = "-0.35,0.1,0,0,0"


@pytest.fixture(scope="module")
def distorted_png(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("target") / "distorted.png"
    _write_distorted_target(path)
    return path


def test_sim_robot_and_node_drive_to_the_goal_through_a_distorted_lens(
    tmp_path, domain, distorted_png
):
    """The whole robot over the wire, with a lens whose distortion the node takes from
    camera_info (a pinhole lens is its special case, driven in the cut-stream test below)."""
    from rosbags.typesys import Stores, get_typestore

    watcher = Watcher(domain)
    robot = start(["sim-robot", START, "--duration", "90", "--distortion", DISTORTION,
                   "--out", str(tmp_path / "robot"), "--record", str(tmp_path / "robot.mcap")],
                  domain)  # fmt: skip
    node = start(["node", "--target", str(distorted_png), *FAST, "--duration", "100",
                  "--record", str(tmp_path / "node.mcap")], domain)  # fmt: skip
    try:
        run_until_settled(watcher, robot, 85.0)
    finally:
        node.send_signal(signal.SIGTERM)
        node_err = finish(node)
        watcher.close()
    summary = json.loads((tmp_path / "robot" / "summary.json").read_text())
    assert summary["commands_received"] > 300, (summary, node_err)
    assert summary["final_position_error_m"] < 0.05, (summary, node_err)
    assert abs(summary["final_heading_error_deg"]) < 2.0, summary
    rows = (tmp_path / "robot" / "trajectory.csv").read_text().splitlines()
    # a row per published frame (12 Hz): the drive takes 40-50 s, more under load
    assert rows[0] == "t_s,x_m,z_m,phi_deg,v_m_s,omega_rad_s"
    assert len(rows) - 1 >= summary["frames_published"] > 300, (len(rows), summary)
    # what went over the wire is ROS 2 CDR as rosbags writes it
    ts = get_typestore(Stores.ROS2_JAZZY)
    _, twist = next((t, c) for t, c in watcher.cmds if c.linear.x != 0.0)
    R = ts.types
    ref = R["geometry_msgs/msg/Twist"](
        R["geometry_msgs/msg/Vector3"](twist.linear.x, 0.0, 0.0),
        R["geometry_msgs/msg/Vector3"](0.0, 0.0, twist.angular.z),
    )
    assert twist.serialize() == bytes(ts.serialize_cdr(ref, "geometry_msgs/msg/Twist"))
    statuses = {s.status[0].message.split(":")[0] for s in watcher.status}
    assert "ok" in statuses and "arrived" in statuses, statuses
    frames = [{kv.key for kv in s.status[0].values} for s in watcher.status]
    assert any({"rho_hat_m", "phi_deg", "n_inliers", "frame_ms", "frames_dropped"} <= v
               for v in frames)  # fmt: skip
    # --record: both logs open with the mcap reader, one message a frame (issue #12)
    node_log, robot_log = _topics(tmp_path / "node.mcap"), _topics(tmp_path / "robot.mcap")
    assert node_log["/epihome/state"] > 300 and node_log["/camera/tracks"] > 300, node_log
    assert node_log["/camera/image/compressed"] == node_log["/epihome/state"]
    assert node_log["/epihome/cmd"] >= node_log["/epihome/state"], node_log
    assert robot_log["/pose/true"] == summary["frames_published"], robot_log
    assert robot_log["/epihome/cmd"] == summary["commands_received"], robot_log


def test_a_late_camera_and_a_deadband_base_over_the_wire(tmp_path, domain, target_png):
    """sim-robot's images reach the node 0.17 s after they were taken (0.15 s rounded up to
    its 12 Hz frames; stamped when taken), and its base does not move below 0.05 m/s and 5.7
    deg/s. The node makes up the latency from the stamps and keeps the commands at the
    minimums near the goal, as it is told (--deadband): the robot arrives."""
    watcher = Watcher(domain)
    robot = start(["sim-robot", START, "--duration", "90", "--image-delay", "0.15",
                   "--deadband", "0.05,5.7", "--out", str(tmp_path / "robot")], domain)  # fmt: skip
    node = start(["node", "--target", str(target_png), *FAST, "--deadband", "0.05,5.7",
                  "--duration", "100"], domain)  # fmt: skip
    try:
        run_until_settled(watcher, robot, 85.0)
    finally:
        node.send_signal(signal.SIGTERM)
        node_err = finish(node)
        watcher.close()
    summary = json.loads((tmp_path / "robot" / "summary.json").read_text())
    assert summary["final_position_error_m"] < 0.01, (summary, node_err)
    assert abs(summary["final_heading_error_deg"]) < 0.5, summary
    statuses = {s.status[0].message.split(":")[0] for s in watcher.status}
    assert "arrived" in statuses, statuses
    ages = [float(kv.value) for s in watcher.status for kv in s.status[0].values
            if kv.key == "image_age_ms" and kv.value != "nan"]  # fmt: skip
    assert ages and np.median(ages) > 150, ages[:5]  # the stamps carry the latency
    # the robot only moved at or above its minimums: the node sent what the base executes
    rows = (tmp_path / "robot" / "trajectory.csv").read_text().splitlines()[1:]
    v = np.abs([float(r.split(",")[4]) for r in rows])
    assert not np.any((v > 1e-9) & (v < 0.05 - 1e-9)), sorted(set(v[(v > 0) & (v < 0.05)]))


def drive_with_search(tmp_path, domain, target_png, robot_args: list[str]):
    """sim-robot (``robot_args``) and the node with --search, until the node arrives or gives
    up (a retry's stops are not the end), or the robot's run ends; then both are stopped.
    Returns the robot's summary and the node's status messages."""
    watcher = Watcher(domain)
    robot = start(["sim-robot", *robot_args, "--duration", "130", "--out",
                   str(tmp_path / "robot")], domain)  # fmt: skip
    node = start(["node", "--target", str(target_png), *FAST, "--search", "--duration", "140"],
                 domain)  # fmt: skip

    def ended() -> bool:
        return robot.poll() is not None or any(
            s.status[0].message.startswith(("arrived", "failed", "target not found"))
            for s in watcher.status
        )  # fmt: skip

    try:
        watcher.wait_for(ended, 125.0)
        time.sleep(2.0)
        if robot.poll() is None:
            robot.send_signal(signal.SIGTERM)
        robot_err = finish(robot, timeout=30)
        assert robot.returncode == 0, robot_err
    finally:
        node.send_signal(signal.SIGTERM)
        node_err = finish(node)
        watcher.close()
    summary = json.loads((tmp_path / "robot" / "summary.json").read_text())
    messages = [s.status[0].message for s in watcher.status]
    print("\n".join(dict.fromkeys(m[:110] for m in messages)), summary, node_err[-300:])
    return summary, messages


def test_a_robot_facing_away_searches_then_homes_over_the_wire(tmp_path, domain, target_png):
    """sim-robot starts facing away from the scene (150 deg); the node, with --search, turns
    it in place until the target is in view, then homes."""
    summary, messages = drive_with_search(tmp_path, domain, target_png, ["--start=-0.4,-1.6,150"])
    assert summary["final_position_error_m"] < 0.02, summary
    assert abs(summary["final_heading_error_deg"]) < 1.0, summary
    assert any("not in view" in m for m in messages), messages[:5]
    assert any("searching for the target" in m for m in messages), messages[:5]
    assert any(m.startswith("arrived") for m in messages), messages[-5:]


def test_an_occluder_sweeping_every_track_away_is_retried_over_the_wire(
    tmp_path, domain, target_png
):
    """A dark band three images wide sweeps the image in 8 s from 6 s after the start: every
    track is lost, and the image is wholly dark for 4 s (8-12 s). The node (--search) stops,
    gives the attempt up, backs off, finds the target again and homes. (A band one image wide
    over 4 s left the image wholly dark for an instant only: the controller's stops lasted
    under the 2 s that end an attempt, and it recovered by itself.)"""
    summary, messages = drive_with_search(tmp_path, domain, target_png,
                                          [START, "--occluder", "6,8,1920"])  # fmt: skip
    assert any("attempt 1 failed" in m for m in messages), messages[-10:]
    assert any("backing off" in m for m in messages)
    assert any(m.startswith("arrived") for m in messages), messages[-5:]
    assert summary["final_position_error_m"] < 0.02, summary


def test_goals_by_topic_cancel_then_a_new_goal(tmp_path, domain, target_png):
    """The goal API: the --target goal executes; /epihome/cancel stops the robot (CANCELED);
    a target image on /epihome/goal is a new goal (a new id), which succeeds. The goal status
    is action_msgs/GoalStatusArray as rosbags writes it, and latched."""
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic
    from rosbags.typesys import Stores, get_typestore

    from epihome.ros.dds import _latched_qos
    from epihome.ros.images import array_to_image

    watcher = Watcher(domain)
    robot = start(["sim-robot", START, "--duration", "90", "--out", str(tmp_path / "robot")],
                  domain)  # fmt: skip
    node = start(["node", "--target", str(target_png), *FAST, "--duration", "100"], domain)
    peer = RosPeer(domain)
    goal_w, cancel_w = peer.publisher("/epihome/goal", msgs.Image), peer.publisher(
        "/epihome/cancel", msgs.Empty)  # fmt: skip
    reader = DataReader(peer._dp, Topic(peer._dp, "rt/epihome/goal_status",
                                        msgs.GoalStatusArray), qos=_latched_qos())  # fmt: skip
    states: list = []

    def poll(until, limit):
        end = time.monotonic() + limit
        while time.monotonic() < end:
            states.extend(s for s in reader.take(N=16) if s.status_list)
            if until():
                return True
            time.sleep(0.1)
        return False

    def last():
        return states[-1].status_list[0] if states else None

    try:
        executing = msgs.GoalStatus.STATUS_EXECUTING
        assert poll(lambda: last() is not None and last().status == executing, 20.0), states
        first_id = bytes(last().goal_info.goal_id.uuid)
        moving = watcher.wait_for(lambda: any(abs(c.linear.x) > 0.02 for _, c in watcher.cmds),
                                  30.0)  # fmt: skip
        assert moving
        cancel_w.write(msgs.Empty())
        assert poll(lambda: last().status == msgs.GoalStatus.STATUS_CANCELED, 10.0), states
        time.sleep(1.0)
        with watcher.lock:
            after = [c for t, c in watcher.cmds if t > time.monotonic() - 0.5]
        assert after and all(c.linear.x == 0.0 and c.angular.z == 0.0 for c in after)
        target = cv2.cvtColor(cv2.imread(str(target_png)), cv2.COLOR_BGR2RGB)
        goal_w.write(array_to_image(target, msgs.time_from_s(time.time()), "camera"))
        succeeded = msgs.GoalStatus.STATUS_SUCCEEDED
        assert poll(lambda: last().status == succeeded, 80.0), [s.status_list[0].status
                                                                 for s in states]  # fmt: skip
    finally:
        node.send_signal(signal.SIGTERM)
        finish(node)
        robot.send_signal(signal.SIGTERM)
        finish(robot)
        peer.close()
        watcher.close()
    assert bytes(last().goal_info.goal_id.uuid) != first_id  # a new goal, a new id
    seq = [s.status_list[0].status for s in states]
    assert seq[0] == executing and msgs.GoalStatus.STATUS_CANCELED in seq
    ts = get_typestore(Stores.ROS2_JAZZY)
    R = ts.types
    g = last()
    ref = R["action_msgs/msg/GoalStatusArray"]([R["action_msgs/msg/GoalStatus"](
        R["action_msgs/msg/GoalInfo"](
            R["unique_identifier_msgs/msg/UUID"](np.frombuffer(bytes(g.goal_info.goal_id.uuid),
                                                               dtype=np.uint8)),
            R["builtin_interfaces/msg/Time"](g.goal_info.stamp.sec, g.goal_info.stamp.nanosec),
        ), g.status)])  # fmt: skip
    assert states[-1].serialize() == bytes(ts.serialize_cdr(ref, "action_msgs/msg/GoalStatusArray"))


def test_ros2_node_list_sees_the_node(domain, target_png):
    """The node says on ros_discovery_info which readers and writers it holds, as rmw does:
    a participant joining later gets it (transient local), its gids are the GUIDs DDS
    discovery gives for the node's participant and its /cmd_vel writer, and its bytes are
    rosbags' rmw_dds_common/msg/ParticipantEntitiesInfo."""
    from cyclonedds.builtin import BuiltinDataReader, BuiltinTopicDcpsPublication
    from cyclonedds.core import Policy
    from cyclonedds.domain import DomainParticipant
    from cyclonedds.qos import Qos
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic
    from cyclonedds.util import duration
    from rosbags.typesys import Stores, get_typestore

    node = start(["node", "--target", str(target_png), "--duration", "20"], domain)
    try:
        time.sleep(4.0)  # the node is up and has announced before we join
        dp = DomainParticipant(domain)
        qos = Qos(Policy.Reliability.Reliable(duration(milliseconds=100)),
                  Policy.Durability.TransientLocal, Policy.History.KeepLast(1))  # fmt: skip
        info_reader = DataReader(dp, Topic(dp, msgs.DISCOVERY_TOPIC, msgs.ParticipantEntitiesInfo),
                                 qos=qos)  # fmt: skip
        pubs = BuiltinDataReader(dp, BuiltinTopicDcpsPublication)
        infos, cmd_writers = [], []
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and not (infos and cmd_writers):
            infos += [s for s in info_reader.take(N=16) if s.node_entities_info_seq]
            cmd_writers += [p for p in pubs.take(N=64) if p.topic_name == "rt/cmd_vel"]
            time.sleep(0.1)
    finally:
        node.send_signal(signal.SIGTERM)
        finish(node)
    assert infos and cmd_writers, (len(infos), len(cmd_writers))
    info = infos[-1]
    (ent,) = info.node_entities_info_seq
    assert (ent.node_namespace, ent.node_name) == ("/", "epihome")
    writer = cmd_writers[0]
    assert bytes(info.gid.data) == writer.participant_key.bytes
    assert writer.key.bytes in {bytes(g.data) for g in ent.writer_gid_seq}
    assert len(ent.writer_gid_seq) >= 3 and len(ent.reader_gid_seq) >= 3  # cmd, status, pose
    ts = get_typestore(Stores.ROS2_JAZZY)
    R = ts.types

    def g(x):
        return R["rmw_dds_common/msg/Gid"](np.frombuffer(bytes(x.data), dtype=np.uint8))

    ref = R["rmw_dds_common/msg/ParticipantEntitiesInfo"](g(info.gid), [
        R["rmw_dds_common/msg/NodeEntitiesInfo"](
            ent.node_namespace, ent.node_name, [g(x) for x in ent.reader_gid_seq],
            [g(x) for x in ent.writer_gid_seq],
        )
    ])  # fmt: skip
    name = "rmw_dds_common/msg/ParticipantEntitiesInfo"
    assert info.serialize() == bytes(ts.serialize_cdr(ref, name))


def _topics(path: Path) -> dict[str, int]:
    from mcap.reader import make_reader

    counts: dict[str, int] = {}
    with path.open("rb") as fh:
        for _, channel, _ in make_reader(fh).iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    return counts


def test_cut_image_stream_stops_within_0_6_s_and_sigterm_leaves_zero(domain, target_png):
    watcher = Watcher(domain)
    robot = start(["sim-robot", START, "--duration", "60"], domain)
    node = start(["node", "--target", str(target_png), *FAST], domain)
    try:
        assert watcher.wait_for(lambda: moving(watcher), timeout=30), finish(node, 1)
        robot.kill()  # the camera dies: no more images
        robot.wait()
        with watcher.lock:
            last_image = watcher.images[-1]
        assert watcher.wait_for(
            lambda: any(t > last_image and c.linear.x == 0.0 for t, c in watcher.cmds), 3.0
        )
        with watcher.lock:
            first_zero = next(t for t, c in watcher.cmds if t > last_image and c.linear.x == 0.0)
            moving_after = [c for t, c in watcher.cmds if last_image < t < first_zero]
        assert first_zero - last_image <= 0.6, first_zero - last_image
        assert all(abs(c.linear.x) <= 0.75 for c in moving_after)
        # the status follows its zero command on another topic: give it a moment
        watcher.wait_for(
            lambda: any(s.status[0].message.startswith("watchdog") for s in watcher.status), 2.0
        )
        with watcher.lock:
            reasons = [s.status[0].message for s in watcher.status]
        assert any(r.startswith("watchdog: no image for") for r in reasons)
        # the robot is back: it moves again, then SIGTERM leaves a zero command last
        robot = start(["sim-robot", "--start=-0.3,-1.2,-8", "--duration", "30"], domain)
        n_before = len(watcher.cmds)
        assert watcher.wait_for(lambda: len(watcher.cmds) > n_before + 24, timeout=20)
        node.send_signal(signal.SIGTERM)
        err = finish(node)
        assert node.returncode == 0, err
        time.sleep(0.5)
        with watcher.lock:
            last = watcher.cmds[-1][1]
        assert last.linear.x == 0.0 and last.angular.z == 0.0
        assert "stopped;" in err
    finally:
        for p in (robot, node):
            if p.poll() is None:
                p.kill()
        watcher.close()


def test_a_distortion_left_out_of_camera_info_ends_measurably_worse(
    tmp_path, domain, distorted_png
):
    # the same lens as the drive above, but the node is given a pinhole camera_info YAML
    robot_args = ["sim-robot", START, "--duration", "90", "--distortion", DISTORTION]
    node_args = ["node", "--target", str(distorted_png), *FAST, "--duration", "100"]
    yaml = tmp_path / "pinhole.yaml"
    _write_pinhole_yaml(yaml)
    node_args += ["--camera-info", str(yaml)]
    watcher = Watcher(domain)
    robot = start([*robot_args, "--out", str(tmp_path / "robot")], domain)
    node = start(node_args, domain)
    try:
        run_until_settled(watcher, robot, 85.0)
    finally:
        node.send_signal(signal.SIGTERM)
        finish(node)
        watcher.close()
    s = json.loads((tmp_path / "robot" / "summary.json").read_text())
    print(f"distortion ignored: {s}")
    assert s["final_position_error_m"] > 0.05 or abs(s["final_heading_error_deg"]) > 2, s


def _write_distorted_target(path: Path) -> None:
    import dataclasses

    from epihome.perception.lens import Distortion
    from epihome.ros.sim_robot import distortion_maps
    from epihome.world.room import RoomWorld, world_camera

    cam = world_camera()
    lens = dataclasses.replace(cam, distortion=Distortion("plumb_bob", (-0.35, 0.1, 0, 0, 0)))
    mx, my = distortion_maps(lens)
    with RoomWorld(cam) as w:
        img = cv2.remap(w.render((0.0, 0.0, 0.0)), mx, my, cv2.INTER_LINEAR)
    cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))


def _write_pinhole_yaml(path: Path) -> None:
    from epihome.world.room import world_camera

    c = world_camera()
    k = [c.fx, 0.0, c.cx, 0.0, c.fy, c.cy, 0.0, 0.0, 1.0]
    p = [c.fx, 0.0, c.cx, 0.0, 0.0, c.fy, c.cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    path.write_text(
        f"image_width: {int(c.width)}\nimage_height: {int(c.height)}\ncamera_name: pinhole\n"
        f"camera_matrix:\n  rows: 3\n  cols: 3\n  data: {k}\n"
        "distortion_model: plumb_bob\ndistortion_coefficients:\n  rows: 1\n  cols: 5\n"
        "  data: [0.0, 0.0, 0.0, 0.0, 0.0]\n"
        "rectification_matrix:\n  rows: 3\n  cols: 3\n  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]\n"
        f"projection_matrix:\n  rows: 3\n  cols: 4\n  data: {p}\n"
    )


def test_pose_from_state_matches_the_kinematics():
    from epihome.robot.kinematics import polar_to_cartesian
    from epihome.ros.node import pose_from_state

    rho, psi, phi = 2.0, math.radians(30), math.radians(-20)
    pos, q = pose_from_state(rho, psi, phi)
    x, z, _ = polar_to_cartesian(np.array([rho, phi - psi, phi]))
    assert np.allclose(pos, [x, 0.0, z])
    # the quaternion rotates the target frame's z (optical axis) onto the camera's
    w, qy = q[3], q[1]
    R = np.array([[1 - 2 * qy**2, 0, 2 * w * qy], [0, 1, 0], [-2 * w * qy, 0, 1 - 2 * qy**2]])
    assert np.allclose(R @ [0, 0, 1], [-math.sin(phi), 0, math.cos(phi)])


def test_the_node_calibrates_an_unknown_mount_then_homes(domain, tmp_path):
    """The rendered camera pitched 8 deg, the node told nothing but ``image.calibrate_mount``:
    over DDS it first turns the robot in place (no linear velocity, status "ok: calibrating
    the mount"), then homes on the mount it read (the robot drives forward)."""
    from epihome.perception.camera import Mount
    from epihome.world import RoomWorld, world_camera

    with RoomWorld(world_camera(mount=Mount(8.0))) as pitched:
        target = pitched.render((0.0, 0.0, 0.0))
    png = tmp_path / "target.png"
    cv2.imwrite(str(png), cv2.cvtColor(target, cv2.COLOR_RGB2BGR))
    params = tmp_path / "params.yaml"
    params.write_text("epihome:\n  ros__parameters:\n    image:\n      calibrate_mount: true\n")
    watcher = Watcher(domain)
    robot = start(["sim-robot", START, "--duration", "40", "--camera-pitch-deg", "8"], domain)
    node = start(["node", "--target", str(png), "--params", str(params), *FAST], domain)
    try:
        assert watcher.wait_for(lambda: moving(watcher), timeout=35), finish(node, 1)
        with watcher.lock:
            cmds = [c for _, c in watcher.cmds]
            texts = [s.status[0].message for s in watcher.status]
        first_move = next(k for k, c in enumerate(cmds) if abs(c.linear.x) > 1e-3)
        turning = cmds[:first_move]
        assert max(abs(c.angular.z) for c in turning) > 0.1  # the turn, in place
        assert all(c.linear.x == 0.0 for c in turning)
        assert any(m.startswith("ok: calibrating the mount") for m in texts)
        assert not any(m.startswith("mount not calibrated") for m in texts)
    finally:
        for p in (robot, node):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in (robot, node):
            finish(p, 30)
        watcher.close()
