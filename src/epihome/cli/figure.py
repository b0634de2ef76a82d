"""``epihome figure ...``: figures of the published experiments."""

from __future__ import annotations

from pathlib import Path

import click

from epihome.cli.app import default_out_dir, figure


@figure.command("law-grid")
@click.option("--out", type=click.Path(path_type=Path), help="Output folder [runs/<timestamp>].")
@click.option("--n-per-side", type=click.IntRange(min=2), default=5, show_default=True,
              help="Grid points per side (origin excluded).")  # fmt: skip
@click.option("--half-width", type=click.FloatRange(min=0.1), default=4.0, show_default=True,
              help="Half width of the grid (m).")  # fmt: skip
def law_grid(out: Path | None, n_per_side: int, half_width: float) -> None:
    """Law only (true state): grid starts with phi(0) = 0 and 90 deg, alpha* = 0 vs the rule."""
    from epihome.experiments.law_grid import run_law_grid

    out_dir = out or default_out_dir()
    for c in run_law_grid(out_dir, n_per_side=n_per_side, half_width_m=half_width):
        click.echo(
            f"phi(0)={c.phi0_deg:g} deg, alpha*={c.alpha_star}: {c.n_converged}/{c.n_starts} "
            f"converged, max cusps {c.max_cusps} -> {c.figure}"
        )
