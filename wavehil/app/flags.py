"""What the ``wavehil`` subcommands share on the command line.

The one user-facing error (:class:`CliError`, defined in :mod:`wavehil.app.errors`), the checked argparse types, the run, loop and
impairment flags and what they build (:func:`link_profiles`, :func:`resolve_loop`,
:func:`sim_config`).  Every flag states its unit; bad values give a one-line error naming
the value (exit 2), never a traceback.  The subcommand modules import this module;
:mod:`wavehil.app.cli`, which assembles them, is imported by none of them.
"""

from __future__ import annotations

import argparse
import math
import os

from wavehil.groundstation.setpoint import parse_setpoint
from wavehil.netem.model import LinkProfile
from wavehil.shared.config import (
    ConfigError,
    LoopConfig,
    add_loop_config_flags,
    bounded_float,
    loop_config_from_args,
    read_loop_config,
    seed_arg,
)
from wavehil.shared.options import JitterDist, choices
from wavehil.shared.receivers import ReceiverPolicy

from .errors import CliError

#: Receiver policies offered on the command line: the passive ones (hold_last is the naive loop's).
RECEIVERS = [p.value for p in ReceiverPolicy if p.passive]

JITTER_DISTS = choices(JitterDist)


#: run length of ``sim`` and of a headless ``up`` when --duration is not given
DEFAULT_DURATION_S = 30.0


def _float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return value


def _nonneg(text: str) -> float:
    value = _float(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return value


def _positive(text: str) -> float:
    value = _float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return value


def _probability(text: str) -> float:
    value = _float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"probability must be in [0, 1], got {text!r}")
    return value


_seed = seed_arg  # the seed parser of the loop's flags (shared/config.py), one for every seed flag


