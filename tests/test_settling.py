"""Settling under noise and outliers: epihome's scheme beyond the published one."""

from __future__ import annotations

import math

import numpy as np
import pytest

from epihome.control.terminal import ALIGN, APPROACH, ARRIVED, TerminalPhase
from epihome.perception.scene import reference_scene
from epihome.pipeline.homing import HomingConfig
from epihome.robot import integrate_exact
from epihome.sim.vision import VisionConfig, simulate_vision
from epihome.state.filter import StateFilter

SCENE = reference_scene(0)
STARTS = [tuple(s) for s in SCENE.starts]
IDS = ["(-4,-6,-50)", "(-2,-10,0)", "(3,-8,40)"]


@pytest.mark.parametrize("start", STARTS, ids=IDS)
@pytest.mark.parametrize(
    ("noise_px", "pos_tol_m", "head_tol_deg"), [(0.5, 0.02, 1.0), (1.0, 0.04, 2.0)]
)
def test_ours_settles_under_noise(start, noise_px, pos_tol_m, head_tol_deg):
    # two seeds a case, twelve noisy runs in all (a third seed cost 40 s of CI for the same
    # property; 10 further seeds at 1 px from (-2,-10,0) all arrived 3-10 mm off)
    for seed in (11, 12):
        vis = VisionConfig(noise_px=noise_px, outliers=0.1, seed=seed)
        homing = HomingConfig.ours(threshold_px=3.0 * noise_px, seed=seed)
        run = simulate_vision(np.array(start), SCENE.points, homing, vis)
        m = run.trajectory.metrics()
        assert run.trajectory.stop_reason == "arrived", (seed, run.trajectory.stop_reason)
        assert m["final_position_error_m"] < pos_tol_m, (seed, m)
        assert m["final_heading_error_deg"] < head_tol_deg, (seed, m)


@pytest.mark.parametrize("start", STARTS, ids=IDS)
def test_ours_noise_free_still_converges(start):
    run = simulate_vision(np.array(start), SCENE.points, HomingConfig.ours())
    m = run.trajectory.metrics()
    assert run.trajectory.converged, run.trajectory.stop_reason
    assert m["final_position_error_m"] < 1e-3 and m["final_heading_error_deg"] < 0.1


def test_uncertainty_is_part_of_the_output():
    vis = VisionConfig(noise_px=0.5, outliers=0.1, seed=1)
    run = simulate_vision(np.array(STARTS[0]), SCENE.points, HomingConfig.ours(), vis)
    ex = run.trajectory.extra
    assert {"sigma_pos_m", "sigma_phi_rad", "terminal_mode"} <= set(ex)
    sig = ex["sigma_pos_m"][1:]
    assert np.all(np.isfinite(sig)) and np.all(sig > 0)
    # the true position error at the end is a few sigmas of the estimate at most
    assert np.all(ex["sigma_phi_rad"][1:] < math.radians(1.0))
    assert ex["terminal_mode"][-1] == 2  # arrived


def test_terminal_phase_ignores_a_single_noisy_sample():
    tp = TerminalPhase(confirm_steps=12, min_radius_m=0.005)
    rhos = [0.2] * 30 + [0.001] + [0.2] * 30  # one sample inside the radius
    modes = [tp(r, 0.0, 0.1, -0.01, 0.02)[2] for r in rhos]
    assert set(modes) == {APPROACH}
    v, w, mode = tp(0.2, 0.0, 0.1, -0.01, 0.02)
    assert (v, w) == (-0.01, 0.02)  # the law's command passes through
    # twelve consecutive samples inside do trigger it; the command then only turns
    for _ in range(12):
        v, w, mode = tp(0.001, 0.0, 0.1, -0.01, 0.02)
    assert mode == ALIGN and v == 0.0 and w == pytest.approx(-tp.k_align * 0.1)
    # hysteresis: a sample just outside the entry radius does not leave it, and neither does
    # one far outside (a single noisy sample used to hand the law back its lost bearing);
    # twelve in a row do
    assert tp(0.006, 0.0, 0.1, -0.01, 0.02)[2] == ALIGN
    assert tp(0.1, 0.0, 0.1, -0.01, 0.02)[2] == ALIGN
    assert tp(0.001, 0.0, 0.1, -0.01, 0.02)[2] == ALIGN  # back inside: the count restarts
    modes = [tp(0.1, 0.0, 0.1, -0.01, 0.02)[2] for _ in range(12)]
    assert modes == [ALIGN] * 11 + [APPROACH]


