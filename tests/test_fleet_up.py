"""``wavehil up --vehicles N``: a fleet flown by real processes, each vehicle with its own three.

The unit tests (no processes) check the pieces the fleet's real-time budget rests on; the system
tests fly real fleets on loopback (ports from ``tests/support.py``) and wait on conditions.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import types

import numpy as np
import pytest

from tests.support import free_base_port, leftover, processes, wait_until
from wavehil.app.fleet import Fleet, Member, vehicle_loop, vehicle_seed
from wavehil.shared.config import read_loop_config
from wavehil.shared.runtime import LatencyStats
from wavehil.vehicle.process import telemetry_step


def test_latency_quantiles_are_those_of_the_whole_histogram():
    """Quantiles sum the bins only up to the highest used: the same figures as over all 100 001 bins
    (exact: both are bin edges of one histogram), including after a stall lands in a far bin."""
    rng = np.random.default_rng(7)
    stats = LatencyStats()
    for x in rng.exponential(2e-4, 5000):
        stats.add(float(x))
    stats.add(0.25)  # one stall of 250 ms
    stats.add(5.0)  # beyond the last bin: counted in it
    for q in (0.0, 0.5, 0.9, 0.99, 0.999, 1.0):
        cum = np.cumsum(stats.counts)
        expected = (int(np.searchsorted(cum, q * stats.n, side="left")) + 1) * stats.bin_s
        assert stats.quantile(q) == expected
    assert stats.top == stats.counts.shape[0] - 1
    assert np.isnan(LatencyStats().quantile(0.99))


def test_telemetry_is_sent_away_from_the_tick_and_spread_over_a_fleet():
    """The telemetry step is never the tick's (step 0) when a block has more than one step, lies in
    the block, and the first eight vehicles of a fleet each get their own step."""
    for ratio in (2, 5, 10, 20, 40):
        steps = [telemetry_step(ratio, vid) for vid in range(1, 256)]
        assert all(1 <= s < ratio for s in steps)
    assert len({telemetry_step(20, vid) for vid in range(1, 9)}) == 8
    assert telemetry_step(1, 3) == 0  # one step per tick: no choice


# --------------------------------------------------------------------------- the launcher's fleet, no processes
def _up_args(tmp_path, *flags):
    from wavehil.app import cli
    from wavehil.app.flags import resolve_loop

    args = cli.build_parser().parse_args(["up", "--headless", "--no-signing", *flags])
    resolve_loop(args)
    return args


def test_held_ports_checks_every_vehicle_of_the_fleet():
    from wavehil.app.launcher import held_ports

    base = free_base_port(blocks=3)
    args = types.SimpleNamespace(connect=[], base_port=base, vehicles=3, spacing=2.0, vehicle_id=1)
    assert held_ports(args) is None
    with socket.socket() as blocker:
        blocker.bind(("127.0.0.1", base + 10 + 3))  # vehicle 2's ground station (second block, +3)
        blocker.listen()
        assert held_ports(args) == f"ground 2: tcp/127.0.0.1:{base + 13} is in use by another program"
        one = types.SimpleNamespace(connect=[], base_port=base, vehicles=1, spacing=2.0, vehicle_id=1)
        assert held_ports(one) is None  # one vehicle does not use the second block


def test_each_vehicle_gets_its_own_ports_setpoints_links_and_seed(tmp_path):
    """Vehicle k listens on base + 10·k + offset; a member's setpoints and links replace the command
    line's; the others fly the command line's, in their own frame; seeds differ by vehicle."""
    from wavehil.app.launcher import Launcher
    from wavehil.netem.model import LinkProfile
    from wavehil.netem.shim import read_links_file

    args = _up_args(tmp_path, "--base-port", "20000", "--setpoint", "1:1,0,-1,0", "--delay-ms", "20", "--seed", "5")
    args.fleet = Fleet(
        (
            Member(1),
            Member(2, (0.0, 2.0, 0.0), setpoints=((0.5, (0.0, 1.0, -2.0, 0.0)),), up=LinkProfile(loss=0.2)),
            Member(7, (0.0, 4.0, 0.0), down_schedule=((3.0, {"blackouts": ((3.0, 4.0),)}),)),
        )
    )
    cmds = Launcher(args, str(tmp_path)).commands()
    assert sorted(cmds) == sorted(f"{r} {v}" for v in (1, 2, 7) for r in ("netem", "vehicle", "ground"))

    def flag(cmd, name):
        return [cmd[i + 1] for i, w in enumerate(cmd) if w == name]

    for k, vid in enumerate((1, 2, 7)):
        for role in ("netem", "vehicle", "ground"):
            cmd = cmds[f"{role} {vid}"]
            assert flag(cmd, "--base-port") == [str(20000 + 10 * k)] and flag(cmd, "--vehicle-id") == [str(vid)]
            assert flag(cmd, "--summary-file") == [str(tmp_path / f"{role}-{vid}.json")]
    assert flag(cmds["ground 1"], "--setpoint") == ["1.0:1.0,0.0,-1.0,0.0"]  # the command line's
    assert flag(cmds["ground 2"], "--setpoint") == ["0.5:0.0,1.0,-2.0,0.0"]  # its own
    assert flag(cmds["ground 7"], "--setpoint") == ["1.0:1.0,0.0,-1.0,0.0"]
    # vehicle 1 keeps today's flags; the others get their own links file
    assert flag(cmds["netem 1"], "--delay-ms") == ["20.0"] and not flag(cmds["netem 1"], "--links-file")
    links2, seed2 = read_links_file(flag(cmds["netem 2"], "--links-file")[0])
    assert links2["up"][0] == LinkProfile(loss=0.2) and links2["down"][0].delay_ms == 20.0
    links7, seed7 = read_links_file(flag(cmds["netem 7"], "--links-file")[0])
    assert links7["up"][0].delay_ms == 20.0 and links7["down"][1] == [(3.0, {"blackouts": [[3.0, 4.0]]})]
    # the seeds wavehil sim gives the same fleet (one rule for both harnesses), no two alike
    assert (seed2, seed7) == (vehicle_seed(5, args.fleet, 2), vehicle_seed(5, args.fleet, 7)) and len(
        {5, seed2, seed7}
    ) == 3
    # and each vehicle but the first its own turbulence and sensor-noise seeds, in its own loop file
    assert flag(cmds["vehicle 1"], "--loop-config") == [str(tmp_path / "loop.json")]
    assert (
        flag(cmds["ground 2"], "--loop-config")
        == flag(cmds["vehicle 2"], "--loop-config")
        == [str(tmp_path / "loop-2.json")]
    )
    loop2 = read_loop_config(str(tmp_path / "loop-2.json"))
    assert loop2 == vehicle_loop(args.loop, args.fleet, 2) != args.loop
    # with a run length the loops end by themselves at it; the shims relay until they are stopped
    assert not any(flag(cmd, "--duration") for cmd in cmds.values())
    args.duration = 7.5
    cmds = Launcher(args, str(tmp_path)).commands()
    for vid in (1, 2, 7):
        assert flag(cmds[f"vehicle {vid}"], "--duration") == flag(cmds[f"ground {vid}"], "--duration") == ["7.5"]
        assert flag(cmds[f"netem {vid}"], "--duration") == []


def test_the_fleet_summary_keeps_todays_keys_and_the_simple_rules():
    from wavehil.app.launcher import fleet_summary

    def vehicle(stable, err, holds, sent, p99):
        return {
            "harness": "up",
            "stable": stable,
            "verdict": "ok" if stable else "diverged",
            "final_error_m": err,
            "max_error_m": err * 2,
            "ledger_holds": holds,
            "packets": {"up": {"sent": sent, "dropped": 1, "delay_p99_ms": p99}},
            "rejected": {"crc": 1},
            "vehicle_lateness": {"count": 10, "p99_ms": p99, "max_ms": 2 * p99},
            "skipped_steps": 1,
            "vehicle_id": 0,
            "home_ned": [0, 0, 0],
        }

    one = fleet_summary({"1": vehicle(True, 0.01, True, 5, 0.2)}, Fleet((Member(1),)))
    assert "vehicle_id" not in one and one["final_error_m"] == 0.01 and one["vehicles"]["1"]["stable"]
    fleet = Fleet((Member(1), Member(2, (0.0, 2.0, 0.0)), Member(3, (0.0, 4.0, 0.0))))
    per = {
        "1": vehicle(True, 0.01, True, 5, 0.2),
        "2": vehicle(True, 0.05, True, 7, 0.9),
        "3": vehicle(True, 0.02, True, 1, 0.1),
    }
    s = fleet_summary(per, fleet)
    assert s["stable"] and s["ledger_holds"] and s["verdict"] == "ok"  # the common verdict
    assert s["final_error_m"] == 0.05 and s["max_error_m"] == 0.1  # the worst vehicle's
    assert s["packets"]["up"]["sent"] == 13 and s["packets"]["up"]["dropped"] == 3  # counts: summed
    assert s["packets"]["up"]["delay_p99_ms"] == 0.9  # delays: the worst
    assert s["rejected"] == {"crc": 3} and s["skipped_steps"] == 3
    assert s["vehicle_lateness"]["p99_ms"] == 0.9 and s["vehicle_lateness"]["count"] == 30
    assert list(s["vehicles"]) == ["1", "2", "3"] and s["vehicles"]["2"]["final_error_m"] == 0.05
    per["2"] = vehicle(False, 3.0, False, 7, 0.9)
    s = fleet_summary(per, fleet)
    assert not s["stable"] and s["ledger_holds"] is False and s["verdict"] == "vehicle 2: diverged"


def test_a_bad_fleet_file_is_one_line_exit_2(tmp_path, capsys):
    from wavehil.app import cli

    path = tmp_path / "fleet.json"
    path.write_text('{"members": [{"vehicle_id": 300}]}')
    assert cli.main(["up", "--headless", "--no-signing", "--fleet", str(path)]) == 2
    err = capsys.readouterr().err
    assert "--fleet" in err and "1..255" in err and "Traceback" not in err
    assert cli.main(["up", "--headless", "--no-signing", "--vehicles", "40"]) == 2
    assert "--vehicles must be an integer in 1..32" in capsys.readouterr().err


# --------------------------------------------------------------------------- real fleets on loopback
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CLI = [sys.executable, "-m", "wavehil"]
#: Bring-up of nine children (three vehicles) on a loaded 2-core machine: ~20-30 s; allow twice that.
BRING_UP_S = 90.0
#: The setpoint every vehicle flies in its own frame (1 m north, 1 m up), and how long each run flies:
#: the shaped step is reached after about 4 s, so 12 s leave time to settle.
SETPOINT = "1:1,0,-1,0"
FLY_S = "12"


def _leftovers(base: int, vehicles: int) -> list[str]:
    """Processes of the run still alive: the launcher's (``--base-port base``) and every vehicle's."""
    return [cmd for k in range(vehicles) for cmd in leftover(base + 10 * k)]


def _kill_all(base: int, vehicles: int) -> None:
    for k in range(vehicles):
        for pid, _ in processes(base + 10 * k):
            os.kill(pid, signal.SIGKILL)


def _fly_fleet(
    tmp_path, fleet: Fleet | None, *flags: str, vehicles: int = 3
) -> tuple[dict, subprocess.CompletedProcess]:
    base = free_base_port(blocks=vehicles)
    cmd = CLI + ["up", "--headless", "--quiet", "--base-port", str(base), "--json", str(tmp_path / "s.json")]
    if fleet is not None:
        (tmp_path / "fleet.json").write_text(fleet.to_json())
        cmd += ["--fleet", str(tmp_path / "fleet.json")]
    try:
        proc = subprocess.run(cmd + list(flags), cwd=ROOT, capture_output=True, text=True, timeout=240)
    finally:
        left = _leftovers(base, vehicles)
        _kill_all(base, vehicles)
    assert not left, f"processes left behind: {left}"
    assert (tmp_path / "s.json").exists(), f"no summary; exit {proc.returncode}\n{proc.stderr[-3000:]}"
    return json.loads((tmp_path / "s.json").read_text()), proc


def _show(s: dict) -> None:
    for vid, v in s["vehicles"].items():
        up, down = v["packets"]["up"], v["packets"]["down"]
        print(
            f"vehicle {vid}: stable {v['stable']} final {v['final_error_m']} max {v['max_error_m']} "
            f"ledger {v['ledger_holds']} up sent {up['sent']} dropped {up['dropped']} p50 {up['delay_p50_ms']} ms, "
            f"down dropped {down['dropped']}, lateness {v['vehicle_lateness']}"
        )
        print(f"  receivers {v['receiver_counts']} position {v['final_position_ned']}")
        print(f"  events {v['events'][-8:]}")


@pytest.mark.system
def test_three_vehicles_with_their_own_impairments_each_track_with_ledgers_holding(tmp_path):
    """Vehicle 1 clean, vehicle 2 over 100 ms each way, vehicle 3 losing 10 % each way with its own
    setpoint: each tracks its setpoint in its own frame with its ledgers holding, and each shim
    applied its own vehicle's links (delays and drops show where they were configured, only there)."""
    from wavehil.netem.model import LinkProfile

    slow, lossy = LinkProfile(delay_ms=100.0), LinkProfile(loss=0.1)
    fleet = Fleet(
        (
            Member(1),
            Member(2, (0.0, 2.0, 0.0), up=slow, down=slow),
            Member(3, (0.0, 4.0, 0.0), setpoints=((1.0, (0.5, 0.5, -1.5, 0.0)),), up=lossy, down=lossy),
        )
    )
    s, proc = _fly_fleet(tmp_path, fleet, "--duration", FLY_S, "--setpoint", SETPOINT)
    _show(s)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert set(s["vehicles"]) == {"1", "2", "3"}
    for vid, v in s["vehicles"].items():
        assert v["stable"], (vid, v["verdict"])
        assert v["ledger_holds"], vid
        # tracking: within 10 cm of the setpoint after 11 s (the sim settles to mm; delay and loss slow it)
        assert v["final_error_m"] < 0.1, (vid, v["final_error_m"])
    v1, v2, v3 = (s["vehicles"][k] for k in "123")
    assert v1["packets"]["up"]["dropped"] == 0 and v2["packets"]["up"]["dropped"] == 0
    assert v3["packets"]["up"]["dropped"] > 0 and v3["packets"]["down"]["dropped"] > 0
    assert v2["packets"]["up"]["delay_p50_ms"] == pytest.approx(100.0, abs=5.0)  # the shim's own figure
    assert v1["packets"]["up"]["delay_p50_ms"] < 5.0
    assert s["vehicles"]["3"]["final_position_ned"][2] == pytest.approx(-1.5, abs=0.1)  # its own setpoint
    assert s["vehicles"]["1"]["final_position_ned"][2] == pytest.approx(-1.0, abs=0.1)
    assert s["stable"] and s["ledger_holds"]
    assert s["vehicle_lateness"]["count"] > 0 and all(p["exit_code"] == 0 for p in s["processes"].values())


