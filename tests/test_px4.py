"""PX4 behaviour of the GCS bridge: flight modes, parameters, battery (unit) and MAVSDK flying it (system).

The unit tests drive the pure pieces (wavehil.app.gcs.flightmode, .params, .battery) with
telemetry and times given by hand: no sockets, no clocks.  The system tests run ``wavehil up
--gcs udp:127.0.0.1:PORT`` and fly it with MAVSDK (pip ``mavsdk``, the native binding: no
mavsdk_server, it runs offline), every wait bounded and on a condition.
"""

from __future__ import annotations

import math
import os
import struct
import subprocess
import sys
import time
from types import SimpleNamespace

import numpy as np
import pytest

from tests.support import free_base_port, leftover
from wavehil.app.gcs.battery import Battery, BatteryConfig
from wavehil.app.gcs.flightmode import FORCE_DISARM, LANDED_HOLD_S, FlightConfig, FlightModes, Telemetry, custom_mode
from wavehil.app.gcs.params import INT32, PARAM_INDEX, PARAMS, REAL32, decode_value, encode_value
from wavehil.groundstation.setpoint import SetpointLimits
from wavehil.shared.mavlink import wavehil_v20 as mav

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PY = sys.executable
OK, TEMP, DENIED, UNSUPPORTED = (
    mav.MAV_RESULT_ACCEPTED,
    mav.MAV_RESULT_TEMPORARILY_REJECTED,
    mav.MAV_RESULT_DENIED,
    mav.MAV_RESULT_UNSUPPORTED,
)


# --------------------------------------------------------------------------- flight modes (pure)
def machine(**config) -> FlightModes:
    limits = SetpointLimits(50.0, 30.0, -5.0, 100.0)
    return FlightModes(config=FlightConfig(**config), check=lambda t: limits.check(t))


def fly(fm: FlightModes, now: float, n=0.0, e=0.0, d=0.0, vd=0.0, yaw=0.0, seconds=0.0, dt=0.1) -> float:
    """Feed constant telemetry for ``seconds`` (at least one sample); returns the time after."""
    t = now
    while True:
        fm.update(Telemetry(n, e, d, 0.0, 0.0, vd, yaw), t)
        if t - now >= seconds:
            return t
        t += dt


def texts(fm: FlightModes) -> str:
    return " | ".join(text for _, text in fm.events)


def test_starts_disarmed_landed_and_holds_on_the_ground():
    fm = machine()
    t = fly(fm, 0.0)
    assert not fm.armed and fm.landed and fm.mode == "LOITER"
    assert fm.target == (0.0, 0.0, 0.0, 0.0)  # home on the ground
    assert fm.landed_state == mav.MAV_LANDED_STATE_ON_GROUND
    assert fm.custom_mode == custom_mode(4, 3)
    # no takeoff, land or return while disarmed; each refusal counted and explained
    assert fm.takeoff(None, None, t) == DENIED
    assert fm.rtl(t) == TEMP and fm.land(t) == TEMP
    assert fm.rejections == {"takeoff": 1, "rtl": 1, "land": 1}
    assert "Takeoff denied: disarmed" in texts(fm)
    assert fm.target == (0.0, 0.0, 0.0, 0.0) and not fm.armed


def test_attached_to_a_flying_vehicle_it_holds_there():
    fm = machine()
    fm.update(Telemetry(3.0, -2.0, -4.0, yaw=0.5), 0.0)
    assert fm.armed and not fm.landed and fm.mode == "LOITER" and fm.target == (3.0, -2.0, -4.0, 0.5)
    assert fm.landed_state == mav.MAV_LANDED_STATE_IN_AIR and "already in air" in texts(fm)


def test_arm_is_refused_without_fresh_telemetry():
    fm = machine()
    fly(fm, 0.0)
    assert fm.arm(1.0, fresh=False) == TEMP and not fm.armed
    assert "Arming denied" in texts(fm)
    assert fm.arm(1.0, fresh=True) == OK and fm.armed
    assert fm.arm(1.0, fresh=True) == OK  # already armed: accepted, as PX4 does


