"""The vehicle's monitors: its half of the energy chain, Lemma 1 over windows and rotor saturation.

:class:`VehicleMonitors` reads a :class:`~wavehil.vehicle.node.VehicleNode` once per network tick,
after :meth:`~wavehil.vehicle.node.VehicleNode.receive` and before the block is integrated, and
books what changed into the checks of :mod:`wavehil.shared.monitors` (docs/theory.md §4.6):

uplink, the sampler chain of docs/theory.md §3.4, for the ticks the passive loop runs
    ``fast ≤ port``: Σu(i)² against the plant port's ∫|u_p|² dt (the IPES step, per block);
    ``filtered ≤ fast``: Σu_f² against Σu(i)² (the filter H_aa from rest: every prefix);
    ``sampled ≤ filtered``: Σu_s² against Σu_f² (the downsampler, per block);
    ``sent ≤ sampled``: the sender's E_s against Σu_s² (per block).
downlink
    ``emitted ≤ known``: what the receivers emitted, across live switches, against the largest
    E_s any packet announced (every prefix);
    ``received ≤ emitted``: what the hold took in against what the receivers emitted;
    ``held ≤ received``: the hold's ∫|v_p|² dt against Σv_c² (lossless, per block).

A harness that also sees the other node (the simulator) adds the cross checks of its receivers
against the far sender itself.

Two ways to feed them, with the same verdicts, first violations and final state, bit for bit:
:meth:`VehicleMonitors.observe` books one tick now (the real-time vehicle); :meth:`VehicleMonitors.record`
only keeps the tick's readings and :meth:`VehicleMonitors.flush` books every kept tick at once in
compiled code (:mod:`wavehil.shared.monitor_kernels`; the virtual-time simulator, which needs the
verdicts only at the end of the run).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from wavehil.shared.monitor_kernels import energy_add_many, lemma1_add_many
from wavehil.shared.monitors import (
    EnergyInequality,
    Increments,
    Lemma1Window,
    ReceiverLedger,
    SaturationClock,
    window_ticks,
)

from .node import VehicleNode

#: Default length of the sliding windows, in seconds.
DEFAULT_WINDOW_S = 1.0


#: one tick's readings (VehicleMonitors.record): t, the port's, fast, filtered, sampled and sent energies,
#: the downlink's emitted and known E_s, the hold's received and held energies, the Lemma 1 margin and
#: supply integral; the sampler's blocks, the clipped steps; the node's and its receiver's passivity
_Reading = tuple[
    float, float, float, float, float, float, float, float, float, float, float, float, int, int, bool, bool
]


@dataclass(frozen=True)
class FlushResult:
    """What :meth:`VehicleMonitors.flush` booked: per tick kept, in order, the values a per-tick harness
    reads after :meth:`~VehicleMonitors.observe` (for its record), and the failure events."""

    t: NDArray[np.float64]
    saturated_s: NDArray[np.float64]  # saturation.seconds
    lemma1_window_increment: NDArray[np.float64]  # lemma1.last_window_increment
    up_sampled_energy: NDArray[np.float64]  # up["sampled<=filtered"].demand
    events: list[tuple[int, str]]  # (index of the tick, text), in the order observe would return them


def increments(
    inc: Increments, values: NDArray[np.float64], reset: NDArray[np.bool_] | None = None
) -> NDArray[np.float64]:
    """:meth:`Increments.delta` of each value in turn (same arithmetic), leaving ``inc`` as the last call would."""
    if values.size == 0:
        return values
    previous = np.empty_like(values)
    previous[0] = inc.last
    previous[1:] = values[:-1]
    grew = values < previous
    if reset is not None:
        grew |= reset
    inc.last = float(values[-1])
    return np.where(grew, values, values - previous)


class VehicleMonitors:
    """Per-tick monitors of one vehicle node (see the module docstring).

    Parameters
    ----------
    node : VehicleNode
        The node to read.
    window_s : float
        Length of the sliding windows in seconds (rounded to whole network periods).
    """

    def __init__(self, node: VehicleNode, window_s: float = DEFAULT_WINDOW_S) -> None:
        self.node = node
        self.window_ticks = window_ticks(window_s, node.period_s)
        self.window_s = self.window_ticks * node.period_s
        k = self.window_ticks
        self._rx = ReceiverLedger("down: receiver emitted <= known E_s")
        self.up = {
            "fast<=port": EnergyInequality("up: fast samples Σu(i)² <= plant port ∫|u_p|²dt", k),
            "filtered<=fast": EnergyInequality("up: filtered Σu_f² <= fast Σu(i)²", k, windowed=False),
            "sampled<=filtered": EnergyInequality("up: sampled Σu_s² <= filtered Σu_f²", k),
            "sent<=sampled": EnergyInequality("up: sender E_s <= sampled Σu_s²", k),
        }
        self.down = {
            "emitted<=known": self._rx.check,
            "received<=emitted": EnergyInequality("down: hold received Σv_c² <= receiver emitted", k, windowed=False),
            "held<=received": EnergyInequality("down: hold ∫|v_p|²dt <= received Σv_c²", k),
        }
        self.lemma1 = Lemma1Window(self.window_s)
        self.saturation = SaturationClock()
        self._port, self._fast, self._filt, self._samp, self._sent = (Increments() for _ in range(5))
        self._emitted, self._recv, self._held = (Increments() for _ in range(3))
        self._blocks = 0
        self._was_passive = node.passive
        self._saturated_steps = 0
        self._reported: set[str] = set()
        self._pending: list[_Reading] = []  # readings kept by record, booked by flush

    def record(self, t: float, margin: float | None = None, supply: float | None = None) -> None:
        """Keep tick t's readings for :meth:`flush` (what :meth:`observe` reads, read now); ``supply``: the
        loop's supply integral ∫(v̄ᵀū − ε_b v̄ᵀv̄) dt now, if the caller has just read it."""
        node = self.node
        sampler = node.sampler
        loop = node.loop
        rx = node.rx
        ledger = rx.wave_ledger
        hold = node.hold
        if loop.nonfinite:
            margin = math.nan
        elif margin is None:
            margin = node.lemma1_margin
        self._pending.append(
            (
                t,
                node.port_energy,
                sampler.fast_energy,
                sampler.filtered_energy,
                sampler.sent_energy,
                node.sender.sent_energy,
                ledger.emitted,
                ledger.sent_known,
                hold.received_energy,
                hold.held_energy,
                margin,
                loop.supply_integral if supply is None else supply,
                sampler.blocks,
                loop.saturated_steps,
                node.passive,
                rx.passive,
            )
        )

    @property
    def pending(self) -> int:
        """Ticks kept by :meth:`record` and not booked yet."""
        return len(self._pending)

    def flush(self) -> FlushResult:
        """Book every tick kept by :meth:`record`, in order, as :meth:`observe` would have booked each."""
        rows, self._pending = self._pending, []
        n = len(rows)
        cols = list(zip(*rows, strict=True)) if rows else [()] * 16
        f = [np.array(c, dtype=np.float64) for c in cols[:10]]
        t, port_e, fast_e, filt_e, samp_e, sent_e, emitted_e, known_e, recv_e, held_e = f
        blocks = np.array(cols[12], dtype=np.int64)
        node_passive = np.array(cols[14], dtype=np.bool_)
        rx_passive = np.array(cols[15], dtype=np.bool_)
        ok = np.ones(n, dtype=np.bool_)
        # per check: the index of its first failed tick in this flush (failed before it: -1, never: n)
        first_bad = {name: (-1 if not c.holds else n) for name, c in self.checks().items()}

        def book(name: str, idx: NDArray[np.intp], good: NDArray[np.bool_]) -> None:
            ok[idx] &= good
            bad = np.flatnonzero(~good)
            if bad.size and first_bad[name] == n:
                first_bad[name] = int(idx[bad[0]])

        up_sampled = np.empty(n)
        if n:
            previous_blocks = np.concatenate(([self._blocks], blocks[:-1]))
            reset = blocks < previous_blocks
            self._blocks = int(blocks[-1])
            port = increments(self._port, port_e)
            fast = increments(self._fast, fast_e, reset)
            filtered = increments(self._filt, filt_e, reset)
            sampled = increments(self._samp, samp_e, reset)
            sent = increments(self._sent, sent_e)
            was = np.concatenate(([self._was_passive], node_passive[:-1]))
            passive = was & node_passive
            self._was_passive = bool(node_passive[-1])
            demand0 = self.up["sampled<=filtered"].demand
            idx = np.flatnonzero(passive)
            tp = t[idx]
            for name, supply, demand in (
                ("fast<=port", port, fast),
                ("filtered<=fast", fast, filtered),
                ("sampled<=filtered", filtered, sampled),
                ("sent<=sampled", sampled, sent),
            ):
                good, after = energy_add_many(self.up[name], tp, supply[idx], demand[idx])
                book(f"up {name}", idx, good)
                if name == "sampled<=filtered":
                    # the demand as it stands after each tick: unchanged on the ticks not booked
                    filled = np.full(n, np.nan)
                    filled[idx] = after
                    up_sampled = _carry_forward(filled, demand0)
            # down: the receivers' ledger across switches (its largest E_s known; fmax keeps it over a NaN,
            # as `known > largest` does), then the hold
            ledger = self._rx
            known_max = np.fmax.accumulate(np.concatenate(([ledger._known_max], known_e)))[1:]
            ledger._known_max = float(known_max[-1])
            supply_rx = increments(ledger._known, known_max)
            demand_rx = increments(ledger._emitted, emitted_e)
            emitted = increments(self._emitted, emitted_e)
            received = increments(self._recv, recv_e)
            held = increments(self._held, held_e)
            idx = np.flatnonzero(rx_passive)
            tp = t[idx]
            good, _ = energy_add_many(ledger.check, tp, supply_rx[idx], demand_rx[idx])
            book("down emitted<=known", idx, good)
            good, _ = energy_add_many(self.down["received<=emitted"], tp, emitted[idx], received[idx])
            book("down received<=emitted", idx, good)
            good, _ = energy_add_many(self.down["held<=received"], tp, received[idx], held[idx])
            book("down held<=received", idx, good)
        # rotor saturation and Lemma 1: tick by tick, as observe books them
        step_s = self.node.loop.config.step_s
        totals = list(cols[13])
        last = self._saturated_steps
        clipped = [b > a for a, b in zip([last, *totals][:-1], totals, strict=True)]
        saturated_s = np.array(self.saturation.add_steps_many(totals, last, step_s), dtype=np.float64)
        self._saturated_steps = totals[-1] if n else last
        good, increment = lemma1_add_many(self.lemma1, list(cols[0]), list(cols[10]), list(cols[11]), clipped)
        book("lemma1", np.arange(n), good)
        # observe's events: at each failed tick, every check failed by then and not reported yet
        events: list[tuple[int, str]] = []
        for k in np.flatnonzero(~ok).tolist():
            for name, at in first_bad.items():
                if at <= k and name not in self._reported:
                    self._reported.add(name)
                    events.append((k, f"vehicle: MONITOR {name} failed at t={float(t[k]):.2f} s"))
        return FlushResult(t, saturated_s, increment, up_sampled, events)

    def observe(self, t: float, margin: float | None = None) -> list[str]:
        """Book tick t's changes; returns an event text for each check that failed for the first time.

        ``margin``: the Lemma 1 margin at t if the caller has just evaluated the plant's outputs
        (the simulator does, for its record); None: read from the node."""
        node = self.node
        sampler = node.sampler
        reset = sampler.blocks < self._blocks
        self._blocks = sampler.blocks
        port = self._port.delta(node.port_energy)
        fast = self._fast.delta(sampler.fast_energy, reset)
        filtered = self._filt.delta(sampler.filtered_energy, reset)
        sampled = self._samp.delta(sampler.sent_energy, reset)
        sent = self._sent.delta(node.sent_energy)
        # tick t's sample ran in the mode set at the last tick: the naive loop sends v̄ itself, no chain
        passive, self._was_passive = self._was_passive and node.passive, node.passive
        ok = True
        if passive:
            up = self.up
            ok = up["fast<=port"].add(t, port, fast)
            ok &= up["filtered<=fast"].add(t, fast, filtered)
            ok &= up["sampled<=filtered"].add(t, filtered, sampled)
            ok &= up["sent<=sampled"].add(t, sampled, sent)
        down = self.down
        rx_passive = node.rx.passive  # a hold_last receiver (the naive loop) keeps no ledger
        ok &= self._rx.observe(t, node.down_emitted_energy, node.rx.wave_ledger.sent_known, rx_passive)
        emitted = self._emitted.delta(node.down_emitted_energy)
        received = self._recv.delta(node.hold.received_energy)
        held = self._held.delta(node.hold.held_energy)
        if rx_passive:
            ok &= down["received<=emitted"].add(t, emitted, received)
            ok &= down["held<=received"].add(t, received, held)
        loop = node.loop
        clipped = loop.saturated_steps - self._saturated_steps
        self._saturated_steps = loop.saturated_steps
        self.saturation.add_steps(clipped, loop.config.step_s)
        if loop.nonfinite:
            margin = math.nan
        elif margin is None:
            margin = node.lemma1_margin
        ok &= self.lemma1.add(t, margin, loop.supply_integral, saturated=clipped > 0)
        return self._new_failures(t) if not ok else []

    def _new_failures(self, t: float) -> list[str]:
        texts = []
        for name, check in self.checks().items():
            if not check.holds and name not in self._reported:
                self._reported.add(name)
                texts.append(f"vehicle: MONITOR {name} failed at t={t:.2f} s")
        return texts

    def checks(self) -> dict[str, EnergyInequality | Lemma1Window]:
        out: dict[str, EnergyInequality | Lemma1Window] = {f"up {k}": c for k, c in self.up.items()}
        out.update({f"down {k}": c for k, c in self.down.items()})
        out["lemma1"] = self.lemma1
        return out

    @property
    def chain_holds(self) -> bool:
        """Every energy check of this vehicle held on every tick."""
        return all(c.holds for c in (*self.up.values(), *self.down.values()))

    def summary(self) -> dict[str, object]:
        """The monitors' section of a run summary (JSON-able)."""
        return {
            "window_s": self.window_s,
            "up": {k: c.as_dict() for k, c in self.up.items()},
            "down": {k: c.as_dict() for k, c in self.down.items()},
            "lemma1": self.lemma1.as_dict(),
            "rotor_saturated_s": self.saturation.seconds,
            "rotor_saturation_episodes": self.saturation.episodes,
        }


def _carry_forward(values: NDArray[np.float64], first: float) -> NDArray[np.float64]:
    """Each NaN replaced by the last value before it (``first`` before the first value)."""
    n = values.shape[0]
    # the index of the last value at or before each k (-1: none yet), then that value, exactly
    at = np.maximum.accumulate(np.where(np.isnan(values), -1, np.arange(n)))
    return np.where(at >= 0, values[np.maximum(at, 0)], first)
