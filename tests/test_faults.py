"""The fault campaign (issue #10): every fault ends arrived within bounds or stopped with a
reason, never a false "arrived"; |v| stays within v_max and 1.5 x the ground-truth law's peak
+ 0.05 m/s, and |omega| within omega_max and 1.5 x its peak + 0.05 rad/s. The default suite
runs each fault once (4x the reference gains, one start per fault, the issue's reproductions
among them); ``-m slow`` runs the whole campaign."""

from __future__ import annotations

import math
import os

import pytest

from epihome.control.law import Gains
from epihome.errors import InvalidParameterError
from epihome.experiments.faults import (
    ARRIVE_BOUND_M,
    CASES,
    STARTS,
    FaultResult,
    fault_table,
    run_campaign,
    run_case,
)

FAST = Gains(k_rho=0.12, k_phi=0.4, k_alpha=0.8)  # same ratios: same certificates
BY_NAME = {c.name: c for c in CASES}
# one start per fault (the reproductions: focal 9 mm from (3, -8, 40) "arrived" 0.63 m
# away before; focal 3 and 4.5 mm from (-4, -6, -50) commanded 407 and 61.9 m/s)
QUICK = {
    "50% outliers": 1, "2 px noise": 2, "focal 3 mm": 0, "focal 4.5 mm": 0, "focal 7.5 mm": 0,
    "focal 9 mm": 2, "x0 +10 px": 2, "x0 -10 px": 0, "y0 +10 px": 1, "y0 -10 px": 2,
    "every 3rd frame dropped": 0, "+-20 ms jitter": 1, "one stamp 1 s back": 2,
    "all tracks lost 1 s": 0, "focal 4.5 mm, images (true 3)": 1,
}  # fmt: skip
# in the whole campaign only (-m slow): the occluder also runs in tests/test_image_loop.py
SLOW_ONLY = {"occluder", "focal 2.25 mm, images (true 3)"}


def _check(r: FaultResult) -> None:
    assert r.peak_v <= r.v_bound + 1e-12, (r.case, r.peak_v, r.v_bound)
    assert r.peak_omega <= r.omega_bound + 1e-12, (r.case, r.peak_omega, r.omega_bound)
    assert r.outcome != "time limit", r
    if r.outcome == "arrived":
        assert r.final_error_m <= ARRIVE_BOUND_M and abs(r.final_heading_deg) <= 2.0, r
    else:
        assert r.outcome == "converged" or r.reason, r
    assert r.passed


def test_every_fault_is_in_the_quick_campaign_or_the_slow_one():
    assert set(QUICK) | SLOW_ONLY == set(BY_NAME) and not set(QUICK) & SLOW_ONLY


POINT_FAULTS = [n for n, c in BY_NAME.items() if c.loop == "points" and n != "focal 9 mm"]


@pytest.mark.parametrize("name", POINT_FAULTS)
def test_fault_points(name):
    r = run_case(BY_NAME[name], STARTS[QUICK[name]], FAST, duration_s=150.0)
    _check(r)
    if name.startswith("focal"):
        # found long before the goal: by the inlier fraction, or by a state that jumps away
        # from the commanded motion (7.5 mm from (-4, -6, -50 deg) at 4x: 0.33 m of 2.2 m)
        assert r.reason.startswith(("tracks inconsistent", "estimate jumped")), r
        assert r.final_error_m > 1.0, r
    if name.startswith(("x0", "y0")):
        # x0 off by 10 px: 1-2 cm from the goal the bearing swung, the robot turned 137-144
        # deg and lost the scene ("too few"); the alignment now starts on the image
        assert r.outcome in ("arrived", "converged"), r


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_focal_9_mm_is_no_longer_a_false_arrival(seed):
    case, start = BY_NAME["focal 9 mm"], STARTS[QUICK["focal 9 mm"]]
    # the arrival check alone (without the consistency and the jump stops, which end these
    # runs first): no run says "arrived" away from the goal. It does not keep the robot
    # safe: measured on these four seeds, three turn at up to the 100 deg/s limit on the
    # drifting estimate until the scene is lost (0.26-0.67 m out) and one arrives 1.7 cm out
    r = run_case(case, start, FAST, duration_s=150.0, min_inlier_retention=None,
                 max_state_jump=None, seed=seed)  # fmt: skip
    assert r.outcome != "time limit", r
    assert r.outcome != "arrived" or r.final_error_m <= ARRIVE_BOUND_M, r
    # the default checks stop it early and bounded
    r = run_case(case, start, FAST, duration_s=150.0, seed=seed)
    _check(r)
    assert r.reason.startswith("tracks inconsistent"), r


