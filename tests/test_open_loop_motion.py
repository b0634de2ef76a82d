"""Open loop: the controller driven by the robot's measured motion, and an offset camera."""

from __future__ import annotations

import math

import numpy as np
import pytest

from epihome.perception.camera import PinholeCamera
from epihome.perception.scene import reference_scene
from epihome.pipeline.homing import BAD_INPUT, HomingConfig, VisualHomingController
from epihome.robot.kinematics import integrate_exact
from epihome.state.filter import StateFilter

SCENE = reference_scene(0)
CAM = PinholeCamera.reference()
IDS = np.arange(len(SCENE.points))


def _points(pose: np.ndarray) -> np.ndarray:
    uv, _ = CAM.project_pose(SCENE.points, pose)
    return CAM.normalize(uv)


def _run(motion_of, steps: int = 80, rng_px: float = 0.3) -> list:
    """Closed loop from start 0 with pixel noise; ``motion_of(cmd_prev)`` gives the motion
    passed to step (None: closed loop)."""
    rng = np.random.default_rng(3)
    pose = np.array(SCENE.starts[0], dtype=float)
    ctl = VisualHomingController(HomingConfig())
    uv_t, _ = CAM.project(SCENE.points, np.zeros(3), 0.0)
    ctl.initialize(_points(pose), CAM.normalize(uv_t), IDS)
    cmds, prev = [], (0.0, 0.0)
    for k in range(1, steps):
        uv, _ = CAM.project_pose(SCENE.points, pose)
        x = CAM.normalize(uv + rng.normal(scale=rng_px, size=uv.shape))
        cmd = ctl.step((x, IDS), k / 12, motion=motion_of(prev))
        pose = integrate_exact(pose, cmd.v, cmd.omega, 1 / 12)
        prev = (cmd.v, cmd.omega)
        cmds.append(cmd)
    return cmds


def test_motion_equal_to_the_executed_command_is_the_closed_loop():
    closed = _run(lambda prev: None)
    told = _run(lambda prev: prev)
    assert all(c.ok for c in closed)
    for a, b in zip(closed, told, strict=True):
        assert (a.v, a.omega, a.rho_hat, a.phi) == (b.v, b.omega, b.rho_hat, b.phi)


def test_the_motion_reaches_the_filter_and_the_observer():
    # told the robot stood still while it drove: the estimates differ from the closed loop
    closed = _run(lambda prev: None)
    still = _run(lambda prev: (0.0, 0.0), steps=20)
    diffs = [abs(a.rho_hat - b.rho_hat) for a, b in zip(closed, still, strict=False)]
    assert max(diffs) > 1e-4


@pytest.mark.parametrize("bad", [(math.nan, 0.0), (0.1, math.inf), ("fast", 0.0), (1.0,)])
def test_bad_motion_stops_and_names_it(bad):
    pose = np.array(SCENE.starts[0], dtype=float)
    ctl = VisualHomingController(HomingConfig())
    uv_t, _ = CAM.project(SCENE.points, np.zeros(3), 0.0)
    ctl.initialize(_points(pose), CAM.normalize(uv_t), IDS)
    cmd = ctl.step((_points(pose), IDS), 1 / 12, motion=bad)
    assert cmd.status == BAD_INPUT and (cmd.v, cmd.omega) == (0.0, 0.0)
    assert "motion" in cmd.message


@pytest.mark.parametrize("offset", [0.0, 0.3, -0.2])
def test_offset_camera_prediction_is_exact(offset):
    # a platform turning on an arc (exact unicycle at the axle); the camera rides offset m
    # ahead along the forward axis (-sin phi, cos phi): the filter, given the platform's
    # (v, omega), predicts the camera's pose exactly (w = 1: metres)
    axle = np.array([0.4, -2.0, 0.3])
    f = StateFilter(camera_offset_m=offset)

    def camera(p: np.ndarray) -> np.ndarray:
        return np.array([p[0] - offset * math.sin(p[2]), p[1] + offset * math.cos(p[2]), p[2]])

    c0 = camera(axle)
    rho, psi = math.hypot(c0[0], c0[1]), math.atan2(-c0[0], c0[1])
    f.reset(rho, c0[2], psi)
    for v, omega in ((0.3, 0.8), (-0.2, -1.1), (0.5, 0.0)):
        axle = integrate_exact(axle, v, omega, 0.25)
        f.predict(v, omega, 0.25, 1.0)
        np.testing.assert_allclose(f.s, camera(axle), atol=1e-12)
    # the filter on the axle model drifts sideways with a real offset
    if offset:
        g = StateFilter()
        g.reset(rho, c0[2], psi)
        g.predict(0.3, 0.8, 0.25, 1.0)
        a1 = integrate_exact(np.array([0.4, -2.0, 0.3]), 0.3, 0.8, 0.25)
        assert np.abs(g.s[:2] - camera(a1)[:2]).max() > 0.01 * abs(offset)


def test_camera_offset_is_validated():
    from epihome.errors import InvalidParameterError

    with pytest.raises(InvalidParameterError, match="camera_offset_m"):
        HomingConfig(camera_offset_m=math.nan)
    with pytest.raises(InvalidParameterError, match="camera_offset_m"):
        StateFilter(camera_offset_m=math.inf)
    ctl = VisualHomingController(HomingConfig(camera_offset_m=0.25))
    assert ctl.filter is not None and ctl.filter.camera_offset_m == 0.25
