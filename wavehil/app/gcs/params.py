"""The bridge's parameter table: what a GCS lists, reads and sets.

Two families side by side: the ``WH_*`` tunables of the wave loop (all MAV_PARAM_TYPE_REAL32, as
before) and PX4's own names for what the emulation maps (``MIS_TAKEOFF_ALT``, ``RTL_RETURN_ALT``,
``MPC_XY_VEL_MAX``, ``NAV_DLL_ACT`` …) with PX4's types: INT32 where PX4 declares an integer.
MAVLink carries every value in PARAM_VALUE's float field; an INT32 travels *byte-wise*
(its four bytes reinterpreted as a float, :func:`encode_value` / :func:`decode_value`), as PX4 and
MAVSDK's ``get_param_int`` expect (mavlink devguide, parameter protocol, "parameter encoding").
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

__all__ = ["INT32", "PARAM_INDEX", "PARAMS", "REAL32", "Param", "decode_value", "encode_value"]

#: MAV_PARAM_TYPE values used here (common.xml).
REAL32 = 9
INT32 = 6
_INT_TYPES = {1, 2, 3, 4, 5, 6, 7, 8}  # UINT8 … INT64: all byte-wise in the float field
_I32 = struct.Struct("<i")
_F32 = struct.Struct("<f")


def encode_value(value: float, param_type: int) -> float:
    """The float that goes into PARAM_VALUE.param_value for ``value`` of ``param_type``."""
    if param_type == INT32:
        return _F32.unpack(_I32.pack(int(value)))[0]
    return float(value)


def decode_value(raw: float, param_type: int) -> float:
    """The value a PARAM_SET / PARAM_VALUE float field carries for ``param_type`` (byte-wise integers)."""
    if param_type in _INT_TYPES:
        return float(_I32.unpack(_F32.pack(raw))[0])
    return float(raw)


@dataclass(frozen=True)
class Param:
    """One GCS parameter.

    ``live`` names what a PARAM_SET changes at once: a WAVEHIL_MODE field (``controller``,
    ``receiver``, ``epsilon``), ``"shaper"`` a speed limit of the ground's reference shaper (sent
    to the ground station as a PARAM_SET ``SHAPE_SPEED_H`` / ``SHAPE_SPEED_V`` on the mode key),
    ``"bridge"`` a setting of the bridge itself (flight modes, limits, battery), None a value that
    is only stored and reported (it applies at the next start).
    ``readonly`` ones reject every PARAM_SET.  ``ptype`` is the MAV_PARAM_TYPE on the wire.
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
    ptype: int = REAL32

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
        if self.integer or self.ptype == INT32:
            if v != round(v):
                raise ValueError("must be an integer")
            v = float(round(v))
        if v < self.lo or v > self.hi or (self.lo_open and v == self.lo):
            lo = "(" if self.lo_open else "["
            raise ValueError(f"outside {lo}{self.lo:g}, {self.hi:g}]")
        return v


def _px4(name: str, default: float, lo: float, hi: float, doc: str, ptype: int = REAL32, **kw) -> Param:
    return Param(name, default, lo, hi, live=kw.pop("live", "bridge"), doc=doc, ptype=ptype, **kw)


