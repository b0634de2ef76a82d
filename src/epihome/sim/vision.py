"""Perception in the loop: a synthetic point cloud imaged by the pinhole camera every period.

Each control step the simulator images the scene from the true pose with the *true* camera
(noise, outliers, visibility), normalizes the pixels with the *controller's* camera model
(which may be wrong: calibration-error experiments), and hands the points, identified by their
scene index (no image processing in this mode), to the
:class:`~epihome.pipeline.homing.VisualHomingController`. Its command moves the robot by the
exact kinematics. The run ends when the true pose is within tolerance of the target
("converged"), at the time limit, or when the controller reports a failure (the robot stops and
the reason is the run's ``stop_reason``). With ``SimConfig(stop_at_tolerance=False)`` it runs
its whole horizon instead (``stop_reason`` "horizon"): converged then means inside the
tolerance from its last entry to the end, and ``converge_time_s`` is that settle time.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from epihome.control.terminal import ARRIVED
from epihome.errors import EpihomeError, InvalidParameterError
from epihome.estimation import make_estimator
from epihome.perception.camera import PinholeCamera
from epihome.pipeline.homing import HomingConfig, VisualHomingController
from epihome.robot.base import SimulatedBase
from epihome.robot.kinematics import UnicycleBatch, cartesian_to_polar
from epihome.sim.camera_clock import WAITING, PoseHistory
from epihome.sim.faults import Faults
from epihome.sim.metrics import settle_time
from epihome.sim.recording import Patience, StepRecorder, StepSink
from epihome.sim.truth import SimConfig, Trajectory
from epihome.state.essential import essential_ct, essential_cv
from epihome.state.reading import state_from_E_cv


@dataclass(frozen=True)
class VisionConfig:
    """How the scene is imaged. Noise in px (Gaussian), ``outliers`` the fraction of observed
    points replaced by uniform random image positions each frame (wrong matches), ``fov``
    ``"unbounded"`` (in front of the camera, as published) or ``"image"`` (also inside it)."""

    camera: PinholeCamera = field(default_factory=PinholeCamera.reference)
    ctrl_camera: PinholeCamera | None = None
    noise_px: float = 0.0
    outliers: float = 0.0
    fov: str = "unbounded"
    seed: int = 0
    diagnostics: bool = False  # also estimate E_ct each step and record analytic E entries
    # noise (px) of the diagnostic estimates' points only, not the controller's: a noise-free
    # run, as the paper's simulations, beside the E_ct and E_cv that images would give there
    diagnostic_noise_px: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.noise_px) and self.noise_px >= 0):
            raise InvalidParameterError(f"noise_px must be >= 0 px, got {self.noise_px!r}")
        if not (math.isfinite(self.diagnostic_noise_px) and self.diagnostic_noise_px >= 0):
            raise InvalidParameterError(
                f"diagnostic_noise_px must be >= 0 px, got {self.diagnostic_noise_px!r}"
            )
        if not (0.0 <= self.outliers < 1.0):
            raise InvalidParameterError(f"outliers must be in [0, 1), got {self.outliers!r}")
        if self.fov not in ("unbounded", "image"):
            raise InvalidParameterError(f"fov must be 'unbounded' or 'image', got {self.fov!r}")


@dataclass
class VisionRun:
    """A perception-in-the-loop run: the trajectory (with per-step extras) and its context."""

    trajectory: Trajectory
    Y: float  # m, the virtual target's height (= rho0)
    n_virtual: int
    n_dropped: int
    step_ms: NDArray  # perception + estimation + control wall time per step
    E_ct_hat: NDArray | None = None  # (T, 3, 3) unit-norm estimates (diagnostics)
    E_ct_true: NDArray | None = None  # (T, 3, 3) metric, from the true state
    E_cv_hat: NDArray | None = None  # (T, 3, 3) normalized by sqrt(E11^2 + E13^2)
    E_cv_true: NDArray | None = None  # (T, 3, 3) metric (Y = rho0)

    def summary(self) -> dict:
        s = {
            "Y_m": self.Y,
            "virtual_points": self.n_virtual,
            "transfer_dropped": self.n_dropped,
            "step_ms_median": float(np.median(self.step_ms)) if self.step_ms.size else None,
            "step_ms_max": float(np.max(self.step_ms)) if self.step_ms.size else None,
        }
        return s


def _observe(
    cam: PinholeCamera,
    points: NDArray,
    position: NDArray,
    phi: float,
    cfg: VisionConfig,
    rng: np.random.Generator,
) -> tuple[NDArray, NDArray]:
    """Pixels and ids of the points the camera observes (noise and outliers applied)."""
    uv, depth = cam.project(points, position, phi)
    seen = cam.visible(uv, depth, cfg.fov)
    ids = np.flatnonzero(seen)
    uv = uv[seen]
    if cfg.noise_px > 0:
        uv = cam.add_noise(uv, cfg.noise_px, rng)
    if cfg.outliers > 0 and len(uv):
        uv, _ = cam.add_outliers(uv, cfg.outliers, rng)
    return uv, ids


def _diagnostic_E_cv(
    estimator: Any, ctl: VisualHomingController, x_c: NDArray, ids_c: NDArray
) -> NDArray:
    """``E_cv`` from the (noisy) current points against the controller's virtual points,
    signed and normalized as the controller reads it (NaN where it cannot be estimated)."""
    xc, xv, _ = ctl.matched(x_c, ids_c)
    try:
        return state_from_E_cv(estimator(xc, xv).E, x_c=xc, x_v=xv).E
    except EpihomeError:  # a diagnostic, not the control path
        return np.full((3, 3), np.nan)


def simulate_vision(
    start: ArrayLike,
    points: ArrayLike,
    homing: HomingConfig | None = None,
    vision: VisionConfig | None = None,
    sim: SimConfig | None = None,
    controller: VisualHomingController | None = None,
    drop_points_at_s: float | None = None,
    faults: Faults | None = None,
    patience_s: float = 0.0,
    on_step: StepSink | None = None,
) -> VisionRun:
    """One run from ``start = (x m, z m, phi rad)`` in the scene ``points`` (N, 3) metres.

    ``controller`` may be given pre-built (e.g. with a custom observer); ``drop_points_at_s``
    makes every point vanish from that time on (a loss-of-sight test); ``faults`` are applied
    between the camera and the controller (:mod:`epihome.sim.faults`). A stop status ends the
    run once it has lasted more than ``patience_s`` (0: at once), as a robot driver that keeps
    the controller running would see. ``on_step(t, true_pose, cmd, None, None)`` is called
    after every step (e.g. an MCAP recorder).
    """
    homing = homing or HomingConfig()
    vision = vision or VisionConfig()
    sim = sim or SimConfig()
    pts = np.asarray(points, dtype=float)
    start = np.asarray(start, dtype=float)
    if start.shape != (3,) or not np.all(np.isfinite(start)):
        raise InvalidParameterError(f"start must be finite (x m, z m, phi rad), got {start!r}")
    cam = vision.camera
    ctrl_cam = vision.ctrl_camera or cam
    rng = np.random.default_rng(vision.seed)
    ctl = controller or VisualHomingController(homing)

    # t = 0: the target image and the first current image; matches by scene index.
    uv_t, ids_t = _observe(cam, pts, np.zeros(3), 0.0, vision, rng)
    robot = UnicycleBatch([start[0]], [start[1]], [start[2]], wrap=True)
    uv_c, ids_c = _observe(cam, pts, np.array([start[0], 0.0, start[1]]), start[2], vision, rng)
    common, ic, it = np.intersect1d(ids_c, ids_t, return_indices=True)
    init = ctl.initialize(ctrl_cam.normalize(uv_c[ic]), ctrl_cam.normalize(uv_t[it]), common)
    Y = init.y_ratio * float(math.hypot(start[0], start[1]))  # Y = (Y / rho0) * rho0
    alpha_star = init.alpha_star
    diag_thr = homing.threshold_px / homing.focal_px
    diag_est = make_estimator("8point", threshold=diag_thr, seed=0)
    # diagnostic noise: its own stream, so the run is the same with or without it
    diag_rng = np.random.default_rng([vision.seed, 1])
    diag_noise = vision.diagnostic_noise_px if vision.diagnostics else 0.0
    if diag_noise > 0:
        diag_cv = make_estimator("upright", threshold=diag_thr, seed=0)
        uv_t_diag = cam.add_noise(uv_t, diag_noise, diag_rng)  # one target image
    else:
        uv_t_diag = uv_t

    steps = sim.n_steps
    tol_rho = sim.position_tol_m
    tol_phi = math.radians(sim.heading_tol_deg)
    rec, step_ms = StepRecorder(), []
    E_ct_hat, E_ct_true, E_cv_hat, E_cv_true = [], [], [], []
    stop_reason, converged, converge_time = "time limit", False, None
    dt = sim.dt
    if drop_points_at_s is not None:  # a blackout that never ends
        faults = replace(faults or Faults(), blackout=(drop_points_at_s, math.inf))
    fault_rng = faults.rng() if faults is not None else None
    patience = Patience(patience_s)
    base = SimulatedBase(sim.base)  # what the base executes of each command
    clock = sim.camera_clock  # None: each tick's image is taken then and delivered at once
    history = PoseHistory(dt, keep=clock is not None)  # where a delayed image was taken
    cmd = None
    v = w = 0.0
    for k in range(steps + 1):
        t = k * dt
        x, z, phi = float(robot.x[0]), float(robot.z[0]), float(robot.phi[0])
        pose = np.array([x, z, phi])
        done = math.hypot(x, z) < tol_rho and abs(phi) < tol_phi
        taken = t if clock is None else clock.new_image(t)
        lost = cmd is not None and faults is not None and not faults.delivered(k)
        if lost or taken is None:
            # a lost frame, or no new image yet: the robot goes on with the command it has
            rec.record(pose, v, w, cmd if cmd is not None else WAITING)
            history.record(pose, v, w)
            robot.step(np.array([v]), np.array([w]), dt)
            continue
        tic = time.perf_counter()
        sx, sz, sphi = pose if taken == t else history.pose_at(taken)  # where it was taken
        if faults is not None and faults.blind(taken):
            uv_c, ids_c = np.empty((0, 2)), np.empty(0, dtype=np.int64)
        else:
            uv_c, ids_c = _observe(cam, pts, np.array([sx, 0.0, sz]), sphi, vision, rng)
        x_c = ctrl_cam.normalize(uv_c)
        stamp = taken if fault_rng is None else faults.stamp(taken, dt, fault_rng)  # type: ignore[union-attr]
        if clock is None:
            cmd = ctl.step((x_c, ids_c), stamp)
        else:  # stamped when taken, for a command now
            cmd = ctl.step((x_c, ids_c), stamp, now=t)
        step_ms.append(1e3 * (time.perf_counter() - tic))
        stop_here = done and sim.stop_at_tolerance
        v, w = base(*((0.0, 0.0) if stop_here else (cmd.v, cmd.omega)))
        rec.record(pose, v, w, cmd)
        if on_step is not None:
            on_step(t, pose, cmd, None, None)
        if vision.diagnostics:
            st = cartesian_to_polar(pose, alpha_star)
            E_ct_true.append(essential_ct(st[0], st[1], st[2]))
            E_cv_true.append(essential_cv(st[0], st[1], st[2], Y))
            if diag_noise > 0:
                uv_d = cam.add_noise(uv_c, diag_noise, diag_rng)
                E_cv_hat.append(_diagnostic_E_cv(diag_cv, ctl, ctrl_cam.normalize(uv_d), ids_c))
            else:
                uv_d = uv_c
                E_cv_hat.append(cmd.E_cv if cmd.E_cv is not None else np.full((3, 3), np.nan))
            common, ic, it = np.intersect1d(ids_c, ids_t, return_indices=True)
            try:
                E_ct_hat.append(diag_est(ctrl_cam.normalize(uv_d[ic]),
                                         ctrl_cam.normalize(uv_t_diag[it])).E)  # fmt: skip
            except Exception:  # noqa: BLE001 (a diagnostic, not the control path)
                E_ct_hat.append(np.full((3, 3), np.nan))
        if stop_here:
            stop_reason, converged, converge_time = "converged", True, t
            break
        if cmd.status == ARRIVED:
            stop_reason = "arrived"  # the controller holds: it is inside its own uncertainty
            break
        if patience.expired(cmd, t):
            stop_reason = f"{cmd.status}: {cmd.message}"
            break
        if k == steps:
            break
        history.record(pose, v, w)
        robot.step(np.array([v]), np.array([w]), dt)

    if not sim.stop_at_tolerance:
        # converged = inside the tolerance from the last entry to the end of the run
        recorded = np.array(rec.pose).reshape(-1, 3)
        converge_time = settle_time(
            np.arange(len(recorded)) * dt, recorded, tol_rho, sim.heading_tol_deg
        )
        converged = converge_time is not None
        if stop_reason == "time limit":
            stop_reason = "horizon"
    traj = rec.trajectory(dt, alpha_star, converged, converge_time, stop_reason)
    arr = lambda lst: np.array(lst) if vision.diagnostics else None  # noqa: E731
    return VisionRun(
        trajectory=traj,
        Y=Y,
        # no virtual target when the first image already is the target's (started at the goal)
        n_virtual=init.virtual.n_points if init.virtual is not None else 0,
        n_dropped=init.virtual.n_dropped if init.virtual is not None else 0,
        step_ms=np.array(step_ms),
        E_ct_hat=arr(E_ct_hat),
        E_ct_true=arr(E_ct_true),
        E_cv_hat=arr(E_cv_hat),
        E_cv_true=arr(E_cv_true),
    )
