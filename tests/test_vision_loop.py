"""Perception in the loop (issue: the full scheme as published)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from epihome.errors import InvalidParameterError
from epihome.observer import NoObserver
from epihome.perception.camera import PinholeCamera
from epihome.perception.scene import reference_scene
from epihome.pipeline.homing import (
    BAD_INPUT,
    NOT_INITIALIZED,
    TOO_FEW,
    HomingConfig,
    VisualHomingController,
)
from epihome.robot.kinematics import integrate_exact
from epihome.sim.metrics import cv_entry_deviation, essential_direction_error_deg
from epihome.sim.truth import SimConfig, simulate_truth
from epihome.sim.vision import VisionConfig, simulate_vision

SCENE = reference_scene(0)
STARTS = [tuple(s) for s in SCENE.starts]
IDS = ["(-4,-6,-50)", "(-2,-10,0)", "(3,-8,40)"]


def _true_scale(start) -> NoObserver:
    return NoObserver(y_prior=math.hypot(start[0], start[1]))


def test_noise_free_vision_equals_ground_truth_with_true_scale():
    start = np.array(STARTS[0])
    run = simulate_vision(start, SCENE.points, HomingConfig.published(observer=_true_scale(start)))
    gt = simulate_truth(start, config=SimConfig())
    tr = run.trajectory
    assert tr.converged and gt.converged
    assert len(tr.t) == len(gt.t)
    assert np.max(np.abs(tr.pose - gt.pose)) < 1e-6
    assert np.max(np.abs(tr.v - gt.v)) < 1e-8


@pytest.mark.parametrize("start", STARTS, ids=IDS)
def test_published_start_noise_free_converges(start):
    run = simulate_vision(np.array(start), SCENE.points, HomingConfig.published())
    tr = run.trajectory
    m = tr.metrics()
    assert tr.converged, tr.stop_reason
    assert m["final_position_error_m"] < 1e-3
    assert m["final_heading_error_deg"] < 0.1
    assert run.n_virtual > 100  # the conditioning filter keeps most points


@pytest.mark.parametrize("start", STARTS, ids=IDS)
def test_published_start_with_noise_ends_near_target(start):
    # The published scheme does not settle under noise: it runs to its horizon. At 300 s the
    # three starts are 2.6, 6.2 and 3.6 mm away (the same under a 1e-12 perturbation of the
    # inputs) and stay there to 600 s, except that (-2,-10,0) runs out of correspondences at
    # 378 s; 300 s keep the bound's margin and leave that tail out.
    vis = VisionConfig(noise_px=0.5, outliers=0.1, seed=3)
    run = simulate_vision(
        np.array(start), SCENE.points, HomingConfig.published(observer="lsq"), vis,
        SimConfig(duration=300.0),
    )  # fmt: skip
    tr = run.trajectory
    err = tr.metrics()["final_position_error_m"]
    assert err < 0.10, f"ended {err:.3f} m from the target ({tr.stop_reason})"
    # the summary says how far, in metres
    assert run.trajectory.metrics()["final_position_error_m"] == pytest.approx(
        math.hypot(*tr.pose[-1, :2])
    )


def test_losing_all_points_stops_the_robot_and_says_why():
    start = np.array(STARTS[0])
    run = simulate_vision(start, SCENE.points, drop_points_at_s=5.0)
    tr = run.trajectory
    assert not tr.converged
    assert tr.stop_reason.startswith(TOO_FEW)
    assert tr.t[-1] == pytest.approx(5.0)
    assert tr.v[-1] == 0.0 and tr.omega[-1] == 0.0
    # it was moving before (the first command is zero: the slew limit ramps from rest)
    assert tr.v[0] == 0.0 and np.all(tr.v[1:-1] != 0.0)


def test_controller_never_raises_and_stops():
    ctl = VisualHomingController()
    cmd = ctl.step((np.zeros((10, 3)), np.arange(10)), 0.0)
    assert cmd.status == NOT_INITIALIZED and (cmd.v, cmd.omega) == (0.0, 0.0)
    cam = PinholeCamera.reference()
    uv_t, d_t = cam.project(SCENE.points, np.zeros(3), 0.0)
    pose = SCENE.starts[0]
    uv_c, d_c = cam.project_pose(SCENE.points, pose)
    ids = np.arange(len(SCENE.points))
    ctl.initialize(cam.normalize(uv_c), cam.normalize(uv_t), ids)
    bad = cam.normalize(uv_c)
    bad[3, 0] = np.nan
    cmd = ctl.step((bad, ids), 1 / 12)
    assert cmd.status == BAD_INPUT and cmd.v == 0.0
    cmd = ctl.step((cam.normalize(uv_c)[:2], ids[:2]), 2 / 12)
    assert cmd.status == TOO_FEW and cmd.omega == 0.0
    # random garbage: no consensus -> stop with a reason, no exception (no coasting here)
    rng = np.random.default_rng(0)
    published = VisualHomingController(HomingConfig.published())
    published.initialize(cam.normalize(uv_c), cam.normalize(uv_t), ids)
    for c in (ctl, published):
        cmd = c.step((rng.normal(size=(100, 3)), ids[:100]), 3 / 12 if c is ctl else 1 / 12)
        if c is ctl:  # ours bridges a failed frame on the filter's prediction
            assert cmd.ok and cmd.message.startswith("coasting") and cmd.E_cv is None
        else:
            assert not cmd.ok and cmd.v == 0.0 and "NoConsensusError" in cmd.message
        cmd = c.step((cam.normalize(uv_c), ids), 4 / 12)
        assert cmd.ok and cmd.v != 0.0 and cmd.message in ("", "limited (acceleration)")


def _frames(pose: np.ndarray, cam: PinholeCamera) -> np.ndarray:
    uv, _ = cam.project_pose(SCENE.points, pose)
    return cam.normalize(uv)


def test_failed_estimates_are_bridged_for_coast_s_then_stop():
    """A frame of garbage mid-run is bridged on the filter's prediction with nearly the
    command a good frame gives, and the run goes on as without it; garbage for longer than
    coast_s stops the robot."""
    cam = PinholeCamera.reference()
    uv_t, _ = cam.project(SCENE.points, np.zeros(3), 0.0)
    ids = np.arange(len(SCENE.points))
    garbage = np.random.default_rng(1).normal(size=(len(ids), 3))
    runs = {}
    for name, bad_frames in (("clean", ()), ("one bad", (30,)), ("long bad", range(30, 60))):
        pose = np.array(SCENE.starts[0], dtype=float)
        ctl = VisualHomingController(HomingConfig(coast_s=0.5))
        ctl.initialize(_frames(pose, cam), cam.normalize(uv_t), ids)
        cmds, poses = [], []
        for k in range(1, 60):
            x = garbage if k in bad_frames else _frames(pose, cam)
            cmd = ctl.step((x, ids), k / 12)
            pose = integrate_exact(pose, cmd.v, cmd.omega, 1 / 12)
            cmds.append(cmd)
            poses.append(pose)
        runs[name] = cmds, np.array(poses)
    (clean, p_clean), (one, p_one), (long, _) = runs["clean"], runs["one bad"], runs["long bad"]
    bridged = one[29]
    assert bridged.ok and bridged.coasting and bridged.message.startswith("coasting")
    assert bridged.inlier_ids is None and not clean[29].coasting
    assert bridged.v == pytest.approx(clean[29].v, rel=1e-4)
    assert bridged.omega == pytest.approx(clean[29].omega, rel=1e-4)
    assert one[30].ok and one[30].message == "" and one[30].inlier_ids is not None
    # noise-free: the prediction is exact, so the glitch leaves no mark (measured 8e-10)
    assert np.abs(p_one[-1] - p_clean[-1]).max() < 1e-6
    # 0.5 s at 12 Hz: frames 30..35 coast (t - t_last <= 0.5 s), frame 36 stops
    assert all(c.ok and c.message.startswith("coasting") for c in long[29:35])
    assert not long[35].ok and long[35].status == "estimate failed" and long[35].v == 0.0
    assert all(not c.ok for c in long[35:])


def test_initial_state_and_scale_match_the_true_pose():
    cam = PinholeCamera.reference()
    pose = SCENE.starts[2]
    uv_t, _ = cam.project(SCENE.points, np.zeros(3), 0.0)
    uv_c, _ = cam.project_pose(SCENE.points, pose)
    ctl = VisualHomingController(HomingConfig.published())
    init = ctl.initialize(cam.normalize(uv_c), cam.normalize(uv_t), np.arange(len(uv_c)))
    psi = math.atan2(-pose[0], pose[1])
    assert init.virtual.initial.phi0 == pytest.approx(pose[2], abs=1e-9)
    assert math.cos(init.virtual.initial.psi0 - psi) == pytest.approx(1.0, abs=1e-12)
    assert init.alpha_star == pytest.approx(math.pi)  # behind the target: the rule picks pi
    cmd = ctl.step((cam.normalize(uv_c), np.arange(len(uv_c))), 1 / 12)
    assert cmd.rho_bar == pytest.approx(1.0, abs=1e-9)
    assert cmd.phi == pytest.approx(pose[2], abs=1e-9)


def test_e_ct_collapses_while_e_cv_stays_well_defined():
    """Fig. 6: the published scheme noise-free (as the paper's simulations), its diagnostic
    estimates from the same points with 0.5 px noise."""
    start = np.array(STARTS[0])
    vis = VisionConfig(diagnostics=True, diagnostic_noise_px=0.5, seed=2)
    run = simulate_vision(start, SCENE.points, HomingConfig.published(), vis)
    assert run.trajectory.converged
    n0 = np.linalg.norm(run.E_ct_true[0])
    n_end = np.linalg.norm(run.E_ct_true[-1])
    assert n_end / n0 < 0.02
    ok = np.all(np.isfinite(run.E_cv_hat), axis=(1, 2))
    assert ok.all()
    assert run.trajectory.state[ok, 0].min() < 0.01  # estimates all the way to rho < 1 cm
    s = np.hypot(run.E_cv_hat[ok, 0, 0], run.E_cv_hat[ok, 0, 2])
    assert np.allclose(s, 1.0)
    # the noisy E_cv stays near the truth; the noisy E_ct's direction becomes noise
    assert np.nanmax(cv_entry_deviation(run.E_cv_hat, run.E_cv_true)) < 0.02
    ct = essential_direction_error_deg(run.E_ct_hat, run.E_ct_true)
    assert np.nanmedian(ct[:12]) < 1.0 and np.nanmedian(ct[-12:]) > 10.0
    # the metric E_cv keeps its vertical-baseline entries (|Y| = rho0) to the end
    assert np.hypot(run.E_cv_true[-1, 0, 0], run.E_cv_true[-1, 0, 2]) == pytest.approx(run.Y)


def test_calibration_error_runs_end_near_the_target():
    """Principal-point errors (the published scheme, noise-free): measured final errors are
    0.1 mm (y0 = -10 px) and 6 mm (x0 = +10 px); focal-length errors are reported in the
    reproduce report (they do not settle: see the issue notes)."""
    cam = PinholeCamera.reference()
    start = np.array(STARTS[2])
    for ctrl, tol in ((cam.with_errors(y0=-10.0), 0.01), (cam.with_errors(x0=10.0), 0.05)):
        vis = VisionConfig(camera=cam, ctrl_camera=ctrl)
        run = simulate_vision(start, SCENE.points, HomingConfig.published(), vis)
        m = run.trajectory.metrics()
        assert m["final_position_error_m"] < tol, (ctrl, run.trajectory.stop_reason)


def test_diagnostic_noise_leaves_the_run_unchanged():
    start = np.array(STARTS[2])
    sim = SimConfig(duration=20.0)
    runs = [
        simulate_vision(start, SCENE.points, HomingConfig.published(),
                        VisionConfig(diagnostics=True, diagnostic_noise_px=n), sim)
        for n in (0.0, 0.5)
    ]  # fmt: skip
    assert np.array_equal(runs[0].trajectory.state, runs[1].trajectory.state)
    clean, noisy = (essential_direction_error_deg(r.E_ct_hat, r.E_ct_true) for r in runs)
    assert np.nanmax(clean) < 1e-3 < np.nanmedian(noisy)
    dev_clean, dev_noisy = (cv_entry_deviation(r.E_cv_hat, r.E_cv_true) for r in runs)
    assert np.nanmax(dev_clean) < 1e-6 < np.nanmedian(dev_noisy) < 0.02


def test_diagnostic_noise_must_be_non_negative():
    with pytest.raises(InvalidParameterError, match="diagnostic_noise_px"):
        VisionConfig(diagnostic_noise_px=-1.0)


def test_a_run_that_starts_at_the_goal_arrives_without_moving():
    sim = SimConfig(duration=5.0, stop_at_tolerance=False)
    run = simulate_vision(np.zeros(3), SCENE.points, HomingConfig.ours(), VisionConfig(), sim)
    assert run.n_virtual == 0 and run.trajectory.converged
    assert run.trajectory.converge_time_s == 0.0 and len(run.trajectory.t) > 1
    assert np.allclose(run.trajectory.v, 0.0) and np.allclose(run.trajectory.omega, 0.0)
