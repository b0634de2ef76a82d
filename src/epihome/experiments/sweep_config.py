"""A sweep's TOML file: the axes, and the runs they expand to.

One run is one closed loop: a start times one value of every axis. An axis is a scalar or a
list; the runs are the starts times the Cartesian product of the lists, in the file's order
(the last axis fastest)::

    horizon_s = 450.0                 # each run ends on arrival or at the horizon (s)
    mode = "points"                   # "points" (the scene's points, projected), "truth"
                                      # (the law on the true state: batched), "images"
                                      # (the rendered room; minutes a run)
    controller = ["published", "ours"]  # also "aicardi" (a baseline law on epihome's
                                      # state), "pbvs" (E_ct alone; points mode only),
                                      # "homography" (a scene plane; points mode only)
    scene = "cloud"                   # points mode: "cloud" (the reference 3-D cloud) or
                                      # "plane" (the same points on one wall, z = 8 m)
    noise_px = [0.0, 0.5]             # image noise, Gaussian (px)
    outliers = 0.0                    # fraction of wrong matches each frame
    fov = "unbounded"                 # or "image" (points outside the image are not seen)
    seed = [1, 2, 3]                  # noise and RANSAC seed of each run
    focal_mm = 6.0                    # the controller's focal length (the camera's: 6 mm)
    x0_px = 0.0                       # the controller's principal point (the camera's: 0, 0)
    y0_px = 0.0
    k_rho = 0.03                      # gains (1/s); omitted: the controller's own
    v_max = 0.75                      # limits (m/s, deg/s); omitted: the controller's own
    omega_max_deg = 100.0
    resolution = "640x480"            # images mode only

    [starts]                          # x, z in metres, phi in degrees (the goal at the origin)
    grid = { x = [-4.0, 4.0, 5], z = [-10.0, -4.0, 4], phi_deg = [-60.0, 60.0, 3] }
    # random = { n = 200, x = [-4.0, 4.0], z = [-10.0, -4.0], phi_deg = [-60.0, 60.0], seed = 0 }
    # list = [[-4.0, -6.0, -50.0], [-2.0, -10.0, 0.0], [3.0, -8.0, 40.0]]

    [success]                         # a run succeeds when it ends this close to the goal
    position_m = 0.05
    heading_deg = 2.0

In ``truth`` mode the perception axes (noise, outliers, fov, seed, calibration) do not apply:
they take one value each, and the controller becomes the law it runs (``"polar"`` for the
published and epihome's schemes, ``"aicardi"``), so a truth sweep has one run a start per law,
gain and limit setting. Every run has an ``index`` (its place in the expansion) and
a ``run_id`` (a hash of its axis values), so a resumed or redistributed sweep writes the same
rows.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from epihome.errors import InvalidParameterError

MODES = ("points", "truth", "images")
#: controllers a sweep can run: the published scheme, epihome's, epihome's state with the
#: Astolfi / Aicardi law (epihome.control.aicardi; its terminal phase off), and servoing from
#: E_ct alone with no virtual target (epihome.pipeline.pbvs; points mode only), and
#: homography-based homing on a scene plane (epihome.pipeline.homography; points mode only)
CONTROLLERS = ("published", "ours", "aicardi", "pbvs", "homography")
#: controllers that run in the points mode only (no image front end)
POINTS_ONLY = ("pbvs", "homography")
#: the points mode's scenes (epihome.perception.scene): the reference cloud, one wall
SCENES = ("cloud", "plane")
#: the axes, in the order a run's fields are listed, with their defaults (None: the
#: controller's or the camera's own)
AXES: dict[str, Any] = {
    "mode": "points",
    "controller": "published",
    "scene": "cloud",
    "noise_px": 0.0,
    "outliers": 0.0,
    "fov": "unbounded",
    "seed": 0,
    "focal_mm": None,
    "x0_px": None,
    "y0_px": None,
    "k_rho": None,
    "k_phi": None,
    "k_alpha": None,
    "v_max": None,
    "omega_max_deg": None,
    "resolution": "640x480",
}
#: axes that do not apply to truth runs (the law on the true state)
PERCEPTION_AXES = ("controller", "scene", "noise_px", "outliers", "fov", "seed", "focal_mm",
                   "x0_px", "y0_px", "resolution")  # fmt: skip
_TOP = {"horizon_s", "starts", "success", "name", *AXES}
_STRING_AXES = {"mode", "controller", "scene", "fov", "resolution"}


@dataclass(frozen=True)
class Run:
    """One closed loop of a sweep: its place, its id, its start and its axis values."""

    index: int
    run_id: str
    start_x_m: float
    start_z_m: float
    start_phi_deg: float
    axes: dict[str, Any] = field(hash=False)

    def row(self) -> dict[str, Any]:
        """The run's columns of a result row (every axis value; None where unset)."""
        return {
            "index": self.index, "run_id": self.run_id, "start_x_m": self.start_x_m,
            "start_z_m": self.start_z_m, "start_phi_deg": self.start_phi_deg, **self.axes,
        }  # fmt: skip


