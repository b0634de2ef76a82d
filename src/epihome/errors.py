"""Exceptions raised by epihome.

Every exception names the offending value and, where there is one, the fix. Bad user input is
a ``ValueError`` subclass so callers that already catch ``ValueError`` keep working.
"""

from __future__ import annotations


class EpihomeError(Exception):
    """Base class of every epihome exception."""


class InvalidParameterError(EpihomeError, ValueError):
    """A parameter (gain, period, camera intrinsic, config entry, ...) is out of its domain."""


class EstimationError(EpihomeError):
    """An essential-matrix estimate could not be produced from the given correspondences."""


class TooFewPointsError(EstimationError, ValueError):
    """Fewer correspondences than the solver needs."""


class DegenerateInputError(EstimationError, ValueError):
    """Correspondences that determine no unique E: NaN/inf, identical or collinear points."""


class NoConsensusError(EstimationError):
    """A robust estimator found no hypothesis supported by enough inliers."""


class StateEstimationError(EpihomeError):
    """The state could not be read from an essential matrix (e.g. E11 = E13 = 0)."""


class RenderingUnavailableError(EpihomeError, RuntimeError):
    """No offscreen OpenGL backend works here: the rendered world cannot produce images."""


class UndefinedControllerError(EpihomeError, ValueError):
    """A controller does not apply to this input (a homography-based one without a dominant
    scene plane): not a fault of the robot or the images, a limit of that controller."""
