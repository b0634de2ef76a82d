r"""Pinhole camera of the method (docs/method.md sections 1 and 5).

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

Lens distortion (optional, :mod:`epihome.perception.lens`): a camera with a
:class:`~epihome.perception.lens.Distortion` ``D`` images the normalized point ``xn = (X_x / X_z,
X_y / X_z)`` at ``(u, v, 1) ~ K (D.distort(xn), 1)``, and :meth:`PinholeCamera.normalize` inverts
this (``K^-1``, then ``D.undistort``). Without distortion (the default) every formula above
holds as written. Real calibrations come from ROS ``camera_info`` (:meth:`PinholeCamera.
from_camera_info`, :func:`load_camera_info_yaml`) or OpenCV files
(:func:`load_opencv_calibration`); they use the corner pixel origin ``(0, 0)``.

Mounting (optional, :class:`Mount`): a camera pitched or rolled on the robot. The method's
frames are those of a *level* camera (``y`` the normal of the plane of motion); a camera with a
mount of rotation ``R`` (level-from-camera: its columns are the camera axes in level
coordinates) sees a level-frame point ``X_L`` at camera coordinates ``X = R^T X_L``, and
:meth:`PinholeCamera.normalize` returns the level ray ``R K^-1 (u, v, 1)^T`` rescaled to a third
coordinate of 1 (the derotated point), so every stage after the camera works in the level
frame unchanged. Without a mount (the default) every formula above holds as written, to the bit.

Random functions take an ``np.random.Generator`` or an integer seed; there is no hidden global
state.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from epihome.checks import check_fields, checked, float_array, number
from epihome.errors import InvalidParameterError
from epihome.perception.lens import Distortion, canonical_model

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
FieldOfView = Literal["unbounded", "image"]
RngLike = np.random.Generator | int

#: Smallest depth (metres) at which a point counts as in front of a camera.
MIN_DEPTH_M = 1e-9
#: :meth:`PinholeCamera.check_plausible`: bounds on the half field of view of the pinhole (deg),
#: the skew against fx, and the factor by which the distortion may scale a normalized radius.
MIN_HALF_FOV_DEG, MAX_HALF_FOV_DEG = 0.5, 85.0
MAX_SKEW_RATIO = 0.1
MAX_DISTORTION_RATIO = 10.0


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


#: A mount angle (deg): finite and strictly inside (-90, 90); at 90 the level forward axis is
#: in the image plane and no level ray is defined.
MOUNT_ANGLE_CHECK = number("deg", lo=-90.0, hi=90.0, lo_open=True, hi_open=True, example="6")


@dataclass(frozen=True)
class Mount:
    r"""How the camera sits on the robot, relative to a level camera (deg).

    ``pitch_deg`` > 0: pitched **down** (the optical axis towards the floor); ``roll_deg`` > 0:
    rolled about the optical axis so that the image's right side goes **down** (the scene turns
    anticlockwise in the image). Both as ROS REP 103 sees ``base_link -> camera`` (pitch about
    ``base_link`` y = left, nose down positive; roll about the forward axis, left side up
    positive), beyond the fixed axis swap to the optical frame (x right, y down, z forward).

    ``R`` (level-from-camera, columns = the camera axes in the level frame, whose ``y`` is the
    plane's normal pointing down and ``z`` the robot's forward axis)::

        R = R_x(-pitch) R_z(roll),
        R_x(-p) = [[1, 0, 0], [0, cos p, sin p], [0, -sin p, cos p]],
        R_z(r)  = [[cos r, -sin r, 0], [sin r, cos r, 0], [0, 0, 1]]

    so the optical axis is ``(0, sin p, cos p)`` (down and forward) and, in ROS terms,
    ``R = S^T R_rpy(roll, pitch, 0) S`` with ``S`` the axis swap ``base_link -> optical``.
    A level-frame point ``X_L`` (m) has camera coordinates ``X = R^T X_L``; a level point on
    the horizon straight ahead images at ``v = cy - fy tan(pitch)`` (above the centre) when the
    roll is 0, and a floor point ``h`` below the camera at distance ``d`` ahead at
    ``v = cy + fy tan(atan(h / d) - pitch)``. Yaw of the camera on the robot is not modelled.
    """

    pitch_deg: float = checked(0.0, MOUNT_ANGLE_CHECK)
    roll_deg: float = checked(0.0, MOUNT_ANGLE_CHECK)

    def __post_init__(self) -> None:
        check_fields(self)

    @property
    def R(self) -> FloatArray:
        """Level-from-camera rotation ``R_x(-pitch) R_z(roll)`` (3, 3)."""
        return mount_rotation(self.pitch_deg, self.roll_deg)

    @property
    def is_level(self) -> bool:
        """Both angles exactly 0 (the camera behaves as one without a mount)."""
        return self.pitch_deg == 0.0 and self.roll_deg == 0.0

    @classmethod
    def of(cls, value: Mount | None) -> Mount | None:
        """``value`` if a :class:`Mount` or None, else a clear error."""
        if value is None or isinstance(value, Mount):
            return value
        raise InvalidParameterError(
            f"mount must be an epihome.perception.camera.Mount or None, got {value!r}; build it "
            "with Mount(pitch_deg=6.0, roll_deg=0.0)"
        )


def mount_rotation(pitch_deg: ArrayLike, roll_deg: ArrayLike = 0.0) -> FloatArray:
    """``R_x(-pitch) R_z(roll)`` of :class:`Mount` (level-from-camera), shape ``(..., 3, 3)``
    for a batch of angles (deg); no checks (the unit of :class:`Mount` and of the simulator's
    pitch oscillation)."""
    p = np.radians(np.asarray(pitch_deg, dtype=float))
    r = np.radians(np.asarray(roll_deg, dtype=float))
    p, r = np.broadcast_arrays(p, r)
    cp, sp, cr, sr = np.cos(p), np.sin(p), np.cos(r), np.sin(r)
    zero = np.zeros_like(p)
    # R_x(-p) @ R_z(r), multiplied out
    return np.stack(
        [
            np.stack([cr, -sr, zero], axis=-1),
            np.stack([cp * sr, cp * cr, sp], axis=-1),
            np.stack([-sp * sr, -sp * cr, cp], axis=-1),
        ],
        axis=-2,
    )


def _positive_finite(value: float, name: str, unit: str) -> float:
    return _finite(value, name, unit, positive=True)


def _finite(value: float, name: str, unit: str, positive: bool = False) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InvalidParameterError(f"{name} must be a number ({unit}), got {value!r}") from None
    if not np.isfinite(x) or (positive and x <= 0.0):
        what = "a finite positive number" if positive else "finite"
        raise InvalidParameterError(f"{name} must be {what} ({unit}), got {x!r}")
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
        distortion: lens distortion (:class:`~epihome.perception.lens.Distortion`) applied in
            normalized coordinates between the pinhole ray and ``K``; ``None`` (default): an
            ideal pinhole, bit-identical to a camera without this attribute.
        mount: pitch and roll of the camera on the robot (:class:`Mount`). With one,
            :meth:`normalize` returns rays in the robot's level frame, :meth:`project` and
            :meth:`denormalize` take level-frame points (module docstring); ``None`` (default)
            and a level mount: as without this attribute, to the bit.
    """

    K: FloatArray
    width: float
    height: float
    focal_mm: float | None = None
    origin_px: tuple[float, float] | None = field(default=None)
    distortion: Distortion | None = None
    mount: Mount | None = None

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
        if self.distortion is not None and not isinstance(self.distortion, Distortion):
            raise InvalidParameterError(
                "distortion must be an epihome.perception.lens.Distortion or None, got "
                f"{self.distortion!r}; build it with Distortion('plumb_bob', (k1, k2, p1, p2, k3))"
            )
        Mount.of(self.mount)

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
        distortion: Distortion | None = None,
        mount: Mount | None = None,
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
        return cls(
            K, width, height, focal_mm=f, origin_px=origin_px, distortion=distortion, mount=mount
        )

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
        distortion: Distortion | None = None,
        mount: Mount | None = None,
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
        return cls(K, width, height, origin_px=origin_px, distortion=distortion, mount=mount)

    @classmethod
    def from_camera_info(
        cls,
        K: ArrayLike,
        D: ArrayLike,
        distortion_model: str,
        width: float,
        height: float,
        *,
        origin_px: tuple[float, float] = (0.0, 0.0),
        check: bool = True,
        mount: Mount | None = None,
    ) -> PinholeCamera:
        """Camera from the fields of a ROS ``sensor_msgs/CameraInfo``.

        ``K``: the 9 numbers of ``camera_info.K`` (row-major ``[fx, s, cx, 0, fy, cy, 0, 0,
        1]``, px; a 3 x 3 array is accepted too); ``D``, ``distortion_model``: the distortion
        (``plumb_bob``, ``rational_polynomial``, ``equidistant``, ``none``; an empty model with
        no or all-zero coefficients means ``none``); ``width``, ``height``: image size (px).
        The pixel origin is the image corner ``(0, 0)`` as in ROS (override with
        ``origin_px``). ``R`` and ``P`` of the message (rectification, stereo) are not used: the
        camera images raw (unrectified) pixels. An uncalibrated ``camera_info`` (``K`` all
        zero, ``fx = 0`` or ``fy = 0``) is refused, and so (``check``, default on) is a model
        no real camera has (:meth:`check_plausible`: the loaders of YAML and OpenCV files and
        the ROS node all come through here). ``camera_info`` carries no mounting: give the
        rotation of the ``base_link -> camera optical frame`` transform as ``mount``.
        """
        k = float_array(K, "camera_info K must be 9 numbers (row-major 3 x 3)")
        if k.size != 9 or k.ndim not in (1, 2) or (k.ndim == 2 and k.shape != (3, 3)):
            raise InvalidParameterError(
                f"camera_info K must be 9 numbers (row-major 3 x 3), got shape {k.shape}: "
                f"{k.tolist()}"
            )
        k = k.reshape(3, 3)
        if not np.all(np.isfinite(k)):
            raise InvalidParameterError(
                f"camera_info K must be finite, got {k.reshape(-1).tolist()}; recalibrate"
            )
        if k[0, 0] == 0.0 or k[1, 1] == 0.0:
            raise InvalidParameterError(
                f"camera_info K has fx = K[0] = {k[0, 0]:g}, fy = K[4] = {k[1, 1]:g}: the camera "
                "is uncalibrated (drivers publish K = 0 until a calibration is loaded); calibrate "
                "it (ROS camera_calibration) and load the YAML with load_camera_info_yaml"
            )
        for value, name in ((width, "width"), (height, "height")):
            try:
                ok = float(value) > 0.0 and np.isfinite(float(value))
            except (TypeError, ValueError):
                ok = False
            if not ok:
                raise InvalidParameterError(
                    f"camera_info {name} must be the image {name} in px (> 0), got {value!r}; "
                    f"set image_{name} to the size of the calibrated images"
                )
        camera = cls(
            k,
            width,
            height,
            origin_px=origin_px,
            distortion=_camera_info_distortion(distortion_model, D),
            mount=mount,
        )
        return camera.check_plausible() if check else camera

    @classmethod
    def from_camera_info_msg(cls, msg: Any) -> PinholeCamera:
        """:meth:`from_camera_info` of a ``sensor_msgs/CameraInfo`` message object (ROS 2
        fields ``k, d, distortion_model, width, height`` or ROS 1 ``K, D, ...``)."""
        try:
            k = msg.k if hasattr(msg, "k") else msg.K
            d = msg.d if hasattr(msg, "d") else msg.D
            return cls.from_camera_info(
                k, d, msg.distortion_model, float(msg.width), float(msg.height)
            )
        except AttributeError as exc:
            raise InvalidParameterError(
                f"not a sensor_msgs/CameraInfo message ({exc}); pass one with fields k (or K), "
                "d (or D), distortion_model, width, height"
            ) from None

    @classmethod
    def reference(cls) -> PinholeCamera:
        """The published simulation camera (docs/method.md section 5).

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
        size, image origin, lens distortion and mount are kept (same sensor, same robot).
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
        return PinholeCamera(
            K,
            self.width,
            self.height,
            focal_mm=f_new,
            origin_px=self.origin_px,
            distortion=self.distortion,
            mount=self.mount,
        )

    def with_mount(self, mount: Mount | None) -> PinholeCamera:
        """This camera with another mount (None: level); everything else is kept."""
        return dataclasses.replace(self, mount=Mount.of(mount))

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

    @property
    def _mount_R(self) -> FloatArray | None:
        """The mount's rotation if it changes anything (None for no / a level mount)."""
        m = self.mount
        return None if m is None or m.is_level else m.R

    @property
    def _lens(self) -> Distortion | None:
        """The distortion if it changes anything (None for no / identity distortion)."""
        d = self.distortion
        return None if d is None or d.is_identity else d

    def __repr__(self) -> str:
        f = "" if self.focal_mm is None else f", focal_mm={self.focal_mm:g}"
        if self.distortion is not None:
            f += f", distortion={self.distortion.model}{list(self.distortion.coefficients)}"
        if self.mount is not None:
            f += f", mount=(pitch {self.mount.pitch_deg:g} deg, roll {self.mount.roll_deg:g} deg)"
        return (
            f"PinholeCamera(fx={self.fx:g}, fy={self.fy:g}, cx={self.cx:g}, cy={self.cy:g}, "
            f"skew={self.skew:g}, size={self.width:g}x{self.height:g}{f})"
        )

    # ----------------------------------------------------------------------------- checks
    def check_plausible(self) -> PinholeCamera:
        """Refuse a camera model that cannot describe a real camera; return ``self`` if it can.

        Run on every model that comes from outside (``camera_info``, a YAML or OpenCV file,
        ``--fx ...`` flags) before it images anything: the constructors alone accept any
        finite ``K``, so that experiments can hand a controller a deliberately wrong one.
        Raises :class:`~epihome.errors.InvalidParameterError` naming every failed condition:

        * focal lengths: the pinhole half field of view ``atan((W / 2) / fx)`` (and
          ``atan((H / 2) / fy)``) between ``MIN_HALF_FOV_DEG`` (0.5) and ``MAX_HALF_FOV_DEG``
          (85), i.e. ``0.044 W <= fx <= 57 W``; ``fy / fx`` within ``[1/2, 2]``;
        * principal point inside the image (``[u_min, u_max] x [v_min, v_max]``);
        * skew ``|s| <= MAX_SKEW_RATIO fx`` (0.1, an axis angle of 5.7 deg);
        * distortion, on a grid of ``64`` rays from the principal point to the image border,
          ``48`` pixels each: every pixel undistorts (inside the model's valid domain), the
          undistorted radius increases strictly along each ray (the radial map is monotonic,
          so no two pixels see one ray), distorting it again gives the pixel back within
          0.05 px, and no pixel's normalized radius changes by more than a factor
          ``MAX_DISTORTION_RATIO`` (10) either way.
        """
        fails = []
        u_min, u_max, v_min, v_max = self.bounds_px
        for f, extent, name in ((self.fx, self.width, "fx"), (self.fy, self.height, "fy")):
            half = math.degrees(math.atan(0.5 * extent / f))
            if not MIN_HALF_FOV_DEG <= half <= MAX_HALF_FOV_DEG:
                lo = 0.5 * extent / math.tan(math.radians(MAX_HALF_FOV_DEG))
                hi = 0.5 * extent / math.tan(math.radians(MIN_HALF_FOV_DEG))
                fails.append(
                    f"{name} = {f:g} px gives a half field of view of {half:.3g} deg over "
                    f"{extent:g} px (a real lens: {lo:.3g} <= {name} <= {hi:.3g} px)"
                )
        if not 0.5 <= self.fy / self.fx <= 2.0:
            fails.append(f"fy / fx = {self.fy / self.fx:.3g} (pixels that unequal: 0.5 to 2)")
        if not (u_min <= self.cx <= u_max and v_min <= self.cy <= v_max):
            fails.append(
                f"the principal point ({self.cx:g}, {self.cy:g}) px is outside the image "
                f"[{u_min:g}, {u_max:g}] x [{v_min:g}, {v_max:g}]"
            )
        if abs(self.skew) > MAX_SKEW_RATIO * self.fx:
            fails.append(
                f"skew = {self.skew:g} px is more than {MAX_SKEW_RATIO:g} fx = "
                f"{MAX_SKEW_RATIO * self.fx:g} px"
            )
        if not fails and self._lens is not None:  # of the sensor itself, not the level rays
            fails += dataclasses.replace(self, mount=None)._distortion_failures()
        if fails:
            raise InvalidParameterError(
                f"implausible camera model {self!r}: " + "; ".join(fails)
                + ". Recalibrate, or check the units and the order of the numbers"
            )  # fmt: skip
        return self

    def _distortion_failures(self) -> list[str]:
        """The distortion conditions of :meth:`check_plausible` (a list of what fails)."""
        u_min, u_max, v_min, v_max = self.bounds_px
        cx, cy = self.cx, self.cy
        a = np.linspace(0.0, 2.0 * np.pi, 64, endpoint=False)
        d = np.column_stack([np.cos(a), np.sin(a)])
        with np.errstate(divide="ignore"):  # length of each ray from (cx, cy) to the border
            tx = np.where(d[:, 0] > 0, (u_max - cx) / d[:, 0], (u_min - cx) / d[:, 0])
            ty = np.where(d[:, 1] > 0, (v_max - cy) / d[:, 1], (v_min - cy) / d[:, 1])
        reach = np.minimum(np.abs(tx), np.abs(ty))
        s = np.linspace(1.0 / 48.0, 1.0, 48)
        uv = np.array([cx, cy]) + (reach[:, None, None] * s[None, :, None]) * d[:, None, :]
        uv = uv.reshape(-1, 2)
        xn = self.normalize(uv)[:, :2]
        xd = (np.column_stack([uv, np.ones(len(uv))]) @ self.K_inv.T)[:, :2]
        bad = ~np.isfinite(xn).all(axis=1)
        if bad.any():
            u, v = uv[np.argmax(bad)]
            return [
                f"the {self.distortion.model} distortion {list(self.distortion.coefficients)} "
                f"cannot be inverted at {int(bad.sum())} of {len(uv)} pixels sampled across "
                f"the image (e.g. ({u:.0f}, {v:.0f}) px): the model folds back inside the image"
            ]
        fails = []
        rn = np.hypot(xn[:, 0], xn[:, 1]).reshape(len(a), len(s))
        if not np.all(np.diff(rn, axis=1) > 0.0):
            fails.append(
                f"the {self.distortion.model} distortion is not monotonic across the image "
                "(two pixels on one ray from the principal point see the same direction)"
            )
        back = self.denormalize(xn)
        err = np.max(np.hypot(*(back - uv).T))
        if not err <= 0.05:
            fails.append(f"undistorting and distorting again moves a pixel by {err:.3g} px")
        ratio = rn.reshape(-1) / np.hypot(xd[:, 0], xd[:, 1])
        if not (1.0 / MAX_DISTORTION_RATIO <= ratio.min() and ratio.max() <= MAX_DISTORTION_RATIO):
            fails.append(
                f"the distortion scales normalized radii by {ratio.min():.3g} to "
                f"{ratio.max():.3g} across the image (a real lens: within "
                f"{1 / MAX_DISTORTION_RATIO:g} to {MAX_DISTORTION_RATIO:g})"
            )
        return fails

    # ----------------------------------------------------------------------------- imaging
    def project(
        self, points_world: ArrayLike, position: ArrayLike, phi: float
    ) -> tuple[FloatArray, FloatArray]:
        """Project world points (metres) into this camera at ``position`` with heading ``phi``.

        ``X = R_wc(phi)^T (P - C)``; returns ``uv`` (N, 2) px with ``u = fx X_x/X_z + s X_y/X_z +
        cx``, ``v = fy X_y/X_z + cy``, and ``depth = X_z`` (N,) metres. The position may have any
        height (e.g. the virtual view at ``(0, Y, 0)``). Points behind the camera get a (mirrored)
        projection and a negative depth: filter with :meth:`visible`. ``uv`` is NaN where the
        depth is exactly 0. With a distortion the normalized point is distorted before ``K``:
        ``(u, v, 1) ~ K (distort(X_x/X_z, X_y/X_z), 1)``, and ``uv`` is NaN outside the model's
        valid domain (:meth:`~epihome.perception.lens.Distortion.in_domain`, where the
        polynomial folds back and would image the point at a wrong place).

        With a :class:`Mount` of rotation ``R``, ``R_wc(phi)`` places the *level* frame (the
        robot's) and the camera sees ``X = R^T R_wc(phi)^T (P - C)``; ``depth`` is the
        camera's own ``X_z``.
        """
        P = _as_points(points_world, 3, "points_world")
        C = np.asarray(position, dtype=float)
        if C.shape != (3,):
            raise InvalidParameterError(
                f"position must be a 3-vector (x, y, z) in metres, got shape {C.shape}"
            )
        phi_f = _finite(phi, "phi", "rad")
        X = (P - C) @ camera_rotation(phi_f)  # row i = (R^T (P_i - C))^T
        R = self._mount_R
        if R is not None:
            X = X @ R  # row i = (R_mount^T X_level_i)^T
        depth = X[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = X[:, :2] / np.where(depth == 0.0, np.nan, depth)[:, None]
        lens = self._lens
        if lens is not None:
            xy = lens.distort(xy, strict=True)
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
        """Normalized homogeneous points ``K^-1 (u, v, 1)^T`` (N, 3), third coordinate 1.

        With a distortion the result is undistorted: ``(undistort(K^-1 (u, v, 1)^T), 1)``, the
        ideal pinhole ray of the pixel; rows are NaN for pixels the model cannot invert
        (:meth:`~epihome.perception.lens.Distortion.undistort`: no convergence or outside
        the valid domain): filter them with ``np.isfinite(p).all(axis=1)``.

        With a :class:`Mount` of rotation ``R`` the ray is derotated into the level frame,
        ``x_L = R (x, y, 1)^T / (R (x, y, 1)^T)_z``; a pixel whose level ray does not point
        forward (``(R (x, y, 1)^T)_z <= MIN_DEPTH_M``: it looks behind the robot, only possible
        for ``|pitch| + half field of view >= 90 deg``) has no such point and its row is NaN,
        like a pixel the lens model cannot invert.
        """
        q = _as_points(uv, 2, "uv")
        homog = np.column_stack([q, np.ones(len(q))])
        out = homog @ self.K_inv.T
        lens = self._lens
        if lens is not None:
            out[:, :2] = lens.undistort(out[:, :2])
        out[:, 2] = 1.0
        R = self._mount_R
        if R is not None:
            ray = out @ R.T
            z = ray[:, 2:3]
            with np.errstate(invalid="ignore"):
                out = ray / np.where(z > MIN_DEPTH_M, z, np.nan)
            out[:, 2] = np.where(np.isfinite(out[:, 0]), 1.0, np.nan)
        return out

    def denormalize(self, points: ArrayLike, *, lens: bool = True) -> FloatArray:
        """Pixels ``uv`` (N, 2) of normalized points: ``(u, v, 1) ~ K p``.

        ``points`` is (N, 3) homogeneous (divided by its third coordinate) or (N, 2) ``(x, y)``.
        With a distortion: ``(u, v, 1) ~ K (distort(x, y), 1)``, NaN outside the model's valid
        domain (as :meth:`project`); ``lens=False`` leaves the distortion out (an ideal pinhole
        with this ``K`` and mount). With a :class:`Mount` the points are level-frame (as
        :meth:`normalize` returns them) and are rotated into the camera first, ``X = R^T (x, y,
        1)^T``; ``uv`` is NaN where ``X_z <= MIN_DEPTH_M`` (behind the camera), so
        ``denormalize(normalize(uv)) = uv``.
        """
        p = np.asarray(points, dtype=float)
        if p.ndim == 2 and p.shape[1] == 3:
            with np.errstate(divide="ignore", invalid="ignore"):
                xy = p[:, :2] / p[:, 2:3]
        else:
            xy = _as_points(p, 2, "points")
        R = self._mount_R
        if R is not None:
            X = np.column_stack([xy, np.ones(len(xy))]) @ R  # rows (R^T x_L)^T
            z = X[:, 2:3]
            with np.errstate(invalid="ignore"):
                xy = X[:, :2] / np.where(z > MIN_DEPTH_M, z, np.nan)
        distortion = self._lens if lens else None
        if distortion is not None:
            xy = distortion.distort(xy, strict=True)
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


# --------------------------------------------------------------------------------- calibrations
#: Accepted key names in OpenCV calibration files (first found wins).
OPENCV_CAMERA_MATRIX_KEYS = ("camera_matrix", "K", "cameraMatrix")
OPENCV_DISTORTION_KEYS = ("distortion_coefficients", "D", "distCoeffs")


def _camera_info_distortion(model: Any, coefficients: ArrayLike) -> Distortion:
    """The :class:`Distortion` of ``camera_info`` ``distortion_model`` and ``D``."""
    if model is None:
        model = ""
    if not isinstance(model, str):
        raise InvalidParameterError(
            f"distortion_model must be a string (plumb_bob, rational_polynomial, equidistant), "
            f"got {model!r}"
        )
    d = float_array(coefficients, "camera_info D must be a sequence of numbers").reshape(-1)
    if model.strip() == "":
        if np.all(d == 0.0):  # also empty; NaN fails here and below
            return Distortion("none")
        raise InvalidParameterError(
            f"camera_info distortion_model is empty but D = {d.tolist()}; set distortion_model "
            "(plumb_bob for 5 coefficients, rational_polynomial for 8, equidistant for fisheye)"
        )
    return Distortion(model, d)


def _existing_file(path: str | Path, what: str) -> Path:
    p = Path(path)
    if not p.is_file():
        raise InvalidParameterError(
            f"{what} file {str(path)!r} does not exist (or is not a file); check the path"
        )
    return p


def _yaml_matrix(node: Any, key: str, shape: tuple[int, int] | None, source: str) -> FloatArray:
    """A ``{rows, cols, data}`` matrix of a camera_info YAML; ``shape=None``: a vector."""
    if not isinstance(node, dict) or "data" not in node:
        raise InvalidParameterError(
            f"{source}: {key} must be a mapping with rows, cols and data (as written by ROS "
            f"camera_calibration), got {node!r}"
        )
    data = node["data"] if node["data"] is not None else []
    data = float_array(data, f"{source}: {key}.data must be a list of numbers").reshape(-1)
    rows, cols = node.get("rows"), node.get("cols")
    if rows is not None and cols is not None:
        if not (isinstance(rows, int) and isinstance(cols, int)) or rows * cols != data.size:
            raise InvalidParameterError(
                f"{source}: {key} has rows = {rows!r}, cols = {cols!r} but {data.size} data "
                "values; fix rows/cols or data"
            )
    if shape is not None:
        if data.size != shape[0] * shape[1] or (
            rows is not None and cols is not None and (rows, cols) != shape
        ):
            raise InvalidParameterError(
                f"{source}: {key} must be {shape[0]} x {shape[1]} ({shape[0] * shape[1]} values), "
                f"got rows = {rows!r}, cols = {cols!r}, {data.size} values"
            )
        data = data.reshape(shape)
    elif rows is not None and cols is not None and min(rows, cols) > 1:
        raise InvalidParameterError(
            f"{source}: {key} must be a vector (rows or cols = 1), got {rows} x {cols}"
        )
    if not np.all(np.isfinite(data)):
        raise InvalidParameterError(
            f"{source}: {key} must be finite, got {data.reshape(-1).tolist()}; recalibrate"
        )
    return data


def _image_size(value: Any, key: str, source: str) -> float:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and value > 0
    if not ok or not np.isfinite(value):
        raise InvalidParameterError(
            f"{source}: {key} must be the image size in px (a positive number), got {value!r}; "
            "set it to the size of the calibrated images"
        )
    return float(value)


def load_camera_info_yaml(path: str | Path) -> PinholeCamera:
    """Camera of a ROS ``camera_info`` YAML (``camera_calibration`` / ``camera_info_manager``).

    Keys: ``image_width``, ``image_height``, ``camera_matrix`` ``{rows: 3, cols: 3, data: [9
    numbers, row-major]}`` (required); ``distortion_model`` and ``distortion_coefficients``
    ``{rows: 1, cols: n, data: [...]}`` (a missing model is inferred from the number of
    coefficients as :meth:`Distortion.from_opencv`; both missing: no distortion);
    ``camera_name``, ``rectification_matrix`` (3 x 3) and ``projection_matrix`` (3 x 4) are
    checked for size when present but not used (see :meth:`PinholeCamera.from_camera_info`).
    Pixel origin ``(0, 0)`` (image corner), as ROS.
    """
    import yaml

    p = _existing_file(path, "camera_info YAML")
    source = p.name
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        hint = ""
        if "opencv-matrix" in str(exc) or "%YAML:1.0" in str(exc):
            hint = "; this looks like an OpenCV FileStorage file: use load_opencv_calibration"
        raise InvalidParameterError(f"{source} is not valid YAML ({exc}){hint}") from None
    if not isinstance(data, dict):
        raise InvalidParameterError(
            f"{source} must be a YAML mapping with image_width, image_height, camera_matrix, "
            f"distortion_model, distortion_coefficients; got {type(data).__name__}"
        )
    missing = [k for k in ("image_width", "image_height", "camera_matrix") if k not in data]
    if missing:
        raise InvalidParameterError(
            f"{source} lacks {', '.join(missing)}; a ROS camera_info YAML has image_width, "
            "image_height, camera_matrix {rows, cols, data}, distortion_model, "
            "distortion_coefficients (write it with ROS camera_calibration)"
        )
    width = _image_size(data["image_width"], "image_width", source)
    height = _image_size(data["image_height"], "image_height", source)
    K = _yaml_matrix(data["camera_matrix"], "camera_matrix", (3, 3), source)
    for key, shape in (("rectification_matrix", (3, 3)), ("projection_matrix", (3, 4))):
        if data.get(key) is not None:
            _yaml_matrix(data[key], key, shape, source)
    model = data.get("distortion_model")
    if data.get("distortion_coefficients") is None:
        if model not in (None, "", "none"):
            raise InvalidParameterError(
                f"{source}: distortion_model is {model!r} but distortion_coefficients is "
                "missing; add distortion_coefficients {rows: 1, cols: n, data: [...]}"
            )
        D: FloatArray = np.zeros(0)
        model = ""
    else:
        D = _yaml_matrix(data["distortion_coefficients"], "distortion_coefficients", None, source)
    try:
        if model is None:  # not written: infer from the number of coefficients
            distortion = Distortion.from_opencv(D)
            model, D = distortion.model, np.array(distortion.coefficients)
        return PinholeCamera.from_camera_info(K.reshape(-1), D, model, width, height)
    except InvalidParameterError as exc:
        raise InvalidParameterError(f"{source}: {exc}") from None


def _fs_vector(node: Any, key: str, source: str) -> FloatArray:
    """Numbers of a cv2.FileNode: an ``opencv-matrix``, a sequence, or a ROS-style map."""
    import cv2

    try:
        if node.isMap() and "dt" in node.keys():
            m = node.mat()
            if m is None:
                raise ValueError("empty matrix")
            return np.asarray(m, dtype=float)
        if node.isMap() and "data" in node.keys():  # a ROS {rows, cols, data} matrix
            rows, cols = node.getNode("rows"), node.getNode("cols")
            values = _fs_vector(node.getNode("data"), key, source).reshape(-1)
            if not rows.empty() and not cols.empty():
                r, c = int(rows.real()), int(cols.real())
                if r * c != values.size:
                    raise InvalidParameterError(
                        f"{source}: {key} has rows = {r}, cols = {c} but {values.size} values"
                    )
                return values.reshape(r, c)
            return values
        if node.isSeq():
            return np.array([node.at(i).real() for i in range(node.size())], dtype=float)
        if node.isInt() or node.isReal():
            return np.array([node.real()], dtype=float)
    except (cv2.error, ValueError) as exc:
        raise InvalidParameterError(f"{source}: cannot read {key} as a matrix ({exc})") from None
    raise InvalidParameterError(f"{source}: {key} must be a matrix or a list of numbers")


def load_opencv_calibration(
    path: str | Path,
    *,
    model: str | None = None,
    width: float | None = None,
    height: float | None = None,
) -> PinholeCamera:
    """Camera of an OpenCV calibration file (YAML, XML or JSON written by ``cv2.FileStorage``).

    Keys: the camera matrix ``camera_matrix`` (or ``K``, ``cameraMatrix``; 3 x 3), the
    distortion ``distortion_coefficients`` (or ``D``, ``distCoeffs``; optional, none if
    missing), ``image_width`` and ``image_height`` (px; ``width``/``height`` supply them for a
    file without, and must agree with the file otherwise). Pixel origin ``(0, 0)`` (image
    corner), as OpenCV.

    The distortion model is chosen, in this order: the ``model`` argument (``plumb_bob``,
    ``rational_polynomial``, ``equidistant``/``fisheye``, ``none``); a string
    ``distortion_model`` in the file; the ``fisheye_model`` flag written by OpenCV's
    calibration sample (non-zero: ``equidistant``, 0: not fisheye); else the number of
    coefficients (:meth:`Distortion.from_opencv`: 5 plumb_bob, 8 rational_polynomial). A
    ``cv2.fisheye`` calibration writes 4 coefficients, which a 4-term plumb_bob ``(k1, k2, p1,
    p2)`` also has: such a file without a model in it is refused; pass ``model="equidistant"``
    (or ``"plumb_bob"``). A ``model`` that contradicts the file's own is refused.
    """
    import cv2

    p = _existing_file(path, "OpenCV calibration")
    source = p.name
    try:
        fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as exc:
        raise InvalidParameterError(
            f"{source} is not a readable OpenCV FileStorage file (YAML/XML/JSON): {exc}"
        ) from None
    if not fs.isOpened():
        raise InvalidParameterError(f"{source} cannot be opened by cv2.FileStorage")
    try:
        node = _first_node(fs, OPENCV_CAMERA_MATRIX_KEYS)
        if node is None:
            raise InvalidParameterError(
                f"{source} has no camera matrix: expected one of "
                f"{', '.join(OPENCV_CAMERA_MATRIX_KEYS)} (3 x 3); keys found: "
                f"{', '.join(fs.root().keys()) or 'none'}"
            )
        key_k, k_node = node
        K = _fs_vector(k_node, key_k, source)
        if K.size != 9 or (K.ndim == 2 and K.shape != (3, 3)):
            raise InvalidParameterError(
                f"{source}: {key_k} must be 3 x 3, got shape {K.shape}: {K.tolist()}"
            )
        d_node = _first_node(fs, OPENCV_DISTORTION_KEYS)
        if d_node is None:
            D = np.zeros(0)
        else:
            D = _fs_vector(d_node[1], d_node[0], source)
            if D.ndim == 2 and min(D.shape) > 1:
                raise InvalidParameterError(
                    f"{source}: {d_node[0]} must be a vector (1 x n or n x 1), got {D.shape}"
                )
        size = {}
        for key, given in (("image_width", width), ("image_height", height)):
            n = fs.getNode(key)
            in_file = None if n.empty() else float(_fs_vector(n, key, source).reshape(-1)[0])
            if in_file is not None and given is not None and float(given) != in_file:
                raise InvalidParameterError(
                    f"{source}: {key} = {in_file:g} but {key.split('_')[1]} = {given!r} was "
                    "given; drop the argument or fix the file"
                )
            value = in_file if in_file is not None else given
            if value is None:
                raise InvalidParameterError(
                    f"{source} has no {key}; pass {key.split('_')[1]}=... (px, the size of "
                    "the calibrated images)"
                )
            size[key] = _image_size(value, key, source)
        chosen = _opencv_model(fs, model, D.size, source)
    finally:
        fs.release()
    try:
        distortion = Distortion.from_opencv(D, chosen)
        return PinholeCamera.from_camera_info(
            K.reshape(-1),
            distortion.coefficients,
            distortion.model,
            size["image_width"],
            size["image_height"],
        )
    except InvalidParameterError as exc:
        raise InvalidParameterError(f"{source}: {exc}") from None


def _first_node(fs: Any, keys: Sequence[str]) -> tuple[str, Any] | None:
    for key in keys:
        node = fs.getNode(key)
        if not node.empty():
            return key, node
    return None


def _opencv_model(fs: Any, model: str | None, n_coefficients: int, source: str) -> str | None:
    """The model of :func:`load_opencv_calibration` (None: infer from the count)."""
    declared: str | None = None
    fisheye_flag: bool | None = None
    node = fs.getNode("distortion_model")
    if not node.empty():
        if not node.isString():
            raise InvalidParameterError(
                f"{source}: distortion_model must be a string such as plumb_bob"
            )
        try:
            declared = canonical_model(node.string())
        except InvalidParameterError as exc:
            raise InvalidParameterError(f"{source}: {exc}") from None
    flag = fs.getNode("fisheye_model")
    if not flag.empty() and (flag.isInt() or flag.isReal()):
        fisheye_flag = flag.real() != 0.0
        flagged = "equidistant" if fisheye_flag else None
        if declared is not None and fisheye_flag != (declared == "equidistant"):
            raise InvalidParameterError(
                f"{source}: distortion_model {declared!r} contradicts fisheye_model = "
                f"{int(flag.real())}; fix the file"
            )
        declared = declared or flagged
    if model is not None:
        chosen = canonical_model(model)
        contradicts = (declared is not None and declared != chosen) or (
            fisheye_flag is not None and fisheye_flag != (chosen == "equidistant")
        )
        if contradicts:
            in_file = declared or "a non-fisheye model (fisheye_model = 0)"
            raise InvalidParameterError(
                f"{source} declares {in_file} but model={model!r} was given; drop model= or "
                "fix the file"
            )
        return chosen
    if declared is not None:
        return declared
    if fisheye_flag is False and n_coefficients == 4:
        return "plumb_bob"
    return None
