"""GCS bridge: standard MAVLink 2 on UDP (the package wavehil.app.gcs).

Unit tests drive a bridge in poll mode with a fake Zenoh node, a fake clock and
a raw UDP client on loopback.  The integration tests run a real system
(`wavehil up`), a real MAVProxy against a bridge process, and a pymavlink GCS
client that flies the vehicle to a setpoint through an in-process bridge.
Every wait is bounded and on a condition; every process started is stopped and
checked gone.
"""

from __future__ import annotations

import json
import math
import os
import select
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from types import SimpleNamespace

import pytest

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink.mavutil is imported anywhere in this process

from tests.support import free_base_port as _free_base_port  # noqa: E402
from tests.support import leftover, signing_for_tests  # noqa: E402
from wavehil.app.gcs.bridge import PX4_MODES, GcsBridge
from wavehil.app.gcs.geo import DEFAULT_HOME, ned_to_geodetic, parse_endpoint, parse_home
from wavehil.app.gcs.params import PARAMS
from wavehil.groundstation.setpoint import SetpointLimits
from wavehil.shared.config import LoopConfig
from wavehil.shared.mavendpoint import MavEndpoint
from wavehil.shared.mavlink import wavehil_v20 as mav
from wavehil.shared.transport import Keys, Node, TransportConfig, local_endpoint

#: The ε the stand-in vehicle and ground station report: the loop's default, as a real pair started without flags.
EPSILON = LoopConfig().scattering_gain

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PY = sys.executable
MAVPROXY = os.path.join(os.path.dirname(PY), "mavproxy.py")


# --------------------------------------------------------------------------- fakes and helpers
class FakePub:
    def __init__(self, key):
        self.key = key
        self.frames: list[bytes] = []

    def put(self, payload):
        self.frames.append(bytes(payload))


class FakeSub:
    def __init__(self, session, key, callback):
        self.session, self.key, self.callback = session, key, callback

    def undeclare(self):
        self.session.subs.remove(self)


class FakeSession:
    def __init__(self):
        self.subs: list[FakeSub] = []

    def declare_subscriber(self, key, callback):
        sub = FakeSub(self, key, callback)
        self.subs.append(sub)
        return sub

    def deliver(self, key, payload: bytes):
        sample = SimpleNamespace(key_expr=key, payload=SimpleNamespace(to_bytes=lambda: payload))
        for sub in list(self.subs):
            if sub.key == key:
                sub.callback(sample)


class FakeNode:
    """What GcsBridge uses of wavehil.shared.transport.Node: keys, session.declare_subscriber, publisher."""

    def __init__(self, vehicle_id=1):
        self.keys = Keys(vehicle_id)
        self.session = FakeSession()
        self.pubs: dict[str, FakePub] = {}

    def publisher(self, key, realtime=True):
        return self.pubs.setdefault(key, FakePub(key))

    def published(self, key) -> list:
        ep = MavEndpoint(0, 0)
        return [m for f in self.pubs.get(key, FakePub(key)).frames for m in ep.parse(f)]


class Clock:
    def __init__(self, t=100.0):
        self.t = t

    def __call__(self):
        return self.t


