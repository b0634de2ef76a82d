"""``epihome reproduce --quick`` and ``epihome simulate`` in vision mode (in-process)."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from click.testing import CliRunner

from epihome.cli import app, main
from epihome.experiments.published import Job, job_command, published_jobs, run_job

EXPECTED_PNGS = [
    "law_grid_phi0_alpha0.png", "law_grid_phi0_alphapi.png", "law_grid_phi0_rule.png",
    "law_grid_phi90_alpha0.png", "law_grid_phi90_alphapi.png", "law_grid_phi90_rule.png",
    "E_entries.png", "observer_near.png", "full_scheme.png",
    "calib_focal.png", "calib_x0.png", "calib_y0.png", "noise_errors.png",
    "robot_published.png", "robot_ours.png", "tracks.png",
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
                    "x0", "y0", "Image noise", "The real platform, rendered"):  # fmt: skip
        assert section in report
    # every linked figure exists
    for link in re.findall(r"!\[\]\(([^)]+)\)", report):
        assert (out / link).is_file(), link
    # results.json: one record per run, machine-readable (issue #14, item 6)
    rows = json.loads((out / "results.json").read_text())["rows"]
    assert len(rows) == len(published_jobs(quick=True))
    keys = {"group", "case", "value", "start", "final_position_error_m", "final_phi_deg",
            "final_heading_error_deg", "settle_time_s", "stop_reason", "paper_value",
            "command"}  # fmt: skip
    for r in rows:
        assert keys <= set(r), keys - set(r)
        assert len(r["start"]) == 3 and r["stop_reason"]
        assert abs(r["final_phi_deg"]) == pytest.approx(r["final_heading_error_deg"], abs=1e-9)
    f3 = [r for r in rows if r["group"] == "calib_focal" and r["value"] == 3.0]
    assert {r["solver"] for r in f3} == {"8point_lsq", "upright"}
    x10 = [r for r in rows if r["group"] == "calib_x0" and r["value"] == 10.0]
    assert x10 and all("1.79 deg (no sign given)" in r["paper_value"] for r in x10)
    assert "Beyond the paper" in report and "settle time (s)" in report
    # the opening table: paper item | paper value | ours | verdict (issue #14, item 4)
    head = report.split("## Against the paper", 1)[1].split("\n## ", 1)[0]
    for item, ours in (("lambda_max(P)", "218.57"), ("left side of (57)", "0.578"),
                       ("left side of (58)", "0.932"), ("rho0 bound", "0.3939")):  # fmt: skip
        line = next(ln for ln in head.splitlines() if item in ln)
        assert ours in line and line.rstrip().endswith("| agrees |"), line
    for item in ("Fig. 3", "Fig. 6", "Figs. 7-8", "Fig. 9", "Fig. 10", "x0 = +10 px",
                 "rendered real platform", "Prop. 2", "Prop. 3", "(28)",
                 "stability region enlarged"):  # fmt: skip
        assert item in head, item
    # every row has one of the three verdicts (issue #24)
    rows = [ln for ln in head.splitlines() if ln.startswith("| ") and "---" not in ln][1:]
    for ln in rows:
        verdict = ln.rstrip(" |").rsplit("| ", 1)[1]
        assert verdict.split(":")[0] in ("agrees", "differs", "not tested"), ln
    assert "### Fig. 12 analogue" in report
    assert report.index("## Against the paper") < report.index("## Law only")


def test_full_job_list_covers_every_published_experiment():
    jobs = published_jobs(quick=False)
    # Fig. 10 as published (the linear 8-point on all points) beside the robust solver
    for key in ("calib_focal", "calib_x0", "calib_y0"):
        calib = [j for j in jobs if j.group == key]
        assert {j.homing["solver"] for j in calib} == {"8point_lsq", "upright"}
        assert len(calib) == 10 and all(j.value is not None and j.paper for j in calib)
    # the seeds: noise rows follow --seed, every row --scene-seed
    other = published_jobs(quick=False, seed=7, scene_seed=3)
    assert {j.scene_seed for j in other} == {3}
    assert {j.vision["seed"] for j in other if j.group == "noise"} == {7}
    assert {j.vision["seed"] for j in other if j.group == "noise_ours"} == {7, 8, 9}
    groups = {j.group for j in jobs}
    assert groups == {"degeneracy", "observer", "full", "calib_focal", "calib_x0", "calib_y0",
                      "robot", "noise", "noise_ours"}  # fmt: skip
    robot = [j for j in jobs if j.group == "robot"]
    assert len(robot) == 6 and {j.scheme for j in robot} == {"published", "ours"}
    assert all(j.resolution == "800x600" for j in robot)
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


@pytest.mark.parametrize(
    "job",
    [
        Job("noise_ours", "0.5 px", (3.0, -8.0, 40.0), duration_s=6.0, scheme="ours",
            vision={"noise_px": 0.5, "outliers": 0.1, "seed": 4}, scene_seed=2),
        Job("calib_x0", "x0 = +10 px", (3.0, -8.0, 40.0), duration_s=6.0,
            ctrl_camera={"x0": 10.0}, homing={"solver": "8point_lsq"}),
        Job("observer", "none", (-0.2, 0.3, 45.0), duration_s=6.0, homing={"observer": "none"}),
        Job("robot", "ours", (-0.4, -1.6, -10.0), duration_s=1.0, scheme="ours",
            resolution="800x600"),
    ],
    ids=["noise_ours", "calib", "observer", "robot"],
)  # fmt: skip
def test_each_row_prints_the_command_that_re_runs_it(tmp_path, job):
    """The report's command (results.json) gives the same run as the job itself."""
    import shlex

    cmd = job_command(job)
    assert cmd.startswith("epihome simulate ")
    assert ("--horizon" in cmd) == (job.resolution is None)  # images end on arrival
    out = tmp_path / "row"
    res = CliRunner().invoke(app, [*shlex.split(cmd)[1:], "--out", str(out)])
    assert res.exit_code == 0, res.output
    summary = json.loads((out / "summary.json").read_text())
    _, run = run_job(job)
    final = run.trajectory.pose[-1]
    assert summary["final_x_m"] == pytest.approx(final[0], abs=1e-9)
    assert summary["final_z_m"] == pytest.approx(final[1], abs=1e-9)
    assert summary["final_phi_deg"] == pytest.approx(np.degrees(final[2]), abs=1e-7)
    assert summary["stop_reason"] == run.trajectory.stop_reason
    assert run.trajectory.stop_reason == ("horizon" if job.resolution is None else "time limit")