@pytest.mark.system
def test_a_blackout_on_one_vehicle_leaves_the_others_tracking_unchanged(tmp_path):
    """Vehicle 2's links black out for 3 s mid-flight (both ways); vehicles 1 and 3 fly the same
    setpoint on clean links.  The blackout reaches vehicle 2 only (its packets dropped, no one
    else's), the clean vehicles' final errors agree with each other within 2 cm, and vehicle 2
    recovers and tracks again.

    Every loop ends by itself at t = 12 s (the launcher hands --duration on), so every vehicle flies
    exactly 12 000 steps (asserted: a loop stopped by a late signal, or cut short, would not).

    Tolerance: with the delivery path real-time (SCHED_RR, docs/architecture.md) the clean
    vehicles' final errors were 3.9 µm each, the simulator's figure, in three runs under
    ``stress-ng --cpu 2`` plus other work.  Where a loaded machine still delivers a packet a tick
    late, the budget receiver's reserve then withholds up to 1 % of the downlink for ~12 s: about
    1.9 cm short of this 1 m step (measured, one late packet at t = 2 s, docs/theory.md §4.3).  So 2 cm between the clean
    vehicles and 5 cm each allow for one such packet in one of them, and are still twenty times
    below the step.  A blackout that leaked into another vehicle's links would drop its packets,
    which is asserted exactly.
    """
    from wavehil.netem.model import LinkProfile

    dark = LinkProfile(blackouts=((4.0, 7.0),))
    fleet = Fleet((Member(1), Member(2, (0.0, 2.0, 0.0), up=dark, down=dark), Member(3, (0.0, 4.0, 0.0))))
    s, proc = _fly_fleet(tmp_path, fleet, "--duration", FLY_S, "--setpoint", SETPOINT)
    _show(s)
    assert proc.returncode == 0, proc.stderr[-3000:]
    v1, v2, v3 = (s["vehicles"][k] for k in "123")
    # 3 s at 50 Hz: the downlink loses ~150 frames; the uplink a few, then nothing reaches the ground
    # (the vehicle's link-loss failsafe stops its wave while it flies on its own)
    assert v2["packets"]["down"]["dropped"] > 100 and v2["packets"]["up"]["dropped"] > 0
    assert v2["packets"]["up"]["delivered"] < v1["packets"]["up"]["delivered"] - 100
    for v in (v1, v3):
        assert v["packets"]["up"]["dropped"] == 0 and v["packets"]["down"]["dropped"] == 0
        assert v["stable"] and v["ledger_holds"] and v["final_error_m"] < 0.05
    assert abs(v1["final_error_m"] - v3["final_error_m"]) < 0.02
    for v in (v1, v2, v3):  # each loop ended at t = 12 s by itself: 12 000 steps of 1 ms, stalls included
        assert v["vehicle_lateness"]["count"] + (v.get("skipped_steps") or 0) == 12000, v["vehicle_lateness"]
    assert v2["ledger_holds"] and v2["final_error_m"] < 0.1  # rides out the blackout, ledgers holding


