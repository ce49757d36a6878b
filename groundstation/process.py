"""``wavehil ground``: the real-time ground-station process.

Ticks at T_N, half a period after the vehicle's ticks (so an uplink sample sent at
t_j has T_N/2 to arrive before the ground uses it at t_j + T_N/2; at zero delay
the real-time loop therefore has exactly one period of downlink latency more than
the virtual-time simulator).  Each tick: take what the shim delivered, the
receiver emits u_c(j), the compensator solves the algebraic loop with (17)
against the IPES reference r_c(j) and sends v_c(j) (passive) — or the baseline
sends y_c = H(v̄ − x_d) (naive).

Setpoints arrive as SET_POSITION_TARGET_LOCAL_NED on ``setpoint`` (dashboard,
GCS bridge, scripts) and from ``--setpoint`` on the command line; every live one
passes :class:`~wavehil.groundstation.setpoint.SetpointLimits` or is rejected with a
STATUSTEXT saying why.
"""

from __future__ import annotations

import math

import numpy as np

from wavehil.shared.options import ControllerKind
from wavehil.shared.samples import Direction, WavePacket, sample_energy
from wavehil.shared.packets import RejectCounter
from wavehil.shared.receivers import ReceiverPolicy, make_receiver
from wavehil.shared.runtime import Clock, DeliveryLog, StopFlag, accept_wave, add_process_flags, log, serve
from wavehil.shared.transport import Node

from wavehil.shared.baseline import NaiveCompensator
from wavehil.shared.lag import LagGains, recommended_epsilon

from .compensator import WaveCompensator
from .setpoint import SetpointLimits, SetpointSchedule, ipes_reference

CHANNELS = 4
POSITION_YAW_MASK = 0b0000_1001_1111_1000  # ignore velocity, acceleration, yaw rate: use x, y, z, yaw


