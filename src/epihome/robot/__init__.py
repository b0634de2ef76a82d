"""Robot stage: unicycle kinematics and exact zero-order-hold integration."""

from epihome.robot.kinematics import (
    UnicycleBatch,
    alpha_wrap_low,
    bearing,
    cartesian_rates,
    cartesian_to_polar,
    integrate_exact,
    polar_rates,
    polar_to_cartesian,
    wrap_angle,
)

__all__ = [
    "alpha_wrap_low",
    "bearing",
    "cartesian_rates",
    "cartesian_to_polar",
    "UnicycleBatch",
    "integrate_exact",
    "polar_rates",
    "polar_to_cartesian",
    "wrap_angle",
]
