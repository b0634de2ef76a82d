"""The fault campaign: epihome's default scheme against what goes wrong on a real robot.

Each case runs the default controller (:class:`~epihome.pipeline.homing.HomingConfig`, P3-DX
limits) from each published start, with one fault: heavy outliers or noise, a wrong camera
model (focal length, principal point), lost frames, timestamp jitter and a glitch, all tracks
lost, an occluder. A run passes when

- it ends either ``arrived`` within ``ARRIVE_BOUND_M`` / ``ARRIVE_BOUND_DEG`` of the true goal,
  or stopped with a reason (never a false "arrived"; the arrival check is the image's:
  :meth:`~epihome.pipeline.homing.VisualHomingController` reports "arrived" only when the
  current points lie within ``arrive_match_px`` of the target image after derotation), and
- at no step ``|v| > v_max``, nor ``|v| > 1.5 x`` the peak ``|v|`` of the ground-truth law from
  the same start ``+ 0.05 m/s``; and likewise ``|omega|`` within ``omega_max`` and ``1.5 x`` the
  ground-truth law's peak ``|omega| + 0.05 rad/s`` (a wrong state near the goal shows as a spin
  before it shows as speed).

The robot driver is modelled as one that keeps the controller running after a stop
(``PATIENCE_S``): a refused timestamp or a blind second stops the robot, and the run goes on.
No math lives here: the runs are :func:`~epihome.sim.vision.simulate_vision` and
:func:`~epihome.sim.image_loop.simulate_images` with :class:`~epihome.sim.faults.Faults`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from epihome.control.law import Gains, PolarLaw
from epihome.control.limits import RobotLimits
from epihome.control.terminal import ARRIVED
from epihome.errors import InvalidParameterError
from epihome.perception.camera import PinholeCamera
from epihome.perception.scene import reference_scene
from epihome.pipeline.homing import HomingConfig
from epihome.sim.faults import Faults
from epihome.sim.truth import SimConfig, Trajectory, simulate_truth

#: Published starts (x m, z m, phi deg).
STARTS = ((-4.0, -6.0, -50.0), (-2.0, -10.0, 0.0), (3.0, -8.0, 40.0))
#: An arrival must be this close to the true goal (m, deg) to count as a true one.
ARRIVE_BOUND_M = 0.05
ARRIVE_BOUND_DEG = 2.0
#: |v| may not exceed this factor of the ground-truth law's peak |v|, plus V_MARGIN; |omega|
#: likewise with OMEGA_MARGIN.
V_FACTOR = 1.5
V_MARGIN = 0.05  # m/s
OMEGA_MARGIN = 0.05  # rad/s
#: How long the simulated driver keeps a stopped controller running (s).
PATIENCE_S = 3.0


@dataclass(frozen=True)
class FaultCase:
    """One fault: the loop it needs (``"points"`` or ``"images"``), the imaging, the
    controller's camera error (focal length mm, principal point offsets px) and the faults."""

    name: str
    loop: str = "points"
    noise_px: float = 0.0
    outliers: float = 0.0
    focal_mm: float | None = None
    dx0_px: float | None = None
    dy0_px: float | None = None
    faults: Faults | None = None


#: The campaign of issue #10 (true focal length 6 mm).
CASES: tuple[FaultCase, ...] = (
    FaultCase("50% outliers", outliers=0.5),
    FaultCase("2 px noise", noise_px=2.0, outliers=0.1),
    FaultCase("focal 3 mm", focal_mm=3.0),
    FaultCase("focal 4.5 mm", focal_mm=4.5),
    FaultCase("focal 7.5 mm", focal_mm=7.5),
    FaultCase("focal 9 mm", focal_mm=9.0),
    FaultCase("x0 +10 px", dx0_px=10.0),
    FaultCase("x0 -10 px", dx0_px=-10.0),
    FaultCase("y0 +10 px", dy0_px=10.0),
    FaultCase("y0 -10 px", dy0_px=-10.0),
    FaultCase("every 3rd frame dropped", noise_px=0.5, faults=Faults(drop_every=3)),
    FaultCase("+-20 ms jitter", noise_px=0.5, faults=Faults(jitter_s=0.02)),
    FaultCase("one stamp 1 s back", noise_px=0.5, faults=Faults(time_back_at_s=10.0)),
    FaultCase("all tracks lost 1 s", loop="images", faults=Faults(blackout=(10.0, 1.0))),
    FaultCase("occluder", loop="images", faults=Faults(occluder=(5.0, 10.0, 160))),
    # the rendered room's camera is 3 mm (90 deg field of view): the controller's model is 1.5 x
    # and 0.75 x it, as 9 and 4.5 mm are for the points loop's 6 mm
    FaultCase("focal 4.5 mm, images (true 3)", loop="images", focal_mm=4.5),
    FaultCase("focal 2.25 mm, images (true 3)", loop="images", focal_mm=2.25),
)


