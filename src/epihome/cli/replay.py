"""``epihome replay``: the image controller open loop over a recording, against ground truth.

No math here: the source is :func:`epihome.io.sources.open_source`, the run
:func:`epihome.experiments.replay.replay`, the comparison
:func:`epihome.experiments.replay.evaluate`; this module parses, checks and wires them.
"""

from __future__ import annotations

import csv
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import click

from epihome.cli.app import (
    FieldFloat,
    FiniteFloat,
    app,
    check_out_dir,
    check_record_file,
    default_out_dir,
    fail,
    gain_options,
    mount_of,
    mount_options,
    out_dir_option,
    read_rgb,
    refuse_given,
    warn_if_not_certified,
)
from epihome.errors import EpihomeError
from epihome.pipeline.homing import HomingConfig


@app.command("replay")
@click.argument("source", type=click.Path(path_type=Path))
@click.option("--target", "target", type=click.Path(path_type=Path), required=True,
              help="The target image (taken at the goal pose).")  # fmt: skip
@click.option("--fx", type=FiniteFloat(min=0, min_open=True), help="Focal length x (px).")
@click.option("--fy", type=FiniteFloat(min=0, min_open=True), help="Focal length y (px).")
@click.option("--cx", type=FiniteFloat(), help="Principal point x (px, OpenCV: from the corner).")
@click.option("--cy", type=FiniteFloat(), help="Principal point y (px).")
@click.option("--camera-info", type=click.Path(path_type=Path),
              help="camera_info YAML (camera_calibration's).")  # fmt: skip
@mount_options()
@click.option("--image-topic", help="Image topic in a bag or MCAP [the only image topic].")
@click.option("--camera-info-topic", help="camera_info topic in a bag [the only one].")
@click.option("--odom-topic", help="nav_msgs/Odometry topic: the robot's measured motion.")
@click.option("--rate", "rate_hz", type=FiniteFloat(min=0, min_open=True),
              help="Frame rate (Hz) of a folder of images or a video.")  # fmt: skip
@click.option("--times", type=click.Path(path_type=Path),
              help="File of frame stamps (s), one per line (folder or video).")  # fmt: skip
@click.option("--truth", type=click.Path(path_type=Path), help="Ground-truth trajectory file.")
@click.option("--truth-format", type=click.Choice(["kitti", "tum", "csv"]), default=None,
              help="Format of --truth [from the extension: .csv csv, else required].")  # fmt: skip
@click.option("--truth-times", type=click.Path(path_type=Path),
              help="KITTI times.txt for the truth [one pose per frame].")  # fmt: skip
@click.option("--target-frame", type=int, default=None,
              help="The replayed frame whose truth pose is the target [the frame named like "
              "the target image, else the last].")  # fmt: skip
@click.option("--velocities-from", type=click.Choice(["odometry", "truth", "none"]),
              default=None, help="What drives the filter's prediction and the scale observer "
              "[odometry with --odom-topic, else none].")  # fmt: skip
@click.option("--max-gap-s", type=FieldFloat(HomingConfig, "max_gap_s"), default=None,
              help="Largest gap between two frames to accept (s) [2.5 frame periods of the "
              "source, at least 0.5].")  # fmt: skip
@click.option("--camera-offset-m", type=FieldFloat(HomingConfig, "camera_offset_m"),
              default=0.0, show_default=True,
              help="Camera distance ahead of the rotation axis (m).")  # fmt: skip
@gain_options(defaults=False)
@click.option("--params", type=click.Path(path_type=Path),
              help="ROS 2 parameters YAML (as the node's): controller settings.")  # fmt: skip
@out_dir_option()
@click.option("--record", type=click.Path(path_type=Path), default=None,
              help="Also write the run as an MCAP file for Foxglove.")  # fmt: skip
