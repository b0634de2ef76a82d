"""The target-view reading (near-planar five-point E_ct, its uncertainty, the tests of the
virtual target), the near-planar hypothesis filter and the unknown motion, from known poses."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from epihome.errors import InvalidParameterError
from epihome.estimation import make_estimator, skew
from epihome.estimation.model_selection import choose_motion_model
from epihome.estimation.plausibility import near_planar
from epihome.estimation.uncertainty import level_points
from epihome.perception.camera import PinholeCamera
from epihome.perception.features import Features, _nearest_two, match_features_with
from epihome.perception.scene import reference_scene
from epihome.pipeline.command import UNCONFIRMED_STATE
from epihome.pipeline.config import HomingConfig
from epihome.pipeline.homing import CONFIRM_FRAMES, VisualHomingController
from epihome.pipeline.inputs import as_motion, motion_known
from epihome.pipeline.target_reading import TargetReader
from epihome.robot.kinematics import cartesian_to_polar
from epihome.state.filter import StateFilter

SCENE = reference_scene(0)
CAM = PinholeCamera.reference()
IDS = np.arange(len(SCENE.points))
START = np.array([-2.0, -10.0, 0.3])


def view(pose: np.ndarray, noise_px: float = 0.0, seed: int = 0) -> np.ndarray:
    uv, _ = CAM.project_pose(SCENE.points, np.asarray(pose, dtype=float))
    uv = uv + np.random.default_rng(seed).normal(0.0, noise_px, uv.shape)
    return CAM.normalize(uv)


def _rot(axis: int, a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    i, j = [k for k in range(3) if k != axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def _truth(pose: np.ndarray) -> tuple[float, float]:
    _, alpha, phi = cartesian_to_polar(np.asarray(pose)[None], 0.0)[0]
    return float(phi - alpha), float(phi)  # psi = phi - alpha


# ------------------------------------------------------------------ near-planar prior
def test_near_planar_keeps_planar_motion_and_drops_tilted_or_climbing_poses() -> None:
    t = np.array([0.3, 0.0, -1.0]) / math.hypot(0.3, 1.0)
    planar = skew(t) @ _rot(1, 0.4)
    tilted = skew(t) @ (_rot(1, 0.4) @ _rot(0, math.radians(30)))
    t_up = np.array([0.3, -math.tan(math.radians(10)), -1.0])
    climbing = skew(t_up / np.linalg.norm(t_up)) @ _rot(1, 0.4)
    E9 = np.stack([m.ravel() for m in (planar, -planar, tilted, climbing)], axis=1)
    E9 = np.column_stack([E9, np.full(9, np.nan)])
    assert near_planar(E9, 10.0, 5.0).tolist() == [True, True, False, False, False]
    assert near_planar(E9, 40.0, 15.0).tolist() == [True, True, True, True, False]


def test_the_prior_is_checked_and_only_for_general_solvers() -> None:
    with pytest.raises(InvalidParameterError, match="max_tilt_deg"):
        make_estimator("5point", threshold=1e-3, max_tilt_deg=0.0)
    with pytest.raises(InvalidParameterError, match="planar already"):
        make_estimator("upright", threshold=1e-3, max_tilt_deg=5.0)


# ------------------------------------------------------------------ the reading
def test_target_reader_reads_the_true_bearing_and_heading_with_a_sigma() -> None:
    cfg = HomingConfig(focal_px=CAM.fx)
    reader = TargetReader(cfg)
    rd = reader.read(view(START, 0.5, 1), view(np.zeros(3), 0.5, 2), IDS)
    psi, phi = _truth(START)
    assert rd.usable, rd.why
    assert 0.0 < rd.sigma_psi < math.radians(0.5) and 0.0 < rd.sigma_phi < math.radians(0.5)
    assert abs(math.remainder(rd.psi - psi, math.tau)) < 5 * rd.sigma_psi + 1e-4
    assert abs(math.remainder(rd.phi - phi, math.tau)) < 5 * rd.sigma_phi + 1e-4
    assert rd.n_inliers >= 0.9 * len(IDS) and abs(rd.tilt) < math.radians(1.0)


def test_target_reader_says_why_it_cannot_read() -> None:
    reader = TargetReader(HomingConfig(focal_px=CAM.fx))
    few = reader.read(view(START)[:10], view(np.zeros(3))[:10], IDS[:10])
    assert not few.usable and "target matches < 15" in few.why
    # at the goal the two views coincide: no baseline, no bearing
    same = reader.read(view(np.zeros(3)), view(np.zeros(3)), IDS)
    assert not same.usable and "no baseline" in same.why
    strict = TargetReader(HomingConfig(focal_px=CAM.fx, target_max_sigma_deg=1e-6))
    rd = strict.read(view(START, 0.5), view(np.zeros(3), 0.5, 3), IDS)
    assert not rd.usable and "1-sigma" in rd.why


def test_controller_reads_the_target_view_and_refuses_a_contradicted_target() -> None:
    """The points controller's state has the target view's angles; once the target view
    contradicts the virtual target (here: virtual points moved off), a frame where only
    the virtual target can be read is refused, with the reason."""
    cfg = HomingConfig(focal_px=CAM.fx, target_reading=True)
    ctl = VisualHomingController(cfg)
    ctl.initialize(view(START), view(np.zeros(3)), IDS)
    assert ctl.virtual_confirmed is True
    pose = START + np.array([0.02, 0.05, 0.001])
    cmd = ctl.step((view(pose), IDS), 0.1, motion="unknown")  # a jump the filter may take
    assert cmd.ok and cmd.state_from == "target view"
    psi, phi = _truth(pose)
    assert cmd.psi == pytest.approx(psi, abs=1e-3) and cmd.phi == pytest.approx(phi, abs=1e-3)
    # a wrong virtual target (a bad first view): its camera turned by 20 deg
    ctl.geometry.virtual_points = level_points(ctl.geometry.virtual_points, _rot(1, 0.35))
    for k in range(CONFIRM_FRAMES):  # one disagreeing frame is not yet a contradiction
        assert ctl.virtual_confirmed is True
        ctl.step((view(pose), IDS), 0.2 + 0.1 * k)
    assert ctl.virtual_confirmed is False
    assert ctl.target_reader is not None
    ctl.target_reader.config = replace(cfg, target_min_inliers=10_000)  # no usable reading
    cmd = ctl.step((view(pose), IDS), 0.6)
    assert cmd.status == UNCONFIRMED_STATE and cmd.v == cmd.omega == 0.0
    assert "from the target view's" in cmd.message


def test_published_scheme_reads_everything_from_the_virtual_target() -> None:
    ctl = VisualHomingController(HomingConfig.published(focal_px=CAM.fx))
    assert ctl.target_reader is None
    # with given correspondences the default is off too (no gain there, 3 x the step's cost)
    assert VisualHomingController(HomingConfig()).target_reader is None
    ctl.initialize(view(START), view(np.zeros(3)), IDS)
    cmd = ctl.step((view(START), IDS), 0.1)
    assert cmd.ok and cmd.state_from == ""


def test_a_chance_consensus_does_not_start_a_run() -> None:
    """Random matches: E_ct0 has too little support for a virtual target; the error says so."""
    rng = np.random.default_rng(4)
    x = view(START)
    with pytest.raises(Exception, match="inliers|consensus"):
        VisualHomingController(HomingConfig(focal_px=CAM.fx, target_reading=True)).initialize(
            x, x[rng.permutation(len(x))], IDS
        )


# ------------------------------------------------------------------ unknown motion
def test_unknown_motion_widens_the_prediction_and_learns_nothing() -> None:
    assert motion_known(as_motion((0.2, 0.1))) and not motion_known(as_motion("unknown"))
    with pytest.raises(InvalidParameterError, match="unknown"):
        as_motion((math.nan, 0.0))
    f = StateFilter()
    f.reset(1.0, 0.2, 3.0)
    s0, P0, R0 = f.s.copy(), f.P.copy(), f.R.copy()
    f.predict(math.nan, math.nan, 0.1, 1.0)
    assert np.array_equal(f.s, s0) and np.all(np.diag(f.P) > np.diag(P0) + 1e-4)
    f.update(0.9, 0.25, 3.0, 1.0)  # a 10 % closer view passes: the motion is not known
    assert f.rejects == 0 and np.array_equal(f.R, R0)


# ------------------------------------------------------------------ one-way matching
def test_one_way_matching_equals_the_forward_half_of_the_two_way_search() -> None:
    rng = np.random.default_rng(5)
    d2 = rng.uniform(0, 255, (300, 128)).astype(np.float32)
    d1 = (d2[rng.permutation(300)[:200]] + rng.normal(0, 8, (200, 128))).astype(np.float32)
    d1 = np.vstack([d1, rng.uniform(0, 255, (100, 128)).astype(np.float32)])
    f1 = Features(np.zeros((300, 2)), d1, "sift")
    f2 = Features(np.zeros((300, 2)), d2, "sift")
    i1, i2, used = match_features_with(f1, f2, 0.8, matching="one-way")
    fwd, a, b, *_ = _nearest_two(d1, d2)
    want = np.flatnonzero(a < 0.64 * b)
    assert used == "one-way" and np.array_equal(i1, want) and np.array_equal(i2, fwd[want])
    assert 180 <= len(i1) <= 200


# ------------------------------------------------------------------ planar or general E_ct0
def test_motion_model_rule_and_its_checks() -> None:
    assert choose_motion_model(54, 56).planar and choose_motion_model(33, 29).planar
    assert not choose_motion_model(19, 29).planar and choose_motion_model(19, 29).model == "general"
    with pytest.raises(InvalidParameterError, match="min_support"):
        choose_motion_model(1, 1, 0.0)
    with pytest.raises(InvalidParameterError, match=">= 0"):
        choose_motion_model(-1, 1)


def test_the_first_view_builds_on_the_planar_model_unless_the_camera_tilts() -> None:
    """A level first view: the planar solver's E_ct0 (no levelling); the same view pitched
    by 2 deg: the planar consensus collapses, the general one is levelled."""
    cfg = HomingConfig(focal_px=CAM.fx, target_reading=True)
    level = VisualHomingController(cfg).initialize(view(START, 0.5, 1), view(np.zeros(3)), IDS)
    assert level.ct_model == "planar" and level.L is None
    tilted_view = level_points(view(START, 0.5, 1), _rot(0, math.radians(2.0)))
    tilted = VisualHomingController(cfg).initialize(tilted_view, view(np.zeros(3)), IDS)
    assert tilted.ct_model == "general" and tilted.L is not None
    assert math.degrees(math.acos(min(1.0, tilted.L[1, 1]))) == pytest.approx(2.0, abs=0.3)
    off = VisualHomingController(HomingConfig(focal_px=CAM.fx, target_reading=False))
    assert off.initialize(view(START), view(np.zeros(3)), IDS).ct_model is None


def test_a_tilt_levels_the_view_only_once_two_readings_show_it() -> None:
    reader = TargetReader(HomingConfig(focal_px=CAM.fx))
    tilt = _rot(0, math.radians(1.5))
    goal = view(np.zeros(3), 0.3, 2)
    first = reader.read(level_points(view(START, 0.3, 1), tilt), goal, IDS)
    assert first.usable and first.tilt_chi2 > 100.0
    assert np.array_equal(reader.L, np.eye(3))  # one reading: a noise tilt would pass it
    reader.read(level_points(view(START, 0.3, 3), tilt), goal, IDS)
    assert math.degrees(math.acos(min(1.0, reader.L[1, 1]))) == pytest.approx(1.5, abs=0.2)
    reader.read(view(START, 0.3, 4), goal, IDS)  # level again: not levelled
    assert np.array_equal(reader.L, np.eye(3))


def test_a_swinging_tilt_is_levelled_again_right_after_it_crosses_level() -> None:
    """A suspension's swing (+-1.5 deg at 1 Hz) passes through level twice a period: the
    reading there is too small a tilt to level by, but its plane normal is still the previous
    one for the next frame, which is levelled at once if it agrees with it (measured in the
    room: without this, the first frame after each crossing was not levelled and E_cv's
    position jumped on it, 2 of 3 runs stopped)."""
    reader = TargetReader(HomingConfig(focal_px=CAM.fx))
    goal = view(np.zeros(3), 0.3, 2)
    for k, deg in enumerate((1.2, 1.2, 0.15)):
        reader.read(level_points(view(START, 0.3, 10 + k), _rot(0, math.radians(deg))), goal, IDS)
    assert np.array_equal(reader.L, np.eye(3))  # at the crossing: not levelled
    reader.read(level_points(view(START, 0.3, 20), _rot(0, math.radians(1.0))), goal, IDS)
    assert math.degrees(math.acos(min(1.0, reader.L[1, 1]))) == pytest.approx(1.0, abs=0.2)


def test_with_no_baseline_the_swing_is_levelled_from_the_rotation_alone() -> None:
    """At the goal position (no parallax: the reading is not usable) under a 1.2 deg pitch and
    a 4 deg heading, the levelling is the tilt of the rotation onto the target view, not the
    last usable reading's; below 0.3 deg it is none; within 3 px of parallax, also for a
    reading not usable for another reason."""
    reader = TargetReader(HomingConfig(focal_px=CAM.fx))
    goal = view(np.zeros(3), 0.3, 2)
    for k in range(2):  # two usable readings of an opposite tilt: that levelling is kept
        reader.read(level_points(view(START, 0.3, 30 + k), _rot(0, math.radians(-1.0))), goal,
                    IDS)  # fmt: skip
    assert reader.L[1, 2] != 0.0
    here = np.array([0.0, 0.0, math.radians(4.0)])
    tilted = level_points(view(here, 0.3, 40), _rot(0, math.radians(1.2)))
    rd = reader.read(tilted, goal, IDS)
    assert not rd.usable and "no baseline" in rd.why
    tilt = math.degrees(math.acos(min(1.0, reader.L[1, 1])))
    assert tilt == pytest.approx(1.2, abs=0.05)
    level = level_points(tilted, reader.L)  # the target's attitude but for the heading
    back = level_points(view(here, 0.3, 40), np.eye(3))
    assert np.abs(level - back).max() < 2e-3
    reader.read(level_points(view(here, 0.3, 41), _rot(0, math.radians(0.1))), goal, IDS)
    assert np.array_equal(reader.L, np.eye(3))
    # 2 cm out (1.2 px of parallax), a reading not usable for another reason: the same
    strict = TargetReader(HomingConfig(focal_px=CAM.fx, target_max_sigma_deg=1e-6))
    near = np.array([0.02, -0.02, math.radians(4.0)])
    rd = strict.read(level_points(view(near, 0.3, 42), _rot(0, math.radians(1.2))), goal, IDS)
    assert not rd.usable and "1-sigma" in rd.why and 1.0 < rd.parallax_px < 3.0
    assert math.degrees(math.acos(min(1.0, strict.L[1, 1]))) == pytest.approx(1.2, abs=0.15)


def test_near_the_goal_the_virtual_target_gives_the_state() -> None:
    """Inside target_view_min_rho_bar (units of Y) the angles come from the virtual target
    though the target view is still usable, until the robot is back beyond 1.5 x."""
    cfg = HomingConfig(focal_px=CAM.fx, target_reading=True, state_filter=False)
    ctl = VisualHomingController(cfg)
    init = ctl.initialize(view(START), view(np.zeros(3)), IDS)
    Y = init.y_ratio * math.hypot(*START[:2])  # m
    sources = []
    for k, r in enumerate((0.5, 0.15, 0.25, 0.35)):  # rho_bar
        p = np.array([-0.3, -1.0, 0.05]) * r * Y / math.hypot(0.3, 1.0)
        cmd = ctl.step((view(p), IDS), 0.1 * (k + 1))
        assert cmd.ok, cmd.message
        assert ctl.target_reader is not None and ctl.target_reader.last.usable
        sources.append(cmd.state_from)
    assert sources == ["target view", "virtual target", "virtual target", "target view"]
