"""Latency of ``epihome node``: from an image published to the ``cmd_vel`` it caused.

    python benchmarks/node_latency.py [--frames N] [--rate HZ] [--json]

Starts ``epihome node --stamped`` as its own process on a random domain over loopback (Cyclone
restricted to ``lo``), then publishes ``N`` pre-rendered 640 x 480 ``rgb8`` frames of the room
(the camera moving from (-0.2, -0.8, -5 deg) towards the goal, so the controller tracks up to
300 points) with ``camera_info`` at ``--rate``. The node stamps its ``TwistStamped`` with the
image's stamp, so each command names the frame it came from; the latency is its receive time
minus that frame's publish time (both on this machine's monotonic clock). Frames the node
dropped (still busy) have no command. The first 24 commands (initialization, the first
replenishment) are left out. ``--json`` prints ``{"latency_ms_median", "latency_ms_p95",
"latency_ms_max", "commands", "frames", "dropped", "node_image_age_ms_median",
"node_wait_ms_median", "node_frame_ms_median"}`` (the last three from the node's status).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import sys
import threading
import time

import numpy as np
from _node import node_process, publish_frames

from epihome.ros import msgs
from epihome.ros.dds import RosPeer, loopback_xml
from epihome.ros.images import array_to_image
from epihome.world.room import RoomWorld

FLOOR_MS = 15.0  # issue #11: median at most 15 ms
WARMUP = 24


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--rate", type=float, default=12.0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    os.environ["CYCLONEDDS_URI"] = loopback_xml()
    domain = random.SystemRandom().randint(1, 232)
    start, goal = np.array([-0.2, -0.8, math.radians(-5)]), np.array([0.0, -0.5, 0.0])
    with RoomWorld() as world:
        target = world.render((0.0, 0.0, 0.0))
        poses = start + np.linspace(0, 1, args.frames)[:, None] * (goal - start)
        frames = [world.render(p) for p in poses]
        camera = world.camera
    with node_process(target, domain, "--stamped"):
        result = _measure(domain, frames, camera, args.rate)
    if args.json:
        print(json.dumps(result))
    else:
        print(
            f"latency median {result['latency_ms_median']:.2f} ms, p95 "
            f"{result['latency_ms_p95']:.2f} ms, max {result['latency_ms_max']:.2f} ms over "
            f"{result['commands']} commands ({result['dropped']} of {result['frames']} frames "
            f"without one); image age on arrival {result['node_image_age_ms_median']:.2f} ms, "
            f"wait {result['node_wait_ms_median']:.2f} ms, in the node "
            f"{result['node_frame_ms_median']:.2f} ms; floor {FLOOR_MS:g} ms"
        )
    return 0


def _measure(domain: int, frames: list, camera, rate: float) -> dict:  # noqa: ANN001
    peer = RosPeer(domain)
    sent: dict[tuple[int, int], float] = {}
    got: dict[tuple[int, int], float] = {}
    lock = threading.Lock()

    def on_cmd(m: msgs.TwistStamped) -> None:
        key = (int(m.header.stamp.sec), int(m.header.stamp.nanosec))
        now = time.monotonic()
        with lock:
            got.setdefault(key, now)

    parts: dict[str, list[float]] = {"frame_ms": [], "wait_ms": [], "image_age_ms": []}

    def on_status(m: msgs.DiagnosticArray) -> None:
        v = {kv.key: kv.value for kv in m.status[0].values}
        if "frame_ms" in v:
            with lock:
                for key, values in parts.items():
                    values.append(float(v.get(key, "nan")))

    peer.subscribe("/cmd_vel", msgs.TwistStamped, on_cmd)
    peer.subscribe("/epihome/status", msgs.DiagnosticArray, on_status)

    def on_send(stamp: msgs.Time) -> None:
        with lock:
            sent[(int(stamp.sec), int(stamp.nanosec))] = time.monotonic()

    msgs_out = [array_to_image(f, msgs.Time()) for f in frames]
    publish_frames(peer, msgs_out, camera, rate, on_send)
    time.sleep(1.0)
    peer.close()
    keys = sorted(sent)[WARMUP:]
    lat = np.array([1e3 * (got[k] - sent[k]) for k in keys if k in got])
    return {
        "latency_ms_median": float(np.median(lat)) if lat.size else math.nan,
        "latency_ms_p95": float(np.percentile(lat, 95)) if lat.size else math.nan,
        "latency_ms_max": float(lat.max()) if lat.size else math.nan,
        "commands": int(lat.size),
        "frames": len(keys),
        "dropped": len(keys) - int(lat.size),
        # where the time goes: the image's age when the node received it (serialization and
        # transport), its wait for the worker, the node's work (conversion + controller); the
        # rest is the command's way back
        **{
            f"node_{key[:-3]}_ms_median": float(np.nanmedian(values[WARMUP:]))
            if len(values) > WARMUP
            else math.nan
            for key, values in parts.items()
        },
    }


if __name__ == "__main__":
    sys.exit(main())
