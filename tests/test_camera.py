"""Pinhole camera: intrinsics, projection against hand-computed points, visibility, noise."""

from __future__ import annotations

import numpy as np
import pytest

from epihome.errors import InvalidParameterError
from epihome.perception.camera import PinholeCamera, as_generator, camera_rotation


def test_reference_camera_matches_method_section_5() -> None:
    cam = PinholeCamera.reference()
    np.testing.assert_allclose(cam.K, [[640.0, 0.0, 0.0], [0.0, 480.0, 0.0], [0.0, 0.0, 1.0]])
    assert cam.focal_mm == 6.0
    np.testing.assert_allclose(cam.px_per_mm, (640.0 / 6.0, 80.0))
    assert cam.size == (640.0, 480.0)
    assert cam.bounds_px == (-320.0, 320.0, -240.0, 240.0)
    assert (cam.fx, cam.fy, cam.cx, cam.cy, cam.skew) == (640.0, 480.0, 0.0, 0.0, 0.0)


def test_constructors_agree_and_K_inv_is_the_inverse() -> None:
    f, mx, my, s, x0, y0 = 4.5, 150.0, 140.0, 2.0, 12.0, -7.0
    a = PinholeCamera.from_focal_mm(f, mx, my, s, x0, y0, width=800, height=600)
    b = PinholeCamera.from_intrinsics(f * mx, f * my, x0, y0, 800, 600, skew=s)
    K = np.array([[f * mx, s, x0], [0.0, f * my, y0], [0.0, 0.0, 1.0]])
    c = PinholeCamera(K, 800, 600)
    np.testing.assert_allclose(a.K, K, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.K, K, rtol=0, atol=1e-12)
    np.testing.assert_allclose(c.K, K, rtol=0, atol=0)
    np.testing.assert_allclose(a.K @ a.K_inv, np.eye(3), atol=1e-15)
    np.testing.assert_allclose(a.K_inv, np.linalg.inv(K), rtol=1e-12, atol=1e-15)
    assert b.focal_mm is None and b.px_per_mm is None
    with pytest.raises(ValueError):
        a.K[0, 0] = 1.0  # read-only


def test_camera_rotation_is_the_method_orientation() -> None:
    phi = np.array([0.0, 0.3, -1.2, np.pi / 2, 3.0])
    R = camera_rotation(phi)
    assert R.shape == (5, 3, 3)
    np.testing.assert_allclose(
        R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=1e-15
    )
    np.testing.assert_allclose(np.linalg.det(R), 1.0)
    # optical axis = third column = (-sin phi, 0, cos phi)
    np.testing.assert_allclose(
        R[:, :, 2], np.column_stack([-np.sin(phi), 0 * phi, np.cos(phi)]), atol=1e-15
    )
    c, s = np.cos(0.7), np.sin(0.7)
    np.testing.assert_allclose(camera_rotation(0.7), [[c, 0, -s], [0, 1, 0], [s, 0, c]])


def test_project_hand_computed_points() -> None:
    cam = PinholeCamera.reference()
    # Camera at the origin, heading 0: u = 640 x/z, v = 480 y/z.
    uv, d = cam.project([[1.0, 2.0, 4.0], [0.0, 0.0, 2.0]], np.zeros(3), 0.0)
    np.testing.assert_allclose(uv, [[160.0, 240.0], [0.0, 0.0]], atol=1e-12)
    np.testing.assert_allclose(d, [4.0, 2.0])
    # Camera at (1, 0, -1), heading pi/2: axes x=(0,0,1), y=(0,1,0), z=(-1,0,0).
    # P - C = (-4, 1, 2) -> camera coordinates (2, 1, 4).
    uv, d = cam.project([[-3.0, 1.0, 1.0]], [1.0, 0.0, -1.0], np.pi / 2)
    np.testing.assert_allclose(uv, [[320.0, 120.0]], atol=1e-12)
    np.testing.assert_allclose(d, [4.0], atol=1e-12)
    # The same through a robot pose (x, z, phi).
    uv2, d2 = cam.project_pose([[-3.0, 1.0, 1.0]], [1.0, -1.0, np.pi / 2])
    np.testing.assert_allclose(uv2, uv, atol=1e-12)
    # Virtual view at height Y = 2: P = (1, 3, 5) -> camera coords (1, 1, 5).
    uv, d = cam.project([[1.0, 3.0, 5.0]], [0.0, 2.0, 0.0], 0.0)
    np.testing.assert_allclose(uv, [[128.0, 96.0]], atol=1e-12)
    # Skew and principal point: u = fx x + s y + cx, v = fy y + cy with (x, y) = (0.25, 0.5).
    sk = PinholeCamera.from_intrinsics(500.0, 400.0, 10.0, -20.0, 640, 480, skew=3.0)
    uv, _ = sk.project([[1.0, 2.0, 4.0]], np.zeros(3), 0.0)
    np.testing.assert_allclose(uv, [[500 * 0.25 + 3.0 * 0.5 + 10.0, 400 * 0.5 - 20.0]])


