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
from epihome.cli.pose import MAX_FEATURES, NO_BASELINE, relative_pose
from epihome.errors import InvalidParameterError
from epihome.estimation import relative_pose_error, rotation_angle_deg, sampson_distance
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


def render(
    R: np.ndarray, t: np.ndarray, noise_rng: np.random.Generator, Kc=K, size=(W, H)
) -> np.ndarray:
    """The planes seen by a camera ``Kc`` (``size`` px) with ``X = R P + t`` (P in camera 1's
    frame), uint8."""
    img = np.zeros(size[::-1], np.float32)
    for k, (centre, width, height, yaw, n) in enumerate(PLANES):
        tex = texture(np.random.default_rng(100 + k), n)
        axes = rot_y(yaw)
        a = axes[:, 0] * width / n  # metres per texture pixel along u
        b = axes[:, 1] * height / n
        origin = np.asarray(centre) - 0.5 * (n - 1) * (a + b)
        hom = Kc @ np.column_stack([R @ a, R @ b, R @ origin + t])
        warped = cv2.warpPerspective(tex, hom, size, flags=cv2.INTER_LINEAR)
        cover = cv2.warpPerspective(np.ones_like(tex), hom, size, flags=cv2.INTER_LINEAR)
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
    assert d["matching"] == "two-way"  # plenty of matches: no fall back
    assert d["no_baseline"] is False and d["warnings"] == []
    assert d["parallax_rad"] > 3.0 / FX  # 0.3 m at 3-8 m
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
# no baseline: the same view, a camera turning about its centre
# --------------------------------------------------------------------------------------------


def assert_no_baseline(result, R_true, tol_deg):
    """JSON output of a pose without a baseline: exit 0, the rotation, t undefined."""
    assert result.exit_code == 0, result.output
    assert result.stderr == ""
    d = json.loads(result.stdout)
    assert d["no_baseline"] is True and d["estimator"] == "rotation"
    assert d["translation_direction"] is None and d["camera2_center_direction"] is None
    assert d["in_front"] is None
    assert d["warnings"][0].startswith(NO_BASELINE)
    assert rotation_angle_deg(np.array(d["R"]) @ np.asarray(R_true).T) < tol_deg
    assert d["inliers"] > 0.9 * d["matches"]
    return d


def test_same_image_twice_is_no_baseline(runner, pair):
    """Every match identical: E is rank deficient; the answer is R = I, t undefined."""
    p1, _, _, _ = pair
    d = assert_no_baseline(run_pose(runner, p1, p1, "--json"), np.eye(3), 1e-6)
    assert d["rotation_deg"] == 0.0 and d["rotation_axis"] is None
    assert "rank deficient" in d["warnings"][0] and "better spread" not in d["warnings"][0]
    text = run_pose(runner, p1, p1)
    assert text.exit_code == 0, text.output
    lines = text.stdout.splitlines()
    assert any(ln.startswith("translation direction t") and "undefined" in ln for ln in lines)
    assert any(ln.startswith("camera 2 centre") and "undefined" in ln for ln in lines)
    assert any(ln.startswith(f"warning: {NO_BASELINE}") for ln in lines)


def room_pose(runner, world, tmp_path, p1, p2, *extra):
    cam = world.camera
    paths = []
    for k, p in enumerate((p1, p2)):
        paths.append(tmp_path / f"room{k}.png")
        assert cv2.imwrite(str(paths[-1]), cv2.cvtColor(world.render(p), cv2.COLOR_RGB2BGR))
    intr = ["--fx", str(cam.fx), "--fy", str(cam.fy), "--cx", str(cam.cx), "--cy", str(cam.cy)]
    return runner.invoke(app, ["pose", *map(str, paths), *intr, *extra])


