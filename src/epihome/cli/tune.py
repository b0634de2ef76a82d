"""``epihome tune``: certified gains of least median settle time, verified by a sweep."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import click
import numpy as np

from epihome.cli.app import (
    BoundedInt,
    FiniteFloat,
    app,
    check_out_dir,
    default_out_dir,
    fail,
    out_dir_option,
)
from epihome.errors import InvalidParameterError

PUBLISHED_STARTS = [[-4.0, -6.0, -50.0], [-2.0, -10.0, 0.0], [3.0, -8.0, 40.0]]


@app.command()
@click.argument("config", type=click.Path(path_type=Path), required=False)
@click.option(
    "--margin",
    type=FiniteFloat(min=0.0, max=1.0, max_open=True),
    default=0.05,
    show_default=True,
    help="Least margin (1 - left side) of the global and unknown-scale certificates.",
)
@click.option(
    "--v-max",
    type=FiniteFloat(min=0.0, min_open=True),
    default=0.75,
    show_default=True,
    help="The robot's speed limit (m/s).",
)
@click.option(
    "--omega-max-deg",
    type=FiniteFloat(min=0.0, min_open=True),
    default=100.0,
    show_default=True,
    help="The robot's turn-rate limit (deg/s).",
)
@click.option(
    "--horizon",
    type=FiniteFloat(min=0.0, min_open=True),
    default=900.0,
    show_default=True,
    help="Longest run (s): a gain set that leaves a start short of "
    "the goal by then scores infinity.",
)
@click.option(
    "--verify",
    type=click.Choice(["truth", "points", "none"]),
    default="truth",
    show_default=True,
    help="Verify the tuned gains by a sweep over the same starts "
    "(points: epihome's scheme on the scene's points, 0.5 px).",
)
@click.option(
    "--grid",
    type=BoundedInt(min=2, max=50),
    default=7,
    show_default=True,
    help="Gain shapes a side of the search grid (each pass: grid^2 simulations).",
)
@out_dir_option()
def tune(
    config: Path | None, margin: float, v_max: float, omega_max_deg: float, horizon: float,
    verify: str, grid: int, out: Path | None,
) -> None:  # fmt: skip
    """Gains of least median settle time from the starts of CONFIG (a sweep file; default the
    three published starts) under the local, global and unknown-scale certificates with
    --margin and the robot's limits; prints the gains, the margins and the speed-up over the
    published gains, and verifies them by a sweep (tune.json, runs.parquet in --out)."""
    from epihome.experiments.sweep import read_rows, run_sweep
    from epihome.experiments.sweep_config import load_sweep, parse_sweep
    from epihome.experiments.tune import tune as run_tune

    try:
        cfg = load_sweep(config) if config is not None else parse_sweep(
            {"starts": {"list": PUBLISHED_STARTS}}, name="published")  # fmt: skip
        res = run_tune(cfg.starts_deg, margin, v_max, math.radians(omega_max_deg), horizon,
                       grid=grid)  # fmt: skip
    except InvalidParameterError as exc:
        fail(str(exc))
    g, r = res.gains, res.reference
    click.echo(f"tuned gains: k_rho={g.k_rho:.4g} k_phi={g.k_phi:.4g} k_alpha={g.k_alpha:.4g} "
               f"({res.n_evaluated} certified candidates, {res.n_starts} starts)")  # fmt: skip
    click.echo("margins (local k_alpha-k_phi-k_rho; global, unknown scale: 1 - left side): "
               + ", ".join(f"{k} {v:.3g}" for k, v in res.margins.items()))  # fmt: skip
    click.echo(f"median settle time {res.settle_median_s:.1f} s against {r.k_rho:g}/{r.k_phi:g}/"
               f"{r.k_alpha:g}'s {res.reference_settle_median_s:.1f} s: {res.speedup:.2f}x "
               f"(v_max {v_max:g} m/s, omega_max {omega_max_deg:g} deg/s)")  # fmt: skip
    out_dir = check_out_dir(out or default_out_dir())
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = {
        "gains": dataclasses.asdict(g), "margins": res.margins,
        "settle_median_s": res.settle_median_s, "reference": dataclasses.asdict(r),
        "reference_margins": res.reference_margins,
        "reference_settle_median_s": res.reference_settle_median_s, "speedup": res.speedup,
        "margin": margin, "v_max": v_max, "omega_max_deg": omega_max_deg, "horizon_s": horizon,
        "starts_deg": np.asarray(cfg.starts_deg).tolist(), "verify": None,
    }  # fmt: skip
    if verify != "none":
        table = {
            "name": "tune-verify", "horizon_s": horizon, "mode": verify,
            "controller": "ours", "noise_px": 0.5 if verify == "points" else 0.0, "seed": 1,
            "k_rho": g.k_rho, "k_phi": g.k_phi, "k_alpha": g.k_alpha, "v_max": v_max,
            "omega_max_deg": omega_max_deg,
            "starts": {"list": np.asarray(cfg.starts_deg).tolist()},
        }  # fmt: skip
        try:
            run_sweep(parse_sweep(table), out_dir / "verify", resume=True)
        except InvalidParameterError as exc:
            fail(str(exc))
        rows = read_rows(out_dir / "verify")
        settle = [x["settle_time_s"] for x in rows if x["settle_time_s"] is not None]
        ok = sum(bool(x["success"]) for x in rows)
        med = float(np.median(settle)) if settle else math.nan
        summary["verify"] = {"mode": verify, "runs": len(rows), "success": ok,
                             "arrived": len(settle), "settle_median_s": med}  # fmt: skip
        click.echo(f"verified ({verify} sweep): {ok} of {len(rows)} succeed, {len(settle)} "
                   f"arrive, median settle {med:.1f} s")  # fmt: skip
    (out_dir / "tune.json").write_text(json.dumps(summary, indent=2) + "\n")
    click.echo(f"tune: {out_dir / 'tune.json'}")
