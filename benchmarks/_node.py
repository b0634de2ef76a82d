"""Shared by the node benchmarks: ``epihome node`` as its own process for the length of a
``with`` block (run as ``python benchmarks/NAME.py``, so this folder is on ``sys.path``)."""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import cv2
import numpy as np


@contextmanager
def node_process(target: np.ndarray, domain: int, *args: str) -> Iterator[subprocess.Popen]:
    """Start ``epihome node --target TARGET --domain-id DOMAIN ARGS`` (``target``: RGB uint8);
    terminate it when the block ends."""
    with tempfile.TemporaryDirectory() as tmp:
        target_png = Path(tmp) / "target.png"
        cv2.imwrite(str(target_png), cv2.cvtColor(target, cv2.COLOR_RGB2BGR))
        node = subprocess.Popen(
            [sys.executable, "-m", "epihome.cli", "node", "--target", str(target_png),
             "--domain-id", str(domain), *args],
            stderr=subprocess.DEVNULL,
        )  # fmt: skip
        try:
            yield node
        finally:
            node.terminate()
            node.wait(timeout=10)


def publish_frames(
    peer: Any, frames: list, camera: Any, rate: float,
    on_send: Callable[[Any], None] | None = None,
) -> float:  # fmt: skip
    """After 3 s for the node to start and discover us, publish ``frames`` (``Image``
    messages) on ``/camera/image_raw``, each after its ``camera_info``, at ``rate`` Hz on this
    machine's clock, stamped with the wall time; ``on_send(stamp)`` just before each image.
    Returns the monotonic time (s) of the first frame."""
    from epihome.ros import msgs
    from epihome.ros.sim_robot import camera_info_msg

    image_w = peer.publisher("/camera/image_raw", msgs.Image, sensor=True)
    info_w = peer.publisher("/camera/camera_info", msgs.CameraInfo, sensor=True)
    time.sleep(3.0)
    t0 = time.monotonic()
    for k, m in enumerate(frames):
        stamp = msgs.time_from_s(time.time())
        m.header.stamp = stamp
        info_w.write(camera_info_msg(camera, stamp, "camera"))
        if on_send is not None:
            on_send(stamp)
        image_w.write(m)
        delay = t0 + (k + 1) / rate - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    return t0
