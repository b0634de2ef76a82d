"""``epihome reproduce --quick`` and ``epihome simulate`` in vision mode (in-process)."""

from __future__ import annotations

import json
import re

from click.testing import CliRunner

from epihome.cli import app, main
from epihome.experiments.published import published_jobs

EXPECTED_PNGS = [
    "law_grid_phi0_alpha0.png", "law_grid_phi0_rule.png", "law_grid_phi90_alpha0.png",
    "law_grid_phi90_rule.png", "E_entries.png", "observer_near.png", "full_scheme.png",
    "calib_focal.png", "calib_x0.png", "calib_y0.png", "noise_errors.png",
]  # fmt: skip


def test_reproduce_quick_writes_every_file(tmp_path):
    out = tmp_path / "rep"
    result = CliRunner().invoke(app, ["reproduce", "--quick", "--workers", "1", "--out", str(out)])
    assert result.exit_code == 0, result.output
    report = (out / "report.md").read_text()
    for name in EXPECTED_PNGS:
        path = out / name
        assert path.is_file() and path.stat().st_size > 5000, name
        assert f"]({name})" in report, f"report.md does not show {name}"
    for section in ("Law only", "Degeneracy", "observer", "Full scheme", "focal length",
                    "x0", "y0", "Image noise"):  # fmt: skip
        assert section in report
    # every linked figure exists
    for link in re.findall(r"!\[\]\(([^)]+)\)", report):
        assert (out / link).is_file(), link


def test_full_job_list_covers_every_published_experiment():
    jobs = published_jobs(quick=False)
    groups = {j.group for j in jobs}
    assert groups == {"degeneracy", "observer", "full", "calib_focal", "calib_x0", "calib_y0",
                      "noise", "noise_ours"}  # fmt: skip
    assert sum(j.group == "full" for j in jobs) == 3
    noise = [j for j in jobs if j.group == "noise"]
    assert {j.vision["noise_px"] for j in noise} == {0.0, 0.5, 1.0, 2.0}
    assert all(j.vision["outliers"] == 0.1 for j in noise)
    assert {j.ctrl_camera["focal_mm"] for j in jobs if j.group == "calib_focal"} >= {3.0, 9.0}
    ours = [j for j in jobs if j.group == "noise_ours"]
    assert all(j.scheme == "ours" for j in ours) and all(j.scheme == "published" for j in noise)
    assert len({j.vision["seed"] for j in ours}) >= 3  # several seeds per start


def test_simulate_vision_summary_keys(tmp_path):
    out = tmp_path / "sim"
    args = ["simulate", "--start=-0.2,0.3,45", "--duration", "5", "--noise-px", "0.5",
            "--outliers", "0.1", "--out", str(out)]  # fmt: skip
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    summary = json.loads((out / "summary.json").read_text())
    for key in ("final_rho_m", "final_phi_deg", "final_x_m", "final_z_m", "converged",
                "stop_reason", "step_ms_median", "step_ms_max", "observer", "solver"):  # fmt: skip
        assert key in summary, key
    assert summary["converged"] is False and summary["stop_reason"] == "time limit"
    header = (out / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert {"rho_hat_m", "n_inliers", "t_s", "v_m_s"} <= set(header)


def test_simulate_bad_vision_options_are_one_line_errors(capsys):
    assert main(["simulate", "--start=1,2,3", "--solver", "magic"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("epihome: error:")
    assert main(["simulate", "--start=1,2,3", "--ctrl-focal-mm", "-3"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "focal" in err[0]
