"""Issue #23: what a robot's own data can do to it (camera models and image headers).

Each case is one that the previous code accepted: a camera model no lens has (it drove the
robot away at full speed, or reported "arrived" 1.4 m from the goal), and a PNG whose header
promises 20000 x 20000 px (it blinded the node for 5.5 s while it decoded).
"""

from __future__ import annotations

import dataclasses
import struct
import zlib

import cv2
import numpy as np
import pytest

from epihome.cli import main
from epihome.errors import InvalidParameterError
from epihome.perception.camera import PinholeCamera, load_camera_info_yaml
from epihome.perception.lens import Distortion
from epihome.ros import msgs
from epihome.ros.images import compressed_to_array, header_size
from epihome.world.room import world_camera

# the world camera: 640 x 480, fx = 320 px (3 mm on the 6 mm sensor), 45 deg half field of view
CAM = world_camera()
K_WORLD = [CAM.fx, 0.0, CAM.cx, 0.0, CAM.fy, CAM.cy, 0.0, 0.0, 1.0]
#: a strong but real barrel lens on that camera (monotonic for every radius: the derivative
#: 1 - 0.75 r^2 + 0.4 r^4 of r (1 - 0.25 r^2 + 0.08 r^4) has no real root)
BARREL = (-0.25, 0.08, 0.0, 0.0, 0.0)


def _info(K=K_WORLD, D=(0.0,) * 5, model="plumb_bob", w=640, h=480) -> PinholeCamera:  # noqa: ANN001
    return PinholeCamera.from_camera_info(K, D, model, w, h)


def _k(fx=CAM.fx, fy=CAM.fy, cx=CAM.cx, cy=CAM.cy, s=0.0) -> list[float]:  # noqa: ANN001
    return [fx, s, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]


# ---------------------------------------------------------------- camera models
@pytest.mark.parametrize(
    "camera",
    [
        CAM,
        PinholeCamera.reference(),
        dataclasses.replace(CAM, distortion=Distortion("plumb_bob", BARREL)),
        # a fisheye calibration's order of magnitude; its corners 81 deg off the axis
        dataclasses.replace(CAM, distortion=Distortion("equidistant", (-0.01, 0.002, 0, 0))),
        # a telephoto: 1.5 deg half field of view
        PinholeCamera.from_intrinsics(12000.0, 12000.0, 320.0, 240.0, 640, 480),
    ],
    ids=["world", "reference", "barrel", "fisheye", "telephoto"],
)
def test_real_camera_models_pass_the_plausibility_check(camera):
    assert camera.check_plausible() is camera


@pytest.mark.parametrize(
    "K,D,match",
    [
        (_k(fx=1e-300, fy=1e-300), (0.0,) * 5, r"fx = 1e-300 px gives a half field of view of 90"),
        (_k(fx=1e9, fy=1e9), (0.0,) * 5, r"half field of view of 1\.83e-05 deg"),
        (_k(fy=CAM.fx * 3), (0.0,) * 5, r"fy / fx = 3 "),
        (_k(cx=1e9), (0.0,) * 5, r"principal point \(1e\+09, 239\.5\) px is outside the image"),
        (_k(s=1e6), (0.0,) * 5, r"skew = 1e\+06 px is more than 0\.1 fx = 32 px"),
        (K_WORLD, (1e6,) * 5, r"cannot be inverted|not monotonic"),
        (K_WORLD, (5.0,) * 5, r"cannot be inverted|not monotonic"),
        (K_WORLD, (1e6, 0, 0, 0, 0), r"scales normalized radii by 0\.00813 to 0\.126"),
        # r - 0.25 r^3 folds at r^2 = 4/3, inside this camera's corners (r = 1.41)
        (K_WORLD, (-0.25, 0, 0, 0, 0), r"plumb_bob distortion .* cannot be inverted at \d+ of"),
    ],
    ids=["fx-tiny", "fx-huge", "fy-fx", "cx", "skew", "D-1e6", "D-5", "k1-1e6", "k1-fold"],
)
def test_implausible_camera_info_is_refused_with_the_reason(K, D, match):
    with pytest.raises(InvalidParameterError, match="implausible camera model") as err:
        _info(K, D)
    assert err.match(match)
    assert "Recalibrate" in str(err.value)


