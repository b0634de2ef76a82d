"""The command line checks its whole input before it works (issue #10, item 8).

Every refusal is one line ``epihome: error: ...`` on stderr with exit code 2, naming the option
and the value. The work itself (the simulators, the renderer, the experiments) is replaced by a
stub that raises :class:`Reached`: a refusal that came only after the work had started shows
up as that exception instead of exit code 2, and a command line that passes every check shows
up as ``Reached``, fast.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import click
import pytest
from click.testing import CliRunner

import epihome.cli.simulate as sim_cli
from epihome.cli import app
from epihome.cli.app import (
    FOV_RANGE_DEG,
    MAX_IMAGE_FRAMES,
    MAX_MEMORY_BYTES,
    MAX_POINTS,
    MAX_STEPS,
    FiniteFloat,
    LensMm,
    OneLineError,
    check_out_dir,
    check_out_file,
)
from epihome.cli.figure import law_grid_memory_bytes
from epihome.control.limits import RobotLimits
from epihome.errors import InvalidParameterError
from epihome.pipeline.homing import HomingConfig
from epihome.sim.truth import DEFAULT_DT, SimConfig

HAS_LIMITS = "limits" in {f.name for f in dataclasses.fields(HomingConfig)}
needs_limits = pytest.mark.skipif(
    not HAS_LIMITS, reason="HomingConfig.limits is not there yet (another change adds it)"
)
PROC = Path("/proc")
needs_proc = pytest.mark.skipif(not PROC.is_dir(), reason="needs /proc (unwritable)")

START = "--start=-4,-6,-50"
TRUTH = ["simulate", "--truth", START]
POINTS = ["simulate", START]
IMAGES = ["simulate", "--vision", "images", START]
GRID = ["figure", "law-grid"]


class Reached(Exception):
    """The command passed every check and started its work."""


@pytest.fixture
def runner():
    return CliRunner()


@pytest.fixture
def stubs(monkeypatch):
    """Every entry point of real work raises :class:`Reached`; returns the calls' arguments."""
    calls: list[tuple] = []

    def stub(*args, **kwargs):
        calls.append((args, kwargs))
        raise Reached

    monkeypatch.setattr(sim_cli, "simulate_truth", stub)
    monkeypatch.setattr(sim_cli, "simulate_vision", stub)
    monkeypatch.setattr("epihome.sim.image_loop.simulate_images", stub)
    monkeypatch.setattr("epihome.world.room.RoomWorld", stub)
    monkeypatch.setattr("epihome.experiments.law_grid.simulate_batch", stub)
    monkeypatch.setattr("epihome.experiments.published.reproduce", stub)
    return calls


def refused(res, *words: str) -> str:
    """Exit code 2, one line ``epihome: error: ...`` naming every one of ``words``."""
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    assert res.exit_code == 2, (res.exit_code, res.output)
    lines = res.stderr.strip("\n").splitlines()
    assert len(lines) == 1, res.stderr
    line = lines[0]
    assert line.startswith("epihome: error: "), line
    for word in words:
        assert word in line, (word, line)
    return line


def reached(res) -> None:
    assert isinstance(res.exception, Reached), (res.exit_code, res.output, res.exception)


# --------------------------------------------------------------------------------------------
# --out: an existing file, a path under a file, an unwritable place
# --------------------------------------------------------------------------------------------

OUT_COMMANDS = {
    "truth": [*TRUTH, "--duration", "1"],
    "points": [*POINTS, "--duration", "1"],
    "images": [*IMAGES, "--duration", "1"],
    "law-grid": [*GRID, "--n-per-side", "2"],
    "reproduce": ["reproduce", "--quick", "--only", "law"],
}


@pytest.mark.parametrize("command", list(OUT_COMMANDS))
@pytest.mark.parametrize("kind", ["file", "under-file", "proc"])
def test_out_folder_is_checked_before_the_work(runner, stubs, tmp_path, command, kind):
    a_file = tmp_path / "a_file"
    a_file.write_text("keep me")
    if kind == "proc":
        if not PROC.is_dir():
            pytest.skip("needs /proc")
        out, words = PROC / "epihome-test" / "run", ["cannot write in", "'/proc'"]
    elif kind == "file":
        out, words = a_file, ["existing file", "give a folder"]
    else:
        out, words = a_file / "run", ["is a file", "choose another --out"]
    res = runner.invoke(app, [*OUT_COMMANDS[command], "--out", str(out)])
    refused(res, "--out", str(out), *words)
    assert not stubs, "the work started"
    assert a_file.read_text() == "keep me"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]


