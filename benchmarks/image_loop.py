"""Per-frame time of the image pipeline at 640 x 480 (tracking + estimation + state + control).

    python benchmarks/image_loop.py [--frames N] [--start X,Z,PHI_DEG] [--tracks K]
                                    [--replenish-latency FRAMES] [--json]

Runs :func:`epihome.sim.image_loop.simulate_images` in the rendered room from a start close
enough to the target for about ``--tracks`` (default 300) tracked points, for ``--frames``
control periods (default 300 = 25 s at 12 Hz), with OpenCV and NumPy on one thread. The
controller's time per frame (LK forward-backward, robust E_cv, state, filter, observer, law and
the replenishment work done in the step) is timed apart from the rendering. Replenishment's
detection runs on a second thread (``--replenish-latency 0``: in the step, on one core); the
time a step waited for it is reported apart (the simulation delivers frames faster than a
12 Hz camera). ``--json`` prints exactly
``{"frame_ms_median": ..., "frame_ms_p95": ..., "render_ms_median": ...,
"tracked_points_median": ...}``.
"""

from __future__ import annotations

import _one_thread  # noqa: F401 (one BLAS thread: before NumPy loads)

# isort: split

import argparse
import json
import math

import cv2
import numpy as np

from epihome.pipeline.homing import HomingConfig
from epihome.pipeline.image_homing import ImageConfig
from epihome.sim.image_loop import simulate_images
from epihome.sim.truth import SimConfig
from epihome.world import RoomWorld

FLOOR_MS = 10.0  # median per frame


def run(frames: int, start: tuple[float, float, float], tracks: int, latency: int = 2) -> dict:
    cv2.setNumThreads(1)
    sim = SimConfig(duration=frames / 12.0, position_tol_m=1e-9, heading_tol_deg=1e-9)
    image = ImageConfig(max_tracks=tracks, replenish_below=tracks, replenish_latency_frames=latency)
    x, z, phi_deg = start
    with RoomWorld() as world:
        r = simulate_images((x, z, math.radians(phi_deg)), world, HomingConfig(), image, sim)
    return {
        "frame_ms_median": float(np.median(r.frame_ms)),
        "frame_ms_p95": float(np.percentile(r.frame_ms, 95)),
        "frame_ms_max": float(r.frame_ms.max()),
        "replenish_wait_ms_max": float(r.replenish_wait_ms.max()),
        "replenishments": r.n_replenishments,
        "render_ms_median": float(np.median(r.render_ms)),
        "tracked_points_median": float(np.median(r.n_tracked)),
        "frames": int(r.frame_ms.size),
        "stop_reason": r.trajectory.stop_reason,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--start", default="-0.2,-0.8,-5", help="X,Z,PHI_DEG (m, m, deg)")
    ap.add_argument("--tracks", type=int, default=300)
    ap.add_argument("--replenish-latency", type=int, default=2, metavar="FRAMES")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    start = tuple(float(v) for v in a.start.split(","))
    if a.frames < 2 or len(start) != 3:
        ap.error("--frames must be >= 2 and --start X,Z,PHI_DEG")
    res = run(a.frames, start, a.tracks, a.replenish_latency)  # type: ignore[arg-type]
    if a.json:
        keys = ("frame_ms_median", "frame_ms_p95", "render_ms_median", "tracked_points_median")
        print(json.dumps({k: res[k] for k in keys}))
        return
    ok = "meets" if res["frame_ms_median"] <= FLOOR_MS else "MISSES"
    print(
        f"{res['frames']} frames, {res['tracked_points_median']:.0f} tracked points (median): "
        f"controller {res['frame_ms_median']:.2f} ms median, {res['frame_ms_p95']:.2f} ms p95, "
        f"{res['frame_ms_max']:.1f} ms max ({ok} the {FLOOR_MS:g} ms floor); "
        f"{res['replenishments']} replenishments, longest wait for one "
        f"{res['replenish_wait_ms_max']:.1f} ms; rendering {res['render_ms_median']:.2f} ms "
        f"median; run ended: {res['stop_reason']}"
    )


if __name__ == "__main__":
    main()
