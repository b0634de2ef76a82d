"""The controller's stages one by one (geometry, state estimate, modes, supervisor) and the
:class:`Controller` interface with its history, each against quantities from known poses."""

from __future__ import annotations

import math

import matplotlib
import numpy as np
import pytest

from epihome.control.law import Gains, PolarLaw
from epihome.control.limits import CommandLimiter, RobotLimits
from epihome.errors import InvalidParameterError, NoConsensusError, TooFewPointsError
from epihome.estimation import make_estimator
from epihome.observer.scale import make_observer
from epihome.perception.camera import PinholeCamera
from epihome.perception.scene import reference_scene
from epihome.pipeline.command import (
    BAD_INPUT,
    CLOSED,
    ESTIMATE_FAILED,
    NOT_INITIALIZED,
    TOO_FEW,
    UNCONFIRMED,
)
from epihome.pipeline.config import HomingConfig
from epihome.pipeline.controller import Controller, History, Points
from epihome.pipeline.estimate import StateEstimator
from epihome.pipeline.geometry import TargetGeometry, lookup, merge
from epihome.pipeline.homing import VisualHomingController
from epihome.pipeline.modes import Modes
from epihome.pipeline.supervisor import FIRST_FRAME_GAP_S, Supervisor
from epihome.robot.kinematics import cartesian_to_polar

matplotlib.use("Agg")

SCENE = reference_scene(0)
CAM = PinholeCamera.reference()
IDS = np.arange(len(SCENE.points))
START = np.array([-2.0, -10.0, 0.0])


def view(pose: np.ndarray) -> np.ndarray:
    uv, _ = CAM.project_pose(SCENE.points, np.asarray(pose, dtype=float))
    return CAM.normalize(uv)


def _geometry(cfg: HomingConfig) -> tuple[TargetGeometry, object]:
    g = TargetGeometry(cfg, make_estimator("planar", threshold=1 / 640, seed=0))
    return g, g.initialize(view(START), view(np.zeros(3)), IDS)


# ------------------------------------------------------------------ geometry
def test_geometry_reads_the_start_state_from_the_virtual_target():
    """E_cv0 is known exactly: its reading is the start pose's (alpha, phi), rho_bar 1/Y."""
    cfg = HomingConfig(y_ratio=0.5)
    g, init = _geometry(cfg)
    rho, alpha, phi = cartesian_to_polar(START[None], init.alpha_star)[0]
    assert init.state0.rho_bar == pytest.approx(1 / 0.5, rel=1e-6)
    assert init.state0.alpha == pytest.approx(alpha, abs=1e-6)
    assert init.state0.phi == pytest.approx(phi, abs=1e-9)
    assert len(g.virtual_ids) == init.virtual.n_points and np.all(np.diff(g.virtual_ids) > 0)
    xc, xv, ids = g.matched(view(START), IDS)
    assert len(xc) == len(g.virtual_ids) and np.array_equal(ids, g.virtual_ids)


def test_geometry_at_the_goal_builds_no_virtual_target():
    g = TargetGeometry(HomingConfig(), make_estimator("planar", threshold=1 / 640, seed=0))
    init = g.initialize(view(np.zeros(3)), view(np.zeros(3)), IDS)
    assert g.at_goal and init.virtual is None and init.at_goal.offset == pytest.approx(0.0)
    assert g.view_match(view(np.zeros(3)), IDS).offset == pytest.approx(0.0, abs=1e-12)


def test_id_tables_merge_sorted_and_look_up_by_id():
    ids, pts = merge(np.array([2, 7]), np.array([[2.0], [7.0]]), np.array([5, 1]),
                     np.array([[5.0], [1.0]]))  # fmt: skip
    assert ids.tolist() == [1, 2, 5, 7] and pts[:, 0].tolist() == [1.0, 2.0, 5.0, 7.0]
    found, pos = lookup(ids, np.array([5, 3, 7, 9]))
    assert found.tolist() == [True, False, True, False] and ids[pos[found]].tolist() == [5, 7]
    assert not lookup(np.empty(0, dtype=int), np.array([1]))[0].any()


