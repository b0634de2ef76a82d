"""Lens distortion (ROS camera_info / OpenCV models) against OpenCV, and calibration loaders."""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from epihome.errors import InvalidParameterError
from epihome.perception.camera import (
    PinholeCamera,
    load_camera_info_yaml,
    load_opencv_calibration,
)
from epihome.perception.lens import Distortion

W, H = 640, 480
K_PIN = np.array([[520.0, 0.0, 321.3], [0.0, 515.0, 238.7], [0.0, 0.0, 1.0]])
K_FISH = np.array([[280.0, 0.0, 319.6], [0.0, 281.0, 240.2], [0.0, 0.0, 1.0]])
PLUMB_BOB = (-0.25, 0.08, 1.0e-3, -1.2e-3, -0.01)
RATIONAL = (-0.25, 0.08, 1.0e-3, -1.2e-3, -0.01, 0.05, 0.01, 0.002)
RATIONAL_WIDE = (2.5, 0.9, 1.0e-3, -5.0e-4, 0.02, 2.85, 1.6, 0.15)  # typical rational fit
FISHEYE = (0.1, -0.05, 0.01, -0.002)
#: OpenCV iterated to convergence (its default is 5 unconverged fixed-point iterations).
CV_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-13)


def pixel_grid() -> np.ndarray:
    """Every pixel of a 640 x 480 image, (307200, 2), corner origin as ROS / OpenCV."""
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    return np.column_stack([u.ravel(), v.ravel()])


def camera(model: str, D: tuple[float, ...]) -> PinholeCamera:
    K = K_FISH if model == "equidistant" else K_PIN
    return PinholeCamera.from_camera_info(K.reshape(-1), D, model, W, H)


# ------------------------------------------------------------------------------ vs OpenCV
@pytest.mark.parametrize(
    ("model", "D"),
    [
        ("plumb_bob", PLUMB_BOB),
        ("rational_polynomial", RATIONAL),
        ("rational_polynomial", RATIONAL_WIDE),
    ],
)
def test_undistort_full_grid_matches_cv2_undistortPoints(model: str, D: tuple) -> None:
    uv = pixel_grid()
    xn = camera(model, D).normalize(uv)
    assert np.all(np.isfinite(xn)) and np.all(xn[:, 2] == 1.0)
    ref = cv2.undistortPoints(uv.reshape(-1, 1, 2), K_PIN, np.array(D), criteria=CV_CRITERIA)
    err = np.abs(xn[:, :2] - ref.reshape(-1, 2)).max()
    assert err < 1e-12  # measured ~2e-15 (normalized) over the whole image


def test_undistort_full_grid_matches_cv2_fisheye_undistortPoints() -> None:
    uv = pixel_grid()
    xn = camera("equidistant", FISHEYE).normalize(uv)
    assert np.all(np.isfinite(xn))
    ref = cv2.fisheye.undistortPoints(uv.reshape(-1, 1, 2), K_FISH, np.array(FISHEYE))
    err = np.abs(xn[:, :2] - ref.reshape(-1, 2)).max()
    assert err < 1e-12  # measured ~5e-15 (normalized); corners are 57 deg off-axis


def test_opencv_default_undistortPoints_is_not_converged_but_ours_is() -> None:
    """cv2.undistortPoints' default (5 iterations) is ~1e-3 off at the corners: the reason the
    comparison above iterates OpenCV to convergence."""
    uv = np.array([[0.0, 0.0], [639.0, 479.0]])
    cam = camera("plumb_bob", PLUMB_BOB)
    ref5 = cv2.undistortPoints(uv.reshape(-1, 1, 2), K_PIN, np.array(PLUMB_BOB)).reshape(-1, 2)
    assert np.abs(cam.normalize(uv)[:, :2] - ref5).max() > 1e-5
    xd = cam.normalize(uv)[:, :2]
    np.testing.assert_allclose(
        cam.distortion.distort(xd), (uv - K_PIN[:2, 2]) / np.diag(K_PIN)[:2], rtol=0, atol=1e-15
    )


