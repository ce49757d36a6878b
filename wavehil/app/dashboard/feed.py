"""The dashboard's transport side: a feed thread between Zenoh and the UI.

:class:`FeedPump` is transport-agnostic: one thread drains an inbox of
:class:`wavehil.shared.transport.Inbound` items (what a :class:`~wavehil.shared.transport.Node`'s
subscriber callbacks enqueue), ingests them into a
:class:`~wavehil.app.dashboard.model.DashboardState` and, at most ``rate_hz`` times
a second and only when something changed (or once a second, for the ages),
delivers one :class:`~wavehil.app.dashboard.model.Snapshot`.  Delivery goes
through a latest-wins slot: while the UI has not taken the previous snapshot
no new message is posted, the slot is just overwritten — so a 1 kHz source
costs the UI at most ``rate_hz`` updates a second whatever happens.

:class:`ZenohFeed` owns the Zenoh :class:`~wavehil.shared.transport.Node` (role
``dashboard``), its subscriptions and the command publishers.  It must be
closed (the app does it in ``on_unmount``); a leaked session keeps the
process alive at exit: callback subscribers run on threads that end only
when the session closes (docs/architecture.md §6).

:class:`QueueFeed` is the same pump fed from a plain queue, for tests and the
synthetic benchmark: put ``Inbound`` items in ``feed.inbox``; published
commands are recorded in ``feed.sent``.

A fleet of more than one vehicle (:class:`wavehil.app.fleet.Fleet`) has its own two feeds,
:class:`FleetZenohFeed` and :class:`FleetQueueFeed`: the same single pump and latest-wins slot
(so the UI still gets at most ``rate_hz`` snapshots a second, whatever N is), feeding a
:class:`~wavehil.app.dashboard.fleetmodel.FleetState`.  Subscriptions are one per vehicle and
key (``wavehil/<id>/telemetry`` …), tagged with the vehicle id, rather than one wildcard
``wavehil/*/telemetry``: the tag routes a sample to its vehicle without reading its key
expression in the Zenoh callback (a string built per sample, on Zenoh's thread), and vehicles
outside the fleet are never delivered.  The receiving costs the same either way within the noise
(4 vehicles' 880 samples a second: 5.7–6.6 % of a core with 16 subscriptions, 6.4–7.2 % with 4
wildcards, on the loaded 2-core CI machine): the cost is per sample, not per subscription.  Liveliness, which changes rarely, is one wildcard
subscription ``wavehil/*/alive/*`` routed by its key.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable

from wavehil.shared.signing_setup import OFF
from wavehil.shared.transport import Inbound, Keys, Node, TransportConfig

from .commands import RecordingPublisher
from .fleetmodel import FleetState, vehicle_tag
from .model import DashboardState, Snapshot

__all__ = ["FeedPump", "FleetQueueFeed", "FleetZenohFeed", "LatestSlot", "QueueFeed", "ZenohFeed"]


class LatestSlot:
    """A one-item, latest-wins hand-over between a producer thread and the UI.

    ``put(item)`` returns True when the consumer must be notified (the slot was
    empty); otherwise the pending item is replaced and no notification is
    needed. ``take()`` empties the slot.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._item = None
        self._full = False
        self.replaced = 0

    def put(self, item) -> bool:
        with self._lock:
            was_full = self._full
            self._item = item
            self._full = True
            if was_full:
                self.replaced += 1
            return not was_full

    def take(self):
        with self._lock:
            item, self._item, self._full = self._item, None, False
            return item


