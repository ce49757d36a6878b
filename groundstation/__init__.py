"""groundstation package of wavehil."""

from .baseline import NaiveCompensator
from .compensator import (
    METHODS,
    DiscreteLag,
    LagGains,
    WaveCompensator,
    ipesh_transform,
    lag_coefficients,
    lag_continuous,
    lag_ipesh,
    lag_tustin,
    recommended_epsilon,
)
from .setpoint import SetpointSchedule, ipes_reference, parse_setpoint

__all__ = [
    "METHODS",
    "DiscreteLag",
    "LagGains",
    "NaiveCompensator",
    "SetpointSchedule",
    "WaveCompensator",
    "ipes_reference",
    "ipesh_transform",
    "lag_coefficients",
    "lag_continuous",
    "lag_ipesh",
    "lag_tustin",
    "parse_setpoint",
    "recommended_epsilon",
]