def test_every_failed_condition_is_named_at_once():
    with pytest.raises(InvalidParameterError) as err:
        _info(_k(cx=-5e3, s=900.0))
    assert "principal point" in str(err.value) and "skew" in str(err.value)


def test_the_check_can_be_left_out_for_a_deliberately_wrong_model():
    # experiments hand a controller a wrong K on purpose: the constructor allows it
    cam = PinholeCamera.from_camera_info(_k(s=1e6), (0.0,) * 5, "plumb_bob", 640, 480, check=False)
    assert cam.skew == 1e6


def test_a_yaml_camera_model_is_checked(tmp_path):
    p = tmp_path / "cam.yaml"
    p.write_text(
        "image_width: 640\nimage_height: 480\n"
        f"camera_matrix: {{rows: 3, cols: 3, data: {_k(s=1e6)}}}\n"
        "distortion_model: plumb_bob\n"
        "distortion_coefficients: {rows: 1, cols: 5, data: [0, 0, 0, 0, 0]}\n"
    )
    with pytest.raises(InvalidParameterError, match=r"cam\.yaml: implausible camera model.*skew"):
        load_camera_info_yaml(p)


def _error(args: list[str], capsys) -> str:  # noqa: ANN001
    """The one error line of a CLI run that must fail (exit 2)."""
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err and err[-1].startswith("epihome: error:") and "Traceback" not in "".join(err)
    return err[-1]


def test_the_pose_cli_refuses_an_implausible_focal_length(tmp_path, capsys):
    img = np.random.default_rng(0).integers(0, 255, (120, 160), np.uint8)
    for name in ("a.png", "b.png"):
        cv2.imwrite(str(tmp_path / name), img)
    args = ["pose", str(tmp_path / "a.png"), str(tmp_path / "b.png"),
            "--fx", "1e-300", "--fy", "1e-300", "--cx", "80", "--cy", "60"]  # fmt: skip
    assert "half field of view" in _error(args, capsys)


def test_sim_robot_refuses_a_lens_that_folds(capsys):
    args = ["sim-robot", "--start", "0,-1,0", "--distortion", "5,5,5,5,5", "--duration", "1"]
    assert "implausible camera model" in _error(args, capsys)


# ---------------------------------------------------------------- image headers
def _png_header(w: int, h: int) -> bytes:
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)
    chunk = struct.pack(">I", len(ihdr)) + b"IHDR" + ihdr
    return b"\x89PNG\r\n\x1a\n" + chunk + struct.pack(">I", zlib.crc32(chunk[4:]))


def png_bomb(w: int, h: int) -> bytes:
    """A real, valid grey PNG of ``w x h`` zeros: a few hundred kB that decode to ``w h`` B."""
    z = zlib.compressobj(9)
    row = b"\x00" * (w + 1)  # filter byte, then the pixels
    data = b"".join(z.compress(row) for _ in range(h)) + z.flush()
    idat = (
        struct.pack(">I", len(data))
        + b"IDAT"
        + data
        + struct.pack(">I", zlib.crc32(b"IDAT" + data))
    )
    iend = struct.pack(">I", 0) + b"IEND" + struct.pack(">I", zlib.crc32(b"IEND"))
    return _png_header(w, h) + idat + iend


@pytest.mark.parametrize("ext", [".png", ".jpg"])
def test_the_header_gives_the_size_that_decoding_gives(ext):
    for w, h in ((640, 480), (17, 3001), (4000, 1)):
        img = np.random.default_rng(w).integers(0, 255, (h, w, 3), np.uint8)
        ok, buf = cv2.imencode(ext, img)
        assert ok
        assert header_size(buf) == (w, h) == cv2.imdecode(buf, cv2.IMREAD_UNCHANGED).shape[1::-1]


