"""Stability certificates (docs/method.md section 4), checked against independently built
numbers."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.linalg import solve_continuous_lyapunov

from epihome.control.law import Gains
from epihome.control.stability import (
    RHO0_GOVERNING,
    certify,
    characteristic_roots,
    lambda_max_closed_form,
    linearization,
    lyapunov_P_closed_form,
    lyapunov_P_numeric,
    rho0_interval,
)
from epihome.errors import InvalidParameterError
from epihome.io import to_jsonable

REF = Gains(0.03, 0.1, 0.2)
VIOLATING = Gains(0.03, 0.2, 0.2)  # k_alpha - k_phi - k_rho = -0.03
LOCAL_ONLY = Gains(0.1, 0.1, 0.3)  # c = 0.1 > 0 but k_rho is large: global fails


def closed_loop(state, g: Gains):
    """Closed-loop polar dynamics of docs/method.md section 2 (alpha* = 0), written out here."""
    rho, alpha, phi = state
    return np.array(
        [
            -g.k_rho * rho * math.cos(alpha) ** 2,
            g.k_rho * math.sin(alpha) * math.cos(alpha) - g.k_alpha * alpha + g.k_phi * phi,
            -g.k_alpha * alpha + g.k_phi * phi,
        ]
    )


def numerical_jacobian(g: Gains, eps=1e-6):
    J = np.zeros((3, 3))
    for j in range(3):
        d = np.zeros(3)
        d[j] = eps
        J[:, j] = (closed_loop(d, g) - closed_loop(-d, g)) / (2 * eps)
    return J


def random_stable_gains(rng, n):
    out = []
    while len(out) < n:
        kr, kp, ka = rng.uniform(0.005, 2.0, 3)
        if ka - kp - kr > 1e-3:
            out.append(Gains(kr, kp, ka))
    return out


def scaled_lhs(g: Gains, lam: float, rho0: float | None) -> float:
    n0 = ((3 * math.pi + 2) / (3 * math.pi - 2)) ** 2
    if rho0 is not None:
        n0 = max(n0, (1 - 1 / rho0) ** 2)
    return 2 * g.k_rho**2 * n0 * lam


GAIN_CASES = [REF, VIOLATING, LOCAL_ONLY, Gains(1.0, 0.5, 3.0), Gains(0.01, 0.02, 0.05)]


@pytest.mark.parametrize("g", GAIN_CASES)
def test_linearization_is_jacobian_of_closed_loop(g):
    np.testing.assert_allclose(linearization(g), numerical_jacobian(g), atol=1e-8)


def test_closed_loop_here_is_the_law_through_polar_rates():
    """The helper above really is the law fed through the polar kinematics (rho > 0)."""
    from epihome.control.law import PolarLaw
    from epihome.robot.kinematics import polar_rates

    rng = np.random.default_rng(0)
    law = PolarLaw(REF)
    for _ in range(20):
        s = np.array([rng.uniform(0.1, 5), rng.uniform(-3, 3), rng.uniform(-3, 3)])
        v, w = law(*s)
        np.testing.assert_allclose(polar_rates(s, v, w), closed_loop(s, REF), atol=1e-14)


@pytest.mark.parametrize("g", GAIN_CASES)
def test_eigenvalues_match_characteristic_roots(g):
    roots = characteristic_roots(g)
    eig = np.linalg.eigvals(linearization(g))
    key = lambda z: (round(z.real, 9), round(z.imag, 9))  # noqa: E731
    np.testing.assert_allclose(sorted(roots, key=key), sorted(eig, key=key), atol=1e-10)
    # Each root satisfies (l + k_rho)(l^2 + c l + k_rho k_phi) = 0.
    c = g.k_alpha - g.k_phi - g.k_rho
    for lam in roots:
        assert abs((lam + g.k_rho) * (lam**2 + c * lam + g.k_rho * g.k_phi)) < 1e-12
    assert np.all(np.diff(roots.real) >= 0)  # sorted by real part


def test_local_certificate_iff_hurwitz():
    rng = np.random.default_rng(1)
    for _ in range(200):
        g = Gains(*rng.uniform(0.01, 1.0, 3))
        hurwitz = bool(np.all(np.linalg.eigvals(linearization(g)).real < 0))
        rep = certify(g)
        assert rep.local.holds == hurwitz
        assert rep.local.margin == pytest.approx(g.k_alpha - g.k_phi - g.k_rho)


def test_closed_form_P_equals_scipy_and_solves_lyapunov():
    rng = np.random.default_rng(2)
    for g in [REF, LOCAL_ONLY, *random_stable_gains(rng, 30)]:
        A = linearization(g)
        P = lyapunov_P_closed_form(g)
        P_scipy = solve_continuous_lyapunov(A.T, -np.eye(3))
        scale = np.abs(P_scipy).max()
        np.testing.assert_allclose(P, P_scipy, rtol=1e-9, atol=1e-12 * scale)
        np.testing.assert_allclose(lyapunov_P_numeric(g), P_scipy, rtol=1e-12, atol=1e-14 * scale)
        np.testing.assert_allclose(A.T @ P + P @ A, -np.eye(3), atol=1e-9 * max(1.0, scale))
        np.testing.assert_allclose(P, P.T, atol=0)
        assert np.all(np.linalg.eigvalsh(P) > 0)  # positive definite


def test_lambda_max_closed_form_equals_eigvalsh():
    rng = np.random.default_rng(3)
    for g in [REF, LOCAL_ONLY, *random_stable_gains(rng, 30)]:
        P_scipy = solve_continuous_lyapunov(linearization(g).T, -np.eye(3))
        lam_num = float(np.linalg.eigvalsh(P_scipy).max())
        assert lambda_max_closed_form(g) == pytest.approx(lam_num, rel=1e-9)


def test_P_closed_form_refuses_non_hurwitz():
    with pytest.raises(InvalidParameterError, match="k_alpha - k_phi - k_rho"):
        lyapunov_P_closed_form(VIOLATING)


def test_reference_gains_certificates_hold_with_independent_margins():
    rep = certify(REF)
    # lambda_max by hand: c = 0.07, N1 = 0.07^2 + 0.3^2 = 0.0949,
    # (N1 + sqrt(N1 (N1 - 0.012))) / (4 * 0.003 * 0.07) = 218.568...
    lam_hand = (0.0949 + math.sqrt(0.0949 * 0.0829)) / 0.00084
    assert lam_hand == pytest.approx(218.568, rel=1e-5)
    lam_eig = float(np.linalg.eigvalsh(lyapunov_P_numeric(REF)).max())
    assert rep.lambda_max_P == pytest.approx(lam_eig, rel=1e-10)
    assert rep.lambda_max_P == pytest.approx(lam_hand, rel=1e-12)

    assert rep.local.holds and rep.local.margin == pytest.approx(0.07)
    glob = 1 - 2 * 0.03**2 * (1 + 2 / (3 * math.pi)) ** 2 * lam_eig
    assert rep.global_.holds and rep.global_.margin == pytest.approx(glob, rel=1e-10)
    # The long form printed in docs/method.md section 4 gives the same left side.
    n1, c = 0.0949, 0.07
    factor = (1 + 2 / (3 * math.pi)) ** 2
    long_form = 0.03 * factor * (n1 + math.sqrt(n1 * (n1 - 4 * 0.003))) / (2 * 0.1 * c)
    assert rep.global_.margin == pytest.approx(1 - long_form, rel=1e-10)
    assert glob == pytest.approx(0.42189, abs=1e-5)
    scaled = 1 - scaled_lhs(REF, lam_eig, None)
    assert rep.scaled.holds and rep.scaled.margin == pytest.approx(scaled, rel=1e-10)
    assert scaled == pytest.approx(0.068489, abs=1e-6)
    assert rep.notes == []


def test_violating_gains_reported_not_raised():
    rep = certify(VIOLATING)
    assert not rep.local.holds
    assert rep.local.margin == pytest.approx(-0.03)
    assert not rep.global_.holds and not rep.scaled.holds
    assert math.isnan(rep.global_.margin) and math.isnan(rep.scaled.margin)
    assert rep.P is None and rep.lambda_max_P is None and rep.rho0_interval is None
    assert any("not proven unstable" in n.lower() for n in rep.notes)
    assert np.any(rep.eigenvalues.real > 0)  # indeed unstable linearization here
    d = rep.as_dict()
    assert d["global"]["margin"] is None and d["P"] is None


def test_local_holds_but_global_not_certified():
    g = LOCAL_ONLY
    rep = certify(g)
    lam = float(np.linalg.eigvalsh(lyapunov_P_numeric(g)).max())
    lhs = 2 * g.k_rho**2 * (1 + 2 / (3 * math.pi)) ** 2 * lam
    assert lhs > 1  # independently: the global condition fails
    assert rep.local.holds
    assert not rep.global_.holds
    assert rep.global_.margin == pytest.approx(1 - lhs, rel=1e-10)
    assert not rep.scaled.holds
    assert rep.rho0_interval is None
    assert any("global asymptotic: not certified" in n for n in rep.notes)


def test_rho0_interval_edges():
    g = REF
    lam = float(np.linalg.eigvalsh(lyapunov_P_numeric(g)).max())
    interval = rho0_interval(g)
    assert interval is not None
    lo, hi = interval
    # (1 - 1/rho0)^2 < B = 1 / (2 k_rho^2 lambda_max)  <=>  rho0 > 1 / (1 + sqrt B).
    B = 1 / (2 * g.k_rho**2 * lam)
    assert lo == pytest.approx(1 / (1 + math.sqrt(B)), rel=1e-10)
    assert lo == pytest.approx(0.38546, abs=1e-4)
    assert hi == math.inf  # sqrt(B) >= 1: no upper end
    assert lo < RHO0_GOVERNING
    # Margin evaluated independently at rho0 just inside / outside the interval.
    for rho0 in (lo * 1.001, 0.39, RHO0_GOVERNING, 0.5, 1.0, 3.0, 1e6):
        assert 1 - scaled_lhs(g, lam, rho0) > 0
        rep = certify(g, rho0=rho0)
        assert rep.scaled.holds
        assert rep.scaled.margin == pytest.approx(1 - scaled_lhs(g, lam, rho0), rel=1e-9)
    for rho0 in (lo * 0.999, 0.3, 0.1):
        assert 1 - scaled_lhs(g, lam, rho0) < 0
        rep = certify(g, rho0=rho0)
        assert not rep.scaled.holds
        assert rep.scaled.margin == pytest.approx(1 - scaled_lhs(g, lam, rho0), rel=1e-9)
    # At the lower end the margin is zero.
    assert certify(g, rho0=lo).scaled.margin == pytest.approx(0.0, abs=1e-9)
    # Above the governing rho0 the margin does not depend on rho0.
    assert certify(g, rho0=0.6).scaled.margin == pytest.approx(certify(g).scaled.margin)


def test_rho0_interval_upper_end_is_unbounded():
    """The interval exists only if B > ((3 pi + 2)/(3 pi - 2))^2, so sqrt(B) > 1.54 > 1 and
    its upper end 1/(1 - sqrt B) never applies: check on random gains."""
    rng = np.random.default_rng(4)
    seen = 0
    for g in random_stable_gains(rng, 300):
        iv = rho0_interval(g)
        if iv is None:
            assert not certify(g).scaled.holds
            continue
        seen += 1
        assert iv[1] == math.inf
        assert certify(g).scaled.holds
    assert seen > 0


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_certify_bad_rho0_raises(bad):
    with pytest.raises(InvalidParameterError, match="rho0"):
        certify(REF, rho0=bad)


def test_as_dict_json_keys():
    d = certify(REF).as_dict()
    for key in ("local", "global", "scaled", "lambda_max_P", "P", "eigenvalues", "rho0_interval"):
        assert key in d
    for key in ("local", "global", "scaled"):
        assert set(d[key]) >= {"holds", "margin", "condition"}
        assert d[key]["holds"] is True
        assert isinstance(d[key]["margin"], float)
    assert d["gains"] == {"k_rho": 0.03, "k_phi": 0.1, "k_alpha": 0.2}
    np.testing.assert_allclose(np.array(d["P"]), lyapunov_P_numeric(REF), rtol=1e-9)
    assert len(d["eigenvalues"]) == 3 and all(set(e) == {"re", "im"} for e in d["eigenvalues"])
    lo, hi = d["rho0_interval"]
    assert lo == pytest.approx(0.38546, abs=1e-4) and hi is None  # inf -> null
    text = json.dumps(to_jsonable(d), allow_nan=False)  # valid JSON, no NaN/Infinity
    assert json.loads(text)["lambda_max_P"] == pytest.approx(218.568, rel=1e-5)
    json.dumps(to_jsonable(certify(VIOLATING).as_dict()), allow_nan=False)


def test_the_papers_left_sides_and_rho0_bound_at_the_reference_gains():
    """The paper prints lambda_max(P) = 218.5, the left sides 0.58 of (57) and 0.93 of (58),
    and rho0 >= 0.3939; certify gives them (issue #14)."""

    from epihome.control.stability import RHO0_FIRST_TERM

    rep = certify(Gains(0.03, 0.1, 0.2))
    assert rep.lambda_max_P == pytest.approx(218.5, abs=0.1)
    assert rep.global_.left_side == pytest.approx(0.58, abs=0.005)
    assert rep.scaled.left_side == pytest.approx(0.93, abs=0.005)
    # independent: 2 k_rho^2 (1 + 2/(3 pi))^2 lambda_max(P)
    lam = rep.lambda_max_P
    assert rep.global_.left_side == pytest.approx(2 * 0.03**2 * (1 + 2 / (3 * math.pi)) ** 2 * lam)
    assert RHO0_FIRST_TERM == pytest.approx(0.3939, abs=5e-5)
    assert rep.as_dict()["scaled"]["left_side"] == pytest.approx(rep.scaled.left_side)
    # the certificate itself holds further down than where the first term governs
    assert rep.rho0_interval[0] < RHO0_FIRST_TERM
