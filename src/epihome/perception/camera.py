r"""Pinhole camera of the method (method.md sections 1 and 5).

Orientation of a camera with heading ``phi`` (rad), camera axes in world coordinates::

    R_wc(phi) = [[cos phi, 0, -sin phi],
                 [0,       1,  0      ],
                 [sin phi, 0,  cos phi]]

so the optical axis (third column) is ``(-sin phi, 0, cos phi)``. A world point ``P`` (metres)
seen from a camera centred at ``C`` has camera coordinates ``X = R_wc^T (P - C)``, depth
``X_z`` (metres along the optical axis) and pixel coordinates::

    (u, v, 1)^T ~ K X,     K = [[f mx, s, x0], [0, f my, y0], [0, 0, 1]]

i.e. ``u = fx X_x / X_z + s X_y / X_z + cx``, ``v = fy X_y / X_z + cy`` with ``fx = f mx``,
``fy = f my`` (px), ``s`` the skew (px) and ``(cx, cy) = (x0, y0)`` the principal point (px).
Normalized homogeneous image points are ``p = K^-1 (u, v, 1)^T = (X_x / X_z, X_y / X_z, 1)``.

Pixel coordinates follow the method's convention: they are centred on the (true) principal
point, so the reference 640 x 480 image spans ``u in [-320, 320)``, ``v in [-240, 240)``. A
camera can be given another image origin (``origin_px``, e.g. ``(0, 0)`` for the usual corner
origin) without changing any formula.

Random functions take an ``np.random.Generator`` or an integer seed; there is no hidden global
state.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from epihome.errors import InvalidParameterError

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
FieldOfView = Literal["unbounded", "image"]
RngLike = np.random.Generator | int

#: Smallest depth (metres) at which a point counts as in front of a camera.
MIN_DEPTH_M = 1e-9


def as_generator(rng: RngLike) -> np.random.Generator:
    """Return ``rng`` itself if it is a ``np.random.Generator``, else ``default_rng(rng)``.

    An integer is a seed. ``None`` is refused so that every random draw is reproducible.
    """
    if isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool):
        if rng < 0:
            raise InvalidParameterError(f"seed must be a non-negative integer, got {rng!r}")
        return np.random.default_rng(int(rng))
    raise InvalidParameterError(
        f"rng must be a numpy.random.Generator or an integer seed, got {rng!r}; "
        "pass e.g. np.random.default_rng(0) or 0"
    )


def camera_rotation(phi: ArrayLike) -> FloatArray:
    """Camera orientation ``R_wc(phi)`` (camera axes in world coordinates), shape ``(..., 3, 3)``.

    ``R_wc(phi) = [[cos phi, 0, -sin phi], [0, 1, 0], [sin phi, 0, cos phi]]`` (phi in rad); a
    batch of headings gives a batch of rotations.
    """
    phi = np.asarray(phi, dtype=float)
    c, s = np.cos(phi), np.sin(phi)
    zero, one = np.zeros_like(phi), np.ones_like(phi)
    return np.stack(
        [
            np.stack([c, zero, -s], axis=-1),
            np.stack([zero, one, zero], axis=-1),
            np.stack([s, zero, c], axis=-1),
        ],
        axis=-2,
    )


def _positive_finite(value: float, name: str, unit: str) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InvalidParameterError(f"{name} must be a number ({unit}), got {value!r}") from None
    if not np.isfinite(x) or x <= 0.0:
        raise InvalidParameterError(f"{name} must be a finite positive number ({unit}), got {x!r}")
    return x


def _finite(value: float, name: str, unit: str) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InvalidParameterError(f"{name} must be a number ({unit}), got {value!r}") from None
    if not np.isfinite(x):
        raise InvalidParameterError(f"{name} must be finite ({unit}), got {x!r}")
    return x


def _as_points(points: ArrayLike, dim: int, name: str) -> FloatArray:
    p = np.asarray(points, dtype=float)
    if p.ndim == 1 and p.shape == (dim,):
        p = p[None, :]
    if p.ndim != 2 or p.shape[1] != dim:
        raise InvalidParameterError(f"{name} must have shape (N, {dim}), got shape {p.shape}")
    return p


@dataclass(frozen=True, eq=False)
class PinholeCamera:
    r"""Pinhole camera ``K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` (px) with an image size.

    Attributes:
        K: intrinsic matrix (px), read-only ``(3, 3)`` array, upper triangular, ``K[2,2] = 1``.
        width, height: image size (px).
        focal_mm: focal length (mm) when known (cameras built by :meth:`from_focal_mm`); then
            ``fx / focal_mm`` and ``fy / focal_mm`` are the pixel densities (px/mm).
        origin_px: pixel coordinates ``(u_min, v_min)`` of the image corner; ``None`` (default)
            means the method's centred convention ``(-width / 2, -height / 2)``. The image spans
            ``u in [u_min, u_min + width)``, ``v in [v_min, v_min + height)``.
    """

    K: FloatArray
    width: float
    height: float
    focal_mm: float | None = None
    origin_px: tuple[float, float] | None = field(default=None)

    def __post_init__(self) -> None:
        K = np.array(self.K, dtype=float)
        if K.shape != (3, 3):
            raise InvalidParameterError(f"K must be a 3 x 3 matrix, got shape {K.shape}")
        if not np.all(np.isfinite(K)):
            raise InvalidParameterError(f"K must be finite, got {K.tolist()}")
        if K[1, 0] != 0.0 or K[2, 0] != 0.0 or K[2, 1] != 0.0 or K[2, 2] != 1.0:
            raise InvalidParameterError(
                "K must be upper triangular with K[2, 2] = 1, i.e. "
                f"[[fx, s, cx], [0, fy, cy], [0, 0, 1]]; got {K.tolist()}"
            )
        _positive_finite(K[0, 0], "fx = K[0, 0] (focal length times px/mm)", "px")
        _positive_finite(K[1, 1], "fy = K[1, 1] (focal length times px/mm)", "px")
        K.setflags(write=False)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "width", _positive_finite(self.width, "width", "px"))
        object.__setattr__(self, "height", _positive_finite(self.height, "height", "px"))
        if self.focal_mm is not None:
            object.__setattr__(self, "focal_mm", _positive_finite(self.focal_mm, "focal_mm", "mm"))
        if self.origin_px is None:
            origin = (-0.5 * self.width, -0.5 * self.height)
        else:
            if len(self.origin_px) != 2:
                raise InvalidParameterError(
                    f"origin_px must be (u_min, v_min) in px, got {self.origin_px!r}"
                )
            origin = (
                _finite(self.origin_px[0], "origin_px[0] (u_min)", "px"),
                _finite(self.origin_px[1], "origin_px[1] (v_min)", "px"),
            )
        object.__setattr__(self, "origin_px", origin)

    # ----------------------------------------------------------------------------- constructors
    @classmethod
    def from_focal_mm(
        cls,
        focal_mm: float,
        px_per_mm_x: float,
        px_per_mm_y: float,
        skew: float = 0.0,
        x0: float = 0.0,
        y0: float = 0.0,
        *,
        width: float,
        height: float,
        origin_px: tuple[float, float] | None = None,
    ) -> PinholeCamera:
        """Camera from the focal length ``f`` (mm) and pixel densities ``mx, my`` (px/mm).

        ``K = [[f mx, skew, x0], [0, f my, y0], [0, 0, 1]]`` (skew, x0, y0 in px).
        """
        f = _positive_finite(focal_mm, "focal_mm", "mm")
        mx = _positive_finite(px_per_mm_x, "px_per_mm_x", "px/mm")
        my = _positive_finite(px_per_mm_y, "px_per_mm_y", "px/mm")
        s = _finite(skew, "skew", "px")
        cx = _finite(x0, "x0", "px")
        cy = _finite(y0, "y0", "px")
        K = np.array([[f * mx, s, cx], [0.0, f * my, cy], [0.0, 0.0, 1.0]])
        return cls(K, width, height, focal_mm=f, origin_px=origin_px)

    @classmethod
    def from_intrinsics(
        cls,
        fx: float,
        fy: float,
        cx: float,
        cy: float,
        width: float,
        height: float,
        skew: float = 0.0,
        *,
        origin_px: tuple[float, float] | None = None,
    ) -> PinholeCamera:
        """Camera from ``fx, fy`` (px), principal point ``cx, cy`` (px) and skew (px)."""
        fx = _positive_finite(fx, "fx", "px")
        fy = _positive_finite(fy, "fy", "px")
        K = np.array(
            [
                [fx, _finite(skew, "skew", "px"), _finite(cx, "cx", "px")],
                [0.0, fy, _finite(cy, "cy", "px")],
                [0.0, 0.0, 1.0],
            ]
        )
        return cls(K, width, height, origin_px=origin_px)

    @classmethod
    def reference(cls) -> PinholeCamera:
        """The published simulation camera (method.md section 5).

        ``f = 6 mm``, ``mx = 640/6``, ``my = 480/6`` px/mm, so ``f mx = 640``, ``f my = 480`` px,
        ``s = x0 = y0 = 0``; image ``640 x 480`` centred on the principal point
        (``u in [-320, 320)``, ``v in [-240, 240)``). Horizontal half field of view
        ``atan(320 / 640) = 26.6 deg``.
        """
        return cls.from_focal_mm(
            6.0, 640.0 / 6.0, 480.0 / 6.0, 0.0, 0.0, 0.0, width=640.0, height=480.0
        )

    def with_errors(
        self, focal_mm: float | None = None, x0: float | None = None, y0: float | None = None
    ) -> PinholeCamera:
        """The controller's *wrong* K for calibration-error experiments.

        ``focal_mm`` replaces the focal length at the same pixel densities (``fx -> fx f'/f``,
        ``fy -> fy f'/f``; needs a camera with a known ``focal_mm``); ``x0``, ``y0`` (px) replace
        the principal point (absolute values, e.g. ``x0 = 10`` while the truth is 0). Skew, image
        size and image origin are kept (same sensor).
        """
        K = np.array(self.K)
        f_new = self.focal_mm
        if focal_mm is not None:
            if self.focal_mm is None:
                raise InvalidParameterError(
                    "with_errors(focal_mm=...) needs a camera with a known focal length; "
                    "build it with PinholeCamera.from_focal_mm"
                )
            f_new = _positive_finite(focal_mm, "focal_mm", "mm")
            K[0, 0] *= f_new / self.focal_mm
            K[1, 1] *= f_new / self.focal_mm
        if x0 is not None:
            K[0, 2] = _finite(x0, "x0", "px")
        if y0 is not None:
            K[1, 2] = _finite(y0, "y0", "px")
        return PinholeCamera(K, self.width, self.height, focal_mm=f_new, origin_px=self.origin_px)

    # ----------------------------------------------------------------------------- properties
    @property
    def K_inv(self) -> FloatArray:
        """``K^-1`` in closed form: ``[[1/fx, -s/(fx fy), (s cy - cx fy)/(fx fy)], [0, 1/fy,
        -cy/fy], [0, 0, 1]]``."""
        fx, fy, s, cx, cy = self.fx, self.fy, self.skew, self.cx, self.cy
        return np.array(
            [
                [1.0 / fx, -s / (fx * fy), (s * cy - cx * fy) / (fx * fy)],
                [0.0, 1.0 / fy, -cy / fy],
                [0.0, 0.0, 1.0],
            ]
        )

    @property
    def fx(self) -> float:
        """``f mx`` (px)."""
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        """``f my`` (px)."""
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        """Principal point ``x0`` (px)."""
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        """Principal point ``y0`` (px)."""
        return float(self.K[1, 2])

    @property
    def skew(self) -> float:
        """Skew ``s`` (px)."""
        return float(self.K[0, 1])

    @property
    def px_per_mm(self) -> tuple[float, float] | None:
        """Pixel densities ``(mx, my) = (fx, fy) / focal_mm`` (px/mm), or None if f unknown."""
        if self.focal_mm is None:
            return None
        return (self.fx / self.focal_mm, self.fy / self.focal_mm)

    @property
    def size(self) -> tuple[float, float]:
        """``(width, height)`` (px)."""
        return (self.width, self.height)

    @property
    def bounds_px(self) -> tuple[float, float, float, float]:
        """``(u_min, u_max, v_min, v_max)`` (px); the image is ``[u_min, u_max) x [v_min,
        v_max)``."""
        u0, v0 = self.origin_px  # type: ignore[misc]
        return (u0, u0 + self.width, v0, v0 + self.height)

    def __repr__(self) -> str:
        f = "" if self.focal_mm is None else f", focal_mm={self.focal_mm:g}"
        return (
            f"PinholeCamera(fx={self.fx:g}, fy={self.fy:g}, cx={self.cx:g}, cy={self.cy:g}, "
            f"skew={self.skew:g}, size={self.width:g}x{self.height:g}{f})"
        )

    # ----------------------------------------------------------------------------- imaging
    def project(
        self, points_world: ArrayLike, position: ArrayLike, phi: float
    ) -> tuple[FloatArray, FloatArray]:
        """Project world points (metres) into this camera at ``position`` with heading ``phi``.

        ``X = R_wc(phi)^T (P - C)``; returns ``uv`` (N, 2) px with ``u = fx X_x/X_z + s X_y/X_z +
        cx``, ``v = fy X_y/X_z + cy``, and ``depth = X_z`` (N,) metres. The position may have any
        height (e.g. the virtual view at ``(0, Y, 0)``). Points behind the camera get a (mirrored)
        projection and a negative depth: filter with :meth:`visible`. ``uv`` is NaN where the
        depth is exactly 0.
        """
        P = _as_points(points_world, 3, "points_world")
        C = np.asarray(position, dtype=float)
        if C.shape != (3,):
            raise InvalidParameterError(
                f"position must be a 3-vector (x, y, z) in metres, got shape {C.shape}"
            )
        phi_f = _finite(phi, "phi", "rad")
        X = (P - C) @ camera_rotation(phi_f)  # row i = (R^T (P_i - C))^T
        depth = X[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = X[:, :2] / np.where(depth == 0.0, np.nan, depth)[:, None]
        uv = xy @ self.K[:2, :2].T + self.K[:2, 2]
        return uv, depth

    def project_pose(
        self, points_world: ArrayLike, pose: ArrayLike
    ) -> tuple[FloatArray, FloatArray]:
        """:meth:`project` for a robot pose ``(x, z, phi)`` (m, m, rad): camera at ``(x, 0, z)``."""
        p = np.asarray(pose, dtype=float)
        if p.shape != (3,):
            raise InvalidParameterError(f"pose must be (x, z, phi), got shape {p.shape}")
        return self.project(points_world, np.array([p[0], 0.0, p[1]]), float(p[2]))

    def normalize(self, uv: ArrayLike) -> FloatArray:
        """Normalized homogeneous points ``K^-1 (u, v, 1)^T`` (N, 3), third coordinate 1."""
        q = _as_points(uv, 2, "uv")
        homog = np.column_stack([q, np.ones(len(q))])
        out = homog @ self.K_inv.T
        out[:, 2] = 1.0
        return out

    def denormalize(self, points: ArrayLike) -> FloatArray:
        """Pixels ``uv`` (N, 2) of normalized points: ``(u, v, 1) ~ K p``.

        ``points`` is (N, 3) homogeneous (divided by its third coordinate) or (N, 2) ``(x, y)``.
        """
        p = np.asarray(points, dtype=float)
        if p.ndim == 2 and p.shape[1] == 3:
            with np.errstate(divide="ignore", invalid="ignore"):
                xy = p[:, :2] / p[:, 2:3]
        else:
            xy = _as_points(p, 2, "points")
        return xy @ self.K[:2, :2].T + self.K[:2, 2]

    def in_image(self, uv: ArrayLike) -> BoolArray:
        """True where ``uv`` (px) lies in ``[u_min, u_max) x [v_min, v_max)``."""
        q = _as_points(uv, 2, "uv")
        u_min, u_max, v_min, v_max = self.bounds_px
        with np.errstate(invalid="ignore"):
            return (q[:, 0] >= u_min) & (q[:, 0] < u_max) & (q[:, 1] >= v_min) & (q[:, 1] < v_max)

    def visible(
        self,
        uv: ArrayLike,
        depth: ArrayLike,
        fov: FieldOfView = "unbounded",
        min_depth_m: float = MIN_DEPTH_M,
    ) -> BoolArray:
        """Which projected points are observed.

        ``"unbounded"`` (the published simulations): in front of the camera, ``depth >
        min_depth_m``, and finite ``uv``. ``"image"`` (realistic): additionally inside the image
        bounds (:meth:`in_image`).
        """
        q = _as_points(uv, 2, "uv")
        d = np.asarray(depth, dtype=float).reshape(-1)
        if d.shape[0] != q.shape[0]:
            raise InvalidParameterError(
                f"uv has {q.shape[0]} points but depth has {d.shape[0]} entries"
            )
        with np.errstate(invalid="ignore"):
            mask = np.isfinite(d) & (d > min_depth_m) & np.all(np.isfinite(q), axis=1)
        if fov == "image":
            mask &= self.in_image(q)
        elif fov != "unbounded":
            raise InvalidParameterError(f"fov must be 'unbounded' or 'image', got {fov!r}")
        return mask

    def add_noise(self, uv: ArrayLike, sigma_px: float, rng: RngLike) -> FloatArray:
        """``uv + sigma_px * N(0, I)``: isotropic Gaussian pixel noise (px), seeded by ``rng``."""
        q = _as_points(uv, 2, "uv")
        sigma = float(sigma_px)
        if not np.isfinite(sigma) or sigma < 0.0:
            raise InvalidParameterError(
                f"sigma_px must be a finite non-negative number of pixels, got {sigma_px!r}"
            )
        gen = as_generator(rng)
        return q + sigma * gen.standard_normal(q.shape)

    def add_outliers(
        self, uv: ArrayLike, fraction: float, rng: RngLike
    ) -> tuple[FloatArray, BoolArray]:
        """Replace ``round(fraction * N)`` points, chosen at random without replacement, by
        positions uniform over the image ``[u_min, u_max) x [v_min, v_max)``.

        Returns the new ``uv`` (N, 2) px and the boolean outlier mask (N,).
        """
        q = _as_points(uv, 2, "uv")
        frac = float(fraction)
        if not np.isfinite(frac) or frac < 0.0 or frac > 1.0:
            raise InvalidParameterError(f"fraction must be in [0, 1], got {fraction!r}")
        gen = as_generator(rng)
        n = q.shape[0]
        n_out = int(round(frac * n))
        idx = gen.choice(n, size=n_out, replace=False)
        mask = np.zeros(n, dtype=bool)
        mask[idx] = True
        u_min, u_max, v_min, v_max = self.bounds_px
        out = q.copy()
        out[idx, 0] = gen.uniform(u_min, u_max, size=n_out)
        out[idx, 1] = gen.uniform(v_min, v_max, size=n_out)
        return out, mask