def test_takeoff_to_hold_land_and_auto_disarm():
    fm = machine(disarm_land_s=2.0)
    t = fly(fm, 0.0)
    fm.arm(t, fresh=True)
    assert fm.takeoff(None, None, t) == OK  # NaN altitude: MIS_TAKEOFF_ALT (2.5 m)
    assert fm.mode == "TAKEOFF" and fm.target == (0.0, 0.0, -2.5, 0.0)
    assert fm.landed_state == mav.MAV_LANDED_STATE_ON_GROUND  # still on the ground
    t = fly(fm, t + 0.1, d=-1.0, vd=-1.0)
    assert not fm.landed and fm.landed_state == mav.MAV_LANDED_STATE_TAKEOFF
    t = fly(fm, t + 0.1, d=-2.45)  # within 0.3 m: PX4 switches to hold
    assert fm.mode == "LOITER" and fm.landed_state == mav.MAV_LANDED_STATE_IN_AIR
    # disarm in air: denied; forced (21196): accepted
    assert fm.disarm(t) == DENIED and fm.armed and "not landed" in texts(fm)
    assert fm.land(t) == OK and fm.mode == "LAND" and fm.target == (0.0, 0.0, 0.0, 0.0)
    assert fm.landed_state == mav.MAV_LANDED_STATE_LANDING
    t = fly(fm, t + 0.1, d=-0.1, vd=0.4)  # still descending fast: not landed
    assert not fm.landed
    t = fly(fm, t + 0.1, d=-0.05, seconds=LANDED_HOLD_S + 0.05)  # low and still for 1 s: landed
    assert fm.landed and fm.armed and fm.landed_state == mav.MAV_LANDED_STATE_ON_GROUND
    t = fly(fm, t + 0.1, d=-0.05, seconds=2.0)  # COM_DISARM_LAND later: disarmed
    assert not fm.armed and fm.mode == "LOITER"
    assert "Disarmed after landing" in texts(fm)


def test_do_set_mode_auto_land_lands_where_it_is_and_disarms():
    """DO_SET_MODE AUTO.LAND (main 4, sub 6) as a GCS sends it: the same landing as MAV_CMD_NAV_LAND,
    at the vehicle's position, then COM_DISARM_LAND's disarm."""
    fm = machine(disarm_land_s=1.0)
    t = fly(fm, 0.0)
    fm.arm(t, fresh=True)
    assert fm.takeoff(None, None, t) == OK
    t = fly(fm, t + 0.1, d=-2.45)  # at the takeoff altitude: hold
    t = fly(fm, t + 0.1, n=1.0, e=2.0, d=-2.4)  # and somewhere else when the GCS asks to land
    assert fm.mode == "LOITER"
    assert fm.set_mode(4, 6, t) == OK and fm.mode == "LAND" and fm.custom_mode == custom_mode(4, 6)
    assert fm.target[:3] == (1.0, 2.0, 0.0) and fm.landed_state == mav.MAV_LANDED_STATE_LANDING
    t = fly(fm, t + 0.1, n=1.0, e=2.0, d=-0.05, seconds=LANDED_HOLD_S + 1.1)
    assert fm.landed and not fm.armed and "Disarmed after landing" in texts(fm)


def test_forced_disarm_and_preflight_disarm():
    fm = machine(disarm_preflight_s=10.0)
    t = fly(fm, 0.0)
    fm.arm(t, fresh=True)
    fm.takeoff(3.0, None, t)
    t = fly(fm, t + 0.1, d=-3.0)
    assert fm.disarm(t, force=True) == OK and not fm.armed
    assert fm.target[2] == 0.0  # the loop puts it down where it is
    fm2 = machine(disarm_preflight_s=10.0)
    t = fly(fm2, 0.0)
    fm2.arm(t, fresh=True)
    t = fly(fm2, t, seconds=9.5)
    assert fm2.armed
    t = fly(fm2, t + 0.1, seconds=0.6)
    assert not fm2.armed and "COM_DISARM_PRFLT" in texts(fm2)
    assert FORCE_DISARM == 21196


