"""The robust estimator's units (sampling, scoring, strategies, local optimization) and every
Sampson implementation against :func:`epihome.estimation.sampson_distance`."""

from __future__ import annotations

import math

import numpy as np
import pytest

from epihome.estimation import essential_from_pose, rotation_y, sampson_distance, skew
from epihome.estimation.base import (
    as_correspondences,
    sampson_error_sq,
    sampson_weights,
    signed_sampson_residuals,
)
from epihome.estimation.local_opt import iterated_refits, polish
from epihome.estimation.refine import _General, _point_rows, _residuals_jacobian
from epihome.estimation.sampling import draw_samples, msac_best, samples_needed, support
from epihome.estimation.scoring import (
    Scored,
    Workspace,
    msac_cost,
    prepare_data,
    score_batch,
    score_model,
    score_one,
)
from epihome.estimation.strategies import STRATEGIES

F_PX = 640.0
TAU = 1.0 / F_PX


def _points(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Homogeneous points of a 640 x 480 image at 640 px (unrelated in the two views)."""
    h = np.ones((2, n, 3))
    h[..., 0] = rng.uniform(-0.5, 0.5, (2, n))
    h[..., 1] = rng.uniform(-0.375, 0.375, (2, n))
    return h[0], h[1]


def _scene(rng, n, motion, noise_px=0.5, outliers=0.2):
    """Matches of points at depths 3-10 (``X2 = R X1 + t``), homogeneous, and ``(R, t)``."""
    if motion == "general":
        w = rng.normal(size=3)
        R = _rot(w / np.linalg.norm(w) * math.radians(rng.uniform(5, 25)))
        t = rng.normal(size=3)
    else:
        R = rotation_y(rng.uniform(-0.6, 0.6))
        ty = rng.uniform(0.5, 1.0) if motion == "upright" else 0.0
        t = np.array([rng.uniform(-1, 1), ty, rng.uniform(0.3, 1)])
    t /= np.linalg.norm(t)
    X1 = np.column_stack((rng.uniform(-1.5, 1.5, (4 * n, 2)), rng.uniform(3, 10, 4 * n)))
    X2 = X1 @ R.T + t
    ok = X2[:, 2] > 0.5
    X1, X2 = X1[ok][:n], X2[ok][:n]
    x1 = X1[:, :2] / X1[:, 2:] + rng.normal(0, noise_px / F_PX, (n, 2))
    x2 = X2[:, :2] / X2[:, 2:] + rng.normal(0, noise_px / F_PX, (n, 2))
    k = int(outliers * n)
    x2[:k] = rng.uniform(-0.5, 0.5, (k, 2))
    h1, h2 = as_correspondences(x1, x2, 1)
    return h1, h2, R, t


def _rot(w: np.ndarray) -> np.ndarray:
    th = np.linalg.norm(w)
    K = skew(w / th)
    return np.eye(3) + math.sin(th) * K + (1 - math.cos(th)) * K @ K


# --------------------------------------------------------------------------------------------
# every Sampson implementation against sampson_distance (random E: no structure to hide behind)
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", range(5))
def test_float64_sampson_implementations_agree_with_sampson_distance(seed):
    rng = np.random.default_rng(seed)
    h1, h2 = _points(rng, 200)
    E = rng.normal(size=(3, 3))
    d_ref = sampson_distance(E, h1, h2)
    d2, den = score_one(E, prepare_data(h1, h2))
    np.testing.assert_allclose(np.sqrt(d2), d_ref, rtol=1e-10)
    np.testing.assert_allclose(np.abs(signed_sampson_residuals(E, h1, h2)), d_ref, rtol=1e-10)
    np.testing.assert_allclose(sampson_error_sq(E[None], h1, h2)[0], d_ref**2, rtol=1e-10)
    # the squared gradient norm: |x2^T E x1| / sqrt(den) is the distance, 1 / sqrt(den) the weight
    a = np.einsum("ni,ij,nj->n", h2, E, h1)
    np.testing.assert_allclose(np.abs(a) / np.sqrt(den), d_ref, rtol=1e-10)
    np.testing.assert_allclose(sampson_weights(E, h1, h2), 1.0 / np.sqrt(den), rtol=1e-10)
    # the sign of the signed residual is that of x2^T E x1
    assert np.array_equal(np.sign(signed_sampson_residuals(E, h1, h2)), np.sign(a))


@pytest.mark.parametrize("seed", range(3))
def test_lm_residuals_agree_with_sampson_distance(seed):
    """The Levenberg-Marquardt's residuals (the first column of its frame) are the signed
    Sampson residuals, whatever tangents follow them."""
    rng = np.random.default_rng(seed)
    h1, h2 = _points(rng, 150)
    E = rng.normal(size=(3, 3))
    L = _point_rows(h1, h2)
    F = np.vstack((E.reshape(1, 9), rng.normal(size=(5, 9))))
    r, J = _residuals_jacobian(F, L)
    assert J.shape == (150, 5)
    np.testing.assert_allclose(np.abs(r), sampson_distance(E, h1, h2), rtol=1e-10)
    np.testing.assert_allclose(r, signed_sampson_residuals(E, h1, h2), rtol=1e-10)
    r0, J0 = _residuals_jacobian(E.reshape(1, 9), L)
    assert J0.shape == (150, 0)
    np.testing.assert_allclose(r0, r, rtol=1e-12)
    # on a pose's frame too (the general manifold's E = [t]_x R)
    R, t = _rot(rng.normal(size=3)), rng.normal(size=3)
    state = _General.state(R, t / np.linalg.norm(t))
    rg, _ = _residuals_jacobian(_General().frame(state), L)
    Eg = _General().essential(state)
    np.testing.assert_allclose(np.abs(rg), sampson_distance(Eg, h1, h2), rtol=1e-10)


@pytest.mark.parametrize("n", [24, 150, 400])
def test_float32_batch_scorer_agrees_with_sampson_distance(n):
    rng = np.random.default_rng(n)
    h1, h2 = _points(rng, n)
    d = prepare_data(h1, h2)
    E9 = rng.normal(size=(9, 40)) * rng.uniform(0.01, 100.0, 40)  # any scale
    thr2 = (20.0 * TAU) ** 2
    d2, den, costs = score_batch(E9, d, Workspace(), thr2)
    Es = E9.T.reshape(-1, 3, 3)
    d_ref = sampson_distance(Es, h1, h2)
    assert d2.dtype == np.float32 and d2.shape == (40, n) and costs.shape == (40,)
    # float32 rounding: ~1e-7 relative in each term; d is scale-free
    np.testing.assert_allclose(np.sqrt(d2), d_ref, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(costs, np.minimum(d_ref**2, thr2).sum(axis=1), rtol=1e-4)
    # den is the squared gradient norm of each hypothesis scaled to max-abs 1
    Esc = Es / np.abs(Es).max(axis=(1, 2), keepdims=True)
    den_ref = np.stack([1.0 / sampson_weights(e, h1, h2) ** 2 for e in Esc])
    np.testing.assert_allclose(den, den_ref, rtol=1e-4)


def test_batch_scorer_reuses_its_buffers_and_grows_them():
    rng = np.random.default_rng(1)
    h1, h2 = _points(rng, 50)
    d = prepare_data(h1, h2)
    ws = Workspace()
    E9 = rng.normal(size=(9, 8))
    first = score_batch(E9, d, ws, TAU**2)[0].copy()
    big = score_batch(rng.normal(size=(9, 64)), d, ws, TAU**2)[0]
    assert big.shape == (64, 50)
    again = score_batch(E9, d, ws, TAU**2)[0]
    np.testing.assert_array_equal(again, first)  # same inputs, same float32 arithmetic


# --------------------------------------------------------------------------------------------
# sampling
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("m", [2, 3, 5, 8])
@pytest.mark.parametrize("n", [9, 12, 31, 500])
def test_samples_have_distinct_indices_in_range(m, n):
    if n < m:
        pytest.skip("fewer points than the sample")
    idx = draw_samples(np.random.default_rng(n * 10 + m), n, 400, m)
    assert idx.ndim == 2 and idx.shape[1] == m
    assert idx.min() >= 0 and idx.max() < n
    s = np.sort(idx, axis=1)
    assert np.all(s[:, 1:] != s[:, :-1])
    if n < 4 * m:
        assert idx.shape[0] == 400  # permutation path: every sample kept
    else:
        # rejection path: a sample with a repeat is dropped, at most comb(m, 2) / n of them
        assert idx.shape[0] >= 400 * (1.0 - m * (m - 1) / (2.0 * n)) - 40


@pytest.mark.parametrize("n, m", [(10, 3), (40, 3), (40, 8)])
def test_samples_cover_the_points_uniformly(n, m):
    idx = draw_samples(np.random.default_rng(7), n, 6000, m)
    counts = np.bincount(idx.ravel(), minlength=n)
    expected = idx.size / n
    assert np.all(np.abs(counts - expected) < 6.0 * math.sqrt(expected))


def test_samples_needed_is_the_smallest_count_with_the_confidence():
    assert samples_needed(0.0, 0.99) == math.inf
    assert samples_needed(1.0, 0.99) == 0.0
    for w_m, p in ((0.5, 0.99), (0.05, 0.999), (1e-4, 0.9)):
        k = samples_needed(w_m, p)
        # after ceil(k) samples the chance of no all-inlier one is at most 1 - p, before not
        assert (1.0 - w_m) ** math.ceil(k) <= 1.0 - p + 1e-12
        assert (1.0 - w_m) ** (math.ceil(k) - 1) > 1.0 - p
    ks = [samples_needed(w, 0.999) for w in (0.01, 0.1, 0.5, 0.9)]
    assert ks == sorted(ks, reverse=True)


def test_support_counts_inliers_and_corrects_the_wide_band_for_chance():
    thr2 = TAU**2
    d2 = np.array([0.5, 0.9, 1.0, 1.5, 3.0, 3.9, 100.0, 400.0]) * thr2
    assert support(d2, thr2, TAU, 1.0) == 3
    wide = support(d2, thr2, TAU, 2.0)
    assert 3 <= wide <= 6  # at least the plain count, at most the count within 2 tau
    # nothing in the band between tau and 2 tau: the plain count
    assert support(np.array([0.1, 0.2, 50.0, 60.0]) * thr2, thr2, TAU, 2.0) == 2


def test_msac_best_is_the_lowest_truncated_cost():
    rng = np.random.default_rng(3)
    d2 = rng.exponential(TAU**2, (30, 80))
    k, cost, n_in = msac_best(d2, TAU**2)
    costs = [np.minimum(row, TAU**2).sum() for row in d2]
    assert k == int(np.argmin(costs))
    assert cost == pytest.approx(min(costs), rel=1e-12)
    assert n_in == int(np.sum(d2[k] <= TAU**2))


# --------------------------------------------------------------------------------------------
# strategies and local optimization
# --------------------------------------------------------------------------------------------
MOTION = {"upright": "upright", "planar": "planar", "8point": "general", "5point": "general"}


def _prepared(name, rng, n, noise_px, outliers):
    """A scene of solver ``name``'s motion, the solver's strategy and its prepared call data:
    ``(strategy, d, R, t)``."""
    h1, h2, R, t = _scene(rng, n, MOTION[name], noise_px, outliers)
    strategy = STRATEGIES[name]()
    d = prepare_data(h1, h2)
    strategy.prepare(d)
    return strategy, d, R, t


@pytest.mark.parametrize("name", sorted(STRATEGIES))
def test_strategy_hypotheses_of_an_exact_sample_contain_the_true_model(name):
    strategy, d, R, t = _prepared(name, np.random.default_rng(11), 40, 0.0, 0.0)
    idx = np.array([np.arange(strategy.m), np.arange(strategy.m) + strategy.m])
    E9 = strategy.hypotheses(d, idx)
    Et = essential_from_pose(R, t).reshape(9)
    Eh = E9 / np.linalg.norm(E9, axis=0)
    err = np.minimum(np.abs(Eh - Et[:, None]).max(axis=0), np.abs(Eh + Et[:, None]).max(axis=0))
    assert err.min() < 1e-6
    # the weighted refit on all (exact) points recovers it too
    Ef = strategy.fit(d, np.ones(40, bool), np.ones(40))
    Ef = Ef.reshape(9) / np.linalg.norm(Ef)
    assert min(np.abs(Ef - Et).max(), np.abs(Ef + Et).max()) < 1e-6


@pytest.mark.parametrize("name", sorted(STRATEGIES))
@pytest.mark.parametrize("seed", range(4))
def test_iterated_refits_never_raise_the_msac_cost(name, seed):
    rng = np.random.default_rng(100 + seed)
    strategy, d, _, _ = _prepared(name, rng, 120, 1.0, 0.3)
    # starts: the minimal hypotheses of noisy samples of true matches
    k = np.stack([rng.choice(np.arange(36, 120), strategy.m, replace=False) for _ in range(3)])
    E9 = strategy.hypotheses(d, k)
    assert E9.shape[1] > 0
    thr2 = TAU**2
    for j in range(E9.shape[1]):
        start = score_model(E9[:, j].reshape(3, 3), d, thr2)
        E, d2n, denn, cost = iterated_refits(strategy, d, start, TAU, 4, 2.0)
        assert cost <= start.cost
        # what it returns is consistent: the cost and residuals of the returned model
        d2c, denc = score_one(E, d)
        np.testing.assert_allclose(d2n, d2c, rtol=1e-12)
        np.testing.assert_allclose(denn, denc, rtol=1e-12)
        assert cost == pytest.approx(msac_cost(d2c, thr2), rel=1e-12)
        # no iterations: the start itself
        assert iterated_refits(strategy, d, start, TAU, 0, 2.0) is start


def test_iterated_refits_improve_a_perturbed_start():
    strategy, d, R, t = _prepared("upright", np.random.default_rng(5), 150, 0.5, 0.2)
    E0 = essential_from_pose(rotation_y(0.002) @ R, t + np.array([0.004, 0.0, -0.003]))
    start = score_model(E0, d, TAU**2)
    _, d2n, _, cost = iterated_refits(strategy, d, start, TAU, 4, 2.0)
    assert cost < 0.8 * start.cost
    assert np.count_nonzero(d2n <= TAU**2) > np.count_nonzero(start.d2 <= TAU**2)


@pytest.mark.parametrize("name", sorted(STRATEGIES))
def test_polish_returns_the_pose_of_its_essential_matrix(name):
    strategy, d, R, t = _prepared(name, np.random.default_rng(21), 100, 0.5, 0.2)
    start = score_model(essential_from_pose(R, t), d, TAU**2)
    (E, d2n, _, cost), pose = polish(strategy, d, start, TAU)
    assert pose is not None
    Rp, tp = pose
    np.testing.assert_allclose(Rp @ Rp.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(Rp) == pytest.approx(1.0)
    Ep = skew(tp) @ Rp
    assert float(np.sum(E * Ep)) > 0.0  # E = [t]_x R, sign included
    np.testing.assert_allclose(E / np.linalg.norm(E), Ep / np.linalg.norm(Ep), atol=1e-12)
    assert cost == pytest.approx(msac_cost(d2n, TAU**2), rel=1e-12)
    # too few inliers: the input unchanged, no pose
    far = np.full_like(start.d2, 100.0 * TAU**2)
    few = Scored(start.E, far, start.den, msac_cost(far, TAU**2))
    model, pose = polish(strategy, d, few, TAU)
    assert model is few and pose is None