@pytest.mark.parametrize("kind", ["folder", "under-file", "proc"])
def test_capture_target_out_file_is_checked_before_rendering(runner, stubs, tmp_path, kind):
    (tmp_path / "a_file").write_text("x")
    out, words = {
        "folder": (tmp_path / "shots.png", ["is a folder", "give a file name"]),
        "under-file": (tmp_path / "a_file" / "t.png", ["is a file, not a folder"]),
        "proc": (PROC / "epihome-test" / "t.png", ["cannot write in"]),
    }[kind]
    if kind == "folder":
        out.mkdir()
    if kind == "proc" and not PROC.is_dir():
        pytest.skip("needs /proc")
    res = runner.invoke(app, ["capture-target", "--pose", "0,0,0", "--out", str(out)])
    refused(res, "--out", *words)
    assert not stubs


def test_check_out_dir_creates_nothing(tmp_path):
    new = tmp_path / "a" / "b" / "run"
    assert check_out_dir(new) == new
    assert list(tmp_path.iterdir()) == []  # neither the folders nor the probe file are left
    (tmp_path / "run").mkdir()
    assert check_out_dir(tmp_path / "run") == tmp_path / "run"
    assert list((tmp_path / "run").iterdir()) == []
    assert check_out_file(tmp_path / "x" / "t.png") == tmp_path / "x" / "t.png"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


@needs_proc
def test_check_out_dir_raises_one_line_errors(tmp_path):
    with pytest.raises(OneLineError, match="cannot write in '/proc'"):
        check_out_dir(PROC / "x")
    (tmp_path / "f").write_text("")
    with pytest.raises(OneLineError, match="existing file"):
        check_out_dir(tmp_path / "f")
    with pytest.raises(OneLineError, match="is a folder"):
        check_out_file(tmp_path)


def test_valid_out_reaches_the_work(runner, stubs, tmp_path):
    for name, argv in OUT_COMMANDS.items():
        reached(runner.invoke(app, [*argv, "--out", str(tmp_path / name / "new")]))


# --------------------------------------------------------------------------------------------
# floats: NaN and inf nowhere; ranges
# --------------------------------------------------------------------------------------------

MINIMAL = {
    ("simulate",): [START],
    ("certify",): [],
    ("figure", "law-grid"): [],
    ("capture-target",): ["--pose", "0,0,0", "--out", "t.png"],
    ("reproduce",): [],
}


def float_options():
    """(command path, option) for every float option of the commands of this module."""
    out = []
    for path in MINIMAL:
        cmd = app
        for name in path:
            cmd = cmd.commands[name]
        for param in cmd.params:
            if isinstance(param, click.Option) and isinstance(
                param.type, click.types.FloatParamType
            ):
                out.append((path, max(param.opts, key=len)))
    return out


FLOAT_OPTIONS = float_options()


def test_every_float_option_is_a_finite_float():
    assert len(FLOAT_OPTIONS) >= 20  # simulate's 15+, certify's 4, law-grid, capture-target
    for path, opt in FLOAT_OPTIONS:
        cmd = app
        for name in path:
            cmd = cmd.commands[name]
        param = next(p for p in cmd.params if opt in p.opts)
        assert isinstance(param.type, FiniteFloat), (path, opt)


@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
@pytest.mark.parametrize(
    "path, opt", FLOAT_OPTIONS, ids=[f"{' '.join(p)} {o}" for p, o in FLOAT_OPTIONS]
)
def test_non_finite_floats_are_refused(runner, stubs, path, opt, value):
    res = runner.invoke(app, [*path, *MINIMAL[path], f"{opt}={value}"])
    refused(res, opt, repr(value))
    assert not stubs


