"""``epihome simulate``: one closed-loop run, its summary table and its files."""

from __future__ import annotations

import math
from pathlib import Path

import click
from rich.console import Console
from rich.table import Table

from epihome.cli.app import app, default_out_dir, fail, parse_triple
from epihome.control.law import Gains, PolarLaw, Saturation
from epihome.errors import InvalidParameterError
from epihome.experiments.report import write_run
from epihome.sim.truth import DEFAULT_DT, SimConfig, simulate_truth

SUMMARY_KEYS = (
    "stop_reason", "converge_time_s", "final_position_error_m", "final_heading_error_deg",
    "final_x_m", "final_z_m", "final_phi_deg", "path_length_m", "cusps", "peak_abs_v_m_s",
    "peak_abs_omega_rad_s",
)  # fmt: skip


@app.command()
@click.option(
    "--start", required=True, help="Start pose X,Z,PHI_DEG (m, m, deg): --start=-4,-6,-50"
)
@click.option("--truth", is_flag=True, help="Feed the law the true state (no vision).")
@click.option(
    "--alpha-star",
    type=click.Choice(["auto", "0", "pi"]),
    default="auto",
    show_default=True,
    help="Equivalent target: the section-3 rule, or forced.",
)
@click.option("--duration", type=float, default=600.0, show_default=True, help="Time limit (s).")
@click.option("--dt", type=float, default=DEFAULT_DT, show_default=True, help="Control period (s).")
@click.option("--k-rho", type=float, default=0.03, show_default=True, help="Gain on rho (1/s).")
@click.option("--k-phi", type=float, default=0.1, show_default=True, help="Gain on phi (1/s).")
@click.option("--k-alpha", type=float, default=0.2, show_default=True, help="Gain on alpha (1/s).")
@click.option(
    "--saturation",
    type=click.Choice(["none", "p3dx"]),
    default="none",
    show_default=True,
    help="Velocity limits (p3dx: 0.75 m/s, 100 deg/s).",
)
@click.option(
    "--position-tol",
    type=float,
    default=1e-3,
    show_default=True,
    help="Convergence: position error (m).",
)
@click.option(
    "--heading-tol",
    type=float,
    default=0.1,
    show_default=True,
    help="Convergence: heading error (deg).",
)
@click.option("--out", type=click.Path(path_type=Path), help="Output folder [runs/<timestamp>].")
def simulate(
    start: str, truth: bool, alpha_star: str, duration: float, dt: float, k_rho: float,
    k_phi: float, k_alpha: float, saturation: str, position_tol: float, heading_tol: float,
    out: Path | None,
) -> None:  # fmt: skip
    """Run one closed loop to the target; write trajectory.csv, summary.json, trajectory.png."""
    x, z, phi_deg = parse_triple(start, "--start")
    try:
        law = PolarLaw(
            Gains(k_rho, k_phi, k_alpha),
            saturation=Saturation.p3dx() if saturation == "p3dx" else None,
        )
        config = SimConfig(dt, duration, position_tol, heading_tol, alpha_star)
    except InvalidParameterError as exc:
        fail(str(exc))
    out_dir = out or default_out_dir()
    traj = simulate_truth((x, z, math.radians(phi_deg)), law, config)
    summary = write_run(
        traj,
        out_dir,
        title=f"ground truth from ({x:g}, {z:g}, {phi_deg:g} deg)",
        mode="truth",
        k_rho=k_rho,
        k_phi=k_phi,
        k_alpha=k_alpha,
    )
    print_summary(summary)
    click.echo(f"report: {out_dir}")


def print_summary(summary: dict) -> None:
    table = Table(title="run summary", show_header=False)
    for key in SUMMARY_KEYS:
        value = summary.get(key)
        table.add_row(key, f"{value:.6g}" if isinstance(value, float) else str(value))
    Console().print(table)