class GroundProcess:
    def __init__(self, node: Node, args, clock: Clock):
        from wavehil.shared.signing import process_signing

        self.node = node
        self.keys = node.keys
        self.vid = self.keys.vehicle_id
        self.clock = clock
        self.period_s = args.period_ms / 1000.0
        if not (math.isfinite(self.period_s) and self.period_s > 0):
            raise ValueError(f"period must be > 0 ms, got {args.period_ms}")
        self.gains = LagGains(kp=args.kp, ki=args.ki, omega_i=args.omega_i, epsilon_b=args.epsilon_b)
        self.epsilon = args.epsilon if args.epsilon is not None else recommended_epsilon(self.gains)
        self.method = args.discretisation
        self.controller = ControllerKind(args.controller)
        self.policy = ReceiverPolicy(args.receiver)
        self.playout = args.playout_ticks
        self.schedule = SetpointSchedule(np.zeros(4), list(args.setpoint))
        self.limits = SetpointLimits(args.geofence_m, args.max_altitude_m, args.min_altitude_m)
        self.tel_every = max(1, int(round(1.0 / (args.telemetry_hz * self.period_s))))
        self._build_loop()
        signing = process_signing(args)  # MAVLink 2 signing of every frame sent, checked on every frame taken
        self.codec = signing.wave_codec("ground", CHANNELS, system_id=255, component_id=190)
        self.ep = signing.endpoint("ground", system_id=255, component_id=190)
        self.signed = signing.enabled
        self.pub_down = node.publisher(self.keys.wave("down", "raw"))
        self.pub_status = node.publisher(self.keys.ground, realtime=False)
        self.pub_evt = node.publisher(self.keys.events, realtime=False)
        node.subscribe(self.keys.wave("up", "delivered"), "up")
        node.subscribe(self.keys.setpoint, "setpoint")
        node.subscribe(self.keys.mode, "mode")
        node.watch_presence()
        self.rejects = RejectCounter()
        self.deliveries = DeliveryLog(getattr(args, "deliveries_file", None))
        self.shared_epoch = bool(args.wait_start or args.epoch is not None)
        self.max_lead_ticks = int(round(2.0 / self.period_s))  # 2 s of clock disagreement tolerated
        self.setpoint_rejects = 0
        self.sent_energy = 0.0
        self.emitted_offset = 0.0
        self.ticks = 0
        self.sent = 0
        self.vehicle_seen = False
        from wavehil.app.gcs import bridge_from_args

        self.bridge = bridge_from_args(node, args, signing=signing)  # a GCS on UDP (--gcs), or None

    def _build_loop(self) -> None:
        if self.controller is ControllerKind.PASSIVE:
            self.compensator = WaveCompensator(self.gains, self.period_s, self.epsilon, CHANNELS, method=self.method)
            self.rx = make_receiver(self.policy, CHANNELS, self.playout)
        else:
            self.compensator = NaiveCompensator(self.gains, self.period_s, CHANNELS, method=self.method)
            self.rx = make_receiver(ReceiverPolicy.HOLD_LAST, CHANNELS, self.playout)

    def started(self, priority: str) -> None:
        self.event(f"ground: {self.controller.value}/{self.rx.policy.value} eps={self.epsilon:g}")

    def event(self, text: str) -> None:
        log("ground", text)
        self.pub_evt.put(self.ep.statustext(6, text[:50]))

    # ------------------------------------------------------------------ inputs
    def take_setpoint(self, msg, t: float) -> None:
        if msg.target_system not in (0, self.vid):
            self.setpoint_rejects += 1
            return
        if (msg.type_mask & 0b111) != 0 or (msg.type_mask & (1 << 10)):
            self.setpoint_rejects += 1
            self.event("ground: setpoint without position+yaw ignored")
            return
        try:
            value = self.limits.check((msg.x, msg.y, msg.z, msg.yaw), self.schedule.value_at(t))
        except ValueError as exc:
            self.setpoint_rejects += 1
            self.event(f"ground: rejected: {exc}")
            return
        self.schedule.add(t, value)
        self.event(f"ground: setpoint {value[0]:.2f},{value[1]:.2f},{value[2]:.2f},{value[3]:.2f}")

    def apply_mode(self, msg) -> None:
        from wavehil.shared.mavcodec import controller_name, receiver_name

        if msg.vehicle_id != self.vid:
            self.rejects.add("wrong_vehicle")
            return
        if msg.controller != 255:
            self.controller = ControllerKind(controller_name(msg.controller))
        if msg.receiver != 255:
            self.policy = ReceiverPolicy(receiver_name(msg.receiver))
        if msg.epsilon == msg.epsilon and msg.epsilon > 0:
            self.epsilon = float(msg.epsilon)
        self.emitted_offset += self.rx.ledger.emitted
        self._build_loop()
        self.event(f"ground: mode {self.controller.value}/{self.rx.policy.value} ε={self.epsilon:g}")

    # ------------------------------------------------------------------ tick
    def tick(self, j: int, t: float) -> None:
        for item in self.node.drain():
            if item.tag == "up":
                packet = accept_wave(self.codec, item.payload, self.vid, Direction.UP, j,
                                     self.max_lead_ticks if self.shared_epoch else None, self.rejects)
                if packet is None:
                    continue
                self.rx.offer(packet)
                self.deliveries.add(packet.seq, j)
                self.vehicle_seen = True
            elif item.tag in ("setpoint", "mode"):
                for msg in self.ep.parse(item.payload):
                    kind = msg.get_type()
                    if item.tag == "setpoint" and kind == "SET_POSITION_TARGET_LOCAL_NED":
                        self.take_setpoint(msg, t)
                    elif item.tag == "mode" and kind == "WAVEHIL_MODE":
                        self.apply_mode(msg)
                    else:
                        self.rejects.add("foreign_message")
        received = self.rx.tick(j)
        if self.controller is ControllerKind.PASSIVE:
            out = self.compensator.step(received, ipes_reference(self.schedule, j, self.period_s))
        else:
            out = self.compensator.step(received, self.schedule.value_at(j * self.period_s))
        values = tuple(float(x) for x in out)
        self.sent_energy += sample_energy(values)
        packet = WavePacket(self.vid, Direction.DOWN, j, int(t * 1e6), values, self.sent_energy,
                            int(round(self.period_s * 1e6)))
        self.pub_down.put(self.codec.encode(packet))
        self.sent += 1
        self.ticks += 1
        if j % self.tel_every == 0:
            self.status(t)
        if not self.vehicle_seen and j == int(round(3.0 / self.period_s)):
            self.event("ground: no uplink from the vehicle after 3 s")

    def status(self, t: float) -> None:
        from wavehil.shared.mavcodec import controller_code, receiver_code

        sp = self.schedule.value_at(t)
        self.pub_status.put(self.ep.ground_status(
            time_usec=int(max(t, 0) * 1e6), vehicle_id=self.vid, controller=controller_code(self.controller.value),
            receiver=receiver_code(self.rx.policy.value), epsilon=self.epsilon, setpoint=[float(x) for x in sp],
            up_emitted_energy=self.emitted_offset + self.rx.ledger.emitted, up_known_energy=self.rx.ledger.sent_known,
            down_sent_energy=self.sent_energy, ticks=self.ticks & 0xFFFFFFFF,
            rejected=(self.rejects.total + self.setpoint_rejects + self.ep.rejects.total) & 0xFFFFFFFF,
            playout_d=self.playout if self.rx.policy is ReceiverPolicy.PLAYOUT else 0))

    def run(self, stop: StopFlag, duration_s: float | None) -> None:
        try:
            self._run(stop, duration_s)
        finally:
            if self.bridge is not None:
                self.bridge.close()

    def _run(self, stop: StopFlag, duration_s: float | None) -> None:
        clock = self.clock
        T = self.period_s
        j = max(0, int(math.ceil(clock.now() / T)))
        while not stop.is_set():
            t = j * T
            if duration_s is not None and t >= duration_s:
                break
            late = clock.sleep_until(t + 0.5 * T, stop.event)
            if stop.is_set():
                break
            if late > 5 * T:  # stalled: skip the missed ticks rather than bursting them out
                j = int(math.ceil((clock.now() - 0.5 * T) / T))
                self.event(f"ground: stalled {late * 1e3:.0f} ms, resynchronised")
                self.node.reannounce()   # in case a peer dropped the session meanwhile
                continue
            self.tick(j, t)
            j += 1

    def summary(self) -> dict:
        self.deliveries.write()
        return {
            "role": "ground",
            "controller": self.controller.value,
            "receiver": self.rx.policy.value,
            "epsilon": self.epsilon,
            "ticks": self.ticks,
            "down_sent": self.sent,
            "down_sent_energy": self.sent_energy,
            "up_emitted_energy": self.emitted_offset + self.rx.ledger.emitted,
            "up_known_energy": self.rx.ledger.sent_known,
            "rejected": self.rejects.as_dict(),
            "setpoint_rejected": self.setpoint_rejects,
            "message_rejected": self.ep.rejects.as_dict(),
            "signed": self.signed,
            "setpoints": [list(x) for x in self.schedule.entries],
            "vehicle_seen": self.vehicle_seen,
            "gcs": self.bridge.summary() if self.bridge is not None else None,
            "receiver_counts": {n: int(getattr(self.rx, n)) for n in
                                ("offered", "used", "stale", "duplicates", "empty_ticks", "scaled_ticks")},
        }