class Client:
    """A raw UDP 'GCS' on loopback: packs with sysid 255 / compid 190, parses everything it gets."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.ep = MavEndpoint(255, 190, dialect=mav)  # a GCS speaks the whole dialect
        self.rx = MavEndpoint(0, 0, dialect=mav)
        self.got: list = []

    def send(self, frame: bytes, to):
        self.sock.sendto(frame, to)

    def pump(self, timeout=0.0) -> list:
        out = []
        end = time.monotonic() + timeout
        while True:
            r, _, _ = select.select([self.sock], [], [], max(0.0, end - time.monotonic()))
            if not r:
                break
            data, _ = self.sock.recvfrom(65535)
            out.extend(self.rx.parse(data))
            timeout = 0.0
            end = time.monotonic()
        self.got.extend(out)
        return out

    def close(self):
        self.sock.close()


def of_type(msgs, kind):
    return [m for m in msgs if m.get_type() == kind]


@pytest.fixture
def rig():
    node = FakeNode()
    clock = Clock()
    client = Client()
    bridge = GcsBridge(
        node,
        f"udp:127.0.0.1:{client.port}",
        home=DEFAULT_HOME,
        vehicle_id=1,
        limits=SetpointLimits(50.0, 30.0, -5.0, 20.0),
        clock=clock,
    )
    rig = SimpleNamespace(
        node=node, clock=clock, client=client, bridge=bridge, veh=MavEndpoint(1, 1), gnd=MavEndpoint(255, 190)
    )

    def telemetry(n=0.0, e=0.0, d=0.0, yaw=0.0, vn=0.0, ve=0.0, vd=0.0, ms=1000, verdict="ok"):
        keys = node.keys
        node.session.deliver(keys.telemetry, rig.veh.attitude(ms, 0.01, -0.02, yaw, 0.0, 0.0, 0.0))
        node.session.deliver(keys.telemetry, rig.veh.local_position_ned(ms, n, e, d, vn, ve, vd))
        node.session.deliver(keys.telemetry, rig.veh.loop_status(vehicle_id=1, verdict=verdict, epsilon=EPSILON))

    def ground(setpoint=(0.0, 0.0, 0.0, 0.0), controller=0, receiver=1, epsilon=EPSILON):
        node.session.deliver(
            node.keys.ground,
            rig.gnd.ground_status(
                vehicle_id=1, controller=controller, receiver=receiver, epsilon=epsilon, setpoint=list(setpoint)
            ),
        )

    def exchange(*frames, wait_for=None, timeout=2.0):
        """Send frames to the bridge, poll it until it has read them, return what came back."""
        before = bridge.rx_datagrams
        for f in frames:
            client.send(f, bridge.local_address)
        deadline = time.monotonic() + timeout
        while bridge.rx_datagrams < before + len(frames) and time.monotonic() < deadline:
            select.select([bridge.sock], [], [], 0.05)
            bridge.poll()
        assert bridge.rx_datagrams == before + len(frames), "bridge did not read every datagram"
        got = client.pump(0.2 if wait_for is None else 0.0)
        while wait_for is not None and not wait_for(got) and time.monotonic() < deadline:
            got += client.pump(0.1)
        return got

    rig.telemetry, rig.ground, rig.exchange = telemetry, ground, exchange
    yield rig
    bridge.close()
    client.close()


# --------------------------------------------------------------------------- unit tests
def test_endpoint_and_home_parsing():
    assert parse_endpoint("udp:127.0.0.1:14550") == ("out", "127.0.0.1", 14550)
    assert parse_endpoint("udpout:localhost:14540") == ("out", "localhost", 14540)
    assert parse_endpoint("udpin:0.0.0.0:14550") == ("in", "0.0.0.0", 14550)
    for bad in (
        "tcp:127.0.0.1:5760",
        "udp:127.0.0.1",
        "udp::14550",
        "udp:127.0.0.1:x",
        "udp:127.0.0.1:70000",
        "udp:127.0.0.1:0",
        14550,
    ):
        with pytest.raises(ValueError):
            parse_endpoint(bad)
    assert parse_home("47.397742,8.545594,488") == DEFAULT_HOME
    for bad in ("1,2", "a,b,c", "91,0,0", "0,181,0", "0,0,nan"):
        with pytest.raises(ValueError):
            parse_home(bad)


def test_flat_earth_conversion():
    """1 m north = 1/R rad = 8.983e-6° latitude (R = 6 378 137 m); 1 m east = that / cos(lat0).

    Tolerance 1e-10° (1e-5 m) on the float formula; on the wire (degE7 integers) ±1 unit = 1e-7° ≈ 1.1 cm.
    """
    lat0, lon0, alt0 = DEFAULT_HOME
    lat, lon, alt = ned_to_geodetic(1.0, 0.0, 0.0, DEFAULT_HOME)
    assert lat - lat0 == pytest.approx(8.983e-6, abs=1e-9)
    assert lon == lon0 and alt == alt0
    lat, lon, alt = ned_to_geodetic(0.0, 1.0, -2.0, DEFAULT_HOME)
    assert lat == lat0
    assert lon - lon0 == pytest.approx(math.degrees(1 / 6378137.0) / math.cos(math.radians(lat0)), abs=1e-10)
    assert alt == alt0 + 2.0
    # 10 m north against the spherical haversine distance on the same radius: < 1 mm apart
    lat, _, _ = ned_to_geodetic(10.0, 0.0, 0.0, DEFAULT_HOME)
    assert math.radians(lat - lat0) * 6378137.0 == pytest.approx(10.0, abs=1e-3)


def test_streams_identity_and_global_position(rig):
    b, c = rig.bridge, rig.client
    b.poll()
    assert c.pump(0.2) == []  # no vehicle telemetry yet: the bridge does not speak for it
    rig.telemetry(n=1.0, e=2.0, d=-3.0, yaw=math.radians(90), vn=0.5, ve=-0.25, vd=-0.1, ms=5000)
    rig.ground(setpoint=(1.0, 2.0, -3.0, 0.0))
    b.poll()
    got = c.pump(0.2)
    kinds = {m.get_type() for m in got}
    assert {
        "HEARTBEAT",
        "SYS_STATUS",
        "ATTITUDE",
        "LOCAL_POSITION_NED",
        "GLOBAL_POSITION_INT",
        "GPS_RAW_INT",
        "HOME_POSITION",
        "POSITION_TARGET_LOCAL_NED",
        "EXTENDED_SYS_STATE",
        "BATTERY_STATUS",
    } <= kinds
    assert all(m.get_srcSystem() == 1 and m.get_srcComponent() == 1 for m in got)
    hb = of_type(got, "HEARTBEAT")[0]
    assert (hb.type, hb.autopilot) == (mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4)
    # attached to a vehicle already 3 m up: armed, in hold (AUTO.LOITER) where it is, active
    assert hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED and hb.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.custom_mode == PX4_MODES["LOITER"] and hb.system_status == mav.MAV_STATE_ACTIVE
    ext = of_type(got, "EXTENDED_SYS_STATE")[0]
    assert ext.vtol_state == mav.MAV_VTOL_STATE_MC and ext.landed_state == mav.MAV_LANDED_STATE_IN_AIR
    assert [(m.x, m.y, m.z) for m in rig.node.published(rig.node.keys.setpoint)] == [(1.0, 2.0, -3.0)]  # held there
    bat = of_type(got, "BATTERY_STATUS")[0]
    # full, 3 cells, 4.05 V each less the sag of the hover current (6.3 A x 15 mOhm)
    assert bat.battery_remaining == 100 and 3900 < bat.voltages[0] < 4050 and bat.voltages[3] == 65535
    st = of_type(got, "SYS_STATUS")[0]
    assert st.onboard_control_sensors_health == st.onboard_control_sensors_present == st.onboard_control_sensors_enabled
    assert st.onboard_control_sensors_health & mav.MAV_SYS_STATUS_GEOFENCE  # no false "fence breach" in MAVProxy
    assert st.onboard_control_sensors_present & mav.MAV_SYS_STATUS_SENSOR_GPS
    g = of_type(got, "GLOBAL_POSITION_INT")[0]
    lat0, lon0, alt0 = DEFAULT_HOME
    assert abs(g.lat - round((lat0 + 1.0 * 8.98315e-6) * 1e7)) <= 1
    assert abs(g.lon - round((lon0 + 2.0 * 8.98315e-6 / math.cos(math.radians(lat0))) * 1e7)) <= 1
    assert (g.alt, g.relative_alt) == (491000, 3000)
    assert (g.vx, g.vy, g.vz, g.hdg, g.time_boot_ms) == (50, -25, -10, 9000, 5000)
    gps = of_type(got, "GPS_RAW_INT")[0]
    assert gps.fix_type == mav.GPS_FIX_TYPE_3D_FIX and gps.satellites_visible >= 6
    assert (gps.lat, gps.lon) == (g.lat, g.lon)
    home = of_type(got, "HOME_POSITION")[0]
    assert (home.latitude, home.longitude, home.altitude) == (473977420, 85455940, 488000)
    lp = of_type(got, "LOCAL_POSITION_NED")[0]
    assert (lp.x, lp.y, lp.z) == (1.0, 2.0, -3.0)
    # rates over 2 s of fake time polled every 10 ms: 20 Hz ATTITUDE, 10 Hz GLOBAL_POSITION_INT, 1 Hz
    # HEARTBEAT (±1: a due time can land a float rounding after a poll)
    c.got.clear()
    t0 = rig.clock.t
    got = []
    for k in range(1, 201):
        rig.clock.t = t0 + k * 0.01
        if k % 10 == 0:
            rig.telemetry(n=1.0, e=2.0, d=-3.0)
        b.poll()
        got += c.pump(0.0)
    got += c.pump(0.2)
    assert abs(len(of_type(got, "ATTITUDE")) - 40) <= 1 and abs(len(of_type(got, "HEARTBEAT")) - 2) <= 1
    assert abs(len(of_type(got, "GLOBAL_POSITION_INT")) - 20) <= 1
    # outside the geofence: the health bit goes, present/enabled stay
    rig.telemetry(n=60.0)
    rig.clock.t += 1.0
    b.poll()
    st = of_type(c.pump(0.2), "SYS_STATUS")[-1]
    assert not st.onboard_control_sensors_health & mav.MAV_SYS_STATUS_GEOFENCE
    assert st.onboard_control_sensors_present & mav.MAV_SYS_STATUS_GEOFENCE
    # the vehicle goes quiet: so does the bridge
    rig.clock.t += 2.0
    b.poll()
    assert c.pump(0.2) == []


def test_param_list_and_read(rig):
    got = rig.exchange(
        rig.client.ep.mav.param_request_list_encode(1, 1).pack(rig.client.ep.mav),
        wait_for=lambda g: len(of_type(g, "PARAM_VALUE")) >= len(PARAMS),
    )
    values = of_type(got, "PARAM_VALUE")
    assert len(values) == len(PARAMS)
    assert sorted(v.param_index for v in values) == list(range(len(PARAMS)))
    assert {v.param_count for v in values} == {len(PARAMS)}
    by_index = {v.param_index: v for v in values}
    for i, p in enumerate(PARAMS):
        assert by_index[i].param_id == p.name and len(p.name) <= 16
        assert by_index[i].param_type == p.ptype  # PX4's types: WH_* REAL32, NAV_DLL_ACT … INT32
    assert by_index[PARAMS.index(next(p for p in PARAMS if p.name == "MIS_TAKEOFF_ALT"))].param_value == 2.5
    # an INT32 goes byte-wise in the float field (3 cells = the float whose bits are 0x00000003)
    cells = by_index[PARAMS.index(next(p for p in PARAMS if p.name == "BAT1_N_CELLS"))]
    assert cells.param_type == mav.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", cells.param_value))[0] == 3
    assert by_index[PARAMS.index(next(p for p in PARAMS if p.name == "WH_FENCE_M"))].param_value == 50.0
    ep = rig.client.ep
    got = rig.exchange(
        ep.build("PARAM_REQUEST_READ", target_system=1, target_component=1, param_id=b"WH_KI", param_index=-1),
        ep.build("PARAM_REQUEST_READ", target_system=1, target_component=1, param_id=b"", param_index=2),
        wait_for=lambda g: len(of_type(g, "PARAM_VALUE")) >= 2,
    )
    got = [(v.param_id, v.param_value) for v in of_type(got, "PARAM_VALUE")]
    assert got == [("WH_KI", 4.0), ("WH_EPSILON", pytest.approx(EPSILON))]  # float32 on the wire


def test_the_loop_parameters_default_to_the_loops_defaults():
    """The table's WH_* defaults are what a loop started without flags flies (the bridge then sets them from
    the loop it serves, wavehil/app/gcs/arguments.py); they were ε = 6, ω_I = 3 rad/s before docs/theory.md §1.8."""
    loop = LoopConfig()
    default = {p.name: p.default for p in PARAMS}
    want = {"WH_EPSILON": loop.scattering_gain, "WH_KP": loop.kp, "WH_KI": loop.ki, "WH_OMEGA_I": loop.omega_i}
    want |= {"WH_EPSILON_B": loop.epsilon_b, "WH_PERIOD_MS": loop.period_s * 1e3, "WH_STEP_MS": loop.step_s * 1e3}
    assert {name: default[name] for name in want} == want


def _param_set(ep, name, value):
    return ep.build(
        "PARAM_SET",
        target_system=1,
        target_component=1,
        param_id=name.encode(),
        param_value=value,
        param_type=mav.MAV_PARAM_TYPE_REAL32,
    )


def test_param_set_live_stored_and_rejected(rig):
    ep = rig.client.ep
    mode_key = rig.node.keys.mode
    # live: publishes WAVEHIL_MODE changing only that setting
    got = rig.exchange(_param_set(ep, "WH_EPSILON", 5.0), wait_for=lambda g: of_type(g, "PARAM_VALUE"))
    assert [(v.param_id, v.param_value) for v in of_type(got, "PARAM_VALUE")] == [("WH_EPSILON", 5.0)]
    (m,) = rig.node.published(mode_key)
    assert m.get_type() == "WAVEHIL_MODE" and (m.vehicle_id, m.epsilon, m.controller, m.receiver) == (1, 5.0, 255, 255)
    got = rig.exchange(_param_set(ep, "WH_CONTROLLER", 1), wait_for=lambda g: of_type(g, "PARAM_VALUE"))
    assert of_type(got, "PARAM_VALUE")[0].param_value == 1.0
    assert rig.node.published(mode_key)[-1].controller == 1 and math.isnan(rig.node.published(mode_key)[-1].epsilon)
    # stored: reported back, nothing published
    got = rig.exchange(_param_set(ep, "WH_KP", 3.0), wait_for=lambda g: of_type(g, "PARAM_VALUE"))
    assert of_type(got, "PARAM_VALUE")[0].param_value == 3.0 and rig.bridge.param("WH_KP") == 3.0
    assert len(rig.node.published(mode_key)) == 2
    # invalid: the old value is echoed back with a STATUSTEXT saying why
    for name, value, old in (
        ("WH_EPSILON", -1.0, 5.0),
        ("WH_EPSILON", float("nan"), 5.0),
        ("WH_RECEIVER", 1.5, 1.0),
        ("WH_CONTROLLER", 7.0, 1.0),
        ("WH_FENCE_M", 100.0, 50.0),
        ("WH_PERIOD_MS", 0.0, 20.0),
    ):
        got = rig.exchange(
            _param_set(ep, name, value), wait_for=lambda g: of_type(g, "PARAM_VALUE") and of_type(g, "STATUSTEXT")
        )
        (pv,) = of_type(got, "PARAM_VALUE")
        assert (pv.param_id, pv.param_value) == (name, old), (name, value)
        assert name in of_type(got, "STATUSTEXT")[0].text
        assert rig.bridge.param(name) == old
    assert len(rig.node.published(mode_key)) == 2
    got = rig.exchange(_param_set(ep, "NO_SUCH_PARAM", 1.0), wait_for=lambda g: of_type(g, "STATUSTEXT"))
    assert not of_type(got, "PARAM_VALUE") and "unknown parameter" in of_type(got, "STATUSTEXT")[0].text
    # a switch made elsewhere (ground status) is followed once the PARAM_SET is 2 s old
    rig.telemetry()
    rig.ground(controller=0, receiver=2, epsilon=5.0)
    rig.bridge.poll()
    assert rig.bridge.param("WH_CONTROLLER") == 1.0  # still pending: our own switch not reported yet
    rig.clock.t += 2.5
    rig.ground(controller=0, receiver=2, epsilon=5.0)
    rig.bridge.poll()
    assert (rig.bridge.param("WH_CONTROLLER"), rig.bridge.param("WH_RECEIVER")) == (0.0, 2.0)
    with pytest.raises(ValueError):
        GcsBridge(FakeNode(), "udpin:127.0.0.1:0", params={"WH_BOGUS": 1})
    with pytest.raises(ValueError):
        GcsBridge(FakeNode(), "udpin:127.0.0.1:0", params={"WH_EPSILON": 0})


def _command(ep, command, *params, target=1, component=1):
    p = list(params) + [0.0] * (7 - len(params))
    return ep.mav.command_long_encode(target, component, command, 0, *p).pack(ep.mav)


def _ack(got, command):
    acks = [a for a in of_type(got, "COMMAND_ACK") if a.command == command]
    assert len(acks) == 1, (command, got)
    assert (acks[0].target_system, acks[0].target_component) == (255, 190)
    return acks[0].result


def test_command_long(rig):
    ep, b = rig.client.ep, rig.bridge
    sp_key = rig.node.keys.setpoint
    has_ack = lambda cmd: lambda g: any(a.command == cmd for a in of_type(g, "COMMAND_ACK"))  # noqa: E731
    # before any telemetry: position commands are temporarily rejected
    got = rig.exchange(
        _command(ep, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), 0, 0, 5.0),
        wait_for=has_ack(mav.MAV_CMD_NAV_TAKEOFF),
    )
    assert _ack(got, mav.MAV_CMD_NAV_TAKEOFF) == mav.MAV_RESULT_TEMPORARILY_REJECTED
    rig.telemetry(n=1.0, e=-1.0, d=-0.3, yaw=0.25)
    rig.ground(setpoint=(1.0, -1.0, -0.3, 0.25))
    # disarmed (as PX4 boots): no takeoff
    got = rig.exchange(
        _command(ep, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), 0, 0, 5.0),
        wait_for=has_ack(mav.MAV_CMD_NAV_TAKEOFF),
    )
    assert _ack(got, mav.MAV_CMD_NAV_TAKEOFF) == mav.MAV_RESULT_DENIED
    got = rig.exchange(
        _command(ep, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1), wait_for=has_ack(mav.MAV_CMD_COMPONENT_ARM_DISARM)
    )
    assert _ack(got, mav.MAV_CMD_COMPONENT_ARM_DISARM) == mav.MAV_RESULT_ACCEPTED and b.armed
    # takeoff: relative altitude (MAVProxy style), NaN yaw keeps the vehicle's heading
    got = rig.exchange(
        _command(ep, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), 0, 0, 5.0),
        wait_for=has_ack(mav.MAV_CMD_NAV_TAKEOFF),
    )
    assert _ack(got, mav.MAV_CMD_NAV_TAKEOFF) == mav.MAV_RESULT_ACCEPTED
    sp = rig.node.published(sp_key)[-1]
    assert sp.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and sp.type_mask == 2552 and sp.target_system == 1
    assert (sp.x, sp.y, sp.z, sp.yaw) == (1.0, -1.0, -5.0, 0.25)
    assert b.custom_mode == PX4_MODES["TAKEOFF"]
    rig.telemetry(n=1.0, e=-1.0, d=-4.9)  # arrived: PX4 switches to hold (AUTO.LOITER)
    b.poll()
    assert b.custom_mode == PX4_MODES["LOITER"]
    # takeoff as AMSL (PX4/QGroundControl style) and with a yaw in degrees
    rig.exchange(
        _command(ep, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 90.0, 0, 0, DEFAULT_HOME[2] + 4.0),
        wait_for=has_ack(mav.MAV_CMD_NAV_TAKEOFF),
    )
    sp = rig.node.published(sp_key)[-1]
    assert sp.z == -4.0 and sp.yaw == pytest.approx(math.pi / 2)
    # takeoff above the altitude limit: denied, with a STATUSTEXT
    n_sp = len(rig.node.published(sp_key))
    got = rig.exchange(
        _command(ep, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), 0, 0, 100.0),
        wait_for=lambda g: has_ack(mav.MAV_CMD_NAV_TAKEOFF)(g) and of_type(g, "STATUSTEXT"),
    )
    assert _ack(got, mav.MAV_CMD_NAV_TAKEOFF) == mav.MAV_RESULT_DENIED
    assert "above the 30 m limit" in "".join(t.text for t in of_type(got, "STATUSTEXT"))  # chunked past 50 chars
    assert len(rig.node.published(sp_key)) == n_sp
    # land: D = 0 above the current N, E
    rig.telemetry(n=2.0, e=3.0, d=-4.0)
    got = rig.exchange(_command(ep, mav.MAV_CMD_NAV_LAND), wait_for=has_ack(mav.MAV_CMD_NAV_LAND))
    assert _ack(got, mav.MAV_CMD_NAV_LAND) == mav.MAV_RESULT_ACCEPTED
    sp = rig.node.published(sp_key)[-1]
    assert (sp.x, sp.y, sp.z) == (2.0, 3.0, 0.0) and b.custom_mode == PX4_MODES["LAND"]
    # return to launch: climb to RTL_RETURN_ALT (10 m) where it is, then home at that altitude
    got = rig.exchange(
        _command(ep, mav.MAV_CMD_NAV_RETURN_TO_LAUNCH), wait_for=has_ack(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH)
    )
    assert _ack(got, mav.MAV_CMD_NAV_RETURN_TO_LAUNCH) == mav.MAV_RESULT_ACCEPTED
    sp = rig.node.published(sp_key)[-1]
    assert (sp.x, sp.y, sp.z) == (2.0, 3.0, -10.0) and b.custom_mode == PX4_MODES["RTL"]
    rig.telemetry(n=2.0, e=3.0, d=-9.9)
    b.poll()
    sp = rig.node.published(sp_key)[-1]
    assert (sp.x, sp.y, sp.z) == (0.0, 0.0, -10.0) and b.custom_mode == PX4_MODES["RTL"]
    # the heartbeat shows the mode
    rig.clock.t += 1.0
    b.poll()
    assert of_type(rig.client.pump(0.2), "HEARTBEAT")[-1].custom_mode == PX4_MODES["RTL"]
    # messages on request
    got = rig.exchange(
        _command(ep, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION),
        wait_for=lambda g: of_type(g, "AUTOPILOT_VERSION"),
    )
    assert _ack(got, mav.MAV_CMD_REQUEST_MESSAGE) == mav.MAV_RESULT_ACCEPTED
    av = of_type(got, "AUTOPILOT_VERSION")[0]
    assert av.capabilities & mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert av.capabilities & mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    assert not av.capabilities & mav.MAV_PROTOCOL_CAPABILITY_FTP
    got = rig.exchange(
        _command(ep, mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1), wait_for=lambda g: of_type(g, "AUTOPILOT_VERSION")
    )
    assert _ack(got, mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES) == mav.MAV_RESULT_ACCEPTED
    got = rig.exchange(
        _command(ep, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_HOME_POSITION),
        wait_for=lambda g: of_type(g, "HOME_POSITION"),
    )
    assert _ack(got, mav.MAV_CMD_REQUEST_MESSAGE) == mav.MAV_RESULT_ACCEPTED
    got = rig.exchange(_command(ep, mav.MAV_CMD_REQUEST_MESSAGE, 12345), wait_for=has_ack(mav.MAV_CMD_REQUEST_MESSAGE))
    assert _ack(got, mav.MAV_CMD_REQUEST_MESSAGE) == mav.MAV_RESULT_DENIED
    # message intervals
    got = rig.exchange(
        _command(ep, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE, 100000),
        wait_for=has_ack(mav.MAV_CMD_SET_MESSAGE_INTERVAL),
    )
    assert _ack(got, mav.MAV_CMD_SET_MESSAGE_INTERVAL) == mav.MAV_RESULT_ACCEPTED
    assert b.intervals[mav.MAVLINK_MSG_ID_ATTITUDE] == pytest.approx(0.1)
    got = rig.exchange(
        _command(ep, mav.MAV_CMD_GET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE),
        wait_for=lambda g: of_type(g, "MESSAGE_INTERVAL"),
    )
    assert of_type(got, "MESSAGE_INTERVAL")[0].interval_us == 100000
    got = rig.exchange(
        _command(ep, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 12345, 100000),
        wait_for=has_ack(mav.MAV_CMD_SET_MESSAGE_INTERVAL),
    )
    assert _ack(got, mav.MAV_CMD_SET_MESSAGE_INTERVAL) == mav.MAV_RESULT_DENIED
    # arm again: accepted (already armed); disarm in air: denied as PX4 does; anything else is unsupported
    got = rig.exchange(
        _command(ep, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1), wait_for=has_ack(mav.MAV_CMD_COMPONENT_ARM_DISARM)
    )
    assert _ack(got, mav.MAV_CMD_COMPONENT_ARM_DISARM) == mav.MAV_RESULT_ACCEPTED
    got = rig.exchange(
        _command(ep, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0), wait_for=has_ack(mav.MAV_CMD_COMPONENT_ARM_DISARM)
    )
    assert _ack(got, mav.MAV_CMD_COMPONENT_ARM_DISARM) == mav.MAV_RESULT_DENIED and b.armed
    got = rig.exchange(_command(ep, mav.MAV_CMD_DO_SET_SERVO, 1, 1500), wait_for=has_ack(mav.MAV_CMD_DO_SET_SERVO))
    assert _ack(got, mav.MAV_CMD_DO_SET_SERVO) == mav.MAV_RESULT_UNSUPPORTED
    assert b.command_rejections["MAV_CMD_DO_SET_SERVO"] == 1 and b.command_rejections["MAV_CMD_NAV_TAKEOFF"] >= 2
    # COMMAND_INT goes through the same handler (takeoff with a relative-altitude frame)
    rig.exchange(
        ep.mav.command_int_encode(
            1, 1, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, float("nan"), 0, 0, 3.0
        ).pack(ep.mav),
        wait_for=has_ack(mav.MAV_CMD_NAV_TAKEOFF),
    )
    assert rig.node.published(sp_key)[-1].z == -3.0
    # another system's command: no ACK, counted
    before = b.wrong_target
    got = rig.exchange(_command(ep, mav.MAV_CMD_NAV_LAND, target=7))
    assert not of_type(got, "COMMAND_ACK") and b.wrong_target == before + 1


def test_setpoints_from_the_gcs(rig):
    ep, b = rig.client.ep, rig.bridge
    sp_key = rig.node.keys.setpoint
    rig.telemetry()
    rig.ground()

    def target(x, y, z, yaw=0.0, mask=2552, frame=mav.MAV_FRAME_LOCAL_NED):
        return ep.mav.set_position_target_local_ned_encode(
            0, 1, 1, frame, mask, x, y, z, 0, 0, 0, 0, 0, 0, yaw, 0
        ).pack(ep.mav)

    rig.exchange(target(1.5, -1.0, -2.0, 0.3))
    # PX4's offboard contract: the stream comes first, then the mode switch and the arm
    assert [(s.x, s.y, s.z) for s in rig.node.published(sp_key)] == [(0.0, 0.0, 0.0)]  # held on the ground
    got = rig.exchange(_command(ep, mav.MAV_CMD_DO_SET_MODE, 1, 6), wait_for=lambda g: of_type(g, "COMMAND_ACK"))
    assert _ack(got, mav.MAV_CMD_DO_SET_MODE) == mav.MAV_RESULT_ACCEPTED and b.custom_mode == PX4_MODES["OFFBOARD"]
    got = rig.exchange(_command(ep, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1), wait_for=lambda g: of_type(g, "COMMAND_ACK"))
    assert _ack(got, mav.MAV_CMD_COMPONENT_ARM_DISARM) == mav.MAV_RESULT_ACCEPTED
    rig.node.pubs[sp_key].frames.pop(0)
    (sp,) = rig.node.published(sp_key)
    assert (sp.target_system, sp.coordinate_frame, sp.type_mask) == (1, mav.MAV_FRAME_LOCAL_NED, 2552)
    assert (sp.x, sp.y, sp.z, sp.yaw) == pytest.approx((1.5, -1.0, -2.0, 0.3))
    assert sp.get_srcSystem() == 255 and sp.get_srcComponent() == mav.MAV_COMP_ID_UDP_BRIDGE
    rig.exchange(target(1.5, -1.0, -2.0, 0.3))  # a 10 Hz stream of the same target is not re-sent every time
    assert len(rig.node.published(sp_key)) == 1
    rig.clock.t += 1.5
    rig.telemetry()
    rig.exchange(target(1.5, -1.0, -2.0, 0.3))  # ... but refreshed once a second
    assert len(rig.node.published(sp_key)) == 2
    for frame, why in (
        (target(60.0, 0.0, -2.0), "geofence"),
        (target(1.0, 0.0, -40.0), "above"),
        (target(float("nan"), 0.0, -1.0), "finite"),
        (target(1.0, 0.0, -1.0, mask=3527), "type_mask"),  # velocity only
        (target(1.0, 0.0, -1.0, mask=3576), "type_mask"),  # position without yaw
        (target(1.0, 0.0, -1.0, frame=mav.MAV_FRAME_BODY_NED), "frame"),
    ):
        got = rig.exchange(frame, wait_for=lambda g: of_type(g, "STATUSTEXT"))
        texts = "".join(t.text for t in of_type(got, "STATUSTEXT"))
        assert why in texts, (why, texts)
    assert len(rig.node.published(sp_key)) == 2 and b.setpoints_rejected == 6
    # rejections also go to the dashboard's event log
    events = [m.text for m in rig.node.published(rig.node.keys.events)]
    assert any(t.startswith("gcs: setpoint rejected") for t in events), events


def test_bad_udp_input_is_counted_never_raises(rig):
    ep, b = rig.client.ep, rig.bridge
    v1 = ep.mav.heartbeat_encode(6, 8, 0, 0, 4).pack(ep.mav, force_mavlink1=True)
    bad_crc = bytearray(ep.heartbeat(type=6, autopilot=8))
    bad_crc[-1] ^= 0xFF
    unknown = bytes([0xFD, 4, 0, 0, 0, 255, 190, 0xF8, 0x2A, 0]) + b"\x01\x02\x03\x04" + b"\x00\x00"  # id 11000
    signed = bytearray(ep.heartbeat(type=6, autopilot=8))
    signed[2] = 1
    wrong = ep.build("PARAM_SET", target_system=9, target_component=1, param_id=b"WH_KP", param_value=9.0, param_type=9)
    long_text = b"\xfd" + os.urandom(300)
    rig.exchange(
        b"",
        b"garbage that is not mavlink",
        bytes(v1),
        bytes(bad_crc),
        unknown,
        bytes(signed) + b"\x00" * 13,
        wrong,
        long_text,
        b"\xfd\x09",
        os.urandom(1000),
    )
    rejects = b.rx_ep.rejects.as_dict()
    for reason in ("bad_magic", "bad_crc", "unknown_message", "bad_flags", "truncated"):
        assert rejects.get(reason, 0) >= 1, (reason, rejects)
    assert b.wrong_target == 1 and b.param("WH_KP") == 2.0
    assert b.internal_errors == 0
    # still serving
    got = rig.exchange(
        ep.build("PARAM_REQUEST_READ", target_system=1, target_component=1, param_id=b"WH_KP", param_index=-1),
        wait_for=lambda g: of_type(g, "PARAM_VALUE"),
    )
    assert of_type(got, "PARAM_VALUE")[0].param_value == 2.0
    # and the count shows in SYS_STATUS.errors_comm
    rig.telemetry()
    rig.clock.t += 1.0
    b.poll()
    assert of_type(rig.client.pump(0.2), "SYS_STATUS")[-1].errors_comm == b.bad_input >= 6


def test_mission_and_ftp_are_answered_at_once(rig):
    ep = rig.client.ep
    got = rig.exchange(
        ep.mav.mission_request_list_encode(1, 1, 0).pack(ep.mav),
        ep.mav.mission_request_list_encode(1, 1, mav.MAV_MISSION_TYPE_FENCE).pack(ep.mav),
        wait_for=lambda g: len(of_type(g, "MISSION_COUNT")) >= 2,
    )
    if rig.bridge.missions is None:  # without the mission module: "no mission" of every type
        assert [(m.count, m.mission_type) for m in of_type(got, "MISSION_COUNT")] == [(0, 0), (0, 1)]
    else:  # with it: no mission yet, and fences are not supported
        assert [(m.count, m.mission_type) for m in of_type(got, "MISSION_COUNT")] == [(0, 0)]
        assert [a.type for a in of_type(got, "MISSION_ACK")] == [mav.MAV_MISSION_UNSUPPORTED]
    req = list(struct.pack("<HBBBBBBI", 7, 0, 4, 0, 0, 0, 0, 0) + b"@PARAM/param.pck\x00")  # OpenFileRO
    req += [0] * (251 - len(req))
    got = rig.exchange(
        ep.mav.file_transfer_protocol_encode(0, 1, 1, req).pack(ep.mav),
        wait_for=lambda g: of_type(g, "FILE_TRANSFER_PROTOCOL"),
    )
    (nak,) = of_type(got, "FILE_TRANSFER_PROTOCOL")
    seq, _session, opcode, size, req_opcode = struct.unpack_from("<HBBBB", bytes(nak.payload))
    assert (seq, opcode, size, req_opcode, nak.target_system, nak.target_component) == (8, 129, 1, 4, 255, 190)


def test_do_set_mode_ping_and_stream_intervals(rig):
    ep, b = rig.client.ep, rig.bridge
    rig.telemetry()
    rig.ground()
    ack = lambda cmd: lambda g: any(a.command == cmd for a in of_type(g, "COMMAND_ACK"))  # noqa: E731
    # DO_SET_MODE with PX4's main / sub modes: hold is fine on the ground, stick modes are not emulated
    got = rig.exchange(_command(ep, mav.MAV_CMD_DO_SET_MODE, 1, 4, 3), wait_for=ack(mav.MAV_CMD_DO_SET_MODE))
    assert _ack(got, mav.MAV_CMD_DO_SET_MODE) == mav.MAV_RESULT_ACCEPTED and b.custom_mode == PX4_MODES["LOITER"]
    got = rig.exchange(_command(ep, mav.MAV_CMD_DO_SET_MODE, 1, 1, 0), wait_for=ack(mav.MAV_CMD_DO_SET_MODE))
    assert _ack(got, mav.MAV_CMD_DO_SET_MODE) == mav.MAV_RESULT_UNSUPPORTED
    got = rig.exchange(_command(ep, mav.MAV_CMD_DO_SET_MODE, 0, 4, 3), wait_for=ack(mav.MAV_CMD_DO_SET_MODE))
    assert _ack(got, mav.MAV_CMD_DO_SET_MODE) == mav.MAV_RESULT_UNSUPPORTED  # no custom-mode flag
    got = rig.exchange(_command(ep, mav.MAV_CMD_DO_SET_MODE, 1, 6, 0), wait_for=ack(mav.MAV_CMD_DO_SET_MODE))
    assert _ack(got, mav.MAV_CMD_DO_SET_MODE) == mav.MAV_RESULT_TEMPORARILY_REJECTED  # offboard: no stream
    assert "stream setpoints first" in "".join(t.text for t in of_type(got, "STATUSTEXT"))
    got = rig.exchange(_command(ep, mav.MAV_CMD_MISSION_START), wait_for=ack(mav.MAV_CMD_MISSION_START))
    assert _ack(got, mav.MAV_CMD_MISSION_START) == mav.MAV_RESULT_TEMPORARILY_REJECTED  # no mission uploaded
    assert b.command_rejections["MAV_CMD_DO_SET_MODE"] == 3
    # PING: a request is answered to its sender with its time and sequence
    got = rig.exchange(ep.mav.ping_encode(123456789, 42, 0, 0).pack(ep.mav), wait_for=lambda g: of_type(g, "PING"))
    (pong,) = of_type(got, "PING")
    assert (pong.time_usec, pong.seq, pong.target_system, pong.target_component) == (123456789, 42, 255, 190)
    # SET_MESSAGE_INTERVAL for the new streams; GET reports it back
    for mid in (mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, mav.MAVLINK_MSG_ID_BATTERY_STATUS):
        got = rig.exchange(
            _command(ep, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 200000), wait_for=ack(mav.MAV_CMD_SET_MESSAGE_INTERVAL)
        )
        assert _ack(got, mav.MAV_CMD_SET_MESSAGE_INTERVAL) == mav.MAV_RESULT_ACCEPTED
        assert b.intervals[mid] == pytest.approx(0.2)
    rig.client.pump(0.1)
    t0 = rig.clock.t
    got = []
    for k in range(1, 101):  # 1 s of fake time: 5 of each at 5 Hz (±1: float rounding of due times)
        rig.clock.t = t0 + k * 0.01
        if k % 10 == 0:
            rig.telemetry()
        b.poll()
        got += rig.client.pump(0.0)
    got += rig.client.pump(0.2)
    assert abs(len(of_type(got, "EXTENDED_SYS_STATE")) - 5) <= 1 and abs(len(of_type(got, "BATTERY_STATUS")) - 5) <= 1


def test_int32_params_and_live_px4_params(rig):
    ep, b = rig.client.ep, rig.bridge
    rig.telemetry()
    rig.ground()

    def int_set(name, value):
        raw = struct.unpack("<f", struct.pack("<i", value))[0]
        return ep.build(
            "PARAM_SET", target_system=1, target_component=1, param_id=name.encode(), param_value=raw,
            param_type=mav.MAV_PARAM_TYPE_INT32,
        )  # fmt: skip

    got = rig.exchange(int_set("NAV_DLL_ACT", 2), wait_for=lambda g: of_type(g, "PARAM_VALUE"))
    (pv,) = of_type(got, "PARAM_VALUE")
    assert pv.param_type == mav.MAV_PARAM_TYPE_INT32 and struct.unpack("<i", struct.pack("<f", pv.param_value))[0] == 2
    assert b.param("NAV_DLL_ACT") == 2.0 and b.flight.config.datalink_action == 2  # live
    got = rig.exchange(int_set("NAV_DLL_ACT", 5), wait_for=lambda g: of_type(g, "STATUSTEXT"))
    assert b.param("NAV_DLL_ACT") == 2.0 and "NAV_DLL_ACT rejected" in of_type(got, "STATUSTEXT")[0].text
    # MIS_TAKEOFF_ALT is the NaN-altitude takeoff; GF_MAX_HOR_DIST tightens the setpoint fence at once
    rig.exchange(_param_set(ep, "MIS_TAKEOFF_ALT", 4.0), wait_for=lambda g: of_type(g, "PARAM_VALUE"))
    rig.exchange(_param_set(ep, "GF_MAX_HOR_DIST", 10.0), wait_for=lambda g: of_type(g, "PARAM_VALUE"))
    assert b.limits.geofence_m == 10.0
    got = rig.exchange(_param_set(ep, "GF_MAX_HOR_DIST", 80.0), wait_for=lambda g: of_type(g, "STATUSTEXT"))
    assert b.param("GF_MAX_HOR_DIST") == 10.0 and "above the loop's limit" in of_type(got, "STATUSTEXT")[0].text
    rig.exchange(_command(ep, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1), wait_for=lambda g: of_type(g, "COMMAND_ACK"))
    rig.exchange(
        _command(ep, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), 0, 0, float("nan")),
        wait_for=lambda g: of_type(g, "COMMAND_ACK"),
    )
    assert rig.node.published(rig.node.keys.setpoint)[-1].z == -4.0
    # the speed limits go to the ground's shaper: a PARAM_SET on the mode key (the lower of UP/DN is vertical)
    rig.exchange(_param_set(ep, "MPC_XY_VEL_MAX", 0.8), wait_for=lambda g: of_type(g, "PARAM_VALUE"))
    rig.exchange(_param_set(ep, "MPC_Z_VEL_MAX_DN", 0.6), wait_for=lambda g: of_type(g, "PARAM_VALUE"))
    sent = [m for m in rig.node.published(rig.node.keys.mode) if m.get_type() == "PARAM_SET"]
    assert [(m.param_id, round(m.param_value, 6), m.target_system) for m in sent] == [
        ("SHAPE_SPEED_H", 0.8, 1),
        ("SHAPE_SPEED_V", 0.6, 1),
    ]
    got = rig.exchange(_param_set(ep, "MPC_XY_VEL_MAX", 5.0), wait_for=lambda g: of_type(g, "STATUSTEXT"))
    assert "command filters saturate" in "".join(t.text for t in of_type(got, "STATUSTEXT"))
    assert b.param("MPC_XY_VEL_MAX") == pytest.approx(0.8)
    # a failsafe is told: offboard stream lost
    target = ep.mav.set_position_target_local_ned_encode(
        0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 2552, 1.0, 0.0, -4.0, 0, 0, 0, 0, 0, 0, 0.0, 0
    ).pack(ep.mav)
    rig.exchange(target)
    got = rig.exchange(_command(ep, mav.MAV_CMD_DO_SET_MODE, 1, 6), wait_for=lambda g: of_type(g, "COMMAND_ACK"))
    assert _ack(got, mav.MAV_CMD_DO_SET_MODE) == mav.MAV_RESULT_ACCEPTED
    got = rig.exchange(target)  # outside the geofence of 10 m? no: 1 m north, flown
    rig.clock.t += 1.5
    rig.telemetry(d=-4.0)
    b.poll()
    texts = [t.text for t in of_type(rig.client.pump(0.2), "STATUSTEXT")]
    assert any("offboard setpoints lost" in t for t in texts), texts
    assert b.custom_mode == PX4_MODES["LOITER"]
    failsafe = [m.text for m in rig.node.published(rig.node.keys.events)]
    assert any("offboard setpoints lost" in t for t in failsafe)  # critical: also in the dashboard's log


def test_disarmed_it_stays_on_the_ground_whatever_else_sends(rig):
    b, sp_key = rig.bridge, rig.node.keys.setpoint
    rig.telemetry()
    rig.ground()
    b.poll()
    assert [(m.x, m.y, m.z) for m in rig.node.published(sp_key)] == [(0.0, 0.0, 0.0)]
    rig.ground(setpoint=(5.0, 0.0, -3.0, 0.0))  # e.g. the dashboard: while disarmed the hold is sent again
    for _ in range(3):
        rig.clock.t += 1.0
        rig.telemetry()
        rig.ground(setpoint=(5.0, 0.0, -3.0, 0.0))
        b.poll()
    assert [(m.x, m.y, m.z) for m in rig.node.published(sp_key)] == [(0.0, 0.0, 0.0)] * 2
    b.flight.arm(rig.clock.t, fresh=True)  # armed, another source's setpoint is let be
    for _ in range(3):
        rig.clock.t += 1.0
        rig.telemetry()
        rig.ground(setpoint=(5.0, 0.0, -3.0, 0.0))
        b.poll()
    assert len(rig.node.published(sp_key)) == 2


def test_several_ground_stations():
    node = FakeNode()
    clock = Clock()
    b = GcsBridge(node, "udpin:127.0.0.1:0", clock=clock)
    one, two = Client(), Client()
    veh = MavEndpoint(1, 1)
    try:
        for c in (one, two):
            c.send(c.ep.heartbeat(type=mav.MAV_TYPE_GCS, autopilot=mav.MAV_AUTOPILOT_INVALID), b.local_address)
        deadline = time.monotonic() + 5
        while b.rx_datagrams < 2 and time.monotonic() < deadline:
            select.select([b.sock], [], [], 0.05)
            b.poll()
        node.session.deliver(node.keys.telemetry, veh.local_position_ned(10, 0.5, 0.0, -1.0, 0, 0, 0))
        clock.t += 1.0
        b.poll()
        for c in (one, two):  # both get the streams
            assert of_type(c.pump(0.2), "HEARTBEAT"), c.port
        # a request is answered to its sender only
        two.send(
            two.ep.build("PARAM_REQUEST_READ", target_system=1, target_component=1, param_id=b"WH_KP", param_index=-1),
            b.local_address,
        )
        while b.rx_datagrams < 3 and time.monotonic() < deadline:
            select.select([b.sock], [], [], 0.05)
            b.poll()
        assert of_type(two.pump(0.2), "PARAM_VALUE") and not of_type(one.pump(0.2), "PARAM_VALUE")
        # one that goes quiet is forgotten after 30 s; the other stays
        for k in range(31):
            clock.t += 1.0
            node.session.deliver(node.keys.telemetry, veh.local_position_ned(10, 0.5, 0.0, -1.0, 0, 0, 0))
            if k % 5 == 0:
                two.send(two.ep.heartbeat(type=mav.MAV_TYPE_GCS, autopilot=mav.MAV_AUTOPILOT_INVALID), b.local_address)
                select.select([b.sock], [], [], 0.2)
            b.poll()
        one.pump(0.1), two.pump(0.1)
        clock.t += 1.0
        node.session.deliver(node.keys.telemetry, veh.local_position_ned(10, 0.5, 0.0, -1.0, 0, 0, 0))
        b.poll()
        assert of_type(two.pump(0.2), "HEARTBEAT") and not one.pump(0.2)
    finally:
        b.close()
        one.close()
        two.close()


class _FakeProtocol:
    """The mission contract's MissionProtocol, reduced: an upload of any count accepts two items."""

    def __init__(self, *, system_id, component_id, home, max_horizontal_m, max_vertical_m):
        self.items, self.generation, self.rejected = (), 0, 0
        self.fence = (max_horizontal_m, max_vertical_m)
        self.seen, self.polls = [], 0
        self.ep = MavEndpoint(system_id, component_id, dialect=mav)  # the contract: messages of the whole dialect

    def handle(self, msg, now):
        self.seen.append(msg.get_type())
        if msg.get_type() == "MISSION_COUNT":
            self.items, self.generation = ("wp0", "wp1"), self.generation + 1
            return [self.ep.mav.mission_ack_encode(msg.get_srcSystem(), msg.get_srcComponent(), 0, 0)]
        return []

    def poll(self, now):
        self.polls += 1
        return []


