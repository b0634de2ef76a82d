"""The camera mount wherever the intrinsics are set: CLI flags, ROS parameters, the node."""

from __future__ import annotations

import math

import pytest
from click.testing import CliRunner

import epihome.cli.simulate as sim_cli
from epihome.cli import app
from epihome.errors import InvalidParameterError
from epihome.perception.camera import Mount, PinholeCamera
from epihome.ros.dds import loopback_xml

START = "--start=-4,-6,-50"


class Reached(Exception):
    """The command passed every check and started its work."""


@pytest.fixture
def calls(monkeypatch):
    """The simulators and the renderer record their arguments and raise :class:`Reached`."""
    seen: list[tuple] = []

    def stub(*args, **kwargs):
        seen.append((args, kwargs))
        raise Reached

    monkeypatch.setattr(sim_cli, "simulate_vision", stub)
    monkeypatch.setattr("epihome.world.room.RoomWorld", stub)
    return seen


def one_line_error(res) -> str:
    assert res.exit_code == 2, (res.exit_code, res.output)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("epihome: error: "), res.stderr
    return lines[0]


def test_simulate_points_gives_the_mount_to_the_camera_and_the_controller(calls, tmp_path):
    r = CliRunner().invoke(app, ["simulate", START, "--camera-pitch-deg", "6",
                                 "--camera-roll-deg", "-1.5", "--out", str(tmp_path)])  # fmt: skip
    assert isinstance(r.exception, Reached), r.output
    vis = calls[0][0][3]
    assert vis.camera.mount == Mount(6.0, -1.5) and vis.ctrl_camera.mount == Mount(6.0, -1.5)
    calls.clear()
    r = CliRunner().invoke(app, ["simulate", START, "--camera-pitch-deg", "6", "--ctrl-no-mount",
                                 "--out", str(tmp_path)])  # fmt: skip
    vis = calls[0][0][3]
    assert vis.camera.mount == Mount(6.0) and vis.ctrl_camera.mount is None


def test_simulate_images_renders_the_mount_and_the_oscillation(calls, tmp_path):
    argv = ["simulate", "--vision", "images", START, "--camera-pitch-deg", "10"]
    r = CliRunner().invoke(app, [*argv, "--pitch-oscillation", "1.5,1", "--out", str(tmp_path)])
    assert isinstance(r.exception, Reached), r.output
    (cam,), kw = calls[0]
    assert cam.mount == Mount(10.0)
    osc = kw["oscillation"]
    assert (osc.amplitude_deg, osc.frequency_hz) == (1.5, 1.0)


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["--camera-pitch-deg", "90"], ["--camera-pitch-deg", "'90'", "> -90 and < 90"]),
        (["--camera-roll-deg", "down"], ["--camera-roll-deg", "'down'", "e.g. --camera-roll"]),
        (["--camera-pitch-deg", "nan"], ["--camera-pitch-deg", "'nan'"]),
        (["--vision", "images", "--pitch-oscillation", "1.5"], ["AMP_DEG,FREQ_HZ"]),
        (
            ["--vision", "images", "--pitch-oscillation", "-1,1"],
            ["amplitude_deg must be", "got the text '-1'"],
        ),
        (["--pitch-oscillation", "1.5,1"], ["--pitch-oscillation", "--vision images"]),
        (["--truth", "--camera-pitch-deg", "5"], ["--camera-pitch-deg", "drop --truth"]),
    ],
)
def test_bad_mount_flags_are_one_line_errors(calls, tmp_path, argv, words):
    line = one_line_error(
        CliRunner().invoke(app, ["simulate", START, *argv, "--out", str(tmp_path)])
    )
    for w in words:
        assert w in line, (w, line)
    assert not calls


COMMANDS = [["replay", "x", "--target", "t.png"], ["pose", "a", "b"],
            ["node", "--target", "t.png"], ["sim-robot", START]]  # fmt: skip


@pytest.mark.parametrize("command", COMMANDS)
def test_the_commands_that_take_a_camera_take_its_mount(command):
    res = CliRunner().invoke(app, [command[0], "--help"])
    assert "--camera-pitch-deg" in res.output and "--camera-roll-deg" in res.output
    line = one_line_error(CliRunner().invoke(app, [*command, "--camera-pitch-deg", "-91"]))
    assert "--camera-pitch-deg '-91'" in line