def add_ground_flags(p) -> None:
    from wavehil.app.cli import _setpoint

    p.add_argument("--controller", choices=["passive", "naive"], default="passive")
    p.add_argument("--receiver", choices=["zero", "budget", "playout"], default="budget")
    p.add_argument("--playout-ticks", type=int, default=2)
    p.add_argument("--epsilon", type=float, default=None, help="scattering gain ε (default K_P + K_I)")
    p.add_argument("--period-ms", type=float, default=20.0, help="network period T_N [ms]")
    p.add_argument("--discretisation", choices=["tustin", "ipesh"], default="tustin")
    p.add_argument("--kp", type=float, default=2.0)
    p.add_argument("--ki", type=float, default=4.0)
    p.add_argument("--omega-i", type=float, default=3.0)
    p.add_argument("--epsilon-b", type=float, default=0.002)
    p.add_argument("--setpoint", type=_setpoint, action="append", default=[], metavar="T:N,E,D,YAW")
    p.add_argument("--geofence-m", type=float, default=50.0, help="horizontal geofence radius for live setpoints [m]")
    p.add_argument("--max-altitude-m", type=float, default=30.0, help="highest allowed setpoint altitude [m]")
    p.add_argument("--min-altitude-m", type=float, default=-5.0, help="lowest allowed setpoint altitude [m]")
    p.add_argument("--telemetry-hz", type=float, default=50.0)


def register(sub) -> None:
    p = sub.add_parser("ground", help="run the real-time ground-station process",
                       description="Strictly output passive lag compensator ticking at T_N, setpoints in.")
    add_ground_flags(p)
    from wavehil.app.gcs import add_gcs_flags

    add_gcs_flags(p)
    add_process_flags(p)
    p.set_defaults(func=main)


def main(args) -> int:
    # nice -5 for the process and its Zenoh threads (the loop thread ticks at T_N: no SCHED_FIFO)
    return serve("ground", args, lambda node, clock: GroundProcess(node, args, clock), realtime=True, fifo=False)
