"""A fixed corpus of estimator runs, to check that a refactoring leaves every result unchanged.

Run as ``python benchmarks/estimator_corpus.py record DIR`` (once, on the code before the
change), then ``python benchmarks/estimator_corpus.py compare DIR`` (on the code after it).
Not part of the test suite.

Every case runs on seeded synthetic data and stores each of its outputs: for the estimators
``E``, ``inliers``, ``residuals``, ``n_iterations``, ``method``, ``score``, ``structure_ok``,
``warnings``, ``R``, ``t``; for the refinements ``E``, ``R``, ``t``, costs, iterations and
convergence; for a call that raises, the exception's type and message. Arrays go to
``corpus.npz``, everything else to ``corpus.json`` (floats as their exact hexadecimal form).

Cases:

- every solver :func:`~epihome.estimation.make_estimator` offers (``upright``, ``planar``,
  ``8point``, ``5point``, ``8point_lsq`` and, when OpenCV is importable, ``opencv`` and
  ``opencv_magsac``) on general, upright and planar motion, 0 / 0.5 / 2 px of noise, 0 / 20 /
  50 % outliers and N = 8, 12, 30, 100, 300 (each robust estimator called twice, so that its
  persistent random generator and buffers are exercised);
- option variants of :class:`~epihome.estimation.RobustEstimator` (final refinement, no LO,
  support factor, consensus settings, batch and iteration limits, LO settings);
- a wrong focal length (the structure check fires) and general motion given to the
  structured solvers (the fallback to the general model);
- degenerate inputs that raise (identical, collinear, NaN, too few, mismatched, coplanar);
- :meth:`~epihome.estimation.RobustEstimator.refine` from a perturbed true ``E``;
- the Levenberg-Marquardt of :mod:`epihome.estimation.refine` (``refine_checked``,
  ``refine_pose``, ``refine_essential``, ``refine_upright_lm``, ``refine_planar_lm``) on each
  manifold and loss, and ``sampson_residuals`` / ``robust_cost`` / ``sampson_distance``;
- the structured least squares and minimal solvers (upright, planar, quartic roots) and the
  plane and parallax checks.

``compare`` re-runs every case and reports each difference: arrays and floats must be equal
bit for bit; a float difference within ``--atol`` (default 1e-12) is reported as such (an
operation whose order changed), a larger one or any other difference as a failure (exit 1).
"""

# ruff: noqa: B023 - every case's thunk runs before the generator that made it resumes

from __future__ import annotations

import _one_thread  # noqa: F401 (one BLAS thread: before NumPy loads)

# isort: split

import argparse
import dataclasses
import functools
import json
import math
import sys
import zlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
from _scenes import F_PX, matches

from epihome.estimation import (
    RobustEstimator,
    check_parallax,
    check_plane,
    essential_from_pose,
    fit_planar_linear,
    fit_upright_linear,
    make_estimator,
    project_planar,
    project_upright,
    refine_essential,
    refine_planar,
    refine_planar_lm,
    refine_pose,
    refine_upright,
    refine_upright_lm,
    sampson_distance,
    solve_planar_2pt,
    solve_upright_3pt,
)
from epihome.estimation.base import as_correspondences
from epihome.estimation.refine import refine_checked, robust_cost, sampson_residuals
from epihome.estimation.upright import quartic_real_roots, quartic_real_roots_eig

THRESHOLD_PX = 1.0
MOTIONS = ("general", "upright", "planar")
NOISES = (0.0, 0.5, 2.0)
OUTLIERS = (0.0, 0.2, 0.5)
SIZES = (8, 12, 30, 100, 300)
ROBUST = ("upright", "planar", "8point", "5point")


def _seed(name: str) -> int:
    return zlib.crc32(name.encode())


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    k = axis / np.linalg.norm(axis)
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * K @ K


