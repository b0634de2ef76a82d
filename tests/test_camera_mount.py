"""Camera mounting (pitch, roll): the rotation's conventions against known geometry, the
derotated rays, the cameras built from others, and bad input."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from epihome.errors import InvalidParameterError
from epihome.perception.camera import Mount, PinholeCamera, camera_rotation, mount_rotation
from epihome.perception.lens import Distortion


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


def scene(n: int = 60, seed: int = 0) -> np.ndarray:
    """Points 2-8 m ahead of the origin, 1.5 m either side, 0.5 m below to 2 m above."""
    rng = np.random.default_rng(seed)
    return np.column_stack(
        [rng.uniform(-1.5, 1.5, n), rng.uniform(-2.0, 0.5, n), rng.uniform(2.0, 8.0, n)]
    )


def test_mount_rotation_is_the_ros_base_link_to_optical_rotation() -> None:
    # ROS: base_link x forward, y left, z up; R_rpy = Rz(yaw) Ry(pitch) Rx(roll) (REP 103);
    # optical frame x right (-y_base), y down (-z_base), z forward (x_base): the swap S
    S = np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])  # columns: optical axes in base_link
    pitch, roll = math.radians(6.0), math.radians(-2.5)
    R_rpy = rot_y(pitch) @ rot_x(roll)
    expected = S.T @ R_rpy @ S  # camera axes in the level (optical-at-zero) frame
    np.testing.assert_allclose(Mount(6.0, -2.5).R, expected, atol=1e-15)
    R = Mount(6.0, -2.5).R
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-15)
    assert np.linalg.det(R) == pytest.approx(1.0)
    # pitched down: the optical axis points down (+y, the level frame's y is down) and forward
    np.testing.assert_allclose(Mount(10.0).R[:, 2], [0, math.sin(0.17453292519943295),
                                                    math.cos(0.17453292519943295)])  # fmt: skip
    np.testing.assert_array_equal(Mount().R, np.eye(3))
    assert mount_rotation([1.0, 2.0], [0.0, 3.0]).shape == (2, 3, 3)


@pytest.mark.parametrize("pitch_deg", [5.0, 10.0, -8.0])
def test_pitched_camera_sees_the_horizon_and_the_floor_where_trigonometry_says(pitch_deg):
    cam = PinholeCamera.reference().with_mount(Mount(pitch_deg))
    p = math.radians(pitch_deg)
    h = 0.5  # the floor 0.5 m below the camera (the level frame's y is down)
    d = np.array([1.0, 2.0, 5.0])
    floor = np.column_stack([0 * d, h + 0 * d, d])
    horizon = np.array([[0.0, 0.0, 1e9]])
    uv, depth = cam.project(np.vstack([floor, horizon]), np.zeros(3), 0.0)
    np.testing.assert_allclose(uv[:, 0], 0.0, atol=1e-9)  # straight ahead: on the centre column
    np.testing.assert_allclose(uv[:3, 1], 480.0 * np.tan(np.arctan(h / d) - p), atol=1e-9)
    # the horizon above the centre by fy tan(pitch) when pitched down (below when up)
    assert uv[3, 1] == pytest.approx(-480.0 * math.tan(p), abs=1e-6)
    # the floor point on the optical axis images at the centre; the depth is the camera's
    uv0, d0 = cam.project([[0.0, h, h / math.tan(abs(p))]], np.zeros(3), 0.0)
    if pitch_deg > 0:
        np.testing.assert_allclose(uv0, [[0.0, 0.0]], atol=1e-9)
        assert d0[0] == pytest.approx(h / math.sin(p))


def test_positive_roll_puts_the_right_side_down_so_the_scene_turns_anticlockwise() -> None:
    cam = PinholeCamera.reference().with_mount(Mount(0.0, 5.0))
    uv, _ = cam.project([[1.0, 0.0, 1.0], [-1.0, 0.0, 1.0]], np.zeros(3), 0.0)
    r = math.radians(5.0)
    # a level point 45 deg right: X = R_z(-roll) (1, 0, 1) = (cos r, -sin r, 1)
    np.testing.assert_allclose(uv[0], [640 * math.cos(r), -480 * math.sin(r)], atol=1e-9)
    assert uv[0, 1] < 0 < uv[1, 1]  # the right side of the scene up, the left down


@pytest.mark.parametrize("mount", [Mount(6.0), Mount(10.0, 2.0), Mount(-4.0, -3.0)])
def test_derotated_rays_of_a_scene_are_the_level_cameras(mount):
    level = PinholeCamera.reference()
    tilted = level.with_mount(mount)
    P = scene()
    for position, phi in ((np.zeros(3), 0.0), (np.array([0.4, 0.0, -1.0]), 0.3)):
        uv_l, _ = level.project(P, position, phi)
        uv_t, d_t = tilted.project(P, position, phi)
        assert np.abs(uv_t - uv_l).max() > 10.0  # the tilt moves the pixels
        np.testing.assert_allclose(tilted.normalize(uv_t), level.normalize(uv_l), atol=1e-12)
        np.testing.assert_allclose(tilted.denormalize(tilted.normalize(uv_t)), uv_t, atol=1e-9)
        # depth along the tilted axis: X_z of R^T R_wc^T (P - C)
        X = (P - position) @ camera_rotation(phi) @ mount.R
        np.testing.assert_allclose(d_t, X[:, 2], atol=1e-12)


def test_derotation_with_a_lens_undistorts_first() -> None:
    lens = Distortion("plumb_bob", (0.05, -0.1, 0.0, 0.0, 0.0))
    level = PinholeCamera.from_intrinsics(
        525, 525, 319.5, 239.5, 640, 480, origin_px=(0, 0), distortion=lens
    )
    tilted = level.with_mount(Mount(8.0, 1.0))
    P = scene(seed=3)
    uv_t, _ = tilted.project(P, np.zeros(3), 0.0)
    ok = tilted.in_image(uv_t)
    uv_l, _ = level.project(P, np.zeros(3), 0.0)
    np.testing.assert_allclose(tilted.normalize(uv_t[ok]), level.normalize(uv_l[ok]), atol=1e-9)
    assert tilted.check_plausible() is tilted  # the lens checks run on the sensor itself


def test_a_ray_behind_the_level_camera_is_nan_not_a_crash() -> None:
    # pitched down 80 deg with a 90 deg lens: the bottom rows look 125 deg down, backwards
    cam = PinholeCamera.from_intrinsics(320, 240, 319.5, 239.5, 640, 480, origin_px=(0, 0))
    cam = cam.with_mount(Mount(80.0))
    uv = np.array([[319.5, 0.0], [319.5, 239.5], [319.5, 479.0], [10.0, 470.0]])
    x = cam.normalize(uv)
    assert np.isfinite(x[:2]).all() and np.isnan(x[2:]).all()
    ok = np.isfinite(x).all(axis=1)
    np.testing.assert_allclose(cam.denormalize(x[ok]), uv[ok], atol=1e-9)
    # a level point behind the tilted camera: no pixel
    assert np.isnan(cam.denormalize(np.array([[0.0, -20.0, 1.0]]))).all()


def test_no_mount_and_a_level_mount_are_bit_identical_to_the_plain_camera() -> None:
    plain = PinholeCamera.from_intrinsics(500, 480, 12.0, -7.0, 640, 480, skew=1.0)
    uv = np.random.default_rng(1).uniform(-300, 300, (50, 2))
    P = scene(seed=2)
    for cam in (plain.with_mount(None), plain.with_mount(Mount())):
        np.testing.assert_array_equal(cam.normalize(uv), plain.normalize(uv))
        np.testing.assert_array_equal(cam.denormalize(plain.normalize(uv)), plain.denormalize(
            plain.normalize(uv)))  # fmt: skip
        for a, b in zip(cam.project(P, np.zeros(3), 0.2), plain.project(P, np.zeros(3), 0.2),
                        strict=True):  # fmt: skip
            np.testing.assert_array_equal(a, b)


def test_every_camera_built_from_another_keeps_the_mount() -> None:
    m = Mount(6.0, 1.5)
    cams = {
        "from_focal_mm": PinholeCamera.from_focal_mm(
            6.0, 100.0, 80.0, width=640, height=480, mount=m
        ),
        "from_intrinsics": PinholeCamera.from_intrinsics(600, 480, 0, 0, 640, 480, mount=m),
        "from_camera_info": PinholeCamera.from_camera_info(
            [320, 0, 319.5, 0, 240, 239.5, 0, 0, 1], [], "", 640, 480, mount=m
        ),
    }
    base = cams["from_focal_mm"]
    cams["with_errors"] = base.with_errors(focal_mm=4.0, x0=3.0, y0=-2.0)
    cams["replace"] = dataclasses.replace(base, distortion=Distortion("plumb_bob", (0.01,) * 5))
    for name, cam in cams.items():
        assert cam.mount == m, name
    assert "pitch 6 deg" in repr(base)
    assert base.with_mount(None).mount is None


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        ({"pitch_deg": 90.0}, "pitch_deg must be a number (deg) > -90 and < 90, got 90"),
        ({"pitch_deg": -95.0}, "pitch_deg"),
        ({"pitch_deg": math.nan}, "got nan"),
        ({"roll_deg": math.inf}, "roll_deg"),
        ({"roll_deg": "2"}, "the text '2'"),
        ({"pitch_deg": True}, "a boolean"),
    ],
)
def test_bad_mount_angles_are_refused_by_name(kwargs, words):
    with pytest.raises(InvalidParameterError, match="e.g. 6") as exc:
        Mount(**kwargs)
    assert words in str(exc.value)


def test_a_camera_refuses_a_mount_that_is_not_a_mount() -> None:
    with pytest.raises(InvalidParameterError, match=r"Mount\(pitch_deg=6.0"):
        PinholeCamera.reference().with_mount((6.0, 0.0))  # type: ignore[arg-type]
    with pytest.raises(InvalidParameterError, match="mount must be"):
        PinholeCamera(np.eye(3), 10, 10, mount=6.0)  # type: ignore[arg-type]
