"""The homography-based baseline: the plane's homography from known poses, its decomposition
into the state, and the controller in the points loop (epihome.state.homography,
epihome.pipeline.homography)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from epihome.errors import InvalidParameterError, StateEstimationError, UndefinedControllerError
from epihome.estimation import fit_homography
from epihome.perception.camera import PinholeCamera, camera_rotation
from epihome.perception.scene import PLANE_DISTANCE_M, planar_scene, reference_scene
from epihome.pipeline.config import HomingConfig
from epihome.pipeline.controller import Controller
from epihome.pipeline.homography import HomographyServoController, InnovationSigma
from epihome.robot.kinematics import integrate_exact
from epihome.sim.truth import SimConfig
from epihome.sim.vision import VisionConfig, simulate_vision
from epihome.state.homography import (
    homography_candidates,
    planar_homography,
    state_from_homography,
)

WALL = planar_scene(0).points  # z = 8 m, normal (0, 0, 1)


def views(pose, points=WALL):
    """Normalized target and current points of world points seen from the target and from a
    camera at ``pose`` (docs/method.md section 1: X = R_wc^T (P - C))."""
    x, z, phi = pose
    X_c = (points - np.array([x, 0.0, z])) @ camera_rotation(phi)
    return points / points[:, 2:], X_c / X_c[:, 2:]


def random_poses(n, seed=0):
    rng = np.random.default_rng(seed)
    return np.column_stack(
        [rng.uniform(-4, 4, n), rng.uniform(-10, 3, n), rng.uniform(-0.9, 0.9, n)]
    )


def test_the_plane_homography_maps_the_target_points_onto_the_current_ones():
    for pose in random_poses(50):
        x_t, x_c = views(pose)
        H = planar_homography(pose, (0, 0, 1), PLANE_DISTANCE_M)
        mapped = x_t @ H.T
        np.testing.assert_allclose(mapped / mapped[:, 2:], x_c, atol=1e-12)
        # middle singular value 1: the scale the decomposition reads t / d at
        assert np.linalg.svd(H, compute_uv=False)[1] == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("scale", [0.3, 1.0, 2.5])
def test_the_state_is_the_pose_for_any_positive_scale_of_H(scale):
    for pose in random_poses(50, seed=1):
        x_t, _ = views(pose)
        st = state_from_homography(scale * planar_homography(pose, (0, 0, 1), 8.0), x_t, 8.0)
        np.testing.assert_allclose(st.position, pose[:2], atol=1e-9)
        assert st.phi == pytest.approx(pose[2], abs=1e-12)
        assert st.rho == pytest.approx(math.hypot(*pose[:2]), abs=1e-9)
        assert st.psi == pytest.approx(math.atan2(-pose[0], pose[1]), abs=1e-9)
        np.testing.assert_allclose(st.normal, [0, 0, 1], atol=1e-9)


@pytest.mark.parametrize("pose", [(1e-3, -2e-3, 0.01), (0.0, -0.019, 3e-4), (0.0, 0.0, 0.2)])
def test_near_the_goal_the_known_normal_gives_the_motion(pose):
    """cv2's decomposition calls an H this close to a rotation a pure rotation (t = 0) or
    returns NaN (two singular values equal to rounding); the known normal still reads it."""
    x_t, _ = views(pose)
    st = state_from_homography(planar_homography(pose, (0, 0, 1), 8.0), x_t, 8.0)
    np.testing.assert_allclose(st.position, pose[:2], atol=1e-9)
    assert st.phi == pytest.approx(pose[2], abs=1e-12)


def test_two_candidates_are_visible_and_the_normal_splits_them():
    pose = (3.0, -8.0, 0.7)
    x_t, _ = views(pose)
    H = planar_homography(pose, (0, 0, 1), 8.0)
    cands = homography_candidates(H, x_t)
    assert len(cands) == 2  # both a planar motion, so only the plane's normal tells them apart
    (spurious,) = [n for _, _, n in cands if n @ [0, 0, 1] < 0.99]
    wrong = state_from_homography(H, x_t, 8.0, normal_ref=spurious)
    assert np.linalg.norm(wrong.position - pose[:2]) > 1.0
    assert np.linalg.norm(state_from_homography(H, x_t, 8.0).position - pose[:2]) < 1e-9


def test_a_tilted_plane_and_its_distance():
    normal = np.array([0.3, 0.2, 1.0]) / np.linalg.norm([0.3, 0.2, 1.0])
    rng = np.random.default_rng(3)
    # points on n^T P = 6: a lattice of the plane
    u = np.cross(normal, [0, 1, 0])
    u /= np.linalg.norm(u)
    w = np.cross(normal, u)
    pts = 6.0 * normal + rng.uniform(-4, 4, (80, 1)) * u + rng.uniform(-2, 2, (80, 1)) * w
    pose = (-1.5, -5.0, -0.4)
    x_t, x_c = views(pose, pts)
    H = planar_homography(pose, normal, 6.0)
    mapped = x_t @ H.T
    np.testing.assert_allclose(mapped / mapped[:, 2:], x_c, atol=1e-12)
    st = state_from_homography(H, x_t, 6.0, normal_ref=normal)
    np.testing.assert_allclose(st.position, pose[:2], atol=1e-9)
    # in units of d without a metric distance
    st1 = state_from_homography(H, x_t, normal_ref=normal)
    np.testing.assert_allclose(st1.position, np.array(pose[:2]) / 6.0, atol=1e-9)


def test_bad_inputs_name_the_value():
    x_t, _ = views((1.0, -5.0, 0.1))
    H = planar_homography((1.0, -5.0, 0.1), (0, 0, 1), 8.0)
    with pytest.raises(InvalidParameterError, match="d_m"):
        state_from_homography(H, x_t, d_m=-1.0)
    with pytest.raises(InvalidParameterError, match="normal_ref"):
        state_from_homography(H, x_t, normal_ref=(0, 0, 0))
    with pytest.raises(InvalidParameterError, match="H must be"):
        homography_candidates(np.full((3, 3), np.nan), x_t)
    # a reflection, not a camera motion: every point would map behind the current camera
    with pytest.raises(StateEstimationError, match="in front of both cameras"):
        state_from_homography(np.diag([1.0, 1.0, -1.0]), x_t)


def test_the_robust_homography_keeps_the_plane_and_drops_the_outliers():
    pose = (-2.0, -6.0, -0.5)
    x_t, x_c = views(pose)
    rng = np.random.default_rng(5)
    cam = PinholeCamera.reference()
    f = cam.K[0, 0]
    x_c = x_c.copy()
    x_c[:, :2] += rng.normal(0.0, 0.5 / f, (len(x_c), 2))
    bad = rng.choice(len(x_c), 20, replace=False)
    x_c[bad, :2] += rng.uniform(0.05, 0.1, (20, 2))
    fit = fit_homography(x_t, x_c, 1.5 / f, seed=0)
    assert not fit.inliers[bad].any() and fit.n_inliers >= len(x_c) - 20 - 3
    st = state_from_homography(fit.H, x_t[fit.inliers], PLANE_DISTANCE_M)
    assert np.linalg.norm(st.position - pose[:2]) < 0.05 and abs(st.phi - pose[2]) < 2e-3


def test_the_innovation_sigma_reads_the_measurement_noise():
    rng = np.random.default_rng(0)
    sig = InnovationSigma(window=4000)
    pose, v_w, dt = np.array([-2.0, -6.0, 0.3]), (0.05, 0.01), 0.1
    for k in range(4000):
        pose = integrate_exact(pose, *v_w, dt)
        measured = pose + np.r_[rng.normal(0.0, 3e-3, 2), 0.0]
        s = sig.update(measured, k * dt, v_w)
    assert s == pytest.approx(3e-3, rel=0.05)
    assert InnovationSigma().update(pose, 0.0, v_w) == math.inf  # nothing to go on yet


def run(noise_px, terminal_phase=True, start=(3.0, -8.0, 40.0), horizon_s=450.0, points=WALL):
    cfg = HomingConfig.ours(state_filter=False, terminal_phase=terminal_phase, seed=1,
                            threshold_px=max(1.0, 3 * noise_px))  # fmt: skip
    ctl = HomographyServoController(cfg, plane_distance_m=PLANE_DISTANCE_M)
    s = np.array([start[0], start[1], math.radians(start[2])])
    vision = VisionConfig(camera=PinholeCamera.reference(), noise_px=noise_px, seed=1)
    out = simulate_vision(s, points, cfg, vision, SimConfig(duration=horizon_s),
                          controller=ctl)  # fmt: skip
    return ctl, out.trajectory


def test_without_noise_it_arrives_from_a_published_start_on_the_wall():
    for start in ((-4.0, -6.0, -50.0),):
        ctl, tr = run(0.0, start=start)
        assert isinstance(ctl, Controller)
        assert tr.stop_reason == "converged" and 290 < tr.t[-1] < 320, tr.stop_reason


def test_at_half_a_pixel_the_terminal_phase_ends_it_where_the_law_would_spin():
    ctl, tr = run(0.5)
    m = tr.metrics()
    assert tr.stop_reason == "arrived", tr.stop_reason
    assert m["final_position_error_m"] < 0.01 and m["final_heading_error_deg"] < 0.2
    assert m["cusps"] == 0
    # the same run without the phase: millimetres from the goal, the heading on the noise
    _, tr = run(0.5, terminal_phase=False, horizon_s=330.0)
    m = tr.metrics()
    assert m["final_position_error_m"] < 0.01 and m["final_heading_error_deg"] > 2.0
    assert m["cusps"] > 100


def test_it_is_undefined_without_a_dominant_plane():
    cfg = HomingConfig.ours(state_filter=False, seed=1)
    x_t, x_c = views((-2.0, -10.0, 0.0), reference_scene(0).points)
    ctl = HomographyServoController(cfg, plane_distance_m=8.0)
    with pytest.raises(UndefinedControllerError, match="no dominant plane"):
        ctl.initialize(x_c, x_t, np.arange(len(x_t)))


def test_it_says_what_is_wrong_and_never_raises():
    with pytest.raises(InvalidParameterError, match="plane_distance_m"):
        HomographyServoController(plane_distance_m=0.0)
    with pytest.raises(InvalidParameterError, match="normal"):
        HomographyServoController(normal=(0, 0, np.nan))
    ctl = HomographyServoController(plane_distance_m=8.0)
    assert ctl.step((np.zeros((5, 3)), np.arange(5)), 0.0).status == "not initialized"
    x_t, x_c = views((-2.0, -10.0, 0.0))
    ids = np.arange(len(x_t))
    ctl.initialize(x_c, x_t, ids)
    ok = ctl.step((x_c, ids), 0.1)
    assert ok.status == "ok" and ok.v > 0
    few = ctl.step((x_c[:5], ids[:5]), 0.2)
    assert (few.v, few.omega, few.status) == (0.0, 0.0, "too few correspondences")
    bad = ctl.step((np.full((20, 3), np.nan), ids[:20]), 0.3)
    assert bad.v == 0.0 and bad.omega == 0.0 and bad.status != "ok" and bad.message
    ctl.close()
    assert ctl.closed and ctl.step((x_c, ids), 0.4).status == "closed"