# ---------------------------------------------------------------- ROS parameters and the node
def _params(tmp_path, body: str):  # noqa: ANN202
    from epihome.ros.params import configs_from_params, read_params

    p = tmp_path / "params.yaml"
    p.write_text("epihome:\n  ros__parameters:\n" + body)
    return configs_from_params(read_params(p))


def test_the_params_file_sets_the_mount(tmp_path):
    from epihome.ros.node import NodeConfig

    _, _, node = _params(tmp_path, "    camera_pitch_deg: 6\n    camera_roll_deg: -0.5\n")
    assert node == {"camera_pitch_deg": 6.0, "camera_roll_deg": -0.5}
    assert NodeConfig(**node).mount == Mount(6.0, -0.5)
    assert NodeConfig().mount is None


@pytest.mark.parametrize(
    ("body", "match"),
    [
        ("    camera_pitch_deg: 95\n",
         r"camera_pitch_deg must be a number \(deg\) > -90 and < 90, got 95; e.g. 6"),
        ("    camera_roll_deg: level\n", r"camera_roll_deg must be .* got the text 'level'"),
        ("    camera_pitch_deg: .nan\n", r"camera_pitch_deg must be .* got nan"),
        ("    camera_pitch_deg: true\n", r"camera_pitch_deg must be .* got a boolean"),
    ],
)  # fmt: skip
def test_a_bad_mount_parameter_is_refused_by_name(tmp_path, body, match):
    with pytest.raises(InvalidParameterError, match=match):
        _params(tmp_path, body)


@pytest.fixture
def peer(monkeypatch):
    from epihome.ros.dds import RosPeer

    monkeypatch.setenv("CYCLONEDDS_URI", loopback_xml())
    with RosPeer(0) as p:
        yield p


def test_the_node_puts_its_mount_on_every_camera_model(peer):
    import numpy as np

    from epihome.ros import msgs
    from epihome.ros.node import HomingNode, NodeConfig

    target = np.zeros((480, 640, 3), np.uint8)
    cfg = NodeConfig(camera_pitch_deg=6.0)
    cam = PinholeCamera.from_intrinsics(320, 240, 319.5, 239.5, 640, 480, origin_px=(0, 0))
    node = HomingNode(peer, cfg, target, cam)  # the --camera-info YAML's model
    assert node._camera.mount == Mount(6.0)
    node = HomingNode(peer, cfg, target)  # the camera_info topic's model
    info = msgs.CameraInfo(width=640, height=480, k=[320, 0, 319.5, 0, 240, 239.5, 0, 0, 1],
                           d=[0.0] * 5, distortion_model="plumb_bob")  # fmt: skip
    node._on_camera_info(info)
    assert node._camera.mount == Mount(6.0) and node._camera.fx == 320
    with pytest.raises(InvalidParameterError, match="give the mount once"):
        HomingNode(peer, cfg, target, cam.with_mount(Mount(3.0)))
    level = HomingNode(peer, NodeConfig(), target, cam)
    assert level._camera.mount is None
    assert math.isclose(Mount(6.0).R[1, 2], math.sin(math.radians(6.0)))


def test_simulate_calibrate_mount_reads_the_mount_into_the_summary(tmp_path):
    """A real run: the rendered camera pitched 8 deg, the controller told nothing; the 20 deg
    turn in place reads the mount into summary.json, and homing starts after it."""
    import json

    r = CliRunner().invoke(app, ["simulate", "--vision", "images", START, "--resolution",
                                 "320x240", "--camera-pitch-deg", "8", "--calibrate-mount",
                                 "--duration", "7", "--out", str(tmp_path)])  # fmt: skip
    assert r.exit_code == 0, r.output
    s = json.loads((tmp_path / "summary.json").read_text())
    m = s["mount_calibration"]
    assert m["accepted"] and m["refused"] == "" and m["n_frames"] >= 10
    assert m["pitch_deg"] == pytest.approx(8.0, abs=0.2)
    assert m["roll_deg"] == pytest.approx(0.0, abs=0.2)
    assert s["mount_given"] is False


def test_calibrate_mount_is_for_the_image_loop(calls, tmp_path):
    line = one_line_error(CliRunner().invoke(
        app, ["simulate", START, "--calibrate-mount", "--out", str(tmp_path)]
    ))  # fmt: skip
    assert "--calibrate-mount" in line and "--vision images" in line
