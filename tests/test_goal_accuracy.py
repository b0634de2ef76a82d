"""Final accuracy (issue #13, item 5): the virtual target rebuilt from a closer view, on
known poses, and the tracks re-anchored on fresh target matches, on rendered images.

For the refinement: the reference scene and camera; the virtual target is built from matches
with 1 px of noise (an ``E_ct0`` with an error, as from a wide-baseline match) and the run
goes on noise-free.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from epihome.control.law import Gains
from epihome.perception.camera import PinholeCamera
from epihome.perception.scene import reference_scene
from epihome.pipeline.homing import HomingConfig, VisualHomingController
from epihome.robot.kinematics import integrate_exact
from epihome.state.reading import state_from_E_cv

SCENE = reference_scene(0)
CAM = PinholeCamera.reference()
# 8x the reference gains (same ratios): the rendered runs below arrive in half the simulated
# time of 4x, which is what makes them affordable in CI
FAST = Gains(k_rho=0.24, k_phi=0.8, k_alpha=1.6)
IDS = np.arange(len(SCENE.points))


def view(pose) -> np.ndarray:  # noqa: ANN001
    uv, _ = CAM.project_pose(SCENE.points, np.asarray(pose, dtype=float))
    return CAM.normalize(uv)


def reading(ctl: VisualHomingController, pose) -> tuple[float, float, float]:  # noqa: ANN001
    """(x m, z m, phi rad) read against the virtual target from the noise-free view at
    ``pose``, the sign fixed by cheirality as in the controller."""
    xc, xv, _ = ctl.matched(view(pose), IDS)
    est = ctl.estimator(xc, xv)
    s = state_from_E_cv(est.E, x_c=xc[est.inliers], x_v=xv[est.inliers], alpha_star=ctl.alpha_star)
    rho = s.rho_bar * ctl.scale
    return -rho * math.sin(s.psi), rho * math.cos(s.psi), s.phi


def drive(start, steps: int, noise_px: float = 1.0, seed: int = 3):  # noqa: ANN001, ANN201
    """A controller initialized from noisy matches at ``start``, then driven noise-free for
    ``steps`` frames at 12 Hz; returns (controller, pose)."""
    rng = np.random.default_rng(seed)
    pose = np.array(start, dtype=float)
    x0 = view(pose)
    x0[:, :2] += rng.normal(0.0, noise_px / CAM.fx, (len(x0), 2))
    ctl = VisualHomingController(HomingConfig())
    ctl.initialize(x0, view((0.0, 0.0, 0.0)), IDS)
    for k in range(1, steps + 1):
        cmd = ctl.step((view(pose), IDS), k / 12)
        assert cmd.ok, cmd
        pose = integrate_exact(pose, cmd.v, cmd.omega, 1 / 12)
    return ctl, pose


def test_a_closer_view_rebuilds_the_virtual_target_on_the_new_reading():
    """Formula check: accepted, the new virtual points read (from this view) exactly the
    new E_ct's bearing and heading, here the true ones (noise-free), at the distance this
    frame read; E_ct0's error (1 px on the first matches) is gone from the reading."""
    start = SCENE.starts[2]  # (3, -8, 40 deg)
    ctl, pose = drive(start, 600)
    ctl.step((view(pose), IDS), 601 / 12)  # the reading of this very view
    rho_read = ctl.estimate.prev.rho_bar * ctl.scale
    x0, z0, phi0 = reading(ctl, pose)
    rep = ctl.refine_target(view(pose), IDS)
    assert rep.accepted and rep.reason == "", rep
    assert rep.n_inliers == rep.n_matches == len(IDS)  # noise-free: every match
    assert rep.n_virtual == len(ctl.virtual_ids) >= 0.8 * len(IDS)
    assert rep.lateral_m <= rep.lateral_bound_m and abs(rep.d_phi) <= rep.phi_bound
    x1, z1, phi1 = reading(ctl, pose)
    assert math.atan2(-x1, z1) == pytest.approx(math.atan2(-pose[0], pose[1]), abs=1e-9)
    assert phi1 == pytest.approx(pose[2], abs=1e-9)
    assert math.hypot(x1, z1) == pytest.approx(rho_read, rel=1e-9)
    # measured: heading error 0.004 -> 0 deg, position error 6.95 -> 4.83 mm at 2.17 m (what
    # is left is the distance this frame read, the scale's error)
    err0, err1 = math.hypot(x0 - pose[0], z0 - pose[1]), math.hypot(x1 - pose[0], z1 - pose[1])
    assert abs(math.remainder(phi0 - pose[2], math.tau)) > 1e-5 and err1 < err0
    # the controller goes on from it without a jump
    cmd = ctl.step((view(pose), IDS), 602 / 12)
    assert cmd.ok and abs(cmd.phi - pose[2]) < math.radians(0.2)


def test_a_view_that_contradicts_the_filter_is_refused():
    ctl, pose = drive(SCENE.starts[2], 600)
    vids, vpts = ctl.virtual_ids.copy(), ctl.geometry.virtual_points.copy()
    elsewhere = pose + np.array([0.6, 0.0, math.radians(3.0)])  # not where the filter is
    rep = ctl.refine_target(view(elsewhere), IDS)
    assert not rep.accepted and rep.reason.startswith("E_ct disagrees with the filter"), rep
    assert np.array_equal(ctl.virtual_ids, vids) and np.array_equal(
        ctl.geometry.virtual_points, vpts
    )


