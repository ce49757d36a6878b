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

import argparse
import math
import time
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from wavehil.shared.jitcache import skip_blas_probe
from wavehil.shared.mavcodes import controller_code, receiver_code
from wavehil.shared.monitors import ReceiverLedger
from wavehil.shared.packets import TickOutput, new_incarnation
from wavehil.shared.receivers import ReceiverPolicy
from wavehil.shared.runtime import Clock, DeliveryLog, StopFlag, log, serve
from wavehil.shared.signing_setup import SigningSetup, process_signing
from wavehil.shared.transport import Inbound, Node

from .node import MODE, SETPOINT, WAVE, GroundNode
from .setpoint import SetpointLimits, SetpointSchedule

TELEMETRY = "telemetry"  # the vehicle's LOCAL_POSITION_NED and ATTITUDE (read until the first tick)

POSITION_YAW_MASK = 0b0000_1001_1111_1000  # ignore velocity, acceleration, yaw rate: use x, y, z, yaw


class Bridge(Protocol):
    """What the ground process needs of the GCS bridge the application layer builds."""

    def close(self) -> None: ...

    def summary(self) -> dict[str, Any]: ...


#: ``bridge_factory(node, args, signing)``: the bridge, or None when none is configured
BridgeFactory = Callable[[Node, argparse.Namespace, SigningSetup], Bridge | None]


