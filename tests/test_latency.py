"""Camera latency: the command log, the state moved forward from an image's stamp, the
refusals, and the real controller in a loop whose camera is late (epihome.pipeline.latency,
epihome.sim.camera_clock)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from epihome.control.law import Gains
from epihome.perception.camera import PinholeCamera
from epihome.perception.scene import reference_scene
from epihome.pipeline.config import HomingConfig
from epihome.pipeline.homing import VisualHomingController
from epihome.pipeline.latency import CommandLog, predict_state
from epihome.pipeline.supervisor import Supervisor
from epihome.robot.kinematics import cartesian_to_polar, integrate_exact, polar_to_cartesian
from epihome.sim.camera_clock import CameraClock, PoseHistory
from epihome.sim.truth import SimConfig
from epihome.sim.vision import VisionConfig, simulate_vision

REF = Gains()


def gains(factor: float) -> Gains:
    return Gains(factor * REF.k_rho, factor * REF.k_phi, factor * REF.k_alpha)


def test_the_log_holds_each_command_until_the_next():
    log = CommandLog()
    log.reset(0.0)
    log.record(1.0, 0.2, 0.1)
    log.record(1.5, 0.1, -0.2)
    np.testing.assert_allclose(log.pieces(0.5, 2.0), [(0.5, 0.0, 0.0), (0.5, 0.2, 0.1),
                                                      (0.5, 0.1, -0.2)])  # fmt: skip
    assert log.mean(1.1, 1.4) == (0.2, 0.1)  # one piece: the command itself, exactly
    assert log.mean(1.0, 2.0) == pytest.approx((0.15, -0.05))
    pose = np.array([-1.0, -3.0, 0.2])
    by_hand = integrate_exact(integrate_exact(pose, 0.2, 0.1, 0.5), 0.1, -0.2, 0.5)
    np.testing.assert_allclose(log.predict(pose, 1.0, 2.0), by_hand, atol=1e-12)
    log.record(1.5, 0.3, 0.0)  # sent again at the same time: it replaces
    assert log.mean(1.6, 1.7) == (0.3, 0.0)


def test_the_polar_state_moves_as_the_robot_does():
    log = CommandLog()
    log.reset(0.0)
    log.record(0.0, 0.3, 0.4)
    log.record(0.08, 0.25, -0.1)
    for state in ([5.0, 0.3, -0.4], [2.0, math.pi - 0.2, 0.5]):
        alpha_star = 0.0 if abs(state[1]) < math.pi / 2 else math.pi
        got = predict_state(*state, alpha_star, log, 0.0, 0.15)
        pose = integrate_exact(integrate_exact(polar_to_cartesian(state), 0.3, 0.4, 0.08),
                               0.25, -0.1, 0.07)  # fmt: skip
        np.testing.assert_allclose(got, cartesian_to_polar(pose, alpha_star), atol=1e-12)
    assert predict_state(1.0, 0.1, 0.2, 0.0, log, 0.3, 0.3) == (1.0, 0.1, 0.2)


def test_an_image_too_old_or_from_the_future_stops_the_robot_and_says_why():
    sup = Supervisor(0.5, None, None)
    sup.reset(0.0)
    assert sup.stamp_and_now(10.0, 10.15, None) == (10.0, 10.15, None)
    assert sup.stamp_and_now(10.0, None, None) == (10.0, 10.0, None)
    # the stamps not trusted: the image is latency_s old
    assert sup.stamp_and_now(10.0, None, 0.12) == (pytest.approx(9.88), 10.0, None)
    _, _, old = sup.stamp_and_now(10.0, 10.7, None)
    assert (old.v, old.omega, old.status) == (0.0, 0.0, "bad input")
    assert "0.7 s old" in old.message and "max_gap_s = 0.5" in old.message
    _, _, ahead = sup.stamp_and_now(10.2, 10.0, None)
    assert ahead.status == "bad input" and "after now" in ahead.message
    _, _, broken = sup.stamp_and_now(10.0, math.nan, None)
    assert broken.status == "bad input" and "not finite" in broken.message


def test_the_camera_clock_hands_out_the_newest_image_delivered():
    clock = CameraClock(image_period_s=1 / 30, image_delay_s=0.1)
    taken = [clock.new_image(k / 20) for k in range(8)]  # commands at 20 Hz
    assert taken[:2] == [None, None]  # nothing delivered before 0.1 s
    assert taken[2] == pytest.approx(0.0) and taken[3] == pytest.approx(1 / 30)
    assert taken[4] == pytest.approx(3 / 30)  # 2/30 was skipped: a newer one had arrived
    slow = CameraClock(image_period_s=1 / 12)
    got = [slow.new_image(k / 24) for k in range(6)]  # commands at 24 Hz, images at 12
    assert [g is None for g in got] == [False, True, False, True, False, True]


def test_the_pose_history_is_the_exact_motion():
    hist = PoseHistory(0.1)
    pose = np.array([0.0, -2.0, 0.1])
    for k in range(5):
        hist.record(pose, 0.2, 0.3 - 0.1 * k)
        pose = integrate_exact(pose, 0.2, 0.3 - 0.1 * k, 0.1)
    expect = integrate_exact(integrate_exact(integrate_exact(np.array([0.0, -2.0, 0.1]), 0.2,
                             0.3, 0.1), 0.2, 0.2, 0.1), 0.2, 0.1, 0.05)  # fmt: skip
    np.testing.assert_allclose(hist.pose_at(0.25), expect, atol=1e-12)


def run(factor: float, delay_s: float, compensate: bool = True, **sim):
    cfg = HomingConfig.ours(gains=gains(factor), threshold_px=1.5, seed=1,
                            latency_s=None if compensate else 0.0)  # fmt: skip
    vision = VisionConfig(camera=PinholeCamera.reference(), noise_px=0.5, seed=1)
    start = np.array([3.0, -8.0, math.radians(40.0)])
    return simulate_vision(start, reference_scene(0).points, cfg, vision,
                           SimConfig(duration=200.0, image_delay_s=delay_s, **sim),
                           controller=VisualHomingController(cfg)).trajectory  # fmt: skip


def test_at_4x_gains_a_150_ms_late_camera_still_arrives():
    tr = run(4.0, 0.15)
    m = tr.metrics()
    assert tr.stop_reason == "arrived", tr.stop_reason
    assert m["final_position_error_m"] < 0.01 and m["final_heading_error_deg"] < 0.2


def test_at_16x_gains_the_compensation_keeps_the_heading():
    """Measured from (3, -8, 40 deg) at 0.5 px: 0.003 deg with the latency made up, 0.038
    deg when the image is taken as current (the heading loop's lag)."""
    on, off = run(16.0, 0.15), run(16.0, 0.15, compensate=False)
    assert on.stop_reason == "arrived" and off.stop_reason == "arrived"
    h_on, h_off = (tr.metrics()["final_heading_error_deg"] for tr in (on, off))
    assert h_on < 0.01 < h_off, (h_on, h_off)


def test_a_30_hz_camera_and_20_hz_commands():
    tr = run(4.0, 0.05, dt=0.05, image_period_s=1 / 30)
    assert tr.stop_reason == "arrived", tr.stop_reason
    assert tr.metrics()["final_position_error_m"] < 0.01