# ------------------------------------------------------------------ state estimate
def test_state_estimate_measures_the_true_state_and_scales_it():
    """From a known pose the measured (alpha, phi) are the pose's; with the true scale given
    (observer "none" with Y), rho_hat is the true distance."""
    cfg = HomingConfig(y_ratio=0.5)
    g, init = _geometry(cfg)
    Y = 0.5 * math.hypot(START[0], START[1])
    est = StateEstimator(cfg, make_estimator("upright", threshold=1 / 640, seed=0),
                         make_observer("none", y_prior=Y), None)  # fmt: skip
    est.reset(0.0)
    est.start(init.state0, init.alpha_star)
    pose = np.array([-1.5, -8.0, math.radians(5.0)])
    xc, xv, _ = g.matched(view(pose), IDS)
    E, state, failure = est.measure(xc, xv, 1 / 12, (0.0, 0.0), restart=False)
    assert failure is None and E.n_inliers == len(xc)
    rho, alpha, phi = cartesian_to_polar(pose[None], init.alpha_star)[0]
    assert state.alpha == pytest.approx(alpha, abs=1e-6)
    assert state.phi == pytest.approx(phi, abs=1e-6)
    s, f, why = est.update(state, 1 / 12, (0.0, 0.0), restart=False)
    assert why is None and f is None
    assert s.rho_hat == pytest.approx(rho, rel=1e-6)


def test_state_estimate_reports_a_frame_without_consensus():
    cfg = HomingConfig()
    est = StateEstimator(cfg, make_estimator("upright", threshold=1 / 640, seed=0),
                         make_observer("lsq"), None)  # fmt: skip
    rng = np.random.default_rng(0)
    E, state, failure = est.measure(rng.normal(size=(40, 3)), rng.normal(size=(40, 3)), 0.1,
                                    (0.0, 0.0), restart=False)  # fmt: skip
    assert E is None and state is None and isinstance(failure, NoConsensusError)
    assert not est.can_coast(0.1)  # no filter: nothing to coast on


# ------------------------------------------------------------------ modes
def test_modes_without_terminal_phase_are_the_law():
    g, _ = _geometry(HomingConfig())
    law = PolarLaw(Gains())
    modes = Modes(law, None, g, match_px=2.0, focal_px=640.0)
    v, omega, mode, status = modes.command(2.0, 0.3, -0.2, None)
    assert (v, omega) == tuple(float(x) for x in law(2.0, 0.3, -0.2, g.alpha_star))
    assert (mode, status) == ("approach", "ok")


def test_arrival_is_not_confirmed_when_the_image_disagrees():
    g, _ = _geometry(HomingConfig())
    modes = Modes(PolarLaw(Gains()), None, g, match_px=2.0, focal_px=640.0)
    status, message, offset = modes.confirm_arrival(view(np.array([0.2, -0.5, 0.0])), IDS)
    assert status == UNCONFIRMED and offset > 2.0 and "px" in message
    assert modes.confirm_arrival(view(np.zeros(3)), IDS)[0] == "arrived"


def test_the_arrival_check_takes_a_suspension_pitch_out_but_not_a_translation():
    """At the target position with the camera pitched 1.5 deg (a suspension's swing) and
    turned 3 deg, every point moves by about f tan(1.5 deg) = 17 px here: the check takes
    that rotation out. A lateral step of 0.2 m is not a rotation and stays."""
    from epihome.state.target_view import compare_with_target

    def pitched(pose: np.ndarray, deg: float) -> np.ndarray:
        a = math.radians(deg)
        R = np.array([[1.0, 0.0, 0.0], [0.0, math.cos(a), -math.sin(a)],
                      [0.0, math.sin(a), math.cos(a)]])  # fmt: skip
        x = view(pose) @ R.T
        return x / x[:, 2:3]

    goal = view(np.zeros(3))
    turned = np.array([0.0, 0.0, math.radians(3.0)])
    m = compare_with_target(pitched(turned, 1.5), goal)
    assert m.offset * CAM.fx < 0.1 and math.degrees(m.tilt) == pytest.approx(1.5, abs=0.05)
    assert math.degrees(m.phi) == pytest.approx(3.0, abs=0.05)
    yaw_only = compare_with_target(pitched(turned, 1.5), goal, out_of_plane=False)
    assert yaw_only.offset * CAM.fx > 10.0
    moved = compare_with_target(pitched(np.array([0.2, 0.0, 0.0]), 1.5), goal)
    level_moved = compare_with_target(view(np.array([0.2, 0.0, 0.0])), goal)
    assert moved.offset * CAM.fx > 0.5 * level_moved.offset * CAM.fx > 1.0
    far = compare_with_target(pitched(np.zeros(3), 8.0), goal)  # beyond a suspension's swing
    assert far.tilt == 0.0 and far.offset * CAM.fx > 10.0


