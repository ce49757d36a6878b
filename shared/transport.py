"""One place that builds Zenoh configuration and key expressions for every process.

Key space (``<v>`` is the vehicle id)::

    wavehil/<v>/wave/up/raw          vehicle → shim     WAVEHIL_WAVE_SAMPLE (u_s samples)
    wavehil/<v>/wave/up/delivered    shim → ground      the same frames after impairment
    wavehil/<v>/wave/down/raw        ground → shim      WAVEHIL_WAVE_SAMPLE (v_c samples, or y_c for naive)
    wavehil/<v>/wave/down/delivered  shim → vehicle
    wavehil/<v>/telemetry            vehicle            HEARTBEAT, ATTITUDE, LOCAL_POSITION_NED, WAVEHIL_LOOP_STATUS
    wavehil/<v>/ground               ground station     WAVEHIL_GROUND_STATUS
    wavehil/<v>/setpoint             anyone → ground    SET_POSITION_TARGET_LOCAL_NED (position + yaw)
    wavehil/<v>/mode                 anyone             WAVEHIL_MODE (switch passive/naive, receiver, ε)
    wavehil/<v>/netem/control        anyone → shim      WAVEHIL_LINK_CONFIG
    wavehil/<v>/netem/stats          shim               WAVEHIL_LINK_STATS (one per direction)
    wavehil/<v>/events               every process      STATUSTEXT
    wavehil/<v>/alive/<role>         liveliness tokens  role ∈ vehicle, ground, netem, dashboard, launcher

Every payload is exactly one MAVLink 2 frame.  Topology: by default every
process is a Zenoh *peer* listening on its own explicit loopback endpoint and
connecting to the others' (a full mesh, no router, multicast scouting off).
``--connect``/``--listen``/``--zenoh-mode client`` put processes behind a router for
several hosts or containers.

Rules kept here so every process obeys them: subscriber callbacks only enqueue
(nothing is published or closed from inside a Zenoh callback); sessions always
close (``Node`` is a context manager).
"""

from __future__ import annotations

import argparse
import errno
import json
import queue
import socket
import sys
import threading
import time
from dataclasses import dataclass, field

ROLES = ("netem", "vehicle", "ground", "dashboard", "launcher", "router")
DEFAULT_BASE_PORT = 17447
PORT_OFFSET = {"router": 0, "netem": 1, "vehicle": 2, "ground": 3, "dashboard": 4, "launcher": 5}
PEER_ROLES = ("netem", "vehicle", "ground")  # the roles that listen in the default mesh
#: Ports per vehicle of a fleet on the default local mesh.  Vehicle k (k = 0 … N−1) of
#: ``wavehil up --vehicles N`` has its own vehicle, ground and netem processes, which listen on
#: ``fleet_base_port(base, k) + PORT_OFFSET[role]``: the first vehicle keeps the single-vehicle
#: ports, and each further one takes the next block of ten (a fleet of N needs 10·N ports).
FLEET_PORT_STRIDE = 10

#: Zenoh transport lease.  A peer that sends nothing (not even a keep-alive, sent lease/4
#: apart by Zenoh's own threads) for this long is dropped with its liveliness tokens.  It
#: is longer than the worst starvation the system rides out (a process stopped or starved
#: for 5 s keeps its session); a process that is only late is told apart by
#: ``wavehil.app.health`` from its silence, a dead one (kill -9) by its closed TCP connection.
DEFAULT_LEASE_MS = 10_000
#: Handshake timeout of the local mesh, both ways (Zenoh's default is 10 s).  On loopback a
#: handshake takes milliseconds; a listener that accepts and never answers (a foreign program
#: on a peer's port) would otherwise hold ``session.close()`` for up to 10 s, and a connection
#: that never speaks would hold one of our accept slots as long.
LOCAL_HANDSHAKE_TIMEOUT_MS = 3_000
#: Batches the transmit queue of each link holds for REAL_TIME frames (Zenoh's default: 2,
#: maximum 16).  A publisher with DROP congestion control waits 1 ms for room and then drops;
#: a relay that wakes late sends the frames that fell due meanwhile back to back, and with two
#: places a short burst was dropped (a loaded machine lost 4–29 of 300 delivered frames).  A
#: dead or stopped peer still only costs queue space: once it is full, frames are dropped.
REAL_TIME_QUEUE_BATCHES = 16
#: Connect retry of the local mesh, first and longest wait [ms] (Zenoh's default: 1 s doubling
#: to 4 s).  ``wavehil up`` opens its own session before its children listen, and each child
#: may start before the others: with Zenoh's default a connection came up to 4 s after the port
#: was open, and the launcher saw every child late.  On loopback a refused connect costs
#: microseconds, so retrying every 50-500 ms costs nothing.
LOCAL_CONNECT_RETRY_MS = (50, 500)
#: In peer mode ``zenoh.open`` waits up to Zenoh's scouting delay (500 ms) for the connect
#: endpoints before it returns.  On the local mesh the peers start together and none of them
#: listens yet when the first opens, so every process of ``wavehil up`` sat out the whole delay
#: before building (loading its kernels).  The local mesh's sessions return at once and connect
#: in the background (retrying as above); readiness is what the liveliness tokens say, as before.
LOCAL_WAIT_FOR_PEERS_AT_OPEN = False
#: How long ``Node.close`` waits for the session to close before giving up on it.
CLOSE_TIMEOUT_S = 4.0


