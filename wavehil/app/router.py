"""``wavehil router``: a Zenoh router for processes in client mode (containers, several hosts).

The default single-machine topology is a router-less mesh of peers (see
:mod:`wavehil.shared.transport`).  For containers, or for processes on several hosts,
every process can instead run in *client* mode and connect to one router::

    wavehil router                                   # listens on tcp/127.0.0.1:<base-port>
    wavehil vehicle --zenoh-mode client --connect tcp/127.0.0.1:17447
    wavehil ground  --zenoh-mode client --connect tcp/127.0.0.1:17447

The PyPI wheel of eclipse-zenoh has no ``zenohd`` binary, so this command opens
a session in router mode from Python: it routes every key (wave samples,
telemetry, liveliness) between its clients.  It listens on explicit endpoints
only (default ``tcp/127.0.0.1:<base-port + 0>``, never all interfaces unless
asked), multicast scouting is off unless ``--multicast``, and it declares the
liveliness token ``wavehil/router/alive`` so health checks can see it.  It runs
until SIGINT/SIGTERM (or ``--duration``) and always closes its session.
"""

from __future__ import annotations

import argparse
import sys
import time

from wavehil.shared.runtime import StopFlag, log
from wavehil.shared.transport import DEFAULT_BASE_PORT, DEFAULT_LEASE_MS, TransportConfig, _load_extra, local_endpoint

from .flags import CliError

ALIVE_KEY = "wavehil/router/alive"
READY_LINE = "router: listening on"


def add_router_flags(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("router (Zenoh)")
    g.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="listen on this Zenoh endpoint (repeatable; default tcp/127.0.0.1:<base-port>); "
        "tcp/0.0.0.0:7447 exposes it on every interface",
    )
    g.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="also connect to this router or peer (repeatable), e.g. another host's router",
    )
    g.add_argument(
        "--base-port",
        type=int,
        default=DEFAULT_BASE_PORT,
        metavar="PORT",
        help=f"the default listen port is PORT + 0 (default {DEFAULT_BASE_PORT})",
    )
    g.add_argument("--multicast", action="store_true", help="enable Zenoh multicast scouting (off by default)")
    g.add_argument(
        "--zenoh-config",
        metavar="FILE",
        help='JSON file of extra Zenoh settings as {"key/path": value} (TLS, auth, access control)',
    )
    g.add_argument(
        "--lease-ms",
        type=int,
        default=DEFAULT_LEASE_MS,
        metavar="MS",
        help=f"transport lease: a silent client is dropped after this long (default {DEFAULT_LEASE_MS}; "
        "longer than the worst stall a client should survive)",
    )
    g.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="stop after this many seconds (default: run until signalled)",
    )
    g.add_argument(
        "--status-every",
        type=float,
        default=0.0,
        metavar="S",
        help="log the connected routers/peers every S seconds (default 0: never)",
    )


def router_config(args) -> TransportConfig:
    listen = tuple(args.listen) or (local_endpoint("router", args.base_port),)
    extra = tuple(_load_extra(args.zenoh_config).items()) if args.zenoh_config else ()
    return TransportConfig(
        mode="router",
        listen=listen,
        connect=tuple(args.connect),
        multicast=args.multicast,
        lease_ms=args.lease_ms,
        extra=extra,
    )


def run_router(args) -> int:
    import zenoh  # here: --help does not load the Zenoh runtime

    if not (0 < args.base_port <= 65535):
        raise CliError(f"--base-port must be in 1..65535, got {args.base_port}")
    if args.duration is not None and not args.duration > 0:
        raise CliError(f"--duration must be > 0, got {args.duration}")
    try:
        transport = router_config(args)
        config = transport.zenoh_config()
    except ValueError as exc:
        raise CliError(str(exc)) from None
    stop = StopFlag().install()
    try:
        session = zenoh.open(config)
    except zenoh.ZError as exc:  # e.g. the port is taken: the router cannot listen
        log("router", f"error: cannot open a router session listening on {', '.join(transport.listen)}: {exc}")
        return 1
    token = None
    try:
        token = session.liveliness().declare_token(ALIVE_KEY)
        log(
            "router",
            f"{READY_LINE} {', '.join(transport.listen)}"
            + (f"; connecting to {', '.join(transport.connect)}" if transport.connect else "")
            + f" (zid {session.info.zid()})",
        )
        t_end = None if args.duration is None else time.monotonic() + args.duration
        next_status = time.monotonic() + args.status_every if args.status_every > 0 else None
        while not stop.is_set():
            now = time.monotonic()
            if t_end is not None and now >= t_end:
                break
            if next_status is not None and now >= next_status:
                next_status += args.status_every
                log(
                    "router",
                    f"routers {len(list(session.info.routers_zid()))}  peers {len(list(session.info.peers_zid()))}",
                )
            wait = 0.5 if t_end is None else min(0.5, max(t_end - now, 0.0))
            stop.event.wait(wait)
    finally:
        if token is not None:
            try:
                token.undeclare()
            except Exception:  # the session may already be going away
                pass
        session.close()
    log("router", f"stopped ({stop.reason or 'duration reached'})")
    return 0


def register(sub) -> None:
    p = sub.add_parser(
        "router",
        help="run a Zenoh router (for processes in client mode: containers, several hosts)",
        description="A Zenoh router session: clients connect with --zenoh-mode client --connect tcp/127.0.0.1:<port>.",
    )
    add_router_flags(p)
    p.set_defaults(func=run_router)


def main_argv(argv=None) -> int:
    """Run ``wavehil router`` with these arguments (usable before the subcommand is registered)."""
    parser = argparse.ArgumentParser(prog="wavehil router", description="A Zenoh router for wavehil clients.")
    add_router_flags(parser)
    args = parser.parse_args(argv)
    try:
        return run_router(args)
    except CliError as exc:
        print(f"wavehil: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main_argv())
