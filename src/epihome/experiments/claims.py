"""The rows of the report's "Against the paper" table: each claim, what was measured, a verdict.

Every row is built here from the numbers it quotes, so its verdict follows from them and a
test can feed other numbers and watch the verdict change. A verdict is one of
:data:`AGREES`, :data:`DIFFERS` or :data:`NOT_TESTED`; its note says what the verdict does not
(a part of the claim that differs, what a robot would use instead). The runs themselves are
made in :mod:`epihome.experiments.published`; the numbers in :mod:`epihome.sim.metrics` and
:mod:`epihome.control.stability`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from epihome.control.law import Gains, PolarLaw
from epihome.control.stability import RHO0_FIRST_TERM, certify
from epihome.robot.kinematics import cartesian_to_polar
from epihome.sim.metrics import oscillation, trajectory_spread
from epihome.sim.truth import SimConfig, Trajectory, simulate_truth
from epihome.state.essential import essential_between, essential_cv

if TYPE_CHECKING:
    from epihome.experiments.law_grid import LawGridCase

AGREES = "agrees"
DIFFERS = "differs"
NOT_TESTED = "not tested"


@dataclass(frozen=True)
class Claim:
    """One row: the paper's item, its value or claim (quoted), ours, the verdict and a note."""

    item: str
    paper: str
    ours: str
    verdict: str
    note: str = ""

    def cells(self) -> tuple[str, str, str, str]:
        verdict = f"{self.verdict}: {self.note}" if self.note else self.verdict
        return (self.item, self.paper, self.ours, verdict)


def _near(ours: float, paper: float, tol: float) -> str:
    return AGREES if abs(ours - paper) <= tol else DIFFERS


def _s(t: float | None) -> str:
    return "-" if t is None else f"{t:.0f} s"


def _deg(x: float) -> str:
    """An angle in degrees, to the degree from 10 up, else to 2 significant digits."""
    return f"{x:.0f}" if abs(x) >= 10 else f"{x:.2g}"


def _when(tr: Trajectory) -> str:
    return f"settled at {tr.converge_time_s:.0f} s" if tr.converged else "not settled"


# ------------------------------------------------------------------------ certificates
def certificate_claims(gains: Gains) -> list[Claim]:
    """lambda_max(P), the left sides of (57) and (58), the rho0 bound, and Prop. 2's global
    claim against the resting points of the wrapped closed loop."""
    cert = certify(gains)
    lo = cert.rho0_interval[0] if cert.rho0_interval else math.nan
    lam = cert.lambda_max_P if cert.lambda_max_P is not None else math.nan
    g57, g58 = cert.global_.left_side, cert.scaled.left_side
    rows = [
        Claim("lambda_max(P), reference gains", "218.5", f"{lam:.2f}", _near(lam, 218.5, 0.1)),
        Claim("left side of (57), global", "0.58", f"{g57:.3f}", _near(g57, 0.58, 0.005)),
        Claim("left side of (58), unknown scale", "0.93", f"{g58:.3f}", _near(g58, 0.93, 0.005)),
        Claim("rho0 bound", "rho0 >= 0.3939", f"(3 pi - 2)/(6 pi) = {RHO0_FIRST_TERM:.4f}; the "
              f"certificate holds from rho0 > {lo:.4f}", _near(RHO0_FIRST_TERM, 0.3939, 5e-5)),
    ]  # fmt: skip
    return rows + [resting_point_claim(gains)]