def test_rendered_room_turning_10_deg_is_a_pure_rotation(runner, world, tmp_path):
    """The robot turns 10 deg left on the spot (camera on the rotation axis): X2 = R_y X1
    with the rotation of the method's R_wc(phi)^T, +10 deg about +y."""
    a, b = (0.0, -3.0, 0.0), (0.0, -3.0, np.radians(10.0))
    d = assert_no_baseline(room_pose(runner, world, tmp_path, a, b, "--json"), rot_y(10.0), 0.1)
    assert d["rotation_deg"] == pytest.approx(10.0, abs=0.1)
    assert angle_deg(d["rotation_axis"], [0.0, 1.0, 0.0]) < 1.0
    text = room_pose(runner, world, tmp_path, a, b)
    assert (
        text.exit_code == 0 and "translation direction t (camera 2 axes): undefined" in text.stdout
    )


def test_rendered_room_turning_and_moving_has_a_baseline(runner, world, tmp_path):
    """The same turn with 0.3 m to the right: a translation, found (the check is not blind)."""
    a, b = (0.0, -3.0, 0.0), (0.3, -3.0, np.radians(10.0))
    result = room_pose(runner, world, tmp_path, a, b, "--json")
    assert result.exit_code == 0, result.output
    d = json.loads(result.stdout)
    assert d["no_baseline"] is False and d["warnings"] == []
    assert angle_deg(d["camera2_center_direction"], [1.0, 0.0, 0.0]) < 5.0


def test_image_rotated_in_plane_by_90_deg(runner, tmp_path):
    """np.rot90 of a square view (odd size, principal point at the centre, fx = fy): the
    camera turned -90 deg about its optical axis, x2 = (y1, -x1, 1)."""
    n, f = 481, 500.0
    c = (n - 1) / 2.0
    Ks = np.array([[f, 0.0, c], [0.0, f, c], [0.0, 0.0, 1.0]])
    img = render(np.eye(3), np.zeros(3), np.random.default_rng(3), Ks, (n, n))
    p1, p2 = tmp_path / "square.png", tmp_path / "square_rot90.png"
    assert cv2.imwrite(str(p1), img) and cv2.imwrite(str(p2), np.rot90(img))
    intr = ["--fx", str(f), "--fy", str(f), "--cx", str(c), "--cy", str(c)]
    result = runner.invoke(app, ["pose", str(p1), str(p2), *intr, "--json"])
    R_true = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    d = assert_no_baseline(result, R_true, 0.1)
    assert d["rotation_deg"] == pytest.approx(90.0, abs=0.1)
    assert angle_deg(d["rotation_axis"], [0.0, 0.0, -1.0]) < 1.0


# --------------------------------------------------------------------------------------------
# warnings
# --------------------------------------------------------------------------------------------


def test_principal_point_outside_the_image(runner, pair):
    # the CLI refuses it as no real camera (issue #23); the library's relative_pose, which
    # takes any camera, still warns
    from epihome.cli.pose import principal_point_warning

    p1, p2, _, _ = pair
    off = ["--fx", str(FX), "--fy", str(FY), "--cx=-5000", "--cy", str(CY)]
    result = runner.invoke(app, ["pose", str(p1), str(p2), *off, "--json"])
    assert result.exit_code == 2
    assert "principal point (-5000, 236) px is outside the image" in result.output
    cam = PinholeCamera.from_intrinsics(FX, FY, -5000.0, CY, W, H, origin_px=(0.0, 0.0))
    warning = principal_point_warning(cam)
    assert warning is not None and "-5000" in warning and "outside" in warning


CAM = PinholeCamera.from_intrinsics(FX, FY, CX, CY, W, H, origin_px=(0.0, 0.0))


def synthetic_matches(rng, R, t, depth, outliers=0.0, noise_px=0.3) -> Matches:
    """Pixel matches (top-left origin) of points at ``depth`` (m, along camera 1's axis)."""
    n = len(depth)
    uv1 = np.column_stack((rng.uniform(0, W - 1, n), rng.uniform(0, H - 1, n)))
    X1 = CAM.normalize(uv1) * np.asarray(depth)[:, None]
    p2 = (X1 @ np.asarray(R).T + t) @ K.T
    uv2 = p2[:, :2] / p2[:, 2:]
    uv1 = uv1 + rng.normal(0, noise_px, uv1.shape)
    uv2 = uv2 + rng.normal(0, noise_px, uv2.shape)
    bad = rng.choice(n, int(outliers * n), replace=False)
    uv2[bad] = np.column_stack((rng.uniform(0, W - 1, len(bad)), rng.uniform(0, H - 1, len(bad))))
    return Matches(uv1, uv2, n, n, "sift")


