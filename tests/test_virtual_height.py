"""The height of the virtual view, ``Y / rho0`` (published: 1; ours: from the scene depth)."""

from __future__ import annotations

import numpy as np
import pytest

from epihome.errors import InvalidParameterError
from epihome.perception.camera import PinholeCamera
from epihome.perception.scene import reference_scene
from epihome.pipeline.homing import (
    AUTO_Y_FACTOR,
    AUTO_Y_RANGE,
    HomingConfig,
    VisualHomingController,
    scene_height_ratio,
)
from epihome.robot.kinematics import cartesian_to_polar
from epihome.state.essential import essential_ct
from epihome.state.virtual_target import build_virtual_target, project_virtual_view

CAM = PinholeCamera.reference()
SCENE = reference_scene(0)


def _views(pose):
    uv_c, _ = CAM.project_pose(SCENE.points, pose)
    uv_t, _ = CAM.project(SCENE.points, np.zeros(3), 0.0)
    return CAM.normalize(uv_c), CAM.normalize(uv_t)


@pytest.mark.parametrize("y_ratio", [0.1, 0.25, 2.0])
def test_transfer_with_any_height_equals_projection_into_that_camera(y_ratio):
    pose = SCENE.starts[1]
    rho0, alpha0, phi0 = cartesian_to_polar(pose)
    x_c, x_t = _views(pose)
    vt = build_virtual_target(-3.0 * essential_ct(rho0, alpha0, phi0), x_c, x_t, y_ratio=y_ratio)
    expected, _ = project_virtual_view(SCENE.points[vt.indices], y_ratio * rho0)
    np.testing.assert_allclose(vt.points, expected, rtol=0, atol=1e-9)


@pytest.mark.parametrize("k", [0, 1, 2])
def test_scene_height_ratio_is_the_scaled_median_depth(k):
    pose = SCENE.starts[k]
    rho0, alpha0, phi0 = cartesian_to_polar(pose)
    x_c, x_t = _views(pose)
    ratio = scene_height_ratio(essential_ct(rho0, alpha0, phi0), x_c, x_t)
    # the target camera is the world frame: depths are the z coordinates, rho0 the baseline
    unclipped = AUTO_Y_FACTOR * np.median(SCENE.points[:, 2]) / rho0
    assert ratio == pytest.approx(np.clip(unclipped, *AUTO_Y_RANGE), rel=1e-9)
    if k == 0:  # rho0 = 7.2 m: the depth rule asks for 0.28, above the measured optimum
        assert unclipped > AUTO_Y_RANGE[1] and ratio == AUTO_Y_RANGE[1]


def test_controller_uses_the_height_and_reads_rho_bar_in_units_of_Y():
    pose = SCENE.starts[2]
    x_c, x_t = _views(pose)
    ids = np.arange(len(x_c))
    for cfg, expected in ((HomingConfig.published(), 1.0), (HomingConfig(y_ratio=0.4), 0.4)):
        ctl = VisualHomingController(cfg)
        init = ctl.initialize(x_c, x_t, ids)
        assert init.y_ratio == pytest.approx(expected)
        cmd = ctl.step((x_c, ids), 1 / 12)
        assert cmd.rho_bar == pytest.approx(1.0 / expected, rel=1e-6)  # rho / Y at t = 0
    ctl = VisualHomingController(HomingConfig())  # ours: "auto"
    assert AUTO_Y_RANGE[0] <= ctl.initialize(x_c, x_t, ids).y_ratio <= AUTO_Y_RANGE[1]
    with pytest.raises(InvalidParameterError, match="y_ratio"):
        HomingConfig(y_ratio=-1.0)
