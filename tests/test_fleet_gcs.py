"""A fleet behind one GCS endpoint (wavehil.app.gcs.fleetbridge): N MAVLink systems, one socket, one thread.

Unit tests drive a FleetBridge in poll mode with the fake Zenoh node, fake clock and raw UDP client of
tests/test_gcs.py: which system answers, whose key space a command reaches, PX4's rules for
target_system 0.  The system tests feed three vehicles' telemetry from a real Zenoh publisher on
loopback to a real ``wavehil gcs-bridge --vehicles 3`` process and check that MAVSDK discovers all
three systems and that MAVProxy lists them, switches to the second and arms it alone.
"""

from __future__ import annotations

import json
import math
import os
import select
import subprocess
import sys
import threading
import time
from types import SimpleNamespace

import pytest

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink.mavutil is imported anywhere in this process

from tests.support import free_base_port, leftover  # noqa: E402
from tests.test_gcs import EPSILON, Client, Clock, FakeNode, LineReader, alive_pids, of_type, stop  # noqa: E402
from wavehil.app.fleet import line_fleet  # noqa: E402
from wavehil.app.gcs.arguments import bridge_from_args  # noqa: E402
from wavehil.app.gcs.bridge import GcsBridge  # noqa: E402
from wavehil.app.gcs.fleetbridge import FleetBridge  # noqa: E402
from wavehil.app.gcs.geo import DEFAULT_HOME, geodetic_to_ned, ned_to_geodetic  # noqa: E402
from wavehil.app.gcs.params import PARAMS  # noqa: E402
from wavehil.groundstation.setpoint import SetpointLimits  # noqa: E402
from wavehil.shared.mavendpoint import MavEndpoint  # noqa: E402
from wavehil.shared.mavlink import wavehil_v20 as mav  # noqa: E402
from wavehil.shared.transport import Keys, Node, TransportConfig, local_endpoint  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PY = sys.executable
MAVPROXY = os.path.join(os.path.dirname(PY), "mavproxy.py")
IDS = (1, 2, 3)