class Keys:
    """Key expressions of one vehicle (see the module docstring)."""

    def __init__(self, vehicle_id: int = 1, prefix: str = "wavehil"):
        if not (isinstance(vehicle_id, int) and 1 <= vehicle_id <= 255):
            raise ValueError(f"vehicle id must be an integer in 1..255 (a MAVLink system id), got {vehicle_id!r}")
        self.vehicle_id = vehicle_id
        self.prefix = prefix
        self.base = f"{prefix}/{vehicle_id}"

    def wave(self, direction: str, stage: str) -> str:
        if direction not in ("up", "down") or stage not in ("raw", "delivered"):
            raise ValueError(f"no wave key for {direction!r}/{stage!r}")
        return f"{self.base}/wave/{direction}/{stage}"

    @property
    def telemetry(self) -> str:
        return f"{self.base}/telemetry"

    @property
    def ground(self) -> str:
        return f"{self.base}/ground"

    @property
    def setpoint(self) -> str:
        return f"{self.base}/setpoint"

    @property
    def mode(self) -> str:
        return f"{self.base}/mode"

    @property
    def netem_control(self) -> str:
        return f"{self.base}/netem/control"

    @property
    def netem_stats(self) -> str:
        return f"{self.base}/netem/stats"

    @property
    def events(self) -> str:
        return f"{self.base}/events"

    def alive(self, role: str = "*") -> str:
        return f"{self.base}/alive/{role}"


@dataclass(frozen=True)
class TransportConfig:
    """How a process joins the Zenoh network."""

    mode: str = "peer"  # peer | client | router
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast: bool = False
    lease_ms: int | None = DEFAULT_LEASE_MS
    handshake_timeout_ms: int | None = None  # open and accept timeouts (None: Zenoh's 10 s)
    connect_retry_ms: tuple[int, int] | None = None  # first and longest connect retry wait (None: Zenoh's)
    wait_for_peers_at_open: bool | None = None  # open returns once connected, up to 500 ms (None: Zenoh's, True)
    extra: tuple[tuple[str, object], ...] = ()  # (json5 key path, value) pairs, e.g. TLS or auth settings

    def __post_init__(self):
        if self.mode not in ("peer", "client", "router"):
            raise ValueError(f"zenoh mode must be peer, client or router, got {self.mode!r}")
        for ep in self.listen + self.connect:
            if not isinstance(ep, str) or "/" not in ep:
                raise ValueError(f"zenoh endpoint must look like tcp/127.0.0.1:7447, got {ep!r}")
        if self.lease_ms is not None and self.lease_ms < 100:
            raise ValueError(f"lease must be >= 100 ms, got {self.lease_ms}")
        if self.handshake_timeout_ms is not None and self.handshake_timeout_ms < 100:
            raise ValueError(f"handshake timeout must be >= 100 ms, got {self.handshake_timeout_ms}")

    def zenoh_config(self):
        import zenoh  # here, not at import: the commands' flags and --help do not load the Zenoh runtime

        cfg = zenoh.Config()
        cfg.insert_json5("mode", json.dumps(self.mode))
        cfg.insert_json5("scouting/multicast/enabled", json.dumps(bool(self.multicast)))
        # a connect-only peer would otherwise still listen on tcp/[::]:0 (all interfaces)
        cfg.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        if self.connect:
            cfg.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        cfg.insert_json5("transport/link/tx/queue/size/real_time", json.dumps(REAL_TIME_QUEUE_BATCHES))
        if self.lease_ms is not None:
            cfg.insert_json5("transport/link/tx/lease", json.dumps(int(self.lease_ms)))
        if self.handshake_timeout_ms is not None:
            for key in ("open_timeout", "accept_timeout"):
                cfg.insert_json5(f"transport/unicast/{key}", json.dumps(int(self.handshake_timeout_ms)))
        if self.connect_retry_ms is not None:
            first, longest = self.connect_retry_ms
            retry = {"period_init_ms": int(first), "period_max_ms": int(longest), "period_increase_factor": 2}
            cfg.insert_json5("connect/retry", json.dumps(retry))
        if self.wait_for_peers_at_open is not None:
            cfg.insert_json5("open/return_conditions/connect_scouted", json.dumps(bool(self.wait_for_peers_at_open)))
        for key, value in self.extra:  # last: the user's settings win
            cfg.insert_json5(key, json.dumps(value))
        return cfg


