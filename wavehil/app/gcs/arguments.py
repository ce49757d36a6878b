"""The GCS flags of ``wavehil up`` and ``wavehil ground`` and the bridge they configure."""

from __future__ import annotations

import argparse
import math
from typing import TYPE_CHECKING

from wavehil.groundstation.setpoint import SetpointLimits
from wavehil.shared.config import LoopConfig, loop_flag_changes
from wavehil.shared.mavcodes import controller_code, receiver_code

from .geo import DEFAULT_HOME, parse_endpoint, parse_home, shifted_home

if TYPE_CHECKING:
    from wavehil.app.fleet import Fleet

    from .bridge import GcsBridge
    from .fleetbridge import FleetBridge

__all__ = ["add_gcs_flags", "bridge_from_args", "endpoint_arg", "home_arg", "limits_from_args", "params_from_args"]


def params_from_args(args) -> dict:
    """Initial parameter values from the loop configuration of a parsed ``up`` / ``ground`` namespace.

    ``args.loop`` (a LoopConfig) when the command resolved one; otherwise the loop flags given.
    """
    loop = getattr(args, "loop", None)
    if not isinstance(loop, LoopConfig):
        loop = LoopConfig().replace(**loop_flag_changes(args))  # ConfigError (a ValueError) names a bad value
    return {
        "WH_CONTROLLER": controller_code(loop.controller.value),
        "WH_RECEIVER": receiver_code(loop.receiver.value),
        "WH_KP": loop.kp,
        "WH_KI": loop.ki,
        "WH_OMEGA_I": loop.omega_i,
        "WH_EPSILON_B": loop.epsilon_b,
        "WH_PERIOD_MS": loop.period_s * 1e3,
        "WH_STEP_MS": loop.step_s * 1e3,
        "WH_TELEM_HZ": loop.telemetry_hz,
        "WH_PLAYOUT_D": loop.playout_ticks,
        "WH_EPSILON": loop.scattering_gain,
    } | {  # PX4's speed limits are the ground's reference shaper limits (an unlimited one keeps the default)
        name: value
        for name, value in (
            ("MPC_XY_VEL_MAX", loop.shape_speed_h),
            ("MPC_Z_VEL_MAX_UP", loop.shape_speed_v),
            ("MPC_Z_VEL_MAX_DN", loop.shape_speed_v),
        )
        if math.isfinite(value)
    }


def limits_from_args(args):
    """The dashboard's SetpointLimits from ``--geofence-m`` ... when present (defaults 50, 30, -5, 100)."""
    return SetpointLimits(
        getattr(args, "geofence_m", None) or 50.0,
        getattr(args, "max_altitude_m", None) or 30.0,
        _first(getattr(args, "min_altitude_m", None), -5.0),
        getattr(args, "max_step_m", None) or 100.0,
    )


def _first(value, default):
    return default if value is None else value


def home_arg(text: str):
    try:
        return parse_home(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def endpoint_arg(text: str) -> str:
    try:
        parse_endpoint(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def add_gcs_flags(parser, home_flag: str = "--gcs-home") -> None:
    """``--gcs ENDPOINT`` (default: no bridge) and ``--gcs-home LAT,LON,ALT`` for ``up`` / ``ground``."""
    g = (
        parser.add_argument_group("ground-control station (MAVLink on UDP)")
        if isinstance(parser, argparse.ArgumentParser)
        else parser
    )
    g.add_argument(
        "--gcs",
        type=endpoint_arg,
        default=None,
        metavar="udp:HOST:PORT",
        help="speak standard MAVLink 2 to a GCS: udp:HOST:PORT sends to a GCS listening there "
        "(QGroundControl: udp:127.0.0.1:14550), udpin:HOST:PORT listens",
    )
    g.add_argument(
        home_flag,
        dest="gcs_home",
        type=home_arg,
        default=DEFAULT_HOME,
        metavar="LAT,LON,ALT",
        help="geodetic position of the NED origin shown to the GCS (default PX4 SITL's "
        f"{DEFAULT_HOME[0]},{DEFAULT_HOME[1]},{DEFAULT_HOME[2]:g})",
    )


def bridge_from_args(
    node, args, start: bool = True, signing=None, fleet: Fleet | None = None
) -> GcsBridge | FleetBridge | None:
    """A bridge configured from ``args`` (None when ``--gcs`` was not given); started unless ``start=False``.

    ``signing``: the process's ``wavehil.shared.signing_setup.SigningSetup`` when Zenoh frames are signed.
    ``fleet``: a :class:`wavehil.app.fleet.Fleet`; with more than one vehicle the result is a
    :class:`~wavehil.app.gcs.fleetbridge.FleetBridge` (every vehicle its own MAVLink system behind the one
    ``--gcs`` endpoint, on one thread; same ``start`` / ``poll`` / ``wait`` / ``close`` / ``summary`` /
    ``describe``); with one, that vehicle's bridge (its id, its home shifted onto ``--gcs-home``).
    """
    spec = getattr(args, "gcs", None)
    if not spec:
        return None
    # here: the bridge speaks the whole dialect (1.8 MB); a run without --gcs never loads it
    from .bridge import GcsBridge

    home = getattr(args, "gcs_home", DEFAULT_HOME)
    bridge: GcsBridge | FleetBridge
    if fleet is not None and fleet.size > 1:
        from .fleetbridge import FleetBridge

        bridge = FleetBridge(
            node,
            spec,
            fleet,
            home=home,
            params=params_from_args(args),
            limits=limits_from_args(args),
            signing=signing,
        )
    else:
        member = fleet.members[0] if fleet is not None else None
        bridge = GcsBridge(
            node,
            spec,
            home=home if member is None else shifted_home(home, member.home),
            vehicle_id=getattr(args, "vehicle_id", None) if member is None else member.vehicle_id,
            params=params_from_args(args),
            limits=limits_from_args(args),
            signing=signing,
        )
    if start:
        bridge.start()
    return bridge
