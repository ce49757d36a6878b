"""Start-up and first-run wall times of the ``wavehil`` commands (issue #14 parts 1 and 2).

Every figure is the wall time of a fresh process, started the way a user starts it
(``python -m wavehil …``), median of a few repetitions:

- ``wavehil --help``;
- a warm ``wavehil sim --duration 30`` (compiled kernels cached), with its import + set-up
  overhead (wall minus the loop's own time, from the summary's ``realtime_factor``);
- ``wavehil up --headless --duration 1``, and inside it the time to "all processes running";
- the dashboard's process until its first frame is drawn, headless (Textual's ``run_test``,
  a feed without Zenoh); ``up`` starts it with its children, so the demo's dashboard is live
  after the longer of the two;
- the first run: ``wavehil sim --duration 30`` with a fresh numba cache in a temporary
  directory (``NUMBA_CACHE_DIR``), i.e. what a fresh install pays once;
- the install step ``wavehil compile`` (the ahead-of-time flight kernels, wavehil.shared.kernels;
  with a fresh numba cache, as on a fresh install), after which every figure above is taken with
  the extension (AOT) and again with ``WAVEHIL_AOT=0`` (the JIT), side by side;
- the per-call cost of the ``advance_block`` kernel (its ~36 arguments, no steps) in both.

    python bench/bench_startup.py            # full
    python bench/bench_startup.py --quick    # fewer repetitions, first run with --duration 5 (CI smoke)

Targets (issue #14, idle 2-core machine): --help ≤ 0.3 s; warm sim 30 s ≤ 0.8 s; dashboard live
≤ 3 s; up --headless --duration 1 ≤ 4 s; first run ≤ 5 s.  Nothing is asserted: a loaded machine
shifts every figure, compare them within one run.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
WAVEHIL = [sys.executable, "-m", "wavehil"]
#: the environment of the JIT's figures: the ahead-of-time extension ignored
JIT_ENV = dict(os.environ, WAVEHIL_AOT="0")

_PER_CALL = """
import sys, timeit
import wavehil.vehicle.quadrotor as q
from wavehil.shared import kernels
k = kernels.kernel_by_key("wavehil.vehicle.quadrotor:advance_block")
seen = []
q.advance_block = lambda *args: seen.append(args) or k(*args)
from wavehil.app.simulator import SimConfig, simulate
simulate(SimConfig(duration_s=0.1))
args = list(seen[-1])
import inspect
args[list(inspect.signature(k.py_func).parameters).index("nsteps")] = 0  # the call's own cost
args = tuple(args)
f = k if kernels.aot_loaded() else k.dispatcher  # what quadrotor.py calls in each mode
f(*args)
n = 20000
print(len(args), min(timeit.repeat(lambda: f(*args), number=n, repeat=7)) / n * 1e6)
"""

_DASHBOARD = """
import time
t0 = time.monotonic()
import asyncio
from wavehil.app.dashboard.app import DashboardApp
from wavehil.app.dashboard.feed import QueueFeed
t_import = time.monotonic() - t0
app = DashboardApp(QueueFeed(threaded=False))
async def go():
    async with app.run_test(size=(160, 50)) as pilot:
        await pilot.pause(0)
        print(t_import, time.monotonic() - t0)
asyncio.run(go())
"""


def _timed(cmd: list[str], env: dict | None = None, timeout: float = 900) -> tuple[float, subprocess.CompletedProcess]:
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd[2:])} exited {proc.returncode}: {proc.stderr[-1500:]}")
    return wall, proc


def _median(values: list[float]) -> float:
    return statistics.median(values)


def bench_help(reps: int) -> float:
    return _median([_timed(WAVEHIL + ["--help"])[0] for _ in range(reps)])


def bench_sim(reps: int, duration: float, env: dict | None = None) -> tuple[float, float]:
    """(wall, wall minus the loop's own time) of ``wavehil sim --duration D``."""
    walls, overheads = [], []
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "s.json")
        for _ in range(reps):
            wall, _ = _timed(WAVEHIL + ["sim", "--duration", str(duration), "--quiet", "--json", out], env=env)
            with open(out) as fh:
                factor = json.load(fh)["realtime_factor"]
            walls.append(wall)
            overheads.append(wall - duration / factor)
    return _median(walls), _median(overheads)