def local_endpoint(role: str, base_port: int = DEFAULT_BASE_PORT) -> str:
    return f"tcp/127.0.0.1:{base_port + PORT_OFFSET[role]}"


def fleet_base_port(base_port: int, index: int) -> int:
    """The base port of vehicle ``index`` (0 … N−1) of a fleet on the local mesh (see ``FLEET_PORT_STRIDE``)."""
    if not (isinstance(index, int) and index >= 0):
        raise ValueError(f"fleet index must be an integer >= 0, got {index!r}")
    port = base_port + FLEET_PORT_STRIDE * index
    if port + max(PORT_OFFSET.values()) > 65535:
        raise ValueError(f"vehicle {index + 1} of the fleet needs ports from {port}, past 65535: lower --base-port")
    return port


def fleet_endpoints(base_port: int, count: int, roles=PEER_ROLES) -> tuple[str, ...]:
    """Every listening endpoint of a fleet of ``count`` vehicles on the local mesh (what the launcher and
    a fleet dashboard connect to)."""
    return tuple(local_endpoint(r, fleet_base_port(base_port, k)) for k in range(count) for r in roles)


def local_mesh(role: str, base_port: int = DEFAULT_BASE_PORT) -> TransportConfig:
    """Default single-machine topology: each peer role listens on its own port, all connect to each other."""
    listen = (local_endpoint(role, base_port),) if role in PEER_ROLES else ()
    connect = tuple(local_endpoint(r, base_port) for r in PEER_ROLES if r != role)
    return TransportConfig(
        mode="peer",
        listen=listen,
        connect=connect,
        handshake_timeout_ms=LOCAL_HANDSHAKE_TIMEOUT_MS,
        connect_retry_ms=LOCAL_CONNECT_RETRY_MS,
        wait_for_peers_at_open=LOCAL_WAIT_FOR_PEERS_AT_OPEN,
    )


def tcp_endpoint_in_use(endpoint: str) -> bool:
    """True when ``tcp/HOST:PORT`` is held by a listener right now (what Zenoh's listen would hit).

    Binds with SO_REUSEADDR, as Zenoh does, so a port left in TIME_WAIT by a previous run of
    the same process does not count as in use.  Other protocols and unparsable endpoints: False
    (Zenoh itself reports those).
    """
    proto, _, addr = endpoint.partition("/")
    host, _, port = addr.rpartition(":")
    if proto != "tcp" or not port.isdigit() or not host:
        return False
    host = host.strip("[]")
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((host, int(port)))
        except OSError as exc:
            return exc.errno == errno.EADDRINUSE
    return False


def held_endpoint(endpoints) -> str | None:
    """The first of ``endpoints`` another program listens on now (see :func:`tcp_endpoint_in_use`)."""
    return next((ep for ep in endpoints if tcp_endpoint_in_use(ep)), None)


