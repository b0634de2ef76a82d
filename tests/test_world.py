"""The rendered room: image size and texture, geometry against the pinhole model, a pose pair
recovered from tracked features, backend selection and its one-line failure."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import cv2
import numpy as np
import pytest

from epihome.errors import InvalidParameterError, RenderingUnavailableError
from epihome.estimation import decompose_essential, make_estimator, relative_pose_error
from epihome.perception.camera import camera_rotation
from epihome.perception.tracking import LKTracker
from epihome.state.essential import relative_pose
from epihome.world import RoomConfig, RoomWorld, parse_resolution, select_backend, world_camera

PUBLISHED_STARTS = [(-4.0, -6.0, -50.0), (-2.0, -10.0, 0.0), (3.0, -8.0, 40.0)]


def pose(x: float, z: float, phi_deg: float) -> np.ndarray:
    return np.array([x, z, math.radians(phi_deg)])


def corners(gray: np.ndarray) -> int:
    # the "reference settings" of cv2.goodFeaturesToTrack: OpenCV's tutorial values
    c = cv2.goodFeaturesToTrack(gray, maxCorners=1000, qualityLevel=0.01, minDistance=7)
    return 0 if c is None else len(c)


@pytest.mark.parametrize("p", [(0.0, 0.0, 0.0), *PUBLISHED_STARTS, (5.5, 7.0, 135.0)])
def test_render_size_and_texture(world, p):
    img = world.render(pose(*p))
    assert img.shape == (480, 640, 3) and img.dtype == np.uint8
    assert corners(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)) >= 200


def test_render_800x600():
    with RoomWorld(world_camera("800x600")) as w:
        g = w.render_gray(pose(-4, -6, -50))
        assert g.shape == (600, 800)
        assert corners(g) >= 200
        assert w.camera.fx == pytest.approx(400.0) and w.camera.fy == pytest.approx(300.0)


def test_geometry_matches_the_pinhole_model(world):
    """Back-project pixels with the rendered depth, move the camera, project with
    PinholeCamera: LK finds the same points in the second rendering to sub-pixel."""
    cam = world.camera
    A, B = pose(-4, -6, -50), pose(-3.95, -5.93, -49.0)
    ga, gb, depth = world.render_gray(A), world.render_gray(B), world.render_depth(A)
    uv = cv2.goodFeaturesToTrack(ga, 400, 0.01, 8).reshape(-1, 2).astype(float)
    tr = LKTracker()
    tr.reset(ga)
    res = tr.track(gb, uv)
    d = depth[uv[:, 1].astype(int), uv[:, 0].astype(int)]  # corners sit on integer pixels
    P = (cam.normalize(uv) * d[:, None]) @ camera_rotation(A[2]).T + np.array([A[0], 0, A[1]])
    uv_b, _ = cam.project_pose(P, B)
    err = np.linalg.norm(uv_b - res.uv, axis=1)[res.ok]
    assert res.ok.sum() > 200
    assert np.median(err) < 0.25
    # a mirrored or transposed model would be off by many pixels
    uv_bad, _ = cam.project_pose(P, pose(-3.95, -5.93, -51.0))
    assert np.median(np.linalg.norm(uv_bad - res.uv, axis=1)[res.ok]) > 5


def test_pose_pair_recovered_from_tracked_features(world):
    """Features tracked through rendered frames from A to B; the robust (upright) estimate
    recovers the relative motion within 1 deg (rotation and translation direction)."""
    cam = world.camera
    A, B = pose(-1.0, -3.0, -20.0), pose(-0.5, -2.2, -8.0)
    g0 = world.render_gray(A)
    uv0 = cv2.goodFeaturesToTrack(g0, 400, 0.01, 8).reshape(-1, 2).astype(float)
    tr = LKTracker()
    tr.reset(g0)
    uv, keep = uv0.copy(), np.ones(len(uv0), dtype=bool)
    for s in np.linspace(0, 1, 13)[1:]:
        res = tr.track(world.render_gray(A + s * (B - A)), uv)
        uv, keep = res.uv, keep & res.ok
    x1, x2 = cam.normalize(uv0[keep]), cam.normalize(uv[keep])
    est = make_estimator("upright", threshold=1.0 / cam.fx, seed=0)(x1, x2)
    R, t, _ = decompose_essential(est.E, x1[est.inliers], x2[est.inliers])
    R_true, t_true = relative_pose(np.array([A[0], 0, A[1]]), A[2], np.array([B[0], 0, B[1]]), B[2])
    rot_err, dir_err = relative_pose_error(R, t, R_true, t_true)
    assert keep.sum() > 150
    assert rot_err < 1.0 and dir_err < 1.0


def test_select_backend_reports_every_answer_in_one_line():
    answers = {"egl": "EGL: libEGL not found", "osmesa": "OSMesa: libOSMesa.so not found"}
    with pytest.raises(RenderingUnavailableError) as info:
        select_backend(("egl", "osmesa"), probe=answers.get)
    msg = str(info.value)
    assert "\n" not in msg
    assert "MUJOCO_GL=egl: EGL: libEGL not found" in msg and "MUJOCO_GL=osmesa" in msg
    assert "apt-get install" in msg
    assert select_backend(("egl", "osmesa"), probe=lambda n: None if n == "osmesa" else "x") == (
        "osmesa"
    )


def test_no_gl_backend_is_one_clear_cli_error(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}
    env["MUJOCO_GL"] = "glfw"  # needs a display: impossible here
    res = subprocess.run(
        [sys.executable, "-m", "epihome.cli", "capture-target", "--pose", "0,0,0", "--out",
         str(tmp_path / "t.png")],
        env=env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert res.returncode == 2
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("epihome: error: cannot render the world offscreen")
    assert "MUJOCO_GL=glfw" in lines[0]
    assert not (tmp_path / "t.png").exists()


def test_capture_target_writes_the_image(tmp_path):
    out = tmp_path / "target.png"
    res = subprocess.run(
        [sys.executable, "-m", "epihome.cli", "capture-target", "--pose=0.5,-1,10", "--out",
         str(out), "--resolution", "800x600"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    img = cv2.imread(str(out))
    assert img.shape == (600, 800, 3)


def test_bad_world_inputs_are_named(world):
    with pytest.raises(InvalidParameterError, match="outside the room"):
        world.render(pose(0, 20, 0))
    with pytest.raises(InvalidParameterError, match="finite"):
        world.render([0, np.nan, 0])
    with pytest.raises(InvalidParameterError, match="WIDTHxHEIGHT"):
        parse_resolution("640by480")
    with pytest.raises(InvalidParameterError, match="straddle 0"):
        RoomConfig(x_range_m=(1.0, 7.0))
    with pytest.raises(InvalidParameterError, match="principal point"):
        RoomWorld(world_camera().with_errors(x0=300.0))


_RENDER_IN_CHILD = """
import sys, numpy as np
from epihome.world import RoomWorld, ensure_gl_backend
name = ensure_gl_backend()
with RoomWorld() as w:
    np.save(sys.argv[1], w.render(np.array([-4.0, -6.0, -0.87])))