def test_a_jpeg_with_metadata_before_the_frame_header_is_read():
    ok, buf = cv2.imencode(".jpg", np.zeros((48, 64), np.uint8))
    b = buf.tobytes()
    app = b"\xff\xe1" + struct.pack(">H", 2 + 5000) + b"Exif\x00" + b"\x00" * 4995  # APP1
    assert header_size(b[:2] + app + b[2:]) == (64, 48)


def test_a_decompression_bomb_is_refused_before_it_is_decoded(monkeypatch):
    bomb = png_bomb(20000, 20000)
    assert len(bomb) < 1_000_000  # 400 MB of pixels in under 1 MB
    msg = msgs.CompressedImage(format="png", data=bomb)

    def no_decoding(*args: object) -> None:
        raise AssertionError("cv2.imdecode was called")

    monkeypatch.setattr(cv2, "imdecode", no_decoding)
    with pytest.raises(InvalidParameterError, match=r"20000x20000 px by its header, the camera"):
        compressed_to_array(msg, (640, 480))
    with pytest.raises(InvalidParameterError, match=r"more than 16,777,216 pixels"):
        compressed_to_array(msg)  # no camera model yet: the size cap alone


@pytest.mark.parametrize(
    "data,match",
    [
        (b"GIF89a....", "neither PNG nor JPEG"),
        (b"\x89PNG\r\n\x1a\n\x00\x00", "without an IHDR"),
        (b"\xff\xd8\xff\xe0\x00\x10JFIF", "without a readable frame header"),
        (b"", "neither PNG nor JPEG"),
    ],
)
def test_a_header_that_cannot_be_read_is_named(data, match):
    with pytest.raises(InvalidParameterError, match=match):
        compressed_to_array(msgs.CompressedImage(format="png", data=data), (640, 480))


# ---------------------------------------------------------------- parameters (item 6)
def _params(tmp_path, body: str):  # noqa: ANN202
    from epihome.ros.params import configs_from_params, read_params

    p = tmp_path / "params.yaml"
    p.write_text("epihome:\n  ros__parameters:\n" + body)
    return configs_from_params(read_params(p))


@pytest.mark.parametrize(
    "body,match",
    [
        (
            "    k_rho: fast\n",
            r"k_rho must be a number \(1/s\) > 0 and <= 1000 \(MAX_GAIN\), "
            r"got the text 'fast'",
        ),
        ("    k_rho: true\n", r"k_rho must be a number \(1/s\) > 0 .*, got a boolean True"),
        ('    stamped: "yes"\n', r"stamped must be true or false, got the text 'yes'"),
        ("    watchdog_s: 0\n", r"watchdog_s must be a number \(s\) > 0, got 0"),
        ("    homing:\n      observer: bogus\n", r"homing.observer must be one of none, paper"),
        ("    homing:\n      state_filter: 1\n", r"homing.state_filter must be true or false"),
        ("    image:\n      max_tracks: many\n", r"image.max_tracks must be a whole number"),
    ],
)
def test_a_parameter_of_the_wrong_kind_is_refused_by_name(tmp_path, body, match):
    with pytest.raises(InvalidParameterError, match=match):
        _params(tmp_path, body)


def test_a_yaml_number_without_a_dot_is_the_number(tmp_path):
    # PyYAML reads 1e9 as the string '1e9' (YAML 1.1): it is the number 1e9
    homing, image, node = _params(tmp_path, "    k_rho: 2e-1\n    homing:\n      max_gap_s: 1e1\n")
    assert homing.gains.k_rho == 0.2 and homing.max_gap_s == 10.0


