"""Final accuracy of the image loop on a base with a motor deadband, with and without the
minimum-speed strategy.

    python benchmarks/deadband.py [--workers W] [--duration S] [--hz HZ] [--v-min V]
                                  [--omega-min W] [--breakaway B] [--json]

Closed-loop runs in the rendered room at 4x the reference gains from the three published
starts ``(-4, -6, -50 deg)``, ``(-2, -10, 0 deg)``, ``(3, -8, 40 deg)``. The simulated base
(:class:`epihome.robot.base.BaseModel`) ignores commands below ``--v-min`` m/s (0.05) and
``--omega-min`` rad/s (0.1), and needs ``--breakaway`` (1.0) times them to start from rest.
Each start runs twice, at ``--hz`` commands (and images) a second (12):

- with the strategy: the controller is told the minimums (``RobotLimits(v_min=...,
  omega_min=...)``, :mod:`epihome.control.deadband`);
- without it: the same base, and the controller is not told.

Prints each run's stop reason and its final position (cm) and heading (deg) errors. The floor
is every run with the strategy within 1 cm and 0.2 deg of the goal.
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

from epihome.control.law import Gains
from epihome.control.limits import RobotLimits
from epihome.experiments._pool import process_pool
from epihome.pipeline.homing import HomingConfig
from epihome.pipeline.image_homing import ImageHomingController
from epihome.robot.base import BaseModel
from epihome.sim.image_loop import simulate_images
from epihome.sim.truth import SimConfig
from epihome.world import RoomWorld, world_camera

FAST = Gains(k_rho=0.12, k_phi=0.4, k_alpha=0.8)  # 4x the reference gains
PUBLISHED = [(-4.0, -6.0, -50.0), (-2.0, -10.0, 0.0), (3.0, -8.0, 40.0)]
FLOOR_CM, FLOOR_HEADING_DEG = 1.0, 0.2


def run_one(args: tuple) -> dict:
    start, strategy, base, duration, hz = args
    cam = world_camera("640x480")
    limits = RobotLimits(v_min=base.v_min, omega_min=base.omega_min) if strategy else RobotLimits()
    x, z, p = start
    with (
        RoomWorld(cam) as world,
        ImageHomingController(cam, HomingConfig(gains=FAST, limits=limits)) as ctl,
    ):
        tr = simulate_images(
            np.array([x, z, math.radians(p)]), world, controller=ctl,
            sim=SimConfig(dt=1.0 / hz, duration=duration, base=base),
        ).trajectory  # fmt: skip
    return {
        "start": start,
        "strategy": strategy,
        "stop_reason": tr.stop_reason[:120],
        "t_s": float(tr.t[-1]),
        "position_error_cm": 100.0 * float(math.hypot(*tr.pose[-1, :2])),
        "heading_error_deg": float(math.degrees(tr.pose[-1, 2])),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--duration", type=float, default=150.0)
    ap.add_argument("--hz", type=float, default=12.0)
    ap.add_argument("--v-min", type=float, default=0.05)
    ap.add_argument("--omega-min", type=float, default=0.1)
    ap.add_argument("--breakaway", type=float, default=1.0)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    base = BaseModel(a.v_min, a.omega_min, a.breakaway)
    jobs = [(s, strategy, base, a.duration, a.hz) for strategy in (True, False) for s in PUBLISHED]
    with process_pool(a.workers) as pool:
        rows = list(pool.map(run_one, jobs))
    ok = all(
        r["position_error_cm"] <= FLOOR_CM and abs(r["heading_error_deg"]) <= FLOOR_HEADING_DEG
        for r in rows
        if r["strategy"]
    )
    if a.json:
        print(json.dumps({"floor_met": ok, "runs": rows}))
    else:
        print(f"base: v_min {a.v_min:g} m/s, omega_min {a.omega_min:g} rad/s, breakaway "
              f"{a.breakaway:g}; {a.hz:g} Hz")  # fmt: skip
        for r in rows:
            x, z, p = r["start"]
            print(
                f"({x:g}, {z:g}, {p:g}) strategy {'on ' if r['strategy'] else 'off'}: "
                f"{r['stop_reason'][:50]:<50} at {r['t_s']:6.1f} s, "
                f"{r['position_error_cm']:7.2f} cm, {r['heading_error_deg']:+8.3f} deg"
            )
        print(f"floor (with the strategy, {FLOOR_CM:g} cm and {FLOOR_HEADING_DEG:g} deg): "
              f"{'met' if ok else 'NOT met'}")  # fmt: skip
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
