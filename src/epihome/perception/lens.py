r"""Lens distortion of ROS ``sensor_msgs/CameraInfo`` and OpenCV, in normalized coordinates.

A :class:`Distortion` maps *undistorted* normalized image points ``xn = (x, y) = (X_x / X_z,
X_y / X_z)`` (the ideal pinhole ray of a camera-frame point ``X``) to *distorted* normalized
points ``xd = (xd, yd)``; the pixel is then ``(u, v, 1) ~ K (xd, yd, 1)``. The models and the
coefficient order are those of ROS ``camera_info.distortion_model`` and OpenCV.

``plumb_bob`` (OpenCV's 5-coefficient model; ROS ``D = (k1, k2, p1, p2, k3)``; 4 coefficients
``(k1, k2, p1, p2)`` mean ``k3 = 0``) and ``rational_polynomial`` (OpenCV's 8-coefficient model
``D = (k1, k2, p1, p2, k3, k4, k5, k6)``), with ``r^2 = x^2 + y^2``::

    a(r^2) = (1 + k1 r^2 + k2 r^4 + k3 r^6) / (1 + k4 r^2 + k5 r^4 + k6 r^6)
    xd = x a + 2 p1 x y + p2 (r^2 + 2 x^2)
    yd = y a + p1 (r^2 + 2 y^2) + 2 p2 x y

(plumb_bob is the case ``k4 = k5 = k6 = 0``, i.e. no denominator.)

``equidistant`` (OpenCV's ``cv2.fisheye`` model, Kannala-Brandt; ROS ``D = (k1, k2, k3,
k4)``), with ``r = sqrt(x^2 + y^2)`` and ``theta = atan(r)`` the angle of the ray to the
optical axis (rad)::

    theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)
    (xd, yd) = (theta_d / r) (x, y)        ((xd, yd) = (x, y) at r = 0)

``none``: ``xd = xn`` (no coefficients).

Valid domain. The models are polynomials that fold back outside the region they were fitted
on: a point beyond the fold is imaged at the same place as one inside, and the inverse is not
unique. A point is in the domain (:meth:`Distortion.in_domain`) when

* radial-tangential (plumb_bob, rational_polynomial): ``r^2 < t_max`` and ``det J > 0``, where
  ``J = d(xd, yd) / d(x, y)`` and ``t_max`` is the smallest positive root of the derivative
  ``d(r a(r^2)) / dr`` or of the denominator ``1 + k4 t + k5 t^2 + k6 t^3`` (``t = r^2``;
  ``t_max = inf`` when there is none): the radial map ``r -> r a(r^2)`` increases on it;
* equidistant: ``theta < theta_max = min(pi / 2, sqrt(s*))`` with ``s*`` the smallest positive
  root of ``d theta_d / d theta = 1 + 3 k1 s + 5 k2 s^2 + 7 k3 s^3 + 9 k4 s^4`` (``s =
  theta^2``): ``theta -> theta_d`` increases on it.

:attr:`Distortion.max_radius` is the undistorted normalized radius of the domain (``sqrt(t_max)``
or ``tan(theta_max)``, ``inf`` if unbounded).

Undistortion (:meth:`Distortion.undistort`) is iterative and vectorized over all points at once
(a fixed number of NumPy operations per iteration, no Python loop per point):

* radial-tangential: Newton's method on ``distort(xn) - xd = 0`` with the analytic 2 x 2
  Jacobian ``J`` (written in complex form in the code), started from one fixed-point step
  ``xn = (xd - tangential(xd)) / a(|xd|^2)`` (OpenCV's first iteration; ``xd`` itself if that
  leaves the domain); an iterate outside the domain (``r^2 >= t_max`` or ``det J <= 0``) is
  pulled back halfway to the previous iterate (the origin at the start) until it is inside;
* equidistant: safeguarded Newton on ``theta_d(theta) = |xd|`` in the bracket ``[0,
  theta_max]`` (bisection whenever a Newton step leaves the bracket or is not under half the
  step before the last, as in Numerical Recipes' ``rtsafe``), started at ``theta = |xd|``,
  then ``xn = (tan theta / |xd|) xd``.

A point has converged when its Newton step (Euclidean norm, normalized units; rad for
``theta``) is at most ``tol * max(1, |xn|)`` (``tol * max(1, theta)``), default ``tol =
1e-12``: with Newton's quadratic convergence the result is then exact to rounding (about
``1e-15`` at image corners). Points that do not converge within ``max_iter`` iterations, whose
solution is outside the valid domain (e.g. ``|xd|`` beyond the largest distorted angle
``theta_d(theta_max)`` of a fisheye, or a radial-tangential point beyond the fold) or that are
not finite come back as NaN (both coordinates): check with ``np.isnan``. OpenCV instead
returns a value for every point (``cv2.undistortPoints`` runs 5 fixed-point iterations by
default, not converged for strong distortion; ``cv2.fisheye.undistortPoints`` clips ``theta``).

Limits. The radial-tangential domain test is local (``det J > 0``): with tangential terms as
large as the radial slope (far outside realistic calibrations, e.g. ``|p| ~ 1e-2`` where
``d(r a)/dr`` nearly vanishes), two domain points can share an image and :meth:`undistort`
returns the one Newton reaches from ``xd`` (the inner one in practice). Points within about
0.1 % of :attr:`Distortion.max_radius`, where the slope tends to 0, converge slowly and may
come back NaN.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.polynomial import polynomial as npoly
from numpy.typing import ArrayLike, NDArray

from epihome.checks import float_array
from epihome.errors import InvalidParameterError

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

__all__ = ["DISTORTION_MODELS", "MODEL_ALIASES", "Distortion", "canonical_model"]

#: Canonical (ROS) model names and their coefficient names, in ROS / OpenCV order.
DISTORTION_MODELS: Mapping[str, tuple[str, ...]] = {
    "none": (),
    "plumb_bob": ("k1", "k2", "p1", "p2", "k3"),
    "rational_polynomial": ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"),
    "equidistant": ("k1", "k2", "k3", "k4"),
}

#: Other accepted spellings (case-insensitive): OpenCV / Kalibr names.
MODEL_ALIASES: Mapping[str, str] = {
    "fisheye": "equidistant",
    "radtan": "plumb_bob",
}

#: Default iteration limit and step tolerance of :meth:`Distortion.undistort`.
UNDISTORT_MAX_ITER = 50
UNDISTORT_TOL = 1e-12
_MAX_HALVINGS = 30


def canonical_model(model: str) -> str:
    """ROS name of a distortion model (``fisheye`` -> ``equidistant``, ``radtan`` ->
    ``plumb_bob``, case-insensitive); refuses unknown names."""
    if not isinstance(model, str):
        raise InvalidParameterError(
            f"distortion model must be a string, got {model!r}; use one of "
            f"{', '.join(DISTORTION_MODELS)}"
        )
    name = model.strip().lower()
    name = MODEL_ALIASES.get(name, name)
    if name not in DISTORTION_MODELS:
        raise InvalidParameterError(
            f"unknown distortion model {model!r}; use one of {', '.join(DISTORTION_MODELS)} "
            f"(aliases: {', '.join(f'{a} = {b}' for a, b in MODEL_ALIASES.items())})"
        )
    return name


def _coefficient_vector(coefficients: ArrayLike, what: str = "distortion coefficients") -> tuple:
    c = float_array(coefficients, f"{what} must be a sequence of numbers")
    if c.ndim == 2 and 1 in c.shape:
        c = c.reshape(-1)
    if c.ndim > 1:
        raise InvalidParameterError(
            f"{what} must be a vector (1 x N or N x 1 as OpenCV writes it), got shape {c.shape}"
        )
    c = c.reshape(-1)
    if not np.all(np.isfinite(c)):
        raise InvalidParameterError(
            f"{what} must be finite, got {c.tolist()}; a NaN/inf coefficient means a failed "
            "calibration: recalibrate the camera"
        )
    return tuple(float(v) for v in c)


def _smallest_positive_root(coef_ascending: ArrayLike) -> float:
    """Smallest positive real root of a polynomial (ascending coefficients), inf if none.

    Leading coefficients below ``1e-13`` of the largest are dropped: their roots are huge (far
    outside any image) and would overflow the companion matrix.
    """
    p = np.asarray(coef_ascending, dtype=float)
    p = npoly.polytrim(p, tol=1e-13 * float(np.max(np.abs(p))))
    if p.size <= 1:
        return math.inf
    with np.errstate(all="ignore"):
        roots = npoly.polyroots(p)
    roots = roots[np.isfinite(roots)]
    real = roots.real[(np.abs(roots.imag) <= 1e-9 * (1.0 + np.abs(roots.real))) & (roots.real > 0)]
    return float(real.min()) if real.size else math.inf


def _as_xy(points: ArrayLike, name: str) -> tuple[FloatArray, tuple[int, ...]]:
    p = np.asarray(points, dtype=float)
    if p.ndim == 0 or p.shape[-1] != 2:
        raise InvalidParameterError(
            f"{name} must have shape (N, 2) (normalized x, y), got shape {p.shape}"
        )
    return p.reshape(-1, 2), p.shape


@dataclass(frozen=True)
class Distortion:
    r"""A lens distortion model and its coefficients (immutable); formulas in the module doc.

    Attributes:
        model: ROS name, one of ``none``, ``plumb_bob``, ``rational_polynomial``,
            ``equidistant`` (aliases ``fisheye``, ``radtan`` are accepted and stored under the
            ROS name).
        coefficients: ROS ``D`` / OpenCV ``distCoeffs`` order: plumb_bob ``(k1, k2, p1, p2,
            k3)`` (4 given coefficients are stored with ``k3 = 0``), rational_polynomial
            ``(k1, k2, p1, p2, k3, k4, k5, k6)``, equidistant ``(k1, k2, k3, k4)``, none ``()``
            (all-zero coefficients are also accepted for ``none``).
    """

    model: str = "none"
    coefficients: tuple[float, ...] = ()
    _limit: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        model = canonical_model(self.model)
        c = _coefficient_vector(self.coefficients, f"{model} distortion coefficients")
        names = DISTORTION_MODELS[model]
        if model == "none":
            if any(v != 0.0 for v in c):
                raise InvalidParameterError(
                    f"distortion model 'none' takes no coefficients, got {list(c)}; name the "
                    "model (plumb_bob, rational_polynomial or equidistant)"
                )
            c = ()
        elif model == "plumb_bob" and len(c) == 4:
            c = (*c, 0.0)
        if len(c) != len(names):
            allowed = "4 or 5" if model == "plumb_bob" else str(len(names))
            raise InvalidParameterError(
                f"distortion model {model!r} takes {allowed} coefficients ({', '.join(names)}), "
                f"got {len(c)}: {list(c)}; check the model name "
                "(8 coefficients = rational_polynomial, 4 fisheye ones = equidistant)"
            )
        object.__setattr__(self, "model", model)
        object.__setattr__(self, "coefficients", c)
        object.__setattr__(self, "_limit", self._domain_limit())

    # ------------------------------------------------------------------------- constructors
    @classmethod
    def from_opencv(cls, coefficients: ArrayLike, model: str | None = None) -> Distortion:
        """Distortion from an OpenCV ``distCoeffs`` vector.

        ``model=None`` infers the model from the number of coefficients as OpenCV does: 0 ->
        ``none``, 5 -> ``plumb_bob``, 8 -> ``rational_polynomial``, 12 or 14 ->
        ``rational_polynomial`` if the thin-prism / tilt terms ``s1..s4, tau_x, tau_y`` are all
        zero (else refused: those terms are not supported). 4 coefficients are ambiguous (a
        4-term ``plumb_bob`` ``(k1, k2, p1, p2)`` or a ``cv2.fisheye`` calibration ``(k1..k4)``)
        and refused unless ``model`` is given.
        """
        c = _coefficient_vector(coefficients)
        if model is not None:
            name = canonical_model(model)
            if name == "rational_polynomial" and len(c) in (12, 14):
                c = _drop_zero_prism_tilt(c)
            return cls(name, c)
        n = len(c)
        if n == 0:
            return cls("none")
        if n == 4:
            raise InvalidParameterError(
                f"4 distortion coefficients {list(c)} are ambiguous: a cv2.fisheye calibration "
                "writes 4 (k1..k4) and a 4-term plumb_bob is (k1, k2, p1, p2); pass "
                "model='equidistant' or model='plumb_bob'"
            )
        if n == 5:
            return cls("plumb_bob", c)
        if n == 8:
            return cls("rational_polynomial", c)
        if n in (12, 14):
            return cls("rational_polynomial", _drop_zero_prism_tilt(c))
        raise InvalidParameterError(
            f"OpenCV distortion vectors have 4, 5, 8, 12 or 14 coefficients, got {n}: {list(c)}; "
            "check the file (or pass model=...)"
        )

    # ------------------------------------------------------------------------- properties
    @property
    def is_identity(self) -> bool:
        """True for ``none`` and for all-zero coefficients (then distort/undistort copy)."""
        return all(v == 0.0 for v in self.coefficients)

    @property
    def params(self) -> dict[str, float]:
        """Coefficients by name, e.g. ``{"k1": ..., "k2": ..., "p1": ..., ...}``."""
        return dict(zip(DISTORTION_MODELS[self.model], self.coefficients, strict=True))

    @property
    def opencv_coefficients(self) -> FloatArray:
        """Coefficient vector for OpenCV (``cv2.undistortPoints``, ``cv2.fisheye.*``)."""
        return np.array(self.coefficients, dtype=float)

    @property
    def max_radius(self) -> float:
        """Undistorted normalized radius ``|xn|`` of the valid domain (inf if unbounded):
        ``sqrt(t_max)`` (radial-tangential, the ``det J > 0`` condition aside) or
        ``tan(theta_max)`` (equidistant)."""
        if self.model == "equidistant":
            return math.inf if self._limit >= math.pi / 2 else math.tan(self._limit)
        return math.sqrt(self._limit)

    def _domain_limit(self) -> float:
        """``t_max`` (radial-tangential, in ``r^2``) or ``theta_max`` (equidistant, rad)."""
        if self.model == "none":
            return math.inf
        if self.model == "equidistant":
            k1, k2, k3, k4 = self.coefficients
            s = _smallest_positive_root([1.0, 3.0 * k1, 5.0 * k2, 7.0 * k3, 9.0 * k4])
            return min(math.pi / 2, math.sqrt(s))
        k1, k2, _, _, k3, *rest = self.coefficients
        k4, k5, k6 = rest if rest else (0.0, 0.0, 0.0)
        num = np.array([1.0, k1, k2, k3])
        den = np.array([1.0, k4, k5, k6])
        # d(r a)/dr = [N D + 2 t (N' D - N D')] / D^2 with t = r^2
        dnum = npoly.polyder(num)
        dden = npoly.polyder(den)
        inner = npoly.polysub(npoly.polymul(dnum, den), npoly.polymul(num, dden))
        deriv = npoly.polyadd(npoly.polymul(num, den), 2.0 * npoly.polymul([0.0, 1.0], inner))
        return min(_smallest_positive_root(deriv), _smallest_positive_root(den))

    # ------------------------------------------------------------------------- the maps
    def _radtan(self, x: FloatArray, y: FloatArray, jacobian: bool) -> tuple[FloatArray, ...]:
        """``(xd, yd)``, and with ``jacobian`` also ``(J11, J12, J22, r^2)`` (``J21 = J12``)."""
        c = self.coefficients
        k1, k2, p1, p2, k3 = c[:5]
        x2, y2, xy = x * x, y * y, x * y
        t = x2 + y2
        num = 1.0 + t * (k1 + t * (k2 + t * k3))
        if len(c) == 8:
            k4, k5, k6 = c[5:]
            den = 1.0 + t * (k4 + t * (k5 + t * k6))
            a = num / den
        else:
            a = num
        xd = x * a + 2.0 * p1 * xy + p2 * (t + 2.0 * x2)
        yd = y * a + p1 * (t + 2.0 * y2) + 2.0 * p2 * xy
        if not jacobian:
            return xd, yd
        da = k1 + t * (2.0 * k2 + 3.0 * k3 * t)  # d a / d t
        if len(c) == 8:
            da = (da - a * (k4 + t * (2.0 * k5 + 3.0 * k6 * t))) / den
        j11 = a + 2.0 * x2 * da + 2.0 * p1 * y + 6.0 * p2 * x
        j12 = 2.0 * xy * da + 2.0 * p1 * x + 2.0 * p2 * y  # = d xd / d y = d yd / d x
        j22 = a + 2.0 * y2 * da + 6.0 * p1 * y + 2.0 * p2 * x
        return xd, yd, j11, j12, j22, t

    def _fisheye_theta_d(self, theta: FloatArray) -> tuple[FloatArray, FloatArray]:
        k1, k2, k3, k4 = self.coefficients
        s = theta * theta
        poly = 1.0 + s * (k1 + s * (k2 + s * (k3 + s * k4)))
        dpoly = 1.0 + s * (3.0 * k1 + s * (5.0 * k2 + s * (7.0 * k3 + s * 9.0 * k4)))
        return theta * poly, dpoly

    def distort(self, xn: ArrayLike, *, strict: bool = False) -> FloatArray:
        """Distorted normalized points ``xd`` of undistorted ones ``xn``, shape ``(N, 2)``
        (any ``(..., 2)`` shape is kept); closed form, see the module doc.

        ``strict=False`` (default, as OpenCV) evaluates the formula everywhere; ``strict=True``
        returns NaN for points outside the valid domain (:meth:`in_domain`), where the model
        folds back. Non-finite points give NaN.
        """
        p, shape = _as_xy(xn, "xn")
        if self.is_identity:
            return p.reshape(shape).copy()
        x, y = p[:, 0], p[:, 1]
        if self.model == "equidistant":
            r = np.hypot(x, y)
            theta_d, _ = self._fisheye_theta_d(np.arctan(r))
            with np.errstate(divide="ignore", invalid="ignore"):
                scale = np.where(r > 0.0, theta_d / r, 1.0)
            out = p * scale[:, None]
            if strict:
                out[~(np.arctan(r) < self._limit)] = np.nan
        else:
            if strict:
                xd, yd, j11, j12, j22, t = self._radtan(x, y, jacobian=True)
                out = np.column_stack([xd, yd])
                with np.errstate(invalid="ignore"):
                    out[~((t < self._limit) & (j11 * j22 - j12 * j12 > 0.0))] = np.nan
            else:
                out = np.column_stack(self._radtan(x, y, jacobian=False))
        return out.reshape(shape)

    def in_domain(self, xn: ArrayLike) -> BoolArray:
        """True where undistorted points ``xn`` lie in the valid domain (module doc), shape
        ``(N,)`` (``(...)`` for a ``(..., 2)`` input)."""
        p, shape = _as_xy(xn, "xn")
        x, y = p[:, 0], p[:, 1]
        with np.errstate(invalid="ignore"):
            if self.model == "none":
                ok = np.isfinite(x) & np.isfinite(y)
            elif self.model == "equidistant":
                ok = np.arctan(np.hypot(x, y)) < self._limit
            else:
                _, _, j11, j12, j22, t = self._radtan(x, y, jacobian=True)
                ok = (t < self._limit) & (j11 * j22 - j12 * j12 > 0.0)
        return ok.reshape(shape[:-1])

    def undistort(
        self,
        xd: ArrayLike,
        *,
        max_iter: int = UNDISTORT_MAX_ITER,
        tol: float = UNDISTORT_TOL,
    ) -> FloatArray:
        """Undistorted normalized points ``xn`` with ``distort(xn) = xd``, shape ``(N, 2)``
        (any ``(..., 2)`` shape is kept).

        Iterative and vectorized (module doc): Newton (radial-tangential) or safeguarded
        Newton on ``theta`` (equidistant), until the step is below ``tol * max(1, |xn|)``.
        Points that do not converge within ``max_iter`` iterations, whose solution leaves the
        valid domain, or that are not finite, are NaN.
        """
        p, shape = _as_xy(xd, "xd")
        if not (isinstance(max_iter, (int, np.integer)) and max_iter >= 1):
            raise InvalidParameterError(f"max_iter must be an integer >= 1, got {max_iter!r}")
        tol = float(tol)
        if not (np.isfinite(tol) and tol > 0.0):
            raise InvalidParameterError(f"tol must be a finite positive number, got {tol!r}")
        if self.is_identity:
            return p.reshape(shape).copy()
        if self.model == "equidistant":
            out = self._undistort_fisheye(p, int(max_iter), tol)
        else:
            out = self._undistort_radtan(p, int(max_iter), tol)
        return out.reshape(shape)

    def _newton_terms(self, z: NDArray[np.complex128], w: NDArray[np.complex128]) -> tuple:
        """Newton terms of the radial-tangential model in complex form, ``z = x + i y``.

        With ``pc = p2 + i p1`` the formulas of the module doc read ``distort(z) = a(t) z + 2 pc
        t + conj(pc) z^2`` (``t = |z|^2``). Returns ``t``, the residual ``F = distort(z) - w``,
        the Wirtinger derivatives ``A = dF/dz = a + t a' + 2 pc conj(z) + 2 conj(pc) z`` and
        ``B = dF/dconj(z) = a' z^2 + 2 pc z``, and ``det J = |A|^2 - |B|^2``.
        """
        c = self.coefficients
        k1, k2, p1, p2, k3 = c[:5]
        pc = complex(p2, p1)
        t = z.real * z.real + z.imag * z.imag
        num = 1.0 + t * (k1 + t * (k2 + t * k3))
        da = k1 + t * (2.0 * k2 + 3.0 * k3 * t)
        if len(c) == 8:
            k4, k5, k6 = c[5:]
            den = 1.0 + t * (k4 + t * (k5 + t * k6))
            a = num / den
            da = (da - a * (k4 + t * (2.0 * k5 + 3.0 * k6 * t))) / den
        else:
            a = num
        zz = z * z
        F = a * z + (2.0 * pc) * t + pc.conjugate() * zz - w
        A = a + t * da + (2.0 * pc) * z.conjugate() + (2.0 * pc.conjugate()) * z
        B = da * zz + (2.0 * pc) * z
        det = A.real * A.real + A.imag * A.imag - (B.real * B.real + B.imag * B.imag)
        return t, F, A, B, det

    def _undistort_radtan(self, p: FloatArray, max_iter: int, tol: float) -> FloatArray:
        # Newton: the step dz solves F + A dz + B conj(dz) = 0, i.e.
        # dz = (conj(A) F - B conj(F)) / det J. An iterate outside the domain (r^2 >= t_max or
        # det J <= 0, beyond a fold) is pulled back halfway to the previous (inside) iterate,
        # up to _MAX_HALVINGS times; the origin (det J = 1) is the first "previous" iterate.
        c = self.coefficients
        k1, k2, p1, p2, k3 = c[:5]
        t_max = self._limit
        w = p[:, 0] + 1j * p[:, 1]
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            # start: one fixed-point step z = (w - tangential(w)) / a(|w|^2), else w
            t = w.real * w.real + w.imag * w.imag
            a = 1.0 + t * (k1 + t * (k2 + t * k3))
            if len(c) == 8:
                a = a / (1.0 + t * (c[5] + t * (c[6] + t * c[7])))
            pc = complex(p2, p1)
            z = (w - (2.0 * pc) * t - pc.conjugate() * (w * w)) / a
            z = np.where(a > 0.0, z, w)
            z_prev = np.zeros_like(z)
            dz = -z  # z = z_prev - dz
            for _ in range(max_iter):
                t, F, A, B, det = self._newton_terms(z, w)
                out = ~((t < t_max) & (det > 0.0)) & np.isfinite(det)
                for _h in range(_MAX_HALVINGS + 1):
                    if not out.any():
                        break
                    if _h == _MAX_HALVINGS:  # no way back into the domain: refused
                        z[out] = np.nan
                        t[out] = np.nan
                        break
                    dz[out] *= 0.5
                    z[out] = z_prev[out] - dz[out]
                    to, Fo, Ao, Bo, deto = self._newton_terms(z[out], w[out])
                    t[out], F[out], A[out], B[out], det[out] = to, Fo, Ao, Bo, deto
                    out[out] = ~((to < t_max) & (deto > 0.0))
                dz = (A.conjugate() * F - B * F.conjugate()) / det  # NaN: NaN input, det = 0
                step = np.abs(dz)
                z_prev = z
                z = z - dz
                threshold = tol * np.maximum(1.0, np.abs(z))
                converged = step <= threshold
                if not (step > threshold).any():
                    break  # every point converged or failed (NaN)
            # domain test at the last evaluation point, within one (converged) step of z
            valid = converged & (t < t_max) & (det > 0.0)
        result = np.column_stack([z.real, z.imag])
        result[~valid] = np.nan
        return result

    def _undistort_fisheye(self, p: FloatArray, max_iter: int, tol: float) -> FloatArray:
        theta_max = self._limit
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            theta_d = np.hypot(p[:, 0], p[:, 1])
            td_max = float(self._fisheye_theta_d(np.array([theta_max]))[0][0])
            # no solution in [0, theta_max) beyond the largest distorted angle: refused (NaN)
            td = np.where(theta_d < td_max, theta_d, np.nan)
            lo = np.zeros_like(td)
            hi = np.full_like(td, theta_max)
            theta = np.where(td < theta_max, td, 0.5 * theta_max)  # theta_d ~ theta to start
            # the step before the last one: a Newton step not under half of it is too slow
            # (near theta_max, where the slope vanishes, Newton alone can bounce between the
            # ends of the bracket for ever), and a bisection is taken instead (rtsafe)
            step_old = np.full_like(td, theta_max)
            step = step_old.copy()
            for _ in range(max_iter):
                f, df = self._fisheye_theta_d(theta)
                g = f - td
                above = g > 0.0
                hi = np.where(above, theta, hi)
                lo = np.where(above, lo, theta)
                new = theta - g / df
                slow = np.abs(new - theta) > 0.5 * step_old
                bisect = (~((new >= lo) & (new <= hi)) | slow) & ~np.isnan(td)
                new[bisect] = 0.5 * (lo[bisect] + hi[bisect])
                step_old = step
                step = np.abs(new - theta)
                theta = new
                threshold = tol * np.maximum(1.0, theta)
                converged = step <= threshold
                if not (step > threshold).any():
                    break  # every point converged or failed (NaN)
            scale = np.where(theta_d > 0.0, np.tan(theta) / theta_d, 1.0)
        result = p * scale[:, None]
        result[~(converged & (theta < theta_max))] = np.nan
        return result


def _drop_zero_prism_tilt(c: tuple[float, ...]) -> tuple[float, ...]:
    extra = c[8:]
    if any(v != 0.0 for v in extra):
        raise InvalidParameterError(
            f"thin-prism / tilt distortion terms (s1..s4, tau_x, tau_y) = {list(extra)} are not "
            "supported; recalibrate without CALIB_THIN_PRISM_MODEL / CALIB_TILTED_MODEL"
        )
    return c[:8]
