"""The baseline without a virtual target: servoing from E_ct alone (epihome.pipeline.pbvs)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from epihome.errors import InvalidParameterError
from epihome.perception.camera import PinholeCamera
from epihome.perception.scene import reference_scene
from epihome.pipeline.config import HomingConfig
from epihome.pipeline.controller import Controller
from epihome.pipeline.pbvs import EctServoController
from epihome.sim.truth import SimConfig
from epihome.sim.vision import VisionConfig, simulate_vision

START = np.array([-2.0, -10.0, 0.0])


def run(noise_px: float, horizon_s: float = 450.0):
    cfg = HomingConfig.ours(terminal_phase=False, state_filter=False, seed=1,
                            threshold_px=max(1.0, 3 * noise_px))  # fmt: skip
    ctl = EctServoController(cfg, rho0_m=math.hypot(*START[:2]))
    vision = VisionConfig(camera=PinholeCamera.reference(), noise_px=noise_px, seed=1)
    out = simulate_vision(START, reference_scene(0).points, cfg, vision,
                          SimConfig(duration=horizon_s), controller=ctl)  # fmt: skip
    return ctl, out.trajectory


def test_without_noise_it_arrives_and_its_distance_is_the_dead_reckoned_truth():
    ctl, tr = run(0.0)
    assert isinstance(ctl, Controller)
    assert tr.stop_reason == "converged" and 290 < tr.t[-1] < 320  # 1 mm, 0.1 deg
    # the distance: dead-reckoned from the true prior with the simulator's exact integration
    # (forward Euler on rho' = cos(alpha) v was 1.2e-3 off by mid-run)
    rho_true, rho_hat = tr.state[:, 0], tr.extra["rho_hat_m"]
    assert np.nanmax(np.abs(rho_hat - rho_true) / rho_true) < 1e-6


def test_with_noise_it_stops_where_the_baseline_is_lost():
    """At 0.5 px E_ct's translation drowns as the views meet: the step stops the robot and
    says why, millimetres from the goal, where the virtual target keeps the bearing."""
    _, tr = run(0.5)
    assert tr.stop_reason.startswith("estimate failed"), tr.stop_reason
    assert "cheirality" in tr.stop_reason or "baseline" in tr.stop_reason
    assert math.hypot(*tr.pose[-1, :2]) < 0.01 and tr.t[-1] < 400


def test_it_says_what_is_wrong_and_never_raises():
    ctl = EctServoController()
    assert ctl.step((np.zeros((5, 2)), np.arange(5)), 0.0).status == "not initialized"
    with pytest.raises(InvalidParameterError, match="rho0_m"):
        EctServoController(rho0_m=-1.0)
    ctl, _ = run(0.0, horizon_s=1.0)
    bad = ctl.step((np.full((10, 2), np.nan), np.arange(10)), 2.0)
    assert bad.v == 0.0 and bad.omega == 0.0 and bad.status != "ok"
    ctl.close()
    assert ctl.closed and ctl.step((np.zeros((5, 2)), np.arange(5)), 3.0).status == "closed"


def test_points_are_paired_with_the_target_by_id_in_any_order():
    ctl = EctServoController()
    ctl._ids, ctl._x_t = np.array([2, 5, 9]), np.array([[2.0, 0, 1], [5.0, 0, 1], [9.0, 0, 1]])
    x_c = np.array([[9.0, 1, 1], [7.0, 1, 1], [2.0, 1, 1], [11.0, 1, 1]])
    xc, xt = ctl._pairs((x_c, np.array([9, 7, 2, 11])))
    assert xc[:, 0].tolist() == [9.0, 2.0] and xt[:, 0].tolist() == [9.0, 2.0]
