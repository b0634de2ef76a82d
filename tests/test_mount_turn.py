"""The mount self-calibrated by a manoeuvre (``ImageConfig.calibrate_mount``): the manoeuvre's
commands, the mount read from poses built from a known mount (with and without a suspension
swing), the refusals, and the image controller driving it in the rendered room."""

from __future__ import annotations

import math

import numpy as np
import pytest

from epihome.control.law import Gains
from epihome.errors import InvalidParameterError
from epihome.perception.camera import Mount, camera_rotation
from epihome.pipeline.command import CALIBRATING, MOUNT_UNCALIBRATED, OK
from epihome.pipeline.homing import HomingConfig
from epihome.pipeline.image_config import ImageConfig
from epihome.pipeline.image_homing import ImageHomingController
from epihome.pipeline.mount_turn import SMOOTH_S, MountTurn, _smoothed
from epihome.sim.image_loop import simulate_images
from epihome.sim.truth import SimConfig
from epihome.world import PitchOscillation, RoomWorld, world_camera

FAST = Gains(k_rho=0.12, k_phi=0.4, k_alpha=0.8)  # 4x, as benchmarks/camera_tilt.py


def turn(**kw: float) -> MountTurn:
    args = {"turn_deg": 20.0, "advance_m": 0.0, "duration_s": 6.0, "max_sigma_deg": 0.2, **kw}
    return MountTurn(world_camera((320, 240)), **args)  # type: ignore[arg-type]


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def poses(
    mount: Mount, swing_deg: float = 0.0, swing_hz: float = 1.0, noise_deg: float = 0.0,
    seed: int = 0, dt: float = 0.25, T: float = 6.0, turn_deg: float = 20.0,
) -> list[tuple[np.ndarray, np.ndarray, float]]:  # fmt: skip
    """The poses relative to the first frame (camera frame, ``X_k = R_k X_0``) of a camera on
    ``mount`` that turns in place by ``turn_deg (1 - cos(2 pi tau / T)) / 2``, with an extra
    pitch swing of ``swing_deg sin(2 pi swing_hz tau + 0.6)`` (about the camera's x axis, as
    a suspension) and rotation noise (deg, per axis)."""
    rng = np.random.default_rng(seed)
    tau = np.arange(dt, T, dt)
    yaw = np.radians(turn_deg) * 0.5 * (1.0 - np.cos(2.0 * np.pi * tau / T))

    def cam_from_world(k_yaw: float, swing: float) -> np.ndarray:
        # world -> level (the robot's yaw) -> camera (the mount, then the swing about x)
        R_wc = camera_rotation(k_yaw)
        return rot_x(swing).T @ mount.R.T @ R_wc.T

    s0 = math.radians(swing_deg) * math.sin(0.6)
    C0 = cam_from_world(0.0, s0)
    out = []
    for t, y in zip(tau, yaw, strict=True):
        s = math.radians(swing_deg) * math.sin(2.0 * math.pi * swing_hz * t + 0.6)
        R = cam_from_world(float(y), s) @ C0.T
        if noise_deg:
            R = _exp(math.radians(noise_deg) * rng.standard_normal(3)) @ R
        out.append((R, np.zeros(3), float(t) + 100.0))
    return out


def _exp(w: np.ndarray) -> np.ndarray:
    th = float(np.linalg.norm(w))
    k = w / th
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(th) * K + (1.0 - math.cos(th)) * K @ K


