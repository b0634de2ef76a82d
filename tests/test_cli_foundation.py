"""The command line of the foundation: certify, simulate --truth, figure law-grid, errors, help.

Every command is driven two ways: Click's ``CliRunner`` on the ``app`` group, and the
``epihome.cli.main(argv) -> int`` entry point with pytest's ``capsys``.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

from epihome.cli import app, main
from epihome.control.law import Gains
from epihome.control.stability import certify as certify_gains
from epihome.io import read_csv
from epihome.sim.truth import SimConfig, simulate_truth

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
CSV_COLUMNS = ["t_s", "x_m", "z_m", "phi_rad", "rho_m", "alpha_rad", "v_m_s", "omega_rad_s"]
SUMMARY_KEYS = {
    "final_position_error_m",
    "final_heading_error_deg",
    "converge_time_s",
    "path_length_m",
    "cusps",
    "peak_abs_v_m_s",
    "peak_abs_omega_rad_s",
    "converged",
    "stop_reason",
}


@pytest.fixture
def runner():
    return CliRunner()


def run_main(capsys, argv):
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def assert_one_line_error(err: str):
    lines = err.strip("\n").splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("epihome: error:"), err


# --------------------------------------------------------------------------------------------
# certify
# --------------------------------------------------------------------------------------------


def check_certify_json(text: str):
    d = json.loads(text)
    for key in ("local", "global", "scaled"):
        assert {"holds", "margin"} <= set(d[key])
        assert d[key]["holds"] is True
    for key in ("lambda_max_P", "P", "eigenvalues", "rho0_interval"):
        assert key in d
    ref = certify_gains(Gains.reference())
    assert d["lambda_max_P"] == pytest.approx(ref.lambda_max_P)
    assert d["global"]["margin"] == pytest.approx(ref.global_.margin)
    np.testing.assert_allclose(np.array(d["P"]), ref.P)
    assert len(d["eigenvalues"]) == 3
    assert d["rho0_interval"][0] == pytest.approx(ref.rho0_interval[0])
    assert d["rho0_interval"][1] is None  # unbounded above


def test_certify_json_runner(runner):
    res = runner.invoke(app, ["certify", "--json"])
    assert res.exit_code == 0, res.output
    check_certify_json(res.stdout)


def test_certify_json_main(capsys):
    code, out, err = run_main(capsys, ["certify", "--json"])
    assert code == 0 and err == ""
    check_certify_json(out)


def test_certify_json_violating_gains_is_valid_json(capsys):
    code, out, _ = run_main(capsys, ["certify", "--json", "--k-phi", "0.2"])
    assert code == 0
    d = json.loads(out)
    assert d["local"]["holds"] is False and d["global"]["holds"] is False
    assert d["global"]["margin"] is None and d["P"] is None and d["rho0_interval"] is None


def test_certify_table_not_certified(runner, capsys):
    args = ["certify", "--k-rho", "0.03", "--k-phi", "0.2", "--k-alpha", "0.2"]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    assert "not certified" in res.stdout
    code, out, _ = run_main(capsys, args)
    assert code == 0 and "not certified" in out
    # The reference gains are certified: the table says so and never "not certified".
    res = runner.invoke(app, ["certify"])
    assert res.exit_code == 0 and "not certified" not in res.stdout and "yes" in res.stdout


def test_certify_names_each_figure_by_its_equation(runner):
    """Issue #24 item 9: the local row's 0.93 read like the left side of (58); each figure
    is now named by its equation (k_alpha - k_phi - k_rho, the left sides of (57) and (58))."""
    res = runner.invoke(app, ["certify"], terminal_width=200, env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    lines = {ln.split("│")[1].strip(): ln for ln in res.stdout.splitlines() if "│" in ln
             and ln.split("│")[1].strip()}  # fmt: skip
    assert "k_alpha - k_phi - k_rho" in lines["local exponential"]
    assert "0.07" in lines["local exponential"] and "0.93" not in lines["local exponential"]
    assert "left side of (57)" in lines["global asymptotic"] and "0.5781" in lines[
        "global asymptotic"]  # fmt: skip
    assert "left side of (58)" in lines["global under unknown rho scale"]
    d = json.loads(runner.invoke(app, ["certify", "--json"]).stdout)
    assert d["local"]["left_side"] is None and d["local"]["value"] == pytest.approx(0.07)
    assert d["scaled"]["quantity"] == "left side of (58)"
    assert d["scaled"]["value"] == pytest.approx(0.9315, abs=1e-4)


def test_certify_table_local_holds_global_not(runner):
    res = runner.invoke(app, ["certify", "--k-rho", "0.1", "--k-phi", "0.1", "--k-alpha", "0.3"])
    assert res.exit_code == 0
    assert "not certified" in res.stdout and "yes" in res.stdout


# --------------------------------------------------------------------------------------------
# simulate
# --------------------------------------------------------------------------------------------


def check_run_dir(out_dir):
    csv_path = out_dir / "trajectory.csv"
    header = csv_path.read_text().splitlines()[0]
    assert header.split(",") == CSV_COLUMNS
    cols = read_csv(csv_path)
    ref = simulate_truth((-4.0, -6.0, math.radians(-50.0)), config=SimConfig(duration=30.0))
    n = len(ref.t)
    assert n == 361  # 30 s at 12 Hz, rows t = 0 .. 30 s (not converged)
    assert len(csv_path.read_text().splitlines()) == n + 1
    np.testing.assert_allclose(cols["t_s"], ref.t, atol=1e-9)
    np.testing.assert_allclose(cols["x_m"], ref.pose[:, 0], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(cols["z_m"], ref.pose[:, 1], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(cols["phi_rad"], ref.pose[:, 2], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(cols["rho_m"], np.hypot(cols["x_m"], cols["z_m"]), rtol=1e-8)
    np.testing.assert_allclose(cols["v_m_s"], ref.v, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(cols["omega_rad_s"], ref.omega, rtol=1e-9, atol=1e-12)
    assert cols["x_m"][0] == -4.0 and cols["z_m"][0] == -6.0

    summary = json.loads((out_dir / "summary.json").read_text())
    assert SUMMARY_KEYS <= set(summary)
    assert summary["converged"] is False and summary["stop_reason"] == "time limit"
    assert summary["converge_time_s"] is None
    assert summary["cusps"] == 0
    assert summary["path_length_m"] == pytest.approx(ref.metrics()["path_length_m"])
    assert summary["peak_abs_v_m_s"] == pytest.approx(np.abs(ref.v).max())
    assert summary["final_position_error_m"] == pytest.approx(np.hypot(*ref.pose[-1, :2]))

    png = (out_dir / "trajectory.png").read_bytes()
    assert png.startswith(PNG_MAGIC) and len(png) > 1000


def test_simulate_truth_runner(runner, tmp_path):
    out = tmp_path / "run"
    res = runner.invoke(
        app, ["simulate", "--truth", "--start=-4,-6,-50", "--duration", "30", "--out", str(out)]
    )
    assert res.exit_code == 0, res.output
    check_run_dir(out)


def test_simulate_truth_main(capsys, tmp_path):
    out = tmp_path / "run"
    argv = ["simulate", "--truth", "--start=-4,-6,-50", "--duration", "30", "--out", str(out)]
    code, stdout, err = run_main(capsys, argv)
    assert code == 0, err
    assert "report:" in stdout
    check_run_dir(out)


@pytest.mark.parametrize("bad", ["1,2", "a,b,c", "nan,0,0", "1,2,3,4", "inf,0,0", ""])
def test_bad_start_one_line_error(runner, capsys, tmp_path, bad):
    argv = ["simulate", "--truth", f"--start={bad}", "--duration", "5", "--out", str(tmp_path)]
    res = runner.invoke(app, argv)
    assert res.exit_code == 2
    assert_one_line_error(res.stderr)
    code, out, err = run_main(capsys, argv)
    assert code == 2
    assert_one_line_error(err)
    assert not (tmp_path / "trajectory.csv").exists()


def test_unknown_option_one_line_through_main(capsys):
    code, _, err = run_main(capsys, ["simulate", "--start=1,2,3", "--bogus"])
    assert code != 0
    assert_one_line_error(err)
    assert "--bogus" in err
    code, _, err = run_main(capsys, ["no-such-command"])
    assert code != 0
    assert_one_line_error(err)


@pytest.mark.parametrize(
    "argv",
    [
        ["certify", "--k-rho", "-1"],
        ["certify", "--k-alpha", "0"],
        ["simulate", "--truth", "--start=1,2,3", "--k-rho", "-1", "--duration", "5"],
        ["simulate", "--truth", "--start=1,2,3", "--k-phi", "nan", "--duration", "5"],
    ],
)
def test_invalid_gains_one_line_error(runner, capsys, tmp_path, argv):
    argv = [*argv, "--out", str(tmp_path)] if argv[0] == "simulate" else argv
    code, out, err = run_main(capsys, argv)
    assert code == 2
    assert_one_line_error(err)
    gain = next(a for a in argv if a.startswith("--k-"))
    assert gain in err  # the message names the option
    res = runner.invoke(app, argv)
    assert res.exit_code == 2
    assert_one_line_error(res.stderr)


def test_invalid_sim_settings_one_line_error(capsys, tmp_path):
    argv = ["simulate", "--start=1,2,3", "--dt", "0", "--out", str(tmp_path)]
    code, _, err = run_main(capsys, argv)
    assert code == 2
    assert_one_line_error(err)


# --------------------------------------------------------------------------------------------
# figure law-grid
# --------------------------------------------------------------------------------------------


def test_figure_law_grid_runner(runner, tmp_path):
    out = tmp_path / "grid"
    res = runner.invoke(app, ["figure", "law-grid", "--n-per-side", "3", "--out", str(out)])
    assert res.exit_code == 0, res.output
    pngs = sorted(out.glob("*.png"))
    assert len(pngs) == 6  # phi(0) 0 and 90 deg x alpha* 0, pi (Fig. 3's columns), the rule
    for p in pngs:
        data = p.read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 1000
    lines = res.stdout.strip().splitlines()
    assert len(lines) == 6
    assert sum("alpha*=pi" in line for line in lines) == 2
    assert all("median path" in line and "with cusps" in line for line in lines)
    # 3 x 3 grid minus the origin; the rule converges everywhere within the default 600 s
    # (alpha* = 0 forced is slower from behind and is not checked here).
    rule = [line for line in lines if "alpha*=rule" in line]
    assert len(rule) == 2 and all("8/8 converged" in line for line in rule)


def test_figure_law_grid_main(capsys, tmp_path):
    out = tmp_path / "grid"
    argv = ["figure", "law-grid", "--n-per-side", "3", "--out", str(out)]
    code, stdout, err = run_main(capsys, argv)
    assert code == 0, err
    assert len(list(out.glob("*.png"))) == 6


def test_figure_law_grid_bad_n(capsys, tmp_path):
    argv = ["figure", "law-grid", "--n-per-side", "1", "--out", str(tmp_path)]
    code, _, err = run_main(capsys, argv)
    assert code == 2
    assert_one_line_error(err)


# --------------------------------------------------------------------------------------------
# help
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "argv, word",
    [
        ([], "certify"),
        (["certify"], "--k-rho"),
        (["simulate"], "--start"),
        (["figure"], "law-grid"),
        (["figure", "law-grid"], "--n-per-side"),
    ],
)
def test_help_everywhere(runner, capsys, argv, word):
    res = runner.invoke(app, [*argv, "--help"])
    assert res.exit_code == 0, res.output
    assert "Usage:" in res.stdout and word in res.stdout
    code, out, err = run_main(capsys, [*argv, "--help"])
    assert code == 0 and err == ""
    assert "Usage:" in out and word in out