def test_noise_inf_names_noise_not_threshold(runner, stubs):
    line = refused(runner.invoke(app, [*POINTS, "--noise-px", "inf"]), "--noise-px", "'inf'")
    assert "threshold" not in line


@pytest.mark.parametrize(
    "argv, words",
    [
        ([*POINTS, "--outliers", "1"], ["--outliers", "< 1"]),
        ([*POINTS, "--dt", "0"], ["--dt", "> 0"]),
        ([*POINTS, "--ctrl-focal-mm", "abc"], ["--ctrl-focal-mm", "finite number"]),
        ([*POINTS, "--y-ratio", "nan"], ["--y-ratio", "'auto'"]),
        ([*POINTS, "--y-ratio", "-1"], ["--y-ratio"]),
        ([*GRID, "--half-width", "0.01"], ["--half-width", ">= 0.1"]),
        (["certify", "--rho0", "0"], ["--rho0", "> 0"]),
    ],
)
def test_out_of_range_floats_are_refused(runner, stubs, argv, words):
    refused(runner.invoke(app, argv), *words)
    assert not stubs


# --------------------------------------------------------------------------------------------
# integers and budgets
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "argv, words",
    [
        ([*POINTS, "--points", str(10**12)], ["--points", f"{MAX_POINTS:,}", "MAX_POINTS"]),
        ([*POINTS, "--points", "7"], ["--points", "from 8"]),
        ([*POINTS, "--seed=-1"], ["--seed", ">= 0"]),
        ([*POINTS, "--seed", "1.5"], ["--seed", "whole number"]),
        (["reproduce", "--workers", "100000"], ["--workers", "MAX_WORKERS"]),
        ([*GRID, "--n-per-side", "1"], ["--n-per-side", ">= 2"]),
    ],
)
def test_integers_out_of_range_are_refused(runner, stubs, argv, words):
    refused(runner.invoke(app, argv), *words)
    assert not stubs


@pytest.mark.parametrize(
    "argv, words",
    [
        ([*TRUTH, "--duration", "1e12"], ["MAX_STEPS", f"{MAX_STEPS:,}", "lower --duration"]),
        ([*POINTS, "--dt", "1e-7"], ["MAX_STEPS", "--dt 1e-07", "raise --dt"]),
        ([*IMAGES, "--duration", str(MAX_IMAGE_FRAMES)], ["MAX_IMAGE_FRAMES", "frames"]),
        ([*GRID, "--n-per-side", "100000"], ["MAX_MEMORY_BYTES", "GiB", "lower --n-per-side"]),
    ],
)
def test_work_beyond_the_budget_is_refused(runner, stubs, argv, words):
    refused(runner.invoke(app, argv), *words)
    assert not stubs


def test_budgets_leave_the_documented_commands_working(runner, stubs, tmp_path):
    # epihome reproduce: 450 s runs at 12 Hz; simulate's default 600 s; the law grid's default
    assert SimConfig(duration=450.0).n_steps <= MAX_STEPS
    assert SimConfig(duration=600.0).n_steps <= MAX_IMAGE_FRAMES
    assert law_grid_memory_bytes(5, SimConfig(duration=900.0).n_steps) < MAX_MEMORY_BYTES / 10
    assert law_grid_memory_bytes(100000, 10800) > MAX_MEMORY_BYTES
    for argv in (
        [*TRUTH, "--duration", "600"],
        [*POINTS, "--duration", str(0.999 * MAX_STEPS * DEFAULT_DT)],
        [*IMAGES, "--duration", "600"],
        [*GRID],
        ["reproduce", "--only", "full,noise_ours"],
    ):
        reached(runner.invoke(app, [*argv, "--out", str(tmp_path / "r")]))


