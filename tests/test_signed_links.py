"""MAVLink signing with real processes: only a key holder steers the vehicle.

The vehicle, ground station and shim run as in ``wavehil up`` (signing on by
default, the key from ``WAVEHIL_SIGNING_KEY``, see ``tests/conftest.py``). The
test process is also an attacker on the same Zenoh network: it publishes
unsigned, forged, far-future and replayed frames on the setpoint key and on the
vehicle's wave input, and checks each is rejected by reason while the
legitimate streams go on steering the vehicle.
"""

from __future__ import annotations

import os
import subprocess
import time

import pytest

from tests.support import TEST_SIGNING_KEY, free_base_port, leftover
from tests.test_faults import CLI, ROOT, _fly
from wavehil.shared.mavcodec import MavlinkWaveCodec
from wavehil.shared.mavendpoint import MavEndpoint
from wavehil.shared.samples import Direction, WavePacket
from wavehil.shared.signing import LINK_IDS, Signer
from wavehil.shared.transport import Keys

pytestmark = pytest.mark.system  # real processes / Zenoh sessions on loopback

WRONG_KEY = bytes(range(32))
ATTACK_TARGET = (5.0, 5.0, -3.0, 0.0)  # where a forged setpoint would send the vehicle


def _far_future():
    return time.time() + 10 * 365 * 86400.0


def test_only_signed_frames_steer_the_vehicle(tmp_path):
    keys = Keys(1)
    dashboard = MavEndpoint(255, 192, signer=Signer(TEST_SIGNING_KEY, LINK_IDS["dashboard"]))
    measured = {}

    def attack(system, watcher):
        setpoints = watcher.node.publisher(keys.setpoint, realtime=False)
        waves_in = watcher.node.publisher(keys.wave("down", "delivered"))
        # 1. setpoints: unsigned, signed with another key, and signed with another key at a far-future
        #    timestamp on the dashboard's own stream (link id, sysid, compid): pymavlink's order of checks
        #    would let that one lock the dashboard out for good
        unsigned = MavEndpoint(255, 192)
        forged = MavEndpoint(255, 192, signer=Signer(WRONG_KEY, LINK_IDS["dashboard"]))
        future = MavEndpoint(255, 192, signer=Signer(WRONG_KEY, LINK_IDS["dashboard"], clock=_far_future))
        for ep in (unsigned, forged, future):
            setpoints.put(ep.set_position_target_local_ned(0, 1, *ATTACK_TARGET))
        # 2. the vehicle's wave input: 2 s of huge unsigned and forged (far-future) downlink samples
        plain_codec = MavlinkWaveCodec(4, system_id=255, component_id=190)
        forged_codec = MavlinkWaveCodec(
            4, system_id=255, component_id=190, signer=Signer(WRONG_KEY, LINK_IDS["ground"], clock=_far_future)
        )
        t_attack = time.time() - system.epoch
        for _ in range(100):
            j = int((time.time() - system.epoch) / 0.02)
            for codec in (plain_codec, forged_codec):
                waves_in.put(codec.encode(WavePacket(1, Direction.DOWN, j, 0, (40.0, 40.0, -40.0, 3.0), 1e4, 20000)))
            watcher.pump(0.02)
        measured["worst_under_attack"] = max(e for t, e in watcher.track if t >= t_attack)
        # 3. a legitimate setpoint right after the far-future forgery is obeyed (no lockout) ...
        good = dashboard.set_position_target_local_ned(0, 1, 1.0, 0.5, -1.5, 0.0)
        setpoints.put(good)
        watcher.pump(1.0)
        # ... and its exact copy, sent again later, is a replay
        setpoints.put(good)

    system, watcher, codes, _ = _fly(tmp_path, attack, after_s=8.0)
    assert all(code == 0 for code in codes.values()), codes
    veh, gnd = system.summary("vehicle"), system.summary("ground")
    assert veh["signed"] and gnd["signed"]
    # every hostile frame was rejected and counted by reason
    assert gnd["message_rejected"].get("unsigned") == 1
    assert gnd["message_rejected"].get("bad_signature") == 2
    assert gnd["message_rejected"].get("replayed") == 1
    assert veh["rejected"].get("unsigned", 0) >= 95 and veh["rejected"].get("bad_signature", 0) >= 95
    # the ground station took exactly the start setpoint and the legitimate one
    assert [tuple(sp[1]) for sp in gnd["setpoints"]] == [(1.0, 0.5, -1.0, 0.0), (1.0, 0.5, -1.5, 0.0)]
    # not one forged wave reached the receiver: it was offered no more than the shim delivered
    net = system.summary("netem")
    assert veh["receiver_counts"]["offered"] <= net["links"]["down"]["delivered"], (veh["receiver_counts"], net)
    # and the vehicle stayed put: accepted, 2 s of 40-unit samples would throw it metres away; 0.5 m
    # leaves room for the tick slips of a loaded machine (0.16 m seen once on CI, < 0.01 m idle)
    assert measured["worst_under_attack"] < 0.5, measured
    # and it flew to the legitimate setpoint: 0.5 m step, 8 s (5 mm after 7 s in the simulator)
    n, e, d = veh["position_ned"]
    assert abs(n - 1.0) < 0.1 and abs(e - 0.5) < 0.1 and abs(d + 1.5) < 0.1, veh["position_ned"]


def test_a_process_without_a_key_says_how_to_make_one(tmp_path):
    env = {k: v for k, v in os.environ.items() if not k.startswith("WAVEHIL_SIGNING_KEY")}
    env["XDG_CONFIG_HOME"] = str(tmp_path / "config")
    out = subprocess.run(
        CLI + ["ground", "--duration", "1"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 2
    assert "no signing key was found" in out.stderr and "wavehil keygen" in out.stderr
    assert "Traceback" not in out.stderr


def test_up_without_a_key_signs_with_a_fresh_run_key(tmp_path):
    env = {k: v for k, v in os.environ.items() if not k.startswith("WAVEHIL_SIGNING_KEY")}
    env["XDG_CONFIG_HOME"] = str(tmp_path / "config")
    run_dir = tmp_path / "run"
    base = free_base_port(31000)
    out = subprocess.run(
        CLI + ["up", "--headless", "--duration", "3", "--base-port", str(base), "--out", str(run_dir), "--quiet"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    key = run_dir / "signing.key"
    assert "fresh key" in out.stderr and str(key) in out.stderr
    assert key.stat().st_mode & 0o777 == 0o600
    for role in ("vehicle", "ground", "netem"):
        log = (run_dir / f"{role}.log").read_text()
        assert "MAVLink signing on" in log, log
    assert not (tmp_path / "config" / "wavehil" / "signing.key").exists()  # the user's key is never written
    assert not leftover(base)