def test_do_set_mode_offboard_needs_a_stream_first():
    fm = machine(offboard_loss_s=1.0)
    t = fly(fm, 0.0)
    assert fm.set_mode(6, 0, t) == TEMP and fm.mode == "LOITER"  # no stream yet
    assert fm.offboard_setpoint((1.0, 2.0, -3.0, 0.5), t) is None
    assert fm.target == (0.0, 0.0, 0.0, 0.0)  # recorded, not flown
    assert fm.set_mode(6, 0, t) == OK and fm.mode == "OFFBOARD" and fm.custom_mode == custom_mode(6)
    assert fm.target == (0.0, 0.0, 0.0, 0.0)  # disarmed: still on the ground
    assert fm.arm(t, fresh=True) == OK and fm.target == (1.0, 2.0, -3.0, 0.5)
    for k in range(5):
        fm.offboard_setpoint((1.0, 2.0 + k, -3.0, 0.5), t + 0.1 * k)
        t = fly(fm, t + 0.1 * k, d=-1.0)
    assert fm.mode == "OFFBOARD" and fm.target == (1.0, 6.0, -3.0, 0.5)
    # a setpoint outside the limits is refused and not flown
    assert "geofence" in fm.offboard_setpoint((60.0, 0.0, -3.0, 0.0), t)
    assert fm.target == (1.0, 6.0, -3.0, 0.5)
    # the stream stops: after COM_OF_LOSS_T the failsafe holds where the vehicle is
    t = fly(fm, t + 0.1, n=1.0, e=5.0, d=-2.9, seconds=1.5)
    assert fm.mode == "LOITER" and fm.target == (1.0, 5.0, -2.9, 0.5)
    assert "offboard setpoints lost" in texts(fm)


def test_rtl_climbs_returns_lands_and_disarms():
    fm = machine(rtl_return_alt_m=5.0, disarm_land_s=0.5)
    t = fly(fm, 0.0)
    fm.arm(t, fresh=True)
    fm.takeoff(2.0, None, t)
    t = fly(fm, t + 0.1, n=4.0, e=-3.0, d=-2.0)
    assert fm.set_mode(4, 5, t) == OK and fm.mode == "RTL"  # DO_SET_MODE AUTO.RTL
    assert fm.target[:3] == (4.0, -3.0, -5.0)  # climb first, where it is
    t = fly(fm, t + 0.1, n=4.0, e=-3.0, d=-4.9)
    assert fm.target[:3] == (0.0, 0.0, -5.0)  # then home at RTL_RETURN_ALT
    assert fm.landed_state == mav.MAV_LANDED_STATE_IN_AIR
    t = fly(fm, t + 0.1, d=-5.0)
    assert fm.target[:3] == (0.0, 0.0, 0.0) and fm.landed_state == mav.MAV_LANDED_STATE_LANDING
    t = fly(fm, t + 0.1, d=-0.02, seconds=LANDED_HOLD_S + 0.6)
    assert fm.landed and not fm.armed and fm.mode == "LOITER"
    # above RTL_RETURN_ALT it returns at its own altitude
    fm = machine(rtl_return_alt_m=5.0)
    t = fly(fm, 0.0)
    fm.arm(t, fresh=True)
    fm.takeoff(8.0, None, t)
    t = fly(fm, t + 0.1, n=1.0, d=-8.0)
    fm.rtl(t)
    assert fm.target[:3] == (1.0, 0.0, -8.0)


