"""Estimation stage: essential matrices from normalized correspondences (docs/method.md section 6).

Convention ``x2^T E x1 = 0`` with ``x = K^-1 (u, v, 1)``, ``E = [t]_x R``, ``X2 = R X1 + t``.

- :mod:`.base`: :class:`EssentialEstimate`, the :class:`EssentialEstimator` protocol, input
  validation, Sampson distances, Hartley normalization.
- :mod:`.linear`: general normalized 8-point (least squares and batched minimal).
- :mod:`.fivepoint`: general five-point minimal solver (Nister / Stewenius), batched.
- :mod:`.refine`: Levenberg-Marquardt of ``(R, t)`` on the general, upright and planar
  manifolds, robust loss on the Sampson error.
- :mod:`.upright`: 3-point minimal solver for rotation about y (the method's ``E_cv``),
  structured least squares and exact projection.
- :mod:`.planar`: 2-point minimal solver for planar motion (``E_ct``), structured least
  squares and exact projection.
- :mod:`.decompose`: ``(R, t)`` by cheirality, pose errors.
- :mod:`.robust`: vectorized LO-MSAC (:class:`RobustEstimator`) and the factory
  (:func:`make_estimator`), composed of :mod:`.sampling` (minimal samples, stopping bound,
  consensus significance), :mod:`.scoring` (Sampson distances of one or many hypotheses),
  :mod:`.strategies` (each solver's hypotheses and refits), :mod:`.local_opt` (local
  optimization) and :mod:`.structure` (the structure check).
- :mod:`.baselines`: the OpenCV wrapper and the all-points 8-point least squares.
- :mod:`.degeneracy`: a dominant plane? A robust homography against the essential matrix
  (:func:`check_plane`, GRIC), with the homography decomposition's motions.
- :mod:`.parallax`: is there a baseline? A robust pure-rotation fit against an essential
  matrix (:func:`check_parallax`, GRIC).
"""

from __future__ import annotations

from epihome.estimation.base import (
    EssentialEstimate,
    EssentialEstimator,
    as_correspondences,
    as_homogeneous,
    hartley_matrix,
    hartley_normalization,
    hartley_normalization_batch,
    normalize_essential,
    sampson_distance,
)
from epihome.estimation.decompose import (
    decompose_essential,
    essential_from_pose,
    relative_pose_error,
    rotation_angle_deg,
    skew,
)
from epihome.estimation.degeneracy import HomographyFit, PlaneCheck, check_plane, fit_homography
from epihome.estimation.fivepoint import essential_5point, essential_5point_batch
from epihome.estimation.linear import (
    essential_8point,
    essential_8point_batch,
    project_to_essential,
)
from epihome.estimation.parallax import ParallaxCheck, check_parallax
from epihome.estimation.planar import (
    fit_planar_linear,
    planar_essential,
    planar_params,
    project_planar,
    refine_planar,
    solve_planar_2pt,
)
from epihome.estimation.refine import (
    RefineResult,
    refine_essential,
    refine_planar_lm,
    refine_pose,
    refine_upright_lm,
)
from epihome.estimation.robust import (
    DEFAULT_THRESHOLD,
    LinearEstimator,
    OpenCVEstimator,
    Ransac,
    RobustEstimator,
    make_estimator,
)
from epihome.estimation.upright import (
    fit_upright_linear,
    project_upright,
    refine_upright,
    rotation_y,
    solve_upright_3pt,
    upright_essential,
    upright_structure_residual,
)

__all__ = [
    "DEFAULT_THRESHOLD",
    "EssentialEstimate",
    "EssentialEstimator",
    "OpenCVEstimator",
    "ParallaxCheck",
    "HomographyFit",
    "PlaneCheck",
    "RefineResult",
    "Ransac",
    "RobustEstimator",
    "as_correspondences",
    "as_homogeneous",
    "check_parallax",
    "check_plane",
    "fit_homography",
    "decompose_essential",
    "essential_5point",
    "essential_5point_batch",
    "essential_8point",
    "essential_8point_batch",
    "essential_from_pose",
    "fit_planar_linear",
    "fit_upright_linear",
    "hartley_matrix",
    "hartley_normalization",
    "hartley_normalization_batch",
    "LinearEstimator",
    "make_estimator",
    "normalize_essential",
    "planar_essential",
    "planar_params",
    "project_planar",
    "project_to_essential",
    "project_upright",
    "refine_essential",
    "refine_planar_lm",
    "refine_pose",
    "refine_upright_lm",
    "refine_planar",
    "refine_upright",
    "relative_pose_error",
    "rotation_angle_deg",
    "rotation_y",
    "sampson_distance",
    "skew",
    "solve_planar_2pt",
    "solve_upright_3pt",
    "upright_essential",
    "upright_structure_residual",
]