# --------------------------------------------------------------------------------------------
# options the chosen mode would ignore
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "argv, option, fix",
    [
        ([*POINTS, "--resolution", "800x600"], "--resolution", "--vision images"),
        ([*POINTS, "--video"], "--video", "--vision images"),
        ([*POINTS, "--lens-mm", "6"], "--lens-mm", "--vision images"),
        ([*POINTS, "--no-replenish"], "--no-replenish", "--vision images"),
        ([*IMAGES, "--noise-px", "0.5"], "--noise-px", "--vision points"),
        ([*IMAGES, "--points", "200"], "--points", "--vision points"),
        ([*TRUTH, "--noise-px", "0.5"], "--noise-px", "drop --truth"),
        ([*TRUTH, "--published"], "--published", "drop --truth"),
        ([*TRUTH, "--vision", "images"], "--vision", "drop --truth"),
        ([*POINTS, "--l-rho", "2"], "--l-rho", "--observer paper"),
    ],
)
def test_ignored_options_are_refused(runner, stubs, argv, option, fix):
    refused(runner.invoke(app, argv), option, fix)
    assert not stubs


def test_mode_options_in_their_mode_reach_the_work(runner, stubs, tmp_path):
    for argv in (
        [*IMAGES, "--resolution", "800x600", "--video", "--lens-mm", "6", "--no-replenish"],
        [*POINTS, "--noise-px", "0.5", "--points", "200", "--fov", "image"],
        [*POINTS, "--observer", "paper", "--l-rho", "2"],
        [*POINTS, "--published", "--l-rho", "2"],
        [*TRUTH, "--saturation", "p3dx", "--alpha-star", "0"],
    ):
        reached(runner.invoke(app, [*argv, "--out", str(tmp_path / "r")]))


@pytest.mark.parametrize("argv", [POINTS, IMAGES, ["capture-target", "--pose", "0,0,0"]])
def test_bad_resolution_is_refused_up_front(runner, stubs, tmp_path, argv):
    res = runner.invoke(app, [*argv, "--resolution", "abc", "--out", str(tmp_path / "t.png")])
    refused(res, "--resolution", "'abc'", "WIDTHxHEIGHT")
    assert not stubs


# --------------------------------------------------------------------------------------------
# the lens of the rendered camera
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("lens", ["1e-9", "0.5", "1000", "1e6"])
@pytest.mark.parametrize("argv", [IMAGES, ["capture-target", "--pose", "0,0,0"]])
def test_lens_that_images_nothing_is_refused(runner, stubs, tmp_path, argv, lens):
    res = runner.invoke(app, [*argv, "--lens-mm", lens, "--out", str(tmp_path / "t.png")])
    refused(res, "--lens-mm", "field of view", "3 mm = 90 deg")
    assert not stubs


def test_lens_bounds_are_the_field_of_view_of_the_world_camera():
    from epihome.world.room import world_camera

    lens = LensMm()
    for focal, fov in ((lens.min, FOV_RANGE_DEG[1]), (lens.max, FOV_RANGE_DEG[0])):
        cam = world_camera((640, 480), focal)
        assert math.degrees(2 * math.atan(cam.width / 2 / cam.fx)) == pytest.approx(fov)
        assert math.degrees(2 * math.atan(cam.height / 2 / cam.fy)) == pytest.approx(fov)
    assert lens.convert("3", None, None) == 3.0 and lens.convert(6.0, None, None) == 6.0


# --------------------------------------------------------------------------------------------
# gains that fail a stability certificate: a warning, and the run goes on
# --------------------------------------------------------------------------------------------


def warning_lines(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if line.startswith("epihome: warning:")]


def test_uncertified_gains_warn_and_still_run(runner, tmp_path):
    out = tmp_path / "run"
    argv = [*TRUTH, "--k-alpha", "0.1", "--k-phi", "0.1", "--duration", "1", "--out", str(out)]
    res = runner.invoke(app, argv)
    assert res.exit_code == 0, res.output
    assert res.stderr.count("\n") == 1
    (line,) = warning_lines(res.stderr)
    assert "not proven stable" in line and "local exponential certificate fails" in line
    assert "k_alpha - k_phi - k_rho > 0" in line and "k_alpha=0.1" in line
    assert (out / "summary.json").exists()
    res = runner.invoke(app, [*TRUTH, "--duration", "1", "--out", str(tmp_path / "ref")])
    assert res.exit_code == 0 and res.stderr == ""


