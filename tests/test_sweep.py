"""Sweeps (epihome sweep): the TOML file, the runs, the rows, on real Dask clusters."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from epihome.errors import InvalidParameterError
from epihome.experiments.sweep import (
    MIN_TRUTH_BATCH,
    Settings,
    chunks,
    read_parts,
    read_rows,
    run_chunk,
    run_sweep,
)
from epihome.experiments.sweep_config import load_sweep, parse_sweep

PUBLISHED = [[-4.0, -6.0, -50.0], [-2.0, -10.0, 0.0], [3.0, -8.0, 40.0]]
SETTINGS = Settings(30.0, 0.05, 2.0, None, "test")
# columns that differ between two runs of the same sweep
VOLATILE = {"wall_s", "commit", "epihome_version"}


def small(**kw) -> dict:
    table = {"horizon_s": 20.0, "mode": ["points", "truth"], "noise_px": [0.0, 0.5],
             "seed": 1, "starts": {"list": PUBLISHED}}  # fmt: skip
    table.update(kw)
    return table


def same_rows(a: list[dict], b: list[dict]) -> None:
    """Equal rows, floats to 1e-9 relative (other machines round differently)."""
    assert len(a) == len(b)
    for ra, rb in zip(a, b, strict=True):
        assert ra.keys() == rb.keys()
        for k in ra.keys() - VOLATILE:
            va, vb = ra[k], rb[k]
            if isinstance(va, float) and isinstance(vb, float):
                assert math.isclose(va, vb, rel_tol=1e-9, abs_tol=1e-12), (k, va, vb)
            else:
                assert va == vb, (k, va, vb)


# ---------------------------------------------------------------------- the file
def test_the_runs_are_the_starts_times_the_axes_in_a_stable_order():
    cfg = parse_sweep(small(controller=["published", "ours"]))
    runs = cfg.runs()
    # per start: points x 2 controllers x 2 noise levels, and one truth run (its perception
    # axes collapse)
    assert len(runs) == 3 * (2 * 2 + 1)
    assert [r.index for r in runs] == list(range(len(runs)))
    assert [(r.start_x_m, r.start_z_m, r.start_phi_deg) for r in runs[:5]] == [(-4, -6, -50)] * 5
    truth = [r for r in runs if r.axes["mode"] == "truth"]
    assert len(truth) == 3 and {r.axes["controller"] for r in truth} == {"polar"}
    assert {r.axes["noise_px"] for r in truth} == {0.0}
    ids = [r.run_id for r in runs]
    assert len(set(ids)) == len(ids)
    assert ids == [r.run_id for r in parse_sweep(small(controller=["published", "ours"])).runs()]
    # a run's id is its values', not its place: a new axis value keeps the other runs' ids
    more = parse_sweep(small(controller=["published", "ours"], noise_px=[0.0, 0.5, 1.0])).runs()
    assert set(ids) < {r.run_id for r in more}


def test_the_scene_is_an_axis_of_points_runs_only():
    runs = parse_sweep(small(scene=["cloud", "plane"], mode=["points", "truth", "images"],
                             controller="ours")).runs()  # fmt: skip
    by_mode: dict[str, set] = {}
    for r in runs:
        by_mode.setdefault(r.axes["mode"], set()).add(r.axes["scene"])
    # the truth law has no scene; the images mode's is the rendered room
    assert by_mode == {"points": {"cloud", "plane"}, "truth": {None}, "images": {None}}


def test_a_plane_scene_row_of_the_homography_baseline():
    """On the wall the homography baseline moves the robot (from 11.7 m, 20 s: it closes
    in); on the cloud it is undefined and its row says so, with no final error."""
    one = {"list": [[-2.0, -10.0, 0.0]]}
    s = Settings(20.0, 0.05, 2.0, None, "0.1.0")
    runs = parse_sweep(small(starts=one, mode="points", noise_px=0.0, horizon_s=20.0,
                             controller="homography", scene=["plane", "cloud"])).runs()  # fmt: skip
    rows = {r["scene"]: r for c in chunks(runs, 1) for r in run_chunk(c, s)}
    plane, cloud = rows["plane"], rows["cloud"]
    assert plane["stop_reason"] == "time limit" and plane["path_length_m"] > 0.5
    assert plane["final_position_error_m"] < math.hypot(2.0, 10.0) - 0.5
    assert (
        cloud["stop_reason"].startswith("undefined:") and "dominant plane" in cloud["stop_reason"]
    )
    assert cloud["final_position_error_m"] is None and cloud["path_length_m"] is None


def test_grid_and_random_starts():
    grid = parse_sweep(small(starts={"grid": {"x": [-4.0, 3.0, 5], "z": [-10.0, -6.0, 5],
                                              "phi_deg": [-50.0, 40.0, 2]}}))  # fmt: skip
    assert grid.starts_deg.shape == (50, 3)
    assert grid.starts_deg[:, 0].min() == -4.0 and grid.starts_deg[:, 2].max() == 40.0
    rnd = {"random": {"n": 1000, "x": [-4.0, 3.0], "z": [-10.0, -6.0], "phi_deg": [-50.0, 40.0],
                      "seed": 3}}  # fmt: skip
    a, b = parse_sweep(small(starts=rnd)).starts_deg, parse_sweep(small(starts=rnd)).starts_deg
    assert a.shape == (1000, 3) and np.array_equal(a, b)
    assert -4.0 <= a[:, 0].min() and a[:, 0].max() <= 3.0 and a[:, 1].max() <= -6.0


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"nosie_px": 0.5}, "unknown key.*nosie_px"),
        ({"mode": "pixels"}, "mode: unknown mode 'pixels'"),
        ({"controller": ["pbvs?"]}, "controller: unknown controller"),
        ({"noise_px": []}, "noise_px: an empty list"),
        ({"noise_px": [0.5, 0.5]}, "noise_px: repeats"),
        ({"outliers": 1.5}, "outliers: is a fraction"),
        ({"k_rho": -0.1}, "k_rho: must be > 0"),
        ({"seed": 1.5}, "seed: seeds are integers"),
        ({"horizon_s": 0}, "horizon_s: a positive number"),
        (
            {"starts": {"grid": {"x": [1.0, 2.0], "z": [-2.0, -1.0, 2], "phi_deg": [0, 0, 1]}}},
            r"starts.grid.x: expected \[lo, hi, n\]",
        ),
        ({"starts": {"list": [[0.0, 0.0, 10.0]]}}, "at the goal position"),
        ({"starts": {"list": [[1.0, 2.0]]}}, r"starts.list: expected \[\[x, z, phi_deg\]"),
        ({"starts": {"spiral": {}}}, "unknown kind 'spiral'"),
        ({"success": {"position_m": -1}}, "success.position_m: a positive number"),
        ({"mode": "images", "controller": "pbvs"}, "pbvs runs in the points mode only"),
        ({"mode": "images", "controller": "homography"}, "homography runs in the points mode"),
        ({"scene": "forest"}, "scene: unknown scene 'forest'; choose from cloud, plane"),
    ],
)
def test_a_bad_file_names_the_key_and_the_fix(change, match):
    with pytest.raises(InvalidParameterError, match=match):
        parse_sweep(small(**change))


def test_load_sweep_reports_bad_toml_and_missing_files(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("mode = [points\n")
    with pytest.raises(InvalidParameterError, match="is not valid TOML"):
        load_sweep(bad)
    with pytest.raises(InvalidParameterError, match="cannot read the sweep file"):
        load_sweep(tmp_path / "absent.toml")
    for f in sorted((Path(__file__).parents[1] / "sweeps").glob("*.toml")):
        assert load_sweep(f).runs()  # the shipped examples parse


# ---------------------------------------------------------------------- the tasks
def test_truth_runs_are_batched_by_setting_and_the_others_one_a_task():
    rnd = {"random": {"n": 5000, "x": [-4.0, 3.0], "z": [-10.0, -6.0], "phi_deg": [-50.0, 40.0]}}
    runs = parse_sweep(small(starts=rnd, mode=["truth"], k_rho=[0.03, 0.06])).runs()
    tasks = chunks(runs, n_workers=2)
    assert sum(len(c.runs) for c in tasks) == len(runs) == 10_000
    # 5000 runs a gain setting, 2 workers x 4 tasks each: 625 a batch, one setting a batch
    assert {len(c.runs) for c in tasks} == {625}
    assert all(len({c.runs[0].axes["k_rho"]} | {r.axes["k_rho"] for r in c.runs}) == 1
               for c in tasks)  # fmt: skip
    few = chunks(parse_sweep(small(mode="truth")).runs(), n_workers=8)
    assert len(few) == 1 and len(few[0].runs) == 3 < MIN_TRUTH_BATCH
    pts = chunks(parse_sweep(small(mode="points")).runs(), n_workers=2)
    assert len(pts) == 6 and all(len(c.runs) == 1 for c in pts)


def test_a_truth_batch_row_equals_its_run_alone():
    """A truth run gives the same outcome in a batch of thousands as alone: the batch is one
    array program over independent robots."""
    rnd = {"random": {"n": 300, "x": [-4.0, 3.0], "z": [-10.0, -6.0], "phi_deg": [-50.0, 40.0]}}
    runs = parse_sweep(small(starts=rnd, mode="truth", horizon_s=60.0)).runs()
    task = chunks(runs, n_workers=1)[0]
    assert len(task.runs) == MIN_TRUTH_BATCH and task.runs[17] == runs[17]
    batch = run_chunk(task, SETTINGS)
    alone = run_chunk(type(task)("x", (runs[17],)), SETTINGS)
    same_rows([batch[17]], alone)


def test_rows_of_points_and_truth_runs_with_the_law_s_numbers():
    """From (-2, -10, 0 deg) the law on the true state with the published gains gets closer
    than 1 m in 60 s; the points loop without noise follows it; a bad resolution is a row
    that says why, not a failed sweep."""
    runs = parse_sweep(small(starts={"list": [[-2.0, -10.0, 0.0]]}, noise_px=0.0,
                             horizon_s=60.0)).runs()  # fmt: skip
    s = Settings(60.0, 0.05, 2.0, "abc", "0.1.0")
    rows = [row for c in chunks(runs, 1) for row in run_chunk(c, s)]
    by_mode = {r["mode"]: r for r in rows}
    truth, pts = by_mode["truth"], by_mode["points"]
    assert truth["stop_reason"] == "time limit" and truth["settle_time_s"] is None
    assert 0.3 < truth["final_position_error_m"] < 3.0
    assert abs(pts["final_position_error_m"] - truth["final_position_error_m"]) < 0.1
    assert truth["commit"] == "abc" and truth["cusps"] == 0 and not truth["success"]
    one = {"list": [[-2.0, -10.0, 0.0]]}
    bad = parse_sweep(small(mode="images", resolution="12 by 9", starts=one, noise_px=0.0)).runs()
    (row,) = run_chunk(chunks(bad, 1)[0], s)
    assert row["stop_reason"].startswith("error: InvalidParameterError") and not row["success"]
    assert "resolution" in row["stop_reason"]


# ---------------------------------------------------------------------- on Dask
def test_two_local_workers_write_the_rows_of_one(tmp_path):
    cfg = parse_sweep(small(controller=["published", "ours"]))
    seen: list[tuple[int, int]] = []
    one = run_sweep(cfg, tmp_path / "one", workers=1, progress=lambda d, n: seen.append((d, n)))
    two = run_sweep(cfg, tmp_path / "two", workers=2)
    assert one.n_runs == two.n_runs == 15 and two.workers == 2
    assert seen[0] == (0, 15) and seen[-1] == (15, 15)
    same_rows(read_rows(tmp_path / "one"), read_rows(tmp_path / "two"))
    with pytest.raises(InvalidParameterError, match="pass --resume"):
        run_sweep(cfg, tmp_path / "one", workers=1)
    other = parse_sweep(small(noise_px=[0.25]))
    with pytest.raises(InvalidParameterError, match="does not define"):
        run_sweep(other, tmp_path / "one", workers=1, resume=True)
    again = run_sweep(cfg, tmp_path / "one", workers=1, resume=True)
    assert again.n_ran == 0


def _start(cmd: list[str], **kw) -> subprocess.Popen:
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True, **kw)  # fmt: skip


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


@pytest.fixture
def dask_cluster(tmp_path):
    """A real ``dask scheduler`` and two ``dask worker`` processes on 127.0.0.1, stopped
    after the test: yields (address, the worker processes)."""
    bindir = Path(sys.executable).parent
    sched_file = tmp_path / "scheduler.json"
    procs = [_start([str(bindir / "dask"), "scheduler", "--host", "127.0.0.1", "--port", "0",
                     "--no-dashboard", "--scheduler-file", str(sched_file)])]  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while not sched_file.is_file() or not sched_file.read_text().strip():
            assert time.monotonic() < deadline, "the dask scheduler did not start"
            time.sleep(0.2)
        import json

        address = json.loads(sched_file.read_text())["address"]
        workers = [_start([str(bindir / "dask"), "worker", address, "--nthreads", "1",
                           "--nworkers", "1", "--no-dashboard", "--host", "127.0.0.1",
                           "--no-nanny"]) for _ in range(2)]  # fmt: skip
        procs += workers
        from dask.distributed import Client

        with Client(address, timeout="30s") as c:
            c.wait_for_workers(2, timeout=60)
        yield address, workers
    finally:
        _stop(procs)


def test_a_sweep_on_a_running_cluster_and_a_worker_killed_mid_sweep(tmp_path, dask_cluster):
    """On a scheduler and workers started as processes: the rows of a local run; one worker
    killed once the first rows are written loses none (its tasks run again elsewhere)."""
    address, workers = dask_cluster
    cfg = parse_sweep(small(mode="points", controller=["published", "ours"], horizon_s=40.0,
                            noise_px=[0.0, 0.5, 1.0]))  # fmt: skip
    n = len(cfg.runs())
    out = tmp_path / "remote"
    err: list[BaseException] = []

    def go() -> None:
        try:
            run_sweep(cfg, out, scheduler=address)
        except BaseException as exc:  # noqa: BLE001 (handed to the test thread)
            err.append(exc)

    th = threading.Thread(target=go)
    th.start()
    deadline = time.monotonic() + 120
    while not list((out / "parts").glob("*.parquet")) if out.exists() else True:
        assert time.monotonic() < deadline and th.is_alive(), err
        time.sleep(0.05)
    written = len(list((out / "parts").glob("*.parquet")))
    os.killpg(workers[0].pid, signal.SIGKILL)
    th.join(timeout=300)
    assert not th.is_alive() and not err, err
    assert written < n, "the sweep ended before the worker was killed"
    rows = read_rows(out)
    assert [r["index"] for r in rows] == list(range(n))
    # the same runs here, with BLAS on one thread as in a Dask worker
    with threadpool_limits(1, "blas"):
        here = [row for c in chunks(cfg.runs(), 1)
                for row in run_chunk(c, Settings(40.0, 0.05, 2.0, None, "x"))]  # fmt: skip
    same_rows(rows, here)


def test_sigint_then_resume_completes_the_sweep(tmp_path):
    """The CLI interrupted by SIGINT keeps the finished rows and says how to go on;
    --resume runs only the missing ones."""
    toml = tmp_path / "s.toml"
    toml.write_text(
        'horizon_s = 40.0\nmode = "points"\ncontroller = ["published", "ours"]\n'
        "noise_px = [0.0, 0.5, 1.0]\nseed = 1\n"
        "[starts]\nlist = [[-4.0, -6.0, -50.0], [-2.0, -10.0, 0.0], [3.0, -8.0, 40.0]]\n"
    )
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "epihome.cli", "sweep", str(toml), "--out", str(out), "--workers",
           "2", "--no-report"]  # fmt: skip
    env = {**os.environ, "MPLBACKEND": "Agg"}
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    deadline = time.monotonic() + 180
    while not (out / "parts").is_dir() or not list((out / "parts").glob("*.parquet")):
        assert time.monotonic() < deadline and p.poll() is None, p.communicate()
        time.sleep(0.05)
    p.send_signal(signal.SIGINT)
    _, stderr = p.communicate(timeout=120)
    assert p.returncode == 130, stderr
    assert "--resume" in stderr and "interrupted" in stderr
    kept = len(read_parts(out))
    assert 0 < kept < 18
    done = subprocess.run([*cmd, "--resume"], capture_output=True, text=True, env=env,
                          timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert f"{18 - kept} run now" in done.stdout
    rows = read_rows(out)
    assert [r["index"] for r in rows] == list(range(18))


def test_cli_errors_are_one_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('mode = "pixels"\n[starts]\nlist = [[1.0, -2.0, 0.0]]\n')
    r = subprocess.run([sys.executable, "-m", "epihome.cli", "sweep", str(bad), "--out",
                        str(tmp_path / "o")], capture_output=True, text=True)  # fmt: skip
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        "epihome: error: mode: unknown mode 'pixels'; choose from points, truth, images"
    ]


def test_report_tables_and_figures(tmp_path):
    from epihome.experiments.sweep_report import summary, write_report

    cfg = parse_sweep(small(horizon_s=60.0))
    run_sweep(cfg, tmp_path, workers=1)
    lines = summary(read_rows(tmp_path))
    assert [(s["mode"], s["noise_px"], s["runs"]) for s in lines] == [
        ("points", 0.0, 3),
        ("points", 0.5, 3),
        ("truth", 0.0, 3),
    ]
    report = write_report(tmp_path).read_text()
    assert "| truth | - | polar | 0 | 3 |" in report
    for png in ("cdf.png", "map_success_0.png", "map_error_1.png"):
        assert (tmp_path / png).stat().st_size > 5000 and f"]({png})" in report


def test_compare_runs_every_controller_on_the_same_runs(tmp_path):
    """`epihome compare` replaces the file's controller axis with every controller: the same
    starts and noise for each, side by side; a baseline undefined on the scene is marked."""
    toml = tmp_path / "c.toml"
    toml.write_text('horizon_s = 20.0\nmode = ["points", "truth"]\nnoise_px = 0.5\nseed = 1\n'
                    "[starts]\nlist = [[-2.0, -10.0, 0.0]]\n")  # fmt: skip
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "epihome.cli", "compare", str(toml), "--out",
                        str(out), "--workers", "1"], capture_output=True, text=True,
                       env={**os.environ, "MPLBACKEND": "Agg"}, timeout=300)  # fmt: skip
    assert r.returncode == 0, r.stderr
    rows = read_rows(out)
    pts = {x["controller"] for x in rows if x["mode"] == "points"}
    assert pts == {"published", "ours", "aicardi", "pbvs", "homography"}
    assert {x["controller"] for x in rows if x["mode"] == "truth"} == {"polar", "aicardi"}
    text = (out / "compare.md").read_text()
    for c in ("published", "ours", "aicardi", "pbvs"):
        assert f"| points | cloud | 0.5 | {c} | 1 |" in text
    # the reference cloud has no dominant plane: the homography baseline is undefined there
    (h,) = [x for x in rows if x["controller"] == "homography"]
    assert h["stop_reason"].startswith("undefined: homography-based homing is undefined")
    assert not h["success"] and h["final_position_error_m"] is None
    assert "| points | cloud | 0.5 | homography | 1 | undefined |" in text
    assert "Undefined homography runs: homography-based homing needs a dominant" in text
    bad = subprocess.run([sys.executable, "-m", "epihome.cli", "compare", str(toml),
                          "--controllers", "ours,pid"], capture_output=True, text=True)  # fmt: skip
    assert bad.returncode == 2 and "unknown pid" in bad.stderr


def test_an_images_run_is_a_row_too():
    """The rendered room at 640 x 480 for 2 s: the robot has moved towards the goal."""
    runs = parse_sweep({"mode": "images", "horizon_s": 2.0, "controller": "ours",
                        "starts": {"list": [[-1.0, -3.0, -20.0]]}}).runs()  # fmt: skip
    (row,) = run_chunk(chunks(runs, 1)[0], Settings(2.0, 0.05, 2.0, None, "x"))
    assert row["stop_reason"] == "time limit" and row["resolution"] == "640x480"
    assert 0.05 < row["path_length_m"] and row["final_position_error_m"] < math.hypot(1.0, 3.0)