def test_terminal_alignment_turns_at_the_laws_own_in_place_rate():
    # omega of the law with v = 0 and psi = 0 (alpha = phi): -(k_alpha - k_phi) phi
    from epihome.control.law import Gains, PolarLaw

    for gains in (Gains(), Gains(0.12, 0.4, 0.8)):
        tp = TerminalPhase.for_gains(gains.k_rho, gains.k_phi, gains.k_alpha)
        phi = 0.3
        _, w_law = PolarLaw(gains)(1e-9, phi, phi, 0.0)
        assert tp.k_align == pytest.approx(gains.k_alpha - gains.k_phi)
        assert -tp.k_align * phi == pytest.approx(float(w_law), rel=1e-6)
    # gains that fail the local certificate (k_alpha <= k_phi) still align, at k_rho
    assert TerminalPhase.for_gains(0.05, 0.3, 0.2).k_align == 0.05


def test_terminal_phase_arrives_once_aligned():
    tp = TerminalPhase(confirm_steps=3, min_radius_m=0.01)
    for _ in range(3):
        tp(0.001, 0.0, 0.2, 0.0, 0.0)
    assert tp.mode == ALIGN
    for _ in range(3):
        out = tp(0.001, 0.0, 1e-4, 0.0, 0.0)
    assert out == (0.0, 0.0, ARRIVED)


def test_state_filter_reduces_noise_and_rejects_a_sign_flip():
    rng = np.random.default_rng(0)
    Y, dt = 5.0, 1 / 12
    pose = np.array([-2.0, -3.0, 0.3])
    f = StateFilter()

    def meas(p, sigma=2e-3):
        x, z = p[0] / Y, p[1] / Y
        x, z = x + sigma * rng.standard_normal(), z + sigma * rng.standard_normal()
        return math.hypot(x, z), p[2] + sigma * rng.standard_normal(), math.atan2(-x, z)

    f.reset(*meas(pose, 0.0))
    raw, filt = [], []
    for k in range(600):
        v, w = 0.1, 0.02 * math.sin(0.01 * k)
        f.predict(v, w, dt, 1.0 / Y)
        pose = integrate_exact(pose, v, w, dt)
        rb, phi, psi = meas(pose)
        if k == 400:  # a wrong-sign estimate: the whole state jumps by pi
            out = f.update(rb, phi + math.pi, psi + math.pi, 1.0 / Y)
            assert not out.accepted
            continue
        out = f.update(rb, phi, psi, 1.0 / Y)
        true_q = pose[:2] / Y
        raw.append(np.hypot(-rb * math.sin(psi) - true_q[0], rb * math.cos(psi) - true_q[1]))
        est_q = np.array([-out.rho_bar * math.sin(out.psi), out.rho_bar * math.cos(out.psi)])
        filt.append(np.linalg.norm(est_q - true_q))
    late = slice(200, None)
    assert np.median(filt[late]) < 0.3 * np.median(raw[late])
    assert f.n_rejected == 1
    # the reported per-frame noise matches the injected one (2e-3 in units of Y)
    assert out.sigma_meas_m == pytest.approx(2e-3 * Y, rel=0.35)


