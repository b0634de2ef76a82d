"""``epihome certify``: the stability certificates of a gain triple."""

from __future__ import annotations

import json

import click
from rich.console import Console
from rich.table import Table

from epihome.cli.app import FiniteFloat, app, fail, gain_options
from epihome.control.law import Gains
from epihome.control.stability import RHO0_FIRST_TERM
from epihome.control.stability import certify as certify_gains
from epihome.errors import InvalidParameterError
from epihome.io import to_jsonable


@app.command()
@gain_options()
@click.option(
    "--rho0",
    type=FiniteFloat(min=0, min_open=True, example="2"),
    default=None,
    help="Evaluate the scaled certificate at this rho0.",
)
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of a table.")
def certify(k_rho: float, k_phi: float, k_alpha: float, rho0: float | None, as_json: bool) -> None:
    """Local, global and unknown-scale stability certificates (docs/method.md section 4).

    JSON keys: local, global, scaled (each with holds, margin, quantity and value: the figure
    the condition compares, named by its equation: k_alpha - k_phi - k_rho > 0, the left side
    of (57) or of (58) < 1; left_side: the paper's left-hand side, null for local),
    lambda_max_P, P, eigenvalues,
    rho0_interval ([low, high], high null when unbounded; null when empty). The certificates
    are sufficient conditions: "not certified" is not "unstable".
    """
    try:
        report = certify_gains(Gains(k_rho, k_phi, k_alpha), rho0=rho0)
    except InvalidParameterError as exc:
        fail(str(exc))
    if as_json:
        click.echo(json.dumps(to_jsonable(report.as_dict()), indent=2))
        return
    console = Console()
    table = Table(title=f"k_rho={k_rho:g}, k_phi={k_phi:g}, k_alpha={k_alpha:g}")
    for col in ("certificate", "holds", "figure", "value", "margin", "condition"):
        table.add_column(col, justify="right" if col in ("margin", "value") else "left",
                         no_wrap=col in ("holds", "value", "margin"))  # fmt: skip
    for cert in (report.local, report.global_, report.scaled):
        margin = "n/a" if cert.margin != cert.margin else f"{cert.margin:.4g}"
        value = "n/a" if cert.value != cert.value else f"{cert.value:.4g}"
        table.add_row(cert.name, "yes" if cert.holds else "not certified", cert.quantity, value,
                      margin, cert.condition)  # fmt: skip
    console.print(table)
    eig = ", ".join(f"{z.real:.4g}{z.imag:+.4g}j" for z in report.eigenvalues)
    console.print(f"eigenvalues of A: {eig}")
    if report.lambda_max_P is not None:
        console.print(f"lambda_max(P) = {report.lambda_max_P:.6g}")
    if report.rho0_interval is None:
        console.print("scaled certificate holds for no rho0")
    else:
        lo, hi = report.rho0_interval
        console.print(f"scaled certificate holds for rho0 in ({lo:.4g}, {hi:.4g})")
    console.print(
        f"the first term of N0 governs for rho0 >= (3 pi - 2)/(6 pi) = {RHO0_FIRST_TERM:.4f}"
    )
    for note in report.notes:
        console.print(f"note: {note}")
