"""Search for the target and retry, with the real image controller in the rendered room
(epihome.pipeline.recovery)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from epihome.control.law import Gains
from epihome.errors import InvalidParameterError
from epihome.pipeline.homing import HomingConfig
from epihome.pipeline.image_homing import ImageHomingController
from epihome.pipeline.recovery import (
    NOT_FOUND,
    RecoveringHoming,
    RetryConfig,
    SearchConfig,
)
from epihome.sim.faults import Faults
from epihome.sim.image_loop import simulate_images
from epihome.sim.truth import SimConfig

FAST = Gains(k_rho=0.24, k_phi=0.8, k_alpha=1.6)  # 8x the reference gains


@pytest.fixture(scope="module")
def small_world():
    from epihome.world import RoomWorld, world_camera

    with RoomWorld(world_camera("320x240")) as w:
        yield w


def run(world, start_deg, faults=None, search=None, retry=None, duration=120.0):
    ctl = RecoveringHoming(ImageHomingController(world.camera, HomingConfig(gains=FAST)),
                           search or SearchConfig(), retry or RetryConfig())  # fmt: skip
    x, z, p = start_deg
    run = simulate_images(np.array([x, z, math.radians(p)]), world, controller=ctl,
                          sim=SimConfig(duration=duration), faults=faults,
                          patience_s=30.0)  # fmt: skip
    return ctl, run.trajectory


def test_a_start_facing_away_turns_until_it_sees_the_target_then_homes(small_world):
    ctl, tr = run(small_world, (-0.4, -1.6, 150.0))
    assert tr.stop_reason in ("arrived", "converged"), tr.stop_reason
    assert math.hypot(*tr.pose[-1, :2]) < 0.01 and abs(math.degrees(tr.pose[-1, 2])) < 0.5
    # it turned in place first (to the left, at the search rate) and did not drive meanwhile
    turning = np.flatnonzero(np.isclose(tr.omega, 0.3))
    assert len(turning) > 12 and np.all(tr.v[: turning[-1]] == 0.0)
    assert len(ctl.attempts) == 1 and ctl.attempts[0].outcome == "arrived"


def test_every_track_lost_for_3_s_backs_off_searches_and_homes_again(small_world):
    ctl, tr = run(small_world, (-0.4, -1.6, -10.0), faults=Faults(blackout=(8.0, 3.0)))
    assert tr.stop_reason in ("arrived", "converged"), tr.stop_reason
    assert math.hypot(*tr.pose[-1, :2]) < 0.01
    first, second = ctl.attempts
    assert first.outcome == "too few correspondences" and "0 tracked points" in first.reason
    assert second.outcome in ("arrived", "")
    assert np.any(tr.v < 0.0)  # the bounded reverse
    assert -tr.v[tr.v < 0].min() <= RetryConfig().backoff_v_m_s + 1e-12


def test_a_target_never_in_view_fails_after_the_turn_and_says_so(small_world):
    rng = np.random.default_rng(0)
    noise_target = rng.integers(0, 256, (240, 320, 3), dtype=np.uint8)  # matches nothing
    ctl = RecoveringHoming(ImageHomingController(small_world.camera, HomingConfig(gains=FAST)),
                           SearchConfig(max_turn_rad=math.pi / 2))  # fmt: skip
    first = small_world.render((-0.4, -1.6, 0.0))
    ctl.initialize(noise_target, first, 0.0)
    cmds = [ctl.step(first, k / 12) for k in range(1, 130)]
    turning = [c for c in cmds if c.mode == "search"]
    assert turning and all(c.v == 0.0 and c.omega >= 0 for c in turning)
    assert sum(c.omega == 0.3 for c in turning) > 30  # turning, with stops to look
    last = cmds[-1]
    assert (last.v, last.omega, last.status) == (0.0, 0.0, NOT_FOUND)
    # a search frame whose time does not increase is refused: no turn on a broken clock
    ctl2 = RecoveringHoming(ImageHomingController(small_world.camera, HomingConfig(gains=FAST)))
    ctl2.initialize(noise_target, first, 0.0)
    assert ctl2.step(first, 0.5).mode == "search"
    back = ctl2.step(first, 0.4)
    assert (back.v, back.omega, back.status) == (0.0, 0.0, "bad input")
    assert "not after the previous frame" in back.message
    assert "after turning 9" in last.message and "best" in last.message
    assert ctl.state == "failed"


def test_the_attempts_run_out_and_each_reason_is_given(small_world):
    retry = RetryConfig(max_attempts=2, give_up_after_s=1.0)
    ctl, tr = run(small_world, (-0.4, -1.6, -10.0), faults=Faults(blackout=(6.0, math.inf)),
                  retry=retry, duration=60.0)  # fmt: skip
    last = ctl.history[-1]
    assert ctl.state == "failed"
    assert tr.v[-1] == 0.0 and tr.omega[-1] == 0.0
    assert "gave up after 2 attempt(s): attempt 1: too few correspondences" in last.message
    assert "attempt 2: target not found after turning 36" in last.message


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: SearchConfig(omega_rad_s=0.0), "omega_rad_s must be a positive number"),
        (lambda: SearchConfig(direction=0), "direction must be 1 or -1"),
        (lambda: RetryConfig(backoff_m=-1.0), "backoff_m must be a positive number"),
    ],
)
def test_bad_settings_name_the_value(make, match):
    with pytest.raises(InvalidParameterError, match=match):
        make()


# ---------------------------------------------------------------------- the action shape
def drive(world, start, commands):
    """Frames of the room at the robot's pose, the robot moved by the commands sent."""
    from epihome.robot.kinematics import integrate_exact

    pose = np.array([start[0], start[1], math.radians(start[2])])
    dt = 1.0 / 12.0
    for k in range(12 * 120):
        yield world.render(pose), k * dt
        v, w = commands[-1] if commands else (0.0, 0.0)
        pose = integrate_exact(pose, v, w, dt)