def test_no_baseline_and_too_few_matches_are_refused():
    ctl, _ = drive(SCENE.starts[2], 60)
    at_target = ctl.refine_target(view((0.0, 0.0, 0.0)), IDS)
    assert not at_target.accepted and "parallax" in at_target.reason
    few = ctl.refine_target(view((0.5, -2.0, 0.1))[:20], IDS[:20])
    assert not few.accepted and few.reason.startswith("20 target matches")
    fresh = VisualHomingController(HomingConfig())
    assert not fresh.refine_target(view((0.5, -2.0, 0.1)), IDS).accepted


@pytest.mark.parametrize("bad", [{"x_c": np.full((150, 2), np.nan)}, {"ids": np.zeros(150)}])
def test_malformed_input_is_named(bad):
    from epihome.errors import InvalidParameterError

    ctl, pose = drive(SCENE.starts[2], 24)
    args = {"x_c": view(pose), "ids": IDS, **bad}
    with pytest.raises(InvalidParameterError):
        ctl.refine_target(args["x_c"], args["ids"])


def test_the_image_loop_refines_its_virtual_target_on_the_way(world):
    """ImageConfig.refine_target: the rendered room from (3, -8, 40 deg), 4x the gains; the
    virtual target is rebuilt as the robot closes in, the tracks kept all have a virtual
    point, and the run still arrives."""
    from epihome.pipeline.image_homing import ImageConfig, ImageHomingController
    from epihome.sim.image_loop import simulate_images
    from epihome.sim.truth import SimConfig

    homing = HomingConfig(gains=FAST)
    with ImageHomingController(world.camera, homing, ImageConfig(refine_target=True)) as ctl:
        run = simulate_images(
            np.array([3.0, -8.0, math.radians(40.0)]), world, sim=SimConfig(duration=120),
            controller=ctl,
        )  # fmt: skip
        assert run.n_refinements >= 1 and run.summary()["target_refinements"] >= 1
        # every track has a target position (the target view reads the ones without a virtual
        # point; E_cv the others)
        assert np.isin(ctl.tracks.ids, ctl.core.target_ids).all()
    tr = run.trajectory
    assert tr.stop_reason in ("arrived", "converged"), tr.stop_reason
    assert math.hypot(*tr.pose[-1, :2]) < 0.05 and abs(math.degrees(tr.pose[-1, 2])) < 2.0


def test_terminal_radius_sets_the_terminal_phase_apart_from_the_floor():
    from epihome.errors import InvalidParameterError

    floor_only = VisualHomingController(HomingConfig(position_floor_m=0.01))
    apart = VisualHomingController(HomingConfig(position_floor_m=0.01, terminal_radius_m=0.002))
    assert floor_only.modes.terminal.min_radius_m == 0.01
    assert apart.modes.terminal.min_radius_m == 0.002
    assert apart.filter.min_sigma_m == 0.01  # the filter keeps the floor
    assert VisualHomingController(HomingConfig()).modes.terminal.min_radius_m == 5e-4
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(InvalidParameterError, match="terminal_radius_m"):
            HomingConfig(terminal_radius_m=bad)
    from epihome.pipeline.image_homing import ImageConfig

    with pytest.raises(InvalidParameterError, match="refine_ratio"):
        ImageConfig(refine_ratio=1.5)
    for bad in ({"reanchor_every_s": 0.0}, {"reanchor_every_s": "2"},
                {"reanchor_every_s": True}, {"reanchor_max_px": -1.0}):  # fmt: skip
        with pytest.raises(InvalidParameterError, match="reanchor"):
            ImageConfig(**bad)
    assert ImageConfig(reanchor_every_s=None).reanchor_every_s is None


def _track_errors_px(world, ctl, pose) -> np.ndarray:  # noqa: ANN001
    """Each live track against where its target feature's scene point truly projects at
    ``pose`` (the point from the target view's rendered depth)."""
    from epihome.perception.camera import camera_rotation

    cam = world.camera
    uv_t = ctl.target_features.uv[ctl.tracks.ids]
    depth = world.render_depth(np.zeros(3))
    d = depth[np.round(uv_t[:, 1]).astype(int), np.round(uv_t[:, 0]).astype(int)]
    P = (cam.normalize(uv_t) * d[:, None]) @ camera_rotation(0.0).T  # the target at the origin
    uv_true, _ = cam.project_pose(P, pose)
    return np.linalg.norm(ctl.tracks.uv - uv_true, axis=1)


def test_reanchoring_keeps_the_tracks_on_their_target_features(world):
    """ImageConfig.reanchor_every_s: after 30 s from (3, -8, 40 deg) the tracks sit closer to
    where their target features truly are than LK alone leaves them (drift)."""
    from epihome.pipeline.image_homing import ImageConfig, ImageHomingController
    from epihome.sim.image_loop import simulate_images
    from epihome.sim.truth import SimConfig

    homing = HomingConfig(gains=FAST)
    medians = {}
    for every in (None, 2.0):
        # LK alone: no re-anchoring, and no tracking by detection (it re-anchors too)
        redetect = None if every is None else ImageConfig().redetect_every_s
        image = ImageConfig(reanchor_every_s=every, redetect_every_s=redetect)
        with ImageHomingController(world.camera, homing, image) as ctl:
            run = simulate_images(
                np.array([3.0, -8.0, math.radians(40.0)]), world,
                sim=SimConfig(duration=30), controller=ctl,
            )  # fmt: skip
            err = _track_errors_px(world, ctl, run.trajectory.pose[-1])
            medians[every] = float(np.median(err))
            if every is None:
                assert ctl.n_reanchored_total == 0 and ctl.homing_config.position_floor_m == 0.01
            else:
                assert run.n_reanchored > 0 and ctl.homing_config.position_floor_m == 0.003
    # measured: median 0.13 px re-anchored against 0.76 px with LK alone
    assert medians[2.0] < 0.5 * medians[None] and medians[2.0] < 0.3, medians
