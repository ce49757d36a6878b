"""Virtual-time real-time factor of the full loop at h = 1 ms on one core.

Prints the simulated-seconds-per-wall-second of the complete loop (plant +
backstepping + wave transform + passive sampler/hold + codec + impairment model +
receivers + compensator), for a clean link and an impaired one, and the same
loop with numba disabled (the identical kernels run as plain Python), so the
compiled kernels' pay-off is a ratio measured in one run.

    python bench/bench_sim.py            # full
    python bench/bench_sim.py --quick    # shorter runs (CI smoke)

Target (docs/architecture.md §7): ≥ 20× real time as the bar for the control core, goal 100×.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)


def run_once(duration: float, impaired: bool) -> float:
    from wavehil.app.simulator import SimConfig, simulate
    from wavehil.netem.model import LinkProfile

    link = LinkProfile(delay_ms=200, jitter_ms=20, loss=0.1) if impaired else LinkProfile()
    config = SimConfig(duration_s=duration, setpoints=((1.0, (1.0, 0.5, -1.0, 0.3)),), up=link, down=link)
    result = simulate(config)
    return result.summary["realtime_factor"]


def pure_python_factor(duration: float) -> float:
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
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
    clean = max(run_once(duration, False) for _ in range(3))
    impaired = max(run_once(duration, True) for _ in range(3))
    plain = pure_python_factor(1.0 if args.quick else 3.0)
    print(f"warm-up (numba compile or cache load): {warm:.2f} s")
    print(f"full loop, clean link        : {clean:8.1f}x real time  (best of 3, {duration:.0f} s simulated)")
    print(f"full loop, 200 ms/20 ms/10 %  : {impaired:8.1f}x real time")
    print(f"same loop, numba disabled    : {plain:8.2f}x real time")
    print(f"compiled / plain speed-up    : {clean / plain:8.1f}x")
    verdict = "PASS" if min(clean, impaired) >= 20 else "BELOW TARGET"
    print(f"target >= 20x (goal 100x)    : {verdict}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
