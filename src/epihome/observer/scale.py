r"""Estimators of the metric distance ``rho`` from the scaled measurement
(docs/method.md section 9).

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
  near zero the correction is dropped. It differentiates a noisy signal (docs/method.md section 11).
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

    def break_segment(self, meas: ScaledMeasurement) -> float:
        """Continue from ``meas`` after a gap in the measurements (the motion across it is
        unknown): keep the scale learnt so far, integrate nothing across the gap."""
        ...

    @property
    def scale(self) -> float | None:
        """Current estimate of ``Y`` (metres per unit of ``rho_bar``), if any."""
        ...

    @property
    def scale_sigma(self) -> float:
        """1-sigma of the scale ``Y`` (m); NaN when the observer does not know it."""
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

    def break_segment(self, meas: ScaledMeasurement) -> float:
        return self.y_prior * meas.rho_bar

    @property
    def scale(self) -> float | None:
        return self.y_prior

    @property
    def scale_sigma(self) -> float:
        return math.nan  # an assumed scale, not an estimate


@dataclass
class PaperObserver:
    """The published reduced-order observer (see the module docstring).

    ``L_rho`` (1/s) is the correction gain. ``min_speed`` (m/s) and ``min_rate`` (1/s, of
    ``E12``) define the singular case in which the correction is dropped. The observer ODE is
    integrated exactly over each period with its coefficients held (it is linear in
    ``rho_hat``).

    ``robust`` (off as published; on when epihome's scheme uses this observer): a scale sample
    ``Y_hat`` outside ``y_range_m`` is refused, and an accepted one moves the scale by at most
    ``max_rate`` (relative, per second) from the previous one, so a noisy backward difference
    cannot make the scale (and ``rho_hat``) jump. ``scale_sigma`` is then the running RMS
    deviation of the samples from the estimate (NaN as published).
    """

    L_rho: float = 0.5
    y_prior: float = 1.0
    min_speed: float = 1e-4
    min_rate: float = 1e-6
    robust: bool = False
    max_rate: float = 0.5
    y_range_m: tuple[float, float] = (0.01, 20.0)
    name: str = "paper"
    rho_hat: float = field(default=math.nan, init=False)
    _e12_prev: float = field(default=math.nan, init=False)
    _phi_prev: float = field(default=math.nan, init=False)
    _y_hat: float | None = field(default=None, init=False)
    _var: float = field(default=math.nan, init=False)
    corrected: bool = field(default=False, init=False)

    def __post_init__(self) -> None:
        _check_positive("L_rho", self.L_rho)
        _check_positive("y_prior", self.y_prior)
        _check_positive("max_rate", self.max_rate)

    def reset(self, meas: ScaledMeasurement) -> float:
        self.rho_hat = self.y_prior * meas.rho_bar
        self._y_hat = None
        self._var = math.nan
        self.corrected = False
        self._mark(meas)
        return self.rho_hat

    def _mark(self, meas: ScaledMeasurement) -> None:
        self._e12_prev = -meas.rho_bar * math.cos(meas.psi)
        self._phi_prev = meas.phi

    def break_segment(self, meas: ScaledMeasurement) -> float:
        # no backward difference across the gap; rho_hat restarts on the measurement
        self._mark(meas)
        self.rho_hat = meas.rho_bar * (self.y_prior if self._y_hat is None else self._y_hat)
        return self.rho_hat

    def _sample(self, y_hat: float, dt: float) -> bool:
        """Take one scale sample; False if refused (robust mode) or not positive."""
        if not y_hat > 0:
            return False  # a negative scale is noise: treat as singular
        if self.robust:
            lo, hi = self.y_range_m
            if not lo <= y_hat <= hi:
                return False
            if self._y_hat is not None:
                dev = y_hat - self._y_hat
                self._var = dev * dev if math.isnan(self._var) else 0.9 * self._var + 0.1 * dev**2
                step = self.max_rate * dt * self._y_hat
                y_hat = min(max(y_hat, self._y_hat - step), self._y_hat + step)
        self._y_hat = y_hat
        return True

    def update(self, meas: ScaledMeasurement, v_prev: float, omega_prev: float, dt: float) -> float:
        e12 = -meas.rho_bar * math.cos(meas.psi)  # = -z / Y
        rate = (e12 - self._e12_prev) / dt
        # cos(phi) at the middle of the period: the heading the step was driven along
        cos_mid = math.cos(0.5 * (meas.phi + self._phi_prev))
        self._mark(meas)
        a = 0.0
        forcing = math.cos(meas.alpha) * v_prev
        singular = abs(v_prev * cos_mid) < self.min_speed or abs(rate) < self.min_rate
        if not singular:
            singular = not self._sample(-cos_mid * v_prev / rate, dt)
        self.corrected = not singular
        if not singular:
            assert self._y_hat is not None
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

    @property
    def scale_sigma(self) -> float:
        return math.sqrt(self._var) if self.robust else math.nan


@dataclass
class IntegralScaleEstimator:
    r"""Least squares of the measured position against the exactly integrated displacement,
    with a scale estimate that cannot jump.

    Accumulates the normal equations ``A theta = b`` of ``q_k = q_0 + w D_k`` (both
    components; unknowns ``theta = (q0_x, q0_z, w)``) and the sum of squares ``c = sum |q|^2``,
    so that the residual sum of squares of the fit is ``RSS = c - b . theta`` and the 1-sigma
    of ``w`` is ``sigma_w = sqrt(RSS / dof * (A^-1)_ww)``. A fit is **refused** (the last
    accepted estimate, or the prior before the first, is kept) unless

    * the displacement spread exceeds ``min_excitation_m`` (metres),
    * ``w > 0`` and ``w / sigma_w >= min_snr`` (a barely positive or sign-crossing ``w`` gives
      an absurd ``Y = 1/w``: measured 18,720 m of rho_hat for 5.9 m before this rule), and
    * ``Y = 1/w`` lies in ``y_range_m``.

    An accepted fit moves the estimate (from the prior, before the first fit) at most by

        |Y_k - Y_{k-1}| <= min(max_step_sigma * sigma_{k-1}, motion_gain * Y_{k-1} |d_k| / L_k)

    per update, ``|d_k|`` the chord driven over the period and ``L_k`` the path driven so far
    (at least ``min_excitation_m``): the evidence for the scale grows with the motion, so one
    period of it can change the scale by a proportionate fraction only. A fit that disagrees
    with the current estimate is followed gradually, never at once. Measured: with a 25 %
    focal-length error the first fit to pass the other rules was 2.1x the final one (the model
    bias of a short displacement); followed at once it drove rho_hat from 5 to 15 m in one
    frame (true 5.8 m).
    ``scale_sigma`` (``sigma_k`` above) is the 1-sigma of ``Y`` (metres): the larger of the
    fit's ``sigma_w / w^2`` and the estimate's lag behind the fit once a fit was accepted,
    ``prior_rel_sigma * y_prior`` before.

    :meth:`break_segment` starts a new segment after a gap in the measurements (a refused
    timestamp): the displacement across the gap is unknown, so the old segment's ``q_0`` is
    eliminated (Schur complement: its information on ``w`` and its RSS are kept) and the new
    segment gets its own ``q_0``. This is exactly the least squares with one intercept per
    segment. ``forget`` in ``(0, 1]`` discounts old samples (1 = plain least squares).
    """

    y_prior: float = 1.0
    min_excitation_m: float = 0.05
    forget: float = 1.0
    min_snr: float = 20.0
    max_step_sigma: float = 1.0
    motion_gain: float = 2.0
    y_range_m: tuple[float, float] = (0.01, 20.0)
    prior_rel_sigma: float = 1.0
    name: str = "lsq"
    _A: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)), init=False)
    _b: np.ndarray = field(default_factory=lambda: np.zeros(3), init=False)
    _c: float = field(default=0.0, init=False)
    _rows: float = field(default=0.0, init=False)  # residual rows (discounted)
    _params: int = field(default=3, init=False)  # 2 per segment + 1
    _D: np.ndarray = field(default_factory=lambda: np.zeros(2), init=False)
    _phi_prev: float = field(default=math.nan, init=False)
    _y: float | None = field(default=None, init=False)
    _sigma_y: float | None = field(default=None, init=False)
    _d_min: np.ndarray = field(default_factory=lambda: np.zeros(2), init=False)
    _d_max: np.ndarray = field(default_factory=lambda: np.zeros(2), init=False)
    _excited: bool = field(default=False, init=False)
    _path: float = field(default=0.0, init=False)  # metres driven since reset
    _chord: float = field(default=0.0, init=False)  # metres driven in the last period
    n_refused: int = field(default=0, init=False)  # fits refused since reset

    def __post_init__(self) -> None:
        _check_positive("y_prior", self.y_prior)
        _check_positive("min_snr", self.min_snr)
        _check_positive("max_step_sigma", self.max_step_sigma)
        _check_positive("motion_gain", self.motion_gain)
        _check_positive("prior_rel_sigma", self.prior_rel_sigma)
        if not (0 < self.forget <= 1):
            raise InvalidParameterError(f"forget must be in (0, 1], got {self.forget!r}")
        lo, hi = self.y_range_m
        if not (0 < lo < hi):
            raise InvalidParameterError(
                f"y_range_m must be 0 < low < high (m), got {self.y_range_m!r}"
            )

    def reset(self, meas: ScaledMeasurement) -> float:
        self._A = np.zeros((3, 3))
        self._b = np.zeros(3)
        self._c, self._rows, self._params = 0.0, 0.0, 3
        self._y = self._sigma_y = None
        self._excited = False
        self._path = self._chord = 0.0
        self.n_refused = 0
        self._start_segment(meas)
        return self.y_prior * meas.rho_bar

    def _start_segment(self, meas: ScaledMeasurement) -> None:
        self._D = np.zeros(2)
        self._d_min = np.zeros(2)
        self._d_max = np.zeros(2)
        self._phi_prev = meas.phi
        self._accumulate(meas)

    def break_segment(self, meas: ScaledMeasurement) -> float:
        """Restart the displacement at ``meas`` after a gap; keeps what is known of ``w``."""
        A, b = self._A, self._b
        Aqq, Aqw = A[:2, :2], A[:2, 2]
        try:
            Xq = np.linalg.solve(Aqq, np.column_stack([Aqw, b[:2]]))
        except np.linalg.LinAlgError:
            Xq = np.zeros((2, 2))
        S = A[2, 2] - Aqw @ Xq[:, 0]
        r = b[2] - Aqw @ Xq[:, 1]
        self._c = self._c - b[:2] @ Xq[:, 1]
        self._A = np.zeros((3, 3))
        self._A[2, 2] = max(S, 0.0)
        self._b = np.array([0.0, 0.0, r])
        self._params += 2
        self._start_segment(meas)
        return self._rho_hat(meas)

    def _accumulate(self, meas: ScaledMeasurement) -> None:
        qx, qz = -meas.rho_bar * math.sin(meas.psi), meas.rho_bar * math.cos(meas.psi)
        dx, dz = self._D
        # rows [1, 0, D_x] and [0, 1, D_z]: their outer products and right-hand sides at once
        self._A += np.array([[1.0, 0.0, dx], [0.0, 1.0, dz], [dx, dz, dx * dx + dz * dz]])
        self._b += np.array([qx, qz, dx * qx + dz * qz])
        self._c += qx * qx + qz * qz
        self._rows += 2.0

    def _fit(self) -> tuple[float, float] | None:
        """``(w, sigma_w)`` of the current normal equations, or None if singular."""
        try:
            sol = np.linalg.solve(self._A, self._b)
            cov_ww = float(np.linalg.inv(self._A)[2, 2])
        except np.linalg.LinAlgError:
            return None
        dof = self._rows - self._params
        if dof <= 0 or not (cov_ww > 0 and math.isfinite(sol[2])):
            return None
        rss = max(self._c - float(self._b @ sol), 0.0)
        # a floor on the residual variance: noise-free data must not claim infinite confidence
        s2 = max(rss / dof, 1e-16)
        return float(sol[2]), math.sqrt(s2 * cov_ww)

    def update(self, meas: ScaledMeasurement, v_prev: float, omega_prev: float, dt: float) -> float:
        # Exact chord of the arc driven over the period, along the mid heading.
        half = 0.5 * omega_prev * dt
        sinc = 1.0 if abs(half) < 1e-9 else math.sin(half) / half
        mid = self._phi_prev + half
        chord = v_prev * dt * sinc
        self._D += (-chord * math.sin(mid), chord * math.cos(mid))
        self._chord = abs(chord)
        self._path += self._chord
        self._phi_prev = meas.phi
        np.minimum(self._d_min, self._D, out=self._d_min)
        np.maximum(self._d_max, self._D, out=self._d_max)
        if self.forget < 1.0:
            self._A *= self.forget
            self._b *= self.forget
            self._c *= self.forget
            self._rows *= self.forget
        self._accumulate(meas)
        self._excited |= float(np.max(self._d_max - self._d_min)) >= self.min_excitation_m
        if self._excited:
            self._consider(self._fit())
        return self._rho_hat(meas)

    def _consider(self, fit: tuple[float, float] | None) -> None:
        """Accept, follow gradually, or refuse a fit (see the class docstring)."""
        lo, hi = self.y_range_m
        if fit is None or not (fit[0] > 0 and fit[0] >= self.min_snr * fit[1]):
            self.n_refused += 1
            return
        w, sigma_w = fit
        y, sigma_y = 1.0 / w, sigma_w / (w * w)
        if not lo <= y <= hi:
            self.n_refused += 1
            return
        prev = self.y_prior if self._y is None else self._y
        motion = self.motion_gain * prev * self._chord / max(self._path, self.min_excitation_m)
        step = min(self.max_step_sigma * self.scale_sigma, motion)
        y_fit = y
        y = min(max(y_fit, prev - step), prev + step)
        # lagging behind the fit is part of the estimate's uncertainty
        self._y, self._sigma_y = y, max(sigma_y, abs(y_fit - y))

    def _rho_hat(self, meas: ScaledMeasurement) -> float:
        return meas.rho_bar * (self.y_prior if self._y is None else self._y)

    @property
    def scale(self) -> float | None:
        return self._y

    @property
    def scale_sigma(self) -> float:
        """1-sigma of the scale ``Y`` (m): of the fit, or of the prior before one."""
        if self._sigma_y is None:
            return self.prior_rel_sigma * self.y_prior
        return self._sigma_y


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
