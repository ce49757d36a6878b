"""The ground station's per-tick logic, pure: one object that the simulator and the real-time process both drive.

A :class:`GroundNode` owns the uplink receiver, the compensator (the wave port of the strictly output
passive lag, :class:`~wavehil.groundstation.compensator.WaveCompensator`, or the non-passive baseline),
the setpoint schedule x_d(t) with its limits, live mode switches, the energy ledger of what it sent,
validation of what it takes in and every counter.  No sockets, no clocks, no threads.

Per network tick j (t_j = j·T_N) :meth:`GroundNode.tick` takes the frames delivered since the last
tick (uplink waves, setpoints, mode switches), lets the receiver emit u_c(j), solves the algebraic
loop of the compensator with (17) against the IPES reference r_c(j) = −(1/√T_N)∫x_d over the period
(passive) — or forms y_c = H(v̄ − x_d(t_j)) (naive) — and returns the one downlink frame.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from wavehil.shared.baseline import NaiveCompensator
from wavehil.shared.config import FreshnessWindow, LoopConfig
from wavehil.shared.mavcodes import controller_name, receiver_name
from wavehil.shared.mavendpoint import MavEndpoint
from wavehil.shared.options import ControllerKind
from wavehil.shared.packets import RejectCounter, TickOutput, WaveCodec, WaveSender, decode_wave
from wavehil.shared.receivers import Receiver, ReceiverPolicy, make_receiver, offer
from wavehil.shared.samples import Direction

from .compensator import WaveCompensator
from .setpoint import SetpointLimits, SetpointSchedule, ipes_reference_values
from .shaper import ReferenceShaper, ShaperLimits, dc_compensation

CHANNELS = 4
#: Tags of the frames a ground station takes in.
WAVE, SETPOINT, MODE = "up", "setpoint", "mode"
#: How long after its first tick a station may still start its shaper at the vehicle's pose [s].
RESUME_WINDOW_S = 1.0
#: SET_POSITION_TARGET_LOCAL_NED type_mask bits: x, y, z ignored (0..2) and yaw ignored (10).
_POSITION_BITS, _YAW_IGNORED_BIT = 0b111, 1 << 10
_PASSIVE, _UP = ControllerKind.PASSIVE, Direction.UP  # looked up once, not per tick
#: The open port's wave (17): u_c = 0, y_c = 0 → v_c = 0.
_ZERO_WAVE = (0.0,) * CHANNELS

__all__ = ["CHANNELS", "GroundNode", "MODE", "SETPOINT", "WAVE"]


class GroundNode:
    """The ground-station side of the loop, given its configuration, a wave codec and a MAVLink endpoint.

    ``setpoints``: the schedule x_d(t) (from the command line or a scenario; live setpoints are added
    to it after passing ``limits``).  ``endpoint`` parses setpoint and mode messages; without one
    such frames are counted as ``foreign_message``.  ``max_lead_ticks`` as in
    :class:`~wavehil.vehicle.node.VehicleNode`, and so is ``incarnation``.
    """

    def __init__(
        self,
        config: LoopConfig,
        codec: WaveCodec,
        endpoint: MavEndpoint | None = None,
        vehicle_id: int = 1,
        setpoints: SetpointSchedule | None = None,
        limits: SetpointLimits | None = None,
        max_lead_ticks: int | None = None,
        incarnation: int = 0,
    ) -> None:
        self.config = config
        self.codec = codec
        self.endpoint = endpoint
        self.vehicle_id = vehicle_id
        self.max_lead_ticks = max_lead_ticks
        self.period_s = config.period_s
        self.gains = config.gains
        self.method = config.discretisation.value
        self.controller = config.controller
        self.policy = config.receiver
        self.epsilon = config.scattering_gain
        self.schedule = setpoints if setpoints is not None else SetpointSchedule(np.zeros(4))
        self.limits = limits if limits is not None else SetpointLimits()
        self.rejects = RejectCounter()
        self.setpoint_rejects = 0
        self.sender = WaveSender(codec, vehicle_id, Direction.DOWN, self.period_s, self.rejects, incarnation)
        self.ticks = 0
        self.vehicle_seen = False
        self._silence_warning_tick = int(round(3.0 / self.period_s))
        self.uplink = FreshnessWindow(self.period_s, config.failsafe_window_s, config.failsafe_after_s)
        self.paused = False  # the lag is paused while the uplink is silent
        self.pauses = 0
        self.shaper = self._make_shaper()
        self._last_tick = 0
        # the DC compensation per axis and −√T_N of the IPES reference, once, as Python floats
        self._dc_factor: list[float] = dc_compensation(config.epsilon_b).tolist()
        self._neg_root_period = float(-np.sqrt(self.period_s))
        self._shaped_tick: int | None = None  # the next tick the shaper steps
        start = self.schedule.start.tolist()
        self._shaped: tuple[list[float], list[float]] = (start, start)  # (x_s(t_j), mean over the period)
        # the last r_c made from a shaped reference: (the shaper's list it was made from, passive, r_c);
        # a shaper at rest hands out the same lists every tick, so r_c is made once
        self._shaped_rc: tuple[object, bool, list[float]] = ((), False, [])
        self._reference_array: tuple[object, np.ndarray] = ((), np.zeros(0))  # (x_s list, its array)
        self.compensator: WaveCompensator | NaiveCompensator  # by the controller; set by _build_loop
        self.rx: Receiver
        self._build_loop()

    @property
    def passive(self) -> bool:
        return self.controller is ControllerKind.PASSIVE

    def _build_loop(self, previous: Receiver | None = None) -> None:
        if self.passive:
            self.compensator = WaveCompensator(self.gains, self.period_s, self.epsilon, CHANNELS, method=self.method)
            self.rx = make_receiver(self.policy, CHANNELS, self.config.playout_ticks)
        else:
            # the baseline holds whatever arrived last: the ordinary networked PI loop
            self.compensator = NaiveCompensator(self.gains, self.period_s, CHANNELS, method=self.method)
            self.rx = make_receiver(ReceiverPolicy.HOLD_LAST, CHANNELS, self.config.playout_ticks).book_apart()
        if previous is not None:
            self.rx.inherit(previous, apart=not self.passive)  # one ledger across live switches: nothing credited twice

    def warm_up(self) -> None:
        """Load (on a first run: compile) the compensator's kernels now, on a throwaway copy, not after t = 0."""
        WaveCompensator(self.gains, self.period_s, self.epsilon, CHANNELS, method=self.method).step(
            np.zeros(CHANNELS), np.zeros(CHANNELS)
        )

    # ------------------------------------------------------------------ inputs
    def take_setpoint(self, msg: Any, t: float, events: list[str]) -> None:
        """A SET_POSITION_TARGET_LOCAL_NED: position + yaw within the limits, from time t on."""
        # msg (here and in apply_mode): a pymavlink message object, untyped (fields are generated attributes)
        if msg.target_system not in (0, self.vehicle_id):
            self.setpoint_rejects += 1
            return
        if (msg.type_mask & _POSITION_BITS) != 0 or (msg.type_mask & _YAW_IGNORED_BIT):
            self.setpoint_rejects += 1
            events.append("ground: setpoint without position+yaw ignored")
            return
        try:
            value = self.limits.check((msg.x, msg.y, msg.z, msg.yaw), self.schedule.value_at(t))
        except ValueError as exc:
            self.setpoint_rejects += 1
            events.append(f"ground: rejected: {exc}")
            return
        self.schedule.add(t, value)
        events.append(f"ground: setpoint {value[0]:.2f},{value[1]:.2f},{value[2]:.2f},{value[3]:.2f}")

    def apply_mode(self, msg: Any, events: list[str]) -> None:
        """A WAVEHIL_MODE message: switch controller, receiver and/or ε live (255 / NaN: unchanged)."""
        if msg.vehicle_id != self.vehicle_id:
            self.rejects.add("wrong_vehicle")
            return
        if msg.controller != 255:
            self.controller = ControllerKind(controller_name(msg.controller))
        if msg.receiver != 255:
            self.policy = ReceiverPolicy(receiver_name(msg.receiver))
        if msg.epsilon == msg.epsilon and msg.epsilon > 0:
            self.epsilon = float(msg.epsilon)
        self._build_loop(previous=self.rx)
        events.append(f"ground: mode {self.controller.value}/{self.rx.policy.value} ε={self.epsilon:g}")

    def apply_shaper_param(self, msg: Any, events: list[str]) -> None:
        """A PARAM_SET on the mode key: ``SHAPE_SPEED_H`` / ``SHAPE_SPEED_V`` [m/s] set the reference
        shaper's speed limits live (the GCS bridge's MPC_XY_VEL_MAX / MPC_Z_VEL_MAX_*)."""
        if msg.target_system not in (0, self.vehicle_id):
            self.rejects.add("wrong_vehicle")
            return
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode("ascii", "replace")
        name = name.rstrip("\x00")
        value = float(msg.param_value)
        field = {"SHAPE_SPEED_H": "horizontal_speed", "SHAPE_SPEED_V": "vertical_speed"}.get(name)
        if field is None or not (value > 0 and value != float("inf")):
            self.rejects.add("bad_param")
            events.append(f"ground: {name}={value!r} ignored (SHAPE_SPEED_H / SHAPE_SPEED_V > 0 only)")
            return
        if self.shaper is None:
            events.append(f"ground: no reference shaper in this loop, {name} ignored")
            return
        limits = dataclasses.replace(self.shaper.limits, **{field: value})
        self.shaper.set_limits(limits)
        events.append(
            f"ground: shaper {limits.horizontal_speed:g} m/s horizontal, {limits.vertical_speed:g} m/s vertical"
        )

    # ------------------------------------------------------------------ tick
    def tick(self, j: int, t: float, delivered: Iterable[tuple[str, bytes]]) -> TickOutput:
        out = TickOutput()
        events = out.events
        fresh = 0
        for tag, payload in delivered:
            if tag == WAVE:
                packet = decode_wave(self.codec, payload, self.vehicle_id, _UP, j, self.max_lead_ticks, self.rejects)
                if packet is None:
                    continue
                offer(self.rx, packet, "ground: vehicle restarted", events)
                out.accepted.append(packet.seq)
                self.vehicle_seen = True
                fresh += 1
            elif tag in (SETPOINT, MODE) and self.endpoint is not None:
                for msg in self.endpoint.parse(payload):
                    kind = msg.get_type()
                    if tag == SETPOINT and kind == "SET_POSITION_TARGET_LOCAL_NED":
                        self.take_setpoint(msg, t, events)
                    elif tag == MODE and kind == "WAVEHIL_MODE":
                        self.apply_mode(msg, events)
                    elif tag == MODE and kind == "PARAM_SET":
                        self.apply_shaper_param(msg, events)
                    else:
                        self.rejects.add("foreign_message")
            else:
                self.rejects.add("foreign_message")
        received = self.rx.tick_values(j)  # a list of floats: what the compensator's step_values takes
        self._last_tick = j
        passive = self.controller is _PASSIVE  # after the frames: a mode message may have switched it
        # the uplink's silence (see _pause): the window records every tick once the vehicle was seen
        if self.vehicle_seen:
            uplink = self.uplink
            uplink.record(fresh)
            silent = passive and uplink.outage
        else:
            silent = False
        if silent or self.paused:
            self._pause(silent, events)
        reference: Sequence[float]
        if silent:
            command: Sequence[float] | np.ndarray = _ZERO_WAVE
        else:
            compensator = self.compensator
            if self.shaper is not None:
                if self._shaped_tick == j:  # _shape's common case in line: the tick after the last one shaped
                    self._shaped = shaped = self.shaper.step_values(self.schedule.value_tuple(j * self.period_s))
                    self._shaped_tick = j + 1
                else:
                    shaped = self._shape(j)
                now, mean = shaped
                source, was_passive, reference = self._shaped_rc
                if source is not (mean if passive else now) or was_passive is not passive:
                    # the shaped reference, scaled so that the loop's steady state is exact (docs/theory.md §2.6):
                    # dc · (−√T_N · mean) (passive) or dc · x_s(t_j), per axis, in the arrays' order of operations
                    if passive:
                        nrp = self._neg_root_period
                        reference = [f * (nrp * m) for f, m in zip(self._dc_factor, mean, strict=True)]
                        self._shaped_rc = (mean, passive, reference)
                    else:
                        reference = [f * x for f, x in zip(self._dc_factor, now, strict=True)]
                        self._shaped_rc = (now, passive, reference)
            elif passive:
                reference = ipes_reference_values(self.schedule, j, self.period_s)
            else:
                reference = self.schedule.value_tuple(j * self.period_s)
            if type(compensator) is WaveCompensator or type(compensator) is NaiveCompensator:
                command = compensator.step_values(received, reference)
            else:  # any other compensator (a test's stand-in) takes arrays
                command = compensator.step(received, reference)
        frame = self.sender.frame(j, t, command, passive)
        if frame is not None:
            out.frames.append(frame)
        self.ticks += 1
        if not self.vehicle_seen and j == self._silence_warning_tick:
            events.append("ground: no uplink from the vehicle after 3 s")
        return out

    def _pause(self, silent: bool, events: list[str]) -> None:
        """Pause the lag while the uplink is silent (passive loop; docs/theory.md §7.1).

        After a silence of the uplink that its recent loss rate makes improbable
        (:class:`~wavehil.shared.config.FreshnessWindow`, at most ``failsafe_after_s``) — a
        blackout, or a vehicle flying its failsafe, which sends no waves — the controller port is left open: the lag
        does not step (its state does not integrate against u_c = 0) and the ground sends the
        zero wave, which carries no energy and tells the vehicle that the ground is paused.
        The first fresh sample resumes the lag where it stopped.

        :meth:`tick` decides ``silent`` (passive, the vehicle seen, the uplink window's outage) and
        calls this when the uplink is silent or was at the last tick: it counts a new pause and
        tells of a pause and of a resume.
        """
        if silent and not self.paused:
            self.pauses += 1
            events.append(f"ground: uplink silent for {self.uplink.silent_ticks * self.period_s:.2f} s, lag paused")
        elif self.paused and not silent:
            events.append("ground: uplink back, lag resumed")
        self.paused = silent

    # ------------------------------------------------------------------ reference
    def _make_shaper(self) -> ReferenceShaper | None:
        cfg = self.config
        if not cfg.shaper:
            return None
        limits = ShaperLimits.of(cfg)
        return ReferenceShaper(limits, self.period_s, self.schedule.start)

    def _shape(self, j: int) -> tuple[list[float], list[float]]:
        """The shaped reference x_s(t_j) and its mean over [t_j, t_j+1), stepping the shaper through skipped ticks.

        Python floats, the shaper's own lists (:meth:`ReferenceShaper.step_values`): read, not changed.
        """
        shaper = self.shaper
        assert shaper is not None
        k = self._shaped_tick
        if k is None:
            k = self._shaped_tick = j  # the first tick this node runs (a shared epoch need not start at 0)
            # A late first tick is no sign of a restart (a loaded machine starts the loop late too):
            # the shaper always starts at the schedule's start, so no step is ever commanded unshaped.
        if k <= j:
            target, period = self.schedule.value_tuple, self.period_s
            while k <= j:
                self._shaped = shaper.step_values(target(k * period))
                k = self._shaped_tick = k + 1
        return self._shaped  # a repeated or earlier tick: the last reference again

    @property
    def resume_open(self) -> bool:
        """Whether :meth:`resume_reference` can still take the vehicle's pose: a shaper, in the first second."""
        return self.shaper is not None and self.ticks * self.period_s < RESUME_WINDOW_S

    def resume_reference(self, t: float, position: ArrayLike, velocity: ArrayLike | None = None) -> bool:
        """Start the shaper where the vehicle is, not at the schedule's start; in the first second only.

        A restarted ground station has lost its predecessor's shaped reference.  Started at the
        schedule's start it would fly the whole profile again, dragging a vehicle that hovers at
        its target back towards the start (0.70 m measured).  ``position`` is the vehicle's
        N, E, D [m] and yaw [rad] from its telemetry (yaw is unwrapped next to the schedule's
        yaw x_d(t), so the shaper turns the short way); ``velocity`` its N, E, D, yaw rate (default
        at rest).  The telemetry may come a few ticks after the station's first (its session is
        still connecting), so this is accepted during the first second of ticks
        (:data:`RESUME_WINDOW_S`): from then on the shaper flies from the vehicle's pose.  Only the
        reference's state changes: the shaper stays outside the passive loop (docs/theory.md §2.5).
        Returns False (and changes nothing) if there is no shaper, the window has passed, or a
        value is not finite.
        """
        shaper = self.shaper
        if shaper is None or not self.resume_open:
            return False
        p = np.asarray(position, dtype=np.float64).reshape(4).copy()
        v = np.zeros(4) if velocity is None else np.asarray(velocity, dtype=np.float64).reshape(4)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
            return False
        target_yaw = float(self.schedule.value_at(t)[3])
        p[3] = target_yaw + math.remainder(p[3] - target_yaw, math.tau)
        shaper.set_state(p.tolist(), v.tolist())
        self._shaped = (p.tolist(), p.tolist())
        return True

    @property
    def reference(self) -> np.ndarray:
        """The position/yaw reference the loop is commanded at the last tick: x_s(t_j), or x_d(t_j) unshaped."""
        if self.shaper is None:
            return self.schedule.value_at(max(self._last_tick, 0) * self.period_s)
        now = self._shaped[0]
        made_from, array = self._reference_array
        if made_from is not now:  # a new x_s(t_j); a shaper at rest hands out the same list every tick
            array = np.array(now)
            array.flags.writeable = False  # one array per x_s(t_j), shared by every reader: not to be changed
            self._reference_array = (now, array)
        return array

    def reference_values(self) -> list[float]:
        """:attr:`reference` as Python floats, its array's elements (a per-tick reader's, no array made).

        With a shaper, the shaper's own list x_s(t_j): read it, do not change it."""
        if self.shaper is None:
            values: list[float] = self.reference.tolist()
            return values
        return self._shaped[0]

    # ------------------------------------------------------------------ state
    @property
    def up_emitted_energy(self) -> float:
        """Energy the uplink receivers emitted so far (one ledger, kept across live switches)."""
        return self.rx.wave_ledger.emitted

    @property
    def sent_energy(self) -> float:
        """E_s: the cumulative energy of the samples sent."""
        return self.sender.sent_energy

    @property
    def sent(self) -> int:
        """Samples sent."""
        return self.sender.sent