def _pose(rng: np.random.Generator, motion: str) -> tuple[np.ndarray, np.ndarray]:
    if motion == "general":
        R = _rotation(rng.normal(size=3), math.radians(rng.uniform(0.0, 30.0)))
        t = rng.normal(size=3)
    else:
        R = _rotation(np.array([0.0, 1.0, 0.0]), math.radians(rng.uniform(-40.0, 40.0)))
        ty = rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 1.0) if motion == "upright" else 0.0
        t = np.array([rng.uniform(-1, 1), ty, rng.uniform(-1, 1)])
    return R, t / np.linalg.norm(t)


#: The corpus's matches (:func:`_scenes.matches`): recorded with 8 spare points a round.
scene = functools.partial(matches, spare=8)


def problem(name: str, motion: str, n: int, noise: float, outl: float, **kw: Any) -> tuple:
    rng = np.random.default_rng(_seed(name))
    R, t = _pose(rng, motion)
    x1, x2 = scene(rng, R, t, n, noise, outl, **kw)
    return x1, x2, R, t


def _opencv() -> bool:
    try:
        import cv2  # noqa: F401
    except ImportError:
        return False
    return True


# --------------------------------------------------------------------------------------------
# cases: (name, thunk); a thunk returns any nesting of dicts, tuples, arrays and scalars
# --------------------------------------------------------------------------------------------
def _estimate(est: Any, x1: np.ndarray, x2: np.ndarray, calls: int) -> Callable[[], Any]:
    return lambda: [est(x1, x2) for _ in range(calls)]


def cases() -> Iterator[tuple[str, Callable[[], Any]]]:
    solvers = [*ROBUST, "8point_lsq"] + (["opencv", "opencv_magsac"] if _opencv() else [])
    thr = {"threshold_px": THRESHOLD_PX, "focal_px": F_PX}
    for motion in MOTIONS:
        for n in SIZES:
            for noise in NOISES:
                for outl in OUTLIERS:
                    base = f"{motion}/n{n}/s{noise}/o{outl}"
                    x1, x2, R, t = problem(base, motion, n, noise, outl)
                    for s in solvers:
                        seed = {} if s == "8point_lsq" else {"seed": _seed(base + s)}
                        yield (
                            f"{base}/{s}",
                            _estimate(
                                make_estimator(s, **thr, **seed), x1, x2, 2 if s in ROBUST else 1
                            ),
                        )
    # option variants on a medium problem of each motion
    variants: dict[str, dict[str, Any]] = {
        "final_on": {"final_refinement": True},
        "final_off": {"final_refinement": False},
        "no_lo": {"local_optimization": False},
        "no_lo_final": {"local_optimization": False, "final_refinement": True},
        "support2": {"support_factor": 2.0},
        "support1": {"support_factor": 1.0},
        "min_inliers": {"min_inliers": 20, "min_inlier_ratio": 0.5},
        "ratio_high": {"min_inlier_ratio": 0.9},
        "batch8": {"batch_size": 8, "max_iterations": 50},
        "min_iter": {"min_iterations": 300},
        "max_iter1": {"max_iterations": 1},
        "lo0": {"lo_iterations": 0},
        "lo8_f4": {"lo_iterations": 8, "lo_threshold_factor": 4.0},
        "lo_f1": {"lo_threshold_factor": 1.0},
        "no_check": {"structure_check": False},
        "margin": {"structure_margin": 0.5},
        "conf": {"confidence": 0.9},
        "thr3": {"threshold": 3.0 / F_PX},
    }
    for motion in MOTIONS:
        for n, noise, outl in ((100, 0.5, 0.2), (300, 1.0, 0.5), (30, 0.5, 0.0)):
            base = f"var/{motion}/n{n}/s{noise}/o{outl}"
            x1, x2, _, _ = problem(base, motion, n, noise, outl)
            for s in ROBUST:
                for vname, kw in variants.items():
                    opts = {**thr, **kw} if "threshold" not in kw else kw
                    est = RobustEstimator(s, seed=_seed(base + s + vname), **opts)
                    yield f"{base}/{s}/{vname}", _estimate(est, x1, x2, 2)
    # wrong focal length (structure check) and general motion to the structured solvers
    for motion in ("upright", "planar", "general"):
        for n, noise, outl in ((100, 0.5, 0.2), (300, 0.5, 0.2), (30, 0.5, 0.0), (16, 0.0, 0.0)):
            for fu in (F_PX, 0.5 * F_PX, 0.8 * F_PX, 1.3 * F_PX):
                base = f"focal/{motion}/n{n}/s{noise}/o{outl}/f{fu}"
                x1, x2, _, _ = problem(base, motion, n, noise, outl, focal_used=fu)
                for s in ("upright", "planar"):
                    for check in (True, False):
                        est = RobustEstimator(s, seed=_seed(base + s), structure_check=check, **thr)
                        yield f"{base}/{s}/check{check}", _estimate(est, x1, x2, 2)
    yield from degenerate_cases(solvers, thr)
    yield from refine_cases(thr)
    yield from structured_cases()
    yield from check_cases()


