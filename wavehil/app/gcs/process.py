"""``wavehil gcs-bridge``: the bridge as its own process against a running system.

With ``--vehicles N`` (ids from ``--vehicle-id`` on, homes ``--spacing`` m apart east) or
``--fleet FILE`` (a :meth:`wavehil.app.fleet.Fleet.to_json` file) it serves every vehicle as its own
MAVLink system behind the one ``--gcs`` endpoint (:class:`~wavehil.app.gcs.fleetbridge.FleetBridge`).
"""

from __future__ import annotations

import time

from wavehil.app.flags import CliError
from wavehil.app.fleet import Fleet, add_fleet_flags, fleet_of_flags
from wavehil.shared.runtime import StopFlag, log, write_json
from wavehil.shared.signing_setup import add_signing_flags, signing_from_args
from wavehil.shared.transport import Keys, Node, add_transport_flags, transport_from_args

from .arguments import endpoint_arg, home_arg, limits_from_args
from .bridge import GcsBridge
from .fleetbridge import FleetBridge
from .geo import DEFAULT_HOME, shifted_home

__all__ = ["main", "register"]


def register(sub) -> None:
    """``wavehil gcs-bridge``: the bridge as its own process against a running system."""
    p = sub.add_parser(
        "gcs-bridge",
        help="bridge a running system to a MAVLink ground-control station over UDP",
        description="Speak standard MAVLink 2 (PX4-style quadrotor) on UDP for QGroundControl, "
        "MAVProxy or MAVSDK, relaying telemetry and setpoints through Zenoh.",
    )
    p.add_argument(
        "--gcs",
        type=endpoint_arg,
        default="udp:127.0.0.1:14550",
        metavar="udp:HOST:PORT",
        help="udp:HOST:PORT sends to a GCS listening there (default udp:127.0.0.1:14550, "
        "QGroundControl's port); udpin:HOST:PORT listens for a GCS",
    )
    p.add_argument(
        "--home",
        dest="gcs_home",
        type=home_arg,
        default=DEFAULT_HOME,
        metavar="LAT,LON,ALT",
        help="geodetic position of the NED origin (default PX4 SITL's home)",
    )
    p.add_argument("--geofence-m", type=float, default=50.0, help="horizontal geofence radius for GCS setpoints [m]")
    p.add_argument("--max-altitude-m", type=float, default=30.0, help="highest allowed setpoint altitude [m]")
    p.add_argument("--min-altitude-m", type=float, default=-5.0, help="lowest allowed setpoint altitude [m]")
    p.add_argument("--max-step-m", type=float, default=100.0, help="largest setpoint jump [m]")
    p.add_argument(
        "--duration", type=float, default=None, help="stop after this many seconds (default: until signalled)"
    )
    p.add_argument("--summary-file", metavar="FILE", help="write the counters as JSON here on exit")
    add_fleet_flags(p)
    p.add_argument(
        "--fleet",
        metavar="FILE",
        default=None,
        help="the fleet as JSON (wavehil.app.fleet.Fleet.to_json): every vehicle its own MAVLink system "
        "and home; instead of --vehicles / --spacing",
    )
    add_transport_flags(p)
    add_signing_flags(p)
    p.set_defaults(func=main)


def fleet_of(args) -> Fleet | None:
    """The fleet of ``--fleet FILE`` or ``--vehicles N`` (> 1), else None; ValueError saying which flag is wrong."""
    path = getattr(args, "fleet", None)
    if path or int(getattr(args, "vehicles", 1) or 1) != 1:
        return fleet_of_flags(path, args)
    return None


def main(args) -> int:
    stop = StopFlag().install()
    try:
        fleet = fleet_of(args)
        keys = Keys(args.vehicle_id if fleet is None else fleet.ids[0])
        limits = limits_from_args(args)
        transport = transport_from_args(args, "gcs")
        signing = signing_from_args(args)
    except ValueError as exc:  # a SigningKeyError too: the message says how to make a key
        raise CliError(str(exc)) from None
    log("gcs", signing.describe())
    with Node("gcs", keys, transport) as node:
        bridge: GcsBridge | FleetBridge
        try:
            if fleet is not None and fleet.size > 1:
                bridge = FleetBridge(node, args.gcs, fleet, home=args.gcs_home, limits=limits, signing=signing)
            else:
                home = args.gcs_home if fleet is None else shifted_home(args.gcs_home, fleet.members[0].home)
                bridge = GcsBridge(
                    node, args.gcs, home=home, vehicle_id=keys.vehicle_id, limits=limits, signing=signing
                )
        except (OSError, ValueError) as exc:
            raise CliError(f"cannot start the GCS bridge on {args.gcs}: {exc}") from None
        try:
            log("gcs", bridge.describe())
            node.announce("gcs.running")
            end = None if args.duration is None else time.monotonic() + args.duration
            while not stop.is_set() and (end is None or time.monotonic() < end):
                bridge.wait(0.02)
                bridge.poll()
        finally:
            bridge.close()
        summary = bridge.summary()
        each = list(summary.get("vehicles", {"": summary}).values())  # a fleet: every vehicle's counts
        sent = sum(sum(v["tx"].values()) for v in each)
        forwarded = sum(v["setpoints_forwarded"] for v in each)
        log(
            "gcs",
            f"stopped: {summary['rx_datagrams']} datagrams in, {sent} messages out"
            + (f" for {len(each)} systems" if "vehicles" in summary else "")
            + f", {bridge.bad_input} bad, {forwarded} setpoints forwarded",
        )
        write_json(args.summary_file, summary)
    return 0
