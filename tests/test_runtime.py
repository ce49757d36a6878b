"""Real processes on loopback: vehicle, ground station and netem shim launched by `wavehil up`.

Readiness is observed through Zenoh liveliness tokens, never fixed sleeps; every
test checks that no process it started is left behind.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from tests.support import free_base_port as _free_base_port  # noqa: E402
from tests.support import leftover, signed_codec, signed_endpoint  # noqa: E402
from wavehil.shared.samples import Direction, WavePacket
from wavehil.shared.transport import Keys, Node, TransportConfig, local_endpoint

pytestmark = pytest.mark.system  # real processes / Zenoh sessions on loopback

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CLI = [sys.executable, "-m", "wavehil"]


def free_base_port() -> int:
    return _free_base_port(20000)


def run_up(tmp_path, base, *flags, timeout=120):
    out = tmp_path / "summary.json"
    proc = subprocess.run(
        CLI + ["up", "--headless", "--quiet", "--base-port", str(base), "--json", str(out), *flags],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert not leftover(base), "processes left behind"
    assert out.exists(), f"no summary; exit {proc.returncode}\n{proc.stderr[-3000:]}"
    return json.loads(out.read_text()), proc


def test_hover_holds(tmp_path):
    base = free_base_port()
    s, proc = run_up(tmp_path, base, "--duration", "5")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert s["stable"], s["verdict"]
    assert s["max_error_m"] < 1e-3  # hover at the origin is an equilibrium: nothing should move it
    assert all(p["exit_code"] == 0 for p in s["processes"].values())


def test_acceptance_200ms_10pct_loss(tmp_path):
    base = free_base_port()
    s, proc = run_up(
        tmp_path, base, "--duration", "25", "--setpoint", "1:1,0.5,-1,0.3", "--delay-ms", "200", "--loss", "0.1"
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert s["stable"], s["verdict"]
    assert s["final_error_m"] < 0.25
    assert s["ledger_holds"]
    for d in ("up", "down"):
        assert s["ledger"][d]["emitted"] <= s["ledger"][d]["sent"]
        assert s["packets"][d]["delivered"] > 100
        assert s["packets"][d]["dropped"] > 0


def test_a_20m_step_is_reached_through_the_shaper(tmp_path):
    """Issue #13: a 20 m step on a perfect link, real processes (the shaper takes 14.8 s to move it)."""
    base = free_base_port()
    s, proc = run_up(tmp_path, base, "--duration", "30", "--setpoint", "1:20,0,0,0", timeout=240)
    late = {d: s["receiver_counts"][d]["stale"] for d in ("up", "down")}
    print(s["verdict"], s["final_error_m"], s["max_error_m"], s.get("final_position_ned"), "late packets", late)
    print("lateness", s["vehicle_lateness"], "events", s["events"][-5:])
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert s["stable"], s["verdict"]  # measured from the shaped reference: no fly-away at t = 1 s
    # 14 s to settle after the profile ends at 16.8 s (3e-8 m with every packet on time; a packet a
    # tick late costs up to 1 % of the 20 m while the receiver's reserve builds, docs/theory.md §4.3)
    assert s["final_error_m"] < 0.05, f"{late} packets a tick late"
    # from the shaped reference: 0.31 m on a quiet machine, 1.03 m seen under heavy load (tick lateness)
    assert s["max_error_m"] < 2.0


