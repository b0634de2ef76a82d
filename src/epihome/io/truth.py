r"""Ground-truth trajectories (KITTI, TUM, CSV) expressed as planar poses in the target frame.

Frames (as in :mod:`epihome.robot.kinematics`): every camera frame has ``x`` right, ``y`` down,
``z`` forward. The planar frame is the TARGET camera's frame; the robot moves in ``y = 0`` and a
planar pose ``(x, z, phi)`` has its forward (optical) axis along ``(-sin phi, 0, cos phi)``.

Files hold ``T_world_cam = [R | p]`` (camera -> world). Relative to the target pose ``k``::

    R_tc = R_k^T R,        p_tc = R_k^T (p - p_k)        (T_target_cam = inv(T_world_k) T_world_cam)
    x = p_tc[0],   z = p_tc[2],   phi = atan2(-R_tc[0, 2], R_tc[2, 2])

What the projection ignores is reported: ``dy = p_tc[1]`` and the tilt of the camera's ``y`` axis
``R_tc[:, 1]`` from the target's ``(0, 1, 0)``::

    tilt  = atan2(hypot(R_tc[0, 1], R_tc[2, 1]), R_tc[1, 1])     (roll and pitch combined)

and, writing ``R_tc = R_y(-phi) R_x(pitch) R_z(roll)`` (so ``cos tilt = cos pitch cos roll``)::

    pitch = atan2(-R_tc[1, 2], hypot(R_tc[1, 0], R_tc[1, 1]))
    roll  = atan2(R_tc[1, 0], R_tc[1, 1])

(pitch > 0: the optical axis points up, to ``-y``). A planar pose is the 6-DoF pose
``R = R_y(-phi) = [[cos phi, 0, -sin phi], [0, 1, 0], [sin phi, 0, cos phi]]``, ``p = (x, 0, z)``.

Unicycle velocities between samples (exact inverse of ``integrate_exact``), with
``dt = t_{k+1} - t_k``, ``dphi = wrap(phi_{k+1} - phi_k)``, ``h = dphi / 2``, mean heading
``theta = phi_k + h``, forward ``f = (-sin theta, cos theta)``, right ``r = (cos theta, sin theta)``
and chord ``d = (x_{k+1} - x_k, z_{k+1} - z_k)``::

    omega = dphi / dt,    v = (d . f) / (dt sinc h),    lateral = (d . r) / (dt sinc h)

``sinc h = sin(h) / h``. For an exact unicycle ``d`` is along ``f`` (lateral = 0, ``|v| dt sinc h``
is the chord length); a point rigidly moving with constant body velocity ``(v, lateral)`` and turn
rate ``omega`` has exactly this chord, so both components are recovered exactly.

A camera ``L`` metres ahead of the axle: ``axle = camera - L (-sin phi, cos phi)``; its body
velocity is ``(v, -L omega)`` (it swings to its left, ``-x``, when turning left, ``omega > 0``).
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from epihome.errors import InvalidParameterError
from epihome.robot.kinematics import bearing, cartesian_to_polar, wrap_angle

__all__ = [
    "ORTHONORMAL_TOL",
    "QUATERNION_MIN_NORM",
    "CSV_COLUMNS",
    "CameraTrajectory",
    "PlanarTruth",
    "UnicycleVelocities",
    "load_truth",
    "load_times",
    "to_target_frame",
    "velocities_from_truth",
    "camera_offset_to_axle",
    "axle_to_camera_offset",
    "interpolate",
    "planar_to_camera",
    "write_kitti",
    "write_tum",
    "write_csv",
    "replay_errors",
]

FloatArray = NDArray[np.float64]
PathLike = str | os.PathLike[str]
TruthFormat = Literal["kitti", "tum", "csv"]

# Largest |R^T R - I| entry accepted; KITTI prints ~7 significant digits (errors ~1e-6), so this
# passes real files while catching a wrong column order or a scaled matrix.
ORTHONORMAL_TOL = 1e-4
# Quaternions are normalised on load; below this norm there is no rotation to normalise.
QUATERNION_MIN_NORM = 1e-9
CSV_COLUMNS = ("t_s", "x_m", "z_m", "phi_rad")

_KITTI_COLS = 12
_TUM_COLS = 8


@dataclass(frozen=True, eq=False)
class CameraTrajectory:
    """A loaded ground truth: ``N`` camera poses, 6-DoF (KITTI, TUM) or already planar (CSV).

    ``t_s`` (N,) seconds or None (KITTI without ``times``); ``R`` (N, 3, 3) and ``p`` (N, 3) m are
    ``T_world_cam`` (camera -> world) for 6-DoF formats, None for CSV; ``planar`` (N, 3)
    ``(x_m, z_m, phi_rad)`` in the target frame for CSV, None otherwise. ``fmt`` is the format
    and ``source`` the file it came from (for messages).
    """

    t_s: FloatArray | None
    R: FloatArray | None
    p: FloatArray | None
    planar: FloatArray | None = None
    fmt: str = ""
    source: str = ""

    def __len__(self) -> int:
        poses = self.planar if self.planar is not None else self.p
        return 0 if poses is None else int(poses.shape[0])

    @property
    def is_planar(self) -> bool:
        """True when the poses are already planar ``(x, z, phi)`` in the target frame."""
        return self.planar is not None


@dataclass(frozen=True, eq=False)
class PlanarTruth:
    """Planar poses in the target frame and what the projection onto ``y = 0`` ignored.

    ``pose`` (N, 3) is ``(x_m, z_m, phi_rad)``; ``t_s`` (N,) or None. ``max_abs_dy_m`` is
    ``max |y|`` of the camera positions in the target frame, ``max_tilt_deg`` the largest angle
    between a camera's ``y`` axis and the target's (roll and pitch combined), with the separate
    ``max_abs_roll_deg`` and ``max_abs_pitch_deg``; ``dy_m`` and ``tilt_deg`` per frame when
    known. ``target_index`` is the frame used as the target (None: the file's own frame).
    """

    t_s: FloatArray | None
    pose: FloatArray
    max_abs_dy_m: float = 0.0
    max_tilt_deg: float = 0.0
    max_abs_roll_deg: float = 0.0
    max_abs_pitch_deg: float = 0.0
    dy_m: FloatArray | None = None
    tilt_deg: FloatArray | None = None
    target_index: int | None = None

    def __post_init__(self) -> None:
        pose = np.asarray(self.pose, dtype=float)
        if pose.ndim != 2 or pose.shape[1] != 3:
            raise InvalidParameterError(
                f"PlanarTruth.pose must have shape (N, 3) as (x_m, z_m, phi_rad), got {pose.shape}"
            )
        object.__setattr__(self, "pose", pose)
        if self.t_s is not None:
            t = np.asarray(self.t_s, dtype=float)
            if t.shape != (pose.shape[0],):
                raise InvalidParameterError(
                    f"PlanarTruth.t_s must have shape ({pose.shape[0]},) like pose, got {t.shape}"
                )
            object.__setattr__(self, "t_s", t)

    def __len__(self) -> int:
        return int(self.pose.shape[0])

    def polar(self, alpha_star: float = 0.0) -> FloatArray:
        """Polar state (N, 3) ``(rho_m, alpha_rad, phi_rad)``, as ``cartesian_to_polar``."""
        return cartesian_to_polar(self.pose, alpha_star)

    @property
    def psi(self) -> FloatArray:
        """Bearing ``psi = atan2(-x, z)`` (rad, N) of each pose seen from the target."""
        return bearing(self.pose)


class UnicycleVelocities(NamedTuple):
    """Constant velocities over each of the N-1 sample intervals."""

    v_m_s: FloatArray
    omega_rad_s: FloatArray
    lateral_m_s: FloatArray


# --------------------------------------------------------------------------------------------
# Loading


def load_truth(
    path: PathLike, fmt: TruthFormat | str, times: ArrayLike | None = None
) -> CameraTrajectory:
    """Load a ground-truth trajectory.

    ``fmt``: ``"kitti"`` (12 numbers a row, row-major 3x4 ``T_world_cam``, no stamps: pass
    ``times``, e.g. from :func:`load_times`), ``"tum"`` (``t tx ty tz qx qy qz qw``, ``#``
    comments) or ``"csv"`` (header ``t_s,x_m,z_m,phi_rad``, planar in the target frame).
    Refuses wrong column counts, non-finite values, rotations with ``|R^T R - I| >``
    :data:`ORTHONORMAL_TOL` or ``det R < 0``, quaternions of norm below
    :data:`QUATERNION_MIN_NORM`, non-increasing stamps and fewer than 2 rows. Accepted rotations
    are projected onto SO(3) (SVD) and quaternions normalised.
    """
    path = Path(path)
    kind = str(fmt).lower()
    text = path.read_text()
    lines = text.splitlines()
    if kind == "kitti":
        data, start = _read_table(path, lines, 0, _KITTI_COLS, None, "KITTI", _KITTI_HINT)
        R = data[:, :12].reshape(-1, 3, 4)[:, :, :3]
        p = data[:, :12].reshape(-1, 3, 4)[:, :, 3]
        R = _check_rotations(path, lines, start, R)
        t = None
        if times is not None:
            t = np.asarray(times, dtype=float).ravel()
            if t.shape != (R.shape[0],):
                raise InvalidParameterError(
                    f"{path}: {R.shape[0]} KITTI poses but {t.size} times; pass the times.txt of "
                    "the same sequence (one stamp per pose)"
                )
            _check_times(f"{path} (times)", t, None)
        return CameraTrajectory(t, R, p, None, "kitti", str(path))
    if times is not None:
        raise InvalidParameterError(
            f"{path}: times= is only for KITTI; a {kind.upper()} file has its own t column"
        )
    if kind == "tum":
        data, start = _read_table(path, lines, 0, _TUM_COLS, None, "TUM", _TUM_HINT)
        t, p, q = data[:, 0], data[:, 1:4], data[:, 4:8]
        norm = np.linalg.norm(q, axis=1)
        bad = np.flatnonzero(norm < QUATERNION_MIN_NORM)
        if bad.size:
            line = _line_of_row(lines, start, int(bad[0]))
            raise InvalidParameterError(
                f"{path}: line {line}: quaternion (qx qy qz qw) has norm {norm[bad[0]]:.3g} < "
                f"{QUATERNION_MIN_NORM:g}, no rotation; write the unit quaternion of that pose"
            )
        _check_times(str(path), t, (lines, start))
        return CameraTrajectory(t, _quat_to_rot(q / norm[:, None]), p, None, "tum", str(path))
    if kind == "csv":
        header_at = _csv_header(path, lines)
        names = [n.strip() for n in lines[header_at].split(",")]
        data, start = _read_table(
            path, lines, header_at + 1, len(CSV_COLUMNS), ",", "CSV", _CSV_HINT
        )
        cols = [names.index(c) for c in CSV_COLUMNS]
        t, planar = data[:, cols[0]], data[:, cols[1:]]
        _check_times(str(path), t, (lines, start))
        return CameraTrajectory(t, None, None, planar, "csv", str(path))
    raise InvalidParameterError(
        f"{path}: unknown truth format {fmt!r}; use 'kitti', 'tum' or 'csv'"
    )


def load_times(path: PathLike) -> FloatArray:
    """KITTI ``times.txt``: one stamp (s) a line; refuses non-finite or non-increasing stamps."""
    path = Path(path)
    lines = path.read_text().splitlines()
    data, start = _read_table(path, lines, 0, 1, None, "times", "one timestamp (s) per line")
    t = data[:, 0]
    _check_times(str(path), t, (lines, start))
    return t


_KITTI_HINT = "12 numbers, the row-major 3x4 matrix [R | p] of T_world_cam"
_TUM_HINT = "8 numbers: t tx ty tz qx qy qz qw"
_CSV_HINT = "4 numbers: t_s,x_m,z_m,phi_rad"


def _data_lines(lines: list[str], start: int) -> Iterator[tuple[int, str]]:
    """(1-based line number, content) of the non-blank, non-comment lines from ``start``."""
    for i in range(start, len(lines)):
        body = lines[i].split("#", 1)[0].strip()
        if body:
            yield i + 1, body


def _line_of_row(lines: list[str], start: int, row: int) -> int:
    # Error path only: walk the lines to name the file line of data row `row`.
    for k, (number, _) in enumerate(_data_lines(lines, start)):
        if k == row:
            return number
    return -1


def _read_table(
    path: Path,
    lines: list[str],
    start: int,
    ncols: int,
    delimiter: str | None,
    what: str,
    hint: str,
) -> tuple[FloatArray, int]:
    """Numbers of ``lines[start:]`` as (rows, ncols), parsed by NumPy; diagnose on failure."""

    def diagnose() -> None:
        """Raise naming the first line whose column count or numbers are wrong (error path)."""
        for number, body in _data_lines(lines, start):
            fields = body.split(delimiter) if delimiter else body.split()
            if len(fields) != ncols:
                raise InvalidParameterError(
                    f"{path}: line {number} has {len(fields)} columns; a {what} row needs "
                    f"{hint}. Fix or delete that line"
                )
            for f in fields:
                try:
                    float(f)
                except ValueError:
                    raise InvalidParameterError(
                        f"{path}: line {number}: {f.strip()!r} is not a number; a {what} row "
                        f"needs {hint}"
                    ) from None

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "input contained no data": refused below
            data = np.loadtxt(lines[start:], comments="#", delimiter=delimiter, ndmin=2)
    except ValueError as exc:
        diagnose()
        raise InvalidParameterError(f"{path}: cannot read {what} rows ({exc}); {hint}") from exc
    if data.shape[0] and data.shape[1] != ncols:
        diagnose()
    if data.shape[0] < 2:
        where = "" if not data.shape[0] else f" (line {_line_of_row(lines, start, 0)})"
        raise InvalidParameterError(
            f"{path}: {data.shape[0]} {what} row(s){where}; a trajectory needs at least 2 rows"
        )
    bad = np.flatnonzero(~np.isfinite(data).all(axis=1))
    if bad.size:
        line = _line_of_row(lines, start, int(bad[0]))
        raise InvalidParameterError(
            f"{path}: line {line}: non-finite value (nan/inf) in a {what} row; "
            "fix or delete that line"
        )
    return data.astype(float, copy=False), start


def _csv_header(path: Path, lines: list[str]) -> int:
    """Index of the header line; it must name exactly t_s, x_m, z_m, phi_rad (any order)."""
    for i, raw in enumerate(lines):
        if raw.strip() and not raw.lstrip().startswith("#"):
            names = [n.strip() for n in raw.split(",")]
            if sorted(names) != sorted(CSV_COLUMNS):
                raise InvalidParameterError(
                    f"{path}: line {i + 1}: CSV header {raw.strip()!r}; expected "
                    f"{','.join(CSV_COLUMNS)} (planar poses in the target frame)"
                )
            return i
    raise InvalidParameterError(f"{path}: empty CSV; expected a header {','.join(CSV_COLUMNS)}")


def _check_times(name: str, t: FloatArray, where: tuple[list[str], int] | None) -> None:
    if not np.isfinite(t).all():
        raise InvalidParameterError(f"{name}: non-finite timestamps")
    bad = np.flatnonzero(np.diff(t) <= 0.0)
    if bad.size:
        row = int(bad[0]) + 1
        loc = f"line {_line_of_row(*where, row)}" if where is not None else f"index {row}"
        raise InvalidParameterError(
            f"{name}: {loc}: timestamp {float(t[row])!r} s does not increase (previous "
            f"{float(t[row - 1])!r} s); stamps must increase strictly: sort the file or drop "
            "duplicates"
        )


def _check_rotations(path: Path, lines: list[str], start: int, R: FloatArray) -> FloatArray:
    """Refuse non-orthonormal or reflected R; return the nearest rotations (SVD projection)."""
    err = np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(R)
    bad = np.flatnonzero((err > ORTHONORMAL_TOL) | (det <= 0.0))
    if bad.size:
        k = int(bad[0])
        line = _line_of_row(lines, start, k)
        raise InvalidParameterError(
            f"{path}: line {line}: rotation is not orthonormal (max |R^T R - I| = {err[k]:.3g}, "
            f"tolerance {ORTHONORMAL_TOL:g}; det = {det[k]:.6g}); check the column order "
            "(row-major [R | p]) or re-orthonormalise that pose"
        )
    U, _, Vt = np.linalg.svd(R)
    return U @ Vt  # det(U Vt) = +1 here since det R > 0


def _quat_to_rot(q: FloatArray) -> FloatArray:
    """Unit quaternions (N, 4) ``(x, y, z, w)`` -> rotations (N, 3, 3); ``q`` and ``-q`` agree."""
    x, y, z, w = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def _rot_to_quat(R: FloatArray) -> FloatArray:
    """Rotations (N, 3, 3) -> unit quaternions (N, 4) ``(x, y, z, w)`` with ``w >= 0``.

    Shepperd: each row of ``K`` below is ``4 q_i q`` in ``(w, x, y, z)`` order; the one with the
    largest diagonal ``4 q_i^2`` is divided by its norm (never a small denominator).
    """
    r = R
    tr = r[:, 0, 0] + r[:, 1, 1] + r[:, 2, 2]
    a = r[:, 2, 1] - r[:, 1, 2]
    b = r[:, 0, 2] - r[:, 2, 0]
    c = r[:, 1, 0] - r[:, 0, 1]
    d = r[:, 0, 1] + r[:, 1, 0]
    e = r[:, 0, 2] + r[:, 2, 0]
    f = r[:, 1, 2] + r[:, 2, 1]
    K = np.stack(
        [
            np.stack([1 + tr, a, b, c], -1),
            np.stack([a, 1 + 2 * r[:, 0, 0] - tr, d, e], -1),
            np.stack([b, d, 1 + 2 * r[:, 1, 1] - tr, f], -1),
            np.stack([c, e, f, 1 + 2 * r[:, 2, 2] - tr], -1),
        ],
        axis=-2,
    )
    best = np.argmax(np.diagonal(K, axis1=1, axis2=2), axis=1)
    qwxyz = np.take_along_axis(K, best[:, None, None], axis=1)[:, 0, :]
    qwxyz /= np.linalg.norm(qwxyz, axis=1, keepdims=True)
    qwxyz *= np.where(qwxyz[:, :1] < 0.0, -1.0, 1.0)
    return qwxyz[:, [1, 2, 3, 0]]


# --------------------------------------------------------------------------------------------
# Frames


def planar_to_camera(pose: ArrayLike) -> tuple[FloatArray, FloatArray]:
    r"""6-DoF ``T_world_cam`` (world = target frame) of planar poses ``(x, z, phi)``.

    ``R = R_y(-phi)``: columns are the camera axes, ``x_cam = (cos phi, 0, sin phi)``,
    ``y_cam = (0, 1, 0)``, ``z_cam = (-sin phi, 0, cos phi)`` (the forward axis);
    ``p = (x, 0, z)``. Returns ``R`` (N, 3, 3) and ``p`` (N, 3) (or (3, 3), (3,) for one pose).
    """
    p = np.asarray(pose, dtype=float)
    if p.shape[-1:] != (3,):
        raise InvalidParameterError(f"pose must be (3,) or (N, 3) as (x, z, phi); got {p.shape}")
    c, s = np.cos(p[..., 2]), np.sin(p[..., 2])
    zero, one = np.zeros_like(c), np.ones_like(c)
    R = np.stack(
        [np.stack([c, zero, -s], -1), np.stack([zero, one, zero], -1), np.stack([s, zero, c], -1)],
        axis=-2,
    )
    return R, np.stack([p[..., 0], zero, p[..., 1]], axis=-1)


def to_target_frame(traj: CameraTrajectory, target_index: int | None = None) -> PlanarTruth:
    """Planar poses of ``traj`` in the frame of pose ``target_index`` (module docstring).

    6-DoF input needs ``target_index`` (negative indices count from the end, ``-1`` is the last
    pose). CSV input is already in the target frame: returned as is when ``target_index`` is
    None, else re-expressed in the plane relative to that pose.
    """
    n = len(traj)
    if target_index is not None:
        if not -n <= int(target_index) < n:
            raise InvalidParameterError(
                f"{traj.source}: target_index {target_index} is outside the {n} poses; "
                f"use 0..{n - 1} (or -1 for the last)"
            )
        target_index = int(target_index) % n
    if traj.planar is not None:
        if target_index is None:
            return PlanarTruth(traj.t_s, traj.planar.copy(), target_index=None)
        R, p = planar_to_camera(traj.planar)
    else:
        if target_index is None:
            raise InvalidParameterError(
                f"{traj.source}: a {traj.fmt.upper() or '6-DoF'} trajectory needs target_index, "
                "the frame whose camera is the target (e.g. -1 for the last pose)"
            )
        R, p = traj.R, traj.p
    Rk, pk = R[target_index], p[target_index]
    R_tc = np.einsum("ji,njk->nik", Rk, R)  # R_k^T R
    p_tc = (p - pk) @ Rk  # rows of R_k^T (p - p_k)
    phi = wrap_angle(np.arctan2(-R_tc[:, 0, 2], R_tc[:, 2, 2]))
    dy = p_tc[:, 1]
    tilt = np.degrees(np.arctan2(np.hypot(R_tc[:, 0, 1], R_tc[:, 2, 1]), R_tc[:, 1, 1]))
    roll = np.degrees(np.arctan2(R_tc[:, 1, 0], R_tc[:, 1, 1]))
    pitch = np.degrees(np.arctan2(-R_tc[:, 1, 2], np.hypot(R_tc[:, 1, 0], R_tc[:, 1, 1])))
    return PlanarTruth(
        t_s=traj.t_s,
        pose=np.column_stack([p_tc[:, 0], p_tc[:, 2], phi]),
        max_abs_dy_m=float(np.abs(dy).max()),
        max_tilt_deg=float(tilt.max()),
        max_abs_roll_deg=float(np.abs(roll).max()),
        max_abs_pitch_deg=float(np.abs(pitch).max()),
        dy_m=dy,
        tilt_deg=tilt,
        target_index=target_index,
    )


def camera_offset_to_axle(pose: ArrayLike, offset_m: float) -> FloatArray:
    """Axle poses of a camera mounted ``offset_m`` ahead of the rotation axis.

    ``x_a = x + L sin phi``, ``z_a = z - L cos phi``, same ``phi`` (moved back by ``L`` along
    the forward axis ``(-sin phi, cos phi)``).
    """
    p = _planar(pose)
    L = float(offset_m)
    phi = p[..., 2]
    return np.stack([p[..., 0] + L * np.sin(phi), p[..., 1] - L * np.cos(phi), phi], axis=-1)


def axle_to_camera_offset(pose: ArrayLike, offset_m: float) -> FloatArray:
    """Inverse of :func:`camera_offset_to_axle`: the camera ``offset_m`` ahead of the axle."""
    return camera_offset_to_axle(pose, -float(offset_m))


def _planar(pose: ArrayLike) -> FloatArray:
    p = np.asarray(pose, dtype=float)
    if p.shape[-1:] != (3,):
        raise InvalidParameterError(f"pose must be (3,) or (N, 3) as (x, z, phi); got {p.shape}")
    return p


# --------------------------------------------------------------------------------------------
# Motion


def velocities_from_truth(t_s: ArrayLike, pose: ArrayLike) -> UnicycleVelocities:
    """Constant velocities carrying pose k to pose k+1 in ``t_{k+1} - t_k`` (module docstring).

    Returns ``(v_m_s, omega_rad_s, lateral_m_s)``, each (N-1,): ``integrate_exact(pose[k],
    v[k], omega[k], dt[k])`` reproduces ``pose[k+1]`` when ``lateral = 0``. ``lateral_m_s`` is
    the body velocity along the camera's ``+x`` (right) axis: ``-L omega`` for a camera ``L``
    ahead of the axle. ``dphi`` is wrapped to ``[-pi, pi)``: a turn of more than half a
    revolution between samples cannot be told apart.
    """
    t = np.asarray(t_s, dtype=float).ravel()
    p = _planar(pose)
    if p.ndim != 2 or t.shape != (p.shape[0],) or t.size < 2:
        raise InvalidParameterError(
            f"t_s (N,) and pose (N, 3) with N >= 2 needed; got {t.shape} and {p.shape}"
        )
    dt = np.diff(t)
    bad = np.flatnonzero(~(dt > 0.0))
    if bad.size:
        raise InvalidParameterError(
            f"t_s must increase strictly; t_s[{bad[0] + 1}] = {float(t[bad[0] + 1])!r} s after "
            f"t_s[{bad[0]}] = {float(t[bad[0]])!r} s"
        )
    dphi = wrap_angle(np.diff(p[:, 2]))
    h = 0.5 * dphi
    theta = p[:-1, 2] + h
    dx, dz = np.diff(p[:, 0]), np.diff(p[:, 1])
    scale = dt * np.sinc(h / np.pi)  # np.sinc(u) = sin(pi u) / (pi u); |h| <= pi/2 so > 0
    forward = -dx * np.sin(theta) + dz * np.cos(theta)
    right = dx * np.cos(theta) + dz * np.sin(theta)
    return UnicycleVelocities(forward / scale, dphi / dt, right / scale)


def interpolate(truth: PlanarTruth, t: ArrayLike) -> PlanarTruth:
    """Planar poses at times ``t`` (s): linear in ``x, z``; ``phi`` along the wrapped difference.

    ``phi`` is unwrapped as ``phi_0 + cumsum(wrap(diff phi))`` before interpolating and wrapped
    to ``[-pi, pi)`` after. Times up to half a (median) sample outside the span take the end
    pose; further out is refused. The out-of-plane report is carried over.
    """
    if truth.t_s is None:
        raise InvalidParameterError(
            "truth has no timestamps (KITTI without times); load it with "
            "load_truth(path, 'kitti', times=load_times(times_path))"
        )
    ts = truth.t_s
    tq = np.atleast_1d(np.asarray(t, dtype=float))
    if tq.ndim != 1 or not np.isfinite(tq).all():
        raise InvalidParameterError(f"t must be finite seconds of shape (M,), got {tq.shape}")
    if not (np.diff(ts) > 0.0).all():
        raise InvalidParameterError("truth.t_s must increase strictly to interpolate")
    half = 0.5 * float(np.median(np.diff(ts)))
    early, late = ts[0] - tq.min(), tq.max() - ts[-1]
    if early > half:
        raise InvalidParameterError(
            f"t = {tq.min():.6g} s is {early:.6g} s before the truth's first sample at "
            f"{ts[0]:.6g} s (tolerance half a sample, {half:.3g} s); trim the query times"
        )
    if late > half:
        raise InvalidParameterError(
            f"t = {tq.max():.6g} s is {late:.6g} s after the truth's last sample at "
            f"{ts[-1]:.6g} s (tolerance half a sample, {half:.3g} s); trim the query times"
        )
    p = truth.pose
    phi_cont = p[0, 2] + np.concatenate([[0.0], np.cumsum(wrap_angle(np.diff(p[:, 2])))])
    pose = np.column_stack(
        [np.interp(tq, ts, p[:, 0]), np.interp(tq, ts, p[:, 1]), np.interp(tq, ts, phi_cont)]
    )
    pose[:, 2] = wrap_angle(pose[:, 2])
    return PlanarTruth(
        t_s=tq,
        pose=pose,
        max_abs_dy_m=truth.max_abs_dy_m,
        max_tilt_deg=truth.max_tilt_deg,
        max_abs_roll_deg=truth.max_abs_roll_deg,
        max_abs_pitch_deg=truth.max_abs_pitch_deg,
        target_index=truth.target_index,
    )


# --------------------------------------------------------------------------------------------
# Writing


def write_kitti(path: PathLike, R: ArrayLike, p: ArrayLike) -> Path:
    """KITTI poses: one row-major 3x4 ``[R | p]`` (``T_world_cam``) per line, lossless ``%.17g``."""
    path = Path(path)
    R, p = _rp(R, p)
    rows = np.concatenate([R, p[:, :, None]], axis=2).reshape(-1, 12)
    np.savetxt(path, rows, fmt="%.17g", delimiter=" ")
    return path


def write_tum(path: PathLike, t: ArrayLike, R: ArrayLike, p: ArrayLike) -> Path:
    """TUM poses: ``t tx ty tz qx qy qz qw`` per line (``T_world_cam``, ``qw >= 0``)."""
    path = Path(path)
    R, p = _rp(R, p)
    t = np.asarray(t, dtype=float).ravel()
    if t.shape != (R.shape[0],):
        raise InvalidParameterError(f"t must have shape ({R.shape[0]},), got {t.shape}")
    rows = np.column_stack([t, p, _rot_to_quat(R)])
    np.savetxt(path, rows, fmt="%.17g", delimiter=" ", header="timestamp tx ty tz qx qy qz qw")
    return path


def write_csv(path: PathLike, t: ArrayLike, pose: ArrayLike) -> Path:
    """Planar truth CSV: header ``t_s,x_m,z_m,phi_rad``, one pose per row."""
    path = Path(path)
    t = np.asarray(t, dtype=float).ravel()
    pose = _planar(pose).reshape(-1, 3)
    if t.shape != (pose.shape[0],):
        raise InvalidParameterError(f"t must have shape ({pose.shape[0]},), got {t.shape}")
    np.savetxt(
        path,
        np.column_stack([t, pose]),
        fmt="%.17g",
        delimiter=",",
        header=",".join(CSV_COLUMNS),
        comments="",
    )
    return path


def _rp(R: ArrayLike, p: ArrayLike) -> tuple[FloatArray, FloatArray]:
    R = np.asarray(R, dtype=float).reshape(-1, 3, 3)
    p = np.asarray(p, dtype=float).reshape(-1, 3)
    if R.shape[0] != p.shape[0]:
        raise InvalidParameterError(f"{R.shape[0]} rotations but {p.shape[0]} positions")
    return R, p


# --------------------------------------------------------------------------------------------
# Replay errors

_EST_KEYS = ("rho_hat_m", "psi_rad", "phi_rad", "alpha_rad")


def replay_errors(
    t_s: ArrayLike,
    est: Mapping[str, ArrayLike] | Any,
    truth: PlanarTruth,
    scale_converged_from_s: float | None = None,
) -> dict[str, float | int]:
    """Estimate-vs-truth errors over the frames whose estimate is finite.

    ``est[name]`` (dict, structured array, data frame) for ``rho_hat_m, psi_rad, phi_rad,
    alpha_rad`` at the times ``t_s`` (NaN where not estimated). ``truth`` is interpolated at
    ``t_s`` when it has stamps (else it must already hold one pose per frame). Angle errors are
    ``|wrap(hat - true)|`` in degrees (wrapped to ``(-180, 180]``: behind the target psi sits
    near +-180 deg) over frames where psi, phi and alpha are all finite (``frames_ok``);
    ``rho_rel_err_median = median |rho_hat - rho| / rho`` over those frames that also have a
    finite ``rho_hat``, ``t >= rho_from_s`` (default: the first frame) and ``rho > 0``
    (``frames_rho``). Statistics of no frames are NaN.
    """
    t = np.asarray(t_s, dtype=float).ravel()
    cols = {}
    for key in _EST_KEYS:
        try:
            cols[key] = np.asarray(est[key], dtype=float).ravel()
        except (KeyError, ValueError, IndexError) as exc:
            raise InvalidParameterError(
                f"est has no {key!r}; it needs arrays {', '.join(_EST_KEYS)} (NaN where not "
                "estimated)"
            ) from exc
        if cols[key].shape != t.shape:
            raise InvalidParameterError(
                f"est[{key!r}] has shape {cols[key].shape}, t_s has {t.shape}; one value per frame"
            )
    if truth.t_s is not None:
        truth = interpolate(truth, t)
    elif len(truth) != t.size:
        raise InvalidParameterError(
            f"truth has {len(truth)} poses and no stamps but t_s has {t.size}; "
            "give truth timestamps or one pose per frame"
        )
    polar = truth.polar()
    rho, alpha, phi, psi = polar[:, 0], polar[:, 1], polar[:, 2], truth.psi

    ok = (
        np.isfinite(cols["psi_rad"]) & np.isfinite(cols["phi_rad"]) & np.isfinite(cols["alpha_rad"])
    )

    def err_deg(hat: FloatArray, true: FloatArray) -> FloatArray:
        return np.degrees(np.abs(wrap_angle(hat[ok] - true[ok])))

    e_psi = err_deg(cols["psi_rad"], psi)
    e_phi = err_deg(cols["phi_rad"], phi)
    e_alpha = err_deg(cols["alpha_rad"], alpha)
    rho_from = float(t[0]) if scale_converged_from_s is None else float(scale_converged_from_s)
    use = ok & np.isfinite(cols["rho_hat_m"]) & (t >= rho_from) & (rho > 0.0)
    e_rho = np.abs(cols["rho_hat_m"][use] - rho[use]) / rho[use]
    return {
        "psi_err_deg_median": _stat(e_psi, 50.0),
        "psi_err_deg_p90": _stat(e_psi, 90.0),
        "phi_err_deg_median": _stat(e_phi, 50.0),
        "phi_err_deg_p90": _stat(e_phi, 90.0),
        "alpha_err_deg_median": _stat(e_alpha, 50.0),
        "rho_rel_err_median": _stat(e_rho, 50.0),
        "rho_from_s": rho_from,
        "frames": int(t.size),
        "frames_ok": int(ok.sum()),
        "frames_rho": int(use.sum()),
    }


def _stat(x: FloatArray, q: float) -> float:
    return float(np.percentile(x, q)) if x.size else float("nan")