print(name)
"""


def test_falls_back_to_osmesa_when_egl_fails(tmp_path, world):
    """With EGL broken (glvnd finds no vendor library), the automatic choice is OSMesa and it
    renders the same room as the default backend."""
    from epihome.world.gl import probe_backend

    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    env["__EGL_VENDOR_LIBRARY_FILENAMES"] = str(tmp_path / "no-vendor.json")
    if probe_backend("osmesa") is not None:
        pytest.skip("OSMesa is not installed here (.ci/run installs libosmesa6)")
    res = subprocess.run(
        [sys.executable, "-c", _RENDER_IN_CHILD, str(tmp_path / "img.npy")],
        env=env, capture_output=True, text=True, timeout=180,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    chosen = res.stdout.split()[-1]
    if chosen == "egl":
        pytest.skip("this EGL does not go through glvnd, so it cannot be disabled here")
    assert chosen == "osmesa"
    img = np.load(tmp_path / "img.npy")
    ref = world.render(pose(-4.0, -6.0, math.degrees(-0.87)))
    assert img.shape == ref.shape
    # same scene, same camera: at most rasterisation differences between the two paths
    diff = np.mean(np.abs(img.astype(int) - ref.astype(int)))
    # measured: 0.000 with Mesa llvmpipe behind both; a GPU's EGL rasterizes edges a little
    # differently, while a wrong scene or pose differs by tens of grey levels
    assert diff < 5.0
