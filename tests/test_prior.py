"""The filter's prediction as a hypothesis: refinement from a given E, the filter's
side-effect-free prediction, and the controller choosing the predicted model over a sampled
one that contradicts it (the two-fold ambiguity of near-planar point sets)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from epihome.estimation import make_estimator
from epihome.estimation.base import EssentialEstimate
from epihome.perception.camera import PinholeCamera
from epihome.perception.scene import reference_scene
from epihome.pipeline.homing import HomingConfig, VisualHomingController
from epihome.robot.kinematics import integrate_exact
from epihome.state.essential import essential_cv
from epihome.state.filter import StateFilter

SCENE = reference_scene(0)


def _normalize(E: np.ndarray) -> np.ndarray:
    E = E / np.linalg.norm(E)
    return E * np.sign(E.flat[np.argmax(np.abs(E))])


def test_refine_recovers_the_model_from_a_nearby_one():
    rho_bar, alpha, phi = 1.7, 0.4, -0.3
    E_true = essential_cv(rho_bar, alpha, phi, 1.0)
    rng = np.random.default_rng(0)
    x_c = np.column_stack([rng.uniform(-0.5, 0.5, (80, 2)), np.ones(80)])
    # points consistent with E_true: x_v on the epipolar line E x_c, at a random position
    lines = x_c @ E_true.T
    u = rng.uniform(-0.5, 0.5, 80)
    x_v = np.column_stack([u, -(lines[:, 0] * u + lines[:, 2]) / lines[:, 1], np.ones(80)])
    est = make_estimator("upright", threshold_px=1.0, focal_px=320.0, seed=0)
    E0 = essential_cv(rho_bar * 1.05, alpha + 0.05, phi - 0.03, 1.0)
    out = est.refine(x_c, x_v, E0)
    assert out.n_inliers == 80 and out.n_iterations == 0
    assert np.allclose(_normalize(out.E), _normalize(E_true), atol=1e-6)
    with pytest.raises(ValueError, match="E0"):
        est.refine(x_c, x_v, np.full((3, 3), np.nan))


def test_filter_prediction_leaves_the_filter_unchanged():
    f = StateFilter()
    f.reset(1.5, 0.2, -0.4)
    s, P = f.s.copy(), f.P.copy()
    p = f.predicted(0.3, 0.1, 1 / 12, 0.5)
    assert f.would_accept(p.rho_bar, p.phi, p.psi, 0.3, 0.1, 1 / 12, 0.5)
    assert not f.would_accept(p.rho_bar, p.phi + 0.5, p.psi, 0.3, 0.1, 1 / 12, 0.5)
    np.testing.assert_array_equal(f.s, s)
    np.testing.assert_array_equal(f.P, P)
    f.predict(0.3, 0.1, 1 / 12, 0.5)
    q = f.output(0.5)
    assert (p.rho_bar, p.alpha, p.phi) == pytest.approx((q.rho_bar, q.alpha, q.phi), abs=1e-15)


class _TwinOnFrames:
    """An estimator that, on the given calls, returns a wrong model that claims every point,
    as RANSAC may on a near-planar point set (whose two E's both fit); else the real one."""

    def __init__(self, real, bad_calls: set[int]) -> None:
        self.real, self.bad, self.calls = real, bad_calls, 0
        self.min_points = real.min_points

    def __call__(self, x1, x2):  # noqa: ANN001
        self.calls += 1
        est = self.real(x1, x2)
        if self.calls not in self.bad:
            return est
        wrong = essential_cv(1.0, 0.5, 0.6, 0.4)  # a state far from the robot's
        return EssentialEstimate(wrong / np.linalg.norm(wrong), est.inliers, 1, "twin")

    def __getattr__(self, name: str):  # refine, needed_inliers, ...
        return getattr(self.real, name)


@pytest.mark.parametrize("prior", [True, False])
def test_a_contradicting_sample_is_replaced_by_the_predicted_model(prior):
    """Eight frames in a row of a wrong sampled E: with the prior hypothesis the controller
    keeps the true state (the prediction's model, refined, explains the points); without it
    the filter gates the frames, then after ``max_rejects`` re-initializes on the wrong
    state."""
    cam = PinholeCamera.reference()
    uv_t, _ = cam.project(SCENE.points, np.zeros(3), 0.0)
    ids = np.arange(len(SCENE.points))
    pose = np.array(SCENE.starts[0], dtype=float)

    def frame(p: np.ndarray) -> np.ndarray:
        uv, _ = cam.project_pose(SCENE.points, p)
        return cam.normalize(uv)

    ctl = VisualHomingController(HomingConfig(prior_hypothesis=prior))
    ctl.initialize(frame(pose), cam.normalize(uv_t), ids)
    ctl.estimator = _TwinOnFrames(ctl.estimator, set(range(20, 28)))
    phi_err = []
    for k in range(1, 40):
        cmd = ctl.step(frame(pose), ids, k / 12)
        assert cmd.ok, cmd.message
        phi_err.append(abs(math.degrees(cmd.phi - pose[2])))
        pose = integrate_exact(pose, cmd.v, cmd.omega, 1 / 12)
    if prior:
        assert ctl.n_prior_chosen == 8
        assert max(phi_err) < 0.01  # noise-free: the refined model is the true one
    else:
        assert ctl.n_prior_chosen == 0
        assert max(phi_err[25:28]) > 5.0  # re-initialized on the wrong state