def _setpoint(text: str):
    try:
        return parse_setpoint(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_link_flags(parser: argparse.ArgumentParser) -> None:
    """Impairment flags: both directions, with --up-… / --down-… overrides."""
    g = parser.add_argument_group("network impairment (both directions; --up-X / --down-X override one)")
    specs = [
        ("delay-ms", _nonneg, "one-way base delay [ms]"),
        ("jitter-ms", _nonneg, "delay jitter scale [ms] (see --jitter-dist)"),
        ("loss", _probability, "packet loss probability [0..1]"),
        ("loss-corr", _probability, "loss correlation [0..1) (bursty loss, same mean rate)"),
        ("duplicate", _probability, "duplication probability [0..1]"),
        ("corrupt", _probability, "probability of a one-bit corruption per packet [0..1]"),
    ]
    for name, typ, helptext in specs:
        g.add_argument(f"--{name}", type=typ, default=None, metavar="X", help=helptext)
        g.add_argument(f"--up-{name}", type=typ, default=None, metavar="X", help=argparse.SUPPRESS)
        g.add_argument(f"--down-{name}", type=typ, default=None, metavar="X", help=argparse.SUPPRESS)
    g.add_argument(
        "--jitter-dist", choices=JITTER_DISTS, default=None, help="jitter distribution (default uniform ±jitter)"
    )
    g.add_argument("--reorder", action="store_true", help="let jittered packets overtake each other (default FIFO)")
    g.add_argument(
        "--blackout",
        action="append",
        default=[],
        metavar="START:END",
        help="drop every packet sent in [START, END) seconds, both directions (repeatable)",
    )


def parse_blackouts(items) -> tuple[tuple[float, float], ...]:
    out = []
    for text in items:
        try:
            a, b = (float(x) for x in text.split(":"))
        except ValueError:
            raise CliError(f"--blackout expects START:END in seconds, got {text!r}") from None
        if not (math.isfinite(a) and math.isfinite(b) and 0 <= a < b):
            raise CliError(f"--blackout needs 0 <= START < END, got {text!r}")
        out.append((a, b))
    return tuple(out)


def link_profiles(args):
    """Build the (up, down) LinkProfile pair from parsed flags."""
    fields = {
        "delay-ms": "delay_ms",
        "jitter-ms": "jitter_ms",
        "loss": "loss",
        "loss-corr": "loss_corr",
        "duplicate": "duplicate",
        "corrupt": "corrupt",
    }
    blackouts = parse_blackouts(args.blackout)
    profiles = []
    for direction in ("up", "down"):
        kwargs = {"jitter_dist": args.jitter_dist or "uniform", "reorder": bool(args.reorder), "blackouts": blackouts}
        for flag, attr in fields.items():
            dest = flag.replace("-", "_")
            specific = getattr(args, f"{direction}_{dest}")
            both = getattr(args, dest)
            value = specific if specific is not None else both
            if value is not None:
                kwargs[attr] = value
        if kwargs.get("loss_corr", 0.0) >= 1.0:
            raise CliError("--loss-corr must be < 1")
        try:
            profiles.append(LinkProfile(**kwargs))
        except ValueError as exc:
            raise CliError(f"{direction}link: {exc}") from None
    return profiles[0], profiles[1]


def add_loop_flags(parser: argparse.ArgumentParser) -> None:
    """The run flags (duration, setpoints, seed) and the loop's, generated from LoopConfig's table."""
    g = parser.add_argument_group("run")
    g.add_argument(
        "--duration",
        type=bounded_float(0, 1e7, lo_open=True),
        default=None,
        metavar="S",
        help="run length [s] (default 30, or the scenario's)",
    )
    g.add_argument(
        "--setpoint",
        type=_setpoint,
        action="append",
        default=[],
        metavar="T:N,E,D,YAW",
        help="from time T [s] hold position N,E,D [m, NED: D<0 is up] and yaw [rad]; repeatable; "
        "before the first one the start position is held",
    )
    g.add_argument("--seed", type=_seed, default=None, help="random seed of the impairment model (default 0)")
    loop = parser.add_argument_group("loop (defaults → --loop-config FILE or scenario → --tuning FILE → these flags)")
    add_loop_config_flags(loop)
    loop.add_argument(
        "--tuning",
        metavar="FILE",
        default=None,
        help="apply a tuning file (TOML, as wavehil tune writes it: ε and the lag gains); flags given here override it",
    )


def add_sim_fleet_flags(parser: argparse.ArgumentParser) -> None:
    """``--vehicles N``, ``--spacing M`` (:func:`wavehil.app.fleet.add_fleet_flags`) and ``--vehicle-id``
    (the first vehicle's id), for ``wavehil sim``."""
    from .fleet import add_fleet_flags

    add_fleet_flags(parser)
    parser.add_argument(
        "--vehicle-id",
        type=int,
        default=1,
        metavar="ID",
        help="the (first) vehicle's id, its MAVLink system id (default 1)",
    )


def resolve_loop(args):
    """``args.loop``: the LoopConfig resolved once from ``--loop-config``, ``--tuning`` and the loop flags (CliError if bad)."""
    try:
        base = None
        if getattr(args, "tuning", None) and not getattr(args, "scenario", None):  # a scenario's: scenario_cli
            from .tuning import apply_tuning

            path = getattr(args, "loop_config", None)
            base = apply_tuning(read_loop_config(path) if path else LoopConfig(), args.tuning)
        args.loop = loop_config_from_args(args, base)
    except ConfigError as exc:
        raise CliError(str(exc)) from None
    return args.loop


def sim_config(args):
    from .simulator import SimConfig, read_deliveries  # here: the simulator loads the compiled loop

    up, down = link_profiles(args)
    deliveries = {"up": None, "down": None}
    run_dir = getattr(args, "deliveries_from", None)
    if run_dir:
        try:  # the ground station took in the uplink, the vehicle the downlink
            deliveries = {
                d: read_deliveries(os.path.join(run_dir, f"{role}-deliveries.csv"))
                for d, role in (("up", "ground"), ("down", "vehicle"))
            }
        except ValueError as exc:
            raise CliError(f"--deliveries-from: {exc}") from None
    loop = getattr(args, "loop", None) or resolve_loop(args)
    try:
        return SimConfig(
            duration_s=args.duration if args.duration is not None else DEFAULT_DURATION_S,
            setpoints=tuple(args.setpoint),
            loop=loop,
            up=up,
            down=down,
            seed=args.seed or 0,
            up_deliveries=deliveries["up"],
            down_deliveries=deliveries["down"],
        )
    except ValueError as exc:
        raise CliError(str(exc)) from None


def _progress_printer(stream):
    def show(t: float, total: float, factor: float) -> None:
        stream.write(f"\r[wavehil sim] {t:7.1f}/{total:.1f} s  ({100 * t / total:5.1f} %)  {factor:6.0f}x real time")
        stream.flush()

    return show
