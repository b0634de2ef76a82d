"""The state estimate on real sequences, next to a plain two-view baseline (issue #26).

    python benchmarks/real_sequences.py [--data DIR] [--motion none|truth] [--json]
                                        [--write-readme]

Replays every homing segment of the development recordings (default ``../shared/data/real``
beside the project: KITTI 06 and 01 segments, each ending at its goal frame) with the default
settings, as ``epihome replay SEG --target GOAL --truth poses.txt --truth-format kitti``
does, and compares each frame's bearing ``psi`` and heading ``phi`` with the ground truth in
the goal camera's frame. The goal frame itself is not scored (its state is zero by
construction). Next to it, the figures of the segment's ``<segment>_baseline.csv``: OpenCV
SIFT, ratio 0.8, USAC_MAGSAC at 1 px and recoverPose of every frame against the goal image,
no tracking and no filtering.

Columns: psi and phi error median and p90 (deg) over the frames with a state; frames with a
state (status "ok" or "arrived"); "ok" frames whose psi or phi error exceeds 10 deg (a wrong
state reported as good; the coasted ones included, in brackets, as they drive the robot too);
frames coasted on the filter's
prediction (status "ok" with ``Command.coasting``: no measurement, or one its gate refused;
at most ``max_rejects`` in a row) and refused as "estimate unconfirmed" (the target view
contradicted the virtual target); replay speed as a multiple of real time (wall time of the
whole replay, the target image's features included). ``--motion truth`` feeds the
truth's velocities to the observer and the filter (the default, like the CLI's, is none).
``--write-readme`` replaces this benchmark's table in benchmarks/README.md. When the data
folder is absent the script says so and exits 0 (the recordings are not part of the project:
their licence is non-commercial).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np

from epihome.experiments.replay import ReplayConfig, evaluate, replay, truth_motion
from epihome.io.sources import open_source
from epihome.io.truth import CameraTrajectory, load_times, load_truth
from epihome.perception.camera import PinholeCamera
from epihome.pipeline.command import UNCONFIRMED_STATE

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "real"
STATE = ("ok", "arrived")
WRONG_DEG = 10.0
README = ROOT / "benchmarks" / "README.md"
BEGIN, END = "<!-- real_sequences: begin -->", "<!-- real_sequences: end -->"


def _err_deg(est_deg: np.ndarray, true_deg: np.ndarray) -> np.ndarray:
    """Absolute angle difference in degrees, modulo 360."""
    return np.abs((est_deg - true_deg + 180.0) % 360.0 - 180.0)


def _stats(e: np.ndarray) -> tuple[float, float]:
    e = e[np.isfinite(e)]
    if not e.size:
        return math.nan, math.nan
    return float(np.median(e)), float(np.percentile(e, 90))


def baseline(csv_path: Path) -> dict[str, float]:
    """Median and p90 psi / phi errors (deg) of the baseline CSV's frames with a pose."""
    with csv_path.open() as f:
        rows = [r for r in csv.DictReader(f) if r["status"] == "ok"]
    psi = np.array([float(r["psi_err_deg"]) for r in rows])
    phi = np.array([float(r["phi_err_deg"]) for r in rows])
    (pm, p9), (hm, h9) = _stats(psi), _stats(phi)
    return {"psi_med": pm, "psi_p90": p9, "phi_med": hm, "phi_p90": h9, "frames": len(rows)}


class Segment(NamedTuple):
    camera: PinholeCamera
    frames: list  # the source's frames first..goal (t_s, image, name)
    target: np.ndarray  # the goal frame, RGB
    target_name: str
    truth: CameraTrajectory


def load_segment(folder: Path, segment: str) -> Segment:
    """Frames ``first..goal`` of ``folder`` (a segment named ``<what>_<first>-<goal>``), its
    camera, goal image and truth."""
    fx, fy, cx, cy, w, h = (float(s) for s in (folder / "camera.txt").read_text().split()[:6])
    camera = PinholeCamera.from_intrinsics(fx, fy, cx, cy, w, h, origin_px=(0.0, 0.0))
    first, goal = (int(s) for s in segment.rsplit("_", 1)[1].split("-"))
    times = load_times(folder / "times.txt")
    traj = load_truth(folder / "poses.txt", "kitti", times=times)
    target_path = folder / "images" / f"{goal:06d}.png"
    target = cv2.cvtColor(cv2.imread(str(target_path)), cv2.COLOR_BGR2RGB)
    with open_source(folder / "images", times=times) as src:
        frames = [f for k, f in enumerate(src) if first <= k <= goal]
    return Segment(camera, frames, target, target_path.name, traj)


