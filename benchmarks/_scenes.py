"""Synthetic matches shared by the estimator benchmarks (run as ``python benchmarks/NAME.py``,
so this folder is on ``sys.path``): a 640 x 480 pinhole camera, focal length 640 px."""

from __future__ import annotations

import numpy as np

F_PX = 640.0
W_PX, H_PX = 640.0, 480.0


def matches(
    rng: np.random.Generator,
    R: np.ndarray,
    t: np.ndarray,
    n: int,
    noise_px: float,
    outliers: float,
    *,
    focal_used: float = F_PX,
    plane: bool = False,
    spare: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """``n`` normalized matches ``(x1, x2)`` of points at depths 3-10 (or, ``plane``, on one
    plane) in front of both cameras and inside both images, ``X2 = R X1 + t``: Gaussian noise
    of ``noise_px`` on both, a fraction ``outliers`` of ``x2`` uniform in the image, pixels
    divided by ``focal_used`` (another focal length than 640 px: a calibration error). Points
    are drawn ``4 n + spare`` a round until ``n`` are kept."""
    rows = []
    while sum(len(r) for r in rows) < n:
        m = 4 * n + spare
        u = rng.uniform(-W_PX / 2, W_PX / 2, m)
        v = rng.uniform(-H_PX / 2, H_PX / 2, m)
        z = rng.uniform(3.0, 10.0, m) if not plane else 6.0 / (1.0 + 0.3 * u / F_PX)
        X1 = np.column_stack((u / F_PX * z, v / F_PX * z, z))
        X2 = X1 @ R.T + t
        ok = X2[:, 2] > 0.5
        p2 = F_PX * X2[:, :2] / X2[:, 2:]
        ok &= (np.abs(p2[:, 0]) < W_PX / 2) & (np.abs(p2[:, 1]) < H_PX / 2)
        rows.append(np.column_stack((u, v, p2))[ok])
    P = np.concatenate(rows)[:n]
    u1 = P[:, :2] + rng.normal(0.0, noise_px, (n, 2))
    u2 = P[:, 2:] + rng.normal(0.0, noise_px, (n, 2))
    k = int(round(outliers * n))
    if k:
        bad = rng.choice(n, k, replace=False)
        u2[bad] = np.column_stack(
            (rng.uniform(-W_PX / 2, W_PX / 2, k), rng.uniform(-H_PX / 2, H_PX / 2, k))
        )
    return u1 / focal_used, u2 / focal_used
