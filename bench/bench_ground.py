"""The ground station's per-tick cost: :meth:`GroundNode.tick` alone, and its share of a simulation.

One virtual-time run (``wavehil sim`` with the given flags, default the default 30 s hover) records
what its uplink delivered to the ground station at every tick.  That record is then replayed into
fresh ground nodes, built as the simulator builds them, ``--repeats`` times: the best CPU time
(``time.process_time``) per tick is :meth:`GroundNode.tick`'s cost (receiver, compensator, shaper,
codec, sender: everything the real-time ground process runs per period, without its I/O).  Each
replay's downlink frames are compared with the run's, byte for byte, so the figure is of the same
work.  The same sitting's best CPU time of the whole run gives the ground station's share.

No assertions: figures are printed.  Compare two versions by running this on each, in one sitting
(the machine's load moves both figures; the share moves less).

    python bench/bench_ground.py                                # the default 30 s run
    python bench/bench_ground.py --repeats 30 -- --setpoint 1:3,1,-2,0.5 --delay-ms 200 --loss 0.1
    python bench/bench_ground.py -- --controller naive --no-shaper
"""

from __future__ import annotations

import argparse
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15, help="replays and whole runs; the best counts")
    parser.add_argument("sim", nargs="*", help="flags of `wavehil sim` (after --)")
    args = parser.parse_args()

    from wavehil.app.cli import build_parser
    from wavehil.app.flags import sim_config
    from wavehil.app.simulator import Simulation
    from wavehil.groundstation.node import GroundNode

    config = sim_config(build_parser().parse_args(["sim", *(args.sim or ["--duration", "30"])]))
    record: list[tuple[int, float, list[tuple[str, bytes]], list[bytes]]] = []
    tick = GroundNode.tick

    def recording(node: GroundNode, j: int, t: float, delivered):
        delivered = list(delivered)
        out = tick(node, j, t, delivered)
        record.append((j, t, delivered, list(out.frames)))
        return out

    GroundNode.tick = recording
    try:
        Simulation(config).run(None)
    finally:
        GroundNode.tick = tick

    clock = time.process_time
    best_tick = best_run = float("inf")
    for _ in range(args.repeats):
        node = Simulation(config).ground_node  # a fresh node, as the simulator builds it
        step = node.tick
        start = clock()
        for j, t, delivered, _ in record:
            step(j, t, delivered)
        best_tick = min(best_tick, clock() - start)
        sim = Simulation(config)
        start = clock()
        sim.run(None)
        best_run = min(best_run, clock() - start)
    node = Simulation(config).ground_node
    differing = sum(node.tick(j, t, delivered).frames != frames for j, t, delivered, frames in record)
    ticks = len(record)
    print(f"flags: {' '.join(args.sim) or '(defaults)'}   ticks: {ticks}   repeats: {args.repeats} (best counts)")
    print(f"GroundNode.tick: {best_tick * 1e3:.1f} ms CPU = {best_tick / ticks * 1e6:.1f} us/tick")
    print(f"whole run:       {best_run * 1e3:.1f} ms CPU = {best_run / ticks * 1e6:.1f} us/tick")
    print(f"ground share:    {best_tick / best_run:.1%}")
    print(f"replayed frames differing from the run's: {differing} of {ticks}")


if __name__ == "__main__":
    main()
