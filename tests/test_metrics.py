"""The settling-time figure of a run (wavehil.app.metrics) and its place in the sim summary."""

from __future__ import annotations

import math

import numpy as np
import pytest

from wavehil.app.metrics import SETTLING_BAND_M, settling_time
from wavehil.app.simulator import SimConfig, simulate


def test_settling_time_of_a_known_decay():
    # e(t) = e^{-t} sampled every 10 ms from the step at 1 s: inside 5 cm from t = ln 20 ≈ 3.0 s on.
    t = np.arange(0.0, 10.0, 0.01)
    e = np.where(t < 1.0, 0.0, np.exp(-(t - 1.0)))
    got = settling_time(t, e, since_s=1.0)
    # exact crossing ln(20) = 2.9957; the first sample inside the band is at most one step later
    assert got is not None and math.log(20) <= got <= math.log(20) + 0.01 + 1e-12


def test_settling_time_counts_a_late_excursion_and_an_unsettled_end():
    t = np.arange(0.0, 10.0, 0.1)
    e = np.full_like(t, 0.01)
    e[70] = 0.2  # out of the band once at 7.0 s: settled only from 7.1 s
    assert settling_time(t, e, since_s=2.0) == pytest.approx(5.1, abs=1e-9)
    e[-1] = 0.2  # outside at the end: not settled
    assert settling_time(t, e, since_s=2.0) is None
    e[-1] = math.nan
    assert settling_time(t, e, since_s=2.0) is None
    assert settling_time(t, np.full_like(t, 0.01), since_s=0.0) == 0.0
    assert settling_time(t, e, since_s=20.0) is None  # no sample after the step


@pytest.mark.parametrize("band", [0.0, -1.0, math.nan])
def test_settling_time_rejects_a_bad_band(band):
    with pytest.raises(ValueError, match="band_m"):
        settling_time([0.0, 1.0], [0.0, 0.0], 0.0, band_m=band)


def test_settling_time_rejects_mismatched_histories():
    with pytest.raises(ValueError, match="one length"):
        settling_time([0.0, 1.0], [0.0], 0.0)


def test_sim_summary_reports_settling_from_the_last_step():
    run = simulate(SimConfig(duration_s=15.0, setpoints=((1.0, (1.0, 0.5, -1.0, 0.3)),)))
    s = run.summary
    assert s["stable"] and s["final_error_m"] < SETTLING_BAND_M
    # recompute from the timeseries (telemetry rows): the same definition, coarser sampling
    cols = run.columns
    rows = run.rows
    t = rows[:, cols.index("t")]
    pos = rows[:, [cols.index(c) for c in ("n", "e", "d")]]
    target = rows[:, [cols.index(c) for c in ("sp_n", "sp_e", "sp_d")]]
    err = np.linalg.norm(pos - target, axis=1)  # from the target itself (error_m is from the shaped reference)
    coarse = settling_time(t, err, since_s=1.0)
    assert s["settling_time_s"] is not None and coarse is not None
    # the summary uses every tick, the timeseries every telemetry period: they differ by < 1 period of it
    tel = float(t[1] - t[0])
    assert abs(s["settling_time_s"] - coarse) <= tel + 1e-9
    assert 0.5 < s["settling_time_s"] < 14.0  # a 1.5 m step does not settle instantly, and it does settle
