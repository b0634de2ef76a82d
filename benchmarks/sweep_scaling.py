"""How a sweep scales with Dask workers (issue #27).

    python benchmarks/sweep_scaling.py [--runs N] [--horizon S] [--max-workers W]
                                       [--repeats R] [--json]

Runs the same image-free sweep (points mode, the published region's starts, the published
scheme, 0.5 px, one seed a run: ``--runs`` runs of ``--horizon`` seconds) on a
``LocalCluster`` of 1, 2, ... ``--max-workers`` single-threaded worker processes, through
:func:`epihome.experiments.sweep.run_sweep` as ``epihome sweep`` does (each into a new
folder; the worker counts in turn, ``--repeats`` rounds, medians, so that a drift of the
machine's speed falls on every count alike), and prints runs per second, the speed-up over
one worker, and the per-task overhead:
the wall time of 500 no-op tasks through the same cluster, a task. The cluster's start-up is
not in the runs-per-second figures (it is timed separately). Floor: at least 1.7x at 2 workers
on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from epihome.experiments.sweep import local_cluster, run_sweep
from epihome.experiments.sweep_config import parse_sweep

FLOOR_2_WORKERS = 1.7


def _noop(i: int) -> int:
    return i


def sweep_table(n_runs: int, horizon_s: float) -> dict:
    return {
        "name": "scaling", "horizon_s": horizon_s, "mode": "points", "controller": "published",
        "noise_px": 0.5, "seed": list(range(n_runs)),
        "starts": {"list": [[-2.0, -10.0, 0.0]]},
    }  # fmt: skip


def task_overhead_ms(workers: int, n_tasks: int = 500) -> tuple[float, float]:
    """(cluster start-up s, ms a no-op task) on a local cluster of ``workers`` processes."""
    from dask.distributed import Client

    tic = time.perf_counter()
    with local_cluster(workers) as cluster:
        start_s = time.perf_counter() - tic
        with Client(cluster) as client:
            client.gather(client.map(_noop, range(20), pure=False))  # warm
            tic = time.perf_counter()
            client.gather(client.map(_noop, range(n_tasks), pure=False))
            per_task = (time.perf_counter() - tic) / n_tasks * 1e3
    return start_s, per_task  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=16)
    ap.add_argument("--horizon", type=float, default=120.0)
    ap.add_argument("--max-workers", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    cfg = parse_sweep(sweep_table(args.runs, args.horizon))
    counts = range(1, args.max_workers + 1)
    rounds: dict[int, list[dict]] = {w: [] for w in counts}
    for _ in range(args.repeats):
        for w in counts:
            start_s, overhead = task_overhead_ms(w)
            with tempfile.TemporaryDirectory() as d:
                res = run_sweep(cfg, Path(d) / "out", workers=w)
            # run_sweep's wall includes its own cluster start-up: take it out
            work_s = max(res.wall_s - start_s, 1e-9)
            rounds[w].append({"wall_s": res.wall_s, "cluster_start_s": start_s,
                              "runs_per_s": res.n_runs / work_s,
                              "task_overhead_ms": overhead})  # fmt: skip
    results = [
        {"workers": w, "runs": len(cfg.runs()),
         **{k: float(np.median([r[k] for r in rounds[w]])) for k in rounds[w][0]}}
        for w in counts
    ]  # fmt: skip
    base = results[0]["runs_per_s"]
    for r in results:
        r["speedup"] = r["runs_per_s"] / base
    if args.json:
        print(json.dumps(results, indent=2))
        return
    print("| workers | runs | wall (s) | cluster start (s) | runs/s | speed-up | ms a no-op task |")
    print("|---|---|---|---|---|---|---|")
    for r in results:
        print(
            f"| {r['workers']} | {r['runs']} | {r['wall_s']:.1f} | {r['cluster_start_s']:.1f} | "
            f"{r['runs_per_s']:.3f} | {r['speedup']:.2f} | {r['task_overhead_ms']:.2f} |"
        )
    if len(results) >= 2:
        ok = results[1]["speedup"] >= FLOOR_2_WORKERS
        print(
            f"2 workers: {results[1]['speedup']:.2f}x (floor {FLOOR_2_WORKERS}x): "
            f"{'met' if ok else 'missed'}"
        )


if __name__ == "__main__":
    main()