class _FakeRunner:
    """The contract's MissionRunner: fly to (2, 0, -3), then (2, 2, -3), then land; says MISSION_CURRENT."""

    def __init__(self, items, *, home, takeoff_alt_m, acceptance_radius_m=0.5):
        self.items, self.current, self.args = items, 0, (home, takeoff_alt_m, acceptance_radius_m)

    def start(self, seq=0, now=0.0):
        self.current = seq

    def step(self, position_ned, yaw, now):
        legs = [(2.0, 0.0, -3.0, 0.0), (2.0, 2.0, -3.0, 0.0)]
        if self.current < len(legs) and math.dist(position_ned, legs[self.current][:3]) < 0.5:
            self.current += 1
        msgs = [mav.MAVLink_mission_current_message(self.current, 2, 0, 0)]
        if self.current >= len(legs):
            return SimpleNamespace(target=None, action="land", speed_m_s=None, messages=msgs)
        speed = 0.8 if self.current == 1 else None  # a DO_CHANGE_SPEED on the second leg
        return SimpleNamespace(target=legs[self.current], action="fly", speed_m_s=speed, messages=msgs)


def test_missions_are_routed_and_flown_through_the_contract(monkeypatch):
    """The bridge's side of the mission interface, against fakes of mission.py's classes."""
    import wavehil.app.gcs.bridge as bridge_module

    monkeypatch.setattr(
        bridge_module, "_mission", SimpleNamespace(MissionProtocol=_FakeProtocol, MissionRunner=_FakeRunner)
    )
    node, clock, client = FakeNode(), Clock(), Client()
    b = GcsBridge(node, f"udp:127.0.0.1:{client.port}", vehicle_id=1, clock=clock)
    ep = client.ep
    veh = MavEndpoint(1, 1)

    def telemetry(n=0.0, e=0.0, d=0.0):
        node.session.deliver(node.keys.telemetry, veh.local_position_ned(1000, n, e, d, 0, 0, 0))

    def send(frame):
        before = b.rx_datagrams
        client.send(frame, b.local_address)
        deadline = time.monotonic() + 2
        while b.rx_datagrams == before and time.monotonic() < deadline:
            select.select([b.sock], [], [], 0.05)
            b.poll()
        return client.pump(0.2)

    try:
        assert b.missions.fence == (50.0, 30.0)
        telemetry()
        got = send(_command(ep, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
        assert of_type(got, "AUTOPILOT_VERSION")[0].capabilities & mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        got = send(_command(ep, mav.MAV_CMD_MISSION_START))
        assert _ack(got, mav.MAV_CMD_MISSION_START) == mav.MAV_RESULT_TEMPORARILY_REJECTED  # nothing uploaded
        got = send(ep.mav.mission_count_encode(1, 1, 2, 0).pack(ep.mav))
        assert of_type(got, "MISSION_ACK") and b.missions.seen == ["MISSION_COUNT"] and b.missions.polls > 0
        # AUTO.MISSION by DO_SET_MODE (main 4, sub 4); arming starts it
        got = send(_command(ep, mav.MAV_CMD_DO_SET_MODE, 1, 4, 4))
        assert _ack(got, mav.MAV_CMD_DO_SET_MODE) == mav.MAV_RESULT_ACCEPTED and b.custom_mode == PX4_MODES["MISSION"]
        send(_command(ep, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1))
        assert b.flight.runner.args == ((47.397742, 8.545594, 488.0), 2.5, 0.5)  # home, MIS_TAKEOFF_ALT, NAV_ACC_RAD
        sp_key = node.keys.setpoint
        for pos in ((0.0, 0.0, -1.0), (2.0, 0.0, -3.0), (2.0, 2.0, -3.0)):
            clock.t += 0.1
            telemetry(*pos)
            b.poll()
        targets = [(m.x, m.y, m.z) for m in node.published(sp_key)]
        assert targets == [(0.0, 0.0, 0.0), (2.0, 0.0, -3.0), (2.0, 2.0, -3.0), (2.0, 2.0, 0.0)]
        assert b.flight.landed_state == mav.MAV_LANDED_STATE_LANDING
        # the DO_CHANGE_SPEED went to the ground's shaper for its leg, then MPC_XY_VEL_MAX again
        speeds = [(m.param_id, round(m.param_value, 6)) for m in node.published(node.keys.mode)]
        assert speeds == [("SHAPE_SPEED_H", 0.8), ("SHAPE_SPEED_H", 1.5)], speeds
        currents = [m.seq for m in of_type(client.pump(0.2), "MISSION_CURRENT")]
        assert currents[:3] == [0, 1, 2], currents
    finally:
        b.close()
        client.close()


def test_udpin_mode_and_thread():
    node = FakeNode()
    b = GcsBridge(node, "udpin:127.0.0.1:0").start()
    c = Client()
    try:
        veh = MavEndpoint(1, 1)
        c.send(c.ep.heartbeat(type=mav.MAV_TYPE_GCS, autopilot=mav.MAV_AUTOPILOT_INVALID), b.local_address)
        deadline = time.monotonic() + 5
        got = []
        while time.monotonic() < deadline and not (of_type(got, "HEARTBEAT") and of_type(got, "LOCAL_POSITION_NED")):
            node.session.deliver(node.keys.telemetry, veh.local_position_ned(10, 0.5, 0.0, -1.0, 0, 0, 0))
            got += c.pump(0.05)
        assert of_type(got, "HEARTBEAT") and of_type(got, "LOCAL_POSITION_NED")
        assert b.gcs_heartbeats == 1 and b.remote == ("127.0.0.1", c.port)
    finally:
        b.close()
        c.close()
    assert not b._thread.is_alive() and b.sock.fileno() == -1 and node.session.subs == []
    b.close()  # idempotent


# --------------------------------------------------------------------------- integration: real processes
def free_base_port() -> int:
    return _free_base_port(13000)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def alive_pids(pids) -> list[int]:
    out = []
    for pid in pids:
        try:
            with open(f"/proc/{pid}/stat") as fh:
                if fh.read().split(")")[-1].split()[0] != "Z":
                    out.append(pid)
        except OSError:
            pass
    return out


def stop(proc: subprocess.Popen, grace=10.0) -> int:
    """SIGINT the process group we started, SIGKILL it after ``grace`` seconds."""
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGINT)
        except ProcessLookupError:
            pass
        try:
            proc.wait(timeout=grace)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return proc.returncode


class LineReader:
    """Collect a subprocess's output lines on a thread so waits can be bounded."""

    def __init__(self, stream):
        self.lines: list[str] = []
        self.cond = threading.Condition()
        self.thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self.thread.start()

    def _read(self, stream):
        for line in stream:
            with self.cond:
                self.lines.append(line.rstrip("\n"))
                self.cond.notify_all()

    def wait_for(self, predicate, timeout) -> bool:
        deadline = time.monotonic() + timeout
        with self.cond:
            while not predicate(self.lines):
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                self.cond.wait(remaining)
            return True

    def text(self) -> str:
        with self.cond:
            return "\n".join(self.lines)


@pytest.fixture(scope="module")
def system(tmp_path_factory):
    """A running `wavehil up` (120 s budget; stopped by SIGINT when the tests are done) and a tester node."""
    base = free_base_port()
    log_path = tmp_path_factory.mktemp("up") / "up.log"
    log = open(log_path, "w")
    up = subprocess.Popen(
        [PY, "-m", "wavehil", "up", "--headless", "--quiet", "--duration", "120", "--base-port", str(base)],
        cwd=ROOT,
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    log.close()
    transport = TransportConfig(
        mode="peer",
        connect=tuple(local_endpoint(r, base) for r in ("netem", "vehicle", "ground")),
        extra=(("connect/retry", {"period_init_ms": 100, "period_max_ms": 200, "period_increase_factor": 1.5}),),
    )
    node = Node("tester", Keys(1), transport)
    try:
        node.watch_presence()
        missing = node.presence.wait_for({"vehicle.running", "ground.running", "netem.running"}, 60)
        assert not missing, f"not running: {missing}; up says:\n{log_path.read_text()[-2000:]}"
        yield SimpleNamespace(base=base, node=node, up=up)
    finally:
        node.close()
        code = stop(up, grace=20)
        assert code in (0, 130), f"up exited {code}"
        assert not leftover(base), "processes left behind"


@pytest.mark.system
def test_mavproxy_sees_the_quadrotor_and_commands_a_takeoff(system, tmp_path):
    port = free_udp_port()
    summary = tmp_path / "gcs.json"
    bridge = subprocess.Popen(
        [
            PY,
            "-m",
            "wavehil.app.gcs",
            "--gcs",
            f"udp:127.0.0.1:{port}",
            "--base-port",
            str(system.base),
            "--duration",
            "60",
            "--summary-file",
            str(summary),
        ],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    mp = subprocess.Popen(
        [
            PY,
            MAVPROXY,
            f"--master=udpin:127.0.0.1:{port}",
            "--non-interactive",
            "--no-state",
            "--mav20",
            # PX4 starts disarmed: arm, then take off (both repeated until they take: an early one finds no vehicle)
            "--cmd=repeat add 1 status GLOBAL_POSITION_INT; repeat add 3 arm throttle; repeat add 3 takeoff 2",
        ],
        cwd=str(tmp_path),
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        text=True,
        start_new_session=True,
    )
    out = LineReader(mp.stdout)
    pids = [bridge.pid, mp.pid]
    try:

        def seen(*needles):
            return lambda lines: all(any(n in ln for ln in lines) for n in needles)

        ok = out.wait_for(seen("Detected vehicle 1:1", "online system 1", "Mode LOITER", "ARMED", "Mode TAKEOFF"), 30)
        assert ok, out.text()[-3000:]
        ok = out.wait_for(seen(f"Received {len(PARAMS)} parameters", "Got COMMAND_ACK: NAV_TAKEOFF: ACCEPTED"), 20)
        assert ok, out.text()[-3000:]

        def positions(lines):
            found = []
            for ln in lines:
                if "GLOBAL_POSITION_INT {" in ln:
                    fields = dict(kv.split(" : ") for kv in ln.split("{", 1)[1].rstrip("}").split(", "))
                    found.append({k.strip(): float(v) for k, v in fields.items()})
            return found

        # MAVProxy's view of the position: at home, then climbing to 2 m (relative_alt in mm)
        climbed = out.wait_for(lambda lines: any(p["relative_alt"] > 1500 for p in positions(lines)), 20)
        assert climbed, out.text()[-3000:]
        for p in positions(out.lines):
            assert abs(p["lat"] - 473977420) < 2000 and abs(p["lon"] - 85455940) < 3000  # within ~20 m of home
            assert p["alt"] == pytest.approx(488000 + p["relative_alt"], abs=2)
        assert "fence breach" not in out.text()
    finally:
        stop(mp)
        code = stop(bridge)
    assert not alive_pids(pids), "MAVProxy or the bridge is still running"
    assert code == 0, bridge.stderr.read()[-2000:]
    s = json.loads(summary.read_text())
    assert s["gcs_heartbeats"] > 0 and s["rx_messages"].get("PARAM_REQUEST_LIST", 0) >= 1
    assert s["rx_messages"].get("COMMAND_LONG", 0) >= 1 and s["setpoints_forwarded"] >= 1
    assert s["rx_rejects"] == {} and s["internal_errors"] == 0


@pytest.mark.system
def test_gcs_setpoint_moves_the_vehicle(system):
    """A pymavlink GCS (udpin) streams position+yaw setpoints at 5 Hz; the vehicle gets within 0.3 m."""
    from pymavlink import mavutil

    port = free_udp_port()
    bridge = GcsBridge(
        system.node, f"udp:127.0.0.1:{port}", limits=SetpointLimits(50.0, 30.0, -5.0, 20.0), signing=signing_for_tests()
    )  # the system signs: the bridge verifies and signs too
    conn = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{port}", source_system=255, source_component=190, dialect="common"
    )
    try:
        bridge.start()
        hb = conn.wait_heartbeat(timeout=10)
        assert hb is not None and hb.get_srcSystem() == 1 and hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_PX4
        target = (1.5, -1.0, -2.5, 0.3)
        deadline = time.monotonic() + 25
        next_send = next_command = 0.0
        dist = math.inf
        texts = []
        sent = 0
        offboard_armed = False
        while time.monotonic() < deadline and dist >= 0.3:
            if time.monotonic() >= next_send:
                conn.mav.set_position_target_local_ned_send(
                    0, 1, 1, mavutil.mavlink.MAV_FRAME_LOCAL_NED, 2552, *target[:3], 0, 0, 0, 0, 0, 0, target[3], 0
                )
                sent += 1
                next_send = time.monotonic() + 0.2
            if sent >= 3 and not offboard_armed and time.monotonic() >= next_command:
                # PX4's offboard contract: a stream first, then OFFBOARD (DO_SET_MODE main 6), then arm
                conn.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
                conn.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
                next_command = time.monotonic() + 1.0
            msg = conn.recv_match(type=["LOCAL_POSITION_NED", "STATUSTEXT", "HEARTBEAT"], blocking=True, timeout=0.2)
            if msg is None:
                continue
            if msg.get_type() == "HEARTBEAT":
                offboard_armed = offboard_armed or (
                    msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
                    and msg.custom_mode == PX4_MODES["OFFBOARD"]
                )
            elif msg.get_type() == "STATUSTEXT":
                texts.append(msg.text)
            else:
                dist = math.dist((msg.x, msg.y, msg.z), target[:3])
        assert dist < 0.3, f"vehicle {dist:.2f} m from the target after 25 s; texts {texts}"
        g = conn.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=2)
        lat, lon, alt = ned_to_geodetic(*target[:3], DEFAULT_HOME)
        # within 0.4 m of the target: 1 m is 89.8 degE7 of latitude, 133 degE7 of longitude at 47.4°
        assert abs(g.lat - lat * 1e7) < 0.4 * 89.9 and abs(g.lon - lon * 1e7) < 0.4 * 133.0
        assert abs(g.relative_alt - 2500) < 400 and abs(g.alt - alt * 1000) < 400
        assert bridge.setpoints_forwarded >= 1 and bridge.bad_input == 0 and bridge.internal_errors == 0
        assert any("ground: setpoint 1.50,-1.00,-2.50" in t for t in texts), texts  # the ground station took it
    finally:
        bridge.close()
        conn.close()


@pytest.mark.system
def test_mavproxy_wp_load_flies_a_qgc_wpl_file(system, tmp_path):
    """MAVProxy loads a QGC WPL 110 file (item 0 = home) with ``wp load``, switches to MISSION and arms:
    the items are reached in order, the RTL item brings it home, it lands and disarms."""
    port = free_udp_port()
    lat0, lon0, alt0 = DEFAULT_HOME
    rows = [(0, 1, 0, 16, lat0, lon0, alt0), (1, 0, 3, 22, 0.0, 0.0, 2.0)]  # home (AMSL); takeoff to 2 m
    for seq, (n, e) in enumerate(((2.0, 0.0), (2.0, 2.0)), start=2):
        lat, lon, _ = ned_to_geodetic(n, e, 0.0, DEFAULT_HOME)
        rows.append((seq, 0, 3, 16, lat, lon, 2.5))  # NAV_WAYPOINT, relative altitude
    rows.append((4, 0, 3, 20, 0.0, 0.0, 0.0))  # NAV_RETURN_TO_LAUNCH
    plan = tmp_path / "square.waypoints"
    plan.write_text(
        "QGC WPL 110\n"
        + "".join(
            f"{seq}\t{cur}\t{frame}\t{cmd}\t0\t0.5\t0\t0\t{lat:.8f}\t{lon:.8f}\t{alt:.3f}\t1\n"
            for seq, cur, frame, cmd, lat, lon, alt in rows
        )
    )
    bridge = subprocess.Popen(
        [
            PY,
            "-m",
            "wavehil.app.gcs",
            "--gcs",
            f"udp:127.0.0.1:{port}",
            "--base-port",
            str(system.base),
            "--duration",
            "90",
        ],  # fmt: skip
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    mp = subprocess.Popen(
        [PY, MAVPROXY, f"--master=udpin:127.0.0.1:{port}", "--no-state", "--mav20"],
        cwd=str(tmp_path),
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        stdin=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    out = LineReader(mp.stdout)
    pids = [bridge.pid, mp.pid]

    def say(command):
        mp.stdin.write(command + "\n")
        mp.stdin.flush()

    def seen(*needles):
        return lambda lines: all(any(n in ln for ln in lines) for n in needles)

    try:
        assert out.wait_for(seen("online system 1"), 30), out.text()[-3000:]
        if out.wait_for(seen("already in air"), 3):  # after the other tests the vehicle flies: land it first
            say("long NAV_LAND")
            assert out.wait_for(seen("Disarmed after landing"), 40), out.text()[-3000:]
        landings = sum("Disarmed after landing" in ln for ln in out.lines)
        say("param set RTL_RETURN_ALT 3")  # return at 3 m, not the default 10 m (CI's time)
        for _ in range(8):  # MAVProxy sends the set from its idle loop and prints a value only when fetched
            say("param fetch RTL_RETURN_ALT")
            if out.wait_for(seen("RTL_RETURN_ALT = 3.0"), 2):
                break
        assert out.wait_for(seen("RTL_RETURN_ALT = 3.0"), 0.1), out.text()[-3000:]
        say(f"wp load {plan}")
        assert out.wait_for(seen("Sent all 5 waypoints"), 30), out.text()[-3000:]
        # AUTO.MISSION by DO_SET_MODE (MAVProxy 1.8.75's own `mode MISSION` fails for PX4 in pymavlink's
        # set_mode: "required argument is not a float"), then arm: the mission starts
        say("long DO_SET_MODE 1 4 4")
        assert out.wait_for(seen("Mode MISSION"), 15), out.text()[-3000:]
        say("arm throttle")
        # MAVProxy announces each new MISSION_CURRENT ("waypoint N"); RTL lands and disarms (PX4's STATUSTEXTs)
        ok = out.wait_for(
            lambda lines: (
                seen("waypoint 2", "waypoint 3", "waypoint 4", "RTL: landing at home")(lines)
                and sum("Disarmed after landing" in ln for ln in lines) > landings
            ),
            90,
        )
        assert ok, out.text()[-3000:]
        order = [int(ln.split("waypoint ")[1].split()[0]) for ln in out.lines if ln.strip().startswith("waypoint ")]
        assert [order.index(k) for k in (2, 3, 4)] == sorted(order.index(k) for k in (2, 3, 4)), order
        print(f"MAVProxy saw MISSION_CURRENT {order}; texts: {[ln for ln in out.lines if 'AP:' in ln][-6:]}")
        say("wp list")  # downloaded back: the same five items
        assert out.wait_for(seen("Requesting 5 waypoints"), 15), out.text()[-3000:]
    finally:
        stop(mp)
        code = stop(bridge)
    assert not alive_pids(pids), "MAVProxy or the bridge is still running"
    assert code == 0, bridge.stderr.read()[-2000:]