def resting_point_claim(gains: Gains, hold_s: float = 60.0) -> Claim:
    """Prop. 2 claims global asymptotic stability from (57). With ``k_alpha = 2 k_phi`` the
    wrapped closed loop rests at ``(rho, -pi/2, -pi)``: ``cos(alpha) = 0`` so ``v = 0``, and
    ``omega = k_alpha pi/2 - k_phi pi = 0``. The law is evaluated there (the robot at (2, 0) m
    facing -z) and run for ``hold_s`` from 1e-6 rad inside the wrap of phi."""
    start = np.array([2.0, 0.0, -math.pi])
    rho, alpha, phi = (float(x) for x in cartesian_to_polar(start))
    v, w = (float(x) for x in PolarLaw(gains)(rho, alpha, phi))
    run = simulate_truth(start + [0.0, 0.0, 1e-6], PolarLaw(gains), SimConfig(duration=hold_s))
    moved = float(np.max(np.hypot(*(run.pose[:, :2] - start[:2]).T)))
    paper = "globally asymptotically stable when (57) holds"
    at = f"(rho, alpha, phi) = ({rho:g} m, {math.degrees(alpha):g}, {math.degrees(phi):g} deg)"
    rest = abs(v) < 1e-12 and abs(w) < 1e-12
    zero = "0 (below 1e-12)"
    ours = (
        f"(57) holds, but at {at} the law commands v = {zero if rest else f'{v:.3g}'} m/s, "
        f"omega = {zero if rest else f'{w:.3g}'} rad/s; from 1e-6 rad inside the wrap of "
        f"phi the robot moves {moved:.1e} m in {hold_s:g} s"
    )
    if not rest:
        return Claim("Prop. 2, global asymptotic stability", paper, ours, AGREES,
                     "no resting point at (rho, -pi/2, -pi) at these gains, the only family "
                     "checked")  # fmt: skip
    return Claim("Prop. 2, global asymptotic stability", paper, ours, DIFFERS,
                 "a resting point away from the target (k_alpha = 2 k_phi): the certificate "
                 "treats the angles as unwrapped")  # fmt: skip


# ------------------------------------------------------------------------ E_cv
def sign_claim(n_poses: int = 50, seed: int = 0) -> Claim:
    """The paper's (28) prints ``+rho sin psi`` at E_cv's (3,2); built from known poses
    (:func:`essential_between`), the entry is ``-rho sin psi``, which is what the paper's own
    ``tan psi = E32 / E12`` needs."""
    rng = np.random.default_rng(seed)
    rho = rng.uniform(0.5, 10.0, n_poses)
    alpha, phi = rng.uniform(-math.pi, math.pi, (2, n_poses))
    Y = rng.uniform(0.2, 5.0, n_poses)
    ours = essential_cv(rho, alpha, phi, Y)
    psi = phi - alpha
    # the current camera at this (rho, alpha, phi), the virtual one at (0, Y, 0), heading 0
    C_c = np.column_stack([-rho * np.sin(psi), np.zeros(n_poses), rho * np.cos(psi)])
    C_v = np.column_stack([np.zeros(n_poses), Y, np.zeros(n_poses)])
    truth = essential_between(C_c, phi, C_v, np.zeros(n_poses))
    printed = ours.copy()
    printed[:, 2, 1] *= -1.0
    err_ours = float(np.max(np.abs(ours - truth)))
    err_printed = float(np.max(np.abs(printed - truth)))
    verdict = DIFFERS if err_printed > 1e-6 and err_ours < 1e-9 else AGREES
    return Claim("(28), E_cv entry (3,2)", "+rho sin psi",
                 f"built from {n_poses} known poses: -rho sin psi (max entry error "
                 f"{err_ours:.0e}); the printed entry is off by up to {err_printed:.2g} (2 rho "
                 "|sin psi|, rho up to 10 m)",
                 verdict, "a sign error of the paper; epihome uses the form built from the "
                 "poses (docs/method.md section 6)" if verdict == DIFFERS else "")  # fmt: skip


