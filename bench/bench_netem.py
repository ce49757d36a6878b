"""Throughput of the netem model: send + deliver of 100k packets (no timing assertions).

Run: ``.venv/bin/python bench/bench_netem.py [n_packets] [--quick]`` (``--quick``: 20 000 packets, CI smoke)
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from wavehil.netem.model import GilbertElliott, ImpairedLink, LinkProfile  # noqa: E402

PROFILES = {
    "jitter+loss (normal, corr, FIFO)": LinkProfile(
        delay_ms=50.0, jitter_ms=10.0, jitter_dist="normal", jitter_corr=0.5, loss=0.05, loss_corr=0.3
    ),
    "everything (paretonormal, GE, dup, corrupt, rate, reorder)": LinkProfile(
        delay_ms=50.0,
        jitter_ms=10.0,
        jitter_dist="paretonormal",
        jitter_corr=0.5,
        reorder=True,
        gilbert_elliott=GilbertElliott(p=0.01, r=0.3, loss_bad=0.9, loss_good=0.001),
        duplicate=0.01,
        corrupt=0.01,
        rate_kbps=10_000.0,
    ),
    "no impairment": LinkProfile(),
}


def bench(profile: LinkProfile, n: int, dt_s: float = 0.001, payload: bytes = bytes(40)) -> float:
    """Return packets/s for n sends, each followed by a deliver() at the same time."""
    link = ImpairedLink(profile, seed=1)
    send, deliver = link.send, link.deliver
    got = 0
    t0 = time.perf_counter()
    for i in range(n):
        t = i * dt_s
        send(t, payload)
        got += len(deliver(t))
    got += len(deliver(float("inf")))
    elapsed = time.perf_counter() - t0
    assert got == link.stats.delivered
    return n / elapsed


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "n_packets", nargs="?", type=int, default=None, help="packets per profile (default 100000; 20000 with --quick)"
    )
    p.add_argument("--quick", action="store_true", help="20 000 packets per profile (CI smoke)")
    args = p.parse_args(argv)
    n = args.n_packets if args.n_packets is not None else (20_000 if args.quick else 100_000)
    if n < 1:
        p.error("n_packets must be >= 1")
    print(f"{n} packets per profile")
    for name, prof in PROFILES.items():
        rate = bench(prof, n)
        print(f"{name:60s} {rate:12,.0f} packets/s  ({1e6 / rate:.2f} us per send+deliver)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
