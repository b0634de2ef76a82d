"""Scale observers (docs/method.md section 9) against runs with a known scale."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from epihome.control import PolarLaw, choose_alpha_star
from epihome.errors import InvalidParameterError
from epihome.observer import IntegralScaleEstimator, NoObserver, PaperObserver, make_observer
from epihome.perception.scene import reference_scene
from epihome.pipeline.homing import HomingConfig
from epihome.robot import bearing, cartesian_to_polar, integrate_exact
from epihome.sim.truth import SimConfig
from epihome.sim.vision import simulate_vision


def _closed_loop(observer, start_deg, seconds=120.0, noise=0.0, seed=0):
    """The law on rho_hat with exact scaled measurements rho / Y (Y = rho0), optional noise
    on (rho_bar, psi): returns true rho and rho_hat over time."""
    rng = np.random.default_rng(seed)
    pose = np.array([start_deg[0], start_deg[1], math.radians(start_deg[2])])
    Y = math.hypot(pose[0], pose[1])
    ast = float(choose_alpha_star(bearing(pose)))
    law, dt = PolarLaw(), 1 / 12

    def meas(p):
        s = cartesian_to_polar(p, ast)
        rb = s[0] / Y * (1 + noise * rng.standard_normal())
        return SimpleNamespace(rho_bar=rb, alpha=s[1], phi=s[2], psi=s[2] - s[1])

    rho_hat = observer.reset(meas(pose))
    v = w = 0.0
    rho, est = [], []
    for k in range(int(seconds / dt)):
        m = meas(pose)
        if k:
            rho_hat = observer.update(m, v, w, dt)
        rho.append(math.hypot(pose[0], pose[1]))
        est.append(rho_hat)
        v, w = (float(a) for a in law(rho_hat, m.alpha, m.phi, ast))
        pose = integrate_exact(pose, v, w, dt)
    return np.array(rho), np.array(est), Y


@pytest.mark.parametrize("start", [(-2, 5, 45), (-0.2, 0.3, 45), (3, -8, 40)])
@pytest.mark.parametrize("name", ["paper", "lsq"])
def test_observer_converges_to_true_rho(name, start):
    obs = make_observer(name)
    rho, est, Y = _closed_loop(obs, start)
    assert est[0] == pytest.approx(rho[0] / Y)  # starts from rho_bar: the scale is unknown
    late = slice(len(rho) // 2, None)
    assert np.max(np.abs(est[late] - rho[late]) / rho[late]) < 0.02
    assert obs.scale == pytest.approx(Y, rel=1e-3)


def test_paper_observer_correction_is_active_and_dropped_when_singular():
    obs = PaperObserver()
    _closed_loop(obs, (-2, 5, 45), seconds=5)
    assert obs.corrected
    m = SimpleNamespace(rho_bar=1.0, alpha=0.0, phi=0.0, psi=0.0)
    obs.reset(m)
    before = obs.rho_hat
    obs.update(m, 0.0, 0.0, 1 / 12)  # v = 0: singular, prediction only (rhodot = 0)
    assert not obs.corrected and obs.rho_hat == before


def test_lsq_is_robust_to_measurement_noise_where_paper_is_not():
    rho, est, _ = _closed_loop(IntegralScaleEstimator(), (-2, 5, 45), noise=2e-3, seed=1)
    late = slice(len(rho) // 2, None)
    lsq_err = np.median(np.abs(est[late] - rho[late]) / rho[late])
    rho, est, _ = _closed_loop(PaperObserver(), (-2, 5, 45), noise=2e-3, seed=1)
    paper_err = np.median(np.abs(est[late] - rho[late]) / rho[late])
    assert lsq_err < 0.02
    assert paper_err > 5 * lsq_err


def test_no_observer_uses_rho_over_rho0():
    rho, est, Y = _closed_loop(NoObserver(), (-2, 5, 45), seconds=10)
    assert np.allclose(est, rho / Y, rtol=1e-9)


def test_bad_observer_settings_are_clear_errors():
    with pytest.raises(InvalidParameterError, match="L_rho"):
        PaperObserver(L_rho=-1.0)
    with pytest.raises(InvalidParameterError, match="unknown observer"):
        make_observer("kalman")
    with pytest.raises(InvalidParameterError, match="forget"):
        IntegralScaleEstimator(forget=0.0)


def test_far_start_without_observer_is_slower_than_with_it():
    scene = reference_scene(0)
    start = np.array([-2.0, 5.0, math.radians(45.0)])
    sim = SimConfig(duration=400.0)
    with_obs = simulate_vision(start, scene.points, HomingConfig.published(), sim=sim)
    without = simulate_vision(start, scene.points, HomingConfig.published(observer="none"), sim=sim)
    assert with_obs.trajectory.converged
    assert not without.trajectory.converged  # rho / rho0 underestimates rho by 5.4x
    # at the same time the observer run is much closer to the target
    k = len(without.trajectory.t) // 2
    assert with_obs.trajectory.state[k, 0] < 0.5 * without.trajectory.state[k, 0]
