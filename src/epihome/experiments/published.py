"""Every published experiment of method.md section 10, run by ``epihome reproduce``.

The experiments are a list of independent jobs (one closed-loop run each) executed in worker
processes; this module only defines them, collects the results, draws the figures and writes
``report.md``. The math lives in the stages and in :mod:`epihome.sim`.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from epihome.errors import InvalidParameterError
from epihome.experiments._pool import process_pool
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
from epihome.plotting.trajectory import plot_runs
from epihome.sim.truth import SimConfig
from epihome.sim.vision import VisionConfig, VisionRun, simulate_vision

FULL_STARTS_DEG = ((-4.0, -6.0, -50.0), (-2.0, -10.0, 0.0), (3.0, -8.0, 40.0))
OBSERVER_STARTS_DEG = ((-2.0, 5.0, 45.0), (-0.2, 0.3, 45.0))
FOCAL_MM = (3.0, 4.5, 6.0, 7.5, 9.0)
OFFSETS_PX = (-10.0, -5.0, 0.0, 5.0, 10.0)
NOISE_PX = (0.0, 0.5, 1.0, 2.0)
NOISE_SEEDS = (1, 2, 3)


@dataclass(frozen=True)
class Job:
    """One run: which experiment, its label, the start (deg), and config overrides."""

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


def run_job(job: Job) -> tuple[Job, VisionRun]:
    """Execute one job (top level, so worker processes can run it)."""
    scene = reference_scene(job.scene_seed)
    x, z, phi_deg = job.start_deg
    start = np.array([x, z, math.radians(phi_deg)])
    homing = dict(job.homing)
    if job.true_scale:
        homing["observer"] = NoObserver(y_prior=math.hypot(x, z))
    vision = dict(job.vision)
    cam = PinholeCamera.reference()
    if job.ctrl_camera:
        vision["ctrl_camera"] = cam.with_errors(**job.ctrl_camera)
    noise = float(vision.get("noise_px", 0.0))
    homing.setdefault("threshold_px", max(1.0, 3.0 * noise))  # RANSAC threshold for the noise
    make = HomingConfig.ours if job.scheme == "ours" else HomingConfig.published
    run = simulate_vision(
        start,
        scene.points,
        make(**homing),
        VisionConfig(camera=cam, **vision),
        SimConfig(duration=job.duration_s),
    )
    return job, run


def published_jobs(quick: bool = False) -> list[Job]:
    """The runs of every experiment. ``quick``: one start per experiment, short runs, a
    reduced sweep (for tests; the figures then show the beginning of each run)."""
    dur = 20.0 if quick else 450.0  # every run that settles does so by ~330 s (measured)
    full = FULL_STARTS_DEG[:1] if quick else FULL_STARTS_DEG
    obs_starts = OBSERVER_STARTS_DEG[1:] if quick else OBSERVER_STARTS_DEG
    focal = FOCAL_MM[::2] if quick else FOCAL_MM
    offsets = OFFSETS_PX[::2] if quick else OFFSETS_PX
    noise = NOISE_PX[:2] if quick else NOISE_PX
    # a run *to the target* (the paper's observer diverges under this noise: see the noise table)
    jobs = [Job("degeneracy", "E entries", FULL_STARTS_DEG[0], homing={"observer": "lsq"},
                vision={"noise_px": 0.5, "diagnostics": True}, duration_s=dur)]  # fmt: skip
    for s in obs_starts:
        for obs in ("paper", "none", "lsq"):
            jobs.append(Job("observer", obs, s, homing={"observer": obs}, duration_s=dur))
    for s in full:
        jobs.append(Job("full", "noise-free", s, duration_s=dur))
    calib = FULL_STARTS_DEG[2]
    for f in focal:
        jobs.append(Job("calib_focal", f"f = {f:g} mm", calib, duration_s=dur,
                        ctrl_camera={"focal_mm": f}))  # fmt: skip
    for key in ("x0", "y0"):
        for o in offsets:
            jobs.append(Job(f"calib_{key}", f"{key} = {o:+g} px", calib, duration_s=dur,
                            ctrl_camera={key: o}))  # fmt: skip
    for s in full:
        for n in noise:
            jobs.append(Job("noise", f"{n:g} px", s, duration_s=dur,
                            vision={"noise_px": n, "outliers": 0.1, "seed": 1}))  # fmt: skip
    for s in full:
        for n in noise:
            for seed in NOISE_SEEDS[: 1 if quick else None]:
                jobs.append(Job("noise_ours", f"{n:g} px", s, duration_s=dur, scheme="ours",
                                vision={"noise_px": n, "outliers": 0.1, "seed": seed}))  # fmt: skip
    return jobs


def _outcome(run: VisionRun) -> dict[str, Any]:
    tr = run.trajectory
    m = tr.metrics()
    return {
        "final_position_error_m": m["final_position_error_m"],
        "final_heading_error_deg": m["final_heading_error_deg"],
        "converge_time_s": m["converge_time_s"],
        "stop_reason": tr.stop_reason,
    }


def _fmt(x: Any, digits: int = 4) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:.{digits}g}"
    return str(x)


def _table(rows: list[tuple[str, str, VisionRun]]) -> list[str]:
    out = [
        "| start (x m, z m, phi deg) | case | final position error (m) | final heading error "
        "(deg) | converge time (s) | stop reason |",
        "|---|---|---|---|---|---|",
    ]
    for start, label, run in rows:
        o = _outcome(run)
        reason = o["stop_reason"].split(":")[0]
        out.append(
            f"| {start} | {label} | {_fmt(o['final_position_error_m'])} | "
            f"{_fmt(o['final_heading_error_deg'])} | {_fmt(o['converge_time_s'])} | {reason} |"
        )
    return out


GROUPS = ("law", "degeneracy", "observer", "full", "calib_focal", "calib_x0", "calib_y0",
          "noise", "noise_ours")  # fmt: skip


def reproduce(
    out_dir: str | Path,
    quick: bool = False,
    workers: int | None = None,
    progress: Callable[[int, int, str], None] | None = None,
    only: Sequence[str] | None = None,
) -> Path:
    """Run the experiments (all, or the groups in ``only``: see :data:`GROUPS`), write one PNG
    per figure and ``report.md``; return its path."""
    wanted = set(GROUPS if not only else only)
    unknown = wanted - set(GROUPS)
    if unknown:
        raise InvalidParameterError(
            f"unknown experiment group(s) {sorted(unknown)}; choose from {', '.join(GROUPS)}"
        )
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [j for j in published_jobs(quick) if j.group in wanted]
    total = len(jobs) + ("law" in wanted)
    done = 0

    def tick(name: str) -> None:
        nonlocal done
        done += 1
        if progress:
            progress(done, total, name)

    law_cfg = SimConfig(duration=60.0 if quick else 900.0)
    law_cases = []
    if "law" in wanted:
        law_cases = run_law_grid(out, config=law_cfg, n_per_side=3 if quick else 5)
        tick("law grid")
    workers = workers or min(2, os.cpu_count() or 1)
    results: list[tuple[Job, VisionRun]] = []
    if workers > 1 and len(jobs) > 1:
        with process_pool(workers) as pool:
            for res in pool.map(run_job, jobs):
                results.append(res)
                tick(f"{res[0].group}: {res[0].label}")
    else:
        for job in jobs:
            results.append(run_job(job))
            tick(f"{job.group}: {job.label}")

    def group(name: str) -> list[tuple[Job, VisionRun]]:
        return [r for r in results if r[0].group == name]

    duration = jobs[0].duration_s if jobs else law_cfg.duration
    lines = ["# epihome: the published experiments (method.md section 10)", ""]
    lines += [
        "Reference camera 640 x 480 (f mx = 640, f my = 480 px, principal point 0), reference",
        "scene (150 points, seed 0), gains k_rho = 0.03, k_phi = 0.1, k_alpha = 0.2, 12 Hz,",
        "field of view unbounded (as published), upright robust solver for E_cv, planar for",
        f"E_ct0, RANSAC threshold max(1, 3 x noise) px. Runs limited to {duration:g} s (law "
        f"grid {law_cfg.duration:g} s); converged = within 1 mm and 0.1 deg.",
        "",
    ]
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
    if group("noise") or group("noise_ours"):
        lines += _section_noise(out, group("noise"), group("noise_ours"))
    report = out / "report.md"
    report.write_text("\n".join(lines) + "\n")
    return report


Results = list[tuple[Job, VisionRun]]


def _start_text(job: Job) -> str:
    return "({:g}, {:g}, {:g})".format(*job.start_deg)


def _section_law(law_cases: list) -> list[str]:
    lines = ["## Law only (true state, no vision)", ""]
    lines += ["| phi(0) (deg) | alpha* | converged | max cusps | median converge time (s) | "
              "figure |", "|---|---|---|---|---|---|"]  # fmt: skip
    for c in law_cases:
        lines.append(f"| {c.phi0_deg:g} | {c.alpha_star} | {c.n_converged}/{c.n_starts} | "
                     f"{c.max_cusps} | {_fmt(c.median_converge_time_s)} | "
                     f"![]({c.figure.name}) |")  # fmt: skip
    return lines


def _section_degeneracy(out: Path, runs: Results) -> list[str]:
    job, run = runs[0]
    title = f"E entries along the run from {_start_text(job)}, 0.5 px noise"
    fig = plot_E_entries(run.trajectory.t, run.E_ct_true, run.E_ct_hat, run.E_cv_hat, title)
    fig.savefig(out / "E_entries.png", dpi=100)
    ct0 = np.linalg.norm(run.E_ct_true[0])
    ctT = np.linalg.norm(run.E_ct_true[-1])
    cv_s = np.hypot(run.E_cv_hat[:, 0, 0], run.E_cv_hat[:, 0, 2])
    lines = ["", "## Degeneracy of E_ct, well-posedness of E_cv", "",
             f"Published scheme with the lsq observer, from {_start_text(job)}, 0.5 px noise. "
             f"||E_ct|| (metric, true state) "
             f"goes from {ct0:.3g} m to {ctT:.3g} m ({ctT / ct0:.2e} of its initial size); "
             f"the estimated E_cv keeps sqrt(E11^2 + E13^2) = 1 (min over the run "
             f"{np.nanmin(cv_s):.3g}) and its other entries bounded.", "",
             "![](E_entries.png)", ""]  # fmt: skip
    return lines + _table([(_start_text(job), "0.5 px", run)])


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
        rows += [(_start_text(j), j.label, r) for j, r in these]
    return lines + [""] + _table(rows)


def _section_full(out: Path, runs: Results) -> list[str]:
    fig = plot_runs([r.trajectory for _, r in runs], [_start_text(j) for j, _ in runs],
                    title="full scheme (vision in the loop, noise-free)")  # fmt: skip
    fig.savefig(out / "full_scheme.png", dpi=100)
    lines = ["", "## Full scheme (noise-free)", "", "![](full_scheme.png)", ""]
    lines += _table([(_start_text(j), j.label, r) for j, r in runs])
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
    return lines + _table([(_start_text(j), j.label, r) for j, r in runs])


def _section_noise(out: Path, published: Results, ours: Results) -> list[str]:
    lines = ["", "## Image noise (10% outliers), published scheme (seed 1)", ""]
    lines += _table([(_start_text(j), j.label, r) for j, r in published])
    lines += ["", "The published scheme is not expected to settle under noise (method.md "
              "section 11): alpha is unobservable near the target, the transfer turns image "
              "noise into a fixed position bias and the paper's observer differentiates "
              "noise.", ""]  # fmt: skip
    n_seeds = len({j.vision["seed"] for j, _ in ours})
    lines += [f"## Image noise (10% outliers), epihome's scheme ({n_seeds} seeds per start)",
              "", "State filter, terminal phase, the integral scale estimator (`lsq`) and the "
              "virtual view at Y = 0.25 x the median scene depth, at most 0.2 rho0 (instead "
              "of Y = rho0). "
              "Median and worst over the seeds.", "",
              "| start (x m, z m, phi deg) | noise (px) | position error median / worst (m) | "
              "heading error median / worst (deg) | stop reasons |",
              "|---|---|---|---|---|"]  # fmt: skip
    for s in sorted({j.start_deg for j, _ in ours}):
        for n in sorted({j.vision["noise_px"] for j, _ in ours}):
            rs = [r for j, r in ours if j.start_deg == s and j.vision["noise_px"] == n]
            pos = [_outcome(r)["final_position_error_m"] for r in rs]
            head = [_outcome(r)["final_heading_error_deg"] for r in rs]
            reasons = sorted({_outcome(r)["stop_reason"].split(":")[0] for r in rs})
            lines.append(f"| ({s[0]:g}, {s[1]:g}, {s[2]:g}) | {n:g} | {np.median(pos):.4f} / "
                         f"{max(pos):.4f} | {np.median(head):.3f} / {max(head):.3f} | "
                         f"{', '.join(reasons)} |")  # fmt: skip
    fig = plot_noise_errors(
        [(j.vision["noise_px"], _outcome(r)["final_position_error_m"]) for j, r in published],
        [(j.vision["noise_px"], _outcome(r)["final_position_error_m"]) for j, r in ours],
    )
    fig.savefig(out / "noise_errors.png", dpi=100)
    return lines + ["", "![](noise_errors.png)", ""]
