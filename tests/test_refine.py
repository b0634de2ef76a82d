"""Manifold LM refinement of relative poses (general, upright, planar)."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from _helpers import corrupt, rot

from epihome.errors import InvalidParameterError
from epihome.estimation import (
    decompose_essential,
    essential_8point,
    essential_from_pose,
    planar_essential,
    refine_planar,
    refine_upright,
    relative_pose_error,
    rotation_y,
    sampson_distance,
    upright_essential,
)
from epihome.estimation.base import signed_sampson_residuals as _residuals
from epihome.estimation.refine import (
    _General,
    _lm,
    _Planar,
    _point_rows,
    _residuals_jacobian,
    _rho,
    _rho_curvature,
    _rho_prime,
    _Upright,
    refine_essential,
    refine_planar_lm,
    refine_pose,
    refine_upright_lm,
    robust_cost,
    sampson_residuals,
)

F_PX = 500.0  # focal length (px)
CAUCHY = 1.0 / F_PX  # Cauchy scale ~ the noise level (a larger one lets outliers bias it)
MSAC = 3.0 / F_PX  # truncation at ~3 sigma


def make_pair(rng, n, R, t, noise_px=0.0, outliers=0.0):
    """``n`` correspondences of points in front of both cameras (``X2 = R X1 + t``).

    Points uniform in a 640 x 480 image of camera 1 (focal 500 px) at depths 3..10 (baseline
    1), kept if at depth > 1 in camera 2 and within 45 deg of its axis. Gaussian pixel noise on
    both images; outliers replace ``x2`` by a uniform point of the image.
    """
    rows, have = [], 0
    while have < n:
        m = 4 * n
        z = rng.uniform(3.0, 10.0, m)
        p1 = np.column_stack((rng.uniform(-320, 320, m), rng.uniform(-240, 240, m))) / F_PX
        X2 = np.column_stack((p1 * z[:, None], z)) @ np.asarray(R).T + t
        ok = X2[:, 2] > 1.0
        p2 = X2[:, :2] / X2[:, 2:]
        ok &= np.all(np.abs(p2) < 1.0, axis=1)
        rows.append(np.column_stack((p1, p2))[ok])
        have += int(ok.sum())
    P = np.concatenate(rows)[:n]
    x1, x2 = P[:, :2].copy(), P[:, 2:].copy()
    return x1, x2, corrupt(rng, x1, x2, noise_px, outliers, F_PX)


def general_pose(rng):
    R = rot(rng.normal(size=3), np.radians(rng.uniform(0.0, 30.0)))
    t = rng.normal(size=3)
    return R, t / np.linalg.norm(t)


def perturb(rng, R, t, rot_deg=2.0, trans_deg=5.0):
    """Rotation off by ``rot_deg``, translation direction off by ``trans_deg`` (exactly)."""
    R0 = rot(rng.normal(size=3), np.radians(rot_deg)) @ R
    t0 = rot(np.cross(t, rng.normal(size=3)), np.radians(trans_deg)) @ t
    return R0, t0


def errors(res, R, t):
    return relative_pose_error(res.R, res.t, R, t)


# --------------------------------------------------------------------------------------------
# (1) perturbed start, noise and outliers: back to the noise level, better than the 8-point
# --------------------------------------------------------------------------------------------
@functools.cache
def _trials():
    """50 random trials: errors of the robust refinement (all points), of the least-squares
    refinement and of the 8-point on the inliers; is the robust cost at most the true pose's?"""
    rng = np.random.default_rng(2024)
    out = []
    for _ in range(50):
        R, t = general_pose(rng)
        n = int(rng.integers(100, 301))
        x1, x2, inl = make_pair(rng, n, R, t, rng.uniform(0.5, 1.0), rng.uniform(0.0, 0.3))
        R0, t0 = perturb(rng, R, t)
        rob = refine_pose(R0, t0, x1, x2, loss="cauchy", scale=CAUCHY)
        c_true = robust_cost(essential_from_pose(R, t), x1, x2, loss="cauchy", scale=CAUCHY)
        y1, y2 = x1[inl], x2[inl]
        ref = refine_pose(R0, t0, y1, y2, loss="none")  # no outliers: plain least squares
        R8, t8, _ = decompose_essential(essential_8point(y1, y2), y1, y2)
        out.append(
            (
                *errors(rob, R, t),
                *errors(ref, R, t),
                *relative_pose_error(R8, t8, R, t),
                rob.cost_after <= c_true * (1 + 1e-9),
                rob.cost_after <= rob.cost_before,
            )
        )
    return np.array(out)


