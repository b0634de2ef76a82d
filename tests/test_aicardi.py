"""The Astolfi / Aicardi baseline law (epihome.control.aicardi) on epihome's state."""

from __future__ import annotations

import math

import numpy as np
import pytest

from epihome.control.aicardi import AicardiGains, AicardiLaw
from epihome.control.law import Gains
from epihome.errors import InvalidParameterError
from epihome.perception.camera import PinholeCamera
from epihome.perception.scene import reference_scene
from epihome.pipeline.config import HomingConfig
from epihome.pipeline.homing import VisualHomingController
from epihome.robot.kinematics import cartesian_to_polar
from epihome.sim.truth import SimConfig, simulate_batch
from epihome.sim.vision import VisionConfig, simulate_vision

PUBLISHED = np.array([[-4.0, -6.0, -50.0], [-2.0, -10.0, 0.0], [3.0, -8.0, 40.0]])


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def pythonrobotics(x, z, phi, g: AicardiGains):
    """PythonRobotics' move_to_pose, written in its own frame: X = z, Y = -x, theta = phi,
    the goal at the origin with heading 0."""
    X, Y, theta = z, -x, phi
    x_diff, y_diff = -X, -Y
    rho = np.hypot(x_diff, y_diff)
    alpha = _wrap(np.arctan2(y_diff, x_diff) - theta)
    beta = _wrap(0.0 - theta - alpha)
    v = g.k_rho * rho
    w = g.k_alpha * alpha + g.k_beta * beta
    v = np.where((alpha > np.pi / 2) | (alpha < -np.pi / 2), -v, v)
    return v, w, alpha, beta


def test_the_law_is_pythonroboticss_on_known_poses():
    rng = np.random.default_rng(5)
    n = 2000
    x, z = rng.uniform(-8, 8, n), rng.uniform(-12, 4, n)
    phi = rng.uniform(-np.pi, np.pi, n)
    g = AicardiGains(0.05, 0.4, -0.1)
    v_ref, w_ref, a, b = pythonrobotics(x, z, phi, g)
    # away from the wrap of a or b at +-pi, and from the reversal at |a| = pi/2
    clear = (np.abs(np.abs(a) - np.pi) > 1e-6) & (np.abs(np.abs(b) - np.pi) > 1e-6)
    clear &= np.abs(np.abs(a) - np.pi / 2) > 1e-6
    law = AicardiLaw(g)
    v, w = law.from_pose(x, z, phi)
    assert np.allclose(v[clear], v_ref[clear], atol=1e-12)
    assert np.allclose(w[clear], w_ref[clear], atol=1e-12)
    # from epihome's polar state, alpha wrapped either way (alpha* = 0 or pi)
    for astar in (0.0, np.pi):
        rho, alpha, phi_w = cartesian_to_polar(np.column_stack([x, z, phi]), astar).T
        v2, w2 = law(rho, alpha, phi_w, astar)
        assert np.allclose(v2[clear], v_ref[clear], atol=1e-12)
        assert np.allclose(w2[clear], w_ref[clear], atol=1e-12)


def test_signs_on_simple_poses():
    law = AicardiLaw()
    v, w = law.from_pose(np.array(0.0), np.array(-10.0), np.array(0.0))
    assert v == pytest.approx(0.3) and w == pytest.approx(0.0)  # facing the goal: straight on
    # right of the goal's axis (x > 0), facing +z: turn towards it (phi up moves x down)
    _, w = law.from_pose(np.array(1.0), np.array(-10.0), np.array(0.0))
    assert w > 0
    # the goal behind: PythonRobotics reverses
    v, _ = law.from_pose(np.array(0.0), np.array(10.0), np.array(0.0))
    assert v < 0


def test_gains_that_fail_astolfis_conditions_are_refused():
    with pytest.raises(InvalidParameterError, match="k_beta < 0"):
        AicardiGains(0.03, 0.2, 0.1)
    with pytest.raises(InvalidParameterError, match="Astolfi's condition"):
        AicardiGains(0.03, 0.1, -0.1)  # 0.1 - 0.167 - 0.019 < 0
    assert AicardiGains.from_gains(Gains()) == AicardiGains(0.03, 0.2, -0.1)
    assert AicardiGains().margin == pytest.approx(0.2 - 0.5 / 3 - 0.06 / math.pi)


def test_the_law_on_the_true_state_arrives_from_the_published_starts():
    starts = PUBLISHED.copy()
    starts[:, 2] = np.radians(starts[:, 2])
    res = simulate_batch(starts, AicardiLaw(), SimConfig(duration=600.0), record=False)
    assert np.all(res.converge_step >= 0)  # within 1 mm and 0.1 deg
    t = res.converge_step * res.dt
    assert np.all((t > 200) & (t < 450)), t
    assert np.all(res.cusps == 0)


def test_the_controller_runs_the_baseline_law_on_its_own_state():
    with pytest.raises(InvalidParameterError, match="terminal_phase=False"):
        HomingConfig(law="aicardi")
    with pytest.raises(InvalidParameterError, match="law"):
        HomingConfig(law="pid")
    with pytest.raises(InvalidParameterError, match="Astolfi"):
        HomingConfig.ours(law="aicardi", terminal_phase=False, gains=Gains(0.03, 0.2, 0.1))
    cfg = HomingConfig.ours(law="aicardi", terminal_phase=False)
    ctl = VisualHomingController(cfg)
    assert isinstance(ctl.modes.law, AicardiLaw)
    start = np.array([-2.0, -10.0, 0.0])
    run = simulate_vision(start, reference_scene(0).points, cfg,
                          VisionConfig(camera=PinholeCamera.reference(), noise_px=0.5, seed=1),
                          SimConfig(duration=450.0))  # fmt: skip
    tr = run.trajectory
    assert tr.stop_reason in ("converged", "arrived"), tr.stop_reason
    assert math.hypot(*tr.pose[-1, :2]) < 0.01
