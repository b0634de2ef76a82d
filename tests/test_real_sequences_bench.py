"""benchmarks/real_sequences.py: scores a real segment against its truth and its baseline, and
says so (exit 0) when the development recordings are absent."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location(
    "real_sequences", ROOT / "benchmarks" / "real_sequences.py"
)
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)  # type: ignore[union-attr]
SEQ = bench.DATA / "kitti06_000000-000050"


def test_absent_data_is_said_and_not_an_error(tmp_path, capsys):
    assert bench.main(["--data", str(tmp_path / "none")]) == 0
    assert "no development recordings" in capsys.readouterr().out


def test_errors_are_taken_modulo_360():
    import numpy as np

    assert bench._err_deg(np.array([179.0, -170.0]), np.array([-179.0, 170.0])).tolist() == [
        pytest.approx(2.0),
        pytest.approx(20.0),
    ]


@pytest.mark.skipif(not SEQ.is_dir(), reason="the development recordings (../shared) are absent")
def test_a_straight_segment_is_scored_next_to_its_baseline():
    r = bench.run_segment(SEQ, "straight_031-050")
    assert r["frames"] == 19 and 0 <= r["with_state"] <= 19  # the goal frame is not scored
    b = r["baseline"]
    assert b["frames"] == 19 and b["psi_med"] == pytest.approx(0.15, abs=0.02)
    assert r["psi_med"] >= 0.0 and r["x_real_time"] > 0.0
    assert "| kitti06 straight_031-050 |" in bench.table([r])
    # issue #26: the target view's reading holds on real imagery (measured 0.20-0.29 deg of
    # bearing and 0.02 deg of heading, median; the baseline 0.15 and 0.01), and no wrong state
    # is reported as good; the bounds leave room for other OpenCV builds
    assert r["with_state"] >= 0.9 * r["frames"] and r["wrong_ok"] == 0
    assert r["psi_med"] < 0.6 and r["phi_med"] < 0.3 and r["psi_p90"] < 2.0


@pytest.mark.skipif(
    not (bench.DATA / "kitti01_000000-000050").is_dir(),
    reason="the development recordings (../shared) are absent",
)
def test_a_hard_segment_reports_no_wrong_state_as_good():
    """in_turn_hard (KITTI 01, inside the curve, little texture): the first views agree on a
    wrong pose by chance (the baseline is 55-154 deg off on its first 5 frames). Those states
    are refused (not initialized, or unconfirmed), never "ok"."""
    r = bench.run_segment(bench.DATA / "kitti01_000000-000050", "in_turn_hard_016-035")
    assert r["wrong_ok"] == 0, r
    assert r["with_state"] >= 10


@pytest.mark.skipif(
    not (bench.DATA / "kitti01_000000-000050").is_dir(),
    reason="the development recordings (../shared) are absent",
)
def test_with_odometry_no_coasted_state_is_wrong_either():
    """The same segment with the truth's velocities as odometry, the scale still the prior
    (3-4x off): the filter's predicted steps are that uncertain, so correct readings pass its
    gate, and a prediction that no longer knows the bearing stops the robot. Before, 11
    frames coasted "ok" 115-175 deg off the bearing."""
    r = bench.run_segment(bench.DATA / "kitti01_000000-000050", "in_turn_hard_016-035", "truth")
    assert r["wrong_ok"] == 0 and r["wrong_coasted"] == 0, r
    assert r["with_state"] >= 5, r


@pytest.mark.skipif(
    not (bench.DATA / "kitti01_000000-000050").is_dir(),
    reason="the development recordings (../shared) are absent",
)
def test_a_fast_turn_keeps_its_state_on_every_frame():
    """in_turn (KITTI 01, 1 m and several degrees a frame, tracks moving 34 px a frame): each
    frame is matched to the target afresh (redetect_flow_px). Measured 19 of 19 frames with a
    state, psi 0.25 / 2.07 deg (median / p90), phi 0.12 / 0.50; the floors of issue #26 are
    the baseline's median + 0.1 (0.40, 0.26) and 2x its p90 + 0.2 (4.02, 1.06)."""
    r = bench.run_segment(bench.DATA / "kitti01_000000-000050", "in_turn_001-020")
    assert r["with_state"] >= 18 and r["wrong_ok"] == 0, r
    assert r["psi_med"] <= 0.40 and r["psi_p90"] <= 4.02, r
    assert r["phi_med"] <= 0.26 and r["phi_p90"] <= 1.06, r
