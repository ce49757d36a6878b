"""Wave receivers with energy ledgers (docs/theory.md §4).

A receiver turns the decoded packets of one direction into exactly one wave
sample per receiver tick. The network may delay, reorder, duplicate or lose
them. Passivity of the loop needs the **energy ledger**: for every prefix of
ticks,
``sum |emitted|^2 <= sum |sent|^2``. Every packet carries the sender's
cumulative energy E_s(seq), so the receiver knows a lower bound ``sent_known``
of what has been sent. The passive policies keep
``ledger.emitted <= ledger.sent_known`` exactly in float64 after every tick:
each output is checked against the budget with the same float sums that
update the ledger.

Policies (:class:`ReceiverPolicy`):

``zero``
    The report's rule (docs/theory.md §4.3). At each tick, emit the newest
    packet whose seq is higher than any used before, else 0. Each sample is
    used at most once.
``budget`` (default)
    Emit the newest value; scale it down when the emitted energy would exceed
    ``sent_known``; once a tick went without a fresh sample, keep a reserve of a
    few samples' energy so that later misses hold the output (docs/theory.md §4.3).
``playout``
    Playout buffer of ``D`` ticks (docs/theory.md §4.3). At tick ``j``, emit
    seq ``j - D`` if it has arrived, else fall back to the budget rule.
``hold_last``
    Re-emit the newest value with no budget. This is **not passive**. It is
    offered only for the non-passive baseline and for tests that show it
    breaks the ledger.

Tick ``j`` and packet ``seq`` must count the same network periods (the
sender's period index). ``playout`` depends on this; the other policies only
compare sequence numbers with each other.

Ledgers across switches and restarts (docs/theory.md §4.5): a receiver built
by a live mode switch takes over its predecessor's ledger (:meth:`Receiver.inherit`),
so the sender's cumulative E_s is never credited twice.  Every packet carries
its sender's *incarnation* (chosen at process start); a new incarnation starts
a new ledger segment: the known energy of earlier segments is kept and the new
sender's E_s is added from its own zero.  Late frames of a retired incarnation
are discarded and counted (``old_incarnation``).
"""

from __future__ import annotations

import enum
import math
import operator
from collections.abc import Sequence
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from .samples import WavePacket, sample_energy

__all__ = [
    "BudgetReceiver",
    "EnergyLedger",
    "HoldLastReceiver",
    "PlayoutReceiver",
    "Receiver",
    "ReceiverPolicy",
    "ZeroReceiver",
    "make_receiver",
    "offer",
]

#: Duplicates are detected within this many sequence numbers below the highest
#: seq seen. Older copies are always stale too, so they are counted as stale.
DUPLICATE_WINDOW = 1024
_SLOT_MASK = DUPLICATE_WINDOW - 1  # the window is a power of two: seq & _SLOT_MASK is seq mod the window
if DUPLICATE_WINDOW & _SLOT_MASK:  # pragma: no cover - guards an edit
    raise ImportError("DUPLICATE_WINDOW must be a power of two")
#: Relative shrink applied when rounding makes a scaled output overshoot the
#: budget by an ulp or so.
_SHRINK = 1.0 - 8.0 * 2.0**-52
_array = np.array


class ReceiverPolicy(str, enum.Enum):
    """Receiver policies (docs/theory.md §4.3). ``HOLD_LAST`` is not passive."""

    ZERO = "zero"
    BUDGET = "budget"
    PLAYOUT = "playout"
    HOLD_LAST = "hold_last"

    @property
    def passive(self) -> bool:
        """True if the policy keeps the energy ledger (all except ``HOLD_LAST``)."""
        return self is not ReceiverPolicy.HOLD_LAST


