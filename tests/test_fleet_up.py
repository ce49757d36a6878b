"""``wavehil up --vehicles N``: a fleet flown by real processes, each vehicle with its own three.

The unit tests (no processes) check the pieces the fleet's real-time budget rests on; the system
tests fly real fleets on loopback (ports from ``tests/support.py``) and wait on conditions.
"""

from __future__ import annotations

import numpy as np
import pytest

from wavehil.shared.runtime import LatencyStats
from wavehil.vehicle.process import telemetry_step


def test_latency_quantiles_are_those_of_the_whole_histogram():
    """Quantiles sum the bins only up to the highest used: the same figures as over all 100 001 bins
    (exact: both are bin edges of one histogram), including after a stall lands in a far bin."""
    rng = np.random.default_rng(7)
    stats = LatencyStats()
    for x in rng.exponential(2e-4, 5000):
        stats.add(float(x))
    stats.add(0.25)  # one stall of 250 ms
    stats.add(5.0)  # beyond the last bin: counted in it
    for q in (0.0, 0.5, 0.9, 0.99, 0.999, 1.0):
        cum = np.cumsum(stats.counts)
        expected = (int(np.searchsorted(cum, q * stats.n, side="left")) + 1) * stats.bin_s
        assert stats.quantile(q) == expected
    assert stats.top == stats.counts.shape[0] - 1
    assert np.isnan(LatencyStats().quantile(0.99))


def test_telemetry_is_sent_away_from_the_tick_and_spread_over_a_fleet():
    """The telemetry step is never the tick's (step 0) when a block has more than one step, lies in
    the block, and the first eight vehicles of a fleet each get their own step."""
    for ratio in (2, 5, 10, 20, 40):
        steps = [telemetry_step(ratio, vid) for vid in range(1, 256)]
        assert all(1 <= s < ratio for s in steps)
    assert len({telemetry_step(20, vid) for vid in range(1, 9)}) == 8
    assert telemetry_step(1, 3) == 0  # one step per tick: no choice
