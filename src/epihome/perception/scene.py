r"""Synthetic 3D scenes (metres, world = target camera frame, docs/method.md section 1).

The target camera sits at the origin looking along ``+z``; a scene must lie in front of it
(``z > 0``) and of every camera on the robot's path. :func:`random_point_cloud` draws points
uniformly in an axis-aligned box; :func:`reference_scene` is the preset used for the published
full-scheme simulations (docs/method.md section 10).

Reference scene choice. The published starts ``(-4, -6, -50 deg)``, ``(-2, -10, 0 deg)`` and
``(3, -8, 40 deg)`` are behind the target (``z < 0``) and face ``+z``. The cloud is 150 points
uniform in the box ``x in [-6, 6]``, ``y in [-3, 3]``, ``z in [4, 12]`` m:

* ``z >= 4`` puts every point at least 4 m in front of the target and of the final pose, and
  beyond every start; the smallest depth from the three starts is about 4.9 m (from
  ``(-4, -6, -50 deg)``, box corner ``(-6, ., 4)``). Along the closed-loop paths of the law
  (reference gains, section-3 rule) the heading reaches -57 deg from that start and the
  smallest depth is about 2 m; the tests check that the points stay in front of every camera
  along those paths.
* ``y`` spans both signs so the points are not coplanar with the robot's plane ``y = 0`` and
  the vertical baseline of the virtual view (``Y = rho0``) is well observed.
* ``|x| <= 6`` is wider than the lateral spread of the starts, so the trifocal plane (vertical
  plane through a start and the target) cuts the box in a wedge that holds only part of it:
  the 2 deg conditioning filter of the virtual-target transfer drops about 6-11 % of the
  points from the published starts.

The published simulations did not bound the image, so visibility is "in front of the camera"
(``PinholeCamera.visible(..., fov="unbounded")``); with the 640 x 480 reference camera many of
these points leave the image from the far starts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from epihome.errors import InvalidParameterError
from epihome.perception.camera import RngLike, as_generator, camera_rotation

FloatArray = NDArray[np.float64]

#: Published starts ``(x m, z m, phi deg)`` of the full-scheme simulations.
REFERENCE_STARTS_DEG: tuple[tuple[float, float, float], ...] = (
    (-4.0, -6.0, -50.0),
    (-2.0, -10.0, 0.0),
    (3.0, -8.0, 40.0),
)
#: Target pose ``(x m, z m, phi rad)``.
REFERENCE_TARGET = (0.0, 0.0, 0.0)
#: Reference cloud: centre distance along ``z`` (m), box extents ``(x, y, z)`` (m), size.
REFERENCE_CENTRE_DISTANCE_M = 8.0
REFERENCE_EXTENT_M = (12.0, 6.0, 8.0)
REFERENCE_N_POINTS = 150


@dataclass(frozen=True, eq=False)
class Scene:
    """A point cloud with the robot starts and target it is meant for.

    Attributes:
        points: (N, 3) world points (m), in front of the target camera (``z > 0``).
        starts: (S, 3) start poses ``(x m, z m, phi rad)``.
        target: (3,) target pose ``(x m, z m, phi rad)`` (the origin, heading 0).
        seed: seed the points were drawn with.
    """

    points: FloatArray
    starts: FloatArray
    target: FloatArray
    seed: int


def random_point_cloud(
    n_points: int,
    rng: RngLike,
    centre_distance_m: float = REFERENCE_CENTRE_DISTANCE_M,
    extent_m: float | ArrayLike = REFERENCE_EXTENT_M,
    lateral_offset_m: float = 0.0,
    height_offset_m: float = 0.0,
) -> FloatArray:
    """``n_points`` points uniform in a box in front of the target camera, shape (N, 3) m.

    The box is centred on ``(lateral_offset_m, height_offset_m, centre_distance_m)`` with full
    side lengths ``extent_m = (ex, ey, ez)`` (a scalar means a cube): ``x in [cx - ex/2, cx +
    ex/2]`` and so on. Its near face must be in front of the target camera, ``centre_distance_m
    - ez/2 > 0``. ``rng`` is a ``np.random.Generator`` or a seed; the same seed gives the same
    cloud. With ``ey > 0`` the points spread on both sides of the robot's plane when the height
    offset is smaller than ``ey/2``.
    """
    if isinstance(n_points, bool) or not isinstance(n_points, (int, np.integer)) or n_points < 1:
        raise InvalidParameterError(f"n_points must be a positive integer, got {n_points!r}")
    ext = np.broadcast_to(np.asarray(extent_m, dtype=float), (3,)).copy()
    if not np.all(np.isfinite(ext)) or np.any(ext <= 0.0):
        raise InvalidParameterError(
            f"extent_m must be positive finite side lengths (m), got {ext.tolist()}"
        )
    centre = np.array([lateral_offset_m, height_offset_m, centre_distance_m], dtype=float)
    if not np.all(np.isfinite(centre)):
        raise InvalidParameterError(f"box centre must be finite (m), got {centre.tolist()}")
    near = centre[2] - 0.5 * ext[2]
    if near <= 0.0:
        raise InvalidParameterError(
            f"the box must lie in front of the target camera: centre_distance_m - extent_z/2 = "
            f"{near:g} m <= 0; increase centre_distance_m above {0.5 * ext[2]:g} m"
        )
    gen = as_generator(rng)
    return centre + ext * (gen.random((int(n_points), 3)) - 0.5)


def reference_scene(seed: int = 0, n_points: int = REFERENCE_N_POINTS) -> Scene:
    """The preset scene of the published full-scheme simulations (see the module docstring).

    150 points (by default) uniform in ``x in [-6, 6]``, ``y in [-3, 3]``, ``z in [4, 12]`` m,
    starts :data:`REFERENCE_STARTS_DEG` (converted to rad), target the origin with heading 0.
    """
    points = random_point_cloud(
        n_points, seed, REFERENCE_CENTRE_DISTANCE_M, REFERENCE_EXTENT_M, 0.0, 0.0
    )
    starts = np.array(REFERENCE_STARTS_DEG, dtype=float)
    starts[:, 2] = np.deg2rad(starts[:, 2])
    return Scene(points=points, starts=starts, target=np.array(REFERENCE_TARGET), seed=int(seed))


#: The planar scene's wall: its distance from the target camera along ``z`` (m) and extents.
PLANE_DISTANCE_M = REFERENCE_CENTRE_DISTANCE_M
PLANE_EXTENT_M = REFERENCE_EXTENT_M[:2]


def planar_scene(seed: int = 0, n_points: int = REFERENCE_N_POINTS) -> Scene:
    """The reference scene flattened onto one wall: ``n_points`` uniform on the plane ``z =
    8 m`` (normal ``(0, 0, 1)``, facing the target camera), ``x in [-6, 6]``, ``y in [-3, 3]``
    m, the same starts and target. A scene where a homography explains every match: the
    homography-based baseline is defined on it, and the essential matrix is ill-conditioned
    (:mod:`epihome.estimation.degeneracy`)."""
    pts = random_point_cloud(n_points, seed, PLANE_DISTANCE_M, (*PLANE_EXTENT_M, 1.0), 0.0, 0.0)
    pts[:, 2] = PLANE_DISTANCE_M
    starts = np.array(REFERENCE_STARTS_DEG, dtype=float)
    starts[:, 2] = np.deg2rad(starts[:, 2])
    return Scene(points=pts, starts=starts, target=np.array(REFERENCE_TARGET), seed=int(seed))


def depths_in_cameras(points_world: ArrayLike, poses: ArrayLike) -> FloatArray:
    """Depth (m) of every point in every robot camera: shape (M, N) for (M, 3) poses.

    Camera at ``(x, 0, z)`` with heading ``phi``; depth ``= (P - C) . (-sin phi, 0, cos phi)``
    (the third camera coordinate of ``R_wc(phi)^T (P - C)``). A single pose gives shape (1, N).
    """
    P = np.asarray(points_world, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3:
        raise InvalidParameterError(f"points_world must have shape (N, 3), got {P.shape}")
    q = np.atleast_2d(np.asarray(poses, dtype=float))
    if q.ndim != 2 or q.shape[1] != 3:
        raise InvalidParameterError(f"poses must have shape (M, 3) as (x, z, phi), got {q.shape}")
    axis = camera_rotation(q[:, 2])[:, :, 2]  # (M, 3) optical axes in the world
    C = np.column_stack([q[:, 0], np.zeros(len(q)), q[:, 1]])
    return (P @ axis.T - np.sum(C * axis, axis=1)).T  # (M, N)