class FeedPump:
    """Drain ``inbox`` into ``state`` on a thread and deliver snapshots at a bounded rate.

    Parameters
    ----------
    state : DashboardState
    inbox : queue-like with ``get(timeout=)`` / ``get_nowait()`` of :class:`Inbound`
    presence : callable returning the set of live roles, or None
    rate_hz : float
        Maximum snapshots per second (default 10).
    idle_s : float
        Deliver at least this often even when nothing changed (ages, staleness).
    """

    def __init__(
        self,
        state: DashboardState,
        inbox,
        presence: Callable[[], set] | None = None,
        rate_hz: float = 10.0,
        idle_s: float = 1.0,
    ) -> None:
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz!r}")
        self.state = state
        self.inbox = inbox
        self.presence = presence
        self.period_s = 1.0 / float(rate_hz)
        self.idle_s = float(idle_s)
        self.slot = LatestSlot()
        self.ingested = 0
        self.delivered = 0
        self.errors = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._notify: Callable[[], None] | None = None
        self._last_version = -1
        self._last_post = -1e18

    def start(self, notify: Callable[[], None], thread: bool = True) -> None:
        """Start the thread; ``notify()`` is called (from the thread) when the slot fills.
        With ``thread=False`` nothing runs by itself: call :meth:`drain` and :meth:`frame`."""
        self._notify = notify
        if self._thread is not None or not thread:
            return
        self._thread = threading.Thread(target=self._run, name="dashboard-feed", daemon=True)
        self._thread.start()

    def take(self) -> Snapshot | None:
        """UI side: the newest snapshot, or None if it was already taken."""
        return self.slot.take()

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout_s)

    def _ingest(self, item: Inbound) -> None:
        try:
            self.state.ingest_item(item)
        except Exception:  # noqa: BLE001 - a bad payload must never stop the feed
            self.errors += 1
        self.ingested += 1

    def frame(self, now: float, force: bool = False) -> bool:
        """One frame: refresh presence and, if anything changed (or ``idle_s`` passed, or
        ``force``), put a snapshot in the slot; True if one was put.  The thread calls this
        every ``1/rate_hz``; tests call it directly for deterministic frames."""
        state = self.state
        if self.presence is not None:
            try:
                state.set_presence(self.presence(), now)
            except Exception:  # noqa: BLE001
                self.errors += 1
        if not (force or state.version != self._last_version or now - self._last_post >= self.idle_s):
            return False
        self._last_version = state.version
        self._last_post = now
        snap = state.snapshot(now)
        self.delivered += 1
        if self.slot.put(snap) and self._notify is not None:
            try:
                self._notify()
            except Exception:  # noqa: BLE001 - app closing
                self.errors += 1
        return True

    def drain(self, deadline: float | None = None) -> int:
        """Ingest what is queued (until ``deadline`` on the monotonic clock, if given)."""
        n = 0
        clock = time.monotonic
        while deadline is None or clock() < deadline:
            try:
                self._ingest(self.inbox.get_nowait())
            except queue.Empty:
                break
            n += 1
        return n

    def _run(self) -> None:
        inbox = self.inbox
        period = self.period_s
        clock = time.monotonic
        next_frame = clock() + period
        while not self._stop.is_set():
            wait = next_frame - clock()
            if wait > 0:
                try:
                    self._ingest(inbox.get(timeout=min(wait, 0.1)))
                except queue.Empty:
                    pass
            self.drain(next_frame)  # what is queued, but never past the frame deadline
            now = clock()
            if now < next_frame:
                continue
            next_frame = max(next_frame + period, now + 0.5 * period)
            self.frame(now)


class _FeedBase:
    """What the app uses: ``keys``, ``state``, ``start(notify)``, ``take()``, ``publish()``, ``close()``."""

    keys: Keys
    pump: FeedPump

    @property
    def state(self) -> DashboardState:
        return self.pump.state

    def start(self, notify: Callable[[], None]) -> None:
        self.pump.start(notify)

    def take(self) -> Snapshot | None:
        return self.pump.take()