@pytest.mark.parametrize(
    ("model", "D"),
    [
        ("plumb_bob", PLUMB_BOB),
        ("rational_polynomial", RATIONAL),
        ("rational_polynomial", RATIONAL_WIDE),
    ],
)
def test_project_matches_cv2_projectPoints(model: str, D: tuple) -> None:
    rng = np.random.default_rng(1)
    cam = camera(model, D)
    xn = cam.normalize(rng.uniform([0, 0], [W, H], size=(2000, 2)))[:, :2]
    P = np.column_stack([xn, np.ones(len(xn))]) * rng.uniform(0.5, 20.0, size=(len(xn), 1))
    uv, depth = cam.project(P, np.zeros(3), 0.0)  # heading 0: camera frame = world frame
    ref, _ = cv2.projectPoints(P, np.zeros(3), np.zeros(3), K_PIN, np.array(D))
    np.testing.assert_allclose(uv, ref.reshape(-1, 2), rtol=0, atol=1e-9)  # px
    np.testing.assert_allclose(cam.denormalize(P), uv, rtol=0, atol=1e-9)
    np.testing.assert_allclose(depth, P[:, 2])


def test_project_matches_cv2_fisheye_projectPoints() -> None:
    rng = np.random.default_rng(2)
    cam = camera("equidistant", FISHEYE)
    xn = cam.normalize(rng.uniform([0, 0], [W, H], size=(2000, 2)))[:, :2]
    P = np.column_stack([xn, np.ones(len(xn))]) * rng.uniform(0.5, 20.0, size=(len(xn), 1))
    uv, _ = cam.project(P, np.zeros(3), 0.0)
    ref, _ = cv2.fisheye.projectPoints(
        P.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K_FISH, np.array(FISHEYE)
    )
    np.testing.assert_allclose(uv, ref.reshape(-1, 2), rtol=0, atol=1e-9)
    np.testing.assert_allclose(cam.denormalize(xn), uv, rtol=0, atol=1e-9)


@pytest.mark.parametrize(
    ("model", "D"),
    [("plumb_bob", PLUMB_BOB), ("rational_polynomial", RATIONAL), ("equidistant", FISHEYE)],
)
def test_round_trips_over_the_image(model: str, D: tuple) -> None:
    cam = camera(model, D)
    d = cam.distortion
    uv = pixel_grid()[::7]
    xd = (uv - cam.K[:2, 2]) / np.diag(cam.K)[:2]
    xn = d.undistort(xd)
    np.testing.assert_allclose(d.distort(xn), xd, rtol=0, atol=1e-14)
    np.testing.assert_allclose(d.undistort(d.distort(xn)), xn, rtol=0, atol=1e-13)
    np.testing.assert_allclose(cam.denormalize(cam.normalize(uv)), uv, rtol=0, atol=1e-10)
    assert d.in_domain(xn).all()
    # shapes: a single point and (..., 2) batches keep their shape
    assert d.undistort(xd[0]).shape == (2,)
    assert d.distort(xn[:12].reshape(3, 4, 2)).shape == (3, 4, 2)


# ------------------------------------------------------------------------------ identity
def test_none_is_the_identity_and_cameras_without_distortion_are_unchanged() -> None:
    rng = np.random.default_rng(3)
    x = rng.normal(size=(50, 2))
    for d in (Distortion(), Distortion("none"), Distortion("plumb_bob", [0, 0, 0, 0])):
        assert d.is_identity
        assert np.array_equal(d.distort(x), x) and np.array_equal(d.undistort(x), x)
    K = np.array([[600.0, 1.5, 12.0], [0.0, 590.0, -7.0], [0.0, 0.0, 1.0]])
    base = PinholeCamera(K, W, H)
    assert base.distortion is None
    uv = rng.uniform(-320, 320, size=(100, 2))
    P = np.column_stack([rng.normal(size=(100, 2)), rng.uniform(1, 10, 100)])
    # the pre-distortion formulas, bit for bit
    expected_n = np.column_stack([uv, np.ones(100)]) @ base.K_inv.T
    expected_n[:, 2] = 1.0
    assert np.array_equal(base.normalize(uv), expected_n)
    xy = P[:, :2] / P[:, 2:3]
    assert np.array_equal(base.project(P, np.zeros(3), 0.0)[0], xy @ K[:2, :2].T + K[:2, 2])
    for other in (
        PinholeCamera(K, W, H, distortion=Distortion("none")),
        PinholeCamera(K, W, H, distortion=Distortion("rational_polynomial", [0.0] * 8)),
    ):
        assert np.array_equal(other.normalize(uv), base.normalize(uv))
        assert np.array_equal(other.denormalize(P), base.denormalize(P))
        assert np.array_equal(
            other.project(P, np.array([0.1, 0.0, -0.2]), 0.3)[0],
            base.project(P, np.array([0.1, 0.0, -0.2]), 0.3)[0],
        )


