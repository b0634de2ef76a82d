"""``epihome simulate``: one closed-loop run, its summary table and its files.

The whole command line is checked before the run starts (see :mod:`epihome.cli.app`): finite
numbers in range, no option the chosen mode would ignore (:data:`APPLIES_TO`), the control steps
within :data:`~epihome.cli.app.MAX_STEPS` (frames within
:data:`~epihome.cli.app.MAX_IMAGE_FRAMES` with ``--vision images``), an output folder that can
be written. Gains that fail a stability certificate are run with a one-line warning.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any, get_args

import click
import numpy as np
from rich.console import Console
from rich.table import Table

from epihome.cli.app import (
    MAX_IMAGE_FRAMES,
    MAX_POINTS,
    BoundedInt,
    FieldFloat,
    FiniteFloat,
    app,
    camera_options,
    check_out_dir,
    check_record_file,
    check_steps,
    default_out_dir,
    fail,
    field_option,
    gain_options,
    given,
    mount_of,
    mount_options,
    out_dir_option,
    param_option,
    parse_triple,
    seed_option,
    warn_if_not_certified,
)
from epihome.control.law import Gains, PolarLaw, Saturation
from epihome.control.limits import RobotLimits
from epihome.errors import EpihomeError, InvalidParameterError
from epihome.experiments.report import write_run
from epihome.perception.camera import FieldOfView, PinholeCamera
from epihome.perception.scene import reference_scene
from epihome.pipeline.homing import HomingConfig
from epihome.sim.recording import StepSink
from epihome.sim.truth import SimConfig, check_starts, simulate_truth
from epihome.sim.vision import VisionConfig, simulate_vision

SUMMARY_KEYS = (
    "stop_reason", "converge_time_s", "final_position_error_m", "final_heading_error_deg",
    "final_x_m", "final_z_m", "final_phi_deg", "path_length_m", "cusps", "peak_abs_v_m_s",
    "peak_abs_omega_rad_s", "step_ms_median", "step_ms_max", "tracked_points_min",
    "tracked_points_median", "replenishments", "points_added", "frame_ms_median",
    "frame_ms_p95", "render_ms_median", "replenish_wait_ms_max",
)  # fmt: skip
#: The summary's ``limits`` when the law runs unbounded.
UNBOUNDED = "none (unbounded law, as published)"
_VISION = ("points", "images")
#: Options that only some modes use (``truth``, ``points``, ``images``); given in another mode
#: they are refused, not ignored. Options not listed apply to every mode.
APPLIES_TO: dict[str, tuple[str, ...]] = {
    "vision": _VISION, "observer": _VISION, "l_rho": _VISION, "published": _VISION,
    "y_ratio": _VISION, "threshold_px": _VISION, "solver": _VISION, "ctrl_focal_mm": _VISION,
    "ctrl_x0": _VISION, "ctrl_y0": _VISION, "seed": _VISION, "limits": _VISION,
    "record": _VISION, "camera_pitch_deg": _VISION, "camera_roll_deg": _VISION,
    "ctrl_no_mount": _VISION, "pitch_oscillation": ("images",), "calibrate_mount": ("images",),
    "fov": ("points",), "noise_px": ("points",), "outliers": ("points",),
    "n_points": ("points",), "scene_seed": ("points",), "horizon": ("points",),
    "resolution": ("images",), "lens_mm": ("images",), "video": ("images",),
    "no_replenish": ("images",),
}  # fmt: skip
_MODE = {"truth": "--truth", "points": "--vision points", "images": "--vision images"}


@app.command()
@click.option(
    "--start", required=True, help="Start pose X,Z,PHI_DEG (m, m, deg): --start=-4,-6,-50"
)
@click.option("--truth", is_flag=True, help="Feed the law the true state (no vision).")
@click.option(
    "--vision",
    type=click.Choice(_VISION),
    default="points",
    show_default=True,
    help="Perception: synthetic point cloud through the pinhole camera, or rendered images of "
    "the MuJoCo room (SIFT matching, LK tracking, replenishment).",
)
@camera_options(
    "Image size WIDTHxHEIGHT for --vision images (640x480 or 800x600 as on the P3-DX).",
    "--vision images: focal length of the rendered camera (mm, on the reference 6 x 6 mm sensor; "
    "3 mm = 90 deg field of view).",
)
@click.option(
    "--video", is_flag=True, help="--vision images: write camera.mp4 instead of frames/ thumbnails."
)
@click.option(
    "--no-replenish",
    is_flag=True,
    help="--vision images: no replenishment of lost tracks and no re-anchoring of live ones "
    "(both off with --published too).",
)
@click.option(
    "--fov",
    type=click.Choice(get_args(FieldOfView)),
    default="unbounded",
    show_default=True,
    help="--vision points: visibility, in front of the camera, or also in the image.",
)
@click.option(
    "--noise-px",
    type=FiniteFloat(min=0, example="0.5"),
    default=0.0,
    show_default=True,
    help="--vision points: Gaussian image noise (px).",
)
@click.option(
    "--outliers",
    type=FiniteFloat(0, 1, max_open=True, example="0.1"),
    default=0.0,
    show_default=True,
    help="--vision points: fraction of wrong matches per frame.",
)
@click.option(
    "--points",
    "n_points",
    type=BoundedInt(min=8, max=MAX_POINTS, budget="MAX_POINTS"),
    default=150,
    show_default=True,
    help="--vision points: points in the scene.",
)
@seed_option("--seed", 0, "Noise and RANSAC seed (and the scene's, unless --scene-seed).")
@seed_option("--scene-seed", None, "--vision points: seed of the point cloud [--seed].")
@click.option(
    "--observer",
    type=click.Choice(["lsq", "paper", "none"]),
    default=None,
    help="Scale of rho: lsq (ours: integral least squares, no numeric differentiation), paper "
    "(the published observer; diverges under image noise), none (the law runs on rho/rho0). "
    "[default: lsq; paper with --published]",
)
@field_option(
    "--l-rho",
    HomingConfig,
    "L_rho",
    "Gain of the paper's observer (1/s; with --observer paper or --published).",
)
@click.option(
    "--published",
    is_flag=True,
    help="Exactly the published scheme: paper observer (unless --observer), no state filter, "
    "no terminal phase, no command limits (unless --limits).",
)
@click.option(
    "--y-ratio",
    default=None,
    help="Height of the virtual view Y / rho0: 'auto' (0.25 x the median scene depth, at most "
    "0.2) or a number [auto; 1 with --published].",
)
@click.option(
    "--threshold-px",
    type=FieldFloat(HomingConfig, "threshold_px", example="1"),
    default=None,
    help="RANSAC inlier threshold (px) [max(1, 3 x noise-px)].",
)
@click.option(
    "--solver",
    type=click.Choice(["upright", "5point", "8point", "opencv", "8point_lsq"]),
    default="upright",
    show_default=True,
    help="Estimator of E_cv: robust, or 8point_lsq (the linear 8-point on all points, no "
    "rejection, as in the paper's simulations).",
)
@click.option(
    "--ctrl-focal-mm",
    type=FiniteFloat(min=0, min_open=True, example="6"),
    default=None,
    help="Controller's focal length (mm; true 6).",
)
@click.option(
    "--ctrl-x0",
    type=FiniteFloat(example="10"),
    default=None,
    help="Controller's x0 error (px, offset from the truth).",
)
@click.option(
    "--ctrl-y0",
    type=FiniteFloat(example="10"),
    default=None,
    help="Controller's y0 error (px, offset from the truth).",
)
@mount_options("Vision modes: ")
@click.option(
    "--pitch-oscillation",
    default=None,
    metavar="AMP_DEG,FREQ_HZ",
    help="--vision images: add AMP sin(2 pi FREQ t) to the rendered camera's pitch (suspension "
    "motion; the controller is not told), e.g. 1.5,1.",
)
@click.option(
    "--ctrl-no-mount",
    is_flag=True,
    help="Vision modes: the controller's camera model is level (not told of --camera-pitch-deg "
    "/ --camera-roll-deg): a what-if.",
)
@click.option(
    "--calibrate-mount",
    is_flag=True,
    help="--vision images: the controller is not told of --camera-pitch-deg / --camera-roll-deg"
    " and reads them itself from a turn in place of 20 deg out and back before homing "
    "(ImageConfig.calibrate_mount).",
)
@click.option(
    "--alpha-star",
    type=click.Choice(["auto", "0", "pi"]),
    default="auto",
    show_default=True,
    help="Equivalent target: the section-3 rule, or forced.",
)
@field_option("--duration", SimConfig, "duration", "Time limit (s).")
@click.option(
    "--horizon",
    is_flag=True,
    help="Run the whole --duration under control instead of stopping at the tolerance; "
    "converged then means inside it from the last entry to the end (the settle time).",
)
@field_option("--dt", SimConfig, "dt", "Control period (s).")
@gain_options()
@click.option(
    "--saturation",
    type=click.Choice(["none", "p3dx"]),
    default="none",
    show_default=True,
    help="Velocity limits of the law (p3dx: 0.75 m/s, 100 deg/s).",
)
@click.option(
    "--limits",
    default=None,
    metavar="p3dx|none|V,W,A,ALPHA",
    help="Vision modes: speed and acceleration limits of the command sent to the robot, 'p3dx' "
    "(0.75 m/s, 100 deg/s, 0.3 m/s^2, 100 deg/s^2), 'none' (the unbounded law) or V,W,A,ALPHA "
    "(m/s, deg/s, m/s^2, deg/s^2) [p3dx; none with --published].",
)
@field_option("--position-tol", SimConfig, "position_tol_m", "Convergence: position error (m).")
@field_option("--heading-tol", SimConfig, "heading_tol_deg", "Convergence: heading error (deg).")
@out_dir_option()
@click.option(
    "--record",
    type=click.Path(path_type=Path),
    help="Also write the run as an MCAP file for Foxglove (images, tracks, true and estimated "
    "poses, state, commands, status, timings).",
)
@click.pass_context
def simulate(
    ctx: click.Context, start: str, truth: bool, vision: str, resolution: str, lens_mm: float,
    video: bool, no_replenish: bool, fov: str, noise_px: float, outliers: float,
    n_points: int, seed: int, scene_seed: int | None, observer: str | None, l_rho: float,
    published: bool,
    y_ratio: str | None, threshold_px: float | None, solver: str,
    ctrl_focal_mm: float | None, ctrl_x0: float | None, ctrl_y0: float | None,
    camera_pitch_deg: float, camera_roll_deg: float, pitch_oscillation: str | None,
    ctrl_no_mount: bool, calibrate_mount: bool, alpha_star: str,
    duration: float, horizon: bool, dt: float, k_rho: float, k_phi: float, k_alpha: float,
    saturation: str,
    limits: str | None, position_tol: float, heading_tol: float, out: Path | None,
    record: Path | None,
) -> None:  # fmt: skip
    """Run one closed loop to the target; write trajectory.csv, summary.json, trajectory.png."""
    x, z, phi_deg = parse_triple(start, "--start")
    mode = "truth" if truth else vision
    _refuse_unused(ctx, mode)
    observer = None if truth else observer or ("paper" if published else "lsq")
    if given(ctx, "l_rho") and observer != "paper":
        fail(
            f"--l-rho is the gain of the paper observer, but the observer is {observer!r}; add "
            "--observer paper (or --published), or drop --l-rho"
        )
    extra = {} if y_ratio is None else {"y_ratio": _y_ratio(y_ratio)}
    mount = mount_of(camera_pitch_deg, camera_roll_deg)
    oscillation = _oscillation(pitch_oscillation)
    try:
        law = PolarLaw(
            Gains(k_rho, k_phi, k_alpha),
            saturation=Saturation.p3dx() if saturation == "p3dx" else None,
        )
        config = SimConfig(dt, duration, position_tol, heading_tol, alpha_star, not horizon)
    except InvalidParameterError as exc:
        fail(str(exc))
    try:
        check_starts([x, z, math.radians(phi_deg)])
    except InvalidParameterError as exc:
        fail(f"--start: {exc}")
    if mode == "images":
        check_steps(duration, dt, MAX_IMAGE_FRAMES, "frames", "MAX_IMAGE_FRAMES")
    else:
        check_steps(duration, dt)
    robot_limits = None if truth else _limits(limits, published)
    out_dir = check_out_dir(out or default_out_dir())
    record_path = check_record_file(record)
    warn_if_not_certified(law.gains, observer)

    start_pose = np.array([x, z, math.radians(phi_deg)])
    gains = {"k_rho": k_rho, "k_phi": k_phi, "k_alpha": k_alpha}
    where = f"from ({x:g}, {z:g}, {phi_deg:g} deg)"
    if truth:
        traj = simulate_truth(start_pose, law, config)
        summary = write_run(traj, out_dir, f"ground truth {where}", mode="truth", **gains)
    else:
        scheme = HomingConfig.published if published else HomingConfig.ours
        common = {
            "gains": law.gains, "saturation": law.saturation, "solver": solver,
            "observer": observer, "L_rho": l_rho, "alpha_star": alpha_star, "seed": seed,
            "limits": robot_limits, **extra,
        }  # fmt: skip
        context = {
            "published": published, "observer": observer, "solver": solver, "seed": seed,
            "limits": UNBOUNDED if robot_limits is None else robot_limits.describe(), **gains,
            "camera_pitch_deg": camera_pitch_deg, "camera_roll_deg": camera_roll_deg,
            "mount_given": not (ctrl_no_mount or calibrate_mount),
        }  # fmt: skip
        if vision == "images":
            summary = _run_images(
                start_pose, out_dir, where, scheme, common, context, resolution, lens_mm,
                video, no_replenish or published, threshold_px, config,
                (ctrl_focal_mm, ctrl_x0, ctrl_y0), record_path, mount, oscillation,
                ctrl_no_mount, calibrate_mount,
            )  # fmt: skip
        else:
            try:
                cam = PinholeCamera.reference().with_mount(mount)
                # wrong on purpose, but a model some camera could have (--ctrl-focal-mm 1e-300)
                ctrl = cam.with_errors(focal_mm=ctrl_focal_mm, x0=ctrl_x0, y0=ctrl_y0)
                if ctrl_no_mount:
                    ctrl = ctrl.with_mount(None)
                ctrl.check_plausible()
                threshold_px = threshold_px or max(1.0, 3.0 * noise_px)
                homing = scheme(focal_px=cam.fx, threshold_px=threshold_px, **common)
                vis = VisionConfig(camera=cam, ctrl_camera=ctrl, noise_px=noise_px,
                                   outliers=outliers, fov=fov, seed=seed)  # fmt: skip
                scene_seed = seed if scene_seed is None else scene_seed
                scene = reference_scene(scene_seed, n_points=n_points)
                with _recorder(record_path, ctrl) as on_step:
                    run = simulate_vision(
                        start_pose, scene.points, homing, vis, config, on_step=on_step
                    )
            except EpihomeError as exc:
                fail(str(exc))
            context.update({
                "mode": f"vision:{vision}", "state_filter": homing.state_filter,
                "terminal_phase": homing.terminal_phase, "threshold_px": threshold_px,
                "y_ratio": run.Y / math.hypot(x, z), "fov": fov, "noise_px": noise_px,
                "outliers": outliers, "points": n_points, "scene_seed": scene_seed,
                "horizon": horizon, "ctrl_focal_mm": ctrl.focal_mm,
                "ctrl_x0_px": ctrl.cx, "ctrl_y0_px": ctrl.cy, **run.summary(),
            })  # fmt: skip
            summary = write_run(run.trajectory, out_dir, f"vision in the loop {where}", **context)
    print_summary(summary)
    click.echo(f"report: {out_dir}")


@contextlib.contextmanager
def _recorder(path: Path | None, camera: PinholeCamera) -> Iterator[StepSink | None]:
    """``--record``: an MCAP recorder's ``step`` as the loop's ``on_step`` (None without)."""
    if path is None:
        yield None
        return
    from epihome.io.mcap_log import McapRecorder

    path.parent.mkdir(parents=True, exist_ok=True)
    with McapRecorder(path, camera=camera) as rec:

        def on_step(t: float, pose: np.ndarray, cmd: Any, info: Any, image: Any) -> None:
            rec.step(t, cmd, frame=info, image=image, true_pose=pose)

        yield on_step


def _refuse_unused(ctx: click.Context, mode: str) -> None:
    """Refuse every option the user gave that ``mode`` would ignore (:data:`APPLIES_TO`)."""
    for name, modes in APPLIES_TO.items():
        if mode not in modes and given(ctx, name):
            where = " or ".join(_MODE[m] for m in modes)
            option = param_option(ctx, name)
            if name == "limits" and mode == "truth":
                fix = "drop --limits (with --truth, --saturation bounds the law's velocities)"
            elif mode == "truth":
                fix = f"drop {option}, or drop --truth to run the vision loop"
            else:
                fix = f"drop {option}, or use {where}"
            fail(f"{option} applies to {where} only, not {_MODE[mode]}; {fix}")


def _limits(text: str | None, published: bool) -> RobotLimits | None:
    """``--limits``: p3dx by default, none with ``--published``."""
    text = text if text is not None else ("none" if published else "p3dx")
    try:
        return RobotLimits.parse(text)
    except InvalidParameterError:
        fail(
            f"--limits {text!r}: expected 'p3dx', 'none' or four bounds > 0 V,W,A,ALPHA (m/s, "
            "deg/s, m/s^2, deg/s^2; inf for no bound), e.g. --limits 0.5,90,0.5,180"
        )


def _run_images(
    start_pose: np.ndarray, out_dir: Path, where: str, scheme: Callable[..., HomingConfig],
    common: dict, context: dict, resolution: str, lens_mm: float, video: bool,
    no_replenish: bool, threshold_px: float | None, config: SimConfig,
    ctrl_errors: tuple[float | None, float | None, float | None], record: Path | None = None,
    mount: Any = None, oscillation: tuple[float, float] | None = None,
    ctrl_no_mount: bool = False, calibrate_mount: bool = False,
) -> dict:  # fmt: skip
    """``--vision images``: the rendered room, the image controller, frames or video."""
    from epihome.pipeline.image_homing import ImageConfig, ImageHomingController
    from epihome.plotting.camera_view import FrameWriter
    from epihome.sim.image_loop import simulate_images
    from epihome.world.room import PitchOscillation, RoomWorld, world_camera

    focal_err, x0_err, y0_err = ctrl_errors
    writer = None
    try:
        cam = world_camera(resolution, lens_mm, mount)
        ctrl = cam.with_errors(
            focal_mm=focal_err,
            x0=None if x0_err is None else cam.cx + x0_err,
            y0=None if y0_err is None else cam.cy + y0_err,
        ).check_plausible()
        if ctrl_no_mount or calibrate_mount:
            ctrl = ctrl.with_mount(None)
        osc = None if oscillation is None else PitchOscillation(*oscillation)
        homing = scheme(threshold_px=threshold_px or 1.0, **common)
        image = ImageConfig.published() if no_replenish else ImageConfig()
        image = replace(image, calibrate_mount=calibrate_mount)
        writer = FrameWriter(out_dir, video=video, fps=1.0 / config.dt)
        with (
            RoomWorld(cam, oscillation=osc) as world,
            ImageHomingController(ctrl, homing, image) as controller,
            _recorder(record, ctrl) as on_step,
        ):
            run = simulate_images(
                start_pose, world, sim=config, controller=controller, frame_sink=writer,
                on_step=on_step,
            )  # fmt: skip
    except EpihomeError as exc:
        fail(str(exc))
    finally:
        if writer is not None:
            writer.close()
    W, H = int(cam.width), int(cam.height)
    context.update({
        "mode": "vision:images", "resolution": f"{W}x{H}", "lens_mm": lens_mm,
        "replenish": not no_replenish, "reanchor_every_s": image.reanchor_every_s,
        "state_filter": homing.state_filter,
        "terminal_phase": homing.terminal_phase, "threshold_px": homing.threshold_px,
        "position_floor_m": controller.homing_config.position_floor_m,
        "y_ratio": controller.core.init.y_ratio if controller.core.init else None,
        "ctrl_focal_mm": ctrl.focal_mm, "ctrl_cx_px": ctrl.cx, "ctrl_cy_px": ctrl.cy,
        "camera_output": str(writer.path.name), "pitch_oscillation": oscillation,
        "mount_calibration": _mount_summary(controller.mount_report),
        **run.summary(),
    })  # fmt: skip
    return write_run(run.trajectory, out_dir, f"image-based loop {where}", **context)


def _mount_summary(report: Any) -> dict | None:
    """``--calibrate-mount``'s reading for summary.json (None without it)."""
    if report is None:
        return None
    e = report.estimate
    return {
        "accepted": report.accepted, "refused": report.refused, "n_frames": report.n_frames,
        "pitch_deg": None if e is None else e.pitch_deg,
        "roll_deg": None if e is None else e.roll_deg,
        "sigma_pitch_deg": None if e is None else e.sigma_pitch_deg,
        "sigma_roll_deg": None if e is None else e.sigma_roll_deg,
    }  # fmt: skip


