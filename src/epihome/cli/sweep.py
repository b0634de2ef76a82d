"""``epihome sweep`` and ``epihome compare``: the closed loops of a TOML file on Dask."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import click

from epihome.cli.app import (
    MAX_WORKERS,
    BoundedInt,
    app,
    check_out_dir,
    default_out_dir,
    fail,
    out_dir_option,
    progress_bar,
)
from epihome.errors import InvalidParameterError

_F = TypeVar("_F", bound=Callable[..., Any])


def cluster_options(f: _F) -> _F:
    """CONFIG, ``--scheduler``, ``--workers``, ``--out`` and ``--resume``."""
    for deco in reversed([
        click.argument("config", type=click.Path(path_type=Path)),
        click.option(
            "--scheduler", default=None, metavar="tcp://HOST:PORT",
            help="A running Dask scheduler (`dask scheduler`; workers: `dask worker ADDRESS`) "
            "[a local cluster of --workers processes].",
        ),
        click.option(
            "--workers", type=BoundedInt(min=1, max=MAX_WORKERS, budget="MAX_WORKERS"),
            default=None, help="Worker processes of the local cluster [one a core].",
        ),
        out_dir_option(),
        click.option(
            "--resume", is_flag=True,
            help="Complete the sweep already in --out: run only the runs whose rows are missing.",
        ),
    ]):  # fmt: skip
        f = deco(f)
    return f


def _load(config: Path, scheduler: str | None, workers: int | None) -> Any:
    from epihome.experiments.sweep_config import load_sweep

    if scheduler is not None and workers is not None:
        fail("--workers sizes the local cluster; with --scheduler the cluster's own workers run")
    try:
        return load_sweep(config)
    except InvalidParameterError as exc:
        fail(str(exc))


def _run(cfg: Any, out_dir: Path, scheduler: str | None, workers: int | None, resume: bool,
         again: str) -> Any:  # fmt: skip
    """``run_sweep`` under a progress bar with an ETA; Ctrl-C says how to go on (``again``:
    the command that resumes) and exits 130."""
    from epihome.experiments.sweep import run_sweep

    with progress_bar() as bar:
        task = bar.add_task("runs", total=None)
        try:
            return run_sweep(
                cfg,
                out_dir,
                scheduler=scheduler,
                workers=workers,
                resume=resume,
                progress=lambda d, n: bar.update(task, completed=d, total=n),
            )
        except InvalidParameterError as exc:
            fail(str(exc))
        except KeyboardInterrupt:
            bar.stop()
            click.echo(f"interrupted: the finished runs are in {out_dir / 'parts'}; `{again} "
                       f"--out {out_dir} --resume` completes the sweep", err=True)  # fmt: skip
            raise SystemExit(130) from None


@app.command()
@cluster_options
@click.option("--no-report", is_flag=True, help="Skip report.md and its figures.")
def sweep(
    config: Path, scheduler: str | None, workers: int | None, out: Path | None, resume: bool,
    no_report: bool,
) -> None:  # fmt: skip
    """Run every closed loop of the sweep file CONFIG (TOML: starts, noise, calibration
    errors, controllers, gains; see epihome.experiments.sweep_config) and write runs.parquet
    (a row a run), sweep.json and report.md with the maps and CDFs into --out."""
    from epihome.experiments.sweep_report import write_report

    cfg = _load(config, scheduler, workers)
    out_dir = check_out_dir(out or default_out_dir())
    t0 = time.perf_counter()
    res = _run(cfg, out_dir, scheduler, workers, resume, f"epihome sweep {config}")
    click.echo(f"rows: {res.rows_path} ({res.n_runs} runs, {res.n_ran} run now, "
               f"{res.workers} workers, {time.perf_counter() - t0:.0f} s)")  # fmt: skip
    if not no_report:
        click.echo(f"report: {write_report(out_dir)}")


@app.command()
@cluster_options
@click.option(
    "--controllers", default=None, metavar="NAMES",
    help="Comma-separated controllers to compare [all: published,ours,aicardi,pbvs,homography].",
)  # fmt: skip
def compare(
    config: Path, scheduler: str | None, workers: int | None, out: Path | None, resume: bool,
    controllers: str | None,
) -> None:  # fmt: skip
    """Run the sweep file CONFIG once per controller (its own controller axis replaced) and
    write compare.md (the controllers side by side per mode, scene and noise level), runs.parquet
    and report.md into --out."""
    import dataclasses

    from epihome.experiments.sweep_config import CONTROLLERS, POINTS_ONLY
    from epihome.experiments.sweep_report import write_compare, write_report

    names = list(CONTROLLERS)
    if controllers is not None:
        names = [c.strip() for c in controllers.split(",") if c.strip()]
        unknown = [c for c in names if c not in CONTROLLERS]
        if unknown or not names:
            fail(f"--controllers {controllers!r}: unknown {', '.join(unknown) or '(none given)'}; "
                 f"choose from {','.join(CONTROLLERS)}")  # fmt: skip
    cfg = _load(config, scheduler, workers)
    for name in POINTS_ONLY:
        if "images" in cfg.axes["mode"] and name in names:
            if controllers is not None:
                fail(f"--controllers {name} runs in the points mode only; the file has mode "
                     "images")  # fmt: skip
            names.remove(name)
            click.echo(f"{name} left out: it runs in the points mode only", err=True)
    cfg = dataclasses.replace(cfg, axes={**cfg.axes, "controller": names})
    out_dir = check_out_dir(out or default_out_dir())
    _run(cfg, out_dir, scheduler, workers, resume, f"epihome compare {config}")
    path = write_compare(out_dir)
    click.echo(path.read_text())
    click.echo(f"compare: {path}\nreport: {write_report(out_dir)}")