class EnergyLedger:
    """Energy bookkeeping of one direction's receivers (docs/theory.md §4.1, §4.5).

    Attributes
    ----------
    sent_known : float
        Known sent energy: the energies of earlier sender incarnations plus the
        largest cumulative E_s seen from the current one. It is a lower bound on
        the energy the senders have sent, and it never decreases.
    emitted : float
        Sum of ``|out|^2`` over all ticks of every receiver that kept this ledger.
        The non-passive baseline (``hold_last``) books its own emission apart
        (see :meth:`Receiver.inherit`), so it never adds to this sum.
    incarnation : int or None
        Incarnation of the current sender (None before the first packet).
    segment_base : float
        Known energy of the earlier incarnations' segments.
    segment_known : float
        Largest E_s seen from the current incarnation (what its sender reports).
    """

    __slots__ = (
        "sent_known",
        "emitted",
        "incarnation",
        "segment_base",
        "segment_known",
        "retired",
        "segments",
    )

    #: retired incarnations remembered (their late frames are discarded)
    RETIRED_KEPT = 16

    def __init__(self) -> None:
        self.sent_known = 0.0
        self.emitted = 0.0
        self.incarnation: int | None = None
        self.segment_base = 0.0
        self.segment_known = 0.0
        self.retired: tuple[int, ...] = ()
        self.segments = 0  # sender incarnations seen

    @property
    def margin(self) -> float:
        """``sent_known - emitted``. A passive policy keeps it >= 0 (once any baseline excess is repaid)."""
        return self.sent_known - self.emitted

    def new_segment(self, incarnation: int) -> None:
        """A new sender incarnation: keep the known energy, count its E_s from zero."""
        if self.incarnation is not None:
            self.retired = (*self.retired, self.incarnation)[-self.RETIRED_KEPT :]
        self.incarnation = incarnation
        self.segments += 1
        self.segment_base = self.sent_known
        self.segment_known = 0.0

    def know(self, energy: float) -> None:
        """The current incarnation has sent at least ``energy`` (its cumulative E_s)."""
        if energy > self.segment_known:
            self.segment_known = energy
            known = self.segment_base + energy
            if known > self.sent_known:
                self.sent_known = known

    def as_dict(self) -> dict[str, float | int | None]:
        """The ledger by name (for summaries)."""
        return {
            "known": self.sent_known,
            "emitted": self.emitted,
            "sender_incarnation": self.incarnation,
            "segments": self.segments,
            "known_before_segment": self.segment_base,
            "known_this_segment": self.segment_known,
        }

    def __repr__(self) -> str:
        return (
            f"EnergyLedger(sent_known={self.sent_known!r}, emitted={self.emitted!r}, "
            f"incarnation={self.incarnation!r}, segments={self.segments!r})"
        )