# ------------------------------------------------------------------ supervisor
def test_supervisor_admits_increasing_time_and_refuses_the_rest_with_the_reason():
    sup = Supervisor(0.5, None, None)
    sup.reset(0.0)
    assert sup.admit(FIRST_FRAME_GAP_S) is None  # the first frame may come late
    assert sup.admit(FIRST_FRAME_GAP_S + 0.1) is None
    back = sup.admit(FIRST_FRAME_GAP_S)
    assert back.status == BAD_INPUT and "not after the previous frame" in back.message
    assert sup.restart  # the estimators restart on the next good frame
    jump = sup.admit(FIRST_FRAME_GAP_S + 9.0)
    assert jump.status == BAD_INPUT and "max_gap_s = 0.5 s" in jump.message
    assert sup.admit(float("nan")).status == BAD_INPUT
    assert sup.admit("soon").status == BAD_INPUT  # type: ignore[arg-type]
    sup.close()
    assert sup.admit(100.0).status == CLOSED


def test_supervisor_limits_every_command_and_never_sends_a_non_finite_one():
    limits = RobotLimits.p3dx()
    sup = Supervisor(0.5, CommandLimiter(limits), None)
    sup.reset(0.0)
    cmds = [sup.send(10.0, 0.0, 1.0 + k / 12) for k in range(40)]
    cmd = cmds[-1]
    assert all(c.limited and 0.0 <= c.v <= limits.v_max for c in cmds) and cmd.v > 0.0
    assert "limited" in cmd.message
    assert sup.sent == (cmd.v, cmd.omega)
    bad = sup.send(math.nan, 0.1, 5.0)
    assert (bad.v, bad.omega, bad.status) == (0.0, 0.0, ESTIMATE_FAILED)
    assert sup.sent == (0.0, 0.0)


@pytest.mark.parametrize(
    ("exc", "status"),
    [(InvalidParameterError("x"), BAD_INPUT), (TooFewPointsError("x"), TOO_FEW),
     (NoConsensusError("x"), ESTIMATE_FAILED), (ZeroDivisionError("x"), ESTIMATE_FAILED)],
)  # fmt: skip
def test_supervisor_turns_every_failure_into_a_named_stop(exc: Exception, status: str):
    cmd = Supervisor(0.5, None, None).failure(exc, n_correspondences=7)
    assert (cmd.v, cmd.omega, cmd.status, cmd.n_correspondences) == (0.0, 0.0, status, 7)
    assert type(exc).__name__ in cmd.message or status == BAD_INPUT


# ------------------------------------------------------------------ the interface
def test_points_controller_is_a_controller_with_a_history():
    ctl = VisualHomingController(HomingConfig(y_ratio=0.5))
    assert isinstance(ctl, Controller)
    assert ctl.step(Points(view(START), IDS), 0.0).status == NOT_INITIALIZED
    ctl.initialize(view(START), view(np.zeros(3)), IDS)
    assert len(ctl.history) == 0  # a new run starts a new history
    for k in range(1, 4):
        assert ctl.step(Points(view(START), IDS), k / 12).ok
    assert ctl.step((view(START), IDS), 2 / 12).status == BAD_INPUT  # time went back
    assert ctl.step(None, 5 / 12).status == BAD_INPUT  # not Points: a stop, not a raise
    old = ctl.step(view(START), IDS, 6 / 12)  # the old step(x_c, ids, t) call
    assert old.status == BAD_INPUT and "step((x_c, ids), t)" in old.message
    a = ctl.history.arrays()
    assert a["t"][:5].tolist() == pytest.approx([1 / 12, 2 / 12, 3 / 12, 2 / 12, 5 / 12])
    assert a["status"].tolist()[:3] == ["ok"] * 3
    rho, alpha, _ = cartesian_to_polar(START[None], ctl.alpha_star)[0]
    assert math.remainder(a["alpha"][0] - alpha, 2 * math.pi) == pytest.approx(0.0, abs=1e-3)
    axes = ctl.history.plot()
    assert len(axes) == 3 and axes[-1].get_xlabel() == "t (s)"


def test_an_empty_history_has_empty_columns():
    a = History().arrays()
    assert set(a) >= {"t", "v", "omega", "status"} and all(len(c) == 0 for c in a.values())


def test_history_is_bounded():
    h = History(maxlen=3)
    ctl = VisualHomingController()
    for k in range(5):
        h.append(k, ctl.step((view(START), IDS), k))
    assert len(h) == 3 and [r.t for r in h] == [2.0, 3.0, 4.0]


def test_image_controller_is_a_controller():
    from epihome.pipeline.image_homing import ImageHomingController
    from epihome.world.room import world_camera

    ctl = ImageHomingController(world_camera((64, 48)))
    assert isinstance(ctl, Controller)
    cmd = ctl.step(np.zeros((48, 64), np.uint8), 0.0)
    assert cmd.status == NOT_INITIALIZED and len(ctl.history) == 1
    ctl.close()
    assert ctl.step(np.zeros((48, 64), np.uint8), 1.0).status == CLOSED
