"""``epihome reproduce``: every published experiment, figures and ``report.md``."""

from __future__ import annotations

import time
from pathlib import Path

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
    seed_option,
)
from epihome.errors import InvalidParameterError


@app.command()
@out_dir_option()
@click.option(
    "--quick",
    is_flag=True,
    help="Reduced setting: one start per experiment, 20 s runs (a smoke check).",
)
@click.option(
    "--only",
    default=None,
    metavar="GROUPS",
    help="Comma-separated experiment groups: law, degeneracy, observer, full, calib_focal, "
    "calib_x0, calib_y0, robot, noise, noise_ours [all].",
)
@seed_option(
    "--seed",
    1,
    "Noise (and RANSAC) seed of the noise rows; epihome's scheme runs seed, seed+1, seed+2.",
)
@seed_option("--scene-seed", 0, "Seed of the point cloud of every row.")
@click.option(
    "--workers",
    type=BoundedInt(min=1, max=MAX_WORKERS, budget="MAX_WORKERS"),
    default=None,
    help="Worker processes [min(2, cores)].",
)
def reproduce(
    out: Path | None, quick: bool, only: str | None, seed: int, scene_seed: int,
    workers: int | None,
) -> None:  # fmt: skip
    """Run the experiments of docs/method.md section 10; write one PNG per figure, report.md and
    results.json (every row, with the command that re-runs it)."""
    from epihome.experiments.published import GROUPS
    from epihome.experiments.published import reproduce as run_all

    groups = [g.strip() for g in only.split(",") if g.strip()] if only is not None else None
    if groups is not None:
        unknown = [g for g in groups if g not in GROUPS]
        if unknown or not groups:
            what = f"unknown group(s) {', '.join(unknown)}" if unknown else "no group"
            fail(f"--only {only!r}: {what}; choose from {','.join(GROUPS)}, e.g. --only full,law")
    out_dir = check_out_dir(out or default_out_dir())
    t0 = time.perf_counter()
    with progress_bar() as bar:
        task = bar.add_task("starting", total=None)

        def progress(done: int, total: int, name: str) -> None:
            bar.update(task, completed=done, total=total, description=name[:110])

        try:
            report = run_all(out_dir, quick=quick, workers=workers, progress=progress,
                             only=groups, seed=seed, scene_seed=scene_seed)  # fmt: skip
        except InvalidParameterError as exc:
            fail(str(exc))
    click.echo(f"report: {report} ({time.perf_counter() - t0:.0f} s)")
