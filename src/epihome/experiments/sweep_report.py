"""A sweep's one-page report: a table per controller, the maps and the CDFs (``report.md``).

:func:`summary` groups the rows by controller (and mode) and noise level; :func:`write_report`
writes ``OUT/report.md`` beside one success map and one error map per controller and a CDF
figure, from ``OUT/runs.parquet``.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from epihome.experiments.sweep import read_rows

Rows = Sequence[dict[str, Any]]


def _median(values: list[float]) -> float | None:
    return float(np.median(values)) if values else None


def _p90(values: list[float]) -> float | None:
    return float(np.percentile(values, 90)) if values else None


def summary(
    rows: Rows, by: Sequence[str] = ("mode", "scene", "controller", "noise_px")
) -> list[dict]:
    """One line per distinct value of ``by``: runs, success rate, median and p90 final position
    error (m), median final heading error (deg), median settle time over the arrivals (s),
    median path length (m), total cusps, peak ``|v|`` and ``|omega|``, errors (runs that
    raised), undefined (runs the controller does not apply to: they count as failures and
    have no final error)."""
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(tuple(r.get(k) for k in by), []).append(r)  # older rows: no scene
    out = []
    for key, sel in sorted(groups.items(), key=lambda kv: tuple(map(str, kv[0]))):
        err = [r["final_position_error_m"] for r in sel if r["final_position_error_m"] is not None]
        head = [r["final_heading_error_deg"] for r in sel
                if r["final_heading_error_deg"] is not None]  # fmt: skip
        settle = [r["settle_time_s"] for r in sel if r["settle_time_s"] is not None]
        path = [r["path_length_m"] for r in sel if r["path_length_m"] is not None]
        out.append({
            **dict(zip(by, key, strict=True)), "runs": len(sel),
            "success_rate": float(np.mean([bool(r["success"]) for r in sel])),
            "final_error_median_m": _median(err), "final_error_p90_m": _p90(err),
            "heading_error_median_deg": _median(head), "settle_median_s": _median(settle),
            "arrived": len(settle), "path_median_m": _median(path),
            "cusps": int(sum(r["cusps"] or 0 for r in sel)),
            "peak_v_m_s": max((r["peak_abs_v_m_s"] or 0.0 for r in sel), default=0.0),
            "peak_omega_rad_s": max((r["peak_abs_omega_rad_s"] or 0.0 for r in sel), default=0.0),
            "errors": sum(str(r["stop_reason"]).startswith("error") for r in sel),
            "undefined": sum(str(r["stop_reason"]).startswith("undefined") for r in sel),
        })  # fmt: skip
    return out


def _fmt(v: Any, digits: int = 3) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{digits}g}"
    return str(v)


#: the table columns: heading and the cell of a :func:`summary` line
_COLUMNS: dict[str, Any] = {
    "mode": ("mode", lambda s: s["mode"]),
    "controller": ("controller", lambda s: s["controller"]),
    "noise": ("noise (px)", lambda s: _fmt(s["noise_px"])),
    "runs": ("runs", lambda s: s["runs"]),
    "success": ("success", lambda s: "undefined" if s["undefined"] == s["runs"]
                else f"{100 * s['success_rate']:.0f} %"),  # fmt: skip
    "error": ("final error median / p90 (m)",
              lambda s: f"{_fmt(s['final_error_median_m'])} / {_fmt(s['final_error_p90_m'])}"),
    "heading": ("heading error median (deg)", lambda s: _fmt(s["heading_error_median_deg"])),
    "settle": ("settle median (s), arrived",
               lambda s: f"{_fmt(s['settle_median_s'])}, {s['arrived']}"),
    "path": ("path median (m)", lambda s: _fmt(s["path_median_m"])),
    "cusps": ("cusps", lambda s: s["cusps"]),
    "peak": ("peak v (m/s) / omega (rad/s)",
             lambda s: f"{_fmt(s['peak_v_m_s'])} / {_fmt(s['peak_omega_rad_s'])}"),
    "errors": ("errors", lambda s: s["errors"]),
    "scene": ("scene", lambda s: s["scene"] or "-"),
    "undefined": ("undefined", lambda s: s["undefined"]),
}  # fmt: skip


def _markdown(lines: list[dict], columns: Sequence[str]) -> list[str]:
    cols = [_COLUMNS[c] for c in columns]
    out = ["| " + " | ".join(h for h, _ in cols) + " |", "|" + "---|" * len(cols)]
    out += ["| " + " | ".join(str(cell(s)) for _, cell in cols) + " |" for s in lines]
    return out


def summary_table(lines: list[dict]) -> list[str]:
    """:func:`summary`'s lines as a Markdown table."""
    return _markdown(lines, ("mode", "scene", "controller", "noise", "runs", "success", "error",
                             "heading", "settle", "path", "cusps", "peak", "errors",
                             "undefined"))  # fmt: skip