def degenerate_cases(solvers: list[str], thr: dict[str, float]) -> Iterator:
    rng = np.random.default_rng(_seed("degenerate"))
    x1, x2, R, t = problem("degenerate/base", "upright", 60, 0.5, 0.0)
    line = np.column_stack((np.linspace(-0.4, 0.4, 60), 0.1 * np.linspace(-0.4, 0.4, 60)))
    nan = x2.copy()
    nan[7, 0] = np.nan
    planar_scene = problem("degenerate/plane", "general", 60, 0.0, 0.0, plane=True)
    planar_noisy = problem("degenerate/plane_noisy", "general", 60, 0.5, 0.0, plane=True)
    Rg, tg = _pose(rng, "upright")
    rot_only = scene(rng, Rg, np.zeros(3) + 1e-9, 60, 0.0, 0.0)
    inputs = {
        "identical1": (np.tile(x1[:1], (60, 1)), x2),
        "identical2": (x1, np.tile(x2[:1], (60, 1))),
        "collinear": (line, line * 1.1 + 0.01),
        "collinear_one": (line, x2),
        "nan": (x1, nan),
        "too_few": (x1[:1], x2[:1]),
        "mismatch": (x1, x2[:-1]),
        "bad_shape": (x1[:, :1], x2[:, :1]),
        "plane": planar_scene[:2],
        "plane_noisy": planar_noisy[:2],
        "rotation_only": rot_only,
        "homog": (np.column_stack((x1, np.full(60, 2.0))), np.column_stack((x2, np.ones(60)))),
        "at_infinity": (np.column_stack((x1, np.zeros(60))), np.column_stack((x2, np.ones(60)))),
    }
    for name, (a, b) in inputs.items():
        for s in solvers:
            seed = {} if s == "8point_lsq" else {"seed": _seed(name + s)}
            yield f"degenerate/{name}/{s}", _estimate(make_estimator(s, **thr, **seed), a, b, 1)
    bad_args: dict[str, Callable[[], Any]] = {
        "unknown_solver": lambda: make_estimator("7point"),
        "threshold_both": lambda: RobustEstimator("upright", 0.01, threshold_px=1.0),
        "threshold_px_alone": lambda: RobustEstimator("upright", threshold_px=1.0),
        "confidence": lambda: RobustEstimator("upright", confidence=1.0),
        "iterations": lambda: RobustEstimator("upright", max_iterations=5, min_iterations=9),
        "batch": lambda: RobustEstimator("upright", batch_size=0),
        "lo": lambda: RobustEstimator("upright", lo_threshold_factor=0.5),
        "ratio": lambda: RobustEstimator("upright", min_inlier_ratio=1.5),
        "min_inliers": lambda: RobustEstimator("5point", min_inliers=3),
        "support": lambda: RobustEstimator("upright", support_factor=0.5),
        "support_bool": lambda: RobustEstimator("upright", support_factor=True),
        "refine_shape": lambda: RobustEstimator("upright").refine(x1, x2, np.eye(2)),
        "refine_nan": lambda: RobustEstimator("upright").refine(x1, x2, np.full((3, 3), np.nan)),
    }
    for name, fn in bad_args.items():
        yield f"bad_args/{name}", fn


