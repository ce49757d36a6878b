"""``wavehil vehicle`` and ``wavehil ground``: the command lines of the two real-time sides.

The sides (:mod:`wavehil.vehicle.process`, :mod:`wavehil.groundstation.process`) hold timing and
I/O around their pure nodes and know nothing of the command line; this module defines their
flags (the loop's generated from :mod:`wavehil.shared.config`) and, for the ground station,
builds the optional GCS bridge (:mod:`wavehil.app.gcs`) that lives in its process.
"""

from __future__ import annotations

from wavehil.shared.config import add_loop_config_flags
from wavehil.shared.runtime import add_process_flags

from .cli import _bounded, _setpoint
from .gcs import add_gcs_flags, bridge_from_args


def register(sub) -> None:
    v = sub.add_parser("vehicle", help="run the real-time vehicle process",
                       description="Quadrotor + backstepping + wave transform, 1 kHz real-time loop.")
    add_loop_config_flags(v.add_argument_group("loop (defaults → --loop-config FILE → these flags)"))
    v.add_argument("--no-realtime", dest="realtime", action="store_false",
                   help="do not try SCHED_FIFO / nice for the step loop")
    add_process_flags(v)
    v.set_defaults(func=_vehicle)

    g = sub.add_parser("ground", help="run the real-time ground-station process",
                       description="Strictly output passive lag compensator ticking at T_N, setpoints in.")
    add_loop_config_flags(g.add_argument_group("loop (defaults → --loop-config FILE → these flags)"))
    s = g.add_argument_group("setpoints")
    s.add_argument("--setpoint", type=_setpoint, action="append", default=[], metavar="T:N,E,D,YAW",
                   help="from time T [s] hold N,E,D [m] and yaw [rad]; repeatable")
    s.add_argument("--geofence-m", type=_bounded(0, 1e6, lo_open=True), default=50.0,
                   help="horizontal geofence radius for live setpoints [m] (default 50)")
    s.add_argument("--max-altitude-m", type=_bounded(-1e4, 1e5), default=30.0,
                   help="highest allowed setpoint altitude [m] (default 30)")
    s.add_argument("--min-altitude-m", type=_bounded(-1e4, 1e5), default=-5.0,
                   help="lowest allowed setpoint altitude [m] (default -5)")
    add_gcs_flags(g)
    add_process_flags(g)
    g.set_defaults(func=_ground)


def _vehicle(args) -> int:
    from wavehil.vehicle.process import main

    return main(args)


def _ground(args) -> int:
    from wavehil.groundstation.process import main

    return main(args, bridge_factory=lambda node, a, signing: bridge_from_args(node, a, signing=signing))
