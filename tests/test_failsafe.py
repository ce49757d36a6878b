"""Link-loss failsafe (vehicle/failsafe.py) and its effect in the simulator."""

from __future__ import annotations

import numpy as np
import pytest

from wavehil.app.simulator import SimConfig, simulate
from wavehil.shared.config import LoopConfig
from wavehil.vehicle.failsafe import FailsafeState, LinkLossFailsafe

T = 0.02


def _run(fs, pattern, position=(1.0, 2.0, -3.0), yaw=0.5):
    states = []
    for fresh in pattern:
        states.append(fs.tick(fresh, position, yaw))
    return states


def test_not_engaged_before_the_link_was_ever_seen():
    fs = LinkLossFailsafe("hold", T, after_s=1.0)
    assert all(s is FailsafeState.NONE for s in _run(fs, [False] * 500))


def test_engages_after_the_configured_silence_and_recovers():
    fs = LinkLossFailsafe("hold", T, after_s=1.0, window_s=2.0)
    states = _run(fs, [True] * 10 + [False] * 49)
    assert states[-1] is FailsafeState.NONE  # 49 silent periods < 1.0 s (no estimate of the link yet)
    assert fs.tick(False, (1.0, 2.0, -3.0), 0.5) is FailsafeState.HOLD  # the 50th: 1.0 s
    np.testing.assert_array_equal(fs.target, [1.0, 2.0, -3.0, 0.5])  # holds where the link was lost
    states = _run(fs, [True] * 99)
    assert states[-1] is FailsafeState.HOLD  # 1.98 s in the failsafe: not a whole window yet
    assert fs.tick(True, (1, 2, -3), 0.5) is FailsafeState.NONE
    assert (fs.activations, fs.recoveries) == (1, 1)


def test_a_link_that_delivers_too_little_engages_without_a_long_silence():
    fs = LinkLossFailsafe("hold", T, after_s=10.0, window_s=1.0)
    _run(fs, [True, False] * 25)  # 50 % loss: a silence must be 14 periods to count
    _run(fs, ([True] + [False] * 7) * 2)
    assert not fs.active
    _run(fs, ([True] + [False] * 7) * 5)  # 1 in 8 fresh, never more than 7 silent periods
    assert fs.active  # the window's fraction fell below 0.25


def test_a_lost_sample_does_not_restart_the_hand_back():
    """Hand-back needs half the window fresh, not a run of fresh periods (the old rule reset on any loss)."""
    fs = LinkLossFailsafe("hold", T, after_s=0.2, window_s=0.2)
    _run(fs, [True] * 20)
    while not fs.active:
        fs.tick(False, (0, 0, 0), 0)
    _run(fs, ([True] * 4 + [False]) * 4)  # 80 % fresh, never 5 in a row
    assert not fs.active and fs.recoveries == 1


def _bernoulli(loss: float, n: int, seed: int) -> list[bool]:
    return list(np.random.default_rng(seed).random(n) >= loss)


@pytest.mark.parametrize("loss", [0.0, 0.1, 0.2, 0.4])
@pytest.mark.parametrize("seed", range(5))
def test_hands_back_within_two_windows_under_random_loss(loss, seed):
    """The issue's case: at 10 % loss 50 fresh periods in a row take ~39 s to come by, at 20 % hours.

    With the defaults (1 s window, hand-back at half of it fresh) every loss rate up to 40 %
    hands back within two windows (at 40 % the window holds 30 ± 3.5 fresh periods of 50).
    """
    fs = LinkLossFailsafe("hold", T)
    _run(fs, [True] * 100 + [False] * 100)
    assert fs.active
    pattern = _bernoulli(loss, 100, seed)
    for fresh in pattern:
        fs.tick(fresh, (0, 0, 0), 0)
        if not fs.active:
            break
    assert not fs.active, f"still in the failsafe after {len(pattern)} periods at {loss:.0%} loss"
    assert fs.recoveries == 1


def test_stays_in_the_failsafe_when_most_samples_are_lost():
    """Design decision: beyond 50 % loss the link is not good enough to hand back to."""
    fs = LinkLossFailsafe("hold", T)
    _run(fs, [True] * 100 + [False] * 100)
    _run(fs, _bernoulli(0.7, 1500, seed=1))
    assert fs.active and fs.recoveries == 0


