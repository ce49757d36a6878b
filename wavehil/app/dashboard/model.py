"""Pure data model of the terminal dashboard: no Textual, no Zenoh, no clocks.

:class:`DashboardState` ingests MAVLink 2 payloads (one Zenoh sample each, as
published by the vehicle, the ground station and the netem shim) together with
the time they were received, keeps time series in fixed-size ring buffers
(:class:`Ring`), checks the passivity bookkeeping every time a status message
arrives, latches an alarm on the first violation (:class:`AlarmLatch`) and
hands out immutable :class:`Snapshot` objects that the UI renders.

Operator input lives in :mod:`wavehil.app.dashboard.commands`, trajectory presets and the
waypoint runner in :mod:`wavehil.app.dashboard.waypoints`.

Passivity checks (docs/theory.md §4; the receiver ledgers of ``wavehil.shared.receivers``)
----------------------------------------------------------------------------------
Per direction, with E_s the sender's cumulative sent energy, K the largest E_s
the receiver has seen ("known") and E_e the energy the receiver emitted:

* receiver ledger ``E_e <= K`` — both numbers come from the same status
  message of the receiving process, so the check is exact (tolerance 1e-9
  relative).  The displayed *margin* is ``K - E_e``.  Checked only while the
  receiving process runs the passive controller with a passive receiver
  (zero, budget, playout); the naive baseline holds its last value without a
  budget.  K and E_e are the true cumulative ledger: a live mode switch hands the
  new receiver the old one's ledger (nothing is re-baselined), and a restarted
  sender only opens a new segment of K (docs/theory.md §4.5); a leg of the naive
  baseline is booked apart and leaves both untouched.  If a status ever shows
  ``E_e > K`` when checking (re)starts, it says so (a real violation, latched), and
  from then on the excess must not grow.
* transport ``K <= E_s`` — K from the receiver's status, E_s from the
  sender's; K received at time r is compared with an E_s received at least
  ``lag_s`` later (E_s is non-decreasing, so this cannot fail spuriously
  because the two processes' status messages race each other).  A restarted
  sender's E_s begins again at 0, so E_s is summed over its restarts: an
  earlier incarnation sent at least its last reported E_s and at least the K
  known so far (the few frames it sent after its last status are covered by
  the new incarnation's energy during ``lag_s``).
* Lemma 1 — the vehicle's ``lemma1_margin`` = ∫(v̄ᵀū − ε_b|v̄|²)dt − (V(t) − V(0))
  must stay >= 0 (tolerance 1e-6, it travels as a float32).  The lemma assumes the
  rotors do not saturate; a violation within 3 s of a saturated rotor command says so.

Any violation latches the alarm until the operator acknowledges it.

Failsafe and fault history
--------------------------
WAVEHIL_LOOP_STATUS carries the vehicle's link-loss failsafe state and its
downlink silence as MAVLink 2 extension fields.  MAVLink 2 drops trailing zero
bytes and a receiver fills them in as zeros, so a healthy vehicle's frame
(``failsafe = NONE``, silence 0) carries no extension bytes and reads, as the
protocol means it to, as ``none``; only a message object without the fields at
all (another dialect) leaves the state unknown (``""``).  :attr:`DashboardState.faults` keeps the last :attr:`~DashboardState.FAULTS_KEPT`
transitions an operator wants to see after a fault (:class:`FaultEvent`):
failsafe engaged / changed / cleared, a ``<role>.running`` liveliness token of
the vehicle, ground station or shim lost / back, a blackout starting / ending
per direction, and the ground station's rejected-frame counter growing
(summarised at most once a second).  Steady states add nothing.

Late or gone (:class:`wavehil.app.health.StallWatch`)
------------------------------------------------
Every message of the vehicle, ground station or shim is a receipt of that role;
their liveliness tokens say whether its session is up.  A role whose loop runs
(``<role>.running`` present) and that has sent nothing for ``stall_after_s``
(default :data:`wavehil.app.health.DEFAULT_STALL_AFTER_S`, 1 s: 10 periods of the
shim's 10 Hz link stats, 50 of the 50 Hz telemetry and ground status) is
``stalled``, and ``back`` when it sends again; it is ``gone`` only when its
session token is lost.  One history entry per transition: a stopped loop
(running token lost, session up) is "stopped", not also "stalled"; a killed
process is one "gone" entry, not one per token; a session and loop coming back
together is one "running again".  :attr:`Snapshot.health` carries the states.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np

from wavehil.app.health import DEFAULT_STALL_AFTER_S, HealthEvent, StallWatch
from wavehil.shared.mavcodes import FAILSAFES, controller_name, model_name, receiver_name, verdict_name
from wavehil.shared.mavendpoint import MavEndpoint
from wavehil.shared.monitors import FLOAT32_RTOL, Lemma1Window, SaturationClock
from wavehil.shared.receivers import ReceiverPolicy

__all__ = [
    "AlarmLatch",
    "DashboardState",
    "FaultEvent",
    "LedgerCheck",
    "LedgerView",
    "LinkView",
    "Ring",
    "SERIES_COLUMNS",
    "Snapshot",
]

#: Columns of :attr:`Snapshot.series`: vehicle time [s], position N, E, D [m], yaw [rad],
#: then the ground station's setpoint N, E, D [m], yaw [rad] at that time (NaN until known).
SERIES_COLUMNS: tuple[str, ...] = ("t", "n", "e", "d", "yaw", "sp_n", "sp_e", "sp_d", "sp_yaw")

PASSIVE_RECEIVERS = frozenset(p.value for p in ReceiverPolicy if p.passive)
ROLES_SHOWN = ("vehicle", "ground", "netem")
NAN4 = (math.nan,) * 4
DIRECTION_LABELS = {"up": "uplink", "down": "downlink"}
_FAILSAFE_NAMES = dict(enumerate(FAILSAFES))  # FailsafeAction values by WAVEHIL_FAILSAFE code


# --------------------------------------------------------------------------- ring buffer
class Ring:
    """Fixed-capacity ring buffer of float rows (newest overwrites oldest).

    Parameters
    ----------
    capacity : int
        Rows kept, ``>= 1``.
    width : int
        Floats per row, ``>= 1``.

    Examples
    --------
    >>> r = Ring(3, 1)
    >>> for x in range(5): r.append((x,))
    >>> r.array()[:, 0].tolist(), len(r)
    ([2.0, 3.0, 4.0], 3)
    """

    __slots__ = ("_buf", "_next", "_count")

    def __init__(self, capacity: int, width: int) -> None:
        if capacity < 1 or width < 1:
            raise ValueError(f"ring needs capacity >= 1 and width >= 1, got {capacity}, {width}")
        self._buf = np.full((int(capacity), int(width)), np.nan)
        self._next = 0
        self._count = 0

    @property
    def capacity(self) -> int:
        return self._buf.shape[0]

    def __len__(self) -> int:
        return self._count

    def append(self, row) -> None:
        self._buf[self._next] = row
        self._next = (self._next + 1) % self._buf.shape[0]
        if self._count < self._buf.shape[0]:
            self._count += 1

    def clear(self) -> None:
        self._next = 0
        self._count = 0

    def last(self) -> np.ndarray | None:
        if not self._count:
            return None
        return self._buf[(self._next - 1) % self._buf.shape[0]].copy()

    def array(self, newest: int | None = None) -> np.ndarray:
        """Copy of the rows in time order (oldest first); only the ``newest`` rows if given."""
        n = self._count if newest is None else max(0, min(int(newest), self._count))
        if n == 0:
            return self._buf[:0].copy()
        cap = self._buf.shape[0]
        start = (self._next - n) % cap
        if start + n <= cap:
            return self._buf[start : start + n].copy()
        return np.concatenate((self._buf[start:], self._buf[: (start + n) - cap]))


# --------------------------------------------------------------------------- alarm + ledgers
@dataclass(frozen=True)
class AlarmView:
    latched: bool = False
    first: str = ""  # text of the first violation since the last acknowledgement
    first_t: float = math.nan  # receipt time of that violation (monotonic s)
    last: str = ""
    count: int = 0  # violations since start (never reset)
    acknowledged: int = 0  # how many times the operator acknowledged


class AlarmLatch:
    """Latches the first violation until :meth:`acknowledge`; counts all of them."""

    def __init__(self) -> None:
        self._view = AlarmView()

    def trip(self, t: float, text: str) -> None:
        v = self._view
        if v.latched:
            self._view = replace(v, last=text, count=v.count + 1)
        else:
            self._view = replace(v, latched=True, first=text, first_t=t, last=text, count=v.count + 1)

    def acknowledge(self) -> None:
        v = self._view
        if v.latched:
            self._view = replace(v, latched=False, acknowledged=v.acknowledged + 1)

    @property
    def view(self) -> AlarmView:
        return self._view


@dataclass(frozen=True)
class LedgerView:
    """Energy ledger of one direction as last reported."""

    direction: str
    sent: float = math.nan  # sender's cumulative E_s
    known: float = math.nan  # largest E_s the receiver has seen
    emitted: float = math.nan  # receiver's cumulative emitted energy
    checked: bool = False  # receiver ledger currently checked (passive loop, passive receiver)
    receiver: str = ""  # receiver policy of the receiving process
    checks: int = 0  # checks done so far
    excess: float = 0.0  # E_e - K left by the naive baseline when checking began, being paid back (else 0)

    @property
    def margin(self) -> float:
        """``K - E_e``, the true cumulative margin: >= 0 for a loop that has only been passive,
        negative while a baseline excess is paid back; NaN until both are known."""
        return self.known - self.emitted


def _tol(x: float) -> float:
    return 1e-9 * max(1.0, abs(x)) + 1e-12


class LedgerCheck:
    """Checks of one direction's energy ledger (see the module docstring).

    Parameters
    ----------
    direction : {"up", "down"}
    lag_s : float
        Minimum receipt-time gap between a K and the E_s it is compared with.
    """

    def __init__(self, direction: str, lag_s: float = 0.5) -> None:
        self.direction = direction
        self.lag_s = float(lag_s)
        self.view = LedgerView(direction)
        self._excess: float | None = None  # allowed E_e - K while checked; None: not checking now
        self._pending: deque = deque(maxlen=4096)  # (receipt time, known)
        self._last_sent = -math.inf
        self._sent_before = 0.0  # E_s of earlier sender incarnations (a restarted sender counts from 0)
        self._max_known = 0.0

    def receiver(
        self, t: float, controller: str, receiver: str, epsilon: float, known: float, emitted: float
    ) -> list[str]:
        """Status of the receiving process; returns violation texts (empty if fine)."""
        out: list[str] = []
        checked = controller == "passive" and receiver in PASSIVE_RECEIVERS
        checks = self.view.checks
        if not checked:
            self._excess = None
        else:
            checks += 1
            if not (math.isfinite(known) and math.isfinite(emitted)):
                out.append(f"{self.direction} ledger not finite (K={known:.6g}, E_e={emitted:.6g})")
            else:
                over = emitted - known
                tol = _tol(known)
                if self._excess is None:  # checking begins: an excess here is the baseline's (or a bug's)
                    self._excess = max(0.0, over)
                    if over > tol:
                        out.append(f"{self.direction} ledger overdrawn: emitted {emitted:.6g} > known {known:.6g}")
                elif over > self._excess + tol:
                    out.append(f"{self.direction} receiver emitted {emitted:.6g} > known {known:.6g}")
                    self._excess = over
                else:  # being paid back: the allowance only shrinks
                    self._excess = min(self._excess, max(0.0, over))
        if math.isfinite(known):
            self._pending.append((t, known))
            self._max_known = max(self._max_known, known)
        self.view = replace(
            self.view,
            known=known,
            emitted=emitted,
            checked=checked,
            receiver=receiver,
            checks=checks,
            excess=self._excess or 0.0,
        )
        return out

    def sender(self, t: float, sent: float) -> list[str]:
        """Status of the sending process; returns violation texts (empty if fine)."""
        out: list[str] = []
        if not math.isfinite(sent):
            out.append(f"{self.direction} sent energy not finite ({sent})")
        else:
            if sent < self._last_sent:
                # the sender restarted: its E_s began again at 0, while the receiver keeps the earlier
                # incarnations' known energy as a ledger segment (docs/theory.md §4.5); what they sent
                # is at least what was last reported sent, and at least what the receiver knew so far
                self._sent_before = max(self._sent_before + self._last_sent, self._max_known)
            self._last_sent = sent
            sent = self._sent_before + sent  # the cumulative sent energy of all incarnations
            pending = self._pending
            worst = -math.inf
            while pending and pending[0][0] <= t - self.lag_s:
                worst = max(worst, pending.popleft()[1])
            if worst > sent + _tol(sent):
                out.append(f"{self.direction} known {worst:.6g} > sent {sent:.6g}")
        self.view = replace(self.view, sent=sent)
        return out


# --------------------------------------------------------------------------- views
@dataclass(frozen=True)
class LinkView:
    """One direction of the shim, from WAVEHIL_LINK_STATS (+ a 5 s loss window)."""

    direction: str
    sent: int = 0
    delivered: int = 0
    dropped: int = 0
    duplicated: int = 0
    reordered: int = 0
    corrupted: int = 0
    in_flight: int = 0
    delay_p50_ms: float = math.nan
    delay_p99_ms: float = math.nan
    delay_mean_ms: float = math.nan
    delay_ms: float = math.nan  # configured
    jitter_ms: float = math.nan  # configured
    loss: float = math.nan  # configured mean loss (GE mean when a GE model is set)
    blackout_active: bool = False
    loss_dropped: int = 0
    blackout_dropped: int = 0
    queue_dropped: int = 0
    loss_window: float = math.nan  # measured drop fraction over the last ~5 s
    t_s: float = math.nan  # shim clock

    @property
    def loss_total(self) -> float:
        return self.dropped / self.sent if self.sent else math.nan


class FaultEvent(NamedTuple):
    """One entry of the fault history: a transition, not a state."""

    t: float  # receipt time (monotonic s, the clock of Snapshot.now)
    vehicle_t_s: float  # vehicle clock then (NaN before the vehicle was heard)
    text: str
    level: str = "warning"  # "error", "warning" or "ok" (a recovery)


@dataclass(frozen=True)
class Snapshot:
    """Everything the UI shows, frozen at one instant (``now``, monotonic s)."""

    now: float = 0.0
    version: int = 0
    vehicle_id: int = 1
    presence: frozenset = frozenset()
    heard_age_s: dict = field(default_factory=dict)  # source -> seconds since its last message
    health: dict = field(default_factory=dict)  # role -> StallWatch state: waiting, running, stalled, gone
    # vehicle
    vehicle_t_s: float = math.nan  # vehicle clock of the newest position
    position: tuple = (math.nan,) * 3  # N, E, D [m]
    velocity: tuple = (math.nan,) * 3  # m/s
    attitude: tuple = (math.nan,) * 3  # roll, pitch, yaw [rad]
    thrust: tuple = NAN4  # T1..T4 [N]
    saturated: int = 0  # bitmask
    thrust_max_n: float = 3.07
    verdict: str = ""
    # loop
    controller: str = ""  # vehicle's loop ("" until heard)
    ground_controller: str = ""
    receiver_down: str = ""
    receiver_up: str = ""
    epsilon: float = math.nan
    period_ms: float = math.nan
    model: str = ""
    playout_d: int = 0
    steps: int = 0
    step_late_p99_us: float = math.nan
    storage: float = math.nan
    lemma1_margin: float = math.nan
    setpoint: tuple | None = None  # ground station's current setpoint (rad yaw)
    # the reference the loop is commanded now: the setpoint flown through the ground station's
    # reference shaper (POSITION_TARGET_LOCAL_NED on the ground key); None until heard
    reference: tuple | None = None
    ground_rejected: int = 0
    failsafe: str = ""  # "none", "hold", "rtl", "land"; "" = not reported
    link_silence_s: float = math.nan  # vehicle: seconds since the last downlink sample
    # series, links, ledgers, alarm, events
    series: np.ndarray = field(default_factory=lambda: np.zeros((0, len(SERIES_COLUMNS))))
    links: dict = field(default_factory=dict)  # "up"/"down" -> LinkView
    ledgers: dict = field(default_factory=dict)  # "up"/"down" -> LedgerView
    alarm: AlarmView = AlarmView()
    lemma_checks: int = 0
    # the monitors (wavehil.shared.monitors): rotor saturation time (from the LOOP_STATUS bitmask), the
    # running minimum of the Lemma 1 margin, its increment over the last window and the smallest one
    # over windows without a saturated rotor
    rotor_saturated_s: float = 0.0
    lemma1_margin_min: float = math.nan
    lemma1_window_s: float = 1.0
    lemma1_window_increment: float = math.nan
    lemma1_window_min: float = math.nan
    events: tuple = ()
    faults: tuple = ()  # FaultEvent, oldest first
    parse_rejects: int = 0
    received: int = 0


# --------------------------------------------------------------------------- state
class DashboardState:
    """Live state built from received MAVLink payloads.

    Parameters
    ----------
    vehicle_id : int
        Messages for other vehicles are ignored.
    capacity : int
        Rows kept in the position/setpoint series (default 6000 = 2 min at 50 Hz).
    window_s : float
        Seconds of series a snapshot carries (default 30).
    thrust_max_n : float
        Rotor thrust limit used to scale the thrust bars.
    stall_after_s : float
        Silence after which a running vehicle, ground station or shim is ``stalled``
        (:class:`wavehil.app.health.StallWatch`; every one of them publishes at 10 Hz or more).

    Not thread-safe: one thread ingests and snapshots (the feed thread);
    :meth:`acknowledge` is a single attribute update the UI thread may call
    (the feed applies it on its next ingest).
    """

    LEMMA_TOL = 1e-6
    LEMMA_WINDOW_S = 1.0  # the sliding window of the Lemma 1 monitor
    SATURATION_WINDOW_S = 3.0
    FAULTS_KEPT = 50
    REJECTED_EVERY_S = 1.0  # the ground's rejected counter goes into the history at most this often

    def __init__(
        self,
        vehicle_id: int = 1,
        capacity: int = 6000,
        window_s: float = 30.0,
        thrust_max_n: float = 3.07,
        endpoint: MavEndpoint | None = None,
        stall_after_s: float = DEFAULT_STALL_AFTER_S,
    ) -> None:
        self.vehicle_id = int(vehicle_id)
        # ``endpoint``: one with a verifier when the system signs (see wavehil.shared.signing)
        self.ep = endpoint if endpoint is not None else MavEndpoint(system_id=255, component_id=192)
        self.series = Ring(capacity, len(SERIES_COLUMNS))
        self.window_s = float(window_s)
        self.version = 0
        self.alarm = AlarmLatch()
        self.ledgers = {"up": LedgerCheck("up"), "down": LedgerCheck("down")}
        self.links: dict[str, LinkView] = {}
        self._link_hist = {"up": deque(maxlen=64), "down": deque(maxlen=64)}
        self.presence: frozenset = frozenset()
        self.heard: dict[str, float] = {}
        self.events: deque = deque(maxlen=8)
        self.faults: deque = deque(maxlen=self.FAULTS_KEPT)
        self.lemma_checks = 0
        self._t = math.nan  # latest receipt / presence time
        self._vehicle_clock = math.nan  # latest vehicle time of any vehicle message
        self._failsafe_since = math.nan  # vehicle time the failsafe engaged
        self._running: dict[str, bool] = {}  # role -> its ".running" token is up
        self.health = StallWatch(ROLES_SHOWN, stall_after_s)
        self._gone: set[str] = set()  # roles whose session loss is in the history
        self._stall_hidden: set[str] = set()  # roles silent because their loop stopped (not a stall)
        self._blackout_start: dict[str, tuple[float, int]] = {}  # direction -> (shim time, blackout_dropped)
        self._rejected_reported: int | None = None
        self._rejected_t = -math.inf
        self._ack_requested = False
        self._last_saturation_t = -math.inf
        self.saturation = SaturationClock()
        self.lemma1 = Lemma1Window(self.LEMMA_WINDOW_S, atol=self.LEMMA_TOL, rtol=FLOAT32_RTOL)  # float32 margin
        self._v = dict(
            position=(math.nan,) * 3,
            velocity=(math.nan,) * 3,
            attitude=(math.nan,) * 3,
            vehicle_t_s=math.nan,
            thrust=NAN4,
            saturated=0,
            verdict="",
            controller="",
            receiver_down="",
            epsilon=math.nan,
            period_ms=math.nan,
            model="",
            playout_d=0,
            steps=0,
            step_late_p99_us=math.nan,
            storage=math.nan,
            lemma1_margin=math.nan,
            ground_controller="",
            receiver_up="",
            setpoint=None,
            reference=None,
            ground_rejected=0,
            failsafe="",
            link_silence_s=math.nan,
            thrust_max_n=float(thrust_max_n),
        )

    # ------------------------------------------------------------------ requests from the UI thread
    def acknowledge(self) -> None:
        """Operator acknowledged the latched alarm (applied on the next ingest/snapshot)."""
        self._ack_requested = True

    def _apply_requests(self) -> None:
        if self._ack_requested:
            self._ack_requested = False
            self.alarm.acknowledge()
            self.version += 1

    # ------------------------------------------------------------------ input
    def set_presence(self, roles, t: float | None = None) -> None:
        """Live liveliness roles at monotonic ``t`` (default: the latest receipt time).

        A ``<role>.running`` token of the vehicle, ground station or shim that goes away,
        or comes back after that, is a fault-history entry; the first appearance is not.
        The loss of a role's session is one ``gone`` entry (:class:`StallWatch`), whether
        its running token went with it or before.  Also judges stalls at ``t`` (the feed
        calls this every frame).
        """
        roles = frozenset(roles)
        if t is not None:
            self._t = t
        t = self._t
        self._poll_health(t)  # silences up to now, judged with the tokens known so far
        if roles == self.presence:
            return
        before, self.presence = self.presence, roles
        self.version += 1
        self.health.presence(roles, t)
        session_events = {}
        for event in self.health.poll(t):  # gone / returned (stalls were polled just above)
            if event.kind in ("gone", "returned"):
                session_events[event.role] = event
            else:
                self._health_event(event)
        for role in ROLES_SHOWN:
            running = f"{role}.running" in roles
            session = role in roles
            event = session_events.get(role)
            was = self._running.get(role)
            if was is not None or running:  # not running yet: its first start is not a fault
                self._running[role] = running
            running_again = was is False and running
            if event is not None and event.kind == "gone":
                self._health_event(event)
            elif was is not None and role in before and not session:
                self._health_event(HealthEvent(t, role, "gone"))  # not heard since: StallWatch had no say
            if session:
                self._gone.discard(role)
            if event is not None and event.kind == "returned" and not running_again:
                self._health_event(event)  # the session is back, its loop not yet
            if running_again:
                self._fault(t, f"{role} running again", "ok")
                if role in self._stall_hidden:  # judge the restarted loop afresh from now
                    self.health.heard(role, t)  # (its "back" is dropped: the stall was never shown)
            elif was and not running and session:
                self._fault(t, f"{role} stopped (running token lost, session up)", "error")

    def _poll_health(self, t: float) -> None:
        for event in self.health.poll(t):
            self._health_event(event)

    def _health_event(self, event: HealthEvent) -> None:
        """A StallWatch transition into the history (at most one entry per transition)."""
        role = event.role
        if event.kind == "stalled" and f"{role}.running" not in self.presence:
            self._stall_hidden.add(role)  # its loop stopped (or never said it runs): no stall
            return
        if event.kind == "back" and role in self._stall_hidden:
            self._stall_hidden.discard(role)
            return
        if event.kind == "gone":
            if role in self._gone:
                return
            self._gone.add(role)
            self._stall_hidden.discard(role)
        self._fault(event.t, event.text, event.level)
        self.version += 1

    def ingest(self, t: float, payload: bytes) -> None:
        """Take one received payload (one or more MAVLink frames) received at monotonic ``t``."""
        self._apply_requests()
        self._t = t
        self._poll_health(t)  # a silence that ends with this payload was a stall up to now
        for msg in self.ep.parse(payload):
            self.ingest_message(t, msg)
        self._poll_health(t)  # ... and its end ("back") goes into the history at once

    def ingest_item(self, item) -> None:
        """One :class:`wavehil.shared.transport.Inbound` item of the feed (its tag is not needed here)."""
        self.ingest(item.t_mono, item.payload)

    def ingest_message(self, t: float, msg) -> None:
        kind = msg.get_type()
        handler = self._HANDLERS.get(kind)
        if handler is None:
            return
        if handler(self, t, msg) is not False:
            self.version += 1

    def _trip(self, t: float, texts) -> None:
        for text in texts:
            self.alarm.trip(t, text)

    def _heard(self, source: str, t: float) -> None:
        self.heard[source] = t
        self.health.heard(source, t)

    def _fault(self, t: float, text: str, level: str = "warning") -> None:
        self.faults.append(FaultEvent(t, self._vehicle_clock, text, level))

    def _own_vehicle(self, msg) -> bool:
        return msg.get_srcSystem() == self.vehicle_id

    def _on_heartbeat(self, t, msg):
        if not self._own_vehicle(msg):
            return False
        self._heard("vehicle", t)

    def _on_attitude(self, t, msg):
        if not self._own_vehicle(msg):
            return False
        self._v["attitude"] = (msg.roll, msg.pitch, msg.yaw)
        self._heard("vehicle", t)

    def _on_position(self, t, msg):
        if not self._own_vehicle(msg):
            return False
        v = self._v
        v["position"] = (msg.x, msg.y, msg.z)
        v["velocity"] = (msg.vx, msg.vy, msg.vz)
        v["vehicle_t_s"] = self._vehicle_clock = msg.time_boot_ms / 1000.0
        sp = v["setpoint"] or NAN4
        self.series.append((v["vehicle_t_s"], msg.x, msg.y, msg.z, v["attitude"][2], *sp))
        self._heard("vehicle", t)

    def _on_loop(self, t, msg):
        if msg.vehicle_id != self.vehicle_id:
            return False
        v = self._v
        ctrl = _name(controller_name, msg.controller)
        rx = _name(receiver_name, msg.receiver)
        v.update(
            controller=ctrl,
            receiver_down=rx,
            epsilon=msg.epsilon,
            period_ms=msg.period_ms,
            verdict=_name(verdict_name, msg.verdict),
            playout_d=msg.playout_d,
            steps=msg.steps,
            step_late_p99_us=msg.step_late_p99_us,
            storage=msg.storage,
            lemma1_margin=msg.lemma1_margin,
            thrust=tuple(msg.rotor_thrust),
            saturated=msg.saturated,
            model=_model_name(msg.model),
        )
        self._heard("vehicle", t)
        violations = []
        margin = msg.lemma1_margin
        t_vehicle = self._vehicle_clock = msg.time_usec / 1e6
        self._on_failsafe(t, t_vehicle, *self._failsafe_fields(msg))
        violations += self._on_monitors(t_vehicle, msg)
        if msg.saturated:
            self._last_saturation_t = t_vehicle
        self.lemma_checks += 1
        if not math.isfinite(margin):
            violations.append(f"Lemma 1 margin not finite ({margin})")
        elif margin < -self.LEMMA_TOL:
            # Lemma 1 assumes unsaturated rotors: a deficit built up while they saturated shows here
            sat = t_vehicle - self._last_saturation_t
            why = f" (rotors saturated {sat:.1f} s before)" if 0 <= sat < self.SATURATION_WINDOW_S else ""
            violations.append(f"Lemma 1 margin {margin:.3g} < 0{why}")
        violations += self.ledgers["down"].receiver(
            t, ctrl, rx, msg.epsilon, msg.down_known_energy, msg.down_emitted_energy
        )
        violations += self.ledgers["up"].sender(t, msg.up_sent_energy)
        self._trip(t, violations)

    def _on_monitors(self, t_vehicle: float, msg) -> list[str]:
        """Rotor saturation time and Lemma 1 over sliding windows from one LOOP_STATUS; the text of a
        window whose margin fell with no rotor saturated while the cumulative margin, which the caller
        checks and reports, is still >= 0 (a dip the cumulative check cannot see)."""
        self.saturation.add_sample(t_vehicle, msg.saturated)
        lemma = self.lemma1
        before = lemma.violations
        lemma.add(t_vehicle, msg.lemma1_margin, saturated=bool(msg.saturated))
        fell = lemma.last_window_increment
        if lemma.violations > before and math.isfinite(fell) and fell < 0 and msg.lemma1_margin >= -self.LEMMA_TOL:
            return [f"Lemma 1 margin fell {-fell:.3g} within {lemma.window_s:g} s, no rotor saturated"]
        return []

    def _monitor_fields(self) -> dict:
        lemma = self.lemma1
        return {
            "rotor_saturated_s": self.saturation.seconds,
            "lemma1_margin_min": lemma.min_margin if math.isfinite(lemma.min_margin) else math.nan,
            "lemma1_window_s": lemma.window_s,
            "lemma1_window_increment": lemma.last_window_increment,
            "lemma1_window_min": lemma.min_clean_increment if math.isfinite(lemma.min_clean_increment) else math.nan,
        }

    @staticmethod
    def _failsafe_fields(msg) -> tuple[str, float]:
        """(state name, link silence s) of a LOOP_STATUS; ("", NaN) for a message object of a
        dialect without the fields (trimmed zero bytes decode as zeros: see the module docstring)."""
        code = getattr(msg, "failsafe", None)
        silence = getattr(msg, "link_silence_s", None)
        if code is None or silence is None:
            return "", math.nan
        return _FAILSAFE_NAMES.get(code, f"?{code}"), float(silence)

    def _on_failsafe(self, t: float, t_vehicle: float, state: str, silence: float) -> None:
        v = self._v
        prev = v["failsafe"]
        v["failsafe"], v["link_silence_s"] = state, silence
        if not state or state == prev:
            return
        active, was_active = state != "none", prev not in ("", "none")
        if active and not was_active:
            self._failsafe_since = t_vehicle
            self._fault(t, f"FAILSAFE {state.upper()}: no downlink for {silence:.1f} s", "error")
        elif active:
            self._fault(t, f"FAILSAFE {prev.upper()} → {state.upper()}", "error")
        elif was_active:
            lasted = t_vehicle - self._failsafe_since
            how_long = f" after {lasted:.1f} s" if math.isfinite(lasted) and lasted >= 0 else ""
            self._fault(t, f"failsafe cleared{how_long} ({prev.upper()}): downlink back", "ok")

    def _on_ground(self, t, msg):
        if msg.vehicle_id != self.vehicle_id:
            return False
        v = self._v
        ctrl = _name(controller_name, msg.controller)
        rx = _name(receiver_name, msg.receiver)
        sp = tuple(float(x) for x in msg.setpoint)
        v.update(ground_controller=ctrl, receiver_up=rx, setpoint=sp, ground_rejected=msg.rejected)
        if not math.isfinite(v["epsilon"]):
            v["epsilon"] = msg.epsilon
        self._heard("ground", t)
        self._on_rejected(t, msg.rejected)
        violations = self.ledgers["up"].receiver(t, ctrl, rx, msg.epsilon, msg.up_known_energy, msg.up_emitted_energy)
        violations += self.ledgers["down"].sender(t, msg.down_sent_energy)
        self._trip(t, violations)

    def _on_reference(self, t, msg):
        """The ground's shaped reference; a frame with a non-finite field is not shown (kept the last)."""
        ref = (msg.x, msg.y, msg.z, msg.yaw)
        if not all(math.isfinite(x) for x in ref):
            return False
        self._v["reference"] = tuple(float(x) for x in ref)

    def _on_rejected(self, t: float, rejected: int) -> None:
        reported = self._rejected_reported
        if reported is None or rejected < reported:  # first status, or the ground station restarted
            self._rejected_reported = rejected
        elif rejected > reported and t - self._rejected_t >= self.REJECTED_EVERY_S:
            self._fault(t, f"ground rejected +{rejected - reported} frames ({rejected} total)")
            self._rejected_reported, self._rejected_t = rejected, t

    def _on_link(self, t, msg):
        if msg.vehicle_id != self.vehicle_id or msg.direction not in (0, 1):
            return False
        d = ("up", "down")[msg.direction]
        ts = msg.time_usec / 1e6
        hist = self._link_hist[d]
        hist.append((ts, msg.sent, msg.dropped))
        while len(hist) > 2 and hist[1][0] <= ts - 5.0:
            hist.popleft()
        t0, s0, d0 = hist[0]
        ds = msg.sent - s0
        window = (msg.dropped - d0) / ds if ds > 0 else math.nan
        prev = self.links.get(d)
        active = bool(msg.blackout_active)
        if active != (prev is not None and prev.blackout_active):
            name = DIRECTION_LABELS[d]
            if active:
                self._blackout_start[d] = (ts, msg.blackout_dropped)
                self._fault(t, f"{name} blackout started")
            else:
                t_start, dropped0 = self._blackout_start.pop(d, (math.nan, msg.blackout_dropped))
                lasted = f" after {ts - t_start:.1f} s" if ts >= t_start else ""
                dropped = msg.blackout_dropped - dropped0
                lost = f" ({dropped} dropped)" if dropped >= 0 else ""
                self._fault(t, f"{name} blackout ended{lasted}{lost}", "ok")
        self.links[d] = LinkView(
            direction=d,
            sent=msg.sent,
            delivered=msg.delivered,
            dropped=msg.dropped,
            duplicated=msg.duplicated,
            reordered=msg.reordered,
            corrupted=msg.corrupted,
            in_flight=msg.in_flight,
            delay_p50_ms=msg.delay_p50_ms,
            delay_p99_ms=msg.delay_p99_ms,
            delay_mean_ms=msg.delay_mean_ms,
            delay_ms=msg.delay_ms,
            jitter_ms=msg.jitter_ms,
            loss=msg.loss,
            blackout_active=bool(msg.blackout_active),
            loss_dropped=msg.loss_dropped,
            blackout_dropped=msg.blackout_dropped,
            queue_dropped=msg.queue_dropped,
            loss_window=window,
            t_s=ts,
        )
        self._heard("netem", t)

    def _on_statustext(self, t, msg):
        text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode("ascii", errors="replace")
        self.events.append(text.rstrip("\x00"))

    _HANDLERS = {
        "HEARTBEAT": _on_heartbeat,
        "ATTITUDE": _on_attitude,
        "LOCAL_POSITION_NED": _on_position,
        "WAVEHIL_LOOP_STATUS": _on_loop,
        "WAVEHIL_GROUND_STATUS": _on_ground,
        "POSITION_TARGET_LOCAL_NED": _on_reference,
        "WAVEHIL_LINK_STATS": _on_link,
        "STATUSTEXT": _on_statustext,
    }

    # ------------------------------------------------------------------ output
    def snapshot(self, now: float) -> Snapshot:
        """Immutable view at monotonic time ``now`` (series: the last ``window_s`` seconds)."""
        self._apply_requests()
        self._poll_health(now)
        rows = self.series.array()
        if rows.shape[0]:
            t_last = rows[-1, 0]
            rows = rows[rows[:, 0] >= t_last - self.window_s]
        v = self._v
        return Snapshot(
            now=now,
            version=self.version,
            vehicle_id=self.vehicle_id,
            presence=self.presence,
            heard_age_s={k: now - t for k, t in self.heard.items()},
            health={r: self.health.state(r) for r in self.health.roles},
            series=rows,
            links=dict(self.links),
            ledgers={d: c.view for d, c in self.ledgers.items()},
            alarm=self.alarm.view,
            lemma_checks=self.lemma_checks,
            events=tuple(self.events),
            faults=tuple(self.faults),
            parse_rejects=self.ep.rejects.total,
            received=self.ep.received,
            **v,
            **self._monitor_fields(),
        )


def _name(fn, code) -> str:
    try:
        return fn(code)
    except ValueError:
        return f"?{code}"


def _model_name(code) -> str:
    return _name(model_name, code)