# --------------------------------------------------------------------------- the rig
@pytest.fixture
def fleet_rig():
    node = FakeNode(vehicle_id=1)
    clock = Clock()
    client = Client()
    fleet = line_fleet(3, spacing_m=2.0)
    bridge = FleetBridge(
        node, f"udp:127.0.0.1:{client.port}", fleet, limits=SetpointLimits(50.0, 30.0, -5.0, 20.0), clock=clock
    )
    veh = {vid: MavEndpoint(vid, 1) for vid in IDS}

    def telemetry(vid, n=0.0, e=0.0, d=0.0, ms=1000):
        keys = Keys(vid)
        node.session.deliver(keys.telemetry, veh[vid].attitude(ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        node.session.deliver(keys.telemetry, veh[vid].local_position_ned(ms, n, e, d, 0.0, 0.0, 0.0))

    def all_on_ground():
        for vid in IDS:
            telemetry(vid)

    def exchange(*frames, timeout=2.0):
        """Send frames to the bridge, poll it until it has read them all, return what came back."""
        before = bridge.rx_datagrams
        for f in frames:
            client.send(f, bridge.local_address)
        deadline = time.monotonic() + timeout
        while bridge.rx_datagrams < before + len(frames) and time.monotonic() < deadline:
            select.select([bridge.sock], [], [], 0.05)
            bridge.poll()
        assert bridge.rx_datagrams == before + len(frames), "bridge did not read every datagram"
        return client.pump(0.2)

    def published(vid, what):
        return node.published(getattr(Keys(vid), what))

    rig = SimpleNamespace(
        node=node,
        clock=clock,
        client=client,
        bridge=bridge,
        telemetry=telemetry,
        all_on_ground=all_on_ground,
        exchange=exchange,
        published=published,
        m=client.ep.mav,
    )
    all_on_ground()
    bridge.poll()
    client.pump(0.2)  # the first streams
    yield rig
    bridge.close()
    client.close()


def frame(rig, msg) -> bytes:
    return msg.pack(rig.m)


def from_system(msgs, kind) -> dict[int, list]:
    out: dict[int, list] = {}
    for m in of_type(msgs, kind):
        out.setdefault(m.get_srcSystem(), []).append(m)
    return out


# --------------------------------------------------------------------------- unit tests: identity and homes
def test_each_vehicle_is_its_own_system_with_its_own_home(fleet_rig):
    rig = fleet_rig
    rig.clock.t += 2.0
    rig.telemetry(2, n=1.0, e=0.5, d=-2.0, ms=3000)  # vehicle 2 flies 1 m north, 0.5 m east of ITS home, 2 m up
    rig.telemetry(1, ms=3000)
    rig.telemetry(3, ms=3000)
    rig.bridge.poll()
    got = rig.client.pump(0.3)
    hb = from_system(got, "HEARTBEAT")
    assert set(hb) == set(IDS), {m.get_srcSystem() for m in got}
    assert all(
        m.type == mav.MAV_TYPE_QUADROTOR and m.autopilot == mav.MAV_AUTOPILOT_PX4 for v in hb.values() for m in v
    )
    assert all(m.get_srcComponent() == 1 for m in got)
    # LOCAL_POSITION_NED stays in each vehicle's own frame (origin at its home), as a PX4 reports it
    local = {vid: (ms[-1].x, ms[-1].y, ms[-1].z) for vid, ms in from_system(got, "LOCAL_POSITION_NED").items()}
    assert local == {1: (0.0, 0.0, 0.0), 2: (1.0, 0.5, -2.0), 3: (0.0, 0.0, 0.0)}
    # homes: the fleet homes (0, 2k, 0) m shifted onto --gcs-home; positions in the fleet frame on the map
    homes = {vid: ms[-1] for vid, ms in from_system(got, "HOME_POSITION").items()}
    glob = {vid: ms[-1] for vid, ms in from_system(got, "GLOBAL_POSITION_INT").items()}
    for k, vid in enumerate(IDS):
        n, e, d = geodetic_to_ned(homes[vid].latitude * 1e-7, homes[vid].longitude * 1e-7, homes[vid].altitude * 1e-3)
        # 1e-7 degree is 1.1 cm of latitude, 0.8 cm of longitude here: the encoding's rounding, no more
        assert math.dist((n, e, d), (0.0, 2.0 * k, 0.0)) < 0.02, (vid, n, e, d)
    g = glob[2]
    n, e, d = geodetic_to_ned(g.lat * 1e-7, g.lon * 1e-7, g.alt * 1e-3)
    assert math.dist((n, e, d), (1.0, 2.0 + 0.5, -2.0)) < 0.02 and g.relative_alt == 2000  # fleet = home + local
    s = rig.bridge.summary()
    assert s["systems"] == [1, 2, 3] and set(s["vehicles"]) == {"1", "2", "3"}
    assert s["params"]["MAV_SYS_ID"] == 1 and s["vehicles"]["3"]["params"]["MAV_SYS_ID"] == 3
    assert s["vehicles"]["2"]["home"][1] > s["vehicles"]["1"]["home"][1]  # east: a larger longitude
    print("homes (lat, lon):", {vid: (homes[vid].latitude, homes[vid].longitude) for vid in IDS})


# --------------------------------------------------------------------------- unit tests: routing by target_system
def test_commands_reach_their_target_system_only(fleet_rig):
    rig, m = fleet_rig, fleet_rig.m
    arm = m.command_long_encode(2, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    got = rig.exchange(frame(rig, arm))
    acks = from_system(got, "COMMAND_ACK")
    assert list(acks) == [2] and acks[2][0].result == mav.MAV_RESULT_ACCEPTED
    assert acks[2][0].target_system == 255 and acks[2][0].target_component == 190  # back to the sender
    members = rig.bridge.members
    assert [members[v].armed for v in IDS] == [False, True, False]
    hb = from_system(rig.client.pump(0.0) + got, "HEARTBEAT")
    rig.clock.t += 1.1
    rig.all_on_ground()
    rig.bridge.poll()
    hb = from_system(rig.client.pump(0.2), "HEARTBEAT")
    armed = {vid: bool(ms[-1].base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED) for vid, ms in hb.items()}
    assert armed == {1: False, 2: True, 3: False}
    # DO_SET_MODE to vehicle 3: only its mode changes
    got = rig.exchange(frame(rig, m.command_long_encode(3, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, 4, 6, 0, 0, 0, 0)))
    assert list(from_system(got, "COMMAND_ACK")) == [3]
    assert members[3].rx_messages.get("COMMAND_LONG") == 1 and "COMMAND_LONG" not in members[1].rx_messages


def test_params_missions_and_setpoints_reach_their_target_system_only(fleet_rig):
    rig, m = fleet_rig, fleet_rig.m
    members = rig.bridge.members
    # PARAM_REQUEST_READ of vehicle 3: its MAV_SYS_ID, from system 3 alone
    got = rig.exchange(frame(rig, m.param_request_read_encode(3, 1, b"MAV_SYS_ID", -1)))
    values = from_system(got, "PARAM_VALUE")
    assert list(values) == [3] and values[3][0].param_id == "MAV_SYS_ID"
    # PARAM_SET of a live parameter on vehicle 2: reaches wavehil/2/mode only, and only 2's table changes
    got = rig.exchange(frame(rig, m.param_set_encode(2, 1, b"WH_EPSILON", 8.0, mav.MAV_PARAM_TYPE_REAL32)))
    assert list(from_system(got, "PARAM_VALUE")) == [2]
    assert [b.param("WH_EPSILON") for b in members.values()] == [EPSILON, 8.0, EPSILON]
    assert [len(rig.published(v, "mode")) for v in IDS] == [0, 1, 0]
    assert rig.published(2, "mode")[0].get_type() == "WAVEHIL_MODE"
    # a mission upload to vehicle 1: MISSION_REQUEST_INT comes from system 1, the others keep no transfer
    got = rig.exchange(frame(rig, m.mission_count_encode(1, 1, 1, mav.MAV_MISSION_TYPE_MISSION)))
    reqs = from_system(got, "MISSION_REQUEST_INT")
    assert list(reqs) == [1] and reqs[1][0].seq == 0
    lat, lon, _ = ned_to_geodetic(2.0, 0.0, 0.0, members[1].home)
    item = m.mission_item_int_encode(
        1, 1, 0, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0.5, 0, 0,
        int(round(lat * 1e7)), int(round(lon * 1e7)), 2.5, mav.MAV_MISSION_TYPE_MISSION,
    )  # fmt: skip
    got = rig.exchange(frame(rig, item))
    acks = from_system(got, "MISSION_ACK")
    assert list(acks) == [1] and acks[1][0].type == mav.MAV_MISSION_ACCEPTED
    assert [len(b.missions.items) for b in members.values()] == [1, 0, 0]
    # a download from vehicle 3: its own (empty) mission
    got = rig.exchange(frame(rig, m.mission_request_list_encode(3, 1, mav.MAV_MISSION_TYPE_MISSION)))
    counts = from_system(got, "MISSION_COUNT")
    assert list(counts) == [3] and counts[3][0].count == 0
    # an offboard setpoint for vehicle 3 only
    sp = m.set_position_target_local_ned_encode(
        0, 3, 1, mav.MAV_FRAME_LOCAL_NED, 2552, 1.0, 0.0, -2.0, 0, 0, 0, 0, 0, 0, 0.0, 0
    )
    rig.exchange(frame(rig, sp))
    assert [b.offboard_setpoints for b in members.values()] == [0, 0, 1]
    # a system the fleet does not have: nobody answers, counted
    got = rig.exchange(
        frame(rig, m.command_long_encode(7, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    )
    assert of_type(got, "COMMAND_ACK") == [] and rig.bridge.unknown_target == 1
    assert rig.bridge.summary()["unknown_target"] == 1 and rig.bridge.bad_input == 1


def test_target_system_zero_follows_px4(fleet_rig):
    rig, m = fleet_rig, fleet_rig.m
    members = rig.bridge.members
    # a command PX4 takes broadcast: every vehicle answers with its own AUTOPILOT_VERSION
    got = rig.exchange(
        frame(rig, m.command_long_encode(0, 0, mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 0, 1, 0, 0, 0, 0, 0, 0))
    )
    versions = from_system(got, "AUTOPILOT_VERSION")
    assert sorted(versions) == list(IDS) and all(v[0].uid == vid for vid, v in versions.items())
    # any other command broadcast: COMMAND_ACK FAILED from each, nobody armed, counted per vehicle
    got = rig.exchange(
        frame(rig, m.command_long_encode(0, 0, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    )
    acks = from_system(got, "COMMAND_ACK")
    assert sorted(acks) == list(IDS) and all(a[0].result == mav.MAV_RESULT_FAILED for a in acks.values())
    assert not any(b.armed for b in members.values())
    assert all(b.command_rejections == {"MAV_CMD_COMPONENT_ARM_DISARM(broadcast)": 1} for b in members.values())
    # parameters and missions are per system in PX4: a broadcast one is ignored (counted), never answered
    got = rig.exchange(
        frame(rig, m.param_request_list_encode(0, 0)),
        frame(rig, m.mission_request_list_encode(0, 0, mav.MAV_MISSION_TYPE_MISSION)),
    )
    assert of_type(got, "PARAM_VALUE") == [] and of_type(got, "MISSION_COUNT") == []
    assert all(b.ignored.get("PARAM_REQUEST_LIST(broadcast)") == 1 for b in members.values())
    assert all(b.ignored.get("MISSION_REQUEST_LIST(broadcast)") == 1 for b in members.values())
    # a PING request: each answers for itself; a broadcast setpoint is taken by each (PX4 accepts target 0)
    got = rig.exchange(frame(rig, m.ping_encode(123456, 7, 0, 0)))
    pings = from_system(got, "PING")
    assert sorted(pings) == list(IDS) and all(p[0].seq == 7 for p in pings.values())
    sp = m.set_position_target_local_ned_encode(
        0, 0, 0, mav.MAV_FRAME_LOCAL_NED, 2552, 0.0, 0.0, -1.0, 0, 0, 0, 0, 0, 0, 0, 0
    )
    rig.exchange(frame(rig, sp))
    assert [b.offboard_setpoints for b in members.values()] == [1, 1, 1]


def test_a_lone_bridge_still_takes_target_zero_as_its_own():
    """Without a fleet nothing changes: a broadcast arm is accepted, as before."""
    node, clock, client = FakeNode(), Clock(), Client()
    b = GcsBridge(node, f"udp:127.0.0.1:{client.port}", clock=clock)
    try:
        node.session.deliver(node.keys.telemetry, MavEndpoint(1, 1).local_position_ned(10, 0.0, 0.0, 0.0, 0, 0, 0))
        b.poll()
        client.send(
            client.ep.mav.command_long_encode(0, 0, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(
                client.ep.mav
            ),
            b.local_address,
        )
        deadline = time.monotonic() + 2
        while b.rx_datagrams < 1 and time.monotonic() < deadline:
            select.select([b.sock], [], [], 0.05)
            b.poll()
        acks = of_type(client.pump(0.2), "COMMAND_ACK")
        assert [a.result for a in acks] == [mav.MAV_RESULT_ACCEPTED] and b.armed
    finally:
        b.close()
        client.close()


def test_one_vehicles_bug_does_not_stop_the_others(fleet_rig, monkeypatch):
    rig = fleet_rig
    broken = rig.bridge.members[2]

    def boom(now):
        raise RuntimeError("injected")

    monkeypatch.setattr(broken, "_cycle", boom)
    rig.clock.t += 1.1
    rig.all_on_ground()
    rig.bridge.poll()
    hb = from_system(rig.client.pump(0.2), "HEARTBEAT")
    assert 1 in hb and 3 in hb  # the others stream on
    assert broken.internal_errors == 1 and rig.bridge.internal_errors == 1
    assert rig.bridge.members[1].internal_errors == 0


def test_one_socket_one_thread_and_a_clean_close():
    node = FakeNode()
    b = FleetBridge(node, "udpin:127.0.0.1:0", line_fleet(4)).start()
    try:
        socks = {m.sock for m in b.members.values()}
        assert socks == {b.sock}  # every vehicle behind the one socket
        names = [t.name for t in threading.enumerate() if t.name.startswith("gcs-bridge")]
        assert names == ["gcs-bridge-fleet"], names
        with pytest.raises(RuntimeError, match="fleet member"):
            b.members[2].start()  # a member never gets a thread of its own
        assert len(node.session.subs) == 4 * 3  # telemetry, ground, events of each vehicle's key space
        assert {s.key for s in node.session.subs} >= {Keys(v).telemetry for v in (1, 2, 3, 4)}
    finally:
        b.close()
    assert not b._thread.is_alive() and b.sock.fileno() == -1 and node.session.subs == []
    b.close()  # idempotent


def test_bridge_from_args_with_and_without_a_fleet():
    args = SimpleNamespace(gcs="udpin:127.0.0.1:0", gcs_home=DEFAULT_HOME, vehicle_id=1)
    node = FakeNode()
    single = bridge_from_args(node, args, start=False)
    one = bridge_from_args(node, SimpleNamespace(**vars(args)), start=False, fleet=line_fleet(1, first_id=5))
    many = bridge_from_args(node, args, start=False, fleet=line_fleet(3, spacing_m=4.0))
    try:
        assert type(single) is GcsBridge and single.vid == 1 and single.home == DEFAULT_HOME
        assert type(one) is GcsBridge and one.vid == 5 and one.home == pytest.approx(DEFAULT_HOME)
        assert isinstance(many, FleetBridge) and sorted(many.members) == [1, 2, 3]
        assert many.members[3].home == pytest.approx(ned_to_geodetic(0.0, 8.0, 0.0, DEFAULT_HOME))
        s = many.summary()
        assert set(s["vehicles"]) == {"1", "2", "3"} and "rx_datagrams" in s and "armed" in s  # today's keys
        assert "vehicles 1, 2, 3" in many.describe()
    finally:
        for b in (single, one, many):
            b.close()


# --------------------------------------------------------------------------- system: real Zenoh, MAVSDK, MAVProxy
class Publisher:
    """Three vehicles on the ground (and their ground stations' status) published on a real Zenoh mesh at 20 Hz."""

    def __init__(self, node: Node):
        self.node = node
        self.pubs = {vid: (node.publisher(Keys(vid).telemetry), node.publisher(Keys(vid).ground)) for vid in IDS}
        self.veh = {vid: MavEndpoint(vid, 1) for vid in IDS}
        self.gnd = MavEndpoint(255, 190)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.sent = 0

    def _run(self):
        t0 = time.monotonic()
        while not self.stop.wait(0.05):
            ms = int((time.monotonic() - t0) * 1000)
            for vid, (tel, gnd) in self.pubs.items():
                tel.put(self.veh[vid].attitude(ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
                tel.put(self.veh[vid].local_position_ned(ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
                gnd.put(
                    self.gnd.ground_status(
                        vehicle_id=vid, controller=0, receiver=1, epsilon=EPSILON, setpoint=[0.0] * 4
                    )
                )
            self.sent += 1

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join(5)


@pytest.fixture
def fleet_system(tmp_path):
    """A Zenoh peer publishing three vehicles and a ``wavehil gcs-bridge --vehicles 3`` process connected to it."""
    base = free_base_port()
    gcs_port = free_base_port()  # a block of our own: its first port is the GCS's
    transport = TransportConfig(mode="peer", listen=(local_endpoint("vehicle", base),))
    node = Node("tester", Keys(1), transport)
    summary = tmp_path / "gcs.json"
    log_path = tmp_path / "bridge.log"
    try:
        with Publisher(node) as pub, open(log_path, "w") as log:
            bridge = subprocess.Popen(
                [
                    PY,
                    "-m",
                    "wavehil",
                    "gcs-bridge",
                    "--vehicles",
                    "3",
                    "--gcs",
                    f"udp:127.0.0.1:{gcs_port}",
                    "--base-port",
                    str(base),
                    "--duration",
                    "120",
                    "--summary-file",
                    str(summary),
                    "--no-signing",
                ],  # fmt: skip
                cwd=ROOT,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
            try:
                yield SimpleNamespace(port=gcs_port, bridge=bridge, summary=summary, log=log_path, pub=pub, base=base)
            finally:
                code = stop(bridge, grace=20)
                print(f"bridge exited {code}; log:\n{log_path.read_text()[-1500:]}")
                assert code == 0, log_path.read_text()[-2000:]
                assert not alive_pids([bridge.pid]) and not leftover(base)
    finally:
        node.close()


@pytest.mark.system
def test_mavsdk_discovers_all_three_systems(fleet_system):
    mavsdk = pytest.importorskip("mavsdk")
    from mavsdk.plugins.param import Param

    sdk = mavsdk.Mavsdk(mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION))
    t0 = time.monotonic()
    try:
        assert sdk.add_any_connection(f"udpin://127.0.0.1:{fleet_system.port}") == mavsdk.ConnectionResult.SUCCESS
        deadline = time.monotonic() + 90
        ids: list[int] = []
        while time.monotonic() < deadline:
            systems = [s for s in sdk.get_systems() if s.has_autopilot() and s.is_connected()]
            ids = sorted(s.get_system_id() for s in systems)
            if ids == list(IDS):
                break
            assert fleet_system.bridge.poll() is None, fleet_system.log.read_text()[-2000:]
            time.sleep(0.2)
        print(f"MAVSDK saw systems {ids} {time.monotonic() - t0:.1f} s after the bridge started")
        assert ids == list(IDS), fleet_system.log.read_text()[-2000:]
        # each system answers its own parameters: MAV_SYS_ID is its id
        by_id = {s.get_system_id(): s for s in sdk.get_systems()}
        got = {vid: Param(by_id[vid]).get_param_int("MAV_SYS_ID") for vid in IDS}
        assert got == {1: 1, 2: 2, 3: 3}
    finally:
        sdk.destroy()
    code = stop(fleet_system.bridge, grace=20)
    assert code == 0
    s = json.loads(fleet_system.summary.read_text())
    print(
        "per-vehicle PARAM_REQUEST_READ:",
        {v: s["vehicles"][v]["rx_messages"].get("PARAM_REQUEST_READ") for v in s["vehicles"]},
    )
    assert s["systems"] == [1, 2, 3] and s["rx_rejects"] == {} and s["internal_errors"] == 0
    rx = {v: s["vehicles"][v]["rx_messages"] for v in s["vehicles"]}
    print("messages each vehicle handled:", rx)
    # each parameter read reached its own system once (and no other)
    assert all(rx[str(v)].get("PARAM_REQUEST_READ") == 1 for v in IDS)


@pytest.mark.system
def test_mavproxy_lists_the_systems_switches_and_arms_the_second(fleet_system, tmp_path):
    mp = subprocess.Popen(
        [PY, MAVPROXY, f"--master=udpin:127.0.0.1:{fleet_system.port}", "--no-state", "--mav20"],
        cwd=str(tmp_path),
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        stdin=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    out = LineReader(mp.stdout)

    def say(command):
        mp.stdin.write(command + "\n")
        mp.stdin.flush()

    def seen(*needles):
        return lambda lines: all(any(n in ln for ln in lines) for n in needles)

    try:
        ok = out.wait_for(seen("Detected vehicle 1:1", "Detected vehicle 2:1", "Detected vehicle 3:1"), 60)
        assert ok, out.text()[-3000:]
        say("vehicle 2")
        assert out.wait_for(seen("Set vehicle 2"), 15), out.text()[-3000:]
        # vehicle 2's own parameter table (MAVProxy keeps one per system): fetched, then one set, on 2 alone
        say("param fetch")
        assert out.wait_for(seen(f"Received {len(PARAMS)} parameters"), 30), out.text()[-3000:]
        for _ in range(8):  # MAVProxy sends the set from its idle loop and prints a value only when fetched
            say("param set COM_DISARM_PRFLT -1")  # it stays armed on the ground until we look
            say("param fetch COM_DISARM_PRFLT")
            if out.wait_for(seen("COM_DISARM_PRFLT = -1.0"), 2):
                break
        assert out.wait_for(seen("COM_DISARM_PRFLT = -1.0"), 0.1), out.text()[-3000:]
        for _ in range(20):  # repeated: an arm the vehicle has not heard yet is lost with the MAVProxy idle loop
            say("arm throttle")
            if out.wait_for(seen("ARMED"), 2):
                break
        assert out.wait_for(seen("ARMED"), 0.1), out.text()[-3000:]
        print("MAVProxy said:\n" + out.text()[-3000:])
    finally:
        stop(mp)
    assert not alive_pids([mp.pid]), "MAVProxy is still running"
    code = stop(fleet_system.bridge, grace=20)
    assert code == 0
    s = json.loads(fleet_system.summary.read_text())
    v = s["vehicles"]
    print(
        "armed:", {k: v[k]["armed"] for k in v}, "COM_DISARM_PRFLT:", {k: v[k]["params"]["COM_DISARM_PRFLT"] for k in v}
    )
    assert {k: v[k]["armed"] for k in v} == {"1": False, "2": True, "3": False}
    assert [v[k]["params"]["COM_DISARM_PRFLT"] for k in ("1", "2", "3")] == [10.0, -1.0, 10.0]
    assert s["rx_rejects"] == {} and s["internal_errors"] == 0


def test_gcs_bridge_command_takes_the_fleet_flags_and_a_fleet_file(tmp_path):
    from wavehil.app.fleet import Fleet, Member
    from wavehil.app.gcs.process import fleet_of

    assert fleet_of(SimpleNamespace(fleet=None, vehicles=1, spacing=2.0, vehicle_id=1)) is None  # as before
    f = fleet_of(SimpleNamespace(fleet=None, vehicles=3, spacing=5.0, vehicle_id=7))
    assert f.ids == (7, 8, 9) and f.members[2].home == (0.0, 10.0, 0.0)
    path = tmp_path / "fleet.json"
    path.write_text(Fleet((Member(4, (1.0, 0.0, 0.0)), Member(9, (0.0, -3.0, 0.0)))).to_json())
    f = fleet_of(SimpleNamespace(fleet=str(path), vehicles=1, spacing=2.0, vehicle_id=1))
    assert f.ids == (4, 9) and f.member(9).home == (0.0, -3.0, 0.0)
    bad = tmp_path / "bad.json"
    bad.write_text('{"members": [{"vehicle_id": 300}]}')
    for ns, message in (
        (SimpleNamespace(fleet=str(path), vehicles=3, spacing=2.0, vehicle_id=1), "not both"),
        (SimpleNamespace(fleet=str(tmp_path / "none.json"), vehicles=1, spacing=2.0, vehicle_id=1), "No such file"),
        (SimpleNamespace(fleet=str(bad), vehicles=1, spacing=2.0, vehicle_id=1), "1..255"),
        (SimpleNamespace(fleet=None, vehicles=3, spacing=0.1, vehicle_id=1), "--spacing"),
    ):
        with pytest.raises(ValueError, match=message):
            fleet_of(ns)


def test_a_mission_is_flown_in_its_vehicles_own_frame(fleet_rig):
    """The same geodetic waypoint is 2 m north of vehicle 1's home and 2 m north, 4 m west of vehicle 3's."""
    from wavehil.app.gcs.mission import item_position_ned

    rig, m = fleet_rig, fleet_rig.m
    members = rig.bridge.members
    lat, lon, _ = ned_to_geodetic(2.0, 0.0, 0.0, DEFAULT_HOME)  # fleet frame (2, 0): north of vehicle 1's home
    for vid in (1, 3):
        got = rig.exchange(frame(rig, m.mission_count_encode(vid, 1, 1, mav.MAV_MISSION_TYPE_MISSION)))
        assert list(from_system(got, "MISSION_REQUEST_INT")) == [vid]
        item = m.mission_item_int_encode(
            vid, 1, 0, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0.5, 0, 0,
            int(round(lat * 1e7)), int(round(lon * 1e7)), 2.5, mav.MAV_MISSION_TYPE_MISSION,
        )  # fmt: skip
        acks = from_system(rig.exchange(frame(rig, item)), "MISSION_ACK")
        assert list(acks) == [vid] and acks[vid][0].type == mav.MAV_MISSION_ACCEPTED
    local = {vid: item_position_ned(members[vid].missions.items[0], members[vid].home) for vid in (1, 3)}
    # 1e-7 degree rounding of the item: about 1 cm
    assert local[1] == pytest.approx((2.0, 0.0, -2.5), abs=0.02)
    assert local[3] == pytest.approx((2.0, -4.0, -2.5), abs=0.02)
    assert len(members[2].missions.items) == 0


def test_an_offboard_target_reaches_its_vehicles_key_space_only(fleet_rig):
    rig, m = fleet_rig, fleet_rig.m
    before = {v: len(rig.published(v, "setpoint")) for v in IDS}
    sp = m.set_position_target_local_ned_encode(
        0, 3, 1, mav.MAV_FRAME_LOCAL_NED, 2552, 1.0, 0.5, -2.0, 0, 0, 0, 0, 0, 0, 0.25, 0
    )
    rig.exchange(frame(rig, sp))  # PX4's offboard contract: a stream first
    got = rig.exchange(
        frame(rig, m.command_long_encode(3, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)),
        frame(rig, m.command_long_encode(3, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)),
    )
    acks = from_system(got, "COMMAND_ACK")
    assert list(acks) == [3] and [a.result for a in acks[3]] == [mav.MAV_RESULT_ACCEPTED] * 2
    rig.exchange(frame(rig, sp))
    after = {v: rig.published(v, "setpoint") for v in IDS}
    assert {v: len(after[v]) - before[v] for v in (1, 2)} == {1: 0, 2: 0}
    last = after[3][-1]
    assert (last.x, last.y, last.z, last.yaw) == (1.0, 0.5, -2.0, 0.25) and last.target_system == 3
    assert rig.bridge.members[3].flight.mode == "OFFBOARD" and rig.bridge.members[1].flight.mode == "LOITER"