def _perturbed(rng: np.random.Generator, R: np.ndarray, t: np.ndarray, deg: float) -> tuple:
    Rp = _rotation(rng.normal(size=3), math.radians(deg)) @ R
    tp = t + math.radians(deg) * rng.normal(size=3)
    return Rp, tp / np.linalg.norm(tp)


def refine_cases(thr: dict[str, float]) -> Iterator:
    tau = THRESHOLD_PX / F_PX
    for motion in MOTIONS:
        for n, noise, outl in ((30, 0.5, 0.2), (100, 0.5, 0.2), (100, 2.0, 0.5), (12, 0.0, 0.0)):
            base = f"refine/{motion}/n{n}/s{noise}/o{outl}"
            x1, x2, R, t = problem(base, motion, n, noise, outl)
            rng = np.random.default_rng(_seed(base + "p"))
            Rp, tp = _perturbed(rng, R, t, 2.0)
            Ep = essential_from_pose(Rp, tp)
            for s in ROBUST:
                est = RobustEstimator(s, seed=_seed(base + s), **thr)
                yield f"{base}/estimator_refine/{s}", (lambda e=est: e.refine(x1, x2, Ep))
            h1, h2 = as_correspondences(x1, x2, 1)
            inl = sampson_distance(Ep, x1, x2) <= 3 * tau
            for man in ("general", "upright", "planar"):
                for loss in ("cauchy", "huber", "truncated", "none"):
                    for chk, sel in (("all", None), ("inl", inl)):
                        yield (
                            f"{base}/refine_checked/{man}/{loss}/{chk}",
                            lambda m=man, lo=loss, c=sel: refine_checked(
                                Ep, h1, h2, m, 3 * tau, loss=lo, cheirality=c
                            ),
                        )
                yield (
                    f"{base}/refine_checked/{man}/atol",
                    lambda m=man: refine_checked(
                        Ep, h1, h2, m, tau, cheirality=inl, max_iter=20, atol=0.5 * 0.09 * tau**2
                    ),
                )
                w = rng.uniform(0.0, 2.0, n)
                yield (
                    f"{base}/refine_pose/{man}/weighted",
                    lambda m=man, w=w: refine_pose(
                        Rp, tp, x1, x2, manifold=m, weights=w, loss="huber", scale=2 * tau
                    ),
                )
                yield (
                    f"{base}/refine_pose/{man}/max_iter0",
                    lambda m=man: refine_pose(Rp, tp, x1, x2, manifold=m, scale=tau, max_iter=0),
                )
            for fname, fn in (
                ("refine_essential", refine_essential),
                ("refine_upright_lm", refine_upright_lm),
                ("refine_planar_lm", refine_planar_lm),
            ):
                yield (
                    f"{base}/{fname}",
                    lambda f=fn: f(Ep, x1, x2, scale=tau, rtol=1e-6),
                )
            yield f"{base}/sampson_residuals", lambda: sampson_residuals(Ep, x1, x2)
            for loss in ("cauchy", "huber", "truncated", "none"):
                yield (
                    f"{base}/robust_cost/{loss}",
                    lambda lo=loss: robust_cost(Ep, x1, x2, loss=lo, scale=tau),
                )
            stack = np.stack([Ep, essential_from_pose(R, t), np.eye(3)])
            yield (
                f"{base}/sampson_distance",
                lambda: (
                    sampson_distance(stack, x1, x2),
                    sampson_distance(Ep, x1, x2),
                ),
            )


