"""Throughput of the netem model: send + deliver of 100k packets (no timing assertions).

Run: ``.venv/bin/python bench/bench_netem.py [n_packets]``
"""

from __future__ import annotations

import sys
import time

from netem.model import GilbertElliott, ImpairedLink, LinkProfile

PROFILES = {
    "jitter+loss (normal, corr, FIFO)": LinkProfile(
        delay_ms=50.0, jitter_ms=10.0, jitter_dist="normal", jitter_corr=0.5, loss=0.05, loss_corr=0.3
    ),
    "everything (paretonormal, GE, dup, corrupt, rate, reorder)": LinkProfile(
        delay_ms=50.0, jitter_ms=10.0, jitter_dist="paretonormal", jitter_corr=0.5, reorder=True,
        gilbert_elliott=GilbertElliott(p=0.01, r=0.3, loss_bad=0.9, loss_good=0.001),
        duplicate=0.01, corrupt=0.01, rate_kbps=10_000.0,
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


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 100_000
    for name, prof in PROFILES.items():
        rate = bench(prof, n)
        print(f"{name:60s} {rate:12,.0f} packets/s  ({1e6 / rate:.2f} us per send+deliver)")


if __name__ == "__main__":
    main()
