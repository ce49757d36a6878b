#!/usr/bin/env python3
"""Entrypoint of the wavehil image: ``wavehil`` with flags taken from the environment.

``docker run IMAGE ARGS…`` runs ``wavehil ARGS…``.  For the roles below, flags
are also built from environment variables (unset or empty ones are skipped, and
a flag the command line already gives is never added again), inserted right
after the subcommand, then the process is replaced by ``wavehil`` (PID 1 gets
SIGTERM from ``docker stop`` and closes its Zenoh session).

=======================  ==================================  ===============================
variable                 flag                                subcommands
=======================  ==================================  ===============================
WAVEHIL_ROUTER           --zenoh-mode client --connect EP    vehicle ground netem dashboard up
                         --listen EP                         router
VEHICLE_ID               --vehicle-id ID                     vehicle ground netem dashboard up
WAVEHIL_ZENOH_CONFIG     --zenoh-config FILE                 all of the above and router
WAVEHIL_CONTROLLER       --controller passive|naive          vehicle ground up
WAVEHIL_RECEIVER         --receiver zero|budget|playout      vehicle ground up
WAVEHIL_PERIOD_MS        --period-ms MS                      vehicle ground up
WAVEHIL_EPSILON          --epsilon EPS                       vehicle ground up
WAVEHIL_SETPOINTS        --setpoint T:N,E,D,YAW (each one;   ground up
                         separated by spaces or ';')
WAVEHIL_DELAY_MS …       --delay-ms, --jitter-ms, --loss,    netem up
                         --loss-corr, --duplicate, --corrupt,
                         --jitter-dist, --seed, --blackout
                         (WAVEHIL_BLACKOUTS, space/';'),
                         --reorder (WAVEHIL_REORDER=1)
WAVEHIL_DURATION         --duration S                        vehicle ground netem up router
WAVEHIL_VEHICLES         --vehicles N (a fleet, ids from     up dashboard
                         VEHICLE_ID on)
WAVEHIL_SPACING          --spacing M                         up dashboard
WAVEHIL_SUMMARY_DIR      --summary-file DIR/ROLE-ID.json     vehicle ground netem
WAVEHIL_ARGS             appended as is (shell words)        any
=======================  ==================================  ===============================

The command line it runs is printed on stderr first (WAVEHIL_ENTRYPOINT_QUIET=1 hides it).
"""

from __future__ import annotations

import os
import shlex
import sys

CLIENT_ROLES = ("vehicle", "ground", "netem", "dashboard", "up")
LOOP_ROLES = ("vehicle", "ground", "up")
LINK_ROLES = ("netem", "up")

# (environment variable, flag, subcommands that take it)
SIMPLE = [
    ("VEHICLE_ID", "--vehicle-id", CLIENT_ROLES),
    ("WAVEHIL_ZENOH_CONFIG", "--zenoh-config", CLIENT_ROLES + ("router",)),
    ("WAVEHIL_CONTROLLER", "--controller", LOOP_ROLES),
    ("WAVEHIL_RECEIVER", "--receiver", LOOP_ROLES),
    ("WAVEHIL_PERIOD_MS", "--period-ms", LOOP_ROLES),
    ("WAVEHIL_EPSILON", "--epsilon", LOOP_ROLES),
    ("WAVEHIL_DELAY_MS", "--delay-ms", LINK_ROLES),
    ("WAVEHIL_JITTER_MS", "--jitter-ms", LINK_ROLES),
    ("WAVEHIL_LOSS", "--loss", LINK_ROLES),
    ("WAVEHIL_LOSS_CORR", "--loss-corr", LINK_ROLES),
    ("WAVEHIL_DUPLICATE", "--duplicate", LINK_ROLES),
    ("WAVEHIL_CORRUPT", "--corrupt", LINK_ROLES),
    ("WAVEHIL_JITTER_DIST", "--jitter-dist", LINK_ROLES),
    ("WAVEHIL_SEED", "--seed", LINK_ROLES),
    ("WAVEHIL_DURATION", "--duration", ("vehicle", "ground", "netem", "up", "router")),
    ("WAVEHIL_VEHICLES", "--vehicles", ("up", "dashboard")),
    ("WAVEHIL_SPACING", "--spacing", ("up", "dashboard")),
]
# (environment variable holding several values, repeatable flag, subcommands)
LISTS = [
    ("WAVEHIL_SETPOINTS", "--setpoint", ("ground", "up")),
    ("WAVEHIL_BLACKOUTS", "--blackout", LINK_ROLES),
]
TRUE = {"1", "true", "yes", "on"}


def _given(args: list[str], flag: str) -> bool:
    return any(a == flag or a.startswith(flag + "=") for a in args)


def env_flags(command: str, args: list[str], env) -> list[str]:
    """The flags the environment adds to ``wavehil COMMAND ARGS``."""
    out: list[str] = []

    def add(flag: str, *values: str) -> None:
        if not _given(args, flag):
            out.extend((flag,) + values)

    router = env.get("WAVEHIL_ROUTER", "").strip()
    if router:
        if command == "router":
            add("--listen", router)
        elif command in CLIENT_ROLES:
            add("--zenoh-mode", "client")
            add("--connect", router)
    for var, flag, roles in SIMPLE:
        value = env.get(var, "").strip()
        if value and command in roles:
            add(flag, value)
    for var, flag, roles in LISTS:
        items = env.get(var, "").replace(";", " ").split()
        if items and command in roles and not _given(args, flag):
            for item in items:
                out += [flag, item]
    if command in LINK_ROLES and env.get("WAVEHIL_REORDER", "").strip().lower() in TRUE:
        add("--reorder")
    summary_dir = env.get("WAVEHIL_SUMMARY_DIR", "").strip()
    if summary_dir and command in ("vehicle", "ground", "netem"):
        vid = env.get("VEHICLE_ID", "").strip() or "1"
        add("--summary-file", os.path.join(summary_dir, f"{command}-{vid}.json"))
    return out


def build_argv(argv: list[str], env) -> list[str]:
    """``wavehil`` + the subcommand + flags from the environment + the rest of ``argv``."""
    extra = shlex.split(env.get("WAVEHIL_ARGS", ""))
    if not argv or argv[0].startswith("-"):
        return ["wavehil", *argv, *extra]
    command, rest = argv[0], argv[1:]
    return ["wavehil", command, *env_flags(command, rest + extra, env), *rest, *extra]


def router_registered() -> bool:
    try:
        from wavehil.app.cli import SUBCOMMAND_MODULES
    except ImportError:
        return True
    return "wavehil.app.router" in SUBCOMMAND_MODULES


def main() -> None:
    argv = build_argv(sys.argv[1:], os.environ)
    if argv[1:2] == ["router"] and not router_registered():
        # `wavehil router` before wavehil.app.router is in wavehil.app.cli.SUBCOMMAND_MODULES: same flags, same code
        argv = [sys.executable, "-m", "wavehil.app.router", *argv[2:]]
    if os.environ.get("WAVEHIL_ENTRYPOINT_QUIET", "").strip().lower() not in TRUE:
        print("[entrypoint] " + shlex.join(argv), file=sys.stderr, flush=True)
    os.execvp(argv[0], argv)


if __name__ == "__main__":
    main()