def test_unsupported_modes_and_hold():
    fm = machine()
    t = fly(fm, 0.0)
    for main in (1, 2, 5, 7, 8, 42):  # MANUAL, ALTCTL, ACRO, STABILIZED, RATTITUDE, nonsense
        assert fm.set_mode(main, 0, t) == UNSUPPORTED
    assert fm.rejections["set_mode"] == 6 and fm.mode == "LOITER"
    assert fm.set_mode(4, 4, t) == TEMP and "no valid mission" in texts(fm)  # no mission uploaded
    fm.arm(t, fresh=True)
    fm.takeoff(3.0, None, t)
    t = fly(fm, t + 0.1, n=2.0, d=-3.0)
    assert fm.set_mode(3, 0, t) == OK and fm.mode == "POSCTL" and fm.target[:3] == (2.0, 0.0, -3.0)
    assert fm.set_mode(4, 3, t) == OK and fm.mode == "LOITER"


def test_datalink_loss_action():
    fm = machine(datalink_loss_s=5.0, datalink_action=2, rtl_return_alt_m=4.0)
    t = fly(fm, 0.0)
    fm.arm(t, fresh=True)
    fm.takeoff(3.0, None, t)
    t = fly(fm, t + 0.1, d=-3.0)
    fm.update(Telemetry(0.0, 0.0, -3.0), t + 4.0, gcs_last=t)
    assert fm.mode == "LOITER"  # 4 s without a GCS: nothing yet
    fm.update(Telemetry(0.0, 0.0, -3.0), t + 5.5, gcs_last=t)
    assert fm.mode == "RTL" and "GCS connection lost, returning" in texts(fm)
    fm.update(Telemetry(0.0, 0.0, -3.0), t + 6.0, gcs_last=t + 5.9)
    assert "GCS connection regained" in texts(fm)
    off = machine(datalink_loss_s=5.0, datalink_action=0)
    t = fly(off, 0.0)
    off.arm(t, fresh=True)
    off.takeoff(3.0, None, t)
    t = fly(off, t + 0.1, d=-3.0)
    off.update(Telemetry(0.0, 0.0, -3.0), t + 6.0, gcs_last=t)
    assert off.mode == "LOITER" and "GCS connection lost" in texts(off)


class FakeRunner:
    """The mission contract's MissionRunner reduced to what the flight modes call."""

    def __init__(self, steps):
        self.steps = list(steps)
        self.current = 0

    def step(self, position_ned, yaw, now):
        step = self.steps[min(self.current, len(self.steps) - 1)]
        self.current += 1
        return step


def _step(target, action, messages=()):
    from types import SimpleNamespace

    return SimpleNamespace(target=target, action=action, speed_m_s=None, messages=list(messages))


def test_mission_mode_flies_the_runner_and_lands():
    runner = FakeRunner(
        [
            _step((0.0, 0.0, -2.0, 0.0), "fly", ["MISSION_CURRENT 0"]),
            _step((3.0, 0.0, -2.0, 0.0), "fly", ["ITEM_REACHED 0"]),
            _step(None, "land"),
        ]
    )
    fm = machine(disarm_land_s=0.0)
    fm.mission_factory = lambda first, now: runner
    t = fly(fm, 0.0)
    assert fm.set_mode(4, 4, t) == OK and fm.mode == "MISSION"
    t = fly(fm, t + 0.1)
    assert runner.current == 0  # disarmed: not flown
    fm.arm(t, fresh=True)
    t = fly(fm, t + 0.1, d=-1.0)
    assert fm.target == (0.0, 0.0, -2.0, 0.0) and fm.outbox == ["MISSION_CURRENT 0"]
    t = fly(fm, t + 0.1, d=-2.0)
    assert fm.target == (3.0, 0.0, -2.0, 0.0)
    t = fly(fm, t + 0.1, n=3.0, d=-2.0)
    assert fm.landing and fm.target == (3.0, 0.0, 0.0, 0.0) and fm.landed_state == mav.MAV_LANDED_STATE_LANDING
    t = fly(fm, t + 0.1, n=3.0, d=0.0, seconds=LANDED_HOLD_S + 0.2)
    assert not fm.armed and fm.landed


