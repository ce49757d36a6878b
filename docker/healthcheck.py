#!/usr/bin/env python3
"""Container health check: is this role's Zenoh liveliness token visible through the router?

    healthcheck.py router                 # wavehil/router/alive
    healthcheck.py vehicle                # wavehil/<VEHICLE_ID>/alive/vehicle.running
    healthcheck.py netem --session-only   # wavehil/<VEHICLE_ID>/alive/netem (session up, loop maybe not)

Opens a short client session to ``--connect`` (default ``$WAVEHIL_ROUTER``, else
tcp/127.0.0.1:7447), asks for the token with a liveliness query and exits 0 if
it is there, 1 if not (or if the router cannot be reached), always closing the
session.  vehicle, ground and netem announce ``<role>.running`` once their loop
runs, so that is what is checked unless ``--session-only``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

LOOP_ROLES = ("vehicle", "ground", "netem")


def token_key(role: str, vehicle_id: int, session_only: bool = False) -> str:
    if role == "router":
        return "wavehil/router/alive"
    suffix = ".running" if role in LOOP_ROLES and not session_only else ""
    return f"wavehil/{vehicle_id}/alive/{role}{suffix}"


def client_config(endpoint: str):
    import zenoh

    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps("client"))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("listen/endpoints", "[]")
    cfg.insert_json5("connect/endpoints", json.dumps([endpoint]))
    return cfg


def check(endpoint: str, key: str, timeout_s: float) -> tuple[bool, str]:
    import zenoh

    try:
        session = zenoh.open(client_config(endpoint))
    except zenoh.ZError as exc:
        return False, f"cannot reach {endpoint}: {str(exc).split(' at ')[0]}"
    try:
        found = [str(r.ok.key_expr) for r in session.liveliness().get(key, timeout=timeout_s) if r.ok is not None]
    finally:
        session.close()
    return (True, f"{key} alive") if found else (False, f"{key} not alive (asked {endpoint})")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("role", help="router, vehicle, ground, netem, dashboard, launcher, …")
    p.add_argument("--connect", default=os.environ.get("WAVEHIL_ROUTER") or "tcp/127.0.0.1:7447", metavar="ENDPOINT")
    p.add_argument("--vehicle-id", type=int, default=int(os.environ.get("VEHICLE_ID") or 1), metavar="ID")
    p.add_argument("--session-only", action="store_true", help="accept <role> without <role>.running")
    p.add_argument("--timeout", type=float, default=2.0, metavar="S", help="liveliness query timeout (default 2 s)")
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args(argv)
    ok, text = check(args.connect, token_key(args.role, args.vehicle_id, args.session_only), args.timeout)
    if not args.quiet:
        print(("healthy: " if ok else "unhealthy: ") + text)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