class Receiver:
    """Base class: packet intake, duplicate detection, counters, budget clamp.

    Parameters
    ----------
    channels : int
        Number of wave values per packet and per output sample.

    Attributes
    ----------
    ledger : EnergyLedger
        Energy bookkeeping.
    offered : int
        Packets offered.
    used : int
        Packets whose values were emitted as fresh samples.
    stale : int
        Packets discarded without being emitted fresh. Either they arrived
        with a seq at or below the one already used (late or reordered), or
        a higher seq superseded them before their tick.
    duplicates : int
        Packets whose seq had already been offered.
    empty_ticks : int
        Ticks with no fresh sample: the output was zero, a held value, or a
        budget-scaled held value.
    scaled_ticks : int
        Ticks where the budget scaled the output down.
    overflow : int
        Packets dropped because a bounded buffer was full (playout only).
    old_incarnation : int
        Late packets of a retired sender incarnation, discarded.
    """

    policy: ClassVar[ReceiverPolicy]

    def __init__(self, channels: int) -> None:
        if isinstance(channels, bool) or not isinstance(channels, int) or channels <= 0:
            raise ValueError(f"channels must be a positive integer, got {channels!r}")
        self._channels = channels
        self._zeros = (0.0,) * channels
        self.ledger = EnergyLedger()
        # the passive loop's ledger: this receiver's own, unless it is the non-passive baseline
        self.wave_ledger = self.ledger
        self.offered = 0
        self.used = 0
        self.stale = 0
        self.duplicates = 0
        self.empty_ticks = 0
        self.scaled_ticks = 0
        self.overflow = 0
        self.old_incarnation = 0
        self._hi = -1  # highest seq seen
        # seqs seen within the window below hi: slot (seq mod window) holds the last seq seen there, so
        # seq (hi - window < seq <= hi) has been seen <=> _ring[seq & _SLOT_MASK] == seq (a slot is only
        # written by seqs in the window, and a later one there is at least a window higher)
        self._ring = [-1] * DUPLICATE_WINDOW
        self._last_tick: int | None = None

    @property
    def channels(self) -> int:
        """Number of channels."""
        return self._channels

    @property
    def passive(self) -> bool:
        """Whether this receiver keeps the energy ledger."""
        return self.policy.passive

    # -- intake ----------------------------------------------------------------
    def offer(self, packet: WavePacket) -> None:
        """Hand one decoded packet to the receiver (at its arrival).

        Raises
        ------
        ValueError
            If the packet's value count differs from ``channels``.
        """
        if len(packet.values) != self._channels:
            raise ValueError(
                f"packet seq {packet.seq} has {len(packet.values)} values, receiver expects {self._channels}"
            )
        self.offered += 1
        led = self.ledger
        incarnation = packet.incarnation
        if incarnation != led.incarnation:
            if incarnation in led.retired:
                self.old_incarnation += 1
                return
            fresh = led.incarnation is None
            led.new_segment(incarnation)
            if not fresh:  # the sender restarted: its seqs may begin again
                self._hi = -1
                self._ring = [-1] * DUPLICATE_WINDOW
                self._restart_intake()
        energy = packet.energy  # led.know(energy), in line
        if energy > led.segment_known:
            led.segment_known = energy
            known = led.segment_base + energy
            if known > led.sent_known:
                led.sent_known = known
        seq = packet.seq
        if seq > self._hi:
            self._hi = seq
            self._ring[seq & _SLOT_MASK] = seq
        elif self._hi - seq < DUPLICATE_WINDOW:
            ring = self._ring
            slot = seq & _SLOT_MASK
            if ring[slot] == seq:
                self.duplicates += 1
                return
            ring[slot] = seq
        self._accept(packet)

    def _accept(self, packet: WavePacket) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _restart_intake(self) -> None:
        """Forget the sequence state of a retired sender (its seqs may begin again)."""

    def _start_after(self, seq: int) -> None:
        """Treat every seq up to ``seq`` as already handled (a predecessor saw them)."""

    def book_apart(self) -> Receiver:
        """Book this receiver's emission apart from the passive loop's ledger; returns self.

        For a receiver of the non-passive baseline controller: its frames carry signals, not
        waves, so what it emits is no spending of wave energy (:meth:`inherit`).
        """
        self.wave_ledger = EnergyLedger()
        return self

    def inherit(self, previous: Receiver, apart: bool = False) -> Receiver:
        """Take over ``previous``'s ledger and intake state (a live mode switch); returns self.

        The passive loop's ledger object itself is taken, so the known and emitted
        energies go on from where the old receiver left them and no E_s is credited
        twice. Packets the old receiver had seen count as duplicates or stale here.
        ``apart``: this receiver serves a leg of the non-passive baseline controller, whose
        frames carry signals, not waves: its senders add nothing to E_s, and it books what it
        emits in a ledger of its own (:attr:`ledger`), so the passive loop's ledger
        (:attr:`wave_ledger`) is the one the next passive receiver takes over, untouched by
        the leg.  (A non-passive *receiver* in the passive loop, ``hold_last`` under the
        passive controller, is not apart: its over-spending is the loop's and shows.)
        """
        if previous.channels != self._channels:
            raise ValueError(f"cannot inherit from a {previous.channels}-channel receiver into {self._channels}")
        wave = previous.wave_ledger
        self.wave_ledger = wave
        if not apart:
            self.ledger = wave
        else:
            own = EnergyLedger()
            own.incarnation, own.retired, own.segments = wave.incarnation, wave.retired, wave.segments
            own.segment_base = own.sent_known = wave.sent_known
            own.segment_known = wave.segment_known
            own.emitted = wave.emitted
            self.ledger = own
        self._hi = previous._hi
        self._ring = list(previous._ring)
        self._last_tick = previous._last_tick
        if previous._hi >= 0:
            self._start_after(previous._hi)
        return self

    #: the counters a summary reports
    COUNTERS = (
        "offered",
        "used",
        "stale",
        "duplicates",
        "empty_ticks",
        "scaled_ticks",
        "overflow",
        "old_incarnation",
    )

    def counts(self) -> dict[str, int]:
        """The counters by name (for summaries)."""
        return {name: int(getattr(self, name)) for name in self.COUNTERS}

    # -- output ----------------------------------------------------------------
    def tick(self, j: int) -> NDArray[np.float64]:
        """Emit exactly one output sample for receiver tick ``j``.

        Parameters
        ----------
        j : int
            Tick index. It must increase strictly from call to call; gaps
            are allowed.

        Returns
        -------
        numpy.ndarray, shape (channels,)
        """
        return _array(self._emit(self._next_tick(j)))

    def tick_values(self, j: int) -> list[float]:
        """:meth:`tick` as a list of Python floats (the ground node's per-tick path, no array round trip).

        The same checks, state changes and counters as :meth:`tick`; the values are its array's
        elements (``tick(j).tolist()``: the emitted floats as they are).
        """
        return list(map(float, self._emit(self._next_tick(j))))

    def _next_tick(self, j: int) -> int:
        """``j`` as an int, after checking that tick indices increase strictly (recorded as the last)."""
        if type(j) is not int:
            j = operator.index(j)
        last = self._last_tick
        if last is not None and j <= last:
            raise ValueError(f"tick index must increase strictly, got {j} after {last}")
        self._last_tick = j
        return j

    def _emit(self, j: int) -> Sequence[float]:  # pragma: no cover - abstract
        raise NotImplementedError

    def _budget(self, values: Sequence[float]) -> Sequence[float]:
        """Return ``values`` or a scaled-down copy that fits the energy budget.

        The result satisfies ``emitted + |out|^2 <= sent_known`` in float64
        arithmetic, and the ledger is updated with exactly that sum, so the
        stored ledger never goes negative. The output is never scaled up.
        (After an excess of the non-passive baseline, see :meth:`Receiver.inherit`,
        the output is 0 until ``sent_known`` has caught up.)
        """
        led = self.ledger
        cap = led.sent_known
        e = sample_energy(values)
        new = led.emitted + e
        if new <= cap:
            led.emitted = new
            return values
        self.scaled_ticks += 1
        rem = cap - led.emitted
        if rem > 0.0 and e < math.inf:
            s = math.sqrt(rem / e)
            for _ in range(8):
                out = [x * s for x in values]
                new = led.emitted + sample_energy(out)
                if new <= cap:
                    led.emitted = new
                    return out
                s *= _SHRINK
        return self._zeros


