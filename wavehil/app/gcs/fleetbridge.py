"""A whole fleet behind one GCS endpoint: N MAVLink systems on one UDP socket, one thread.

:class:`FleetBridge` holds one :class:`~wavehil.app.gcs.bridge.GcsBridge` per vehicle of a
:class:`~wavehil.app.fleet.Fleet`, each with its own MAVLink system id (the vehicle id), its own
Zenoh key space (``wavehil/<id>/…``), flight modes, parameters, missions and battery, and its own
home: the member's home in the fleet frame shifted onto ``--gcs-home`` (flat earth,
:func:`~wavehil.app.gcs.geo.shifted_home`), so that every vehicle's LOCAL_POSITION_NED stays in its
own local frame (origin at its home, as a PX4 reports it) while the GCS's map shows the fleet
where it flies.

Routing (one :class:`~wavehil.app.gcs.link.UdpLink` read once per poll): a message with a
``target_system`` goes to that vehicle only (COMMAND_LONG / COMMAND_INT, PARAM_*, MISSION_*,
SET_POSITION_TARGET_LOCAL_NED, PING replies, …); one for a system the fleet does not have is
counted in ``unknown_target`` and answered by nobody; ``target_system`` 0 goes to every vehicle,
each of which applies PX4's broadcast rules (:meth:`GcsBridge._broadcast_refused`); a message with
no target (a GCS HEARTBEAT) reaches every vehicle.  Each vehicle answers with its own system id and
its own sequence numbers; every vehicle's streams go to every GCS heard on the link, as N PX4s
behind one mavlink-router would appear.

Threading as a single bridge: :meth:`poll` from the owner's loop, or :meth:`start` one thread for
the whole fleet.  One lock (the link's) covers every vehicle's state.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from wavehil.app.fleet import Fleet

from .bridge import GcsBridge
from .geo import DEFAULT_HOME, parse_home, shifted_home
from .link import UdpLink

__all__ = ["FleetBridge"]


class FleetBridge:
    """Every vehicle of ``fleet`` as its own MAVLink system behind ``endpoint_spec`` (see the module docstring).

    ``home``: the geodetic position of the fleet frame's origin (``--gcs-home``).  ``params``,
    ``limits``, ``clock``, ``signing``: as for :class:`~wavehil.app.gcs.bridge.GcsBridge`, the same
    for every vehicle (``MAV_SYS_ID`` is each one's id).
    """

    def __init__(
        self,
        node,
        endpoint_spec: str,
        fleet: Fleet,
        home=DEFAULT_HOME,
        params: dict | None = None,
        limits=None,
        clock: Callable[[], float] = time.monotonic,
        signing=None,
    ):
        if not isinstance(fleet, Fleet):
            raise ValueError(f"a FleetBridge needs a wavehil.app.fleet.Fleet, got {type(fleet).__name__}")
        self.fleet = fleet
        self.home = parse_home(home)
        self.clock = clock
        self.link = UdpLink(endpoint_spec, fleet.ids[0])
        self.members: dict[int, GcsBridge] = {}
        try:
            for m in fleet.members:
                self.members[m.vehicle_id] = GcsBridge(
                    node,
                    endpoint_spec,
                    home=shifted_home(self.home, m.home),
                    vehicle_id=m.vehicle_id,
                    params=params,
                    limits=limits,
                    clock=clock,
                    signing=signing,
                    link=self.link,
                )
        except BaseException:
            for b in self.members.values():
                b.close()
            self.link.close()
            raise
        self.unknown_target = 0  # frames addressed to a system id outside the fleet
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._closed = False

    # ------------------------------------------------------------------ what a single bridge offers too
    @property
    def vid(self) -> int:
        """The first vehicle's id (the one a single-vehicle command flies)."""
        return self.fleet.ids[0]

    @property
    def first(self) -> GcsBridge:
        return self.members[self.vid]

    @property
    def sock(self):
        return self.link.sock

    @property
    def local_address(self):
        return self.link.local_address

    @property
    def rx_datagrams(self) -> int:
        return self.link.rx_datagrams

    def fileno(self) -> int:
        return self.link.sock.fileno()

    def next_wakeup(self, now: float | None = None) -> float:
        now = self.clock() if now is None else now
        return min(b.next_wakeup(now) for b in self.members.values())

    def wait(self, max_s: float = 0.02) -> None:
        """Sleep until UDP input arrives, some vehicle's stream is due, or ``max_s`` passes."""
        self.link.wait(min(max_s, self.next_wakeup()))

    def start(self) -> FleetBridge:
        """Run :meth:`poll` on one thread for the whole fleet (sleeps in ``select`` on the socket, ≤ 20 ms)."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="gcs-bridge-fleet", daemon=True)
            self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            self.wait(0.02)
            if self._stop.is_set():
                break
            self.poll()

    def close(self) -> None:
        """Stop the thread, undeclare every vehicle's subscriptions, close the socket (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        for b in self.members.values():
            b.close()
        self.link.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    # ------------------------------------------------------------------ the loop body
    def poll(self, now: float | None = None) -> None:
        """One non-blocking round for every vehicle: Zenoh and flight modes, the GCS's input routed, streams.

        A bug met by one vehicle is counted in its ``internal_errors`` and never stops the others."""
        if self._closed:
            return
        now = self.clock() if now is None else now
        members = self.members.values()
        with self.link.lock:
            for b in members:
                self._guarded(b, b.before_udp, now)
            errors = self.link.rx_errors
            batch = self.link.receive(now)
            if self.link.rx_errors != errors:
                self.first.tx_errors += self.link.rx_errors - errors
            for addr, msgs in batch:
                for msg in msgs:
                    for b in self.route(msg):
                        self._guarded(b, b.receive, msg, addr, now)
            for b in members:
                self._guarded(b, b.after_udp, now)

    @staticmethod
    def _guarded(bridge: GcsBridge, step, *args) -> None:
        try:
            step(*args)
        except Exception as exc:
            bridge.count_internal_error(exc)

    def route(self, msg) -> list[GcsBridge]:
        """The vehicles a message from a GCS is for: its ``target_system``'s, every one for 0 or no target."""
        target = getattr(msg, "target_system", None)
        if target is None or target == 0:
            return list(self.members.values())
        member = self.members.get(target)
        if member is None:
            self.unknown_target += 1
            return []
        return [member]

    # ------------------------------------------------------------------ reporting
    def describe(self) -> str:
        lat, lon, alt = self.home
        ids = ", ".join(str(i) for i in self.fleet.ids)
        return (
            f"GCS bridge for vehicles {ids} (MAVLink systems {ids}): MAVLink 2 {self.link.describe()}, "
            f"fleet origin {lat:.6f},{lon:.6f},{alt:g}"
        )

    def summary(self) -> dict:
        """The first vehicle's summary (today's keys; ``internal_errors`` summed over the fleet) plus ``vehicles``
        (every one's, by id, with its geodetic ``home``), ``systems`` and the link's ``unknown_target``; safe to call
        from any thread."""
        with self.link.lock:
            per = {str(vid): b._summary() | {"home": list(b.home)} for vid, b in self.members.items()}
        out = dict(per[str(self.vid)])
        out["vehicles"] = per
        out["systems"] = list(self.fleet.ids)
        out["unknown_target"] = self.unknown_target
        out["internal_errors"] = sum(v["internal_errors"] for v in per.values())  # the fleet's, not the first's
        return out

    @property
    def bad_input(self) -> int:
        """Undecodable datagram content plus frames addressed elsewhere (another system or component)."""
        return self.link.rx_ep.rejects.total + self.unknown_target + sum(b.wrong_target for b in self.members.values())

    @property
    def internal_errors(self) -> int:
        return sum(b.internal_errors for b in self.members.values())