@dataclass(frozen=True)
class SweepConfig:
    """A parsed sweep file (see the module docstring)."""

    starts_deg: np.ndarray  # (N, 3): x m, z m, phi deg
    axes: dict[str, list[Any]]
    horizon_s: float = 450.0
    success_position_m: float = 0.05
    success_heading_deg: float = 2.0
    name: str = "sweep"
    source: dict[str, Any] = field(default_factory=dict)  # the file's table, for sweep.json

    def runs(self) -> list[Run]:
        """Every run, in the expansion order (starts slowest, the last axis fastest)."""
        names = list(self.axes)
        combos: list[dict[str, Any]] = []
        seen: set[str] = set()
        for combo in itertools.product(*(self.axes[n] for n in names)):
            values = dict(zip(names, combo, strict=True))
            if values["mode"] == "truth":  # the law alone: the controller names its law
                law = "aicardi" if values["controller"] == "aicardi" else "polar"
                values.update({a: AXES[a] for a in PERCEPTION_AXES})
                values["controller"], values["scene"] = law, None
            if values["mode"] != "images":
                values["resolution"] = None
            else:  # the rendered room is the images mode's scene
                values["scene"] = None
            key = json.dumps(values, sort_keys=True)
            if key not in seen:  # a truth run repeated by the perception axes
                seen.add(key)
                combos.append(values)
        runs: list[Run] = []
        for x, z, phi in self.starts_deg.tolist():
            for values in combos:
                ident = json.dumps([x, z, phi, values], sort_keys=True).encode()
                run_id = hashlib.blake2b(ident, digest_size=8).hexdigest()
                runs.append(Run(len(runs), run_id, x, z, phi, dict(values)))
        return runs


def _fail(path: str, message: str) -> InvalidParameterError:
    return InvalidParameterError(f"{path}: {message}")


def _as_list(key: str, value: Any) -> list[Any]:
    values = value if isinstance(value, list) else [value]
    if not values:
        raise _fail(key, "an empty list gives no runs; give at least one value")
    return values


def _check_axis(key: str, values: list[Any]) -> list[Any]:
    out = []
    for v in values:
        if key in _STRING_AXES:
            if not isinstance(v, str):
                raise _fail(key, f"expected a string, got {v!r}")
        elif isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise _fail(key, f"expected a finite number, got {v!r}")
        if key == "mode" and v not in MODES:
            raise _fail(key, f"unknown mode {v!r}; choose from {', '.join(MODES)}")
        if key == "controller" and v not in CONTROLLERS:
            raise _fail(key, f"unknown controller {v!r}; choose from {', '.join(CONTROLLERS)}")
        if key == "scene" and v not in SCENES:
            raise _fail(key, f"unknown scene {v!r}; choose from {', '.join(SCENES)}")
        if key == "fov" and v not in ("unbounded", "image"):
            raise _fail(key, f"fov must be 'unbounded' or 'image', got {v!r}")
        if key == "seed" and (not isinstance(v, int) or v < 0):
            raise _fail(key, f"seeds are integers >= 0, got {v!r}")
        if key in ("noise_px", "outliers") and v < 0:
            raise _fail(key, f"must be >= 0, got {v!r}")
        if key == "outliers" and v >= 1:
            raise _fail(key, f"is a fraction in [0, 1), got {v!r}")
        if key in ("focal_mm", "k_rho", "k_phi", "k_alpha", "v_max", "omega_max_deg") and v <= 0:
            raise _fail(key, f"must be > 0, got {v!r}")
        out.append(float(v) if isinstance(v, int | float) and key != "seed" else v)
    if len(set(map(repr, out))) != len(out):
        raise _fail(key, f"repeats a value: {values!r}")
    return out


def _range(path: str, spec: Any, with_n: bool) -> tuple[float, float, int]:
    n_items = 3 if with_n else 2
    if not (isinstance(spec, list) and len(spec) == n_items):
        shape = "[lo, hi, n]" if with_n else "[lo, hi]"
        raise _fail(path, f"expected {shape}, got {spec!r}")
    lo, hi = spec[0], spec[1]
    for v in (lo, hi):
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise _fail(path, f"bounds must be finite numbers, got {spec!r}")
    if hi < lo:
        raise _fail(path, f"lo > hi in {spec!r}")
    n = 0
    if with_n:
        n = spec[2]
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise _fail(path, f"the count must be an integer >= 1, got {n!r}")
    return float(lo), float(hi), n


