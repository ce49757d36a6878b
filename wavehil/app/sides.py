"""``wavehil vehicle``, ``wavehil ground`` and ``wavehil netem``: the command lines of the three real-time sides.

The sides (:mod:`wavehil.vehicle.process`, :mod:`wavehil.groundstation.process`,
:mod:`wavehil.netem.shim`) hold timing and I/O around their pure parts and know nothing of the
command line; this module defines their flags (the loop's generated from
:mod:`wavehil.shared.config`), builds what they are handed (the shim's links from the impairment
flags or a links file) and, for the ground station, the optional GCS bridge
(:mod:`wavehil.app.gcs.bridge`) that lives in its process.
"""

from __future__ import annotations

from wavehil.shared.config import add_loop_config_flags, bounded_float
from wavehil.shared.runtime import add_process_flags

from .flags import CliError, _setpoint, add_link_flags, link_profiles
from .gcs.arguments import add_gcs_flags, bridge_from_args


def register(sub) -> None:
    v = sub.add_parser(
        "vehicle",
        help="run the real-time vehicle process",
        description="Quadrotor + backstepping + wave transform, 1 kHz real-time loop.",
    )
    add_loop_config_flags(v.add_argument_group("loop (defaults → --loop-config FILE → these flags)"))
    v.add_argument(
        "--no-realtime", dest="realtime", action="store_false", help="do not try SCHED_FIFO / nice for the step loop"
    )
    add_process_flags(v)
    v.set_defaults(func=_vehicle)

    g = sub.add_parser(
        "ground",
        help="run the real-time ground-station process",
        description="Strictly output passive lag compensator ticking at T_N, setpoints in.",
    )
    add_loop_config_flags(g.add_argument_group("loop (defaults → --loop-config FILE → these flags)"))
    s = g.add_argument_group("setpoints")
    s.add_argument(
        "--setpoint",
        type=_setpoint,
        action="append",
        default=[],
        metavar="T:N,E,D,YAW",
        help="from time T [s] hold N,E,D [m] and yaw [rad]; repeatable",
    )
    s.add_argument(
        "--geofence-m",
        type=bounded_float(0, 1e6, lo_open=True),
        default=50.0,
        help="horizontal geofence radius for live setpoints [m] (default 50)",
    )
    s.add_argument(
        "--max-altitude-m",
        type=bounded_float(-1e4, 1e5),
        default=30.0,
        help="highest allowed setpoint altitude [m] (default 30)",
    )
    s.add_argument(
        "--min-altitude-m",
        type=bounded_float(-1e4, 1e5),
        default=-5.0,
        help="lowest allowed setpoint altitude [m] (default -5)",
    )
    add_gcs_flags(g)
    add_process_flags(g)
    g.set_defaults(func=_ground)

    n = sub.add_parser(
        "netem",
        help="run the impairment shim process (raw → delivered wave keys)",
        description="Application-level netem shim between the vehicle and the ground station.",
    )
    add_link_flags(n)
    n.add_argument("--seed", type=int, default=0, help="impairment random seed")
    n.add_argument(
        "--links-file",
        metavar="FILE",
        default=None,
        help="take both links (profiles, timed changes, traces, seed) from this JSON file "
        "(written by wavehil up for scenario runs) instead of the flags",
    )
    add_process_flags(n)
    n.set_defaults(func=_netem)


# The sides are imported by the command that runs them, not with the flags: --help loads no compiled loop.


def _vehicle(args) -> int:
    from wavehil.vehicle import process as vehicle_process

    return vehicle_process.main(args)


def _ground(args) -> int:
    from wavehil.groundstation import process as ground_process

    return ground_process.main(args, bridge_factory=lambda node, a, signing: bridge_from_args(node, a, signing=signing))


def _netem(args) -> int:
    from wavehil.netem import shim

    if args.links_file:
        try:
            links, seed = shim.read_links_file(args.links_file)
        except ValueError as exc:
            raise CliError(str(exc)) from None
        return shim.main(
            args,
            {d: links[d][0] for d in shim.DIRECTIONS},
            seed,
            schedules={d: links[d][1] for d in shim.DIRECTIONS},
            traces={d: links[d][2] for d in shim.DIRECTIONS},
        )
    up, down = link_profiles(args)
    return shim.main(args, {"up": up, "down": down}, args.seed)
