"""A base with a motor deadband: its model, the minimum-speed strategy, and the real
controller on it (epihome.robot.base, epihome.control.deadband)."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from epihome.control.deadband import MinimumSpeed
from epihome.control.law import Gains
from epihome.control.limits import RobotLimits, parse_deadband
from epihome.control.terminal import ALIGN, APPROACH, ARRIVED, TerminalPhase
from epihome.errors import InvalidParameterError
from epihome.perception.camera import PinholeCamera
from epihome.perception.scene import reference_scene
from epihome.pipeline.config import HomingConfig
from epihome.robot.base import BaseModel, SimulatedBase
from epihome.ros.params import configs_from_params, with_deadband
from epihome.sim.truth import SimConfig
from epihome.sim.vision import VisionConfig, simulate_vision

FAST = Gains(k_rho=0.12, k_phi=0.4, k_alpha=0.8)  # 4x the reference gains
BASE = BaseModel(v_min=0.05, omega_min=0.1)
DT = 1.0 / 12.0


# ---------------------------------------------------------------------- the base
def test_the_base_ignores_commands_below_its_minimums():
    v, w, mv, mw = BASE.apply([0.04, -0.06, 0.0, 0.3], [0.2, 0.05, -0.1, 0.0], [False] * 4,
                              [False] * 4)  # fmt: skip
    np.testing.assert_array_equal(v, [0.0, -0.06, 0.0, 0.3])
    np.testing.assert_array_equal(w, [0.2, 0.0, -0.1, 0.0])
    np.testing.assert_array_equal(mv, [False, True, False, True])
    assert BaseModel().ideal and not BASE.ideal


def test_static_friction_needs_more_to_start_than_to_keep_moving():
    sticky = BaseModel(v_min=0.05, omega_min=0.1, breakaway=1.5)
    base = SimulatedBase(sticky)
    assert base(0.06, 0.0) == (0.0, 0.0)  # from rest: 0.075 m/s needed
    assert base(0.08, 0.0) == (0.08, 0.0)  # breaks away
    assert base(0.06, 0.0) == (0.06, 0.0)  # moving: 0.05 m/s keeps it going
    assert base(0.04, 0.0) == (0.0, 0.0)  # stops
    assert base(0.06, 0.0) == (0.0, 0.0)  # from rest again


@pytest.mark.parametrize(
    "kw, match",
    [({"v_min": -0.1}, "v_min must be >= 0"), ({"breakaway": 0.5}, "breakaway must be a factor")],
)
def test_bad_base_settings_name_the_value(kw, match):
    with pytest.raises(InvalidParameterError, match=match):
        BaseModel(**kw)


def test_limits_take_a_deadband_below_their_maximums():
    lim = RobotLimits(v_min=0.05, omega_min=0.1)
    assert lim.has_deadband and "deadband" in lim.describe()
    assert not RobotLimits().has_deadband
    with pytest.raises(InvalidParameterError, match="must be below the maximums"):
        RobotLimits(v_max=0.5, v_min=0.6)
    with pytest.raises(InvalidParameterError, match="omega_min must be >= 0"):
        RobotLimits(omega_min=math.nan)
    assert parse_deadband("0.05,5.7") == pytest.approx((0.05, math.radians(5.7)))
    assert parse_deadband([0.05, 5.7, 1.2])[2] == 1.2
    with pytest.raises(InvalidParameterError, match="expected V_MIN,OMEGA_MIN_DEG"):
        parse_deadband("fast")


def test_the_node_parameters_and_flag_set_the_deadband():
    homing, _, _ = configs_from_params({"deadband": [0.13, 10.0]})
    assert homing.limits.v_min == 0.13 and homing.limits.omega_min == pytest.approx(0.1745, 1e-3)
    assert homing.limits.v_max == RobotLimits.p3dx().v_max  # on top of the robot's limits
    with pytest.raises(InvalidParameterError, match="--deadband: limits are none"):
        with_deadband(HomingConfig(limits=None), "0.05,5", "--deadband")


# ---------------------------------------------------------------------- the strategy
def strategy():
    s = MinimumSpeed(0.05, 0.1)
    s.tick(0.0)
    s.tick(DT)
    return s


def test_the_approach_keeps_the_law_s_direction_at_the_minimum():
    s = strategy()
    assert s.dt == pytest.approx(DT)
    # v: lifted with the law's sign while the distance ahead exceeds half a period's travel
    assert s(0.01, 0.0, 0.1, 0.0, 0.0, APPROACH) == (0.05, 0.0)
    assert s(-0.01, 0.0, 0.1, math.pi, 0.0, APPROACH) == (-0.05, 0.0)
    half = 0.5 * 0.05 * DT
    assert s(0.001, 0.0, 0.9 * half, 0.0, 0.0, APPROACH)[0] == 0.0  # would overshoot more
    assert s(0.001, 0.0, 0.1, math.pi / 2, 0.0, APPROACH)[0] == 0.0  # nothing ahead: turn
    # omega: the nearest rotation the base can make
    assert s(0.2, 0.06, 1.0, 0.0, 0.0, APPROACH) == (0.2, 0.1)
    assert s(0.2, -0.04, 1.0, 0.0, 0.0, APPROACH) == (0.2, 0.0)
    assert s(0.2, 0.5, 1.0, 0.0, 0.0, APPROACH) == (0.2, 0.5)  # above the minimum: as is


def test_the_alignment_turns_at_the_minimum_and_stops_within_half_a_turn_step():
    s = strategy()
    half = 0.5 * 0.1 * DT
    assert s(0.0, -0.01, 0.0, 0.0, 0.02, ALIGN) == (0.0, -0.1)
    assert s(0.0, 0.01, 0.0, 0.0, -0.02, ALIGN) == (0.0, 0.1)
    assert s(0.0, -0.001, 0.0, 0.0, 0.9 * half, ALIGN) == (0.0, 0.0)
    assert s(0.03, 0.2, 0.0, 0.0, 0.3, ARRIVED) == (0.0, 0.0)
    assert s.quanta() == pytest.approx((0.05 * DT, half))


def test_the_terminal_phase_enters_and_arrives_where_the_base_can_place_the_robot():
    term = TerminalPhase(confirm_steps=2, min_radius_m=5e-4)
    for _ in range(2):  # 3 mm: outside 0.5 mm, inside one period's travel (4.2 mm)
        _, _, mode = term(3e-3, 0.0, 0.003, 0.0, 0.0, floor_m=0.05 * DT)
    assert mode == ALIGN
    for _ in range(3):  # 0.2 deg: outside 0.05 deg, inside 1.25 x half a turn step
        v, w, mode = term(3e-3, 0.0, math.radians(0.2), 0.0, 0.0, 0.05 * DT, 0.5 * 0.1 * DT)
    assert mode == ARRIVED and (v, w) == (0.0, 0.0)


# ---------------------------------------------------------------------- the loop
def run(strategy_on: bool, start=(3.0, -8.0, 40.0), noise_px=0.5):
    limits = RobotLimits(v_min=0.05, omega_min=0.1) if strategy_on else RobotLimits()
    cfg = HomingConfig.ours(gains=FAST, limits=limits, threshold_px=1.5, seed=1)
    s = np.array([start[0], start[1], math.radians(start[2])])
    vision = VisionConfig(camera=PinholeCamera.reference(), noise_px=noise_px, seed=1)
    return simulate_vision(s, reference_scene(0).points, cfg, vision,
                           SimConfig(duration=150.0, base=BASE)).trajectory  # fmt: skip


def test_with_the_strategy_the_controller_arrives_on_the_deadband_base():
    tr = run(True)
    m = tr.metrics()
    assert tr.stop_reason == "arrived", tr.stop_reason
    # one period's travel (4.2 mm) and half a turn step (0.24 deg) at 12 Hz, with noise
    assert m["final_position_error_m"] < 0.01 and m["final_heading_error_deg"] < 0.3
    # the base executed only what it can: nothing between 0 and its minimums
    v, w = np.abs(tr.v), np.abs(tr.omega)
    assert not np.any((v > 0) & (v < 0.05)) and not np.any((w > 0) & (w < 0.1))
    # at the goal (inside 1 cm), the heading, once within one turn step, stays within it:
    # the alignment never overshoots by more than one period
    near = np.flatnonzero(np.hypot(tr.pose[:, 0], tr.pose[:, 1]) < 0.01)[0]
    phi = np.abs(np.degrees(tr.pose[near:, 2]))
    inside = np.flatnonzero(phi < math.degrees(0.1 * DT))
    assert len(inside) and phi[inside[0] :].max() < math.degrees(0.1 * DT)


def test_without_it_the_same_base_stops_short_and_the_controller_says_so():
    tr = run(False)
    err = tr.metrics()["final_position_error_m"]
    # v = k_rho rho cos(alpha) < 0.05 m/s from 0.42 m in: the base stops there
    assert 0.3 < err < 0.5, err
    # the robot does not move as commanded: the jump check stops it with the reason
    assert tr.stop_reason.startswith("estimate jumped"), tr.stop_reason


def test_sim_robot_refuses_a_bad_deadband():
    r = subprocess.run([sys.executable, "-m", "epihome.cli", "sim-robot", "--start", "0,-1,0",
                        "--deadband", "0.05"], capture_output=True, text=True)  # fmt: skip
    assert r.returncode == 2 and "--deadband" in r.stderr and "V_MIN,OMEGA_MIN_DEG" in r.stderr


def test_the_limiter_ramps_through_the_deadband_in_one_step():
    """From rest, 0.3 m/s^2 over 1/12 s allows 0.025 m/s, which the base ignores: the command
    goes to the base's minimum instead; back to 0, it stops rather than sending 0.01."""
    from epihome.control.limits import CommandLimiter

    lim = CommandLimiter(RobotLimits(alpha_max=0.6, v_min=0.05, omega_min=0.1))
    lim.reset(0.0)
    first = lim.limit(0.3, 0.2, DT)  # the slew allows 0.025 m/s and 0.05 rad/s
    assert (first.v, first.omega) == (0.05, 0.1)  # the minimum towards the request
    assert lim.limit(0.0, 0.05, 1.5 * DT).omega == 0.0  # a request below the minimum: 0
    lim.limit(0.06, 0.1, 2 * DT)
    down = lim.limit(0.0, 0.0, 2.2 * DT)
    assert (down.v, down.omega) == (0.0, 0.0)  # not 0.035 and 0.01: the base would ignore them
    ideal = CommandLimiter(RobotLimits())
    ideal.reset(0.0)
    assert ideal.limit(0.3, 0.0, DT).v == pytest.approx(0.025)  # no deadband: the slew alone