class ZeroReceiver(Receiver):
    """The report's receiver, "newest else zero" (``zero``; docs/theory.md §4.3).

    At tick ``j``, among the packets that arrived with a seq higher than the
    last one used, take the newest (highest seq), use it, and emit its
    values. If there is none, emit 0. Stale and duplicate packets are
    discarded and counted.

    Every sample is emitted at most once, so the ledger holds in exact
    arithmetic. The budget clamp is still applied as a rounding guard. With
    an honest sender it can bind only at the level of float rounding.
    """

    policy = ReceiverPolicy.ZERO

    def __init__(self, channels: int) -> None:
        super().__init__(channels)
        self._last_used = -1
        self._pending: WavePacket | None = None

    def _accept(self, packet: WavePacket) -> None:
        seq = packet.seq
        if seq <= self._last_used:
            self.stale += 1
            return
        pending = self._pending
        if pending is None:
            self._pending = packet
        else:
            self.stale += 1  # one of the two will never be used
            if seq > pending.seq:
                self._pending = packet

    def _emit(self, j: int) -> Sequence[float]:
        p = self._pending
        if p is None:
            self.empty_ticks += 1
            return self._zeros
        self._pending = None
        self._last_used = p.seq
        self.used += 1
        return self._budget(p.values)

    def _restart_intake(self) -> None:
        self._last_used = -1
        self._pending = None

    def _start_after(self, seq: int) -> None:
        self._last_used = seq


