r"""Unicycle kinematics in the method's frames (docs/method.md section 1).

World frame = target camera frame: ``x`` lateral, ``y`` vertical, ``z`` the target camera's
optical axis; the robot moves in the plane ``y = 0``. A pose is ``(x, z, phi)`` with the robot's
forward (optical) axis along ``(-sin phi, 0, cos phi)``.

Polar state ``(rho, alpha, phi)``::

    x = -rho sin(psi),   z = rho cos(psi),   alpha = phi - psi

Kinematics::

    Cartesian:  xdot = -sin(phi) v,   zdot = cos(phi) v,   phidot = omega
    polar:      rhodot = cos(alpha) v,
                alphadot = -sin(alpha) v / rho + omega,
                phidot = omega

Every function here accepts one pose (shape ``(3,)``) or a batch (shape ``(N, 3)``) and scalar or
per-robot velocities: the leading axes broadcast like NumPy ufuncs.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from epihome.errors import InvalidParameterError

FloatArray = NDArray[np.float64]

TWO_PI = 2.0 * np.pi

# Below this |h| = |omega dt / 2| (rad) sin(h)/h is taken from its series (no 0/0).
_SMALL_TURN = 1e-4
# Below this |h| the Taylor series used for sin h and cos h are exact to ~1e-20.
_SERIES_LIMIT = 0.05


def wrap_angle(angle: ArrayLike, low: float = -np.pi) -> FloatArray:
    """Wrap angles (rad) into ``[low, low + 2 pi)``.

    ``low = -pi`` gives ``[-pi, pi)`` (phi, and alpha when alpha* = 0); ``low = 0`` gives
    ``[0, 2 pi)`` (alpha when alpha* = pi).
    """
    a = np.asarray(angle, dtype=float)
    return np.mod(a - low, TWO_PI) + low


def alpha_wrap_low(alpha_star: float) -> float:
    """Lower end of the interval alpha is wrapped to: ``-pi`` for alpha* = 0, ``0`` for pi."""
    return -np.pi if np.isclose(np.cos(alpha_star), 1.0) else 0.0


def cartesian_to_polar(pose: ArrayLike, alpha_star: float = 0.0) -> FloatArray:
    """Cartesian pose ``(x, z, phi)`` -> polar state ``(rho, alpha, phi)``.

    ``psi = atan2(-x, z)``; alpha is wrapped to ``[-pi, pi)`` for ``alpha_star = 0`` and to
    ``[0, 2 pi)`` for ``alpha_star = pi``; phi to ``[-pi, pi)``. At ``rho = 0`` psi is taken as 0.
    """
    p = _as_pose(pose)
    x, z, phi = p[..., 0], p[..., 1], p[..., 2]
    rho = np.hypot(x, z)
    psi = np.arctan2(-x, z)
    phi_w = wrap_angle(phi)
    alpha = wrap_angle(phi_w - psi, alpha_wrap_low(alpha_star))
    return np.stack([rho, alpha, phi_w], axis=-1)


def polar_to_cartesian(state: ArrayLike) -> FloatArray:
    """Polar state ``(rho, alpha, phi)`` -> Cartesian pose ``(x, z, phi)``."""
    s = _as_pose(state, name="state")
    rho, alpha, phi = s[..., 0], s[..., 1], s[..., 2]
    psi = phi - alpha
    return np.stack([-rho * np.sin(psi), rho * np.cos(psi), phi], axis=-1)


def bearing(pose: ArrayLike) -> FloatArray:
    """Bearing ``psi = atan2(-x, z)`` (rad) of the robot position seen from the target."""
    p = _as_pose(pose)
    return np.arctan2(-p[..., 0], p[..., 1])


def cartesian_rates(pose: ArrayLike, v: ArrayLike, omega: ArrayLike) -> FloatArray:
    """``(xdot, zdot, phidot)`` for velocities ``v`` (m/s) and ``omega`` (rad/s)."""
    p = _as_pose(pose)
    v = np.asarray(v, dtype=float)
    omega = np.asarray(omega, dtype=float)
    phi = p[..., 2]
    return np.stack(
        np.broadcast_arrays(-np.sin(phi) * v, np.cos(phi) * v, omega + 0.0 * phi), axis=-1
    )


def polar_rates(state: ArrayLike, v: ArrayLike, omega: ArrayLike) -> FloatArray:
    """``(rhodot, alphadot, phidot)``; singular at ``rho = 0`` (returns inf/nan there)."""
    s = _as_pose(state, name="state")
    v = np.asarray(v, dtype=float)
    omega = np.asarray(omega, dtype=float)
    rho, alpha = s[..., 0], s[..., 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        alphadot = -np.sin(alpha) * v / rho + omega
    return np.stack(np.broadcast_arrays(np.cos(alpha) * v, alphadot, omega + 0.0 * rho), axis=-1)


def integrate_exact(pose: ArrayLike, v: ArrayLike, omega: ArrayLike, dt: float) -> FloatArray:
    r"""Advance poses by the exact unicycle motion over ``dt`` seconds at constant ``(v, omega)``.

    Zero-order hold: with ``h = omega dt / 2``, the robot follows an arc of radius ``v / omega``
    (a straight line when ``omega = 0``)::

        x(dt)   = x - v dt sinc(h) sin(phi + h)
        z(dt)   = z + v dt sinc(h) cos(phi + h)
        phi(dt) = phi + 2 h                    (not wrapped)

    with ``sinc(h) = sin(h) / h``: the closed-form integral of ``xdot = -sin(phi) v``,
    ``zdot = cos(phi) v``. The chord form is exact and well conditioned for every turn, so the
    straight line needs no special case. Poses ``(3,)`` or ``(N, 3)``; ``v``, ``omega``
    broadcast against the leading axes.
    """
    p = _as_pose(pose)
    v, omega = np.broadcast_arrays(np.asarray(v, dtype=float), np.asarray(omega, dtype=float))
    shape = np.broadcast_shapes(p.shape[:-1], v.shape)
    x = np.broadcast_to(p[..., 0], shape).ravel()
    z = np.broadcast_to(p[..., 1], shape).ravel()
    phi = np.broadcast_to(p[..., 2], shape).ravel()
    robots = UnicycleBatch(x, z, phi, wrap=False)
    robots.step(np.broadcast_to(v, shape).ravel(), np.broadcast_to(omega, shape).ravel(), dt)
    return robots.pose.reshape(shape + (3,))


class UnicycleBatch:
    """N unicycles advanced in place by the exact zero-order-hold motion (the simulator's robot).

    Keeps ``cos(phi)`` and ``sin(phi)`` alongside ``phi`` and rotates them by the turn of each
    step (angle-sum identities), so a step costs two small-angle sin/cos, not four full ones.
    ``sin h`` and ``cos h`` come from their Taylor series when every ``|h| < 0.05`` rad (error
    below 1e-20; at 12 Hz that is any ``|omega| < 1.2 rad/s``) and from ``np.sin``/``np.cos``
    otherwise. ``cos(phi)``/``sin(phi)`` are recomputed from ``phi`` every 256 steps so rounding
    never accumulates. With ``wrap=True`` phi is kept in ``[-pi, pi)``.
    """

    _RESYNC_EVERY = 256

    def __init__(self, x: ArrayLike, z: ArrayLike, phi: ArrayLike, wrap: bool = True) -> None:
        self.x = np.array(x, dtype=float).ravel()
        self.z = np.array(z, dtype=float).ravel()
        self.phi = np.array(phi, dtype=float).ravel()
        if not (self.x.shape == self.z.shape == self.phi.shape):
            raise InvalidParameterError(
                f"x, z, phi must have one length, got {self.x.shape}, {self.z.shape}, "
                f"{self.phi.shape}"
            )
        self.wrap = wrap
        if wrap:
            self.phi = wrap_angle(self.phi)
        self.cos_phi = np.cos(self.phi)
        self.sin_phi = np.sin(self.phi)
        self._steps = 0
        n = self.x.shape[0]
        self._h = np.empty(n)
        self._h2 = np.empty(n)
        self._sin_h = np.empty(n)
        self._cos_h = np.empty(n)
        self._tmp = np.empty(n)
        self._tmp2 = np.empty(n)

    @property
    def pose(self) -> FloatArray:
        """Poses ``(N, 3)`` as ``(x, z, phi)``."""
        return np.stack([self.x, self.z, self.phi], axis=-1)

    def step(self, v: FloatArray, omega: FloatArray, dt: float) -> None:
        """Advance every robot by ``dt`` s at its constant ``(v, omega)`` (m/s, rad/s)."""
        if not (np.isfinite(dt) and dt > 0):
            raise InvalidParameterError(f"dt must be a positive number of seconds, got {dt!r}")
        h, h2, sin_h, cos_h, tmp, tmp2 = (
            self._h, self._h2, self._sin_h, self._cos_h, self._tmp, self._tmp2,
        )  # fmt: skip
        np.multiply(omega, 0.5 * dt, out=h)
        np.multiply(h, h, out=h2)
        if float(h2.max(initial=0.0)) < _SERIES_LIMIT**2:
            # sin h / h = 1 - h2/6 (1 - h2/20 (1 - h2/42 (1 - h2/72)))
            np.multiply(h2, -1.0 / 72.0, out=tmp)
            tmp += 1.0
            tmp *= h2
            tmp *= -1.0 / 42.0
            tmp += 1.0
            tmp *= h2
            tmp *= -1.0 / 20.0
            tmp += 1.0
            tmp *= h2
            tmp *= -1.0 / 6.0
            tmp += 1.0  # tmp = sinc(h)
            np.multiply(tmp, h, out=sin_h)
            # cos h = 1 - h2/2 (1 - h2/12 (1 - h2/30 (1 - h2/56 (1 - h2/90))))
            np.multiply(h2, -1.0 / 90.0, out=cos_h)
            for d in (56.0, 30.0, 12.0, 2.0):
                cos_h += 1.0
                cos_h *= h2
                cos_h *= -1.0 / d
            cos_h += 1.0
        else:
            np.sin(h, out=sin_h)
            np.cos(h, out=cos_h)
            with np.errstate(divide="ignore", invalid="ignore"):
                np.divide(sin_h, h, out=tmp)
            small = np.abs(h) < _SMALL_TURN
            tmp[small] = 1.0 - h2[small] / 6.0
        # chord length v dt sinc(h), along the mid heading phi + h
        tmp *= v
        tmp *= dt
        c, s = self.cos_phi, self.sin_phi
        # sin(phi + h) = s cos h + c sin h ; cos(phi + h) = c cos h - s sin h
        np.multiply(s, cos_h, out=tmp2)
        tmp2 += c * sin_h
        tmp2 *= tmp
        self.x -= tmp2
        np.multiply(c, cos_h, out=tmp2)
        tmp2 -= s * sin_h
        tmp2 *= tmp
        self.z += tmp2
        # phi += 2h; rotate (cos, sin) by 2h: cos 2h = 1 - 2 sin^2 h, sin 2h = 2 sin h cos h
        self.phi += 2.0 * h
        np.multiply(sin_h, cos_h, out=tmp)
        tmp *= 2.0  # sin 2h
        np.multiply(sin_h, sin_h, out=tmp2)
        tmp2 *= -2.0
        tmp2 += 1.0  # cos 2h
        new_c = c * tmp2 - s * tmp
        s *= tmp2
        s += c * tmp
        self.cos_phi = new_c
        if self.wrap:
            self.phi -= TWO_PI * (self.phi >= np.pi)
            self.phi += TWO_PI * (self.phi < -np.pi)
        self._steps += 1
        if self._steps % self._RESYNC_EVERY == 0:
            np.cos(self.phi, out=self.cos_phi)
            np.sin(self.phi, out=self.sin_phi)


def _as_pose(pose: ArrayLike, name: str = "pose") -> FloatArray:
    p = np.asarray(pose, dtype=float)
    if p.shape[-1:] != (3,):
        raise InvalidParameterError(
            f"{name} must have shape (3,) or (N, 3) as (x, z, phi) / (rho, alpha, phi); "
            f"got shape {p.shape}"
        )
    return p
