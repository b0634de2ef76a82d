"""``epihome sweep``: many closed loops on Dask, one Parquet row a run.

The runs of a sweep file (:mod:`epihome.experiments.sweep_config`) go to a Dask cluster
(``dask.distributed``) as tasks: a ``LocalCluster`` of one single-threaded worker process a
core when no scheduler is given, or any running cluster (``tcp://HOST:PORT``). A task is one
run in the points and images modes (seconds to minutes each: the per-task overhead, a few
milliseconds, does not matter), and a batch of runs in the truth mode, where the batch
simulator (:func:`epihome.sim.truth.simulate_batch`) moves thousands of robots in one array
program. A truth batch holds runs of one gain and limit setting, and its size is the setting's
run count over four tasks a worker (so that the work balances and the progress moves), at
least :data:`MIN_TRUTH_BATCH` robots (below it the per-step NumPy overhead dominates) and at
most :data:`MAX_TRUTH_BATCH` (memory: about 1 kB a robot).

Every finished task is written at once as a Parquet file under ``OUT/parts/``, so an
interrupted sweep loses no finished row and ``resume=True`` runs only the runs whose rows are
missing. A run's randomness comes from its own ``seed`` axis value, never from a worker, so
the rows are the same on any number of workers (the wall time apart). Dask reruns the tasks
of a worker that dies. At the end ``OUT/runs.parquet`` holds every row in the expansion order
and ``OUT/sweep.json`` the file's table, the counts, the versions and the commit.

Outcome columns (:data:`OUTCOME_COLUMNS`): ``stop_reason`` (``converged``: the simulator's
arrival tolerance, 1 mm and 0.1 deg; ``arrived``: the controller declared arrival; ``horizon``
/ ``time limit``; a stop status with its message; ``error: ...`` when the run raised),
``success`` (the final pose within the file's ``[success]`` tolerance), the final position
and heading errors, ``settle_time_s`` (when the run ended by arrival; None otherwise), the
path length, cusps (reversals of ``v``), peak ``|v|`` and ``|omega|``, the run's wall time,
the commit and epihome's version.
"""

from __future__ import annotations

import json
import logging
import math
import platform
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from epihome.errors import InvalidParameterError
from epihome.experiments.sweep_config import AXES, POINTS_ONLY, Run, SweepConfig

MIN_TRUTH_BATCH = 256
MAX_TRUTH_BATCH = 20_000
TASKS_PER_WORKER = 4
#: the columns of a run (its axes) and of its outcome, with their Arrow types
RUN_COLUMNS: dict[str, str] = {
    "index": "int64", "run_id": "string", "start_x_m": "float64", "start_z_m": "float64",
    "start_phi_deg": "float64",
    **{k: ("string" if k in ("mode", "controller", "scene", "fov", "resolution")
           else "int64" if k == "seed" else "float64") for k in AXES},
}  # fmt: skip
OUTCOME_COLUMNS: dict[str, str] = {
    "stop_reason": "string", "success": "bool", "final_position_error_m": "float64",
    "final_heading_error_deg": "float64", "settle_time_s": "float64", "path_length_m": "float64",
    "cusps": "int64", "peak_abs_v_m_s": "float64", "peak_abs_omega_rad_s": "float64",
    "wall_s": "float64", "commit": "string", "epihome_version": "string",
}  # fmt: skip
ARRIVALS = ("converged", "arrived")


@dataclass(frozen=True)
class Settings:
    """What every task of a sweep shares."""

    horizon_s: float
    success_position_m: float
    success_heading_deg: float
    commit: str | None
    version: str


@dataclass(frozen=True)
class Chunk:
    """One task: the runs it does (one, or a truth batch)."""

    key: str
    runs: tuple[Run, ...]


@dataclass
class SweepResult:
    """A finished (or resumed) sweep: where its rows are and how many."""

    out: Path
    rows_path: Path
    n_runs: int
    n_ran: int  # runs this call ran (the others were already written)
    wall_s: float
    workers: int


def schema() -> Any:
    """The Arrow schema of a row (run columns, then outcome columns)."""
    import pyarrow as pa

    types = {"int64": pa.int64(), "float64": pa.float64(), "string": pa.string(),
             "bool": pa.bool_()}  # fmt: skip
    cols = {**RUN_COLUMNS, **OUTCOME_COLUMNS}
    return pa.schema([(k, types[t]) for k, t in cols.items()])