@pytest.mark.system
def test_one_vehicle_flies_as_before(tmp_path):
    """``--vehicles 1``: today's summary (processes by role, one vehicle's figures at the top) plus
    ``vehicles`` holding the same figures under its id."""
    s, proc = _fly_fleet(tmp_path, None, "--duration", "6", "--setpoint", SETPOINT, "--vehicles", "1", vehicles=1)
    print({k: s[k] for k in ("stable", "final_error_m", "vehicle_lateness", "processes")})
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert set(s["processes"]) == {"netem", "vehicle", "ground"} and set(s["health"]) == {"netem", "vehicle", "ground"}
    assert list(s["vehicles"]) == ["1"]
    one = s["vehicles"]["1"]
    for key in ("stable", "final_error_m", "ledger", "packets", "vehicle_lateness", "verdict"):
        assert s[key] == one[key], key
    assert "vehicle_id" not in s and s["stable"] and s["ledger_holds"]


def _two_vehicles_flying(tmp_path):
    """``up --vehicles 2`` started (60 s) and waited for until it reports both vehicles running:
    ``(base port, its log, the process)``; the caller stops it."""
    base = free_base_port(blocks=2)
    log = tmp_path / "up.log"
    with open(log, "w") as fh:
        proc = subprocess.Popen(
            CLI + ["up", "--headless", "--base-port", str(base), "--vehicles", "2", "--duration", "60"],
            cwd=ROOT,
            stdout=fh,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
        )
    try:
        wait_until(
            lambda: "2 vehicles running" in log.read_text() or proc.poll() is not None,
            BRING_UP_S,
            what="up reports the vehicles running",
        )
        assert proc.poll() is None, log.read_text()[-3000:]
    except BaseException:
        proc.kill()
        _kill_all(base, 2)
        raise
    return base, log, proc


