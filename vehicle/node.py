"""The vehicle's per-tick logic, pure: one object that the simulator and the real-time process both drive.

A :class:`VehicleNode` owns the plant + backstepping loop (:class:`~wavehil.vehicle.quadrotor.QuadrotorLoop`,
strictly output passive from ū to v̄, with the wave transform (16)), the passive sampler and hold
(docs/theory.md §3), the downlink receiver, the link-loss failsafe, live mode switches, the energy
ledger of what it sent, validation of what it takes in and every counter.  It has no sockets, no
clocks and no threads: a harness calls, per network tick j (t_j = j·T_N),

1. :meth:`VehicleNode.sample` — the uplink frames to send: the sampled wave u_s(j) covering
   ((j−1)T_N, jT_N] (passive loop) or v̄(t_j) (naive loop), none for a block the failsafe flew;
2. :meth:`VehicleNode.receive` with the frames delivered since the last tick — the receiver emits one
   sample and the hold command for [t_j, t_{j+1}) is set (:attr:`VehicleNode.hold_input`);
3. :meth:`VehicleNode.step` N times (real time, one per h) or :meth:`VehicleNode.advance_block` once
   (virtual time) to integrate the plant over the block.

The virtual-time simulator runs the ground station between 1 and 2 (a zero-delay downlink sample
reaches the vehicle on the same tick); the real-time process calls :meth:`tick` (1 then 2).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from wavehil.shared.config import LoopConfig
from wavehil.shared.mavcodes import controller_name, receiver_name
from wavehil.shared.mavendpoint import MavEndpoint
from wavehil.shared.options import ControllerKind
from wavehil.shared.packets import RejectCounter, TickOutput, WaveCodec, WaveSender, decode_wave
from wavehil.shared.receivers import Receiver, ReceiverPolicy, make_receiver, offer
from wavehil.shared.samples import Direction
from wavehil.shared.sampling import PassiveHold, PassiveSampler, default_aa_filter
from wavehil.shared.waves import plant_gain

from .disturbances import WindField, air_from_config, noise_from_config
from .failsafe import FailsafeState, LinkLossFailsafe
from .params import VehicleConfig
from .quadrotor import CHANNELS, LoopMode, QuadrotorLoop

#: Tags of the frames a vehicle takes in: wave samples from the ground, and mode switches.
WAVE, MODE = "down", "mode"
# looked up once: an enum member's class attribute costs a lookup per call
_PASSIVE = ControllerKind.PASSIVE
_DOWN = Direction.DOWN
_NO_FAILSAFE = FailsafeState.NONE
#: |roll| or |pitch| beyond this is lost attitude (the real-time verdict; the simulator's limit is configurable).
TILT_LIMIT_RAD = 1.2


class VehicleNode:
    """The vehicle side of the loop, given its configuration, a wave codec and a MAVLink endpoint.

    ``codec`` encodes/decodes ``WavePacket`` (``encode(packet) -> bytes``,
    ``decode(data, vehicle_id=, direction=)`` raising ``RejectedFrame``); ``endpoint`` parses
    mode messages (``parse(bytes) -> messages``).  ``max_lead_ticks``: with a shared epoch no
    honest sender is ahead of our tick, so a sample more than this many ticks ahead is rejected
    as ``future_seq``; None accepts any.  ``incarnation``: stamped on every uplink frame (a
    process picks a new one per start, docs/theory.md §4.5).
    """

    def __init__(
        self,
        config: LoopConfig,
        codec: WaveCodec,
        endpoint: MavEndpoint | None = None,
        vehicle_id: int = 1,
        start: ArrayLike = (0.0, 0.0, 0.0, 0.0),
        vehicle: VehicleConfig | None = None,
        max_lead_ticks: int | None = None,
        incarnation: int = 0,
    ) -> None:
        self.config = config
        self.codec = codec
        self.endpoint = endpoint
        self.vehicle_id = vehicle_id
        self.max_lead_ticks = max_lead_ticks
        self.period_s = config.period_s
        self.ratio = config.ratio
        vehicle = vehicle if vehicle is not None else VehicleConfig(step_s=config.step_s)
        if config.anti_windup:  # docs/theory.md §2.6: conditional integration of ξ on every filter
            filters = tuple(
                tuple(dataclasses.replace(f, anti_windup=True) for f in chain) for chain in vehicle.resolved_filters()
            )
            vehicle = vehicle.replace(filters=filters)
        if abs(vehicle.step_s - config.step_s) > 1e-15:
            raise ValueError(f"vehicle step {vehicle.step_s} s differs from the loop's h={config.step_s} s")
        self.controller = config.controller
        self.policy = config.receiver
        self.epsilon = config.scattering_gain
        start_a = np.asarray(start, dtype=float)
        self.loop = QuadrotorLoop(
            vehicle, config.model, self._loop_mode(), self.epsilon, start_ned=start_a[:3], start_yaw=float(start_a[3])
        )
        self._aa = default_aa_filter(self.ratio) if config.anti_aliasing else None
        self.sampler = PassiveSampler(CHANNELS, config.step_s, self.ratio, self._aa)
        self.hold = PassiveHold(CHANNELS, self.period_s)
        self.rx = self._make_receiver()
        self.failsafe = LinkLossFailsafe(
            config.failsafe,
            self.period_s,
            config.failsafe_after_s,
            config.failsafe_window_s,
            gains=config.gains,
            engage_fraction=config.failsafe_engage_fraction,
            recover_fraction=config.failsafe_recover_fraction,
        )
        self.block_in_failsafe = False
        self.rejects = RejectCounter()
        self.sender = WaveSender(codec, vehicle_id, Direction.UP, self.period_s, self.rejects, incarnation)
        self.fast = np.zeros((self.ratio, CHANNELS))  # u_p over the current block, for the sampler
        self.hold_input = np.zeros(CHANNELS)
        self.port_energy = 0.0  # ∫|u_p|² dt so far, what the plant port produced (shared/monitors.py)
        self.ticks = 0
        self.ground_seen = False
        self.frozen = False
        self._silence_warning_tick = int(round(3.0 / self.period_s))
        self._outputs: tuple[np.ndarray, np.ndarray, float, np.ndarray] | None = None
        self._outputs_key: tuple[int, LoopMode, float] | None = None
        self.air: WindField | None = None  # the air the plant flies in (set_air); None: the report's plant
        self._air_drag = 0.0
        self._air_next = 0  # the next tick the wind field produces
        air = air_from_config(config.wind, config.gusts, config.turbulence, config.turbulence_seed, self.period_s)
        if air is not None:
            self.set_air(air, config.drag_ns_m)
        # the controller reads the state through the sensors (docs/theory.md §7.3); exact: the report's loop
        self.loop.set_sensor_noise(noise_from_config(config.sensor_noise, config.sensor_noise_seed))

    # ------------------------------------------------------------------ outputs
    def outputs(self) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
        """(v̄, ū, V, rotor commands) of the loop now (:meth:`QuadrotorLoop.outputs`), evaluated once per state.

        The plant's outputs change only when it integrates, or when its mode or ε is switched, so
        they are kept until one of these happens (the loop's step count, mode and ε are the key; the
        node drops them whenever it integrates).  The arrays are shared: read them, do not write.
        """
        loop = self.loop
        key = (loop.steps, loop.mode, loop.epsilon)
        if self._outputs is None or key != self._outputs_key:
            self._outputs = loop.outputs()
            self._outputs_key = key
        return self._outputs

    @property
    def lemma1_margin(self) -> float:
        """M(t) = ∫(v̄ᵀū − ε_b v̄ᵀv̄) dt − (V(t) − V(0)) now (:attr:`QuadrotorLoop.lemma1_margin`, from :meth:`outputs`)."""
        loop = self.loop
        return loop.supply_integral - (self.outputs()[2] - loop.storage0)

    # ------------------------------------------------------------------ modes
    @property
    def passive(self) -> bool:
        return self.controller is _PASSIVE

    def _loop_mode(self) -> LoopMode:
        return LoopMode.PASSIVE if self.passive else LoopMode.NAIVE

    def _make_receiver(self) -> Receiver:
        if not self.passive:  # the baseline's signals are booked apart from the wave ledger
            return make_receiver(ReceiverPolicy.HOLD_LAST, CHANNELS, self.config.playout_ticks).book_apart()
        return make_receiver(self.policy, CHANNELS, self.config.playout_ticks)

    def apply_mode(self, msg: Any, events: list[str]) -> None:
        """A WAVEHIL_MODE message: switch controller, receiver and/or ε live (255 / NaN: unchanged)."""
        # msg: a pymavlink message object (untyped: its fields are attributes generated from the dialect)
        if msg.vehicle_id != self.vehicle_id:
            self.rejects.add("wrong_vehicle")
            return
        changed: list[str] = []
        if msg.controller != 255:
            self.controller = ControllerKind(controller_name(msg.controller))
            self.loop.mode = self._loop_mode()
            changed.append(self.controller.value)
        if msg.receiver != 255:
            self.policy = ReceiverPolicy(receiver_name(msg.receiver))
            changed.append(self.policy.value)
        if msg.epsilon == msg.epsilon and msg.epsilon > 0:
            self.epsilon = float(msg.epsilon)
            self.loop.epsilon = self.epsilon
            changed.append(f"ε={self.epsilon:g}")
        if changed:
            self.rx = self._make_receiver().inherit(
                self.rx, apart=not self.passive
            )  # one ledger: nothing credited twice
            events.append(f"vehicle: mode {' '.join(changed)}")

    # ------------------------------------------------------------------ per tick
    def sample(self, j: int, t: float) -> list[bytes]:
        """Step 1 of tick j: the uplink frames (none for a block flown by the failsafe: its wave is not the loop's)."""
        if self.block_in_failsafe:
            return []
        passive = self.controller is _PASSIVE
        if passive:
            if j < 1:
                return []
            values = self.sampler.sample_finite_block(self.fast)
            if values is None:  # the plant went non-finite during the block
                self.rejects.add("non_finite_outgoing")
                return []
        else:
            values = self.outputs()[0]
        frame = self.sender.frame(j, t, values, passive=passive)
        return [] if frame is None else [frame]

    def receive(self, j: int, t: float, delivered: Iterable[tuple[str, bytes]]) -> TickOutput:
        """Steps 2–3 of tick j: take what was delivered, set the hold for [t_j, t_{j+1})."""
        out = TickOutput()
        fresh, live = 0, False
        for tag, payload in delivered:
            if tag == WAVE:
                packet = decode_wave(self.codec, payload, self.vehicle_id, _DOWN, j, self.max_lead_ticks, self.rejects)
                if packet is None:
                    continue
                offer(self.rx, packet, "vehicle: ground station restarted", out.events)
                out.accepted.append(packet.seq)
                self.ground_seen = True
                fresh += 1
                live = live or any(packet.values)  # all zero (±0.0) wave: a paused ground station
            elif tag == MODE and self.endpoint is not None:
                for msg in self.endpoint.parse(payload):
                    if msg.get_type() == "WAVEHIL_MODE":
                        self.apply_mode(msg, out.events)
                    else:
                        self.rejects.add("foreign_message")
            else:
                self.rejects.add("foreign_message")
        received = self.rx.tick_values(j)  # tick(j)'s values as Python floats, what the hold sums
        self._failsafe_block(fresh, live, received, out.events)
        if self.air is not None:
            self._apply_air(j)
        self.ticks += 1
        if not self.ground_seen and j == self._silence_warning_tick:
            out.events.append("vehicle: no downlink from a ground station after 3 s (holding position)")
        return out

    def _failsafe_block(self, fresh: int, live: bool, received: list[float], events: list[str]) -> None:
        """Set the hold for the next block: the wave loop's, or the failsafe's (docs/theory.md §7).

        Rejoining (passive loop), the failsafe still chooses ū but the plant runs in the wave
        loop with the wave v_p that makes its port apply that ū at t_j, ū = √(2ε)v_p − εv̄ (16),
        so the uplink carries the port's own waves and the ground station restarts from them.
        """
        loop = self.loop
        fs = self.failsafe
        passive = self.controller is _PASSIVE
        was_active = fs.state is not _NO_FAILSAFE  # fs.active, fs.rejoining: the attributes they read
        was_rejoining = fs.rejoin_ticks >= 0
        # ū of the wave loop, remembered at each live period for a bumpless engagement
        command = self.outputs()[1] if live and not was_active else None
        # the failsafe knows the pose as the controller reads it (with sensor noise, not the true one)
        sensed = loop.z if loop.sensor_noise is None else loop.measured_state()
        state = fs.tick(fresh, sensed[0:3], sensed[8], command, live if passive else None)
        if state is not _NO_FAILSAFE:  # fs.tick returns fs.state
            if not was_active:
                loop.mode = LoopMode.NAIVE
                events.append(f"vehicle: FAILSAFE {state.name}: no downlink for {fs.link_silence_s():.1f} s")
            vbar = self.outputs()[0]
            ubar = fs.command(vbar, sensed[0:3])
            if fs.rejoining:
                if not was_rejoining:
                    loop.mode = LoopMode.PASSIVE
                    self.sampler.reset()
                    events.append("vehicle: downlink back, rejoining the wave loop")
                self.hold_input[:] = (ubar + self.epsilon * vbar) / plant_gain(self.epsilon)
            else:
                if was_rejoining:
                    loop.mode = LoopMode.NAIVE
                    events.append("vehicle: no answer from the ground station, failsafe continues")
                self.hold_input[:] = ubar
            self.block_in_failsafe = not fs.rejoining
        else:
            if was_active:
                loop.mode = self._loop_mode()
                if not was_rejoining:
                    self.sampler.reset()
                events.append("vehicle: downlink back, wave loop resumed")
            if passive:
                self.hold.hold_floats(received, self.hold_input)
            else:
                self.hold_input[:] = [-x for x in received]  # −v, each sign flipped (exact)
            self.block_in_failsafe = False

    def tick(self, j: int, t: float, delivered: Iterable[tuple[str, bytes]]) -> TickOutput:
        """One whole network tick as the real-time process runs it: :meth:`sample`, then :meth:`receive`."""
        frames = self.sample(j, t)
        out = self.receive(j, t, delivered)
        out.frames = frames
        return out

    # ------------------------------------------------------------------ plant
    def set_air(self, air: WindField | None, drag_ns_m: float) -> None:
        """Fly in ``air`` (steady wind, gusts, turbulence at the network period, docs/theory.md §7.2)
        through a linear drag ``drag_ns_m`` [N·s/m]; None: calm air and the report's drag-free plant."""
        if air is not None and abs(air.dt - self.period_s) > 1e-12:
            raise ValueError(f"the wind field's step {air.dt} s must be the network period {self.period_s} s")
        self.air = air
        self._air_drag = float(drag_ns_m) if air is not None else 0.0
        self._air_next = 0
        if air is None:
            self.loop.set_wind(0.0, (0.0, 0.0, 0.0))

    def _apply_air(self, j: int) -> None:
        """The air over [t_j, t_{j+1}): the field's sample at t_j, held for the block (skipped ticks
        advance the field, so the same tick always meets the same air)."""
        assert self.air is not None
        if j < self._air_next:
            return
        samples = self.air.next(j - self._air_next + 1)
        self._air_next = j + 1
        self.loop.set_wind(self._air_drag, samples[-1])

    def step(self, idx: int) -> str | None:
        """Integrate one vehicle step h with the held command, as step ``idx`` (0..N−1) of the block.

        Once the state is non-finite or a g_(j,i) lost rank the plant is frozen; the first frozen
        step returns the event text, later ones None.
        """
        loop = self.loop
        if not (loop.nonfinite or loop.singular):
            self._outputs = None
            _, energy = loop.advance(self.hold_input, 1, self.fast[idx : idx + 1])
            self.port_energy += energy
            return None
        if not self.frozen:
            self.frozen = True
            return f"vehicle: {self.verdict()}, plant frozen"
        return None

    def advance_block(self) -> float:
        """Integrate the whole block [t_j, t_{j+1}) (N steps); returns ∫|u_p|² dt over it."""
        energy: float  # QuadrotorLoop.advance is not annotated yet
        self._outputs = None
        _, energy = self.loop.advance(self.hold_input, self.ratio, self.fast)
        self.port_energy += energy
        return energy

    def warm_up(self) -> None:
        """Load (on a first run: compile) every kernel of a tick now rather than after t = 0.

        Zero plant steps and an output evaluation change nothing; the sampler and hold kernels run
        on throwaway copies.  A kernel first compiled in flight stalls the loop for seconds.
        """
        self._outputs = None  # the loop took the hold input
        self.loop.advance(self.hold_input, 0, self.fast[0:0])
        self.loop.outputs()
        sampler = PassiveSampler(CHANNELS, self.config.step_s, self.ratio, self._aa)
        PassiveHold(CHANNELS, self.period_s).hold(sampler.sample_block(np.zeros((self.ratio, CHANNELS))))

    # ------------------------------------------------------------------ state
    def verdict(self) -> str:
        loop = self.loop
        if loop.nonfinite:
            return "nan"
        if loop.singular:
            return "singular"
        if abs(loop.z[6]) > TILT_LIMIT_RAD or abs(loop.z[7]) > TILT_LIMIT_RAD:
            return "tilt"
        return "ok"

    @property
    def down_emitted_energy(self) -> float:
        """Energy the downlink receivers emitted so far (one ledger, kept across live switches)."""
        return self.rx.wave_ledger.emitted

    @property
    def sent_energy(self) -> float:
        """E_s: the cumulative energy of the samples sent."""
        return self.sender.sent_energy

    @property
    def sent(self) -> int:
        """Samples sent."""
        return self.sender.sent

    def failsafe_summary(self) -> dict[str, int | str]:
        fs = self.failsafe
        return {
            "action": fs.action.value,
            "activations": fs.activations,
            "recoveries": fs.recoveries,
            "state_at_exit": fs.state.name.lower(),
        }
