"""Ground-truth loading and conversion (epihome.io.truth).

References are independent of the code under test where it matters: planar poses come from
``integrate_exact``; relative planar poses from complex numbers ``(dx + i dz) e^{-i phi_k}``;
world frames from random rotations (QR); tilts from explicit rotations about x and z.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from epihome.errors import InvalidParameterError
from epihome.io.truth import (
    ORTHONORMAL_TOL,
    PlanarTruth,
    axle_to_camera_offset,
    camera_offset_to_axle,
    interpolate,
    load_times,
    load_truth,
    planar_to_camera,
    replay_errors,
    to_target_frame,
    velocities_from_truth,
    write_csv,
    write_kitti,
    write_tum,
)
from epihome.robot.kinematics import integrate_exact, wrap_angle

DT = 0.1


def angle_diff(a, b):
    """Signed difference of angles (rad) in [-pi, pi)."""
    return (np.asarray(a) - np.asarray(b) + math.pi) % (2 * math.pi) - math.pi


def run(start, commands, dt=DT):
    """Poses from integrate_exact stepping through (v, omega, steps) segments."""
    poses = [np.asarray(start, dtype=float)]
    vs, ws = [], []
    for v, w, steps in commands:
        for _ in range(steps):
            poses.append(integrate_exact(poses[-1], v, w, dt))
            vs.append(v)
            ws.append(w)
    return np.array(poses), np.array(vs), np.array(ws)


# turning and straight parts, forwards and backwards, crossing phi = +-pi
COMMANDS = [(0.4, 0.0, 10), (0.3, 0.8, 25), (-0.2, 0.0, 8), (0.5, -1.2, 20), (0.25, 0.3, 12)]
START = (1.5, -3.0, 2.8)


@pytest.fixture(scope="module")
def planar_run():
    poses, v, w = run(START, COMMANDS)
    return np.arange(len(poses)) * DT + 100.0, poses, v, w


def random_rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def rot_x(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def relative_planar(poses, k):
    """Poses relative to pose k, by complex numbers (independent of the 3-D code)."""
    d = (poses[:, 0] - poses[k, 0]) + 1j * (poses[:, 1] - poses[k, 1])
    r = d * np.exp(-1j * poses[k, 2])
    return np.column_stack([r.real, r.imag, wrap_angle(poses[:, 2] - poses[k, 2])])


def to_world(R_tc, p_tc, Rw, pw):
    """Camera poses given in the target frame -> an arbitrary world (T_world_target = Rw, pw)."""
    return np.einsum("ij,njk->nik", Rw, R_tc), p_tc @ Rw.T + pw


def assert_poses_close(a, b, tol=1e-9):
    np.testing.assert_allclose(a[:, :2], b[:, :2], atol=tol, rtol=0)
    np.testing.assert_allclose(angle_diff(a[:, 2], b[:, 2]), 0.0, atol=tol)


# ---------------------------------------------------------------------------------------------
# planar_to_camera


def test_planar_to_camera_axes():
    pose = np.array([[0.3, -1.2, 0.0], [1.0, 2.0, 0.7], [-2.0, 0.5, -2.9]])
    R, p = planar_to_camera(pose)
    phi = pose[:, 2]
    np.testing.assert_allclose(R[:, :, 2], np.column_stack([-np.sin(phi), 0 * phi, np.cos(phi)]))
    np.testing.assert_allclose(R[:, :, 1], np.tile([0.0, 1.0, 0.0], (3, 1)))
    np.testing.assert_allclose(np.linalg.det(R), 1.0)
    np.testing.assert_allclose(np.einsum("nji,njk->nik", R, R), np.tile(np.eye(3), (3, 1, 1)))
    np.testing.assert_allclose(p, np.column_stack([pose[:, 0], 0 * phi, pose[:, 1]]))
    R1, p1 = planar_to_camera(pose[1])
    assert R1.shape == (3, 3) and p1.shape == (3,)


# ---------------------------------------------------------------------------------------------
# round trips through files


@pytest.mark.parametrize("fmt", ["kitti", "tum"])
@pytest.mark.parametrize("target_index", [-1, 0, 37])
@pytest.mark.parametrize("seed", [0, 1])
def test_six_dof_round_trip(tmp_path, planar_run, fmt, target_index, seed):
    t, poses, _, _ = planar_run
    rng = np.random.default_rng(seed)
    # the target's planar frame: pose `target_index` of the run (not at the run's origin)
    expected = relative_planar(poses, target_index)
    R_tc, p_tc = planar_to_camera(expected)
    Rw, pw = random_rotation(rng), rng.uniform(-50, 50, size=3)
    R, p = to_world(R_tc, p_tc, Rw, pw)
    path = tmp_path / f"truth.{fmt}"
    if fmt == "kitti":
        write_kitti(path, R, p)
        traj = load_truth(path, "kitti")
        assert traj.t_s is None
    else:
        write_tum(path, t, R, p)
        traj = load_truth(path, "TUM")
        np.testing.assert_array_equal(traj.t_s, t)
    np.testing.assert_allclose(traj.R, R, atol=1e-12)
    np.testing.assert_allclose(traj.p, p, atol=1e-12)
    truth = to_target_frame(traj, target_index)
    assert_poses_close(truth.pose, expected)
    np.testing.assert_allclose(truth.pose[target_index], 0.0, atol=1e-12)
    assert truth.max_abs_dy_m < 1e-9
    assert truth.max_tilt_deg < 1e-7
    assert truth.max_abs_roll_deg < 1e-7 and truth.max_abs_pitch_deg < 1e-7
    assert truth.target_index == target_index % len(poses)


def test_identity_world_recovers_run_directly(tmp_path, planar_run):
    # world = the run's own planar frame; target = the run's first pose moved to the origin
    t, poses, _, _ = planar_run
    R, p = planar_to_camera(poses)
    write_kitti(tmp_path / "a.txt", R, p)
    truth = to_target_frame(load_truth(tmp_path / "a.txt", "kitti"), 5)
    assert_poses_close(truth.pose, relative_planar(poses, 5))
    # a different target gives a different frame: the check can fail
    assert np.abs(truth.pose[:, :2] - relative_planar(poses, 6)[:, :2]).max() > 0.01


def test_tilt_and_dy_are_reported(tmp_path, planar_run):
    t, poses, _, _ = planar_run
    k = 10
    expected = relative_planar(poses, k)
    R_tc, p_tc = planar_to_camera(expected)
    n = len(poses)
    roll = np.zeros(n)
    pitch = np.zeros(n)
    dy = np.zeros(n)
    roll[20], pitch[20] = math.radians(3.0), math.radians(-4.0)
    pitch[40] = math.radians(2.5)
    roll[55] = math.radians(-6.0)
    dy[30], dy[70] = 0.07, -0.12
    R_tc = np.stack([R_tc[i] @ rot_x(pitch[i]) @ rot_z(roll[i]) for i in range(n)])
    p_tc = p_tc + np.column_stack([0 * dy, dy, 0 * dy])
    Rw, pw = random_rotation(np.random.default_rng(7)), np.array([3.0, -1.0, 8.0])
    R, p = to_world(R_tc, p_tc, Rw, pw)
    write_tum(tmp_path / "tilt.txt", t, R, p)
    truth = to_target_frame(load_truth(tmp_path / "tilt.txt", "tum"), k)
    # x, z, phi are unaffected by roll, pitch and dy
    assert_poses_close(truth.pose, expected)
    assert truth.max_abs_dy_m == pytest.approx(0.12, abs=1e-9)
    np.testing.assert_allclose(truth.dy_m, dy, atol=1e-9)
    tilt20 = math.degrees(math.acos(math.cos(pitch[20]) * math.cos(roll[20])))
    assert tilt20 < 6.0  # so the maximum is the pure 6 deg roll of frame 55
    assert truth.max_tilt_deg == pytest.approx(6.0, abs=1e-7)
    assert truth.tilt_deg[20] == pytest.approx(tilt20, abs=1e-7)
    assert truth.tilt_deg[40] == pytest.approx(2.5, abs=1e-7)
    assert truth.max_abs_roll_deg == pytest.approx(6.0, abs=1e-7)
    assert truth.max_abs_pitch_deg == pytest.approx(4.0, abs=1e-7)


def test_quaternion_sign_does_not_matter(tmp_path, planar_run):
    t, poses, _, _ = planar_run
    R, p = planar_to_camera(poses)
    Rw = random_rotation(np.random.default_rng(3))
    R, p = to_world(R, p, Rw, np.zeros(3))
    write_tum(tmp_path / "q.txt", t, R, p)
    rows = np.loadtxt(tmp_path / "q.txt")
    flipped = rows.copy()
    flipped[1::2, 4:8] *= -1.0
    assert np.abs(flipped[:, 4:8] - rows[:, 4:8]).max() > 0.5  # the flip changed the file
    np.savetxt(tmp_path / "q_flipped.txt", flipped, fmt="%.17g")
    a = load_truth(tmp_path / "q.txt", "tum")
    b = load_truth(tmp_path / "q_flipped.txt", "tum")
    np.testing.assert_allclose(b.R, a.R, atol=1e-14)
    np.testing.assert_allclose(a.R, R, atol=1e-12)
    assert_poses_close(to_target_frame(b, 0).pose, relative_planar(poses, 0))


def test_unnormalised_quaternion_is_normalised(tmp_path):
    rows = np.array([[0.0, 1, 2, 3, 0, 0, 0, 2.0], [1.0, 1, 2, 4, 0, 3.0, 0, 3.0]])
    np.savetxt(tmp_path / "q.txt", rows)
    traj = load_truth(tmp_path / "q.txt", "tum")
    np.testing.assert_allclose(traj.R[0], np.eye(3), atol=1e-15)
    # 90 deg about y: camera z axis goes to +x
    np.testing.assert_allclose(traj.R[1] @ [0, 0, 1], [1, 0, 0], atol=1e-15)


def test_kitti_with_times(tmp_path, planar_run):
    t, poses, _, _ = planar_run
    R, p = planar_to_camera(poses)
    write_kitti(tmp_path / "poses.txt", R, p)
    np.savetxt(tmp_path / "times.txt", t - 100.0, fmt="%.6e")
    times = load_times(tmp_path / "times.txt")
    np.testing.assert_allclose(times, t - 100.0, atol=1e-9)
    traj = load_truth(tmp_path / "poses.txt", "kitti", times=times)
    np.testing.assert_allclose(traj.t_s, t - 100.0, atol=1e-9)
    with pytest.raises(InvalidParameterError, match="times"):
        load_truth(tmp_path / "poses.txt", "kitti", times=times[:-1])


def test_csv_identity_and_re_expression(tmp_path, planar_run):
    t, poses, _, _ = planar_run
    write_csv(tmp_path / "truth.csv", t, poses)
    header = (tmp_path / "truth.csv").read_text().splitlines()[0]
    assert header == "t_s,x_m,z_m,phi_rad"
    traj = load_truth(tmp_path / "truth.csv", "csv")
    assert traj.is_planar and traj.R is None
    same = to_target_frame(traj)
    np.testing.assert_array_equal(same.pose, poses)
    np.testing.assert_array_equal(same.t_s, t)
    assert same.max_abs_dy_m == 0.0 and same.max_tilt_deg == 0.0
    rel = to_target_frame(traj, 12)
    assert_poses_close(rel.pose, relative_planar(poses, 12))
    assert rel.max_abs_dy_m < 1e-12 and rel.max_tilt_deg < 1e-9


def test_csv_columns_in_any_order(tmp_path):
    (tmp_path / "c.csv").write_text("x_m,phi_rad,t_s,z_m\n1,0.5,0,2\n3,0.6,1,4\n")
    traj = load_truth(tmp_path / "c.csv", "csv")
    np.testing.assert_array_equal(traj.t_s, [0.0, 1.0])
    np.testing.assert_array_equal(traj.planar, [[1, 2, 0.5], [3, 4, 0.6]])


def test_six_dof_needs_target_index(tmp_path, planar_run):
    t, poses, _, _ = planar_run
    write_tum(tmp_path / "a.txt", t, *planar_to_camera(poses))
    traj = load_truth(tmp_path / "a.txt", "tum")
    with pytest.raises(InvalidParameterError, match="target_index"):
        to_target_frame(traj)
    with pytest.raises(InvalidParameterError, match="outside"):
        to_target_frame(traj, len(poses))


def test_polar_view(planar_run):
    _, poses, _, _ = planar_run
    truth = PlanarTruth(None, poses)
    rho = np.hypot(poses[:, 0], poses[:, 1])
    psi = np.arctan2(-poses[:, 0], poses[:, 1])
    polar = truth.polar()
    np.testing.assert_allclose(polar[:, 0], rho)
    np.testing.assert_allclose(truth.psi, psi)
    np.testing.assert_allclose(angle_diff(polar[:, 1], poses[:, 2] - psi), 0.0, atol=1e-12)
    assert (truth.polar(math.pi)[:, 1] >= 0.0).all()


# ---------------------------------------------------------------------------------------------
# refusals: each names the line


def _refused(path, text, fmt, *, match):
    """``load_truth`` of a file ``path`` holding ``text`` refuses it with ``match``."""
    path.write_text(text)
    with pytest.raises(InvalidParameterError, match=match):
        load_truth(path, fmt)


def kitti_lines(n=4):
    R, p = planar_to_camera(np.column_stack([np.arange(n), np.zeros(n), 0.1 * np.arange(n)]))
    rows = np.concatenate([R, p[:, :, None]], axis=2).reshape(-1, 12)
    return [" ".join(f"{v:.17g}" for v in row) for row in rows]


def test_refuses_bad_column_count(tmp_path):
    lines = kitti_lines()
    lines[2] = " ".join(lines[2].split()[:11])
    _refused(
        tmp_path / "k.txt",
        "\n".join(lines) + "\n",
        "kitti",
        match=r"line 3 has 11 columns.*12 numbers",
    )
    # every row short: still named (first line)
    _refused(
        tmp_path / "k2.txt",
        "\n".join(" ".join(x.split()[:11]) for x in lines),
        "kitti",
        match="line 1 has 11 columns",
    )


def test_refuses_bad_tum_column_count_counting_comments(tmp_path):
    text = "# comment\n\n0 0 0 0 0 0 0 1\n1 0 0 1 0 0 0 1\n2 0 0 2 0 0 1\n"
    _refused(tmp_path / "t.txt", text, "tum", match="line 5 has 7 columns")


def test_refuses_non_number(tmp_path):
    _refused(
        tmp_path / "t.txt",
        "0 0 0 0 0 0 0 1\n1 0 0 1 0 abc 0 1\n",
        "tum",
        match="line 2: 'abc' is not a number",
    )


@pytest.mark.parametrize("bad", ["nan", "inf"])
def test_refuses_non_finite(tmp_path, bad):
    lines = kitti_lines()
    fields = lines[1].split()
    fields[7] = bad
    lines[1] = " ".join(fields)
    _refused(tmp_path / "k.txt", "\n".join(lines), "kitti", match="line 2: non-finite")


def test_refuses_non_orthonormal_rotation(tmp_path):
    lines = kitti_lines()
    fields = [float(f) for f in lines[3].split()]
    fields[0] *= 1.01  # R00 scaled by 1 %
    lines[3] = " ".join(f"{v:.17g}" for v in fields)
    _refused(
        tmp_path / "k.txt", "\n".join(lines), "kitti", match="line 4: rotation is not orthonormal"
    )
    # within tolerance (print precision of real KITTI files): accepted and re-orthonormalised
    fields[0] = fields[0] / 1.01 * (1 + 0.2 * ORTHONORMAL_TOL)
    lines[3] = " ".join(f"{v:.17g}" for v in fields)
    (tmp_path / "k.txt").write_text("\n".join(lines))
    R = load_truth(tmp_path / "k.txt", "kitti").R
    np.testing.assert_allclose(R[3].T @ R[3], np.eye(3), atol=1e-14)


def test_refuses_reflection(tmp_path):
    lines = kitti_lines()
    fields = [float(f) for f in lines[1].split()]
    fields[5] = -fields[5]  # R11 = -1: det = -1, still orthogonal
    lines[1] = " ".join(f"{v:.17g}" for v in fields)
    _refused(tmp_path / "k.txt", "\n".join(lines), "kitti", match="line 2: .*det = -1")


def test_refuses_zero_quaternion(tmp_path):
    text = "# t tx ty tz qx qy qz qw\n0 0 0 0 0 0 0 1\n1 0 0 1 0 0 0 0\n2 0 0 2 0 0 0 1\n"
    _refused(tmp_path / "t.txt", text, "tum", match="line 3: quaternion .* norm 0")


@pytest.mark.parametrize(
    ("fmt", "text", "pattern"),
    [
        ("tum", "# only one\n0 0 0 0 0 0 0 1\n", r"1 TUM row\(s\) \(line 2\).*at least 2"),
        ("kitti", "", r"0 KITTI row\(s\).*at least 2"),
        ("csv", "t_s,x_m,z_m,phi_rad\n0,1,2,0\n", r"1 CSV row\(s\) \(line 2\)"),
    ],
)
def test_refuses_fewer_than_two_rows(tmp_path, fmt, text, pattern):
    _refused(tmp_path / "f.txt", text, fmt, match=pattern)


def test_refuses_non_increasing_stamps(tmp_path):
    _refused(
        tmp_path / "t.txt",
        "0 0 0 0 0 0 0 1\n1 0 0 1 0 0 0 1\n1 0 0 2 0 0 0 1\n",
        "tum",
        match="line 3: timestamp 1.0 s does not increase",
    )
    (tmp_path / "times.txt").write_text("0.0\n0.1\n0.05\n")
    with pytest.raises(InvalidParameterError, match="line 3"):
        load_times(tmp_path / "times.txt")


def test_refuses_bad_csv_header_and_format(tmp_path):
    _refused(
        tmp_path / "c.csv",
        "t,x,z,phi\n0,1,2,0\n1,1,2,0\n",
        "csv",
        match="line 1: CSV header.*t_s,x_m,z_m,phi_rad",
    )
    _refused(
        tmp_path / "d.csv",
        "t_s,x_m,z_m,phi_rad\n0,1,2,0\n1,1,2\n",
        "csv",
        match="line 3 has 3 columns",
    )
    with pytest.raises(InvalidParameterError, match="unknown truth format"):
        load_truth(tmp_path / "d.csv", "euroc")
    with pytest.raises(InvalidParameterError, match="only for KITTI"):
        load_truth(tmp_path / "d.csv", "csv", times=[0.0, 1.0])


# ---------------------------------------------------------------------------------------------
# velocities


def test_velocities_round_trip(planar_run):
    t, poses, v, w = planar_run
    vel = velocities_from_truth(t, poses)
    np.testing.assert_allclose(vel.omega_rad_s, w, atol=1e-9)
    np.testing.assert_allclose(vel.v_m_s, v, atol=1e-9)
    np.testing.assert_allclose(vel.lateral_m_s, 0.0, atol=1e-9)
    assert (vel.v_m_s < 0).sum() == 8  # the reversing segment is signed negative
    nxt = integrate_exact(poses[:-1], vel.v_m_s, vel.omega_rad_s, DT)
    assert_poses_close(nxt, poses[1:])


def test_velocities_non_uniform_dt():
    rng = np.random.default_rng(5)
    dts = rng.uniform(0.02, 0.3, size=40)
    v = rng.uniform(-1.0, 1.0, size=40)
    w = rng.uniform(-2.0, 2.0, size=40)
    poses = [np.array([0.5, 2.0, -3.1])]
    for k in range(40):
        poses.append(integrate_exact(poses[-1], v[k], w[k], dts[k]))
    poses = np.array(poses)
    t = np.concatenate([[0.0], np.cumsum(dts)])
    vel = velocities_from_truth(t, poses)
    np.testing.assert_allclose(vel.v_m_s, v, atol=1e-9)
    np.testing.assert_allclose(vel.omega_rad_s, w, atol=1e-9)
    for k in range(40):
        nxt = integrate_exact(poses[k], vel.v_m_s[k], vel.omega_rad_s[k], dts[k])
        assert_poses_close(nxt[None], poses[k + 1][None])
    with pytest.raises(InvalidParameterError, match="increase"):
        velocities_from_truth(t[::-1], poses)


def test_camera_offset_round_trip(planar_run):
    t, axle, v, w = planar_run
    L = 0.15
    cam = axle_to_camera_offset(axle, L)
    # the camera is L ahead along (-sin phi, cos phi)
    np.testing.assert_allclose(cam[:, 0] - axle[:, 0], -L * np.sin(axle[:, 2]), atol=1e-15)
    np.testing.assert_allclose(cam[:, 1] - axle[:, 1], L * np.cos(axle[:, 2]), atol=1e-15)
    vel_cam = velocities_from_truth(t, cam)
    # not a unicycle: lateral velocity -L omega (to the left when turning left), same v, omega
    np.testing.assert_allclose(vel_cam.lateral_m_s, -L * w, atol=1e-9)
    assert np.abs(vel_cam.lateral_m_s).max() > 0.1
    np.testing.assert_allclose(vel_cam.v_m_s, v, atol=1e-9)
    np.testing.assert_allclose(vel_cam.omega_rad_s, w, atol=1e-9)
    back = camera_offset_to_axle(cam, L)
    np.testing.assert_allclose(back, axle, atol=1e-12)
    vel_axle = velocities_from_truth(t, back)
    np.testing.assert_allclose(vel_axle.lateral_m_s, 0.0, atol=1e-9)
    assert_poses_close(
        integrate_exact(back[:-1], vel_axle.v_m_s, vel_axle.omega_rad_s, DT), axle[1:]
    )


# ---------------------------------------------------------------------------------------------
# interpolation


def linear_truth():
    t = np.linspace(0.0, 4.0, 41)
    pose = np.column_stack([1 + 0.2 * t, -2 + 0.3 * t, wrap_angle(3.0 + 0.5 * t)])
    return PlanarTruth(t, pose, max_abs_dy_m=0.01)


def test_interpolate_linear_motion_across_pi():
    truth = linear_truth()
    tq = np.random.default_rng(2).uniform(0.0, 4.0, size=200)
    got = interpolate(truth, tq)
    expected = np.column_stack([1 + 0.2 * tq, -2 + 0.3 * tq, 3.0 + 0.5 * tq])
    assert_poses_close(got.pose, expected, tol=1e-12)
    assert (got.pose[:, 2] >= -math.pi).all() and (got.pose[:, 2] < math.pi).all()
    assert got.max_abs_dy_m == 0.01
    np.testing.assert_array_equal(got.t_s, tq)
    # within half a sample (0.05 s) past the end: the end pose
    end = interpolate(truth, [4.04]).pose[0]
    np.testing.assert_allclose(end, truth.pose[-1])


def test_interpolate_refuses_out_of_span():
    truth = linear_truth()
    with pytest.raises(InvalidParameterError, match=r"0\.2 s after .* last sample at 4 s"):
        interpolate(truth, [1.0, 4.2])
    with pytest.raises(InvalidParameterError, match=r"0\.06 s before"):
        interpolate(truth, [-0.06])
    with pytest.raises(InvalidParameterError, match="times"):
        interpolate(PlanarTruth(None, truth.pose), [1.0])


# ---------------------------------------------------------------------------------------------
# replay errors


def test_replay_errors_known_offsets_behind_target():
    # a run behind the target (z < 0), crossing x = 0: psi passes through +-180 deg
    t = np.arange(0.0, 6.0, 0.1)
    poses = np.column_stack([np.linspace(-0.5, 0.5, t.size), -3.0 + 0.1 * t, np.full(t.size, 0.2)])
    truth = PlanarTruth(t, poses)
    psi = truth.psi
    polar = truth.polar()
    # est at other times than the truth's: replay_errors interpolates
    te = np.arange(0.05, 5.9, 0.1)
    ref = interpolate(truth, te)
    psi_t, rho_t, phi_t = ref.psi, ref.polar()[:, 0], ref.pose[:, 2]
    psi_hat = wrap_angle(psi_t + math.radians(2.0))
    phi_hat = phi_t - math.radians(3.0)
    alpha_hat = phi_hat - psi_hat
    rho_hat = np.where(te >= 4.0, 1.1 * rho_t, 3.0 * rho_t)
    naive = np.degrees(np.abs(psi_hat - psi_t))
    assert naive.max() > 350.0  # a naive difference would be ~358 deg here
    assert np.abs(np.degrees(psi)).max() > 178.0 and np.isclose(polar[:, 0].min(), 2.5, atol=0.1)
    psi_hat[[3, 10]] = np.nan
    rho_hat[[11, 12]] = np.nan
    est = {"rho_hat_m": rho_hat, "psi_rad": psi_hat, "phi_rad": phi_hat, "alpha_rad": alpha_hat}
    r = replay_errors(te, est, truth, scale_converged_from_s=4.0)
    assert r["frames"] == te.size
    assert r["frames_ok"] == te.size - 2
    assert r["psi_err_deg_median"] == pytest.approx(2.0, abs=1e-9)
    assert r["psi_err_deg_p90"] == pytest.approx(2.0, abs=1e-9)
    assert r["phi_err_deg_median"] == pytest.approx(3.0, abs=1e-9)
    assert r["phi_err_deg_p90"] == pytest.approx(3.0, abs=1e-9)
    assert r["alpha_err_deg_median"] == pytest.approx(5.0, abs=1e-9)
    assert r["rho_rel_err_median"] == pytest.approx(0.1, abs=1e-9)
    assert r["rho_from_s"] == 4.0
    assert r["frames_rho"] == int((te >= 4.0).sum())
    # without the convergence time the early 200 % errors (the majority) count
    r_all = replay_errors(te, est, truth)
    assert r_all["rho_from_s"] == pytest.approx(te[0])
    assert r_all["rho_rel_err_median"] == pytest.approx(2.0, abs=1e-9)


def test_replay_errors_structured_input_and_percentile():
    t = np.arange(0.0, 2.0, 0.1)
    poses = np.column_stack([np.zeros(t.size), 2.0 + t, np.zeros(t.size)])
    truth = PlanarTruth(t, poses)
    err = np.linspace(0.0, 10.0, t.size)  # psi errors 0..10 deg, alternating sign
    sign = np.where(np.arange(t.size) % 2, -1.0, 1.0)
    est = np.zeros(
        t.size, dtype=[(k, float) for k in ("rho_hat_m", "psi_rad", "phi_rad", "alpha_rad")]
    )
    est["psi_rad"] = np.radians(sign * err)
    est["rho_hat_m"] = poses[:, 1]
    est["alpha_rad"] = -est["psi_rad"]
    r = replay_errors(t, est, truth)
    assert r["psi_err_deg_median"] == pytest.approx(np.median(err))
    assert r["psi_err_deg_p90"] == pytest.approx(np.percentile(err, 90))
    assert r["alpha_err_deg_median"] == pytest.approx(np.median(err))
    assert r["phi_err_deg_median"] == 0.0
    assert r["rho_rel_err_median"] == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(InvalidParameterError, match="alpha_rad"):
        replay_errors(
            t,
            {"rho_hat_m": est["rho_hat_m"], "psi_rad": est["psi_rad"], "phi_rad": est["phi_rad"]},
            truth,
        )


def test_replay_errors_no_valid_frames_gives_nan():
    t = np.arange(0.0, 1.0, 0.1)
    truth = PlanarTruth(None, np.column_stack([np.ones(t.size), np.ones(t.size), np.zeros(t.size)]))
    nan = np.full(t.size, np.nan)
    r = replay_errors(
        t, {"rho_hat_m": nan, "psi_rad": nan, "phi_rad": nan, "alpha_rad": nan}, truth
    )
    assert r["frames_ok"] == 0 and r["frames"] == t.size
    assert math.isnan(r["psi_err_deg_median"]) and math.isnan(r["rho_rel_err_median"])
