"""One BLAS thread while an image frame is processed.

The image controller's linear algebra is small (3 x 3 to 9 x 9 systems, a few hundred
residuals), so BLAS threads gain nothing in it. They cost a great deal, though: after a
call, OpenBLAS keeps its worker threads spinning for a while, and on a machine with few
cores they take the cores from OpenCV's own threads in the SIFT detection that follows.
Measured on 2 cores, 1241 x 376 KITTI frames: a detection took 34 ms alone and 55-65 ms
when a NumPy matrix product ran between two detections; with BLAS at one thread, 36-38 ms.
The descriptor distances, the one product large enough for threads to pay, use OpenCV's
``cv2.gemm`` instead (:mod:`epihome.perception.features`), which runs on OpenCV's threads.

:func:`one_blas_thread` limits BLAS to one thread (``threadpoolctl``) for the duration of
a ``with`` block and restores the previous setting after it; a program's own BLAS use
outside the controller keeps its threads.
"""

from __future__ import annotations

import threading
from contextlib import AbstractContextManager

from threadpoolctl import ThreadpoolController

_controller: ThreadpoolController | None = None
_lock = threading.Lock()


def one_blas_thread() -> AbstractContextManager[object]:
    """A context in which BLAS runs on one thread (see the module docstring).

    The libraries are inspected once, on first use (about 1 ms); entering and leaving
    costs about 7 microseconds."""
    global _controller
    with _lock:
        if _controller is None:
            _controller = ThreadpoolController()
        ctl = _controller
    return ctl.limit(limits=1, user_api="blas")


__all__ = ["one_blas_thread"]
