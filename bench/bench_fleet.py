"""A fleet in real time: ``wavehil up --headless --vehicles N`` on this machine (docs/architecture.md §3, "Fleets").

    python bench/bench_fleet.py [--quick] [--vehicles N] [--base-port PORT]

1. Flies N vehicles (default 4) for 15 s (``--quick``: 8 s), every vehicle the same 1 m step in
   its own frame, and prints the CPU share of every process *during the flight* (from
   /proc/<pid>/stat between the moment ``up`` reports the vehicles running and one second
   before the end: the children's own ``cpu_share`` includes their start-up), per vehicle (its
   vehicle, ground and netem processes) and of the launcher; then each vehicle's step lateness
   p50 / p99 / max and final error, from the run's summary.
2. The layout probe: one ``wavehil ground`` and one ``wavehil netem`` built and waiting for the
   start message (session open, kernels loaded, nothing to do), their CPU share over 5 s.  That is
   the most a ground process hosting several compensators (or one shim hosting every vehicle's
   links) could save per vehicle: what the process costs beyond its vehicle's work.

Signing is on as ``up`` runs it (a fresh per-run key).  Prints figures; asserts nothing (the
machines here are shared and noisy).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)

from tests.support import free_base_port, processes  # noqa: E402
from wavehil.shared.transport import FLEET_PORT_STRIDE, Keys, Node, TransportConfig, local_endpoint  # noqa: E402

CLI = [sys.executable, "-m", "wavehil"]
TICKS = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of process ``pid`` (every thread), or None once it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / TICKS
    except (OSError, IndexError, ValueError):
        return None


def role_of(cmd: str) -> str:
    for role in ("vehicle", "ground", "netem"):
        if f" -m wavehil {role} " in cmd:
            return role
    return "launcher" if " -m wavehil up " in cmd else "?"


def fly(n: int, base: int, duration: float, tmp: str) -> tuple[dict, dict, float]:
    """Run ``up``; return (summary, {label: cpu share during the flight}, flight seconds sampled)."""
    out = os.path.join(tmp, "s.json")
    log_path = os.path.join(tmp, "up.log")
    cmd = CLI + ["up", "--headless", "--quiet", "--base-port", str(base), "--vehicles", str(n)]
    cmd += ["--duration", f"{duration:g}", "--setpoint", "1:1,0.5,-1,0.3", "--json", out]
    with open(log_path, "w") as log:
        up = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline and up.poll() is None:
        with open(log_path) as fh:
            if "running; flying" in fh.read():
                break
        time.sleep(0.05)
    t0 = time.monotonic()
    procs = {}
    for k in range(n):
        for pid, line in processes(base + FLEET_PORT_STRIDE * k):
            role = role_of(line)
            label = "launcher" if role == "launcher" else (role if n == 1 else f"{role} {k + 1}")
            procs[label] = pid
    start = {label: cpu_s(pid) for label, pid in procs.items()}
    time.sleep(max(duration - 1.5, 1.0))
    end = {label: cpu_s(pid) for label, pid in procs.items()}
    wall = time.monotonic() - t0
    up.wait(timeout=120)
    if not os.path.exists(out):
        with open(log_path) as fh:
            raise SystemExit(f"up wrote no summary (exit {up.returncode}):\n{fh.read()[-3000:]}")
    with open(out) as fh:
        summary = json.load(fh)
    shares = {
        label: (end[label] - start[label]) / wall
        for label in procs
        if start[label] is not None and end[label] is not None
    }
    return summary, shares, wall


def probe_idle(base: int, tmp: str, seconds: float) -> dict:
    """CPU share of a built ground station and shim waiting for the start message."""
    children = {}
    for role in ("ground", "netem"):
        log = open(os.path.join(tmp, f"probe-{role}.log"), "w")
        children[role] = subprocess.Popen(
            CLI + [role, "--base-port", str(base), "--wait-start", "--no-signing"],
            cwd=ROOT,
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
        )
        log.close()
    transport = TransportConfig(
        mode="peer", connect=(local_endpoint("ground", base), local_endpoint("netem", base)), connect_retry_ms=(50, 500)
    )
    try:
        with Node("launcher", Keys(1), transport) as node:
            node.watch_presence()
            missing = node.presence.wait_for({"ground.ready", "netem.ready"}, 120)
            if missing:
                raise SystemExit(f"probe: {sorted(missing)} not ready in 120 s")
            start = {role: cpu_s(p.pid) for role, p in children.items()}
            t0 = time.monotonic()
            time.sleep(seconds)
            end = {role: cpu_s(p.pid) for role, p in children.items()}
            wall = time.monotonic() - t0
    finally:
        for p in children.values():
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGINT)
        for p in children.values():
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
    return {role: (end[role] - start[role]) / wall for role in children}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="an 8 s flight and a 3 s probe (CI smoke)")
    parser.add_argument("--vehicles", type=int, default=4, metavar="N", help="vehicles to fly (default 4)")
    parser.add_argument("--base-port", type=int, default=None, help="first port (default: free blocks from 27000)")
    args = parser.parse_args()
    n = args.vehicles
    duration = 8.0 if args.quick else 15.0
    base = args.base_port if args.base_port is not None else free_base_port(27000, blocks=n + 1)
    with tempfile.TemporaryDirectory(prefix="wavehil-bench-fleet-") as tmp:
        summary, shares, wall = fly(n, base, duration, tmp)
        idle = probe_idle(base + FLEET_PORT_STRIDE * n, tmp, 3.0 if args.quick else 5.0)
    print(f"fleet of {n} on {os.cpu_count()} cores, {duration:g} s flight, CPU sampled over {wall:.1f} s of it")
    with open("/proc/loadavg") as fh:
        print(f"load average               : {' '.join(fh.read().split()[:3])}")
    for label in sorted(shares, key=lambda x: (x.split()[-1] if " " in x else "0", x)):
        print(f"cpu {label:<12}           : {100 * shares[label]:5.1f} % of one core")
    for k in range(n):
        suffix = "" if n == 1 else f" {k + 1}"
        mine = sum(shares.get(f"{r}{suffix}", 0.0) for r in ("vehicle", "ground", "netem"))
        print(f"cpu per vehicle{suffix:<3}         : {100 * mine:5.1f} % (vehicle + ground + netem)")
    print(f"cpu all processes          : {100 * sum(shares.values()):5.1f} % of one core")
    for vid, v in summary["vehicles"].items():
        late = v.get("vehicle_lateness") or {}
        err = v.get("final_error_m")
        print(
            f"vehicle {vid:<3} lateness        : p50 {late.get('p50_ms')} ms  p99 {late.get('p99_ms')} ms  "
            f"max {late.get('max_ms')} ms  ({late.get('count')} steps, skipped {v.get('skipped_steps')});  "
            f"final error {err if err is None else f'{err:.4f}'} m  stable {v.get('stable')}  ledgers {v.get('ledger_holds')}"
        )
    for role, share in idle.items():
        print(
            f"idle {role:<6} (built, waiting): {100 * share:5.2f} % of one core (what a shared host saves per vehicle)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