def add_transport_flags(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("transport (Zenoh)")
    g.add_argument("--vehicle-id", type=int, default=1, metavar="ID", help="vehicle id / MAVLink system id (default 1)")
    g.add_argument(
        "--base-port",
        type=int,
        default=DEFAULT_BASE_PORT,
        metavar="PORT",
        help=f"first loopback port of the default local mesh (default {DEFAULT_BASE_PORT}; "
        "router +0, netem +1, vehicle +2, ground +3; vehicle k of a fleet adds 10·k)",
    )
    g.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="connect to this Zenoh endpoint instead of the local mesh (repeatable), e.g. tcp/10.0.0.2:7447",
    )
    g.add_argument(
        "--listen", action="append", default=[], metavar="ENDPOINT", help="listen on this Zenoh endpoint (repeatable)"
    )
    g.add_argument(
        "--zenoh-mode",
        choices=["peer", "client"],
        default="peer",
        help="peer (default) or client (through a router given by --connect)",
    )
    g.add_argument("--multicast", action="store_true", help="enable Zenoh multicast scouting (off by default)")
    g.add_argument(
        "--zenoh-config",
        metavar="FILE",
        help='JSON5 file of extra Zenoh settings as {"key/path": value} (TLS, auth, access control)',
    )


def transport_from_args(args, role: str) -> TransportConfig:
    extra: tuple = ()
    if getattr(args, "zenoh_config", None):
        extra = tuple(_load_extra(args.zenoh_config).items())
    if args.connect or args.listen or args.zenoh_mode != "peer":
        return TransportConfig(
            mode=args.zenoh_mode,
            listen=tuple(args.listen),
            connect=tuple(args.connect),
            multicast=args.multicast,
            extra=extra,
        )
    mesh = local_mesh(role, args.base_port)
    return TransportConfig(
        mode="peer",
        listen=mesh.listen,
        connect=mesh.connect,
        multicast=args.multicast,
        handshake_timeout_ms=mesh.handshake_timeout_ms,
        connect_retry_ms=mesh.connect_retry_ms,
        wait_for_peers_at_open=mesh.wait_for_peers_at_open,
        extra=extra,
    )


def _load_extra(path: str) -> dict:
    try:
        with open(path) as fh:
            data = json.load(fh)
    except (OSError, ValueError) as exc:
        raise ValueError(f"cannot read Zenoh settings file {path!r}: {exc}") from None
    if not isinstance(data, dict):
        raise ValueError(f"Zenoh settings file {path!r} must hold an object of key paths")
    return data


@dataclass
class Inbound:
    """One received sample, queued by a Zenoh callback for the owning loop."""

    tag: str
    t_mono: float
    payload: bytes


@dataclass
class Presence:
    """Liveliness of the other roles, updated from a liveliness subscriber."""

    alive: set = field(default_factory=set)
    lock: threading.Lock = field(default_factory=threading.Lock)
    changed: threading.Event = field(default_factory=threading.Event)

    def update(self, role: str, present: bool) -> None:
        with self.lock:
            if present:
                self.alive.add(role)
            else:
                self.alive.discard(role)
        self.changed.set()

    def snapshot(self) -> set:
        with self.lock:
            return set(self.alive)

    def wait_for(self, roles, timeout_s: float) -> set:
        """Block until every role in ``roles`` is present or the timeout passes; returns the missing ones."""
        deadline = time.monotonic() + timeout_s
        wanted = set(roles)
        while True:
            missing = wanted - self.snapshot()
            remaining = deadline - time.monotonic()
            if not missing or remaining <= 0:
                return missing
            self.changed.wait(min(remaining, 0.2))
            self.changed.clear()


