"""Observer stage: the metric scale of rho from scaled measurements and commanded velocities."""

from epihome.observer.scale import (
    OBSERVERS,
    IntegralScaleEstimator,
    NoObserver,
    PaperObserver,
    ScaleObserver,
    make_observer,
)

__all__ = [
    "OBSERVERS",
    "IntegralScaleEstimator",
    "NoObserver",
    "PaperObserver",
    "ScaleObserver",
    "make_observer",
]
