"""The report's "Against the paper" rows (issue #24): each verdict follows from the numbers in
its row, so other numbers give another verdict."""

from __future__ import annotations

import math

import numpy as np
import pytest

from epihome.control.law import Gains
from epihome.experiments.claims import (
    AGREES,
    DIFFERS,
    NOT_TESTED,
    calibration_claims,
    certificate_claims,
    law_grid_claims,
    observer_claims,
    resting_point_claim,
    robot_claim,
    sign_claim,
)
from epihome.experiments.law_grid import LawGridCase
from epihome.sim.metrics import oscillation, trajectory_spread
from epihome.sim.truth import SimConfig, Trajectory, simulate_truth


def _traj(t_end: float = 100.0, converged: bool = True, settle: float | None = 50.0,
          phi: np.ndarray | None = None, rho: np.ndarray | None = None,
          rho_hat: np.ndarray | None = None, stop: str = "horizon") -> Trajectory:  # fmt: skip
    t = np.arange(0.0, t_end, 1.0)
    n = len(t)
    rho = np.linspace(1.0, 0.0, n) if rho is None else rho
    phi = np.zeros(n) if phi is None else phi
    state = np.column_stack([rho, np.zeros(n), phi])
    pose = np.column_stack([np.zeros(n), -rho, phi])
    extra = {} if rho_hat is None else {"rho_hat_m": rho_hat}
    return Trajectory(t, pose, state, np.zeros(n), np.zeros(n), 0.0, converged,
                      settle if converged else None, stop, 1.0, extra)  # fmt: skip


# ------------------------------------------------------------------------ certificates
def test_the_certificate_rows_agree_with_the_papers_figures():
    rows = {c.item: c for c in certificate_claims(Gains.reference())}
    for item in ("lambda_max(P), reference gains", "left side of (57), global",
                 "left side of (58), unknown scale", "rho0 bound"):  # fmt: skip
        assert rows[item].verdict == AGREES, rows[item]


def test_prop2_differs_at_the_reference_gains_for_their_resting_point():
    """k_alpha = 2 k_phi: (rho, -pi/2, -pi) is a resting point, so "global" fails for the
    wrapped angles although (57) holds."""
    row = resting_point_claim(Gains.reference())
    assert row.verdict == DIFFERS
    assert "unwrapped" in row.note and "(2 m, -90, -180 deg)" in row.ours
    # k_alpha != 2 k_phi: omega = k_alpha pi/2 - k_phi pi is not zero there, no resting point
    other = resting_point_claim(Gains(0.03, 0.1, 0.25), hold_s=5.0)
    assert other.verdict == AGREES, other


def test_the_papers_sign_of_E_cv_32_is_found_wrong_from_known_poses():
    row = sign_claim()
    assert row.verdict == DIFFERS and "sign error" in row.note
    assert "max entry error 0e+00" in row.ours or "e-1" in row.ours  # exact to rounding


# ------------------------------------------------------------------------ Fig. 3
def _case(alpha_star: str, phi0: float = 90.0, behind_cusps: int = 0, behind_max: int = 0,
          path: float = 5.0) -> LawGridCase:  # fmt: skip
    from pathlib import Path

    return LawGridCase(phi0, alpha_star, 24, 24, behind_max, 100.0, 1e-3, Path("x.png"),
                       n_behind=10, n_behind_with_cusps=behind_cusps,
                       behind_median_path_length_m=path, behind_max_cusps=behind_max)  # fmt: skip


def test_fig3_the_rule_with_cusps_left_is_not_no_cusps():
    """Issue #24 item 3: at phi(0) = 90 deg the rule leaves 4 of 10 starts behind with a cusp;
    "no cusps" must then read "differs" and say how many."""
    zero = _case("0", behind_cusps=6, behind_max=1, path=7.23)
    rule = _case("rule", behind_cusps=4, behind_max=1, path=4.98)
    rows = {c.item: c for c in law_grid_claims([zero, rule])}
    rule_row = rows["Fig. 3, phi(0) = 90 deg, the alpha* rule from behind (z < 0)"]
    assert rule_row.verdict == DIFFERS and "4 of 10 keep a cusp" in rule_row.note
    several = rows["Fig. 3, phi(0) = 90 deg, alpha* = 0 from behind (z < 0)"]
    assert several.verdict == DIFFERS and "at most 1 cusp per path" in several.note
    # the claim as made: the rule leaves none, and alpha* = 0 has several
    made = [_case("0", behind_cusps=6, behind_max=3, path=7.2), _case("rule", path=5.0)]
    rows = {c.item: c for c in law_grid_claims(made)}
    assert all(c.verdict == AGREES for c in rows.values()), rows