# ---------------------------------------------------------------------- one run
def _homing(axes: dict[str, Any]) -> Any:
    from epihome.control.law import Gains
    from epihome.control.limits import RobotLimits
    from epihome.pipeline.config import HomingConfig

    make = HomingConfig.published if axes["controller"] == "published" else HomingConfig.ours
    kw: dict[str, Any] = {}
    if axes["controller"] == "aicardi":  # epihome's state, the baseline law
        kw = {"law": "aicardi", "terminal_phase": False}
    elif axes["controller"] == "pbvs":  # its settings: solver, threshold, seed, gains, limits
        kw = {"terminal_phase": False, "state_filter": False}
    elif axes["controller"] == "homography":  # no observer to filter; the terminal phase on
        kw = {"state_filter": False}
    kw |= {
        "threshold_px": max(1.0, 3.0 * float(axes["noise_px"] or 0.0)),  # RANSAC for the noise
        "seed": int(axes["seed"] or 0),
    }
    gains = {k: axes[k] for k in ("k_rho", "k_phi", "k_alpha") if axes[k] is not None}
    if gains:
        kw["gains"] = Gains(**gains)
    if axes["v_max"] is not None or axes["omega_max_deg"] is not None:
        lim = {}
        if axes["v_max"] is not None:
            lim["v_max"] = axes["v_max"]
        if axes["omega_max_deg"] is not None:
            lim["omega_max"] = math.radians(axes["omega_max_deg"])
        kw["limits"] = RobotLimits(**lim)
    return make(**kw)


def _ctrl_camera(cam: Any, axes: dict[str, Any]) -> Any:
    errs = {"focal_mm": axes["focal_mm"], "x0": axes["x0_px"], "y0": axes["y0_px"]}
    errs = {k: v for k, v in errs.items() if v is not None}
    return cam.with_errors(**errs) if errs else None


def _outcome(tr: Any, settings: Settings) -> dict[str, Any]:
    m = tr.metrics()
    arrived = tr.stop_reason in ARRIVALS
    return {
        "stop_reason": tr.stop_reason,
        "success": bool(m["final_position_error_m"] <= settings.success_position_m
                        and m["final_heading_error_deg"] <= settings.success_heading_deg),
        "final_position_error_m": m["final_position_error_m"],
        "final_heading_error_deg": m["final_heading_error_deg"],
        "settle_time_s": float(tr.t[-1]) if arrived else None,
        "path_length_m": m["path_length_m"], "cusps": int(m["cusps"]),
        "peak_abs_v_m_s": m["peak_abs_v_m_s"], "peak_abs_omega_rad_s": m["peak_abs_omega_rad_s"],
    }  # fmt: skip


def _start_rad(run: Run) -> np.ndarray:
    return np.array([run.start_x_m, run.start_z_m, math.radians(run.start_phi_deg)])


def _undefined(exc: Exception) -> dict[str, Any]:
    """The row of a run whose controller does not apply (it never moved): no final error."""
    return {
        "stop_reason": f"undefined: {' '.join(str(exc).split())}", "success": False,
        "final_position_error_m": None, "final_heading_error_deg": None, "settle_time_s": None,
        "path_length_m": None, "cusps": 0, "peak_abs_v_m_s": 0.0, "peak_abs_omega_rad_s": 0.0,
    }  # fmt: skip


def run_points(run: Run, settings: Settings) -> dict[str, Any]:
    """One points-mode run (the scene's 150 points, projected: the reference cloud, or the
    same points on one wall)."""
    from epihome.errors import UndefinedControllerError
    from epihome.perception.camera import PinholeCamera
    from epihome.perception.scene import PLANE_DISTANCE_M, planar_scene, reference_scene
    from epihome.sim.truth import SimConfig
    from epihome.sim.vision import VisionConfig, simulate_vision

    a = run.axes
    cam = PinholeCamera.reference()
    scene = planar_scene(0) if a["scene"] == "plane" else reference_scene(0)
    homing = _homing(a)
    controller: Any = None
    if a["controller"] == "pbvs":  # the baseline without a virtual target
        from epihome.pipeline.pbvs import EctServoController

        controller = EctServoController(homing, rho0_m=math.hypot(run.start_x_m, run.start_z_m))
    elif a["controller"] == "homography":  # the plane's true distance, as pbvs's true rho0
        from epihome.pipeline.homography import HomographyServoController

        controller = HomographyServoController(homing, plane_distance_m=PLANE_DISTANCE_M)
    vision = VisionConfig(camera=cam, ctrl_camera=_ctrl_camera(cam, a), noise_px=a["noise_px"],
                          outliers=a["outliers"], fov=a["fov"], seed=int(a["seed"]))  # fmt: skip
    try:
        tr = simulate_vision(
            _start_rad(run), scene.points, homing, vision,
            SimConfig(duration=settings.horizon_s, stop_at_tolerance=True), controller=controller,
        ).trajectory  # fmt: skip
    except UndefinedControllerError as exc:
        return _undefined(exc)
    return _outcome(tr, settings)


