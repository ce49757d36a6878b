"""``wavehil vehicle``: the real-time vehicle process.

A 1/h loop (1 kHz by default) paced on the monotonic clock around the
:class:`~wavehil.vehicle.node.VehicleNode` the virtual-time simulator drives too: this
module holds timing and I/O only.  Every T_N it hands the node what the shim delivered on
``wave/down/delivered`` (and mode switches), publishes the node's uplink frames on
``wave/up/raw`` and then steps the plant once per h with the node's hold.  Telemetry (HEARTBEAT, ATTITUDE,
LOCAL_POSITION_NED, WAVEHIL_LOOP_STATUS) goes out every telemetry period.

Lateness of every step against its deadline is recorded; after a stall longer
than ``max_catchup`` steps (e.g. SIGSTOP) the plant is frozen for the missed time
and the loop resynchronises to the wall clock (counted as ``skipped_steps``), so
the network ticks stay aligned with the other processes.  The first sample after
the resync covers only the fast samples the plant port produced before the stall
(zeros for the frozen rest of the block), never the previous block's leftovers.
"""

from __future__ import annotations

import argparse
import math
from typing import Any

from wavehil.shared.mavcodes import controller_code, model_code, receiver_code, verdict_code
from wavehil.shared.packets import TickOutput, new_incarnation
from wavehil.shared.receivers import ReceiverPolicy
from wavehil.shared.runtime import Clock, DeliveryLog, LatencyStats, StopFlag, log, serve
from wavehil.shared.signing_setup import process_signing
from wavehil.shared.transport import Node

from .monitors import VehicleMonitors
from .node import MODE, WAVE, VehicleNode
from .quadrotor import CHANNELS

MAV_TYPE_QUADROTOR = 2
MAV_AUTOPILOT_GENERIC = 0