@pytest.mark.parametrize(("loss", "most_ticks"), [(0.0, 6), (0.1, 6), (0.2, 9), (0.4, 12)])
def test_engagement_silence_adapts_to_the_loss_rate(loss, most_ticks):
    """Engage after the silence with p^k <= 1e-6 at the loss rate p seen (at most after_s = 12 periods).

    The receivers' reserve bridges that silence (docs/theory.md §4.3, §7.1), so the wave loop does not starve.

    The measured rate of a 50-period window is noisy, so the bound is checked on a fixed
    pattern with exactly that rate.
    """
    fs = LinkLossFailsafe("hold", T)
    # the loss rate (to one sample) in every window of 50, the last period fresh
    _run(fs, [int(n * loss) == int((n - 1) * loss) for n in range(1, 101)] + [True])
    silence = 0
    while not fs.active:
        fs.tick(False, (0, 0, 0), 0)
        silence += 1
    assert silence <= max(most_ticks, 6)  # at least 0.12 s (MIN_SILENCE_S); the pattern's gaps are 1 period
    assert silence * T <= 0.25  # never more than after_s


def test_engagement_waits_for_longer_silences_than_jitter_makes():
    fs = LinkLossFailsafe("hold", T)
    # jitter: no sample lost, but late ones bunched into pairs and triples after gaps of 3 periods
    for _ in range(10):
        for count in (1, 1, 0, 0, 0, 3, 2, 1, 1, 1):
            fs.tick(count, (0, 0, 0), 0)
    fs.tick(1, (0, 0, 0), 0)
    assert fs.fresh_fraction() == 1.0  # counted as samples, the link lost nothing
    _run(fs, [False] * 5)
    assert not fs.active
    fs.tick(False, (0, 0, 0), 0)
    assert fs.active  # max(6 periods of MIN_SILENCE_S, 1 of a lossless link + the 3 of the jitter's gaps)
    fs = LinkLossFailsafe("hold", T)
    for _ in range(10):
        for count in (0, 0, 0, 0, 0, 0, 3, 3, 2, 2):  # gaps of 6, then every sample at once
            fs.tick(count, (0, 0, 0), 0)
    _run(fs, [False] * 6)
    assert not fs.active  # 1 + 6: longer than the jitter's gaps
    fs.tick(False, (0, 0, 0), 0)
    assert fs.active


def test_engagement_is_bumpless():
    """The on-board lag starts at the wave loop's last ū: no step in the command at engagement."""
    fs = LinkLossFailsafe("hold", T, after_s=0.1)
    last = np.array([1.05, 0.52, -1.29, 0.31])
    for _ in range(60):
        fs.tick(True, (1.0, 0.5, -1.0), 0.3, command=last)
    _run(fs, [False] * 5)
    assert fs.active
    np.testing.assert_allclose(fs.command(np.array([1.0, 0.5, -1.0, 0.3]), (1.0, 0.5, -1.0)), last, atol=1e-12)


def test_rejoin_waits_for_the_ground_station_loop():
    """With ``live`` given the hand-back waits for a live sample; zero waves of a paused ground only open the rejoin."""
    fs = LinkLossFailsafe("hold", T, after_s=0.1, window_s=0.2, rejoin_s=0.1)
    for _ in range(20):
        fs.tick(True, (0, 0, 0), 0, live=True)
    for _ in range(5):
        fs.tick(False, (0, 0, 0), 0, live=False)
    assert fs.active and not fs.rejoining
    for _ in range(10):
        fs.tick(True, (0, 0, 0), 0, live=False)  # the paused ground's zero waves
    assert fs.rejoining and fs.active
    for _ in range(5):
        fs.tick(True, (0, 0, 0), 0, live=False)
    assert fs.active and not fs.rejoining  # no answer within rejoin_s: wait another window
    for _ in range(10):
        fs.tick(True, (0, 0, 0), 0, live=False)
    assert fs.rejoining
    fs.tick(True, (0, 0, 0), 0, live=True)
    assert not fs.active and fs.recoveries == 1


def test_rtl_goes_home_then_lands():
    fs = LinkLossFailsafe("rtl", T, after_s=0.1, home=(0.0, 0.0, 0.0))
    _run(fs, [True] + [False] * 5, position=(5.0, 0.0, -2.0))
    assert fs.state is FailsafeState.RTL
    np.testing.assert_array_equal(fs.target[:3], [0.0, 0.0, -2.0])  # home at the current altitude
    fs.command(np.zeros(4), (0.1, 0.0, -2.0))  # within the home radius
    assert fs.state is FailsafeState.LAND
    for _ in range(500):
        fs.command(np.zeros(4), (0.0, 0.0, -2.0))
    assert fs.target[2] == 0.0  # descended to the ground and no further