class Node:
    """A process's Zenoh session: publishers, queued subscribers, liveliness.

    Callbacks never publish: they put :class:`Inbound` items on ``inbox`` (a
    thread-safe queue) that the process's own loop drains.
    """

    def __init__(self, role: str, keys: Keys, transport: TransportConfig, announce: bool = True):
        self.role = role
        self.keys = keys
        self.inbox: queue.Queue = (
            queue.Queue()
        )  # not SimpleQueue: its get(timeout) can hang for good after a signal (seen in the shim)
        self.presence = Presence()
        import zenoh

        self._zenoh = zenoh
        self.session = zenoh.open(transport.zenoh_config())
        self._declared = []
        self._closed = False
        self.close_error: str | None = None  # what session.close() reported, if it failed
        self.close_hung = False  # session.close() did not return within CLOSE_TIMEOUT_S
        self._tokens: dict[str, object] = {}  # liveliness tokens by role name (see announce / reannounce)
        self.reannounced = 0
        if announce:
            self.announce(role)

    # ------------------------------------------------------------------ declarations
    def publisher(self, key: str, realtime: bool = True, block: bool = False):
        """A publisher; ``realtime``: highest priority, no batching.

        Congestion control is DROP unless ``block``: with BLOCK a dead or stalled
        peer (kill -9, SIGSTOP) can block ``put`` for seconds, which would stall a
        1 kHz loop or the shim — and keep it from seeing SIGINT.  A frame dropped
        under congestion is a lost packet, which the wave loop is built to survive.
        ``block=True`` is for bulk senders that must not lose frames (a log replay).
        """
        z = self._zenoh
        kwargs = {"congestion_control": z.CongestionControl.BLOCK if block else z.CongestionControl.DROP}
        if realtime:
            kwargs.update(priority=z.Priority.REAL_TIME, express=True)
        pub = self.session.declare_publisher(key, **kwargs)
        self._declared.append(pub)
        return pub

    def subscribe(self, key: str, tag: str | None = None):
        inbox = self.inbox
        tag = tag or key
        monotonic = time.monotonic

        def on_sample(sample):
            inbox.put(Inbound(tag, monotonic(), sample.payload.to_bytes()))

        sub = self.session.declare_subscriber(key, on_sample)
        self._declared.append(sub)
        return sub

    def watch_presence(self):
        """Track which roles of this vehicle are alive (``self.presence``)."""
        prefix = self.keys.alive("")
        presence = self.presence
        put_kind = self._zenoh.SampleKind.PUT

        def on_token(sample):
            role = str(sample.key_expr)[len(prefix) :]
            presence.update(role, sample.kind == put_kind)

        sub = self.session.liveliness().declare_subscriber(self.keys.alive("*"), on_token, history=True)
        self._declared.append(sub)
        return sub

    def watch_fleet_presence(self):
        """Track the liveliness of every vehicle's roles (``self.presence`` holds ``"<vehicle id>/<role>"``),
        for a process that serves a fleet (the launcher of ``wavehil up --vehicles N``)."""
        prefix = f"{self.keys.prefix}/"
        presence = self.presence
        put_kind = self._zenoh.SampleKind.PUT

        def on_token(sample):
            vid, _, role = str(sample.key_expr)[len(prefix) :].partition("/alive/")
            presence.update(f"{vid}/{role}", sample.kind == put_kind)

        sub = self.session.liveliness().declare_subscriber(f"{prefix}*/alive/*", on_token, history=True)
        self._declared.append(sub)
        return sub

    def announce(self, role: str):
        """Declare a liveliness token (the role's own, or e.g. ``vehicle.running`` once the loop runs)."""
        token = self.session.liveliness().declare_token(self.keys.alive(role))
        self._tokens[role] = token
        return token

    def reannounce(self) -> None:
        """Declare every token afresh, then drop the old ones (after a detected stall).

        Should a peer have dropped this session while the process was starved, the new
        declarations reach it when the session is re-established; a peer that still has
        the tokens sees no change (a token and its replacement on one key are one presence).
        """
        for role, old in list(self._tokens.items()):
            try:
                self._tokens[role] = self.session.liveliness().declare_token(self.keys.alive(role))
                old.undeclare()
            except self._zenoh.ZError as exc:
                sys.stderr.write(f"[{self.role}] liveliness re-announce of {role}: {str(exc).split(' at ')[0]}\n")
        self.reannounced += 1

    def drain(self, limit: int = 100000) -> list[Inbound]:
        out = []
        inbox = self.inbox
        for _ in range(limit):
            try:
                out.append(inbox.get_nowait())
            except queue.Empty:
                break
        return out

    # ------------------------------------------------------------------ shutdown
    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for item in reversed(self._declared):
            try:
                item.undeclare()
            except Exception:  # already gone with the session: nothing to do
                pass
        for token in self._tokens.values():
            try:
                token.undeclare()
            except Exception:
                pass
        # close on a helper thread, bounded: a peer stuck mid-handshake can hold close() for the
        # whole handshake timeout, and the process is ending anyway (it says so and carries on)
        errors: list[str] = []

        def close_session():
            try:
                self.session.close()
            except self._zenoh.ZError as exc:  # e.g. "close operation timed out"
                errors.append(str(exc).split(" at ")[0])

        closer = threading.Thread(target=close_session, name="zenoh-close", daemon=True)
        closer.start()
        closer.join(CLOSE_TIMEOUT_S)
        if closer.is_alive():
            self.close_hung = True
            errors.append(f"did not close within {CLOSE_TIMEOUT_S:g} s")
        if errors:
            self.close_error = errors[0]
            sys.stderr.write(f"[{self.role}] zenoh session close: {self.close_error}\n")

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