def write_report(out: str | Path, n_bins: int = 3) -> Path:
    """``OUT/report.md`` and its figures (PNG) from a finished sweep in ``out``."""
    from epihome.plotting.sweep import cdf_figure, label, start_map

    out = Path(out)
    rows = read_rows(out)
    meta_path = out / "sweep.json"
    meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    succ = meta.get("success", {})
    lines = [
        f"# Sweep {meta.get('name', out.name)}", "",
        f"{len(rows)} runs; horizon {meta.get('horizon_s', '?')} s; success: ending within "
        f"{succ.get('position_m', '?')} m and {succ.get('heading_deg', '?')} deg of the goal. "
        f"Commit {meta.get('commit') or 'unknown'}; {meta.get('workers', '?')} workers, "
        f"{_fmt(meta.get('wall_s'))} s.", "",
        *summary_table(summary(rows)), "",
    ]  # fmt: skip
    names = sorted({label(r) for r in rows})
    for i, name in enumerate(names):
        sel = [r for r in rows if label(r) == name]
        for value, stem in (("success", "success"), ("final_position_error_m", "error")):
            png = f"map_{stem}_{i}.png"
            start_map(sel, value, n_bins, title=f"{name}: {stem}").savefig(out / png, dpi=110)
            lines.append(f"![{name}: {stem}]({png})")
        lines.append("")
    cdf_figure(rows).savefig(out / "cdf.png", dpi=110)
    lines += ["![CDFs](cdf.png)", ""]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path


#: why a controller can be undefined, for the compare table's note
UNDEFINED_WHY = {
    "homography": "homography-based homing needs a dominant scene plane in the first view "
                  "(GRIC, epihome.estimation.degeneracy.check_plane); a 3-D cloud has none",
}  # fmt: skip


def compare_table(rows: Rows) -> list[str]:
    """The controllers side by side, per mode, scene and noise level (Markdown); a note says
    why a controller was undefined where it was ("undefined" in the success column when it was
    on every run, its count in the undefined column)."""
    lines = summary(rows, by=("mode", "scene", "noise_px", "controller"))
    out = _markdown(lines, ("mode", "scene", "noise", "controller", "runs", "success", "error",
                            "settle", "path", "cusps", "peak", "undefined"))  # fmt: skip
    for name in sorted({s["controller"] for s in lines if s["undefined"]}):
        out += ["", f"Undefined {name} runs: {UNDEFINED_WHY.get(name, 'see stop_reason')}."]
    return out


def write_compare(out: str | Path) -> Path:
    """``OUT/compare.md``: :func:`compare_table` of the sweep in ``out``."""
    out = Path(out)
    rows = read_rows(out)
    path = out / "compare.md"
    intro = (f"{len(rows)} runs (`runs.parquet`); success: ending within the sweep file's "
             "[success] tolerance.")  # fmt: skip
    text = ["# Controllers compared", "", intro, "", *compare_table(rows), ""]
    path.write_text("\n".join(text))
    return path


__all__ = ["UNDEFINED_WHY", "compare_table", "summary", "summary_table", "write_compare",
           "write_report"]  # fmt: skip