def test_normalize_gives_camera_rays_and_round_trips() -> None:
    rng = np.random.default_rng(3)
    cam = PinholeCamera.from_intrinsics(612.0, 587.0, 8.0, -5.0, 800, 600, skew=1.5)
    P = rng.uniform([-3, -2, 2], [3, 2, 9], (50, 3))
    C, phi = np.array([0.4, 0.0, -1.0]), 0.35
    uv, d = cam.project(P, C, phi)
    x = cam.normalize(uv)
    X = (P - C) @ camera_rotation(phi)
    np.testing.assert_allclose(x, X / X[:, 2:3], atol=1e-12)
    np.testing.assert_allclose(d, X[:, 2], atol=1e-12)
    np.testing.assert_allclose(cam.denormalize(x), uv, atol=1e-9)
    np.testing.assert_allclose(cam.denormalize(x[:, :2]), uv, atol=1e-9)
    np.testing.assert_allclose(cam.denormalize(3.5 * x), uv, atol=1e-9)  # homogeneous scale


def test_visible_behind_and_outside_the_image() -> None:
    cam = PinholeCamera.reference()
    P = np.array(
        [
            [0.0, 0.0, 5.0],  # centre: visible
            [0.0, 0.0, -5.0],  # behind: never visible
            [10.0, 0.0, 5.0],  # u = 1280: outside the image
            [-2.5, 0.0, 5.0],  # u = -320: on the closed left edge
            [2.5, 0.0, 5.0],  # u = +320: on the open right edge
            [0.0, 2.5, 5.0],  # v = 240: open bottom edge
        ]
    )
    uv, d = cam.project(P, np.zeros(3), 0.0)
    np.testing.assert_array_equal(
        cam.visible(uv, d, "unbounded"), [True, False, True, True, True, True]
    )
    np.testing.assert_array_equal(
        cam.visible(uv, d, "image"), [True, False, False, True, False, False]
    )
    assert not cam.visible(uv, d)[1]
    with pytest.raises(InvalidParameterError, match="fov"):
        cam.visible(uv, d, "wide")  # type: ignore[arg-type]
    # depth exactly 0 gives NaN pixels, not visible
    uv0, d0 = cam.project([[1.0, 0.0, 0.0]], np.zeros(3), 0.0)
    assert np.all(np.isnan(uv0)) and not cam.visible(uv0, d0)[0]


def test_corner_origin_bounds() -> None:
    cam = PinholeCamera.from_intrinsics(700, 700, 400, 300, 800, 600, origin_px=(0.0, 0.0))
    assert cam.bounds_px == (0.0, 800.0, 0.0, 600.0)
    np.testing.assert_array_equal(
        cam.in_image([[0, 0], [799.9, 599.9], [800, 10], [-1, 5]]), [True, True, False, False]
    )


def test_noise_is_seeded_reproducible_and_has_the_right_spread() -> None:
    cam = PinholeCamera.reference()
    uv = np.zeros((20000, 2))
    a = cam.add_noise(uv, 0.5, 7)
    b = cam.add_noise(uv, 0.5, np.random.default_rng(7))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, cam.add_noise(uv, 0.5, 8))
    assert abs(np.std(a) - 0.5) < 0.01 and abs(np.mean(a)) < 0.01
    np.testing.assert_array_equal(cam.add_noise(uv[:5], 0.0, 1), uv[:5])
    with pytest.raises(InvalidParameterError, match="sigma_px"):
        cam.add_noise(uv, -1.0, 0)
    with pytest.raises(InvalidParameterError, match="rng"):
        cam.add_noise(uv, 1.0, None)  # type: ignore[arg-type]


