"""``wavehil`` command line: assembles the subcommands and dispatches.

``wavehil sim`` runs the loop in virtual time (see ``wavehil.app.simulator``); every other
subcommand registers itself from its module (``register(subparsers)``).  The flags, their
checked types and the one user-facing error they share live in :mod:`wavehil.app.flags`; this
module is the top of the application and no other module imports it.

Start-up: a command imports only its own module.  ``wavehil --help`` is built from
:data:`COMMANDS` alone (names and one-line helps, no subcommand module imported); ``wavehil CMD …``
imports CMD's module, whose ``register`` builds CMD's complete parser, and lists the other
commands from the table.  tests/test_startup.py checks the table against the modules.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import sys

import wavehil

from .errors import CliError

SIM_HELP = "run the closed loop in virtual time (deterministic, fast)"

#: the subcommands other modules add, in the order of ``--help``: command → (module whose
#: ``register(subparsers)`` adds it, its one-line help as that module gives it)
COMMANDS: dict[str, tuple[str, str]] = {
    "vehicle": ("wavehil.app.sides", "run the real-time vehicle process"),
    "ground": ("wavehil.app.sides", "run the real-time ground-station process"),
    "netem": ("wavehil.app.sides", "run the impairment shim process (raw → delivered wave keys)"),
    "up": (
        "wavehil.app.launcher",
        "start vehicle, ground station and netem shim locally (each vehicle's, with --vehicles) and fly",
    ),
    "sweep": ("wavehil.app.sweep", "run an impairment grid in parallel; results.csv + stability/error plots"),
    "tune": (
        "wavehil.app.tune",
        "search ε and the lag gains for an impairment profile; prints flags, writes a tuning file",
    ),
    "report": ("wavehil.app.report", "plots and a Markdown summary of a wavehil sim --out directory"),
    "router": ("wavehil.app.router", "run a Zenoh router (for processes in client mode: containers, several hosts)"),
    "gcs-bridge": (
        "wavehil.app.gcs.process",
        "bridge a running system to a MAVLink ground-control station over UDP",
    ),
    "tlog": ("wavehil.app.tlog", "inspect a .tlog recording (mavlogdump with the project dialect, counts)"),
    "dashboard": ("wavehil.app.dashboard", "terminal dashboard of a running system (Zenoh)"),
    "keygen": ("wavehil.app.keygen", "create a MAVLink signing key"),
    "compile": (
        "wavehil.app.compile",
        "build the flight kernels ahead of time (once per install: later runs start without numba)",
    ),
}

#: modules that add subcommands, each with ``register(subparsers)``, in the order of ``--help``
SUBCOMMAND_MODULES: list[str] = list(dict.fromkeys(module for module, _ in COMMANDS.values()))

#: ``build_parser(ALL)``: every module registers its commands (the complete parser, for tests)
ALL = "*"


def cmd_sim(args) -> int:
    if args.scenario:
        from .scenario_cli import run_scenario_cli

        return run_scenario_cli(args, harness="sim")
    from .flags import _progress_printer, sim_config
    from .fleet import fleet_from_args
    from .fleetsim import default_jobs, fleet_configs, progress_printer, run_fleet
    from .summary import format_summary

    try:
        fleet = fleet_from_args(args)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    if fleet.size > 1 and args.deliveries_from:
        raise CliError("--deliveries-from replays one vehicle's real-time run; it cannot fly --vehicles > 1")
    config = sim_config(args)
    if not args.quiet:
        from .warmup import announce_compile

        announce_compile(sys.stderr, "wavehil sim")
    show_progress = not args.quiet and sys.stderr.isatty()
    printer = _progress_printer if fleet.size == 1 else (lambda stream: progress_printer(stream, fleet.size))
    progress = printer(sys.stderr) if show_progress else None
    try:  # building every component: a value they refuse is a one-line error
        configs = fleet_configs(config, fleet)
        from .simulator import Simulation

        built = [Simulation(c) for c in configs]  # before any vehicle flies (a fleet's would fail in a worker)
    except (ValueError, OverflowError) as exc:
        raise CliError(str(exc)) from None
    if default_jobs(len(configs)) > 1:
        built = None  # the workers build their own; the parent's heap stays small for the fork
    result = run_fleet(configs, fleet, progress=progress, built=built)
    if show_progress:
        sys.stderr.write("\r" + " " * 80 + "\r")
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


def _add_sim(sub) -> None:
    from .flags import add_link_flags, add_loop_flags, add_sim_fleet_flags

    sim = sub.add_parser(
        "sim",
        help=SIM_HELP,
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
    add_sim_fleet_flags(sim)
    out = sim.add_argument_group("output")
    out.add_argument("--json", metavar="FILE", help="write the summary as JSON to FILE")
    out.add_argument(
        "--out",
        metavar="DIR",
        help="write timeseries.csv (one row per T_N; a fleet's first vehicle) and summary.json into DIR, "
        "and every vehicle's own into DIR/vehicles/ID/",
    )
    out.add_argument("--quiet", action="store_true", help="print nothing (use --json/--out)")
    sim.add_argument(
        "--deliveries-from",
        metavar="DIR",
        help="offer every wave packet at the tick a real-time run took it in (DIR: a `wavehil up "
        "--out` run directory with vehicle-deliveries.csv and ground-deliveries.csv); the same "
        "flags and seed as that run fly the same trajectory, tick slips included",
    )
    sim.set_defaults(func=cmd_sim)


def build_parser(command: str | None = ALL) -> argparse.ArgumentParser:
    """The ``wavehil`` parser, with ``command``'s subparser complete.

    ``ALL`` (the default) imports every subcommand module and builds every subparser; a command
    name imports only the module of that command; ``None`` (``wavehil --help``) imports none.
    The commands not built are listed with their one-line help, so ``--help`` and argparse's
    "invalid choice" message name them all either way.
    """
    parser = argparse.ArgumentParser(
        prog="wavehil",
        description="Passivity-based networked control of a quadrotor: wave variables over a bad network.",
    )
    parser.add_argument("--version", action="version", version=f"wavehil {wavehil.__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    if command in (ALL, "sim"):
        _add_sim(sub)
    else:
        sub.add_parser("sim", help=SIM_HELP, add_help=False)
    wanted = COMMANDS.get(command or "", ("", ""))[0]
    listed = {owner for owner, _ in COMMANDS.values()}
    for module in SUBCOMMAND_MODULES:
        if command == ALL or module == wanted or module not in listed:  # a module the table does not know: built
            importlib.import_module(module).register(sub)
        else:
            for name, (owner, helptext) in COMMANDS.items():
                if owner == module:
                    sub.add_parser(name, help=helptext, add_help=False)
    return parser


def _command_word(argv: list[str]) -> str | None:
    """The subcommand ``argv`` names: its first word that is not an option (the top level's options take no value)."""
    for word in argv:
        if word == "--":
            return None
        if not word.startswith("-"):
            return word
    return None


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(_command_word(argv))
    args = parser.parse_args(argv)
    args._argv = argv  # lets scenario runs tell given flags from defaults
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        if hasattr(args, "loop_config"):  # a command with loop flags: resolve them once, here
            from .flags import resolve_loop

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
