"""Throughput of the ground-truth batch simulator, in robot-steps per second.

    python benchmarks/batch_sim.py [--robots N] [--seconds S] [--repeats R] [--seed K] [--json]

Times :func:`epihome.sim.truth.simulate_batch` with ``record=False`` (the default: 10,000
robots from seeded random starts, 300 s of simulated time at 12 Hz), NumPy on one thread,
best of ``--repeats`` runs. A robot-step is one control period of one robot; the count is
``robots x periods actually simulated`` (the loop stops early once every robot converged).
``--json`` prints exactly ``{"robot_steps_per_s": ..., "robots": ..., "steps": ...}``.
"""

from __future__ import annotations

import _one_thread  # noqa: F401 (one BLAS thread: before NumPy loads)

# isort: split

import argparse
import json
import math
import time

import numpy as np

from epihome.sim.truth import SimConfig, simulate_batch

FLOOR = 20e6  # robot-steps/s


def random_starts(n: int, seed: int, half_width: float = 5.0) -> np.ndarray:
    """``n`` starts ``(x m, z m, phi rad)``: positions uniform in the square, headings uniform."""
    rng = np.random.default_rng(seed)
    xz = rng.uniform(-half_width, half_width, size=(n, 2))
    phi = rng.uniform(-math.pi, math.pi, size=n)
    return np.column_stack([xz, phi])


def run(robots: int, seconds: float, repeats: int, seed: int) -> dict:
    config = SimConfig(duration=seconds)
    starts = random_starts(robots, seed)
    best = math.inf
    periods = config.n_steps
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = simulate_batch(starts, config=config, record=False)
        elapsed = time.perf_counter() - t0
        best = min(best, elapsed)
        # Periods the loop actually advanced: all of them unless everyone converged early.
        periods = config.n_steps if not res.converged.all() else int(res.converge_step.max())
    return {
        "robot_steps_per_s": robots * periods / best,
        "robots": robots,
        "steps": periods,
        "best_s": best,
        "converged": int(res.converged.sum()),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=10_000, help="robots in the batch")
    parser.add_argument("--seconds", type=float, default=300.0, help="simulated time (s)")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs (best is kept)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random starts")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    if args.robots < 1 or args.repeats < 1 or not (args.seconds > 0):
        parser.error("--robots and --repeats must be >= 1 and --seconds > 0")

    out = run(args.robots, args.seconds, args.repeats, args.seed)
    if args.json:
        keys = ("robot_steps_per_s", "robots", "steps")
        print(json.dumps({k: out[k] for k in keys}))
    else:
        rate = out["robot_steps_per_s"]
        print(
            f"simulate_batch(record=False): {out['robots']} robots x {out['steps']} steps "
            f"(dt = {SimConfig().dt:.4g} s), best of {args.repeats}: {out['best_s']:.3f} s"
        )
        print(f"{rate / 1e6:.1f} million robot-steps/s (floor {FLOOR / 1e6:.0f} million)")
        print(f"{out['converged']}/{out['robots']} robots converged within {args.seconds:g} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