def test_perturbed_start_returns_to_noise_level():
    A = _trials()
    # "within the noise level": at least as consistent with the data as the true pose itself
    # (cost <= cost(R_true, t_true)) and far inside the start's 2 deg / 5 deg
    ok = (A[:, 6] == 1) & (A[:, 0] < 0.5) & (A[:, 1] < 2.0)
    assert ok.mean() >= 0.9, f"{ok.sum()}/50 back to the noise level"
    assert np.all(A[:, 7] == 1)


def test_refinement_beats_8point_on_same_inliers():
    A = _trials()
    rot_ref, tr_ref, rot_8, tr_8 = np.median(A[:, 2:6], axis=0)
    # Sampson ML on the manifold vs linear least squares on the same points: a clear gain
    assert rot_ref < 0.8 * rot_8, (rot_ref, rot_8)
    assert tr_ref < 0.85 * tr_8, (tr_ref, tr_8)
    # per trial the errors are random: the better estimator wins most trials, not all
    assert np.mean(A[:, 2] < A[:, 4]) > 0.65 and np.mean(A[:, 3] < A[:, 5]) > 0.65
    # robust refinement on all points (up to 30 % outliers) is as good as the oracle 8-point
    rot_rob, tr_rob = np.median(A[:, :2], axis=0)
    assert rot_rob <= rot_8 and tr_rob <= tr_8, (rot_rob, tr_rob, rot_8, tr_8)


# --------------------------------------------------------------------------------------------
# (2) noise-free: exact convergence, each manifold and entry point
# --------------------------------------------------------------------------------------------
def _true_and_start(rng, manifold):
    if manifold == "general":
        R, t = general_pose(rng)
        return R, t, *perturb(rng, R, t)
    th = rng.uniform(-0.5, 0.5)
    if manifold == "upright":
        t = rng.normal(size=3)
        t /= np.linalg.norm(t)
        t0 = rot(np.cross(t, rng.normal(size=3)), np.radians(5.0)) @ t
    else:
        ph = rng.uniform(-np.pi, np.pi)
        t = np.array([np.sin(ph), 0.0, np.cos(ph)])
        t0 = np.array([np.sin(ph + 0.09), 0.0, np.cos(ph + 0.09)])
    return rotation_y(th), t, rotation_y(th + np.radians(2.0)), t0


@pytest.mark.parametrize("manifold", ["general", "upright", "planar"])
@pytest.mark.parametrize("loss", ["none", "cauchy"])
def test_noise_free_converges_exactly(manifold, loss):
    rng = np.random.default_rng(11)
    for _ in range(3):
        R, t, R0, t0 = _true_and_start(rng, manifold)
        x1, x2, _ = make_pair(rng, 150, R, t)
        E0 = essential_from_pose(R0, t0)
        fn = {"general": refine_essential, "upright": refine_upright_lm}.get(
            manifold, refine_planar_lm
        )
        for res in (
            fn(E0, x1, x2, loss=loss, scale=CAUCHY),
            refine_pose(R0, t0, x1, x2, manifold=manifold, loss=loss, scale=CAUCHY),
        ):
            er, et = np.radians(errors(res, R, t))
            assert er < 1e-9 and et < 1e-9, (er, et, res)
            assert res.converged and res.cost_after < 1e-20 * res.cost_before
            E = essential_from_pose(R, t)
            assert min(np.abs(res.E - E).max(), np.abs(res.E + E).max()) < 1e-9


