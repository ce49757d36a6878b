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
    fs = LinkLossFailsafe("hold", T, after_s=1.0, recover_s=0.5)
    states = _run(fs, [True] * 10 + [False] * 49)
    assert states[-1] is FailsafeState.NONE  # 49 silent periods < 1.0 s
    assert fs.tick(False, (1.0, 2.0, -3.0), 0.5) is FailsafeState.HOLD  # the 50th: 1.0 s
    np.testing.assert_array_equal(fs.target, [1.0, 2.0, -3.0, 0.5])  # holds where the link was lost
    states = _run(fs, [True] * 24)
    assert states[-1] is FailsafeState.HOLD  # 0.48 s of fresh samples: not yet
    assert fs.tick(True, (1, 2, -3), 0.5) is FailsafeState.NONE
    assert (fs.activations, fs.recoveries) == (1, 1)


def test_interrupted_recovery_restarts_the_count():
    fs = LinkLossFailsafe("hold", T, after_s=0.2, recover_s=0.2)
    _run(fs, [True] + [False] * 10)
    assert fs.active
    _run(fs, [True] * 9 + [False] + [True] * 9)
    assert fs.active  # never 10 fresh periods in a row
    fs.tick(True, (0, 0, 0), 0)
    assert not fs.active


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


@pytest.mark.parametrize("bad", [dict(after_s=0.0), dict(period_s=-1.0), dict(action="hover")])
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
    # engaged at 7 s (2 s of silence, during which the wave loop relaxed towards home);
    # the on-board lag flies back and has settled by 12.5 s
    during = pos[(t > 12.5) & (t < 15.0)]
    # the on-board lag holds the loss-time position to centimetres (its DC gain leaves ~0.2 %)
    assert np.abs(during - at_loss).max() < 0.1


def _blackout():
    from wavehil.netem.model import LinkProfile

    return LinkProfile(blackouts=((5.0, 15.0),))
