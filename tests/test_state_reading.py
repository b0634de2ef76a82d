"""State from E_cv (docs/method.md section 8) and the initial reading from E_ct (section 7,
step 1)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from epihome.errors import InvalidParameterError, StateEstimationError
from epihome.perception.camera import camera_rotation
from epihome.robot.kinematics import wrap_angle
from epihome.state.essential import essential_between, essential_ct, essential_cv
from epihome.state.reading import (
    CvState,
    fix_sign_cheirality,
    initial_state_from_E_ct,
    read_cv,
    state_from_E_cv,
)

QUADRANTS = (np.pi / 4, 3 * np.pi / 4, -3 * np.pi / 4, -np.pi / 4)


def _angle_close(a, b, atol: float = 1e-9) -> bool:
    return bool(np.all(np.abs(wrap_angle(np.asarray(a) - np.asarray(b))) < atol))


def _centre(rho: float, psi: float) -> np.ndarray:
    return np.array([-rho * np.sin(psi), 0.0, rho * np.cos(psi)])


def _seen_by_both(
    rng: np.random.Generator, C_c: np.ndarray, phi: float, C_o: np.ndarray, n: int = 30
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """World points in front of the current camera (C_c, phi) and of a heading-0 camera at C_o.

    Returns (P, x_c, x_o) with normalized points, or None if fewer than n were found.
    """
    depth = rng.uniform(1.0, 25.0, 3000)
    X = np.column_stack([rng.uniform(-1.5, 1.5, (3000, 2)) * depth[:, None], depth])
    P = C_c + X @ camera_rotation(phi).T
    X_o = P - C_o
    ok = np.flatnonzero(X_o[:, 2] > 0.5)[:n]
    if ok.size < n:
        return None
    return P[ok], X[ok] / X[ok, 2:3], X_o[ok] / X_o[ok, 2:3]


def _check_state(s: CvState, rho: float, psi: float, phi: float, Y: float) -> None:
    assert np.isclose(s.rho_bar, rho / Y, rtol=1e-9, atol=1e-12)
    assert _angle_close(s.phi, phi)
    assert _angle_close(s.alpha, phi - psi)
    if rho / Y > 1e-7:
        assert _angle_close(s.psi, psi, atol=1e-7)
    np.testing.assert_allclose(s.E, essential_cv(rho / Y, phi - psi, phi, 1.0), atol=1e-9)


def test_exact_on_analytic_E_times_random_scale_and_sign_for_every_rule() -> None:
    rng = np.random.default_rng(0)
    n_cheirality = 0
    for _ in range(80):
        rho, psi = 10 ** rng.uniform(-1.3, 1.3), rng.uniform(-np.pi, np.pi)
        phi, Y = rng.uniform(-np.pi, np.pi), rng.uniform(0.3, 15.0)
        E_true = essential_cv(rho, phi - psi, phi, Y)
        k = rng.choice([-1.0, 1.0]) * 10 ** rng.uniform(-3, 3)
        E = k * E_true
        _check_state(state_from_E_cv(E), rho, psi, phi, Y)  # consistency
        s = state_from_E_cv(E, sign_hint=E_true)
        assert s.sign_rule == "hint" and s.sign == np.sign(k)
        _check_state(s, rho, psi, phi, Y)
        _check_state(state_from_E_cv(E, sign_hint=np.sign(k)), rho, psi, phi, Y)
        # continuity with a previous estimate of a slightly different pose (and other scale)
        prev = state_from_E_cv(
            essential_cv(rho * 1.01, phi - psi + 0.01, phi + 0.02, Y), sign_hint=1.0
        )
        s = state_from_E_cv(E, previous=prev)
        assert s.sign_rule == "continuity"
        _check_state(s, rho, psi, phi, Y)
        _check_state(state_from_E_cv(E, previous=prev.E), rho, psi, phi, Y)
        seen = _seen_by_both(rng, _centre(rho, psi), phi, np.array([0.0, Y, 0.0]))
        if seen is not None:
            _, x_c, x_v = seen
            s = state_from_E_cv(E, x_c=x_c, x_v=x_v)
            assert s.sign_rule == "cheirality" and s.votes.chosen == 30
            _check_state(s, rho, psi, phi, Y)
            n_cheirality += 1
    assert n_cheirality > 40


def test_wrong_sign_reads_pi_off_and_inconsistent() -> None:
    rho, psi, phi, Y = 2.0, 0.4, -1.1, 3.0
    E = essential_cv(rho, phi - psi, phi, Y) / Y
    rb, a, f, p = read_cv(-E)
    assert np.isclose(rb, rho / Y)
    assert _angle_close(f, phi + np.pi) and _angle_close(p, psi + np.pi)
    assert _angle_close(a, phi - psi + np.pi)
    assert _angle_close(a - (f - p), np.pi)  # the wrong reading is inconsistent by pi
    # -E_cv(rho, alpha, phi, Y) = E_cv(rho, alpha + pi, phi, -Y): same phi, Y negated
    np.testing.assert_allclose(
        -essential_cv(rho, phi - psi, phi, Y),
        essential_cv(rho, phi - psi + np.pi, phi, -Y),
        atol=1e-12,
    )


@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_continuous_through_phi_half_pi(direction: float) -> None:
    rng = np.random.default_rng(1)
    phis = direction * np.linspace(1.2, 1.95, 61)  # crosses |phi| = pi/2
    rho, psi, Y = 4.0, 0.3, 4.0
    prev = None
    read = []
    for phi in phis:
        E_true = essential_cv(rho, phi - psi, phi, Y)
        E = rng.choice([-1.0, 1.0]) * rng.uniform(0.1, 10) * E_true
        # the first estimate takes its sign from the known reference, then continuity
        s = state_from_E_cv(E, previous=prev, sign_hint=None if prev else E_true)
        prev = s
        read.append(s.phi)
    np.testing.assert_allclose(read, phis, atol=1e-12)
    assert np.max(np.abs(np.diff(read))) < 0.02
    # The E13 prior (|phi| < 90 deg) is wrong past pi/2: the test can tell.
    E = essential_cv(rho, phis[-1] - psi, phis[-1], Y)
    assert _angle_close(state_from_E_cv(E, sign_rule="e13").phi, phis[-1] + np.pi)


def test_psi_alpha_phi_branches_in_all_quadrants() -> None:
    rng = np.random.default_rng(2)
    for psi in QUADRANTS:
        for phi in QUADRANTS:
            rho, Y = 5.0, 2.0
            E = -3.0 * essential_cv(rho, phi - psi, phi, Y)
            for kw in ({}, {"sign_hint": -1.0}):
                s = state_from_E_cv(E, **kw)
                _check_state(s, rho, psi, phi, Y)
                assert -np.pi <= s.alpha < np.pi and -np.pi <= s.phi < np.pi
                assert -np.pi <= s.psi < np.pi
            seen = _seen_by_both(rng, _centre(rho, psi), phi, np.array([0.0, Y, 0.0]))
            if seen is not None:
                _check_state(state_from_E_cv(E, x_c=seen[1], x_v=seen[2]), rho, psi, phi, Y)


def test_alpha_star_pi_wraps_alpha_to_0_2pi() -> None:
    rng = np.random.default_rng(3)
    psi = rng.uniform(-np.pi, np.pi, 200)
    phi = rng.uniform(-np.pi, np.pi, 200)
    E = essential_cv(2.0, phi - psi, phi, 1.0)
    s0 = state_from_E_cv(E, sign_hint=1.0)
    spi = state_from_E_cv(E, sign_hint=1.0, alpha_star=np.pi)
    assert np.all((spi.alpha >= 0) & (spi.alpha < 2 * np.pi))
    assert np.all((s0.alpha >= -np.pi) & (s0.alpha < np.pi))
    np.testing.assert_allclose(spi.alpha, np.mod(phi - psi, 2 * np.pi), atol=1e-12)
    np.testing.assert_allclose(spi.phi, s0.phi)  # phi stays in [-pi, pi)
    assert spi.as_array().shape == (200, 3)


def test_batch_with_random_signs() -> None:
    rng = np.random.default_rng(4)
    n = 50
    rho, psi = rng.uniform(0.5, 10, n), rng.uniform(-np.pi, np.pi, n)
    phi, Y = rng.uniform(-np.pi, np.pi, n), rng.uniform(0.5, 5, n)
    sign = rng.choice([-1.0, 1.0], n)
    E = (sign * rng.uniform(0.1, 10, n))[:, None, None] * essential_cv(rho, phi - psi, phi, Y)
    s = state_from_E_cv(E)
    assert s.sign_rule == "consistency"
    np.testing.assert_array_equal(s.sign, sign)
    np.testing.assert_allclose(s.rho_bar, rho / Y, rtol=1e-12)
    assert _angle_close(s.phi, phi) and _angle_close(s.psi, psi)
    s = state_from_E_cv(E, sign_hint=sign)
    assert _angle_close(s.alpha, phi - psi)


def test_no_vertical_baseline_raises() -> None:
    with pytest.raises(StateEstimationError, match="E11 = E13 = 0"):
        state_from_E_cv(essential_ct(3.0, 0.2, 0.4))
    with pytest.raises(StateEstimationError, match="NaN"):
        state_from_E_cv(np.full((3, 3), np.nan))


def test_cheirality_near_the_target_where_consistency_is_blind() -> None:
    """rho -> 0: E21, E23, E12, E32 are noise; cheirality still fixes the sign of E."""
    rng = np.random.default_rng(5)
    Y = 8.0
    wrong_without_points = 0
    for _ in range(40):
        rho, psi = 1e-4, rng.uniform(-np.pi, np.pi)
        phi = rng.uniform(-2.5, 2.5)
        E = essential_cv(rho, phi - psi, phi, Y)
        E[[0, 1, 2, 1], [1, 0, 1, 2]] += rng.normal(0, 1e-2, 4)  # noise on the rho entries
        E *= rng.choice([-1.0, 1.0])
        seen = _seen_by_both(rng, _centre(rho, psi), phi, np.array([0.0, Y, 0.0]))
        assert seen is not None
        s = state_from_E_cv(E, x_c=seen[1], x_v=seen[2])
        assert _angle_close(s.phi, phi, atol=1e-6)
        assert s.votes.chosen == 30 and s.votes.runner_up < 30
        if not _angle_close(state_from_E_cv(E).phi, phi, atol=1e-3):
            wrong_without_points += 1
    assert wrong_without_points > 0  # the no-information rule is not enough here


def test_cheirality_rejects_a_virtual_camera_below_the_plane() -> None:
    rng = np.random.default_rng(6)
    rho, psi, phi, Y = 3.0, 2.8, 0.2, 2.0
    C_v = np.array([0.0, -Y, 0.0])
    E = essential_between(_centre(rho, psi), phi, C_v, 0.0)
    _, x_c, x_v = _seen_by_both(rng, _centre(rho, psi), phi, C_v)
    with pytest.raises(StateEstimationError, match="below"):
        state_from_E_cv(E, x_c=x_c, x_v=x_v)


def test_sign_rule_arguments() -> None:
    E = essential_cv(1.0, 0.3, 0.2, 1.0)
    with pytest.raises(InvalidParameterError, match="sign_rule"):
        state_from_E_cv(E, sign_rule="vote")  # type: ignore[arg-type]
    with pytest.raises(InvalidParameterError, match="x_c and x_v"):
        state_from_E_cv(E, sign_rule="cheirality")
    with pytest.raises(InvalidParameterError, match="previous"):
        state_from_E_cv(E, sign_rule="continuity")
    with pytest.raises(InvalidParameterError, match="sign_hint"):
        state_from_E_cv(E, sign_hint=0.5)
    with pytest.raises(InvalidParameterError, match="single"):
        state_from_E_cv(np.stack([E, E]), x_c=np.zeros((3, 2)), x_v=np.zeros((3, 2)))


# ------------------------------------------------------------------------------- E_ct reading
def test_initial_reading_all_quadrants_random_sign_resolved_by_cheirality() -> None:
    rng = np.random.default_rng(7)
    for psi in QUADRANTS:
        for phi in np.linspace(-3.0, 3.0, 7):
            rho = rng.uniform(1.0, 12.0)
            seen = _seen_by_both(rng, _centre(rho, psi), phi, np.zeros(3))
            if seen is None:
                continue
            _, x_c, x_t = seen
            sign = rng.choice([-1.0, 1.0])
            E = sign * rng.uniform(0.01, 100) * essential_ct(rho, phi - psi, phi)
            ct = initial_state_from_E_ct(E, x_c, x_t)
            assert ct.sign_rule == "cheirality" and ct.sign == sign
            assert _angle_close(ct.psi0, psi) and _angle_close(ct.phi0, phi)
            assert _angle_close(ct.alpha0, phi - psi)
            assert -np.pi <= ct.alpha0 < np.pi
            assert ct.votes.chosen == 30 and ct.votes.runner_up < 15
            np.testing.assert_allclose(ct.E, essential_ct(1.0, phi - psi, phi), atol=1e-12)
            ctpi = initial_state_from_E_ct(E, x_c, x_t, alpha_star=np.pi)
            assert 0 <= ctpi.alpha0 < 2 * np.pi and _angle_close(ctpi.alpha0, phi - psi)


def test_E_ct_sign_flip_is_the_psi_ambiguity() -> None:
    """-E_ct reads (psi + pi, alpha + pi, phi): consistent, so only cheirality/prior decide."""
    rho, psi, phi = 6.0, -2.5, 0.6
    E = essential_ct(rho, phi - psi, phi)
    np.testing.assert_allclose(-E, essential_ct(rho, phi - psi + np.pi, phi), atol=1e-12)
    a = initial_state_from_E_ct(E, behind_target=True)
    b = initial_state_from_E_ct(-E, behind_target=True)
    assert a.sign_rule == "prior" and np.cos(psi) < 0
    for s in (a, b):
        assert _angle_close(s.psi0, psi) and _angle_close(s.phi0, phi)
    # docs/method.md section 7: tan phi0 = (E21 E32 - E12 E23) / (E12 E21 + E23 E32), for
    # either sign of E
    for M in (E, -E):
        num = M[1, 0] * M[2, 1] - M[0, 1] * M[1, 2]
        den = M[0, 1] * M[1, 0] + M[1, 2] * M[2, 1]
        assert np.isclose(num / den, np.tan(phi))
        assert _angle_close(np.arctan2(-num, -den), phi)  # sign-free quadrant
    wrong = initial_state_from_E_ct(E, behind_target=False)
    assert _angle_close(wrong.psi0, psi + np.pi) and _angle_close(wrong.alpha0, phi - psi + np.pi)
    assert _angle_close(wrong.phi0, phi)


def test_initial_reading_errors() -> None:
    E = essential_ct(2.0, 0.3, 0.1)
    with pytest.raises(InvalidParameterError, match="ambiguous"):
        initial_state_from_E_ct(E)
    with pytest.raises(StateEstimationError, match="no baseline"):
        initial_state_from_E_ct(essential_cv(0.0, 0.0, 0.3, 1.0), behind_target=True)
    with pytest.raises(StateEstimationError, match="abeam"):
        initial_state_from_E_ct(essential_ct(2.0, np.pi / 2 - 0.3, -0.3), behind_target=True)


def test_fix_sign_cheirality_on_E_ct() -> None:
    rng = np.random.default_rng(8)
    rho, psi, phi = 7.0, 2.6, 0.5
    _, x_c, x_t = _seen_by_both(rng, _centre(rho, psi), phi, np.zeros(3))
    E = essential_ct(rho, phi - psi, phi)
    sigma, R, t, votes = fix_sign_cheirality(-2.0 * E, x_c, x_t)
    assert sigma == -1.0 and votes.chosen == 30
    np.testing.assert_allclose(R, camera_rotation(phi), atol=1e-12)
    np.testing.assert_allclose(t, _centre(rho, psi) / rho, atol=1e-12)


# ------------------------------------------------------------------------------- properties
poses = st.tuples(
    st.floats(1e-2, 15.0),  # rho (m)
    st.floats(-np.pi, np.pi),  # psi
    st.floats(-0.9, 0.9),  # heading offset from the cloud direction (rad)
    st.floats(0.3, 15.0),  # Y (m)
    st.floats(-3.0, 3.0),  # log10 scale
    st.sampled_from([-1.0, 1.0]),  # sign
    st.integers(0, 2**31 - 1),  # seed of the point cloud
)


def _pose_toward_cloud(rho: float, psi: float, offset: float) -> tuple[np.ndarray, float]:
    C = _centre(rho, psi)
    d = np.array([0.0, 0.0, 9.0]) - C
    return C, float(wrap_angle(np.arctan2(-d[0], d[2]) + offset))


@settings(max_examples=100, deadline=None)
@given(poses)
def test_property_state_from_E_cv(args: tuple) -> None:
    rho, psi, offset, Y, log_k, sign, seed = args
    C, phi = _pose_toward_cloud(rho, psi, offset)
    E = sign * 10**log_k * essential_cv(rho, phi - psi, phi, Y)
    rng = np.random.default_rng(seed)
    seen = _seen_by_both(rng, C, phi, np.array([0.0, Y, 0.0]), n=12)
    assume(seen is not None)
    s = state_from_E_cv(E, x_c=seen[1], x_v=seen[2])
    _check_state(s, rho, psi, phi, Y)
    assert s.sign == sign
    if rho / Y > 1e-2:
        _check_state(state_from_E_cv(E), rho, psi, phi, Y)


@settings(max_examples=100, deadline=None)
@given(poses)
def test_property_initial_state_from_E_ct(args: tuple) -> None:
    rho, psi, offset, _, log_k, sign, seed = args
    C, phi = _pose_toward_cloud(rho, psi, offset)
    E = sign * 10**log_k * essential_ct(rho, phi - psi, phi)
    seen = _seen_by_both(np.random.default_rng(seed), C, phi, np.zeros(3), n=12)
    assume(seen is not None)
    ct = initial_state_from_E_ct(E, seen[1], seen[2])
    assert ct.sign == sign
    assert _angle_close(ct.psi0, psi) and _angle_close(ct.phi0, phi, atol=1e-8)
    assert _angle_close(ct.alpha0, phi - psi, atol=1e-8)
