"""PX4's flight modes, arming and land detection for the emulated quadrotor (pure: no I/O, no clock).

:class:`FlightModes` is what the GCS bridge shows a ground station as PX4's Commander and
Navigator: arming state, the navigation mode (PX4 main / sub mode, ``px4_custom_mode.h``), the
landed state of EXTENDED_SYS_STATE and the position + yaw target (N, E, D [m], yaw [rad]) the loop
is to hold.  The bridge feeds it the vehicle's telemetry (:class:`Telemetry`) and the GCS's
commands with the time ``now`` and submits :attr:`FlightModes.target` through its setpoint path
(the ground's reference shaper moves the vehicle there at bounded speed).

What it does, as PX4 does it
    * starts disarmed and landed; while disarmed the target is the landed position on the ground
      (D = 0), so the loop holds the vehicle there (attached to a vehicle that is already in air,
      it starts armed, holding where the vehicle is);
    * arm (refused while the vehicle's telemetry is not fresh), disarm only when landed unless
      forced (param2 = 21196), auto-disarm ``COM_DISARM_LAND`` s after landing and
      ``COM_DISARM_PRFLT`` s after an arm without takeoff;
    * modes TAKEOFF (→ LOITER on arrival), LOITER (hold), POSCTL (hold: no sticks here),
      OFFBOARD (needs a setpoint stream first; its loss for ``COM_OF_LOSS_T`` s is a failsafe to
      LOITER), MISSION (a runner object flies the accepted items), RTL (climb to
      ``RTL_RETURN_ALT``, return at that altitude, land, disarm), LAND (land where it is, disarm);
    * GCS link loss (no GCS frame for ``COM_DL_LOSS_T`` s) runs ``NAV_DLL_ACT`` (off, hold, return,
      land) while in air;
    * the land detector: landed after :data:`LANDED_HOLD_S` s of altitude, vertical and
      horizontal speed near zero, in air as soon as the altitude exceeds :data:`AIRBORNE_ALT_M`.

Results are MAV_RESULT codes as PX4 gives them: ACCEPTED; TEMPORARILY_REJECTED for an arming or
mode transition that is refused in the present state (PX4's ``TRANSITION_DENIED``); DENIED for a
disarm in air ("Disarming denied: not landed") and a target outside the limits; UNSUPPORTED for
a mode this emulation does not fly (manual, acro, stabilized …: there are no sticks).  Every
refusal is counted in :attr:`FlightModes.rejections` and explained in :attr:`FlightModes.events`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from wavehil.shared.mavlink import wavehil_v20 as mav  # the whole dialect: a GCS speaks common.xml

__all__ = [
    "AIRBORNE_ALT_M",
    "FORCE_DISARM",
    "LANDED_HOLD_S",
    "MODES",
    "FlightConfig",
    "FlightModes",
    "LandDetector",
    "Telemetry",
    "custom_mode",
    "mode_name",
]

#: param2 of MAV_CMD_COMPONENT_ARM_DISARM that forces a disarm in air (PX4, MAVLink common.xml).
FORCE_DISARM = 21196
#: Land detector: landed below this altitude [m] ...
LANDED_ALT_M = 0.3
#: ... with |vertical speed| and horizontal speed below these [m/s] ...
LANDED_VZ_M_S = 0.25
LANDED_VXY_M_S = 0.5
#: ... for this long [s]; in air again above this altitude [m].
LANDED_HOLD_S = 1.0
AIRBORNE_ALT_M = 0.5
#: A takeoff / RTL leg is reached within this distance of its target [m].
ARRIVAL_M = 0.3

ACCEPTED = mav.MAV_RESULT_ACCEPTED
TEMPORARILY_REJECTED = mav.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = mav.MAV_RESULT_DENIED
UNSUPPORTED = mav.MAV_RESULT_UNSUPPORTED


def custom_mode(main: int, sub: int = 0) -> int:
    """PX4's HEARTBEAT custom_mode: main mode << 16 | sub mode << 24."""
    return (main << 16) | (sub << 24)