def test_camera_keeps_its_distortion_through_constructors() -> None:
    d = Distortion("plumb_bob", PLUMB_BOB)
    cam = PinholeCamera.from_focal_mm(6.0, 100.0, 100.0, width=W, height=H, distortion=d)
    assert cam.with_errors(focal_mm=6.5, x0=3.0).distortion == d
    assert PinholeCamera.from_intrinsics(500, 500, 0, 0, W, H, distortion=d).distortion == d
    assert "plumb_bob" in repr(cam)
    with pytest.raises(InvalidParameterError, match="Distortion"):
        PinholeCamera(np.eye(3), W, H, distortion=PLUMB_BOB)  # type: ignore[arg-type]


# ------------------------------------------------------------------------------ randomized
@settings(max_examples=60, deadline=None)
@given(
    k1=st.floats(-0.5, 0.5),
    k2=st.floats(-0.2, 0.2),
    p1=st.floats(-3e-3, 3e-3),
    p2=st.floats(-3e-3, 3e-3),
    k3=st.floats(-0.05, 0.05),
    rational=st.booleans(),
    k456=st.tuples(st.floats(-0.2, 0.2), st.floats(-0.05, 0.05), st.floats(-0.01, 0.01)),
    seed=st.integers(0, 2**31),
)
def test_radial_tangential_round_trip_random(k1, k2, p1, p2, k3, rational, k456, seed) -> None:
    D = (k1, k2, p1, p2, k3, *k456) if rational else (k1, k2, p1, p2, k3)
    d = Distortion("rational_polynomial" if rational else "plumb_bob", D)
    radius = min(0.9, 0.95 * d.max_radius)
    rng = np.random.default_rng(seed)
    r = radius * np.sqrt(rng.uniform(0, 1, 300))
    a = rng.uniform(0, 2 * np.pi, 300)
    xn = np.column_stack([r * np.cos(a), r * np.sin(a)])
    inside = d.in_domain(xn)
    assume(inside.mean() > 0.5)
    xn = xn[inside]
    back = d.undistort(d.distort(xn))
    assert np.all(np.isfinite(back))
    np.testing.assert_allclose(back, xn, rtol=0, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(
    k=st.tuples(
        st.floats(-0.3, 0.3), st.floats(-0.1, 0.1), st.floats(-0.02, 0.02), st.floats(-4e-3, 4e-3)
    ),
    seed=st.integers(0, 2**31),
)
def test_equidistant_round_trip_random(k, seed) -> None:
    d = Distortion("equidistant", k)
    rng = np.random.default_rng(seed)
    theta = rng.uniform(0, 0.95 * min(1.35, math.atan(d.max_radius)), 300)  # up to ~77 deg off-axis
    a = rng.uniform(0, 2 * np.pi, 300)
    xn = np.tan(theta)[:, None] * np.column_stack([np.cos(a), np.sin(a)])
    back = d.undistort(d.distort(xn))
    assert np.all(np.isfinite(back))
    np.testing.assert_allclose(back, xn, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(d.distort(back), d.distort(xn), rtol=0, atol=1e-14)


def test_equidistant_undistort_near_the_flat_end_of_the_map_converges() -> None:
    # Found by the random round trip above: |xd| = 1.4295 rad lies where d theta_d / d theta is
    # 0.11, close to theta_max (1.4447 rad). Newton from theta = |xd| jumped to 0.0013 rad and
    # back, staying inside the bracket while hardly shrinking it, and 50 iterations ended
    # unconverged (NaN). A step that is not under half the one before the last now bisects.
    d = Distortion("equidistant", (0.24995919, -0.060546875, -0.0100111483, -0.00356777948))
    theta = np.array([1.20226446, 0.3, 1.0, 1.37])
    xn = np.tan(theta)[:, None] * np.column_stack([np.cos(theta), np.sin(theta)])
    back = d.undistort(d.distort(xn))
    np.testing.assert_allclose(back, xn, rtol=1e-12, atol=1e-12)


# ------------------------------------------------------------------------------ domain
def test_points_beyond_the_fold_are_refused() -> None:
    d = Distortion("plumb_bob", (-0.25, 0.0, 0.0, 0.0, 0.0))  # r - 0.25 r^3 folds at r^2 = 4/3
    assert d.max_radius == pytest.approx(math.sqrt(4.0 / 3.0))
    inside, beyond = np.array([[0.9, 0.0]]), np.array([[1.4, 0.0]])
    assert d.in_domain(inside)[0] and not d.in_domain(beyond)[0]
    assert np.isfinite(d.distort(beyond)).all()  # the formula, as OpenCV
    assert np.isnan(d.distort(beyond, strict=True)).all()
    # a distorted radius beyond the fold's maximum (0.770) has no inverse: NaN
    assert np.isnan(d.undistort([[0.8, 0.0], [0.0, -0.78]])).all()
    ok = d.undistort([[0.76, 0.0]])
    assert np.isfinite(ok).all() and d.in_domain(ok)[0]  # the inside root, not the folded one
    cam = PinholeCamera.from_intrinsics(500, 500, 0, 0, W, H, distortion=d)
    uv, depth = cam.project([[1.4, 0.0, 1.0], [0.5, 0.0, 1.0]], np.zeros(3), 0.0)
    assert np.isnan(uv[0]).all() and np.isfinite(uv[1]).all()
    assert not cam.visible(uv, depth)[0]


def test_fisheye_outside_the_hemisphere_and_nan_inputs_are_nan() -> None:
    d = Distortion("fisheye", FISHEYE)
    assert d.model == "equidistant" and d.max_radius == math.inf
    theta_d_max = (math.pi / 2) * (
        1 + sum(k * (math.pi / 2) ** (2 * i + 2) for i, k in enumerate(FISHEYE))
    )
    out = d.undistort([[theta_d_max * 1.01, 0.0], [0.0, 0.0], [np.nan, 0.1], [np.inf, 0.0]])
    assert np.isnan(out[0]).all() and np.array_equal(out[1], [0.0, 0.0])
    assert np.isnan(out[2:]).all()
    assert np.isnan(Distortion("plumb_bob", PLUMB_BOB).undistort([[np.nan, 0.2]])).all()


# ------------------------------------------------------------------------------ validation
@pytest.mark.parametrize(
    ("args", "match"),
    [
        (("kannala", (0.1,)), "unknown distortion model 'kannala'"),
        (("plumb_bob", (0.1, 0.2, 0.3)), "takes 4 or 5 coefficients"),
        (("rational_polynomial", PLUMB_BOB), "takes 8 coefficients"),
        (("equidistant", PLUMB_BOB), "takes 4 coefficients"),
        (("plumb_bob", (0.1, np.nan, 0, 0, 0)), "must be finite"),
        (("equidistant", (0.1, np.inf, 0, 0)), "must be finite"),
        (("none", (0.1,)), "takes no coefficients"),
        (("plumb_bob", "abc"), "sequence of numbers"),
        ((3, ()), "must be a string"),
    ],
)
def test_distortion_validation(args, match: str) -> None:
    with pytest.raises(InvalidParameterError, match=match):
        Distortion(*args)


def test_models_aliases_and_opencv_vectors() -> None:
    assert Distortion("RadTan", [0.1, 0.0, 0.0, 0.0]).coefficients == (0.1, 0, 0, 0, 0)
    assert Distortion(" Plumb_Bob ", PLUMB_BOB).model == "plumb_bob"
    d = Distortion("rational_polynomial", np.array(RATIONAL).reshape(1, -1))
    assert d.params["k6"] == 0.002 and d.opencv_coefficients.shape == (8,)
    assert Distortion("plumb_bob", PLUMB_BOB) == Distortion("plumb_bob", list(PLUMB_BOB))
    assert Distortion.from_opencv(np.array(PLUMB_BOB).reshape(5, 1)).model == "plumb_bob"
    assert Distortion.from_opencv(RATIONAL).model == "rational_polynomial"
    assert Distortion.from_opencv((*RATIONAL, 0, 0, 0, 0, 0, 0)).coefficients == RATIONAL
    assert Distortion.from_opencv([]).model == "none"
    assert Distortion.from_opencv(FISHEYE, "fisheye").model == "equidistant"
    with pytest.raises(InvalidParameterError, match="ambiguous.*model='equidistant'"):
        Distortion.from_opencv(FISHEYE)
    with pytest.raises(InvalidParameterError, match="thin-prism"):
        Distortion.from_opencv((*RATIONAL, 1e-3, 0, 0, 0))
    with pytest.raises(InvalidParameterError, match="got 6"):
        Distortion.from_opencv([0.1] * 6)
    with pytest.raises(InvalidParameterError, match="max_iter"):
        Distortion("plumb_bob", PLUMB_BOB).undistort([[0.1, 0.1]], max_iter=0)
    with pytest.raises(InvalidParameterError, match=r"shape \(N, 2\)"):
        Distortion("plumb_bob", PLUMB_BOB).undistort(np.zeros((4, 3)))


# ------------------------------------------------------------------------------ camera_info
def test_from_camera_info_and_messages() -> None:
    K9 = K_PIN.reshape(-1).tolist()
    cam = PinholeCamera.from_camera_info(K9, PLUMB_BOB, "plumb_bob", W, H)
    assert cam.origin_px == (0.0, 0.0) and cam.bounds_px == (0.0, 640.0, 0.0, 480.0)
    assert np.array_equal(cam.K, K_PIN) and cam.distortion.coefficients == PLUMB_BOB
    ros2 = SimpleNamespace(k=K9, d=list(PLUMB_BOB), distortion_model="plumb_bob", width=W, height=H)
    ros1 = SimpleNamespace(K=K9, D=list(PLUMB_BOB), distortion_model="plumb_bob", width=W, height=H)
    for msg in (ros2, ros1):
        assert PinholeCamera.from_camera_info_msg(msg).distortion == cam.distortion
    assert PinholeCamera.from_camera_info(K9, [], "", W, H).distortion.model == "none"
    with pytest.raises(InvalidParameterError, match="not a sensor_msgs/CameraInfo"):
        PinholeCamera.from_camera_info_msg(SimpleNamespace(k=K9))


@pytest.mark.parametrize(
    ("K", "D", "model", "w", "match"),
    [
        ([0.0] * 9, [0.0] * 5, "plumb_bob", W, "uncalibrated"),
        (K_PIN.reshape(-1)[:8], PLUMB_BOB, "plumb_bob", W, "9 numbers"),
        ([520, 0, 320, 0, np.nan, 240, 0, 0, 1], PLUMB_BOB, "plumb_bob", W, "finite"),
        (K_PIN.reshape(-1), PLUMB_BOB, "plumb_bob", 0, "width must be the image width"),
        (K_PIN.reshape(-1), PLUMB_BOB, "", W, "distortion_model is empty"),
        (K_PIN.reshape(-1), PLUMB_BOB, "pinhole", W, "unknown distortion model 'pinhole'"),
        (K_PIN.reshape(-1), PLUMB_BOB[:3], "plumb_bob", W, "got 3"),
    ],
)
def test_from_camera_info_errors(K, D, model, w, match) -> None:
    with pytest.raises(InvalidParameterError, match=match):
        PinholeCamera.from_camera_info(K, D, model, w, H)


CAMERA_INFO_YAML = """\
image_width: 640
image_height: 480
camera_name: narrow_stereo
camera_matrix:
  rows: 3
  cols: 3
  data: [520.0, 0.0, 321.3, 0.0, 515.0, 238.7, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.25, 0.08, 0.001, -0.0012, -0.01]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [450.0, 0.0, 320.0, 0.0, 0.0, 450.0, 240.0, 0.0, 0.0, 0.0, 1.0, 0.0]
"""


def test_load_camera_info_yaml(tmp_path: Path) -> None:
    path = tmp_path / "ost.yaml"
    path.write_text(CAMERA_INFO_YAML)
    cam = load_camera_info_yaml(path)
    assert np.array_equal(cam.K, K_PIN) and cam.size == (640.0, 480.0)
    assert cam.origin_px == (0.0, 0.0)
    assert cam.distortion == Distortion("plumb_bob", PLUMB_BOB)
    uv = np.array([[0.0, 0.0], [100.5, 400.25], [639.0, 479.0]])
    ref = cv2.undistortPoints(
        uv.reshape(-1, 1, 2), K_PIN, np.array(PLUMB_BOB), criteria=CV_CRITERIA
    )
    np.testing.assert_allclose(cam.normalize(uv)[:, :2], ref.reshape(-1, 2), rtol=0, atol=1e-13)
    # a file without distortion_model: inferred from the count (8 -> rational_polynomial)
    text = CAMERA_INFO_YAML.replace("distortion_model: plumb_bob\n", "")
    text = text.replace(
        "cols: 5\n  data: [-0.25, 0.08, 0.001, -0.0012, -0.01]",
        f"cols: 8\n  data: {list(RATIONAL)}",
    )
    path.write_text(text)
    assert load_camera_info_yaml(path).distortion == Distortion("rational_polynomial", RATIONAL)


@pytest.mark.parametrize(
    ("old", "new", "match"),
    [
        ("image_width: 640\n", "", "lacks image_width"),
        (
            "data: [520.0, 0.0, 321.3, 0.0, 515.0, 238.7, 0.0, 0.0, 1.0]",
            "data: [520.0, 0.0]",
            "rows = 3, cols = 3 but 2",
        ),
        ("data: [520.0, 0.0, 321.3,", "data: [0.0, 0.0, 321.3,", "uncalibrated"),
        ("515.0, 238.7", ".nan, 238.7", "finite"),
        ("distortion_model: plumb_bob", "distortion_model: kb4", "unknown distortion model 'kb4'"),
        ("cols: 5", "cols: 4", "rows = 1, cols = 4 but 5"),
        ("rows: 3\n  cols: 4", "rows: 3\n  cols: 3", "projection_matrix"),
        ("image_height: 480", "image_height: 0", "image_height must be the image size"),
        ("camera_matrix:\n", "camera_matrix: [1, 2]\nunused:\n", "camera_matrix must be a mapping"),
    ],
)
def test_load_camera_info_yaml_errors(tmp_path: Path, old: str, new: str, match: str) -> None:
    assert old in CAMERA_INFO_YAML
    path = tmp_path / "ost.yaml"
    path.write_text(CAMERA_INFO_YAML.replace(old, new, 1))
    with pytest.raises(InvalidParameterError, match=match):
        load_camera_info_yaml(path)


def test_load_camera_info_yaml_file_errors(tmp_path: Path) -> None:
    with pytest.raises(InvalidParameterError, match="does not exist"):
        load_camera_info_yaml(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("camera_matrix: [1, 2\n")
    with pytest.raises(InvalidParameterError, match="not valid YAML"):
        load_camera_info_yaml(bad)
    bad.write_text("- 1\n- 2\n")
    with pytest.raises(InvalidParameterError, match="must be a YAML mapping"):
        load_camera_info_yaml(bad)


# ------------------------------------------------------------------------------ OpenCV files
def write_fs(path: Path, entries: dict) -> Path:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    for key, value in entries.items():
        fs.write(key, value)
    fs.release()
    return path


@pytest.mark.parametrize("ext", ["yaml", "xml"])
@pytest.mark.parametrize(
    ("k_key", "d_key"),
    [("camera_matrix", "distortion_coefficients"), ("K", "D"), ("cameraMatrix", "distCoeffs")],
)
def test_load_opencv_calibration(tmp_path: Path, ext: str, k_key: str, d_key: str) -> None:
    path = write_fs(
        tmp_path / f"calib.{ext}",
        {
            "image_width": W,
            "image_height": H,
            k_key: K_PIN,
            d_key: np.array(RATIONAL).reshape(1, -1),
            "avg_reprojection_error": 0.21,
        },
    )
    cam = load_opencv_calibration(path)
    assert np.array_equal(cam.K, K_PIN) and cam.size == (640.0, 480.0)
    assert cam.origin_px == (0.0, 0.0)
    assert cam.distortion == Distortion("rational_polynomial", RATIONAL)


@pytest.mark.parametrize("ext", ["yaml", "xml"])
def test_load_opencv_fisheye_calibration(tmp_path: Path, ext: str) -> None:
    base = {"image_width": W, "image_height": H, "camera_matrix": K_FISH}
    D = np.array(FISHEYE).reshape(4, 1)
    plain = write_fs(tmp_path / f"fish.{ext}", {**base, "distortion_coefficients": D})
    with pytest.raises(InvalidParameterError, match="ambiguous"):
        load_opencv_calibration(plain)
    cam = load_opencv_calibration(plain, model="equidistant")
    assert cam.distortion == Distortion("equidistant", FISHEYE)
    assert load_opencv_calibration(plain, model="plumb_bob").distortion.model == "plumb_bob"
    flagged = write_fs(
        tmp_path / f"flag.{ext}", {**base, "fisheye_model": 1, "distortion_coefficients": D}
    )
    assert load_opencv_calibration(flagged).distortion.model == "equidistant"
    with pytest.raises(InvalidParameterError, match="declares equidistant but model='plumb_bob'"):
        load_opencv_calibration(flagged, model="plumb_bob")
    named = write_fs(
        tmp_path / f"named.{ext}",
        {**base, "distortion_model": "fisheye", "distortion_coefficients": D},
    )
    assert load_opencv_calibration(named).distortion.model == "equidistant"
    not_fish = write_fs(
        tmp_path / f"notfish.{ext}", {**base, "fisheye_model": 0, "distortion_coefficients": D}
    )
    assert load_opencv_calibration(not_fish).distortion.model == "plumb_bob"
    with pytest.raises(InvalidParameterError, match="fisheye_model = 0"):
        load_opencv_calibration(not_fish, model="equidistant")


def test_load_opencv_calibration_errors(tmp_path: Path) -> None:
    with pytest.raises(InvalidParameterError, match="does not exist"):
        load_opencv_calibration(tmp_path / "missing.yaml")
    no_k = write_fs(tmp_path / "no_k.yaml", {"image_width": W, "image_height": H, "D": np.zeros(5)})
    with pytest.raises(InvalidParameterError, match="no camera matrix.*camera_matrix, K"):
        load_opencv_calibration(no_k)
    no_size = write_fs(tmp_path / "no_size.yaml", {"K": K_PIN, "D": np.array(PLUMB_BOB)})
    with pytest.raises(InvalidParameterError, match="no image_width; pass width="):
        load_opencv_calibration(no_size)
    assert load_opencv_calibration(no_size, width=W, height=H).size == (640.0, 480.0)
    sized = write_fs(tmp_path / "sized.yaml", {"image_width": W, "image_height": H, "K": K_PIN})
    assert load_opencv_calibration(sized).distortion.model == "none"
    with pytest.raises(InvalidParameterError, match="image_width = 640 but width = 800"):
        load_opencv_calibration(sized, width=800)
    base = {"image_width": W, "image_height": H}
    cases = [
        ({"K": np.eye(2), "D": np.zeros(5)}, "K must be 3 x 3"),
        ({"K": np.zeros((3, 3)), "D": np.zeros(5)}, "uncalibrated"),
        ({"K": K_PIN, "D": np.zeros((2, 5))}, "must be a vector"),
        ({"K": K_PIN, "D": np.zeros(7)}, "got 7"),
        ({"K": K_PIN, "D": np.array([0.1, np.nan, 0, 0, 0])}, "finite"),
        ({"K": K_PIN, "D": np.zeros(5), "distortion_model": "kb"}, "unknown distortion model"),
    ]
    for i, (entries, match) in enumerate(cases):
        path = write_fs(tmp_path / f"case{i}.yaml", {**base, **entries})
        with pytest.raises(InvalidParameterError, match=match):
            load_opencv_calibration(path)
    corrupt = tmp_path / "corrupt.yaml"
    corrupt.write_text("%YAML:1.0\n---\ncamera_matrix: [1, 2\n")
    with pytest.raises(InvalidParameterError, match="not a readable OpenCV FileStorage"):
        load_opencv_calibration(corrupt)


def test_opencv_loader_reads_a_ros_yaml_too(tmp_path: Path) -> None:
    path = tmp_path / "ost.yaml"
    path.write_text(CAMERA_INFO_YAML)
    assert load_opencv_calibration(path).distortion == load_camera_info_yaml(path).distortion