def test_the_task_gives_feedback_every_frame_and_the_result():
    from epihome.pipeline.task import HomingTask
    from epihome.world import RoomWorld, world_camera

    with RoomWorld(world_camera("320x240")) as world:
        target = world.render((0.0, 0.0, 0.0))
        task = HomingTask(world.camera, target, HomingConfig(gains=FAST))
        sent: list[tuple[float, float]] = []
        feedback = []
        result = task.run(drive(world, (-0.4, -1.6, -10.0), sent),
                          send=lambda v, w: sent.append((v, w)),
                          on_feedback=feedback.append)  # fmt: skip
    assert result.arrived and result.status == "arrived" and not result.canceled
    assert len(feedback) == result.frames == len(sent)
    assert feedback[0].mode == "approach" and feedback[0].attempt == 1
    homing = [f for f in feedback if f.mode == "approach" and math.isfinite(f.distance_m)]
    assert homing[0].distance_m > 1.0 > 0.05 > homing[-1].distance_m
    assert sent[-1] == (0.0, 0.0)


def test_cancel_stops_the_robot_on_the_next_frame():
    from epihome.pipeline.task import HomingTask
    from epihome.world import RoomWorld, world_camera

    with RoomWorld(world_camera("320x240")) as world:
        target = world.render((0.0, 0.0, 0.0))
        task = HomingTask(world.camera, target, HomingConfig(gains=FAST))
        sent: list[tuple[float, float]] = []
        gen = task.feedback(drive(world, (-0.4, -1.6, -10.0), sent),
                            send=lambda v, w: sent.append((v, w)))  # fmt: skip
        for _ in range(24):
            fb = next(gen)
        assert fb.status == "ok" and (fb.v != 0.0 or fb.omega != 0.0)
        task.cancel()
        with pytest.raises(StopIteration) as stop:
            next(gen)
    result = stop.value.value
    assert result.canceled and not result.arrived and result.status == "canceled"
    assert sent[-1] == (0.0, 0.0) and result.frames == 25
