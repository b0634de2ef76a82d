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


def _twin_run(**config):
    """Eight frames in a row (20-27) of a wrong sampled E; returns the commands, the heading
    errors (deg), the filter's re-initializations, the controller and its first command
    after a new initialize()."""
    cam = PinholeCamera.reference()
    uv_t, _ = cam.project(SCENE.points, np.zeros(3), 0.0)
    ids = np.arange(len(SCENE.points))
    pose = np.array(SCENE.starts[0], dtype=float)

    def frame(p: np.ndarray) -> np.ndarray:
        uv, _ = cam.project_pose(SCENE.points, p)
        return cam.normalize(uv)

    ctl = VisualHomingController(HomingConfig(**config))
    ctl.initialize(frame(pose), cam.normalize(uv_t), ids)
    ctl.estimator = _TwinOnFrames(ctl.estimator, set(range(20, 28)))
    cmds, phi_err = [], []
    for k in range(1, 40):
        cmd = ctl.step((frame(pose), ids), k / 12)
        cmds.append(cmd)
        phi_err.append(abs(math.degrees(cmd.phi - pose[2])))
        pose = integrate_exact(pose, cmd.v, cmd.omega, 1 / 12)
    n_reinit = ctl.filter.n_reinitialized
    ctl.initialize(frame(pose), cam.normalize(uv_t), ids)  # a new run clears any latch
    ctl.estimator = ctl.estimator.real
    after = ctl.step((frame(pose), ids), 40 / 12)
    return cmds, phi_err, n_reinit, ctl, after


def test_a_contradicting_sample_is_replaced_by_the_predicted_model():
    """With the prior hypothesis the controller keeps the true state: the prediction's model,
    refined, explains the points."""
    cmds, phi_err, _, ctl, _ = _twin_run(prior_hypothesis=True)
    assert all(c.ok for c in cmds), [c.message for c in cmds if not c.ok]
    assert ctl.estimate.n_prior_chosen == 8
    assert max(phi_err) < 0.01  # noise-free: the refined model is the true one


def test_without_the_prior_a_jump_to_the_twin_stops_the_robot_until_initialize():
    """Without the prior the filter gates the wrong frames, then after ``max_rejects``
    re-initializes on the wrong state; that jump (metres, with the robot moving centimetres)
    is refused: "estimate jumped", latched while good frames come back, cleared by
    initialize(). With the check off, the controller drives on the wrong state."""
    cmds, _, n_reinit, ctl, after = _twin_run(prior_hypothesis=False)
    first = 19 + ctl.filter.max_rejects  # the sixth wrong frame (call 25 is frame 25)
    assert all(c.ok for c in cmds[: first - 1])
    jumped = [c for c in cmds[first - 1 :]]
    assert all(c.status == "estimate jumped" and c.v == c.omega == 0.0 for c in jumped)
    assert "jumped" in jumped[0].message and "initialize()" in jumped[0].message
    assert n_reinit == 1
    assert after.ok, after.message

    cmds, phi_err, _, ctl, _ = _twin_run(prior_hypothesis=False, max_state_jump=None)
    assert all(c.ok for c in cmds)
    assert ctl.estimate.n_prior_chosen == 0
    assert max(phi_err[25:28]) > 5.0  # re-initialized on the wrong state


def test_the_filter_reports_how_far_a_reinitialization_moved_it():
    f = StateFilter(max_rejects=3)
    f.reset(2.0, 0.1, 0.0)  # q = (0, 2) in units of Y
    w = 0.5  # Y = 2 m
    for k in range(3):
        out = f.update(2.0, 0.1, 0.6, w)  # the bearing 0.6 rad off: rejected
        assert not out.accepted
        assert out.reinitialized == (k == 2)
    z = StateFilter.measurement(2.0, 0.1, 0.6)
    # the move, and the distance the filter had, both in metres (Y = 1 / w)
    assert out.jump_m == pytest.approx(math.hypot(z[0] - 0.0, z[1] - 2.0) / w, rel=1e-9)
    assert out.jump_from_m == pytest.approx(2.0 / w, rel=1e-9)
    assert f.n_reinitialized == 1
    assert f.update(2.0, 0.1, 0.6, w).jump_m == 0.0  # now on it: accepted, no jump


def test_a_jump_within_the_scales_own_uncertainty_is_not_a_camera_fault():
    """From the near start (-0.2, 0.3, 45 deg) at 0.5 px the scale starts 14 x off and the
    filter, predicting with it, falls behind: its re-initializations moved 12.8 % (before the
    first scale fit) and 12.9 % (the fit's sigma 81 %) of the distance. Those are the scale
    catching up, not a wrong camera: the run goes on (it stopped "estimate jumped" with a plain
    10 % bound)."""
    from epihome.sim.truth import SimConfig
    from epihome.sim.vision import VisionConfig, simulate_vision

    cfg = HomingConfig.ours(threshold_px=1.5, seed=1)
    vis = VisionConfig(camera=PinholeCamera.reference(), noise_px=0.5, outliers=0.1, seed=1)
    start = np.array([-0.2, 0.3, math.radians(45.0)])
    run = simulate_vision(start, SCENE.points, cfg, vis,
                          SimConfig(duration=30.0, stop_at_tolerance=False))  # fmt: skip
    assert run.trajectory.stop_reason == "horizon", run.trajectory.stop_reason