class QueueFeed(_FeedBase):
    """A feed from a plain queue (tests, synthetic benchmarks); records what is published."""

    def __init__(
        self, keys: Keys | None = None, rate_hz: float = 10.0, presence=None, threaded: bool = True, **state_kw
    ) -> None:
        self.keys = keys or Keys(1)
        self.threaded = threaded
        self.inbox: queue.Queue = queue.Queue()  # see wavehil.shared.transport.Node.inbox
        self.roles = set(presence or ())
        self.pump = FeedPump(DashboardState(self.keys.vehicle_id, **state_kw), self.inbox, lambda: self.roles, rate_hz)
        self.recorder = RecordingPublisher()
        self.closed = False

    def start(self, notify) -> None:
        self.pump.start(notify, thread=self.threaded)

    @property
    def sent(self) -> list[tuple[str, bytes]]:
        return self.recorder.sent

    def put(self, payload: bytes, t: float | None = None, tag: str = "test") -> None:
        self.inbox.put(Inbound(tag, time.monotonic() if t is None else t, payload))

    def publish(self, key: str, payload: bytes) -> None:
        self.recorder.publish(key, payload)

    def close(self) -> None:
        self.pump.stop()
        self.closed = True


class ZenohFeed(_FeedBase):
    """The live feed: a Zenoh node as role ``dashboard`` (always :meth:`close` it).

    Subscribes to ``telemetry``, ``ground``, ``netem/stats`` and ``events``,
    watches liveliness, and declares publishers for ``setpoint``, ``mode`` and
    ``netem/control``.
    """

    def __init__(self, keys: Keys, transport: TransportConfig, rate_hz: float = 10.0, signing=None, **state_kw) -> None:
        self.keys = keys
        signing = signing or OFF
        #: signs setpoints, mode switches and link configs (``Commands`` builds with it)
        self.command_endpoint = signing.endpoint("dashboard", 255, 192, verify=False)
        state_kw.setdefault("endpoint", signing.endpoint("dashboard", 255, 192))
        self.node = Node("dashboard", keys, transport)
        try:
            for key in (keys.telemetry, keys.ground, keys.netem_stats, keys.events):
                self.node.subscribe(key)
            self.node.watch_presence()
            self._pubs = {key: self.node.publisher(key) for key in (keys.setpoint, keys.mode, keys.netem_control)}
            self.pump = FeedPump(
                DashboardState(keys.vehicle_id, **state_kw), self.node.inbox, self.node.presence.snapshot, rate_hz
            )
        except BaseException:
            self.node.close()
            raise
        self._closed = False

    def publish(self, key: str, payload: bytes) -> None:
        pub = self._pubs.get(key)
        if pub is None:
            raise KeyError(f"the dashboard does not publish on {key!r}")
        pub.put(payload)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self.pump.stop()
        self.node.close()


# --------------------------------------------------------------------------- fleets
class FleetQueueFeed(_FeedBase):
    """A fleet's feed from a plain queue (tests, synthetic benchmarks); records what is published.

    ``presence``: ``{vehicle id: roles}`` (``feed.roles`` may be changed later); put items with
    :meth:`put` (tagged with their vehicle id, as the Zenoh feed's subscriptions tag them).
    """

    def __init__(self, fleet, rate_hz: float = 10.0, presence=None, threaded: bool = True, **state_kw) -> None:
        self.fleet = fleet
        self.keys = Keys(fleet.ids[0])
        self.threaded = threaded
        self.inbox: queue.Queue = queue.Queue()
        self.roles: dict[int, set] = {vid: set((presence or {}).get(vid, ())) for vid in fleet.ids}
        self.pump = FeedPump(
            FleetState(fleet, **state_kw), self.inbox, lambda: {v: set(r) for v, r in self.roles.items()}, rate_hz
        )
        self.recorder = RecordingPublisher()
        self.closed = False

    @property
    def state(self) -> FleetState:
        return self.pump.state

    def start(self, notify) -> None:
        self.pump.start(notify, thread=self.threaded)

    @property
    def sent(self) -> list[tuple[str, bytes]]:
        return self.recorder.sent

    def put(self, vehicle_id: int, payload: bytes, t: float | None = None) -> None:
        self.inbox.put(Inbound(vehicle_tag(vehicle_id), time.monotonic() if t is None else t, payload))

    def publish(self, key: str, payload: bytes) -> None:
        self.recorder.publish(key, payload)

    def close(self) -> None:
        self.pump.stop()
        self.closed = True


