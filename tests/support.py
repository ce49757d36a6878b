"""Helpers for the tests (and benchmarks) that start real processes on loopback."""

from __future__ import annotations

import os
import socket

_cursor: dict[int, int] = {}


def free_base_port(start: int) -> int:
    """A base port whose six loopback ports (router … launcher) are free right now.

    Each test module searches from its own ``start`` (offset by the pid), so modules
    and parallel runs on one machine keep apart; successive calls move on by 10.
    """
    base = _cursor.get(start, start + (os.getpid() % 100) * 20)
    while base < 65000:
        socks = []
        try:
            for k in range(6):
                s = socket.socket()
                s.bind(("127.0.0.1", base + k))
                socks.append(s)
            _cursor[start] = base + 10
            return base
        except OSError:
            base += 10
        finally:
            for s in socks:
                s.close()
    raise RuntimeError(f"no six free loopback ports from {start}")


def leftover(base_port: int) -> list[str]:
    """Command lines of live (non-zombie) processes started with ``--base-port base_port``."""
    found = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as fh:
                cmd = fh.read().replace(b"\0", b" ").decode(errors="replace")
            with open(f"/proc/{pid}/stat") as fh:
                state = fh.read().split(")")[-1].split()[0]
        except OSError:
            continue
        if state != "Z" and f"--base-port {base_port} " in cmd + " ":
            found.append(cmd)
    return found


#: The signing key every test process uses (tests/conftest.py puts it in WAVEHIL_SIGNING_KEY).
TEST_SIGNING_KEY = bytes.fromhex("5761766548494c2074657374206b6579206f6e6c79202d206e6f742073656372")


def signing_for_tests():
    """The :class:`~shared.signing.SigningSetup` of the test key, as the processes resolve it."""
    from shared.signing import STREAM_REORDER_WINDOW, SigningSetup

    return SigningSetup(TEST_SIGNING_KEY, reorder_window=STREAM_REORDER_WINDOW)


def signed_endpoint(system_id: int = 254, component_id: int = 1, verify: bool = True):
    """A MavEndpoint of the test process itself (link id ``tools``): signs with the test key and
    verifies what it parses, as every process of the system does."""
    return signing_for_tests().endpoint("tools", system_id, component_id, verify=verify)


def signed_codec(system_id: int = 1, component_id: int = 1):
    """A wave codec signing and verifying with the test key (link id ``tools``)."""
    return signing_for_tests().wave_codec("tools", 4, system_id, component_id)
