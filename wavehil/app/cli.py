"""``wavehil`` command line.

``wavehil sim`` runs the loop in virtual time (see ``wavehil.app.simulator``).  Every
flag states its unit; bad values give a one-line error naming the value (exit 2),
never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import sys

from wavehil.shared.options import ControllerKind, JitterDist, choices
from wavehil.shared.receivers import ReceiverPolicy

#: Receiver policies offered on the command line: the passive ones (hold_last is the naive loop's).
RECEIVERS = [p.value for p in ReceiverPolicy if p.passive]

# modules that add subcommands: each has ``register(subparsers)``
SUBCOMMAND_MODULES: list[str] = ["wavehil.app.sides", "wavehil.netem.shim", "wavehil.app.launcher",
                                  "wavehil.app.sweep", "wavehil.app.report", "wavehil.app.router", "wavehil.app.gcs", "wavehil.app.tlog",
                                  "wavehil.app.dashboard", "wavehil.shared.signing"]
JITTER_DISTS = choices(JitterDist)


#: run length of ``sim`` and of a headless ``up`` when --duration is not given
DEFAULT_DURATION_S = 30.0


class CliError(Exception):
    """A user-facing error: printed as ``wavehil: error: …``, exit status 2."""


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


def _bounded(lo: float, hi: float, lo_open: bool = False):
    """A finite float in [lo, hi] (or (lo, hi]): huge or tiny values fail here, not deep in the math."""
    def parse(text: str) -> float:
        value = _float(text)
        if value < lo or value > hi or (lo_open and value == lo):
            left = "(" if lo_open else "["
            raise argparse.ArgumentTypeError(f"must be in {left}{lo:g}, {hi:g}], got {text!r}")
        return value
    return parse


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if not 0 <= value < 2**63:
        raise argparse.ArgumentTypeError(f"seed must be in [0, 2^63), got {text!r}")
    return value


def _setpoint(text: str):
    from wavehil.groundstation.setpoint import parse_setpoint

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
    g.add_argument("--jitter-dist", choices=JITTER_DISTS, default=None,
                   help="jitter distribution (default uniform ±jitter)")
    g.add_argument("--reorder", action="store_true",
                   help="let jittered packets overtake each other (default FIFO)")
    g.add_argument("--blackout", action="append", default=[], metavar="START:END",
                   help="drop every packet sent in [START, END) seconds, both directions (repeatable)")


def _blackouts(items) -> tuple[tuple[float, float], ...]:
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
    from wavehil.netem.model import LinkProfile

    fields = {"delay-ms": "delay_ms", "jitter-ms": "jitter_ms", "loss": "loss", "loss-corr": "loss_corr",
              "duplicate": "duplicate", "corrupt": "corrupt"}
    blackouts = _blackouts(args.blackout)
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
    from wavehil.shared.config import add_loop_config_flags

    g = parser.add_argument_group("run")
    g.add_argument("--duration", type=_bounded(0, 1e7, lo_open=True), default=None, metavar="S",
                   help="run length [s] (default 30, or the scenario's)")
    g.add_argument("--setpoint", type=_setpoint, action="append", default=[], metavar="T:N,E,D,YAW",
                   help="from time T [s] hold position N,E,D [m, NED: D<0 is up] and yaw [rad]; repeatable; "
                        "before the first one the start position is held")
    g.add_argument("--seed", type=_seed, default=None, help="random seed of the impairment model (default 0)")
    add_loop_config_flags(parser.add_argument_group("loop (defaults → --loop-config FILE or scenario → these flags)"))


def resolve_loop(args):
    """``args.loop``: the LoopConfig resolved once from ``--loop-config`` and the loop flags (CliError if bad)."""
    from wavehil.shared.config import ConfigError, loop_config_from_args

    try:
        args.loop = loop_config_from_args(args)
    except ConfigError as exc:
        raise CliError(str(exc)) from None
    return args.loop


def sim_config(args):
    from .simulator import SimConfig

    up, down = link_profiles(args)
    deliveries = {"up": None, "down": None}
    run_dir = getattr(args, "deliveries_from", None)
    if run_dir:
        from .simulator import read_deliveries

        try:   # the ground station took in the uplink, the vehicle the downlink
            deliveries = {d: read_deliveries(os.path.join(run_dir, f"{role}-deliveries.csv"))
                          for d, role in (("up", "ground"), ("down", "vehicle"))}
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


def cmd_sim(args) -> int:
    from .simulator import Simulation

    if args.scenario:
        from .scenario import run_scenario_cli

        return run_scenario_cli(args, harness="sim")
    config = sim_config(args)
    show_progress = not args.quiet and sys.stderr.isatty()
    progress = _progress_printer(sys.stderr) if show_progress else None
    try:
        sim = Simulation(config)  # builds every component: a value they refuse is a one-line error
    except (ValueError, OverflowError) as exc:
        raise CliError(str(exc)) from None
    result = sim.run(progress)
    if show_progress:
        sys.stderr.write("\r" + " " * 72 + "\r")
    summary = result.summary
    if args.out:
        result.write(args.out)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(summary, fh, indent=2)
            fh.write("\n")
    if not args.quiet:
        print(format_summary(summary))
    return 0


DASH = "—"


def format_summary(s: dict) -> str:
    """The human-readable summary of a run; a field that is missing or None (a run that
    never started, a child that died) prints as ``—``, never raises."""
    def get(*path):
        x = s
        for key in path:
            if not isinstance(x, dict):
                return None
            x = x.get(key)
        return x

    def num(x, fmt="{:.3f}"):
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            return DASH
        return fmt.format(x)

    def text(x):
        return DASH if x is None or x == "" else str(x)

    lines = [
        f"verdict       {text(get('verdict'))}",
        f"controller    {text(get('controller'))}  receiver {text(get('receiver'))}  model {text(get('model'))}"
        f"  ε {num(get('epsilon'), '{:g}')}",
        f"final error   {num(get('final_error_m'))} m   max {num(get('max_error_m'))} m"
        f"   rms {num(get('rms_error_m'))} m   yaw {num(get('final_yaw_error_rad'))} rad",
    ]
    for d in ("up", "down"):
        lines.append(
            f"{d + 'link':<13} sent {num(get('packets', d, 'sent'), '{}')}  delivered {num(get('packets', d, 'delivered'), '{}')}"
            f"  dropped {num(get('packets', d, 'dropped'), '{}')}  dup {num(get('packets', d, 'duplicated'), '{}')}"
            f"  reordered {num(get('packets', d, 'reordered'), '{}')}  corrupted {num(get('packets', d, 'corrupted'), '{}')}"
            f"   energy sent {num(get('ledger', d, 'sent'), '{:.4g}')} emitted {num(get('ledger', d, 'emitted'), '{:.4g}')}"
        )
    rej = get("rejected") if isinstance(get("rejected"), dict) else {}
    total = sum(v for v in rej.values() if isinstance(v, (int, float)))
    lines.append(f"rejected      {total} {rej if rej else ''}".rstrip())
    lines.append(f"ledgers hold  {text(get('ledger_holds'))}   Lemma 1 margin {num(get('lemma1_margin'), '{:.4g}')}")
    lines.append(f"speed         {num(get('realtime_factor'), '{:.0f}')}x real time"
                 f" ({num(get('simulated_s'), '{:.1f}')} s simulated)")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    from wavehil import __version__

    parser = argparse.ArgumentParser(
        prog="wavehil",
        description="Passivity-based networked control of a quadrotor: wave variables over a bad network.",
    )
    parser.add_argument("--version", action="version", version=f"wavehil {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sim = sub.add_parser("sim", help="run the closed loop in virtual time (deterministic, fast)",
                         description="Run vehicle ⇄ impaired network ⇄ ground station in virtual time.")
    sim.add_argument("scenario", nargs="?", metavar="SCENARIO.toml",
                     help="run a scenario file (see scenarios/); explicit flags override it")
    add_loop_flags(sim)
    add_link_flags(sim)
    out = sim.add_argument_group("output")
    out.add_argument("--json", metavar="FILE", help="write the summary as JSON to FILE")
    out.add_argument("--out", metavar="DIR", help="write timeseries.csv (one row per T_N) and summary.json into DIR")
    out.add_argument("--quiet", action="store_true", help="print nothing (use --json/--out)")
    sim.add_argument("--deliveries-from", metavar="DIR",
                     help="offer every wave packet at the tick a real-time run took it in (DIR: a `wavehil up "
                          "--out` run directory with vehicle-deliveries.csv and ground-deliveries.csv); the same "
                          "flags and seed as that run fly the same trajectory, tick slips included")
    sim.set_defaults(func=cmd_sim)
    for module in SUBCOMMAND_MODULES:
        importlib.import_module(module).register(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    args._argv = list(sys.argv[1:] if argv is None else argv)  # lets scenario runs tell given flags from defaults
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        if hasattr(args, "loop_config"):   # a command with loop flags: resolve them once, here
            resolve_loop(args)
        return args.func(args)
    except CliError as exc:
        print(f"wavehil: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("wavehil: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into `head` and closed: not an error
        sys.stdout = open(os.devnull, "w")
        return 0


if __name__ == "__main__":  # pragma: no cover
    # `python -m wavehil.app.cli` runs this file as __main__; use the importable module so that
    # CliError raised by subcommand modules (which import wavehil.app.cli) is the one caught here
    from wavehil.app.cli import main as _main

    sys.exit(_main())