@click.pass_context
def replay_cmd(
    ctx: click.Context, source: Path, target: Path, fx: float | None, fy: float | None,
    cx: float | None, cy: float | None, camera_info: Path | None, camera_pitch_deg: float,
    camera_roll_deg: float, image_topic: str | None,
    camera_info_topic: str | None, odom_topic: str | None, rate_hz: float | None,
    times: Path | None, truth: Path | None, truth_format: str | None, truth_times: Path | None,
    target_frame: int | None, velocities_from: str | None, max_gap_s: float | None,
    camera_offset_m: float,
    k_rho: float | None, k_phi: float | None, k_alpha: float | None, params: Path | None,
    out: Path | None, record: Path | None,
) -> None:  # fmt: skip
    """Run the image controller open loop over recorded images (a ROS 2 or ROS 1 bag, an MCAP
    file, a video or a folder of images); with --truth, compare its estimates with the truth.

    With --camera-pitch-deg / --camera-roll-deg (the rotation of the robot's base_link ->
    camera optical frame transform) the rays are derotated to the robot's level frame.

    Writes frames.csv, summary.json and replay.png to --out."""
    from epihome.experiments.replay import (
        FRAME_COLUMNS,
        GAP_FRAME_PERIODS,
        TRUTH_COLUMNS,
        ReplayConfig,
        evaluate,
        gap_for_rate,
        replay,
        truth_motion,
    )
    from epihome.io import write_json
    from epihome.io.motion import MotionTrack
    from epihome.io.sources import open_source
    from epihome.io.truth import load_times, load_truth
    from epihome.ros.params import configs_from_params, read_params

    intrinsics = (fx, fy, cx, cy)
    if any(v is not None for v in intrinsics) and not all(v is not None for v in intrinsics):
        fail("give all of --fx --fy --cx --cy, or none (then --camera-info or the bag's)")
    if camera_info is not None:
        refuse_given(ctx, ("fx", "fy", "cx", "cy"), "--camera-info gives the intrinsics")
    if truth is None:
        refuse_given(ctx, ("truth_format", "truth_times", "target_frame"), "needs --truth")
        if velocities_from == "truth":
            fail("--velocities-from truth needs --truth FILE")
    if velocities_from == "odometry" and odom_topic is None:
        fail("--velocities-from odometry needs --odom-topic TOPIC (nav_msgs/Odometry)")
    mode = velocities_from or ("odometry" if odom_topic is not None else "none")
    out_dir = check_out_dir(out) if out is not None else default_out_dir()
    record_path = check_record_file(record)
    rgb = read_rgb(target)
    try:
        flat = read_params(params) if params is not None else {}
        homing, image, _ = configs_from_params(
            flat, {"k_rho": k_rho, "k_phi": k_phi, "k_alpha": k_alpha}
        )
        homing = replace(homing, camera_offset_m=camera_offset_m)
        warn_if_not_certified(
            homing.gains, homing.observer if isinstance(homing.observer, str) else None
        )
        traj = None
        if truth is not None:
            fmt = truth_format or ("csv" if truth.suffix.lower() == ".csv" else None)
            if fmt is None:
                fail(f"--truth {str(truth)!r}: say its format with --truth-format kitti|tum|csv")
            stamps = load_times(truth_times) if truth_times is not None else None
            traj = load_truth(truth, fmt, times=stamps)
        src = open_source(
            source, image_topic=image_topic, camera_info_topic=camera_info_topic,
            odom_topic=odom_topic, rate_hz=rate_hz, times=times,
        )  # fmt: skip
    except (EpihomeError, OSError) as exc:
        fail(str(exc))
    with src:
        n_frames = src.count if isinstance(getattr(src, "count", None), int) else None
        if traj is not None and traj.t_s is None and n_frames is not None and len(traj) < n_frames:
            fail(
                f"--truth {str(truth)!r} has {len(traj)} poses for {n_frames} frames and no "
                "timestamps: give one pose per frame, or --truth-times"
            )
        camera = _camera(src, intrinsics, camera_info).with_mount(
            mount_of(camera_pitch_deg, camera_roll_deg)
        )
        motion = motion_of = None
        if mode == "odometry":
            odo = src.odometry
            if odo is None or len(odo) < 1:
                fail(f"{source}: no odometry on {odom_topic!r}")
            motion = MotionTrack(odo.t_s, odo.v_m_s, odo.omega_rad_s, f"odometry {odom_topic}")
        elif mode == "truth":
            assert traj is not None
            motion_of = truth_motion(traj, camera_offset_m)
        if max_gap_s is not None:
            gap_how = "--max-gap-s"
        elif "homing.max_gap_s" in flat:
            max_gap_s, gap_how = homing.max_gap_s, "--params"
        else:
            max_gap_s = gap_for_rate(src.rate_hz, homing.max_gap_s)
            gap_how = (
                f"{GAP_FRAME_PERIODS:g} frame periods at the source's {src.rate_hz:.4g} Hz, at "
                f"least {homing.max_gap_s:g} s; --max-gap-s to set"
                if src.rate_hz is not None
                else "the source states no rate; --max-gap-s to set"
            )
        try:
            homing = replace(homing, max_gap_s=max_gap_s)
        except EpihomeError as exc:
            fail(str(exc))
        click.echo(
            f"epihome replay: {src.describe()}; motion: {mode}; max_gap_s {max_gap_s:.4g} s "
            f"({gap_how})",
            err=True,
        )
        recorder = None
        try:
            if record_path is not None:
                from epihome.io.mcap_log import McapRecorder

                record_path.parent.mkdir(parents=True, exist_ok=True)
                recorder = McapRecorder(record_path, camera=camera)
            result = replay(
                src, rgb, camera, ReplayConfig(homing=homing, image=image), motion=motion,
                motion_of=motion_of, on_frame=_recording(recorder),
            )  # fmt: skip
            if traj is not None:
                evaluate(result, traj, target_frame, target.name)
                if recorder is not None and result.truth_pose is not None:
                    for t, pose in zip(result.t_s, result.truth_pose, strict=True):
                        recorder.poses(float(t), true=pose)  # the truth is known at the end
        except (EpihomeError, OSError) as exc:
            fail(str(exc))
        finally:
            if recorder is not None:
                recorder.close()
    out_dir.mkdir(parents=True, exist_ok=True)
    columns = FRAME_COLUMNS + (TRUTH_COLUMNS if result.truth_pose is not None else ())
    _write_rows(out_dir / "frames.csv", result.rows, columns)
    summary: dict[str, Any] = {"source": str(source), "target": str(target), **result.summary}
    if record_path is not None:
        summary["record"] = str(record_path)
    write_json(out_dir / "summary.json", summary)
    _plot(result, out_dir / "replay.png", f"replay of {source.name}")
    s = result.summary
    if s["frames_ok"] == 0:
        reason, n = next(iter(s["no_state_reasons"].items()), ("", 0))
        fail(
            f"no frame of {s['frames']} gave a state estimate; the most common reason ({n} "
            f"frames): {reason} (wrote {out_dir / 'frames.csv'} and summary.json)"
        )
    line = (
        f"epihome replay: {s['frames']} frames ({s['frames_ok']} with a command) at "
        f"{s['frames_per_s']:.1f} frames/s"
    )
    if "psi_err_deg_median" in s:
        line += (
            f"; bearing error median {_fmt(s['psi_err_deg_median'])} deg, heading "
            f"{_fmt(s['phi_err_deg_median'])} deg"
        )
    click.echo(line)
    click.echo(f"wrote {out_dir / 'frames.csv'}, summary.json, replay.png")