@pytest.mark.system
def test_a_killed_vehicle_ends_the_run_naming_it(tmp_path):
    """kill -9 of vehicle 2's process mid-flight: the run stops with one line naming ``vehicle 2``,
    nothing of the run is left."""
    base, log, proc = _two_vehicles_flying(tmp_path)
    try:
        second = [pid for pid, cmd in processes(base + 10) if " vehicle " in cmd]
        assert len(second) == 1, processes(base + 10)
        os.kill(second[0], signal.SIGKILL)
        code = proc.wait(timeout=60)
        t0 = time.monotonic()
        wait_until(lambda: not _leftovers(base, 2), 10.0, what="every child of the run gone")
        print(f"exit {code}; children gone {time.monotonic() - t0:.1f} s after up")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        _kill_all(base, 2)
    text = log.read_text()
    print(text[-1500:])
    assert code == 1, text[-3000:]
    assert "error: vehicle 2 exited with code -9 during the run" in text
    assert "Traceback" not in text


@pytest.mark.system
def test_kill9_of_up_leaves_no_process_of_any_vehicle(tmp_path):
    """kill -9 of ``up`` flying two vehicles: every one of the six children is gone within 5 s
    (each has ``--parent-pid``: the kernel's parent-death signal and its own watch)."""
    base, log, proc = _two_vehicles_flying(tmp_path)
    try:
        children = _leftovers(base, 2)
        assert len(children) == 7, children  # up and its six children
        proc.kill()
        proc.wait()
        t0 = time.monotonic()
        wait_until(lambda: not _leftovers(base, 2), 5.0, what="every child gone after kill -9 of up")
        print(f"children gone {time.monotonic() - t0:.2f} s after kill -9 of up")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        _kill_all(base, 2)


