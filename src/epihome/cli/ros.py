"""``epihome node`` and ``epihome sim-robot``: ROS 2 on the wire through Cyclone DDS.

No math here: the node is :class:`~epihome.ros.node.HomingNode`, the robot
:class:`~epihome.ros.sim_robot.SimRobot`; this module parses, checks and wires them.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import click

from epihome.cli.app import (
    FiniteFloat,
    app,
    camera_options,
    check_out_dir,
    check_record_file,
    fail,
    gain_options,
    given,
    mount_of,
    mount_options,
    parse_triple,
    read_rgb,
    warn_if_not_certified,
)
from epihome.errors import EpihomeError
from epihome.ros.dds import DOMAIN_ID_MAX

LOOPBACK_HELP = (
    "Restrict Cyclone DDS to this machine (interface lo, no multicast, peer 127.0.0.1), unless "
    "CYCLONEDDS_URI is already set."
)


def _domain_id_option() -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """``--domain-id`` of ``node`` and ``sim-robot`` (None: ``ROS_DOMAIN_ID`` or 0)."""
    return click.option("--domain-id", type=click.IntRange(0, DOMAIN_ID_MAX), default=None,
                        help="ROS 2 domain id [ROS_DOMAIN_ID or 0].")  # fmt: skip


def _use_loopback() -> None:
    from epihome.ros.dds import loopback_xml

    os.environ.setdefault("CYCLONEDDS_URI", loopback_xml())


def _signals(stop: threading.Event) -> None:
    def handler(signum: int, frame: Any) -> None:
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def _open_recorder(path: Path | None, camera: Any = None) -> Any:
    """``--record``: an MCAP recorder (its folder made), or None."""
    path = check_record_file(path)
    if path is None:
        return None
    from epihome.io.mcap_log import McapRecorder

    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        return McapRecorder(path, camera=camera)
    except EpihomeError as exc:
        fail(str(exc))


@contextlib.contextmanager
def _closing(recorder: Any) -> Iterator[None]:
    try:
        yield
    finally:
        if recorder is not None:
            recorder.close()


@app.command("node")
@click.option("--target", "target", type=click.Path(path_type=Path),
              help="The target image (taken at the goal pose).")  # fmt: skip
@click.option(
    "--camera-info",
    type=click.Path(path_type=Path),
    help="camera_info YAML (camera_calibration's); overrides the camera_info topic.",
)
@mount_options("[the --params file's camera_pitch_deg / camera_roll_deg, else 0] ")
@click.option(
    "--params",
    type=click.Path(path_type=Path),
    help="ROS 2 parameters YAML: 'epihome: {ros__parameters: {...}}'.",
)
@gain_options(defaults=False)
@click.option("--limits", default=None, metavar="p3dx|none|V,W,A,ALPHA",
              help="Command limits (m/s, deg/s, m/s^2, deg/s^2) [p3dx].")  # fmt: skip
@click.option("--deadband", default=None, metavar="V_MIN,OMEGA_MIN_DEG",
              help="The base does not move below these (m/s, deg/s): the minimum-speed "
              "strategy near the goal [the --params file's deadband, else none].")  # fmt: skip
@_domain_id_option()
@click.option("--duration", type=FiniteFloat(min=0, min_open=True), default=None,
              help="Stop after this long (s) [until SIGINT/SIGTERM].")  # fmt: skip
@click.option("--stamped", is_flag=True, help="Publish geometry_msgs/TwistStamped on cmd_vel.")
@click.option("--compressed", is_flag=True,
              help="Subscribe /camera/image_raw/compressed (jpeg, png).")  # fmt: skip
@click.option("--remap", multiple=True, metavar="FROM:=TO", help="Rename a topic (repeatable).")
@click.option("--capture-target", is_flag=True,
              help="The first image (or the first after std_msgs/Empty on "
              "/epihome/capture_target) becomes the target.")  # fmt: skip
@click.option("--debug-image", is_flag=True, help="Publish /epihome/debug_image (tracks drawn).")
@click.option("--search", is_flag=True,
              help="Turn in place to find the target when it is not in view, and retry a "
              "failed attempt (back off, search, re-initialize; at most 3).")  # fmt: skip
@click.option("--loopback", is_flag=True, help=LOOPBACK_HELP)
@click.option("--record", type=click.Path(path_type=Path), default=None,
              help="Also log every frame to an MCAP file for Foxglove.")  # fmt: skip
@click.pass_context
def node(
    ctx: click.Context, target: Path | None, camera_info: Path | None,
    camera_pitch_deg: float, camera_roll_deg: float, params: Path | None,
    k_rho: float | None, k_phi: float | None, k_alpha: float | None, limits: str | None,
    domain_id: int | None, duration: float | None, stamped: bool, compressed: bool,
    remap: tuple[str, ...], capture_target: bool, debug_image: bool, search: bool,
    loopback: bool, record: Path | None, deadband: str | None,
) -> None:  # fmt: skip
    """Run the image controller as a ROS 2 node (cmd_vel out, camera images in)."""
    from epihome.perception.camera import load_camera_info_yaml
    from epihome.ros.dds import Remaps, RosPeer
    from epihome.ros.node import HomingNode, NodeConfig
    from epihome.ros.params import configs_from_params, parse_limits, read_params, with_deadband

    if target is None and not capture_target:
        fail("give the goal image with --target IMG, or --capture-target to take it live")
    if target is not None and capture_target:
        fail("--target and --capture-target exclude each other: drop one")
    try:
        flat = read_params(params) if params is not None else {}
        gains = {"k_rho": k_rho, "k_phi": k_phi, "k_alpha": k_alpha}
        homing, image, node_kw = configs_from_params(flat, gains)
        if "image.replenish_wait" not in flat:  # the node's default: never wait in real time
            image = replace(image, replenish_wait=False)
        if given(ctx, "limits"):
            homing = replace(homing, limits=parse_limits(limits))
        if deadband is not None:
            homing = with_deadband(homing, deadband, "--deadband")
        elif given(ctx, "limits") and "deadband" in flat:  # --limits replaced the file's
            homing = with_deadband(homing, flat["deadband"], "deadband")
        remaps = Remaps(remap)
        camera = load_camera_info_yaml(camera_info) if camera_info is not None else None
        node_kw.update(
            {
                k: True
                for k, v in (
                    ("stamped", stamped),
                    ("compressed", compressed),
                    ("capture_target", capture_target),
                    ("debug_image", debug_image),
                    ("search", search),
                )
                if v
            }
        )
        for name, value in (("camera_pitch_deg", camera_pitch_deg),
                            ("camera_roll_deg", camera_roll_deg)):  # fmt: skip
            if given(ctx, name):
                node_kw[name] = value
        config = NodeConfig(homing=homing, image=image, **node_kw)  # fmt: skip
    except EpihomeError as exc:
        fail(str(exc))
    observer = homing.observer if isinstance(homing.observer, str) else None
    warn_if_not_certified(homing.gains, observer)
    rgb = read_rgb(target) if target is not None else None
    recorder = _open_recorder(record, camera)
    if loopback:
        _use_loopback()
    stop = threading.Event()
    _signals(stop)
    with RosPeer(domain_id, remaps) as peer, _closing(recorder):
        n = HomingNode(peer, config, rgb, camera, recorder=recorder)
        n.start()
        click.echo(f"epihome node: domain {peer.domain_id}, {remaps!r}; Ctrl-C stops the robot",
                   err=True)  # fmt: skip
        t0 = time.monotonic()
        last = ""
        try:
            while not stop.wait(0.1):
                s = n.stats
                if s.last_status != last:
                    last = s.last_status
                    click.echo(f"[epihome] {s.last_status}: {s.last_message}", err=True)
                if duration is not None and time.monotonic() - t0 >= duration:
                    break
        finally:
            n.stop(why="SIGINT/SIGTERM" if stop.is_set() else "duration reached")
        s = n.stats
        click.echo(
            f"epihome node: stopped; {s.frames_received} frames received, {s.frames_dropped} "
            f"dropped, {s.commands_sent} commands sent ({s.zero_commands_sent} zero)",
            err=True,
        )
        if n.record_error:
            click.echo(f"epihome node: {n.record_error}", err=True)


@app.command("sim-robot")
@click.option("--start", required=True, help="Start pose X,Z,PHI_DEG (m, m, deg).")
@click.option("--rate", type=FiniteFloat(min=0, min_open=True, max=200), default=12.0,
              show_default=True, help="Frame rate (Hz).")  # fmt: skip
@camera_options(None, "Focal length on the 6 x 6 mm sensor (mm), as capture-target's.")
@click.option("--distortion", default=None, metavar="K1,K2,P1,P2,K3",
              help="plumb_bob distortion of the lens (stated in camera_info).")  # fmt: skip
@mount_options("The rendered camera: ")
@_domain_id_option()
@click.option("--duration", type=FiniteFloat(min=0, min_open=True), default=120.0,
              show_default=True, help="Run time (s).")  # fmt: skip
@click.option("--out", type=click.Path(path_type=Path), default=None,
              help="Folder for trajectory.csv and summary.json.")  # fmt: skip
@click.option("--loopback", is_flag=True, help=LOOPBACK_HELP)
@click.option("--record", type=click.Path(path_type=Path), default=None,
              help="Also log the images, the true pose and the commands received to an MCAP "
              "file for Foxglove.")  # fmt: skip
@click.option("--deadband", default=None, metavar="V_MIN,OMEGA_MIN_DEG[,BREAKAWAY]",
              help="A base that does not move below V_MIN m/s and OMEGA_MIN_DEG deg/s, and "
              "needs BREAKAWAY (>= 1) times them from rest [an ideal base].")  # fmt: skip
@click.option("--image-delay", type=FiniteFloat(min=0, max=2), default=0.0, show_default=True,
              help="The camera's latency (s): images are published this long after they are "
              "taken, stamped when taken (rounded up to the frame period).")  # fmt: skip
@click.option("--occluder", default=None, metavar="T0,SWEEP_S,WIDTH_PX",
              help="A dark band WIDTH_PX wide sweeps the images from left to right in SWEEP_S "
              "seconds, from T0 s after the start.")  # fmt: skip
def sim_robot(
    start: str, rate: float, resolution: tuple[int, int], lens_mm: float,
    distortion: str | None, camera_pitch_deg: float, camera_roll_deg: float,
    domain_id: int | None, duration: float, out: Path | None, loopback: bool,
    record: Path | None, deadband: str | None, image_delay: float, occluder: str | None,
) -> None:  # fmt: skip
    """The rendered room as a ROS 2 robot: camera out, cmd_vel in, in real time.

    A pitched or rolled camera (--camera-pitch-deg, --camera-roll-deg) is not in camera_info
    (as on a real robot): give the node the same angles (its camera_pitch_deg and
    camera_roll_deg parameters)."""

    from epihome.control.limits import parse_deadband
    from epihome.perception.lens import Distortion
    from epihome.robot.base import BaseModel
    from epihome.ros.dds import RosPeer
    from epihome.ros.sim_robot import SimRobot, SimRobotConfig
    from epihome.world.room import RoomWorld, world_camera

    x, z, phi_deg = parse_triple(start, "--start")
    out_dir = check_out_dir(out) if out is not None else None
    try:
        cam = world_camera(resolution, lens_mm, mount_of(camera_pitch_deg, camera_roll_deg))
        published = cam
        if distortion is not None:
            coeffs = [float(c) for c in distortion.split(",")]
            published = replace(cam, distortion=Distortion("plumb_bob", coeffs))
            published.check_plausible()  # the lens its images are rendered through
        base = BaseModel(*parse_deadband(deadband)) if deadband is not None else BaseModel()
    except EpihomeError as exc:
        fail(f"--deadband: {exc}")
    faults = None
    if occluder is not None:
        from epihome.sim.faults import Faults

        t0, sweep, width = parse_triple(occluder, "--occluder", "T0,SWEEP_S,WIDTH_PX")
        try:
            faults = Faults(occluder=(t0, sweep, int(width)))
        except EpihomeError as exc:
            fail(f"--occluder {occluder!r}: {exc}")
    try:
        config = SimRobotConfig(start=(x, z, math.radians(phi_deg)), rate_hz=rate, base=base,
                                image_delay_s=image_delay, faults=faults)  # fmt: skip
    except EpihomeError as exc:  # first: it is a ValueError too
        fail(str(exc) if distortion is None else f"--distortion {distortion!r}: {exc}")
    except ValueError:
        fail(f"--distortion {distortion!r}: expected K1,K2,P1,P2,K3 (numbers)")
    if loopback:
        _use_loopback()
    stop = threading.Event()
    _signals(stop)
    recorder = _open_recorder(record, published)
    with RoomWorld(cam) as world, RosPeer(domain_id) as peer, _closing(recorder):
        robot = SimRobot(peer, world, published, config, recorder=recorder)
        click.echo(f"epihome sim-robot: domain {peer.domain_id}, {rate:g} Hz, {duration:g} s",
                   err=True)  # fmt: skip
        result = robot.run(duration, stop)
        if robot.record_error:
            click.echo(f"epihome sim-robot: {robot.record_error}", err=True)
    summary = result.summary()
    if out_dir is not None:
        result.write(out_dir)
    click.echo(
        f"epihome sim-robot: {summary['frames_published']} frames, "
        f"{summary['commands_received']} commands; final error "
        f"{100 * summary['final_position_error_m']:.1f} cm, "
        f"{summary['final_heading_error_deg']:+.2f} deg"
        + (f"; {out_dir}" if out_dir is not None else ""), err=True,
    )  # fmt: skip
    sys.stdout.flush()
