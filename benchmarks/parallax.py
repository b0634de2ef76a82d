"""Time of the parallax / pure-rotation check alone (the essential estimate given).

    python benchmarks/parallax.py [--repeats R]

500 points of a 640 x 480 view (focal 640 px) at 2 to 10 m, 0.5 px noise, 30 % outliers; a
pure rotation (10 deg about y) and a rotation with a 0.5 m baseline. The time of
:func:`epihome.estimation.check_parallax` (rotation fit and GRIC) is the best of ``--repeats``
calls after a warm-up, NumPy on one thread. Floor: 10 ms a call.
"""

from __future__ import annotations

import _one_thread  # noqa: F401 (one BLAS thread: before NumPy loads)

# isort: split

import argparse
import time

import numpy as np
from scipy.spatial.transform import Rotation

from epihome.estimation import check_parallax, make_estimator

F_PX, N, NOISE_PX, OUTLIERS = 640.0, 500, 0.5, 0.3
FLOOR_MS = 10.0


def scene(rng: np.random.Generator, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, ...]:
    """Normalized correspondences of N points seen from two poses (``X2 = R X1 + t``)."""
    uv = np.column_stack((rng.uniform(-320, 320, N), rng.uniform(-240, 240, N)))
    X1 = np.column_stack((uv / F_PX, np.ones(N))) * rng.uniform(2.0, 10.0, N)[:, None]
    X2 = X1 @ R.T + t
    x1 = X1[:, :2] / X1[:, 2:] + rng.normal(0, NOISE_PX / F_PX, (N, 2))
    x2 = X2[:, :2] / X2[:, 2:] + rng.normal(0, NOISE_PX / F_PX, (N, 2))
    bad = rng.choice(N, round(OUTLIERS * N), replace=False)
    x2[bad] = np.column_stack(
        (rng.uniform(-0.5, 0.5, len(bad)), rng.uniform(-0.375, 0.375, len(bad)))
    )
    return x1, x2


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=20, help="calls timed per case (default 20)")
    args = p.parse_args(argv)
    rng = np.random.default_rng(6)
    threshold = NOISE_PX * 3.0 / F_PX
    R = Rotation.from_euler("y", 10.0, degrees=True).as_matrix()
    cases = {"pure rotation": (R, np.zeros(3)), "0.5 m baseline": (R, np.array([0.5, 0.0, 0.1]))}
    ok = True
    for name, (R_, t) in cases.items():
        x1, x2 = scene(rng, R_, t)
        est = make_estimator("8point", threshold=threshold, seed=0)(x1, x2)
        check_parallax(x1, x2, threshold, essential=est)  # warm-up
        best = np.inf
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            check_parallax(x1, x2, threshold, essential=est)
            best = min(best, time.perf_counter() - t0)
        ms = 1e3 * best
        ok &= ms < FLOOR_MS
        print(f"{name}: {ms:.2f} ms a call (floor {FLOOR_MS:g} ms)")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
