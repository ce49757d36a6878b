"""The bridge's parameter table: what a GCS lists, reads and sets (all MAV_PARAM_TYPE_REAL32)."""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["PARAM_INDEX", "PARAMS", "Param"]


@dataclass(frozen=True)
class Param:
    """One GCS parameter (sent as MAV_PARAM_TYPE_REAL32).

    ``live`` names the WAVEHIL_MODE field a PARAM_SET switches at once
    (``controller``, ``receiver``, ``epsilon``), ``"bridge"`` a setting of
    the bridge itself, None a value that is only stored and reported (it
    applies at the next start).  ``readonly`` ones reject every PARAM_SET.
    """

    name: str
    default: float
    lo: float
    hi: float
    integer: bool = False
    lo_open: bool = False
    live: str | None = None
    readonly: bool = False
    doc: str = ""

    def check(self, value) -> float:
        """The accepted value, or ValueError saying why not."""
        if self.readonly:
            raise ValueError("read-only")
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"not a number: {value!r}") from None
        if not math.isfinite(v):
            raise ValueError("not finite")
        if self.integer:
            if v != round(v):
                raise ValueError("must be an integer")
            v = float(round(v))
        if v < self.lo or v > self.hi or (self.lo_open and v == self.lo):
            lo = "(" if self.lo_open else "["
            raise ValueError(f"outside {lo}{self.lo:g}, {self.hi:g}]")
        return v


#: The parameter table, in PARAM_VALUE index order.
PARAMS: tuple[Param, ...] = (
    Param("WH_CONTROLLER", 0, 0, 1, integer=True, live="controller", doc="0 passive (wave variables), 1 naive"),
    Param("WH_RECEIVER", 1, 0, 2, integer=True, live="receiver", doc="wave receiver: 0 zero, 1 budget, 2 playout"),
    Param("WH_EPSILON", 6.0, 0.0, 1000.0, lo_open=True, live="epsilon", doc="scattering gain ε"),
    Param("WH_KP", 2.0, 0.0, 1000.0, doc="compensator K_P"),
    Param("WH_KI", 4.0, 0.0, 1000.0, lo_open=True, doc="compensator K_I"),
    Param("WH_OMEGA_I", 3.0, 0.0, 1000.0, lo_open=True, doc="compensator ω_I [rad/s]"),
    Param("WH_EPSILON_B", 0.002, 0.0, 1.0, lo_open=True, doc="compensator ε_b"),
    Param("WH_PERIOD_MS", 20.0, 0.0, 1000.0, lo_open=True, doc="network period T_N [ms]"),
    Param("WH_STEP_MS", 1.0, 0.0, 100.0, lo_open=True, doc="vehicle step h [ms]"),
    Param("WH_TELEM_HZ", 50.0, 0.0, 1000.0, lo_open=True, doc="vehicle telemetry rate [Hz]"),
    Param("WH_PLAYOUT_D", 2, 0, 1000, integer=True, doc="playout receiver delay [periods]"),
    Param(
        "WH_TKOFF_ALT",
        2.5,
        -1000.0,
        1000.0,
        live="bridge",
        doc="NAV_TAKEOFF altitude above home when param7 is NaN [m]",
    ),
    Param("WH_FENCE_M", 50.0, 0, 0, readonly=True, doc="horizontal geofence radius [m]"),
    Param("WH_ALT_MAX_M", 30.0, 0, 0, readonly=True, doc="highest setpoint altitude [m]"),
    Param("WH_ALT_MIN_M", -5.0, 0, 0, readonly=True, doc="lowest setpoint altitude [m]"),
    Param("WH_MAX_STEP_M", 20.0, 0, 0, readonly=True, doc="largest setpoint jump [m]"),
)
#: Index of each parameter in :data:`PARAMS` by name.
PARAM_INDEX = {p.name: i for i, p in enumerate(PARAMS)}
