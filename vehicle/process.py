"""``wavehil vehicle``: the real-time vehicle process.

A 1/h loop (1 kHz by default) paced on the monotonic clock around the same
pure objects the virtual-time simulator uses: :class:`~wavehil.vehicle.quadrotor.QuadrotorLoop`
(plant + backstepping + wave transform (16)), the passive sampler and hold and a
receiver.  Every T_N it publishes the sampled wave u_s(j) (passive) or v̄(t_j)
(naive) on ``wave/up/raw``, drains what the shim delivered on ``wave/down/delivered``
and sets the hold for the next period.  Telemetry (HEARTBEAT, ATTITUDE,
LOCAL_POSITION_NED, WAVEHIL_LOOP_STATUS) goes out every telemetry period.

Lateness of every step against its deadline is recorded; after a stall longer
than ``max_catchup`` steps (e.g. SIGSTOP) the plant is frozen for the missed time
and the loop resynchronises to the wall clock (counted as ``skipped_steps``), so
the network ticks stay aligned with the other processes.
"""

from __future__ import annotations

import math

import numpy as np

from wavehil.shared.options import ControllerKind
from wavehil.shared.samples import Direction, WavePacket, sample_energy
from wavehil.shared.packets import RejectCounter
from wavehil.shared.receivers import ReceiverPolicy, make_receiver
from wavehil.shared.runtime import Clock, DeliveryLog, LatencyStats, StopFlag, accept_wave, add_process_flags, log, serve
from wavehil.shared.sampling import PassiveHold, PassiveSampler, default_aa_filter
from wavehil.shared.transport import Node

from wavehil.shared.lag import LagGains

from .failsafe import LinkLossFailsafe
from .params import VehicleConfig
from wavehil.shared.options import ModelVariant

from .quadrotor import CHANNELS, LoopMode, QuadrotorLoop

MAV_TYPE_QUADROTOR = 2
MAV_AUTOPILOT_GENERIC = 0