# ------------------------------------------------------------------------ Fig. 3
def law_grid_claims(cases: Sequence[LawGridCase]) -> list[Claim]:
    """Fig. 3: convergence from every start; for each phi(0), alpha* = 0 forced (the paper's
    left column) from behind the target (z < 0) has "several cusps", and the rule gives
    shorter paths with none."""
    conv = sum(c.n_converged for c in cases)
    n = sum(c.n_starts for c in cases)
    rows = [Claim("Fig. 3, law only", "converges from every start", f"{conv}/{n} starts",
                  AGREES if conv == n else DIFFERS)]  # fmt: skip
    for phi0 in sorted({c.phi0_deg for c in cases}):
        case = {c.alpha_star: c for c in cases if c.phi0_deg == phi0}
        if not {"0", "rule"} <= set(case):
            continue
        zero, rule = case["0"], case["rule"]
        several = zero.behind_max_cusps >= 2
        rows.append(Claim(
            f"Fig. 3, phi(0) = {phi0:g} deg, alpha* = 0 from behind (z < 0)", "several cusps",
            f"{zero.n_behind_with_cusps}/{zero.n_behind} starts with a cusp, at most "
            f"{zero.behind_max_cusps} per path", AGREES if several else DIFFERS,
            "" if several else f"at most {zero.behind_max_cusps} cusp per path, not several",
        ))  # fmt: skip
        shorter = rule.behind_median_path_length_m <= zero.behind_median_path_length_m
        none = rule.n_behind_with_cusps == 0
        note = []
        if not shorter:
            note.append("the rule's paths are longer")
        if not none:
            if shorter:
                note.append("the paths are shorter")
            note.append(f"{rule.n_behind_with_cusps} of {rule.n_behind} keep a cusp")
        rows.append(Claim(
            f"Fig. 3, phi(0) = {phi0:g} deg, the alpha* rule from behind (z < 0)",
            "shorter paths, no cusps",
            f"median path {zero.behind_median_path_length_m:.2f} m with alpha* = 0, "
            f"{rule.behind_median_path_length_m:.2f} m with the rule; with cusps "
            f"{zero.n_behind_with_cusps}/{zero.n_behind} -> {rule.n_behind_with_cusps}/"
            f"{rule.n_behind}", AGREES if shorter and none else DIFFERS,
            (", but " if shorter else "; ").join(note),
        ))  # fmt: skip
    return rows


# ------------------------------------------------------------------------ Figs. 7-8
def settled_text(tr: Trajectory) -> str:
    """'settled at T s', or where it ended and why."""
    m = tr.metrics()
    if tr.converged:
        return f"settled at {tr.converge_time_s:.1f} s"
    why = short_reason(tr.stop_reason)
    return (f"not settled: ends {m['final_position_error_m']:.3g} m, "
            f"{m['final_heading_error_deg']:.3g} deg away ({why})")  # fmt: skip


def short_reason(reason: str) -> str:
    """The status of a stop reason ("estimate failed"), without its message; the whole reason
    is in the report's tables and ``results.json``."""
    return reason.split(":", 1)[0].strip()


