"""Virtual-time speed of a fleet: ``wavehil sim --vehicles N`` for N = 1, 4 and 16 (issue #16).

For each fleet size it prints the fleet's ``realtime_factor`` (simulated seconds of the fleet per
wall second, the summary's), the wall time, the CPU time of this process and its workers together,
and the CPU-time factor (vehicle-seconds simulated per CPU second: what a loaded, shared machine
distorts least).  The 16-vehicle run is also flown with every vehicle in this process one after
the other (``jobs=1``) against the default, one worker process per core
(:func:`wavehil.app.fleetsim.run_fleet`), which is how the layout was chosen; and, in the full
mode, once through the command line as a user runs it (process start and the compiled loop's
loading included).  Every vehicle flies the standard step ``1:1,0.5,-1,0.3`` on clean links.

    python bench/bench_fleet_sim.py            # 30 s runs (the issue's figure: 16 vehicles >= 10x real time)
    python bench/bench_fleet_sim.py --quick    # 5 s runs, no one-job row, no command-line run (CI smoke, ~15 s)

Asserts nothing about speed.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)
STEP = "1:1,0.5,-1,0.3"


def _cpu_s() -> float:
    """CPU seconds of this process and of its children that have ended."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def fly(count: int, duration_s: float, jobs: int | None = None) -> dict:
    from wavehil.app.fleet import line_fleet
    from wavehil.app.fleetsim import default_jobs, fleet_configs, run_fleet
    from wavehil.app.simulator import SimConfig
    from wavehil.groundstation.setpoint import parse_setpoint

    fleet = line_fleet(count)
    configs = fleet_configs(SimConfig(duration_s=duration_s, setpoints=(parse_setpoint(STEP),)), fleet)
    cpu0, wall0 = _cpu_s(), time.perf_counter()
    result = run_fleet(configs, fleet, jobs=jobs)
    wall, cpu = time.perf_counter() - wall0, _cpu_s() - cpu0
    s = result.summary
    return {
        "vehicles": count,
        "jobs": default_jobs(count) if jobs is None else jobs,
        "factor": s["realtime_factor"],
        "wall_s": wall,
        "cpu_s": cpu,
        "cpu_factor": s["simulated_s"] * count / cpu if cpu > 0 else float("nan"),
        "stable": s["stable"],
    }


def cli_run(count: int, duration_s: float) -> tuple[float, float]:
    """(summary realtime_factor, wall s of the whole command) of ``wavehil sim --vehicles N`` as a user runs it."""
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "summary.json")
        cmd = [sys.executable, "-m", "wavehil", "sim", "--vehicles", str(count), "--duration", f"{duration_s:g}"]
        cmd += ["--setpoint", STEP, "--quiet", "--json", path]
        wall0 = time.perf_counter()
        subprocess.run(cmd, cwd=ROOT, capture_output=True, check=True)
        wall = time.perf_counter() - wall0
        with open(path) as fh:
            return json.load(fh)["realtime_factor"], wall


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick", action="store_true", help="5 s runs, no one-job row and no command-line run (CI smoke)"
    )
    args = parser.parse_args()
    duration = 5.0 if args.quick else 30.0
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"fleet in virtual time: {duration:g} s per vehicle, {os.cpu_count()} cores, load average {load:.1f}")
    from wavehil.app.simulator import SimConfig, simulate

    simulate(SimConfig(duration_s=0.1))  # load the compiled loop once, outside every figure
    rows = [fly(1, duration), fly(4, duration), fly(16, duration)]
    if not args.quick:  # the pool against one process: what the workers buy
        rows.append(fly(16, duration, jobs=1))
    print(
        f"{'vehicles':>8} {'jobs':>4} {'real-time factor':>17} {'wall s':>7} {'CPU s':>6} {'veh-s per CPU s':>16} stable"
    )
    for r in rows:
        print(
            f"{r['vehicles']:>8} {r['jobs']:>4} {r['factor']:>16.1f}x {r['wall_s']:>7.2f} {r['cpu_s']:>6.2f}"
            f" {r['cpu_factor']:>16.1f} {r['stable']}"
        )
    headline = rows[2]
    print(
        f"16 vehicles x {duration:g} s: {headline['factor']:.1f}x real time (target >= 10x), wall {headline['wall_s']:.2f} s"
    )
    if not args.quick:
        factor, wall = cli_run(16, duration)
        print(
            f"wavehil sim --vehicles 16 --duration {duration:g}: {factor:.1f}x real time, {wall:.2f} s for the whole command"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