# --------------------------------------------------------------------------------------------
# (3) outliers: the robust losses matter
# --------------------------------------------------------------------------------------------
def test_robust_losses_resist_30pct_outliers_and_least_squares_does_not():
    rng = np.random.default_rng(5)
    err = {"cauchy": [], "truncated": [], "none": []}
    for _ in range(10):
        R, t = general_pose(rng)
        x1, x2, _ = make_pair(rng, 200, R, t, 0.7, 0.3)
        R0, t0 = perturb(rng, R, t)
        err["cauchy"].append(errors(refine_pose(R0, t0, x1, x2, scale=CAUCHY), R, t))
        err["none"].append(errors(refine_pose(R0, t0, x1, x2, loss="none"), R, t))
        # MSAC weights see only points within the threshold: they need a start in its basin
        # (a RANSAC / LO winner); from 2 deg off most inliers are beyond 3 px
        R1, t1 = perturb(rng, R, t, 0.5, 1.0)
        res = refine_pose(R1, t1, x1, x2, loss="truncated", scale=MSAC)
        err["truncated"].append(errors(res, R, t))
    e = {k: np.array(v) for k, v in err.items()}
    for k in ("cauchy", "truncated"):
        assert np.all(e[k][:, 0] < 0.5) and np.all(e[k][:, 1] < 2.5), (k, e[k])
    # least squares is dragged far from the truth, further than the start (2 / 5 deg)
    assert np.median(e["none"][:, 0]) > 2.0 and np.median(e["none"][:, 1]) > 5.0, e["none"]
    assert np.median(e["none"][:, 1]) > 10 * np.median(e["cauchy"][:, 1])


def test_weights_zero_out_points():
    rng = np.random.default_rng(8)
    R, t = general_pose(rng)
    x1, x2, inl = make_pair(rng, 120, R, t, 1.0, 0.25)
    R0, t0 = perturb(rng, R, t)
    a = refine_pose(R0, t0, x1, x2, weights=inl.astype(float), loss="none")
    b = refine_pose(R0, t0, x1[inl], x2[inl], loss="none")
    assert np.abs(a.E - b.E).max() < 1e-10 and abs(a.cost_after - b.cost_after) < 1e-15
    assert a.cost_after == pytest.approx(np.sum(sampson_distance(a.E, x1[inl], x2[inl]) ** 2))


def test_curvature_weights_converge_in_fewer_iterations_to_the_same_minimum():
    """The loss's own curvature (floored at half the IRLS weight) against plain IRLS: Cauchy
    at 1 px on 0.5-1 px noise, 20 % outliers, from a start 1 deg / 3 deg off. Plain IRLS
    converges linearly; the curvature weights need fewer iterations and nearly always end at
    the same minimum (the Cauchy cost is not convex: once of 24 here they end in another, 0.4 %
    higher in cost and nearer the true pose)."""
    rng = np.random.default_rng(41)
    scale = 1.0 / F_PX
    its = {True: [], False: []}
    same = 0
    for k in range(24):
        R, t = general_pose(rng)
        x1, x2, _ = make_pair(rng, 100, R, t, 0.5 + 0.5 * (k % 2), 0.2)
        h1 = np.column_stack((x1, np.ones(len(x1))))
        h2 = np.column_stack((x2, np.ones(len(x2))))
        R0, t0 = perturb(rng, R, t, 1.0, 3.0)
        cost = {}
        for curvature in (True, False):
            _, _, cost[curvature], it, converged = _lm(
                _General(), _General.state(R0, t0), h1, h2, None, "cauchy", scale, 100,
                rtol=1e-9, curvature=curvature,
            )  # fmt: skip
            assert converged, (k, curvature, it)
            its[curvature].append(it)
        same += cost[True] == pytest.approx(cost[False], rel=1e-6)
        assert cost[True] < 1.01 * cost[False]
    assert same >= 22
    assert np.mean(its[True]) < 0.8 * np.mean(its[False]), its


