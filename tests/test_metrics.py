"""The settling-time figure of a run (wavehil.app.metrics) and its place in the sim summary."""

from __future__ import annotations

import math

import numpy as np
import pytest

from wavehil.app.metrics import SETTLING_BAND_M, settling_time, step_metrics
from wavehil.app.simulator import SimConfig, simulate
from wavehil.groundstation.shaper import ShaperLimits, arrival_time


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


def test_arrival_time_of_the_shaper_is_the_trapezoid_by_hand():
    limits = ShaperLimits()  # 1.5 m/s, 1 m/s² north
    # 20 m: 1.5 s up to speed (1.125 m), 1.5 s down (1.125 m), 17.75 m at 1.5 m/s = 11.83 s: 14.83 s,
    # on the 20 ms grid the next whole period
    assert arrival_time(limits, 0.02, np.zeros(4), (20, 0, 0, 0)) == pytest.approx(14.84, abs=0.02)
    # 1 m never reaches 1.5 m/s: a triangle of 2·sqrt(1 m / 1 m/s²) = 2 s
    assert arrival_time(limits, 0.02, np.zeros(4), (1, 0, 0, 0)) == pytest.approx(2.0, abs=0.03)
    assert arrival_time(limits, 0.02, np.zeros(4), np.zeros(4)) == 0.0


def test_step_metrics_of_a_known_response():
    # a step of 2 m north at t = 1 s, the reference arriving at 3 s; the response overshoots to 2.3 m
    # at 4 s, then decays into the 5 cm band at 6 s and stays; yaw steps to 0.5 rad with no error
    t = np.arange(0.0, 10.0, 0.01)
    north = np.interp(t, [0, 1, 4, 6, 10], [0, 0, 2.3, 2.04, 2.0])
    pos = np.column_stack([north, np.zeros_like(t), np.full_like(t, -1.0)])
    m = step_metrics(t, pos, np.full_like(t, 0.5), (0, 0, -1, 0), (2, 0, -1, 0.5), step_s=1.0, arrival_s=3.0)
    assert m.size_m == pytest.approx(2.0) and m.overshoot_m == pytest.approx(0.3, abs=1e-9)
    assert m.overshoot_fraction == pytest.approx(0.15)
    # on the way down (2.3 m at 4 s to 2.04 m at 6 s: 0.13 m/s) it enters the band at 2.05 m at
    # t = 4 + 0.25/0.13 = 5.923 s, so 2.923 s after the arrival at 3 s (± one 10 ms sample)
    assert m.settling_s == pytest.approx(4.0 + 0.25 / 0.13 - 3.0, abs=0.011)
    # the same response with the yaw left 0.1 rad off never settles; a pure yaw step has no overshoot
    off = step_metrics(t, pos, np.full_like(t, 0.4), (0, 0, -1, 0), (2, 0, -1, 0.5), step_s=1.0, arrival_s=3.0)
    assert off.settling_s is None
    still = np.tile([0.0, 0.0, -1.0], (t.size, 1))
    yaw_only = step_metrics(t, still, np.full_like(t, 1.0), (0, 0, -1, 0), (0, 0, -1, 1.0), step_s=1.0, arrival_s=2.0)
    assert yaw_only.overshoot_fraction == 0.0 and yaw_only.settling_s == pytest.approx(-1.0)
    # ITAE of a constant 1 m error over 1 s after the step: ∫₀¹ t dt = 0.5
    tt = np.arange(0.0, 2.0, 1e-4)
    const = np.column_stack([np.ones_like(tt), np.zeros_like(tt), np.zeros_like(tt)])
    m2 = step_metrics(tt, const, np.zeros_like(tt), (0, 0, 0, 0), (0, 0, 0, 0), step_s=1.0, arrival_s=1.0)
    assert m2.itae == pytest.approx(0.5, rel=1e-3) and m2.rms_m == pytest.approx(1.0)
    with pytest.raises(ValueError, match="no sample"):
        step_metrics(t, pos, np.zeros_like(t), (0, 0, 0, 0), (1, 0, 0, 0), step_s=20.0, arrival_s=21.0)
