"""Speed of ``epihome replay``: frames per second over a recorded 640 x 480 sequence.

    python benchmarks/replay_speed.py [--frames N] [--storage sqlite3|mcap] [--record] [--json]

Renders the room along a straight approach from (-0.4, -1.6, -10 deg) (300 frames, 12 Hz),
writes them as a ROS 2 bag (``sensor_msgs/Image`` rgb8 with ``camera_info``, written with
``rosbags``), then times ``epihome replay`` on it end to end (opening the bag, reading and
converting every image, the controller open loop, the plots and files). ``frames_per_s`` is
``summary.json``'s (frames over the replay loop's own time); ``wall_frames_per_s`` includes
opening the bag and writing the outputs; ``--record`` also writes the MCAP log. Floor
(issue #12): 3x real time at 12 Hz, i.e. at least 36 frames/s.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from epihome.cli import main as cli
from epihome.ros import msgs
from epihome.ros.images import array_to_image
from epihome.ros.sim_robot import camera_info_msg
from epihome.world.room import RoomWorld

FLOOR_FPS = 36.0
RATE_HZ = 12.0


def main(argv: list[str] | None = None) -> int:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--storage", choices=["sqlite3", "mcap"], default="sqlite3")
    ap.add_argument("--record", action="store_true", help="also write an MCAP log")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    ts = get_typestore(Stores.ROS2_HUMBLE)
    start, goal = np.array([-0.4, -1.6, math.radians(-10)]), np.array([-0.05, -0.4, 0.0])
    with tempfile.TemporaryDirectory() as tmp:
        tmp_path = Path(tmp)
        bag = tmp_path / "bag"
        storage = StoragePlugin.MCAP if args.storage == "mcap" else StoragePlugin.SQLITE3
        with RoomWorld() as world:
            target = world.render((0.0, 0.0, 0.0))
            camera = world.camera
            with Writer(bag, version=8, storage_plugin=storage) as w:
                c_img = w.add_connection("/camera/image_raw", "sensor_msgs/msg/Image",
                                         typestore=ts)  # fmt: skip
                c_info = w.add_connection("/camera/camera_info", "sensor_msgs/msg/CameraInfo",
                                          typestore=ts)  # fmt: skip
                for k, s in enumerate(np.linspace(0, 1, args.frames)):
                    stamp = msgs.time_from_s(100.0 + k / RATE_HZ)
                    ns = msgs.stamp_to_ns(stamp)
                    rgb = world.render(start + s * (goal - start))
                    w.write(c_info, ns, camera_info_msg(camera, stamp, "camera").serialize())
                    w.write(c_img, ns, array_to_image(rgb, stamp).serialize())
        target_png = tmp_path / "target.png"
        cv2.imwrite(str(target_png), cv2.cvtColor(target, cv2.COLOR_RGB2BGR))
        out = tmp_path / "out"
        tic = time.perf_counter()
        extra = ["--record", str(tmp_path / "run.mcap")] if args.record else []
        code = cli(["replay", str(bag), "--target", str(target_png), "--out", str(out), *extra])
        wall = time.perf_counter() - tic
        if code != 0:
            return code
        summary = json.loads((out / "summary.json").read_text())
    result = {
        "frames": summary["frames"],
        "frames_ok": summary["frames_ok"],
        "frames_per_s": summary["frames_per_s"],
        "wall_frames_per_s": summary["frames"] / wall,
        "x_real_time": summary["frames_per_s"] / RATE_HZ,
        "storage": args.storage,
        "record": args.record,
    }
    if args.json:
        print(json.dumps(result))
    else:
        print(
            f"replay: {result['frames']} frames ({result['frames_ok']} with a command) at "
            f"{result['frames_per_s']:.1f} frames/s ({result['x_real_time']:.1f}x real time at "
            f"{RATE_HZ:g} Hz; {result['wall_frames_per_s']:.1f} frames/s with opening and "
            f"writing); floor {FLOOR_FPS:g} frames/s"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