#: The parameter table, in PARAM_VALUE index order.
PARAMS: tuple[Param, ...] = (
    Param("WH_CONTROLLER", 0, 0, 1, integer=True, live="controller", doc="0 passive (wave variables), 1 naive"),
    Param("WH_RECEIVER", 1, 0, 2, integer=True, live="receiver", doc="wave receiver: 0 zero, 1 budget, 2 playout"),
    Param("WH_EPSILON", 0.7, 0.0, 1000.0, lo_open=True, live="epsilon", doc="scattering gain ε"),
    Param("WH_KP", 2.0, 0.0, 1000.0, doc="compensator K_P"),
    Param("WH_KI", 4.0, 0.0, 1000.0, lo_open=True, doc="compensator K_I"),
    Param("WH_OMEGA_I", 2.0, 0.0, 1000.0, lo_open=True, doc="compensator ω_I [rad/s]"),
    Param("WH_EPSILON_B", 0.002, 0.0, 1.0, lo_open=True, doc="compensator ε_b"),
    Param("WH_PERIOD_MS", 20.0, 0.0, 1000.0, lo_open=True, doc="network period T_N [ms]"),
    Param("WH_STEP_MS", 1.0, 0.0, 100.0, lo_open=True, doc="vehicle step h [ms]"),
    Param("WH_TELEM_HZ", 50.0, 0.0, 1000.0, lo_open=True, doc="vehicle telemetry rate [Hz]"),
    Param("WH_PLAYOUT_D", 2, 0, 1000, integer=True, doc="playout receiver delay [periods]"),
    Param("WH_FENCE_M", 50.0, 0, 0, readonly=True, doc="horizontal geofence radius of the loop [m]"),
    Param("WH_ALT_MAX_M", 30.0, 0, 0, readonly=True, doc="highest setpoint altitude of the loop [m]"),
    Param("WH_ALT_MIN_M", -5.0, 0, 0, readonly=True, doc="lowest setpoint altitude [m]"),
    Param("WH_MAX_STEP_M", 20.0, 0, 0, readonly=True, doc="largest setpoint jump [m]"),
    # PX4's names (PX4 parameter reference); ranges narrowed to what the emulation flies
    _px4("MIS_TAKEOFF_ALT", 2.5, 0.0, 30.0, "takeoff altitude above home when NAV_TAKEOFF gives none [m]"),
    _px4("RTL_RETURN_ALT", 10.0, 0.0, 30.0, "RTL: climb to at least this altitude above home, then return [m]"),
    _px4("NAV_ACC_RAD", 0.5, 0.05, 10.0, "mission waypoint acceptance radius when the item gives none [m]"),
    _px4(
        "MPC_XY_VEL_MAX",
        1.5,
        0.0,
        20.0,
        "horizontal speed: the ground's reference shaper limit [m/s]",
        lo_open=True,
        live="shaper",
    ),
    _px4(
        "MPC_Z_VEL_MAX_UP",
        1.0,
        0.0,
        8.0,
        "ascent speed: the shaper's vertical limit (the lower of UP, DN) [m/s]",
        lo_open=True,
        live="shaper",
    ),
    _px4(
        "MPC_Z_VEL_MAX_DN",
        1.0,
        0.0,
        4.0,
        "descent speed: the shaper's vertical limit (the lower of UP, DN) [m/s]",
        lo_open=True,
        live="shaper",
    ),
    _px4("NAV_DLL_ACT", 0, 0, 3, "GCS link-loss action: 0 off, 1 hold, 2 return, 3 land", INT32),
    _px4("COM_DL_LOSS_T", 10, 5, 300, "GCS link loss after this many seconds without a GCS frame [s]", INT32),
    _px4("COM_OF_LOSS_T", 1.0, 0.0, 60.0, "offboard setpoint stream lost after this silence [s]", lo_open=True),
    _px4("COM_DISARM_LAND", 2.0, -1.0, 20.0, "auto-disarm this long after landing (< 0: never) [s]"),
    _px4("COM_DISARM_PRFLT", 10.0, -1.0, 20.0, "auto-disarm if armed on the ground without takeoff (< 0: never) [s]"),
    _px4("GF_MAX_HOR_DIST", 50.0, 0.0, 1000.0, "horizontal geofence of GCS setpoints and missions [m]", lo_open=True),
    _px4("GF_MAX_VER_DIST", 30.0, 0.0, 1000.0, "highest altitude of GCS setpoints and missions [m]", lo_open=True),
    _px4("BAT1_CAPACITY", 1500.0, 100.0, 100000.0, "emulated battery capacity [mAh]"),
    _px4("BAT1_N_CELLS", 3, 1, 16, "emulated battery cells in series", INT32),
    _px4("BAT1_V_CHARGED", 4.05, 3.0, 4.35, "cell voltage when full [V]"),
    _px4("BAT1_V_EMPTY", 3.5, 2.5, 4.0, "cell voltage when empty [V]"),
    _px4("MAV_SYS_ID", 1, 1, 255, "MAVLink system id (the vehicle id)", INT32, readonly=True),
)
#: Index of each parameter in :data:`PARAMS` by name.
PARAM_INDEX = {p.name: i for i, p in enumerate(PARAMS)}