def run_images(run: Run, settings: Settings) -> dict[str, Any]:
    """One run in the rendered room at the run's ``resolution`` (the image controller)."""
    from epihome.pipeline.image_homing import ImageConfig, ImageHomingController
    from epihome.sim.image_loop import simulate_images
    from epihome.sim.truth import SimConfig
    from epihome.world.room import RoomWorld, world_camera

    a = run.axes
    if a["controller"] in POINTS_ONLY:
        raise InvalidParameterError(
            f"{a['controller']} runs in the points mode only (no image front end)"
        )
    cam = world_camera(a["resolution"])
    ctrl_cam = _ctrl_camera(cam, a) or cam
    image = ImageConfig.published() if a["controller"] == "published" else ImageConfig()
    with RoomWorld(cam) as world, ImageHomingController(ctrl_cam, _homing(a), image) as ctl:
        tr = simulate_images(_start_rad(run), world, controller=ctl,
                             sim=SimConfig(duration=settings.horizon_s)).trajectory  # fmt: skip
    return _outcome(tr, settings)


def run_truth(runs: tuple[Run, ...], settings: Settings) -> list[dict[str, Any]]:
    """A batch of truth-mode runs of one gain and limit setting: the law on the true state,
    every robot in one array program."""
    from epihome.control.aicardi import AicardiGains, AicardiLaw
    from epihome.control.law import Gains, PolarLaw, Saturation
    from epihome.robot.kinematics import wrap_angle
    from epihome.sim.truth import SimConfig, simulate_batch

    a = runs[0].axes
    gains = Gains(**{k: a[k] for k in ("k_rho", "k_phi", "k_alpha") if a[k] is not None})
    sat = None
    if a["v_max"] is not None or a["omega_max_deg"] is not None:
        w_max = math.radians(a["omega_max_deg"]) if a["omega_max_deg"] is not None else math.inf
        sat = Saturation(v_max=a["v_max"] or math.inf, omega_max=w_max)
    if a["controller"] == "aicardi":
        law: Any = AicardiLaw(AicardiGains.from_gains(gains), sat)
    else:
        law = PolarLaw(gains, sat)
    starts = np.array([_start_rad(r) for r in runs])
    res = simulate_batch(starts, law, SimConfig(duration=settings.horizon_s), record=False)
    pos_err = np.hypot(res.final_pose[:, 0], res.final_pose[:, 1])
    head_err = np.degrees(np.abs(wrap_angle(res.final_pose[:, 2])))
    ok = (pos_err <= settings.success_position_m) & (head_err <= settings.success_heading_deg)
    out = []
    for i in range(len(runs)):
        k = int(res.converge_step[i])
        out.append({
            "stop_reason": "converged" if k >= 0 else "time limit", "success": bool(ok[i]),
            "final_position_error_m": float(pos_err[i]),
            "final_heading_error_deg": float(head_err[i]),
            "settle_time_s": float(res.t[k]) if k >= 0 else None,
            "path_length_m": float(res.path_length_m[i]), "cusps": int(res.cusps[i]),
            "peak_abs_v_m_s": float(res.peak_v[i]),
            "peak_abs_omega_rad_s": float(res.peak_omega[i]),
        })  # fmt: skip
    return out


