"""Deterministic synthetic traffic for the dashboard (tests, screenshots, benchmarks).

:class:`SyntheticSystem` produces the MAVLink frames the real processes
publish — the vehicle's HEARTBEAT, ATTITUDE, LOCAL_POSITION_NED and
WAVEHIL_LOOP_STATUS, the ground station's WAVEHIL_GROUND_STATUS and the shim's
WAVEHIL_LINK_STATS — for a vehicle flying a smooth approach to a setpoint,
as pure functions of the time ``t`` (seconds on the shared epoch clock).
Energies grow like a passive loop's (emitted ≤ known ≤ sent) unless told
otherwise, so the alarm stays quiet unless a test breaks a ledger on purpose.
"""

from __future__ import annotations

import math

from wavehil.shared.mavendpoint import MavEndpoint
from wavehil.shared.transport import Keys


class SyntheticSystem:
    """Frames of one vehicle id as ``(key, payload)`` pairs.

    Parameters
    ----------
    vehicle_id : int
    setpoint : (n, e, d, yaw)
        Where the vehicle flies (first-order approach from the origin, τ = 1.5 s).
    controller : "passive" or "naive"
    delay_ms, loss : float
        Shown as the shim's configured values; measured delay is delay_ms + 0.4 ms.
    """

    def __init__(
        self,
        vehicle_id: int = 1,
        setpoint=(1.0, 0.5, -1.0, 0.3),
        controller: str = "passive",
        delay_ms: float = 200.0,
        loss: float = 0.1,
    ) -> None:
        self.keys = Keys(vehicle_id)
        self.vid = vehicle_id
        self.setpoint = tuple(float(x) for x in setpoint)
        self.controller = controller
        self.delay_ms = delay_ms
        self.loss = loss
        self.veh = MavEndpoint(system_id=vehicle_id, component_id=1)
        self.gnd = MavEndpoint(system_id=255, component_id=190)
        self.net = MavEndpoint(system_id=vehicle_id, component_id=200)
        self.break_ledger = None  # "up" / "down": make that receiver emit more than it knows
        self.break_lemma = False
        self.saturated = 0b0100  # rotor 3 at its limit
        self.failsafe = 0  # WAVEHIL_FAILSAFE code; None: an older vehicle (no extension bytes on the wire)
        self.link_silence_s = 0.02  # one network period since the last downlink sample

    def _state(self, t: float):
        a = 1.0 - math.exp(-max(t, 0.0) / 1.5)
        da = math.exp(-max(t, 0.0) / 1.5) / 1.5
        n, e, d, yaw = (a * x for x in self.setpoint)
        vn, ve, vd = (da * x for x in self.setpoint[:3])
        wob = 0.03 * math.sin(3.0 * t)
        return n + wob, e - wob, d, yaw, vn, ve, vd

    def vehicle(self, t: float, position_only: bool = False, heartbeat: bool | None = None) -> list[tuple[str, bytes]]:
        """The vehicle's telemetry at ``t`` (HEARTBEAT on whole seconds unless ``heartbeat`` says)."""
        n, e, d, yaw, vn, ve, vd = self._state(t)
        ms = int(t * 1000)
        key = self.keys.telemetry
        out = []
        if not position_only:
            if heartbeat or (heartbeat is None and abs(t - round(t)) < 1e-9):
                out.append((key, self.veh.heartbeat()))
            out.append((key, self.veh.attitude(ms, 0.02 * math.sin(t), -0.01 * math.cos(t), yaw, 0.0, 0.0, 0.0)))
        out.append((key, self.veh.local_position_ned(ms, n, e, d, vn, ve, vd)))
        if position_only:
            return out
        energy = 4.0 * t
        down_emitted = 0.97 * 9.0 * t
        if self.break_ledger == "down":
            down_emitted = 9.0 * t + 5.0
        hover = 0.5 * 9.81 / 4 * 1.25
        ext = {} if self.failsafe is None else {"failsafe": self.failsafe, "link_silence_s": self.link_silence_s}
        out.append(
            (
                key,
                self.veh.loop_status(
                    time_usec=int(t * 1e6),
                    vehicle_id=self.vid,
                    controller=self.controller,
                    receiver="budget" if self.controller == "passive" else "hold_last",
                    model="exact",
                    verdict="ok",
                    epsilon=6.0,
                    period_ms=20.0,
                    ubar=[0.1, 0.05, -0.1, 0.03],
                    vbar=[n, e, d, yaw],
                    storage=0.5 * (n * n + e * e + d * d) + 0.01,
                    lemma1_margin=-0.5 if self.break_lemma else 0.2 * t,
                    rotor_thrust=[hover + 0.1, hover - 0.1, 3.07, hover],
                    saturated=self.saturated,
                    up_sent_energy=energy,
                    down_emitted_energy=down_emitted,
                    down_known_energy=9.0 * max(t - 0.2, 0.0) if self.break_ledger == "down" else 9.0 * t,
                    step_late_p99_us=850.0,
                    steps=int(t * 1000),
                    **ext,
                ),
            )
        )
        return out

    def ground(self, t: float) -> list[tuple[str, bytes]]:
        sp = self.setpoint if t >= 0.0 else (0.0, 0.0, 0.0, 0.0)
        up_known = 4.0 * max(t - 0.2, 0.0)
        up_emitted = 0.96 * up_known if self.break_ledger != "up" else up_known + 3.0
        return [
            (
                self.keys.ground,
                self.gnd.ground_status(
                    time_usec=int(t * 1e6),
                    vehicle_id=self.vid,
                    controller=self.controller,
                    receiver="budget" if self.controller == "passive" else "hold_last",
                    epsilon=6.0,
                    setpoint=list(sp),
                    up_emitted_energy=up_emitted,
                    up_known_energy=up_known,
                    down_sent_energy=9.0 * t + 0.01,
                    ticks=int(t * 50),
                    rejected=3,
                ),
            )
        ]

    def link(self, t: float, blackout_up: bool = False) -> list[tuple[str, bytes]]:
        out = []
        sent = int(t * 50)
        for direction in (0, 1):
            dropped = int(sent * self.loss)
            out.append(
                (
                    self.keys.netem_stats,
                    self.net.link_stats(
                        time_usec=int(t * 1e6),
                        vehicle_id=self.vid,
                        direction=direction,
                        sent=sent,
                        delivered=max(sent - dropped - 10 + direction, 0),
                        dropped=dropped,
                        duplicated=direction * 2,
                        reordered=1,
                        corrupted=direction,
                        in_flight=10,
                        delay_p50_ms=self.delay_ms + 0.4,
                        delay_p99_ms=self.delay_ms + 1.6,
                        delay_mean_ms=self.delay_ms + 0.5,
                        delay_ms=self.delay_ms,
                        jitter_ms=0.0,
                        loss=self.loss,
                        blackout_active=blackout_up and direction == 0,
                        loss_dropped=dropped,
                        blackout_dropped=0,
                        queue_dropped=0,
                    ),
                )
            )
        return out

    def event(self, text: str) -> tuple[str, bytes]:
        return self.keys.events, self.gnd.statustext(6, text)

    def frames_until(self, t_end: float, rate_hz: float = 50.0, stats_hz: float = 10.0):
        """Every frame from t = 0 to ``t_end`` at the real rates, in time order: (t, key, payload)."""
        out = []
        k = 0
        every = max(1, int(round(rate_hz / stats_hz)))
        while k / rate_hz <= t_end + 1e-9:
            t = k / rate_hz
            for key, payload in self.vehicle(t) + self.ground(t):
                out.append((t, key, payload))
            if k % every == 0:
                for key, payload in self.link(t):
                    out.append((t, key, payload))
            k += 1
        return out