def run_segment(folder: Path, segment: str, motion: str = "none") -> dict[str, object]:
    """Replay one segment (frames ``first..goal`` of ``folder``) and score it."""
    seg = load_segment(folder, segment)
    motion_of = truth_motion(seg.truth) if motion == "truth" else None
    tic = time.perf_counter()
    res = replay(seg.frames, seg.target, seg.camera, ReplayConfig(), motion_of=motion_of)
    wall = time.perf_counter() - tic
    evaluate(res, seg.truth, target_name=seg.target_name)
    rows = res.rows[:-1]  # the goal frame is not scored
    status = np.array([r["status"] for r in rows])
    has = np.isin(status, STATE)
    psi_e = _err_deg(
        np.array([r["psi_deg"] for r in rows]), np.array([r["psi_true_deg"] for r in rows])
    )
    phi_e = _err_deg(
        np.array([r["phi_deg"] for r in rows]), np.array([r["phi_true_deg"] for r in rows])
    )
    (pm, p9), (hm, h9) = _stats(psi_e[has]), _stats(phi_e[has])
    coasting = np.array([bool(r["coasting"]) for r in rows], dtype=bool)
    wrong = (psi_e > WRONG_DEG) | (phi_e > WRONG_DEG)
    # a coasted state drives the robot as a measured one does: both count
    wrong_ok = int(np.count_nonzero((status == "ok") & wrong))
    wrong_coasted = int(np.count_nonzero((status == "ok") & coasting & wrong))
    coasted = int(np.count_nonzero(coasting))
    refused = int(np.count_nonzero(status == UNCONFIRMED_STATE))
    duration = float(res.t_s[-1] - res.t_s[0]) if len(res.t_s) > 1 else math.nan
    return {
        "segment": f"{folder.name.split('_')[0]} {segment}", "frames": len(rows),
        "with_state": int(np.count_nonzero(has)), "psi_med": pm, "psi_p90": p9, "phi_med": hm,
        "phi_p90": h9, "wrong_ok": wrong_ok, "wrong_coasted": wrong_coasted, "coasted": coasted,
        "refused": refused, "x_real_time": duration / wall if wall > 0 else 0.0,
        "baseline": baseline(folder / f"{segment}_baseline.csv"),
    }  # fmt: skip


def segments(data: Path) -> list[tuple[Path, str]]:
    return [(csv_path.parent, csv_path.name[: -len("_baseline.csv")])
            for csv_path in sorted(data.glob("*/*_baseline.csv"))]  # fmt: skip


def table(results: list[dict]) -> str:
    def f(x: float) -> str:
        return "-" if not math.isfinite(x) else f"{x:.2f}"

    lines = [
        "| segment | psi med / p90 | phi med / p90 | frames with a state | ok frames > 10 deg "
        "(coasted) "
        "| coasted / refused | x real time | baseline psi med / p90 | baseline phi med / p90 |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        b = r["baseline"]
        lines.append(
            f"| {r['segment']} | {f(r['psi_med'])} / {f(r['psi_p90'])} | {f(r['phi_med'])} / "
            f"{f(r['phi_p90'])} | {r['with_state']} / {r['frames']} | {r['wrong_ok']} "
            f"({r['wrong_coasted']}) | "
            f"{r['coasted']} / {r['refused']} | "
            f"{r['x_real_time']:.1f} | {f(b['psi_med'])} / {f(b['psi_p90'])} | "
            f"{f(b['phi_med'])} / {f(b['phi_p90'])} |"
        )
    return "\n".join(lines)


def write_readme(text: str) -> None:
    doc = README.read_text()
    if BEGIN in doc and END in doc:
        head, rest = doc.split(BEGIN, 1)
        doc = head + BEGIN + "\n" + text + "\n" + END + rest.split(END, 1)[1]
    else:
        doc = doc.rstrip() + "\n\n" + BEGIN + "\n" + text + "\n" + END + "\n"
    README.write_text(doc)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--motion", choices=("none", "truth"), default="none")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--write-readme", action="store_true")
    a = ap.parse_args(argv)
    if not a.data.is_dir():
        print(f"{a.data}: no development recordings here; nothing to replay")
        return 0
    results = [run_segment(folder, seg, a.motion) for folder, seg in segments(a.data)]
    if a.json:
        print(json.dumps(results, indent=1))
    text = table(results)
    print(text)
    if a.write_readme:
        write_readme(f"Motion: {a.motion}.\n\n{text}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