@dataclass(frozen=True)
class FaultResult:
    """Outcome of one case from one start."""

    case: str
    start: tuple[float, float, float]
    outcome: str  # "arrived", "converged", "stopped", "time limit"
    reason: str
    final_error_m: float
    final_heading_deg: float
    peak_v: float  # m/s
    v_bound: float  # m/s: min(v_max, V_FACTOR x truth peak + V_MARGIN)
    peak_omega: float = 0.0  # rad/s
    omega_bound: float = math.inf  # rad/s: min(omega_max, V_FACTOR x truth peak + OMEGA_MARGIN)
    extra: dict = field(default_factory=dict)

    @property
    def false_arrival(self) -> bool:
        return self.outcome == ARRIVED and not (
            self.final_error_m <= ARRIVE_BOUND_M and abs(self.final_heading_deg) <= ARRIVE_BOUND_DEG
        )

    @property
    def speed_ok(self) -> bool:
        return self.peak_v <= self.v_bound + 1e-12

    @property
    def turn_ok(self) -> bool:
        return self.peak_omega <= self.omega_bound + 1e-12

    @property
    def passed(self) -> bool:
        """Within the campaign's rules: bounded speed and turn rate, no false arrival, no silent
        time-out."""
        return (
            self.speed_ok and self.turn_ok and not self.false_arrival
            and self.outcome != "time limit"
        )  # fmt: skip


def _outcome(tr: Trajectory) -> tuple[str, str]:
    reason = tr.stop_reason
    if reason in (ARRIVED, "converged", "time limit"):
        return reason, ""
    return "stopped", reason


def run_case(
    case: FaultCase,
    start: Sequence[float],
    gains: Gains | None = None,
    duration_s: float = 450.0,
    seed: int = 0,
    limits: RobotLimits | None = None,
    **homing: Any,
) -> FaultResult:
    """Run one case from ``start = (x m, z m, phi deg)`` and judge it; ``homing`` overrides
    fields of :class:`~epihome.pipeline.homing.HomingConfig` (e.g. to switch one safety check
    off and see what it prevents)."""
    gains = gains or Gains()
    limits = limits or RobotLimits.p3dx()
    pose = np.array([start[0], start[1], math.radians(start[2])])
    sim = SimConfig(duration=duration_s)
    truth = simulate_truth(pose, PolarLaw(gains), sim)
    v_bound = min(limits.v_max, V_FACTOR * float(np.max(np.abs(truth.v))) + V_MARGIN)
    w_bound = min(limits.omega_max, V_FACTOR * float(np.max(np.abs(truth.omega))) + OMEGA_MARGIN)
    if case.loop == "images":
        tr, extra = _run_images(case, pose, gains, limits, sim, homing)
    else:
        tr, extra = _run_points(case, pose, gains, limits, sim, seed, homing)
    outcome, reason = _outcome(tr)
    return FaultResult(
        case=case.name,
        start=(float(start[0]), float(start[1]), float(start[2])),
        outcome=outcome,
        reason=reason,
        final_error_m=float(math.hypot(*tr.pose[-1, :2])),
        final_heading_deg=float(math.degrees(tr.pose[-1, 2])),
        peak_v=float(np.max(np.abs(tr.v))) if tr.v.size else 0.0,
        v_bound=v_bound,
        peak_omega=float(np.max(np.abs(tr.omega))) if tr.omega.size else 0.0,
        omega_bound=w_bound,
        extra=extra,
    )