#: The modes flown here by name: (PX4 main mode, sub mode) of px4_custom_mode.h.
MODES: dict[str, tuple[int, int]] = {
    "POSCTL": (3, 0),
    "TAKEOFF": (4, 2),
    "LOITER": (4, 3),
    "MISSION": (4, 4),
    "RTL": (4, 5),
    "LAND": (4, 6),
    "OFFBOARD": (6, 0),
}
_BY_MAIN_SUB = {v: k for k, v in MODES.items()}
#: PX4 main modes that exist but need sticks (MANUAL, ALTCTL, ACRO, STABILIZED, RATTITUDE).
_STICK_MODES = {1, 2, 5, 7, 8}


def mode_name(main: int, sub: int = 0) -> str | None:
    """The name of a flown mode, or None (AUTO without a sub mode is AUTO.LOITER, as PX4 reads it)."""
    if main == 4 and sub == 0:
        sub = 3
    return _BY_MAIN_SUB.get((main, sub if main == 4 else 0))


@dataclass(frozen=True)
class Telemetry:
    """The vehicle's state as the bridge sees it (LOCAL_POSITION_NED and ATTITUDE): m, m/s, rad."""

    n: float
    e: float
    d: float
    vn: float = 0.0
    ve: float = 0.0
    vd: float = 0.0
    yaw: float = 0.0

    @property
    def altitude(self) -> float:
        return -self.d


@dataclass
class FlightConfig:
    """The PX4 parameters the modes read (the bridge keeps them in step with its parameter table)."""

    takeoff_alt_m: float = 2.5  # MIS_TAKEOFF_ALT
    rtl_return_alt_m: float = 10.0  # RTL_RETURN_ALT
    disarm_land_s: float = 2.0  # COM_DISARM_LAND (< 0: never)
    disarm_preflight_s: float = 10.0  # COM_DISARM_PRFLT (< 0: never)
    offboard_loss_s: float = 1.0  # COM_OF_LOSS_T
    datalink_loss_s: float = 10.0  # COM_DL_LOSS_T
    datalink_action: int = 0  # NAV_DLL_ACT: 0 off, 1 hold, 2 return, 3 land


class LandDetector:
    """PX4's land detector reduced to its criteria: low, slow and still for :data:`LANDED_HOLD_S`."""

    def __init__(self) -> None:
        self.landed = True
        self._low_since: float | None = None

    def update(self, t: Telemetry, now: float) -> bool:
        if t.altitude > AIRBORNE_ALT_M:
            self.landed = False
            self._low_since = None
            return False
        still = t.altitude < LANDED_ALT_M and abs(t.vd) < LANDED_VZ_M_S and math.hypot(t.vn, t.ve) < LANDED_VXY_M_S
        if not still:
            self._low_since = None
        elif self._low_since is None:
            self._low_since = now
        if not self.landed and self._low_since is not None and now - self._low_since >= LANDED_HOLD_S:
            self.landed = True
        return self.landed


Check = Callable[[tuple[float, float, float, float]], tuple[float, float, float, float]]
RunnerFactory = Callable[[int, float], Any]


