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
"""

from __future__ import annotations

import math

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