# ----------------------------------------------------------------------------- the commands
def test_the_manoeuvre_turns_out_and_back_from_rest_to_rest():
    m = turn(turn_deg=20.0, advance_m=0.1, duration_s=6.0)
    m.t0 = 10.0
    t = np.arange(10.0, 16.0, 1e-3) + 5e-4
    cmd = np.array([m.command(float(s)) for s in t])
    heading = np.cumsum(cmd[:, 1]) * 1e-3
    dist = np.cumsum(cmd[:, 0]) * 1e-3
    assert math.degrees(heading.max()) == pytest.approx(20.0, rel=1e-3)
    assert dist.max() == pytest.approx(0.1, rel=1e-3)
    assert abs(heading[-1]) < 1e-5 and abs(dist[-1]) < 1e-6  # back where it started
    assert np.argmax(heading) == pytest.approx(len(t) / 2, abs=2)
    assert m.command(9.9) == (0.0, 0.0) and m.command(16.0) == (0.0, 0.0)
    assert abs(m.command(10.0)[1]) < 1e-12  # starts and ends at rest
    assert not m.done(15.99) and m.done(16.0)


# ----------------------------------------------------------------------------- the mount
@pytest.mark.parametrize("mount", [Mount(10.0), Mount(5.0, 2.0), Mount(-3.0, -4.0)])
def test_a_known_mount_is_read_from_the_poses_of_a_turn(mount):
    m = turn()
    for R, t_dir, t in poses(mount):
        m.add_pose(R, t_dir, t)
    rep = m.result()
    assert rep.accepted, rep.refused
    e = rep.estimate
    assert e.pitch_deg == pytest.approx(mount.pitch_deg, abs=1e-6)
    assert e.roll_deg == pytest.approx(mount.roll_deg, abs=1e-6)
    assert e.sigma_pitch_deg < 1e-6 and e.sigma_roll_deg < 1e-6


def test_a_one_hertz_swing_is_averaged_out_of_the_axes():
    """Pitched 5 deg with a +-1.5 deg swing at 1 Hz, frames every 0.25 s (the rendered room's
    measured spacing): the reading is within 0.05 deg. Each pose's own axis is up to 9 deg off
    (the swing against a turn of up to 20 deg)."""
    mount = Mount(5.0, 0.0)
    m = turn()
    ps = poses(mount, swing_deg=1.5)
    for R, t_dir, t in ps:
        m.add_pose(R, t_dir, t)
    rep = m.result()
    assert rep.accepted, rep.refused
    assert rep.estimate.pitch_deg == pytest.approx(5.0, abs=0.05)
    assert rep.estimate.roll_deg == pytest.approx(0.0, abs=0.05)
    assert rep.estimate.sigma_roll_deg < 0.2
    # without the averaging the same poses read the roll degrees off (one frame's axis)
    from epihome.perception.mount_calibration import rotation_axis_angle

    axes, _ = rotation_axis_angle(np.array([p[0] for p in ps]))
    roll_one = np.degrees(np.arctan2(axes[:, 0], axes[:, 1]))
    assert np.abs(roll_one).max() > 3.0


def test_the_window_nulls_a_swing_of_its_own_period():
    t = np.arange(0.0, 6.0, 0.25)
    w = np.stack([np.radians(1.5) * np.sin(2 * np.pi * t + 0.6), np.radians(10) + 0 * t,
                  0 * t], axis=1)  # fmt: skip
    R = np.array([_exp(v) for v in w])
    S = _smoothed(R, t, SMOOTH_S)
    inner = (t >= SMOOTH_S / 2) & (t <= t[-1] - SMOOTH_S / 2)
    x = np.array([(s[2, 1] - s[1, 2]) / 2 for s in S[inner]])  # ~ the x rotation
    assert np.abs(x).max() < 1e-3 * np.radians(1.5) + 1e-4


def test_a_noisy_reading_is_refused_with_its_figures():
    m = turn(max_sigma_deg=0.2)
    for R, t_dir, t in poses(Mount(5.0), noise_deg=3.0, seed=3):
        m.add_pose(R, t_dir, t)
    rep = m.result()
    assert not rep.accepted
    assert "mount_max_sigma_deg = 0.2" in rep.refused and "+-" in rep.refused
    assert rep.estimate is not None  # the figures are there to see