def _oscillation(text: str | None) -> tuple[float, float] | None:
    """``--pitch-oscillation AMP_DEG,FREQ_HZ`` (checked as :class:`PitchOscillation`'s)."""
    if text is None:
        return None
    from epihome.checks import field_check
    from epihome.world.room import PitchOscillation

    parts = text.split(",")
    if len(parts) != 2:
        fail(f"--pitch-oscillation {text!r}: expected AMP_DEG,FREQ_HZ, e.g. 1.5,1")
    try:
        return tuple(
            field_check(PitchOscillation, name)(part, name, text=True)
            for name, part in zip(("amplitude_deg", "frequency_hz"), parts, strict=True)
        )  # type: ignore[return-value]
    except InvalidParameterError as exc:
        fail(f"--pitch-oscillation {text!r}: {exc}")


def _y_ratio(text: str) -> float | str:
    if text.strip().lower() == "auto":
        return "auto"
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        fail(f"--y-ratio {text!r}: expected 'auto' or a finite number > 0, e.g. --y-ratio 0.25")
    return value


def print_summary(summary: dict) -> None:
    table = Table(title="run summary", show_header=False)
    for key in SUMMARY_KEYS:
        if key not in summary:
            continue
        value = summary.get(key)
        table.add_row(key, f"{value:.6g}" if isinstance(value, float) else str(value))
    Console().print(table)
