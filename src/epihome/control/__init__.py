"""Control stage: the polar law, the choice of alpha*, saturation and stability certificates."""

from epihome.control.law import Gains, PolarLaw, Saturation, choose_alpha_star
from epihome.control.stability import StabilityReport, certify

__all__ = ["Gains", "PolarLaw", "Saturation", "StabilityReport", "certify", "choose_alpha_star"]
