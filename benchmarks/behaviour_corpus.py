"""Record the controllers' per-step commands and statuses, and check later code against them.

    python benchmarks/behaviour_corpus.py record DIR [--jobs N] [--only SUBSTRING]
    python benchmarks/behaviour_corpus.py compare DIR [--jobs N] [--only SUBSTRING]

A restructuring of the controllers must not change what a robot is sent. ``record`` runs a
fixed corpus and writes, per run, every control step's ``(t, v, omega, status, mode,
message)`` to ``DIR/<run>.json`` (floats as their shortest exact text); ``compare`` runs the
corpus again and reports every run whose commands or statuses differ, with the first step
that differs. It exits 1 on any difference.

The corpus (about 8 minutes on one core; ``--jobs 2`` halves it):

- the points loop, epihome's scheme and the published scheme, from the three published starts,
  noise-free and at 0.5 px with 10 % outliers (300 s each);
- every points-loop case of the fault campaign (:data:`epihome.experiments.faults.CASES`) from
  the campaign's first start (300 s);
- the rendered room at 320 x 240, both schemes from the first real-platform start (60 s), and
  the campaign's image cases (40 s);
- a replay of each homing segment of the development recordings in ``../shared/data/real``
  (skipped, and said, when that folder is absent), with the truth's motion.

Commands must be identical; where a change had to reorder floating-point operations, say where
and why, and compare with ``--tol 1e-12``. A change of behaviour on purpose re-records the
corpus. Not part of the default test suite (the runs take minutes).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
REAL = ROOT.parent / "shared" / "data" / "real"
SEGMENTS = {
    "kitti06_000000-000050": ("straight_031-050", "straight_010-035", "far_000-030"),
    "kitti01_000000-000050": ("in_turn_001-020", "in_turn_hard_016-035", "turn_exit_028-050"),
}

Step = tuple[float, float, float, str, str, str]


def _cmd_step(t: float, cmd: Any) -> Step:
    return (float(t), float(cmd.v), float(cmd.omega), str(cmd.status), str(cmd.mode),
            str(cmd.message))  # fmt: skip


def _points_run(start_deg: tuple[float, float, float], scheme: str, noise_px: float,
                fault: Any = None, duration_s: float = 300.0) -> list[Step]:  # fmt: skip
    from epihome.control.law import Gains
    from epihome.control.limits import RobotLimits
    from epihome.experiments.faults import PATIENCE_S
    from epihome.perception.camera import PinholeCamera
    from epihome.perception.scene import reference_scene
    from epihome.pipeline.homing import HomingConfig
    from epihome.sim.truth import SimConfig
    from epihome.sim.vision import VisionConfig, simulate_vision

    steps: list[Step] = []
    cam = PinholeCamera.reference()
    x, z, phi = start_deg
    start = np.array([x, z, math.radians(phi)])
    sim = SimConfig(duration=duration_s)
    if fault is not None:  # as the fault campaign builds the run
        ctrl = cam.with_errors(focal_mm=fault.focal_mm, x0=fault.dx0_px, y0=fault.dy0_px)
        homing = HomingConfig(
            gains=Gains(), limits=RobotLimits.p3dx(), focal_px=cam.fx, seed=0,
            threshold_px=max(1.0, 3.0 * fault.noise_px),
        )  # fmt: skip
        vis = VisionConfig(camera=cam, ctrl_camera=ctrl, noise_px=fault.noise_px,
                           outliers=fault.outliers, seed=0)  # fmt: skip
        simulate_vision(start, reference_scene(0).points, homing, vis, sim, faults=fault.faults,
                        patience_s=PATIENCE_S, on_step=lambda t, p, c, i, im: steps.append(
                            _cmd_step(t, c)))  # fmt: skip
        return steps
    make = HomingConfig.ours if scheme == "ours" else HomingConfig.published
    homing = make(threshold_px=max(1.0, 3.0 * noise_px), seed=1)
    vis = VisionConfig(camera=cam, noise_px=noise_px, outliers=0.1 if noise_px else 0.0, seed=1)
    simulate_vision(start, reference_scene(0).points, homing, vis,
                    replace(sim, stop_at_tolerance=False),
                    on_step=lambda t, p, c, i, im: steps.append(_cmd_step(t, c)))  # fmt: skip
    return steps


def _image_run(start_deg: tuple[float, float, float], scheme: str, fault: Any = None,
               duration_s: float = 60.0) -> list[Step]:  # fmt: skip
    from epihome.control.law import Gains
    from epihome.control.limits import RobotLimits
    from epihome.experiments.faults import PATIENCE_S
    from epihome.pipeline.homing import HomingConfig
    from epihome.pipeline.image_homing import ImageConfig, ImageHomingController
    from epihome.sim.image_loop import simulate_images
    from epihome.sim.truth import SimConfig
    from epihome.world.room import RoomWorld, world_camera

    steps: list[Step] = []
    x, z, phi = start_deg
    start = np.array([x, z, math.radians(phi)])
    sink: Callable[..., None] = lambda t, p, c, i, im: steps.append(_cmd_step(t, c))  # noqa: E731
    cam = world_camera((320, 240))
    with RoomWorld(cam) as world:
        sim = SimConfig(duration=duration_s)
        if fault is not None:
            ctrl = cam.with_errors(
                focal_mm=fault.focal_mm,
                x0=None if fault.dx0_px is None else cam.cx + fault.dx0_px,
                y0=None if fault.dy0_px is None else cam.cy + fault.dy0_px,
            )
            homing = HomingConfig(gains=Gains(), limits=RobotLimits.p3dx())
            with ImageHomingController(ctrl, homing) as ctl:
                simulate_images(start, world, sim=sim, controller=ctl, faults=fault.faults,
                                patience_s=PATIENCE_S, on_step=sink)  # fmt: skip
            return steps
        published = scheme == "published"
        homing = (HomingConfig.published if published else HomingConfig.ours)(seed=1)
        image = ImageConfig.published() if published else ImageConfig()
        with ImageHomingController(cam, homing, image) as ctl:
            simulate_images(start, world, sim=sim, controller=ctl, on_step=sink)
    return steps


def _replay_run(sequence: str, segment: str) -> list[Step]:
    from real_sequences import load_segment  # this folder's script: the same segment loading

    from epihome.experiments.replay import ReplayConfig, replay, truth_motion

    seg = load_segment(REAL / sequence, segment)
    steps: list[Step] = []
    replay(seg.frames, seg.target, seg.camera, ReplayConfig(), motion_of=truth_motion(seg.truth),
           on_frame=lambda k, f, c, i: steps.append(_cmd_step(f.t_s, c)))  # fmt: skip
    return steps


def corpus() -> dict[str, tuple[Callable[..., list[Step]], tuple]]:
    """Run name -> (function, arguments)."""
    from epihome.experiments.faults import CASES, STARTS
    from epihome.experiments.published import FULL_STARTS_DEG, ROBOT_STARTS_DEG

    runs: dict[str, tuple[Callable[..., list[Step]], tuple]] = {}
    for s in FULL_STARTS_DEG:
        for scheme in ("published", "ours"):
            for noise in (0.0, 0.5):
                runs[f"points {scheme} {noise:g}px {s}"] = (_points_run, (s, scheme, noise))
    for case in CASES:
        if case.loop == "points":
            runs[f"fault points {case.name} {STARTS[0]}"] = (
                _points_run, (STARTS[0], "fault", 0.0, case)
            )  # fmt: skip
        else:
            runs[f"fault images {case.name} {ROBOT_STARTS_DEG[0]}"] = (
                _image_run, (ROBOT_STARTS_DEG[0], "fault", case, 40.0)
            )  # fmt: skip
    for scheme in ("published", "ours"):
        runs[f"images {scheme} {ROBOT_STARTS_DEG[0]}"] = (_image_run, (ROBOT_STARTS_DEG[0], scheme))
    if REAL.is_dir():
        for seq, segs in SEGMENTS.items():
            for seg in segs:
                runs[f"replay {seq} {seg}"] = (_replay_run, (seq, seg))
    return runs


def _file(directory: Path, name: str) -> Path:
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in name)
    return directory / f"{safe}.json"


def _execute(name: str) -> tuple[str, list[Step]]:
    fn, args = corpus()[name]
    return name, fn(*args)


def _differs(old: list[list], new: list[Step], tol: float) -> str | None:
    """The first difference, or None."""
    for k, (a, b) in enumerate(zip(old, new, strict=False)):
        t0, v0, w0, s0, m0, msg0 = a
        t1, v1, w1, s1, m1, msg1 = b
        if t0 != t1:
            return f"step {k}: t {t0!r} -> {t1!r}"
        dv, dw = abs(v0 - v1), abs(w0 - w1)
        if dv > tol or dw > tol or (tol == 0 and (v0, w0) != (v1, w1)):
            return f"step {k} (t {t0:g} s): (v, omega) ({v0!r}, {w0!r}) -> ({v1!r}, {w1!r})"
        if (s0, m0) != (s1, m1):
            return f"step {k} (t {t0:g} s): status/mode {s0}/{m0} -> {s1}/{m1}"
        if msg0 != msg1:
            return f"step {k} (t {t0:g} s): message {msg0!r} -> {msg1!r}"
    if len(old) != len(new):
        return f"{len(old)} steps recorded, {len(new)} now"
    return None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("action", choices=("record", "compare", "list"))
    ap.add_argument("directory", type=Path, nargs="?")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--only", default="", help="runs whose name contains this text")
    ap.add_argument("--tol", type=float, default=0.0, help="allowed |dv|, |domega| (default 0)")
    a = ap.parse_args(argv)
    names = [n for n in corpus() if a.only in n]
    if a.action == "list":
        print("\n".join(names))
        return 0
    if a.directory is None:
        ap.error("give the corpus directory")
    if not REAL.is_dir():
        print(f"note: {REAL.name} recordings absent: the replay runs are skipped")
    if a.action == "record":
        a.directory.mkdir(parents=True, exist_ok=True)
    with ProcessPoolExecutor(a.jobs) as pool:
        results = pool.map(_execute, names) if a.jobs > 1 else map(_execute, names)
        bad = 0
        for name, steps in results:
            path = _file(a.directory, name)
            if a.action == "record":
                path.write_text(json.dumps({"name": name, "steps": steps}) + "\n")
                print(f"recorded {name}: {len(steps)} steps")
                continue
            if not path.exists():
                print(f"MISSING {name}: not in the recorded corpus")
                bad += 1
                continue
            why = _differs(json.loads(path.read_text())["steps"], steps, a.tol)
            bad += why is not None
            tail = f": {why}" if why else ""
            print(f"{'DIFFERS' if why else 'same   '} {name} ({len(steps)} steps){tail}")
    if a.action == "compare":
        print(f"{len(names) - bad} of {len(names)} runs identical")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