def bench_up(reps: int, env: dict | None = None) -> tuple[float, float]:
    """(wall, seconds to "all processes running") of ``wavehil up --headless --duration 1``."""
    walls, ready = [], []
    for _ in range(reps):
        t0 = time.perf_counter()
        proc = subprocess.Popen(
            WAVEHIL + ["up", "--headless", "--duration", "1", "--quiet", "--base-port", str(_free_base())],
            cwd=ROOT,
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        t_ready = None
        assert proc.stderr is not None
        for line in proc.stderr:
            if t_ready is None and re.search(r"all processes running", line):
                t_ready = time.perf_counter() - t0
        code = proc.wait(timeout=300)
        walls.append(time.perf_counter() - t0)
        if code != 0 or t_ready is None:
            raise RuntimeError(f"wavehil up exited {code} (ready: {t_ready})")
        ready.append(t_ready)
    return _median(walls), _median(ready)


def _free_base() -> int:
    sys.path.insert(0, ROOT)
    from tests.support import free_base_port

    return free_base_port()


def bench_dashboard(reps: int) -> tuple[float, float]:
    """(import, first frame drawn) seconds of a dashboard process, headless."""
    imports, drawn = [], []
    for _ in range(reps):
        _, proc = _timed([sys.executable, "-c", _DASHBOARD])
        a, b = (float(x) for x in proc.stdout.split()[-2:])
        imports.append(a)
        drawn.append(b)
    return _median(imports), _median(drawn)


def bench_first_run(duration: float, base_env: dict | None = None) -> tuple[float, str]:
    """Wall of ``wavehil sim --duration D`` with an empty compile cache, and what it printed first."""
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(base_env or os.environ, NUMBA_CACHE_DIR=os.path.join(tmp, "numba"))
        t0 = time.perf_counter()
        proc = subprocess.run(
            WAVEHIL + ["sim", "--duration", str(duration)], cwd=ROOT, env=env, capture_output=True, text=True
        )
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            raise RuntimeError(proc.stderr[-1500:])
        return wall, (proc.stderr.strip().splitlines() or ["(nothing)"])[0]


def bench_compile() -> tuple[float, str]:
    """Wall of ``wavehil compile --force`` with an empty numba cache (a fresh install's step), its last line."""
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, NUMBA_CACHE_DIR=os.path.join(tmp, "numba"))
        wall, proc = _timed(WAVEHIL + ["compile", "--force"], env=env)
    return wall, (proc.stderr.strip().splitlines() or ["(nothing)"])[-1]


def bench_per_call(env: dict | None = None) -> tuple[int, float]:
    """(number of arguments, µs per call) of advance_block with no steps, as quadrotor.py calls it."""
    _, proc = _timed([sys.executable, "-c", _PER_CALL], env=env)
    n, us = proc.stdout.split()[-2:]
    return int(n), float(us)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions, a short first run")
    args = parser.parse_args()
    reps = 2 if args.quick else 5
    if sys.flags.dont_write_bytecode or os.environ.get("PYTHONDONTWRITEBYTECODE"):
        print("note: PYTHONDONTWRITEBYTECODE is set: modules without a .pyc (the 1.8 MB MAVLink dialect) are compiled")
        print("      in every process; an installed wheel has its .pyc files")
    _timed(WAVEHIL + ["sim", "--duration", "0.1", "--quiet"], env=JIT_ENV)  # the JIT's cache warm from here
    compile_wall, said = bench_compile()
    print(f"wavehil compile (install step, fresh numba cache) {compile_wall:6.2f} s   ({said.strip()})")
    print(f"wavehil --help                       {bench_help(reps):6.2f} s   (target 0.3)")
    print("                                        AOT      JIT (WAVEHIL_AOT=0)")
    (aot, aot_over), (jit, jit_over) = bench_sim(reps, 30.0), bench_sim(reps, 30.0, env=JIT_ENV)
    print(
        f"wavehil sim --duration 30 (warm)     {aot:6.2f} s {jit:6.2f} s   (target 0.8; import + set-up "
        f"{aot_over:.2f} s / {jit_over:.2f} s)"
    )
    (up_wall, up_ready), (up_jit, up_jit_ready) = bench_up(max(1, reps // 2)), bench_up(max(1, reps // 2), JIT_ENV)
    print(
        f"wavehil up --headless --duration 1   {up_wall:6.2f} s {up_jit:6.2f} s   (target 4; all processes running at "
        f"{up_ready:.2f} s / {up_jit_ready:.2f} s)"
    )
    imp, drawn = bench_dashboard(reps)
    print(
        f"dashboard process to first frame     {drawn:6.2f} s   (import {imp:.2f} s; up starts it with the children: "
        f"demo live ≈ max(bring-up, this) = {max(up_ready, drawn):.2f} s, target 3)"
    )
    first_duration = 5.0 if args.quick else 30.0
    first, said = bench_first_run(first_duration)
    print(
        f"first run, sim --duration {first_duration:g} (fresh cache) {first:6.2f} s   (target 5 for 30 s, after "
        f"wavehil compile); it said: {said}"
    )
    first, said = bench_first_run(first_duration, JIT_ENV)
    print(f"  the same without the extension      {first:6.2f} s   (JIT-compiles); it said: {said}")
    (n, aot_us), (_, jit_us) = bench_per_call(), bench_per_call(JIT_ENV)
    print(f"advance_block call, {n} arguments     {aot_us:6.2f} us {jit_us:6.2f} us   (no steps: the call's own cost)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
