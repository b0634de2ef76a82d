"""Final accuracy of the image loop over the robustness sweep (issue #13's floor).

    python benchmarks/image_sweep.py [--workers W] [--duration S] [--refine]
                                     [--terminal-radius M] [--position-floor M]
                                     [--reanchor S] [--json]

13 closed-loop runs in the rendered room (640 x 480, the world's true camera, 4x the
reference gains so a run settles in about 80 s): the three published starts
``(-4, -6, -50 deg)``, ``(-2, -10, 0 deg)``, ``(3, -8, 40 deg)``; for each, three neighbours
(``x + 0.15 m``; ``phi + 4 deg``; both); and ``(-1, -3, -20 deg)`` with an occluder sweeping
every first track away (a 160 px band over 10 s from t = 1 s). Each run lasts at most
``--duration`` s (150) and ends when it arrives. The final position error (mm) and heading
error (deg) against the true target pose are printed per run, then the median and the worst.
Floors: median at most 3 mm, worst at most 10 mm, every heading within 0.2 deg.
``--refine`` turns the virtual target's refinement on (``ImageConfig.refine_target``);
``--terminal-radius`` and ``--position-floor`` set ``HomingConfig.terminal_radius_m`` and
``position_floor_m`` (defaults: the image controller's, 3 mm with re-anchoring, 1 cm
without); ``--reanchor`` sets ``ImageConfig.reanchor_every_s`` (default 2 s, as the
library; 0 = off).
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

from epihome.control.law import Gains
from epihome.experiments._pool import process_pool
from epihome.pipeline.homing import HomingConfig
from epihome.pipeline.image_homing import ImageConfig
from epihome.sim.faults import Faults
from epihome.sim.image_loop import simulate_images
from epihome.sim.truth import SimConfig
from epihome.world import RoomWorld

FAST = Gains(k_rho=0.12, k_phi=0.4, k_alpha=0.8)
PUBLISHED = [(-4.0, -6.0, -50.0), (-2.0, -10.0, 0.0), (3.0, -8.0, 40.0)]
OCCLUDER = Faults(occluder=(1.0, 10.0, 160))
FLOOR_MEDIAN_MM, FLOOR_WORST_MM, FLOOR_HEADING_DEG = 3.0, 10.0, 0.2


def runs() -> list[tuple[str, tuple[float, float, float], bool]]:
    """(label, start (x m, z m, phi deg), occluder) of the 13 runs."""
    out = []
    for x, z, p in PUBLISHED:
        for dx, dp in ((0.0, 0.0), (0.15, 0.0), (0.0, 4.0), (0.15, 4.0)):
            out.append((f"({x + dx:g}, {z:g}, {p + dp:g})", (x + dx, z, p + dp), False))
    out.append(("(-1, -3, -20) occluder", (-1.0, -3.0, -20.0), True))
    return out


def run_one(args: tuple) -> dict:
    label, (x, z, p), occluded, duration, refine, radius, floor, reanchor = args
    image = ImageConfig(refine_target=refine, reanchor_every_s=reanchor)
    homing = HomingConfig(gains=FAST, terminal_radius_m=radius, position_floor_m=floor)
    with RoomWorld() as world:
        r = simulate_images(
            np.array([x, z, math.radians(p)]), world, homing, image,
            SimConfig(duration=duration), faults=OCCLUDER if occluded else None,
        )  # fmt: skip
    tr = r.trajectory
    return {
        "run": label,
        "stop_reason": tr.stop_reason,
        "t_s": float(tr.t[-1]),
        "position_error_mm": 1e3 * float(math.hypot(*tr.pose[-1, :2])),
        "heading_error_deg": float(math.degrees(tr.pose[-1, 2])),
        "refinements": r.n_refinements,
        "reanchored": r.n_reanchored,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--duration", type=float, default=150.0)
    ap.add_argument("--refine", action="store_true")
    ap.add_argument("--terminal-radius", type=float, default=None, metavar="M")
    ap.add_argument("--position-floor", type=float, default=None, metavar="M")
    ap.add_argument("--reanchor", type=float, default=2.0, metavar="S", help="0: off (default 2 s)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    jobs = [
        (*r, a.duration, a.refine, a.terminal_radius, a.position_floor, a.reanchor or None)
        for r in runs()
    ]
    with process_pool(a.workers) as pool:
        rows = list(pool.map(run_one, jobs))
    err = np.array([r["position_error_mm"] for r in rows])
    head = np.array([abs(r["heading_error_deg"]) for r in rows])
    arrived = sum(r["stop_reason"] in ("arrived", "converged") for r in rows)
    summary = {
        "runs": len(rows), "arrived": arrived, "median_mm": float(np.median(err)),
        "worst_mm": float(err.max()), "worst_heading_deg": float(head.max()),
        "refine": a.refine, "terminal_radius_m": a.terminal_radius,
        "position_floor_m": a.position_floor, "reanchor_every_s": a.reanchor,
    }  # fmt: skip
    ok = (
        arrived == len(rows) and summary["median_mm"] <= FLOOR_MEDIAN_MM
        and summary["worst_mm"] <= FLOOR_WORST_MM
        and summary["worst_heading_deg"] <= FLOOR_HEADING_DEG
    )  # fmt: skip
    if a.json:
        print(json.dumps({"summary": summary, "runs": rows}))
    else:
        for r in rows:
            print(f"{r['run']:>24}: {r['stop_reason']:<10} at {r['t_s']:6.1f} s, "
                  f"{r['position_error_mm']:6.2f} mm, {r['heading_error_deg']:+.3f} deg, "
                  f"{r['refinements']} refinements, {r['reanchored']} re-anchored")  # fmt: skip
        print(f"{arrived}/{len(rows)} arrived; median {summary['median_mm']:.2f} mm, worst "
              f"{summary['worst_mm']:.2f} mm, heading within {summary['worst_heading_deg']:.3f} "
              f"deg (floors {FLOOR_MEDIAN_MM:g} / {FLOOR_WORST_MM:g} mm, "
              f"{FLOOR_HEADING_DEG:g} deg): {'met' if ok else 'NOT met'}")  # fmt: skip
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
