r"""Estimators of the metric distance ``rho`` from the scaled measurement (method.md section 9).

Vision gives ``rho_bar = rho / Y`` with ``Y`` (the virtual target's height, equal to ``rho0`` by
construction) unknown. With the commanded metric velocity ``v`` the scale is observable, since,
with ``E`` normalized by ``Y``::

    d(rho_bar)/dt = cos(alpha) v / Y,        dE12/dt = -cos(phi) v / Y       (E12 = -z / Y)

Every estimator here has one call shape: ``update(meas, v_prev, omega_prev, dt) -> rho_hat``
(metres), where ``meas`` is the state read at ``t_k`` and ``(v_prev, omega_prev)`` the command
held over ``[t_{k-1}, t_k)``; ``reset(meas)`` starts a run.

* :class:`NoObserver` — the law runs on ``rho_bar`` (i.e. ``rho / rho0``), as the method without
  observer.
* :class:`PaperObserver` — the published reduced-order observer::

      y_rho      = rho_bar * Y_hat,   Y_hat = -cos(phi) v dt / (E12_k - E12_{k-1})
      rho_hat'   = cos(alpha) v - L_rho (rho_hat - y_rho)

  (``cos(alpha) v = -k_rho rho_hat cos^2(alpha)`` under the unsaturated law: the published
  form). The derivative is a backward difference over one control period; when it or ``v`` is
  near zero the correction is dropped. It differentiates a noisy signal (method.md section 11).
* :class:`IntegralScaleEstimator` — ours, no numeric differentiation: the measured position
  ``q = (x/Y, z/Y) = (E32, -E12)`` is linear in ``w = 1/Y`` given the metric displacement
  ``D_k`` integrated exactly from the commanded velocities and the measured heading::

      q_k = q_0 + w D_k          (least squares in (q_0, w), all samples so far)

  ``rho_hat = rho_bar / w`` once the displacement excites the fit; ``rho_bar * Y_prior`` before.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from epihome.errors import InvalidParameterError


class ScaledMeasurement(Protocol):
    """What the observers read: the state from ``E_cv`` normalized by ``Y`` (``rho_bar`` in
    units of ``Y``; angles in rad)."""

    rho_bar: float
    alpha: float
    phi: float
    psi: float


class ScaleObserver(Protocol):
    """Estimator of metric ``rho`` from scaled measurements and the commanded velocities."""

    name: str

    def reset(self, meas: ScaledMeasurement) -> float: ...

    def update(
        self, meas: ScaledMeasurement, v_prev: float, omega_prev: float, dt: float
    ) -> float: ...

    @property
    def scale(self) -> float | None:
        """Current estimate of ``Y`` (metres per unit of ``rho_bar``), if any."""
        ...


def _check_positive(name: str, value: float) -> float:
    if not (math.isfinite(value) and value > 0):
        raise InvalidParameterError(f"{name} must be a positive finite number, got {value!r}")
    return float(value)


@dataclass
class NoObserver:
    """``rho_hat = Y_prior * rho_bar`` (``Y_prior = 1``: the law runs on ``rho / rho0``)."""

    y_prior: float = 1.0
    name: str = "none"

    def __post_init__(self) -> None:
        _check_positive("y_prior", self.y_prior)

    def reset(self, meas: ScaledMeasurement) -> float:
        return self.y_prior * meas.rho_bar

    def update(self, meas: ScaledMeasurement, v_prev: float, omega_prev: float, dt: float) -> float:
        return self.y_prior * meas.rho_bar

    @property
    def scale(self) -> float | None:
        return self.y_prior


@dataclass
class PaperObserver:
    """The published reduced-order observer (see the module docstring).

    ``L_rho`` (1/s) is the correction gain. ``min_speed`` (m/s) and ``min_rate`` (1/s, of
    ``E12``) define the singular case in which the correction is dropped. The observer ODE is
    integrated exactly over each period with its coefficients held (it is linear in
    ``rho_hat``).
    """

    L_rho: float = 0.5
    y_prior: float = 1.0
    min_speed: float = 1e-4
    min_rate: float = 1e-6
    name: str = "paper"
    rho_hat: float = field(default=math.nan, init=False)
    _e12_prev: float = field(default=math.nan, init=False)
    _phi_prev: float = field(default=math.nan, init=False)
    _y_hat: float | None = field(default=None, init=False)
    corrected: bool = field(default=False, init=False)

    def __post_init__(self) -> None:
        _check_positive("L_rho", self.L_rho)
        _check_positive("y_prior", self.y_prior)

    def reset(self, meas: ScaledMeasurement) -> float:
        self.rho_hat = self.y_prior * meas.rho_bar
        self._e12_prev = -meas.rho_bar * math.cos(meas.psi)
        self._phi_prev = meas.phi
        self._y_hat = None
        self.corrected = False
        return self.rho_hat

    def update(self, meas: ScaledMeasurement, v_prev: float, omega_prev: float, dt: float) -> float:
        e12 = -meas.rho_bar * math.cos(meas.psi)  # = -z / Y
        rate = (e12 - self._e12_prev) / dt
        # cos(phi) at the middle of the period: the heading the step was driven along
        cos_mid = math.cos(0.5 * (meas.phi + self._phi_prev))
        self._e12_prev, self._phi_prev = e12, meas.phi
        a = 0.0
        forcing = math.cos(meas.alpha) * v_prev
        singular = abs(v_prev * cos_mid) < self.min_speed or abs(rate) < self.min_rate
        if not singular:
            y_hat = -cos_mid * v_prev / rate
            if y_hat > 0:
                self._y_hat = y_hat
            else:  # a negative scale is noise: treat as singular
                singular = True
        self.corrected = not singular
        if not singular:
            y_rho = meas.rho_bar * self._y_hat
            a = self.L_rho
            # rho' = forcing - L (rho - y): exact over dt with forcing and y held
            eq = y_rho + forcing / a
            self.rho_hat = eq + (self.rho_hat - eq) * math.exp(-a * dt)
        else:
            self.rho_hat += forcing * dt
        self.rho_hat = max(self.rho_hat, 0.0)
        return self.rho_hat

    @property
    def scale(self) -> float | None:
        return self._y_hat


@dataclass
class IntegralScaleEstimator:
    """Least squares of the measured position against the exactly integrated displacement.

    Accumulates the normal equations of ``q_k = q_0 + w D_k`` (both components, 3 unknowns
    ``q0_x, q0_z, w``). The fit is used once the accumulated displacement spread exceeds
    ``min_excitation_m`` (metres) and ``w > 0``; before that ``rho_hat = y_prior * rho_bar``.
    ``forget`` in ``(0, 1]`` discounts old samples (1 = plain least squares).
    """

    y_prior: float = 1.0
    min_excitation_m: float = 0.05
    forget: float = 1.0
    name: str = "lsq"
    _A: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)), init=False)
    _b: np.ndarray = field(default_factory=lambda: np.zeros(3), init=False)
    _D: np.ndarray = field(default_factory=lambda: np.zeros(2), init=False)
    _phi_prev: float = field(default=math.nan, init=False)
    _w: float | None = field(default=None, init=False)
    _d_min: np.ndarray = field(default_factory=lambda: np.zeros(2), init=False)
    _d_max: np.ndarray = field(default_factory=lambda: np.zeros(2), init=False)

    def __post_init__(self) -> None:
        _check_positive("y_prior", self.y_prior)
        if not (0 < self.forget <= 1):
            raise InvalidParameterError(f"forget must be in (0, 1], got {self.forget!r}")

    def reset(self, meas: ScaledMeasurement) -> float:
        self._A[:] = 0.0
        self._b[:] = 0.0
        self._D[:] = 0.0
        self._d_min[:] = 0.0
        self._d_max[:] = 0.0
        self._w = None
        self._phi_prev = meas.phi
        self._accumulate(meas)
        return self.y_prior * meas.rho_bar

    def _accumulate(self, meas: ScaledMeasurement) -> None:
        q = (-meas.rho_bar * math.sin(meas.psi), meas.rho_bar * math.cos(meas.psi))
        for comp in (0, 1):  # rows [1, 0, D_x] and [0, 1, D_z]
            row = np.zeros(3)
            row[comp] = 1.0
            row[2] = self._D[comp]
            self._A += np.outer(row, row)
            self._b += row * q[comp]

    def update(self, meas: ScaledMeasurement, v_prev: float, omega_prev: float, dt: float) -> float:
        # Exact chord of the arc driven over the period, along the mid heading.
        half = 0.5 * omega_prev * dt
        sinc = 1.0 if abs(half) < 1e-9 else math.sin(half) / half
        mid = self._phi_prev + half
        chord = v_prev * dt * sinc
        self._D += (-chord * math.sin(mid), chord * math.cos(mid))
        self._phi_prev = meas.phi
        np.minimum(self._d_min, self._D, out=self._d_min)
        np.maximum(self._d_max, self._D, out=self._d_max)
        if self.forget < 1.0:
            self._A *= self.forget
            self._b *= self.forget
        self._accumulate(meas)
        if float(np.max(self._d_max - self._d_min)) >= self.min_excitation_m:
            try:
                sol = np.linalg.solve(self._A, self._b)
            except np.linalg.LinAlgError:
                sol = None
            if sol is not None and sol[2] > 0:
                self._w = float(sol[2])
        if self._w is None:
            return self.y_prior * meas.rho_bar
        return meas.rho_bar / self._w

    @property
    def scale(self) -> float | None:
        return None if self._w is None else 1.0 / self._w


OBSERVERS = {"none": NoObserver, "paper": PaperObserver, "lsq": IntegralScaleEstimator}


def make_observer(name: str, **kwargs) -> ScaleObserver:
    """``"none"``, ``"paper"`` (published) or ``"lsq"`` (ours, no differentiation)."""
    try:
        cls = OBSERVERS[name]
    except KeyError:
        raise InvalidParameterError(
            f"unknown observer {name!r}; choose one of {', '.join(OBSERVERS)}"
        ) from None
    return cls(**kwargs)