def test_fig3_rows_use_the_papers_side_behind_the_target(tmp_path):
    from epihome.experiments.law_grid import run_law_grid

    cases = run_law_grid(tmp_path, config=SimConfig(duration=900.0), n_per_side=5)
    by = {(c.phi0_deg, c.alpha_star): c for c in cases}
    # behind = z < 0: alpha* = 0 forced turns back once from every such start at phi(0) = 0
    assert by[(0.0, "0")].n_behind_with_cusps == 10 and by[(0.0, "0")].behind_max_cusps == 1
    assert by[(0.0, "rule")].n_behind_with_cusps == 0
    assert by[(90.0, "rule")].n_behind_with_cusps == 4  # measured: 4 of 10 keep one cusp
    rows = {c.item: c for c in law_grid_claims(cases)}
    assert rows["Fig. 3, phi(0) = 0 deg, the alpha* rule from behind (z < 0)"].verdict == AGREES
    assert rows["Fig. 3, phi(0) = 90 deg, the alpha* rule from behind (z < 0)"].verdict == DIFFERS


# ------------------------------------------------------------------------ Figs. 7-8
def test_the_near_start_without_observer_that_diverges_differs():
    far, near = (-2.0, 5.0, 45.0), (-0.2, 0.3, 45.0)
    phi = np.radians(40.0) * np.cos(np.arange(0.0, 300.0) / 10.0) * np.linspace(1, 3.3, 300)
    runs = {
        far: {"paper": _traj(300.0, settle=150.0), "none": _traj(300.0, settle=250.0)},
        near: {"paper": _traj(300.0, settle=90.0),
               "none": _traj(300.0, converged=False, phi=phi, stop="estimate failed")},
    }  # fmt: skip
    rows = {c.item: c for c in observer_claims(runs, Gains.reference())}
    near_none = rows["Figs. 7-8, start (-0.2, 0.3, 45), rho0 = 0.36 m, no observer"]
    assert near_none.verdict == DIFFERS and "diverges" in near_none.note
    assert "changes sign" in near_none.ours and "estimate failed" in near_none.ours
    assert rows["Figs. 7-8, start (-2, 5, 45), rho0 = 5.39 m, no observer"].verdict == AGREES
    assert rows["Figs. 7-8, the observer"].verdict == AGREES
    region = rows["stability region enlarged by the observer (rho0 < 0.3939)"]
    assert region.verdict == AGREES and "(58) fails" in region.ours
    # stable after all: the near start "oscillates but is stable" agrees
    runs[near]["none"] = _traj(300.0, settle=280.0, phi=np.radians(10.0) * np.cos(
        np.arange(0.0, 300.0) / 10.0))  # fmt: skip
    rows = {c.item: c for c in observer_claims(runs, Gains.reference())}
    assert rows["Figs. 7-8, start (-0.2, 0.3, 45), rho0 = 0.36 m, no observer"].verdict == AGREES
    # slower with the observer: "faster with the observer" differs
    runs[far]["paper"] = _traj(300.0, settle=260.0)
    rows = {c.item: c for c in observer_claims(runs, Gains.reference())}
    assert rows["Figs. 7-8, the observer"].verdict == DIFFERS


def test_prop3_reads_the_observers_error_decay():
    t = np.arange(0.0, 300.0)
    rho = np.linspace(1.0, 0.0, 300)
    decays = rho + 0.5 * np.exp(-t / 5.0)
    runs = {(-2.0, 5.0, 45.0): {"paper": _traj(300.0, rho=rho, rho_hat=decays)}}
    row = next(c for c in observer_claims(runs, Gains.reference()) if c.item.startswith("Prop. 3"))
    assert row.verdict == AGREES, row
    runs[(-2.0, 5.0, 45.0)]["paper"] = _traj(300.0, rho=rho, rho_hat=rho + 0.05)
    row = next(c for c in observer_claims(runs, Gains.reference()) if c.item.startswith("Prop. 3"))
    assert row.verdict == DIFFERS
    runs[(-2.0, 5.0, 45.0)]["paper"] = _traj(30.0, rho=rho[:30], rho_hat=rho[:30])
    row = next(c for c in observer_claims(runs, Gains.reference()) if c.item.startswith("Prop. 3"))
    assert row.verdict == NOT_TESTED


def test_oscillation_counts_sign_changes_and_the_peak_after_the_first():
    t = np.linspace(0.0, 10.0, 1001)
    phi = np.sin(2 * np.pi * t / 4.0) * (1 + t / 10.0)  # zeros at 2, 4, 6, 8 s inside
    o = oscillation(t, phi)
    assert o["sign_changes"] == 4 and o["peak_t_s"] == pytest.approx(9.0, abs=0.1)
    assert o["peak_deg"] == pytest.approx(math.degrees(1 + 9.0 / 10.0), rel=0.02)
    assert oscillation(t, np.full_like(t, 0.3))["sign_changes"] == 0


# ------------------------------------------------------------------------ Fig. 10
def _rec(value: float, settle: float | None, pos: float = 1e-4, phi: float = 0.05) -> dict:
    return {"value": value, "settle_time_s": settle, "final_position_error_m": pos,
            "final_phi_deg": phi, "final_heading_error_deg": abs(phi)}  # fmt: skip


