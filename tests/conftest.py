"""Shared fixtures (the rendered room, built once per test session, about 2 s), the order of the
tests, and the portability switches of the suite (README, Development).

``EPIHOME_TEST_PERTURB=1e-12`` multiplies every start pose and every scene point that enters a
closed loop (``simulate_batch``/``simulate_truth``, ``simulate_vision``, ``simulate_images``)
by ``1 + eps u``, ``u`` in ``[-1, 1]`` a hash of the number's own bits (and of
``EPIHOME_TEST_PERTURB_SEED``): another machine's last bits, imitated. As on another machine,
the same number is always perturbed the same way, so two runs of the same inputs in one test
(A/B comparisons, a batch against its single runs, forked worker processes) still agree
exactly. A test that fails under it depends on the last bits of floating point. It acts in
the test process and its forks, not in the programs some tests start (the CLI, the ROS 2
node).

Hypothesis draws new examples on every run unless ``CI`` is set: then the ``ci`` profile
(derandomized, no example database) makes the suite the same on every run and machine.
"""

from __future__ import annotations

import functools
import os
import sys

import numpy as np
import pytest
from hypothesis import settings

settings.register_profile("ci", derandomize=True, database=None, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")

#: Tests that take 10 s or more on 2 cores (``--durations``), longest first, started before
#: the rest so that ``-n auto`` does not end on one long test while the other worker idles.
#: A name matches a test whose node id contains it; the rest keep their file order.
HEAVY_FIRST = (
    "test_ros_node.py::test_sim_robot_and_node_drive_to_the_goal",
    "test_faults.py::test_fault_all_tracks_lost_for_one_second_images",
    "test_image_loop.py::test_replenishment_keeps_an_occluded_run_alive",
    "test_goal_accuracy.py::test_the_image_loop_refines_its_virtual_target_on_the_way",
    "test_reproduce.py::test_reproduce_quick_writes_every_file",
    "test_image_loop.py::test_image_loop_converges_from_published_starts",
    "test_settling.py::test_ours_settles_under_noise",
    "test_goal_accuracy.py::test_reanchoring_keeps_the_tracks_on_their_target_features",
    "test_ros_node.py::test_a_distortion_left_out_of_camera_info",
    "test_vision_loop.py::test_e_ct_collapses_while_e_cv_stays_well_defined",
    "test_vision_loop.py::test_published_start_with_noise_ends_near_target",
    "test_vision_loop.py::test_calibration_error_runs_end_near_the_target",
    "test_observer.py::test_far_start_without_observer_is_slower_than_with_it",
    "test_ros_node.py::test_cut_image_stream",
    "test_image_loop.py::test_replenished_tracks_sit_on_their_target_features",
    "test_image_loop.py::test_background_replenishment_is_repeatable",
)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    def rank(item: pytest.Item) -> int:
        return next(
            (i for i, name in enumerate(HEAVY_FIRST) if name in item.nodeid), len(HEAVY_FIRST)
        )

    items.sort(key=rank)  # stable: the rest keep their order


def pytest_configure(config: pytest.Config) -> None:
    eps = os.environ.get("EPIHOME_TEST_PERTURB")
    if eps:
        _perturb_closed_loop_inputs(float(eps))


def _perturb_closed_loop_inputs(eps: float) -> None:
    """Wrap the closed-loop entry points so that their start poses and scene points are
    perturbed by a relative ``eps`` (module doc), wherever they were imported from."""
    import epihome.sim.image_loop as image_loop
    import epihome.sim.truth as truth
    import epihome.sim.vision as vision

    seed = np.uint64(
        int(os.environ.get("EPIHOME_TEST_PERTURB_SEED", "0")) * 0x2545F4914F6CDD1D % 2**64
    )

    def nudge(a: object) -> np.ndarray:
        a = np.array(a, dtype=float)  # a copy: the caller's array is left alone
        with np.errstate(over="ignore"):  # uint64 arithmetic wraps, as a hash should
            h = (a.view(np.uint64) ^ seed) * np.uint64(0x9E3779B97F4A7C15)
            h ^= h >> np.uint64(29)
            h *= np.uint64(0xBF58476D1CE4E5B9)
            h ^= h >> np.uint64(32)
        u = (h >> np.uint64(11)).astype(float) * 2.0**-52 - 1.0  # in [-1, 1)
        return a * (1.0 + eps * u)

    def wrap(module: object, name: str, n_args: int) -> None:
        orig = getattr(module, name)

        @functools.wraps(orig)
        def perturbed(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
            args = tuple(nudge(a) if i < n_args else a for i, a in enumerate(args))
            return orig(*args, **kwargs)

        # every module that already holds the function (``from ... import``) gets the wrapper
        for mod in list(sys.modules.values()):
            if mod is not None and getattr(mod, name, None) is orig:
                setattr(mod, name, perturbed)

    wrap(truth, "simulate_batch", 1)  # simulate_truth goes through it
    wrap(vision, "simulate_vision", 2)  # start and the scene's points
    wrap(image_loop, "simulate_images", 1)


@pytest.fixture(scope="session")
def world():
    from epihome.world import RoomWorld

    with RoomWorld() as w:
        yield w
