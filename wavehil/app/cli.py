"""``wavehil`` command line: assembles the subcommands and dispatches.

``wavehil sim`` runs the loop in virtual time (see ``wavehil.app.simulator``); every other
subcommand registers itself from its module (``register(subparsers)``).  The flags, their
checked types and the one user-facing error they share live in :mod:`wavehil.app.flags`; this
module is the top of the application and no other module imports it.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import sys

import wavehil

from . import dashboard, keygen, launcher, report, router, sides, sweep, tlog
from .flags import CliError, _progress_printer, add_link_flags, add_loop_flags, resolve_loop, sim_config
from .gcs import process as gcs_process
from .scenario_cli import run_scenario_cli
from .simulator import Simulation
from .summary import format_summary

# modules that add subcommands, each with ``register(subparsers)``, in the order of ``--help``
SUBCOMMAND_MODULES: list[str] = [
    m.__name__ for m in (sides, launcher, sweep, report, router, gcs_process, tlog, dashboard, keygen)
]


def cmd_sim(args) -> int:
    if args.scenario:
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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="wavehil",
        description="Passivity-based networked control of a quadrotor: wave variables over a bad network.",
    )
    parser.add_argument("--version", action="version", version=f"wavehil {wavehil.__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sim = sub.add_parser(
        "sim",
        help="run the closed loop in virtual time (deterministic, fast)",
        description="Run vehicle ⇄ impaired network ⇄ ground station in virtual time.",
    )
    sim.add_argument(
        "scenario",
        nargs="?",
        metavar="SCENARIO.toml",
        help="run a scenario file (see scenarios/); explicit flags override it",
    )
    add_loop_flags(sim)
    add_link_flags(sim)
    out = sim.add_argument_group("output")
    out.add_argument("--json", metavar="FILE", help="write the summary as JSON to FILE")
    out.add_argument("--out", metavar="DIR", help="write timeseries.csv (one row per T_N) and summary.json into DIR")
    out.add_argument("--quiet", action="store_true", help="print nothing (use --json/--out)")
    sim.add_argument(
        "--deliveries-from",
        metavar="DIR",
        help="offer every wave packet at the tick a real-time run took it in (DIR: a `wavehil up "
        "--out` run directory with vehicle-deliveries.csv and ground-deliveries.csv); the same "
        "flags and seed as that run fly the same trajectory, tick slips included",
    )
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
        if hasattr(args, "loop_config"):  # a command with loop flags: resolve them once, here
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
    sys.exit(main())
