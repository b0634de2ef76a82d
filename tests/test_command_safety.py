"""Commands safe to send to motors (issue #10): limits, a scale that cannot jump, checked time,
lifecycle and inputs, already at the goal. Each runs the real controllers."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from epihome.control.law import Gains
from epihome.control.limits import CommandLimiter, RobotLimits
from epihome.errors import InvalidParameterError
from epihome.observer import IntegralScaleEstimator, PaperObserver
from epihome.perception.camera import PinholeCamera
from epihome.perception.scene import reference_scene
from epihome.pipeline.homing import (
    ARRIVED,
    BAD_INPUT,
    CLOSED,
    INCONSISTENT,
    OK,
    HomingConfig,
    VisualHomingController,
)
from epihome.sim.faults import Faults
from epihome.sim.truth import SimConfig
from epihome.sim.vision import VisionConfig, simulate_vision

SCENE = reference_scene(0)
CAM = PinholeCamera.reference()
FAST = Gains(k_rho=0.12, k_phi=0.4, k_alpha=0.8)


def pose(x: float, z: float, phi_deg: float) -> np.ndarray:
    return np.array([x, z, math.radians(phi_deg)])


def logged(ctl: VisualHomingController) -> list:
    """Record every command ``ctl.step`` returns (the real controller, wrapped)."""
    log: list = []
    step = ctl.step

    def wrapped(*a, **k):  # noqa: ANN002, ANN003, ANN202
        cmd = step(*a, **k)
        log.append(cmd)
        return cmd

    ctl.step = wrapped  # type: ignore[method-assign]
    return log


def view(p: np.ndarray) -> np.ndarray:
    uv, _ = CAM.project_pose(SCENE.points, p)
    return CAM.normalize(uv)


# ---------------------------------------------------------------- limits
def test_robot_limits_validate_and_parse():
    lim = RobotLimits.p3dx()
    assert (lim.v_max, lim.a_max) == (0.75, 0.3)
    assert lim.omega_max == pytest.approx(math.radians(100))
    assert RobotLimits.parse("none") is None
    assert RobotLimits.parse("0.5,90,0.5,180") == RobotLimits(
        0.5, math.radians(90), 0.5, math.radians(180)
    )
    for bad in ({"v_max": 0.0}, {"a_max": math.nan}, {"omega_max": -1.0}, {"max_dt_s": math.inf}):
        with pytest.raises(InvalidParameterError, match="RobotLimits"):
            RobotLimits(**bad)
    with pytest.raises(InvalidParameterError, match="V,W,A,ALPHA"):
        RobotLimits.parse("fast")


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(st.floats(-50, 50), st.floats(-50, 50), st.floats(0.01, 0.3), st.booleans()),
        min_size=1,
        max_size=40,
    )
)
def test_limiter_bounds_speed_and_slew_and_stops_at_once(seq):
    lim = RobotLimits(v_max=0.5, omega_max=1.0, a_max=0.4, alpha_max=2.0)
    cl = CommandLimiter(lim)
    cl.reset(0.0)
    t, prev = 0.0, (0.0, 0.0)
    for v, w, dt, stop in seq:
        t += dt
        if stop:
            cl.stop(t)
            prev = (0.0, 0.0)
            continue
        out = cl.limit(v, w, t)
        assert abs(out.v) <= lim.v_max + 1e-12 and abs(out.omega) <= lim.omega_max + 1e-12
        assert abs(out.v - prev[0]) <= lim.a_max * dt + 1e-12
        assert abs(out.omega - prev[1]) <= lim.alpha_max * dt + 1e-12
        unlimited = (out.v, out.omega) == (v, w)
        assert out.limited != unlimited
        prev = (out.v, out.omega)


def test_limiter_keeps_curvature_and_refuses_nan():
    cl = CommandLimiter(RobotLimits(v_max=0.5, omega_max=10, a_max=100, alpha_max=100))
    cl.reset(0.0)
    out = cl.limit(2.0, 1.0, 1.0)
    assert out.limited and "speed" in out.reason
    assert out.omega / out.v == pytest.approx(0.5)
    out = cl.limit(math.nan, 0.0, 1.1)
    assert (out.v, out.omega, out.limited) == (0.0, 0.0, True) and "non-finite" in out.reason


# ---------------------------------------------------------------- the scale cannot jump
def _meas(rho_bar: float, psi: float = 0.0, phi: float = 0.0) -> SimpleNamespace:
    return SimpleNamespace(rho_bar=rho_bar, alpha=phi - psi, phi=phi, psi=psi)


def test_ill_conditioned_scale_fit_is_refused():
    # barely moving forward while the measurement is noise: the fitted w is near zero or
    # negative, which gave rho_hat = rho_bar / w in the thousands of metres before
    rng = np.random.default_rng(1)
    obs = IntegralScaleEstimator()
    rho_hat = obs.reset(_meas(5.0))
    out = []
    for _ in range(200):
        m = _meas(5.0 + 0.05 * rng.standard_normal(), psi=0.01 * rng.standard_normal())
        out.append(obs.update(m, v_prev=0.01, omega_prev=0.0, dt=1 / 12))
    assert obs.scale is None and obs.n_refused > 0  # refused: the prior is kept
    assert np.max(out) < 2 * rho_hat
    assert obs.scale_sigma == pytest.approx(obs.prior_rel_sigma * obs.y_prior)


def test_scale_moves_only_as_far_as_the_motion_allows():
    # exact measurements of a robot driving straight at 0.1 m/s, true Y = 3 m (prior 1 m)
    Y, dt, v = 3.0, 1 / 12, -0.1
    obs = IntegralScaleEstimator()
    z = 8.0
    obs.reset(_meas(z / Y))
    scales = []
    for _ in range(600):
        z += v * dt
        obs.update(_meas(z / Y), v, 0.0, dt)
        scales.append(obs.scale if obs.scale is not None else obs.y_prior)
    s = np.array(scales)
    rel = np.abs(np.diff(s)) / s[:-1]
    path = np.abs(v) * dt * np.arange(2, len(s) + 1)
    # per period at most motion_gain x (chord / path so far)
    assert np.all(rel <= obs.motion_gain * np.abs(v) * dt / np.maximum(path, 0.05) + 1e-9)
    assert s[-1] == pytest.approx(Y, rel=1e-6)  # and it gets there


def test_robust_paper_observer_rate_limits_its_scale():
    obs = PaperObserver(robust=True)
    obs.reset(_meas(4.0))
    rng = np.random.default_rng(0)
    ys = []
    for k in range(120):
        m = _meas(4.0 - 0.01 * k + 2e-3 * rng.standard_normal())
        obs.update(m, -0.12, 0.0, 1 / 12)
        ys.append(obs.scale)
    ys = np.array([y for y in ys if y is not None])
    assert len(ys) > 100  # it samples the scale nearly every period
    rel = np.abs(np.diff(ys)) / ys[:-1]
    assert np.all(rel <= obs.max_rate / 12 + 1e-12)
    assert math.isfinite(obs.scale_sigma)


@pytest.mark.parametrize("limits", [RobotLimits.p3dx(), None])
def test_wrong_focal_length_no_longer_commands_hundreds_of_m_s(limits):
    # issue #10: --ctrl-focal-mm 3 from (-4, -6, -50): v = 407 m/s (rho_hat 18,720 m) before
    ctrl = CAM.with_errors(focal_mm=3.0)
    # the scale estimator on its own (the consistency stop would end this run at 7.5 s)
    homing = HomingConfig(focal_px=CAM.fx, limits=limits, min_inlier_retention=None)
    run = simulate_vision(
        pose(-4, -6, -50), SCENE.points, homing, VisionConfig(camera=CAM, ctrl_camera=ctrl),
        SimConfig(duration=12),
    )  # fmt: skip
    tr = run.trajectory
    rho = tr.state[:, 0]
    assert np.nanmax(tr.extra["rho_hat_m"] / rho) < 2.0
    assert np.max(np.abs(tr.v)) < 0.3  # the law at the true rho gives 0.21 m/s at most
    if limits is not None:
        assert np.all(np.abs(np.diff(tr.v)) <= limits.a_max * tr.dt + 1e-9)


def test_tracks_that_stop_fitting_one_motion_stop_the_robot():
    # the campaign's focal 3 mm from (3, -8, 40): the inlier fraction fell 1.00 -> 0.18, the
    # scale fit followed the wrong geometry (rho_hat 30 m for 5.6 m) and v reached 0.705 m/s
    # against the campaign's bound of 0.413 (1.5 x the true law's 0.242 + 0.05)
    ctrl = CAM.with_errors(focal_mm=3.0)
    vis = VisionConfig(camera=CAM, ctrl_camera=ctrl)
    tr = simulate_vision(pose(3, -8, 40), SCENE.points, HomingConfig(focal_px=CAM.fx), vis,
                         SimConfig(duration=30)).trajectory  # fmt: skip
    assert tr.stop_reason.startswith(INCONSISTENT)
    assert "inlier fraction fell from 1.00" in tr.stop_reason
    assert np.max(np.abs(tr.v)) < 0.3
    assert tr.t[-1] < 10.0
    # the same run without the check is the one that sped up
    off = HomingConfig(focal_px=CAM.fx, min_inlier_retention=None)
    tr = simulate_vision(pose(3, -8, 40), SCENE.points, off, vis, SimConfig(duration=12))
    assert np.max(np.abs(tr.trajectory.v)) > 0.5


def test_noise_alone_no_longer_makes_v_jump():
    # issue #10: 2 px, 10% outliers, seed 3 from (3, -8, 40): v 0.139 -> 1.21 m/s at 0.67 s
    homing = HomingConfig(focal_px=CAM.fx, threshold_px=6.0, seed=3)
    vis = VisionConfig(camera=CAM, noise_px=2.0, outliers=0.1, seed=3)
    run = simulate_vision(pose(3, -8, 40), reference_scene(3).points, homing, vis,
                          SimConfig(duration=15))  # fmt: skip
    tr = run.trajectory
    assert np.max(np.abs(tr.v)) < 1.5 * 0.03 * math.hypot(3, 8) + 0.05
    assert np.all(np.isfinite(tr.extra["rho_hat_m"]))


def test_scale_and_its_uncertainty_are_in_the_command():
    ctl = VisualHomingController(HomingConfig(focal_px=CAM.fx))
    log = logged(ctl)
    simulate_vision(pose(-4, -6, -50), SCENE.points, controller=ctl, sim=SimConfig(duration=20))
    ok = [c for c in log if c.status == OK]
    assert all(math.isfinite(c.scale_m) and math.isfinite(c.sigma_scale_m) for c in ok)
    assert ok[-1].sigma_scale_m < ok[0].sigma_scale_m  # the fit is more certain than the prior


# ---------------------------------------------------------------- checked time
def _run_with(faults: Faults | None, duration: float = 6.0):
    ctl = VisualHomingController(HomingConfig(focal_px=CAM.fx))
    log = logged(ctl)
    run = simulate_vision(pose(-4, -6, -50), SCENE.points, controller=ctl, faults=faults,
                          patience_s=2.0, sim=SimConfig(duration=duration))  # fmt: skip
    return run.trajectory, log


@pytest.mark.parametrize("back_s", [5.0, 0.5])
def test_a_timestamp_in_the_past_is_refused_and_the_loop_restarts(back_s):
    # issue #10: 5 s back gave v = 9.09 m/s (normal 0.148), 0.5 s back 1.04 m/s, status ok
    base, _ = _run_with(None)
    tr, log = _run_with(Faults(time_back_at_s=3.0, time_back_s=back_s))
    refused = [c for c in log if c.status == BAD_INPUT]
    assert len(refused) == 1 and refused[0].v == 0.0 and "not after" in refused[0].message
    assert np.max(np.abs(tr.v)) <= np.max(np.abs(base.v)) + 1e-9
    assert log[-1].status == OK


def test_a_persistent_clock_jump_is_refused_once_then_followed():
    # issue #10: a +100 s offset that persists ramped v to 1.64 m/s
    ctl = VisualHomingController(HomingConfig(focal_px=CAM.fx))
    start = pose(-4, -6, -50)
    x0, xt = view(start), CAM.normalize(CAM.project(SCENE.points, np.zeros(3), 0.0)[0])
    ids = np.arange(len(x0))
    ctl.initialize(x0, xt, ids)
    vs = [ctl.step((x0, ids), k / 12).v for k in range(1, 24)]
    jump = ctl.step((x0, ids), 100 + 24 / 12)
    assert jump.status == BAD_INPUT and "jumped" in jump.message and "max_gap_s" in jump.message
    after = [ctl.step((x0, ids), 100 + k / 12) for k in range(25, 40)]
    assert all(c.status == OK for c in after)
    # the bug ramped v to 11x; the filter's own state moves v by a fraction of a percent
    assert max(abs(c.v) for c in after) <= 1.01 * max(abs(v) for v in vs)


@pytest.mark.parametrize("bad", [math.nan, math.inf, "soon", None])
def test_a_non_finite_time_is_bad_input(bad):
    ctl = VisualHomingController(HomingConfig(focal_px=CAM.fx))
    x0, xt = view(pose(-4, -6, -50)), CAM.normalize(CAM.project(SCENE.points, np.zeros(3), 0.0)[0])
    ids = np.arange(len(x0))
    ctl.initialize(x0, xt, ids)
    assert ctl.step((x0, ids), 1 / 12).status == OK
    cmd = ctl.step((x0, ids), bad)
    assert (cmd.status, cmd.v, cmd.omega) == (BAD_INPUT, 0.0, 0.0) and "t =" in cmd.message
    assert ctl.step((x0, ids), 2 / 12).status == OK


def test_image_controller_checks_time_too(world):
    from epihome.pipeline.image_homing import ImageHomingController

    img = world.render(pose(-1, -3, -20))
    with ImageHomingController(world.camera) as ctl:
        ctl.initialize(world.render(pose(0, 0, 0)), img)
        assert ctl.step(img, 0.0).ok
        assert ctl.step(img, 1 / 12).ok
        for bad in (math.nan, -5.0, 7.0):
            cmd = ctl.step(img, bad)
            assert (cmd.status, cmd.v, cmd.omega) == (BAD_INPUT, 0.0, 0.0), (bad, cmd)
        assert ctl.step(img, 7.0 + 1 / 12).ok


# ---------------------------------------------------------------- lifecycle and inputs
def test_closed_controllers_say_closed_and_start_nothing(world):
    from epihome.pipeline.image_homing import ImageHomingController

    x0, xt = view(pose(-4, -6, -50)), CAM.normalize(CAM.project(SCENE.points, np.zeros(3), 0.0)[0])
    ids = np.arange(len(x0))
    with VisualHomingController() as ctl:
        ctl.initialize(x0, xt, ids)
    cmd = ctl.step((x0, ids), 1 / 12)
    assert (cmd.status, cmd.v, cmd.omega) == (CLOSED, 0.0, 0.0)
    with ImageHomingController(world.camera) as ictl:
        img = world.render(pose(-1, -3, -20))
        ictl.initialize(world.render(pose(0, 0, 0)), img)
    cmd = ictl.step(img, 1 / 12)
    assert (cmd.status, cmd.v) == (CLOSED, 0.0)
    assert ictl.replenisher.executor is None  # no replenishment thread was started after close
    with pytest.raises(InvalidParameterError, match="closed"):
        ictl.initialize(img, img)


def test_initialize_rejects_malformed_input_by_name():
    x0, xt = view(pose(-4, -6, -50)), CAM.normalize(CAM.project(SCENE.points, np.zeros(3), 0.0)[0])
    n = len(x0)
    ctl = VisualHomingController()
    cases = [
        ((None, None, None), "x_c is None"),
        ((x0, xt, np.zeros(n, dtype=int)), "repeat"),
        ((x0, xt, np.arange(n - 1)), "one id per point"),
        ((x0[:, :1], xt, np.arange(n)), "shape"),
        ((np.where(np.arange(n)[:, None] == 3, np.nan, x0), xt, np.arange(n)), "NaN"),
        ((x0, xt[:-1], np.arange(n)), "one row per match"),
        ((x0, xt, np.arange(n) + 0.5), "integers"),
    ]
    for args, words in cases:
        with pytest.raises(InvalidParameterError, match=words):
            ctl.initialize(*args)


def test_malformed_step_input_is_bad_input_with_the_reason():
    x0, xt = view(pose(-4, -6, -50)), CAM.normalize(CAM.project(SCENE.points, np.zeros(3), 0.0)[0])
    ids = np.arange(len(x0))
    ctl = VisualHomingController()
    ctl.initialize(x0, xt, ids)
    for k, (x, i, words) in enumerate([
        (x0, ids[:-3], "one id per point"),
        (x0, np.zeros_like(ids), "repeat"),
        (x0[:, :1], ids, "shape"),
        (None, ids, "x_c is None"),
    ]):  # fmt: skip
        cmd = ctl.step((x, i), (k + 1) / 12)
        assert (cmd.status, cmd.v) == (BAD_INPUT, 0.0), cmd
        assert words in cmd.message


# ---------------------------------------------------------------- already at the goal
def test_starting_at_the_goal_reports_arrived_with_the_reason():
    xt = CAM.normalize(CAM.project(SCENE.points, np.zeros(3), 0.0)[0])
    ids = np.arange(len(xt))
    ctl = VisualHomingController()
    init = ctl.initialize(xt, xt, ids)
    assert init.at_goal is not None and init.virtual is None and ctl.at_goal
    statuses = [ctl.step((xt, ids), k / 12) for k in range(1, 30)]
    assert statuses[-1].status == ARRIVED and "no baseline" in statuses[-1].message
    assert all(c.v == 0.0 for c in statuses)


def test_at_the_goal_position_but_turned_the_robot_turns_in_place_and_arrives():
    from epihome.robot import integrate_exact

    p = pose(0, 0, 10)
    xt = CAM.normalize(CAM.project(SCENE.points, np.zeros(3), 0.0)[0])
    ids = np.arange(len(xt))
    ctl = VisualHomingController()
    ctl.initialize(view(p), xt, ids)
    assert ctl.at_goal
    # the alignment turns at the law's own in-place rate, k_alpha - k_phi = 0.1 1/s at the
    # reference gains: 10 deg down to the 0.1 deg tolerance takes about 46 s, then confirmed
    for k in range(1, 1200):
        cmd = ctl.step((view(p), ids), k / 12)
        assert cmd.v == 0.0 and cmd.ok
        if cmd.status == ARRIVED:
            break
        p = integrate_exact(p, cmd.v, cmd.omega, 1 / 12)
    assert cmd.status == ARRIVED and abs(math.degrees(p[2])) < 0.1
    # the published scheme cannot turn in place: it says so
    pub = VisualHomingController(HomingConfig.published())
    pub.initialize(view(pose(0, 0, 10)), xt, ids)
    cmd = pub.step((view(pose(0, 0, 10)), ids), 1 / 12)
    assert cmd.status == "no baseline" and "+10.00 deg" in cmd.message and cmd.v == 0.0


def test_image_controller_at_the_goal(world):
    from epihome.pipeline.image_homing import ImageHomingController

    img = world.render(pose(0, 0, 0))
    with ImageHomingController(world.camera) as ctl:
        ctl.initialize(img, img)
        assert ctl.core.at_goal
        cmds = [ctl.step(img, k / 12) for k in range(0, 20)]
    assert cmds[-1].status == ARRIVED and all(c.v == 0.0 for c in cmds)
