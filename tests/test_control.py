"""The polar law, the alpha* rule, saturation and gain validation (docs/method.md sections 2-3)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from epihome.control.law import Gains, PolarLaw, Saturation, alpha_interval, choose_alpha_star
from epihome.errors import InvalidParameterError
from epihome.robot.kinematics import polar_rates

TWO_PI = 2.0 * math.pi
REF = (0.03, 0.1, 0.2)  # k_rho, k_phi, k_alpha


# --------------------------------------------------------------------------------------------
# law values
# --------------------------------------------------------------------------------------------


def test_reference_gains():
    g = Gains.reference()
    assert (g.k_rho, g.k_phi, g.k_alpha) == REF
    assert Gains() == g


@pytest.mark.parametrize(
    "rho, alpha, phi",
    [(2.0, 0.3, -0.4), (5.0, -2.0, 1.0), (0.0, 1.0, 0.5), (1.0, math.pi / 2, 0.0)],
)
def test_law_hand_values_alpha_star_zero(rho, alpha, phi):
    v, omega = PolarLaw()(rho, alpha, phi)
    assert float(v) == pytest.approx(-0.03 * rho * math.cos(alpha), abs=1e-15)
    assert float(omega) == pytest.approx(-0.2 * alpha + 0.1 * phi, abs=1e-15)


def test_law_hand_values_custom_gains():
    law = PolarLaw(Gains(k_rho=0.5, k_phi=0.25, k_alpha=2.0))
    v, omega = law(4.0, 0.5, -1.0)
    assert float(v) == pytest.approx(-0.5 * 4.0 * math.cos(0.5))
    assert float(omega) == pytest.approx(-2.0 * 0.5 + 0.25 * -1.0)
    # alpha* = pi, alpha = 3.5 rad (in [0, 2 pi)): error 3.5 - pi.
    v, omega = law(4.0, 3.5, 0.2, alpha_star=math.pi)
    assert float(v) == pytest.approx(-0.5 * 4.0 * math.cos(3.5))
    assert float(omega) == pytest.approx(-2.0 * (3.5 - math.pi) + 0.25 * 0.2)


def test_law_batch_matches_scalar_calls():
    rng = np.random.default_rng(0)
    n = 50
    rho = rng.uniform(0, 10, n)
    alpha = rng.uniform(-math.pi, math.pi, n)
    phi = rng.uniform(-math.pi, math.pi, n)
    astar = rng.choice([0.0, math.pi], n)
    alpha = np.where(astar > 0, np.mod(alpha, TWO_PI), alpha)
    law = PolarLaw()
    v, w = law(rho, alpha, phi, astar)
    assert v.shape == w.shape == (n,)
    for i in range(n):
        vi, wi = law(rho[i], alpha[i], phi[i], astar[i])
        assert float(vi) == pytest.approx(v[i], abs=1e-15)
        assert float(wi) == pytest.approx(w[i], abs=1e-15)


def test_from_pose_terms_equals_polar_form():
    rng = np.random.default_rng(1)
    rho = rng.uniform(0, 10, 20)
    alpha = rng.uniform(-math.pi, math.pi, 20)
    phi = rng.uniform(-math.pi, math.pi, 20)
    law = PolarLaw(saturation=Saturation.p3dx())
    v1, w1 = law(rho, alpha, phi)
    v2, w2 = law.from_pose_terms(rho * np.cos(alpha), alpha, phi)
    np.testing.assert_allclose(v1, v2, atol=1e-15)
    np.testing.assert_allclose(w1, w2, atol=1e-15)


# --------------------------------------------------------------------------------------------
# alpha* rule
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "psi0, expected",
    [
        (0.0, 0.0),
        (1.0, 0.0),
        (-1.0, 0.0),
        (math.pi / 2, 0.0),  # boundary: |psi0| <= pi/2 -> 0
        (-math.pi / 2, 0.0),
        (math.pi / 2 + 1e-6, math.pi),
        (-math.pi / 2 - 1e-6, math.pi),
        (3.0, math.pi),
        (-math.pi, math.pi),
        (TWO_PI - 0.1, 0.0),  # unwrapped input: psi0 = -0.1
        (TWO_PI + 3.0, math.pi),
    ],
)
def test_alpha_star_rule(psi0, expected):
    assert float(choose_alpha_star(psi0)) == expected
    assert float(choose_alpha_star(psi0, "auto")) == expected


def test_alpha_star_rule_batch():
    psi0 = np.array([0.0, 2.0, -2.0, 0.5, -math.pi / 2])
    np.testing.assert_array_equal(choose_alpha_star(psi0), [0.0, math.pi, math.pi, 0.0, 0.0])


@pytest.mark.parametrize("choice", ["0", "zero", 0, 0.0, " 0 "])
def test_alpha_star_forced_zero(choice):
    np.testing.assert_array_equal(choose_alpha_star(np.array([0.0, 3.0]), choice), [0.0, 0.0])


@pytest.mark.parametrize("choice", ["pi", "PI", math.pi, np.pi])
def test_alpha_star_forced_pi(choice):
    np.testing.assert_array_equal(
        choose_alpha_star(np.array([0.0, 3.0]), choice), [math.pi, math.pi]
    )


@pytest.mark.parametrize("choice", ["half", "", "2pi", 1.0, -math.pi / 2, 2.0])
def test_alpha_star_bad_choice_raises(choice):
    with pytest.raises(InvalidParameterError, match="alpha_star"):
        choose_alpha_star(0.0, choice)


def test_alpha_interval():
    assert alpha_interval(0.0) == (-math.pi, math.pi)
    assert alpha_interval(math.pi) == (0.0, TWO_PI)


def test_law_with_alpha_star_pi_is_the_law_in_alpha_error():
    """Closed loop in e = alpha - alpha*: identical for both choices (docs/method.md section 3)."""
    rng = np.random.default_rng(2)
    n = 200
    rho = rng.uniform(0.1, 10.0, n)
    e = rng.uniform(-math.pi, math.pi, n)  # alpha error, [-pi, pi)
    phi = rng.uniform(-math.pi, math.pi, n)
    law = PolarLaw()
    v0, w0 = law(rho, e, phi, 0.0)  # alpha* = 0, alpha = e
    alpha_pi = e + math.pi  # alpha* = pi, alpha in [0, 2 pi)
    assert np.all((alpha_pi >= 0) & (alpha_pi < TWO_PI))
    v1, w1 = law(rho, alpha_pi, phi, math.pi)
    np.testing.assert_allclose(w1, w0, atol=1e-14)  # same turn command
    np.testing.assert_allclose(v1, -v0, atol=1e-14)  # drives the other way (cos(e + pi))
    # Closed-loop rates (rhodot, edot, phidot) are the same.
    r0 = polar_rates(np.column_stack([rho, e, phi]), v0, w0)
    r1 = polar_rates(np.column_stack([rho, alpha_pi, phi]), v1, w1)
    np.testing.assert_allclose(r1, r0, atol=1e-13)
    # ...and equal to the closed loop of docs/method.md section 2.
    k_rho, k_phi, k_alpha = REF
    expected = np.column_stack(
        [
            -k_rho * rho * np.cos(e) ** 2,
            k_rho * np.sin(e) * np.cos(e) - k_alpha * e + k_phi * phi,
            -k_alpha * e + k_phi * phi,
        ]
    )
    np.testing.assert_allclose(r0, expected, atol=1e-13)


def test_law_wraps_alpha_error():
    """alpha and alpha + 2 pi k give the same command (the error is wrapped to [-pi, pi))."""
    law = PolarLaw()
    for astar, alpha in [(0.0, 0.4), (0.0, -3.0), (math.pi, 0.2), (math.pi, 6.0)]:
        ref = law(2.0, alpha, 0.3, astar)
        for k in (-2, -1, 1, 3):
            got = law(2.0, alpha + k * TWO_PI, 0.3, astar)
            assert float(got[0]) == pytest.approx(float(ref[0]), abs=1e-12)
            assert float(got[1]) == pytest.approx(float(ref[1]), abs=1e-12)
    # alpha* = pi with alpha = 0.2 (in [0, 2 pi)): error 0.2 - pi, not 0.2 + pi.
    _, w = law(2.0, 0.2, 0.0, math.pi)
    assert float(w) == pytest.approx(-0.2 * (0.2 - math.pi))


# --------------------------------------------------------------------------------------------
# saturation
# --------------------------------------------------------------------------------------------


def test_saturation_off_by_default():
    assert PolarLaw().saturation is None
    v, w = PolarLaw()(1000.0, 0.0, 3.0)  # huge rho: no limit
    assert float(v) == pytest.approx(-30.0)
    s = Saturation()
    assert s.v_max == math.inf and s.omega_max == math.inf
    vv = np.array([-100.0, 0.0, 5.0])
    ww = np.array([50.0, -7.0, 0.0])
    a, b = s.apply(vv, ww)
    np.testing.assert_array_equal(a, vv)
    np.testing.assert_array_equal(b, ww)


def test_p3dx_preset():
    s = Saturation.p3dx()
    assert s.v_max == 0.75
    assert s.omega_max == pytest.approx(math.radians(100.0))


def test_saturation_keeps_curvature_and_limits():
    rng = np.random.default_rng(3)
    s = Saturation(v_max=0.5, omega_max=0.8)
    v = rng.uniform(-3, 3, 1000)
    w = rng.uniform(-3, 3, 1000)
    vs, ws = s.apply(v, w)
    assert np.all(np.abs(vs) <= 0.5 + 1e-15)
    assert np.all(np.abs(ws) <= 0.8 + 1e-15)
    np.testing.assert_allclose(ws * v, vs * w, atol=1e-12)  # omega / v unchanged
    assert np.all(np.sign(vs) == np.sign(v)) and np.all(np.sign(ws) == np.sign(w))
    # Independent scale: the largest factor that respects both limits, at most 1.
    scale = np.minimum.reduce([np.ones_like(v), 0.5 / np.abs(v), 0.8 / np.abs(w)])
    np.testing.assert_allclose(vs, scale * v, rtol=1e-14)
    np.testing.assert_allclose(ws, scale * w, rtol=1e-14)
    # The binding limit is reached exactly.
    hit = np.isclose(np.abs(vs), 0.5) | np.isclose(np.abs(ws), 0.8) | (scale == 1.0)
    assert hit.all()


def test_saturation_inside_limits_and_zero_commands():
    s = Saturation(v_max=0.5, omega_max=0.8)
    vs, ws = s.apply(np.array([0.1, 0.0, 0.0, 0.0]), np.array([-0.2, 0.0, 2.0, -0.4]))
    np.testing.assert_allclose(vs, [0.1, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(ws, [-0.2, 0.0, 0.8, -0.4])
    vs, ws = s.apply(np.array([-2.0]), np.array([0.0]))
    np.testing.assert_allclose(vs, [-0.5])
    np.testing.assert_allclose(ws, [0.0])


def test_law_applies_saturation():
    law = PolarLaw(saturation=Saturation(v_max=0.2, omega_max=0.1))
    raw_v, raw_w = PolarLaw()(20.0, 0.1, 1.0)  # v = -0.597, omega = 0.08
    v, w = law(20.0, 0.1, 1.0)
    scale = min(1.0, 0.2 / abs(float(raw_v)), 0.1 / abs(float(raw_w)))
    assert scale < 1.0
    assert float(v) == pytest.approx(scale * float(raw_v))
    assert float(w) == pytest.approx(scale * float(raw_w))


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan")])
@pytest.mark.parametrize("name", ["v_max", "omega_max"])
def test_saturation_bad_limits_raise(name, bad):
    with pytest.raises(InvalidParameterError, match=name):
        Saturation(**{name: bad})


# --------------------------------------------------------------------------------------------
# gain validation
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["k_rho", "k_phi", "k_alpha"])
@pytest.mark.parametrize(
    "bad", [0, 0.0, -0.1, float("nan"), float("inf"), -float("inf"), "0.1", None, np.nan]
)
def test_invalid_gains_raise_with_name(name, bad):
    kwargs = dict(zip(("k_rho", "k_phi", "k_alpha"), REF, strict=True))
    kwargs[name] = bad
    with pytest.raises(InvalidParameterError, match=name):
        Gains(**kwargs)


def test_valid_gains_are_floats():
    g = Gains(1, np.float32(0.5), np.int64(2))
    assert (g.k_rho, g.k_phi, g.k_alpha) == (1.0, 0.5, 2.0)
    assert all(type(x) is float for x in (g.k_rho, g.k_phi, g.k_alpha))