def telemetry_step(ratio: int, vehicle_id: int) -> int:
    """The step of each block (0 … ratio−1) at which the vehicle sends its telemetry.

    Not the tick's step: building the four telemetry frames costs about as much as the tick, and
    the vehicles of a fleet tick at the same instants (one epoch).  Each sends its telemetry at its
    own step, away from the tick (vehicle 1: mid-block), so no step carries both and the
    vehicles' telemetry does not pile up on the same millisecond.  With one step per tick: 0.
    """
    if ratio <= 1:
        return 0
    return 1 + (ratio // 2 - 1 + 3 * (vehicle_id - 1)) % (ratio - 1)


class VehicleProcess:
    """Timing and I/O around one :class:`~wavehil.vehicle.node.VehicleNode` (the loop itself)."""

    def __init__(self, node: Node, args: argparse.Namespace, clock: Clock) -> None:
        self.node = node
        self.keys = node.keys
        self.clock = clock
        self.vid = self.keys.vehicle_id
        config = args.loop
        self.config = config
        self.step_s = config.step_s
        self.period_s = config.period_s
        self.ratio = config.ratio
        self.tel_every = max(1, int(round(1.0 / (config.telemetry_hz * self.period_s))))
        self.tel_step = telemetry_step(self.ratio, self.vid)
        signing = process_signing(args)  # MAVLink 2 signing of every frame sent, checked on every frame taken
        codec = signing.wave_codec("vehicle", CHANNELS, system_id=self.vid, component_id=1)
        self.ep = signing.endpoint("vehicle", system_id=self.vid, component_id=1)
        self.signed = signing.enabled
        shared_epoch = bool(args.wait_start or args.epoch is not None)
        # with a shared epoch 2 s of clock disagreement are tolerated; a sample further ahead is not honest
        self.vehicle = VehicleNode(
            config,
            codec,
            self.ep,
            self.vid,
            max_lead_ticks=int(round(2.0 / self.period_s)) if shared_epoch else None,
            incarnation=new_incarnation(),  # a restart is told apart by its peer
        )
        self.loop = self.vehicle.loop
        self.monitors = VehicleMonitors(self.vehicle)  # energy chain, Lemma 1 over windows, saturation
        self.pub_up = node.publisher(self.keys.wave("up", "raw"))
        self.pub_tel = node.publisher(self.keys.telemetry, realtime=False)
        self.pub_evt = node.publisher(self.keys.events, realtime=False)
        node.subscribe(self.keys.wave("down", "delivered"), WAVE)
        node.subscribe(self.keys.mode, MODE)
        node.watch_presence()
        self.deliveries = DeliveryLog(getattr(args, "deliveries_file", None))
        self.vehicle.warm_up()  # load the compiled kernels now, not at t = 0
        self.late = LatencyStats()
        self.skipped_steps = 0
        self.last_heartbeat = -1.0

    def started(self, priority: str) -> None:
        v = self.vehicle
        self.event(
            f"vehicle {self.vid}: {v.controller.value}/{v.rx.policy.value} "
            f"h={self.step_s * 1e3:g}ms T_N={self.period_s * 1e3:g}ms {priority}"
        )

    def event(self, text: str) -> None:
        log("vehicle", text)
        self.pub_evt.put(self.ep.statustext(6, text[:50]))

    # ------------------------------------------------------------------ per tick
    def tick(self, j: int, t: float) -> None:
        delivered = [(item.tag, item.payload) for item in self.node.drain() if item.tag in (WAVE, MODE)]
        out = self.vehicle.tick(j, t, delivered)
        out.events += self.monitors.observe(t)
        self.publish(j, out)

    def publish(self, j: int, out: TickOutput) -> None:
        for frame in out.frames:
            self.pub_up.put(frame)
        for seq in out.accepted:
            self.deliveries.add(seq, j)
        for text in out.events:
            self.event(text)

    def verdict(self) -> str:
        return self.vehicle.verdict()

    def telemetry(self, t: float) -> None:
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
        v = self.vehicle
        policy = v.rx.policy
        pub.put(
            ep.loop_status(
                time_usec=int(max(t, 0.0) * 1e6),
                vehicle_id=self.vid,
                controller=controller_code(v.controller.value),
                receiver=receiver_code(policy.value),
                model=model_code(self.config.model.value),
                verdict=verdict_code(v.verdict()),
                epsilon=v.epsilon,
                period_ms=self.period_s * 1e3,
                ubar=[float(x) for x in ubar],
                vbar=[float(x) for x in vbar],
                storage=storage,
                lemma1_margin=loop.supply_integral - (storage - loop.storage0),
                rotor_thrust=[float(x) for x in z[12:16]],
                saturated=saturated,
                up_sent_energy=v.sent_energy,
                down_emitted_energy=v.down_emitted_energy,
                down_known_energy=v.rx.wave_ledger.sent_known,
                step_late_p99_us=self.late.quantile(0.99) * 1e6 if self.late.n else 0.0,
                steps=loop.steps & 0xFFFFFFFF,
                playout_d=self.config.playout_ticks if policy is ReceiverPolicy.PLAYOUT else 0,
                failsafe=int(v.failsafe.state),
                link_silence_s=v.failsafe.link_silence_s(),
            )
        )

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
                if k % ratio:
                    # the block was cut after k % ratio steps: its other rows still hold the previous
                    # block's u_p (sampled and sent already); the frozen plant produced nothing there
                    self.vehicle.fast[k % ratio :] = 0.0
                self.event(f"vehicle: stalled {lateness * 1e3:.0f} ms, resynchronised")
                self.node.reannounce()  # in case a peer dropped the session meanwhile
                k = now_k
                continue
            self.late.add(lateness)
            idx = k % ratio
            if idx == 0:
                self.tick(k // ratio, deadline)
            if idx == self.tel_step and (k // ratio) % self.tel_every == 0:
                self.telemetry(deadline)
            text = self.vehicle.step(idx)
            if text is not None:
                self.event(text)
            k += 1

    def summary(self) -> dict[str, Any]:
        v = self.vehicle
        loop = v.loop
        self.deliveries.write()
        return {
            "role": "vehicle",
            "vehicle_id": self.vid,
            "controller": v.controller.value,
            "receiver": v.rx.policy.value,
            "model": self.config.model.value,
            "epsilon": v.epsilon,
            "verdict": v.verdict(),
            "steps": loop.steps,
            "ticks": v.ticks,
            "skipped_steps": self.skipped_steps,
            "lateness": self.late.summary_ms(),
            "position_ned": loop.position.tolist(),
            "yaw": float(loop.z[8]),
            "lemma1_margin": loop.lemma1_margin if not loop.nonfinite else None,
            "up_sent": v.sent,
            "up_sent_energy": v.sent_energy,
            "down_emitted_energy": v.down_emitted_energy,
            "down_known_energy": v.rx.wave_ledger.sent_known,
            "incarnation": v.sender.incarnation,
            "down_ledger": v.rx.wave_ledger.as_dict(),
            "rejected": v.rejects.as_dict(),
            "message_rejected": self.ep.rejects.as_dict(),
            "signed": self.signed,
            "receiver_counts": v.rx.counts(),
            "rotor_saturated_steps": loop.saturated_steps,
            "rotor_saturated_s": self.monitors.saturation.seconds,
            "lemma1_margin_min": self.monitors.lemma1.as_dict()["margin_min"],
            "lemma1_holds": self.monitors.lemma1.holds if self.vehicle.config.lemma1_judged else None,  # §7.2, §7.3
            "air": self.vehicle.config.air_dict(),
            "sensors": self.vehicle.config.sensors_dict(),
            "monitors": self.monitors.summary() | {"chain_holds": self.monitors.chain_holds},
            "ground_seen": v.ground_seen,
            "failsafe": v.failsafe_summary(),
        }


def main(args: argparse.Namespace) -> int:
    """Run the vehicle process (``args.loop``: the resolved LoopConfig; the CLI is in :mod:`wavehil.app.sides`)."""
    return serve("vehicle", args, lambda node, clock: VehicleProcess(node, args, clock), realtime=args.realtime)
