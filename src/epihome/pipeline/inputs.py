"""Checks of what a caller hands a controller: points, ids, images, measured motion.

Each returns the value in the form the stages use, or raises
:class:`~epihome.errors.InvalidParameterError` naming the value and the fix (the controller
turns that into a stop, never a traceback into the robot).
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from epihome.errors import DegenerateInputError, InvalidParameterError
from epihome.estimation.base import as_homogeneous
from epihome.perception.camera import PinholeCamera


def as_points(value: ArrayLike, name: str) -> NDArray:
    """``(N, 3)`` finite homogeneous points, or InvalidParameterError naming the problem."""
    if value is None:
        raise InvalidParameterError(
            f"{name} is None: pass an (N, 2) or (N, 3) array of normalized image points"
        )
    try:
        return as_homogeneous(value, name)
    except InvalidParameterError:
        raise
    except DegenerateInputError as exc:  # NaN/inf or points at infinity: bad input here
        raise InvalidParameterError(str(exc)) from None
    except (TypeError, ValueError) as exc:
        raise InvalidParameterError(
            f"{name} must be an (N, 2) or (N, 3) array of numbers: {exc}"
        ) from None


def as_ids(value: ArrayLike, n: int, name: str = "ids") -> NDArray:
    """A 1-D array of ``n`` distinct integer ids, or InvalidParameterError naming the problem."""
    if value is None:
        raise InvalidParameterError(f"{name} is None: pass one integer id per point")
    ids = np.asarray(value)
    if ids.ndim != 1 or len(ids) != n:
        raise InvalidParameterError(
            f"{name} must be one id per point: {n} points, {name} of shape {ids.shape}"
        )
    if ids.dtype.kind not in "iu":
        if ids.dtype.kind == "f" and np.all(np.isfinite(ids)) and np.all(ids == np.round(ids)):
            ids = ids.astype(np.int64)
        elif n:
            raise InvalidParameterError(
                f"{name} must be integers (a track or scene point index), got dtype {ids.dtype}"
            )
        else:
            ids = ids.astype(np.int64)
    if n > 1:
        srt = np.sort(ids)
        dup = srt[1:][srt[1:] == srt[:-1]]
        if dup.size:
            raise InvalidParameterError(
                f"{name} repeat: {np.unique(dup).size} id(s) occur more than once (first "
                f"{int(dup[0])}); each id names one point, give each match once"
            )
    return ids


def as_observation(x_c: ArrayLike, ids: ArrayLike) -> tuple[NDArray, NDArray]:
    """Current points and one distinct id per point."""
    x = as_points(x_c, "x_c")
    return x, as_ids(ids, len(x))


def as_matches(x_c: ArrayLike, x_t: ArrayLike, ids: ArrayLike) -> tuple[NDArray, NDArray, NDArray]:
    """Current and target points, one row per match, and one distinct id per match."""
    xc, xt = as_points(x_c, "x_c"), as_points(x_t, "x_t")
    if len(xc) != len(xt):
        raise InvalidParameterError(
            f"x_c and x_t must have one row per match, got {len(xc)} and {len(xt)} rows"
        )
    return xc, xt, as_ids(ids, len(xc))


#: ``motion="unknown"``: the robot moved, by how much is not known (a replay without
#: odometry). Internally the pair ``(nan, nan)``: the filter predicts no motion with a wide
#: uncertainty and checks nothing against it, the observer keeps its scale.
UNKNOWN_MOTION = "unknown"


def as_motion(motion: tuple[float, float] | str) -> tuple[float, float]:
    """``(v m/s, omega rad/s)``, or ``(nan, nan)`` for ``"unknown"``."""
    if isinstance(motion, str) and motion == UNKNOWN_MOTION:
        return math.nan, math.nan
    try:
        v, omega = (float(m) for m in motion)
    except (TypeError, ValueError):
        raise InvalidParameterError(
            f"motion must be (v m/s, omega rad/s) or 'unknown', got {motion!r}"
        ) from None
    if not (math.isfinite(v) and math.isfinite(omega)):
        raise InvalidParameterError(
            f"motion ({v!r}, {omega!r}) is not finite: the odometry is broken; pass "
            "'unknown' when the motion is not measured"
        )
    return v, omega


def motion_known(sent: tuple[float, float]) -> bool:
    """False for the pair :func:`as_motion` gives ``"unknown"``."""
    return math.isfinite(sent[0]) and math.isfinite(sent[1])


def as_gray(image: ArrayLike, camera: PinholeCamera) -> NDArray[np.uint8]:
    """The image as ``(H, W)`` uint8 grey, checked against the camera's size."""
    img = np.asarray(image)
    W, H = int(camera.width), int(camera.height)
    if img.ndim not in (2, 3) or img.shape[:2] != (H, W):
        raise InvalidParameterError(
            f"image has shape {img.shape}, the camera model is {W}x{H} px: pass images of "
            "that size or a camera model of the image's size"
        )
    if img.dtype != np.uint8:
        raise InvalidParameterError(
            f"image must be 8-bit (uint8), got {img.dtype}; convert it, e.g. "
            "(img * 255).astype(np.uint8) for floats in [0, 1]"
        )
    if img.ndim == 3:
        if img.shape[2] not in (3, 4):
            raise InvalidParameterError(
                f"colour images must have 3 (RGB) or 4 (RGBA) channels, got {img.shape[2]}"
            )
        return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY if img.shape[2] == 3 else cv2.COLOR_RGBA2GRAY)
    # a copy: the tracker and a background replenishment keep this frame, and a camera
    # driver may reuse its buffer for the next one
    return np.array(img, order="C", copy=True)
