"""BLAS on one thread inside the image controller's frames (epihome.threads)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from threadpoolctl import threadpool_info, threadpool_limits

from epihome.perception.features import _products
from epihome.pipeline.image_homing import ImageHomingController
from epihome.threads import one_blas_thread


def _blas_threads() -> list[int]:
    return [int(i["num_threads"]) for i in threadpool_info() if i["user_api"] == "blas"]


@pytest.fixture
def two_blas_threads():
    if not _blas_threads():
        pytest.skip("threadpoolctl finds no BLAS library in this NumPy")
    with threadpool_limits(2, "blas"):
        if max(_blas_threads()) < 2:
            pytest.skip("this BLAS runs on one thread only")
        yield


def test_one_blas_thread_limits_inside_and_restores_after(two_blas_threads):
    with one_blas_thread():
        assert _blas_threads() and set(_blas_threads()) == {1}
    assert max(_blas_threads()) == 2


def test_the_image_controller_runs_its_frames_on_one_blas_thread(
    world, two_blas_threads, monkeypatch
):
    """The controller's own stages (the correspondence controller's control step and the
    initialization's) run with BLAS limited; the caller's setting is back afterwards."""
    seen: list[list[int]] = []
    ctl = ImageHomingController(world.camera)
    for name in ("control", "initialize"):
        real = getattr(ctl.core, name)

        def spy(*a, _real=real, **kw):  # noqa: ANN002, ANN003, ANN202
            seen.append(_blas_threads())
            return _real(*a, **kw)

        monkeypatch.setattr(ctl.core, name, spy)
    p0 = np.array([-1.0, -3.0, math.radians(-20.0)])
    with ctl:
        ctl.initialize(world.render(np.zeros(3)), world.render(p0))
        cmd = ctl.step(world.render(p0), 0.1, motion=(0.0, 0.0))
    assert cmd.ok, cmd.message
    assert len(seen) == 2 and all(set(s) == {1} for s in seen), seen
    assert max(_blas_threads()) == 2


def test_descriptor_products_equal_numpys():
    rng = np.random.default_rng(3)
    q = rng.random((300, 128), dtype=np.float32)
    t = rng.random((500, 128), dtype=np.float32)
    p = _products(q, t)
    assert p.dtype == np.float32 and p.shape == (300, 500)
    ref = q.astype(np.float64) @ t.T.astype(np.float64)
    assert np.allclose(p, ref, rtol=1e-5, atol=1e-4)
