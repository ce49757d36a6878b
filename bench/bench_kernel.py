"""The vehicle's compiled block: µs per call of the plant + controller kernel on a hover state.

One default-sim tick calls :meth:`QuadrotorLoop.advance` for N = T_N/h = 20 RK4 steps of h = 1 ms
(:func:`wavehil.vehicle.quadrotor.advance_block`) and :meth:`QuadrotorLoop.outputs` once.  Printed:
the best time per call over many repeats (the machine's noise only ever adds time) of

- ``advance(0)``: the call alone (Python wrapper + numba's dispatch of its arguments),
- ``advance(20)``: one tick's block, and from the two the cost of one RK4 step (four RHS evaluations),
- ``outputs()``: one evaluation of the loop's right-hand side at the state (v̄, ū, V, rotor commands).

No assertions: figures only.  ``python bench/bench_kernel.py [--repeats 40]``
"""

from __future__ import annotations

import argparse
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))


def best_us(fn: object, calls: int, repeats: int) -> float:
    """The best time per call [µs] over ``repeats`` tight loops of ``calls`` calls of ``fn()``."""
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(calls):
            fn()  # type: ignore[operator]
        best = min(best, (time.perf_counter() - start) / calls)
    return best * 1e6


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=40, help="tight loops per figure (default 40)")
    args = parser.parse_args()

    import numpy as np

    from wavehil.vehicle.quadrotor import CHANNELS, QuadrotorLoop

    loop = QuadrotorLoop()  # hover at the origin
    hold = np.zeros(CHANNELS)
    fast = np.zeros((20, CHANNELS))
    loop.advance(hold, 20, fast)  # load (or compile) the kernels
    loop.outputs()
    call = best_us(lambda: loop.advance(hold, 0, fast[0:0]), 2000, args.repeats)
    block = best_us(lambda: loop.advance(hold, 20, fast), 200, args.repeats)
    outputs = best_us(loop.outputs, 2000, args.repeats)
    print(f"advance(0)   {call:8.2f} us   (wrapper + dispatch)")
    print(f"advance(20)  {block:8.2f} us   ({(block - call) / 20:.3f} us per RK4 step of h = 1 ms)")
    print(f"outputs()    {outputs:8.2f} us")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