def test_warning_few_inliers():
    """75 % wrong matches of a pure rotation: no baseline, and under 30 % inliers."""
    rng = np.random.default_rng(20)
    m = synthetic_matches(rng, rot_y(20.0), np.zeros(3), rng.uniform(2, 10, 400), outliers=0.75)
    out = relative_pose(m, CAM, 1.0)
    assert out["no_baseline"] and out["inliers"] < 0.3 * 400
    assert out["warnings"][0].startswith(NO_BASELINE)
    assert any("of the 400 matches" in w and "< 30 %" in w for w in out["warnings"])


def test_warning_dominant_plane_with_the_homography_motions():
    """Every point on one fronto-parallel wall 5 m away: E is poorly conditioned; pose says
    so and gives the homography decomposition's motions (one of them the true one)."""
    rng = np.random.default_rng(21)
    R, t = rot_y(8.0), np.array([0.4, 0.05, 0.1])
    m = synthetic_matches(rng, R, t, np.full(400, 5.0), outliers=0.1)
    out = relative_pose(m, CAM, 1.0)
    assert out["dominant_plane"] is True and out["plane_fraction"] > 0.9
    assert any(w.startswith("dominant plane: ") for w in out["warnings"]), out["warnings"]
    motions = out["homography_motions"]
    assert motions
    errs = [relative_pose_error(c["R"], c["translation_direction"], R, t) for c in motions]
    assert min(max(e) for e in errs) < 1.0, errs
    # a 3-D scene (depths 2-10 m): no plane
    m3 = synthetic_matches(rng, R, t, rng.uniform(2, 10, 400), outliers=0.1)
    out3 = relative_pose(m3, CAM, 1.0)
    assert out3["dominant_plane"] is False and out3["homography_motions"] is None


def test_warning_points_behind_a_camera():
    """A quarter of the points behind camera 1 (yet in front of camera 2, 5 m back): they
    satisfy the epipolar constraint but not cheirality."""
    rng = np.random.default_rng(21)
    depth = np.concatenate((rng.uniform(2, 10, 300), rng.uniform(-3, -1, 100)))
    m = synthetic_matches(rng, np.eye(3), np.array([0.2, 0.0, 5.0]), depth)
    out = relative_pose(m, CAM, 1.0)
    assert not out["no_baseline"] and out["in_front"] < 0.9 * out["inliers"]
    assert any("triangulate in front of both cameras" in w for w in out["warnings"])
    # the same scene without them: no warning at all
    ok = synthetic_matches(rng, np.eye(3), np.array([0.2, 0.0, 5.0]), depth[:300])
    assert relative_pose(ok, CAM, 1.0)["warnings"] == []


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
    for bad in ("99999999999", "0", str(MAX_FEATURES + 1)):
        assert_one_line_error(
            run_pose(runner, p1, p2, "--max-features", bad), f"--max-features {bad}", "100,000"
        )
    for opt in ("--fx", "--fy", "--cx", "--cy"):
        for value in ("nan", "inf", "-inf"):
            args = dict(zip(INTRINSICS[::2], INTRINSICS[1::2], strict=True)) | {opt: value}
            cmd = ["pose", str(p1), str(p2), *(f"{k}={v}" for k, v in args.items())]
            assert_one_line_error(runner.invoke(app, cmd), opt, "finite")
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


def test_matching_strategies_are_chosen_and_reported(runner, pair):
    p1, p2, _, _ = pair
    counts = {}
    for matching in ("two-way", "mutual", "one-way"):
        res = run_pose(runner, p1, p2, "--matching", matching, "--json")
        assert res.exit_code == 0, res.output
        d = json.loads(res.stdout)
        assert d["matching"] == matching
        counts[matching] = d["matches"]
    assert counts["two-way"] <= counts["mutual"] <= counts["one-way"]
    text = run_pose(runner, p1, p2, "--matching", "one-way")
    assert "one-way matching" in text.stdout.splitlines()[0]