# --------------------------------------------------------------------------------------------
# (4) analytic Jacobians
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("manifold", [_General(), _Upright(), _Planar()], ids=lambda m: m.name)
def test_jacobian_matches_finite_differences(manifold):
    rng = np.random.default_rng(3)
    R, t = general_pose(rng)
    x1, x2, _ = make_pair(rng, 60, R, t, 1.0, 0.2)
    h1 = np.column_stack((x1, np.ones(len(x1))))
    h2 = np.column_stack((x2, np.ones(len(x2))))
    tn = rng.normal(size=3)
    tn /= np.linalg.norm(tn)
    state = {"general": _General.state(R, tn), "upright": (0.4, tn), "planar": (0.4, 1.1)}[
        manifold.name
    ]
    F = manifold.frame(state)
    assert np.array_equal(F[0], manifold.essential(state).reshape(9))
    assert np.array_equal(F[1:], manifold.tangent(state).reshape(-1, 9))
    r, J = _residuals_jacobian(F, _point_rows(h1, h2))
    assert J.shape == (60, manifold.dof)
    assert np.allclose(r, _residuals(manifold.essential(state), h1, h2), rtol=1e-12, atol=0)
    h = 1e-6
    Jfd = np.empty_like(J)
    for k in range(manifold.dof):
        d = np.zeros(manifold.dof)
        d[k] = h
        rp = _residuals(manifold.essential(manifold.retract(state, d)), h1, h2)
        rm = _residuals(manifold.essential(manifold.retract(state, -d)), h1, h2)
        Jfd[:, k] = (rp - rm) / (2 * h)
    assert np.linalg.norm(J - Jfd) <= 1e-6 * np.linalg.norm(J)
    # the signed residual squares to the Sampson distance of base.py
    E = manifold.essential(state)
    assert np.allclose(sampson_residuals(E, x1, x2) ** 2, sampson_distance(E, x1, x2) ** 2)


def test_losses_and_irls_weights():
    rng = np.random.default_rng(6)
    R, t = general_pose(rng)
    x1, x2, _ = make_pair(rng, 80, R, t, 1.0, 0.3)
    E = essential_from_pose(*perturb(rng, R, t, 0.5, 1.0))
    s = sampson_residuals(E, x1, x2) ** 2
    c = 2.0 / F_PX
    c2 = c * c
    expect = {
        "none": s,
        "cauchy": c2 * np.log1p(s / c2),
        "huber": np.where(s <= c2, s, 2 * c * np.sqrt(s) - c2),
        "truncated": np.minimum(s, c2),
    }
    assert 0 < np.mean(s < c2) < 1  # both branches are exercised
    for loss, rho in expect.items():
        assert robust_cost(E, x1, x2, loss=loss, scale=c) == pytest.approx(rho.sum(), rel=1e-12)
        # the IRLS weight is rho'(s) (away from the truncation's jump)
        far = np.abs(s - c2) > 1e-3 * c2
        h = 1e-7 * np.maximum(s, c2)
        fd = (_rho(s + h, loss, c) - _rho(s - h, loss, c)) / (2 * h)
        assert np.allclose(_rho_prime(s, loss, c)[far], fd[far], rtol=1e-5, atol=1e-9)
        # the curvature weight is half of d^2 rho(r^2) / dr^2, by central differences in r
        r = np.sqrt(s)
        hr = 1e-4 * np.maximum(r, c)
        d2 = _rho((r + hr) ** 2, loss, c) - 2 * _rho(s, loss, c) + _rho((r - hr) ** 2, loss, c)
        fd2 = 0.5 * d2 / (hr * hr)
        far2 = np.abs(r - c) > 1e-2 * c
        assert np.allclose(_rho_curvature(s, loss, c)[far2], fd2[far2], rtol=1e-4, atol=1e-6)
    # Cauchy: negative past the inflection r = c, where the LM floors it at rho' / 2
    assert np.all(_rho_curvature(s, "cauchy", c)[s > 1.01 * c2] < 0)