def test_warning_names_the_failing_certificate(runner, stubs, tmp_path):
    out = ["--out", str(tmp_path / "r")]
    res = runner.invoke(app, [*TRUTH, "--k-rho", "0.1", "--k-phi", "0.1", "--k-alpha", "0.3", *out])
    reached(res)
    (line,) = warning_lines(res.stderr)
    assert "global asymptotic certificate fails" in line and "local" not in line
    # global holds, the unknown-scale one does not: it matters only when the law runs on
    # rho / rho0 (--observer none)
    gains = ["--k-rho", "0.045", "--k-phi", "0.1", "--k-alpha", "0.4"]
    res = runner.invoke(app, [*POINTS, *gains, *out])
    reached(res)
    assert warning_lines(res.stderr) == []
    res = runner.invoke(app, [*POINTS, *gains, "--observer", "none", *out])
    reached(res)
    (line,) = warning_lines(res.stderr)
    assert "global under unknown rho scale certificate fails" in line


def test_warning_comes_after_the_errors(runner, stubs):
    res = runner.invoke(app, [*TRUTH, "--k-alpha", "0.1", "--k-phi", "0.1", "--out", "/proc/x"])
    refused(res, "--out")  # one line: the error, no warning before it


# --------------------------------------------------------------------------------------------
# --limits
# --------------------------------------------------------------------------------------------


def test_limits_with_truth_is_refused(runner, stubs):
    refused(runner.invoke(app, [*TRUTH, "--limits", "p3dx"]), "--limits", "--saturation")
    assert not stubs


@pytest.mark.parametrize("text", ["bogus", "1,2,3", "0,90,1,1", "nan,90,1,1", "1,2,3,x"])
def test_bad_limits_are_refused(runner, stubs, text):
    refused(runner.invoke(app, [*POINTS, "--limits", text]), "--limits", repr(text), "V,W,A,ALPHA")
    assert not stubs


@needs_limits
@pytest.mark.parametrize(
    "argv, expected",
    [
        ([], RobotLimits.p3dx()),
        (["--published"], None),
        (["--limits", "none"], None),
        (["--published", "--limits", "p3dx"], RobotLimits.p3dx()),
        (["--limits", "0.5,90,0.5,180"], RobotLimits.parse("0.5,90,0.5,180")),
    ],
)
def test_limits_reach_the_homing_config(runner, stubs, tmp_path, argv, expected):
    reached(runner.invoke(app, [*POINTS, *argv, "--out", str(tmp_path / "r")]))
    ((args, _),) = stubs
    assert args[2].limits == expected


@needs_limits
def test_limits_are_in_the_summary(runner, tmp_path):
    out = tmp_path / "run"
    argv = [*POINTS, "--duration", "1", "--limits", "0.5,90,0.5,180", "--out", str(out)]
    res = runner.invoke(app, argv)
    assert res.exit_code == 0, res.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["limits"] == RobotLimits.parse("0.5,90,0.5,180").describe()


# --------------------------------------------------------------------------------------------
# the rest: reproduce --only, the library's own checks
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("only", ["foo", "full,foo", ","])
def test_reproduce_unknown_group_is_refused_before_the_work(runner, stubs, tmp_path, only):
    res = runner.invoke(app, ["reproduce", "--only", only, "--out", str(tmp_path / "r")])
    refused(res, "--only", "choose from", "noise_ours")
    assert not stubs and not (tmp_path / "r").exists()


def test_sim_config_refuses_an_unbounded_step_count():
    with pytest.raises(InvalidParameterError, match="finite number of steps"):
        SimConfig(dt=1e-300, duration=1e300)
    with pytest.raises(InvalidParameterError, match="dt"):
        SimConfig(dt=True)


def test_law_grid_refuses_bad_inputs_before_writing(tmp_path):
    from epihome.experiments.law_grid import grid_size, grid_starts, run_law_grid

    with pytest.raises(InvalidParameterError, match="half_width_m"):
        grid_starts(math.nan)
    with pytest.raises(InvalidParameterError, match="n_per_side"):
        run_law_grid(tmp_path / "g", n_per_side=1)
    assert not (tmp_path / "g").exists()
    assert [grid_size(n) for n in (2, 3, 4, 5)] == [4, 8, 16, 24]
    assert all(len(grid_starts(1.0, n)) == grid_size(n) for n in (2, 3, 4, 5))