class GroundProcess:
    """Timing and I/O around one :class:`~wavehil.groundstation.node.GroundNode` (the loop itself).

    ``bridge_factory(node, args, signing)``: an optional GCS bridge (MAVLink on UDP) living in this
    process, built by the application layer; it needs ``close()`` and ``summary()``.
    """

    def __init__(
        self, node: Node, args: argparse.Namespace, clock: Clock, bridge_factory: BridgeFactory | None = None
    ) -> None:
        self.node = node
        self.keys = node.keys
        self.vid = self.keys.vehicle_id
        self.clock = clock
        config = args.loop
        self.config = config
        self.period_s = config.period_s
        self.tel_every = max(1, int(round(1.0 / (config.telemetry_hz * self.period_s))))
        signing = process_signing(args)  # MAVLink 2 signing of every frame sent, checked on every frame taken
        codec = signing.wave_codec("ground", 4, system_id=255, component_id=190)
        self.ep = signing.endpoint("ground", system_id=255, component_id=190)
        self.signed = signing.enabled
        shared_epoch = bool(args.wait_start or args.epoch is not None)
        limits = SetpointLimits(args.geofence_m, args.max_altitude_m, args.min_altitude_m)
        self.ground = GroundNode(
            config,
            codec,
            self.ep,
            self.vid,
            setpoints=SetpointSchedule(np.zeros(4), list(args.setpoint)),
            limits=limits,
            max_lead_ticks=int(round(2.0 / self.period_s)) if shared_epoch else None,
            incarnation=new_incarnation(),  # a restart is told apart by its peer
        )
        self.schedule = self.ground.schedule
        # the vehicle's telemetry until the first tick: a restarted station starts its reference shaper
        # where the vehicle is instead of flying the whole profile again (GroundNode.resume_reference)
        self._telemetry_sub = node.subscribe(self.keys.telemetry, TELEMETRY)
        self._vehicle_state: dict[str, tuple[float, tuple[float, ...]]] = {}  # kind -> (heard at, values)
        self._resuming = True  # until the shaper has started at the vehicle, or the window has passed
        self.ground.warm_up()  # load the compiled kernels now, not at t = 0
        self.pub_down = node.publisher(self.keys.wave("down", "raw"))
        self.pub_status = node.publisher(self.keys.ground, realtime=False)
        self.pub_evt = node.publisher(self.keys.events, realtime=False)
        node.subscribe(self.keys.wave("up", "delivered"), WAVE)
        node.subscribe(self.keys.setpoint, SETPOINT)
        node.subscribe(self.keys.mode, MODE)
        node.watch_presence()
        self.deliveries = DeliveryLog(getattr(args, "deliveries_file", None))
        self.bridge = bridge_factory(node, args, signing) if bridge_factory is not None else None
        self.up_ledger = ReceiverLedger("up: receiver emitted <= known E_s")  # across switches (shared/monitors.py)

    def started(self, priority: str) -> None:
        g = self.ground
        self.event(f"ground: {g.controller.value}/{g.rx.policy.value} eps={g.epsilon:g}")

    def event(self, text: str) -> None:
        log("ground", text)
        self.pub_evt.put(self.ep.statustext(6, text[:50]))

    # ------------------------------------------------------------------ tick
    def tick(self, j: int, t: float) -> None:
        items = self.node.drain()
        delivered = [(item.tag, item.payload) for item in items if item.tag in (WAVE, SETPOINT, MODE)]
        if self._resuming:
            self._resume_from_telemetry(t, [item for item in items if item.tag == TELEMETRY])
        out = self.ground.tick(j, t, delivered)
        g = self.ground
        held = self.up_ledger.observe(t, g.up_emitted_energy, g.rx.wave_ledger.sent_known, g.rx.passive)
        if not held and self.up_ledger.check.violations == 1:
            out.events.append(f"ground: MONITOR up emitted<=known failed at t={t:.2f} s")
        self.publish(j, out)
        if j % self.tel_every == 0:
            self.status(t)

    def _resume_from_telemetry(self, t: float, items: list[Inbound]) -> None:
        """Start the shaper at the vehicle's last reported pose (heard in the last second), once, in the
        station's first second (:meth:`GroundNode.resume_reference`); after that telemetry is not read."""
        for item in items:
            for msg in self.ep.parse(item.payload):  # signed and checked like every frame taken
                if msg.get_srcSystem() != self.vid:
                    continue
                kind = msg.get_type()
                if kind == "LOCAL_POSITION_NED":
                    self._vehicle_state[kind] = (item.t_mono, (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz))
                elif kind == "ATTITUDE":
                    self._vehicle_state[kind] = (item.t_mono, (msg.yaw, msg.yawspeed))
        if not self.ground.resume_open:
            self._stop_resuming()  # not heard in time (a first start: the vehicle waits at the start)
            return
        pos, att = self._vehicle_state.get("LOCAL_POSITION_NED"), self._vehicle_state.get("ATTITUDE")
        if pos is None or att is None or time.monotonic() - min(pos[0], att[0]) > 1.0:
            return
        n, e, d, vn, ve, vd = pos[1]
        yaw, yaw_rate = att[1]
        if self.ground.resume_reference(t, (n, e, d, yaw), (vn, ve, vd, yaw_rate)):
            self._stop_resuming()
            self.event(f"ground: shaper starts at vehicle N{n:.1f} E{e:.1f} D{d:.1f}")

    def _stop_resuming(self) -> None:
        """Telemetry is read in the first second only: drop the subscription, so the rest of the run's
        ticks do not drain (and Zenoh does not queue) 50 Hz of frames nobody reads."""
        self._resuming = False
        try:
            self._telemetry_sub.undeclare()
        except Exception:  # noqa: BLE001 - the session is going away: nothing left to stop
            pass

    def publish(self, j: int, out: TickOutput) -> None:
        for frame in out.frames:
            self.pub_down.put(frame)
        for seq in out.accepted:
            self.deliveries.add(seq, j)
        for text in out.events:
            self.event(text)

    def status(self, t: float) -> None:
        g = self.ground
        sp = g.schedule.value_at(t)
        self.pub_status.put(
            self.ep.ground_status(
                time_usec=int(max(t, 0) * 1e6),
                vehicle_id=self.vid,
                controller=controller_code(g.controller.value),
                receiver=receiver_code(g.rx.policy.value),
                epsilon=g.epsilon,
                setpoint=[float(x) for x in sp],
                up_emitted_energy=g.up_emitted_energy,
                up_known_energy=g.rx.wave_ledger.sent_known,
                down_sent_energy=g.sent_energy,
                ticks=g.ticks & 0xFFFFFFFF,
                rejected=(g.rejects.total + g.setpoint_rejects + self.ep.rejects.total) & 0xFFFFFFFF,
                playout_d=self.config.playout_ticks if g.rx.policy is ReceiverPolicy.PLAYOUT else 0,
            )
        )
        self.pub_status.put(self._reference_message(t))

    def _reference_message(self, t: float) -> bytes:
        """POSITION_TARGET_LOCAL_NED: the (shaped) reference the loop is commanded, which the verdict measures from."""
        n, e, d, yaw = (float(x) for x in self.ground.reference)
        frame: bytes = self.ep.build(
            "POSITION_TARGET_LOCAL_NED",
            time_boot_ms=int(max(t, 0) * 1e3) & 0xFFFFFFFF,
            coordinate_frame=1,  # MAV_FRAME_LOCAL_NED
            type_mask=0b0000101111111000,  # position and yaw only
            x=n,
            y=e,
            z=d,
            yaw=yaw,
        )
        return frame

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
                self.node.reannounce()  # in case a peer dropped the session meanwhile
                continue
            self.tick(j, t)
            j += 1

    def summary(self) -> dict[str, Any]:
        g = self.ground
        self.deliveries.write()
        return {
            "role": "ground",
            "controller": g.controller.value,
            "receiver": g.rx.policy.value,
            "epsilon": g.epsilon,
            "ticks": g.ticks,
            "down_sent": g.sent,
            "down_sent_energy": g.sent_energy,
            "up_emitted_energy": g.up_emitted_energy,
            "up_known_energy": g.rx.wave_ledger.sent_known,
            "incarnation": g.sender.incarnation,
            "up_ledger": g.rx.wave_ledger.as_dict(),
            "rejected": g.rejects.as_dict(),
            "setpoint_rejected": g.setpoint_rejects,
            "message_rejected": self.ep.rejects.as_dict(),
            "signed": self.signed,
            "setpoints": [list(x) for x in g.schedule.entries],
            "vehicle_seen": g.vehicle_seen,
            "gcs": self.bridge.summary() if self.bridge is not None else None,
            "receiver_counts": g.rx.counts(),
            "monitors": {"up": {"emitted<=known": self.up_ledger.check.as_dict()}},
        }


def main(args: argparse.Namespace, bridge_factory: BridgeFactory | None = None) -> int:
    """Run the ground process (``args.loop``: the resolved LoopConfig; the CLI is in :mod:`wavehil.app.sides`).

    SCHED_RR (else nice −5) for the process and its Zenoh threads, SCHED_FIFO for the loop thread
    below the vehicle's (:data:`~wavehil.shared.runtime.FIFO_PRIORITY`): a ground tick a CPU hog
    delays past the half period of headroom reaches the vehicle a tick late.
    """
    skip_blas_probe()  # before the kernels load: numba's BLAS probe would import scipy.linalg (0.4 s)
    return serve("ground", args, lambda node, clock: GroundProcess(node, args, clock, bridge_factory), realtime=True)
