"""Five-point minimal solver (Stewenius-Engels-Nister action matrix), vectorized over samples."""

from __future__ import annotations

import re
import time

import numpy as np
import pytest

from epihome.errors import DegenerateInputError, InvalidParameterError
from epihome.estimation import (
    decompose_essential,
    essential_from_pose,
    relative_pose_error,
    sampson_distance,
    skew,
)
from epihome.estimation.fivepoint import (
    _eigvals_batch,
    essential_5point,
    essential_5point_batch,
)


# --------------------------------------------------------------------------------------------
# scenes
# --------------------------------------------------------------------------------------------
def rodrigues(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """``(B, 3, 3)`` rotations about unit-normalized ``axis`` ``(B, 3)`` by ``angle`` (rad)."""
    K = skew(axis / np.linalg.norm(axis, axis=1, keepdims=True))
    s = np.sin(angle)[:, None, None]
    c = np.cos(angle)[:, None, None]
    return np.eye(3) + s * K + (1 - c) * K @ K


def general_motions(rng: np.random.Generator, B: int) -> tuple[np.ndarray, np.ndarray]:
    """Rotations up to 60 deg about random axes; unit translations, a third each in a random
    direction, (nearly) forward/backward along the optical axis, and sideways."""
    R = rodrigues(rng.normal(size=(B, 3)), np.radians(rng.uniform(0.0, 60.0, B)))
    t = rng.normal(size=(B, 3))
    kind = np.arange(B) % 3
    fwd = kind == 1
    t[fwd, :2] *= 0.05
    side = kind == 2
    t[side, 2] *= 0.05
    return R, t / np.linalg.norm(t, axis=1, keepdims=True)


def upright_motions(rng: np.random.Generator, B: int) -> tuple[np.ndarray, np.ndarray]:
    """Rotation about y only (up to 60 deg), translation in the x-z plane (planar robot)."""
    th = np.radians(rng.uniform(-60.0, 60.0, B))
    c, s = np.cos(th), np.sin(th)
    R = np.zeros((B, 3, 3))
    R[:, 0, 0] = R[:, 2, 2] = c
    R[:, 0, 2] = s
    R[:, 2, 0] = -s
    R[:, 1, 1] = 1.0
    phi = rng.uniform(0.0, 2 * np.pi, B)
    return R, np.stack((np.cos(phi), np.zeros(B), np.sin(phi)), axis=1)


def scene(
    rng: np.random.Generator, R: np.ndarray, t: np.ndarray, n: int = 5
) -> tuple[np.ndarray, np.ndarray]:
    """``n`` noise-free correspondences per motion, ``(B, n, 3)`` with third coordinate 1.

    Points are drawn in a 62-deg field of view of camera 1 at depths 2..10 (translation 1)
    and redrawn, a whole sample at a time, until all are at least 0.2 in front of camera 2.
    """
    B = R.shape[0]
    X1 = np.empty((B, n, 3))
    todo = np.arange(B)
    while todo.size:
        z = rng.uniform(2.0, 10.0, (todo.size, n))
        X1[todo, :, 2] = z
        X1[todo, :, :2] = rng.uniform(-0.6, 0.6, (todo.size, n, 2)) * z[..., None]
        z2 = np.einsum("bj,bnj->bn", R[todo, 2], X1[todo]) + t[todo, 2, None]
        todo = todo[np.any(z2 < 0.2, axis=1)]
    X2 = X1 @ np.swapaxes(R, 1, 2) + t[:, None, :]
    return X1 / X1[..., 2:], X2 / X2[..., 2:]


def distance_to_truth(E: np.ndarray, sample_of: np.ndarray, E_true: np.ndarray) -> np.ndarray:
    """Per sample: the smallest Frobenius distance (up to sign) of its solutions to the truth
    (inf for a sample without solutions)."""
    Et = E_true[sample_of]
    d = np.minimum(np.linalg.norm(E - Et, axis=(1, 2)), np.linalg.norm(E + Et, axis=(1, 2)))
    best = np.full(E_true.shape[0], np.inf)
    np.minimum.at(best, sample_of, d)
    return best


@pytest.fixture(scope="module")
def general():
    """2000 samples of general 6-DoF motion and their solutions (one batch)."""
    rng = np.random.default_rng(20040601)
    R, t = general_motions(rng, 2000)
    x1, x2 = scene(rng, R, t)
    E, sample_of = essential_5point_batch(x1, x2)
    return R, t, x1, x2, E, sample_of


# --------------------------------------------------------------------------------------------
# (1) the true solution is among the solutions
# --------------------------------------------------------------------------------------------
def test_noise_free_recovers_true_essential(general):
    R, t, _, _, E, sample_of = general
    best = distance_to_truth(E, sample_of, essential_from_pose(R, t))
    assert np.mean(best < 1e-8) >= 0.995, np.sort(best)[-20:]
    # each motion kind (random, forward, sideways) on its own
    for kind in range(3):
        assert np.mean(best[kind::3] < 1e-8) >= 0.99, kind
    assert np.median(best) < 1e-12


def test_output_layout(general):
    _, _, _, _, E, sample_of = general
    assert E.ndim == 3 and E.shape[1:] == (3, 3) and E.shape[0] == sample_of.shape[0]
    assert sample_of.dtype.kind == "i"
    assert np.all(np.diff(sample_of) >= 0)  # grouped by sample, in order
    assert np.allclose(np.linalg.norm(E, axis=(1, 2)), 1.0, atol=1e-12)


# --------------------------------------------------------------------------------------------
# (2) every solution satisfies the epipolar and the essential constraints
# --------------------------------------------------------------------------------------------
def test_solutions_satisfy_constraints(general):
    _, _, x1, x2, E, sample_of = general
    r = np.einsum("mni,mij,mnj->mn", x2[sample_of], E, x1[sample_of])
    assert np.max(np.abs(r)) < 1e-9
    s = np.linalg.svd(E, compute_uv=False)  # unit Frobenius norm: (1, 1, 0) / sqrt(2)
    err = np.maximum(np.abs(s[:, 0] - s[:, 1]), s[:, 2])
    # all but a few within 1e-8, all within 1e-5 (far inside a pixel, 1.6e-3): with OpenBLAS's
    # Katmai kernel (OPENBLAS_CORETYPE=Prescott) one solution of 9564 ends the polish at
    # 3.1e-6 (its elimination is ill-conditioned); every other kernel and SIMD setting tried
    # (Haswell, Sandybridge, Nehalem; NumPy and OpenCV dispatch off) gives all below 2e-14
    assert np.sum(err > 1e-8) <= 5 and err.max() < 1e-5, (np.sum(err > 1e-8), err.max())
    # the cubic trace constraint itself, as the solver sees it
    EEt = E @ np.swapaxes(E, 1, 2)
    tr = np.trace(EEt, axis1=1, axis2=2)[:, None, None]
    cubic = np.max(np.abs(2 * EEt @ E - tr * E), axis=(1, 2))
    assert np.sum(cubic > 1e-8) <= 5 and cubic.max() < 1e-5


# --------------------------------------------------------------------------------------------
# (3) number of real solutions
# --------------------------------------------------------------------------------------------
def test_number_of_real_solutions(general):
    _, _, x1, _, _, sample_of = general
    counts = np.bincount(sample_of, minlength=x1.shape[0])
    assert counts.max() <= 10
    assert counts.min() >= 1  # noise-free: the true solution is real
    # complex roots come in pairs (10 - 2k real); odd only for a kept near-real pair
    assert np.mean(counts % 2 == 0) >= 0.99, np.bincount(counts)
    assert 2 <= np.median(counts) <= 8


def test_refinement_is_what_makes_every_solution_accurate(general):
    """Without the Gauss-Newton polish a few solutions of ill-conditioned eliminations are
    off by much more than 1e-12; with it, none but at most a few (one of 9564 at 3.1e-6 with
    OpenBLAS's Katmai kernel, see above), and the true solutions are unchanged."""
    R, t, x1, x2, E, sample_of = general
    E0, so0 = essential_5point_batch(x1, x2, n_refine=0)
    assert np.array_equal(so0, sample_of)
    s0 = np.linalg.svd(E0, compute_uv=False)
    s = np.linalg.svd(E, compute_uv=False)
    err0 = np.maximum(np.abs(s0[:, 0] - s0[:, 1]), s0[:, 2])
    err = np.maximum(np.abs(s[:, 0] - s[:, 1]), s[:, 2])
    assert np.sum(err0 > 1e-12) > 10 * max(np.sum(err > 1e-12), 1)
    assert np.sum(err > 1e-12) <= 5 and err.max() < 1e-5


def test_unrefined_solutions_are_accurate_enough_for_scoring(general):
    """The robust estimator scores the unpolished solutions (``n_refine=0``) at a pixel-level
    threshold (1 px of a 640 px camera: 1.6e-3): every true solution must be far inside it.
    Nister's elimination leaves about 0.5 % of them only 1e-6..1e-4 accurate."""
    R, t, x1, x2, _, _ = general
    E0, so0 = essential_5point_batch(x1, x2, n_refine=0)
    best = distance_to_truth(E0, so0, essential_from_pose(R, t))
    assert np.mean(best < 1e-8) >= 0.97
    assert np.mean(best < 1e-6) >= 0.99
    # The worst of 2000 measured 9e-5 (Intel Xeon), 4.7e-4 (AMD EPYC) and 1.5e-4 / 1.9e-4
    # (AMD, OpenBLAS Sandybridge / Prescott kernels, numpy without AVX2): the eigenvalue
    # solver's last bits decide it. What matters is that it stays inside the threshold itself;
    # the tail is bounded by a count (0-3 of 2000 above 1e-4 in those runs and 3 other scenes).
    assert np.count_nonzero(best > 1e-4) <= 10
    assert best.max() < 1.6e-3


# --------------------------------------------------------------------------------------------
# (4) planar / upright motion
# --------------------------------------------------------------------------------------------
def test_upright_planar_motion_recovered():
    # E11 = E13 = E22 = E31 = E33 = 0 here: a basis aligned with matrix entries would fail
    rng = np.random.default_rng(7)
    R, t = upright_motions(rng, 1000)
    x1, x2 = scene(rng, R, t)
    E, sample_of = essential_5point_batch(x1[..., :2], x2[..., :2])  # (B, 5, 2) input
    best = distance_to_truth(E, sample_of, essential_from_pose(R, t))
    assert np.mean(best < 1e-8) >= 0.995, np.sort(best)[-20:]
    assert np.bincount(sample_of).max() <= 10


# --------------------------------------------------------------------------------------------
# (5) degenerate input and bad shapes
# --------------------------------------------------------------------------------------------
def test_degenerate_samples_give_no_solution_without_raising():
    rng = np.random.default_rng(3)
    R, t = general_motions(rng, 4)
    x1, x2 = scene(rng, R, t)
    same = np.repeat(np.array([[[0.1, -0.2, 1.0]]]), 5, axis=1)  # five identical points
    s = np.linspace(-0.4, 0.4, 5)[:, None]
    line1 = np.hstack((s, 0.5 * s + 0.1, np.ones((5, 1))))[None]  # collinear in image 1
    line2 = np.hstack((0.3 * s - 0.2, -s, np.ones((5, 1))))[None]  # ... and in image 2
    bad = np.full((1, 5, 3), np.nan)
    zero = np.zeros((1, 5, 3))
    for d1, d2 in ((same, same + [0.05, 0.0, 0.0]), (line1, line2), (bad, x2[:1]), (zero, zero)):
        E, so = essential_5point_batch(d1, d2)
        assert E.shape == (0, 3, 3) and so.shape == (0,)
    # mixed in a batch: the good samples keep their solutions and their indices
    X1 = np.concatenate((x1[:2], same, line1, bad, x1[2:]))
    X2 = np.concatenate((x2[:2], same + [0.05, 0.0, 0.0], line2, x2[:1], x2[2:]))
    E, so = essential_5point_batch(X1, X2)
    assert set(so.tolist()) == {0, 1, 5, 6}
    E_ref, so_ref = essential_5point_batch(x1, x2)
    assert np.allclose(E, E_ref)
    assert np.array_equal(so, np.where(so_ref < 2, so_ref, so_ref + 3))
    # the single-sample entry point raises instead
    with pytest.raises(DegenerateInputError, match="rank < 5"):
        essential_5point(line1[0], line2[0])
    with pytest.raises(DegenerateInputError, match="rank < 5"):
        essential_5point(same[0], same[0])


def test_eigvals_failure_drops_only_that_sample():
    A = np.random.default_rng(1).normal(size=(7, 10, 10))
    A[4, 2, 3] = np.nan  # np.linalg.eig raises for the whole stack
    w, ok = _eigvals_batch(A)
    assert ok.tolist() == [True] * 4 + [False] + [True] * 2
    assert np.allclose(w[ok], np.linalg.eigvals(A[ok]))
    assert w.shape == (7, 10)


def test_unconverged_eigvals_sample_gives_no_solution(monkeypatch):
    import epihome.estimation.fivepoint as fp

    rng = np.random.default_rng(5)
    x1, x2 = scene(rng, *general_motions(rng, 3))
    real = fp._eigvals_batch

    def flag_second(A):  # as if QR iterations had failed for sample 1 only
        w, ok = real(A)
        ok = ok.copy()
        ok[1] = False
        return w, ok

    monkeypatch.setattr(fp, "_eigvals_batch", flag_second)
    _, so = essential_5point_batch(x1, x2)
    assert set(so.tolist()) == {0, 2}


def test_a_root_at_infinity_drops_only_that_sample(monkeypatch):
    import epihome.estimation.fivepoint as fp

    rng = np.random.default_rng(6)
    x1, x2 = scene(rng, *general_motions(rng, 3))
    real = fp._hidden_z

    def zero_lead_second(G):  # as if det B(z) of sample 1 had a zero z^10 coefficient
        Bz, Cm = real(G)
        Cm = Cm.copy()
        Cm[1, 0] = np.inf
        return Bz, Cm

    monkeypatch.setattr(fp, "_hidden_z", zero_lead_second)
    _, so = essential_5point_batch(x1, x2)
    assert set(so.tolist()) == {0, 2}


@pytest.mark.parametrize(
    "shape1, shape2, needle",
    [
        ((3, 4, 3), (3, 4, 3), r"\(3, 4, 3\)"),
        ((3, 5, 4), (3, 5, 4), r"\(3, 5, 4\)"),
        ((5, 3), (5, 3), r"\(5, 3\)"),
        ((3, 5, 3), (2, 5, 3), r"\(2, 5, 3\)"),
    ],
)
def test_bad_batch_shapes_raise(shape1, shape2, needle):
    with pytest.raises(InvalidParameterError, match=needle):
        essential_5point_batch(np.ones(shape1), np.ones(shape2))


def test_single_sample_api():
    rng = np.random.default_rng(11)
    R, t = general_motions(rng, 3)
    x1, x2 = scene(rng, R, t)
    E_true = essential_from_pose(R[1], t[1])
    E = essential_5point(x1[1], x2[1])
    assert E.ndim == 3 and 1 <= E.shape[0] <= 10
    d = np.minimum(np.linalg.norm(E - E_true, axis=(1, 2)), np.linalg.norm(E + E_true, axis=(1, 2)))
    assert d.min() < 1e-8
    E2 = essential_5point(x1[1, :, :2], x2[1, :, :2])  # (5, 2) gives the same solutions
    assert np.allclose(E2, E)
    assert np.allclose(essential_5point(x1[1, :, :2], x2[1]), E)  # mixed formats
    # homogeneous points of any non-zero scale (and sign) give the same solutions
    k = rng.uniform(0.2, 5.0, (5, 1)) * rng.choice([-1.0, 1.0], (5, 1))
    E3 = essential_5point(x1[1] * k, x2[1] * k[::-1])
    assert E3.shape == E.shape  # the same set (the null-space basis, hence order, may differ)
    cos = np.abs(np.einsum("mij,nij->mn", E3, E))
    assert np.allclose(cos.max(axis=1), 1.0, atol=1e-9)
    assert np.allclose(cos.max(axis=0), 1.0, atol=1e-9)
    for bad in (np.ones((6, 3)), np.ones((5, 4)), np.ones((1, 5, 3))):
        with pytest.raises(InvalidParameterError, match=re.escape(str(bad.shape))):
            essential_5point(bad, bad)


# --------------------------------------------------------------------------------------------
# (6) pose recovery, speed (printed), OpenCV comparison (printed)
# --------------------------------------------------------------------------------------------
def test_pose_recovery_and_speed(capsys):
    rng = np.random.default_rng(500)
    B = 500
    R, t = general_motions(rng, B)
    x1, x2 = scene(rng, R, t, n=25)  # 5 for the minimal sample, 20 to choose the solution
    s1, s2 = np.ascontiguousarray(x1[:, :5]), np.ascontiguousarray(x2[:, :5])
    essential_5point_batch(s1, s2)  # warm-up
    best_dt = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        E, sample_of = essential_5point_batch(s1, s2)
        best_dt = min(best_dt, time.perf_counter() - t0)
    counts = np.bincount(sample_of, minlength=B)

    # Pose: the solution with the smallest largest Sampson distance over all 25 points, then
    # decompose_essential (cheirality) against the true (R, t).
    n_pose = 100
    rot_err, trans_err = [], []
    for b in range(n_pose):
        Eb = E[sample_of == b]
        k = int(np.argmin(sampson_distance(Eb, x1[b], x2[b]).max(axis=1)))
        R_est, t_est, front = decompose_essential(Eb[k], x1[b], x2[b])
        assert front.all()
        er, et = relative_pose_error(R_est, t_est, R[b], t[b])
        rot_err.append(er)
        trans_err.append(et)
    assert max(rot_err) < 1e-6 and max(trans_err) < 1e-6, (max(rot_err), max(trans_err))

    lines = [
        f"5-point batch, B = {B}: {best_dt / B * 1e6:.1f} us/sample, "
        f"{E.shape[0] / best_dt:,.0f} solutions/s, median {np.median(counts):.0f} real "
        f"solutions/sample; pose of {n_pose} samples: max rot {max(rot_err):.1e} deg, "
        f"max trans {max(trans_err):.1e} deg"
    ]
    cv2 = _try_cv2()
    if cv2 is not None:
        n_cv = 100
        K = np.eye(3)
        found = 0
        t0 = time.perf_counter()
        for b in range(n_cv):
            Ecv, _ = cv2.findEssentialMat(
                s1[b, :, :2], s2[b, :, :2], K, method=cv2.RANSAC, prob=0.999, threshold=1e-6
            )
            if Ecv is not None:
                Et = essential_from_pose(R[b], t[b])
                Ecv = Ecv.reshape(-1, 3, 3)
                Ecv = Ecv / np.linalg.norm(Ecv, axis=(1, 2), keepdims=True)
                d = np.minimum(
                    np.linalg.norm(Ecv - Et, axis=(1, 2)), np.linalg.norm(Ecv + Et, axis=(1, 2))
                )
                found += int(d.min() < 1e-6)
        dt_cv = (time.perf_counter() - t0) / n_cv
        lines.append(
            f"cv2.findEssentialMat (5 points, one call per sample): {dt_cv * 1e6:.1f} us/sample, "
            f"true E (to 1e-6) found in {found}/{n_cv}"
        )
    with capsys.disabled():
        print("\n" + "\n".join(lines))


def _try_cv2():
    try:
        import cv2
    except ImportError:  # optional comparison only
        return None
    return cv2
