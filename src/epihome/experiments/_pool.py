"""The worker pool of the experiments: fresh interpreters, never ``fork``.

``fork`` copies a process that may hold running threads (OpenCV's, Cyclone DDS's, the image
controller's replenishment worker, a renderer's); a lock one of them held is then held
forever in the child, which hangs the whole run. ``spawn`` starts clean interpreters: about
a second more per worker, and safe from any caller (a test worker, a notebook, the CLI).
"""

from __future__ import annotations

import multiprocessing
from concurrent.futures import ProcessPoolExecutor


def process_pool(workers: int) -> ProcessPoolExecutor:
    """A pool of ``workers`` spawned processes (see the module docstring for why not fork)."""
    return ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))