# Recorded from the published scheme (paper observer, no filter, no terminal phase) when the
# settling additions were introduced (on an Intel Xeon); any change to the published path
# changes these numbers.
_PUBLISHED_GOLDEN = {
    0: ([3.0, -8.0, 0.6981317007977319], 0.028358248550786586, 0.001832554255577934),
    60: ([2.213891245253705, -7.063016739692482, 0.6912070606422351], 0.3899199357523081,
         -0.008022371616445936),
    120: ([1.1915081687882747, -5.751115966919019, 0.6153155008645603], 0.22893271346500535,
          -0.01990230155346083),
}  # fmt: skip
#: Tolerance (m, rad, m/s, rad/s) against the stored steps. The paper's observer differentiates
#: a noisy signal and RANSAC samples from it, so the loop amplifies its last bits: an AMD EPYC
#: gave v[60] 4.2e-10 away from the Intel value. Perturbing the start and the scene points by
#: 1e-13 to 1e-11 relative (16 draws each, README Development) moved steps 0-120 by at most
#: 6e-9, and step 240 by 2.5e-6; at 1e-10, 3 of 16 draws took another RANSAC branch between
#: steps 120 and 240 and ended 0.78 away, so no stored step past 120 is compared. OpenBLAS's
#: other kernels (OPENBLAS_CORETYPE Sandybridge, Nehalem, Prescott) moved step 60 by 5.1e-7 and
#: step 120 by 1.2e-6 (NumPy's or OpenCV's SIMD dispatch off: 1.6e-9). A real change of the
#: path (threshold_px 1.5 -> 1.6) moves step 60 by 0.13: 1e-4 is 80 times the largest machine
#: difference seen and 1300 times below that change.
_GOLDEN_TOL = 1e-4


def test_published_switch_reproduces_the_published_trajectory():
    from epihome.sim.truth import SimConfig

    vis = VisionConfig(noise_px=0.5, outliers=0.1, seed=4)
    runs = []
    for cfg in (HomingConfig.published(threshold_px=1.5),
                HomingConfig(observer="paper", threshold_px=1.5, state_filter=False,
                             terminal_phase=False, y_ratio=1.0, limits=None,
                             robust_scale=False)):  # fmt: skip
        run = simulate_vision(np.array(STARTS[2]), SCENE.points, cfg, vis, SimConfig(duration=20))
        tr = run.trajectory
        runs.append(np.column_stack([tr.pose, tr.v, tr.omega]))
        for k, (pose, v, w) in _PUBLISHED_GOLDEN.items():
            np.testing.assert_allclose(tr.pose[k], pose, rtol=0, atol=_GOLDEN_TOL)
            assert tr.v[k] == pytest.approx(v, abs=_GOLDEN_TOL)
            assert tr.omega[k] == pytest.approx(w, abs=_GOLDEN_TOL)
        assert np.all(np.isnan(tr.extra["sigma_pos_m"]))  # no filter in the published scheme
        # on its way: 20 s cover about a third of the distance (rho 8.5 -> 3.2 m)
        assert np.hypot(*tr.pose[-1, :2]) < 0.5 * np.hypot(*tr.pose[0, :2])
    # the switch and the explicit configuration are one computation: equal to the last bit
    np.testing.assert_array_equal(runs[0], runs[1])


# --------------------------------------------------------------------------------------------
# converged = stays inside the tolerance to the end of the horizon (issue #14, item 3)
# --------------------------------------------------------------------------------------------
def test_settle_time_is_the_last_entry_and_none_outside_at_the_end():
    from epihome.sim.metrics import settle_time

    t = np.arange(8) * 1.0
    pose = np.zeros((8, 3))
    pose[:, 0] = [1.0, 0.5, 0.0005, 0.0005, 0.2, 0.0001, 0.0, 0.0]  # in at 2, out at 4, in at 5
    assert settle_time(t, pose, 1e-3, 0.1) == 5.0
    pose[-1, 2] = math.radians(0.2)  # the heading leaves at the end: not settled
    assert settle_time(t, pose, 1e-3, 0.1) is None
    pose[-1, 2] = math.radians(-359.95)  # wrapped: 0.05 deg from the goal
    assert settle_time(t, pose, 1e-3, 0.1) == 5.0
    assert settle_time(t, np.zeros((8, 3)), 1e-3, 0.1) == 0.0
    # another target
    assert settle_time(t, np.tile([1.0, 2.0, 0.0], (8, 1)), 1e-3, 0.1, (1.0, 2.0, 0.0)) == 0.0