def test_too_few_poses_are_refused_not_raised():
    m = turn()
    for R, t_dir, t in poses(Mount(5.0))[:2]:
        m.add_pose(R, t_dir, t)
    rep = m.result()
    assert not rep.accepted and rep.estimate is None
    assert "frame pairs" in rep.refused


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"duration_s": 0.0}, "duration_s"),
        ({"max_sigma_deg": -1.0}, "max_sigma_deg"),
        ({"turn_deg": 0.0, "advance_m": 0.0}, "would not move"),
        ({"turn_deg": math.nan}, "finite"),
    ],
)
def test_bad_manoeuvres_are_refused_with_the_value(kw, match):
    with pytest.raises(InvalidParameterError, match=match):
        turn(**kw)


def test_the_image_config_refuses_a_manoeuvre_that_does_not_move():
    with pytest.raises(InvalidParameterError, match="mount_turn_deg = 20"):
        ImageConfig(calibrate_mount=True, mount_turn_deg=0.0, mount_advance_m=0.0)
    with pytest.raises(InvalidParameterError, match="mount_turn_s"):
        ImageConfig(mount_turn_s=0.0)


def test_poses_must_be_finite_and_in_time_order():
    m = turn()
    with pytest.raises(InvalidParameterError, match="finite"):
        m.add_pose(np.full((3, 3), np.nan), np.zeros(3), 1.0)
    m.add_pose(np.eye(3), np.zeros(3), 1.0)
    with pytest.raises(InvalidParameterError, match="does not follow"):
        m.add_pose(np.eye(3), np.zeros(3), 1.0)


# ----------------------------------------------------------------------------- in the loop
@pytest.fixture(scope="module")
def pitched10():
    with RoomWorld(world_camera(mount=Mount(10.0, 0.0))) as w:
        yield w


def test_the_controller_calibrates_then_homes(pitched10):
    """Pitched 10 deg, the controller's model level: it turns in place (status ok, mode
    calibrating, no linear velocity), reads the mount within 0.1 deg, builds the virtual
    target with it and homes from where it started; a level model stopped within 11 s from
    every published start (benchmarks/README)."""
    rows = []

    def on_step(t, p, cmd, info, image):  # noqa: ANN001
        rows.append((t, cmd.status, cmd.mode, cmd.v, cmd.omega, cmd.phi, p[2]))

    level = pitched10.camera.with_mount(None)
    with ImageHomingController(
        level, HomingConfig(gains=FAST), ImageConfig(calibrate_mount=True)
    ) as ctl:
        run = simulate_images(np.array([3.0, -8.0, math.radians(40.0)]), pitched10,
                              sim=SimConfig(duration=9.0), controller=ctl,
                              on_step=on_step)  # fmt: skip
        rep = ctl.mount_report
        assert ctl.camera.mount is not None
        assert ctl.init is not None and ctl.init.core is not None
    assert rep is not None and rep.accepted, rep
    assert rep.estimate.pitch_deg == pytest.approx(10.0, abs=0.1)
    assert rep.estimate.roll_deg == pytest.approx(0.0, abs=0.1)
    cal = [r for r in rows if r[2] == CALIBRATING]
    after = [r for r in rows if r[2] != CALIBRATING]
    assert all(r[1] == OK and r[3] == 0.0 for r in cal)
    assert cal[-1][0] < 6.0 + 1e-9 and max(abs(r[4]) for r in cal) > 0.15
    # back at the start heading (40 deg) when homing begins
    assert math.degrees(after[0][6]) == pytest.approx(40.0, abs=0.5)
    ok = [r for r in after if r[1] == OK]
    assert len(ok) >= 0.9 * len(after) and len(after) >= 30
    err = [abs((math.degrees(r[5] - r[6]) + 180) % 360 - 180) for r in ok]
    assert max(err) < 1.5, max(err)
    assert run.trajectory.stop_reason == "time limit"
    assert math.hypot(*run.trajectory.pose[-1, :2]) < math.hypot(3.0, -8.0) - 0.2  # it moved
    assert len(ctl.history) == len(rows)  # the manoeuvre stays in the history


