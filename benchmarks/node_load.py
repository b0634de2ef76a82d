"""``epihome node`` under load: 2 cores, one kept busy, 12 Hz images for 60 s.

    python benchmarks/node_load.py [--seconds S] [--rate HZ] [--no-load] [--json]

Starts ``epihome node`` as its own process on a random domain over loopback, and one process
that keeps a core busy (a Python loop, as ``yes > /dev/null``), then publishes 640 x 480
``rgb8`` frames of the room (the camera moving from (-0.4, -1.6, -10 deg) towards the goal)
with ``camera_info`` at ``--rate`` for ``--seconds``. The stream itself never leaves a gap
over one frame period, so every frame the node refuses as "frames were lost" is a stop the
node made itself. Reported (``--json``): frames published, received and dropped by the node,
``self_refusals`` (frames refused for a gap: floor 0), ``watchdog_stops`` (zeros sent because
no command followed a moving one within ``watchdog_s``), ``late_frames`` (commands withheld:
their image was older than ``watchdog_s``), ``own_gaps_bridged``, and ``max_command_gap_s``,
the longest time from a moving command on ``/cmd_vel`` to the next command, after the first
3 s (initialization; floor: ``watchdog_s`` + one frame period; after a zero command the robot
is stopped and the node may take its time).
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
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

WATCHDOG_S = 0.5  # the node's default
GAINS = ("--k-rho", "0.12", "--k-phi", "0.4", "--k-alpha", "0.8")


def _busy() -> None:  # one core at 100 %, as `yes > /dev/null`
    while True:
        pass


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=12.0)
    ap.add_argument("--no-load", action="store_true", help="Leave both cores to the node.")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    os.environ["CYCLONEDDS_URI"] = loopback_xml()
    domain = random.SystemRandom().randint(1, 232)
    n = int(round(args.seconds * args.rate))
    start, goal = np.array([-0.4, -1.6, math.radians(-10)]), np.array([0.0, -0.3, 0.0])
    with RoomWorld() as world:
        target = world.render((0.0, 0.0, 0.0))
        poses = start + np.linspace(0, 1, n)[:, None] * (goal - start)
        frames = [array_to_image(world.render(p), msgs.Time()) for p in poses]
        camera = world.camera
    load = None
    if not args.no_load:
        load = multiprocessing.Process(target=_busy, daemon=True)
        load.start()
    try:
        with node_process(target, domain, *GAINS):
            result = _measure(domain, frames, camera, args.rate)
    finally:
        if load is not None:
            load.terminate()
    result["load"] = "none" if args.no_load else "one core busy"
    floor_gap = WATCHDOG_S + 1.0 / args.rate
    result["floor_max_command_gap_s"] = floor_gap
    result["floors_hold"] = result["self_refusals"] == 0 and result["max_command_gap_s"] <= (
        floor_gap
    )
    if args.json:
        print(json.dumps(result))
    else:
        print(
            f"{result['load']}: {result['frames_published']} frames at {args.rate:g} Hz, "
            f"{result['frames_received']} received, {result['frames_dropped']} dropped by the "
            f"node; self refusals {result['self_refusals']} (floor 0), watchdog stops "
            f"{result['watchdog_stops']}, late frames {result['late_frames']}, own gaps "
            f"bridged {result['own_gaps_bridged']}; longest time between commands "
            f"{result['max_command_gap_s']:.3f} s (floor {floor_gap:.3f} s)"
        )
    return 0 if result["floors_hold"] else 1


def _measure(domain: int, frames: list, camera, rate: float) -> dict:  # noqa: ANN001
    peer = RosPeer(domain)
    cmd_times: list[tuple[float, bool]] = []  # (receive s, moving)
    statuses: list[tuple[str, dict[str, str]]] = []
    lock = threading.Lock()

    def on_cmd(m: msgs.Twist) -> None:
        with lock:
            cmd_times.append((time.monotonic(), m.linear.x != 0.0 or m.angular.z != 0.0))

    def on_status(m: msgs.DiagnosticArray) -> None:
        s = m.status[0]
        with lock:
            statuses.append((s.message, {kv.key: kv.value for kv in s.values}))

    peer.subscribe("/cmd_vel", msgs.Twist, on_cmd)
    peer.subscribe("/epihome/status", msgs.DiagnosticArray, on_status)
    t0 = publish_frames(peer, frames, camera, rate)
    time.sleep(1.0)
    peer.close()
    with lock:
        cmds = np.array(cmd_times).reshape(-1, 2)
        texts = [s for s, _ in statuses]
        last = statuses[-1][1] if statuses else {}
    return {
        "frames_published": len(frames),
        "frames_received": int(last.get("frames_received", 0)),
        "frames_dropped": int(last.get("frames_dropped", 0)),
        "self_refusals": sum("frames were lost" in s for s in texts),
        "watchdog_stops": sum(s.startswith("watchdog: no command") for s in texts),
        "late_frames": sum(s.startswith("late frame") for s in texts),
        "own_gaps_bridged": int(last.get("own_gaps_bridged", 0)),
        "commands": len(cmds),
        "max_command_gap_s": _max_gap_after_moving(cmds, t0 + 3.0, t0 + len(frames) / rate),
    }


def _max_gap_after_moving(cmds: np.ndarray, t_from: float, t_to: float) -> float:
    """Longest time (s) from a moving command received in ``[t_from, t_to]`` to the next."""
    t, moving = cmds[:, 0], cmds[:, 1].astype(bool)
    gaps = np.diff(t)
    pick = moving[:-1] & (t[:-1] >= t_from) & (t[:-1] <= t_to)
    return float(gaps[pick].max()) if pick.any() else math.nan


if __name__ == "__main__":
    sys.exit(main())