def _run_points(
    case: FaultCase, pose: np.ndarray, gains: Gains, limits: RobotLimits, sim: SimConfig,
    seed: int, homing_kw: dict[str, Any],
) -> tuple[Trajectory, dict]:  # fmt: skip
    from epihome.sim.vision import VisionConfig, simulate_vision

    cam = PinholeCamera.reference()
    ctrl = cam.with_errors(focal_mm=case.focal_mm, x0=case.dx0_px, y0=case.dy0_px)
    homing = HomingConfig(
        gains=gains, limits=limits, focal_px=cam.fx, seed=seed,
        threshold_px=max(1.0, 3.0 * case.noise_px), **homing_kw,
    )  # fmt: skip
    vis = VisionConfig(
        camera=cam, ctrl_camera=ctrl, noise_px=case.noise_px, outliers=case.outliers, seed=seed
    )
    run = simulate_vision(
        pose, reference_scene(seed).points, homing, vis, sim, faults=case.faults,
        patience_s=PATIENCE_S,
    )  # fmt: skip
    return run.trajectory, {}


def _run_images(
    case: FaultCase, pose: np.ndarray, gains: Gains, limits: RobotLimits, sim: SimConfig,
    homing_kw: dict[str, Any],
) -> tuple[Trajectory, dict]:  # fmt: skip
    from epihome.pipeline.image_homing import ImageHomingController
    from epihome.sim.image_loop import simulate_images
    from epihome.world.room import RoomWorld

    with RoomWorld() as world:
        cam = world.camera
        ctrl = cam.with_errors(
            focal_mm=case.focal_mm,
            x0=None if case.dx0_px is None else cam.cx + case.dx0_px,
            y0=None if case.dy0_px is None else cam.cy + case.dy0_px,
        )
        homing = HomingConfig(gains=gains, limits=limits, **homing_kw)
        with ImageHomingController(ctrl, homing) as ctl:
            run = simulate_images(
                pose, world, sim=sim, controller=ctl, faults=case.faults, patience_s=PATIENCE_S
            )
    return run.trajectory, {"points_added": run.n_added, "points_reacquired": run.n_reacquired}


def run_campaign(
    cases: Iterable[FaultCase] = CASES,
    starts: Iterable[Sequence[float]] = STARTS,
    gains: Gains | None = None,
    duration_s: float = 450.0,
    jobs: int = 1,
) -> list[FaultResult]:
    """Every case from every start, in that order; ``jobs`` > 1 runs them in that many
    processes (each run is independent and seeded)."""
    if not (isinstance(jobs, int) and jobs >= 1):
        raise InvalidParameterError(f"jobs must be an integer >= 1, got {jobs!r}")
    runs = [(c, tuple(s)) for c in cases for s in starts]
    if jobs == 1:
        return [run_case(c, s, gains, duration_s) for c, s in runs]
    from epihome.experiments._pool import process_pool

    with process_pool(jobs) as pool:
        futures = [pool.submit(run_case, c, s, gains, duration_s) for c, s in runs]
        return [f.result() for f in futures]


def fault_table(results: Sequence[FaultResult]) -> str:
    """The campaign as a Markdown table (one row per case and start)."""
    rows = [
        "| fault | start (x, z, phi) | outcome | final error | peak abs(v) / bound "
        "| peak abs(omega) / bound | pass |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in results:
        x, z, p = r.start
        what = r.outcome if not r.reason else f"stopped: {r.reason.split(':')[0]}"
        e = r.final_error_m
        dist = f"{e:.2f} m" if e >= 1 else f"{100 * e:.1f} cm"
        rows.append(
            f"| {r.case} | ({x:g}, {z:g}, {p:g} deg) | {what} | {dist}, "
            f"{r.final_heading_deg:+.2f} deg | {r.peak_v:.3f} / {r.v_bound:.3f} m/s | "
            f"{r.peak_omega:.3f} / {r.omega_bound:.3f} rad/s | {'yes' if r.passed else 'NO'} |"
        )
    return "\n".join(rows)


__all__ = [
    "ARRIVE_BOUND_DEG",
    "ARRIVE_BOUND_M",
    "CASES",
    "STARTS",
    "FaultCase",
    "FaultResult",
    "fault_table",
    "run_campaign",
    "run_case",
]