# --------------------------------------------------------------------------- parameters and battery (pure)
def test_int32_parameters_travel_byte_wise():
    for value in (0, 1, 3, 10, 255, -1, 2**31 - 1):
        raw = encode_value(value, INT32)
        assert struct.pack("<f", raw) == struct.pack("<i", value) or math.isnan(raw)
        assert decode_value(raw, INT32) == value
    assert encode_value(2.5, REAL32) == 2.5 and decode_value(2.5, REAL32) == 2.5
    types = {p.name: p.ptype for p in PARAMS}
    for name in ("NAV_DLL_ACT", "COM_DL_LOSS_T", "BAT1_N_CELLS", "MAV_SYS_ID"):
        assert types[name] == INT32, name
    for name in ("MIS_TAKEOFF_ALT", "RTL_RETURN_ALT", "MPC_XY_VEL_MAX", "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN",
                 "GF_MAX_HOR_DIST", "GF_MAX_VER_DIST", "COM_DISARM_LAND", "NAV_ACC_RAD", "WH_EPSILON"):  # fmt: skip
        assert types[name] == REAL32, name
    p = PARAMS[PARAM_INDEX["NAV_DLL_ACT"]]
    assert p.check(2) == 2.0
    for bad in (2.5, 5, -1, float("nan")):
        with pytest.raises(ValueError):
            p.check(bad)
    with pytest.raises(ValueError, match="read-only"):
        PARAMS[PARAM_INDEX["MAV_SYS_ID"]].check(3)


def test_battery_drains_with_thrust():
    cfg = BatteryConfig(capacity_mah=1000.0, cells=3, hover_current_a=6.0, idle_current_a=0.5, hover_thrust_n=5.0)
    hover, heavy, idle = Battery(cfg), Battery(cfg), Battery(cfg)
    for k in range(601):  # 60 s at 10 Hz
        hover.update(k * 0.1, 5.0, armed=True)
        heavy.update(k * 0.1, 10.0, armed=True)
        idle.update(k * 0.1, 10.0, armed=False)
    # 60 s at 6.5 A = 108.3 mAh (exact up to float rounding); twice the thrust draws 2^1.5 as much rotor current
    assert hover.consumed_mah == pytest.approx(6.5 * 60 / 3.6, rel=1e-9)
    assert heavy.consumed_mah == pytest.approx((0.5 + 6.0 * 2**1.5) * 60 / 3.6, rel=1e-9)
    assert idle.consumed_mah == pytest.approx(0.5 * 60 / 3.6, rel=1e-9)
    assert 1.0 > idle.remaining > hover.remaining > heavy.remaining > 0.0
    assert 3 * 3.5 < heavy.voltage < hover.voltage < 3 * 4.05
    # no thrust data: the hover thrust
    assert Battery(cfg).draw(None, armed=True) == pytest.approx(6.5)
    # the warning levels fire once each, in order
    b = Battery(BatteryConfig(capacity_mah=100.0, hover_current_a=36.0, idle_current_a=0.0))
    said = [w for k in range(200) if (w := b.update(k * 0.1, None, armed=True))]
    assert [w.split()[0] for w in said] == ["Low", "Critical", "Emergency"]
    with pytest.raises(ValueError):
        BatteryConfig(v_empty=5.0)