class FleetPresence:
    """Liveliness of every vehicle's roles, from one ``wavehil/*/alive/*`` subscription."""

    def __init__(self, ids, prefix: str = "wavehil") -> None:
        self._lock = threading.Lock()
        self._alive: dict[int, set] = {int(v): set() for v in ids}
        self._prefix = prefix + "/"

    def update(self, key: str, present: bool) -> None:
        """A token ``wavehil/<id>/alive/<role>`` appeared or went (other keys are ignored)."""
        if not key.startswith(self._prefix):
            return
        parts = key[len(self._prefix) :].split("/", 2)
        if len(parts) != 3 or parts[1] != "alive" or not parts[0].isdigit():
            return
        roles = self._alive.get(int(parts[0]))
        if roles is None:
            return
        with self._lock:
            if present:
                roles.add(parts[2])
            else:
                roles.discard(parts[2])

    def snapshot(self) -> dict[int, set]:
        with self._lock:
            return {v: set(r) for v, r in self._alive.items()}


class FleetZenohFeed(_FeedBase):
    """The live feed of a fleet: one Zenoh node as role ``dashboard`` (always :meth:`close` it).

    Per vehicle: subscribes to its ``telemetry``, ``ground``, ``netem/stats`` and ``events``
    (tagged with its id), declares publishers for its ``setpoint``, ``mode`` and
    ``netem/control``, and announces a ``dashboard`` token in its key space.
    """

    def __init__(self, fleet, transport: TransportConfig, rate_hz: float = 10.0, signing=None, **state_kw) -> None:
        self.fleet = fleet
        self.keys = Keys(fleet.ids[0])
        signing = signing or OFF
        self.command_endpoint = signing.endpoint("dashboard", 255, 192, verify=False)
        import zenoh

        prefix = self.keys.base.rsplit("/", 1)[0]  # "wavehil"
        self.node = Node("dashboard", self.keys, transport)
        self.presence = FleetPresence(fleet.ids, prefix)
        self._extra: list = []  # liveliness subscriber and the other vehicles' tokens
        try:
            session = self.node.session
            put_kind = zenoh.SampleKind.PUT
            presence = self.presence

            def on_token(sample):
                presence.update(str(sample.key_expr), sample.kind == put_kind)

            wildcard = f"{prefix}/*/alive/*"
            self._extra.append(session.liveliness().declare_subscriber(wildcard, on_token, history=True))
            self._pubs: dict = {}
            for vid in fleet.ids:
                keys = Keys(vid)
                tag = vehicle_tag(vid)
                for key in (keys.telemetry, keys.ground, keys.netem_stats, keys.events):
                    self.node.subscribe(key, tag)
                for key in (keys.setpoint, keys.mode, keys.netem_control):
                    self._pubs[key] = self.node.publisher(key)
                if vid != self.keys.vehicle_id:  # the node announced the first's
                    self._extra.append(session.liveliness().declare_token(keys.alive("dashboard")))
            self.pump = FeedPump(
                FleetState(fleet, endpoint=lambda: signing.endpoint("dashboard", 255, 192), **state_kw),
                self.node.inbox,
                self.presence.snapshot,
                rate_hz,
            )
        except BaseException:
            self._undeclare()
            self.node.close()
            raise
        self._closed = False

    @property
    def state(self) -> FleetState:
        return self.pump.state

    def publish(self, key: str, payload: bytes) -> None:
        pub = self._pubs.get(key)
        if pub is None:
            raise KeyError(f"the dashboard does not publish on {key!r}")
        pub.put(payload)

    def _undeclare(self) -> None:
        for item in reversed(self._extra):
            try:
                item.undeclare()
            except Exception:  # noqa: BLE001 - already gone with the session
                pass
        self._extra.clear()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self.pump.stop()
        self._undeclare()
        self.node.close()
