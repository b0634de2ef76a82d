"""``epihome pose`` and the feature matching behind it, on a synthetic image pair.

The pair is rendered here (no files shipped): three textured planes at 3.2, 5 and 8 m
(tilted differently, so the scene is not planar), imaged by a 640 x 480 camera with
``fx = 500, fy = 505, cx = 322.5, cy = 236`` px (OpenCV pixels, origin at the top-left pixel
centre). Camera 2 is turned 10 deg to the left about y and its centre is at ``(0.3, 0.02,
0.1)`` m in camera 1's frame. Each plane is warped into each view by its exact homography
``K [R a, R b, R O + t]``, so the rendering has the same pixel convention as the CLI.

Tolerances: SIFT rotation < 1 deg, translation direction < 3 deg; ORB < 2 deg and < 5 deg
(measured: about 0.01 / 0.2 deg for SIFT and 0.06 / 0.35 deg for ORB).
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from epihome.cli import app, main
from epihome.errors import InvalidParameterError
from epihome.estimation import relative_pose_error, sampson_distance
from epihome.estimation.decompose import essential_from_pose
from epihome.perception.camera import PinholeCamera
from epihome.perception.features import Matches, detect_and_match, load_gray

W, H = 640, 480
FX, FY, CX, CY = 500.0, 505.0, 322.5, 236.0
K = np.array([[FX, 0.0, CX], [0.0, FY, CY], [0.0, 0.0, 1.0]])
INTRINSICS = ["--fx", str(FX), "--fy", str(FY), "--cx", str(CX), "--cy", str(CY)]
JSON_KEYS = {"rotation_deg", "rotation_axis", "translation_direction", "matches", "inliers"}

# (centre (m), width (m), height (m), yaw (deg), texture size (px)), far to near
PLANES = [
    ((0.0, 0.0, 8.0), 18.0, 13.0, 0.0, 1024),
    ((-1.0, 0.0, 5.0), 3.0, 4.0, 25.0, 320),
    ((0.9, -0.2, 3.2), 1.2, 1.6, -30.0, 256),
]


def rot_y(deg: float) -> np.ndarray:
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


# Camera 2 in camera 1's frame: axes R_WC2 (columns), centre C2 (m).
R_WC2 = rot_y(-10.0)  # optical axis (-sin 10, 0, cos 10): turned left
C2 = np.array([0.3, 0.02, 0.1])
R_TRUE = R_WC2.T  # X2 = R X1 + t
T_TRUE = -R_WC2.T @ C2


def texture(rng: np.random.Generator, size: int) -> np.ndarray:
    """Random blocks (sharp corners, for ORB) plus smooth noise (blobs, for SIFT)."""

    def up(n: int, interp: int) -> np.ndarray:
        grid = rng.random((n, n)).astype(np.float32)
        return cv2.resize(grid, (size, size), interpolation=interp)

    t = (
        0.45 * up(size // 24, cv2.INTER_NEAREST)
        + 0.35 * up(size // 6, cv2.INTER_LINEAR)
        + 0.2 * up(size // 12, cv2.INTER_NEAREST)
    )
    return (255.0 * (t - t.min()) / (t.max() - t.min())).astype(np.float32)


def render(R: np.ndarray, t: np.ndarray, noise_rng: np.random.Generator) -> np.ndarray:
    """The planes seen by a camera with ``X = R P + t`` (P in camera 1's frame), uint8."""
    img = np.zeros((H, W), np.float32)
    for k, (centre, width, height, yaw, n) in enumerate(PLANES):
        tex = texture(np.random.default_rng(100 + k), n)
        axes = rot_y(yaw)
        a = axes[:, 0] * width / n  # metres per texture pixel along u
        b = axes[:, 1] * height / n
        origin = np.asarray(centre) - 0.5 * (n - 1) * (a + b)
        hom = K @ np.column_stack([R @ a, R @ b, R @ origin + t])
        warped = cv2.warpPerspective(tex, hom, (W, H), flags=cv2.INTER_LINEAR)
        cover = cv2.warpPerspective(np.ones_like(tex), hom, (W, H), flags=cv2.INTER_LINEAR)
        img = np.where(cover > 0.999, warped, img)
    img += noise_rng.normal(0.0, 1.0, img.shape).astype(np.float32)
    return np.clip(img, 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    rng = np.random.default_rng(0)
    img1 = render(np.eye(3), np.zeros(3), rng)
    img2 = render(R_TRUE, T_TRUE, rng)
    d = tmp_path_factory.mktemp("pair")
    p1, p2 = d / "view1.png", d / "view2.png"
    assert cv2.imwrite(str(p1), img1) and cv2.imwrite(str(p2), img2)
    return p1, p2, img1, img2


@pytest.fixture
def runner():
    return CliRunner()  # Click >= 8.2: result.stdout and result.stderr are kept apart


def angle_deg(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b)), a @ b)))