def observer_claims(runs: dict[tuple[float, float, float], dict[str, Trajectory]],
                    gains: Gains) -> list[Claim]:  # fmt: skip
    """Figs. 7-8 from the far and the near start (``runs[start][label]``, labels ``paper``
    and ``none``): the observer converges; without it the far start is slow and the near one
    "oscillates but is stable"; faster with the observer; Prop. 3 (the observer's error
    decays); and the stability region the observer adds below rho0 = 0.3939."""
    rows: list[Claim] = []
    faster = []
    for start in sorted(runs, key=lambda s: -math.hypot(s[0], s[1])):
        these = runs[start]
        if "paper" not in these or "none" not in these:
            continue
        obs, none = these["paper"], these["none"]
        rho0 = math.hypot(start[0], start[1])
        tag = f"start ({start[0]:g}, {start[1]:g}, {start[2]:g}), rho0 = {rho0:.2f} m"
        rows.append(Claim(f"Figs. 7-8, {tag}, paper observer", "converges", settled_text(obs),
                          AGREES if obs.converged else DIFFERS))  # fmt: skip
        if rho0 >= 1.0:  # rho/rho0 underestimates rho: the law is slowed
            slower = not none.converged or (
                obs.converged and none.converge_time_s > obs.converge_time_s  # type: ignore[operator]
            )
            rows.append(Claim(f"Figs. 7-8, {tag}, no observer",
                              "moves slowly (rho underestimated)",
                              f"{settled_text(none)}; with the observer {_s(obs.converge_time_s)}",
                              AGREES if slower else DIFFERS))  # fmt: skip
        else:  # rho/rho0 overestimates rho
            osc = oscillation(none.t, none.state[:, 2])
            ours = (
                f"phi changes sign {osc['sign_changes']} times, |phi| peaks at "
                f"{osc['peak_deg']:.0f} deg at {osc['peak_t_s']:.0f} s; {settled_text(none)}"
            )
            stable, swings = none.converged, osc["sign_changes"] > 0
            note = {(True, True): "", (True, False): "stable, but phi never changes sign",
                    (False, True): "phi oscillates, then diverges",
                    (False, False): "it does not settle"}[(stable, swings)]  # fmt: skip
            rows.append(
                Claim(
                    f"Figs. 7-8, {tag}, no observer",
                    "oscillates but is stable",
                    ours,
                    AGREES if stable and swings else DIFFERS,
                    note,
                )
            )
        faster.append((f"rho0 = {rho0:.2f} m", obs, none))
    if faster:
        parts, ok = [], True
        for tag, obs, none in faster:
            parts.append(f"{tag}: {_when(obs)} with, {_when(none)} without")
            ok &= obs.converged and (
                not none.converged or obs.converge_time_s < none.converge_time_s  # type: ignore[operator]
            )
        rows.append(Claim("Figs. 7-8, the observer", "faster with the observer",
                          "; ".join(parts), AGREES if ok else DIFFERS))  # fmt: skip
    rows.append(observer_error_claim([these["paper"] for these in runs.values()
                                      if "paper" in these]))  # fmt: skip
    near = [(s, these) for s, these in runs.items() if math.hypot(s[0], s[1]) < RHO0_FIRST_TERM]
    rows.append(region_claim(near, gains))
    return rows


def observer_error_claim(runs: Sequence[Trajectory], settle_s: float = 60.0) -> Claim:
    """Prop. 3: the observer error ``rho_hat - rho`` decays. Measured on the noise-free runs
    with the paper's observer: the error at the start and its largest value after
    ``settle_s``."""
    item, paper = "Prop. 3, observer stability", "the observer error converges to 0"
    with_hat = [tr for tr in runs if "rho_hat_m" in tr.extra]
    if not with_hat:
        return Claim(item, paper, "-", NOT_TESTED, "no run with the paper's observer")
    parts, ok = [], True
    for tr in with_hat:
        err = np.abs(tr.extra["rho_hat_m"] - tr.state[:, 0])
        later = err[tr.t >= settle_s]
        if not later.size:
            return Claim(item, paper, "-", NOT_TESTED, f"runs shorter than {settle_s:g} s")
        late = float(np.nanmax(later))
        first = float(np.nanmax(err[tr.t < settle_s]))
        parts.append(f"{first:.2g} m in the first {settle_s:g} s -> at most {late:.1g} m after")
        ok &= late < max(1e-3, 0.01 * first)
    return Claim(item, paper, "; ".join(parts), AGREES if ok else DIFFERS,
                 "measured noise-free from the two starts; not a proof")  # fmt: skip


def region_claim(near: Sequence[tuple[Any, dict[str, Trajectory]]], gains: Gains) -> Claim:
    """ "The observer enlarges the stability region" below rho0 = 0.3939: the scaled
    certificate (58) fails at the near start's rho0, the known-scale one (57) holds; the
    runs with and without the observer show what each certificate leaves open."""
    item = "stability region enlarged by the observer (rho0 < 0.3939)"
    paper = "with the observer, stable also for rho0 < 0.3939"
    if not near:
        return Claim(item, paper, "-", NOT_TESTED, "no start with rho0 < 0.3939 was run")
    start, these = near[0]
    rho0 = math.hypot(start[0], start[1])
    cert = certify(gains, rho0=rho0)
    obs, none = these.get("paper"), these.get("none")
    ours = (f"at rho0 = {rho0:.3f}: (58) {'holds' if cert.scaled.holds else 'fails'} "
            f"(left side {cert.scaled.left_side:.3f}), (57) "
            f"{'holds' if cert.global_.holds else 'fails'}; no observer: "
            f"{settled_text(none) if none else '-'}; observer: "
            f"{settled_text(obs) if obs else '-'}")  # fmt: skip
    ok = (not cert.scaled.holds and cert.global_.holds and obs is not None and obs.converged
          and none is not None and not none.converged)  # fmt: skip
    return Claim(
        item,
        paper,
        ours,
        AGREES if ok else DIFFERS,
        "one start: consistent with the claim, not a proof" if ok else "",
    )