def test_fig10_y0_is_scored_on_superposition_and_the_robust_rows_are_in_the_note():
    base = simulate_truth([3.0, -8.0, math.radians(40.0)], config=SimConfig(duration=60.0))
    same = [base, base, base]
    lin = [_rec(v, 300.0) for v in (-10.0, 0.0, 10.0)]
    robust = [_rec(-10.0, None, 3.2, 131.0), _rec(0.0, 300.0), _rec(10.0, 300.0)]
    (row,) = calibration_claims("calib_y0", lin, robust, same)
    assert row.paper == "the plots for every y0 are superposed"
    assert row.verdict == AGREES and "1 of 3" not in row.note
    assert "robust upright solver 2 of 3 settle (-10 px: 3.2 m, 131 deg)" in row.note
    moved = SimConfig(duration=60.0)
    other = simulate_truth([3.0, -8.0, math.radians(45.0)], config=moved)
    (row,) = calibration_claims("calib_y0", lin, robust, [base, other, base])
    assert row.verdict == DIFFERS
    assert trajectory_spread([base, other])["phi_deg"] == pytest.approx(5.0, abs=0.01)


def test_fig10_x0_plus_10_compares_the_size_of_the_heading_error_not_its_sign():
    lin = [_rec(-10.0, None, 0.004, 1.8), _rec(0.0, 300.0), _rec(10.0, None, 0.004, -1.81)]
    rows = {c.item: c for c in calibration_claims("calib_x0", lin, [])}
    plus = rows["Fig. 10, x0 = +10 px"]
    assert "no sign given" in plus.paper and plus.verdict == AGREES
    assert "signed -1.81: epihome's convention" in plus.ours
    lin[2] = _rec(10.0, None, 0.004, +1.81)
    assert {c.item: c for c in calibration_claims("calib_x0", lin, [])}[
        "Fig. 10, x0 = +10 px"].verdict == AGREES  # fmt: skip


def test_fig10_focal_note_names_every_robust_run_that_fails():
    lin = [_rec(f, 200.0) for f in (3.0, 6.0, 9.0)]
    robust = [_rec(3.0, None, 7.3, 40.0), _rec(6.0, 250.0), _rec(9.0, None, 0.4, 3.0)]
    (row,) = calibration_claims("calib_focal", lin, robust)
    assert row.verdict == AGREES
    assert row.note == ("with the robust upright solver 1 of 3 settle (3 mm: 7.3 m, 40 deg, "
                        "9 mm: 0.4 m, 3 deg)")  # fmt: skip


# ------------------------------------------------------------------------ Figs. 12-13
def test_a_robot_row_is_scored_only_where_the_true_state_law_has_settled():
    """Issue #24 item 1: at a 120 s cut-off the true-state law itself was 4.7-8.1 cm away, so
    "4.5 cm, agrees" measured a transient; now such a row is "not tested"."""
    rec = {"final_position_error_m": 0.045, "final_heading_error_deg": 1.0,
           "stop_reason": "time limit"}  # fmt: skip
    run = _traj(120.0, converged=False, rho=np.linspace(1.6, 0.045, 120))
    cut = _traj(120.0, converged=False, rho=np.linspace(1.6, 0.047, 120))
    row = robot_claim("(-0.4, -1.6, -10)", "ours", rec, run, cut, 30.0)
    assert row.verdict == NOT_TESTED and "transient" in row.note and "33 frames/s" in row.ours
    truth = _traj(300.0, settle=250.0)
    run = _traj(300.0, converged=False, rho=np.linspace(1.6, 0.012, 300))
    done = dict(rec, stop_reason="arrived", final_position_error_m=0.012)
    row = robot_claim("(-0.4, -1.6, -10)", "ours", done, run, truth, 30.0)
    assert row.verdict == AGREES and row.note == "" and "settled at 250.0 s" in row.ours
    assert robot_claim("(-0.4, -1.6, -10)", "ours", done, run, truth, 100.0).note == (
        "slower than 12 Hz")  # fmt: skip


def test_a_robot_row_says_why_it_is_off_from_its_own_numbers():
    truth = _traj(300.0, settle=250.0)
    rho = np.linspace(1.6, 0.35, 300)
    stalled = _traj(300.0, converged=False, rho=rho, rho_hat=np.linspace(1.0, 0.0, 300))
    far = {"final_position_error_m": 0.35, "final_heading_error_deg": 12.0,
           "stop_reason": "time limit"}  # fmt: skip
    row = robot_claim("(0.8, -2, 20)", "published", far, stalled, truth, 7.0)
    assert row.verdict == DIFFERS
    assert "the law's rho went to 0.000 m with the robot 0.350 m away, so v = 0" in row.note
    assert "the heading is left off" in row.note
    assert "the law's rho 0.000 m" in row.ours