def assert_one_line_error(result, *fragments: str):
    assert result.exit_code == 2, result.output
    assert result.stdout == ""
    lines = result.stderr.strip("\n").splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("epihome: error:"), result.stderr
    for frag in fragments:
        assert frag in lines[0], lines[0]
    assert "Traceback" not in result.output


def run_pose(runner, p1, p2, *extra: str):
    return runner.invoke(app, ["pose", str(p1), str(p2), *INTRINSICS, *extra])


# --------------------------------------------------------------------------------------------
# accuracy on the synthetic pair
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("features", "rot_tol", "trans_tol", "min_inliers"),
    [("sift", 1.0, 3.0, 200), ("orb", 2.0, 5.0, 100)],
)
def test_pose_recovers_known_motion(runner, pair, features, rot_tol, trans_tol, min_inliers):
    p1, p2, _, _ = pair
    result = run_pose(runner, p1, p2, "--features", features, "--json")
    assert result.exit_code == 0, result.output
    assert result.stderr == ""
    d = json.loads(result.stdout)
    assert JSON_KEYS <= d.keys()
    assert d["features"] == features
    assert min_inliers <= d["inliers"] <= d["matches"]
    assert d["in_front"] <= d["inliers"]

    R = np.array(d["R"])
    t = np.array(d["translation_direction"])
    assert np.linalg.norm(t) == pytest.approx(1.0)
    rot_err, trans_err = relative_pose_error(R, t, R_TRUE, T_TRUE)
    assert rot_err < rot_tol
    assert trans_err < trans_tol

    # axis-angle of R: the camera turned 10 deg left, so R = R_wc2^T is +10 deg about +y
    assert d["rotation_deg"] == pytest.approx(10.0, abs=rot_tol)
    assert angle_deg(d["rotation_axis"], [0.0, 1.0, 0.0]) < 2.0 * rot_tol
    assert np.allclose(d["camera2_rotation_axis"], -np.array(d["rotation_axis"]))
    # camera 2's centre seen from camera 1: -R^T t, the direction of C2
    c = np.array(d["camera2_center_direction"])
    assert np.allclose(c, -R.T @ t)
    assert angle_deg(c, C2) < trans_tol


def test_text_output_states_conventions(runner, pair):
    p1, p2, _, _ = pair
    result = run_pose(runner, p1, p2)
    assert result.exit_code == 0, result.output
    out = result.stdout
    assert "matches:" in out and "inliers:" in out
    assert "X2 = R X1 + t" in out
    assert "-R^T t" in out


def test_help_states_conventions(runner):
    result = runner.invoke(app, ["pose", "--help"])
    assert result.exit_code == 0
    text = " ".join(result.stdout.split())
    assert "X2 = R X1 + t" in text
    assert "-R^T t" in text
    assert "top-left" in text


def test_mutual_matches_are_consistent_with_the_true_geometry(pair):
    _, _, img1, img2 = pair
    m = detect_and_match(img1, img2, "sift")
    loose = detect_and_match(img1, img2, "sift", mutual=False)
    assert isinstance(m, Matches) and m.method == "sift"
    assert m.uv1.shape == m.uv2.shape == (len(m), 2)
    assert 0 < len(m) <= len(loose) <= m.n_keypoints1
    # in the corner-origin pixels given to K, the true epipolar geometry fits the matches
    cam = PinholeCamera.from_intrinsics(FX, FY, CX, CY, W, H, origin_px=(0, 0))
    E = essential_from_pose(R_TRUE, T_TRUE)
    d_px = FX * sampson_distance(E, cam.normalize(m.uv1), cam.normalize(m.uv2))
    assert np.median(d_px) < 0.3
    assert np.mean(d_px < 1.0) > 0.95


# --------------------------------------------------------------------------------------------
# errors: one line on stderr, exit 2, never a traceback
# --------------------------------------------------------------------------------------------