def test_runs_go_costliest_first_and_report_in_the_order_they_finish(monkeypatch):
    import epihome.experiments.published as pub

    jobs = [
        Job("full", "cheap", (1.0, -1.0, 0.0), duration_s=10.0),
        Job("calib_focal", "wrong K, robust", (1.0, -1.0, 0.0), duration_s=10.0,
            ctrl_camera={"focal_mm": 3.0}),
        Job("calib_focal", "wrong K, linear", (1.0, -1.0, 0.0), duration_s=10.0,
            ctrl_camera={"focal_mm": 3.0}, homing={"solver": "8point_lsq"}),
    ]  # fmt: skip
    ran = []
    monkeypatch.setattr(pub, "run_job", lambda j: (ran.append(j.label), (j, j.label))[1])
    seen = []
    out = pub._run_jobs(jobs, 1, lambda name, running: seen.append(name))
    assert ran[0] == "wrong K, robust"  # the ~30x heavier run first
    assert [o[1] for o in out] == [j.label for j in jobs]  # results in the jobs' order
    assert seen == [f"calib_focal: {ran[0]}", f"full: {ran[1]}", f"calib_focal: {ran[2]}"]


def test_fig3_both_columns_and_the_rules_benefit_in_path_and_cusps(tmp_path):
    """alpha* = 0 and alpha* = pi for every start (the paper's two columns) and the rule;
    from behind the target (z < 0, the paper's side) at phi(0) = 0 the rule shortens alpha* =
    0's paths (the left column): measured 7.09 m down to 4.67 m, 10 of 10 cusps gone."""
    from epihome.experiments.law_grid import run_law_grid

    cases = {(c.phi0_deg, c.alpha_star): c for c in run_law_grid(tmp_path, n_per_side=5)}
    assert set(cases) == {(p, a) for p in (0.0, 90.0) for a in ("0", "pi", "rule")}
    for c in cases.values():
        assert c.n_converged == c.n_starts == 24 and c.figure.is_file()
    zero, rule = cases[(0.0, "0")], cases[(0.0, "rule")]
    assert zero.n_behind == 10 and zero.n_behind_with_cusps == 10
    assert rule.n_behind_with_cusps == 0 and cases[(0.0, "pi")].n_behind_with_cusps == 0
    assert zero.behind_median_path_length_m == pytest.approx(7.09, abs=0.01)
    assert rule.behind_median_path_length_m == pytest.approx(4.67, abs=0.01)
    assert rule.n_with_cusps == 0 and cases[(0.0, "0")].n_with_cusps == 10
