"""Virtual-time real-time factor of the full loop at h = 1 ms on one core.

Prints the simulated-seconds-per-wall-second of the complete loop (plant +
backstepping + wave transform + passive sampler/hold + codec + impairment model +
receivers + compensator), for a clean link and an impaired one, and the same
loop with numba disabled (the identical kernels run as plain Python), so the
compiled kernels' pay-off is a ratio measured in one run.

It first prints the headline figure, ``realtime_factor`` in the summary of a
default 30 s run (``wavehil sim --duration 30``: hover, clean links), best of three in this
process and once through the command line; next to it the same runs' factor in CPU time
(simulated seconds per second of this process's CPU, which a machine shared with other
jobs distorts far less than wall time) and the compiled plant + controller step alone
(``QuadrotorLoop.advance``, no sampler, codec, links or nodes), the ceiling of the loop, and where
the default run's CPU time goes: the plant + controller blocks timed inside the run against the rest
of the tick, and the monitors' share booked per tick (as before batching) and in batches, the default
(docs/architecture.md §7.1).

    python bench/bench_sim.py            # full
    python bench/bench_sim.py --quick    # shorter runs (CI smoke)

Targets (docs/architecture.md §7): the default 30 s run ≥ 150× real time on one core, goal 300×;
every configuration ≥ 20×, goal 100×.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)
DEFAULT_S = 30.0  # the headline run: `wavehil sim --duration 30`


def run_once(duration: float, impaired: bool) -> float:
    from wavehil.app.simulator import SimConfig, simulate
    from wavehil.netem.model import LinkProfile

    link = LinkProfile(delay_ms=200, jitter_ms=20, loss=0.1) if impaired else LinkProfile()
    config = SimConfig(duration_s=duration, setpoints=((1.0, (1.0, 0.5, -1.0, 0.3)),), up=link, down=link)
    result = simulate(config)
    return result.summary["realtime_factor"]


def default_run(repeats: int) -> tuple[float, float]:
    """Best summary ``realtime_factor`` (wall) and best CPU-time factor of the default 30 s run."""
    from wavehil.app.simulator import SimConfig, simulate

    best_wall = best_cpu = 0.0
    for _ in range(repeats):
        cpu0 = time.process_time()
        result = simulate(SimConfig(duration_s=DEFAULT_S))
        cpu = time.process_time() - cpu0
        best_wall = max(best_wall, result.summary["realtime_factor"])
        best_cpu = max(best_cpu, result.summary["simulated_s"] / cpu)
    return best_wall, best_cpu


def time_split(repeats: int = 3) -> tuple[float, float]:
    """(CPU s of the default 30 s run, CPU s of its compiled plant + controller blocks), best of ``repeats``.

    The blocks are timed inside the run (``VehicleNode.advance_block``, the kernel and its Python call),
    so the difference is everything else a tick does: sampler, codec, links, receivers, compensator,
    shaper, monitors and the record.
    """
    from wavehil.app.simulator import SimConfig, Simulation

    best = (math.inf, math.inf)
    for _ in range(repeats):
        sim = Simulation(SimConfig(duration_s=DEFAULT_S))
        node = sim.vehicle_node
        advance = node.advance_block
        spent = [0.0]

        def timed_advance(advance=advance, spent=spent) -> float:
            c0 = time.thread_time()
            energy = advance()
            spent[0] += time.thread_time() - c0
            return energy

        node.advance_block = timed_advance  # type: ignore[method-assign]
        c0 = time.thread_time()
        sim.run()
        total = time.thread_time() - c0
        if total < best[0]:
            best = (total, spent[0])
    return best


def monitor_split(repeats: int = 3) -> dict[str, tuple[float, float]]:
    """CPU s of the default 30 s run and of its monitors, booked per tick and in batches, best of ``repeats``.

    ``"per tick"``: ``Simulation._monitor`` every tick (``VehicleMonitors.observe`` and the cross checks, as
    before batching); ``"batched"``: ``_monitor_record`` every tick plus the ``_monitor_flush`` calls
    (``Simulation(batch_monitors=True)``, the default).  Both give the same result bit for bit.
    """
    from wavehil.app.simulator import SimConfig, Simulation

    out: dict[str, tuple[float, float]] = {}
    for name, batch, hooks in (
        ("per tick", False, ("_monitor",)),
        ("batched", True, ("_monitor_record", "_monitor_flush")),
    ):
        best = (math.inf, math.inf)
        for _ in range(repeats):
            sim = Simulation(SimConfig(duration_s=DEFAULT_S), batch_monitors=batch)
            spent = [0.0]
            for hook in hooks:
                fn = getattr(sim, hook)

                def timed(*args, fn=fn, spent=spent):
                    c0 = time.thread_time()
                    fn(*args)
                    spent[0] += time.thread_time() - c0

                setattr(sim, hook, timed)
            c0 = time.thread_time()
            sim.run()
            total = time.thread_time() - c0
            if total < best[0]:
                best = (total, spent[0])
        out[name] = best
    return out


def cli_factor() -> float:
    """``realtime_factor`` from the summary of ``wavehil sim --duration 30`` run as a user runs it."""
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "summary.json")
        cmd = [sys.executable, "-m", "wavehil", "sim", "--duration", f"{DEFAULT_S:g}", "--quiet", "--json", path]
        subprocess.run(cmd, cwd=ROOT, capture_output=True, check=True)
        with open(path) as fh:
            return json.load(fh)["realtime_factor"]


def kernel_factor() -> float:
    """Simulated s per CPU s of the compiled plant + controller step alone (30 s in blocks of N steps)."""
    import numpy as np

    from wavehil.shared.config import LoopConfig
    from wavehil.vehicle.quadrotor import QuadrotorLoop

    loop_cfg = LoopConfig()
    loop = QuadrotorLoop()
    hold = np.zeros(4)
    fast = np.zeros((loop_cfg.ratio, 4))
    blocks = int(round(DEFAULT_S / loop_cfg.period_s))
    best = math.inf
    for _ in range(3):
        cpu0 = time.process_time()
        for _ in range(blocks):
            loop.advance(hold, loop_cfg.ratio, fast)
        best = min(best, time.process_time() - cpu0)
    return DEFAULT_S / best


def pure_python_factor(duration: float) -> float:
    # WAVEHIL_AOT=0: with a built extension (wavehil compile) the kernels would run compiled anyway
    env = dict(os.environ, NUMBA_DISABLE_JIT="1", WAVEHIL_AOT="0")
    code = (
        f"import sys, json; sys.path.insert(0, {ROOT!r});"
        f"from bench.bench_sim import run_once; print(json.dumps(run_once({duration!r}, False)))"
    )
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short runs")
    args = parser.parse_args()
    duration = 10.0 if args.quick else 60.0
    t0 = time.perf_counter()
    run_once(0.1, False)  # compile / load the numba cache
    warm = time.perf_counter() - t0
    print(f"warm-up (numba compile or cache load): {warm:.2f} s")
    # wall-clock factors on a shared machine say as much about the other jobs as about the loop
    print(f"load average (1 min)         : {os.getloadavg()[0]:8.1f} on {os.cpu_count()} cores")
    summary_rt, cpu_rt = default_run(3)
    print(
        f"default 30 s run, summary    : {summary_rt:8.1f}x real time  (best of 3; wall clock, as the summary reports)"
    )
    print(f"default 30 s run, command line: {cli_factor():8.1f}x real time  (`wavehil sim --duration 30`, once)")
    print(f"default 30 s run, CPU time   : {cpu_rt:8.1f}x real time  (simulated s per CPU s of this process)")
    print(f"plant + controller step alone: {kernel_factor():8.1f}x real time  (CPU time; the loop's ceiling)")
    total, blocks = time_split()
    from wavehil.shared.config import LoopConfig

    ticks = int(round(DEFAULT_S / LoopConfig().period_s)) + 1
    print(
        f"where the default run's CPU goes: {total * 1e3:.0f} ms, of which the plant + controller blocks "
        f"{blocks * 1e3:.0f} ms ({100 * blocks / total:.0f} %), the rest of the tick {(total - blocks) * 1e3:.0f} ms "
        f"({(total - blocks) / ticks * 1e6:.0f} us per tick)"
    )
    for name, (run_s, mon_s) in monitor_split().items():
        print(
            f"  monitors booked {name:8s}: {mon_s * 1e3:5.0f} ms of the run's {run_s * 1e3:.0f} ms "
            f"({mon_s / ticks * 1e6:.1f} us per tick)"
        )
    verdict = "PASS" if summary_rt >= 150 else "BELOW TARGET"
    print(f"target >= 150x (goal 300x)   : {verdict}")
    clean = max(run_once(duration, False) for _ in range(3))
    impaired = max(run_once(duration, True) for _ in range(3))
    plain = pure_python_factor(1.0 if args.quick else 3.0)
    print(f"full loop, clean link        : {clean:8.1f}x real time  (best of 3, {duration:.0f} s simulated)")
    print(f"full loop, 200 ms/20 ms/10 %  : {impaired:8.1f}x real time")
    print(f"same loop, numba disabled    : {plain:8.2f}x real time")
    print(f"compiled / plain speed-up    : {clean / plain:8.1f}x")
    verdict = "PASS" if min(clean, impaired) >= 20 else "BELOW TARGET"
    print(f"every configuration >= 20x (goal 100x): {verdict}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