def structured_cases() -> Iterator:
    for motion in ("upright", "planar"):
        for n, noise in ((5, 0.0), (12, 0.5), (100, 0.5), (100, 2.0)):
            base = f"structured/{motion}/n{n}/s{noise}"
            x1, x2, R, t = problem(base, motion, n, noise, 0.0)
            h1, h2 = as_correspondences(x1, x2, 1)
            w = np.random.default_rng(_seed(base)).uniform(0.5, 1.5, n)
            yield f"{base}/fit_upright_linear", lambda: fit_upright_linear(h1, h2, w)
            yield f"{base}/fit_planar_linear", lambda: fit_planar_linear(h1, h2, w)
            F = essential_from_pose(R, t) + 0.01 * np.arange(9.0).reshape(3, 3)
            yield f"{base}/project_upright", lambda: project_upright(F)
            yield f"{base}/project_planar", lambda: project_planar(F)
            yield f"{base}/refine_upright", lambda: refine_upright(x1, x2, w)
            yield f"{base}/refine_planar", lambda: refine_planar(x1, x2, w)
            yield f"{base}/solve_upright_3pt", lambda: solve_upright_3pt(h1[:3], h2[:3])
            yield f"{base}/solve_planar_2pt", lambda: solve_planar_2pt(h1[:2], h2[:2])
            k = (n // 3) * 3
            yield (
                f"{base}/solve_upright_3pt_batch",
                lambda k=k: solve_upright_3pt(h1[:k].reshape(-1, 3, 3), h2[:k].reshape(-1, 3, 3)),
            )
    rng = np.random.default_rng(_seed("quartics"))
    q = rng.normal(size=(500, 5))
    q[:50, 4] = 0.0  # cubics
    double = np.array([np.polynomial.polynomial.polyfromroots([r, r, s, -s]) for r, s in
                       rng.normal(size=(50, 2))])  # fmt: skip
    qs = np.concatenate((q, double))
    yield "quartic/closed_form", lambda: quartic_real_roots(qs)
    yield "quartic/closed_form_nopolish", lambda: quartic_real_roots(qs, polish=False)
    yield "quartic/eig", lambda: quartic_real_roots_eig(qs)


def check_cases() -> Iterator:
    tau = THRESHOLD_PX / F_PX
    for kind, motion, plane, rot in (
        ("general", "general", False, False),
        ("upright", "upright", False, False),
        ("plane", "general", True, False),
        ("plane_upright", "upright", True, False),
        ("rotation", "upright", False, True),
    ):
        for n, noise, outl in ((30, 0.5, 0.2), (100, 0.5, 0.2), (300, 1.0, 0.5)):
            base = f"checks/{kind}/n{n}/s{noise}/o{outl}"
            rng = np.random.default_rng(_seed(base))
            R, t = _pose(rng, motion)
            x1, x2 = scene(rng, R, t * (1e-9 if rot else 1.0), n, noise, outl, plane=plane)
            est = make_estimator("upright", threshold=tau, seed=1)
            yield f"{base}/check_plane", lambda: check_plane(x1, x2, tau, seed=3)
            yield f"{base}/check_parallax", lambda: check_parallax(x1, x2, tau, seed=4)
            yield (
                f"{base}/check_plane_given",
                lambda e=est: check_plane(
                    x1, x2, tau, essential=_or_error(lambda: e(x1, x2)), seed=5
                ),
            )
            yield (
                f"{base}/check_parallax_given",
                lambda e=est: check_parallax(
                    x1, x2, tau, essential=_or_error(lambda: e(x1, x2)), seed=6
                ),
            )


def _or_error(fn: Callable[[], Any]) -> Any:
    try:
        return fn()
    except Exception as exc:  # noqa: BLE001 - the checks take the estimator's error too
        return exc


# --------------------------------------------------------------------------------------------
# flattening, storage, comparison
# --------------------------------------------------------------------------------------------
def flatten(obj: Any, key: str, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
    """Arrays to ``arrays`` and JSON-able leaves to ``meta``, under ``key``-prefixed names."""
    if isinstance(obj, np.ndarray):
        arrays[key] = obj
    elif dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        meta[key + "#type"] = type(obj).__name__
        for f in dataclasses.fields(obj):
            flatten(getattr(obj, f.name), f"{key}.{f.name}", arrays, meta)
    elif isinstance(obj, (list, tuple)):
        meta[key + "#len"] = len(obj)
        for i, v in enumerate(obj):
            flatten(v, f"{key}[{i}]", arrays, meta)
    elif isinstance(obj, dict):
        for k, v in obj.items():
            flatten(v, f"{key}.{k}", arrays, meta)
    elif isinstance(obj, BaseException):
        meta[key + "#raised"] = [type(obj).__name__, str(obj)]
    elif isinstance(obj, (bool, np.bool_)):
        meta[key] = bool(obj)
    elif isinstance(obj, (int, np.integer)):
        meta[key] = int(obj)
    elif isinstance(obj, (float, np.floating)):
        meta[key] = {"float": float(obj).hex()}
    elif obj is None or isinstance(obj, str):
        meta[key] = obj
    else:
        raise TypeError(f"{key}: cannot store a {type(obj).__name__}")


def run_all() -> tuple[dict[str, np.ndarray], dict[str, Any], int]:
    arrays: dict[str, np.ndarray] = {}
    meta: dict[str, Any] = {}
    count = 0
    for name, thunk in cases():
        count += 1
        with np.errstate(all="ignore"):
            try:
                out = thunk()
            except Exception as exc:  # noqa: BLE001 - an exception is a recorded result
                out = exc
        flatten(out, name, arrays, meta)
    return arrays, meta, count


def record(directory: Path) -> int:
    arrays, meta, count = run_all()
    directory.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(directory / "corpus.npz", **arrays)
    (directory / "corpus.json").write_text(json.dumps({"cases": count, "values": meta}))
    print(f"recorded {count} cases ({len(arrays)} arrays, {len(meta)} other values)")
    return 0


def _case(key: str) -> str:
    return key.split(".")[0].split("[")[0].split("#")[0]


def compare(directory: Path, atol: float) -> int:
    stored = json.loads((directory / "corpus.json").read_text())
    with np.load(directory / "corpus.npz") as z:
        old_arrays = {k: z[k] for k in z.files}
    arrays, meta, count = run_all()
    old_meta = stored["values"]
    exact, close, bad = [], [], []
    for key in sorted(set(old_arrays) | set(arrays)):
        a, b = old_arrays.get(key), arrays.get(key)
        if a is None or b is None:
            bad.append(f"{key}: array {'missing now' if b is None else 'new'}")
        elif a.dtype != b.dtype or a.shape != b.shape:
            bad.append(f"{key}: {a.dtype}{a.shape} -> {b.dtype}{b.shape}")
        elif a.tobytes() != b.tobytes():
            if a.dtype.kind == "f" and np.array_equal(np.isnan(a), np.isnan(b)):
                diff = float(np.nanmax(np.abs(a - b))) if a.size else 0.0
                (close if diff <= atol else bad).append(f"{key}: max |diff| {diff:.3g}")
            else:
                bad.append(f"{key}: values differ")
        else:
            exact.append(key)
    for key in sorted(set(old_meta) | set(meta)):
        a, b = old_meta.get(key, "<missing>"), meta.get(key, "<missing>")
        if a == b:
            continue
        if isinstance(a, dict) and isinstance(b, dict):
            diff = abs(float.fromhex(a["float"]) - float.fromhex(b["float"]))
            (close if diff <= atol else bad).append(f"{key}: |diff| {diff:.3g}")
        else:
            bad.append(f"{key}: {a!r} -> {b!r}")
    cases_changed = sorted({_case(s.split(":")[0]) for s in close + bad})
    print(
        f"{count} cases (recorded {stored['cases']}), {len(old_arrays)} arrays and "
        f"{len(old_meta)} other values compared: {len(bad)} differences, {len(close)} within "
        f"{atol:g}, in {len(cases_changed)} cases"
    )
    for s in close:
        print("  within tolerance:", s)
    for s in bad:
        print("  DIFFERENT:", s)
    return 1 if bad or count != stored["cases"] else 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    sub.add_parser("record", help="run the corpus and store its results").add_argument(
        "dir", type=Path
    )
    c = sub.add_parser("compare", help="re-run the corpus and report differences")
    c.add_argument("dir", type=Path)
    c.add_argument("--atol", type=float, default=1e-12, help="reported float tolerance")
    a = p.parse_args(argv)
    if a.command == "record":
        return record(a.dir)
    return compare(a.dir, a.atol)


if __name__ == "__main__":
    sys.exit(main())
