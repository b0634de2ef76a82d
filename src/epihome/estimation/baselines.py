r"""Baseline estimators behind the robust estimator's call: OpenCV and plain least squares.

- :class:`OpenCVEstimator`: ``cv2.findEssentialMat`` (RANSAC or MAGSAC) on normalized points.
- :class:`LinearEstimator`: the normalized 8-point least squares on all correspondences, no
  rejection (the paper's simulations).

Both return an :class:`~epihome.estimation.base.EssentialEstimate` with the Sampson
residuals (:func:`~epihome.estimation.base.sampson_error_sq`) and the MSAC score; both are
made by :func:`~epihome.estimation.robust.make_estimator` (``"opencv"``, ``"opencv_magsac"``,
``"8point_lsq"``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from epihome.errors import InvalidParameterError, NoConsensusError
from epihome.estimation.base import (
    EssentialEstimate,
    as_correspondences,
    normalize_essential,
    sampson_error_sq,
)
from epihome.estimation.linear import essential_8point
from epihome.estimation.scoring import resolve_threshold


class OpenCVEstimator:
    """``cv2.findEssentialMat`` on normalized points (``cameraMatrix = I``) behind the same call.

    Args:
        method: ``"ransac"`` (``cv2.RANSAC``, 5-point) or ``"magsac"`` (``cv2.USAC_MAGSAC``).
        threshold / threshold_px, focal_px: as in :class:`RobustEstimator` (normalized units,
            because ``K = I``).
        prob: confidence.
        max_iters: cap on RANSAC iterations.
        seed: accepted for a uniform call shape and ignored (OpenCV seeds each call itself).

    When OpenCV returns several stacked ``3 x 3`` candidates the one with the most Sampson
    inliers is kept; no result raises :class:`NoConsensusError`. ``n_iterations`` is -1
    (OpenCV does not report it).
    """

    min_points = 5

    def __init__(
        self,
        method: str = "ransac",
        threshold: float | None = None,
        *,
        threshold_px: float | None = None,
        focal_px: float | None = None,
        prob: float = 0.999,
        max_iters: int = 1000,
        seed: object = None,
    ) -> None:
        import cv2

        flags = {"ransac": cv2.RANSAC, "magsac": cv2.USAC_MAGSAC}
        if method not in flags:
            raise InvalidParameterError(f"method must be 'ransac' or 'magsac', got {method!r}")
        if not 0.0 < prob < 1.0 or max_iters < 1:
            raise InvalidParameterError(
                f"need 0 < prob < 1 and max_iters >= 1, got {prob}, {max_iters}"
            )
        self.method = method
        self._flag = flags[method]
        self.threshold = resolve_threshold(threshold, threshold_px, focal_px)
        self.prob = float(prob)
        self.max_iters = int(max_iters)

    def __call__(self, x1: ArrayLike, x2: ArrayLike) -> EssentialEstimate:
        """Estimate ``E`` with OpenCV; see the class docstring."""
        import cv2

        h1, h2 = as_correspondences(x1, x2, self.min_points, f"OpenCV {self.method}")
        p1 = np.ascontiguousarray(h1[:, :2])
        p2 = np.ascontiguousarray(h2[:, :2])
        name = "opencv" if self.method == "ransac" else "opencv_magsac"
        try:
            E, mask = cv2.findEssentialMat(
                p1, p2, np.eye(3), self._flag, self.prob, self.threshold, self.max_iters
            )
        except cv2.error as exc:  # pragma: no cover - depends on OpenCV internals
            raise NoConsensusError(f"{name}: cv2.findEssentialMat failed: {exc}") from exc
        if E is None or E.size == 0 or E.shape[0] % 3 != 0 or not np.all(np.isfinite(E)):
            raise NoConsensusError(
                f"{name}: cv2.findEssentialMat found no essential matrix for {h1.shape[0]} "
                "points; the correspondences may be mostly wrong or degenerate, or raise "
                "the threshold"
            )
        cands = normalize_essential(np.asarray(E, dtype=float).reshape(-1, 3, 3))
        d2 = sampson_error_sq(cands, h1, h2)
        thr2 = self.threshold**2
        if cands.shape[0] == 1 and mask is not None:
            k = 0
            inliers = np.asarray(mask).ravel().astype(bool)
        else:
            k = int(np.argmax(np.count_nonzero(d2 <= thr2, axis=1)))
            inliers = d2[k] <= thr2
        return EssentialEstimate(
            E=cands[k],
            inliers=inliers,
            n_iterations=-1,
            method=name,
            residuals=np.sqrt(d2[k]),
            score=float(np.minimum(d2[k], thr2).sum()),
        )


class LinearEstimator:
    """The normalized 8-point least squares on *all* correspondences, no rejection: how the
    paper's simulations estimate ``E`` (no outliers there), behind the same call.

    Args:
        threshold / threshold_px, focal_px: as in :class:`RobustEstimator`; only the reported
            ``score`` (MSAC cost) uses it: every correspondence is an inlier.
        seed: accepted for a uniform call shape and ignored (nothing is random).

    Raises (from ``__call__``): TooFewPointsError (fewer than 8), DegenerateInputError
    (NaN/inf, a rank-deficient system). One wrong match pulls the estimate: use it where the
    paper does, not on real images.
    """

    min_points = 8

    def __init__(
        self,
        threshold: float | None = None,
        *,
        threshold_px: float | None = None,
        focal_px: float | None = None,
        seed: object = None,
    ) -> None:
        self.threshold = resolve_threshold(threshold, threshold_px, focal_px)

    def needed_inliers(self, n: int, hypotheses: int) -> int:
        """Every correspondence counts: ``max(8, n)``."""
        return max(self.min_points, n)

    def __call__(self, x1: ArrayLike, x2: ArrayLike) -> EssentialEstimate:
        """``E`` by :func:`~epihome.estimation.linear.essential_8point` on all points."""
        h1, h2 = as_correspondences(x1, x2, self.min_points, "8point_lsq")
        E = essential_8point(h1, h2)
        d2 = sampson_error_sq(E[None], h1, h2)[0]
        return EssentialEstimate(
            E=E,
            inliers=np.ones(h1.shape[0], dtype=bool),
            n_iterations=1,
            method="8point_lsq",
            residuals=np.sqrt(d2),
            score=float(np.minimum(d2, self.threshold**2).sum()),
        )