@pytest.mark.system
def test_a_fleet_scenario_flies_on_the_real_processes(tmp_path):
    """``wavehil up scenarios/fleet_3.toml``: the scenario's three vehicles with their own links and
    setpoints on real processes (its own 30 s, blackout of vehicle 3 at 10-12 s included), every
    criterion judged on every vehicle, the fleet's verdict the conjunction of theirs.

    What is asserted is the wiring and the loop's safety on real processes: each vehicle its own
    links, stable, ledgers holding, a per-vehicle evaluation of every criterion.  The criteria's
    limits themselves are measured in virtual time (scenarios/README.md); on a machine starved by
    stress-ng the real-time RMS of this 10-process fleet rose past them (0.41-0.50 m over 20 s), so
    whether they pass is printed, not asserted here (the 12 s fleet flights above assert tracking)."""
    base = free_base_port(blocks=3)
    out = tmp_path / "run"
    cmd = CLI + ["up", os.path.join(ROOT, "scenarios", "fleet_3.toml"), "--headless", "--quiet"]
    cmd += ["--base-port", str(base), "--out", str(out)]
    try:
        proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    finally:
        left = _leftovers(base, 3)
        _kill_all(base, 3)
    assert not left, f"processes left behind: {left}"
    assert (out / "summary.json").exists(), f"no summary; exit {proc.returncode}\n{proc.stderr[-3000:]}"
    s = json.loads((out / "summary.json").read_text())
    _show(s)
    print(s["scenario"]["verdict"])
    assert s["scenario"]["harness"] == "up", s["scenario"]
    assert set(s["vehicles"]) == {"1", "2", "3"}
    per = [v["scenario"] for v in s["vehicles"].values()]
    criteria = {c["criterion"] for c in s["scenario"]["checks"]}
    for ev in per:  # every criterion of the file judged on every vehicle
        assert {c["criterion"] for c in ev["checks"]} == criteria, ev
    assert s["scenario"]["passed"] == all(ev["passed"] for ev in per)
    assert proc.returncode == (0 if s["scenario"]["passed"] else 1), proc.stderr[-3000:]
    for vid, v in s["vehicles"].items():
        assert v["stable"] and v["ledger_holds"], (vid, v["verdict"])
    v1, v3 = s["vehicles"]["1"], s["vehicles"]["3"]
    assert v1["packets"]["up"]["dropped"] == 0 < v3["packets"]["up"]["dropped"]  # each vehicle its own links
    assert v3["packets"]["up"]["delay_p50_ms"] == pytest.approx(500.0, abs=10.0)
    assert all((out / f"timeseries-{vid}.csv").exists() for vid in (1, 2, 3))
