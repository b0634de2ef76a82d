"""Every published experiment of docs/method.md section 10, run by ``epihome reproduce``.

The experiments are a list of independent jobs (one closed-loop run each) executed in worker
processes; this module only defines them, collects the results, draws the figures and writes
``report.md``. The math lives in the stages and in :mod:`epihome.sim`.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, wait
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from epihome.control.law import Gains
from epihome.errors import InvalidParameterError
from epihome.experiments._pool import process_pool
from epihome.experiments.claims import (
    AGREES,
    DIFFERS,
    PAPER_FOCAL,
    PAPER_ROBOT,
    PAPER_X0,
    PAPER_X0_PLUS_10,
    PAPER_Y0,
    Claim,
    calibration_claims,
    certificate_claims,
    law_grid_claims,
    observer_claims,
    robot_claim,
    sign_claim,
)
from epihome.experiments.law_grid import run_law_grid
from epihome.observer import NoObserver
from epihome.perception.camera import PinholeCamera
from epihome.perception.scene import reference_scene
from epihome.pipeline.homing import HomingConfig
from epihome.plotting.experiments import (
    plot_E_entries,
    plot_noise_errors,
    plot_observer,
    plot_sweep,
)
from epihome.plotting.tracks import plot_tracks
from epihome.plotting.trajectory import plot_runs
from epihome.sim.metrics import cv_entry_deviation, essential_direction_error_deg
from epihome.sim.truth import SimConfig, simulate_truth
from epihome.sim.vision import VisionConfig, VisionRun, simulate_vision

if TYPE_CHECKING:  # the rendered room (MuJoCo) is imported only by the runs that use it
    from epihome.sim.image_loop import ImageRun

FULL_STARTS_DEG = ((-4.0, -6.0, -50.0), (-2.0, -10.0, 0.0), (3.0, -8.0, 40.0))
OBSERVER_STARTS_DEG = ((-2.0, 5.0, 45.0), (-0.2, 0.3, 45.0))
FOCAL_MM = (3.0, 4.5, 6.0, 7.5, 9.0)
OFFSETS_PX = (-10.0, -5.0, 0.0, 5.0, 10.0)
NOISE_PX = (0.0, 0.5, 1.0, 2.0)
DEGENERACY_NOISE_PX = 0.5  # noise of the degeneracy figure's diagnostic estimates only
N_NOISE_SEEDS = 3  # seeds per start and noise level, epihome's scheme


@dataclass(frozen=True)
class Job:
    """One run: which experiment, its label, the start (deg), and config overrides.

    ``value``: the row's numeric parameter where it has one (3.0 for f = 3 mm, -10 for
    x0 = -10 px); ``paper``: the paper's value or claim for the row, quoted (or None). Runs go
    on for their whole horizon (``duration_s``): converged = inside the tolerance from the last
    entry to the end (the rendered runs, ``resolution`` set, end on arrival). The noise seed
    is also the RANSAC seed, as in ``epihome simulate``, so :func:`job_command` re-runs the
    row.
    """

    group: str
    label: str
    start_deg: tuple[float, float, float]
    homing: dict[str, Any] = field(default_factory=dict)
    vision: dict[str, Any] = field(default_factory=dict)
    duration_s: float = 600.0
    true_scale: bool = False
    ctrl_camera: dict[str, float] | None = None  # PinholeCamera.with_errors(**...)
    scene_seed: int = 0
    scheme: str = "published"  # or "ours" (state filter, terminal phase, lsq observer)
    value: float | None = None
    paper: str | None = None
    resolution: str | None = None  # rendered room at this resolution (images), else points
    tracks: bool = False  # rendered runs: keep the point tracks (the Fig. 12 analogue)

    @property
    def cost(self) -> float:
        """Relative run time, for scheduling the costliest first (measured: a rendered frame
        ~30x a step, a robust step under a wrong focal length ~10x: the structure check)."""
        if self.resolution is not None:
            return 30.0 * self.duration_s
        robust = self.homing.get("solver", "upright") == "upright"
        wrong_f = robust and "focal_mm" in (self.ctrl_camera or {})
        return (10.0 if wrong_f else 1.0) * self.duration_s


def _homing(job: Job) -> dict[str, Any]:
    homing = dict(job.homing)
    noise = float(job.vision.get("noise_px", 0.0))
    homing.setdefault("threshold_px", max(1.0, 3.0 * noise))  # RANSAC threshold for the noise
    homing.setdefault("seed", int(job.vision.get("seed", 0)))
    return homing


def run_job(job: Job) -> tuple[Job, VisionRun | ImageRun]:
    """Execute one job (top level, so worker processes can run it)."""
    if job.resolution is not None:
        return job, _run_images(job)
    scene = reference_scene(job.scene_seed)
    x, z, _ = job.start_deg
    start = _start_rad(job)
    homing = _homing(job)
    if job.true_scale:
        homing["observer"] = NoObserver(y_prior=math.hypot(x, z))
    vision = dict(job.vision)
    cam = PinholeCamera.reference()
    if job.ctrl_camera:
        vision["ctrl_camera"] = cam.with_errors(**job.ctrl_camera)
    make = HomingConfig.ours if job.scheme == "ours" else HomingConfig.published
    run = simulate_vision(
        start,
        scene.points,
        make(**homing),
        VisionConfig(camera=cam, **vision),
        SimConfig(duration=job.duration_s, stop_at_tolerance=False),
    )
    return job, run


def _run_images(job: Job) -> ImageRun:
    """The rendered room at ``job.resolution``: Lucas-Kanade tracks and RANSAC on every frame
    (the image controller), as ``epihome simulate --vision images`` builds it."""
    from epihome.pipeline.image_homing import ImageConfig, ImageHomingController
    from epihome.sim.image_loop import simulate_images
    from epihome.sim.tracks import TrackRecorder
    from epihome.world.room import RoomWorld, world_camera

    cam = world_camera(job.resolution)
    published = job.scheme == "published"
    make = HomingConfig.published if published else HomingConfig.ours
    homing = make(**_homing(job))
    image = ImageConfig.published() if published else ImageConfig()
    with RoomWorld(cam) as world, ImageHomingController(cam, homing, image) as controller:
        tracks = TrackRecorder(controller) if job.tracks else None
        run = simulate_images(_start_rad(job), world, sim=SimConfig(duration=job.duration_s),
                              controller=controller, frame_sink=tracks)  # fmt: skip
    return replace(run, tracks=tracks.log()) if tracks is not None else run


_CTRL_OPTION = {"focal_mm": "--ctrl-focal-mm", "x0": "--ctrl-x0", "y0": "--ctrl-y0"}


def job_command(job: Job) -> str:
    """The ``epihome simulate`` command that runs this job alone (same scene, seeds, settings,
    horizon); ``trajectory.csv`` and ``summary.json`` then hold the row."""
    if job.true_scale:
        raise InvalidParameterError(f"{job.group}/{job.label}: a true-scale run has no CLI form")
    h = _homing(job)
    x, z, phi = job.start_deg
    parts = ["epihome simulate", f"--start={x:g},{z:g},{phi:g}"]
    if job.resolution is not None:  # images end on arrival (the image loop has no horizon mode)
        parts += ["--vision images", f"--resolution {job.resolution}"]
        parts += ["--published"] if job.scheme == "published" else []
        parts += [f"--threshold-px {h['threshold_px']:g}", f"--seed {h['seed']}"]
        return " ".join([*parts, f"--duration {job.duration_s:g}"])
    if job.scheme == "published":
        parts.append("--published")
    if "observer" in h:
        parts.append(f"--observer {h['observer']}")
    if h.get("solver", "upright") != "upright":
        parts.append(f"--solver {h['solver']}")
    for key, val in (job.ctrl_camera or {}).items():
        parts.append(f"{_CTRL_OPTION[key]} {val:g}")
    noise = float(job.vision.get("noise_px", 0.0))
    if noise:
        parts.append(f"--noise-px {noise:g}")
    if job.vision.get("outliers"):
        parts.append(f"--outliers {job.vision['outliers']:g}")
    parts.append(f"--threshold-px {h['threshold_px']:g}")
    parts += [f"--seed {h['seed']}", f"--scene-seed {job.scene_seed}"]
    parts += [f"--duration {job.duration_s:g}", "--horizon"]
    return " ".join(parts)


#: Starts of the real-platform analogue (the paper's Figs. 12-13 give paths of about 1.5-2.5
#: m; these are chosen, not read off them) and its horizon (s): the law with the true state
#: settles (1 mm, 0.1 deg) from them at 248, 259 and 267 s (measured); runs end on arrival.
ROBOT_STARTS_DEG = ((-0.4, -1.6, -10.0), (0.8, -2.0, 20.0), (-1.0, -2.5, -25.0))
ROBOT_DURATION_S = 300.0
ROBOT_RESOLUTION = "800x600"


def published_jobs(quick: bool = False, seed: int = 1, scene_seed: int = 0) -> list[Job]:
    """The runs of every experiment. ``quick``: one start per experiment, short runs, a
    reduced sweep (for tests; the figures then show the beginning of each run). ``seed``:
    the noise (and RANSAC) seed of the noise rows (epihome's scheme: ``seed``, ``seed + 1``,
    ``seed + 2``); ``scene_seed``: the point cloud of every row.

    The calibration rows run twice: ``8point_lsq`` (the linear 8-point on all points, no
    rejection: how the paper's simulations estimate ``E_cv``, Fig. 10) and the robust upright
    solver (what a robot would use)."""
    dur = 20.0 if quick else 450.0  # every run that settles does so by ~330 s (measured)
    full = FULL_STARTS_DEG[:1] if quick else FULL_STARTS_DEG
    obs_starts = OBSERVER_STARTS_DEG[1:] if quick else OBSERVER_STARTS_DEG
    focal = FOCAL_MM[::2] if quick else FOCAL_MM
    offsets = OFFSETS_PX[::2] if quick else OFFSETS_PX
    noise = NOISE_PX[:2] if quick else NOISE_PX
    # the published scheme noise-free, as the paper's simulations; the diagnostic estimates of
    # E_ct and E_cv see 0.5 px noise (the controller does not), as images would give them
    diag = {"diagnostics": True, "diagnostic_noise_px": DEGENERACY_NOISE_PX}
    jobs = [Job("degeneracy", "E entries", FULL_STARTS_DEG[0], vision=diag, duration_s=dur)]
    for s in obs_starts:
        for obs in ("paper", "none", "lsq"):
            jobs.append(Job("observer", obs, s, homing={"observer": obs}, duration_s=dur))
    for s in full:
        jobs.append(Job("full", "noise-free", s, duration_s=dur))
    calib = FULL_STARTS_DEG[2]
    for solver in ("8point_lsq", "upright"):
        tag = "as published" if solver == "8point_lsq" else "robust upright"
        for f in focal:
            jobs.append(Job("calib_focal", f"f = {f:g} mm, {tag}", calib, duration_s=dur,
                            ctrl_camera={"focal_mm": f}, homing={"solver": solver}, value=f,
                            paper=PAPER_FOCAL))  # fmt: skip
        for key in ("x0", "y0"):
            for o in offsets:
                quote = {"x0": PAPER_X0, "y0": PAPER_Y0}[key]
                quote = PAPER_X0_PLUS_10 if (key, o) == ("x0", 10.0) else quote
                jobs.append(Job(f"calib_{key}", f"{key} = {o:+g} px, {tag}", calib,
                                duration_s=dur, ctrl_camera={key: o},
                                homing={"solver": solver}, value=o, paper=quote))  # fmt: skip
    for s in full:
        for n in noise:
            jobs.append(Job("noise", f"{n:g} px", s, duration_s=dur, value=n,
                            vision={"noise_px": n, "outliers": 0.1, "seed": seed}))  # fmt: skip
    for s in full:
        for n in noise:
            for k in range(1 if quick else N_NOISE_SEEDS):
                vis = {"noise_px": n, "outliers": 0.1, "seed": seed + k}
                jobs.append(Job("noise_ours", f"{n:g} px, seed {seed + k}", s, duration_s=dur,
                                scheme="ours", value=n, vision=vis))  # fmt: skip
    for i, s in enumerate(ROBOT_STARTS_DEG[:1] if quick else ROBOT_STARTS_DEG):
        for scheme in ("published", "ours"):
            # quick: 5 s of rendering (a figure, not a result); the first start of epihome's
            # scheme keeps its tracks for the Fig. 12 analogue
            jobs.append(Job("robot", scheme, s, duration_s=5.0 if quick else ROBOT_DURATION_S,
                            scheme=scheme, resolution=ROBOT_RESOLUTION, paper=PAPER_ROBOT,
                            tracks=i == 0 and scheme == "ours"))  # fmt: skip
    return [replace(j, scene_seed=scene_seed) for j in jobs]


def row(job: Job, run: VisionRun | ImageRun) -> dict[str, Any]:
    """The machine-readable record of one run (one row of ``results.json``)."""
    tr = run.trajectory
    m = tr.metrics()
    return {
        "group": job.group,
        "case": job.label,
        "value": job.value,
        "start": list(job.start_deg),
        "scheme": job.scheme,
        "solver": _homing(job).get("solver", "upright"),
        "final_position_error_m": m["final_position_error_m"],
        "final_phi_deg": math.degrees(float(tr.pose[-1, 2])),
        "final_heading_error_deg": m["final_heading_error_deg"],
        "settle_time_s": tr.converge_time_s,
        "stop_reason": tr.stop_reason,
        "paper_value": job.paper,
        "command": None if job.true_scale else job_command(job),
    }


def _fmt(x: Any, digits: int = 4) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:.{digits}g}"
    return str(x)


def _table(runs: Results) -> list[str]:
    """The :func:`row` of each run: settle time (``-``: never settled), the final errors and
    the signed final heading, the whole stop reason, and the paper's value where it has one."""
    out = [
        "| start (x m, z m, phi deg) | case | settle time (s) | final position error (m) | "
        "final phi (deg) | paper | stop reason |",
        "|---|---|---|---|---|---|---|",
    ]
    for job, run in runs:
        rec = row(job, run)
        reason = " ".join(rec["stop_reason"].split()).replace("|", "/")
        out.append(
            f"| {_start_text(job)} | {rec['case']} | {_fmt(rec['settle_time_s'])} | "
            f"{rec['final_position_error_m']:.3g} | {rec['final_phi_deg']:+.3f} | "
            f"{rec['paper_value'] or ''} | {reason} |"
        )
    return out


GROUPS = ("law", "degeneracy", "observer", "full", "calib_focal", "calib_x0", "calib_y0",
          "robot", "noise", "noise_ours")  # fmt: skip


def _run_jobs(jobs: list[Job], workers: int, tick: Callable[[str, list[str]], None]) -> Results:
    """Run the jobs, the costliest first; ``tick(finished, running)`` after each, in the order
    they finish; the results in the jobs' order."""
    order = sorted(range(len(jobs)), key=lambda i: -jobs[i].cost)
    results: dict[int, tuple[Job, VisionRun | ImageRun]] = {}
    if workers <= 1 or len(jobs) <= 1:
        for i in order:
            results[i] = run_job(jobs[i])
            tick(_name(jobs[i]), [])
        return [results[i] for i in range(len(jobs))]
    with process_pool(workers) as pool:
        pending = {pool.submit(run_job, jobs[i]): i for i in order}
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                i = pending.pop(fut)
                results[i] = fut.result()
                running = [_name(jobs[j]) for f, j in pending.items() if f.running()]
                tick(_name(jobs[i]), running)
    return [results[i] for i in range(len(jobs))]


def _name(job: Job) -> str:
    return f"{job.group}: {job.label}"


def reproduce(
    out_dir: str | Path,
    quick: bool = False,
    workers: int | None = None,
    progress: Callable[[int, int, str], None] | None = None,
    only: Sequence[str] | None = None,
    seed: int = 1,
    scene_seed: int = 0,
) -> Path:
    """Run the experiments (all, or the groups in ``only``: see :data:`GROUPS`), write one PNG
    per figure, ``report.md`` and ``results.json`` (one record per row, :func:`row`); return
    the report's path. ``progress(done, total, text)`` after each run, in the order the runs
    finish (``text`` names it and the runs still going)."""
    wanted = set(GROUPS if not only else only)
    unknown = wanted - set(GROUPS)
    if unknown:
        raise InvalidParameterError(
            f"unknown experiment group(s) {sorted(unknown)}; choose from {', '.join(GROUPS)}"
        )
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [j for j in published_jobs(quick, seed, scene_seed) if j.group in wanted]
    total = len(jobs) + ("law" in wanted)
    done = 0
    t0 = time.perf_counter()

    def tick(name: str, running: Sequence[str] = ()) -> None:
        nonlocal done
        done += 1
        if progress:
            more = f" | running: {', '.join(running)}" if running else ""
            progress(done, total, f"{name}{more}")

    law_cfg = SimConfig(duration=60.0 if quick else 900.0)
    law_cases = []
    if "law" in wanted:
        law_cases = run_law_grid(out, config=law_cfg, n_per_side=3 if quick else 5)
        tick("law grid")
    workers = workers or min(2, os.cpu_count() or 1)
    results = _run_jobs(jobs, workers, tick)
    elapsed = time.perf_counter() - t0

    def group(name: str) -> Results:
        return [r for r in results if r[0].group == name]

    points = [j for j in jobs if j.resolution is None]
    duration = points[0].duration_s if points else law_cfg.duration
    rendered = [j for j in jobs if j.resolution is not None]
    robot_s = rendered[0].duration_s if rendered else ROBOT_DURATION_S
    lines = ["# epihome: the published experiments (docs/method.md section 10)", ""]
    lines += [
        "Reference camera 640 x 480 (f mx = 640, f my = 480 px, principal point 0), reference",
        f"scene (150 points, scene seed {scene_seed}), gains k_rho = 0.03, k_phi = 0.1, "
        "k_alpha = 0.2, 12 Hz,",
        "field of view unbounded (as published), upright robust solver for E_cv, planar for",
        f"E_ct0, RANSAC threshold max(1, 3 x noise) px. Every run of points goes on for "
        f"{duration:g} s (law grid {law_cfg.duration:g} s; the rendered runs end on arrival or "
        f"at {robot_s:g} s); settled = inside 1 mm and 0.1 deg from its last "
        "entry to the end of the run (settle time: that entry; '-': not settled at the end). "
        "Final phi is signed. `results.json` has every row, with the `epihome simulate` "
        "command that re-runs it.",
        "",
    ]
    lines += _paper_table(results, law_cases)
    if law_cases:
        lines += _section_law(law_cases)
    if group("degeneracy"):
        lines += _section_degeneracy(out, group("degeneracy"))
    if group("observer"):
        lines += _section_observer(out, group("observer"))
    if group("full"):
        lines += _section_full(out, group("full"))
    for key in ("calib_focal", "calib_x0", "calib_y0"):
        if group(key):
            lines += _section_calibration(out, key, group(key))
    if group("robot"):
        lines += _section_robot(out, group("robot"))
    if group("noise") or group("noise_ours"):
        lines += _section_noise(out, group("noise"), group("noise_ours"))
    lines += ["", f"{len(results)} runs in {elapsed:.0f} s on {workers} worker(s).", ""]
    report = out / "report.md"
    report.write_text("\n".join(lines) + "\n")
    records = [row(j, r) for j, r in results]
    (out / "results.json").write_text(json.dumps({"rows": records}, indent=1) + "\n")
    return report


Results = list[tuple[Job, "VisionRun | ImageRun"]]


def _paper_table(results: Results, law_cases: list) -> list[str]:
    """The report's opening table: paper item | paper value or claim | ours | verdict (and
    its note); every row from :mod:`epihome.experiments.claims`."""
    gains = Gains(0.03, 0.1, 0.2)
    rows = certificate_claims(gains) + [sign_claim()]
    if law_cases:
        rows += law_grid_claims(law_cases)
    by: dict[str, Results] = {}
    for j, r in results:
        by.setdefault(j.group, []).append((j, r))
    if "degeneracy" in by:
        d = _degeneracy_figures(by["degeneracy"][0][1])
        # agrees: E_ct's estimate at least 10x further off at the end than at the start, and
        # E_cv's within 0.02 throughout (about 1 deg of phi = atan2(-E11, -E13))
        ok = d["ct_end_deg"] > 10 * d["ct_start_deg"] and d["cv_dev"] < 0.02
        rows.append(
            Claim(
                "Fig. 6, E_ct against E_cv",
                "E_ct degenerates, E_cv stays defined",
                f"||E_ct|| ends at {d['ratio']:.1e} of its start; its estimate "
                f"{d['ct_start_deg']:.2f} -> {d['ct_end_deg']:.1f} deg off; E_cv's "
                f"within {d['cv_dev']:.2g} throughout",
                AGREES if ok else DIFFERS,
            )
        )
    if "observer" in by:
        runs: dict[tuple[float, float, float], dict[str, Any]] = {}
        for j, r in by["observer"]:
            runs.setdefault(j.start_deg, {})[j.label] = r.trajectory
        rows += observer_claims(runs, gains)
    if "full" in by:
        settled = [r.trajectory for _, r in by["full"]]
        rows.append(
            Claim(
                "Fig. 9, full scheme",
                "converges from the three starts",
                f"{sum(t.converged for t in settled)}/{len(settled)} settled, by "
                f"{_fmt(max((t.converge_time_s or math.inf) for t in settled))} s",
                AGREES if all(t.converged for t in settled) else DIFFERS,
            )
        )
    for key in ("calib_focal", "calib_x0", "calib_y0"):
        lin = [(j, r) for j, r in by.get(key, []) if j.homing.get("solver") == "8point_lsq"]
        robust = [row(j, r) for j, r in by.get(key, []) if j.homing.get("solver") != "8point_lsq"]
        rows += calibration_claims(key, [row(j, r) for j, r in lin], robust,
                                   [r.trajectory for _, r in lin])  # fmt: skip
    for j, r in by.get("robot", []):
        truth = simulate_truth(_start_rad(j), config=SimConfig(duration=j.duration_s))
        frame = float(np.median(r.frame_ms)) if len(r.frame_ms) else math.nan
        rows.append(robot_claim(_start_text(j), j.label, row(j, r), r.trajectory, truth, frame))
    out = [
        "## Against the paper",
        "",
        "Verdicts: agrees / differs / not tested, each from the numbers in its row; after the "
        "colon, what the verdict leaves out.",
        "",
        "| paper item | paper value or claim | ours | verdict |",
        "|---|---|---|---|",
    ]
    out += ["| {} | {} | {} | {} |".format(*c.cells()) for c in rows]
    return out + [""]


def _start_rad(job: Job) -> np.ndarray:
    x, z, phi_deg = job.start_deg
    return np.array([x, z, math.radians(phi_deg)])


def _start_text(job: Job) -> str:
    return "({:g}, {:g}, {:g})".format(*job.start_deg)


def _section_law(law_cases: list) -> list[str]:
    lines = ["## Law only (true state, no vision): Fig. 3", "",
             "Both columns of the paper's Fig. 3 (alpha* = 0 and alpha* = pi for every start) "
             "and the section-3 rule. Behind the target: the starts with z < 0 "
             "(docs/method.md section 3), where alpha* = 0 forced is the paper's left column.",
             "",
             "| phi(0) (deg) | alpha* | converged | starts with cusps | max cusps | median path "
             "(m) | behind: median path (m) | behind: with cusps | behind: max cusps | median "
             "converge time (s) | figure |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for c in law_cases:
        lines.append(f"| {c.phi0_deg:g} | {c.alpha_star} | {c.n_converged}/{c.n_starts} | "
                     f"{c.n_with_cusps} | {c.max_cusps} | {c.median_path_length_m:.2f} | "
                     f"{c.behind_median_path_length_m:.2f} | "
                     f"{c.n_behind_with_cusps}/{c.n_behind} | {c.behind_max_cusps} | "
                     f"{_fmt(c.median_converge_time_s)} | ![]({c.figure.name}) |")  # fmt: skip
    return lines


def _section_degeneracy(out: Path, runs: Results) -> list[str]:
    job, run = runs[0]
    title = (
        f"E entries along the run from {_start_text(job)}, estimates at "
        f"{job.vision.get('diagnostic_noise_px', 0.0):g} px"
    )
    fig = plot_E_entries(run.trajectory.t, run.E_ct_true, run.E_ct_hat, run.E_cv_hat, title)
    fig.savefig(out / "E_entries.png", dpi=100)
    d = _degeneracy_figures(run)
    noise = job.vision.get("diagnostic_noise_px", 0.0)
    lines = ["", "## Degeneracy of E_ct, well-posedness of E_cv", "",
             f"The published scheme, noise-free as the paper's simulations, from "
             f"{_start_text(job)}. The estimates plotted are diagnostics from the same points "
             f"with {noise:g} px noise added (the controller never sees it): E_ct by the "
             f"8-point solver against the target image, E_cv by the upright solver against "
             f"the run's virtual points. ||E_ct|| (metric, true state) "
             f"goes from {d['ct0_m']:.3g} m to {d['ctT_m']:.3g} m ({d['ratio']:.2e} of its "
             f"initial size). The estimated E_ct, as a direction, lies {d['ct_start_deg']:.2f} "
             f"deg from the true one over the first {_EDGE_S:g} s and {d['ct_end_deg']:.1f} deg "
             f"over the last {_EDGE_S:g} s (median): it has become noise. The estimated E_cv "
             f"(normalized by sqrt(E11^2 + E13^2)) stays within {d['cv_dev']:.2g} of the true "
             f"one in every entry for the whole run ({d['cv_missing']} frames without an "
             "estimate).", "",
             "![](E_entries.png)", ""]  # fmt: skip
    return lines + _table(runs[:1])


_EDGE_S = 10.0  # s: the start and end windows of the degeneracy figures


def _degeneracy_figures(run: VisionRun) -> dict[str, float]:
    """The degeneracy run's figures (Fig. 6): the true ||E_ct|| at the start and end, the
    estimated E_ct's direction error over the first and last ``_EDGE_S``, the estimated
    E_cv's largest entry deviation over the run."""
    t = run.trajectory.t
    ct_err = essential_direction_error_deg(run.E_ct_hat, run.E_ct_true)
    cv_dev = cv_entry_deviation(run.E_cv_hat, run.E_cv_true)
    ct0, ctT = (float(np.linalg.norm(run.E_ct_true[i])) for i in (0, -1))
    return {
        "ct0_m": ct0,
        "ctT_m": ctT,
        "ratio": ctT / ct0,
        "ct_start_deg": float(np.nanmedian(ct_err[t <= t[0] + _EDGE_S])),
        "ct_end_deg": float(np.nanmedian(ct_err[t >= t[-1] - _EDGE_S])),
        "cv_dev": float(np.nanmax(cv_dev)),
        "cv_missing": int(np.count_nonzero(np.isnan(cv_dev))),
    }


def _section_observer(out: Path, runs: Results) -> list[str]:
    lines = ["", "## The rho observer", ""]
    rows = []
    names = {"paper": "paper observer", "none": "no observer (rho/rho0)",
             "lsq": "integral LSQ (ours)"}  # fmt: skip
    for s in sorted({j.start_deg for j, _ in runs}):
        these = [(j, r) for j, r in runs if j.start_deg == s]
        tag = "far" if abs(s[1]) > 1 else "near"
        fig = plot_observer([r.trajectory for _, r in these], [names[j.label] for j, _ in these],
                            title=f"observer, start {_start_text(these[0][0])}")  # fmt: skip
        fig.savefig(out / f"observer_{tag}.png", dpi=100)
        lines.append(f"![](observer_{tag}.png)")
        rows += these
    return lines + [""] + _table(rows)


def _section_full(out: Path, runs: Results) -> list[str]:
    fig = plot_runs([r.trajectory for _, r in runs], [_start_text(j) for j, _ in runs],
                    title="full scheme (vision in the loop, noise-free)")  # fmt: skip
    fig.savefig(out / "full_scheme.png", dpi=100)
    lines = ["", "## Full scheme (noise-free)", "", "![](full_scheme.png)", ""]
    lines += _table(runs)
    med = [float(np.median(r.step_ms)) for _, r in runs]
    lines += ["", f"Median wall time per step (perception + estimation + control): "
              f"{', '.join(f'{m:.2f}' for m in med)} ms."]  # fmt: skip
    return lines


_CALIB = {"calib_focal": "focal length (true 6 mm)", "calib_x0": "principal point x0 (true 0 px)",
          "calib_y0": "principal point y0 (true 0 px)"}  # fmt: skip


def _section_calibration(out: Path, key: str, runs: Results) -> list[str]:
    what = _CALIB[key]
    fig = plot_sweep([r.trajectory for _, r in runs], [j.label for j, _ in runs],
                     title=f"controller's {what}, from {_start_text(runs[0][0])}")  # fmt: skip
    fig.savefig(out / f"{key}.png", dpi=100)
    lines = ["", f"## Calibration error: {what}", "", f"![]({key}.png)", ""]
    lines += [
        "As published: `E_cv` by the linear 8-point least squares on all points (no "
        "rejection, as the paper's simulations); robust upright: the structure-enforcing "
        "solver with 1 px RANSAC, which a wrong K breaks (docs/method.md section 11).",
        "",
    ]
    return lines + _table(runs)


def _section_robot(out: Path, runs: Results) -> list[str]:
    lines = ["", "## The real platform, rendered (the paper's Figs. 12-13)", "",
             f"The rendered room at {ROBOT_RESOLUTION}, the image controller (SIFT matches to "
             "the target image once, then Lucas-Kanade tracks and RANSAC on the essential "
             "matrix every frame), 12 Hz, the reference gains; the published scheme (paper "
             "observer, no replenishment) and epihome's (state filter, terminal phase, "
             "integral scale, replenished and re-anchored tracks, P3-DX limits). Three starts "
             f"chosen of the paper's size; runs end on arrival or after {ROBOT_DURATION_S:g} s "
             "(the law with the true state settles from them by 267 s). The paper reports no "
             "number but a final error 'around several centimeters'.", ""]  # fmt: skip
    for scheme in ("published", "ours"):
        these = [(j, r) for j, r in runs if j.scheme == scheme]
        if not these:
            continue
        fig = plot_runs([r.trajectory for _, r in these], [_start_text(j) for j, _ in these],
                        title=f"rendered room {ROBOT_RESOLUTION}, {scheme} scheme")  # fmt: skip
        fig.savefig(out / f"robot_{scheme}.png", dpi=100)
        lines += [f"![](robot_{scheme}.png)", ""]
    lines += _table(runs)
    arrived = [(j, r) for j, r in runs if r.trajectory.stop_reason == "arrived"]
    if arrived:
        lines += [
            "",
            "'arrived' is the controller's own arrival, confirmed by the image (within "
            "its uncertainty, a few mm here: so no settle time inside 1 mm); arrival "
            "times: "
            + "; ".join(
                f"{_start_text(j)} {j.scheme}: {r.trajectory.t[-1]:.0f} s" for j, r in arrived
            )
            + ".",
        ]
    frame = [(j, np.asarray(r.frame_ms), np.asarray(r.render_ms)) for j, r in runs]
    lines += ["", "Controller time per frame (median / 95th percentile, ms; without rendering) "
              "and the rate it allows against the paper's 12 Hz: " + "; ".join(
                  f"{_start_text(j)} {j.scheme}: {np.median(f):.0f} / "
                  f"{np.percentile(f, 95):.0f} ms ({1e3 / np.median(f):.0f} Hz)"
                  for j, f, _ in frame if f.size) + ". Rendering a frame took a median "
              f"{np.median(np.concatenate([r for *_, r in frame])):.0f} ms more."]  # fmt: skip
    logged = [(j, r) for j, r in runs if r.tracks is not None]
    if logged:
        j, r = logged[0]
        fig = plot_tracks(r.tracks, title=f"rendered room, {j.scheme} scheme, start "
                          f"{_start_text(j)}")  # fmt: skip
        fig.savefig(out / "tracks.png", dpi=90)
        lines += ["", "### Fig. 12 analogue: initial features, virtual points, point tracks",
                  "", f"From {_start_text(j)}, {j.scheme} scheme: the target image's features "
                  "matched at the start, the same points in the first image with the path of "
                  "every track over the run (replenished tracks included), and the virtual "
                  "points: the transfer of the matches into the virtual view above the "
                  "target (the box is the camera's 800 x 600 frame).", "", "![](tracks.png)",
                  ""]  # fmt: skip
    return lines


def _section_noise(out: Path, published: Results, ours: Results) -> list[str]:
    seeds = sorted({j.vision["seed"] for j, _ in published})
    lines = ["", "# Beyond the paper (the paper has no noise simulation)", "",
             f"## Image noise (10% outliers), published scheme (seed {seeds[0] if seeds else '-'})",
             ""]  # fmt: skip
    lines += _table(published)
    lines += ["", "The published scheme is not expected to settle under noise "
              "(docs/method.md section 11): alpha is unobservable near the target, the "
              "transfer turns image noise into a fixed position bias and the paper's "
              "observer differentiates noise.", ""]  # fmt: skip
    n_seeds = len({j.vision["seed"] for j, _ in ours})
    lines += [f"## Image noise (10% outliers), epihome's scheme ({n_seeds} seeds per start)",
              "", "State filter, terminal phase, the integral scale estimator (`lsq`) and the "
              "virtual view at Y = 0.25 x the median scene depth, at most 0.2 rho0 (instead "
              "of Y = rho0). "
              "Median and worst over the seeds.", "",
              "| start (x m, z m, phi deg) | noise (px) | position error median / worst (m) | "
              "heading error median / worst (deg) | settled | stop reasons |",
              "|---|---|---|---|---|---|"]  # fmt: skip
    for s in sorted({j.start_deg for j, _ in ours}):
        for n in sorted({j.vision["noise_px"] for j, _ in ours}):
            rs = [row(j, r) for j, r in ours if j.start_deg == s and j.vision["noise_px"] == n]
            pos = [rec["final_position_error_m"] for rec in rs]
            head = [rec["final_heading_error_deg"] for rec in rs]
            settled = sum(rec["settle_time_s"] is not None for rec in rs)
            reasons = sorted({" ".join(rec["stop_reason"].split()) for rec in rs})
            lines.append(f"| ({s[0]:g}, {s[1]:g}, {s[2]:g}) | {n:g} | {np.median(pos):.4f} / "
                         f"{max(pos):.4f} | {np.median(head):.3f} / {max(head):.3f} | "
                         f"{settled}/{len(rs)} | {', '.join(reasons)} |")  # fmt: skip

    def errors(runs: Results) -> list[tuple[float, float, float]]:
        recs = [(j.value, row(j, r)) for j, r in runs]
        return [(v, rec["final_position_error_m"], rec["final_heading_error_deg"])
                for v, rec in recs]  # fmt: skip

    fig = plot_noise_errors(errors(published), errors(ours))
    fig.savefig(out / "noise_errors.png", dpi=100)
    return lines + ["", "![](noise_errors.png)", ""]