class BudgetReceiver(Receiver):
    """Energy-budget receiver (``budget``, the default; docs/theory.md §4.3).

    Keeps the newest value ``w`` (highest seq seen so far, not necessarily
    new). On a fresh sample it emits ``w`` if ``emitted + |w|^2 <= sent_known``,
    and otherwise ``w * sqrt(max(0, sent_known - emitted) / |w|^2)``; on a tick
    without one it holds its last output under the same budget. It emits 0
    before the first packet.

    With a constant delay and no loss, each new sample arrives with exactly
    the energy it needs, so the output is the input delayed (transparency).
    After a loss, the lost sample's energy is known from the next packet's
    E_s, and it pays for holding the value.

    **Reserve** (``reserve_ticks`` L > 0, docs/theory.md §4.3): once a tick has
    gone without a fresh sample, the receiver keeps a reserve of about L
    samples' energy unspent, so that the next misses hold the output instead
    of dropping it to 0 (a jolt of ε|v̄| when the waves are large).  It builds
    the reserve by emitting each fresh sample scaled by ``s``,
    ``1 - s**2 <= RESERVE_RATE``, only while the reserve is short of
    ``L * |w|**2``, with ``s`` moving by at most ``RESERVE_SLEW`` a tick (a slow
    drift, never a step); each miss's hold is repaid when the next packet
    reveals the lost sample's energy, and a paused sender's zero wave after a
    live stream is held over like a miss.  On a loss-free stream no miss happens and the
    output is the input, as with L = 0.  Every output still goes through the
    budget clamp.
    """

    policy = ReceiverPolicy.BUDGET
    #: samples' energy kept in reserve once a tick went without a fresh sample
    RESERVE_TICKS = 12
    #: largest fraction of a fresh sample's energy withheld per tick to build the reserve
    RESERVE_RATE = 0.02
    #: largest change of the reserve's scale factor per tick
    RESERVE_SLEW = 1e-4

    def __init__(self, channels: int, reserve_ticks: int | None = None) -> None:
        super().__init__(channels)
        if reserve_ticks is None:
            reserve_ticks = self.RESERVE_TICKS
        if isinstance(reserve_ticks, bool) or not isinstance(reserve_ticks, int) or reserve_ticks < 0:
            raise ValueError(f"reserve_ticks must be an integer >= 0, got {reserve_ticks!r}")
        self._reserve_ticks = reserve_ticks
        self._newest: tuple[float, ...] | None = None
        self._newest_seq = -1
        self._fresh = False
        self._missed = False  # a tick has gone without a fresh sample since the first one
        self._paused = False  # the newest packet is a paused sender's zero wave
        self._last_out: Sequence[float] = self._zeros
        self._scale = 1.0  # the reserve's scale factor on fresh samples
        self.reserve_ticks_scaled = 0  # fresh samples scaled down to build the reserve
        self.paused_holds = 0  # ticks held on a paused sender's zero wave

    @property
    def reserve_ticks(self) -> int:
        """L: samples' energy kept in reserve once a miss has been seen (0: the plain budget rule)."""
        return self._reserve_ticks

    def _accept(self, packet: WavePacket) -> None:
        if packet.seq <= self._newest_seq:
            self.stale += 1
            return
        if self._fresh:
            self.stale += 1  # superseded before it was emitted
        self._newest_seq = packet.seq
        self._fresh = True
        newest = self._newest
        if self._reserve_ticks and newest is not None and not any(packet.values) and any(newest):
            # the zero wave of a paused sender (docs/theory.md §7.1) after a live stream: it carries
            # no energy and no value, so the output is held as on a miss, from the reserve
            self._paused = True
            return
        self._paused = False
        self._newest = packet.values

    def _reserve_scale(self, values: tuple[float, ...]) -> Sequence[float]:
        """``values``, scaled down a little while the reserve is short of L samples' energy.

        The scale moves by at most ``RESERVE_SLEW`` per tick, so that it is a slow drift of the
        output and never a step: with waves of tens of units, even a 1 % step is a jolt.
        """
        e = sample_energy(values)
        led = self.ledger
        # what stays unspent after emitting values in full, against the reserve wanted
        short = self._reserve_ticks * e - (led.sent_known - led.emitted - e)
        target = 1.0
        if short > 0.0 and e > 0.0 and e < math.inf:
            target = math.sqrt(1.0 - min(short / e, self.RESERVE_RATE))
        scale = self._scale
        scale = max(target, scale - self.RESERVE_SLEW) if target < scale else min(target, scale + self.RESERVE_SLEW)
        self._scale = scale
        if scale == 1.0:
            return values
        self.reserve_ticks_scaled += 1
        return [x * scale for x in values]

    def _emit(self, j: int) -> Sequence[float]:
        w = self._newest
        if w is None:
            self.empty_ticks += 1
            return self._zeros
        if self._fresh and self._paused:
            self._fresh = False
            self.used += 1
            self.paused_holds += 1
            out = self._last_out
        elif self._fresh:
            self._fresh = False
            self.used += 1
            out = self._reserve_scale(w) if self._missed and self._reserve_ticks else w
        else:
            self.empty_ticks += 1
            self._missed = True
            out = self._last_out if self._reserve_ticks else w
        # the budget clamp (_budget), its common case in line: out fits, the ledger books it
        led = self.ledger
        new = led.emitted + sample_energy(out)
        if new <= led.sent_known:
            led.emitted = new
        else:
            out = self._budget(out)
        self._last_out = out
        return out

    def _restart_intake(self) -> None:
        self._newest_seq = -1
        self._fresh = False

    def _start_after(self, seq: int) -> None:
        self._newest_seq = seq