def run_chunk(chunk: Chunk, settings: Settings) -> list[dict[str, Any]]:
    """A task: the rows of ``chunk``'s runs. A run that raises gives a row whose stop reason
    is ``error: ...`` (the sweep goes on); the wall time of a batch is shared by its runs."""
    tic = time.perf_counter()
    stamp = {"commit": settings.commit, "epihome_version": settings.version}
    first = chunk.runs[0].axes["mode"]
    if first == "truth":
        try:
            outcomes = run_truth(chunk.runs, settings)
        except Exception as exc:  # noqa: BLE001 (a row says what went wrong)
            outcomes = [_error(exc)] * len(chunk.runs)
        wall = (time.perf_counter() - tic) / len(chunk.runs)
        return [{**r.row(), **o, "wall_s": wall, **stamp}
                for r, o in zip(chunk.runs, outcomes, strict=True)]  # fmt: skip
    rows = []
    for r in chunk.runs:
        t0 = time.perf_counter()
        try:
            o = run_images(r, settings) if first == "images" else run_points(r, settings)
        except Exception as exc:  # noqa: BLE001
            o = _error(exc)
        rows.append({**r.row(), **o, "wall_s": time.perf_counter() - t0, **stamp})
    return rows


def _error(exc: Exception) -> dict[str, Any]:
    empty = {k: None for k in OUTCOME_COLUMNS if k not in ("stop_reason", "success")}
    return {"stop_reason": f"error: {type(exc).__name__}: {exc}", "success": False, **empty}


# ---------------------------------------------------------------------- the tasks
def chunks(runs: list[Run], n_workers: int) -> list[Chunk]:
    """The tasks of ``runs``: one a points or images run, truth runs batched by setting (see
    the module docstring for the batch size)."""
    out: list[Chunk] = []
    groups: dict[str, list[Run]] = {}
    for r in runs:
        if r.axes["mode"] == "truth":
            groups.setdefault(json.dumps(r.axes, sort_keys=True), []).append(r)
        else:
            out.append(Chunk(r.run_id, (r,)))
    for group in groups.values():
        size = math.ceil(len(group) / (TASKS_PER_WORKER * max(1, n_workers)))
        size = min(MAX_TRUTH_BATCH, max(MIN_TRUTH_BATCH, size))
        for i in range(0, len(group), size):
            part = tuple(group[i : i + size])
            out.append(Chunk(f"{part[0].run_id}-{len(part)}", part))
    # the slow ones first, so that the last tasks are short
    return sorted(out, key=lambda c: {"images": 0, "points": 1, "truth": 2}[c.runs[0].axes["mode"]])


