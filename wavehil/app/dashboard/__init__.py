"""Terminal dashboard (Textual) of a running wavehil system.

``wavehil dashboard`` (this package's :func:`register`) joins the Zenoh
network as role ``dashboard``.  Layout of the package:

* :mod:`.model` — pure data model: ring buffers, passivity checks and alarm
  latch, setpoint/impairment validation, command builders, trajectories;
* :mod:`.plot` and :mod:`.views` — pure renderers (braille plots, panels);
* :mod:`.feed` — the feed thread (latest-wins snapshots at ≤ 10 Hz) and the
  Zenoh node;
* :mod:`.app` — the Textual app, key map, CLI entry points.
"""

from __future__ import annotations

import os
import sys


def register(sub) -> None:
    """Add ``wavehil dashboard`` to the CLI's subparsers (Textual and Zenoh are imported when it runs)."""
    from wavehil.app.fleet import add_fleet_flags
    from wavehil.shared.signing_setup import add_signing_flags
    from wavehil.shared.supervision import add_parent_flag
    from wavehil.shared.transport import add_transport_flags

    p = sub.add_parser(
        "dashboard",
        help="terminal dashboard of a running system (Zenoh)",
        description="Live view and operator controls of a running wavehil system: vehicle, "
        "tracking, link, passivity; setpoints, presets, impairments, controller.  With a fleet "
        "(--vehicles N or --fleet FILE) a fleet page shows every vehicle and v / V selects the one operated.",
    )
    add_dashboard_flags(p)
    add_fleet_flags(p)
    add_transport_flags(p)
    add_signing_flags(p)
    add_parent_flag(p)
    p.set_defaults(func=_main)


def _main(args) -> int:
    from .app import run_dashboard

    return run_dashboard(args)


def add_dashboard_flags(p) -> None:
    g = p.add_argument_group("dashboard")
    g.add_argument("--rate-hz", type=float, default=10.0, metavar="HZ", help="redraw rate bound (default 10)")
    g.add_argument("--geofence-m", type=float, default=50.0, help="setpoint geofence radius [m] (default 50)")
    g.add_argument("--max-altitude-m", type=float, default=30.0, help="highest setpoint altitude [m] (default 30)")
    g.add_argument(
        "--min-altitude-m",
        type=float,
        default=-5.0,
        help="lowest setpoint altitude [m] (default -5, as the ground station)",
    )
    g.add_argument("--max-step-m", type=float, default=100.0, help="largest setpoint jump [m] (default 100)")
    g.add_argument(
        "--home",
        default="0,0,0,0",
        metavar="N,E,D,YAW",
        help="'go home' setpoint: NED metres and yaw in radians (default 0,0,0,0)",
    )
    g.add_argument(
        "--loop-config",
        default=None,
        metavar="FILE",
        help="the run's loop configuration (wavehil up passes its loop.json): its shaper limits and air are shown",
    )
    g.add_argument(
        "--fleet",
        default=None,
        metavar="FILE",
        help="the run's fleet (a Fleet.to_json file; wavehil up passes its fleet.json): its vehicle ids and "
        "homes, instead of --vehicles / --spacing",
    )


def dashboard_command(args, fleet_file=None) -> list[str]:
    """Command line that starts the dashboard as a child process of ``wavehil up``.

    Forwards the transport flags of the launcher's ``args`` (vehicle id, base
    port, connect endpoints, Zenoh mode, multicast, extra config) and passes the
    calling process (the launcher) as ``--parent-pid``: the dashboard stops when it
    dies (:mod:`wavehil.shared.supervision`).

    The fleet: ``fleet_file`` (the path of the run's ``Fleet.to_json`` file, e.g.
    ``RUN_DIR/fleet.json``) is passed as ``--fleet``; without one, ``--vehicles`` and
    ``--spacing`` of ``args`` are forwarded when they ask for more than one vehicle.
    """
    cmd = [
        sys.executable,
        "-m",
        "wavehil",
        "dashboard",
        "--vehicle-id",
        str(args.vehicle_id),
        "--base-port",
        str(args.base_port),
    ]
    for ep in getattr(args, "connect", None) or []:
        cmd += ["--connect", ep]
    if getattr(args, "zenoh_mode", "peer") != "peer":
        cmd += ["--zenoh-mode", args.zenoh_mode]
    if getattr(args, "multicast", False):
        cmd.append("--multicast")
    if getattr(args, "zenoh_config", None):
        cmd += ["--zenoh-config", args.zenoh_config]
    if fleet_file is not None:
        cmd += ["--fleet", os.fspath(fleet_file)]
    elif int(getattr(args, "vehicles", 1) or 1) > 1:
        cmd += ["--vehicles", str(int(args.vehicles)), "--spacing", repr(float(args.spacing))]
    cmd += ["--parent-pid", str(os.getpid())]
    return cmd


__all__ = ["dashboard_command", "register"]
