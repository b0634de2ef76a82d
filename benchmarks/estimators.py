"""Compare essential-matrix estimators on upright and general motion (docs/method.md section 6).

Run as ``python benchmarks/estimators.py [--trials N] [--motion upright|general|both] [--json]``.

Methods, all on the same data and timed from correspondences to a relative pose ``(R, t)``:

- ``upright``: :class:`epihome.estimation.RobustEstimator` with the 3-point upright solver,
  then :func:`epihome.estimation.decompose_essential`;
- ``8point``: the same wrapper with the normalized 8-point solver;
- ``5point``: the same wrapper with the five-point solver (LO, then Levenberg-Marquardt on the
  essential manifold);
- ``opencv_ransac`` / ``opencv_magsac``: ``cv2.findEssentialMat`` (``cv2.RANSAC`` /
  ``cv2.USAC_MAGSAC``, normalized points, ``K = I``) followed by ``cv2.recoverPose``;
- ``poselib``: ``poselib.estimate_relative_pose`` (pixel points, pinhole camera, ``success_prob``
  0.999, ``min_iterations`` 10) when the optional ``poselib`` package is importable.

Data: a 640 x 480 pinhole camera (focal 640 px), points at depths 3-10 in front of both
cameras; ``upright`` motion: rotation about the vertical axis (|theta| <= 40 deg) and a unit
translation with a clear vertical component (|t_y| >= 0.5); ``general`` motion: a rotation of
up to 30 deg about a random axis and a unit translation in a random direction (every record
has its ``motion``); N = 30, 100, 300 correspondences, Gaussian pixel noise 0.5 / 1 px, 0 / 20
/ 40 % outliers (x2 uniform in the image); threshold 1 px (1 / 640 in normalized units). All
methods get the same data; each runs over all trials of a setting in turn (``--interleave``:
round-robin on each trial, which leaves every method with caches cooled by the others), each
estimate ``--repeats`` times identically (the fastest run is its time: interference from other
processes removed), one thread everywhere, after a warm-up.
Metrics per setting: median time per estimate (ms), median rotation and translation-direction
errors (deg; an exception counts as 180), failure rate (an error above 5 deg or an exception).
"""

from __future__ import annotations

import _one_thread  # noqa: F401 (one BLAS thread: before NumPy loads)

# isort: split

import argparse
import json
import os
import platform
import sys
import time
from collections.abc import Callable

import cv2
import numpy as np
from _scenes import F_PX, H_PX, W_PX, matches

from epihome.estimation import (
    RobustEstimator,
    decompose_essential,
    relative_pose_error,
    rotation_y,
)

cv2.setNumThreads(1)

THRESHOLD_PX = 1.0
FAIL_DEG = 5.0
SIZES = (30, 100, 300)
NOISES = (0.5, 1.0)
OUTLIERS = (0.0, 0.2, 0.4)

PoseFn = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    k = axis / np.linalg.norm(axis)
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * K @ K