def test_naive_baseline_500ms_diverges_and_is_reported(tmp_path):
    base = free_base_port()
    s, proc = run_up(
        tmp_path, base, "--duration", "12", "--setpoint", "1:1,0.5,-1,0.3", "--delay-ms", "500", "--controller", "naive"
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert not s["stable"]
    assert s["verdict"].split(":")[0] in ("tilt", "fly-away", "diverging", "nan", "singular")


def test_sim_and_up_agree(tmp_path):
    """Same flags and seed in both harnesses give the same trajectory.

    1. Replayed deliveries (any load): ``up --out`` logs the tick at which the vehicle and the
       ground station took in each wave packet; ``sim --deliveries-from`` offers every packet at
       exactly those ticks.  The trajectories then agree to what comparing them costs: the
       telemetry is taken mid-block (``telemetry_step``) and the simulator's 20 ms rows are
       interpolated to its times, worst 1e-4 m and 4e-4 rad of yaw (asserted ≤ 1e-3), however
       many tick slips a loaded machine caused.  A stall is not replayed (a ground tick skipped after 100 ms of silence, a
       vehicle's plant frozen after 200 ms): the failure message says if one happened.  With the
       loop processes real-time (docs/architecture.md) neither happened here under
       ``stress-ng --cpu 2`` (0 slips, worst difference 3.9e-4, in runs with a CI run beside them).
    2. The timing model (when the machine allowed it): the real-time ground station ticks half a
       period after the vehicle, so its v_c(j) reaches the vehicle one period later than in the
       simulator; a simulated downlink with that period (20 ms) added, on its own timing, then
       agrees as closely — provided no packet arrived more than the half-period headroom late
       (a tick slip, counted stale by a receiver).  With slips this comparison says nothing
       (how far a slip moves the vehicle depends on the slip), so it is printed, not asserted.
    """
    base = free_base_port()
    flags = ["--duration", "12", "--setpoint", "1:1,0.5,-1,0.3", "--delay-ms", "100", "--loss", "0.1", "--seed", "4"]
    s_up, proc = run_up(tmp_path, base, *flags, "--out", str(tmp_path / "up"))
    assert proc.returncode == 0, proc.stderr[-2000:]
    for name in ("replay", "timing"):
        extra = ["--deliveries-from", str(tmp_path / "up")] if name == "replay" else []
        subprocess.run(
            CLI + ["sim", "--quiet", "--out", str(tmp_path / name), "--down-delay-ms", "120", *flags, *extra],
            cwd=ROOT,
            check=True,
            timeout=120,
        )
    up = np.genfromtxt(tmp_path / "up" / "timeseries.csv", delimiter=",", names=True)
    assert up.shape[0] > 500

    def worst(run: str) -> dict:
        sim = np.genfromtxt(tmp_path / run / "timeseries.csv", delimiter=",", names=True)
        return {
            col: float(np.max(np.abs(up[col] - np.interp(up["t"], sim["t"], sim[col]))))
            for col in ("n", "e", "d", "yaw")
        }

    s_replay = json.loads((tmp_path / "replay" / "summary.json").read_text())
    s_timing = json.loads((tmp_path / "timing" / "summary.json").read_text())
    slips = sum(s_up["receiver_counts"][d]["stale"] - s_timing["receiver_counts"][d]["stale"] for d in ("up", "down"))
    replayed, timed = worst("replay"), worst("timing")
    print(
        f"sim vs up: {slips} tick slips; replayed deliveries {s_replay['deliveries_replayed']}: worst difference "
        f"{max(replayed.values()):.3g}; own timing: {max(timed.values()):.3g}"
    )
    counts = s_replay["deliveries_replayed"]
    assert counts["up"]["missing"] == 0 and counts["down"]["missing"] == 0, counts
    assert counts["up"]["offered"] > 400 and counts["down"]["offered"] > 400, counts
    stalls = [e for e in s_up["events"] if "stalled" in e]
    seen = f"{slips} tick slips, {s_up.get('skipped_steps')} vehicle steps skipped, stalls {stalls[:3]}"
    for col, value in replayed.items():
        assert value < 1e-3, f"{col} differs by {value:.3g} with the run's own deliveries ({seen})"
    if slips == 0:
        for col, value in timed.items():
            assert value < 1e-3, f"{col} differs by {value:.3g} with no tick slip"
    assert s_up["packets"]["up"]["dropped"] == s_timing["packets"]["up"]["dropped"]


def _attach(base: int) -> Node:
    transport = TransportConfig(
        mode="peer", connect=tuple(local_endpoint(r, base) for r in ("netem", "vehicle", "ground"))
    )
    node = Node("tester", Keys(1), transport)
    node.watch_presence()
    return node


def test_bad_payloads_are_dropped_and_counted(tmp_path):
    base = free_base_port()
    out = tmp_path / "summary.json"
    up = subprocess.Popen(
        CLI
        + [
            "up",
            "--headless",
            "--quiet",
            "--base-port",
            str(base),
            "--json",
            str(out),
            "--duration",
            "12",
            "--setpoint",
            "1:0.5,0,-0.5,0",
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    keys = Keys(1)
    try:
        with _attach(base) as node:
            missing = node.presence.wait_for({"vehicle.running", "ground.running", "netem.running"}, 60)
            assert not missing, f"not running: {missing}"
            codec = signed_codec(system_id=1)  # signed: these must get past the signature check
            good = codec.encode(WavePacket(1, Direction.DOWN, 10**6, 0, (0.1, 0.0, 0.0, 0.0), 1.0, 20000))
            flipped = bytearray(good)
            flipped[20] ^= 0x10
            nan_frame = signed_endpoint(1, 1).wave_sample(
                time_usec=0,
                energy=1.0,
                seq=5,
                period_us=20000,
                vehicle_id=1,
                direction=1,
                channels=4,
                values=[float("nan"), 0, 0, 0, 0, 0, 0, 0],
            )
            other_vehicle = codec.encode(WavePacket(7, Direction.DOWN, 10**6, 0, (0.1, 0, 0, 0), 1.0, 20000))
            wrong_dir = codec.encode(WavePacket(1, Direction.UP, 10**6, 0, (0.1, 0, 0, 0), 1.0, 20000))
            heartbeat = signed_endpoint(1, 1).heartbeat()
            future_up = codec.encode(WavePacket(1, Direction.UP, 10**6, 0, (0.1, 0, 0, 0), 1.0, 20000))
            bad = [
                b"",
                b"\x00" * 7,
                b"garbage not mavlink",
                good[:15],
                bytes(flipped),
                nan_frame,
                other_vehicle,
                heartbeat,
                good + good,
            ]
            # BLOCK: a burst of 26 frames from this (normal-priority) test process must all arrive; with
            # DROP a loaded machine dropped most of them at the sender, which tests nothing of the receivers
            pubs = {d: node.publisher(keys.wave(d, "delivered"), block=True) for d in ("up", "down")}
            for payload in bad:
                pubs["down"].put(payload)
                pubs["up"].put(payload)
            # well-formed frames in the wrong place: an up frame on the downlink, a down frame on the
            # uplink, and a seq far beyond the shared clock (would otherwise make every later sample stale)
            pubs["down"].put(wrong_dir)
            pubs["up"].put(good)
            pubs["down"].put(good)
            pubs["up"].put(future_up)
            ep = signed_endpoint(255, 190)
            sp = node.publisher(keys.setpoint, block=True)
            sp.put(ep.set_position_target_local_ned(0, 1, float("nan"), 0.0, -1.0, 0.0))  # non-finite
            sp.put(ep.set_position_target_local_ned(0, 1, 500.0, 0.0, -1.0, 0.0))  # outside geofence
            sp.put(b"\xfd\x01junk")
            node.publisher(keys.netem_control, block=True).put(ep.link_config(vehicle_id=1, direction=0, loss=1.5))
            node.publisher(keys.mode, block=True).put(b"not a frame")
        up.wait(timeout=90)
    finally:
        if up.poll() is None:
            up.kill()
            up.wait()
    assert not leftover(base)
    assert up.returncode == 0, up.stderr[-2000:]
    s = json.loads(out.read_text())
    assert s["stable"], s["verdict"]
    rejected = s["rejected"]
    # each bad wave payload was published on both delivered keys: one rejection per payload per side
    wave_rejections = sum(v for k, v in rejected.items() if k not in ("setpoint_rejected", "control_rejected"))
    assert wave_rejections >= 2 * len(bad) + 4, rejected
    assert rejected.get("future_seq", 0) >= 2
    for reason in (
        "truncated",
        "bad_magic",
        "bad_crc",
        "non_finite",
        "wrong_vehicle",
        "wrong_direction",
        "foreign_message",
        "trailing_bytes",
    ):
        assert rejected.get(reason, 0) >= 1, (reason, rejected)
    assert rejected.get("setpoint_rejected", 0) >= 2
    assert rejected.get("control_rejected", 0) >= 1
    assert all(p["exit_code"] == 0 for p in s["processes"].values())


def test_missing_peer_is_reported_not_a_hang(tmp_path):
    base = free_base_port()
    summary = tmp_path / "vehicle.json"
    t0 = time.monotonic()
    proc = subprocess.run(
        CLI + ["vehicle", "--base-port", str(base), "--duration", "4", "--summary-file", str(summary)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert time.monotonic() - t0 < 30
    s = json.loads(summary.read_text())
    assert s["ground_seen"] is False
    assert "no downlink from a ground station" in proc.stderr
    assert np.abs(np.array(s["position_ned"])).max() < 1e-6  # with no downlink the wave input is 0: it hovers


def test_corruption_end_to_end_is_rejected_and_stays_stable(tmp_path):
    """`up --corrupt 0.05`: every corrupted frame is caught (by CRC or framing) and counted; the loop flies on."""
    base = free_base_port()
    s, proc = run_up(tmp_path, base, "--duration", "10", "--setpoint", "1:0.5,0,-0.5,0", "--corrupt", "0.05")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert s["stable"], s["verdict"]
    corrupted = s["packets"]["up"]["corrupted"] + s["packets"]["down"]["corrupted"]
    assert corrupted > 20  # 5 % of ~1000 frames
    assert sum(s["rejected"].values()) == corrupted


@pytest.mark.parametrize("name", ["loss_bursty", "naive_delay_500ms"])
def test_shipped_scenarios_pass_with_real_processes(name, tmp_path):
    """A representative subset of scenarios/ through `wavehil up`: bursty Gilbert–Elliott loss
    (reaches the shim as a links file), and a naive-baseline scenario that must diverge."""
    base = free_base_port()
    out = tmp_path / "s.json"
    proc = subprocess.run(
        CLI
        + [
            "up",
            os.path.join(ROOT, "scenarios", f"{name}.toml"),
            "--headless",
            "--quiet",
            "--base-port",
            str(base),
            "--json",
            str(out),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert not leftover(base)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    s = json.loads(out.read_text())
    assert s["scenario"]["passed"], s["scenario"]["verdict"]
