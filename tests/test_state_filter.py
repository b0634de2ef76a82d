"""The state filter with a scale that is not known yet (issue #26, KITTI with odometry): the
prediction's uncertainty, what it may learn from, its heading gate, and the controller's
refusal to drive on a prediction that no longer knows the bearing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from epihome.perception.camera import PinholeCamera
from epihome.perception.scene import reference_scene
from epihome.pipeline.command import OK, UNCERTAIN
from epihome.pipeline.homing import HomingConfig, VisualHomingController
from epihome.state.filter import StateFilter

CAM = PinholeCamera.reference()
SCENE = reference_scene(0)


def _drive(f: StateFilter, w_rel: float, n: int = 5) -> tuple[list[bool], np.ndarray]:
    """A car at 9.6 m/s straight at the goal from rho_bar = 5 (KITTI: Y = 3.6 m, so 0.27 of
    rho_bar a frame), predicted with the prior scale w = 1 (3.6x too large): (gate
    decisions, R afterwards)."""
    f.reset(5.0, 0.0, 0.0)
    accepted = []
    rho_bar = 5.0
    for _ in range(n):
        f.predict(-9.6, 0.0, 0.1, 1.0, w_rel)  # v < 0: backwards along +z, to the goal
        rho_bar -= 9.6 * 0.1 / 3.6
        accepted.append(f.update(rho_bar, 0.0, 0.0, 1.0).accepted)
    return accepted, f.R.copy()


def test_a_scale_still_the_prior_widens_the_prediction_and_teaches_r_nothing():
    """The correct readings pass the gate only on the scale's own uncertainty; they are fused
    with it and R does not learn the step's error as measurement noise."""
    f = StateFilter()
    known, _ = _drive(f, 0.05)  # as if the prior were good to 5 %
    assert not any(known)  # every correct measurement is gated out
    unknown, R = _drive(StateFilter(), 1.0)  # the observer's 100 % before its first fit
    assert all(unknown)
    # the differences less a step 3.6x too long are not measurement noise
    np.testing.assert_array_equal(R, np.diag(StateFilter().r_init))
    _, R_known = _drive(StateFilter(scale_rel_sigma=0.0, gate_sigma=1e9), 0.05)
    assert R_known[1, 1] > 100 * R[1, 1]  # what it would have learnt


def test_a_prediction_is_as_uncertain_as_its_scale_until_a_measurement_confirms_it():
    f = StateFilter()
    f.reset(5.0, 0.0, 0.0)
    f.predict(-9.6, 0.0, 0.1, 1.0, 0.05)
    tight = f.output(1.0).sigma_pos_m
    g = StateFilter()
    g.reset(5.0, 0.0, 0.0)
    g.predict(-9.6, 0.0, 0.1, 1.0, 1.0)
    loose = g.output(1.0).sigma_pos_m
    assert loose == pytest.approx(0.96, rel=0.01) and loose > 10 * tight
    g.update(5.0 - 0.27, 0.0, 0.0, 1.0)  # accepted on it: the fused sigma is small again
    assert g.output(1.0).sigma_pos_m < 0.01


def test_the_heading_gate_has_a_floor_a_wrong_consensus_does_not_pass():
    f = StateFilter()
    f.reset(2.0, 0.3, 0.1)  # R at r_init: 0.06 deg of heading
    s = f.output(1.0)
    # a real first view 1.2 deg off the next readings (KITTI in_turn) passes, 10 deg does not
    assert f.would_accept(s.rho_bar, s.phi + math.radians(1.2), s.psi, 0.0, 0.0, 0.1, 1.0)
    assert not f.would_accept(s.rho_bar, s.phi + math.radians(10), s.psi, 0.0, 0.0, 0.1, 1.0)
    g = StateFilter(gate_min_sigma_phi=0.0)
    g.reset(2.0, 0.3, 0.1)
    assert not g.would_accept(s.rho_bar, s.phi + math.radians(1.2), s.psi, 0.0, 0.0, 0.1, 1.0)


def test_the_controller_gives_the_scale_uncertainty_to_the_filter():
    ctl = VisualHomingController(HomingConfig(focal_px=CAM.fx))
    p = np.array([-2.0, -6.0, math.radians(-30)])
    x0 = CAM.normalize(CAM.project_pose(SCENE.points, p)[0])
    xt = CAM.normalize(CAM.project(SCENE.points, np.zeros(3), 0.0)[0])
    ctl.initialize(x0, xt, np.arange(len(x0)))
    assert ctl.estimate.scale_rel == pytest.approx(1.0)  # the prior: prior_rel_sigma


def test_a_coasted_state_that_no_longer_knows_the_bearing_stops_the_robot():
    """The view is lost (an occluder: the tracks agree on no motion) while odometry says the
    robot drives at 9.6 m/s (KITTI), and the scale is still the prior (100 %): each frame's
    predicted step is 0.8 m +- 0.8 m, so after two frames the prediction's position 1-sigma
    passes a quarter of the distance and the robot stops with the reason, inside coast_s."""
    p = np.array([-2.0, -6.0, math.radians(-30)])
    x0 = CAM.normalize(CAM.project_pose(SCENE.points, p)[0])
    xt = CAM.normalize(CAM.project(SCENE.points, np.zeros(3), 0.0)[0])
    ids = np.arange(len(x0))
    rng = np.random.default_rng(0)

    def junk() -> tuple[np.ndarray, np.ndarray]:
        return np.column_stack([rng.uniform(-0.5, 0.5, (len(ids), 2)), np.ones(len(ids))]), ids

    def run(config: HomingConfig) -> list:
        ctl = VisualHomingController(config)
        ctl.initialize(x0, xt, ids)
        for k in range(1, 4):  # standing still, as the view says
            assert ctl.step((x0, ids), k / 12, motion=(0.0, 0.0)).status == OK
        return [ctl.step(junk(), k / 12, motion=(9.6, 0.0)) for k in range(4, 8)]

    cmds = run(HomingConfig(focal_px=CAM.fx))
    statuses = [c.status for c in cmds]
    assert statuses[0] == OK and cmds[0].coasting, statuses  # one frame: within a quarter
    assert statuses[1] == UNCERTAIN, statuses  # 0.17 s (< coast_s = 0.5 s)
    stop = cmds[1]
    assert (stop.v, stop.omega) == (0.0, 0.0)
    assert "coast_max_rel_sigma = 0.25" in stop.message and "bearing" in stop.message
    relaxed = run(HomingConfig(focal_px=CAM.fx, coast_max_rel_sigma=10.0))
    assert relaxed[1].status == OK and relaxed[1].coasting  # without the rule it drives on