def test_ground_takes_shaper_speed_limits_live():
    """MPC_XY_VEL_MAX reaches the loop: the ground's shaper then moves the reference at most that fast."""
    from wavehil.groundstation.node import GroundNode
    from wavehil.shared.config import LoopConfig
    from wavehil.shared.mavcodec import MavlinkWaveCodec
    from wavehil.shared.mavendpoint import MavEndpoint
    from wavehil.vehicle.quadrotor import CHANNELS

    bridge = MavEndpoint(255, mav.MAV_COMP_ID_UDP_BRIDGE)

    def param_set(name, value, target=1):
        return bridge.build("PARAM_SET", target_system=target, target_component=0, param_id=name.encode(),
                            param_value=value, param_type=mav.MAV_PARAM_TYPE_REAL32)  # fmt: skip

    config = LoopConfig()
    setpoint = bridge.pack(
        bridge.mav.set_position_target_local_ned_encode(0, 1, 1, 1, 2552, 10.0, 0.0, -3.0, 0, 0, 0, 0, 0, 0, 0.0, 0)
    )

    def peak_speeds(frames):
        node = GroundNode(config, MavlinkWaveCodec(CHANNELS, system_id=1), MavEndpoint(255, 190))
        out = node.tick(0, 0.0, [("mode", f) for f in frames] + [("setpoint", setpoint)])
        previous, peak = node.reference.copy(), np.zeros(4)
        for j in range(1, int(6.0 / config.period_s)):
            node.tick(j, j * config.period_s, [])
            peak = np.maximum(peak, np.abs(node.reference - previous) / config.period_s)
            previous = node.reference.copy()
        return node, out.events, peak

    _, _, default = peak_speeds([])
    node, events, slow = peak_speeds([param_set("SHAPE_SPEED_H", 0.5), param_set("SHAPE_SPEED_V", 0.25)])
    # the shaper's profile is exact: its speed never exceeds the limit (1e-9: float rounding of a difference)
    assert default[0] == pytest.approx(config.shape_speed_h, abs=1e-9)
    assert slow[0] <= 0.5 + 1e-9 and slow[0] == pytest.approx(0.5, abs=1e-9)
    assert slow[2] <= 0.25 + 1e-9 and slow[2] == pytest.approx(0.25, abs=1e-9)
    assert any("shaper 0.5 m/s horizontal, 0.25 m/s vertical" in e for e in events), events
    # bad ones are counted, never raise
    node.tick(400, 8.0, [("mode", param_set("SHAPE_SPEED_H", -1.0)), ("mode", param_set("NOPE", 1.0)),
                         ("mode", param_set("SHAPE_SPEED_H", float("nan"))), ("mode", param_set("SHAPE_SPEED_H", 1.0, 7))])  # fmt: skip
    assert node.rejects.as_dict().get("bad_param") == 3 and node.rejects.as_dict().get("wrong_vehicle") == 1
    assert node.shaper.limits.horizontal_speed == 0.5


# --------------------------------------------------------------------------- MAVSDK against `wavehil up --gcs`
def _wait(predicate, timeout, what, seen):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    pytest.fail(f"timed out after {timeout} s waiting for {what}; saw {seen}")


@pytest.fixture(scope="module")
def px4(tmp_path_factory):
    """``wavehil up --gcs udp:127.0.0.1:PORT`` and a MAVSDK ground station connected to it (one for the module)."""
    mavsdk = pytest.importorskip("mavsdk")
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.mission import Mission
    from mavsdk.plugins.offboard import Offboard
    from mavsdk.plugins.param import Param
    from mavsdk.plugins.telemetry import Telemetry as MavTelemetry

    base = free_base_port()
    port = free_base_port()  # a block of our own: its first port is the GCS's
    log_path = tmp_path_factory.mktemp("px4") / "up.log"
    with open(log_path, "w") as log:
        up = subprocess.Popen(
            [
                PY,
                "-m",
                "wavehil",
                "up",
                "--headless",
                "--quiet",
                "--duration",
                "240",
                "--base-port",
                str(base),
                "--gcs",
                f"udp:127.0.0.1:{port}",
            ],  # fmt: skip
            cwd=ROOT,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    sdk = mavsdk.Mavsdk(mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION))
    t0 = time.monotonic()
    try:
        assert sdk.add_any_connection(f"udpin://127.0.0.1:{port}") == mavsdk.ConnectionResult.SUCCESS
        system = None
        deadline = time.monotonic() + 90
        while system is None and time.monotonic() < deadline:
            system = sdk.first_autopilot(1.0)
            assert up.poll() is None, log_path.read_text()[-2000:]
        assert system is not None, log_path.read_text()[-2000:]
        print(f"MAVSDK found the vehicle {time.monotonic() - t0:.1f} s after `wavehil up` started")
        rig = SimpleNamespace(
            action=Action(system),
            offboard=Offboard(system),
            param=Param(system),
            telem=MavTelemetry(system),
            mission=Mission(system),
            tel={},
            seen={"modes": [], "landed": []},
        )

        def keep(key, log=None):
            def on_value(value, _user_data):
                if log is not None and (not rig.seen[log] or rig.seen[log][-1] != value):
                    rig.seen[log].append(value)
                rig.tel[key] = value

            return on_value

        rig.telem.subscribe_position_velocity_ned(lambda pv, _: rig.tel.__setitem__("pos", pv.position))
        rig.telem.subscribe_landed_state(keep("landed", "landed"))
        rig.telem.subscribe_armed(keep("armed"))
        rig.telem.subscribe_flight_mode(keep("mode", "modes"))
        rig.telem.subscribe_battery(keep("battery"))
        rig.texts = []
        rig.telem.subscribe_status_text(lambda st, _: rig.texts.append(st.text))

        def dist(n, e, d):
            p = rig.tel.get("pos")
            return math.inf if p is None else math.dist((p.north_m, p.east_m, p.down_m), (n, e, d))

        rig.dist = dist
        yield rig
    finally:
        sdk.destroy()
        if up.poll() is None:
            up.send_signal(2)
        try:
            up.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(up.pid, 9)
            up.wait()
        assert not leftover(base), "processes left behind"