def fill_state(state, system: SyntheticSystem, t_end: float, events=()) -> None:
    """Ingest ``t_end`` seconds of synthetic traffic into a DashboardState (receipt time = t)."""
    for t, _key, payload in system.frames_until(t_end):
        state.ingest(t, payload)
    for text in events:
        state.ingest(t_end, system.event(text)[1])


class SyntheticFleet:
    """The traffic of every vehicle of a fleet: one :class:`SyntheticSystem` per member, each in
    its own key space and its own local frame (vehicle k flies to ``setpoint`` + k · ``step``,
    relative to its home, and with ``delay_ms`` + k · ``delay_step_ms`` on its links, so the
    vehicles are told apart on screen).

    ``systems``: vehicle id -> its :class:`SyntheticSystem` (break a ledger or engage a failsafe
    on one of them as on a single system).
    """

    def __init__(
        self,
        fleet,
        setpoint=(1.0, 0.5, -1.0, 0.3),
        step=(0.5, 0.0, 0.0, 0.0),
        delay_ms: float = 200.0,
        delay_step_ms: float = 50.0,
        **system_kw,
    ) -> None:
        self.fleet = fleet
        self.systems = {
            m.vehicle_id: SyntheticSystem(
                m.vehicle_id,
                tuple(s + k * d for s, d in zip(setpoint, step)),
                delay_ms=delay_ms + k * delay_step_ms,
                **system_kw,
            )
            for k, m in enumerate(fleet.members)
        }

    def frames_until(self, t_end: float, rate_hz: float = 50.0, stats_hz: float = 10.0):
        """Every vehicle's frames from t = 0 to ``t_end``, in time order: (t, vehicle id, key, payload)."""
        per_vehicle = {vid: system.frames_until(t_end, rate_hz, stats_hz) for vid, system in self.systems.items()}
        out = [(t, vid, key, payload) for vid, frames in per_vehicle.items() for t, key, payload in frames]
        out.sort(key=lambda f: f[0])  # stable: at one instant, vehicles in fleet order
        return out


def fill_fleet_state(state, fleet: SyntheticFleet, t_end: float) -> None:
    """Ingest ``t_end`` seconds of every vehicle's synthetic traffic into a FleetState (receipt time = t)."""
    for t, vid, _key, payload in fleet.frames_until(t_end):
        state.ingest(vid, t, payload)