@pytest.mark.parametrize(
    "bad",
    [
        dict(after_s=0.0),
        dict(period_s=-1.0),
        dict(action="hover"),
        dict(window_s=0.0),
        dict(engage_fraction=0.6, recover_fraction=0.5),
        dict(recover_fraction=1.5),
        dict(engage_fraction=-0.1),
    ],
)
def test_bad_configuration_is_rejected(bad):
    with pytest.raises(ValueError):
        LinkLossFailsafe(**{"action": "hold", **bad})


STEP = ((1.0, (1.0, 0.5, -1.0, 0.3)),)


@pytest.mark.parametrize("action", ["hold", "rtl", "land"])
def test_ten_second_blackout_in_the_simulator(action):
    """The vehicle stays bounded during a 10 s blackout and tracks again once the link is back."""
    s = simulate(
        SimConfig(duration_s=32.0, setpoints=STEP, up=_blackout(), down=_blackout(), loop=LoopConfig(failsafe=action))
    ).summary
    assert s["stable"], s["verdict"]
    assert s["failsafe"]["activations"] == 1 and s["failsafe"]["recoveries"] == 1
    assert s["final_error_m"] < 0.05
    assert s["ledger_holds"]


def test_hold_keeps_the_vehicle_near_where_the_link_was_lost():
    res = simulate(
        SimConfig(duration_s=16.0, setpoints=STEP, up=_blackout(), down=_blackout(), loop=LoopConfig(failsafe="hold"))
    )
    cols = res.columns
    t = res.rows[:, cols.index("t")]
    pos = res.rows[:, [cols.index(c) for c in ("n", "e", "d")]]
    at_loss = pos[np.searchsorted(t, 5.0)]
    # engaged a few periods into the silence (the wave loop starved meanwhile);
    # the on-board lag holds and has settled by 12.5 s
    during = pos[(t > 12.5) & (t < 15.0)]
    # the on-board lag holds the loss-time position to centimetres (its DC gain leaves ~0.2 %)
    assert np.abs(during - at_loss).max() < 0.1


def _blackout():
    from wavehil.netem.model import LinkProfile

    return LinkProfile(blackouts=((5.0, 15.0),))


def _outage_reference(pattern, window_ticks, after_ticks, min_ticks):
    """FreshnessWindow's outage threshold after each period, recomputed from its definition (the least k
    with p^k <= FALSE_ALARM at the window's loss p, plus the remembered silences), with no state kept."""
    import math

    from wavehil.shared.config import FALSE_ALARM, GAP_MEMORY_WINDOWS, SAMPLES_PER_PERIOD

    counts, gaps, silent, threshold, out = [], [], 0, after_ticks, []
    for n, fresh in enumerate(pattern, start=1):
        count = min(max(int(fresh), 0), SAMPLES_PER_PERIOD)
        counts.append(count)
        if fresh:
            if silent:
                gaps.append((n, silent, count > 1))
            gaps = [g for g in gaps if g[0] > n - GAP_MEMORY_WINDOWS * window_ticks]
            silent = 0
            loss = 1.0 - min(1.0, sum(counts[-window_ticks:]) / window_ticks)
            if n < window_ticks or loss >= 1.0:
                threshold = after_ticks
            else:
                k = 1 if loss <= 0.0 else math.ceil(math.log(FALSE_ALARM) / math.log(loss))
                longest = max((g[1] for g in gaps), default=0)
                jitter = max((g[1] for g in gaps if g[2]), default=0)
                threshold = min(after_ticks, max(min_ticks, k + jitter, longest + 1, 1))
        else:
            silent += 1
        out.append(threshold)
    return out


@pytest.mark.parametrize("loss", [0.0, 0.1, 0.4, 0.8])
def test_freshness_window_outage_threshold_follows_its_definition(loss):
    from wavehil.shared.config import FreshnessWindow

    rng = np.random.default_rng(int(loss * 10))
    pattern = [int(x) for x in (rng.random(3000) >= loss) * rng.integers(1, 5, 3000)]  # 0 to 4 samples a period
    window = FreshnessWindow(T, 1.0, 0.5)
    got = []
    for fresh in pattern:
        window.record(fresh)
        got.append(window.outage_ticks())
    assert got == _outage_reference(pattern, window.window_ticks, window.after_ticks, window.min_ticks)
    assert len(set(got)) > 1 or loss == 0.0  # the threshold moved with the link