def _starts(spec: Any) -> np.ndarray:
    if not isinstance(spec, dict) or len(spec) != 1:
        raise _fail("starts", "give exactly one of grid, random or list, e.g. [starts] "
                    "list = [[-4.0, -6.0, -50.0]]")  # fmt: skip
    ((kind, body),) = spec.items()
    if kind == "list":
        a = np.asarray(body, dtype=object)
        if a.ndim != 2 or a.shape[1] != 3 or not len(a):
            raise _fail("starts.list", f"expected [[x, z, phi_deg], ...], got {body!r}")
        try:
            pts = np.asarray(body, dtype=float)
        except (TypeError, ValueError):
            raise _fail("starts.list", f"expected numbers, got {body!r}") from None
    elif kind in ("grid", "random"):
        if not isinstance(body, dict):
            raise _fail(f"starts.{kind}", "expected a table, e.g. { x = [-4.0, 4.0, 5], ... }")
        allowed = {"x", "z", "phi_deg"} | ({"n", "seed"} if kind == "random" else set())
        unknown = set(body) - allowed
        missing = {"x", "z", "phi_deg"} - set(body)
        if unknown or missing:
            raise _fail(f"starts.{kind}", f"keys {sorted(allowed)}; unknown {sorted(unknown)}, "
                        f"missing {sorted(missing)}")  # fmt: skip
        if kind == "grid":
            axes = [np.linspace(*_range(f"starts.grid.{k}", body[k], True))
                    for k in ("x", "z", "phi_deg")]  # fmt: skip
            pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        else:
            n, seed = body.get("n"), body.get("seed", 0)
            if isinstance(n, bool) or not isinstance(n, int) or n < 1:
                raise _fail("starts.random.n", f"an integer >= 1, got {n!r}")
            if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
                raise _fail("starts.random.seed", f"an integer >= 0, got {seed!r}")
            rng = np.random.default_rng(seed)
            lo_hi = [_range(f"starts.random.{k}", body[k], False)[:2]
                     for k in ("x", "z", "phi_deg")]  # fmt: skip
            pts = np.column_stack([rng.uniform(lo, hi, n) for lo, hi in lo_hi])
    else:
        raise _fail("starts", f"unknown kind {kind!r}; choose grid, random or list")
    if not np.all(np.isfinite(pts)):
        raise _fail("starts", "starts must be finite numbers")
    at_goal = np.hypot(pts[:, 0], pts[:, 1]) < 1e-9
    if at_goal.any():
        raise _fail("starts", f"{int(at_goal.sum())} start(s) at the goal position (0, 0): "
                    "the bearing is undefined there; move the grid off the origin")  # fmt: skip
    return pts


def parse_sweep(table: dict[str, Any], name: str = "sweep") -> SweepConfig:
    """A :class:`SweepConfig` from a TOML table (errors name the key and the fix)."""
    unknown = sorted(set(table) - _TOP)
    if unknown:
        raise InvalidParameterError(
            f"unknown key(s) {', '.join(unknown)} in the sweep file; known: "
            f"{', '.join(sorted(_TOP))}"
        )
    if "starts" not in table:
        raise _fail("starts", "missing: add a [starts] table (grid, random or list)")
    horizon = table.get("horizon_s", 450.0)
    if isinstance(horizon, bool) or not isinstance(horizon, int | float) or not horizon > 0:
        raise _fail("horizon_s", f"a positive number of seconds, got {horizon!r}")
    success = table.get("success", {})
    if not isinstance(success, dict) or set(success) - {"position_m", "heading_deg"}:
        raise _fail("success", f"a table with position_m and heading_deg, got {success!r}")
    pos, head = success.get("position_m", 0.05), success.get("heading_deg", 2.0)
    for key, v in (("position_m", pos), ("heading_deg", head)):
        if isinstance(v, bool) or not isinstance(v, int | float) or not v > 0:
            raise _fail(f"success.{key}", f"a positive number, got {v!r}")
    axes = {k: _check_axis(k, _as_list(k, table.get(k, d))) for k, d in AXES.items()
            if k in table or d is not None}  # fmt: skip
    axes = {k: axes.get(k, [None]) for k in AXES}
    for name in POINTS_ONLY:
        if name in axes["controller"] and "images" in axes["mode"]:
            raise _fail("controller", f"{name} runs in the points mode only (no image front "
                        f"end); drop images from mode, or {name} from controller")  # fmt: skip
    return SweepConfig(
        starts_deg=_starts(table["starts"]), axes=axes, horizon_s=float(horizon),
        success_position_m=float(pos), success_heading_deg=float(head),
        name=str(table.get("name", name)), source=table,
    )  # fmt: skip


def load_sweep(path: str | Path) -> SweepConfig:
    """Read and check a sweep file (see the module docstring)."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise InvalidParameterError(f"cannot read the sweep file {p}: {exc.strerror}") from None
    try:
        table = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InvalidParameterError(f"{p} is not valid TOML: {exc}") from None
    return parse_sweep(table, name=p.stem)


__all__ = [
    "AXES",
    "CONTROLLERS",
    "MODES",
    "POINTS_ONLY",
    "SCENES",
    "Run",
    "SweepConfig",
    "load_sweep",
    "parse_sweep",
]