def make_trial(
    rng: np.random.Generator, n: int, noise_px: float, outliers: float, motion: str = "upright"
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Normalized correspondences ``(x1, x2)`` and the true ``(R, t)`` (``X2 = R X1 + t``)."""
    if motion == "general":
        R = _rotation(rng.normal(size=3), np.radians(rng.uniform(0.0, 30.0)))
        t = rng.normal(size=3)
    else:
        R = rotation_y(np.radians(rng.uniform(-40.0, 40.0)))
        t = np.array(
            [rng.uniform(-1, 1), rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 1.0),
             rng.uniform(-1, 1)]
        )  # fmt: skip
    t /= np.linalg.norm(t)
    x1, x2 = matches(rng, R, t, n, noise_px, outliers)
    return x1, x2, R, t


class Ours:
    """An epihome robust estimator, then its pose (``decompose_essential`` of its ``E`` when
    it has none); ``reseed`` per trial."""

    def __init__(self, solver: str) -> None:
        self.est = RobustEstimator(solver, threshold=THRESHOLD_PX / F_PX, seed=0)

    def reseed(self, seed: int) -> None:
        self.est.reseed(seed)

    def __call__(self, x1: np.ndarray, x2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        e = self.est(x1, x2)
        if e.R is not None:  # the refinement's pose (cheirality of the inliers)
            return e.R, e.t
        R, t, _ = decompose_essential(e.E, x1[e.inliers], x2[e.inliers])
        return R, t


def opencv(flag: int) -> PoseFn:
    eye = np.eye(3)

    def run(x1: np.ndarray, x2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        E, mask = cv2.findEssentialMat(x1, x2, eye, flag, 0.999, THRESHOLD_PX / F_PX)
        if E is None:
            raise RuntimeError("findEssentialMat found no E")
        _, R, t, _ = cv2.recoverPose(E[:3], x1, x2, eye, mask=mask)
        return R, t.ravel()

    return run


def poselib_fn() -> PoseFn | None:
    try:
        import poselib
    except ImportError:
        return None
    cam = {"model": "PINHOLE", "width": int(W_PX), "height": int(H_PX)}
    cam["params"] = [F_PX, F_PX, 0.0, 0.0]
    ransac = {"max_epipolar_error": THRESHOLD_PX, "success_prob": 0.999, "min_iterations": 10}

    def run(x1: np.ndarray, x2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pose, _ = poselib.estimate_relative_pose(x1 * F_PX, x2 * F_PX, cam, cam, ransac, {})
        return pose.R, np.asarray(pose.t)

    return run


def methods() -> dict[str, PoseFn]:
    out: dict[str, PoseFn] = {
        "upright": Ours("upright"),
        "8point": Ours("8point"),
        "5point": Ours("5point"),
        "opencv_ransac": opencv(cv2.RANSAC),
        "opencv_magsac": opencv(cv2.USAC_MAGSAC),
    }
    pl = poselib_fn()
    if pl is not None:
        out["poselib"] = pl
    return out


def timed(
    fn: PoseFn, x1: np.ndarray, x2: np.ndarray, seed: int, repeats: int
) -> tuple[float, np.ndarray, np.ndarray]:
    """``(fastest time of `repeats` identical runs in ms, R, t)``; raises what ``fn`` raises.

    Each repeat does the same work (our estimators are reseeded; OpenCV and PoseLib seed each
    call themselves), so the minimum removes interference from other processes only.
    """
    best = np.inf
    out = None
    for _ in range(repeats):
        if isinstance(fn, Ours):
            fn.reseed(seed)
        t0 = time.perf_counter()
        out = fn(x1, x2)
        best = min(best, time.perf_counter() - t0)
    assert out is not None
    return best * 1e3, out[0], out[1]


def run(
    trials: int, seed: int, repeats: int, interleave: bool, progress: bool,
    motions: tuple[str, ...] = ("upright", "general"),
) -> list[dict[str, object]]:  # fmt: skip
    meth = methods()
    rng = np.random.default_rng(seed)
    warm = [make_trial(rng, 100, 0.5, 0.2) for _ in range(10)]
    for fn in meth.values():  # warm-up: imports, caches, buffers
        for x1, x2, _, _ in warm:
            try:
                fn(x1, x2)
            except Exception:  # noqa: BLE001 - a failure is a result, not an error
                pass
    records = []
    settings = [
        (mo, n, no, ou) for mo in motions for n in SIZES for no in NOISES for ou in OUTLIERS
    ]
    for motion, n, noise, outl in settings:
        data = [make_trial(rng, n, noise, outl, motion) for _ in range(trials)]
        res: dict[str, list[tuple[float, float, float]]] = {k: [] for k in meth}
        if interleave:  # round-robin: every method on each trial in turn
            order = [(tr, name) for tr in range(trials) for name in meth]
        else:  # each method over all trials of the setting (warm caches for all)
            order = [(tr, name) for name in meth for tr in range(trials)]
        for trial, name in order:
            x1, x2, R, t = data[trial]
            t0 = time.perf_counter()
            try:
                ms, Re, te = timed(meth[name], x1, x2, seed + trial, repeats)
                rot, tr_err = relative_pose_error(Re, te, R, t)
            except Exception:  # noqa: BLE001
                ms = (time.perf_counter() - t0) * 1e3 / repeats
                rot = tr_err = 180.0
            res[name].append((ms, rot, tr_err))
        for name, vals in res.items():
            v = np.array(vals)
            records.append(
                {
                    "method": name,
                    "motion": motion,
                    "n": n,
                    "noise_px": noise,
                    "outliers": outl,
                    "median_ms": float(np.median(v[:, 0])),
                    "rot_err_deg": float(np.median(v[:, 1])),
                    "trans_err_deg": float(np.median(v[:, 2])),
                    "fail_rate": float(np.mean((v[:, 1] > FAIL_DEG) | (v[:, 2] > FAIL_DEG))),
                }
            )
        if progress:
            print(f"  done {motion} N={n} noise={noise} outliers={outl}", file=sys.stderr)
    return records


def machine() -> dict[str, str]:
    cpu = platform.processor() or "unknown"
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    info = {
        "nproc": str(os.cpu_count()),
        "cpu": cpu,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "opencv": cv2.__version__,
    }
    try:
        import poselib

        info["poselib"] = getattr(poselib, "__version__", "installed")
    except ImportError:
        info["poselib"] = "not installed"
    return info


Floor = tuple[str, bool, str]  # (the relation, whether it holds, the numbers)


def _errors_at_most(name: str, a: dict, b: dict) -> Floor:
    """Both median errors of ``a`` at most ``b``'s."""
    return (
        name,
        a["rot_err_deg"] <= b["rot_err_deg"] and a["trans_err_deg"] <= b["trans_err_deg"],
        f"rot {a['rot_err_deg']:.3f} vs {b['rot_err_deg']:.3f}, "
        f"trans {a['trans_err_deg']:.3f} vs {b['trans_err_deg']:.3f} deg",
    )


def _time_at_most(name: str, a: dict, b: dict, factor: float, ratio_digits: int) -> Floor:
    """The median time of ``a`` at most ``factor`` times ``b``'s."""
    return (
        name,
        a["median_ms"] <= factor * b["median_ms"],
        f"{a['median_ms']:.3f} vs {b['median_ms']:.3f} ms "
        f"(ratio {a['median_ms'] / b['median_ms']:.{ratio_digits}f})",
    )


def _failures_at_most(name: str, a: dict, b: dict) -> Floor:
    """The failure rate of ``a`` at most ``b``'s."""
    return name, a["fail_rate"] <= b["fail_rate"], f"{a['fail_rate']:.2f} vs {b['fail_rate']:.2f}"


def floors(records: list[dict[str, object]]) -> list[Floor]:
    """The required relations between ``upright`` and OpenCV (see benchmarks/README.md)."""
    idx = {
        (r["method"], r["n"], r["noise_px"], r["outliers"]): r
        for r in records
        if r.get("motion", "upright") == "upright"
    }
    gen = {
        (r["method"], r["n"], r["noise_px"], r["outliers"]): r
        for r in records
        if r.get("motion") == "general"
    }
    out = []
    # the five-point estimator at the easy and at the hard general setting
    five = gen.get(("5point", 100, 0.5, 0.2))
    hard = gen.get(("5point", 30, 1.0, 0.4))
    for ref in ("poselib", "opencv_magsac"):
        other = gen.get((ref, 100, 0.5, 0.2))
        if five and other:
            name = f"general, N=100, 0.5 px, 20 %: 5point median errors <= {ref}'s"
            out.append(_errors_at_most(name, five, other))
    pl = gen.get(("poselib", 100, 0.5, 0.2))
    if five and pl:
        name = "general, N=100, 0.5 px, 20 %: 5point time <= 2x poselib's"
        out.append(_time_at_most(name, five, pl, 2.0, 2))
    for ref in ("poselib", "opencv_magsac"):
        other = gen.get((ref, 30, 1.0, 0.4))
        if hard and other:
            name = f"general, N=30, 1 px, 40 %: 5point failure rate <= {ref}'s"
            out.append(_failures_at_most(name, hard, other))
    a = [idx.get((m, 100, 0.5, 0.2)) for m in ("upright", "opencv_magsac", "opencv_ransac")]
    if all(a):
        up, mg, rs = a
        out += [
            _time_at_most("N=100, 0.5 px, 20 %: upright time <= 1/2 MAGSAC", up, mg, 0.5, 3),
            _time_at_most("N=100, 0.5 px, 20 %: upright time <= 1/10 RANSAC", up, rs, 0.1, 3),
            _errors_at_most("N=100, 0.5 px, 20 %: upright median errors <= MAGSAC's", up, mg),
        ]
    b = [idx.get((m, 30, 1.0, 0.4)) for m in ("upright", "opencv_magsac")]
    if all(b):
        up, mg = b
        out.append(_failures_at_most("N=30, 1 px, 40 %: upright failure rate <= MAGSAC's", up, mg))
    return out


def table(records: list[dict[str, object]], trials: int, repeats: int, interleave: bool) -> str:
    lines = [
        "| motion | N | noise px | outliers | method | median ms | rot err deg | trans err deg "
        "| fail |",
        "|---|---:|---:|---:|---|---:|---:|---:|---:|",
    ]
    for r in records:
        lines.append(
            f"| {r.get('motion', 'upright')} | {r['n']} | {r['noise_px']} | {r['outliers']:.0%} | "
            f"{r['method']} | "
            f"{r['median_ms']:.3f} | {r['rot_err_deg']:.3f} | {r['trans_err_deg']:.3f} | "
            f"{r['fail_rate']:.2f} |"
        )
    info = machine()
    head = [
        f"machine: {info['nproc']} cores, {info['cpu']}; python {info['python']}, "
        f"numpy {info['numpy']}, opencv {info['opencv']}, poselib {info['poselib']}",
        f"trials per setting: {trials}; time = fastest of {repeats} identical runs, median over "
        f"trials; {'round-robin' if interleave else 'one method after the other'}; "
        f"threshold {THRESHOLD_PX} px (focal {F_PX:.0f} px); one thread",
        "",
    ]
    tail = ["", "floors:"]
    for name, ok, detail in floors(records):
        tail.append(f"- {'HOLDS' if ok else 'FAILS'}: {name}: {detail}")
    return "\n".join(head + lines + tail)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=100, help="trials per setting (default 100)")
    p.add_argument("--seed", type=int, default=0, help="seed of data and estimators")
    p.add_argument(
        "--repeats", type=int, default=3, help="identical runs per estimate, fastest kept"
    )
    p.add_argument(
        "--interleave",
        action="store_true",
        help="run the methods round-robin on each trial instead of one after the other",
    )
    p.add_argument(
        "--motion", choices=["upright", "general", "both"], default="both",
        help="motion of the trials (default both)",
    )  # fmt: skip
    p.add_argument("--only", default=None, metavar="N,NOISE,OUTLIERS",
                   help="one setting only, e.g. 100,0.5,0.2")  # fmt: skip
    p.add_argument("--json", action="store_true", help="print the records as JSON")
    args = p.parse_args(argv)
    if args.trials < 1 or args.repeats < 1:
        p.error("--trials and --repeats must be >= 1")
    motions = ("upright", "general") if args.motion == "both" else (args.motion,)
    global SIZES, NOISES, OUTLIERS
    if args.only:
        n, no, ou = args.only.split(",")
        SIZES, NOISES, OUTLIERS = (int(n),), (float(no),), (float(ou),)
    records = run(args.trials, args.seed, args.repeats, args.interleave, not args.json, motions)
    if args.json:
        print(json.dumps(records, indent=1))
    else:
        print(table(records, args.trials, args.repeats, args.interleave))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
