"""The GCS side of the bridge: one UDP socket, the ground stations heard on it, the frames read from it.

:class:`UdpLink` is what one :class:`~wavehil.app.gcs.bridge.GcsBridge` owns, and what every
vehicle of a :class:`~wavehil.app.gcs.fleet.FleetBridge` shares: one socket behind one
``--gcs`` endpoint, so N MAVLink systems reach a GCS from one address (as several PX4s behind
one mavlink-router).  It never decides who a frame is for; it reads, parses and remembers who
sent something valid (every such address gets the streams for :data:`GCS_FORGET_S`).
"""

from __future__ import annotations

import select
import socket
import threading
import time

from wavehil.shared.mavendpoint import MavEndpoint
from wavehil.shared.mavlink import wavehil_v20 as mav

from .geo import parse_endpoint

__all__ = ["GCS_FORGET_S", "UdpLink"]

GCS_FORGET_S = 30.0  # a GCS address that sent nothing valid for this long gets no more streams


class UdpLink:
    """``udp:HOST:PORT`` (send to a listening GCS; replies come back to an ephemeral port) or
    ``udpin:HOST:PORT`` (listen; port 0 picks a free one, see :attr:`local_address`).

    ``lock`` serialises everything done with what this link delivers (the bridges' polls and
    their summaries from other threads).  Counters: ``rx_datagrams``, ``rx_errors`` (an
    ``OSError`` on receive, e.g. an ICMP port-unreachable reported on the socket) and the
    parser's ``rx_ep.rejects``.
    """

    def __init__(self, endpoint_spec: str, system_id: int = 1):
        self.mode, host, port = parse_endpoint(endpoint_spec)
        self.endpoint_spec = endpoint_spec
        self.rx_ep = MavEndpoint(system_id=system_id, component_id=mav.MAV_COMP_ID_AUTOPILOT1, dialect=mav)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.remote: tuple | None
        try:
            self.sock.setblocking(False)
            if self.mode == "in":
                self.sock.bind((host, port))
                self.remote = None
            else:
                self.remote = (socket.gethostbyname(host), port)
                local = "127.0.0.1" if self.remote[0].startswith("127.") else "0.0.0.0"
                self.sock.bind((local, 0))
        except OSError:
            self.sock.close()
            raise
        self.local_address = self.sock.getsockname()
        self.remotes: dict[tuple, float] = {}  # every GCS address that sent a valid frame -> when
        self.gcs_last: float | None = None  # time of the last valid GCS frame (link-loss failsafe)
        self.rx_datagrams = 0
        self.rx_errors = 0
        self.lock = threading.Lock()

    def receive(self, now: float, max_datagrams: int = 256) -> list[tuple[tuple, list]]:
        """Read what is waiting (never blocks): ``[(sender address, [parsed messages]), …]``."""
        out: list[tuple[tuple, list]] = []
        for _ in range(max_datagrams):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self.rx_errors += 1
                break
            self.rx_datagrams += 1
            msgs = self.rx_ep.parse(data)
            if msgs:  # a GCS that sent a valid frame gets the streams (several GCSs at once)
                self.remotes[addr] = now
                self.gcs_last = now
                if self.mode == "in":
                    self.remote = addr
            out.append((addr, msgs))
        return out

    def destinations(self, now: float) -> list[tuple]:
        """Where the streams go: the configured GCS (``udp:``) and every address heard from lately."""
        out = [self.remote] if self.remote is not None and self.mode == "out" else []
        for addr, seen in list(self.remotes.items()):
            if now - seen > GCS_FORGET_S and addr != self.remote:
                del self.remotes[addr]
            elif addr not in out:
                out.append(addr)
        if not out and self.remote is not None:
            out.append(self.remote)
        return out

    def wait(self, timeout: float) -> None:
        """Sleep until a datagram arrives or ``timeout`` seconds pass."""
        try:
            select.select([self.sock], [], [], max(0.0, timeout))
        except (OSError, ValueError):  # socket closed under us: close() is running
            time.sleep(max(0.0, timeout))

    def describe(self) -> str:
        if self.mode == "out" and self.remote is not None:
            return f"sending to {self.remote[0]}:{self.remote[1]}"
        return f"listening on {self.local_address[0]}:{self.local_address[1]}"

    def close(self) -> None:
        self.sock.close()