# ------------------------------------------------------------------------ Fig. 10
PAPER_FOCAL = "converges: the variation of f only affects the convergence time"
PAPER_X0 = "converges with a final heading error only"
PAPER_Y0 = "the plots for every y0 are superposed"
PAPER_X0_PLUS_10 = "final heading error 1.79 deg (no sign given)"


def _robust_note(robust: Sequence[dict[str, Any]], unit: str) -> str:
    """Where the robust upright solver (what a robot would use) departs from the claim."""
    bad = [r for r in robust if r["settle_time_s"] is None]
    if not robust or not bad:
        return ""
    sign = "+" if unit == "px" else ""  # offsets are signed, focal lengths are not
    worst = ", ".join(f"{r['value']:{sign}g} {unit}: {r['final_position_error_m']:.2g} m, "
                      f"{_deg(r['final_heading_error_deg'])} deg" for r in bad)  # fmt: skip
    return (
        f"with the robust upright solver {len(robust) - len(bad)} of {len(robust)} settle ({worst})"
    )


def calibration_claims(key: str, lin: Sequence[dict[str, Any]], robust: Sequence[dict[str, Any]],
                       lin_runs: Sequence[Trajectory] = ()) -> list[Claim]:  # fmt: skip
    """Fig. 10 for ``key`` (``calib_focal``, ``calib_x0``, ``calib_y0``) from the rows of
    :func:`~epihome.experiments.published.row`: ``lin`` as published (8-point least squares),
    ``robust`` with the upright solver; ``lin_runs`` the published runs' trajectories, in the
    order of ``lin`` (the y0 superposition)."""
    if not lin:
        return []
    settled = [r["settle_time_s"] is not None for r in lin]
    if key == "calib_focal":
        times = ", ".join(f"{r['value']:g} mm: {_fmt_t(r)}" for r in lin)
        return [
            Claim(
                "Fig. 10, controller's f, as published",
                PAPER_FOCAL,
                f"{sum(settled)}/{len(lin)} settled within 1 mm / 0.1 deg ({times})",
                AGREES if all(settled) else DIFFERS,
                _robust_note(robust, "mm"),
            )
        ]
    pos = max(r["final_position_error_m"] for r in lin)
    phis = ", ".join(f"{r['value']:+g}: {r['final_phi_deg']:+.2f}" for r in lin)
    if key == "calib_x0":
        rows = [
            Claim(
                "Fig. 10, controller's x0, as published",
                PAPER_X0,
                f"final position within {pos:.2g} m; final phi (deg) {phis}",
                AGREES if pos < 0.01 else DIFFERS,
                _robust_note(robust, "px"),
            )
        ]
        plus = [r for r in lin if r["value"] == 10.0]
        if plus:
            phi = plus[0]["final_phi_deg"]
            rows.append(Claim("Fig. 10, x0 = +10 px", PAPER_X0_PLUS_10,
                              f"heading error {abs(phi):.2f} deg (signed {phi:+.2f}: epihome's "
                              "convention)", _near(abs(phi), 1.79, 0.3)))  # fmt: skip
        return rows
    spread = trajectory_spread(lin_runs) if len(lin_runs) > 1 else None
    if spread is None:
        return [Claim("Fig. 10, controller's y0, as published", PAPER_Y0,
                      f"final position within {pos:.2g} m; final phi (deg) {phis}", NOT_TESTED,
                      "one run: nothing to superpose")]  # fmt: skip
    # superposed in a figure: apart by at most 2 % of rho0 in rho and 1 deg in phi
    rho0 = float(lin_runs[0].state[0, 0])
    close = spread["rho_m"] <= 0.02 * rho0 and spread["phi_deg"] <= 1.0
    return [Claim("Fig. 10, controller's y0, as published", PAPER_Y0,
                  f"over the whole run the curves differ by at most {spread['rho_m']:.2g} m in "
                  f"rho ({100 * spread['rho_m'] / rho0:.1f} % of rho0) and "
                  f"{spread['phi_deg']:.2g} deg in phi (superposed: within 2 % and 1 deg); "
                  f"final phi (deg) {phis}",
                  AGREES if close else DIFFERS, _robust_note(robust, "px"))]  # fmt: skip