@pytest.mark.system
def test_mavsdk_arms_takes_off_switches_modes_and_lands(px4):
    """MAVSDK: params, arm, takeoff, offboard target, hold, RTL home (climb, return, land, auto-disarm)."""
    from mavsdk.plugins.offboard import PositionNedYaw
    from mavsdk.plugins.telemetry import FlightMode, LandedState

    action, offboard, param, tel, seen, dist = px4.action, px4.offboard, px4.param, px4.tel, px4.seen, px4.dist
    t0 = time.monotonic()
    _wait(lambda: tel.get("landed") == LandedState.ON_GROUND and tel.get("armed") is False, 20, "on ground", seen)
    # parameters by PX4 name: MAVSDK's takeoff altitude is MIS_TAKEOFF_ALT, an INT32 reads as one
    action.set_takeoff_altitude(2.0)
    assert action.get_takeoff_altitude() == pytest.approx(2.0)
    assert param.get_param_int("MAV_SYS_ID") == 1 and param.get_param_int("BAT1_N_CELLS") == 3
    param.set_param_int("NAV_DLL_ACT", 0)
    action.set_return_to_launch_altitude(3.0)  # RTL_RETURN_ALT
    assert param.get_param_float("RTL_RETURN_ALT") == pytest.approx(3.0)
    # a speed limit reaches the ground's reference shaper live (it says so on the event log)
    param.set_param_float("MPC_XY_VEL_MAX", 1.2)
    _wait(lambda: any("shaper 1.2 m/s horizontal" in t for t in px4.texts), 10, "the ground's shaper", px4.texts)
    bat = _wait(lambda: tel.get("battery"), 10, "battery", seen)
    assert 90.0 < bat.remaining_percent <= 100.0 and 3 * 3.5 < bat.voltage_v < 3 * 4.05 + 0.01
    # disarmed: takeoff is refused (and says so), nothing moves
    with pytest.raises(Exception, match="DENIED|COMMAND_DENIED"):
        action.takeoff()
    # arm, take off: TAKEOFF, in air, then HOLD at 2 m
    action.arm()
    action.takeoff()
    _wait(lambda: tel.get("landed") == LandedState.IN_AIR and tel.get("mode") == FlightMode.HOLD, 30, "hold", seen)
    _wait(lambda: dist(0.0, 0.0, -2.0) < 0.3, 15, "holding at the takeoff altitude", seen)
    # offboard: stream first (MAVSDK does), start (DO_SET_MODE 6), reach the target
    target = (1.5, 1.0, -2.5)
    offboard.set_position_ned(PositionNedYaw(*target, 0.0))
    offboard.start()
    _wait(lambda: tel.get("mode") == FlightMode.OFFBOARD and dist(*target) < 0.3, 30, "offboard target", seen)
    # disarm in air: denied
    with pytest.raises(Exception, match="DENIED"):
        action.disarm()
    # hold (DO_SET_MODE AUTO.LOITER), then return to launch: climbs to RTL_RETURN_ALT where it is, flies home at
    # that altitude, lands (LANDING, ON_GROUND) and COM_DISARM_LAND later disarms
    action.hold()
    _wait(lambda: tel.get("mode") == FlightMode.HOLD, 10, "hold", seen)
    action.return_to_launch()
    _wait(lambda: tel.get("mode") == FlightMode.RETURN_TO_LAUNCH, 10, "RTL", seen)
    _wait(lambda: tel["pos"].down_m < -2.85, 20, "the RTL climb to 3 m", seen)  # from 2.5 m
    _wait(lambda: tel.get("armed") is False and tel.get("landed") == LandedState.ON_GROUND, 45, "home", seen)
    assert dist(0.0, 0.0, 0.0) < 0.4
    assert LandedState.LANDING in seen["landed"] and FlightMode.RETURN_TO_LAUNCH in seen["modes"]
    print(f"MAVSDK flight took {time.monotonic() - t0:.1f} s; modes {seen['modes']}; landed {seen['landed']}")


