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