def _no_check(target: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    return target


@dataclass
class _Leg:
    """A phase of an automatic mode: RTL "climb" / "return" / "land", LAND "land", TAKEOFF "climb"."""

    name: str
    target: tuple[float, float, float, float]


@dataclass
class FlightModes:
    """See the module docstring.

    ``check`` validates a target (raises ValueError saying why not), e.g. the bridge's
    SetpointLimits; ``mission_factory(first_seq, now)`` returns a runner with
    ``step(position_ned, yaw, now)`` (the mission module's MissionRunner) or None when there is
    no mission.
    """

    config: FlightConfig = field(default_factory=FlightConfig)
    check: Check = _no_check
    mission_factory: RunnerFactory | None = None
    armed: bool = False
    mode: str = "LOITER"
    target: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        self.detector = LandDetector()
        self.telemetry: Telemetry | None = None
        self.events: list[tuple[int, str]] = []  # (MAV_SEVERITY, text) for STATUSTEXT, drained by the owner
        self.outbox: list = []  # MAVLink messages the mission runner asks to send, drained by the owner
        self.rejections: dict[str, int] = {}
        self.leg: _Leg | None = None
        self.runner: Any = None
        self.mission_landing = False
        self.speed_m_s: float | None = None  # DO_CHANGE_SPEED of the mission in effect
        self.mission_current: int | None = None  # the runner's item after its last step (taken by the owner)
        self._offboard: tuple[float, float, float, float] | None = None
        self._offboard_t = -math.inf
        self._armed_t = -math.inf
        self._took_off = False
        self._landed_t: float | None = None
        self._dl_lost = False

    # ------------------------------------------------------------------ derived state
    @property
    def landed(self) -> bool:
        return self.detector.landed

    @property
    def custom_mode(self) -> int:
        return custom_mode(*MODES[self.mode])

    @property
    def landed_state(self) -> int:
        """MAV_LANDED_STATE of EXTENDED_SYS_STATE."""
        if self.landed:
            return mav.MAV_LANDED_STATE_ON_GROUND
        if self.mode == "TAKEOFF" and self.leg is not None:
            return mav.MAV_LANDED_STATE_TAKEOFF
        if self.landing:
            return mav.MAV_LANDED_STATE_LANDING
        return mav.MAV_LANDED_STATE_IN_AIR

    @property
    def landing(self) -> bool:
        return (self.leg is not None and self.leg.name == "land") or (self.mode == "MISSION" and self.mission_landing)

    def offboard_stream_ok(self, now: float) -> bool:
        return self._offboard is not None and now - self._offboard_t <= self.config.offboard_loss_s

    # ------------------------------------------------------------------ bookkeeping
    def _refuse(self, what: str, result: int, text: str, severity: int = mav.MAV_SEVERITY_WARNING) -> int:
        self.rejections[what] = self.rejections.get(what, 0) + 1
        self.events.append((severity, text))
        return result

    def _say(self, text: str, severity: int = mav.MAV_SEVERITY_INFO) -> None:
        self.events.append((severity, text))

    def _here(self, on_ground: bool = False) -> tuple[float, float, float, float]:
        t = self.telemetry
        if t is None:
            return self.target
        return (t.n, t.e, 0.0 if on_ground else t.d, self.target[3])

    def _set_target(self, target: tuple[float, float, float, float]) -> str | None:
        """Validate and take a target; the reason when it is refused."""
        try:
            self.target = tuple(float(x) for x in self.check(target))  # type: ignore[assignment]
        except ValueError as exc:
            return str(exc)
        return None

    def _enter(self, mode: str) -> None:
        if mode != self.mode:
            self._say(f"mode {mode}")
        self.mode = mode
        self.leg = None
        if mode != "MISSION":
            self.runner = None
            self.mission_landing = False

    # ------------------------------------------------------------------ commands
    def arm(self, now: float, fresh: bool, force: bool = False) -> int:
        if self.armed:
            return ACCEPTED
        if not fresh and not force:
            return self._refuse("arm", TEMPORARILY_REJECTED, "Arming denied: no vehicle telemetry")
        if not self.landed and not force:
            return self._refuse("arm", TEMPORARILY_REJECTED, "Arming denied: not landed")
        if self.mode == "OFFBOARD" and not self.offboard_stream_ok(now):
            return self._refuse("arm", TEMPORARILY_REJECTED, "Arming denied: no offboard setpoints")
        self.armed = True
        self._armed_t = now
        self._took_off = False
        self._landed_t = None
        self._say("Armed")
        if self.mode == "OFFBOARD" and self._offboard is not None:
            self.target = self._offboard
        if self.mode == "MISSION" and self.mission_factory is not None and self.runner is None:
            self.runner = self.mission_factory(0, now)
        return ACCEPTED

    def disarm(self, now: float, force: bool = False, reason: str = "") -> int:
        if not self.armed:
            return ACCEPTED
        if not self.landed and not force:
            return self._refuse("disarm", DENIED, "Disarming denied: not landed")
        self.armed = False
        self.leg = None
        self._say(f"Disarmed{reason}")
        self._set_target(self._here(on_ground=True))
        if self.mode in ("TAKEOFF", "LAND", "RTL"):
            self._enter("LOITER")  # a finished automatic mode rests in hold
        elif self.mode == "MISSION":
            self.runner = None
            self.mission_landing = False
        return ACCEPTED

    def takeoff(self, altitude_m: float | None, yaw: float | None, now: float) -> int:
        """NAV_TAKEOFF to ``altitude_m`` above home (None: MIS_TAKEOFF_ALT)."""
        if not self.armed:
            return self._refuse("takeoff", DENIED, "Takeoff denied: disarmed, arm first")
        if self.telemetry is None:
            return self._refuse("takeoff", TEMPORARILY_REJECTED, "Takeoff denied: no position")
        alt = self.config.takeoff_alt_m if altitude_m is None or not math.isfinite(altitude_m) else altitude_m
        t = self.telemetry
        heading = t.yaw if yaw is None or not math.isfinite(yaw) else yaw  # PX4: the current heading
        why = self._set_target((t.n, t.e, -alt, heading))
        if why is not None:
            return self._refuse("takeoff", DENIED, f"Takeoff denied: {why}")
        self._enter("TAKEOFF")
        self.leg = _Leg("climb", self.target)
        return ACCEPTED

    def land(self, now: float) -> int:
        if not self.armed or self.telemetry is None:
            return self._refuse("land", TEMPORARILY_REJECTED, "Land denied: not flying")
        self._enter("LAND")
        self._set_target(self._here(on_ground=True))
        self.leg = _Leg("land", self.target)
        return ACCEPTED

    def rtl(self, now: float) -> int:
        if not self.armed or self.telemetry is None or self.landed:
            return self._refuse("rtl", TEMPORARILY_REJECTED, "Return denied: not flying")
        t = self.telemetry
        alt = max(t.altitude, self.config.rtl_return_alt_m)
        why = self._set_target((t.n, t.e, -alt, self.target[3]))
        if why is not None:  # RTL_RETURN_ALT above the limits: return at the current altitude
            self._set_target((t.n, t.e, t.d, self.target[3]))
        self._enter("RTL")
        self.leg = _Leg("climb", self.target)
        return ACCEPTED

    def hold(self, now: float, mode: str = "LOITER") -> int:
        """AUTO.LOITER (or POSCTL): hold where the vehicle is (on the ground when landed)."""
        self._enter(mode)
        if self.armed and not self.landed:
            self._set_target(self._here())
        else:
            self._set_target(self._here(on_ground=True))
        return ACCEPTED

    def offboard(self, now: float) -> int:
        if not self.offboard_stream_ok(now):
            return self._refuse(
                "offboard", TEMPORARILY_REJECTED, "Offboard denied: stream setpoints first (PX4's offboard contract)"
            )
        self._enter("OFFBOARD")
        if self.armed and self._offboard is not None:
            self._set_target(self._offboard)
        return ACCEPTED

    def mission(self, first_seq: int, now: float) -> int:
        runner = self.mission_factory(first_seq, now) if self.mission_factory is not None else None
        if runner is None:
            return self._refuse("mission", TEMPORARILY_REJECTED, "Mission denied: no valid mission uploaded")
        self._enter("MISSION")
        self.runner = runner
        self.mission_landing = False
        return ACCEPTED

    def set_mode(self, main: int, sub: int, now: float, first_seq: int = 0) -> int:
        """MAV_CMD_DO_SET_MODE with PX4's main / sub mode (param2 / param3)."""
        name = mode_name(main, sub)
        if name is None:
            what = "stick mode" if main in _STICK_MODES else "unknown mode"
            return self._refuse(
                "set_mode", UNSUPPORTED, f"Mode {main}/{sub} not supported ({what}: no sticks on this emulation)"
            )
        if name == self.mode:
            return ACCEPTED
        if name == "TAKEOFF":
            return self.takeoff(None, None, now)
        if name == "LAND":
            return self.land(now)
        if name == "RTL":
            return self.rtl(now)
        if name == "OFFBOARD":
            return self.offboard(now)
        if name == "MISSION":
            return self.mission(first_seq, now)
        return self.hold(now, name)

    def offboard_setpoint(self, target: tuple[float, float, float, float], now: float) -> str | None:
        """A GCS position + yaw setpoint: recorded for the stream check, flown in OFFBOARD."""
        try:
            checked = tuple(float(x) for x in self.check(target))
        except ValueError as exc:
            self.rejections["setpoint"] = self.rejections.get("setpoint", 0) + 1
            return str(exc)
        self._offboard = checked  # type: ignore[assignment]
        self._offboard_t = now
        if self.mode == "OFFBOARD" and self.armed:
            self.target = self._offboard  # type: ignore[assignment]
        return None

    # ------------------------------------------------------------------ the cycle
    def update(self, telemetry: Telemetry | None, now: float, gcs_last: float | None = None) -> None:
        """One cycle: land detection, legs, failsafes, auto-disarm, the mission runner."""
        if telemetry is not None and self.telemetry is None and telemetry.altitude > AIRBORNE_ALT_M:
            # attached to a vehicle that is already flying (a bridge started against a running loop):
            # it is armed and in air; hold where it is rather than pull it down to home
            self.telemetry = telemetry
            self.armed, self._took_off, self._armed_t = True, True, now
            self.detector.landed = False
            self.target = (telemetry.n, telemetry.e, telemetry.d, telemetry.yaw)
            self._say("Vehicle already in air: armed, holding", mav.MAV_SEVERITY_WARNING)
        if telemetry is not None:
            self.telemetry = telemetry
            was_landed = self.landed
            landed = self.detector.update(telemetry, now)
            if not landed:
                self._took_off = True
                self._landed_t = None
            elif not was_landed:
                self._landed_t = now
                self._say("Landing detected")
        if not self.armed:
            return
        t = self.telemetry
        cfg = self.config
        if self.landed:
            if self._landed_t is not None and cfg.disarm_land_s >= 0 and now - self._landed_t >= cfg.disarm_land_s:
                self.disarm(now, reason=" after landing")
                return
            if (
                not self._took_off
                and cfg.disarm_preflight_s >= 0
                and now - self._armed_t >= cfg.disarm_preflight_s
                and self.mode != "TAKEOFF"
                and not (self.mode == "MISSION" and self.runner is not None)
            ):
                self.disarm(now, reason=": no takeoff (COM_DISARM_PRFLT)")
                return
        if self.mode == "OFFBOARD" and not self.offboard_stream_ok(now):
            self._say("Failsafe: offboard setpoints lost, holding", mav.MAV_SEVERITY_CRITICAL)
            self.hold(now)
        self._datalink(now, gcs_last)
        if t is None:
            return
        if self.mode == "MISSION" and self.runner is not None:
            self._mission_step(t, now)
        elif self.leg is not None:
            self._advance_leg(t)

    def _datalink(self, now: float, gcs_last: float | None) -> None:
        if gcs_last is None:
            return
        lost = now - gcs_last > self.config.datalink_loss_s
        if not lost:
            if self._dl_lost:
                self._say("GCS connection regained")
            self._dl_lost = False
            return
        if self._dl_lost:
            return
        self._dl_lost = True
        action = self.config.datalink_action
        if action == 0 or self.landed:
            self._say("GCS connection lost", mav.MAV_SEVERITY_WARNING)
            return
        name = {1: "holding", 2: "returning", 3: "landing"}.get(action, "holding")
        self._say(f"Failsafe: GCS connection lost, {name}", mav.MAV_SEVERITY_CRITICAL)
        if action == 2 and self.rtl(now) == ACCEPTED:
            return
        if action == 3:
            self.land(now)
            return
        self.hold(now)

    def _advance_leg(self, t: Telemetry) -> None:
        leg = self.leg
        assert leg is not None
        here = (t.n, t.e, t.d)
        if leg.name == "land":
            return  # the land detector ends it
        if math.dist(here, leg.target[:3]) >= ARRIVAL_M:
            return
        if self.mode == "TAKEOFF":
            self._enter("LOITER")  # PX4 switches to hold once the takeoff altitude is reached
            self._say("Takeoff complete, holding")
        elif self.mode == "RTL" and leg.name == "climb":
            self._set_target((0.0, 0.0, leg.target[2], self.target[3]))
            self.leg = _Leg("return", self.target)
        elif self.mode == "RTL" and leg.name == "return":
            self._set_target((0.0, 0.0, 0.0, self.target[3]))
            self.leg = _Leg("land", self.target)
            self._say("RTL: landing at home")

    def _mission_step(self, t: Telemetry, now: float) -> None:
        step = self.runner.step((t.n, t.e, t.d), t.yaw, now)
        self.mission_current = int(getattr(self.runner, "current", 0))  # before an RTL item drops the runner
        self.outbox.extend(step.messages)
        self.speed_m_s = step.speed_m_s
        if step.target is not None:
            why = self._set_target(tuple(step.target))  # type: ignore[arg-type]
            if why is not None:
                self._say(f"Mission target refused: {why}, holding", mav.MAV_SEVERITY_CRITICAL)
                self.hold(now)
                return
        if step.action == "land":
            if not self.mission_landing:
                self._say("Mission: landing")
            self.mission_landing = True
            if step.target is None:
                self._set_target(self._here(on_ground=True))
        elif step.action == "rtl":
            self.rtl(now)
        else:
            self.mission_landing = False
