"""Final accuracy of the image loop with a pitched / rolled camera, the tilt given or not.

    python benchmarks/camera_tilt.py [--workers W] [--duration S] [--resolution WxH]
                                     [--cases NAME,...] [--unknown] [--calibrated] [--json]

Closed-loop runs in the rendered room (the world's camera mounted as each case says, 4x the
reference gains, so a run settles in about 80 s) from the three published starts
``(-4, -6, -50 deg)``, ``(-2, -10, 0 deg)``, ``(3, -8, 40 deg)``. Cases (:data:`CASES`):
pitched 5 and 10 deg down, rolled 2 deg, and pitched 5 deg with a +-1.5 deg pitch oscillation
at 1 Hz (suspension motion; the controller is never told of the oscillation, only of the
static mount). Each case runs with the mount given to the controller (its camera model has
the mount: the rays are derotated to the level frame) and, with ``--unknown``, also with the
controller's camera level (the what-if that motivates the mount) and, with ``--calibrated``,
with the mount self-calibrated (``ImageConfig.calibrate_mount``: the controller's camera is
level, the robot turns 20 deg out and back in place first and reads the mount from it). Each
run lasts at most ``--duration`` s (150) and ends when it arrives. The final position error
(cm) and heading error (deg) against the true target pose are printed per run, and the
calibrated mount. Floors: every run within 1 cm and 0.2 deg with the tilt given, within 2 cm
and 0.5 deg with it self-calibrated.
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

from epihome.control.law import Gains
from epihome.experiments._pool import process_pool
from epihome.perception.camera import Mount
from epihome.pipeline.homing import HomingConfig
from epihome.pipeline.image_config import ImageConfig
from epihome.pipeline.image_homing import ImageHomingController
from epihome.sim.image_loop import simulate_images
from epihome.sim.truth import SimConfig
from epihome.world import PitchOscillation, RoomWorld, world_camera

FAST = Gains(k_rho=0.12, k_phi=0.4, k_alpha=0.8)  # 4x the reference gains
PUBLISHED = [(-4.0, -6.0, -50.0), (-2.0, -10.0, 0.0), (3.0, -8.0, 40.0)]
#: name -> (pitch deg, roll deg, oscillation (amplitude deg, frequency Hz) or None)
CASES: dict[str, tuple[float, float, tuple[float, float] | None]] = {
    "level": (0.0, 0.0, None),
    "pitch5": (5.0, 0.0, None),
    "pitch10": (10.0, 0.0, None),
    "roll2": (0.0, 2.0, None),
    "pitch5+osc1.5@1Hz": (5.0, 0.0, (1.5, 1.0)),
}
FLOOR_CM, FLOOR_HEADING_DEG = 1.0, 0.2
#: The floor with the mount self-calibrated (cm, deg).
FLOOR_CALIBRATED = (2.0, 0.5)
#: how the controller knows the mount: its camera model has it, it is not told (a level
#: model), or it calibrates it itself
GIVEN, NOT_GIVEN, CALIBRATED = "given", "not given", "calibrated"


def run_one(args: tuple) -> dict:
    case, start, tilt, duration, resolution = args
    pitch, roll, osc = CASES[case]
    mount = Mount(pitch, roll)
    cam = world_camera(resolution, mount=mount)
    ctrl_cam = cam if tilt == GIVEN else cam.with_mount(None)
    image = ImageConfig(calibrate_mount=tilt == CALIBRATED)
    oscillation = PitchOscillation(*osc) if osc is not None else None
    x, z, p = start
    with (
        RoomWorld(cam, oscillation=oscillation) as world,
        ImageHomingController(ctrl_cam, HomingConfig(gains=FAST), image) as ctl,
    ):
        try:
            r = simulate_images(
                np.array([x, z, math.radians(p)]), world, sim=SimConfig(duration=duration),
                controller=ctl,
            )  # fmt: skip
        except Exception as exc:  # noqa: BLE001 (a failed initialization is a result here)
            return {"case": case, "start": start, "tilt": tilt,
                    "stop_reason": f"{type(exc).__name__}: {exc}"[:120], "t_s": 0.0,
                    "position_error_cm": math.nan, "heading_error_deg": math.nan,
                    "mount_deg": None}  # fmt: skip
        rep = ctl.mount_report
    tr = r.trajectory
    est = rep.estimate if rep is not None else None
    return {
        "case": case,
        "start": start,
        "tilt": tilt,
        # the calibrated (pitch, roll) and their 1-sigmas (deg)
        "mount_deg": None
        if est is None
        else [
            round(v, 4)
            for v in (est.pitch_deg, est.roll_deg, est.sigma_pitch_deg, est.sigma_roll_deg)
        ],  # fmt: skip
        "stop_reason": tr.stop_reason[:120],
        "t_s": float(tr.t[-1]),
        "position_error_cm": 100.0 * float(math.hypot(*tr.pose[-1, :2])),
        "heading_error_deg": float(math.degrees(tr.pose[-1, 2])),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--duration", type=float, default=150.0)
    ap.add_argument("--resolution", default="640x480")
    ap.add_argument("--cases", default=",".join(c for c in CASES if c != "level"))
    ap.add_argument("--unknown", action="store_true", help="also run with the tilt not given")
    ap.add_argument("--calibrated", action="store_true", help="also self-calibrate the tilt")
    ap.add_argument("--only-calibrated", action="store_true",
                    help="only the self-calibrated runs")  # fmt: skip
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    cases = a.cases.split(",")
    unknown = [c for c in cases if c not in CASES]
    if unknown:
        ap.error(f"unknown case(s) {', '.join(unknown)}; choose from {', '.join(CASES)}")
    tilts = [] if a.only_calibrated else [GIVEN]
    tilts += [NOT_GIVEN] if a.unknown else []
    tilts += [CALIBRATED] if a.calibrated or a.only_calibrated else []
    jobs = [
        (case, start, tilt, a.duration, a.resolution)
        for tilt in tilts
        for case in cases
        for start in PUBLISHED
    ]
    with process_pool(a.workers) as pool:
        rows = list(pool.map(run_one, jobs))
    floors = {GIVEN: (FLOOR_CM, FLOOR_HEADING_DEG), CALIBRATED: FLOOR_CALIBRATED}
    ok = all(
        r["position_error_cm"] <= floors[r["tilt"]][0]
        and abs(r["heading_error_deg"]) <= floors[r["tilt"]][1]
        for r in rows
        if r["tilt"] in floors
    )
    if a.json:
        print(json.dumps({"floor_met": ok, "runs": rows}))
    else:
        for r in rows:
            x, z, p = r["start"]
            m = r["mount_deg"]
            read = "" if m is None else (f", read pitch {m[0]:.2f} +- {m[2]:.2f}, roll "
                                         f"{m[1]:.2f} +- {m[3]:.2f} deg")  # fmt: skip
            print(f"{r['case']:>18} ({x:g}, {z:g}, {p:g}) tilt {r['tilt']}: "
                  f"{r['stop_reason'][:40]:<40} at {r['t_s']:6.1f} s, "
                  f"{r['position_error_cm']:7.2f} cm, "
                  f"{r['heading_error_deg']:+8.3f} deg{read}")  # fmt: skip
        print(f"floors (given: {FLOOR_CM:g} cm and {FLOOR_HEADING_DEG:g} deg; calibrated: "
              f"{FLOOR_CALIBRATED[0]:g} cm and {FLOOR_CALIBRATED[1]:g} deg): "
              f"{'met' if ok else 'NOT met'}")  # fmt: skip
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