def _camera(src: Any, intrinsics: tuple, camera_info: Path | None) -> Any:
    from epihome.perception.camera import PinholeCamera, load_camera_info_yaml

    try:
        if camera_info is not None:
            return load_camera_info_yaml(camera_info)
        if intrinsics[0] is not None:
            first = next(iter(src), None)
            if first is None:
                fail(f"{src.describe()}: no images")
            h, w = first.image.shape[:2]
            fx, fy, cx, cy = intrinsics
            camera = PinholeCamera.from_intrinsics(fx, fy, cx, cy, w, h, origin_px=(0.0, 0.0))
            return camera.check_plausible()
    except EpihomeError as exc:
        fail(str(exc))
    if src.camera is None:
        fail(
            "no camera intrinsics: pass --fx --fy --cx --cy or --camera-info YAML, or replay a "
            "bag with a camera_info topic"
        )
    return src.camera


def _recording(recorder: Any) -> Any:
    if recorder is None:
        return None

    def on_frame(k: int, frame: Any, cmd: Any, info: Any) -> None:
        recorder.step(float(frame.t_s), cmd, frame=info, image=frame.image)

    return on_frame


def _write_rows(path: Path, rows: list[dict[str, Any]], columns: tuple[str, ...]) -> None:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(columns)
        for row in rows:
            w.writerow([_cell(row.get(c, math.nan), c) for c in columns])


def _cell(value: Any, column: str = "") -> Any:
    if isinstance(value, float):
        if not math.isfinite(value):
            return "nan"
        # stamps at full precision: an epoch stamp (1311877820.525446 s) has 16 digits
        return repr(value) if column == "t_s" else f"{value:.10g}"
    return value


def _fmt(value: Any) -> str:
    return "n/a" if value is None or value != value else f"{value:.2f}"


def _plot(result: Any, path: Path, title: str) -> None:
    from epihome.plotting.replay import replay_figure

    fig = replay_figure(result, title)
    fig.savefig(path, dpi=110)


__all__ = ["replay_cmd"]