# --------------------------------------------------------------------------------------------
# (5) structured manifolds keep their structure exactly
# --------------------------------------------------------------------------------------------
def _structured_data(rng, planar):
    th = rng.uniform(-0.5, 0.5)
    if planar:
        ph = rng.uniform(-np.pi, np.pi)
        t = np.array([np.sin(ph), 0.0, np.cos(ph)])
    else:
        t = rng.normal(size=3)
        t /= np.linalg.norm(t)
    R = rotation_y(th)
    x1, x2, inl = make_pair(rng, 200, R, t, 0.8, 0.0)
    return R, t, x1, x2


def test_upright_keeps_structure_exactly():
    rng = np.random.default_rng(21)
    for _ in range(5):
        R, t, x1, x2 = _structured_data(rng, planar=False)
        E0 = essential_8point(x1, x2)  # general: not upright
        assert abs(E0[1, 1]) > 0 and E0[0, 0] != E0[2, 2]
        res = refine_upright_lm(E0, x1, x2, loss="none")
        E = res.E
        # upright.py: E22 = 0, E11 = E33, E13 = -E31 (bit-exact, not to rounding)
        assert E[1, 1] == 0.0 and E[0, 0] == E[2, 2] and E[0, 2] == -E[2, 0]
        assert np.array_equal(res.R, rotation_y(np.arctan2(res.R[0, 2], res.R[0, 0])))
        assert res.R[1, 1] == 1.0 and res.R[0, 1] == res.R[1, 0] == res.R[1, 2] == 0.0
        Et = upright_essential(np.arctan2(res.R[0, 2], res.R[0, 0]), res.t)
        assert np.allclose(E, Et, atol=1e-15)
        er, et = errors(res, R, t)
        assert er < 0.2 and et < 1.0
        # the manifold optimum of the Sampson error is at least as good as the linear fit
        Elin = refine_upright(x1, x2)
        assert res.cost_after <= np.sum(sampson_distance(Elin, x1, x2) ** 2) * (1 + 1e-9)


def test_planar_keeps_structure_exactly():
    rng = np.random.default_rng(22)
    for _ in range(5):
        R, t, x1, x2 = _structured_data(rng, planar=True)
        E0 = essential_8point(x1, x2)
        res = refine_planar_lm(E0, x1, x2, loss="none")
        E = res.E
        # planar.py: only E12, E21, E23, E32 are non-zero, |(E12, E32)| = |(E21, E23)|
        assert E[0, 0] == E[0, 2] == E[1, 1] == E[2, 0] == E[2, 2] == 0.0
        assert res.t[1] == 0.0 and res.R[1, 1] == 1.0 and res.R[0, 1] == 0.0
        assert np.hypot(E[0, 1], E[2, 1]) == pytest.approx(np.hypot(E[1, 0], E[1, 2]), 1e-14)
        th = np.arctan2(res.R[0, 2], res.R[0, 0])
        assert np.allclose(E, planar_essential(th, res.t[0], res.t[2]), atol=1e-15)
        er, et = errors(res, R, t)
        assert er < 0.2 and et < 1.0
        Elin = refine_planar(x1, x2)
        assert res.cost_after <= np.sum(sampson_distance(Elin, x1, x2) ** 2) * (1 + 1e-9)


# --------------------------------------------------------------------------------------------
# (6) never worse than the start; bad input
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("manifold", ["general", "upright", "planar"])
def test_never_worse_than_start_on_garbage(manifold):
    rng = np.random.default_rng(99)
    for _ in range(10):
        x1 = rng.uniform(-1, 1, (40, 2))
        x2 = rng.uniform(-1, 1, (40, 2))
        R0, t0 = general_pose(rng)
        if manifold != "general":
            R0 = rotation_y(rng.uniform(-3, 3))
        for loss in ("cauchy", "huber", "truncated", "none"):
            res = refine_pose(R0, t0, x1, x2, manifold=manifold, loss=loss, scale=0.01)
            assert res.cost_after <= res.cost_before
            assert np.all(np.isfinite(res.E)) and np.allclose(res.R @ res.R.T, np.eye(3))
            assert abs(np.linalg.norm(res.t) - 1) < 1e-12
            # every iterate, not only the last: the cost after k iterations never increases
            costs = [
                refine_pose(
                    R0, t0, x1, x2, manifold=manifold, loss=loss, scale=0.01, max_iter=k
                ).cost_after
                for k in range(6)
            ]
            assert all(b <= a for a, b in zip(costs, costs[1:], strict=False)), costs