def test_missing_file(runner, pair, tmp_path):
    _, p2, _, _ = pair
    missing = tmp_path / "nope.png"
    assert_one_line_error(run_pose(runner, missing, p2), "not found", "nope.png")


def test_unreadable_file(runner, pair, tmp_path):
    p1, _, _, _ = pair
    bad = tmp_path / "notes.png"
    bad.write_text("this is not a PNG\n")
    assert_one_line_error(run_pose(runner, p1, bad), "cannot read", "notes.png")
    empty = tmp_path / "empty.png"
    empty.write_bytes(b"")
    assert_one_line_error(run_pose(runner, p1, empty), "empty.png")
    assert_one_line_error(run_pose(runner, p1, tmp_path), "cannot read")  # a directory


def noise_pair(tmp_path):
    rng = np.random.default_rng(7)
    paths = [tmp_path / "noise1.png", tmp_path / "noise2.png"]
    for p in paths:
        assert cv2.imwrite(str(p), rng.integers(0, 256, (H, W), dtype=np.uint8))
    return paths


def test_unrelated_images_too_few_matches(runner, tmp_path):
    n1, n2 = noise_pair(tmp_path)
    assert_one_line_error(run_pose(runner, n1, n2), "too few matches")


def test_unrelated_images_no_consensus(runner, tmp_path):
    # --ratio 1 lets hundreds of random (mutual) matches through: the estimator must refuse
    n1, n2 = noise_pair(tmp_path)
    assert_one_line_error(run_pose(runner, n1, n2, "--ratio", "1"), "pose estimation failed")


def test_textureless_images(runner, tmp_path):
    p = tmp_path / "gray.png"
    assert cv2.imwrite(str(p), np.full((H, W), 128, np.uint8))
    assert_one_line_error(run_pose(runner, p, p), "too few matches: 0")


def test_bad_options(runner, pair, tmp_path):
    p1, p2, img1, _ = pair
    assert_one_line_error(run_pose(runner, p1, p2, "--ratio", "1.5"), "--ratio")
    assert_one_line_error(run_pose(runner, p1, p2, "--threshold-px", "0"), "--threshold-px")
    result = runner.invoke(
        app, ["pose", str(p1), str(p2), "--fx", "-5", "--fy", "5", "--cx", "0", "--cy", "0"]
    )
    assert_one_line_error(result, "fx")
    small = tmp_path / "small.png"
    assert cv2.imwrite(str(small), img1[: H // 2, : W // 2])
    assert_one_line_error(run_pose(runner, p1, small), "different sizes")


def test_main_entry_point_error_is_one_line(capsys, pair, tmp_path):
    _, p2, _, _ = pair
    code = main(["pose", str(tmp_path / "absent.png"), str(p2), *INTRINSICS])
    out, err = capsys.readouterr()
    assert code == 2
    assert out == ""
    lines = err.strip("\n").splitlines()
    assert len(lines) == 1 and lines[0].startswith("epihome: error:"), err


# --------------------------------------------------------------------------------------------
# the feature module
# --------------------------------------------------------------------------------------------


def test_load_gray(pair, tmp_path):
    p1, _, img1, _ = pair
    g = load_gray(p1)
    assert g.dtype == np.uint8 and g.shape == (H, W)
    assert np.array_equal(g, img1)
    colour = tmp_path / "colour.png"
    assert cv2.imwrite(str(colour), np.dstack([img1, img1, img1]))
    assert load_gray(colour).shape == (H, W)
    with pytest.raises(InvalidParameterError, match="missing.png"):
        load_gray(tmp_path / "missing.png")


def test_detect_and_match_validation(pair):
    _, _, img1, img2 = pair
    with pytest.raises(InvalidParameterError, match="method"):
        detect_and_match(img1, img2, "surf")  # type: ignore[arg-type]
    with pytest.raises(InvalidParameterError, match="ratio"):
        detect_and_match(img1, img2, ratio=0.0)
    with pytest.raises(InvalidParameterError, match="max_features"):
        detect_and_match(img1, img2, max_features=0)
    with pytest.raises(InvalidParameterError, match="uint8"):
        detect_and_match(img1.astype(float), img2)
    blank = np.zeros((64, 64), np.uint8)
    m = detect_and_match(blank, blank, "orb")
    assert len(m) == 0 and m.uv1.shape == (0, 2) and m.n_keypoints1 == 0
