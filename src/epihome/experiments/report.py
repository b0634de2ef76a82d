"""Writing one run's report: ``trajectory.csv``, ``summary.json``, ``trajectory.png``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from epihome.io import write_csv, write_json
from epihome.plotting.trajectory import plot_runs
from epihome.sim.truth import Trajectory


def run_summary(traj: Trajectory, **context: Any) -> dict[str, Any]:
    """The run's metrics plus its start/end in readable units and any ``context`` entries."""
    summary: dict[str, Any] = dict(context)
    start, final = traj.pose[0], traj.pose[-1]
    summary.update(
        {
            "start_x_m": start[0],
            "start_z_m": start[1],
            "start_phi_deg": float(np.degrees(start[2])),
            "final_x_m": final[0],
            "final_z_m": final[1],
            "final_phi_deg": float(np.degrees(final[2])),
            "final_rho_m": float(np.hypot(final[0], final[1])),
            "alpha_star_rad": traj.alpha_star,
            "dt_s": traj.dt,
            "steps": len(traj.t),
        }
    )
    summary.update(traj.metrics())
    return summary


def write_run(traj: Trajectory, out_dir: str | Path, title: str, **context: Any) -> dict[str, Any]:
    """Write the three files of a run into ``out_dir``; return the summary dict."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_csv(out / "trajectory.csv", traj.columns())
    summary = run_summary(traj, **context)
    write_json(out / "summary.json", summary)
    fig = plot_runs([traj], title=title)
    fig.savefig(out / "trajectory.png", dpi=110)
    return summary
