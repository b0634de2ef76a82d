"""``epihome figure ...``: figures of the published experiments."""

from __future__ import annotations

from pathlib import Path

import click

from epihome.cli.app import (
    MAX_MEMORY_BYTES,
    BoundedInt,
    FiniteFloat,
    check_memory,
    check_out_dir,
    default_out_dir,
    fail,
    figure,
    out_dir_option,
)
from epihome.errors import InvalidParameterError
from epihome.sim.truth import MAX_START_M

#: Memory of a recorded batch run per robot and control step (bytes): the batch record, the
#: per-robot trajectories cut from it and their figure (measured: about 170 B).
BYTES_PER_ROBOT_STEP = 192


def law_grid_memory_bytes(n_per_side: int, n_steps: int) -> int:
    """Memory the law-grid figure plans to hold: one recorded batch of the grid's starts."""
    from epihome.experiments.law_grid import grid_size

    return grid_size(n_per_side) * (n_steps + 1) * BYTES_PER_ROBOT_STEP


@figure.command("law-grid")
@out_dir_option()
@click.option("--n-per-side", type=BoundedInt(min=2), default=5, show_default=True,
              help="Grid points per side (origin excluded).")  # fmt: skip
@click.option("--half-width", type=FiniteFloat(min=0.1, max=MAX_START_M), default=4.0,
              show_default=True,
              help="Half width of the grid (m).")  # fmt: skip
def law_grid(out: Path | None, n_per_side: int, half_width: float) -> None:
    """Law only (true state): grid starts with phi(0) = 0 and 90 deg; alpha* = 0, alpha* = pi
    (the two columns of the paper's Fig. 3) and the rule."""
    from epihome.experiments.law_grid import DURATION_S, run_law_grid
    from epihome.sim.truth import SimConfig

    config = SimConfig(duration=DURATION_S)
    largest = 2
    while law_grid_memory_bytes(largest + 1, config.n_steps) <= MAX_MEMORY_BYTES:
        largest += 1
    check_memory(
        law_grid_memory_bytes(n_per_side, config.n_steps),
        f"the law grid of {n_per_side} x {n_per_side} starts over {config.duration:g} s",
        f"--n-per-side (to {largest} or fewer)",
    )
    out_dir = check_out_dir(out or default_out_dir())
    try:
        cases = run_law_grid(out_dir, config=config, n_per_side=n_per_side,
                             half_width_m=half_width)  # fmt: skip
    except InvalidParameterError as exc:
        fail(str(exc))
    for c in cases:
        click.echo(
            f"phi(0)={c.phi0_deg:g} deg, alpha*={c.alpha_star}: {c.n_converged}/{c.n_starts} "
            f"converged, {c.n_with_cusps} with cusps (max {c.max_cusps}), median path "
            f"{c.median_path_length_m:.2f} m (behind the target {c.behind_median_path_length_m:.2f}"
            f" m, {c.n_behind_with_cusps}/{c.n_behind} with cusps) -> {c.figure}"
        )