class PlayoutReceiver(Receiver):
    """Playout buffer with a budget fallback (``playout D``; docs/theory.md §4.3).

    At tick ``j`` the receiver emits the sample with ``seq == j - D`` if it
    has arrived. Otherwise it falls back to the budget rule on the most
    recent *due* value (the highest seq ``<= j - D`` received so far; 0 if
    none). Every output, played or fallback, goes through the budget clamp,
    so the ledger always holds.

    The fallback uses the newest *due* value, not the newest arrived one. A
    packet that arrived early (seq > j - D) waits for its slot. Emitting it
    early would undo the constant delay D that the buffer exists to provide.
    A packet that arrives after its slot is discarded (stale), but it still
    becomes the fallback value if it is newer than the current one.

    Parameters
    ----------
    channels : int
        Number of channels.
    delay_ticks : int
        Playout delay ``D >= 0`` in ticks.
    max_pending : int
        Bound on buffered future packets (default 256). When the buffer is
        full, the packet with the highest seq is dropped and counted in
        ``overflow``.
    """

    policy = ReceiverPolicy.PLAYOUT

    def __init__(self, channels: int, delay_ticks: int = 2, max_pending: int = 256) -> None:
        super().__init__(channels)
        if isinstance(delay_ticks, bool) or not isinstance(delay_ticks, int) or delay_ticks < 0:
            raise ValueError(f"delay_ticks must be an integer >= 0, got {delay_ticks!r}")
        if isinstance(max_pending, bool) or not isinstance(max_pending, int) or max_pending <= 0:
            raise ValueError(f"max_pending must be a positive integer, got {max_pending!r}")
        self._delay = delay_ticks
        self._max_pending = max_pending
        self._buf: dict[int, tuple[float, ...]] = {}
        self._last_slot = -1  # nothing with seq <= this can still be played
        self._held: tuple[float, ...] | None = None
        self._held_seq = -1

    @property
    def delay_ticks(self) -> int:
        """Playout delay ``D`` in ticks."""
        return self._delay

    @property
    def pending(self) -> int:
        """Number of buffered packets waiting for their slot."""
        return len(self._buf)

    def _late(self, seq: int, values: tuple[float, ...]) -> None:
        """A packet that missed its slot: discard it, but keep it as fallback if newer."""
        self.stale += 1
        if seq > self._held_seq:
            self._held = values
            self._held_seq = seq

    def _accept(self, packet: WavePacket) -> None:
        seq = packet.seq
        if seq <= self._last_slot:
            self._late(seq, packet.values)
            return
        buf = self._buf
        if len(buf) >= self._max_pending:
            far = max(buf)
            self.overflow += 1
            if seq > far:
                return
            del buf[far]
        buf[seq] = packet.values

    def _emit(self, j: int) -> Sequence[float]:
        slot = j - self._delay
        buf = self._buf
        if slot > self._last_slot + 1 and buf:
            # ticks were skipped: samples due in (last_slot, slot) missed their slot
            for s in sorted(k for k in buf if k < slot):
                self._late(s, buf.pop(s))
        if slot > self._last_slot:
            self._last_slot = slot
        values = buf.pop(slot, None)
        if values is not None:
            self.used += 1
            self._held = values
            self._held_seq = slot
            return self._budget(values)
        self.empty_ticks += 1
        if self._held is None:
            return self._zeros
        return self._budget(self._held)

    def _restart_intake(self) -> None:
        self.stale += len(self._buf)  # the retired sender's buffered samples are never played
        self._buf.clear()
        self._held_seq = -1