class VehicleProcess:
    """State and per-tick logic of the vehicle (I/O through ``node``)."""

    def __init__(self, node: Node, args, clock: Clock):
        from wavehil.shared.signing import process_signing

        self.node = node
        self.keys = node.keys
        self.clock = clock
        self.vid = self.keys.vehicle_id
        self.step_s = args.step_ms / 1000.0
        self.period_s = args.period_ms / 1000.0
        ratio = self.period_s / self.step_s
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(f"T_N={self.period_s} s must be a whole multiple of h={self.step_s} s")
        self.ratio = int(round(ratio))
        self.tel_every = max(1, int(round(1.0 / (args.telemetry_hz * self.period_s))))
        self.controller = ControllerKind(args.controller)
        self.policy = ReceiverPolicy(args.receiver)
        self.playout = args.playout_ticks
        self.epsilon = args.epsilon if args.epsilon is not None else args.kp + args.ki
        self.model = ModelVariant(args.model)
        self.loop = QuadrotorLoop(VehicleConfig(step_s=self.step_s), self.model, self._loop_mode(),
                                  self.epsilon)
        self.sampler = PassiveSampler(CHANNELS, self.step_s, self.ratio, default_aa_filter(self.ratio))
        self.hold = PassiveHold(CHANNELS, self.period_s)
        self.rx = self._make_receiver()
        signing = process_signing(args)  # MAVLink 2 signing of every frame sent, checked on every frame taken
        self.codec = signing.wave_codec("vehicle", CHANNELS, system_id=self.vid, component_id=1)
        self.ep = signing.endpoint("vehicle", system_id=self.vid, component_id=1)
        self.signed = signing.enabled
        self.pub_up = node.publisher(self.keys.wave("up", "raw"))
        self.pub_tel = node.publisher(self.keys.telemetry, realtime=False)
        self.pub_evt = node.publisher(self.keys.events, realtime=False)
        node.subscribe(self.keys.wave("down", "delivered"), "down")
        node.subscribe(self.keys.mode, "mode")
        node.watch_presence()
        self.failsafe = LinkLossFailsafe(args.failsafe, self.period_s, args.failsafe_after_s,
                                         gains=LagGains(kp=args.kp, ki=args.ki))
        self.block_in_failsafe = False
        self.rejects = RejectCounter()
        self.deliveries = DeliveryLog(getattr(args, "deliveries_file", None))
        self.shared_epoch = bool(args.wait_start or args.epoch is not None)
        self.max_lead_ticks = int(round(2.0 / self.period_s))  # 2 s of clock disagreement tolerated
        self.sent_energy = 0.0
        self.emitted_offset = 0.0   # ledger of receivers replaced by a live mode switch
        self.fast = np.zeros((self.ratio, CHANNELS))
        self.hold_input = np.zeros(CHANNELS)
        self.loop.advance(self.hold_input, 0, self.fast[0:0])  # load the compiled kernels now, not at t = 0
        self.late = LatencyStats()
        self.skipped_steps = 0
        self.frozen = False
        self.ticks = 0
        self.sent = 0
        self.ground_seen = False
        self.last_heartbeat = -1.0

    # ------------------------------------------------------------------ modes
    def _loop_mode(self) -> LoopMode:
        return LoopMode.PASSIVE if self.controller is ControllerKind.PASSIVE else LoopMode.NAIVE

    def _make_receiver(self):
        policy = self.policy if self.controller is ControllerKind.PASSIVE else ReceiverPolicy.HOLD_LAST
        return make_receiver(policy, CHANNELS, self.playout)

    def apply_mode(self, msg) -> None:
        from wavehil.shared.mavcodec import controller_name, receiver_name

        if msg.vehicle_id != self.vid:
            self.rejects.add("wrong_vehicle")
            return
        changed = []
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
            self.emitted_offset += self.rx.ledger.emitted
            self.rx = self._make_receiver()
            self.event(f"vehicle: mode {' '.join(changed)}")

    def started(self, priority: str) -> None:
        self.event(f"vehicle {self.vid}: {self.controller.value}/{self.rx.policy.value} "
                   f"h={self.step_s * 1e3:g}ms T_N={self.period_s * 1e3:g}ms {priority}")

    def event(self, text: str) -> None:
        log("vehicle", text)
        self.pub_evt.put(self.ep.statustext(6, text[:50]))

    # ------------------------------------------------------------------ per tick
    def tick(self, j: int, t: float) -> None:
        passive = self.controller is ControllerKind.PASSIVE
        # 1. uplink sample (none for a block flown by the failsafe: its wave is not the loop's)
        if self.block_in_failsafe:
            pass
        elif passive:
            if j >= 1:
                self._send(j, t, self.sampler.sample_block(self.fast))
        else:
            vbar, _, _, _ = self.loop.outputs()
            self._send(j, t, vbar)
        # 2. what the shim delivered
        fresh = False
        for item in self.node.drain():
            if item.tag == "down":
                packet = accept_wave(self.codec, item.payload, self.vid, Direction.DOWN, j,
                                     self.max_lead_ticks if self.shared_epoch else None, self.rejects)
                if packet is None:
                    continue
                self.rx.offer(packet)
                self.deliveries.add(packet.seq, j)
                self.ground_seen = True
                fresh = True
            elif item.tag == "mode":
                for msg in self.ep.parse(item.payload):
                    if msg.get_type() == "WAVEHIL_MODE":
                        self.apply_mode(msg)
                    else:
                        self.rejects.add("foreign_message")
        # 3. hold for [t_j, t_j+1)
        received = self.rx.tick(j)
        was_active = self.failsafe.active
        state = self.failsafe.tick(fresh, self.loop.z[0:3], self.loop.z[8])
        if self.failsafe.active:
            if not was_active:
                self.loop.mode = LoopMode.NAIVE
                self.event(f"vehicle: FAILSAFE {state.name}: no downlink for {self.failsafe.link_silence_s():.1f} s")
            vbar, _, _, _ = self.loop.outputs()
            self.hold_input[:] = self.failsafe.command(vbar, self.loop.z[0:3])
        else:
            if was_active:
                self.loop.mode = self._loop_mode()
                self.sampler.reset()
                self.event("vehicle: downlink back, wave loop resumed")
            if self.controller is ControllerKind.PASSIVE:
                self.hold_input[:] = self.hold.hold(received)
            else:
                self.hold_input[:] = -received
        self.block_in_failsafe = self.failsafe.active
        self.ticks += 1
        if j % self.tel_every == 0:
            self.telemetry(t)
        if not self.ground_seen and j == int(round(3.0 / self.period_s)):
            self.event("vehicle: no downlink from a ground station after 3 s (holding position)")

    def _send(self, j: int, t: float, values) -> None:
        values = tuple(float(x) for x in values)
        if not all(math.isfinite(x) for x in values):
            self.rejects.add("non_finite_outgoing")
            return
        self.sent_energy += sample_energy(values)
        packet = WavePacket(self.vid, Direction.UP, j, int(t * 1e6), values, self.sent_energy,
                            int(round(self.period_s * 1e6)))
        self.pub_up.put(self.codec.encode(packet))
        self.sent += 1

    def verdict(self) -> str:
        loop = self.loop
        if loop.nonfinite:
            return "nan"
        if loop.singular:
            return "singular"
        if abs(loop.z[6]) > 1.2 or abs(loop.z[7]) > 1.2:
            return "tilt"
        return "ok"

    def telemetry(self, t: float) -> None:
        from wavehil.shared.mavcodec import controller_code, model_code, receiver_code, verdict_code

        loop = self.loop
        z = loop.z
        ms = int(max(t, 0.0) * 1000) & 0xFFFFFFFF
        ep = self.ep
        pub = self.pub_tel
        if t - self.last_heartbeat >= 1.0 or self.last_heartbeat < 0:
            self.last_heartbeat = t
            pub.put(ep.heartbeat())
        pub.put(ep.attitude(ms, z[6], z[7], z[8], z[9], z[10], z[11]))
        pub.put(ep.local_position_ned(ms, z[0], z[1], z[2], z[3], z[4], z[5]))
        vbar, ubar, storage, tid = loop.outputs()
        tmax = loop.config.quad.thrust_max_n
        saturated = sum(1 << i for i in range(4) if tid[i] <= 0.0 or tid[i] >= tmax)
        policy = self.rx.policy
        pub.put(ep.loop_status(
            time_usec=int(max(t, 0.0) * 1e6), vehicle_id=self.vid,
            controller=controller_code(self.controller.value), receiver=receiver_code(policy.value),
            model=model_code(self.model.value), verdict=verdict_code(self.verdict()),
            epsilon=self.epsilon, period_ms=self.period_s * 1e3, ubar=[float(x) for x in ubar],
            vbar=[float(x) for x in vbar], storage=storage, lemma1_margin=loop.supply_integral - (storage - loop.storage0),
            rotor_thrust=[float(x) for x in z[12:16]], saturated=saturated,
            up_sent_energy=self.sent_energy, down_emitted_energy=self.emitted_offset + self.rx.ledger.emitted,
            down_known_energy=self.rx.ledger.sent_known,
            step_late_p99_us=self.late.quantile(0.99) * 1e6 if self.late.n else 0.0,
            steps=loop.steps & 0xFFFFFFFF, playout_d=self.playout if policy is ReceiverPolicy.PLAYOUT else 0,
            failsafe=int(self.failsafe.state), link_silence_s=self.failsafe.link_silence_s()))

    # ------------------------------------------------------------------ loop
    def run(self, stop: StopFlag, duration_s: float | None, max_catchup: int = 200) -> None:
        clock = self.clock
        h = self.step_s
        ratio = self.ratio
        k = max(0, int(math.ceil(clock.now() / h)))
        k -= k % ratio  # start on a tick boundary
        while not stop.is_set():
            deadline = k * h
            if duration_s is not None and deadline >= duration_s:
                break
            lateness = clock.sleep_until(deadline, stop.event)
            if stop.is_set():
                break
            if lateness > max_catchup * h:
                # stalled (SIGSTOP, overload): freeze the plant for the missed time, resync on a tick boundary
                now_k = int(clock.now() / h)
                now_k += (-now_k) % ratio
                self.skipped_steps += now_k - k
                self.event(f"vehicle: stalled {lateness * 1e3:.0f} ms, resynchronised")
                self.node.reannounce()   # in case a peer dropped the session meanwhile
                k = now_k
                continue
            self.late.add(lateness)
            idx = k % ratio
            if idx == 0:
                self.tick(k // ratio, deadline)
            if not (self.loop.nonfinite or self.loop.singular):
                self.loop.advance(self.hold_input, 1, self.fast[idx:idx + 1])
            elif not self.frozen:
                self.frozen = True
                self.event(f"vehicle: {self.verdict()}, plant frozen")
            k += 1

    def summary(self) -> dict:
        loop = self.loop
        self.deliveries.write()
        return {
            "role": "vehicle",
            "vehicle_id": self.vid,
            "controller": self.controller.value,
            "receiver": self.rx.policy.value,
            "model": self.model.value,
            "epsilon": self.epsilon,
            "verdict": self.verdict(),
            "steps": loop.steps,
            "ticks": self.ticks,
            "skipped_steps": self.skipped_steps,
            "lateness": self.late.summary_ms(),
            "position_ned": loop.position.tolist(),
            "yaw": float(loop.z[8]),
            "lemma1_margin": loop.lemma1_margin if not loop.nonfinite else None,
            "up_sent": self.sent,
            "up_sent_energy": self.sent_energy,
            "down_emitted_energy": self.emitted_offset + self.rx.ledger.emitted,
            "down_known_energy": self.rx.ledger.sent_known,
            "rejected": self.rejects.as_dict(),
            "message_rejected": self.ep.rejects.as_dict(),
            "signed": self.signed,
            "receiver_counts": {n: int(getattr(self.rx, n)) for n in
                                ("offered", "used", "stale", "duplicates", "empty_ticks", "scaled_ticks")},
            "rotor_saturated_steps": loop.saturated_steps,
            "ground_seen": self.ground_seen,
            "failsafe": {"action": self.failsafe.action.value, "activations": self.failsafe.activations,
                         "recoveries": self.failsafe.recoveries, "state_at_exit": self.failsafe.state.name.lower()},
        }


def add_vehicle_flags(p) -> None:
    p.add_argument("--controller", choices=["passive", "naive"], default="passive")
    p.add_argument("--receiver", choices=["zero", "budget", "playout"], default="budget")
    p.add_argument("--playout-ticks", type=int, default=2)
    p.add_argument("--model", choices=["exact", "paper"], default="exact")
    p.add_argument("--epsilon", type=float, default=None, help="scattering gain ε (default K_P + K_I)")
    p.add_argument("--kp", type=float, default=2.0, help=argparse_hidden())
    p.add_argument("--ki", type=float, default=4.0, help=argparse_hidden())
    p.add_argument("--period-ms", type=float, default=20.0, help="network period T_N [ms]")
    p.add_argument("--step-ms", type=float, default=1.0, help="vehicle step h [ms] (1 kHz loop by default)")
    p.add_argument("--telemetry-hz", type=float, default=50.0, help="telemetry rate [Hz] (default 50)")
    p.add_argument("--failsafe", choices=["hold", "rtl", "land", "none"], default="hold",
                   help="what to do when the ground station is gone (default hold position)")
    p.add_argument("--failsafe-after-s", type=float, default=2.0, metavar="S",
                   help="downlink silence that triggers the failsafe [s] (default 2)")


def argparse_hidden():
    import argparse

    return argparse.SUPPRESS


def register(sub) -> None:
    p = sub.add_parser("vehicle", help="run the real-time vehicle process",
                       description="Quadrotor + backstepping + wave transform, 1 kHz real-time loop.")
    add_vehicle_flags(p)
    p.add_argument("--no-realtime", dest="realtime", action="store_false",
                   help="do not try SCHED_FIFO / nice for the step loop")
    add_process_flags(p)
    p.set_defaults(func=main)


def main(args) -> int:
    return serve("vehicle", args, lambda node, clock: VehicleProcess(node, args, clock), realtime=args.realtime)
