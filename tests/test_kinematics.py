"""Unicycle kinematics (docs/method.md section 1): frames, polar state, rates, exact integration.

References are built independently of the code under test: the polar state from its definition
``x = -rho sin psi, z = rho cos psi, alpha = phi - psi``, the rates by the chain rule and by
finite differences, the motion by a fine RK4 integration of the Cartesian ODE and by
hand-computed arcs.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from epihome.errors import InvalidParameterError
from epihome.robot import kinematics as kin

TWO_PI = 2.0 * math.pi
DT = 1.0 / 12.0


def angle_diff(a, b):
    """Smallest signed difference of two angles (rad), in [-pi, pi)."""
    return (np.asarray(a) - np.asarray(b) + math.pi) % TWO_PI - math.pi


def random_poses(rng: np.random.Generator, n: int, half_width: float = 10.0) -> np.ndarray:
    xz = rng.uniform(-half_width, half_width, size=(n, 2))
    phi = rng.uniform(-math.pi, math.pi, size=n)
    return np.column_stack([xz, phi])


def rk4_reference(pose, v, omega, dt, substeps=2000):
    """Fine RK4 of ``xdot = -sin(phi) v, zdot = cos(phi) v, phidot = omega`` (own code)."""
    s = np.array(pose, dtype=float)
    v = np.asarray(v, dtype=float)
    omega = np.asarray(omega, dtype=float)

    def f(state):
        phi = state[..., 2]
        return np.stack(
            np.broadcast_arrays(-np.sin(phi) * v, np.cos(phi) * v, omega + 0.0 * phi), axis=-1
        )

    h = dt / substeps
    for _ in range(substeps):
        k1 = f(s)
        k2 = f(s + 0.5 * h * k1)
        k3 = f(s + 0.5 * h * k2)
        k4 = f(s + h * k3)
        s = s + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return s


def direct_step(pose, v, omega, dt):
    """The closed-form arc with full trig every step (no cos/sin recursion, own code)."""
    x, z, phi = pose[..., 0], pose[..., 1], pose[..., 2]
    h = 0.5 * omega * dt
    sinc = np.where(np.abs(h) < 1e-8, 1.0 - h * h / 6.0, np.sin(h) / np.where(h == 0, 1.0, h))
    chord = v * dt * sinc
    return np.stack(
        [x - chord * np.sin(phi + h), z + chord * np.cos(phi + h), phi + 2.0 * h], axis=-1
    )


# --------------------------------------------------------------------------------------------
# wrap_angle and the polar <-> Cartesian maps
# --------------------------------------------------------------------------------------------


def test_wrap_angle_intervals():
    a = np.array([-3 * math.pi, -math.pi, -0.5, 0.0, math.pi, 1.5 * math.pi, 7.0])
    w = kin.wrap_angle(a)
    assert np.all(w >= -math.pi) and np.all(w < math.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-12)
    assert kin.wrap_angle(math.pi) == pytest.approx(-math.pi)
    w0 = kin.wrap_angle(a, low=0.0)
    assert np.all(w0 >= 0.0) and np.all(w0 < TWO_PI)
    np.testing.assert_allclose(angle_diff(w0, a), 0.0, atol=1e-12)
    assert kin.wrap_angle(TWO_PI, low=0.0) == pytest.approx(0.0)


def test_cartesian_to_polar_hand_cases():
    # In front of the target on its axis, facing away: rho = 2, psi = 0, alpha = 0.
    np.testing.assert_allclose(kin.cartesian_to_polar([0.0, 2.0, 0.0]), [2.0, 0.0, 0.0], atol=1e-15)
    # At x = -2 (psi = atan2(2, 0) = pi/2), heading 0: alpha = -pi/2.
    np.testing.assert_allclose(
        kin.cartesian_to_polar([-2.0, 0.0, 0.0]), [2.0, -math.pi / 2, 0.0], atol=1e-15
    )
    # Behind the target (psi = pi), heading pi/4; alpha* = pi wraps alpha to [0, 2 pi):
    # alpha = pi/4 - pi = -3 pi/4 -> 5 pi/4.
    np.testing.assert_allclose(
        kin.cartesian_to_polar([0.0, -3.0, math.pi / 4], alpha_star=math.pi),
        [3.0, 1.25 * math.pi, math.pi / 4],
        atol=1e-15,
    )
    np.testing.assert_allclose(
        kin.cartesian_to_polar([0.0, -3.0, math.pi / 4], alpha_star=0.0),
        [3.0, -0.75 * math.pi, math.pi / 4],
        atol=1e-15,
    )


@pytest.mark.parametrize("alpha_star, low", [(0.0, -math.pi), (math.pi, 0.0)])
def test_polar_round_trip_batch(alpha_star, low):
    rng = np.random.default_rng(1)
    poses = random_poses(rng, 500)
    state = kin.cartesian_to_polar(poses, alpha_star=alpha_star)
    assert state.shape == (500, 3)
    rho, alpha, phi = state.T
    # Against the definition: rho = |(x, z)|, psi = atan2(-x, z), alpha = phi - psi.
    np.testing.assert_allclose(rho, np.hypot(poses[:, 0], poses[:, 1]), rtol=1e-15)
    psi = phi - alpha
    np.testing.assert_allclose(-rho * np.sin(psi), poses[:, 0], atol=1e-12)
    np.testing.assert_allclose(rho * np.cos(psi), poses[:, 1], atol=1e-12)
    # Intervals: alpha in [low, low + 2 pi), phi in [-pi, pi).
    assert np.all(alpha >= low) and np.all(alpha < low + TWO_PI)
    assert np.all(phi >= -math.pi) and np.all(phi < math.pi)
    # Both wraps describe the same angle.
    other = kin.cartesian_to_polar(poses, alpha_star=math.pi - alpha_star)
    np.testing.assert_allclose(angle_diff(other[:, 1], alpha), 0.0, atol=1e-12)
    # And back.
    back = kin.polar_to_cartesian(state)
    np.testing.assert_allclose(back[:, :2], poses[:, :2], atol=1e-12)
    np.testing.assert_allclose(angle_diff(back[:, 2], poses[:, 2]), 0.0, atol=1e-15)


@pytest.mark.parametrize("alpha_star, low", [(0.0, -math.pi), (math.pi, 0.0)])
def test_polar_round_trip_from_polar(alpha_star, low):
    rng = np.random.default_rng(2)
    n = 300
    state = np.column_stack(
        [
            rng.uniform(0.01, 20.0, n),
            rng.uniform(low, low + TWO_PI, n),
            rng.uniform(-math.pi, math.pi, n),
        ]
    )
    again = kin.cartesian_to_polar(kin.polar_to_cartesian(state), alpha_star=alpha_star)
    np.testing.assert_allclose(again[:, 0], state[:, 0], rtol=1e-13)
    np.testing.assert_allclose(angle_diff(again[:, 1], state[:, 1]), 0.0, atol=1e-12)
    np.testing.assert_allclose(angle_diff(again[:, 2], state[:, 2]), 0.0, atol=1e-15)


@pytest.mark.parametrize("alpha_star", [0.0, math.pi])
def test_polar_round_trip_single(alpha_star):
    rng = np.random.default_rng(3)
    for pose in random_poses(rng, 50):
        state = kin.cartesian_to_polar(pose, alpha_star=alpha_star)
        assert state.shape == (3,)
        np.testing.assert_allclose(state, kin.cartesian_to_polar(pose[None], alpha_star)[0], 0, 0)
        back = kin.polar_to_cartesian(state)
        assert back.shape == (3,)
        np.testing.assert_allclose(back[:2], pose[:2], atol=1e-12)
        assert abs(angle_diff(back[2], pose[2])) < 1e-15


def test_polar_at_origin_takes_psi_zero():
    rho, alpha, phi = kin.cartesian_to_polar([0.0, 0.0, 0.7])
    assert rho == 0.0 and alpha == pytest.approx(0.7) and phi == pytest.approx(0.7)


# --------------------------------------------------------------------------------------------
# rates
# --------------------------------------------------------------------------------------------


def test_cartesian_rates_hand_values():
    r = kin.cartesian_rates([1.0, 2.0, math.pi / 2], 0.5, -0.25)
    np.testing.assert_allclose(r, [-0.5, 0.0, -0.25], atol=1e-16)
    rb = kin.cartesian_rates(np.zeros((4, 3)), np.array([1.0, 2.0, 3.0, 4.0]), 0.1)
    np.testing.assert_allclose(rb, np.column_stack([np.zeros(4), [1, 2, 3, 4], np.full(4, 0.1)]))


def test_polar_rates_equal_chain_rule_of_cartesian_rates():
    rng = np.random.default_rng(4)
    poses = random_poses(rng, 400)
    poses = poses[np.hypot(poses[:, 0], poses[:, 1]) > 0.2]  # away from rho = 0
    v = rng.uniform(-1.0, 1.0, len(poses))
    omega = rng.uniform(-1.0, 1.0, len(poses))
    x, z = poses[:, 0], poses[:, 1]
    xd, zd, phid = kin.cartesian_rates(poses, v, omega).T
    rho2 = x * x + z * z
    # rho = hypot(x, z); psi = atan2(-x, z); alpha = phi - psi.
    rhod = (x * xd + z * zd) / np.sqrt(rho2)
    psid = (x * zd - z * xd) / rho2
    expected = np.column_stack([rhod, phid - psid, phid])
    got = kin.polar_rates(kin.cartesian_to_polar(poses), v, omega)
    np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-12)

    # The same by central differences of the map along the Cartesian flow.
    eps = 1e-6
    rates = np.column_stack([xd, zd, phid])
    sp = kin.cartesian_to_polar(poses + eps * rates)
    sm = kin.cartesian_to_polar(poses - eps * rates)
    fd = np.column_stack(
        [
            (sp[:, 0] - sm[:, 0]) / (2 * eps),
            angle_diff(sp[:, 1], sm[:, 1]) / (2 * eps),
            angle_diff(sp[:, 2], sm[:, 2]) / (2 * eps),
        ]
    )
    np.testing.assert_allclose(got, fd, rtol=1e-5, atol=1e-6)


def test_polar_rates_single_and_singular_at_origin():
    s = np.array([2.0, 0.3, -0.2])
    np.testing.assert_allclose(
        kin.polar_rates(s, 0.4, 0.1),
        [math.cos(0.3) * 0.4, -math.sin(0.3) * 0.4 / 2.0 + 0.1, 0.1],
        rtol=1e-15,
    )
    r = kin.polar_rates([0.0, 0.3, 0.0], 0.4, 0.1)
    assert not np.isfinite(r[1])


# --------------------------------------------------------------------------------------------
# exact integration
# --------------------------------------------------------------------------------------------


def test_integrate_exact_matches_fine_rk4():
    rng = np.random.default_rng(5)
    n = 64
    poses = random_poses(rng, n)
    v = rng.uniform(-1.0, 1.0, n)
    omega = np.concatenate(
        [
            np.zeros(8),  # straight line
            np.full(8, 1e-9) * rng.choice([-1, 1], 8),  # tiny turn (series)
            rng.uniform(-1.0, 1.0, 16),  # the simulator's usual range (series)
            rng.choice([-3.0, 3.0], 16),  # large turn: np.sin/np.cos branch
            rng.uniform(-8.0, 8.0, 16),
        ]
    )
    ref = rk4_reference(poses, v, omega, DT)
    # One call per robot (each branch chosen on its own)...
    single = np.array(
        [kin.integrate_exact(p, vi, wi, DT) for p, vi, wi in zip(poses, v, omega, strict=True)]
    )
    np.testing.assert_allclose(single, ref, rtol=0, atol=1e-9)
    # ...and the whole mixed batch at once (non-series branch with its small-turn fallback).
    np.testing.assert_allclose(kin.integrate_exact(poses, v, omega, DT), ref, rtol=0, atol=1e-9)


@pytest.mark.parametrize("dt", [DT, 0.5, 2.0])
def test_integrate_exact_rk4_per_branch(dt):
    """Each turn rate alone, so each call takes its own branch (series, sin/cos, small-h)."""
    omegas = np.array([0.0, 1e-9, -1e-5, 1e-3, 0.5, -1.19, 1.21, 3.0, -3.0])
    pose = np.array([0.3, -1.2, 2.5])
    ref = rk4_reference(np.tile(pose, (len(omegas), 1)), 0.7, omegas, dt)
    for omega, expected in zip(omegas, ref, strict=True):
        np.testing.assert_allclose(kin.integrate_exact(pose, 0.7, omega, dt), expected, atol=1e-9)


def test_straight_line_closed_form():
    rng = np.random.default_rng(6)
    poses = random_poses(rng, 50)
    v = rng.uniform(-2.0, 2.0, 50)
    dt = 0.37
    out = kin.integrate_exact(poses, v, 0.0, dt)
    phi = poses[:, 2]
    np.testing.assert_allclose(out[:, 0], poses[:, 0] - v * dt * np.sin(phi), atol=1e-14)
    np.testing.assert_allclose(out[:, 1], poses[:, 1] + v * dt * np.cos(phi), atol=1e-14)
    np.testing.assert_array_equal(out[:, 2], phi)


def test_full_circle_returns_to_start():
    pose = np.array([1.5, -2.0, 0.4])
    omega = 0.5
    dt = TWO_PI / omega
    out = kin.integrate_exact(pose, 0.8, omega, dt)
    np.testing.assert_allclose(out[:2], pose[:2], atol=1e-14)
    assert out[2] == pytest.approx(pose[2] + TWO_PI, abs=1e-14)  # not wrapped


@pytest.mark.parametrize(
    "v, omega, expected",
    [
        # Radius R = |v / omega| = 2, quarter turn (omega dt = pi/2) from (1, -2, 0).
        # Forward is +z at phi = 0; omega > 0 turns towards -x (centre at (1 - R, -2)).
        (0.6, 0.3, (1.0 - 2.0, -2.0 + 2.0, math.pi / 2)),
        (0.6, -0.3, (1.0 + 2.0, -2.0 + 2.0, -math.pi / 2)),
        # Backwards: omega > 0 still turns left but the robot moves towards -z.
        (-0.6, 0.3, (1.0 + 2.0, -2.0 - 2.0, math.pi / 2)),
    ],
)
def test_quarter_circle_hand_computed(v, omega, expected):
    dt = (math.pi / 2) / abs(omega)
    out = kin.integrate_exact([1.0, -2.0, 0.0], v, omega, dt)
    np.testing.assert_allclose(out, expected, atol=1e-13)


# --------------------------------------------------------------------------------------------
# UnicycleBatch over many steps
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("wrap", [True, False])
def test_unicycle_batch_many_steps_no_drift(wrap):
    rng = np.random.default_rng(7)
    n, steps = 16, 3000
    poses = random_poses(rng, n, half_width=3.0)
    robots = kin.UnicycleBatch(poses[:, 0], poses[:, 1], poses[:, 2], wrap=wrap)
    ref = poses.copy()
    via_api = poses.copy()
    worst_trig = 0.0
    for k in range(steps):
        v = rng.uniform(-0.5, 0.5, n)
        # Mostly the series branch, sometimes a large turn (np.sin branch) for some steps.
        omega = rng.uniform(-1.0, 1.0, n) * (4.0 if k % 7 == 0 else 1.0)
        robots.step(v, omega, DT)
        ref = direct_step(ref, v, omega, DT)
        via_api = kin.integrate_exact(via_api, v, omega, DT)
        if k % 50 == 49 or k % 256 == 254:  # includes the steps just before each resync
            worst_trig = max(
                worst_trig,
                float(np.max(np.abs(robots.cos_phi - np.cos(robots.phi)))),
                float(np.max(np.abs(robots.sin_phi - np.sin(robots.phi)))),
            )
    assert worst_trig < 1e-13
    pose = robots.pose
    np.testing.assert_allclose(pose[:, :2], ref[:, :2], rtol=0, atol=1e-12)
    np.testing.assert_allclose(pose[:, :2], via_api[:, :2], rtol=0, atol=1e-12)
    np.testing.assert_allclose(angle_diff(pose[:, 2], ref[:, 2]), 0.0, atol=1e-11)
    if wrap:
        assert np.all(pose[:, 2] >= -math.pi) and np.all(pose[:, 2] < math.pi)
    else:
        np.testing.assert_allclose(pose[:, 2], ref[:, 2], rtol=1e-14, atol=1e-11)


def test_unicycle_batch_against_rk4_over_steps():
    rng = np.random.default_rng(8)
    n, steps = 6, 200
    poses = random_poses(rng, n, half_width=2.0)
    robots = kin.UnicycleBatch(poses[:, 0], poses[:, 1], poses[:, 2], wrap=False)
    ref = poses.copy()
    for _ in range(steps):
        v = rng.uniform(-0.5, 0.5, n)
        omega = rng.uniform(-2.0, 2.0, n)
        robots.step(v, omega, DT)
        ref = rk4_reference(ref, v, omega, DT, substeps=50)
    np.testing.assert_allclose(robots.pose, ref, rtol=0, atol=1e-9)


# --------------------------------------------------------------------------------------------
# broadcasting and errors
# --------------------------------------------------------------------------------------------


def test_batch_vs_single_broadcast():
    rng = np.random.default_rng(9)
    poses = random_poses(rng, 10)
    v = rng.uniform(-1, 1, 10)
    omega = rng.uniform(-1, 1, 10)
    batch = kin.integrate_exact(poses, v, omega, DT)
    assert batch.shape == (10, 3)
    for i in range(10):
        np.testing.assert_allclose(batch[i], kin.integrate_exact(poses[i], v[i], omega[i], DT))
    # Scalar velocities against a batch of poses.
    scalar = kin.integrate_exact(poses, 0.3, -0.2, DT)
    assert scalar.shape == (10, 3)
    np.testing.assert_allclose(scalar[4], kin.integrate_exact(poses[4], 0.3, -0.2, DT))
    # One pose against a batch of velocities.
    fan = kin.integrate_exact(poses[0], v, omega, DT)
    assert fan.shape == (10, 3)
    np.testing.assert_allclose(fan[7], kin.integrate_exact(poses[0], v[7], omega[7], DT))
    # A single pose with scalar velocities stays (3,).
    assert kin.integrate_exact(poses[0], 0.1, 0.1, DT).shape == (3,)


@pytest.mark.parametrize("dt", [0.0, -0.1, float("nan"), float("inf")])
def test_nonpositive_or_nonfinite_dt_raises(dt):
    with pytest.raises(InvalidParameterError, match="dt"):
        kin.integrate_exact([0.0, 1.0, 0.0], 0.1, 0.1, dt)
    robots = kin.UnicycleBatch([0.0], [1.0], [0.0])
    with pytest.raises(InvalidParameterError, match="dt"):
        robots.step(np.array([0.1]), np.array([0.1]), dt)


@pytest.mark.parametrize("bad", [[1.0, 2.0], np.zeros((4, 2)), np.zeros((2, 4)), 5.0])
def test_bad_pose_shapes_raise(bad):
    with pytest.raises(InvalidParameterError, match="shape"):
        kin.integrate_exact(bad, 0.1, 0.1, DT)
    with pytest.raises(InvalidParameterError, match="shape"):
        kin.cartesian_to_polar(bad)
    with pytest.raises(InvalidParameterError, match="shape"):
        kin.polar_to_cartesian(bad)
    with pytest.raises(InvalidParameterError, match="shape"):
        kin.cartesian_rates(bad, 0.1, 0.1)
    with pytest.raises(InvalidParameterError, match="shape"):
        kin.polar_rates(bad, 0.1, 0.1)


def test_mismatched_velocity_length_raises():
    with pytest.raises(ValueError):
        kin.integrate_exact(np.zeros((4, 3)), np.ones(3), 0.0, DT)
    with pytest.raises(InvalidParameterError, match="one length"):
        kin.UnicycleBatch([0.0, 1.0], [0.0], [0.0, 0.0])
