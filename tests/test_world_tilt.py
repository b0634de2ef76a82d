"""The rendered room with a pitched / rolled camera: the rendering against the mount model,
the pitch oscillation, and the image controller with the tilt given or not."""

from __future__ import annotations

import math

import numpy as np
import pytest

from epihome.control.law import Gains
from epihome.errors import EstimationError, InvalidParameterError
from epihome.perception.camera import Mount
from epihome.pipeline.homing import HomingConfig
from epihome.pipeline.image_homing import ImageHomingController
from epihome.sim.image_loop import simulate_images
from epihome.sim.truth import SimConfig
from epihome.world import PitchOscillation, RoomConfig, RoomWorld, world_camera

FAST = Gains(k_rho=0.24, k_phi=0.8, k_alpha=1.6)  # 8x, as tests/test_image_loop.py
H_CAM = 0.5  # RoomConfig's camera height (m)


def pose(x: float, z: float, phi_deg: float) -> np.ndarray:
    return np.array([x, z, math.radians(phi_deg)])


def wrap_deg(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


def floor_depth(cam, uv: np.ndarray, pitch_deg: float, roll_deg: float) -> np.ndarray:
    """Depth along the optical axis (m) of the floor point each pixel sees, from the mount
    model: the level ray ``x_L`` meets the floor (level ``y = H_CAM``) at ``X_L = x_L H_CAM /
    x_L[1]``; the camera's depth is ``(R^T X_L)_z``."""
    m = Mount(pitch_deg, roll_deg)
    x_L = cam.with_mount(m).normalize(uv)
    X_L = x_L * (H_CAM / x_L[:, 1:2])
    return (X_L @ m.R)[:, 2]


@pytest.fixture(scope="module")
def tilted():
    # coarse textures: only the depth is used (and the room builds in a fraction of the time)
    with RoomWorld(
        world_camera((320, 240), mount=Mount(10.0, 5.0)), RoomConfig(texels_per_m=20)
    ) as w:
        yield w


def test_rendered_floor_depth_is_the_mount_models(tilted):
    """At the target pose the lower middle of the image is open floor (the nearest furniture is
    2.2 m ahead, 0.6 m to the right): the rendered depth of each pixel there is the model's."""
    cam = tilted.camera
    depth = tilted.render_depth((0.0, 0.0, 0.0))
    u, v = np.meshgrid(np.arange(130, 190, 6), np.arange(200, 240, 5))
    uv = np.column_stack([u.ravel(), v.ravel()]).astype(float)
    model = floor_depth(cam, uv, 10.0, 5.0)
    assert model.max() < 2.0  # nearer than any furniture
    rendered = depth[uv[:, 1].astype(int), uv[:, 0].astype(int)]
    np.testing.assert_allclose(rendered, model, rtol=2e-3)
    # the sign conventions matter: pitched up, or rolled the other way, is far off
    assert np.abs(rendered - floor_depth(cam, uv, 10.0, -5.0)).max() > 0.01
    with np.errstate(invalid="ignore", divide="ignore"):
        wrong = floor_depth(cam, uv, -10.0, 5.0)
    assert not np.allclose(rendered, wrong, rtol=0.1)
    # positive roll: the right side of the image looks lower, so it meets the floor sooner
    assert depth[220, 190] < depth[220, 130]


def test_pitch_oscillation_moves_the_rendered_camera():
    cam = world_camera((160, 120), mount=Mount(5.0))
    osc = PitchOscillation(amplitude_deg=1.5, frequency_hz=1.0)
    assert osc.pitch_offset_deg(0.25) == pytest.approx(1.5)
    assert osc.pitch_offset_deg(None) == 0.0
    u, v = np.meshgrid(np.arange(65, 95, 5), np.arange(100, 120, 4))
    uv = np.column_stack([u.ravel(), v.ravel()]).astype(float)
    with RoomWorld(cam, RoomConfig(texels_per_m=20), oscillation=osc) as w:
        for t, pitch in ((0.25, 6.5), (0.75, 3.5), (None, 5.0)):  # None: at rest
            w.set_time(t)
            assert w.camera_pitch_deg() == pytest.approx(pitch)
            d = w.render_depth((0, 0, 0))[uv[:, 1].astype(int), uv[:, 0].astype(int)]
            np.testing.assert_allclose(d, floor_depth(cam, uv, pitch, 0.0), rtol=2e-3)
    with pytest.raises(InvalidParameterError, match="amplitude_deg"):
        PitchOscillation(amplitude_deg=-1.0)
    with pytest.raises(InvalidParameterError, match="PitchOscillation"):
        RoomWorld(cam, oscillation=(1.5, 1.0))  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def pitched5():
    with RoomWorld(world_camera(mount=Mount(5.0))) as w:
        yield w


def test_the_first_state_needs_the_tilt(pitched5):
    """Pitched 5 deg down, from (-4, -6, -50 deg): with the mount the first state is within a
    degree of the truth (measured 0.5 deg). Without it, the planar solver's first state was
    tens of degrees off (30 deg in phi, 73 in psi); the image controller's near-planar
    five-point E_ct0, levelled by its own rotation (#26), is within a degree too (0.6 deg)."""
    w = pitched5
    target, first = w.render((0.0, 0.0, 0.0)), w.render(pose(-4.0, -6.0, -50.0))
    psi_true = math.degrees(math.atan2(4.0, -6.0))
    errors = []
    for cam in (w.camera, w.camera.with_mount(None)):
        with ImageHomingController(cam) as ctl:
            try:
                s = ctl.initialize(target, first).core.state0
            except EstimationError:
                errors.append(math.inf)
                continue
        errors.append(
            max(abs(wrap_deg(math.degrees(s.phi) + 50.0)),
                abs(wrap_deg(math.degrees(s.psi) - psi_true)))
        )  # fmt: skip
    assert errors[0] < 1.0 and errors[1] < 2.0, errors


def test_the_loop_with_the_tilt_given_tracks_the_true_state(pitched5):
    """The first 4 s of a run from (3, -8, 40 deg) with the mount given: every command is
    measured and its heading within 1.5 deg of the truth (a level model is off by several
    degrees at the start, see above)."""
    rows = []

    def on_step(t, p, cmd, info, image):  # noqa: ANN001
        rows.append((cmd.ok, math.degrees(cmd.phi) - math.degrees(p[2])))

    with ImageHomingController(pitched5.camera, HomingConfig(gains=FAST)) as ctl:
        run = simulate_images(
            pose(3.0, -8.0, 40.0), pitched5, sim=SimConfig(duration=4.0), controller=ctl,
            on_step=on_step,
        )  # fmt: skip
    assert run.trajectory.stop_reason == "time limit"
    ok = np.array([r[0] for r in rows])
    err = np.array([abs(wrap_deg(r[1])) for r in rows])
    assert ok.all() and len(rows) >= 48
    assert err.max() < 1.5, err.max()
    assert math.hypot(*run.trajectory.pose[-1, :2]) < math.hypot(3.0, -8.0) - 0.5  # it moved


def test_pose_cli_with_the_mount_reports_the_robots_rotation(pitched5, tmp_path):
    """Two rendered views of the camera pitched 5 deg down, 12 deg of robot rotation apart:
    with --camera-pitch-deg 5 the rotation is about the plane's normal (the level y axis),
    without it about an axis tilted by the pitch (measured 5 deg)."""
    import json

    import cv2
    from click.testing import CliRunner

    from epihome.cli import app

    cam = pitched5.camera
    paths = []
    for k, p in enumerate((pose(-1.0, -3.0, -20.0), pose(-0.5, -2.2, -8.0))):
        paths.append(str(tmp_path / f"{k}.png"))
        cv2.imwrite(paths[-1], cv2.cvtColor(pitched5.render(p), cv2.COLOR_RGB2BGR))
    intr = ["--fx", str(cam.fx), "--fy", str(cam.fy), "--cx", str(cam.cx), "--cy", str(cam.cy)]
    tilt = {}
    for flags in ([], ["--camera-pitch-deg", "5"]):
        res = CliRunner().invoke(app, ["pose", *paths, *intr, *flags, "--json"])
        assert res.exit_code == 0, res.output
        out = json.loads(res.stdout)
        axis = np.asarray(out["rotation_axis"])
        assert out["rotation_deg"] == pytest.approx(12.0, abs=0.5)
        tilt[bool(flags)] = math.degrees(math.acos(min(1.0, abs(axis[1]))))
    assert tilt[True] < 1.0 and tilt[False] > 3.0, tilt