class HoldLastReceiver(Receiver):
    """Hold-last-sample with no budget. **Not passive** (docs/theory.md §4.3).

    It re-emits the newest value every tick, so one sample's energy can be
    spent many times and ``ledger.margin`` goes negative. Use it only for
    the non-passive baseline and for tests that show the violation.
    """

    policy = ReceiverPolicy.HOLD_LAST

    def __init__(self, channels: int) -> None:
        super().__init__(channels)
        self._newest: tuple[float, ...] | None = None
        self._newest_seq = -1
        self._fresh = False

    def _accept(self, packet: WavePacket) -> None:
        if packet.seq <= self._newest_seq:
            self.stale += 1
            return
        if self._fresh:
            self.stale += 1
        self._newest = packet.values
        self._newest_seq = packet.seq
        self._fresh = True

    def _emit(self, j: int) -> Sequence[float]:
        w = self._newest
        if w is None:
            self.empty_ticks += 1
            return self._zeros
        if self._fresh:
            self._fresh = False
            self.used += 1
        else:
            self.empty_ticks += 1
        self.ledger.emitted += sample_energy(w)
        return w

    def _restart_intake(self) -> None:
        self._newest_seq = -1
        self._fresh = False

    def _start_after(self, seq: int) -> None:
        self._newest_seq = seq


_CLASSES: dict[ReceiverPolicy, type[Receiver]] = {
    ReceiverPolicy.ZERO: ZeroReceiver,
    ReceiverPolicy.BUDGET: BudgetReceiver,
    ReceiverPolicy.PLAYOUT: PlayoutReceiver,
    ReceiverPolicy.HOLD_LAST: HoldLastReceiver,
}


def make_receiver(policy: ReceiverPolicy | str, channels: int, playout_delay_ticks: int = 2) -> Receiver:
    """Build a receiver for a policy given by enum member or name.

    Parameters
    ----------
    policy : ReceiverPolicy or str
        ``"zero"``, ``"budget"``, ``"playout"`` or ``"hold_last"``. Names are
        case-insensitive.
    channels : int
        Number of channels.
    playout_delay_ticks : int
        ``D`` for the playout policy (ignored otherwise).

    Raises
    ------
    ValueError
        For an unknown policy name. The message lists the valid names.
    """
    if not isinstance(policy, ReceiverPolicy):
        try:
            policy = ReceiverPolicy(str(policy).strip().lower())
        except ValueError:
            valid = ", ".join(p.value for p in ReceiverPolicy)
            raise ValueError(f"unknown receiver policy {policy!r}; valid: {valid}") from None
    if policy is ReceiverPolicy.PLAYOUT:
        return PlayoutReceiver(channels, playout_delay_ticks)
    return _CLASSES[policy](channels)


def offer(rx: Receiver, packet: WavePacket, restarted: str, events: list[str]) -> None:
    """``rx.offer(packet)``, adding ``restarted`` (plus the new ledger segment) to ``events`` when
    the packet is the first of a new sender incarnation (not for the very first sender)."""
    before = rx.ledger.incarnation
    rx.offer(packet)
    if before is not None and rx.ledger.incarnation != before:
        led = rx.ledger
        events.append(f"{restarted}: new ledger segment, {led.segment_base:.6g} known before it")