def test_the_library_refuses_a_boolean_gain_and_an_unknown_observer():
    from epihome.control.law import Gains
    from epihome.pipeline.homing import HomingConfig

    with pytest.raises(InvalidParameterError, match="k_rho must be a number .*, got a boolean"):
        Gains(True, 0.1, 0.2)
    with pytest.raises(InvalidParameterError, match="observer must be one of none, paper, lsq"):
        HomingConfig(observer="bogus")
    from epihome.pipeline.image_homing import ImageConfig

    with pytest.raises(InvalidParameterError, match="max_gap_s must be a number .*, got a bool"):
        HomingConfig(max_gap_s=True)
    refused = "max_tracks must be a whole number >= 1, got a boolean"
    with pytest.raises(InvalidParameterError, match=refused):
        ImageConfig(max_tracks=True)


# (config class, field, a value it refuses, the parameters-file key, a CLI command and flag)
ONE_CHECK = [
    ("Gains", "k_rho", 1e308, "k_rho", ["certify"], "--k-rho"),
    ("Gains", "k_alpha", 0.0, "k_alpha", ["certify"], "--k-alpha"),
    ("HomingConfig", "max_gap_s", -1.0, "homing.max_gap_s", ["replay", "S", "--target", "T"],
     "--max-gap-s"),
    ("HomingConfig", "threshold_px", 0.0, "homing.threshold_px", ["simulate", "--start=1,-4,0"],
     "--threshold-px"),
    ("SimConfig", "dt", 0.0, None, ["simulate", "--start=1,-4,0"], "--dt"),
]  # fmt: skip


def _config_class(name: str) -> type:
    from epihome.control.law import Gains
    from epihome.pipeline.homing import HomingConfig
    from epihome.sim.truth import SimConfig

    return {"Gains": Gains, "HomingConfig": HomingConfig, "SimConfig": SimConfig}[name]


@pytest.mark.parametrize("cls_name,name,value,key,command,flag", ONE_CHECK,
                         ids=[c[1] for c in ONE_CHECK])  # fmt: skip
def test_one_check_refuses_a_value_alike_from_python_yaml_and_the_command_line(
    tmp_path, capsys, cls_name, name, value, key, command, flag
):
    """Issue #23 item 6: the config field's check is the parameters file's and the flag's: the
    same value is refused with the same phrase, from each of the three."""
    import re

    from epihome.checks import field_check

    cls = _config_class(cls_name)
    phrase = field_check(cls, name).describe()
    with pytest.raises(InvalidParameterError, match=re.escape(f"{name} must be {phrase}")):
        cls(**{name: value})
    if key is not None:
        head, _, leaf = key.rpartition(".")
        body = f"    {head}:\n      {leaf}: {value!r}\n" if head else f"    {leaf}: {value!r}\n"
        with pytest.raises(InvalidParameterError, match=re.escape(f"{key} must be {phrase}")):
            _params(tmp_path, body)
    args = [a.replace("S", str(tmp_path)).replace("T", str(tmp_path / "t.png")) for a in command]
    err = _error([*args, flag, repr(value)], capsys)
    assert f"{flag} '{value!r}': expected {phrase}" in err, err


def test_every_flag_that_sets_a_config_field_runs_that_fields_check():
    import click

    from epihome.checks import field_check
    from epihome.cli.app import FieldFloat, app

    expected = {
        ("certify", "--k-rho"): ("Gains", "k_rho"),
        ("simulate", "--k-phi"): ("Gains", "k_phi"),
        ("simulate", "--duration"): ("SimConfig", "duration"),
        ("simulate", "--position-tol"): ("SimConfig", "position_tol_m"),
        ("simulate", "--l-rho"): ("HomingConfig", "L_rho"),
        ("replay", "--k-alpha"): ("Gains", "k_alpha"),
        ("replay", "--camera-offset-m"): ("HomingConfig", "camera_offset_m"),
        ("node", "--k-rho"): ("Gains", "k_rho"),
    }
    for (command, flag), (cls_name, name) in expected.items():
        cmd = app.commands[command]
        param = next(p for p in cmd.params if isinstance(p, click.Option) and flag in p.opts)
        assert isinstance(param.type, FieldFloat), (command, flag)
        assert param.type.check is field_check(_config_class(cls_name), name), (command, flag)


