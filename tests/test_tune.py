"""epihome tune: the fastest certified gains (epihome.experiments.tune)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from epihome.control.law import Gains
from epihome.errors import InvalidParameterError
from epihome.experiments.tune import certified_scale, margins, settle_median_s, tune

PUBLISHED = np.array([[-4.0, -6.0, -50.0], [-2.0, -10.0, 0.0], [3.0, -8.0, 40.0]])


@pytest.mark.parametrize("shape", [Gains(0.01, 0.03, 0.07), Gains(0.01, 0.3, 0.5),
                                   Gains(0.01, 0.005, 0.2)])  # fmt: skip
def test_the_certified_scale_puts_the_binding_certificate_at_the_margin(shape):
    """Both Lyapunov left sides grow in proportion to a common scale of the gains: at s* the
    tighter one sits at the margin, just above s* it fails."""
    s = certified_scale(shape, 0.05)
    at = margins(Gains(shape.k_rho * s, shape.k_phi * s, shape.k_alpha * s))
    assert min(at["global"], at["scaled"]) == pytest.approx(0.05, abs=1e-9)
    assert at["local"] > 0
    above = margins(Gains(shape.k_rho * s * 1.01, shape.k_phi * s * 1.01, shape.k_alpha * s * 1.01))
    assert min(above["global"], above["scaled"]) < 0.05
    assert certified_scale(Gains(0.01, 0.02, 0.02), 0.05) == 0.0  # fails the local certificate


def test_tune_finds_certified_gains_faster_than_the_published_ones():
    res = tune(PUBLISHED, margin=0.05, v_max=0.75, omega_max=math.radians(100), grid=3)
    m = res.margins
    assert m["local"] > 0 and m["global"] >= 0.05 - 1e-9 and m["scaled"] >= 0.05 - 1e-9
    assert res.n_evaluated == 18 and res.n_starts == 3
    # published gains: about 305 s from these starts; tuned: at least 15 % faster
    assert 290 < res.reference_settle_median_s < 320
    assert res.speedup > 1.15
    starts = PUBLISHED.copy()
    starts[:, 2] = np.radians(starts[:, 2])
    from epihome.control.law import Saturation

    again = settle_median_s(res.gains, starts, Saturation(0.75, math.radians(100)), 900.0)
    assert again == pytest.approx(res.settle_median_s)


def test_tune_says_what_to_change_when_nothing_is_certified_in_time():
    with pytest.raises(InvalidParameterError, match="lengthen the horizon"):
        tune(PUBLISHED, horizon_s=30.0, grid=2)
    with pytest.raises(InvalidParameterError, match="margin"):
        tune(PUBLISHED, margin=1.0)


def test_cli_tunes_and_verifies_by_a_sweep(tmp_path):
    r = subprocess.run([sys.executable, "-m", "epihome.cli", "tune", "--grid", "3", "--out",
                        str(tmp_path)], capture_output=True, text=True, timeout=600,
                       env={**os.environ, "MPLBACKEND": "Agg"})  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert (
        "tuned gains: k_rho=" in r.stdout and "verified (truth sweep): 3 of 3 succeed" in r.stdout
    )
    summary = json.loads((tmp_path / "tune.json").read_text())
    assert summary["speedup"] > 1.15 and summary["verify"]["arrived"] == 3
    assert (tmp_path / "verify" / "runs.parquet").is_file()