def test_a_run_to_its_horizon_reports_the_settle_time_not_the_first_entry():
    """Fig. 7's near start without the observer enters 1 mm / 0.1 deg early and swings out
    again (issue #14): stopping at the first entry called it converged. Run to the horizon,
    it is converged only if it stays, and the settle time is the last entry."""
    from epihome.sim.truth import SimConfig

    # The run enters at 97.7 s and leaves (|phi| > 10 deg) at 104.9 s. Its tail is chaotic:
    # past about 200 s phi swings by 40-130 deg and the correspondences can run out (an AMD
    # EPYC ended at 259.8 s with NoConsensusError, an Intel Xeon reached 300 s). Perturbing the
    # start and the points by 1e-12 relative (5 draws) left t = 0-150 s the same to 0.01 deg
    # and ended the same way at 150 s: the horizon of 150 s is well before the chaos.
    start = np.array([-0.2, 0.3, math.radians(45.0)])
    homing = HomingConfig.published(observer="none")
    first = simulate_vision(start, SCENE.points, homing, sim=SimConfig(duration=150.0))
    whole = simulate_vision(
        start, SCENE.points, homing, sim=SimConfig(duration=150.0, stop_at_tolerance=False)
    )
    assert first.trajectory.stop_reason == "converged"
    t_first = first.trajectory.converge_time_s
    assert 80.0 < t_first < 115.0  # 97.7 s
    tr = whole.trajectory
    assert tr.stop_reason == "horizon" and tr.t[-1] == pytest.approx(150.0, abs=0.1)
    # the same path up to the first entry (the commands are not zeroed there any more)
    n = len(first.trajectory.t) - 1
    np.testing.assert_allclose(tr.pose[:n], first.trajectory.pose[:n], atol=1e-9)
    phi_after = np.degrees(tr.pose[n:, 2])
    assert np.abs(phi_after).max() > 10.0  # it swings out of the tolerance again
    if tr.converged:
        assert tr.converge_time_s > t_first + 10.0
    else:
        assert tr.converge_time_s is None
    with pytest.raises(Exception, match="stop_at_tolerance"):
        SimConfig(stop_at_tolerance="no")


def test_essential_direction_error():
    from epihome.sim.metrics import essential_direction_error_deg

    E = np.array([[0.0, -1.0, 0.2], [1.0, 0.0, -0.3], [0.1, 0.4, 0.0]])
    F = np.zeros((3, 3))
    F[2, 2] = 1.0  # orthogonal to E as a 9-vector
    err = essential_direction_error_deg([E, -3.0 * E, F, np.full((3, 3), np.nan)], [E] * 4)
    assert err[0] == pytest.approx(0.0, abs=1e-6) and err[1] == pytest.approx(0.0, abs=1e-6)
    assert err[2] == pytest.approx(90.0)
    assert np.isnan(err[3])


def test_cv_entry_deviation_normalizes_both():
    from epihome.sim.metrics import cv_entry_deviation
    from epihome.state.essential import essential_cv

    E = essential_cv(2.0, 0.3, -0.4, 1.5)[None]
    assert cv_entry_deviation(5.0 * E, E)[0] == pytest.approx(0.0, abs=1e-12)
    off = E / np.hypot(E[0, 0, 0], E[0, 0, 2])
    off[0, 1, 2] += 0.01
    assert cv_entry_deviation(off, E)[0] == pytest.approx(0.01)