def test_max_iter_zero_returns_the_start():
    rng = np.random.default_rng(4)
    R, t = general_pose(rng)
    x1, x2, _ = make_pair(rng, 50, R, t, 1.0)
    R0, t0 = perturb(rng, R, t)
    res = refine_pose(R0, t0, x1, x2, loss="none", max_iter=0)
    assert res.iterations == 0 and res.cost_after == res.cost_before
    assert np.allclose(res.R, R0, atol=1e-15) and np.allclose(res.t, t0, atol=1e-15)
    assert np.allclose(res.E, essential_from_pose(R0, t0), atol=1e-15)
    full = refine_pose(R0, t0, x1, x2, loss="none")
    assert full.cost_after < 0.01 * full.cost_before


def _base():
    rng = np.random.default_rng(0)
    R, t = general_pose(rng)
    x1, x2, _ = make_pair(rng, 20, R, t, 1.0)
    return R, t, x1, x2


@pytest.mark.parametrize(
    "change",
    [
        {"x1": "few4"},
        {"x1": "nan"},
        {"loss": "l1"},
        {"loss": "cauchy", "scale": None},
        {"scale": -1.0},
        {"scale": float("nan")},
        {"weights": "negative"},
        {"weights": "short"},
        {"R0": "notrot"},
        {"t0": "zero"},
        {"manifold": "spherical"},
        {"max_iter": -1},
    ],
    ids=lambda c: "-".join(f"{k}={v}" for k, v in c.items()),
)
def test_bad_input_raises(change):
    R, t, x1, x2 = _base()
    kw = {"loss": "cauchy", "scale": CAUCHY}
    args = {"R0": R, "t0": t, "x1": x1, "x2": x2}
    for k, v in change.items():
        if k == "x1" and v == "few4":
            args["x1"], args["x2"] = x1[:4], x2[:4]
        elif k == "x1":
            bad = x1.copy()
            bad[3, 1] = np.nan
            args["x1"] = bad
        elif k == "weights":
            kw["weights"] = -np.ones(20) if v == "negative" else np.ones(19)
        elif k == "R0":
            args["R0"] = 1.1 * R
        elif k == "t0":
            args["t0"] = np.zeros(3)
        else:
            kw[k] = v
    with pytest.raises(InvalidParameterError):
        refine_pose(args["R0"], args["t0"], args["x1"], args["x2"], **kw)


def test_bad_input_through_essential_entry_points():
    R, t, x1, x2 = _base()
    E = essential_from_pose(R, t)
    with pytest.raises(InvalidParameterError, match="at least 5"):
        refine_essential(E, x1[:4], x2[:4], scale=CAUCHY)
    with pytest.raises(InvalidParameterError, match="at least 3"):
        refine_upright_lm(E, x1[:2], x2[:2], scale=CAUCHY)
    with pytest.raises(InvalidParameterError, match="at least 2"):
        refine_planar_lm(E, x1[:1], x2[:1], scale=CAUCHY)
    bad = x2.copy()
    bad[0, 0] = np.inf
    with pytest.raises(InvalidParameterError):
        refine_essential(E, x1, bad, scale=CAUCHY)
    with pytest.raises(InvalidParameterError):
        refine_essential(np.full((3, 3), np.nan), x1, x2, scale=CAUCHY)
    with pytest.raises(InvalidParameterError, match="vertical"):
        refine_pose(R, [0.0, 1.0, 0.0], x1, x2, manifold="planar", scale=CAUCHY)
    # 5 points suffice for the general manifold
    assert refine_essential(E, x1[:5], x2[:5], scale=CAUCHY).cost_after >= 0.0
