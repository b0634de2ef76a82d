"""The plug-in examples of docs/architecture.md run as written, and do what they say."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from epihome.errors import InvalidParameterError
from epihome.perception.camera import PinholeCamera
from epihome.perception.scene import reference_scene

DOC = Path(__file__).resolve().parents[1] / "docs" / "architecture.md"
BLOCKS = re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.S)


def _run(k: int) -> dict:
    scope: dict = {}
    exec(compile(BLOCKS[k], f"{DOC.name} example {k + 1}", "exec"), scope)  # noqa: S102
    return scope


def test_the_document_has_the_five_examples():
    assert len(BLOCKS) == 5


def test_a_new_controller_is_a_controller():
    s = _run(0)
    ctl = s["TurnInPlace"]()
    ctl.close()
    assert ctl.step(None, 1.0).status == "closed" and len(ctl.history) == 1


def test_a_new_solver_is_the_one_the_controller_calls():
    s = _run(1)
    ctl = s["ctl"]
    scene, cam = reference_scene(0), PinholeCamera.reference()
    ids = np.arange(len(scene.points))

    def view(pose: np.ndarray) -> np.ndarray:
        return cam.normalize(cam.project_pose(scene.points, pose)[0])

    start = np.array([-2.0, -10.0, 0.0])
    ctl.initialize(view(start), view(np.zeros(3)), ids)
    assert ctl.step((view(start), ids), 1 / 12).ok
    assert ctl.estimator.calls == 1


def test_a_new_observer_gives_the_scale():
    from epihome.pipeline.homing import VisualHomingController

    ctl = VisualHomingController(_run(2)["config"])
    assert ctl.observer.reset(type("S", (), {"rho_bar": 1.5})()) == pytest.approx(3.0)


def test_a_new_camera_model_is_the_controllers():
    s = _run(3)
    assert s["controller"].camera.distortion is not None
    small = np.zeros((10, 10), np.uint8)
    with pytest.raises(InvalidParameterError, match="the camera model is 640x480 px"):
        s["controller"].initialize(small, small)


def test_a_new_law_is_the_one_the_controller_runs():
    s = _run(4)
    v, omega = s["controller"].modes.law(10.0, np.pi, 0.0, np.pi)  # behind the goal, facing it
    assert v > 0 and omega == pytest.approx(0.0)
    assert s["truth"].converge_step[0] > 0  # arrived (1 mm, 0.1 deg) within 600 s