def test_fault_all_tracks_lost_for_one_second_images():
    # 8x the reference gains: the rendered run arrives in about half the time of FAST's
    faster = Gains(k_rho=0.24, k_phi=0.8, k_alpha=1.6)
    r = run_case(BY_NAME["all tracks lost 1 s"], STARTS[0], faster, duration_s=150.0)
    _check(r)
    # the controller's "arrived", or the simulation's "converged" (the true state inside the
    # tolerance first): which comes first is a matter of one frame (a 1e-12 relative nudge of
    # the start turned one into the other, README Development); both end at the goal
    assert r.outcome in ("arrived", "converged"), r
    assert r.extra["points_reacquired"] > 0  # it found them again


@pytest.mark.parametrize(
    "name,start",
    [("x0 -10 px", 2), ("2 px noise", 1)],
    ids=["leaving-the-terminal-phase", "aligning"],
)
def test_the_end_of_a_run_turns_no_faster_than_the_law_at_the_reference_gains(name, start):
    """At the reference gains the omega bound is 0.076-0.109 rad/s. x0 -10 px from (3, -8,
    40): 1.8 mm from the goal the terminal phase let go and the law, with its bearing 173 deg
    off, turned at 0.144 rad/s; 2 px noise from (-2, -10, 0): the alignment of a 28 deg
    heading error at k_align 0.3 1/s turned at 0.146 rad/s. Now 0.017 and 0.050."""
    r = run_case(BY_NAME[name], STARTS[start], Gains(), duration_s=450.0)
    _check(r)
    assert r.outcome == "arrived", r


def test_a_wrong_focal_length_in_the_image_loop_stops_before_it_spins():
    """Issue #23: the controller's focal length 1.5 x the rendered camera's. The tracks keep
    95 % inliers (no "tracks inconsistent"); near the goal the state drifted from the motion,
    the filter re-initialized on it (rho 35 % lower, alpha -176 -> 83 deg) and omega reached
    1.195 rad/s (bound 0.287). The jump is now refused; with the target-view reading (#26:
    bearing and heading from the target image while it has a baseline) the run arrives
    instead, 1.4 cm from the goal (0.05 deg), turning at most 0.13 rad/s."""
    r = run_case(BY_NAME["focal 4.5 mm, images (true 3)"], STARTS[1], FAST, duration_s=150.0)
    _check(r)
    stopped = r.outcome == "stopped" and r.reason.startswith("estimate jumped")
    assert stopped or (r.outcome == "arrived" and r.final_error_m < 0.03), r
    assert r.peak_omega < 0.5 * r.omega_bound, r


@pytest.mark.skipif(
    bool(os.environ.get("EPIHOME_TEST_PERTURB")),
    reason="the campaign's workers are spawned: the test process's perturbation does not reach "
    "them, so the two sides differ by it (without it the comparison is exact)",
)
def test_campaign_runs_in_processes_as_in_one():
    cases, starts = [BY_NAME["one stamp 1 s back"]], STARTS[:2]
    one = run_campaign(cases, starts, FAST, duration_s=12.0)
    two = run_campaign(cases, starts, FAST, duration_s=12.0, jobs=2)
    assert one == two and [r.start for r in two] == list(starts)
    with pytest.raises(InvalidParameterError, match="jobs"):
        run_campaign(cases, starts, jobs=0)


def test_fault_table_has_one_row_per_run():
    rows = [
        FaultResult("x", (1.0, 2.0, 3.0), "arrived", "", 0.01, 0.1, 0.2, 0.3),
        FaultResult("y", (1.0, 2.0, 3.0), "stopped", "too few correspondences: 2", 1.0,
                    math.nan, 0.4, 0.3),
    ]  # fmt: skip
    table = fault_table(rows).splitlines()
    assert len(table) == 4 and "| yes |" in table[2] and "| NO |" in table[3]
    assert "stopped: too few correspondences" in table[3]
    assert "peak abs(omega) / bound" in table[0] and "0.000 / inf rad/s" in table[2]
    spin = FaultResult("z", (1.0, 2.0, 3.0), "stopped", "why", 1.0, 0.0, 0.1, 0.3, 1.2, 0.29)
    assert not spin.turn_ok and not spin.passed  # within the speed bound, spinning


@pytest.mark.slow
@pytest.mark.parametrize("start", STARTS)
@pytest.mark.parametrize("name", list(BY_NAME))
def test_fault_campaign_reference_gains(name, start):
    _check(run_case(BY_NAME[name], start, Gains(), duration_s=450.0))
