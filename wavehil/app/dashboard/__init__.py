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
    """Add ``wavehil dashboard`` to the CLI's subparsers."""
    from .app import register as _register

    _register(sub)


def dashboard_command(args) -> list[str]:
    """Command line that starts the dashboard as a child process of ``wavehil up``.

    Forwards the transport flags of the launcher's ``args`` (vehicle id, base
    port, connect endpoints, Zenoh mode, multicast, extra config) and passes the
    calling process (the launcher) as ``--parent-pid``: the dashboard stops when it
    dies (:mod:`wavehil.shared.supervision`).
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
    cmd += ["--parent-pid", str(os.getpid())]
    return cmd


__all__ = ["dashboard_command", "register"]