# ---------------------------------------------------------------------- storage
def _write_part(out: Path, key: str, rows: list[dict[str, Any]]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    parts = out / "parts"
    parts.mkdir(parents=True, exist_ok=True)
    tmp = parts / f".{key}.parquet.tmp"
    pq.write_table(pa.Table.from_pylist(rows, schema=schema()), tmp)
    tmp.replace(parts / f"{key}.parquet")  # a reader never sees half a part


def read_parts(out: Path) -> Any:
    """Every row written under ``OUT/parts/`` so far (an Arrow table, unordered)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    files = sorted((out / "parts").glob("*.parquet"))
    if not files:
        return schema().empty_table()
    return pa.concat_tables([pq.read_table(f, schema=schema()) for f in files])


def read_rows(out: str | Path) -> list[dict[str, Any]]:
    """The rows of a finished sweep (``OUT/runs.parquet``), in the expansion order."""
    import pyarrow.parquet as pq

    path = Path(out) / "runs.parquet"
    if not path.is_file():
        raise InvalidParameterError(f"{path} does not exist: run `epihome sweep` with --out {out}")
    return pq.read_table(path).to_pylist()


def provenance() -> tuple[str | None, dict[str, str]]:
    """The checkout's commit (``git describe --always --dirty``; None outside a git checkout)
    and the versions of the packages a row depends on."""
    here = Path(__file__).resolve().parent
    try:
        commit = subprocess.run(
            ["git", "describe", "--always", "--dirty", "--abbrev=12"], cwd=here,
            capture_output=True, text=True, timeout=10, check=True,
        ).stdout.strip() or None  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        commit = None
    versions = {"python": platform.python_version()}
    for pkg in ("epihome", "numpy", "scipy", "opencv-python-headless", "dask", "distributed",
                "pyarrow"):  # fmt: skip
        try:
            versions[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            continue
    return commit, versions


# ---------------------------------------------------------------------- the sweep
Progress = Callable[[int, int], None]


def _cluster(scheduler: str | None, workers: int | None) -> tuple[Any, Any]:
    from dask.distributed import Client

    if scheduler is not None:
        try:
            return Client(scheduler, timeout="20s"), None
        except (OSError, TimeoutError) as exc:
            raise InvalidParameterError(
                f"no Dask scheduler answers at {scheduler} ({exc}); start one with `dask "
                "scheduler` and workers with `dask worker ADDRESS`, or leave out --scheduler "
                "for a local cluster"
            ) from None
    cluster = local_cluster(workers)
    return Client(cluster), cluster


def local_cluster(workers: int | None = None) -> Any:
    """A ``LocalCluster`` of ``workers`` single-threaded worker processes (default: one a
    core) on 127.0.0.1, its HTTP server on a free port and no dashboard."""
    import os

    from dask.distributed import LocalCluster

    n = workers or os.cpu_count() or 1
    return LocalCluster(
        n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1", scheduler_port=0,
        dashboard_address=":0", scheduler_kwargs={"dashboard": False},
        worker_dashboard_address=None,
        silence_logs=logging.ERROR,
    )  # fmt: skip


def run_sweep(
    config: SweepConfig, out: str | Path, scheduler: str | None = None,
    workers: int | None = None, resume: bool = False, progress: Progress | None = None,
) -> SweepResult:  # fmt: skip
    """Run every run of ``config`` not yet written under ``out`` (see the module docstring).

    ``scheduler``: a running Dask scheduler's address; None starts a ``LocalCluster`` of
    ``workers`` processes (default: one a core). ``progress(done, total)`` after each task.
    """
    from dask.distributed import as_completed

    if workers is not None and (isinstance(workers, bool) or workers < 1):
        raise InvalidParameterError(f"workers must be >= 1, got {workers!r}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    runs = config.runs()
    ids = {r.run_id for r in runs}
    written = read_parts(out)
    done = set(written.column("run_id").to_pylist())
    if done and not resume:
        raise InvalidParameterError(
            f"{out} already holds {len(done)} rows of a sweep: pass --resume to complete it, "
            "or choose another --out"
        )
    foreign = done - ids
    if foreign:
        raise InvalidParameterError(
            f"{out} holds {len(foreign)} rows that this sweep file does not define: --resume "
            "needs the same file (or choose another --out)"
        )
    todo = [r for r in runs if r.run_id not in done]
    commit, versions = provenance()
    settings = Settings(config.horizon_s, config.success_position_m, config.success_heading_deg,
                        commit, versions.get("epihome", "unknown"))  # fmt: skip
    tic = time.perf_counter()
    n_workers = workers or 0
    if todo:
        client, cluster = _cluster(scheduler, workers)
        try:
            n_workers = len(client.scheduler_info()["workers"]) or 1
            tasks = chunks(todo, n_workers)
            futures = [client.submit(run_chunk, c, settings, key=f"epihome-sweep-{c.key}",
                                     pure=False) for c in tasks]  # fmt: skip
            n_done = len(done)
            if progress is not None:
                progress(n_done, len(runs))
            for fut in as_completed(futures):
                rows = fut.result()
                _write_part(out, fut.key.removeprefix("epihome-sweep-"), rows)
                n_done += len(rows)
                if progress is not None:
                    progress(n_done, len(runs))
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    table = read_parts(out).sort_by("index")
    import pyarrow.parquet as pq

    rows_path = out / "runs.parquet"
    pq.write_table(table, rows_path)
    wall = time.perf_counter() - tic
    meta = {
        "name": config.name, "n_runs": len(runs), "n_ran": len(todo), "wall_s": wall,
        "workers": n_workers, "scheduler": scheduler, "commit": commit, "versions": versions,
        "success": {"position_m": config.success_position_m,
                    "heading_deg": config.success_heading_deg},
        "horizon_s": config.horizon_s, "file": config.source,
    }  # fmt: skip
    (out / "sweep.json").write_text(json.dumps(meta, indent=2, default=str) + "\n")
    return SweepResult(out, rows_path, len(runs), len(todo), wall, n_workers)


__all__ = [
    "OUTCOME_COLUMNS", "RUN_COLUMNS", "Chunk", "Settings", "SweepResult", "chunks", "local_cluster",
    "read_parts", "read_rows", "run_chunk", "run_sweep", "schema",
]  # fmt: skip