def test_every_scalar_field_of_the_configs_declares_its_check():
    """A new field must say what it accepts, or the file and the flags cannot check it; the
    fields left out are objects with their own checks or take several kinds of value."""
    from epihome.pipeline.image_homing import ImageConfig
    from epihome.ros.node import NodeConfig

    own = {
        "gains",
        "saturation",
        "observer",
        "y_ratio",
        "alpha_star",
        "limits",
        "tracker",
        "grid",
        "topics",
        "homing",
        "image",
        "frame_id",
        "base_frame_id",
        "base",
    }  # fmt: skip  (base: a robot.base.BaseModel, checked there)
    for cls in (*map(_config_class, ("Gains", "HomingConfig", "SimConfig")), ImageConfig,
                NodeConfig):  # fmt: skip
        for f in dataclasses.fields(cls):
            assert f.name in own or "check" in f.metadata, (cls.__name__, f.name)


@pytest.mark.parametrize("command", ["replay", "node"])
def test_gains_without_a_certificate_are_warned_about_in_node_and_replay(tmp_path, command, capsys):
    # k_alpha 0.3 < k_phi + k_rho = 0.52: the local certificate fails; simulate warns, and now
    # so do node and replay, before they need a source or a robot
    args = [command, "--k-rho", "0.12", "--k-phi", "0.4", "--k-alpha", "0.3"]
    if command == "replay":
        args = [command, str(tmp_path / "missing"), "--target", str(tmp_path / "t.png"), *args[1:]]
        cv2.imwrite(str(tmp_path / "t.png"), np.zeros((48, 64, 3), np.uint8))
    else:  # a target that is not there: it ends before any DDS
        args += ["--target", str(tmp_path / "missing.png")]
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "are not proven stable: the local exponential certificate fails" in err, err


@pytest.mark.parametrize(
    "args,match",
    [
        (["simulate", "--start=1e308,1e308,0", "--truth", "--duration", "1"], "MAX_START_M"),
        (["simulate", "--start=-4,-6,-50", "--ctrl-focal-mm", "1e-300", "--duration", "1"],
         "half field of view"),
        (["simulate", "--start=-4,-6,-50", "--k-rho", "1e308", "--truth", "--duration", "1"],
         "MAX_GAIN"),
        (["certify", "--k-rho", "1e308", "--k-phi", "1e308", "--k-alpha", "1e308", "--json"],
         "MAX_GAIN"),
        (["figure", "law-grid", "--half-width", "1e308"], "<= 1e+06"),
    ],
    ids=["far-start", "tiny-focal", "huge-gain", "certify-huge", "half-width"],
)  # fmt: skip
def test_absurd_numbers_end_in_one_line_not_a_traceback_or_nan(args, match, capsys, tmp_path):
    assert match in _error([*args, "--out", str(tmp_path / "o")] if args[0] != "certify"
                           else args, capsys)  # fmt: skip


def test_messages_read_as_sentences(tmp_path, capsys):
    folder = tmp_path / "f"
    folder.mkdir()
    cv2.imwrite(str(folder / "a.png"), np.zeros((48, 64, 3), np.uint8))
    target = str(folder / "a.png")
    err = _error(["replay", str(folder), "--target", target, "--rate", "1",
                  "--target-frame", "0"], capsys)  # fmt: skip
    assert "--target-frame needs --truth" in err
    err = _error(["replay", str(folder), "--target", target, "--rate", "1", "--record",
                  str(tmp_path)], capsys)  # fmt: skip
    assert "e.g. --record run.mcap" in err


@pytest.mark.parametrize("command", ["simulate", "replay", "pose"])
def test_help_shows_no_empty_range(command, capsys):
    capsys.readouterr()
    assert main([command, "--help"]) == 0
    out = capsys.readouterr().out
    assert "x<=None" not in out and "None]" not in out