def test_an_uncertain_mount_stops_the_robot_for_good(pitched10):
    """A bound no reading meets: the manoeuvre's end stops the robot with the figures, and
    every later frame stays stopped with the same reason."""
    level = pitched10.camera.with_mount(None)
    rows = []

    def on_step(t, p, cmd, info, image):  # noqa: ANN001
        rows.append(cmd)

    image = ImageConfig(calibrate_mount=True, mount_max_sigma_deg=1e-9, mount_turn_s=3.0)
    start = np.array([-2.0, -10.0, 0.0])
    with ImageHomingController(level, HomingConfig(gains=FAST), image) as ctl:
        run = simulate_images(start, pitched10, sim=SimConfig(duration=4.0), controller=ctl,
                              on_step=on_step)  # fmt: skip
        t = float(run.trajectory.t[-1])
        frame = pitched10.render(start)
        later = [ctl.step(frame, t + 0.1 * k) for k in range(1, 4)]
    assert rows[-1].status == MOUNT_UNCALIBRATED
    assert run.trajectory.stop_reason.startswith(MOUNT_UNCALIBRATED)
    assert "mount_max_sigma_deg = 1e-09" in rows[-1].message and "+-" in rows[-1].message
    assert all(c.mode == CALIBRATING and c.status == OK for c in rows[:-1])
    for c in [rows[-1], *later]:
        assert (c.status, c.v, c.omega) == (MOUNT_UNCALIBRATED, 0.0, 0.0)
        assert c.message == rows[-1].message


def test_a_swinging_camera_is_calibrated_in_the_loop():
    """Pitched 5 deg with the +-1.5 deg swing at 1 Hz (camera_tilt.py's case): the manoeuvre
    reads the static mount within 0.15 deg."""
    cam = world_camera(mount=Mount(5.0, 0.0))
    with (
        RoomWorld(cam, oscillation=PitchOscillation(1.5, 1.0)) as world,
        ImageHomingController(
            cam.with_mount(None), HomingConfig(gains=FAST), ImageConfig(calibrate_mount=True)
        ) as ctl,  # fmt: skip
    ):
        simulate_images(np.array([-2.0, -10.0, 0.0]), world, sim=SimConfig(duration=6.2),
                        controller=ctl)  # fmt: skip
        rep = ctl.mount_report
    assert rep is not None and rep.accepted, rep
    assert rep.estimate.pitch_deg == pytest.approx(5.0, abs=0.15)
    assert rep.estimate.roll_deg == pytest.approx(0.0, abs=0.15)


def test_a_manoeuvre_that_loses_its_tracks_stops_with_why(pitched10):
    """A blank frame mid-manoeuvre (the lens covered): zero velocity, "mount not calibrated",
    and the count of tracks left."""
    level = pitched10.camera.with_mount(None)
    target = pitched10.render((0.0, 0.0, 0.0))
    first = pitched10.render((-2.0, -10.0, 0.0))
    with ImageHomingController(
        level, HomingConfig(gains=FAST), ImageConfig(calibrate_mount=True)
    ) as ctl:
        init = ctl.initialize(target, first, 0.0)
        assert init.core is None and math.isnan(init.alpha_star) and init.n_matches >= 8
        c0 = ctl.step(first, 0.0)
        assert (c0.status, c0.mode, c0.v, c0.omega) == (OK, CALIBRATING, 0.0, 0.0)
        c1 = ctl.step(np.zeros_like(first), 0.1)
        c2 = ctl.step(first, 0.2)
    assert (c1.status, c1.v, c1.omega) == (MOUNT_UNCALIBRATED, 0.0, 0.0)
    assert "lost its tracks" in c1.message and "fewer than 30" in c1.message
    assert c2.status == MOUNT_UNCALIBRATED and c2.message == c1.message