@pytest.mark.parametrize("fraction", [0.0, 0.1, 0.25, 0.333, 1.0])
def test_outliers_exact_fraction_inside_image_reproducible(fraction: float) -> None:
    cam = PinholeCamera.reference()
    rng = np.random.default_rng(0)
    uv = rng.uniform(-100, 100, (101, 2))
    out, mask = cam.add_outliers(uv, fraction, 11)
    out2, mask2 = cam.add_outliers(uv, fraction, np.random.default_rng(11))
    np.testing.assert_array_equal(out, out2)
    np.testing.assert_array_equal(mask, mask2)
    assert mask.sum() == round(fraction * 101)
    np.testing.assert_array_equal(out[~mask], uv[~mask])
    assert np.all(out[mask] != uv[mask])
    assert np.all(cam.in_image(out[mask]))


def test_with_errors_keeps_the_pixel_density() -> None:
    cam = PinholeCamera.reference()
    wrong = cam.with_errors(focal_mm=3.0, x0=10.0, y0=-10.0)
    np.testing.assert_allclose(wrong.K, [[320.0, 0.0, 10.0], [0.0, 240.0, -10.0], [0, 0, 1]])
    assert wrong.focal_mm == 3.0
    np.testing.assert_allclose(wrong.px_per_mm, cam.px_per_mm)
    assert wrong.bounds_px == cam.bounds_px
    np.testing.assert_allclose(cam.with_errors(focal_mm=9.0).K[:2, :2], [[960, 0], [0, 720]])
    np.testing.assert_allclose(cam.K[0, 0], 640.0)  # the original is unchanged
    np.testing.assert_allclose(cam.with_errors(y0=4.0).K[:, 2], [0.0, 4.0, 1.0])
    no_f = PinholeCamera.from_intrinsics(640, 480, 0, 0, 640, 480)
    with pytest.raises(InvalidParameterError, match="focal"):
        no_f.with_errors(focal_mm=5.0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"focal_mm": 0.0}, "focal_mm"),
        ({"focal_mm": float("nan")}, "focal_mm"),
        ({"px_per_mm_x": -1.0}, "px_per_mm_x"),
        ({"width": 0.0}, "width"),
        ({"height": float("inf")}, "height"),
        ({"x0": float("nan")}, "x0"),
    ],
)
def test_invalid_parameters_name_the_value(kwargs: dict, match: str) -> None:
    args = {"focal_mm": 6.0, "px_per_mm_x": 100.0, "px_per_mm_y": 80.0, "width": 640, "height": 480}
    args.update(kwargs)
    with pytest.raises(InvalidParameterError, match=match):
        PinholeCamera.from_focal_mm(**args)


def test_invalid_K_and_rng() -> None:
    with pytest.raises(InvalidParameterError, match="upper triangular"):
        PinholeCamera(np.array([[600, 0, 0], [1, 600, 0], [0, 0, 1.0]]), 640, 480)
    with pytest.raises(InvalidParameterError, match="fx"):
        PinholeCamera(np.diag([-600.0, 600.0, 1.0]), 640, 480)
    with pytest.raises(InvalidParameterError, match="3 x 3"):
        PinholeCamera(np.eye(2), 640, 480)
    with pytest.raises(InvalidParameterError, match="fy"):
        PinholeCamera.from_intrinsics(600, 0.0, 0, 0, 640, 480)
    with pytest.raises(InvalidParameterError, match="seed"):
        as_generator(-3)
    with pytest.raises(InvalidParameterError, match="fraction"):
        PinholeCamera.reference().add_outliers(np.zeros((3, 2)), 1.5, 0)
    with pytest.raises(InvalidParameterError, match="position"):
        PinholeCamera.reference().project(np.ones((2, 3)), [0.0, 0.0], 0.0)
