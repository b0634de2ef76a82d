"""Ground-truth closed loop (docs/method.md sections 1-3, 10 "law only"): convergence, batch =
single, recorded rows, the published starts, and the run metrics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from epihome.control.law import Gains, PolarLaw
from epihome.errors import InvalidParameterError
from epihome.robot.kinematics import cartesian_to_polar, integrate_exact
from epihome.sim.metrics import count_cusps, path_length, run_metrics
from epihome.sim.truth import DEFAULT_DT, SimConfig, simulate_batch, simulate_truth

TWO_PI = 2.0 * math.pi
POS_TOL = 1e-3  # m
HEAD_TOL = math.radians(0.1)
PUBLISHED = [(-4.0, -6.0, -50.0), (-2.0, -10.0, 0.0), (3.0, -8.0, 40.0)]  # x m, z m, phi deg
# A handful of starts converging at different times; the last two need one cusp.
HANDFUL = np.array(
    [
        [-4.0, -6.0, math.radians(-50)],
        [-2.0, -10.0, 0.0],
        [3.0, -8.0, math.radians(40)],
        [1.0, 2.0, 0.3],
        [0.5, -0.5, 2.5],
        [-3.0, 1.0, -1.0],
    ]
)


def angle_diff(a, b):
    return (np.asarray(a) - np.asarray(b) + math.pi) % TWO_PI - math.pi


def grid_starts():
    """5 x 5 positions in [-5, 5]^2 minus the origin, times 5 headings: 120 starts."""
    g = np.linspace(-5.0, 5.0, 5)
    xx, zz = np.meshgrid(g, g)
    keep = np.hypot(xx, zz) > 0
    heads = np.radians([-120.0, -60.0, 0.0, 60.0, 120.0])
    return np.array([[x, z, h] for x, z in zip(xx[keep], zz[keep], strict=True) for h in heads])


@pytest.fixture(scope="module")
def grid_runs():
    starts = grid_starts()
    out = {}
    for choice in ("auto", "0"):
        cfg = SimConfig(duration=900.0, alpha_star=choice)
        out[choice] = simulate_batch(starts, config=cfg, record=False)
    return starts, out


@pytest.fixture(scope="module")
def handful_batch():
    cfg = SimConfig(duration=600.0)
    return cfg, simulate_batch(HANDFUL, config=cfg, record=True)


# --------------------------------------------------------------------------------------------
# configuration and input validation
# --------------------------------------------------------------------------------------------


def test_sim_config_defaults_and_steps():
    cfg = SimConfig()
    assert cfg.dt == pytest.approx(1 / 12) and DEFAULT_DT == pytest.approx(1 / 12)
    assert SimConfig(duration=300.0).n_steps == 3600


@pytest.mark.parametrize(
    "kwargs",
    [
        {"dt": 0.0},
        {"dt": -0.1},
        {"duration": float("nan")},
        {"position_tol_m": 0.0},
        {"heading_tol_deg": -1.0},
        {"dt": 2.0, "duration": 1.0},
        {"alpha_star": "half"},
    ],
)
def test_sim_config_rejects_bad_values(kwargs):
    with pytest.raises(InvalidParameterError):
        SimConfig(**kwargs)


def test_bad_starts_raise():
    with pytest.raises(InvalidParameterError, match="shape"):
        simulate_batch(np.zeros((3, 2)))
    with pytest.raises(InvalidParameterError, match="NaN"):
        simulate_batch([[1.0, float("nan"), 0.0]])
    with pytest.raises(InvalidParameterError, match="shape"):
        simulate_truth([1.0, 2.0])
    res = simulate_batch([[1.0, 1.0, 0.0]], config=SimConfig(duration=1.0), record=False)
    with pytest.raises(InvalidParameterError, match="record"):
        res.trajectory(0)


# --------------------------------------------------------------------------------------------
# convergence from a grid
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("choice", ["auto", "0"])
def test_grid_converges(grid_runs, choice):
    starts, runs = grid_runs
    res = runs[choice]
    assert len(starts) >= 100
    # All four quadrants and several headings are covered.
    quadrants = {(np.sign(x), np.sign(z)) for x, z in starts[:, :2]}
    assert quadrants >= {(1, 1), (1, -1), (-1, 1), (-1, -1)}
    assert len(np.unique(starts[:, 2])) >= 5
    assert res.converged.all(), starts[~res.converged]
    final = res.final_pose
    assert np.all(np.hypot(final[:, 0], final[:, 1]) < POS_TOL)
    assert np.all(np.abs(angle_diff(final[:, 2], 0.0)) < HEAD_TOL)
    assert np.all(res.converge_step * res.dt < 900.0)
    if choice == "auto":
        # The rule: alpha* = pi exactly for the starts behind the target (|psi0| > pi/2 <=> z < 0).
        np.testing.assert_array_equal(res.alpha_star, np.where(starts[:, 1] < 0, math.pi, 0.0))
        assert int(res.cusps.max()) <= 1  # at most one cusp per run with the rule
    else:
        np.testing.assert_array_equal(res.alpha_star, 0.0)


def test_rule_beats_forced_zero_from_behind():
    """From behind the target with a heading near 180 deg the rule converges; alpha* = 0
    forced gets caught at phi = +-pi (the wrap of phi is a discontinuity of the law)."""
    start = [0.0, -2.5, math.radians(170.0)]
    ruled = simulate_truth(start, config=SimConfig(duration=900.0))
    assert ruled.converged and ruled.alpha_star == pytest.approx(math.pi)
    assert ruled.metrics()["cusps"] <= 1
    forced = simulate_truth(start, config=SimConfig(duration=900.0, alpha_star="0"))
    assert not forced.converged
    assert forced.state[-1, 0] < POS_TOL  # reached the position ...
    assert abs(abs(forced.pose[-1, 2]) - math.pi) < 0.05  # ... facing the wrong way


def test_reference_gains_have_a_non_target_equilibrium():
    """Documents a limit of the method: with k_alpha = 2 k_phi (the reference gains) the state
    (rho, alpha, phi) = (rho, -pi/2, -pi) is an equilibrium of the closed loop for every rho
    (cos alpha = 0 so v = 0; omega = -k_alpha (-pi/2) + k_phi (-pi) = 0), although the global
    certificate holds. The robot sideways on the x axis facing -z never moves."""
    g = Gains.reference()
    assert g.k_alpha == pytest.approx(2 * g.k_phi)
    start = np.array([2.0, 0.0, -math.pi])
    rho, alpha, phi = cartesian_to_polar(start)
    assert (rho, alpha, phi) == pytest.approx((2.0, -math.pi / 2, -math.pi))
    v, w = PolarLaw(g)(rho, alpha, phi)
    assert abs(float(v)) < 1e-15 and abs(float(w)) < 1e-15
    # the closed loop from 1e-6 rad inside the wrap of phi: phi = -pi exactly sits on the wrap,
    # where the last bit decides +pi or -pi (a 1e-15 nudge across it moved the robot 5 cm in
    # 1 s); from inside, the robot stays within 1.1e-6 of its start for 60 s
    near = start + np.array([0.0, 0.0, 1e-6])
    run = simulate_truth(near, config=SimConfig(duration=60.0))
    assert not run.converged and run.stop_reason == "time limit"
    np.testing.assert_allclose(run.pose[-1], near, rtol=0, atol=1e-5)


# --------------------------------------------------------------------------------------------
# batch == single, recorded rows
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "gains",
    [Gains.reference(), Gains(0.3, 1.0, 2.5)],  # high gains: large turns, the sin/cos branch
    ids=["reference", "high"],
)
def test_batch_equals_single_runs(gains):
    law = PolarLaw(gains)
    cfg = SimConfig(duration=600.0)
    batch = simulate_batch(HANDFUL, law, cfg, record=True)
    assert batch.converged.all()
    assert len(set(batch.converge_step.tolist())) == len(HANDFUL)  # different stop times
    for i, start in enumerate(HANDFUL):
        single = simulate_truth(start, law, cfg)
        from_batch = batch.trajectory(i)
        assert len(single.t) == len(from_batch.t) == batch.converge_step[i] + 1
        np.testing.assert_allclose(from_batch.pose, single.pose, rtol=0, atol=1e-12)
        np.testing.assert_allclose(from_batch.v, single.v, rtol=0, atol=1e-12)
        np.testing.assert_allclose(from_batch.omega, single.omega, rtol=0, atol=1e-12)
        np.testing.assert_allclose(from_batch.state, single.state, rtol=0, atol=1e-11)
        assert from_batch.converge_time_s == pytest.approx(single.converge_time_s)
        assert from_batch.alpha_star == single.alpha_star
        # After its convergence the robot is frozen in the batch record.
        k = batch.converge_step[i]
        np.testing.assert_array_equal(
            batch.pose[k:, i], np.broadcast_to(batch.pose[k, i], batch.pose[k:, i].shape)
        )
        assert np.all(batch.v[k:, i] == 0) and np.all(batch.omega[k:, i] == 0)


def test_recorded_rows_are_consistent(handful_batch):
    cfg, batch = handful_batch
    law = PolarLaw()
    for i in range(len(HANDFUL)):
        tr = batch.trajectory(i)
        n = len(tr.t)
        np.testing.assert_allclose(tr.t, np.arange(n) * cfg.dt, rtol=0, atol=1e-9)
        np.testing.assert_allclose(tr.pose[0], HANDFUL[i], atol=1e-15)
        # pose[k+1] is the exact arc from pose[k] under (v[k], omega[k]).
        nxt = integrate_exact(tr.pose[:-1], tr.v[:-1], tr.omega[:-1], cfg.dt)
        np.testing.assert_allclose(nxt[:, :2], tr.pose[1:, :2], rtol=0, atol=1e-12)
        np.testing.assert_allclose(angle_diff(nxt[:, 2], tr.pose[1:, 2]), 0.0, atol=1e-12)
        assert np.all(tr.pose[:, 2] >= -math.pi) and np.all(tr.pose[:, 2] < math.pi)
        # The command of row k is the law on the true state of row k (zero once converged).
        psi0 = math.atan2(-HANDFUL[i, 0], HANDFUL[i, 1])
        astar = 0.0 if abs(psi0) <= math.pi / 2 else math.pi
        assert tr.alpha_star == astar
        state = cartesian_to_polar(tr.pose, astar)
        np.testing.assert_allclose(tr.state, state, atol=1e-15)
        v, w = law(state[:, 0], state[:, 1], state[:, 2], astar)
        np.testing.assert_allclose(tr.v[:-1], v[:-1], rtol=0, atol=1e-12)
        np.testing.assert_allclose(tr.omega[:-1], w[:-1], rtol=0, atol=1e-12)
        assert tr.v[-1] == 0.0 and tr.omega[-1] == 0.0
        # Convergence at the first row inside both tolerances.
        inside = (state[:, 0] < POS_TOL) & (np.abs(state[:, 2]) < HEAD_TOL)
        assert inside[-1] and not inside[:-1].any()
        assert tr.converged and tr.stop_reason == "converged"


# --------------------------------------------------------------------------------------------
# the published starts
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("x, z, phi_deg", PUBLISHED)
def test_published_starts_converge_without_cusp(x, z, phi_deg):
    tr = simulate_truth((x, z, math.radians(phi_deg)), config=SimConfig(duration=900.0))
    m = tr.metrics()
    assert tr.converged and m["converged"]
    assert m["final_position_error_m"] < POS_TOL
    assert m["final_heading_error_deg"] < 0.1
    assert tr.alpha_star == pytest.approx(math.pi)  # behind the target: alpha* = pi
    assert m["cusps"] == 0
    assert np.all(tr.v >= 0) and tr.v.max() > 0  # forwards all the way (docs/method.md section 3)
    # Path length at least the straight distance to the target.
    assert m["path_length_m"] >= math.hypot(x, z)


# --------------------------------------------------------------------------------------------
# metrics
# --------------------------------------------------------------------------------------------


def test_path_length_equals_chords_within_arc_tolerance(handful_batch):
    cfg, batch = handful_batch
    for i in range(len(HANDFUL)):
        tr = batch.trajectory(i)
        chords = np.hypot(*np.diff(tr.pose[:, :2], axis=0).T)
        h = 0.5 * tr.omega[:-1] * cfg.dt
        sinc = np.where(np.abs(h) < 1e-12, 1.0, np.sin(h) / np.where(h == 0, 1, h))
        arcs = chords / sinc
        m = tr.metrics()
        assert m["path_length_m"] == pytest.approx(arcs.sum(), rel=1e-10)
        # Chord vs arc: relative gap below max h^2 / 6 (< 3e-4 at 12 Hz with these gains).
        gap = (m["path_length_m"] - chords.sum()) / m["path_length_m"]
        assert 0 <= gap <= max(float(np.max(h**2)) / 6, 1e-12) * 1.01
        assert batch.path_length_m[i] == pytest.approx(arcs.sum(), rel=1e-10)


@pytest.mark.parametrize(
    "v, expected",
    [
        ([], 0),
        ([0.0, 0.0], 0),
        ([1.0, 2.0, 3.0], 0),
        ([1.0, -1.0], 1),
        ([1.0, 1.0, -1.0, -1.0, 1.0], 2),
        ([1.0, 0.0, 1.0], 0),  # stop and go on the same way: no cusp
        ([1.0, 0.0, 0.0, -1.0], 1),
        ([-1.0, 0.0, 0.0, 1.0, 0.0, -1.0], 2),
        ([0.0, -0.5, 0.5, -0.5, 0.5], 3),
    ],
)
def test_count_cusps_synthetic(v, expected):
    assert count_cusps(v) == expected


def test_path_length_synthetic():
    # The last row's command is never driven.
    assert path_length([1.0, -2.0, 3.0], 0.5) == pytest.approx(1.5)
    assert path_length([0.4], 0.1) == 0.0


def test_run_metrics_synthetic():
    t = np.array([0.0, 0.5, 1.0])
    pose = np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [3.0, 4.0, 3.1]])
    v = np.array([2.0, -1.0, 0.0])
    omega = np.array([0.1, -0.7, 0.0])
    m = run_metrics(t, pose, v, omega, 0.5, 1.0, target=(0.0, 0.0, -3.1))
    assert m["final_position_error_m"] == pytest.approx(5.0)
    assert m["final_heading_error_deg"] == pytest.approx(math.degrees(TWO_PI - 6.2))  # wraps
    assert m["path_length_m"] == pytest.approx(1.5)
    assert m["cusps"] == 1
    assert m["peak_abs_v_m_s"] == 2.0 and m["peak_abs_omega_rad_s"] == 0.7
    assert m["converge_time_s"] == 1.0 and m["duration_s"] == 1.0


@pytest.mark.parametrize("duration", [600.0, 120.0], ids=["converged", "time-limited"])
def test_batch_metrics_equal_trajectory_metrics(duration):
    cfg = SimConfig(duration=duration)
    batch = simulate_batch(HANDFUL, config=cfg, record=True)
    unrecorded = simulate_batch(HANDFUL, config=cfg, record=False)
    assert batch.converged.all() == (duration == 600.0)
    for i in range(len(HANDFUL)):
        tr = batch.trajectory(i)
        m = tr.metrics()
        for res in (batch, unrecorded):
            assert res.path_length_m[i] == pytest.approx(m["path_length_m"], rel=1e-12)
            assert res.cusps[i] == m["cusps"]
            assert res.peak_v[i] == pytest.approx(m["peak_abs_v_m_s"], rel=1e-12)
            assert res.peak_omega[i] == pytest.approx(m["peak_abs_omega_rad_s"], rel=1e-12)
            assert bool(res.converged[i]) == m["converged"]
            np.testing.assert_allclose(res.final_pose[i], tr.final_pose, atol=1e-15)
        # Independent: cusps and peaks straight from the recorded columns.
        assert m["cusps"] == int(np.count_nonzero(np.diff(np.sign(tr.v[tr.v != 0])) != 0))
        assert m["peak_abs_v_m_s"] == pytest.approx(np.abs(tr.v).max())
        if m["converged"]:
            assert m["converge_time_s"] == pytest.approx(batch.converge_step[i] * cfg.dt)
            assert m["stop_reason"] == "converged"
        else:
            assert m["converge_time_s"] is None and m["stop_reason"] == "time limit"
            assert len(tr.t) == cfg.n_steps + 1