@pytest.mark.system
def test_mavsdk_flies_a_four_waypoint_mission(px4):
    """Upload 4 waypoints (+ RTL), fly them in order, download them back; landed and disarmed at home."""
    from mavsdk.plugins.mission import MissionItem, MissionPlan
    from mavsdk.plugins.telemetry import LandedState

    from wavehil.app.gcs.geo import DEFAULT_HOME, ned_to_geodetic

    tel, seen = px4.tel, px4.seen
    _wait(lambda: tel.get("landed") == LandedState.ON_GROUND and tel.get("armed") is False, 30, "on ground", seen)
    corners = [(2.0, 0.0), (2.0, 2.0), (0.0, 2.0), (0.0, 0.0)]
    items = []
    for n, e in corners:
        lat, lon, _ = ned_to_geodetic(n, e, 0.0, DEFAULT_HOME)
        items.append(MissionItem(latitude_deg=lat, longitude_deg=lon, relative_altitude_m=2.5, acceptance_radius_m=0.5))
    px4.mission.set_return_to_launch_after_mission(True)
    px4.mission.upload_mission(MissionPlan(items))
    progress = []
    px4.mission.subscribe_mission_progress(lambda p, _: progress.append((p.current, p.total)))
    px4.action.arm()
    px4.mission.start_mission()
    # flown: all four waypoints reached (progress past item 3), then RTL lands and disarms at home
    _wait(lambda: any(c >= 4 for c, _ in progress), 90, "the four waypoints", (seen, progress))
    _wait(lambda: tel.get("armed") is False and tel.get("landed") == LandedState.ON_GROUND, 60, "landed", seen)
    assert px4.dist(0.0, 0.0, 0.0) < 0.5
    currents = [c for c, _ in progress]
    # reached in order: each item first shows after the one before (once the RTL takes over MAVSDK's own
    # mapping of MAVLink sequence numbers to its items may show 3 and 4 alternately, as against PX4)
    assert {0, 1, 2, 3, 4} <= set(currents), progress
    firsts = [currents.index(k) for k in range(5)]
    assert firsts == sorted(firsts), progress
    back = px4.mission.download_mission()
    got = [
        (round(i.latitude_deg, 6), round(i.longitude_deg, 6), round(i.relative_altitude_m, 2))
        for i in back.mission_items
    ]
    want = [(round(i.latitude_deg, 6), round(i.longitude_deg, 6), 2.5) for i in items]
    assert got[: len(want)] == want, got
