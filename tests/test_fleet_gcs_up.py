"""End to end: ``wavehil up --vehicles 3 --gcs udp:127.0.0.1:PORT`` shows MAVSDK three PX4 systems.

The fleet bridge behind `wavehil up` (the launcher passes its fleet to
``bridge_from_args``).  MAVSDK discovers systems 1, 2, 3; vehicle 2
alone is armed and taken off (its own MIS_TAKEOFF_ALT) while 1 and 3 stay disarmed on the ground;
each system's GLOBAL_POSITION_INT is its fleet home (2 m apart east) plus its local position; vehicle
2 lands and disarms; ``up``'s summary JSON carries ``gcs.vehicles`` for all three.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time

import pytest

from tests.support import free_base_port, leftover
from wavehil.app.gcs.geo import DEFAULT_HOME, geodetic_to_ned

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PY = sys.executable
IDS = (1, 2, 3)


def _wait(predicate, timeout, what, seen=None):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.1)
    pytest.fail(f"timed out after {timeout} s waiting for {what}; saw {seen}")


@pytest.mark.system
def test_up_with_three_vehicles_is_three_px4_systems_to_mavsdk(tmp_path):
    mavsdk = pytest.importorskip("mavsdk")
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.param import Param
    from mavsdk.plugins.telemetry import LandedState
    from mavsdk.plugins.telemetry import Telemetry as MavTelemetry

    base = free_base_port(blocks=3)  # three vehicles: three blocks of ports
    port = free_base_port()  # a block of our own: its first port is the GCS's
    summary_path = tmp_path / "summary.json"
    log_path = tmp_path / "up.log"
    with open(log_path, "w") as log:
        up = subprocess.Popen(
            [
                PY,
                "-m",
                "wavehil",
                "up",
                "--vehicles",
                "3",
                "--headless",
                "--quiet",
                "--duration",
                "180",
                "--base-port",
                str(base),
                "--gcs",
                f"udp:127.0.0.1:{port}",
                "--json",
                str(summary_path),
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

        def systems():
            assert up.poll() is None, log_path.read_text()[-2000:]
            found = {s.get_system_id(): s for s in sdk.get_systems() if s.has_autopilot() and s.is_connected()}
            return found if sorted(found) == list(IDS) else None

        by_id = _wait(systems, 120, "systems 1, 2, 3", log_path)
        print(f"MAVSDK found systems {sorted(by_id)} {time.monotonic() - t0:.1f} s after `wavehil up` started")
        tel = {vid: {} for vid in IDS}
        telem = {vid: MavTelemetry(by_id[vid]) for vid in IDS}
        for vid in IDS:
            telem[vid].subscribe_position_velocity_ned(lambda pv, _, vid=vid: tel[vid].__setitem__("pos", pv.position))
            telem[vid].subscribe_position(lambda p, _, vid=vid: tel[vid].__setitem__("geo", p))
            telem[vid].subscribe_landed_state(lambda s, _, vid=vid: tel[vid].__setitem__("landed", s))
            telem[vid].subscribe_armed(lambda a, _, vid=vid: tel[vid].__setitem__("armed", a))
        _wait(
            lambda: all(tel[v].get("landed") == LandedState.ON_GROUND and tel[v].get("armed") is False for v in IDS),
            30,
            "all three on the ground, disarmed",
            tel,
        )
        assert {vid: Param(by_id[vid]).get_param_int("MAV_SYS_ID") for vid in IDS} == {1: 1, 2: 2, 3: 3}
        # each on the map at its fleet home: 0, 2, 4 m east of --gcs-home
        for k, vid in enumerate(IDS):
            geo = _wait(lambda vid=vid: tel[vid].get("geo"), 10, f"vehicle {vid}'s position", tel)
            n, e, _ = geodetic_to_ned(geo.latitude_deg, geo.longitude_deg, DEFAULT_HOME[2], DEFAULT_HOME)
            assert math.hypot(n, e - 2.0 * k) < 0.3, (vid, n, e)
        # vehicle 2 alone: arm, take off to 2 m; 1 and 3 stay down and disarmed
        action = Action(by_id[2])
        action.set_takeoff_altitude(2.0)
        action.arm()
        action.takeoff()
        _wait(lambda: tel[2].get("pos") is not None and tel[2]["pos"].down_m < -1.7, 40, "vehicle 2 at 2 m", tel)
        assert tel[1].get("armed") is False and tel[3].get("armed") is False
        assert abs(tel[1]["pos"].down_m) < 0.2 and abs(tel[3]["pos"].down_m) < 0.2
        assert Action(by_id[1]).get_takeoff_altitude() == pytest.approx(2.5)  # 1's own MIS_TAKEOFF_ALT: untouched
        action.land()
        _wait(
            lambda: tel[2].get("armed") is False and tel[2].get("landed") == LandedState.ON_GROUND,
            60,
            "vehicle 2 landed and disarmed",
            tel,
        )
    finally:
        sdk.destroy()
        if up.poll() is None:
            up.send_signal(2)
        try:
            up.wait(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(up.pid, 9)
            up.wait()
        assert not leftover(base), "processes left behind"
    assert up.returncode in (0, 130), log_path.read_text()[-2000:]
    gcs = json.loads(summary_path.read_text())["gcs"]
    assert gcs["systems"] == [1, 2, 3] and set(gcs["vehicles"]) == {"1", "2", "3"}
    rejected = gcs["vehicles"]["2"]["command_rejections"]
    assert not {"MAV_CMD_COMPONENT_ARM_DISARM", "MAV_CMD_NAV_TAKEOFF", "MAV_CMD_NAV_LAND"} & set(rejected), rejected
    assert gcs["internal_errors"] == 0
    assert gcs["vehicles"]["2"]["rx_messages"].get("COMMAND_LONG", 0) >= 3  # arm, takeoff, land
    print(
        "per-vehicle COMMAND_LONG:", {v: gcs["vehicles"][v]["rx_messages"].get("COMMAND_LONG") for v in gcs["vehicles"]}
    )
