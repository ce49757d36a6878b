"""Pure data model of the dashboard's fleet page: one :class:`DashboardState` per vehicle.

A fleet (:class:`wavehil.app.fleet.Fleet`) is N vehicles, each in its own key space
``wavehil/<id>/…`` and its own local NED frame whose origin is its home; the fleet frame of
the one map is ``home + local`` (:meth:`wavehil.app.fleet.Member.to_fleet`).  :class:`FleetState`
keeps a complete :class:`~wavehil.app.dashboard.model.DashboardState` per vehicle (series,
ledgers and their checks, alarm latch, failsafe, links, fault history: each vehicle is judged
alone, as its own loop is) and routes every received item to its vehicle by the item's tag,
which the feed sets to the vehicle id of the subscription it came from (``"2"``): a payload is
parsed once, by its own vehicle's state, whatever N is.

:class:`FleetSnapshot` holds one :class:`~wavehil.app.dashboard.model.Snapshot` per vehicle, the
homes, and what the fleet alarm says (which vehicles have a latched passivity alarm or an
engaged failsafe).  No Textual, no Zenoh, no clocks.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

from wavehil.app.fleet import Fleet
from wavehil.shared.transport import Inbound

from .model import DashboardState, Snapshot

__all__ = ["FleetSnapshot", "FleetState", "vehicle_tag"]


def vehicle_tag(vehicle_id: int) -> str:
    """The inbox tag of every item received on vehicle ``vehicle_id``'s keys."""
    return str(int(vehicle_id))


@dataclass(frozen=True)
class FleetSnapshot:
    """Every vehicle's :class:`Snapshot` at one instant (``now``, monotonic s), in fleet order."""

    now: float = 0.0
    version: int = 0
    ids: tuple[int, ...] = (1,)
    homes: dict = field(default_factory=dict)  # vehicle id -> home (N, E, D) in the fleet frame [m]
    vehicles: dict = field(default_factory=dict)  # vehicle id -> Snapshot
    unrouted: int = 0  # items whose tag names no vehicle of the fleet (counted, dropped)

    def vehicle(self, vehicle_id: int) -> Snapshot:
        """The vehicle's snapshot (an empty one before the first frame)."""
        snap = self.vehicles.get(vehicle_id)
        return snap if snap is not None else Snapshot(now=self.now, vehicle_id=vehicle_id)

    def home(self, vehicle_id: int) -> tuple[float, float, float]:
        return self.homes.get(vehicle_id, (0.0, 0.0, 0.0))

    def fleet_position(self, vehicle_id: int) -> tuple[float, float, float]:
        """The vehicle's position in the fleet frame (home + local); NaN until heard."""
        h, p = self.home(vehicle_id), self.vehicle(vehicle_id).position
        return (h[0] + p[0], h[1] + p[1], h[2] + p[2])

    @property
    def alarmed(self) -> tuple[int, ...]:
        """Vehicles whose passivity alarm is latched."""
        return tuple(v for v in self.ids if self.vehicle(v).alarm.latched)

    @property
    def failsafes(self) -> tuple[int, ...]:
        """Vehicles whose link-loss failsafe is engaged."""
        return tuple(v for v in self.ids if self.vehicle(v).failsafe not in ("", "none"))


class FleetState:
    """Live state of every vehicle of ``fleet``, built from received items.

    Parameters
    ----------
    fleet : Fleet
    endpoint : callable returning a MavEndpoint, or None
        Makes each vehicle's parsing endpoint (one with a verifier when the system signs; one per
        vehicle, so each vehicle's streams are checked on their own).
    **state_kw
        Passed to every :class:`DashboardState` (capacity, window_s, stall_after_s, …).

    Not thread-safe, like :class:`DashboardState`: the feed thread ingests and snapshots;
    :meth:`acknowledge` is the one call the UI thread makes.
    """

    def __init__(self, fleet: Fleet, endpoint: Callable[[], object] | None = None, **state_kw) -> None:
        self.fleet = fleet
        self.states: dict[int, DashboardState] = {}
        for vid in fleet.ids:
            kw = dict(state_kw)
            if endpoint is not None:
                kw["endpoint"] = endpoint()
            self.states[vid] = DashboardState(vid, **kw)
        self._by_tag = {vehicle_tag(vid): s for vid, s in self.states.items()}
        self.homes = {m.vehicle_id: m.home for m in fleet.members}
        self.unrouted = 0

    @property
    def ids(self) -> tuple[int, ...]:
        return self.fleet.ids

    @property
    def version(self) -> int:
        return sum(s.version for s in self.states.values()) + self.unrouted

    def state(self, vehicle_id: int) -> DashboardState:
        return self.states[vehicle_id]

    def acknowledge(self, vehicle_id: int) -> None:
        """The operator acknowledged ``vehicle_id``'s latched alarm (applied on its next ingest)."""
        self.states[vehicle_id].acknowledge()

    def ingest_item(self, item: Inbound) -> None:
        """One received item, to the vehicle its tag names (an unknown tag is counted, not parsed)."""
        state = self._by_tag.get(item.tag)
        if state is None:
            self.unrouted += 1
            return
        state.ingest(item.t_mono, item.payload)

    def ingest(self, vehicle_id: int, t: float, payload: bytes) -> None:
        self.states[vehicle_id].ingest(t, payload)

    def set_presence(self, roles: Mapping[int, set], t: float | None = None) -> None:
        """Live liveliness roles per vehicle (``{id: {"vehicle", "vehicle.running", …}}``)."""
        for vid, state in self.states.items():
            state.set_presence(roles.get(vid, ()), t)

    def snapshot(self, now: float) -> FleetSnapshot:
        return FleetSnapshot(
            now=now,
            version=self.version,
            ids=self.ids,
            homes=dict(self.homes),
            vehicles={vid: s.snapshot(now) for vid, s in self.states.items()},
            unrouted=self.unrouted,
        )
