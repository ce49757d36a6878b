"""Fault injection with real processes: kill -9 and restart a peer, SIGSTOP/SIGCONT, a long blackout.

The processes are started by hand with a shared ``--epoch`` (what ``wavehil up``
hands out), so a restarted peer rejoins on the same network ticks.  The test
process is a Zenoh peer too: it waits on liveliness and records the vehicle's
LOCAL_POSITION_NED to measure recovery.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time

import pytest

from tests.support import signed_endpoint
from tests.test_runtime import ROOT, free_base_port, leftover
from wavehil.shared.transport import Keys, Node, TransportConfig, local_endpoint

pytestmark = pytest.mark.system  # real processes / Zenoh sessions on loopback

CLI = [sys.executable, "-m", "wavehil"]
TARGET = (1.0, 0.5, -1.0)


class System:
    """netem, vehicle and ground as Zenoh peers (``wavehil up``'s topology) or, with ``routed``,
    as Zenoh clients of a ``wavehil router`` on ``base`` (the compose topology)."""

    def __init__(self, tmp_path, base: int, extra: dict | None = None, routed: bool = False):
        self.tmp = tmp_path
        self.base = base
        self.epoch = time.time() + 4.0  # every process is built well before t = 0
        self.extra = dict(extra or {})
        self.routed = routed
        self.procs: dict[str, subprocess.Popen] = {}
        self.generation = {"netem": 0, "vehicle": 0, "ground": 0, "router": 0}
        if routed:
            client = ["--zenoh-mode", "client", "--connect", local_endpoint("router", base)]
            for role in ("netem", "vehicle", "ground"):
                self.extra[role] = client + self.extra.get(role, [])

    def start_router(self, timeout_s: float = 30.0) -> None:
        """Start the router on its port and wait (bounded) until it accepts connections."""
        import socket

        self.generation["router"] += 1
        log = open(self.tmp / f"router{self.generation['router']}.log", "w")
        self.procs["router"] = subprocess.Popen(
            CLI + ["router", "--base-port", str(self.base)],
            cwd=ROOT,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        log.close()
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            assert self.procs["router"].poll() is None, (
                self.tmp / f"router{self.generation['router']}.log"
            ).read_text()
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", self.base)) == 0:
                    return
            time.sleep(0.1)
        raise AssertionError("the router did not listen within 30 s")

    def start(self, role: str) -> None:
        self.generation[role] += 1
        args = {
            "vehicle": ["vehicle"],
            "ground": ["ground", "--setpoint", "1:1,0.5,-1,0"],
            "netem": ["netem", "--delay-ms", "50"],
        }[role] + self.extra.get(role, [])
        summary = self.tmp / f"{role}{self.generation[role]}.json"
        log = open(self.tmp / f"{role}{self.generation[role]}.log", "w")
        self.procs[role] = subprocess.Popen(
            CLI + args + ["--base-port", str(self.base), "--epoch", repr(self.epoch), "--summary-file", str(summary)],
            cwd=ROOT,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        log.close()

    def summary(self, role: str) -> dict:
        return json.loads((self.tmp / f"{role}{self.generation[role]}.json").read_text())

    def stop_all(self) -> dict[str, int]:
        codes = {}
        for proc in self.procs.values():
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGINT)
        for role, proc in self.procs.items():
            try:
                codes[role] = proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                _dump_stacks(role, proc.pid)
                os.killpg(proc.pid, signal.SIGKILL)
                codes[role] = proc.wait()
        return codes


def _dump_stacks(role: str, pid: int) -> None:
    """Print where a process that ignored SIGINT is stuck (py-spy, when installed) before it is killed."""
    import shutil

    spy = shutil.which("py-spy") or os.path.join(os.path.dirname(sys.executable), "py-spy")
    if os.path.exists(spy):
        out = subprocess.run([spy, "dump", "--pid", str(pid)], capture_output=True, text=True, timeout=30)
        print(f"--- {role} (pid {pid}) did not stop on SIGINT:\n{out.stdout}{out.stderr}")


class Watcher:
    """The test's own Zenoh peer: presence and the vehicle's position over time."""

    def __init__(self, base: int, routed: bool = False):
        if routed:
            transport = TransportConfig(mode="client", connect=(local_endpoint("router", base),))
        else:
            transport = TransportConfig(
                mode="peer", connect=tuple(local_endpoint(r, base) for r in ("netem", "vehicle", "ground"))
            )
        self.node = Node("tester", Keys(1), transport)
        self.node.watch_presence()
        self.node.subscribe(Keys(1).telemetry, "tel")
        self.ep = signed_endpoint(254, 1)
        self.track: list[tuple[float, float]] = []  # (t, error)

    def pump(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                item = self.node.inbox.get(timeout=0.05)
            except Exception:
                continue
            for msg in self.ep.parse(item.payload):
                if msg.get_type() == "LOCAL_POSITION_NED":
                    self.track.append((msg.time_boot_ms / 1000.0, math.dist((msg.x, msg.y, msg.z), TARGET)))

    def settled(self, tol_m: float, for_s: float) -> bool:
        """The error has been below tol_m over the last for_s seconds of vehicle time."""
        if not self.track or self.track[-1][0] - self.track[0][0] < for_s:
            return False
        t_end = self.track[-1][0]
        return all(e < tol_m for t, e in self.track if t >= t_end - for_s)

    def error_at(self, t: float) -> float:
        return min(self.track, key=lambda p: abs(p[0] - t))[1]

    def recovered_after(self, t_fault: float, tol_m: float = 0.1) -> float | None:
        """Seconds from t_fault until the error is below tol_m and stays there to the end."""
        after = [p for p in self.track if p[0] >= t_fault]
        for i, (t, _) in enumerate(after):
            if all(e < tol_m for _, e in after[i:]):
                return t - t_fault
        return None

    def close(self):
        self.node.close()


def _fly(tmp_path, fault, extra=None, settle_s=30.0, after_s=14.0, routed=False):
    base = free_base_port()
    system = System(tmp_path, base, extra, routed=routed)
    if routed:
        system.start_router()
    watcher = Watcher(base, routed=routed)
    try:
        for role in ("netem", "vehicle", "ground"):
            system.start(role)
        assert not watcher.node.presence.wait_for({"vehicle.running", "ground.running", "netem.running"}, 60)
        watcher.pump(max(0.0, system.epoch - time.time()))
        # fly to the setpoint: ~8 s in the simulator (error 5 mm at t = 8 s); a loaded machine is given
        # up to settle_s to get there, because what is tested is the recovery from the fault, not the rise
        deadline = time.monotonic() + settle_s
        while not watcher.settled(tol_m=0.1, for_s=1.0) and time.monotonic() < deadline:
            watcher.pump(0.5)
        assert watcher.settled(tol_m=0.1, for_s=1.0), (
            f"did not reach the setpoint before the fault: {watcher.track[-3:]}"
        )
        t_fault = time.time() - system.epoch
        fault(system, watcher)
        watcher.pump(after_s)
        codes = system.stop_all()
    finally:
        for proc in system.procs.values():
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        watcher.close()
    assert not leftover(base)
    return system, watcher, codes, t_fault


def _check(system, watcher, codes, t_fault, max_error_m):
    """Bounded, recovered, ledger intact.

    ``max_error_m`` = 2.5 m: while the downlink is silent the wave loop relaxes v̄
    towards 0, i.e. towards the origin 1.5 m from the setpoint, until the failsafe
    (2 s) flies back; the hand-over and the return add up to ~0.5 m of overshoot.
    A loop that lost stability would leave by metres per second (fly-away is 25 m).
    """
    assert all(code == 0 for code in codes.values()), codes
    veh = system.summary("vehicle")
    assert veh["verdict"] == "ok"
    worst = max(e for t, e in watcher.track if t >= t_fault)
    assert worst < max_error_m, f"excursion {worst:.2f} m"
    recovery = watcher.recovered_after(t_fault)
    assert recovery is not None, "never recovered tracking"
    # the vehicle's downlink receiver never emitted more than the ground stations sent
    assert veh["down_emitted_energy"] <= veh["down_known_energy"] + 1e-9
    print(f"recovery {recovery:.2f} s, worst excursion {worst:.3f} m, failsafe {veh['failsafe']}")
    return recovery, worst, veh


def test_kill9_and_restart_ground_station(tmp_path):
    def fault(system, watcher):
        system.procs["ground"].send_signal(signal.SIGKILL)
        system.procs["ground"].wait()
        watcher.pump(3.0)
        system.start("ground")

    system, watcher, codes, t_fault = _fly(tmp_path, fault)
    codes.pop("ground", None)  # the killed generation's code is not the restarted one's
    recovery, _, veh = _check(system, watcher, codes, t_fault, max_error_m=2.5)
    assert veh["failsafe"]["activations"] >= 1 and veh["failsafe"]["recoveries"] >= 1


def test_kill9_and_restart_shim(tmp_path):
    def fault(system, watcher):
        system.procs["netem"].send_signal(signal.SIGKILL)
        system.procs["netem"].wait()
        watcher.pump(1.0)
        system.start("netem")

    system, watcher, codes, t_fault = _fly(tmp_path, fault)
    _check(system, watcher, codes, t_fault, max_error_m=2.5)


def test_kill9_and_restart_router(tmp_path):
    """The compose topology: every process a Zenoh client of one router, which is killed and restarted.

    Zenoh clients reconnect to the restarted router on their own (measured ~1 s after it listens);
    the outage is ~2-3 s, so the failsafe may hold the vehicle meanwhile.
    """

    def fault(system, watcher):
        system.procs["router"].send_signal(signal.SIGKILL)
        system.procs["router"].wait()
        time.sleep(1.0)
        system.start_router()

    system, watcher, codes, t_fault = _fly(tmp_path, fault, routed=True)
    codes.pop("router", None)  # SIGINT ends the restarted router; the code of interest is the loops'
    _, _, veh = _check(system, watcher, codes, t_fault, max_error_m=2.5)
    # the uplink kept flowing after the restart: the ground station saw the vehicle again
    assert system.summary("ground")["receiver_counts"]["used"] > 0


def test_sigstop_sigcont_ground_station(tmp_path):
    def fault(system, watcher):
        os.kill(system.procs["ground"].pid, signal.SIGSTOP)
        watcher.pump(4.0)
        os.kill(system.procs["ground"].pid, signal.SIGCONT)

    system, watcher, codes, t_fault = _fly(tmp_path, fault)
    _, _, veh = _check(system, watcher, codes, t_fault, max_error_m=2.5)
    gnd = system.summary("ground")
    assert gnd["ticks"] > 0


def test_ten_second_blackout_with_real_processes(tmp_path):
    """A 10 s blackout on both links, live, through the shim's control key."""

    def fault(system, watcher):
        ep = signed_endpoint(255, 190)
        watcher.node.publisher(Keys(1).netem_control).put(ep.link_config(vehicle_id=1, direction=2, blackout_s=10.0))

    system, watcher, codes, t_fault = _fly(tmp_path, fault, after_s=18.0)
    _, _, veh = _check(system, watcher, codes, t_fault, max_error_m=2.5)
    assert veh["failsafe"]["activations"] == 1 and veh["failsafe"]["recoveries"] == 1
    net = system.summary("netem")
    # the ground keeps sending through the whole 10 s (≈ 500 frames at 50 Hz; zero waves while its lag
    # is paused); the vehicle only until its failsafe engages after a few periods of silence, then sends
    # no wave it is not closing
    assert net["links"]["down"]["blackout_dropped"] > 400
    assert 0 < net["links"]["up"]["blackout_dropped"] < 50
