"""How late ``wavehil tlog replay`` emits records against the recorded schedule (prints figures,
asserts nothing).

A synthetic log (telemetry-like traffic: 4 frames every 20 ms, the vehicle's
telemetry rate) is written to a temporary file, then replayed in real time at 1x
and 4x with a publish that only timestamps.  Lateness = emission time − scheduled
time; an idle 2-core machine gives a median well under 1 ms, a loaded one shows its
scheduling delays here (this is why the test suite checks the order and that no
record is early, and leaves lateness to this benchmark).

    python bench/bench_replay.py            # 10 s of log
    python bench/bench_replay.py --quick    # 2 s of log (CI smoke)
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from wavehil.app.tlog import TlogRecorder, replay  # noqa: E402
from wavehil.shared.mavendpoint import MavEndpoint  # noqa: E402


def write_log(path: str, seconds: float) -> int:
    ep = MavEndpoint(system_id=1, component_id=1)
    t0 = time.time()
    n = 0
    with TlogRecorder(path) as rec:
        for j in range(int(seconds / 0.02)):
            t = t0 + 0.02 * j
            ms = int(20 * j)
            for frame in (
                ep.attitude(ms, 0.01, 0.02, 0.3, 0.0, 0.0, 0.0),
                ep.local_position_ned(ms, 1.0, 0.5, -1.0, 0.0, 0.0, 0.0),
                ep.heartbeat(),
                ep.statustext(6, "bench"),
            ):
                rec.record(frame, t, key="telemetry")
                n += 1
    return n


def measure(path: str, speed: float) -> dict:
    from wavehil.app.tlog import iter_records

    sched = [r.t_unix for r in iter_records(path, decode=False)]
    emitted: list[float] = []
    clock = time.monotonic
    w0 = clock()
    replay(path, speed=speed, publish=lambda rec: emitted.append(clock()))
    late = sorted((w - w0) - (t - sched[0]) / speed for w, t in zip(emitted, sched))
    q = lambda p: 1e3 * late[min(len(late) - 1, int(p * len(late)))]  # noqa: E731
    return {"records": len(late), "p50_ms": q(0.5), "p99_ms": q(0.99), "max_ms": 1e3 * late[-1]}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="2 s of log instead of 10 s")
    args = p.parse_args(argv)
    seconds = 2.0 if args.quick else 10.0
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "bench.tlog")
        n = write_log(path, seconds)
        print(f"replay of a synthetic {seconds:g} s log ({n} records)")
        for speed in (1.0, 4.0):
            r = measure(path, speed)
            print(
                f"  {speed:g}x: lateness p50 {r['p50_ms']:.3f} ms  p99 {r['p99_ms']:.3f} ms  max {r['max_ms']:.3f} ms"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