def _fmt_t(r: dict[str, Any]) -> str:
    if r["settle_time_s"] is not None:
        return f"{r['settle_time_s']:.4g} s"
    return f"ends at phi {r['final_phi_deg']:+.2f} deg"


# ------------------------------------------------------------------------ Figs. 12-13
PAPER_ROBOT = "final error around several centimeters"
PAPER_RATE_HZ = 12.0


def robot_claim(start: str, scheme: str, rec: dict[str, Any], run: Trajectory,
                truth: Trajectory, frame_ms_median: float) -> Claim:  # fmt: skip
    """One rendered real-platform run against "several centimeters" (within 10 cm and 5 deg).

    ``truth`` is the law with the true state from the same start over the same horizon: if it
    has not settled, the run's error is a transient and the row is "not tested". The note says
    why a run is off, from its own numbers: the law's ``rho`` (``rho_hat_m``) taken to about 0
    while the robot is still away (the paper's observer differentiating tracking noise), or a
    heading left off (no terminal phase). The controller's frame rate is compared with the
    paper's 12 Hz."""
    err, head = rec["final_position_error_m"], rec["final_heading_error_deg"]
    hz = 1e3 / frame_ms_median if frame_ms_median > 0 else math.inf
    rho, hat = float(run.state[-1, 0]), run.extra.get("rho_hat_m")
    used = f"; the law's rho {float(hat[-1]):.3f} m" if hat is not None else ""
    stop = short_reason(rec["stop_reason"])
    ours = (f"{100 * err:.1f} cm, {head:.2f} deg after {float(run.t[-1]):.0f} s ({stop}){used}; "
            f"true-state law: {settled_text(truth)}; controller {hz:.0f} frames/s (paper "
            f"{PAPER_RATE_HZ:g} Hz)")  # fmt: skip
    item = f"Figs. 12-13, rendered real platform {start}, {scheme}"
    if not truth.converged:
        return Claim(item, PAPER_ROBOT, ours, NOT_TESTED, "the horizon is shorter than the "
                     "true-state law's settle time: the error is a transient")  # fmt: skip
    why = []
    if hat is not None and float(hat[-1]) < 0.5 * rho:
        why.append(
            f"the law's rho went to {float(hat[-1]):.3f} m with the robot {rho:.3f} m "
            "away, so v = 0 (the paper's observer differentiates the tracks' noise)"
        )
    if head >= 5.0:
        why.append(
            "the heading is left off (near the goal alpha is unobservable in the "
            "tracks' noise; no terminal phase aligns it)"
        )
    if hz < PAPER_RATE_HZ:
        why.append("slower than 12 Hz")
    ok = err < 0.1 and head < 5.0
    return Claim(item, PAPER_ROBOT, ours, AGREES if ok else DIFFERS, "; ".join(why))


__all__ = ["AGREES", "DIFFERS", "NOT_TESTED", "Claim", "calibration_claims",
           "certificate_claims", "law_grid_claims", "observer_claims", "robot_claim",
           "settled_text", "sign_claim"]  # fmt: skip
